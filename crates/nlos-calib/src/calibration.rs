//! The whole calibration from a capture of direct returns, and its serialisable
//! result (the CLI's `calibration.json`).

use crate::error::{invalid, CalibError};
use crate::gamma::{gamma_from_direct, z_max, ZMaxForm};
use crate::jitter::{fit_jitter, JitterFitOptions};
use crate::peak::{fit_peak, PeakFit, PeakOptions};
use crate::wall::{fit_wall, GalvoModel, RayObservation, WallFitOptions};
use glam::DVec3;
use nlos_core::{Capture, JitterModel, PathTiming, TimeAxis, M_PER_PS};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Options of [`calibrate`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrateOptions {
    /// The timing response used as the peak template. `None`: fitted (Eq. S19–S21) to
    /// the brightest direct-return histogram.
    #[serde(default)]
    pub jitter: Option<JitterModel>,
    #[serde(default)]
    pub peak: PeakOptions,
    #[serde(default)]
    pub wall: WallFitOptions,
    /// ρ·A_s/π, turning direct counts into Γ (Eq. S14); 1 gives a relative map.
    pub gamma_scale: f64,
}

impl Default for CalibrateOptions {
    fn default() -> Self {
        Self {
            jitter: None,
            peak: PeakOptions::default(),
            wall: WallFitOptions::default(),
            gamma_scale: 1.0,
        }
    }
}

/// The fitted relay wall: n·x + offset = 0, n towards the scanner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallPose {
    pub normal: DVec3,
    pub offset: f64,
    pub centre: DVec3,
    pub u_axis: DVec3,
    pub v_axis: DVec3,
    /// Covariance of (n_x, n_y, n_z, offset).
    pub covariance: [[f64; 4]; 4],
    pub normal_sigma_deg: f64,
    pub offset_sigma_m: f64,
    /// χ²/dof of the direct path lengths about the fitted plane.
    pub chi2_per_dof: f64,
}

/// What happened to one scan point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PointStatus {
    /// On the wall, used in the plane fit.
    Inlier,
    /// A direct return that does not lie on the fitted wall (hit something else).
    Outlier,
    /// No significant direct return.
    Missed,
}

/// Per-scan-point results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointCalibration {
    pub status: PointStatus,
    /// Measured |l−o| + |d−l| (with time zero removed) and its 1σ, metres.
    pub direct_path_m: Option<f64>,
    pub direct_path_sigma_m: Option<f64>,
    /// Arrival of the direct return on the capture's time axis, ps: measured, and as
    /// predicted by the fitted wall (also for missed points).
    pub measured_delay_ps: Option<f64>,
    pub model_delay_ps: Option<f64>,
    /// The ray's intersection with the fitted wall.
    pub wall_point: Option<DVec3>,
    /// Direct-return photons and Γ (Eq. S14); `None` when missed.
    pub direct_counts: Option<f64>,
    pub gamma: Option<f64>,
}

/// Everything the reconstruction needs to know about the set-up, as calibrated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    pub wall: WallPose,
    /// Timing response (Eq. S19–S21, ps) used for the peaks.
    pub jitter: JitterModel,
    /// Median fitted background, counts per bin (b of Eq. S18).
    pub bias_per_bin: f64,
    /// Time zero: measured path = true path + `time_zero_m` (metres of path).
    pub time_zero_m: f64,
    pub time_zero_sigma_m: f64,
    pub time_zero_ps: f64,
    /// Γ(s) per scan point (Eq. S14: direct counts × `gamma_scale` = ρA_s/π), `None`
    /// where the spot was missed; the same values as `points[k].gamma`.
    pub gamma_scale: f64,
    pub gamma_map: Vec<Option<f64>>,
    /// Eq. S17 with the area Jacobian, from the smallest inlier Γ and `bias_per_bin`.
    pub z_max_m: Option<f64>,
    pub points: Vec<PointCalibration>,
}

