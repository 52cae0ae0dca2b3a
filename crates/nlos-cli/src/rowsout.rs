//! From row files (checkpoints and shards, `nlos_io::rows`) to the final outputs of a
//! render: the captures (main + counts, direct, ... sidecars), previews and the JSON record,
//! staged and moved into place together. Shared by `nlos render` and `nlos merge`, so a
//! merged sharded render writes exactly what one render writes.

use crate::output::Staging;
use anyhow::{bail, Context, Result};
use nlos_io::h5stream::{CaptureStream, Chunking, HLayout};
use nlos_io::image::Previews;
use nlos_io::rows::RowsFile;
use nlos_render::partial::PointStats;
use std::path::{Path, PathBuf};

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
                let b = crate::cmd::render::parse_bytes(t).map_err(|_| {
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

/// Per-transient counters as stored in a row file.
pub const EXTRA_PER_TRANSIENT: usize = 7;

pub fn stats_to_extra(p: &PointStats) -> [u64; EXTRA_PER_TRANSIENT] {
    [
        p.shadow_rays,
        p.continuation_rays,
        p.depth_map_decisions,
        p.paths,
        p.energy_binned.to_bits(),
        p.energy_before_window.to_bits(),
        p.energy_after_window.to_bits(),
    ]
}

fn extra_to_stats(e: &[u64]) -> PointStats {
    PointStats {
        shadow_rays: e[0],
        continuation_rays: e[1],
        depth_map_decisions: e[2],
        paths: e[3],
        energy_binned: f64::from_bits(e[4]),
        energy_before_window: f64::from_bits(e[5]),
        energy_after_window: f64::from_bits(e[6]),
    }
}

/// Checks that `files` are complete, of one run, and cover every transient once.
pub fn check_complete(files: &[RowsFile]) -> Result<()> {
    let Some(first) = files.first() else {
        bail!("no row files given");
    };
    let h0 = &first.header;
    for f in files {
        let h = &f.header;
        if h.fingerprint != h0.fingerprint || h.outputs != h0.outputs {
            bail!(
                "{} is from another run than {} (fingerprint {} vs {}: different scene, seed or settings)",
                f.path.display(),
                first.path.display(),
                h.fingerprint,
                h0.fingerprint
            );
        }
        if h.extra_per_transient != EXTRA_PER_TRANSIENT {
            bail!(
                "{}: {} counters per transient, expected {EXTRA_PER_TRANSIENT}",
                f.path.display(),
                h.extra_per_transient
            );
        }
        if let Some(r) = f.missing().first() {
            bail!(
                "{} is incomplete: transients {}..{} missing ({} ranges); finish it with `nlos render --resume`",
                f.path.display(),
                r.start,
                r.end,
                f.missing().len()
            );
        }
    }
    let mut ranges: Vec<(usize, usize, &Path)> = files
        .iter()
        .map(|f| (f.header.range[0], f.header.range[1], f.path.as_path()))
        .collect();
    ranges.sort();
    let mut next = 0;
    for (a, b, p) in &ranges {
        if *a > next {
            let shard = h0
                .shard
                .map(|[_, n]| format!(" (of {n} shards)"))
                .unwrap_or_default();
            bail!("transients {next}..{a} are in none of the files{shard}: a shard is missing");
        }
        if *a < next {
            bail!(
                "{} overlaps another file (transients {a}..{next}): the same shard given twice?",
                p.display()
            );
        }
        next = *b;
    }
    if next != h0.n_transients {
        bail!(
            "transients {next}..{} are in none of the files: a shard is missing",
            h0.n_transients
        );
    }
    Ok(())
}

/// Writes the final outputs of complete row files beside `dest_dir/stem.ext`.
/// Memory: the captures stream (`nlos_io::h5stream`, H stored as `layout` says) a slice
/// of transients at a time: the writer's chunk and its compressed copy, plus as many rows
/// as fit the rest of `memory_limit` (8 bytes a sample: the samples and the bytes read),
/// plus the main capture's previews (`nlos_io::image::Previews`).
pub fn write_final(
    files: &[RowsFile],
    dest_dir: &Path,
    stem: &str,
    ext: &str,
    mut record: serde_json::Value,
    memory_limit: u64,
    layout: HLayout,
) -> Result<Vec<PathBuf>> {
    check_complete(files)?;
    let h0 = &files[0].header;
    let scene_text = h0.meta.get("scene_text").and_then(|v| v.as_str());
    let mut order: Vec<&RowsFile> = files.iter().collect();
    order.sort_by_key(|f| f.header.range[0]);
    let mut staging = Staging::new(dest_dir)?;
    for (o, spec) in h0.outputs.iter().enumerate() {
        let name = if spec.tag.is_empty() {
            format!("{stem}.{ext}")
        } else {
            format!("{stem}.{}.{ext}", spec.tag)
        };
        let bins = spec.time.bins;
        let head = spec.head(scene_text.filter(|_| spec.tag.is_empty()));
        let mut previews = spec
            .tag
            .is_empty()
            .then(|| Previews::new(spec.mode, &spec.lasers, &spec.sensors, bins));
        let mut out = CaptureStream::create_with(staging.path(&name), &head, layout)?;
        let rows_budget = memory_limit.saturating_sub(out.held_bytes() as u64);
        let step = (rows_budget / (8 * bins as u64)).max(1) as usize;
        let mut rows = Vec::new();
        for f in &order {
            let [a, b] = f.header.range;
            for k in (a..b).step_by(step) {
                let e = (k + step).min(b);
                rows.resize((e - k) * bins, 0.0);
                f.read_output_range(o, k..e, &mut rows)?;
                out.write_rows(k, &rows)?;
                if let Some(p) = previews.as_mut() {
                    p.add_rows(&rows);
                }
            }
        }
        drop(rows);
        out.finish()
            .with_context(|| format!("writing output `{}`", spec.tag))?;
        if let Some(p) = previews {
            p.write(staging.dir(), stem)?;
        }
    }
    let mut points = Vec::with_capacity(h0.n_transients);
    for f in files {
        points.extend(f.read_extra()?);
    }
    points.sort_by_key(|p| p.0);
    let per: Vec<PointStats> = points.iter().map(|(_, e)| extra_to_stats(e)).collect();
    let s = nlos_render::partial::sum_stats(&per);
    if let Some(m) = record.as_object_mut() {
        m.insert(
            "stats".into(),
            serde_json::json!({
                "shadow_rays": s.shadow_rays,
                "paths": s.paths,
                "energy_binned": s.energy_binned,
                "energy_out_of_window": s.energy_out_of_window,
            }),
        );
    }
    crate::output::write_text_atomic(
        &staging.path(&format!("{stem}.json")),
        &serde_json::to_string_pretty(&record)?,
    )?;
    staging.commit()
}
