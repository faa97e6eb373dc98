//! Seed ensembles (`prepare.seeds = [1, 2, 3]`): the whole chain once per
//! seed, each seed's pipeline named `<name>-seed<seed>` with its own tasks
//! and results (`results/<name>/seeds/<name>-seed<seed>/`), all in one store,
//! so a seed added later reuses the others' objects; then the scatter over
//! seeds of every number the study reports (`results/<name>/ensemble.json`,
//! schema `data-schema/ensemble.schema.json`) and Figures 2, 3 and 4 with
//! the mean, a band of one standard deviation and each seed as a thin line.
//!
//! Statistics over n seeds: the mean, the sample standard deviation (n - 1
//! in the denominator; none for n = 1) and the standard error of the mean
//! sd / sqrt(n). A state's figures are over the seeds that have it (the
//! snapshots every seed shares; the states the onset's refinement added
//! differ from seed to seed and are left to each seed's report).

use super::spec::PipelineSpec;
use super::{RunOutput, Runner};
use crate::analysis::acoustic::Verdict;
use crate::report::{Area, LineFigure, Series};
use crate::stages::shear::TrajectoryRow;
use crate::store::Store;
use anyhow::{Context, Result};
use plotters::chart::SeriesLabelPosition;
use plotters::style::RGBColor;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Mean and scatter of one quantity over the seeds that have it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// Seeds with a value.
    pub n: usize,
    pub mean: f64,
    /// Sample standard deviation (n - 1); None for one seed.
    pub sd: Option<f64>,
    /// Standard error of the mean, sd / sqrt(n).
    pub sem: Option<f64>,
}

impl Stats {
    /// The statistics of the finite values, None without any.
    pub fn of(values: impl IntoIterator<Item = f64>) -> Option<Stats> {
        let v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
        let n = v.len();
        if n == 0 {
            return None;
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        let sd = (n > 1)
            .then(|| (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt());
        Some(Stats {
            n,
            mean,
            sd,
            sem: sd.map(|s| s / (n as f64).sqrt()),
        })
    }
}

/// What one seed found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedSummary {
    pub seed: u64,
    /// That seed's results folder (its report.json, figures, logs).
    pub results: PathBuf,
    pub phi: f64,
    pub z: f64,
    pub z_no_rattlers: f64,
    pub delta0_stage2_volumetric: f64,
    pub delta0_overlap: f64,
    pub delta0_decompression: f64,
    /// Whether every relaxation of the preparation converged.
    pub prepare_converged: bool,
    pub onset_gamma_over_delta0: Option<f64>,
    pub onset_bracket: Option<[f64; 2]>,
    pub psi_deg_at_onset: Option<f64>,
    pub peak_q_over_p0: Option<f64>,
    pub peak_gamma_over_delta0: Option<f64>,
    pub peak_reached: bool,
    /// Errors of that seed's report (closed form against the scans).
    pub errors: Vec<String>,
    /// The paper's statements measured on this seed (docs/results.md).
    pub checks: PaperChecks,
}

/// How one seed's run compares with the paper's statements about the
/// shear (docs/results.md): qT constant past gamma/Delta0 = 0.3, the
/// discriminant growing monotonically and changing sign, the onset before
/// the peak of q.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PaperChecks {
    /// qT's flatness up to the peak of q (the pre-peak regime the paper
    /// describes). For a seed without a peak in its sheared range (its
    /// largest q in the last tenth of the shear: q still rises, or is flat,
    /// there) the window ends at the end of the shear, which is then all
    /// pre-peak.
    pub qt_to_peak: Option<Flatness>,
    /// The same up to the last snapshot (the range of the paper's states).
    pub qt_to_last_state: Option<Flatness>,
    /// Whether D/Gs^4 rises from each sheared snapshot (gamma/Delta0 > 0,
    /// the pipeline's `states.snapshots`; not the states the onset's
    /// refinement added, which are 0.02 apart and within the probes'
    /// scatter) to the next.
    pub discriminant_monotonic: Option<bool>,
    /// The steps between sheared snapshots where D/Gs^4 falls: [from, to]
    /// in gamma/Delta0.
    pub discriminant_falls: Vec<[f64; 2]>,
    /// Where D/Gs^4 first turns positive over the sheared states (every
    /// evaluated state but the isotropic one, where D sits at its isotropy
    /// baseline), linear between the two states around the sign change.
    pub discriminant_zero: Option<f64>,
    /// Whether the onset comes before the peak of q (true too when q still
    /// rises at the end of the shear, past the onset; None without an onset).
    pub onset_before_peak: Option<bool>,
}

