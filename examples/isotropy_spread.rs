//! How far from isotropic the isotropic state of a small packing is: the
//! differences of its moduli that isotropy makes equal, over seeds 1-8, in
//! percent of A1111 (probes at 1e-7): the spread `tests/probe.rs` bounds.
//! `cargo run --release --example isotropy_spread -- 250`
use shearband::stages::Silent;
use shearband::stages::prepare::{PrepareParams, prepare};
use shearband::stages::probe::{
    Direction, ForwardSigns, ProbeParams, Sign, probe, relax_reference,
};
fn main() {
    let n: usize = std::env::args().nth(1).unwrap().parse().unwrap();
    for seed in 1..=8u64 {
        let params = PrepareParams {
            particles: n,
            seed,
            ..Default::default()
        };
        let state = prepare(&params, &mut Silent).unwrap().state;
        let pp = ProbeParams::default();
        let reference = relax_reference(&state, 1e-7, ForwardSigns::ISOTROPIC, &pp).unwrap();
        let r = |d| probe(&reference, d, Sign::Forward, 1e-7, &pp, |_, _| {}).unwrap();
        let (p11, p22, p33, p12, p13) = (
            r(Direction::E11),
            r(Direction::E22),
            r(Direction::E33),
            r(Direction::E12),
            r(Direction::E13),
        );
        let a11 = p11.modulus(0, 0);
        let s = |a: f64, b: f64| 100.0 * (a - b).abs() / a11;
        println!(
            "N={n} seed {seed}: 22-33 {:.2}% 11-33 {:.2}% 11-22 {:.2}% 1122-1133 {:.2}% 1212-1313 {:.2}%",
            s(p22.modulus(1, 1), p33.modulus(2, 2)),
            s(a11, p33.modulus(2, 2)),
            s(a11, p22.modulus(1, 1)),
            s(p22.modulus(0, 0), p33.modulus(0, 0)),
            s(p12.modulus(0, 1), p13.modulus(0, 2))
        );
    }
}
