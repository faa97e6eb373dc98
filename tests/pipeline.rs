//! The pipeline as a user runs it (the `shearband` binary): incremental
//! reruns, what each change recomputes, determinism of the checkpoints across
//! thread counts, corrupt objects, bad input, and the independent MCAP reader.

mod common;

use common::cli::{objects, run_ok, shearband, text};
use common::schema;
use std::path::{Path, PathBuf};
use std::process::Command;

const TINY: &str = include_str!("data/tiny.toml");

/// The tasks the last run computed, from its run.json, with each state's
/// probes counted (e.g. "probe@0.050 x35") rather than listed.
fn computed_tasks(dir: &Path) -> Vec<String> {
    let run: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("results/tiny/run.json")).unwrap()).unwrap();
    let mut out: Vec<String> = Vec::new();
    let mut probes: Vec<(String, usize)> = Vec::new();
    for t in run["tasks"].as_array().unwrap() {
        if !t["computed"].as_bool().unwrap() {
            continue;
        }
        let name = t["name"].as_str().unwrap();
        if t["kind"] == "probe" {
            let state = name.split('/').next().unwrap().to_string();
            match probes.iter_mut().find(|p| p.0 == state) {
                Some(p) => p.1 += 1,
                None => probes.push((state, 1)),
            }
        } else {
            out.push(name.to_string());
        }
    }
    out.extend(probes.into_iter().map(|(s, n)| format!("{s} x{n}")));
    out
}

/// Probes per state in tiny.toml: 5 components x 7 amplitudes, forward.
const PROBES: usize = 35;

fn all_tasks_of_tiny() -> Vec<String> {
    let mut v: Vec<String> = ["prepare", "shear@0.050", "shear@0.100"]
        .map(String::from)
        .to_vec();
    for g in ["0.000", "0.050", "0.100"] {
        v.push(format!("reference@{g}"));
    }
    for g in ["0.000", "0.050", "0.100"] {
        v.push(format!("assemble@{g}"));
    }
    v.push("evaluate".into());
    for g in ["0.000", "0.050", "0.100"] {
        v.push(format!("probe@{g} x{PROBES}"));
    }
    v
}

fn setup(pipeline: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.toml");
    std::fs::write(&path, pipeline).unwrap();
    (dir, path)
}

#[test]
fn reruns_recompute_only_what_a_change_touches() {
    let (dir, _) = setup(TINY);
    let d = dir.path();
    run_ok(d, &["run", "p.toml", "--jobs", "2"]);
    assert_eq!(computed_tasks(d), all_tasks_of_tiny());

    // unchanged: nothing computed, in well under a second
    let t = std::time::Instant::now();
    let again = run_ok(d, &["run", "p.toml"]);
    let seconds = t.elapsed().as_secs_f64();
    println!("unchanged rerun: {seconds:.3} s");
    assert!(computed_tasks(d).is_empty(), "{again}");
    assert!(seconds < 1.0, "an unchanged rerun took {seconds} s");
    let status = run_ok(d, &["status", "p.toml"]);
    assert_eq!(
        status.lines().filter(|l| l.starts_with("cached")).count(),
        3 + 3 + 3 * PROBES + 3 + 1,
        "{status}"
    );

    // an evaluate-only parameter: only evaluate
    let write =
        |extra: &str| std::fs::write(d.join("p.toml"), format!("{TINY}\n{extra}\n")).unwrap();
    write("[analysis]\nisotropy_rel_tol = 1e-3");
    let status = run_ok(d, &["status", "p.toml"]);
    assert!(
        status.contains("parameter changed: localization.isotropy_rel_tol"),
        "{status}"
    );
    run_ok(d, &["run", "p.toml"]);
    assert_eq!(computed_tasks(d), ["evaluate"]);

    // a plateau parameter: assemble and evaluate, no probe
    write("[analysis.plateau]\ninelastic_rel_tol = 0.05");
    run_ok(d, &["run", "p.toml"]);
    assert_eq!(
        computed_tasks(d),
        [
            "assemble@0.000",
            "assemble@0.050",
            "assemble@0.100",
            "evaluate"
        ]
    );

    // the probe tolerance: references, probes and what depends on them, not
    // prepare or shear
    write("[probe.relax]\nunbalanced_per_amplitude = 0.05");
    let status = run_ok(d, &["status", "p.toml"]);
    assert!(status.contains("cached   prepare"), "{status}");
    assert!(
        status.contains("parameter changed: relax.unbalanced_per_amplitude (0.1 -> 0.05)"),
        "{status}"
    );
    // a run.json of an older layout (its tasks without their state index)
    // still explains
    let run_json = d.join("results/tiny/run.json");
    let mut old: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&run_json).unwrap()).unwrap();
    for t in old["tasks"].as_array_mut().unwrap() {
        t.as_object_mut().unwrap().remove("state");
    }
    std::fs::write(&run_json, serde_json::to_vec(&old).unwrap()).unwrap();
    assert_eq!(run_ok(d, &["status", "p.toml"]), status);
    run_ok(d, &["run", "p.toml"]);
    let mut expected = all_tasks_of_tiny();
    expected.retain(|t| !t.starts_with("prepare") && !t.starts_with("shear"));
    assert_eq!(computed_tasks(d), expected);

    // a shear parameter: status says which, run recomputes the shear and
    // what the sheared states feed, not prepare nor the isotropic state's probes
    write("[shear]\nservo_gain = 0.4");
    let status = run_ok(d, &["status", "p.toml"]);
    assert!(status.contains("cached   prepare"), "{status}");
    assert!(
        status.contains("parameter changed: protocol.servo_gain (0.5 -> 0.4)"),
        "{status}"
    );
    assert!(status.contains("compute  shear@0.100"), "{status}");
    assert!(status.contains("input shear@0.050 changed"), "{status}");
    run_ok(d, &["run", "p.toml"]);
    let mut expected = all_tasks_of_tiny();
    // the isotropic state's reference, probes and tensor are reused
    expected.retain(|t| !t.starts_with("prepare") && !t.contains("@0.000"));
    assert_eq!(computed_tasks(d), expected);

    // extending the shear reuses every stored stretch
    let longer = TINY.replace("until = 0.1", "until = 0.15") + "\n[shear]\nservo_gain = 0.4\n";
    std::fs::write(d.join("p.toml"), longer).unwrap();
    run_ok(d, &["run", "p.toml"]);
    assert_eq!(computed_tasks(d), ["shear@0.150", "evaluate"]);

    // N changes everything
    let bigger = TINY.replace("particles = 60", "particles = 64") + "\n[shear]\nservo_gain = 0.4\n";
    std::fs::write(d.join("p.toml"), bigger).unwrap();
    let status = run_ok(d, &["status", "p.toml"]);
    assert!(
        status.contains("parameter changed: particles (60 -> 64)"),
        "{status}"
    );
    assert!(status.contains("input prepare changed"), "{status}");
    run_ok(d, &["run", "p.toml"]);
    assert_eq!(computed_tasks(d), all_tasks_of_tiny());

    // results a user reads
    let r = d.join("results/tiny");
    for f in [
        "trajectory.csv",
        "figure2.svg",
        "figure2.png",
        "figure3.svg",
        "figure3.png",
        "figure4.svg",
        "figure4.png",
        "figure_psi.svg",
        "figure_psi.png",
        "prepared.json",
        "run.json",
        "report.json",
        "moduli.csv",
        "sweeps.csv",
    ] {
        assert!(r.join(f).is_file(), "missing {f}");
    }
    for (file, schema) in [
        ("run.json", include_str!("../data-schema/run.schema.json")),
        (
            "prepared.json",
            include_str!("../data-schema/prepared.schema.json"),
        ),
        (
            "report.json",
            include_str!("../data-schema/report.schema.json"),
        ),
    ] {
        schema::assert_matches(&r.join(file), schema);
    }
    let csv = std::fs::read_to_string(r.join("trajectory.csv")).unwrap();
    assert!(csv.starts_with("step,gamma,gamma_over_delta0,"));
    assert!(csv.lines().count() > 5);
    let verify = run_ok(d, &["store", "verify", "--store", ".shearband"]);
    assert!(verify.contains("valid"), "{verify}");

    // every log opens in the independent Python reader
    let have_py = Command::new("python3")
        .args(["-c", "import mcap"])
        .status()
        .is_ok_and(|s| s.success());
    if std::env::var("SHEARBAND_REQUIRE_PY_MCAP").as_deref() == Ok("1") {
        assert!(have_py, "python3 -m pip install mcap is required");
    }
    if have_py {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/read_mcap.py");
        let o = Command::new("python3")
            .arg(script)
            .arg(d.join(".shearband/logs"))
            .output()
            .unwrap();
        println!("{}", text(&o));
        assert!(o.status.success(), "{}", text(&o));
    }
}

