//! # nlos-python
//!
//! The native half (`nlos._native`) of the `nlos` Python package: each function makes
//! the library calls the matching `nlos` subcommand makes (crates/nlos-cli/src/cmd/*.rs)
//! and hands back plain dicts of numpy arrays, numbers and JSON text, which the Python
//! half (python/nlos/) turns into its result objects. Work runs with the GIL released;
//! progress reaches a Python callable through `progress::Progress`; errors become the
//! exceptions of the `error` module (`nlos.NlosError` and its subclasses, `ValueError`).
//!
//! Built by maturin (`pip install ./python`); see docs/python.md.

mod capture;
mod error;
mod progress;
mod scene;

use error::{invalid, BindError};
use nlos_core::compare::CountsSide;
use nlos_core::{Capture, TimeAxis, M_PER_PS};
use nlos_fit::{LambdaRule, Method, Projection, ReconParams, VolumeBox};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use progress::Progress;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use scene::SceneSource;
use std::path::PathBuf;

type Dict<'py> = Bound<'py, PyDict>;

fn json_text(v: &impl serde::Serialize, what: &str) -> Result<String, BindError> {
    serde_json::to_string(v).map_err(|e| invalid(format!("{what} as JSON: {e}")))
}

fn array2<'py>(py: Python<'py>, data: Vec<f64>, rows: usize) -> PyResult<Bound<'py, PyAny>> {
    let cols = data.len().checked_div(rows).unwrap_or(0);
    Ok(PyArray1::from_vec(py, data)
        .reshape([rows, cols])?
        .into_any())
}

/// `read_capture(path)`: a y-tal HDF5, LCT .mat or Onsite .mat capture (`nlos_io::load_any`).
#[pyfunction]
fn read_capture<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Dict<'py>> {
    let cap = py
        .detach(|| nlos_io::load_any(&path))
        .map_err(BindError::from)?;
    capture::to_py(py, cap)
}

/// `write_capture(path, capture)`: y-tal 0.20's HDF5 layout, written atomically.
#[pyfunction]
fn write_capture(py: Python<'_>, path: PathBuf, capture: &Dict<'_>) -> PyResult<()> {
    let cap = capture::from_py(capture)?;
    py.detach(|| nlos_io::hdf5::write_capture(&path, &cap))
        .map_err(BindError::from)?;
    Ok(())
}

/// `describe(capture)`: the summary `nlos info` prints.
#[pyfunction]
fn describe(capture: &Dict<'_>) -> PyResult<String> {
    Ok(nlos_io::describe(&capture::from_py(capture)?))
}

/// Validates a capture dict (the checks every function applies to its input).
#[pyfunction]
fn check_capture(capture: &Dict<'_>) -> PyResult<()> {
    Ok(capture::check_py(capture)?)
}

fn scene_source(
    path: Option<PathBuf>,
    json: Option<String>,
    base: Option<PathBuf>,
) -> Result<SceneSource, BindError> {
    match (path, json) {
        (Some(p), None) => Ok(SceneSource::File(p)),
        (None, Some(json)) => Ok(SceneSource::Inline {
            json,
            base: base.unwrap_or_else(|| PathBuf::from(".")),
        }),
        _ => Err(invalid("give a scene file or a scene dict, not both")),
    }
}

fn load_calibration(
    cal: Option<(String, String)>,
) -> Result<Option<nlos_calib::Calibration>, BindError> {
    cal.map(|(json, name)| scene::calibration(&json, &name))
        .transpose()
}

