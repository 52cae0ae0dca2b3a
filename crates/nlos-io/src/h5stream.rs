//! A streaming writer of y-tal captures ([`crate::hdf5`]'s layout) whose memory does not
//! grow with the capture: the file's metadata and small datasets are written up front,
//! and H's samples as the rows arrive ([`CaptureStream::write_rows`]), either
//! **chunked** ([`HLayout::Chunked`], what `nlos render`/`merge` write by default) or
//! **contiguous** ([`HLayout::Contiguous`]).
//!
//! hdf5-pure 0.47's `FileBuilder` takes every dataset's values in memory (its
//! `finish_to` streams the *encoding*, not the data), and its in-place appends are for
//! rank-1 chunked datasets only; H is `(T, ...)` with time slowest. So this module writes
//! exactly the few HDF5 structures y-tal's layout needs, from the HDF5 File Format
//! Specification 3.0:
//!
//! - superblock version 2 (8-byte offsets and lengths, Jenkins lookup3 checksum);
//! - version-2 object headers (`OHDR`, checksummed): the root group stores its links
//!   compactly (Link Info, Group Info and one Link message per dataset), each dataset
//!   has Dataspace (v2), Datatype, Fill Value (v3) and Data Layout (v3) messages;
//! - datatypes as h5py gives y-tal's files: little-endian IEEE float32/float64, enums
//!   over int32 (`H_format`, `*_grid_format`), numpy bool (an enum over int8,
//!   `FALSE`/`TRUE`), a variable-length UTF-8 string (`scene_info`) whose bytes live in
//!   a global heap collection (`GCOL`);
//! - for chunked H: Data Layout v3 class 2 indexed by a version-1 B-tree of raw-data
//!   chunk nodes (`TREE`, type 1; what libhdf5 writes under its default format bounds,
//!   so libhdf5 ≥ 1.8, h5py, y-tal and hdf5-pure all read it), and a Filter Pipeline
//!   message (v2) for shuffle (id 2) and deflate (id 1, zlib via flate2).
//!
//! Contiguous: H's data comes last in the file, so the file's size is known before the
//! first sample: a row block `[k0, k0 + B)` of transient-major samples becomes `T` writes
//! of `B` float32 at `H[t, k0..k0 + B]`. The writer holds one block's bytes.
//!
//! Chunked ([`ChunkPlan`]): a chunk is all `T` bins of a run of consecutive transients, so
//! it is complete the moment its last transient arrives; it is then filtered, appended
//! to the file and entered in the B-tree, whose nodes are appended as they fill (a leaf
//! when its 65th successor chunk arrives; the right-sibling link of the node before is
//! patched in place) and, for the open ones, at the end; H's object header is rewritten
//! with the root's address at the end. The writer holds one chunk, its compressed copy
//! and at most 64 keys per B-tree level.
//!
//! Like [`crate::hdf5::write_capture`], the file is written under a temporary name in
//! the destination folder and renamed into place by [`CaptureStream::finish`]; dropped
//! unfinished, it leaves nothing. The superblock (with the HDF5 signature) is written
//! last, so a file torn by a kill is not HDF5 at all.

use crate::hdf5::{ytal_layout, GridFormat, HFormat, PointsOut};
use crate::IoError;
use nlos_core::{CaptureMode, DVec3, ScanPoints, TimeAxis};
use std::path::{Path, PathBuf};

const UNDEF: u64 = u64::MAX;
const SUPERBLOCK_LEN: u64 = 48;
/// HDF5's smallest global heap collection (H5HG_MINSIZE).
const GCOL_MIN: u64 = 4096;

/// Jenkins' lookup3 `hashlittle` (the checksum of HDF5's version-2 structures).
pub fn lookup3(data: &[u8], init: u32) -> u32 {
    fn rot(x: u32, k: u32) -> u32 {
        x.rotate_left(k)
    }
    let mut a = 0xdead_beef_u32
        .wrapping_add(data.len() as u32)
        .wrapping_add(init);
    let (mut b, mut c) = (a, a);
    let word = |s: &[u8], i: usize| -> u32 {
        let mut w = [0u8; 4];
        if i < s.len() {
            let n = (s.len() - i).min(4);
            w[..n].copy_from_slice(&s[i..i + n]);
        }
        u32::from_le_bytes(w)
    };
    let mut k = data;
    while k.len() > 12 {
        a = a.wrapping_add(word(k, 0));
        b = b.wrapping_add(word(k, 4));
        c = c.wrapping_add(word(k, 8));
        // mix(a, b, c)
        a = a.wrapping_sub(c);
        a ^= rot(c, 4);
        c = c.wrapping_add(b);
        b = b.wrapping_sub(a);
        b ^= rot(a, 6);
        a = a.wrapping_add(c);
        c = c.wrapping_sub(b);
        c ^= rot(b, 8);
        b = b.wrapping_add(a);
        a = a.wrapping_sub(c);
        a ^= rot(c, 16);
        c = c.wrapping_add(b);
        b = b.wrapping_sub(a);
        b ^= rot(a, 19);
        a = a.wrapping_add(c);
        c = c.wrapping_sub(b);
        c ^= rot(b, 4);
        b = b.wrapping_add(a);
        k = &k[12..];
    }
    if k.is_empty() {
        return c;
    }
    // The last 1..=12 bytes, zero-padded (what the byte-wise switch of lookup3.c adds).
    a = a.wrapping_add(word(k, 0));
    b = b.wrapping_add(word(k, 4));
    c = c.wrapping_add(word(k, 8));
    // final(a, b, c)
    c ^= b;
    c = c.wrapping_sub(rot(b, 14));
    a ^= c;
    a = a.wrapping_sub(rot(c, 11));
    b ^= a;
    b = b.wrapping_sub(rot(a, 25));
    c ^= b;
    c = c.wrapping_sub(rot(b, 16));
    a ^= c;
    a = a.wrapping_sub(rot(c, 4));
    b ^= a;
    b = b.wrapping_sub(rot(a, 14));
    c ^= b;
    c = c.wrapping_sub(rot(b, 24));
    c
}

