//! The plan of a pipeline: every task, keyed by the blake3 of its kind, its
//! parameters, its inputs and the physics version, in dependency order:
//! prepare, the chain of shear stretches (whose ends are the frozen states),
//! then per state a reference relaxation, the probe sweep and the assembled
//! tensor, and one evaluation of them all.

use super::spec::PipelineSpec;
use crate::analysis::acoustic::LocalizationParams;
use crate::analysis::plateau::PlateauParams;
use crate::physics::PHYSICS_VERSION;
use crate::physics::linear_response::{Branch, SOLVER};
use crate::stages::assemble::{PlateauChoice, StateTensor};
use crate::stages::evaluate::{Report, TensorSource};
use crate::stages::probe::{Direction, ProbeParams, Sign};
use crate::stages::shear::ShearParams;
use crate::store::{Lookup, Manifest, ObjectId, Store};
use anyhow::Result;
use serde::{Deserialize, Serialize};

/// The key of one stretch of shear: the protocol and where it ends; where it
/// starts is its input.
#[derive(Serialize)]
struct SegmentKey<'a> {
    pub protocol: &'a ShearParams,
    pub end_gamma_over_delta0: f64,
}

/// The key of a reference relaxation: the tolerance of the smallest
/// amplitude (the frozen state is its input).
#[derive(Serialize)]
struct ReferenceKey<'a> {
    pub relax: &'a ProbeParams,
    pub amplitude: f64,
}

/// The key of one probe (its reference is its input).
#[derive(Serialize)]
struct ProbeKey<'a> {
    pub direction: Direction,
    pub sign: Sign,
    pub amplitude: f64,
    pub relax: &'a ProbeParams,
}

/// The key of a state's linear-response tensors (its reference is the input).
#[derive(Serialize)]
struct LinearKey<'a> {
    pub branches: &'a [Branch],
    pub solver: &'static str,
}

/// The key of a field frame (its start, the stored state it shears from,
/// is its input): the shear's protocol, where the frame is, and how its
/// fields are computed.
#[derive(Serialize)]
struct FieldsKey<'a> {
    pub protocol: &'a ShearParams,
    pub at: f64,
    pub window: f64,
    pub cutoff: f64,
    pub max_mode: u32,
    pub fields_version: u32,
}

/// The key of an assembled tensor (its probes are its inputs).
#[derive(Serialize)]
struct AssembleKey<'a> {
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
struct EvaluateKey<'a> {
    pub analysis_version: u32,
    pub localization: &'a LocalizationParams,
    pub snapshots: &'a [f64],
    /// The report's layout: 2 since it gives the linear-response moduli
    /// (a stored report of layout 1 does not decode as one of 2).
    pub report_version: u32,
    pub tensor: TensorSource,
}

/// One probe of a sweep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProbeJob {
    pub direction: Direction,
    pub sign: Sign,
    pub amplitude: f64,
}

/// Which frozen state a reference, probe or assembled tensor belongs to:
/// its index in [`Plan::states`] (states in order of gamma/Delta0) and its
/// target gamma/Delta0, for names and files.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateRef {
    pub index: usize,
    pub target: f64,
}

/// What a task computes, with what it needs beyond its inputs and key. The
/// kinds run in this order; each kind's inputs are tasks of earlier kinds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TaskKind {
    /// The prepared packing (the isotropic state).
    Prepare,
    /// A stretch of shear ending at gamma/Delta0 `end`; a `branch` leaves
    /// the chain for a state the onset's refinement added, and its rows are
    /// not the trajectory's.
    Shear { end: f64, branch: bool },
    /// The strain fields at gamma/Delta0 `at` (`[fields]`), sheared again
    /// from the stored state at or below it (the first input) and, for the
    /// window's end, from the stored state inside the window (a second
    /// input, when there is one).
    Fields { at: f64 },
    /// A state relaxed at fixed cell to the tolerance of the sweep's
    /// smallest `amplitude`: the start of its probes.
    Reference { state: StateRef, amplitude: f64 },
    /// One probe of a state's sweep.
    Probe { state: StateRef, job: ProbeJob },
    /// A state's linear-response tensors (`analysis.linear`), from its
    /// reference and its snapshot (the contacts sliding on the loading path).
    Linear { state: StateRef },
    /// A state's sweeps and moduli; `restricted` when its sweep holds only
    /// the tensor's amplitudes (`probe.sweep`), where no plateau is sought.
    Assemble { state: StateRef, restricted: bool },
    /// The acoustic-tensor test of every state, and the onset.
    Evaluate,
}

