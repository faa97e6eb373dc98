//! Verification of the pure per-pair Hertz–Mindlin law (`HertzMindlin::contact`,
//! `mindlin_step`) against analytic answers, for two glass spheres of radius
//! R = 1e-4 m (R* = 5e-5 m, m* = m/2).
//!
//! Conventions of `crates/physics/src/contact/mod.rs`: n points from i to j, forces are
//! those on i from j, `dv = v_j - v_i`, the contact point sits at the centre of
//! the overlap (lever arms R - delta/2).

use nalgebra::{Rotation3, Unit, Vector3};
use shearband::physics::Material;
use shearband::physics::contact::{
    ContactHistory, ContactLaw, HertzMindlin, PairKinematics, TangentialStep, TangentialVariant,
    mindlin_step,
};
use shearband::physics::material::{effective_shear, effective_young};
use std::f64::consts::FRAC_PI_2;

const R: f64 = 1e-4;
const R_STAR: f64 = 0.5 * R;
const MU: f64 = 0.5;

fn e_star() -> f64 {
    effective_young(&Material::GLASS, &Material::GLASS)
}

fn g_star() -> f64 {
    effective_shear(&Material::GLASS, &Material::GLASS)
}

fn law(variant: TangentialVariant) -> HertzMindlin {
    HertzMindlin {
        e_star: e_star(),
        g_star: g_star(),
        friction: MU,
        damping: None,
        variant,
    }
}

/// Analytic Hertz force (4/3) E* sqrt(R*) delta^(3/2), written independently of `hertz`.
fn hertz_force(delta: f64) -> f64 {
    4.0 / 3.0 * e_star() * R_STAR.sqrt() * delta.powf(1.5)
}

/// Analytic Mindlin stiffness 8 G* sqrt(R* delta).
fn mindlin_stiffness(delta: f64) -> f64 {
    8.0 * g_star() * (R_STAR * delta).sqrt()
}

/// Kinematics of two equal glass spheres with overlap centre as contact point.
fn kin(
    n: Vector3<f64>,
    delta: f64,
    dv: Vector3<f64>,
    wi: Vector3<f64>,
    wj: Vector3<f64>,
) -> PairKinematics {
    let m = Material::GLASS.sphere_mass(R);
    PairKinematics {
        normal: n,
        delta,
        r_star: R_STAR,
        inv_m_star: 2.0 / m,
        arm_i: R - 0.5 * delta,
        arm_j: R - 0.5 * delta,
        dv,
        wi,
        wj,
    }
}

/// A generic (not axis-aligned) unit normal and two tangent vectors.
fn frame() -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let n = Vector3::new(1.0, 2.0, 2.0) / 3.0;
    let t1 = Vector3::new(2.0, -1.0, 0.0).normalize();
    let t2 = n.cross(&t1);
    (n, t1, t2)
}

