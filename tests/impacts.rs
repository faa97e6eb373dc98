//! Two-sphere impacts through the full engine (`System`: neighbour list,
//! velocity Verlet, contact law, torques) against Hertz impact theory and
//! rigid-body impulse theory. Two glass spheres of radius R = 1e-4 m in a
//! periodic cube of side 2 mm (no periodic image is anywhere near).
//!
//! Conventions (crates/physics/src/contact/mod.rs): n points from i (particle 0) to j
//! (particle 1); forces are those on i from j.

use nalgebra::Vector3;
use shearband::physics::contact::ContactModel;
use shearband::physics::material::{effective_radius, effective_young};
use shearband::physics::{Cell, EngineParams, Material, Particles, System};

const R: f64 = 1e-4;
const L: f64 = 2e-3;
const FRACTION: f64 = 0.01;

fn m() -> f64 {
    Material::GLASS.sphere_mass(R)
}
fn m_star() -> f64 {
    0.5 * m()
}
fn r_star() -> f64 {
    effective_radius(R, R)
}
fn e_star() -> f64 {
    effective_young(&Material::GLASS, &Material::GLASS)
}
fn dt() -> f64 {
    FRACTION * Material::GLASS.rayleigh_time(R)
}

/// Two spheres, i at `xi` with velocity `vi`, j at `xj` with velocity `vj`
/// (real coordinates, m), no spin.
fn two_spheres(
    friction: f64,
    restitution: Option<f64>,
    xi: Vector3<f64>,
    xj: Vector3<f64>,
    vi: Vector3<f64>,
    vj: Vector3<f64>,
) -> System {
    let cell = Cell::cubic(L).unwrap();
    let s = vec![cell.to_scaled(&xi), cell.to_scaled(&xj)];
    let particles = Particles::new(s, vec![R, R], &Material::GLASS).unwrap();
    let params = EngineParams {
        time_step_fraction: FRACTION,
        contact: ContactModel::default().with_dashpot(restitution),
        ..Default::default()
    };
    let mut system = System::new(cell, particles, Material::GLASS, friction, params).unwrap();
    assert!((system.dt() - dt()).abs() < 1e-15 * dt());
    system.velocities_mut()[0] = vi;
    system.velocities_mut()[1] = vj;
    system.refresh().unwrap();
    system
}

/// What one impact looked like.
#[derive(Debug)]
struct Impact {
    /// Contact start and end (s), interpolated where the gap |x_j - x_i| - 2R
    /// changes sign between two steps.
    t_start: f64,
    t_end: f64,
    /// Largest overlap seen (m), from `max_overlap_ratio()`.
    max_overlap: f64,
    /// Every step in contact was sliding.
    always_sliding: bool,
    /// Largest relative change of the total angular momentum about the cell centre.
    angular_momentum_drift: f64,
}

fn gap(system: &System) -> f64 {
    let p = &system.particles().position;
    system.cell().branch(&p[0], &p[1]).norm() - 2.0 * R
}

fn angular_momentum(system: &System) -> Vector3<f64> {
    let p = &system.particles();
    let c = Vector3::repeat(0.5 * L);
    let x0 = system.cell().to_real(&p.position[0]);
    // j relative to i by the minimum image, so a wrap cannot jump the lever arm
    let x1 = x0 + system.cell().branch(&p.position[0], &p.position[1]);
    let mut total = Vector3::zeros();
    for (i, x) in [x0, x1].into_iter().enumerate() {
        total += (x - c).cross(&p.velocity[i]) * p.mass(i) + p.spin[i] / p.inv_inertia[i];
    }
    total
}

