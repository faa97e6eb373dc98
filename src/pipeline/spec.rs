//! Pipeline files: TOML, every key documented with its default in
//! `pipelines/README.md`; unknown keys are errors.

use crate::analysis::plateau::PlateauParams;
use crate::physics::linear_response::Branch;
use crate::stages::assemble::PlateauChoice;
use crate::stages::evaluate::TensorSource;
use crate::stages::fields::FieldsParams;
use crate::stages::prepare::PrepareParams;
use crate::stages::probe::{Direction, ProbeParams, Sign};
use crate::stages::shear::ShearParams;
use serde::{Deserialize, Serialize};
use shearband_params::ParamError;
use std::collections::BTreeMap;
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
    /// Per-particle strain fields along the shear (`fields` stage).
    #[serde(default)]
    pub fields: FieldsParams,
    /// How `run --executor slurm` asks for its jobs; not part of any key.
    #[serde(default)]
    pub slurm: SlurmSpec,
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
    /// Which amplitudes of that grid each state probes: "full" (all),
    /// "figures" (all at Figure 3's state, the tensor's elsewhere) or
    /// "tensor" (the tensor's everywhere).
    pub sweep: Sweep,
    /// Relaxation of probes and of their reference (tolerance rule).
    pub relax: ProbeParams,
}

/// Which amplitudes of the grid (`probe.amplitude_min` ..
/// `probe.amplitude_max` at `probe.per_decade`) a state probes. A sweep needs
/// every amplitude only where a figure or a plateau reads it: the acoustic
/// tensor read at the reference amplitude (`analysis.plateau_used =
/// "at_reference"`) needs only the one or two grid amplitudes it is
/// interpolated between. The tensor's probes are the same tasks as the full
/// sweep's (same amplitudes, same reference relaxation at the grid's
/// smallest amplitude), so a restricted sweep gives the full sweep's moduli
/// bit for bit, and widening it later reuses every probe. Where one of those
/// probes hits its cap the full sweep reads between the nearest converged
/// amplitudes: the runner then probes that state in full in a further pass
/// (`plan::Additions::widened`), before the onset is refined on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sweep {
    /// Every amplitude at every state: both plateaus everywhere.
    Full,
    /// Every amplitude at Figure 3's state (`analysis.figure3_state`), the
    /// tensor's amplitudes at the others.
    Figures,
    /// The tensor's amplitudes at every state (Figure 3 shows those).
    Tensor,
}

impl Default for ProbeSpec {
    fn default() -> Self {
        Self {
            directions: Direction::ALL.to_vec(),
            signs: vec![Sign::Forward],
            amplitude_min: 1e-8,
            amplitude_max: 1e-3,
            per_decade: 3,
            sweep: Sweep::Figures,
            relax: ProbeParams::default(),
        }
    }
}

impl ProbeSpec {
    /// The grid of amplitudes: every amplitude a full sweep probes.
    pub fn amplitudes(&self) -> Vec<f64> {
        crate::stages::probe::amplitudes(self.amplitude_min, self.amplitude_max, self.per_decade)
    }

    /// The grid amplitudes a reading at `reference` needs: the one equal to
    /// it, else the two it lies between (the interpolation of
    /// `stages::assemble`); empty when it lies outside the grid.
    pub fn amplitudes_read_at(&self, reference: f64) -> Vec<f64> {
        let grid = self.amplitudes();
        if let Some(&a) = grid.iter().find(|&&a| a == reference) {
            return vec![a];
        }
        grid.windows(2)
            .find(|w| w[0] < reference && reference < w[1])
            .map_or_else(Vec::new, |w| w.to_vec())
    }
}

