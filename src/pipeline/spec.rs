//! Pipeline files: TOML, every key documented with its default in
//! `pipelines/README.md`; unknown keys are errors.

use crate::analysis::plateau::PlateauParams;
use crate::stages::assemble::PlateauChoice;
use crate::stages::prepare::PrepareParams;
use crate::stages::probe::{Direction, ProbeParams, Sign};
use crate::stages::shear::ShearParams;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A whole study: how to prepare, how to shear, which states to freeze.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineSpec {
    /// Name of the study; results go to `results/<name>/`.
    pub name: String,
    /// A preset of the speed/accuracy knobs; keys set in the file win.
    #[serde(default)]
    pub quality: Quality,
    #[serde(default)]
    pub prepare: PrepareParams,
    #[serde(default)]
    pub shear: ShearParams,
    #[serde(default)]
    pub states: StatesSpec,
    #[serde(default)]
    pub probe: ProbeSpec,
    #[serde(default)]
    pub analysis: AnalysisSpec,
    #[serde(default)]
    pub log: LogSpec,
    /// `prepare.seeds`: the seeds of an ensemble, each running the whole
    /// chain with `prepare.seed` set to it (empty: the one `prepare.seed`).
    /// Read from the file, not part of any task's key: each seed's
    /// pipeline has its own `prepare.seed`.
    #[serde(skip)]
    pub seeds: Vec<u64>,
}

/// The probe sweep run at every frozen state (SPEC 6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProbeSpec {
    /// Strain components probed: any of "11", "22", "33", "12", "13" (an
    /// empty list runs no probes, and no tensor or localization).
    pub directions: Vec<Direction>,
    /// "forward" (along the loading path, the paper's) and/or "reverse".
    pub signs: Vec<Sign>,
    /// Smallest and largest amplitude of the sweep, in (0, 0.1].
    pub amplitude_min: f64,
    pub amplitude_max: f64,
    /// Log-spaced amplitudes per decade.
    pub per_decade: u32,
    /// Relaxation of probes and of their reference (tolerance rule).
    pub relax: ProbeParams,
}

impl Default for ProbeSpec {
    fn default() -> Self {
        Self {
            directions: Direction::ALL.to_vec(),
            signs: vec![Sign::Forward],
            amplitude_min: 1e-8,
            amplitude_max: 1e-3,
            per_decade: 3,
            relax: ProbeParams::default(),
        }
    }
}

impl ProbeSpec {
    pub fn amplitudes(&self) -> Vec<f64> {
        crate::stages::probe::amplitudes(self.amplitude_min, self.amplitude_max, self.per_decade)
    }
}

/// Plateaus, the acoustic tensor and the figures: changing these recomputes
/// only the assemble and evaluate tasks, never a probe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AnalysisSpec {
    pub plateau: PlateauParams,
    /// What feeds the acoustic tensor: "inelastic" (default), "elastic" or
    /// "at_reference" (each sweep read at the reference amplitude, the
    /// paper's stated practice).
    pub plateau_used: PlateauChoice,
    /// |T1|, |T2| below this fraction of the squared largest modulus is the
    /// isotropic degeneracy (no band, discriminant 0).
    pub isotropy_rel_tol: f64,
    /// |D| below this fraction of T2^2 + 4|T1 T3| counts as D = 0.
    pub double_root_rel_tol: f64,
    /// gamma/Delta0 of the state shown in Figure 3 (the nearest snapshot).
    pub figure3_state: f64,
}

impl Default for AnalysisSpec {
    fn default() -> Self {
        let l = crate::analysis::acoustic::LocalizationParams::default();
        Self {
            plateau: PlateauParams::default(),
            plateau_used: PlateauChoice::Inelastic,
            isotropy_rel_tol: l.isotropy_rel_tol,
            double_root_rel_tol: l.double_root_rel_tol,
            figure3_state: 0.4,
        }
    }
}

