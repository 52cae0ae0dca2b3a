//! Every bad input is an error that names the file and the field, never a panic.
#![allow(clippy::unwrap_used)]

use std::fs;

use nlos_render::scene::{load_scene, parse_scene, SceneError};
use nlos_testkit::scene::*;
use serde_json::json;

#[test]
fn base_scene_is_valid() {
    let job = parse(&base()).unwrap();
    assert_eq!(job.setup.sensors.len(), 16);
}

#[test]
fn malformed_json_reports_line_and_column() {
    let text = "{\n  \"wall\": {\"center\": [0, 0, 0],\n    \"normal\": [0, 0, 1]\n    \"size_m\": [2, 2]}\n}";
    let e = parse_scene(text, std::path::Path::new(".")).unwrap_err();
    match &e {
        SceneError::Syntax { line, column, .. } => {
            assert_eq!(*line, 4);
            assert!(*column > 0);
        }
        other => panic!("expected a syntax error, got {other:?}"),
    }
    assert_has(&e.to_string(), &["<inline>:4:", "malformed JSON"]);
}

#[test]
fn scene_file_name_is_in_every_message() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("x.json");
    let mut v = base();
    set(
        &mut v,
        "/hidden/0/material",
        json!({"type": "lambertian", "albedo": 1.5}),
    );
    fs::write(&p, v.to_string()).unwrap();
    let e = load_scene(&p).unwrap_err().to_string();
    assert_has(
        &e,
        &["x.json: hidden[0].material.albedo: expected a number in [0, 1]"],
    );

    let e = load_scene(&dir.path().join("missing.json"))
        .unwrap_err()
        .to_string();
    assert_has(&e, &["missing.json", "cannot read the scene file"]);
}

#[test]
fn unknown_field_names_its_path() {
    let mut v = base();
    set(
        &mut v,
        "/hidden/0/material",
        json!({"type": "lambertian", "albdo": 0.5}),
    );
    assert_has(&err(&v), &["hidden[0].material", "unknown field `albdo`"]);

    let mut v = base();
    set(&mut v, "/capture/scan/spacing", json!(3));
    assert_has(&err(&v), &["capture.scan", "unknown field `spacing`"]);

    let mut v = base();
    set(&mut v, "/rendr", json!({}));
    assert_has(&err(&v), &["unknown field `rendr`"]);

    let mut v = base();
    set(&mut v, "/render", json!({"terms": {"visiblity": false}}));
    assert_has(&err(&v), &["render.terms", "unknown field `visiblity`"]);

    let mut v = base();
    set(&mut v, "/time/bin_width", json!({"fs": 4}));
    assert_has(&err(&v), &["time.bin_width.fs: unknown field `fs`"]);
}

#[test]
fn field_of_another_kind_is_rejected() {
    let mut v = base();
    set(
        &mut v,
        "/hidden/0/material",
        json!({"type": "lambertian", "albedo": 0.5, "ks": 0.2}),
    );
    assert_has(
        &err(&v),
        &["hidden[0].material.ks: does not apply to a lambertian material"],
    );

    let mut v = base();
    set(
        &mut v,
        "/hidden/0/material",
        json!({"type": "corner_cube", "albedo": 0.5, "exponent": 20}),
    );
    assert_has(
        &err(&v),
        &["hidden[0].material.exponent: does not apply to a corner_cube material (it takes: type, albedo, beam_radius_m)"],
    );
    let mut v = base();
    set(
        &mut v,
        "/hidden/0/material",
        json!({"type": "corner_cube", "albedo": 0.5}),
    );
    assert_has(
        &err(&v),
        &["hidden[0].material.beam_radius_m: is required by a corner_cube material"],
    );
    let mut v = base();
    set(
        &mut v,
        "/hidden/0/material",
        json!({"type": "corner_cube", "beam_radius_m": 0}),
    );
    assert_has(&err(&v), &["hidden[0].material.beam_radius_m"]);

    let mut v = base();
    set(&mut v, "/capture/scan/seed", json!(3));
    assert_has(
        &err(&v),
        &["capture.scan.seed: does not apply to a grid pattern"],
    );

    let mut v = base();
    set(&mut v, "/hidden/0/shape/radius_m", json!(3));
    assert_has(
        &err(&v),
        &["hidden[0].shape.radius_m: does not apply to a rectangle"],
    );

    let mut v = base();
    set(
        &mut v,
        "/capture/sensors",
        json!({"type": "grid", "n": [2, 2]}),
    );
    assert_has(
        &err(&v),
        &["capture.sensors: does not apply to a confocal capture"],
    );

    let mut v = base();
    set(
        &mut v,
        "/render",
        json!({"method": {"type": "deterministic", "samples_per_point": 5}}),
    );
    assert_has(
        &err(&v),
        &["render.method.samples_per_point: does not apply to the deterministic method"],
    );
}

