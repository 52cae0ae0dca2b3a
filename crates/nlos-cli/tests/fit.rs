//! `nlos fit` end to end at CI size: a capture rendered and Poisson-sampled by `nlos
//! render`, fitted, and the fitted scene rendered again by `nlos render` — on a confocal
//! grid (LCT start) and on concentric circles (backprojection start).

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use std::path::Path;
use std::process::Command;

fn nlos() -> Command {
    Command::new(env!("CARGO_BIN_EXE_nlos"))
}

fn run(args: &[&str], dir: &Path) {
    let out = nlos().current_dir(dir).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "nlos {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A 0.3 m plane tilted 15° about y at 0.45 m, two halves of albedo 0.9 and 0.3, seen by
/// `scan`; jitter, background and Poisson counts. `material` is `lambertian` or
/// `corner_cube` (a retroreflecting sheet with a 1 cm beam, 2·10³ times brighter at this
/// distance: the laser's power is lowered by that to keep ~10³ photons per point).
fn scene_of(scan: &str, material: &str) -> String {
    let (mat, ppp) = match material {
        "lambertian" => (r#""type": "lambertian""#, 2.5e8),
        "corner_cube" => (r#""type": "corner_cube", "beam_radius_m": 0.01"#, 1.2e5),
        m => panic!("material {m}"),
    };
    format!(
        r#"{{
  "wall": {{"center": [0, 0, 0], "normal": [0, 0, 1], "u_axis": [1, 0, 0], "size_m": [1.2, 1.2], "albedo": 1}},
  "capture": {{"mode": "confocal", "laser_origin": [0.8, 0, 0.6], "sensor_origin": [0.8, 0, 0.6],
              "scan": {scan}}},
  "time": {{"bins": 160, "bin_width": {{"ps": 16}}, "start": {{"ps": 2400}}}},
  "gamma": {{"photons_per_pulse": {ppp:e}, "detector_area_m2": 1e-2, "spot_area_m2": 1e-2}},
  "hidden": [
    {{"shape": {{"type": "rectangle", "size_m": [0.15, 0.3], "subdivisions": 2}},
      "rotation": {{"axis": [0, 1, 0], "angle_deg": 15}}, "translation": [-0.0724, 0, 0.4694],
      "material": {{{mat}, "albedo": 0.9}}}},
    {{"shape": {{"type": "rectangle", "size_m": [0.15, 0.3], "subdivisions": 2}},
      "rotation": {{"axis": [0, 1, 0], "angle_deg": 15}}, "translation": [0.0724, 0, 0.4306],
      "material": {{{mat}, "albedo": 0.3}}}}
  ],
  "sensor": {{"jitter": {{"sigma_ps": 40}}, "bias": 0.05, "poisson": true, "seed": 11}}
}}"#
    )
}

fn scene(scan: &str) -> String {
    scene_of(scan, "lambertian")
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn deviance(y: &[f32], mu: &[f32], window: [usize; 2], bins: usize) -> f64 {
    let mut d = 0.0;
    for k in 0..y.len() / bins {
        for b in window[0]..window[1] {
            let (y, m) = (
                f64::from(y[k * bins + b]),
                f64::from(mu[k * bins + b]).max(1e-12),
            );
            d += 2.0 * (if y > 0.0 { y * (y / m).ln() } else { 0.0 } - (y - m));
        }
    }
    d
}

/// `nlos fit` of `cap.counts.h5` into `fit/` at CI size: 8 × 8 cells, 2 levels, 15
/// iterations per round, λ = 1.
const FIT_CI: &[&str] = &[
    "--quiet",
    "fit",
    "cap.counts.h5",
    "-o",
    "fit",
    "--resolution",
    "8,8",
    "--levels",
    "2",
    "--iterations",
    "15",
    "--lambda",
    "1",
];

/// Renders `scan` with `material`, fits it with `extra` flags, checks the fit and its
/// re-render, and returns fit.json.
fn fit_case(scan: &str, material: &str, extra: &[&str], name: &str) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("scene.json"), scene_of(scan, material)).unwrap();
    run(&["--quiet", "render", "scene.json", "-o", "cap.h5"], d);
    let mut args = FIT_CI.to_vec();
    args.extend_from_slice(extra);
    run(&args, d);
    for f in [
        "scene.json",
        "surface.obj",
        "fit.json",
        "fit.log",
        "depth.png",
        "albedo.png",
        "normals.png",
        "residual_xt_before.png",
        "residual_xt_after.png",
    ] {
        assert!(d.join("fit").join(f).is_file(), "{name}: fit/{f} missing");
    }
    let rep = read_json(&d.join("fit/fit.json"));
    let ratio = rep["deviance_ratio"].as_f64().unwrap();
    let before = rep["start_deviance_ratio"].as_f64().unwrap();
    let chi2 = rep["chi2_per_dof"].as_f64().unwrap();
    eprintln!("{name}: deviance ratio {before:.3} -> {ratio:.3}, chi2/dof {chi2:.3}");
    assert!(chi2.is_finite() && ratio.is_finite());
    // The fit removes at least half of its start's excess deviance (over the Poisson
    // noise's expectation, ratio 1).
    assert!(
        before - ratio >= 0.5 * (before - 1.0),
        "{name}: deviance ratio {before} -> {ratio}"
    );
    // Depth at the surface's interior vertices (|x|, |y| < 0.1 m) against the plane
    // z = 0.45 − x·tan 15°.
    let obj = std::fs::read_to_string(d.join("fit/surface.obj")).unwrap();
    let (mut se, mut n) = (0.0, 0);
    for l in obj.lines().filter(|l| l.starts_with("v ")) {
        let v: Vec<f64> = l[2..]
            .split_whitespace()
            .map(|t| t.parse().unwrap())
            .collect();
        if v[0].abs() < 0.1 && v[1].abs() < 0.1 {
            se += (v[2] - (0.45 - v[0] * 15f64.to_radians().tan())).powi(2);
            n += 1;
        }
    }
    let rmse = (se / f64::from(n)).sqrt();
    eprintln!(
        "{name}: depth RMSE {:.2} mm over {n} interior vertices",
        1e3 * rmse
    );
    assert!(
        n >= 4 && rmse < 0.01,
        "{name}: depth RMSE {rmse} m over {n} vertices"
    );
    // The scene it writes renders, with `nlos render`, to the fit's own expectation: the
    // deviance of the counts against the re-render is the fit's (visibility, which the
    // fit leaves out, changes nothing on this unoccluded plane).
    run(&["--quiet", "render", "fit/scene.json", "-o", "re.h5"], d);
    let y = nlos_io::load_any(d.join("cap.counts.h5")).unwrap();
    let mu = nlos_io::load_any(d.join("re.h5")).unwrap();
    assert_eq!(
        y.data.len(),
        mu.data.len(),
        "{name}: re-render has another shape"
    );
    let w = rep["window"].as_array().unwrap();
    let window = [
        w[0].as_u64().unwrap() as usize,
        w[1].as_u64().unwrap() as usize,
    ];
    let dev = deviance(&y.data, &mu.data, window, y.time.bins);
    let fit_dev = rep["deviance"].as_f64().unwrap();
    assert!(
        (dev - fit_dev).abs() <= 0.02 * fit_dev,
        "{name}: the re-rendered scene's deviance {dev} is not the fit's {fit_dev}"
    );
    rep
}

