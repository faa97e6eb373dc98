//! The pipeline: a plan of tasks (prepare, then the chain of shear stretches
//! whose ends are the frozen states), each keyed by the blake3 of its kind,
//! parameters, inputs and the physics version; a runner that computes what
//! the store lacks, in dependency order, and writes the results a user reads.

pub mod monitor;
pub mod spec;

use crate::log::StageLog;
use crate::physics::PHYSICS_VERSION;
use crate::report::{LineFigure, Series};
use crate::stages::prepare::{Prepared, prepare};
use crate::stages::shear::{Delta0Choice, ShearParams, ShearSegment, TrajectoryRow, shear};
use crate::stages::{Level, Monitor, PackingState};
use crate::store::{Lookup, Manifest, ObjectId, Status, Store};
use anyhow::{Context, Result, bail};
use monitor::LogMonitor;
use plotters::style::RGBColor;
use serde::{Deserialize, Serialize};
use spec::PipelineSpec;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The key of one stretch of shear: the protocol and where it ends; where it
/// starts is its input.
#[derive(Serialize)]
struct SegmentKey<'a> {
    protocol: &'a ShearParams,
    end_gamma_over_delta0: f64,
}

/// One task of the plan.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Task {
    /// Readable name, e.g. `prepare` or `shear@0.300`.
    pub name: String,
    pub kind: String,
    pub id: ObjectId,
    pub inputs: Vec<ObjectId>,
    /// The parameters that enter the key, as JSON (for `status` and audits).
    pub params: serde_json::Value,
    /// gamma/Delta0 where a shear stretch ends.
    pub end: Option<f64>,
}

