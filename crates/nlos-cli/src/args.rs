//! Argument parsers and flag groups shared by the subcommands: sizes, shards, the HDF5
//! layout of H, λ, and fixed-length comma lists. Each error names its flag.

use anyhow::{bail, Result};
use nlos_io::h5stream::{Chunking, HLayout};

/// "K/N" with 1 <= K <= N.
pub fn parse_shard(text: &str) -> Result<(usize, usize)> {
    let bad = || anyhow::anyhow!("--shard {text}: expected K/N with 1 <= K <= N, e.g. --shard 3/8");
    let (k, n) = text.split_once('/').ok_or_else(bad)?;
    let (k, n): (usize, usize) = (
        k.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if k == 0 || k > n {
        return Err(bad());
    }
    Ok((k, n))
}

/// "512M", "4G", "1.5GiB", "1000000" → bytes.
pub fn parse_bytes(text: &str) -> Result<u64> {
    let t = text.trim();
    let split = t.find(|c: char| c.is_ascii_alphabetic()).unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| anyhow::anyhow!("--memory-limit {text}: expected a size like 512M or 4G"))?;
    let mul = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1u64,
        "k" | "kb" | "kib" => 1 << 10,
        "m" | "mb" | "mib" => 1 << 20,
        "g" | "gb" | "gib" => 1 << 30,
        "t" | "tb" | "tib" => 1 << 40,
        u => bail!("--memory-limit {text}: unknown unit `{u}` (use K, M, G or T)"),
    };
    if !(v.is_finite() && v > 0.0) {
        bail!("--memory-limit {text}: must be positive");
    }
    Ok((v * mul as f64) as u64)
}

/// `--memory-limit` or its default of 1 GiB.
pub fn memory_limit(text: Option<&str>) -> Result<u64> {
    match text {
        Some(t) => parse_bytes(t),
        None => Ok(1 << 30),
    }
}

/// How the final step stores H (`nlos render`, `nlos merge`).
#[derive(clap::Args, Clone, Debug, Default)]
pub struct H5Args {
    /// Layout of H in the output captures: chunked (all bins x a run of transients a
    /// chunk, B-tree index; the default) or contiguous (one block, no compression).
    #[arg(long, value_enum, default_value_t = H5LayoutArg::Chunked)]
    pub h5_layout: H5LayoutArg,
    /// Target bytes of one H chunk, e.g. 256K (default: 1M, or a quarter of
    /// --memory-limit when that is less; at least one transient).
    #[arg(long, value_name = "BYTES")]
    pub h5_chunk: Option<String>,
    /// Compress H's chunks with HDF5's shuffle + deflate filters at this zlib level
    /// (1-9; default: no compression).
    #[arg(long, value_name = "LEVEL")]
    pub h5_deflate: Option<u8>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum H5LayoutArg {
    #[default]
    Chunked,
    Contiguous,
}

impl H5Args {
    /// The layout within `memory_limit`: the writer holds a chunk and its compressed copy,
    /// so a chunk may take at most a quarter of the budget.
    pub fn layout(&self, memory_limit: u64) -> Result<HLayout> {
        if self.h5_layout == H5LayoutArg::Contiguous {
            if self.h5_chunk.is_some() || self.h5_deflate.is_some() {
                bail!("--h5-chunk and --h5-deflate need --h5-layout chunked (the default)");
            }
            return Ok(HLayout::Contiguous);
        }
        let quarter = memory_limit / 4;
        let target = match &self.h5_chunk {
            None => (Chunking::DEFAULT_TARGET as u64).min(quarter),
            Some(t) => {
                let b = parse_bytes(t).map_err(|_| {
                    anyhow::anyhow!("--h5-chunk {t}: expected a size like 256K or 1M")
                })?;
                if b == 0 || b > quarter {
                    bail!(
                        "--h5-chunk {t}: expected more than 0 bytes and at most a quarter of \
                         --memory-limit ({quarter} bytes)"
                    );
                }
                b
            }
        };
        if let Some(l) = self.h5_deflate {
            if !(1..=9).contains(&l) {
                bail!("--h5-deflate {l}: expected a zlib level from 1 to 9");
            }
        }
        Ok(HLayout::Chunked(Chunking {
            target_bytes: target.max(1) as usize,
            deflate: self.h5_deflate,
            shuffle: self.h5_deflate.is_some(),
        }))
    }
}

/// λ of Eq. S23: a number, or cross-validation.
#[derive(Clone, Copy)]
pub enum Lambda {
    Auto,
    Fixed(f64),
}

/// `auto` or a number >= 0 (clap's value parser for `--lambda`).
pub fn parse_lambda(s: &str) -> Result<Lambda, String> {
    if s == "auto" {
        return Ok(Lambda::Auto);
    }
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(Lambda::Fixed(v)),
        _ => Err(format!("expected `auto` or a number >= 0, got `{s}`")),
    }
}

/// Checks that each comma list `(flag, values, expected length)` given has its length.
pub fn check_lengths(lists: &[(&str, Option<usize>, usize)]) -> Result<()> {
    for &(name, v, n) in lists {
        if let Some(got) = v {
            if got != n {
                bail!("{name} takes {n} comma-separated values, got {got}");
            }
        }
    }
    Ok(())
}

/// `--bins FIRST,LAST` of `nlos diagnose`.
pub fn bin_window(b: &[usize]) -> Result<[usize; 2]> {
    let [a, z] = b else {
        bail!("--bins: expected FIRST,LAST, got {b:?}");
    };
    Ok([*a, *z])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_and_shards_parse_or_name_their_flag() {
        assert_eq!(parse_bytes("64K").ok(), Some(64 << 10));
        assert_eq!(parse_bytes("1.5GiB").ok(), Some(3 << 29));
        assert!(format!("{:#}", parse_bytes("3X").unwrap_err()).contains("unit `x`"));
        assert_eq!(parse_shard(" 3 / 8").ok(), Some((3, 8)));
        for bad in ["0/2", "3/2", "1", "a/b"] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
    }
}
