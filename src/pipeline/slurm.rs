//! `shearband run --executor slurm`: what the store lacks, as Slurm jobs.
//!
//! Each job runs `shearband task PIPELINE KEY --store STORE` (the worker,
//! [`super::worker`]). A wave submits every missing task of the current
//! plan at once: one job per task, but one job array per state's probe
//! fan-out, each job after the jobs of its inputs (`afterok`, and
//! `--kill-on-invalid-dep` so a failure does not leave its dependants
//! pending forever). The driver then watches the store and `squeue` until
//! the wave's jobs are gone, reports every task still missing with its
//! job's exit status and log, and plans again: an evaluation may have added
//! a state in the onset's bracket, which the next wave computes. A second
//! `run` submits only what is still missing.
//!
//! The store is the only channel between the jobs: each commits its object
//! by atomic rename (docs/cluster.md says what that asks of the file
//! system), so jobs on many nodes may run at once, and two jobs of the same
//! task leave one whole object.

use super::Runner;
use super::estimate;
use super::plan::{self, Task, TaskKind};
use super::spec::SlurmSpec;
use crate::store::ObjectId;
use anyhow::{Context, Result, bail};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// What the command line adds to the pipeline file's `[slurm]` table.
#[derive(Debug, Clone, Default)]
pub struct SlurmOptions {
    pub partition: Option<String>,
    pub sbatch_args: Vec<String>,
    /// At most this many tasks of a job array run at once (`--array=...%N`).
    pub max_jobs: Option<usize>,
    /// The pipeline file, as the jobs will read it (made absolute).
    pub pipeline: PathBuf,
    /// The binary the jobs run (absolute; the driver's own by default).
    pub binary: PathBuf,
}

/// One `sbatch` submission: a task, or a state's probes as an array.
struct Job {
    id: String,
    /// (seed, task) per array index (one for a plain job).
    tasks: Vec<(Option<u64>, Task)>,
    /// The job's stdout and stderr, `{i}` standing for the array index.
    log: String,
    /// The file its script writes the worker's exit status to, as `log`.
    status: String,
}

/// Run every seed's missing tasks on Slurm, wave after wave, until the
/// plans are complete. Returns the number of tasks computed.
pub fn run(runners: &[(Option<u64>, &Runner)], opts: &SlurmOptions) -> Result<usize> {
    let store = runners[0].1.store.root().to_path_buf();
    let spec_slurm = &runners[0].1.spec.slurm;
    let dir = std::path::absolute(store.join("slurm").join(format!(
        "{}-{}",
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs()),
        std::process::id()
    )))?;
    let tag = format!("sb{}", std::process::id());
    let mut computed = 0;
    for wave in 1.. {
        let mut missing: Vec<(Option<u64>, &Runner, Task)> = Vec::new();
        for &(seed, runner) in runners {
            let (plan, _) = plan::plan_in_store(&runner.spec, &runner.store)?;
            for t in plan.tasks {
                if !runner.store.contains(t.id) {
                    missing.push((seed, runner, t));
                }
            }
        }
        if missing.is_empty() {
            break;
        }
        eprintln!(
            "slurm wave {wave}: {} tasks to compute (jobs' scripts and logs in {})",
            missing.len(),
            dir.display()
        );
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let jobs = submit(&missing, spec_slurm, opts, &dir, &tag, wave)?;
        watch(&jobs, runners)?;
        let failed: Vec<String> = jobs.iter().flat_map(|j| failures(j, runners)).collect();
        computed += missing.len();
        if !failed.is_empty() {
            for f in failed.iter().take(20) {
                eprintln!("{f}");
            }
            if failed.len() > 20 {
                eprintln!("... and {} more", failed.len() - 20);
            }
            bail!(
                "{} of {} tasks of slurm wave {wave} did not complete; rerun to submit only what is missing",
                failed.len(),
                missing.len()
            );
        }
    }
    Ok(computed)
}

