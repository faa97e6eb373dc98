//! Which vector instructions the hot loops use, and the lanes they use them
//! through.
//!
//! The crate is built for baseline x86-64 (SSE2). Each hot loop (the pair
//! kernel, the passes over the pairs, the gather and kick, the first kick
//! and drift) has one body, generic over a [`Lanes`] type: [`Avx512`] (eight
//! doubles per register) or [`Avx2`] (four). A thin wrapper per instruction
//! set compiles that body with its features enabled, and the run-time
//! choice ([`active`]) picks the widest the CPU has. Without AVX2 the loops
//! take one pair or particle at a time, which is the order every copy
//! follows: no copy fuses a multiply and an add or reorders a sum, so every
//! path gives the same bits, and a checkpoint does not depend on the CPU.
//!
//! [`set_isa_limit`] (or the environment variable
//! `SHEARBAND_ISA=baseline|avx2|avx512`, checked by [`isa_from_env`]) runs a
//! narrower path on any CPU, for tests and benchmarks.
//!
//! Unsafe surface: a lane type can only be made where the CPU has its
//! instructions ([`Avx2::new`], [`Avx512::new`]), so its arithmetic is safe
//! to call; what reads or writes memory through a pointer (loads, stores,
//! gathers) is `unsafe`, with the pointer's validity the caller's promise.

use std::sync::atomic::{AtomicU8, Ordering};

/// An instruction set the kernel has a copy for, narrowest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Isa {
    /// What every x86-64 (or other) CPU runs: SSE2 on x86-64, one pair or
    /// particle at a time.
    Baseline = 0,
    /// AVX2: four doubles per register (most AMD and many Intel CPUs).
    Avx2 = 1,
    /// AVX-512F: eight doubles per register.
    Avx512 = 2,
}

impl Isa {
    pub const ALL: [Isa; 3] = [Isa::Baseline, Isa::Avx2, Isa::Avx512];

    pub fn parse(name: &str) -> Option<Isa> {
        Isa::ALL.into_iter().find(|i| i.name() == name)
    }

    pub fn name(self) -> &'static str {
        match self {
            Isa::Baseline => "baseline",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    fn from_u8(v: u8) -> Isa {
        match v {
            0 => Isa::Baseline,
            1 => Isa::Avx2,
            _ => Isa::Avx512,
        }
    }
}

/// The widest instruction set this CPU has (cached by the standard library).
pub fn detected() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            return Isa::Avx512;
        }
        if std::is_x86_feature_detected!("avx2") {
            return Isa::Avx2;
        }
    }
    Isa::Baseline
}

/// `SHEARBAND_ISA` refused: a name that is no path, or a path this CPU lacks.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IsaError {
    #[error("SHEARBAND_ISA = {0:?} is no instruction-set path; allowed: baseline, avx2, avx512")]
    Unknown(String),
    #[error(
        "SHEARBAND_ISA = {asked} asks for a path this CPU lacks (it has {has}; allowed here: {allowed})"
    )]
    Unsupported {
        asked: &'static str,
        has: &'static str,
        allowed: String,
    },
}

/// The path `SHEARBAND_ISA` forces, if set: an error if the name is no
/// path or the CPU lacks it (the CLI checks this before any work).
pub fn isa_from_env() -> Result<Option<Isa>, IsaError> {
    let Ok(name) = std::env::var("SHEARBAND_ISA") else {
        return Ok(None);
    };
    let isa = Isa::parse(name.trim()).ok_or(IsaError::Unknown(name.clone()))?;
    let has = detected();
    if isa > has {
        let allowed: Vec<&str> = Isa::ALL
            .into_iter()
            .filter(|&i| i <= has)
            .map(Isa::name)
            .collect();
        return Err(IsaError::Unsupported {
            asked: isa.name(),
            has: has.name(),
            allowed: allowed.join(", "),
        });
    }
    Ok(Some(isa))
}

/// The cap; `UNSET` until first read (then `SHEARBAND_ISA`, else none).
static LIMIT: AtomicU8 = AtomicU8::new(UNSET);
const UNSET: u8 = u8::MAX;

/// Held by tests that change the limit, so that no test runs another's copy.
#[cfg(test)]
pub(crate) static LIMIT_TEST_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Use no wider instructions than `limit` from now on (process-wide).
pub fn set_isa_limit(limit: Isa) {
    LIMIT.store(limit as u8, Ordering::Relaxed);
}

