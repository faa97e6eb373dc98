//! Normal viscous damping for the dynamic verification cases:
//! F_d = -alpha sqrt(m* k_n) v_n, with k_n the Hertz stiffness (so F_d ~ delta^(1/4),
//! Tsuji's form). For Hertz contacts this gives a coefficient of restitution that
//! does not depend on the impact velocity; `alpha` is calibrated to the requested
//! restitution by solving the dimensionless impact equation
//! s'' = -s^(3/2) - alpha sqrt(3/2) s^(1/4) s', s(0) = 0, s'(0) = 1,
//! rather than by the linear-spring formula, which is off by several percent for Hertz.

use crate::error::{PhysicsError, check};
use serde::{Deserialize, Serialize};
use shearband_params::ParamError;

/// Damping coefficient alpha (dimensionless) of the normal dashpot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NormalDamping {
    pub alpha: f64,
}

impl NormalDamping {
    /// The dashpot that gives coefficient of restitution `e` in (0, 1].
    pub fn from_restitution(e: f64) -> Result<Self, PhysicsError> {
        check("restitution", e, e > 0.0 && e <= 1.0, "must lie in (0, 1]")?;
        if e == 1.0 {
            return Ok(Self { alpha: 0.0 });
        }
        let (mut lo, mut hi) = (0.0, 1.0);
        while restitution_of(hi) > e {
            hi *= 2.0;
            if hi > 1e4 {
                return Err(ParamError::new(
                    "restitution",
                    e,
                    "too small to calibrate; use e >= 1e-3",
                )
                .into());
            }
        }
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if restitution_of(mid) > e {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Ok(Self {
            alpha: 0.5 * (lo + hi),
        })
    }

    /// Damping force magnitude along the normal, positive when it pushes the
    /// pair apart: -alpha sqrt(m* k_n) v_n with v_n the normal approach rate
    /// (negative when approaching), from 1/m*.
    #[inline(always)]
    pub fn force(&self, inv_m_star: f64, k_n: f64, v_n: f64) -> f64 {
        -self.alpha * (k_n / inv_m_star).sqrt() * v_n
    }
}

/// Restitution of the dimensionless impact for damping `alpha` (RK4, h = 1e-3;
/// the dimensionless contact lasts about 3.2).
pub fn restitution_of(alpha: f64) -> f64 {
    let c = alpha * 1.5f64.sqrt();
    let acc = |s: f64, v: f64| {
        let s = s.max(0.0);
        -s * s.sqrt() - c * s.sqrt().sqrt() * v
    };
    let h = 1e-3;
    let (mut s, mut v) = (0.0f64, 1.0f64);
    for _ in 0..1_000_000 {
        let (k1s, k1v) = (v, acc(s, v));
        let (k2s, k2v) = (v + 0.5 * h * k1v, acc(s + 0.5 * h * k1s, v + 0.5 * h * k1v));
        let (k3s, k3v) = (v + 0.5 * h * k2v, acc(s + 0.5 * h * k2s, v + 0.5 * h * k2v));
        let (k4s, k4v) = (v + h * k3v, acc(s + h * k3s, v + h * k3v));
        let s_new = s + h / 6.0 * (k1s + 2.0 * k2s + 2.0 * k3s + k4s);
        let v_new = v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        if s_new <= 0.0 && v_new < 0.0 {
            // interpolate the velocity at s = 0
            let f = s / (s - s_new);
            return -(v + f * (v_new - v));
        }
        if v_new >= 0.0 && s_new <= 0.0 {
            return 0.0;
        }
        s = s_new;
        v = v_new;
    }
    0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undamped_restitution_is_one_and_calibration_inverts() {
        assert!((restitution_of(0.0) - 1.0).abs() < 1e-6);
        for e in [0.2, 0.5, 0.9] {
            let d = NormalDamping::from_restitution(e).unwrap();
            assert!((restitution_of(d.alpha) - e).abs() < 1e-9);
        }
        assert!(NormalDamping::from_restitution(0.0).is_err());
        assert!(NormalDamping::from_restitution(1.2).is_err());
    }
}
