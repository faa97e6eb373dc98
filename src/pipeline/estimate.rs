//! What a task is expected to cost, before it runs: wall seconds on one core
//! and peak memory, for the plan (`shearband plan --format json`) and the
//! Slurm executor's time and memory requests.
//!
//! The rates are per sphere, measured on the paper pipeline (N = 4000,
//! p0 = 200 kPa, mu = 0.5, axial step -4e-6) on a 2-vCPU AMD EPYC without
//! AVX-512 (docs/cluster.md has the figures): preparation 0.05 s, a stretch
//! of shear 0.03 s per unit of gamma/Delta0 at step 4e-6 (inversely as the
//! step), a reference 5e-4 s, a probe 3e-4 s on average (the largest
//! amplitudes take up to ten times that). They scale about linearly with N
//! for the steps; relaxations take more iterations in larger packings, so
//! a request leaves a wide margin ([`request`]).

use super::plan::{Task, TaskKind};
use super::spec::{BASE_BYTES, PipelineSpec, STATE_BYTES_PER_PARTICLE};
use serde::Serialize;

/// Seconds per sphere on one core, by kind (see the module's note).
const PREPARE_S: f64 = 0.05;
/// Per unit of gamma/Delta0, at the reference step.
const SHEAR_S: f64 = 0.03;
const SHEAR_REFERENCE_STEP: f64 = 4e-6;
const REFERENCE_S: f64 = 5e-4;
const PROBE_S: f64 = 3e-4;
/// Both branches of the linear response (5.3-6.0 s at N = 4000 on the AMD
/// machine, 2026-12-21; the cost grows faster than N: the factor's fill).
const LINEAR_S: f64 = 1.5e-3;
/// Assembly and evaluation read results, no packing: about a millisecond.
const ANALYSIS_S: f64 = 0.01;

/// The expected cost of one task.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    /// Wall seconds on one core.
    pub seconds: f64,
    /// Peak resident memory (bytes).
    pub memory_bytes: u64,
}

/// The estimate of `task` of `spec`.
pub fn of(spec: &PipelineSpec, task: &Task) -> Estimate {
    let n = spec.prepare.particles as f64;
    let state = n as u64 * STATE_BYTES_PER_PARTICLE;
    let (seconds, copies) = match task.kind {
        // the gas's grid and the decompression's copies
        TaskKind::Prepare => (PREPARE_S * n, 5),
        TaskKind::Shear { end, .. } => {
            let step = spec.shear.strain_step.abs().max(1e-12);
            // from the chain's stretch below (a branch to a refined state
            // starts at a state at least as high: this bounds it)
            let start = spec
                .segment_ends()
                .into_iter()
                .filter(|&e| e < end)
                .fold(0.0, f64::max);
            let span = (end - start).max(0.0);
            (SHEAR_S * n * span * SHEAR_REFERENCE_STEP / step, 3)
        }
        // from the chain's stretch end below, one step and the window
        TaskKind::Fields { at } => {
            let step = spec.shear.strain_step.abs().max(1e-12);
            let start = spec
                .segment_ends()
                .into_iter()
                .filter(|&e| e <= at + 1e-9)
                .fold(0.0, f64::max);
            let span = (at - start).max(0.0) + spec.fields.window + 0.02;
            (SHEAR_S * n * span * SHEAR_REFERENCE_STEP / step, 5)
        }
        TaskKind::Reference { .. } => (REFERENCE_S * n, 3),
        TaskKind::Probe { .. } => (PROBE_S * n, 3),
        // the network's matrix and its LDL^T factor (measured: 5.3-6.0 s
        // for both branches at N = 4000, docs/linear-response.md)
        TaskKind::Linear { .. } => (LINEAR_S * n, 3),
        // the probes' results (a few kB each), not states
        TaskKind::Assemble { .. } => (ANALYSIS_S, 0),
        // the stretches' rows and the tensors
        TaskKind::Evaluate => (ANALYSIS_S, 1),
    };
    Estimate {
        seconds,
        memory_bytes: BASE_BYTES + copies * state,
    }
}

/// What a scheduler is asked for, from an estimate: four times the time (at
/// least 10 minutes, whole minutes) and twice the memory (at least 256 MiB,
/// whole MiB), for the spread between tasks of a kind and between machines.
pub fn request(e: &Estimate) -> (u64, u64) {
    let minutes = ((4.0 * e.seconds / 60.0).ceil() as u64).max(10);
    let mib = ((2 * e.memory_bytes).div_ceil(1 << 20)).max(256);
    (minutes, mib)
}
