//! The pair-force kernel: every pair of the neighbour list through a contact
//! law.
//!
//! On CPUs with AVX2 or AVX-512 the pairs are taken in blocks of [`LANES`]:
//! their particle data are gathered into structure-of-arrays form, every
//! lane's geometry (normal, overlap) is computed, then the law's common case
//! runs on every lane with no branches (see [`ContactLaw::contact_common`]),
//! the rare lanes it cannot answer (a sliding contact, a contact frame
//! turned by more than ~1e-3 rad in a step, an overlap that fell by more
//! than 1e-3 of itself) go through the full law one by one, and the results
//! are written back. One body ([`chunk_body`]) serves both widths, compiled
//! once per instruction set. The law's common case runs as the per-pair code
//! in a lane loop, which the compiler turns into AVX-512 instructions, one
//! pair per vector lane; for AVX2 it does not, so there the Hertz-Mindlin
//! common case is written in lanes ([`hertz_mindlin_lanes`]). Elsewhere the
//! pairs go through the law one at a time.
//!
//! Every lane does exactly the IEEE operations of the law called on its pair
//! (no fused multiply-add, no reordering), so every path gives the same
//! bits; the tests below and `tests/engine.rs` check it.
#![cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]

use super::cell::Cell;
use super::contact::tangential::{select, select3};
use super::contact::{
    ContactForce, ContactHistory, ContactLaw, HertzMindlin, PairKinematics, TangentialVariant,
};
use super::material::effective_radius;
use super::neighbor::NeighborList;
use super::particles::Particles;
use super::simd::{self, Isa};
#[cfg(target_arch = "x86_64")]
use super::simd::{Avx2, Avx512, Lanes};
use super::soa::{Vec3s, Vec3sMut};
use super::stress::{STRESS_CHUNK, StressSums, touching_stress};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Pairs evaluated together in the blocked kernel: eight AVX-512 registers'
/// worth (8 doubles each), enough that loads and the vector work overlap, few
/// enough that a block's arrays stay in the L1 cache (64 measured fastest of
/// 32, 64 and 128).
pub const LANES: usize = 64;

// a team member's pairs are whole stress chunks, and a block lies in one
const _: () = assert!(STRESS_CHUNK.is_multiple_of(LANES));

/// Latest evaluation of one pair of the neighbour list: what the particles
/// gather. Kept small (the force loop streams it every step); the normal force
/// magnitude is -force . n and the torques are lever arms times `lever`.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
// C layout: the gathers read a record as six doubles, force then lever
#[repr(C)]
pub struct PairOutput {
    /// Force on i from j (N).
    pub force: Vector3<f64>,
    /// n x F_t (N): the torque on i is (R_i - delta/2) times it, on j (R_j - delta/2) times it.
    pub lever: Vector3<f64>,
}

/// The contact histories of the pairs of the neighbour list, as arrays of
/// components (the kernel loads and stores them eight lanes at a time, and
/// the gather reads only the overlaps). Checkpoints store them as one list of
/// [`ContactHistory`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(from = "Vec<ContactHistory>", into = "Vec<ContactHistory>")]
pub struct Histories {
    /// Tangential force on i from j (N), per pair.
    pub tangential: Vec3s,
    /// Overlap at the last evaluation (m), per pair; 0 for a pair apart
    /// (whose tangential force is then 0 too).
    pub delta: Vec<f64>,
}

impl Histories {
    /// `len` pairs apart.
    pub fn apart(len: usize) -> Self {
        Self {
            tangential: Vec3s::zeros(len),
            delta: vec![0.0; len],
        }
    }

    pub fn len(&self) -> usize {
        self.delta.len()
    }

    pub fn is_empty(&self) -> bool {
        self.delta.is_empty()
    }

    pub fn get(&self, p: usize) -> ContactHistory {
        ContactHistory {
            tangential: self.tangential.get(p),
            delta: self.delta[p],
        }
    }

    pub fn set(&mut self, p: usize, h: ContactHistory) {
        self.tangential.set(p, &h.tangential);
        self.delta[p] = h.delta;
    }

    pub fn iter(&self) -> impl Iterator<Item = ContactHistory> + '_ {
        (0..self.len()).map(|p| self.get(p))
    }

    /// Heap bytes held.
    pub fn bytes(&self) -> usize {
        self.tangential.bytes() + self.delta.capacity() * 8
    }
}

impl From<Vec<ContactHistory>> for Histories {
    fn from(v: Vec<ContactHistory>) -> Self {
        Self {
            tangential: v.iter().map(|h| h.tangential).collect(),
            delta: v.iter().map(|h| h.delta).collect(),
        }
    }
}

impl From<Histories> for Vec<ContactHistory> {
    fn from(h: Histories) -> Self {
        h.iter().collect()
    }
}

/// A pair whose overlap exceeds the limit (or whose geometry is NaN): its
/// index and delta / R*.
pub type BadPair = (usize, f64);

/// What is the same for every pair of a monodisperse packing.
struct Shape {
    /// R* = R/2 (only read when all radii are equal).
    r_star: f64,
}

/// Inputs of one block of pairs, one array entry per lane.
struct Block {
    si: [[f64; LANES]; 3],
    sj: [[f64; LANES]; 3],
    dv: [[f64; LANES]; 3],
    wi: [[f64; LANES]; 3],
    wj: [[f64; LANES]; 3],
    ri: [f64; LANES],
    rj: [f64; LANES],
    inv_m: [f64; LANES],
    ft: [[f64; LANES]; 3],
    delta_old: [f64; LANES],
}

/// Results of one block.
struct BlockOut {
    touching: [bool; LANES],
    exact: [bool; LANES],
    delta: [f64; LANES],
    r_star: [f64; LANES],
    force: [[f64; LANES]; 3],
    tangential: [[f64; LANES]; 3],
    lever: [[f64; LANES]; 3],
}

const Z: [f64; LANES] = [0.0; LANES];
const Z3: [[f64; LANES]; 3] = [Z; 3];

impl Default for Block {
    fn default() -> Self {
        Self {
            si: Z3,
            sj: Z3,
            dv: Z3,
            wi: Z3,
            wj: Z3,
            ri: Z,
            rj: Z,
            inv_m: Z,
            ft: Z3,
            delta_old: Z,
        }
    }
}

impl Default for BlockOut {
    fn default() -> Self {
        Self {
            touching: [false; LANES],
            exact: [false; LANES],
            delta: Z,
            r_star: Z,
            force: Z3,
            tangential: Z3,
            lever: Z3,
        }
    }
}

