//! One task of a pipeline, from stored inputs: `shearband task`, the worker
//! every executor runs (a Slurm job, a Snakemake rule, a shell loop).
//!
//! The worker plans the pipeline as far as the store tells (the onset's
//! refinement included), finds the task by key or name, loads what the task
//! reads from the store, computes it through the same path as the local
//! runner ([`Runner::run_task`]) and commits it. Loading a stored object
//! gives the bits the local runner had in memory, so a store filled task by
//! task is the store a local run fills.

use super::plan::{self, Plan, Task, TaskKind};
use super::{Runner, Snapshot, TaskRecord};
use crate::stages::assemble::{LabelledProbe, StateTensor};
use crate::stages::linear::LinearTensor;
use crate::stages::prepare::Prepared;
use crate::stages::probe::{ForwardSigns, ProbeResult, Reference};
use crate::stages::shear::{ShearSegment, TrajectoryRow};
use crate::stages::{Observables, PackingState};
use crate::store::{Lookup, ObjectId, Validate};
use anyhow::{Result, bail};
use serde::de::DeserializeOwned;
use std::collections::BTreeMap;

/// How a task is named on the command line: its key (64 hex digits, or a
/// prefix of at least 8 that no other task of the plan shares) or its name
/// (`shear@0.300`, `probe@0.300/11+/1.00e-8`).
pub fn find_task<'a>(plan: &'a Plan, which: &str) -> Option<&'a Task> {
    let hex = which.len() >= 8 && which.bytes().all(|b| b.is_ascii_hexdigit());
    if hex {
        let lower = which.to_ascii_lowercase();
        let mut hits = plan
            .tasks
            .iter()
            .filter(|t| t.id.to_hex().starts_with(&lower));
        let first = hits.next();
        if first.is_some() && hits.next().is_none() {
            return first;
        }
        return None;
    }
    plan.tasks.iter().find(|t| t.name == which)
}

/// What a task reads from the store besides its key: its inputs, and for a
/// stretch the preparation (its Delta0), for a reference the stretches that
/// lead to its state (the loading direction), for a linear response its
/// reference and those stretches. Every executor orders jobs by
/// [`Task::inputs`]; these are their ancestors, so they are in the store
/// whenever the inputs are.
pub fn reads(plan: &Plan, task: &Task) -> Vec<ObjectId> {
    let mut ids = task.inputs.clone();
    match task.kind {
        TaskKind::Shear { .. } | TaskKind::Fields { .. } => ids.insert(0, plan.tasks[0].id),
        TaskKind::Reference { .. } => {
            ids = chain_to(plan, task.inputs[0]);
            ids.insert(0, plan.tasks[0].id);
        }
        // the reference, then the snapshot as a reference reads it
        TaskKind::Linear { .. } => {
            ids = vec![plan.tasks[0].id];
            ids.extend(chain_to(plan, task.inputs[1]));
            ids.push(task.inputs[0]);
        }
        _ => {}
    }
    ids.dedup();
    ids
}

/// The stretches from the preparation to the state `snapshot`, in order
/// (empty for the preparation itself).
fn chain_to(plan: &Plan, snapshot: ObjectId) -> Vec<ObjectId> {
    let by_id: BTreeMap<ObjectId, &Task> = plan.tasks.iter().map(|t| (t.id, t)).collect();
    let mut chain = Vec::new();
    let mut at = snapshot;
    while let Some(t) = by_id.get(&at) {
        if !matches!(t.kind, TaskKind::Shear { .. }) {
            break;
        }
        chain.push(at);
        at = t.inputs[0];
    }
    chain.reverse();
    chain
}

