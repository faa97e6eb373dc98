//! Evaluate: the acoustic-tensor test at every frozen state (SPEC 7), the
//! onset of localization along the shear, and the study's report
//! (`results/<pipeline>/report.json`, schema `data-schema/report.schema.json`).
//!
//! The closed form (T1, T2, T3 from five moduli, paper eqs. 5-9) is checked at
//! every state against a direct scan of det Q(psi) over the full measured
//! tensor, which uses every measured component (A1313 in the 1-3 plane where
//! the closed form uses A1212, so the two differ by the axisymmetry error).

use super::StageError;
use super::assemble::{PlateauChoice, StateTensor};
use crate::analysis::acoustic::{
    self, LocalizationParams, Moduli, StiffnessTensor, Verdict, scan_min,
};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The prepared isotropic state, as the report gives it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PreparedSummary {
    pub phi: f64,
    pub z: f64,
    pub z_no_rattlers: f64,
    /// Pressure (Pa).
    pub p: f64,
    /// The Delta0 the strains are normalized by.
    pub delta0: f64,
}

/// One frozen state: where it sits on the shear, and its assembled tensor.
#[derive(Debug, Clone)]
pub struct StateInput<'a> {
    pub target_gamma_over_delta0: f64,
    pub gamma_over_delta0: f64,
    pub q_over_p0: f64,
    pub qn_over_p0: f64,
    pub qt_over_p0: f64,
    /// Object hash of the snapshot.
    pub snapshot: String,
    pub tensor: &'a StateTensor,
}

/// Everything evaluate reads.
#[derive(Debug, Clone)]
pub struct EvaluateInput<'a> {
    pub pipeline: String,
    pub prepared: PreparedSummary,
    pub states: Vec<StateInput<'a>>,
    pub peak_q_over_p0: Option<f64>,
    pub peak_gamma_over_delta0: Option<f64>,
    pub peak_reached: bool,
    /// gamma/Delta0 where qT/p0 is largest along the shear.
    pub qt_peak_gamma_over_delta0: Option<f64>,
}

/// A modulus at one state (Pa): each plateau, and the one used.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModulusReport {
    pub elastic: Option<f64>,
    pub inelastic: Option<f64>,
    pub used: Option<f64>,
}

/// The numerical cross-check of one state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScanReport {
    /// min over psi in [0, 90] of det Q(psi) / Gs^3, full measured tensor.
    pub min_det_q_over_gs3: f64,
    /// The psi (degrees) of that minimum.
    pub psi_deg_at_min: f64,
    /// Whether the scan and the closed form agree that a band is possible
    /// (det Q reaches 0 exactly when the verdict is a band).
    pub agrees: bool,
}

/// One state of the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateReport {
    pub target_gamma_over_delta0: f64,
    pub gamma_over_delta0: f64,
    pub q_over_p0: f64,
    pub qn_over_p0: f64,
    pub qt_over_p0: f64,
    pub snapshot: String,
    /// Forward moduli by component ("A1111", ...).
    pub moduli: BTreeMap<String, ModulusReport>,
    /// Reverse moduli, where reverse probes were run.
    pub moduli_reverse: BTreeMap<String, ModulusReport>,
    /// Relative differences of the axisymmetric pairs ("A1122/A1133", ...).
    pub axisymmetry: BTreeMap<String, ModulusDifference>,
    #[serde(rename = "T1")]
    pub t1: Option<f64>,
    #[serde(rename = "T2")]
    pub t2: Option<f64>,
    #[serde(rename = "T3")]
    pub t3: Option<f64>,
    pub discriminant_over_gs4: Option<f64>,
    /// -T2/(2 T1) where it lies in [0, 1] (None where not admissible).
    pub cos2_psi: Option<f64>,
    pub psi_deg: Option<f64>,
    pub verdict: Option<Verdict>,
    pub scan: Option<ScanReport>,
    pub unconverged_probes: Vec<String>,
    pub notes: Vec<String>,
}

/// |a - b| / max(|a|, |b|) of an axisymmetric pair.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModulusDifference {
    pub elastic: Option<f64>,
    pub used: Option<f64>,
}

