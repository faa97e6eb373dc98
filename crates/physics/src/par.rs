//! Deterministic parallel reductions: work is cut into fixed-size chunks that do
//! not depend on the thread count, and the partial results are combined in chunk
//! order, so a sum is bit-identical on 1 or many threads.

/// Chunk length of the parallel sums over particles or pairs (and of the
/// pair kernel's stress partials): fixed, so that sums do not depend on the
/// thread count; the team's members take runs of chunks.
pub const CHUNK: usize = 256;

/// Sum `f(k)` over `0..n` in fixed chunks, combining partials in order.
pub fn chunked_sum<T, F>(n: usize, zero: T, f: F) -> T
where
    T: Send + Sync + Copy + std::ops::Add<Output = T>,
    F: Fn(usize) -> T + Sync,
{
    sum_of_chunks(n, zero, |range| {
        let mut acc = zero;
        for k in range {
            acc = acc + f(k);
        }
        acc
    })
}

/// [`chunked_sum`] where `partial(range)` sums a chunk itself (from zero, in
/// order, for the same bits).
pub fn sum_of_chunks<T, F>(n: usize, zero: T, partial: F) -> T
where
    T: Send + Sync + Copy + std::ops::Add<Output = T>,
    F: Fn(std::ops::Range<usize>) -> T + Sync,
{
    let partials = super::team::map_pieces(0..n.div_ceil(CHUNK), |_, c| {
        partial(c * CHUNK..((c + 1) * CHUNK).min(n))
    });
    sum_of_partials(partials, zero)
}

/// The chunks' partial sums added in chunk order, from `zero`: how
/// [`sum_of_chunks`] ends (and the pair kernel's stress sums, which it makes
/// chunk by chunk as it goes).
pub fn sum_of_partials<T>(partials: impl IntoIterator<Item = T>, zero: T) -> T
where
    T: std::ops::Add<Output = T>,
{
    partials.into_iter().fold(zero, |a, b| a + b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sum_is_bit_identical_across_pools() {
        let f = |k: usize| ((k as f64) * 0.37).sin() * 1e-3 + 1e7 * ((k % 7) as f64);
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let four = rayon::ThreadPoolBuilder::new()
            .num_threads(4)
            .build()
            .unwrap();
        let a = one.install(|| chunked_sum(100_000, 0.0, f));
        let b = four.install(|| chunked_sum(100_000, 0.0, f));
        assert_eq!(a.to_bits(), b.to_bits());
    }
}