// ---- datatype messages (HDF5 spec IV.A.2.d) ----

fn dt_header(class: u8, bits: [u8; 3], size: u32) -> Vec<u8> {
    let mut v = vec![class | (1 << 4), bits[0], bits[1], bits[2]];
    v.extend(size.to_le_bytes());
    v
}

fn dt_int(size: u32, signed: bool) -> Vec<u8> {
    let mut v = dt_header(0, [if signed { 0x08 } else { 0 }, 0, 0], size);
    v.extend(0u16.to_le_bytes());
    v.extend((size as u16 * 8).to_le_bytes());
    v
}

fn dt_float(size: u32) -> Vec<u8> {
    // (sign bit, exponent location, exponent size, mantissa size, bias)
    let (sign, eloc, esize, msize, bias): (u8, u8, u8, u8, u32) = if size == 4 {
        (31, 23, 8, 23, 127)
    } else {
        (63, 52, 11, 52, 1023)
    };
    // 0x20: mantissa normalisation "most significant bit implied".
    let mut v = dt_header(1, [0x20, sign, 0], size);
    v.extend(0u16.to_le_bytes());
    v.extend((size as u16 * 8).to_le_bytes());
    v.extend([eloc, esize, 0, msize]);
    v.extend(bias.to_le_bytes());
    v
}

/// An enum over `base` (version 1: names NUL-terminated, padded to 8 bytes).
fn dt_enum(base: Vec<u8>, base_size: u32, members: &[(&str, i32)]) -> Vec<u8> {
    let n = members.len() as u16;
    let [lo, hi] = n.to_le_bytes();
    let mut v = dt_header(8, [lo, hi, 0], base_size);
    v.extend(base);
    for (name, _) in members {
        let mut b = name.as_bytes().to_vec();
        b.push(0);
        b.resize(b.len().div_ceil(8) * 8, 0);
        v.extend(b);
    }
    for (_, val) in members {
        v.extend(&val.to_le_bytes()[..base_size as usize]);
    }
    v
}

/// A variable-length UTF-8 string (over unsigned char, as the HDF5 library builds it).
fn dt_vlen_utf8() -> Vec<u8> {
    // bits 0-3 type 1 (string), 4-7 padding 0 (NUL-terminated), 8-11 charset 1 (UTF-8).
    let mut v = dt_header(9, [0x01, 0x01, 0], 16);
    v.extend(dt_int(1, false));
    v
}

// ---- object headers ----

/// A version-2 object header holding `msgs` (type, body), with its checksum.
fn object_header(msgs: &[(u8, Vec<u8>)]) -> Vec<u8> {
    let body: usize = msgs.iter().map(|(_, m)| 4 + m.len()).sum();
    // flags bits 0-1 = 2: the size of chunk 0 is a 4-byte field.
    let mut v = b"OHDR".to_vec();
    v.extend([2, 2]);
    v.extend((body as u32).to_le_bytes());
    for (ty, m) in msgs {
        v.push(*ty);
        v.extend((m.len() as u16).to_le_bytes());
        v.push(0);
        v.extend(m);
    }
    let sum = lookup3(&v, 0);
    v.extend(sum.to_le_bytes());
    v
}

fn dataspace(shape: &[u64]) -> Vec<u8> {
    // version 2; type 0 = scalar, 1 = simple.
    let mut v = vec![
        2,
        shape.len() as u8,
        0,
        if shape.is_empty() { 0 } else { 1 },
    ];
    for d in shape {
        v.extend(d.to_le_bytes());
    }
    v
}

fn dataset_header(dtype: &[u8], shape: &[u64], addr: u64, size: u64) -> Vec<u8> {
    // Fill value v3, flags: allocation time late (2), fill written "if set" (2 << 2).
    let fill = vec![3, 2 | (2 << 2)];
    let mut layout = vec![3, 1];
    layout.extend(addr.to_le_bytes());
    layout.extend(size.to_le_bytes());
    object_header(&[
        (0x01, dataspace(shape)),
        (0x03, dtype.to_vec()),
        (0x05, fill),
        (0x08, layout),
    ])
}

/// The header of a chunked dataset: Data Layout v3 class 2 (`chunk` = the chunk's
/// dimensions then the element size, as the layout stores them) indexed by the version-1
/// B-tree at `btree`, and a Filter Pipeline message (v2) when `filters` is not empty.
fn chunked_dataset_header(
    dtype: &[u8],
    shape: &[u64],
    chunk: &[u64],
    filters: &[Filter],
    btree: u64,
) -> Vec<u8> {
    // Fill value v3: allocation time incremental (3, libhdf5's default for chunked
    // datasets), fill written "if set" (2 << 2).
    let fill = vec![3, 3 | (2 << 2)];
    let mut layout = vec![3, 2, chunk.len() as u8];
    layout.extend(btree.to_le_bytes());
    for &d in chunk {
        layout.extend((d as u32).to_le_bytes());
    }
    let mut msgs = vec![
        (0x01, dataspace(shape)),
        (0x03, dtype.to_vec()),
        (0x05, fill),
    ];
    if !filters.is_empty() {
        // Filter Pipeline v2: ids below 256 carry no name.
        let mut m = vec![2, filters.len() as u8];
        for f in filters {
            let (id, cd) = match *f {
                Filter::Shuffle => (2u16, 4u32),
                Filter::Deflate(level) => (1u16, level as u32),
            };
            m.extend(id.to_le_bytes());
            // flags: optional (H5Z_FLAG_OPTIONAL), as H5Pset_shuffle/H5Pset_deflate set.
            m.extend(1u16.to_le_bytes());
            m.extend(1u16.to_le_bytes());
            m.extend(cd.to_le_bytes());
        }
        msgs.push((0x0B, m));
    }
    msgs.push((0x08, layout));
    object_header(&msgs)
}

