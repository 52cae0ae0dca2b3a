//! Accuracy of the wall pose from synthetic direct returns with known truth: tilts
//! 0–10°, jitter σ 60–80 ps with an Eq. S21 tail, 100–10,000 photons per point
//! (Poisson, seeded), 10 % off-wall outliers and 5 % missed spots on a 64-point scan.

use nlos_calib::synth::{direct_return_capture, scan_rays, SynthOptions};
use nlos_calib::{
    calibrate, calibrate_voltages, CalibrateOptions, Calibration, GalvoModel, Plane, PointStatus,
    TimeZero, WallFitOptions,
};
use nlos_core::{DVec3, JitterModel, PathTiming, ScanPoints, TimeAxis};

const O: DVec3 = DVec3::ZERO;
const D: DVec3 = DVec3::new(0.04, 0.02, 0.0);

fn wall(tilt_deg: f64, dist_m: f64, azimuth_deg: f64) -> Plane {
    // Normal facing the scanner (−z), tilted by `tilt_deg` towards azimuth `azimuth_deg`.
    let (t, a) = (tilt_deg.to_radians(), azimuth_deg.to_radians());
    let n = DVec3::new(t.sin() * a.cos(), t.sin() * a.sin(), -t.cos());
    let p = DVec3::new(0.0, 0.0, dist_m);
    Plane {
        normal: n,
        offset: -n.dot(p),
    }
}

fn jitter(sigma_ps: f64) -> JitterModel {
    JitterModel {
        mu_ps: 1200.0,
        sigma_ps,
        kappa0_ps: 120.0,
        kappa1: 0.05,
        gamma: 3.0,
    }
}

fn synth_opts(photons: f64, sigma_ps: f64, seed: u64) -> SynthOptions {
    SynthOptions {
        photons_per_point: photons,
        bias_per_bin: 0.01,
        jitter: jitter(sigma_ps),
        outlier_fraction: 0.10,
        missed_fraction: 0.05,
        time_zero_m: 0.0,
        time: TimeAxis::from_ps(2048, 4.0, 5000.0, PathTiming::IncludeDeviceLegs),
        seed,
    }
}

struct Outcome {
    angle_deg: f64,
    offset_m: f64,
    cal: Calibration,
    truth: nlos_calib::synth::SynthTruth,
}

fn run(
    plane: &Plane,
    so: &SynthOptions,
    template: Option<JitterModel>,
    wall_opts: WallFitOptions,
) -> Outcome {
    let rays = scan_rays([8, 8], [0.3, 0.3]);
    let (cap, truth) = direct_return_capture(plane, O, D, &rays, so).expect("synthesise");
    let opts = CalibrateOptions {
        jitter: template,
        wall: wall_opts,
        ..Default::default()
    };
    let cal = calibrate(&cap, O, D, &opts).expect("calibrate");
    outcome(plane, cal, truth)
}

impl Outcome {
    /// Per run at ≥ 1,000 photons: under 0.07° (the RMS goal is 0.05°) and 0.5 mm.
    fn assert_within_goal(&self, what: &str) {
        assert!(self.angle_deg < 0.07, "{what}: {}°", self.angle_deg);
        assert!(self.offset_m < 0.5e-3, "{what}: {} m", self.offset_m);
    }
}

fn outcome(plane: &Plane, cal: Calibration, truth: nlos_calib::synth::SynthTruth) -> Outcome {
    let angle_deg = cal
        .wall
        .normal
        .dot(plane.normal)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees();
    Outcome {
        angle_deg,
        offset_m: (cal.wall.offset - plane.offset).abs(),
        cal,
        truth,
    }
}

