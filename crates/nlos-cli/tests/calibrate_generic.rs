//! `nlos calibrate` on a lab's own files (#19): histograms as a generic array with a
//! stated bin width and a geometry file, time zero given, fitted or from a time ↔
//! distance table, and the refusal of an implausible fit (no output written).

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use nlos_calib::synth::{direct_return_capture, SynthOptions};
use nlos_calib::Plane;
use nlos_core::{DVec3, JitterModel, PathTiming, TimeAxis, M_PER_PS};
use nlos_io::generic::{write_npy, Matrix};
use std::path::Path;
use std::process::Command;

/// The lab's axis starts this much path before true time zero: δ = −2 m.
const DELTA_M: f64 = -2.0;

fn nlos() -> Command {
    Command::new(env!("CARGO_BIN_EXE_nlos"))
}

fn truth() -> Plane {
    let t = 7f64.to_radians();
    let n = DVec3::new(t.sin(), 0.0, -t.cos());
    Plane {
        normal: n,
        offset: -n.dot(DVec3::new(0.0, 0.0, 1.3)),
    }
}

/// 8 × 8 spots on the wall, their direct returns (2,000 photons, 60 ps Gaussian jitter,
/// 8 ps bins) written as a T × N .npy whose bin 0 is at path `t_start` on the lab's axis
/// (measured path = true path + δ), and the spots as a CSV.
fn lab_files(dir: &Path, o: DVec3) -> f64 {
    let plane = truth();
    let (u, v) = nlos_calib::wall::in_plane_axes(plane.normal);
    let c = -plane.normal * plane.offset;
    let mut spots = Vec::new();
    for i in 0..8 {
        for j in 0..8 {
            spots.push(c + u * ((i as f64 / 7.0 - 0.5) * 0.6) + v * ((j as f64 / 7.0 - 0.5) * 0.6));
        }
    }
    let rays: Vec<DVec3> = spots.iter().map(|p| (*p - o).normalize()).collect();
    // On the lab's axis the paths start ~0.6 m (true 2.6 m): the window from 0.3 m.
    let t_start_m = 0.3 + 2.0 * ((spots[0] - o).length() - 1.3).max(0.0);
    let so = SynthOptions {
        photons_per_point: 2000.0,
        bias_per_bin: 0.05,
        jitter: JitterModel::gaussian(60.0),
        outlier_fraction: 0.0,
        missed_fraction: 0.0,
        time_zero_m: DELTA_M,
        time: TimeAxis::new(
            400,
            8.0 * M_PER_PS,
            t_start_m,
            PathTiming::IncludeDeviceLegs,
        )
        .unwrap(),
        seed: 3,
    };
    let (cap, _) = direct_return_capture(&plane, o, o, &rays, &so).unwrap();
    let (n, t) = (cap.n_transients(), cap.time.bins);
    let mut data = vec![0.0; n * t];
    for k in 0..n {
        for (b, &x) in cap.transient(k).iter().enumerate() {
            data[b * n + k] = x as f64; // T × N
        }
    }
    write_npy(
        dir.join("hist.npy"),
        &Matrix {
            source: String::new(),
            rows: t,
            cols: n,
            data,
        },
    )
    .unwrap();
    let mut csv = String::from("x_m,y_m,z_m\n");
    for p in &spots {
        csv.push_str(&format!("{:.17e},{:.17e},{:.17e}\n", p.x, p.y, p.z));
    }
    std::fs::write(dir.join("spots.csv"), csv).unwrap();
    t_start_m
}

fn run(dir: &Path, extra: &[&str]) -> std::process::Output {
    nlos()
        .current_dir(dir)
        .args([
            "calibrate",
            "hist.npy",
            "--bin-width-ps",
            "8",
            "--spots",
            "spots.csv",
        ])
        .args(extra)
        .output()
        .unwrap()
}

fn read(dir: &Path, name: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join(name)).unwrap()).unwrap()
}

