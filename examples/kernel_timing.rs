//! The pair kernel and gather alone, on a frozen packing (no motion), on 1
//! thread or more:
//! `cargo run --release --example kernel_timing -- CACHE_FILE [CALLS] [THREADS]`.
use shearband::physics::System;
use shearband::store::codec;

fn main() {
    let mut args = std::env::args().skip(1);
    let path = args.next().expect("cache file");
    let calls: usize = args.next().map(|s| s.parse().unwrap()).unwrap_or(2000);
    let threads: usize = args.next().map(|s| s.parse().unwrap()).unwrap_or(1);
    let sys: System = codec::decode(&std::fs::read(path).unwrap()).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let n = sys.len() as f64;
    for _ in 0..3 {
        let mut s = sys.clone();
        s.reset_timings();
        pool.install(|| {
            for _ in 0..calls {
                let _ = s.refresh();
            }
        });
        let t = s.timings();
        let f = 1e6 / (n * calls as f64);
        println!(
            "pairs {:.4} gather {:.4} us/particle-call",
            t.pairs * f,
            t.gather * f
        );
    }
}
