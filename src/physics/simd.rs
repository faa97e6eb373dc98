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
