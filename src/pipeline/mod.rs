//! The pipeline: a plan of content-addressed tasks ([`plan`]), a runner that
//! computes what the store lacks in dependency order (the probes of all
//! states in parallel), the results a user reads ([`results`]) and the
//! provenance of a modulus ([`explain`]).

pub mod band;
pub mod ensemble;
pub mod estimate;
pub mod explain;
pub mod graph;
pub mod monitor;
pub mod plan;
pub mod results;
pub mod slurm;
pub mod spec;
pub mod tradeoff;
pub mod worker;

pub use plan::{Plan, PlannedState, ProbeJob, StateRef, Task, TaskKind, plan};

use crate::log::StageLog;
use crate::physics::PHYSICS_VERSION;
use crate::physics::team;
use crate::stages::assemble::{LabelledProbe, StateTensor, assemble};
use crate::stages::evaluate::{EvaluateInput, PreparedSummary, Report, StateInput, evaluate};
use crate::stages::fields::{FieldFrame, fields};
use crate::stages::linear::{LinearTensor, linear};
use crate::stages::prepare::{Prepared, prepare};
use crate::stages::probe::{ForwardSigns, ProbeResult, Reference, probe, relax_reference};
use crate::stages::shear::{Delta0Choice, Peak, ShearSegment, TrajectoryRow, shear};
use crate::stages::{Level, Monitor, Observables, PackingState, Sample, StageError};
use crate::store::{Lookup, Manifest, ObjectId, Status, Store};
use anyhow::{Result, bail};
use monitor::LogMonitor;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use spec::PipelineSpec;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// Why a task will be computed, or that it is cached.
#[derive(Debug, Clone, PartialEq)]
pub enum TaskState {
    Cached,
    Compute(String),
}

/// What a run did with one task.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TaskRecord {
    #[serde(flatten)]
    pub task: Task,
    pub computed: bool,
    pub wall_time_s: f64,
    pub log: Option<String>,
    pub status: Status,
}

/// A frozen state along the shear.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Snapshot {
    pub target_gamma_over_delta0: f64,
    pub gamma_over_delta0: f64,
    pub q_over_p0: f64,
    pub qn_over_p0: f64,
    pub qt_over_p0: f64,
    pub id: ObjectId,
}

impl Snapshot {
    /// The record of planned state `state` reached along `path` (empty: the
    /// preparation, whose observables are `iso`), stresses over `p0`.
    pub fn of(state: &PlannedState, path: &[TrajectoryRow], iso: &Observables, p0: f64) -> Self {
        match path.last() {
            None => Snapshot {
                target_gamma_over_delta0: state.target,
                gamma_over_delta0: 0.0,
                q_over_p0: iso.q / p0,
                qn_over_p0: iso.q_normal / p0,
                qt_over_p0: iso.q_tangential / p0,
                id: state.snapshot,
            },
            Some(last) => Snapshot {
                target_gamma_over_delta0: state.target,
                gamma_over_delta0: last.gamma_over_delta0,
                q_over_p0: last.q_over_p0,
                qn_over_p0: last.qn_over_p0,
                qt_over_p0: last.qt_over_p0,
                id: state.snapshot,
            },
        }
    }
}

/// `results/<name>/run.json`: what the last run reused and computed.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunRecord {
    pub pipeline: String,
    pub store: PathBuf,
    pub tasks: Vec<TaskRecord>,
    pub delta0: f64,
    pub delta0_choice: Delta0Choice,
    pub snapshots: Vec<Snapshot>,
    pub peak_q_over_p0: Option<f64>,
    pub peak_gamma_over_delta0: Option<f64>,
    /// False when the maximum of q/p0 lies in the last tenth of the sheared
    /// range (q may still be rising there).
    pub peak_reached: bool,
    /// Wall time of the probe sweep of this run (computed probes only).
    pub probe_wall_time_s: f64,
    pub wall_time_s: f64,
    pub threads: usize,
}

/// What a run produced, for the results writer.
pub struct RunOutput {
    pub record: RunRecord,
    pub prepared: Prepared,
    pub rows: Vec<TrajectoryRow>,
    /// Assembled tensors by snapshot target (empty without probes).
    pub tensors: Vec<(f64, StateTensor)>,
    pub report: Option<Report>,
    /// The field frames (`[fields]`), by gamma/Delta0, and the band they
    /// show against the predicted one.
    pub frames: Vec<FieldFrame>,
    pub band: Option<band::BandReport>,
}

pub struct Runner {
    pub spec: PipelineSpec,
    pub store: Store,
    pub results: PathBuf,
    pub threads: usize,
}