/// What the hot loops run: the detected set, capped by [`set_isa_limit`] or
/// `SHEARBAND_ISA` (a name [`isa_from_env`] refuses caps nothing here:
/// the CLI has refused it already).
pub fn active() -> Isa {
    let mut limit = LIMIT.load(Ordering::Relaxed);
    if limit == UNSET {
        limit = isa_from_env().ok().flatten().unwrap_or(Isa::Avx512) as u8;
        LIMIT.store(limit, Ordering::Relaxed);
    }
    detected().min(Isa::from_u8(limit))
}

/// What the CPU calls itself (`model name` in /proc/cpuinfo), for benchmarks.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, m)| m.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

/// Registers of `N` doubles, their masks and their 32-bit gather indices:
/// the operations the hot loops' bodies are written in, for one
/// instruction set. A value of the type is the proof that the CPU has it.
///
/// Every operation is the IEEE operation on each lane (no fused
/// multiply-add), so a body gives the same bits at every width.
///
/// A body written in these is `#[inline(always)]` and is compiled inside a
/// `#[target_feature]` wrapper per instruction set. It must not call them
/// from a closure or an iterator adaptor: those are functions of their own,
/// without the wrapper's features, and the instructions would not inline
/// into them (each would become a call).
#[cfg(target_arch = "x86_64")]
#[allow(clippy::needless_range_loop)] // loops over the three registers index several arrays
pub(crate) trait Lanes: Copy {
    /// Doubles per register.
    const N: usize;
    type F: Copy;
    type Mask: Copy;
    type Index: Copy;

    fn splat(self, x: f64) -> Self::F;
    fn add(self, a: Self::F, b: Self::F) -> Self::F;
    fn sub(self, a: Self::F, b: Self::F) -> Self::F;
    fn mul(self, a: Self::F, b: Self::F) -> Self::F;
    /// max(a, b) with `b` where either is NaN (so `max(d, acc)` leaves a
    /// NaN `d` out, as `f64::max` does).
    fn max(self, a: Self::F, b: Self::F) -> Self::F;
    /// Whether the pair kernel runs the Hertz-Mindlin law's common case
    /// written in these lanes ([`crate::kernel`]) rather than the law's
    /// per-pair code in a loop the compiler vectorizes: the compiler does
    /// that loop for AVX-512 but not for AVX2.
    const EXPLICIT_LAW: bool;
    fn div(self, a: Self::F, b: Self::F) -> Self::F;
    fn sqrt(self, a: Self::F) -> Self::F;
    fn abs(self, a: Self::F) -> Self::F;
    /// The comparisons of Rust's operators (false where either is NaN).
    fn lt(self, a: Self::F, b: Self::F) -> Self::Mask;
    fn le(self, a: Self::F, b: Self::F) -> Self::Mask;
    fn eq(self, a: Self::F, b: Self::F) -> Self::Mask;
    /// Lanes that are NaN.
    fn is_nan(self, a: Self::F) -> Self::Mask;
    fn and(self, a: Self::Mask, b: Self::Mask) -> Self::Mask;
    fn or(self, a: Self::Mask, b: Self::Mask) -> Self::Mask;
    fn not(self, a: Self::Mask) -> Self::Mask;
    /// `a` on the lanes of `m`, `b` elsewhere.
    fn select(self, m: Self::Mask, a: Self::F, b: Self::F) -> Self::F;
    /// Bit l set where lane l of `m` is on: the inverse of [`Self::mask`].
    fn bits(self, m: Self::Mask) -> u32;
    /// Lane l on where bit l of `bits` is set.
    fn mask(self, bits: u32) -> Self::Mask;
    /// a + b on the lanes of `m`, a elsewhere.
    fn add_where(self, m: Self::Mask, a: Self::F, b: Self::F) -> Self::F;
    /// a - b on the lanes of `m`, a elsewhere.
    fn sub_where(self, m: Self::Mask, a: Self::F, b: Self::F) -> Self::F;
    /// Bit l set where |lane l| <= 1e300 (NaN fails).
    fn finite_bits(self, x: Self::F) -> u32;
    /// Index lanes `k i + c`.
    fn scale_index(self, i: Self::Index, k: i32, c: i32) -> Self::Index;

