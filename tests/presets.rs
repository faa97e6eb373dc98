//! Quality presets: a preset fills the knobs a file leaves out, a knob set by
//! hand wins, and a bad preset name is a named error.

use shearband::pipeline::spec::{PipelineSpec, Quality, Sweep};
use shearband::stages::assemble::PlateauChoice;

fn load(text: &str) -> Result<PipelineSpec, String> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("q.toml");
    std::fs::write(&path, text).unwrap();
    PipelineSpec::load(&path).map_err(|e| e.to_string())
}

#[test]
fn presets_fill_what_the_file_leaves_out() {
    let default = load("name = \"q\"").unwrap();
    let fast = load("name = \"q\"\nquality = \"fast\"").unwrap();
    let accurate = load("name = \"q\"\nquality = \"accurate\"").unwrap();
    assert_eq!(default.quality, Quality::Default);
    assert_eq!(fast.quality, Quality::Fast);
    // the default preset is the documented defaults
    assert_eq!(
        load("name = \"q\"\nquality = \"default\"").unwrap().shear,
        default.shear
    );
    // fast is coarser and looser, accurate finer and tighter, in every knob
    assert!(fast.shear.strain_step.abs() > default.shear.strain_step.abs());
    assert!(accurate.shear.strain_step.abs() < default.shear.strain_step.abs());
    assert!(fast.shear.relax.unbalanced > default.shear.relax.unbalanced);
    assert!(accurate.shear.relax.unbalanced < default.shear.relax.unbalanced);
    let per_amp = |s: &PipelineSpec| s.probe.relax.unbalanced_per_amplitude;
    assert!(per_amp(&fast) > per_amp(&default) && per_amp(&accurate) < per_amp(&default));
    // the sweep: the tensor's amplitudes (fast), those and Figure 3's
    // state in full (default), every amplitude (accurate); all read the
    // tensor at the reference amplitude
    assert_eq!(fast.probe.sweep, Sweep::Tensor);
    assert_eq!(default.probe.sweep, Sweep::Figures);
    assert_eq!(accurate.probe.sweep, Sweep::Full);
    assert_eq!(default.analysis.plateau_used, PlateauChoice::AtReference);
    assert!(fast.probe.relax.kinetic > default.probe.relax.kinetic);
    // what the preset does not name keeps its default
    assert_eq!(fast.prepare, default.prepare);
    assert_eq!(fast.shear.relax.kinetic, default.shear.relax.kinetic);
    assert_eq!(accurate.probe.relax.kinetic, default.probe.relax.kinetic);
}

#[test]
fn a_knob_set_by_hand_wins_over_the_preset() {
    let s = load(
        "name = \"q\"\nquality = \"fast\"\n[shear]\nstrain_step = -3e-6\n[shear.relax]\nkinetic = 1e-7",
    )
    .unwrap();
    assert_eq!(s.shear.strain_step, -3e-6);
    assert_eq!(s.shear.relax.kinetic, 1e-7);
    // the preset still sets the rest of the table
    assert_eq!(s.shear.relax.unbalanced, 3e-3);
}

#[test]
fn a_tensor_fed_by_a_plateau_gets_the_full_sweep() {
    // a plateau needs every amplitude: unless the file says otherwise, the
    // sweep is full whatever the preset
    for quality in ["fast", "default", "accurate"] {
        let s = load(&format!(
            "name = \"q\"\nquality = \"{quality}\"\n[analysis]\nplateau_used = \"inelastic\""
        ))
        .unwrap();
        assert_eq!(s.probe.sweep, Sweep::Full, "{quality}");
    }
    // said otherwise, it is refused with the key
    let e =
        load("name = \"q\"\n[probe]\nsweep = \"tensor\"\n[analysis]\nplateau_used = \"elastic\"")
            .unwrap_err();
    assert!(e.contains("q.toml") && e.contains("probe.sweep"), "{e}");
}

#[test]
fn a_bad_preset_is_a_named_error() {
    let e = load("name = \"q\"\nquality = \"turbo\"").unwrap_err();
    assert!(
        e.contains("q.toml") && e.contains("quality") && e.contains("\"accurate\""),
        "{e}"
    );
    // unknown keys are still errors under a preset
    let e = load("name = \"q\"\nquality = \"fast\"\n[shear]\nstrain_stepp = 1").unwrap_err();
    assert!(e.contains("strain_stepp"), "{e}");
}

