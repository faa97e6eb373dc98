//! Probes of a frozen isotropic state (gamma = 0): the elastic plateau is flat
//! from 1e-8 to 1e-6 (numerical stability at the small extreme), forward and
//! reverse probes agree at small amplitude, the isotropic state is isotropic
//! within the spread of such small packings, and probes are bit-identical on
//! 1 and 2 threads.

use shearband::stages::PackingState;
use shearband::stages::Silent;
use shearband::stages::prepare::{PrepareParams, prepare};
use shearband::stages::probe::{
    ContactChanges, Direction, ForwardSigns, ProbeParams, ProbeResult, Sign, amplitudes, probe,
    relax_reference,
};
use std::sync::OnceLock;

/// One prepared state shared by the tests (preparing is the slow part).
fn isotropic_state() -> &'static PackingState {
    static STATE: OnceLock<PackingState> = OnceLock::new();
    STATE.get_or_init(|| {
        let params = PrepareParams {
            particles: 250,
            seed: 3,
            ..Default::default()
        };
        prepare(&params, &mut Silent).unwrap().state
    })
}

fn run(state: &PackingState, d: Direction, sign: Sign, a: f64) -> ProbeResult {
    let params = ProbeParams::default();
    let reference = relax_reference(state, a, ForwardSigns::ISOTROPIC, &params).unwrap();
    let r = probe(&reference, d, sign, a, &params, |_, _| {}).unwrap();
    assert!(
        r.converged(),
        "probe {d:?} {a:e} did not converge: {:?}",
        r.probed
    );
    r
}

#[test]
fn isotropic_state_probes() {
    let state = isotropic_state();
    // elastic plateau, flat within 1% from 1e-8 to 1e-6
    let a1111: Vec<f64> = [1e-8, 1e-7, 1e-6]
        .iter()
        .map(|&a| run(state, Direction::E11, Sign::Forward, a).modulus(0, 0))
        .collect();
    println!("A1111 at 1e-8, 1e-7, 1e-6: {a1111:?} Pa");
    for v in &a1111 {
        assert!(
            (v / a1111[2] - 1.0).abs() < 0.01,
            "elastic plateau not flat: {a1111:?}"
        );
    }
    // SPEC order of magnitude: elastic A1111 of a few hundred MPa at 200 kPa
    assert!((1e8..2e9).contains(&a1111[0]));

    // forward and reverse agree at small amplitude
    let reverse = run(state, Direction::E11, Sign::Reverse, 1e-7).modulus(0, 0);
    println!("A1111 forward {:.4e}, reverse {reverse:.4e}", a1111[1]);
    assert!((reverse / a1111[1] - 1.0).abs() < 0.01);

    // the isotropic state: A2222 = A3333 = A1111, A1122 = A1133, A1212 = A1313
    let p22 = run(state, Direction::E22, Sign::Forward, 1e-7);
    let p33 = run(state, Direction::E33, Sign::Forward, 1e-7);
    let p12 = run(state, Direction::E12, Sign::Forward, 1e-7);
    let p13 = run(state, Direction::E13, Sign::Forward, 1e-7);
    // Differences relative to the stiffness scale A1111, bounded by the
    // spread of 250-sphere packings: over seeds 1-8 (`cargo run --release
    // --example isotropy_spread -- 250`) the diagonal moduli differ by up to
    // 6.8% of A1111 (11 of 24 pairs beyond 3%), A1122 and A1133 by up to
    // 2.9%, A1212 and A1313 by up to 2.6%. (Sheared, the paper pipeline's
    // elastic A1111 and A3333 differ by 9% of A1111 at gamma/Delta0 = 0.1
    // and 17% at 0.2.)
    let scale = a1111[1];
    let checks = [
        ("A2222 vs A3333", p22.modulus(1, 1), p33.modulus(2, 2), 0.08),
        ("A1122 vs A1133", p22.modulus(0, 0), p33.modulus(0, 0), 0.03),
        ("A1212 vs A1313", p12.modulus(0, 1), p13.modulus(0, 2), 0.03),
        ("A1111 vs A3333", a1111[1], p33.modulus(2, 2), 0.08),
    ];
    for (name, a, b, bound) in checks {
        let own = (a - b).abs() / a.abs().max(b.abs());
        let of_scale = (a - b).abs() / scale;
        println!(
            "{name}: {a:.4e} vs {b:.4e} ({:.2}% of the scale A1111, {:.2}% of itself)",
            100.0 * of_scale,
            100.0 * own
        );
        assert!(of_scale < bound, "{name}: {a:e} vs {b:e}");
    }
    // shear modulus far from zero: the affine tangential increment reached the springs
    assert!(p12.modulus(0, 1) > 0.2 * a1111[1]);
}

