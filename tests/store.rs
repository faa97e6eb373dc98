//! The checkpoint store and its codec: exact round trips (NaN bits included),
//! canonical bytes and keys, corruption reported and never returned as a
//! value, crash leftovers found by `verify` and removed by `gc`, concurrent
//! writers of one task (threads and processes), and the manifest schema.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::{self, File, OpenOptions};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Barrier;
use std::time::{Duration, SystemTime};

use proptest::prelude::*;
use serde::{Deserialize, Serialize};
use shearband::store::codec::{self, CodecError, HEADER_LEN, MAGIC};
use shearband::store::{
    FORMAT_VERSION, Lookup, Manifest, ObjectId, Status, Store, StoreError, Validate, VerifyReport,
};
use tempfile::TempDir;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Contact {
    pair: (u32, u32),
    force: [f64; 3],
    sliding: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Snapshot {
    label: String,
    positions: Vec<f64>,
    contacts: Vec<Contact>,
    stages: BTreeMap<String, Vec<u64>>,
    pressure: Option<f64>,
    special: Vec<f64>,
}

#[derive(Debug, Clone, Serialize)]
struct Params {
    n: usize,
    pressure: f64,
    friction: f64,
    seed: u64,
    options: BTreeMap<String, f64>,
}

fn params() -> Params {
    Params {
        n: 1000,
        pressure: 2e5,
        friction: 0.5,
        seed: 7,
        options: [("damping".to_owned(), 0.1), ("dt_factor".to_owned(), 0.2)].into(),
    }
}

fn snapshot(seed: u64) -> Snapshot {
    Snapshot {
        label: format!("packing {seed}"),
        positions: (0..300)
            .map(|i| (i as f64 + seed as f64) * 1.1e-4)
            .collect(),
        contacts: (0..20)
            .map(|i| Contact {
                pair: (i, i + 1),
                force: [i as f64, -0.5, 1e-300],
                sliding: i % 3 == 0,
            })
            .collect(),
        stages: [
            ("compress".to_owned(), vec![1, 2, 3]),
            ("shear".to_owned(), vec![u64::MAX]),
        ]
        .into(),
        pressure: Some(2e5),
        special: vec![
            f64::NAN,
            -f64::NAN,
            f64::from_bits(0x7ff8_0000_dead_beef), // quiet NaN with a payload
            f64::from_bits(0x7ff0_0000_0000_0001), // signalling NaN
            -0.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::from_bits(1), // smallest subnormal
        ],
    }
}

impl Validate for Snapshot {
    fn validate(&self) -> Result<(), String> {
        Ok(())
    }
}

/// Bitwise equality: `==` on f64 would call NaN unequal and -0.0 equal to 0.0.
fn same_bits(a: &Snapshot, b: &Snapshot) -> bool {
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let contacts = |s: &Snapshot| {
        s.contacts
            .iter()
            .map(|c| (c.pair, c.force.map(f64::to_bits), c.sliding))
            .collect::<Vec<_>>()
    };
    a.label == b.label
        && bits(&a.positions) == bits(&b.positions)
        && contacts(a) == contacts(b)
        && a.stages == b.stages
        && a.pressure.map(f64::to_bits) == b.pressure.map(f64::to_bits)
        && bits(&a.special) == bits(&b.special)
}

fn fresh() -> (TempDir, Store) {
    let dir = TempDir::new().unwrap();
    let store = Store::open(&dir.path().join("store")).unwrap();
    (dir, store)
}

fn manifest(kind: &str, seed: u64) -> Manifest {
    let mut p = params();
    p.seed = seed;
    Manifest::new(kind, &p, &[], 1).unwrap()
}

fn put_snapshot(store: &Store, kind: &str, seed: u64) -> Manifest {
    store.put(manifest(kind, seed), &snapshot(seed)).unwrap()
}

fn get_snapshot(store: &Store, id: ObjectId) -> Lookup<Snapshot> {
    store.get::<Snapshot>(id).unwrap()
}

fn make_old(path: &Path) {
    let two_hours_ago = SystemTime::now() - Duration::from_secs(7200);
    let f = OpenOptions::new().write(true).open(path).unwrap();
    f.set_modified(two_hours_ago).unwrap();
}

fn rewrite(path: &Path, edit: impl FnOnce(&mut Vec<u8>)) {
    let mut bytes = fs::read(path).unwrap();
    edit(&mut bytes);
    fs::write(path, bytes).unwrap();
}

#[test]
fn round_trip_preserves_values_and_nan_bits() {
    let (_dir, store) = fresh();
    let written = put_snapshot(&store, "prepare", 1);
    let id = written.id;
    let object = fs::read(store.object_path(id)).unwrap();
    assert_eq!(written.object_bytes, object.len() as u64);
    assert_eq!(
        written.object_blake3,
        blake3::hash(&object).to_hex().as_str()
    );
    assert_eq!(written.format_version, FORMAT_VERSION);
    assert!(store.contains(id));
    assert_eq!(store.manifest(id).unwrap().as_ref(), Some(&written));

    let (value, read_manifest) = get_snapshot(&store, id).found().expect("found");
    assert!(same_bits(&value, &snapshot(1)));
    assert_eq!(read_manifest, written);
    assert!(store.verify().unwrap().is_clean());
}

#[test]
fn same_value_gives_same_bytes_and_same_id() {
    assert_eq!(
        codec::encode(&snapshot(3)).unwrap(),
        codec::encode(&snapshot(3)).unwrap()
    );
    let a = ObjectId::for_task("prepare", &params(), &[], 1);
    let b = ObjectId::for_task("prepare", &params(), &[], 1);
    assert_eq!(a, b);
    // Two stores, two puts: identical object files.
    let (_d1, s1) = fresh();
    let (_d2, s2) = fresh();
    let m1 = put_snapshot(&s1, "prepare", 3);
    let m2 = put_snapshot(&s2, "prepare", 3);
    assert_eq!(m1.id, m2.id);
    assert_eq!(
        fs::read(s1.object_path(m1.id)).unwrap(),
        fs::read(s2.object_path(m2.id)).unwrap()
    );
    // The id does not depend on the BTreeMap's insertion order.
    let mut reordered = params();
    reordered.options = [("dt_factor".to_owned(), 0.2), ("damping".to_owned(), 0.1)].into();
    assert_eq!(ObjectId::for_task("prepare", &reordered, &[], 1), a);
}

#[test]
fn key_changes_with_kind_params_inputs_and_physics_version() {
    let x = ObjectId::for_task("x", &1u8, &[], 1);
    let y = ObjectId::for_task("y", &1u8, &[], 1);
    let key = |kind: &str, p: &Params, inputs: &[ObjectId], v: u32| {
        ObjectId::for_task(kind, p, inputs, v)
    };
    let base = params();
    let mut pressure = params();
    pressure.pressure = 2.000_000_1e5;
    let mut option = params();
    option.options.insert("damping".into(), 0.11);
    let mut extra_option = params();
    extra_option.options.insert("skin".into(), 0.3);
    let mut negative_zero = params();
    negative_zero.friction = -0.0;
    let mut zero = params();
    zero.friction = 0.0;

    let ids = [
        key("prepare", &base, &[], 1),
        key("shear", &base, &[], 1),
        key("prepare", &pressure, &[], 1),
        key("prepare", &option, &[], 1),
        key("prepare", &extra_option, &[], 1),
        key("prepare", &negative_zero, &[], 1),
        key("prepare", &zero, &[], 1),
        key("prepare", &base, &[x], 1),
        key("prepare", &base, &[x, y], 1),
        key("prepare", &base, &[y, x], 1),
        key("prepare", &base, &[], 2),
    ];
    let distinct: BTreeSet<_> = ids.iter().collect();
    assert_eq!(distinct.len(), ids.len(), "{ids:?}");
}

#[test]
fn damaged_objects_are_corrupt_never_values() {
    let (_dir, store) = fresh();
    type Damage = fn(&mut Vec<u8>);
    let damage: [(&str, Damage); 5] = [
        ("flipped payload byte", |b| {
            let i = b.len() / 2;
            b[i] ^= 0x01
        }),
        ("flipped header byte", |b| b[3] ^= 0x80),
        ("truncated by one byte", |b| {
            b.pop();
        }),
        ("truncated to the header", |b| b.truncate(HEADER_LEN)),
        ("one byte appended", |b| b.push(0)),
    ];
    for (seed, (what, edit)) in (10u64..).zip(damage) {
        let id = put_snapshot(&store, "prepare", seed).id;
        rewrite(&store.object_path(id), edit);
        match get_snapshot(&store, id) {
            Lookup::Corrupt { reason } => {
                assert!(reason.contains(&id.to_string()), "{what}: {reason}")
            }
            other => panic!("{what}: expected Corrupt, got {other:?}"),
        }
    }
    // Flipping a byte keeps the size, so `contains` (size only) still says
    // yes; truncation it catches.
    let report = store.verify().unwrap();
    assert_eq!(report.entries, 5);
    assert_eq!(report.valid, 0);
    assert_eq!(report.corrupt.len(), 5);

    // Object gone but manifest present.
    let id = put_snapshot(&store, "prepare", 20).id;
    fs::remove_file(store.object_path(id)).unwrap();
    assert!(!store.contains(id));
    assert!(
        matches!(get_snapshot(&store, id), Lookup::Corrupt { reason } if reason.contains("missing"))
    );

    // Manifest that is not JSON, and one that names another id.
    let id = put_snapshot(&store, "prepare", 21).id;
    rewrite(&store.manifest_path(id), |b| b.truncate(b.len() / 2));
    assert!(get_snapshot(&store, id).is_corrupt());
    assert!(matches!(
        store.manifest(id),
        Err(StoreError::BadManifest { .. })
    ));
    let a = put_snapshot(&store, "prepare", 22).id;
    let b = put_snapshot(&store, "prepare", 23).id;
    fs::copy(store.manifest_path(a), store.manifest_path(b)).unwrap();
    assert!(
        matches!(get_snapshot(&store, b), Lookup::Corrupt { reason } if reason.contains("names id"))
    );

    // Intact bytes, wrong type: a decode error is Corrupt too.
    let m = store.put(manifest("pair", 24), &(1u8, 2u8)).unwrap();
    assert!(store.get::<(u8, u8)>(m.id).unwrap().is_found());
    assert!(store.get::<u8>(m.id).unwrap().is_corrupt());
    assert!(store.get::<Snapshot>(m.id).unwrap().is_corrupt());
}

#[test]
fn discard_then_recompute() {
    let (_dir, store) = fresh();
    let id = put_snapshot(&store, "prepare", 30).id;
    rewrite(&store.object_path(id), |b| b.truncate(b.len() - 10));
    assert!(!store.contains(id));
    assert!(get_snapshot(&store, id).is_corrupt());
    store.discard(id).unwrap();
    assert!(!store.manifest_path(id).exists() && !store.object_path(id).exists());
    assert!(matches!(get_snapshot(&store, id), Lookup::Missing));
    store.discard(id).unwrap(); // absent: no error
    let again = put_snapshot(&store, "prepare", 30);
    assert_eq!(again.id, id);
    let (value, _) = get_snapshot(&store, id).found().unwrap();
    assert!(same_bits(&value, &snapshot(30)));
}

#[test]
fn put_overwrites_a_corrupt_entry_and_keeps_a_valid_one() {
    let (_dir, store) = fresh();
    let first = put_snapshot(&store, "prepare", 31);
    // A second put of a valid entry returns the first manifest unchanged.
    let mut later = manifest("prepare", 31);
    later.notes.push("second writer".into());
    assert_eq!(store.put(later, &snapshot(31)).unwrap(), first);
    // A damaged entry is replaced.
    rewrite(&store.object_path(first.id), |b| b[HEADER_LEN] ^= 0xff);
    let mut repaired = manifest("prepare", 31);
    repaired.notes.push("repair".into());
    let written = store.put(repaired, &snapshot(31)).unwrap();
    // The rewritten object has the original bytes, so the original manifest
    // describes it again and is kept: the store is consistent either way.
    assert_eq!(written, first);
    assert!(get_snapshot(&store, first.id).is_found());
    // A damaged manifest is replaced by the new one.
    rewrite(&store.manifest_path(first.id), |b| b.truncate(5));
    let mut repaired = manifest("prepare", 31);
    repaired.notes.push("repair".into());
    let written = store.put(repaired, &snapshot(31)).unwrap();
    assert_eq!(written.notes, ["repair"]);
    assert_eq!(store.manifest(first.id).unwrap(), Some(written));
    assert!(get_snapshot(&store, first.id).is_found());
}

#[test]
fn verify_and_gc_clean_up_after_a_crash() {
    let (_dir, store) = fresh();
    let with_log = |seed: u64, log: &str| {
        let mut m = manifest("shear", seed);
        m.log = Some(log.to_owned());
        fs::write(store.log_path(log), b"mcap").unwrap();
        store.put(m, &snapshot(seed)).unwrap()
    };
    let kept = put_snapshot(&store, "prepare", 40);
    let kept_shared = with_log(41, "shared.mcap");
    let dropped_shared = with_log(42, "shared.mcap");
    let dropped_own = with_log(43, "own.mcap");

    // A process killed between the object and manifest renames: object only.
    let orphan = Manifest::new("prepare", &"orphan", &[], 1).unwrap().id;
    store
        .write_atomic(
            &store.object_path(orphan),
            &codec::encode(&1u8).unwrap(),
            "object",
        )
        .unwrap();
    make_old(&store.object_path(orphan));
    // One killed while writing, long ago, and a writer that is running now.
    let stale_tmp = store.temp_path("object");
    fs::write(&stale_tmp, b"half an object").unwrap();
    make_old(&stale_tmp);
    let live_tmp = store.temp_path("object");
    fs::write(&live_tmp, b"being written").unwrap();
    // An orphan that may be a writer between its two renames right now.
    let young_orphan = ObjectId::for_task("young", &0u8, &[], 1);
    fs::create_dir_all(store.object_path(young_orphan).parent().unwrap()).unwrap();
    fs::write(store.object_path(young_orphan), b"x").unwrap();

    let report: VerifyReport = store.verify().unwrap();
    assert_eq!(report.entries, 4);
    assert_eq!(report.valid, 4);
    assert!(report.corrupt.is_empty());
    let orphans: BTreeSet<_> = report.orphans.iter().map(|o| o.id).collect();
    assert_eq!(orphans, [orphan, young_orphan].into());
    let temps: BTreeSet<_> = report.temp_files.iter().map(|t| t.path.clone()).collect();
    assert_eq!(temps, [stale_tmp.clone(), live_tmp.clone()].into());
    assert!(!report.is_clean());

    let keep: BTreeSet<_> = [kept.id, kept_shared.id].into();
    let gc = store.gc(&keep).unwrap();
    assert_eq!(gc.entries_kept, 2);
    assert_eq!(gc.entries_removed, 2);
    assert_eq!(gc.orphans_removed, 1);
    assert_eq!(gc.temp_removed, 1);
    assert_eq!(
        gc.logs_removed, 1,
        "own.mcap only: shared.mcap is still referenced"
    );
    let freed = dropped_shared.object_bytes + dropped_own.object_bytes + 4;
    assert!(gc.bytes_freed > freed, "{gc:?}");

    assert!(get_snapshot(&store, kept.id).is_found());
    assert!(get_snapshot(&store, kept_shared.id).is_found());
    assert!(matches!(
        get_snapshot(&store, dropped_shared.id),
        Lookup::Missing
    ));
    assert!(matches!(
        get_snapshot(&store, dropped_own.id),
        Lookup::Missing
    ));
    assert!(store.log_path("shared.mcap").exists());
    assert!(!store.log_path("own.mcap").exists());
    assert!(!store.object_path(orphan).exists() && !stale_tmp.exists());
    assert!(store.object_path(young_orphan).exists() && live_tmp.exists());

    let after = store.verify().unwrap();
    assert_eq!((after.entries, after.valid), (2, 2));
    assert_eq!(after.orphans.len(), 1);
    assert_eq!(after.temp_files.len(), 1);

    // With no minimum age everything not kept goes.
    let all = store.gc_older_than(&keep, Duration::ZERO).unwrap();
    assert_eq!((all.orphans_removed, all.temp_removed), (1, 1));
    assert!(store.verify().unwrap().is_clean());
}

#[test]
fn concurrent_threads_putting_one_task_all_succeed() {
    let (_dir, store) = fresh();
    let threads = 8;
    let barrier = Barrier::new(threads);
    let written: Vec<Manifest> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let (store, barrier) = (&store, &barrier);
                s.spawn(move || {
                    let mut m = manifest("prepare", 50);
                    m.notes.push(format!("thread {t}"));
                    barrier.wait();
                    store.put(m, &snapshot(50)).unwrap()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let id = written[0].id;
    assert!(written.iter().all(|m| m.id == id
        && m.object_blake3 == written[0].object_blake3
        && m.object_bytes == written[0].object_bytes));
    let (value, on_disk) = get_snapshot(&store, id).found().unwrap();
    assert!(same_bits(&value, &snapshot(50)));
    assert!(written.contains(&on_disk));
    let report = store.verify().unwrap();
    assert!(report.is_clean(), "{report:?}");
    assert_eq!(report.valid, 1);
}

const CHILD_ENV: &str = "SHEARBAND_STORE_TEST_CHILD";
const CHILD_TASKS: u64 = 40;

/// Does nothing in a normal run; in a child started by
/// `concurrent_processes_putting_the_same_tasks`, puts the shared tasks.
#[test]
fn child_process_put() {
    let Some(root) = std::env::var_os(CHILD_ENV) else {
        return;
    };
    let store = Store::open(Path::new(&root)).unwrap();
    for seed in 0..CHILD_TASKS {
        let m = store
            .put(manifest("prepare", seed), &snapshot(seed))
            .unwrap();
        assert!(store.contains(m.id));
    }
}

#[test]
fn concurrent_processes_putting_the_same_tasks() {
    let (_dir, store) = fresh();
    let exe = std::env::current_exe().unwrap();
    let children: Vec<_> = (0..3)
        .map(|_| {
            Command::new(&exe)
                .args([
                    "--exact",
                    "child_process_put",
                    "--test-threads=1",
                    "--quiet",
                ])
                .env(CHILD_ENV, store.root())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for child in children {
        let out = child.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "child failed: {:?}\n{}{}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let report = store.verify().unwrap();
    assert!(report.is_clean(), "{report:?}");
    assert_eq!(report.valid, CHILD_TASKS as usize);
    for seed in 0..CHILD_TASKS {
        let id = manifest("prepare", seed).id;
        let (value, _) = get_snapshot(&store, id).found().unwrap();
        assert!(same_bits(&value, &snapshot(seed)));
    }
}

#[test]
fn open_on_a_file_names_it() {
    let dir = TempDir::new().unwrap();
    let file = dir.path().join("not-a-store");
    File::create(&file).unwrap();
    let err = Store::open(&file).unwrap_err();
    assert!(matches!(err, StoreError::NotADirectory { ref path } if path == &file));
    assert!(
        err.to_string().contains(&file.display().to_string()),
        "{err}"
    );

    // A subdirectory that is a file.
    let root = dir.path().join("store");
    fs::create_dir(&root).unwrap();
    File::create(root.join("objects")).unwrap();
    let err = Store::open(&root).unwrap_err().to_string();
    assert!(
        err.contains(&root.join("objects").display().to_string()),
        "{err}"
    );

    // Opening twice is fine; the layout exists.
    let ok = dir.path().join("ok");
    Store::open(&ok).unwrap();
    Store::open(&ok).unwrap();
    for sub in ["objects", "manifests", "logs", "tmp"] {
        assert!(ok.join(sub).is_dir());
    }
}

#[test]
fn resolve_root_prefers_the_cli_path() {
    let cli = Path::new("/some/where");
    assert_eq!(Store::resolve_root(Some(cli)), cli);
    let default = Store::resolve_root(None);
    match std::env::var_os("SHEARBAND_STORE").filter(|v| !v.is_empty()) {
        Some(env) => assert_eq!(default, Path::new(&env)),
        None => assert!(default.is_absolute() && default.ends_with(".shearband")),
    }
}

#[test]
fn put_refuses_a_manifest_that_would_break_the_schema() {
    let (_dir, store) = fresh();
    for bad in ["../escape.mcap", "sub/dir.mcap", "log.txt"] {
        let mut m = manifest("prepare", 60);
        m.log = Some(bad.into());
        let err = store.put(m, &1u8).unwrap_err();
        assert!(
            matches!(err, StoreError::InvalidManifest { .. }),
            "{bad}: {err}"
        );
    }
    let mut m = manifest("prepare", 60);
    m.wall_time_s = f64::NAN;
    assert!(store.put(m, &1u8).is_err());
    assert!(store.verify().unwrap().is_clean());
}

#[test]
fn codec_rejects_bad_frames() {
    let good = codec::encode(&snapshot(70)).unwrap();
    assert!(codec::decode::<Snapshot>(&good).is_ok());

    let mut magic = good.clone();
    magic[..8].copy_from_slice(b"NOTSHRBD");
    assert!(matches!(
        codec::decode::<Snapshot>(&magic),
        Err(CodecError::BadMagic { found }) if &found == b"NOTSHRBD"
    ));

    let mut future = good.clone();
    future[8..12].copy_from_slice(&2u32.to_le_bytes());
    let err = codec::decode::<Snapshot>(&future).unwrap_err();
    assert_eq!(
        err,
        CodecError::UnsupportedVersion {
            found: 2,
            supported: FORMAT_VERSION
        }
    );
    let msg = err.to_string();
    assert!(
        msg.contains("version 2") && msg.contains("version 1"),
        "{msg}"
    );

    let mut trailing = good.clone();
    trailing.extend_from_slice(&[0, 0, 0]);
    assert!(matches!(
        codec::decode::<Snapshot>(&trailing),
        Err(CodecError::TrailingBytes { extra: 3, .. })
    ));

    let truncated = &good[..good.len() - 1];
    assert!(matches!(
        codec::decode::<Snapshot>(truncated),
        Err(CodecError::Truncated { .. })
    ));
    assert!(matches!(
        codec::decode::<Snapshot>(&MAGIC),
        Err(CodecError::ShortHeader { len: 8 })
    ));
}

fn schema() -> serde_json::Value {
    serde_json::from_str(include_str!("../data-schema/manifest.schema.json")).unwrap()
}

#[test]
fn written_manifests_validate_against_the_schema() {
    let (_dir, store) = fresh();
    let validator = jsonschema::validator_for(&schema()).expect("schema compiles");

    let plain = put_snapshot(&store, "prepare", 80);
    let mut full = Manifest::new("shear", &params(), &[plain.id], 1).unwrap();
    full.log = Some("shear-run.mcap".into());
    full.host = Some("node-7".into());
    full.git = Some("0123abc-dirty".into());
    full.status = Status::NotConverged;
    full.notes = vec!["servo did not settle".into()];
    full.wall_time_s = 12.5;
    full.threads = 4;
    let full = store.put(full, &snapshot(81)).unwrap();

    for id in [plain.id, full.id] {
        let text = fs::read_to_string(store.manifest_path(id)).unwrap();
        let json: serde_json::Value = serde_json::from_str(&text).unwrap();
        let errors: Vec<String> = validator
            .iter_errors(&json)
            .map(|e| e.to_string())
            .collect();
        assert!(errors.is_empty(), "{id}: {errors:?}\n{text}");
        assert_eq!(
            json["status"],
            if id == full.id { "not_converged" } else { "ok" }
        );
    }

    // The schema is strict: an unknown field or a bad id fails.
    let mut json = serde_json::to_value(&full).unwrap();
    json["extra"] = 1.into();
    assert!(!validator.is_valid(&json));
    let mut json = serde_json::to_value(&full).unwrap();
    json["id"] = "ABC".into();
    assert!(!validator.is_valid(&json));
}

#[test]
fn schema_lists_exactly_the_manifest_fields() {
    let schema = schema();
    let required: BTreeSet<&str> = schema["required"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    let properties: BTreeSet<&str> = schema["properties"]
        .as_object()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    let manifest = serde_json::to_value(manifest("prepare", 0)).unwrap();
    let fields: BTreeSet<&str> = manifest
        .as_object()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    assert_eq!(required, fields);
    assert_eq!(properties, fields);
    assert_eq!(
        schema["properties"]["format_version"]["const"],
        FORMAT_VERSION
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Any bit pattern, any map: decode(encode(x)) is x, bit for bit.
    #[test]
    fn codec_round_trips_arbitrary_bits(
        bits in proptest::collection::vec(any::<u64>(), 0..64),
        map in proptest::collection::btree_map(".{0,8}", any::<i64>(), 0..8),
    ) {
        let floats: Vec<f64> = bits.iter().map(|&b| f64::from_bits(b)).collect();
        let value = (floats, map.clone());
        let bytes = codec::encode(&value).unwrap();
        let (back, back_map): (Vec<f64>, BTreeMap<String, i64>) = codec::decode(&bytes).unwrap();
        let back_bits: Vec<u64> = back.iter().map(|x| x.to_bits()).collect();
        prop_assert_eq!(back_bits, bits);
        prop_assert_eq!(back_map, map);
    }
}