/// The same pipeline gives the same object names and bit-identical
/// checkpoint bytes on 1 and on 2 threads.
#[test]
fn checkpoints_are_bit_identical_on_one_and_two_threads() {
    let (dir, _) = setup(TINY);
    let d = dir.path();
    run_ok(d, &["run", "p.toml", "--jobs", "1", "--store", "one"]);
    run_ok(d, &["run", "p.toml", "--jobs", "2", "--store", "two"]);
    let (a, b) = (objects(&d.join("one")), objects(&d.join("two")));
    assert_eq!(a.len(), all_tasks_of_tiny().len() - 3 + 3 * PROBES);
    assert_eq!(
        a.iter().map(|x| &x.0).collect::<Vec<_>>(),
        b.iter().map(|x| &x.0).collect::<Vec<_>>()
    );
    for (x, y) in a.iter().zip(&b) {
        assert!(x.1 == y.1, "object {} differs between 1 and 2 threads", x.0);
    }
}

/// Every state's used moduli, in report order.
fn used_moduli(report: &serde_json::Value) -> Vec<(f64, String, Option<f64>)> {
    let mut out = Vec::new();
    for st in report["states"].as_array().unwrap() {
        let g = st["target_gamma_over_delta0"].as_f64().unwrap();
        for (name, m) in st["moduli"].as_object().unwrap() {
            out.push((g, name.clone(), m["used"].as_f64()));
        }
    }
    out
}

#[test]
fn a_restricted_sweep_gives_the_full_sweeps_moduli_and_widens_by_reuse() {
    // "figures": every amplitude at Figure 3's state (the snapshot nearest
    // 0.4: 0.1), the two amplitudes 5e-5 lies between (3.16e-5, 1e-4)
    // elsewhere
    let restricted = TINY.replace("sweep = \"full\"", "sweep = \"figures\"");
    assert_ne!(restricted, TINY);
    let (dir, path) = setup(&restricted);
    let d = dir.path();
    run_ok(d, &["run", "p.toml", "--jobs", "2"]);
    let probes: Vec<String> = computed_tasks(d)
        .into_iter()
        .filter(|t| t.starts_with("probe@"))
        .collect();
    assert_eq!(
        probes,
        ["probe@0.000 x10", "probe@0.050 x10", "probe@0.100 x35"],
        "5 components x 2 amplitudes, and the full 5 x 7 at Figure 3's state"
    );
    let report = json(&d.join("results/tiny/report.json"));
    // no plateau is sought in a restricted sweep; the full one has its own
    let a1111 = |r: &serde_json::Value, k: usize| r["states"][k]["moduli"]["A1111"].clone();
    assert!(
        a1111(&report, 0)["elastic"].is_null(),
        "{}",
        a1111(&report, 0)
    );
    let why = run_ok(d, &["explain", "p.toml", "A1111@0.05"]);
    assert!(why.contains("no plateaus sought"), "{why}");
    for (file, schema) in [
        ("run.json", include_str!("../data-schema/run.schema.json")),
        (
            "report.json",
            include_str!("../data-schema/report.schema.json"),
        ),
    ] {
        schema::assert_matches(&d.join("results/tiny").join(file), schema);
    }

    // widened to every amplitude: only the missing probes, the two
    // restricted states' tensors and the evaluation are computed, and every
    // used modulus and the onset are the restricted run's, bit for bit
    std::fs::write(&path, TINY).unwrap();
    run_ok(d, &["run", "p.toml", "--jobs", "2"]);
    assert_eq!(
        computed_tasks(d),
        [
            "assemble@0.000",
            "assemble@0.050",
            "evaluate",
            "probe@0.000 x25",
            "probe@0.050 x25"
        ]
    );
    let full = json(&d.join("results/tiny/report.json"));
    assert_eq!(used_moduli(&full), used_moduli(&report));
    assert!(used_moduli(&full).iter().all(|m| m.2.is_some()));
    assert_eq!(
        full["onset_gamma_over_delta0"],
        report["onset_gamma_over_delta0"]
    );
    assert!(
        a1111(&full, 0)["elastic"].is_number(),
        "{}",
        a1111(&full, 0)
    );

    // "tensor": the two amplitudes at every state, all of them stored now
    let tensor_only = TINY.replace("sweep = \"full\"", "sweep = \"tensor\"");
    std::fs::write(&path, tensor_only).unwrap();
    run_ok(d, &["run", "p.toml"]);
    assert_eq!(computed_tasks(d), ["assemble@0.100", "evaluate"]);
    let t = json(&d.join("results/tiny/report.json"));
    assert_eq!(used_moduli(&t), used_moduli(&report));
}

