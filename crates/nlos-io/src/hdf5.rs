//! Captures in y-tal 0.20's HDF5 layout (`tal.io.read_capture` / `write_capture`).
//!
//! | dataset | type | shape |
//! |---|---|---|
//! | `H` | float32 | `(T, Sx, Sy)`, `(T, Si)`, `(T, Lx, Ly, Sx, Sy)` or `(T, Li, Si)` |
//! | `H_format` | enum (int32) `HFormat` | `(1,)` |
//! | `sensor_xyz`, `laser_xyz` | float64 | `(3,)` |
//! | `sensor_grid_xyz`, `laser_grid_xyz`, `*_normals` | float64 | `(Sx, Sy, 3)` or `(N, 3)` |
//! | `sensor_grid_format`, `laser_grid_format` | enum (int32) `GridFormat` | `(1,)` |
//! | `delta_t`, `t_start` | float64, metres of optical path | scalar |
//! | `t_accounts_first_and_last_bounces` | enum (int8) `{FALSE, TRUE}` = numpy bool | scalar |
//! | `scene_info` | variable-length UTF-8 string (YAML/JSON text) | scalar, optional |
//!
//! These are the datatypes h5py gives y-tal's own files, so h5py shows the same dtypes
//! for ours, except that geometry is written as float64 (y-tal uses float32) so that a
//! round trip through our own reader is bit-exact; y-tal reads either.
//!
//! Our layout is transient-major (`data[k * T + t]`); H is time-major, so both directions
//! transpose. Grids map `k = ix * ny + iy` to `H[t, ix, iy]`; exhaustive captures map
//! `k = l * n_sensors + s` to `H[t, l, s]` (or `H[t, lx, ly, sx, sy]`).
//!
//! Reading accepts what y-tal and mitransient write: format fields as enums or plain
//! integers, scalars stored as `()` or `(1,)`, float32 or float64 numbers, empty
//! (`h5py.Empty`) optional fields.

use crate::IoError;
use hdf5_pure::{Datatype, EnumTypeBuilder, FileBuilder};
use nlos_core::DVec3;
use nlos_core::{Capture, CaptureMode, PathTiming, ScanPoints, TimeAxis};
use std::io::Write;
use std::path::Path;

/// y-tal's `HFormat`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HFormat {
    Unknown = 0,
    TSxSy = 1,
    TLxLySxSy = 2,
    TSi = 3,
    TLiSi = 4,
}

impl HFormat {
    pub(crate) const NAMES: [(&'static str, i32); 5] = [
        ("UNKNOWN", 0),
        ("T_Sx_Sy", 1),
        ("T_Lx_Ly_Sx_Sy", 2),
        ("T_Si", 3),
        ("T_Li_Si", 4),
    ];
    fn from_i64(v: i64) -> Option<Self> {
        Some(match v {
            0 => Self::Unknown,
            1 => Self::TSxSy,
            2 => Self::TLxLySxSy,
            3 => Self::TSi,
            4 => Self::TLiSi,
            _ => return None,
        })
    }
}

/// y-tal's `GridFormat`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GridFormat {
    Unknown = 0,
    N3 = 1,
    XY3 = 2,
}