/// Step until the contact has started and ended, then a few more steps.
fn collide(system: &mut System) -> Impact {
    let dt = system.dt();
    let l0 = angular_momentum(system);
    let scale = l0.norm().max(1e-30);
    let mut drift = 0.0f64;
    let (mut t_start, mut t_end) = (None, None);
    let mut max_overlap = 0.0f64;
    let mut always_sliding = true;
    let mut g_old = gap(system);
    assert!(g_old > 0.0, "start apart");
    assert_eq!(system.contact_count(), 0);
    let mut after = 0;
    for k in 1..200_000u64 {
        system.step().unwrap();
        let g = gap(system);
        // the engine's contact is exactly the geometric overlap
        let touching = system.contact_count();
        assert_eq!(touching, usize::from(g < 0.0), "step {k}: gap {g:e}");
        if touching == 1 {
            let (_, _, h) = system.contacts().next().unwrap();
            assert!(
                (h.delta + g).abs() < 1e-20,
                "history overlap {} vs gap {g}",
                h.delta
            );
            max_overlap = max_overlap.max(system.max_overlap_ratio() * r_star());
            always_sliding &= system.sliding_count() == 1;
        }
        let t = k as f64 * dt;
        if g_old >= 0.0 && g < 0.0 {
            assert!(t_start.is_none(), "second contact");
            t_start = Some(t - dt + dt * g_old / (g_old - g));
        }
        if g_old < 0.0 && g >= 0.0 {
            t_end = Some(t - dt + dt * g_old / (g_old - g));
        }
        drift = drift.max((angular_momentum(system) - l0).norm() / scale);
        g_old = g;
        if t_end.is_some() {
            after += 1;
            if after == 20 {
                break;
            }
        }
    }
    Impact {
        t_start: t_start.expect("contact never started"),
        t_end: t_end.expect("contact never ended"),
        max_overlap,
        always_sliding,
        angular_momentum_drift: drift,
    }
}

/// Head-on collision of sphere i at speed v along x onto j at rest, placed so
/// that the contact starts after about 20 steps.
fn head_on(friction: f64, restitution: Option<f64>, v: f64) -> (System, Impact) {
    let c = Vector3::repeat(0.5 * L);
    let gap0 = 20.0 * v * dt();
    let xi = c - Vector3::x() * (R + gap0);
    let xj = c + Vector3::x() * R;
    let mut system = two_spheres(
        friction,
        restitution,
        xi,
        xj,
        Vector3::x() * v,
        Vector3::zeros(),
    );
    let impact = collide(&mut system);
    (system, impact)
}

/// Restitution -(v_j - v_i).n after / before, n = x.
fn restitution(system: &System, v: f64) -> f64 {
    let p = &system.particles();
    (p.velocity[1] - p.velocity[0]).x / v
}

/// Dimensionless Hertz contact duration 2 * integral_0^1 dx / sqrt(1 - x^(5/2)),
/// t_c = that * delta_max / v (Simpson rule after x = 1 - y^2, which removes the
/// end singularity).
fn hertz_duration_integral() -> f64 {
    let f = |y: f64| {
        if y == 0.0 {
            2.0 / 2.5f64.sqrt()
        } else {
            2.0 * y / (1.0 - (1.0 - y * y).powf(2.5)).sqrt()
        }
    };
    let n = 2000;
    let h = 1.0 / n as f64;
    let mut s = f(0.0) + f(1.0);
    for k in 1..n {
        s += f(k as f64 * h) * if k % 2 == 1 { 4.0 } else { 2.0 };
    }
    2.0 * s * h / 3.0
}

