//! Engine-level checks against analytic answers and direct sums: energy
//! conservation, periodic images, the stress tensor, the affine tangential
//! increment, the neighbour list against brute force, determinism across thread
//! counts, and bad input.

mod common;

use common::{glass_packing, relaxed_glass_packing, stir};
use nalgebra::{Matrix3, Vector3};
use shearband::physics::contact::normal::hertz;
use shearband::physics::material::{effective_shear, effective_young};
use shearband::physics::{Cell, EngineParams, Material, Particles, PhysicsError, System};

fn pool(n: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
}

fn max_energy_error(base: &System, dt_factor: f64, speed: f64, steps: usize) -> (f64, f64) {
    let mut sys = base.clone();
    sys.set_dt(base.dt() * dt_factor).unwrap();
    stir(&mut sys, speed, 9);
    let energy = |s: &System| s.kinetic_energy() + s.elastic_energy();
    let e0 = energy(&sys);
    let kinetic = sys.kinetic_energy() / e0;
    let mut worst = 0.0f64;
    for _ in 0..steps {
        sys.step().unwrap();
        worst = worst.max((energy(&sys) - e0).abs() / e0);
    }
    assert!(
        sys.neighbor_builds() > 1,
        "the run should cross neighbour rebuilds"
    );
    (worst, kinetic)
}

/// Total energy (kinetic + Hertz elastic) of an undamped frictionless packing
/// at 200 kPa, stirred to a kinetic energy of a few 1e-4 of it, stays within
/// 1e-5 of its initial value over 1e4 steps at the default time step; and the
/// error is the O(dt^2) error of velocity Verlet: halving dt divides it by ~4.
#[test]
fn frictionless_packing_conserves_energy() {
    let base = relaxed_glass_packing(128, 2e5, 1e-4, 3);
    let (err, kinetic) = max_energy_error(&base, 1.0, 0.005, 10_000);
    println!("default dt: max |E - E0|/E0 = {err:.3e} over 1e4 steps (kinetic/E0 = {kinetic:.2e})");
    assert!(kinetic > 1e-4, "the test needs real motion");
    assert!(err < 1e-5, "energy error {err:e}");
    // convergence order, with more motion, over the same physical time
    let (coarse, _) = max_energy_error(&base, 1.0, 0.02, 3000);
    let (fine, _) = max_energy_error(&base, 0.5, 0.02, 6000);
    println!(
        "v = 0.02 m/s: error {coarse:.3e} at dt, {fine:.3e} at dt/2, ratio {:.2}",
        coarse / fine
    );
    assert!(
        (3.0..5.5).contains(&(coarse / fine)),
        "not second order: {coarse:e} vs {fine:e}"
    );
}

fn pair_in(cell: Cell, si: Vector3<f64>, sj: Vector3<f64>, friction: f64) -> System {
    let m = Material::GLASS;
    let mut p = Particles::new(vec![si, sj], vec![1e-4, 1e-4], &m).unwrap();
    p.velocity[0] = Vector3::new(0.01, -0.02, 0.005);
    p.spin[1] = Vector3::new(30.0, 10.0, -20.0);
    let mut s = System::new(cell, p, m, friction, EngineParams::default()).unwrap();
    s.run(5).unwrap();
    s
}