/// With `--material auto`, the material fitted is `want`: a retroreflector replaces the
/// Lambertian default only when Vuong's z says it is significantly closer to the counts;
/// here the data decide clearly either way (|z| > 5).
fn assert_chosen(rep: &serde_json::Value, want: &str, name: &str) {
    eprintln!("{name}: material trials {}", rep["material_trials"]);
    assert_eq!(rep["surface"]["material"], want, "{name}");
    let trials = rep["material_trials"].as_array().unwrap();
    assert_eq!(trials.len(), 2, "{name}: {trials:?}");
    assert_eq!(trials[0]["material"], "lambertian");
    assert!(trials[0]["vuong_z_against_first"].is_null());
    let z = trials[1]["vuong_z_against_first"].as_f64().unwrap();
    // Far beyond chance either way: a corner cube's 1/r² (and its missing sensor-side
    // cosines) is not a Lambertian surface's 1/r⁴.
    if want == "lambertian" {
        assert!(z < -5.0, "{name}: z {z}");
    } else {
        assert!(z > 5.0, "{name}: z {z}");
    }
}

const GRID: &str = r#"{"type": "grid", "n": [12, 12], "size_m": [0.5, 0.5]}"#;

#[test]
fn fit_of_a_grid_capture_rerenders_to_its_own_expectation_and_auto_keeps_lambertian() {
    let rep = fit_case(GRID, "lambertian", &["--material", "auto"], "grid");
    assert_chosen(&rep, "lambertian", "grid");
}

#[test]
fn fit_of_a_concentric_circle_capture_rerenders_to_its_own_expectation() {
    fit_case(
        r#"{"type": "circles", "rings": 4, "points_per_ring": 24, "radius_m": 0.3}"#,
        "lambertian",
        &[],
        "circles",
    );
}

#[test]
fn a_corner_cube_capture_is_fitted_as_a_retroreflector_by_likelihood() {
    // The scene written is a corner_cube sheet that `nlos render` renders to the fit's
    // own expectation (fit_case's re-render check).
    let rep = fit_case(
        GRID,
        "corner_cube",
        &["--material", "auto"],
        "grid corner cube",
    );
    assert_chosen(&rep, "retroreflective", "grid corner cube");
    assert!(rep["surface"]["beam_radius_m"].as_f64().unwrap() > 0.0);
}

/// A folder holding `cap.counts.h5`: the plane on a 4 × 4 grid.
fn small_capture() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("scene.json"),
        scene(r#"{"type": "grid", "n": [4, 4], "size_m": [0.5, 0.5]}"#),
    )
    .unwrap();
    run(
        &["--quiet", "render", "scene.json", "-o", "cap.h5"],
        dir.path(),
    );
    dir
}

