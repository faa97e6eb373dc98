//! Per-particle incremental strain between two configurations of the same
//! packing (Falk and Langer, Phys. Rev. E 57, 7192, 1998): the local affine
//! deformation F that best maps each particle's neighbourhood from the first
//! configuration onto the second, its Green-Lagrange strain, and the
//! non-affine residual D2min.
//!
//! For particle i with neighbours j (centres closer than the cutoff in the
//! first configuration), with branch vectors d_ij = x_j - x_i before (d) and
//! after (d'), F minimizes sum_j |d'_ij - F d_ij|^2:
//!
//!   F = X Y^-1,  X = sum_j d'_ij d_ij^T,  Y = sum_j d_ij d_ij^T,
//!   E = (F^T F - I) / 2 (Green-Lagrange: unchanged by a rigid rotation),
//!   shear = sqrt(tr(E_dev^2) / 2) (the von Mises shear invariant),
//!   volumetric = tr E,
//!   D2min = min_F sum_j |d'_ij - F d_ij|^2 / (number of neighbours) (m^2).
//!
//! Periodic images: the pair's image is the minimum image in the first
//! cell, and the same image (the same integer shift of scaled coordinates)
//! is taken in the second cell, so a branch vector follows the cell's
//! deformation. A particle that the engine wrapped back into the cell
//! between the two (its scaled coordinate jumped by one) is unwrapped first:
//! its scaled displacement is taken modulo one, to within half a cell.

use crate::cell::{Cell, min_image, wrap};
use crate::error::PhysicsError;
use crate::neighbor::NeighborList;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use shearband_params::require;

/// One configuration: a cell and every particle's scaled position (x = H s).
#[derive(Debug, Clone, Copy)]
pub struct Configuration<'a> {
    pub cell: &'a Cell,
    pub scaled: &'a [Vector3<f64>],
}

/// The local strain of one particle between two configurations.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LocalStrain {
    /// sqrt(tr(E_dev^2) / 2), dimensionless.
    pub shear: f64,
    /// tr E, dimensionless (> 0 dilates).
    pub volumetric: f64,
    /// Mean squared non-affine residual per neighbour (m^2).
    pub d2min: f64,
    /// Neighbours within the cutoff; 0 where they span no volume (fewer
    /// than three non-coplanar), and then every value above is 0.
    pub neighbours: u32,
}

impl LocalStrain {
    const UNDEFINED: LocalStrain = LocalStrain {
        shear: 0.0,
        volumetric: 0.0,
        d2min: 0.0,
        neighbours: 0,
    };
}

/// The local strain of every particle from `before` to `after`, with
/// neighbours closer than `cutoff` (m) in `before`. The cutoff must be less
/// than half the cell's narrowest width (one image per pair).
pub fn local_strains(
    before: Configuration,
    after: Configuration,
    cutoff: f64,
) -> Result<Vec<LocalStrain>, PhysicsError> {
    let n = before.scaled.len();
    require(
        after.scaled.len() == n,
        "particles",
        after.scaled.len(),
        format!("the second configuration must hold the first's {n}"),
    )?;
    require(
        cutoff.is_finite() && cutoff > 0.0,
        "cutoff",
        cutoff,
        "must be finite and > 0 (m)",
    )?;
    // the engine's cell list finds the pairs: with zero radii, its skin is
    // the cutoff distance itself
    let wrapped: Vec<Vector3<f64>> = before.scaled.iter().map(|s| wrap(*s)).collect();
    let pairs = NeighborList::build(before.cell, &wrapped, &vec![0.0; n], cutoff)?;
    // each particle's scaled displacement, to within half a cell
    let shift: Vec<Vector3<f64>> = (0..n)
        .map(|i| min_image(after.scaled[i] - before.scaled[i]))
        .collect();
    let (h0, h1) = (before.cell.matrix(), after.cell.matrix());
    let mut neighbours: Vec<Vec<u32>> = vec![Vec::new(); n];
    for (&i, &j) in pairs.pair_i.iter().zip(&pairs.pair_j) {
        neighbours[i as usize].push(j);
        neighbours[j as usize].push(i);
    }
    Ok((0..n)
        .into_par_iter()
        .map(|i| {
            let branches = neighbours[i].iter().map(|&j| {
                let j = j as usize;
                let ds = min_image(before.scaled[j] - before.scaled[i]);
                let d0 = h0 * ds;
                let d1 = h1 * (ds + shift[j] - shift[i]);
                (d0, d1)
            });
            best_fit(branches)
        })
        .collect())
}

