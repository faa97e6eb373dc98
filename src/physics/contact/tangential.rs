//! Mindlin tangential spring with Coulomb sliding, incremental (force-based):
//! k_t = 8 G* a; each step the stored force is carried into the current tangent
//! plane (projection plus the twist about n, magnitude kept), rescaled by
//! k_t(new)/k_t(old) when the overlap decreases (so unloading creates no
//! energy), incremented by k_t v_t dt, and truncated to mu F_n.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Which incremental Mindlin variant to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TangentialVariant {
    /// Scale F_t by k_t(new)/k_t(old) on unloading (default; energy-consistent).
    #[default]
    Rescale,
    /// Keep F_t on unloading (can create energy in load/unload cycles).
    Plain,
}

/// One step of the tangential spring, pure: old force in, new force out.
#[derive(Debug, Clone, Copy)]
pub struct TangentialStep {
    /// Stored tangential force on i from j at the previous step (N).
    pub force_old: Vector3<f64>,
    /// Overlap at the previous step (m); 0 for a new contact.
    pub delta_old: f64,
    /// Overlap now (m).
    pub delta: f64,
    /// Unit normal from i to j now.
    pub normal: Vector3<f64>,
    /// Rotation angle of the contact frame about n during this step (rad).
    pub twist: f64,
    /// Displacement of j relative to i at the contact point this step,
    /// tangential part (m): v_t dt plus any imposed affine part.
    pub slip: Vector3<f64>,
    /// Tangential stiffness now, 8 G* a (N/m).
    pub stiffness: f64,
    /// Coulomb limit mu F_n (N).
    pub limit: f64,
    pub variant: TangentialVariant,
}

/// Result of a tangential step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TangentialForce {
    pub force: Vector3<f64>,
    pub sliding: bool,
}

/// Carry a stored tangential force into the tangent plane of `n`, keeping its
/// magnitude, and turn it by `twist` about n (first order; the magnitude is restored).
#[inline(always)]
pub fn rotate_into_plane(f: &Vector3<f64>, n: &Vector3<f64>, twist: f64) -> Vector3<f64> {
    let mag2 = f.norm_squared();
    if mag2 == 0.0 {
        return *f;
    }
    let mut p = f - n * n.dot(f);
    p += n.cross(&p) * twist;
    let p2 = p.norm_squared();
    if p2 <= 0.0 {
        return p;
    }
    // sqrt(mag2/p2); per step the ratio is 1 to a few 1e-12, where the
    // series 1 + x/2 - x^2/8 is exact in double precision and saves the sqrt
    let x = mag2 / p2 - 1.0;
    let scale = if x.abs() < 1e-6 {
        1.0 + 0.5 * x - 0.125 * x * x
    } else {
        (1.0 + x).sqrt()
    };
    p * scale
}

#[inline(always)]
pub fn mindlin_step(s: &TangentialStep) -> TangentialForce {
    let mut f = rotate_into_plane(&s.force_old, &s.normal, s.twist);
    if s.variant == TangentialVariant::Rescale && s.delta < s.delta_old {
        // k_t ~ a ~ sqrt(delta)
        f *= (s.delta / s.delta_old).sqrt();
    }
    f += s.slip * s.stiffness;
    let mag2 = f.norm_squared();
    if mag2 > s.limit * s.limit {
        let mag = mag2.sqrt();
        TangentialForce {
            force: if mag > 0.0 { f * (s.limit / mag) } else { f },
            sliding: true,
        }
    } else {
        TangentialForce {
            force: f,
            sliding: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(f: Vector3<f64>, slip: Vector3<f64>, limit: f64) -> TangentialForce {
        mindlin_step(&TangentialStep {
            force_old: f,
            delta_old: 1e-7,
            delta: 1e-7,
            normal: Vector3::z(),
            twist: 0.0,
            slip,
            stiffness: 1e5,
            limit,
            variant: TangentialVariant::Rescale,
        })
    }

    #[test]
    fn elastic_then_coulomb() {
        let r = step(Vector3::zeros(), Vector3::new(1e-8, 0.0, 0.0), 1.0);
        assert_eq!(r.force, Vector3::new(1e-3, 0.0, 0.0));
        assert!(!r.sliding);
        let r = step(
            Vector3::new(0.9, 0.0, 0.0),
            Vector3::new(0.0, 1e-5, 0.0),
            1.0,
        );
        assert!(r.sliding && (r.force.norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rotation_keeps_magnitude_and_leaves_plane() {
        let n = Vector3::new(0.0, 0.6, 0.8);
        let f = Vector3::new(3.0, 4.0, 0.0);
        let g = rotate_into_plane(&f, &n, 0.01);
        assert!((g.norm() - 5.0).abs() < 1e-12);
        assert!(g.dot(&n).abs() < 1e-12);
    }

    #[test]
    fn rescale_on_unloading_only() {
        let base = TangentialStep {
            force_old: Vector3::new(1.0, 0.0, 0.0),
            delta_old: 4e-8,
            delta: 1e-8,
            normal: Vector3::z(),
            twist: 0.0,
            slip: Vector3::zeros(),
            stiffness: 1.0,
            limit: 10.0,
            variant: TangentialVariant::Rescale,
        };
        assert!((mindlin_step(&base).force.x - 0.5).abs() < 1e-15);
        let plain = TangentialStep {
            variant: TangentialVariant::Plain,
            ..base
        };
        assert_eq!(mindlin_step(&plain).force.x, 1.0);
        let loading = TangentialStep {
            delta: 9e-8,
            ..base
        };
        assert_eq!(mindlin_step(&loading).force.x, 1.0);
    }
}