#[test]
fn the_stage1_cap_follows_the_files_pressure() {
    // missing: p0 / 20 of the file's p0, so a low p0 keeps a cap below it
    let low = load("name = \"q\"\n[prepare]\npressure = 1e3").unwrap();
    assert_eq!(low.prepare.stage1_pressure_cap, 50.0);
    // at the default p0 it is the stage default (the same checkpoint keys)
    let default = load("name = \"q\"").unwrap();
    assert_eq!(default.prepare.stage1_pressure_cap, 1e4);
    // set by hand, it stays
    let set = load("name = \"q\"\n[prepare]\npressure = 1e6\nstage1_pressure_cap = 2e4").unwrap();
    assert_eq!(set.prepare.stage1_pressure_cap, 2e4);
    // a cap at or above p0, or a compaction pressure at or below the cap, is
    // refused with the file and the key
    let e = load("name = \"q\"\n[prepare]\nstage1_pressure_cap = 3e5").unwrap_err();
    assert!(
        e.contains("q.toml") && e.contains("prepare.stage1_pressure_cap"),
        "{e}"
    );
    let e = load("name = \"q\"\n[prepare]\nstage1_compaction_pressure = 5e3").unwrap_err();
    assert!(
        e.contains("q.toml") && e.contains("prepare.stage1_compaction_pressure"),
        "{e}"
    );
}

#[test]
fn a_misspelled_material_key_is_an_error() {
    let e = load("name = \"q\"\n[prepare.material]\nshear_modulis = 3e10").unwrap_err();
    assert!(e.contains("q.toml") && e.contains("shear_modulis"), "{e}");
}

/// `viscous_damping` belongs to damped dynamics: with FIRE only its default
/// is accepted (a file may list every key), and it is in no FIRE task key.
#[test]
fn viscous_damping_is_refused_with_fire() {
    let e = load("name = \"q\"\n[shear.fire]\nviscous_damping = 0.01").unwrap_err();
    assert!(
        e.contains("q.toml") && e.contains("viscous_damping") && e.contains("damped_dynamics"),
        "{e}"
    );
    let fire = load("name = \"q\"\n[shear.fire]\nviscous_damping = 1e-3").unwrap();
    let json = serde_json::to_string(&fire.shear.fire).unwrap();
    assert!(!json.contains("viscous"), "{json}");
    let damped =
        load("name = \"q\"\n[shear.fire]\nscheme = \"damped_dynamics\"\nviscous_damping = 0.01")
            .unwrap();
    assert_eq!(damped.shear.fire.viscous_damping, 0.01);
    let json = serde_json::to_string(&damped.shear.fire).unwrap();
    assert!(json.contains("\"viscous_damping\":0.01"), "{json}");
    // out of range: refused when the file is read, with the key
    let e = load(
        "name = \"q\"\n[probe.relax.fire]\nscheme = \"damped_dynamics\"\nviscous_damping = 0.5",
    )
    .unwrap_err();
    assert!(
        e.contains("probe.relax.fire.viscous_damping") && e.contains("[0, 0.1)"),
        "{e}"
    );
}

#[test]
fn a_bound_lives_beside_its_field_and_the_file_adds_the_table() {
    use shearband::stages::prepare::PrepareParams;
    use shearband::stages::shear::ShearParams;
    // the struct names its own key, relative to its table ...
    let p = PrepareParams {
        particles: 5,
        ..PrepareParams::default()
    };
    let e = p.validate().unwrap_err();
    assert_eq!((e.key.as_str(), e.value.as_str()), ("particles", "5"));
    let mut s = ShearParams::default();
    s.fire.scheme = shearband::physics::relax::Scheme::DampedDynamics;
    s.fire.local_damping = 1.5;
    assert_eq!(s.validate().unwrap_err().key, "fire.local_damping");
    // ... and the pipeline file puts it under its table, with the same words
    let file = load("name = \"q\"\n[prepare]\nparticles = 5").unwrap_err();
    assert!(
        file.contains("q.toml")
            && file.contains("key `prepare.particles` = 5")
            && file.contains(&e.allowed),
        "{file}"
    );
    let file =
        load("name = \"q\"\n[shear.fire]\nscheme = \"damped_dynamics\"\nlocal_damping = 1.5")
            .unwrap_err();
    assert!(file.contains("shear.fire.local_damping"), "{file}");
}
