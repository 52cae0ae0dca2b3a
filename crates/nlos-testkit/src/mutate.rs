//! Seeded byte mutations for the hostile-input tests (`tests/fuzz_*.rs` in nlos-io and
//! nlos-render): a damaged copy of a valid file, reproducible from `(seed, case)`.
//!
//! Mutations mimic what damaged or crafted files hold: truncation, flipped bits, runs of
//! random bytes, size fields overwritten with huge or zero values, deleted and duplicated
//! ranges, and (for text) numbers replaced by extreme ones.

use nlos_core::rng;
use rand::RngExt;

/// Domain tag of the mutation streams.
pub const DOMAIN: u64 = 0xF022;

/// Case `case` of the mutations of `valid` under `seed`: 1–4 stacked mutations.
pub fn mutate(valid: &[u8], seed: u64, case: u64) -> Vec<u8> {
    let mut r = rng::stream(seed, DOMAIN, case);
    let mut v = valid.to_vec();
    let rounds = r.random_range(1..=4);
    for _ in 0..rounds {
        let n = v.len().max(1);
        let at = r.random_range(0..n);
        match r.random_range(0..8u32) {
            0 => v.truncate(at),
            1 => {
                if let Some(b) = v.get_mut(at) {
                    *b ^= 1 << r.random_range(0..8);
                }
            }
            2 => {
                let len = r.random_range(1..=16).min(v.len() - at.min(v.len()));
                for b in v.iter_mut().skip(at).take(len) {
                    *b = r.random();
                }
            }
            3 | 4 => {
                // A size field: 2, 4 or 8 bytes of 0xFF.., 0, or a large power of two.
                let w = [2, 4, 8][r.random_range(0..3)];
                let val: u64 = match r.random_range(0..3) {
                    0 => u64::MAX,
                    1 => 0,
                    _ => 1 << r.random_range(16..63),
                };
                let bytes = val.to_le_bytes();
                for (i, b) in v.iter_mut().skip(at).take(w).enumerate() {
                    *b = bytes[i];
                }
            }
            5 => {
                let end = (at + r.random_range(1..=64)).min(v.len());
                v.drain(at.min(v.len())..end);
            }
            6 => {
                let end = (at + r.random_range(1..=64)).min(v.len());
                let chunk = v[at.min(v.len())..end].to_vec();
                let to = r.random_range(0..=v.len());
                v.splice(to..to, chunk);
            }
            _ => {
                // Text: the number under `at` (if any) becomes an extreme one.
                let extreme = ["1e308", "-1", "0", "4294967296", "-1e-300", "NaN", "1e999"];
                let s = extreme[r.random_range(0..extreme.len())].as_bytes();
                let is_num = |b: u8| b.is_ascii_digit() || b == b'.' || b == b'-' || b == b'e';
                if v.get(at).copied().is_some_and(is_num) {
                    let mut a = at;
                    while a > 0 && is_num(v[a - 1]) {
                        a -= 1;
                    }
                    let mut b = at;
                    while b < v.len() && is_num(v[b]) {
                        b += 1;
                    }
                    v.splice(a..b, s.iter().copied());
                }
            }
        }
    }
    v
}

#[cfg(test)]
mod tests {
    #[test]
    fn mutations_are_reproducible_and_change_the_input() {
        let valid: Vec<u8> = (0..=255u8).cycle().take(1000).collect();
        let changed = (0..50)
            .filter(|&c| super::mutate(&valid, 1, c) != valid)
            .count();
        assert!(changed >= 45, "{changed} of 50 mutations changed the input");
        assert_eq!(super::mutate(&valid, 1, 7), super::mutate(&valid, 1, 7));
        assert_ne!(super::mutate(&valid, 1, 7), super::mutate(&valid, 2, 7));
    }
}
