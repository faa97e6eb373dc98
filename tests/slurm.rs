//! The Slurm executor against a real cluster: `.ci/slurm-up` starts a
//! one-node Slurm on the loopback address, and CI sets
//! SHEARBAND_REQUIRE_SLURM=1, so these tests never skip there. Elsewhere
//! they say so and pass when no cluster answers `sinfo`.

mod common;

use common::cli::{command, objects, run_ok, shearband, text};
use common::schema;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// One pipeline on the cluster at a time: the node has the machine's cores.
static CLUSTER: Mutex<()> = Mutex::new(());

/// 300 spheres sheared to 0.45 with two states and the tensor's amplitudes
/// only; the onset's refinement adds two states (0.375 and 0.4125), so a
/// run takes three waves of jobs (54 tasks).
const PIPELINE: &str = r#"
name = "slurmsmall"
[prepare]
particles = 300
seed = 1
[states]
snapshots = [0.3, 0.45]
until = 0.45
refine_onset = true
onset_bracket = 0.05
[probe]
sweep = "tensor"
[analysis]
plateau_used = "at_reference"
figure3_state = 0.3
"#;

fn cluster_up() -> bool {
    let up = Command::new("sinfo")
        .args(["-h", "-o", "%T"])
        .output()
        .is_ok_and(|o| {
            o.status.success() && {
                let s = String::from_utf8_lossy(&o.stdout);
                s.contains("idle") || s.contains("mix") || s.contains("alloc")
            }
        });
    if !up {
        assert!(
            std::env::var_os("SHEARBAND_REQUIRE_SLURM").is_none(),
            "SHEARBAND_REQUIRE_SLURM is set but no Slurm cluster answers `sinfo` (.ci/slurm-up starts one)"
        );
        eprintln!("no Slurm cluster answers `sinfo`: skipped (.ci/slurm-up starts one)");
    }
    up
}

/// The cluster to this test alone, and a folder holding the pipeline as
/// p.toml; None (the test skips) where no cluster answers.
fn on_the_cluster() -> Option<(MutexGuard<'static, ()>, tempfile::TempDir)> {
    if !cluster_up() {
        return None;
    }
    let one = CLUSTER.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("p.toml"), PIPELINE).unwrap();
    Some((one, dir))
}

/// Job ids of the driver tagged `tag` in `state` whose names end in `kind`.
fn our_jobs(tag: &str, state: &str, kind: &str) -> Vec<String> {
    let out = Command::new("squeue")
        .args(["-h", "-t", state, "-o", "%A %j"])
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| {
            let (id, name) = l.split_once(' ')?;
            (name.starts_with(&format!("{tag}w")) && name.ends_with(kind)).then(|| id.to_string())
        })
        .collect()
}

fn slurm_run(dir: &Path, store: &str) -> Command {
    let mut c = command(
        dir,
        &["run", "p.toml", "--executor", "slurm", "--store", store],
    );
    c.env("SHEARBAND_SLURM_POLL_MS", "200");
    c
}

