//! Parallel sums with the same bits at any thread count. rayon's own `sum` and `reduce`
//! add partial results in an order that depends on how the work was split and stolen,
//! so a float sum changes in its last bits from run to run at two or more threads;
//! these add fixed blocks in index order instead.

use rayon::prelude::*;
use std::ops::Range;

/// Terms per block of [`par_sum`].
pub const SUM_BLOCK: usize = 4096;

/// Σ over `0..n`, where `block_sum(range)` returns the sum of one block's terms (added
/// in order within the block): the blocks of [`SUM_BLOCK`] are summed in parallel, then
/// their sums in block order, so the result does not depend on the thread count.
pub fn par_sum(n: usize, block_sum: impl Fn(Range<usize>) -> f64 + Sync + Send) -> f64 {
    let parts: Vec<f64> = (0..n.div_ceil(SUM_BLOCK))
        .into_par_iter()
        .map(|b| block_sum(b * SUM_BLOCK..((b + 1) * SUM_BLOCK).min(n)))
        .collect();
    parts.iter().sum()
}

/// The sum of an indexed parallel iterator's items added in index order (the items are
/// computed in parallel, collected, then summed sequentially).
pub fn ordered_sum(items: impl IndexedParallelIterator<Item = f64>) -> f64 {
    let v: Vec<f64> = items.collect();
    v.iter().sum()
}

/// Σ aᵢ·bᵢ in f64 of two equally long f32 slices, the same bits at any thread count.
pub fn par_dot_f32(a: &[f32], b: &[f32]) -> f64 {
    let n = a.len().min(b.len());
    par_sum(n, |r| {
        a[r.clone()]
            .iter()
            .zip(&b[r])
            .map(|(&x, &y)| x as f64 * y as f64)
            .sum()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_are_the_same_bits_at_one_two_and_three_threads() {
        let a: Vec<f32> = (0..100_003)
            .map(|i| ((i * 7919) % 1000) as f32 * 1e-3 + 1e-7)
            .collect();
        let run = |t: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap();
            pool.install(|| {
                (
                    par_dot_f32(&a, &a).to_bits(),
                    ordered_sum(a.par_iter().map(|&x| (x as f64).sqrt())).to_bits(),
                )
            })
        };
        let one = run(1);
        for t in [2, 3, 1, 2, 3] {
            assert_eq!(run(t), one, "{t} threads");
        }
        let seq: f64 = a.iter().map(|&x| x as f64 * x as f64).sum();
        assert!((f64::from_bits(one.0) / seq - 1.0).abs() < 1e-12);
    }
}