/// A named way of producing the slip: dv, wi, wj.
type SlipCase = (&'static str, Vector3<f64>, Vector3<f64>, Vector3<f64>);

/// Mindlin stiffness and Coulomb cap. At fixed overlap delta = 1e-7 m and a
/// constant relative tangential velocity v of the contact point, step k must give
/// F_t = k * k_t * v * dt along the slip (on i, in the direction j moves relative
/// to i) with k_t = 8 G* sqrt(R* delta), within 1e-9 relative, until
/// |F_t| = mu F_n with F_n = (4/3) E* sqrt(R*) delta^(3/2); from then on
/// |F_t| = mu F_n (to rounding) with `sliding`. After reversing the slip the force
/// unloads elastically with the same slope from +mu F_n down to -mu F_n.
/// The slip is produced three ways (translation, spin of i, spins of both), which
/// checks the contact-point velocity dv - (wi li + wj lj) x n.
#[test]
fn mindlin_stiffness_then_coulomb_limit() {
    let law = law(TangentialVariant::Rescale);
    let (n, t1, _) = frame();
    let delta = 1e-7;
    // 1.07e-10 m of slip per step (mu F_n / (k_t v dt) = E* delta / (12 G* v dt) is then not an integer)
    let (dt, v) = (1e-6, 1.07e-4);
    let kt = mindlin_stiffness(delta);
    let limit = MU * hertz_force(delta);
    let df = kt * v * dt;
    let arm = R - 0.5 * delta;
    let spin_axis = t1.cross(&n); // w x n = -t1 for w = spin_axis
    let cases: [SlipCase; 3] = [
        ("translation", t1 * v, Vector3::zeros(), Vector3::zeros()),
        (
            "spin of i",
            Vector3::zeros(),
            spin_axis * (v / arm),
            Vector3::zeros(),
        ),
        (
            "spins of i and j",
            Vector3::zeros(),
            spin_axis * (0.5 * v / arm),
            spin_axis * (0.5 * v / arm),
        ),
    ];
    let k_slide = (limit / df).ceil() as usize;
    assert!(k_slide > 100, "needs many elastic steps, got {k_slide}");
    for (name, dv, wi, wj) in cases {
        let mut h = ContactHistory {
            tangential: Vector3::zeros(),
            delta,
        };
        let (mut worst_lin, mut worst_cap) = (0.0f64, 0.0f64);
        let mut slid_at = None;
        for k in 1..=(2 * k_slide) {
            let c = law.contact(&kin(n, delta, dv, wi, wj), &h, dt);
            h = c.history;
            let fn_rel = (c.normal - hertz_force(delta)).abs() / hertz_force(delta);
            assert!(fn_rel < 1e-12, "{name}: Hertz force off by {fn_rel:e}");
            let expected = k as f64 * df;
            if expected < limit {
                let err = (c.tangential - t1 * expected).norm() / expected;
                worst_lin = worst_lin.max(err);
                assert!(err < 1e-9, "{name} step {k}: elastic F_t off by {err:e}");
                assert!(!c.sliding, "{name} step {k}: sliding below the limit");
            } else {
                slid_at.get_or_insert(k);
                let err = (c.tangential - t1 * limit).norm() / limit;
                worst_cap = worst_cap.max(err);
                assert!(err < 1e-13, "{name} step {k}: capped F_t off by {err:e}");
                assert!(c.sliding, "{name} step {k}: at the limit but not sliding");
            }
        }
        assert_eq!(
            slid_at,
            Some(k_slide),
            "{name}: sliding starts at the wrong step"
        );
        // reverse the slip: elastic unloading from +mu F_n with the same slope
        let mut worst_rev = 0.0f64;
        for k in 1..=(3 * k_slide) {
            let c = law.contact(&kin(n, delta, -dv, -wi, -wj), &h, dt);
            h = c.history;
            let expected = limit - k as f64 * df;
            if expected > -limit {
                let err = (c.tangential - t1 * expected).norm() / limit;
                worst_rev = worst_rev.max(err);
                assert!(err < 1e-9, "{name} reverse step {k}: F_t off by {err:e}");
                assert!(!c.sliding);
            } else {
                let err = (c.tangential + t1 * limit).norm() / limit;
                assert!(
                    err < 1e-13,
                    "{name} reverse step {k}: capped F_t off by {err:e}"
                );
                assert!(c.sliding);
            }
        }
        println!(
            "{name}: k_t = {kt:.6e} N/m, mu F_n = {limit:.6e} N, sliding from step {k_slide}; \
             max rel. error elastic {worst_lin:.2e}, capped {worst_cap:.2e}, reverse {worst_rev:.2e}"
        );
    }
}

/// Rigidly rotate a loaded pair (fixed overlap, stored F0 below the Coulomb
/// limit) about `axis` by `angle` in `steps` steps: n_k = Rot(k dtheta) n0,
/// dv = Omega x l with l = n (2R - delta), wi = wj = Omega. Returns the final
/// force, the analytic one Rot(angle) F0 and the final normal.
fn rigid_rotation(
    axis: Unit<Vector3<f64>>,
    angle: f64,
    steps: usize,
    arm: f64,
) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let law = law(TangentialVariant::Rescale);
    let (n0, t1, t2) = frame();
    let delta = 1e-7;
    // build F0 = 150 k_t 1e-10 m along 0.6 t1 + 0.8 t2 (about 40% of mu F_n)
    let mut h = ContactHistory {
        tangential: Vector3::zeros(),
        delta,
    };
    let z = Vector3::zeros();
    for _ in 0..150 {
        let dv = (t1 * 0.6 + t2 * 0.8) * 1e-4;
        h = law.contact(&kin(n0, delta, dv, z, z), &h, 1e-6).history;
    }
    let f0 = h.tangential;
    assert!(f0.norm() < 0.5 * MU * hertz_force(delta));
    let omega_mag = 100.0; // rad/s
    let dtheta = angle / steps as f64;
    let dt = dtheta / omega_mag;
    let omega = axis.into_inner() * omega_mag;
    let mut n = n0;
    for k in 1..=steps {
        n = Rotation3::from_axis_angle(&axis, k as f64 * dtheta) * n0;
        let l = n * (2.0 * R - delta);
        let mut kk = kin(n, delta, omega.cross(&l), omega, omega);
        kk.arm_i = arm;
        kk.arm_j = arm;
        h = law.contact(&kk, &h, dt).history;
    }
    let expected = Rotation3::from_axis_angle(&axis, angle) * f0;
    (h.tangential, expected, n)
}