/// qT/p0 over a window of gamma/Delta0 from [`QT_FLAT_FROM`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Flatness {
    /// [from, to] in gamma/Delta0.
    pub window: [f64; 2],
    /// (max - min) / mean of qT/p0 over the window.
    pub qt_relative_range: f64,
    /// Least-squares slopes of qT/p0 and of q/p0 against gamma/Delta0 over
    /// the window (per unit gamma/Delta0).
    pub qt_slope: f64,
    pub q_slope: f64,
}

/// [`Flatness`] over the seeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FlatnessStats {
    /// The window's end (gamma/Delta0).
    pub end: Option<Stats>,
    pub qt_relative_range: Option<Stats>,
    pub qt_slope: Option<Stats>,
    pub q_slope: Option<Stats>,
}

impl FlatnessStats {
    fn over(seeds: &[SeedSummary], f: impl Fn(&PaperChecks) -> Option<Flatness>) -> Self {
        let of = |g: &dyn Fn(&Flatness) -> f64| {
            Stats::of(seeds.iter().filter_map(|s| f(&s.checks)).map(|x| g(&x)))
        };
        FlatnessStats {
            end: of(&|x| x.window[1]),
            qt_relative_range: of(&|x| x.qt_relative_range),
            qt_slope: of(&|x| x.qt_slope),
            q_slope: of(&|x| x.q_slope),
        }
    }
}

/// qT's flatness is read from this gamma/Delta0 on (the paper: "for
/// gamma/Delta0 > 0.3").
pub const QT_FLAT_FROM: f64 = 0.3;

impl Flatness {
    /// Over the rows with gamma/Delta0 in [QT_FLAT_FROM, end]; None with
    /// fewer than two.
    fn of(rows: &[TrajectoryRow], end: f64) -> Option<Flatness> {
        let window: Vec<&TrajectoryRow> = rows
            .iter()
            .filter(|r| r.gamma_over_delta0 >= QT_FLAT_FROM && r.gamma_over_delta0 <= end)
            .collect();
        if window.len() < 2 {
            return None;
        }
        let qt: Vec<f64> = window.iter().map(|r| r.qt_over_p0).collect();
        let q: Vec<f64> = window.iter().map(|r| r.q_over_p0).collect();
        let x: Vec<f64> = window.iter().map(|r| r.gamma_over_delta0).collect();
        let (lo, hi) = qt
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        let mean = qt.iter().sum::<f64>() / qt.len() as f64;
        let f = Flatness {
            window: [QT_FLAT_FROM, end],
            qt_relative_range: (hi - lo) / mean,
            qt_slope: slope(&x, &qt)?,
            q_slope: slope(&x, &q)?,
        };
        // a mean qT of 0 (or a non-finite row) has no relative range
        [f.qt_relative_range, f.qt_slope, f.q_slope]
            .iter()
            .all(|v| v.is_finite())
            .then_some(f)
    }
}

