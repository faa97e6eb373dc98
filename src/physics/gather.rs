//! Gathering the pair outputs onto the particles: each particle adds the
//! forces of the pairs it is first in, then subtracts those of the pairs it is
//! second in, each in list order, and adds the torques in the same order.
//! That order is fixed by the neighbour list alone, so the sums do not depend
//! on the thread count.
//!
//! One particle at a time, the two loops end after a varying number of
//! pairs, and most loop ends are mispredicted branches. On CPUs with
//! AVX-512, eight consecutive particles are summed together instead, one per
//! vector lane, in lockstep: a [`GatherPlan`] lists each group's pairs step by
//! step, a lane whose particle has no pair left is masked off, and so every
//! lane does exactly the adds of the one-at-a-time loop, in its order, and
//! gives its bits (the test below and `tests/engine.rs` check it).

use super::kernel::PairOutput;
use super::neighbor::NeighborList;
use super::simd::{self, Isa};
use nalgebra::Vector3;

/// Particles summed together, one per AVX-512 lane of doubles.
const GROUP: usize = 8;

/// The pairs of each group of [`GROUP`] consecutive particles, step by step:
/// at step m, lane l holds the m-th pair of particle `GROUP g + l` (its
/// first-particle pairs in list order, then its second-particle pairs).
/// Built from a neighbour list, for the list of that build only.
#[derive(Debug, Clone, Default)]
pub struct GatherPlan {
    /// The list it was built for: its build count and sizes.
    builds: u64,
    particles: usize,
    pairs: usize,
    /// Steps of group g: `group_steps[g]..group_steps[g + 1]`.
    group_steps: Vec<u32>,
    /// Per step, per lane: the pair (0 where the lane is masked off).
    pair: Vec<[i32; GROUP]>,
    /// Per step: the lanes that add the pair's force (their particle is its
    /// first) and the lanes that subtract it (second).
    adds: Vec<u8>,
    subtracts: Vec<u8>,
}

impl GatherPlan {
    pub fn build(nl: &NeighborList) -> Self {
        let n = nl.first.len() - 1;
        // the kernel below addresses pair q's record at 6 q doubles
        assert!(
            nl.len() <= i32::MAX as usize / 6,
            "too many pairs for 32-bit gather offsets"
        );
        let groups = n.div_ceil(GROUP);
        let mut plan = Self {
            builds: nl.builds,
            particles: n,
            pairs: nl.len(),
            group_steps: Vec::with_capacity(groups + 1),
            ..Self::default()
        };
        plan.group_steps.push(0);
        for g in 0..groups {
            let members = g * GROUP..((g + 1) * GROUP).min(n);
            let firsts = |i: usize| nl.first[i] as usize..nl.first[i + 1] as usize;
            let seconds =
                |i: usize| &nl.second_pairs[nl.second[i] as usize..nl.second[i + 1] as usize];
            let steps = members
                .clone()
                .map(|i| firsts(i).len() + seconds(i).len())
                .max()
                .unwrap_or(0);
            let base = plan.pair.len();
            plan.pair.resize(base + steps, [0; GROUP]);
            plan.adds.resize(base + steps, 0);
            plan.subtracts.resize(base + steps, 0);
            for (l, i) in members.enumerate() {
                let bit = 1u8 << l;
                let ordered = firsts(i)
                    .map(|q| (q, true))
                    .chain(seconds(i).iter().map(|&q| (q as usize, false)));
                for (m, (q, first)) in ordered.enumerate() {
                    plan.pair[base + m][l] = q as i32;
                    if first {
                        plan.adds[base + m] |= bit;
                    } else {
                        plan.subtracts[base + m] |= bit;
                    }
                }
            }
            plan.group_steps.push(plan.pair.len() as u32);
        }
        plan
    }

    /// Whether this is the plan of `nl`'s current build.
    pub fn is_for(&self, nl: &NeighborList) -> bool {
        self.builds == nl.builds
            && self.particles + 1 == nl.first.len()
            && self.pairs == nl.len()
            && self.group_steps.len() == self.particles.div_ceil(GROUP) + 1
    }

    /// Heap bytes held.
    pub fn bytes(&self) -> usize {
        self.group_steps.capacity() * 4
            + self.pair.capacity() * 4 * GROUP
            + self.adds.capacity()
            + self.subtracts.capacity()
    }
}

/// What a gather reads.
pub struct Pairs<'a> {
    pub neighbors: &'a NeighborList,
    /// The plan of `neighbors` (see [`GatherPlan::is_for`]); only the AVX-512
    /// copy reads it.
    pub plan: &'a GatherPlan,
    pub output: &'a [PairOutput],
    /// Overlap of each pair (m): the torque's lever arm is R - delta/2.
    pub delta: &'a [f64],
    pub radius: &'a [f64],
}

