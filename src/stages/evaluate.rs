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
use super::linear::LinearTensor;
use super::probe::ContactChanges;
use crate::analysis::acoustic::{
    self, LocalizationParams, Moduli, StiffnessTensor, Verdict, scan_min,
};
use crate::analysis::plateau::Withheld;
use crate::physics::linear_response::{Branch, LinearResponse};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// What feeds the acoustic tensor (`analysis.tensor`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TensorSource {
    /// The probes' sweeps, read as `analysis.plateau_used` says.
    #[default]
    Probes,
    /// The linear-response tensor with every contact sticking.
    Elastic,
    /// The linear-response tensor with the contacts at the Coulomb limit sliding.
    Sliding,
}

impl TensorSource {
    /// The linear-response branch it reads, if any.
    pub fn branch(self) -> Option<Branch> {
        match self {
            Self::Probes => None,
            Self::Elastic => Some(Branch::Elastic),
            Self::Sliding => Some(Branch::Sliding),
        }
    }
}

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
    /// The state's linear-response tensors, where computed.
    pub linear: Option<&'a LinearTensor>,
}

impl StateInput<'_> {
    /// The modulus `component` ("A1111", ...) from `source` (Pa): the
    /// used probe plateau, or a linear-response branch.
    pub fn modulus(&self, component: &str, source: TensorSource) -> Option<f64> {
        match source.branch() {
            None => self.tensor.used(component),
            Some(b) => {
                let [i, j, p, q] = component_indices(component)?;
                Some(self.linear?.branch(b)?.modulus(i, j, p, q))
            }
        }
    }
}

/// Zero-based (i, j, p, q) of "Aijpq".
pub fn component_indices(component: &str) -> Option<[usize; 4]> {
    let digits: Vec<usize> = component
        .strip_prefix('A')?
        .chars()
        .map(|c| c.to_digit(10).map(|d| d as usize))
        .collect::<Option<_>>()?;
    match digits[..] {
        [i, j, p, q] if [i, j, p, q].iter().all(|d| (1..=3).contains(d)) => {
            Some([i - 1, j - 1, p - 1, q - 1])
        }
        _ => None,
    }
}

/// The components a linear-response tensor gives in the report: those the
/// probes measure (the normal columns and the 12 and 13 shear moduli).
const LINEAR_REPORTED: [&str; 11] = [
    "A1111", "A2211", "A3311", "A1122", "A2222", "A3322", "A1133", "A2233", "A3333", "A1212",
    "A1313",
];

/// The full tensor of a linear response, with its minor symmetries.
fn linear_full_tensor(r: &LinearResponse) -> StiffnessTensor {
    let mut a = StiffnessTensor::zeros();
    for i in 0..3 {
        for j in 0..3 {
            for p in 0..3 {
                for q in 0..3 {
                    a.set(i, j, p, q, r.modulus(i, j, p, q));
                }
            }
        }
    }
    a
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
    /// What feeds the acoustic tensor.
    pub tensor: TensorSource,
}

/// A modulus at one state (Pa): each plateau, and the one used; what the
/// contacts did across each plateau's probes, and the runs that were not
/// taken as plateaus, with the reason.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModulusReport {
    pub elastic: Option<f64>,
    pub inelastic: Option<f64>,
    /// The linear-response tensor's, each branch where computed.
    pub linear_elastic: Option<f64>,
    pub linear_sliding: Option<f64>,
    /// What fed the acoustic tensor (`analysis.tensor`).
    pub used: Option<f64>,
    /// Contacts opened, closed, started and stopped sliding, summed over
    /// the elastic plateau's probes.
    pub elastic_changes: Option<ContactChanges>,
    /// The same over the inelastic plateau's probes.
    pub inelastic_changes: Option<ContactChanges>,
    pub withheld: Vec<Withheld>,
}