impl PaperChecks {
    /// The checks of one seed's run; `snapshots` are the pipeline's
    /// `states.snapshots` targets.
    pub fn of(out: &RunOutput, snapshots: &[f64]) -> PaperChecks {
        let rows = &out.rows;
        let peak_end = match (out.record.peak_reached, out.record.peak_gamma_over_delta0) {
            (true, Some(g)) => Some(g),
            _ => rows.last().map(|r| r.gamma_over_delta0),
        };
        let states: Vec<&crate::stages::evaluate::StateReport> =
            out.report.iter().flat_map(|r| &r.states).collect();
        // the last snapshot's own gamma/Delta0 (the first step at or past
        // its target)
        let last_state = snapshots.iter().copied().fold(f64::NAN, f64::max);
        let last_state_end = states
            .iter()
            .find(|s| s.target_gamma_over_delta0 == last_state)
            .map(|s| s.gamma_over_delta0);
        let mut sheared: Vec<(f64, f64)> = states
            .iter()
            .filter(|s| {
                s.target_gamma_over_delta0 > 0.0 && snapshots.contains(&s.target_gamma_over_delta0)
            })
            .filter_map(|s| Some((s.gamma_over_delta0, s.discriminant_over_gs4?)))
            .collect();
        sheared.sort_by(|a, b| a.0.total_cmp(&b.0));
        let discriminant_falls: Vec<[f64; 2]> = sheared
            .windows(2)
            .filter(|w| w[1].1 <= w[0].1)
            .map(|w| [w[0].0, w[1].0])
            .collect();
        let mut sheared_states: Vec<(f64, f64)> = states
            .iter()
            .filter(|s| s.target_gamma_over_delta0 > 0.0)
            .filter_map(|s| Some((s.gamma_over_delta0, s.discriminant_over_gs4?)))
            .collect();
        sheared_states.sort_by(|a, b| a.0.total_cmp(&b.0));
        let discriminant_zero = sheared_states.windows(2).find_map(|w| {
            let ((xa, ya), (xb, yb)) = (w[0], w[1]);
            (ya <= 0.0 && yb > 0.0).then(|| xa + (xb - xa) * (-ya) / (yb - ya))
        });
        let onset = out.report.as_ref().and_then(|r| r.onset_gamma_over_delta0);
        // without a peak in the sheared range q still rises at its end, so
        // the peak comes after the end
        let end = rows.last().map(|r| r.gamma_over_delta0);
        let onset_before_peak = match (onset, out.record.peak_gamma_over_delta0, end) {
            (Some(o), Some(p), _) if out.record.peak_reached => Some(o < p),
            (Some(o), _, Some(e)) if !out.record.peak_reached && o < e => Some(true),
            _ => None,
        };
        PaperChecks {
            qt_to_peak: peak_end.and_then(|e| Flatness::of(rows, e)),
            qt_to_last_state: last_state_end.and_then(|e| Flatness::of(rows, e)),
            discriminant_monotonic: (sheared.len() >= 2).then_some(discriminant_falls.is_empty()),
            discriminant_falls,
            discriminant_zero,
            onset_before_peak,
        }
    }
}

/// Least-squares slope of y against x; None when x does not vary.
fn slope(x: &[f64], y: &[f64]) -> Option<f64> {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let sxx: f64 = x.iter().map(|a| (a - mx).powi(2)).sum();
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

/// One snapshot over the seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnsembleState {
    pub target_gamma_over_delta0: f64,
    pub gamma_over_delta0: Option<Stats>,
    pub q_over_p0: Option<Stats>,
    pub qn_over_p0: Option<Stats>,
    pub qt_over_p0: Option<Stats>,
    /// The moduli used for the acoustic tensor (Pa), by component.
    pub moduli: BTreeMap<String, Stats>,
    pub discriminant_over_gs4: Option<Stats>,
    pub margin_over_gs2: Option<Stats>,
    /// psi of the critical normal (degrees).
    pub psi_deg: Option<Stats>,
    /// Seeds at which a band is possible at this state.
    pub band_seeds: usize,
    /// Seeds tested at this state.
    pub tested_seeds: usize,
}

/// `results/<name>/ensemble.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnsembleReport {
    pub pipeline: String,
    pub seeds: Vec<u64>,
    pub per_seed: Vec<SeedSummary>,
    pub states: Vec<EnsembleState>,
    pub onset_gamma_over_delta0: Option<Stats>,
    pub psi_deg_at_onset: Option<Stats>,
    pub peak_q_over_p0: Option<Stats>,
    pub peak_gamma_over_delta0: Option<Stats>,
    pub phi: Option<Stats>,
    pub z: Option<Stats>,
    pub z_no_rattlers: Option<Stats>,
    pub delta0_stage2_volumetric: Option<Stats>,
    pub delta0_overlap: Option<Stats>,
    pub delta0_decompression: Option<Stats>,
    /// Each seed's [`PaperChecks`] over the seeds: qT's flatness up to the
    /// peak and up to the last snapshot, where D turns positive.
    pub qt_to_peak: FlatnessStats,
    pub qt_to_last_state: FlatnessStats,
    pub discriminant_zero: Option<Stats>,
    /// Seeds whose discriminant rises at every sheared snapshot, of the
    /// seeds with two or more.
    pub discriminant_monotonic_seeds: [usize; 2],
    /// Seeds whose onset comes before their peak of q, of the seeds with an
    /// onset (one without a peak in its sheared range counts when its onset
    /// comes before the end of the shear).
    pub onset_before_peak_seeds: [usize; 2],
    pub notes: Vec<String>,
}