/// The pipeline through Slurm (three waves: the onset's refinement adds
/// states) fills the store a local run fills, object for object and byte
/// for byte; a second run submits nothing; the plan's JSON matches its
/// schema and names every task with its key, inputs and estimate.
#[test]
fn a_pipeline_on_slurm_fills_the_store_a_local_run_fills() {
    let Some((_one, dir)) = on_the_cluster() else {
        return;
    };
    let d = dir.path();

    let o = slurm_run(d, "cluster").output().unwrap();
    let t = text(&o);
    assert!(o.status.success(), "slurm run failed:\n{t}");
    assert!(t.contains("slurm wave 3"), "three waves expected:\n{t}");
    assert!(
        t.contains("onset of localization: gamma/Delta0 = 0.386"),
        "{t}"
    );
    run_ok(d, &["run", "p.toml", "--store", "local", "--results", "r"]);
    let (cluster, local) = (objects(&d.join("cluster")), objects(&d.join("local")));
    // the final plan's 54 tasks and the two earlier waves' evaluations
    assert_eq!(cluster.len(), 56);
    assert_eq!(
        cluster.iter().map(|o| &o.0).collect::<Vec<_>>(),
        local.iter().map(|o| &o.0).collect::<Vec<_>>()
    );
    for (a, b) in cluster.iter().zip(&local) {
        assert!(a.1 == b.1, "{} differs between Slurm and local", a.0);
    }
    // the results the driver wrote are the local run's
    let report = |p: &str| std::fs::read_to_string(d.join(p)).unwrap();
    assert_eq!(
        report("results/slurmsmall/report.json"),
        report("r/slurmsmall/report.json")
    );

    let again = slurm_run(d, "cluster").output().unwrap();
    let t = text(&again);
    assert!(again.status.success(), "{t}");
    assert!(
        !t.contains("slurm wave"),
        "a complete store submits nothing:\n{t}"
    );

    let plan = run_ok(
        d,
        &["plan", "p.toml", "--format", "json", "--store", "cluster"],
    );
    std::fs::write(d.join("plan.json"), &plan).unwrap();
    schema::assert_matches(
        &d.join("plan.json"),
        include_str!("../data-schema/plan.schema.json"),
    );
    let plan: serde_json::Value = serde_json::from_str(&plan).unwrap();
    let tasks = plan["tasks"].as_array().unwrap();
    assert_eq!(tasks.len(), 54);
    assert_eq!(plan["complete"], true);
    assert!(tasks.iter().all(|t| t["cached"] == true));
    assert!(
        tasks
            .iter()
            .all(|t| t["estimate"]["seconds"].as_f64().unwrap() > 0.0)
    );
}

/// Jobs cancelled mid-run (scancel) and a worker killed (SIGKILL) make the
/// run fail with each missing task's job, state and log; the rerun submits
/// only what is missing, completes, and leaves the store a local run fills,
/// with `store verify` finding nothing damaged.
#[test]
fn cancelled_jobs_and_a_killed_worker_are_recomputed_by_the_rerun() {
    let Some((_one, dir)) = on_the_cluster() else {
        return;
    };
    let d = dir.path();
    let driver = slurm_run(d, "cluster")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let tag = format!("sb{}", driver.id());
    // while a stretch of shear runs (the preparation done, everything after
    // the stretch waiting on it), the probe arrays still pending are
    // cancelled, then the stretch's worker is killed (the next one's, if
    // it ended between the look and the kill: the chain has five)
    let started = Instant::now();
    let deadline = |what: &str| {
        assert!(
            started.elapsed() < Duration::from_secs(180),
            "timed out waiting for {what}"
        )
    };
    while our_jobs(&tag, "RUNNING", "-shear").is_empty() {
        deadline("a running stretch of shear");
        std::thread::sleep(Duration::from_millis(20));
    }
    let probes = our_jobs(&tag, "PENDING", "-probe");
    assert!(
        !probes.is_empty(),
        "no probe array pending behind the shear"
    );
    assert!(
        Command::new("scancel")
            .args(&probes)
            .status()
            .unwrap()
            .success()
    );
    loop {
        deadline("a worker to kill");
        let workers = Command::new("pgrep")
            .args([
                "-f",
                &format!("shearband task {}", d.join("p.toml").display()),
            ])
            .output()
            .unwrap();
        let pids = String::from_utf8_lossy(&workers.stdout).to_string();
        let killed = pids.split_whitespace().any(|pid| {
            Command::new("kill")
                .args(["-9", pid])
                .stderr(Stdio::null())
                .status()
                .unwrap()
                .success()
        });
        if killed {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = driver.wait_with_output().unwrap();
    let t = text(&out);
    assert!(!out.status.success(), "the run should fail:\n{t}");
    assert!(t.contains("failed: "), "{t}");
    assert!(t.contains("never ran"), "the cancelled probes:\n{t}");
    assert!(t.contains("rerun to submit only what is missing"), "{t}");

    let o = slurm_run(d, "cluster").output().unwrap();
    let t = text(&o);
    assert!(o.status.success(), "the rerun failed:\n{t}");
    let verify = shearband(d, &["store", "verify", "--store", "cluster"]);
    let v = text(&verify);
    assert!(verify.status.success(), "{v}");
    assert!(v.contains(", 0 corrupt; 0 orphan objects"), "{v}");
    run_ok(d, &["run", "p.toml", "--store", "local", "--results", "r"]);
    assert!(
        objects(&d.join("cluster")) == objects(&d.join("local")),
        "the rerun's store differs from a local run's"
    );
}
