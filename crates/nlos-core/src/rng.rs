//! Seeded, order-independent random streams.
//!
//! Every random draw in nlos comes from a stream keyed by `(seed, stream id)`, so the same
//! seed gives the same bits whatever the thread count or scheduling order.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// SplitMix64 finaliser: a bijective mix of 64 bits.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The generator for stream `id` of a run seeded with `seed` (`domain` separates uses,
/// e.g. sensor noise from path sampling).
pub fn stream(seed: u64, domain: u64, id: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(mix64(mix64(seed ^ mix64(domain)) ^ id))
}

/// Domain tags.
pub mod domain {
    pub const SENSOR_POISSON: u64 = 1;
    pub const PATH_SAMPLING: u64 = 2;
    pub const SCAN_PATTERN: u64 = 3;
    /// `nlos dataset`: the random scene of index i.
    pub const DATASET: u64 = 4;
}
