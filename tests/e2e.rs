//! End-to-end runs of the `nlos` binary on small scenes, with their outputs read back,
//! and the bad-input corpus in tests/bad/.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn nlos() -> Command {
    Command::new(env!("CARGO_BIN_EXE_nlos"))
}

/// `nlos --quiet render SCENE -o OUT`.
fn render_scene(
    scene: impl AsRef<std::ffi::OsStr>,
    out: impl AsRef<std::ffi::OsStr>,
) -> std::process::Output {
    nlos()
        .args(["--quiet", "render"])
        .arg(scene)
        .arg("-o")
        .arg(out)
        .output()
        .unwrap()
}

fn files_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Eq. S13 for a Lambertian square patch of side `side` facing the wall at depth z, seen
/// confocally from wall point (sx, sy): every surface element dA at lateral offset
/// (u−sx, v−sy) has all four cosines equal to z/R with R² = z² + Δ², so the
/// time-integrated signal is Γ·(ρ/π)·∫ z⁴/R⁸ dA (Γ = 1 here), evaluated by a 400×400
/// midpoint rule (the point-patch form Γ(ρ/π)A z⁴/r⁸ is off by 2.6 % at the grid corner).
fn patch_closed_form(side: f64, z: f64, sx: f64, sy: f64, rho: f64) -> f64 {
    let n = 400;
    let h = side / n as f64;
    let mut acc = 0.0;
    for i in 0..n {
        for j in 0..n {
            let u = -side / 2.0 + (i as f64 + 0.5) * h - sx;
            let v = -side / 2.0 + (j as f64 + 0.5) * h - sy;
            let r2 = z * z + u * u + v * v;
            acc += z.powi(4) / (r2 * r2 * r2 * r2);
        }
    }
    rho / std::f64::consts::PI * acc * h * h
}

#[test]
fn render_patch_writes_a_capture_that_reads_back_with_the_closed_form() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("patch.h5");
    let st = render_scene(root().join("scenes/patch.json"), &out);
    assert!(
        st.status.success(),
        "render failed: {}",
        String::from_utf8_lossy(&st.stderr)
    );
    let files = files_in(dir.path());
    for f in [
        "patch.h5",
        "patch.json",
        "patch_steady.png",
        "patch_xt.png",
        "patch_steady.exr",
    ] {
        assert!(files.contains(&f.to_string()), "{f} missing from {files:?}");
    }
    assert!(
        !files.iter().any(|f| f.starts_with(".nlos-staging")),
        "staging folder left behind: {files:?}"
    );

    let cap = nlos_io::hdf5::read_capture(&out).unwrap();
    assert_eq!(cap.n_transients(), 256);
    assert_eq!(cap.time.bins, 2048);
    // The patch (10 cm, z = 0.5 m, ρ = 1) against the closed form at every scan point.
    let mut worst: f64 = 0.0;
    for k in 0..cap.n_transients() {
        let s = cap.sensors.points[k];
        let expect = patch_closed_form(0.1, 0.5, s.x, s.y, 1.0);
        let got: f64 = cap.transient(k).iter().map(|&v| v as f64).sum();
        worst = worst.max((got / expect - 1.0).abs());
    }
    assert!(
        worst < 0.005,
        "worst relative error against the closed form: {worst}"
    );
    // The peak of the centre-most transient sits at path 2R.
    let k = (0..cap.n_transients())
        .min_by(|&a, &b| {
            cap.sensors.points[a]
                .length()
                .total_cmp(&cap.sensors.points[b].length())
        })
        .unwrap();
    let s = cap.sensors.points[k];
    let r = (0.25 + s.x * s.x + s.y * s.y).sqrt();
    let tr = cap.transient(k);
    let peak = tr
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .unwrap()
        .0;
    let expect_bin = cap.time.bin_coord(2.0 * r);
    assert!(
        (peak as f64 - expect_bin).abs() <= 2.0,
        "peak bin {peak}, expected ~{expect_bin:.1}"
    );

    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("patch.json")).unwrap())
            .unwrap();
    assert!(record["timings_s"]["render"].as_f64().unwrap() >= 0.0);
    assert_eq!(record["nlos_version"], env!("CARGO_PKG_VERSION"));

    let info = nlos().arg("info").arg(&out).output().unwrap();
    assert!(info.status.success());
    let text = String::from_utf8_lossy(&info.stdout);
    assert!(
        text.contains("2048"),
        "info output lacks the bin count: {text}"
    );
}

#[test]
fn bad_inputs_fail_clearly_and_leave_nothing_behind() {
    let cases: &[(&str, &[&str])] = &[
        ("missing_mesh.json", &["does-not-exist.obj"]),
        ("malformed.json", &["malformed.json:6:", "malformed JSON"]),
        ("unknown_field.json", &["albdeo", "hidden[0].material"]),
        ("nan_vertex.json", &["nan_vertex.obj", "finite"]),
        ("degenerate.json", &["degenerate"]),
        ("empty_pattern.json", &["capture.scan"]),
        ("huge_window.json", &["memory"]),
        (
            "bad_face.json",
            &["bad_face.obj", "line 5", "out of bounds"],
        ),
    ];
    for (file, needles) in cases {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("x.h5");
        let st = render_scene(root().join("tests/bad").join(file), &out);
        let err = String::from_utf8_lossy(&st.stderr).to_string();
        assert!(
            !st.status.success(),
            "{file}: expected failure, got success"
        );
        assert_eq!(
            st.status.code(),
            Some(1),
            "{file}: exit code {:?}, stderr {err}",
            st.status.code()
        );
        for n in *needles {
            assert!(
                err.contains(n),
                "{file}: error does not mention {n:?}: {err}"
            );
        }
        assert!(!err.contains("panicked"), "{file}: panicked: {err}");
        assert!(
            files_in(dir.path()).is_empty(),
            "{file}: left {:?} behind",
            files_in(dir.path())
        );
    }
}

#[test]
fn bad_output_name_and_missing_scene_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let st = render_scene(root().join("scenes/patch.json"), dir.path().join("x.txt"));
    assert!(!st.status.success());
    assert!(String::from_utf8_lossy(&st.stderr).contains(".h5"));
    let st = nlos()
        .args(["--quiet", "render", "no/such/scene.json", "-o"])
        .arg(dir.path().join("x.h5"))
        .output()
        .unwrap();
    assert!(!st.status.success());
    assert!(String::from_utf8_lossy(&st.stderr).contains("no/such/scene.json"));
    assert!(files_in(dir.path()).is_empty());
    // --sampling is a Monte Carlo setting: refused for the deterministic patch scene.
    let st = nlos()
        .args(["--quiet", "render"])
        .arg(root().join("scenes/patch.json"))
        .args(["--sampling", "stratified", "-o"])
        .arg(dir.path().join("x.h5"))
        .output()
        .expect("nlos runs");
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(!st.status.success() && err.contains("monte_carlo"), "{err}");
    assert!(files_in(dir.path()).is_empty());
}

#[test]
fn info_reads_the_real_lct_capture() {
    let Some(p) = nlos_testkit::data::shared_data_file("lct/data_s_u.mat") else {
        return;
    };
    let st = nlos().arg("info").arg(&p).output().unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let text = String::from_utf8_lossy(&st.stdout);
    assert!(text.contains("4096") || text.contains("64"), "{text}");
}

#[test]
fn convert_writes_the_real_lct_capture_as_ytal_hdf5() {
    let Some(p) = nlos_testkit::data::shared_data_file("lct/data_s_u.mat") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // A wrong extension is refused before anything is read or written.
    let bad = nlos()
        .args(["--quiet", "convert"])
        .arg(&p)
        .arg("-o")
        .arg(dir.path().join("s_u.txt"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("expected a .h5"));
    assert!(files_in(dir.path()).is_empty());
    let out = dir.path().join("s_u.h5");
    let st = nlos()
        .args(["--quiet", "convert"])
        .arg(&p)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let a = nlos_io::load_any(&p).unwrap();
    let b = nlos_io::load_any(&out).unwrap();
    assert_eq!(a.data, b.data);
    assert_eq!(a.sensors.points, b.sensors.points);
    assert_eq!(a.time, b.time);
}

/// `scenes/patch.json` rendered into a fresh temporary folder (kept alive by the first).
fn rendered_patch() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let cap = dir.path().join("patch.h5");
    let st = render_scene(root().join("scenes/patch.json"), &cap);
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    (dir, cap)
}

#[test]
fn reconstruct_lambda_is_a_number_or_auto_and_auto_needs_counts() {
    // `--lambda auto` (Poisson-TV's default) splits photon counts; a noise-free render
    // holds expected counts, so it is refused with the reason and no output is left.
    let (dir, cap) = rendered_patch();
    for (lambda, want) in [
        (Some("soon"), "expected `auto` or a number >= 0"),
        (Some("-1"), "expected `auto` or a number >= 0"),
        (Some("auto"), "not all non-negative integers"),
        (None, "not all non-negative integers"),
    ] {
        let out = dir.path().join("vol.h5");
        let mut cmd = nlos();
        cmd.args(["--quiet", "reconstruct"]).arg(&cap).args([
            "--method",
            "poisson-tv",
            "--resolution",
            "4,4,8",
            "-o",
        ]);
        cmd.arg(&out);
        if let Some(l) = lambda {
            cmd.arg(format!("--lambda={l}"));
        }
        let st = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&st.stderr);
        assert!(!st.status.success(), "{lambda:?}: succeeded");
        assert!(err.contains(want), "{lambda:?}: {err}");
        assert!(!out.exists(), "{lambda:?}: output left behind");
    }
}

#[test]
fn reconstruct_finds_the_rendered_patch_at_its_depth() {
    let (dir, cap) = rendered_patch();
    for method in ["bp", "fbp", "lct", "fk"] {
        let out = dir.path().join(format!("vol_{method}.h5"));
        let st = nlos()
            .args(["--quiet", "reconstruct"])
            .arg(&cap)
            .args([
                "--method",
                method,
                "--resolution",
                "16,16,64",
                "--volume=-0.3,-0.3,0.2,0.3,0.3,1.0",
                "-o",
            ])
            .arg(&out)
            .output()
            .unwrap();
        assert!(
            st.status.success(),
            "{method}: {}",
            String::from_utf8_lossy(&st.stderr)
        );
        let v = nlos_io::hdf5::read_volume(&out).unwrap();
        assert_eq!(v.dims, [16, 16, 64]);
        let (imax, _) = v
            .data
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap();
        let (ix, iy, iz) = (imax / (16 * 64), (imax / 64) % 16, imax % 64);
        let z = 0.2 + (iz as f64 + 0.5) * 0.8 / 64.0;
        // The patch is 10 cm wide at (0, 0, 0.5): the peak is on the central voxels
        // (7 or 8 of 16 across 0.6 m) within two depth voxels (2.5 cm) of 0.5 m.
        assert!(
            (7..=8).contains(&ix) && (7..=8).contains(&iy),
            "{method}: peak at ({ix}, {iy})"
        );
        assert!((z - 0.5).abs() < 0.026, "{method}: peak depth {z:.3} m");
        for png in ["front", "side", "top", "depth"] {
            assert!(
                dir.path().join(format!("vol_{method}_{png}.png")).is_file(),
                "{method}: {png}.png missing"
            );
        }
    }
}

