//! Relay-wall pose from direct returns: the galvo ray model, the wall point on each ray
//! from its direct path length, a RANSAC plane, and a refinement of the plane (and
//! optionally of time zero) directly against the measured path lengths.

use crate::correlated::Spot;
use crate::error::{invalid, CalibError};
use glam::DVec3;
use nlos_core::numerics::{invert_spd, sym3_eigen};
use rand::RngExt;
use serde::{Deserialize, Serialize};

/// Domain tag of the RANSAC random stream (see `nlos_core::rng`).
pub const RANSAC_DOMAIN: u64 = 0xCA11_B000 + 1;

/// The galvo's voltage-to-angle map θ = ε + β·V (the Onsite `galvo_parameters.mat`:
/// β 2×2 in rad/V, ε in rad), with optical (beam) angles.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GalvoModel {
    /// Row-major: θ_a = ε_a + Σ_b `beta[a][b]`·V_b.
    pub beta: [[f64; 2]; 2],
    pub epsilon: [f64; 2],
}

impl GalvoModel {
    /// Beam angles (θx, θy) in radians for voltages (Vx, Vy).
    pub fn angles(&self, v: [f64; 2]) -> [f64; 2] {
        [
            self.epsilon[0] + self.beta[0][0] * v[0] + self.beta[0][1] * v[1],
            self.epsilon[1] + self.beta[1][0] * v[0] + self.beta[1][1] * v[1],
        ]
    }
    /// Unit beam direction for voltages (Vx, Vy), see [`galvo_direction`].
    pub fn direction(&self, v: [f64; 2]) -> DVec3 {
        galvo_direction(self.angles(v))
    }
    /// Every coefficient finite and β invertible (two independent mirrors).
    pub fn validate(&self) -> Result<(), CalibError> {
        let b = self.beta;
        let all = [
            b[0][0],
            b[0][1],
            b[1][0],
            b[1][1],
            self.epsilon[0],
            self.epsilon[1],
        ];
        if all.iter().any(|v| !v.is_finite()) {
            return Err(invalid(
                "GalvoModel",
                format!("beta {b:?} and epsilon {:?} must be finite", self.epsilon),
            ));
        }
        let det = b[0][0] * b[1][1] - b[0][1] * b[1][0];
        if det.abs() < 1e-12 {
            return Err(invalid(
                "GalvoModel",
                format!(
                    "beta {b:?} is singular (det {det:e}): the two mirrors must move independently"
                ),
            ));
        }
        Ok(())
    }
    /// Voltages that aim the beam along `dir` (the inverse of [`GalvoModel::direction`]
    /// for |θy| < π/2): θy = asin ω_y, θx = atan2(ω_x, ω_z), V = β⁻¹(θ − ε).
    pub fn voltages(&self, dir: DVec3) -> [f64; 2] {
        let w = dir.normalize();
        let th = [
            w.x.atan2(w.z) - self.epsilon[0],
            w.y.clamp(-1.0, 1.0).asin() - self.epsilon[1],
        ];
        let b = self.beta;
        let det = b[0][0] * b[1][1] - b[0][1] * b[1][0];
        [
            (b[1][1] * th[0] - b[0][1] * th[1]) / det,
            (b[0][0] * th[1] - b[1][0] * th[0]) / det,
        ]
    }
    /// Beam directions for voltages (Vx, Vy) per scan point, checked: the model valid
    /// and every voltage finite (the error names the first bad point).
    pub fn directions(&self, volts: &[[f64; 2]]) -> Result<Vec<DVec3>, CalibError> {
        self.validate()?;
        if let Some(k) = volts
            .iter()
            .position(|v| !(v[0].is_finite() && v[1].is_finite()))
        {
            return Err(invalid(
                "galvo voltages",
                format!("scan point {k}: voltages {:?} are not finite", volts[k]),
            ));
        }
        Ok(volts.iter().map(|&v| self.direction(v)).collect())
    }
}

/// Ray model of a two-mirror galvo in the scanner frame (z along the undeflected
/// beam, x horizontal, y vertical): the x mirror turns the beam by θx about y, the y
/// mirror then by θy out of the x–z plane,
///
/// ω(θx, θy) = (sin θx cos θy, sin θy, cos θx cos θy).
///
/// Both angles are optical (twice the mechanical mirror angle). The mirror separation
/// (a few mm) is neglected: all rays start at the laser origin o.
pub fn galvo_direction(theta: [f64; 2]) -> DVec3 {
    let (sx, cx) = theta[0].sin_cos();
    let (sy, cy) = theta[1].sin_cos();
    DVec3::new(sx * cy, sy, cx * cy)
}

/// Distance r along the ray l = o + r·ω for which the direct path o → l → d has
/// length L: r + |d − o − rω| = L ⇒ r = (L² − |a|²) / (2(L − a·ω)), a = d − o.
/// `None` when no point on the ray has that path (L ≤ |a|).
pub fn range_on_ray(
    laser_origin: DVec3,
    detector_origin: DVec3,
    dir: DVec3,
    path_m: f64,
) -> Option<f64> {
    let a = detector_origin - laser_origin;
    let w = dir.normalize();
    let den = 2.0 * (path_m - a.dot(w));
    let r = (path_m * path_m - a.length_squared()) / den;
    (path_m > a.length() && den > 0.0 && r.is_finite() && r > 0.0).then_some(r)
}