/// A pair across any face of a sheared cell feels the same force as the same
/// pair inside it.
#[test]
fn pair_across_each_face_of_a_sheared_cell_matches_the_inside_pair() {
    let mut h = Matrix3::identity() * 1e-3;
    h[(0, 1)] = 2e-4;
    h[(1, 2)] = -1.5e-4;
    h[(0, 2)] = 1e-4;
    let cell = Cell::new(h).unwrap();
    // j sits 1.99 R from i along a direction that is not a cell axis
    let l = Vector3::new(1.2, -0.9, 1.1).normalize() * 1.9999e-4;
    let si = Vector3::new(0.5, 0.5, 0.5);
    let sj = si + cell.to_scaled(&l);
    let inside = pair_in(cell.clone(), si, sj, 0.5);
    assert_eq!(inside.contact_count(), 1);
    let f_in = inside.particles().force[0];
    let t_in = inside.particles().torque[0];
    assert!(f_in.norm() > 0.0 && t_in.norm() > 0.0);
    for face in 0..3 {
        let mut shift = Vector3::zeros();
        shift[face] = 0.5 - 1e-3 - (sj[face] - si[face]).max(0.0) / 2.0;
        let outside = pair_in(cell.clone(), si + shift, sj + shift, 0.5);
        let f = outside.particles().force[0];
        let t = outside.particles().torque[0];
        let (a, b) = ((si + shift)[face], (sj + shift)[face]);
        // the pair really straddles the face after the first wrap
        assert!(a.max(b) > 0.99 || a.min(b) < 0.01 || (a - b).abs() > 0.5);
        assert!(
            (f - f_in).norm() <= 1e-9 * f_in.norm(),
            "face {face}: {f:?} vs {f_in:?}"
        );
        assert!((t - t_in).norm() <= 1e-9 * t_in.norm(), "face {face}");
    }
}

/// The stress of an affinely strained frictionless packing equals a direct
/// O(N^2) minimum-image sum of Hertz forces, sigma = (1/V) sum f (x) l.
#[test]
fn stress_of_strained_packing_matches_direct_sum() {
    let mut sys = glass_packing(200, 2e5, EngineParams::default(), 5);
    for v in sys.velocities_mut() {
        *v = Vector3::zeros();
    }
    let mut deps = Matrix3::new(-2e-4, 3e-5, 0.0, 3e-5, 1e-4, -2e-5, 0.0, -2e-5, 1e-4);
    deps[(2, 0)] = 1e-5;
    sys.apply_affine_strain(&deps).unwrap();
    let cell = sys.cell().clone();
    let e_star = effective_young(&Material::GLASS, &Material::GLASS);
    let s = &sys.particles().position;
    let mut direct = Matrix3::zeros();
    let mut contacts = 0;
    for i in 0..s.len() {
        for j in i + 1..s.len() {
            let l = cell.branch(&s[i], &s[j]);
            let delta = 2e-4 - l.norm();
            if delta > 0.0 {
                contacts += 1;
                let f = hertz(e_star, 5e-5, delta).force;
                direct -= l * l.transpose() * (f / l.norm());
            }
        }
    }
    direct /= cell.volume();
    let engine = sys.stress().total();
    println!("contacts {contacts}, p = {:e} Pa", -direct.trace() / 3.0);
    assert_eq!(contacts, sys.contact_count());
    assert!(
        (engine - direct).norm() <= 1e-10 * direct.norm(),
        "{engine} vs {direct}"
    );
    assert!(sys.stress().tangential.norm() == 0.0);
}

/// SPEC section 4 trap: an imposed shear strain must reach the tangential
/// springs. The instantaneous stress increment of a frictional packing equals
/// the affine prediction (1/V) sum (k_n (n.du) n + k_t du_t) (x) l, du = dEps l,
/// within 1%, and the tangential springs carry a large share of it.
#[test]
fn affine_shear_loads_the_tangential_springs() {
    let mut sys = glass_packing(200, 2e5, EngineParams::default(), 7);
    sys.set_friction(0.5).unwrap();
    for v in sys.velocities_mut() {
        *v = Vector3::zeros();
    }
    sys.refresh().unwrap();
    let before = sys.stress().total();
    let e = 1e-9;
    let mut deps = Matrix3::zeros();
    deps[(0, 1)] = e;
    deps[(1, 0)] = e;
    let g = Material::GLASS;
    let (e_star, g_star) = (effective_young(&g, &g), effective_shear(&g, &g));
    let v = sys.cell().volume();
    let (mut normal_part, mut tangential_part) = (Matrix3::zeros(), Matrix3::zeros());
    let deltas: Vec<f64> = sys.contacts().map(|c| c.2.delta).collect();
    for ((_, _, _, l), delta) in sys.contact_forces().zip(deltas) {
        let a = (5e-5 * delta).sqrt();
        let n = l.normalize();
        let du = deps * l;
        normal_part += n * (2.0 * e_star * a * n.dot(&du)) * l.transpose() / v;
        tangential_part += (du - n * n.dot(&du)) * (8.0 * g_star * a) * l.transpose() / v;
    }
    sys.apply_affine_strain(&deps).unwrap();
    let measured = (sys.stress().total() - before)[(0, 1)];
    let predicted = (normal_part + tangential_part)[(0, 1)];
    let share = tangential_part[(0, 1)] / predicted;
    println!(
        "dsigma12 measured {measured:e}, predicted {predicted:e}, tangential share {share:.3}"
    );
    assert!(
        share > 0.2,
        "the tangential springs should carry much of the shear"
    );
    assert!((measured - predicted).abs() < 0.01 * predicted.abs());
}

