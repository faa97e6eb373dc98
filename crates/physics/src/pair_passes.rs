//! The passes over the pair list besides the force kernel: the contact part
//! of the stress, the affine slip a strain increment gives each contact, and
//! the time-step check's one-pass bound on omega_max^2. A relaxation under a
//! stress servo runs the first two every iteration, so they cost as much as
//! the force evaluation when written pair by pair with branches.
//!
//! Here each pass takes its pairs in blocks of [`BLOCK`] with no branch per
//! pair, so that the compiler vectorizes it (in a copy built for AVX2 and
//! one built for AVX-512, chosen at run time). Every lane does the IEEE operations of the per-pair
//! formula ([`pair_stress`](crate::stress::pair_stress), [`pair_slip`]) in the same order, and the stress
//! sums add the pairs in list order, so the results have the bits of the
//! formula summed pair by pair (but for the sign and payload of a NaN, which
//! Rust does not fix); the tests below check it on every instruction set
//! this CPU has.
#![cfg_attr(not(target_arch = "x86_64"), allow(dead_code, unused_imports))]

use super::cell::Cell;
use super::contact::ContactLaw;
use super::contact::tangential::select3;
use super::kernel::PairOutput;
use super::material::effective_radius;
use super::neighbor::NeighborList;
use super::simd::{self, Isa};
use super::soa::Vec3sMut;
use super::stress::{StressSums, touching_stress};
use nalgebra::{Matrix3, Vector3};
use std::ops::Range;

/// Pairs per block: a block's per-pair terms (18 per pair) stay in the L1 cache.
const BLOCK: usize = 64;

/// What the passes read of the system.
#[derive(Clone, Copy)]
pub struct PairView<'a> {
    pub cell: &'a Cell,
    /// Scaled positions.
    pub position: &'a [Vector3<f64>],
    pub radius: &'a [f64],
    pub neighbors: &'a NeighborList,
    /// Overlap of each pair (m); 0 apart.
    pub delta: &'a [f64],
}

impl PairView<'_> {
    /// Pairs `range` exist and index these particles (checked once per
    /// call, so that the lane loops index without bounds checks).
    fn check(&self, range: &Range<usize>) {
        let (n, nl) = (self.position.len(), self.neighbors);
        let pairs = nl.pair_i.len();
        assert!(
            self.radius.len() == n
                && self.delta.len() == pairs
                && nl.pair_j.len() == pairs
                && range.end <= pairs,
            "particle arrays and neighbour list disagree"
        );
        let largest = nl.pair_i[range.clone()]
            .iter()
            .chain(&nl.pair_j[range.clone()])
            .fold(0, |m, &k| m.max(k));
        assert!(
            range.is_empty() || (largest as usize) < n,
            "a neighbour pair names particle {largest} of {n}"
        );
    }

    /// x_j - x_i of pair `p` (m), minimum image.
    ///
    /// # Safety
    /// Pair `p` passed [`Self::check`].
    #[inline(always)]
    unsafe fn branch(&self, p: usize) -> Vector3<f64> {
        unsafe {
            let i = *self.neighbors.pair_i.get_unchecked(p) as usize;
            let j = *self.neighbors.pair_j.get_unchecked(p) as usize;
            self.cell.branch(
                self.position.get_unchecked(i),
                self.position.get_unchecked(j),
            )
        }
    }

    /// R* of pair `p`.
    ///
    /// # Safety
    /// As [`Self::branch`].
    #[inline(always)]
    unsafe fn r_star(&self, p: usize) -> f64 {
        unsafe {
            let i = *self.neighbors.pair_i.get_unchecked(p) as usize;
            let j = *self.neighbors.pair_j.get_unchecked(p) as usize;
            effective_radius(*self.radius.get_unchecked(i), *self.radius.get_unchecked(j))
        }
    }
}