#[test]
fn a_restricted_state_whose_reading_a_probe_lost_is_probed_in_full() {
    // probes capped at 150 iterations: about half of them stop short of
    // their tolerance, among them ones the reading at 5e-5 needs; the full
    // sweep then reads between the nearest converged amplitudes, and so must
    // the restricted one, by probing that state in full
    let capped = "\n[probe.relax]\nmax_iterations = 150\n";
    let restricted = format!(
        "{}{capped}",
        TINY.replace("sweep = \"full\"", "sweep = \"figures\"")
    );
    let full = format!(
        "{}{capped}",
        TINY.replace("name = \"tiny\"", "name = \"full\"")
    );
    let (dir, _) = setup(&restricted);
    let d = dir.path();
    std::fs::write(d.join("full.toml"), full).unwrap();
    let out = run_ok(d, &["run", "p.toml", "--jobs", "2"]);
    assert!(
        out.contains("probing that state in full"),
        "no probe the reading needs hit its cap: the test needs one\n{out}"
    );
    let widened = json(&d.join("results/tiny/report.json"));
    run_ok(d, &["run", "full.toml", "--jobs", "2"]);
    let reference = json(&d.join("results/full/report.json"));
    assert_eq!(used_moduli(&widened), used_moduli(&reference));
    assert!(
        used_moduli(&widened).iter().any(|m| m.2.is_some()),
        "no reading survived the cap"
    );
    // the plan that status reads from the store widens the same states
    let status = run_ok(d, &["status", "p.toml"]);
    assert!(status.lines().all(|l| l.starts_with("cached")), "{status}");
}

/// A corrupt checkpoint is reported and recomputed, never used.
#[test]
fn a_corrupt_checkpoint_is_recomputed() {
    let (dir, _) = setup(TINY);
    let d = dir.path();
    run_ok(d, &["run", "p.toml"]);
    let store = d.join(".shearband");
    let (name, mut bytes) = objects(&store).into_iter().next().unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0xff;
    let shard = &name[..2];
    std::fs::write(store.join("objects").join(shard).join(&name), &bytes).unwrap();
    let out = run_ok(d, &["run", "p.toml"]);
    assert!(out.contains("is corrupt"), "{out}");
    assert!(!computed_tasks(d).is_empty(), "{out}");
    assert!(run_ok(d, &["store", "verify"]).contains("corrupt: []"));
}

/// Bad input: one clear error naming the file, the key and what is allowed;
/// a non-zero exit; the store unchanged.
#[test]
fn bad_pipelines_are_refused_with_a_named_error() {
    let cases: [(&str, &[&str]); 14] = [
        (
            "name = \"x\"\n[probe]\namplitude_min = 0.0",
            &["p.toml", "probe.amplitude_min", "(0, 0.1]"],
        ),
        (
            "name = \"x\"\n[probe]\ndirections = [\"11\", \"14\"]",
            &[
                "p.toml",
                "directions",
                "unknown variant `14`",
                "`11`, `22`, `33`, `12`",
            ],
        ),
        (
            "name = \"x\"\n[probe]\nper_decade = 1\n[analysis.plateau]\nmin_points = 9",
            &["p.toml", "analysis.plateau.min_points", "selects nothing"],
        ),
        (
            "name = \"x\"\n[analysis]\nplateau_used = \"third\"",
            &["p.toml", "plateau_used", "`elastic`"],
        ),
        // a plateau needs every amplitude
        (
            "name = \"x\"\n[probe]\nsweep = \"figures\"\n[analysis]\nplateau_used = \"inelastic\"",
            &[
                "p.toml",
                "probe.sweep",
                "\"full\" when analysis.plateau_used",
            ],
        ),
        // a restricted sweep reads the tensor inside the grid
        (
            "name = \"x\"\n[probe]\namplitude_max = 1e-5",
            &["p.toml", "probe.sweep", "reference_amplitude = 5e-5"],
        ),
        ("name = \"x\"\n[prepare\nparticles = 5", &["p.toml", "line"]),
        (
            "name = \"x\"\n[prepare]\nparticels = 100",
            &["p.toml", "unknown field `particels`"],
        ),
        (
            "name = \"x\"\n[prepare]\nparticles = -5",
            &["p.toml", "particles"],
        ),
        (
            "name = \"x\"\n[prepare]\nparticles = 5",
            &["p.toml", "prepare.particles", ">= 10"],
        ),
        // the contact law by its sub-models: a word the registry lacks, a
        // dashpot without the restitution it is calibrated to
        (
            "name = \"x\"\n[prepare.engine.contact]\nnormal = \"hooke\"",
            &["p.toml", "hooke", "\"hertz\""],
        ),
        (
            "name = \"x\"\n[prepare.engine.contact]\ndamping = \"tsuji\"",
            &["p.toml", "prepare.engine.contact.damping", "restitution"],
        ),
        // the Slurm executor's requests name task kinds
        (
            "name = \"x\"\n[slurm]\ntime_minutes = { probee = 5 }",
            &["p.toml", "slurm.time_minutes.probee", "names no task kind"],
        ),
        (
            "name = \"x\"\n[states]\nuntil = 0.5\nsnapshots = [0.7]",
            &["p.toml", "states.snapshots", "[0, states.until]"],
        ),
    ];
    for (pipeline, expected) in cases {
        let (dir, _) = setup(pipeline);
        let d = dir.path();
        let o = shearband(d, &["run", "p.toml"]);
        let t = text(&o);
        assert!(!o.status.success(), "accepted:\n{pipeline}");
        for e in expected {
            assert!(
                t.contains(e),
                "error for {pipeline:?} should mention {e:?}:\n{t}"
            );
        }
        assert!(!d.join(".shearband").exists(), "the store was touched");
    }
    // a store path that is a file
    let (dir, _) = setup(TINY);
    std::fs::write(dir.path().join("afile"), "x").unwrap();
    let o = shearband(dir.path(), &["run", "p.toml", "--store", "afile"]);
    assert!(!o.status.success());
    assert!(text(&o).contains("afile"), "{}", text(&o));
}