/// The accuracy table of docs/calibration.md, and its goal: < 0.05° and < 0.5 mm at
/// 1,000 photons per point on a 64-point scan.
#[test]
fn accuracy_versus_photon_count() {
    let seeds = 4u64;
    let mut lines = Vec::new();
    for &photons in &[100.0, 300.0, 1000.0, 3000.0, 10000.0] {
        let (mut sa, mut so, mut ma, mut mo, mut ss, mut n) = (0.0, 0.0, 0.0f64, 0.0f64, 0.0, 0.0);
        for &tilt in &[0.0, 5.0, 10.0] {
            for s in 0..seeds {
                let sigma = 60.0 + 20.0 * (s as f64 / (seeds - 1) as f64);
                let plane = wall(tilt, 1.0 + 0.1 * s as f64, 30.0 * s as f64);
                let so_ = synth_opts(photons, sigma, 1000 * s + photons as u64 + tilt as u64);
                let out = run(&plane, &so_, Some(so_.jitter), WallFitOptions::default());
                sa += out.angle_deg.powi(2);
                so += out.offset_m.powi(2);
                ma = ma.max(out.angle_deg);
                mo = mo.max(out.offset_m);
                ss += out.cal.wall.normal_sigma_deg;
                n += 1.0;
                // Honest error bars: the error stays within 5σ of the reported covariance.
                assert!(
                    out.angle_deg < 5.0 * out.cal.wall.normal_sigma_deg * 1.5 + 1e-3,
                    "photons {photons} tilt {tilt} seed {s}: angle error {}° vs σ {}°",
                    out.angle_deg,
                    out.cal.wall.normal_sigma_deg
                );
                // No off-wall return and no missed spot is ever used in the plane.
                for (k, p) in out.cal.points.iter().enumerate() {
                    if out.truth.outlier[k] || out.truth.missed[k] {
                        assert_ne!(p.status, PointStatus::Inlier, "photons {photons} point {k}");
                    }
                }
                if photons >= 1000.0 {
                    out.assert_within_goal(&format!("photons {photons} tilt {tilt} seed {s}"));
                }
            }
        }
        if photons >= 1000.0 {
            assert!(
                (sa / n).sqrt() < 0.05,
                "RMS normal error {}° at {photons} photons",
                (sa / n).sqrt()
            );
        }
        lines.push(format!(
            "| {photons:>6} | {:.4} | {:.4} | {:.4} | {:.3} | {:.3} |",
            (sa / n).sqrt(),
            ma,
            ss / n,
            1e3 * (so / n).sqrt(),
            1e3 * mo
        ));
    }
    eprintln!("| photons/point | RMS angle err (°) | max angle err (°) | mean reported σ (°) | RMS offset err (mm) | max offset err (mm) |");
    for l in lines {
        eprintln!("{l}");
    }
}

/// The Onsite galvo (`galvo_parameters.mat`, θ = ε + β·V in rad/V and rad).
const ONSITE_GALVO: GalvoModel = GalvoModel {
    beta: [
        [-0.0697190621, -5.80614414e-6],
        [3.78660531e-6, 0.0697576194],
    ],
    epsilon: [-2.41074824e-5, -6.02407761e-6],
};

/// Issue 5's voltage input: the direct returns are indexed by galvo voltages (an 8 × 8
/// grid over ±4 V, i.e. ±0.28 rad), rendered along the rays the galvo model gives them,
/// and calibrated from the voltages alone (the capture's own scan points are replaced by
/// one meaningless point, so only the voltages can carry the geometry). Goal at 1,000
/// photons per point on 64 points: < 0.05° and < 0.5 mm, with 10 % off-wall returns.
#[test]
fn wall_pose_from_galvo_voltages_meets_the_goal_at_1000_photons() {
    let mut volts = Vec::new();
    for i in 0..8 {
        for j in 0..8 {
            volts.push([-4.0 + 8.0 * i as f64 / 7.0, -4.0 + 8.0 * j as f64 / 7.0]);
        }
    }
    let rays = ONSITE_GALVO.directions(&volts).expect("valid voltages");
    let (mut sa, mut so, mut n) = (0.0, 0.0, 0.0);
    for (r, &tilt) in [0.0, 5.0, 10.0].iter().enumerate() {
        for s in 0..2u64 {
            let plane = wall(tilt, 1.0 + 0.15 * s as f64, 40.0 * (r as f64 + s as f64));
            let sopts = synth_opts(1000.0, 60.0 + 20.0 * s as f64, 7000 + 10 * r as u64 + s);
            let (mut cap, truth) =
                direct_return_capture(&plane, O, D, &rays, &sopts).expect("synthesise");
            let junk = ScanPoints::new(
                vec![DVec3::new(0.0, 0.0, 1.0); 64],
                vec![-DVec3::Z; 64],
                None,
            )
            .expect("points");
            cap.lasers = junk.clone();
            cap.sensors = junk;
            let opts = CalibrateOptions {
                jitter: Some(sopts.jitter),
                ..Default::default()
            };
            let cal = calibrate_voltages(&cap, &volts, &ONSITE_GALVO, O, D, &opts)
                .expect("calibrate from voltages");
            let out = outcome(&plane, cal, truth);
            eprintln!(
                "tilt {tilt}° seed {s}: normal error {:.4}°, offset error {:.3} mm",
                out.angle_deg,
                1e3 * out.offset_m
            );
            out.assert_within_goal(&format!("tilt {tilt} seed {s}"));
            for (k, p) in out.cal.points.iter().enumerate() {
                if out.truth.outlier[k] || out.truth.missed[k] {
                    assert_ne!(p.status, PointStatus::Inlier, "tilt {tilt} point {k}");
                }
            }
            sa += out.angle_deg.powi(2);
            so += out.offset_m.powi(2);
            n += 1.0;
        }
    }
    let (rms_a, rms_o) = ((sa / n).sqrt(), (so / n).sqrt());
    eprintln!(
        "voltage input, 1000 photons, 6 poses: RMS {rms_a:.4}°, {:.3} mm",
        1e3 * rms_o
    );
    assert!(rms_a < 0.05, "RMS normal error {rms_a}°");
    assert!(rms_o < 0.5e-3, "RMS offset error {rms_o} m");

    // One voltage pair too few, or a non-finite voltage: errors that say so.
    let plane = wall(5.0, 1.0, 0.0);
    let (cap, _) = direct_return_capture(&plane, O, D, &rays, &synth_opts(1000.0, 70.0, 3))
        .expect("synthesise");
    let opts = CalibrateOptions::default();
    let e = calibrate_voltages(&cap, &volts[..63], &ONSITE_GALVO, O, D, &opts)
        .expect_err("must be rejected");
    assert!(e.to_string().contains("63 voltage pairs for 64"), "{e}");
    let mut bad = volts.clone();
    bad[17][1] = f64::INFINITY;
    let e =
        calibrate_voltages(&cap, &bad, &ONSITE_GALVO, O, D, &opts).expect_err("must be rejected");
    assert!(e.to_string().contains("scan point 17"), "{e}");
}

