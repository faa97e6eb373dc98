//! Nothing read from the store is trusted: objects of every kind the pipeline
//! stores (prepare, shear, fields, reference, probe, linear, assemble, evaluate), truncated or
//! crafted so that their manifest's size and blake3 match, are refused as
//! `Lookup::Corrupt` with a reason, never returned and never a crash; a
//! payload declaring a huge length is an error, not an abort; oversized files
//! are refused before they are read; and the fuzzers' corpus (crashes found
//! and a sample of their queues) replays without a crash.

use std::fs;
use std::path::Path;

use proptest::prelude::*;
use serde::de::DeserializeOwned;
use shearband::stages::assemble::StateTensor;
use shearband::stages::evaluate::Report;
use shearband::stages::fields::FieldFrame;
use shearband::stages::linear::LinearTensor;
use shearband::stages::prepare::Prepared;
use shearband::stages::probe::{ProbeResult, Reference};
use shearband::stages::shear::ShearSegment;
use shearband::store::codec::{HEADER_LEN, MAGIC};
use shearband::store::fuzzing::{KINDS, Outcome, decode_and_use, decode_kind, read_manifest};
use shearband::store::{
    FORMAT_VERSION, Lookup, MAX_MANIFEST_BYTES, MAX_OBJECT_BYTES, Manifest, ObjectId, Store,
    Validate,
};