/// pipelines/README.md's reference of every key, with its default, is a
/// pipeline file the tool accepts, and its defaults are the tool's: a key
/// renamed or a default changed without the reference fails here.
#[test]
fn the_documented_reference_of_every_key_parses_to_the_defaults() {
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/README.md"))
            .unwrap();
    let block = doc
        .split("```toml\n")
        .nth(1)
        .and_then(|b| b.split("```").next())
        .expect("a toml block");
    let (dir, _) = setup(block);
    let d = dir.path();
    let documented = run_ok(d, &["run", "p.toml", "--dry-run"]);
    std::fs::write(d.join("q.toml"), "name = \"paper\"\n").unwrap();
    let defaults = run_ok(d, &["run", "q.toml", "--dry-run"]);
    assert_eq!(
        documented, defaults,
        "the reference's defaults are not the tool's"
    );
}

/// Two runs of one pipeline on one store at the same time both finish and
/// leave a consistent store.
#[test]
fn two_concurrent_runs_both_finish() {
    let (dir, _) = setup(TINY);
    let d = dir.path();
    let spawn = || {
        Command::new(env!("CARGO_BIN_EXE_shearband"))
            .current_dir(d)
            .args(["run", "p.toml", "--jobs", "1"])
            .env_remove("SHEARBAND_STORE")
            .output()
    };
    let (a, b) = std::thread::scope(|s| {
        let a = s.spawn(spawn);
        let b = s.spawn(spawn);
        (a.join().unwrap().unwrap(), b.join().unwrap().unwrap())
    });
    assert!(a.status.success(), "{}", text(&a));
    assert!(b.status.success(), "{}", text(&b));
    let verify = run_ok(d, &["store", "verify"]);
    assert!(
        verify.contains("corrupt: []") && verify.contains("orphans: []"),
        "{verify}"
    );
    run_ok(d, &["run", "p.toml"]);
    assert!(computed_tasks(d).is_empty());
}

/// A run killed with SIGKILL at any moment leaves no partial object; the next
/// run resumes from what was finished and completes.
#[test]
fn a_killed_run_resumes() {
    for delay_ms in [200u64, 700, 1500] {
        let (dir, _) = setup(TINY);
        let d = dir.path();
        let mut child = Command::new(env!("CARGO_BIN_EXE_shearband"))
            .current_dir(d)
            .args(["run", "p.toml", "--jobs", "1"])
            .env_remove("SHEARBAND_STORE")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        child.kill().unwrap(); // SIGKILL on Unix
        child.wait().unwrap();
        // whatever is in the store is whole
        if d.join(".shearband").exists() {
            let verify = run_ok(d, &["store", "verify"]);
            assert!(
                verify.contains("corrupt: []"),
                "after a kill at {delay_ms} ms: {verify}"
            );
        }
        let out = run_ok(d, &["run", "p.toml"]);
        let total = all_tasks_of_tiny().len() - 3 + 3 * PROBES;
        assert!(out.contains(&format!("tiny: {total} tasks")), "{out}");
        run_ok(d, &["run", "p.toml"]);
        assert!(computed_tasks(d).is_empty());
    }
}

/// A relaxation that hits its iteration cap is flagged: in the run's output,
/// in the manifest status and in run.json, never passed off as relaxed.
#[test]
fn an_unconverged_relaxation_is_flagged() {
    let capped = format!("{TINY}\n[shear.relax]\nmax_iterations = 3\n");
    let (dir, _) = setup(&capped);
    let d = dir.path();
    let out = run_ok(d, &["run", "p.toml"]);
    assert!(out.contains("NOT CONVERGED"), "{out}");
    let run: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("results/tiny/run.json")).unwrap()).unwrap();
    let statuses: Vec<&str> = run["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["status"].as_str().unwrap())
        .collect();
    assert_eq!(statuses[..3], ["ok", "not_converged", "not_converged"]);
    let csv = std::fs::read_to_string(d.join("results/tiny/trajectory.csv")).unwrap();
    assert!(csv.lines().skip(1).any(|l| l.ends_with(",false")));
}

/// `explain` traces a modulus to the probes of its plateau, their reference,
/// the snapshot, the shear and the preparation, with hashes and logs.
#[test]
fn explain_traces_a_modulus_to_its_simulations() {
    // snapshots to 0.05 only: at 0.1 (q/p0 ~ 0.5) the sweeps of a
    // 60-sphere packing may soften from 1e-7 on without any plateau (physics
    // version 3's sample does). The modulus traced is the sweep read at the
    // reference amplitude, which every sweep through 5e-5 has: the sample's
    // A1111 at 0.05 is flat only from 1e-6 on, which is no elastic plateau
    // (it must start at the smallest amplitude, analysis version 3)
    let pipeline = TINY
        .replace(
            "snapshots = [0.0, 0.05, 0.1]",
            "snapshots = [0.0, 0.025, 0.05]",
        )
        .replace("until = 0.1", "until = 0.05");
    let (dir, _) = setup(&format!(
        "{pipeline}\n[analysis]\nplateau_used = \"at_reference\"\n"
    ));
    let d = dir.path();
    let o = shearband(d, &["explain", "p.toml", "A1111@0.05"]);
    assert!(!o.status.success());
    assert!(text(&o).contains("not computed yet"), "{}", text(&o));
    run_ok(d, &["run", "p.toml"]);
    let out = run_ok(d, &["explain", "p.toml", "A1111@0.05"]);
    println!("{out}");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("results/tiny/report.json")).unwrap())
            .unwrap();
    let used = report["states"][2]["moduli"]["A1111"]["used"]
        .as_f64()
        .expect("an A1111 at the reference amplitude at 0.05");
    assert!(out.contains(&format!("{used:.5e} Pa")), "{out}");
    for needle in [
        "probe@0.050/11+/",
        "direction 11 forward",
        "reference@0.050",
        "shear@0.050",
        "shear@0.025",
        "prepare",
        "probe-",
        "shear-",
        "prepare-",
        ".mcap",
        "iterations to unbalanced",
    ] {
        assert!(
            out.contains(needle),
            "explain should mention {needle}:\n{out}"
        );
    }
    // the hashes it names are the store's
    let run: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("results/tiny/run.json")).unwrap()).unwrap();
    let prepare_id = run["tasks"][0]["id"].as_str().unwrap();
    assert!(out.contains(prepare_id), "{out}");

    for (query, expected) in [
        ("A1111@0.7", "no frozen state at gamma/Delta0 = 0.7"),
        ("A1114@0.05", "expected COMPONENT@STATE"),
        ("A1111", "expected COMPONENT@STATE"),
        ("A2323@0.05", "not measured at this state"),
    ] {
        let o = shearband(d, &["explain", "p.toml", query]);
        assert!(!o.status.success(), "{query} accepted");
        assert!(text(&o).contains(expected), "{query}: {}", text(&o));
    }
}

