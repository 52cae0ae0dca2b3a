//! Generic captures: the files a lab hands over when its set-up is not one nlos knows.
//!
//! * **Histograms**: a 2-D numeric array, one histogram per spot, as N × T (spots ×
//!   bins) or T × N, in a `.npy` (NumPy, any integer or float dtype, C or Fortran
//!   order), a `.csv`/`.txt` (one row per line, commas, tabs or spaces; `#` comments;
//!   an optional header line), a `.mat` (v5 or v7.3) or an HDF5 file (`.h5`, `.hdf5`).
//!   A file with several 2-D variables needs `var` to pick one.
//! * **Geometry**, read by the same [`read_matrix`]: spot positions (N × 3 or 3 × N,
//!   metres) or galvo voltages (N × 2 or 2 × N, volts).
//! * The bin width and the time of bin 0 are not in such files: they are stated
//!   ([`GenericTime`]).
//!
//! [`generic_capture`] turns them into a [`Capture`] (confocal: spot k is both laser
//! and detector point of transient k), which round-trips through y-tal HDF5
//! ([`crate::hdf5::write_capture`]). The layout is documented in docs/io.md.

use crate::error::IoError;
use crate::mat::read_mat;
use glam::DVec3;
use nlos_core::{Capture, CaptureMode, PathTiming, ScanPoints, TimeAxis, M_PER_PS};
use std::path::Path;

/// Largest array the generic readers allocate (f64 values).
const MAX_GENERIC_BYTES: u128 = 4 << 30;

/// A 2-D array read from a file, row-major: `rows × cols`.
#[derive(Debug, Clone, PartialEq)]
pub struct Matrix {
    /// Where it came from: "file" or "file:variable".
    pub source: String,
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f64>,
}

impl Matrix {
    pub fn at(&self, r: usize, c: usize) -> f64 {
        self.data[r * self.cols + c]
    }
    pub fn transposed(&self) -> Matrix {
        let mut data = Vec::with_capacity(self.data.len());
        for c in 0..self.cols {
            for r in 0..self.rows {
                data.push(self.at(r, c));
            }
        }
        Matrix {
            source: self.source.clone(),
            rows: self.cols,
            cols: self.rows,
            data,
        }
    }
}

/// Which axis of the histogram array is the spot axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// Decided from the number of spots the geometry has (refused when both axes match).
    Auto,
    /// N × T: one row per spot.
    SpotsByBins,
    /// T × N: one column per spot.
    BinsBySpots,
}

/// The time axis the files do not carry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GenericTime {
    pub bin_width_ps: f64,
    /// Time of the left edge of bin 0, ps, on the optical-path axis (path = c·t).
    pub t_start_ps: f64,
    pub timing: PathTiming,
}

fn unexpected(
    path: &Path,
    name: &str,
    expected: impl Into<String>,
    found: impl Into<String>,
) -> IoError {
    IoError::Unexpected {
        path: path.to_path_buf(),
        name: name.to_string(),
        expected: expected.into(),
        found: found.into(),
    }
}

fn malformed(path: &Path, format: &'static str, detail: impl Into<String>) -> IoError {
    IoError::Malformed {
        path: path.to_path_buf(),
        format,
        detail: detail.into(),
    }
}

fn check_size(path: &Path, name: &str, n: u128) -> Result<(), IoError> {
    let bytes = n.saturating_mul(8);
    if bytes > MAX_GENERIC_BYTES {
        return Err(IoError::TooLarge {
            path: path.to_path_buf(),
            name: name.to_string(),
            bytes,
            limit: MAX_GENERIC_BYTES,
        });
    }
    Ok(())
}