/// After straining and shaking a packing for a while, the contacts the engine
/// sees through its neighbour list are exactly the overlapping pairs of a
/// brute-force minimum-image search.
#[test]
fn neighbour_list_finds_every_contact_after_deformation() {
    let mut sys = glass_packing(150, 2e5, EngineParams::default(), 11);
    stir(&mut sys, 0.05, 2);
    let mut deps = Matrix3::zeros();
    deps[(0, 2)] = 2e-3;
    deps[(0, 0)] = 1e-3;
    for _ in 0..20 {
        sys.apply_affine_strain(&deps).unwrap();
        sys.run(50).unwrap();
    }
    let s = &sys.particles().position;
    let cell = sys.cell();
    let mut brute = 0;
    for i in 0..s.len() {
        for j in i + 1..s.len() {
            if cell.branch(&s[i], &s[j]).norm() < 2e-4 {
                brute += 1;
            }
        }
    }
    println!("contacts {brute}, rebuilds {}", sys.neighbor_builds());
    assert!(sys.neighbor_builds() > 2);
    assert_eq!(sys.contact_count(), brute);
}

/// The same state gives bit-identical trajectories, forces and stresses on 1,
/// 2 and 3 threads (shares of the particles and pairs cut at different
/// points, and uneven).
#[test]
fn trajectories_are_bit_identical_on_one_two_and_three_threads() {
    use shearband::physics::system::{MIN_PAIRS_PER_MEMBER, MIN_PARTICLES_PER_MEMBER};
    let mut sys = pool(2).install(|| glass_packing(1100, 2e5, EngineParams::default(), 13));
    // big enough that 3 threads each get particles and pairs of their own
    assert!(
        sys.len() >= 3 * MIN_PARTICLES_PER_MEMBER
            && sys.neighbor_pairs() >= 3 * MIN_PAIRS_PER_MEMBER,
        "{} particles, {} pairs",
        sys.len(),
        sys.neighbor_pairs()
    );
    sys.set_friction(0.5).unwrap();
    stir(&mut sys, 0.05, 4);
    // the state's bits, and its stress and energies summed on as many threads
    let bits = |s: &System| {
        let p = &s.particles();
        let mut v: Vec<u64> = Vec::new();
        for arr in [&p.position, &p.velocity, &p.spin, &p.force, &p.torque] {
            v.extend(arr.iter().flat_map(|x| x.iter().map(|c| c.to_bits())));
        }
        v.extend(s.stress().total().iter().map(|c| c.to_bits()));
        v.push(s.kinetic_energy().to_bits());
        v.push(s.elastic_energy().to_bits());
        v
    };
    let run = |threads| {
        let mut s = sys.clone();
        pool(threads).install(|| {
            for _ in 0..10 {
                s.run(30).unwrap();
                s.apply_affine_strain(&(Matrix3::identity() * -1e-6))
                    .unwrap();
            }
            assert!(s.sliding_count() > 0 || s.contact_count() > 0);
            bits(&s)
        })
    };
    let one = run(1);
    assert_eq!(one, run(2), "2 threads");
    assert_eq!(one, run(3), "3 threads");
}

