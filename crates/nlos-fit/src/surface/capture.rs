//! A whole capture fitted: the start read off a reconstruction, the instrument's start from
//! the counts, [`fit_surface`], and the result written as a scene `nlos render` renders
//! (the contract of `nlos fit`).

use super::init::from_volume;
use super::model::{expected_counts, HeightField, Instrument, Problem, SurfaceMaterial};
use super::solve::{fit_surface, FitResult, FitSettings, IterLog};
use crate::{reconstruct, FitError, Method, ReconParams, WallFrame};
use glam::DVec3;
use nlos_core::{Capture, CaptureMode, JitterModel, PathTiming, M_PER_PS};

/// What [`fit_capture`] needs besides the capture.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CaptureFitOptions {
    /// Bins whose counts enter the likelihood, half-open (None: the whole axis).
    pub window: Option<[usize; 2]>,
    /// Relative gain Γ(s) per transient (Eq. S14; None: [`geometric_gain`] when the
    /// capture's sensor origin sees every sensor point, else all ones).
    pub gamma: Option<Vec<f64>>,
    /// Γ = 1 everywhere when `gamma` is None, instead of [`geometric_gain`].
    pub uniform_gain: bool,
    /// Starting timing response (None: a Gaussian of σ = max(40 ps, 1.5 bins)).
    pub jitter: Option<JitterModel>,
    /// Starting background per bin (None: estimated from the counts).
    pub bias: Option<f64>,
    pub settings: FitSettings,
}

/// A fitted capture: the result, the start it came from and how the start was made.
#[derive(Debug, Clone)]
pub struct CaptureFit {
    pub result: FitResult,
    pub start: HeightField,
    /// Which reconstruction gave the start ("lct" on confocal square grids, else "bp").
    pub start_method: &'static str,
    /// Where Γ(s) came from: "given" (the options'), "geometry" (Eq. S14) or "uniform".
    pub gain: &'static str,
    pub window: [usize; 2],
    /// The problem on the capture's bins (for residuals and exports).
    pub problem: Problem,
    /// The starting instrument (for the residuals before the fit).
    pub start_instrument: Instrument,
    /// Deviance over its expectation of the start, on the window (before the fit).
    pub start_deviance_ratio: f64,
    /// The reflectance fitted.
    pub material: SurfaceMaterial,
    /// Every material tried by [`fit_capture_choosing`] (empty for one material).
    pub material_trials: Vec<MaterialTrial>,
}

/// One material's fit in [`fit_capture_choosing`]: its goodness on the window.
#[derive(Debug, Clone, PartialEq)]
pub struct MaterialTrial {
    pub material: SurfaceMaterial,
    pub deviance: f64,
    pub deviance_ratio: f64,
    pub chi2_per_dof: f64,
    pub lambda: f64,
    /// Vuong's z of this fit against the first (default) material's: > 1.96 when it is
    /// significantly closer to the counts (None for the first).
    pub vuong_z: Option<f64>,
}

/// The name `nlos fit --material` and fit.json use: `lambertian` or `retroreflective`.
pub fn material_name(m: SurfaceMaterial) -> &'static str {
    match m {
        SurfaceMaterial::Lambertian => "lambertian",
        SurfaceMaterial::Retroreflector { .. } => "retroreflective",
    }
}

/// The beam radius a retroreflector fit of `cap` uses when none is given: 1 cm, or 5 %
/// more than the largest laser-spot-to-sensor-point distance of its transients when that
/// is larger, so every transient lies within the beam (in a confocal scan the radius
/// only scales the return, which the fitted scale K absorbs).
pub fn default_beam_radius(cap: &Capture) -> f64 {
    let far = (0..cap.n_transients())
        .map(|k| {
            let (l, s) = cap.pair(k);
            (cap.sensors.points[s] - cap.lasers.points[l]).length()
        })
        .fold(0.0, f64::max);
    (1.05 * far).max(0.01)
}