/// The stress sums of pairs `range`, added in list order from zero (a pair
/// apart adds zeros). Chunks of [`STRESS_CHUNK`](crate::stress::STRESS_CHUNK) pairs, each summed from
/// zero, then the chunks in order, is how [`System::stress`] adds them (the
/// pair kernel can sum them the same way as it goes).
///
/// [`System::stress`]: super::System::stress
pub fn stress_sums(
    view: &PairView,
    output: &[PairOutput],
    range: Range<usize>,
    frictional: bool,
) -> StressSums {
    view.check(&range);
    assert_eq!(output.len(), view.delta.len());
    match (simd::active(), frictional) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has the features the copy was built for; checked above.
        (Isa::Avx512, true) => unsafe { stress_avx512::<true>(view, output, range) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        (Isa::Avx512, false) => unsafe { stress_avx512::<false>(view, output, range) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        (Isa::Avx2, true) => unsafe { stress_avx2::<true>(view, output, range) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        (Isa::Avx2, false) => unsafe { stress_avx2::<false>(view, output, range) },
        // SAFETY: checked above.
        (_, true) => unsafe { stress_body::<true>(view, output, range) },
        // SAFETY: as above.
        (_, false) => unsafe { stress_body::<false>(view, output, range) },
    }
}

/// # Safety
/// The CPU has AVX-512F; the range passed the view's check, and `output`
/// has an entry per pair.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn stress_avx512<const FRICTIONAL: bool>(
    view: &PairView,
    output: &[PairOutput],
    range: Range<usize>,
) -> StressSums {
    // SAFETY: the caller's promise
    unsafe { stress_body::<FRICTIONAL>(view, output, range) }
}

/// # Safety
/// The CPU has AVX2; the range passed the view's check, and `output` has an
/// entry per pair.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn stress_avx2<const FRICTIONAL: bool>(
    view: &PairView,
    output: &[PairOutput],
    range: Range<usize>,
) -> StressSums {
    // SAFETY: the caller's promise
    unsafe { stress_body::<FRICTIONAL>(view, output, range) }
}

/// # Safety
/// The range passed the view's check, and `output` has an entry per pair.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // lane loops index rows of lanes
unsafe fn stress_body<const FRICTIONAL: bool>(
    view: &PairView,
    output: &[PairOutput],
    range: Range<usize>,
) -> StressSums {
    // the terms of a block, one row of lanes per matrix entry
    let mut terms = [[0.0f64; BLOCK]; 18];
    let mut acc = [0.0f64; 18];
    for start in range.clone().step_by(BLOCK) {
        let count = BLOCK.min(range.end - start);
        for lane in 0..count {
            let p = start + lane;
            // SAFETY: p is in the range (the caller's promise)
            let (l, force, delta) = unsafe {
                (
                    view.branch(p),
                    output.get_unchecked(p).force,
                    *view.delta.get_unchecked(p),
                )
            };
            let s = touching_stress(&l, &force, delta, FRICTIONAL);
            for e in 0..9 {
                terms[e][lane] = s.0[e];
                if FRICTIONAL {
                    terms[9 + e][lane] = s.1[e];
                }
            }
        }
        let entries = if FRICTIONAL { 18 } else { 9 };
        for lane in 0..count {
            for e in 0..entries {
                acc[e] += terms[e][lane];
            }
        }
    }
    StressSums(
        Matrix3::from_column_slice(&acc[..9]),
        Matrix3::from_column_slice(&acc[9..]),
    )
}

/// The tangential force a touching pair gains from an affine strain
/// increment `deps`: its relative displacement dEps l, projected on the
/// tangent plane, times the tangential stiffness k_t.
#[inline(always)]
pub fn pair_slip(l: &Vector3<f64>, deps: &Matrix3<f64>, k_t: f64) -> Vector3<f64> {
    let n = l / l.norm();
    let du = deps * l;
    let slip = du - n * n.dot(&du);
    slip * k_t
}

/// Add the affine slip of `deps` to the tangential force of every touching
/// pair of `first..first + tangential.len()`.
pub fn add_affine_slip<L: ContactLaw>(
    view: &PairView,
    law: &L,
    deps: &Matrix3<f64>,
    first: usize,
    tangential: Vec3sMut,
) {
    let end = first
        .checked_add(tangential.len())
        .expect("pair range overflows");
    view.check(&(first..end));
    match simd::active() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has the features the copy was built for; checked above.
        Isa::Avx512 => unsafe { slip_avx512(view, law, deps, first, tangential) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        Isa::Avx2 => unsafe { slip_avx2(view, law, deps, first, tangential) },
        // SAFETY: checked above.
        _ => unsafe { slip_body(view, law, deps, first, tangential) },
    }
}

/// # Safety
/// The CPU has AVX-512F; the pairs passed the view's check.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn slip_avx512<L: ContactLaw>(
    view: &PairView,
    law: &L,
    deps: &Matrix3<f64>,
    first: usize,
    tangential: Vec3sMut,
) {
    // SAFETY: the caller's promise
    unsafe { slip_body(view, law, deps, first, tangential) }
}