/// The pair kernel's copies for each instruction set this CPU has give the
/// same trajectory, bit for bit, through neighbour rebuilds and affine
/// strains, with sliding contacts.
#[test]
fn trajectories_are_bit_identical_on_every_instruction_set() {
    use shearband::physics::simd::{Isa, detected, set_isa_limit};
    // a thin skin, so that the list is rebuilt often
    let params = EngineParams {
        skin: 0.005,
        ..EngineParams::default()
    };
    let mut sys = glass_packing(300, 2e5, params, 19);
    sys.set_friction(0.3).unwrap();
    stir(&mut sys, 0.2, 5);
    let run = |isa| {
        set_isa_limit(isa);
        let mut s = sys.clone();
        for _ in 0..10 {
            s.run(100).unwrap();
            s.apply_affine_strain(
                &(Matrix3::new(-2e-5, 1e-5, 0.0, 1e-5, 1e-5, 0.0, 0.0, 0.0, 1e-5)),
            )
            .unwrap();
        }
        set_isa_limit(Isa::Avx512);
        s
    };
    let reference = run(Isa::Baseline);
    assert!(reference.neighbor_builds() > sys.neighbor_builds());
    assert!(reference.sliding_count() > 0, "no sliding contact");
    println!("widest instruction set here: {}", detected().name());
    for isa in Isa::ALL
        .into_iter()
        .filter(|&i| i > Isa::Baseline && i <= detected())
    {
        assert_eq!(
            state_bits(&run(isa)),
            state_bits(&reference),
            "{}",
            isa.name()
        );
    }
}

fn state_bits(s: &System) -> Vec<u64> {
    let p = &s.particles();
    let mut v: Vec<u64> = Vec::new();
    for arr in [&p.position, &p.velocity, &p.spin, &p.force, &p.torque] {
        v.extend(arr.iter().flat_map(|x| x.iter().map(|c| c.to_bits())));
    }
    for (_, _, h) in s.contacts() {
        v.extend(h.tangential.iter().map(|c| c.to_bits()));
        v.push(h.delta.to_bits());
    }
    v
}

/// The frictionless kernel does no rotational work.
#[test]
fn frictionless_kernel_leaves_spins_alone() {
    let mut sys = glass_packing(100, 2e5, EngineParams::default(), 17);
    sys.set_friction(0.5).unwrap();
    stir(&mut sys, 0.05, 3);
    sys.set_friction(0.0).unwrap();
    sys.run(100).unwrap();
    assert!(
        sys.particles()
            .torque
            .iter()
            .all(|t| *t == Vector3::zeros())
    );
    assert!(sys.particles().spin.iter().all(|w| *w == Vector3::zeros()));
    assert_eq!(sys.stress().tangential, Matrix3::zeros());
}

/// Bad input names its key and value (the one shape of every parameter
/// error, `shearband_params::ParamError`).
#[test]
fn bad_input_is_named() {
    let m = Material::GLASS;
    let cell = Cell::cubic(1e-3).unwrap();
    let s = vec![Vector3::new(0.2, 0.2, 0.2), Vector3::new(0.7, 0.7, 0.7)];
    let err = Particles::new(s.clone(), vec![1e-4, 0.0], &m).unwrap_err();
    assert!(err.to_string().contains("key `radius` = 0"), "{err}");
    let err = Particles::new(
        vec![s[0], Vector3::new(f64::NAN, 0.1, 0.1)],
        vec![1e-4; 2],
        &m,
    )
    .unwrap_err();
    assert!(err.to_string().contains("position of particle 1"), "{err}");
    let p = Particles::new(s.clone(), vec![1e-4; 2], &m).unwrap();
    let bad = Material { poisson: 0.6, ..m };
    let err = System::new(cell.clone(), p.clone(), bad, 0.5, EngineParams::default()).unwrap_err();
    assert!(err.to_string().contains("key `poisson` = 0.6"), "{err}");
    let params = EngineParams {
        time_step_fraction: 1.5,
        ..Default::default()
    };
    let err = System::new(cell.clone(), p.clone(), m, 0.5, params).unwrap_err();
    assert!(
        err.to_string().contains("key `time_step_fraction` = 1.5"),
        "{err}"
    );
    let err = System::new(cell.clone(), p.clone(), m, -0.1, EngineParams::default()).unwrap_err();
    assert!(err.to_string().contains("key `friction` = -0.1"), "{err}");
    assert!(matches!(
        Cell::new(Matrix3::zeros()),
        Err(PhysicsError::SingularCell { .. })
    ));
    // a cell smaller than twice the neighbour cutoff
    let tiny = Cell::cubic(3e-4).unwrap();
    let err = System::new(tiny, p, m, 0.5, EngineParams::default()).unwrap_err();
    assert!(matches!(err, PhysicsError::CellTooSmall { .. }), "{err}");
}