/// Objectivity: under a rigid-body rotation of the loaded pair the stored
/// tangential force must rotate with it, F_final = Rot(90 deg) F0, within 1e-3
/// relative, and stay in the tangent plane. Three rotations: about an axis
/// perpendicular to n (tilt), about n itself (twist) and about an oblique axis
/// (both). For contrast the tilt is rerun with the contact point put at R from
/// each centre instead of at the overlap centre: the rigid motion then shows a
/// spurious slip delta * Omega x n and the error must be far above the tolerance.
#[test]
fn tangential_force_is_objective_under_rigid_rotation() {
    let (n0, t1, _) = frame();
    let delta = 1e-7;
    let centre_arm = R - 0.5 * delta;
    let steps = 20_000;
    let tol = 1e-3;
    let oblique = Unit::new_normalize(t1 + n0);
    for (name, axis) in [
        ("tilt (axis perpendicular to n)", Unit::new_normalize(t1)),
        ("twist (axis n)", Unit::new_normalize(n0)),
        ("oblique axis", oblique),
    ] {
        let (f, expected, n) = rigid_rotation(axis, FRAC_PI_2, steps, centre_arm);
        let err = (f - expected).norm() / expected.norm();
        let off_plane = f.dot(&n).abs() / f.norm();
        println!(
            "{name}: |F_t| = {:.6e} N, rel. error after 90 deg = {err:.3e}, |F.n|/|F| = {off_plane:.1e}",
            expected.norm()
        );
        assert!(err < tol, "{name}: rotated force off by {err:e}");
        assert!(
            off_plane < 1e-12,
            "{name}: force leaves the tangent plane ({off_plane:e})"
        );
    }
    // Contrast: the same tilt with the contact point at R (inconsistent arms).
    let (f, expected, _) = rigid_rotation(Unit::new_normalize(t1), FRAC_PI_2, steps, R);
    let err_wrong_arm = (f - expected).norm() / expected.norm();
    println!(
        "contrast, contact point at R instead of R - delta/2: rel. error = {err_wrong_arm:.3e}"
    );
    assert!(
        err_wrong_arm > 100.0 * tol,
        "the tolerance would not detect an inconsistent contact point ({err_wrong_arm:e})"
    );
}

