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
use shearband_params::{ParamError, require};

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

    /// "11", "22", "33", "12" or "13", as in pipeline files.
    pub fn label(self) -> &'static str {
        match self {
            Self::E11 => "11",
            Self::E22 => "22",
            Self::E33 => "33",
            Self::E12 => "12",
            Self::E13 => "13",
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
    /// Every bound of the probes' relaxation, beside its field; keys
    /// relative to this table.
    pub fn validate(&self) -> Result<(), ParamError> {
        let u = self.unbalanced_per_amplitude;
        require(
            u > 0.0 && u.is_finite(),
            "unbalanced_per_amplitude",
            u,
            "must be > 0",
        )?;
        let m = self.unbalanced_max;
        require(m > 0.0 && m.is_finite(), "unbalanced_max", m, "must be > 0")?;
        require(
            self.max_iterations >= 1,
            "max_iterations",
            self.max_iterations,
            "must be >= 1",
        )?;
        self.fire.validate().map_err(|e| e.under("fire"))
    }

    pub fn criteria(&self, amplitude: f64) -> RelaxCriteria {
        RelaxCriteria {
            unbalanced: (self.unbalanced_per_amplitude * amplitude).min(self.unbalanced_max),
            kinetic: self.kinetic,
            stress: f64::INFINITY,
            max_iterations: self.max_iterations,
        }
    }
}

/// The sign (+1 or -1) of each strain component's increment along the
/// loading path at a state (SPEC 6): 11 is compressive (-1); 22 and 33 follow
/// the lateral strain the servo was applying over the last steps before the
/// snapshot (+1, extension, at the isotropic state, where compression at
/// constant mean pressure starts); shear components are +1 by convention.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ForwardSigns {
    pub e11: f64,
    pub e22: f64,
    pub e33: f64,
    pub e12: f64,
    pub e13: f64,
}

impl ForwardSigns {
    /// Steps over which the lateral strain rate is read (the servo's last
    /// increments fluctuate; a short window gives the trend).
    pub const WINDOW: usize = 5;

    /// Signs at the isotropic state, before any shear.
    pub const ISOTROPIC: ForwardSigns = ForwardSigns {
        e11: -1.0,
        e22: 1.0,
        e33: 1.0,
        e12: 1.0,
        e13: 1.0,
    };

    /// Signs at the end of a shear trajectory, from its last rows
    /// `(eps11, eps22, eps33)`; the isotropic signs when it is empty.
    pub fn from_strains(rows: &[[f64; 3]]) -> Self {
        let Some(last) = rows.last() else {
            return Self::ISOTROPIC;
        };
        let first = rows[rows.len().saturating_sub(Self::WINDOW + 1)];
        // a component that did not move keeps the isotropic convention
        let sign = |k: usize, default: f64| {
            let d = last[k] - first[k];
            if d == 0.0 { default } else { d.signum() }
        };
        Self {
            e11: sign(0, -1.0),
            e22: sign(1, 1.0),
            e33: sign(2, 1.0),
            e12: 1.0,
            e13: 1.0,
        }
    }

    /// Signs at the end of the trajectory `rows` that led to a state (the
    /// isotropic signs for none: the prepared state).
    pub fn along(rows: &[super::shear::TrajectoryRow]) -> Self {
        let strains: Vec<[f64; 3]> = rows.iter().map(|r| [r.eps11, r.eps22, r.eps33]).collect();
        Self::from_strains(&strains)
    }

    pub fn of(&self, direction: Direction) -> f64 {
        match direction {
            Direction::E11 => self.e11,
            Direction::E22 => self.e22,
            Direction::E33 => self.e33,
            Direction::E12 => self.e12,
            Direction::E13 => self.e13,
        }
    }
}

/// A frozen state relaxed at fixed cell to the tightest probe tolerance: the
/// common starting point and reference of every probe of the state.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Reference {
    pub state: PackingState,
    pub report: RelaxReport,
    pub forward: ForwardSigns,
    /// Stress of the relaxed reference (Pa, tension positive).
    pub stress: Matrix3<f64>,
}

/// Contacts that changed between the reference and the relaxed probe.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ContactChanges {
    pub opened: usize,
    pub closed: usize,
    pub started_sliding: usize,
    pub stopped_sliding: usize,
}

impl std::fmt::Display for ContactChanges {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "contacts opened {}, closed {}, started sliding {}, stopped sliding {}",
            self.opened, self.closed, self.started_sliding, self.stopped_sliding
        )
    }
}