/// Presets of the knobs that trade speed for accuracy (docs/tradeoff.md has
/// the measurements behind them). A preset only fills keys the file leaves
/// out: any knob can still be set by hand.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Quality {
    Fast,
    #[default]
    Default,
    Accurate,
}

impl Quality {
    /// The preset's keys, as pipeline TOML.
    pub fn preset(self) -> &'static str {
        match self {
            // the paper's strain step, 3x looser relaxations
            Quality::Fast => {
                "[shear]\nstrain_step = -4e-6\n[shear.relax]\nunbalanced = 3e-3\n\
                 [probe.relax]\nunbalanced_per_amplitude = 0.3\nunbalanced_max = 3e-4\n"
            }
            Quality::Default => "",
            // half the strain step, 3x tighter relaxations
            Quality::Accurate => {
                "[shear]\nstrain_step = -1e-6\n[shear.relax]\nunbalanced = 3e-4\nstress = 3e-4\n\
                 [probe.relax]\nunbalanced_per_amplitude = 0.03\nunbalanced_max = 3e-5\n"
            }
        }
    }
}

/// Fill the keys of `preset` that `user` lacks, recursively (tables merge;
/// a value the user set is kept).
fn fill_missing(user: &mut toml::Table, preset: &toml::Table) {
    for (k, v) in preset {
        match (user.get_mut(k), v) {
            (None, _) => {
                user.insert(k.clone(), v.clone());
            }
            (Some(toml::Value::Table(u)), toml::Value::Table(p)) => fill_missing(u, p),
            _ => {}
        }
    }
}

/// Stage 1 of the preparation stops compressing at "pressure ~ 0": a missing
/// `prepare.stage1_pressure_cap` means p0 / 20 of the file's own p0 (1e4 Pa
/// at the default 200 kPa), so a pipeline that only changes the pressure
/// keeps a cap below it.
fn default_stage1_cap(table: &mut toml::Table) {
    let Some(toml::Value::Table(prepare)) = table.get_mut("prepare") else {
        return;
    };
    if prepare.contains_key("stage1_pressure_cap") {
        return;
    }
    let pressure = match prepare.get("pressure") {
        Some(toml::Value::Float(p)) => *p,
        Some(toml::Value::Integer(p)) => *p as f64,
        // absent or malformed: the stage default (or the parse error) stands
        _ => return,
    };
    prepare.insert(
        "stage1_pressure_cap".into(),
        toml::Value::Float(pressure / 20.0),
    );
}