/// The numerical cross-check of one state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScanReport {
    /// min over psi in [0, 90] of det Q(psi) / Gs^3, full measured tensor
    /// (in the y1-y3 plane it reads A1313 where the closed form reads A1212).
    pub min_det_q_over_gs3: f64,
    /// The psi (degrees) of that minimum.
    pub psi_deg_at_min: f64,
    /// Whether the scan of the full tensor and the closed form agree that a
    /// band is possible (a zero within rounding agrees with either).
    pub agrees: bool,
    /// min over psi of det Q / Gs^3 of the transversely isotropic tensor of
    /// the closed form's five moduli (and A2323): the algebra's check, which
    /// must agree with the closed form at every state.
    pub closed_form_min_det_q_over_gs3: f64,
    pub closed_form_agrees: bool,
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
    /// D / Gs^4, D = T2^2 - 4 T1 T3 (its sign is the paper's reading).
    pub discriminant_over_gs4: Option<f64>,
    /// min over cos^2 psi in [0, 1] of P = T1 c^4 + T2 c^2 + T3, over Gs^2:
    /// the distance from a band (<= 0: a band is possible).
    pub margin_over_gs2: Option<f64>,
    /// cos^2 psi of the critical normal (where P is smallest on [0, 1]).
    pub cos2_psi: Option<f64>,
    /// psi (degrees) of the critical normal.
    pub psi_deg: Option<f64>,
    /// The real roots of P in [0, 1] (cos^2 psi).
    pub roots_cos2: Vec<f64>,
    /// Ranges of psi (degrees) where det Q <= 0: the possible band normals.
    pub band_psi_deg: Vec<[f64; 2]>,
    /// The verdict from the roots of P.
    pub verdict: Option<Verdict>,
    /// The paper's reading: D >= 0 with -T2/(2 T1) in [0, 1].
    pub paper_band: Option<bool>,
    pub scan: Option<ScanReport>,
    pub unconverged_probes: Vec<String>,
    pub notes: Vec<String>,
    /// Disagreements that make this state's test untrustworthy.
    pub errors: Vec<String>,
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
    /// The onset of localization: where the margin (min of P on [0, 1])
    /// reaches 0 between the last state without a band and the first with
    /// one, linearly interpolated.
    pub onset_gamma_over_delta0: Option<f64>,
    /// The states around it: [last without a band, first with one].
    pub onset_bracket: Option<[f64; 2]>,
    /// Band angle at onset (degrees between band normal and compression
    /// axis), the critical normal interpolated like the onset.
    pub psi_deg: Option<f64>,
    /// The paper's reading: the first sign change of D/Gs^4 from < 0 to
    /// >= 0, whatever the roots (interpolated).
    pub onset_paper_gamma_over_delta0: Option<f64>,
    /// The same from the numerical scan of the full tensor (min det Q
    /// crossing 0).
    pub onset_scan_gamma_over_delta0: Option<f64>,
    /// The onset read from the sweeps at each probe amplitude in
    /// [2e-5, 2e-4] instead of the used plateaus.
    pub onset_vs_reference_amplitude: Vec<OnsetAtAmplitude>,
    /// What fed the acoustic tensor (`analysis.tensor`).
    pub tensor: TensorSource,
    /// The onset from each tensor the pipeline computed at every state:
    /// the probes, and the linear response on each branch.
    pub onset_by_tensor: Vec<OnsetByTensor>,
    pub peak_q_over_p0: Option<f64>,
    pub peak_gamma_over_delta0: Option<f64>,
    pub peak_reached: bool,
    pub qt_peak_gamma_over_delta0: Option<f64>,
    /// Whether the onset comes before the peak of q (None without both).
    pub onset_before_peak: Option<bool>,
    pub unconverged_probes: Vec<String>,
    pub notes: Vec<String>,
    /// Every state's errors, prefixed by its gamma/Delta0: a non-empty list
    /// means the onset above cannot be trusted as it stands.
    pub errors: Vec<String>,
}

/// The onset with the tensor read at one probe amplitude.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OnsetAtAmplitude {
    pub amplitude: f64,
    pub onset_gamma_over_delta0: Option<f64>,
    pub onset_bracket: Option<[f64; 2]>,
    pub psi_deg: Option<f64>,
    /// States at which a closed-form component had no probe at this
    /// amplitude (left out).
    pub states_left_out: usize,
}

/// The onset with every state's tensor from one source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OnsetByTensor {
    pub tensor: TensorSource,
    pub onset_gamma_over_delta0: Option<f64>,
    pub onset_bracket: Option<[f64; 2]>,
    pub psi_deg: Option<f64>,
}

