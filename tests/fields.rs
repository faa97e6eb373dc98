//! Per-particle strain fields and the band they show: the local strain of
//! a uniform deformation across the periodic boundaries of a sheared cell,
//! a planted band found at its angle, the fields stage in a pipeline (its
//! frames independent of how the shear is cut), and its files read back by
//! independent readers (Python's meshio and VTK for the VTK files, Python's
//! mcap for fields.mcap).

mod common;

use common::cli::run_ok;
use common::schema;
use nalgebra::{Matrix3, Vector3};
use shearband::analysis::band::{band_measure, mode_angle};
use shearband::physics::Cell;
use shearband::physics::rng::SplitMix64;
use shearband::physics::strain_field::{Configuration, local_strains};
use shearband::report::vtk::{CONTACT_ARRAYS, PARTICLE_ARRAYS};
use std::path::Path;
use std::process::Command;

/// Random points at unit density in the cell `h` (scaled positions).
fn cloud(h: &Matrix3<f64>, seed: u64) -> Vec<Vector3<f64>> {
    let n = h.determinant().abs().round() as usize;
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|_| Vector3::new(rng.uniform(), rng.uniform(), rng.uniform()))
        .collect()
}

/// A slab band planted along mode `m`: particles whose phase frac(m . s)
/// lies within `width` of 0.3 slide by `slip` (m) along `t` (a direction
/// in the band's plane) across the slab, and the blocks between the slabs
/// move rigidly, each `slip` further than the one below it, which the cell
/// takes up: H' = (I + slip t g^T) H with g = H^-T m (the phase's
/// gradient). Returns the new cell and scaled positions.
fn plant(
    h: &Matrix3<f64>,
    s: &[Vector3<f64>],
    m: [i32; 3],
    width: f64,
    slip: f64,
) -> (Matrix3<f64>, Vec<Vector3<f64>>) {
    let (n, _) = mode_angle(h, m).unwrap();
    // a direction in the band's plane
    let t = n
        .cross(&Vector3::new(0.0, 1.0, 0.0))
        .try_normalize(1e-9)
        .unwrap_or_else(|| n.cross(&Vector3::new(1.0, 0.0, 0.0)).normalize());
    let g =
        h.try_inverse().unwrap().transpose() * Vector3::new(m[0] as f64, m[1] as f64, m[2] as f64);
    let h1 = (Matrix3::identity() + slip * t * g.transpose()) * h;
    let inv1 = h1.try_inverse().unwrap();
    let moved = s
        .iter()
        .map(|s| {
            let phase =
                (m[0] as f64 * s[0] + m[1] as f64 * s[1] + m[2] as f64 * s[2]).rem_euclid(1.0);
            let ramp = ((phase - 0.3) / width).clamp(0.0, 1.0);
            s + inv1 * (t * slip * (ramp - phase))
        })
        .collect();
    (h1, moved)
}

