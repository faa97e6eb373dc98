fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(1000);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| {
        let mut sys = shearband::bench::dense_glass_packing(n, 2e5, 0.5, 1).unwrap();
        let t = std::time::Instant::now();
        sys.run(60000).unwrap();
        eprintln!(
            "pairs/particle {:.2} contacts/particle {:.2}",
            sys.neighbor_pairs() as f64 / n as f64,
            sys.contact_count() as f64 / n as f64
        );
        eprintln!(
            "us/particle-step {:.4}",
            t.elapsed().as_secs_f64() * 1e6 / (n as f64 * 60000.0)
        );
    });
}