impl GridFormat {
    pub(crate) const NAMES: [(&'static str, i32); 3] = [("UNKNOWN", 0), ("N_3", 1), ("X_Y_3", 2)];
}

fn enum_type(names: &[(&str, i32)]) -> Result<Datatype, String> {
    let mut b = EnumTypeBuilder::i32_based();
    for (n, v) in names {
        b = b.value(n, *v);
    }
    b.build().map_err(|e| e.to_string())
}

fn bool_type() -> Result<Datatype, String> {
    // numpy bool as h5py stores it: an enum over int8 with FALSE = 0, TRUE = 1.
    EnumTypeBuilder::with_base(hdf5_pure::make_i8_type())
        .value("FALSE", 0)
        .value("TRUE", 1)
        .build()
        .map_err(|e| e.to_string())
}

fn h5err(path: &Path, name: &str, e: impl std::fmt::Display) -> IoError {
    IoError::Hdf5 {
        path: path.to_path_buf(),
        name: name.to_string(),
        detail: e.to_string(),
    }
}

pub(crate) struct PointsOut {
    pub(crate) shape: Vec<u64>,
    pub(crate) xyz: Vec<f64>,
    pub(crate) normals: Vec<f64>,
    pub(crate) format: GridFormat,
}

fn points_out(p: &ScanPoints, as_grid: bool) -> PointsOut {
    let mut xyz = Vec::with_capacity(p.len() * 3);
    let mut normals = Vec::with_capacity(p.len() * 3);
    for (a, n) in p.points.iter().zip(&p.normals) {
        xyz.extend([a.x, a.y, a.z]);
        normals.extend([n.x, n.y, n.z]);
    }
    match (as_grid, p.grid) {
        (true, Some([nx, ny])) => PointsOut {
            shape: vec![nx as u64, ny as u64, 3],
            xyz,
            normals,
            format: GridFormat::XY3,
        },
        _ => PointsOut {
            shape: vec![p.len() as u64, 3],
            xyz,
            normals,
            format: GridFormat::N3,
        },
    }
}

/// H's format and shape and the grid datasets of y-tal's layout for a capture's geometry.
pub(crate) fn ytal_layout(
    mode: CaptureMode,
    lasers: &ScanPoints,
    sensors: &ScanPoints,
    bins: usize,
) -> (HFormat, Vec<u64>, PointsOut, PointsOut) {
    match mode {
        CaptureMode::Confocal | CaptureMode::SingleLaser => {
            let s = points_out(sensors, true);
            let l = points_out(lasers, true);
            match sensors.grid {
                Some([nx, ny]) => (
                    HFormat::TSxSy,
                    vec![bins as u64, nx as u64, ny as u64],
                    l,
                    s,
                ),
                None => (HFormat::TSi, vec![bins as u64, sensors.len() as u64], l, s),
            }
        }
        CaptureMode::Exhaustive => match (lasers.grid, sensors.grid) {
            (Some([lx, ly]), Some([sx, sy])) => (
                HFormat::TLxLySxSy,
                vec![bins as u64, lx as u64, ly as u64, sx as u64, sy as u64],
                points_out(lasers, true),
                points_out(sensors, true),
            ),
            _ => (
                HFormat::TLiSi,
                vec![bins as u64, lasers.len() as u64, sensors.len() as u64],
                points_out(lasers, false),
                points_out(sensors, false),
            ),
        },
    }
}

/// Writes `cap` as a y-tal capture file (atomically).
pub fn write_capture(path: impl AsRef<Path>, cap: &Capture) -> Result<(), IoError> {
    let path = path.as_ref();
    let bins = cap.time.bins;
    let n = cap.n_transients();
    if cap.data.len() != n * bins {
        return Err(IoError::capture(
            path,
            nlos_core::CoreError::DataLength {
                got: cap.data.len(),
                expected: n * bins,
            },
        ));
    }
    let (hformat, hshape, lasers, sensors) = ytal_layout(cap.mode, &cap.lasers, &cap.sensors, bins);
    // H is time-major: H[t, k] = data[k, t].
    let mut h = vec![0f32; n * bins];
    for (k, tr) in cap.data.chunks_exact(bins).enumerate() {
        for (t, &v) in tr.iter().enumerate() {
            h[t * n + k] = v;
        }
    }
    let fmt_err = |name: &str, e: String| h5err(path, name, e);
    let htype = enum_type(&HFormat::NAMES).map_err(|e| fmt_err("H_format", e))?;
    let gtype = enum_type(&GridFormat::NAMES).map_err(|e| fmt_err("sensor_grid_format", e))?;
    let btype = bool_type().map_err(|e| fmt_err("t_accounts_first_and_last_bounces", e))?;

    let mut b = FileBuilder::new();
    b.create_dataset("H").with_f32_data(&h).with_shape(&hshape);
    drop(h);
    b.create_dataset("H_format")
        .with_enum_i32_data(htype, &[hformat as i32])
        .with_shape(&[1]);
    for (prefix, origin, pts) in [
        ("sensor", cap.sensor_origin, &sensors),
        ("laser", cap.laser_origin, &lasers),
    ] {
        b.create_dataset(&format!("{prefix}_xyz"))
            .with_f64_data(&[origin.x, origin.y, origin.z])
            .with_shape(&[3]);
        b.create_dataset(&format!("{prefix}_grid_xyz"))
            .with_f64_data(&pts.xyz)
            .with_shape(&pts.shape);
        b.create_dataset(&format!("{prefix}_grid_normals"))
            .with_f64_data(&pts.normals)
            .with_shape(&pts.shape);
        b.create_dataset(&format!("{prefix}_grid_format"))
            .with_enum_i32_data(gtype.clone(), &[pts.format as i32])
            .with_shape(&[1]);
    }
    b.create_dataset("delta_t")
        .with_f64_data(&[cap.time.bin_width_m])
        .with_shape(&[]);
    b.create_dataset("t_start")
        .with_f64_data(&[cap.time.t_start_m])
        .with_shape(&[]);
    b.create_dataset("t_accounts_first_and_last_bounces")
        .with_enum_u8_data(btype, &[cap.time.timing.includes_device_legs() as u8])
        .with_shape(&[]);
    if let Some(info) = &cap.scene_info {
        b.create_dataset("scene_info")
            .with_vlen_strings(&[info.as_str()])
            .with_shape(&[]);
    }
    let bytes = b.finish().map_err(|e| h5err(path, "/", e))?;
    crate::write_atomic(path, |w| w.write_all(&bytes))
}

/// Points read from a grid dataset and the grid shape, if it had one.
type PointsIn = (Vec<DVec3>, Option<[usize; 2]>);

struct Reader<'a> {
    path: &'a Path,
    file: hdf5_pure::File,
    names: Vec<String>,
}

impl Reader<'_> {
    fn has(&self, name: &str) -> bool {
        self.names.iter().any(|n| n == name)
    }
    fn ds(&self, name: &str) -> Result<hdf5_pure::Dataset, IoError> {
        if !self.has(name) {
            return Err(IoError::Missing {
                path: self.path.to_path_buf(),
                name: name.to_string(),
                note: format!(
                    " (not a y-tal capture? datasets: {})",
                    self.names.join(", ")
                ),
            });
        }
        self.file
            .dataset(name)
            .map_err(|e| h5err(self.path, name, e))
    }
    fn shape(&self, name: &str) -> Result<Vec<usize>, IoError> {
        let s = self
            .ds(name)?
            .shape()
            .map_err(|e| h5err(self.path, name, e))?;
        Ok(s.into_iter().map(|d| d as usize).collect())
    }
    /// Small numeric dataset (or enum) as f64; `None` when absent or empty (h5py.Empty).
    fn small(&self, name: &str) -> Result<Option<Vec<f64>>, IoError> {
        if !self.has(name) {
            return Ok(None);
        }
        let ds = self.ds(name)?;
        let shape = ds.shape().map_err(|e| h5err(self.path, name, e))?;
        let numel: u128 = shape.iter().map(|&d| d as u128).product();
        if numel > 1 << 28 {
            return Err(IoError::TooLarge {
                path: self.path.to_path_buf(),
                name: name.to_string(),
                bytes: numel * 8,
                limit: 8 << 28,
            });
        }
        let v = ds.read_f64().map_err(|e| h5err(self.path, name, e))?;
        Ok(if v.is_empty() { None } else { Some(v) })
    }
    fn scalar(&self, name: &str) -> Result<Option<f64>, IoError> {
        match self.small(name)? {
            None => Ok(None),
            Some(v) if v.len() == 1 => Ok(Some(v[0])),
            Some(v) => Err(IoError::unexpected(
                self.path,
                name,
                "a scalar",
                format!("{} values", v.len()),
            )),
        }
    }
    fn vec3(&self, name: &str) -> Result<DVec3, IoError> {
        match self.small(name)? {
            None => Ok(DVec3::ZERO),
            Some(v) if v.len() == 3 => Ok(DVec3::new(v[0], v[1], v[2])),
            Some(v) => Err(IoError::unexpected(
                self.path,
                name,
                "3 coordinates",
                format!("{} values", v.len()),
            )),
        }
    }
    /// Points (and their grid shape) from `(X, Y, 3)`, `(N, 3)` or `(3,)`.
    fn points(&self, name: &str) -> Result<Option<PointsIn>, IoError> {
        let Some(v) = self.small(name)? else {
            return Ok(None);
        };
        let shape = self.shape(name)?;
        let grid = match shape.as_slice() {
            [nx, ny, 3] => Some([*nx, *ny]),
            [_, 3] | [3] => None,
            s => {
                return Err(IoError::unexpected(
                    self.path,
                    name,
                    "shape (X, Y, 3) or (N, 3)",
                    format!("{s:?}"),
                ));
            }
        };
        let pts = v
            .chunks_exact(3)
            .map(|c| DVec3::new(c[0], c[1], c[2]))
            .collect();
        Ok(Some((pts, grid)))
    }
    fn scan_points(&self, prefix: &str) -> Result<ScanPoints, IoError> {
        let xyz_name = format!("{prefix}_grid_xyz");
        let Some((pts, grid)) = self.points(&xyz_name)? else {
            return Err(IoError::Missing {
                path: self.path.to_path_buf(),
                name: xyz_name,
                note: String::new(),
            });
        };
        let nname = format!("{prefix}_grid_normals");
        let normals = match self.points(&nname)? {
            None => vec![DVec3::Z; pts.len()],
            Some((ns, _)) if ns.len() == pts.len() => {
                let mut out = Vec::with_capacity(ns.len());
                for (i, n) in ns.into_iter().enumerate() {
                    let len = n.length();
                    // float32 files carry ~1e-7 of length error; renormalise those, refuse junk.
                    if !(len.is_finite() && (len - 1.0).abs() < 1e-3) {
                        return Err(IoError::unexpected(
                            self.path,
                            &nname,
                            "unit normals",
                            format!("length {len} at point {i}"),
                        ));
                    }
                    out.push(n / len);
                }
                out
            }
            Some((ns, _)) if ns.len() == 1 => vec![ns[0].normalize_or(DVec3::Z); pts.len()],
            Some((ns, _)) => {
                return Err(IoError::unexpected(
                    self.path,
                    &nname,
                    format!("{} normals", pts.len()),
                    format!("{}", ns.len()),
                ));
            }
        };
        ScanPoints::new(pts, normals, grid).map_err(|e| IoError::capture(self.path, e))
    }
}

