//! The team's own cost: phases of almost no work, handed out and waited
//! for, on 2 threads: `cargo run --release --example team_timing -- [PHASES]`.
use shearband::physics::team;
use std::time::Instant;

fn main() {
    let phases: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(200_000);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    pool.install(|| {
        for _ in 0..3 {
            let mut data = vec![0u64; 2];
            let t = Instant::now();
            for _ in 0..phases {
                let pieces = team::split_at_points(&mut data, &[0, 1, 2]);
                let r = team::map_pieces(pieces, |k, p| {
                    p[0] += k as u64;
                    p[0]
                });
                std::hint::black_box(r);
            }
            let us = t.elapsed().as_secs_f64() * 1e6 / phases as f64;
            println!("team phase {us:.3} us");
        }
    });
}