/// The ensemble's seed pipelines, each with its results folder's root.
pub fn seed_runners(
    spec: &PipelineSpec,
    store_root: &Path,
    results_root: &Path,
    threads: usize,
) -> Result<Vec<(u64, Runner)>> {
    let seeds_root = results_root.join(&spec.name).join("seeds");
    spec.seed_list()
        .into_iter()
        .map(|seed| {
            let store = Store::open(store_root)?;
            Ok((
                seed,
                Runner::new(spec.for_seed(seed), store, &seeds_root, threads),
            ))
        })
        .collect()
}

/// Run every seed's pipeline (one after another, each with every thread),
/// then aggregate and write the ensemble's results.
pub fn run_ensemble(
    spec: &PipelineSpec,
    store_root: &Path,
    results_root: &Path,
    threads: usize,
) -> Result<(EnsembleReport, Vec<(u64, RunOutput)>)> {
    let mut outputs = Vec::new();
    for (seed, runner) in seed_runners(spec, store_root, results_root, threads)? {
        eprintln!("== seed {seed} ({})", runner.spec.name);
        let out = runner
            .run()
            .with_context(|| format!("seed {seed} of ensemble {}", spec.name))?;
        outputs.push((seed, runner.results.clone(), out));
    }
    let report = aggregate(spec, &outputs);
    let dir = results_root.join(&spec.name);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    super::results::remove_stale(&dir, &super::results::SINGLE_RUN_ONLY)?;
    // a single run's strain fields (each seed's are in its own folder)
    super::band::remove_outputs(&dir)?;
    let json = serde_json::to_vec_pretty(&report)?;
    super::results::write_file(&dir, "ensemble.json", &json)?;
    figure2(&outputs, &dir.join("figure2"))?;
    let figure3_state = super::plan::figure3_target(spec).unwrap_or(spec.analysis.figure3_state);
    figure3(&outputs, figure3_state, &dir.join("figure3"))?;
    figure4(&report, &outputs, &dir.join("figure4"))?;
    Ok((
        report,
        outputs.into_iter().map(|(s, _, o)| (s, o)).collect(),
    ))
}

