//! A team of threads for the phases of a time step: the caller and up to
//! `size - 1` helper threads each take one share of a phase's work, as an
//! OpenMP parallel region does.
//!
//! Why not rayon here: a step is three short parallel phases (tens to
//! hundreds of microseconds each), back to back, thousands of times. Rayon's
//! idle workers go to sleep between them, and a sleeping worker takes 5-15 us
//! to wake, or misses the job and leaves it to the caller; a static split over
//! rayon ran as slowly as one thread. The team's helpers spin for a while
//! after each phase (so the next one starts at once), then sleep. Member k
//! takes share k unless it is late (then another member takes it), so a
//! share is normally run by the same core step after step, which finds its
//! particles and pairs in its own cache.
//!
//! Results never depend on the team: a share is a run of items (particles,
//! pairs) whose results do not depend on where the run starts or ends, and
//! what is summed over items is summed in fixed chunks, in chunk order
//! (`par::sum_of_chunks`, the stress partials of the pair kernel), whatever
//! the team's size.
//!
//! The team's size is rayon's thread count where the caller runs
//! (`RAYON_NUM_THREADS`, or the pool it was installed in). Inside
//! [`one_thread_each`] on the caller's thread (each probe of a pipeline's
//! fan-out over rayon's threads), or while another caller holds the team, a
//! caller runs its phases alone, so helpers do not compete with busy rayon
//! threads for the cores (they may still spin for up to 50 us after a
//! phase, beside a rayon region such as a neighbour-list build).
//!
//! Shares must not wait for each other (no barrier or channel between
//! them): on a caller running alone they run one after another.

use smallvec::{SmallVec, smallvec};
use std::any::Any;
use std::cell::UnsafeCell;
use std::ops::Range;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock, TryLockError};
use std::thread::{self, Thread};
use std::time::{Duration, Instant};

/// A phase's per-share lists (cut points, pieces, results), on the stack for
/// teams of up to eight: a step cuts and hands out its work a few times, and
/// with `Vec`s that set-up was most of a step's 32 allocations (N = 1000, two
/// threads; `examples/step_allocations.rs`). Larger teams spill to the heap.
pub type PerShare<T> = SmallVec<[T; 8]>;

/// How long a helper spins for the next phase before it sleeps: longer than
/// the serial gaps inside a step and between steps, short enough that an
/// idle helper costs nothing noticeable.
const SPIN: Duration = Duration::from_micros(50);

/// Run each share `k` of `0..shares` as `f(k)`, on the team where it is free
/// and [`size`] is above 1 (else one after another on the caller), and
/// return the results in share order. `shares` is normally [`size`].
pub fn map_shares<R, F>(shares: usize, f: F) -> PerShare<R>
where
    R: Send,
    F: Fn(usize) -> R + Sync,
{
    let slots: PerShare<Slot<R>> = (0..shares).map(|_| Slot(UnsafeCell::new(None))).collect();
    let run = |k: usize| {
        let r = f(k);
        // SAFETY: share k is run exactly once, by one thread, and the slots
        // are read only after every share has finished.
        unsafe { *slots[k].0.get() = Some(r) };
    };
    match (shares > 1 && shares <= MAX_SIZE && size() > 1)
        .then(acquire)
        .flatten()
    {
        Some(mut team) => team.run(shares, &run),
        None => (0..shares).for_each(run),
    }
    slots
        .into_iter()
        .map(|s| s.0.into_inner().expect("every share ran"))
        .collect()
}

/// `f(i, piece)` for every piece, the team's members each taking a
/// contiguous run of them (normally the same run phase after phase), and the
/// results in piece order.
pub fn map_pieces<P, R, F>(pieces: impl IntoIterator<Item = P>, f: F) -> PerShare<R>
where
    P: Send,
    R: Send,
    F: Fn(usize, P) -> R + Sync,
{
    let cells: PerShare<Slot<P>> = pieces
        .into_iter()
        .map(|p| Slot(UnsafeCell::new(Some(p))))
        .collect();
    let n = cells.len();
    let shares = size().min(n).max(1);
    let runs = map_shares(shares, |k| {
        share(n, shares, k)
            .map(|i| {
                // SAFETY: piece i lies in share k's run only, and share k
                // runs once.
                let piece = unsafe { (*cells[i].0.get()).take() }.expect("piece taken once");
                f(i, piece)
            })
            .collect::<PerShare<R>>()
    });
    runs.into_iter().flatten().collect()
}

