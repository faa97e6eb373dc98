use shearband::stages::*;
struct Print(std::time::Instant);
impl Monitor for Print {
    fn sample(&mut self, s: &Sample, _: &shearband::physics::System) {
        let o = &s.observables;
        if s.stage != "shear" || s.step.is_multiple_of(10) {
            println!(
                "{:>16} step {:>6} it {:>6} g/D0 {:>7.3} p {:.4e} q/p0 {:.4} qN {:.4} qT {:.4} phi {:.4} Z {:.3} slide {:.3} unb {:.2e} t {:.1}",
                s.stage,
                s.step,
                s.relax_iterations,
                s.gamma_over_delta0.unwrap_or(0.0),
                o.pressure,
                o.q / s.p0,
                o.q_normal / s.p0,
                o.q_tangential / s.p0,
                o.phi,
                o.z,
                o.sliding_fraction,
                o.unbalanced,
                self.0.elapsed().as_secs_f64()
            );
        }
    }
    fn event(&mut self, _l: Level, m: &str) {
        println!("EVENT {m}");
    }
}
fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(500);
    let until: f64 = std::env::args()
        .nth(2)
        .map(|s| s.parse().unwrap())
        .unwrap_or(0.5);
    let mut mon = Print(std::time::Instant::now());
    let params = prepare::PrepareParams {
        particles: n,
        ..Default::default()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    pool.install(|| {
        let prep = prepare::prepare(&params, &mut mon).unwrap();
        println!("{:?}", prep.report);
        let sp = shear::ShearParams::default();
        let seg = shear::shear(
            &prep.state,
            &sp,
            params.pressure,
            prep.report.delta0.overlap,
            until,
            &mut mon,
        )
        .unwrap();
        println!(
            "rows {} unconverged {}",
            seg.rows.len(),
            seg.unconverged_steps
        );
    });
}
