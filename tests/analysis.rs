//! Known-answer tests of the analysis module: acoustic tensor and
//! localization (SPEC 7), onset interpolation, stiffness plateaus (SPEC 6).

use proptest::prelude::*;
use shearband::analysis::acoustic::{
    Coefficients, LocalizationParams, Moduli, StiffnessTensor, Verdict, band_normal, det_q,
    evaluate, onset, scan_det_q, scan_min,
};
use shearband::analysis::plateau::{PlateauParams, find_plateaus};

/// Closed form of SPEC 7: det Q = (eta3 + eta6 c^2)(T1 c^4 + T2 c^2 + T3), and a
/// scale of its terms for a relative tolerance.
fn closed_form(eta: [f64; 6], psi_deg: f64) -> (f64, f64) {
    let a = StiffnessTensor::transversely_isotropic(eta);
    let t = Coefficients::from_moduli(&Moduli::from_tensor(&a));
    let c2 = psi_deg.to_radians().cos().powi(2);
    let value = (eta[2] + eta[5] * c2) * t.quadratic(c2);
    let scale = (eta[2].abs() + eta[5].abs()) * (t.t1.abs() + t.t2.abs() + t.t3.abs());
    (value, scale)
}

fn check_closed_form(eta: [f64; 6], psi_deg: f64) -> Result<(), String> {
    let a = StiffnessTensor::transversely_isotropic(eta);
    let direct = det_q(&a, psi_deg);
    let (closed, scale) = closed_form(eta, psi_deg);
    let tol = 1e-9 * scale.max(direct.abs());
    if (direct - closed).abs() <= tol {
        Ok(())
    } else {
        Err(format!(
            "eta {eta:?} psi {psi_deg}: direct {direct:e} closed {closed:e} (tol {tol:e})"
        ))
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]
    #[test]
    fn closed_form_matches_direct_determinant(
        e1 in -1e9f64..1e9, e2 in -1e9f64..1e9, e3 in -1e9f64..1e9,
        e4 in -1e9f64..1e9, e5 in -1e9f64..1e9, e6 in -1e9f64..1e9,
        psi in 0.0f64..=90.0,
    ) {
        let eta = [e1, e2, e3, e4, e5, e6];
        for k in 0..=18 {
            let r = check_closed_form(eta, 5.0 * k as f64);
            prop_assert!(r.is_ok(), "{}", r.unwrap_err());
        }
        let r = check_closed_form(eta, psi);
        prop_assert!(r.is_ok(), "{}", r.unwrap_err());
    }
}

#[test]
fn closed_form_nonsymmetric_example() {
    // eta4 != eta5: no major symmetry, Q not symmetric; the identity still holds.
    let eta = [-2.1e8, 1.3e8, 0.8e8, 0.4e8, 2.2e8, -0.3e8];
    let a = StiffnessTensor::transversely_isotropic(eta);
    assert_ne!(a[(0, 0, 2, 2)], a[(2, 2, 0, 0)]);
    let q = shearband::analysis::acoustic::acoustic(&a, &band_normal(30.0));
    assert!((q[(0, 2)] - q[(2, 0)]).abs() > 1e6);
    for k in 0..=90 {
        check_closed_form(eta, k as f64).unwrap();
    }
}

#[test]
fn isotropic_tensor_has_no_band() {
    for &(lambda, mu) in &[
        (1.0e8, 1.5e8),
        (2.345e8, 0.987e8),
        (3.0e9, 1.0e6),
        (1e-3, 7.0),
    ] {
        let a = StiffnessTensor::isotropic(lambda, mu);
        let m = Moduli::from_tensor(&a);
        let t = Coefficients::from_moduli(&m);
        let s2 = m.scale().powi(2);
        assert!(t.t1.abs() <= 1e-14 * s2, "T1 = {:e}", t.t1);
        assert!(t.t2.abs() <= 1e-14 * s2, "T2 = {:e}", t.t2);
        assert!((t.t3 - mu * (lambda + 2.0 * mu)).abs() <= 1e-14 * s2);
        let l = evaluate(&m, &LocalizationParams::default()).unwrap();
        assert_eq!(l.verdict, Verdict::Isotropic);
        assert!(!l.band_possible());
        assert_eq!(l.discriminant, 0.0);
        assert_eq!(l.discriminant_over_gs4, 0.0);
        assert!(l.psi_deg.is_none() && l.critical_c2.is_none() && l.roots_c2.is_empty());
        // det Q = mu^2 (lambda + 2 mu) > 0 for every normal.
        let expect = mu * mu * (lambda + 2.0 * mu);
        for (psi, d) in scan_det_q(&a, 91) {
            assert!(d > 0.0, "det Q({psi}) = {d:e}");
            assert!(
                (d - expect).abs() <= 1e-12 * expect,
                "det Q({psi}) = {d:e} vs {expect:e}"
            );
        }
    }
}