impl Runner {
    pub fn new(spec: PipelineSpec, store: Store, results_root: &Path, threads: usize) -> Self {
        let results = results_root.join(&spec.name);
        Self {
            spec,
            store,
            results,
            threads,
        }
    }

    /// For each task: cached, or why it must be computed (which parameter or
    /// input changed since the last run recorded in `results/<name>/run.json`).
    pub fn status(&self) -> Result<Vec<(Task, TaskState)>> {
        let tasks = self.plan()?.tasks;
        // only what the comparison needs, so that a run.json of an older
        // layout (before tasks named their state, say) still explains
        #[derive(Deserialize)]
        struct Previous {
            tasks: Vec<PreviousTask>,
        }
        #[derive(Deserialize)]
        struct PreviousTask {
            name: String,
            id: ObjectId,
            inputs: Vec<ObjectId>,
            params: serde_json::Value,
        }
        let previous: Option<Previous> = std::fs::read(self.results.join("run.json"))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok());
        let before: BTreeMap<&str, &PreviousTask> = previous
            .as_ref()
            .map(|r| r.tasks.iter().map(|t| (t.name.as_str(), t)).collect())
            .unwrap_or_default();
        let mut out = Vec::new();
        let mut changed_inputs: BTreeMap<ObjectId, String> = BTreeMap::new();
        for t in tasks {
            let state = if self.store.contains(t.id) {
                TaskState::Cached
            } else {
                let why = match before.get(t.name.as_str()) {
                    None => "new task".to_string(),
                    Some(p) if p.id == t.id => "not in the store (removed or corrupt)".to_string(),
                    Some(p) => {
                        let diffs = diff_json("", &p.params, &t.params);
                        if !diffs.is_empty() {
                            format!("parameter changed: {}", diffs.join(", "))
                        } else if let Some(name) =
                            t.inputs.iter().find_map(|i| changed_inputs.get(i))
                        {
                            format!("input {name} changed")
                        } else if p.inputs.len() != t.inputs.len() {
                            "its set of inputs changed".to_string()
                        } else {
                            "physics version or input changed".to_string()
                        }
                    }
                };
                changed_inputs.insert(t.id, t.name.clone());
                TaskState::Compute(why)
            };
            out.push((t, state));
        }
        Ok(out)
    }

    /// The plan with the states the onset's refinement has added, as far
    /// as the store tells (see [`plan::plan_in_store`]).
    pub fn plan(&self) -> Result<Plan> {
        Ok(plan::plan_in_store(&self.spec, &self.store)?.0)
    }

    /// Compute what is missing and write the results. With
    /// `states.refine_onset`, each pass's evaluation may add a state in the
    /// onset's bracket, and the next pass computes only its stretch, its
    /// probes and the evaluation.
    pub fn run(&self) -> Result<RunOutput> {
        let t0 = Instant::now();
        let mut added = plan::Additions::default();
        let mut computed: BTreeMap<ObjectId, TaskRecord> = BTreeMap::new();
        let mut probe_wall_time_s = 0.0;
        let mut out = loop {
            let (out, plan) = self.run_pass(&added)?;
            probe_wall_time_s += out.record.probe_wall_time_s;
            for rec in out.record.tasks.iter().filter(|r| r.computed) {
                computed.insert(rec.task.id, rec.clone());
            }
            // a restricted state that lost its reading to a probe that did
            // not converge is probed in full before the onset is refined on
            // it, so the passes make the full sweep's decisions
            let widen = plan::states_to_widen(&plan, &self.store)?;
            if !widen.is_empty() {
                for &g in &widen {
                    eprintln!(
                        "a probe the reading at state {} needs did not converge: probing that state in full",
                        plan::state_label(g)
                    );
                }
                added.widened.extend(widen);
                continue;
            }
            let refined = &mut added.refined;
            let next = out
                .report
                .as_ref()
                .and_then(|r| plan::next_onset_state(&self.spec, r));
            match next {
                Some(g) if refined.len() < plan::MAX_REFINED_STATES => {
                    let [lo, hi] = out
                        .report
                        .as_ref()
                        .and_then(|r| r.onset_bracket)
                        .unwrap_or_default();
                    eprintln!(
                        "refining the onset (bracket [{lo:.4}, {hi:.4}] wider than {}): a state at gamma/Delta0 = {}",
                        self.spec.states.onset_bracket,
                        plan::state_label(g)
                    );
                    refined.push(g);
                }
                _ => break out,
            }
        };
        // a task computed in an earlier pass is reused by the last one
        for rec in &mut out.record.tasks {
            if let Some(c) = computed.get(&rec.task.id) {
                *rec = c.clone();
            }
        }
        out.record.probe_wall_time_s = probe_wall_time_s;
        if !out.frames.is_empty() {
            out.band = Some(band::band_report(
                &out.frames,
                out.report.as_ref(),
                &self.spec.fields,
            ));
        }
        out.record.wall_time_s = t0.elapsed().as_secs_f64();
        results::write(self, &out)?;
        Ok(out)
    }

    /// One pass over the plan with the passes' additions so far: compute
    /// what the store lacks, in dependency order.
    fn run_pass(&self, added: &plan::Additions) -> Result<(RunOutput, Plan)> {
        let refined = &added.refined[..];
        let plan = plan::plan_with(&self.spec, added)?;
        let tasks = &plan.tasks;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(self.threads)
            .build()?;
        let show_reused = refined.is_empty();
        let mut records = Vec::new();

        // prepare
        let prepare_task = &tasks[0];
        debug_assert_eq!(prepare_task.kind, TaskKind::Prepare);
        let (prepared, rec) = pool.install(|| self.prepare_task(prepare_task))?;
        report_task(&rec, show_reused);
        records.push(rec);
        let delta0 = self.spec.shear.delta0.of(&prepared.report.delta0);
        let p0 = self.spec.prepare.pressure;

        // the chain of shear stretches, and the branches to refined states;
        // their ends are the frozen states, each with the rows that led to it
        let mut rows: Vec<TrajectoryRow> = Vec::new();
        let mut ends: BTreeMap<ObjectId, (PackingState, Vec<TrajectoryRow>)> = BTreeMap::new();
        for t in tasks {
            let TaskKind::Shear { end, branch } = t.kind else {
                continue;
            };
            let (start, mut path) = match ends.get(&t.inputs[0]) {
                Some((state, path)) => (state, path.clone()),
                None => (&prepared.state, Vec::new()),
            };
            let (segment, rec) = pool.install(|| self.shear_task(t, start, delta0, end))?;
            report_task(&rec, show_reused);
            path.extend(segment.rows.iter().copied());
            if !branch {
                rows.clone_from(&path);
            }
            ends.insert(t.id, (segment.state, path));
            records.push(rec);
        }
        // the field frames, each sheared again from its stored start
        let mut frames = Vec::new();
        for t in tasks {
            let TaskKind::Fields { at } = t.kind else {
                continue;
            };
            let start = ends.get(&t.inputs[0]).map_or(&prepared.state, |(s, _)| s);
            let window_start = t.inputs.get(1).map(|id| &ends[id].0);
            let (frame, rec) =
                pool.install(|| self.fields_task(t, start, window_start, delta0, at))?;
            report_task(&rec, show_reused);
            frames.push(frame);
            records.push(rec);
        }
        // each planned state: the prepared packing, or a stretch's end with
        // the path that led to it
        let frozen = |index: usize| -> (&PackingState, &[TrajectoryRow]) {
            let snapshot = plan.states[index].snapshot;
            match ends.get(&snapshot) {
                Some((state, path)) => (state, path),
                None => (&prepared.state, &[]),
            }
        };
        let iso = Observables::of(&prepared.state.system);
        let snapshots: Vec<Snapshot> = plan
            .states
            .iter()
            .enumerate()
            .map(|(index, state)| Snapshot::of(state, frozen(index).1, &iso, p0))
            .collect();
        let peak = Peak::of(&rows);

        // references, then every probe of every state in parallel
        let probe_start = Instant::now();
        let mut references: BTreeMap<ObjectId, Reference> = BTreeMap::new();
        for t in tasks {
            let TaskKind::Reference { state, amplitude } = t.kind else {
                continue;
            };
            let (packing, path) = frozen(state.index);
            let forward = ForwardSigns::along(path);
            let (reference, rec) =
                pool.install(|| self.reference_task(t, packing, forward, amplitude))?;
            report_task(&rec, show_reused);
            references.insert(t.id, reference);
            records.push(rec);
        }
        // each state's linear response, the states side by side
        let linear_tasks: Vec<&Task> = tasks
            .iter()
            .filter(|t| matches!(t.kind, TaskKind::Linear { .. }))
            .collect();
        let linear_results: Vec<(LinearTensor, TaskRecord)> = pool.install(|| {
            linear_tasks
                .par_iter()
                .map(|t| {
                    let state = t.kind.state().expect("a state's task");
                    self.linear_task(t, &references[&t.inputs[0]], frozen(state.index).0)
                })
                .collect::<Result<Vec<_>>>()
        })?;
        let mut linear = Vec::new();
        for (t, (l, rec)) in linear_tasks.iter().zip(linear_results) {
            report_task(&rec, show_reused);
            records.push(rec);
            linear.push((t.kind.end().expect("a state's task"), l));
        }
        let probe_tasks: Vec<(&Task, ProbeJob)> = tasks
            .iter()
            .filter_map(|t| match t.kind {
                TaskKind::Probe { job, .. } => Some((t, job)),
                _ => None,
            })
            .collect();
        let done = AtomicUsize::new(0);
        // the bar counts the probes to compute (a refinement pass reuses most)
        let to_compute = probe_tasks
            .iter()
            .filter(|(t, _)| !self.store.contains(t.id))
            .count();
        let progress = SweepProgress::new(to_compute);
        // the probes are the parallel work: each steps on one thread
        let probes: Vec<(ProbeResult, TaskRecord)> = pool.install(|| {
            probe_tasks
                .par_iter()
                .map(|&(t, job)| {
                    let r = team::one_thread_each(|| {
                        self.probe_task(t, job, &references[&t.inputs[0]])
                    });
                    if r.as_ref().is_ok_and(|(_, rec)| rec.computed) {
                        progress.tick(done.fetch_add(1, Ordering::Relaxed) + 1);
                    }
                    r
                })
                .collect::<Result<Vec<_>>>()
        })?;
        progress.finish();
        let probe_wall_time_s = probe_start.elapsed().as_secs_f64();
        let mut results_by_id: BTreeMap<ObjectId, (&Task, &ProbeResult)> = BTreeMap::new();
        for ((t, _), (r, rec)) in probe_tasks.iter().zip(&probes) {
            results_by_id.insert(t.id, (t, r));
            if rec.status != Status::Ok {
                report_task(rec, true);
            }
        }
        report_sweep(&probes, show_reused);
        records.extend(probes.iter().map(|(_, rec)| rec.clone()));

        // assemble each state, then evaluate
        let mut tensors = Vec::new();
        for t in tasks {
            let TaskKind::Assemble { state, restricted } = t.kind else {
                continue;
            };
            let labelled: Vec<LabelledProbe> = t
                .inputs
                .iter()
                .map(|id| {
                    let (pt, r) = results_by_id[id];
                    LabelledProbe {
                        label: pt.name.clone(),
                        result: r.clone(),
                    }
                })
                .collect();
            let (tensor, rec) = self.assemble_task(t, &labelled, restricted)?;
            report_task(&rec, show_reused);
            tensors.push((state.target, tensor));
            records.push(rec);
        }
        let mut report = None;
        if let Some(t) = tasks.iter().find(|t| t.kind == TaskKind::Evaluate) {
            let input =
                self.evaluate_input(&prepared, delta0, &snapshots, &tensors, &linear, &rows);
            let (rep, rec) = self.evaluate_task(t, &input)?;
            report_task(&rec, show_reused);
            report = Some(rep);
            records.push(rec);
        }

        let record = RunRecord {
            pipeline: self.spec.name.clone(),
            store: self.store.root().to_path_buf(),
            tasks: records,
            delta0,
            delta0_choice: self.spec.shear.delta0,
            snapshots,
            peak_q_over_p0: peak.map(|p| p.q_over_p0),
            peak_gamma_over_delta0: peak.map(|p| p.gamma_over_delta0),
            peak_reached: peak.is_some_and(|p| p.reached),
            probe_wall_time_s,
            wall_time_s: 0.0,
            threads: self.threads,
        };
        Ok((
            RunOutput {
                record,
                prepared,
                rows,
                tensors,
                report,
                frames,
                band: None,
            },
            plan,
        ))
    }

    /// What the evaluation reads: the preparation's summary, each state's
    /// snapshot and tensor (in plan order) and the trajectory's peak.
    fn evaluate_input<'a>(
        &self,
        prepared: &Prepared,
        delta0: f64,
        snapshots: &[Snapshot],
        tensors: &'a [(f64, StateTensor)],
        linear: &'a [(f64, LinearTensor)],
        rows: &[TrajectoryRow],
    ) -> EvaluateInput<'a> {
        // a pipeline without probes (the linear response only) has no sweeps
        static NO_SWEEPS: std::sync::OnceLock<StateTensor> = std::sync::OnceLock::new();
        let empty = NO_SWEEPS.get_or_init(|| StateTensor {
            plateau_used: crate::stages::assemble::PlateauChoice::AtReference,
            sweeps: Vec::new(),
            axisymmetry: Vec::new(),
            unconverged: Vec::new(),
        });
        let at = |g: f64, target: f64| (g - target).abs() < 1e-9;
        let r = &prepared.report;
        let peak = Peak::of(rows);
        EvaluateInput {
            pipeline: self.spec.name.clone(),
            prepared: PreparedSummary {
                phi: r.phi,
                z: r.z,
                z_no_rattlers: r.z_no_rattlers,
                p: r.pressure,
                delta0,
            },
            states: snapshots
                .iter()
                .map(|s| {
                    let g = s.target_gamma_over_delta0;
                    StateInput {
                        target_gamma_over_delta0: g,
                        gamma_over_delta0: s.gamma_over_delta0,
                        q_over_p0: s.q_over_p0,
                        qn_over_p0: s.qn_over_p0,
                        qt_over_p0: s.qt_over_p0,
                        snapshot: s.id.to_hex(),
                        tensor: tensors
                            .iter()
                            .find(|(t, _)| at(*t, g))
                            .map_or(empty, |(_, t)| t),
                        linear: linear.iter().find(|(t, _)| at(*t, g)).map(|(_, l)| l),
                    }
                })
                .collect(),
            peak_q_over_p0: peak.map(|p| p.q_over_p0),
            peak_gamma_over_delta0: peak.map(|p| p.gamma_over_delta0),
            peak_reached: peak.is_some_and(|p| p.reached),
            qt_peak_gamma_over_delta0: Peak::of_qt(rows),
            tensor: self.spec.analysis.tensor,
        }
    }

    fn log_name(task: &Task) -> String {
        format!("{}-{}.mcap", task.kind.label(), &task.id.to_hex()[..16])
    }

    /// A task's log; `quiet` for tasks run many at once (no progress bar).
    fn open_log(&self, task: &Task, quiet: bool) -> Result<(LogMonitor, String)> {
        let name = Self::log_name(task);
        let log = StageLog::create(
            &self.store.log_path(&name),
            &self
                .store
                .temp_path(&format!("log-{}", &task.id.to_hex()[..16])),
        )?;
        let mut monitor = if quiet {
            LogMonitor::quiet(log, &task.name, 0)
        } else {
            LogMonitor::new(log, &task.name, self.spec.log.scene_every)
        };
        let mut meta = BTreeMap::new();
        meta.insert("task".to_string(), task.name.clone());
        meta.insert("kind".to_string(), task.kind.label().to_string());
        meta.insert("id".to_string(), task.id.to_hex());
        meta.insert(
            "inputs".to_string(),
            task.inputs
                .iter()
                .map(|i| i.to_hex())
                .collect::<Vec<_>>()
                .join(","),
        );
        meta.insert("params".to_string(), task.params.to_string());
        meta.insert("physics_version".to_string(), PHYSICS_VERSION.to_string());
        meta.insert(
            "crate_version".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        );
        monitor.metadata("shearband.task", &meta);
        Ok((monitor, name))
    }

    /// Look an object up; a corrupt entry is reported, discarded and recomputed.
    fn lookup<T: serde::de::DeserializeOwned + crate::store::Validate>(
        &self,
        task: &Task,
    ) -> Result<Option<(T, Manifest)>> {
        match self.store.get::<T>(task.id)? {
            Lookup::Found(v, m) => Ok(Some((v, m))),
            Lookup::Missing => Ok(None),
            Lookup::Corrupt { reason } => {
                eprintln!(
                    "{}: stored object {} is corrupt ({reason}); recomputing",
                    task.name, task.id
                );
                self.store.discard(task.id)?;
                Ok(None)
            }
        }
    }

    /// The one path every task takes: reuse its stored object, or open its
    /// log, compute it, close the log and commit the object under the key
    /// the plan computed. `quiet` for tasks run many at once (no bar).
    fn run_task<T>(
        &self,
        task: &Task,
        quiet: bool,
        compute: impl FnOnce(&mut LogMonitor) -> std::result::Result<Computed<T>, StageError>,
    ) -> Result<(T, TaskRecord)>
    where
        T: Serialize + serde::de::DeserializeOwned + crate::store::Validate,
    {
        if let Some((value, m)) = self.lookup::<T>(task)? {
            return Ok((value, reused(task, &m)));
        }
        let started = Instant::now();
        let (mut monitor, log) = self.open_log(task, quiet)?;
        let result = compute(&mut monitor);
        let computed = close_log(task, monitor, result)?;
        let mut m = task.manifest();
        m.wall_time_s = started.elapsed().as_secs_f64();
        m.threads = self.threads as u32;
        m.log = Some(log.clone());
        m.status = if computed.converged {
            Status::Ok
        } else {
            Status::NotConverged
        };
        m.notes = computed.notes;
        let m = self.store.put(m, &computed.value)?;
        let rec = TaskRecord {
            task: task.clone(),
            computed: true,
            wall_time_s: m.wall_time_s,
            log: Some(log),
            status: m.status,
        };
        Ok((computed.value, rec))
    }

    fn prepare_task(&self, task: &Task) -> Result<(Prepared, TaskRecord)> {
        self.run_task(task, false, |monitor| {
            let prepared = prepare(&self.spec.prepare, monitor)?;
            let r = &prepared.report;
            let mut notes = vec![format!(
                "phi = {:.4}, Z = {:.3}, Z* = {:.3}, p = {:.4e} Pa, Delta0 = {:.3e} / {:.3e} / {:.3e} (stage 2 / overlap / decompression)",
                r.phi,
                r.z,
                r.z_no_rattlers,
                r.pressure,
                r.delta0.stage2_volumetric,
                r.delta0.overlap,
                r.delta0.decompression
            )];
            if !r.stage1.converged {
                notes.push(format!("stage 1 relaxation hit its cap: {:?}", r.stage1));
            }
            if !r.stage2.converged {
                notes.push(format!("stage 2 relaxation hit its cap: {:?}", r.stage2));
            }
            if !r.decompression_converged {
                notes.push(
                    "a relaxation of the decompression (Delta0 estimate c) hit its cap".into(),
                );
            }
            let converged = r.converged();
            Ok(Computed {
                value: prepared,
                converged,
                notes,
            })
        })
    }

    fn shear_task(
        &self,
        task: &Task,
        start: &PackingState,
        delta0: f64,
        end: f64,
    ) -> Result<(ShearSegment, TaskRecord)> {
        self.run_task(task, false, |monitor| {
            let segment = shear(
                start,
                &self.spec.shear,
                self.spec.prepare.pressure,
                delta0,
                end,
                monitor,
            )?;
            let unconverged = segment.unconverged_steps;
            let notes = if unconverged > 0 {
                vec![format!("{unconverged} steps hit the relaxation cap")]
            } else {
                vec![]
            };
            Ok(Computed {
                value: segment,
                converged: unconverged == 0,
                notes,
            })
        })
    }

    fn fields_task(
        &self,
        task: &Task,
        start: &PackingState,
        window_start: Option<&PackingState>,
        delta0: f64,
        at: f64,
    ) -> Result<(FieldFrame, TaskRecord)> {
        self.run_task(task, false, |monitor| {
            let frame = fields(
                start,
                window_start,
                &self.spec.shear,
                self.spec.prepare.pressure,
                delta0,
                at,
                &self.spec.fields,
                monitor,
            )?;
            let b = &frame.window.band;
            let summary = format!(
                "gamma/Delta0 {:.4}, window to {:.4} ({} steps): localization index {:.2}, band contrast {:.3} along m = {:?} (psi {:.1} deg)",
                frame.gamma_over_delta0,
                frame.window.end_gamma_over_delta0,
                frame.window.steps,
                b.index,
                b.contrast,
                b.mode,
                b.psi_deg
            );
            monitor.event(Level::Info, &summary);
            let mut notes = vec![summary];
            if frame.unconverged_steps > 0 {
                notes.push(format!(
                    "{} shear steps hit the relaxation cap",
                    frame.unconverged_steps
                ));
            }
            Ok(Computed {
                converged: frame.unconverged_steps == 0,
                notes,
                value: frame,
            })
        })
    }

    fn reference_task(
        &self,
        task: &Task,
        frozen: &PackingState,
        forward: ForwardSigns,
        amplitude: f64,
    ) -> Result<(Reference, TaskRecord)> {
        self.run_task(task, false, |monitor| {
            let r = relax_reference(frozen, amplitude, forward, &self.spec.probe.relax)?;
            monitor.event(
                Level::Info,
                &format!(
                    "relaxed to unbalanced {:.3e} in {} iterations (converged: {}); forward signs {:?}",
                    r.report.unbalanced, r.report.iterations, r.report.converged, r.forward
                ),
            );
            Ok(Computed {
                converged: r.report.converged,
                notes: vec![format!("{:?}", r.report)],
                value: r,
            })
        })
    }

    fn probe_task(
        &self,
        task: &Task,
        job: ProbeJob,
        reference: &Reference,
    ) -> Result<(ProbeResult, TaskRecord)> {
        let p0 = self.spec.prepare.pressure;
        let end = task.kind.end();
        self.run_task(task, true, |monitor| {
            let r = probe(
                reference,
                job.direction,
                job.sign,
                job.amplitude,
                &self.spec.probe.relax,
                |system, r| {
                    monitor.sample(
                        &Sample {
                            stage: "probe",
                            step: r.iterations,
                            gamma: None,
                            gamma_over_delta0: end,
                            eps_v: None,
                            p0,
                            relax_iterations: r.iterations,
                            observables: Observables::of(system),
                        },
                        system,
                    )
                },
            )?;
            let (i, j) = job.direction.indices();
            monitor.event(
                if r.converged() {
                    Level::Info
                } else {
                    Level::Warning
                },
                &format!(
                    "dEps{} = {:+.3e}: dSigma{} = {:.4e} Pa, modulus {:.4e} Pa; {} iterations, unbalanced {:.2e} (converged: {}); {}",
                    job.direction.label(),
                    r.increment,
                    job.direction.label(),
                    r.dsigma[(i, j)],
                    r.modulus(i, j),
                    r.probed.iterations,
                    r.probed.unbalanced,
                    r.converged(),
                    r.changes
                ),
            );
            let mut meta = BTreeMap::new();
            for a in 0..3 {
                for b in a..3 {
                    meta.insert(
                        format!("dsigma{}{}", a + 1, b + 1),
                        format!("{:e}", r.dsigma[(a, b)]),
                    );
                }
            }
            meta.insert("increment".into(), format!("{:e}", r.increment));
            meta.insert("iterations".into(), r.probed.iterations.to_string());
            meta.insert("converged".into(), r.converged().to_string());
            monitor.metadata("shearband.probe", &meta);
            let notes = if r.converged() {
                vec![]
            } else {
                vec![format!(
                    "relaxation hit its cap: probe {:?}, reference {:?}",
                    r.probed, r.reference
                )]
            };
            Ok(Computed {
                converged: r.converged(),
                notes,
                value: r,
            })
        })
    }

    fn assemble_task(
        &self,
        task: &Task,
        probes: &[LabelledProbe],
        restricted: bool,
    ) -> Result<(StateTensor, TaskRecord)> {
        self.run_task(task, false, |monitor| {
            let a = &self.spec.analysis;
            let tensor = assemble(probes, &a.plateau, a.plateau_used, restricted)?;
            for s in &tensor.sweeps {
                let show = |p: &Option<crate::analysis::plateau::Plateau>| {
                    p.as_ref().map_or("none".to_string(), |p| {
                        format!(
                            "{:.4e} Pa on [{:.2e}, {:.2e}] (spread {:.2}%)",
                            p.value,
                            p.first_amplitude,
                            p.last_amplitude,
                            100.0 * p.spread
                        )
                    })
                };
                monitor.event(
                    Level::Info,
                    &format!(
                        "{} {:?}: elastic {}, inelastic {}",
                        s.component,
                        s.sign,
                        show(&s.plateaus.elastic),
                        show(&s.plateaus.inelastic)
                    ),
                );
            }
            let notes = tensor
                .unconverged
                .iter()
                .map(|l| format!("left out (not converged): {l}"))
                .collect();
            Ok(Computed {
                converged: tensor.unconverged.is_empty(),
                notes,
                value: tensor,
            })
        })
    }

    fn linear_task(
        &self,
        task: &Task,
        reference: &Reference,
        frozen: &PackingState,
    ) -> Result<(LinearTensor, TaskRecord)> {
        let branches = self.spec.analysis.linear_branches();
        self.run_task(task, false, |monitor| {
            let l = linear(reference, frozen, &branches)?;
            for r in &l.responses {
                monitor.event(
                    Level::Info,
                    &format!(
                        "{} branch: {} load-bearing particles ({} rattlers), {} contacts ({} at the Coulomb limit, {} at it or sliding on the loading path), {} unknowns, residual {:.1e}; A1111 {:.4e} Pa, A1212 {:.4e} Pa",
                        r.branch.label(),
                        r.load_bearing,
                        r.rattlers,
                        r.contacts,
                        r.at_limit,
                        r.may_slide,
                        r.unknowns,
                        r.residual,
                        r.modulus(0, 0, 0, 0),
                        r.modulus(0, 1, 0, 1)
                    ),
                );
            }
            let settled = l.responses.iter().all(|r| r.columns.iter().all(|c| c.settled));
            Ok(Computed {
                converged: settled,
                notes: l
                    .responses
                    .iter()
                    .map(|r| format!("{} branch: residual {:.1e}, {}", r.branch.label(), r.residual, r.solver))
                    .collect(),
                value: l,
            })
        })
    }

    fn evaluate_task(&self, task: &Task, input: &EvaluateInput) -> Result<(Report, TaskRecord)> {
        self.run_task(task, false, |monitor| {
            let report = evaluate(input, &plan::localization_params(&self.spec))?;
            for n in &report.notes {
                monitor.event(Level::Info, n);
            }
            Ok(Computed {
                converged: report.unconverged_probes.is_empty(),
                notes: report.notes.clone(),
                value: report,
            })
        })
    }
}

