//! Where a step's time goes, on 1 and 2 threads:
//! `cargo run --release --example phase_timing -- 8000`.
fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(8000);
    let pool2 = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let sys = pool2.install(|| shearband::bench::dense_glass_packing(n, 2e5, 0.5, 1).unwrap());
    for threads in [1, 2, 1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mut s = sys.clone();
        s.reset_timings();
        pool.install(|| s.run(3000).unwrap());
        let p = s.timings();
        let f = 1e6 / (n as f64 * 3000.0);
        println!(
            "threads {threads}: kick_drift {:.4} neighbours {:.4} pairs {:.4} gather {:.4} us/particle-step",
            p.kick_drift * f,
            p.neighbors * f,
            p.pairs * f,
            p.gather * f
        );
    }
}
