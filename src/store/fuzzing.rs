//! What the fuzz targets (`fuzz/`, cargo-afl) and the test suite's replay of
//! their corpus (`tests/store_trust.rs`) run on one input: decode it as a
//! stored kind, validate it, and use what validates the way the pipeline
//! would (a system is evaluated: the unchecked AVX-512 kernel and gather).
//! Any input may be refused; none may crash.

use serde::de::DeserializeOwned;

use super::{Validate, codec, parse_manifest};
use crate::stages::PackingState;
use crate::stages::assemble::{PlateauChoice, StateTensor};
use crate::stages::evaluate::Report;
use crate::stages::fields::FieldFrame;
use crate::stages::linear::LinearTensor;
use crate::stages::prepare::Prepared;
use crate::stages::probe::{ProbeResult, Reference};
use crate::stages::shear::ShearSegment;

/// The stored kinds, in the order the first input byte selects them.
pub const KINDS: [&str; 8] = [
    "prepare",
    "shear",
    "reference",
    "probe",
    "assemble",
    "evaluate",
    "linear",
    "fields",
];

/// What became of an input.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// Empty input: no kind byte.
    Empty,
    /// The codec refused it (frame or bincode, within its limit).
    NotDecoded(String),
    /// It decoded but [`Validate`] refused it.
    Invalid(String),
    /// It decoded, validated and was used.
    Used,
}

/// Decode `data[1..]` (an object file: header and payload) as the kind
/// `KINDS[data[0] % KINDS.len()]`, validate it, and use it if valid.
pub fn decode_and_use(data: &[u8]) -> Outcome {
    let Some((&kind, bytes)) = data.split_first() else {
        return Outcome::Empty;
    };
    decode_kind(KINDS[kind as usize % KINDS.len()], bytes)
}

/// [`decode_and_use`] with the kind named (one of [`KINDS`]).
pub fn decode_kind(kind: &str, bytes: &[u8]) -> Outcome {
    match kind {
        "prepare" => check::<Prepared>(bytes, |p| use_state(p.state)),
        "shear" => check::<ShearSegment>(bytes, |s| use_state(s.state)),
        "reference" => check::<Reference>(bytes, |r| use_state(r.state)),
        "probe" => check::<ProbeResult>(bytes, |r| {
            for i in 0..3 {
                for j in 0..3 {
                    let _ = r.modulus(i, j);
                }
            }
        }),
        "linear" => check::<LinearTensor>(bytes, |t| {
            for r in &t.responses {
                let _ = r.modulus(0, 1, 0, 1);
            }
        }),
        "assemble" => check::<StateTensor>(bytes, |t| {
            for sweep in &t.sweeps {
                for choice in [
                    PlateauChoice::Elastic,
                    PlateauChoice::Inelastic,
                    PlateauChoice::AtReference,
                ] {
                    let _ = sweep.plateau_points(choice);
                    let _ = sweep.plateau_value(choice);
                }
            }
        }),
        "evaluate" => check::<Report>(bytes, |_| {}),
        // what the results writer does with a frame: its files
        "fields" => check::<FieldFrame>(bytes, |f| {
            let _ = crate::report::vtk::particles_vtu(&f);
            let _ = crate::report::vtk::contacts_vtp(&f);
            let _ = crate::pipeline::monitor::field_sample(&f);
        }),
        other => panic!("unknown kind {other:?}"),
    }
}

fn check<T: DeserializeOwned + Validate>(bytes: &[u8], use_it: impl FnOnce(T)) -> Outcome {
    match codec::decode::<T>(bytes) {
        Err(e) => Outcome::NotDecoded(e.to_string()),
        Ok(v) => match v.validate() {
            Err(e) => Outcome::Invalid(e),
            Ok(()) => {
                use_it(v);
                Outcome::Used
            }
        },
    }
}

/// What the pipeline does with a restored state before stepping it: a
/// force evaluation (kernel and gather), the stress and the observables.
fn use_state(mut state: PackingState) {
    let _ = state.gamma();
    let system = &mut state.system;
    let _ = system.refresh();
    let _ = system.stress();
    let _ = system.elastic_energy();
    let _ = system.contacts_per_particle();
    let _ = system.sliding_count();
    let _ = system.unbalanced_force_ratio();
    let _ = system.max_overlap_ratio();
    // steps: kick and drift, a neighbour-list rebuild when due, the kernel
    let _ = system.run(2);
}

/// Parse a manifest as the store does, and check and re-encode what parses.
pub fn read_manifest(data: &[u8]) -> Option<super::Manifest> {
    let m = parse_manifest(data).ok()?;
    let _ = m.check();
    let _ = serde_json::to_vec_pretty(&m);
    Some(m)
}