/// dL/dr along the ray: 1 + (r − a·ω)/|rω − a|.
fn path_slope(a: DVec3, w: DVec3, r: f64) -> f64 {
    let q = w * r - a;
    1.0 + (r - a.dot(w)) / q.length().max(1e-12)
}

/// A plane n·x + offset = 0 with unit n.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Plane {
    pub normal: DVec3,
    pub offset: f64,
}

impl Plane {
    pub fn distance(&self, p: DVec3) -> f64 {
        self.normal.dot(p) + self.offset
    }
    /// Range r at which the ray o + rω meets the plane.
    pub fn ray_range(&self, o: DVec3, w: DVec3) -> Option<f64> {
        let den = self.normal.dot(w);
        let r = -(self.offset + self.normal.dot(o)) / den;
        (den.abs() > 1e-12 && r.is_finite() && r > 0.0).then_some(r)
    }
}

/// What time zero is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TimeZero {
    /// Measured path lengths are `true + offset_m` with a known offset (0: the
    /// capture's time axis is already absolute).
    Known { offset_m: f64 },
    /// Measured independently (e.g. from a table of time ↔ distance pairs) as
    /// `offset_m` ± `sigma_m`: used as known, and its σ is carried into the pose
    /// covariance through the pose's sensitivity to δ.
    Measured { offset_m: f64, sigma_m: f64 },
    /// Fit a common offset δ together with the plane. Poorly conditioned when the rays
    /// are close to the normal (δ trades against the plane offset); see the docs.
    Estimate,
}

/// Options of [`fit_wall`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WallFitOptions {
    pub ransac_iterations: usize,
    /// A point is a RANSAC inlier if its distance to the plane is below
    /// max(`inlier_sigmas`·σ_k, `min_inlier_threshold_m`).
    pub inlier_sigmas: f64,
    pub min_inlier_threshold_m: f64,
    pub seed: u64,
    pub time_zero: TimeZero,
}

impl Default for WallFitOptions {
    fn default() -> Self {
        Self {
            ransac_iterations: 400,
            inlier_sigmas: 4.0,
            min_inlier_threshold_m: 2e-3,
            seed: 0,
            time_zero: TimeZero::Known { offset_m: 0.0 },
        }
    }
}

/// One scan direction with its measured direct path length.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RayObservation {
    pub dir: DVec3,
    /// Measured |l−o| + |d−l| (plus the time-zero offset), metres.
    pub path_m: f64,
    /// Its standard error, metres.
    pub sigma_m: f64,
}

/// How a fitted time zero correlates with the pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeZeroCorrelation {
    /// Correlation coefficient of δ with the plane offset.
    pub offset: f64,
    /// Multiple correlation of δ with the two tilt angles (0…1).
    pub tilt: f64,
}

/// The fitted wall.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WallFit {
    /// Oriented towards the laser origin: n·o + offset > 0.
    pub plane: Plane,
    /// Projection of the inliers' mean onto the plane.
    pub centre: DVec3,
    /// In-plane axes: u is world +x projected onto the plane (+y if x is nearly
    /// normal), v = n × u.
    pub u_axis: DVec3,
    pub v_axis: DVec3,
    /// Covariance of (n_x, n_y, n_z, offset) (rank 3: n stays unit).
    pub covariance: [[f64; 4]; 4],
    /// 1σ of the normal's direction (radians, RMS over the two tilt axes) and offset.
    pub normal_sigma_rad: f64,
    pub offset_sigma_m: f64,
    /// Fitted time-zero offset δ (metres of path) and its 1σ (0 when known, the
    /// given σ when measured).
    pub time_zero_m: f64,
    pub time_zero_sigma_m: f64,
    /// When δ is fitted: how strongly it trades against the pose.
    pub time_zero_correlation: Option<TimeZeroCorrelation>,
    /// Covariances of the tangent parameters (α, β, offset[, δ]), row-major: the
    /// model-based (JᵀJ)⁻¹·max(1, χ²/dof), and the robust one from the residuals'
    /// spatial structure (`None` with too few points). `covariance` is the robust one
    /// when `robust_ratio` = tr(C_model⁻¹ C_robust)/k > 1, else the model-based one.
    pub model_covariance: Vec<f64>,
    pub robust_covariance: Option<Vec<f64>>,
    pub robust_ratio: Option<f64>,
    /// The residual model behind `robust_covariance`.
    pub residual_model: Option<ResidualModel>,
    /// Per observation: used in the final fit.
    pub inlier: Vec<bool>,
    /// Per observation: (measured − model) path, metres.
    pub residual_m: Vec<f64>,
    /// Per observation: the wall point's distance from the fitted plane along its
    /// normal implied by the path residual (NaN when missed): the flatness map.
    pub normal_residual_m: Vec<f64>,
    /// RMS of `normal_residual_m` over the inliers: the wall's flatness, metres.
    pub flatness_rms_m: f64,
    /// χ²/dof of the path residuals over inliers.
    pub chi2_per_dof: f64,
}