/// Reads a 2-D numeric array from `.npy`, `.csv`/`.txt`, `.mat` or HDF5 (decided by
/// content, then extension), choosing the variable `var` when the file holds several.
/// Arrays with more dimensions are accepted when all but two are 1.
pub fn read_matrix(path: impl AsRef<Path>, var: Option<&str>) -> Result<Matrix, IoError> {
    let path = path.as_ref();
    let meta = std::fs::metadata(path).map_err(|e| IoError::io(path, e))?;
    if !meta.is_file() {
        return Err(malformed(path, "array", "not a regular file"));
    }
    let mut head = [0u8; 8];
    {
        use std::io::Read;
        let mut f = std::fs::File::open(path).map_err(|e| IoError::io(path, e))?;
        let mut got = 0;
        while got < head.len() {
            match f.read(&mut head[got..]) {
                Ok(0) => break,
                Ok(k) => got += k,
                Err(e) => return Err(IoError::io(path, e)),
            }
        }
    }
    if head.starts_with(b"\x93NUMPY") {
        if let Some(v) = var {
            return Err(unexpected(
                path,
                v,
                "no --var for a .npy file (it holds one array)",
                "a variable name",
            ));
        }
        return read_npy(path);
    }
    if head.starts_with(b"MATLAB") {
        return read_mat_matrix(path, var);
    }
    if &head == b"\x89HDF\r\n\x1a\n" {
        return read_h5_matrix(path, var);
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("csv" | "txt" | "tsv" | "dat") => {
            if let Some(v) = var {
                return Err(unexpected(
                    path,
                    v,
                    "no --var for a text file (it holds one array)",
                    "a variable name",
                ));
            }
            read_text(path)
        }
        _ => Err(IoError::UnknownFormat {
            path: path.to_path_buf(),
            detail: "expected a .npy, .csv/.txt, .mat or HDF5 file holding a 2-D array".into(),
        }),
    }
}

/// Squeezes singleton axes away; `dims` in the file's own order.
fn two_d(path: &Path, name: &str, dims: &[usize]) -> Result<(usize, usize), IoError> {
    let big: Vec<usize> = dims.iter().copied().filter(|&d| d != 1).collect();
    match big[..] {
        [a, b] => Ok((a, b)),
        [a] => Ok(if dims.first() == Some(&1) {
            (1, a)
        } else {
            (a, 1)
        }),
        _ => Err(unexpected(
            path,
            name,
            "a 2-D array",
            format!("shape {dims:?}"),
        )),
    }
}

fn read_mat_matrix(path: &Path, var: Option<&str>) -> Result<Matrix, IoError> {
    let m = read_mat(path)?;
    let names: Vec<String> = m.names().map(str::to_string).collect();
    let name = match var {
        Some(v) => v.to_string(),
        None => {
            let two: Vec<&String> = names
                .iter()
                .filter(|n| {
                    m.get(n)
                        .is_ok_and(|a| a.dims.iter().filter(|&&d| d > 1).count() == 2)
                })
                .collect();
            match two[..] {
                [one] => one.clone(),
                _ => {
                    return Err(IoError::Missing {
                        path: path.to_path_buf(),
                        name: "--var".into(),
                        note: format!(
                            ": {} 2-D variables, name one with --var (the file holds: {})",
                            two.len(),
                            names.join(", ")
                        ),
                    })
                }
            }
        }
    };
    let a = m.get(&name)?;
    let (rows, cols) = two_d(path, &name, &a.dims)?;
    // MATLAB is column-major: element (r, c) at r + c·rows.
    let mut data = Vec::with_capacity(rows * cols);
    for r in 0..rows {
        for c in 0..cols {
            data.push(a.data[r + c * rows]);
        }
    }
    Ok(Matrix {
        source: format!("{}:{name}", path.display()),
        rows,
        cols,
        data,
    })
}

fn h5err(path: &Path, name: &str, e: impl std::fmt::Display) -> IoError {
    IoError::Hdf5 {
        path: path.to_path_buf(),
        name: name.to_string(),
        detail: e.to_string(),
    }
}