impl Runner {
    /// Compute one task of the plan from stored inputs and commit it (a
    /// stored task is reported as reused). An input the store lacks is an
    /// error that names it.
    pub fn compute_task(&self, which: &str) -> Result<TaskRecord> {
        let (plan, _) = plan::plan_in_store(&self.spec, &self.store)?;
        let Some(task) = find_task(&plan, which) else {
            bail!(
                "pipeline {}: no task {which:?} in its plan (`shearband plan` lists them; a key prefix must be unique and at least 8 hex digits)",
                self.spec.name
            );
        };
        let task = task.clone();
        for id in reads(&plan, &task) {
            if !self.appears(id) {
                let name = plan
                    .tasks
                    .iter()
                    .find(|t| t.id == id)
                    .map_or("?", |t| t.name.as_str());
                bail!(
                    "task {} ({}) needs {name} ({id}), which the store {} lacks: compute it first",
                    task.name,
                    task.id,
                    self.store.root().display()
                );
            }
        }
        if let Some(m) = self.store.manifest(task.id)? {
            return Ok(super::reused(&task, &m));
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(self.threads)
            .build()?;
        pool.install(|| self.compute_planned(&plan, &task))
    }

    /// [`Self::compute_task`] once the task is found and its inputs are there.
    fn compute_planned(&self, plan: &Plan, task: &Task) -> Result<TaskRecord> {
        let (plan, task) = (plan, task.clone());
        let prepared = || self.stored::<Prepared>(plan, &task, plan.tasks[0].id);
        let rec = match task.kind {
            TaskKind::Prepare => self.prepare_task(&task)?.1,
            TaskKind::Shear { end, .. } => {
                let (start, delta0) = self.stored_start(plan, &task, prepared()?)?;
                self.shear_task(&task, &start, delta0, end)?.1
            }
            TaskKind::Fields { at } => {
                let (start, delta0) = self.stored_start(plan, &task, prepared()?)?;
                let window_start = match task.inputs.get(1) {
                    Some(&id) => Some(self.stored::<ShearSegment>(plan, &task, id)?.state),
                    None => None,
                };
                self.fields_task(&task, &start, window_start.as_ref(), delta0, at)?
                    .1
            }
            TaskKind::Reference { amplitude, .. } => {
                let (state, path) = self.stored_state(plan, &task, task.inputs[0])?;
                let forward = ForwardSigns::along(&path);
                self.reference_task(&task, &state, forward, amplitude)?.1
            }
            TaskKind::Probe { job, .. } => {
                let reference = self.stored::<Reference>(plan, &task, task.inputs[0])?;
                crate::physics::team::one_thread_each(|| self.probe_task(&task, job, &reference))?.1
            }
            TaskKind::Linear { .. } => {
                let reference = self.stored::<Reference>(plan, &task, task.inputs[0])?;
                let (frozen, _) = self.stored_state(plan, &task, task.inputs[1])?;
                self.linear_task(&task, &reference, &frozen)?.1
            }
            TaskKind::Assemble { restricted, .. } => {
                let probes = self.stored_probes(plan, &task)?;
                self.assemble_task(&task, &probes, restricted)?.1
            }
            TaskKind::Evaluate => {
                let prepared = prepared()?;
                let delta0 = self.spec.shear.delta0.of(&prepared.report.delta0);
                let (snapshots, rows) = self.stored_snapshots(plan, &task, &prepared)?;
                let (mut tensors, mut linear) = (Vec::new(), Vec::new());
                for t in &plan.tasks {
                    match t.kind {
                        TaskKind::Assemble { state, .. } => tensors
                            .push((state.target, self.stored::<StateTensor>(plan, &task, t.id)?)),
                        TaskKind::Linear { state } => linear.push((
                            state.target,
                            self.stored::<LinearTensor>(plan, &task, t.id)?,
                        )),
                        _ => {}
                    }
                }
                let input =
                    self.evaluate_input(&prepared, delta0, &snapshots, &tensors, &linear, &rows);
                self.evaluate_task(&task, &input)?.1
            }
        };
        Ok(rec)
    }

    /// Whether the store holds `id`, waiting a little for it: on a shared
    /// file system a file another node has just committed may stay invisible
    /// for a few seconds (NFS caches a name's absence), while the scheduler
    /// already runs what depends on it. `SHEARBAND_INPUT_WAIT_S` sets the
    /// wait (default 30 s; 0 for none).
    fn appears(&self, id: ObjectId) -> bool {
        let wait = std::env::var("SHEARBAND_INPUT_WAIT_S")
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
            .unwrap_or(30);
        let until = std::time::Instant::now() + std::time::Duration::from_secs(wait);
        loop {
            if self.store.contains(id) {
                return true;
            }
            if std::time::Instant::now() >= until {
                return false;
            }
            std::thread::sleep(std::time::Duration::from_millis(500));
        }
    }

    /// A stored object `id` that `task` reads.
    fn stored<T: DeserializeOwned + Validate>(
        &self,
        plan: &Plan,
        task: &Task,
        id: ObjectId,
    ) -> Result<T> {
        let name = plan
            .tasks
            .iter()
            .find(|t| t.id == id)
            .map_or("?", |t| t.name.as_str());
        match self.store.get::<T>(id)? {
            Lookup::Found(v, _) => Ok(v),
            Lookup::Missing => bail!(
                "task {} needs {name} ({id}), which the store {} lacks: compute it first",
                task.name,
                self.store.root().display()
            ),
            Lookup::Corrupt { reason } => bail!(
                "task {} needs {name} ({id}), whose stored object is corrupt ({reason}): recompute it (`shearband task ... {id}` after `store verify`)",
                task.name
            ),
        }
    }

    /// Where a stretch or a frame shears from (its first input: the
    /// preparation or a stretch), and the Delta0 of `prepared`.
    fn stored_start(
        &self,
        plan: &Plan,
        task: &Task,
        prepared: Prepared,
    ) -> Result<(PackingState, f64)> {
        let delta0 = self.spec.shear.delta0.of(&prepared.report.delta0);
        let start = if task.inputs[0] == plan.tasks[0].id {
            prepared.state
        } else {
            self.stored::<ShearSegment>(plan, task, task.inputs[0])?
                .state
        };
        Ok((start, delta0))
    }

    /// The frozen state `snapshot` and the trajectory rows that led to it.
    fn stored_state(
        &self,
        plan: &Plan,
        task: &Task,
        snapshot: ObjectId,
    ) -> Result<(PackingState, Vec<TrajectoryRow>)> {
        let chain = chain_to(plan, snapshot);
        if chain.is_empty() {
            let prepared = self.stored::<Prepared>(plan, task, snapshot)?;
            return Ok((prepared.state, Vec::new()));
        }
        let mut rows = Vec::new();
        let mut state = None;
        for id in chain {
            let segment = self.stored::<ShearSegment>(plan, task, id)?;
            rows.extend(segment.rows);
            state = Some(segment.state);
        }
        Ok((state.expect("a chain of one stretch or more"), rows))
    }

    /// The probes an assembly reads, labelled by their task names.
    fn stored_probes(&self, plan: &Plan, task: &Task) -> Result<Vec<LabelledProbe>> {
        let names: BTreeMap<ObjectId, &str> =
            plan.tasks.iter().map(|t| (t.id, t.name.as_str())).collect();
        task.inputs
            .iter()
            .map(|&id| {
                Ok(LabelledProbe {
                    label: names[&id].to_string(),
                    result: self.stored::<ProbeResult>(plan, task, id)?,
                })
            })
            .collect()
    }

    /// Each planned state's snapshot record, and the trajectory's rows (the
    /// chain's, not a branch's), from the stored stretches.
    fn stored_snapshots(
        &self,
        plan: &Plan,
        task: &Task,
        prepared: &Prepared,
    ) -> Result<(Vec<Snapshot>, Vec<TrajectoryRow>)> {
        let mut paths: BTreeMap<ObjectId, Vec<TrajectoryRow>> = BTreeMap::new();
        let mut rows = Vec::new();
        for t in &plan.tasks {
            let TaskKind::Shear { branch, .. } = t.kind else {
                continue;
            };
            let mut path = paths.get(&t.inputs[0]).cloned().unwrap_or_default();
            path.extend(self.stored::<ShearSegment>(plan, task, t.id)?.rows);
            if !branch {
                rows.clone_from(&path);
            }
            paths.insert(t.id, path);
        }
        let iso = Observables::of(&prepared.state.system);
        let p0 = self.spec.prepare.pressure;
        let snapshots = plan
            .states
            .iter()
            .map(|s| {
                let path = paths.get(&s.snapshot).map_or(&[][..], |p| &p[..]);
                Snapshot::of(s, path, &iso, p0)
            })
            .collect();
        Ok((snapshots, rows))
    }
}