#[test]
fn double_root_at_chosen_angle() {
    for &psi_star in &[35.0_f64, 48.0, 55.0, 62.5] {
        // At onset tan^2 psi = sqrt(A1111/A3333): pick A1111 from the angle, then
        // A3311 so that (A1212 + A1133)(A1212 + A3311) = (sqrt(A1111 A3333) + A1212)^2,
        // which makes the quadratic in tan^2 psi (and so in c^2) a perfect square.
        let a3333 = 3.0e8;
        let a1111 = a3333 * psi_star.to_radians().tan().powi(4);
        let (a1212, a1133) = (1.0e8, 1.5e8);
        let b = ((a1111 * a3333).sqrt() + a1212).powi(2);
        let a3311 = b / (a1212 + a1133) - a1212;
        let target = Moduli {
            a1111,
            a3333,
            a1133,
            a3311,
            a1212,
        };
        let a = StiffnessTensor::transversely_isotropic_from_moduli(&target, 0.6e8);
        let m = Moduli::from_tensor(&a);
        for (x, y) in [
            (m.a1111, a1111),
            (m.a3333, a3333),
            (m.a1133, a1133),
            (m.a3311, a3311),
            (m.a1212, a1212),
        ] {
            assert!((x - y).abs() <= 1e-12 * y.abs());
        }
        let t = Coefficients::from_moduli(&m);
        assert!(t.discriminant().abs() <= 1e-12 * t.t2 * t.t2);

        let l = evaluate(&m, &LocalizationParams::default()).unwrap();
        assert_eq!(l.verdict, Verdict::Band);
        assert_eq!(l.discriminant, 0.0);
        let psi = l.psi_deg.unwrap();
        assert!((psi - psi_star).abs() < 1e-6, "psi {psi} vs {psi_star}");
        // SPEC 7 identity at onset.
        let tan2 = psi.to_radians().tan().powi(2);
        assert!((tan2 - (m.a1111 / m.a3333).sqrt()).abs() < 1e-9 * tan2);

        // Independent numerical scan of the full tensor.
        let s3 = m.scale().powi(3);
        assert!(
            det_q(&a, psi).abs() <= 1e-9 * s3,
            "det Q at onset {:e}",
            det_q(&a, psi)
        );
        let (psi_min, det_min) = scan_min(&a);
        assert!(
            (psi_min - psi_star).abs() < 0.1,
            "scan min {psi_min} vs {psi_star}"
        );
        assert!(det_min.abs() <= 1e-9 * s3);
        // Away from the root det Q is clearly positive (double root, T1 > 0), on
        // the scale of det Q(90 deg) = A2323 A1212 A3333.
        assert!(t.t1 > 0.0);
        for off in [-10.0, 10.0] {
            let d = det_q(&a, psi_star + off);
            assert!(
                d > 1e-2 * m.a1212.powi(2) * m.a3333,
                "det Q({}) = {d:e}",
                psi_star + off
            );
        }
    }
}

#[test]
fn onset_interpolation() {
    let series = [(0.3, -3.0), (0.35, -1.0), (0.4, 1.0)];
    let g = onset(&series).unwrap();
    assert!((g - 0.375).abs() < 1e-12, "onset {g}");
    assert_eq!(
        onset(&[(0.0, -1.0), (0.1, -2.0), (0.2, -0.5), (0.3, -1e-12)]),
        None
    );
    // Isotropic zero baseline at gamma = 0, then negative: no onset.
    assert_eq!(
        onset(&[(0.0, 0.0), (0.1, -2.0), (0.2, -1.0), (0.3, -0.5)]),
        None
    );
    // ... and the later real crossing is still found.
    let g = onset(&[(0.0, 0.0), (0.1, -2.0), (0.2, -1.0), (0.3, 1.0)]).unwrap();
    assert!((g - 0.25).abs() < 1e-12);
}