/// The ensemble's statistics from each seed's output.
pub fn aggregate(spec: &PipelineSpec, outputs: &[(u64, PathBuf, RunOutput)]) -> EnsembleReport {
    let snapshots = super::plan::snapshot_targets(spec);
    let per_seed: Vec<SeedSummary> = outputs
        .iter()
        .map(|(seed, results, out)| {
            let p = &out.prepared.report;
            let r = out.report.as_ref();
            SeedSummary {
                seed: *seed,
                results: results.clone(),
                phi: p.phi,
                z: p.z,
                z_no_rattlers: p.z_no_rattlers,
                delta0_stage2_volumetric: p.delta0.stage2_volumetric,
                delta0_overlap: p.delta0.overlap,
                delta0_decompression: p.delta0.decompression,
                prepare_converged: p.converged(),
                onset_gamma_over_delta0: r.and_then(|r| r.onset_gamma_over_delta0),
                onset_bracket: r.and_then(|r| r.onset_bracket),
                psi_deg_at_onset: r.and_then(|r| r.psi_deg),
                peak_q_over_p0: out.record.peak_q_over_p0,
                peak_gamma_over_delta0: out.record.peak_gamma_over_delta0,
                peak_reached: out.record.peak_reached,
                errors: r.map_or_else(Vec::new, |r| r.errors.clone()),
                checks: PaperChecks::of(out, &snapshots),
            }
        })
        .collect();
    let over = |f: &dyn Fn(&SeedSummary) -> Option<f64>| Stats::of(per_seed.iter().filter_map(f));
    // [seeds for which it holds, seeds for which it could be decided]
    let count = |f: &dyn Fn(&SeedSummary) -> Option<bool>| {
        let decided: Vec<bool> = per_seed.iter().filter_map(f).collect();
        [decided.iter().filter(|b| **b).count(), decided.len()]
    };
    let mut states = Vec::new();
    for target in super::plan::snapshot_targets(spec) {
        let at: Vec<_> = outputs
            .iter()
            .filter_map(|(_, _, out)| {
                out.report
                    .as_ref()?
                    .states
                    .iter()
                    .find(|s| (s.target_gamma_over_delta0 - target).abs() < 1e-9)
            })
            .collect();
        let stat = |f: &dyn Fn(&crate::stages::evaluate::StateReport) -> Option<f64>| {
            Stats::of(at.iter().filter_map(|s| f(s)))
        };
        let mut names: Vec<&String> = at.iter().flat_map(|s| s.moduli.keys()).collect();
        names.sort();
        names.dedup();
        let moduli = names
            .into_iter()
            .filter_map(|c| {
                let v = Stats::of(at.iter().filter_map(|s| s.moduli.get(c)?.used))?;
                Some((c.clone(), v))
            })
            .collect();
        states.push(EnsembleState {
            target_gamma_over_delta0: target,
            gamma_over_delta0: stat(&|s| Some(s.gamma_over_delta0)),
            q_over_p0: stat(&|s| Some(s.q_over_p0)),
            qn_over_p0: stat(&|s| Some(s.qn_over_p0)),
            qt_over_p0: stat(&|s| Some(s.qt_over_p0)),
            moduli,
            discriminant_over_gs4: stat(&|s| s.discriminant_over_gs4),
            margin_over_gs2: stat(&|s| s.margin_over_gs2),
            psi_deg: stat(&|s| s.psi_deg),
            band_seeds: at
                .iter()
                .filter(|s| s.verdict == Some(Verdict::Band))
                .count(),
            tested_seeds: at.iter().filter(|s| s.verdict.is_some()).count(),
        });
    }
    let mut notes = Vec::new();
    let without: Vec<String> = per_seed
        .iter()
        .filter(|s| s.onset_gamma_over_delta0.is_none())
        .map(|s| s.seed.to_string())
        .collect();
    if !without.is_empty() {
        notes.push(format!(
            "no onset found for seed(s) {}: the onset's statistics are over the others",
            without.join(", ")
        ));
    }
    let no_peak: Vec<String> = per_seed
        .iter()
        .filter(|s| !s.peak_reached)
        .map(|s| s.seed.to_string())
        .collect();
    if !no_peak.is_empty() {
        notes.push(format!(
            "no peak of q in the sheared range of seed(s) {} (the largest q lies in the last tenth of the shear): the peak's statistics are over the others",
            no_peak.join(", ")
        ));
    }
    if per_seed.iter().any(|s| !s.errors.is_empty()) {
        notes.push("some seeds' reports list errors (see per_seed.errors)".to_string());
    }
    EnsembleReport {
        pipeline: spec.name.clone(),
        seeds: spec.seed_list(),
        onset_gamma_over_delta0: over(&|s| s.onset_gamma_over_delta0),
        psi_deg_at_onset: over(&|s| s.psi_deg_at_onset),
        // a seed whose largest q lies at the end of its shear has no peak
        peak_q_over_p0: over(&|s| s.peak_q_over_p0.filter(|_| s.peak_reached)),
        peak_gamma_over_delta0: over(&|s| s.peak_gamma_over_delta0.filter(|_| s.peak_reached)),
        phi: over(&|s| Some(s.phi)),
        z: over(&|s| Some(s.z)),
        z_no_rattlers: over(&|s| Some(s.z_no_rattlers)),
        delta0_stage2_volumetric: over(&|s| Some(s.delta0_stage2_volumetric)),
        delta0_overlap: over(&|s| Some(s.delta0_overlap)),
        delta0_decompression: over(&|s| Some(s.delta0_decompression)),
        qt_to_peak: FlatnessStats::over(&per_seed, |c| c.qt_to_peak),
        qt_to_last_state: FlatnessStats::over(&per_seed, |c| c.qt_to_last_state),
        discriminant_zero: over(&|s| s.checks.discriminant_zero),
        discriminant_monotonic_seeds: count(&|s| s.checks.discriminant_monotonic),
        onset_before_peak_seeds: count(&|s| s.checks.onset_before_peak),
        per_seed,
        states,
        notes,
    }
}

