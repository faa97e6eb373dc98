//! Runs, inputs and faults (docs/reliability.md): bad and unbounded
//! inputs refused before any work, a full disk, kill -9 at random moments of
//! a run, and concurrent runs with a `store gc` on one store.

mod common;

use common::cli::{command, run_ok, shearband, store_files, text};
use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

const TINY: &str = include_str!("data/tiny.toml");

fn spawn(dir: &Path, args: &[&str]) -> Child {
    command(dir, args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start shearband")
}

/// What `store verify` may find besides whole entries.
#[derive(Clone, Copy, PartialEq)]
enum Allow {
    /// Nothing: no orphan object, no temporary file.
    Nothing,
    /// The temporary files of a killed process (`store gc` removes them
    /// once an hour old).
    Temp,
    /// Those and the orphan object of a process killed between its
    /// object's and its manifest's renames (the rerun commits it).
    TempAndOrphans,
}

/// `store verify` on `store`: it must succeed and find no damaged entry, no
/// missing log, no stray file, and only what `allow` allows.
fn verify_clean(dir: &Path, store: &str, allow: Allow, context: &str) -> String {
    let v = run_ok(dir, &["store", "verify", "--store", store]);
    let mut clean = vec!["corrupt: []", "missing_logs: []", "strays: []"];
    if allow != Allow::TempAndOrphans {
        clean.push("orphans: []");
    }
    if allow == Allow::Nothing {
        clean.push("temp_files: []");
    }
    for c in clean {
        assert!(v.contains(c), "{context}: verify should say {c}:\n{v}");
    }
    v
}

/// The tasks a run computed, from its run.json.
fn computed(dir: &Path, results: &str, name: &str) -> usize {
    let run: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.join(results).join(name).join("run.json")).unwrap(),
    )
    .unwrap();
    run["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["computed"].as_bool().unwrap())
        .count()
}

/// A reproducible stream of uniform numbers in [0, 1) (SplitMix64).
struct Rng(u64);
impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        (z ^ (z >> 31)) as f64 / 2f64.powi(64)
    }
}

/// Each unbounded input is refused before any work: a non-zero exit, a
/// message with the file, the key and the limit, and no store created.
/// (docs/reliability.md shows each message.)
#[test]
fn unbounded_inputs_are_refused_before_any_work() {
    let cases: [(&str, &[&str], &[&str]); 6] = [
        (
            "[prepare]\nparticles = 1000000000000",
            &[],
            &["p.toml", "prepare.particles", "<= 10000000"],
        ),
        (
            "[prepare]\ninitial_solid_fraction = 1e-12",
            &[],
            &["p.toml", "prepare.initial_solid_fraction", "[0.01, 0.3]"],
        ),
        (
            "[prepare]\nstage1_solid_fraction = 0.8",
            &[],
            &["p.toml", "prepare.stage1_solid_fraction", "0.74)"],
        ),
        (
            "[states]\nsegment = 1e-300",
            &[],
            &["p.toml", "states.segment", ">= 0.01"],
        ),
        ("", &["--jobs", "0"], &["--jobs", "1..=1024"]),
        ("", &["--jobs", "100000"], &["--jobs", "1..=1024"]),
    ];
    for (extra, args, expected) in cases {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        // the keys are laid over tiny.toml's own tables
        let pipeline = merge(TINY, extra);
        std::fs::write(d.join("p.toml"), &pipeline).unwrap();
        let mut all = vec!["run", "p.toml"];
        all.extend_from_slice(args);
        let o = shearband(d, &all);
        let t = text(&o);
        println!("{extra:?} {args:?}:\n{t}");
        assert!(!o.status.success(), "accepted: {extra:?} {args:?}\n{t}");
        for e in expected {
            assert!(t.contains(e), "{extra:?} {args:?}: no {e:?} in\n{t}");
        }
        assert!(!d.join(".shearband").exists(), "the store was touched: {t}");
    }
}

