//! `shearband bench`: time the engine on dense glass packings at about
//! 200 kPa, frictional (mu = 0.5: Hertz-Mindlin with rotations) and
//! frictionless (mu = 0: the kernel without tangential history, torques or
//! rotations), on 1 and 2 threads, printing one line per case that scripts
//! can read, with the engine's heap per particle and the process's peak
//! resident memory.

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
    /// The pair kernel's instruction set ([`crate::physics::simd::active`]).
    pub isa: &'static str,
    /// Peak resident set of the process so far (bytes; Linux only), packing
    /// construction included. See [`reset_peak_memory`].
    pub peak_rss_bytes: Option<u64>,
}

impl std::fmt::Display for BenchResult {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "bench N={} threads={} mu={} isa={} Z={:.2} p={:.3e} us_per_particle_step={:.4} us_per_contact_step={:.4} bytes_per_particle={:.0} rebuilds={} peak_rss_mb={}",
            self.n,
            self.threads,
            self.friction,
            self.isa,
            self.z,
            self.pressure,
            self.us_per_particle_step,
            self.us_per_contact_step,
            self.bytes_per_particle,
            self.neighbor_builds,
            match self.peak_rss_bytes {
                Some(b) => format!("{:.1}", b as f64 / 1048576.0),
                None => "n/a".into(),
            }
        )
    }
}

/// Frictionless compression creeps towards denser states for a long time
/// under constant pressure; a timing packing needs only the right density and
/// Z, so it stops early and a second relaxation finishes the job.
const LOOSE: RelaxCriteria = RelaxCriteria {
    unbalanced: 2e-2,
    kinetic: 1e-2,
    stress: 2e-2,
    max_iterations: 100_000,
};

/// What the second relaxation reaches before timing.
const TIMED: RelaxCriteria = RelaxCriteria {
    unbalanced: 1e-3,
    kinetic: 1e-4,
    ..LOOSE
};

/// A dense glass packing of `n` spheres (R = 0.1 mm) at about `pressure`,
/// compressed frictionless, then relaxed again with friction `friction`.
pub fn dense_glass_packing(
    n: usize,
    pressure: f64,
    friction: f64,
    seed: u64,
) -> anyhow::Result<System> {
    let base = compressed_glass_packing(n, pressure, seed)?;
    with_friction(&base, friction, pressure)
}

/// [`dense_glass_packing`] (200 kPa, mu = 0.5, seed 1) read back from
/// `cache` where that file holds one of `n` spheres, else built and written
/// there: the timing examples' quick loop for work on the kernel.
pub fn cached_dense_glass_packing(n: usize, cache: Option<&str>) -> anyhow::Result<System> {
    let cached: Option<System> = cache
        .and_then(|path| std::fs::read(path).ok())
        .and_then(|bytes| crate::store::codec::decode(&bytes).ok());
    match cached {
        Some(s) if s.len() == n => Ok(s),
        _ => {
            let s = dense_glass_packing(n, 2e5, 0.5, 1)?;
            if let Some(path) = cache {
                std::fs::write(path, crate::store::codec::encode(&s)?)?;
            }
            Ok(s)
        }
    }
}

/// The frictionless compression of [`dense_glass_packing`], loosely relaxed.
pub fn compressed_glass_packing(n: usize, pressure: f64, seed: u64) -> anyhow::Result<System> {
    let spec = PackingSpec {
        n,
        radius: 1e-4,
        material: Material::GLASS,
        friction: 0.0,
        pressure,
        seed,
    };
    let (system, report) = compressed_packing(&spec, EngineParams::default(), &LOOSE)?;
    eprintln!(
        "packing N={n}: frictionless compression {} iterations, p={:.3e}, unbalanced={:.2e}",
        report.iterations, report.pressure, report.unbalanced
    );
    Ok(system)
}

/// The timed state from a [`compressed_glass_packing`], relaxed again with
/// friction `friction` under the pressure servo. With friction this takes a
/// hundred iterations; without, the packing creeps on (at N = 8000 it is not
/// relaxed after 1e5 iterations, and at fixed volume it unjams), so the
/// frictionless relaxation stops after 3e4 iterations and the timed steps
/// may include a few neighbour rebuilds (the line counts them).
pub fn with_friction(base: &System, friction: f64, pressure: f64) -> anyhow::Result<System> {
    let mut system = base.clone();
    let n = system.len();
    system.set_friction(friction)?;
    let mut servo = PressureServo::new(pressure, 0.5, 2e-4)?;
    let criteria = if friction > 0.0 {
        TIMED
    } else {
        RelaxCriteria {
            max_iterations: 30_000,
            ..TIMED
        }
    };
    let r = fire(
        &mut system,
        &criteria,
        &FireParams::default(),
        Some(&mut servo),
    )?;
    eprintln!(
        "packing N={n}: relaxation with mu={friction} {} iterations, p={:.3e}, unbalanced={:.2e}",
        r.iterations, r.pressure, r.unbalanced
    );
    Ok(system)
}