impl TaskKind {
    /// The kind's word: in keys, manifests, log names and run.json.
    pub fn label(&self) -> &'static str {
        match self {
            TaskKind::Prepare => "prepare",
            TaskKind::Shear { .. } => "shear",
            TaskKind::Fields { .. } => "fields",
            TaskKind::Reference { .. } => "reference",
            TaskKind::Probe { .. } => "probe",
            TaskKind::Linear { .. } => "linear",
            TaskKind::Assemble { .. } => "assemble",
            TaskKind::Evaluate => "evaluate",
        }
    }

    /// The state a reference, probe or assembled tensor belongs to.
    pub fn state(&self) -> Option<StateRef> {
        match *self {
            TaskKind::Reference { state, .. }
            | TaskKind::Probe { state, .. }
            | TaskKind::Linear { state }
            | TaskKind::Assemble { state, .. } => Some(state),
            _ => None,
        }
    }

    /// gamma/Delta0 where a stretch ends, or of the state a task belongs to.
    pub fn end(&self) -> Option<f64> {
        match *self {
            TaskKind::Shear { end, .. } => Some(end),
            TaskKind::Fields { at } => Some(at),
            _ => self.state().map(|s| s.target),
        }
    }
}

/// One task of the plan: its kind, its key computed once (the id, and the
/// parameters that entered it), and the tasks it reads.
#[derive(Debug, Clone, PartialEq)]
pub struct Task {
    /// Readable name, e.g. `prepare`, `shear@0.300`, `probe@0.300/11+/1.00e-8`.
    pub name: String,
    pub kind: TaskKind,
    pub id: ObjectId,
    pub inputs: Vec<ObjectId>,
    /// The parameters that enter the key, as JSON (for `status` and audits).
    pub params: serde_json::Value,
}

impl Task {
    fn new(
        name: String,
        kind: TaskKind,
        key: &impl Serialize,
        inputs: Vec<ObjectId>,
    ) -> Result<Self> {
        let m = Manifest::new(kind.label(), key, &inputs, PHYSICS_VERSION)?;
        Ok(Self {
            name,
            kind,
            id: m.id,
            inputs,
            params: m.params,
        })
    }

    /// The manifest that commits this task's object: its key as planned.
    pub fn manifest(&self) -> Manifest {
        Manifest::for_key(
            self.kind.label(),
            self.id,
            &self.inputs,
            self.params.clone(),
            PHYSICS_VERSION,
        )
    }
}

/// A task as run.json writes it (`data-schema/run.schema.json`): the kind
/// as a word with its payload beside it.
#[derive(Serialize, Deserialize)]
struct TaskFile {
    name: String,
    kind: String,
    id: ObjectId,
    inputs: Vec<ObjectId>,
    params: serde_json::Value,
    end: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    state: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    probe: Option<ProbeJob>,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    branch: bool,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    restricted: bool,
}

impl Serialize for Task {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let (probe, branch, restricted) = match self.kind {
            TaskKind::Probe { job, .. } => (Some(job), false, false),
            TaskKind::Shear { branch, .. } => (None, branch, false),
            TaskKind::Assemble { restricted, .. } => (None, false, restricted),
            _ => (None, false, false),
        };
        TaskFile {
            name: self.name.clone(),
            kind: self.kind.label().to_string(),
            id: self.id,
            inputs: self.inputs.clone(),
            params: self.params.clone(),
            end: self.kind.end(),
            state: self.kind.state().map(|s| s.index),
            probe,
            branch,
            restricted,
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for Task {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        use serde::de::Error;
        let f = TaskFile::deserialize(d)?;
        let missing =
            |what: &str| D::Error::custom(format!("{} task {}: no {what}", f.kind, f.name));
        let end = f.end.ok_or_else(|| missing("end"));
        let state = || -> std::result::Result<StateRef, D::Error> {
            Ok(StateRef {
                index: f.state.ok_or_else(|| missing("state"))?,
                target: f.end.ok_or_else(|| missing("end"))?,
            })
        };
        let kind = match f.kind.as_str() {
            "prepare" => TaskKind::Prepare,
            "shear" => TaskKind::Shear {
                end: end?,
                branch: f.branch,
            },
            // the amplitude is the key's own (ReferenceKey)
            "reference" => TaskKind::Reference {
                state: state()?,
                amplitude: f
                    .params
                    .get("amplitude")
                    .and_then(|a| a.as_f64())
                    .ok_or_else(|| missing("params.amplitude"))?,
            },
            "probe" => TaskKind::Probe {
                state: state()?,
                job: f.probe.ok_or_else(|| missing("probe"))?,
            },
            "linear" => TaskKind::Linear { state: state()? },
            "fields" => TaskKind::Fields { at: end? },
            "assemble" => TaskKind::Assemble {
                state: state()?,
                restricted: f.restricted,
            },
            "evaluate" => TaskKind::Evaluate,
            other => return Err(D::Error::custom(format!("unknown task kind {other:?}"))),
        };
        Ok(Task {
            name: f.name,
            kind,
            id: f.id,
            inputs: f.inputs,
            params: f.params,
        })
    }
}

/// A frozen state of the plan: its target gamma/Delta0 and the task whose
/// object is the state (the preparation, or the stretch that ends there).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannedState {
    pub target: f64,
    pub snapshot: ObjectId,
}