fn root_header(links: &[(&str, u64)]) -> Vec<u8> {
    // Link Info v0: no creation order, compact storage (no fractal heap, no name index).
    let mut linfo = vec![0, 0];
    linfo.extend(UNDEF.to_le_bytes());
    linfo.extend(UNDEF.to_le_bytes());
    let mut msgs = vec![(0x02, linfo), (0x0A, vec![0, 0])];
    for (name, addr) in links {
        // Link v1, flags 0: a hard link with a 1-byte name length, ASCII name.
        let mut m = vec![1, 0, name.len() as u8];
        m.extend(name.as_bytes());
        m.extend(addr.to_le_bytes());
        msgs.push((0x06, m));
    }
    object_header(&msgs)
}

/// A global heap collection holding `obj` as object 1.
fn global_heap(obj: &[u8]) -> Vec<u8> {
    let padded = (obj.len() as u64).div_ceil(8) * 8;
    let size = (16 + 16 + padded + 16).max(GCOL_MIN).div_ceil(8) * 8;
    let mut v = b"GCOL".to_vec();
    v.extend([1, 0, 0, 0]);
    v.extend(size.to_le_bytes());
    v.extend(1u16.to_le_bytes());
    v.extend(1u16.to_le_bytes());
    v.extend([0; 4]);
    v.extend((obj.len() as u64).to_le_bytes());
    v.extend(obj);
    v.resize(v.len() + (padded as usize - obj.len()), 0);
    // Object 0: the free space, its size counting its own header.
    let free = size - v.len() as u64;
    v.extend(0u16.to_le_bytes());
    v.extend(0u16.to_le_bytes());
    v.extend([0; 4]);
    v.extend(free.to_le_bytes());
    v.resize(size as usize, 0);
    v
}

/// The geometry and time axis of a capture, without samples: what the file's header
/// needs before the first row.
#[derive(Debug, Clone)]
pub struct CaptureHead<'a> {
    pub mode: CaptureMode,
    pub laser_origin: DVec3,
    pub sensor_origin: DVec3,
    pub lasers: &'a ScanPoints,
    pub sensors: &'a ScanPoints,
    pub time: TimeAxis,
    pub scene_info: Option<&'a str>,
}

impl<'a> CaptureHead<'a> {
    /// The head of a whole capture.
    pub fn of(cap: &'a nlos_core::Capture) -> Self {
        Self {
            mode: cap.mode,
            laser_origin: cap.laser_origin,
            sensor_origin: cap.sensor_origin,
            lasers: &cap.lasers,
            sensors: &cap.sensors,
            time: cap.time,
            scene_info: cap.scene_info.as_deref(),
        }
    }

    pub fn n_transients(&self) -> usize {
        nlos_core::Capture::transient_count(self.mode, self.lasers, self.sensors)
    }
}

/// One small dataset: name, datatype message, shape, bytes.
struct Small {
    name: String,
    dtype: Vec<u8>,
    shape: Vec<u64>,
    data: Vec<u8>,
}

fn f64_bytes(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// How the streaming writer stores H.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HLayout {
    /// One block at a known address, written in place (`T` writes per row block). Any
    /// reader can map it directly (`numpy.memmap` at `dset.id.get_offset()`); no
    /// compression.
    Contiguous,
    /// Chunks of all `T` bins × a block of consecutive transients ([`ChunkPlan`]),
    /// each written once, in order, the moment its last transient arrives; the chunk
    /// index (a version-1 B-tree) is written as its nodes fill and at the end.
    Chunked(Chunking),
}

/// The chunk size and filters of [`HLayout::Chunked`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Chunking {
    /// Target bytes of a chunk's samples (uncompressed); a chunk holds at least one
    /// whole transient, and at most 1 GiB.
    pub target_bytes: usize,
    /// zlib level (0–9) of HDF5's deflate filter; `None` stores the chunks raw.
    pub deflate: Option<u8>,
    /// HDF5's shuffle filter (the bytes of the float32s grouped by significance) before
    /// deflate.
    pub shuffle: bool,
}

impl Chunking {
    /// The default chunk: 1 MiB of samples, libhdf5's default chunk-cache size, so a
    /// reader's cache holds a whole chunk.
    pub const DEFAULT_TARGET: usize = 1 << 20;

    /// Raw (unfiltered) chunks of about `target_bytes`.
    pub fn raw(target_bytes: usize) -> Self {
        Self {
            target_bytes,
            deflate: None,
            shuffle: false,
        }
    }

    fn filters(&self) -> Vec<Filter> {
        let mut f = Vec::new();
        if self.shuffle {
            f.push(Filter::Shuffle);
        }
        if let Some(level) = self.deflate {
            f.push(Filter::Deflate(level));
        }
        f
    }
}

