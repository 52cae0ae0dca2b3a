//! Row files: finished transients of a render appended block by block, the on-disk form
//! of checkpoints (`OUT.h5.partial`, resumed by `nlos render --resume`) and of shards
//! (`OUT.shard-K-of-N.rows`, joined by `nlos merge`).
//!
//! Layout (little-endian):
//!
//! ```text
//! "NLOSROWS1\n"  u64 header_len  header (JSON, see RowsHeader)
//! block*:  "BLK1"  u64 start  u64 len  samples  extra  u64 checksum
//! ```
//!
//! `samples` holds, for every output of the header in order, `len * bins` f32 (that
//! output's bins); `extra` holds `len * extra_per_transient` u64 (per-transient counters).
//! The checksum is FNV-1a 64 over start, len, samples and extra. A block is appended and
//! synced in one go, so a killed writer leaves at most one torn block at the end: readers
//! ignore it and [`RowsWriter::resume`] cuts it off. Every size is checked against the
//! file's length before anything is allocated.

use crate::IoError;
use nlos_core::{Capture, CaptureMode, DVec3, ScanPoints, TimeAxis};
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 10] = b"NLOSROWS1\n";
const BLOCK_MAGIC: &[u8; 4] = b"BLK1";
const FORMAT: &str = "nlos rows";
/// Largest header accepted (it holds scan points: 64 MiB is ~1M points).
const MAX_HEADER: u64 = 64 << 20;

pub use nlos_core::rows::{Fnv64, RowBlock};

/// One output capture of a row file, without its samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutputSpec {
    /// File-name tag (`""` for the main capture, `"counts"`, `"direct"`, ...).
    pub tag: String,
    pub mode: CaptureMode,
    pub laser_origin: DVec3,
    pub sensor_origin: DVec3,
    pub lasers: ScanPoints,
    pub sensors: ScanPoints,
    pub time: TimeAxis,
}

impl OutputSpec {
    pub fn of(tag: &str, cap: &Capture) -> Self {
        Self {
            tag: tag.to_string(),
            mode: cap.mode,
            laser_origin: cap.laser_origin,
            sensor_origin: cap.sensor_origin,
            lasers: cap.lasers.clone(),
            sensors: cap.sensors.clone(),
            time: cap.time,
        }
    }

    /// The capture with `data` (checked against the geometry).
    pub fn capture(&self, data: Vec<f32>) -> Result<Capture, nlos_core::CoreError> {
        Capture::from_data(
            self.mode,
            self.laser_origin,
            self.sensor_origin,
            self.lasers.clone(),
            self.sensors.clone(),
            self.time,
            data,
        )
    }

    fn n_transients(&self) -> usize {
        Capture::transient_count(self.mode, &self.lasers, &self.sensors)
    }

    /// The head of the streamed HDF5 file of this output.
    pub fn head<'a>(&'a self, scene_info: Option<&'a str>) -> crate::h5stream::CaptureHead<'a> {
        crate::h5stream::CaptureHead {
            mode: self.mode,
            laser_origin: self.laser_origin,
            sensor_origin: self.sensor_origin,
            lasers: &self.lasers,
            sensors: &self.sensors,
            time: self.time,
            scene_info,
        }
    }
}

/// What a row file holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RowsHeader {
    /// Identifies the run (scene, meshes, seeds, settings; not the thread count): files
    /// with different fingerprints never mix.
    pub fingerprint: String,
    /// Transients of the whole capture.
    pub n_transients: usize,
    /// The transients this file is responsible for, `[start, end)`.
    pub range: [usize; 2],
    /// `[K, N]` for shard K of N (1-based), absent for a whole render.
    pub shard: Option<[usize; 2]>,
    pub outputs: Vec<OutputSpec>,
    pub extra_per_transient: usize,
    /// Free-form provenance carried to the final files (scene text, seeds, ...).
    pub meta: serde_json::Value,
}