#[test]
fn calibrate_recovers_the_wall_tilt_from_rendered_direct_returns() {
    let dir = tempfile::tempdir().unwrap();
    let cap = dir.path().join("tilt.h5");
    let st = render_scene(root().join("scenes/calib_tilted.json"), &cap);
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let direct = dir.path().join("tilt.direct_counts.h5");
    assert!(direct.is_file(), "{:?}", files_in(dir.path()));
    let cal_path = dir.path().join("calibration.json");
    let st = nlos()
        .args(["--quiet", "calibrate"])
        .arg(&direct)
        .arg("-o")
        .arg(&cal_path)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let cal: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cal_path).unwrap()).unwrap();
    let n: Vec<f64> = cal["wall"]["normal"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let truth = [5f64.to_radians().sin(), 0.0, 5f64.to_radians().cos()];
    let cos = n.iter().zip(truth).map(|(a, b)| a * b).sum::<f64>().abs();
    let angle_deg = cos.min(1.0).acos().to_degrees();
    // The wall plane passes through the origin: offset 0.
    let offset = cal["wall"]["offset"].as_f64().unwrap();
    assert!(angle_deg < 0.1, "normal off by {angle_deg:.4} deg: {n:?}");
    assert!(offset.abs() < 1e-3, "offset {offset} m");

    // render reads the calibration: the nominal (untilted) patch scene is laid out on the
    // calibrated wall, with the fitted jitter.
    let re = dir.path().join("recal.h5");
    let st = nlos()
        .args(["--quiet", "render"])
        .arg(root().join("scenes/patch.json"))
        .arg("--calibration")
        .arg(&cal_path)
        .arg("-o")
        .arg(&re)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let recal = nlos_io::hdf5::read_capture(&re).unwrap();
    for p in &recal.sensors.points {
        let d = n[0] * p.x + n[1] * p.y + n[2] * p.z + offset;
        assert!(
            d.abs() < 1e-6,
            "scan point {p:?} is {d} m off the calibrated wall"
        );
    }
    // reconstruct reads it too (scan points moved onto the calibrated wall).
    let vol = dir.path().join("vol.h5");
    let st = nlos()
        .args(["--quiet", "reconstruct"])
        .arg(&cap)
        .args(["--method", "bp", "--resolution", "8,8,32", "--calibration"])
        .arg(&cal_path)
        .arg("-o")
        .arg(&vol)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let info = nlos_io::hdf5::read_volume(&vol).unwrap().info;
    assert!(info.contains("calibration.json"), "{info}");
    // ... and its Γ map (Eq. S14): bp gets the gain-flattened capture, at the map's mean.
    let cal_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cal_path).unwrap()).unwrap();
    let map: Vec<f64> = cal_json["gamma_map"]
        .as_array()
        .expect("gamma_map")
        .iter()
        .map(|g| g.as_f64().expect("every point has a Γ"))
        .collect();
    let info_json: serde_json::Value = serde_json::from_str(&info).unwrap();
    let mean = info_json["gamma_flattened_mean"]
        .as_f64()
        .unwrap_or_else(|| panic!("Γ map not applied: {info}"));
    let want = map.iter().sum::<f64>() / map.len() as f64;
    assert!((mean - want).abs() < 1e-9 * want, "{mean} vs {want}");

    // diagnose reads it: the measured and the nominal scan move onto the calibrated wall
    // together, and the report states the calibration's own uncertainty.
    let rep = dir.path().join("report");
    let st = nlos()
        .args(["--quiet", "diagnose", "--bootstrap", "40", "--nominal"])
        .arg(&cap)
        .arg("--measured")
        .arg(dir.path().join("tilt.counts.h5"))
        .arg("--calibration")
        .arg(&cal_path)
        .arg("-o")
        .arg(&rep)
        .output()
        .expect("run diagnose");
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let text = std::fs::read_to_string(rep.join("diagnosis.txt")).expect("report");
    let sigma = cal["wall"]["normal_sigma_deg"].as_f64().expect("σ");
    assert!(
        text.contains(&format!("calibration: wall normal σ {sigma:.4}°")),
        "{text}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rep.join("diagnosis.json")).expect("json"))
            .expect("parse");
    assert!(json["calibration_uncertainty"].is_object(), "{json}");
}

/// The galvo frame's wall: 1 m in front of the scanner (z along the undeflected beam),
/// tilted 5° about y; direct returns only.
const GALVO_SCENE: &str = r#"{
  "wall": {"center": [0, 0, 1], "normal": [0.0871557427, 0, -0.9961946981], "size_m": [2, 2], "albedo": 0.8},
  "capture": {"mode": "confocal", "laser_origin": [0, 0, 0], "sensor_origin": [0, 0, 0],
              "scan": {"type": "grid", "n": [8, 8], "size_m": [0.6, 0.6]}},
  "time": {"bins": 1024, "bin_width": {"ps": 4}, "start": {"m": 1.6}, "path_timing": "include_device_legs"},
  "gamma": {"photons_per_pulse": 5e8, "pulses": 1, "detector_area_m2": 5e-4, "spot_area_m2": 1e-5},
  "hidden": [{"name": "patch", "shape": {"type": "rectangle", "size_m": [0.2, 0.2]}, "translation": [0, 0, 0.5]}],
  "sensor": {"jitter": {"sigma_ps": 60}, "bias": 0.02, "poisson": true, "seed": 11},
  "render": {"direct": true}
}"#;

/// The Onsite galvo_parameters.mat as JSON.
const GALVO_JSON: &str = r#"{"beta": [[-0.0697190621, -5.80614414e-6], [3.78660531e-6, 0.0697576194]],
  "epsilon": [-2.41074824e-5, -6.02407761e-6]}"#;

/// Issue 5: `nlos calibrate --voltages v.csv --galvo galvo.{json,mat}`: the rays come from
/// the galvo voltages (θ = ε + β·V), not the capture's scan points; bad voltage input is
/// a clear error with no output.
#[test]
fn calibrate_from_galvo_voltages_and_rejects_bad_voltage_files() {
    let dir = tempfile::tempdir().expect("e2e");
    let scene = dir.path().join("galvo.json");
    std::fs::write(&scene, GALVO_SCENE).expect("e2e");
    let st = render_scene(&scene, dir.path().join("g.h5"));
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let direct = dir.path().join("g.direct_counts.h5");
    let cap = nlos_io::hdf5::read_capture(&direct).expect("e2e");
    let galvo: nlos_calib::GalvoModel = serde_json::from_str(GALVO_JSON).expect("e2e");
    let gpath = dir.path().join("galvo_model.json");
    std::fs::write(&gpath, GALVO_JSON).expect("e2e");
    // The voltages that aim the galvo at each rendered spot.
    let volts: Vec<[f64; 2]> = cap
        .lasers
        .points
        .iter()
        .map(|&p| galvo.voltages(p - cap.laser_origin))
        .collect();
    assert_eq!(volts.len(), 64);
    let write_csv = |name: &str, v: &[[f64; 2]]| {
        let mut t = String::from("vx,vy\n");
        for p in v {
            t += &format!("{:.12},{:.12}\n", p[0], p[1]);
        }
        let path = dir.path().join(name);
        std::fs::write(&path, t).expect("e2e");
        path
    };
    let calibrate = |vpath: &Path, gpath: &Path, out: &Path| {
        nlos()
            .args(["--quiet", "calibrate"])
            .arg(&direct)
            .arg("--voltages")
            .arg(vpath)
            .arg("--galvo")
            .arg(gpath)
            .arg("-o")
            .arg(out)
            .output()
            .expect("e2e")
    };
    let normal_of = |out: &Path| -> ([f64; 3], f64) {
        let cal: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out).expect("e2e")).expect("e2e");
        let n = &cal["wall"]["normal"];
        let n = [0, 1, 2].map(|i| n[i].as_f64().expect("number"));
        (n, cal["wall"]["offset"].as_f64().expect("number"))
    };
    let t = 5f64.to_radians();
    let truth = [t.sin(), 0.0, -t.cos()];
    let angle = |n: [f64; 3]| {
        let c: f64 = n.iter().zip(truth).map(|(a, b)| a * b).sum();
        c.clamp(-1.0, 1.0).acos().to_degrees()
    };
    let good = write_csv("volts.csv", &volts);
    let mut gfiles = vec![gpath.clone()];
    if let Some(m) = nlos_testkit::data::shared_data_file("onsite/galvo_parameters.mat") {
        gfiles.push(m);
    }
    for g in &gfiles {
        let out = dir.path().join("cal.json");
        let st = calibrate(&good, g, &out);
        assert!(
            st.status.success(),
            "{}",
            String::from_utf8_lossy(&st.stderr)
        );
        let (n, w) = normal_of(&out);
        // n·x + w = 0 through the centre (0, 0, 1): w = cos 5°.
        assert!(
            angle(n) < 0.1,
            "{}: normal {n:?} off by {}°",
            g.display(),
            angle(n)
        );
        assert!((w - t.cos()).abs() < 1e-3, "{}: offset {w}", g.display());
    }
    // The voltages, not the scan points, carry the geometry: in reverse order they point
    // every transient at the mirrored spot, and the wall comes out tilted the other way.
    let rev: Vec<[f64; 2]> = volts.iter().rev().copied().collect();
    let out = dir.path().join("rev.json");
    let st = calibrate(&write_csv("rev.csv", &rev), &gpath, &out);
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let (n, _) = normal_of(&out);
    assert!(angle(n) > 5.0, "reversed voltages gave {n:?}");

    // Bad input: a clear error, a non-zero exit, no output.
    let mut nan = volts.clone();
    nan[9][0] = f64::NAN;
    let bad_galvo = dir.path().join("bad_galvo.json");
    std::fs::write(
        &bad_galvo,
        r#"{"beta": [[0.07, 0.07], [0.07, 0.07]], "epsilon": [0, 0]}"#,
    )
    .expect("e2e");
    let missing = dir.path().join("nope.csv");
    let cases: Vec<(PathBuf, PathBuf, &str)> = vec![
        (
            write_csv("short.csv", &volts[..63]),
            gpath.clone(),
            "63 voltage pairs for 64",
        ),
        (write_csv("nan.csv", &nan), gpath.clone(), "line 11"),
        (missing, gpath.clone(), "cannot read voltages"),
        (
            good.clone(),
            dir.path().join("nope.json"),
            "cannot read galvo model",
        ),
        (good.clone(), bad_galvo, "singular"),
    ];
    for (v, g, want) in cases {
        let out = dir.path().join("bad.json");
        let st = calibrate(&v, &g, &out);
        let err = String::from_utf8_lossy(&st.stderr);
        assert!(!st.status.success(), "{}: succeeded", v.display());
        assert!(
            err.contains(want),
            "{}: wanted `{want}` in: {err}",
            v.display()
        );
        assert!(!out.exists(), "{}: wrote output", v.display());
    }
    // --voltages without --galvo is refused by the argument parser.
    let st = nlos()
        .args(["--quiet", "calibrate"])
        .arg(&direct)
        .arg("--voltages")
        .arg(&good)
        .arg("-o")
        .arg(dir.path().join("x.json"))
        .output()
        .expect("e2e");
    assert!(!st.status.success());
    assert!(String::from_utf8_lossy(&st.stderr).contains("--galvo"));
}

#[test]
fn validate_ablates_each_term_with_the_expected_symmetries() {
    let dir = tempfile::tempdir().unwrap();
    let st = nlos()
        .args(["--quiet", "validate"])
        .arg(root().join("scenes/patch.json"))
        .args(["--grid", "4", "-o"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("validate.json")).unwrap())
            .unwrap();
    let ratio = |name: &str| -> f64 {
        v["rows"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["name"] == name)
            .unwrap_or_else(|| panic!("no row {name}"))["overall"]["energy_ratio"]
            .as_f64()
            .unwrap()
    };
    // A patch facing the wall, seen confocally: the four cosines of Eq. S15 are all z/R,
    // so switching off any one of them scales the signal by the same R/z > 1; the two
    // falloffs are both 1/R² (switching one off multiplies by R² < 1 here).
    let c = ratio("wall_cos_laser");
    assert!(c > 1.0);
    for name in ["wall_cos_sensor", "object_cos_laser", "object_cos_sensor"] {
        assert!(
            (ratio(name) - c).abs() < 1e-9,
            "{name}: {} vs {c}",
            ratio(name)
        );
    }
    let f = ratio("falloff_laser");
    assert!(f < 1.0 && (ratio("falloff_sensor") - f).abs() < 1e-9);
    // Nothing occludes, the patch is Lambertian and Γ = 1: these toggles change nothing.
    for name in ["visibility", "brdf_view_dependence", "gamma_variation"] {
        assert_eq!(ratio(name), 1.0, "{name}");
    }
    // Algorithm 1 keeps the energy (within its map resolution) and S22 drops all cosines.
    assert!(
        (ratio("algorithm1") - 1.0).abs() < 0.01,
        "{}",
        ratio("algorithm1")
    );
    assert!(ratio("s22") > c);
}

