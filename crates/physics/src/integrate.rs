//! Velocity Verlet's first half: kick the velocities (and spins) by half a
//! step of the forces (and torques), drift the scaled positions by the
//! velocities, and measure how far each particle has moved since the last
//! neighbour build.
//!
//! Per particle, in SI units, with m = inv_mass dt/2:
//!   v <- v + F m,   w <- w + T (inv_inertia dt/2),
//!   s <- s + H^-1 (v dt),
//!   d^2 = |H (s - s_ref)|^2,
//! each matrix row summed left to right. The particle arrays hold 3-vectors
//! side by side; with vector lanes (eight with AVX-512, four with AVX2)
//! that many particles (3 lanes' worth of doubles, three registers) are
//! updated together: the kicks element by element, the matrix products
//! after a transpose to one register per component. Every element gets the
//! operations of the one-particle loop in its order, so both give the same
//! bits (the test below checks it).

use super::simd::{self, Isa};
#[cfg(target_arch = "x86_64")]
use super::simd::{Avx2, Avx512, Lanes};
use nalgebra::{Matrix3, Vector3};

/// What the drift reads besides the particles it moves.
pub struct Drift<'a> {
    /// Cell matrix H and its inverse.
    pub h: &'a Matrix3<f64>,
    pub h_inv: &'a Matrix3<f64>,
    pub dt: f64,
    pub force: &'a [Vector3<f64>],
    pub torque: &'a [Vector3<f64>],
    pub inv_mass: &'a [f64],
    pub inv_inertia: &'a [f64],
    /// Scaled positions at the last neighbour build.
    pub reference: &'a [Vector3<f64>],
    /// Whether spins are kicked (a frictionless scene has no torques).
    pub frictional: bool,
}

/// Particles moved together at the widest lanes (a team member's share
/// starts at a multiple of it, so that every width's groups line up).
pub(crate) const GROUP: usize = 8;

