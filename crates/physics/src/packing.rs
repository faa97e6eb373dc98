//! Packings: random non-overlapping spheres in a cube, and compression of a
//! packing to a target pressure with FIRE and an isotropic servo.

use super::cell::Cell;
use super::error::{PhysicsError, check};
use super::material::Material;
use super::particles::Particles;
use super::relax::{FireParams, PressureServo, RelaxCriteria, RelaxReport, fire};
use super::rng::SplitMix64;
use super::system::{EngineParams, System};
use nalgebra::Vector3;
use shearband_params::ParamError;
use std::f64::consts::PI;

/// The load-bearing particles of a contact network (pairs i, j): every
/// particle with fewer than `needed` contacts among those kept is removed,
/// again and again (removing one lowers its neighbours' counts), until none
/// is left. What stays is the network's `needed`-core, whatever the order
/// of removal; the others are rattlers.
pub fn load_bearing(particles: usize, pairs: &[(u32, u32)], needed: usize) -> Vec<bool> {
    let mut keep = vec![true; particles];
    loop {
        let mut count = vec![0usize; particles];
        for &(i, j) in pairs {
            let (i, j) = (i as usize, j as usize);
            if keep[i] && keep[j] {
                count[i] += 1;
                count[j] += 1;
            }
        }
        let mut changed = false;
        for p in 0..particles {
            if keep[p] && count[p] < needed {
                keep[p] = false;
                changed = true;
            }
        }
        if !changed {
            return keep;
        }
    }
}

/// `n` spheres of radius `radius` at random, non-overlapping positions in a
/// cube sized for solid fraction `phi` (<= 0.3: random insertion jams above
/// that). Deterministic for a seed.
pub fn random_gas(
    n: usize,
    radius: f64,
    phi: f64,
    seed: u64,
) -> Result<(Cell, Vec<Vector3<f64>>), PhysicsError> {
    check("particle count", n as f64, n >= 2, "must be >= 2")?;
    check("radius", radius, radius > 0.0, "must be > 0 m")?;
    check(
        "initial solid fraction",
        phi,
        phi > 0.0 && phi <= 0.3,
        "must lie in (0, 0.3]",
    )?;
    let length = (n as f64 * 4.0 / 3.0 * PI * radius.powi(3) / phi).cbrt();
    let cell = Cell::cubic(length)?;
    // grid of bins one diameter wide for the overlap test
    let bins = ((length / (2.0 * radius)).floor() as usize).max(1);
    let mut grid: Vec<Vec<u32>> = vec![Vec::new(); bins * bins * bins];
    let bin = |s: &Vector3<f64>| -> [usize; 3] {
        std::array::from_fn(|k| ((s[k] * bins as f64) as usize).min(bins - 1))
    };
    let flat = |b: [usize; 3]| (b[0] * bins + b[1]) * bins + b[2];
    let mut rng = SplitMix64::new(seed);
    let mut positions: Vec<Vector3<f64>> = Vec::with_capacity(n);
    let mut attempts = 0u64;
    while positions.len() < n {
        attempts += 1;
        if attempts > 1000 * n as u64 {
            return Err(ParamError::new(
                "initial_solid_fraction",
                phi,
                "too dense for random insertion",
            )
            .into());
        }
        let s = Vector3::new(rng.uniform(), rng.uniform(), rng.uniform());
        let b = bin(&s);
        let free = (0..27).all(|k| {
            let o = [k / 9, (k / 3) % 3, k % 3];
            let nb = std::array::from_fn(|d| (b[d] + bins + o[d] - 1) % bins);
            grid[flat(nb)]
                .iter()
                .all(|&j| cell.branch(&s, &positions[j as usize]).norm() >= 2.0 * radius)
        });
        if free {
            grid[flat(b)].push(positions.len() as u32);
            positions.push(s);
        }
    }
    // Number the spheres bin by bin: neighbours get nearby indices, so the
    // force loop reads particle data from nearby memory.
    let ordered = grid
        .into_iter()
        .flatten()
        .map(|i| positions[i as usize])
        .collect();
    Ok((cell, ordered))
}

/// What packing to build: identical spheres compressed isotropically.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PackingSpec {
    pub n: usize,
    /// Radius (m).
    pub radius: f64,
    pub material: Material,
    /// Friction coefficient during the compression.
    pub friction: f64,
    /// Target mean pressure (Pa).
    pub pressure: f64,
    pub seed: u64,
}

/// Build a system of random spheres and compress it isotropically to the
/// spec's pressure, relaxed to `criteria`.
pub fn compressed_packing(
    spec: &PackingSpec,
    params: EngineParams,
    criteria: &RelaxCriteria,
) -> Result<(System, RelaxReport), PhysicsError> {
    let (cell, positions) = random_gas(spec.n, spec.radius, 0.3, spec.seed)?;
    let particles = Particles::new(positions, vec![spec.radius; spec.n], &spec.material)?;
    let mut system = System::new(cell, particles, spec.material, spec.friction, params)?;
    let mut servo = PressureServo::new(spec.pressure, 0.5, 2e-4)?;
    let report = fire(
        &mut system,
        criteria,
        &FireParams::default(),
        Some(&mut servo),
    )?;
    Ok((system, report))
}

#[cfg(test)]
mod tests {
    use super::load_bearing;

    /// A removal lowers its neighbours' counts: a path falls apart whole,
    /// a triangle keeps its three and drops its pendant, whatever the
    /// order the pairs come in.
    #[test]
    fn rattlers_are_removed_until_none_is_left() {
        // 0-1-2 path; 3-4-5 triangle with 6 hanging from 3
        let mut pairs = vec![(0, 1), (1, 2), (3, 4), (4, 5), (5, 3), (3, 6)];
        let expected = vec![false, false, false, true, true, true, false];
        assert_eq!(load_bearing(7, &pairs, 2), expected);
        pairs.reverse();
        assert_eq!(load_bearing(7, &pairs, 2), expected);
        // with 3 needed, the triangle goes too; with 1, only the lone 7th
        assert_eq!(load_bearing(7, &pairs, 3), vec![false; 7]);
        assert_eq!(load_bearing(8, &pairs, 1), {
            let mut all = vec![true; 8];
            all[7] = false;
            all
        });
    }
}