#[test]
fn compare_reports_metrics_and_refuses_other_geometry() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("tilt.h5");
    let st = render_scene(root().join("scenes/calib_tilted.json"), &a);
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    // A Poisson draw against its own expectation: energy ratio ≈ 1, deviance reported.
    let report = dir.path().join("cmp");
    let st = nlos()
        .arg("compare")
        .arg(dir.path().join("tilt.direct_counts.h5"))
        .arg(dir.path().join("tilt.direct.h5"))
        .arg("-o")
        .arg(&report)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let text = String::from_utf8_lossy(&st.stdout);
    assert!(text.contains("Poisson deviance"), "{text}");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("compare.json")).unwrap())
            .unwrap();
    let e = j["comparison"]["overall"]["energy_ratio"].as_f64().unwrap();
    // ~1e4 photons per point x 64 points: the total is within 1 % of its expectation.
    assert!((e - 1.0).abs() < 0.01, "energy ratio {e}");
    assert_eq!(
        j["comparison"]["per_transient"].as_array().unwrap().len(),
        64
    );
    for f in ["residual_map.png", "residual_xt.png"] {
        assert!(report.join(f).is_file(), "{f} missing");
    }
    // A capture of another scan cannot be compared.
    let b = dir.path().join("patch.h5");
    let st = render_scene(root().join("scenes/patch.json"), &b);
    assert!(st.status.success());
    let st = nlos().arg("compare").arg(&a).arg(&b).output().unwrap();
    assert!(!st.status.success());
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(err.contains("point counts differ"), "{err}");
}

/// Every output file of a render (captures, previews, record) in `dir`, by name, with
/// the bytes of the captures and previews (the JSON record holds timings, so only its
/// name is listed).
fn output_bytes(dir: &Path) -> Vec<(String, Vec<u8>)> {
    files_in(dir)
        .into_iter()
        .filter(|f| !f.ends_with(".rows") && !f.ends_with(".partial"))
        .map(|f| {
            let b = if f.ends_with(".json") {
                Vec::new()
            } else {
                std::fs::read(dir.join(&f)).unwrap()
            };
            (f, b)
        })
        .collect()
}

fn nlos_ok(args: &[&std::ffi::OsStr]) -> std::process::Output {
    let st = nlos().arg("--quiet").args(args).output().unwrap();
    assert!(
        st.status.success(),
        "nlos {args:?} failed: {}",
        String::from_utf8_lossy(&st.stderr)
    );
    st
}

/// `scenes/calib_tilted.json` rendered in one go into `dir/one/cap.h5`: the reference of
/// the sharding and resume tests. Returns (scene, folder).
fn reference_render(dir: &Path) -> (PathBuf, PathBuf) {
    let scene = root().join("scenes/calib_tilted.json");
    let one = dir.join("one");
    nlos_ok(&[
        "render".as_ref(),
        scene.as_os_str(),
        "-o".as_ref(),
        one.join("cap.h5").as_os_str(),
    ]);
    (scene, one)
}

#[test]
fn shards_merge_to_the_bits_of_one_render() {
    // Jitter, bias, Poisson counts and the direct return: every output kind but Monte
    // Carlo's (crates/nlos-render/tests/render_partial.rs covers those).
    let dir = tempfile::tempdir().unwrap();
    let (scene, one) = reference_render(dir.path());
    let many = dir.path().join("many");
    // 64 transients in 3 uneven shards, rendered out of order at different thread counts.
    for (k, threads) in [("3/3", "1"), ("1/3", "2"), ("2/3", "3")] {
        nlos_ok(&[
            "render".as_ref(),
            scene.as_os_str(),
            "-o".as_ref(),
            many.join("cap.h5").as_os_str(),
            "--shard".as_ref(),
            k.as_ref(),
            "--threads".as_ref(),
            threads.as_ref(),
        ]);
    }
    let shards: Vec<PathBuf> = (1..=3)
        .map(|k| many.join(format!("cap.shard-{k}-of-3.rows")))
        .collect();
    for s in &shards {
        assert!(s.exists(), "{} missing: {:?}", s.display(), files_in(&many));
    }
    // A missing shard is refused, naming the gap.
    let st = nlos()
        .args(["--quiet", "merge"])
        .args(&shards[..2])
        .arg("-o")
        .arg(many.join("cap.h5"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(!st.status.success() && err.contains("missing"), "{err}");
    assert!(!many.join("cap.h5").exists());
    let st = nlos()
        .args(["--quiet", "merge"])
        .args(shards.iter().rev())
        .arg("-o")
        .arg(many.join("cap.h5"))
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let a = output_bytes(&one);
    let b = output_bytes(&many);
    let names = |v: &[(String, Vec<u8>)]| v.iter().map(|x| x.0.clone()).collect::<Vec<_>>();
    assert_eq!(names(&a), names(&b));
    for f in [
        "cap.h5",
        "cap.counts.h5",
        "cap.direct.h5",
        "cap.direct_counts.h5",
    ] {
        assert!(
            names(&a).contains(&f.to_string()),
            "{f} not written: {:?}",
            names(&a)
        );
    }
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(
            x == y,
            "{name} differs between the sharded and the unsharded render"
        );
    }
    // And the captures read back hold signal (equal empty files would prove nothing).
    let c = nlos_io::load_any(one.join("cap.counts.h5")).unwrap();
    assert!(c.total() > 0.0);
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(many.join("cap.json")).unwrap()).unwrap();
    let rec1: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(one.join("cap.json")).unwrap()).unwrap();
    assert_eq!(rec["stats"], rec1["stats"]);
    assert_eq!(rec["merged_from"].as_array().map(|a| a.len()), Some(3));
}

#[test]
fn a_killed_render_leaves_a_partial_file_that_resume_finishes_bit_identically() {
    let dir = tempfile::tempdir().unwrap();
    let (scene, one) = reference_render(dir.path());
    let cut = dir.path().join("cut");
    let out = cut.join("cap.h5");
    let partial = cut.join("cap.h5.partial");
    let run = |extra: &[&str]| {
        nlos()
            .args(["--quiet", "render"])
            .arg(&scene)
            .arg("-o")
            .arg(&out)
            .args(["--checkpoint-every", "10"])
            .args(extra)
            .output()
            .unwrap()
    };
    // Stopped after 2 of 7 blocks, as if killed: no capture under the final name, only
    // the clearly named checkpoint.
    let st = run(&["--stop-after-blocks", "2"]);
    assert_eq!(
        st.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    assert_eq!(files_in(&cut), vec!["cap.h5.partial".to_string()]);
    // A kill in the middle of a write leaves a torn block at the end; resume drops it.
    let mut torn = std::fs::read(&partial).unwrap();
    let len = torn.len();
    torn.extend_from_slice(b"BLK1\x14\0\0\0\0\0\0\0\x0a\0\0\0\0\0\0\0 half a block");
    std::fs::write(&partial, &torn).unwrap();
    // Without --resume the checkpoint is not silently overwritten.
    let st = run(&[]);
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(!st.status.success() && err.contains("--resume"), "{err}");
    assert_eq!(std::fs::read(&partial).unwrap().len(), torn.len());
    // Resume, a second interruption, then a resume at another thread count.
    let st = run(&["--resume", "--stop-after-blocks", "1", "--threads", "1"]);
    assert_eq!(
        st.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    assert!(std::fs::read(&partial).unwrap().len() > len);
    let st = run(&["--resume", "--threads", "3"]);
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    assert!(
        !partial.exists(),
        "checkpoint left behind: {:?}",
        files_in(&cut)
    );
    let (a, b) = (output_bytes(&one), output_bytes(&cut));
    assert_eq!(a.len(), b.len());
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{name} differs after kill and resume");
    }
    // A checkpoint of another run (other seed) is refused by --resume.
    let st = run(&["--stop-after-blocks", "1", "--seed", "5"]);
    assert_eq!(st.status.code(), Some(3));
    let st = run(&["--resume"]);
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(
        !st.status.success() && err.contains("another scene, seed"),
        "{err}"
    );
}

#[test]
fn bad_shard_arguments_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    for bad in ["0/3", "4/3", "x", "1/0", "2"] {
        let st = nlos()
            .args(["--quiet", "render"])
            .arg(root().join("scenes/patch.json"))
            .arg("-o")
            .arg(dir.path().join("p.h5"))
            .args(["--shard", bad])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&st.stderr);
        assert!(!st.status.success() && err.contains("K/N"), "{bad}: {err}");
    }
    assert!(
        files_in(dir.path()).is_empty(),
        "{:?}",
        files_in(dir.path())
    );
}

#[test]
fn bad_capture_files_fail_clearly() {
    let dir = tempfile::tempdir().unwrap();
    for (file, want) in [
        ("huge_dims.mat", &["would need", "over the limit"][..]),
        (
            "overlong_element.mat",
            &["claims 2147483647 bytes but only 88 remain"][..],
        ),
        ("not_a_capture.h5", &["not a recognised capture file"][..]),
        ("truncated.h5", &["unexpected EOF"][..]),
        ("bad_header.rows", &["header length"][..]),
    ] {
        let path = root().join("tests/bad").join(file);
        let st = if file.ends_with(".rows") {
            nlos()
                .args(["--quiet", "merge"])
                .arg(&path)
                .arg("-o")
                .arg(dir.path().join("m.h5"))
                .output()
                .unwrap()
        } else {
            nlos().arg("info").arg(&path).output().unwrap()
        };
        let err = String::from_utf8_lossy(&st.stderr);
        assert_eq!(st.status.code(), Some(1), "{file}: {err}");
        assert!(
            err.contains(file),
            "{file}: error does not name the file: {err}"
        );
        for w in want {
            assert!(err.contains(w), "{file}: error lacks `{w}`: {err}");
        }
    }
    assert!(files_in(dir.path()).is_empty());
}

/// Renders `scenes/<measured>` with `nlos render` and diagnoses its counts against
/// `scenes/diagnose_demo.json` (100 bootstrap draws, `extra` arguments) into `rep/`.
fn diagnose_demo(measured: &str, extra: &[&str]) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().expect("temp dir");
    let scenes = root().join("scenes");
    let m = dir.path().join("m.h5");
    let out = render_scene(scenes.join(measured), &m);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rep = dir.path().join("rep");
    let out = nlos()
        .args(["--quiet", "diagnose", "--bootstrap", "100"])
        .args(extra)
        .arg("--scene")
        .arg(scenes.join("diagnose_demo.json"))
        .arg("--measured")
        .arg(dir.path().join("m.counts.h5"))
        .arg("-o")
        .arg(&rep)
        .output()
        .expect("run nlos");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    (dir, rep)
}