/// tiny.toml with `extra`'s keys laid over it (tables merge).
fn merge(base: &str, extra: &str) -> String {
    let mut table: toml::Table = base.parse().unwrap();
    shearband::pipeline::spec::overlay(&mut table, &extra.parse().unwrap());
    toml::to_string(&table).unwrap()
}

/// A run that does not fit the machine's memory is refused before any
/// work, with the estimate and the machine's memory; the shipped pipelines
/// fit a small machine.
#[test]
fn a_run_larger_than_the_memory_is_refused() {
    use shearband::pipeline::spec::PipelineSpec;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for (file, threads, most) in [("paper.toml", 16, 1u64 << 30), ("smoke.toml", 16, 1 << 30)] {
        let spec = PipelineSpec::load(&root.join("pipelines").join(file)).unwrap();
        let e = spec.memory_estimate(threads);
        println!("{file} on {threads} threads: {} bytes ({e})", e.bytes);
        assert!(e.bytes < most, "{file}: {e:?}");
    }
    // the band pipeline holds 101 field frames besides its 100 stretch
    // ends (measured: a rerun from its full store peaks at 2.9 GB of
    // resident memory, docs/fields.md)
    let band = PipelineSpec::load(&root.join("pipelines/band.toml")).unwrap();
    let e = band.memory_estimate(2);
    println!("band.toml on 2 threads: {} bytes ({e})", e.bytes);
    assert_eq!(e.frames, 101);
    let frames = 101 * 20_000 * shearband::pipeline::spec::FRAME_BYTES_PER_PARTICLE;
    assert!(e.bytes > frames && e.bytes < 8 << 30, "{e:?}");
    if shearband::pipeline::spec::available_memory().is_none() {
        println!("no /proc/meminfo: the memory check is skipped on this system");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // 1e7 spheres (the bound) and 1024 probes at once: ~6 TB
    let big = merge(TINY, "[prepare]\nparticles = 10000000");
    std::fs::write(d.join("p.toml"), big).unwrap();
    let o = shearband(d, &["run", "p.toml", "--jobs", "1024"]);
    let t = text(&o);
    println!("{t}");
    assert!(!o.status.success(), "{t}");
    for e in [
        "p.toml",
        "prepare.particles",
        "GiB",
        "/proc/meminfo",
        "probes in parallel",
    ] {
        assert!(t.contains(e), "no {e:?} in\n{t}");
    }
    assert!(!d.join(".shearband").exists(), "the store was touched: {t}");
}

/// The store's writes fail with a full disk (injected, at a third and at
/// two thirds of what the run writes to the store): the run stops with a
/// clear error, the store keeps whole entries only (verify clean, no
/// temporary file), and a rerun once there is room completes with every
/// object byte-identical to an unfaulted run's.
#[test]
fn a_full_disk_stops_the_run_and_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("p.toml"), TINY).unwrap();
    run_ok(d, &["run", "p.toml", "--jobs", "2", "--store", "ref"]);
    let reference = store_files(&d.join("ref"), "objects");
    let written: usize = ["objects", "manifests"]
        .iter()
        .flat_map(|s| store_files(&d.join("ref"), s))
        .map(|(_, b)| b.len())
        .sum();
    for (k, fraction) in [0.33, 0.67].into_iter().enumerate() {
        let store = format!("full{k}");
        let limit = (written as f64 * fraction) as u64;
        let o = command(d, &["run", "p.toml", "--jobs", "2", "--store", &store])
            .env(shearband::store::DISK_FULL_ENV, limit.to_string())
            .output()
            .unwrap();
        let t = text(&o);
        println!("disk full after {limit} of {written} bytes:\n{t}");
        assert!(!o.status.success(), "{t}");
        assert!(t.contains("No space left on device"), "{t}");
        assert!(t.contains("The disk is full"), "{t}");
        let stored = store_files(&d.join(&store), "objects").len();
        assert!(stored > 0 && stored < reference.len(), "{stored} objects");
        verify_clean(d, &store, Allow::Nothing, "after the full disk");
        run_ok(d, &["run", "p.toml", "--jobs", "2", "--store", &store]);
        assert!(store_files(&d.join(&store), "objects") == reference);
        verify_clean(d, &store, Allow::Nothing, "after the rerun");
    }
}