#[inline(always)]
fn lane3(a: &[[f64; LANES]; 3], l: usize) -> Vector3<f64> {
    Vector3::new(a[0][l], a[1][l], a[2][l])
}

#[inline(always)]
fn set3(a: &mut [[f64; LANES]; 3], l: usize, v: &Vector3<f64>) {
    a[0][l] = v.x;
    a[1][l] = v.y;
    a[2][l] = v.z;
}

/// What every chunk of the kernel reads.
pub struct Scene<'a, L> {
    pub law: &'a L,
    pub cell: &'a Cell,
    pub particles: &'a Particles,
    pub neighbors: &'a NeighborList,
    /// Time over which the tangential springs are incremented (s).
    pub dt: f64,
    /// Overlap limit, as a fraction of R*.
    pub max_overlap: f64,
    /// The radius of every particle, when they all have the same one
    /// ([`uniform_radius`]): the kernel then loads no radii and computes R*
    /// once (the same number it would compute per pair).
    pub uniform_radius: Option<f64>,
}

/// The common radius, if all particles have one. Every force evaluation asks
/// (the radii are the caller's to change): the comparisons run without a
/// branch inside each run of 64, so they vectorize, where a test that stops
/// at the first difference compared one radius a cycle (0.8 us of a step at
/// N = 1000, on the caller alone while the team's other members wait).
pub fn uniform_radius(radius: &[f64]) -> Option<f64> {
    let r = *radius.first()?;
    radius
        .chunks(64)
        .all(|run| run.iter().fold(true, |same, &x| same & (x == r)))
        .then_some(r)
}

/// The part of the pair arrays one team member owns: pairs
/// `first..first + delta.len()`.
pub struct PairsMut<'a> {
    pub first: usize,
    pub tangential: Vec3sMut<'a>,
    pub delta: &'a mut [f64],
    pub output: &'a mut [PairOutput],
    /// When asked for: the stress partial sums of the stress chunks these
    /// pairs make up (`first` and the end at chunk boundaries, or the end of
    /// the list), zero on entry; the kernel adds each pair's terms in list
    /// order, as `pair_passes::stress_sums` would.
    pub stress: Option<&'a mut [StressSums]>,
}

/// Evaluate a run of pairs (one team member's) into their histories and outputs. Returns the
/// first pair over the overlap limit, if any.
///
/// Contract: the neighbour list was built (`NeighborList::build`) for these
/// particles, so its indices are below their count. The blocked kernel
/// loads particles without bounds checks, trusting it; a check per block
/// cost 3-5% of the kernel. So this is for the engine only (`System` holds
/// its list privately), not part of the crate's interface.
pub(crate) fn evaluate_chunk<L: ContactLaw>(scene: &Scene<L>, pairs: PairsMut) -> Option<BadPair> {
    assert!(
        pairs.output.len() == pairs.delta.len() && pairs.tangential.len() == pairs.delta.len(),
        "pair arrays of different lengths"
    );
    if let Some(sums) = &pairs.stress {
        // a partial sum is one chunk's, summed by one member
        let end = pairs.first + pairs.delta.len();
        assert!(
            pairs.first.is_multiple_of(STRESS_CHUNK)
                && (end.is_multiple_of(STRESS_CHUNK) || end == scene.neighbors.len())
                && sums.len() == end.div_ceil(STRESS_CHUNK) - pairs.first / STRESS_CHUNK,
            "stress partials must cover whole stress chunks"
        );
        debug_assert!(
            sums.iter().all(|s| *s == StressSums::default()),
            "stress partials start from zero"
        );
    }
    let uniform = scene.uniform_radius.is_some();
    // SAFETY (every lane copy): the lanes exist, so the CPU has their features
    match (simd::active(), uniform) {
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx512, true) => unsafe {
            chunk_avx512::<L, true>(Avx512::new().unwrap(), scene, pairs)
        },
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx512, false) => unsafe {
            chunk_avx512::<L, false>(Avx512::new().unwrap(), scene, pairs)
        },
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx2, true) => unsafe { chunk_avx2::<L, true>(Avx2::new().unwrap(), scene, pairs) },
        #[cfg(target_arch = "x86_64")]
        (Isa::Avx2, false) => unsafe { chunk_avx2::<L, false>(Avx2::new().unwrap(), scene, pairs) },
        _ => scalar_chunk(scene, pairs),
    }
}

/// The blocked kernel built for AVX-512F: its lane loops become eight-lane
/// vector code.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn chunk_avx512<L: ContactLaw, const UNIFORM: bool>(
    lanes: Avx512,
    scene: &Scene<L>,
    pairs: PairsMut,
) -> Option<BadPair> {
    // SAFETY: the lanes prove the features
    unsafe { chunk_body::<L, UNIFORM, _>(lanes, scene, pairs) }
}

/// The blocked kernel built for AVX2: four-lane vector code.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn chunk_avx2<L: ContactLaw, const UNIFORM: bool>(
    lanes: Avx2,
    scene: &Scene<L>,
    pairs: PairsMut,
) -> Option<BadPair> {
    // SAFETY: the lanes prove the features
    unsafe { chunk_body::<L, UNIFORM, _>(lanes, scene, pairs) }
}

