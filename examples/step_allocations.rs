//! How many heap allocations a time step makes, on 1 and 2 threads (a
//! counting allocator around the system's):
//! `cargo run --release --example step_allocations -- 1000 [CACHE_FILE]`.
//! Each allocation is a call into malloc and a free later, often on the
//! other member's thread; the count is exact where a timing drowns in a
//! VM's noise.
use std::alloc::{GlobalAlloc, Layout, System as SystemAlloc};
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static BYTES: AtomicU64 = AtomicU64::new(0);

// SAFETY: forwards every call to the system allocator unchanged; the counts
// are relaxed atomics that allocate nothing.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(layout.size() as u64, Ordering::Relaxed);
        // SAFETY: the caller's contract is the system allocator's.
        unsafe { SystemAlloc.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { SystemAlloc.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(new_size as u64, Ordering::Relaxed);
        // SAFETY: as above.
        unsafe { SystemAlloc.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn main() {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().map(|s| s.parse().unwrap()).unwrap_or(1000);
    let cache = args.next();
    let sys = shearband::bench::cached_dense_glass_packing(n, cache.as_deref()).unwrap();
    let steps = 1280; // ten time-step checks
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let mut s = sys.clone();
        pool.install(|| s.run(16).unwrap()); // the team started, the balance learned
        let (a0, b0) = (
            ALLOCATIONS.load(Ordering::Relaxed),
            BYTES.load(Ordering::Relaxed),
        );
        pool.install(|| s.run(steps).unwrap());
        let a = ALLOCATIONS.load(Ordering::Relaxed) - a0;
        let b = BYTES.load(Ordering::Relaxed) - b0;
        println!(
            "N={n} threads={threads}: {:.2} allocations a step, {:.0} bytes a step",
            a as f64 / steps as f64,
            b as f64 / steps as f64
        );
    }
}
