//! The plan of a pipeline: every task, keyed by the blake3 of its kind, its
//! parameters, its inputs and the physics version, in dependency order:
//! prepare, the chain of shear stretches (whose ends are the frozen states),
//! then per state a reference relaxation, the probe sweep and the assembled
//! tensor, and one evaluation of them all.

use super::spec::PipelineSpec;
use crate::analysis::acoustic::LocalizationParams;
use crate::analysis::plateau::PlateauParams;
use crate::physics::PHYSICS_VERSION;
use crate::stages::assemble::PlateauChoice;
use crate::stages::evaluate::Report;
use crate::stages::probe::{Direction, ProbeParams, Sign};
use crate::stages::shear::ShearParams;
use crate::store::{Lookup, Manifest, ObjectId, Store};
use anyhow::Result;
use serde::{Deserialize, Serialize};

/// The key of one stretch of shear: the protocol and where it ends; where it
/// starts is its input.
#[derive(Serialize)]
pub(crate) struct SegmentKey<'a> {
    pub protocol: &'a ShearParams,
    pub end_gamma_over_delta0: f64,
}

/// The key of a reference relaxation: the tolerance of the smallest
/// amplitude (the frozen state is its input).
#[derive(Serialize)]
pub(crate) struct ReferenceKey<'a> {
    pub relax: &'a ProbeParams,
    pub amplitude: f64,
}

/// The key of one probe (its reference is its input).
#[derive(Serialize)]
pub(crate) struct ProbeKey<'a> {
    pub direction: Direction,
    pub sign: Sign,
    pub amplitude: f64,
    pub relax: &'a ProbeParams,
}

/// The key of an assembled tensor (its probes are its inputs).
#[derive(Serialize)]
pub(crate) struct AssembleKey<'a> {
    pub analysis_version: u32,
    pub plateau: &'a PlateauParams,
    pub plateau_used: PlateauChoice,
    /// A sweep of only the tensor's amplitudes (`probe.sweep`), where no
    /// plateau is sought; left out of the key of a full sweep, whose key is
    /// as it was before sweeps could be restricted.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub restricted: bool,
}

/// The key of the evaluation (prepare, every shear stretch and every
/// assembled tensor are its inputs; the snapshot targets fix their order).
#[derive(Serialize)]
pub(crate) struct EvaluateKey<'a> {
    pub analysis_version: u32,
    pub localization: &'a LocalizationParams,
    pub snapshots: &'a [f64],
}

/// One probe of a sweep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProbeJob {
    pub direction: Direction,
    pub sign: Sign,
    pub amplitude: f64,
}

/// One task of the plan.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Task {
    /// Readable name, e.g. `prepare`, `shear@0.300`, `probe@0.300/11+/1.00e-8`.
    pub name: String,
    pub kind: String,
    pub id: ObjectId,
    pub inputs: Vec<ObjectId>,
    /// The parameters that enter the key, as JSON (for `status` and audits).
    pub params: serde_json::Value,
    /// gamma/Delta0 where a shear stretch ends, or of the state a reference,
    /// probe or assembled tensor belongs to.
    pub end: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub probe: Option<ProbeJob>,
    /// A stretch of shear that branches off the chain to a state added by
    /// the onset's refinement: its rows are not the trajectory's.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub branch: bool,
    /// An assembled tensor whose sweep holds only the tensor's amplitudes
    /// (`probe.sweep`): no plateaus are sought.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub restricted: bool,
}

impl Task {
    fn new(
        name: String,
        kind: &str,
        key: &impl Serialize,
        inputs: Vec<ObjectId>,
        end: Option<f64>,
    ) -> Result<Self> {
        let m = Manifest::new(kind, key, &inputs, PHYSICS_VERSION)?;
        Ok(Self {
            name,
            kind: kind.to_string(),
            id: m.id,
            inputs,
            params: m.params,
            end,
            probe: None,
            branch: false,
            restricted: false,
        })
    }
}

/// The localization parameters of a pipeline (Gs from its material).
pub fn localization_params(spec: &PipelineSpec) -> LocalizationParams {
    LocalizationParams {
        shear_modulus_gs: spec.prepare.material.shear_modulus,
        isotropy_rel_tol: spec.analysis.isotropy_rel_tol,
        double_root_rel_tol: spec.analysis.double_root_rel_tol,
    }
}

/// The frozen states: sorted, distinct snapshot targets.
pub fn snapshot_targets(spec: &PipelineSpec) -> Vec<f64> {
    state_targets(spec, &[])
}