/// Where one beam leaves the scanner: with a mirror separation the beam leaves the
/// second mirror away from the laser origin and has travelled an extra path inside the
/// scanner (docs/calibration.md §3, "Galvo model").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BeamStart {
    pub origin: DVec3,
    /// Path inside the scanner beyond the undeflected beam's, metres (counted in the
    /// measured path, before the origin).
    pub internal_path_m: f64,
}

/// Parameters fitted outside [`fit_wall_on`] that its rays depend on (the galvo model's
/// free parameters g): ∂L̂_i/∂g per observation and the covariance of g. The pose
/// covariance gains S C_g Sᵀ, S = ∂q̂/∂g = (JᵀJ)⁻¹Jᵀ(∂L̂/∂g)/σ, which makes it the
/// marginal covariance of a joint fit of (pose, g).
#[derive(Debug, Clone, PartialEq)]
pub struct Nuisance {
    /// Per observation, ∂L̂_i/∂g_k (metres per unit of g_k).
    pub dpath: Vec<Vec<f64>>,
    /// Covariance of g, row-major ng × ng.
    pub cov: Vec<f64>,
}

/// Fits the wall plane to direct-return path lengths: closed-form ranges, RANSAC on
/// the wall points, weighted total least squares on the inliers, then Gauss–Newton
/// on the normal, offset (and δ) against the path lengths themselves. Every ray starts
/// at the laser origin.
pub fn fit_wall(
    obs: &[RayObservation],
    laser_origin: DVec3,
    detector_origin: DVec3,
    opts: &WallFitOptions,
) -> Result<WallFit, CalibError> {
    let starts = vec![
        BeamStart {
            origin: laser_origin,
            internal_path_m: 0.0,
        };
        obs.len()
    ];
    fit_wall_on(obs, &starts, laser_origin, detector_origin, opts, None)
}

/// [`fit_wall`] with a start per ray (origin and internal path, e.g. from a galvo model
/// with a mirror separation or from per-spot beam directions), measured path
/// L_i = s_i + |l_i − q_i| + |d − l_i| + δ, and optionally the covariance of parameters
/// the rays depend on ([`Nuisance`]). `laser_origin` orients the plane (n·o + w > 0).
pub fn fit_wall_on(
    obs: &[RayObservation],
    starts: &[BeamStart],
    laser_origin: DVec3,
    detector_origin: DVec3,
    opts: &WallFitOptions,
    nuisance: Option<&Nuisance>,
) -> Result<WallFit, CalibError> {
    fit_wall_with(
        obs,
        starts,
        laser_origin,
        detector_origin,
        opts,
        nuisance,
        Covariances::ModelAndRobust,
    )
}

/// Which pose covariances a wall fit evaluates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Covariances {
    /// The model-based one and the robust one from the residuals' spatial structure
    /// (what [`fit_wall_on`] reports).
    ModelAndRobust,
    /// The model-based one only (`robust_covariance`, `robust_ratio` and
    /// `residual_model` are `None`): for the intermediate fits of a galvo candidate,
    /// whose covariance is never reported. Everything else is the same bits.
    ModelOnly,
}