/// # Safety
/// The CPU has AVX2; the pairs passed the view's check.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn slip_avx2<L: ContactLaw>(
    view: &PairView,
    law: &L,
    deps: &Matrix3<f64>,
    first: usize,
    tangential: Vec3sMut,
) {
    // SAFETY: the caller's promise
    unsafe { slip_body(view, law, deps, first, tangential) }
}

/// # Safety
/// The pairs passed the view's check.
#[inline(always)]
unsafe fn slip_body<L: ContactLaw>(
    view: &PairView,
    law: &L,
    deps: &Matrix3<f64>,
    first: usize,
    tangential: Vec3sMut,
) {
    // the new forces of a block, one row of lanes per component (the lane
    // loop vectorizes when it writes these, not the forces in place; a pair
    // apart computes a stiffness too, and keeps its force)
    let [x, y, z] = tangential.into_components();
    // one length (Vec3sMut's promise); said again so that the lane loop
    // indexes y and z without bounds checks
    let (y, z) = (&mut y[..x.len()], &mut z[..x.len()]);
    let mut updated = [[0.0f64; BLOCK]; 3];
    for start in (0..x.len()).step_by(BLOCK) {
        let count = BLOCK.min(x.len() - start);
        let block = [
            &mut x[start..start + count],
            &mut y[start..start + count],
            &mut z[start..start + count],
        ];
        for lane in 0..count {
            let p = first + start + lane;
            let t = Vector3::new(block[0][lane], block[1][lane], block[2][lane]);
            // SAFETY: p is within the checked pairs (the caller's promise)
            let (l, r_star, delta) =
                unsafe { (view.branch(p), view.r_star(p), *view.delta.get_unchecked(p)) };
            let gained = t + pair_slip(&l, deps, law.tangential_stiffness(r_star, delta));
            let new = select3(delta > 0.0, &gained, &t);
            for c in 0..3 {
                updated[c][lane] = new[c];
            }
        }
        for (t, u) in block.into_iter().zip(&updated) {
            t.copy_from_slice(&u[..count]);
        }
    }
}

/// [`omega2_upper_bound`](crate::stability::omega2_upper_bound) of the
/// touching pairs (rad^2/s^2), to the bit: the largest of
/// [`omega2_bound_sums`].
pub fn omega2_bound<L: ContactLaw>(
    view: &PairView,
    law: &L,
    inv_mass: &[f64],
    inv_inertia: &[f64],
    rotations: bool,
) -> f64 {
    let (translation, rotation) = omega2_bound_sums(view, law, inv_mass, inv_inertia, rotations);
    crate::stability::largest_sum(&translation, &rotation)
}

/// Each particle's sums of the bound's terms over its touching pairs, for
/// its translation and its rotation, with the bits of
/// [`omega2_bound_sums`](crate::stability::omega2_bound_sums): each pair's
/// four terms in the operations of that function, then added to the sums
/// in list order. A pair apart adds +0.0, which leaves any sum as it is
/// but -0.0, and a sum from +0.0 never is -0.0. The time-step check runs
/// this on the caller (on the first step, after a rebuild or a raise of dt
/// past what the last check cleared, and every 128 steps); written contact
/// by contact through an iterator, its six square roots a pair in series
/// took about as long as a one-thread step.
pub fn omega2_bound_sums<L: ContactLaw>(
    view: &PairView,
    law: &L,
    inv_mass: &[f64],
    inv_inertia: &[f64],
    rotations: bool,
) -> (Vec<f64>, Vec<f64>) {
    let pairs = view.delta.len();
    view.check(&(0..pairs));
    let n = view.position.len();
    assert!(
        inv_mass.len() == n && inv_inertia.len() == n,
        "particle arrays disagree"
    );
    match (simd::active(), rotations) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has the features the copy was built for; checked above.
        (Isa::Avx512, true) => unsafe { bound_avx512::<true, L>(view, law, inv_mass, inv_inertia) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        (Isa::Avx512, false) => unsafe {
            bound_avx512::<false, L>(view, law, inv_mass, inv_inertia)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        (Isa::Avx2, true) => unsafe { bound_avx2::<true, L>(view, law, inv_mass, inv_inertia) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        (Isa::Avx2, false) => unsafe { bound_avx2::<false, L>(view, law, inv_mass, inv_inertia) },
        // SAFETY: checked above.
        (_, true) => unsafe { bound_body::<true, L>(view, law, inv_mass, inv_inertia) },
        // SAFETY: as above.
        (_, false) => unsafe { bound_body::<false, L>(view, law, inv_mass, inv_inertia) },
    }
}

/// # Safety
/// The CPU has AVX-512F; all pairs passed the view's check, and the mass
/// arrays have an entry per particle.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn bound_avx512<const ROTATIONS: bool, L: ContactLaw>(
    view: &PairView,
    law: &L,
    inv_mass: &[f64],
    inv_inertia: &[f64],
) -> (Vec<f64>, Vec<f64>) {
    // SAFETY: the caller's promise
    unsafe { bound_body::<ROTATIONS, L>(view, law, inv_mass, inv_inertia) }
}

/// # Safety
/// The CPU has AVX2; all pairs passed the view's check, and the mass arrays
/// have an entry per particle.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn bound_avx2<const ROTATIONS: bool, L: ContactLaw>(
    view: &PairView,
    law: &L,
    inv_mass: &[f64],
    inv_inertia: &[f64],
) -> (Vec<f64>, Vec<f64>) {
    // SAFETY: the caller's promise
    unsafe { bound_body::<ROTATIONS, L>(view, law, inv_mass, inv_inertia) }
}