/// Reads a y-tal capture file (written by y-tal, mitransient or [`write_capture`]).
pub fn read_capture(path: impl AsRef<Path>) -> Result<Capture, IoError> {
    let path = path.as_ref();
    crate::check_input(path, "HDF5 capture", true)?;
    let file = hdf5_pure::File::open(path).map_err(|e| h5err(path, "/", e))?;
    let names = file.root().datasets().map_err(|e| h5err(path, "/", e))?;
    let r = Reader { path, file, names };

    let hshape = r.shape("H")?;
    let hfmt_raw = r.scalar("H_format")?.unwrap_or(0.0);
    let mut hfmt = HFormat::from_i64(hfmt_raw as i64).ok_or_else(|| {
        IoError::unexpected(
            path,
            "H_format",
            "a y-tal HFormat (0-4)",
            format!("{hfmt_raw}"),
        )
    })?;
    if hfmt == HFormat::Unknown {
        hfmt = match hshape.len() {
            2 => HFormat::TSi,
            3 => HFormat::TSxSy,
            5 => HFormat::TLxLySxSy,
            _ => {
                return Err(IoError::unexpected(
                    path,
                    "H_format",
                    "a known HFormat",
                    "UNKNOWN",
                ))
            }
        };
    }
    let sensors = r.scan_points("sensor")?;
    let lasers = r.scan_points("laser")?;
    let bins = *hshape
        .first()
        .ok_or_else(|| IoError::unexpected(path, "H", "at least 2 dimensions", "a scalar"))?;
    let spatial: Vec<usize> = hshape[1..].to_vec();
    let shape_err =
        |expected: String| IoError::unexpected(path, "H", expected, format!("shape {hshape:?}"));
    let mode = match hfmt {
        HFormat::TSxSy | HFormat::TSi => {
            let want: Vec<usize> = match (hfmt, sensors.grid) {
                (HFormat::TSxSy, Some([a, b])) => vec![a, b],
                (HFormat::TSxSy, None) => {
                    return Err(shape_err("a sensor grid (Sx, Sy, 3) for T_Sx_Sy".into()))
                }
                _ => vec![sensors.len()],
            };
            if spatial != want {
                return Err(shape_err(format!("(T, {want:?}) to match sensor_grid_xyz")));
            }
            if lasers.len() == sensors.len() && same_points(&lasers, &sensors) {
                CaptureMode::Confocal
            } else if lasers.len() == 1 {
                CaptureMode::SingleLaser
            } else {
                return Err(IoError::unexpected(
                    path,
                    "laser_grid_xyz",
                    "one laser point or the sensor points (confocal)",
                    format!(
                        "{} laser points paired with {} different sensor points",
                        lasers.len(),
                        sensors.len()
                    ),
                ));
            }
        }
        HFormat::TLxLySxSy | HFormat::TLiSi => {
            let want: Vec<usize> = match (hfmt, lasers.grid, sensors.grid) {
                (HFormat::TLxLySxSy, Some([a, b]), Some([c, d])) => vec![a, b, c, d],
                (HFormat::TLxLySxSy, _, _) => {
                    return Err(shape_err(
                        "laser and sensor grids (X, Y, 3) for T_Lx_Ly_Sx_Sy".into(),
                    ));
                }
                _ => vec![lasers.len(), sensors.len()],
            };
            if spatial != want {
                return Err(shape_err(format!(
                    "(T, {want:?}) to match the laser and sensor grids"
                )));
            }
            CaptureMode::Exhaustive
        }
        HFormat::Unknown => return Err(shape_err("a known HFormat".into())),
    };
    let lasers = if mode == CaptureMode::Confocal {
        sensors.clone()
    } else {
        lasers
    };
    let n = Capture::transient_count(mode, &lasers, &sensors);
    Capture::check_size(n, bins, crate::CAPTURE_LIMIT_BYTES)
        .map_err(|e| IoError::capture(path, e))?;
    let h = r.ds("H")?.read_f32().map_err(|e| h5err(path, "H", e))?;
    if h.len() != n * bins {
        return Err(h5err(
            path,
            "H",
            format!("{} values for shape {hshape:?}", h.len()),
        ));
    }
    let mut data = vec![0f32; n * bins];
    for (k, tr) in data.chunks_exact_mut(bins).enumerate() {
        for (t, v) in tr.iter_mut().enumerate() {
            *v = h[t * n + k];
        }
    }
    drop(h);

    let delta_t = r.scalar("delta_t")?.ok_or_else(|| IoError::Missing {
        path: path.to_path_buf(),
        name: "delta_t".into(),
        note: String::new(),
    })?;
    let t_start = r.scalar("t_start")?.unwrap_or(0.0);
    let timing = PathTiming::from_bool(
        r.scalar("t_accounts_first_and_last_bounces")?
            .unwrap_or(1.0)
            != 0.0,
    );
    let time =
        TimeAxis::new(bins, delta_t, t_start, timing).map_err(|e| IoError::capture(path, e))?;
    let laser_origin = r.vec3("laser_xyz")?;
    let sensor_origin = r.vec3("sensor_xyz")?;
    let mut cap = Capture::from_data(
        mode,
        laser_origin,
        sensor_origin,
        lasers,
        sensors,
        time,
        data,
    )
    .map_err(|e| IoError::capture(path, e))?;
    if r.has("scene_info") {
        let ds = r.ds("scene_info")?;
        let dtype = ds.dtype().map_err(|e| h5err(path, "scene_info", e))?;
        match dtype {
            hdf5_pure::DType::String | hdf5_pure::DType::VariableLengthString => {
                let s = ds.read_string().map_err(|e| h5err(path, "scene_info", e))?;
                cap.scene_info = s.into_iter().next();
            }
            // h5py.Empty (a null dataspace of float) is how y-tal stores "no scene_info".
            _ if r.small("scene_info")?.is_none() => {}
            other => {
                return Err(IoError::unexpected(
                    path,
                    "scene_info",
                    "a string",
                    format!("{other}"),
                ))
            }
        }
    }
    Ok(cap)
}

