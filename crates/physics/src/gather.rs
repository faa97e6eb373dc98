//! Gathering the pair outputs onto the particles: each particle adds the
//! forces of the pairs it is first in, then subtracts those of the pairs it is
//! second in, each in list order, and adds the torques in the same order.
//! That order is fixed by the neighbour list alone, so the sums do not depend
//! on the thread count.
//!
//! One particle at a time, the two loops end after a varying number of
//! pairs, and most loop ends are mispredicted branches. With AVX-512,
//! eight consecutive particles are summed together instead, one per vector
//! lane, in lockstep: a [`GatherPlan`] lists each group's pairs step by
//! step, a lane whose particle has no pair left is masked off, and so every
//! lane does exactly the adds of the one-at-a-time loop, in its order, and
//! gives its bits (the test below and `tests/engine.rs` check it). With
//! AVX2 only, whose gathers are loads lane by lane, the lockstep cost more
//! than it saved: that copy takes one particle at a time, each 3-vector in
//! one register ([`gather_and_kick_triples`]). The second half kick of
//! velocity Verlet follows the sums in the same pass, while they are in
//! registers.

use super::kernel::PairOutput;
use super::neighbor::NeighborList;
use super::simd::{self, Isa};
#[cfg(target_arch = "x86_64")]
use super::simd::{Avx2, Avx512, Lanes};
use nalgebra::Vector3;

/// Particles summed together: one AVX-512 register of doubles.
pub(crate) const GROUP: usize = 8;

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
        // the lane copies address pair q's record at 6 q doubles, and
        // loads without bounds checks what the plan names: every pair
        // number it copies must be one of the list's
        assert!(
            nl.len() <= i32::MAX as usize / 6,
            "too many pairs for 32-bit gather offsets"
        );
        let pairs = nl.len();
        assert!(
            nl.first.windows(2).all(|w| w[0] <= w[1])
                && nl.first.last().is_some_and(|&e| e as usize == pairs)
                && nl.second.len() == nl.first.len()
                && nl.second.windows(2).all(|w| w[0] <= w[1])
                && nl
                    .second
                    .last()
                    .is_some_and(|&e| e as usize == nl.second_pairs.len())
                && nl.second_pairs.iter().all(|&q| (q as usize) < pairs),
            "a neighbour list whose offsets or pair numbers are out of range"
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
    /// The plan of `neighbors` (see [`GatherPlan::is_for`]) where the
    /// AVX-512 copy runs; only it reads the plan.
    pub plan: &'a GatherPlan,
    pub output: &'a [PairOutput],
    /// Overlap of each pair (m): the torque's lever arm is R - delta/2.
    pub delta: &'a [f64],
    pub radius: &'a [f64],
}

/// The second half kick of velocity Verlet: v <- v + F (inv_mass dt/2) and,
/// with friction, w <- w + T (inv_inertia dt/2).
pub struct Kick<'a> {
    /// dt/2 (s).
    pub half_dt: f64,
    pub inv_mass: &'a [f64],
    pub inv_inertia: &'a [f64],
}

/// The particles one task owns, `first..first + force.len()`: their net
/// force and torque (written), velocity and spin (kicked).
pub struct ParticlesMut<'a> {
    pub force: &'a mut [Vector3<f64>],
    pub torque: &'a mut [Vector3<f64>],
    pub velocity: &'a mut [Vector3<f64>],
    pub spin: &'a mut [Vector3<f64>],
}