/// Net force (and with `FRICTIONAL`, torque) of particles
/// `first..first + force.len()`, into `force` and `torque`. `first` is a
/// multiple of the group size.
pub fn gather_sums<const FRICTIONAL: bool>(
    pairs: &Pairs,
    first: usize,
    force: &mut [Vector3<f64>],
    torque: &mut [Vector3<f64>],
) {
    let nl = pairs.neighbors;
    let end = first + force.len();
    assert!(
        first.is_multiple_of(GROUP)
            && torque.len() == force.len()
            && end < nl.first.len()
            && pairs.radius.len() + 1 == nl.first.len()
            && pairs.output.len() == nl.len()
            && pairs.delta.len() == nl.len(),
        "gather inputs disagree with the neighbour list"
    );
    match simd::active() {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => {
            assert!(pairs.plan.is_for(nl), "a gather plan for another list");
            // SAFETY: the CPU has AVX-512F; the plan is the list's, so its
            // pair indices are < the pair count, and its groups cover the
            // particles (checked above)
            unsafe { sums_avx512::<FRICTIONAL>(pairs, first, force, torque) }
        }
        _ => sums_scalar::<FRICTIONAL>(pairs, first, force, torque),
    }
}

/// One particle at a time: the order every copy follows.
fn sums_scalar<const FRICTIONAL: bool>(
    pairs: &Pairs,
    first: usize,
    force: &mut [Vector3<f64>],
    torque: &mut [Vector3<f64>],
) {
    let Pairs {
        neighbors: nl,
        output: out,
        delta,
        radius,
        ..
    } = *pairs;
    for k in 0..force.len() {
        let i = first + k;
        let mut fi = Vector3::zeros();
        let mut ti = Vector3::zeros();
        let r = radius[i];
        let firsts = nl.first[i] as usize..nl.first[i + 1] as usize;
        for (o, &d) in out[firsts.clone()].iter().zip(&delta[firsts]) {
            fi += o.force;
            if FRICTIONAL {
                ti += o.lever * (r - 0.5 * d);
            }
        }
        for &q in &nl.second_pairs[nl.second[i] as usize..nl.second[i + 1] as usize] {
            let q = q as usize;
            fi -= out[q].force;
            if FRICTIONAL {
                ti += out[q].lever * (r - 0.5 * delta[q]);
            }
        }
        force[k] = fi;
        if FRICTIONAL {
            torque[k] = ti;
        }
    }
}