impl Default for HLayout {
    fn default() -> Self {
        HLayout::Chunked(Chunking::raw(Chunking::DEFAULT_TARGET))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Filter {
    Shuffle,
    Deflate(u8),
}

/// The largest chunk (bytes): the B-tree keys store a chunk's size in 32 bits.
const MAX_CHUNK_BYTES: usize = 1 << 30;

/// How H `(T, d1, …, dr)` is cut into chunks so that each chunk is a run of consecutive
/// transients with all their bins: the chunk is `(T, 1, …, 1, c, d_{j+1}, …, dr)` —
/// whole along the axes after a split axis `j`, `c ≤ d_j` along it, one along the axes
/// before — with as many transients as fit `target_bytes` (at least one). Transient k is
/// H's trailing index in row-major order, so chunk i holds transients
/// `[k0_i, k0_i + len_i)`, the chunks come in the order of k, and their B-tree keys
/// (their offsets, compared lexicographically) in the same order. A chunk cut by the
/// end of the split axis holds fewer transients (HDF5 stores it whole, padded).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChunkPlan {
    /// H's shape `(T, …)`.
    pub shape: Vec<u64>,
    /// The chunk's shape `(T, …)`.
    pub chunk: Vec<u64>,
    split: usize,
}

impl ChunkPlan {
    pub fn new(shape: &[u64], target_bytes: usize) -> Self {
        let bins = shape[0].max(1);
        let mut rem = (target_bytes.min(MAX_CHUNK_BYTES) as u64 / (4 * bins)).max(1);
        let mut chunk = vec![1; shape.len()];
        chunk[0] = shape[0];
        let mut split = shape.len() - 1;
        for j in (1..shape.len()).rev() {
            let d = shape[j].max(1);
            let take = d.min(rem).max(1);
            chunk[j] = take;
            split = j;
            if take < d {
                break;
            }
            rem /= d;
            if rem == 0 {
                break;
            }
        }
        Self {
            shape: shape.to_vec(),
            chunk,
            split,
        }
    }

    /// Transients a chunk holds (its capacity; an edge chunk uses fewer).
    pub fn transients_per_chunk(&self) -> usize {
        self.chunk[1..].iter().product::<u64>() as usize
    }

    /// Bytes of a chunk's samples.
    pub fn chunk_bytes(&self) -> usize {
        self.transients_per_chunk() * self.shape[0] as usize * 4
    }

    fn stride(&self, axis: usize) -> u64 {
        self.shape[axis + 1..].iter().product()
    }

    /// The chunk starting at transient `k0`: its offset in H (elements, one per axis,
    /// then 0 for the element-size axis of the B-tree key) and its transient count.
    fn at(&self, k0: usize) -> (Vec<u64>, usize) {
        let k0 = k0 as u64;
        let mut off = vec![0; self.shape.len() + 1];
        for (i, o) in off.iter_mut().enumerate().take(self.split).skip(1) {
            *o = (k0 / self.stride(i)) % self.shape[i];
        }
        let j = self.split;
        let s = self.stride(j);
        let g = ((k0 / s) % self.shape[j]) / self.chunk[j];
        off[j] = g * self.chunk[j];
        let len = self.chunk[j].min(self.shape[j] - off[j]) * s;
        (off, len as usize)
    }

    /// The B-tree's last right key: H's extent rounded up to whole chunks.
    fn end_key(&self) -> Vec<u64> {
        let mut v: Vec<u64> = self
            .shape
            .iter()
            .zip(&self.chunk)
            .map(|(&d, &c)| d.div_ceil(c) * c)
            .collect();
        v.push(4);
        v
    }

    /// The Data Layout message's dimensions: the chunk's, then the element size.
    fn layout_dims(&self) -> Vec<u64> {
        let mut v = self.chunk.clone();
        v.push(4);
        v
    }
}

// ---- the chunk index: a version-1 B-tree of raw-data chunks (spec III.A.1) ----

/// Entries of a node (2K, with K = libhdf5's `HDF5_BTREE_CHUNK_IK_DEF` = 32). A v2
/// superblock stores no K, so libhdf5 sizes every chunk B-tree node it reads from this
/// K: nodes are written at that full size, the unused slots zero.
const BTREE_ENTRIES: usize = 64;

/// A chunk key: the chunk's size in the file and its offset (filter mask 0).
#[derive(Debug, Clone)]
struct Key {
    nbytes: u32,
    offset: Vec<u64>,
}

#[derive(Default)]
struct Level {
    /// (left key, child address) of the node being filled.
    pending: Vec<(Key, u64)>,
    /// The last node written at this level (its right sibling is patched when the next
    /// one is written).
    last: Option<u64>,
    written: usize,
}

/// Builds the B-tree bottom-up while the chunks stream: a node is written as soon as
/// its 65th successor arrives (so its right key is that successor's), its first key and
/// address go one level up. Memory: at most 64 keys a level.
struct BTreeWriter {
    ndims: usize,
    levels: Vec<Level>,
}

impl BTreeWriter {
    fn new(ndims: usize) -> Self {
        Self {
            ndims,
            levels: Vec::new(),
        }
    }

    fn node_len(&self) -> usize {
        let key = 8 + 8 * self.ndims;
        24 + BTREE_ENTRIES * 8 + (BTREE_ENTRIES + 1) * key
    }

    fn encode_key(v: &mut Vec<u8>, k: &Key) {
        v.extend(k.nbytes.to_le_bytes());
        v.extend(0u32.to_le_bytes());
        for o in &k.offset {
            v.extend(o.to_le_bytes());
        }
    }

    fn push(
        &mut self,
        level: usize,
        key: Key,
        child: u64,
        f: &std::fs::File,
        at: &mut u64,
    ) -> std::io::Result<()> {
        if self.levels.len() == level {
            self.levels.push(Level::default());
        }
        if self.levels[level].pending.len() == BTREE_ENTRIES {
            let (first, node) = self.flush(level, &key, f, at)?;
            self.push(level + 1, first, node, f, at)?;
        }
        self.levels[level].pending.push((key, child));
        Ok(())
    }

