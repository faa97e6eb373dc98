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

/// The first entry of `values` that is not finite, as "`name`[k] = v" (the
/// checks of a decoded checkpoint, here and in the stages).
pub fn first_non_finite<'a, I>(name: &str, values: I) -> Result<(), String>
where
    I: IntoIterator<Item = &'a f64>,
{
    match values.into_iter().enumerate().find(|(_, x)| !x.is_finite()) {
        Some((k, x)) => Err(format!("{name}[{k}] = {x} is not finite")),
        None => Ok(()),
    }
}

impl NeighborList {
    /// Check a list read from a checkpoint against the `n` particles it is
    /// for: everything [`NeighborList::build`] guarantees and the kernels,
    /// the gather plan and the passes over the pairs rely on (they index
    /// particle arrays with the pair numbers without bounds checks). Pairs
    /// i < j < n, strictly sorted by (i, j); `first` the offsets of each i's
    /// run; `second`/`second_pairs` a stable index of the pairs by j; one
    /// finite reference position per particle; a finite reference cell, a
    /// positive cutoff and skin.
    pub fn validate(&self, n: usize) -> Result<(), String> {
        let pairs = self.pair_i.len();
        if self.pair_j.len() != pairs {
            return Err(format!(
                "pair_i has {pairs} entries, pair_j {}",
                self.pair_j.len()
            ));
        }
        // the gather plan addresses pair q at 6 q doubles with 32-bit offsets
        if pairs > i32::MAX as usize / 6 {
            return Err(format!("{pairs} pairs: too many for 32-bit gather offsets"));
        }
        let mut previous: Option<(u32, u32)> = None;
        for (p, (&i, &j)) in self.pair_i.iter().zip(&self.pair_j).enumerate() {
            if !(i < j && (j as usize) < n) {
                return Err(format!(
                    "pair {p} is ({i}, {j}): needs i < j < {n} (the particle count)"
                ));
            }
            if previous.is_some_and(|q| q >= (i, j)) {
                return Err(format!(
                    "pair {p} ({i}, {j}) does not follow pair {} {:?} in (i, j) order",
                    p - 1,
                    previous.unwrap()
                ));
            }
            previous = Some((i, j));
        }
        let offsets = |name: &str, v: &[u32], end: usize| -> Result<(), String> {
            if v.len() != n + 1 {
                return Err(format!(
                    "{name} has {} offsets, needs {} (particles + 1)",
                    v.len(),
                    n + 1
                ));
            }
            if v[0] != 0 || v[n] as usize != end || v.windows(2).any(|w| w[0] > w[1]) {
                return Err(format!(
                    "{name} offsets do not rise from 0 to {end} (the pair count)"
                ));
            }
            Ok(())
        };
        offsets("first", &self.first, pairs)?;
        for i in 0..n {
            let run = self.first[i] as usize..self.first[i + 1] as usize;
            if let Some(p) = run.clone().find(|&p| self.pair_i[p] as usize != i) {
                return Err(format!(
                    "first[{i}] runs over pair {p}, whose first particle is {}",
                    self.pair_i[p]
                ));
            }
        }
        if self.second_pairs.len() != pairs {
            return Err(format!(
                "second_pairs has {} entries, the list {pairs} pairs",
                self.second_pairs.len()
            ));
        }
        offsets("second", &self.second, pairs)?;
        for j in 0..n {
            let run = &self.second_pairs[self.second[j] as usize..self.second[j + 1] as usize];
            let mut last: Option<u32> = None;
            for &q in run {
                if q as usize >= pairs || self.pair_j[q as usize] as usize != j {
                    return Err(format!(
                        "second[{j}] lists pair {q}, which is not a pair of particle {j} as second"
                    ));
                }
                if last.is_some_and(|l| l >= q) {
                    return Err(format!("second[{j}] lists its pairs out of order"));
                }
                last = Some(q);
            }
        }
        // every pair is listed once: each j's run holds distinct pairs whose
        // second particle is j, and the runs add up to the pair count
        if self.reference.len() != n {
            return Err(format!(
                "reference has {} positions for {n} particles",
                self.reference.len()
            ));
        }
        first_non_finite("reference", self.reference.iter().flat_map(|v| v.iter()))?;
        first_non_finite("reference cell inverse", self.reference_cell_inv.iter())?;
        if !(self.cutoff.is_finite() && self.cutoff > 0.0) {
            return Err(format!("cutoff = {} is not a positive number", self.cutoff));
        }
        if !(self.skin.is_finite() && self.skin > 0.0 && self.skin <= self.cutoff) {
            return Err(format!(
                "skin = {} is not a positive number below the cutoff",
                self.skin
            ));
        }
        Ok(())
    }
}
