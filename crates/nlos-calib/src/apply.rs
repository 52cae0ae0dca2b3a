//! Applying a calibration to a measured capture: the scan points move onto the
//! calibrated wall and the time axis is relabelled by time zero ([`apply_to_capture`]),
//! the gain Γ(s) is flattened for the linear methods ([`flatten_gain`]), and the
//! calibration's own uncertainty is propagated to arrival times ([`delay_uncertainty`]).
//! (`nlos render --calibration` applies the same calibration to a scene; that joins
//! calibration and render types, so it lives in the CLI.)

use crate::{CalibError, Calibration, PointStatus};
use nlos_core::{Capture, DVec3, PathTiming, ScanPoints, M_PER_PS};

/// A capture's scan points move to where the calibration puts them: each point's ray
/// meets the calibrated wall (missed and outlier points are projected onto the plane);
/// and its time axis is relabelled by time zero (measured path = true path +
/// `time_zero_m`, so bin 0 starts at `t_start − time_zero_m` of true path — the same
/// labels `apply_to_job` gives a render, so a calibrated render and a calibrated capture
/// compare bin for bin).
pub fn apply_to_capture(cal: &Calibration, cap: &mut Capture) -> Result<(), CalibError> {
    if !cal.time_zero_m.is_finite() {
        return Err(CalibError::TimeZero {
            value: cal.time_zero_m,
        });
    }
    if cal.points.len() != cap.sensors.len() {
        return Err(CalibError::OtherScan {
            calibration: cal.points.len(),
            capture: cap.sensors.len(),
        });
    }
    let n = cal.wall.normal;
    let project = |p: DVec3| p - n * (n.dot(p) + cal.wall.offset);
    let points: Vec<_> = cal
        .points
        .iter()
        .zip(&cap.sensors.points)
        .map(|(c, &p)| match (c.status, c.wall_point) {
            (PointStatus::Inlier, Some(w)) => w,
            _ => project(p),
        })
        .collect();
    let same_lasers = cap.lasers == cap.sensors;
    let sensors = ScanPoints::new(points, vec![n; cap.sensors.len()], cap.sensors.grid)?;
    if same_lasers {
        cap.lasers = sensors.clone();
    }
    cap.sensors = sensors;
    cap.time.t_start_m -= cal.time_zero_m;
    Ok(())
}

/// Eq. S14: a measurement carries the gain Γ(s) of its sensor point, and backprojection,
/// FBP, LCT and f-k assume one gain for the whole wall. With a calibrated Γ map (one
/// value per sensor point, all measured and positive), each transient is divided by
/// Γ(s)/mean Γ, which keeps the capture's scale. Returns the mean Γ, or why the map was
/// not applied (the capture then stays as it was).
pub fn flatten_gain(cal: &Calibration, cap: &mut Capture) -> std::result::Result<f64, String> {
    let n = cap.sensors.len();
    let usable = |g: &Option<f64>| matches!(g, Some(v) if v.is_finite() && *v > 0.0);
    if cal.gamma_map.len() != n || !cal.gamma_map.iter().all(usable) {
        return Err(format!(
            "calibration Γ map has {} points ({} missing or not positive) for {n} sensor points: \
             the capture's gain is left as measured",
            cal.gamma_map.len(),
            cal.gamma_map.iter().filter(|g| !usable(g)).count()
        ));
    }
    let gamma: Vec<f64> = cal.gamma_map.iter().map(|g| g.unwrap_or(1.0)).collect();
    let mean = gamma.iter().sum::<f64>() / n as f64;
    for k in 0..cap.n_transients() {
        let scale = (mean / gamma[cap.pair(k).1]) as f32;
        cap.transient_mut(k).iter_mut().for_each(|v| *v *= scale);
    }
    Ok(mean)
}