/// `shearband probe` on a stored state, and its bad input: a hash not in the
/// store, a direction that is not a strain component, an amplitude of 0.
#[test]
fn probe_a_stored_state_by_hand() {
    let (dir, _) = setup(TINY);
    let d = dir.path();
    run_ok(d, &["run", "p.toml"]);
    let run: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("results/tiny/run.json")).unwrap()).unwrap();
    let prepare_id = run["tasks"][0]["id"].as_str().unwrap().to_string();
    let before = objects(&d.join(".shearband"));
    let out = run_ok(
        d,
        &[
            "probe",
            &prepare_id,
            "--direction",
            "11",
            "--amplitude",
            "1e-6",
        ],
    );
    assert!(out.contains("A1111 = "), "{out}");
    assert!(out.contains("converged true"), "{out}");
    // a sheared state probed by hand at the grid's smallest amplitude, with
    // the default tolerances (tiny.toml's): the reference relaxes to the same
    // tolerance, with the forward signs of the path that led to the state,
    // so it prints the pipeline's own A1111 to its seven digits
    let sheared = run["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["name"] == "shear@0.100")
        .unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let by_hand = run_ok(
        d,
        &[
            "probe",
            &sheared,
            "--direction",
            "11",
            "--amplitude",
            "1e-7",
        ],
    );
    let sweeps = std::fs::read_to_string(d.join("results/tiny/sweeps.csv")).unwrap();
    let stored: f64 = sweeps
        .lines()
        .find(|l| l.starts_with("0.1,A1111,Forward,1e-7,"))
        .unwrap()
        .split(',')
        .nth(4)
        .unwrap()
        .parse()
        .unwrap();
    assert!(
        by_hand.contains(&format!("A1111 = {stored:.6e} Pa")),
        "{by_hand}\nstored: {stored:e}"
    );
    let missing = "ab".repeat(32);
    for (args, expected) in [
        (
            vec![
                "probe",
                missing.as_str(),
                "--direction",
                "11",
                "--amplitude",
                "1e-6",
            ],
            "is not in the store",
        ),
        (
            vec![
                "probe",
                &prepare_id,
                "--direction",
                "14",
                "--amplitude",
                "1e-6",
            ],
            "invalid value '14'",
        ),
        (
            vec![
                "probe",
                &prepare_id,
                "--direction",
                "11",
                "--amplitude",
                "0",
            ],
            "(0, 0.1]",
        ),
        (
            vec![
                "probe",
                "nothex",
                "--direction",
                "11",
                "--amplitude",
                "1e-6",
            ],
            "64-digit hex",
        ),
    ] {
        let o = shearband(d, &args);
        assert!(!o.status.success(), "{args:?} accepted");
        assert!(text(&o).contains(expected), "{args:?}: {}", text(&o));
    }
    assert!(
        before == objects(&d.join(".shearband")),
        "the store changed"
    );
}

/// `shearband tradeoff`: every variant runs on one store, the table has the
/// reference at zero error, the figures are written, and a study whose
/// reference names no variant is refused.
#[test]
fn a_tradeoff_study_tabulates_cost_and_errors() {
    // the study reads state 0.05, where every variant's 60-sphere packing has
    // an elastic A1111 (at 0.1 it may have none: see the explain test)
    let (dir, _) = setup(TINY);
    let d = dir.path();
    let study = r#"
name = "study"
base = "p.toml"
reference = "tight"
state = 0.05

[scatter]
variant = "tight"
seeds = [7, 8]

[[variant]]
name = "tight"
knob = "strain step -5e-7 and probes 0.01 a"
[variant.set.shear]
strain_step = -5e-7
[variant.set.probe.relax]
unbalanced_per_amplitude = 0.01

[[variant]]
name = "default"
knob = "defaults"

[[variant]]
name = "fast"
knob = "quality = fast"
[variant.set]
quality = "fast"
"#;
    std::fs::write(d.join("study.toml"), study).unwrap();
    let out = run_ok(d, &["tradeoff", "study.toml", "--jobs", "2"]);
    println!("{out}");
    let csv = std::fs::read_to_string(d.join("results/study/tradeoff.csv")).unwrap();
    // no field of this study holds a comma (the knobs' texts are plain)
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    // the three variants and the scatter row
    assert_eq!(rows.len(), 4, "{csv}");
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    // the reference compares with itself at zero error
    assert_eq!(rows[0][0], "tight");
    assert_eq!(
        rows[0][col("err_a1111_elastic")].parse::<f64>().unwrap(),
        0.0
    );
    for r in &rows {
        assert!(r[col("cost_s")].parse::<f64>().unwrap() > 0.0, "{r:?}");
    }
    // the scatter: mean and relative sd of the reference's A1111 over seed 7
    // (the reference's own row) and seed 8 (its run's report)
    let scatter = &rows[3];
    assert_eq!(scatter[0], "seed scatter");
    let seed8 = json(&d.join("results/study/variants/study-00-seed8/report.json"));
    let a8 = seed8["states"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["target_gamma_over_delta0"] == 0.05)
        .unwrap()["moduli"]["A1111"]["used"]
        .as_f64()
        .unwrap();
    let a7: f64 = rows[0][col("a1111_used_pa")].parse().unwrap();
    let (mean, sd) = mean_sd(&[a7, a8]);
    let got = |c: &str| scatter[col(c)].parse::<f64>().unwrap();
    assert!(
        (got("a1111_used_pa") / mean - 1.0).abs() < 1e-12,
        "{scatter:?}"
    );
    assert!(
        (got("err_a1111_used") - sd / mean).abs() < 1e-12,
        "{scatter:?}"
    );
    assert!(a7 != a8, "two packings gave the same modulus");
    let md = std::fs::read_to_string(d.join("results/study/tradeoff.md")).unwrap();
    assert!(md.contains("| seed scatter |"), "{md}");
    // the work (iterations x particles) falls from tight to default to fast
    let work: Vec<f64> = rows
        .iter()
        .map(|r| r[col("work_gpi")].parse().unwrap())
        .collect();
    assert!(work[0] > work[1] && work[1] > work[2], "{work:?}");
    // the scatter's work is its two seeds' runs
    assert!(work[3] > work[0], "{work:?}");
    // the split by stage adds up, and the variants share the preparation
    for r in &rows[..3] {
        let part = |c: &str| r[col(c)].parse::<f64>().unwrap();
        let sum = part("work_prepare_gpi") + part("work_shear_gpi") + part("work_probe_gpi");
        assert!((sum - part("work_gpi")).abs() <= 1e-9 * sum, "{r:?}");
        assert_eq!(r[col("work_prepare_gpi")], rows[0][col("work_prepare_gpi")]);
    }
    for f in [
        "tradeoff.md",
        "pareto.svg",
        "pareto.png",
        "pareto_onset.svg",
    ] {
        assert!(d.join("results/study").join(f).is_file(), "missing {f}");
    }
    assert!(out.contains("| tight |"), "{out}");

    // gc with the study keeps every variant's objects; with one of its
    // pipelines alone it would remove the other variants'
    let before = run_ok(d, &["store", "verify"]);
    let gc = run_ok(d, &["store", "gc", "study.toml"]);
    assert!(gc.contains("entries_removed: 0"), "{gc}");
    assert_eq!(run_ok(d, &["store", "verify"]), before);

    // a bad study is refused, naming the file and the key: a reference
    // that is no variant, a scatter of fewer than two seeds
    for (from, to, key) in [
        ("reference = \"tight\"", "reference = \"nope\"", "reference"),
        ("seeds = [7, 8]", "seeds = [7]", "scatter.seeds"),
    ] {
        std::fs::write(d.join("bad.toml"), study.replace(from, to)).unwrap();
        let o = shearband(d, &["tradeoff", "bad.toml"]);
        assert!(!o.status.success());
        assert!(
            text(&o).contains("bad.toml") && text(&o).contains(key),
            "{}",
            text(&o)
        );
    }
}

