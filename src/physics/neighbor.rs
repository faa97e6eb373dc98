//! Verlet neighbour list built from a cell list in scaled coordinates, valid for
//! any (triclinic) cell. Pairs are stored once (i < j), sorted by (i, j), with a
//! second index so that each particle can gather its pairs in a fixed order
//! (deterministic parallel force accumulation).

use super::cell::Cell;
use super::error::PhysicsError;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct NeighborList {
    /// First and second particle of each pair, i < j, sorted by (i, j).
    pub pair_i: Vec<u32>,
    pub pair_j: Vec<u32>,
    /// Pairs whose first particle is i: `first[i]..first[i + 1]`.
    pub first: Vec<u32>,
    /// Pairs whose second particle is j: `second_pairs[second[j]..second[j + 1]]`.
    pub second: Vec<u32>,
    pub second_pairs: Vec<u32>,
    /// Scaled positions and cell at the last build (the reference of the skin test).
    pub reference: Vec<Vector3<f64>>,
    reference_cell_inv: Matrix3<f64>,
    /// Largest pair search distance 2 R_max + skin (m), and the skin (m).
    pub cutoff: f64,
    pub skin: f64,
    /// How many times the list was built.
    pub builds: u64,
}

impl NeighborList {
    /// Build the list for wrapped scaled positions `s` (in [0,1)).
    pub fn build(
        cell: &Cell,
        s: &[Vector3<f64>],
        radius: &[f64],
        skin: f64,
    ) -> Result<Self, PhysicsError> {
        let n = s.len();
        let r_max = radius.iter().cloned().fold(0.0, f64::max);
        let cutoff = 2.0 * r_max + skin;
        let widths = cell.perpendicular_widths();
        let w_min = widths.min();
        if w_min < 2.0 * cutoff {
            return Err(PhysicsError::CellTooSmall {
                width: w_min,
                cutoff,
            });
        }
        let bins: [usize; 3] =
            std::array::from_fn(|k| ((widths[k] / cutoff).floor() as usize).max(1));
        let within = |i: usize, j: usize| {
            let l = cell.branch(&s[i], &s[j]);
            let r = radius[i] + radius[j] + skin;
            l.norm_squared() < r * r
        };

        let neighbours: Vec<Vec<u32>> = if bins.iter().any(|&b| b < 3) {
            // Too few bins for a 27-bin stencil without repeats: all pairs.
            (0..n)
                .into_par_iter()
                .map(|i| {
                    ((i + 1)..n)
                        .filter(|&j| within(i, j))
                        .map(|j| j as u32)
                        .collect()
                })
                .collect()
        } else {
            let bin_of = |p: &Vector3<f64>| -> [usize; 3] {
                std::array::from_fn(|k| ((p[k] * bins[k] as f64) as usize).min(bins[k] - 1))
            };
            let flat = |b: [usize; 3]| (b[0] * bins[1] + b[1]) * bins[2] + b[2];
            let nbins = bins[0] * bins[1] * bins[2];
            // counting sort of particles into bins
            let mut start = vec![0u32; nbins + 1];
            let particle_bin: Vec<[usize; 3]> = s.iter().map(bin_of).collect();
            for b in &particle_bin {
                start[flat(*b) + 1] += 1;
            }
            for k in 0..nbins {
                start[k + 1] += start[k];
            }
            let mut fill = start.clone();
            let mut members = vec![0u32; n];
            for (i, b) in particle_bin.iter().enumerate() {
                let f = flat(*b);
                members[fill[f] as usize] = i as u32;
                fill[f] += 1;
            }
            (0..n)
                .into_par_iter()
                .map(|i| {
                    let b = particle_bin[i];
                    let mut out = Vec::new();
                    for dx in [bins[0] - 1, 0, 1] {
                        for dy in [bins[1] - 1, 0, 1] {
                            for dz in [bins[2] - 1, 0, 1] {
                                let nb = [
                                    (b[0] + dx) % bins[0],
                                    (b[1] + dy) % bins[1],
                                    (b[2] + dz) % bins[2],
                                ];
                                let f = flat(nb);
                                for &j in &members[start[f] as usize..start[f + 1] as usize] {
                                    if j as usize > i && within(i, j as usize) {
                                        out.push(j);
                                    }
                                }
                            }
                        }
                    }
                    out.sort_unstable();
                    out
                })
                .collect()
        };

        let mut first = Vec::with_capacity(n + 1);
        let mut pair_i = Vec::new();
        let mut pair_j = Vec::new();
        first.push(0u32);
        for (i, js) in neighbours.iter().enumerate() {
            for &j in js {
                pair_i.push(i as u32);
                pair_j.push(j);
            }
            first.push(pair_i.len() as u32);
        }
        // second index: counting sort of pairs by j (stable, so pair order is kept)
        let mut second = vec![0u32; n + 1];
        for &j in &pair_j {
            second[j as usize + 1] += 1;
        }
        for k in 0..n {
            second[k + 1] += second[k];
        }
        let mut fill = second.clone();
        let mut second_pairs = vec![0u32; pair_j.len()];
        for (p, &j) in pair_j.iter().enumerate() {
            second_pairs[fill[j as usize] as usize] = p as u32;
            fill[j as usize] += 1;
        }
        Ok(Self {
            pair_i,
            pair_j,
            first,
            second,
            second_pairs,
            reference: s.to_vec(),
            reference_cell_inv: *cell.inverse(),
            cutoff,
            skin,
            builds: 1,
        })
    }

    pub fn len(&self) -> usize {
        self.pair_i.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pair_i.is_empty()
    }

    /// The list stays valid while no pair can have closed the skin: twice the
    /// largest non-affine displacement plus the affine change of any pair
    /// within the cutoff, ||H H_ref^-1 - I|| r_c, stays below the skin.
    pub fn needs_rebuild(&self, cell: &Cell, max_displacement: f64) -> bool {
        let deformation = cell.matrix() * self.reference_cell_inv - Matrix3::identity();
        2.0 * max_displacement + deformation.norm() * self.cutoff > self.skin
    }
}