#[test]
fn wrong_type_names_its_path() {
    let mut v = base();
    set(&mut v, "/time/bins", json!("many"));
    assert_has(&err(&v), &["time.bins: invalid type: string \"many\""]);

    let mut v = base();
    set(&mut v, "/wall/normal", json!([0, 1]));
    assert_has(&err(&v), &["wall.normal", "invalid length 2"]);

    let mut v = base();
    set(&mut v, "/hidden/0/scale", json!("big"));
    assert_has(
        &err(&v),
        &["hidden[0].scale", "a number or an array [sx, sy, sz]"],
    );

    let mut v = base();
    remove(&mut v, "/wall/size_m");
    assert_has(&err(&v), &["wall: missing field `size_m`"]);

    let mut v = base();
    set(&mut v, "/capture/mode", json!("confocl"));
    assert_has(&err(&v), &["capture.mode", "unknown variant `confocl`"]);
}

#[test]
fn non_finite_numbers_are_rejected() {
    // JSON has no NaN or infinity: the literal is malformed, an overflow is out of range.
    let text = base()
        .to_string()
        .replace("\"size_m\":[2,2]", "\"size_m\":[NaN,2]");
    assert!(text.contains("NaN"));
    let e = parse_scene(&text, std::path::Path::new(".")).unwrap_err();
    assert!(matches!(e, SceneError::Syntax { .. }), "{e}");

    let text = base()
        .to_string()
        .replace("\"size_m\":[2,2]", "\"size_m\":[1e999,2]");
    let e = parse_scene(&text, std::path::Path::new("."))
        .unwrap_err()
        .to_string();
    assert_has(&e, &["out of range"]);
}

#[test]
fn out_of_range_values_name_the_field() {
    let cases = [
        (
            "/wall/albedo",
            json!(-0.1),
            "wall.albedo: expected a number in [0, 1]",
        ),
        (
            "/wall/size_m",
            json!([0, 2]),
            "wall.size_m[0]: expected a positive number",
        ),
        ("/time/bins", json!(0), "time.bins: must be at least 1"),
        (
            "/time/bin_width",
            json!({"ps": -4}),
            "time.bin_width.ps: expected a positive number",
        ),
        (
            "/sensor",
            json!({"bias": -1}),
            "sensor.bias: expected a number >= 0",
        ),
        (
            "/sensor",
            json!({"jitter": {"sigma_ps": 0}}),
            "sensor.jitter.sigma_ps: expected a positive number",
        ),
        (
            "/hidden/0/scale",
            json!([1, 0, 1]),
            "hidden[0].scale[1]: expected a positive number",
        ),
        (
            "/hidden/0/shape/size_m",
            json!([0.1, -1]),
            "hidden[0].shape.size_m[1]: expected a positive number",
        ),
        (
            "/hidden/0/shape/subdivisions",
            json!(5000),
            "hidden[0].shape.subdivisions: expected an integer in [1, 1024]",
        ),
        (
            "/hidden/0/material",
            json!({"type": "phong", "kd": 0.5, "ks": 2, "exponent": 10}),
            "hidden[0].material.ks: expected a number in [0, 1]",
        ),
        (
            "/hidden/0/material",
            json!({"type": "phong", "kd": 0.5}),
            "hidden[0].material.ks: is required by a phong material",
        ),
        (
            "/render",
            json!({"method": {"type": "monte_carlo", "samples_per_point": 0}}),
            "render.method.samples_per_point",
        ),
        (
            "/gamma",
            json!({"photons_per_pulse": 1e8}),
            "gamma.detector_area_m2: is required",
        ),
        (
            "/gamma",
            json!({"map": [1, 2]}),
            "gamma.map: has 2 values but the capture has 16 sensor points",
        ),
        (
            "/gamma",
            json!({"map": [1], "photons_per_pulse": 1}),
            "gamma: give exactly one of",
        ),
    ];
    for (ptr, x, want) in cases {
        let mut v = base();
        set(&mut v, ptr, x);
        assert_has(&err(&v), &[want]);
    }
}