/// Every task of a pipeline, in dependency order.
pub fn plan(spec: &PipelineSpec) -> Result<Vec<Task>> {
    let prepare = Manifest::new("prepare", &spec.prepare, &[], PHYSICS_VERSION)?;
    let mut tasks = vec![Task {
        name: "prepare".into(),
        kind: "prepare".into(),
        id: prepare.id,
        inputs: vec![],
        params: prepare.params,
        end: None,
    }];
    let mut previous = prepare.id;
    for end in spec.segment_ends() {
        let key = SegmentKey {
            protocol: &spec.shear,
            end_gamma_over_delta0: end,
        };
        let m = Manifest::new("shear", &key, &[previous], PHYSICS_VERSION)?;
        tasks.push(Task {
            name: format!("shear@{end:.3}"),
            kind: "shear".into(),
            id: m.id,
            inputs: vec![previous],
            params: m.params,
            end: Some(end),
        });
        previous = m.id;
    }
    Ok(tasks)
}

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
    pub id: ObjectId,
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
    pub wall_time_s: f64,
    pub threads: usize,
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
        let tasks = plan(&self.spec)?;
        let previous: Option<RunRecord> = std::fs::read(self.results.join("run.json"))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok());
        let mut out = Vec::new();
        let mut changed_inputs: BTreeMap<ObjectId, String> = BTreeMap::new();
        for t in tasks {
            let state = if self.store.contains(t.id) {
                TaskState::Cached
            } else {
                let before = previous
                    .as_ref()
                    .and_then(|r| r.tasks.iter().find(|p| p.task.name == t.name));
                let why = match before {
                    None => "new task".to_string(),
                    Some(p) if p.task.id == t.id => {
                        "not in the store (removed or corrupt)".to_string()
                    }
                    Some(p) => {
                        let diffs = diff_json("", &p.task.params, &t.params);
                        if !diffs.is_empty() {
                            format!("parameter changed: {}", diffs.join(", "))
                        } else if let Some(name) =
                            t.inputs.iter().find_map(|i| changed_inputs.get(i))
                        {
                            format!("input {name} changed")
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

    /// Compute what is missing and write the results.
    pub fn run(&self) -> Result<RunRecord> {
        let t0 = Instant::now();
        let tasks = plan(&self.spec)?;
        let mut records = Vec::new();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(self.threads)
            .build()?;
        // prepare
        let (prepared, rec) = pool.install(|| self.prepare_task(&tasks[0]))?;
        report_task(&rec);
        records.push(rec);
        let delta0 = match self.spec.shear.delta0 {
            Delta0Choice::Overlap => prepared.report.delta0.overlap,
            Delta0Choice::Stage2Volumetric => prepared.report.delta0.stage2_volumetric,
            Delta0Choice::Decompression => prepared.report.delta0.decompression,
        };
        // the chain of shear stretches
        let mut rows: Vec<TrajectoryRow> = Vec::new();
        let mut ends: Vec<(f64, f64, f64, ObjectId)> = Vec::new();
        let mut state: Option<PackingState> = Some(prepared.state.clone());
        for t in &tasks[1..] {
            let (segment, rec) = pool.install(|| self.shear_task(t, &mut state, delta0))?;
            report_task(&rec);
            if let Some(last) = segment.rows.last() {
                ends.push((
                    t.end.unwrap_or(0.0),
                    last.gamma_over_delta0,
                    last.q_over_p0,
                    t.id,
                ));
            }
            rows.extend(segment.rows.iter().copied());
            state = Some(segment.state);
            records.push(rec);
        }
        let mut snapshots = Vec::new();
        for &g in &self.spec.states.snapshots {
            if g == 0.0 {
                snapshots.push(Snapshot {
                    target_gamma_over_delta0: 0.0,
                    gamma_over_delta0: 0.0,
                    q_over_p0: 0.0,
                    id: tasks[0].id,
                });
            } else if let Some(e) = ends.iter().find(|e| (e.0 - g).abs() < 1e-9) {
                snapshots.push(Snapshot {
                    target_gamma_over_delta0: g,
                    gamma_over_delta0: e.1,
                    q_over_p0: e.2,
                    id: e.3,
                });
            }
        }
        let peak = rows
            .iter()
            .max_by(|a, b| a.q_over_p0.total_cmp(&b.q_over_p0))
            .copied();
        // reached when the maximum lies well inside the sheared range (not in
        // its last tenth, where q may still be rising)
        let peak_reached = match (peak, rows.last()) {
            (Some(p), Some(last)) => p.gamma_over_delta0 < 0.9 * last.gamma_over_delta0,
            _ => false,
        };
        let record = RunRecord {
            pipeline: self.spec.name.clone(),
            store: self.store.root().to_path_buf(),
            tasks: records,
            delta0,
            delta0_choice: self.spec.shear.delta0,
            snapshots,
            peak_q_over_p0: peak.map(|p| p.q_over_p0),
            peak_gamma_over_delta0: peak.map(|p| p.gamma_over_delta0),
            peak_reached,
            wall_time_s: t0.elapsed().as_secs_f64(),
            threads: self.threads,
        };
        self.write_results(&prepared, &rows, &record)?;
        Ok(record)
    }

    fn log_name(task: &Task) -> String {
        format!("{}-{}.mcap", task.kind, &task.id.to_hex()[..16])
    }

    fn open_log(&self, task: &Task) -> Result<(LogMonitor, String)> {
        let name = Self::log_name(task);
        let log = StageLog::create(&self.store.log_path(&name), &self.store.temp_path("log"))?;
        let mut monitor = LogMonitor::new(log, &task.name, self.spec.log.scene_every);
        let mut meta = BTreeMap::new();
        meta.insert("task".to_string(), task.name.clone());
        meta.insert("kind".to_string(), task.kind.clone());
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
    fn lookup<T: serde::de::DeserializeOwned>(&self, task: &Task) -> Result<Option<(T, Manifest)>> {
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

    /// Store a computed object; its manifest, written last, commits the task.
    fn commit<T: Serialize>(
        &self,
        task: &Task,
        params: &impl Serialize,
        value: &T,
        outcome: Outcome,
    ) -> Result<TaskRecord> {
        let mut m = Manifest::new(&task.kind, params, &task.inputs, PHYSICS_VERSION)?;
        debug_assert_eq!(m.id, task.id);
        m.wall_time_s = outcome.started.elapsed().as_secs_f64();
        m.threads = self.threads as u32;
        let log = outcome.log;
        m.log = Some(log.clone());
        m.status = outcome.status;
        m.notes = outcome.notes;
        let m = self.store.put(m, value)?;
        Ok(TaskRecord {
            task: task.clone(),
            computed: true,
            wall_time_s: m.wall_time_s,
            log: Some(log),
            status: m.status,
        })
    }

    fn prepare_task(&self, task: &Task) -> Result<(Prepared, TaskRecord)> {
        if let Some((p, m)) = self.lookup::<Prepared>(task)? {
            return Ok((p, reused(task, &m)));
        }
        let started = Instant::now();
        let (mut monitor, log) = self.open_log(task)?;
        let result = prepare(&self.spec.prepare, &mut monitor);
        let prepared = close_log(task, monitor, result)?;
        let r = &prepared.report;
        let converged = r.stage2.converged;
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
        if !converged {
            notes.push(format!("stage 2 relaxation hit its cap: {:?}", r.stage2));
        }
        let status = if converged {
            Status::Ok
        } else {
            Status::NotConverged
        };
        let outcome = Outcome {
            started,
            log,
            status,
            notes,
        };
        let rec = self.commit(task, &self.spec.prepare, &prepared, outcome)?;
        Ok((prepared, rec))
    }

    fn shear_task(
        &self,
        task: &Task,
        state: &mut Option<PackingState>,
        delta0: f64,
    ) -> Result<(ShearSegment, TaskRecord)> {
        if let Some((s, m)) = self.lookup::<ShearSegment>(task)? {
            return Ok((s, reused(task, &m)));
        }
        let start = state.take().context("shear: no start state")?;
        let started = Instant::now();
        let (mut monitor, log) = self.open_log(task)?;
        let end = task.end.context("shear task without an end")?;
        let result = shear(
            &start,
            &self.spec.shear,
            self.spec.prepare.pressure,
            delta0,
            end,
            &mut monitor,
        );
        let segment = close_log(task, monitor, result)?;
        let status = if segment.unconverged_steps == 0 {
            Status::Ok
        } else {
            Status::NotConverged
        };
        let notes = if segment.unconverged_steps > 0 {
            vec![format!(
                "{} steps hit the relaxation cap",
                segment.unconverged_steps
            )]
        } else {
            vec![]
        };
        let key = SegmentKey {
            protocol: &self.spec.shear,
            end_gamma_over_delta0: end,
        };
        let outcome = Outcome {
            started,
            log,
            status,
            notes,
        };
        let rec = self.commit(task, &key, &segment, outcome)?;
        Ok((segment, rec))
    }

    fn write_results(
        &self,
        prepared: &Prepared,
        rows: &[TrajectoryRow],
        record: &RunRecord,
    ) -> Result<()> {
        let dir = &self.results;
        std::fs::create_dir_all(dir.join("logs"))
            .with_context(|| format!("creating {}", dir.display()))?;
        let write = |name: &str, bytes: &[u8]| -> Result<()> {
            let path = dir.join(name);
            // unique per process: two runs of one pipeline may finish together
            let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
            std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
            std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))?;
            Ok(())
        };
        write(
            "prepared.json",
            &serde_json::to_vec_pretty(&prepared.report)?,
        )?;
        let mut csv = String::from(TrajectoryRow::CSV_HEADER);
        csv.push('\n');
        for r in rows {
            csv.push_str(&r.csv());
            csv.push('\n');
        }
        write("trajectory.csv", csv.as_bytes())?;
        write("run.json", &serde_json::to_vec_pretty(record)?)?;
        for t in &record.tasks {
            if let Some(log) = &t.log {
                let from = self.store.log_path(log);
                if from.exists() {
                    std::fs::copy(&from, dir.join("logs").join(log))
                        .with_context(|| format!("copying {}", from.display()))?;
                }
            }
        }
        let pts = |f: fn(&TrajectoryRow) -> f64| -> Vec<(f64, f64)> {
            std::iter::once((0.0, 0.0))
                .chain(rows.iter().map(|r| (r.gamma_over_delta0, f(r))))
                .collect()
        };
        LineFigure {
            title: "Triaxial compression at constant pressure",
            x_label: "gamma / Delta0",
            y_label: "stress / p0",
            series: vec![
                Series {
                    name: "q/p0",
                    color: RGBColor(0, 0, 0),
                    points: pts(|r| r.q_over_p0),
                },
                Series {
                    name: "qN/p0",
                    color: RGBColor(200, 0, 200),
                    points: pts(|r| r.qn_over_p0),
                },
                Series {
                    name: "qT/p0",
                    color: RGBColor(0, 0, 220),
                    points: pts(|r| r.qt_over_p0),
                },
            ],
        }
        .write(&dir.join("figure2"))?;
        Ok(())
    }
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

/// How a computation went, for its manifest.
struct Outcome {
    started: Instant,
    log: String,
    status: Status,
    notes: Vec<String>,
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

fn report_task(rec: &TaskRecord) {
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
