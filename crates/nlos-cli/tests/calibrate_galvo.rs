//! `nlos calibrate --voltages --galvo FILE [--galvo-model auto]` and `--beam-directions`
//! (#19 item 3): direct returns through a y-first galvo with a mirror separation and
//! offsets, traced mirror by mirror (`nlos_testkit::galvo`), written as a lab's generic
//! files; the CLI picks the galvo model by BIC and prints every model's residual, the
//! chosen model read back as a galvo file gives the same wall, per-spot beams bypass the
//! model, and bad galvo or beam files fail clearly with nothing written.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use nlos_calib::synth::{direct_return_capture_from_paths, Binning, SynthOptions};
use nlos_calib::Plane;
use nlos_core::{DVec3, JitterModel, PathTiming, TimeAxis};
use nlos_io::generic::{write_npy, Matrix};
use nlos_testkit::galvo::{voltage_grid, First, MirrorGalvo};
use std::path::Path;
use std::process::{Command, Output};

const D: &str = "0.5,-0.2,0";
const SEPARATION_M: f64 = 0.015;

fn wall() -> Plane {
    let (t, a) = (20f64.to_radians(), 30f64.to_radians());
    let n = DVec3::new(t.sin() * a.cos(), t.sin() * a.sin(), -t.cos());
    Plane {
        normal: n,
        offset: -n.dot(DVec3::new(0.0, 0.0, 1.2)),
    }
}

fn galvo() -> MirrorGalvo {
    MirrorGalvo::onsite(First::Y, SEPARATION_M, [6.0e-3, -8.0e-3])
}

/// hist.npy (N × T, 4 ps bins from 7300 ps), volts.csv, galvo.json (β and ε only) and
/// beams.csv (the traced beams: origin, direction, internal path) for a 12 × 12
/// voltage grid over ±5 V.
fn lab_files(dir: &Path) {
    let (g, p) = (galvo(), wall());
    let d = DVec3::new(0.5, -0.2, 0.0);
    let volts = voltage_grid(12, 5.0);
    let paths: Vec<f64> = volts
        .iter()
        .map(|&v| {
            g.direct_path(v, DVec3::ZERO, d, p.normal, p.offset)
                .unwrap()
        })
        .collect();
    let dirs: Vec<DVec3> = volts.iter().map(|&v| g.trace(v, DVec3::ZERO).dir).collect();
    let so = SynthOptions {
        photons_per_point: 5000.0,
        bias_per_bin: 0.01,
        jitter: JitterModel::gaussian(50.0),
        outlier_fraction: 0.0,
        missed_fraction: 0.0,
        time_zero_m: 0.0,
        time: TimeAxis::from_ps(1024, 4.0, 7300.0, PathTiming::IncludeDeviceLegs),
        seed: 5,
    };
    let cap = direct_return_capture_from_paths(&paths, DVec3::ZERO, d, &dirs, &so, Binning::Linear)
        .unwrap();
    let (n, t) = (cap.n_transients(), cap.time.bins);
    let data: Vec<f64> = (0..n)
        .flat_map(|k| {
            cap.transient(k)
                .iter()
                .map(|&x| x as f64)
                .collect::<Vec<_>>()
        })
        .collect();
    write_npy(
        dir.join("hist.npy"),
        &Matrix {
            source: String::new(),
            rows: n,
            cols: t,
            data,
        },
    )
    .unwrap();
    let mut csv = String::from("vx,vy\n");
    for v in &volts {
        csv.push_str(&format!("{:.17e},{:.17e}\n", v[0], v[1]));
    }
    std::fs::write(dir.join("volts.csv"), csv).unwrap();
    std::fs::write(
        dir.join("galvo.json"),
        format!(
            "{{\"beta\": [[{:e}, {:e}], [{:e}, {:e}]], \"epsilon\": [{:e}, {:e}]}}",
            g.beta[0][0], g.beta[0][1], g.beta[1][0], g.beta[1][1], g.epsilon[0], g.epsilon[1]
        ),
    )
    .unwrap();
    let mut csv = String::from("ox,oy,oz,wx,wy,wz,s_m\n");
    for &v in &volts {
        let b = g.trace(v, DVec3::ZERO);
        let (o, w) = (b.origin, b.dir);
        csv.push_str(&format!(
            "{:.17e},{:.17e},{:.17e},{:.17e},{:.17e},{:.17e},{:.17e}\n",
            o.x, o.y, o.z, w.x, w.y, w.z, b.internal_path_m
        ));
    }
    std::fs::write(dir.join("beams.csv"), csv).unwrap();
}

