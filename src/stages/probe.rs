//! Strain probes of a frozen state (SPEC section 6): one affine strain
//! perturbation, all other strain components held (no servo), relaxed, and
//! the stress change measured against the same state relaxed to the same
//! tolerance. The tolerance follows the amplitude, so that the stress noise
//! stays far below the signal at 1e-8.

use super::prepare::relax_in_rounds;
use super::{PackingState, StageError};
use crate::physics::relax::{FireParams, FixedCell, RelaxCriteria, RelaxReport};
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

/// A strain component to perturb (index 1 is the compression axis).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Direction {
    #[serde(rename = "11")]
    E11,
    #[serde(rename = "22")]
    E22,
    #[serde(rename = "33")]
    E33,
    #[serde(rename = "12")]
    E12,
    #[serde(rename = "13")]
    E13,
}

impl Direction {
    pub const ALL: [Direction; 5] = [Self::E11, Self::E22, Self::E33, Self::E12, Self::E13];

    /// Zero-based (p, q) of the component.
    pub fn indices(self) -> (usize, usize) {
        match self {
            Self::E11 => (0, 0),
            Self::E22 => (1, 1),
            Self::E33 => (2, 2),
            Self::E12 => (0, 1),
            Self::E13 => (0, 2),
        }
    }

    pub fn is_shear(self) -> bool {
        matches!(self, Self::E12 | Self::E13)
    }

    /// The strain increment tensor for a signed increment `e`: dEps_pq (and
    /// dEps_qp = e for a shear component).
    pub fn strain(self, e: f64) -> Matrix3<f64> {
        let (p, q) = self.indices();
        let mut d = Matrix3::zeros();
        d[(p, q)] = e;
        d[(q, p)] = e;
        d
    }
}

/// Forward: the sign of the component's increment along the loading path
/// (11 compressive; lateral, the way the servo was moving it; shear, positive
/// by convention). Reverse: the opposite.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sign {
    Forward,
    Reverse,
}

/// How tightly probes and their reference are relaxed: the unbalanced-force
/// tolerance is `unbalanced_per_amplitude` x amplitude, capped at
/// `unbalanced_max` (at 1e-8 the stress change is ~1 Pa against ~2e5 Pa).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProbeParams {
    pub unbalanced_per_amplitude: f64,
    pub unbalanced_max: f64,
    /// Kinetic over elastic energy.
    pub kinetic: f64,
    pub max_iterations: u64,
    pub fire: FireParams,
}

impl Default for ProbeParams {
    fn default() -> Self {
        Self {
            unbalanced_per_amplitude: 0.1,
            unbalanced_max: 1e-4,
            kinetic: 1e-12,
            max_iterations: 200_000,
            fire: FireParams::default(),
        }
    }
}

impl ProbeParams {
    pub fn criteria(&self, amplitude: f64) -> RelaxCriteria {
        RelaxCriteria {
            unbalanced: (self.unbalanced_per_amplitude * amplitude).min(self.unbalanced_max),
            kinetic: self.kinetic,
            stress: f64::INFINITY,
            max_iterations: self.max_iterations,
        }
    }
}

/// The outcome of one probe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeResult {
    pub direction: Direction,
    pub sign: Sign,
    pub amplitude: f64,
    /// The signed strain increment imposed on the component.
    pub increment: f64,
    /// Stress change, total and its normal and tangential parts (Pa).
    pub dsigma: Matrix3<f64>,
    pub dsigma_normal: Matrix3<f64>,
    pub dsigma_tangential: Matrix3<f64>,
    pub reference: RelaxReport,
    pub probed: RelaxReport,
    pub contacts_before: usize,
    pub contacts_after: usize,
    pub sliding_before: usize,
    pub sliding_after: usize,
}

impl ProbeResult {
    /// A_ijpq = dSigma_ij / dEps_pq; for a shear probe (eps_pq = eps_qp = e)
    /// A_ijpq = dSigma_ij / (2 e).
    pub fn modulus(&self, i: usize, j: usize) -> f64 {
        let factor = if self.direction.is_shear() { 2.0 } else { 1.0 };
        self.dsigma[(i, j)] / (factor * self.increment)
    }

    pub fn converged(&self) -> bool {
        self.reference.converged && self.probed.converged
    }
}

/// Relax a frozen state at fixed cell to the tolerance of `amplitude`: the
/// reference every probe of that amplitude is measured against.
pub fn relax_reference(
    state: &PackingState,
    amplitude: f64,
    params: &ProbeParams,
) -> Result<(PackingState, RelaxReport), StageError> {
    check_amplitude(amplitude)?;
    let mut reference = state.clone();
    let r = relax_in_rounds(
        &mut reference.system,
        &params.criteria(amplitude),
        &params.fire,
        &mut FixedCell,
        |_, _| {},
    )?;
    Ok((reference, r))
}

/// One probe from a relaxed reference. `forward` is the sign (+1 or -1) of
/// the component's increment along the loading path.
pub fn probe(
    reference: &PackingState,
    reference_report: &RelaxReport,
    direction: Direction,
    sign: Sign,
    forward: f64,
    amplitude: f64,
    params: &ProbeParams,
) -> Result<ProbeResult, StageError> {
    check_amplitude(amplitude)?;
    let before = reference.system.stress();
    let contacts_before = reference.system.contact_count();
    let sliding_before = reference.system.sliding_count();
    let mut system = reference.system.clone();
    let increment = match sign {
        Sign::Forward => forward.signum() * amplitude,
        Sign::Reverse => -forward.signum() * amplitude,
    };
    system.apply_affine_strain(&direction.strain(increment))?;
    let probed = relax_in_rounds(
        &mut system,
        &params.criteria(amplitude),
        &params.fire,
        &mut FixedCell,
        |_, _| {},
    )?;
    let after = system.stress();
    Ok(ProbeResult {
        direction,
        sign,
        amplitude,
        increment,
        dsigma: after.total() - before.total(),
        dsigma_normal: after.normal - before.normal,
        dsigma_tangential: after.tangential - before.tangential,
        reference: *reference_report,
        probed,
        contacts_before,
        contacts_after: system.contact_count(),
        sliding_before,
        sliding_after: system.sliding_count(),
    })
}

fn check_amplitude(amplitude: f64) -> Result<(), StageError> {
    if amplitude > 0.0 && amplitude <= 0.1 {
        Ok(())
    } else {
        Err(StageError::Failed {
            stage: "probe",
            message: format!("amplitude = {amplitude}: must lie in (0, 0.1]"),
        })
    }
}
