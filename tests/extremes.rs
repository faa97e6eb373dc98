//! The extremes of the scene (issue 6, speed against accuracy): the Hertz
//! scaling of Delta0 over four decades of pressure, a 50-sphere packing, a
//! relaxation to an unbalanced-force ratio of 1e-10, the stability limit of
//! the time step, and the frictionless kernel against the frictional one.
//! Figures and commands: docs/extremes.md.

mod common;

use nalgebra::{Matrix3, Vector3};
use shearband::physics::contact::normal::hertz;
use shearband::physics::material::effective_young;
use shearband::physics::relax::{
    FireParams, FixedCell, RelaxCriteria, ServoMode, TriaxialServo, fire,
};
use shearband::physics::rng::SplitMix64;
use shearband::physics::{Cell, EngineParams, Material, Particles, PhysicsError, System};
use shearband::stages::prepare::{PrepareParams, Prepared, Stage1Protocol, prepare};
use shearband::stages::{Silent, StageError};
use std::sync::OnceLock;

/// Small systems run fastest on one thread (no wake-ups of a pool).
fn one_thread<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(f)
}

/// A packing of 50 spheres prepared with the preparation's defaults, on one
/// thread.
fn prepared_50(seed: u64) -> Prepared {
    one_thread(|| {
        let params = PrepareParams {
            particles: 50,
            seed,
            ..Default::default()
        };
        prepare(&params, &mut Silent).unwrap()
    })
}

/// Least-squares slope of ln y against ln x.
fn log_slope(x: &[f64], y: &[f64]) -> f64 {
    let lx: Vec<f64> = x.iter().map(|v| v.ln()).collect();
    let ly: Vec<f64> = y.iter().map(|v| v.ln()).collect();
    let n = lx.len() as f64;
    let (mx, my) = (lx.iter().sum::<f64>() / n, ly.iter().sum::<f64>() / n);
    let sxy: f64 = lx.iter().zip(&ly).map(|(a, b)| (a - mx) * (b - my)).sum();
    let sxx: f64 = lx.iter().map(|a| (a - mx).powi(2)).sum();
    sxy / sxx
}

// ---------------------------------------------------------------------------
// Delta0 against p0

/// p0 from 1 kPa to 10 MPa.
const PRESSURES: [f64; 4] = [1e3, 3e4, 1e6, 1e7];

/// The preparation of one packing (100 spheres, seed 1) at each of PRESSURES.
///
/// Stage 1 is the same for every p0: frictionless compression to phi = 0.60,
/// below the jamming of these packings (0.62-0.64), with a pressure cap of
/// 500 Pa, below the smallest p0 (prepare requires cap < p0), under the
/// capped-volume protocol (the default compacts at p0 first). With the same
/// seed it ends in the same unjammed state whatever p0, and stage 2 (mu = 0.5,
/// pressure servo) compresses that one state to each p0. The default stage 1
/// (to phi = 0.64 with a cap of p0/20) cannot reach 1 kPa: at a cap of 50 Pa
/// a quasi-static compression through jamming needs far more than its 4e5
/// iterations (the time scale d sqrt(rho/p) grows as p falls) and it stops
/// unrelaxed (K/E ~ 1e2) at phi ~ 0.58, which makes the 1 kPa packing a
/// different, looser structure.
///
/// The decompression estimate of Delta0 takes 4 steps of
/// `decompression_strain`, 1e-4 at 200 kPa, i.e. 0.1 Delta0 each: the step is
/// scaled as p0^(2/3) to stay 0.1 Delta0, otherwise one step of 1e-4 would
/// unload the 1 kPa packing (Delta0 ~ 4e-5) entirely. The estimate is still an
/// extrapolation of the measured p^(2/3) to zero, free to come out anywhere.
fn pressure_series() -> &'static Vec<Prepared> {
    static SERIES: OnceLock<Vec<Prepared>> = OnceLock::new();
    SERIES.get_or_init(|| {
        one_thread(|| {
            PRESSURES
                .iter()
                .map(|&p0| {
                    let params = PrepareParams {
                        particles: 100,
                        seed: 1,
                        pressure: p0,
                        stage1_solid_fraction: 0.60,
                        stage1_pressure_cap: 500.0,
                        stage1_protocol: Stage1Protocol::CappedVolume,
                        decompression_strain: 1e-4 * (p0 / 2e5).powf(2.0 / 3.0),
                        ..Default::default()
                    };
                    prepare(&params, &mut Silent).unwrap()
                })
                .collect()
        })
    })
}

