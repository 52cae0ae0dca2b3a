//! The Onsite system's real geometry: its relay wall (`miscali_0.mat`: n·x + w = 0, a
//! wall tilted ~42° to the scanner axis) and its galvo model (`galvo_parameters.mat`).

use nlos_calib::synth::{direct_return_capture, SynthOptions};
use nlos_calib::{calibrate, AuthorsJitterFit, CalibrateOptions, GalvoModel, Plane, PointStatus};
use nlos_core::{DVec3, PathTiming, TimeAxis};
use nlos_io::mat::read_mat;
use nlos_testkit::data::shared_data_file;

#[test]
fn recovers_the_onsite_wall_from_synthetic_direct_returns_on_its_real_scan() {
    let Some(p) = shared_data_file("onsite/miscali_0.mat") else {
        return;
    };
    let m = read_mat(&p).expect("read miscali_0.mat");
    let z = m.get("z_basis").expect("z_basis").data.clone();
    let w = m.scalar("w").expect("w");
    let c = m.get("coordinates").expect("coordinates");
    assert_eq!(c.dims, vec![3, 4096]);
    let n = DVec3::new(z[0], z[1], z[2]);
    let pts: Vec<DVec3> = (0..4096)
        .map(|k| DVec3::new(c.data[3 * k], c.data[3 * k + 1], c.data[3 * k + 2]))
        .collect();
    // The file's convention is ours: the scan points satisfy n·x + w = 0, n·o + w > 0.
    for q in &pts {
        assert!((n.dot(*q) + w).abs() < 1e-9);
    }
    assert!(w > 0.0);
    let truth = Plane {
        normal: n,
        offset: w,
    };
    // 64 of the 4,096 scan points (every 64th: all rows, spread columns).
    let rays: Vec<DVec3> = (0..64)
        .map(|i| pts[i * 64 + (i % 8) * 8].normalize())
        .collect();
    let jitter = AuthorsJitterFit {
        mu: 300.54,
        sigma: 13.50,
        kappa0: -29.80,
        kappa1: -0.0492,
        gamma: 4.78,
        t0: 219.13,
        b: 1.3e-4,
    }
    .to_jitter_model(4.0, 1.0)
    .0;
    let so = SynthOptions {
        photons_per_point: 1000.0,
        bias_per_bin: 0.02,
        jitter,
        outlier_fraction: 0.1,
        missed_fraction: 0.05,
        time_zero_m: 0.0,
        time: TimeAxis::from_ps(4096, 4.0, 5000.0, PathTiming::IncludeDeviceLegs),
        seed: 42,
    };
    // Laser and SPAD share the scanner (quasi-confocal): d = o.
    let (o, d) = (DVec3::ZERO, DVec3::ZERO);
    let (cap, truth_pts) = direct_return_capture(&truth, o, d, &rays, &so).expect("synthesise");
    let cal = calibrate(
        &cap,
        o,
        d,
        &CalibrateOptions {
            jitter: Some(jitter),
            ..Default::default()
        },
    )
    .expect("calibrate");
    let angle = cal.wall.normal.dot(n).clamp(-1.0, 1.0).acos().to_degrees();
    let off = (cal.wall.offset - w).abs();
    eprintln!(
        "Onsite wall: normal error {angle:.4}° (σ {:.4}°/axis), offset error {:.3} mm",
        cal.wall.normal_sigma_deg,
        1e3 * off
    );
    assert!(angle < 0.05, "{angle}°");
    assert!(off < 0.5e-3, "{off} m");
    // Wall points of the inliers reproduce the file's scan coordinates.
    let mut worst = 0.0f64;
    for (k, p) in cal.points.iter().enumerate() {
        if p.status == PointStatus::Inlier {
            let q = p.wall_point.expect("on wall");
            worst = worst.max((q - pts[k * 64 + (k % 8) * 8]).length());
        }
        assert_eq!(p.status == PointStatus::Missed, truth_pts.missed[k]);
    }
    assert!(worst < 2e-3, "worst scan-point error {worst} m");
}

#[test]
fn galvo_model_from_the_onsite_parameters() {
    let (Some(gp), Some(vp)) = (
        shared_data_file("onsite/galvo_parameters.mat"),
        shared_data_file("onsite/jitter_galvo_voltages.mat"),
    ) else {
        return;
    };
    let g = read_mat(&gp).expect("read galvo_parameters.mat");
    let beta = g.get("beta").expect("beta");
    let eps = g.get("epsilon").expect("epsilon");
    assert_eq!(beta.dims, vec![2, 2]);
    // MATLAB column-major: beta(r, c) = data[r + 2c].
    let galvo = GalvoModel {
        beta: [[beta.data[0], beta.data[2]], [beta.data[1], beta.data[3]]],
        epsilon: [eps.data[0], eps.data[1]],
    };
    let v = read_mat(&vp).expect("read jitter_galvo_voltages.mat");
    let volts = v.get("voltage_jitter").expect("voltage_jitter");
    assert_eq!(volts.dims, vec![2, 16]);
    for k in 0..16 {
        let vk = [volts.data[2 * k], volts.data[2 * k + 1]];
        let th = galvo.angles(vk);
        let dir = galvo.direction(vk);
        assert!((dir.length() - 1.0).abs() < 1e-12);
        // ≈ 0.07 rad/V optical: −2 V → +0.14 rad in x, ±0.1 V → ±0.007 rad in y.
        assert!(th[0] > 0.12 && th[0] < 0.16, "spot {k}: θx {}", th[0]);
        assert!(th[1].abs() < 0.01, "spot {k}: θy {}", th[1]);
    }
}