/// Kick and drift particles `first..first + s.len()` (positions `s`,
/// velocities `v`, spins `w`); returns the largest squared displacement
/// since the reference (m^2), NaN displacements left out.
pub fn kick_drift(
    d: &Drift,
    first: usize,
    s: &mut [Vector3<f64>],
    v: &mut [Vector3<f64>],
    w: &mut [Vector3<f64>],
) -> f64 {
    let end = first + s.len();
    assert!(
        v.len() == s.len()
            && w.len() == s.len()
            && [
                d.force.len(),
                d.torque.len(),
                d.inv_mass.len(),
                d.inv_inertia.len(),
                d.reference.len()
            ]
            .iter()
            .all(|&n| n >= end),
        "particle arrays of different lengths"
    );
    let grouped = match simd::active() {
        // SAFETY (both): the lanes exist, so the CPU has their features;
        // the arrays hold the particles (above)
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { groups_avx512(Avx512::new().unwrap(), d, first, s, v, w) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { groups_avx2(Avx2::new().unwrap(), d, first, s, v, w) },
        _ => (0, 0.0),
    };
    let (done, mut max2) = grouped;
    for k in done..s.len() {
        max2 = max2.max(one(d, first + k, &mut s[k], &mut v[k], &mut w[k]));
    }
    max2
}

/// Row r of M x, summed left to right.
#[inline(always)]
fn row(m: &Matrix3<f64>, r: usize, x: &Vector3<f64>) -> f64 {
    m[(r, 0)] * x.x + m[(r, 1)] * x.y + m[(r, 2)] * x.z
}

#[inline(always)]
fn mat_vec(m: &Matrix3<f64>, x: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(row(m, 0, x), row(m, 1, x), row(m, 2, x))
}

/// One particle: the order every copy follows. Returns its squared displacement.
#[inline(always)]
fn one(
    d: &Drift,
    i: usize,
    s: &mut Vector3<f64>,
    v: &mut Vector3<f64>,
    w: &mut Vector3<f64>,
) -> f64 {
    let half = 0.5 * d.dt;
    *v += d.force[i] * (d.inv_mass[i] * half);
    if d.frictional {
        *w += d.torque[i] * (d.inv_inertia[i] * half);
    }
    *s += mat_vec(d.h_inv, &(*v * d.dt));
    let u = mat_vec(d.h, &(*s - d.reference[i]));
    u.x * u.x + u.y * u.y + u.z * u.z
}

/// The whole groups of `V::N` particles; returns how many particles they
/// covered and their largest squared displacement.
///
/// # Safety
/// The slices and the arrays of `d` hold the particles (checked by
/// [`kick_drift`]).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
#[allow(clippy::needless_range_loop)] // loops over the three registers index several arrays
unsafe fn groups<V: Lanes>(
    lanes: V,
    d: &Drift,
    first: usize,
    s: &mut [Vector3<f64>],
    v: &mut [Vector3<f64>],
    w: &mut [Vector3<f64>],
) -> (usize, f64) {
    let n = V::N;
    let groups = s.len() / n;
    let half = lanes.splat(0.5 * d.dt);
    let dt = lanes.splat(d.dt);
    let zero = lanes.splat(0.0);
    let (mut h, mut h_inv) = ([[zero; 3]; 3], [[zero; 3]; 3]);
    for r in 0..3 {
        for c in 0..3 {
            h[r][c] = lanes.splat(d.h[(r, c)]);
            h_inv[r][c] = lanes.splat(d.h_inv[(r, c)]);
        }
    }
    let mut max2 = zero;
    for g in 0..groups {
        let k = g * n;
        let i = first + k;
        // SAFETY: particles k..k + n of the slices and i..i + n of the
        // arrays exist (3 doubles each: element 3k + n c begins register c)
        unsafe {
            let vel = kick_triples(
                lanes,
                v.as_mut_ptr(),
                k,
                d.force.as_ptr(),
                d.inv_mass.as_ptr(),
                i,
                half,
            );
            if d.frictional {
                kick_triples(
                    lanes,
                    w.as_mut_ptr(),
                    k,
                    d.torque.as_ptr(),
                    d.inv_inertia.as_ptr(),
                    i,
                    half,
                );
            }
            let mut x = vel;
            for c in 0..3 {
                x[c] = lanes.mul(vel[c], dt);
            }
            let x = lanes.to_components(x);
            let mut ds = x;
            for r in 0..3 {
                ds[r] = row_lanes(lanes, &h_inv[r], &x);
            }
            let ds = lanes.to_triples(ds);
            let sp = s.as_mut_ptr() as *mut f64;
            let reference = d.reference.as_ptr() as *const f64;
            let mut e = ds;
            for c in 0..3 {
                let moved = lanes.add(lanes.load(sp.add(3 * k + n * c)), ds[c]);
                lanes.store(sp.add(3 * k + n * c), moved);
                e[c] = lanes.sub(moved, lanes.load(reference.add(3 * i + n * c)));
            }
            let e = lanes.to_components(e);
            let mut u = e;
            for r in 0..3 {
                u[r] = row_lanes(lanes, &h[r], &e);
            }
            let d2 = lanes.add(
                lanes.add(lanes.mul(u[0], u[0]), lanes.mul(u[1], u[1])),
                lanes.mul(u[2], u[2]),
            );
            // with a NaN operand max returns its second: NaN is left out, as
            // f64::max leaves it out
            max2 = lanes.max(d2, max2);
        }
    }
    let mut all = [0.0f64; 8];
    // SAFETY: N <= 8 doubles
    unsafe { lanes.store(all.as_mut_ptr(), max2) };
    (groups * n, all[..n].iter().copied().fold(0.0, f64::max))
}

/// Row r of M x for `V::N` particles, summed left to right.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn row_lanes<V: Lanes>(lanes: V, m: &[V::F; 3], x: &[V::F; 3]) -> V::F {
    lanes.add(
        lanes.add(lanes.mul(m[0], x[0]), lanes.mul(m[1], x[1])),
        lanes.mul(m[2], x[2]),
    )
}