/// `nlos diagnose --geometry`: hidden surfaces with 30 % of their albedo in a Phong
/// lobe of exponent 16 against the Lambertian nominal: the lobe is named and fitted from
/// the geometry components, and the refit reaches χ²/dof ≈ 1.
#[test]
fn diagnose_geometry_finds_the_phong_lobe_the_simulation_left_out() {
    let (dir, rep) = diagnose_demo("diagnose_demo_phong.json", &["--geometry"]);
    let j: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(rep.join("diagnosis.json")).expect("diagnosis.json"),
    )
    .expect("diagnosis.json is JSON");
    let d = &j["diagnosis"];
    let found = d["found"].as_array().expect("found");
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(found[0]["effect"], "non_lambertian");
    for (i, truth) in [(0, 0.3), (1, 16.0)] {
        let (v, s) = (
            found[0]["params"][i]["value"].as_f64().expect("value"),
            found[0]["params"][i]["std_err"].as_f64().expect("std_err"),
        );
        assert!(
            (v - truth).abs() < 5.0 * s,
            "parameter {i}: {v} ± {s}, truth {truth}"
        );
    }
    let c = d["final_fit"]["chi2_per_dof"].as_f64().expect("chi2");
    assert!((c - 1.0).abs() < 0.06, "χ²/dof {c}");
    // --geometry needs the scene it decomposes.
    let out = nlos()
        .args(["--quiet", "diagnose", "--geometry", "--nominal"])
        .arg(dir.path().join("m.h5"))
        .arg("--measured")
        .arg(dir.path().join("m.counts.h5"))
        .arg("-o")
        .arg(dir.path().join("rep2"))
        .output()
        .expect("run nlos");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--geometry needs --scene"), "{err}");
    assert!(!dir.path().join("rep2").exists());
}

/// `nlos diagnose`: the demo measurement (the nominal scene plus a 0.5 counts/bin
/// background and Poisson noise, rendered by `nlos render`) against the nominal scene:
/// the bias is located, named and fitted, the refit reaches χ²/dof ≈ 1, and the report
/// is complete. A capture of another scan is refused with no report left behind.
#[test]
fn diagnose_finds_the_background_the_simulation_left_out() {
    let (dir, rep) = diagnose_demo("diagnose_demo_measured.json", &[]);
    let scenes = root().join("scenes");
    assert_eq!(
        files_in(&rep),
        [
            "diagnosis.json",
            "diagnosis.txt",
            "residual_map_after.png",
            "residual_map_before.png",
            "residual_xt_after.png",
            "residual_xt_before.png",
            "worst_points.png"
        ]
    );
    let j: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(rep.join("diagnosis.json")).expect("diagnosis.json"),
    )
    .expect("diagnosis.json is JSON");
    let d = &j["diagnosis"];
    assert!(!d["before"]["flagged_points"]
        .as_array()
        .expect("flagged_points")
        .is_empty());
    let found = d["found"].as_array().expect("found");
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(found[0]["effect"], "bias");
    let (b, s) = (
        found[0]["params"][0]["value"].as_f64().expect("value"),
        found[0]["params"][0]["std_err"].as_f64().expect("std_err"),
    );
    assert!((b - 0.5).abs() < 5.0 * s, "bias {b} ± {s}");
    let c = d["final_fit"]["chi2_per_dof"].as_f64().expect("chi2");
    assert!((c - 1.0).abs() < 0.06, "χ²/dof {c}");
    assert!(d["after"]["flagged_points"]
        .as_array()
        .expect("flagged_points")
        .is_empty());
    let text = std::fs::read_to_string(rep.join("diagnosis.txt")).expect("diagnosis.txt");
    assert!(text.contains("background bias"), "{text}");

    // Another scan's capture: refused, naming both files, nothing written.
    let bad = dir.path().join("bad");
    let out = nlos()
        .args(["--quiet", "diagnose", "--scene"])
        .arg(scenes.join("diagnose_demo.json"))
        .arg("--measured")
        .arg(root().join("scenes/../tests/bad/does_not_exist.h5"))
        .arg("-o")
        .arg(&bad)
        .output()
        .expect("run nlos");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("does_not_exist.h5"));
    let other = dir.path().join("patch.h5");
    let out = render_scene(scenes.join("patch.json"), &other);
    assert!(out.status.success());
    let out = nlos()
        .args(["--quiet", "diagnose", "--scene"])
        .arg(scenes.join("diagnose_demo.json"))
        .arg("--measured")
        .arg(&other)
        .arg("-o")
        .arg(&bad)
        .output()
        .expect("run nlos");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("patch.h5") && err.contains("point counts differ"),
        "{err}"
    );
    assert!(files_in(&bad).is_empty(), "{:?}", files_in(&bad));
}

fn read_exr(path: &Path) -> Vec<f32> {
    let img = exr::prelude::read_first_flat_layer_from_file(path).unwrap();
    match &img.layer_data.channel_data.list[0].sample_data {
        exr::prelude::FlatSamples::F32(v) => v.clone(),
        other => panic!("{}: not f32: {other:?}", path.display()),
    }
}

/// A dataset folder: `meshes/square.obj` (a unit square in the z = 0 plane) and
/// `base.json` (scenes/patch.json on an 8 x 8 grid of 1024 bins).
fn dataset_folder() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir(d.join("meshes")).unwrap();
    std::fs::write(
        d.join("meshes/square.obj"),
        "v -0.5 -0.5 0\nv 0.5 -0.5 0\nv 0.5 0.5 0\nv -0.5 0.5 0\nf 1 2 3\nf 1 3 4\n",
    )
    .unwrap();
    let base = std::fs::read_to_string(root().join("scenes/patch.json"))
        .unwrap()
        .replace("\"n\": [16, 16]", "\"n\": [8, 8]")
        .replace("\"bins\": 2048", "\"bins\": 1024");
    std::fs::write(d.join("base.json"), base).unwrap();
    dir
}

#[test]
fn dataset_renders_scenes_with_ground_truth_seen_from_the_wall() {
    // After the fit to 0.3 m the square faces the wall at z = 0.5. (Shifted 4 mm in x so
    // that no scan point lies exactly on its diagonal edge, where the BVH's ray test is
    // not watertight: docs/validation.md.)
    let dir = dataset_folder();
    let d = dir.path();
    std::fs::write(
        d.join("spec.json"),
        r#"{"base": "base.json", "count": 2, "seed": 3, "meshes": "meshes", "size_m": [0.3, 0.3],
            "center_x": [0.004, 0.004], "center_y": [0, 0], "center_z": [0.5, 0.5], "albedo": [0.7, 0.7],
            "rotate": false}"#,
    )
    .unwrap();
    let out = d.join("out");
    let run = |extra: &[&str]| {
        nlos()
            .args(["--quiet", "dataset"])
            .arg(d.join("spec.json"))
            .arg("-o")
            .arg(&out)
            .args(extra)
            .output()
            .unwrap()
    };
    // Shard 2 of 2 renders scene 1 only.
    let st = run(&["--shard", "2/2"]);
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    assert_eq!(
        files_in(&out),
        vec!["dataset.shard-2-of-2.json".to_string(), "scene_0001".into()]
    );
    let st = run(&[]);
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let s0 = out.join("scene_0000");
    let cap = nlos_io::hdf5::read_capture(s0.join("capture.h5")).unwrap();
    assert!(cap.total() > 0.0);
    // Ground truth: the 8 x 8 grid over 0.6 m has cell centres at ±0.0375, ±0.1125, ...;
    // 4 x 4 of them lie over the 0.3 m square, at depth 0.5 with the normal facing the wall.
    let mask = read_exr(&s0.join("gt_mask.exr"));
    let depth = read_exr(&s0.join("gt_depth.exr"));
    let nz = read_exr(&s0.join("gt_normal_z.exr"));
    let albedo = read_exr(&s0.join("gt_albedo.exr"));
    assert_eq!(mask.len(), 64);
    assert_eq!(mask.iter().filter(|&&m| m == 1.0).count(), 16, "{mask:?}");
    for i in (0..64).filter(|&i| mask[i] == 1.0) {
        assert!((depth[i] - 0.5).abs() < 1e-5, "depth {}", depth[i]);
        assert!((nz[i] + 1.0).abs() < 1e-6, "normal z {}", nz[i]);
        assert!((albedo[i] - 0.7).abs() < 1e-6);
    }
    assert!(s0.join("gt_depth.png").exists() && s0.join("scene.json").exists());
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(index["scenes"].as_array().map(|a| a.len()), Some(2));
    // The base names no method: the dataset default, said in the index, the scene and the
    // run record (#20 item 6).
    assert_eq!(index["method_is_dataset_default"], true);
    assert_eq!(index["method"]["type"], "hierarchical");
    let scene: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(s0.join("scene.json")).unwrap()).unwrap();
    assert_eq!(scene["render"]["method"]["type"], "hierarchical");
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(s0.join("capture.json")).unwrap()).unwrap();
    assert_eq!(
        record["method"]["type"], "hierarchical",
        "{}",
        record["method"]
    );
    // The same spec draws the same scenes (here: scene 1 as drawn by the shard run).
    let shard: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("dataset.shard-2-of-2.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(shard["scenes"][0]["objects"], index["scenes"][1]["objects"]);
}

#[test]
fn a_dataset_keeps_the_method_its_base_names_and_says_the_default_otherwise() {
    let dir = dataset_folder();
    let d = dir.path();
    let mut base: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("base.json")).unwrap()).unwrap();
    base["render"] = serde_json::json!({"method": {"type": "deterministic"}});
    std::fs::write(d.join("base.json"), base.to_string()).unwrap();
    std::fs::write(
        d.join("spec.json"),
        r#"{"base": "base.json", "count": 1, "seed": 3, "meshes": "meshes", "size_m": [0.3, 0.3],
            "center_x": [0.004, 0.004], "center_y": [0, 0], "center_z": [0.5, 0.5], "albedo": [0.7, 0.7],
            "rotate": false}"#,
    )
    .unwrap();
    let out = d.join("out");
    let st = nlos()
        .arg("dataset")
        .arg(d.join("spec.json"))
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(!err.contains("dataset default"), "{err}");
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(index["method_is_dataset_default"], false);
    assert_eq!(index["method"]["type"], "deterministic");
    let record: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("scene_0000/capture.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        record["method"]["type"], "deterministic",
        "{}",
        record["method"]
    );
    // Without a method the default is announced on stderr.
    base["render"] = serde_json::json!({});
    std::fs::write(d.join("base.json"), base.to_string()).unwrap();
    let st = nlos()
        .arg("dataset")
        .arg(d.join("spec.json"))
        .arg("-o")
        .arg(d.join("out2"))
        .output()
        .unwrap();
    assert!(st.status.success());
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(
        err.contains("the dataset default") && err.contains("2 %"),
        "{err}"
    );
}

#[test]
fn a_long_deterministic_render_runs_a_pilot_and_records_it() {
    // patch.json: 256 transients, deterministic (no method named): the pilot renders 4
    // of them by both methods; its figures go into the run record. `--no-pilot` and
    // renders under 256 transients skip it.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("p.h5");
    let st = nlos()
        .arg("render")
        .arg(root().join("scenes/patch.json"))
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    assert!(String::from_utf8_lossy(&st.stderr).contains("pilot: 4 scan points"));
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("p.json")).unwrap()).unwrap();
    let p = &record["pilot"];
    assert_eq!(p["points"], serde_json::json!([41, 79, 139, 237]), "{p}");
    assert_eq!(p["n_transients"], 256);
    assert!(p["seconds_per_point"].as_f64().unwrap() > 0.0);
    // A 10 cm patch: the clusters are exact to well under 1 % per point.
    assert!(p["hierarchical_rms"].as_f64().unwrap() < 0.01, "{p}");
    let st = nlos()
        .args(["--quiet", "render"])
        .arg(root().join("scenes/patch.json"))
        .arg("-o")
        .arg(dir.path().join("q.h5"))
        .arg("--no-pilot")
        .output()
        .unwrap();
    assert!(st.status.success());
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("q.json")).unwrap()).unwrap();
    assert!(record.get("pilot").is_none());
    // The same capture either way: the pilot changes nothing.
    assert_eq!(
        std::fs::read(dir.path().join("p.h5")).unwrap(),
        std::fs::read(dir.path().join("q.h5")).unwrap()
    );
}

