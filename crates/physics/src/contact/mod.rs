//! Contact laws behind one interface (after LAMMPS GRANULAR: normal, damping and
//! tangential sub-models). A law is a pure per-pair function: the pair's
//! kinematics and its stored history in, the force and the new history out.
//!
//! Conventions: n is the unit vector from i to j; forces are those on i from j;
//! the contact point sits at the centre of the overlap, li = Ri - delta/2 from i
//! and lj = Rj - delta/2 from j (li + lj = |x_j - x_i|), which makes the
//! tangential update objective under rigid rotation and conserves angular momentum.

pub mod damping;
pub mod model;
pub mod normal;
pub mod tangential;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

pub use damping::NormalDamping;
pub(crate) use model::with_law;
pub use model::{ContactModel, DampingModel, Law, LawConstants, NormalModel};
pub use normal::{HertzNormal, hertz, hertz_energy};
pub use tangential::{TangentialStep, TangentialVariant, mindlin_step, mindlin_step_common};

/// Memory of one contact between steps.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ContactHistory {
    /// Tangential force on i from j (N), in the tangent plane of the last step.
    pub tangential: Vector3<f64>,
    /// Overlap at the last evaluation (m); 0 when not touching.
    pub delta: f64,
}

/// Geometry and relative motion of a touching pair.
#[derive(Debug, Clone, Copy)]
pub struct PairKinematics {
    pub normal: Vector3<f64>,
    pub delta: f64,
    pub r_star: f64,
    /// 1/m* = 1/m_i + 1/m_j (1/kg).
    pub inv_m_star: f64,
    /// Lever arms from each centre to the contact point (m).
    pub arm_i: f64,
    pub arm_j: f64,
    /// v_j - v_i (m/s).
    pub dv: Vector3<f64>,
    pub wi: Vector3<f64>,
    pub wj: Vector3<f64>,
}

/// Force of one contact on particle i.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactForce {
    /// Normal force magnitude (N), positive repulsive; the force on i is -F n.
    pub normal: f64,
    /// Tangential force on i (N).
    pub tangential: Vector3<f64>,
    pub sliding: bool,
    pub history: ContactHistory,
}

/// One contact law. `FRICTIONAL = false` tells the engine it may skip
/// tangential history, torques and rotational integration altogether.
pub trait ContactLaw: Sync + Send {
    const FRICTIONAL: bool;
    /// [`Self::FRICTIONAL`], for a law held by value.
    fn frictional(&self) -> bool {
        Self::FRICTIONAL
    }
    fn contact(&self, k: &PairKinematics, history: &ContactHistory, dt: f64) -> ContactForce;
    /// The common case of [`Self::contact`], for the vectorized pair kernel:
    /// the same answer when the flag is true; when it is false the caller
    /// must call [`Self::contact`]. A law whose every case is cheap keeps
    /// this default.
    #[inline(always)]
    fn contact_common(
        &self,
        k: &PairKinematics,
        history: &ContactHistory,
        dt: f64,
    ) -> (ContactForce, bool) {
        (self.contact(k, history, dt), true)
    }
    /// The law as [`HertzMindlin`], for the pair kernel's copy of its
    /// common case in vector lanes (where the compiler does not vectorize
    /// the per-pair code); None for any other law.
    fn as_hertz_mindlin(&self) -> Option<&HertzMindlin> {
        None
    }
    /// Whether the law reads the pair's mass (`PairKinematics::inv_m_star`):
    /// only a dashpot does, so an undamped law's kernel does not load masses.
    fn uses_mass(&self) -> bool;
    /// Tangential stiffness at overlap `delta` for an imposed affine slip
    /// (N/m). Pure, and called for pairs apart too (delta <= 0 or NaN: the
    /// affine-slip pass computes every lane and keeps only the touching ones),
    /// so it must not panic there.
    fn tangential_stiffness(&self, r_star: f64, delta: f64) -> f64;
    /// Normal tangent stiffness dF_n/d delta at overlap `delta` > 0 (N/m).
    fn normal_stiffness(&self, r_star: f64, delta: f64) -> f64;
    /// Elastic normal force at overlap `delta` > 0 (N), the dashpot's part
    /// left out (a relaxed state is at rest).
    fn elastic_normal_force(&self, r_star: f64, delta: f64) -> f64;
    /// Elastic energy a touching contact stores (J): the normal law's and
    /// the tangential spring's.
    fn energy(&self, r_star: f64, h: &ContactHistory) -> f64;
    /// Coulomb limit of the tangential force at overlap `delta` (N); 0 for a
    /// frictionless law.
    fn coulomb_limit(&self, r_star: f64, delta: f64) -> f64;
    /// Whether a touching contact with this history slides: its tangential
    /// force at the Coulomb limit (to rounding: truncation leaves it there).
    /// Never for a frictionless law.
    fn sliding(&self, r_star: f64, h: &ContactHistory) -> bool {
        Self::FRICTIONAL
            && h.delta > 0.0
            && h.tangential.norm() >= self.coulomb_limit(r_star, h.delta) * (1.0 - 1e-9)
    }
}

