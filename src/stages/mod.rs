//! The pipeline's stages, each a pure function from inputs and parameters to
//! outputs (no store, no files): prepare, shear (with its snapshots), probe,
//! assemble and evaluate, and the observables they share.

pub mod assemble;
pub mod evaluate;
pub mod fields;
pub mod linear;
pub mod prepare;
pub mod probe;
pub mod shear;

use crate::physics::System;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use shearband_params::ParamError;

/// A relaxed packing and the bookkeeping of its strain path.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PackingState {
    pub system: System,
    /// Cell lengths of the reference (prepared, isotropic) state: strains are
    /// Hencky strains eps_ii = ln(L_i / L_i,ref).
    pub reference_lengths: Vector3<f64>,
    /// Relaxation steps taken since the reference state (for the log's clock).
    pub steps: u64,
}

impl PackingState {
    /// Diagonal Hencky strains (tension positive).
    pub fn strain(&self) -> Vector3<f64> {
        let l = self.system.cell().lengths();
        Vector3::from_fn(|k, _| (l[k] / self.reference_lengths[k]).ln())
    }

    /// gamma = (eps22 + eps33)/4 - eps11/2, > 0 in axial compression.
    pub fn gamma(&self) -> f64 {
        let e = self.strain();
        (e[1] + e[2]) / 4.0 - e[0] / 2.0
    }
}

/// What a user reads off a state: stresses normalized by p0 and fabric.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Observables {
    /// Mean pressure (Pa).
    pub pressure: f64,
    pub q: f64,
    pub q_normal: f64,
    pub q_tangential: f64,
    /// Solid fraction.
    pub phi: f64,
    /// Mean contacts per particle, rattlers included.
    pub z: f64,
    /// Fraction of contacts at the Coulomb limit.
    pub sliding_fraction: f64,
    /// Kinetic energy (J) and unbalanced-force ratio.
    pub kinetic_energy: f64,
    pub unbalanced: f64,
}

impl Observables {
    pub fn of(system: &System) -> Self {
        let stress = system.stress();
        let contacts = system.contact_count();
        Self {
            pressure: stress.pressure(),
            q: stress.q(),
            q_normal: stress.q_normal(),
            q_tangential: stress.q_tangential(),
            phi: system.particles().solid_volume() / system.cell().volume(),
            z: 2.0 * contacts as f64 / system.len() as f64,
            sliding_fraction: if contacts > 0 {
                system.sliding_count() as f64 / contacts as f64
            } else {
                0.0
            },
            kinetic_energy: system.kinetic_energy(),
            unbalanced: system.unbalanced_force_ratio(),
        }
    }
}

/// Mean contacts per particle of the force-bearing network: particles with
/// fewer than `min_contacts` contacts are removed, repeatedly (removing one
/// lowers its neighbours' counts; `physics::packing::load_bearing`), and Z
/// is counted over the rest. Returns (Z, number of rattlers).
pub fn coordination_without_rattlers(system: &System, min_contacts: u32) -> (f64, usize) {
    let n = system.len();
    let pairs: Vec<(u32, u32)> = system.contacts().map(|(i, j, _)| (i, j)).collect();
    let keep = crate::physics::packing::load_bearing(n, &pairs, min_contacts as usize);
    let kept = keep.iter().filter(|&&k| k).count();
    let contacts = pairs
        .iter()
        .filter(|&&(i, j)| keep[i as usize] && keep[j as usize])
        .count();
    let z = if kept > 0 {
        2.0 * contacts as f64 / kept as f64
    } else {
        0.0
    };
    (z, n - kept)
}

/// Why a stage failed.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    #[error(transparent)]
    Physics(#[from] crate::physics::PhysicsError),
    #[error("{stage}: {message}")]
    Failed {
        stage: &'static str,
        message: String,
    },
    /// A parameter of the stage outside its bounds (its key relative to the
    /// stage's parameter table).
    #[error("{stage}: {error}")]
    Invalid {
        stage: &'static str,
        error: ParamError,
    },
}

impl StageError {
    pub fn invalid(stage: &'static str, error: ParamError) -> Self {
        StageError::Invalid { stage, error }
    }
}

/// Severity of a stage event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Level {
    Info,
    Warning,
    Error,
}

/// One point of a stage's time series.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    pub stage: &'static str,
    /// Relaxation steps since the stage started (the log's clock).
    pub step: u64,
    pub gamma: Option<f64>,
    pub gamma_over_delta0: Option<f64>,
    pub eps_v: Option<f64>,
    pub p0: f64,
    pub relax_iterations: u64,
    pub observables: Observables,
}

/// An observer of a running stage: logs and progress. It never changes results.
pub trait Monitor {
    fn sample(&mut self, _sample: &Sample, _system: &System) {}
    fn event(&mut self, _level: Level, _message: &str) {}
    /// Fraction of the stage done, in [0, 1], when it can be told.
    fn progress(&mut self, _fraction: f64) {}
    /// A field frame, once computed (its log draws it).
    fn field_frame(&mut self, _frame: &fields::FieldFrame) {}
}

/// A monitor that ignores everything.
pub struct Silent;
impl Monitor for Silent {}

/// A finite number, or what is wrong with it.
pub(crate) fn finite(name: &str, x: f64) -> Result<(), String> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(format!("{name} = {x} is not finite"))
    }
}

impl crate::store::Validate for PackingState {
    /// The system ([`System::validate`]) and reference lengths finite and > 0
    /// (strains are logarithms of ratios to them).
    fn validate(&self) -> Result<(), String> {
        self.system.validate().map_err(|e| format!("system: {e}"))?;
        if !self
            .reference_lengths
            .iter()
            .all(|&l| l.is_finite() && l > 0.0)
        {
            return Err(format!(
                "reference lengths {:?} are not finite and positive",
                self.reference_lengths.as_slice()
            ));
        }
        Ok(())
    }
}