/// Where a block sits in its file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BlockIndex {
    pub start: usize,
    pub len: usize,
    /// Offset of the first sample.
    offset: u64,
}

/// An opened row file: the header and the index of its complete blocks.
#[derive(Debug)]
pub struct RowsFile {
    pub path: PathBuf,
    pub header: RowsHeader,
    pub blocks: Vec<BlockIndex>,
    /// Bytes of the file up to the end of the last complete block.
    pub valid_len: u64,
    /// Bytes after it (a torn block from an interrupted write).
    pub torn_bytes: u64,
}

fn malformed(path: &Path, detail: impl Into<String>) -> IoError {
    IoError::Malformed {
        path: path.to_path_buf(),
        format: FORMAT,
        detail: detail.into(),
    }
}

impl RowsHeader {
    fn check(&self, path: &Path) -> Result<(), IoError> {
        let [a, b] = self.range;
        if a > b || b > self.n_transients {
            return Err(malformed(
                path,
                format!(
                    "range {a}..{b} is not inside 0..{} transients",
                    self.n_transients
                ),
            ));
        }
        if let Some([k, n]) = self.shard {
            if k == 0 || k > n {
                return Err(malformed(path, format!("shard {k}/{n}: need 1 <= K <= N")));
            }
        }
        if self.outputs.is_empty() {
            return Err(malformed(path, "no outputs"));
        }
        if self.extra_per_transient > 64 {
            return Err(malformed(
                path,
                format!("extra_per_transient {} > 64", self.extra_per_transient),
            ));
        }
        for o in &self.outputs {
            for (what, p) in [("lasers", &o.lasers), ("sensors", &o.sensors)] {
                ScanPoints::new(p.points.clone(), p.normals.clone(), p.grid)
                    .map_err(|e| malformed(path, format!("output `{}` {what}: {e}", o.tag)))?;
            }
            if o.n_transients() != self.n_transients {
                return Err(malformed(
                    path,
                    format!(
                        "output `{}` has {} transients, the header says {}",
                        o.tag,
                        o.n_transients(),
                        self.n_transients
                    ),
                ));
            }
            if o.time.bins == 0 {
                return Err(malformed(path, format!("output `{}` has 0 bins", o.tag)));
            }
            // Also what one block of every row would need: refuse absurd shapes up front.
            Capture::check_size(self.n_transients, o.time.bins, crate::CAPTURE_LIMIT_BYTES)
                .map_err(|_| IoError::TooLarge {
                    path: path.to_path_buf(),
                    name: format!("output `{}`", o.tag),
                    bytes: self.n_transients as u128 * o.time.bins as u128 * 4,
                    limit: crate::CAPTURE_LIMIT_BYTES,
                })?;
        }
        Ok(())
    }

    /// Bytes of one transient's samples and extras.
    fn row_bytes(&self) -> u64 {
        self.outputs
            .iter()
            .map(|o| o.time.bins as u64 * 4)
            .sum::<u64>()
            + self.extra_per_transient as u64 * 8
    }
}

fn read_u64(r: &mut impl Read) -> std::io::Result<u64> {
    let mut b = [0u8; 8];
    r.read_exact(&mut b)?;
    Ok(u64::from_le_bytes(b))
}