/// # Safety
/// All pairs passed the view's check, and the mass arrays have an entry per
/// particle.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // lane loops index rows of lanes
unsafe fn bound_body<const ROTATIONS: bool, L: ContactLaw>(
    view: &PairView,
    law: &L,
    inv_mass: &[f64],
    inv_inertia: &[f64],
) -> (Vec<f64>, Vec<f64>) {
    let (nl, radius) = (view.neighbors, view.radius);
    let n = inv_mass.len();
    let pairs = view.delta.len();
    let mut translation = vec![0.0f64; n];
    let mut rotation = vec![0.0f64; n];
    // a block's inputs, one row of lanes each (gathered first, so that the
    // arithmetic runs on rows and vectorizes): the overlap, then the radius,
    // inverse mass and inverse inertia of i and of j
    let mut inputs = [[0.0f64; BLOCK]; 7];
    // its terms S_c sqrt(lambda_b), one row per block b (the translation of
    // i, of j, the rotation of i, of j); zeros for a pair apart
    let mut terms = [[0.0f64; BLOCK]; 4];
    for start in (0..pairs).step_by(BLOCK) {
        let count = BLOCK.min(pairs - start);
        for lane in 0..count {
            let p = start + lane;
            // SAFETY: p < pairs, and the pair's particles exist (the
            // caller's promise)
            unsafe {
                let i = *nl.pair_i.get_unchecked(p) as usize;
                let j = *nl.pair_j.get_unchecked(p) as usize;
                inputs[0][lane] = *view.delta.get_unchecked(p);
                inputs[1][lane] = *radius.get_unchecked(i);
                inputs[2][lane] = *radius.get_unchecked(j);
                inputs[3][lane] = *inv_mass.get_unchecked(i);
                inputs[4][lane] = *inv_mass.get_unchecked(j);
                inputs[5][lane] = *inv_inertia.get_unchecked(i);
                inputs[6][lane] = *inv_inertia.get_unchecked(j);
            }
        }
        for lane in 0..BLOCK {
            // (named one by one: the vectorizer takes only innermost loops)
            let (delta, ri, rj) = (inputs[0][lane], inputs[1][lane], inputs[2][lane]);
            let (mi, mj) = (inputs[3][lane], inputs[4][lane]);
            let (ii, ij) = (inputs[5][lane], inputs[6][lane]);
            let r_star = effective_radius(ri, rj);
            let (k_n, k_t) = (
                law.normal_stiffness(r_star, delta),
                law.tangential_stiffness(r_star, delta),
            );
            let k = k_n.max(k_t);
            let (ti, tj) = ((k * mi).sqrt(), (k * mj).sqrt());
            let (wi, wj) = if ROTATIONS {
                (
                    (k_t * ii).sqrt() * (ri - 0.5 * delta),
                    (k_t * ij).sqrt() * (rj - 0.5 * delta),
                )
            } else {
                (0.0, 0.0)
            };
            let s = ti + tj + wi + wj;
            let touching = delta > 0.0;
            let term = |t: f64| if touching { s * t } else { 0.0 };
            terms[0][lane] = term(ti);
            terms[1][lane] = term(tj);
            terms[2][lane] = term(wi);
            terms[3][lane] = term(wj);
        }
        for lane in 0..count {
            let p = start + lane;
            // SAFETY: as above
            unsafe {
                let i = *nl.pair_i.get_unchecked(p) as usize;
                let j = *nl.pair_j.get_unchecked(p) as usize;
                *translation.get_unchecked_mut(i) += terms[0][lane];
                *translation.get_unchecked_mut(j) += terms[1][lane];
                *rotation.get_unchecked_mut(i) += terms[2][lane];
                *rotation.get_unchecked_mut(j) += terms[3][lane];
            }
        }
    }
    (translation, rotation)
}