/// How far the calibration's own uncertainty lets the arrival times move, in the
/// diagnoser's delay parameters (1σ, ps): the wall-pose covariance of (n, w) (and
/// `time_zero_sigma_m`) propagated to the device legs of each transient, then projected
/// by least squares onto `time_zero` + `point_delay` (t₀ + d_x·x_k + d_y·y_k, with the
/// diagnoser's scan coordinates x, y ∈ [−1, 1]). `rms_ps` is the RMS over the scan of the
/// per-transient delay σ.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DelayUncertainty {
    pub time_zero_ps: f64,
    pub d_x_ps: f64,
    pub d_y_ps: f64,
    pub rms_ps: f64,
}

/// [`DelayUncertainty`] of `cal` for the scan of `cap` (already moved onto the calibrated
/// wall). `None` when the capture's time axis excludes the device legs (a pose error then
/// moves scan points rather than arrival times) or the geometry is degenerate. The legs
/// are taken along fixed rays: o → laser point and d → sensor point (the galvo and the
/// SPAD's line of sight), each ending on the plane n·x + w = 0.
pub fn delay_uncertainty(
    cal: &Calibration,
    cap: &Capture,
    xy: &[[f64; 2]],
) -> Option<DelayUncertainty> {
    if cap.time.timing != PathTiming::IncludeDeviceLegs || xy.len() != cap.n_transients() {
        return None;
    }
    let (o, d) = (cap.laser_origin, cap.sensor_origin);
    let leg = |from: DVec3, to: DVec3, n: DVec3, w: f64| -> f64 {
        let dir = (to - from).normalize_or_zero();
        -(w + n.dot(from)) / n.dot(dir)
    };
    let path = |k: usize, n: DVec3, w: f64| {
        let ((l, _), (s, _)) = cap.pair_points(k);
        leg(o, l, n, w) + leg(d, s, n, w)
    };
    let (n0, w0) = (cal.wall.normal, cal.wall.offset);
    let h = 1e-7;
    // Jacobian of each transient's delay (ps) with respect to (n_x, n_y, n_z, w).
    let jac: Vec<[f64; 4]> = (0..xy.len())
        .map(|k| {
            let mut g = [0.0; 4];
            for (i, gi) in g.iter_mut().enumerate() {
                let mut e = [0.0; 4];
                e[i] = h;
                let n1 = n0 + DVec3::new(e[0], e[1], e[2]);
                let (p, m) = (path(k, n1, w0 + e[3]), path(k, 2.0 * n0 - n1, w0 - e[3]));
                *gi = (p - m) / (2.0 * h) / M_PER_PS;
            }
            g
        })
        .collect();
    if jac.iter().flatten().any(|v| !v.is_finite()) {
        return None;
    }
    // Least-squares projector onto [1, x, y]: P = (AᵀA)⁻¹Aᵀ (3 × n).
    let mut ata = [[0.0; 3]; 3];
    for q in xy {
        let a = [1.0, q[0], q[1]];
        for i in 0..3 {
            for j in 0..3 {
                ata[i][j] += a[i] * a[j];
            }
        }
    }
    let inv = nlos_core::numerics::invert3(ata)?;
    let c = &cal.wall.covariance;
    let t0_var = (cal.time_zero_sigma_m / M_PER_PS).powi(2);
    // Coefficient covariance: (P J) C (P J)ᵀ, plus time zero's own variance on t₀.
    let mut pj = [[0.0; 4]; 3];
    for (q, g) in xy.iter().zip(&jac) {
        let a = [1.0, q[0], q[1]];
        for i in 0..3 {
            let pi: f64 = (0..3).map(|j| inv[i][j] * a[j]).sum();
            for m in 0..4 {
                pj[i][m] += pi * g[m];
            }
        }
    }
    let quad = |u: &[f64; 4]| -> f64 {
        (0..4)
            .map(|i| (0..4).map(|j| u[i] * c[i][j] * u[j]).sum::<f64>())
            .sum()
    };
    let rms = (jac.iter().map(quad).sum::<f64>() / jac.len() as f64 + t0_var).sqrt();
    Some(DelayUncertainty {
        time_zero_ps: (quad(&pj[0]) + t0_var).max(0.0).sqrt(),
        d_x_ps: quad(&pj[1]).max(0.0).sqrt(),
        d_y_ps: quad(&pj[2]).max(0.0).sqrt(),
        rms_ps: rms,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nlos_core::{CaptureMode, TimeAxis};

    /// A confocal 5 × 5 scan of the wall z = 1 (n = −z, w = 1) from o = d = 0 over
    /// ±`half` rad, and a calibration whose covariance is `cov`.
    fn setup(half: f64, cov: [[f64; 4]; 4]) -> (Calibration, Capture, Vec<[f64; 2]>) {
        let mut pts = Vec::new();
        let mut xy = Vec::new();
        for i in 0..5 {
            for j in 0..5 {
                let (x, y) = (i as f64 / 2.0 - 1.0, j as f64 / 2.0 - 1.0);
                pts.push(DVec3::new((x * half).tan(), (y * half).tan(), 1.0));
                xy.push([x, y]);
            }
        }
        let scan = ScanPoints::new(pts, vec![-DVec3::Z; 25], Some([5, 5])).expect("scan");
        let time = TimeAxis::from_ps(16, 4.0, 0.0, PathTiming::IncludeDeviceLegs);
        let cap = Capture::zeros(
            CaptureMode::Confocal,
            DVec3::ZERO,
            DVec3::ZERO,
            scan.clone(),
            scan,
            time,
        )
        .expect("capture");
        let text = format!(
            r#"{{"wall": {{"normal": [0, 0, -1], "offset": 1, "centre": [0, 0, 1], "u_axis": [1, 0, 0],
            "v_axis": [0, 1, 0], "covariance": {cov:?}, "normal_sigma_deg": 0, "offset_sigma_m": 0,
            "chi2_per_dof": 1}}, "jitter": {{"mu_ps": 1200, "sigma_ps": 60, "kappa0_ps": 120, "kappa1": 0.05,
            "gamma": 0}}, "bias_per_bin": 0, "time_zero_m": 0, "time_zero_sigma_m": 0, "time_zero_ps": 0,
            "gamma_scale": 1, "gamma_map": [], "z_max_m": null, "points": []}}"#
        );
        (Calibration::from_json(&text).expect("calibration"), cap, xy)
    }

    #[test]
    fn offset_and_tilt_uncertainty_propagate_to_the_delay_parameters_in_closed_form() {
        // Offset only, σ_w = 1 mm: each confocal delay is 2w/cos θ_k; the pattern is even in
        // x and y, so all of it lands on t₀ = mean(2/cos θ_k)·σ_w/c and none on the slopes.
        let sw = 1e-3;
        let mut cov = [[0.0; 4]; 4];
        cov[3][3] = sw * sw;
        let (cal, cap, xy) = setup(0.2, cov);
        let u = delay_uncertainty(&cal, &cap, &xy).expect("legs included");
        let mean: f64 = cap
            .sensors
            .points
            .iter()
            .map(|p| 2.0 * p.length() / p.z)
            .sum::<f64>()
            / 25.0;
        let want = mean * sw / M_PER_PS;
        assert!(
            (u.time_zero_ps - want).abs() < 1e-6 * want,
            "{} vs {want}",
            u.time_zero_ps
        );
        assert!(u.d_x_ps < 1e-6 * want && u.d_y_ps < 1e-6 * want, "{u:?}");
        // Tilt about y only, σ_α = 1 mrad (n moves along x): over ±0.02 rad the delay
        // 2w/cos(θ+α) changes by 2w·tan θ·sec θ·α ≈ 2w·θ·α, linear in x = θ/0.02, so
        // d_x = 2w·0.02·σ_α/c (to O(θ²)) and nothing on t₀ or d_y.
        let sa = 1e-3;
        let mut cov = [[0.0; 4]; 4];
        cov[0][0] = sa * sa;
        let (cal, cap, xy) = setup(0.02, cov);
        let u = delay_uncertainty(&cal, &cap, &xy).expect("legs included");
        let want = 2.0 * 0.02 * sa / M_PER_PS;
        assert!(
            (u.d_x_ps - want).abs() < 2e-3 * want,
            "{} vs {want}",
            u.d_x_ps
        );
        assert!(
            u.time_zero_ps < 1e-3 * want && u.d_y_ps < 1e-6 * want,
            "{u:?}"
        );
        // Without the device legs on the time axis the pose does not move arrival times.
        let mut cap2 = cap.clone();
        cap2.time.timing = PathTiming::ExcludeDeviceLegs;
        assert!(delay_uncertainty(&cal, &cap2, &xy).is_none());
    }

    #[test]
    fn apply_to_capture_moves_points_onto_the_wall_and_relabels_time_zero() {
        let (mut cal, cap, _) = setup(0.2, [[0.0; 4]; 4]);
        let mut moved = cap.clone();
        cal.time_zero_m = 0.3;
        cal.points = vec![
            crate::PointCalibration {
                status: PointStatus::Missed,
                direct_path_m: None,
                direct_path_sigma_m: None,
                measured_delay_ps: None,
                model_delay_ps: None,
                wall_point: None,
                direct_counts: None,
                gamma: None,
            };
            25
        ];
        cal.wall.offset = 1.1; // the calibrated wall at z = 1.1
        apply_to_capture(&cal, &mut moved).expect("same scan");
        assert!((moved.time.t_start_m - (cap.time.t_start_m - 0.3)).abs() < 1e-15);
        for p in &moved.sensors.points {
            assert!((p.z - 1.1).abs() < 1e-12, "{p:?}");
        }
        cal.points.pop();
        assert!(apply_to_capture(&cal, &mut cap.clone()).is_err());
    }

    #[test]
    fn flatten_gain_divides_each_transient_by_its_relative_gamma() {
        let (mut cal, mut cap, _) = setup(0.2, [[0.0; 4]; 4]);
        // The wall as a measurement sees it: transient k scaled by Γ_k (Eq. S14).
        let gamma: Vec<f64> = (0..25).map(|k| 0.5 + 0.1 * k as f64).collect();
        for (k, g) in gamma.iter().enumerate() {
            for (t, v) in cap.transient_mut(k).iter_mut().enumerate() {
                *v = (*g * (1.0 + t as f64)) as f32;
            }
        }
        let before = cap.total();
        let mut flat = cap.clone();
        cal.gamma_map = gamma.iter().map(|&g| Some(g)).collect();
        let mean = flatten_gain(&cal, &mut flat).expect("a full map");
        assert!((mean - gamma.iter().sum::<f64>() / 25.0).abs() < 1e-12);
        for k in 0..25 {
            for (t, v) in flat.transient(k).iter().enumerate() {
                let want = mean * (1.0 + t as f64);
                assert!(
                    (*v as f64 - want).abs() < 1e-5 * want,
                    "k {k} t {t}: {v} vs {want}"
                );
            }
        }
        assert!(
            (flat.total() - before).abs() < 1e-5 * before,
            "the scale is kept"
        );
        // A missed point, a zero gain or a map of another scan leave the capture alone.
        for bad in [
            {
                let mut m = cal.gamma_map.clone();
                m[3] = None;
                m
            },
            {
                let mut m = cal.gamma_map.clone();
                m[7] = Some(0.0);
                m
            },
            cal.gamma_map[..24].to_vec(),
        ] {
            let mut c = cal.clone();
            c.gamma_map = bad;
            let mut same = cap.clone();
            let why = flatten_gain(&c, &mut same).expect_err("not applicable");
            assert!(why.contains("Γ map"), "{why}");
            assert_eq!(same.data, cap.data);
        }
    }
}