impl EnsembleReport {
    /// The summary `shearband run` prints for an ensemble.
    pub fn summary(&self) -> String {
        let pm = |s: &Option<Stats>, digits: usize| match s {
            None => "-".to_string(),
            Some(s) => match s.sd {
                Some(sd) => format!("{:.digits$} +- {:.digits$} (n = {})", s.mean, sd, s.n),
                None => format!("{:.digits$} (n = 1)", s.mean),
            },
        };
        let mut out = format!(
            "ensemble {}: seeds {:?}\n{:>8} {:>24} {:>24} {:>26} {:>10}\n",
            self.pipeline, self.seeds, "g/D0", "q/p0", "A1111 (MPa)", "Pmin/Gs^2 (1e-6)", "band"
        );
        for s in &self.states {
            let scaled = |v: Option<&Stats>, k: f64| {
                v.map(|v| Stats {
                    mean: v.mean * k,
                    sd: v.sd.map(|x| x * k),
                    sem: v.sem.map(|x| x * k),
                    ..*v
                })
            };
            out.push_str(&format!(
                "{:>8.3} {:>24} {:>24} {:>26} {:>10}\n",
                s.target_gamma_over_delta0,
                pm(&s.q_over_p0, 3),
                pm(&scaled(s.moduli.get("A1111"), 1e-6), 1),
                pm(&scaled(s.margin_over_gs2.as_ref(), 1e6), 2),
                format!("{}/{}", s.band_seeds, s.tested_seeds)
            ));
        }
        for s in &self.per_seed {
            out.push_str(&format!(
                "seed {}: onset {} in {}, psi {}, peak q/p0 {} at {}\n",
                s.seed,
                s.onset_gamma_over_delta0
                    .map_or("-".into(), |v| format!("{v:.3}")),
                s.onset_bracket
                    .map_or("-".into(), |[a, b]| format!("[{a:.3}, {b:.3}]")),
                s.psi_deg_at_onset.map_or("-".into(), |v| format!("{v:.1}")),
                s.peak_q_over_p0.map_or("-".into(), |v| format!("{v:.3}")),
                s.peak_gamma_over_delta0
                    .map_or("-".into(), |v| format!("{v:.3}")),
            ));
        }
        out.push_str(&format!(
            "onset gamma/Delta0 = {}, psi = {} deg, peak q/p0 = {} at gamma/Delta0 = {}; phi = {}, Z* = {}, Delta0 = {}\n",
            pm(&self.onset_gamma_over_delta0, 3),
            pm(&self.psi_deg_at_onset, 1),
            pm(&self.peak_q_over_p0, 3),
            pm(&self.peak_gamma_over_delta0, 3),
            pm(&self.phi, 4),
            pm(&self.z_no_rattlers, 3),
            match self.delta0_overlap {
                Some(s) => format!("{:.3e} +- {:.1e}", s.mean, s.sd.unwrap_or(0.0)),
                None => "-".into(),
            },
        ));
        for (to, f) in [
            ("the peak of q", &self.qt_to_peak),
            ("the last state", &self.qt_to_last_state),
        ] {
            out.push_str(&format!(
                "qT/p0 from gamma/Delta0 = {QT_FLAT_FROM} to {to} ({}): (max - min) / mean = {}, slope {} (q/p0: {})\n",
                pm(&f.end, 3),
                pm(&f.qt_relative_range, 3),
                pm(&f.qt_slope, 3),
                pm(&f.q_slope, 3),
            ));
        }
        out.push_str(&format!(
            "D/Gs^4 rises at every sheared snapshot in {} of {} seeds, turns positive at gamma/Delta0 = {}; onset before the peak of q in {} of {} seeds\n",
            self.discriminant_monotonic_seeds[0],
            self.discriminant_monotonic_seeds[1],
            pm(&self.discriminant_zero, 3),
            self.onset_before_peak_seeds[0],
            self.onset_before_peak_seeds[1],
        ));
        for n in &self.notes {
            out.push_str(&format!("note: {n}\n"));
        }
        out
    }
}

const BLACK: RGBColor = RGBColor(0, 0, 0);
const GREY: RGBColor = RGBColor(150, 150, 150);
const BLUE: RGBColor = RGBColor(0, 0, 220);

/// The gamma/Delta0 grid Figure 2's curves are compared on: 200 points up
/// to the shortest seed's end.
fn grid(outputs: &[(u64, PathBuf, RunOutput)]) -> Vec<f64> {
    let end = outputs
        .iter()
        .filter_map(|(_, _, o)| o.rows.last().map(|r| r.gamma_over_delta0))
        .fold(f64::INFINITY, f64::min);
    if !end.is_finite() {
        return Vec::new();
    }
    (0..=200).map(|k| end * k as f64 / 200.0).collect()
}

