//! Which vector instructions the hot loops use.
//!
//! The crate is built for baseline x86-64 (SSE2). The pair kernel has a
//! blocked copy built for AVX-512, chosen at run time where the CPU has it;
//! elsewhere the pairs are evaluated one at a time. Neither fuses a multiply
//! and an add or reorders a sum, so both give the same bits;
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

/// Element `c` (0, 1, 2) of eight 3-vectors side by side takes particle
/// factors `f` (one per lane) spread over their components: register c of
/// [`to_triples`]'s layout.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) fn spread_over_triples(
    f: std::arch::x86_64::__m512d,
    c: usize,
) -> std::arch::x86_64::__m512d {
    // element e of register c belongs to particle (8c + e) / 3
    let of: [i64; 8] = std::array::from_fn(|e| ((8 * c + e) / 3) as i64);
    std::arch::x86_64::_mm512_permutexvar_pd(indices(of), f)
}

/// Eight 3-vectors side by side (x0 y0 z0 x1 ..., three registers) to one
/// register per component.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) fn to_components(a: [std::arch::x86_64::__m512d; 3]) -> [std::arch::x86_64::__m512d; 3] {
    use std::arch::x86_64::*;
    // component c of particle p is element 3p + c of the 24: the first 16
    // come from the first two registers, the rest from the third
    std::array::from_fn(|c| {
        let flat = |p: usize| 3 * p + c;
        let lo: [i64; 8] = std::array::from_fn(|p| if flat(p) < 16 { flat(p) as i64 } else { 0 });
        let two = _mm512_permutex2var_pd(a[0], indices(lo), a[1]);
        let hi: [i64; 8] = std::array::from_fn(|p| {
            if flat(p) < 16 {
                p as i64
            } else {
                (8 + flat(p) - 16) as i64
            }
        });
        _mm512_permutex2var_pd(two, indices(hi), a[2])
    })
}

/// A permutation's index register, element 0 first.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn indices(e: [i64; 8]) -> std::arch::x86_64::__m512i {
    std::arch::x86_64::_mm512_set_epi64(e[7], e[6], e[5], e[4], e[3], e[2], e[1], e[0])
}

/// The inverse of [`to_components`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) fn to_triples(x: [std::arch::x86_64::__m512d; 3]) -> [std::arch::x86_64::__m512d; 3] {
    use std::arch::x86_64::*;
    // element e of register r is component (8r + e) % 3 of particle (8r + e) / 3
    std::array::from_fn(|r| {
        let xy: [i64; 8] = std::array::from_fn(|e| {
            let (p, c) = ((8 * r + e) / 3, (8 * r + e) % 3);
            // x from the first source, y from the second, z filled below
            if c == 1 { 8 + p as i64 } else { p as i64 }
        });
        let two = _mm512_permutex2var_pd(x[0], indices(xy), x[1]);
        let z: [i64; 8] = std::array::from_fn(|e| {
            let (p, c) = ((8 * r + e) / 3, (8 * r + e) % 3);
            if c == 2 { 8 + p as i64 } else { e as i64 }
        });
        _mm512_permutex2var_pd(two, indices(z), x[2])
    })
}
