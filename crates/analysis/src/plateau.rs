//! Plateaus of a stiffness-versus-amplitude sweep (SPEC section 6, paper Fig. 3).
//!
//! A(amplitude) shows an elastic plateau at small amplitude (no contact changes
//! sliding), a transition, a second inelastic yet linear plateau around 5e-5,
//! then breakdown. The paper builds the acoustic tensor from the second one.
//!
//! A *run* here is a maximal stretch of consecutive sweep points (amplitudes
//! increasing, log-spaced) whose values all lie within a relative tolerance of
//! the run's median, with at least `min_points` points. Runs are grown greedily
//! from the left: from a start point the run is extended while the criterion
//! holds, and the next search starts after it. A run becomes a plateau only if
//! it passes these rules; a run that fails one is *withheld* (listed in
//! [`PlateauReport::withheld`] with its reason), never relabelled:
//!
//! - Elastic plateau: the first run at the elastic tolerance, and only if it
//!   starts at the smallest amplitude of the sweep (index 0): a sweep that
//!   softens from its first point has no elastic plateau in range, and the
//!   first flat run found later is not one.
//! - Elastic plateau: no contact starts sliding in any of its probes (SPEC 6:
//!   "no contact changes sliding"). The elastic range ends where contacts
//!   start to slide, so a first run from index 0 is cut before its first
//!   probe with a contact starting to slide, and is the elastic plateau if
//!   at least `min_points` points remain. The finder takes the per-point counts of
//!   contacts that started sliding ([`find_plateaus_with_sliding`]); without
//!   them ([`find_plateaus`]) this rule cannot be applied and a note says so.
//! - Both plateaus: not a slope. Three points within 3% of their median span
//!   2/3 of a decade and can lie on a steady trend of up to ~0.04 in
//!   d ln|A| / d ln a. The least-squares slope of ln|A| against ln a over the
//!   run must not exceed `max_log_slope` in magnitude. (At the default
//!   tolerances it can only bite on inelastic runs: three points within 1%
//!   of their median over 2/3 of a decade have a slope of at most 0.013.)
//! - Inelastic plateau: a run at the inelastic tolerance after the elastic
//!   plateau, not a slope, whose level differs from the elastic one by more
//!   than `inelastic_rel_tol`; the one containing (else nearest)
//!   `reference_amplitude` when there are several. The first run at the
//!   elastic tolerance is the sweep's *first level* whether it is labelled
//!   elastic or withheld as elastic: the inelastic plateau is sought after it
//!   and must differ from its value, so the elastic labelling rules never
//!   move the inelastic plateau. Without a first level no inelastic plateau
//!   is reported: it is the second level, and a flat stretch of noise is not
//!   a plateau by itself.
//!
//! When a plateau is not there the report says so; it never invents one.

use super::AnalysisError;
use serde::{Deserialize, Serialize};
use shearband_params::ParamError;

/// Parameters of [`find_plateaus`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlateauParams {
    /// Relative tolerance of the elastic (first) plateau: every value within
    /// elastic_rel_tol * |median| of the run's median. Default 1%.
    pub elastic_rel_tol: f64,
    /// Relative tolerance of the inelastic (second) plateau, which is noisier
    /// (contacts slide during the probe). Also the least relative difference
    /// from the elastic value for a run to count as a distinct level. Default 3%.
    pub inelastic_rel_tol: f64,
    /// Fewest points in a plateau (>= 2). Default 3 (one decade at the default
    /// 3 points per decade).
    pub min_points: usize,
    /// Amplitude the inelastic plateau is expected around; among candidate
    /// runs the one containing it, else the nearest in log amplitude, is chosen.
    /// Default 5e-5 (the paper's probes).
    pub reference_amplitude: f64,
    /// Largest |d ln|A| / d ln a| (least-squares slope of ln|value| against
    /// ln amplitude over the run) of a plateau; a steeper run is withheld as a
    /// slope. Must lie in (0, 1). Default 0.02.
    ///
    /// Why 0.02: the tolerance alone lets three points within 3% of their
    /// median, spanning 2/3 of a decade (ln span 1.535), rise steadily by
    /// ln(1.03/0.97) = 0.060, a slope of 0.039; any steeper trend already
    /// fails the tolerance, so the bound only matters below that. At 0.02 a
    /// trend accounts for at most half of the allowed spread over the
    /// shortest run (0.02 x 1.535 / 2 = 1.5% either side of the median, half
    /// of 3%): a run whose values move more by trend than by scatter is a
    /// slope, not a level. For the paper's question the trend is the point:
    /// a slope of 0.02 is a modulus changing by 4.7% per decade of amplitude,
    /// not an amplitude-independent (linear) response. A flat level with
    /// scatter of +-0.5% (the tests' 1e-3 and probes' relaxation noise are
    /// well below that) fits a slope of at most 0.007 over 2/3 decade.
    pub max_log_slope: f64,
}