/// The band of one standard deviation about the mean, (x, low, high) for
/// each (x, statistics); zero width where there is no deviation (one seed).
fn sd_band(stats: &[(f64, Stats)]) -> Vec<(f64, f64, f64)> {
    stats
        .iter()
        .map(|(x, s)| {
            let sd = s.sd.unwrap_or(0.0);
            (*x, s.mean - sd, s.mean + sd)
        })
        .collect()
}

/// y at x on a polyline (x ascending), linear between its points.
fn interpolate(points: &[(f64, f64)], x: f64) -> Option<f64> {
    let k = points.partition_point(|p| p.0 < x);
    match (k.checked_sub(1).map(|i| points[i]), points.get(k)) {
        (_, Some(&(xb, yb))) if xb == x => Some(yb),
        (Some((xa, ya)), Some(&(xb, yb))) => Some(ya + (yb - ya) * (x - xa) / (xb - xa)),
        _ => None,
    }
}

/// Figure 2 over the seeds: q/p0 and qT/p0 against gamma/Delta0, each
/// seed a thin line, the mean with a band of one standard deviation.
fn figure2(outputs: &[(u64, PathBuf, RunOutput)], stem: &Path) -> Result<()> {
    let grid = grid(outputs);
    let curves = |f: fn(&TrajectoryRow) -> f64| -> Vec<Vec<(f64, f64)>> {
        outputs
            .iter()
            .map(|(_, _, o)| {
                std::iter::once((0.0, 0.0))
                    .chain(o.rows.iter().map(|r| (r.gamma_over_delta0, f(r))))
                    .collect()
            })
            .collect()
    };
    let mut series = Vec::new();
    let mut areas = Vec::new();
    let q = curves(|r| r.q_over_p0);
    let qt = curves(|r| r.qt_over_p0);
    for (name, color, per_seed) in [("q/p0", BLACK, &q), ("qT/p0", BLUE, &qt)] {
        let stats: Vec<(f64, Stats)> = grid
            .iter()
            .filter_map(|&x| {
                Some((
                    x,
                    Stats::of(per_seed.iter().filter_map(|c| interpolate(c, x)))?,
                ))
            })
            .collect();
        areas.push(Area {
            name: if name == "q/p0" {
                "q/p0 mean +- 1 sd"
            } else {
                "qT/p0 mean +- 1 sd"
            },
            color,
            points: sd_band(&stats),
        });
        series.push(Series {
            name,
            color,
            points: stats.iter().map(|(x, s)| (*x, s.mean)).collect(),
            markers: false,
        });
        for (k, c) in per_seed.iter().enumerate() {
            series.push(Series {
                name: if k == 0 && name == "q/p0" {
                    "each seed"
                } else {
                    ""
                },
                color: GREY,
                points: c.clone(),
                markers: false,
            });
        }
    }
    let title = format!(
        "Triaxial compression at constant pressure, {} seeds",
        outputs.len()
    );
    LineFigure {
        title: &title,
        x_label: "gamma / Delta0",
        y_label: "stress / p0",
        series,
        bands: vec![],
        areas,
        legend: SeriesLabelPosition::LowerRight,
    }
    .write(stem)
}

