//! Blocks of finished transients and where they go: the meeting point of a renderer that
//! produces transients a slice at a time (`nlos_render::driver`) and a store that keeps
//! them (`nlos_io::rows::RowsWriter`), so that neither crate depends on the other.
//!
//! ```
//! use nlos_core::rows::{shard_range, RowBlock, RowSink};
//!
//! struct Count(usize);
//! impl RowSink for Count {
//!     type Error = std::convert::Infallible;
//!     fn append(&mut self, block: &RowBlock) -> Result<(), Self::Error> {
//!         self.0 += block.len;
//!         Ok(())
//!     }
//! }
//! let mut sink = Count(0);
//! let r = shard_range(2, 3, 10);
//! sink.append(&RowBlock { start: r.start, len: r.len(), data: vec![], extra: vec![] }).unwrap();
//! assert_eq!((r, sink.0), (3..6, 3));
//! ```

use std::ops::Range;

/// One block of finished transients `start..start + len`.
#[derive(Debug, Clone, PartialEq)]
pub struct RowBlock {
    pub start: usize,
    pub len: usize,
    /// Per output, `len * bins` samples.
    pub data: Vec<Vec<f32>>,
    /// `len * extra_per_transient` values (per-transient counters).
    pub extra: Vec<u64>,
}

/// Where finished blocks go, in the order they are rendered (a checkpoint or shard file,
/// or anything a test wants to collect them in).
pub trait RowSink {
    type Error;
    /// Stores one block; once it returns, the block counts as done.
    fn append(&mut self, block: &RowBlock) -> Result<(), Self::Error>;
}

/// Transients of shard K of N (1-based) among `n`: `[n(K-1)/N, nK/N)`.
pub fn shard_range(k: usize, shards: usize, n: usize) -> Range<usize> {
    let at = |i: usize| (i as u128 * n as u128 / shards as u128) as usize;
    at(k - 1)..at(k)
}

/// FNV-1a 64, streaming (row-file checksums, run fingerprints).
#[derive(Debug, Clone, Copy)]
pub struct Fnv64(pub u64);

impl Default for Fnv64 {
    fn default() -> Self {
        Fnv64(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv64 {
    pub fn update(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x100_0000_01b3);
        }
    }
}

impl std::fmt::Write for Fnv64 {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        self.update(s.as_bytes());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_cover_every_transient_once() {
        for n in [0, 1, 7, 64, 1001] {
            for shards in 1..9 {
                let mut next = 0;
                for k in 1..=shards {
                    let r = shard_range(k, shards, n);
                    assert_eq!(r.start, next);
                    next = r.end;
                }
                assert_eq!(next, n);
            }
        }
    }
}