/// `render(...)`: the scene's render job (with a calibration applied as `nlos render
/// --calibration` does) rendered in memory by `nlos_render::render`, whose transients
/// are the bits of `nlos render`'s files (nlos_render::partial).
#[pyfunction]
#[pyo3(signature = (*, scene_path=None, scene_json=None, base_dir=None, threads=None, seed=None, sampling=None, calibration=None, progress=None))]
#[allow(clippy::too_many_arguments)]
fn render<'py>(
    py: Python<'py>,
    scene_path: Option<PathBuf>,
    scene_json: Option<String>,
    base_dir: Option<PathBuf>,
    threads: Option<usize>,
    seed: Option<u64>,
    sampling: Option<String>,
    calibration: Option<(String, String)>,
    progress: Option<Py<PyAny>>,
) -> PyResult<Dict<'py>> {
    let source = scene_source(scene_path, scene_json, base_dir)?;
    let cal = load_calibration(calibration)?;
    let mut notes = Vec::new();
    let mut job = scene::load_job(&source, cal.as_ref(), &mut notes)?;
    if let Some(t) = threads {
        job.settings.threads = t;
    }
    if let Some(s) = seed {
        job.settings.seed = s;
        job.sensor.seed = s;
    }
    if let Some(s) = sampling {
        if !matches!(job.settings.method, nlos_render::Method::MonteCarlo { .. }) {
            return Err(invalid(format!(
                "sampling applies to the monte_carlo method; {} renders with {:?}",
                source.name(),
                job.settings.method
            ))
            .into());
        }
        job.settings.sampling = match s.as_str() {
            "independent" => nlos_render::Sampling::Independent,
            "stratified" => nlos_render::Sampling::Stratified,
            o => {
                return Err(invalid(format!(
                    "sampling: expected independent or stratified, got `{o}`"
                ))
                .into())
            }
        };
    }
    let scene_text = source.text()?;
    let bar = Progress::new(progress);
    let out = py
        .detach(|| nlos_render::render(&job, &|d, t| bar.report(d, t)))
        .map_err(|source_err| BindError::Render {
            what: source.name(),
            source: source_err,
        })?;
    bar.finish()?;

    let d = PyDict::new(py);
    let mut expected = out.expected;
    expected.scene_info = Some(scene_text);
    d.set_item("expected", capture::to_py(py, expected)?)?;
    d.set_item("transient", capture::to_py(py, out.transient)?)?;
    for (name, c) in [
        ("counts", out.counts),
        ("direct", out.direct),
        ("direct_counts", out.direct_counts),
        ("three_bounce", out.three_bounce),
        ("std_error", out.std_error),
    ] {
        match c {
            Some(c) => d.set_item(name, capture::to_py(py, c)?)?,
            None => d.set_item(name, py.None())?,
        }
    }
    d.set_item(
        "total_std_error",
        out.total_std_error.map(|v| PyArray1::from_vec(py, v)),
    )?;
    let s = &out.stats;
    let stats = PyDict::new(py);
    stats.set_item("shadow_rays", s.shadow_rays)?;
    stats.set_item("continuation_rays", s.continuation_rays)?;
    stats.set_item("depth_map_decisions", s.depth_map_decisions)?;
    stats.set_item("paths", s.paths)?;
    stats.set_item("seconds", s.seconds)?;
    stats.set_item("bvh_seconds", s.bvh_seconds)?;
    stats.set_item("energy_binned", s.energy_binned)?;
    stats.set_item("energy_out_of_window", s.energy_out_of_window)?;
    stats.set_item("energy_before_window", s.energy_before_window)?;
    stats.set_item("energy_after_window", s.energy_after_window)?;
    stats.set_item("hidden_triangles", s.hidden_triangles)?;
    stats.set_item("bvh_triangles", s.bvh_triangles)?;
    stats.set_item("threads", job.settings.threads)?;
    stats.set_item("seed", job.settings.seed)?;
    stats.set_item("method", format!("{:?}", job.settings.method))?;
    d.set_item("stats", stats)?;
    d.set_item("notes", notes)?;
    Ok(d)
}

fn method_of(name: &str) -> Result<Method, BindError> {
    Ok(match name {
        "bp" => Method::Bp,
        "fbp" => Method::Fbp,
        "lct" => Method::Lct,
        "fk" => Method::Fk,
        "poisson-tv" | "poisson_tv" | "ptv" => Method::PoissonTv,
        "pf" => Method::Pf,
        m => {
            return Err(invalid(format!(
                "method: expected bp, fbp, lct, fk, poisson-tv (ptv) or pf, got `{m}`"
            )))
        }
    })
}

