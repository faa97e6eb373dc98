//! Pipeline files: TOML, every key documented with its default in
//! `pipelines/README.md`; unknown keys are errors.

use crate::stages::prepare::PrepareParams;
use crate::stages::shear::ShearParams;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A whole study: how to prepare, how to shear, which states to freeze.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineSpec {
    /// Name of the study; results go to `results/<name>/`.
    pub name: String,
    #[serde(default)]
    pub prepare: PrepareParams,
    #[serde(default)]
    pub shear: ShearParams,
    #[serde(default)]
    pub states: StatesSpec,
    #[serde(default)]
    pub log: LogSpec,
}

/// The frozen states along the shear.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StatesSpec {
    /// gamma/Delta0 values at which the relaxed state is stored.
    pub snapshots: Vec<f64>,
    /// The shear runs to this gamma/Delta0.
    pub until: f64,
    /// Longest stretch of shear stored as one checkpoint (gamma/Delta0):
    /// extending `until` reuses every stored stretch.
    pub segment: f64,
}

impl Default for StatesSpec {
    fn default() -> Self {
        Self {
            snapshots: vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
            until: 2.0,
            segment: 0.5,
        }
    }
}

/// What the MCAP logs carry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogSpec {
    /// Write the packing as a 3D scene every this many samples (0: never).
    pub scene_every: u64,
}

impl Default for LogSpec {
    fn default() -> Self {
        Self { scene_every: 25 }
    }
}

/// A pipeline file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: key `{key}` = {value}: {allowed}")]
    Invalid {
        path: String,
        key: String,
        value: String,
        allowed: String,
    },
}

impl PipelineSpec {
    pub fn load(path: &Path) -> Result<Self, SpecError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| SpecError::Read {
            path: shown.clone(),
            source,
        })?;
        let spec: PipelineSpec = toml::from_str(&text).map_err(|e| SpecError::Parse {
            path: shown.clone(),
            message: e.to_string().trim_end().to_string(),
        })?;
        spec.validate(&shown)?;
        Ok(spec)
    }

    /// Checks that name the key, the value and what is allowed.
    pub fn validate(&self, path: &str) -> Result<(), SpecError> {
        let invalid = |key: &str, value: String, allowed: &str| SpecError::Invalid {
            path: path.to_string(),
            key: key.to_string(),
            value,
            allowed: allowed.to_string(),
        };
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(invalid(
                "name",
                format!("{:?}", self.name),
                "letters, digits, '-' and '_' only",
            ));
        }
        let p = &self.prepare;
        if p.particles < 10 {
            return Err(invalid(
                "prepare.particles",
                p.particles.to_string(),
                "must be >= 10",
            ));
        }
        if !(p.pressure > 0.0 && p.pressure.is_finite()) {
            return Err(invalid(
                "prepare.pressure",
                p.pressure.to_string(),
                "must be > 0 (Pa)",
            ));
        }
        if !(p.radius > 0.0 && p.radius.is_finite()) {
            return Err(invalid(
                "prepare.radius",
                p.radius.to_string(),
                "must be > 0 (m)",
            ));
        }
        if !(p.friction >= 0.0 && p.friction.is_finite()) {
            return Err(invalid(
                "prepare.friction",
                p.friction.to_string(),
                "must be >= 0",
            ));
        }
        if !(p.material.poisson > -1.0 && p.material.poisson < 0.5) {
            return Err(invalid(
                "prepare.material.poisson",
                p.material.poisson.to_string(),
                "must lie in (-1, 0.5)",
            ));
        }
        if !(p.material.shear_modulus.is_finite() && p.material.shear_modulus > 0.0) {
            return Err(invalid(
                "prepare.material.shear_modulus",
                p.material.shear_modulus.to_string(),
                "must be > 0 (Pa)",
            ));
        }
        let e = &p.engine;
        if !(e.time_step_fraction > 0.0 && e.time_step_fraction <= 1.0) {
            return Err(invalid(
                "prepare.engine.time_step_fraction",
                e.time_step_fraction.to_string(),
                "must lie in (0, 1]",
            ));
        }
        let s = &self.shear;
        if !(s.strain_step < 0.0 && s.strain_step > -1e-3) {
            return Err(invalid(
                "shear.strain_step",
                s.strain_step.to_string(),
                "must lie in (-1e-3, 0): compressive",
            ));
        }
        if !(s.servo_gain > 0.0 && s.servo_gain <= 1.0) {
            return Err(invalid(
                "shear.servo_gain",
                s.servo_gain.to_string(),
                "must lie in (0, 1]",
            ));
        }
        let st = &self.states;
        if !(st.until > 0.0 && st.until <= 20.0) {
            return Err(invalid(
                "states.until",
                st.until.to_string(),
                "must lie in (0, 20] (gamma/Delta0)",
            ));
        }
        if !(st.segment.is_finite() && st.segment > 0.0) {
            return Err(invalid(
                "states.segment",
                st.segment.to_string(),
                "must be > 0 (gamma/Delta0)",
            ));
        }
        for &g in &st.snapshots {
            if !(g >= 0.0 && g <= st.until) {
                return Err(invalid(
                    "states.snapshots",
                    g.to_string(),
                    "each must lie in [0, states.until]",
                ));
            }
        }
        Ok(())
    }

    /// Ends of the stored stretches of shear, in gamma/Delta0: the snapshots,
    /// `until`, and multiples of `segment`, sorted, above 0.
    pub fn segment_ends(&self) -> Vec<f64> {
        let st = &self.states;
        let mut ends: Vec<f64> = st.snapshots.iter().copied().filter(|&g| g > 0.0).collect();
        ends.push(st.until);
        let mut k = 1.0;
        while k * st.segment < st.until {
            ends.push(k * st.segment);
            k += 1.0;
        }
        ends.sort_by(f64::total_cmp);
        ends.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
        ends
    }
}