/// Eight particles at a time, one per lane (see the module's comment).
///
/// # Safety
/// The CPU has AVX-512F; `pairs.plan` is the plan of `pairs.neighbors`, and
/// `output` and `delta` hold one entry per pair of it.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn sums_avx512<const FRICTIONAL: bool>(
    pairs: &Pairs,
    first: usize,
    force: &mut [Vector3<f64>],
    torque: &mut [Vector3<f64>],
) {
    use std::arch::x86_64::*;
    let plan = pairs.plan;
    // PairOutput is 6 doubles: force, then lever
    const _: () = assert!(std::mem::size_of::<PairOutput>() == 48);
    let out = pairs.output.as_ptr() as *const f64;
    let delta = pairs.delta.as_ptr();
    for start in (0..force.len()).step_by(GROUP) {
        let valid = GROUP.min(force.len() - start);
        let g = (first + start) / GROUP;
        let lanes: __mmask8 = ((1u16 << valid) - 1) as u8;
        // SAFETY: AVX-512F; the radii of particles first + start.. (lanes
        // beyond `valid` are not loaded); the plan's offsets index pairs
        // of the list and its masks leave the others off
        unsafe {
            let radius = _mm512_maskz_loadu_pd(lanes, pairs.radius.as_ptr().add(first + start));
            let half = _mm512_set1_pd(0.5);
            let mut f = [_mm512_setzero_pd(); 3];
            let mut t = [_mm512_setzero_pd(); 3];
            let steps = plan.group_steps[g] as usize..plan.group_steps[g + 1] as usize;
            for m in steps {
                let q = _mm256_loadu_si256(plan.pair[m].as_ptr() as *const __m256i);
                let (adds, subtracts) = (plan.adds[m], plan.subtracts[m]);
                let on = adds | subtracts;
                let q6 = _mm256_slli_epi32::<1>(_mm256_add_epi32(_mm256_add_epi32(q, q), q));
                for (c, fc) in f.iter_mut().enumerate() {
                    let offset = _mm256_add_epi32(q6, _mm256_set1_epi32(c as i32));
                    let x = _mm512_mask_i32gather_pd::<8>(_mm512_setzero_pd(), on, offset, out);
                    *fc = _mm512_mask_add_pd(*fc, adds, *fc, x);
                    *fc = _mm512_mask_sub_pd(*fc, subtracts, *fc, x);
                }
                if FRICTIONAL {
                    let d = _mm512_mask_i32gather_pd::<8>(_mm512_setzero_pd(), on, q, delta);
                    // R - 0.5 delta, as the scalar loop computes it
                    let arm = _mm512_sub_pd(radius, _mm512_mul_pd(half, d));
                    for (c, tc) in t.iter_mut().enumerate() {
                        let offset = _mm256_add_epi32(q6, _mm256_set1_epi32(3 + c as i32));
                        let x = _mm512_mask_i32gather_pd::<8>(_mm512_setzero_pd(), on, offset, out);
                        *tc = _mm512_mask_add_pd(*tc, on, *tc, _mm512_mul_pd(x, arm));
                    }
                }
            }
            let mut lanes_of = [[0.0f64; GROUP]; 6];
            for c in 0..3 {
                _mm512_storeu_pd(lanes_of[c].as_mut_ptr(), f[c]);
                _mm512_storeu_pd(lanes_of[3 + c].as_mut_ptr(), t[c]);
            }
            for l in 0..valid {
                force[start + l] = Vector3::new(lanes_of[0][l], lanes_of[1][l], lanes_of[2][l]);
                if FRICTIONAL {
                    torque[start + l] =
                        Vector3::new(lanes_of[3][l], lanes_of[4][l], lanes_of[5][l]);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::cell::Cell;
    use crate::physics::rng::SplitMix64;
    use crate::physics::simd::{LIMIT_TEST_LOCK, detected, set_isa_limit};

    /// Sums of every copy this CPU has, bit for bit, for random outputs on a
    /// random list (particles with no pair, an uneven last group, chunks
    /// starting at group boundaries).
    #[test]
    fn every_copy_sums_in_the_same_order() {
        let _lock = LIMIT_TEST_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        let mut rng = SplitMix64::new(3);
        let n = 203;
        let cell = Cell::cubic(10.0).unwrap();
        let position: Vec<Vector3<f64>> = (0..n)
            .map(|_| Vector3::new(rng.uniform(), rng.uniform(), rng.uniform()))
            .collect();
        let radius: Vec<f64> = (0..n).map(|_| 0.5 + 0.5 * rng.uniform()).collect();
        let nl = NeighborList::build(&cell, &position, &radius, 0.2).unwrap();
        let empty =
            (0..n).filter(|&i| nl.first[i] == nl.first[i + 1] && nl.second[i] == nl.second[i + 1]);
        assert!(empty.count() > 0 && nl.len() > n, "{} pairs", nl.len());
        let mut v = || (rng.uniform() - 0.5) * [1.0, 1e-9, 1e6][(rng.uniform() * 3.0) as usize];
        let output: Vec<PairOutput> = (0..nl.len())
            .map(|_| PairOutput {
                force: Vector3::new(v(), v(), v()),
                lever: Vector3::new(v(), v(), v()),
            })
            .collect();
        let delta: Vec<f64> = (0..nl.len()).map(|_| 1e-3 * rng.uniform()).collect();
        let plan = GatherPlan::build(&nl);
        assert!(plan.is_for(&nl));
        let pairs = Pairs {
            neighbors: &nl,
            plan: &plan,
            output: &output,
            delta: &delta,
            radius: &radius,
        };
        let sums = |frictional: bool| {
            let mut force = vec![Vector3::repeat(f64::NAN); n];
            let mut torque = vec![Vector3::zeros(); n];
            // in uneven pieces, each starting at a group boundary
            let mut first = 0;
            for len in [16, 8, 72, n - 96] {
                let (f, t) = (
                    &mut force[first..first + len],
                    &mut torque[first..first + len],
                );
                if frictional {
                    gather_sums::<true>(&pairs, first, f, t);
                } else {
                    gather_sums::<false>(&pairs, first, f, t);
                }
                first += len;
            }
            let bits: Vec<u64> = force
                .iter()
                .chain(&torque)
                .flat_map(|x| x.iter().map(|c| c.to_bits()))
                .collect();
            bits
        };
        for frictional in [true, false] {
            set_isa_limit(Isa::Baseline);
            let reference = sums(frictional);
            for isa in Isa::ALL
                .into_iter()
                .filter(|&i| i > Isa::Baseline && i <= detected())
            {
                set_isa_limit(isa);
                assert!(
                    sums(frictional) == reference,
                    "{} frictional {frictional}",
                    isa.name()
                );
            }
            set_isa_limit(Isa::Avx512);
        }
    }
}