/// `results/<pipeline>/report.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub pipeline: String,
    pub prepared: PreparedSummary,
    pub plateau_used: PlateauChoice,
    /// Particle shear modulus Gs (Pa) the discriminant is normalized by.
    pub shear_modulus_gs: f64,
    pub states: Vec<StateReport>,
    /// gamma/Delta0 where D/Gs^4 changes sign to an admissible band
    /// (linear interpolation between the two states around it).
    pub onset_gamma_over_delta0: Option<f64>,
    /// The same from the numerical scan (min det Q crossing 0).
    pub onset_scan_gamma_over_delta0: Option<f64>,
    /// Band angle at onset (degrees between band normal and compression
    /// axis), interpolated like the onset.
    pub psi_deg: Option<f64>,
    pub peak_q_over_p0: Option<f64>,
    pub peak_gamma_over_delta0: Option<f64>,
    pub peak_reached: bool,
    pub qt_peak_gamma_over_delta0: Option<f64>,
    /// Whether the onset comes before the peak of q (None without both).
    pub onset_before_peak: Option<bool>,
    pub unconverged_probes: Vec<String>,
    pub notes: Vec<String>,
}

/// The five components the closed form reads.
pub const CLOSED_FORM_COMPONENTS: [&str; 5] = ["A1111", "A3333", "A1133", "A3311", "A1212"];

/// The full measured tensor from the used plateaus, with the minor
/// symmetries of a strain-driven tensor (A_ijpq = A_jipq = A_ijqp). The 23
/// shear column, not probed, follows from transverse isotropy about y1:
/// A2323 = (A2222 - A2233)/2, averaged with (A3333 - A3322)/2. None when a
/// needed component has no plateau.
pub fn measured_tensor(tensor: &StateTensor) -> Option<StiffnessTensor> {
    let mut a = StiffnessTensor::zeros();
    let get = |name: &str| tensor.used(name);
    for i in 0..3 {
        for p in 0..3 {
            a.set(
                i,
                i,
                p,
                p,
                get(&super::assemble::component_name(i, i, p, p))?,
            );
        }
    }
    let mut shear = |i: usize, j: usize, v: f64| {
        for (x, y) in [(i, j), (j, i)] {
            for (u, w) in [(i, j), (j, i)] {
                a.set(x, y, u, w, v);
            }
        }
    };
    shear(0, 1, get("A1212")?);
    shear(0, 2, get("A1313")?);
    let a2323 = (get("A2222")? - get("A2233")? + get("A3333")? - get("A3322")?) / 4.0;
    shear(1, 2, a2323);
    Some(a)
}

fn closed_form_moduli(tensor: &StateTensor) -> Result<Moduli, Vec<String>> {
    let missing: Vec<String> = CLOSED_FORM_COMPONENTS
        .iter()
        .filter(|c| tensor.used(c).is_none())
        .map(|c| c.to_string())
        .collect();
    if !missing.is_empty() {
        return Err(missing);
    }
    let v = |c: &str| tensor.used(c).expect("checked above");
    Ok(Moduli {
        a1111: v("A1111"),
        a3333: v("A3333"),
        a1133: v("A1133"),
        a3311: v("A3311"),
        a1212: v("A1212"),
    })
}

fn moduli_of(tensor: &StateTensor, sign: super::probe::Sign) -> BTreeMap<String, ModulusReport> {
    tensor
        .sweeps
        .iter()
        .filter(|s| s.sign == sign)
        .map(|s| {
            let elastic = s.plateau_value(PlateauChoice::Elastic);
            let inelastic = s.plateau_value(PlateauChoice::Inelastic);
            let used = s.plateau_value(tensor.plateau_used);
            (
                s.component.clone(),
                ModulusReport {
                    elastic,
                    inelastic,
                    used,
                },
            )
        })
        .collect()
}

/// First change of sign from `< 0` to `>= 0` between consecutive points
/// `(gamma, value, admissible)` whose second point is admissible, linearly
/// interpolated; with the index of the pair.
fn first_crossing(points: &[(f64, f64, bool)]) -> Option<(usize, f64)> {
    points.windows(2).enumerate().find_map(|(k, w)| {
        let ((g0, d0, _), (g1, d1, ok)) = (w[0], w[1]);
        if !ok {
            return None;
        }
        acoustic::onset(&[(g0, d0), (g1, d1)]).map(|g| (k, g))
    })
}