/// `reconstruct(...)`: `nlos reconstruct`'s parameters and calibration handling, then
/// `nlos_fit::reconstruct_with_report`.
#[pyfunction]
#[pyo3(signature = (capture, method, *, resolution=None, volume=None, bins=None, snr=None, tv_lambda=None, iterations=None, bias=None, calibration=None, wavelength=None, cycles=None, progress=None))]
#[allow(clippy::too_many_arguments)]
fn reconstruct<'py>(
    py: Python<'py>,
    capture: &Dict<'py>,
    method: &str,
    resolution: Option<[usize; 3]>,
    volume: Option<[f64; 6]>,
    bins: Option<[usize; 2]>,
    snr: Option<f64>,
    tv_lambda: Option<f64>,
    iterations: Option<usize>,
    bias: Option<f64>,
    calibration: Option<(String, String)>,
    wavelength: Option<f64>,
    cycles: Option<f64>,
    progress: Option<Py<PyAny>>,
) -> PyResult<Dict<'py>> {
    let method = method_of(method)?;
    if !matches!(method, Method::Pf) && (wavelength.is_some() || cycles.is_some()) {
        return Err(invalid("wavelength and cycles apply to method pf").into());
    }
    let mut p = ReconParams::default();
    if let Some(r) = resolution {
        p.resolution = r;
    }
    if let Some(v) = volume {
        p.volume = Some(VolumeBox {
            min: [v[0], v[1], v[2]],
            max: [v[3], v[4], v[5]],
        });
    }
    p.bin_range = bins;
    if let Some(s) = snr {
        p.lct_snr = s;
    }
    // As the CLI: λ by cross-validation unless given.
    match tv_lambda {
        None => p.lambda_rule = LambdaRule::CrossValidation,
        Some(l) if l.is_finite() && l >= 0.0 => p.tv_lambda = l,
        Some(l) => {
            return Err(invalid(format!(
                "tv_lambda: expected None (cross-validation) or a number >= 0, got {l}"
            ))
            .into())
        }
    }
    if let Some(i) = iterations {
        p.iterations = i;
    }
    if let Some(b) = bias {
        p.bias = b;
    }
    if let Some(w) = wavelength {
        p.phasor.wavelength_m = Some(w);
    }
    if let Some(c) = cycles {
        p.phasor.cycles = c;
    }
    let mut cap = capture::from_py(capture)?;
    let mut notes = Vec::new();
    let mut gain_mean = None;
    if let Some((json, name)) = calibration {
        let cal = scene::calibration(&json, &name)?;
        nlos_calib::apply::apply_to_capture(&cal, &mut cap).map_err(|source| BindError::Calib {
            what: format!("applying {name} to the capture"),
            source,
        })?;
        p.jitter = Some(cal.jitter);
        if bias.is_none() {
            p.bias = cal.bias_per_bin;
        }
        // Eq. S14's Γ(s): the linear methods get a gain-flattened capture; Poisson-TV keeps
        // the counts as measured (rescaled counts are no longer Poisson, Eq. S18).
        if matches!(method, Method::PoissonTv) {
            notes.push(
                "Poisson-TV fits the counts as measured: the calibration's Γ map is not applied"
                    .to_string(),
            );
        } else {
            match nlos_calib::apply::flatten_gain(&cal, &mut cap) {
                Ok(mean) => {
                    gain_mean = Some(mean);
                    notes.push(format!(
                        "Γ map applied: each transient divided by Γ(s)/{mean:.4e}"
                    ));
                }
                Err(e) => notes.push(e),
            }
        }
    }
    // As the CLI: without `bins`, the time window comes from the data (after the
    // direct return, to where the signal ends; nlos_fit::window).
    if bins.is_none() {
        if let Some(w) = nlos_fit::window::signal_window(&cap) {
            p.bin_range = Some(w.bins);
            notes.push(format!(
                "time window: bins {}..{} of {}, chosen from the data (bins overrides)",
                w.bins[0], w.bins[1], cap.time.bins
            ));
        }
    }
    let bar = Progress::new(progress);
    let t0 = std::time::Instant::now();
    let (vol, report) = py
        .detach(|| nlos_fit::reconstruct_with_report(&cap, method, &p, &|d, t| bar.report(d, t)))
        .map_err(|source| BindError::Fit {
            method: method.name(),
            source,
        })?;
    bar.finish()?;
    let seconds = t0.elapsed().as_secs_f64();

    let d = PyDict::new(py);
    d.set_item("method", method.name())?;
    d.set_item("bbox_min", vol.bbox.min.to_vec())?;
    d.set_item("bbox_max", vol.bbox.max.to_vec())?;
    d.set_item("seconds", seconds)?;
    d.set_item("gamma_flattened_mean", gain_mean)?;
    d.set_item("notes", notes)?;
    d.set_item("params", json_text(&p, "the parameters")?)?;
    match &report {
        Some(r) => {
            let rd = PyDict::new(py);
            rd.set_item("objective", PyArray1::from_vec(py, r.objective.clone()))?;
            rd.set_item("iterations", r.iterations)?;
            rd.set_item("converged", r.converged)?;
            rd.set_item("lipschitz", r.lipschitz)?;
            rd.set_item("tv_lambda", r.lambda)?;
            let search: Vec<(f64, f64)> = r
                .lambda_search
                .iter()
                .map(|t| (t.lambda, t.heldout_deviance))
                .collect();
            rd.set_item("lambda_search", search)?;
            d.set_item("report", rd)?;
        }
        None => d.set_item("report", py.None())?,
    }
    for (name, proj) in [
        ("front", Projection::Front),
        ("side", Projection::Side),
        ("top", Projection::Top),
    ] {
        let img = vol.mip(proj);
        d.set_item(
            name,
            PyArray1::from_vec(py, img.data).reshape([img.rows, img.cols])?,
        )?;
    }
    let depth = vol.depth_map(0.1);
    d.set_item(
        "depth",
        PyArray1::from_vec(py, depth.data).reshape([depth.rows, depth.cols])?,
    )?;
    let [nx, ny, nz] = vol.dims;
    d.set_item(
        "volume",
        PyArray1::from_vec(py, vol.data).reshape([nx, ny, nz])?,
    )?;
    Ok(d)
}