impl Calibration {
    pub fn to_json(&self) -> Result<String, CalibError> {
        serde_json::to_string_pretty(self)
            .map_err(|e| invalid("Calibration::to_json", e.to_string()))
    }
    pub fn from_json(s: &str) -> Result<Self, CalibError> {
        serde_json::from_str(s).map_err(|e| {
            invalid(
                "Calibration::from_json",
                format!("line {} column {}: {e}", e.line(), e.column()),
            )
        })
    }
}

/// Calibrates from a capture of direct returns: for each scan point k the transient
/// of o → l_k → d, on a time axis that includes the device legs. Only the directions
/// of the capture's laser points from `laser_origin` are used (they stand for the galvo
/// commands); the wall itself is what is measured.
pub fn calibrate(
    direct: &Capture,
    laser_origin: DVec3,
    detector_origin: DVec3,
    opts: &CalibrateOptions,
) -> Result<Calibration, CalibError> {
    let rays: Vec<DVec3> = (0..direct.n_transients())
        .map(|k| {
            let ((l, _), _) = direct.pair_points(k);
            (l - laser_origin).normalize_or_zero()
        })
        .collect();
    calibrate_capture_rays(direct, &rays, laser_origin, detector_origin, opts)
}

/// [`calibrate_rays`] on the transients of `direct`, one ray each.
fn calibrate_capture_rays(
    direct: &Capture,
    rays: &[DVec3],
    laser_origin: DVec3,
    detector_origin: DVec3,
    opts: &CalibrateOptions,
) -> Result<Calibration, CalibError> {
    let hists: Vec<&[f32]> = (0..direct.n_transients())
        .map(|k| direct.transient(k))
        .collect();
    calibrate_rays(
        rays,
        &hists,
        &direct.time,
        laser_origin,
        detector_origin,
        opts,
    )
}

/// [`calibrate`] with the beam directions from galvo voltages: scan point k (transient k
/// of `direct`) was recorded with voltages `volts[k]` = (Vx, Vy), and its ray is
/// [`GalvoModel::direction`] (θ = ε + β·V). The capture's scan points are not used; its
/// laser and detector origins must be in the galvo's frame (z along the undeflected
/// beam), which is then the frame of the calibration.
pub fn calibrate_voltages(
    direct: &Capture,
    volts: &[[f64; 2]],
    galvo: &GalvoModel,
    laser_origin: DVec3,
    detector_origin: DVec3,
    opts: &CalibrateOptions,
) -> Result<Calibration, CalibError> {
    let n = direct.n_transients();
    if volts.len() != n {
        return Err(invalid(
            "calibrate_voltages",
            format!(
                "{} voltage pairs for {n} direct-return transients: one pair per transient",
                volts.len()
            ),
        ));
    }
    let rays = galvo.directions(volts)?;
    calibrate_capture_rays(direct, &rays, laser_origin, detector_origin, opts)
}