/// Laser and sensor points coincide (to float32 precision, as y-tal stores them).
fn same_points(a: &ScanPoints, b: &ScanPoints) -> bool {
    a.points
        .iter()
        .zip(&b.points)
        .all(|(p, q)| (*p - *q).abs().max_element() <= 1e-6 * (1.0 + p.abs().max_element()))
}

/// A reconstructed volume as written by `nlos reconstruct`: `volume` float32
/// `(nx, ny, nz)` (depth fastest), `bbox_min`/`bbox_max` (3,) in metres of the wall frame
/// (x, y over the wall, z = depth), and `method`/`info` strings.
#[derive(Debug, Clone, PartialEq)]
pub struct VolumeFile {
    pub dims: [usize; 3],
    pub bbox_min: [f64; 3],
    pub bbox_max: [f64; 3],
    pub data: Vec<f32>,
    pub method: String,
    pub info: String,
}

/// Writes a [`VolumeFile`] (atomically).
pub fn write_volume(path: impl AsRef<Path>, v: &VolumeFile) -> Result<(), IoError> {
    let path = path.as_ref();
    let n = v.dims.iter().product::<usize>();
    if v.data.len() != n {
        return Err(h5err(
            path,
            "volume",
            format!("{:?} voxels need {n} values, got {}", v.dims, v.data.len()),
        ));
    }
    let mut b = FileBuilder::new();
    b.create_dataset("volume")
        .with_f32_data(&v.data)
        .with_shape(&v.dims.map(|d| d as u64));
    b.create_dataset("bbox_min")
        .with_f64_data(&v.bbox_min)
        .with_shape(&[3]);
    b.create_dataset("bbox_max")
        .with_f64_data(&v.bbox_max)
        .with_shape(&[3]);
    b.create_dataset("method")
        .with_vlen_strings(&[v.method.as_str()])
        .with_shape(&[]);
    b.create_dataset("info")
        .with_vlen_strings(&[v.info.as_str()])
        .with_shape(&[]);
    let bytes = b.finish().map_err(|e| h5err(path, "/", e))?;
    crate::write_atomic(path, |w| w.write_all(&bytes))
}