/// Without vector lanes: the pairs one at a time, with branches (the order
/// every lane copy follows).
fn scalar_chunk<L: ContactLaw>(scene: &Scene<L>, mut pairs: PairsMut) -> Option<BadPair> {
    let Scene {
        law,
        cell,
        particles: p,
        neighbors: nl,
        dt,
        max_overlap: limit,
        ..
    } = *scene;
    let mut bad = None;
    let chunk0 = pairs.first / STRESS_CHUNK;
    for k in 0..pairs.delta.len() {
        let q = pairs.first + k;
        let (i, j) = (nl.pair_i[q] as usize, nl.pair_j[q] as usize);
        let (t, delta, o) = (
            &mut pairs.tangential,
            &mut pairs.delta[k],
            &mut pairs.output[k],
        );
        let l = cell.branch(&p.position[i], &p.position[j]);
        let mut add_stress = |force: &Vector3<f64>, delta: f64| {
            if let Some(sums) = pairs.stress.as_deref_mut() {
                let acc = &mut sums[q / STRESS_CHUNK - chunk0];
                *acc = *acc + touching_stress(&l, force, delta, L::FRICTIONAL);
            }
        };
        let (ri, rj) = (p.radius[i], p.radius[j]);
        let rsum = ri + rj;
        let d2 = l.norm_squared();
        if d2 >= rsum * rsum {
            // apart: clear once, when the contact opens
            if *delta != 0.0 {
                t.set(k, &Vector3::zeros());
                (*delta, *o) = (0.0, PairOutput::default());
            }
            add_stress(&o.force, *delta);
            continue;
        }
        let d = d2.sqrt();
        let n = normal_of(&l, d);
        let overlap = rsum - d;
        let kin = PairKinematics {
            normal: n,
            delta: overlap,
            r_star: effective_radius(ri, rj),
            inv_m_star: p.inv_mass[i] + p.inv_mass[j],
            arm_i: ri - 0.5 * overlap,
            arm_j: rj - 0.5 * overlap,
            dv: p.velocity[j] - p.velocity[i],
            // a frictionless law never reads spins: do not load them
            wi: if L::FRICTIONAL {
                p.spin[i]
            } else {
                Vector3::zeros()
            },
            wj: if L::FRICTIONAL {
                p.spin[j]
            } else {
                Vector3::zeros()
            },
        };
        if bad.is_none() && overlap_bad(kin.delta, kin.r_star, limit) {
            bad = Some((q, kin.delta / kin.r_star));
        }
        let history = ContactHistory {
            tangential: t.get(k),
            delta: *delta,
        };
        let cf = law.contact(&kin, &history, dt);
        o.force = cf.tangential - n * cf.normal;
        *delta = kin.delta;
        if L::FRICTIONAL {
            t.set(k, &cf.tangential);
            o.lever = n.cross(&cf.tangential);
        }
        add_stress(&o.force, *delta);
    }
    bad
}

/// The blocked kernel, for any lane width.
///
/// # Safety
/// None beyond [`evaluate_chunk`]'s contract (an `unsafe fn` so that it
/// inlines into the `target_feature` copies).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn chunk_body<L: ContactLaw, const UNIFORM: bool, V: Lanes>(
    lanes: V,
    scene: &Scene<L>,
    pairs: PairsMut,
) -> Option<BadPair> {
    let Scene {
        law,
        cell,
        particles: p,
        neighbors: nl,
        dt,
        max_overlap: limit,
        uniform_radius,
    } = *scene;
    let PairsMut {
        first,
        tangential: mut ts,
        delta: ds,
        output: os,
        mut stress,
    } = pairs;
    let n = p.len();
    // every index of the list is < n: the list was built for these particles
    // (`evaluate_chunk`'s contract), and n + 1 offsets say so; the arrays
    // must still hold n entries for the unchecked loads below
    assert!(
        nl.first.len() == n + 1
            && [
                p.velocity.len(),
                p.spin.len(),
                p.radius.len(),
                p.inv_mass.len()
            ]
            .iter()
            .all(|&m| m == n),
        "particle arrays and neighbour list disagree"
    );
    // an undamped law never reads masses: do not load them (they stay 0)
    let mass = law.uses_mass();
    let mut block = Block::default();
    let radius = uniform_radius.unwrap_or(0.0);
    let shape = Shape {
        r_star: effective_radius(radius, radius),
    };
    if UNIFORM {
        block.ri = [radius; LANES];
        block.rj = [radius; LANES];
    }
    let mut out = BlockOut::default();
    let mut geometry = Geometry::default();
    // the stress terms of a block (written in full before each read)
    let mut terms = [[0.0f64; LANES]; 18];
    let mut index_i = [0i32; LANES];
    let mut index_j = [0i32; LANES];
    let mut bad = None;
    for start in (0..ds.len()).step_by(LANES) {
        let valid = LANES.min(ds.len() - start);
        let pairs = first + start..first + start + valid;
        if valid == LANES {
            let (bi, bj): (&[u32; LANES], &[u32; LANES]) = (
                nl.pair_i[pairs.clone()].try_into().unwrap(),
                nl.pair_j[pairs].try_into().unwrap(),
            );
            for l in 0..LANES {
                index_i[l] = bi[l] as i32;
                index_j[l] = bj[l] as i32;
            }
        } else {
            // a short last block repeats its last pair
            for l in 0..LANES {
                let pair = first + start + l.min(valid - 1);
                index_i[l] = nl.pair_i[pair] as i32;
                index_j[l] = nl.pair_j[pair] as i32;
            }
        }

        // SAFETY: the indices are < n, the length of every particle array
        // (above)
        unsafe {
            gather_lanes(
                lanes,
                p,
                &index_i,
                &index_j,
                &mut block,
                L::FRICTIONAL,
                mass,
                !UNIFORM,
            )
        };
        if valid == LANES {
            for (ft, t) in block.ft.iter_mut().zip(ts.components().iter()) {
                *ft = t[start..start + LANES].try_into().unwrap();
            }
            block.delta_old = ds[start..start + LANES].try_into().unwrap();
        } else {
            for l in 0..LANES {
                let k = start + l.min(valid - 1);
                set3(&mut block.ft, l, &ts.get(k));
                block.delta_old[l] = ds[k];
            }
        }
        let (any_inexact, any_bad) = evaluate_block::<L, UNIFORM, V>(
            lanes,
            law,
            cell,
            &block,
            &shape,
            &mut geometry,
            &mut out,
            dt,
            limit,
        );
        if any_inexact {
            // the rare lanes, through the full law one by one
            for l in 0..valid {
                if out.touching[l] && !out.exact[l] {
                    let (n, delta) = (lane3(&geometry.normal, l), geometry.delta[l]);
                    let (kin, history) = lane_kinematics::<UNIFORM>(&block, &shape, l, n, delta);
                    let cf = law.contact(&kin, &history, dt);
                    set_lane(&mut out, l, true, &kin, &cf);
                }
            }
        }
        if any_bad && bad.is_none() {
            bad = (0..valid)
                .find(|&l| out.touching[l] && overlap_bad(out.delta[l], out.r_star[l], limit))
                .map(|l| (first + start + l, out.delta[l] / out.r_star[l]));
        }
        // write back; a pair apart gets the empty history and output (which it
        // already has unless it has just opened)
        copy_lanes(&mut ds[start..], &out.delta, valid);
        if L::FRICTIONAL {
            for (t, ot) in ts.components().iter_mut().zip(&out.tangential) {
                copy_lanes(&mut t[start..], ot, valid);
            }
        }
        for l in 0..valid {
            let o = &mut os[start + l];
            o.force = lane3(&out.force, l);
            if L::FRICTIONAL {
                o.lever = lane3(&out.lever, l);
            } else if !out.touching[l] {
                // the frictionless law leaves both alone while touching
                ts.set(start + l, &Vector3::zeros());
                o.lever = Vector3::zeros();
            }
        }
        if let Some(sums) = stress.as_deref_mut() {
            let acc = &mut sums[(first + start) / STRESS_CHUNK - first / STRESS_CHUNK];
            add_block_stress::<L>(cell, &block, &out, valid, &mut terms, acc);
        }
    }
    bad
}

