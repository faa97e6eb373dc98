//! The stage log: a Foxglove-readable MCAP file that is complete, indexed,
//! schema-valid and reproducible, read back with the mcap crate and (where
//! installed) independently with Python's mcap package.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

use mcap::records::Record;
use mcap::{MessageStream, Summary};
use serde_json::Value;
use shearband::log::{
    COMPRESSION, LIBRARY, LOG_TOPIC, Level, LogError, SCENE_TOPIC, SphereMarker, StageLog,
    StageSample, color_by, schemas,
};

const SERIES_TOPIC: &str = "/series";

fn schema_file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data-schema")
        .join(format!("{name}.json"))
}

fn read_schema(name: &str) -> Value {
    let text = std::fs::read_to_string(schema_file(name)).expect("schema file");
    serde_json::from_str(&text).expect("schema file is JSON")
}

fn sample(step: u64, sheared: bool) -> StageSample {
    let g = step as f64 * 4e-6;
    StageSample {
        stage: if sheared { "shear" } else { "prepare" }.to_string(),
        step,
        gamma: sheared.then_some(g),
        gamma_over_delta0: sheared.then_some(g / 1e-3),
        eps_v: Some(-1e-4 * step as f64),
        pressure: 2.0e5 + step as f64,
        q_over_p0: sheared.then_some(0.1 * step as f64),
        qn_over_p0: sheared.then_some(0.08 * step as f64),
        qt_over_p0: sheared.then_some(0.02 * step as f64),
        p_over_p0: Some(1.0),
        phi: 0.64,
        z: 5.85,
        kinetic_energy: 1e-12,
        unbalanced: 1e-4,
        relax_iterations: 100 + step,
        sliding_fraction: sheared.then_some(0.05),
    }
}

fn spheres() -> Vec<SphereMarker> {
    (0..5)
        .map(|i| {
            let f = i as f64;
            SphereMarker {
                x: 1e-4 * f,
                y: -2e-4 * f,
                z: 3e-4,
                diameter: 2e-4,
                color: color_by(f, 0.0, 4.0),
            }
        })
        .collect()
}

fn params() -> BTreeMap<String, String> {
    BTreeMap::from([
        ("n".to_string(), "1000".to_string()),
        ("seed".to_string(), "42".to_string()),
        ("input".to_string(), "blake3:0123abcd".to_string()),
    ])
}

/// One stage's worth of every kind of record.
fn write_example(dir: &Path) -> PathBuf {
    let final_path = dir.join("stage.mcap");
    let temp_path = dir.join("stage.mcap.tmp");
    let mut log = StageLog::create(&final_path, &temp_path).expect("create");
    log.metadata("parameters", &params()).expect("metadata");
    log.event(0, Level::Info, "prepare", "stage started")
        .expect("event");
    for step in 0..20u64 {
        log.series(SERIES_TOPIC, step * 1_000, &sample(step, step >= 10))
            .expect("series");
    }
    log.scene(5_000, "cell", &spheres()).expect("scene");
    for (i, level) in [
        Level::Unknown,
        Level::Debug,
        Level::Warning,
        Level::Error,
        Level::Fatal,
    ]
    .into_iter()
    .enumerate()
    {
        log.event(1_500_000_000 + i as u64, level, "shear", "a level")
            .expect("event");
    }
    log.scene(20_000, "cell", &[]).expect("empty scene");
    log.metadata(
        "hashes",
        &BTreeMap::from([("packing".to_string(), "blake3:ff".to_string())]),
    )
    .expect("metadata");
    assert_eq!(log.final_path(), final_path);
    assert_eq!(log.temp_path(), temp_path);
    log.finish().expect("finish");
    final_path
}

fn expected_schema(topic: &str) -> &'static str {
    match topic {
        SERIES_TOPIC => "shearband.StageSample",
        LOG_TOPIC => "foxglove.Log",
        SCENE_TOPIC => "foxglove.SceneUpdate",
        other => panic!("unexpected topic {other}"),
    }
}