/// The frozen states with those the onset's refinement added: sorted,
/// distinct targets.
pub fn state_targets(spec: &PipelineSpec, refined: &[f64]) -> Vec<f64> {
    let mut g = spec.states.snapshots.clone();
    g.extend_from_slice(refined);
    g.sort_by(f64::total_cmp);
    g.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    g
}

/// gamma/Delta0 of Figure 3's state: the snapshot nearest
/// `analysis.figure3_state` (states the onset's refinement adds are not
/// candidates, so refining never moves the figure).
pub fn figure3_target(spec: &PipelineSpec) -> Option<f64> {
    let wanted = spec.analysis.figure3_state;
    spec.states
        .snapshots
        .iter()
        .copied()
        .min_by(|a, b| (a - wanted).abs().total_cmp(&(b - wanted).abs()))
}

/// The amplitudes state `g` probes (`probe.sweep`), and whether that is
/// less than the whole grid.
fn sweep_at(spec: &PipelineSpec, g: f64) -> (Vec<f64>, bool) {
    use super::spec::Sweep;
    let probe = &spec.probe;
    let full = match probe.sweep {
        Sweep::Full => true,
        Sweep::Figures => figure3_target(spec).is_some_and(|f| (f - g).abs() < 1e-9),
        Sweep::Tensor => false,
    };
    if full {
        return (probe.amplitudes(), false);
    }
    let read = probe.amplitudes_read_at(spec.analysis.plateau.reference_amplitude);
    let restricted = read.len() < probe.amplitudes().len();
    (read, restricted)
}

/// A state's gamma/Delta0 in task names: three decimals, more where the
/// onset's bisection needs them (0.3125).
pub fn state_label(g: f64) -> String {
    (3..=6)
        .map(|d| format!("{g:.d$}"))
        .find(|s| s.parse::<f64>().is_ok_and(|x| (x - g).abs() < 1e-9))
        .unwrap_or_else(|| format!("{g:.6}"))
}

/// The next state the onset's refinement adds (SPEC 7; `states.refine_onset`):
/// the midpoint of the bracket of the report's onset while the bracket's
/// targets are more than `states.onset_bracket` apart; None once it is
/// narrow enough, without an onset, or when refinement is off.
pub fn next_onset_state(spec: &PipelineSpec, report: &Report) -> Option<f64> {
    let st = &spec.states;
    if !st.refine_onset {
        return None;
    }
    let [lo, hi] = report.onset_bracket?;
    let target = |g: f64| {
        report
            .states
            .iter()
            .find(|s| s.gamma_over_delta0 == g)
            .map(|s| s.target_gamma_over_delta0)
    };
    let (lo, hi) = (target(lo)?, target(hi)?);
    // the midpoint to 1e-6, so that a target reads as written (0.425)
    let mid = (0.5 * (lo + hi) * 1e6).round() / 1e6;
    (hi - lo > st.onset_bracket * (1.0 + 1e-9)).then_some(mid)
}

/// Most states the refinement adds (a bracket of 20 gamma/Delta0 halved to
/// 1e-5 takes 21).
pub const MAX_REFINED_STATES: usize = 24;

/// The plan with the states the onset's refinement has added so far, as
/// far as the store's evaluations tell (each pass's evaluation decides the
/// next state): what `status`, `explain` and `store gc` see.
pub fn plan_in_store(spec: &PipelineSpec, store: &Store) -> Result<(Vec<Task>, Vec<f64>)> {
    let mut refined = Vec::new();
    loop {
        let tasks = plan_with(spec, &refined)?;
        let next = match tasks.iter().find(|t| t.kind == "evaluate") {
            Some(t) => match store.get::<Report>(t.id)? {
                Lookup::Found(report, _) => next_onset_state(spec, &report),
                _ => None,
            },
            None => None,
        };
        match next {
            Some(g) if refined.len() < MAX_REFINED_STATES => refined.push(g),
            _ => return Ok((tasks, refined)),
        }
    }
}

/// `+` for forward, `-` for reverse, in task names.
pub fn sign_mark(sign: Sign) -> char {
    match sign {
        Sign::Forward => '+',
        Sign::Reverse => '-',
    }
}

/// Every task of a pipeline, in dependency order.
pub fn plan(spec: &PipelineSpec) -> Result<Vec<Task>> {
    plan_with(spec, &[])
}