/// Hertz contacts: Delta0 ~ p0^(2/3). The exponent of the overlap estimate
/// (and of the decompression one) comes out a few percent below 2/3, because
/// the contact network gains contacts as p0 rises (Z from about 4 at 1 kPa to
/// 5.7 at 10 MPa): the mean force per contact grows more slowly than p0. The
/// virial gives p = Z phi <F> / (4 pi R^2) for equal spheres, so
/// Delta0 (Z phi)^(2/3) must follow p0^(2/3) closely; it leaves only the shape
/// of the overlap distribution, and the Hertz law itself, to move it.
/// (The stage-2 volumetric strain is not a Delta0 here: from the loose start
/// it contains the compaction of stage 2 up to jamming, most of it at 1 kPa.)
#[test]
fn delta0_scales_as_p0_to_the_two_thirds() {
    let series = pressure_series();
    let mut overlap = Vec::new();
    let mut decompression = Vec::new();
    let mut corrected = Vec::new();
    for (p, &p0) in series.iter().zip(&PRESSURES) {
        let r = &p.report;
        println!(
            "p0 = {p0:.0e} Pa: phi = {:.4}, Z = {:.3}, Z* = {:.3}, Delta0 overlap {:.4e} decompression {:.4e} stage2 {:.4e}; stage 1 {} iterations, stage 2 {}",
            r.phi,
            r.z,
            r.z_no_rattlers,
            r.delta0.overlap,
            r.delta0.decompression,
            r.delta0.stage2_volumetric,
            r.stage1.iterations,
            r.stage2.iterations
        );
        assert!(r.stage2.converged, "stage 2 at {p0} Pa: {:?}", r.stage2);
        assert!((r.pressure / p0 - 1.0).abs() <= 1e-3, "p = {}", r.pressure);
        // one and the same stage 1 for every p0
        assert_eq!(r.stage1, series[0].report.stage1);
        overlap.push(r.delta0.overlap);
        decompression.push(r.delta0.decompression);
        corrected.push(r.delta0.overlap * (r.z * r.phi).powf(2.0 / 3.0));
    }
    let two_thirds = 2.0 / 3.0;
    let fits = [
        (
            "overlap 1.5 <delta>/R",
            log_slope(&PRESSURES, &overlap),
            0.05,
        ),
        ("decompression", log_slope(&PRESSURES, &decompression), 0.05),
        (
            "overlap x (Z phi)^(2/3)",
            log_slope(&PRESSURES, &corrected),
            0.02,
        ),
    ];
    for (name, exponent, tol) in fits {
        println!(
            "Delta0 ({name}) ~ p0^{exponent:.4} ({:+.2}% from 2/3, tolerance {:.0}%)",
            100.0 * (exponent / two_thirds - 1.0),
            100.0 * tol
        );
        assert!(
            (exponent / two_thirds - 1.0).abs() < tol,
            "{name}: exponent {exponent}"
        );
    }
}

// ---------------------------------------------------------------------------
// A 50-sphere packing