#[test]
fn finished_log_is_indexed_and_every_message_matches_its_schema() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_example(dir.path());
    assert!(path.exists(), "final file exists after finish");
    assert!(
        !dir.path().join("stage.mcap.tmp").exists(),
        "temp file is gone after finish"
    );
    let bytes = std::fs::read(&path).unwrap();

    // Summary with chunk indexes, so viewers can seek.
    let summary = Summary::read(&bytes)
        .expect("summary readable")
        .expect("file has a summary");
    assert!(!summary.chunk_indexes.is_empty(), "chunk indexes present");
    for ci in &summary.chunk_indexes {
        assert_eq!(ci.compression, "zstd");
        assert!(
            !ci.message_index_offsets.is_empty(),
            "message indexes present"
        );
    }
    let stats = summary.stats.as_ref().expect("statistics");
    assert_eq!(stats.message_count, 1 + 20 + 1 + 5 + 1);
    assert_eq!(stats.message_start_time, 0);
    assert_eq!(stats.message_end_time, 1_500_000_004);
    assert_eq!(stats.channel_count, 3);
    assert_eq!(stats.schema_count, 3);
    assert_eq!(stats.metadata_count, 2);
    assert!(matches!(COMPRESSION, mcap::Compression::Zstd));

    // Metadata records, found through the summary's index.
    let names: Vec<&str> = summary
        .metadata_indexes
        .iter()
        .map(|m| m.name.as_str())
        .collect();
    assert_eq!(names, ["parameters", "hashes"]);
    let first = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(first.metadata, params());

    // Header carries the pinned library string.
    let header = mcap::read::LinearReader::new(&bytes)
        .unwrap()
        .next()
        .expect("a record")
        .unwrap();
    match header {
        Record::Header(h) => {
            assert_eq!(h.library, LIBRARY);
            assert!(h.library.starts_with("shearband "));
        }
        other => panic!("first record is not a header: {other:?}"),
    }

    // Schemas compiled from the data-schema files.
    let validators: BTreeMap<&str, jsonschema::Validator> = schemas::ALL
        .iter()
        .map(|s| {
            (
                s.name,
                jsonschema::validator_for(&read_schema(s.name)).expect("schema compiles"),
            )
        })
        .collect();

    let mut counts: BTreeMap<String, u32> = BTreeMap::new();
    let mut samples = Vec::new();
    let mut levels = Vec::new();
    let mut scenes = Vec::new();
    let stream =
        MessageStream::new_with_options(&bytes, mcap::read::Options::ValidateChunkCrcs.into())
            .unwrap();
    for message in stream {
        let message = message.expect("message decodes");
        let topic = message.channel.topic.clone();
        let schema = message.channel.schema.as_ref().expect("channel has schema");
        assert_eq!(schema.name, expected_schema(&topic), "schema of {topic}");
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(message.channel.message_encoding, "json");
        let file_bytes = std::fs::read(schema_file(&schema.name)).unwrap();
        assert_eq!(
            schema.data.as_ref(),
            file_bytes.as_slice(),
            "schema data of {} is the data-schema file",
            schema.name
        );
        assert_eq!(message.log_time, message.publish_time);

        let value: Value = serde_json::from_slice(&message.data).expect("message is JSON");
        let validator = &validators[schema.name.as_str()];
        let errors: Vec<String> = validator
            .iter_errors(&value)
            .map(|e| format!("{} at {}", e, e.instance_path))
            .collect();
        assert!(errors.is_empty(), "{topic} message invalid: {errors:?}");

        let seq = counts.entry(topic.clone()).or_default();
        assert_eq!(message.sequence, *seq, "sequence numbers count per channel");
        *seq += 1;
        match topic.as_str() {
            SERIES_TOPIC => samples.push((message.log_time, message.data.to_vec(), value)),
            LOG_TOPIC => levels.push((message.log_time, value)),
            _ => scenes.push((message.log_time, value)),
        }
    }
    assert_eq!(
        counts,
        BTreeMap::from([
            (LOG_TOPIC.to_string(), 6),
            (SCENE_TOPIC.to_string(), 2),
            (SERIES_TOPIC.to_string(), 20),
        ])
    );

    // Series: named fields; inapplicable ones absent, never null. The bytes
    // are the struct's own serialization (compared as text: serde_json's
    // default float parser may be 1 ulp off), and read back as the struct.
    for (t, raw, v) in &samples {
        let step = v["step"].as_u64().unwrap();
        assert_eq!(*t, step * 1_000);
        let expected = sample(step, step >= 10);
        assert_eq!(*raw, serde_json::to_vec(&expected).unwrap());
        let back: StageSample = serde_json::from_value(v.clone()).unwrap();
        assert_eq!(back.stage, expected.stage);
        assert_eq!(back.relax_iterations, expected.relax_iterations);
        assert_eq!(back.q_over_p0.is_some(), expected.q_over_p0.is_some());
        assert_eq!(back.gamma.is_some(), expected.gamma.is_some());
        if let (Some(b), Some(e)) = (back.gamma, expected.gamma) {
            assert!((b - e).abs() <= 1e-15 * e.abs());
        }
        let obj = v.as_object().unwrap();
        assert!(obj.values().all(|x| !x.is_null()));
        assert_eq!(obj.contains_key("gamma"), step >= 10);
        assert_eq!(obj.contains_key("gamma_over_delta0"), step >= 10);
        assert_eq!(obj.contains_key("sliding_fraction"), step >= 10);
    }

    // Events: foxglove.Log with integer levels and split timestamps.
    let got: Vec<u64> = levels
        .iter()
        .map(|(_, v)| v["level"].as_u64().unwrap())
        .collect();
    assert_eq!(got, [2, 0, 1, 3, 4, 5]);
    let (t, v) = &levels[1];
    assert_eq!(*t, 1_500_000_000);
    assert_eq!(v["timestamp"]["sec"], 1);
    assert_eq!(v["timestamp"]["nsec"], 500_000_000);
    assert_eq!(v["name"], "shear");
    assert_eq!(v["message"], "a level");

    // Scene: one entity of spheres, every other primitive list empty.
    let (t, v) = &scenes[0];
    assert_eq!(*t, 5_000);
    assert_eq!(v["deletions"], serde_json::json!([]));
    let entities = v["entities"].as_array().unwrap();
    assert_eq!(entities.len(), 1);
    let e = &entities[0];
    assert_eq!(e["id"], "packing");
    assert_eq!(e["frame_id"], "cell");
    assert_eq!(e["timestamp"], serde_json::json!({"sec": 0, "nsec": 5000}));
    assert_eq!(e["lifetime"], serde_json::json!({"sec": 0, "nsec": 0}));
    assert_eq!(e["frame_locked"], false);
    for key in [
        "metadata",
        "arrows",
        "cubes",
        "cylinders",
        "lines",
        "triangles",
        "texts",
        "models",
    ] {
        assert_eq!(e[key], serde_json::json!([]), "{key} is empty");
    }
    let s = e["spheres"].as_array().unwrap();
    assert_eq!(s.len(), 5);
    let s2 = &s[2];
    assert_eq!(s2["pose"]["position"]["x"], 2e-4);
    assert_eq!(s2["pose"]["position"]["y"], -4e-4);
    assert_eq!(
        s2["pose"]["orientation"],
        serde_json::json!({"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0})
    );
    assert_eq!(
        s2["size"],
        serde_json::json!({"x": 2e-4, "y": 2e-4, "z": 2e-4})
    );
    assert_eq!(s2["color"]["a"], 1.0);
    assert_eq!(scenes[1].1["entities"][0]["spheres"], serde_json::json!([]));

    run_python_reader(&[path.as_path()], true);

    // To look at the example in Foxglove: SHEARBAND_KEEP_MCAP=some/dir.
    if let Some(keep) = std::env::var_os("SHEARBAND_KEEP_MCAP") {
        std::fs::create_dir_all(&keep).unwrap();
        std::fs::copy(&path, Path::new(&keep).join("example-stage.mcap")).unwrap();
    }
}

#[test]
fn same_calls_give_identical_bytes() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let fa = std::fs::read(write_example(a.path())).unwrap();
    let fb = std::fs::read(write_example(b.path())).unwrap();
    assert!(!fa.is_empty());
    assert!(fa == fb, "two writes of the same content differ");
}

