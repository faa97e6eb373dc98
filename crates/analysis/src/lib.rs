//! Post-processing of probe results (SPEC sections 6 and 7): the stiffness
//! plateau of an amplitude sweep, and the acoustic-tensor localization test.
//!
//! Everything here is a pure function of its inputs; SI units (Pa for moduli,
//! strains dimensionless, angles in degrees unless a name says otherwise).

/// Version of the post-processing (plateaus, assembly, the localization
/// test), part of the keys of the assemble and evaluate tasks: bump it when
/// their results would change. Kept apart from the physics version so that a
/// change here reruns no simulation.
pub const ANALYSIS_VERSION: u32 = 4;

pub mod acoustic;
pub mod band;
pub mod plateau;

use thiserror::Error;

/// Bad input to an analysis function (a parameter out of range or a sweep that
/// breaks its stated preconditions). Nothing is silently clamped.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AnalysisError {
    #[error("invalid parameter: {0}")]
    InvalidParameter(#[from] shearband_params::ParamError),
    #[error("invalid input: {0}")]
    InvalidInput(String),
}
