//! Why damped-dynamics probes miss the kinetic criterion (issue 18): prepare
//! a small packing, shear it, probe E11 forward with each scheme, and print
//! every round where the kinetic energy sits: translational or rotational,
//! and in particles with how many contacts.
//!
//! `cargo run --release --example damped_probe -- N GAMMA_OVER_DELTA0 AMPLITUDE MAX_ITERATIONS`
//! e.g. `-- 250 0.4 1e-3 40000`
use shearband::physics::System;
use shearband::physics::relax::{FireParams, Scheme};
use shearband::stages::Silent;
use shearband::stages::prepare::{PrepareParams, prepare};
use shearband::stages::probe::{
    Direction, ForwardSigns, ProbeParams, Sign, probe, relax_reference,
};
use shearband::stages::shear::{ShearParams, shear};

/// Kinetic energy (J) split: translational and rotational, each by the
/// particle's number of touching contacts (0, 1, 2, 3, 4+).
fn split(system: &System) -> ([f64; 5], [f64; 5]) {
    let mut contacts = vec![0usize; system.particles().len()];
    for (i, j, _) in system.contact_states() {
        contacts[i as usize] += 1;
        contacts[j as usize] += 1;
    }
    let p = system.particles();
    let (mut t, mut r) = ([0.0; 5], [0.0; 5]);
    for (i, c) in contacts.iter().enumerate() {
        let k = (*c).min(4);
        t[k] += 0.5 * p.velocity[i].norm_squared() / p.inv_mass[i];
        r[k] += 0.5 * p.spin[i].norm_squared() / p.inv_inertia[i];
    }
    (t, r)
}

/// The particle with the most kinetic energy: its contacts, the cosine
/// between its two contact normals (-1: diametrically opposed), the cosine
/// between its spin and its first contact's normal, and |torque| / |F_i|
/// scale (torque over mean contact force times R).
fn hottest(system: &System) -> String {
    let p = system.particles();
    let ke = |i: usize| {
        0.5 * (p.velocity[i].norm_squared() / p.inv_mass[i]
            + p.spin[i].norm_squared() / p.inv_inertia[i])
    };
    let Some(i) = (0..p.len()).max_by(|&a, &b| ke(a).total_cmp(&ke(b))) else {
        return String::new();
    };
    let cell = system.cell();
    let normals: Vec<_> = system
        .contact_states()
        .into_iter()
        .filter_map(|(a, b, _)| {
            let (a, b) = (a as usize, b as usize);
            if a == i {
                Some(cell.branch(&p.position[i], &p.position[b]).normalize())
            } else if b == i {
                Some(cell.branch(&p.position[i], &p.position[a]).normalize())
            } else {
                None
            }
        })
        .collect();
    let spin = p.spin[i];
    let cos =
        |a: &nalgebra::Vector3<f64>, b: &nalgebra::Vector3<f64>| a.dot(b) / (a.norm() * b.norm());
    format!(
        "hottest {i}: {} contacts, n1.n2 {:.6}, spin.n1 {:.6}, K rot/trans {:.1e}, |torque| {:.1e} N m, |F| {:.1e} N",
        normals.len(),
        if normals.len() >= 2 {
            cos(&normals[0], &normals[1])
        } else {
            f64::NAN
        },
        if !normals.is_empty() {
            cos(&spin, &normals[0]).abs()
        } else {
            f64::NAN
        },
        (spin.norm_squared() / p.inv_inertia[i]) / (p.velocity[i].norm_squared() / p.inv_mass[i]),
        p.torque[i].norm(),
        p.force[i].norm(),
    )
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let arg = |k: usize| -> f64 { a[k].parse().expect("a number") };
    let (n, g, amplitude, cap) = (arg(1) as usize, arg(2), arg(3), arg(4) as u64);
    let prepared = prepare(
        &PrepareParams {
            particles: n,
            ..Default::default()
        },
        &mut Silent,
    )
    .expect("prepare");
    let delta0 = prepared.report.delta0.overlap;
    let sheared = shear(
        &prepared.state,
        &ShearParams::default(),
        2e5,
        delta0,
        g,
        &mut Silent,
    )
    .expect("shear");
    for scheme in [Scheme::Fire, Scheme::DampedDynamics] {
        let params = ProbeParams {
            max_iterations: cap,
            fire: FireParams {
                scheme,
                ..Default::default()
            },
            ..Default::default()
        };
        let reference =
            relax_reference(&sheared.state, amplitude, ForwardSigns::ISOTROPIC, &params)
                .expect("reference");
        println!("{scheme:?}: reference {:?}", reference.report);
        let r = probe(
            &reference,
            Direction::E11,
            Sign::Forward,
            amplitude,
            &params,
            |s, rep| {
                let (t, rot) = split(s);
                let e = s.elastic_energy();
                let f = |v: [f64; 5]| v.map(|x| format!("{:.1e}", x / e)).join(" ");
                println!(
                    "  it {:>6} K/E {:.2e} unbalanced {:.2e} sliding {:>4}/{:<4} | K/E by contacts 0,1,2,3,4+: trans {} | rot {}",
                    rep.iterations,
                    rep.kinetic_ratio,
                    rep.unbalanced,
                    s.sliding_count(),
                    s.contact_count(),
                    f(t),
                    f(rot)
                );
                println!("    {}", hottest(s));
            },
        )
        .expect("probe");
        println!(
            "{scheme:?}: A1111 = {:.4e} Pa, {:?}",
            r.modulus(0, 0),
            r.probed
        );
    }
}
