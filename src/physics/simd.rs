//! Which vector instructions the hot loops use.
//!
//! The crate is built for baseline x86-64 (SSE2). The pair kernel is also
//! compiled for AVX2 and for AVX-512, and the widest copy the CPU supports is
//! chosen at run time. No copy fuses a multiply and an add or reorders a
//! sum, so all give the same bits; [`set_isa_limit`] lets tests and
//! benchmarks run the narrower ones to show it.

use std::sync::atomic::{AtomicU8, Ordering};

/// An instruction set the kernel has a copy for, narrowest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Isa {
    /// What every x86-64 (or other) CPU runs: SSE2 on x86-64.
    Baseline = 0,
    Avx2 = 1,
    Avx512 = 2,
}

impl Isa {
    pub const ALL: [Isa; 3] = [Isa::Baseline, Isa::Avx2, Isa::Avx512];

    pub fn name(self) -> &'static str {
        match self {
            Isa::Baseline => "baseline",
            Isa::Avx2 => "avx2",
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
        if std::is_x86_feature_detected!("avx2") {
            return Isa::Avx2;
        }
    }
    Isa::Baseline
}

static LIMIT: AtomicU8 = AtomicU8::new(Isa::Avx512 as u8);

/// Use no wider instructions than `limit` from now on (process-wide).
pub fn set_isa_limit(limit: Isa) {
    LIMIT.store(limit as u8, Ordering::Relaxed);
}

/// What the kernel runs: the detected set, capped by [`set_isa_limit`].
pub fn active() -> Isa {
    let limit = match LIMIT.load(Ordering::Relaxed) {
        0 => Isa::Baseline,
        1 => Isa::Avx2,
        _ => Isa::Avx512,
    };
    detected().min(limit)
}