#[test]
fn dropped_log_leaves_no_final_file() {
    let dir = tempfile::tempdir().unwrap();
    let final_path = dir.path().join("failed.mcap");
    let temp_path = dir.path().join("failed.mcap.tmp");
    {
        let mut log = StageLog::create(&final_path, &temp_path).unwrap();
        log.series(SERIES_TOPIC, 7, &sample(1, false)).unwrap();
        log.event(8, Level::Error, "shear", "diverged").unwrap();
        // dropped here, as when a stage fails with `?`
    }
    assert!(!final_path.exists(), "no final file without finish");
    // The partial log stays readable for post-mortems.
    let bytes = std::fs::read(&temp_path).expect("temp file kept");
    let messages: Vec<_> = MessageStream::new(&bytes)
        .unwrap()
        .collect::<Result<_, _>>()
        .expect("messages decode");
    assert_eq!(messages.len(), 2);
}

#[test]
fn finish_replaces_an_existing_final_file() {
    let dir = tempfile::tempdir().unwrap();
    let final_path = dir.path().join("stage.mcap");
    std::fs::write(&final_path, b"stale").unwrap();
    let path = write_example(dir.path());
    assert_eq!(path, final_path);
    assert!(
        Summary::read(&std::fs::read(&path).unwrap())
            .unwrap()
            .is_some()
    );
}

