//! The whole calibration from a capture of direct returns, and its serialisable
//! result (the CLI's `calibration.json`).

use crate::error::{invalid, CalibError};
use crate::galvo::{fit_galvo_wall, BeamRay, GalvoGeometry, GalvoReport, GalvoSpec};
use crate::gamma::{gamma_from_direct, z_max, ZMaxForm};
use crate::jitter::{fit_jitter, JitterFitOptions, TailModel};
use crate::peak::{fit_peak, PeakFit, PeakOptions};
use crate::wall::{
    fit_wall, fit_wall_on, GalvoModel, RayObservation, TimeZeroCorrelation, WallFitOptions,
};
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
    /// When a result is refused as implausible, and when it is only warned about.
    #[serde(default)]
    pub plausibility: Plausibility,
}

impl Default for CalibrateOptions {
    fn default() -> Self {
        Self {
            jitter: None,
            peak: PeakOptions::default(),
            wall: WallFitOptions::default(),
            gamma_scale: 1.0,
            plausibility: Plausibility::default(),
        }
    }
}

/// Bounds on a believable calibration. A result beyond a `refuse_*` bound is an error
/// ([`CalibError::Implausible`]) unless `refuse` is false, in which case it becomes a
/// warning; beyond a `warn_*` bound it is a warning in [`CalibrationQuality::warnings`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Plausibility {
    /// Largest angle between the wall normal and the line of sight from the laser
    /// origin to the wall centre (the Onsite wall is at 42°).
    pub refuse_tilt_deg: f64,
    /// Largest fraction of the hit (not missed) spots that may be outliers.
    pub refuse_outlier_fraction: f64,
    /// χ²/dof of the path residuals above which the model (flat wall, galvo model,
    /// time zero) is said not to describe the data.
    pub warn_chi2_per_dof: f64,
    /// |correlation| of a fitted time zero with the offset or the tilt above which
    /// time zero is said to be weakly identified.
    pub warn_time_zero_correlation: f64,
    /// false: report refusals as warnings and return the result.
    pub refuse: bool,
}

impl Default for Plausibility {
    fn default() -> Self {
        Self {
            refuse_tilt_deg: 60.0,
            refuse_outlier_fraction: 0.5,
            warn_chi2_per_dof: 10.0,
            warn_time_zero_correlation: 0.99,
            refuse: true,
        }
    }
}

/// Where the time zero of a calibration came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TimeZeroSource {
    /// Given as a value (σ 0).
    #[default]
    Given,
    /// Measured independently with a σ (e.g. a time ↔ distance table).
    Measured,
    /// Fitted together with the wall.
    Fitted,
}

/// How far to trust a calibration: which template was used and whether its fit ended
/// on a bound, the time zero's origin and correlation with the pose, the wall's
/// flatness, the covariance used, and every warning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationQuality {
    /// The template's model when it was fitted (`None`: given), chosen by BIC between
    /// Eq. S19–S21 and Eq. S20 alone.
    pub jitter_model: Option<TailModel>,
    /// Parameters of the S19 fit that ended on a bound of the plausibility box (their
    /// σ are not reported).
    pub jitter_on_bound: Vec<String>,
    pub time_zero_source: TimeZeroSource,
    pub time_zero_correlation: Option<TimeZeroCorrelation>,
    /// Angle between the wall normal and the line of sight o → wall centre, degrees.
    pub tilt_deg: f64,
    /// Fraction of the hit spots that are outliers.
    pub outlier_fraction: f64,
    /// RMS distance of the inlier wall points from the fitted plane along its normal,
    /// metres (the flatness; compare `timing_rms_m`).
    pub flatness_rms_m: f64,
    /// RMS of the same distance implied by the timing σ alone, metres: a flat wall
    /// has `flatness_rms_m` ≈ `timing_rms_m`.
    pub timing_rms_m: f64,
    /// Per scan point, the flatness map: distance from the plane along n (m), `None`
    /// when missed.
    pub normal_residual_m: Vec<Option<f64>>,
    /// "robust" when the covariance from the residuals' spatial structure was larger
    /// and is the one reported, else "model" ((JᵀJ)⁻¹·max(1, χ²/dof)).
    pub covariance: String,
    /// tr(C_model⁻¹ C_robust)/k: how much the spatially correlated residuals widen the
    /// model's σ.
    pub robust_ratio: Option<f64>,
    /// The residuals' independent and correlated parts (wall not flat, galvo model).
    pub residual_model: Option<crate::wall::ResidualModel>,
    /// With galvo voltages: every galvo model fitted (path residual RMS, χ²/dof, BIC)
    /// and the chosen one, also as a galvo-parameter file (`model`).
    pub galvo: Option<GalvoReport>,
    pub warnings: Vec<String>,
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
    /// How far to trust it (absent in files written before it existed).
    #[serde(default)]
    pub quality: CalibrationQuality,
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
    calibrate_with(
        Rays::Directions(rays),
        &hists,
        &direct.time,
        laser_origin,
        detector_origin,
        opts,
    )
}