/// Peak resident set of this process (bytes), from /proc/self/status (VmHWM);
/// None where that is not available.
pub fn peak_memory() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Restart the peak-memory count at the current resident set (Linux: writing
/// 5 to /proc/self/clear_refs), so that [`peak_memory`] covers what follows.
/// Returns whether it could.
pub fn reset_peak_memory() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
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
        isa: crate::physics::simd::active().name(),
        peak_rss_bytes: peak_memory(),
    })
}

/// Median, least and largest of some measurements.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    pub median: f64,
    pub min: f64,
    pub max: f64,
}

impl Spread {
    /// Of `values` (None where there are none or one is not a number); the
    /// median of an even count is the mean of the middle two.
    pub fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() || values.iter().any(|v| v.is_nan()) {
            return None;
        }
        Some(Self {
            median: crate::analysis::plateau::median(values),
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        })
    }
}

impl std::fmt::Display for Spread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:.4} ({:.4}-{:.4})", self.median, self.min, self.max)
    }
}

/// The summary of interleaved rounds of one case (N, mu) on several thread
/// counts: each count's time per particle-step, and its speed-up over the
/// first count within each round (a noisy machine slows whole rounds, so
/// a speed-up is taken between runs next to each other, not between
/// medians). `rounds[r]` holds round r's results, one per thread count,
/// in the same order every round.
pub fn summarize_rounds(rounds: &[Vec<BenchResult>]) -> Vec<String> {
    let Some(first) = rounds.first() else {
        return Vec::new();
    };
    let mut lines = Vec::new();
    for (k, case) in first.iter().enumerate() {
        let times: Vec<f64> = rounds.iter().map(|r| r[k].us_per_particle_step).collect();
        let speedups: Vec<f64> = rounds
            .iter()
            .map(|r| r[0].us_per_particle_step / r[k].us_per_particle_step)
            .collect();
        let (Some(t), Some(s)) = (Spread::of(&times), Spread::of(&speedups)) else {
            continue;
        };
        lines.push(format!(
            "summary N={} threads={} mu={} isa={} rounds={} us_per_particle_step={} speedup_over_threads={}: {}",
            case.n,
            case.threads,
            case.friction,
            case.isa,
            rounds.len(),
            t,
            first[0].threads,
            s
        ));
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Median of odd and even counts, the range, and no spread of nothing.
    #[test]
    fn a_spread_is_the_median_and_range() {
        let s = Spread::of(&[3.0, 1.0, 2.0]).unwrap();
        assert_eq!((s.median, s.min, s.max), (2.0, 1.0, 3.0));
        let s = Spread::of(&[4.0, 1.0, 3.0, 2.0]).unwrap();
        assert_eq!((s.median, s.min, s.max), (2.5, 1.0, 4.0));
        assert_eq!(Spread::of(&[]), None);
        assert_eq!(Spread::of(&[1.0, f64::NAN]), None);
    }

    /// A round's speed-up is taken within the round: two rounds, the second
    /// twice as slow on both counts, give the same speed-up twice.
    #[test]
    fn speedups_are_taken_within_rounds() {
        let case = |threads, us| BenchResult {
            n: 8000,
            threads,
            friction: 0.5,
            z: 5.9,
            pressure: 2e5,
            us_per_particle_step: us,
            us_per_contact_step: us / 3.0,
            bytes_per_particle: 539.0,
            neighbor_builds: 0,
            isa: "avx2",
            peak_rss_bytes: None,
        };
        let rounds = vec![
            vec![case(1, 0.12), case(2, 0.075)],
            vec![case(1, 0.24), case(2, 0.15)],
        ];
        let lines = summarize_rounds(&rounds);
        assert_eq!(lines.len(), 2);
        assert!(lines[0].contains("threads=1 ") && lines[0].contains(": 1.0000 (1.0000-1.0000)"));
        assert!(
            lines[1].contains("us_per_particle_step=0.1125 (0.0750-0.1500)"),
            "{}",
            lines[1]
        );
        assert!(
            lines[1].contains(": 1.6000 (1.6000-1.6000)"),
            "{}",
            lines[1]
        );
    }

    /// The peak follows a 64 MiB allocation, and a reset brings it back down
    /// once the allocation is freed.
    #[cfg(target_os = "linux")]
    #[test]
    fn peak_memory_follows_allocations_and_resets() {
        let before = peak_memory().expect("VmHWM");
        let block = vec![1u8; 64 << 20];
        std::hint::black_box(&block);
        let with = peak_memory().unwrap();
        assert!(with >= before.max(64 << 20), "{before} -> {with}");
        drop(block);
        if reset_peak_memory() {
            let after = peak_memory().unwrap();
            assert!(after + (32 << 20) < with, "{with} -> {after} after reset");
        }
    }
}
