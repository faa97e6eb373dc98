//! Cauchy stress of the packing, tension positive (SPEC section 4):
//! sigma = (1/V) sum_c f_c (x) l_c - (1/V) sum_p m v' (x) v', with f_c the force
//! on i from j and l_c = x_j - x_i, split into the parts of the normal and the
//! tangential contact forces.

use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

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