#[test]
fn a_planted_band_is_found_at_its_angle() {
    // an orthogonal cell as triaxial compression leaves it, and a sheared one
    let cells = [
        Matrix3::from_diagonal(&Vector3::new(14.0, 15.5, 16.0)),
        Matrix3::new(14.5, 1.2, 0.0, 0.0, 15.0, -0.8, 0.6, 0.0, 15.5),
    ];
    let modes = [[1, 0, 1], [1, 0, -2], [2, 0, 1], [1, 1, 1], [1, 0, 0]];
    let mut checked = 0;
    for (c, h) in cells.iter().enumerate() {
        let s = cloud(h, 11 + c as u64);
        let cell = Cell::new(*h).unwrap();
        for m in modes {
            let (h1, moved) = plant(h, &s, m, 0.2, 0.05);
            let strains = local_strains(
                Configuration {
                    cell: &cell,
                    scaled: &s,
                },
                Configuration {
                    cell: &Cell::new(h1).unwrap(),
                    scaled: &moved,
                },
                2.0,
            )
            .unwrap();
            let shear: Vec<f64> = strains.iter().map(|l| l.shear).collect();
            let b = band_measure(h, &s, &shear, 3).unwrap();
            let (_, planted) = mode_angle(h, m).unwrap();
            assert!(
                (b.psi_deg - planted).abs() < 3.0,
                "cell {c}, mode {m:?}: found psi {:.2} (mode {:?}), planted {planted:.2}",
                b.psi_deg,
                b.mode
            );
            assert_eq!(b.mode, m, "cell {c}");
            // the band is there: most of the strain in a fifth of the particles
            assert!(b.contrast > 1.0, "contrast {}", b.contrast);
            assert!(b.index > 3.0, "index {}", b.index);
            checked += 1;
        }
        // no band without one: a uniform shear of the whole cell
        let f = Matrix3::new(1.0, 0.0, 0.01, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
        let sheared = Cell::new(f * h).unwrap();
        let strains = local_strains(
            Configuration {
                cell: &cell,
                scaled: &s,
            },
            Configuration {
                cell: &sheared,
                scaled: &s,
            },
            2.0,
        )
        .unwrap();
        let shear: Vec<f64> = strains.iter().map(|l| l.shear).collect();
        let b = band_measure(h, &s, &shear, 3).unwrap();
        assert!(b.contrast < 1e-9 && (b.index - 1.0).abs() < 1e-9, "{b:?}");
    }
    assert_eq!(checked, 10);
}

/// A 300-sphere pipeline with fields every 0.1 up to 0.3 (windows of 0.1),
/// stretches of at most `segment`.
fn pipeline(segment: f64) -> String {
    format!(
        r#"name = "fields"
[prepare]
particles = 300
seed = 1
[states]
snapshots = [0.0, 0.2]
until = 0.3
segment = {segment}
[probe]
sweep = "tensor"
[analysis]
figure3_state = 0.2
[fields]
enabled = true
every = 0.1
window = 0.1
maps = [0.2]
[log]
scene_every = 0
"#
    )
}

/// Every stored frame of the last run in `dir`, by name, as the codec's bytes.
fn stored_frames(dir: &Path) -> Vec<(String, Vec<u8>)> {
    use shearband::stages::fields::FieldFrame;
    let run: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("results/fields/run.json")).unwrap())
            .unwrap();
    let store = shearband::store::Store::open(&dir.join(".shearband")).unwrap();
    run["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["kind"] == "fields")
        .map(|t| {
            let id = t["id"].as_str().unwrap().parse().unwrap();
            let frame: FieldFrame = store.get(id).unwrap().found().expect("stored").0;
            (
                t["name"].as_str().unwrap().to_string(),
                shearband::store::codec::encode(&frame).unwrap(),
            )
        })
        .collect()
}

/// Whether Python's meshio and vtk import (required when
/// SHEARBAND_REQUIRE_PY_VTK=1, as CI sets after installing them).
fn python_vtk_available() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import meshio, vtk"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok && std::env::var("SHEARBAND_REQUIRE_PY_VTK").as_deref() == Ok("1") {
        panic!("SHEARBAND_REQUIRE_PY_VTK=1 but `python3 -c 'import meshio, vtk'` fails");
    }
    if !ok {
        eprintln!("python meshio/vtk not installed: skipping the independent VTK readers");
    }
    ok
}

