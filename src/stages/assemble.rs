//! Assemble: the probes of one frozen state become amplitude sweeps of every
//! measured stiffness component, each with its elastic and inelastic plateau
//! (SPEC 6, paper Fig. 3), and the axisymmetry checks of the state.
//!
//! A normal probe along pp gives A_11pp, A_22pp and A_33pp; a shear probe
//! along pq gives A_pqpq = dSigma_pq / (2 dEps_pq). Probes that did not
//! converge are left out of the sweeps (and listed), never averaged in.
//! Each probe's contact changes go with it: the plateau finder withholds an
//! elastic run in whose probes contacts start sliding, and each sweep sums
//! the changes across its plateaus' probes ([`PlateauChanges`]).

use super::StageError;
use super::probe::{ContactChanges, Direction, ProbeResult, Sign};
use crate::analysis::plateau::{Plateau, PlateauParams, PlateauReport, find_plateaus_with_sliding};
use serde::{Deserialize, Serialize};

/// Which value of a sweep feeds the acoustic tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlateauChoice {
    /// The first plateau (no contact changes state).
    Elastic,
    /// The second, inelastic yet linear plateau (the paper's choice).
    Inelastic,
    /// The sweep read at the plateau finder's reference amplitude (5e-5 by
    /// default), interpolated in log amplitude between the probes around it,
    /// plateau or not: what the paper's text describes doing ("values
    /// obtained with strain perturbations of about 5e-5").
    AtReference,
}

/// A probe result with the label of the task that produced it (its object
/// hash in the pipeline): the provenance a plateau carries.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LabelledProbe {
    pub label: String,
    pub result: ProbeResult,
}

/// One point of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepPoint {
    pub amplitude: f64,
    /// Modulus (Pa).
    pub value: f64,
    /// Label of the probe (its object hash).
    pub probe: String,
}

/// One stiffness component against probe amplitude, for one sign.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ComponentSweep {
    /// e.g. "A1111" (1-based indices i j p q).
    pub component: String,
    pub direction: Direction,
    pub sign: Sign,
    /// Converged probes, by increasing amplitude; plateau indices refer here.
    pub points: Vec<SweepPoint>,
    /// Probes left out because their relaxation hit its cap.
    pub excluded: Vec<SweepPoint>,
    pub plateaus: PlateauReport,
    /// The modulus at the reference amplitude: interpolated linearly in log
    /// amplitude between the two converged probes around it (so it does not
    /// depend on the sweep's spacing); None outside the sweep.
    pub at_reference: Option<AtReference>,
    /// Contacts that changed across each plateau's probes.
    #[serde(default)]
    pub plateau_changes: PlateauChanges,
}

/// Contact changes across the probes of a sweep's plateaus: each probe's
/// [`ContactChanges`] (between the reference and the relaxed probe) summed
/// over the plateau's probes, and the most contacts that started sliding in
/// any one of them. None where that plateau was not found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PlateauChanges {
    /// Sums over the elastic plateau's probes.
    pub elastic: Option<ContactChanges>,
    /// Sums over the inelastic plateau's probes.
    pub inelastic: Option<ContactChanges>,
    /// Max over the elastic plateau's probes of `started_sliding` (0 for a
    /// plateau found with contact data: the finder withholds one with any).
    pub elastic_max_started_sliding: Option<usize>,
    /// Max over the inelastic plateau's probes of `started_sliding`.
    pub inelastic_max_started_sliding: Option<usize>,
}

impl PlateauChanges {
    /// The changes across the plateaus of `report`, whose indices refer to
    /// `changes` (one per sweep point).
    pub fn of(report: &PlateauReport, changes: &[ContactChanges]) -> Self {
        let sum = |p: &Plateau| {
            p.indices
                .iter()
                .fold(ContactChanges::default(), |mut s, &k| {
                    let c = changes[k];
                    s.opened += c.opened;
                    s.closed += c.closed;
                    s.started_sliding += c.started_sliding;
                    s.stopped_sliding += c.stopped_sliding;
                    s
                })
        };
        let max = |p: &Plateau| {
            p.indices
                .iter()
                .map(|&k| changes[k].started_sliding)
                .max()
                .unwrap_or(0)
        };
        Self {
            elastic: report.elastic.as_ref().map(sum),
            inelastic: report.inelastic.as_ref().map(sum),
            elastic_max_started_sliding: report.elastic.as_ref().map(max),
            inelastic_max_started_sliding: report.inelastic.as_ref().map(max),
        }
    }
}

/// A sweep read at the reference amplitude.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AtReference {
    pub amplitude: f64,
    /// Pa.
    pub value: f64,
    /// Indices in `points` of the probes it was interpolated between (one
    /// when the reference amplitude is a sweep point).
    pub indices: Vec<usize>,
}