/// Hertz normal law and optional normal dashpot, no friction.
#[derive(Debug, Clone, Copy)]
pub struct Frictionless {
    pub e_star: f64,
    pub damping: Option<NormalDamping>,
}

impl ContactLaw for Frictionless {
    const FRICTIONAL: bool = false;

    #[inline(always)]
    fn contact(&self, k: &PairKinematics, _h: &ContactHistory, _dt: f64) -> ContactForce {
        let hz = hertz(self.e_star, k.r_star, k.delta);
        let damp = match self.damping {
            Some(d) => d.force(k.inv_m_star, hz.stiffness, k.dv.dot(&k.normal)),
            None => 0.0,
        };
        ContactForce {
            normal: hz.force + damp,
            tangential: Vector3::zeros(),
            sliding: false,
            history: ContactHistory {
                tangential: Vector3::zeros(),
                delta: k.delta,
            },
        }
    }

    fn uses_mass(&self) -> bool {
        self.damping.is_some()
    }

    fn tangential_stiffness(&self, _r_star: f64, _delta: f64) -> f64 {
        0.0
    }

    fn normal_stiffness(&self, r_star: f64, delta: f64) -> f64 {
        model::hertz_normal_stiffness(self.e_star, r_star, delta)
    }

    fn elastic_normal_force(&self, r_star: f64, delta: f64) -> f64 {
        hertz(self.e_star, r_star, delta).force
    }

    fn energy(&self, r_star: f64, h: &ContactHistory) -> f64 {
        hertz_energy(self.e_star, r_star, h.delta)
    }

    fn coulomb_limit(&self, _r_star: f64, _delta: f64) -> f64 {
        0.0
    }
}

/// Hertz normal law, optional dashpot, Mindlin tangential spring with Coulomb
/// sliding at `friction` x the elastic normal force.
#[derive(Debug, Clone, Copy)]
pub struct HertzMindlin {
    pub e_star: f64,
    pub g_star: f64,
    pub friction: f64,
    pub damping: Option<NormalDamping>,
    pub variant: TangentialVariant,
}

impl HertzMindlin {
    /// The law; with `EXACT = false` its common case (see
    /// [`mindlin_step_common`]), the flag saying whether that was the answer.
    #[inline(always)]
    fn contact_with<const EXACT: bool>(
        &self,
        k: &PairKinematics,
        h: &ContactHistory,
        dt: f64,
    ) -> (ContactForce, bool) {
        let n = k.normal;
        let hz = hertz(self.e_star, k.r_star, k.delta);
        let damp = match self.damping {
            Some(d) => d.force(k.inv_m_star, hz.stiffness, k.dv.dot(&n)),
            None => 0.0,
        };
        // velocity of j's material point relative to i's at the contact point
        let vc = k.dv - (k.wi * k.arm_i + k.wj * k.arm_j).cross(&n);
        let vt = vc - n * n.dot(&vc);
        let step = TangentialStep {
            force_old: h.tangential,
            delta_old: h.delta,
            delta: k.delta,
            normal: n,
            twist: 0.5 * (k.wi + k.wj).dot(&n) * dt,
            slip: vt * dt,
            stiffness: 8.0 * self.g_star * hz.contact_radius,
            limit: self.friction * hz.force,
            variant: self.variant,
        };
        let (t, exact) = if EXACT {
            (mindlin_step(&step), true)
        } else {
            mindlin_step_common(&step)
        };
        let force = ContactForce {
            normal: hz.force + damp,
            tangential: t.force,
            sliding: t.sliding,
            history: ContactHistory {
                tangential: t.force,
                delta: k.delta,
            },
        };
        (force, exact)
    }
}

impl ContactLaw for HertzMindlin {
    const FRICTIONAL: bool = true;

    #[inline(always)]
    fn contact(&self, k: &PairKinematics, h: &ContactHistory, dt: f64) -> ContactForce {
        self.contact_with::<true>(k, h, dt).0
    }

    #[inline(always)]
    fn contact_common(
        &self,
        k: &PairKinematics,
        h: &ContactHistory,
        dt: f64,
    ) -> (ContactForce, bool) {
        self.contact_with::<false>(k, h, dt)
    }

    fn as_hertz_mindlin(&self) -> Option<&HertzMindlin> {
        Some(self)
    }

    fn uses_mass(&self) -> bool {
        self.damping.is_some()
    }