/// Where the calibration's rays come from.
#[derive(Clone, Copy)]
enum Rays<'a> {
    /// Directions from the laser origin.
    Directions(&'a [DVec3]),
    /// Per-spot beams (origin and direction), e.g. from a lab's own galvo model.
    Beams(&'a [BeamRay]),
    /// Galvo voltages through a galvo model, given or fitted.
    Galvo {
        volts: &'a [[f64; 2]],
        spec: &'a GalvoSpec,
    },
}

impl Rays<'_> {
    fn len(&self) -> usize {
        match self {
            Rays::Directions(r) => r.len(),
            Rays::Beams(b) => b.len(),
            Rays::Galvo { volts, .. } => volts.len(),
        }
    }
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
    calibrate_galvo(
        direct,
        volts,
        &GalvoSpec::given(*galvo, GalvoGeometry::default()),
        laser_origin,
        detector_origin,
        opts,
    )
}

/// [`calibrate_voltages`] with a full galvo model ([`GalvoSpec`]: mirror order,
/// separation and offsets given or fitted). With free parameters every candidate model
/// is fitted jointly with the wall and the one with the lowest BIC is used;
/// `quality.galvo` reports them all.
pub fn calibrate_galvo(
    direct: &Capture,
    volts: &[[f64; 2]],
    spec: &GalvoSpec,
    laser_origin: DVec3,
    detector_origin: DVec3,
    opts: &CalibrateOptions,
) -> Result<Calibration, CalibError> {
    let n = direct.n_transients();
    if volts.len() != n {
        return Err(invalid(
            "calibrate_galvo",
            format!(
                "{} voltage pairs for {n} direct-return transients: one pair per transient",
                volts.len()
            ),
        ));
    }
    spec.linear().directions(volts)?;
    let hists: Vec<&[f32]> = (0..n).map(|k| direct.transient(k)).collect();
    calibrate_with(
        Rays::Galvo { volts, spec },
        &hists,
        &direct.time,
        laser_origin,
        detector_origin,
        opts,
    )
}

/// [`calibrate`] with the beam of every spot given (origin and unit direction), e.g.
/// from a lab's own galvo model: no galvo model is applied.
pub fn calibrate_beams(
    direct: &Capture,
    beams: &[BeamRay],
    laser_origin: DVec3,
    detector_origin: DVec3,
    opts: &CalibrateOptions,
) -> Result<Calibration, CalibError> {
    let n = direct.n_transients();
    if beams.len() != n {
        return Err(invalid(
            "calibrate_beams",
            format!(
                "{} beam directions for {n} direct-return transients: one per transient",
                beams.len()
            ),
        ));
    }
    if let Some(k) = beams.iter().position(|b| {
        !(b.origin.is_finite()
            && b.dir.is_finite()
            && b.internal_path_m.is_finite()
            && (b.dir.length() - 1.0).abs() < 1e-3)
    }) {
        return Err(invalid(
            "calibrate_beams",
            format!(
                "spot {k}: origin {:?}, direction {:?}: expected finite values and a unit direction",
                beams[k].origin, beams[k].dir
            ),
        ));
    }
    let hists: Vec<&[f32]> = (0..n).map(|k| direct.transient(k)).collect();
    calibrate_with(
        Rays::Beams(beams),
        &hists,
        &direct.time,
        laser_origin,
        detector_origin,
        opts,
    )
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
    calibrate_with(
        Rays::Directions(rays),
        hists,
        time,
        laser_origin,
        detector_origin,
        opts,
    )
}