#[test]
fn dataset_ground_truth_sees_the_nearest_of_several_objects_and_their_materials() {
    // Two 0.3 m squares over the same 4 x 4 scan points at random depths in [0.4, 0.7],
    // each Lambertian, Phong or retroreflective: the ground truth must show the nearer
    // one (depth, normal, albedo = its Lambertian albedo or its lobes' kd) and the
    // scene must hold both objects with the drawn materials.
    let dir = dataset_folder();
    let d = dir.path();
    std::fs::write(
        d.join("spec.json"),
        r#"{"base": "base.json", "count": 3, "seed": 11, "meshes": "meshes", "size_m": [0.3, 0.3],
            "center_x": [0.004, 0.004], "center_y": [0, 0], "center_z": [0.4, 0.7], "albedo": [0.2, 0.9],
            "rotate": false, "objects": [2, 2], "materials": ["lambertian", "phong", "retroreflective"],
            "ks": [0.3, 0.5], "exponent": [20, 40]}"#,
    )
    .unwrap();
    let out = d.join("out");
    nlos_ok(&[
        "dataset".as_ref(),
        d.join("spec.json").as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("dataset.json")).unwrap()).unwrap();
    let mut kinds = std::collections::BTreeSet::new();
    for i in 0..3 {
        let objs = index["scenes"][i]["objects"].as_array().unwrap();
        assert_eq!(objs.len(), 2, "{objs:?}");
        let s = out.join(format!("scene_{i:04}"));
        let scene: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(s.join("scene.json")).unwrap()).unwrap();
        assert_eq!(scene["hidden"].as_array(), Some(objs));
        // The nearer square and what the ground truth must show of it.
        let z = |o: &serde_json::Value| o["translation"][2].as_f64().unwrap();
        let near = objs.iter().min_by(|a, b| z(a).total_cmp(&z(b))).unwrap();
        let m = &near["material"];
        let kind = m["type"].as_str().unwrap().to_string();
        let albedo = match kind.as_str() {
            "lambertian" => m["albedo"].as_f64().unwrap(),
            "phong" | "retroreflective" => {
                let (kd, ks) = (m["kd"].as_f64().unwrap(), m["ks"].as_f64().unwrap());
                assert!((0.3..=0.5).contains(&ks) && kd + ks <= 1.0 + 1e-12, "{m}");
                kd
            }
            other => panic!("unexpected material {other}"),
        };
        for o in objs {
            kinds.insert(o["material"]["type"].as_str().unwrap().to_string());
        }
        let mask = read_exr(&s.join("gt_mask.exr"));
        let depth = read_exr(&s.join("gt_depth.exr"));
        let nz = read_exr(&s.join("gt_normal_z.exr"));
        let gt_albedo = read_exr(&s.join("gt_albedo.exr"));
        assert_eq!(
            mask.iter().filter(|&&v| v == 1.0).count(),
            16,
            "scene {i}: {mask:?}"
        );
        for k in (0..64).filter(|&k| mask[k] == 1.0) {
            assert!(
                (depth[k] as f64 - z(near)).abs() < 1e-5,
                "scene {i}: depth {} vs {}",
                depth[k],
                z(near)
            );
            assert!((nz[k] + 1.0).abs() < 1e-6, "scene {i}: normal z {}", nz[k]);
            assert!(
                (gt_albedo[k] as f64 - albedo).abs() < 1e-6,
                "scene {i}: albedo {} vs {albedo}",
                gt_albedo[k]
            );
        }
        let cap = nlos_io::hdf5::read_capture(s.join("capture.h5")).unwrap();
        assert!(cap.total() > 0.0);
    }
    // Six objects over three classes: more than one class was drawn.
    assert!(kinds.len() >= 2, "{kinds:?}");
}

#[test]
fn a_sigkilled_render_resumes_from_its_checkpoint_bit_identically() {
    // A real SIGKILL at an arbitrary moment (the test hook above stops between blocks).
    let scene = root().join("scenes/patch.json");
    let dir = tempfile::tempdir().unwrap();
    let (one, cut) = (dir.path().join("one"), dir.path().join("cut"));
    let render = |out: &Path, extra: &[&str]| {
        let mut c = nlos();
        c.args(["--quiet", "render"])
            .arg(&scene)
            .arg("-o")
            .arg(out)
            .args(["--checkpoint-every", "1", "--threads", "1"])
            .args(extra);
        c
    };
    let st = render(&one.join("p.h5"), &[]).output().unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    std::fs::create_dir_all(&cut).unwrap();
    let partial = cut.join("p.h5.partial");
    let mut child = render(&cut.join("p.h5"), &[]).spawn().unwrap();
    // Kill once a few of the 256 blocks are on disk.
    let t = std::time::Instant::now();
    let header = loop {
        if let Ok(f) = nlos_io::rows::RowsFile::open(&partial) {
            if f.blocks.len() >= 3 {
                break f.valid_len;
            }
        }
        assert!(t.elapsed().as_secs() < 120, "no checkpoint appeared");
        std::thread::sleep(std::time::Duration::from_millis(5));
    };
    child.kill().unwrap();
    let status = child.wait().unwrap();
    assert!(
        !status.success(),
        "the render finished before the kill: make it longer"
    );
    assert!(!cut.join("p.h5").exists(), "{:?}", files_in(&cut));
    assert!(std::fs::metadata(&partial).unwrap().len() >= header);
    let st = render(&cut.join("p.h5"), &["--resume"]).output().unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let (a, b) = (output_bytes(&one), output_bytes(&cut));
    assert_eq!(
        a.iter().map(|x| &x.0).collect::<Vec<_>>(),
        b.iter().map(|x| &x.0).collect::<Vec<_>>()
    );
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{name} differs after SIGKILL and resume");
    }
}

/// A sweep over the patch scene (16×16 grid): 0°, 5°, 10° in every direction, with and
/// without noise, FBP on a small volume.
fn write_patch_sweep(dir: &Path) -> PathBuf {
    let spec = dir.join("sweep.json");
    let scene = root().join("scenes/patch.json");
    std::fs::write(
        &spec,
        serde_json::json!({
            "scene": scene.display().to_string(),
            "angles_deg": [0, 5, 10],
            "noise_seed": 3,
            "method": "fbp",
            "reconstruction": {"resolution": [16, 16, 32]},
        })
        .to_string(),
    )
    .unwrap();
    spec
}

fn run_sweep(spec: &Path, out: &Path) -> std::process::Output {
    nlos()
        .arg("sweep")
        .arg(spec)
        .arg("-o")
        .arg(out)
        .output()
        .unwrap()
}

fn cells_json(out: &Path) -> Vec<serde_json::Value> {
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    j["cells"].as_array().unwrap().clone()
}

#[test]
fn sweep_reconstructs_under_rotated_walls_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write_patch_sweep(dir.path());
    let out = dir.path().join("out");
    let st = run_sweep(&spec, &out);
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(err.contains("14 cells (0 already done"), "{err}");
    for f in ["sweep.png", "metrics.csv", "metrics.json"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 15, "{csv}");
    let cells = cells_json(&out);
    assert_eq!(cells.len(), 14);
    let get = |id: &str, key: &str| {
        cells
            .iter()
            .find(|c| c["id"] == id)
            .unwrap_or_else(|| panic!("no cell {id}"))[key]
            .as_f64()
            .unwrap()
    };
    // The reference is itself; noise alone costs something; each wall error costs more
    // at 10° than at 5°, and moves the scan points more.
    assert!(get("clean-0", "volume_nrmse") < 1e-12);
    assert!(get("clean-0", "rms_displacement_m") == 0.0);
    assert!(get("noisy-0", "volume_nrmse") > 0.0);
    for d in ["cw", "ccw", "fwd"] {
        for n in ["clean", "noisy"] {
            let (a, b) = (format!("{n}-{d}-5"), format!("{n}-{d}-10"));
            let (da, db) = (get(&a, "rms_displacement_m"), get(&b, "rms_displacement_m"));
            assert!(da > 0.005 && db > 1.3 * da, "{a}: {da} m, {b}: {db} m");
            let (aa, ab) = (
                get(&a, "rms_displacement_aimed_m"),
                get(&b, "rms_displacement_aimed_m"),
            );
            assert!(
                aa > 0.005 && ab > 1.3 * aa,
                "{a}: aimed {aa} m, {b}: {ab} m"
            );
        }
        let (ea, eb) = (
            get(&format!("clean-{d}-5"), "volume_nrmse"),
            get(&format!("clean-{d}-10"), "volume_nrmse"),
        );
        assert!(ea > 0.0 && eb > ea, "{d}: error {ea} at 5°, {eb} at 10°");
    }
    // Against the ground truth (the patch ray-cast from the true wall): the calibrated
    // reconstruction finds all of the patch within one voxel of its depth. (At this
    // test's coarse depth voxels the 10° cells are quantised to the same error or one
    // voxel more; docs/ablation.md has the finer bunny sweep.)
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let v = &j["volume"];
    let dz = (v["max"][2].as_f64().unwrap() - v["min"][2].as_f64().unwrap())
        / v["dims"][2].as_f64().unwrap();
    let (t0, c0) = (
        get("clean-0", "truth_depth_rmse_m"),
        get("clean-0", "truth_depth_coverage"),
    );
    assert!(
        t0 <= dz && c0 > 0.9,
        "0°: {t0} m (voxel {dz} m), coverage {c0}"
    );
    for d in ["cw", "ccw", "fwd"] {
        let t10 = get(&format!("clean-{d}-10"), "truth_depth_rmse_m");
        assert!(
            t10 >= t0 - 1e-9,
            "{d} 10°: {t10} m, better than 0° ({t0} m)"
        );
    }

    // Resume: two cells lost (as if the run had stopped), the rest must be kept as is.
    let cdir = out.join("cells");
    let keep = cdir.join("clean-ccw-5.json");
    let before = std::fs::read_to_string(&keep).unwrap();
    let mtime = std::fs::metadata(&keep).unwrap().modified().unwrap();
    let lost = ["clean-cw-10.json", "noisy-fwd-5.json"];
    let old: Vec<serde_json::Value> = lost
        .iter()
        .map(|f| serde_json::from_str(&std::fs::read_to_string(cdir.join(f)).unwrap()).unwrap())
        .collect();
    for f in lost {
        std::fs::remove_file(cdir.join(f)).unwrap();
    }
    let st = run_sweep(&spec, &out);
    assert!(st.status.success());
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(err.contains("14 cells (12 already done, skipped)"), "{err}");
    assert_eq!(std::fs::read_to_string(&keep).unwrap(), before);
    assert_eq!(std::fs::metadata(&keep).unwrap().modified().unwrap(), mtime);
    // The recomputed cells are the same numbers (seeded noise, deterministic FBP).
    for (f, o) in lost.iter().zip(&old) {
        let new: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(cdir.join(f)).unwrap()).unwrap();
        for key in ["volume_nrmse", "correlation", "rms_displacement_m", "mip"] {
            assert_eq!(new[key], o[key], "{f}: {key}");
        }
    }
    // Another spec in the same folder is refused rather than mixed in.
    let other = dir.path().join("other.json");
    let text = std::fs::read_to_string(&spec)
        .unwrap()
        .replace("\"noise_seed\":3", "\"noise_seed\":4");
    std::fs::write(&other, text).unwrap();
    let st = run_sweep(&other, &out);
    assert!(!st.status.success());
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(err.contains("different sweep"), "{err}");
}

#[test]
fn sweep_rejects_bad_spec_fields_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let scene = root().join("scenes/patch.json").display().to_string();
    let cases = [
        (
            serde_json::json!({"scene": scene, "angel_deg": [5]}),
            "unknown field `angel_deg`",
        ),
        (
            serde_json::json!({"scene": scene, "capture": "x.h5"}),
            "`scene` and `capture`",
        ),
        (
            serde_json::json!({"angles_deg": [5]}),
            "`scene` or `capture`",
        ),
        (
            serde_json::json!({"scene": scene, "angles_deg": [0, -5]}),
            "`angles_deg[1]`",
        ),
        (
            serde_json::json!({"scene": scene, "directions": ["cw", "left"]}),
            "unknown variant `left`",
        ),
        (
            serde_json::json!({"scene": scene, "method": "lct"}),
            "field `method`: lct needs a regular grid",
        ),
        (
            serde_json::json!({"capture": "x.h5", "noise": [true]}),
            "field `noise`",
        ),
        (
            serde_json::json!({"scene": "no_such_scene.json"}),
            "field `scene`",
        ),
        (
            serde_json::json!({"scene": scene, "calibration": "calibration.json"}),
            "field `calibration`: only with `capture`",
        ),
    ];
    for (i, (spec, want)) in cases.iter().enumerate() {
        let path = dir.path().join(format!("bad{i}.json"));
        std::fs::write(&path, spec.to_string()).unwrap();
        let out = dir.path().join(format!("out{i}"));
        let st = run_sweep(&path, &out);
        assert_eq!(st.status.code(), Some(1), "case {i}");
        let err = String::from_utf8_lossy(&st.stderr);
        assert!(err.contains(&format!("bad{i}.json")), "case {i}: {err}");
        assert!(err.contains(want), "case {i}: want {want:?} in {err}");
        assert!(!out.exists(), "case {i}: output folder created");
    }
}

