//! Particles in structure-of-arrays form. Positions are scaled coordinates in
//! the cell (x = H s); velocities are fluctuations about the affine field.

use super::error::{PhysicsError, check};
use super::material::Material;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Particles {
    /// Scaled positions s (dimensionless).
    pub position: Vec<Vector3<f64>>,
    /// Translational velocity (m/s).
    pub velocity: Vec<Vector3<f64>>,
    /// Angular velocity (rad/s).
    pub spin: Vec<Vector3<f64>>,
    /// Net force (N) and torque (N m) of the last evaluation.
    pub force: Vec<Vector3<f64>>,
    pub torque: Vec<Vector3<f64>>,
    /// Radius (m), inverse mass (1/kg), inverse moment of inertia 1/((2/5) m R^2).
    pub radius: Vec<f64>,
    pub inv_mass: Vec<f64>,
    pub inv_inertia: Vec<f64>,
}

impl Particles {
    /// Spheres at rest at scaled positions `position` with radii `radius`.
    pub fn new(
        position: Vec<Vector3<f64>>,
        radius: Vec<f64>,
        material: &Material,
    ) -> Result<Self, PhysicsError> {
        assert_eq!(position.len(), radius.len(), "one radius per particle");
        for (i, (&r, s)) in radius.iter().zip(&position).enumerate() {
            check("radius", r, r > 0.0, "must be > 0 m")?;
            if !(s.x.is_finite() && s.y.is_finite() && s.z.is_finite()) {
                return Err(PhysicsError::NonFinite {
                    quantity: "position",
                    particle: i,
                    step: 0,
                });
            }
        }
        let n = position.len();
        let mass: Vec<f64> = radius.iter().map(|&r| material.sphere_mass(r)).collect();
        Ok(Self {
            position,
            velocity: vec![Vector3::zeros(); n],
            spin: vec![Vector3::zeros(); n],
            force: vec![Vector3::zeros(); n],
            torque: vec![Vector3::zeros(); n],
            inv_inertia: mass
                .iter()
                .zip(&radius)
                .map(|(&m, &r)| 1.0 / (0.4 * m * r * r))
                .collect(),
            inv_mass: mass.iter().map(|&m| 1.0 / m).collect(),
            radius,
        })
    }

    pub fn len(&self) -> usize {
        self.position.len()
    }

    pub fn is_empty(&self) -> bool {
        self.position.is_empty()
    }

    pub fn mass(&self, i: usize) -> f64 {
        1.0 / self.inv_mass[i]
    }

    /// Total volume of the spheres (m^3).
    pub fn solid_volume(&self) -> f64 {
        self.radius
            .iter()
            .map(|r| 4.0 / 3.0 * std::f64::consts::PI * r.powi(3))
            .sum()
    }
}
