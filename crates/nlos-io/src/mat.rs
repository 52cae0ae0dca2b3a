//! MATLAB `.mat` files: version 5 (including zlib-compressed variables) and version 7.3
//! (HDF5 behind a 512-byte userblock).
//!
//! Only numeric arrays (double, single, the integer classes, logical) are read, as `f64`
//! in MATLAB's own column-major order with MATLAB's dimensions. Variables of other
//! classes (char, struct, cell, sparse, objects) are listed as skipped, so that asking
//! for one gives an error that says what it is rather than "not found".
//!
//! Why not the `matfile` crate: 0.5 prints to stderr (`eprintln!`) on a damaged
//! compressed element, has an `unwrap` on the array class and an `i32` product of the
//! dimensions that can overflow, and refuses the whole file when one variable is not
//! numeric. This reader is small, checks every size against the bytes actually present
//! before allocating, and never panics on a malformed file.

use crate::IoError;
use std::io::Read;
use std::path::{Path, PathBuf};

/// Largest total of decoded variable bytes one file may produce (a guard against absurd
/// size fields and zip bombs, not a limit any real recording approaches).
pub const MAX_MAT_BYTES: u64 = 8 << 30;

/// The MATLAB class a numeric variable had in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MatClass {
    Double,
    Single,
    Int8,
    UInt8,
    Int16,
    UInt16,
    Int32,
    UInt32,
    Int64,
    UInt64,
    Logical,
}

/// Which container the file was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MatVersion {
    /// Level-5 MAT-file (MATLAB 5 to 7.2 `save`).
    V5,
    /// MATLAB 7.3: HDF5 with a userblock.
    V73,
}

/// One numeric variable: MATLAB dimensions and column-major values.
#[derive(Debug, Clone, PartialEq)]
pub struct MatArray {
    /// Dimensions in MATLAB order (at least two, as MATLAB stores them).
    pub dims: Vec<usize>,
    /// Values in column-major order (the first index varies fastest).
    pub data: Vec<f64>,
    /// Imaginary part of a complex variable.
    pub imag: Option<Vec<f64>>,
    pub class: MatClass,
}

impl MatArray {
    pub fn numel(&self) -> usize {
        self.data.len()
    }

    /// Column-major linear index of 0-based MATLAB-order subscripts. Missing trailing
    /// subscripts count as 0 and extra ones must be 0, as in MATLAB.
    pub fn linear_index(&self, idx: &[usize]) -> Option<usize> {
        let mut lin = 0usize;
        let mut stride = 1usize;
        for (d, &n) in self.dims.iter().enumerate() {
            let i = idx.get(d).copied().unwrap_or(0);
            if i >= n {
                return None;
            }
            lin += i * stride;
            stride *= n;
        }
        if idx.iter().skip(self.dims.len()).any(|&i| i != 0) {
            return None;
        }
        Some(lin)
    }

    /// Value at 0-based MATLAB-order subscripts: `a.at(&[i, j, k])` is MATLAB's
    /// `a(i+1, j+1, k+1)`.
    pub fn at(&self, idx: &[usize]) -> Option<f64> {
        self.linear_index(idx)
            .and_then(|i| self.data.get(i).copied())
    }

    pub fn sum(&self) -> f64 {
        self.data.iter().sum()
    }

    /// Dimensions with trailing singletons removed (MATLAB's `size` keeps at least two).
    pub fn squeezed_dims(&self) -> Vec<usize> {
        self.dims.iter().copied().filter(|&d| d != 1).collect()
    }
}

/// The numeric variables of one `.mat` file, in file order.
#[derive(Debug, Clone)]
pub struct MatFile {
    path: PathBuf,
    version: MatVersion,
    vars: Vec<(String, MatArray)>,
    skipped: Vec<(String, String)>,
}