/// A blow-up stops with an error that says where and when, never silently.
#[test]
fn a_violent_collision_stops_with_a_located_error() {
    let m = Material::GLASS;
    let cell = Cell::cubic(1e-3).unwrap();
    let s = vec![Vector3::new(0.4, 0.5, 0.5), Vector3::new(0.61, 0.5, 0.5)];
    let mut p = Particles::new(s, vec![1e-4; 2], &m).unwrap();
    p.velocity[0].x = 400.0; // far beyond what a quasi-static run meets
    let params = EngineParams {
        time_step_fraction: 1.0,
        ..Default::default()
    };
    let mut sys = System::new(cell, p, m, 0.5, params).unwrap();
    let err = (0..10_000)
        .find_map(|_| sys.step().err())
        .expect("must fail");
    let text = err.to_string();
    println!("{text}");
    assert!(
        matches!(err, PhysicsError::ExcessiveOverlap { i: 0, j: 1, .. }),
        "{text}"
    );
    assert!(text.contains("step"));

    let m = Material::GLASS;
    let s = vec![Vector3::new(0.4, 0.5, 0.5), Vector3::new(0.5995, 0.5, 0.5)];
    let mut p = Particles::new(s, vec![1e-4; 2], &m).unwrap();
    p.velocity[1].y = f64::NAN;
    let err = System::new(
        Cell::cubic(1e-3).unwrap(),
        p.clone(),
        m,
        0.5,
        EngineParams::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("velocity of particle 1"), "{err}");
    // a NaN that appears during a run is caught at the step it appears
    p.velocity[1].y = 0.0;
    let mut sys = System::new(
        Cell::cubic(1e-3).unwrap(),
        p,
        m,
        0.5,
        EngineParams::default(),
    )
    .unwrap();
    sys.run(3).unwrap();
    sys.velocities_mut()[1].y = f64::NAN;
    let err = sys.step().unwrap_err();
    assert!(
        matches!(err, PhysicsError::NonFinite { step: 4, .. }),
        "{err}"
    );
}