/// [`fit_wall_on`] with a choice of the covariances evaluated.
pub(crate) fn fit_wall_with(
    obs: &[RayObservation],
    starts: &[BeamStart],
    laser_origin: DVec3,
    detector_origin: DVec3,
    opts: &WallFitOptions,
    nuisance: Option<&Nuisance>,
    covariances: Covariances,
) -> Result<WallFit, CalibError> {
    if !(laser_origin.is_finite() && detector_origin.is_finite()) {
        return Err(invalid(
            "fit_wall",
            "laser and detector origins must be finite",
        ));
    }
    if starts.len() != obs.len()
        || starts
            .iter()
            .any(|s| !(s.origin.is_finite() && s.internal_path_m.is_finite()))
    {
        return Err(invalid(
            "fit_wall",
            format!(
                "{} beam starts for {} observations: expected one finite start per observation",
                starts.len(),
                obs.len()
            ),
        ));
    }
    if let Some(nu) = nuisance {
        let ng = nu.dpath.first().map_or(0, Vec::len);
        if nu.dpath.len() != obs.len()
            || nu.dpath.iter().any(|r| r.len() != ng)
            || nu.cov.len() != ng * ng
        {
            return Err(invalid(
                "fit_wall",
                "nuisance derivatives must be one row of ng per observation and an ng × ng covariance",
            ));
        }
    }
    let q0 = |i: usize| starts[i].origin;
    let s0 = |i: usize| starts[i].internal_path_m;
    let ai = |i: usize| detector_origin - starts[i].origin;
    let (delta0, delta_sigma) = match opts.time_zero {
        TimeZero::Known { offset_m } => (offset_m, 0.0),
        TimeZero::Measured { offset_m, sigma_m } => (offset_m, sigma_m),
        TimeZero::Estimate => (0.0, 0.0),
    };
    if !(delta0.is_finite() && delta_sigma.is_finite() && delta_sigma >= 0.0) {
        return Err(invalid(
            "fit_wall",
            format!("time zero {delta0} m ± {delta_sigma} m: expected a finite offset and σ ≥ 0"),
        ));
    }
    // Wall points and their along-normal uncertainty scale.
    let mut pts: Vec<Option<(DVec3, f64)>> = Vec::with_capacity(obs.len());
    for (i, o) in obs.iter().enumerate() {
        let w = o.dir.normalize_or_zero();
        let ok =
            w != DVec3::ZERO && o.path_m.is_finite() && o.sigma_m.is_finite() && o.sigma_m > 0.0;
        pts.push(if ok {
            range_on_ray(q0(i), detector_origin, w, o.path_m - delta0 - s0(i))
                .map(|r| (q0(i) + w * r, o.sigma_m / path_slope(ai(i), w, r)))
        } else {
            None
        });
    }
    let valid: Vec<usize> = (0..pts.len()).filter(|&i| pts[i].is_some()).collect();
    let needed = if opts.time_zero == TimeZero::Estimate {
        5
    } else {
        4
    };
    if valid.len() < needed {
        return Err(CalibError::TooFewPoints {
            needed,
            got: valid.len(),
            detail: format!(
                "{} observations, {} with a usable path length",
                obs.len(),
                valid.len()
            ),
        });
    }
    let p = |i: usize| pts[i].map(|v| v.0).unwrap_or(DVec3::ZERO);
    let s = |i: usize| pts[i].map(|v| v.1).unwrap_or(f64::INFINITY);
    let thr = |i: usize| (opts.inlier_sigmas * s(i)).max(opts.min_inlier_threshold_m);

    // RANSAC on minimal 3-point planes.
    let mut rng = nlos_core::rng::stream(opts.seed, RANSAC_DOMAIN, 0);
    let mut best: Option<(usize, f64, Plane)> = None;
    for _ in 0..opts.ransac_iterations.max(1) {
        let i = valid[rng.random_range(0..valid.len())];
        let j = valid[rng.random_range(0..valid.len())];
        let k = valid[rng.random_range(0..valid.len())];
        let n = (p(j) - p(i)).cross(p(k) - p(i));
        if n.length() < 1e-12 {
            continue;
        }
        let n = n.normalize();
        let pl = Plane {
            normal: n,
            offset: -n.dot(p(i)),
        };
        let (mut cnt, mut cost) = (0usize, 0.0);
        for &q in &valid {
            let d = pl.distance(p(q)).abs();
            if d < thr(q) {
                cnt += 1;
                cost += d * d;
            }
        }
        if best
            .as_ref()
            .is_none_or(|b| cnt > b.0 || (cnt == b.0 && cost < b.1))
        {
            best = Some((cnt, cost, pl));
        }
    }
    let Some((_, _, mut plane)) = best else {
        return Err(CalibError::Degenerate {
            what: "fit_wall",
            detail: "all RANSAC samples were collinear".into(),
        });
    };
    let mut inlier: Vec<bool> = (0..obs.len())
        .map(|q| pts[q].is_some() && plane.distance(p(q)).abs() < thr(q))
        .collect();
    plane = tls_plane(&inlier, &p, &s).unwrap_or(plane);
    orient(&mut plane, laser_origin);

    // Refinement on the path lengths: parameters (α, β, offset[, δ]) with
    // n = normalize(n0 + α e1 + β e2).
    let est_t0 = opts.time_zero == TimeZero::Estimate;
    let np = if est_t0 { 4 } else { 3 };
    let mut delta = delta0;
    let mut chi2_dof = f64::NAN;
    let mut resid = vec![f64::NAN; obs.len()];
    for _round in 0..4 {
        for _it in 0..30 {
            let lin = linearise(obs, starts, &inlier, &plane, delta, detector_origin, np)?;
            let step: Vec<f64> = (0..np)
                .map(|r_| (0..np).map(|c| lin.inv[r_ * np + c] * lin.jtr[c]).sum())
                .collect();
            let (e1, e2) = tangent_basis(plane.normal);
            plane = Plane {
                normal: (plane.normal + e1 * step[0] + e2 * step[1]).normalize(),
                offset: plane.offset + step[2],
            };
            if est_t0 {
                delta += step[3];
            }
            if step.iter().take(3).all(|v| v.abs() < 1e-13) && (!est_t0 || step[3].abs() < 1e-13) {
                break;
            }
        }
        // Re-select inliers on the normalised path residuals.
        let mut chi = 0.0;
        let mut cnt = 0usize;
        for (i, o) in obs.iter().enumerate() {
            let w = o.dir.normalize_or_zero();
            resid[i] = match (pts[i], plane.ray_range(q0(i), w)) {
                (Some(_), Some(r)) => o.path_m - (s0(i) + r + (ai(i) - w * r).length() + delta),
                _ => f64::NAN,
            };
            if inlier[i] && resid[i].is_finite() {
                chi += (resid[i] / o.sigma_m).powi(2);
                cnt += 1;
            }
        }
        chi2_dof = chi / cnt.saturating_sub(np).max(1) as f64;
        let scale = chi2_dof.max(1.0).sqrt();
        let new: Vec<bool> = (0..obs.len())
            .map(|i| {
                resid[i].is_finite()
                    && resid[i].abs()
                        < (opts.inlier_sigmas * scale * obs[i].sigma_m)
                            .max(0.5 * opts.min_inlier_threshold_m)
            })
            .collect();
        if new == inlier {
            break;
        }
        if new.iter().filter(|&&b| b).count() < np + 1 {
            break;
        }
        inlier = new;
    }
    orient(&mut plane, laser_origin);
    // Covariances at the optimum, in the tangent parameters of the oriented plane.
    let lin = linearise(obs, starts, &inlier, &plane, delta, detector_origin, np)?;
    let infl = chi2_dof.max(1.0);
    // Model-based: (JᵀJ)⁻¹ inflated by χ²/dof when the residuals are wider than the σ's.
    let mut model_cov: Vec<f64> = lin.inv.iter().map(|v| v * infl).collect();
    // Robust: from the residuals' spatial structure, which also covers errors that are
    // correlated between neighbouring spots (a wall that is not flat, a galvo-model
    // error) and that χ²/dof inflation treats as independent.
    let correlated = match covariances {
        Covariances::ModelAndRobust => {
            correlated_covariance(&lin, &plane, starts, obs, np, opts.seed)
        }
        Covariances::ModelOnly => None,
    };
    let residual_model = correlated.as_ref().map(|c| c.1);
    let mut robust_cov = correlated.map(|c| c.0);
    if let TimeZero::Measured { sigma_m, .. } = opts.time_zero {
        // q̂ moves by ∂q̂/∂δ = −(JᵀJ)⁻¹ Jᵀ ∂r/∂δ per unit δ; add its variance.
        let sens: Vec<f64> = (0..np)
            .map(|r_| {
                -(0..np)
                    .map(|c| lin.inv[r_ * np + c] * lin.jtd[c])
                    .sum::<f64>()
            })
            .collect();
        for r_ in 0..np {
            for c in 0..np {
                let add = sens[r_] * sens[c] * sigma_m * sigma_m;
                model_cov[r_ * np + c] += add;
                if let Some(rc) = robust_cov.as_mut() {
                    rc[r_ * np + c] += add;
                }
            }
        }
    }
    if let Some(nu) = nuisance {
        // q̂ moves by S = ∂q̂/∂g = (JᵀJ)⁻¹ Σ_i g_i (∂L̂_i/∂g)/σ_i; add S C_g Sᵀ.
        let ng = nu.dpath.first().map_or(0, Vec::len);
        let mut jtg = vec![0.0; np * ng];
        for &(i, ref g, _) in &lin.rows {
            for c in 0..np {
                for k in 0..ng {
                    jtg[c * ng + k] += g[c] * nu.dpath[i][k] / obs[i].sigma_m;
                }
            }
        }
        let sens: Vec<f64> = (0..np * ng)
            .map(|rk| {
                let (r_, k) = (rk / ng, rk % ng);
                (0..np)
                    .map(|c| lin.inv[r_ * np + c] * jtg[c * ng + k])
                    .sum::<f64>()
            })
            .collect();
        for r_ in 0..np {
            for c in 0..np {
                let mut add = 0.0;
                for k in 0..ng {
                    for l in 0..ng {
                        add += sens[r_ * ng + k] * nu.cov[k * ng + l] * sens[c * ng + l];
                    }
                }
                model_cov[r_ * np + c] += add;
                if let Some(rc) = robust_cov.as_mut() {
                    rc[r_ * np + c] += add;
                }
            }
        }
    }
    // Report the robust covariance when it is the larger (in the model's own metric:
    // tr(C_model⁻¹ C_robust)/k > 1), else the model-based one.
    let robust_ratio = robust_cov.as_ref().map(|rc| {
        let mut t = 0.0;
        for r_ in 0..np {
            for c in 0..np {
                t += lin.jtj[r_ * np + c] * rc[c * np + r_];
            }
        }
        t / (np as f64 * infl)
    });
    let cov = match (&robust_cov, robust_ratio) {
        (Some(rc), Some(ratio)) if ratio > 1.0 => rc.clone(),
        _ => model_cov.clone(),
    };
    let (e1, e2) = tangent_basis(plane.normal);
    // d n = e1 dα + e2 dβ at the optimum.
    let jn = [[e1.x, e2.x], [e1.y, e2.y], [e1.z, e2.z]];
    let cv = |r: usize, c: usize| cov[r * np + c];
    // Map (α, β, offset) → (n, offset).
    let jac = |row: usize, k: usize| -> f64 {
        if row < 3 {
            if k < 2 {
                jn[row][k]
            } else {
                0.0
            }
        } else if k == 2 {
            1.0
        } else {
            0.0
        }
    };
    let mut c4 = [[0.0; 4]; 4];
    for (r, row) in c4.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            let mut s_ = 0.0;
            for k in 0..3 {
                for l in 0..3 {
                    s_ += jac(r, k) * cv(k, l) * jac(c, l);
                }
            }
            *v = s_;
        }
    }
    let normal_sigma_rad = (0.5 * (cv(0, 0) + cv(1, 1))).max(0.0).sqrt();
    let offset_sigma_m = cv(2, 2).max(0.0).sqrt();
    let (time_zero_m, time_zero_sigma_m) = match opts.time_zero {
        TimeZero::Estimate => (delta, cv(3, 3).max(0.0).sqrt()),
        TimeZero::Measured { sigma_m, .. } => (delta, sigma_m),
        TimeZero::Known { .. } => (delta, 0.0),
    };
    let time_zero_correlation = est_t0.then(|| {
        // Correlation of δ with the offset, and its multiple correlation with the tilt
        // (α, β): R² = c_δ,αβ C_αβ⁻¹ c_αβ,δ / var δ, independent of the tangent basis.
        let v = cv(3, 3);
        let offset = cv(3, 2) / (cv(2, 2) * v).sqrt();
        let (a_, b_, c_) = (cv(0, 0), cv(0, 1), cv(1, 1));
        let det = a_ * c_ - b_ * b_;
        let (x, y) = (cv(0, 3), cv(1, 3));
        let r2 = (c_ * x * x - 2.0 * b_ * x * y + a_ * y * y) / det / v;
        TimeZeroCorrelation {
            offset,
            tilt: r2.clamp(0.0, 1.0).sqrt(),
        }
    });
    // Each point's residual along the wall normal: the path residual over dL/dr,
    // times |n·ω| (a displacement h along n moves the range by h/|n·ω|).
    let normal_residual_m: Vec<f64> = obs
        .iter()
        .enumerate()
        .map(|(i, o)| {
            let w = o.dir.normalize_or_zero();
            match plane.ray_range(q0(i), w) {
                Some(r) if resid[i].is_finite() => {
                    resid[i] / path_slope(ai(i), w, r) * plane.normal.dot(w).abs()
                }
                _ => f64::NAN,
            }
        })
        .collect();
    let flat: Vec<f64> = (0..obs.len())
        .filter(|&i| inlier[i] && normal_residual_m[i].is_finite())
        .map(|i| normal_residual_m[i])
        .collect();
    let flatness_rms_m =
        (flat.iter().map(|v| v * v).sum::<f64>() / flat.len().max(1) as f64).sqrt();

    let mut sum = DVec3::ZERO;
    let mut cnt = 0.0f64;
    for (i, o) in obs.iter().enumerate() {
        if inlier[i] {
            if let Some(r) = plane.ray_range(q0(i), o.dir.normalize()) {
                sum += q0(i) + o.dir.normalize() * r;
                cnt += 1.0;
            }
        }
    }
    let mean = sum / cnt.max(1.0);
    let centre = mean - plane.normal * plane.distance(mean);
    let (u_axis, v_axis) = in_plane_axes(plane.normal);
    Ok(WallFit {
        plane,
        centre,
        u_axis,
        v_axis,
        covariance: c4,
        normal_sigma_rad,
        offset_sigma_m,
        time_zero_m,
        time_zero_sigma_m,
        time_zero_correlation,
        model_covariance: model_cov,
        robust_covariance: robust_cov,
        robust_ratio,
        residual_model,
        inlier,
        residual_m: resid,
        normal_residual_m,
        flatness_rms_m,
        chi2_per_dof: chi2_dof,
    })
}

