//! How far each step's overlap ratio delta/delta_old strays from 1 for the
//! unloading contacts of a packing (the tangential rescale takes
//! sqrt(delta/delta_old) from a series within 1e-3 of 1, a square root
//! beyond): 200 steps of a stored system, a histogram by decade.
//! `cargo run --release --example rescale_ratios -- /tmp/pack8000.bin`
//! (the packing `phase_timing` stores).
use shearband::physics::System;
use shearband::store::codec;
use std::collections::HashMap;

fn main() {
    let path = std::env::args()
        .nth(1)
        .expect("a system file (see phase_timing)");
    let mut sys: System = codec::decode(&std::fs::read(path).unwrap()).unwrap();
    let bounds = [1e-6, 1e-5, 1e-4, 1e-3, 1e-2];
    let mut bins = [0usize; 6];
    let (mut contacts, mut unloading) = (0usize, 0usize);
    for _ in 0..200 {
        let before: HashMap<(u32, u32), f64> =
            sys.contacts().map(|(i, j, h)| ((i, j), h.delta)).collect();
        sys.step().unwrap();
        for (i, j, h) in sys.contacts() {
            let Some(&old) = before.get(&(i, j)) else {
                continue;
            };
            if old > 0.0 && h.delta > 0.0 {
                contacts += 1;
                if h.delta < old {
                    unloading += 1;
                    let y = (h.delta / old - 1.0).abs();
                    bins[bounds.iter().filter(|&&b| y >= b).count()] += 1;
                }
            }
        }
    }
    println!("contact-steps {contacts}, unloading {unloading}");
    for (k, n) in bins.iter().enumerate() {
        let range = match k {
            0 => format!("< {:e}", bounds[0]),
            5 => format!(">= {:e}", bounds[4]),
            _ => format!("{:e} .. {:e}", bounds[k - 1], bounds[k]),
        };
        println!("|delta/delta_old - 1| {range}: {n}");
    }
}