/// kill -9 at random moments of a run of tiny.toml on 2 threads (seeded, so
/// the moments are the same on every run of the test: fractions of an
/// unkilled run's measured duration), each on a fresh store; after each,
/// `store verify` finds nothing damaged, and a rerun leaves every object
/// byte-identical to the unkilled run's, with verify clean. 10 kills
/// (~1 s each); `SHEARBAND_KILLS=20` makes the documented run of 20.
#[test]
fn kill_9_at_random_moments_then_a_rerun_gives_the_same_objects() {
    let kills: usize = std::env::var("SHEARBAND_KILLS")
        .ok()
        .and_then(|k| k.parse().ok())
        .unwrap_or(10);
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("p.toml"), TINY).unwrap();
    let t0 = Instant::now();
    run_ok(d, &["run", "p.toml", "--jobs", "2", "--store", "ref"]);
    let duration = t0.elapsed();
    let reference = store_files(&d.join("ref"), "objects");
    let manifests = store_files(&d.join("ref"), "manifests").len();
    println!(
        "unkilled run: {:.2} s, {} objects",
        duration.as_secs_f64(),
        reference.len()
    );
    let mut rng = Rng(20261216);
    for k in 0..kills {
        let fraction = rng.uniform();
        let store = format!("k{k}");
        let results = format!("r{k}");
        let args = [
            "run",
            "p.toml",
            "--jobs",
            "2",
            "--store",
            &store,
            "--results",
            &results,
        ];
        let mut child = spawn(d, &args);
        std::thread::sleep(duration.mul_f64(fraction));
        child.kill().unwrap(); // SIGKILL
        let status = child.wait().unwrap();
        let at = store_files(&d.join(&store), "manifests").len();
        let context = format!(
            "kill {k} at {:.0}% of the run ({at} of {manifests} entries stored, {status})",
            100.0 * fraction
        );
        println!("{context}");
        if d.join(&store).exists() {
            verify_clean(d, &store, Allow::TempAndOrphans, &context);
        }
        run_ok(d, &args);
        let after = store_files(&d.join(&store), "objects");
        assert_eq!(
            after.iter().map(|f| &f.0).collect::<Vec<_>>(),
            reference.iter().map(|f| &f.0).collect::<Vec<_>>(),
            "{context}"
        );
        for (a, b) in after.iter().zip(&reference) {
            assert!(a.1 == b.1, "{context}: object {} differs", a.0);
        }
        verify_clean(d, &store, Allow::Temp, &context);
        assert_eq!(store_files(&d.join(&store), "manifests").len(), manifests);
    }
}

/// Ids of a pipeline's tasks and whether each is in the store (`status`).
fn task_states(dir: &Path, pipeline: &str) -> Vec<(String, bool)> {
    run_ok(dir, &["status", pipeline])
        .lines()
        .filter_map(|l| {
            let cached = l.starts_with("cached");
            let id = l.split_whitespace().nth(2)?.to_string();
            (cached || l.starts_with("compute")).then_some((id, cached))
        })
        .collect()
}