/// Plateaus, the acoustic tensor and the figures: changing these recomputes
/// only the assemble and evaluate tasks, never a probe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AnalysisSpec {
    pub plateau: PlateauParams,
    /// What feeds the acoustic tensor: "at_reference" (default: each sweep
    /// read at the reference amplitude, the paper's stated practice),
    /// "inelastic" or "elastic" (the plateaus, which need `probe.sweep =
    /// "full"`).
    pub plateau_used: PlateauChoice,
    /// |T1|, |T2| below this fraction of the squared largest modulus is the
    /// isotropic degeneracy (no band, discriminant 0).
    pub isotropy_rel_tol: f64,
    /// |D| below this fraction of T2^2 + 4|T1 T3| counts as D = 0.
    pub double_root_rel_tol: f64,
    /// gamma/Delta0 of the state shown in Figure 3 (the nearest snapshot).
    pub figure3_state: f64,
    /// What feeds the acoustic tensor: "probes" (default: the sweeps, read
    /// as `plateau_used` says), or the linear-response tensor of the
    /// contact network on the "elastic" or the "sliding" branch
    /// (docs/linear-response.md).
    pub tensor: TensorSource,
    /// Linear-response branches to compute at every state besides, for
    /// the report to give beside the probes (the branch `tensor` names is
    /// always computed): e.g. ["elastic", "sliding"].
    pub linear: Vec<Branch>,
}

impl AnalysisSpec {
    /// The linear-response branches to compute: `linear` and the one
    /// `tensor` names, in order, once each.
    pub fn linear_branches(&self) -> Vec<Branch> {
        let mut b = self.linear.clone();
        b.extend(self.tensor.branch());
        b.sort();
        b.dedup();
        b
    }
}

