//! The real recordings through `load_lct`, `load_onsite` and `load_any`. Expected numbers
//! are from scipy.io.loadmat on the same files (see tests/mat_data.rs).

use nlos_core::{CaptureMode, DVec3, PathTiming, M_PER_PS};
use nlos_io::import::{load_any, load_lct, load_onsite, load_onsite_with_coordinates};
use nlos_testkit::data::shared_data_file;

#[test]
fn lct_s_u_capture() {
    let Some(p) = shared_data_file("lct/data_s_u.mat") else {
        return;
    };
    let cap = load_lct(&p).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(cap.mode, CaptureMode::Confocal);
    assert_eq!(cap.sensors.grid, Some([64, 64]));
    assert_eq!(cap.time.bins, 2048);
    assert_eq!(cap.time.bin_width_m, 4.0 * M_PER_PS);
    assert_eq!(cap.time.t_start_m, 0.0);
    assert_eq!(cap.time.timing, PathTiming::ExcludeDeviceLegs);
    // scipy: rect_data.sum() = 53190216; all bins kept (bins >= 600 hold 4828035).
    assert_eq!(cap.total(), 53190216.0);
    let late: f64 = (0..4096)
        .map(|k| {
            cap.transient(k)[600..]
                .iter()
                .map(|&v| v as f64)
                .sum::<f64>()
        })
        .sum();
    assert_eq!(late, 4828035.0);
    // scipy: rect_data[31, 40, :].sum() = 11882 → i = 31, j = 40 → ix = 31, iy = 63 - 40,
    // transient k = ix * 64 + iy.
    let k = 31 * 64 + 23;
    assert_eq!(
        cap.transient(k).iter().map(|&v| v as f64).sum::<f64>(),
        11882.0
    );
    // scipy: the maximum 2017 is at rect_data[0, 52, 0] → ix = 0, iy = 11, bin 0.
    assert_eq!(cap.transient(11)[0], 2017.0);
    // Cell centres over [-0.35, 0.35]: x of ix = -0.35 + (ix + 0.5) * 0.7 / 64.
    let w = 0.35;
    let pt = cap.sensors.points[k];
    assert!((pt.x - (-w + 31.5 * 2.0 * w / 64.0)).abs() < 1e-12);
    assert!((pt.y - (-w + 23.5 * 2.0 * w / 64.0)).abs() < 1e-12);
    assert_eq!(pt.z, 0.0);
    assert_eq!(cap.sensors.normals[k], DVec3::Z);
    let info = cap.scene_info.as_deref().expect("scene_info");
    assert!(
        info.contains("600") && info.contains("\"width_m\": 0.35"),
        "{info}"
    );
    assert_eq!(load_any(&p).expect("load_any"), cap);
}

#[test]
fn lct_resolution_chart_capture() {
    let Some(p) = shared_data_file("lct/data_resolution_chart_40cm.mat") else {
        return;
    };
    let cap = load_lct(&p).unwrap_or_else(|e| panic!("{e}"));
    // scipy: sum 239775059, rect_data[31, 40, :].sum() = 56189, max 8594 at [1, 62, 0],
    // rect_data[10, 20, 700] = 15, width 0.2.
    assert_eq!(cap.total(), 239775059.0);
    assert_eq!(
        cap.transient(31 * 64 + 23)
            .iter()
            .map(|&v| v as f64)
            .sum::<f64>(),
        56189.0
    );
    assert_eq!(cap.transient(64 + 1)[0], 8594.0);
    assert_eq!(cap.transient(10 * 64 + 43)[700], 15.0);
    let xs: Vec<f64> = cap.sensors.points.iter().map(|p| p.x).collect();
    let max_x = xs.iter().cloned().fold(f64::MIN, f64::max);
    assert!((max_x - (0.2 - 0.2 / 64.0)).abs() < 1e-12);
}