/// Every task of a pipeline with the states `refined` added, in the order
/// given (each reached by a stretch that branches off the stored state just
/// below it, so the chain's stretches and their probes keep their keys), in
/// dependency order.
pub fn plan_with(spec: &PipelineSpec, refined: &[f64]) -> Result<Vec<Task>> {
    let prepare = Task::new("prepare".into(), "prepare", &spec.prepare, vec![], None)?;
    let prepare_id = prepare.id;
    let mut tasks = vec![prepare];
    let mut previous = prepare_id;
    let mut segments = Vec::new();
    for end in spec.segment_ends() {
        let key = SegmentKey {
            protocol: &spec.shear,
            end_gamma_over_delta0: end,
        };
        let t = Task::new(
            format!("shear@{}", state_label(end)),
            "shear",
            &key,
            vec![previous],
            Some(end),
        )?;
        previous = t.id;
        segments.push((end, t.id));
        tasks.push(t);
    }
    // in the order they were added: a state branches off the highest state
    // below it among the chain and the states added before it, so adding a
    // state never changes the key of one added earlier
    for &g in refined {
        if g <= 0.0 || segments.iter().any(|(end, _)| (end - g).abs() < 1e-9) {
            continue;
        }
        let start = segments
            .iter()
            .filter(|(end, _)| *end < g)
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .map_or(prepare_id, |&(_, id)| id);
        let key = SegmentKey {
            protocol: &spec.shear,
            end_gamma_over_delta0: g,
        };
        let mut t = Task::new(
            format!("shear@{}", state_label(g)),
            "shear",
            &key,
            vec![start],
            Some(g),
        )?;
        t.branch = true;
        segments.push((g, t.id));
        tasks.push(t);
    }
    let probe = &spec.probe;
    if probe.directions.is_empty() {
        return Ok(tasks);
    }
    // every state's reference relaxes to the tolerance of the grid's
    // smallest amplitude, restricted sweep or not, so the probes a
    // restricted sweep runs are the full sweep's own tasks
    let smallest = probe.amplitudes()[0];
    let targets = state_targets(spec, refined);
    let mut assembled = Vec::new();
    for &g in &targets {
        let snapshot = if g == 0.0 {
            prepare_id
        } else {
            segments
                .iter()
                .find(|(end, _)| (end - g).abs() < 1e-9)
                .map(|&(_, id)| id)
                .expect("every snapshot ends a stretch")
        };
        let reference = Task::new(
            format!("reference@{}", state_label(g)),
            "reference",
            &ReferenceKey {
                relax: &probe.relax,
                amplitude: smallest,
            },
            vec![snapshot],
            Some(g),
        )?;
        let reference_id = reference.id;
        tasks.push(reference);
        let (amplitudes, restricted) = sweep_at(spec, g);
        let mut probe_ids = Vec::new();
        for &direction in &probe.directions {
            for &sign in &probe.signs {
                for &amplitude in &amplitudes {
                    let key = ProbeKey {
                        direction,
                        sign,
                        amplitude,
                        relax: &probe.relax,
                    };
                    let mut t = Task::new(
                        format!(
                            "probe@{}/{}{}/{amplitude:.2e}",
                            state_label(g),
                            direction.label(),
                            sign_mark(sign)
                        ),
                        "probe",
                        &key,
                        vec![reference_id],
                        Some(g),
                    )?;
                    t.probe = Some(ProbeJob {
                        direction,
                        sign,
                        amplitude,
                    });
                    probe_ids.push(t.id);
                    tasks.push(t);
                }
            }
        }
        let mut a = Task::new(
            format!("assemble@{}", state_label(g)),
            "assemble",
            &AssembleKey {
                analysis_version: crate::analysis::ANALYSIS_VERSION,
                plateau: &spec.analysis.plateau,
                plateau_used: spec.analysis.plateau_used,
                restricted,
            },
            probe_ids,
            Some(g),
        )?;
        a.restricted = restricted;
        assembled.push(a.id);
        tasks.push(a);
    }
    let mut inputs = vec![prepare_id];
    inputs.extend(segments.iter().map(|&(_, id)| id));
    inputs.extend(assembled);
    tasks.push(Task::new(
        "evaluate".into(),
        "evaluate",
        &EvaluateKey {
            analysis_version: crate::analysis::ANALYSIS_VERSION,
            localization: &localization_params(spec),
            snapshots: &targets,
        },
        inputs,
        None,
    )?);
    Ok(tasks)
}