    fn flush(
        &mut self,
        level: usize,
        right: &Key,
        f: &std::fs::File,
        at: &mut u64,
    ) -> std::io::Result<(Key, u64)> {
        let len = self.node_len();
        let l = &mut self.levels[level];
        let mut v = b"TREE".to_vec();
        v.push(1);
        v.push(level as u8);
        v.extend((l.pending.len() as u16).to_le_bytes());
        v.extend(l.last.unwrap_or(UNDEF).to_le_bytes());
        v.extend(UNDEF.to_le_bytes());
        for (k, child) in &l.pending {
            Self::encode_key(&mut v, k);
            v.extend(child.to_le_bytes());
        }
        Self::encode_key(&mut v, right);
        v.resize(len, 0);
        let addr = *at;
        write_at(f, &v, addr)?;
        *at += len as u64;
        if let Some(prev) = l.last {
            // The previous node's right sibling (after "TREE", type, level, entries and
            // the left sibling).
            write_at(f, &addr.to_le_bytes(), prev + 16)?;
        }
        l.last = Some(addr);
        l.written += 1;
        let first = l.pending[0].0.clone();
        l.pending.clear();
        Ok((first, addr))
    }

    /// Writes the nodes still open; returns the root's address.
    fn finish(&mut self, end: &Key, f: &std::fs::File, at: &mut u64) -> std::io::Result<u64> {
        let mut level = 0;
        loop {
            let l = &self.levels[level];
            if level > 0 && level + 1 == self.levels.len() && l.written == 0 && l.pending.len() == 1
            {
                return Ok(l.pending[0].1);
            }
            let (first, node) = self.flush(level, end, f, at)?;
            self.push(level + 1, first, node, f, at)?;
            level += 1;
        }
    }
}

fn superblock(eof: u64) -> Vec<u8> {
    let mut out = b"\x89HDF\r\n\x1a\n".to_vec();
    out.extend([2, 8, 8, 0]);
    out.extend(0u64.to_le_bytes());
    out.extend(UNDEF.to_le_bytes());
    out.extend(eof.to_le_bytes());
    out.extend(SUPERBLOCK_LEN.to_le_bytes());
    let sum = lookup3(&out, 0);
    out.extend(sum.to_le_bytes());
    out
}

/// The start of a streamed file.
struct Head {
    /// Everything before H's samples (contiguous) or its first chunk (chunked).
    bytes: Vec<u8>,
    /// Where H's samples or chunks start.
    data_addr: u64,
    /// H's object header: address and its datatype and shape.
    h_header_addr: u64,
    h_dtype: Vec<u8>,
    h_shape: Vec<u64>,
    /// The file's size once complete (contiguous) or now (chunked).
    eof: u64,
}

/// The bytes before H's samples, and H's address.
fn file_head(head: &CaptureHead, plan: Option<(&ChunkPlan, &[Filter])>) -> Head {
    let bins = head.time.bins;
    let n = head.n_transients();
    let (hformat, hshape, lasers, sensors) =
        ytal_layout(head.mode, head.lasers, head.sensors, bins);
    let i32_enum = |names: &[(&str, i32)]| dt_enum(dt_int(4, true), 4, names);
    let f64t = dt_float(8);
    let mut small = vec![Small {
        name: "H_format".into(),
        dtype: i32_enum(&HFormat::NAMES),
        shape: vec![1],
        data: (hformat as i32).to_le_bytes().to_vec(),
    }];
    let pts: [(&str, DVec3, &PointsOut); 2] = [
        ("sensor", head.sensor_origin, &sensors),
        ("laser", head.laser_origin, &lasers),
    ];
    for (prefix, origin, p) in pts {
        small.push(Small {
            name: format!("{prefix}_xyz"),
            dtype: f64t.clone(),
            shape: vec![3],
            data: f64_bytes(&[origin.x, origin.y, origin.z]),
        });
        small.push(Small {
            name: format!("{prefix}_grid_xyz"),
            dtype: f64t.clone(),
            shape: p.shape.clone(),
            data: f64_bytes(&p.xyz),
        });
        small.push(Small {
            name: format!("{prefix}_grid_normals"),
            dtype: f64t.clone(),
            shape: p.shape.clone(),
            data: f64_bytes(&p.normals),
        });
        small.push(Small {
            name: format!("{prefix}_grid_format"),
            dtype: i32_enum(&GridFormat::NAMES),
            shape: vec![1],
            data: (p.format as i32).to_le_bytes().to_vec(),
        });
    }
    for (name, v) in [
        ("delta_t", head.time.bin_width_m),
        ("t_start", head.time.t_start_m),
    ] {
        small.push(Small {
            name: name.into(),
            dtype: f64t.clone(),
            shape: vec![],
            data: v.to_le_bytes().to_vec(),
        });
    }
    small.push(Small {
        name: "t_accounts_first_and_last_bounces".into(),
        dtype: dt_enum(dt_int(1, true), 1, &[("FALSE", 0), ("TRUE", 1)]),
        shape: vec![],
        data: vec![head.time.timing.includes_device_legs() as u8],
    });
    if head.scene_info.is_some() {
        // The element (length, collection address, index) is patched once the heap's
        // address is known.
        small.push(Small {
            name: "scene_info".into(),
            dtype: dt_vlen_utf8(),
            shape: vec![],
            data: vec![0; 16],
        });
    }
    let h_dtype = dt_float(4);
    let h_size = (n * bins * 4) as u64;
    let build = |small: &[Small], addrs: &[u64], data_addrs: &[u64], h_addr: u64| {
        let mut links = vec![("H", addrs[0])];
        let h = match plan {
            None => dataset_header(&h_dtype, &hshape, h_addr, h_size),
            Some((plan, filters)) => {
                chunked_dataset_header(&h_dtype, &hshape, &plan.layout_dims(), filters, UNDEF)
            }
        };
        let mut headers = vec![h];
        for (i, s) in small.iter().enumerate() {
            links.push((s.name.as_str(), addrs[i + 1]));
            headers.push(dataset_header(
                &s.dtype,
                &s.shape,
                data_addrs[i],
                s.data.len() as u64,
            ));
        }
        (root_header(&links), headers)
    };
    // Pass 1 sizes the headers (their length does not depend on the addresses).
    let zeros = vec![0; small.len() + 1];
    let (root, headers) = build(&small, &zeros, &zeros, 0);
    let mut at = SUPERBLOCK_LEN + root.len() as u64;
    let mut addrs = Vec::new();
    for h in &headers {
        addrs.push(at);
        at += h.len() as u64;
    }
    let mut data_addrs = Vec::new();
    for s in &small {
        at = at.div_ceil(8) * 8;
        data_addrs.push(at);
        at += s.data.len() as u64;
    }
    at = at.div_ceil(8) * 8;
    let heap = head.scene_info.map(|info| {
        let addr = at;
        let g = global_heap(info.as_bytes());
        at += g.len() as u64;
        let last = small.len() - 1;
        let mut el = (info.len() as u32).to_le_bytes().to_vec();
        el.extend(addr.to_le_bytes());
        el.extend(1u32.to_le_bytes());
        (g, last, el)
    });
    if let Some((_, last, el)) = &heap {
        small[*last].data = el.clone();
    }
    let h_addr = at.div_ceil(8) * 8;
    let eof = match plan {
        None => h_addr + h_size,
        Some(_) => h_addr,
    };
    let (root, headers) = build(&small, &addrs, &data_addrs, h_addr);

    let mut out = superblock(eof);
    out.extend(root);
    for h in headers {
        out.extend(h);
    }
    for (s, &a) in small.iter().zip(&data_addrs) {
        out.resize(a as usize, 0);
        out.extend(&s.data);
    }
    if let Some((g, _, _)) = heap {
        out.resize(out.len().div_ceil(8) * 8, 0);
        out.extend(g);
    }
    out.resize(h_addr as usize, 0);
    Head {
        bytes: out,
        data_addr: h_addr,
        h_header_addr: addrs[0],
        h_dtype,
        h_shape: hshape,
        eof,
    }
}

/// A y-tal capture being written row block by row block.
pub struct CaptureStream {
    path: PathBuf,
    tmp: tempfile::NamedTempFile,
    n: usize,
    bins: usize,
    next: usize,
    store: Store,
}

enum Store {
    Contiguous { h_addr: u64, eof: u64, buf: Vec<u8> },
    Chunked(Box<ChunkState>),
}

/// The chunk being filled, the end of the file and the B-tree under construction.
struct ChunkState {
    plan: ChunkPlan,
    filters: Vec<Filter>,
    h_header_addr: u64,
    h_dtype: Vec<u8>,
    h_shape: Vec<u64>,
    /// The chunk's bytes (`T × kc` float32, row-major; byte planes when shuffled).
    buf: Vec<u8>,
    zbuf: Vec<u8>,
    kc: usize,
    /// The current chunk: first transient, transient count, offset.
    k0: usize,
    len: usize,
    offset: Vec<u64>,
    /// The end of the file so far.
    at: u64,
    tree: BTreeWriter,
}

impl CaptureStream {
    /// Starts `path` (under a temporary name beside it) with the header of `head`; H is
    /// contiguous.
    pub fn create(path: impl AsRef<Path>, head: &CaptureHead) -> Result<Self, IoError> {
        Self::create_with(path, head, HLayout::Contiguous)
    }

