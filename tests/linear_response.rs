//! The stiffness from the contact network (physics::linear_response)
//! against the engine's own probes of a random packing: sheared frictional
//! spheres (every contact held below its Coulomb limit, so that a probe
//! at 1e-9 does not slide any), and the same spheres without friction.
//!
//! The probes run the plain Mindlin variant: with the rescale the
//! relaxation's own path changes the answer (each transient unloading
//! scales a stored force down, and nothing scales it up again), so a probe
//! is not the response to its net motion; docs/linear-response.md
//! measures that difference.

use shearband::physics::contact::TangentialVariant;
use shearband::physics::linear_response::{Branch, COMPONENTS, linear_response, linear_responses};
use shearband::stages::prepare::{PrepareParams, prepare};
use shearband::stages::probe::{
    Direction, ForwardSigns, ProbeParams, Sign, probe, relax_reference,
};
use shearband::stages::shear::{ShearParams, shear};
use shearband::stages::{PackingState, Silent};
use std::sync::OnceLock;

/// 250 spheres sheared to gamma/Delta0 = 0.3, plain Mindlin variant.
fn sheared() -> &'static PackingState {
    static STATE: OnceLock<PackingState> = OnceLock::new();
    STATE.get_or_init(|| {
        let mut params = PrepareParams {
            particles: 250,
            seed: 3,
            ..Default::default()
        };
        params.engine.contact.tangential = TangentialVariant::Plain;
        let prepared = prepare(&params, &mut Silent).unwrap();
        let delta0 = prepared.report.delta0.overlap;
        let protocol = ShearParams::default();
        shear(
            &prepared.state,
            &protocol,
            params.pressure,
            delta0,
            0.3,
            &mut Silent,
        )
        .unwrap()
        .state
    })
}

/// Every probed component of `state` at 1e-9, relaxed to an unbalanced
/// force ratio of `unbalanced` x 1e-9, against the elastic tensor: within
/// `tolerance` of the probe's own column (its diagonal modulus), or with
/// `of_the_tensor`, of the tensor's largest modulus.
fn probes_agree(state: &PackingState, unbalanced: f64, tolerance: f64, of_the_tensor: bool) {
    let amplitude = 1e-9;
    let params = ProbeParams {
        unbalanced_per_amplitude: unbalanced,
        ..Default::default()
    };
    let forward = ForwardSigns::ISOTROPIC;
    let reference = relax_reference(state, amplitude, forward, &params).unwrap();
    let net = reference.state.system.network();
    assert_eq!(net.contacts.iter().filter(|c| c.at_limit).count(), 0);
    let signs = [
        forward.e11,
        forward.e22,
        forward.e33,
        forward.e12,
        forward.e13,
        1.0,
    ];
    let linear = linear_response(&net, Branch::Elastic, signs).unwrap();
    assert!(linear.residual < 1e-10, "{:?}", linear.columns);
    let probes: Vec<_> = Direction::ALL
        .iter()
        .map(|&d| {
            let r = probe(&reference, d, Sign::Forward, amplitude, &params, |_, _| {}).unwrap();
            assert!(r.converged(), "{d:?}: {:?}", r.probed);
            r
        })
        .collect();
    let largest = probes
        .iter()
        .map(|r| {
            let (p, q) = r.direction.indices();
            r.modulus(p, q).abs()
        })
        .fold(0.0, f64::max);
    for r in &probes {
        let (p, q) = r.direction.indices();
        let rows: &[(usize, usize)] = if p == q { &COMPONENTS[..3] } else { &[(p, q)] };
        let scale = if of_the_tensor {
            largest
        } else {
            r.modulus(p, q).abs()
        };
        for &(i, j) in rows {
            let (got, want) = (linear.modulus(i, j, p, q), r.modulus(i, j));
            let name = format!("A{}{}{}{}", i + 1, j + 1, p + 1, q + 1);
            println!("{name}: linear {got:.6e} probe {want:.6e}");
            assert!(
                (got - want).abs() <= tolerance * scale,
                "{name}: linear {got:e} against the probe's {want:e} (scale {scale:e})"
            );
        }
    }
}

#[test]
fn a_sheared_frictional_packing_matches_its_probes_at_1e_9() {
    let mut state = sheared().clone();
    // the same equilibrium, with every contact far from its limit
    state.system.set_friction(50.0).unwrap();
    probes_agree(&state, 1e-3, 1e-4, false);
}

#[test]
fn a_frictionless_packing_matches_the_frictionless_kernels_probes() {
    let mut state = sheared().clone();
    state.system.set_friction(0.0).unwrap();
    // a frictionless packing relaxes slowly (it is near isostatic: the
    // iteration cap allows 1e-2 x 1e-9), and its shear moduli are a
    // hundredth of its bulk ones, so a probe's residual stress (~1e3 Pa
    // here) is judged against the tensor's scale
    probes_agree(&state, 1e-2, 1e-4, true);
}

/// Both branches from one factorization equal each computed alone, and
/// the sliding branch differs only through the contacts at the limit.
#[test]
fn branches_together_are_branches_alone() {
    let state = sheared();
    let net = state.system.network();
    let signs = [-1.0, 1.0, 1.0, 1.0, 1.0, 1.0];
    let both = linear_responses(&net, &[Branch::Elastic, Branch::Sliding], signs).unwrap();
    assert_eq!(
        both[0],
        linear_response(&net, Branch::Elastic, signs).unwrap()
    );
    assert_eq!(
        both[1],
        linear_response(&net, Branch::Sliding, signs).unwrap()
    );
    let at_limit = both[0].at_limit;
    println!("contacts at the limit: {at_limit}");
    if at_limit == 0 {
        assert_eq!(both[0].voigt, both[1].voigt);
    }
}