/// The localization test at every state and the study's conclusions.
pub fn evaluate(input: &EvaluateInput, params: &LocalizationParams) -> Result<Report, StageError> {
    let gs = params.shear_modulus_gs;
    let mut states = Vec::new();
    let mut unconverged = Vec::new();
    for s in &input.states {
        let t = s.tensor;
        let mut notes = Vec::new();
        let mut report = StateReport {
            target_gamma_over_delta0: s.target_gamma_over_delta0,
            gamma_over_delta0: s.gamma_over_delta0,
            q_over_p0: s.q_over_p0,
            qn_over_p0: s.qn_over_p0,
            qt_over_p0: s.qt_over_p0,
            snapshot: s.snapshot.clone(),
            moduli: moduli_of(t, super::probe::Sign::Forward),
            moduli_reverse: moduli_of(t, super::probe::Sign::Reverse),
            axisymmetry: t
                .axisymmetry
                .iter()
                .map(|c| {
                    (
                        c.pair.clone(),
                        ModulusDifference {
                            elastic: c.elastic,
                            used: c.used,
                        },
                    )
                })
                .collect(),
            t1: None,
            t2: None,
            t3: None,
            discriminant_over_gs4: None,
            cos2_psi: None,
            psi_deg: None,
            verdict: None,
            scan: None,
            unconverged_probes: t.unconverged.clone(),
            notes: Vec::new(),
        };
        unconverged.extend(t.unconverged.iter().cloned());
        for sweep in &t.sweeps {
            for n in &sweep.plateaus.notes {
                notes.push(format!("{} {:?}: {n}", sweep.component, sweep.sign));
            }
        }
        match closed_form_moduli(t) {
            Err(missing) => notes.push(format!(
                "no localization test: no {:?} plateau for {}",
                t.plateau_used,
                missing.join(", ")
            )),
            Ok(m) => {
                let l = acoustic::evaluate(&m, params).map_err(|e| StageError::Failed {
                    stage: "evaluate",
                    message: format!("state gamma/Delta0 = {}: {e}", s.gamma_over_delta0),
                })?;
                report.t1 = Some(l.coefficients.t1);
                report.t2 = Some(l.coefficients.t2);
                report.t3 = Some(l.coefficients.t3);
                report.discriminant_over_gs4 = Some(l.discriminant_over_gs4);
                report.cos2_psi = l.double_root_c2;
                report.psi_deg = l.psi_deg;
                report.verdict = Some(l.verdict);
                if let Some(full) = measured_tensor(t) {
                    let (psi, min) = scan_min(&full);
                    let band_scan = min <= 0.0;
                    // at D = 0 within tolerance, either answer is right
                    let agrees = band_scan == l.band_possible() || l.discriminant == 0.0;
                    report.scan = Some(ScanReport {
                        min_det_q_over_gs3: min / gs.powi(3),
                        psi_deg_at_min: psi,
                        agrees,
                    });
                    if !agrees {
                        notes.push(format!(
                            "closed form ({:?}) and scan of det Q (min {:.3e} Gs^3 at {psi:.1} deg) disagree",
                            l.verdict,
                            min / gs.powi(3)
                        ));
                    }
                } else {
                    notes.push(
                        "no scan of det Q: a normal component of the full tensor has no plateau"
                            .to_string(),
                    );
                }
            }
        }
        report.notes = notes;
        states.push(report);
    }

    let closed: Vec<(f64, f64, bool)> = states
        .iter()
        .filter_map(|s| {
            s.discriminant_over_gs4
                .map(|d| (s.gamma_over_delta0, d, s.verdict == Some(Verdict::Band)))
        })
        .collect();
    let scan: Vec<(f64, f64, bool)> = states
        .iter()
        .filter_map(|s| {
            s.scan
                .map(|c| (s.gamma_over_delta0, -c.min_det_q_over_gs3, true))
        })
        .collect();
    let mut notes = Vec::new();
    let crossing = first_crossing(&closed);
    let onset = crossing.map(|(_, g)| g);
    let psi_deg = crossing.and_then(|(k, g)| {
        let (g0, g1) = (closed[k].0, closed[k + 1].0);
        let psi = |g: f64| {
            states
                .iter()
                .find(|s| s.gamma_over_delta0 == g)
                .and_then(|s| s.psi_deg)
        };
        match (psi(g0), psi(g1)) {
            (Some(a), Some(b)) => Some(a + (b - a) * (g - g0) / (g1 - g0)),
            (_, b) => b,
        }
    });
    match onset {
        Some(g) => notes.push(format!(
            "the discriminant changes sign at gamma/Delta0 = {g:.3} (interpolated)"
        )),
        None => {
            if closed.iter().any(|&(_, d, band)| d >= 0.0 && band)
                && !closed.iter().any(|&(_, d, _)| d < 0.0)
            {
                notes.push(
                    "a band is possible at every sheared state: the sign change lies before the first"
                        .to_string(),
                );
            } else {
                notes.push("no sign change of the discriminant in the states probed".to_string());
            }
        }
    }
    let onset_scan = first_crossing(&scan).map(|(_, g)| g);
    if onset.is_some() != onset_scan.is_some() {
        notes.push(format!(
            "closed-form onset {onset:?} and scan onset {onset_scan:?} disagree"
        ));
    }
    if !unconverged.is_empty() {
        notes.push(format!(
            "{} probe(s) did not converge and were left out: {}",
            unconverged.len(),
            unconverged.join(", ")
        ));
    }
    let onset_before_peak = match (onset, input.peak_gamma_over_delta0) {
        (Some(o), Some(p)) if input.peak_reached => Some(o < p),
        (Some(_), Some(_)) => Some(true), // q still rising at the end: any onset is before its peak
        _ => None,
    };
    Ok(Report {
        pipeline: input.pipeline.clone(),
        prepared: input.prepared,
        plateau_used: input
            .states
            .first()
            .map_or(PlateauChoice::Inelastic, |s| s.tensor.plateau_used),
        shear_modulus_gs: gs,
        states,
        onset_gamma_over_delta0: onset,
        onset_scan_gamma_over_delta0: onset_scan,
        psi_deg,
        peak_q_over_p0: input.peak_q_over_p0,
        peak_gamma_over_delta0: input.peak_gamma_over_delta0,
        peak_reached: input.peak_reached,
        qt_peak_gamma_over_delta0: input.qt_peak_gamma_over_delta0,
        onset_before_peak,
        unconverged_probes: unconverged,
        notes,
    })
}