#[test]
fn fit_refuses_a_window_outside_the_capture_and_writes_nothing() {
    let dir = small_capture();
    let d = dir.path();
    let out = nlos()
        .current_dir(d)
        .args([
            "--quiet",
            "fit",
            "cap.counts.h5",
            "-o",
            "fit",
            "--bins",
            "100,400",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--bins") && err.contains("160"), "{err}");
    assert!(
        !d.join("fit").exists(),
        "a refused fit created its output folder"
    );
}

#[test]
fn fit_refuses_to_write_over_its_capture() {
    // The capture named as if it were one of the outputs (DIR/fit.json): refused before any
    // work, and the capture is unchanged.
    let dir = small_capture();
    let d = dir.path();
    std::fs::create_dir(d.join("out")).unwrap();
    std::fs::copy(d.join("cap.counts.h5"), d.join("out/fit.json")).unwrap();
    let before = std::fs::read(d.join("out/fit.json")).unwrap();
    let out = nlos()
        .current_dir(d)
        .args(["--quiet", "fit", "out/fit.json", "-o", "out"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("refusing to replace an input"), "{err}");
    assert_eq!(std::fs::read(d.join("out/fit.json")).unwrap(), before);
}

/// A height field of 8 × 8 cells over the scanned square [−0.25, 0.25]² (the cells `nlos
/// fit --resolution 8,8` lays over a 0.5 m grid scan), each split along the diagonal from
/// its (i, j) node to its (i+1, j+1) node as the fit's are: a tilt, a bump and 2 × 2-cell
/// blocks of albedo 0.9 and 0.35. The fit's model class contains it exactly (less
/// visibility, which a field that does not fold over never needs).
fn in_class_surface() -> (String, Vec<f64>) {
    let (n, lo, h) = (8usize, -0.25, 0.0625);
    let z = |x: f64, y: f64| {
        0.45 + 0.12 * x - 0.05 * y
            + 0.03 * (-((x - 0.05).powi(2) + (y + 0.04).powi(2)) / 0.01).exp()
    };
    let mut obj = String::new();
    for i in 0..=n {
        for j in 0..=n {
            let (x, y) = (lo + i as f64 * h, lo + j as f64 * h);
            obj.push_str(&format!("v {x:.9} {y:.9} {:.9}\n", z(x, y)));
        }
    }
    let node = |i: usize, j: usize| i * (n + 1) + j + 1;
    let mut albedo = Vec::new();
    for i in 0..n {
        for j in 0..n {
            let (a, b, c, d) = (
                node(i, j),
                node(i + 1, j),
                node(i + 1, j + 1),
                node(i, j + 1),
            );
            obj.push_str(&format!("f {a} {b} {c}\nf {a} {c} {d}\n"));
            let rho = if (i / 2 + j / 2) % 2 == 0 { 0.9 } else { 0.35 };
            albedo.extend([rho, rho]);
        }
    }
    (obj, albedo)
}

#[test]
fn a_surface_in_the_fits_class_is_explained_to_its_poisson_noise() {
    // #16's goal: χ²/dof within 5·√(2/dof) of 1 whenever the model class contains the
    // truth. The capture is rendered by `nlos render` (visibility on) from the mesh, with
    // Γ(s) of Eq. S14 from the geometry, jitter, background and Poisson counts; the fit
    // starts from LCT and models Γ(s) of S14 from the capture's sensor origin (its
    // default). Before Γ(s) was in the fit's model this case stopped at χ²/dof 1.21.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (obj, albedo) = in_class_surface();
    std::fs::write(d.join("truth.obj"), obj).unwrap();
    let mut scene: serde_json::Value = serde_json::from_str(&scene(GRID)).unwrap();
    scene["hidden"] = serde_json::json!([{
        "mesh": "truth.obj",
        "material": {"type": "lambertian", "albedo": 1.0},
        "face_albedo": albedo,
    }]);
    scene["gamma"]["photons_per_pulse"] = serde_json::json!(1.5e8);
    std::fs::write(d.join("scene.json"), scene.to_string()).unwrap();
    run(&["--quiet", "render", "scene.json", "-o", "cap.h5"], d);
    run(FIT_CI, d);
    let rep = read_json(&d.join("fit/fit.json"));
    let chi2 = rep["chi2_per_dof"].as_f64().unwrap();
    let ratio = rep["deviance_ratio"].as_f64().unwrap();
    let before = rep["start_deviance_ratio"].as_f64().unwrap();
    let dof = rep["dof"].as_f64().unwrap();
    let band = 5.0 * (2.0 / dof).sqrt();
    eprintln!(
        "in class: deviance ratio {before:.3} -> {ratio:.4}, chi2/dof {chi2:.4} (dof {dof:.0}, band ±{band:.4})"
    );
    assert!(
        before > 1.0 + band,
        "the start is already explained: {before}"
    );
    assert!((chi2 - 1.0).abs() <= band, "chi2/dof {chi2} (band {band})");
    assert!(
        (ratio - 1.0).abs() <= band,
        "deviance ratio {ratio} (band {band})"
    );
}