/// Net force (and with `FRICTIONAL`, torque) of particles
/// `first..first + p.force.len()`, then the kick. `first` is a multiple of
/// the group size. Returns the first particle whose force, velocity or spin
/// is not finite (NaN and inf propagate through the sums).
pub fn gather_and_kick<const FRICTIONAL: bool>(
    pairs: &Pairs,
    kick: &Kick,
    first: usize,
    p: ParticlesMut,
) -> Option<usize> {
    let nl = pairs.neighbors;
    let len = p.force.len();
    let end = first + len;
    assert!(
        first.is_multiple_of(GROUP)
            && [p.torque.len(), p.velocity.len(), p.spin.len()]
                .iter()
                .all(|&n| n == len)
            && end < nl.first.len()
            && pairs.radius.len() + 1 == nl.first.len()
            && kick.inv_mass.len() >= end
            && kick.inv_inertia.len() >= end
            && pairs.output.len() == nl.len()
            && pairs.delta.len() == nl.len(),
        "gather inputs disagree with the neighbour list"
    );
    let isa = simd::active();
    if isa == Isa::Avx512 {
        assert!(pairs.plan.is_for(nl), "a gather plan for another list");
    }
    // SAFETY (both lane copies): the lanes exist, so the CPU has their
    // features; the plan is the list's, so its pair indices are < the pair
    // count, and its groups cover the particles (checked above)
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe {
            gather_and_kick_avx512::<FRICTIONAL>(Avx512::new().unwrap(), pairs, kick, first, p)
        },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe {
            gather_and_kick_triples::<FRICTIONAL>(Avx2::new().unwrap(), pairs, kick, first, p)
        },
        _ => {
            sums_scalar::<FRICTIONAL>(pairs, first, p.force, p.torque);
            kick_scalar::<FRICTIONAL>(kick, first, p, 0..len)
        }
    }
}

/// The kick of particles `range` of a task's, one at a time; the first not
/// finite.
fn kick_scalar<const FRICTIONAL: bool>(
    kick: &Kick,
    first: usize,
    p: ParticlesMut,
    range: std::ops::Range<usize>,
) -> Option<usize> {
    let mut bad = None;
    for k in range {
        let i = first + k;
        p.velocity[k] += p.force[k] * (kick.inv_mass[i] * kick.half_dt);
        if FRICTIONAL {
            p.spin[k] += p.torque[k] * (kick.inv_inertia[i] * kick.half_dt);
        }
        if bad.is_none() && !finite::<FRICTIONAL>(&p, k) {
            bad = Some(i);
        }
    }
    bad
}