    /// # Safety
    /// `p..p + N` are readable doubles.
    unsafe fn load(self, p: *const f64) -> Self::F;
    /// # Safety
    /// `p..p + N` are writable doubles.
    unsafe fn store(self, p: *mut f64, x: Self::F);
    /// # Safety
    /// `p..p + N` are readable i32s.
    unsafe fn load_index(self, p: *const i32) -> Self::Index;
    /// Lane l: `base[i_l]`.
    ///
    /// # Safety
    /// Every `base + i_l` is a readable double.
    unsafe fn gather(self, base: *const f64, i: Self::Index) -> Self::F;
    /// Lane l: `base[i_l]` on the lanes of `m`, 0 elsewhere.
    ///
    /// # Safety
    /// Every `base + i_l` is a readable double, on the lanes off `m` too.
    unsafe fn gather_where(self, m: Self::Mask, base: *const f64, i: Self::Index) -> Self::F;

    /// `N` 3-vectors side by side (three registers; element 3p + c of the
    /// 3N is component c of vector p) to one register per component.
    fn to_components(self, a: [Self::F; 3]) -> [Self::F; 3];
    /// The inverse of [`Self::to_components`].
    fn to_triples(self, x: [Self::F; 3]) -> [Self::F; 3];
    /// One factor per vector (lane p of `f`) spread over the elements of
    /// register `r` of `N` 3-vectors side by side.
    fn spread_over_triples(self, f: Self::F, r: usize) -> Self::F;

    /// x + by m element by element, for `N` 3-vectors side by side and one
    /// factor per vector in `m`: velocity Verlet's kick v + F (inv_mass
    /// dt/2) in the particle arrays' layout.
    #[inline(always)]
    fn add_scaled_triples(self, x: [Self::F; 3], by: [Self::F; 3], m: Self::F) -> [Self::F; 3] {
        let mut out = x;
        for r in 0..3 {
            out[r] = self.add(x[r], self.mul(by[r], self.spread_over_triples(m, r)));
        }
        out
    }
}

// AVX-512: eight 3-vectors side by side fill three registers, x0 y0 z0 x1 y1 z1 x2
// y2 | z2 x3 ... ; element 3p + c of the 24 is component c of particle p.
// The transposes to one register per component and back are two
// two-source permutes per register, with these index tables (an index of 8
// or more names the second source's element minus 8).

/// Component c: particles whose element lies in the first two registers,
/// then the rest from the third.
const COMPONENTS_LO: [[i64; 8]; 3] = components_table(true);
const COMPONENTS_HI: [[i64; 8]; 3] = components_table(false);
/// Register r of the triples: x and y from the x and y registers, then z.
const TRIPLES_XY: [[i64; 8]; 3] = triples_table(true);
const TRIPLES_Z: [[i64; 8]; 3] = triples_table(false);
/// Register r of the triples: the particle of each element.
const SPREAD: [[i64; 8]; 3] = spread_table();

const fn components_table(lo: bool) -> [[i64; 8]; 3] {
    let mut t = [[0i64; 8]; 3];
    let mut c = 0;
    while c < 3 {
        let mut p = 0;
        while p < 8 {
            let flat = 3 * p + c;
            t[c][p] = match (lo, flat < 16) {
                (true, true) => flat as i64,
                (true, false) => 0,
                (false, true) => p as i64,
                (false, false) => (8 + flat - 16) as i64,
            };
            p += 1;
        }
        c += 1;
    }
    t
}

const fn triples_table(xy: bool) -> [[i64; 8]; 3] {
    let mut t = [[0i64; 8]; 3];
    let mut r = 0;
    while r < 3 {
        let mut e = 0;
        while e < 8 {
            let (p, c) = ((8 * r + e) / 3, (8 * r + e) % 3);
            t[r][e] = match (xy, c) {
                (true, 1) => 8 + p as i64,
                (true, _) => p as i64,
                (false, 2) => 8 + p as i64,
                (false, _) => e as i64,
            };
            e += 1;
        }
        r += 1;
    }
    t
}

const fn spread_table() -> [[i64; 8]; 3] {
    let mut t = [[0i64; 8]; 3];
    let mut r = 0;
    while r < 3 {
        let mut e = 0;
        while e < 8 {
            t[r][e] = ((8 * r + e) / 3) as i64;
            e += 1;
        }
        r += 1;
    }
    t
}

/// AVX-512F lanes: eight doubles per register, masks in mask registers.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy)]
pub(crate) struct Avx512(());

/// AVX2 lanes: four doubles per register, masks as all-ones lanes.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy)]
pub(crate) struct Avx2(());