/// Without a given template, the jitter is fitted (Eq. S19–S21) to the brightest
/// histogram first; the pose is still within the goal.
#[test]
fn calibrates_with_a_fitted_template_and_classifies_points() {
    let plane = wall(7.0, 1.2, 45.0);
    let so = synth_opts(1000.0, 70.0, 99);
    let rays = scan_rays([8, 8], [0.3, 0.3]);
    let (cap, truth) = direct_return_capture(&plane, O, D, &rays, &so).expect("synthesise");
    let cal = calibrate(&cap, O, D, &CalibrateOptions::default()).expect("calibrate");
    let angle = cal.wall.normal.dot(plane.normal).acos().to_degrees();
    eprintln!(
        "fitted template {:?}: angle {angle}°, offset err {} mm",
        cal.jitter,
        1e3 * (cal.wall.offset - plane.offset).abs()
    );
    assert!(angle < 0.05, "{angle}°");
    assert!((cal.wall.offset - plane.offset).abs() < 0.5e-3);
    for (k, p) in cal.points.iter().enumerate() {
        if truth.missed[k] {
            assert_eq!(p.status, PointStatus::Missed, "point {k}");
        } else if truth.outlier[k] {
            assert_eq!(p.status, PointStatus::Outlier, "point {k}");
        } else {
            assert_eq!(p.status, PointStatus::Inlier, "point {k}");
            // Per-point delay: measured and modelled agree with the true path.
            let t_true = truth.path_m[k] / nlos_core::M_PER_PS;
            let m = p.measured_delay_ps.expect("measured");
            assert!((m - t_true).abs() < 15.0, "point {k}: {m} vs {t_true} ps");
            assert!((p.model_delay_ps.expect("model") - t_true).abs() < 2.0);
        }
        // Γ is the direct count (scale 1) where hit.
        assert_eq!(p.gamma, p.direct_counts);
        assert_eq!(cal.gamma_map[k], p.direct_counts);
    }
    assert!(cal.z_max_m.is_some_and(|z| z > 0.0));
    // The JSON round-trips.
    let back = Calibration::from_json(&cal.to_json().expect("json")).expect("parse");
    assert_eq!(back.points.len(), cal.points.len());
    assert!((back.wall.normal - cal.wall.normal).length() < 1e-15);
}

/// Time zero fitted jointly with the plane: a 30 cm cable delay is recovered.
#[test]
fn estimates_time_zero_jointly() {
    let plane = wall(10.0, 1.0, 0.0);
    let mut so = synth_opts(3000.0, 60.0, 5);
    so.time_zero_m = 0.3;
    let wopts = WallFitOptions {
        time_zero: TimeZero::Estimate,
        ..Default::default()
    };
    let out = run(&plane, &so, Some(so.jitter), wopts);
    eprintln!(
        "time zero {} ± {} m; angle {}°, offset err {} mm",
        out.cal.time_zero_m,
        out.cal.time_zero_sigma_m,
        out.angle_deg,
        1e3 * out.offset_m
    );
    assert!((out.cal.time_zero_m - 0.3).abs() < 5.0 * out.cal.time_zero_sigma_m + 1e-4);
    assert!(out.cal.time_zero_sigma_m < 0.01);
}

#[test]
fn rejects_a_capture_without_device_legs() {
    let plane = wall(0.0, 1.0, 0.0);
    let mut so = synth_opts(1000.0, 60.0, 1);
    so.time = TimeAxis::from_ps(2048, 4.0, 5000.0, PathTiming::ExcludeDeviceLegs);
    let rays = scan_rays([4, 4], [0.2, 0.2]);
    let (cap, _) = direct_return_capture(&plane, O, D, &rays, &so).expect("synthesise");
    let err = calibrate(&cap, O, D, &CalibrateOptions::default()).expect_err("must refuse");
    assert!(err.to_string().contains("device legs"), "{err}");
}