/// The probe amplitudes the onset is read at besides the used plateaus:
/// the window around the paper's "about 5e-5".
pub const ONSET_AMPLITUDE_WINDOW: [f64; 2] = [2e-5, 2e-4];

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

/// The closed form's five moduli, each read by `read`; Err with the missing
/// components.
fn closed_form_moduli(read: impl Fn(&str) -> Option<f64>) -> Result<Moduli, Vec<String>> {
    let missing: Vec<String> = CLOSED_FORM_COMPONENTS
        .iter()
        .filter(|c| read(c).is_none())
        .map(|c| c.to_string())
        .collect();
    if !missing.is_empty() {
        return Err(missing);
    }
    let v = |c: &str| read(c).expect("checked above");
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
                    linear_elastic: None,
                    linear_sliding: None,
                    used,
                    elastic_changes: s.plateau_changes.elastic,
                    inelastic_changes: s.plateau_changes.inelastic,
                    withheld: s.plateaus.withheld.clone(),
                },
            )
        })
        .collect()
}

/// The forward moduli of a state: the probes' plateaus and, where
/// computed, the linear-response tensors beside them; `used` as `source`
/// says.
fn moduli_with_linear(s: &StateInput, source: TensorSource) -> BTreeMap<String, ModulusReport> {
    let mut moduli = moduli_of(s.tensor, super::probe::Sign::Forward);
    if let Some(linear) = s.linear {
        for c in LINEAR_REPORTED {
            let [i, j, p, q] = component_indices(c).expect("a component name");
            let m = moduli
                .entry(c.to_string())
                .or_insert_with(|| ModulusReport {
                    elastic: None,
                    inelastic: None,
                    linear_elastic: None,
                    linear_sliding: None,
                    used: None,
                    elastic_changes: None,
                    inelastic_changes: None,
                    withheld: Vec::new(),
                });
            let of = |b: Branch| linear.branch(b).map(|r| r.modulus(i, j, p, q));
            m.linear_elastic = of(Branch::Elastic);
            m.linear_sliding = of(Branch::Sliding);
        }
    }
    if let Some(b) = source.branch() {
        for m in moduli.values_mut() {
            m.used = match b {
                Branch::Elastic => m.linear_elastic,
                Branch::Sliding => m.linear_sliding,
            };
        }
    }
    moduli
}

/// The onset from each source every state has (the probes' used
/// plateaus, each linear-response branch).
fn onset_by_tensor(
    input: &EvaluateInput,
    params: &LocalizationParams,
) -> Result<Vec<OnsetByTensor>, StageError> {
    let mut out = Vec::new();
    for source in [
        TensorSource::Probes,
        TensorSource::Elastic,
        TensorSource::Sliding,
    ] {
        let mut tested = Vec::new();
        for s in &input.states {
            let Ok(m) = closed_form_moduli(|c| s.modulus(c, source)) else {
                break;
            };
            let what = format!("from the {source:?} tensor");
            tested.push(Tested::of(&m, s.gamma_over_delta0, params, &what)?);
        }
        // a source some state lacks gives no onset over all of them
        if tested.len() < input.states.len() || tested.is_empty() {
            continue;
        }
        let found = onset_of(&tested);
        out.push(OnsetByTensor {
            tensor: source,
            onset_gamma_over_delta0: found.map(|(g, _, _)| g),
            onset_bracket: found.map(|(_, b, _)| b),
            psi_deg: found.and_then(|(_, _, p)| p),
        });
    }
    Ok(out)
}

/// One tested state on the way to the onset.
#[derive(Debug, Clone, Copy)]
struct Tested {
    gamma: f64,
    margin: f64,
    band: bool,
    psi_deg: Option<f64>,
}