/// Figure 3 over the seeds: the forward A1111 sweep at the state nearest
/// `wanted` (gamma/Delta0) of each seed as a thin line, the mean and a band
/// of one standard deviation at each amplitude every seed's sweep has (the
/// amplitudes are the pipeline's, so the seeds share them; a probe that did
/// not converge leaves its amplitude out of its seed's sweep).
fn figure3(outputs: &[(u64, PathBuf, RunOutput)], wanted: f64, stem: &Path) -> Result<()> {
    let sweeps: Vec<(f64, Vec<(f64, f64)>)> = outputs
        .iter()
        .filter_map(|(_, _, o)| {
            let (g, tensor) = o
                .tensors
                .iter()
                .min_by(|a, b| (a.0 - wanted).abs().total_cmp(&(b.0 - wanted).abs()))?;
            let sweep = tensor.forward("A1111")?;
            Some((
                *g,
                sweep
                    .points
                    .iter()
                    .map(|p| (p.amplitude.log10(), p.value / 1e6))
                    .collect(),
            ))
        })
        .collect();
    if sweeps.is_empty() {
        return Ok(());
    }
    let mut amplitudes: Vec<f64> = sweeps[0].1.iter().map(|p| p.0).collect();
    amplitudes.retain(|x| sweeps.iter().all(|(_, s)| s.iter().any(|p| p.0 == *x)));
    let stats: Vec<(f64, Stats)> = amplitudes
        .iter()
        .filter_map(|&x| {
            let at = sweeps
                .iter()
                .filter_map(|(_, s)| s.iter().find(|p| p.0 == x));
            Some((x, Stats::of(at.map(|p| p.1))?))
        })
        .collect();
    let mut series = vec![Series {
        name: "A1111 (forward), mean",
        color: BLACK,
        points: stats.iter().map(|(x, s)| (*x, s.mean)).collect(),
        markers: true,
    }];
    for (k, (_, points)) in sweeps.iter().enumerate() {
        series.push(Series {
            name: if k == 0 { "each seed" } else { "" },
            color: GREY,
            points: points.clone(),
            markers: false,
        });
    }
    let mut states: Vec<String> = sweeps.iter().map(|(g, _)| format!("{g:.2}")).collect();
    states.dedup();
    let title = format!(
        "A1111 against probe amplitude at gamma/Delta0 = {}, {} seeds",
        states.join(", "),
        sweeps.len()
    );
    LineFigure {
        title: &title,
        x_label: "log10 probe amplitude",
        y_label: "A1111 (MPa)",
        series,
        bands: vec![],
        areas: vec![Area {
            name: "mean +- 1 sd",
            color: BLACK,
            points: sd_band(&stats),
        }],
        legend: SeriesLabelPosition::UpperRight,
    }
    .write(stem)
}

/// Figure 4 over the seeds: D/Gs^4 at each snapshot, the mean with a band
/// of one standard deviation and each seed's states as a thin line.
fn figure4(
    report: &EnsembleReport,
    outputs: &[(u64, PathBuf, RunOutput)],
    stem: &Path,
) -> Result<()> {
    let stats: Vec<(f64, Stats)> = report
        .states
        .iter()
        .filter_map(|s| Some((s.target_gamma_over_delta0, s.discriminant_over_gs4?)))
        .collect();
    let mut series = vec![Series {
        name: "D / Gs^4, mean",
        color: BLACK,
        points: stats.iter().map(|(x, s)| (*x, s.mean)).collect(),
        markers: true,
    }];
    for (k, (_, _, o)) in outputs.iter().enumerate() {
        if let Some(r) = &o.report {
            series.push(Series {
                name: if k == 0 { "each seed" } else { "" },
                color: GREY,
                points: r
                    .states
                    .iter()
                    .filter_map(|s| Some((s.gamma_over_delta0, s.discriminant_over_gs4?)))
                    .collect(),
                markers: false,
            });
        }
    }
    let title = format!(
        "Discriminant of the acoustic tensor, {} seeds",
        outputs.len()
    );
    LineFigure {
        title: &title,
        x_label: "gamma / Delta0",
        y_label: "(T2^2 - 4 T1 T3) / Gs^4",
        series,
        bands: vec![],
        areas: vec![Area {
            name: "mean +- 1 sd",
            color: BLACK,
            points: sd_band(&stats),
        }],
        legend: SeriesLabelPosition::LowerRight,
    }
    .write(stem)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_of_known_values() {
        let s = Stats::of([1.0, 2.0, 3.0, f64::NAN]).unwrap();
        assert_eq!(s.n, 3);
        assert_eq!(s.mean, 2.0);
        assert_eq!(s.sd, Some(1.0));
        assert!((s.sem.unwrap() - 1.0 / 3f64.sqrt()).abs() < 1e-15);
        let one = Stats::of([5.0]).unwrap();
        assert_eq!((one.n, one.mean, one.sd, one.sem), (1, 5.0, None, None));
        assert!(Stats::of([]).is_none());
    }

    #[test]
    fn interpolation_on_a_polyline() {
        let p = [(0.0, 0.0), (1.0, 2.0), (2.0, 0.0)];
        assert_eq!(interpolate(&p, 0.5), Some(1.0));
        assert_eq!(interpolate(&p, 1.0), Some(2.0));
        assert_eq!(interpolate(&p, 0.0), Some(0.0));
        assert_eq!(interpolate(&p, 2.5), None);
    }
}