/// Falk and Langer's fit over one neighbourhood's (before, after) branch
/// vectors.
fn best_fit(branches: impl Iterator<Item = (Vector3<f64>, Vector3<f64>)> + Clone) -> LocalStrain {
    let mut x = Matrix3::zeros();
    let mut y = Matrix3::zeros();
    let mut count = 0u32;
    let mut scale = 0.0f64;
    for (d0, d1) in branches.clone() {
        x += d1 * d0.transpose();
        y += d0 * d0.transpose();
        scale = scale.max(d0.norm_squared());
        count += 1;
    }
    // Y spans no volume (fewer than three non-coplanar neighbours): F is
    // not determined
    if count < 3 || y.determinant().abs() <= 1e-9 * scale.powi(3) {
        return LocalStrain::UNDEFINED;
    }
    let Some(y_inv) = y.try_inverse() else {
        return LocalStrain::UNDEFINED;
    };
    let f = x * y_inv;
    let e = 0.5 * (f.transpose() * f - Matrix3::identity());
    let volumetric = e.trace();
    let dev = e - Matrix3::identity() * (volumetric / 3.0);
    let shear = (0.5 * (dev * dev).trace()).max(0.0).sqrt();
    let residual: f64 = branches.map(|(d0, d1)| (d1 - f * d0).norm_squared()).sum();
    LocalStrain {
        shear,
        volumetric,
        d2min: residual / count as f64,
        neighbours: count,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// Random points in a sheared (triclinic) cell.
    fn cloud(n: usize, seed: u64) -> (Cell, Vec<Vector3<f64>>) {
        let h = Matrix3::new(10.0, 1.5, -0.8, 0.4, 11.0, 1.1, -0.6, 0.9, 9.5);
        let mut rng = SplitMix64::new(seed);
        let s = (0..n)
            .map(|_| Vector3::new(rng.uniform(), rng.uniform(), rng.uniform()))
            .collect();
        (Cell::new(h).unwrap(), s)
    }

    #[test]
    fn a_uniform_deformation_is_found_at_every_particle_across_the_boundaries() {
        let (cell0, s0) = cloud(600, 7);
        // F = R (I + G): a rotation after a stretch and shear, so that the
        // Green strain is (G + G^T + G^T G) / 2 whatever the rotation
        let g = Matrix3::new(0.02, 0.013, -0.004, 0.0, -0.011, 0.007, 0.003, 0.0, 0.006);
        let rot = nalgebra::Rotation3::from_euler_angles(0.3, -0.2, 0.5).into_inner();
        let f = rot * (Matrix3::identity() + g);
        let cell1 = Cell::new(f * cell0.matrix()).unwrap();
        // the same scaled positions move affinely; some are wrapped back
        // into the cell by a whole period, as the engine does
        let s1: Vec<Vector3<f64>> = s0
            .iter()
            .enumerate()
            .map(|(i, s)| match i % 4 {
                0 => s + Vector3::new(1.0, 0.0, 0.0),
                1 => s - Vector3::new(0.0, 1.0, 1.0),
                _ => *s,
            })
            .collect();
        let strains = local_strains(
            Configuration {
                cell: &cell0,
                scaled: &s0,
            },
            Configuration {
                cell: &cell1,
                scaled: &s1,
            },
            3.0,
        )
        .unwrap();
        let e = 0.5 * (f.transpose() * f - Matrix3::identity());
        let tr = e.trace();
        let dev = e - Matrix3::identity() * (tr / 3.0);
        let shear = (0.5 * (dev * dev).trace()).sqrt();
        let mut crossing = 0;
        for (i, l) in strains.iter().enumerate() {
            assert!(
                l.neighbours >= 3,
                "particle {i}: {} neighbours",
                l.neighbours
            );
            assert!(
                (l.shear - shear).abs() < 1e-12,
                "{i}: {} vs {shear}",
                l.shear
            );
            assert!(
                (l.volumetric - tr).abs() < 1e-12,
                "{i}: {} vs {tr}",
                l.volumetric
            );
            assert!(l.d2min < 1e-24, "{i}: D2min {}", l.d2min);
            let near_face = (0..3).any(|k| s0[i][k] < 0.3 / 10.0 || s0[i][k] > 1.0 - 0.3 / 10.0);
            crossing += near_face as usize;
        }
        // the check covered neighbourhoods that straddle the cell's faces
        assert!(crossing > 50, "{crossing} particles near a face");
    }

    #[test]
    fn a_displaced_particle_has_a_non_affine_residual_its_neighbours_share() {
        let (cell, s0) = cloud(400, 3);
        let mut s1 = s0.clone();
        // move particle 0 by 0.1 (m) along the first cell vector's direction
        s1[0] += cell.inverse() * Vector3::new(0.1, 0.0, 0.0);
        let strains = local_strains(
            Configuration {
                cell: &cell,
                scaled: &s0,
            },
            Configuration {
                cell: &cell,
                scaled: &s1,
            },
            3.0,
        )
        .unwrap();
        assert!(strains[0].d2min > 1e-6, "{:?}", strains[0]);
        // a particle far from 0 saw no change
        let far = (1..400)
            .find(|&j| cell.branch(&s0[0], &s0[j]).norm() > 6.5)
            .unwrap();
        assert!(strains[far].d2min < 1e-24, "{:?}", strains[far]);
        assert!(strains[far].shear.abs() < 1e-15);
    }

    #[test]
    fn mismatched_configurations_are_refused() {
        let (cell, s0) = cloud(50, 1);
        let c = Configuration {
            cell: &cell,
            scaled: &s0,
        };
        let fewer = Configuration {
            cell: &cell,
            scaled: &s0[..10],
        };
        assert!(local_strains(c, fewer, 2.0).is_err());
        assert!(local_strains(c, c, 0.0).is_err());
        // a cutoff beyond half the cell is refused by the pair search
        assert!(local_strains(c, c, 6.0).is_err());
    }
}