/// `points` read at `amplitude`, interpolated in log amplitude.
fn read_at(points: &[SweepPoint], amplitude: f64) -> Option<AtReference> {
    if let Some(k) = points.iter().position(|p| p.amplitude == amplitude) {
        return Some(AtReference {
            amplitude,
            value: points[k].value,
            indices: vec![k],
        });
    }
    let k = points
        .windows(2)
        .position(|w| w[0].amplitude < amplitude && amplitude < w[1].amplitude)?;
    let (a, b) = (&points[k], &points[k + 1]);
    let t = (amplitude / a.amplitude).ln() / (b.amplitude / a.amplitude).ln();
    Some(AtReference {
        amplitude,
        value: a.value + t * (b.value - a.value),
        indices: vec![k, k + 1],
    })
}

impl ComponentSweep {
    /// The plateau value (Pa) of `choice`, if that plateau was found.
    pub fn plateau_value(&self, choice: PlateauChoice) -> Option<f64> {
        match choice {
            PlateauChoice::Elastic => self.plateaus.elastic.as_ref().map(|p| p.value),
            PlateauChoice::Inelastic => self.plateaus.inelastic.as_ref().map(|p| p.value),
            PlateauChoice::AtReference => self.at_reference.as_ref().map(|r| r.value),
        }
    }

    /// The sweep points a plateau was taken from.
    pub fn plateau_points(&self, choice: PlateauChoice) -> Vec<&SweepPoint> {
        let p = match choice {
            PlateauChoice::Elastic => self.plateaus.elastic.as_ref(),
            PlateauChoice::Inelastic => self.plateaus.inelastic.as_ref(),
            PlateauChoice::AtReference => {
                return self.at_reference.as_ref().map_or_else(Vec::new, |r| {
                    r.indices.iter().map(|&k| &self.points[k]).collect()
                });
            }
        };
        p.map_or_else(Vec::new, |p| {
            p.indices.iter().map(|&k| &self.points[k]).collect()
        })
    }
}

/// An axisymmetry check: two components equal by symmetry about y1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisymmetryCheck {
    /// e.g. "A1122/A1133".
    pub pair: String,
    /// |a - b| / max(|a|, |b|) of the elastic and of the used plateaus
    /// (None where a plateau is missing).
    pub elastic: Option<f64>,
    pub used: Option<f64>,
}

/// The assembled stiffness of one state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateTensor {
    pub plateau_used: PlateauChoice,
    pub sweeps: Vec<ComponentSweep>,
    pub axisymmetry: Vec<AxisymmetryCheck>,
    /// Labels of probes that did not converge.
    pub unconverged: Vec<String>,
}

impl StateTensor {
    /// The forward sweep of a component, e.g. "A1111".
    pub fn forward(&self, component: &str) -> Option<&ComponentSweep> {
        self.sweeps
            .iter()
            .find(|s| s.component == component && s.sign == Sign::Forward)
    }

    /// The used (forward) plateau value of a component (Pa).
    pub fn used(&self, component: &str) -> Option<f64> {
        self.forward(component)
            .and_then(|s| s.plateau_value(self.plateau_used))
    }

    /// The elastic (forward) plateau value of a component (Pa).
    pub fn elastic(&self, component: &str) -> Option<f64> {
        self.forward(component)
            .and_then(|s| s.plateau_value(PlateauChoice::Elastic))
    }
}

/// Name of component (i, j, p, q), zero-based, e.g. (0, 0, 2, 2) -> "A1133".
pub fn component_name(i: usize, j: usize, p: usize, q: usize) -> String {
    format!("A{}{}{}{}", i + 1, j + 1, p + 1, q + 1)
}

/// The stress components (i, j) a probe along `direction` measures.
pub fn measured(direction: Direction) -> Vec<(usize, usize)> {
    if direction.is_shear() {
        vec![direction.indices()]
    } else {
        vec![(0, 0), (1, 1), (2, 2)]
    }
}

/// The pairs SPEC 6 checks (equal by symmetry about the compression axis).
pub const AXISYMMETRY_PAIRS: [(&str, &str); 4] = [
    ("A1122", "A1133"),
    ("A2222", "A3333"),
    ("A2211", "A3311"),
    ("A1212", "A1313"),
];