fn run(dir: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_nlos"))
        .current_dir(dir)
        .args([
            "calibrate",
            "hist.npy",
            "--bin-width-ps",
            "4",
            "--t-start-ps",
            "7300",
            "--detector-origin",
            D,
        ])
        .args(extra)
        .output()
        .unwrap()
}

fn ok(out: &Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{err}");
    err
}

fn read(dir: &Path, name: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join(name)).unwrap()).unwrap()
}

fn vec3(v: &serde_json::Value) -> DVec3 {
    let a: Vec<f64> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    DVec3::new(a[0], a[1], a[2])
}

/// (normal error in degrees, offset error in metres).
fn wall_error(cal: &serde_json::Value) -> (f64, f64) {
    let p = wall();
    let n = vec3(&cal["wall"]["normal"]);
    (
        n.dot(p.normal).clamp(-1.0, 1.0).acos().to_degrees(),
        (cal["wall"]["offset"].as_f64().unwrap() - p.offset).abs(),
    )
}

#[test]
fn galvo_model_auto_chooses_y_first_and_its_file_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    lab_files(d);
    let base = ["--voltages", "volts.csv", "--galvo", "galvo.json"];

    // auto: every candidate fitted, the table printed, y first chosen.
    let err = ok(&run(
        d,
        &[&base[..], &["--galvo-model", "auto", "-o", "auto.json"]].concat(),
    ));
    println!("{err}");
    assert!(err.contains("chosen by BIC"), "{err}");
    let star: Vec<&str> = err.lines().filter(|l| l.starts_with('*')).collect();
    assert_eq!(star.len(), 1, "{err}");
    assert!(star[0].contains("y_first"), "{err}");
    let cal = read(d, "auto.json");
    let rep = &cal["quality"]["galvo"];
    let models = rep["models"].as_array().unwrap();
    assert_eq!(models.len(), 8);
    let chosen: Vec<_> = models.iter().filter(|m| m["selected"] == true).collect();
    assert_eq!(chosen.len(), 1);
    let m = chosen[0];
    assert_eq!(m["order"], "y_first");
    let x_first = models.iter().find(|m| m["name"] == "x_first").unwrap();
    let rms = |m: &serde_json::Value| m["path_rms_mm"].as_f64().unwrap();
    println!(
        "x_first {:.3} mm RMS, chosen {} {:.3} mm",
        rms(x_first),
        m["name"],
        rms(m)
    );
    assert!(rms(x_first) > 1.0 && rms(x_first) > 5.0 * rms(m));
    assert!(m["chi2_per_dof"].as_f64().unwrap() < 1.5);
    if let Some(s) = m["separation_sigma_m"].as_f64() {
        let e = m["separation_m"].as_f64().unwrap();
        assert!((e - SEPARATION_M).abs() < 3.0 * s, "{e} ± {s}");
    }
    let (dn, dw) = wall_error(&cal);
    println!("auto: wall {dn:.4}°, {:.3} mm", 1e3 * dw);
    assert!(dn < 0.1 && dw < 0.5e-3, "{dn}° {dw} m");

    // The chosen model, written back as a galvo file, gives the same wall.
    std::fs::write(d.join("fitted.json"), rep["model"].to_string()).unwrap();
    let err = ok(&run(
        d,
        &[
            "--voltages",
            "volts.csv",
            "--galvo",
            "fitted.json",
            "-o",
            "given.json",
        ],
    ));
    assert!(err.contains("given"), "{err}");
    let again = read(d, "given.json");
    let n0 = vec3(&cal["wall"]["normal"]);
    let n1 = vec3(&again["wall"]["normal"]);
    let w0 = cal["wall"]["offset"].as_f64().unwrap();
    let w1 = again["wall"]["offset"].as_f64().unwrap();
    assert!(
        (n0 - n1).length() < 1e-9 && (w0 - w1).abs() < 1e-9,
        "{n0} {w0} vs {n1} {w1}"
    );
    assert_eq!(again["quality"]["galvo"]["model"], rep["model"]);
    // Given, the galvo parameters' uncertainty is not in the pose σ.
    assert!(
        again["wall"]["normal_sigma_deg"].as_f64().unwrap()
            <= cal["wall"]["normal_sigma_deg"].as_f64().unwrap()
    );

    // The built-in model (the default) leaves the separation in the residual.
    ok(&run(d, &[&base[..], &["-o", "builtin.json"]].concat()));
    let builtin = read(d, "builtin.json");
    let chi = |c: &serde_json::Value| c["wall"]["chi2_per_dof"].as_f64().unwrap();
    println!(
        "χ²/dof built-in {:.2}, auto {:.2}",
        chi(&builtin),
        chi(&cal)
    );
    assert!(chi(&builtin) > 3.0 * chi(&cal));
}