/// One object of each kind from a run of tests/data/tiny.toml (60 spheres).
fn object(kind: &str) -> Vec<u8> {
    fs::read(format!(
        "{}/tests/data/objects/{kind}.bin",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
}

/// Header for a payload of `len` bytes.
fn frame(payload: &[u8]) -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// Write `bytes` as the object of a fresh entry of `kind`, with a manifest
/// whose size and blake3 match: what a crafted object looks like.
fn plant(store: &Store, kind: &str, seed: u64, bytes: &[u8]) -> ObjectId {
    let mut m = Manifest::new(kind, &seed, &[], 1).unwrap();
    m.object_bytes = bytes.len() as u64;
    m.object_blake3 = blake3::hash(bytes).to_hex().to_string();
    let id = m.id;
    let opath = store.object_path(id);
    fs::create_dir_all(opath.parent().unwrap()).unwrap();
    fs::write(&opath, bytes).unwrap();
    let mpath = store.manifest_path(id);
    fs::create_dir_all(mpath.parent().unwrap()).unwrap();
    fs::write(&mpath, serde_json::to_vec_pretty(&m).unwrap()).unwrap();
    id
}

fn lookup<T: DeserializeOwned + Validate + std::fmt::Debug>(
    store: &Store,
    id: ObjectId,
) -> Result<(), String> {
    match store.get::<T>(id).unwrap() {
        Lookup::Found(..) => Ok(()),
        Lookup::Missing => panic!("planted entry missing"),
        Lookup::Corrupt { reason } => Err(reason),
    }
}

/// `Store::get` of the entry as its kind's type: Ok if found, else the reason.
fn get_kind(store: &Store, kind: &str, id: ObjectId) -> Result<(), String> {
    match kind {
        "prepare" => lookup::<Prepared>(store, id),
        "shear" => lookup::<ShearSegment>(store, id),
        "reference" => lookup::<Reference>(store, id),
        "probe" => lookup::<ProbeResult>(store, id),
        "assemble" => lookup::<StateTensor>(store, id),
        "evaluate" => lookup::<Report>(store, id),
        "linear" => lookup::<LinearTensor>(store, id),
        "fields" => lookup::<FieldFrame>(store, id),
        _ => unreachable!(),
    }
}

fn fresh() -> (tempfile::TempDir, Store) {
    let dir = tempfile::TempDir::new().unwrap();
    let store = Store::open(&dir.path().join("store")).unwrap();
    (dir, store)
}

#[test]
fn stored_objects_of_every_kind_validate_and_are_found() {
    let (_dir, store) = fresh();
    for (seed, kind) in KINDS.iter().enumerate() {
        let bytes = object(kind);
        assert_eq!(decode_kind(kind, &bytes), Outcome::Used, "{kind}");
        let id = plant(&store, kind, seed as u64, &bytes);
        get_kind(&store, kind, id).unwrap_or_else(|e| panic!("{kind}: {e}"));
    }
}

#[test]
fn truncated_objects_of_every_kind_are_refused() {
    let (_dir, store) = fresh();
    let mut seed = 100;
    for kind in KINDS {
        let bytes = object(kind);
        let payload = &bytes[HEADER_LEN..];
        let cuts = [
            0,
            1,
            2,
            payload.len() / 3,
            payload.len() / 2,
            payload.len() - 1,
        ];
        for cut in cuts {
            // the header's length rewritten to match: only decoding can tell
            for (how, file) in [
                ("reframed", frame(&payload[..cut])),
                ("cut", bytes[..HEADER_LEN + cut].to_vec()),
            ] {
                seed += 1;
                let id = plant(&store, kind, seed, &file);
                let reason = get_kind(&store, kind, id)
                    .expect_err(&format!("{kind} {how} at {cut} was found"));
                assert!(
                    reason.contains(&id.to_string()),
                    "{kind} {how} {cut}: {reason}"
                );
                assert!(
                    matches!(decode_kind(kind, &file), Outcome::NotDecoded(_)),
                    "{kind} {how} at {cut}"
                );
            }
        }
    }
}

/// bincode writes a `u64` length >= 2^32 as 0xfd and 8 little-endian bytes.
fn huge_len(n: u64) -> Vec<u8> {
    let mut v = vec![0xfd];
    v.extend_from_slice(&n.to_le_bytes());
    v
}

#[test]
fn a_payload_declaring_a_huge_length_is_an_error_not_an_abort() {
    let (_dir, store) = fresh();
    // Report's first field is a string: 9 bytes declare 2^40 bytes of it.
    // Decoded without a limit, that allocation aborts the process.
    let mut payload = huge_len(1 << 40);
    payload.extend_from_slice(b"shearband fuzz");
    let file = frame(&payload);
    assert!(file.len() < 50);
    match decode_kind("evaluate", &file) {
        Outcome::NotDecoded(e) => assert!(e.contains("declares more"), "{e}"),
        other => panic!("{other:?}"),
    }
    let id = plant(&store, "evaluate", 1, &file);
    let reason = lookup::<Report>(&store, id).unwrap_err();
    assert!(reason.contains("declares more"), "{reason}");
    // A string just within the limit a 23-byte payload allows (4 KiB): the
    // bytes are then missing, a plain decode error.
    let mut payload = vec![0xfb];
    payload.extend_from_slice(&4000u16.to_le_bytes());
    assert!(matches!(
        decode_kind("evaluate", &frame(&payload)),
        Outcome::NotDecoded(_)
    ));
    // A sequence of 2^60 particles: never preallocated, runs out of bytes.
    for kind in KINDS {
        let mut payload = huge_len(1 << 60);
        payload.extend_from_slice(&[0; 32]);
        assert!(
            matches!(decode_kind(kind, &frame(&payload)), Outcome::NotDecoded(_)),
            "{kind}"
        );
    }
}

#[test]
fn oversized_files_are_refused_before_they_are_read() {
    let (_dir, store) = fresh();
    // sparse files: no disk, and a read of them would take seconds
    let big = MAX_OBJECT_BYTES + 1;
    let id = plant(&store, "prepare", 1, &object("probe"));
    let f = fs::OpenOptions::new()
        .write(true)
        .open(store.object_path(id))
        .unwrap();
    f.set_len(big).unwrap();
    let mut m = store.manifest(id).unwrap().unwrap();
    m.object_bytes = big;
    fs::write(store.manifest_path(id), serde_json::to_vec(&m).unwrap()).unwrap();
    let t = std::time::Instant::now();
    let reason = lookup::<ProbeResult>(&store, id).unwrap_err();
    assert!(reason.contains("more than"), "{reason}");
    assert!(t.elapsed().as_secs_f64() < 1.0, "read the whole file?");

    let id = plant(&store, "probe", 2, &object("probe"));
    let f = fs::OpenOptions::new()
        .append(true)
        .open(store.manifest_path(id))
        .unwrap();
    f.set_len(MAX_MANIFEST_BYTES + 1).unwrap();
    let reason = lookup::<ProbeResult>(&store, id).unwrap_err();
    assert!(reason.contains("more than"), "{reason}");
    assert!(store.manifest(id).is_err());
}

/// Byte positions and values that, written into a valid object of `kind`
/// (and rehashed), make one that decodes but fails validation: found by a
/// deterministic scan, so the test shows `Validate` at work through the store.
fn first_invalid_edit(kind: &str, bytes: &[u8]) -> Option<Vec<u8>> {
    for pos in (HEADER_LEN..bytes.len()).step_by((bytes.len() / 2000).max(1)) {
        for value in [0x00, 0xff, 0x7f, 0x3c, 0xfa] {
            let mut b = bytes.to_vec();
            if b[pos] == value {
                continue;
            }
            b[pos] = value;
            if let Outcome::Invalid(_) = decode_kind(kind, &b) {
                return Some(b);
            }
        }
    }
    None
}

#[test]
fn crafted_objects_that_decode_are_refused_by_validation() {
    let (_dir, store) = fresh();
    for (seed, kind) in ["prepare", "shear", "reference", "probe"]
        .into_iter()
        .enumerate()
    {
        let bytes = object(kind);
        let crafted = first_invalid_edit(kind, &bytes)
            .unwrap_or_else(|| panic!("{kind}: no single-byte edit decodes to an invalid value"));
        let id = plant(&store, kind, seed as u64, &crafted);
        let reason = get_kind(&store, kind, id).unwrap_err();
        assert!(reason.contains("not a valid value"), "{kind}: {reason}");
    }
}

fn arb_edits() -> impl Strategy<Value = (usize, Vec<(usize, u8)>, Option<usize>)> {
    (
        0..KINDS.len(),
        prop::collection::vec((any::<usize>(), any::<u8>()), 1..6),
        prop::option::of(any::<usize>()),
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 192, failure_persistence: None, ..ProptestConfig::default() })]
    /// Valid objects with a few bytes overwritten, maybe cut, reframed so the
    /// header agrees: each is refused or validates and is used (a force
    /// evaluation for a state), never a crash.
    #[test]
    fn mutated_objects_never_crash((k, edits, cut) in arb_edits()) {
        let bytes = object(KINDS[k]);
        let mut payload = bytes[HEADER_LEN..].to_vec();
        for (pos, value) in edits {
            let len = payload.len();
            payload[pos % len] = value;
        }
        if let Some(c) = cut {
            payload.truncate(c % (payload.len() + 1));
        }
        let mut input = vec![k as u8];
        input.extend(frame(&payload));
        let _ = decode_and_use(&input);
    }
}

/// Replays every file under fuzz/corpus/<target>/: the crashes the fuzzers
/// found (fixed) and a sample of their queues.
fn replay(target: &str, run: impl Fn(&[u8])) -> usize {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/corpus")
        .join(target);
    let mut n = 0;
    for entry in fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.unwrap().path();
        if path.is_file() {
            run(&fs::read(&path).unwrap());
            n += 1;
        }
    }
    n
}

#[test]
fn fuzz_corpus_replays_without_a_crash() {
    assert!(
        replay("object", |b| {
            let _ = decode_and_use(b);
        }) > 0
    );
    assert!(
        replay("manifest", |b| {
            let _ = read_manifest(b);
        }) > 0
    );
    let dir = tempfile::TempDir::new().unwrap();
    let path = dir.path().join("p.toml");
    assert!(
        replay("pipeline_spec", |b| {
            fs::write(&path, b).unwrap();
            let _ = shearband::pipeline::spec::PipelineSpec::load(&path);
        }) > 0
    );
}