/// [`fit_capture`] once per material of `materials`, the first being the default. Another
/// material replaces the default only when its likelihood is higher by more than chance
/// allows: Vuong's test for non-nested models with the same number of parameters,
/// z = Σᵢ dᵢ / √(Σᵢ (dᵢ − d̄)²) over the window's bins, dᵢ the difference of the two
/// fits' Poisson log-likelihoods of bin i; the best material with z > 1.96 (95 %, one
/// model significantly closer to the data) is kept, else the default. Every trial is
/// recorded in [`CaptureFit::material_trials`]. Progress runs over all the fits.
pub fn fit_capture_choosing(
    cap: &Capture,
    opts: &CaptureFitOptions,
    materials: &[SurfaceMaterial],
    progress: &(dyn Fn(u64, u64) + Sync),
    log: &mut dyn FnMut(&IterLog),
) -> Result<CaptureFit, FitError> {
    let n = materials.len() as u64;
    let mut fits = Vec::new();
    for (i, &m) in materials.iter().enumerate() {
        let mut o = opts.clone();
        o.settings.material = m;
        let i = i as u64;
        fits.push(fit_capture(
            cap,
            &o,
            &|d, t| progress(i * t + d, n * t),
            log,
        )?);
    }
    if fits.len() < 2 {
        return fits.pop().ok_or_else(|| FitError::Param {
            name: "material",
            why: "no material to fit".into(),
        });
    }
    let mus: Vec<Vec<f64>> = fits.iter().map(fitted_counts).collect();
    let p = &fits[0].problem;
    let mut trials = Vec::new();
    let mut best = (0usize, 0.0f64);
    for (i, f) in fits.iter().enumerate() {
        let r = &f.result;
        let z = (i > 0).then(|| vuong_z(p, &mus[i], &mus[0]));
        if let Some(z) = z {
            if z > 1.96 && r.deviance < fits[best.0].result.deviance {
                best = (i, z);
            }
        }
        trials.push(MaterialTrial {
            material: f.material,
            deviance: r.deviance,
            deviance_ratio: r.deviance_ratio,
            chi2_per_dof: r.chi2_per_dof,
            lambda: r.lambda,
            vuong_z: z,
        });
    }
    let mut chosen = fits.swap_remove(best.0);
    chosen.material_trials = trials;
    Ok(chosen)
}

/// The expected counts of a fit (the full axis per transient, as [`expected_counts`]).
pub fn fitted_counts(fit: &CaptureFit) -> Vec<f64> {
    let r = &fit.result;
    let inst = Instrument::new(
        r.instrument.scale,
        r.instrument.t0_m,
        r.instrument.bias,
        r.instrument.jitter.as_ref(),
        fit.problem.bin_m,
    );
    expected_counts(&fit.problem, &r.field, fit.material, &inst)
}

/// Vuong's z of model `a` against model `b` over `p`'s window: positive when `a` is
/// closer to the counts (Σ dᵢ / √Σ(dᵢ − d̄)², dᵢ = yᵢ ln(μa/μb) − (μa − μb)).
pub fn vuong_z(p: &Problem, a: &[f64], b: &[f64]) -> f64 {
    let mut d = Vec::with_capacity(p.pairs.len() * (p.window[1] - p.window[0]));
    for k in 0..p.pairs.len() {
        for bin in p.window[0]..p.window[1] {
            let i = k * p.bins + bin;
            let (ma, mb) = (a[i].max(1e-12), b[i].max(1e-12));
            d.push(p.counts[i] * (ma / mb).ln() - (ma - mb));
        }
    }
    let sum: f64 = d.iter().sum();
    let mean = sum / d.len().max(1) as f64;
    let var: f64 = d.iter().map(|x| (x - mean).powi(2)).sum();
    if var > 0.0 {
        sum / var.sqrt()
    } else {
        0.0
    }
}