#[test]
fn the_fields_stage_writes_frames_that_independent_readers_read() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("p.toml"), pipeline(0.5)).unwrap();
    let out = run_ok(d, &["run", "p.toml", "--jobs", "2"]);
    assert!(
        out.contains("in the strain fields") && out.contains("predicted: onset"),
        "{out}"
    );
    let r = d.join("results/fields");
    let frames = stored_frames(d);
    let names: Vec<&str> = frames.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "fields@0.000",
            "fields@0.100",
            "fields@0.200",
            "fields@0.300"
        ]
    );
    // report.json's band, against its schema
    schema::assert_matches(
        &r.join("report.json"),
        include_str!("../data-schema/report.schema.json"),
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(r.join("report.json")).unwrap()).unwrap();
    let band = &report["band"];
    assert_eq!(band["frames"].as_array().unwrap().len(), 4);
    assert_eq!(
        band["predicted_onset_gamma_over_delta0"],
        report["onset_gamma_over_delta0"]
    );
    for f in band["frames"].as_array().unwrap() {
        let g = f["gamma_over_delta0"].as_f64().unwrap();
        let end = f["window_end_gamma_over_delta0"].as_f64().unwrap();
        assert!(end > g + 0.08 && end < g + 0.12, "{g} -> {end}");
        assert!(f["mean_shear_strain"].as_f64().unwrap() > 0.0);
        assert!(f["localization_index"].as_f64().unwrap() >= 1.0);
    }
    let csv = std::fs::read_to_string(r.join("fields.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5);
    for f in [
        "figure_band.png",
        "figure_band.svg",
        "figure_band_psi.png",
        "strain_map_0.200.png",
        "strain_map_0.200.svg",
        "vtk/particles.pvd",
        "vtk/contacts.pvd",
        "vtk/particles_0.300.vtu",
        "vtk/contacts_0.300.vtp",
    ] {
        assert!(r.join(f).is_file(), "missing {f}");
    }
    // fields.mcap: one coloured scene and one summary per frame, the scale
    // in the scene channel's metadata
    let bytes = std::fs::read(r.join("fields.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let channels: Vec<_> = summary.channels.values().collect();
    let scene = channels
        .iter()
        .find(|c| c.topic == shearband::log::FIELD_SCENE_TOPIC)
        .expect("a scene channel");
    assert_eq!(
        scene.metadata.get("colour_max").map(String::as_str),
        Some("4")
    );
    assert!(scene.metadata.contains_key("colour_by"));
    let counts = summary
        .stats
        .as_ref()
        .unwrap()
        .channel_message_counts
        .clone();
    for c in &channels {
        assert_eq!(counts[&c.id], 4, "{}", c.topic);
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/read_mcap.py");
    let py_mcap = Command::new("python3").args(["-c", "import mcap"]).output();
    if py_mcap.is_ok_and(|o| o.status.success())
        || std::env::var("SHEARBAND_REQUIRE_PY_MCAP").as_deref() == Ok("1")
    {
        let o = Command::new("python3")
            .arg(&script)
            .arg(r.join("fields.mcap"))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", common::cli::text(&o));
    }
    // the VTK files, read by meshio and by VTK itself
    if python_vtk_available() {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/read_vtk.py");
        let o = Command::new("python3")
            .arg(&script)
            .arg(r.join("vtk"))
            .arg("300")
            .arg(PARTICLE_ARRAYS.join(","))
            .arg(CONTACT_ARRAYS.join(","))
            .output()
            .unwrap();
        let t = common::cli::text(&o);
        assert!(o.status.success(), "{t}");
        let lines: Vec<serde_json::Value> = t
            .lines()
            .filter(|l| l.starts_with('{'))
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 4, "{t}");
        for (l, f) in lines.iter().zip(band["frames"].as_array().unwrap()) {
            assert_eq!(l["particles"], 300);
            assert_eq!(l["readers_differ_by"], 0.0);
            assert!(l["contacts"].as_u64().unwrap() > 300);
            assert!(l["min_normal_force"].as_f64().unwrap() > 0.0);
            let mean = f["mean_shear_strain"].as_f64().unwrap();
            assert!((l["mean_shear_strain"].as_f64().unwrap() - mean).abs() < 1e-12 * mean);
        }
    }
    // a second run reuses every frame
    let again = run_ok(d, &["run", "p.toml", "--jobs", "2"]);
    assert!(!again.contains("computed fields@"), "{again}");
    // with the fields turned off, none of their files stays behind to be
    // read as this run's
    let off = pipeline(0.5).replace("enabled = true", "enabled = false");
    std::fs::write(d.join("p.toml"), off).unwrap();
    let quiet = run_ok(d, &["run", "p.toml", "--jobs", "2"]);
    assert!(!quiet.contains("in the strain fields"), "{quiet}");
    for f in [
        "fields.mcap",
        "fields.csv",
        "vtk",
        "figure_band.png",
        "strain_map_0.200.png",
    ] {
        assert!(!r.join(f).exists(), "{f} left behind");
    }
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(r.join("report.json")).unwrap()).unwrap();
    assert!(report.get("band").is_none());
    assert_eq!(report["states"].as_array().unwrap().len(), 2);
}

/// A frame is the same bit for bit whether the shear was cut at 0.5 (the
/// frames at 0.1 and 0.3 shear again from 0.0 and 0.2) or at 0.1 (every
/// frame a stored state, each window's end sheared from one), and on one
/// thread or two.
#[test]
fn frames_do_not_depend_on_how_the_shear_is_cut_or_the_threads() {
    let frames = |segment: f64, jobs: &str| {
        let dir = tempfile::tempdir().unwrap();
        // the frames alone: no probes
        let p = pipeline(segment).replace("[probe]\n", "[probe]\ndirections = []\n");
        std::fs::write(dir.path().join("p.toml"), p).unwrap();
        run_ok(dir.path(), &["run", "p.toml", "--jobs", jobs]);
        stored_frames(dir.path())
    };
    let coarse = frames(0.5, "2");
    assert_eq!(coarse.len(), 4);
    for (what, other) in [
        ("the cut at 0.1", frames(0.1, "2")),
        ("one thread", frames(0.5, "1")),
    ] {
        assert_eq!(other.len(), 4);
        for ((name, a), (_, b)) in coarse.iter().zip(&other) {
            assert!(a == b, "{name} differs with {what}");
        }
    }
}