#[test]
fn an_exhaustive_render_over_its_memory_limit_streams_to_the_same_files() {
    // scenes/exhaustive_small.json: 256 transients x 512 bins, a 512 KiB capture. At
    // --memory-limit 64K the render takes blocks of 4 transients and the final HDF5 write
    // holds a chunk of 16 KiB (a quarter of the limit: 8 transients) and slices of 8
    // (nlos_io::h5stream): the files must be those of a 1G render that asks for 16 KiB
    // chunks, and H must hold the rows of the render's row file bit for bit; a default
    // 1G render (one 512 KiB chunk) holds the same values.
    let dir = tempfile::tempdir().unwrap();
    let scene = root().join("scenes/exhaustive_small.json");
    let run = |sub: &str, extra: &[&str]| {
        let out = dir.path().join(sub);
        let mut args: Vec<std::ffi::OsString> = vec![
            "render".into(),
            scene.clone().into(),
            "-o".into(),
            out.join("ex.h5").into(),
        ];
        args.extend(extra.iter().map(Into::into));
        let refs: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
        nlos_ok(&refs);
        out
    };
    let big = run("big", &["--h5-chunk", "16K"]);
    let small = run("small", &["--memory-limit", "64K"]);
    let a = output_bytes(&big);
    let b = output_bytes(&small);
    assert_eq!(
        a.iter().map(|x| &x.0).collect::<Vec<_>>(),
        b.iter().map(|x| &x.0).collect::<Vec<_>>()
    );
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{name} differs between --memory-limit 64K and 1G");
    }
    // The rows themselves, from a one-shard render's row file, merged at 64K.
    let shard = run("shard", &["--shard", "1/1", "--memory-limit", "64K"]);
    let rows = nlos_io::rows::RowsFile::open(shard.join("ex.shard-1-of-1.rows")).unwrap();
    let cap = nlos_io::load_any(big.join("ex.h5")).unwrap();
    let whole = run("whole", &[]);
    assert!(nlos_io::load_any(whole.join("ex.h5")).unwrap() == cap);
    assert!(
        std::fs::read(whole.join("ex.h5")).unwrap() != std::fs::read(big.join("ex.h5")).unwrap()
    );
    assert_eq!(cap.mode, nlos_core::CaptureMode::Exhaustive);
    assert_eq!(cap.n_transients(), 256);
    let mut want = vec![0f32; cap.data.len()];
    rows.read_output_into(0, &mut want).unwrap();
    assert!(cap.total() > 0.0);
    assert!(cap
        .data
        .iter()
        .zip(&want)
        .all(|(x, y)| x.to_bits() == y.to_bits()));
    nlos_ok(&[
        "merge".as_ref(),
        shard.join("ex.shard-1-of-1.rows").as_os_str(),
        "-o".as_ref(),
        shard.join("ex.h5").as_os_str(),
        "--memory-limit".as_ref(),
        "64K".as_ref(),
    ]);
    assert!(
        std::fs::read(shard.join("ex.h5")).unwrap() == std::fs::read(big.join("ex.h5")).unwrap(),
        "merged at 64K differs from the render"
    );
}

#[test]
fn render_writes_h_chunked_by_default_contiguous_or_deflated_on_request() {
    // scenes/exhaustive_small.json (H (512, 4, 4, 4, 4) float32, 2 KiB a transient):
    // default 1G -> one chunk of the whole H; --memory-limit 64K -> 16 KiB chunks
    // (512, 1, 1, 2, 4); --h5-layout contiguous -> no chunks; --h5-deflate 6 -> shuffle +
    // gzip level 6, smaller than raw. Every file holds the same capture (our reader),
    // and h5py reports those layouts.
    let dir = tempfile::tempdir().unwrap();
    let scene = root().join("scenes/exhaustive_small.json");
    let mut files = Vec::new();
    for (sub, extra) in [
        ("default", &[][..]),
        ("small", &["--memory-limit", "64K"][..]),
        ("contiguous", &["--h5-layout", "contiguous"][..]),
        ("deflate", &["--h5-deflate", "6"][..]),
    ] {
        let out = dir.path().join(sub).join("ex.h5");
        let mut args: Vec<std::ffi::OsString> = vec![
            "render".into(),
            scene.clone().into(),
            "-o".into(),
            out.clone().into(),
        ];
        args.extend(extra.iter().map(Into::into));
        let refs: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
        nlos_ok(&refs);
        files.push(out);
    }
    let cap = nlos_io::load_any(&files[0]).unwrap();
    assert!(cap.total() > 0.0);
    for f in &files[1..] {
        assert!(nlos_io::load_any(f).unwrap() == cap, "{}", f.display());
    }
    let len = |p: &Path| std::fs::metadata(p).unwrap().len();
    assert!(len(&files[3]) < len(&files[0]), "deflated is not smaller");
    let probe = Command::new("python3").args(["-c", "import h5py"]).output();
    if !matches!(&probe, Ok(o) if o.status.success()) {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI needs python3 with h5py"
        );
        eprintln!("SKIPPED: the h5py half (python3 with h5py is not available)");
        return;
    }
    let script = "import sys, h5py\n\
        got = [(lambda d: (d.chunks, d.compression, d.compression_opts, d.shuffle))\
        (h5py.File(p, 'r')['H']) for p in sys.argv[1:]]\n\
        want = [((512, 4, 4, 4, 4), None, None, False), ((512, 1, 1, 2, 4), None, None, False),\
        (None, None, None, False), ((512, 4, 4, 4, 4), 'gzip', 6, True)]\n\
        assert got == want, got\n\
        print('OK')";
    let out = Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(&files)
        .output()
        .unwrap();
    assert!(
        out.status.success() && String::from_utf8_lossy(&out.stdout).trim() == "OK",
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn bad_h5_layout_flags_fail_before_anything_is_written() {
    let scene = root().join("scenes/exhaustive_small.json");
    for (extra, want) in [
        (&["--h5-deflate", "12"][..], "--h5-deflate 12"),
        (&["--h5-deflate", "0"][..], "--h5-deflate 0"),
        (
            &["--h5-chunk", "1M", "--memory-limit", "1M"][..],
            "--h5-chunk 1M",
        ),
        (&["--h5-chunk", "lots"][..], "--h5-chunk lots"),
        (
            &["--h5-layout", "contiguous", "--h5-deflate", "3"][..],
            "--h5-layout chunked",
        ),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let st = nlos()
            .args(["--quiet", "render"])
            .arg(&scene)
            .arg("-o")
            .arg(dir.path().join("x.h5"))
            .args(extra)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&st.stderr);
        assert_eq!(st.status.code(), Some(1), "{extra:?}: {err}");
        assert!(err.contains(want), "{extra:?}: {err}");
        assert!(!err.contains("panicked"), "{extra:?}: {err}");
        assert!(
            files_in(dir.path()).is_empty(),
            "{extra:?}: {:?}",
            files_in(dir.path())
        );
    }
}

// ---- Issue 15: hardening for real users -------------------------------------------