#[test]
fn errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no/such/dir/stage.mcap.tmp");
    let err = StageLog::create(&dir.path().join("stage.mcap"), &missing)
        .err()
        .expect("create fails in a missing directory");
    assert!(matches!(err, LogError::Io { .. }));
    assert!(err.to_string().contains("no/such/dir"), "{err}");

    let same = dir.path().join("same.mcap");
    assert!(matches!(
        StageLog::create(&same, &same),
        Err(LogError::SamePath { .. })
    ));

    let final_path = dir.path().join("stage.mcap");
    let temp_path = dir.path().join("stage.mcap.tmp");
    let mut log = StageLog::create(&final_path, &temp_path).unwrap();
    let mut bad = sample(3, true);
    bad.qt_over_p0 = Some(f64::NAN);
    let err = log.series(SERIES_TOPIC, 0, &bad).unwrap_err();
    assert!(
        matches!(&err, LogError::NonFinite { field, .. } if field == "qt_over_p0"),
        "{err}"
    );
    assert!(err.to_string().contains("stage.mcap.tmp"), "{err}");
    bad = sample(3, true);
    bad.z = f64::INFINITY;
    assert!(log.series(SERIES_TOPIC, 0, &bad).is_err());

    let mut s = spheres();
    s[3].diameter = f64::NAN;
    let err = log.scene(0, "cell", &s).unwrap_err();
    assert!(err.to_string().contains("sphere 3"), "{err}");

    log.event(0, Level::Info, "x", "y").unwrap();
    let err = log.series(LOG_TOPIC, 0, &sample(0, false)).unwrap_err();
    assert!(
        matches!(err, LogError::TopicConflict { .. }),
        "a topic keeps one schema: {err}"
    );
    log.finish().unwrap();
}

/// The embedded schema is the file; every file is a valid JSON Schema and is
/// one Foxglove can turn into message definitions (its parser takes a single
/// `type` string per field, `oneOf` only of numeric constants, and base64 as
/// the only `contentEncoding`; anything else makes the topic unreadable).
#[test]
fn schema_files_are_embedded_valid_and_foxglove_parsable() {
    let mut seen = BTreeSet::new();
    for s in schemas::ALL {
        assert_eq!(s.file, format!("{}.json", s.name));
        let file = std::fs::read_to_string(schema_file(s.name)).unwrap();
        assert_eq!(s.data, file, "{} embedded text is the file", s.name);
        let schema: Value = serde_json::from_str(&file).unwrap();
        assert_eq!(schema["title"], s.name);
        jsonschema::meta::validate(&schema)
            .unwrap_or_else(|e| panic!("{} is not a valid JSON Schema: {e}", s.name));
        foxglove_parsable(&schema, s.name);
        seen.insert(s.name);
    }
    assert_eq!(
        seen,
        BTreeSet::from([
            "foxglove.Log",
            "foxglove.SceneUpdate",
            "shearband.FieldSample",
            "shearband.StageSample"
        ])
    );
}