/// N = 50 prepares, and the state is the paper's kind (SPEC: phi 0.63-0.66,
/// Z* 5.5-6.5, Delta0 of order 1e-3 at 200 kPa) for every seed tried. Small
/// packings jam lower and over a wider range (phi = 0.614-0.648 after stage 2
/// over these 8 seeds, stage 1 compacting at p0), so stage 1 needs a wider
/// `stage1_solid_fraction_tolerance` than the default 0.02, and a tolerance
/// a seed's jamming misses is refused with an error that says so; the solid
/// fraction range is widened to 0.60 for the same reason. Fewer spheres make a
/// cell narrower than twice the neighbour cutoff, which is refused by name.
#[test]
fn fifty_spheres_prepare_to_a_sane_state() {
    one_thread(|| {
        for seed in 1..=8 {
            let params = PrepareParams {
                particles: 50,
                seed,
                stage1_solid_fraction_tolerance: 0.05,
                ..Default::default()
            };
            let r = prepare(&params, &mut Silent).unwrap().report;
            println!(
                "N = 50, seed {seed}: phi = {:.4}, Z = {:.3}, Z* = {:.3} ({} rattlers), Delta0 = {:.3e}",
                r.phi, r.z, r.z_no_rattlers, r.rattlers, r.delta0.overlap
            );
            assert!(r.stage2.converged);
            assert!((r.pressure / 2e5 - 1.0).abs() <= 1e-3);
            assert!((0.60..0.66).contains(&r.phi), "phi = {}", r.phi);
            assert!(
                (5.5..6.5).contains(&r.z_no_rattlers),
                "Z* = {}",
                r.z_no_rattlers
            );
            assert!(r.rattlers <= 5, "{} rattlers", r.rattlers);
            for d in [r.delta0.overlap, r.delta0.decompression] {
                assert!((5e-4..2e-3).contains(&d), "Delta0 {d}");
            }
        }
        // a tolerance the jamming of seed 1 (phi = 0.627 after compaction at
        // p0) misses is refused, naming what to change
        let params = PrepareParams {
            particles: 50,
            stage1_solid_fraction_tolerance: 0.005,
            ..Default::default()
        };
        let err = prepare(&params, &mut Silent).unwrap_err().to_string();
        println!("{err}");
        assert!(
            err.contains("cannot be reached")
                && err.contains("jams at phi = 0.62")
                && err.contains("stage1_solid_fraction_tolerance"),
            "{err}"
        );
        // 10 spheres at phi = 0.64 make a cube of 4.0e-4 m < 2 x 2.1e-4 m
        let params = PrepareParams {
            particles: 10,
            seed: 2,
            ..Default::default()
        };
        match prepare(&params, &mut Silent) {
            Err(StageError::Physics(e @ PhysicsError::CellTooSmall { .. })) => {
                assert!(e.to_string().contains("cell too small"), "{e}")
            }
            other => panic!("expected CellTooSmall, got {other:?}"),
        }
    })
}

// ---------------------------------------------------------------------------
// A deep relaxation

/// FIRE at fixed cell reaches an unbalanced-force ratio of 1e-10, checked
/// against net forces summed here from the contact forces, at 200 kPa (50
/// spheres) and at 30 kPa (the loose packing of the pressure series). Rounding
/// sets a floor that rises as the overlaps shrink and as the packing nears
/// isostaticity (soft modes): measured, about 1e-14 at 200 kPa, 3e-12 at
/// 30 kPa, 1e-10 at 1 kPa (there 1e-10 is reached only just, and 1e-11 not
/// in 1e5 iterations), so 1e-10 is a deep target down to a few kPa.
#[test]
fn fire_reaches_an_unbalanced_force_ratio_of_1e_10() {
    let prepared = prepared_50(2);
    let low = &pressure_series()[1];
    for (name, state) in [("200 kPa", &prepared.state), ("30 kPa", &low.state)] {
        let mut system = state.system.clone();
        let before = system.stress().pressure();
        let criteria = RelaxCriteria {
            unbalanced: 1e-10,
            kinetic: 1e-20,
            stress: 1.0,
            max_iterations: 200_000,
        };
        let r = one_thread(|| {
            fire(
                &mut system,
                &criteria,
                &FireParams::default(),
                Some(&mut FixedCell),
            )
        })
        .unwrap();
        // the ratio from the contact forces directly
        let n = system.len();
        let mut net = vec![Vector3::zeros(); n];
        let (mut contact, mut count) = (0.0, 0);
        for (i, j, f, _) in system.contact_forces() {
            net[i as usize] += f;
            net[j as usize] -= f;
            contact += f.norm();
            count += 1;
        }
        let mean_net = net.iter().map(|f| f.norm()).sum::<f64>() / n as f64;
        let ratio = mean_net / (contact / count as f64);
        println!(
            "{name}: {} iterations, unbalanced {:.3e} (engine {:.3e}), K/E {:.1e}, p {:.6e} -> {:.6e} Pa",
            r.iterations, ratio, r.unbalanced, r.kinetic_ratio, before, r.pressure
        );
        assert!(r.converged, "{name}: {r:?}");
        assert!(ratio <= 1e-10, "{name}: {ratio:e}");
        assert!((ratio / r.unbalanced - 1.0).abs() < 1e-3);
        // fixed cell: the pressure moves only by what the last relaxation removed
        assert!((r.pressure / before - 1.0).abs() < 1e-3);
    }
}