/// A deterministic tangent basis (e1, e2) of a unit normal.
pub(crate) fn tangent_basis(n: DVec3) -> (DVec3, DVec3) {
    let e1 = n.any_orthonormal_vector();
    (e1, n.cross(e1))
}

/// The whitened linearisation of the path model about a plane (and δ): per inlier the
/// gradient g_i = ∂L̂_i/∂q / σ_i in the tangent parameters q = (α, β, offset[, δ]) and
/// the residual r_i = (L_i − L̂_i)/σ_i.
struct Linearised {
    rows: Vec<(usize, [f64; 4], f64)>,
    jtj: Vec<f64>,
    inv: Vec<f64>,
    jtr: Vec<f64>,
    /// Σ g_i · (∂L̂_i/∂δ)/σ_i = Σ g_i/σ_i: the δ column of the normal equations.
    jtd: Vec<f64>,
}

/// L̂ = s + r + |d − q − rω| + δ with r the range of the ray from its start q on the
/// plane n = normalize(n0 + α e1 + β e2), offset q[2].
fn path_model(plane: &Plane, q: &[f64; 4], dir: DVec3, start: &BeamStart, d: DVec3) -> Option<f64> {
    let (e1, e2) = tangent_basis(plane.normal);
    let pl = Plane {
        normal: (plane.normal + e1 * q[0] + e2 * q[1]).normalize(),
        offset: q[2],
    };
    Some(start.internal_path_m + beam_path(&pl, start.origin, dir, d)? + q[3])
}