/// A task's computed object, and how the computation went (its manifest's
/// status and notes).
struct Computed<T> {
    value: T,
    converged: bool,
    notes: Vec<String>,
}

/// Close a stage's log: on failure the error is logged first (the log is kept
/// for inspection) and the task fails with it.
fn close_log<T>(
    task: &Task,
    mut monitor: LogMonitor,
    result: std::result::Result<T, crate::stages::StageError>,
) -> Result<T> {
    match result {
        Ok(value) => {
            monitor.finish()?;
            Ok(value)
        }
        Err(e) => {
            monitor.event(Level::Error, &e.to_string());
            let _ = monitor.finish();
            bail!("task {} failed: {e}", task.name)
        }
    }
}

fn reused(task: &Task, m: &Manifest) -> TaskRecord {
    TaskRecord {
        task: task.clone(),
        computed: false,
        wall_time_s: m.wall_time_s,
        log: m.log.clone(),
        status: m.status,
    }
}

/// One line for a task; a reused one only where `show_reused` (a
/// refinement pass names only what it computes).
fn report_task(rec: &TaskRecord, show_reused: bool) {
    if !rec.computed && !show_reused {
        return;
    }
    let what = if rec.computed { "computed" } else { "reused  " };
    let flag = if rec.status == Status::Ok {
        ""
    } else {
        " (NOT CONVERGED: see its manifest)"
    };
    eprintln!(
        "{what} {:<14} {}  {:>8.2} s{flag}",
        rec.task.name,
        &rec.task.id.to_hex()[..16],
        rec.wall_time_s
    );
}