impl MatFile {
    pub fn path(&self) -> &Path {
        &self.path
    }
    pub fn version(&self) -> MatVersion {
        self.version
    }
    /// Names of the numeric variables, in file order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.vars.iter().map(|(n, _)| n.as_str())
    }
    /// Variables that are present but not numeric, with what they are.
    pub fn skipped(&self) -> &[(String, String)] {
        &self.skipped
    }
    pub fn contains(&self, name: &str) -> bool {
        self.vars.iter().any(|(n, _)| n == name)
    }

    /// The numeric variable `name`; the error names the file, the variable and what the
    /// file does hold.
    pub fn get(&self, name: &str) -> Result<&MatArray, IoError> {
        if let Some((_, a)) = self.vars.iter().find(|(n, _)| n == name) {
            return Ok(a);
        }
        if let Some((_, what)) = self.skipped.iter().find(|(n, _)| n == name) {
            return Err(IoError::unexpected(
                &self.path,
                name,
                "a numeric array",
                what.clone(),
            ));
        }
        let have: Vec<&str> = self.names().collect();
        Err(IoError::Missing {
            path: self.path.clone(),
            name: name.to_string(),
            note: format!(" (the file holds: {})", have.join(", ")),
        })
    }

    /// A 1×1 variable as a number.
    pub fn scalar(&self, name: &str) -> Result<f64, IoError> {
        let a = self.get(name)?;
        if a.data.len() != 1 {
            return Err(IoError::unexpected(
                &self.path,
                name,
                "a scalar",
                format!("an array of size {:?}", a.dims),
            ));
        }
        Ok(a.data[0])
    }

    /// `get` plus a check of the dimensions (MATLAB order).
    pub fn get_dims(&self, name: &str, dims: &[usize]) -> Result<&MatArray, IoError> {
        let a = self.get(name)?;
        if a.dims != dims {
            return Err(IoError::unexpected(
                &self.path,
                name,
                format!("size {dims:?}"),
                format!("size {:?}", a.dims),
            ));
        }
        Ok(a)
    }
}

/// Reads a MATLAB v5 or v7.3 file.
pub fn read_mat(path: impl AsRef<Path>) -> Result<MatFile, IoError> {
    let path = path.as_ref();
    crate::check_input(path, "MAT file", true)?;
    let mut f = std::fs::File::open(path).map_err(|e| IoError::io(path, e))?;
    let mut head = [0u8; 128];
    let mut got = 0;
    while got < head.len() {
        match f.read(&mut head[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) => return Err(IoError::io(path, e)),
        }
    }
    if got < 128 {
        return Err(malformed(
            path,
            format!("only {got} bytes, shorter than the 128-byte header"),
        ));
    }
    let text = String::from_utf8_lossy(&head[..116]);
    if !text.starts_with("MATLAB") {
        return Err(malformed(path, "no `MATLAB` header text".into()));
    }
    let version = u16::from_le_bytes([head[124], head[125]]);
    let is_hdf5 = text.starts_with("MATLAB 7.3") || version == 0x0200;
    drop(f);
    if is_hdf5 {
        read_v73(path)
    } else {
        let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
        read_v5(path, &bytes)
    }
}

fn malformed(path: &Path, detail: String) -> IoError {
    IoError::Malformed {
        path: path.to_path_buf(),
        format: "MAT",
        detail,
    }
}

#[derive(Clone, Copy)]
enum Endian {
    Little,
    Big,
}

struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
    endian: Endian,
}

impl<'a> Cursor<'a> {
    fn u32(&mut self) -> Option<u32> {
        let b: [u8; 4] = self.buf.get(self.pos..self.pos + 4)?.try_into().ok()?;
        self.pos += 4;
        Some(match self.endian {
            Endian::Little => u32::from_le_bytes(b),
            Endian::Big => u32::from_be_bytes(b),
        })
    }
    fn remaining(&self) -> usize {
        self.buf.len().saturating_sub(self.pos)
    }
    /// Next data element: (type, payload). Handles the small-element form and padding
    /// (`pad` false for the outermost element of a compressed stream).
    fn element(&mut self, pad: bool) -> Result<(u32, &'a [u8]), String> {
        let start = self.pos;
        let first = self.u32().ok_or("truncated element tag")?;
        if first >> 16 != 0 {
            // Small data element: size in the upper half, type in the lower, 4 data bytes.
            let n = (first >> 16) as usize;
            let ty = first & 0xffff;
            if n > 4 {
                return Err(format!("small element at byte {start} claims {n} bytes"));
            }
            let data = self
                .buf
                .get(self.pos..self.pos + 4)
                .ok_or("truncated small element")?;
            self.pos += 4;
            return Ok((ty, &data[..n]));
        }
        let ty = first;
        let n = self.u32().ok_or("truncated element tag")? as usize;
        if n > self.remaining() {
            return Err(format!(
                "element at byte {start} claims {n} bytes but only {} remain",
                self.remaining()
            ));
        }
        let data = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        if pad && ty != MI_COMPRESSED {
            let padded = n.div_ceil(8) * 8;
            self.pos = (self.pos + (padded - n)).min(self.buf.len());
        }
        Ok((ty, data))
    }
}

