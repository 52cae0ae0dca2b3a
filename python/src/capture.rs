//! `nlos_core::Capture` to and from the plain dict the Python `nlos.Capture` is built on.
//!
//! | key | value |
//! |---|---|
//! | `mode` | `"confocal"`, `"exhaustive"` or `"single_laser"` |
//! | `data` | float32 `(K, T)`, transient-major (the library's own layout, moved, not copied) |
//! | `laser_origin`, `sensor_origin` | float64 `(3,)` |
//! | `laser_points`, `laser_normals`, `sensor_points`, `sensor_normals` | float64 `(N, 3)` |
//! | `laser_grid`, `sensor_grid` | `(nx, ny)` or `None` |
//! | `bin_width_m`, `t_start_m` | metres of optical path |
//! | `includes_device_legs` | whether time counts \|l−o\| and \|d−s\| |
//! | `scene_info` | text or `None` |

use crate::error::{invalid, BindError};
use nlos_core::{Capture, CaptureMode, DVec3, PathTiming, ScanPoints, TimeAxis};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

pub fn mode_name(m: CaptureMode) -> &'static str {
    match m {
        CaptureMode::Confocal => "confocal",
        CaptureMode::Exhaustive => "exhaustive",
        CaptureMode::SingleLaser => "single_laser",
    }
}

fn points_array<'py>(py: Python<'py>, pts: &[DVec3]) -> PyResult<Bound<'py, PyAny>> {
    let flat: Vec<f64> = pts.iter().flat_map(|p| p.to_array()).collect();
    Ok(PyArray1::from_vec(py, flat)
        .reshape([pts.len(), 3])?
        .into_any())
}

fn vec3_array<'py>(py: Python<'py>, v: DVec3) -> Bound<'py, PyAny> {
    PyArray1::from_vec(py, v.to_array().to_vec()).into_any()
}

/// The dict of a capture; its samples move into the numpy array without a copy.
pub fn to_py<'py>(py: Python<'py>, cap: Capture) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let (k, bins) = (cap.n_transients(), cap.time.bins);
    d.set_item("mode", mode_name(cap.mode))?;
    d.set_item("laser_origin", vec3_array(py, cap.laser_origin))?;
    d.set_item("sensor_origin", vec3_array(py, cap.sensor_origin))?;
    for (prefix, p) in [("laser", &cap.lasers), ("sensor", &cap.sensors)] {
        d.set_item(format!("{prefix}_points"), points_array(py, &p.points)?)?;
        d.set_item(format!("{prefix}_normals"), points_array(py, &p.normals)?)?;
        d.set_item(format!("{prefix}_grid"), p.grid.map(|[a, b]| (a, b)))?;
    }
    d.set_item("bin_width_m", cap.time.bin_width_m)?;
    d.set_item("t_start_m", cap.time.t_start_m)?;
    d.set_item(
        "includes_device_legs",
        cap.time.timing.includes_device_legs(),
    )?;
    d.set_item("scene_info", cap.scene_info)?;
    d.set_item("data", PyArray1::from_vec(py, cap.data).reshape([k, bins])?)?;
    Ok(d)
}

fn item<'py>(d: &Bound<'py, PyDict>, key: &str) -> Result<Bound<'py, PyAny>, BindError> {
    d.get_item(key)
        .ok()
        .flatten()
        .ok_or_else(|| invalid(format!("capture: missing field `{key}`")))
}

fn get<'py, T: FromPyObjectOwned<'py>>(d: &Bound<'py, PyDict>, key: &str) -> Result<T, BindError> {
    item(d, key)?
        .extract::<T>()
        .map_err(|e| invalid(format!("capture field `{key}`: {}", Into::<PyErr>::into(e))))
}

fn vec3(d: &Bound<'_, PyDict>, key: &str) -> Result<DVec3, BindError> {
    let v: [f64; 3] = get(d, key)?;
    Ok(DVec3::from_array(v))
}