/// `scenes/patch.json` on a 4 × 4 grid of 256 bins of 16 ps (renders in well under a
/// second), changed by `edit`, written to `dir/name`.
fn small_patch(dir: &Path, name: &str, edit: impl Fn(&mut serde_json::Value)) -> PathBuf {
    let text = std::fs::read_to_string(root().join("scenes/patch.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["capture"]["scan"]["n"] = serde_json::json!([4, 4]);
    v["time"] = serde_json::json!({"bins": 256, "bin_width": {"ps": 16}});
    edit(&mut v);
    let p = dir.join(name);
    std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    p
}

fn stderr_of(st: &std::process::Output) -> String {
    String::from_utf8_lossy(&st.stderr).into_owned()
}

/// Issue 15 item 1: `nlos render DIR/foo.json -o DIR/foo.h5` would write its run record
/// over the scene; any other JSON that is not an earlier run record is kept too. An
/// earlier render's record is replaced as before.
#[test]
fn render_never_writes_its_record_over_the_scene_or_another_json() {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_patch(dir.path(), "foo.json", |_| {});
    let before = std::fs::read(&scene).unwrap();
    let st = render_scene(&scene, dir.path().join("foo.h5"));
    let err = stderr_of(&st);
    assert_eq!(st.status.code(), Some(1), "{err}");
    assert!(
        err.contains("foo.json") && err.contains("scene") && err.contains("replace"),
        "{err}"
    );
    assert_eq!(std::fs::read(&scene).unwrap(), before, "the scene changed");
    assert_eq!(files_in(dir.path()), vec!["foo.json".to_string()]);

    // Another file that is no run record: kept, and the render refused.
    std::fs::write(dir.path().join("notes.json"), "{\"mine\": true}").unwrap();
    let st = render_scene(&scene, dir.path().join("notes.h5"));
    let err = stderr_of(&st);
    assert_eq!(st.status.code(), Some(1), "{err}");
    assert!(
        err.contains("notes.json") && err.contains("not the run record"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(dir.path().join("notes.json")).unwrap(),
        "{\"mine\": true}"
    );

    // A render's own record is replaced by the next render of the same name.
    let out = dir.path().join("out").join("foo.h5");
    for _ in 0..2 {
        let st = render_scene(&scene, &out);
        assert!(st.status.success(), "{}", stderr_of(&st));
    }
    assert_eq!(std::fs::read(&scene).unwrap(), before);
}

/// Issue 15 item 2: an output that is an input (the same path, another spelling of it,
/// a symbolic or a hard link) is refused by every subcommand before anything is written.
#[test]
fn an_output_that_is_an_input_is_refused_in_every_spelling() {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_patch(dir.path(), "s.json", |_| {});
    let g = dir.path().join("g.h5");
    let st = render_scene(&scene, &g);
    assert!(st.status.success(), "{}", stderr_of(&st));
    let bytes = std::fs::read(&g).unwrap();
    let sub = dir.path().join("sub");
    std::fs::create_dir(&sub).unwrap();
    let dotted = sub.join("..").join("g.h5");
    let hard = dir.path().join("hard.h5");
    std::fs::hard_link(&g, &hard).unwrap();
    let mut spellings = vec![g.clone(), dotted, hard.clone()];
    #[cfg(unix)]
    {
        let soft = dir.path().join("soft.h5");
        std::os::unix::fs::symlink(&g, &soft).unwrap();
        spellings.push(soft);
    }
    for out in &spellings {
        for args in [
            vec!["convert".into(), g.clone().into_os_string()],
            vec![
                "reconstruct".into(),
                g.clone().into_os_string(),
                "--method".into(),
                "bp".into(),
                "--resolution".into(),
                "4,4,8".into(),
            ],
        ] {
            let st = nlos()
                .arg("--quiet")
                .args(&args)
                .arg("-o")
                .arg(out)
                .output()
                .unwrap();
            let err = stderr_of(&st);
            assert_eq!(st.status.code(), Some(1), "{args:?} -o {out:?}: {err}");
            assert!(
                err.contains("refusing to replace an input") && err.contains("g.h5"),
                "{args:?} -o {out:?}: {err}"
            );
        }
    }
    assert_eq!(std::fs::read(&g).unwrap(), bytes, "the capture changed");
    // Nothing but the render's files, the links and the empty folder.
    assert!(
        !files_in(dir.path())
            .iter()
            .any(|f| f.starts_with(".nlos-staging") || f.contains("_front")),
        "{:?}",
        files_in(dir.path())
    );
    // calibrate: the output JSON may not be its voltages or galvo file either.
    let galvo = dir.path().join("galvo.json");
    std::fs::write(
        &galvo,
        r#"{"beta": [[0.1, 0], [0, 0.1]], "epsilon": [0, 0]}"#,
    )
    .unwrap();
    let volts = dir.path().join("v.csv");
    std::fs::write(&volts, "0,0\n").unwrap();
    let st = nlos()
        .args(["--quiet", "calibrate"])
        .arg(&g)
        .arg("--voltages")
        .arg(&volts)
        .arg("--galvo")
        .arg(&galvo)
        .arg("-o")
        .arg(&galvo)
        .output()
        .unwrap();
    let err = stderr_of(&st);
    assert_eq!(st.status.code(), Some(1), "{err}");
    assert!(
        err.contains("galvo model") && err.contains("refusing"),
        "{err}"
    );
}

/// Issue 15 item 3: a device, a folder or an oversized file where a file is expected is
/// refused at once, naming the file and what it is, whatever the reader.
#[test]
fn devices_folders_and_oversized_files_are_refused_by_every_reader() {
    let dir = tempfile::tempdir().unwrap();
    let big = dir.path().join("big.json");
    std::fs::File::create(&big)
        .unwrap()
        .set_len(300 << 20)
        .unwrap(); // sparse: over the 256 MiB text limit
    let huge = dir.path().join("huge.h5");
    std::fs::File::create(&huge)
        .unwrap()
        .set_len(1 << 40)
        .unwrap(); // sparse 1 TiB: over any memory budget
    let out = dir.path().join("o");
    let cases: Vec<(Vec<std::ffi::OsString>, &str, &str)> = vec![
        (
            vec![
                "render".into(),
                "/dev/zero".into(),
                "-o".into(),
                out.join("x.h5").into(),
            ],
            "/dev/zero",
            "found a device",
        ),
        (
            vec![
                "render".into(),
                dir.path().into(),
                "-o".into(),
                out.join("x.h5").into(),
            ],
            "scene file",
            "found a folder",
        ),
        (
            vec![
                "render".into(),
                big.clone().into(),
                "-o".into(),
                out.join("x.h5").into(),
            ],
            "big.json",
            "over the limit",
        ),
        (
            vec!["info".into(), "/dev/zero".into()],
            "/dev/zero",
            "found a device",
        ),
        (
            vec!["info".into(), huge.clone().into()],
            "huge.h5",
            "over the limit",
        ),
        (
            vec![
                "dataset".into(),
                "/dev/zero".into(),
                "-o".into(),
                out.clone().into(),
            ],
            "/dev/zero",
            "found a device",
        ),
        (
            vec![
                "sweep".into(),
                "/dev/zero".into(),
                "-o".into(),
                out.clone().into(),
            ],
            "/dev/zero",
            "found a device",
        ),
    ];
    for (args, name, want) in cases {
        let t = std::time::Instant::now();
        let st = nlos().arg("--quiet").args(&args).output().unwrap();
        let err = stderr_of(&st);
        assert_eq!(st.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains(name) && err.contains(want), "{args:?}: {err}");
        assert!(
            t.elapsed().as_secs() < 20,
            "{args:?} took {:?}",
            t.elapsed()
        );
    }
    assert!(!out.exists(), "{:?}", files_in(&out));
}

/// Issue 15 item 4: a flag that fails its check (`--memory-limit 1`,
/// `--checkpoint-every 0`) leaves no checkpoint behind, so the next plain render starts.
#[test]
fn a_flag_that_fails_its_check_leaves_no_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_patch(dir.path(), "s.json", |_| {});
    let out = dir.path().join("o").join("x.h5");
    for (flags, want) in [
        (
            &["--memory-limit", "1"][..],
            "--memory-limit 1 bytes is below",
        ),
        (&["--checkpoint-every", "0"][..], "--checkpoint-every 0"),
    ] {
        let st = nlos()
            .args(["--quiet", "render"])
            .arg(&scene)
            .arg("-o")
            .arg(&out)
            .args(flags)
            .output()
            .unwrap();
        let err = stderr_of(&st);
        assert_eq!(st.status.code(), Some(1), "{flags:?}: {err}");
        assert!(err.contains(want), "{flags:?}: {err}");
        assert!(
            files_in(&dir.path().join("o")).is_empty(),
            "{flags:?}: left {:?}",
            files_in(&dir.path().join("o"))
        );
    }
    let st = render_scene(&scene, &out);
    assert!(st.status.success(), "{}", stderr_of(&st));
}

/// Issue 15 item 5: `--resume` with no checkpoint is refused and renders nothing, also
/// when a finished output exists (which it leaves as it is).
#[test]
fn resume_without_a_checkpoint_is_refused_and_keeps_the_finished_output() {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_patch(dir.path(), "s.json", |_| {});
    let out = dir.path().join("o").join("x.h5");
    let resume = || {
        nlos()
            .args(["--quiet", "render"])
            .arg(&scene)
            .arg("-o")
            .arg(&out)
            .arg("--resume")
            .output()
            .unwrap()
    };
    let st = resume();
    let err = stderr_of(&st);
    assert_eq!(st.status.code(), Some(1), "{err}");
    assert!(
        err.contains("no checkpoint") && err.contains("x.h5.partial"),
        "{err}"
    );
    assert!(files_in(&dir.path().join("o")).is_empty());
    let st = render_scene(&scene, &out);
    assert!(st.status.success(), "{}", stderr_of(&st));
    let files = output_bytes(&dir.path().join("o"));
    let record = std::fs::read(dir.path().join("o/x.json")).unwrap();
    let st = resume();
    let err = stderr_of(&st);
    assert_eq!(st.status.code(), Some(1), "{err}");
    assert!(err.contains("is a finished render"), "{err}");
    assert_eq!(output_bytes(&dir.path().join("o")), files);
    assert_eq!(std::fs::read(dir.path().join("o/x.json")).unwrap(), record);
}

/// Issue 15 item 7: a scene with no hidden objects, a laser or sensor behind the wall,
/// or a negative time start renders, with a warning on stderr and in the run record.
#[test]
fn impossible_set_ups_warn_on_stderr_and_in_the_record() {
    let dir = tempfile::tempdir().unwrap();
    for (name, want, edit) in [
        (
            "empty",
            "no hidden objects",
            (|v: &mut serde_json::Value| v["hidden"] = serde_json::json!([]))
                as fn(&mut serde_json::Value),
        ),
        ("behind", "laser origin", |v| {
            v["capture"]["laser_origin"] = serde_json::json!([1.5, 0, -0.5])
        }),
        ("sensor", "sensor origin", |v| {
            v["capture"]["sensor_origin"] = serde_json::json!([0.5, 0, -0.2])
        }),
        ("negative", "negative optical path", |v| {
            v["time"]["start"] = serde_json::json!({"ps": -200})
        }),
    ] {
        let scene = small_patch(dir.path(), &format!("{name}.json"), edit);
        let out = dir.path().join(name).join("c.h5");
        let st = render_scene(&scene, &out);
        let err = stderr_of(&st);
        assert!(st.status.success(), "{name}: {err}");
        assert!(
            err.contains("warning") && err.contains(want),
            "{name}: {err}"
        );
        let rec: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join(name).join("c.json")).unwrap(),
        )
        .unwrap();
        let w = rec["warnings"]
            .as_array()
            .unwrap_or_else(|| panic!("{name}: {rec}"));
        assert!(
            w.iter().any(|s| s.as_str().unwrap().contains(want)),
            "{name}: {w:?}"
        );
    }
    // The plain patch warns of nothing, and its record has no warnings.
    let scene = small_patch(dir.path(), "ok.json", |_| {});
    let st = render_scene(&scene, dir.path().join("ok").join("c.h5"));
    assert!(!stderr_of(&st).contains("warning"), "{}", stderr_of(&st));
}

/// Issue 15 item 10: with stderr not a terminal, a long run prints a progress line
/// (done/total, rate, time left) at a steady interval (`NLOS_PROGRESS_SECS`).
#[test]
fn progress_is_printed_as_lines_when_stderr_is_not_a_terminal() {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_patch(dir.path(), "s.json", |v| {
        v["capture"]["scan"]["n"] = serde_json::json!([16, 16]);
        v["time"] = serde_json::json!({"bins": 2048, "bin_width": {"ps": 4}});
    });
    let st = nlos()
        .env("NLOS_PROGRESS_SECS", "0.01")
        .args(["render"])
        .arg(&scene)
        .arg("-o")
        .arg(dir.path().join("x.h5"))
        .args(["--checkpoint-every", "16", "--threads", "1"])
        .output()
        .unwrap();
    let err = stderr_of(&st);
    assert!(st.status.success(), "{err}");
    let lines: Vec<&str> = err
        .lines()
        .filter(|l| l.starts_with("render: ") && l.contains("/256 (") && l.contains(" left"))
        .collect();
    assert!(lines.len() >= 2, "{err}");
    assert!(lines.last().unwrap().contains("256/256 (100.0 %)"), "{err}");
}

/// Issue 15 item 13: the OS error is printed once; argument errors exit 1 like every
/// other error (help exits 0); shards of different splits are named as such; the record
/// holds the method as JSON; `reconstruct --help` shows its defaults and the end of
/// --bins; `compare --help` describes the values of --counts.
#[test]
fn errors_are_printed_once_exit_1_and_help_shows_defaults() {
    let dir = tempfile::tempdir().unwrap();
    let st = render_scene("no/such/scene.json", dir.path().join("x.h5"));
    let err = stderr_of(&st);
    assert_eq!(err.matches("os error 2").count(), 1, "{err}");
    assert!(err.contains("no/such/scene.json"), "{err}");
    let st = nlos().args(["info", "no/such/file.h5"]).output().unwrap();
    assert_eq!(
        stderr_of(&st).matches("os error 2").count(),
        1,
        "{}",
        stderr_of(&st)
    );

    let st = nlos().args(["render", "x.json"]).output().unwrap();
    assert_eq!(st.status.code(), Some(1), "{}", stderr_of(&st));
    assert!(stderr_of(&st).contains("--output"), "{}", stderr_of(&st));
    let st = nlos().args(["reconstruct", "--help"]).output().unwrap();
    assert_eq!(st.status.code(), Some(0));
    let help = String::from_utf8_lossy(&st.stdout);
    for want in [
        "[default: 64,64,64]",
        "[default: 0.8]",
        "[default: 50]",
        "[default: 1e-3",
        "LAST excluded",
    ] {
        assert!(
            help.contains(want),
            "reconstruct --help lacks {want}: {help}"
        );
    }
    let st = nlos().args(["compare", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&st.stdout);
    for want in [
        "A holds photon counts",
        "B holds photon counts",
        "no Poisson deviance",
    ] {
        assert!(help.contains(want), "compare --help lacks {want}: {help}");
    }

    let scene = small_patch(dir.path(), "s.json", |_| {});
    let out = dir.path().join("m").join("c.h5");
    for shard in ["1/2", "2/3"] {
        let st = nlos()
            .args(["--quiet", "render"])
            .arg(&scene)
            .arg("-o")
            .arg(&out)
            .args(["--shard", shard])
            .output()
            .unwrap();
        assert!(st.status.success(), "{}", stderr_of(&st));
    }
    let st = nlos()
        .args(["--quiet", "merge"])
        .arg(dir.path().join("m/c.shard-1-of-2.rows"))
        .arg(dir.path().join("m/c.shard-2-of-3.rows"))
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    let err = stderr_of(&st);
    assert_eq!(st.status.code(), Some(1), "{err}");
    assert!(
        err.contains("shard 2/3") && err.contains("shard 1/2"),
        "{err}"
    );
    assert!(!err.contains("given twice"), "{err}");

    let st = render_scene(&scene, dir.path().join("r").join("c.h5"));
    assert!(st.status.success(), "{}", stderr_of(&st));
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("r/c.json")).unwrap())
            .unwrap();
    assert!(rec["method"]["type"].is_string(), "{}", rec["method"]);
    assert!(rec["sampling"].is_string(), "{}", rec["sampling"]);
}