#[test]
fn probes_are_bit_identical_on_one_and_two_threads() {
    let state = isotropic_state();
    let go = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| run(state, Direction::E12, Sign::Forward, 1e-5))
    };
    let (a, b) = (go(1), go(2));
    let bits = |r: &ProbeResult| r.dsigma.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a.probed.iterations, b.probed.iterations);
}

#[test]
fn amplitudes_outside_the_range_are_refused() {
    let state = isotropic_state();
    for a in [0.0, -1e-6, 0.2, f64::NAN] {
        let err = relax_reference(state, a, ForwardSigns::ISOTROPIC, &ProbeParams::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("amplitude") && err.contains("(0, 0.1]"),
            "{err}"
        );
    }
}

#[test]
fn forward_signs_follow_the_loading_path() {
    // compression at constant mean pressure: the servo extends the sides
    let rows: Vec<[f64; 3]> = (0..10)
        .map(|k| [-4e-6 * k as f64, 1e-6 * k as f64, 2e-6 * k as f64])
        .collect();
    let f = ForwardSigns::from_strains(&rows);
    assert_eq!(
        (f.e11, f.e22, f.e33, f.e12, f.e13),
        (-1.0, 1.0, 1.0, 1.0, 1.0)
    );
    // contracting sides
    let rows: Vec<[f64; 3]> = (0..10)
        .map(|k| [-4e-6 * k as f64, -1e-6 * k as f64, -1e-6 * k as f64])
        .collect();
    let f = ForwardSigns::from_strains(&rows);
    assert_eq!((f.e22, f.e33), (-1.0, -1.0));
    assert_eq!(ForwardSigns::from_strains(&[]), ForwardSigns::ISOTROPIC);
}

#[test]
fn contact_changes_compare_sorted_lists() {
    let before = [(0, 1, false), (0, 2, true), (1, 3, false), (2, 5, true)];
    let after = [
        (0, 1, true),
        (0, 2, false),
        (1, 4, false),
        (2, 5, true),
        (3, 4, false),
    ];
    let c = ContactChanges::between(&before, &after);
    assert_eq!(
        c,
        ContactChanges {
            opened: 2,
            closed: 1,
            started_sliding: 1,
            stopped_sliding: 1
        }
    );
}

#[test]
fn sweep_amplitudes_are_log_spaced_and_rounded() {
    let a = amplitudes(1e-8, 1e-3, 3);
    assert_eq!(a.len(), 16);
    assert_eq!(a[0], 1e-8);
    assert_eq!(a[1], 2.15e-8);
    assert_eq!(a[2], 4.64e-8);
    assert_eq!(a[15], 1e-3);
    assert!(a.windows(2).all(|w| w[1] > w[0]));
}

#[test]
fn damped_dynamics_relaxes_to_the_same_modulus_as_fire() {
    use shearband::physics::relax::{FireParams, Scheme};
    let state = isotropic_state();
    let go = |scheme: Scheme| {
        let params = ProbeParams {
            fire: FireParams {
                scheme,
                ..Default::default()
            },
            ..Default::default()
        };
        let a = 1e-6;
        let reference = relax_reference(state, a, ForwardSigns::ISOTROPIC, &params).unwrap();
        let r = probe(
            &reference,
            Direction::E11,
            Sign::Forward,
            a,
            &params,
            |_, _| {},
        )
        .unwrap();
        assert!(r.converged(), "{scheme:?}: {:?}", r.probed);
        (r.modulus(0, 0), r.probed.iterations)
    };
    let (fire, n_fire) = go(Scheme::Fire);
    let (damped, n_damped) = go(Scheme::DampedDynamics);
    println!(
        "A1111 at 1e-6: FIRE {fire:.5e} Pa in {n_fire} iterations, damped dynamics {damped:.5e} Pa in {n_damped}"
    );
    assert!((damped / fire - 1.0).abs() < 2e-3, "{damped:e} vs {fire:e}");
}