impl ContactChanges {
    /// Compare two sorted lists of (i, j, sliding) (see `System::contact_states`).
    pub fn between(before: &[(u32, u32, bool)], after: &[(u32, u32, bool)]) -> Self {
        let mut c = Self::default();
        let (mut a, mut b) = (0, 0);
        while a < before.len() || b < after.len() {
            let ka = before.get(a).map(|x| (x.0, x.1));
            let kb = after.get(b).map(|x| (x.0, x.1));
            match (ka, kb) {
                (Some(x), Some(y)) if x == y => {
                    match (before[a].2, after[b].2) {
                        (false, true) => c.started_sliding += 1,
                        (true, false) => c.stopped_sliding += 1,
                        _ => {}
                    }
                    a += 1;
                    b += 1;
                }
                (Some(x), Some(y)) if x < y => {
                    c.closed += 1;
                    a += 1;
                }
                (Some(_), None) => {
                    c.closed += 1;
                    a += 1;
                }
                _ => {
                    c.opened += 1;
                    b += 1;
                }
            }
        }
        c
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
    /// Unbalanced-force ratio right after the affine strain, before relaxing.
    pub unbalanced_start: f64,
    pub reference: RelaxReport,
    pub probed: RelaxReport,
    pub contacts_before: usize,
    pub contacts_after: usize,
    pub sliding_before: usize,
    pub sliding_after: usize,
    pub changes: ContactChanges,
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

/// Relax a frozen state at fixed cell to the tolerance of `amplitude` (the
/// smallest of the sweep): the reference its probes start from and are
/// measured against. A tighter reference than a probe needs only removes
/// noise: the error of a probe is its own residual, which scales with it.
pub fn relax_reference(
    state: &PackingState,
    amplitude: f64,
    forward: ForwardSigns,
    params: &ProbeParams,
) -> Result<Reference, StageError> {
    check_amplitude(amplitude)?;
    params
        .validate()
        .map_err(|e| StageError::invalid("probe", e))?;
    let mut relaxed = state.clone();
    let report = relax_in_rounds(
        &mut relaxed.system,
        &params.criteria(amplitude),
        &params.fire,
        &mut FixedCell,
        |_, _| {},
    )?;
    let stress = relaxed.system.stress().total();
    Ok(Reference {
        state: relaxed,
        report,
        forward,
        stress,
    })
}

/// One probe from a relaxed reference: the component `direction` is strained
/// by `amplitude` in the direction `sign` (relative to the loading path) and
/// the packing relaxed at fixed cell to the amplitude's tolerance.
/// `on_round` sees the system after every round of relaxation (for logs).
pub fn probe(
    reference: &Reference,
    direction: Direction,
    sign: Sign,
    amplitude: f64,
    params: &ProbeParams,
    on_round: impl FnMut(&crate::physics::System, &RelaxReport),
) -> Result<ProbeResult, StageError> {
    check_amplitude(amplitude)?;
    let start = &reference.state.system;
    let before = start.stress();
    let states_before = start.contact_states();
    let forward = reference.forward.of(direction);
    let mut system = start.clone();
    let increment = match sign {
        Sign::Forward => forward.signum() * amplitude,
        Sign::Reverse => -forward.signum() * amplitude,
    };
    system.apply_affine_strain(&direction.strain(increment))?;
    let unbalanced_start = system.unbalanced_force_ratio();
    let probed = relax_in_rounds(
        &mut system,
        &params.criteria(amplitude),
        &params.fire,
        &mut FixedCell,
        on_round,
    )?;
    let after = system.stress();
    let states_after = system.contact_states();
    let sliding = |s: &[(u32, u32, bool)]| s.iter().filter(|c| c.2).count();
    Ok(ProbeResult {
        direction,
        sign,
        amplitude,
        increment,
        dsigma: after.total() - before.total(),
        dsigma_normal: after.normal - before.normal,
        dsigma_tangential: after.tangential - before.tangential,
        unbalanced_start,
        reference: reference.report,
        probed,
        contacts_before: states_before.len(),
        contacts_after: states_after.len(),
        sliding_before: sliding(&states_before),
        sliding_after: sliding(&states_after),
        changes: ContactChanges::between(&states_before, &states_after),
    })
}

/// The sweep's amplitudes: log-spaced from `min` to `max` (both included
/// when `max / min` is a whole number of steps), `per_decade` per decade,
/// rounded to three significant digits so that they read well and hash the
/// same on every platform.
pub fn amplitudes(min: f64, max: f64, per_decade: u32) -> Vec<f64> {
    let decades = (max / min).log10();
    let steps = (decades * per_decade as f64 + 1e-9).floor() as i64;
    (0..=steps)
        .map(|k| {
            let a = min * 10f64.powf(k as f64 / per_decade as f64);
            format!("{a:.2e}").parse::<f64>().expect("formatted float")
        })
        .collect()
}

pub fn check_amplitude(amplitude: f64) -> Result<(), StageError> {
    if amplitude > 0.0 && amplitude <= 0.1 {
        Ok(())
    } else {
        Err(StageError::Failed {
            stage: "probe",
            message: format!("amplitude = {amplitude}: must lie in (0, 0.1]"),
        })
    }
}

impl crate::store::Validate for Reference {
    /// The relaxed state and its stress, finite.
    fn validate(&self) -> Result<(), String> {
        self.state.validate().map_err(|e| format!("state: {e}"))?;
        crate::physics::neighbor::first_non_finite("stress", self.stress.iter())
    }
}

impl crate::store::Validate for ProbeResult {
    /// A finite positive amplitude, a finite non-zero increment (moduli are
    /// divided by it) and finite stress changes.
    fn validate(&self) -> Result<(), String> {
        use crate::physics::neighbor::first_non_finite;
        if !(self.amplitude.is_finite() && self.amplitude > 0.0) {
            return Err(format!(
                "amplitude = {} is not finite and > 0",
                self.amplitude
            ));
        }
        if !(self.increment.is_finite() && self.increment != 0.0) {
            return Err(format!(
                "increment = {} is not finite and non-zero",
                self.increment
            ));
        }
        first_non_finite("dsigma", self.dsigma.iter())?;
        first_non_finite("dsigma_normal", self.dsigma_normal.iter())?;
        first_non_finite("dsigma_tangential", self.dsigma_tangential.iter())
    }
}