    /// Starts `path` (under a temporary name beside it) with the header of `head` and H
    /// stored as `layout` says.
    pub fn create_with(
        path: impl AsRef<Path>,
        head: &CaptureHead,
        layout: HLayout,
    ) -> Result<Self, IoError> {
        let path = path.as_ref().to_path_buf();
        let n = head.n_transients();
        let bins = head.time.bins;
        if n == 0 || bins == 0 {
            return Err(IoError::unexpected(
                &path,
                "H",
                "at least one transient and one bin",
                format!("{n} transients x {bins} bins"),
            ));
        }
        if let HLayout::Chunked(c) = &layout {
            if c.deflate.is_some_and(|l| l > 9) || c.target_bytes == 0 {
                return Err(IoError::unexpected(
                    &path,
                    "H",
                    "a chunk target above 0 bytes and a deflate level 0-9",
                    format!("{} bytes, level {:?}", c.target_bytes, c.deflate),
                ));
            }
            if 4 * bins > MAX_CHUNK_BYTES {
                return Err(IoError::unexpected(
                    &path,
                    "H",
                    format!("a transient of at most {MAX_CHUNK_BYTES} bytes to chunk"),
                    format!("{bins} bins"),
                ));
            }
        }
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        let io = |e| IoError::io(&path, e);
        let tmp = tempfile::Builder::new()
            .prefix(".nlos-partial-")
            .tempfile_in(dir)
            .map_err(io)?;
        let chunking = match layout {
            HLayout::Contiguous => None,
            HLayout::Chunked(c) => {
                let (_, shape, _, _) = ytal_layout(head.mode, head.lasers, head.sensors, bins);
                Some((ChunkPlan::new(&shape, c.target_bytes), c.filters()))
            }
        };
        let mut h = file_head(head, chunking.as_ref().map(|(p, f)| (p, f.as_slice())));
        // The superblock (signature included) is written by `finish`: until then the
        // file is not HDF5, so a torn one never reads as a capture.
        h.bytes[..SUPERBLOCK_LEN as usize].fill(0);
        {
            use std::io::Write;
            let mut f = tmp.as_file();
            f.write_all(&h.bytes).map_err(io)?;
            // Contiguous: H's samples are written where they belong; the file has its
            // final size now.
            f.set_len(h.eof).map_err(io)?;
        }
        let store = match chunking {
            None => Store::Contiguous {
                h_addr: h.data_addr,
                eof: h.eof,
                buf: Vec::new(),
            },
            Some((plan, filters)) => {
                let kc = plan.transients_per_chunk();
                let (offset, len) = plan.at(0);
                let ndims = plan.shape.len() + 1;
                Store::Chunked(Box::new(ChunkState {
                    buf: vec![0; plan.chunk_bytes()],
                    plan,
                    filters,
                    h_header_addr: h.h_header_addr,
                    h_dtype: h.h_dtype,
                    h_shape: h.h_shape,
                    zbuf: Vec::new(),
                    kc,
                    k0: 0,
                    len,
                    offset,
                    at: h.data_addr,
                    tree: BTreeWriter::new(ndims),
                }))
            }
        };
        Ok(Self {
            path,
            tmp,
            n,
            bins,
            next: 0,
            store,
        })
    }