/// Deterministic uniform noise in [-1, 1] (xorshift64*).
struct Noise(u64);
impl Noise {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let r = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d);
        (r >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

/// Amplitudes 1e-8 ... 1e-3, 3 per decade (16 points, SPEC 6 default).
fn amplitudes() -> Vec<f64> {
    (0..16).map(|k| 10f64.powf(-8.0 + k as f64 / 3.0)).collect()
}

fn index_of(amps: &[f64], a: f64) -> usize {
    amps.iter()
        .position(|&x| (x / a - 1.0).abs() < 1e-9)
        .unwrap()
}

#[test]
fn plateau_two_levels() {
    let amps = amplitudes();
    let mut noise = Noise(0x9e37_79b9_7f4a_7c15);
    let sweep: Vec<(f64, f64)> = amps
        .iter()
        .map(|&a| {
            let x = a.log10();
            let v = if x <= -6.0 {
                400e6
            } else if x < -5.0 {
                // smooth (cosine) transition 400 -> 150 MPa over one decade
                let t = x + 6.0;
                400e6 - 250e6 * 0.5 * (1.0 - (std::f64::consts::PI * t).cos())
            } else if x <= -4.0 + 1e-9 {
                150e6
            } else {
                // breakdown: A ~ a^-0.6 beyond 1e-4
                150e6 * 10f64.powf(-0.6 * (x + 4.0))
            };
            (a, v * (1.0 + 1e-3 * noise.next()))
        })
        .collect();
    let r = find_plateaus(&sweep, &PlateauParams::default()).unwrap();
    let e = r.elastic.expect("elastic plateau");
    let i = r.inelastic.expect("inelastic plateau");
    let close = |got: usize, want: usize| got.abs_diff(want) <= 1;
    assert!(close(e.indices[0], index_of(&amps, 1e-8)), "{e:?}");
    assert!(
        close(*e.indices.last().unwrap(), index_of(&amps, 1e-6)),
        "{e:?}"
    );
    assert!(close(i.indices[0], index_of(&amps, 1e-5)), "{i:?}");
    assert!(
        close(*i.indices.last().unwrap(), index_of(&amps, 1e-4)),
        "{i:?}"
    );
    assert!((e.value / 400e6 - 1.0).abs() < 2e-3, "{}", e.value);
    assert!((i.value / 150e6 - 1.0).abs() < 2e-3, "{}", i.value);
    assert!(e.spread <= 0.01 && i.spread <= 0.03);
    assert!(i.first_amplitude <= 5e-5 && 5e-5 <= i.last_amplitude);
}

#[test]
fn plateau_elastic_then_monotone_decay() {
    let amps = amplitudes();
    let mut noise = Noise(12345);
    let sweep: Vec<(f64, f64)> = amps
        .iter()
        .map(|&a| {
            let x = a.log10();
            let v = if x <= -6.0 {
                400e6
            } else {
                400e6 * 10f64.powf(-0.2 * (x + 6.0))
            };
            (a, v * (1.0 + 1e-3 * noise.next()))
        })
        .collect();
    let r = find_plateaus(&sweep, &PlateauParams::default()).unwrap();
    let e = r.elastic.expect("elastic plateau");
    assert!(
        e.indices[0] <= 1 && e.indices.last().unwrap().abs_diff(6) <= 1,
        "{e:?}"
    );
    assert!(r.inelastic.is_none(), "invented {:?}", r.inelastic);
    assert!(
        r.notes.iter().any(|n| n.contains("no second")),
        "{:?}",
        r.notes
    );
}

#[test]
fn plateau_pure_noise_finds_nothing() {
    let amps = amplitudes();
    let mut noise = Noise(0xdead_beef_cafe_f00d);
    let sweep: Vec<(f64, f64)> = amps
        .iter()
        .map(|&a| (a, 300e6 * (1.0 + 0.2 * noise.next())))
        .collect();
    let r = find_plateaus(&sweep, &PlateauParams::default()).unwrap();
    assert!(r.elastic.is_none(), "{:?}", r.elastic);
    assert!(r.inelastic.is_none(), "{:?}", r.inelastic);
    assert!(r.notes.iter().any(|n| n.contains("no elastic")));
}

/// The first case: T1 < 0, D > 0 automatically, the vertex inside
/// [0, 1], and yet P > 0 on all of [0, 1] (P(0) = 3, P(1) = 5): no band.
/// The vertex reading said band.
#[test]
fn negative_t1_without_a_root_in_the_unit_interval_is_stable() {
    let m = Moduli {
        a1111: 5.0,
        a3333: 3.0,
        a1133: 0.5,
        a3311: 0.5,
        a1212: 1.0,
    };
    let l = evaluate(&m, &LocalizationParams::default()).unwrap();
    assert!(
        (l.coefficients.t1 + 5.75).abs() < 1e-12,
        "{:?}",
        l.coefficients
    );
    assert!(l.discriminant > 0.0);
    assert!(l.paper_band, "the vertex reading calls it a band");
    assert_eq!(l.verdict, Verdict::Stable);
    assert!(l.roots_c2.is_empty() && l.band_psi_deg.is_empty());
    // the smallest P on [0, 1] is at c2 = 0 (T3 = 3)
    assert_eq!(l.critical_c2, Some(0.0));
    assert!((l.margin - 3.0).abs() < 1e-12);
    // the full tensor agrees: det Q > 0 at every angle
    let a = StiffnessTensor::transversely_isotropic_from_moduli(&m, 0.7);
    assert!(scan_min(&a).1 > 0.0);
}

/// The second case: T1 > 0, D > 0, the vertex outside [0, 1], one
/// root inside (post-peak softening, A1111 < 0, so P(1) = A1111 A1212 < 0):
/// a band, for normals from the axis (psi = 0) to the root's angle.
#[test]
fn one_root_inside_with_the_vertex_outside_is_a_band_at_the_roots_angle() {
    let m = Moduli {
        a1111: -0.5,
        a3333: 3.0,
        a1133: -0.5,
        a3311: -0.5,
        a1212: 1.0,
    };
    let l = evaluate(&m, &LocalizationParams::default()).unwrap();
    let c = l.coefficients;
    let vertex = -c.t2 / (2.0 * c.t1);
    assert!(c.t1 > 0.0 && l.discriminant > 0.0 && vertex > 1.0, "{c:?}");
    assert!(!l.paper_band, "the vertex reading misses it");
    assert_eq!(l.verdict, Verdict::Band);
    assert_eq!(l.roots_c2.len(), 1);
    let root = l.roots_c2[0];
    assert!(c.quadratic(root).abs() < 1e-12);
    let psi_root = root.sqrt().acos().to_degrees();
    assert_eq!(l.band_psi_deg.len(), 1);
    let [lo, hi] = l.band_psi_deg[0];
    assert_eq!(lo, 0.0);
    assert!((hi - psi_root).abs() < 1e-12, "{hi} vs {psi_root}");
    // det Q of the full tensor: zero at the root's angle, < 0 inside the
    // range, > 0 beyond it
    let a = StiffnessTensor::transversely_isotropic_from_moduli(&m, 0.7);
    let s3 = m.scale().powi(3);
    assert!(det_q(&a, psi_root).abs() < 1e-12 * s3);
    assert!(det_q(&a, 0.5 * psi_root) < 0.0);
    assert!(det_q(&a, psi_root + 5.0) > 0.0);
    assert!(l.margin < 0.0);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]
    /// On random transversely isotropic tensors, softening ones included,
    /// the root-based verdict and a direct scan of det Q agree (where the
    /// scan's minimum is not within rounding of 0), and every reported band
    /// range is where det Q <= 0.
    #[test]
    fn roots_and_scan_of_det_q_agree(
        a1111 in -2.0f64..10.0, a3333 in 0.2f64..10.0,
        a1133 in -2.0f64..5.0, a3311 in -2.0f64..5.0,
        a1212 in 0.05f64..5.0, a2323 in 0.05f64..5.0,
        scale in prop::sample::select(vec![1.0, 1e8]),
    ) {
        let m = Moduli {
            a1111: a1111 * scale,
            a3333: a3333 * scale,
            a1133: a1133 * scale,
            a3311: a3311 * scale,
            a1212: a1212 * scale,
        };
        let a = StiffnessTensor::transversely_isotropic_from_moduli(&m, a2323 * scale);
        let l = evaluate(&m, &LocalizationParams::default()).unwrap();
        let (psi_min, min) = scan_min(&a);
        let s3 = a.max_abs().powi(3);
        if min.abs() > 1e-9 * s3 {
            prop_assert_eq!(
                l.band_possible(), min < 0.0,
                "verdict {:?}, scan min {:e} at {} deg, T {:?}", l.verdict, min, psi_min, l.coefficients
            );
        }
        for [lo, hi] in &l.band_psi_deg {
            let mid = 0.5 * (lo + hi);
            prop_assert!(det_q(&a, mid) <= 1e-9 * s3, "det Q({}) = {:e}", mid, det_q(&a, mid));
        }
        if l.verdict == Verdict::Stable {
            prop_assert!(l.margin > 0.0);
            prop_assert!(det_q(&a, l.psi_deg.unwrap()) > 0.0);
        }
    }
}