#[test]
fn onsite_checkerboard_capture() {
    let Some(p) = shared_data_file("onsite/checkerboard_grid.mat") else {
        return;
    };
    let (cap, scanner) = load_onsite_with_coordinates(&p).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(cap.mode, CaptureMode::Confocal);
    assert_eq!(cap.n_transients(), 4096);
    assert_eq!(cap.time.bins, 6411);
    // Their own c: 4e-12 s * 3e8 m/s.
    assert_eq!(cap.time.bin_width_m, 4e-12 * 3e8);
    assert_eq!(cap.time.timing, PathTiming::ExcludeDeviceLegs);
    // scipy: data.sum() = 58927806, data[2458, 891] = 158 (the maximum), data[10, 800] = 5,
    // data[2000].sum() = 19472, data[0].sum() = 5873.
    assert_eq!(cap.total(), 58927806.0);
    assert_eq!(cap.transient(2458)[891], 158.0);
    assert_eq!(cap.transient(10)[800], 5.0);
    assert_eq!(
        cap.transient(2000).iter().map(|&v| v as f64).sum::<f64>(),
        19472.0
    );
    assert_eq!(
        cap.transient(0).iter().map(|&v| v as f64).sum::<f64>(),
        5873.0
    );
    // Grid: axis 0 = wall y (slow), axis 1 = wall x (fast); positions[:, 0] = (0.5, 0.5),
    // positions[:, 1] = (0.48413, 0.5), positions[:, 64] = (0.5, 0.48413), last (-0.5, -0.5).
    assert_eq!(cap.sensors.grid, Some([64, 64]));
    assert_eq!(cap.sensors.points[0], DVec3::new(0.5, 0.5, 0.0));
    assert!((cap.sensors.points[1] - DVec3::new(0.5 - 1.0 / 63.0, 0.5, 0.0)).length() < 1e-7);
    assert!((cap.sensors.points[64] - DVec3::new(0.5, 0.5 - 1.0 / 63.0, 0.0)).length() < 1e-7);
    assert_eq!(cap.sensors.points[4095], DVec3::new(-0.5, -0.5, 0.0));
    // scipy: coordinates[:, 0] = (-0.19567045, 0.49997812, 0.90466067),
    // coordinates[:, 4095] = (0.54399851, -0.50001188, 1.57764642).
    assert!(
        (scanner[0] - DVec3::new(-0.19567045108575212, 0.49997812, 0.90466067))
            .abs()
            .max_element()
            < 1e-8
    );
    assert!(
        (scanner[4095] - DVec3::new(0.54399851, -0.50001188, 1.5776464156808585))
            .abs()
            .max_element()
            < 1e-8
    );
    // The rigid wall fit (numpy lstsq gives the same): the scanner origin sits at
    // (0.96050, 0.00362, 0.80512) in wall coordinates, on the +z side, at distance w = 0.80512.
    assert!(
        (cap.laser_origin - DVec3::new(0.96050218, 0.00361707, 0.80511968))
            .abs()
            .max_element()
            < 1e-6
    );
    assert_eq!(cap.laser_origin, cap.sensor_origin);
    let info = cap.scene_info.as_deref().expect("scene_info");
    assert!(
        info.contains("axis 0 = wall y (decreasing")
            && info.contains("axis 1 = wall x (decreasing"),
        "{info}"
    );
    assert_eq!(load_onsite(&p).expect("load_onsite"), cap);
    assert_eq!(load_any(&p).expect("load_any"), cap);
}

#[test]
fn load_any_refuses_other_files_with_a_reason() {
    if let Some(p) = shared_data_file("onsite/jitter_fit_reference.mat") {
        let e = load_any(&p).expect_err("not a capture").to_string();
        assert!(
            e.contains("jitter_fit_reference.mat")
                && e.contains("rect_data")
                && e.contains("sigma"),
            "{e}"
        );
        let e = load_lct(&p).expect_err("no rect_data").to_string();
        assert!(e.contains("width") || e.contains("rect_data"), "{e}");
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("notes.txt");
    std::fs::write(&p, "hello").expect("write");
    let e = load_any(&p).expect_err("text").to_string();
    assert!(e.contains("notes.txt") && e.contains("neither HDF5"), "{e}");
    let e = load_any(dir.path().join("absent.h5"))
        .expect_err("absent")
        .to_string();
    assert!(e.contains("absent.h5"), "{e}");
}