// ---------------------------------------------------------------------------
// The stability limit of the time step

fn glass_mass(r: f64) -> f64 {
    Material::GLASS.sphere_mass(r)
}

/// The estimate of omega_max on two systems with known answers: a simple
/// cubic lattice of frictionless spheres (nearest-neighbour springs:
/// omega_max^2 = 4 k_n / m, the zone-boundary mode), and a frictional pair
/// (the tangential sliding mode, omega^2 = k_t (2/m + 2 a^2/I)).
#[test]
fn stiffest_mode_of_a_lattice_and_of_a_pair() {
    let m = Material::GLASS;
    let r = 1e-4;
    let delta = 1e-7;
    let side = 4;
    let spacing = 2.0 * r - delta;
    let cell = Cell::cubic(side as f64 * spacing).unwrap();
    let mut s = Vec::new();
    for x in 0..side {
        for y in 0..side {
            for z in 0..side {
                s.push(Vector3::new(x as f64, y as f64, z as f64).map(|c| (c + 0.5) / side as f64));
            }
        }
    }
    let n = s.len();
    let p = Particles::new(s, vec![r; n], &m).unwrap();
    let lattice = System::new(cell, p, m, 0.0, EngineParams::default()).unwrap();
    assert_eq!(lattice.contact_count(), 3 * n);
    let k_n = hertz(effective_young(&m, &m), r / 2.0, delta).stiffness;
    let expected = (4.0 * k_n / glass_mass(r)).sqrt();
    let w = lattice.max_frequency();
    println!("lattice: omega_max {w:.6e} vs {expected:.6e} rad/s");
    assert!((w / expected - 1.0).abs() < 1e-6);

    let cell = Cell::cubic(1e-3).unwrap();
    let si = Vector3::new(0.5, 0.5, 0.5);
    let sj = si + Vector3::new(spacing / 1e-3, 0.0, 0.0);
    let p = Particles::new(vec![si, sj], vec![r; 2], &m).unwrap();
    let pair = System::new(cell, p, m, 0.5, EngineParams::default()).unwrap();
    let a = (r / 2.0 * delta).sqrt();
    let k_t = 8.0 * shearband::physics::material::effective_shear(&m, &m) * a;
    let arm = r - delta / 2.0;
    let inertia = 0.4 * glass_mass(r) * r * r;
    let expected = (k_t * (2.0 / glass_mass(r) + 2.0 * arm * arm / inertia)).sqrt();
    let w = pair.max_frequency();
    println!("pair: omega_max {w:.6e} vs {expected:.6e} rad/s");
    assert!((w / expected - 1.0).abs() < 1e-9);
    // limit = 2 / omega_max
    assert!((pair.stable_time_step() * w - 2.0).abs() < 1e-12);
}

