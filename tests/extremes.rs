//! The extremes of the scene (issue 6, speed against accuracy): the
//! frictionless kernel against the frictional one.
//! Figures and commands: docs/extremes.md.

use nalgebra::{Matrix3, Vector3};
use shearband::physics::relax::RelaxCriteria;
use shearband::physics::rng::SplitMix64;
use shearband::physics::{EngineParams, Material, System};

/// Small systems run fastest on one thread (no wake-ups of a pool).
fn one_thread<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(f)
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
    let p = &s.particles;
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
        s.particles.velocity[i] = Vector3::new(u(), u(), u()) * 0.01;
        s.particles.spin[i] = Vector3::new(u(), u(), u()) * 100.0;
    }
    s.refresh().unwrap();
    s
}

/// mu = 0 runs a kernel that stores no tangential history, loads no spins,
/// accumulates no torques and integrates no rotations. Skipping that work
/// changed no bit of the results: the hashes below were taken before (commit
/// 4f1f5cc) on a compression, a stirred run, a frictional run and a switch
/// back to mu = 0 (which now also clears the torques left by the frictional
/// run; the hash of that last state leaves torques out). Update them only
/// with PHYSICS_VERSION.
#[test]
fn frictionless_kernel_skips_rotations_and_changes_no_result() {
    one_thread(|| {
        let mut s = stirred_frictionless();
        let spins = s.particles.spin.clone();
        s.run(2000).unwrap();
        assert_eq!(state_hash(&s, true), 0xead4_0870_6727_a730);
        // spins are carried, never changed; no torque, no tangential force
        assert_eq!(s.particles.spin, spins);
        assert!(s.particles.torque.iter().all(|t| *t == Vector3::zeros()));
        assert!(
            s.contacts()
                .all(|(_, _, c)| c.tangential == Vector3::zeros())
        );
        assert_eq!(s.stress().tangential, Matrix3::zeros());
        assert_eq!(s.sliding_count(), 0);

        s.set_friction(0.5).unwrap();
        s.run(500).unwrap();
        assert_eq!(state_hash(&s, true), 0xd448_039b_236f_4498);
        assert!(s.particles.torque.iter().any(|t| *t != Vector3::zeros()));
        s.set_friction(0.0).unwrap();
        s.run(1000).unwrap();
        assert_eq!(state_hash(&s, false), 0x9896_2eda_b0d6_db09);
        // switching to mu = 0 cleared the torques of the frictional run
        assert!(s.particles.torque.iter().all(|t| *t == Vector3::zeros()));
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
        b.particles.spin = base.particles.spin.clone();
        b.refresh().unwrap();
        a.run(2000).unwrap();
        b.run(2000).unwrap();
        let worst = (0..a.len())
            .map(|i| {
                a.cell()
                    .branch(&a.particles.position[i], &b.particles.position[i])
                    .norm()
            })
            .fold(0.0, f64::max);
        println!("largest position difference {:.3e} R", worst / 1e-4);
        assert!(worst < 1e-9 * 1e-4);
        assert!(b.frictional() && !a.frictional());
    })
}
