//! Which vector instructions the hot loops use.
//!
//! The crate is built for baseline x86-64 (SSE2). The pair kernel, the
//! passes over the pairs, the gather and the kicks have copies built for
//! AVX-512, chosen at run time where the CPU has it; elsewhere they take one
//! pair or particle at a time. Neither fuses a multiply and an add or
//! reorders a sum, so both give the same bits;
//! [`set_isa_limit`] (or the environment variable
//! `SHEARBAND_ISA=baseline|avx512`) runs the baseline one on any CPU, for
//! tests and benchmarks.

use std::sync::atomic::{AtomicU8, Ordering};

/// An instruction set the kernel has a copy for, narrowest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Isa {
    /// What every x86-64 (or other) CPU runs: SSE2 on x86-64.
    Baseline = 0,
    Avx512 = 1,
}

impl Isa {
    pub const ALL: [Isa; 2] = [Isa::Baseline, Isa::Avx512];

    pub fn parse(name: &str) -> Option<Isa> {
        Isa::ALL.into_iter().find(|i| i.name() == name)
    }

    pub fn name(self) -> &'static str {
        match self {
            Isa::Baseline => "baseline",
            Isa::Avx512 => "avx512",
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
    }
    Isa::Baseline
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

/// What the kernel runs: the detected set, capped by [`set_isa_limit`] or
/// `SHEARBAND_ISA` (an unknown name is ignored).
pub fn active() -> Isa {
    let mut limit = LIMIT.load(Ordering::Relaxed);
    if limit == UNSET {
        let from_env = std::env::var("SHEARBAND_ISA")
            .ok()
            .and_then(|v| Isa::parse(&v));
        limit = from_env.unwrap_or(Isa::Avx512) as u8;
        LIMIT.store(limit, Ordering::Relaxed);
    }
    let limit = if limit == 0 {
        Isa::Baseline
    } else {
        Isa::Avx512
    };
    detected().min(limit)
}

// Eight 3-vectors side by side fill three registers, x0 y0 z0 x1 y1 z1 x2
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

/// A permutation's index register, element 0 first.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn indices(e: &[i64; 8]) -> std::arch::x86_64::__m512i {
    std::arch::x86_64::_mm512_set_epi64(e[7], e[6], e[5], e[4], e[3], e[2], e[1], e[0])
}

/// Per-particle factors `f` (one per lane) spread over the components of
/// register `r` of eight 3-vectors side by side.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) fn spread_over_triples(
    f: std::arch::x86_64::__m512d,
    r: usize,
) -> std::arch::x86_64::__m512d {
    std::arch::x86_64::_mm512_permutexvar_pd(indices(&SPREAD[r]), f)
}

/// Eight 3-vectors side by side (three registers) to one register per
/// component.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) fn to_components(a: [std::arch::x86_64::__m512d; 3]) -> [std::arch::x86_64::__m512d; 3] {
    permute_three(a, &COMPONENTS_LO, &COMPONENTS_HI)
}

/// The inverse of [`to_components`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) fn to_triples(x: [std::arch::x86_64::__m512d; 3]) -> [std::arch::x86_64::__m512d; 3] {
    permute_three(x, &TRIPLES_XY, &TRIPLES_Z)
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

/// x + by m element by element, for eight 3-vectors side by side and one
/// factor per particle in `m`: velocity Verlet's kick v + F (inv_mass dt/2)
/// in the particle arrays' layout.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) fn add_scaled_triples(
    x: [std::arch::x86_64::__m512d; 3],
    by: [std::arch::x86_64::__m512d; 3],
    m: std::arch::x86_64::__m512d,
) -> [std::arch::x86_64::__m512d; 3] {
    use std::arch::x86_64::*;
    let one = |r: usize| _mm512_add_pd(x[r], _mm512_mul_pd(by[r], spread_over_triples(m, r)));
    [one(0), one(1), one(2)]
}