/// A tiny pipeline that only shears (no probes), cut at `snapshots`, with
/// stretches of at most `segment`, up to `until`.
fn shear_only(snapshots: &str, segment: f64, until: f64) -> String {
    let base: String = TINY
        .lines()
        .filter(|l| !l.starts_with("snapshots") && !l.starts_with("until"))
        .collect::<Vec<_>>()
        .join("\n")
        .replace(
            "[states]",
            &format!("[states]\nsnapshots = {snapshots}\nsegment = {segment}\nuntil = {until}"),
        );
    format!("{base}\ndirections = []\n")
}

/// The state at the end of the stored stretch `name` of the last run, as
/// the codec's bytes.
fn stretch_end_state(dir: &Path, name: &str) -> Vec<u8> {
    use shearband::stages::shear::ShearSegment;
    let run: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("results/tiny/run.json")).unwrap()).unwrap();
    let id = run["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["name"] == name)
        .unwrap_or_else(|| panic!("no task {name}"))["id"]
        .as_str()
        .unwrap()
        .to_string();
    let store = shearband::store::Store::open(&dir.join(".shearband")).unwrap();
    let segment: ShearSegment = store
        .get(id.parse().unwrap())
        .unwrap()
        .found()
        .expect("the stretch is stored")
        .0;
    shearband::store::codec::encode(&segment.state).unwrap()
}

/// A state does not depend on how the shear is cut into stored stretches:
/// snapshots [0.05, 0.1] or [0.05, 0.075, 0.1], a shorter segment, and the
/// shear extended past 0.1 by a second run on the same store, all give the
/// state at 0.1 bit for bit.
#[test]
fn states_do_not_depend_on_how_the_shear_is_cut() {
    let state_at = |pipeline: &str, reruns: &[&str]| {
        let (dir, _) = setup(pipeline);
        let d = dir.path();
        run_ok(d, &["run", "p.toml", "--jobs", "2"]);
        for extended in reruns {
            std::fs::write(d.join("p.toml"), extended).unwrap();
            run_ok(d, &["run", "p.toml", "--jobs", "2"]);
        }
        stretch_end_state(d, "shear@0.100")
    };
    let plain = state_at(&shear_only("[0.0, 0.05, 0.1]", 0.5, 0.1), &[]);
    let cases = [
        (
            "a snapshot added",
            shear_only("[0.0, 0.05, 0.075, 0.1]", 0.5, 0.1),
            vec![],
        ),
        (
            "another segment",
            shear_only("[0.0, 0.05, 0.1]", 0.03, 0.1),
            vec![],
        ),
        (
            "until extended",
            shear_only("[0.0, 0.05]", 0.5, 0.07),
            vec![shear_only("[0.0, 0.05, 0.1]", 0.5, 0.12)],
        ),
    ];
    for (what, first, reruns) in cases {
        let reruns: Vec<&str> = reruns.iter().map(String::as_str).collect();
        let other = state_at(&first, &reruns);
        assert!(other == plain, "{what}: the state at 0.1 differs");
    }
}

/// tiny.toml as an ensemble of `seeds`, its tensors read at 5e-5 (the tiny
/// sweeps have few plateaus).
fn tiny_ensemble(seeds: &str) -> String {
    // sheared past gamma/Delta0 = 0.3, where qT's flatness is read
    let text = TINY
        .replace("seed = 7", &format!("seeds = {seeds}"))
        .replace("until = 0.1", "until = 0.4");
    format!("{text}\n[analysis]\nplateau_used = \"at_reference\"\n")
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(
        &std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
    )
    .unwrap()
}

/// Mean and sample standard deviation.
fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    (
        m,
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt(),
    )
}