    fn tangential_stiffness(&self, r_star: f64, delta: f64) -> f64 {
        8.0 * self.g_star * (r_star * delta).sqrt()
    }

    fn normal_stiffness(&self, r_star: f64, delta: f64) -> f64 {
        model::hertz_normal_stiffness(self.e_star, r_star, delta)
    }

    fn elastic_normal_force(&self, r_star: f64, delta: f64) -> f64 {
        hertz(self.e_star, r_star, delta).force
    }

    fn energy(&self, r_star: f64, h: &ContactHistory) -> f64 {
        hertz_energy(self.e_star, r_star, h.delta)
            + model::spring_energy(h, self.tangential_stiffness(r_star, h.delta))
    }

    /// mu times the elastic normal force (the dashpot's part does not count).
    fn coulomb_limit(&self, r_star: f64, delta: f64) -> f64 {
        self.friction * hertz(self.e_star, r_star, delta).force
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const E_STAR: f64 = 4e10;
    const G_STAR: f64 = 1.6e10;
    const R_STAR: f64 = 5e-5;

    fn laws() -> (Frictionless, HertzMindlin) {
        let frictionless = Frictionless {
            e_star: E_STAR,
            damping: None,
        };
        let frictional = HertzMindlin {
            e_star: E_STAR,
            g_star: G_STAR,
            friction: 0.5,
            damping: None,
            variant: TangentialVariant::Rescale,
        };
        (frictionless, frictional)
    }

    /// What each law answers besides its force, against Hertz and Mindlin
    /// by hand: k_n = 2 E* a, k_t = 8 G* a, U = (8/15) E* sqrt(R*) delta^(5/2)
    /// + |F_t|^2 / (2 k_t), the Coulomb limit mu F_n, and sliding there.
    #[test]
    fn each_law_answers_for_its_stiffness_energy_and_coulomb_limit() {
        let (frictionless, frictional) = laws();
        let delta = 1e-7;
        let a = (R_STAR * delta).sqrt();
        let f_n = 4.0 / 3.0 * E_STAR * a * delta;
        for k_n in [
            frictionless.normal_stiffness(R_STAR, delta),
            frictional.normal_stiffness(R_STAR, delta),
        ] {
            assert!((k_n / (2.0 * E_STAR * a) - 1.0).abs() < 1e-14);
        }
        let k_t = frictional.tangential_stiffness(R_STAR, delta);
        assert!((k_t / (8.0 * G_STAR * a) - 1.0).abs() < 1e-14);
        assert_eq!(frictionless.tangential_stiffness(R_STAR, delta), 0.0);

        let limit = frictional.coulomb_limit(R_STAR, delta);
        assert!((limit / (0.5 * f_n) - 1.0).abs() < 1e-14);
        assert_eq!(frictionless.coulomb_limit(R_STAR, delta), 0.0);

        let u_n = 8.0 / 15.0 * E_STAR * R_STAR.sqrt() * delta.powf(2.5);
        let t = Vector3::new(0.3 * limit, 0.0, 0.0);
        let held = ContactHistory {
            tangential: t,
            delta,
        };
        let e = frictional.energy(R_STAR, &held);
        assert!((e / (u_n + t.norm_squared() / (2.0 * k_t)) - 1.0).abs() < 1e-12);
        let bare = ContactHistory {
            tangential: Vector3::zeros(),
            delta,
        };
        assert!((frictionless.energy(R_STAR, &bare) / u_n - 1.0).abs() < 1e-12);

        assert!(!frictional.sliding(R_STAR, &held));
        let at_limit = ContactHistory {
            tangential: Vector3::new(0.0, limit, 0.0),
            delta,
        };
        assert!(frictional.sliding(R_STAR, &at_limit));
        assert!(!frictionless.sliding(R_STAR, &at_limit));
        let apart = ContactHistory {
            delta: 0.0,
            ..at_limit
        };
        assert!(!frictional.sliding(R_STAR, &apart));
    }

    /// The energy a law stores is the work of its normal force: dU/d delta = F_n.
    #[test]
    fn stored_energy_is_the_work_of_the_normal_force() {
        let (frictionless, frictional) = laws();
        let (delta, eps) = (2e-7, 1e-13);
        let at = |d: f64| ContactHistory {
            tangential: Vector3::zeros(),
            delta: d,
        };
        let f_n = hertz(E_STAR, R_STAR, delta).force;
        for energy in [&|d: f64| frictionless.energy(R_STAR, &at(d)), &|d: f64| {
            frictional.energy(R_STAR, &at(d))
        }] as [&dyn Fn(f64) -> f64; 2]
        {
            let de = (energy(delta + eps) - energy(delta - eps)) / (2.0 * eps);
            assert!((de / f_n - 1.0).abs() < 1e-5, "{de} against {f_n}");
        }
    }
}
