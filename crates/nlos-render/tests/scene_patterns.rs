//! Scan patterns: the right counts, on the wall, with the wall normal, reproducible.
#![allow(clippy::unwrap_used)]

use std::fs;

use glam::DVec3;
use nlos_core::ScanPoints;
use nlos_render::Wall;
use nlos_testkit::scene::*;
use serde_json::{json, Value};

/// A tilted wall: centre (1, 2, 3), normal in the y-z plane, u along x.
fn tilted() -> Value {
    let mut v = base();
    let (s, c) = (0.3f64.sin(), 0.3f64.cos());
    set(
        &mut v,
        "/wall",
        json!({"center": [1, 2, 3], "normal": [0, s, c], "u_axis": [1, 0, 0], "size_m": [1.6, 1.2], "albedo": 0.7}),
    );
    set(&mut v, "/hidden/0/translation", json!([1, 2, 3.5]));
    v
}

fn scan(v: &Value, pattern: Value) -> (Wall, ScanPoints) {
    let mut v = v.clone();
    set(&mut v, "/capture/scan", pattern);
    let job = parse(&v).unwrap_or_else(|e| panic!("{e}"));
    (job.wall, job.setup.sensors)
}

fn uv(w: &Wall, p: DVec3) -> (f64, f64, f64) {
    let d = p - w.centre;
    (d.dot(w.u_axis), d.dot(w.v_axis()), d.dot(w.normal))
}

fn assert_on_wall(w: &Wall, s: &ScanPoints) {
    for (p, n) in s.points.iter().zip(&s.normals) {
        let (a, b, off) = uv(w, *p);
        assert!(off.abs() < 1e-12, "off the plane by {off}");
        assert!(a.abs() <= w.size[0] / 2.0 + 1e-9 && b.abs() <= w.size[1] / 2.0 + 1e-9);
        assert!((*n - w.normal).length() < 1e-12);
    }
}

#[test]
fn grid_has_nx_ny_cell_centres_in_ix_major_order() {
    let v = tilted();
    let (w, s) = scan(
        &v,
        json!({"type": "grid", "n": [5, 3], "size_m": [1.0, 0.6], "center_uv": [0.1, -0.2]}),
    );
    assert_eq!(s.len(), 15);
    assert_eq!(s.grid, Some([5, 3]));
    assert_on_wall(&w, &s);
    for ix in 0..5 {
        for iy in 0..3 {
            let (a, b, _) = uv(&w, s.points[ix * 3 + iy]);
            assert!((a - (0.1 + (ix as f64 + 0.5) / 5.0 - 0.5)).abs() < 1e-12);
            assert!((b - (-0.2 + ((iy as f64 + 0.5) / 3.0 - 0.5) * 0.6)).abs() < 1e-12);
        }
    }
    // Default size: the whole wall.
    let (w, s) = scan(&v, json!({"type": "grid", "n": [2, 2]}));
    let (a, b, _) = uv(&w, s.points[0]);
    assert!((a + 0.4).abs() < 1e-12 && (b + 0.3).abs() < 1e-12);
}

#[test]
fn circles_are_rings_of_equal_radius_steps() {
    let v = tilted();
    let (w, s) = scan(
        &v,
        json!({"type": "circles", "rings": 3, "points_per_ring": 12, "radius_m": 0.45}),
    );
    assert_eq!(s.len(), 36);
    assert_eq!(s.grid, None);
    assert_on_wall(&w, &s);
    for (k, p) in s.points.iter().enumerate() {
        let (a, b, _) = uv(&w, *p);
        let r = (a * a + b * b).sqrt();
        let ring = k / 12 + 1;
        assert!((r - 0.15 * ring as f64).abs() < 1e-12, "point {k}: r = {r}");
    }
}

#[test]
fn random_is_seeded_uniform_in_its_rectangle() {
    let v = tilted();
    let pat =
        |seed: u64| json!({"type": "random", "count": 2000, "size_m": [0.8, 0.4], "seed": seed});
    let (w, s1) = scan(&v, pat(5));
    let (_, s2) = scan(&v, pat(5));
    let (_, s3) = scan(&v, pat(6));
    assert_eq!(s1.len(), 2000);
    assert_eq!(s1, s2, "same seed, same points");
    assert_ne!(s1.points, s3.points, "another seed, other points");
    assert_on_wall(&w, &s1);
    let mut mean = (0.0, 0.0);
    for p in &s1.points {
        let (a, b, _) = uv(&w, *p);
        assert!(a.abs() <= 0.4 && b.abs() <= 0.2);
        mean.0 += a / 2000.0;
        mean.1 += b / 2000.0;
    }
    // Uniform: mean within 4 standard errors of 0 (σ = 0.8/√12/√2000 ≈ 0.005).
    assert!(mean.0.abs() < 0.021 && mean.1.abs() < 0.011, "{mean:?}");

    // The stream is nlos_core::rng::stream(seed, SCAN_PATTERN, 0).
    use rand::RngExt;
    let mut r = nlos_core::rng::stream(5, nlos_core::rng::domain::SCAN_PATTERN, 0);
    let a = (r.random::<f64>() - 0.5) * 0.8;
    assert!((uv(&w, s1.points[0]).0 - a).abs() < 1e-12);
}