    /// Transients written so far.
    pub fn written(&self) -> usize {
        self.next
    }

    /// Bytes the writer holds besides the caller's rows, at most: chunked, one chunk and
    /// (deflated) its compressed copy within zlib's bound (64 keys a B-tree level
    /// aside); contiguous, 0 (one bin of the block, 4 bytes a transient, is negligible).
    pub fn held_bytes(&self) -> usize {
        match &self.store {
            Store::Contiguous { .. } => 0,
            Store::Chunked(c) => {
                let b = c.buf.len();
                if c.filters.iter().any(|f| matches!(f, Filter::Deflate(_))) {
                    2 * b + b / 1000 + 64
                } else {
                    b
                }
            }
        }
    }

    /// Writes transients `start..start + rows.len() / bins` (transient-major, as in
    /// [`nlos_core::Capture::data`]); blocks must come in order, without gaps.
    pub fn write_rows(&mut self, start: usize, rows: &[f32]) -> Result<(), IoError> {
        let bins = self.bins;
        let len = rows.len() / bins;
        if start != self.next || !rows.len().is_multiple_of(bins) || start + len > self.n {
            return Err(IoError::unexpected(
                &self.path,
                "H",
                format!(
                    "rows from transient {} in whole transients of {bins} bins, {} in all",
                    self.next, self.n
                ),
                format!("{} samples from transient {start}", rows.len()),
            ));
        }
        let io = |e| IoError::io(&self.path, e);
        match &mut self.store {
            Store::Contiguous { h_addr, buf, .. } => {
                buf.resize(len * 4, 0);
                for t in 0..bins {
                    for (k, b) in buf.chunks_exact_mut(4).enumerate() {
                        b.copy_from_slice(&rows[k * bins + t].to_le_bytes());
                    }
                    let off = *h_addr + ((t * self.n + start) * 4) as u64;
                    write_at(self.tmp.as_file(), buf, off).map_err(io)?;
                }
            }
            Store::Chunked(c) => {
                for (i, tr) in rows.chunks_exact(bins).enumerate() {
                    c.put(start + i, tr);
                    if start + i + 1 == c.k0 + c.len {
                        c.emit(self.tmp.as_file(), self.n).map_err(io)?;
                    }
                }
            }
        }
        self.next += len;
        Ok(())
    }

    /// Syncs the file and moves it to its final name; every transient must be written.
    pub fn finish(mut self) -> Result<PathBuf, IoError> {
        if self.next != self.n {
            return Err(IoError::unexpected(
                &self.path,
                "H",
                format!("{} transients", self.n),
                format!("{} written", self.next),
            ));
        }
        let io = |e| IoError::io(&self.path, e);
        match &mut self.store {
            Store::Contiguous { eof, .. } => {
                write_at(self.tmp.as_file(), &superblock(*eof), 0).map_err(io)?;
            }
            Store::Chunked(c) => c.close(self.tmp.as_file()).map_err(io)?,
        }
        self.tmp.as_file().sync_all().map_err(io)?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(self.tmp.path(), std::fs::Permissions::from_mode(0o644))
                .map_err(io)?;
        }
        self.tmp
            .persist(&self.path)
            .map_err(|e| IoError::io(&self.path, e.error))?;
        Ok(self.path)
    }
}

impl ChunkState {
    /// Places transient `k` (all its bins) in the current chunk.
    fn put(&mut self, k: usize, tr: &[f32]) {
        let local = k - self.k0;
        let kc = self.kc;
        if self.filters.first() == Some(&Filter::Shuffle) {
            // Byte plane b holds byte b of every element (H5Z shuffle).
            let plane = tr.len() * kc;
            for (t, v) in tr.iter().enumerate() {
                let e = t * kc + local;
                for (b, byte) in v.to_le_bytes().into_iter().enumerate() {
                    self.buf[b * plane + e] = byte;
                }
            }
        } else {
            for (t, v) in tr.iter().enumerate() {
                let e = 4 * (t * kc + local);
                self.buf[e..e + 4].copy_from_slice(&v.to_le_bytes());
            }
        }
    }

    /// Writes the complete current chunk at the end of the file, indexes it and starts
    /// the next one.
    fn emit(&mut self, f: &std::fs::File, n: usize) -> std::io::Result<()> {
        let deflate = self.filters.iter().find_map(|f| match f {
            Filter::Deflate(l) => Some(*l),
            Filter::Shuffle => None,
        });
        let data: &[u8] = match deflate {
            Some(level) => {
                use std::io::Write;
                self.zbuf.clear();
                let mut z = flate2::write::ZlibEncoder::new(
                    std::mem::take(&mut self.zbuf),
                    flate2::Compression::new(level as u32),
                );
                z.write_all(&self.buf)?;
                self.zbuf = z.finish()?;
                &self.zbuf
            }
            None => &self.buf,
        };
        let nbytes = u32::try_from(data.len()).map_err(|_| {
            std::io::Error::other(format!("a chunk of {} bytes (at most 4 GiB)", data.len()))
        })?;
        let addr = self.at;
        write_at(f, data, addr)?;
        self.at += data.len() as u64;
        let key = Key {
            nbytes,
            offset: std::mem::take(&mut self.offset),
        };
        self.tree.push(0, key, addr, f, &mut self.at)?;
        self.k0 += self.len;
        if self.k0 < n {
            let (offset, len) = self.plan.at(self.k0);
            (self.offset, self.len) = (offset, len);
            if len < self.kc {
                // An edge chunk: the slots past its transients are padding (zeros).
                self.buf.fill(0);
            }
        }
        Ok(())
    }