const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;
const MI_UTF8: u32 = 16;

fn mi_size(ty: u32) -> Option<usize> {
    Some(match ty {
        MI_INT8 | MI_UINT8 | MI_UTF8 => 1,
        MI_INT16 | MI_UINT16 => 2,
        MI_INT32 | MI_UINT32 | MI_SINGLE => 4,
        MI_DOUBLE | MI_INT64 | MI_UINT64 => 8,
        _ => return None,
    })
}

fn decode_numeric(ty: u32, data: &[u8], endian: Endian) -> Option<Vec<f64>> {
    let sz = mi_size(ty)?;
    if !data.len().is_multiple_of(sz) {
        return None;
    }
    macro_rules! conv {
        ($t:ty) => {
            data.chunks_exact(sz)
                .map(|c| {
                    let b = c.try_into().unwrap_or_default();
                    (match endian {
                        Endian::Little => <$t>::from_le_bytes(b),
                        Endian::Big => <$t>::from_be_bytes(b),
                    }) as f64
                })
                .collect()
        };
    }
    Some(match ty {
        MI_INT8 => data.iter().map(|&b| b as i8 as f64).collect(),
        MI_UINT8 | MI_UTF8 => data.iter().map(|&b| b as f64).collect(),
        MI_INT16 => conv!(i16),
        MI_UINT16 => conv!(u16),
        MI_INT32 => conv!(i32),
        MI_UINT32 => conv!(u32),
        MI_SINGLE => conv!(f32),
        MI_DOUBLE => conv!(f64),
        MI_INT64 => conv!(i64),
        MI_UINT64 => conv!(u64),
        _ => return None,
    })
}

fn class_of(code: u32, logical: bool) -> Result<MatClass, &'static str> {
    if logical {
        return Ok(MatClass::Logical);
    }
    Ok(match code {
        6 => MatClass::Double,
        7 => MatClass::Single,
        8 => MatClass::Int8,
        9 => MatClass::UInt8,
        10 => MatClass::Int16,
        11 => MatClass::UInt16,
        12 => MatClass::Int32,
        13 => MatClass::UInt32,
        14 => MatClass::Int64,
        15 => MatClass::UInt64,
        1 => return Err("a cell array"),
        2 => return Err("a struct"),
        3 => return Err("an object"),
        4 => return Err("a char array"),
        5 => return Err("a sparse matrix"),
        16 => return Err("a function handle"),
        17 => return Err("an opaque (classdef) object"),
        _ => return Err("an array of unknown class"),
    })
}

enum Parsed {
    Numeric(String, MatArray),
    Skipped(String, String),
}

fn read_v5(path: &Path, bytes: &[u8]) -> Result<MatFile, IoError> {
    let endian = match bytes.get(126..128) {
        Some(b"IM") => Endian::Little,
        Some(b"MI") => Endian::Big,
        _ => return Err(malformed(path, "bad endian indicator in the header".into())),
    };
    let mut cur = Cursor {
        buf: bytes,
        pos: 128,
        endian,
    };
    let mut vars = Vec::new();
    let mut skipped = Vec::new();
    let mut budget = MAX_MAT_BYTES;
    while cur.remaining() >= 8 {
        let at = cur.pos;
        let (ty, payload) = cur.element(true).map_err(|d| malformed(path, d))?;
        let parsed = match ty {
            MI_MATRIX => parse_matrix(payload, endian, &mut budget),
            MI_COMPRESSED => {
                let inflated = inflate(payload, &mut budget).map_err(|d| {
                    malformed(path, format!("compressed element at byte {at}: {d}"))
                })?;
                let mut inner = Cursor {
                    buf: &inflated,
                    pos: 0,
                    endian,
                };
                let (ity, ipayload) = inner.element(false).map_err(|d| {
                    malformed(path, format!("inside compressed element at byte {at}: {d}"))
                })?;
                if ity != MI_MATRIX {
                    Ok(None)
                } else {
                    parse_matrix(ipayload, endian, &mut budget)
                }
            }
            _ => Ok(None),
        };
        match parsed {
            Ok(Some(Parsed::Numeric(n, a))) => vars.push((n, a)),
            Ok(Some(Parsed::Skipped(n, w))) => skipped.push((n, w)),
            Ok(None) => {}
            Err(e) => {
                return Err(match e {
                    MatErr::Malformed(d) => malformed(path, format!("variable at byte {at}: {d}")),
                    MatErr::TooLarge(name, bytes) => IoError::TooLarge {
                        path: path.to_path_buf(),
                        name,
                        bytes,
                        limit: MAX_MAT_BYTES as u128,
                    },
                })
            }
        }
    }
    Ok(MatFile {
        path: path.to_path_buf(),
        version: MatVersion::V5,
        vars,
        skipped,
    })
}