/// Poisson deviance of `p`'s counts against `mu` (the full axis per transient, as
/// [`expected_counts`] returns it) over `p.window`, and its expectation under `mu`.
pub fn window_deviance(p: &Problem, mu: &[f64]) -> (f64, f64) {
    let (mut dev, mut edev) = (0.0, 0.0);
    for k in 0..p.pairs.len() {
        for b in p.window[0]..p.window[1] {
            let (y, m) = (p.counts[k * p.bins + b], mu[k * p.bins + b].max(1e-12));
            dev += nlos_core::numerics::poisson_deviance_term(y, m);
            edev += super::solve::expected_deviance(m);
        }
    }
    (dev, edev)
}

/// The background per bin a capture's counts suggest: the 10th percentile, over the
/// window's bins, of the mean count per transient (most bins of most transients carry no
/// return, so a low quantile of the bin means is the background; never below 1e-6).
pub fn background_estimate(cap: &Capture, window: [usize; 2]) -> f64 {
    let n = cap.n_transients().max(1) as f64;
    let bins = cap.time.bins;
    let mut means: Vec<f64> = (window[0]..window[1])
        .map(|b| {
            (0..cap.n_transients())
                .map(|k| f64::from(cap.data[k * bins + b]))
                .sum::<f64>()
                / n
        })
        .collect();
    means.sort_by(f64::total_cmp);
    means
        .get(means.len() / 10)
        .copied()
        .unwrap_or(0.0)
        .max(1e-6)
}

/// The relative gain of Eq. S14 per transient, Γ(s) ∝ cos θ_s,d / |d − s|² (the
/// detector at the capture's sensor origin d collecting the light of wall point s; the
/// laser side does not vary with s), scaled to mean 1. None when d does not see every
/// sensor point from in front of the wall (e.g. a capture that does not record d).
pub fn geometric_gain(cap: &Capture) -> Option<Vec<f64>> {
    let d = cap.sensor_origin;
    let per_sensor: Vec<f64> = cap
        .sensors
        .points
        .iter()
        .zip(&cap.sensors.normals)
        .map(|(&s, &n)| {
            let sd = d - s;
            let r2 = sd.length_squared();
            let cos = sd.dot(n) / r2.sqrt();
            (r2 > 1e-12 && cos > 1e-6).then(|| cos / r2)
        })
        .collect::<Option<_>>()?;
    let g: Vec<f64> = (0..cap.n_transients())
        .map(|k| per_sensor[cap.pair(k).1])
        .collect();
    let mean = g.iter().sum::<f64>() / g.len().max(1) as f64;
    (mean > 0.0 && mean.is_finite()).then(|| g.iter().map(|v| v / mean).collect())
}

