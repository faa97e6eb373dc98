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

impl Particles {
    /// Check particles read from a checkpoint: one entry per particle in
    /// every array, at least one particle and few enough for the kernels'
    /// 32-bit gather offsets (3 doubles per particle), finite positions,
    /// velocities, spins, forces and torques, and finite positive radii,
    /// inverse masses and inverse inertias.
    pub fn validate(&self) -> Result<(), String> {
        use super::neighbor::first_non_finite;
        let n = self.len();
        if n == 0 {
            return Err("no particles".into());
        }
        if n > (i32::MAX as usize - 2) / 3 {
            return Err(format!("{n} particles: too many for 32-bit gather offsets"));
        }
        let vectors = [
            ("velocity", &self.velocity),
            ("spin", &self.spin),
            ("force", &self.force),
            ("torque", &self.torque),
        ];
        let scalars = [
            ("radius", &self.radius),
            ("inv_mass", &self.inv_mass),
            ("inv_inertia", &self.inv_inertia),
        ];
        for (name, len) in vectors
            .iter()
            .map(|(name, v)| (*name, v.len()))
            .chain(scalars.iter().map(|(name, v)| (*name, v.len())))
        {
            if len != n {
                return Err(format!("{name} has {len} entries for {n} positions"));
            }
        }
        first_non_finite("position", self.position.iter().flat_map(|v| v.iter()))?;
        for (name, v) in vectors {
            first_non_finite(name, v.iter().flat_map(|v| v.iter()))?;
        }
        for (name, v) in scalars {
            if let Some((k, x)) = v
                .iter()
                .enumerate()
                .find(|(_, x)| !(x.is_finite() && **x > 0.0))
            {
                return Err(format!("{name}[{k}] = {x} is not a finite positive number"));
            }
        }
        Ok(())
    }
}
