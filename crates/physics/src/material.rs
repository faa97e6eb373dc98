//! Particle material (elastic constants, density) and the effective pair
//! constants of Hertz–Mindlin contact (SPEC section 3).

use super::error::check;
use serde::{Deserialize, Serialize};
use shearband_params::ParamError;
use std::f64::consts::PI;

/// An isotropic elastic solid. SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Material {
    /// Shear modulus G (Pa).
    pub shear_modulus: f64,
    /// Poisson ratio nu, in (-1, 0.5).
    pub poisson: f64,
    /// Density rho (kg/m^3). Equilibrium states do not depend on it.
    pub density: f64,
}

impl Material {
    /// Glass of the paper: G = 29 GPa, nu = 0.2, rho = 2500 kg/m^3.
    pub const GLASS: Material = Material {
        shear_modulus: 29e9,
        poisson: 0.2,
        density: 2500.0,
    };

    /// Each constant against its bound; keys relative to this table.
    pub fn validate(&self) -> Result<(), ParamError> {
        check(
            "shear_modulus",
            self.shear_modulus,
            self.shear_modulus > 0.0,
            "must be > 0 Pa",
        )?;
        check(
            "poisson",
            self.poisson,
            self.poisson > -1.0 && self.poisson < 0.5,
            "must lie in (-1, 0.5)",
        )?;
        check(
            "density",
            self.density,
            self.density > 0.0,
            "must be > 0 kg/m^3",
        )
    }

    /// Young's modulus E = 2 G (1 + nu).
    pub fn young(&self) -> f64 {
        2.0 * self.shear_modulus * (1.0 + self.poisson)
    }

    /// Rayleigh time t_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766) for radius R (s).
    pub fn rayleigh_time(&self, radius: f64) -> f64 {
        PI * radius * (self.density / self.shear_modulus).sqrt() / (0.1631 * self.poisson + 0.8766)
    }

    /// Mass of a sphere of radius R (kg).
    pub fn sphere_mass(&self, radius: f64) -> f64 {
        self.density * 4.0 / 3.0 * PI * radius.powi(3)
    }
}

/// Effective Young modulus of a pair: 1/E* = (1-nu_i^2)/E_i + (1-nu_j^2)/E_j.
pub fn effective_young(a: &Material, b: &Material) -> f64 {
    1.0 / ((1.0 - a.poisson.powi(2)) / a.young() + (1.0 - b.poisson.powi(2)) / b.young())
}

/// Effective shear modulus of a pair: 1/G* = (2-nu_i)/G_i + (2-nu_j)/G_j.
pub fn effective_shear(a: &Material, b: &Material) -> f64 {
    1.0 / ((2.0 - a.poisson) / a.shear_modulus + (2.0 - b.poisson) / b.shear_modulus)
}

/// Effective radius R* = Ri Rj / (Ri + Rj).
#[inline(always)]
pub fn effective_radius(ri: f64, rj: f64) -> f64 {
    ri * rj / (ri + rj)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn glass_constants() {
        let g = Material::GLASS;
        assert!((g.young() - 69.6e9).abs() < 1.0);
        // identical spheres: E* = E / (2 (1 - nu^2)), G* = G / (2 (2 - nu))
        assert!((effective_young(&g, &g) - 69.6e9 / (2.0 * 0.96)).abs() < 1.0);
        assert!((effective_shear(&g, &g) - 29e9 / 3.6).abs() < 1.0);
        // SPEC: about 1e-7 s, so 0.2 t_R ~ 2e-8 s at R = 0.1 mm
        let t = g.rayleigh_time(1e-4);
        assert!((t - 1.014e-7).abs() < 0.01e-7, "t_R = {t}");
    }

    #[test]
    fn bad_materials_are_named() {
        let mut m = Material::GLASS;
        m.poisson = 0.5;
        let e = m.validate().unwrap_err().to_string();
        assert!(e.contains("poisson") && e.contains("(-1, 0.5)"), "{e}");
        m.poisson = 0.2;
        m.shear_modulus = -1.0;
        assert!(
            m.validate()
                .unwrap_err()
                .to_string()
                .contains("shear_modulus")
        );
    }
}