impl RowsFile {
    /// Opens a row file and indexes its complete blocks (a torn last block is skipped and
    /// reported in `torn_bytes`; a damaged block before the end is an error).
    pub fn open(path: impl AsRef<Path>) -> Result<Self, IoError> {
        let path = path.as_ref();
        let io = |e| IoError::io(path, e);
        // Row files are streamed, never read whole: only the kind of file is checked.
        let meta = std::fs::metadata(path).map_err(io)?;
        nlos_core::limits::check_input(&meta, u64::MAX, "row file").map_err(|e| {
            IoError::Input {
                path: path.to_path_buf(),
                detail: e.to_string(),
            }
        })?;
        let mut f = std::io::BufReader::new(File::open(path).map_err(io)?);
        let file_len = f.get_ref().metadata().map_err(io)?.len();
        let mut magic = [0u8; 10];
        if f.read_exact(&mut magic).is_err() || &magic != MAGIC {
            return Err(malformed(path, "does not start with NLOSROWS1"));
        }
        let hlen = read_u64(&mut f).map_err(|_| malformed(path, "truncated header"))?;
        if hlen > MAX_HEADER || 18 + hlen > file_len {
            return Err(malformed(
                path,
                format!("header length {hlen} does not fit the file ({file_len} bytes)"),
            ));
        }
        let mut text = vec![0u8; hlen as usize];
        f.read_exact(&mut text).map_err(io)?;
        let header: RowsHeader =
            serde_json::from_slice(&text).map_err(|e| malformed(path, format!("header: {e}")))?;
        header.check(path)?;
        let row_bytes = header.row_bytes();
        let mut pos = 18 + hlen;
        let mut blocks = Vec::new();
        let [a, b] = header.range;
        let mut torn = 0;
        while pos < file_len {
            let rest = file_len - pos;
            if rest < 20 {
                torn = rest;
                break;
            }
            let mut m = [0u8; 4];
            f.read_exact(&mut m).map_err(io)?;
            let start = read_u64(&mut f).map_err(io)?;
            let len = read_u64(&mut f).map_err(io)?;
            if &m != BLOCK_MAGIC {
                return Err(malformed(path, format!("no block marker at byte {pos}")));
            }
            let body = (len as u128) * (row_bytes as u128);
            if body + 28 > rest as u128 {
                torn = rest;
                break;
            }
            let (s, l) = (start as usize, len as usize);
            if start < a as u64 || start + len > b as u64 || len == 0 {
                return Err(malformed(
                    path,
                    format!("block at byte {pos}: transients {start}..+{len} outside {a}..{b}"),
                ));
            }
            let mut h = Fnv64::default();
            h.update(&start.to_le_bytes());
            h.update(&len.to_le_bytes());
            let mut left = body as u64;
            let mut buf = vec![0u8; 1 << 16];
            while left > 0 {
                let n = left.min(buf.len() as u64) as usize;
                f.read_exact(&mut buf[..n]).map_err(io)?;
                h.update(&buf[..n]);
                left -= n as u64;
            }
            let sum = read_u64(&mut f).map_err(io)?;
            let end = pos + 28 + body as u64;
            if sum != h.0 {
                if end == file_len {
                    // The last block, damaged while being written.
                    torn = rest;
                    break;
                }
                return Err(malformed(
                    path,
                    format!("block at byte {pos}: bad checksum"),
                ));
            }
            blocks.push(BlockIndex {
                start: s,
                len: l,
                offset: pos + 20,
            });
            pos = end;
        }
        let mut sorted: Vec<&BlockIndex> = blocks.iter().collect();
        sorted.sort_by_key(|x| x.start);
        if let Some(w) = sorted
            .windows(2)
            .find(|w| w[0].start + w[0].len > w[1].start)
        {
            return Err(malformed(
                path,
                format!(
                    "transients {}..{} are in two blocks",
                    w[1].start,
                    w[0].start + w[0].len
                ),
            ));
        }
        Ok(Self {
            path: path.to_path_buf(),
            header,
            blocks,
            valid_len: pos,
            torn_bytes: torn,
        })
    }

    /// Transients of the file's range that no complete block holds yet, as ranges.
    pub fn missing(&self) -> Vec<std::ops::Range<usize>> {
        let [a, b] = self.header.range;
        let mut sorted: Vec<(usize, usize)> =
            self.blocks.iter().map(|x| (x.start, x.len)).collect();
        sorted.sort();
        let mut out = Vec::new();
        let mut next = a;
        for (s, l) in sorted {
            if s > next {
                out.push(next..s);
            }
            next = next.max(s + l);
        }
        if next < b {
            out.push(next..b);
        }
        out
    }