/// Where the team's shares of `0..n` start, and `n` at the end: one share
/// per member, each starting at a multiple of `align` (so that it holds whole
/// blocks of the work), as equal as that allows, and no more shares than
/// `n / min_share` (fewer members for less work: below about `min_share`
/// items a share costs more to hand out than it saves; the last share may
/// hold fewer).
pub fn split_points(n: usize, align: usize, min_share: usize) -> PerShare<usize> {
    let align = align.max(1);
    let units = n.div_ceil(align);
    let shares = size().min(n / min_share.max(1)).min(units).max(1);
    (0..shares)
        .map(|k| share(units, shares, k).start * align)
        .chain(std::iter::once(n))
        .collect()
}

/// Where a phase's shares are cut, learned from how long each took: the
/// same work is not the same time on every member. In a step's pair
/// phase the first share holds the pairs that cross to the next share's
/// particles (the list keeps a pair with its lower-numbered particle, and
/// the cell wraps), whose particles that member's cache does not hold; in
/// the gather it is the other way round. With even cuts the caller waited
/// for the slower member in each phase (N = 1000 on two threads: 83 against
/// 59 us a step in the pair phase, 23 against 38 in the gather).
///
/// The time to learn from is each share's end, counted from the phase's
/// start on the caller. A helper starts its share a few cache-line
/// transfers after the caller starts its own (the phase word, the job, the
/// claim), so its own duration alone would leave the caller waiting for
/// that delay every phase; at the fixed point of [`Balance::learn`] the
/// times it learns from are equal, so the shares then end together. Where
/// the shares ran one after another (a caller running alone), those times
/// hold the earlier shares' too: the cuts then move, which costs nothing
/// there, and settle again once the team runs the phases.
///
/// Where the cuts lie never changes a result (a share's results do not
/// depend on where it starts or ends), only how long the phase takes; so
/// it is no part of a checkpoint.
#[derive(Debug, Clone, Default)]
pub struct Balance {
    /// Each share's fraction of the work, for the share count last seen
    /// (empty: even shares).
    fractions: Vec<f64>,
}

impl Balance {
    /// How much of a step's measured rates the fractions take on: enough to
    /// settle in a few tens of steps, little enough that one share slowed
    /// by something else (another process on its core) moves little.
    const RATE: f64 = 0.2;

    /// [`split_points`], with the shares cut by the learned fractions
    /// where their count is the one learned for (still aligned, each share
    /// at least one unit of `align`).
    pub fn points(&self, n: usize, align: usize, min_share: usize) -> PerShare<usize> {
        let even = split_points(n, align, min_share);
        let shares = even.len() - 1;
        if shares < 2 || self.fractions.len() != shares {
            return even;
        }
        let align = align.max(1);
        let units = n.div_ceil(align);
        let mut points: PerShare<usize> = smallvec![0];
        let mut sum = 0.0;
        for (k, f) in self.fractions[..shares - 1].iter().enumerate() {
            sum += f;
            let cut = (sum * units as f64).round() as usize;
            // every share keeps at least one unit
            let cut = cut.clamp(points[k] / align + 1, units - (shares - 1 - k));
            points.push((cut * align).min(n));
        }
        points.push(n);
        points
    }

    /// Learn from one phase: the shares cut at `points` ended `seconds`
    /// after it started.
    /// Each share's rate (items a second) sets its next fraction.
    pub fn learn(&mut self, points: &[usize], seconds: &[f64]) {
        let shares = points.len() - 1;
        if shares < 2 || seconds.len() != shares || seconds.iter().any(|&t| t.is_nan() || t <= 0.0)
        {
            return;
        }
        let rates: PerShare<f64> = points
            .windows(2)
            .zip(seconds)
            .map(|(w, t)| (w[1] - w[0]) as f64 / t)
            .collect();
        let total: f64 = rates.iter().sum();
        if total.is_nan() || total <= 0.0 || total.is_infinite() {
            return;
        }
        if self.fractions.len() != shares {
            self.fractions = vec![1.0 / shares as f64; shares];
        }
        for (f, r) in self.fractions.iter_mut().zip(&rates) {
            *f += Self::RATE * (r / total - *f);
        }
    }
}

