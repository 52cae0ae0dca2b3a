//! A streaming writer of y-tal captures ([`crate::hdf5`]'s layout) whose memory does not
//! grow with the capture: the file's metadata and small datasets are written up front, H
//! is a contiguous dataset of known size and address, and its samples are written block
//! by block as the rows arrive ([`CaptureStream::write_rows`]).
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
//!   has Dataspace (v2), Datatype, Fill Value (v3) and Data Layout (v3, contiguous)
//!   messages;
//! - datatypes as h5py gives y-tal's files: little-endian IEEE float32/float64, enums
//!   over int32 (`H_format`, `*_grid_format`), numpy bool (an enum over int8,
//!   `FALSE`/`TRUE`), a variable-length UTF-8 string (`scene_info`) whose bytes live in
//!   a global heap collection (`GCOL`).
//!
//! The data of H comes last in the file, so the file's size is known before the first
//! sample: a row block `[k0, k0 + B)` of transient-major samples becomes `T` writes of
//! `B` float32 at `H[t, k0..k0 + B]`. The writer holds one block's bytes and no more.
//! Like [`crate::hdf5::write_capture`], the file is written under a temporary name in
//! the destination folder and renamed into place by [`CaptureStream::finish`]; dropped
//! unfinished, it leaves nothing.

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

/// The bytes before H's samples, and H's address.
fn file_head(head: &CaptureHead) -> (Vec<u8>, u64, u64) {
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
        let mut headers = vec![dataset_header(&h_dtype, &hshape, h_addr, h_size)];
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
    let eof = h_addr + h_size;
    let (root, headers) = build(&small, &addrs, &data_addrs, h_addr);

    let mut out = b"\x89HDF\r\n\x1a\n".to_vec();
    out.extend([2, 8, 8, 0]);
    out.extend(0u64.to_le_bytes());
    out.extend(UNDEF.to_le_bytes());
    out.extend(eof.to_le_bytes());
    out.extend(SUPERBLOCK_LEN.to_le_bytes());
    let sum = lookup3(&out, 0);
    out.extend(sum.to_le_bytes());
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
    (out, h_addr, eof)
}

/// A y-tal capture being written row block by row block.
pub struct CaptureStream {
    path: PathBuf,
    tmp: tempfile::NamedTempFile,
    h_addr: u64,
    n: usize,
    bins: usize,
    next: usize,
    buf: Vec<u8>,
}

impl CaptureStream {
    /// Starts `path` (under a temporary name beside it) with the header of `head`.
    pub fn create(path: impl AsRef<Path>, head: &CaptureHead) -> Result<Self, IoError> {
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
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        let io = |e| IoError::io(&path, e);
        let tmp = tempfile::Builder::new()
            .prefix(".nlos-partial-")
            .tempfile_in(dir)
            .map_err(io)?;
        let (bytes, h_addr, eof) = file_head(head);
        {
            use std::io::Write;
            let mut f = tmp.as_file();
            f.write_all(&bytes).map_err(io)?;
            // H's samples are written where they belong; the file has its final size now.
            f.set_len(eof).map_err(io)?;
        }
        Ok(Self {
            path,
            tmp,
            h_addr,
            n,
            bins,
            next: 0,
            buf: Vec::new(),
        })
    }

    /// Transients written so far.
    pub fn written(&self) -> usize {
        self.next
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
        self.buf.resize(len * 4, 0);
        for t in 0..bins {
            for (k, b) in self.buf.chunks_exact_mut(4).enumerate() {
                b.copy_from_slice(&rows[k * bins + t].to_le_bytes());
            }
            let off = self.h_addr + ((t * self.n + start) * 4) as u64;
            write_at(self.tmp.as_file(), &self.buf, off).map_err(|e| IoError::io(&self.path, e))?;
        }
        self.next += len;
        Ok(())
    }

    /// Syncs the file and moves it to its final name; every transient must be written.
    pub fn finish(self) -> Result<PathBuf, IoError> {
        if self.next != self.n {
            return Err(IoError::unexpected(
                &self.path,
                "H",
                format!("{} transients", self.n),
                format!("{} written", self.next),
            ));
        }
        let io = |e| IoError::io(&self.path, e);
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
    let mut w = CaptureStream::create(path, &CaptureHead::of(cap))?;
    let step = rows_per_block.max(1) * cap.time.bins;
    for (i, rows) in cap.data.chunks(step).enumerate() {
        w.write_rows(i * rows_per_block.max(1), rows)?;
    }
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::lookup3;

    #[test]
    fn lookup3_matches_the_reference_vectors() {
        // From lookup3.c's driver5(): hashlittle("", 0) and the "Four score" strings.
        assert_eq!(lookup3(b"", 0), 0xdead_beef);
        assert_eq!(lookup3(b"", 0xdead_beef), 0xbd5b_7dde);
        assert_eq!(lookup3(b"Four score and seven years ago", 0), 0x1777_0551);
        assert_eq!(lookup3(b"Four score and seven years ago", 1), 0xcd62_8161);
    }
}
