//! How stage 1 of the preparation behaves (docs/tradeoff.md): prints phi, p,
//! Z and the unbalanced ratio every 10 000 iterations, then the report.
//!
//! `cargo run --release --example prepare_study -- N CAP PHI1 MAX_ITERATIONS`
//! e.g. `-- 1000 1e4 0.64 400000` (the default stage 1 at N = 1000) or
//! `-- 4000 1e4 0.64 400000 2e5` (compaction at p0, then unloading to 1e4 Pa).
//! A sixth argument is the seed (default 1); `-` as the fifth means no
//! compaction.
use shearband::physics::System;
use shearband::stages::prepare::{PrepareParams, prepare};
use shearband::stages::{Level, Monitor, Sample};

/// Prints every fifth sample (a sample per 2000-iteration round).
struct Print(u64);

impl Monitor for Print {
    fn sample(&mut self, s: &Sample, _: &System) {
        self.0 += 1;
        if self.0 % 5 == 1 {
            let o = &s.observables;
            eprintln!(
                "{} {} phi {:.5} p {:.4e} Z {:.3} unbalanced {:.3e}",
                s.stage, s.step, o.phi, o.pressure, o.z, o.unbalanced
            );
        }
    }
    fn event(&mut self, _: Level, m: &str) {
        eprintln!("event: {m}");
    }
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let arg = |k: usize, what: &str| -> f64 {
        a.get(k)
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("argument {k} ({what}) missing or not a number"))
    };
    let mut p = PrepareParams {
        particles: arg(1, "N") as usize,
        stage1_pressure_cap: arg(2, "stage-1 pressure cap, Pa"),
        stage1_solid_fraction: arg(3, "stage-1 solid fraction"),
        ..Default::default()
    };
    p.stage1_relax.max_iterations = arg(4, "stage-1 iteration cap") as u64;
    // optional: compact at this pressure first (prepare.stage1_compaction_pressure)
    p.stage1_compaction_pressure = a
        .get(5)
        .filter(|s| *s != "-")
        .map(|_| arg(5, "compaction pressure, Pa"));
    if a.len() > 6 {
        p.seed = arg(6, "seed") as u64;
    }
    let t = std::time::Instant::now();
    let r = prepare(&p, &mut Print(0)).expect("preparation failed");
    eprintln!("{:.1} s\n{:#?}", t.elapsed().as_secs_f64(), r.report);
}
