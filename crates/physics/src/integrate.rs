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
//! side by side; with AVX-512 eight particles (24 doubles, three registers)
//! are updated together: the kicks element by element, the matrix products
//! after a transpose to one register per component. Every element gets the
//! operations of the one-particle loop in its order, so both give the same
//! bits (the test below checks it).

use super::simd::{self, Isa};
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

/// Particles moved together, one 3-vector component set per register.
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
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has AVX-512F; the arrays hold the particles (above)
        Isa::Avx512 => unsafe { groups_avx512(d, first, s, v, w) },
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

/// The whole groups of eight; returns how many particles they covered and
/// their largest squared displacement.
///
/// # Safety
/// The CPU has AVX-512F; the slices and the arrays of `d` hold the
/// particles (checked by [`kick_drift`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn groups_avx512(
    d: &Drift,
    first: usize,
    s: &mut [Vector3<f64>],
    v: &mut [Vector3<f64>],
    w: &mut [Vector3<f64>],
) -> (usize, f64) {
    use std::arch::x86_64::*;
    let groups = s.len() / GROUP;
    let half = 0.5 * d.dt;
    let dt = _mm512_set1_pd(d.dt);
    let matrix = |m: &Matrix3<f64>| -> [[__m512d; 3]; 3] {
        std::array::from_fn(|r| std::array::from_fn(|c| _mm512_set1_pd(m[(r, c)])))
    };
    let (h, h_inv) = (matrix(d.h), matrix(d.h_inv));
    let mut max2 = _mm512_setzero_pd();
    for g in 0..groups {
        let k = g * GROUP;
        let i = first + k;
        // SAFETY: AVX-512F; particles k..k + 8 of the slices and i..i + 8 of
        // the arrays exist (3 doubles each)
        unsafe {
            let at = |p: *const Vector3<f64>, c: usize| (p as *const f64).add(3 * k + 8 * c);
            let at_i = |p: *const Vector3<f64>, c: usize| (p as *const f64).add(3 * i + 8 * c);
            let kick = |x: *mut Vector3<f64>, by: *const Vector3<f64>, factor: *const f64| {
                let m = _mm512_mul_pd(_mm512_loadu_pd(factor.add(i)), _mm512_set1_pd(half));
                let x = x as *mut f64;
                let before = [0, 1, 2].map(|c| _mm512_loadu_pd(x.add(3 * k + 8 * c)));
                let by = [0, 1, 2].map(|c| _mm512_loadu_pd(at_i(by, c)));
                let after = simd::add_scaled_triples(before, by, m);
                for (c, a) in after.iter().enumerate() {
                    _mm512_storeu_pd(x.add(3 * k + 8 * c), *a);
                }
                after
            };
            let vel = kick(v.as_mut_ptr(), d.force.as_ptr(), d.inv_mass.as_ptr());
            if d.frictional {
                kick(w.as_mut_ptr(), d.torque.as_ptr(), d.inv_inertia.as_ptr());
            }
            let x = simd::to_components([
                _mm512_mul_pd(vel[0], dt),
                _mm512_mul_pd(vel[1], dt),
                _mm512_mul_pd(vel[2], dt),
            ]);
            let ds = simd::to_triples(std::array::from_fn(|r| row_avx512(&h_inv[r], &x)));
            let sp = s.as_mut_ptr();
            let mut e = [_mm512_setzero_pd(); 3];
            for c in 0..3 {
                let moved = _mm512_add_pd(_mm512_loadu_pd(at(sp, c)), ds[c]);
                _mm512_storeu_pd(at(sp, c) as *mut f64, moved);
                e[c] = _mm512_sub_pd(moved, _mm512_loadu_pd(at_i(d.reference.as_ptr(), c)));
            }
            let e = simd::to_components(e);
            let u: [__m512d; 3] = std::array::from_fn(|r| row_avx512(&h[r], &e));
            let d2 = _mm512_add_pd(
                _mm512_add_pd(_mm512_mul_pd(u[0], u[0]), _mm512_mul_pd(u[1], u[1])),
                _mm512_mul_pd(u[2], u[2]),
            );
            // with a NaN operand max returns its second: NaN is left out, as
            // f64::max leaves it out
            max2 = _mm512_max_pd(d2, max2);
        }
    }
    let mut lanes = [0.0f64; GROUP];
    // SAFETY: AVX-512F; 8 doubles
    unsafe { _mm512_storeu_pd(lanes.as_mut_ptr(), max2) };
    (groups * GROUP, lanes.into_iter().fold(0.0, f64::max))
}

/// Row r of M x for eight particles, summed left to right.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn row_avx512(
    m: &[std::arch::x86_64::__m512d; 3],
    x: &[std::arch::x86_64::__m512d; 3],
) -> std::arch::x86_64::__m512d {
    use std::arch::x86_64::*;
    _mm512_add_pd(
        _mm512_add_pd(_mm512_mul_pd(m[0], x[0]), _mm512_mul_pd(m[1], x[1])),
        _mm512_mul_pd(m[2], x[2]),
    )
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