/// A seed ensemble: each seed's chain runs on one store, a seed added later
/// reuses the others' objects, and ensemble.json's statistics are those of
/// the seeds' own reports (and match its schema).
#[test]
fn a_seed_ensemble_aggregates_its_seeds_and_reuses_them() {
    // first one seed under the same name: its single-run results must not
    // stay beside the ensemble's
    let (dir, _) = setup(TINY);
    let d = dir.path();
    run_ok(d, &["run", "p.toml", "--jobs", "2"]);
    assert!(d.join("results/tiny/report.json").is_file());
    std::fs::write(d.join("p.toml"), tiny_ensemble("[7, 8]")).unwrap();
    let out = run_ok(d, &["run", "p.toml", "--jobs", "2"]);
    assert!(
        out.contains("what an earlier run of another shape left"),
        "{out}"
    );
    for stale in [
        "report.json",
        "prepared.json",
        "trajectory.csv",
        "run.json",
        "logs",
    ] {
        assert!(!d.join("results/tiny").join(stale).exists(), "{stale} left");
    }
    std::fs::write(d.join("p.toml"), tiny_ensemble("[7, 8, 9]")).unwrap();
    let out = run_ok(d, &["run", "p.toml", "--jobs", "2"]);
    assert!(out.contains("ensemble tiny: seeds [7, 8, 9]"), "{out}");
    let seed_dir = |s: u64| d.join(format!("results/tiny/seeds/tiny-seed{s}"));
    let computed = |s: u64| {
        json(&seed_dir(s).join("run.json"))["tasks"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|t| t["computed"].as_bool().unwrap())
            .count()
    };
    assert_eq!(computed(7), 0, "seed 7 was recomputed");
    assert_eq!(computed(8), 0, "seed 8 was recomputed");
    assert!(computed(9) > 0);
    // seeds differ: their prepared states are distinct packings
    let phi = |s: u64| {
        json(&seed_dir(s).join("prepared.json"))["phi"]
            .as_f64()
            .unwrap()
    };
    assert!(phi(7) != phi(8) && phi(8) != phi(9));

    let ens = json(&d.join("results/tiny/ensemble.json"));
    let schema: serde_json::Value =
        serde_json::from_str(include_str!("../data-schema/ensemble.schema.json")).unwrap();
    let validator = jsonschema::validator_for(&schema).unwrap();
    let errors: Vec<String> = validator.iter_errors(&ens).map(|e| e.to_string()).collect();
    assert!(errors.is_empty(), "ensemble.json: {errors:?}");
    assert_eq!(ens["seeds"], serde_json::json!([7, 8, 9]));
    let reports: Vec<serde_json::Value> = [7, 8, 9]
        .map(|s| json(&seed_dir(s).join("report.json")))
        .to_vec();
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1e-300);
    let states = ens["states"].as_array().unwrap();
    assert_eq!(states.len(), 3);
    let mut checked_moduli = 0;
    for (k, st) in states.iter().enumerate() {
        let q: Vec<f64> = reports
            .iter()
            .map(|r| r["states"][k]["q_over_p0"].as_f64().unwrap())
            .collect();
        let (m, sd) = mean_sd(&q);
        assert_eq!(st["q_over_p0"]["n"], 3);
        assert!(
            close(st["q_over_p0"]["mean"].as_f64().unwrap(), m),
            "state {k}"
        );
        assert!(
            close(st["q_over_p0"]["sd"].as_f64().unwrap(), sd),
            "state {k}"
        );
        assert!(close(
            st["q_over_p0"]["sem"].as_f64().unwrap(),
            sd / 3f64.sqrt()
        ));
        for c in ["A1111", "A3333", "A1212"] {
            let v: Vec<f64> = reports
                .iter()
                .filter_map(|r| r["states"][k]["moduli"][c]["used"].as_f64())
                .collect();
            if v.len() == 3 {
                let (m, sd) = mean_sd(&v);
                assert!(
                    close(st["moduli"][c]["mean"].as_f64().unwrap(), m),
                    "{c}@{k}"
                );
                assert!(
                    close(st["moduli"][c]["sd"].as_f64().unwrap(), sd),
                    "{c}@{k}"
                );
                checked_moduli += 1;
            }
        }
    }
    assert!(checked_moduli > 0, "no modulus was read at every seed");
    let z: Vec<f64> = [7, 8, 9]
        .map(|s| {
            json(&seed_dir(s).join("prepared.json"))["z_no_rattlers"]
                .as_f64()
                .unwrap()
        })
        .to_vec();
    assert!(close(
        ens["z_no_rattlers"]["mean"].as_f64().unwrap(),
        mean_sd(&z).0
    ));
    // the paper's checks: recomputed here from each seed's own files
    for (k, s) in [7u64, 8, 9].iter().enumerate() {
        let seed = &ens["per_seed"][k];
        let checks = &seed["checks"];
        let end = if seed["peak_reached"].as_bool().unwrap() {
            seed["peak_gamma_over_delta0"].as_f64().unwrap()
        } else {
            f64::INFINITY
        };
        let csv = std::fs::read_to_string(seed_dir(*s).join("trajectory.csv")).unwrap();
        let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
        let (g, qt) = (col("gamma_over_delta0"), col("qt_over_p0"));
        let window: Vec<f64> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').collect::<Vec<_>>())
            .filter(|f| {
                let x: f64 = f[g].parse().unwrap();
                (0.3..=end).contains(&x)
            })
            .map(|f| f[qt].parse().unwrap())
            .collect();
        assert!(window.len() >= 2, "seed {s}: no rows past 0.3");
        let (lo, hi) = window
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        let mean = window.iter().sum::<f64>() / window.len() as f64;
        // trajectory.csv holds qT/p0 to 6 decimals
        let range = checks["qt_to_peak"]["qt_relative_range"].as_f64().unwrap();
        assert!(
            (range - (hi - lo) / mean).abs() < 2e-5,
            "seed {s}: {checks}, {} from trajectory.csv",
            (hi - lo) / mean
        );
        // D at every state, and over the sheared snapshots (0.05 and 0.1)
        let d: Vec<(f64, f64, f64)> = reports[k]["states"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(|st| {
                Some((
                    st["target_gamma_over_delta0"].as_f64()?,
                    st["gamma_over_delta0"].as_f64()?,
                    st["discriminant_over_gs4"].as_f64()?,
                ))
            })
            .collect();
        let sheared: Vec<&(f64, f64, f64)> =
            d.iter().filter(|x| x.0 == 0.05 || x.0 == 0.1).collect();
        if sheared.len() >= 2 {
            let rising = sheared.windows(2).all(|w| w[1].2 > w[0].2);
            assert_eq!(checks["discriminant_monotonic"].as_bool(), Some(rising));
            assert_eq!(
                checks["discriminant_falls"].as_array().unwrap().is_empty(),
                rising
            );
        }
        if let Some(zero) = checks["discriminant_zero"].as_f64() {
            assert!(
                d.windows(2)
                    .any(|w| w[0].2 <= 0.0 && w[1].2 > 0.0 && (w[0].1..=w[1].1).contains(&zero)),
                "seed {s}: D = 0 at {zero} is not between a sign change: {d:?}"
            );
        }
    }
    let ranges: Vec<f64> = (0..3)
        .map(|k| {
            ens["per_seed"][k]["checks"]["qt_to_peak"]["qt_relative_range"]
                .as_f64()
                .unwrap()
        })
        .collect();
    assert!(close(
        ens["qt_to_peak"]["qt_relative_range"]["mean"]
            .as_f64()
            .unwrap(),
        mean_sd(&ranges).0
    ));
    for f in [
        "figure2.svg",
        "figure2.png",
        "figure3.svg",
        "figure3.png",
        "figure4.svg",
        "figure4.png",
    ] {
        assert!(d.join("results/tiny").join(f).is_file(), "missing {f}");
    }
    // explain names a seed
    let e = run_ok(d, &["explain", "p.toml", "A1111@0.1", "--seed", "8"]);
    assert!(e.contains("tiny-seed8"), "{e}");
    let o = shearband(d, &["explain", "p.toml", "A1111@0.1"]);
    assert!(
        !o.status.success() && text(&o).contains("--seed"),
        "{}",
        text(&o)
    );
    let o = shearband(d, &["explain", "p.toml", "A1111@0.1", "--seed", "4"]);
    assert!(
        !o.status.success() && text(&o).contains("no seed 4"),
        "{}",
        text(&o)
    );
    // bad seed lists are refused, naming the key
    for (bad, why) in [
        (tiny_ensemble("[7, 7]"), "distinct"),
        (tiny_ensemble("[]"), "distinct"),
        (tiny_ensemble("[-1]"), "integers >= 0"),
        (
            tiny_ensemble("[7]").replace("[prepare]", "[prepare]\nseed = 3"),
            "not both",
        ),
    ] {
        std::fs::write(d.join("bad.toml"), bad).unwrap();
        let o = shearband(d, &["run", "bad.toml"]);
        let t = text(&o);
        assert!(!o.status.success(), "{t}");
        assert!(
            t.contains("bad.toml") && t.contains("prepare.seeds") && t.contains(why),
            "{t}"
        );
    }
}

