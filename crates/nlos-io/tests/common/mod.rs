//! The test captures of tests/py/cases.py, built in Rust. Every sample is
//! `((k·31 + t·7) mod 97) / 4`, exact in f32.
#![allow(dead_code, clippy::type_complexity)]

use nlos_core::{Capture, CaptureMode, DVec3, PathTiming, ScanPoints, TimeAxis};

pub const CASES: [&str; 6] = [
    "confocal_grid",
    "confocal_list",
    "single_list",
    "single_grid",
    "exhaustive_grid",
    "exhaustive_list",
];

pub fn value(k: usize, t: usize) -> f32 {
    ((k * 31 + t * 7) % 97) as f32 * 0.25
}
pub fn sensor_point(i: usize) -> DVec3 {
    DVec3::new(
        0.01 * i as f64 - 0.2,
        0.02 * (i % 3) as f64,
        0.001 * i as f64,
    )
}
pub fn laser_point(j: usize) -> DVec3 {
    DVec3::new(0.015 * j as f64 + 0.1, -0.01 * j as f64, 0.0)
}
pub fn normal(i: usize) -> DVec3 {
    DVec3::new(0.1 * (i % 2) as f64, 0.0, 1.0).normalize()
}

fn points(n: usize, grid: Option<[usize; 2]>, laser: bool) -> ScanPoints {
    let p = (0..n)
        .map(|i| {
            if laser {
                laser_point(i)
            } else {
                sensor_point(i)
            }
        })
        .collect();
    let nn = (0..n)
        .map(|i| if laser { normal(i + 1) } else { normal(i) })
        .collect();
    ScanPoints::new(p, nn, grid).expect("valid points")
}

/// (mode, bins, laser grid/len, sensor grid/len, delta_t, t_start, device legs)
pub fn build(case: &str) -> Capture {
    let (mode, bins, l, s, dt, t0, legs): (
        CaptureMode,
        usize,
        (usize, Option<[usize; 2]>),
        (usize, Option<[usize; 2]>),
        f64,
        f64,
        bool,
    ) = match case {
        "confocal_grid" => (
            CaptureMode::Confocal,
            50,
            (12, Some([4, 3])),
            (12, Some([4, 3])),
            0.003,
            0.75,
            true,
        ),
        "confocal_list" => (
            CaptureMode::Confocal,
            30,
            (6, None),
            (6, None),
            0.0012,
            0.0,
            false,
        ),
        "single_list" => (
            CaptureMode::SingleLaser,
            40,
            (1, None),
            (5, None),
            0.0025,
            0.1,
            false,
        ),
        "single_grid" => (
            CaptureMode::SingleLaser,
            24,
            (1, Some([1, 1])),
            (15, Some([3, 5])),
            0.001,
            0.0,
            true,
        ),
        "exhaustive_grid" => (
            CaptureMode::Exhaustive,
            20,
            (4, Some([2, 2])),
            (6, Some([3, 2])),
            0.002,
            1.5,
            true,
        ),
        "exhaustive_list" => (
            CaptureMode::Exhaustive,
            16,
            (3, None),
            (4, None),
            0.004,
            0.2,
            false,
        ),
        other => panic!("unknown case {other}"),
    };
    let sensors = points(s.0, s.1, false);
    let lasers = if mode == CaptureMode::Confocal {
        sensors.clone()
    } else {
        points(l.0, l.1, true)
    };
    let time = TimeAxis::new(bins, dt, t0, PathTiming::from_bool(legs)).expect("time axis");
    let n = Capture::transient_count(mode, &lasers, &sensors);
    let data = (0..n * bins).map(|i| value(i / bins, i % bins)).collect();
    let mut cap = Capture::from_data(
        mode,
        DVec3::new(0.1, 0.2, 1.5),
        DVec3::new(-0.1, 0.2, 1.5),
        lasers,
        sensors,
        time,
        data,
    )
    .expect("capture");
    cap.scene_info =
        Some(r#"{"original_format": "NLOS_IO_TEST", "note": "k*31+t*7 mod 97 / 4"}"#.to_string());
    cap
}

/// Runs `python3 tests/py/<script> args...`; `None` (after printing why) when python3 or
/// y-tal is missing and CI is not set.
pub fn python(script: &str, args: &[&str]) -> Option<std::process::Output> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py");
    let probe = std::process::Command::new("python3")
        .args(["-c", "import tal, h5py, numpy"])
        .output();
    let ok = matches!(&probe, Ok(o) if o.status.success());
    if !ok {
        let why = match &probe {
            Ok(o) => String::from_utf8_lossy(&o.stderr).trim().to_string(),
            Err(e) => format!("python3 not runnable: {e}"),
        };
        assert!(
            std::env::var_os("CI").is_none(),
            "CI needs python3 with y-tal (tal), h5py, numpy: {why}"
        );
        eprintln!("SKIPPED: python3 with y-tal is not available ({why})");
        return None;
    }
    let out = std::process::Command::new("python3")
        .arg(dir.join(script))
        .args(args)
        .current_dir(&dir)
        .output()
        .expect("run python3");
    Some(out)
}