impl Tested {
    /// The localization test of the moduli `m` of the state at `gamma`;
    /// an error names the state and `what` the moduli are.
    fn of(
        m: &Moduli,
        gamma: f64,
        params: &LocalizationParams,
        what: &str,
    ) -> Result<Self, StageError> {
        let l = acoustic::evaluate(m, params).map_err(|e| StageError::Failed {
            stage: "evaluate",
            message: format!("state gamma/Delta0 = {gamma} {what}: {e}"),
        })?;
        Ok(Self {
            gamma,
            margin: l.margin_over_gs2,
            band: l.band_possible(),
            psi_deg: l.psi_deg,
        })
    }
}

/// The onset along tested states in loading order: the first state with a
/// band after one without, the margin interpolated linearly to 0 between
/// them, and the critical angle likewise; (onset, bracket, psi).
fn onset_of(states: &[Tested]) -> Option<(f64, [f64; 2], Option<f64>)> {
    states.windows(2).find_map(|w| {
        let (a, b) = (w[0], w[1]);
        if a.band || !b.band {
            return None;
        }
        // margin a > 0 >= margin b
        let t = if a.margin > b.margin {
            a.margin / (a.margin - b.margin)
        } else {
            1.0
        };
        let g = a.gamma + t * (b.gamma - a.gamma);
        let psi = match (a.psi_deg, b.psi_deg) {
            (Some(pa), Some(pb)) => Some(pa + t * (pb - pa)),
            (_, pb) => pb,
        };
        Some((g, [a.gamma, b.gamma], psi))
    })
}

/// First change of sign from `< 0` to `>= 0` between consecutive points
/// `(gamma, value)`, linearly interpolated.
fn first_crossing(points: &[(f64, f64)]) -> Option<f64> {
    points
        .windows(2)
        .find_map(|w| acoustic::onset(&[w[0], w[1]]))
}

/// Whether det Q reaches 0 over psi, from its minimum `min` (Pa^3) against
/// the tensor's scale `s` (Pa): None when |min| is within rounding of 0.
fn scan_says_band(min: f64, s: f64) -> Option<bool> {
    (min.abs() > 1e-9 * s.powi(3)).then_some(min < 0.0)
}