#[cfg(test)]
mod tests {
    //! Each pass against its per-pair formula applied pair by pair with
    //! branches (the way the engine did it before), bit for bit, on every
    //! instruction set this CPU has, over uneven ranges.
    use super::*;
    use crate::contact::{HertzMindlin, TangentialVariant};
    use crate::rng::SplitMix64;
    use crate::simd::{LIMIT_TEST_LOCK, detected, set_isa_limit};
    use crate::soa::Vec3s;
    use crate::stability::{self, BoundContact, omega2_upper_bound};
    use crate::stress::pair_stress;

    struct Scene {
        cell: Cell,
        position: Vec<Vector3<f64>>,
        radius: Vec<f64>,
        nl: NeighborList,
        delta: Vec<f64>,
        output: Vec<PairOutput>,
        tangential: Vec<Vector3<f64>>,
    }

    /// Random spheres in a sheared cell, with random forces on the pairs and
    /// a third of them apart.
    fn scene(seed: u64) -> Scene {
        let mut rng = SplitMix64::new(seed);
        let r0 = 1e-4;
        let n = 500;
        let mut h = Matrix3::identity() * (13.0 * r0);
        h[(0, 1)] = 2.5 * r0;
        h[(1, 2)] = -1.5 * r0;
        let cell = Cell::new(h).unwrap();
        let position: Vec<_> = (0..n)
            .map(|_| Vector3::new(rng.uniform(), rng.uniform(), rng.uniform()))
            .collect();
        let radius: Vec<f64> = (0..n).map(|_| r0 * (0.8 + 0.4 * rng.uniform())).collect();
        let nl = NeighborList::build(&cell, &position, &radius, 0.2 * r0).unwrap();
        let mut v =
            || Vector3::new(rng.uniform(), rng.uniform(), rng.uniform()) - Vector3::repeat(0.5);
        let mut delta = Vec::new();
        let mut output = Vec::new();
        let mut tangential = Vec::new();
        for q in 0..nl.len() {
            let (f, lever, t) = (v(), v(), v() * 1e-2);
            let d = match q % 3 {
                _ if q == 77 => f64::NAN,
                0 => 0.0,
                _ => 1e-7 * (1.0 + f.x),
            };
            delta.push(d);
            output.push(PairOutput { force: f, lever });
            tangential.push(if d > 0.0 { t } else { Vector3::zeros() });
        }
        Scene {
            cell,
            position,
            radius,
            nl,
            delta,
            output,
            tangential,
        }
    }