fn calibrate_with(
    rays: Rays<'_>,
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
    if rays.len() != hists.len() || rays.len() == 0 {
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
    let mut quality = CalibrationQuality::default();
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
            let (kind, model) = f.template();
            quality.jitter_model = Some(kind);
            quality.jitter_on_bound = match kind {
                TailModel::Gaussian => f
                    .gaussian
                    .params
                    .iter()
                    .filter(|e| e.on_bound)
                    .map(|e| e.name.clone())
                    .collect(),
                _ => f.on_bound.clone(),
            };
            if !quality.jitter_on_bound.is_empty() {
                quality.warnings.push(format!(
                    "the {kind:?} jitter fit ended on the bound of {:?}: no σ reported for them",
                    quality.jitter_on_bound
                ));
            }
            model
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
    // The rays before any galvo fit (the galvo's are replaced by its fitted beams).
    let given: Vec<BeamRay> = match rays {
        Rays::Directions(r) => r
            .iter()
            .map(|&dir| BeamRay {
                origin: laser_origin,
                dir,
                internal_path_m: 0.0,
            })
            .collect(),
        Rays::Beams(b) => b.to_vec(),
        Rays::Galvo { volts, spec } => crate::galvo::beams(
            &spec.linear(),
            &GalvoGeometry::default(),
            volts,
            laser_origin,
        ),
    };
    let obs: Vec<RayObservation> = given
        .iter()
        .map(|b| b.dir)
        .zip(&fits)
        .map(|(dir, f)| match f {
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
    let (wall, beams, obs) = match rays {
        Rays::Directions(_) => (
            fit_wall(&obs, laser_origin, detector_origin, &opts.wall)?,
            given,
            obs,
        ),
        Rays::Beams(_) => {
            let starts: Vec<_> = given.iter().map(BeamRay::start).collect();
            (
                fit_wall_on(
                    &obs,
                    &starts,
                    laser_origin,
                    detector_origin,
                    &opts.wall,
                    None,
                )?,
                given,
                obs,
            )
        }
        Rays::Galvo { volts, spec } => {
            let f = fit_galvo_wall(&obs, volts, spec, laser_origin, detector_origin, &opts.wall)?;
            quality.galvo = Some(f.report);
            let obs = obs
                .iter()
                .zip(&f.beams)
                .map(|(o, b)| RayObservation { dir: b.dir, ..*o })
                .collect();
            (f.wall, f.beams, obs)
        }
    };
    let counts: Vec<f64> = fits
        .iter()
        .map(|f| f.map_or(f64::NAN, |p| p.signal))
        .collect();
    let gamma = gamma_from_direct(&counts, opts.gamma_scale)?;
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
        let b = &beams[k];
        let w = b.dir.normalize_or_zero();
        let r = wall.plane.ray_range(b.origin, w);
        let model_path =
            r.map(|r| b.internal_path_m + r + (detector_origin - b.origin - w * r).length());
        points.push(PointCalibration {
            status,
            direct_path_m: hit.then_some(o.path_m - wall.time_zero_m),
            direct_path_sigma_m: hit.then_some(o.sigma_m),
            measured_delay_ps: hit.then_some(o.path_m / M_PER_PS),
            model_delay_ps: model_path.map(|p| (p + wall.time_zero_m) / M_PER_PS),
            wall_point: r.map(|r| b.origin + w * r),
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
    assess(
        &mut quality,
        &wall,
        &obs,
        &beams,
        &fits,
        laser_origin,
        detector_origin,
        opts,
    )?;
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
        quality,
    })
}

/// Fills the quality report and applies [`Plausibility`]: refuses (or warns about) a
/// tilt beyond the bound or a majority of outliers, warns on χ²/dof and on a time zero
/// that the data cannot separate from the pose.
#[allow(clippy::too_many_arguments)]
fn assess(
    q: &mut CalibrationQuality,
    wall: &crate::wall::WallFit,
    obs: &[RayObservation],
    beams: &[BeamRay],
    fits: &[Option<PeakFit>],
    laser_origin: DVec3,
    detector_origin: DVec3,
    opts: &CalibrateOptions,
) -> Result<(), CalibError> {
    let pl = &opts.plausibility;
    q.time_zero_source = match opts.wall.time_zero {
        crate::TimeZero::Known { .. } => TimeZeroSource::Given,
        crate::TimeZero::Measured { .. } => TimeZeroSource::Measured,
        crate::TimeZero::Estimate => TimeZeroSource::Fitted,
    };
    q.time_zero_correlation = wall.time_zero_correlation;
    let sight = (wall.centre - laser_origin).normalize_or_zero();
    q.tilt_deg = wall
        .plane
        .normal
        .dot(-sight)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees();
    let hits = fits.iter().filter(|f| f.is_some()).count();
    let outliers = (0..obs.len())
        .filter(|&k| fits[k].is_some() && !wall.inlier[k])
        .count();
    q.outlier_fraction = outliers as f64 / hits.max(1) as f64;
    q.flatness_rms_m = wall.flatness_rms_m;
    let mut t2 = (0.0, 0usize);
    for (k, o) in obs.iter().enumerate() {
        let w = o.dir.normalize_or_zero();
        let q = beams[k].origin;
        if let (true, Some(r)) = (wall.inlier[k], wall.plane.ray_range(q, w)) {
            let h =
                o.sigma_m / path_slope(detector_origin - q, w, r) * wall.plane.normal.dot(w).abs();
            t2 = (t2.0 + h * h, t2.1 + 1);
        }
    }
    q.timing_rms_m = (t2.0 / t2.1.max(1) as f64).sqrt();
    q.normal_residual_m = wall
        .normal_residual_m
        .iter()
        .map(|v| v.is_finite().then_some(*v))
        .collect();
    q.robust_ratio = wall.robust_ratio;
    q.residual_model = wall.residual_model;
    q.covariance = match wall.robust_ratio {
        Some(r) if r > 1.0 => "robust".into(),
        _ => "model".into(),
    };
    let mut refusals = Vec::new();
    if q.tilt_deg > pl.refuse_tilt_deg {
        refusals.push(format!(
            "the wall normal is {:.1}° from the line of sight (bound {:.0}°): is time zero right (t_start, --time-zero)?",
            q.tilt_deg, pl.refuse_tilt_deg
        ));
    }
    if q.outlier_fraction > pl.refuse_outlier_fraction {
        refusals.push(format!(
            "{outliers} of {hits} direct returns ({:.0} %) are outliers (bound {:.0} %): the plane explains few of them",
            100.0 * q.outlier_fraction,
            100.0 * pl.refuse_outlier_fraction
        ));
    }
    if wall.chi2_per_dof > pl.warn_chi2_per_dof {
        q.warnings.push(format!(
            "χ²/dof of the path residuals is {:.1} (> {}): the model (flat wall {:.2} mm RMS vs {:.2} mm from timing, galvo model, time zero) does not describe the data; the σ are {} ",
            wall.chi2_per_dof,
            pl.warn_chi2_per_dof,
            1e3 * q.flatness_rms_m,
            1e3 * q.timing_rms_m,
            if q.covariance == "robust" { "from the residuals' spatial structure (robust)" } else { "inflated by √(χ²/dof)" }
        ));
    }
    if let Some(c) = q.time_zero_correlation {
        let worst = c.offset.abs().max(c.tilt);
        if worst > pl.warn_time_zero_correlation {
            q.warnings.push(format!(
                "fitted time zero is weakly identifiable: correlation {:+.3} with the offset, {:.3} with the tilt; give it (--time-zero VALUE or table FILE) if it is known",
                c.offset, c.tilt
            ));
        }
    }
    if !refusals.is_empty() {
        if pl.refuse {
            return Err(CalibError::Implausible {
                detail: refusals.join("; "),
            });
        }
        q.warnings.extend(refusals);
    }
    Ok(())
}

/// dL/dr along the ray (see `wall::path_slope`).
fn path_slope(a: DVec3, w: DVec3, r: f64) -> f64 {
    let q = w * r - a;
    1.0 + (r - a.dot(w)) / q.length().max(1e-12)
}