#[cfg(target_arch = "x86_64")]
impl Avx512 {
    /// The lanes, if the CPU has AVX-512F.
    pub(crate) fn new() -> Option<Self> {
        std::is_x86_feature_detected!("avx512f").then_some(Self(()))
    }
}

#[cfg(target_arch = "x86_64")]
impl Avx2 {
    /// The lanes, if the CPU has AVX2.
    pub(crate) fn new() -> Option<Self> {
        std::is_x86_feature_detected!("avx2").then_some(Self(()))
    }
}

/// A permutation's index register, element 0 first.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn indices(e: &[i64; 8]) -> std::arch::x86_64::__m512i {
    std::arch::x86_64::_mm512_set_epi64(e[7], e[6], e[5], e[4], e[3], e[2], e[1], e[0])
}

/// Output register r: a two-source permute of the first two inputs by
/// `first[r]`, then of that and the third by `second[r]`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn permute_three(
    a: [std::arch::x86_64::__m512d; 3],
    first: &[[i64; 8]; 3],
    second: &[[i64; 8]; 3],
) -> [std::arch::x86_64::__m512d; 3] {
    use std::arch::x86_64::*;
    let one = |r: usize| {
        let two = _mm512_permutex2var_pd(a[0], indices(&first[r]), a[1]);
        _mm512_permutex2var_pd(two, indices(&second[r]), a[2])
    };
    [one(0), one(1), one(2)]
}

// SAFETY (every `unsafe` block of this impl): the value exists, so the CPU
// has AVX-512F (`Avx512::new`); the pointer operations are the caller's
// promise, as each method's contract says.
#[cfg(target_arch = "x86_64")]
impl Lanes for Avx512 {
    const N: usize = 8;
    type F = std::arch::x86_64::__m512d;
    type Mask = std::arch::x86_64::__mmask8;
    type Index = std::arch::x86_64::__m256i;