    fn view(s: &Scene) -> PairView<'_> {
        PairView {
            cell: &s.cell,
            position: &s.position,
            radius: &s.radius,
            neighbors: &s.nl,
            delta: &s.delta,
        }
    }

    fn branch(s: &Scene, p: usize) -> Vector3<f64> {
        let (i, j) = (s.nl.pair_i[p] as usize, s.nl.pair_j[p] as usize);
        s.cell.branch(&s.position[i], &s.position[j])
    }

    fn bits(m: &Matrix3<f64>) -> Vec<u64> {
        m.iter().map(|x| x.to_bits()).collect()
    }

    fn isas() -> Vec<Isa> {
        Isa::ALL.into_iter().filter(|&i| i <= detected()).collect()
    }

    #[test]
    fn stress_sums_have_the_bits_of_the_pair_by_pair_sum() {
        for seed in 1..4 {
            let s = scene(seed);
            assert!(s.nl.len() > 1000);
            let ranges = [0..s.nl.len(), 0..1, 5..70, 64..128, 100..s.nl.len() - 3];
            for frictional in [true, false] {
                for range in ranges.clone() {
                    let mut expected = StressSums::default();
                    for p in range.clone() {
                        if s.delta[p] > 0.0 || s.delta[p].is_nan() {
                            expected = expected
                                + pair_stress(&branch(&s, p), &s.output[p].force, frictional);
                        } else {
                            expected = expected + StressSums::default();
                        }
                    }
                    let _only_us = LIMIT_TEST_LOCK.lock().unwrap_or_else(|e| e.into_inner());
                    for isa in isas() {
                        set_isa_limit(isa);
                        let got = stress_sums(&view(&s), &s.output, range.clone(), frictional);
                        set_isa_limit(Isa::Avx512);
                        assert_eq!(bits(&got.0), bits(&expected.0), "{isa:?} {range:?}");
                        assert_eq!(bits(&got.1), bits(&expected.1), "{isa:?} {range:?}");
                    }
                    if range.len() > 100 && frictional {
                        assert!(expected.1.norm() > 0.0 && expected.0.norm() > 0.0);
                    }
                }
            }
        }
    }

    /// Each particle's sums, and their largest, on every instruction set,
    /// over whole lists (whose last blocks are partial) and the first 1, 63,
    /// 64, 65 and 130 pairs; unlike masses and inertias show a mixed-up
    /// index, and the NaN overlap of pair 77 would turn its particles' sums
    /// to NaN if it counted as touching.
    #[test]
    fn the_stability_bound_has_the_bits_of_the_contact_by_contact_one() {
        let frictional = HertzMindlin {
            e_star: 3.5e10,
            g_star: 1.5e10,
            friction: 0.5,
            damping: None,
            variant: TangentialVariant::Rescale,
        };
        let frictionless = HertzMindlin {
            friction: 0.0,
            ..frictional
        };
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for seed in 1..4 {
            let whole = scene(seed);
            let mut rng = SplitMix64::new(seed + 100);
            let inv_mass: Vec<f64> = (0..whole.radius.len())
                .map(|_| 1e8 * (0.5 + rng.uniform()))
                .collect();
            let inv_inertia: Vec<f64> = inv_mass
                .iter()
                .map(|m| m * 1e9 * (0.5 + rng.uniform()))
                .collect();
            for pairs in [whole.nl.len(), 1, 63, 64, 65, 130] {
                let mut nl = whole.nl.clone();
                nl.pair_i.truncate(pairs);
                nl.pair_j.truncate(pairs);
                let delta = &whole.delta[..pairs];
                let view = PairView {
                    neighbors: &nl,
                    delta,
                    ..view(&whole)
                };
                for (law, rotations) in [(frictional, true), (frictionless, false)] {
                    let touching = (0..pairs).filter(|&p| delta[p] > 0.0).map(|p| {
                        let (i, j) = (nl.pair_i[p] as usize, nl.pair_j[p] as usize);
                        let r_star = effective_radius(whole.radius[i], whole.radius[j]);
                        BoundContact {
                            i: i as u32,
                            j: j as u32,
                            arm_i: whole.radius[i] - 0.5 * delta[p],
                            arm_j: whole.radius[j] - 0.5 * delta[p],
                            k_n: law.normal_stiffness(r_star, delta[p]),
                            k_t: law.tangential_stiffness(r_star, delta[p]),
                        }
                    });
                    let (t, r) = stability::omega2_bound_sums(
                        touching.clone(),
                        &inv_mass,
                        &inv_inertia,
                        rotations,
                    );
                    let largest = omega2_upper_bound(touching, &inv_mass, &inv_inertia, rotations);
                    // (pair 0 is apart: one pair has no touching contact)
                    assert!(largest.is_finite() && (pairs == 1 || largest > 0.0));
                    assert!(t.iter().chain(&r).all(|x| x.is_finite()));
                    let _only_us = LIMIT_TEST_LOCK.lock().unwrap_or_else(|e| e.into_inner());
                    for isa in isas() {
                        set_isa_limit(isa);
                        let got =
                            omega2_bound_sums(&view, &law, &inv_mass, &inv_inertia, rotations);
                        let got_largest =
                            omega2_bound(&view, &law, &inv_mass, &inv_inertia, rotations);
                        set_isa_limit(Isa::Avx512);
                        let what = format!("{isa:?}, seed {seed}, {pairs} pairs");
                        assert_eq!(bits(&got.0), bits(&t), "translation, {what}");
                        assert_eq!(bits(&got.1), bits(&r), "rotation, {what}");
                        assert_eq!(got_largest.to_bits(), largest.to_bits(), "{what}");
                    }
                }
            }
        }
    }

    #[test]
    fn affine_slip_has_the_bits_of_the_pair_by_pair_update() {
        let law = HertzMindlin {
            e_star: 3.5e10,
            g_star: 1.5e10,
            friction: 0.5,
            damping: None,
            variant: TangentialVariant::Rescale,
        };
        let deps = Matrix3::new(1e-6, 2e-7, -3e-7, 0.0, -2e-6, 5e-7, 1e-7, 0.0, 4e-7);
        for seed in 1..4 {
            let s = scene(seed);
            let mut expected = s.tangential.clone();
            for (p, t) in expected.iter_mut().enumerate() {
                if s.delta[p] > 0.0 {
                    let (i, j) = (s.nl.pair_i[p] as usize, s.nl.pair_j[p] as usize);
                    let r_star = effective_radius(s.radius[i], s.radius[j]);
                    let k_t = law.tangential_stiffness(r_star, s.delta[p]);
                    *t += pair_slip(&branch(&s, p), &deps, k_t);
                }
            }
            let _only_us = LIMIT_TEST_LOCK.lock().unwrap_or_else(|e| e.into_inner());
            for isa in isas() {
                // in uneven pieces, as the engine's parallel tasks cut them
                let mut components: Vec3s = s.tangential.iter().copied().collect();
                set_isa_limit(isa);
                let mut first = 0;
                while first < components.len() {
                    let end = (first + 97).min(components.len());
                    add_affine_slip(
                        &view(&s),
                        &law,
                        &deps,
                        first,
                        components.slice_mut(first..end),
                    );
                    first = end;
                }
                set_isa_limit(Isa::Avx512);
                let got: Vec<_> = (0..components.len()).map(|p| components.get(p)).collect();
                let changed = (0..got.len())
                    .filter(|&p| got[p] != s.tangential[p])
                    .count();
                assert!(changed > s.nl.len() / 2, "{changed}");
                for p in 0..got.len() {
                    let (a, b) = (got[p], expected[p]);
                    assert_eq!(
                        [a.x.to_bits(), a.y.to_bits(), a.z.to_bits()],
                        [b.x.to_bits(), b.y.to_bits(), b.z.to_bits()],
                        "{isa:?} pair {p}"
                    );
                }
            }
        }
    }

    #[test]
    #[should_panic(expected = "a neighbour pair names particle 500 of 500")]
    fn a_pair_naming_a_missing_particle_is_refused_before_any_load() {
        let mut s = scene(1);
        s.nl.pair_j[3] = s.position.len() as u32;
        stress_sums(&view(&s), &s.output, 0..10, true);
    }

    #[test]
    fn the_per_pair_formulas_are_the_physics() {
        // stress terms: normal plus tangential is F (x) l, the normal part is
        // (F . n) n (x) l, the tangential part has no component along n
        let mut rng = SplitMix64::new(9);
        let mut v =
            || Vector3::new(rng.uniform(), rng.uniform(), rng.uniform()) - Vector3::repeat(0.5);
        for _ in 0..100 {
            let (l, f) = (v() * 2e-4, v());
            let n = l.normalize();
            let s = pair_stress(&l, &f, true);
            let whole = f * l.transpose();
            assert!((s.0 + s.1 - whole).norm() <= 1e-14 * whole.norm());
            let along_n = (n.transpose() * s.0).transpose();
            assert!((along_n - l * f.dot(&n)).norm() <= 1e-14 * whole.norm());
            assert!((n.transpose() * s.1).norm() <= 1e-14 * whole.norm());
            assert_eq!(pair_stress(&l, &f, false).0, whole);
        }
        // affine slip: simple shear dEps_xy = g of a pair along y slides j
        // along x by g L; one along x has no tangential part
        let (g, len, k_t) = (1e-6, 2e-4, 3e5);
        let mut deps = Matrix3::zeros();
        deps[(0, 1)] = g;
        let slip = pair_slip(&Vector3::new(0.0, len, 0.0), &deps, k_t);
        assert!((slip - Vector3::new(k_t * g * len, 0.0, 0.0)).norm() <= 1e-12 * k_t * g * len);
        assert_eq!(
            pair_slip(&Vector3::new(len, 0.0, 0.0), &deps, k_t),
            Vector3::zeros()
        );
    }
}