/// At 10 MPa the stiffest mode of the 100-sphere packing (frictional: a
/// rotational one) puts the stability limit below 1 t_R, the largest
/// time_step_fraction the engine accepts: a step of 1.0 t_R, or one just
/// above the limit, on the strained packing is refused before anything moves,
/// with an error that names the step and the limit; 0.95 of the limit runs and
/// stays bounded. FIRE grows its step to 2.5 time_step_fraction t_R, and is
/// refused when that exceeds the limit; below it, two step sizes give the same
/// quasi-static path. The limit falls as p0^(-1/6) (k ~ delta^(1/2) ~ p^(1/3)).
///
/// What the check replaces (measured with the check removed, docs/extremes.md):
/// above the limit a frictionless packing blows up within ~100 steps (caught
/// by the overlap limit), but a frictional one stays bounded, its energy
/// growing by 3-60% with no error, up to about 1.5 times the limit; and FIRE
/// with its largest step above the limit converged to q/p 20-30% off.
#[test]
fn time_steps_above_the_stability_limit_are_refused_and_below_it_run() {
    let series = pressure_series();
    let limits: Vec<f64> = series
        .iter()
        .map(|p| p.state.system.stable_time_step() / p.state.system.rayleigh_time())
        .collect();
    let slope = log_slope(&PRESSURES, &limits);
    println!("stability limit / t_R at p0 = {PRESSURES:?}: {limits:.4?}, ~ p0^{slope:.4}");
    assert!((slope / (-1.0 / 6.0) - 1.0).abs() < 0.1, "slope {slope}");
    let state = &series[3].state;
    let limit = limits[3];
    assert!(limit < 1.0, "limit {limit} t_R at 10 MPa");

    // the packing under strain: one axial step scaled like Delta0 from the
    // paper's 4e-6 at 200 kPa
    let mut strained = state.system.clone();
    let mut d = Matrix3::zeros();
    d[(0, 0)] = -4e-6 * (1e7f64 / 2e5).powf(2.0 / 3.0);
    strained.apply_affine_strain(&d).unwrap();
    let t_r = strained.rayleigh_time();

    // time_step_fraction = 1.0, as a user would set it
    let params = EngineParams {
        time_step_fraction: 1.0,
        ..Default::default()
    };
    let mut fresh = System::new(
        strained.cell().clone(),
        strained.particles().clone(),
        *strained.material(),
        strained.friction(),
        params,
    )
    .unwrap();
    let before = fresh.particles().position.clone();
    let err = fresh.step().unwrap_err();
    println!("{err}");
    let text = err.to_string();
    assert!(
        text.contains("simulation unstable at step 0")
            && text.contains("1.000 t_R")
            && text.contains("lower time_step_fraction"),
        "{text}"
    );
    assert_eq!(fresh.particles().position, before, "nothing may move");
    assert_eq!(fresh.steps(), 0);

    // just above the limit, on the strained state
    let mut above = strained.clone();
    above.set_dt(1.02 * limit * t_r).unwrap();
    let n0 = above.steps();
    match above.step() {
        Err(PhysicsError::UnstableTimeStep {
            step,
            fraction,
            limit_fraction,
            ..
        }) => {
            assert_eq!(step, n0);
            assert!((fraction / (1.02 * limit) - 1.0).abs() < 1e-12);
            // the strain step moves the limit a little
            assert!(
                (limit_fraction / limit - 1.0).abs() < 0.02,
                "{limit_fraction}"
            );
        }
        other => panic!("expected UnstableTimeStep, got {other:?}"),
    }

    // just below it: stirred, 5000 steps, energy bounded (friction only takes)
    let mut below = strained.clone();
    below.set_dt(0.95 * limit * t_r).unwrap();
    common::stir(&mut below, 1e-4, 11);
    let energy = |s: &System| s.kinetic_energy() + s.elastic_energy();
    let e0 = energy(&below);
    let mut growth = 0.0f64;
    one_thread(|| {
        for _ in 0..50 {
            below.run(100).unwrap();
            growth = growth.max(energy(&below) / e0 - 1.0);
        }
    });
    println!(
        "0.95 of the limit: 5000 steps, largest energy growth {growth:.2e}, largest overlap {:.3e} R*",
        below.max_overlap_ratio()
    );
    assert!(growth < 1e-4, "energy grew by {growth:e}");

    // FIRE: its largest step 2.5 dt must be below the limit
    let criteria = RelaxCriteria {
        unbalanced: 1e-4,
        kinetic: 1e-8,
        stress: 1e-3,
        max_iterations: 100_000,
    };
    let path = |fraction: f64| {
        let mut s = state.system.clone();
        s.set_dt(fraction * t_r).unwrap();
        let mut servo = TriaxialServo::new(ServoMode::MeanPressure, 1e7, 0.5, 1e-4).unwrap();
        let mut q = Vec::new();
        for _ in 0..5 {
            s.apply_affine_strain(&d)?;
            let r = fire(&mut s, &criteria, &FireParams::default(), Some(&mut servo))?;
            assert!(r.converged);
            q.push(s.stress().q() / 1e7);
        }
        Ok::<_, PhysicsError>(q)
    };
    let err = one_thread(|| path(1.02 * limit / 2.5)).unwrap_err();
    println!("{err}");
    assert!(
        matches!(err, PhysicsError::UnstableTimeStep { stepper, .. } if stepper == "largest FIRE"),
        "{err}"
    );
    let (a, b) = one_thread(|| (path(0.1).unwrap(), path(0.95 * limit / 2.5).unwrap()));
    println!("q/p0 along 5 axial steps: FIRE dt_max 0.25 t_R {a:.5?}, 0.95 of the limit {b:.5?}");
    for (x, y) in a.iter().zip(&b) {
        assert!((x / y - 1.0).abs() < 0.01, "{a:?} vs {b:?}");
    }
}