    /// Copies output `o`'s rows of every block into `dest` (the whole capture's samples,
    /// `n_transients * bins`).
    pub fn read_output_into(&self, o: usize, dest: &mut [f32]) -> Result<(), IoError> {
        let h = &self.header;
        let bins = h.outputs[o].time.bins;
        if dest.len() != h.n_transients * bins {
            return Err(malformed(
                &self.path,
                "internal: destination of the wrong size",
            ));
        }
        for blk in &self.blocks {
            let r = blk.start..blk.start + blk.len;
            self.read_output_range(o, r.clone(), &mut dest[r.start * bins..r.end * bins])?;
        }
        Ok(())
    }

    /// Copies output `o`'s rows of transients `range` into `dest` (`range.len() * bins`
    /// samples); every transient of `range` must be in one of the file's blocks. Memory:
    /// `dest` and as many bytes again.
    pub fn read_output_range(
        &self,
        o: usize,
        range: std::ops::Range<usize>,
        dest: &mut [f32],
    ) -> Result<(), IoError> {
        let h = &self.header;
        let bins = h.outputs[o].time.bins;
        if dest.len() != range.len() * bins {
            return Err(malformed(
                &self.path,
                "internal: destination of the wrong size",
            ));
        }
        let mut f = File::open(&self.path).map_err(|e| IoError::io(&self.path, e))?;
        let before: u64 = h.outputs[..o].iter().map(|x| x.time.bins as u64 * 4).sum();
        let mut buf = Vec::new();
        let mut covered = 0;
        for blk in &self.blocks {
            let (a, b) = (
                blk.start.max(range.start),
                (blk.start + blk.len).min(range.end),
            );
            if a >= b {
                continue;
            }
            let off = blk.offset + before * blk.len as u64 + ((a - blk.start) * bins * 4) as u64;
            f.seek(SeekFrom::Start(off))
                .map_err(|e| IoError::io(&self.path, e))?;
            buf.resize((b - a) * bins * 4, 0);
            f.read_exact(&mut buf)
                .map_err(|e| IoError::io(&self.path, e))?;
            let out = &mut dest[(a - range.start) * bins..(b - range.start) * bins];
            for (v, b) in out.iter_mut().zip(buf.chunks_exact(4)) {
                *v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
            }
            covered += b - a;
        }
        if covered != range.len() {
            return Err(malformed(
                &self.path,
                format!(
                    "transients {}..{} are not all in the file's blocks",
                    range.start, range.end
                ),
            ));
        }
        Ok(())
    }

    /// The extras of every transient in the file's blocks, `(transient, values)` sorted.
    pub fn read_extra(&self) -> Result<Vec<(usize, Vec<u64>)>, IoError> {
        let h = &self.header;
        let e = h.extra_per_transient;
        let samples: u64 = h.outputs.iter().map(|x| x.time.bins as u64 * 4).sum();
        let mut f = File::open(&self.path).map_err(|err| IoError::io(&self.path, err))?;
        let mut out = Vec::new();
        let mut buf = Vec::new();
        for blk in &self.blocks {
            f.seek(SeekFrom::Start(blk.offset + samples * blk.len as u64))
                .map_err(|err| IoError::io(&self.path, err))?;
            buf.resize(blk.len * e * 8, 0);
            f.read_exact(&mut buf)
                .map_err(|err| IoError::io(&self.path, err))?;
            for (i, row) in buf.chunks_exact(e * 8).enumerate() {
                let vals = row
                    .chunks_exact(8)
                    .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])))
                    .collect();
                out.push((blk.start + i, vals));
            }
        }
        out.sort_by_key(|x| x.0);
        Ok(out)
    }
}

/// Appends blocks to a row file, syncing each one to disk.
pub struct RowsWriter {
    file: File,
    path: PathBuf,
    header: RowsHeader,
}