/// The first `valid` lanes of a block's row into `dst`. A whole row (512
/// bytes) compiles to a call of libc's `memcpy`; copies in register moves
/// instead took the same share of a step (docs/performance.md, 2026-12-25).
#[inline(always)]
fn copy_lanes(dst: &mut [f64], src: &[f64; LANES], valid: usize) {
    if valid == LANES {
        dst[..LANES].copy_from_slice(src);
    } else {
        dst[..valid].copy_from_slice(&src[..valid]);
    }
}

/// Add the stress terms of a block's first `valid` lanes to `acc`, lane by
/// lane: the terms in a loop that vectorizes, then the sums in order.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // lane loops index rows of lanes
fn add_block_stress<L: ContactLaw>(
    cell: &Cell,
    block: &Block,
    out: &BlockOut,
    valid: usize,
    terms: &mut [[f64; LANES]; 18],
    acc: &mut StressSums,
) {
    for l in 0..LANES {
        let branch = cell.branch(&lane3(&block.si, l), &lane3(&block.sj, l));
        let s = touching_stress(&branch, &lane3(&out.force, l), out.delta[l], L::FRICTIONAL);
        for e in 0..9 {
            terms[e][l] = s.0[e];
            if L::FRICTIONAL {
                terms[9 + e][l] = s.1[e];
            }
        }
    }
    for l in 0..valid {
        for e in 0..9 {
            acc.0[e] += terms[e][l];
            if L::FRICTIONAL {
                acc.1[e] += terms[9 + e][l];
            }
        }
    }
}

/// An overlap beyond `limit` R*, or NaN geometry (reported as non-finite).
#[inline(always)]
fn overlap_bad(delta: f64, r_star: f64, limit: f64) -> bool {
    delta > limit * r_star || delta.is_nan()
}

/// The geometry of a block's lanes: what the law's inputs need of the
/// positions, computed for every lane before the law runs on any. Split off
/// so that its chain of a square root then a division per lane overlaps
/// across lanes, instead of stalling the law's much longer lane body.
struct Geometry {
    normal: [[f64; LANES]; 3],
    delta: [f64; LANES],
    touching: [bool; LANES],
}

impl Default for Geometry {
    fn default() -> Self {
        Self {
            normal: Z3,
            delta: Z,
            touching: [false; LANES],
        }
    }
}

/// Unit normal, overlap and whether lane `l` touches (NaN counts as
/// touching, so that it is reported).
#[inline(always)]
fn lane_geometry(cell: &Cell, b: &Block, l: usize) -> (Vector3<f64>, f64, bool) {
    let lv = cell.branch(&lane3(&b.si, l), &lane3(&b.sj, l));
    let rsum = b.ri[l] + b.rj[l];
    let d2 = lv.norm_squared();
    let r2 = rsum * rsum;
    let touching = d2 < r2 || d2.is_nan() || r2.is_nan();
    let d = d2.sqrt();
    (normal_of(&lv, d), rsum - d, touching)
}

/// Kinematics of lane `l` from its geometry: the law's inputs.
#[inline(always)]
fn lane_kinematics<const UNIFORM: bool>(
    b: &Block,
    shape: &Shape,
    l: usize,
    normal: Vector3<f64>,
    delta: f64,
) -> (PairKinematics, ContactHistory) {
    let (ri, rj) = (b.ri[l], b.rj[l]);
    let kin = PairKinematics {
        normal,
        delta,
        r_star: if UNIFORM {
            shape.r_star
        } else {
            effective_radius(ri, rj)
        },
        inv_m_star: b.inv_m[l],
        arm_i: ri - 0.5 * delta,
        arm_j: rj - 0.5 * delta,
        dv: lane3(&b.dv, l),
        wi: lane3(&b.wi, l),
        wj: lane3(&b.wj, l),
    };
    let history = ContactHistory {
        tangential: lane3(&b.ft, l),
        delta: b.delta_old[l],
    };
    (kin, history)
}

/// The unit vector along branch `l` of length `d`: one division and three
/// multiplications (three divisions cost three times as much, and the
/// kernel's lanes are bound by divisions and square roots).
#[inline(always)]
fn normal_of(l: &Vector3<f64>, d: f64) -> Vector3<f64> {
    l * (1.0 / d)
}

/// Write the law's answer for lane `l`, or the empty contact if it does not touch.
#[inline(always)]
fn set_lane(out: &mut BlockOut, l: usize, touching: bool, kin: &PairKinematics, cf: &ContactForce) {
    let n = kin.normal;
    let zero = Vector3::zeros();
    let keep = |v: Vector3<f64>| select3(touching, &v, &zero);
    out.touching[l] = touching;
    out.delta[l] = select(touching, kin.delta, 0.0);
    out.r_star[l] = kin.r_star;
    set3(&mut out.force, l, &keep(cf.tangential - n * cf.normal));
    set3(&mut out.tangential, l, &keep(cf.tangential));
    set3(&mut out.lever, l, &keep(n.cross(&cf.tangential)));
}

/// The law's common case on every lane of a block: straight-line code per
/// lane, so the loop vectorizes. Lanes the common case cannot answer are
/// marked in `exact`. Returns whether any touching lane is inexact, and
/// whether any is over the overlap limit.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
#[allow(clippy::too_many_arguments)] // the block, its scratch and results, the law's step
fn evaluate_block<L: ContactLaw, const UNIFORM: bool, V: Lanes>(
    lanes: V,
    law: &L,
    cell: &Cell,
    b: &Block,
    shape: &Shape,
    geometry: &mut Geometry,
    out: &mut BlockOut,
    dt: f64,
    limit: f64,
) -> (bool, bool) {
    for l in 0..LANES {
        let (n, delta, touching) = lane_geometry(cell, b, l);
        set3(&mut geometry.normal, l, &n);
        geometry.delta[l] = delta;
        geometry.touching[l] = touching;
    }
    if V::EXPLICIT_LAW
        && let Some(law) = law.as_hertz_mindlin()
    {
        let (mut inexact, mut bad) = (0, 0);
        for l in (0..LANES).step_by(V::N) {
            // SAFETY: l + N <= LANES (N divides LANES)
            let (i, b) = unsafe {
                hertz_mindlin_lanes::<V, UNIFORM>(lanes, law, b, shape, geometry, out, dt, limit, l)
            };
            (inexact, bad) = (inexact | i, bad | b);
        }
        return (inexact != 0, bad != 0);
    }
    let (mut any_inexact, mut any_bad) = (false, false);
    for l in 0..LANES {
        let touching = geometry.touching[l];
        let (kin, history) =
            lane_kinematics::<UNIFORM>(b, shape, l, lane3(&geometry.normal, l), geometry.delta[l]);
        let (cf, exact) = law.contact_common(&kin, &history, dt);
        out.exact[l] = exact;
        set_lane(out, l, touching, &kin, &cf);
        any_inexact |= touching & !exact;
        any_bad |= touching & overlap_bad(kin.delta, kin.r_star, limit);
    }
    (any_inexact, any_bad)
}