/// Head-on Hertz impact without damping, relative speed v = 0.1 m/s, for the
/// frictionless kernel (mu = 0) and the frictional one (mu = 0.5; no tangential
/// motion, so the same answer). Compares to Hertz theory (Johnson, ch. 11):
///   delta_max = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5)          within 0.5 %,
///   t_c = 2.868 (m*^2 / (R* E*^2 v))^(1/5)                    within 1 %,
///   restitution 1                                             within 1e-3,
/// and checks that no spin or tangential velocity appears.
#[test]
fn head_on_hertz_impact_without_damping() {
    let v = 0.1;
    let coeff = hertz_duration_integral() * (15.0f64 / 16.0).powf(0.4);
    assert!(
        (coeff - 2.868).abs() < 1e-3,
        "Hertz duration coefficient {coeff}"
    );
    let delta_max = (15.0 * m_star() * v * v / (16.0 * e_star() * r_star().sqrt())).powf(0.4);
    let t_c = coeff * (m_star().powi(2) / (r_star() * e_star().powi(2) * v)).powf(0.2);
    for friction in [0.0, 0.5] {
        let (system, imp) = head_on(friction, None, v);
        let e = restitution(&system, v);
        let err_overlap = imp.max_overlap / delta_max - 1.0;
        let err_duration = (imp.t_end - imp.t_start) / t_c - 1.0;
        println!(
            "mu = {friction}: delta_max = {:.5e} m (theory {delta_max:.5e}, rel. error {err_overlap:.2e}), \
             t_c = {:.5e} s (theory {t_c:.5e}, rel. error {err_duration:.2e}, {:.0} steps), e = {e:.7} (error {:.1e})",
            imp.max_overlap,
            imp.t_end - imp.t_start,
            t_c / dt(),
            e - 1.0
        );
        assert!(
            err_overlap.abs() < 5e-3,
            "max overlap off by {err_overlap:e}"
        );
        assert!(
            err_duration.abs() < 1e-2,
            "duration off by {err_duration:e}"
        );
        assert!((e - 1.0).abs() < 1e-3, "restitution {e}");
        let p = &system.particles();
        for i in 0..2 {
            assert_eq!(p.spin[i], Vector3::zeros());
            assert_eq!((p.velocity[i].y, p.velocity[i].z), (0.0, 0.0));
        }
        // momentum: i stops, j leaves with v (equal masses, e = 1)
        assert!(p.velocity[0].x.abs() < 1e-3 * v && (p.velocity[1].x / v - 1.0).abs() < 1e-3);
    }
}

/// Head-on impact with the normal dashpot calibrated for restitution e
/// (0.5 and 0.8), at impact speeds 0.05 and 0.5 m/s, with both kernels
/// (mu = 0 and mu = 0.5): the measured restitution -(v_j - v_i).n after/before
/// must be e within 2 %, and (Tsuji's dashpot ~ delta^(1/4) makes e independent
/// of speed for Hertz contacts) the two speeds must agree within 0.5 %.
#[test]
fn damped_restitution_is_as_asked_and_independent_of_speed() {
    for friction in [0.0, 0.5] {
        for e_asked in [0.5, 0.8] {
            let mut measured = Vec::new();
            for v in [0.05, 0.5] {
                let (system, _) = head_on(friction, Some(e_asked), v);
                let e = restitution(&system, v);
                let err = e / e_asked - 1.0;
                println!(
                    "mu = {friction}, e asked {e_asked}, v = {v} m/s: e = {e:.5} (rel. error {err:.2e})"
                );
                assert!(err.abs() < 0.02, "restitution {e} for {e_asked} at {v} m/s");
                measured.push(e);
            }
            let spread = (measured[0] - measured[1]).abs() / e_asked;
            println!("mu = {friction}, e asked {e_asked}: speed dependence {spread:.2e}");
            assert!(spread < 5e-3, "restitution depends on speed: {measured:?}");
        }
    }
}

