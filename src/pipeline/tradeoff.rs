//! `shearband tradeoff STUDY.toml`: speed against accuracy. A study names a
//! base pipeline and variants of it, each changing one knob (or a preset);
//! every variant runs as a pipeline on one store, so what variants share is
//! computed once. For each variant: its cost (the summed wall time of every
//! task it needs, as if computed alone) and the quantities users care about
//! (A1111 at one state, the onset, Delta0, the peak of q), with their errors
//! against the study's reference variant. Output under `results/<study>/`:
//! tradeoff.csv, tradeoff.md and Pareto figures (errors of A1111 and of the
//! onset against cost).

use super::spec::{PipelineSpec, SpecError};
use super::{Runner, TaskKind};
use crate::report::{LineFigure, Series};
use crate::store::Store;
use anyhow::{Context, Result, bail};
use plotters::chart::SeriesLabelPosition;
use plotters::style::RGBColor;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A study file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudySpec {
    pub name: String,
    /// The pipeline every variant starts from (relative to the study file).
    pub base: PathBuf,
    /// The variant errors are measured against (the tightest settings).
    pub reference: String,
    /// gamma/Delta0 of the state whose A1111 is compared.
    pub state: f64,
    /// The seed-to-seed scatter: one variant rerun with other packings.
    #[serde(default)]
    pub scatter: Option<ScatterSpec>,
    pub variant: Vec<VariantSpec>,
}

/// `[scatter]`: rerun `variant` for each of `seeds` (its own seed among
/// them or not) and tabulate the standard deviation over them of every
/// compared quantity: a knob whose error is below it moves the result less
/// than the choice of packing does.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScatterSpec {
    pub variant: String,
    pub seeds: Vec<u64>,
}

/// One variant: a name, the knob it turns, and the pipeline keys it sets.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariantSpec {
    pub name: String,
    pub knob: String,
    #[serde(default)]
    pub set: toml::Table,
}

/// What one variant gave.
#[derive(Debug, Clone, Serialize)]
pub struct TradeoffRow {
    pub variant: String,
    pub knob: String,
    /// Summed wall time of every task of the variant (s), as measured when
    /// each was computed (noisy on a shared machine).
    pub cost_s: f64,
    /// Relaxation iterations x particles over every task (prepare stages 1
    /// and 2, every shear step, references, probes): the machine-independent
    /// measure of work, in units of 1e9 particle-iterations.
    pub work_gpi: f64,
    /// The same split by stage: the preparation, the shear, and the probes
    /// (with each state's reference relaxation).
    pub work_prepare_gpi: f64,
    pub work_shear_gpi: f64,
    pub work_probe_gpi: f64,
    /// The part of `work_probe_gpi` spent relaxing each state's reference
    /// (to the tolerance of the sweep's smallest amplitude).
    pub work_reference_gpi: f64,
    pub tasks: usize,
    pub converged: bool,
    pub a1111_elastic: Option<f64>,
    pub a1111_inelastic: Option<f64>,
    pub a1111_used: Option<f64>,
    pub onset: Option<f64>,
    pub delta0: f64,
    /// q/p0 at the compared state.
    pub q_over_p0: Option<f64>,
    pub peak_q_over_p0: Option<f64>,
    /// Relative errors against the reference (onset: absolute, gamma/Delta0).
    pub err_a1111_elastic: Option<f64>,
    pub err_a1111_inelastic: Option<f64>,
    pub err_a1111_used: Option<f64>,
    pub err_onset: Option<f64>,
    pub err_delta0: Option<f64>,
    pub err_q: Option<f64>,
    pub err_peak_q: Option<f64>,
    pub speedup: Option<f64>,
    /// The reference's work after its preparation over this variant's: the
    /// speed-up of what a variant recomputes when it reuses a stored
    /// preparation.
    pub speedup_after_prepare: Option<f64>,
    /// Whether this is the study's reference (set with the errors).
    pub is_reference: bool,
}