impl Default for PlateauParams {
    fn default() -> Self {
        Self {
            elastic_rel_tol: 0.01,
            inelastic_rel_tol: 0.03,
            min_points: 3,
            reference_amplitude: 5e-5,
            max_log_slope: 0.02,
        }
    }
}

/// One plateau: a run of consecutive sweep points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plateau {
    /// Amplitude of the first point of the run.
    pub first_amplitude: f64,
    /// Amplitude of the last point of the run.
    pub last_amplitude: f64,
    /// Median value of the run (same unit as the sweep values, e.g. Pa).
    pub value: f64,
    /// max |v - median| / |median| over the run (dimensionless).
    pub spread: f64,
    /// Indices of the run's points in the sweep (consecutive, increasing).
    pub indices: Vec<usize>,
    /// Least-squares slope of ln|value| against ln amplitude over the run
    /// (dimensionless; 0 on a level, compare `PlateauParams::max_log_slope`).
    pub log_slope: f64,
}

/// A run of points flat within its tolerance that a rule keeps from being
/// a plateau (see the module doc): what it would have been, and why not.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Withheld {
    /// "elastic" or "inelastic": the plateau it was withheld as.
    pub level: String,
    /// Amplitude of the first point of the run.
    pub first_amplitude: f64,
    /// Amplitude of the last point of the run.
    pub last_amplitude: f64,
    /// Median value of the run (same unit as the sweep values).
    pub value: f64,
    /// Every rule it fails, in plain language ("; " between them).
    pub reason: String,
}

impl Withheld {
    fn of(level: &str, run: &Plateau, reason: String) -> Self {
        Self {
            level: level.to_string(),
            first_amplitude: run.first_amplitude,
            last_amplitude: run.last_amplitude,
            value: run.value,
            reason,
        }
    }
}

/// What [`find_plateaus`] found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlateauReport {
    /// The run starting at the smallest amplitude (elastic tolerance), if any.
    pub elastic: Option<Plateau>,
    /// The second, inelastic plateau, if there is one.
    pub inelastic: Option<Plateau>,
    /// All runs found after the first level (the elastic plateau, or the run
    /// withheld as elastic; from the first point when there is neither) at
    /// the inelastic tolerance that are not slopes,
    /// including those rejected as the same level as the elastic plateau.
    pub candidates: Vec<Plateau>,
    /// Runs that a rule kept from being the elastic or inelastic plateau
    /// (an elastic run not starting at the first point, or with contacts
    /// starting to slide in its probes; a run of either level that is a
    /// slope), each with its reason.
    pub withheld: Vec<Withheld>,
    /// Plain-language notes: what was not found and why, choices made.
    pub notes: Vec<String>,
}