/// `s` cut at `points` (ascending, from 0 to `s.len()`): one piece between
/// each two points.
pub fn split_at_points<'a, T>(mut s: &'a mut [T], points: &[usize]) -> PerShare<&'a mut [T]> {
    assert!(
        points.first() == Some(&0) && points.last() == Some(&s.len()),
        "split points must run from 0 to the length"
    );
    points
        .windows(2)
        .map(|w| {
            assert!(w[0] <= w[1], "split points must ascend");
            let (piece, rest) = std::mem::take(&mut s).split_at_mut(w[1] - w[0]);
            s = rest;
            piece
        })
        .collect()
}

/// The contiguous range of `0..n` that share `k` of `shares` takes (the
/// first shares get one more where `n` does not divide evenly).
pub fn share(n: usize, shares: usize, k: usize) -> Range<usize> {
    let (base, extra) = (n / shares, n % shares);
    let start = k * base + k.min(extra);
    start..start + base + usize::from(k < extra)
}

/// How many shares a caller here should cut its work into: rayon's thread
/// count, or 1 inside [`one_thread_each`] on this thread.
pub fn size() -> usize {
    if ALONE.get() > 0 {
        1
    } else {
        rayon::current_num_threads().clamp(1, MAX_SIZE)
    }
}

/// Run `f` with this thread's phases on this thread alone: for work that is
/// already spread over the threads (each of independent simulations run in
/// parallel calls it around its own).
pub fn one_thread_each<R>(f: impl FnOnce() -> R) -> R {
    struct Guard;
    impl Drop for Guard {
        fn drop(&mut self) {
            ALONE.set(ALONE.get() - 1);
        }
    }
    ALONE.set(ALONE.get() + 1);
    let _guard = Guard;
    f()
}

thread_local! {
    /// Depth of [`one_thread_each`] calls on this thread.
    static ALONE: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

struct Slot<R>(UnsafeCell<Option<R>>);
// SAFETY: each slot is used by one share's thread only (see map_shares and
// map_pieces).
unsafe impl<R: Send> Sync for Slot<R> {}

/// The job helpers run: share `k` is `(*job)(k)`.
type Job<'a> = &'a (dyn Fn(usize) + Sync);

/// The most threads a team has (claims are bits of one word).
const MAX_SIZE: usize = 64;

struct Shared {
    /// The phase: a count bumped once per phase, times 128, plus its number
    /// of shares (one word, so that a helper reads both at once).
    phase: Line<AtomicU64>,
    /// The phase's job, valid while `remaining > 0`.
    job: AtomicPtr<Job<'static>>,
    /// Bit k: share k is taken.
    claimed: AtomicU64,
    /// Helpers of this phase that have not finished it.
    remaining: Line<AtomicUsize>,
    /// A panic from a helper's share, passed on to the caller.
    panic: Mutex<Option<Box<dyn Any + Send>>>,
}

impl Shared {
    /// Take share `k` if no one has; then any share left, in order. Runs them.
    fn work(&self, own: usize, shares: usize, job: Job<'_>) {
        let take = |k: usize| {
            let bit = 1u64 << k;
            if self.claimed.fetch_or(bit, Ordering::SeqCst) & bit == 0 {
                job(k);
            }
        };
        take(own);
        (0..shares).filter(|&k| k != own).for_each(take);
    }
}

/// A value on cache lines of its own, so that a thread spinning on it is not
/// disturbed by writes to its neighbours (128 bytes: the adjacent-line
/// prefetcher fetches lines in pairs).
#[repr(align(128))]
struct Line<T>(T);

impl<T> std::ops::Deref for Line<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.0
    }
}

struct Helper {
    thread: Thread,
    sleeping: Arc<AtomicBool>,
}

struct Team {
    shared: Arc<Shared>,
    helpers: Vec<Helper>,
}

