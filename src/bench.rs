//! `shearband bench`: time the engine on dense frictional glass packings at
//! about 200 kPa, on 1 and 2 threads, printing one line per case that scripts
//! can read.

use crate::physics::packing::{PackingSpec, compressed_packing};
use crate::physics::relax::{FireParams, PressureServo, RelaxCriteria, fire};
use crate::physics::{EngineParams, Material, System};
use std::time::Instant;

/// One measured case.
#[derive(Debug, Clone)]
pub struct BenchResult {
    pub n: usize,
    pub threads: usize,
    pub friction: f64,
    pub z: f64,
    pub pressure: f64,
    pub us_per_particle_step: f64,
    pub us_per_contact_step: f64,
    pub bytes_per_particle: f64,
    pub neighbor_builds: u64,
}

impl std::fmt::Display for BenchResult {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "bench N={} threads={} mu={} Z={:.2} p={:.3e} us_per_particle_step={:.4} us_per_contact_step={:.4} bytes_per_particle={:.0} rebuilds={}",
            self.n,
            self.threads,
            self.friction,
            self.z,
            self.pressure,
            self.us_per_particle_step,
            self.us_per_contact_step,
            self.bytes_per_particle,
            self.neighbor_builds
        )
    }
}

/// A dense glass packing of `n` spheres (R = 0.1 mm) at about `pressure`,
/// compressed frictionless, then relaxed again with friction `friction`.
pub fn dense_glass_packing(
    n: usize,
    pressure: f64,
    friction: f64,
    seed: u64,
) -> anyhow::Result<System> {
    // Frictionless compression creeps towards denser states for a long time
    // under constant pressure; a timing packing needs only the right density
    // and Z, so it stops early and the frictional relaxation finishes the job.
    let loose = RelaxCriteria {
        unbalanced: 2e-2,
        kinetic: 1e-2,
        stress: 2e-2,
        max_iterations: 100_000,
    };
    let criteria = RelaxCriteria {
        unbalanced: 1e-3,
        kinetic: 1e-4,
        ..loose
    };
    let spec = PackingSpec {
        n,
        radius: 1e-4,
        material: Material::GLASS,
        friction: 0.0,
        pressure,
        seed,
    };
    let (mut system, report) = compressed_packing(&spec, EngineParams::default(), &loose)?;
    eprintln!(
        "packing N={n}: frictionless compression {} iterations, p={:.3e}, unbalanced={:.2e}",
        report.iterations, report.pressure, report.unbalanced
    );
    if friction > 0.0 {
        system.set_friction(friction)?;
        let mut servo = PressureServo::new(pressure, 0.5, 2e-4)?;
        let r = fire(
            &mut system,
            &criteria,
            &FireParams::default(),
            Some(&mut servo),
        )?;
        eprintln!(
            "packing N={n}: frictional relaxation {} iterations, p={:.3e}, unbalanced={:.2e}",
            r.iterations, r.pressure, r.unbalanced
        );
    }
    Ok(system)
}

/// Time `steps` velocity-Verlet steps of `system` on `threads` threads.
pub fn time_steps(system: &System, threads: usize, steps: u64) -> anyhow::Result<BenchResult> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let mut sys = system.clone();
    let (elapsed, builds) = pool.install(|| -> anyhow::Result<_> {
        sys.run(steps / 10 + 1)?;
        let b0 = sys.neighbor_builds();
        let t = Instant::now();
        sys.run(steps)?;
        Ok((t.elapsed().as_secs_f64(), sys.neighbor_builds() - b0))
    })?;
    let n = sys.len();
    let contacts = sys.contact_count();
    Ok(BenchResult {
        n,
        threads,
        friction: sys.friction(),
        z: 2.0 * contacts as f64 / n as f64,
        pressure: sys.stress().pressure(),
        us_per_particle_step: elapsed * 1e6 / (n as f64 * steps as f64),
        us_per_contact_step: elapsed * 1e6 / (contacts.max(1) as f64 * steps as f64),
        bytes_per_particle: sys.memory_bytes() as f64 / n as f64,
        neighbor_builds: builds,
    })
}