// ---------------------------------------------------------------------------
// The frictionless kernel

/// FNV-1a over the bits of a state: positions, velocities, spins, forces,
/// torques (when `torques`) and the contact histories.
fn state_hash(s: &System, torques: bool) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |x: f64| {
        for b in x.to_bits().to_le_bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    let p = &s.particles();
    let mut fields = vec![&p.position, &p.velocity, &p.spin, &p.force];
    if torques {
        fields.push(&p.torque);
    }
    for v in fields.into_iter().flatten() {
        v.iter().for_each(|x| eat(*x));
    }
    for (_, _, c) in s.contacts() {
        eat(c.delta);
        c.tangential.iter().for_each(|x| eat(*x));
    }
    h
}

/// A frictionless packing of 100 spheres, stirred (velocities and spins).
fn stirred_frictionless() -> System {
    let spec = shearband::physics::packing::PackingSpec {
        n: 100,
        radius: 1e-4,
        material: Material::GLASS,
        friction: 0.0,
        pressure: 2e5,
        seed: 4,
    };
    let criteria = RelaxCriteria {
        unbalanced: 2e-2,
        kinetic: 1e-2,
        stress: 2e-2,
        max_iterations: 200_000,
    };
    let (mut s, _) =
        shearband::physics::packing::compressed_packing(&spec, EngineParams::default(), &criteria)
            .unwrap();
    let mut rng = SplitMix64::new(11);
    for i in 0..s.len() {
        let mut u = || 2.0 * rng.uniform() - 1.0;
        s.velocities_mut()[i] = Vector3::new(u(), u(), u()) * 0.01;
        s.spins_mut()[i] = Vector3::new(u(), u(), u()) * 100.0;
    }
    s.refresh().unwrap();
    s
}