/// 3-vector helpers in lanes, each in nalgebra's order of operations (so a
/// lane has the bits of the per-pair code): a dot product (a0 b0 + a1 b1) +
/// a2 b2, a cross product's components a_y b_z - a_z b_y and so on.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn dot3<V: Lanes>(v: V, a: &[V::F; 3], b: &[V::F; 3]) -> V::F {
    v.add(
        v.add(v.mul(a[0], b[0]), v.mul(a[1], b[1])),
        v.mul(a[2], b[2]),
    )
}

#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn cross3<V: Lanes>(v: V, a: &[V::F; 3], b: &[V::F; 3]) -> [V::F; 3] {
    [
        v.sub(v.mul(a[1], b[2]), v.mul(a[2], b[1])),
        v.sub(v.mul(a[2], b[0]), v.mul(a[0], b[2])),
        v.sub(v.mul(a[0], b[1]), v.mul(a[1], b[0])),
    ]
}

/// Lanes `l..l + V::N` of a block row.
///
/// # Safety
/// `l + V::N <= LANES`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn row<V: Lanes>(v: V, r: &[f64; LANES], l: usize) -> V::F {
    // SAFETY: the caller's promise
    unsafe { v.load(r.as_ptr().add(l)) }
}

#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn row3<V: Lanes>(v: V, r: &[[f64; LANES]; 3], l: usize) -> [V::F; 3] {
    // SAFETY: the caller's promise
    unsafe { [row(v, &r[0], l), row(v, &r[1], l), row(v, &r[2], l)] }
}

#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn set_row3<V: Lanes>(v: V, r: &mut [[f64; LANES]; 3], l: usize, x: &[V::F; 3]) {
    // SAFETY: the caller's promise
    unsafe {
        for c in 0..3 {
            v.store(r[c].as_mut_ptr().add(l), x[c]);
        }
    }
}