/// The median of `values` (the mean of the middle two for an even count;
/// not for an empty slice).
pub fn median(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Least-squares slope of ln|value| against ln amplitude over `indices`
/// (0 for fewer than two points).
fn log_slope(sweep: &[(f64, f64)], indices: &[usize]) -> f64 {
    let n = indices.len() as f64;
    if indices.len() < 2 {
        return 0.0;
    }
    let xy: Vec<(f64, f64)> = indices
        .iter()
        .map(|&k| (sweep[k].0.ln(), sweep[k].1.abs().ln()))
        .collect();
    let (mx, my) = xy
        .iter()
        .fold((0.0, 0.0), |(a, b), &(x, y)| (a + x / n, b + y / n));
    let (sxy, sxx) = xy.iter().fold((0.0, 0.0), |(a, b), &(x, y)| {
        (a + (x - mx) * (y - my), b + (x - mx) * (x - mx))
    });
    sxy / sxx
}

/// (median, spread) of a window if all its values lie within rel_tol of the
/// median, else None.
fn window_fit(values: &[f64], rel_tol: f64) -> Option<(f64, f64)> {
    if values.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let m = median(values);
    if m == 0.0 {
        return None;
    }
    let spread = values
        .iter()
        .fold(0.0_f64, |s, v| s.max((v - m).abs() / m.abs()));
    (spread <= rel_tol).then_some((m, spread))
}

/// The run made of the sweep points `indices` (consecutive), if they lie
/// within `rel_tol` of their median.
fn run_of(sweep: &[(f64, f64)], indices: &[usize], rel_tol: f64) -> Option<Plateau> {
    let (&first, &last) = (indices.first()?, indices.last()?);
    let values: Vec<f64> = indices.iter().map(|&k| sweep[k].1).collect();
    let (value, spread) = window_fit(&values, rel_tol)?;
    Some(Plateau {
        first_amplitude: sweep[first].0,
        last_amplitude: sweep[last].0,
        value,
        spread,
        log_slope: log_slope(sweep, indices),
        indices: indices.to_vec(),
    })
}

/// Runs (plateaus) of at least `min_points` consecutive points whose values
/// stay within `rel_tol` of the run's median, searched from index `start` on,
/// grown greedily left to right and not overlapping. No validation of the
/// sweep; see [`find_plateaus`].
pub fn find_runs(
    sweep: &[(f64, f64)],
    rel_tol: f64,
    min_points: usize,
    start: usize,
) -> Vec<Plateau> {
    let values: Vec<f64> = sweep.iter().map(|&(_, v)| v).collect();
    let n = values.len();
    let mut runs = Vec::new();
    let mut i = start;
    while i < n {
        let mut end = i; // inclusive end of the longest valid window from i
        let mut fit = None;
        for j in i..n {
            match window_fit(&values[i..=j], rel_tol) {
                Some(f) => {
                    end = j;
                    fit = Some(f);
                }
                None => break,
            }
        }
        match fit {
            Some((value, spread)) if end + 1 - i >= min_points.max(1) => {
                let indices: Vec<usize> = (i..=end).collect();
                runs.push(Plateau {
                    first_amplitude: sweep[i].0,
                    last_amplitude: sweep[end].0,
                    value,
                    spread,
                    log_slope: log_slope(sweep, &indices),
                    indices,
                });
                i = end + 1;
            }
            _ => i += 1,
        }
    }
    runs
}

/// Distance in decades from amplitude `a` to the run's amplitude range (0 when
/// the run contains it).
fn log_distance(p: &Plateau, a: f64) -> f64 {
    let (lo, hi, x) = (
        p.first_amplitude.log10(),
        p.last_amplitude.log10(),
        a.log10(),
    );
    if x < lo {
        lo - x
    } else if x > hi {
        x - hi
    } else {
        0.0
    }
}

impl PlateauParams {
    /// Checks each parameter; the error names it, relative to this table.
    pub fn validate(&self) -> Result<(), ParamError> {
        validate_params(self)
    }
}

fn validate(sweep: &[(f64, f64)], params: &PlateauParams) -> Result<(), AnalysisError> {
    validate_params(params)?;
    validate_sweep(sweep)
}

fn validate_params(params: &PlateauParams) -> Result<(), ParamError> {
    let tol_ok = |t: f64| t.is_finite() && t > 0.0 && t < 1.0;
    if !tol_ok(params.elastic_rel_tol) {
        return Err(ParamError::new(
            "elastic_rel_tol",
            params.elastic_rel_tol,
            "must lie in (0, 1)",
        ));
    }
    if !tol_ok(params.inelastic_rel_tol) {
        return Err(ParamError::new(
            "inelastic_rel_tol",
            params.inelastic_rel_tol,
            "must lie in (0, 1)",
        ));
    }
    if params.min_points < 2 {
        return Err(ParamError::new(
            "min_points",
            params.min_points as f64,
            "must be >= 2",
        ));
    }
    if !(params.reference_amplitude.is_finite() && params.reference_amplitude > 0.0) {
        return Err(ParamError::new(
            "reference_amplitude",
            params.reference_amplitude,
            "must be a finite amplitude > 0",
        ));
    }
    if !(params.max_log_slope.is_finite()
        && params.max_log_slope > 0.0
        && params.max_log_slope < 1.0)
    {
        return Err(ParamError::new(
            "max_log_slope",
            params.max_log_slope,
            "must lie in (0, 1)",
        ));
    }
    Ok(())
}

fn validate_sweep(sweep: &[(f64, f64)]) -> Result<(), AnalysisError> {
    for (k, &(a, _)) in sweep.iter().enumerate() {
        if !(a.is_finite() && a > 0.0) {
            return Err(AnalysisError::InvalidInput(format!(
                "amplitude {a} at index {k} is not finite and > 0"
            )));
        }
        if k > 0 && a <= sweep[k - 1].0 {
            return Err(AnalysisError::InvalidInput(format!(
                "amplitudes must increase: {} then {a} at index {k}",
                sweep[k - 1].0
            )));
        }
    }
    Ok(())
}

/// Elastic and inelastic plateaus of an amplitude sweep `(amplitude, value)`
/// (amplitudes > 0, strictly increasing), for callers without contact data:
/// [`find_plateaus_with_sliding`] without its sliding rule (a note says it
/// was not applied).
pub fn find_plateaus(
    sweep: &[(f64, f64)],
    params: &PlateauParams,
) -> Result<PlateauReport, AnalysisError> {
    find_plateaus_with_sliding(sweep, None, params)
}

/// Why `run` is not a plateau of `level` by the slope rule, if it is not.
fn slope_reason(run: &Plateau, params: &PlateauParams) -> Option<String> {
    (run.log_slope.abs() > params.max_log_slope).then(|| {
        format!(
            "a slope, not a level: d ln|A| / d ln a = {:.3} over the run, beyond max_log_slope {}",
            run.log_slope, params.max_log_slope
        )
    })
}

/// Elastic and inelastic plateaus of an amplitude sweep `(amplitude, value)`
/// (amplitudes > 0, strictly increasing), by the rules of the module doc.
/// `started_sliding`, when given, holds for each sweep point the number of
/// contacts that started sliding between the reference and the relaxed
/// probe (same length as `sweep`); an elastic run with any is withheld.
/// The first run (elastic tolerance) is the first level; it is the elastic
/// plateau if it starts at index 0, is not a slope and has no contact
/// starting to slide, else it is withheld as elastic. The inelastic plateau
/// is chosen among the runs after the first level (inelastic tolerance) that
/// are not slopes and whose value differs from the first level's by more
/// than `inelastic_rel_tol`, preferring the run containing, else nearest to,
/// `reference_amplitude`. Without a first level no inelastic plateau is
/// reported (it is defined as the second level), but the runs are listed in
/// `candidates`. Runs failing a rule are listed in `withheld` with the
/// reason. Non-finite values break runs.
pub fn find_plateaus_with_sliding(
    sweep: &[(f64, f64)],
    started_sliding: Option<&[usize]>,
    params: &PlateauParams,
) -> Result<PlateauReport, AnalysisError> {
    validate(sweep, params)?;
    if let Some(s) = started_sliding
        && s.len() != sweep.len()
    {
        return Err(AnalysisError::InvalidInput(format!(
            "{} started-sliding counts for a sweep of {} points",
            s.len(),
            sweep.len()
        )));
    }
    let mut notes = Vec::new();
    let mut withheld = Vec::new();
    if sweep.iter().any(|&(_, v)| !v.is_finite()) {
        notes.push("non-finite values in the sweep break plateau runs".to_string());
    }
    if started_sliding.is_none() {
        notes.push(
            "no contact data: the elastic plateau was not checked for contacts starting to slide"
                .to_string(),
        );
    }
    let first = find_runs(sweep, params.elastic_rel_tol, params.min_points, 0)
        .into_iter()
        .next();
    let elastic = match first.clone() {
        None => {
            notes.push(format!(
                "no elastic plateau: no run of >= {} points within {}% of its median",
                params.min_points,
                100.0 * params.elastic_rel_tol
            ));
            None
        }
        Some(run) => {
            // the elastic range ends where contacts start sliding: a run
            // that starts at the first amplitude keeps its points before the
            // first such probe when they are enough for a plateau
            let mut run = run;
            if let Some(s) = started_sliding
                && run.indices[0] == 0
                && let Some(j) = run.indices.iter().position(|&k| s[k] > 0)
                && j >= params.min_points.max(1)
                && let Some(cut) = run_of(sweep, &run.indices[..j], params.elastic_rel_tol)
            {
                notes.push(format!(
                    "the elastic plateau ends at amplitude {:e}: contacts start sliding at {:e} ({} of them), inside the flat run [{:e}, {:e}]",
                    cut.last_amplitude,
                    sweep[run.indices[j]].0,
                    s[run.indices[j]],
                    run.first_amplitude,
                    run.last_amplitude
                ));
                run = cut;
            }
            let mut reasons = Vec::new();
            if run.indices[0] != 0 {
                reasons.push(format!(
                    "starts at amplitude {:e} (index {}), not at the smallest amplitude {:e} \
                     of the sweep, which is not flat from its first point",
                    run.first_amplitude, run.indices[0], sweep[0].0
                ));
            }
            if let Some(r) = slope_reason(&run, params) {
                reasons.push(r);
            }
            if let Some(s) = started_sliding {
                let sliding: Vec<usize> = run.indices.iter().map(|&k| s[k]).collect();
                let probes = sliding.iter().filter(|&&n| n > 0).count();
                if probes > 0 {
                    reasons.push(format!(
                        "contacts started sliding in {probes} of its {} probes (up to {} in one): \
                         not elastic",
                        sliding.len(),
                        sliding.iter().max().copied().unwrap_or(0)
                    ));
                }
            }
            if reasons.is_empty() {
                Some(run)
            } else {
                let reason = reasons.join("; ");
                notes.push(format!(
                    "no elastic plateau: the first flat run [{:e}, {:e}] ({:e}) is withheld: {reason}",
                    run.first_amplitude, run.last_amplitude, run.value
                ));
                withheld.push(Withheld::of("elastic", &run, reason));
                None
            }
        }
    };
    // The first level anchors the second whether it is labelled elastic or
    // withheld as elastic: the inelastic plateau is sought after it and must
    // differ from its value (the labelling rules do not move the inelastic
    // plateau; only the slope rule does).
    let search_from = first
        .as_ref()
        .map_or(0, |e| e.indices[e.indices.len() - 1] + 1);
    let mut candidates = Vec::new();
    for run in find_runs(
        sweep,
        params.inelastic_rel_tol,
        params.min_points,
        search_from,
    ) {
        match slope_reason(&run, params) {
            Some(reason) => withheld.push(Withheld::of("inelastic", &run, reason)),
            None => candidates.push(run),
        }
    }
    let slopes = withheld.iter().filter(|w| w.level == "inelastic").count();
    if slopes > 0 {
        notes.push(format!(
            "{slopes} later run(s) withheld as slopes (|d ln|A| / d ln a| > {})",
            params.max_log_slope
        ));
    }
    let Some(el) = first.as_ref() else {
        notes.push(
            "no inelastic plateau reported: it is the second level and there is no first"
                .to_string(),
        );
        return Ok(PlateauReport {
            elastic,
            inelastic: None,
            candidates,
            withheld,
            notes,
        });
    };
    let distinct: Vec<&Plateau> = candidates
        .iter()
        .filter(|c| (c.value - el.value).abs() > params.inelastic_rel_tol * el.value.abs())
        .collect();
    let same_level = candidates.len() - distinct.len();
    if elastic.is_none() {
        notes.push(format!(
            "the inelastic plateau is sought after the first level [{:e}, {:e}] although that \
             is withheld as elastic",
            el.first_amplitude, el.last_amplitude
        ));
    }
    if same_level > 0 {
        notes.push(format!(
            "{same_level} later run(s) at the elastic level (within {}%) are not a second plateau",
            100.0 * params.inelastic_rel_tol
        ));
    }
    let reference = params.reference_amplitude;
    let inelastic = distinct
        .iter()
        .copied()
        .min_by(|a, b| log_distance(a, reference).total_cmp(&log_distance(b, reference)))
        .cloned();
    match &inelastic {
        None => notes.push(format!(
            "no second (inelastic) plateau: no later run of >= {} points within {}% of its \
             median, not a slope and distinct from the elastic value {:e}",
            params.min_points,
            100.0 * params.inelastic_rel_tol,
            el.value
        )),
        Some(p) => {
            if log_distance(p, reference) > 0.0 {
                notes.push(format!(
                    "inelastic plateau [{:e}, {:e}] does not contain the reference amplitude \
                     {reference:e}; the nearest run was taken",
                    p.first_amplitude, p.last_amplitude
                ));
            }
            if distinct.len() > 1 {
                notes.push(format!(
                    "{} distinct later runs; the one nearest the reference amplitude was taken",
                    distinct.len()
                ));
            }
        }
    }
    Ok(PlateauReport {
        elastic,
        inelastic,
        candidates,
        withheld,
        notes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_even_odd() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
    }

    #[test]
    fn flat_sweep_is_one_elastic_plateau() {
        let sweep: Vec<(f64, f64)> = (0..10)
            .map(|k| (10f64.powf(-8.0 + k as f64 / 3.0), 5.0))
            .collect();
        let r = find_plateaus(&sweep, &PlateauParams::default()).unwrap();
        let e = r.elastic.unwrap();
        assert_eq!(e.indices, (0..10).collect::<Vec<_>>());
        assert_eq!(e.value, 5.0);
        assert_eq!(e.spread, 0.0);
        assert!(r.inelastic.is_none());
        assert!(r.notes.iter().any(|n| n.contains("no second")));
    }

    #[test]
    fn rejects_bad_input() {
        let p = PlateauParams::default();
        assert!(find_plateaus(&[(1e-8, 1.0), (1e-8, 1.0)], &p).is_err());
        assert!(find_plateaus(&[(0.0, 1.0)], &p).is_err());
        let bad = PlateauParams { min_points: 1, ..p };
        assert!(find_plateaus(&[], &bad).is_err());
        assert!(find_plateaus(&[], &p).unwrap().elastic.is_none());
    }

    #[test]
    fn same_level_after_outlier_is_not_second_plateau() {
        let mut v = [100.0; 9];
        v[4] = 150.0;
        let sweep: Vec<(f64, f64)> = v
            .iter()
            .enumerate()
            .map(|(k, &x)| (10f64.powf(-8.0 + k as f64 / 3.0), x))
            .collect();
        let r = find_plateaus(&sweep, &PlateauParams::default()).unwrap();
        assert_eq!(r.elastic.unwrap().indices, vec![0, 1, 2, 3]);
        assert_eq!(r.candidates.len(), 1);
        assert!(r.inelastic.is_none());
    }

    /// 3 per decade from 1e-8.
    fn sweep_of(values: &[f64]) -> Vec<(f64, f64)> {
        values
            .iter()
            .enumerate()
            .map(|(k, &v)| (10f64.powf(-8.0 + k as f64 / 3.0), v))
            .collect()
    }

    #[test]
    fn flat_sweep_without_sliding_keeps_its_plateau() {
        let sweep = sweep_of(&[5.0; 10]);
        let r =
            find_plateaus_with_sliding(&sweep, Some(&[0; 10]), &PlateauParams::default()).unwrap();
        assert_eq!(r.elastic.unwrap().indices, (0..10).collect::<Vec<_>>());
        assert!(r.withheld.is_empty(), "{:?}", r.withheld);
        assert!(!r.notes.iter().any(|n| n.contains("no contact data")));
    }

    #[test]
    fn flat_first_run_with_sliding_contacts_is_not_elastic() {
        // flat at 400 over 1e-8 .. 1e-6, then a drop: the flat run would be
        // the elastic plateau, but contacts start sliding in its probes
        let mut v = [400e6; 12];
        for (k, x) in v.iter_mut().enumerate().skip(7) {
            *x = 400e6 * 10f64.powf(-0.3 * (k - 6) as f64 / 3.0);
        }
        let sweep = sweep_of(&v);
        let p = PlateauParams::default();
        // without contact data it is the elastic plateau
        let r = find_plateaus(&sweep, &p).unwrap();
        assert_eq!(
            r.elastic.as_ref().unwrap().indices,
            (0..7).collect::<Vec<_>>()
        );
        // contacts start sliding in the run's fourth probe: the elastic
        // plateau ends before it, on the three points without sliding
        let mut sliding = [0usize; 12];
        sliding[3] = 2;
        let r = find_plateaus_with_sliding(&sweep, Some(&sliding), &p).unwrap();
        assert_eq!(r.elastic.as_ref().unwrap().indices, vec![0, 1, 2]);
        assert!(
            r.notes.iter().any(|n| n.contains("ends at amplitude")),
            "{:?}",
            r.notes
        );
        assert!(r.withheld.is_empty(), "{:?}", r.withheld);
        // ... and in its third: too few points are left, withheld
        let mut sliding = [0usize; 12];
        sliding[2] = 2;
        let r = find_plateaus_with_sliding(&sweep, Some(&sliding), &p).unwrap();
        assert!(r.elastic.is_none(), "{:?}", r.elastic);
        assert!(r.inelastic.is_none());
        assert_eq!(r.withheld.len(), 1, "{:?}", r.withheld);
        let w = &r.withheld[0];
        assert_eq!(w.level, "elastic");
        assert_eq!((w.first_amplitude, w.value), (1e-8, 400e6));
        assert!(w.reason.contains("sliding"), "{}", w.reason);
        assert!(
            r.notes.iter().any(|n| n.contains("withheld")),
            "{:?}",
            r.notes
        );
        // sliding after the run does not matter
        let mut sliding = [0usize; 12];
        sliding[7..].fill(5);
        let r = find_plateaus_with_sliding(&sweep, Some(&sliding), &p).unwrap();
        assert_eq!(r.elastic.unwrap().indices, (0..7).collect::<Vec<_>>());
        assert!(r.withheld.is_empty());
        // a count per point, no more no less
        assert!(find_plateaus_with_sliding(&sweep, Some(&[0; 11]), &p).is_err());
    }

    #[test]
    fn run_starting_after_the_first_point_is_not_elastic() {
        // softening from the first point, then flat from index 4 on
        let v = [500.0, 470.0, 440.0, 410.0, 400.0, 400.0, 400.0, 400.0];
        let r = find_plateaus(&sweep_of(&v), &PlateauParams::default()).unwrap();
        assert!(r.elastic.is_none(), "{:?}", r.elastic);
        assert!(r.inelastic.is_none(), "{:?}", r.inelastic);
        assert_eq!(r.withheld.len(), 1, "{:?}", r.withheld);
        let w = &r.withheld[0];
        assert_eq!(w.level, "elastic");
        assert_eq!(w.value, 400.0);
        assert!((w.first_amplitude / 10f64.powf(-8.0 + 4.0 / 3.0) - 1.0).abs() < 1e-12);
        assert!(w.reason.contains("index 4"), "{}", w.reason);
    }

    #[test]
    fn slope_within_tolerance_is_withheld() {
        // elastic level, a drop, then three points within 3% of their median
        // over 2/3 of a decade on a steady slope: d ln A / d ln a = -0.035
        let s = -0.035;
        let mut v = vec![400.0, 400.0, 400.0, 300.0];
        let a0 = 10f64.powf(-8.0 + 4.0 / 3.0);
        for k in 4..7 {
            let a = 10f64.powf(-8.0 + k as f64 / 3.0);
            v.push(200.0 * (a / a0).powf(s));
        }
        v.push(100.0);
        let sweep = sweep_of(&v);
        let p = PlateauParams::default();
        let r = find_plateaus(&sweep, &p).unwrap();
        assert_eq!(r.elastic.as_ref().unwrap().indices, vec![0, 1, 2]);
        assert!(r.inelastic.is_none(), "{:?}", r.inelastic);
        assert!(r.candidates.is_empty(), "{:?}", r.candidates);
        let w: Vec<&Withheld> = r.withheld.iter().collect();
        assert_eq!(w.len(), 1, "{w:?}");
        assert_eq!(w[0].level, "inelastic");
        assert!(w[0].reason.contains("slope"), "{}", w[0].reason);
        // the same points levelled are the inelastic plateau
        let mut flat = v.clone();
        flat[4..7].fill(200.0);
        let r = find_plateaus(&sweep_of(&flat), &p).unwrap();
        let i = r.inelastic.expect("inelastic plateau");
        assert_eq!(i.indices, vec![4, 5, 6]);
        assert_eq!(i.log_slope, 0.0);
        assert!(r.withheld.is_empty());
        // a looser bound accepts the slope
        let loose = PlateauParams {
            max_log_slope: 0.05,
            ..p
        };
        let r = find_plateaus(&sweep, &loose).unwrap();
        let i = r.inelastic.expect("within a 0.05 bound");
        assert!((i.log_slope - s).abs() < 1e-12, "{}", i.log_slope);
    }

    #[test]
    fn max_log_slope_is_validated() {
        for bad in [0.0, -0.1, 1.0, f64::NAN] {
            let p = PlateauParams {
                max_log_slope: bad,
                ..Default::default()
            };
            assert!(p.validate().is_err(), "{bad}");
        }
        let p: PlateauParams = toml::from_str("min_points = 4").unwrap();
        assert_eq!(p.max_log_slope, 0.02);
    }

    #[test]
    fn withheld_first_level_still_anchors_the_inelastic_plateau() {
        let mut v = [400.0; 13];
        v[7] = 300.0;
        v[8] = 200.0;
        v[9..].fill(150.0);
        let sweep = sweep_of(&v);
        let sliding = [1usize; 13];
        let r =
            find_plateaus_with_sliding(&sweep, Some(&sliding), &PlateauParams::default()).unwrap();
        assert!(r.elastic.is_none());
        assert_eq!(r.withheld.len(), 1, "{:?}", r.withheld);
        assert_eq!(r.withheld[0].value, 400.0);
        assert_eq!(r.inelastic.unwrap().indices, vec![9, 10, 11, 12]);
    }
}