/// The localization test at every state and the study's conclusions.
pub fn evaluate(input: &EvaluateInput, params: &LocalizationParams) -> Result<Report, StageError> {
    let gs = params.shear_modulus_gs;
    let mut states = Vec::new();
    let mut unconverged = Vec::new();
    let mut errors = Vec::new();
    for s in &input.states {
        let t = s.tensor;
        let mut notes = Vec::new();
        let mut state_errors = Vec::new();
        let mut report = StateReport {
            target_gamma_over_delta0: s.target_gamma_over_delta0,
            gamma_over_delta0: s.gamma_over_delta0,
            q_over_p0: s.q_over_p0,
            qn_over_p0: s.qn_over_p0,
            qt_over_p0: s.qt_over_p0,
            snapshot: s.snapshot.clone(),
            moduli: moduli_with_linear(s, input.tensor),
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
            margin_over_gs2: None,
            cos2_psi: None,
            psi_deg: None,
            roots_cos2: Vec::new(),
            band_psi_deg: Vec::new(),
            verdict: None,
            paper_band: None,
            scan: None,
            unconverged_probes: t.unconverged.clone(),
            notes: Vec::new(),
            errors: Vec::new(),
        };
        unconverged.extend(t.unconverged.iter().cloned());
        for sweep in &t.sweeps {
            for n in &sweep.plateaus.notes {
                notes.push(format!("{} {:?}: {n}", sweep.component, sweep.sign));
            }
        }
        let full_tensor = match input.tensor.branch() {
            None => measured_tensor(t),
            Some(b) => s.linear.and_then(|l| l.branch(b)).map(linear_full_tensor),
        };
        match closed_form_moduli(|c| s.modulus(c, input.tensor)) {
            Err(missing) => notes.push(match input.tensor.branch() {
                None => format!(
                    "no localization test: no {:?} plateau for {}",
                    t.plateau_used,
                    missing.join(", ")
                ),
                Some(b) => format!(
                    "no localization test: no {} linear-response tensor for {}",
                    b.label(),
                    missing.join(", ")
                ),
            }),
            Ok(m) => {
                let l = acoustic::evaluate(&m, params).map_err(|e| StageError::Failed {
                    stage: "evaluate",
                    message: format!("state gamma/Delta0 = {}: {e}", s.gamma_over_delta0),
                })?;
                report.t1 = Some(l.coefficients.t1);
                report.t2 = Some(l.coefficients.t2);
                report.t3 = Some(l.coefficients.t3);
                report.discriminant_over_gs4 = Some(l.discriminant_over_gs4);
                report.margin_over_gs2 = Some(l.margin_over_gs2);
                report.cos2_psi = l.critical_c2;
                report.psi_deg = l.psi_deg;
                report.roots_cos2 = l.roots_c2.clone();
                report.band_psi_deg = l.band_psi_deg.clone();
                report.verdict = Some(l.verdict);
                report.paper_band = Some(l.paper_band);
                if l.paper_band != l.band_possible() {
                    notes.push(format!(
                        "the paper's reading (D >= 0 with the vertex in [0, 1]) says {}, the roots say {:?}",
                        if l.paper_band { "band" } else { "no band" },
                        l.verdict
                    ));
                }
                if let Some(full) = full_tensor {
                    let scale = full.max_abs();
                    let (psi, min) = scan_min(&full);
                    let agrees = scan_says_band(min, scale)
                        .is_none_or(|b| b == l.band_possible() || l.margin == 0.0);
                    // the closed form's own tensor: the algebra's check
                    let a2323 = full.get(1, 2, 1, 2);
                    let ti = StiffnessTensor::transversely_isotropic_from_moduli(&m, a2323);
                    let (_, ti_min) = scan_min(&ti);
                    let ti_agrees = scan_says_band(ti_min, ti.max_abs())
                        .is_none_or(|b| b == l.band_possible() || l.margin == 0.0);
                    report.scan = Some(ScanReport {
                        min_det_q_over_gs3: min / gs.powi(3),
                        psi_deg_at_min: psi,
                        agrees,
                        closed_form_min_det_q_over_gs3: ti_min / gs.powi(3),
                        closed_form_agrees: ti_agrees,
                    });
                    if !agrees {
                        let axi = t
                            .axisymmetry
                            .iter()
                            .find(|c| c.pair == "A1212/A1313")
                            .and_then(|c| c.used);
                        state_errors.push(format!(
                            "the closed form ({:?}, from A1212) and the scan of the full tensor (min det Q {:.3e} Gs^3 at {psi:.1} deg, from A1313 in the 1-3 plane) disagree; A1212 and A1313 differ by {}",
                            l.verdict,
                            min / gs.powi(3),
                            axi.map_or("an unmeasured amount".to_string(), |d| format!("{:.1}%", 100.0 * d))
                        ));
                    }
                    if !ti_agrees {
                        state_errors.push(format!(
                            "the closed form ({:?}) and det Q of its own transversely isotropic tensor (min {:.3e} Gs^3) disagree",
                            l.verdict,
                            ti_min / gs.powi(3)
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
        errors.extend(
            state_errors
                .iter()
                .map(|e| format!("gamma/Delta0 = {:.3}: {e}", s.gamma_over_delta0)),
        );
        report.notes = notes;
        report.errors = state_errors;
        states.push(report);
    }

    let tested: Vec<Tested> = states
        .iter()
        .filter_map(|s| {
            Some(Tested {
                gamma: s.gamma_over_delta0,
                margin: s.margin_over_gs2?,
                band: s.verdict? == Verdict::Band,
                psi_deg: s.psi_deg,
            })
        })
        .collect();
    let mut notes = Vec::new();
    let found = onset_of(&tested);
    match found {
        Some((g, [lo, hi], _)) => notes.push(format!(
            "a band first becomes possible between gamma/Delta0 = {lo:.3} and {hi:.3} (interpolated {g:.3})"
        )),
        None if !tested.is_empty() && tested.iter().all(|t| t.band) => notes.push(
            "a band is possible at every tested state: the onset lies before the first".to_string(),
        ),
        None => notes.push("no band becomes possible in the states probed".to_string()),
    }
    if let Some(k) = tested.iter().position(|t| t.band)
        && let Some(back) = tested[k..].iter().find(|t| !t.band)
    {
        notes.push(format!(
            "after the first band state the verdict returns to stable at gamma/Delta0 = {:.3}",
            back.gamma
        ));
    }
    let paper: Vec<(f64, f64)> = states
        .iter()
        .filter_map(|s| Some((s.gamma_over_delta0, s.discriminant_over_gs4?)))
        .collect();
    let onset_paper = first_crossing(&paper);
    let scan: Vec<(f64, f64)> = states
        .iter()
        .filter_map(|s| Some((s.gamma_over_delta0, -s.scan?.min_det_q_over_gs3)))
        .collect();
    let onset_scan = first_crossing(&scan);
    let onset = found.map(|(g, _, _)| g);
    if onset.is_some() != onset_scan.is_some() {
        errors.push(format!(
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
        onset_bracket: found.map(|(_, b, _)| b),
        psi_deg: found.and_then(|(_, _, psi)| psi),
        onset_paper_gamma_over_delta0: onset_paper,
        onset_scan_gamma_over_delta0: onset_scan,
        onset_vs_reference_amplitude: onset_vs_amplitude(input, params)?,
        tensor: input.tensor,
        onset_by_tensor: onset_by_tensor(input, params)?,
        peak_q_over_p0: input.peak_q_over_p0,
        peak_gamma_over_delta0: input.peak_gamma_over_delta0,
        peak_reached: input.peak_reached,
        qt_peak_gamma_over_delta0: input.qt_peak_gamma_over_delta0,
        onset_before_peak,
        unconverged_probes: unconverged,
        notes,
        errors,
    })
}

/// The onset with every state's tensor read at each forward-probe amplitude
/// in [`ONSET_AMPLITUDE_WINDOW`] (no new probe: the sweeps' own points).
fn onset_vs_amplitude(
    input: &EvaluateInput,
    params: &LocalizationParams,
) -> Result<Vec<OnsetAtAmplitude>, StageError> {
    let [lo, hi] = ONSET_AMPLITUDE_WINDOW;
    let mut amplitudes: Vec<f64> = input
        .states
        .iter()
        .flat_map(|s| s.tensor.sweeps.iter())
        .filter(|w| w.sign == super::probe::Sign::Forward)
        .flat_map(|w| w.points.iter().map(|p| p.amplitude))
        .filter(|a| (lo * (1.0 - 1e-9)..=hi * (1.0 + 1e-9)).contains(a))
        .collect();
    amplitudes.sort_by(f64::total_cmp);
    amplitudes.dedup();
    // only amplitudes every state probed (converged or not): a state whose
    // sweep is restricted to the tensor's amplitudes (probe.sweep) has no
    // reading at the others, and an onset over some of the states is not one
    let probed = |s: &StateInput, a: f64| {
        s.tensor
            .sweeps
            .iter()
            .filter(|w| w.sign == super::probe::Sign::Forward)
            .any(|w| w.points.iter().chain(&w.excluded).any(|p| p.amplitude == a))
    };
    amplitudes.retain(|&a| input.states.iter().all(|s| probed(s, a)));
    amplitudes
        .into_iter()
        .map(|amplitude| {
            let mut tested = Vec::new();
            let mut left_out = 0;
            for s in &input.states {
                let read = |c: &str| {
                    s.tensor
                        .forward(c)?
                        .points
                        .iter()
                        .find(|p| p.amplitude == amplitude)
                        .map(|p| p.value)
                };
                let Ok(m) = closed_form_moduli(read) else {
                    left_out += 1;
                    continue;
                };
                let what = format!("at amplitude {amplitude:e}");
                tested.push(Tested::of(&m, s.gamma_over_delta0, params, &what)?);
            }
            let found = onset_of(&tested);
            Ok(OnsetAtAmplitude {
                amplitude,
                onset_gamma_over_delta0: found.map(|(g, _, _)| g),
                onset_bracket: found.map(|(_, b, _)| b),
                psi_deg: found.and_then(|(_, _, p)| p),
                states_left_out: left_out,
            })
        })
        .collect()
}

impl Report {
    /// The summary `shearband run` prints.
    pub fn summary(&self) -> String {
        let mut s = String::new();
        let opt = |v: Option<f64>, f: &dyn Fn(f64) -> String| v.map_or("-".to_string(), f);
        s.push_str(&format!(
            "{:>8} {:>7} {:>7} {:>11} {:>11} {:>11} {:>11} {:>11} {:>12} {:>12} {:>7}  verdict\n",
            "g/D0",
            "q/p0",
            "qT/p0",
            "A1111",
            "A3333",
            "A1133",
            "A3311",
            "A1212",
            "D/Gs^4",
            "Pmin/Gs^2",
            "psi"
        ));
        for st in &self.states {
            let m = |c: &str| {
                opt(st.moduli.get(c).and_then(|m| m.used), &|v| {
                    format!("{:.4e}", v)
                })
            };
            s.push_str(&format!(
                "{:>8.3} {:>7.4} {:>7.4} {:>11} {:>11} {:>11} {:>11} {:>11} {:>12} {:>12} {:>7}  {}\n",
                st.gamma_over_delta0,
                st.q_over_p0,
                st.qt_over_p0,
                m("A1111"),
                m("A3333"),
                m("A1133"),
                m("A3311"),
                m("A1212"),
                opt(st.discriminant_over_gs4, &|v| format!("{v:.3e}")),
                opt(st.margin_over_gs2, &|v| format!("{v:.3e}")),
                opt(st.psi_deg, &|v| format!("{v:.1}")),
                st.verdict.map_or("-".to_string(), |v| format!("{v:?}")),
            ));
        }
        s.push_str(&format!(
            "onset of localization: gamma/Delta0 = {}{} (scan of det Q: {}; the paper's sign change of D: {}), psi = {} deg; peak q/p0 = {} at gamma/Delta0 = {}{}\n",
            opt(self.onset_gamma_over_delta0, &|v| format!("{v:.3}")),
            self.onset_bracket
                .map_or(String::new(), |[a, b]| format!(" in [{a:.3}, {b:.3}]")),
            opt(self.onset_scan_gamma_over_delta0, &|v| format!("{v:.3}")),
            opt(self.onset_paper_gamma_over_delta0, &|v| format!("{v:.3}")),
            opt(self.psi_deg, &|v| format!("{v:.1}")),
            opt(self.peak_q_over_p0, &|v| format!("{v:.4}")),
            opt(self.peak_gamma_over_delta0, &|v| format!("{v:.3}")),
            if self.peak_reached { "" } else { " (not reached: q still rising)" },
        ));
        if self.tensor != TensorSource::Probes {
            s.push_str(&format!(
                "the acoustic tensor reads the {:?} linear response of the contact network (analysis.tensor)\n",
                self.tensor
            ));
        }
        if self.onset_by_tensor.len() > 1 {
            let each: Vec<String> = self
                .onset_by_tensor
                .iter()
                .map(|o| {
                    format!(
                        "{:?} {}{}",
                        o.tensor,
                        opt(o.onset_gamma_over_delta0, &|v| format!("{v:.3}")),
                        o.psi_deg
                            .map_or(String::new(), |v| format!(" (psi {v:.1})"))
                    )
                })
                .collect();
            s.push_str(&format!("onset by tensor: {}\n", each.join(", ")));
        }
        for e in &self.errors {
            s.push_str(&format!("ERROR: {e}\n"));
        }
        if !self.unconverged_probes.is_empty() {
            s.push_str(&format!(
                "NOT CONVERGED, left out: {}\n",
                self.unconverged_probes.join(", ")
            ));
        }
        s
    }
}

impl crate::store::Validate for Report {
    /// The states' strains and the onset's bracket finite (the onset's
    /// refinement bisects the bracket).
    fn validate(&self) -> Result<(), String> {
        for (k, s) in self.states.iter().enumerate() {
            super::finite(
                &format!("states[{k}].gamma_over_delta0"),
                s.gamma_over_delta0,
            )?;
            super::finite(
                &format!("states[{k}].target_gamma_over_delta0"),
                s.target_gamma_over_delta0,
            )?;
        }
        if let Some([lo, hi]) = self.onset_bracket
            && !(lo.is_finite() && hi.is_finite() && lo <= hi)
        {
            return Err(format!(
                "onset bracket [{lo}, {hi}] is not a finite interval"
            ));
        }
        Ok(())
    }
}