/// `fit(...)`: `nlos fit` — the hidden surface and the instrument fitted with the full
/// forward model (nlos_fit::surface), returned as the scene's files and the report.
#[pyfunction]
#[pyo3(signature = (capture, *, bins=None, resolution=None, levels=None, iterations=None, fit_lambda=None, fixed_jitter=false, material="lambertian", beam_radius_m=None, uniform_gain=false, progress=None))]
#[allow(clippy::too_many_arguments)]
fn fit<'py>(
    py: Python<'py>,
    capture: &Dict<'py>,
    bins: Option<[usize; 2]>,
    resolution: Option<[usize; 2]>,
    levels: Option<usize>,
    iterations: Option<usize>,
    fit_lambda: Option<f64>,
    fixed_jitter: bool,
    material: &str,
    beam_radius_m: Option<f64>,
    uniform_gain: bool,
    progress: Option<Py<PyAny>>,
) -> PyResult<Dict<'py>> {
    use nlos_fit::surface::{
        default_beam_radius, fit_capture_choosing, report_json, scene_files, CaptureFitOptions,
        FitSettings, LambdaChoice, SurfaceMaterial,
    };
    let cap = capture::from_py(capture)?;
    let mut settings = FitSettings::default();
    if let Some(r) = resolution {
        if r[0] == 0 || r[1] == 0 || r[0] > 1024 || r[1] > 1024 {
            return Err(invalid(format!(
                "resolution: expected two cell counts in 1..=1024, got {r:?}"
            ))
            .into());
        }
        settings.resolution = r;
    }
    if let Some(l) = levels {
        if l == 0 || l > 8 {
            return Err(invalid(format!("levels: expected 1..=8, got {l}")).into());
        }
        settings.levels = l;
    }
    if let Some(i) = iterations {
        if i == 0 {
            return Err(invalid("iterations: expected at least 1").into());
        }
        settings.iterations = i;
    }
    settings.lambda = match fit_lambda {
        None => LambdaChoice::Discrepancy,
        Some(l) if l.is_finite() && l >= 0.0 => LambdaChoice::Fixed(l),
        Some(l) => {
            return Err(invalid(format!("lam: expected 'auto' or a number >= 0, got {l}")).into())
        }
    };
    settings.fit_jitter = !fixed_jitter;
    if let Some(b) = bins {
        if b[0] >= b[1] || b[1] > cap.time.bins {
            return Err(invalid(format!(
                "bins ({}, {}): expected FIRST < END <= {} (the capture's bins; END is excluded)",
                b[0], b[1], cap.time.bins
            ))
            .into());
        }
    }
    let opts = CaptureFitOptions {
        window: bins,
        uniform_gain,
        settings,
        ..CaptureFitOptions::default()
    };
    if let Some(r) = beam_radius_m {
        if !(r.is_finite() && r > 0.0) {
            return Err(invalid(format!(
                "beam_radius_m: expected a radius in metres > 0, got {r}"
            ))
            .into());
        }
    }
    let retro = SurfaceMaterial::Retroreflector {
        beam_radius_m: beam_radius_m.unwrap_or_else(|| default_beam_radius(&cap)),
    };
    let materials = match material {
        "lambertian" => vec![SurfaceMaterial::Lambertian],
        "retroreflective" => vec![retro],
        "auto" => vec![SurfaceMaterial::Lambertian, retro],
        other => {
            return Err(invalid(format!(
                "material: expected 'lambertian', 'retroreflective' or 'auto', got {other:?}"
            ))
            .into())
        }
    };
    let bar = Progress::new(progress);
    let t0 = std::time::Instant::now();
    let fitted = py
        .detach(|| {
            fit_capture_choosing(
                &cap,
                &opts,
                &materials,
                &|d, t| bar.report(d, t),
                &mut |_| {},
            )
        })
        .map_err(|source| BindError::Fit {
            method: "surface fit",
            source,
        })?;
    bar.finish()?;
    let seconds = t0.elapsed().as_secs_f64();
    let files = scene_files(&cap, &fitted).map_err(|source| BindError::Fit {
        method: "surface fit",
        source,
    })?;
    let hf = &fitted.result.field;
    let d = PyDict::new(py);
    d.set_item("scene_json", files.scene)?;
    d.set_item("files", files.files)?;
    d.set_item(
        "report_json",
        json_text(&report_json(&fitted), "the report")?,
    )?;
    d.set_item("seconds", seconds)?;
    let depth: Vec<f64> = (0..hf.n_cells())
        .map(|c| {
            hf.cell_triangles(c)[0]
                .iter()
                .map(|&n| hf.depth[n])
                .sum::<f64>()
                / 3.0
        })
        .collect();
    d.set_item("depth", array2(py, depth, hf.nx)?)?;
    d.set_item("albedo", array2(py, hf.albedo.clone(), hf.nx)?)?;
    d.set_item(
        "extent",
        vec![
            hf.x0,
            hf.x0 + hf.nx as f64 * hf.dx,
            hf.y0,
            hf.y0 + hf.ny as f64 * hf.dy,
        ],
    )?;
    Ok(d)
}