/// |l − q| + |d − l| for the ray q + rω meeting `plane` at l (no internal path, no δ).
pub(crate) fn beam_path(plane: &Plane, q: DVec3, dir: DVec3, d: DVec3) -> Option<f64> {
    let w = dir.normalize();
    let r = plane.ray_range(q, w)?;
    Some(r + (d - q - w * r).length())
}

fn linearise(
    obs: &[RayObservation],
    starts: &[BeamStart],
    inlier: &[bool],
    plane: &Plane,
    delta: f64,
    d: DVec3,
    np: usize,
) -> Result<Linearised, CalibError> {
    let q0 = [0.0, 0.0, plane.offset, delta];
    let mut rows = Vec::new();
    let mut jtj = vec![0.0; np * np];
    let mut jtr = vec![0.0; np];
    let mut jtd = vec![0.0; np];
    for (i, ob) in obs.iter().enumerate() {
        if !inlier[i] {
            continue;
        }
        let Some(m0) = path_model(plane, &q0, ob.dir, &starts[i], d) else {
            continue;
        };
        let r = (ob.path_m - m0) / ob.sigma_m;
        let mut g = [0.0; 4];
        let mut ok = true;
        for (j, gj) in g.iter_mut().enumerate().take(np) {
            let h = 1e-7;
            let mut qp = q0;
            let mut qm = q0;
            qp[j] += h;
            qm[j] -= h;
            match (
                path_model(plane, &qp, ob.dir, &starts[i], d),
                path_model(plane, &qm, ob.dir, &starts[i], d),
            ) {
                (Some(u), Some(d)) => *gj = (u - d) / (2.0 * h) / ob.sigma_m,
                _ => ok = false,
            }
        }
        if !ok {
            continue;
        }
        for r_ in 0..np {
            jtr[r_] += g[r_] * r;
            jtd[r_] += g[r_] / ob.sigma_m;
            for c in 0..np {
                jtj[r_ * np + c] += g[r_] * g[c];
            }
        }
        rows.push((i, g, r));
    }
    if rows.len() < np + 1 {
        return Err(CalibError::TooFewPoints {
            needed: np + 1,
            got: rows.len(),
            detail: "inliers after RANSAC".into(),
        });
    }
    let Some(inv) = invert_spd(&jtj, np) else {
        return Err(CalibError::Degenerate {
            what: "fit_wall",
            detail: "normal equations are singular (are all rays parallel, or is time zero unconstrained?)".into(),
        });
    };
    Ok(Linearised {
        rows,
        jtj,
        inv,
        jtr,
        jtd,
    })
}