/// Whether particle k's force, velocity and (with friction) spin are finite:
/// their sum is (spins only change with torques, so can only turn
/// non-finite with them).
#[inline(always)]
fn finite<const FRICTIONAL: bool>(p: &ParticlesMut, k: usize) -> bool {
    if FRICTIONAL {
        (p.force[k].sum() + p.velocity[k].sum() + p.spin[k].sum()).is_finite()
    } else {
        (p.force[k].sum() + p.velocity[k].sum()).is_finite()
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

/// A group of [`GROUP`] particles at a time, one per lane, in `GROUP /
/// V::N` registers of lanes (see the module's comment); a whole group's sums
/// are transposed to the particle arrays' layout in registers and kicked
/// there, a last short group is kicked one particle at a time.
///
/// # Safety
/// `pairs.plan` is the plan of `pairs.neighbors`, `output` and `delta` hold
/// one entry per pair of it, and the particle arrays hold the task's
/// particles (checked by [`gather_and_kick`]).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn gather_and_kick_lanes<V: Lanes, const FRICTIONAL: bool>(
    lanes: V,
    pairs: &Pairs,
    kick: &Kick,
    first: usize,
    p: ParticlesMut,
) -> Option<usize> {
    let plan = pairs.plan;
    let n = V::N;
    // registers per group: 1 with AVX-512, 2 with AVX2
    let regs = GROUP / n;
    const MAX_REGS: usize = 2;
    assert!(regs * n == GROUP && regs <= MAX_REGS);
    let all_on = (1u32 << n) - 1;
    // PairOutput is 6 doubles: force, then lever
    const _: () = assert!(std::mem::size_of::<PairOutput>() == 48);
    let out = pairs.output.as_ptr() as *const f64;
    let delta = pairs.delta.as_ptr();
    let len = p.force.len();
    let mut bad = None;
    let zero = lanes.splat(0.0);
    let half = lanes.splat(0.5);
    for start in (0..len).step_by(GROUP) {
        let valid = GROUP.min(len - start);
        let g = (first + start) / GROUP;
        let i0 = first + start;
        // SAFETY: the plan's offsets index pairs of the list (lanes off a
        // step's masks name pair 0, which exists where a step does); a whole
        // group's 24 doubles of each particle array exist
        unsafe {
            // the group's radii (0 beyond the last particle)
            let mut radii = [0.0f64; GROUP];
            radii[..valid].copy_from_slice(&pairs.radius[i0..i0 + valid]);
            let mut radius = [zero; MAX_REGS];
            for (h, r) in radius.iter_mut().enumerate().take(regs) {
                *r = lanes.load(radii.as_ptr().add(h * n));
            }
            let mut f = [[zero; 3]; MAX_REGS];
            let mut t = [[zero; 3]; MAX_REGS];
            let steps = plan.group_steps[g] as usize..plan.group_steps[g + 1] as usize;
            for m in steps {
                for h in 0..regs {
                    let q = lanes.load_index(plan.pair[m].as_ptr().add(h * n));
                    let adds = (plan.adds[m] as u32 >> (h * n)) & all_on;
                    let subtracts = (plan.subtracts[m] as u32 >> (h * n)) & all_on;
                    let on = lanes.mask(adds | subtracts);
                    let (adds, subtracts) = (lanes.mask(adds), lanes.mask(subtracts));
                    for (c, fc) in f[h].iter_mut().enumerate() {
                        let x = lanes.gather_where(on, out, lanes.scale_index(q, 6, c as i32));
                        *fc = lanes.add_where(adds, *fc, x);
                        *fc = lanes.sub_where(subtracts, *fc, x);
                    }
                    if FRICTIONAL {
                        let d = lanes.gather_where(on, delta, q);
                        // R - 0.5 delta, as the scalar loop computes it
                        let arm = lanes.sub(radius[h], lanes.mul(half, d));
                        for (c, tc) in t[h].iter_mut().enumerate() {
                            let offset = lanes.scale_index(q, 6, 3 + c as i32);
                            let x = lanes.gather_where(on, out, offset);
                            *tc = lanes.add_where(on, *tc, lanes.mul(x, arm));
                        }
                    }
                }
            }
            if valid < GROUP {
                let mut lanes_of = [[0.0f64; GROUP]; 6];
                for h in 0..regs {
                    for c in 0..3 {
                        lanes.store(lanes_of[c].as_mut_ptr().add(h * n), f[h][c]);
                        lanes.store(lanes_of[3 + c].as_mut_ptr().add(h * n), t[h][c]);
                    }
                }
                let lane = |c: usize, l: usize| {
                    Vector3::new(lanes_of[c][l], lanes_of[c + 1][l], lanes_of[c + 2][l])
                };
                for (l, force) in p.force[start..].iter_mut().enumerate() {
                    *force = lane(0, l);
                }
                if FRICTIONAL {
                    for (l, torque) in p.torque[start..].iter_mut().enumerate() {
                        *torque = lane(3, l);
                    }
                }
                let rest = ParticlesMut {
                    force: &mut *p.force,
                    torque: &mut *p.torque,
                    velocity: &mut *p.velocity,
                    spin: &mut *p.spin,
                };
                let tail_bad = kick_scalar::<FRICTIONAL>(kick, first, rest, start..len);
                return bad.or(tail_bad);
            }
            // the kick, element by element in the arrays' layout: v + F m,
            // register h covering particles h n.. of the group
            let mut ok = true;
            for h in 0..regs {
                let (k0, i) = (start + h * n, first + start + h * n);
                ok &= kick_group(
                    lanes,
                    f[h],
                    p.velocity,
                    p.force,
                    k0,
                    kick.inv_mass,
                    i,
                    kick.half_dt,
                );
                if FRICTIONAL {
                    ok &= kick_group(
                        lanes,
                        t[h],
                        p.spin,
                        p.torque,
                        k0,
                        kick.inv_inertia,
                        i,
                        kick.half_dt,
                    );
                }
            }
            // every element within 1e300: all sums are finite; else ask
            // each particle as the one-at-a-time loop does
            if !ok && bad.is_none() {
                bad = (start..start + GROUP)
                    .find(|&k| !finite::<FRICTIONAL>(&p, k))
                    .map(|k| first + k);
            }
        }
    }
    bad
}

/// One register's worth of sums (one per component, `V::N` particles from
/// `k` of the task's slices, `i` of the particle arrays) written to `sums`
/// in the arrays' layout, and the kick `into <- into + sums (factor
/// half_dt)`. Whether every element of both is within 1e300.
///
/// # Safety
/// `V::N` particles of each slice exist from `k`, and of `factor` from `i`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
#[allow(clippy::too_many_arguments)] // one register's kick, from its parts
#[allow(clippy::needless_range_loop)] // loops over the three registers index several arrays
unsafe fn kick_group<V: Lanes>(
    lanes: V,
    components: [V::F; 3],
    into: &mut [Vector3<f64>],
    sums: &mut [Vector3<f64>],
    k: usize,
    factor: &[f64],
    i: usize,
    half_dt: f64,
) -> bool {
    let n = V::N;
    let (into, by) = (into.as_mut_ptr() as *mut f64, sums.as_mut_ptr() as *mut f64);
    // SAFETY: the caller's promise; element 3k + n c begins register c
    unsafe {
        let m = lanes.mul(lanes.load(factor.as_ptr().add(i)), lanes.splat(half_dt));
        let triples = lanes.to_triples(components);
        let mut before = triples;
        for c in 0..3 {
            before[c] = lanes.load(into.add(3 * k + n * c));
        }
        let after = lanes.add_scaled_triples(before, triples, m);
        let all_on = (1u32 << n) - 1;
        let mut ok = all_on;
        for c in 0..3 {
            lanes.store(by.add(3 * k + n * c), triples[c]);
            lanes.store(into.add(3 * k + n * c), after[c]);
            ok &= lanes.finite_bits(triples[c]) & lanes.finite_bits(after[c]);
        }
        ok == all_on
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn gather_and_kick_avx512<const FRICTIONAL: bool>(
    lanes: Avx512,
    pairs: &Pairs,
    kick: &Kick,
    first: usize,
    p: ParticlesMut,
) -> Option<usize> {
    // SAFETY: the caller's promise
    unsafe { gather_and_kick_lanes::<_, FRICTIONAL>(lanes, pairs, kick, first, p) }
}

/// AVX2: one particle at a time, as [`sums_scalar`] and [`kick_scalar`]
/// take them, each 3-vector (a sum, a pair's force or lever, a velocity) in
/// one register of four doubles whose fourth lane is spare. The same adds in
/// the same order, so the same bits. Measured faster here than the lockstep
/// of [`gather_and_kick_lanes`]: without AVX-512's gather instruction, a
/// lane of a group costs four loads and a masked lane costs as much as a
/// used one (on an AMD EPYC, Zen 3, N = 8000, frozen: the lockstep's sums
/// and kick took 0.056-0.059 us a particle, the scalar loop's 0.030-0.034,
/// this one's 0.027-0.032; docs/performance.md).
///
/// # Safety
/// As [`gather_and_kick_lanes`] (checked by [`gather_and_kick`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn gather_and_kick_triples<const FRICTIONAL: bool>(
    _lanes: Avx2,
    pairs: &Pairs,
    kick: &Kick,
    first: usize,
    p: ParticlesMut,
) -> Option<usize> {
    use std::arch::x86_64::*;
    let Pairs {
        neighbors: nl,
        output,
        delta,
        radius,
        ..
    } = *pairs;
    // PairOutput is 6 doubles: force, then lever
    const _: () = assert!(std::mem::size_of::<PairOutput>() == 48);
    let out = output.as_ptr() as *const f64;
    let len = p.force.len();
    let mut bad = None;
    for k in 0..len {
        let i = first + k;
        // SAFETY: the pairs are the list's (each < the pair count, whose
        // records `out` holds); the 3-vectors are this task's particles'
        unsafe {
            let r = radius[i];
            let mut f = _mm256_setzero_pd();
            let mut t = _mm256_setzero_pd();
            let firsts = nl.first[i] as usize..nl.first[i + 1] as usize;
            for q in firsts {
                f = _mm256_add_pd(f, force_of(out, q));
                if FRICTIONAL {
                    // R - 0.5 delta, as the scalar loop computes it
                    let arm = _mm256_set1_pd(r - 0.5 * delta[q]);
                    t = _mm256_add_pd(t, _mm256_mul_pd(lever_of(out, q), arm));
                }
            }
            for &q in &nl.second_pairs[nl.second[i] as usize..nl.second[i + 1] as usize] {
                let q = q as usize;
                f = _mm256_sub_pd(f, force_of(out, q));
                if FRICTIONAL {
                    let arm = _mm256_set1_pd(r - 0.5 * delta[q]);
                    t = _mm256_add_pd(t, _mm256_mul_pd(lever_of(out, q), arm));
                }
            }
            // the kick v + F (inv_mass dt/2), as kick_scalar computes it
            let v = p.velocity[k].as_mut_ptr();
            let by = _mm256_set1_pd(kick.inv_mass[i] * kick.half_dt);
            let v_new = _mm256_add_pd(load3(v), _mm256_mul_pd(f, by));
            store3(p.force[k].as_mut_ptr(), f);
            store3(v, v_new);
            let mut ok = finite_xyz(f) & finite_xyz(v_new);
            if FRICTIONAL {
                let w = p.spin[k].as_mut_ptr();
                let by = _mm256_set1_pd(kick.inv_inertia[i] * kick.half_dt);
                let w_new = _mm256_add_pd(load3(w), _mm256_mul_pd(t, by));
                store3(p.torque[k].as_mut_ptr(), t);
                store3(w, w_new);
                ok &= finite_xyz(w_new);
            }
            // every element within 1e300: the particle is finite; else ask it
            // as the one-at-a-time loop does
            if !ok && bad.is_none() && !finite::<FRICTIONAL>(&p, k) {
                bad = Some(i);
            }
        }
    }
    bad
}

// One 3-vector per AVX2 register (lanes x, y, z and a spare), for
// `gather_and_kick_triples`; `#[inline(always)]` functions rather than
// closures, so that they inline into its AVX2 body with the intrinsics.

/// Pair q's force, then its lever's x.
///
/// # Safety
/// `out` is the pair records' first double (6 per pair) and pair q exists.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn force_of(out: *const f64, q: usize) -> std::arch::x86_64::__m256d {
    // SAFETY: doubles 6 q..6 q + 4 lie in pair q's record
    unsafe { std::arch::x86_64::_mm256_loadu_pd(out.add(6 * q)) }
}

/// Pair q's lever, then its force's z.
///
/// # Safety
/// As [`force_of`].
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn lever_of(out: *const f64, q: usize) -> std::arch::x86_64::__m256d {
    use std::arch::x86_64::*;
    // SAFETY: doubles 6 q + 2..6 q + 6 lie in pair q's record; the
    // permutation takes lanes 1 2 3 0
    unsafe { _mm256_permute4x64_pd::<0b00_11_10_01>(_mm256_loadu_pd(out.add(6 * q + 2))) }
}

/// The three doubles from `v` (the spare lane 0).
///
/// # Safety
/// `v..v + 3` are readable.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn load3(v: *const f64) -> std::arch::x86_64::__m256d {
    use std::arch::x86_64::*;
    // SAFETY: two doubles from v, one from v + 2
    unsafe {
        _mm256_insertf128_pd::<1>(
            _mm256_castpd128_pd256(_mm_loadu_pd(v)),
            _mm_load_sd(v.add(2)),
        )
    }
}