/// Fits the hidden surface and the instrument to `cap` (any pattern, confocal or not).
///
/// The start is read off a reconstruction over the window (LCT on confocal square grids,
/// backprojection otherwise) with [`from_volume`]; its albedo is scaled so the model's
/// total matches the counts above the background.
pub fn fit_capture(
    cap: &Capture,
    opts: &CaptureFitOptions,
    progress: &(dyn Fn(u64, u64) + Sync),
    log: &mut dyn FnMut(&IterLog),
) -> Result<CaptureFit, FitError> {
    crate::check_capture(cap)?;
    let window = opts.window.unwrap_or([0, cap.time.bins]);
    let (gamma, gain) = match (&opts.gamma, opts.uniform_gain) {
        (Some(g), _) => (g.clone(), "given"),
        (None, false) => match geometric_gain(cap) {
            Some(g) => (g, "geometry"),
            None => (vec![1.0; cap.n_transients()], "uniform"),
        },
        (None, true) => (vec![1.0; cap.n_transients()], "uniform"),
    };
    let problem = Problem::from_capture(cap, window, gamma)?;
    let frame = WallFrame::from_capture(cap)?;
    let [nx, ny] = opts.settings.resolution;
    if nx == 0 || ny == 0 {
        return Err(FitError::Param {
            name: "resolution",
            why: format!("{nx} x {ny} cells: need at least one each way"),
        });
    }
    let square_grid = cap.mode == CaptureMode::Confocal
        && cap.sensors.grid.is_some_and(|[a, b]| a == b && a >= 2);
    let (method, start_method) = if square_grid {
        (Method::Lct, "lct")
    } else {
        (Method::Bp, "bp")
    };
    let params = ReconParams {
        resolution: [nx.max(16), ny.max(16), 64],
        bin_range: Some(window),
        ..ReconParams::default()
    };
    let vol = reconstruct(cap, method, &params, &|_, _| {})?;
    let mut start = from_volume(&vol, frame, nx, ny, 0.2);

    let jitter = opts.jitter.unwrap_or_else(|| {
        JitterModel::gaussian((1.5 * cap.time.bin_width_m / M_PER_PS).max(40.0))
    });
    let bias = opts
        .bias
        .unwrap_or_else(|| background_estimate(cap, window));
    let inst = Instrument::new(1.0, 0.0, bias, Some(&jitter), problem.bin_m);
    // Albedo scale: the model's total over the window against the counts above the
    // background.
    let mu = expected_counts(
        &problem,
        &start,
        opts.settings.material,
        &Instrument {
            bias: 0.0,
            ..inst.clone()
        },
    );
    let bins = problem.bins;
    let (mut model_total, mut signal) = (0.0, 0.0);
    for k in 0..problem.pairs.len() {
        for b in window[0]..window[1] {
            model_total += mu[k * bins + b];
            signal += problem.counts[k * bins + b] - bias;
        }
    }
    if model_total.is_nan() || model_total <= 0.0 || signal.is_nan() || signal <= 0.0 {
        return Err(FitError::Capture(format!(
            "no signal above the background ({bias:.3e} counts per bin) in bins {}..{}: \
             nothing to fit (choose the window with the returns)",
            window[0], window[1]
        )));
    }
    let f = signal / model_total;
    start.albedo.iter_mut().for_each(|a| *a *= f);
    let (dev0, edev0) = window_deviance(
        &problem,
        &expected_counts(&problem, &start, opts.settings.material, &inst),
    );
    let result = fit_surface(
        &problem,
        &start,
        &inst,
        Some(jitter),
        &opts.settings,
        progress,
        log,
    )?;
    Ok(CaptureFit {
        result,
        start,
        start_method,
        gain,
        window,
        problem,
        start_instrument: inst,
        start_deviance_ratio: dev0 / edev0.max(1e-300),
        material: opts.settings.material,
        material_trials: Vec::new(),
    })
}

/// The fit's numbers as JSON (what `nlos fit` writes into fit.json, less the run's
/// paths and times): goodness on the window, λ, iterations, the start, the surface's
/// cells and the instrument with its 1σ (null where not known, `on_bound` listed).
pub fn report_json(fit: &CaptureFit) -> serde_json::Value {
    let r = &fit.result;
    let beam = match fit.material {
        SurfaceMaterial::Retroreflector { beam_radius_m } => Some(beam_radius_m),
        SurfaceMaterial::Lambertian => None,
    };
    let trials: Vec<serde_json::Value> = fit
        .material_trials
        .iter()
        .map(|t| {
            serde_json::json!({
                "material": material_name(t.material),
                "deviance": t.deviance,
                "deviance_ratio": t.deviance_ratio,
                "chi2_per_dof": t.chi2_per_dof,
                "lambda": t.lambda,
                "vuong_z_against_first": t.vuong_z,
                "chosen": t.material == fit.material,
            })
        })
        .collect();
    let i = &r.instrument;
    let ps = nlos_core::M_PER_PS;
    serde_json::json!({
        "window": fit.window,
        "window_end_inclusive": false,
        "chi2_per_dof": r.chi2_per_dof,
        "dof": r.dof,
        "deviance": r.deviance,
        "expected_deviance": r.expected_deviance,
        "deviance_ratio": r.deviance_ratio,
        "start_deviance_ratio": fit.start_deviance_ratio,
        "lambda": r.lambda,
        "iterations": r.iterations,
        "start": fit.start_method,
        "gain": fit.gain,
        "surface": {
            "representation": "height field over the wall frame, two triangles per cell",
            "cells": [r.field.nx, r.field.ny],
            "cell_m": [r.field.dx, r.field.dy],
            "origin_m": [r.field.x0, r.field.y0],
            "material": material_name(fit.material),
            "beam_radius_m": beam,
        },
        "material_trials": trials,
        "instrument": {
            "scale": i.scale,
            "sigma_scale": i.sigma_scale,
            "time_zero_ps": i.t0_m / ps,
            "sigma_time_zero_ps": i.sigma_t0_m.map(|s| s / ps),
            "bias_per_bin": i.bias,
            "sigma_bias_per_bin": i.sigma_bias,
            "jitter": i.jitter.map(|j| serde_json::json!({
                "sigma_ps": j.sigma_ps, "mu_ps": j.mu_ps, "kappa0_ps": j.kappa0_ps,
                "kappa1": j.kappa1, "gamma": j.gamma,
            })),
            "sigma_jitter": i.sigma_jitter,
            "on_bound": i.on_bound,
        },
    })
}