#[test]
fn zero_and_non_unit_normals_are_rejected() {
    let mut v = base();
    set(&mut v, "/wall/normal", json!([0, 0, 0]));
    assert_has(&err(&v), &["wall.normal: is a zero vector"]);

    let mut v = base();
    set(&mut v, "/wall/normal", json!([0, 0, 2]));
    assert_has(&err(&v), &["wall.normal: has length 2"]);

    let mut v = base();
    set(&mut v, "/wall/u_axis", json!([0, 0, 1]));
    assert_has(
        &err(&v),
        &["wall.u_axis: must be perpendicular to wall.normal"],
    );

    // Lengths within 1e-3 of 1 are accepted and renormalised.
    let mut v = base();
    set(&mut v, "/wall/normal", json!([0, 0.6, 0.8001]));
    set(&mut v, "/wall/u_axis", json!([1, 0, 0]));
    set(
        &mut v,
        "/capture/scan",
        json!({"type": "grid", "n": [2, 2], "size_m": [0.5, 0.5]}),
    );
    let job = parse(&v).unwrap();
    assert!((job.wall.normal.length() - 1.0).abs() < 1e-12);

    let mut v = base();
    set(
        &mut v,
        "/hidden/0/rotation",
        json!({"axis": [0, 0, 0], "angle_deg": 10}),
    );
    assert_has(&err(&v), &["hidden[0].rotation.axis: is a zero vector"]);
}

#[test]
fn empty_scan_patterns_are_rejected() {
    let cases = [
        (
            json!({"type": "grid", "n": [0, 4]}),
            "capture.scan.n: the scan pattern is empty",
        ),
        (
            json!({"type": "list", "points": []}),
            "capture.scan.points: the scan pattern is empty",
        ),
        (
            json!({"type": "random", "count": 0}),
            "capture.scan.count: the scan pattern is empty",
        ),
        (
            json!({"type": "circles", "rings": 0, "points_per_ring": 8, "radius_m": 0.2}),
            "the scan pattern is empty",
        ),
        (
            json!({"type": "grid"}),
            "capture.scan.n: is required by a grid pattern",
        ),
    ];
    for (pat, want) in cases {
        let mut v = base();
        set(&mut v, "/capture/scan", pat);
        assert_has(&err(&v), &[want]);
    }
    let dir = tempfile::tempdir().unwrap();
    fs::write(dir.path().join("none.csv"), "x,y,z\n# nothing\n").unwrap();
    let mut v = base();
    set(
        &mut v,
        "/capture/scan",
        json!({"type": "file", "path": "none.csv"}),
    );
    assert_has(
        &err_in(&v, dir.path()),
        &["capture.scan.path: the scan pattern is empty"],
    );
}

#[test]
fn points_off_the_wall_are_rejected() {
    let mut v = base();
    set(
        &mut v,
        "/capture/scan",
        json!({"type": "list", "points": [[0, 0, 0], [0.1, 0, 0.05]]}),
    );
    assert_has(
        &err(&v),
        &["capture.scan.points[1]: scan point 1", "off the wall plane"],
    );

    let mut v = base();
    set(
        &mut v,
        "/capture/scan",
        json!({"type": "list", "points": [[1.5, 0, 0]]}),
    );
    assert_has(
        &err(&v),
        &["capture.scan.points[0]", "outside the 2 m × 2 m wall patch"],
    );

    let mut v = base();
    set(
        &mut v,
        "/capture/scan",
        json!({"type": "grid", "n": [4, 4], "size_m": [3, 1]}),
    );
    assert_has(
        &err(&v),
        &[
            "capture.scan: scan point 0",
            "outside the 2 m × 2 m wall patch",
        ],
    );

    let mut v = base();
    set(
        &mut v,
        "/capture/scan",
        json!({"type": "spiral", "count": 100, "radius_m": 0.5, "center_uv": [0.8, 0]}),
    );
    assert_has(&err(&v), &["capture.scan: scan point", "outside"]);

    let mut v = base();
    set(&mut v, "/capture/mode", json!("single_laser"));
    remove(&mut v, "/capture/scan");
    set(&mut v, "/capture/laser_point", json!([0, 0, 1]));
    set(
        &mut v,
        "/capture/sensors",
        json!({"type": "grid", "n": [2, 2]}),
    );
    assert_has(
        &err(&v),
        &["capture.laser_point: point", "off the wall plane"],
    );

    let dir = tempfile::tempdir().unwrap();
    fs::write(dir.path().join("p.csv"), "0,0,0\n0.2,0,0.3\n").unwrap();
    let mut v = base();
    set(
        &mut v,
        "/capture/scan",
        json!({"type": "file", "path": "p.csv"}),
    );
    assert_has(
        &err_in(&v, dir.path()),
        &["capture.scan.path: scan point 1", "off the wall plane"],
    );
}