/// Lanes x, y, z of `x` to `v..v + 3`.
///
/// # Safety
/// `v..v + 3` are writable.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn store3(v: *mut f64, x: std::arch::x86_64::__m256d) {
    use std::arch::x86_64::*;
    // SAFETY: two doubles to v, one to v + 2
    unsafe {
        _mm_storeu_pd(v, _mm256_castpd256_pd128(x));
        _mm_store_sd(v.add(2), _mm256_extractf128_pd::<1>(x));
    }
}

/// Whether lanes x, y, z are within 1e300 (NaN fails).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn finite_xyz(x: std::arch::x86_64::__m256d) -> bool {
    use std::arch::x86_64::*;
    // SAFETY: only called from AVX2 code (`gather_and_kick_triples`)
    unsafe {
        let abs = _mm256_andnot_pd(_mm256_set1_pd(-0.0), x);
        _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LE_OQ>(abs, _mm256_set1_pd(1e300))) & 0b111 == 0b111
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::Cell;
    use crate::rng::SplitMix64;
    use crate::simd::{LIMIT_TEST_LOCK, detected, set_isa_limit};

    /// Sums and kicks of every copy this CPU has, bit for bit, for random
    /// outputs on a random list (particles with no pair, an uneven last
    /// group, chunks starting at group boundaries), and the same first
    /// particle reported where a pair's force is not finite.
    #[test]
    fn every_copy_sums_and_kicks_in_the_same_order() {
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
        let mut output: Vec<PairOutput> = (0..nl.len())
            .map(|_| PairOutput {
                force: Vector3::new(v(), v(), v()),
                lever: Vector3::new(v(), v(), v()),
            })
            .collect();
        let velocity: Vec<Vector3<f64>> = (0..n).map(|_| Vector3::new(v(), v(), v())).collect();
        let spin: Vec<Vector3<f64>> = (0..n).map(|_| Vector3::new(v(), v(), v())).collect();
        let inv_mass: Vec<f64> = (0..n).map(|k| 1.0 + k as f64).collect();
        let inv_inertia: Vec<f64> = inv_mass.iter().map(|m| 3.0 * m).collect();
        let delta: Vec<f64> = (0..nl.len()).map(|_| 1e-3 * rng.uniform()).collect();
        let plan = GatherPlan::build(&nl);
        assert!(plan.is_for(&nl));
        let kick = Kick {
            half_dt: 0.37,
            inv_mass: &inv_mass,
            inv_inertia: &inv_inertia,
        };
        let run = |output: &[PairOutput], frictional: bool| {
            let pairs = Pairs {
                neighbors: &nl,
                plan: &plan,
                output,
                delta: &delta,
                radius: &radius,
            };
            let mut force = vec![Vector3::repeat(f64::NAN); n];
            let mut torque = vec![Vector3::zeros(); n];
            let (mut vel, mut w) = (velocity.clone(), spin.clone());
            let mut bad = Vec::new();
            // in uneven pieces, each starting at a group boundary
            let mut first = 0;
            for len in [16, 8, 72, n - 96] {
                let r = first..first + len;
                let p = ParticlesMut {
                    force: &mut force[r.clone()],
                    torque: &mut torque[r.clone()],
                    velocity: &mut vel[r.clone()],
                    spin: &mut w[r],
                };
                bad.push(if frictional {
                    gather_and_kick::<true>(&pairs, &kick, first, p)
                } else {
                    gather_and_kick::<false>(&pairs, &kick, first, p)
                });
                first += len;
            }
            let bits: Vec<u64> = [force, torque, vel, w]
                .iter()
                .flatten()
                .flat_map(|x| x.iter().map(|c| c.to_bits()))
                .collect();
            (bits, bad)
        };
        // then a NaN force on a pair of particle 50's (a whole group) and an
        // infinite one of particle 200's (the last, short group): both
        // particles of each pair turn non-finite, and each piece reports its
        // first
        let pieces = [0..16, 16..24, 24..96, 96..n];
        let mut expected = [None; 4];
        for broken in [false, true] {
            if broken {
                let (a, b) = (
                    nl.first[50] as usize,
                    nl.second_pairs[nl.second[200] as usize] as usize,
                );
                output[a].force.y = f64::NAN;
                output[b].force.x = f64::INFINITY;
                let hit = [a, b].map(|q| [nl.pair_i[q] as usize, nl.pair_j[q] as usize]);
                for (e, piece) in expected.iter_mut().zip(&pieces) {
                    *e = hit
                        .iter()
                        .flatten()
                        .copied()
                        .filter(|i| piece.contains(i))
                        .min();
                }
                assert!(expected.iter().flatten().count() >= 2, "{expected:?}");
            }
            for frictional in [true, false] {
                set_isa_limit(Isa::Baseline);
                let reference = run(&output, frictional);
                assert_eq!(reference.1, expected, "frictional {frictional}");
                for isa in Isa::ALL
                    .into_iter()
                    .filter(|&i| i > Isa::Baseline && i <= detected())
                {
                    set_isa_limit(isa);
                    assert!(
                        run(&output, frictional) == reference,
                        "{} frictional {frictional} broken {broken}",
                        isa.name()
                    );
                }
                set_isa_limit(Isa::Avx512);
            }
        }
    }
}