impl RowsWriter {
    /// Creates `path` (refusing to overwrite an existing file) with `header`.
    pub fn create(path: impl AsRef<Path>, header: RowsHeader) -> Result<Self, IoError> {
        let path = path.as_ref();
        header.check(path)?;
        let io = |e| IoError::io(path, e);
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(io)?;
        let text = serde_json::to_vec(&header).map_err(|e| malformed(path, e.to_string()))?;
        let mut head = Vec::with_capacity(18 + text.len());
        head.extend_from_slice(MAGIC);
        head.extend_from_slice(&(text.len() as u64).to_le_bytes());
        head.extend_from_slice(&text);
        file.write_all(&head).map_err(io)?;
        file.sync_all().map_err(io)?;
        Ok(Self {
            file,
            path: path.to_path_buf(),
            header,
        })
    }

    /// Reopens a row file for appending, after checking that it belongs to the run
    /// described by `header` (same fingerprint, range, shard and outputs) and cutting off
    /// a torn last block. Returns the writer and the transients still to do.
    pub fn resume(
        path: impl AsRef<Path>,
        header: RowsHeader,
    ) -> Result<(Self, Vec<std::ops::Range<usize>>), IoError> {
        let path = path.as_ref();
        let existing = RowsFile::open(path)?;
        let e = &existing.header;
        let same = e.fingerprint == header.fingerprint
            && e.range == header.range
            && e.shard == header.shard
            && e.outputs == header.outputs
            && e.extra_per_transient == header.extra_per_transient;
        if !same {
            return Err(IoError::Unexpected {
                path: path.to_path_buf(),
                name: "header".into(),
                expected: format!(
                    "the same run (fingerprint {}, transients {:?}, shard {:?})",
                    header.fingerprint, header.range, header.shard
                ),
                found: format!(
                    "fingerprint {}, transients {:?}, shard {:?}: another scene, seed or \
                     setting; delete the file to start over",
                    e.fingerprint, e.range, e.shard
                ),
            });
        }
        let io = |err| IoError::io(path, err);
        let file = std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(io)?;
        file.set_len(existing.valid_len).map_err(io)?;
        file.sync_all().map_err(io)?;
        let mut w = Self {
            file,
            path: path.to_path_buf(),
            header,
        };
        w.file.seek(SeekFrom::End(0)).map_err(io)?;
        Ok((w, existing.missing()))
    }

    pub fn header(&self) -> &RowsHeader {
        &self.header
    }

    /// Appends one block and syncs it.
    pub fn append(&mut self, block: &RowBlock) -> Result<(), IoError> {
        let path = self.path.clone();
        let h = &self.header;
        let [a, b] = h.range;
        let ok_shape = block.data.len() == h.outputs.len()
            && block
                .data
                .iter()
                .zip(&h.outputs)
                .all(|(d, o)| d.len() == block.len * o.time.bins)
            && block.extra.len() == block.len * h.extra_per_transient;
        if !ok_shape || block.start < a || block.start + block.len > b || block.len == 0 {
            return Err(malformed(
                &path,
                format!(
                    "internal: block {}..+{} does not match the header",
                    block.start, block.len
                ),
            ));
        }
        let mut bytes = Vec::with_capacity(28 + block.len * h.row_bytes() as usize);
        bytes.extend_from_slice(BLOCK_MAGIC);
        bytes.extend_from_slice(&(block.start as u64).to_le_bytes());
        bytes.extend_from_slice(&(block.len as u64).to_le_bytes());
        for d in &block.data {
            for v in d {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        for v in &block.extra {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let mut hsh = Fnv64::default();
        hsh.update(&bytes[4..]);
        bytes.extend_from_slice(&hsh.0.to_le_bytes());
        let io = |e| IoError::io(&path, e);
        self.file.write_all(&bytes).map_err(io)?;
        self.file.sync_data().map_err(io)?;
        Ok(())
    }
}

/// The render driver's sink (`nlos_render::driver`): each block is appended and synced.
impl nlos_core::rows::RowSink for RowsWriter {
    type Error = IoError;
    fn append(&mut self, block: &RowBlock) -> Result<(), IoError> {
        RowsWriter::append(self, block)
    }
}