/// Reads a [`VolumeFile`] written by [`write_volume`].
pub fn read_volume(path: impl AsRef<Path>) -> Result<VolumeFile, IoError> {
    let path = path.as_ref();
    crate::check_input(path, "HDF5 volume", true)?;
    let file = hdf5_pure::File::open(path).map_err(|e| h5err(path, "/", e))?;
    let ds = |name: &str| file.dataset(name).map_err(|e| h5err(path, name, e));
    let shape = ds("volume")?
        .shape()
        .map_err(|e| h5err(path, "volume", e))?;
    if shape.len() != 3 {
        return Err(h5err(
            path,
            "volume",
            format!("expected 3 axes, got {shape:?}"),
        ));
    }
    let dims = [shape[0] as usize, shape[1] as usize, shape[2] as usize];
    let data = ds("volume")?
        .read_f32()
        .map_err(|e| h5err(path, "volume", e))?;
    let v3 = |name: &str| -> Result<[f64; 3], IoError> {
        let v = ds(name)?.read_f64().map_err(|e| h5err(path, name, e))?;
        v.try_into()
            .map_err(|v: Vec<f64>| h5err(path, name, format!("expected 3 values, got {}", v.len())))
    };
    let string = |name: &str| -> Result<String, IoError> {
        let v = ds(name)?.read_string().map_err(|e| h5err(path, name, e))?;
        Ok(v.into_iter().next().unwrap_or_default())
    };
    Ok(VolumeFile {
        dims,
        bbox_min: v3("bbox_min")?,
        bbox_max: v3("bbox_max")?,
        data,
        method: string("method")?,
        info: string("info")?,
    })
}