enum MatErr {
    Malformed(String),
    TooLarge(String, u128),
}

fn inflate(payload: &[u8], budget: &mut u64) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    let limit = *budget;
    flate2::read::ZlibDecoder::new(payload)
        .take(limit.saturating_add(1))
        .read_to_end(&mut out)
        .map_err(|e| format!("zlib: {e}"))?;
    if out.len() as u64 > limit {
        return Err(format!(
            "decompresses to more than the limit of {limit} bytes"
        ));
    }
    *budget -= out.len() as u64;
    Ok(out)
}

fn parse_matrix(
    payload: &[u8],
    endian: Endian,
    budget: &mut u64,
) -> Result<Option<Parsed>, MatErr> {
    let bad = |s: &str| MatErr::Malformed(s.to_string());
    let mut c = Cursor {
        buf: payload,
        pos: 0,
        endian,
    };
    let (fty, flags) = c.element(true).map_err(MatErr::Malformed)?;
    if fty != MI_UINT32 || flags.len() < 4 {
        return Err(bad("array flags sub-element missing"));
    }
    let f = decode_numeric(MI_UINT32, &flags[..4], endian)
        .and_then(|v| v.first().copied())
        .unwrap_or(0.0) as u32;
    let class_code = f & 0xff;
    let complex = f & 0x0800 != 0;
    let logical = f & 0x0200 != 0;
    let (dty, dims_raw) = c.element(true).map_err(MatErr::Malformed)?;
    if dty != MI_INT32 || dims_raw.len() % 4 != 0 || dims_raw.is_empty() {
        return Err(bad("dimensions sub-element missing"));
    }
    let dims: Vec<usize> = decode_numeric(MI_INT32, dims_raw, endian)
        .unwrap_or_default()
        .into_iter()
        .map(|d| if d < 0.0 { usize::MAX } else { d as usize })
        .collect();
    if dims.contains(&usize::MAX) {
        return Err(bad("negative dimension"));
    }
    let (nty, name_raw) = c.element(true).map_err(MatErr::Malformed)?;
    if nty != MI_INT8 && nty != MI_UINT8 && nty != MI_UTF8 {
        return Err(bad("array name sub-element missing"));
    }
    let name = String::from_utf8_lossy(name_raw)
        .trim_end_matches('\0')
        .to_string();
    let class = match class_of(class_code, logical) {
        Ok(c) => c,
        Err(what) => return Ok(Some(Parsed::Skipped(name, what.to_string()))),
    };
    let numel = dims
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| MatErr::TooLarge(name.clone(), u128::MAX))?;
    let need = numel as u128 * 8 * if complex { 2 } else { 1 };
    if need > *budget as u128 {
        return Err(MatErr::TooLarge(name, need));
    }
    let part = |c: &mut Cursor| -> Result<Vec<f64>, MatErr> {
        let (ty, raw) = c.element(true).map_err(MatErr::Malformed)?;
        let sz = mi_size(ty)
            .ok_or_else(|| MatErr::Malformed(format!("`{name}`: data type {ty} is not numeric")))?;
        if raw.len() != numel * sz {
            return Err(MatErr::Malformed(format!(
                "`{name}`: {} data bytes for {numel} elements of {sz} bytes",
                raw.len()
            )));
        }
        decode_numeric(ty, raw, endian)
            .ok_or_else(|| MatErr::Malformed(format!("`{name}`: undecodable data")))
    };
    let data = part(&mut c)?;
    let imag = if complex { Some(part(&mut c)?) } else { None };
    *budget = budget.saturating_sub(need as u64);
    Ok(Some(Parsed::Numeric(
        name,
        MatArray {
            dims,
            data,
            imag,
            class,
        },
    )))
}