/// `shearband task`, the worker of every executor: one task, by name or by
/// key, from the inputs in the store; an input the store lacks is an error
/// that names it (and nothing is stored); a stored task is reused; a name
/// not in the plan is an error.
#[test]
fn one_task_at_a_time_from_stored_inputs() {
    let (dir, _) = setup(TINY);
    let d = dir.path();
    let o = common::cli::command(d, &["task", "p.toml", "shear@0.050"])
        .env("SHEARBAND_INPUT_WAIT_S", "1")
        .output()
        .unwrap();
    let t = text(&o);
    assert!(!o.status.success(), "{t}");
    assert!(t.contains("needs prepare") && t.contains("lacks"), "{t}");
    assert!(
        objects(&d.join(".shearband")).is_empty(),
        "a failed task stored something"
    );

    assert!(run_ok(d, &["task", "p.toml", "prepare"]).contains("computed prepare"));
    let plan = run_ok(d, &["plan", "p.toml", "--format", "json"]);
    let plan: serde_json::Value = serde_json::from_str(&plan).unwrap();
    let shear = plan["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["name"] == "shear@0.050")
        .unwrap();
    let key = shear["key"].as_str().unwrap();
    assert!(run_ok(d, &["task", "p.toml", &key[..12]]).contains("computed shear@0.050"));
    assert!(run_ok(d, &["task", "p.toml", "shear@0.050"]).contains("reused shear@0.050"));
    let o = shearband(d, &["task", "p.toml", "shear@0.075"]);
    assert!(!o.status.success() && text(&o).contains("no task \"shear@0.075\""));
}

/// The contact network's linear response as a user asks for it: beside the
/// probes (`analysis.linear`), one task per state, the report giving both
/// branches beside the plateaus, valid against its schema; then feeding
/// the acoustic tensor (`analysis.tensor`), which recomputes only the
/// evaluation; `explain` showing how it was solved; and alone, without a
/// single probe.
#[test]
fn the_linear_response_runs_beside_the_probes_and_alone() {
    let with_linear = format!("{TINY}\n[analysis]\nlinear = [\"elastic\", \"sliding\"]\n");
    let (dir, _) = setup(&with_linear);
    let d = dir.path();
    run_ok(d, &["run", "p.toml", "--jobs", "2"]);
    let computed = computed_tasks(d);
    for g in ["0.000", "0.050", "0.100"] {
        assert!(computed.contains(&format!("linear@{g}")), "{computed:?}");
    }
    let report_path = d.join("results/tiny/report.json");
    schema::assert_matches(
        &report_path,
        include_str!("../data-schema/report.schema.json"),
    );
    schema::assert_matches(
        &d.join("results/tiny/run.json"),
        include_str!("../data-schema/run.schema.json"),
    );
    let report = json(&report_path);
    let mut compared = 0;
    for state in report["states"].as_array().unwrap() {
        for c in ["A1111", "A2222", "A3333", "A1212", "A1313"] {
            let m = &state["moduli"][c];
            assert!(m["linear_sliding"].as_f64().unwrap() > 0.0, "{c}: {m}");
            let linear = m["linear_elastic"].as_f64().unwrap();
            // where the finder found an elastic plateau: the same modulus
            // (a factor 2 or a sign would show; a tiny packing's probes
            // differ by the rescale's path, docs/linear-response.md)
            if let Some(plateau) = m["elastic"].as_f64() {
                assert!(
                    (linear / plateau - 1.0).abs() < 0.1,
                    "{c}: {linear} against {plateau}"
                );
                compared += 1;
            }
        }
    }
    assert!(compared >= 5, "only {compared} elastic plateaus to compare");
    let sources: Vec<&str> = report["onset_by_tensor"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o["tensor"].as_str().unwrap())
        .collect();
    assert_eq!(sources, ["probes", "elastic", "sliding"]);

    // the elastic branch feeds the acoustic tensor: only the evaluation
    std::fs::write(
        d.join("p.toml"),
        with_linear.replace("[analysis]\n", "[analysis]\ntensor = \"elastic\"\n"),
    )
    .unwrap();
    run_ok(d, &["run", "p.toml"]);
    assert_eq!(computed_tasks(d), ["evaluate"]);
    let report = json(&report_path);
    assert_eq!(report["tensor"], "elastic");
    let m = &report["states"][1]["moduli"]["A1212"];
    assert_eq!(m["used"], m["linear_elastic"]);
    let why = run_ok(d, &["explain", "p.toml", "A1212@0.05"]);
    assert!(
        why.contains("linear response of the contact network"),
        "{why}"
    );
    assert!(
        why.contains("elastic branch") && why.contains("<- used"),
        "{why}"
    );
    assert!(why.contains("residual") && why.contains("GMRES"), "{why}");
    assert!(why.contains("reference@0.050"), "{why}");

    // alone: no probe at all, the sliding branch feeds the tensor
    let alone = format!(
        "{}\ndirections = []\n[analysis]\ntensor = \"sliding\"\n",
        TINY.replace("name = \"tiny\"", "name = \"alone\"")
    );
    std::fs::write(d.join("alone.toml"), alone).unwrap();
    let out = run_ok(d, &["run", "alone.toml"]);
    assert!(out.contains("onset of localization"), "{out}");
    let report = json(&d.join("results/alone/report.json"));
    schema::assert_matches(
        &d.join("results/alone/report.json"),
        include_str!("../data-schema/report.schema.json"),
    );
    let m = &report["states"][2]["moduli"]["A1111"];
    assert!(m["elastic"].is_null(), "{m}");
    assert_eq!(m["used"], m["linear_sliding"]);
    assert!(m["used"].as_f64().unwrap() > 1e7, "{m}");
    let run: serde_json::Value = json(&d.join("results/alone/run.json"));
    assert!(
        run["tasks"]
            .as_array()
            .unwrap()
            .iter()
            .all(|t| t["kind"] != "probe"),
        "a probe ran"
    );
}