    #[inline(always)]
    fn splat(self, x: f64) -> Self::F {
        unsafe { std::arch::x86_64::_mm512_set1_pd(x) }
    }
    #[inline(always)]
    fn add(self, a: Self::F, b: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm512_add_pd(a, b) }
    }
    #[inline(always)]
    fn sub(self, a: Self::F, b: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm512_sub_pd(a, b) }
    }
    #[inline(always)]
    fn mul(self, a: Self::F, b: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm512_mul_pd(a, b) }
    }
    #[inline(always)]
    fn max(self, a: Self::F, b: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm512_max_pd(a, b) }
    }
    const EXPLICIT_LAW: bool = false;
    #[inline(always)]
    fn div(self, a: Self::F, b: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm512_div_pd(a, b) }
    }
    #[inline(always)]
    fn sqrt(self, a: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm512_sqrt_pd(a) }
    }
    #[inline(always)]
    fn abs(self, a: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm512_abs_pd(a) }
    }
    #[inline(always)]
    fn lt(self, a: Self::F, b: Self::F) -> Self::Mask {
        use std::arch::x86_64::*;
        unsafe { _mm512_cmp_pd_mask::<_CMP_LT_OQ>(a, b) }
    }
    #[inline(always)]
    fn le(self, a: Self::F, b: Self::F) -> Self::Mask {
        use std::arch::x86_64::*;
        unsafe { _mm512_cmp_pd_mask::<_CMP_LE_OQ>(a, b) }
    }
    #[inline(always)]
    fn eq(self, a: Self::F, b: Self::F) -> Self::Mask {
        use std::arch::x86_64::*;
        unsafe { _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(a, b) }
    }
    #[inline(always)]
    fn is_nan(self, a: Self::F) -> Self::Mask {
        use std::arch::x86_64::*;
        unsafe { _mm512_cmp_pd_mask::<_CMP_UNORD_Q>(a, a) }
    }
    #[inline(always)]
    fn and(self, a: Self::Mask, b: Self::Mask) -> Self::Mask {
        a & b
    }
    #[inline(always)]
    fn or(self, a: Self::Mask, b: Self::Mask) -> Self::Mask {
        a | b
    }
    #[inline(always)]
    fn not(self, a: Self::Mask) -> Self::Mask {
        !a
    }
    #[inline(always)]
    fn select(self, m: Self::Mask, a: Self::F, b: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm512_mask_blend_pd(m, b, a) }
    }
    #[inline(always)]
    fn bits(self, m: Self::Mask) -> u32 {
        m as u32
    }
    #[inline(always)]
    fn mask(self, bits: u32) -> Self::Mask {
        bits as u8
    }
    #[inline(always)]
    fn add_where(self, m: Self::Mask, a: Self::F, b: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm512_mask_add_pd(a, m, a, b) }
    }
    #[inline(always)]
    fn sub_where(self, m: Self::Mask, a: Self::F, b: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm512_mask_sub_pd(a, m, a, b) }
    }
    #[inline(always)]
    fn finite_bits(self, x: Self::F) -> u32 {
        use std::arch::x86_64::*;
        unsafe { _mm512_cmp_pd_mask::<_CMP_LE_OQ>(_mm512_abs_pd(x), _mm512_set1_pd(1e300)) as u32 }
    }
    #[inline(always)]
    fn scale_index(self, i: Self::Index, k: i32, c: i32) -> Self::Index {
        use std::arch::x86_64::*;
        unsafe {
            _mm256_add_epi32(
                _mm256_mullo_epi32(i, _mm256_set1_epi32(k)),
                _mm256_set1_epi32(c),
            )
        }
    }
    #[inline(always)]
    unsafe fn load(self, p: *const f64) -> Self::F {
        unsafe { std::arch::x86_64::_mm512_loadu_pd(p) }
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f64, x: Self::F) {
        unsafe { std::arch::x86_64::_mm512_storeu_pd(p, x) }
    }
    #[inline(always)]
    unsafe fn load_index(self, p: *const i32) -> Self::Index {
        use std::arch::x86_64::*;
        unsafe { _mm256_loadu_si256(p as *const __m256i) }
    }
    #[inline(always)]
    unsafe fn gather(self, base: *const f64, i: Self::Index) -> Self::F {
        unsafe { std::arch::x86_64::_mm512_i32gather_pd::<8>(i, base) }
    }
    #[inline(always)]
    unsafe fn gather_where(self, m: Self::Mask, base: *const f64, i: Self::Index) -> Self::F {
        use std::arch::x86_64::*;
        unsafe { _mm512_mask_i32gather_pd::<8>(_mm512_setzero_pd(), m, i, base) }
    }
    #[inline(always)]
    fn to_components(self, a: [Self::F; 3]) -> [Self::F; 3] {
        unsafe { permute_three(a, &COMPONENTS_LO, &COMPONENTS_HI) }
    }
    #[inline(always)]
    fn to_triples(self, x: [Self::F; 3]) -> [Self::F; 3] {
        unsafe { permute_three(x, &TRIPLES_XY, &TRIPLES_Z) }
    }
    #[inline(always)]
    fn spread_over_triples(self, f: Self::F, r: usize) -> Self::F {
        use std::arch::x86_64::*;
        unsafe { _mm512_permutexvar_pd(indices(&SPREAD[r]), f) }
    }
}

// SAFETY (every `unsafe` block of this impl): the value exists, so the CPU
// has AVX2 (`Avx2::new`); the pointer operations are the caller's promise,
// as each method's contract says.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::needless_range_loop)] // loops over the three registers index several arrays
impl Lanes for Avx2 {
    const N: usize = 4;
    type F = std::arch::x86_64::__m256d;
    type Mask = std::arch::x86_64::__m256d;
    type Index = std::arch::x86_64::__m128i;