fn foxglove_parsable(schema: &Value, path: &str) {
    assert_eq!(schema["type"], "object", "{path}: objects need type object");
    let props = schema["properties"]
        .as_object()
        .unwrap_or_else(|| panic!("{path}: object without properties"));
    for (name, field) in props {
        let here = format!("{path}.{name}");
        if let Some(alts) = field.get("oneOf") {
            assert!(
                alts.as_array()
                    .unwrap()
                    .iter()
                    .all(|a| a["const"].is_number()),
                "{here}: oneOf must be numeric constants"
            );
            continue;
        }
        let ty = field["type"]
            .as_str()
            .unwrap_or_else(|| panic!("{here}: type must be one string, got {}", field["type"]));
        match ty {
            "boolean" | "number" | "integer" => {}
            "string" => assert!(
                field.get("contentEncoding").is_none_or(|c| c == "base64"),
                "{here}: unsupported contentEncoding"
            ),
            "object" => foxglove_parsable(field, &here),
            "array" => {
                let items = &field["items"];
                match items["type"].as_str() {
                    Some("boolean" | "number" | "integer") => {}
                    Some("string") => assert!(items.get("contentEncoding").is_none()),
                    Some("object") => foxglove_parsable(items, &here),
                    other => panic!("{here}: unsupported array item type {other:?}"),
                }
            }
            other => panic!("{here}: unsupported type {other}"),
        }
    }
}

#[test]
fn color_ramp_goes_blue_to_red_and_clamps() {
    assert_eq!(color_by(0.0, 0.0, 1.0), [0.0, 0.0, 1.0, 1.0]);
    assert_eq!(color_by(1.0, 0.0, 1.0), [1.0, 0.0, 0.0, 1.0]);
    assert_eq!(color_by(-5.0, 0.0, 1.0), color_by(0.0, 0.0, 1.0));
    assert_eq!(color_by(f64::INFINITY, 0.0, 1.0), color_by(1.0, 0.0, 1.0));
    let mid = color_by(0.5, 0.0, 1.0);
    assert_eq!(color_by(f64::NAN, 0.0, 1.0), mid);
    assert_eq!(color_by(3.0, 2.0, 2.0), mid);
    for c in [mid, color_by(0.25, 0.0, 1.0)] {
        assert!(c.iter().all(|v| (0.0..=1.0).contains(v)));
    }
}

/// Python's mcap package, if importable (required when
/// SHEARBAND_REQUIRE_PY_MCAP=1, as CI sets after `pip install mcap`).
fn python_mcap_available() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import mcap"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok && std::env::var("SHEARBAND_REQUIRE_PY_MCAP").as_deref() == Ok("1") {
        panic!("SHEARBAND_REQUIRE_PY_MCAP=1 but `python3 -c 'import mcap'` fails");
    }
    if !ok {
        eprintln!("python mcap package not installed: skipping the independent reader");
    }
    ok
}

fn run_python_reader(paths: &[&Path], expect_ok: bool) {
    if !python_mcap_available() {
        return;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/read_mcap.py");
    let out = Command::new("python3")
        .arg(&script)
        .args(paths)
        .output()
        .expect("run python3");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    eprint!("{text}");
    assert_eq!(
        out.status.success(),
        expect_ok,
        "read_mcap.py exit status {}:\n{text}",
        out.status
    );
    if expect_ok {
        assert!(text.contains("28 messages"), "{text}");
    }
}

#[test]
fn python_reader_rejects_empty_input() {
    let dir = tempfile::tempdir().unwrap();
    run_python_reader(&[dir.path()], false);
    let not_mcap = dir.path().join("bad.mcap");
    std::fs::write(&not_mcap, b"not an mcap file").unwrap();
    run_python_reader(&[not_mcap.as_path()], false);
}

/// A stage may run its log on a worker thread.
#[test]
fn stage_log_is_send() {
    fn send<T: Send>() {}
    send::<StageLog>();
    send::<LogError>();
}