    /// Writes the rest of the B-tree, then H's header with the root's address and the
    /// superblock with the file's end.
    fn close(&mut self, f: &std::fs::File) -> std::io::Result<()> {
        let end = Key {
            nbytes: 0,
            offset: self.plan.end_key(),
        };
        let root = self.tree.finish(&end, f, &mut self.at)?;
        let h = chunked_dataset_header(
            &self.h_dtype,
            &self.h_shape,
            &self.plan.layout_dims(),
            &self.filters,
            root,
        );
        write_at(f, &h, self.h_header_addr)?;
        write_at(f, &superblock(self.at), 0)?;
        f.set_len(self.at)
    }
}

#[cfg(unix)]
fn write_at(f: &std::fs::File, buf: &[u8], off: u64) -> std::io::Result<()> {
    std::os::unix::fs::FileExt::write_all_at(f, buf, off)
}

#[cfg(not(unix))]
fn write_at(mut f: &std::fs::File, buf: &[u8], off: u64) -> std::io::Result<()> {
    use std::io::{Seek, SeekFrom, Write};
    f.seek(SeekFrom::Start(off))?;
    f.write_all(buf)
}

/// Writes a whole capture through [`CaptureStream`] (the streaming writer's reference
/// use, and what tests compare with [`crate::hdf5::write_capture`]).
pub fn write_capture_streamed(
    path: impl AsRef<Path>,
    cap: &nlos_core::Capture,
    rows_per_block: usize,
) -> Result<PathBuf, IoError> {
    write_capture_streamed_with(path, cap, rows_per_block, HLayout::Contiguous)
}

/// [`write_capture_streamed`] with H stored as `layout` says.
pub fn write_capture_streamed_with(
    path: impl AsRef<Path>,
    cap: &nlos_core::Capture,
    rows_per_block: usize,
    layout: HLayout,
) -> Result<PathBuf, IoError> {
    let mut w = CaptureStream::create_with(path, &CaptureHead::of(cap), layout)?;
    let step = rows_per_block.max(1) * cap.time.bins;
    for (i, rows) in cap.data.chunks(step).enumerate() {
        w.write_rows(i * rows_per_block.max(1), rows)?;
    }
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::{lookup3, ChunkPlan};

    #[test]
    fn chunks_tile_the_transients_in_order_and_hold_each_where_hdf5_puts_it() {
        // For every shape and chunk target: the chunks from k = 0 follow each other
        // without gap; transient k of a chunk at `off` sits at the trailing index
        // (row-major over H's shape) inside the box [off, off + chunk), at the box's
        // row-major position k - k0 (where the writer puts it).
        let shapes: [&[u64]; 6] = [
            &[7, 5],
            &[3, 4, 3],
            &[2, 3, 5],
            &[2, 2, 3, 3, 2],
            &[1, 3, 1, 4, 5],
            &[5, 1, 1],
        ];
        for shape in shapes {
            let n: u64 = shape[1..].iter().product();
            for per in 1..=n + 1 {
                let plan = ChunkPlan::new(shape, (per * 4 * shape[0]) as usize);
                let cap = plan.transients_per_chunk();
                assert!(cap as u64 <= per.max(1), "{shape:?} {per}: {cap}");
                let mut k0 = 0;
                let mut chunks = 0;
                while k0 < n as usize {
                    let (off, len) = plan.at(k0);
                    assert!(len >= 1 && len <= cap, "{shape:?} {per}");
                    assert_eq!(off.len(), shape.len() + 1);
                    assert_eq!((off[0], off[shape.len()]), (0, 0));
                    for k in k0..k0 + len {
                        // k's index along H's trailing axes
                        let mut idx = vec![0u64; shape.len()];
                        let mut r = k as u64;
                        for a in (1..shape.len()).rev() {
                            idx[a] = r % shape[a];
                            r /= shape[a];
                        }
                        let mut local = 0u64;
                        for a in 1..shape.len() {
                            assert!(
                                idx[a] >= off[a] && idx[a] < off[a] + plan.chunk[a],
                                "{shape:?} {per}: k {k} outside its chunk"
                            );
                            local = local * plan.chunk[a] + (idx[a] - off[a]);
                        }
                        assert_eq!(local as usize, k - k0, "{shape:?} {per} k {k}");
                    }
                    // Chunk offsets are multiples of the chunk shape (HDF5's grid).
                    for (o, c) in off.iter().zip(&plan.chunk) {
                        assert_eq!(o % c, 0);
                    }
                    k0 += len;
                    chunks += 1;
                }
                let grid: u64 = shape
                    .iter()
                    .zip(&plan.chunk)
                    .map(|(d, c)| d.div_ceil(*c))
                    .product();
                assert_eq!(
                    chunks, grid,
                    "{shape:?} {per}: every chunk of the grid once"
                );
            }
        }
    }

    #[test]
    fn lookup3_matches_the_reference_vectors() {
        // From lookup3.c's driver5(): hashlittle("", 0) and the "Four score" strings.
        assert_eq!(lookup3(b"", 0), 0xdead_beef);
        assert_eq!(lookup3(b"", 0xdead_beef), 0xbd5b_7dde);
        assert_eq!(lookup3(b"Four score and seven years ago", 0), 0x1777_0551);
        assert_eq!(lookup3(b"Four score and seven years ago", 1), 0xcd62_8161);
    }
}