/// Lay `over` on `base`: its values replace base's, tables merge.
pub fn overlay(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => overlay(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

/// Every stage's defaults as a TOML table (what a pipeline file's missing
/// keys mean).
fn stage_defaults() -> toml::Table {
    #[derive(Serialize)]
    struct Defaults {
        prepare: PrepareParams,
        shear: ShearParams,
        states: StatesSpec,
        probe: ProbeSpec,
        analysis: AnalysisSpec,
        log: LogSpec,
    }
    toml::Table::try_from(Defaults {
        prepare: PrepareParams::default(),
        shear: ShearParams::default(),
        states: StatesSpec::default(),
        probe: ProbeSpec::default(),
        analysis: AnalysisSpec::default(),
        log: LogSpec::default(),
    })
    .expect("the defaults serialize to TOML")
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
    /// After the states above are evaluated, add states by bisection between
    /// the last one without a band and the first with one, until they are
    /// at most `onset_bracket` apart.
    pub refine_onset: bool,
    /// Widest bracket of the onset the refinement leaves (gamma/Delta0).
    pub onset_bracket: f64,
}

impl Default for StatesSpec {
    fn default() -> Self {
        Self {
            snapshots: vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
            until: 2.0,
            segment: 0.5,
            refine_onset: false,
            onset_bracket: 0.02,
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
        Self::load_with(path, &toml::Table::new())
    }

    /// Load a pipeline file with `overrides` laid over it (their keys win,
    /// tables merge): a variant of a study.
    pub fn load_with(path: &Path, overrides: &toml::Table) -> Result<Self, SpecError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| SpecError::Read {
            path: shown.clone(),
            source,
        })?;
        let parse_error = |e: &dyn std::fmt::Display| SpecError::Parse {
            path: shown.clone(),
            message: e.to_string().trim_end().to_string(),
        };
        let mut table: toml::Table = text.parse().map_err(|e| parse_error(&e))?;
        overlay(&mut table, overrides);
        let seeds = take_seeds(&mut table, &shown)?;
        let quality = match table.get("quality") {
            None => Quality::Default,
            Some(q) => Quality::deserialize(q.clone()).map_err(|_| SpecError::Invalid {
                path: shown.clone(),
                key: "quality".into(),
                value: q.to_string(),
                allowed: "one of \"fast\", \"default\", \"accurate\"".into(),
            })?,
        };
        let preset: toml::Table = quality.preset().parse().expect("presets are valid TOML");
        fill_missing(&mut table, &preset);
        default_stage1_cap(&mut table);
        // A key missing from a nested table takes the default of the stage
        // that owns it (shear.relax.kinetic is 1e-6, not RelaxCriteria's own
        // default), so fill from the stages' defaults before deserializing.
        fill_missing(&mut table, &stage_defaults());
        let mut spec = PipelineSpec::deserialize(table).map_err(|e| parse_error(&e))?;
        spec.seeds = seeds;
        spec.validate(&shown)?;
        Ok(spec)
    }

    /// The seeds this pipeline runs: `prepare.seeds`, or the one
    /// `prepare.seed`.
    pub fn seed_list(&self) -> Vec<u64> {
        if self.seeds.is_empty() {
            vec![self.prepare.seed]
        } else {
            self.seeds.clone()
        }
    }

    /// Whether this is an ensemble (`prepare.seeds` given).
    pub fn is_ensemble(&self) -> bool {
        !self.seeds.is_empty()
    }

    /// The pipeline of one seed of an ensemble: `prepare.seed` set, named
    /// `<name>-seed<seed>`; every other key as in this one.
    pub fn for_seed(&self, seed: u64) -> PipelineSpec {
        let mut spec = self.clone();
        spec.prepare.seed = seed;
        spec.seeds = Vec::new();
        spec.name = format!("{}-seed{seed}", self.name);
        spec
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
        if !(p.stage1_pressure_cap > 0.0 && p.stage1_pressure_cap < p.pressure) {
            return Err(invalid(
                "prepare.stage1_pressure_cap",
                p.stage1_pressure_cap.to_string(),
                &format!("must lie in (0, prepare.pressure = {}) Pa", p.pressure),
            ));
        }
        if let Some(pc) = p.stage1_compaction_pressure
            && !(pc > p.stage1_pressure_cap && pc.is_finite())
        {
            return Err(invalid(
                "prepare.stage1_compaction_pressure",
                pc.to_string(),
                &format!(
                    "must be above prepare.stage1_pressure_cap = {} Pa",
                    p.stage1_pressure_cap
                ),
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
        if !(st.onset_bracket.is_finite() && st.onset_bracket >= 1e-4 && st.onset_bracket <= 1.0) {
            return Err(invalid(
                "states.onset_bracket",
                st.onset_bracket.to_string(),
                "must lie in [1e-4, 1] (gamma/Delta0)",
            ));
        }
        let pr = &self.probe;
        for (key, a) in [
            ("probe.amplitude_min", pr.amplitude_min),
            ("probe.amplitude_max", pr.amplitude_max),
        ] {
            if !(a > 0.0 && a <= 0.1) {
                return Err(invalid(key, a.to_string(), "must lie in (0, 0.1]"));
            }
        }
        if pr.amplitude_max < pr.amplitude_min {
            return Err(invalid(
                "probe.amplitude_max",
                pr.amplitude_max.to_string(),
                "must be >= probe.amplitude_min",
            ));
        }
        if !(1..=20).contains(&pr.per_decade) {
            return Err(invalid(
                "probe.per_decade",
                pr.per_decade.to_string(),
                "must lie in 1..=20",
            ));
        }
        if !pr.directions.is_empty() && pr.signs.is_empty() {
            return Err(invalid(
                "probe.signs",
                "[]".into(),
                "at least one of \"forward\", \"reverse\" when directions are probed",
            ));
        }
        let r = &pr.relax;
        if !(r.unbalanced_per_amplitude > 0.0 && r.unbalanced_per_amplitude.is_finite()) {
            return Err(invalid(
                "probe.relax.unbalanced_per_amplitude",
                r.unbalanced_per_amplitude.to_string(),
                "must be > 0",
            ));
        }
        if !(r.unbalanced_max > 0.0 && r.unbalanced_max.is_finite()) {
            return Err(invalid(
                "probe.relax.unbalanced_max",
                r.unbalanced_max.to_string(),
                "must be > 0",
            ));
        }
        if r.max_iterations == 0 {
            return Err(invalid(
                "probe.relax.max_iterations",
                "0".into(),
                "must be >= 1",
            ));
        }
        let an = &self.analysis;
        if let Err(crate::analysis::AnalysisError::InvalidParameter {
            name,
            value,
            reason,
        }) = an.plateau.validate()
        {
            return Err(invalid(
                &format!("analysis.plateau.{name}"),
                value.to_string(),
                reason,
            ));
        }
        let points = pr.amplitudes().len();
        if !pr.directions.is_empty() && an.plateau.min_points > points {
            return Err(invalid(
                "analysis.plateau.min_points",
                an.plateau.min_points.to_string(),
                &format!(
                    "selects nothing: the sweep has only {points} amplitudes (probe.amplitude_min .. probe.amplitude_max at probe.per_decade)"
                ),
            ));
        }
        for (key, v) in [
            ("analysis.isotropy_rel_tol", an.isotropy_rel_tol),
            ("analysis.double_root_rel_tol", an.double_root_rel_tol),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(invalid(key, v.to_string(), "must be >= 0"));
            }
        }
        if !(an.figure3_state >= 0.0 && an.figure3_state.is_finite()) {
            return Err(invalid(
                "analysis.figure3_state",
                an.figure3_state.to_string(),
                "must be >= 0 (gamma/Delta0)",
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

/// Most seeds an ensemble runs.
pub const MAX_SEEDS: usize = 64;

/// Take `prepare.seeds` out of the table (it is not a stage parameter):
/// a list of distinct non-negative integers, not beside `prepare.seed`.
fn take_seeds(table: &mut toml::Table, path: &str) -> Result<Vec<u64>, SpecError> {
    let Some(toml::Value::Table(prepare)) = table.get_mut("prepare") else {
        return Ok(Vec::new());
    };
    let Some(value) = prepare.remove("seeds") else {
        return Ok(Vec::new());
    };
    let invalid = |allowed: &str| SpecError::Invalid {
        path: path.to_string(),
        key: "prepare.seeds".into(),
        value: value.to_string(),
        allowed: allowed.into(),
    };
    if prepare.contains_key("seed") {
        return Err(invalid("give prepare.seeds or prepare.seed, not both"));
    }
    let allowed = "a list of 1 to 64 distinct integers >= 0, e.g. [1, 2, 3]";
    let seeds: Vec<u64> = value
        .as_array()
        .ok_or_else(|| invalid(allowed))?
        .iter()
        .map(|v| v.as_integer().and_then(|i| u64::try_from(i).ok()))
        .collect::<Option<_>>()
        .ok_or_else(|| invalid(allowed))?;
    let mut sorted = seeds.clone();
    sorted.sort_unstable();
    sorted.dedup();
    if seeds.is_empty() || seeds.len() > MAX_SEEDS || sorted.len() != seeds.len() {
        return Err(invalid(allowed));
    }
    Ok(seeds)
}