    #[inline(always)]
    fn splat(self, x: f64) -> Self::F {
        unsafe { std::arch::x86_64::_mm256_set1_pd(x) }
    }
    #[inline(always)]
    fn add(self, a: Self::F, b: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm256_add_pd(a, b) }
    }
    #[inline(always)]
    fn sub(self, a: Self::F, b: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm256_sub_pd(a, b) }
    }
    #[inline(always)]
    fn mul(self, a: Self::F, b: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm256_mul_pd(a, b) }
    }
    #[inline(always)]
    fn max(self, a: Self::F, b: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm256_max_pd(a, b) }
    }
    const EXPLICIT_LAW: bool = true;
    #[inline(always)]
    fn div(self, a: Self::F, b: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm256_div_pd(a, b) }
    }
    #[inline(always)]
    fn sqrt(self, a: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm256_sqrt_pd(a) }
    }
    #[inline(always)]
    fn abs(self, a: Self::F) -> Self::F {
        use std::arch::x86_64::*;
        unsafe { _mm256_andnot_pd(_mm256_set1_pd(-0.0), a) }
    }
    #[inline(always)]
    fn lt(self, a: Self::F, b: Self::F) -> Self::Mask {
        use std::arch::x86_64::*;
        unsafe { _mm256_cmp_pd::<_CMP_LT_OQ>(a, b) }
    }
    #[inline(always)]
    fn le(self, a: Self::F, b: Self::F) -> Self::Mask {
        use std::arch::x86_64::*;
        unsafe { _mm256_cmp_pd::<_CMP_LE_OQ>(a, b) }
    }
    #[inline(always)]
    fn eq(self, a: Self::F, b: Self::F) -> Self::Mask {
        use std::arch::x86_64::*;
        unsafe { _mm256_cmp_pd::<_CMP_EQ_OQ>(a, b) }
    }
    #[inline(always)]
    fn is_nan(self, a: Self::F) -> Self::Mask {
        use std::arch::x86_64::*;
        unsafe { _mm256_cmp_pd::<_CMP_UNORD_Q>(a, a) }
    }
    #[inline(always)]
    fn and(self, a: Self::Mask, b: Self::Mask) -> Self::Mask {
        unsafe { std::arch::x86_64::_mm256_and_pd(a, b) }
    }
    #[inline(always)]
    fn or(self, a: Self::Mask, b: Self::Mask) -> Self::Mask {
        unsafe { std::arch::x86_64::_mm256_or_pd(a, b) }
    }
    #[inline(always)]
    fn not(self, a: Self::Mask) -> Self::Mask {
        use std::arch::x86_64::*;
        unsafe { _mm256_xor_pd(a, _mm256_castsi256_pd(_mm256_set1_epi64x(-1))) }
    }
    #[inline(always)]
    fn select(self, m: Self::Mask, a: Self::F, b: Self::F) -> Self::F {
        unsafe { std::arch::x86_64::_mm256_blendv_pd(b, a, m) }
    }
    #[inline(always)]
    fn bits(self, m: Self::Mask) -> u32 {
        unsafe { std::arch::x86_64::_mm256_movemask_pd(m) as u32 }
    }
    #[inline(always)]
    fn mask(self, bits: u32) -> Self::Mask {
        use std::arch::x86_64::*;
        unsafe {
            let lane_bits = _mm256_set_epi64x(8, 4, 2, 1);
            let on = _mm256_and_si256(_mm256_set1_epi64x(bits as i64), lane_bits);
            _mm256_castsi256_pd(_mm256_cmpeq_epi64(on, lane_bits))
        }
    }
    #[inline(always)]
    fn add_where(self, m: Self::Mask, a: Self::F, b: Self::F) -> Self::F {
        use std::arch::x86_64::*;
        unsafe { _mm256_blendv_pd(a, _mm256_add_pd(a, b), m) }
    }
    #[inline(always)]
    fn sub_where(self, m: Self::Mask, a: Self::F, b: Self::F) -> Self::F {
        use std::arch::x86_64::*;
        unsafe { _mm256_blendv_pd(a, _mm256_sub_pd(a, b), m) }
    }
    #[inline(always)]
    fn finite_bits(self, x: Self::F) -> u32 {
        use std::arch::x86_64::*;
        unsafe {
            let abs = _mm256_andnot_pd(_mm256_set1_pd(-0.0), x);
            _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LE_OQ>(abs, _mm256_set1_pd(1e300))) as u32
        }
    }
    #[inline(always)]
    fn scale_index(self, i: Self::Index, k: i32, c: i32) -> Self::Index {
        use std::arch::x86_64::*;
        unsafe { _mm_add_epi32(_mm_mullo_epi32(i, _mm_set1_epi32(k)), _mm_set1_epi32(c)) }
    }
    #[inline(always)]
    unsafe fn load(self, p: *const f64) -> Self::F {
        unsafe { std::arch::x86_64::_mm256_loadu_pd(p) }
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f64, x: Self::F) {
        unsafe { std::arch::x86_64::_mm256_storeu_pd(p, x) }
    }
    #[inline(always)]
    unsafe fn load_index(self, p: *const i32) -> Self::Index {
        use std::arch::x86_64::*;
        unsafe { _mm_loadu_si128(p as *const __m128i) }
    }
    // gathers as four loads: on the AMD CPUs measured, vgatherdpd is
    // slower than the loads it replaces
    #[inline(always)]
    unsafe fn gather(self, base: *const f64, i: Self::Index) -> Self::F {
        use std::arch::x86_64::*;
        unsafe {
            let mut k = [0i32; 4];
            _mm_storeu_si128(k.as_mut_ptr() as *mut __m128i, i);
            _mm256_set_pd(
                *base.offset(k[3] as isize),
                *base.offset(k[2] as isize),
                *base.offset(k[1] as isize),
                *base.offset(k[0] as isize),
            )
        }
    }
    #[inline(always)]
    unsafe fn gather_where(self, m: Self::Mask, base: *const f64, i: Self::Index) -> Self::F {
        // the lanes off m are read too (the contract), then cleared
        unsafe { std::arch::x86_64::_mm256_and_pd(self.gather(base, i), m) }
    }
    // the transposes go through a stack array: plainly right, and they serve
    // only the kicks and the drift, a small share of a step
    #[inline(always)]
    fn to_components(self, a: [Self::F; 3]) -> [Self::F; 3] {
        use std::arch::x86_64::*;
        let mut e = [0.0f64; 12];
        unsafe {
            for r in 0..3 {
                _mm256_storeu_pd(e.as_mut_ptr().add(4 * r), a[r]);
            }
            let mut x = a;
            for c in 0..3 {
                x[c] = _mm256_set_pd(e[9 + c], e[6 + c], e[3 + c], e[c]);
            }
            x
        }
    }
    #[inline(always)]
    fn to_triples(self, x: [Self::F; 3]) -> [Self::F; 3] {
        use std::arch::x86_64::*;
        // element 3p + c of the triples is lane p of component c
        let mut c = [[0.0f64; 4]; 3];
        let mut e = [0.0f64; 12];
        unsafe {
            for k in 0..3 {
                _mm256_storeu_pd(c[k].as_mut_ptr(), x[k]);
            }
            for k in 0..12 {
                e[k] = c[k % 3][k / 3];
            }
            let mut a = x;
            for r in 0..3 {
                a[r] = _mm256_loadu_pd(e.as_ptr().add(4 * r));
            }
            a
        }
    }
    #[inline(always)]
    fn spread_over_triples(self, f: Self::F, r: usize) -> Self::F {
        use std::arch::x86_64::*;
        // register r holds elements 4r..4r + 4: vectors 0 0 0 1 | 1 1 2 2 | 2 3 3 3
        unsafe {
            match r {
                0 => _mm256_permute4x64_pd::<0b01_00_00_00>(f),
                1 => _mm256_permute4x64_pd::<0b10_10_01_01>(f),
                _ => _mm256_permute4x64_pd::<0b11_11_11_10>(f),
            }
        }
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;

    /// Each operation of a lane type against its definition, lane by lane.
    fn check<V: Lanes>(v: V) {
        let n = V::N;
        let reg = |x: &[f64]| unsafe { v.load(x.as_ptr()) };
        let out = |x: V::F| {
            let mut a = [0.0f64; 8];
            unsafe { v.store(a.as_mut_ptr(), x) };
            a[..n].to_vec()
        };
        // 3n elements: element 3p + c is component c of vector p
        let triples: Vec<f64> = (0..3 * n).map(|k| k as f64 + 0.5).collect();
        let regs = [0, 1, 2].map(|r| reg(&triples[r * n..]));
        let comps = v.to_components(regs);
        for (c, x) in comps.iter().enumerate() {
            let want: Vec<f64> = (0..n).map(|p| triples[3 * p + c]).collect();
            assert_eq!(out(*x), want, "component {c}");
        }
        let back = v.to_triples(comps);
        for r in 0..3 {
            assert_eq!(out(back[r]), triples[r * n..(r + 1) * n], "register {r}");
        }
        let factors: Vec<f64> = (0..n).map(|p| 10.0 * p as f64).collect();
        for r in 0..3 {
            let want: Vec<f64> = (0..n).map(|e| factors[(r * n + e) / 3]).collect();
            assert_eq!(out(v.spread_over_triples(reg(&factors), r)), want);
        }
        let all = (1u32 << n) - 1;
        let bits = 0b1010_0110 & all;
        let (a, b) = (reg(&triples), reg(&factors));
        let data = [7.0, -1.0, f64::NAN, f64::INFINITY, 1e300, -2e300, -0.0, 3.0];
        let idx: Vec<i32> = (0..n as i32).map(|l| (5 * l + 3) % 8).collect();
        let i = unsafe { v.load_index(idx.as_ptr()) };
        let gathered = unsafe { out(v.gather(data.as_ptr(), i)) };
        let masked = unsafe { out(v.gather_where(v.mask(bits), data.as_ptr(), i)) };
        let scaled = unsafe { out(v.gather(triples.as_ptr(), v.scale_index(i, 2, 1))) };
        let finite = v.finite_bits(reg(&data));
        for l in 0..n {
            let on = bits >> l & 1 == 1;
            let (al, bl) = (triples[l], factors[l]);
            let add = out(v.add_where(v.mask(bits), a, b))[l];
            let sub = out(v.sub_where(v.mask(bits), a, b))[l];
            assert_eq!(add, if on { al + bl } else { al });
            assert_eq!(sub, if on { al - bl } else { al });
            assert_eq!(gathered[l].to_bits(), data[idx[l] as usize].to_bits());
            let want = if on { data[idx[l] as usize] } else { 0.0 };
            assert_eq!(masked[l].to_bits(), want.to_bits());
            assert_eq!(scaled[l], triples[2 * idx[l] as usize + 1]);
            assert_eq!(finite >> l & 1 == 1, data[l].abs() <= 1e300, "lane {l}");
        }
        // the comparisons, selects and mask logic against Rust's operators
        let x = [1.0, f64::NAN, -0.0, 2.0, 0.0, -3.0, f64::INFINITY, 1.0];
        let y = [1.0, 1.0, 0.0, -2.0, f64::NAN, -3.5, 1.0, 2.0];
        let (xr, yr) = (reg(&x), reg(&y));
        let on = |m: V::Mask| v.bits(m);
        let want = |f: &dyn Fn(f64, f64) -> bool| {
            (0..n)
                .filter(|&l| f(x[l], y[l]))
                .map(|l| 1u32 << l)
                .sum::<u32>()
        };
        assert_eq!(on(v.lt(xr, yr)), want(&|a, b| a < b));
        assert_eq!(on(v.le(xr, yr)), want(&|a, b| a <= b));
        assert_eq!(on(v.eq(xr, yr)), want(&|a, b| a == b));
        assert_eq!(on(v.is_nan(xr)), want(&|a, _| a.is_nan()));
        let (p, q) = (v.lt(xr, yr), v.eq(xr, yr));
        assert_eq!(on(v.and(p, q)), on(p) & on(q));
        assert_eq!(on(v.or(p, q)), on(p) | on(q));
        assert_eq!(on(v.not(p)), !on(p) & all);
        assert_eq!(on(v.mask(bits)), bits);
        let sel = out(v.select(v.mask(bits), xr, yr));
        let (dv, sq, ab) = (out(v.div(xr, yr)), out(v.sqrt(xr)), out(v.abs(xr)));
        for l in 0..n {
            let pick = if bits >> l & 1 == 1 { x[l] } else { y[l] };
            assert_eq!(sel[l].to_bits(), pick.to_bits());
            assert!(dv[l] == x[l] / y[l] || dv[l].is_nan() && (x[l] / y[l]).is_nan());
            assert!(sq[l] == x[l].sqrt() || sq[l].is_nan() && x[l].sqrt().is_nan());
            assert_eq!(ab[l].to_bits(), x[l].abs().to_bits());
        }
        let nan = reg(&[f64::NAN; 8]);
        assert_eq!(
            out(v.max(nan, b)),
            out(b),
            "max leaves a NaN first operand out"
        );
    }

    #[test]
    fn every_lane_type_this_cpu_has_does_what_it_says() {
        let mut checked = 0;
        if let Some(v) = Avx2::new() {
            check(v);
            checked += 1;
        }
        if let Some(v) = Avx512::new() {
            check(v);
            checked += 1;
        }
        println!("lane types checked here: {checked} (CPU: {})", cpu_model());
        assert_eq!(checked, detected() as usize);
    }

    #[test]
    fn a_forced_path_must_be_one_the_cpu_has() {
        let has = detected();
        assert!(Isa::parse("avx1024").is_none());
        for isa in Isa::ALL {
            assert_eq!(Isa::parse(isa.name()), Some(isa));
            assert_eq!(Isa::from_u8(isa as u8), isa);
        }
        // what the error says, without touching the process's environment
        let e = IsaError::Unsupported {
            asked: "avx512",
            has: has.name(),
            allowed: "baseline".into(),
        };
        assert!(e.to_string().contains("SHEARBAND_ISA = avx512"));
        assert!(
            IsaError::Unknown("sse9".into())
                .to_string()
                .contains("baseline, avx2, avx512")
        );
    }
}