fn wall_error(cal: &serde_json::Value) -> (f64, f64) {
    let n: Vec<f64> = cal["wall"]["normal"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let n = DVec3::new(n[0], n[1], n[2]);
    let p = truth();
    (
        n.dot(p.normal).clamp(-1.0, 1.0).acos().to_degrees(),
        (cal["wall"]["offset"].as_f64().unwrap() - p.offset).abs(),
    )
}

#[test]
fn a_generic_array_with_spots_calibrates_and_time_zero_comes_from_a_table() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let t_start_m = lab_files(d, DVec3::ZERO);
    let t_start_ps = format!("{}", t_start_m / M_PER_PS);

    // Time zero given (the lab's δ = −2 m, as a value with its unit).
    let out = run(
        d,
        &[
            "--t-start-ps",
            &t_start_ps,
            "--time-zero=-2m",
            "-o",
            "given.json",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cal = read(d, "given.json");
    let (ang, off) = wall_error(&cal);
    assert!(ang < 0.05 && off < 0.5e-3, "given: {ang}° {off} m");
    assert_eq!(cal["quality"]["jitter_model"], "gaussian");
    assert_eq!(cal["quality"]["time_zero_source"], "given");

    // Time zero from a rangefinder table: a target at 1.0, 1.5, 2.0 m (one-way) timed
    // on the lab's axis (measured path = 2·distance + δ), with ±0.5 ps of scatter.
    let mut table = String::from("# rangefinder\ntime_ps,distance_m\n");
    for (k, dist) in [1.0f64, 1.5, 2.0].iter().enumerate() {
        let t = (2.0 * dist + DELTA_M) / M_PER_PS + if k == 1 { 0.5 } else { -0.25 };
        table.push_str(&format!("{t},{dist}\n"));
    }
    std::fs::write(d.join("tz.csv"), table).unwrap();
    let out = run(
        d,
        &[
            "--t-start-ps",
            &t_start_ps,
            "--time-zero",
            "table",
            "tz.csv",
            "-o",
            "table.json",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cal = read(d, "table.json");
    let tz_ps = cal["time_zero_ps"].as_f64().unwrap();
    assert!(
        (tz_ps - DELTA_M / M_PER_PS).abs() < 5.0,
        "time zero {tz_ps} ps"
    );
    assert!(cal["time_zero_sigma_m"].as_f64().unwrap() > 0.0);
    assert_eq!(cal["quality"]["time_zero_source"], "measured");
    let (ang, off) = wall_error(&cal);
    assert!(ang < 0.05 && off < 0.5e-3, "table: {ang}° {off} m");

    // Time zero fitted: with every ray near the normal, δ cannot be told from the
    // offset (both shift every path alike) and the fit is refused as such.
    let out = run(
        d,
        &[
            "--t-start-ps",
            &t_start_ps,
            "--time-zero",
            "fit",
            "-o",
            "fit.json",
        ],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("time zero unconstrained"), "{err}");
    assert!(!d.join("fit.json").exists());
    // Seen obliquely (the scanner 0.9 m to the side, as calib_tilted's), it is
    // recovered within its σ, and its correlation with the pose is reported.
    let o = DVec3::new(0.9, 0.1, 0.2);
    let t_start_m = lab_files(d, o);
    let t_start_ps = format!("{}", t_start_m / M_PER_PS);
    let out = run(
        d,
        &[
            "--t-start-ps",
            &t_start_ps,
            "--laser-origin",
            "0.9,0.1,0.2",
            "--time-zero",
            "fit",
            "-o",
            "fit.json",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cal = read(d, "fit.json");
    let (tz, s) = (
        cal["time_zero_m"].as_f64().unwrap(),
        cal["time_zero_sigma_m"].as_f64().unwrap(),
    );
    assert!((tz - DELTA_M).abs() < 4.0 * s, "fitted δ {tz} ± {s} m");
    let corr = &cal["quality"]["time_zero_correlation"];
    assert!(corr["offset"].as_f64().unwrap().abs() <= 1.0, "{corr}");
    assert!(corr["tilt"].as_f64().unwrap() <= 1.0, "{corr}");
}

#[test]
fn an_implausible_fit_is_refused_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let t_start_m = lab_files(d, DVec3::ZERO);
    // Time zero left at 0 (the lab's axis taken as absolute): the paths are 2 m short.
    let out = run(
        d,
        &[
            "--t-start-ps",
            &format!("{}", t_start_m / M_PER_PS),
            "-o",
            "bad.json",
        ],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("hist.npy") && (err.contains("implausible") || err.contains("usable")),
        "{err}"
    );
    assert!(!d.join("bad.json").exists());

    // Bad inputs name the file and what was expected; nothing is written.
    std::fs::write(d.join("short.csv"), "x,y,z\n0,0,1\n0.1,0,1\n").unwrap();
    let out = nlos()
        .current_dir(d)
        .args([
            "calibrate",
            "hist.npy",
            "--bin-width-ps",
            "8",
            "--spots",
            "short.csv",
            "-o",
            "x.json",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("hist.npy") && err.contains("2 spots"), "{err}");
    for (args, needle) in [
        (vec!["--time-zero", "12"], "with its unit"),
        (vec!["--time-zero", "table"], "FILE"),
        (vec!["--time-zero", "table", "missing.csv"], "missing.csv"),
        (vec!["--laser-origin", "1,2"], "x,y,z"),
    ] {
        let out = run(d, &[&args[..], &["-o", "x.json"]].concat());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(needle),
            "{args:?}: {err}"
        );
    }
    std::fs::write(d.join("tz.csv"), "t,d\n1,2\n").unwrap();
    let out = run(d, &["--time-zero", "table", "tz.csv", "-o", "x.json"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("tz.csv") && err.contains("time_ps"),
        "{err}"
    );
    assert!(!d.join("x.json").exists());

    // --allow-implausible writes it, with the reason as a warning.
    let out = run(
        d,
        &[
            "--t-start-ps",
            &format!("{}", t_start_m / M_PER_PS),
            "--allow-implausible",
            "-o",
            "forced.json",
        ],
    );
    if out.status.success() {
        let cal = read(d, "forced.json");
        assert!(!cal["quality"]["warnings"].as_array().unwrap().is_empty());
    } else {
        // Too few points even to fit a plane: still refused, still nothing written.
        assert!(!d.join("forced.json").exists());
    }
}