/// The Hertz-Mindlin law's common case ([`HertzMindlin::contact_common`]:
/// Hertz, the optional dashpot, then [`mindlin_step_common`]) on lanes
/// `l..l + V::N` of a block, written in lanes operation for operation in the
/// per-pair code's order, and its results written as [`set_lane`] writes
/// them. Returns the bits of the lanes that touch and are inexact, and of
/// those over the overlap limit.
///
/// [`mindlin_step_common`]: crate::contact::mindlin_step_common
///
/// # Safety
/// `l + V::N <= LANES`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
#[allow(clippy::too_many_arguments)] // the block, its geometry and results, the law's step
unsafe fn hertz_mindlin_lanes<V: Lanes, const UNIFORM: bool>(
    v: V,
    law: &HertzMindlin,
    b: &Block,
    shape: &Shape,
    g: &Geometry,
    out: &mut BlockOut,
    dt: f64,
    limit: f64,
    l: usize,
) -> (u32, u32) {
    let k = |x: f64| v.splat(x);
    // SAFETY: the caller's promise
    let (n, delta, ri, rj, dv, wi, wj, fo, delta_old, inv_m) = unsafe {
        (
            row3(v, &g.normal, l),
            row(v, &g.delta, l),
            row(v, &b.ri, l),
            row(v, &b.rj, l),
            row3(v, &b.dv, l),
            row3(v, &b.wi, l),
            row3(v, &b.wj, l),
            row3(v, &b.ft, l),
            row(v, &b.delta_old, l),
            row(v, &b.inv_m, l),
        )
    };
    let mut touching_bits = 0u32;
    for e in 0..V::N {
        touching_bits |= (g.touching[l + e] as u32) << e;
    }
    let touching = v.mask(touching_bits);
    let r_star = if UNIFORM {
        k(shape.r_star)
    } else {
        // effective_radius: ri rj / (ri + rj)
        v.div(v.mul(ri, rj), v.add(ri, rj))
    };
    // Hertz: a = sqrt(R* delta), F = (4/3) E* a delta, k_n = 2 E* a
    let a = v.sqrt(v.mul(r_star, delta));
    let force_n = v.mul(v.mul(k(4.0 / 3.0 * law.e_star), a), delta);
    let damp = match law.damping {
        // NormalDamping::force: -alpha sqrt(k_n / m) v_n
        Some(d) => {
            let k_n = v.mul(k(2.0 * law.e_star), a);
            let v_n = dot3(v, &dv, &n);
            v.mul(v.mul(k(-d.alpha), v.sqrt(v.div(k_n, inv_m))), v_n)
        }
        None => k(0.0),
    };
    // the contact point's relative velocity, its tangential part, the twist
    let half_delta = v.mul(k(0.5), delta);
    let (arm_i, arm_j) = (v.sub(ri, half_delta), v.sub(rj, half_delta));
    let mut w = wi;
    let mut w_sum = wi;
    for c in 0..3 {
        w[c] = v.add(v.mul(wi[c], arm_i), v.mul(wj[c], arm_j));
        w_sum[c] = v.add(wi[c], wj[c]);
    }
    let turn = cross3(v, &w, &n);
    let mut vc = dv;
    for c in 0..3 {
        vc[c] = v.sub(dv[c], turn[c]);
    }
    let along_v = dot3(v, &n, &vc);
    let mut slip = vc;
    for c in 0..3 {
        slip[c] = v.mul(v.sub(vc[c], v.mul(n[c], along_v)), k(dt));
    }
    let twist = v.mul(v.mul(k(0.5), dot3(v, &w_sum, &n)), k(dt));
    let stiffness = v.mul(k(8.0 * law.g_star), a);
    let coulomb = v.mul(k(law.friction), force_n);

    // mindlin_step_common: the reciprocals from one division
    let mag2 = dot3(v, &fo, &fo);
    let product = v.mul(mag2, delta_old);
    let shared = v.and(
        v.le(k(f64::MIN_POSITIVE), product),
        v.lt(product, k(f64::INFINITY)),
    );
    let r = v.div(k(1.0), v.select(shared, product, k(1.0)));
    let (inv_mag2, inv_delta_old) = (v.mul(r, delta_old), v.mul(r, mag2));
    // the stored force into the tangent plane, turned by the twist, its
    // magnitude restored by the series
    let along = dot3(v, &n, &fo);
    let mut p = fo;
    for c in 0..3 {
        p[c] = v.sub(fo[c], v.mul(n[c], along));
    }
    let np = cross3(v, &n, &p);
    for c in 0..3 {
        p[c] = v.add(p[c], v.mul(np[c], twist));
    }
    let u = v.mul(v.mul(along, along), inv_mag2);
    let t2 = v.mul(twist, twist);
    let range = k(1e-6);
    let in_series = v.and(shared, v.and(v.lt(u, range), v.lt(t2, range)));
    // 1 + u/2 - t2/2 + 3u^2/8 + 3t2^2/8 - u t2/4, left to right
    let series = v.sub(
        v.add(
            v.add(
                v.sub(v.add(k(1.0), v.mul(k(0.5), u)), v.mul(k(0.5), t2)),
                v.mul(v.mul(k(0.375), u), u),
            ),
            v.mul(v.mul(k(0.375), t2), t2),
        ),
        v.mul(v.mul(k(0.25), u), t2),
    );
    let no_stored = v.eq(mag2, k(0.0));
    let rotation_exact = v.or(in_series, no_stored);
    // the rescale on unloading, by the series of sqrt(1 + y)
    let unloading = if law.variant == TangentialVariant::Rescale {
        v.lt(delta, delta_old)
    } else {
        v.mask(0)
    };
    let y = v.sub(v.mul(delta, inv_delta_old), k(1.0));
    let ratio_in_series = v.and(shared, v.lt(v.abs(y), k(1e-3)));
    let sqrt_series = v.add(
        k(1.0),
        v.mul(
            y,
            v.add(
                k(0.5),
                v.mul(
                    y,
                    v.add(
                        k(-0.125),
                        v.mul(y, v.sub(k(0.0625), v.mul(k(0.0390625), y))),
                    ),
                ),
            ),
        ),
    );
    let rescale = v.select(unloading, sqrt_series, k(1.0));
    let no_force = v.and(
        v.eq(fo[0], k(0.0)),
        v.and(v.eq(fo[1], k(0.0)), v.eq(fo[2], k(0.0))),
    );
    let rescale_exact = v.or(
        v.or(v.not(unloading), ratio_in_series),
        v.and(no_force, v.le(k(0.0), delta)),
    );
    let mut f = fo;
    for c in 0..3 {
        let rotated = v.select(no_stored, fo[c], v.mul(p[c], series));
        f[c] = v.add(v.mul(rotated, rescale), v.mul(slip[c], stiffness));
    }
    let sliding = v.lt(v.mul(coulomb, coulomb), dot3(v, &f, &f));
    let exact = v.and(v.and(rotation_exact, rescale_exact), v.not(sliding));
    let normal = v.add(force_n, damp);

    // set_lane: the empty contact where the pair does not touch
    let zero = k(0.0);
    let lever = cross3(v, &n, &f);
    let (mut force, mut tangential, mut torque) = (f, f, f);
    for c in 0..3 {
        force[c] = v.select(touching, v.sub(f[c], v.mul(n[c], normal)), zero);
        tangential[c] = v.select(touching, f[c], zero);
        torque[c] = v.select(touching, lever[c], zero);
    }
    // SAFETY: the caller's promise
    unsafe {
        v.store(
            out.delta.as_mut_ptr().add(l),
            v.select(touching, delta, zero),
        );
        v.store(out.r_star.as_mut_ptr().add(l), r_star);
        set_row3(v, &mut out.force, l, &force);
        set_row3(v, &mut out.tangential, l, &tangential);
        set_row3(v, &mut out.lever, l, &torque);
    }
    let exact_bits = v.bits(exact);
    for e in 0..V::N {
        out.touching[l + e] = touching_bits >> e & 1 == 1;
        out.exact[l + e] = exact_bits >> e & 1 == 1;
    }
    let over = v.or(v.lt(v.mul(k(limit), r_star), delta), v.is_nan(delta));
    (touching_bits & !exact_bits, touching_bits & v.bits(over))
}

