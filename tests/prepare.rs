//! Stage 1 of the preparation (`prepare.stage1_protocol`): by default the
//! frictionless packing compacts at p0 (or `stage1_compaction_pressure`), is
//! unloaded to the stage-1 cap ("pressure ~ 0") and relaxed there; every
//! relaxation converges, so the prepared state does not depend on the
//! iteration caps; a compaction pressure at or below the cap is refused.

use shearband::stages::prepare::{PrepareParams, Stage1Protocol, prepare};
use shearband::stages::{Level, Monitor, Silent};

/// Collects the events of a stage.
#[derive(Default)]
struct Events(Vec<String>);

impl Monitor for Events {
    fn event(&mut self, _: Level, message: &str) {
        self.0.push(message.to_string());
    }
}

#[test]
fn compaction_then_unloading_ends_stage_1_at_its_cap() {
    let params = PrepareParams {
        particles: 300,
        ..Default::default()
    };
    assert_eq!(params.stage1_compaction(), Some(params.pressure));
    let mut events = Events::default();
    let prepared = prepare(&params, &mut events).unwrap();
    let r = &prepared.report;
    println!("{:#?}\n{:#?}", events.0, r);
    // stage 1 ends unloaded at its cap (the servo's tolerance is 1e-2)...
    assert!(r.stage1.converged, "{:?}", r.stage1);
    assert!(
        (r.stage1_pressure / params.stage1_pressure_cap - 1.0).abs() <= 1e-2,
        "stage 1 ends at {} Pa",
        r.stage1_pressure
    );
    assert!(events.0.iter().any(|e| e.contains("unloading to")));
    // ... so stage 2's volumetric strain is again the strain from ~0 to p0
    assert!(r.stage2.converged && (r.pressure / 2e5 - 1.0).abs() <= 1e-3);
    for d in [
        r.delta0.stage2_volumetric,
        r.delta0.overlap,
        r.delta0.decompression,
    ] {
        assert!((5e-4..2e-3).contains(&d), "Delta0 {d}: {:?}", r.delta0);
    }
    assert!((0.62..0.66).contains(&r.phi), "phi = {}", r.phi);
}

#[test]
fn a_compaction_pressure_at_or_below_the_cap_is_refused() {
    let params = PrepareParams {
        particles: 300,
        stage1_compaction_pressure: Some(1e4),
        ..Default::default()
    };
    let e = prepare(&params, &mut Silent).unwrap_err().to_string();
    assert!(
        e.contains("stage1_compaction_pressure") && e.contains("stage1_pressure_cap"),
        "{e}"
    );
}

/// Doubling every iteration cap of the preparation (stage 1, stage 2 and the
/// decompression's, which is a quarter of stage 2's) changes nothing: each
/// relaxation meets its tolerances before its cap, and relaxations run in
/// rounds of a fixed size, so the trajectory is the same to the bit.
#[test]
fn the_prepared_state_does_not_depend_on_the_iteration_caps() {
    let base = PrepareParams {
        particles: 300,
        seed: 2,
        ..Default::default()
    };
    let mut doubled = base.clone();
    doubled.stage1_relax.max_iterations *= 2;
    doubled.relax.max_iterations *= 2;
    let a = prepare(&base, &mut Silent).unwrap();
    let b = prepare(&doubled, &mut Silent).unwrap();
    assert!(a.report.converged(), "{:#?}", a.report);
    assert_eq!(a.report, b.report);
    let positions =
        |p: &shearband::stages::prepare::Prepared| p.state.system.particles().position.clone();
    assert_eq!(positions(&a), positions(&b));
    assert_eq!(
        a.state.system.cell().matrix(),
        b.state.system.cell().matrix()
    );
}

#[test]
fn a_compaction_pressure_without_compaction_is_refused() {
    let params = PrepareParams {
        particles: 300,
        stage1_protocol: Stage1Protocol::CappedVolume,
        stage1_compaction_pressure: Some(2e5),
        ..Default::default()
    };
    let e = prepare(&params, &mut Silent).unwrap_err().to_string();
    assert!(
        e.contains("stage1_compaction_pressure") && e.contains("capped_volume"),
        "{e}"
    );
}
