//! Cauchy stress of the packing, tension positive (SPEC section 4):
//! sigma = (1/V) sum_c f_c (x) l_c - (1/V) sum_p m v' (x) v', with f_c the force
//! on i from j and l_c = x_j - x_i, split into the parts of the normal and the
//! tangential contact forces.

use super::contact::tangential::select;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Pairs per stress partial sum: the chunk of [`super::par::sum_of_chunks`],
/// through which `System::stress` adds the pairs (each chunk summed in list
/// order from zero, the partials then in order).
pub const STRESS_CHUNK: usize = super::par::CHUNK;

/// Sums of the contact stress over some pairs, before dividing by the
/// volume (N m): F_n (x) l and F_t (x) l (the whole force in the first for a
/// frictionless system).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StressSums(pub Matrix3<f64>, pub Matrix3<f64>);

impl std::ops::Add for StressSums {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self(self.0 + o.0, self.1 + o.1)
    }
}

/// The stress terms of one touching pair with branch vector `l` and force
/// on i from j `force`: its normal and tangential parts, each times l.
#[inline(always)]
pub fn pair_stress(l: &Vector3<f64>, force: &Vector3<f64>, frictional: bool) -> StressSums {
    if !frictional {
        return StressSums(force * l.transpose(), Matrix3::zeros());
    }
    let n = l / l.norm();
    let fnorm = n * n.dot(force);
    let ft = force - fnorm;
    StressSums(fnorm * l.transpose(), ft * l.transpose())
}

/// What a pair with branch `l`, force `force` and overlap `delta` adds to
/// the stress sums: its
/// [`pair_stress`] if it touches (a NaN overlap counts as touching, so that
/// it shows in the stress), zeros if not.
#[inline(always)]
pub fn touching_stress(
    l: &Vector3<f64>,
    force: &Vector3<f64>,
    delta: f64,
    frictional: bool,
) -> StressSums {
    let s = pair_stress(l, force, frictional);
    let touching = delta > 0.0 || delta.is_nan();
    let keep = |m: &Matrix3<f64>| m.map(|x| select(touching, x, 0.0));
    StressSums(keep(&s.0), keep(&s.1))
}

/// The stress of a packing, by part.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Stress {
    /// Part of the normal contact forces (Pa).
    pub normal: Matrix3<f64>,
    /// Part of the tangential contact forces (Pa).
    pub tangential: Matrix3<f64>,
    /// Kinetic part -(1/V) sum m v v (Pa); negligible in relaxed states.
    pub kinetic: Matrix3<f64>,
}

impl Stress {
    /// Full Cauchy stress: contact plus kinetic (Pa).
    pub fn total(&self) -> Matrix3<f64> {
        self.normal + self.tangential + self.kinetic
    }

    /// Contact stress (normal + tangential) (Pa).
    pub fn contact(&self) -> Matrix3<f64> {
        self.normal + self.tangential
    }

    /// Mean pressure p = -tr(sigma)/3 (Pa), > 0 in compression.
    pub fn pressure(&self) -> f64 {
        pressure(&self.total())
    }

    /// Deviatoric stress q = (s22 + s33)/2 - s11 (Pa), > 0 in axial compression.
    pub fn q(&self) -> f64 {
        deviator(&self.total())
    }

    pub fn q_normal(&self) -> f64 {
        deviator(&self.normal)
    }

    pub fn q_tangential(&self) -> f64 {
        deviator(&self.tangential)
    }
}

pub fn pressure(s: &Matrix3<f64>) -> f64 {
    -s.trace() / 3.0
}

/// q = (sigma22 + sigma33)/2 - sigma11, axis 1 the compression axis.
pub fn deviator(s: &Matrix3<f64>) -> f64 {
    0.5 * (s[(1, 1)] + s[(2, 2)]) - s[(0, 0)]
}
