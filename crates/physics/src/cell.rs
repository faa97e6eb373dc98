//! Periodic deformable cell (after YADE's `Cell`): a general 3x3 matrix H whose
//! columns are the cell vectors. Particles live in scaled coordinates s with
//! x = H s, so changing H moves every particle affinely.

use super::error::PhysicsError;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    h: Matrix3<f64>,
    h_inv: Matrix3<f64>,
}

impl Cell {
    /// A cell from its matrix; fails if H is (numerically) singular.
    pub fn new(h: Matrix3<f64>) -> Result<Self, PhysicsError> {
        let scale = h.column_iter().map(|c| c.norm()).fold(0.0, f64::max);
        let det = h.determinant();
        if !det.is_finite()
            || !scale.is_finite()
            || scale <= 0.0
            || det.abs() <= 1e-9 * scale.powi(3)
        {
            return Err(PhysicsError::SingularCell { det, scale });
        }
        let h_inv = h
            .try_inverse()
            .ok_or(PhysicsError::SingularCell { det, scale })?;
        Ok(Self { h, h_inv })
    }

    /// A cube of side `length` (m).
    pub fn cubic(length: f64) -> Result<Self, PhysicsError> {
        Self::new(Matrix3::identity() * length)
    }

    pub fn matrix(&self) -> &Matrix3<f64> {
        &self.h
    }

    pub fn inverse(&self) -> &Matrix3<f64> {
        &self.h_inv
    }

    /// Volume V = |det H| (m^3).
    pub fn volume(&self) -> f64 {
        self.h.determinant().abs()
    }

    /// Lengths of the three cell vectors (m).
    pub fn lengths(&self) -> Vector3<f64> {
        Vector3::new(
            self.h.column(0).norm(),
            self.h.column(1).norm(),
            self.h.column(2).norm(),
        )
    }

    /// Distance between opposite faces along each face normal: the width the
    /// cell offers to a neighbour search, 1 / |row k of H^-1|.
    pub fn perpendicular_widths(&self) -> Vector3<f64> {
        Vector3::from_fn(|k, _| 1.0 / self.h_inv.row(k).norm())
    }

    pub fn to_real(&self, s: &Vector3<f64>) -> Vector3<f64> {
        self.h * s
    }

    pub fn to_scaled(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.h_inv * x
    }

    /// Minimum-image branch vector from scaled position `si` to `sj`, in metres.
    /// Valid while |sj - si| < 1.5 per component (positions are wrapped into
    /// [0,1) at each neighbour-list rebuild and drift little in between).
    #[inline(always)]
    pub fn branch(&self, si: &Vector3<f64>, sj: &Vector3<f64>) -> Vector3<f64> {
        self.h * min_image(sj - si)
    }

    /// Affine strain increment: H <- (I + dEps) H.
    pub fn apply_strain(&mut self, deps: &Matrix3<f64>) -> Result<(), PhysicsError> {
        *self = Cell::new((Matrix3::identity() + deps) * self.h)?;
        Ok(())
    }
}

/// Shift each scaled component into [-0.5, 0.5] (one image shift suffices for
/// |d| < 1.5). A branch instead of `round()`, which is a libm call on baseline x86-64.
#[inline(always)]
pub fn min_image(mut d: Vector3<f64>) -> Vector3<f64> {
    for k in 0..3 {
        if d[k] > 0.5 {
            d[k] -= 1.0;
        } else if d[k] < -0.5 {
            d[k] += 1.0;
        }
    }
    d
}

/// Wrap a scaled position into [0, 1).
#[inline]
pub fn wrap(mut s: Vector3<f64>) -> Vector3<f64> {
    for k in 0..3 {
        s[k] -= s[k].floor();
        if s[k] >= 1.0 {
            s[k] = 0.0;
        }
    }
    s
}

impl Cell {
    /// Check a cell read from a checkpoint: H finite and invertible (as
    /// [`Cell::new`] requires) and the stored inverse its inverse.
    pub fn validate(&self) -> Result<(), String> {
        let fresh = Cell::new(self.h).map_err(|e| format!("cell matrix: {e}"))?;
        if !self.h_inv.iter().all(|x| x.is_finite()) {
            return Err("cell inverse is not finite".into());
        }
        let scale = fresh.h_inv.norm();
        if (self.h_inv - fresh.h_inv).norm() > 1e-9 * scale {
            return Err("the stored cell inverse is not the inverse of the cell matrix".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn singular_cell_is_rejected() {
        let h = Matrix3::new(1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 0.0, 0.0, 1.0);
        assert!(matches!(
            Cell::new(h),
            Err(PhysicsError::SingularCell { .. })
        ));
        assert!(Cell::cubic(0.0).is_err());
        assert!(Cell::cubic(f64::NAN).is_err());
    }

    #[test]
    fn strain_moves_points_affinely_and_widths_follow_shear() {
        let mut c = Cell::cubic(2.0).unwrap();
        let s = Vector3::new(0.25, 0.5, 0.75);
        let x0 = c.to_real(&s);
        let mut deps = Matrix3::zeros();
        deps[(0, 1)] = 0.1;
        deps[(1, 0)] = 0.1;
        c.apply_strain(&deps).unwrap();
        let x1 = c.to_real(&s);
        assert!((x1 - (Matrix3::identity() + deps) * x0).norm() < 1e-14);
        // A sheared cube is thinner between the faces it tilts.
        let w = c.perpendicular_widths();
        assert!(w[0] < 2.0 * 1.1 && w[2] == 2.0);
        assert!((c.to_scaled(&x1) - s).norm() < 1e-14);
    }

    #[test]
    fn min_image_picks_the_nearest_copy() {
        let c = Cell::cubic(1.0).unwrap();
        let a = Vector3::new(0.05, 0.5, 0.95);
        let b = Vector3::new(0.95, 0.5, 0.05);
        let l = c.branch(&a, &b);
        assert!((l - Vector3::new(-0.1, 0.0, 0.1)).norm() < 1e-12);
        assert_eq!(
            wrap(Vector3::new(-0.25, 1.25, 0.5)),
            Vector3::new(0.75, 0.25, 0.5)
        );
    }
}