#[test]
fn bad_point_and_gamma_files_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    fs::write(dir.path().join("nan.csv"), "x,y,z\n0,0,0\n0.1,nan,0\n").unwrap();
    fs::write(dir.path().join("ragged.csv"), "0,0,0\n0.1,0\n").unwrap();
    fs::write(dir.path().join("text.csv"), "0,0,0\n0.1,zero,0\n").unwrap();
    fs::write(dir.path().join("bad.json"), "[[0, 0, 0], [0.1, 0]").unwrap();
    fs::write(dir.path().join("g.csv"), "1\n2\ninf\n").unwrap();
    let cases = [
        (
            "nan.csv",
            vec![
                "capture.scan.path",
                "nan.csv",
                "line 3: value 2 is not finite",
            ],
        ),
        (
            "ragged.csv",
            vec!["ragged.csv", "line 2: expected 3 numbers"],
        ),
        ("text.csv", vec!["text.csv", "line 2: not a number"]),
        ("bad.json", vec!["bad.json", "expected a JSON array"]),
        (
            "absent.csv",
            vec!["capture.scan.path", "absent.csv", "cannot read"],
        ),
    ];
    for (f, want) in cases {
        let mut v = base();
        set(&mut v, "/capture/scan", json!({"type": "file", "path": f}));
        assert_has(&err_in(&v, dir.path()), &want);
    }
    let mut v = base();
    set(&mut v, "/gamma", json!({"map_file": "g.csv"}));
    assert_has(
        &err_in(&v, dir.path()),
        &["gamma.map_file", "g.csv", "line 3: value 1 is not finite"],
    );
}

#[test]
fn mesh_problems_name_the_mesh_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    fs::write(d.join("nan.obj"), "v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n").unwrap();
    fs::write(
        d.join("degen.obj"),
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\nf 1 2 4\n",
    )
    .unwrap();
    fs::write(d.join("index.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n").unwrap();
    fs::write(d.join("empty.obj"), "# nothing\n").unwrap();
    fs::write(d.join("junk.glb"), "glTF not really").unwrap();
    fs::write(d.join("m.stl"), "solid").unwrap();
    let cases: [(&str, &[&str]); 6] = [
        (
            "missing.obj",
            &["hidden[0].mesh", "missing.obj", "cannot read the mesh file"],
        ),
        (
            "nan.obj",
            &["hidden[0].mesh", "nan.obj", "vertex 2 is not finite"],
        ),
        (
            "degen.obj",
            &[
                "degen.obj",
                "2 degenerate",
                "the first is triangle 1",
                "drop_degenerate",
            ],
        ),
        ("index.obj", &["index.obj"]),
        ("empty.obj", &["empty.obj", "no faces"]),
        ("junk.glb", &["junk.glb", "malformed glTF"]),
    ];
    for (f, want) in cases {
        let mut v = base();
        set(&mut v, "/hidden/0", json!({"mesh": f}));
        assert_has(&err_in(&v, d), want);
    }
    let mut v = base();
    set(&mut v, "/hidden/0", json!({"mesh": "m.stl"}));
    assert_has(&err_in(&v, d), &["m.stl", "unsupported mesh format"]);

    // Opting in drops them.
    let mut v = base();
    set(
        &mut v,
        "/hidden/0",
        json!({"mesh": "degen.obj", "drop_degenerate": true}),
    );
    let job = parse_in(&v, d).unwrap();
    assert_eq!(job.geometry.triangles.len(), 1 + 2);

    // A procedural shape scaled to nothing is degenerate too.
    let mut v = base();
    set(&mut v, "/hidden/0/scale", json!([1, 1e-12, 1]));
    assert_has(&err(&v), &["hidden[0].shape", "2 degenerate"]);

    let mut v = base();
    set(
        &mut v,
        "/hidden/0",
        json!({"shape": {"type": "disk", "radius_m": 0.1}, "mesh": "x.obj"}),
    );
    assert_has(&err(&v), &["hidden[0].shape: give either mesh or shape"]);

    let mut v = base();
    set(
        &mut v,
        "/hidden/0",
        json!({"material": {"type": "lambertian"}}),
    );
    assert_has(&err(&v), &["hidden[0]: needs a mesh"]);

    let mut v = base();
    set(
        &mut v,
        "/hidden/0/fit",
        json!({"size_m": 1, "center": [0, 0, 1]}),
    );
    assert_has(
        &err(&v),
        &["hidden[0].translation: give either translation or fit.center"],
    );
}