/// Submit one wave in plan order, each job after the jobs of its inputs.
fn submit(
    missing: &[(Option<u64>, &Runner, Task)],
    spec: &SlurmSpec,
    opts: &SlurmOptions,
    dir: &Path,
    tag: &str,
    wave: usize,
) -> Result<Vec<Job>> {
    // group: a state's probes share their reference
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut probe_group: BTreeMap<(Option<u64>, ObjectId), usize> = BTreeMap::new();
    for (k, (seed, _, t)) in missing.iter().enumerate() {
        if let TaskKind::Probe { .. } = t.kind {
            let key = (*seed, t.inputs[0]);
            match probe_group.get(&key) {
                Some(&g) => groups[g].push(k),
                None => {
                    probe_group.insert(key, groups.len());
                    groups.push(vec![k]);
                }
            }
        } else {
            groups.push(vec![k]);
        }
    }
    let mut job_of: BTreeMap<ObjectId, String> = BTreeMap::new();
    let mut jobs = Vec::new();
    for (g, members) in groups.iter().enumerate() {
        let (_, runner, first) = &missing[members[0]];
        let kind = first.kind.label();
        // the largest request of the group's tasks
        let (mut minutes, mut mib) = (0, 0);
        for &k in members {
            let (m, b) = estimate::request(&estimate::of(&runner.spec, &missing[k].2));
            minutes = minutes.max(m);
            mib = mib.max(b);
        }
        let minutes = spec.time_minutes.get(kind).copied().unwrap_or(minutes);
        let mib = spec.memory_mib.get(kind).copied().unwrap_or(mib);
        let cpus = spec.cpus.get(kind).copied().unwrap_or(match first.kind {
            TaskKind::Prepare
            | TaskKind::Shear { .. }
            | TaskKind::Fields { .. }
            | TaskKind::Reference { .. } => 2,
            _ => 1,
        });
        let stem = format!("w{wave}-{g:05}-{kind}");
        let list = dir.join(format!("{stem}.tasks"));
        let keys: String = members
            .iter()
            .map(|&k| format!("{}\n", missing[k].2.id.to_hex()))
            .collect();
        std::fs::write(&list, keys)?;
        let script = dir.join(format!("{stem}.sh"));
        let quote = |p: &Path| shell_quote(&p.display().to_string());
        let status = dir.join(format!("{stem}-%a.status"));
        let status_prefix = dir.join(format!("{stem}-"));
        let mut body = String::new();
        writeln!(
            body,
            "#!/bin/sh\n# {} of pipeline {}: written by `shearband run --executor slurm`",
            if members.len() > 1 {
                format!("{} probes of {}", members.len(), state_of(first))
            } else {
                first.name.clone()
            },
            runner.spec.name
        )?;
        writeln!(body, "i=${{SLURM_ARRAY_TASK_ID:-0}}")?;
        writeln!(body, "key=$(sed -n \"$((i + 1))p\" {})", quote(&list))?;
        writeln!(
            body,
            "{} task {} \"$key\" --store {} --jobs {cpus}",
            quote(&opts.binary),
            quote(&opts.pipeline),
            quote(&std::path::absolute(runner.store.root())?)
        )?;
        writeln!(body, "rc=$?")?;
        writeln!(body, "echo $rc > {}\"$i\".status", quote(&status_prefix))?;
        writeln!(body, "exit $rc")?;
        std::fs::write(&script, body)?;
        let log = dir.join(format!("{stem}-%a.out"));
        let mut sbatch = Command::new("sbatch");
        sbatch
            .arg("--parsable")
            .arg(format!("--job-name={tag}w{wave}-{kind}"))
            .arg(format!("--output={}", log.display()))
            .arg(format!("--time={minutes}"))
            .arg(format!("--mem={mib}M"))
            .arg(format!("--cpus-per-task={cpus}"))
            .arg("--kill-on-invalid-dep=yes");
        if let Some(p) = opts.partition.as_ref().or(spec.partition.as_ref()) {
            sbatch.arg(format!("--partition={p}"));
        }
        if members.len() > 1 {
            let throttle = opts.max_jobs.map_or(String::new(), |m| format!("%{m}"));
            sbatch.arg(format!("--array=0-{}{throttle}", members.len() - 1));
        } else {
            sbatch.arg("--array=0-0");
        }
        let deps: BTreeSet<&String> = members
            .iter()
            .flat_map(|&k| missing[k].2.inputs.iter())
            .filter_map(|i| job_of.get(i))
            .collect();
        if !deps.is_empty() {
            let ids: Vec<&str> = deps.iter().map(|s| s.as_str()).collect();
            sbatch.arg(format!("--dependency=afterok:{}", ids.join(":")));
        }
        sbatch
            .args(&spec.sbatch_args)
            .args(&opts.sbatch_args)
            .arg(&script);
        let out = sbatch
            .output()
            .context("cannot run sbatch: is Slurm's client on PATH?")?;
        if !out.status.success() {
            bail!(
                "sbatch refused the job of {}: {}",
                first.name,
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
        let id = String::from_utf8_lossy(&out.stdout)
            .trim()
            .split(';')
            .next()
            .unwrap_or_default()
            .to_string();
        for &k in members {
            job_of.insert(missing[k].2.id, id.clone());
        }
        jobs.push(Job {
            id,
            tasks: members
                .iter()
                .map(|&k| (missing[k].0, missing[k].2.clone()))
                .collect(),
            log: log.display().to_string().replace("%a", "{i}"),
            status: status.display().to_string().replace("%a", "{i}"),
        });
    }
    Ok(jobs)
}

fn state_of(t: &Task) -> String {
    t.kind
        .end()
        .map_or("?".into(), |g| format!("state {}", plan::state_label(g)))
}

/// Single quotes for sh.
fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// Seconds between looks at the store and the queue
/// (`SHEARBAND_SLURM_POLL_MS` overrides: the tests look every 200 ms).
fn poll_interval() -> Duration {
    std::env::var("SHEARBAND_SLURM_POLL_MS")
        .ok()
        .and_then(|v| v.parse().ok())
        .map_or(Duration::from_secs(2), Duration::from_millis)
}

/// Wait until none of the wave's jobs is queued or running, showing what
/// the store holds and what the queue says.
fn watch(jobs: &[Job], runners: &[(Option<u64>, &Runner)]) -> Result<()> {
    let ids: BTreeSet<&str> = jobs.iter().map(|j| j.id.as_str()).collect();
    let total: usize = jobs.iter().map(|j| j.tasks.len()).sum();
    let store = &runners[0].1.store;
    let progress = Progress::new(total);
    let started = Instant::now();
    // the tasks not yet seen in the store (each look is a stat on a shared
    // file system: a done task is not looked at again)
    let mut waiting: Vec<ObjectId> = jobs
        .iter()
        .flat_map(|j| j.tasks.iter().map(|(_, t)| t.id))
        .collect();
    let mut squeue_failures = 0;
    loop {
        let queue = match squeue(&ids) {
            Ok(q) => {
                squeue_failures = 0;
                q
            }
            // a busy controller times out now and then: try again, and give
            // up only when it keeps failing
            Err(e) if squeue_failures < 10 => {
                squeue_failures += 1;
                eprintln!("slurm: {e:#}; trying again");
                std::thread::sleep(poll_interval());
                continue;
            }
            Err(e) => return Err(e),
        };
        waiting.retain(|&id| !store.contains(id));
        let done = total - waiting.len();
        let running = queue.iter().filter(|s| s.as_str() == "R").count();
        let pending = queue.iter().filter(|s| s.as_str() == "PD").count();
        progress.show(done, running, pending, started.elapsed());
        if queue.is_empty() {
            progress.finish(done);
            return Ok(());
        }
        std::thread::sleep(poll_interval());
    }
}

/// The states (`R`, `PD`, ...) of the queued and running tasks of `ids`.
fn squeue(ids: &BTreeSet<&str>) -> Result<Vec<String>> {
    let out = Command::new("squeue")
        .args(["-h", "-r", "-o", "%A|%F|%t"])
        .output()
        .context("cannot run squeue")?;
    if !out.status.success() {
        bail!(
            "squeue failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| {
            let mut f = l.split('|');
            let (_, array, state) = (f.next()?, f.next()?, f.next()?);
            ids.contains(array).then(|| state.to_string())
        })
        .filter(|s| !matches!(s.as_str(), "CD" | "F" | "CA" | "TO" | "OOM" | "NF" | "PR"))
        .collect())
}

/// A line per task of `job` the store still lacks: its exit status and log.
fn failures(job: &Job, runners: &[(Option<u64>, &Runner)]) -> Vec<String> {
    let store = &runners[0].1.store;
    job.tasks
        .iter()
        .enumerate()
        .filter(|(_, (_, t))| !store.contains(t.id))
        .map(|(i, (seed, t))| {
            let log = job.log.replace("{i}", &i.to_string());
            let status = std::fs::read_to_string(job.status.replace("{i}", &i.to_string()));
            let who = match seed {
                Some(s) => format!("seed {s} {}", t.name),
                None => t.name.clone(),
            };
            let state = match status {
                Ok(rc) => format!("exited with status {}", rc.trim()),
                Err(_) if Path::new(&log).exists() => {
                    "ended without an exit status (cancelled, killed, or past its time or memory limit)"
                        .to_string()
                }
                Err(_) => "never ran (cancelled, or a job it depends on failed)".to_string(),
            };
            format!(
                "failed: {who} ({}), job {}_{i}: {state}; log {log}",
                &t.id.to_hex()[..16],
                job.id
            )
        })
        .collect()
}

/// The wave's bar on a terminal, a line every 10% otherwise.
struct Progress {
    total: usize,
    bar: Option<indicatif::ProgressBar>,
    last: std::sync::atomic::AtomicUsize,
}

impl Progress {
    fn new(total: usize) -> Self {
        use std::io::IsTerminal;
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = indicatif::ProgressBar::new(total as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{prefix:>6} [{bar:40}] {pos}/{len} {msg} {elapsed_precise}",
                )
                .expect("valid template")
                .progress_chars("=> "),
            );
            bar.set_prefix("slurm");
            bar
        });
        Self {
            total,
            bar,
            last: Default::default(),
        }
    }

    fn show(&self, done: usize, running: usize, pending: usize, elapsed: Duration) {
        match &self.bar {
            Some(bar) => {
                bar.set_position(done as u64);
                bar.set_message(format!("({running} running, {pending} pending)"));
            }
            None => {
                let decile = 10 * done / self.total.max(1);
                let before = self
                    .last
                    .fetch_max(decile, std::sync::atomic::Ordering::Relaxed);
                if before < decile {
                    eprintln!(
                        "slurm: {done}/{} in the store, {running} running, {pending} pending ({:.0} s)",
                        self.total,
                        elapsed.as_secs_f64()
                    );
                }
            }
        }
    }

    fn finish(&self, done: usize) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
        eprintln!("slurm: {done}/{} in the store", self.total);
    }
}