#[test]
fn beam_directions_bypass_the_galvo_model() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    lab_files(d);
    ok(&run(
        d,
        &["--beam-directions", "beams.csv", "-o", "beams.json"],
    ));
    let cal = read(d, "beams.json");
    let (dn, dw) = wall_error(&cal);
    println!(
        "beam directions: wall {dn:.4}°, {:.3} mm, χ²/dof {:.2}",
        1e3 * dw,
        cal["wall"]["chi2_per_dof"]
    );
    assert!(dn < 0.02 && dw < 0.2e-3, "{dn}° {dw} m");
    assert!(cal["quality"]["galvo"].is_null());
}

#[test]
fn bad_galvo_and_beam_files_fail_clearly_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    lab_files(d);
    let good = std::fs::read_to_string(d.join("galvo.json")).unwrap();
    let body = good.trim().trim_end_matches('}').to_string();
    let cases = [
        (format!("{body}, \"sepration_m\": 0.01}}"), "`sepration_m`"),
        (
            format!("{body}, \"order\": \"x-first\"}}"),
            "`order`: expected \"x_first\"",
        ),
        (
            format!("{body}, \"separation_m\": -0.01}}"),
            "`separation_m`",
        ),
        (
            format!("{body}, \"offset_rad\": [0.1, 0.2, 0.3]}}"),
            "`offset_rad`",
        ),
        ("{\"beta\": [[1, 0], [0, 1]]}".to_string(), "`epsilon`"),
        ("{\"beta\": ".to_string(), "invalid JSON"),
    ];
    for (i, (text, needle)) in cases.iter().enumerate() {
        let name = format!("bad{i}.json");
        std::fs::write(d.join(&name), text).unwrap();
        for mode in ["given", "auto"] {
            let out = run(
                d,
                &[
                    "--voltages",
                    "volts.csv",
                    "--galvo",
                    &name,
                    "--galvo-model",
                    mode,
                    "-o",
                    "x.json",
                ],
            );
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(1), "{text}: {err}");
            assert!(err.contains(&name) && err.contains(needle), "{text}: {err}");
            assert!(!d.join("x.json").exists());
        }
    }
    // --galvo-model needs --galvo; --beam-directions excludes --voltages.
    let out = run(
        d,
        &[
            "--galvo-model",
            "auto",
            "--spots",
            "beams.csv",
            "-o",
            "x.json",
        ],
    );
    assert!(!out.status.success());
    let out = run(
        d,
        &[
            "--beam-directions",
            "beams.csv",
            "--voltages",
            "volts.csv",
            "--galvo",
            "galvo.json",
            "-o",
            "x.json",
        ],
    );
    assert!(!out.status.success());
    // Beams: a non-unit direction names the spot; a short file names the counts.
    let text = std::fs::read_to_string(d.join("beams.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    std::fs::write(d.join("short.csv"), lines[..10].join("\n")).unwrap();
    lines[4] = "0,0,0,0,0,2,0".into();
    std::fs::write(d.join("nonunit.csv"), lines.join("\n")).unwrap();
    for (file, needle) in [("nonunit.csv", "spot 3"), ("short.csv", "9 spots")] {
        let out = run(d, &["--beam-directions", file, "-o", "x.json"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{file}: {err}");
        assert!(err.contains(file) && err.contains(needle), "{file}: {err}");
        assert!(!d.join("x.json").exists());
    }
}