/// One line per state for the probe sweep (hundreds of tasks).
fn report_sweep(probes: &[(ProbeResult, TaskRecord)], show_reused: bool) {
    let mut by_state: BTreeMap<String, (usize, usize, f64)> = BTreeMap::new();
    for (_, rec) in probes {
        let state = rec.task.kind.end().map_or("?".to_string(), |g| {
            format!("probes@{}", plan::state_label(g))
        });
        let e = by_state.entry(state).or_default();
        if rec.computed {
            e.0 += 1;
            e.2 += rec.wall_time_s;
        } else {
            e.1 += 1;
        }
    }
    for (state, (computed, reused, seconds)) in by_state {
        if computed == 0 && !show_reused {
            continue;
        }
        eprintln!("{state:<23} {computed} computed ({seconds:.2} s of work), {reused} reused");
    }
}

/// Progress of the probe sweep: a bar on a terminal, a line every 10%
/// otherwise.
struct SweepProgress {
    total: usize,
    bar: Option<indicatif::ProgressBar>,
    last: AtomicUsize,
}

impl SweepProgress {
    fn new(total: usize) -> Self {
        use std::io::IsTerminal;
        let bar = (total > 0 && std::io::stderr().is_terminal()).then(|| {
            let bar = indicatif::ProgressBar::new(total as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{prefix:>14} [{bar:40}] {pos}/{len} {elapsed_precise} (eta {eta})",
                )
                .expect("valid template")
                .progress_chars("=> "),
            );
            bar.set_prefix("probes");
            bar
        });
        Self {
            total,
            bar,
            last: AtomicUsize::new(0),
        }
    }

    fn tick(&self, done: usize) {
        match &self.bar {
            Some(bar) => bar.set_position(done as u64),
            None => {
                let decile = 10 * done / self.total.max(1);
                if self.last.fetch_max(decile, Ordering::Relaxed) < decile {
                    eprintln!("probes: {done}/{}", self.total);
                }
            }
        }
    }

    fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

/// Keys whose values differ between two JSON objects, as dotted paths.
fn diff_json(prefix: &str, a: &serde_json::Value, b: &serde_json::Value) -> Vec<String> {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.into_iter()
                .flat_map(|k| {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    diff_json(
                        &p,
                        x.get(k).unwrap_or(&Value::Null),
                        y.get(k).unwrap_or(&Value::Null),
                    )
                })
                .collect()
        }
        _ if a == b => vec![],
        _ => vec![format!("{prefix} ({a} -> {b})")],
    }
}