/// The team, if no one else holds it.
fn acquire() -> Option<std::sync::MutexGuard<'static, Team>> {
    static TEAM: OnceLock<Mutex<Team>> = OnceLock::new();
    let team = TEAM.get_or_init(|| {
        Mutex::new(Team {
            shared: Arc::new(Shared {
                phase: Line(AtomicU64::new(0)),
                job: AtomicPtr::new(std::ptr::null_mut()),
                claimed: AtomicU64::new(0),
                remaining: Line(AtomicUsize::new(0)),
                panic: Mutex::new(None),
            }),
            helpers: Vec::new(),
        })
    });
    match team.try_lock() {
        Ok(guard) => Some(guard),
        // a panic in an earlier phase was passed on; the team is intact
        Err(TryLockError::Poisoned(p)) => Some(p.into_inner()),
        Err(TryLockError::WouldBlock) => None,
    }
}

impl Team {
    /// Run shares `0..shares` on the caller (share 0) and helpers 1..shares
    /// (share k on helper k, unless the caller got there first).
    fn run(&mut self, shares: usize, f: Job<'_>) {
        debug_assert!((2..=MAX_SIZE).contains(&shares));
        while self.helpers.len() < shares - 1 {
            self.spawn_helper();
        }
        let s = &*self.shared;
        // SAFETY: the pointer is only used while this call waits below for
        // every helper of the phase to finish, so the borrow outlives its uses.
        let mut job: Job<'static> = unsafe { std::mem::transmute::<Job<'_>, Job<'static>>(f) };
        s.job.store(&mut job, Ordering::SeqCst);
        s.claimed.store(0, Ordering::SeqCst);
        s.remaining.store(shares - 1, Ordering::SeqCst);
        let count = s.phase.load(Ordering::SeqCst) / 128 + 1;
        s.phase.store(count * 128 + shares as u64, Ordering::SeqCst);
        for h in &self.helpers[..shares - 1] {
            if h.sleeping.load(Ordering::SeqCst) {
                h.thread.unpark();
            }
        }
        let mine = catch_unwind(AssertUnwindSafe(|| s.work(0, shares, f)));
        let start = Instant::now();
        while s.remaining.load(Ordering::SeqCst) > 0 {
            if start.elapsed() < SPIN {
                std::hint::spin_loop();
            } else {
                thread::yield_now();
            }
        }
        s.job.store(std::ptr::null_mut(), Ordering::SeqCst);
        let theirs = s.panic.lock().unwrap_or_else(|p| p.into_inner()).take();
        match (mine, theirs) {
            (Err(payload), theirs) => {
                // The caller's panic goes on. A helper's payload must not be
                // dropped by the unwinding (a payload whose drop panics would
                // then abort the process): drop it here, where a panic in
                // its drop is caught.
                let _ = catch_unwind(AssertUnwindSafe(move || drop(theirs)));
                resume_unwind(payload);
            }
            (Ok(()), Some(payload)) => resume_unwind(payload),
            (Ok(()), None) => {}
        }
    }

    fn spawn_helper(&mut self) {
        let shared = Arc::clone(&self.shared);
        let sleeping = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&sleeping);
        let index = self.helpers.len() + 1;
        // a helper starts with the next phase
        let seen = shared.phase.load(Ordering::SeqCst);
        let handle = thread::Builder::new()
            .name(format!("shearband-team-{index}"))
            .spawn(move || helper_loop(&shared, &flag, index, seen))
            .expect("spawn a team thread");
        self.helpers.push(Helper {
            thread: handle.thread().clone(),
            sleeping,
        });
    }
}

