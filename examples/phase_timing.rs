//! Where a step's time goes, on 1 and 2 threads, and what the two other
//! passes over the pairs that a relaxation under a servo runs every
//! iteration cost beside a step (the stress, the affine slip of a strain
//! increment), and the time-step check:
//! `cargo run --release --example phase_timing -- 8000 [CACHE_FILE]`.
//! With a cache file the packing is built once and read back on later runs
//! (a quick loop for work on the kernel); it also prints a checksum of the
//! particles and contacts after the timed steps, so a kernel change that alters a single bit
//! of the trajectory shows.
use shearband::store::codec;

fn main() {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().map(|s| s.parse().unwrap()).unwrap_or(8000);
    let cache = args.next();
    let pool2 = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let sys = pool2
        .install(|| shearband::bench::cached_dense_glass_packing(n, cache.as_deref()))
        .unwrap();
    println!(
        "N={n}: {} pairs in the list, {} touching, {} sliding",
        sys.neighbor_pairs(),
        sys.contact_count(),
        sys.sliding_count()
    );
    for threads in [1, 2, 1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mut s = sys.clone();
        s.reset_timings();
        let t0 = std::time::Instant::now();
        pool.install(|| s.run(3000).unwrap());
        let wall = t0.elapsed().as_secs_f64();
        let p = s.timings();
        let f = 1e6 / (n as f64 * 3000.0);
        // the physical state: particles and contact histories
        let contacts: Vec<_> = s.contacts().collect();
        let mut hasher = blake3::Hasher::new();
        hasher.update(&codec::encode(s.particles()).unwrap());
        hasher.update(&codec::encode(&contacts).unwrap());
        let digest = hasher.finalize();
        println!(
            "threads {threads}: wall {:.4} kick_drift {:.4} neighbours {:.4} pairs {:.4} gather {:.4} us/particle-step; state {}",
            wall * f,
            p.kick_drift * f,
            p.neighbors * f,
            p.pairs * f,
            p.gather * f,
            &digest.to_hex()[..16]
        );
    }
    // a relaxation iteration's other passes, on 1 thread
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| {
        let mut s = sys.clone();
        let calls = 300;
        let per_call = |t: std::time::Instant| t.elapsed().as_secs_f64() * 1e6 / calls as f64;
        let t = std::time::Instant::now();
        for _ in 0..calls {
            s.step().unwrap();
        }
        let step = per_call(t);
        let t = std::time::Instant::now();
        let mut pressure = 0.0;
        for _ in 0..calls {
            pressure += s.stress().pressure();
        }
        let stress = per_call(t);
        let deps = nalgebra::Matrix3::identity() * 1e-9;
        let t = std::time::Instant::now();
        for _ in 0..calls {
            s.deform(&deps).unwrap();
        }
        let deform = per_call(t);
        // the check every 128th step runs on the caller alone
        let dt = s.dt();
        let t = std::time::Instant::now();
        for _ in 0..calls {
            s.check_time_step(dt, "velocity-Verlet").unwrap();
        }
        let check = per_call(t);
        println!(
            "threads 1, one call: step {step:.0} us, stress {stress:.0} us, deform {deform:.0} us, time-step check {check:.1} us (mean pressure {:.6e} Pa)",
            pressure / calls as f64
        );
    });
}
