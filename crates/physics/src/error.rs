//! Errors of the engine: every one names the value that caused it.

use shearband_params::{ParamError, require};
use thiserror::Error;

/// What can go wrong in the engine. Input errors name the parameter, the value
/// and what is allowed; run-time errors say where (particle, pair) and when (step).
#[derive(Debug, Error, Clone, PartialEq)]
pub enum PhysicsError {
    #[error("invalid parameter: {0}")]
    InvalidParameter(#[from] ParamError),
    #[error("cell matrix is not invertible (det H = {det:e} m^3, cell lengths ~{scale:e} m)")]
    SingularCell { det: f64, scale: f64 },
    #[error(
        "cell too small for the neighbour cutoff: perpendicular width {width:e} m < 2 x cutoff {cutoff:e} m"
    )]
    CellTooSmall { width: f64, cutoff: f64 },
    #[error("non-finite {quantity} of particle {particle} at step {step}")]
    NonFinite {
        quantity: &'static str,
        particle: usize,
        step: u64,
    },
    #[error(
        "simulation unstable at step {step}: overlap delta/R* = {ratio:.3e} between particles {i} and {j} exceeds the limit {limit:.3e} (time step too large, or strain step too large)"
    )]
    ExcessiveOverlap {
        step: u64,
        i: usize,
        j: usize,
        ratio: f64,
        limit: f64,
    },
    #[error(
        "simulation unstable at step {step}: the {stepper} time step {fraction:.3} t_R exceeds the stability limit {limit_fraction:.3} t_R of the current contacts (2/omega_max of their stiffest vibration mode, which falls as the pressure rises, ~ p^(-1/6)); lower time_step_fraction"
    )]
    UnstableTimeStep {
        step: u64,
        /// Which step: velocity Verlet's, or the largest FIRE may take.
        stepper: &'static str,
        /// The step and the limit, in units of the Rayleigh time t_R.
        fraction: f64,
        limit_fraction: f64,
    },
    #[error(
        "servo lost its target: relative stress error {error:.3e} after {iterations} relaxation iterations (gain too high or target unreachable)"
    )]
    ServoLost { iterations: u64, error: f64 },
    #[error("particles {i} and {j} overlap at start by delta/R* = {ratio:.3e}")]
    InitialOverlap { i: usize, j: usize, ratio: f64 },
}

/// Check that `value` is finite and `ok`, otherwise the [`ParamError`] for
/// the key `name` (relative to the table of the struct checking it).
pub(crate) fn check(name: &str, value: f64, ok: bool, allowed: &str) -> Result<(), ParamError> {
    require(ok && value.is_finite(), name, value, allowed)
}