#[test]
fn captures_larger_than_memory_are_rejected() {
    let mut v = base();
    set(&mut v, "/time/bins", json!(1_000_000_000_000u64));
    let e = parse(&v).unwrap_err();
    assert!(matches!(e, SceneError::TooLarge { .. }), "{e}");
    assert_has(&e.to_string(), &["capture:", "over the limit"]);

    // 4096 lasers x 4096 sensors x 65536 bins: 4.4 TB.
    let mut v = base();
    set(&mut v, "/time/bins", json!(65536));
    set(&mut v, "/capture/mode", json!("exhaustive"));
    remove(&mut v, "/capture/scan");
    set(
        &mut v,
        "/capture/lasers",
        json!({"type": "grid", "n": [64, 64]}),
    );
    set(
        &mut v,
        "/capture/sensors",
        json!({"type": "grid", "n": [64, 64]}),
    );
    let e = parse(&v).unwrap_err();
    assert!(matches!(e, SceneError::TooLarge { .. }), "{e}");

    // A pattern whose point count alone overflows or exceeds memory fails before allocating.
    let mut v = base();
    set(
        &mut v,
        "/capture/scan",
        json!({"type": "grid", "n": [1usize << 40, 1usize << 40]}),
    );
    assert!(matches!(
        parse(&v).unwrap_err(),
        SceneError::TooLarge { .. }
    ));
    let mut v = base();
    set(
        &mut v,
        "/capture/scan",
        json!({"type": "random", "count": 1u64 << 50}),
    );
    assert!(matches!(
        parse(&v).unwrap_err(),
        SceneError::TooLarge { .. }
    ));
}

#[test]
fn capture_modes_need_their_fields() {
    let mut v = base();
    remove(&mut v, "/capture/scan");
    assert_has(
        &err(&v),
        &["capture.scan: is required by a confocal capture"],
    );

    let mut v = base();
    set(&mut v, "/capture/mode", json!("exhaustive"));
    assert_has(
        &err(&v),
        &["capture.lasers: is required by a exhaustive capture"],
    );

    let mut v = base();
    set(&mut v, "/capture/mode", json!("single_laser"));
    remove(&mut v, "/capture/scan");
    set(
        &mut v,
        "/capture/sensors",
        json!({"type": "grid", "n": [2, 2]}),
    );
    assert_has(
        &err(&v),
        &["capture.laser_point: is required by a single_laser capture"],
    );
}

#[test]
fn no_panic_on_arbitrary_truncations() {
    // Every prefix of a valid scene is an error, never a panic.
    let text = fs::read_to_string(scenes_dir().join("nonconfocal.json")).unwrap();
    for cut in (0..text.len()).step_by(7) {
        if !text.is_char_boundary(cut) {
            continue;
        }
        let r = parse_scene(&text[..cut], &scenes_dir());
        assert!(r.is_err(), "prefix of {cut} bytes parsed");
    }
}