/// `calibrate(...)`: `nlos calibrate` (wall pose, time zero, jitter, Γ) as JSON text.
#[pyfunction]
#[pyo3(signature = (direct, *, gamma_scale=1.0, voltages=None, galvo=None))]
fn calibrate(
    py: Python<'_>,
    direct: &Dict<'_>,
    gamma_scale: f64,
    voltages: Option<PyReadonlyArray2<'_, f64>>,
    galvo: Option<String>,
) -> PyResult<String> {
    let cap = capture::from_py(direct)?;
    let opts = nlos_calib::CalibrateOptions {
        gamma_scale,
        ..Default::default()
    };
    let (o, d) = (cap.laser_origin, cap.sensor_origin);
    let volts: Option<Vec<[f64; 2]>> = match &voltages {
        Some(v) if v.shape()[1] == 2 => Some(
            v.as_array()
                .rows()
                .into_iter()
                .map(|r| [r[0], r[1]])
                .collect(),
        ),
        Some(v) => {
            return Err(invalid(format!(
                "voltages: expected shape (N, 2) (Vx, Vy per transient), got {:?}",
                v.shape()
            ))
            .into())
        }
        None => None,
    };
    let galvo: Option<nlos_calib::GalvoModel> = match galvo {
        Some(g) => {
            let m: nlos_calib::GalvoModel = serde_json::from_str(&g).map_err(|e| {
                invalid(format!("galvo: expected {{\"beta\": [[b00, b01], [b10, b11]], \"epsilon\": [e0, e1]}}: {e}"))
            })?;
            m.validate().map_err(|source| BindError::Calib {
                what: "galvo model".into(),
                source,
            })?;
            Some(m)
        }
        None => None,
    };
    let cal = py
        .detach(|| match (&volts, &galvo) {
            (Some(v), Some(g)) => nlos_calib::calibrate_voltages(&cap, v, g, o, d, &opts),
            (None, None) => nlos_calib::calibrate(&cap, o, d, &opts),
            _ => Err(nlos_calib::CalibError::InvalidInput {
                what: "calibrate",
                detail: "voltages and galvo go together".into(),
            }),
        })
        .map_err(|source| BindError::Calib {
            what: "calibrating from the direct returns".into(),
            source,
        })?;
    Ok(cal.to_json().map_err(|source| BindError::Calib {
        what: "calibration to JSON".into(),
        source,
    })?)
}