fn read_h5_matrix(path: &Path, var: Option<&str>) -> Result<Matrix, IoError> {
    let file = hdf5_pure::File::open(path).map_err(|e| h5err(path, "/", e))?;
    let names = file.root().datasets().map_err(|e| h5err(path, "/", e))?;
    let name = match var {
        Some(v) => {
            if !names.iter().any(|n| n == v) {
                return Err(IoError::Missing {
                    path: path.to_path_buf(),
                    name: v.to_string(),
                    note: format!(" (datasets: {})", names.join(", ")),
                });
            }
            v.to_string()
        }
        None => {
            let mut two = Vec::new();
            for n in &names {
                let ds = file.dataset(n).map_err(|e| h5err(path, n, e))?;
                let s = ds.shape().map_err(|e| h5err(path, n, e))?;
                if s.iter().filter(|&&d| d > 1).count() == 2 {
                    two.push(n.clone());
                }
            }
            match &two[..] {
                [one] => one.clone(),
                _ => {
                    return Err(IoError::Missing {
                        path: path.to_path_buf(),
                        name: "--var".into(),
                        note: format!(
                            ": {} 2-D datasets, name one with --var (datasets: {})",
                            two.len(),
                            names.join(", ")
                        ),
                    })
                }
            }
        }
    };
    let ds = file.dataset(&name).map_err(|e| h5err(path, &name, e))?;
    let shape: Vec<usize> = ds
        .shape()
        .map_err(|e| h5err(path, &name, e))?
        .into_iter()
        .map(|d| d as usize)
        .collect();
    let (rows, cols) = two_d(path, &name, &shape)?;
    check_size(path, &name, rows as u128 * cols as u128)?;
    let data = ds.read_f64().map_err(|e| h5err(path, &name, e))?;
    if data.len() != rows * cols {
        return Err(unexpected(
            path,
            &name,
            format!("{} values", rows * cols),
            format!("{}", data.len()),
        ));
    }
    // HDF5 is row-major (C order), as h5py writes NumPy arrays.
    Ok(Matrix {
        source: format!("{}:{name}", path.display()),
        rows,
        cols,
        data,
    })
}

fn read_text(path: &Path) -> Result<Matrix, IoError> {
    check_size(
        path,
        "text",
        std::fs::metadata(path).map_or(0, |m| m.len() as u128) / 2,
    )?;
    let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
    let mut rows = 0usize;
    let mut cols = 0usize;
    let mut data = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let fields: Vec<&str> = line
            .split([',', ';', '\t', ' '])
            .filter(|f| !f.is_empty())
            .collect();
        let parsed: Vec<Option<f64>> = fields.iter().map(|f| f.parse::<f64>().ok()).collect();
        if rows == 0 && parsed.iter().all(Option::is_none) {
            continue; // header
        }
        if let Some(k) = parsed.iter().position(Option::is_none) {
            return Err(malformed(
                path,
                "CSV",
                format!(
                    "line {}: field {} `{}` is not a number",
                    i + 1,
                    k + 1,
                    fields[k]
                ),
            ));
        }
        if rows > 0 && fields.len() != cols {
            return Err(malformed(
                path,
                "CSV",
                format!(
                    "line {}: {} fields, expected {cols} as on the first row",
                    i + 1,
                    fields.len()
                ),
            ));
        }
        cols = fields.len();
        data.extend(parsed.into_iter().flatten());
        rows += 1;
    }
    if rows == 0 {
        return Err(malformed(path, "CSV", "no numeric rows"));
    }
    Ok(Matrix {
        source: path.display().to_string(),
        rows,
        cols,
        data,
    })
}