/// Build every sweep of a state from its probes (any order). A `restricted`
/// sweep holds only the amplitudes the reading at the reference amplitude
/// needs (`probe.sweep`): no plateau is sought in it.
pub fn assemble(
    probes: &[LabelledProbe],
    params: &PlateauParams,
    plateau_used: PlateauChoice,
    restricted: bool,
) -> Result<StateTensor, StageError> {
    let fail = |message: String| StageError::Failed {
        stage: "assemble",
        message,
    };
    let mut keys: Vec<(Direction, Sign)> = probes
        .iter()
        .map(|p| (p.result.direction, p.result.sign))
        .collect();
    keys.sort();
    keys.dedup();
    let mut sweeps = Vec::new();
    for (direction, sign) in keys {
        let mut group: Vec<&LabelledProbe> = probes
            .iter()
            .filter(|p| p.result.direction == direction && p.result.sign == sign)
            .collect();
        group.sort_by(|a, b| a.result.amplitude.total_cmp(&b.result.amplitude));
        if let Some(w) = group
            .windows(2)
            .find(|w| w[0].result.amplitude == w[1].result.amplitude)
        {
            return Err(fail(format!(
                "two probes {direction:?} {sign:?} at amplitude {:e} ({} and {})",
                w[0].result.amplitude, w[0].label, w[1].label
            )));
        }
        for (i, j) in measured(direction) {
            let (p, q) = direction.indices();
            let (mut points, mut excluded) = (Vec::new(), Vec::new());
            let mut changes = Vec::new();
            for probe in &group {
                let point = SweepPoint {
                    amplitude: probe.result.amplitude,
                    value: probe.result.modulus(i, j),
                    probe: probe.label.clone(),
                };
                if probe.result.converged() {
                    points.push(point);
                    changes.push(probe.result.changes);
                } else {
                    excluded.push(point);
                }
            }
            let sweep: Vec<(f64, f64)> = points.iter().map(|p| (p.amplitude, p.value)).collect();
            let sliding: Vec<usize> = changes.iter().map(|c| c.started_sliding).collect();
            let mut plateaus = if restricted {
                PlateauReport {
                    elastic: None,
                    inelastic: None,
                    candidates: Vec::new(),
                    withheld: Vec::new(),
                    notes: vec![
                        "no plateaus sought: the sweep holds only the amplitudes read at the reference amplitude (probe.sweep)".into(),
                    ],
                }
            } else {
                find_plateaus_with_sliding(&sweep, Some(&sliding), params)
                    .map_err(|e| fail(format!("{}: {e}", component_name(i, j, p, q))))?
            };
            let plateau_changes = PlateauChanges::of(&plateaus, &changes);
            if !excluded.is_empty() {
                plateaus.notes.push(format!(
                    "{} unconverged probe(s) left out of the sweep",
                    excluded.len()
                ));
            }
            let at_reference = read_at(&points, params.reference_amplitude);
            if restricted && at_reference.is_none() && !excluded.is_empty() {
                plateaus.notes.push(format!(
                    "no reading at {:e}: a probe it is read from did not converge, and the sweep holds only those probes (probe.sweep); the runner probes this state in full next",
                    params.reference_amplitude
                ));
            }
            sweeps.push(ComponentSweep {
                component: component_name(i, j, p, q),
                direction,
                sign,
                points,
                excluded,
                plateaus,
                at_reference,
                plateau_changes,
            });
        }
    }
    let mut tensor = StateTensor {
        plateau_used,
        sweeps,
        axisymmetry: Vec::new(),
        unconverged: probes
            .iter()
            .filter(|p| !p.result.converged())
            .map(|p| p.label.clone())
            .collect(),
    };
    let rel = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) if a.abs().max(b.abs()) > 0.0 => {
            Some((a - b).abs() / a.abs().max(b.abs()))
        }
        _ => None,
    };
    tensor.axisymmetry = AXISYMMETRY_PAIRS
        .iter()
        .filter(|(a, b)| tensor.forward(a).is_some() && tensor.forward(b).is_some())
        .map(|&(a, b)| AxisymmetryCheck {
            pair: format!("{a}/{b}"),
            elastic: rel(tensor.elastic(a), tensor.elastic(b)),
            used: rel(tensor.used(a), tensor.used(b)),
        })
        .collect();
    Ok(tensor)
}

impl StateTensor {
    /// Whether a sweep has no reading at the reference amplitude because a
    /// probe that did not converge left it out: in a restricted sweep
    /// (`probe.sweep`), the state is then probed in full, as the full sweep
    /// reads between the nearest converged amplitudes.
    pub fn reading_lost_to_unconverged(&self) -> bool {
        self.sweeps
            .iter()
            .any(|s| s.at_reference.is_none() && !s.excluded.is_empty())
    }
}

impl crate::store::Validate for StateTensor {
    /// Every index a sweep holds (its plateaus', candidates' and reference
    /// reading's) names one of its points.
    fn validate(&self) -> Result<(), String> {
        for (s, sweep) in self.sweeps.iter().enumerate() {
            let n = sweep.points.len();
            let p = &sweep.plateaus;
            let runs = p
                .elastic
                .iter()
                .chain(&p.inelastic)
                .chain(&p.candidates)
                .map(|r| &r.indices)
                .chain(sweep.at_reference.iter().map(|r| &r.indices));
            for indices in runs {
                if let Some(k) = indices.iter().find(|&&k| k >= n) {
                    return Err(format!(
                        "sweep {s} ({}) names point {k} of {n}",
                        sweep.component
                    ));
                }
            }
        }
        Ok(())
    }
}