/// `compare(a, b, counts)`: `nlos compare`'s metrics (a rebinned onto b's time axis).
#[pyfunction]
#[pyo3(signature = (a, b, counts="auto"))]
fn compare(py: Python<'_>, a: &Dict<'_>, b: &Dict<'_>, counts: &str) -> PyResult<String> {
    let a = capture::from_py(a)?;
    let b = capture::from_py(b)?;
    let is_counts = |c: &Capture| c.data.iter().all(|v| v.fract() == 0.0 && *v >= 0.0);
    let side = match counts {
        "a" => CountsSide::A,
        "b" => CountsSide::B,
        "none" => CountsSide::None,
        "auto" => match (is_counts(&a), is_counts(&b)) {
            (true, false) => CountsSide::A,
            (false, true) => CountsSide::B,
            _ => CountsSide::None,
        },
        o => return Err(invalid(format!("counts: expected auto, a, b or none, got `{o}`")).into()),
    };
    let cmp = py
        .detach(|| nlos_core::compare::compare(&a, &b, side))
        .map_err(|e| BindError::Compare(format!("a vs b: {e}")))?;
    Ok(json_text(&cmp, "the comparison")?)
}

/// `diagnose(...)`: `nlos diagnose` (render the scene once, or take a nominal capture;
/// locate, explain, refit).
#[pyfunction]
#[pyo3(signature = (measured, *, scene_path=None, scene_json=None, base_dir=None, nominal=None, calibration=None, bins=None, fit_time_zero=false, geometry=false, cell_size=0.1, interreflection_samples=None, alpha=0.01, bootstrap=400, max_effects=4, bic_threshold=10.0, seed=0, response=None, progress=None))]
#[allow(clippy::too_many_arguments)]
fn diagnose<'py>(
    py: Python<'py>,
    measured: &Dict<'py>,
    scene_path: Option<PathBuf>,
    scene_json: Option<String>,
    base_dir: Option<PathBuf>,
    nominal: Option<Dict<'py>>,
    calibration: Option<(String, String)>,
    bins: Option<[usize; 2]>,
    fit_time_zero: bool,
    geometry: bool,
    cell_size: f64,
    interreflection_samples: Option<u64>,
    alpha: f64,
    bootstrap: usize,
    max_effects: usize,
    bic_threshold: f64,
    seed: u64,
    response: Option<(Vec<f64>, f64)>,
    progress: Option<Py<PyAny>>,
) -> PyResult<Dict<'py>> {
    use nlos_diagnose::{BasisOptions, DiagnoseOptions, GeometryBasis, LocateOptions, Problem};
    if !(alpha > 0.0 && alpha < 1.0) {
        return Err(invalid(format!("alpha must be in (0, 1), got {alpha}")).into());
    }
    if bootstrap < 20 {
        return Err(invalid(format!(
            "bootstrap needs at least 20 draws, got {bootstrap}"
        ))
        .into());
    }
    let source = match (scene_path, scene_json, &nominal) {
        (None, None, Some(_)) => None,
        (p, j, None) if p.is_some() || j.is_some() => Some(scene_source(p, j, base_dir)?),
        _ => return Err(invalid("give a scene or a nominal capture (one of them)").into()),
    };
    if geometry && source.is_none() {
        return Err(
            invalid("geometry needs a scene: it renders components of the scene itself").into(),
        );
    }
    let mut meas = capture::from_py(measured)?;
    let raw = meas.clone();
    let cal = load_calibration(calibration.clone())?;
    let cal_name = calibration.map(|(_, n)| n).unwrap_or_default();
    let calib_err = |what: String| move |source| BindError::Calib { what, source };
    if let Some(c) = &cal {
        nlos_calib::apply::apply_to_capture(c, &mut meas).map_err(calib_err(format!(
            "calibration {cal_name} on the measurement"
        )))?;
    }
    let nominal_cap = nominal.as_ref().map(capture::from_py).transpose()?;
    let bar = Progress::new(progress);
    let mut notes = Vec::new();
    let sim_name;
    let (nom, basis) = match (&source, nominal_cap) {
        (Some(src), _) => {
            sim_name = src.name();
            let job = scene::load_job(src, cal.as_ref(), &mut notes)?;
            let out = py
                .detach(|| nlos_render::render(&job, &|d, t| bar.report(d, t)))
                .map_err(|source| BindError::Render {
                    what: src.name(),
                    source,
                })?;
            let basis = if geometry {
                let opts = BasisOptions {
                    cell_size_m: cell_size,
                    interreflection_samples,
                    ..Default::default()
                };
                let b = py
                    .detach(|| GeometryBasis::render(&job, &opts, &|d, t| bar.report(d, t)))
                    .map_err(|source| BindError::Diagnose {
                        what: format!("geometry components of {}", src.name()),
                        source,
                    })?;
                Some(b.rebinned(&job.setup.time, &meas.time))
            } else {
                None
            };
            (out.expected, basis)
        }
        (None, Some(mut n)) => {
            sim_name = "<nominal>".to_string();
            if let Some(c) = &cal {
                // The nominal is of the same scan: its points move with the measured ones
                // (its time labels stay: a render's bins are in true path already).
                nlos_core::compare::check_same_geometry(&n, &raw, 1e-3)
                    .map_err(|e| invalid(format!("nominal against measured: {e}")))?;
                let time = n.time;
                nlos_calib::apply::apply_to_capture(c, &mut n)
                    .map_err(calib_err(format!("calibration {cal_name} on the nominal")))?;
                n.time = time;
            }
            (n, None)
        }
        (None, None) => return Err(invalid("give a scene or a nominal capture").into()),
    };
    let dg = |what: &str| {
        let what = what.to_string();
        move |source| BindError::Diagnose { what, source }
    };
    let mut p = Problem::from_captures(&nom, &meas)
        .map_err(dg(&format!("{sim_name} against the measurement")))?;
    if let Some(b) = basis {
        p = p.with_geometry(b).map_err(dg("geometry"))?;
    }
    if let Some([a, z]) = bins {
        p = p.crop(a, z).map_err(dg("bins"))?;
    }
    const MAX_SAMPLES: usize = 1 << 22;
    if p.y.len() > MAX_SAMPLES {
        return Err(invalid(format!(
            "{} transients x {} bins = {} samples; the fit handles at most {MAX_SAMPLES}: choose a time window with bins",
            p.n, p.bins, p.y.len()
        ))
        .into());
    }
    if let Some((curve, bin_ps)) = &response {
        p = p.with_response(curve, *bin_ps).map_err(dg("response"))?;
    }
    let opts = DiagnoseOptions {
        fit_time_zero,
        bic_threshold,
        max_effects,
        locate: LocateOptions {
            bootstrap,
            alpha,
            seed,
            ..Default::default()
        },
        ..Default::default()
    };
    let (d, before, after) = py
        .detach(|| nlos_diagnose::diagnose(&p, &opts, &|a, b| bar.report(a, b)))
        .map_err(dg("diagnosing"))?;
    bar.finish()?;
    let mut text = nlos_diagnose::report::text_report(&d, &sim_name, "<measured>");
    let cal_report = cal.as_ref().map(|c| {
        let u = nlos_diagnose::report::CalibrationUncertainty {
            normal_sigma_deg: c.wall.normal_sigma_deg,
            offset_sigma_m: c.wall.offset_sigma_m,
            time_zero_sigma_m: c.time_zero_sigma_m,
            pose_chi2_per_dof: c.wall.chi2_per_dof,
            delays: nlos_calib::apply::delay_uncertainty(c, &meas, &p.xy).map(|u| {
                nlos_diagnose::report::DelaySigma {
                    time_zero_ps: u.time_zero_ps,
                    d_x_ps: u.d_x_ps,
                    d_y_ps: u.d_y_ps,
                    rms_ps: u.rms_ps,
                }
            }),
        };
        nlos_diagnose::report::calibration_report(&u, &d)
    });
    if let Some((t, _)) = &cal_report {
        text.push_str(t);
    }
    let out = PyDict::new(py);
    out.set_item("diagnosis", json_text(&d, "the diagnosis")?)?;
    out.set_item(
        "calibration_uncertainty",
        cal_report.map(|(_, j)| j.to_string()),
    )?;
    out.set_item("text", text)?;
    out.set_item("notes", notes)?;
    out.set_item("bin_ps", p.bin_ps)?;
    out.set_item("t_start_ps", p.t_start_ps)?;
    out.set_item("measured", array2(py, p.y.clone(), p.n)?)?;
    out.set_item("nominal", array2(py, p.base.clone(), p.n)?)?;
    out.set_item("fit_before", array2(py, before.mu, p.n)?)?;
    out.set_item("fit_after", array2(py, after.mu, p.n)?)?;
    // The nominal as a capture on the problem's (possibly cropped) axis, for plotting.
    let mut nom_cap = nom;
    nom_cap.time = TimeAxis {
        bins: p.bins,
        t_start_m: p.t_start_ps * M_PER_PS,
        ..nom_cap.time
    };
    nom_cap.data = p.base.iter().map(|&v| v as f32).collect();
    nom_cap.scene_info = None;
    out.set_item("nominal_capture", capture::to_py(py, nom_cap)?)?;
    Ok(out)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("NlosError", py.get_type::<error::NlosError>())?;
    m.add("FileError", py.get_type::<error::FileError>())?;
    m.add("SceneError", py.get_type::<error::SceneError>())?;
    m.add("RenderError", py.get_type::<error::RenderError>())?;
    m.add("ReconstructError", py.get_type::<error::ReconstructError>())?;
    m.add("CalibrationError", py.get_type::<error::CalibrationError>())?;
    m.add("DiagnoseError", py.get_type::<error::DiagnoseError>())?;
    m.add("CompareError", py.get_type::<error::CompareError>())?;
    m.add_function(wrap_pyfunction!(read_capture, m)?)?;
    m.add_function(wrap_pyfunction!(write_capture, m)?)?;
    m.add_function(wrap_pyfunction!(describe, m)?)?;
    m.add_function(wrap_pyfunction!(check_capture, m)?)?;
    m.add_function(wrap_pyfunction!(render, m)?)?;
    m.add_function(wrap_pyfunction!(reconstruct, m)?)?;
    m.add_function(wrap_pyfunction!(calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(compare, m)?)?;
    m.add_function(wrap_pyfunction!(fit, m)?)?;
    m.add_function(wrap_pyfunction!(diagnose, m)?)?;
    Ok(())
}
