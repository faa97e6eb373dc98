//! Hertz normal law: F_n = (4/3) E* sqrt(R*) delta^(3/2), k_n = dF_n/d delta = 2 E* a,
//! with contact radius a = sqrt(R* delta). Pure functions, SI units.

/// Normal elastic response of one contact.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HertzNormal {
    /// Elastic normal force F_n (N), repulsive positive.
    pub force: f64,
    /// Tangent stiffness k_n = 2 E* a (N/m).
    pub stiffness: f64,
    /// Contact radius a = sqrt(R* delta) (m).
    pub contact_radius: f64,
}

/// Hertz force for overlap `delta` > 0 (m) between bodies of effective modulus
/// `e_star` (Pa) and effective radius `r_star` (m).
#[inline(always)]
pub fn hertz(e_star: f64, r_star: f64, delta: f64) -> HertzNormal {
    let a = (r_star * delta).sqrt();
    HertzNormal {
        // sqrt(R*) delta^(3/2) = a delta
        force: 4.0 / 3.0 * e_star * a * delta,
        stiffness: 2.0 * e_star * a,
        contact_radius: a,
    }
}

/// Elastic energy stored in a Hertz contact, U = (8/15) E* sqrt(R*) delta^(5/2) (J).
pub fn hertz_energy(e_star: f64, r_star: f64, delta: f64) -> f64 {
    8.0 / 15.0 * e_star * r_star.sqrt() * delta.powf(2.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn golden_values_and_stiffness_is_the_derivative() {
        // E* = 40 GPa, R* = 5e-5 m, delta = 1e-7 m:
        // a = sqrt(5e-12) = 2.2360680e-6 m, F = 4/3 * 4e10 * a * 1e-7 = 1.1925696e-2 N
        let h = hertz(4e10, 5e-5, 1e-7);
        assert!((h.contact_radius - 2.236_068e-6).abs() < 1e-12);
        assert!((h.force - 1.192_569_6e-2).abs() < 1e-8, "{}", h.force);
        assert!((h.stiffness - 2.0 * 4e10 * h.contact_radius).abs() < 1e-6);
        let eps = 1e-12;
        let num = (hertz(4e10, 5e-5, 1e-7 + eps).force - hertz(4e10, 5e-5, 1e-7 - eps).force)
            / (2.0 * eps);
        assert!((num / h.stiffness - 1.0).abs() < 1e-5);
        // energy derivative is the force
        let de = (hertz_energy(4e10, 5e-5, 1e-7 + eps) - hertz_energy(4e10, 5e-5, 1e-7 - eps))
            / (2.0 * eps);
        assert!((de / h.force - 1.0).abs() < 1e-5);
    }
}
