//! From row files (checkpoints and shards, [`crate::rows`]) to the final outputs of a
//! render: the captures (main + counts, direct, ... sidecars), previews and the JSON
//! record. `nlos render` and `nlos merge` both end here, so a merged sharded render
//! writes exactly what one render writes.
//!
//! The per-transient counters of the row files mean nothing to this crate: the caller
//! says how many there are and turns them into the record's `stats`.

use crate::h5stream::{CaptureStream, HLayout};
use crate::image::Previews;
use crate::rows::RowsFile;
use crate::IoError;
use std::io::Write;
use std::path::Path;

/// Where and how [`write_final`] writes.
#[derive(Debug, Clone, Copy)]
pub struct FinalOutputs<'a> {
    /// Folder the files go into (the caller's staging folder: the files appear there
    /// under their final names).
    pub dir: &'a Path,
    /// `stem.ext` is the main capture; `stem.TAG.ext` the sidecars, `stem.json` the record.
    pub stem: &'a str,
    pub ext: &'a str,
    /// Bytes of rows held while streaming, besides the HDF5 writer's chunk.
    pub memory_limit: u64,
    pub layout: HLayout,
    /// Counters per transient the row files must hold.
    pub extra_per_transient: usize,
}

/// Checks that `files` are complete, of one run (same fingerprint and outputs, with
/// `extra_per_transient` counters), and cover every transient once.
pub fn check_complete(files: &[RowsFile], extra_per_transient: usize) -> Result<(), IoError> {
    let Some(first) = files.first() else {
        return Err(IoError::NoRowFiles);
    };
    let h0 = &first.header;
    for f in files {
        let h = &f.header;
        if h.fingerprint != h0.fingerprint || h.outputs != h0.outputs {
            return Err(IoError::OtherRun {
                path: f.path.clone(),
                first: first.path.clone(),
                fingerprint: h.fingerprint.clone(),
                first_fingerprint: h0.fingerprint.clone(),
            });
        }
        if let (Some([k, n]), Some([k0, n0])) = (h.shard, h0.shard) {
            if n != n0 {
                return Err(IoError::ShardSplits {
                    path: f.path.clone(),
                    shard: format!("{k}/{n}"),
                    first: first.path.clone(),
                    first_shard: format!("{k0}/{n0}"),
                });
            }
        }
        if h.extra_per_transient != extra_per_transient {
            return Err(IoError::RowCounters {
                path: f.path.clone(),
                got: h.extra_per_transient,
                expected: extra_per_transient,
            });
        }
        let missing = f.missing();
        if let Some(r) = missing.first() {
            return Err(IoError::IncompleteRows {
                path: f.path.clone(),
                start: r.start,
                end: r.end,
                ranges: missing.len(),
            });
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
            return Err(IoError::RowsGap {
                start: next,
                end: *a,
                of_shards: h0.shard.map(|[_, n]| n),
            });
        }
        if *a < next {
            return Err(IoError::RowsOverlap {
                path: p.to_path_buf(),
                start: *a,
                end: next,
            });
        }
        next = *b;
    }
    if next != h0.n_transients {
        return Err(IoError::RowsGap {
            start: next,
            end: h0.n_transients,
            of_shards: None,
        });
    }
    Ok(())
}

/// Writes the final outputs of complete row files into `out.dir`: one capture per output
/// of the header, the main capture's previews, and `stem.json` = `record` with `stats`
/// set to `summarise(counters)` (every transient's counters, in transient order).
///
/// Memory: the captures stream ([`crate::h5stream`], H stored as `out.layout` says) a
/// slice of transients at a time: the writer's chunk and its compressed copy, plus as
/// many rows as fit the rest of `out.memory_limit` (8 bytes a sample: the samples and the
/// bytes read), plus the main capture's previews ([`Previews`]).
pub fn write_final(
    files: &[RowsFile],
    out: &FinalOutputs,
    mut record: serde_json::Value,
    summarise: impl FnOnce(&[(usize, Vec<u64>)]) -> serde_json::Value,
) -> Result<(), IoError> {
    check_complete(files, out.extra_per_transient)?;
    let h0 = &files[0].header;
    let (stem, ext) = (out.stem, out.ext);
    let scene_text = h0.meta.get("scene_text").and_then(|v| v.as_str());
    let mut order: Vec<&RowsFile> = files.iter().collect();
    order.sort_by_key(|f| f.header.range[0]);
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
            .then(|| Previews::new(spec.mode, &spec.lasers, &spec.sensors, &spec.time));
        let mut cap = CaptureStream::create_with(out.dir.join(&name), &head, out.layout)?;
        let rows_budget = out.memory_limit.saturating_sub(cap.held_bytes() as u64);
        let step = (rows_budget / (8 * bins as u64)).max(1) as usize;
        let mut rows = Vec::new();
        for f in &order {
            let [a, b] = f.header.range;
            for k in (a..b).step_by(step) {
                let e = (k + step).min(b);
                rows.resize((e - k) * bins, 0.0);
                f.read_output_range(o, k..e, &mut rows)?;
                cap.write_rows(k, &rows)?;
                if let Some(p) = previews.as_mut() {
                    p.add_rows(&rows);
                }
            }
        }
        drop(rows);
        cap.finish().map_err(|e| IoError::Output {
            tag: spec.tag.clone(),
            source: Box::new(e),
        })?;
        if let Some(p) = previews {
            p.write(out.dir, stem)?;
        }
    }
    let mut points = Vec::with_capacity(h0.n_transients);
    for f in files {
        points.extend(f.read_extra()?);
    }
    points.sort_by_key(|p| p.0);
    if let Some(m) = record.as_object_mut() {
        m.insert("stats".into(), summarise(&points));
    }
    let path = out.dir.join(format!("{stem}.json"));
    let text = serde_json::to_string_pretty(&record).map_err(|e| IoError::Malformed {
        path: path.clone(),
        format: "JSON record",
        detail: e.to_string(),
    })?;
    crate::write_atomic(&path, |w| w.write_all(text.as_bytes()))
}