/// Work of the contact over closed (delta, u_t) cycles: load delta0 -> delta1,
/// shear by xi, unload to delta0, unshear by xi (3 cycles, well below the
/// Coulomb limit). W = sum of trapezoids of F . d(x_j - x_i) with F the force on
/// i (that is, integral of F_n d delta + F_t . du). The normal part cancels; the
/// tangential part is, per cycle,
///   Rescale: W = +(k1 - k0) xi^2 / 2 >= 0 (energy dissipated, none created),
///   Plain:   W = -(k1 - k0) xi^2 / 2 < 0 (energy created), with k = 8 G* sqrt(R* delta).
/// Both signs are asserted (W >= -1e-9 of the stored energy for Rescale, W below
/// -0.5 of the analytic magnitude for Plain) and both values within 1e-6 of the
/// analytic ones.
#[test]
fn load_unload_cycle_energy() {
    let (n, t1, _) = frame();
    let (delta0, delta1) = (5e-8, 1e-7);
    let xi = 4e-9;
    let (k0, k1) = (mindlin_stiffness(delta0), mindlin_stiffness(delta1));
    let cycles = 3;
    let m = 2000; // steps per leg
    let dt = 1e-6;
    let stored = 8.0 / 15.0 * e_star() * R_STAR.sqrt() * delta1.powf(2.5) + 0.5 * k1 * xi * xi;
    let per_cycle = 0.5 * (k1 - k0) * xi * xi;
    assert!(
        k1 * xi + (cycles as f64) * (k1 - k0) * xi < 0.8 * MU * hertz_force(delta0),
        "cycle must stay elastic"
    );
    let deltas: Vec<f64> = (0..=m)
        .map(|k| delta0 + (delta1 - delta0) * k as f64 / m as f64)
        .collect();
    let us: Vec<f64> = (0..=m).map(|k| xi * k as f64 / m as f64).collect();
    for (variant, expected) in [
        (TangentialVariant::Rescale, per_cycle),
        (TangentialVariant::Plain, -per_cycle),
    ] {
        let law = law(variant);
        let mut h = ContactHistory {
            tangential: Vector3::zeros(),
            delta: delta0,
        };
        let mut f_old = -n * hertz_force(delta0);
        let (mut delta, mut u) = (delta0, 0.0);
        let (mut w_normal, mut w_tangential) = (0.0, 0.0);
        let mut step =
            |d_new: f64, u_new: f64, h: &mut ContactHistory, delta: &mut f64, u: &mut f64| {
                let dr = -n * (d_new - *delta) + t1 * (u_new - *u);
                let z = Vector3::zeros();
                let c = law.contact(&kin(n, d_new, dr / dt, z, z), h, dt);
                assert!(
                    !c.sliding,
                    "{variant:?}: the cycle must stay below the Coulomb limit"
                );
                let f_new = c.tangential - n * c.normal;
                let dn = n * n.dot(&dr);
                w_normal += 0.5 * (f_old + f_new).dot(&dn);
                w_tangential += 0.5 * (f_old + f_new).dot(&(dr - dn));
                f_old = f_new;
                *h = c.history;
                *delta = d_new;
                *u = u_new;
            };
        for _ in 0..cycles {
            for &d in &deltas[1..] {
                step(d, u, &mut h, &mut delta, &mut u);
            }
            for &x in &us[1..] {
                step(delta, x, &mut h, &mut delta, &mut u);
            }
            for &d in deltas.iter().rev().skip(1) {
                step(d, u, &mut h, &mut delta, &mut u);
            }
            for &x in us.iter().rev().skip(1) {
                step(delta, x, &mut h, &mut delta, &mut u);
            }
        }
        assert_eq!((delta, u), (delta0, 0.0), "the cycle is closed");
        let w = w_normal + w_tangential;
        let rel = (w - cycles as f64 * expected).abs() / (cycles as f64 * per_cycle);
        let residual = h.tangential.norm();
        let created = residual * residual / (2.0 * k0) - w;
        println!(
            "{variant:?}: net work {w:.6e} J over {cycles} cycles (normal part {w_normal:.2e} J), \
             analytic {:.6e} J, rel. error {rel:.2e}; stored energy scale {stored:.3e} J; \
             residual |F_t| {residual:.3e} N; energy created (final stored - work) {created:.3e} J",
            cycles as f64 * expected
        );
        assert!(
            w_normal.abs() < 1e-12 * stored,
            "normal work does not cancel: {w_normal:e}"
        );
        assert!(
            rel < 1e-6,
            "{variant:?}: work off the analytic value by {rel:e}"
        );
        match variant {
            TangentialVariant::Rescale => {
                assert!(w >= -1e-9 * stored, "Rescale creates energy: W = {w:e}");
                assert!(
                    residual < 1e-9 * k0 * xi,
                    "Rescale leaves F_t = {residual:e}"
                );
                assert!(created <= 1e-9 * stored);
            }
            TangentialVariant::Plain => {
                assert!(
                    w < -0.5 * cycles as f64 * per_cycle,
                    "Plain should create energy: W = {w:e}"
                );
                let r = (residual - cycles as f64 * (k1 - k0) * xi).abs() / residual;
                assert!(r < 1e-6, "Plain residual force off by {r:e}");
                assert!(created > 0.0);
            }
        }
    }
}

/// `mindlin_step` alone: the rescale on unloading multiplies F_t by
/// k_t(new)/k_t(old) = sqrt(delta/delta_old) before the slip increment, and the
/// increment uses the new stiffness (exact values for a hand-computed step).
#[test]
fn mindlin_step_rescale_then_increment() {
    let n = Vector3::z();
    let base = TangentialStep {
        force_old: Vector3::new(2e-3, 0.0, 0.0),
        delta_old: 1e-7,
        delta: 6.4e-8,
        normal: n,
        twist: 0.0,
        slip: Vector3::new(0.0, 1e-9, 0.0),
        stiffness: mindlin_stiffness(6.4e-8),
        limit: MU * hertz_force(6.4e-8),
        variant: TangentialVariant::Rescale,
    };
    let r = mindlin_step(&base);
    let expected = Vector3::new(2e-3 * 0.8, 1e-9 * mindlin_stiffness(6.4e-8), 0.0);
    let err = (r.force - expected).norm() / expected.norm();
    println!("rescale step: F_t = {:?}, rel. error {err:.1e}", r.force);
    assert!(err < 1e-14 && !r.sliding);
    let plain = mindlin_step(&TangentialStep {
        variant: TangentialVariant::Plain,
        ..base
    });
    let expected = Vector3::new(2e-3, 1e-9 * mindlin_stiffness(6.4e-8), 0.0);
    assert!((plain.force - expected).norm() / expected.norm() < 1e-14);
}