impl Report {
    /// The summary `shearband run` prints.
    pub fn summary(&self) -> String {
        let mut s = String::new();
        let opt = |v: Option<f64>, f: &dyn Fn(f64) -> String| v.map_or("-".to_string(), f);
        s.push_str(&format!(
            "{:>8} {:>7} {:>7} {:>11} {:>11} {:>11} {:>11} {:>11} {:>12} {:>7}  verdict\n",
            "g/D0", "q/p0", "qT/p0", "A1111", "A3333", "A1133", "A3311", "A1212", "D/Gs^4", "psi"
        ));
        for st in &self.states {
            let m = |c: &str| {
                opt(st.moduli.get(c).and_then(|m| m.used), &|v| {
                    format!("{:.4e}", v)
                })
            };
            s.push_str(&format!(
                "{:>8.3} {:>7.4} {:>7.4} {:>11} {:>11} {:>11} {:>11} {:>11} {:>12} {:>7}  {}\n",
                st.gamma_over_delta0,
                st.q_over_p0,
                st.qt_over_p0,
                m("A1111"),
                m("A3333"),
                m("A1133"),
                m("A3311"),
                m("A1212"),
                opt(st.discriminant_over_gs4, &|v| format!("{v:.3e}")),
                opt(st.psi_deg, &|v| format!("{v:.1}")),
                st.verdict.map_or("-".to_string(), |v| format!("{v:?}")),
            ));
        }
        s.push_str(&format!(
            "onset of localization: gamma/Delta0 = {} (scan of det Q: {}), psi = {} deg; peak q/p0 = {} at gamma/Delta0 = {}{}\n",
            opt(self.onset_gamma_over_delta0, &|v| format!("{v:.3}")),
            opt(self.onset_scan_gamma_over_delta0, &|v| format!("{v:.3}")),
            opt(self.psi_deg, &|v| format!("{v:.1}")),
            opt(self.peak_q_over_p0, &|v| format!("{v:.4}")),
            opt(self.peak_gamma_over_delta0, &|v| format!("{v:.3}")),
            if self.peak_reached { "" } else { " (not reached: q still rising)" },
        ));
        if !self.unconverged_probes.is_empty() {
            s.push_str(&format!(
                "NOT CONVERGED, left out: {}\n",
                self.unconverged_probes.join(", ")
            ));
        }
        s
    }
}