impl Default for AnalysisSpec {
    fn default() -> Self {
        let l = crate::analysis::acoustic::LocalizationParams::default();
        Self {
            plateau: PlateauParams::default(),
            plateau_used: PlateauChoice::AtReference,
            isotropy_rel_tol: l.isotropy_rel_tol,
            double_root_rel_tol: l.double_root_rel_tol,
            figure3_state: 0.4,
            tensor: TensorSource::Probes,
            linear: Vec::new(),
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
            // the paper's strain step, 3x looser relaxations, probes that
            // stop at kinetic/elastic 1e-10 (a fifth fewer probe iterations;
            // A1111 moves by 3e-5 of itself, docs/tradeoff.md), only the
            // tensor's amplitudes
            Quality::Fast => {
                "[shear]\nstrain_step = -4e-6\n[shear.relax]\nunbalanced = 3e-3\n\
                 [probe]\nsweep = \"tensor\"\n\
                 [probe.relax]\nunbalanced_per_amplitude = 0.3\nunbalanced_max = 3e-4\nkinetic = 1e-10\n"
            }
            // the stages' defaults: strain step -1e-6, the full sweep at
            // Figure 3's state only
            Quality::Default => "",
            // half the strain step, 3x tighter relaxations, every amplitude
            // at every state
            Quality::Accurate => {
                "[shear]\nstrain_step = -5e-7\n[shear.relax]\nunbalanced = 3e-4\nstress = 3e-4\n\
                 [probe]\nsweep = \"full\"\n\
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

/// Plateaus need every amplitude: a file that feeds the tensor from a
/// plateau (`analysis.plateau_used = "elastic"` or `"inelastic"`) and says
/// nothing of `probe.sweep` gets the full sweep, whatever its preset.
fn full_sweep_for_plateaus(table: &mut toml::Table) {
    let plateau = table
        .get("analysis")
        .and_then(|a| a.get("plateau_used"))
        .and_then(|v| v.as_str())
        .is_some_and(|v| v != "at_reference");
    if !plateau {
        return;
    }
    let probe = table
        .entry("probe")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let toml::Value::Table(probe) = probe {
        probe
            .entry("sweep")
            .or_insert_with(|| toml::Value::String("full".into()));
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

/// Shortest stretch of shear stored as one checkpoint (gamma/Delta0): at
/// most `states.until` / this = 2000 stretches (each a checkpoint of the
/// whole packing, all held in memory during a run), and still ~20 strain
/// steps each at the default `shear.strain_step` (a step moves gamma/Delta0
/// by ~5e-4 for Delta0 ~ 1.5e-3). A segment of 1e-300 would loop, adding
/// ends, until the memory ran out.
pub const MIN_SEGMENT: f64 = 0.01;

/// Most threads of `--jobs`: far above any core count this runs on; the
/// probe sweep holds one copy of the state per thread, so the memory
/// estimate ([`MemoryEstimate`]) bounds it further on a given machine.
pub const MAX_JOBS: usize = 1024;

/// `--jobs`: an integer in 1..=[`MAX_JOBS`] (0 threads would run nothing,
/// and the thread pool only says so after the preparation).
pub fn parse_jobs(s: &str) -> Result<usize, String> {
    let n: usize = s
        .parse()
        .map_err(|_| format!("{s:?} is not a whole number of threads"))?;
    if !(1..=MAX_JOBS).contains(&n) {
        return Err(format!("must lie in 1..={MAX_JOBS} (threads)"));
    }
    Ok(n)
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

/// The Slurm executor's requests (`shearband run --executor slurm`); the
/// command line's `--partition` and `--sbatch-arg` win over these.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlurmSpec {
    /// Partition the jobs go to (absent: the cluster's default).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub partition: Option<String>,
    /// Further `sbatch` arguments for every job, e.g. `["--account=geo"]`.
    pub sbatch_args: Vec<String>,
    /// Time limit per job of a kind, in minutes (absent: from the plan's
    /// estimate, see `pipeline::estimate::request`).
    pub time_minutes: BTreeMap<String, u64>,
    /// Memory per job of a kind, in MiB (absent: from the estimate).
    pub memory_mib: BTreeMap<String, u64>,
    /// CPUs per job of a kind (absent: 2 for the preparation, the shear and
    /// the references, whose steps a team of two threads runs 1.8x faster;
    /// 1 for the probes and the analysis).
    pub cpus: BTreeMap<String, u32>,
}

/// The task kinds, as the `[slurm]` tables name them.
pub const TASK_KINDS: [&str; 8] = [
    "prepare",
    "shear",
    "fields",
    "reference",
    "probe",
    "linear",
    "assemble",
    "evaluate",
];

impl SlurmSpec {
    /// Each per-kind table names kinds that exist, with a positive value;
    /// keys relative to `[slurm]`.
    pub fn validate(&self) -> Result<(), ParamError> {
        let tables = [
            ("time_minutes", &self.time_minutes, 60 * 24 * 365),
            ("memory_mib", &self.memory_mib, 1 << 30),
        ];
        for (table, map, most) in tables {
            for (kind, &v) in map.iter() {
                if !TASK_KINDS.contains(&kind.as_str()) {
                    return Err(ParamError::new(
                        &format!("{table}.{kind}"),
                        v,
                        format!(
                            "names no task kind; the kinds are {}",
                            TASK_KINDS.join(", ")
                        ),
                    ));
                }
                if v == 0 || v > most {
                    return Err(ParamError::new(
                        &format!("{table}.{kind}"),
                        v,
                        format!("must lie in [1, {most}]"),
                    ));
                }
            }
        }
        for (kind, &v) in &self.cpus {
            if !TASK_KINDS.contains(&kind.as_str()) || !(1..=1024).contains(&v) {
                return Err(ParamError::new(
                    &format!("cpus.{kind}"),
                    v,
                    format!("a task kind ({}) and 1 to 1024 CPUs", TASK_KINDS.join(", ")),
                ));
            }
        }
        if let Some(p) = &self.partition
            && (p.is_empty() || p.contains(char::is_whitespace))
        {
            return Err(ParamError::new(
                "partition",
                format!("{p:?}"),
                "a partition name: no spaces",
            ));
        }
        Ok(())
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
    #[error(
        "{path}: key `prepare.particles` = {particles}: the run would need about {needed} ({estimate}), more than the {available} this machine has ({source_}); lower prepare.particles, --jobs or the number of states"
    )]
    Memory {
        path: String,
        particles: usize,
        needed: String,
        estimate: String,
        available: String,
        source_: &'static str,
    },
}

/// Bytes per sphere of one copy of a packing state in memory: the engine's
/// 579 (`shearband bench`, a dense packing with its neighbour list of ~7.5
/// pairs per sphere and their contact history) and the serialized copy a
/// checkpoint is encoded to or decoded from (~250), rounded up to 1 kB to
/// cover the capacity slack of growing vectors (calibrated against the peak
/// resident memory of runs: docs/reliability.md).
pub const STATE_BYTES_PER_PARTICLE: u64 = 1024;

/// Memory of one field frame per sphere: its particles and two strain
/// fields (~150 bytes) and its contacts (~3 per sphere at ~72 bytes),
/// rounded up to cover the vectors' slack and the one frame's VTK text
/// being written.
pub const FRAME_BYTES_PER_PARTICLE: u64 = 512;

/// What a run holds in memory besides the states: the binary, the thread
/// stacks, the logs' buffers.
pub const BASE_BYTES: u64 = 64 << 20;

/// How much memory a run of a pipeline needs, at its peak: the states it
/// holds at once, each [`STATE_BYTES_PER_PARTICLE`] x N.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MemoryEstimate {
    pub particles: usize,
    /// The stretches of shear, whose end states the runner keeps until the
    /// probes are done.
    pub stretches: usize,
    /// The frozen states: one reference each.
    pub states: usize,
    /// Probes run at once (one working copy of the state each).
    pub parallel_probes: usize,
    /// Copies of the state held at the peak: the prepared state, the
    /// stretches' ends, the references, the parallel probes, and two in
    /// flight (the shear's working copy or the preparation's decompression,
    /// and a checkpoint's encoding).
    pub copies: usize,
    /// The random gas's insertion grid (24 bytes per bin, pi / (6 phi) bins
    /// per sphere), while it lasts.
    pub grid_bytes: u64,
    /// Field frames (`[fields]`), all held until the results are written.
    pub frames: usize,
    pub bytes: u64,
}

impl std::fmt::Display for MemoryEstimate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} copies of the state x {} particles x {STATE_BYTES_PER_PARTICLE} bytes: the prepared state, {} stretch ends, {} references, {} probes in parallel, 2 in flight; {} field frames x {FRAME_BYTES_PER_PARTICLE} bytes per particle",
            self.copies,
            self.particles,
            self.stretches,
            self.states,
            self.parallel_probes,
            self.frames
        )
    }
}

