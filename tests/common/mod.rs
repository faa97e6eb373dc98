//! Shared helpers for the integration tests: small packings built quickly,
//! the binary run from a test (`cli`) and the files it writes checked
//! against their schemas (`schema`).
#![allow(dead_code)]

pub mod cli;
pub mod schema;

use nalgebra::Vector3;
use shearband::physics::packing::{PackingSpec, compressed_packing};
use shearband::physics::relax::RelaxCriteria;
use shearband::physics::rng::SplitMix64;
use shearband::physics::{EngineParams, Material, System};

/// A small frictionless glass packing compressed to about `pressure` (Pa).
pub fn glass_packing(n: usize, pressure: f64, params: EngineParams, seed: u64) -> System {
    packing_to(n, pressure, params, 2e-2, seed)
}

/// The same, relaxed until the unbalanced-force ratio is below `unbalanced`.
pub fn relaxed_glass_packing(n: usize, pressure: f64, unbalanced: f64, seed: u64) -> System {
    packing_to(n, pressure, EngineParams::default(), unbalanced, seed)
}

fn packing_to(n: usize, pressure: f64, params: EngineParams, unbalanced: f64, seed: u64) -> System {
    let criteria = RelaxCriteria {
        unbalanced,
        kinetic: 1e-2,
        stress: 2e-2,
        max_iterations: 200_000,
    };
    let spec = PackingSpec {
        n,
        radius: 1e-4,
        material: Material::GLASS,
        friction: 0.0,
        pressure,
        seed,
    };
    let (system, report) = compressed_packing(&spec, params, &criteria).expect("packing");
    assert!(report.converged, "packing did not converge: {report:?}");
    system
}

/// Random velocities of magnitude ~`speed` (m/s) and spins ~`speed / R`.
pub fn stir(system: &mut System, speed: f64, seed: u64) {
    let mut rng = SplitMix64::new(seed);
    let mut r = || 2.0 * rng.uniform() - 1.0;
    for i in 0..system.len() {
        system.velocities_mut()[i] = Vector3::new(r(), r(), r()) * speed;
        system.spins_mut()[i] = Vector3::new(r(), r(), r()) * (speed / 1e-4);
    }
    system.refresh().unwrap();
}