fn points(d: &Bound<'_, PyDict>, key: &str) -> Result<Vec<DVec3>, BindError> {
    let obj = item(d, key)?;
    let a: PyReadonlyArray2<f64> = obj.extract().map_err(|e| {
        invalid(format!(
            "capture field `{key}`: expected a float64 (N, 3) array: {e}"
        ))
    })?;
    if a.shape()[1] != 3 {
        return Err(invalid(format!(
            "capture field `{key}`: expected shape (N, 3), got {:?}",
            a.shape()
        )));
    }
    Ok(a.as_array()
        .rows()
        .into_iter()
        .map(|r| DVec3::new(r[0], r[1], r[2]))
        .collect())
}

fn scan(d: &Bound<'_, PyDict>, prefix: &str) -> Result<ScanPoints, BindError> {
    let pts = points(d, &format!("{prefix}_points"))?;
    let normals = points(d, &format!("{prefix}_normals"))?;
    let grid: Option<(usize, usize)> = get(d, &format!("{prefix}_grid"))?;
    ScanPoints::new(pts, normals, grid.map(|(a, b)| [a, b]))
        .map_err(|e| invalid(format!("capture {prefix} points: {e}")))
}

/// A capture from the dict of [`to_py`] (the samples are copied: a `Capture` owns them).
pub fn from_py(d: &Bound<'_, PyDict>) -> Result<Capture, BindError> {
    build(d, true)
}

/// The checks of [`from_py`] without copying the samples: the geometry, the mode and the
/// time axis are validated on a one-bin capture, the samples' shape against them.
pub fn check_py(d: &Bound<'_, PyDict>) -> Result<(), BindError> {
    build(d, false).map(drop)
}

fn build(d: &Bound<'_, PyDict>, with_samples: bool) -> Result<Capture, BindError> {
    let mode = match get::<String>(d, "mode")?.as_str() {
        "confocal" => CaptureMode::Confocal,
        "exhaustive" => CaptureMode::Exhaustive,
        "single_laser" => CaptureMode::SingleLaser,
        m => {
            return Err(invalid(format!(
                "capture field `mode`: expected confocal, exhaustive or single_laser, got `{m}`"
            )))
        }
    };
    let lasers = scan(d, "laser")?;
    let sensors = scan(d, "sensor")?;
    let data_obj = item(d, "data")?;
    let data: PyReadonlyArray2<f32> = data_obj.extract().map_err(|e| {
        invalid(format!(
            "capture field `data`: expected a float32 (transients, bins) array: {e}"
        ))
    })?;
    let [k, shape_bins] = [data.shape()[0], data.shape()[1]];
    let (bins, samples) = if with_samples {
        let s = match data.as_slice() {
            Ok(s) => s.to_vec(),
            Err(_) => data.as_array().iter().copied().collect(),
        };
        (shape_bins, s)
    } else {
        // (0 bins stays 0: the time axis refuses it as from_py does)
        let b = shape_bins.min(1);
        (b, vec![0.0; k * b])
    };
    let timing = PathTiming::from_bool(get(d, "includes_device_legs")?);
    let time = TimeAxis::new(bins, get(d, "bin_width_m")?, get(d, "t_start_m")?, timing)
        .map_err(|e| invalid(format!("capture time axis: {e}")))?;
    let n = Capture::transient_count(mode, &lasers, &sensors);
    if n != k {
        return Err(invalid(format!(
            "capture: {k} transients for a {} capture of {} laser and {} sensor points ({n} expected)",
            mode_name(mode),
            lasers.len(),
            sensors.len()
        )));
    }
    let mut cap = Capture::from_data(
        mode,
        vec3(d, "laser_origin")?,
        vec3(d, "sensor_origin")?,
        lasers,
        sensors,
        time,
        samples,
    )?;
    cap.scene_info = get(d, "scene_info")?;
    Ok(cap)
}