/// NumPy `.npy` v1–v3: little- or big-endian integers and floats, C or Fortran order.
fn read_npy(path: &Path) -> Result<Matrix, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    let bad = |d: String| malformed(path, "npy", d);
    if bytes.len() < 10 {
        return Err(bad("shorter than its header".into()));
    }
    let major = bytes[6];
    let (hlen, off): (usize, usize) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        _ => return Err(bad(format!("unsupported version {major}"))),
    };
    let header = bytes
        .get(off..off.saturating_add(hlen))
        .ok_or_else(|| bad("header runs past the end".into()))?;
    let header = String::from_utf8_lossy(header);
    let field = |key: &str| -> Option<String> {
        let k = header.find(&format!("'{key}'"))?;
        let rest = &header[k + key.len() + 2..];
        let rest = rest.trim_start().strip_prefix(':')?.trim_start();
        if let Some(r) = rest.strip_prefix('\'') {
            r.find('\'').map(|e| r[..e].to_string())
        } else if let Some(r) = rest.strip_prefix('(') {
            r.find(')').map(|e| r[..e].to_string())
        } else {
            let e = rest.find([',', '}']).unwrap_or(rest.len());
            Some(rest[..e].trim().to_string())
        }
    };
    let descr = field("descr").ok_or_else(|| bad("no 'descr' in the header".into()))?;
    let fortran = field("fortran_order").is_some_and(|v| v == "True");
    let shape_s = field("shape").ok_or_else(|| bad("no 'shape' in the header".into()))?;
    let mut shape = Vec::new();
    for s in shape_s.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        shape.push(
            s.trim_end_matches('L')
                .parse::<usize>()
                .map_err(|_| bad(format!("shape `{shape_s}`")))?,
        );
    }
    let (rows, cols) = two_d(path, "array", &shape)?;
    let n = rows as u128 * cols as u128;
    check_size(path, "array", n)?;
    let n = rows * cols;
    let little = !descr.starts_with('>');
    let kind = descr.trim_start_matches(['<', '>', '|', '=']);
    let size: usize = kind
        .get(1..)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| bad(format!("dtype `{descr}`")))?;
    let body = &bytes[off + hlen..];
    if body.len() < n * size {
        return Err(bad(format!(
            "{} data bytes for shape {shape:?} of `{descr}` ({} needed)",
            body.len(),
            n * size
        )));
    }
    let mut vals = Vec::with_capacity(n);
    for i in 0..n {
        let mut b = [0u8; 8];
        b[..size.min(8)].copy_from_slice(&body[i * size..i * size + size.min(8)]);
        if !little {
            b[..size].reverse();
        }
        let v = match (kind.as_bytes().first(), size) {
            (Some(b'f'), 8) => f64::from_le_bytes(b),
            (Some(b'f'), 4) => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            (Some(b'u'), 1 | 2 | 4 | 8) => u64::from_le_bytes(b) as f64,
            (Some(b'i'), 1) => b[0] as i8 as f64,
            (Some(b'i'), 2) => i16::from_le_bytes([b[0], b[1]]) as f64,
            (Some(b'i'), 4) => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            (Some(b'i'), 8) => i64::from_le_bytes(b) as f64,
            (Some(b'b'), 1) => b[0] as f64,
            _ => {
                return Err(bad(format!(
                    "dtype `{descr}` is not an integer or float type nlos reads"
                )))
            }
        };
        vals.push(v);
    }
    let m = Matrix {
        source: path.display().to_string(),
        rows,
        cols,
        data: vals,
    };
    Ok(if fortran {
        // Column-major storage: read as cols × rows, then transpose.
        Matrix {
            rows: cols,
            cols: rows,
            ..m
        }
        .transposed()
    } else {
        m
    })
}

/// Writes a 2-D f64 array as `.npy` v1 (C order), e.g. to hand a capture to NumPy.
pub fn write_npy(path: impl AsRef<Path>, m: &Matrix) -> Result<(), IoError> {
    let path = path.as_ref();
    let mut header = format!(
        "{{'descr': '<f8', 'fortran_order': False, 'shape': ({}, {}), }}",
        m.rows, m.cols
    );
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    crate::write_atomic(path, |w| {
        use std::io::Write;
        w.write_all(b"\x93NUMPY\x01\x00")?;
        w.write_all(&(header.len() as u16).to_le_bytes())?;
        w.write_all(header.as_bytes())?;
        for v in &m.data {
            w.write_all(&v.to_le_bytes())?;
        }
        Ok(())
    })
}

/// A geometry array as `n` rows of `width` values (N × width or width × N, the axis of
/// length `width` found by shape; an N × N array with N = width is taken as N × width).
pub fn read_rows(
    path: impl AsRef<Path>,
    var: Option<&str>,
    width: usize,
    what: &str,
) -> Result<Vec<Vec<f64>>, IoError> {
    let path = path.as_ref();
    let m = read_matrix(path, var)?;
    let m = if m.cols == width {
        m
    } else if m.rows == width {
        m.transposed()
    } else {
        return Err(unexpected(
            path,
            var.unwrap_or(what),
            format!("{what}: an N × {width} or {width} × N array"),
            format!("{} × {}", m.rows, m.cols),
        ));
    };
    if let Some(i) = m.data.iter().position(|v| !v.is_finite()) {
        return Err(unexpected(
            path,
            var.unwrap_or(what),
            format!("{what}: finite values"),
            format!("{} in row {}", m.data[i], i / width),
        ));
    }
    Ok(m.data.chunks_exact(width).map(<[f64]>::to_vec).collect())
}