/// The residuals' spatial structure behind [`WallFit::robust_covariance`] (white noise
/// plus a smooth correlated field over the wall; docs/calibration.md §3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResidualModel {
    /// Scale of the independent part relative to the timing σ² (1: timing alone).
    pub white_scale: f64,
    /// RMS of the correlated part, metres of path.
    pub correlated_rms_m: f64,
    /// Its correlation length on the wall, metres.
    pub correlation_length_m: f64,
}

/// Pose covariance from the residuals' spatial structure: the path errors are modelled
/// as ε = timing noise (σ_i², scaled by c₀) + a smooth field of variance s² and
/// correlation exp(−d²/(2ℓ²)) over the wall (a wall that is not flat, a galvo-model
/// error: neighbouring spots err together). In whitened units K̃ = c₀I + s²K̃_ℓ; the
/// residuals are ẽ = Mε̃ with M = I − G(GᵀG)⁻¹Gᵀ (the plane absorbs the part of the field
/// it can mimic), so (c₀, s²) are fitted, for each ℓ on a grid, by least squares of
/// ẽ_iẽ_j against c₀M + s²MK̃_ℓM over all pairs i ≤ j (c₀ ≥ 1: the timing σ is a floor,
/// s² ≥ 0), and ℓ is the best fit. Then Cov(q̂) = A⁻¹GᵀK̃G A⁻¹, A = GᵀG (the sandwich of
/// generalised least squares with the fitted K̃). `None` with fewer than 2(k+2) points.
/// The sums are evaluated in O(n²) without n × n matrices (`crate::correlated`).
fn correlated_covariance(
    lin: &Linearised,
    plane: &Plane,
    starts: &[BeamStart],
    obs: &[RayObservation],
    np: usize,
    seed: u64,
) -> Option<(Vec<f64>, ResidualModel)> {
    let (u_ax, v_ax) = in_plane_axes(plane.normal);
    let spots: Vec<Spot> = lin
        .rows
        .iter()
        .map(|&(i, g, e)| {
            let w = obs[i].dir.normalize();
            let o = starts[i].origin;
            let p = plane.ray_range(o, w).map_or(o, |r| o + w * r);
            Spot {
                g,
                e,
                pos: (p.dot(u_ax), p.dot(v_ax)),
                sigma: obs[i].sigma_m,
            }
        })
        .collect();
    crate::correlated::correlated_covariance(&spots, &lin.inv, np, seed)
}

/// u = world x projected on the plane (world y when x is within 10° of the normal),
/// v = n × u.
pub fn in_plane_axes(n: DVec3) -> (DVec3, DVec3) {
    let pick = if n.x.abs() < 0.985 {
        DVec3::X
    } else {
        DVec3::Y
    };
    let u = (pick - n * pick.dot(n)).normalize();
    (u, n.cross(u))
}

fn orient(plane: &mut Plane, o: DVec3) {
    if plane.distance(o) < 0.0 {
        plane.normal = -plane.normal;
        plane.offset = -plane.offset;
    }
}