fn h5err(path: &Path, name: &str, e: impl std::fmt::Display) -> IoError {
    IoError::Hdf5 {
        path: path.to_path_buf(),
        name: name.to_string(),
        detail: e.to_string(),
    }
}

fn read_v73(path: &Path) -> Result<MatFile, IoError> {
    let file = hdf5_pure::File::open(path).map_err(|e| h5err(path, "/", e))?;
    let names = file.root().datasets().map_err(|e| h5err(path, "/", e))?;
    let mut vars = Vec::new();
    let mut skipped = Vec::new();
    let mut budget = MAX_MAT_BYTES as u128;
    for name in names {
        let ds = file.dataset(&name).map_err(|e| h5err(path, &name, e))?;
        let attrs = ds.attrs().map_err(|e| h5err(path, &name, e))?;
        let class_name = match attrs.get("MATLAB_class") {
            Some(hdf5_pure::AttrValue::AsciiString(s)) | Some(hdf5_pure::AttrValue::String(s)) => {
                s.clone()
            }
            _ => {
                // Not a MATLAB variable (e.g. the #refs# helpers).
                continue;
            }
        };
        let class = match class_name.as_str() {
            "double" => MatClass::Double,
            "single" => MatClass::Single,
            "int8" => MatClass::Int8,
            "uint8" => MatClass::UInt8,
            "int16" => MatClass::Int16,
            "uint16" => MatClass::UInt16,
            "int32" => MatClass::Int32,
            "uint32" => MatClass::UInt32,
            "int64" => MatClass::Int64,
            "uint64" => MatClass::UInt64,
            "logical" => MatClass::Logical,
            other => {
                skipped.push((name.clone(), format!("MATLAB class `{other}`")));
                continue;
            }
        };
        let shape = ds.shape().map_err(|e| h5err(path, &name, e))?;
        let numel = shape
            .iter()
            .try_fold(1u128, |a, &d| a.checked_mul(d as u128))
            .unwrap_or(u128::MAX);
        let need = numel.saturating_mul(8);
        if need > budget {
            return Err(IoError::TooLarge {
                path: path.to_path_buf(),
                name,
                bytes: need,
                limit: MAX_MAT_BYTES as u128,
            });
        }
        let values = match ds.read_f64() {
            Ok(v) => v,
            Err(e) => {
                // Complex variables are compounds; report rather than fail the file.
                skipped.push((
                    name.clone(),
                    format!("{class_name} data this reader cannot decode ({e})"),
                ));
                continue;
            }
        };
        budget -= need;
        if attrs.contains_key("MATLAB_empty") {
            // An empty array stores its dimensions as its data.
            let dims = values.iter().map(|&d| d.max(0.0) as usize).collect();
            vars.push((
                name,
                MatArray {
                    dims,
                    data: Vec::new(),
                    imag: None,
                    class,
                },
            ));
            continue;
        }
        if values.len() as u128 != numel {
            return Err(h5err(
                path,
                &name,
                format!("{} values for shape {shape:?}", values.len()),
            ));
        }
        // HDF5 holds MATLAB's column-major array as row-major with reversed dimensions.
        let mut dims: Vec<usize> = shape.iter().rev().map(|&d| d as usize).collect();
        while dims.len() < 2 {
            dims.push(1);
        }
        vars.push((
            name,
            MatArray {
                dims,
                data: values,
                imag: None,
                class,
            },
        ));
    }
    Ok(MatFile {
        path: path.to_path_buf(),
        version: MatVersion::V73,
        vars,
        skipped,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tag(ty: u32, n: u32) -> Vec<u8> {
        let mut v = ty.to_le_bytes().to_vec();
        v.extend(n.to_le_bytes());
        v
    }
    fn padded(mut v: Vec<u8>) -> Vec<u8> {
        while !v.len().is_multiple_of(8) {
            v.push(0);
        }
        v
    }
    /// A 2x3 double matrix `A = [1 3 5; 2 4 6]` stored as uint8, uncompressed.
    fn matrix_bytes(dims: &[i32], nbytes_override: Option<u32>) -> Vec<u8> {
        let mut m = tag(MI_UINT32, 8);
        m.extend(6u32.to_le_bytes());
        m.extend(0u32.to_le_bytes());
        let mut d = tag(MI_INT32, (dims.len() * 4) as u32);
        for x in dims {
            d.extend(x.to_le_bytes());
        }
        m.extend(padded(d));
        m.extend(padded([tag(MI_INT8, 1), b"A".to_vec()].concat()));
        let data: Vec<u8> = (1..=6).collect();
        m.extend(padded(
            [tag(MI_UINT8, nbytes_override.unwrap_or(6)), data].concat(),
        ));
        let mut out = vec![b' '; 128];
        out[..10].copy_from_slice(b"MATLAB 5.0");
        out[124] = 0;
        out[125] = 1;
        out[126] = b'I';
        out[127] = b'M';
        out.extend(tag(MI_MATRIX, m.len() as u32));
        out.extend(m);
        out
    }

    #[test]
    fn reads_a_small_uint8_stored_double_matrix_in_column_major_order() {
        let b = matrix_bytes(&[2, 3], None);
        let m = read_v5(Path::new("mem.mat"), &b).expect("parses");
        let a = m.get("A").expect("has A");
        assert_eq!(a.dims, vec![2, 3]);
        assert_eq!(a.data, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(a.at(&[1, 2]), Some(6.0)); // MATLAB A(2,3)
        assert_eq!(a.at(&[0, 1]), Some(3.0));
        assert_eq!(a.at(&[2, 0]), None);
        let e = m.scalar("A").expect_err("2x3 is not a scalar").to_string();
        assert!(e.contains("expected a scalar"), "{e}");
    }

    #[test]
    fn compressed_element_round_trips() {
        let plain = matrix_bytes(&[2, 3], None);
        let inner = &plain[128..];
        let mut enc = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        std::io::Write::write_all(&mut enc, inner).expect("compress");
        let z = enc.finish().expect("compress");
        let mut b = plain[..128].to_vec();
        b.extend(tag(MI_COMPRESSED, z.len() as u32));
        b.extend(z);
        let m = read_v5(Path::new("mem.mat"), &b).expect("parses");
        assert_eq!(m.get("A").expect("A").sum(), 21.0);
    }

    #[test]
    fn absurd_sizes_are_errors_not_panics() {
        // Dimensions whose product overflows, or is far bigger than the data present.
        for dims in [
            vec![i32::MAX, i32::MAX, i32::MAX],
            vec![100_000, 100_000],
            vec![-1, 3],
        ] {
            let b = matrix_bytes(&dims, None);
            assert!(read_v5(Path::new("mem.mat"), &b).is_err(), "dims {dims:?}");
        }
        // A data tag claiming more bytes than the file holds.
        let b = matrix_bytes(&[2, 3], Some(u32::MAX));
        assert!(read_v5(Path::new("mem.mat"), &b).is_err());
        // Every truncation of a valid file is an error or a file with fewer variables.
        let b = matrix_bytes(&[2, 3], None);
        for n in 0..b.len() {
            let _ = read_v5(Path::new("mem.mat"), &b[..n]);
        }
        // Garbage after a valid header.
        let mut g = b[..128].to_vec();
        g.extend((0..4000u32).map(|i| (i.wrapping_mul(2654435761) >> 13) as u8));
        let _ = read_v5(Path::new("mem.mat"), &g);
    }

    #[test]
    fn missing_variable_error_names_file_variable_and_contents() {
        let b = matrix_bytes(&[2, 3], None);
        let m = read_v5(Path::new("some/file.mat"), &b).expect("parses");
        let e = m.get("rect_data").expect_err("absent").to_string();
        assert!(
            e.contains("some/file.mat") && e.contains("rect_data") && e.contains("A"),
            "{e}"
        );
    }
}
