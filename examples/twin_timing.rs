//! How far two cores can scale the pair kernel and gather when they share
//! nothing: two copies of a frozen packing, each refreshed on its own thread
//! at once, against one copy alone:
//! `cargo run --release --example twin_timing -- CACHE_FILE [CALLS]`
//! (the cache file of `kernel_timing` or `phase_timing`). Where the twins
//! take as long as the single copy, the two cores do not slow each other
//! down through shared caches or memory, and what a split of one packing
//! loses on two threads is the split's own cost.
use shearband::physics::System;
use shearband::store::codec;

/// Pair kernel and gather, in us per particle and call, on this thread alone.
fn time(sys: &System, calls: usize) -> (f64, f64) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let mut s = sys.clone();
    s.reset_timings();
    pool.install(|| {
        for _ in 0..calls {
            s.refresh().unwrap();
        }
    });
    let t = s.timings();
    let f = 1e6 / (s.len() as f64 * calls as f64);
    (t.pairs * f, t.gather * f)
}

fn main() {
    let mut args = std::env::args().skip(1);
    let path = args.next().expect("cache file");
    let calls: usize = args.next().map(|s| s.parse().unwrap()).unwrap_or(1000);
    let sys: System = codec::decode(&std::fs::read(path).unwrap()).unwrap();
    for _ in 0..3 {
        let (pairs, gather) = time(&sys, calls);
        println!("alone: pairs {pairs:.4} gather {gather:.4} us/particle-call");
        let twins = std::thread::scope(|scope| {
            let a = scope.spawn(|| time(&sys, calls));
            let b = scope.spawn(|| time(&sys, calls));
            [a.join().unwrap(), b.join().unwrap()]
        });
        for (pairs, gather) in twins {
            println!("twin:  pairs {pairs:.4} gather {gather:.4} us/particle-call");
        }
    }
}
