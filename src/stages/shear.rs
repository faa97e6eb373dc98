//! Triaxial shear at constant pressure (SPEC section 5): axial strain steps,
//! each followed by relaxation while a servo moves the lateral cell lengths.

use super::prepare::relax_in_rounds;
use super::{Level, Monitor, Observables, PackingState, Sample, StageError};
use crate::physics::relax::{FireParams, RelaxCriteria, ServoMode, TriaxialServo};
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};
use shearband_params::{ParamError, require};

/// Which Delta0 estimate normalizes gamma (SPEC section 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Delta0Choice {
    /// 1.5 <delta>/R (the default).
    #[default]
    Overlap,
    /// Volumetric strain of stage 2.
    Stage2Volumetric,
    /// Isotropic decompression.
    Decompression,
}

impl Delta0Choice {
    /// The chosen estimate, of a preparation's three.
    pub fn of(self, estimates: &super::prepare::Delta0) -> f64 {
        match self {
            Delta0Choice::Overlap => estimates.overlap,
            Delta0Choice::Stage2Volumetric => estimates.stage2_volumetric,
            Delta0Choice::Decompression => estimates.decompression,
        }
    }
}

/// The largest deviator along a trajectory, and whether it is a peak.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    pub q_over_p0: f64,
    pub gamma_over_delta0: f64,
    /// The maximum lies well inside the sheared range: not in its last
    /// tenth, where q may still be rising.
    pub reached: bool,
}

impl Peak {
    /// The row of largest q/p0 of `rows` (a trajectory in order), None for
    /// no rows.
    pub fn of(rows: &[TrajectoryRow]) -> Option<Peak> {
        let peak = rows
            .iter()
            .max_by(|a, b| a.q_over_p0.total_cmp(&b.q_over_p0))?;
        let last = rows.last()?;
        Some(Peak {
            q_over_p0: peak.q_over_p0,
            gamma_over_delta0: peak.gamma_over_delta0,
            reached: peak.gamma_over_delta0 < 0.9 * last.gamma_over_delta0,
        })
    }

    /// gamma/Delta0 of the largest qT/p0 along `rows`.
    pub fn of_qt(rows: &[TrajectoryRow]) -> Option<f64> {
        rows.iter()
            .max_by(|a, b| a.qt_over_p0.total_cmp(&b.qt_over_p0))
            .map(|r| r.gamma_over_delta0)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShearParams {
    /// Axial strain increment per step (compressive, < 0).
    pub strain_step: f64,
    pub servo: ServoMode,
    /// Fraction of the servo's estimated correction applied per iteration.
    pub servo_gain: f64,
    /// Largest lateral strain per relaxation iteration.
    pub servo_max_strain: f64,
    pub relax: RelaxCriteria,
    pub fire: FireParams,
    pub delta0: Delta0Choice,
}

impl Default for ShearParams {
    fn default() -> Self {
        Self {
            // the paper's step is -4e-6; a quarter of it gives the tensor
            // within 0.3% and the onset within 0.01 of the tightest
            // protocol's, inside the seed-to-seed scatter, for 27% more
            // shear work than -2e-6, under 1% of a pipeline's work after
            // its preparation (docs/tradeoff.md, docs/results.md)
            strain_step: -1e-6,
            servo: ServoMode::MeanPressure,
            servo_gain: 0.5,
            servo_max_strain: 1e-5,
            relax: RelaxCriteria {
                unbalanced: 1e-3,
                kinetic: 1e-6,
                stress: 1e-3,
                max_iterations: 100_000,
            },
            fire: FireParams::default(),
            delta0: Delta0Choice::Overlap,
        }
    }
}

impl ShearParams {
    /// Every bound of the shear protocol, beside its field; keys relative to
    /// this table.
    pub fn validate(&self) -> Result<(), ParamError> {
        require(
            self.strain_step < 0.0 && self.strain_step > -1e-3,
            "strain_step",
            self.strain_step,
            "must lie in (-1e-3, 0): compressive",
        )?;
        require(
            self.servo_gain > 0.0 && self.servo_gain <= 1.0,
            "servo_gain",
            self.servo_gain,
            "must lie in (0, 1]",
        )?;
        self.fire.validate().map_err(|e| e.under("fire"))
    }
}

/// One row of the trajectory table (Figure 2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRow {
    pub step: u64,
    pub gamma: f64,
    pub gamma_over_delta0: f64,
    pub eps11: f64,
    pub eps22: f64,
    pub eps33: f64,
    pub eps_v: f64,
    pub q_over_p0: f64,
    pub qn_over_p0: f64,
    pub qt_over_p0: f64,
    pub p_over_p0: f64,
    pub phi: f64,
    pub z: f64,
    pub sliding_fraction: f64,
    pub relax_iterations: u64,
    pub unbalanced: f64,
    pub stress_error: f64,
    pub converged: bool,
}

impl TrajectoryRow {
    pub const CSV_HEADER: &'static str = "step,gamma,gamma_over_delta0,eps11,eps22,eps33,eps_v,q_over_p0,qn_over_p0,qt_over_p0,p_over_p0,phi,z,sliding_fraction,relax_iterations,unbalanced,stress_error,converged";