fn helper_loop(s: &Shared, sleeping: &AtomicBool, index: usize, mut seen: u64) {
    loop {
        // wait for the next phase: spin, then sleep until woken
        let start = Instant::now();
        let phase = loop {
            let phase = s.phase.load(Ordering::SeqCst);
            if phase != seen {
                break phase;
            }
            if start.elapsed() < SPIN {
                std::hint::spin_loop();
                continue;
            }
            sleeping.store(true, Ordering::SeqCst);
            // checked again after saying so: a caller that moved the phase
            // on before it saw the flag has not unparked us
            if s.phase.load(Ordering::SeqCst) == seen {
                thread::park();
            }
            sleeping.store(false, Ordering::SeqCst);
        };
        seen = phase;
        let shares = (phase % 128) as usize;
        // helpers beyond this phase's shares have no part in it
        if index >= shares {
            continue;
        }
        // the decrement happens however this phase ends for the helper
        struct Done<'a>(&'a AtomicUsize);
        impl Drop for Done<'_> {
            fn drop(&mut self) {
                self.0.fetch_sub(1, Ordering::SeqCst);
            }
        }
        let _done = Done(&s.remaining);
        // SAFETY: the caller keeps the job alive until `remaining` is 0,
        // which needs this helper's decrement (`_done`) after its last use.
        let job: Job<'_> = unsafe { *s.job.load(Ordering::SeqCst) };
        if let Err(payload) = catch_unwind(AssertUnwindSafe(|| s.work(index, shares, job))) {
            let mut first = s.panic.lock().unwrap_or_else(|p| p.into_inner());
            if first.is_none() {
                *first = Some(payload);
            } else {
                // the caller gets the first; dropping another may panic too
                let _ = catch_unwind(AssertUnwindSafe(move || drop(payload)));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_cover_the_range_in_order() {
        for n in [0, 1, 7, 8, 1000] {
            for shares in 1..5 {
                let all: Vec<usize> = (0..shares).flat_map(|k| share(n, shares, k)).collect();
                assert_eq!(all, (0..n).collect::<Vec<_>>(), "n={n} shares={shares}");
            }
        }
    }

    #[test]
    fn split_points_are_aligned_and_cut_slices_into_pieces() {
        for n in [0, 5, 256, 8000] {
            let points = split_points(n, 8, 1);
            assert_eq!((points[0], *points.last().unwrap()), (0, n));
            assert!(points.windows(2).all(|w| w[0] <= w[1] && w[0] % 8 == 0));
            let mut v: Vec<usize> = (0..n).collect();
            let pieces = split_at_points(&mut v, &points);
            assert_eq!(pieces.len(), points.len() - 1);
            for (k, piece) in pieces.iter().enumerate() {
                assert_eq!(
                    piece.first().copied(),
                    (points[k] < points[k + 1]).then_some(points[k])
                );
                assert_eq!(piece.len(), points[k + 1] - points[k]);
            }
        }
    }

    /// Cuts learned from shares of unequal speed give each share work in
    /// proportion to its speed, stay aligned and ascending, leave every
    /// share some work however lopsided the speeds, and ignore a phase
    /// that was not timed.
    #[test]
    fn a_balance_cuts_shares_in_proportion_to_their_speed() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        pool.install(|| {
            let (n, align) = (8000, 8);
            let mut balance = Balance::default();
            assert_eq!(balance.points(n, align, 1), split_points(n, align, 1));
            let well_formed = |points: &[usize]| {
                assert_eq!(
                    (points[0], *points.last().unwrap(), points.len()),
                    (0, n, 4)
                );
                assert!(points.windows(2).all(|w| w[0] < w[1] && w[0] % align == 0));
            };
            // items a second of each share
            let settle = |balance: &mut Balance, speed: [f64; 3]| {
                for _ in 0..100 {
                    let points = balance.points(n, align, 1);
                    well_formed(&points);
                    let seconds: Vec<f64> = (0..3)
                        .map(|k| (points[k + 1] - points[k]) as f64 / speed[k])
                        .collect();
                    balance.learn(&points, &seconds);
                }
                balance.points(n, align, 1)
            };
            let points = settle(&mut balance, [1.0, 2.0, 2.0]);
            for (got, want) in points[1..3].iter().zip([0.2, 0.6]) {
                assert!(
                    got.abs_diff((want * n as f64) as usize) <= align,
                    "{points:?}"
                );
            }
            let lopsided = settle(&mut balance, [1.0, 1e12, 1.0]);
            assert!(
                lopsided[1] <= align && lopsided[2] >= n - align,
                "{lopsided:?}"
            );
            // untimed phases change nothing
            for seconds in [[0.0, 1.0, 1.0], [f64::NAN, 1.0, 1.0]] {
                balance.learn(&lopsided, &seconds);
                assert_eq!(balance.points(n, align, 1), lopsided);
            }
            balance.learn(&lopsided, &[1.0, 1.0]);
            assert_eq!(balance.points(n, align, 1), lopsided);
        });
    }

    /// Timed from the phase's start, a share that starts late (a helper,
    /// a few cache-line transfers after the caller) gets less work, so that
    /// the shares end together rather than the caller waiting for the
    /// delay every phase.
    #[test]
    fn a_balance_of_end_times_lets_the_shares_end_together() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool.install(|| {
            let (n, align) = (4000, 8);
            // items a second, and when each share starts (s)
            let (speed, start) = ([1e7, 1e7], [0.0, 50e-6]);
            let ends = |points: &[usize]| -> Vec<f64> {
                (0..2)
                    .map(|k| start[k] + (points[k + 1] - points[k]) as f64 / speed[k])
                    .collect()
            };
            let mut balance = Balance::default();
            for _ in 0..200 {
                let points = balance.points(n, align, 1);
                balance.learn(&points, &ends(&points));
            }
            let points = balance.points(n, align, 1);
            let end = ends(&points);
            // within one aligned unit of work (8 items, 0.8 us) of each
            // other, the late share with 1750 of the 4000 items
            assert!((end[0] - end[1]).abs() <= align as f64 / 1e7, "{end:?}");
            assert!(points[1].abs_diff(2250) <= align, "{points:?}");
        });
    }

    #[test]
    fn results_come_back_in_share_order() {
        for shares in [1, 2, 3, 4, MAX_SIZE + 1] {
            for _ in 0..200 {
                let r = map_shares(shares, |k| k * k);
                assert_eq!(r[..], (0..shares).map(|k| k * k).collect::<Vec<_>>()[..]);
            }
        }
    }

    #[test]
    fn a_panic_in_a_share_reaches_the_caller_and_the_team_goes_on() {
        for bad in [0, 1] {
            let r = catch_unwind(|| {
                map_shares(2, |k| {
                    if k == bad {
                        panic!("share {k}");
                    }
                    k
                })
            });
            assert!(r.is_err(), "share {bad}'s panic was lost");
        }
        assert_eq!(map_shares(2, |k| k + 1)[..], [1, 2]);
    }

    /// Two helpers' panics in one phase, with payloads whose drop panics
    /// too: the caller gets one, and the team still runs the next phase.
    /// Which member runs which share is a race (the caller takes a late
    /// helper's share), so the phase is repeated, with the helpers both
    /// spinning and asleep: the case that once aborted the process, the
    /// caller unwinding with one payload while a helper had left another,
    /// came about once in a dozen single tries.
    #[test]
    fn panics_on_several_helpers_leave_the_team_working() {
        struct Bomb;
        impl Drop for Bomb {
            fn drop(&mut self) {
                panic!("dropped a bomb");
            }
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        pool.install(|| {
            for round in 0..300 {
                if round % 3 == 2 {
                    // past SPIN: the helpers have gone to sleep
                    std::thread::sleep(Duration::from_micros(120));
                }
                let r = catch_unwind(|| {
                    map_shares(3, |k| {
                        if k > 0 {
                            std::panic::panic_any(Bomb);
                        }
                        k
                    })
                });
                // the payload is a Bomb, from the caller or a helper
                std::mem::forget(r.expect_err("the helpers' panics were lost"));
                assert_eq!(map_shares(3, |k| 2 * k)[..], [0, 2, 4]);
            }
        });
    }

    #[test]
    fn inside_one_thread_each_the_team_is_one_thread() {
        one_thread_each(|| assert_eq!(size(), 1));
    }

    /// Callers at once: one holds the team, the others run alone, and every
    /// one gets its own pieces' results in order.
    #[test]
    fn callers_at_once_each_get_their_results() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        pool.install(|| {
            std::thread::scope(|scope| {
                for caller in 0..4usize {
                    scope.spawn(move || {
                        for round in 0..300usize {
                            let pieces: Vec<usize> = (0..7).map(|i| caller * 1000 + i).collect();
                            let r = map_pieces(pieces.clone(), |i, p| (i, p + round));
                            let want: Vec<_> = pieces
                                .iter()
                                .enumerate()
                                .map(|(i, p)| (i, p + round))
                                .collect();
                            assert_eq!(r[..], want[..]);
                        }
                    });
                }
            });
        });
    }
}
