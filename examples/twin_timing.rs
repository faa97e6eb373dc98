//! What two threads could give a step at most on this machine, beside what
//! the team gives: `cargo run --release --example twin_timing -- N [CACHE_FILE]
//! [STEPS] [BURSTS]` (the cache file of `phase_timing`).
//!
//! Each burst times the same `STEPS` steps (`System::run`) from the same
//! packing three ways, one straight after the other, in an order that
//! turns from burst to burst:
//! - **alone**: one copy on one thread;
//! - **twins**: two copies at once, each on a thread of its own, started
//!   together. They share no data, so two cores that did not slow each
//!   other down would each take the time of one alone; `ceiling` = 2 x
//!   alone / (the twins' mean) is the speed-up of two threads that lose
//!   nothing to a split. On a VM whose host slows one vCPU while the other
//!   runs, it is below 2;
//! - **team**: one copy on the two-thread team; `speedup` = alone / team,
//!   and `efficiency` = speedup / ceiling.
//!
//! A VM's speed wanders over seconds, so the bursts are short (a tenth of a
//! second or so) and many: each way then meets the same mix of the host's
//! states. The summary gives the ratios of the summed times, and the
//! median and range of the bursts' own ratios.
use shearband::bench::Spread;
use shearband::physics::System;
use std::sync::Barrier;

/// Wall time of `steps` steps of a copy of `sys` on a pool of `threads`, in
/// us a particle-step, starting when every party of `start` is ready.
fn time_run(sys: &System, steps: u64, threads: usize, start: &Barrier) -> f64 {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let mut s = sys.clone();
    start.wait();
    let t0 = std::time::Instant::now();
    pool.install(|| s.run(steps).unwrap());
    t0.elapsed().as_secs_f64() * 1e6 / (sys.len() as f64 * steps as f64)
}

fn main() {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().map(|s| s.parse().unwrap()).unwrap_or(1000);
    let cache = args.next();
    let steps: u64 = args
        .next()
        .map(|s| s.parse().unwrap())
        .unwrap_or((1_000_000 / n as u64).max(10));
    let bursts: usize = args.next().map(|s| s.parse().unwrap()).unwrap_or(30);
    let sys = shearband::bench::cached_dense_glass_packing(n, cache.as_deref()).unwrap();
    let one = Barrier::new(1);
    let two = Barrier::new(2);
    let (mut alone, mut twins, mut team) = (vec![], vec![], vec![]);
    for burst in 0..bursts {
        for way in 0..3 {
            match (way + burst) % 3 {
                0 => alone.push(time_run(&sys, steps, 1, &one)),
                1 => twins.push(std::thread::scope(|scope| {
                    let a = scope.spawn(|| time_run(&sys, steps, 1, &two));
                    let b = scope.spawn(|| time_run(&sys, steps, 1, &two));
                    0.5 * (a.join().unwrap() + b.join().unwrap())
                })),
                _ => team.push(time_run(&sys, steps, 2, &one)),
            }
        }
    }
    let sum = |xs: &[f64]| xs.iter().sum::<f64>();
    let per_burst = |f: &dyn Fn(usize) -> f64| -> Spread {
        Spread::of(&(0..bursts).map(f).collect::<Vec<_>>()).expect("at least one burst")
    };
    let ceiling = |b: usize| 2.0 * alone[b] / twins[b];
    let speedup = |b: usize| alone[b] / team[b];
    let isa = shearband::physics::simd::active().name();
    println!(
        "twin N={n} isa={isa} steps={steps} bursts={bursts} us/particle-step: alone {} twins {} team {}",
        per_burst(&|b| alone[b]),
        per_burst(&|b| twins[b]),
        per_burst(&|b| team[b])
    );
    println!(
        "twin_summary N={n} isa={isa} sums: ceiling={:.3} speedup={:.3} efficiency={:.3}; per burst: ceiling={} speedup={} efficiency={}",
        2.0 * sum(&alone) / sum(&twins),
        sum(&alone) / sum(&team),
        0.5 * sum(&twins) / sum(&team),
        per_burst(&ceiling),
        per_burst(&speedup),
        per_burst(&|b| speedup(b) / ceiling(b))
    );
}
