//! Plateaus of a stiffness-versus-amplitude sweep (SPEC section 6, paper Fig. 3).
//!
//! A(amplitude) shows an elastic plateau at small amplitude (no contact changes
//! sliding), a transition, a second inelastic yet linear plateau around 5e-5,
//! then breakdown. The paper builds the acoustic tensor from the second one.
//! A plateau here is a maximal run of consecutive sweep points (amplitudes
//! increasing, log-spaced) whose values all lie within a relative tolerance of
//! the run's median, with at least `min_points` points. Runs are grown greedily
//! from the left: from a start point the run is extended while the criterion
//! holds, and the next search starts after it. When a plateau is not there the
//! report says so; it never invents one.

use super::AnalysisError;
use serde::{Deserialize, Serialize};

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
}

impl Default for PlateauParams {
    fn default() -> Self {
        Self {
            elastic_rel_tol: 0.01,
            inelastic_rel_tol: 0.03,
            min_points: 3,
            reference_amplitude: 5e-5,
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
}

/// What [`find_plateaus`] found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlateauReport {
    /// The run starting at the smallest amplitude (elastic tolerance), if any.
    pub elastic: Option<Plateau>,
    /// The second, inelastic plateau, if there is one.
    pub inelastic: Option<Plateau>,
    /// All runs found after the elastic one (inelastic tolerance), including
    /// those rejected as the same level as the elastic plateau.
    pub candidates: Vec<Plateau>,
    /// Plain-language notes: what was not found and why, choices made.
    pub notes: Vec<String>,
}

fn median(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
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
                runs.push(Plateau {
                    first_amplitude: sweep[i].0,
                    last_amplitude: sweep[end].0,
                    value,
                    spread,
                    indices: (i..=end).collect(),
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
    /// Checks each parameter; the error names it.
    pub fn validate(&self) -> Result<(), AnalysisError> {
        validate_params(self)
    }
}

fn validate(sweep: &[(f64, f64)], params: &PlateauParams) -> Result<(), AnalysisError> {
    validate_params(params)?;
    validate_sweep(sweep)
}

fn validate_params(params: &PlateauParams) -> Result<(), AnalysisError> {
    let tol_ok = |t: f64| t.is_finite() && t > 0.0 && t < 1.0;
    if !tol_ok(params.elastic_rel_tol) {
        return Err(AnalysisError::InvalidParameter {
            name: "elastic_rel_tol",
            value: params.elastic_rel_tol,
            reason: "must lie in (0, 1)",
        });
    }
    if !tol_ok(params.inelastic_rel_tol) {
        return Err(AnalysisError::InvalidParameter {
            name: "inelastic_rel_tol",
            value: params.inelastic_rel_tol,
            reason: "must lie in (0, 1)",
        });
    }
    if params.min_points < 2 {
        return Err(AnalysisError::InvalidParameter {
            name: "min_points",
            value: params.min_points as f64,
            reason: "must be >= 2",
        });
    }
    if !(params.reference_amplitude.is_finite() && params.reference_amplitude > 0.0) {
        return Err(AnalysisError::InvalidParameter {
            name: "reference_amplitude",
            value: params.reference_amplitude,
            reason: "must be a finite amplitude > 0",
        });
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
/// (amplitudes > 0, strictly increasing). The elastic plateau is the first run
/// (elastic tolerance); the inelastic one is chosen among the later runs
/// (inelastic tolerance) whose value differs from the elastic value by more
/// than `inelastic_rel_tol`, preferring the run containing, else nearest to,
/// `reference_amplitude`. Without an elastic plateau no inelastic one is
/// reported (it is defined as the second level), but the runs are listed in
/// `candidates`. Non-finite values break runs.
pub fn find_plateaus(
    sweep: &[(f64, f64)],
    params: &PlateauParams,
) -> Result<PlateauReport, AnalysisError> {
    validate(sweep, params)?;
    let mut notes = Vec::new();
    if sweep.iter().any(|&(_, v)| !v.is_finite()) {
        notes.push("non-finite values in the sweep break plateau runs".to_string());
    }
    let elastic = find_runs(sweep, params.elastic_rel_tol, params.min_points, 0)
        .into_iter()
        .next();
    let search_from = elastic
        .as_ref()
        .map_or(0, |e| e.indices[e.indices.len() - 1] + 1);
    let candidates = find_runs(
        sweep,
        params.inelastic_rel_tol,
        params.min_points,
        search_from,
    );
    let Some(el) = elastic.as_ref() else {
        notes.push(format!(
            "no elastic plateau: no run of >= {} points within {}% of its median",
            params.min_points,
            100.0 * params.elastic_rel_tol
        ));
        notes.push(
            "no inelastic plateau reported: it is the second level and there is no first"
                .to_string(),
        );
        return Ok(PlateauReport {
            elastic,
            inelastic: None,
            candidates,
            notes,
        });
    };
    if el.indices[0] != 0 {
        notes.push(format!(
            "elastic plateau starts at amplitude {:e} (index {}), not at the first point",
            el.first_amplitude, el.indices[0]
        ));
    }
    let distinct: Vec<&Plateau> = candidates
        .iter()
        .filter(|c| (c.value - el.value).abs() > params.inelastic_rel_tol * el.value.abs())
        .collect();
    let same_level = candidates.len() - distinct.len();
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
             median and distinct from the elastic value {:e}",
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
}