/// Issue 15 item 12: diagnose, calibration and reconstruction (Poisson-TV with the
/// cross-validated and a fixed λ, backprojection, FBP) give the same bits at 1, 2 and 3
/// threads, run after run (as render's determinism is tested).
#[test]
fn diagnose_reconstruct_and_calibrate_are_the_same_bits_at_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let scenes = root().join("scenes");
    let m = dir.path().join("m.h5");
    let st = render_scene(scenes.join("diagnose_demo_measured.json"), &m);
    assert!(st.status.success(), "{}", stderr_of(&st));
    let tilt = dir.path().join("tilt.h5");
    let st = render_scene(scenes.join("calib_tilted.json"), &tilt);
    assert!(st.status.success(), "{}", stderr_of(&st));
    let run = |threads: &str, i: usize| -> Vec<Vec<u8>> {
        let rep = dir.path().join(format!("rep_{threads}_{i}"));
        let st = nlos()
            .env("RAYON_NUM_THREADS", threads)
            .args(["--quiet", "diagnose", "--bootstrap", "40", "--nominal"])
            .arg(dir.path().join("m.h5"))
            .arg("--measured")
            .arg(dir.path().join("m.counts.h5"))
            .arg("-o")
            .arg(&rep)
            .output()
            .unwrap();
        assert!(st.status.success(), "{}", stderr_of(&st));
        let mut volumes = Vec::new();
        let cases: [(&str, &str, &[&str]); 4] = [
            (
                "auto",
                "poisson-tv",
                &["--lambda", "auto", "--iterations", "8"],
            ),
            (
                "fixed",
                "poisson-tv",
                &["--lambda", "0.02", "--iterations", "8"],
            ),
            ("bp", "bp", &[]),
            ("fbp", "fbp", &[]),
        ];
        for (name, method, extra) in cases {
            let vol = dir.path().join(format!("v_{name}_{threads}_{i}.h5"));
            let st = nlos()
                .env("RAYON_NUM_THREADS", threads)
                .args(["--quiet", "reconstruct"])
                .arg(dir.path().join("m.counts.h5"))
                .args(["--method", method, "--resolution", "8,8,16"])
                .args(extra)
                .arg("-o")
                .arg(&vol)
                .output()
                .unwrap();
            assert!(st.status.success(), "{}", stderr_of(&st));
            let v = nlos_io::hdf5::read_volume(&vol).unwrap();
            volumes.push(
                v.data
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect::<Vec<u8>>(),
            );
        }
        let cal = dir.path().join(format!("cal_{threads}_{i}.json"));
        let st = nlos()
            .env("RAYON_NUM_THREADS", threads)
            .args(["--quiet", "calibrate"])
            .arg(dir.path().join("tilt.direct_counts.h5"))
            .arg("-o")
            .arg(&cal)
            .output()
            .unwrap();
        assert!(st.status.success(), "{}", stderr_of(&st));
        let mut out = vec![
            std::fs::read(rep.join("diagnosis.json")).unwrap(),
            std::fs::read(&cal).unwrap(),
        ];
        out.extend(volumes);
        out
    };
    let one = run("1", 0);
    for (t, i) in [("2", 0), ("3", 0), ("2", 1), ("2", 2), ("3", 1)] {
        let got = run(t, i);
        let names = [
            "diagnosis.json",
            "calibration.json",
            "Poisson-TV volume (automatic λ)",
            "Poisson-TV volume (λ 0.02)",
            "bp volume",
            "fbp volume",
        ];
        assert_eq!(got.len(), names.len());
        for (what, (a, b)) in names.iter().zip(one.iter().zip(&got)) {
            assert!(a == b, "{what} differs at {t} threads (run {i})");
        }
    }
}

/// The command lines of the README's tour (its first ```sh block after "A 30-second
/// tour"), with their trailing comments removed.
fn readme_tour() -> Vec<String> {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let tour = readme.split("## A 30-second tour").nth(1).expect("a tour");
    let block = tour
        .split("```sh")
        .nth(1)
        .unwrap()
        .split("```")
        .next()
        .unwrap();
    block
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with(char::is_whitespace))
        .map(|l| l.split("  #").next().unwrap().trim().to_string())
        .collect()
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        if p.is_dir() {
            copy_tree(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

/// Issue 15 item 6: every command line of the README's tour runs as written (through
/// `sh`, with `nlos` on the PATH) from a folder holding a copy of `scenes/` whose scans
/// are shrunk to at most 8 × 8 points (the occluder of `validate`: 4 × 4), and `../shared/data` linked to `$NLOS_DATA`
/// (lines that read it are skipped with a message when it is absent). The sharded
/// render merges to the bits of the unsharded one.
#[test]
fn the_readme_tour_runs_as_written() {
    let lines = readme_tour();
    assert!(lines.len() >= 14, "{lines:?}");
    assert!(
        lines
            .iter()
            .all(|l| l.starts_with("nlos ") || l.starts_with("for ")),
        "{lines:?}"
    );
    let tmp = tempfile::tempdir().unwrap();
    let work = tmp.path().join("nlos");
    copy_tree(&root().join("scenes"), &work.join("scenes"));
    let mut jsons = Vec::new();
    for sub in ["scenes", "scenes/dataset"] {
        for e in std::fs::read_dir(work.join(sub)).unwrap() {
            jsons.push(e.unwrap().path());
        }
    }
    for p in jsons {
        if p.extension().is_none_or(|x| x != "json") {
            continue;
        }
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        // validate renders the occluder 13 times: 4 × 4 points; every other scene 8 × 8.
        let most = if p.ends_with("occluder.json") { 4 } else { 8 };
        let Some(cap) = v.get_mut("capture") else {
            continue; // a dataset spec
        };
        for key in ["scan", "lasers", "sensors"] {
            let Some(s) = cap.get_mut(key).filter(|s| s.is_object()) else {
                continue;
            };
            match s["type"].as_str() {
                Some("grid") => {
                    let n: Vec<u64> = s["n"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|x| x.as_u64().unwrap().min(most))
                        .collect();
                    s["n"] = serde_json::json!(n);
                }
                Some("circles") => {
                    s["rings"] = 2.into();
                    s["points_per_ring"] = 6.into();
                }
                Some("random" | "spiral") => s["count"] = 12.into(),
                _ => {}
            }
        }
        std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    }
    let data = nlos_testkit::data::shared_data_dir().ok();
    #[cfg(unix)]
    if let Some(d) = &data {
        std::fs::create_dir_all(tmp.path().join("shared")).unwrap();
        std::os::unix::fs::symlink(d, tmp.path().join("shared/data")).unwrap();
    }
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_nlos"));
    let path = format!(
        "{}:{}",
        bin.parent().unwrap().display(),
        std::env::var("PATH").unwrap_or_default()
    );
    for line in &lines {
        if line.contains("../shared/data") && (data.is_none() || cfg!(not(unix))) {
            println!("SKIPPED: {line} (the shared data folder is not found)");
            continue;
        }
        let t = std::time::Instant::now();
        let st = Command::new("sh")
            .arg("-c")
            .arg(line)
            .current_dir(&work)
            .env("PATH", &path)
            .output()
            .unwrap();
        println!("{:6.1} s  {line}", t.elapsed().as_secs_f64());
        assert!(
            st.status.success(),
            "tour line `{line}` failed ({:?}): {}{}",
            st.status.code(),
            String::from_utf8_lossy(&st.stdout),
            stderr_of(&st)
        );
    }
    let a = nlos_io::hdf5::read_capture(work.join("out/bunny.h5")).unwrap();
    let b = nlos_io::hdf5::read_capture(work.join("out/b.h5")).unwrap();
    assert!(
        a.data == b.data,
        "the merged shards differ from the unsharded render"
    );
}

/// Issue 15 item 11: without --bins, reconstruct takes the window from the data and
/// prints it: for a 4096-bin capture whose object spans bins ~2000–2200 (which the
/// README's old `--bins 600,2048` cut) the window holds the whole object, and the patch
/// is found at its depth; --bins still overrides.
#[test]
fn reconstruct_chooses_the_time_window_from_the_data_and_prints_it() {
    let dir = tempfile::tempdir().unwrap();
    let scene = small_patch(dir.path(), "deep.json", |v| {
        v["capture"]["scan"]["n"] = serde_json::json!([16, 16]);
        v["time"] = serde_json::json!({"bins": 4096, "bin_width": {"ps": 4}});
        v["hidden"][0]["translation"] = serde_json::json!([0, 0, 1.2]);
        v["hidden"][0]["shape"]["size_m"] = serde_json::json!([0.3, 0.3]);
    });
    let cap = dir.path().join("deep_capture.h5");
    let st = render_scene(&scene, &cap);
    assert!(st.status.success(), "{}", stderr_of(&st));
    let out = dir.path().join("v.h5");
    let st = nlos()
        .arg("reconstruct")
        .arg(&cap)
        .args(["--method", "fbp", "--resolution", "16,16,32", "-o"])
        .arg(&out)
        .output()
        .unwrap();
    let err = stderr_of(&st);
    assert!(st.status.success(), "{err}");
    let line = err
        .lines()
        .find(|l| l.starts_with("time window: bins "))
        .unwrap_or_else(|| panic!("no window printed: {err}"));
    let range = line["time window: bins ".len()..]
        .split(' ')
        .next()
        .unwrap();
    let (a, b) = range.split_once("..").unwrap();
    let (a, b): (usize, usize) = (a.parse().unwrap(), b.parse().unwrap());
    // The patch's paths: 2·sqrt(1.2² + r²) for r up to the grid corner and patch edge.
    let c = nlos_io::hdf5::read_capture(&cap).unwrap();
    let (first, last) = (0..c.time.bins)
        .filter(|&t| (0..c.n_transients()).any(|k| c.transient(k)[t] > 0.0))
        .fold((usize::MAX, 0), |(lo, hi), t| (lo.min(t), hi.max(t)));
    assert!(first > 1900 && last < 2400, "signal at {first}..{last}");
    assert!(
        a <= first && b > last && b <= 4096,
        "window {a}..{b}, signal {first}..{last}"
    );
    let v = nlos_io::hdf5::read_volume(&out).unwrap();
    let info: serde_json::Value = serde_json::from_str(&v.info).unwrap();
    assert_eq!(info["bin_range"], serde_json::json!([a, b]));
    assert!(info["bin_window"]
        .as_str()
        .unwrap()
        .contains("from the data"));
    let (imax, _) = v
        .data
        .iter()
        .enumerate()
        .max_by(|x, y| x.1.total_cmp(y.1))
        .unwrap();
    let nz = v.dims[2];
    let z =
        v.bbox_min[2] + ((imax % nz) as f64 + 0.5) * (v.bbox_max[2] - v.bbox_min[2]) / nz as f64;
    assert!(
        (z - 1.2).abs() < 0.06,
        "peak depth {z:.3} m in {:?}..{:?}",
        v.bbox_min,
        v.bbox_max
    );
    // --bins overrides, and nothing is printed about the window.
    let st = nlos()
        .arg("reconstruct")
        .arg(&cap)
        .args([
            "--method",
            "bp",
            "--resolution",
            "4,4,8",
            "--bins",
            "1800,2600",
            "-o",
        ])
        .arg(dir.path().join("w.h5"))
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", stderr_of(&st));
    assert!(
        !stderr_of(&st).contains("time window"),
        "{}",
        stderr_of(&st)
    );
}