/// The files of a fitted scene: the scene (JSON text), the surface mesh (OBJ text) and the
/// point files it names, each as (file name, text).
#[derive(Debug, Clone, PartialEq)]
pub struct SceneFiles {
    pub scene: String,
    pub files: Vec<(String, String)>,
}

/// The fitted scene as files a scene loader reads: the height field as `surface.obj` with
/// one albedo factor per triangle (`face_albedo`), the capture's scan points, device
/// origins and bins, Γ(s) as a map of K·Γ·max albedo, the fitted background and timing
/// response, and time zero as the time axis' start (a measured path is the true path
/// plus t0, so the scene's axis starts t0 earlier). The render method is the
/// deterministic integrator with the fit's tolerances, so `nlos render` of the scene is
/// the fit's own model (with visibility, which the fit leaves out).
pub fn scene_files(cap: &Capture, fit: &CaptureFit) -> Result<SceneFiles, FitError> {
    let r = &fit.result;
    let tol = fit.problem.tolerance;
    // The renderer's material for the fit's (albedo 1: face_albedo carries each cell's).
    let material = match fit.material {
        SurfaceMaterial::Lambertian => serde_json::json!({"type": "lambertian", "albedo": 1.0}),
        SurfaceMaterial::Retroreflector { beam_radius_m } => serde_json::json!({
            "type": "corner_cube", "albedo": 1.0, "beam_radius_m": beam_radius_m,
        }),
    };
    let hf = &r.field;
    let (verts, faces, albedo) = hf.world_mesh();
    let amax = albedo.iter().cloned().fold(0.0, f64::max);
    if !(amax > 0.0 && amax.is_finite()) {
        return Err(FitError::Capture(format!(
            "the fitted albedo is {amax}: no surface to write"
        )));
    }
    let mut obj = format!(
        "# nlos fit: {} x {} cells height field, {} triangles (albedo per triangle in the scene's face_albedo)\n",
        hf.nx,
        hf.ny,
        faces.len()
    );
    for v in &verts {
        obj.push_str(&format!("v {:.9} {:.9} {:.9}\n", v.x, v.y, v.z));
    }
    for f in &faces {
        obj.push_str(&format!("f {} {} {}\n", f[0] + 1, f[1] + 1, f[2] + 1));
    }
    let face_albedo: Vec<f64> = albedo.iter().map(|a| (a / amax).clamp(0.0, 1.0)).collect();
    let csv = |pts: &[DVec3]| {
        let mut s = String::from("x,y,z\n");
        for p in pts {
            s.push_str(&format!("{:.12},{:.12},{:.12}\n", p.x, p.y, p.z));
        }
        s
    };
    let frame = hf.frame;
    let mut half = [0.0f64; 2];
    for p in cap.sensors.points.iter().chain(&cap.lasers.points) {
        let d = *p - frame.origin;
        half = [
            half[0].max(d.dot(frame.u).abs()),
            half[1].max(d.dot(frame.v).abs()),
        ];
    }
    let v3 = |v: DVec3| [v.x, v.y, v.z];
    let mut files = vec![("surface.obj".to_string(), obj)];
    let capture = match cap.mode {
        CaptureMode::Confocal => {
            files.push(("scan_points.csv".into(), csv(&cap.sensors.points)));
            serde_json::json!({
                "mode": "confocal",
                "laser_origin": v3(cap.laser_origin),
                "sensor_origin": v3(cap.sensor_origin),
                "scan": {"type": "file", "path": "scan_points.csv"},
            })
        }
        CaptureMode::SingleLaser => {
            files.push(("sensor_points.csv".into(), csv(&cap.sensors.points)));
            serde_json::json!({
                "mode": "single_laser",
                "laser_origin": v3(cap.laser_origin),
                "sensor_origin": v3(cap.sensor_origin),
                "laser_point": v3(cap.lasers.points[0]),
                "sensors": {"type": "file", "path": "sensor_points.csv"},
            })
        }
        CaptureMode::Exhaustive => {
            files.push(("laser_points.csv".into(), csv(&cap.lasers.points)));
            files.push(("sensor_points.csv".into(), csv(&cap.sensors.points)));
            serde_json::json!({
                "mode": "exhaustive",
                "laser_origin": v3(cap.laser_origin),
                "sensor_origin": v3(cap.sensor_origin),
                "lasers": {"type": "file", "path": "laser_points.csv"},
                "sensors": {"type": "file", "path": "sensor_points.csv"},
            })
        }
    };
    let inst = &r.instrument;
    // Γ per sensor point: the problem's gain is per transient; for an exhaustive capture
    // it must not vary with the laser point to be a sensor map.
    let ns = cap.sensors.len();
    let per_transient = &fit.problem.gamma;
    let mut map = vec![0.0; ns];
    for (k, g) in per_transient.iter().enumerate() {
        let s = k % ns;
        if k >= ns && (map[s] - g).abs() > 1e-12 * g.abs().max(1.0) {
            return Err(FitError::Param {
                name: "gamma",
                why: "varies with the laser point: not a map over sensor points".into(),
            });
        }
        map[s] = *g;
    }
    let gamma_map: Vec<f64> = map.iter().map(|g| g * inst.scale * amax).collect();
    let t = cap.time;
    let jitter = inst.jitter.map(|j| {
        serde_json::json!({
            "sigma_ps": j.sigma_ps, "mu_ps": j.mu_ps, "kappa0_ps": j.kappa0_ps,
            "kappa1": j.kappa1, "gamma": j.gamma,
        })
    });
    let scene = serde_json::json!({
        "description": format!(
            "fitted by nlos fit: a {} x {} height field ({} triangles), chi2/dof {:.4}, \
             deviance ratio {:.4} on bins {}..{}",
            hf.nx, hf.ny, faces.len(), r.chi2_per_dof, r.deviance_ratio, fit.window[0], fit.window[1]
        ),
        "wall": {
            "center": v3(frame.origin),
            "normal": v3(frame.n),
            "u_axis": v3(frame.u),
            "size_m": [2.0 * half[0] + 0.2, 2.0 * half[1] + 0.2],
            "albedo": 1.0,
        },
        "capture": capture,
        "time": {
            "bins": t.bins,
            "bin_width": {"m": t.bin_width_m},
            "start": {"m": t.t_start_m - inst.t0_m},
            "path_timing": match t.timing {
                PathTiming::ExcludeDeviceLegs => "exclude_device_legs",
                PathTiming::IncludeDeviceLegs => "include_device_legs",
            },
        },
        "gamma": {"map": gamma_map},
        "hidden": [{
            "name": "fitted surface",
            "mesh": "surface.obj",
            "material": material,
            "face_albedo": face_albedo,
        }],
        "sensor": {"jitter": jitter, "bias": inst.bias, "poisson": false},
        "render": {"method": {
            "type": "deterministic",
            "max_solid_angle_sr": tol.max_solid_angle_sr,
            "max_footprint_bins": tol.max_footprint_bins,
        }},
    });
    let scene = serde_json::to_string_pretty(&scene)
        .map_err(|e| FitError::Capture(format!("cannot write the scene: {e}")))?;
    Ok(SceneFiles { scene, files })
}