/// Particle data of a block's pairs by vector gathers, `V::N` lanes at a
/// time.
///
/// # Safety
/// Every index is < the length of every particle array.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
#[allow(clippy::too_many_arguments)] // the block, its indices and what to load
unsafe fn gather_lanes<V: Lanes>(
    lanes: V,
    p: &Particles,
    index_i: &[i32; LANES],
    index_j: &[i32; LANES],
    b: &mut Block,
    frictional: bool,
    mass: bool,
    radii: bool,
) {
    let pos = p.position.as_ptr() as *const f64;
    let vel = p.velocity.as_ptr() as *const f64;
    let spin = p.spin.as_ptr() as *const f64;
    for l in (0..LANES).step_by(V::N) {
        // SAFETY: the indices are those of particles (the caller's
        // promise), 3 doubles each; lanes l..l + N of each block row exist
        unsafe {
            let ii = lanes.load_index(index_i.as_ptr().add(l));
            let jj = lanes.load_index(index_j.as_ptr().add(l));
            for c in 0..3 {
                let ic = lanes.scale_index(ii, 3, c as i32);
                let jc = lanes.scale_index(jj, 3, c as i32);
                lanes.store(b.si[c].as_mut_ptr().add(l), lanes.gather(pos, ic));
                lanes.store(b.sj[c].as_mut_ptr().add(l), lanes.gather(pos, jc));
                let (vi, vj) = (lanes.gather(vel, ic), lanes.gather(vel, jc));
                lanes.store(b.dv[c].as_mut_ptr().add(l), lanes.sub(vj, vi));
                if frictional {
                    lanes.store(b.wi[c].as_mut_ptr().add(l), lanes.gather(spin, ic));
                    lanes.store(b.wj[c].as_mut_ptr().add(l), lanes.gather(spin, jc));
                }
            }
            if radii {
                let r = p.radius.as_ptr();
                lanes.store(b.ri.as_mut_ptr().add(l), lanes.gather(r, ii));
                lanes.store(b.rj.as_mut_ptr().add(l), lanes.gather(r, jj));
            }
            if mass {
                let m = p.inv_mass.as_ptr();
                let (mi, mj) = (lanes.gather(m, ii), lanes.gather(m, jj));
                lanes.store(b.inv_m.as_mut_ptr().add(l), lanes.add(mi, mj));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    //! The kernel against the law called pair by pair ([`scalar_chunk`], the
    //! way the engine evaluated pairs before the blocked kernel), on every
    //! instruction set this CPU has, in uneven tasks.
    use super::*;
    use crate::contact::{Frictionless, HertzMindlin, NormalDamping, TangentialVariant};
    use crate::material::{Material, effective_shear, effective_young};
    use crate::rng::SplitMix64;
    use crate::simd::{Isa, LIMIT_TEST_LOCK, detected, set_isa_limit};
    use nalgebra::Matrix3;

    /// One radius anywhere unlike the rest (in the first run of 64, at a
    /// run's edge, in a short last run), or a NaN, makes the radii not
    /// uniform.
    #[test]
    fn uniform_radius_finds_any_radius_unlike_the_first() {
        assert_eq!(uniform_radius(&[]), None);
        assert_eq!(uniform_radius(&[2.5e-4; 130]), Some(2.5e-4));
        for odd in [1, 63, 64, 127, 128, 129] {
            let mut radius = vec![1e-4; 130];
            radius[odd] = 1.0000000000000002e-4;
            assert_eq!(uniform_radius(&radius), None, "radius {odd} differs");
            radius[odd] = f64::NAN;
            assert_eq!(uniform_radius(&radius), None, "radius {odd} is NaN");
        }
    }

    /// A dense random scene: polydisperse spheres at random places in a
    /// sheared cell (so overlaps reach far beyond any physical packing),
    /// random motion and spins fast enough that some contact frames turn by
    /// more than the series' range in one step, and stored tangential forces
    /// from zero (new contacts) to beyond the Coulomb limit (sliding).
    fn scene(seed: u64) -> (Cell, Particles, NeighborList, Vec<ContactHistory>) {
        let mut rng = SplitMix64::new(seed);
        let r0 = 1e-4;
        let n = 600;
        let mut h = Matrix3::identity() * (14.0 * r0);
        h[(0, 1)] = 3.0 * r0;
        h[(2, 0)] = -2.0 * r0;
        let cell = Cell::new(h).unwrap();
        let position = (0..n)
            .map(|_| Vector3::new(rng.uniform(), rng.uniform(), rng.uniform()))
            .collect();
        let spread = if seed % 2 == 1 { 0.4 } else { 0.0 };
        let radius = (0..n)
            .map(|_| r0 * (1.0 - spread / 2.0 + spread * rng.uniform()))
            .collect();
        let mut p = Particles::new(position, radius, &Material::GLASS).unwrap();
        for i in 0..n {
            let mut v = || {
                Vector3::new(rng.uniform(), rng.uniform(), rng.uniform()) * 2.0
                    - Vector3::repeat(1.0)
            };
            p.velocity[i] = v();
            p.spin[i] = v() * if i % 3 == 0 { 2e5 } else { 1e3 };
        }
        let nl = NeighborList::build(&cell, &p.position, &p.radius, 0.1 * r0).unwrap();
        let history = (0..nl.len())
            .map(|q| {
                let mut t = Vector3::new(rng.uniform(), rng.uniform(), rng.uniform())
                    - Vector3::repeat(0.5);
                t *= [0.0, 1e-4, 1e-2, 1.0][q % 4];
                let delta = [0.0, 1e-7, 1e-6, 1e-5][(q / 4) % 4] * rng.uniform();
                // as in the engine: a pair apart has no stored force
                if delta == 0.0 {
                    t = Vector3::zeros();
                }
                ContactHistory {
                    tangential: t,
                    delta,
                }
            })
            .collect();
        (cell, p, nl, history)
    }

    /// What the kernel reads for `law` on a test scene (no overlap limit
    /// that its overlaps could reach).
    fn kernel_scene<'a, L>(
        law: &'a L,
        cell: &'a Cell,
        p: &'a Particles,
        nl: &'a NeighborList,
        dt: f64,
    ) -> Scene<'a, L> {
        Scene {
            law,
            cell,
            particles: p,
            neighbors: nl,
            dt,
            max_overlap: 10.0,
            uniform_radius: uniform_radius(&p.radius),
        }
    }

    fn bits(hs: &[ContactHistory], os: &[PairOutput]) -> Vec<u64> {
        let mut v = Vec::new();
        for (h, o) in hs.iter().zip(os) {
            v.extend(
                h.tangential
                    .iter()
                    .chain(&o.force)
                    .chain(&o.lever)
                    .map(|x| x.to_bits()),
            );
            v.push(h.delta.to_bits());
        }
        v
    }

    fn check_law<L: ContactLaw>(law: &L, what: &str) {
        let dt = 2e-8;
        for seed in 1..5 {
            // odd seeds: radii from 0.8 to 1.2 R; even: all R
            let (cell, p, nl, history) = scene(seed);
            // the reference: the pairs one at a time (the engine's loop
            // before the blocked kernel), the whole list in one task
            let scene = kernel_scene(law, &cell, &p, &nl, dt);
            let mut reference = Histories::from(history.clone());
            let mut ref_o = vec![PairOutput::default(); nl.len()];
            scalar_chunk(
                &scene,
                PairsMut {
                    first: 0,
                    tangential: reference.tangential.slice_mut(0..nl.len()),
                    delta: &mut reference.delta,
                    output: &mut ref_o,
                    stress: None,
                },
            );
            let ref_h = Vec::from(reference);
            let touching = ref_h.iter().filter(|h| h.delta > 0.0).count();
            assert!(
                touching > nl.len() / 4 && touching < nl.len(),
                "{what}: scene"
            );
            let _only_us = LIMIT_TEST_LOCK.lock().unwrap_or_else(|e| e.into_inner());
            for isa in Isa::ALL.into_iter().filter(|&i| i <= detected()) {
                set_isa_limit(isa);
                let mut hs = Histories::from(history.clone());
                let mut os = vec![PairOutput::default(); nl.len()];
                // uneven chunks, as the engine's last chunk is
                let mut first = 0;
                for len in [200, 1, 64, 65].into_iter().cycle() {
                    let end = (first + len).min(nl.len());
                    let pairs = PairsMut {
                        first,
                        tangential: hs.tangential.slice_mut(first..end),
                        delta: &mut hs.delta[first..end],
                        output: &mut os[first..end],
                        stress: None,
                    };
                    evaluate_chunk(&scene, pairs);
                    first = end;
                    if first == nl.len() {
                        break;
                    }
                }
                set_isa_limit(Isa::Avx512);
                assert!(
                    bits(&Vec::from(hs), &os) == bits(&ref_h, &ref_o),
                    "{what}, seed {seed}: the {} kernel differs from the per-pair law",
                    isa.name()
                );
            }
        }
    }

    fn hertz_mindlin(damping: Option<NormalDamping>, variant: TangentialVariant) -> HertzMindlin {
        let m = Material::GLASS;
        HertzMindlin {
            e_star: effective_young(&m, &m),
            g_star: effective_shear(&m, &m),
            friction: 0.5,
            damping,
            variant,
        }
    }

    /// The stress the kernel sums as it goes against the stress pass over
    /// the outputs it wrote, bit for bit, on every instruction set, in tasks
    /// of whole stress chunks.
    fn check_stress<L: ContactLaw>(law: &L, what: &str) {
        use crate::pair_passes::{PairView, stress_sums};
        for seed in 1..5 {
            let (cell, p, nl, history) = scene(seed);
            let scene = kernel_scene(law, &cell, &p, &nl, 2e-8);
            let m = nl.len();
            let _only_us = LIMIT_TEST_LOCK.lock().unwrap_or_else(|e| e.into_inner());
            for isa in Isa::ALL.into_iter().filter(|&i| i <= detected()) {
                set_isa_limit(isa);
                let mut hs = Histories::from(history.clone());
                let mut os = vec![PairOutput::default(); m];
                let mut partials = vec![StressSums::default(); m.div_ceil(STRESS_CHUNK)];
                let mut first = 0;
                for chunks in [4, 1, 2].into_iter().cycle() {
                    let end = (first + chunks * STRESS_CHUNK).min(m);
                    let pairs = PairsMut {
                        first,
                        tangential: hs.tangential.slice_mut(first..end),
                        delta: &mut hs.delta[first..end],
                        output: &mut os[first..end],
                        stress: Some(
                            &mut partials[first / STRESS_CHUNK..end.div_ceil(STRESS_CHUNK)],
                        ),
                    };
                    evaluate_chunk(&scene, pairs);
                    first = end;
                    if first == m {
                        break;
                    }
                }
                set_isa_limit(Isa::Avx512);
                let view = PairView {
                    cell: &cell,
                    position: &p.position,
                    radius: &p.radius,
                    neighbors: &nl,
                    delta: &hs.delta,
                };
                let bits = |s: &StressSums| -> Vec<u64> {
                    s.0.iter().chain(s.1.iter()).map(|x| x.to_bits()).collect()
                };
                assert!(m > 3 * STRESS_CHUNK, "{what}: scene");
                // chunk by chunk, as the stress pass sums them
                for (c, got) in partials.iter().enumerate() {
                    let range = c * STRESS_CHUNK..((c + 1) * STRESS_CHUNK).min(m);
                    let expected = stress_sums(&view, &os, range, L::FRICTIONAL);
                    assert!(got.0.norm() > 0.0, "{what}: no stress in chunk {c}");
                    assert_eq!(
                        bits(got),
                        bits(&expected),
                        "{what}, seed {seed}, chunk {c}: the {} kernel's stress",
                        isa.name()
                    );
                }
            }
        }
    }

    #[test]
    fn kernel_sums_the_stress_of_the_stress_pass_bit_for_bit() {
        check_stress(
            &hertz_mindlin(None, TangentialVariant::Rescale),
            "Hertz-Mindlin",
        );
        let m = Material::GLASS;
        check_stress(
            &Frictionless {
                e_star: effective_young(&m, &m),
                damping: None,
            },
            "frictionless",
        );
    }

    #[test]
    fn kernel_equals_the_per_pair_law_bit_for_bit() {
        let damped = Some(NormalDamping::from_restitution(0.5).unwrap());
        check_law(
            &hertz_mindlin(None, TangentialVariant::Rescale),
            "Hertz-Mindlin",
        );
        check_law(
            &hertz_mindlin(damped, TangentialVariant::Rescale),
            "damped Hertz-Mindlin",
        );
        check_law(
            &hertz_mindlin(None, TangentialVariant::Plain),
            "plain Mindlin",
        );
        let m = Material::GLASS;
        let e_star = effective_young(&m, &m);
        check_law(
            &Frictionless {
                e_star,
                damping: None,
            },
            "frictionless",
        );
        check_law(
            &Frictionless {
                e_star,
                damping: damped,
            },
            "damped frictionless",
        );
    }

    #[test]
    fn the_scene_has_every_case() {
        // sliding contacts, turns beyond the series, unloading: the rare
        // lanes of the kernel must occur, or the test above proves little
        let (cell, p, nl, history) = scene(1);
        let law = hertz_mindlin(None, TangentialVariant::Rescale);
        let (mut sliding, mut inexact, mut touching) = (0, 0, 0);
        for (q, h) in history.iter().enumerate() {
            let (i, j) = (nl.pair_i[q] as usize, nl.pair_j[q] as usize);
            let mut b = Block::default();
            set3(&mut b.si, 0, &p.position[i]);
            set3(&mut b.sj, 0, &p.position[j]);
            set3(&mut b.dv, 0, &(p.velocity[j] - p.velocity[i]));
            set3(&mut b.wi, 0, &p.spin[i]);
            set3(&mut b.wj, 0, &p.spin[j]);
            (b.ri[0], b.rj[0]) = (p.radius[i], p.radius[j]);
            set3(&mut b.ft, 0, &h.tangential);
            b.delta_old[0] = h.delta;
            let shape = Shape { r_star: 0.0 };
            let (n, delta, t) = lane_geometry(&cell, &b, 0);
            let (kin, hist) = lane_kinematics::<false>(&b, &shape, 0, n, delta);
            if t {
                touching += 1;
                let (cf, exact) = law.contact_common(&kin, &hist, 2e-8);
                sliding += cf.sliding as usize;
                inexact += !exact as usize;
            }
        }
        assert!(touching > 100, "{touching} contacts");
        assert!(sliding > 10 && sliding < touching / 2, "{sliding} sliding");
        assert!(
            inexact > sliding,
            "{inexact} inexact lanes, {sliding} sliding"
        );
    }
}
