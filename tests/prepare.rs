//! Stage 1 with a compaction pressure (`prepare.stage1_compaction_pressure`):
//! the frictionless packing compacts at that pressure, is unloaded to the
//! stage-1 cap ("pressure ~ 0") and relaxed there, so stage 2 starts where the
//! default stage 1 ends; a compaction pressure at or below the cap is refused.

use shearband::stages::prepare::{PrepareParams, prepare};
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
        stage1_compaction_pressure: Some(2e5),
        ..Default::default()
    };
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