impl StudySpec {
    pub fn load(path: &Path) -> Result<Self, SpecError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| SpecError::Read {
            path: shown.clone(),
            source,
        })?;
        let s: StudySpec = toml::from_str(&text).map_err(|e| SpecError::Parse {
            path: shown.clone(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let invalid = |key: &str, value: String, allowed: &str| SpecError::Invalid {
            path: shown.clone(),
            key: key.into(),
            value,
            allowed: allowed.into(),
        };
        if !s.variant.iter().any(|v| v.name == s.reference) {
            return Err(invalid(
                "reference",
                s.reference.clone(),
                "must name one of the variants",
            ));
        }
        if let Some(sc) = &s.scatter {
            if !s.variant.iter().any(|v| v.name == sc.variant) {
                return Err(invalid(
                    "scatter.variant",
                    sc.variant.clone(),
                    "must name one of the variants",
                ));
            }
            let mut seeds = sc.seeds.clone();
            seeds.sort_unstable();
            seeds.dedup();
            let most = super::spec::MAX_SEEDS;
            if seeds.len() < 2 || seeds.len() != sc.seeds.len() || seeds.len() > most {
                return Err(invalid(
                    "scatter.seeds",
                    format!("{:?}", sc.seeds),
                    &format!("two to {most} distinct seeds"),
                ));
            }
        }
        if !(s.state >= 0.0 && s.state.is_finite()) {
            return Err(invalid(
                "state",
                s.state.to_string(),
                "must be >= 0 (gamma/Delta0)",
            ));
        }
        Ok(s)
    }

    /// Every variant's pipeline, named `<study>-<k>` as the study runs it.
    pub fn variant_pipelines(&self, study_path: &Path) -> Result<Vec<PipelineSpec>> {
        let base = study_path
            .parent()
            .unwrap_or(Path::new("."))
            .join(&self.base);
        self.variant
            .iter()
            .enumerate()
            .map(|(k, v)| {
                let mut spec = PipelineSpec::load_with(&base, &v.set)
                    .with_context(|| format!("variant {:?} of {}", v.name, study_path.display()))?;
                spec.name = format!("{}-{k:02}", self.name);
                spec.validate(&base.display().to_string())?;
                Ok(spec)
            })
            .collect()
    }
}

impl StudySpec {
    /// The scatter's runs, given the variants' pipelines: each seed with
    /// the pipeline it runs, None for the variant's own seed (its row is
    /// the variant's). The compared quantities read only the tensor's
    /// amplitudes and the compared state's full sweep, so a scatter run of a
    /// variant read at the reference amplitude probes `probe.sweep =
    /// "figures"` with its Figure 3 at the compared state, which gives them
    /// bit for bit (while the probes converge) at a fraction of the probes.
    pub fn scatter_pipelines(&self, variants: &[PipelineSpec]) -> Vec<(u64, Option<PipelineSpec>)> {
        let Some(sc) = &self.scatter else {
            return Vec::new();
        };
        let k = self
            .variant
            .iter()
            .position(|v| v.name == sc.variant)
            .expect("checked when the study was read");
        let spec = &variants[k];
        sc.seeds
            .iter()
            .map(|&seed| {
                if seed == spec.prepare.seed {
                    return (seed, None);
                }
                let mut s = spec.for_seed(seed);
                s.name = format!("{}-{k:02}-seed{seed}", self.name);
                if s.analysis.plateau_used == crate::stages::assemble::PlateauChoice::AtReference {
                    // the full sweep at the compared state, wherever the
                    // variant's Figure 3 is: its plateaus are compared too
                    s.probe.sweep = super::spec::Sweep::Figures;
                    s.analysis.figure3_state = self.state;
                }
                (seed, Some(s))
            })
            .collect()
    }

    /// Every pipeline the study runs: the variants' and the scatter's.
    pub fn all_pipelines(&self, study_path: &Path) -> Result<Vec<PipelineSpec>> {
        let mut specs = self.variant_pipelines(study_path)?;
        let extra: Vec<PipelineSpec> = self
            .scatter_pipelines(&specs)
            .into_iter()
            .filter_map(|(_, p)| p)
            .collect();
        specs.extend(extra);
        Ok(specs)
    }
}

/// Whether a TOML file is a study (it has `[[variant]]`s) rather than a pipeline.
pub fn is_study(path: &Path) -> bool {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
        .is_some_and(|t| t.contains_key("variant"))
}

/// Run every variant of a study on `store` and write its tables and figure.
pub fn run_study(
    study_path: &Path,
    store_root: &Path,
    results_root: &Path,
    threads: usize,
) -> Result<(Vec<TradeoffRow>, Option<TradeoffRow>)> {
    let study = StudySpec::load(study_path)?;
    let out_dir = results_root.join(&study.name);
    let mut rows: Vec<TradeoffRow> = Vec::new();
    let mut scatter = None;
    let specs = study.variant_pipelines(study_path)?;
    for (k, (v, spec)) in study.variant.iter().zip(&specs).enumerate() {
        eprintln!("== variant {} ({}): {}", k, v.name, v.knob);
        rows.push(measure(
            &study,
            v,
            spec.clone(),
            store_root,
            &out_dir,
            threads,
        )?);
        // the scatter right after its variant, so a long study has it early
        if let Some(sc) = study.scatter.as_ref().filter(|sc| sc.variant == v.name) {
            let mut seeds = Vec::new();
            for (seed, pipeline) in study.scatter_pipelines(&specs) {
                eprintln!("== scatter: variant {} with seed {seed}", v.name);
                seeds.push(match pipeline {
                    None => rows[k].clone(),
                    Some(p) => measure(&study, v, p, store_root, &out_dir, threads)?,
                });
            }
            scatter = Some(scatter_row(sc, &seeds));
        }
        // tables after every variant, so a long study shows its progress
        if let Some(reference) = rows.iter().find(|r| r.variant == study.reference).cloned() {
            compare(&mut rows, &reference);
            write_outputs(&study, &out_dir, &rows, scatter.as_ref())?;
        }
    }
    Ok((rows, scatter))
}

/// Run one variant's pipeline and read its cost and compared quantities.
fn measure(
    study: &StudySpec,
    v: &VariantSpec,
    spec: PipelineSpec,
    store_root: &Path,
    out_dir: &Path,
    threads: usize,
) -> Result<TradeoffRow> {
    let store = Store::open(store_root)?;
    let runner = Runner::new(spec, store, &out_dir.join("variants"), threads);
    let out = runner.run()?;
    let tasks = runner.plan()?.tasks;
    let mut cost = 0.0;
    // particle-iterations by stage: prepare, shear, probes and references,
    // and of those the references alone
    let mut by_stage = [0u64; 3];
    let mut references = 0u64;
    let mut converged = true;
    for t in &tasks {
        let m = runner
            .store
            .manifest(t.id)?
            .with_context(|| format!("{} missing after its run", t.name))?;
        cost += m.wall_time_s;
        converged &= m.status == crate::store::Status::Ok;
        let stage = match t.kind {
            TaskKind::Prepare => 0,
            TaskKind::Shear { .. } => 1,
            _ => 2,
        };
        let iterations = task_iterations(&runner.store, t)?;
        by_stage[stage] += iterations;
        if matches!(t.kind, TaskKind::Reference { .. }) {
            references += iterations;
        }
    }
    let gpi = |it: u64| it as f64 * runner.spec.prepare.particles as f64 / 1e9;
    let Some(report) = &out.report else {
        bail!("variant {:?} probes nothing: no moduli to compare", v.name);
    };
    let state = report
        .states
        .iter()
        .min_by(|a, b| {
            (a.target_gamma_over_delta0 - study.state)
                .abs()
                .total_cmp(&(b.target_gamma_over_delta0 - study.state).abs())
        })
        .context("no states")?;
    let a = state.moduli.get("A1111");
    Ok(TradeoffRow {
        variant: v.name.clone(),
        knob: v.knob.clone(),
        cost_s: cost,
        work_gpi: gpi(by_stage.iter().sum()),
        work_prepare_gpi: gpi(by_stage[0]),
        work_shear_gpi: gpi(by_stage[1]),
        work_probe_gpi: gpi(by_stage[2]),
        work_reference_gpi: gpi(references),
        tasks: tasks.len(),
        converged,
        a1111_elastic: a.and_then(|m| m.elastic),
        a1111_inelastic: a.and_then(|m| m.inelastic),
        a1111_used: a.and_then(|m| m.used),
        onset: report.onset_gamma_over_delta0,
        delta0: report.prepared.delta0,
        q_over_p0: Some(state.q_over_p0),
        peak_q_over_p0: report.peak_q_over_p0,
        err_a1111_elastic: None,
        err_a1111_inelastic: None,
        err_a1111_used: None,
        err_onset: None,
        err_delta0: None,
        err_q: None,
        err_peak_q: None,
        speedup: None,
        speedup_after_prepare: None,
        is_reference: false,
    })
}

/// The scatter row: each quantity's mean over the seeds in the value
/// columns and its sample standard deviation in the error columns
/// (relative to the mean; the onset's in gamma/Delta0), over the seeds that
/// have it (two or more); work and wall time summed over the seeds.
fn scatter_row(sc: &ScatterSpec, seeds: &[TradeoffRow]) -> TradeoffRow {
    use super::ensemble::Stats;
    let stats = |f: &dyn Fn(&TradeoffRow) -> Option<f64>| {
        Stats::of(seeds.iter().filter_map(f)).filter(|s| s.n >= 2)
    };
    let mean = |f: &dyn Fn(&TradeoffRow) -> Option<f64>| stats(f).map(|s| s.mean);
    let rel_sd = |f: &dyn Fn(&TradeoffRow) -> Option<f64>| {
        stats(f).and_then(|s| (s.mean != 0.0).then(|| s.sd.unwrap_or(0.0) / s.mean.abs()))
    };
    let sum = |f: &dyn Fn(&TradeoffRow) -> f64| seeds.iter().map(f).sum::<f64>();
    TradeoffRow {
        variant: "seed scatter".into(),
        knob: format!(
            "sd over seeds {} of `{}`; mean in the value columns",
            sc.seeds
                .iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(" "),
            sc.variant
        ),
        cost_s: sum(&|r| r.cost_s),
        work_gpi: sum(&|r| r.work_gpi),
        work_prepare_gpi: sum(&|r| r.work_prepare_gpi),
        work_shear_gpi: sum(&|r| r.work_shear_gpi),
        work_probe_gpi: sum(&|r| r.work_probe_gpi),
        work_reference_gpi: sum(&|r| r.work_reference_gpi),
        tasks: seeds.iter().map(|r| r.tasks).sum(),
        converged: seeds.iter().all(|r| r.converged),
        a1111_elastic: mean(&|r| r.a1111_elastic),
        a1111_inelastic: mean(&|r| r.a1111_inelastic),
        a1111_used: mean(&|r| r.a1111_used),
        onset: mean(&|r| r.onset),
        delta0: mean(&|r| Some(r.delta0)).unwrap_or(f64::NAN),
        q_over_p0: mean(&|r| r.q_over_p0),
        peak_q_over_p0: mean(&|r| r.peak_q_over_p0),
        err_a1111_elastic: rel_sd(&|r| r.a1111_elastic),
        err_a1111_inelastic: rel_sd(&|r| r.a1111_inelastic),
        err_a1111_used: rel_sd(&|r| r.a1111_used),
        err_onset: stats(&|r| r.onset).and_then(|s| s.sd),
        err_delta0: rel_sd(&|r| Some(r.delta0)),
        err_q: rel_sd(&|r| r.q_over_p0),
        err_peak_q: rel_sd(&|r| r.peak_q_over_p0),
        speedup: None,
        speedup_after_prepare: None,
        is_reference: false,
    }
}

/// Fill each row's errors against the reference row.
fn compare(rows: &mut [TradeoffRow], reference: &TradeoffRow) {
    let rel = |x: Option<f64>, r: Option<f64>| match (x, r) {
        (Some(x), Some(r)) if r != 0.0 => Some((x - r).abs() / r.abs()),
        _ => None,
    };
    for row in rows.iter_mut() {
        row.is_reference = row.variant == reference.variant;
        row.err_a1111_elastic = rel(row.a1111_elastic, reference.a1111_elastic);
        row.err_a1111_inelastic = rel(row.a1111_inelastic, reference.a1111_inelastic);
        row.err_a1111_used = rel(row.a1111_used, reference.a1111_used);
        row.err_onset = match (row.onset, reference.onset) {
            (Some(x), Some(r)) => Some((x - r).abs()),
            _ => None,
        };
        row.err_delta0 = rel(Some(row.delta0), Some(reference.delta0));
        row.err_q = rel(row.q_over_p0, reference.q_over_p0);
        row.err_peak_q = rel(row.peak_q_over_p0, reference.peak_q_over_p0);
        // the deterministic work, not the noisy wall time, gives the speed-up
        row.speedup = (row.work_gpi > 0.0).then(|| reference.work_gpi / row.work_gpi);
        let after = |r: &TradeoffRow| r.work_gpi - r.work_prepare_gpi;
        row.speedup_after_prepare = (after(row) > 0.0).then(|| after(reference) / after(row));
    }
}

/// Relaxation iterations of one stored task.
fn task_iterations(store: &Store, task: &super::Task) -> Result<u64> {
    use crate::stages::prepare::Prepared;
    use crate::stages::probe::{ProbeResult, Reference};
    use crate::stages::shear::ShearSegment;
    use crate::store::Lookup;
    fn get<T: serde::de::DeserializeOwned + crate::store::Validate>(
        store: &Store,
        task: &super::Task,
    ) -> Result<T> {
        match store.get::<T>(task.id)? {
            Lookup::Found(v, _) => Ok(v),
            _ => bail!("{} is not readable in the store", task.name),
        }
    }
    Ok(match task.kind {
        TaskKind::Prepare => {
            let p: Prepared = get(store, task)?;
            p.report.stage1.iterations + p.report.stage2.iterations
        }
        TaskKind::Shear { .. } => get::<ShearSegment>(store, task)?
            .rows
            .iter()
            .map(|r| r.relax_iterations)
            .sum(),
        TaskKind::Reference { .. } => get::<Reference>(store, task)?.report.iterations,
        TaskKind::Probe { .. } => get::<ProbeResult>(store, task)?.probed.iterations,
        // a frame's shear repeats the chain's steps: not counted again
        TaskKind::Fields { .. }
        | TaskKind::Linear { .. }
        | TaskKind::Assemble { .. }
        | TaskKind::Evaluate => 0,
    })
}

fn cell(v: Option<f64>, f: impl Fn(f64) -> String) -> String {
    v.map_or_else(|| "-".to_string(), f)
}

/// The markdown table (also printed by the command). With a scatter row,
/// an error below the seed-to-seed standard deviation of its quantity is
/// marked `(<sd)`: that knob moves the result less than the packing does.
pub fn markdown(rows: &[TradeoffRow], scatter: Option<&TradeoffRow>) -> String {
    let mut s = String::from(
        "| variant | knob | work (1e9 particle-it.) | prepare / shear / probes (references) | speed-up | after prepare | wall (s) | A1111 elastic (MPa) | err | A1111 inelastic (MPa) | err | A1111 used (MPa) | err | onset | err | Delta0 err | q/p0 at state | err | peak q/p0 | err | converged |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mpa = |v: Option<f64>| cell(v, |x| format!("{:.1}", x / 1e6));
    let row = |r: &TradeoffRow, unmarked: bool| {
        // an error and whether it lies below the scatter's
        let mark = |e: Option<f64>, sd: Option<f64>, text: String| match (e, sd) {
            (Some(e), Some(sd)) if !unmarked && e < sd => format!("{text} (<sd)"),
            _ => text,
        };
        let sd = |f: fn(&TradeoffRow) -> Option<f64>| scatter.and_then(f);
        let pct = |e: Option<f64>, f: fn(&TradeoffRow) -> Option<f64>| {
            mark(e, sd(f), cell(e, |x| format!("{:.2}%", 100.0 * x)))
        };
        format!(
            "| {} | {} | {:.2} | {:.2} / {:.2} / {:.2} ({:.2}) | {} | {} | {:.0} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.variant,
            r.knob,
            r.work_gpi,
            r.work_prepare_gpi,
            r.work_shear_gpi,
            r.work_probe_gpi,
            r.work_reference_gpi,
            cell(r.speedup, |x| format!("{x:.2}x")),
            cell(r.speedup_after_prepare, |x| format!("{x:.2}x")),
            r.cost_s,
            mpa(r.a1111_elastic),
            pct(r.err_a1111_elastic, |s| s.err_a1111_elastic),
            mpa(r.a1111_inelastic),
            pct(r.err_a1111_inelastic, |s| s.err_a1111_inelastic),
            mpa(r.a1111_used),
            pct(r.err_a1111_used, |s| s.err_a1111_used),
            cell(r.onset, |x| format!("{x:.3}")),
            mark(
                r.err_onset,
                sd(|s| s.err_onset),
                cell(r.err_onset, |x| format!("{x:.3}"))
            ),
            pct(r.err_delta0, |s| s.err_delta0),
            cell(r.q_over_p0, |x| format!("{x:.4}")),
            pct(r.err_q, |s| s.err_q),
            cell(r.peak_q_over_p0, |x| format!("{x:.4}")),
            pct(r.err_peak_q, |s| s.err_peak_q),
            r.converged
        )
    };
    // the reference's own errors are zero by definition: nothing to mark
    for r in rows {
        s.push_str(&row(r, r.is_reference));
    }
    if let Some(sc) = scatter {
        s.push_str(&row(sc, true));
    }
    s
}

fn write_outputs(
    study: &StudySpec,
    dir: &Path,
    rows: &[TradeoffRow],
    scatter: Option<&TradeoffRow>,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut csv = String::from(
        "variant,knob,work_gpi,cost_s,speedup,tasks,converged,a1111_elastic_pa,a1111_inelastic_pa,a1111_used_pa,onset,delta0,peak_q_over_p0,err_a1111_elastic,err_a1111_inelastic,err_a1111_used,err_onset,err_delta0,err_peak_q,work_prepare_gpi,work_shear_gpi,work_probe_gpi,work_reference_gpi,speedup_after_prepare,q_over_p0,err_q\n",
    );
    let o = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x:e}"));
    // RFC 4180: a field with a comma or a quote is quoted, quotes doubled
    let text = |s: &str| {
        if s.contains([',', '"', '\n']) {
            format!("\"{}\"", s.replace('"', "\"\""))
        } else {
            s.to_string()
        }
    };
    // the scatter row last: its error columns hold standard deviations
    for r in rows.iter().chain(scatter) {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            text(&r.variant),
            text(&r.knob),
            r.work_gpi,
            r.cost_s,
            o(r.speedup),
            r.tasks,
            r.converged,
            o(r.a1111_elastic),
            o(r.a1111_inelastic),
            o(r.a1111_used),
            o(r.onset),
            r.delta0,
            o(r.peak_q_over_p0),
            o(r.err_a1111_elastic),
            o(r.err_a1111_inelastic),
            o(r.err_a1111_used),
            o(r.err_onset),
            o(r.err_delta0),
            o(r.err_peak_q),
            r.work_prepare_gpi,
            r.work_shear_gpi,
            r.work_probe_gpi,
            r.work_reference_gpi,
            o(r.speedup_after_prepare),
            o(r.q_over_p0),
            o(r.err_q),
        ));
    }
    std::fs::write(dir.join("tradeoff.csv"), csv)?;
    let md = format!(
        "# Speed against accuracy: study `{}`\n\nErrors against the variant `{}`; A1111 and q/p0 at gamma/Delta0 = {}; work = relaxation iterations x particles of every task of the variant (speed-up = reference work / work); wall = summed wall time of its tasks as measured when each was computed.{}\n\n{}",
        study.name,
        study.reference,
        study.state,
        if scatter.is_some() {
            " The last row is the seed-to-seed scatter: its error columns hold standard deviations over the seeds, and `(<sd)` marks an error below that of its quantity."
        } else {
            ""
        },
        markdown(rows, scatter)
    );
    std::fs::write(dir.join("tradeoff.md"), md)?;
    // one series per variant so the legend names each point
    const COLORS: [RGBColor; 16] = [
        RGBColor(0, 0, 0),
        RGBColor(220, 0, 0),
        RGBColor(0, 0, 220),
        RGBColor(0, 150, 0),
        RGBColor(200, 0, 200),
        RGBColor(230, 120, 0),
        RGBColor(0, 170, 170),
        RGBColor(120, 120, 120),
        RGBColor(140, 80, 20),
        RGBColor(250, 190, 0),
        RGBColor(120, 0, 160),
        RGBColor(0, 90, 90),
        RGBColor(255, 120, 160),
        RGBColor(120, 200, 60),
        RGBColor(80, 120, 255),
        RGBColor(160, 0, 60),
    ];
    let names: Vec<String> = rows.iter().map(|r| r.variant.clone()).collect();
    let scatter = |error: &dyn Fn(&TradeoffRow) -> Option<f64>| -> Vec<Series> {
        rows.iter()
            .zip(&names)
            .enumerate()
            .filter_map(|(k, (r, name))| {
                Some(Series {
                    name,
                    color: COLORS[k % COLORS.len()],
                    points: vec![(r.work_gpi, error(r)?)],
                    markers: true,
                })
            })
            .collect()
    };
    LineFigure {
        title: "Error of A1111 against work",
        x_label: "work: relaxation iterations x particles (1e9)",
        y_label: "|A1111 - reference| / reference (%)",
        series: scatter(&|r| Some(100.0 * r.err_a1111_used.or(r.err_a1111_elastic)?)),
        bands: vec![],
        areas: vec![],
        legend: SeriesLabelPosition::UpperRight,
    }
    .write(&dir.join("pareto"))?;
    LineFigure {
        title: "Error of the onset against work",
        x_label: "work: relaxation iterations x particles (1e9)",
        y_label: "|onset - reference| (gamma/Delta0)",
        series: scatter(&|r| r.err_onset),
        bands: vec![],
        areas: vec![],
        legend: SeriesLabelPosition::UpperRight,
    }
    .write(&dir.join("pareto_onset"))?;
    Ok(())
}