    pub fn csv(&self) -> String {
        format!(
            "{},{:e},{:.6},{:e},{:e},{:e},{:e},{:.6},{:.6},{:.6},{:.6},{:.6},{:.4},{:.4},{},{:.3e},{:.3e},{}",
            self.step,
            self.gamma,
            self.gamma_over_delta0,
            self.eps11,
            self.eps22,
            self.eps33,
            self.eps_v,
            self.q_over_p0,
            self.qn_over_p0,
            self.qt_over_p0,
            self.p_over_p0,
            self.phi,
            self.z,
            self.sliding_fraction,
            self.relax_iterations,
            self.unbalanced,
            self.stress_error,
            self.converged
        )
    }
}

/// A stretch of shear: the rows it added and the state it ended in.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ShearSegment {
    pub rows: Vec<TrajectoryRow>,
    pub state: PackingState,
    /// Steps whose relaxation hit its cap.
    pub unconverged_steps: u32,
}

/// Shear `start` until gamma / delta0 >= `until`.
pub fn shear(
    start: &PackingState,
    params: &ShearParams,
    p0: f64,
    delta0: f64,
    until: f64,
    monitor: &mut dyn Monitor,
) -> Result<ShearSegment, StageError> {
    params
        .validate()
        .map_err(|e| StageError::invalid("shear", e))?;
    if !(delta0 > 0.0 && delta0.is_finite()) {
        return Err(StageError::Failed {
            stage: "shear",
            message: format!("Delta0 = {delta0}: must be > 0 (check the prepared state)"),
        });
    }
    let mut state = start.clone();
    let new_servo =
        || TriaxialServo::new(params.servo, p0, params.servo_gain, params.servo_max_strain);
    new_servo()?;
    let mut rows = Vec::new();
    let mut unconverged = 0;
    let g0 = state.gamma() / delta0;
    let mut axial = Matrix3::zeros();
    axial[(0, 0)] = params.strain_step;
    while state.gamma() / delta0 < until - 1e-12 {
        state.system.apply_affine_strain(&axial)?;
        // A servo of its own for each step: what it remembers (its cached
        // stiffness) then depends on the step alone, not on where the
        // stretch it belongs to began, so a state does not depend on how
        // the shear is cut into stored stretches.
        let r = relax_in_rounds(
            &mut state.system,
            &params.relax,
            &params.fire,
            &mut new_servo()?,
            |_, _| {},
        )?;
        state.steps += 1;
        if !r.converged {
            unconverged += 1;
            monitor.event(
                Level::Warning,
                &format!(
                    "shear step {}: relaxation hit its cap ({} iterations), stress error {:.2e}",
                    state.steps, r.iterations, r.stress_error
                ),
            );
        }
        let obs = Observables::of(&state.system);
        let e = state.strain();
        let gamma = state.gamma();
        let row = TrajectoryRow {
            step: state.steps,
            gamma,
            gamma_over_delta0: gamma / delta0,
            eps11: e[0],
            eps22: e[1],
            eps33: e[2],
            eps_v: e.sum(),
            q_over_p0: obs.q / p0,
            qn_over_p0: obs.q_normal / p0,
            qt_over_p0: obs.q_tangential / p0,
            p_over_p0: obs.pressure / p0,
            phi: obs.phi,
            z: obs.z,
            sliding_fraction: obs.sliding_fraction,
            relax_iterations: r.iterations,
            unbalanced: r.unbalanced,
            stress_error: r.stress_error,
            converged: r.converged,
        };
        monitor.sample(
            &Sample {
                stage: "shear",
                step: state.steps,
                gamma: Some(gamma),
                gamma_over_delta0: Some(gamma / delta0),
                eps_v: Some(row.eps_v),
                p0,
                relax_iterations: r.iterations,
                observables: obs,
            },
            &state.system,
        );
        monitor.progress(((gamma / delta0 - g0) / (until - g0)).clamp(0.0, 1.0));
        rows.push(row);
    }
    Ok(ShearSegment {
        rows,
        state,
        unconverged_steps: unconverged,
    })
}

impl crate::store::Validate for ShearSegment {
    /// The end state, and the strain columns of the rows finite (the plan
    /// and the figures read gamma off them).
    fn validate(&self) -> Result<(), String> {
        self.state.validate().map_err(|e| format!("state: {e}"))?;
        for (k, row) in self.rows.iter().enumerate() {
            super::finite(&format!("rows[{k}].gamma"), row.gamma)?;
            super::finite(
                &format!("rows[{k}].gamma_over_delta0"),
                row.gamma_over_delta0,
            )?;
        }
        Ok(())
    }
}