/// The stress the pair kernel sums as it goes (`System::track_stress`, on
/// in a relaxation whose servo strains the cell) has the bits of the stress
/// pass: 400 spheres (more pairs than one kernel task, a short last block),
/// 2 threads, a shear that rebuilds the neighbour list, velocities changed
/// between steps as FIRE changes them, frictional and frictionless. A
/// strain increment drops the sums, and a relaxation leaves none behind.
#[test]
fn the_stress_summed_by_the_kernel_is_the_stress_pass_bit_for_bit() {
    use shearband::physics::relax::{FireParams, PressureServo, RelaxCriteria, fire};
    use shearband::physics::system::{MIN_PAIRS_PER_MEMBER, MIN_PARTICLES_PER_MEMBER};
    let start = pool(2).install(|| glass_packing(800, 2e5, EngineParams::default(), 4));
    // big enough that the 2 threads each get particles and pairs of their own
    assert!(
        start.len() >= 2 * MIN_PARTICLES_PER_MEMBER
            && start.neighbor_pairs() >= 2 * MIN_PAIRS_PER_MEMBER,
        "{} pairs",
        start.neighbor_pairs()
    );
    let bits = |s: &shearband::physics::Stress| {
        [s.normal, s.tangential, s.kinetic]
            .iter()
            .flat_map(|m| m.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
            .collect::<Vec<_>>()
    };
    for friction in [0.5, 0.0] {
        let mut plain = start.clone();
        plain.set_friction(friction).unwrap();
        let mut tracked = plain.clone();
        tracked.track_stress(true);
        let builds = tracked.neighbor_builds();
        pool(2).install(|| {
            for k in 0..300 {
                tracked.step().unwrap();
                plain.step().unwrap();
                assert!(tracked.has_tracked_stress() && !plain.has_tracked_stress());
                // as FIRE mixes them: velocities change, positions do not
                for s in [&mut tracked, &mut plain] {
                    s.velocities_mut().iter_mut().for_each(|v| *v *= 0.9);
                }
                let (a, b) = (tracked.stress(), plain.stress());
                assert_eq!(bits(&a), bits(&b), "mu {friction}, step {k}");
                let mut d = Matrix3::identity() * (1e-7 * (a.pressure() / 2e5 - 1.0));
                d[(0, 1)] = 2e-4;
                tracked.deform(&d).unwrap();
                plain.deform(&d).unwrap();
                assert!(!tracked.has_tracked_stress());
                assert_eq!(
                    bits(&tracked.stress()),
                    bits(&plain.stress()),
                    "strained {k}"
                );
            }
        });
        let rebuilds = tracked.neighbor_builds() - builds;
        println!("mu {friction}: {rebuilds} rebuilds");
        assert!(rebuilds >= 2, "{rebuilds} rebuilds");
        assert_eq!(tracked.particles().position, plain.particles().position);
        // a relaxation under a straining servo tracks for itself only
        let mut relaxed = plain.clone();
        let mut servo = PressureServo::new(2e5, 0.5, 2e-4).unwrap();
        let criteria = RelaxCriteria {
            unbalanced: 0.0,
            kinetic: 0.0,
            stress: 0.0,
            max_iterations: 30,
        };
        fire(
            &mut relaxed,
            &criteria,
            &FireParams::default(),
            Some(&mut servo),
        )
        .unwrap();
        assert!(!relaxed.tracking_stress() && !relaxed.has_tracked_stress());
    }
}

/// A chain of three spheres along x in a periodic cell, each pressed on its
/// two neighbours by overlaps of 1e-4 R, the middle one spinning about the
/// chain: the spin moves no contact point (it is about the contact normal,
/// and Hertz-Mindlin has no twisting resistance), so it meets no torque, and
/// local damping, which scales with the net force and torque, never damps
/// it. The damped-dynamics scheme's background viscous damping does.
#[test]
fn damped_dynamics_stops_a_spin_that_meets_no_torque() {
    use shearband::physics::relax::{FireParams, FixedCell, RelaxCriteria, Scheme, relax};
    let m = Material::GLASS;
    let r = 1e-4;
    // radii r, r, 1.2 r: the middle sphere's two contact forces differ in
    // stiffness, so its net force is not exactly zero (a particle feeling
    // exactly none is stopped outright, which would hide the spin)
    let radii = vec![r, r, 1.2 * r];
    let overlap = 1e-4 * r;
    let length = 2.0 * (radii[0] + radii[1] + radii[2]) - 3.0 * overlap;
    let cell = Cell::new(Matrix3::from_diagonal(&Vector3::new(
        length,
        8.0 * r,
        8.0 * r,
    )))
    .unwrap();
    let centres = [
        0.0,
        2.0 * r - overlap,
        2.0 * r - overlap + 2.2 * r - overlap,
    ];
    let positions = centres
        .iter()
        .map(|x| Vector3::new(x / length, 0.5, 0.5))
        .collect();
    let mut p = Particles::new(positions, radii, &m).unwrap();
    p.spin[1] = Vector3::new(100.0, 0.0, 0.0);
    let start = System::new(cell, p, m, 0.5, EngineParams::default()).unwrap();
    let criteria = RelaxCriteria {
        unbalanced: 1e-6,
        kinetic: 1e-12,
        stress: f64::INFINITY,
        max_iterations: 40_000,
    };
    let go = |viscous_damping: f64| {
        let mut s = start.clone();
        let params = FireParams {
            scheme: Scheme::DampedDynamics,
            viscous_damping,
            ..Default::default()
        };
        let report = relax(&mut s, &criteria, &params, Some(&mut FixedCell)).unwrap();
        (report, s.particles().spin[1].x)
    };
    let (undamped, spin) = go(0.0);
    println!("local damping only: {undamped:?}, spin {spin} rad/s");
    assert_eq!(start.contact_count(), 3);
    assert!(!undamped.converged && spin > 99.0, "{undamped:?} {spin}");
    let viscous = FireParams::default().viscous_damping;
    let (damped, spin) = go(viscous);
    println!("with the background: {damped:?}, spin {spin} rad/s");
    assert!(damped.converged, "{damped:?} {spin}");
    // the spin lost the background's fraction each step, and nothing else
    let expected = 100.0 * (1.0 - viscous).powi(damped.iterations as i32);
    assert!(
        spin > 0.0 && (spin / expected - 1.0).abs() < 1e-9,
        "{spin} vs {expected}"
    );
}

/// `SHEARBAND_ISA` forces a path the CPU has (the benchmark says which ran,
/// and on what CPU), and refuses a name that is no path, or one this CPU
/// lacks, before any work, with the allowed names.
#[test]
fn shearband_isa_forces_a_path_or_is_refused() {
    use common::cli::{command, text};
    use shearband::physics::simd::{Isa, detected};
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let bench = |isa: &str| {
        let args = [
            "bench",
            "--n",
            "64",
            "--threads",
            "1",
            "--steps",
            "20",
            "--friction",
            "0.5",
            "--store",
        ];
        let mut c = command(dir.path(), &args);
        c.arg(&store).env("SHEARBAND_ISA", isa);
        c.output().unwrap()
    };
    for isa in Isa::ALL {
        let o = bench(isa.name());
        let t = text(&o);
        if isa <= detected() {
            assert!(o.status.success(), "{t}");
            assert!(t.contains("bench cpu="), "{t}");
            assert!(t.contains(&format!(" isa={} ", isa.name())), "{t}");
        } else {
            assert!(!o.status.success(), "{t}");
            assert!(
                t.contains(&format!("SHEARBAND_ISA = {}", isa.name()))
                    && t.contains("this CPU lacks")
                    && !t.contains("bench N="),
                "{t}"
            );
        }
    }
    let o = bench("sse9");
    let t = text(&o);
    assert!(
        !o.status.success() && t.contains("allowed: baseline, avx2, avx512"),
        "{t}"
    );
}

/// `run(n)` fuses each step's gather and second kick with the next step's
/// first kick and drift: its trajectory is that of `n` calls of `step`, bit
/// for bit, on one thread and on two, through neighbour rebuilds and the
/// time-step checks (every 128 steps and after each rebuild), frictional and
/// frictionless, with runs of one step and of many.
#[test]
fn run_fuses_phases_and_keeps_the_bits_of_single_steps() {
    let pool = |t| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .unwrap()
    };
    // a thin skin, so that the list is rebuilt often
    let params = EngineParams {
        skin: 0.005,
        ..EngineParams::default()
    };
    let mut base = pool(2).install(|| glass_packing(700, 2e5, params, 23));
    for mu in [0.4, 0.0] {
        base.set_friction(mu).unwrap();
        stir(&mut base, 0.2, 7);
        let by_steps = {
            let mut s = base.clone();
            for _ in 0..300 {
                s.step().unwrap();
            }
            s
        };
        assert!(
            by_steps.neighbor_builds() > base.neighbor_builds() + 2,
            "mu {mu}: rebuilds"
        );
        for threads in [1, 2] {
            let mut s = base.clone();
            pool(threads).install(|| {
                for n in [1, 130, 0, 2, 167] {
                    s.run(n).unwrap();
                }
            });
            assert_eq!(s.steps(), by_steps.steps());
            assert_eq!(
                state_bits(&s),
                state_bits(&by_steps),
                "mu {mu}, {threads} thread(s)"
            );
        }
    }
}