#[test]
fn full_messages_read_well() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("x.json");
    let show = |v: &serde_json::Value| {
        fs::write(&p, serde_json::to_string_pretty(v).unwrap()).unwrap();
        let e = load_scene(&p).unwrap_err().to_string();
        e.replace(&dir.path().display().to_string(), "scenes")
    };
    let mut v = base();
    let h = v["hidden"][0].clone();
    v["hidden"].as_array_mut().unwrap().push(h);
    set(
        &mut v,
        "/hidden/1/material",
        json!({"type": "lambertian", "albedo": 1.2}),
    );
    assert_eq!(
        show(&v),
        "scenes/x.json: hidden[1].material.albedo: expected a number in [0, 1], got 1.2"
    );
    set(
        &mut v,
        "/hidden/1/material",
        json!({"type": "lambertian", "albdo": 1}),
    );
    let m = show(&v);
    assert!(
        m.starts_with(
            "scenes/x.json: hidden[1].material.albdo: unknown field `albdo`, expected one of"
        ),
        "{m}"
    );
    set(
        &mut v,
        "/hidden/1/material",
        json!({"type": "lambertian", "albedo": "high"}),
    );
    let m = show(&v);
    assert!(
        m.starts_with(
            "scenes/x.json: hidden[1].material.albedo: invalid type: string \"high\", expected f64"
        ),
        "{m}"
    );
    set(&mut v, "/hidden/1/material", json!({"type": "lambertian"}));
    set(&mut v, "/hidden/1/mesh", json!("meshes/none.obj"));
    remove(&mut v, "/hidden/1/shape");
    let m = show(&v);
    assert!(
        m.starts_with(
            "scenes/x.json: hidden[1].mesh: scenes/meshes/none.obj: cannot read the mesh file:"
        ),
        "{m}"
    );
    eprintln!("{m}");
}

#[test]
fn corrupted_mesh_files_are_errors_not_panics() {
    // Truncated and bit-flipped GLB / glTF / OBJ files, loaded through the scene loader
    // (which turns any library panic into SceneError::Internal) and directly.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let meshes = scenes_dir().join("meshes");
    let glb = fs::read(meshes.join("spot.glb")).unwrap();
    let gltf = fs::read(meshes.join("quad.gltf")).unwrap();
    let obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\nf -1 -2 -3\n".to_vec();
    let mut variants: Vec<(&str, Vec<u8>)> = Vec::new();
    for cut in [0, 4, 12, 20, 100, 1000, glb.len() / 2, glb.len() - 1] {
        variants.push(("glb", glb[..cut].to_vec()));
    }
    for k in 0..64 {
        let mut g = glb.clone();
        let i = (k * 7919 + 13) % 1200; // inside the header and the JSON chunk
        g[i] ^= 0x5a;
        variants.push(("glb", g));
        let mut t = gltf.clone();
        let j = (k * 104_729 + 7) % t.len();
        t[j] = b"0123456789-e.,[]{}\"x"[k % 20];
        variants.push(("gltf", t));
        let mut o = obj.clone();
        let m = (k * 31 + 3) % o.len();
        o[m] = b"0123456789-/ vf\n#"[k % 17];
        variants.push(("obj", o));
    }
    let mut internal = 0;
    for (i, (ext, bytes)) in variants.iter().enumerate() {
        let f = d.join(format!("m{i}.{ext}"));
        fs::write(&f, bytes).unwrap();
        let _ = nlos_render::scene::load_mesh(&f);
        let mut v = base();
        set(
            &mut v,
            "/hidden/0",
            json!({"mesh": format!("m{i}.{ext}"), "drop_degenerate": true}),
        );
        if let Err(SceneError::Internal { msg, .. }) = parse_in(&v, d) {
            eprintln!("m{i}.{ext}: library panic caught: {msg}");
            internal += 1;
        }
    }
    assert_eq!(
        internal, 0,
        "a mesh library panicked (caught) on a corrupted file"
    );
}

#[test]
fn durations_take_exactly_one_unit() {
    let mut v = base();
    set(&mut v, "/time/bin_width", json!({"ps": 4, "m": 0.001}));
    assert_has(&err(&v), &["time.bin_width: give exactly one of ps, ns, m"]);
    let mut v = base();
    set(&mut v, "/time/start", json!({}));
    assert_has(&err(&v), &["time.start: give exactly one of ps, ns, m"]);
    let mut v = base();
    set(&mut v, "/time/start", json!({"ps": "0"}));
    assert_has(&err(&v), &["time.start.ps: invalid type: string"]);
    let mut v = base();
    set(&mut v, "/time/path_timing", json!("include"));
    assert_has(&err(&v), &["time.path_timing: unknown variant `include`"]);
}