/// mu = 0 runs a kernel that stores no tangential history, loads no spins,
/// accumulates no torques and integrates no rotations. When it was written
/// (commit 4f1f5cc, physics version 2), skipping that work changed no bit:
/// the hashes then were those of the run before it, on a compression, a
/// stirred run, a frictional run and a switch back to mu = 0 (which now also
/// clears the torques left by the frictional run; the hash of that last
/// state leaves torques out). The hashes below are physics version 3's, so
/// they now guard against any change of result; update them only with
/// PHYSICS_VERSION.
#[test]
fn frictionless_kernel_skips_rotations_and_changes_no_result() {
    one_thread(|| {
        let mut s = stirred_frictionless();
        let spins = s.particles().spin.clone();
        s.run(2000).unwrap();
        assert_eq!(state_hash(&s, true), 0x4641_f6bf_a89b_6dc7);
        // spins are carried, never changed; no torque, no tangential force
        assert_eq!(s.particles().spin, spins);
        assert!(s.particles().torque.iter().all(|t| *t == Vector3::zeros()));
        assert!(
            s.contacts()
                .all(|(_, _, c)| c.tangential == Vector3::zeros())
        );
        assert_eq!(s.stress().tangential, Matrix3::zeros());
        assert_eq!(s.sliding_count(), 0);

        s.set_friction(0.5).unwrap();
        s.run(500).unwrap();
        assert_eq!(state_hash(&s, true), 0x5bf4_4a27_1650_f09a);
        assert!(s.particles().torque.iter().any(|t| *t != Vector3::zeros()));
        s.set_friction(0.0).unwrap();
        s.run(1000).unwrap();
        assert_eq!(state_hash(&s, false), 0xb1f3_309b_6987_1a59);
        // switching to mu = 0 cleared the torques of the frictional run
        assert!(s.particles().torque.iter().all(|t| *t == Vector3::zeros()));
    })
}

/// The frictionless kernel is the mu -> 0 limit of the frictional one: with
/// mu = 1e-12 the tangential forces are capped at 1e-12 F_n, and 2000 steps of
/// the stirred packing end within 1e-9 R of the frictionless run.
#[test]
fn frictionless_kernel_is_the_limit_of_vanishing_friction() {
    one_thread(|| {
        let base = stirred_frictionless();
        let mut a = base.clone();
        let mut b = base.clone();
        b.set_friction(1e-12).unwrap();
        // set_friction keeps the stirred spins only for mu > 0
        b.spins_mut().copy_from_slice(&base.particles().spin);
        b.refresh().unwrap();
        a.run(2000).unwrap();
        b.run(2000).unwrap();
        let worst = (0..a.len())
            .map(|i| {
                a.cell()
                    .branch(&a.particles().position[i], &b.particles().position[i])
                    .norm()
            })
            .fold(0.0, f64::max);
        println!("largest position difference {:.3e} R", worst / 1e-4);
        assert!(worst < 1e-9 * 1e-4);
        assert!(b.frictional() && !a.frictional());
    })
}

/// A relaxation at fixed cell skips the stress and the zero strain
/// increment each iteration (`Servo::holds_cell`). The skip changes no bit:
/// the same relaxation under a servo that strains by zero every iteration,
/// through `deform`, ends in the same state, cell included.
#[test]
fn holding_the_cell_skips_the_zero_strain_and_changes_no_bit() {
    use shearband::physics::Stress;
    use shearband::physics::relax::Servo;
    struct ZeroStrain;
    impl Servo for ZeroStrain {
        fn strain(&mut self, _: &System, _: &Stress) -> Matrix3<f64> {
            Matrix3::zeros()
        }
        fn error(&self, _: &System, _: &Stress) -> f64 {
            0.0
        }
    }
    assert!(FixedCell.holds_cell() && !ZeroStrain.holds_cell());
    let prepared = prepared_50(3);
    let mut start = prepared.state.system.clone();
    let mut shear = Matrix3::zeros();
    shear[(0, 1)] = 2e-5;
    start.apply_affine_strain(&shear).unwrap();
    let criteria = RelaxCriteria {
        unbalanced: 1e-6,
        kinetic: 1e-12,
        stress: 1.0,
        max_iterations: 20_000,
    };
    let relaxed = |servo: &mut (dyn Servo + Send)| {
        let mut s = start.clone();
        let r =
            one_thread(|| fire(&mut s, &criteria, &FireParams::default(), Some(servo))).unwrap();
        (s, r.iterations)
    };
    let (held, n_held) = relaxed(&mut FixedCell);
    let (strained, n_strained) = relaxed(&mut ZeroStrain);
    assert!(n_held > 100, "{n_held} iterations");
    assert_eq!(n_held, n_strained);
    assert_eq!(state_hash(&held, true), state_hash(&strained, true));
    let bits = |s: &System| {
        s.cell()
            .matrix()
            .iter()
            .map(|x| x.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&held), bits(&strained));
}