/// `bytes` in GiB (or MiB below 1 GiB), for messages.
pub fn show_bytes(bytes: u64) -> String {
    let gib = bytes as f64 / (1u64 << 30) as f64;
    if gib >= 1.0 {
        format!("{gib:.1} GiB")
    } else {
        format!("{:.0} MiB", bytes as f64 / (1u64 << 20) as f64)
    }
}

/// The memory a process may still take: MemAvailable of /proc/meminfo
/// (MemTotal on kernels without it), with the field's name; `None` where
/// there is no /proc/meminfo (other systems: the check is skipped).
pub fn available_memory() -> Option<(u64, &'static str)> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let field = |name: &str| -> Option<u64> {
        let line = info.lines().find(|l| l.starts_with(name))?;
        let kb: u64 = line[name.len()..]
            .trim()
            .trim_end_matches("kB")
            .trim()
            .parse()
            .ok()?;
        Some(kb * 1024)
    };
    field("MemAvailable:")
        .map(|b| (b, "MemAvailable in /proc/meminfo"))
        .or_else(|| field("MemTotal:").map(|b| (b, "MemTotal in /proc/meminfo")))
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
        full_sweep_for_plateaus(&mut table);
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
        // each parameter struct checks its own bounds, with keys relative to
        // its table; the file only adds the table and its path
        let at = |table: &str, e: ParamError| {
            let e = e.under(table);
            SpecError::Invalid {
                path: path.to_string(),
                key: e.key,
                value: e.value,
                allowed: e.allowed,
            }
        };
        self.prepare.validate().map_err(|e| at("prepare", e))?;
        self.slurm.validate().map_err(|e| at("slurm", e))?;
        self.shear.validate().map_err(|e| at("shear", e))?;
        self.fields.validate().map_err(|e| at("fields", e))?;
        self.probe
            .relax
            .validate()
            .map_err(|e| at("probe.relax", e))?;
        self.analysis
            .plateau
            .validate()
            .map_err(|e| at("analysis.plateau", e))?;
        let st = &self.states;
        if !(st.until > 0.0 && st.until <= 20.0) {
            return Err(invalid(
                "states.until",
                st.until.to_string(),
                "must lie in (0, 20] (gamma/Delta0)",
            ));
        }
        if !(st.segment.is_finite() && st.segment >= MIN_SEGMENT) {
            return Err(invalid(
                "states.segment",
                format!("{:?}", st.segment),
                &format!("must be >= {MIN_SEGMENT} (gamma/Delta0)"),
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
        let an = &self.analysis;
        if pr.sweep != Sweep::Full && an.plateau_used != PlateauChoice::AtReference {
            return Err(invalid(
                "probe.sweep",
                format!("{:?}", pr.sweep).to_lowercase(),
                "\"full\" when analysis.plateau_used is \"elastic\" or \"inelastic\" (a plateau needs every amplitude)",
            ));
        }
        if pr.sweep != Sweep::Full
            && !pr.directions.is_empty()
            && pr
                .amplitudes_read_at(an.plateau.reference_amplitude)
                .is_empty()
        {
            return Err(invalid(
                "probe.sweep",
                format!("{:?}", pr.sweep).to_lowercase(),
                &format!(
                    "\"full\", or a grid (probe.amplitude_min .. probe.amplitude_max) that holds analysis.plateau.reference_amplitude = {:e}",
                    an.plateau.reference_amplitude
                ),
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

    /// The peak memory of a run on `threads` threads, from N and the plan's
    /// shape (no allocation: computed before any).
    pub fn memory_estimate(&self, threads: usize) -> MemoryEstimate {
        let refined = if self.states.refine_onset {
            crate::pipeline::plan::MAX_REFINED_STATES
        } else {
            0
        };
        let stretches = self.segment_ends().len() + refined;
        let states = crate::pipeline::plan::snapshot_targets(self).len() + refined;
        let per_state =
            self.probe.directions.len() * self.probe.signs.len() * self.probe.amplitudes().len();
        let parallel_probes = threads.min(states * per_state);
        let copies = 1 + stretches + states + parallel_probes + 2;
        let n = self.prepare.particles as u64;
        let bins_per_particle =
            std::f64::consts::PI / (6.0 * self.prepare.initial_solid_fraction.max(1e-3));
        let grid_bytes = (bins_per_particle * 24.0 * n as f64) as u64;
        let frames = self.field_points().len();
        let bytes = BASE_BYTES
            .saturating_add((copies as u64).saturating_mul(n * STATE_BYTES_PER_PARTICLE))
            .saturating_add((frames as u64).saturating_mul(n * FRAME_BYTES_PER_PARTICLE))
            .saturating_add(grid_bytes);
        MemoryEstimate {
            particles: self.prepare.particles,
            stretches,
            states,
            parallel_probes,
            copies,
            grid_bytes,
            frames,
            bytes,
        }
    }

    /// Refuse a run whose [`MemoryEstimate`] exceeds the memory the
    /// machine has available (Linux; elsewhere nothing is checked).
    pub fn check_memory(&self, path: &str, threads: usize) -> Result<MemoryEstimate, SpecError> {
        let estimate = self.memory_estimate(threads);
        match available_memory() {
            Some((available, source_)) if estimate.bytes > available => Err(SpecError::Memory {
                path: path.to_string(),
                particles: self.prepare.particles,
                needed: show_bytes(estimate.bytes),
                estimate: estimate.to_string(),
                available: show_bytes(available),
                source_,
            }),
            _ => Ok(estimate),
        }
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

impl PipelineSpec {
    /// gamma/Delta0 of the field frames (`[fields]`): every frozen state
    /// of the file and every multiple of `fields.every` up to
    /// `states.until`, sorted and distinct; empty unless `fields.enabled`.
    pub fn field_points(&self) -> Vec<f64> {
        let f = &self.fields;
        if !f.enabled {
            return Vec::new();
        }
        let mut points = self.states.snapshots.clone();
        if f.every > 0.0 {
            let mut k = 0.0;
            while k * f.every <= self.states.until + 1e-9 {
                // to 1e-6, so that a point reads as written (0.3, not 0.30000000000000004)
                points.push((k * f.every * 1e6).round() / 1e6);
                k += 1.0;
            }
        }
        points.sort_by(f64::total_cmp);
        points.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
        points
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