#[test]
fn spiral_fills_its_disk() {
    let v = tilted();
    let (w, s) = scan(&v, json!({"type": "spiral", "count": 300, "radius_m": 0.5}));
    assert_eq!(s.len(), 300);
    assert_on_wall(&w, &s);
    let r: Vec<f64> = s
        .points
        .iter()
        .map(|p| {
            let (a, b, _) = uv(&w, *p);
            (a * a + b * b).sqrt()
        })
        .collect();
    assert!(r.iter().all(|&x| x <= 0.5));
    // Equal-area: half the points inside r = R/√2.
    let inner = r.iter().filter(|&&x| x < 0.5 / 2f64.sqrt()).count();
    assert!((inner as i64 - 150).abs() <= 1, "{inner}");
}

#[test]
fn explicit_points_from_list_csv_and_json() {
    let v = tilted();
    let dir = tempfile::tempdir().unwrap();
    // On the tilted wall, (u, v) = (0.1, 0.2) is centre + 0.1 x + 0.2 (n × x).
    let (w, s) = scan(&v, json!({"type": "grid", "n": [1, 1]}));
    let p = w.centre + w.u_axis * 0.1 + w.v_axis() * 0.2;
    let q = w.centre - w.u_axis * 0.3;
    fs::write(
        dir.path().join("xyz.csv"),
        format!(
            "# two points\nx,y,z\n{},{},{}\n{} {} {}\n",
            p.x, p.y, p.z, q.x, q.y, q.z
        ),
    )
    .unwrap();
    fs::write(dir.path().join("uv.csv"), "u;v\n0.1;0.2\n-0.3;0\n").unwrap();
    fs::write(dir.path().join("uv.json"), "[[0.1, 0.2], [-0.3, 0]]").unwrap();
    fs::write(
        dir.path().join("xyz.json"),
        serde_json::to_string(&[p.to_array(), q.to_array()]).unwrap(),
    )
    .unwrap();
    let _ = s;
    for f in ["xyz.csv", "uv.csv", "uv.json", "xyz.json"] {
        let mut v2 = v.clone();
        set(&mut v2, "/capture/scan", json!({"type": "file", "path": f}));
        let job = parse_in(&v2, dir.path()).unwrap_or_else(|e| panic!("{f}: {e}"));
        let s = &job.setup.sensors;
        assert_eq!(s.len(), 2, "{f}");
        assert!(
            (s.points[0] - p).length() < 1e-9 && (s.points[1] - q).length() < 1e-9,
            "{f}"
        );
        assert_on_wall(&job.wall, s);
    }
    let mut v2 = v.clone();
    set(
        &mut v2,
        "/capture/scan",
        json!({"type": "list", "points": [p.to_array(), q.to_array()]}),
    );
    let job = parse(&v2).unwrap();
    assert_eq!(job.setup.sensors.len(), 2);
}

#[test]
fn capture_modes_pair_lasers_and_sensors() {
    let mut v = base();
    set(&mut v, "/capture/mode", json!("exhaustive"));
    remove(&mut v, "/capture/scan");
    set(
        &mut v,
        "/capture/lasers",
        json!({"type": "grid", "n": [2, 3]}),
    );
    set(
        &mut v,
        "/capture/sensors",
        json!({"type": "spiral", "count": 7, "radius_m": 0.3}),
    );
    let job = parse(&v).unwrap();
    assert_eq!((job.setup.lasers.len(), job.setup.sensors.len()), (6, 7));
    job.setup.empty_capture().unwrap();

    let mut v = base();
    set(&mut v, "/capture/mode", json!("single_laser"));
    remove(&mut v, "/capture/scan");
    set(&mut v, "/capture/laser_point", json!([0.2, -0.1, 0]));
    set(
        &mut v,
        "/capture/sensors",
        json!({"type": "circles", "rings": 2, "points_per_ring": 5, "radius_m": 0.3}),
    );
    let job = parse(&v).unwrap();
    assert_eq!(job.setup.lasers.points, vec![DVec3::new(0.2, -0.1, 0.0)]);
    assert_eq!(job.setup.sensors.len(), 10);
    assert_eq!(job.setup.empty_capture().unwrap().n_transients(), 10);

    // Γ as an inline map or a file, one value per sensor point.
    let dir = tempfile::tempdir().unwrap();
    fs::write(
        dir.path().join("g.json"),
        "[[1, 2, 3, 4, 5], [6, 7, 8, 9, 10]]",
    )
    .unwrap();
    let mut v2 = v.clone();
    set(&mut v2, "/gamma", json!({"map_file": "g.json"}));
    let job = parse_in(&v2, dir.path()).unwrap();
    assert_eq!(
        job.gamma,
        nlos_render::Gamma::Map((1..=10).map(f64::from).collect())
    );
}