/// Oblique impact in gross sliding (Chung & Ooi 2011, case of two equal
/// spheres): i arrives with normal speed v_n and tangential speed v_t onto j at
/// rest, no spin, mu = 0.5, e = 1. Impulse theory: J_n = 2 m* v_n = m v_n, the
/// tangential impulse on i is -mu J_n along t (opposing i's slip), the torque on
/// each sphere is (R n) x F_t, so with I = (2/5) m R^2
///   v_i = (0, v_t - mu v_n),  v_j = (v_n, mu v_n),
///   w_i = w_j = -(5 mu J_n / (2 m R)) z = -(5 mu v_n / (2 R)) z.
/// Gross sliding throughout: the slip speed of i's contact point over j's,
/// v_t - 7 P/m after a tangential impulse P (1 + 1 from the translations,
/// 5/2 + 5/2 from the spins), must stay > 0 up to P = mu m v_n, i.e.
/// v_t / v_n > 7 mu = 3.5; and the spring must slide from the first instant:
/// d F_t / d(mu F_n) = 4 G* v_t / (mu E* v_n) > 1. Here v_t / v_n = 5.
/// Compared within 2 % at v_n = 0.1 and 0.02 m/s; sliding at every contact
/// step and conservation of the total angular momentum are asserted too.
#[test]
fn oblique_impact_in_gross_sliding() {
    let mu = 0.5;
    let mut worst = Vec::new();
    for v_n in [0.1, 0.02] {
        worst.push(oblique_impact(mu, v_n, 5.0 * v_n));
    }
    // The residual deviation is geometric: impulse theory keeps n fixed, but n
    // turns by about v_t t_c / (2R) (2e-3 rad at v_n = 0.1 m/s) while the
    // tangential relative speed is ~4 v_n. It must shrink with the impact speed
    // (~ v_n^(4/5) at fixed v_t / v_n).
    println!(
        "largest rel. error: {:.2e} at v_n = 0.1 m/s, {:.2e} at v_n = 0.02 m/s",
        worst[0], worst[1]
    );
    assert!(
        worst[1] < 0.5 * worst[0],
        "deviation does not shrink with the rotation of n"
    );
}

/// One oblique impact; returns the largest relative error against impulse theory.
fn oblique_impact(mu: f64, v_n: f64, v_t: f64) -> f64 {
    assert!(v_t / v_n > 7.0 * mu * 1.2, "safely inside gross sliding");
    let c = Vector3::repeat(0.5 * L);
    let t0 = 20.0 * dt();
    let vi = Vector3::new(v_n, v_t, 0.0);
    // touching along x exactly at t0 if there were no force
    let xj = c + Vector3::x() * R;
    let xi = c - Vector3::x() * R - vi * t0;
    let mut system = two_spheres(mu, None, xi, xj, vi, Vector3::zeros());
    let imp = collide(&mut system);
    let p = &system.particles();
    let w = 5.0 * mu * v_n / (2.0 * R);
    let checks = [
        ("v_i tangential", p.velocity[0].y, v_t - mu * v_n),
        ("v_j tangential", p.velocity[1].y, mu * v_n),
        ("w_i about z", p.spin[0].z, -w),
        ("w_j about z", p.spin[1].z, -w),
        ("v_j normal", p.velocity[1].x, v_n),
    ];
    let mut worst = 0.0f64;
    for (name, got, want) in checks {
        let err = got / want - 1.0;
        worst = worst.max(err.abs());
        println!(
            "v_n = {v_n}: {name}: {got:.6e} (impulse theory {want:.6e}, rel. error {err:.2e})"
        );
        assert!(err.abs() < 0.02, "{name}: {got} vs {want}");
    }
    let vin = p.velocity[0].x / v_n;
    println!(
        "v_n = {v_n}: v_i normal / v_n = {vin:.2e}; always sliding: {}; angular momentum drift {:.2e}",
        imp.always_sliding, imp.angular_momentum_drift
    );
    assert!(vin.abs() < 0.02, "v_i normal should vanish: {vin}");
    assert!(imp.always_sliding, "the contact stuck at some step");
    for i in 0..2 {
        assert_eq!(p.velocity[i].z, 0.0);
        assert_eq!((p.spin[i].x, p.spin[i].y), (0.0, 0.0));
    }
    assert!(
        imp.angular_momentum_drift < 1e-6,
        "angular momentum not conserved"
    );
    worst.max(vin.abs())
}