/// [`calibrate`] for explicit beam directions (e.g. from [`crate::GalvoModel`]) and one
/// direct-return histogram per direction.
pub fn calibrate_rays(
    rays: &[DVec3],
    hists: &[&[f32]],
    time: &TimeAxis,
    laser_origin: DVec3,
    detector_origin: DVec3,
    opts: &CalibrateOptions,
) -> Result<Calibration, CalibError> {
    if time.timing != PathTiming::IncludeDeviceLegs {
        return Err(invalid(
            "calibrate",
            "the direct-return capture's time axis must include the device legs (PathTiming::IncludeDeviceLegs): the legs are what is measured",
        ));
    }
    if rays.len() != hists.len() || rays.is_empty() {
        return Err(invalid(
            "calibrate",
            format!("{} rays but {} histograms", rays.len(), hists.len()),
        ));
    }
    if let Some(h) = hists.iter().find(|h| h.len() != time.bins) {
        return Err(invalid(
            "calibrate",
            format!(
                "a histogram has {} bins, the time axis {}",
                h.len(),
                time.bins
            ),
        ));
    }
    if !(opts.gamma_scale.is_finite() && opts.gamma_scale > 0.0) {
        return Err(invalid(
            "calibrate",
            format!("gamma_scale must be positive, got {}", opts.gamma_scale),
        ));
    }
    let bin_ps = time.bin_width_ps();
    let hf: Vec<Vec<f64>> = hists
        .iter()
        .map(|h| h.iter().map(|&v| v as f64).collect())
        .collect();
    let jitter = match opts.jitter {
        Some(j) => {
            j.validate()?;
            j
        }
        None => {
            let (k, _) = hf
                .iter()
                .enumerate()
                .map(|(k, h)| (k, h.iter().sum::<f64>()))
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap_or((0, 0.0));
            let f = fit_jitter(
                &hf[k],
                bin_ps,
                &JitterFitOptions {
                    alternatives: false,
                    ..Default::default()
                },
            )?;
            f.model
        }
    };
    let peaks: Vec<Result<Option<PeakFit>, CalibError>> = hf
        .par_iter()
        .map(|h| fit_peak(h, &jitter, bin_ps, &opts.peak))
        .collect();
    let mut fits = Vec::with_capacity(peaks.len());
    for p in peaks {
        fits.push(p?);
    }
    let obs: Vec<RayObservation> = rays
        .iter()
        .zip(&fits)
        .map(|(&dir, f)| match f {
            Some(p) => RayObservation {
                dir,
                path_m: time.t_start_m + p.bin_coord * time.bin_width_m,
                sigma_m: p.std_err_bins * time.bin_width_m,
            },
            None => RayObservation {
                dir,
                path_m: f64::NAN,
                sigma_m: f64::NAN,
            },
        })
        .collect();
    let wall = fit_wall(&obs, laser_origin, detector_origin, &opts.wall)?;
    let counts: Vec<f64> = fits
        .iter()
        .map(|f| f.map_or(f64::NAN, |p| p.signal))
        .collect();
    let gamma = gamma_from_direct(&counts, opts.gamma_scale)?;
    let a = detector_origin - laser_origin;
    let mut points = Vec::with_capacity(rays.len());
    for (k, o) in obs.iter().enumerate() {
        let hit = fits[k].is_some();
        let status = if !hit {
            PointStatus::Missed
        } else if wall.inlier[k] {
            PointStatus::Inlier
        } else {
            PointStatus::Outlier
        };
        let w = o.dir.normalize_or_zero();
        let r = wall.plane.ray_range(laser_origin, w);
        let model_path = r.map(|r| r + (a - w * r).length());
        points.push(PointCalibration {
            status,
            direct_path_m: hit.then_some(o.path_m - wall.time_zero_m),
            direct_path_sigma_m: hit.then_some(o.sigma_m),
            measured_delay_ps: hit.then_some(o.path_m / M_PER_PS),
            model_delay_ps: model_path.map(|p| (p + wall.time_zero_m) / M_PER_PS),
            wall_point: r.map(|r| laser_origin + w * r),
            direct_counts: hit.then_some(counts[k]),
            gamma: hit.then_some(gamma[k]),
        });
    }
    let mut bg: Vec<f64> = fits.iter().flatten().map(|p| p.background).collect();
    bg.sort_by(|a, b| a.total_cmp(b));
    let bias = bg.get(bg.len() / 2).copied().unwrap_or(0.0);
    let gmin = points
        .iter()
        .filter(|p| p.status == PointStatus::Inlier)
        .filter_map(|p| p.gamma)
        .fold(f64::INFINITY, f64::min);
    let z_max_m = z_max(gmin, bias, ZMaxForm::WithJacobian).ok();
    Ok(Calibration {
        wall: WallPose {
            normal: wall.plane.normal,
            offset: wall.plane.offset,
            centre: wall.centre,
            u_axis: wall.u_axis,
            v_axis: wall.v_axis,
            covariance: wall.covariance,
            normal_sigma_deg: wall.normal_sigma_rad.to_degrees(),
            offset_sigma_m: wall.offset_sigma_m,
            chi2_per_dof: wall.chi2_per_dof,
        },
        jitter,
        bias_per_bin: bias,
        time_zero_m: wall.time_zero_m,
        time_zero_sigma_m: wall.time_zero_sigma_m,
        time_zero_ps: wall.time_zero_m / M_PER_PS,
        gamma_scale: opts.gamma_scale,
        gamma_map: points.iter().map(|p| p.gamma).collect(),
        z_max_m,
        points,
    })
}