/// Spot positions (metres, N × 3 or 3 × N).
pub fn read_spots(path: impl AsRef<Path>, var: Option<&str>) -> Result<Vec<DVec3>, IoError> {
    Ok(read_rows(path, var, 3, "spot positions (m)")?
        .into_iter()
        .map(|r| DVec3::new(r[0], r[1], r[2]))
        .collect())
}

/// Galvo voltages (V, N × 2 or 2 × N).
pub fn read_voltages(path: impl AsRef<Path>, var: Option<&str>) -> Result<Vec<[f64; 2]>, IoError> {
    Ok(read_rows(path, var, 2, "galvo voltages (V)")?
        .into_iter()
        .map(|r| [r[0], r[1]])
        .collect())
}

/// The histograms as spots × bins, given the number of spots the geometry has.
pub fn histograms(
    path: impl AsRef<Path>,
    var: Option<&str>,
    layout: Layout,
    spots: usize,
) -> Result<Matrix, IoError> {
    let path = path.as_ref();
    let m = read_matrix(path, var)?;
    let name = var.unwrap_or("histograms");
    let m = match layout {
        Layout::SpotsByBins => m,
        Layout::BinsBySpots => m.transposed(),
        Layout::Auto => match (m.rows == spots, m.cols == spots) {
            (true, false) => m,
            (false, true) => m.transposed(),
            (true, true) => return Err(unexpected(
                path,
                name,
                "--layout spots-by-bins or bins-by-spots: both axes have the geometry's spot count",
                format!("{} × {}", m.rows, m.cols),
            )),
            (false, false) => {
                return Err(unexpected(
                    path,
                    name,
                    format!("an axis of {spots} spots (the geometry's count)"),
                    format!("{} × {}", m.rows, m.cols),
                ))
            }
        },
    };
    if m.rows != spots {
        return Err(unexpected(
            path,
            name,
            format!("{spots} histograms (the geometry's spot count)"),
            format!("{} × {} (spots × bins)", m.rows, m.cols),
        ));
    }
    if let Some(i) = m.data.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
        return Err(unexpected(
            path,
            name,
            "photon counts (finite, ≥ 0)",
            format!("{} at spot {} bin {}", m.data[i], i / m.cols, i % m.cols),
        ));
    }
    Ok(m)
}

/// A confocal capture from spots × bins histograms: transient k is spot k, seen from
/// `laser_origin` and `detector_origin`.
pub fn generic_capture(
    hist: &Matrix,
    spots: &[DVec3],
    laser_origin: DVec3,
    detector_origin: DVec3,
    time: GenericTime,
) -> Result<Capture, IoError> {
    let path = Path::new(&hist.source);
    if !(time.bin_width_ps.is_finite() && time.bin_width_ps > 0.0 && time.t_start_ps.is_finite()) {
        return Err(unexpected(
            path,
            "bin width / t_start",
            "a positive bin width and a finite start (ps)",
            format!("{} ps, {} ps", time.bin_width_ps, time.t_start_ps),
        ));
    }
    let normals: Vec<DVec3> = spots
        .iter()
        .map(|p| (laser_origin - *p).normalize_or(DVec3::Z))
        .collect();
    let scan =
        ScanPoints::new(spots.to_vec(), normals, None).map_err(|source| IoError::Capture {
            path: path.to_path_buf(),
            source,
        })?;
    let axis = TimeAxis::new(
        hist.cols,
        time.bin_width_ps * M_PER_PS,
        time.t_start_ps * M_PER_PS,
        time.timing,
    )
    .map_err(|source| IoError::Capture {
        path: path.to_path_buf(),
        source,
    })?;
    let mut cap = Capture::zeros(
        CaptureMode::Confocal,
        laser_origin,
        detector_origin,
        scan.clone(),
        scan,
        axis,
    )
    .map_err(|source| IoError::Capture {
        path: path.to_path_buf(),
        source,
    })?;
    for k in 0..hist.rows {
        let row = &hist.data[k * hist.cols..(k + 1) * hist.cols];
        cap.transient_mut(k)
            .iter_mut()
            .zip(row)
            .for_each(|(o, &v)| *o = v as f32);
    }
    Ok(cap)
}