/// The kick x <- x + by (factor half) of particles k.. of a slice `x`
/// (`by` and `factor` indexed from particle i): returns the kicked triples.
///
/// # Safety
/// `V::N` particles of each exist from there.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
#[allow(clippy::needless_range_loop)] // loops over the three registers index several arrays
unsafe fn kick_triples<V: Lanes>(
    lanes: V,
    x: *mut Vector3<f64>,
    k: usize,
    by: *const Vector3<f64>,
    factor: *const f64,
    i: usize,
    half: V::F,
) -> [V::F; 3] {
    let n = V::N;
    let (x, by) = (x as *mut f64, by as *const f64);
    // SAFETY: the caller's promise
    unsafe {
        let m = lanes.mul(lanes.load(factor.add(i)), half);
        let zero = lanes.splat(0.0);
        let (mut before, mut add) = ([zero; 3], [zero; 3]);
        for c in 0..3 {
            before[c] = lanes.load(x.add(3 * k + n * c));
            add[c] = lanes.load(by.add(3 * i + n * c));
        }
        let after = lanes.add_scaled_triples(before, add, m);
        for c in 0..3 {
            lanes.store(x.add(3 * k + n * c), after[c]);
        }
        after
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn groups_avx512(
    lanes: Avx512,
    d: &Drift,
    first: usize,
    s: &mut [Vector3<f64>],
    v: &mut [Vector3<f64>],
    w: &mut [Vector3<f64>],
) -> (usize, f64) {
    // SAFETY: the caller's promise
    unsafe { groups(lanes, d, first, s, v, w) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn groups_avx2(
    lanes: Avx2,
    d: &Drift,
    first: usize,
    s: &mut [Vector3<f64>],
    v: &mut [Vector3<f64>],
    w: &mut [Vector3<f64>],
) -> (usize, f64) {
    // SAFETY: the caller's promise
    unsafe { groups(lanes, d, first, s, v, w) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;
    use crate::simd::{LIMIT_TEST_LOCK, detected, set_isa_limit};

    /// Every copy this CPU has moves random particles to the same bits, in
    /// chunks with an uneven tail, frictional or not, with NaN displacements
    /// left out of the maximum.
    #[test]
    fn every_copy_moves_the_particles_alike() {
        let _lock = LIMIT_TEST_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        let mut rng = SplitMix64::new(5);
        let n = 61;
        let mut vec = |scale: f64| -> Vec<Vector3<f64>> {
            (0..n)
                .map(|_| Vector3::new(rng.uniform(), rng.uniform(), rng.uniform()) * scale)
                .collect()
        };
        let (s, v, w) = (vec(1.0), vec(1e-2), vec(1e2));
        let (force, torque, mut reference) = (vec(1e-3), vec(1e-7), vec(1.0));
        reference[37] = Vector3::new(f64::NAN, 0.0, 0.0);
        let inv_mass: Vec<f64> = (0..n).map(|k| 1e5 * (1.0 + k as f64)).collect();
        let inv_inertia: Vec<f64> = inv_mass.iter().map(|m| m * 1e8).collect();
        let mut h = Matrix3::new(1.0, 0.2, -0.1, 0.05, 0.9, 0.3, -0.2, 0.1, 1.1) * 1e-3;
        h[(2, 1)] = 1.7e-4;
        let h_inv = h.try_inverse().unwrap();
        let moved = |frictional: bool| {
            let d = Drift {
                h: &h,
                h_inv: &h_inv,
                dt: 3e-8,
                force: &force,
                torque: &torque,
                inv_mass: &inv_mass,
                inv_inertia: &inv_inertia,
                reference: &reference,
                frictional,
            };
            let (mut s, mut v, mut w) = (s.clone(), v.clone(), w.clone());
            let mut maxima = Vec::new();
            let mut first = 0;
            for len in [16, 21, n - 37] {
                let r = first..first + len;
                maxima.push(kick_drift(
                    &d,
                    first,
                    &mut s[r.clone()],
                    &mut v[r.clone()],
                    &mut w[r],
                ));
                first += len;
            }
            let bits: Vec<u64> = s
                .iter()
                .chain(&v)
                .chain(&w)
                .flat_map(|x| x.iter().map(|c| c.to_bits()))
                .chain(maxima.iter().map(|m| m.to_bits()))
                .collect();
            (bits, maxima)
        };
        for frictional in [true, false] {
            set_isa_limit(Isa::Baseline);
            let (reference_bits, maxima) = moved(frictional);
            assert!(
                maxima.iter().all(|m| m.is_finite() && *m > 0.0),
                "{maxima:?}"
            );
            for isa in Isa::ALL
                .into_iter()
                .filter(|&i| i > Isa::Baseline && i <= detected())
            {
                set_isa_limit(isa);
                assert!(
                    moved(frictional).0 == reference_bits,
                    "{} frictional {frictional}",
                    isa.name()
                );
            }
            set_isa_limit(Isa::Avx512);
        }
    }
}