fn wait_for(what: &str, mut ready: impl FnMut() -> bool) {
    let t = Instant::now();
    while !ready() {
        assert!(t.elapsed() < Duration::from_secs(300), "{what} never came");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// tiny.toml with another strain step: it shares the preparation and the
/// isotropic state's probes with tiny.toml, not the shear nor what follows.
fn other() -> String {
    merge(TINY, "[shear]\nstrain_step = -3e-6")
}

/// Two runs of two pipelines and a `store gc` naming both, all at once on
/// one store that also holds a third pipeline's objects: the gc removes
/// the third's, and nothing of the two: after all finish, reruns compute
/// nothing and verify is clean.
#[test]
fn two_concurrent_runs_and_a_gc_lose_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("p.toml"), TINY).unwrap();
    std::fs::write(d.join("q.toml"), other()).unwrap();
    // the stale pipeline: another seed, no probes
    let stale = merge(
        TINY,
        "[prepare]\nseed = 8\n[probe]\ndirections = []\n[states]\nsnapshots = [0.0, 0.05]\nuntil = 0.05",
    );
    std::fs::write(d.join("c.toml"), stale).unwrap();
    run_ok(d, &["run", "c.toml", "--results", "rc"]);
    assert!(task_states(d, "c.toml").iter().all(|t| t.1));

    let mut a = spawn(d, &["run", "p.toml", "--jobs", "1", "--results", "ra"]);
    let mut b = spawn(d, &["run", "q.toml", "--jobs", "1", "--results", "rb"]);
    // the gc starts once the runs have stored something of their own
    let prepare = task_states(d, "p.toml")[0].0.clone();
    let shard = d.join(".shearband/manifests").join(&prepare[..2]);
    wait_for("the runs' first entry", || {
        shard.join(format!("{prepare}.json")).exists()
    });
    let gc = shearband(d, &["store", "gc", "p.toml", "q.toml"]);
    assert!(gc.status.success(), "{}", text(&gc));
    println!("{}", text(&gc));
    assert!(a.wait().unwrap().success());
    assert!(b.wait().unwrap().success());

    assert!(task_states(d, "c.toml").iter().all(|t| !t.1), "stale kept");
    for (p, r, name) in [("p.toml", "ra", "tiny"), ("q.toml", "rb", "tiny")] {
        run_ok(d, &["run", p, "--results", r]);
        assert_eq!(computed(d, r, name), 0, "{p} lost objects");
    }
    verify_clean(d, ".shearband", Allow::Nothing, "after two runs and a gc");
}

/// A `store gc` naming one pipeline while another runs on the store waits
/// for the run: the run's own entries are then all there (gc before it) or
/// all gone (after it), never some, and the store stays clean. The gc
/// starts once the run has stored its first stretch of shear, so without
/// the wait it would remove that and keep what the run stored afterwards.
#[test]
fn a_gc_waits_for_the_runs_on_its_store() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("p.toml"), TINY).unwrap();
    std::fs::write(d.join("q.toml"), other()).unwrap();
    let kept: Vec<String> = task_states(d, "p.toml").into_iter().map(|t| t.0).collect();
    let own: Vec<String> = task_states(d, "q.toml")
        .into_iter()
        .map(|t| t.0)
        .filter(|id| !kept.contains(id))
        .collect();
    assert!(own.len() > 50, "{}", own.len());
    let mut b = spawn(d, &["run", "q.toml", "--jobs", "1"]);
    let first = task_states(d, "q.toml")
        .into_iter()
        .map(|t| t.0)
        .find(|id| own.contains(id))
        .unwrap();
    let path = d
        .join(".shearband/manifests")
        .join(&first[..2])
        .join(format!("{first}.json"));
    wait_for("the run's first stretch", || path.exists());
    let gc = shearband(d, &["store", "gc", "p.toml"]);
    println!("{}", text(&gc));
    assert!(gc.status.success(), "{}", text(&gc));
    assert!(b.wait().unwrap().success());
    let states = task_states(d, "q.toml");
    let present = states
        .iter()
        .filter(|(id, cached)| *cached && own.contains(id))
        .count();
    assert!(
        present == 0 || present == own.len(),
        "the gc removed {} of the run's {} entries and kept the rest",
        own.len() - present,
        own.len()
    );
    verify_clean(d, ".shearband", Allow::Nothing, "after a run and a gc");
}