/// Weighted total least squares: the plane through the weighted centroid normal to
/// the smallest-eigenvalue direction of the weighted scatter matrix.
fn tls_plane(mask: &[bool], p: &dyn Fn(usize) -> DVec3, s: &dyn Fn(usize) -> f64) -> Option<Plane> {
    let (mut c, mut wsum) = (DVec3::ZERO, 0.0);
    for (i, &m) in mask.iter().enumerate() {
        if m {
            let w = 1.0 / s(i).powi(2);
            c += p(i) * w;
            wsum += w;
        }
    }
    if wsum.is_nan() || wsum <= 0.0 {
        return None;
    }
    c /= wsum;
    let mut m3 = [[0.0; 3]; 3];
    for (i, &m) in mask.iter().enumerate() {
        if m {
            let w = 1.0 / s(i).powi(2);
            let d = (p(i) - c).to_array();
            for r in 0..3 {
                for k in 0..3 {
                    m3[r][k] += w * d[r] * d[k];
                }
            }
        }
    }
    let (_, vecs) = sym3_eigen(m3);
    let n = DVec3::from_array(vecs[0]).normalize();
    n.is_finite().then(|| Plane {
        normal: n,
        offset: -n.dot(c),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_on_ray_inverts_the_direct_path() {
        let o = DVec3::new(0.0, 0.0, 0.0);
        let d = DVec3::new(0.1, -0.05, 0.02);
        for w in [DVec3::Z, DVec3::new(0.3, 0.2, 1.0).normalize()] {
            for r in [0.5, 1.3, 3.0] {
                let l = o + w * r;
                let path = (l - o).length() + (d - l).length();
                let got = range_on_ray(o, d, w, path).expect("on ray");
                assert!((got - r).abs() < 1e-12, "{got} vs {r}");
            }
        }
        assert!(range_on_ray(o, d, DVec3::Z, 0.05).is_none());
    }

    #[test]
    fn bad_observations_are_errors_not_panics() {
        let o = DVec3::ZERO;
        let nan = RayObservation {
            dir: DVec3::Z,
            path_m: f64::NAN,
            sigma_m: 1e-3,
        };
        let opts = WallFitOptions::default();
        assert!(matches!(
            fit_wall(&[nan; 10], o, o, &opts),
            Err(CalibError::TooFewPoints { .. })
        ));
        // Ten identical rays: every RANSAC sample is degenerate.
        let same = RayObservation {
            dir: DVec3::Z,
            path_m: 2.0,
            sigma_m: 1e-3,
        };
        assert!(fit_wall(&[same; 10], o, o, &opts).is_err());
        let zero = RayObservation {
            dir: DVec3::ZERO,
            path_m: 2.0,
            sigma_m: 1e-3,
        };
        assert!(fit_wall(&[zero; 10], o, o, &opts).is_err());
        assert!(fit_wall(&[same; 10], DVec3::splat(f64::NAN), o, &opts).is_err());
    }

    #[test]
    fn options_parse_from_partial_json() {
        let o: WallFitOptions = serde_json::from_str(r#"{"seed": 3}"#).expect("parse");
        assert_eq!(o.seed, 3);
        assert!(serde_json::from_str::<WallFitOptions>(r#"{"sede": 3}"#).is_err());
    }

    #[test]
    fn galvo_direction_is_unit_and_follows_the_angles() {
        let w = galvo_direction([0.2, -0.1]);
        assert!((w.length() - 1.0).abs() < 1e-15);
        assert!((w.x / w.z - 0.2f64.tan()).abs() < 1e-12);
        assert!((w.y - (-0.1f64).sin()).abs() < 1e-15);
        let g = GalvoModel {
            beta: [[-0.07, 0.0], [0.0, 0.07]],
            epsilon: [0.0, 0.0],
        };
        assert!((g.angles([-2.0, 1.0])[0] - 0.14).abs() < 1e-15);
    }

    #[test]
    fn galvo_voltages_invert_the_direction_and_bad_input_is_an_error() {
        // The Onsite galvo_parameters.mat values (cross-talk included).
        let g = GalvoModel {
            beta: [
                [-0.0697190621, -5.80614414e-6],
                [3.78660531e-6, 0.0697576194],
            ],
            epsilon: [-2.41074824e-5, -6.02407761e-6],
        };
        for v in [[0.0, 0.0], [-2.1, 0.1], [3.0, -4.0]] {
            let back = g.voltages(g.direction(v));
            assert!(
                (back[0] - v[0]).abs() < 1e-12 && (back[1] - v[1]).abs() < 1e-12,
                "{back:?} vs {v:?}"
            );
        }
        let dirs = g.directions(&[[0.0, 1.0], [1.0, 0.0]]).expect("finite");
        assert_eq!(dirs.len(), 2);
        let err = g
            .directions(&[[0.0, 1.0], [f64::NAN, 0.0]])
            .expect_err("must be rejected")
            .to_string();
        assert!(err.contains("scan point 1"), "{err}");
        let singular = GalvoModel {
            beta: [[0.07, 0.07], [0.07, 0.07]],
            epsilon: [0.0; 2],
        };
        assert!(singular
            .directions(&[[0.0, 0.0]])
            .expect_err("must be rejected")
            .to_string()
            .contains("singular"));
        let inf = GalvoModel {
            beta: [[f64::INFINITY, 0.0], [0.0, 0.07]],
            epsilon: [0.0; 2],
        };
        assert!(inf.validate().is_err());
    }
}