/// Every task in dependency order, and the frozen states the probes start
/// from, in order of gamma/Delta0 (what [`StateRef::index`] counts).
#[derive(Debug, Clone)]
pub struct Plan {
    pub tasks: Vec<Task>,
    pub states: Vec<PlannedState>,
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

/// What the runner's passes add to the plan the file gives: states in the
/// onset's bracket (`refined`, in the order added), and restricted states
/// whose reading a probe that did not converge took away, probed in full
/// from then on (`widened`), so that they read between the nearest converged
/// amplitudes as the full sweep does.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Additions {
    pub refined: Vec<f64>,
    pub widened: Vec<f64>,
}

/// The amplitudes state `g` probes (`probe.sweep`), and whether that is
/// less than the whole grid.
fn sweep_at(spec: &PipelineSpec, g: f64, widened: &[f64]) -> (Vec<f64>, bool) {
    use super::spec::Sweep;
    let probe = &spec.probe;
    let full = widened.contains(&g)
        || match probe.sweep {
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

/// The restricted states of `plan` whose stored tensor lost a reading to a
/// probe that did not converge: the ones the next pass probes in full.
pub fn states_to_widen(plan: &Plan, store: &Store) -> Result<Vec<f64>> {
    let mut out = Vec::new();
    for t in &plan.tasks {
        if let TaskKind::Assemble {
            state,
            restricted: true,
        } = t.kind
            && let Lookup::Found(tensor, _) = store.get::<StateTensor>(t.id)?
            && tensor.reading_lost_to_unconverged()
        {
            out.push(state.target);
        }
    }
    Ok(out)
}

/// The plan with what the runner's passes have added so far, as far as the
/// store tells (each pass's tensors decide what to widen and its evaluation
/// the next state): what `status`, `explain` and `store gc` see.
pub fn plan_in_store(spec: &PipelineSpec, store: &Store) -> Result<(Plan, Additions)> {
    let mut added = Additions::default();
    loop {
        let plan = plan_with(spec, &added)?;
        let widen = states_to_widen(&plan, store)?;
        if !widen.is_empty() {
            added.widened.extend(widen);
            continue;
        }
        let refined = &mut added.refined;
        let next = match plan.tasks.iter().find(|t| t.kind == TaskKind::Evaluate) {
            Some(t) => match store.get::<Report>(t.id)? {
                Lookup::Found(report, _) => next_onset_state(spec, &report),
                _ => None,
            },
            None => None,
        };
        match next {
            Some(g) if refined.len() < MAX_REFINED_STATES => refined.push(g),
            _ => return Ok((plan, added)),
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
pub fn plan(spec: &PipelineSpec) -> Result<Plan> {
    plan_with(spec, &Additions::default())
}

/// Every task of a pipeline with the passes' additions: the states
/// `added.refined`, in the order given (each reached by a stretch that
/// branches off the stored state just below it, so the chain's stretches
/// and their probes keep their keys), and the states `added.widened` probed
/// in full; in dependency order.
pub fn plan_with(spec: &PipelineSpec, added: &Additions) -> Result<Plan> {
    let refined = &added.refined[..];
    let prepare = Task::new("prepare".into(), TaskKind::Prepare, &spec.prepare, vec![])?;
    let prepare_id = prepare.id;
    let mut tasks = vec![prepare];
    let mut previous = prepare_id;
    // (end, id) of every stretch: the chain, then the branches
    let mut segments = Vec::new();
    let stretch = |end: f64, branch: bool, start: ObjectId| {
        let key = SegmentKey {
            protocol: &spec.shear,
            end_gamma_over_delta0: end,
        };
        Task::new(
            format!("shear@{}", state_label(end)),
            TaskKind::Shear { end, branch },
            &key,
            vec![start],
        )
    };
    for end in spec.segment_ends() {
        let t = stretch(end, false, previous)?;
        previous = t.id;
        segments.push((end, t.id));
        tasks.push(t);
    }
    // the chain's stretches: the field frames start from these alone, so
    // that the onset's refinement never changes a frame's key
    let chain = segments.len();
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
        let t = stretch(g, true, start)?;
        segments.push((g, t.id));
        tasks.push(t);
    }
    // the frozen states: the preparation, or the stretch that ends at the
    // target (segment_ends merged ends within 1e-9: this is the one place a
    // target is matched to a stretch; everything after goes by index)
    let targets = state_targets(spec, refined);
    let states: Vec<PlannedState> = targets
        .iter()
        .map(|&g| PlannedState {
            target: g,
            snapshot: if g == 0.0 {
                prepare_id
            } else {
                segments
                    .iter()
                    .find(|(end, _)| (end - g).abs() < 1e-9)
                    .map(|&(_, id)| id)
                    .expect("every snapshot ends a stretch")
            },
        })
        .collect();
    // the field frames: each shears from the chain's stored state at or
    // below it, and its window from the stored state at or below the
    // window's end where that lies inside the window (no shear at all when
    // both are stretch ends)
    for at in spec.field_points() {
        let f = &spec.fields;
        let stored_below = |g: f64| {
            segments[..chain]
                .iter()
                .filter(|(end, _)| *end <= g + 1e-9)
                .max_by(|a, b| a.0.total_cmp(&b.0))
                .copied()
        };
        let start = stored_below(at).map_or(prepare_id, |(_, id)| id);
        let mut inputs = vec![start];
        if let Some((end, id)) = stored_below(at + f.window)
            && end > at + 1e-9
        {
            inputs.push(id);
        }
        tasks.push(Task::new(
            format!("fields@{}", state_label(at)),
            TaskKind::Fields { at },
            &FieldsKey {
                protocol: &spec.shear,
                at,
                window: f.window,
                cutoff: f.cutoff,
                max_mode: f.max_mode,
                fields_version: crate::stages::fields::FIELDS_VERSION,
            },
            inputs,
        )?);
    }
    let probe = &spec.probe;
    let branches = spec.analysis.linear_branches();
    if probe.directions.is_empty() && branches.is_empty() {
        return Ok(Plan { tasks, states });
    }
    // every state's reference relaxes to the tolerance of the grid's
    // smallest amplitude, restricted sweep or not, so the probes a
    // restricted sweep runs are the full sweep's own tasks
    let smallest = probe.amplitudes()[0];
    let mut assembled = Vec::new();
    let mut linear = Vec::new();
    for (index, planned) in states.iter().enumerate() {
        let g = planned.target;
        let state = StateRef { index, target: g };
        let reference = Task::new(
            format!("reference@{}", state_label(g)),
            TaskKind::Reference {
                state,
                amplitude: smallest,
            },
            &ReferenceKey {
                relax: &probe.relax,
                amplitude: smallest,
            },
            vec![planned.snapshot],
        )?;
        let reference_id = reference.id;
        tasks.push(reference);
        if !branches.is_empty() {
            let t = Task::new(
                format!("linear@{}", state_label(g)),
                TaskKind::Linear { state },
                &LinearKey {
                    branches: &branches,
                    solver: SOLVER,
                },
                vec![reference_id, planned.snapshot],
            )?;
            linear.push(t.id);
            tasks.push(t);
        }
        if probe.directions.is_empty() {
            continue;
        }
        let (amplitudes, restricted) = sweep_at(spec, g, &added.widened);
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
                    let job = ProbeJob {
                        direction,
                        sign,
                        amplitude,
                    };
                    let t = Task::new(
                        format!(
                            "probe@{}/{}{}/{amplitude:.2e}",
                            state_label(g),
                            direction.label(),
                            sign_mark(sign)
                        ),
                        TaskKind::Probe { state, job },
                        &key,
                        vec![reference_id],
                    )?;
                    probe_ids.push(t.id);
                    tasks.push(t);
                }
            }
        }
        let a = Task::new(
            format!("assemble@{}", state_label(g)),
            TaskKind::Assemble { state, restricted },
            &AssembleKey {
                analysis_version: crate::analysis::ANALYSIS_VERSION,
                plateau: &spec.analysis.plateau,
                plateau_used: spec.analysis.plateau_used,
                restricted,
            },
            probe_ids,
        )?;
        assembled.push(a.id);
        tasks.push(a);
    }
    let mut inputs = vec![prepare_id];
    inputs.extend(segments.iter().map(|&(_, id)| id));
    inputs.extend(assembled);
    inputs.extend(linear);
    tasks.push(Task::new(
        "evaluate".into(),
        TaskKind::Evaluate,
        &EvaluateKey {
            analysis_version: crate::analysis::ANALYSIS_VERSION,
            localization: &localization_params(spec),
            snapshots: &targets,
            report_version: 2,
            tensor: spec.analysis.tensor,
        },
        inputs,
    )?);
    Ok(Plan { tasks, states })
}
