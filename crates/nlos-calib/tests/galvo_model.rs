//! The galvo model (#19 item 3): mirror order, mirror separation and per-axis offsets,
//! given or fitted jointly with the wall and chosen by BIC (docs/calibration.md §3,
//! "Galvo model"). The data come from a galvo traced mirror by mirror
//! (`nlos_testkit::galvo`, plane reflections), not from the fitter's rotation formula;
//! the sensor is nlos-calib's synthesis (jitter, bias, seeded Poisson counts).

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use nlos_calib::galvo::{BeamRay, GalvoGeometry, GalvoSpec, MirrorOrder};
use nlos_calib::synth::{direct_return_capture_from_paths, Binning, SynthOptions};
use nlos_calib::{
    calibrate_beams, calibrate_galvo, CalibError, CalibrateOptions, Calibration, GalvoModel, Plane,
};
use nlos_core::{Capture, DVec3, JitterModel, PathTiming, TimeAxis};
use nlos_testkit::galvo::{voltage_grid, First, MirrorGalvo};

const O: DVec3 = DVec3::ZERO;
/// A detector apart from the laser galvo (a non-confocal set-up).
const D: DVec3 = DVec3::new(0.50, -0.20, 0.0);
const SEPARATION_M: f64 = 0.015;
const OFFSETS_RAD: [f64; 2] = [6.0e-3, -8.0e-3];

/// A wall 1.2 m away, tilted 20° towards azimuth 30°.
fn wall() -> Plane {
    let (t, a) = (20f64.to_radians(), 30f64.to_radians());
    let n = DVec3::new(t.sin() * a.cos(), t.sin() * a.sin(), -t.cos());
    Plane {
        normal: n,
        offset: -n.dot(DVec3::new(0.0, 0.0, 1.2)),
    }
}

fn truth_galvo() -> MirrorGalvo {
    MirrorGalvo::onsite(First::Y, SEPARATION_M, OFFSETS_RAD)
}

fn linear() -> GalvoModel {
    let g = truth_galvo();
    GalvoModel {
        beta: g.beta,
        epsilon: g.epsilon,
    }
}

fn synth(seed: u64) -> SynthOptions {
    SynthOptions {
        photons_per_point: 5000.0,
        bias_per_bin: 0.01,
        jitter: JitterModel::gaussian(50.0),
        outlier_fraction: 0.0,
        missed_fraction: 0.0,
        time_zero_m: 0.0,
        time: TimeAxis::from_ps(1024, 4.0, 7300.0, PathTiming::IncludeDeviceLegs),
        seed,
    }
}

/// Direct returns of a 16 × 16 voltage grid over ±5 V (θ within ±0.36 rad) through the
/// traced y-first galvo onto the tilted wall.
fn capture(seed: u64) -> (Capture, Vec<[f64; 2]>) {
    let g = truth_galvo();
    let p = wall();
    let volts = voltage_grid(16, 5.0);
    let paths: Vec<f64> = volts
        .iter()
        .map(|&v| g.direct_path(v, O, D, p.normal, p.offset).unwrap())
        .collect();
    let dirs: Vec<DVec3> = volts.iter().map(|&v| g.trace(v, O).dir).collect();
    let cap = direct_return_capture_from_paths(&paths, O, D, &dirs, &synth(seed), Binning::Linear)
        .unwrap();
    (cap, volts)
}

fn opts() -> CalibrateOptions {
    CalibrateOptions {
        jitter: Some(JitterModel::gaussian(50.0)),
        ..Default::default()
    }
}

/// (normal error in degrees, offset error in metres).
fn pose_error(cal: &Calibration) -> (f64, f64) {
    let p = wall();
    (
        cal.wall
            .normal
            .dot(p.normal)
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees(),
        (cal.wall.offset - p.offset).abs(),
    )
}

#[test]
fn the_mirror_trace_and_the_rotation_formula_give_the_same_beam() {
    for (first, order) in [
        (First::X, MirrorOrder::XFirst),
        (First::Y, MirrorOrder::YFirst),
    ] {
        let traced = MirrorGalvo::onsite(first, SEPARATION_M, OFFSETS_RAD);
        let geo = GalvoGeometry {
            order,
            separation_m: SEPARATION_M,
            offset_rad: OFFSETS_RAD,
        };
        let mut worst = 0.0f64;
        for v in voltage_grid(7, 4.5) {
            let t = traced.trace(v, O);
            let b = geo.beam(linear().angles(v), O);
            worst = worst
                .max((t.origin - b.origin).length())
                .max((t.dir - b.dir).length())
                .max((t.internal_path_m - b.internal_path_m).abs());
        }
        println!("{order:?}: largest difference trace vs formula {worst:.1e}");
        assert!(worst < 1e-12, "{order:?}: {worst:e}");
    }
    // The built-in ray (no separation, no offsets) is the y-first one.
    let b = GalvoGeometry::default().beam([0.2, -0.1], O);
    assert!((b.dir - nlos_calib::galvo_direction([0.2, -0.1])).length() < 1e-15);
}

#[test]
fn a_y_first_galvo_is_chosen_by_bic_and_its_parameters_recovered() {
    let (cap, volts) = capture(11);
    let spec = GalvoSpec::fit_all(linear());
    let cal = calibrate_galvo(&cap, &volts, &spec, O, D, &opts()).unwrap();
    let rep = cal.quality.galvo.as_ref().unwrap();
    println!(
        "{:<28} {:>10} {:>10} {:>10} {:>12}  separation (mm)      offsets (mrad)",
        "model", "RMS mm", "χ²/dof", "inliers", "BIC"
    );
    for m in &rep.models {
        println!(
            "{}{:<27} {:>10.3} {:>10.2} {:>10} {:>12.1}  {:>6.2} ± {:<8.2}  ({:+.3}, {:+.3}) ± {:?}",
            if m.selected { "*" } else { " " },
            m.name,
            m.path_rms_mm,
            m.chi2_per_dof,
            m.inliers,
            m.bic.unwrap_or(f64::NAN),
            1e3 * m.separation_m,
            1e3 * m.separation_sigma_m.unwrap_or(0.0),
            1e3 * m.offset_rad[0],
            1e3 * m.offset_rad[1],
            m.offset_sigma_rad.map(|s| [1e3 * s[0], 1e3 * s[1]]),
        );
    }
    assert_eq!(rep.models.len(), 8);
    assert_eq!(rep.selection, "bic");
    let chosen: Vec<_> = rep.models.iter().filter(|m| m.selected).collect();
    assert_eq!(chosen.len(), 1);
    let m = chosen[0];
    assert_eq!(m.order, MirrorOrder::YFirst, "chosen {}", m.name);
    assert_eq!(m.name, "y_first+separation+offsets");
    // The x-first models, however free, leave a large residual.
    let best_x = rep
        .models
        .iter()
        .filter(|m| m.order == MirrorOrder::XFirst)
        .map(|m| m.path_rms_mm)
        .fold(f64::INFINITY, f64::min);
    let x_only = rep.models.iter().find(|m| m.name == "x_first").unwrap();
    println!(
        "x_first alone: {:.3} mm RMS, χ²/dof {:.1}; best x-first {:.3} mm; chosen {:.3} mm, χ²/dof {:.2}",
        x_only.path_rms_mm, x_only.chi2_per_dof, best_x, m.path_rms_mm, m.chi2_per_dof
    );
    let best_x_chi2 = rep
        .models
        .iter()
        .filter(|m| m.order == MirrorOrder::XFirst)
        .map(|m| m.chi2_per_dof)
        .fold(f64::INFINITY, f64::min);
    assert!(x_only.path_rms_mm > 1.0, "{}", x_only.path_rms_mm);
    assert!(
        best_x > 5.0 * m.path_rms_mm,
        "{best_x} vs {}",
        m.path_rms_mm
    );
    assert!(best_x_chi2 > 30.0, "{best_x_chi2}");
    assert!(m.chi2_per_dof < 1.5, "{}", m.chi2_per_dof);
    // Parameters within 3σ of the truth.
    let ss = m.separation_sigma_m.unwrap();
    let os = m.offset_sigma_rad.unwrap();
    let zs = [
        (m.separation_m - SEPARATION_M) / ss,
        (m.offset_rad[0] - OFFSETS_RAD[0]) / os[0],
        (m.offset_rad[1] - OFFSETS_RAD[1]) / os[1],
    ];
    println!("z of separation, offset x, offset y: {zs:.2?}");
    assert!(zs.iter().all(|z| z.abs() < 3.0), "{zs:?}");
    // The separation and the first (y) mirror's offset are pinned by the distortion
    // they cause. The last (x) mirror's offset turns every beam about y, which the wall
    // pose mimics exactly when d = o; only the detector leg (0.54 m away here) tells
    // them apart, so its σ is the larger, and the pose σ carries it.
    assert!(ss < 2e-3 && os[1] < 2e-3, "{ss} {os:?}");
    assert!(os[0] > os[1], "{os:?}");
    // The wall: tight, and within its (galvo-marginalised) σ.
    let (dn, dw) = pose_error(&cal);
    println!(
        "wall: normal error {dn:.4}° (σ {:.4}°/axis), offset error {:.3} mm (σ {:.3} mm)",
        cal.wall.normal_sigma_deg,
        1e3 * dw,
        1e3 * cal.wall.offset_sigma_m
    );
    assert!(dn < 0.05 && dw < 0.5e-3, "{dn}° {dw} m");
    assert!(dn < 3.0 * std::f64::consts::SQRT_2 * cal.wall.normal_sigma_deg);
    assert!(dw < 3.0 * cal.wall.offset_sigma_m);
    // The chosen model is reported as a galvo file that reads back.
    let text = serde_json::to_string(&rep.model).unwrap();
    let back = GalvoSpec::from_json(&text, "calibration.json quality.galvo.model").unwrap();
    let geo = back.geometry().unwrap();
    assert_eq!(geo.order, MirrorOrder::YFirst);
    assert_eq!(geo.separation_m, m.separation_m);
}

#[test]
fn the_built_in_model_leaves_the_separation_and_offsets_in_the_residual() {
    let (cap, volts) = capture(11);
    let builtin = GalvoSpec::given(linear(), GalvoGeometry::default());
    let cal = calibrate_galvo(&cap, &volts, &builtin, O, D, &opts()).unwrap();
    let rep = cal.quality.galvo.as_ref().unwrap();
    assert_eq!(rep.selection, "given");
    assert_eq!(rep.models.len(), 1);
    let (dn, dw) = pose_error(&cal);
    println!(
        "built-in (y first, no separation, no offsets): {:.3} mm RMS, χ²/dof {:.1}; wall {dn:.4}°, {:.3} mm",
        rep.models[0].path_rms_mm,
        rep.models[0].chi2_per_dof,
        1e3 * dw
    );
    assert!(rep.models[0].chi2_per_dof > 5.0);
}

#[test]
fn a_given_galvo_file_round_trips_and_fits_the_wall() {
    let geo = GalvoGeometry {
        order: MirrorOrder::YFirst,
        separation_m: SEPARATION_M,
        offset_rad: OFFSETS_RAD,
    };
    let spec = GalvoSpec::given(linear(), geo);
    let text = spec.to_json().unwrap();
    let back = GalvoSpec::from_json(&text, "galvo.json").unwrap();
    assert_eq!(back, spec);
    assert_eq!(back.geometry(), Some(geo));
    // "fit" round-trips too, and an old file (β and ε only) is the built-in model.
    let free = GalvoSpec::fit_all(linear());
    assert_eq!(
        GalvoSpec::from_json(&free.to_json().unwrap(), "f.json").unwrap(),
        free
    );
    let old = GalvoSpec::from_json(
        r#"{"beta": [[-0.07, 0.0], [0.0, 0.07]], "epsilon": [0.0, 0.0]}"#,
        "old.json",
    )
    .unwrap();
    assert_eq!(old.geometry(), Some(GalvoGeometry::default()));

    let (cap, volts) = capture(11);
    let cal = calibrate_galvo(&cap, &volts, &back, O, D, &opts()).unwrap();
    let (dn, dw) = pose_error(&cal);
    let m = &cal.quality.galvo.as_ref().unwrap().models[0];
    println!(
        "given true model: {:.3} mm RMS, χ²/dof {:.2}; wall {dn:.4}° (σ {:.4}°), {:.3} mm (σ {:.3} mm)",
        m.path_rms_mm,
        m.chi2_per_dof,
        cal.wall.normal_sigma_deg,
        1e3 * dw,
        1e3 * cal.wall.offset_sigma_m
    );
    assert!(m.chi2_per_dof < 1.5);
    assert!(dn < 0.02 && dw < 0.2e-3, "{dn}° {dw} m");
}

#[test]
fn per_spot_beam_directions_bypass_the_galvo_model() {
    let (cap, volts) = capture(11);
    let g = truth_galvo();
    let beams: Vec<BeamRay> = volts
        .iter()
        .map(|&v| {
            let t = g.trace(v, O);
            BeamRay {
                origin: t.origin,
                dir: t.dir,
                internal_path_m: t.internal_path_m,
            }
        })
        .collect();
    let cal = calibrate_beams(&cap, &beams, O, D, &opts()).unwrap();
    let (dn, dw) = pose_error(&cal);
    println!(
        "beam directions: χ²/dof {:.2}; wall {dn:.4}°, {:.3} mm",
        cal.wall.chi2_per_dof,
        1e3 * dw
    );
    assert!(cal.wall.chi2_per_dof < 1.5);
    assert!(dn < 0.02 && dw < 0.2e-3, "{dn}° {dw} m");
    assert!(cal.quality.galvo.is_none());
    // A non-unit direction is refused, naming the spot.
    let mut bad = beams.clone();
    bad[3].dir *= 2.0;
    let err = calibrate_beams(&cap, &bad, O, D, &opts())
        .unwrap_err()
        .to_string();
    assert!(err.contains("spot 3") && err.contains("unit"), "{err}");
    let err = calibrate_beams(&cap, &beams[1..], O, D, &opts())
        .unwrap_err()
        .to_string();
    assert!(err.contains("255 beam directions for 256"), "{err}");
}

#[test]
fn bad_galvo_files_are_errors_that_name_the_field() {
    let ok = r#""beta": [[-0.07, 0.0], [0.0, 0.07]], "epsilon": [0.0, 0.0]"#;
    for (body, field, needle) in [
        ("not json".to_string(), "(file)", "invalid JSON"),
        ("[1, 2]".to_string(), "(file)", "a JSON object"),
        (
            format!("{{{ok}, \"sepration_m\": 0.01}}"),
            "sepration_m",
            "unknown field",
        ),
        (r#"{"epsilon": [0.0, 0.0]}"#.to_string(), "beta", "missing"),
        (
            r#"{"beta": [[1, 0], [0, 1]]}"#.to_string(),
            "epsilon",
            "missing",
        ),
        (
            r#"{"beta": [[1, 0, 0], [0, 1]], "epsilon": [0, 0]}"#.to_string(),
            "beta",
            "2 × 2",
        ),
        (
            r#"{"beta": [[0.07, 0.07], [0.07, 0.07]], "epsilon": [0, 0]}"#.to_string(),
            "beta",
            "invertible",
        ),
        (
            format!("{{{ok}, \"order\": \"z_first\"}}"),
            "order",
            "x_first",
        ),
        (
            format!("{{{ok}, \"separation_m\": -0.01}}"),
            "separation_m",
            "[0, 0.5]",
        ),
        (
            format!("{{{ok}, \"separation_m\": \"12mm\"}}"),
            "separation_m",
            "metres",
        ),
        (
            format!("{{{ok}, \"offset_rad\": [0.1]}}"),
            "offset_rad",
            "two angles",
        ),
        (
            format!("{{{ok}, \"offset_rad\": [0.1, 2.0]}}"),
            "offset_rad",
            "±0.5",
        ),
    ] {
        let err = GalvoSpec::from_json(&body, "lab/galvo.json").unwrap_err();
        let msg = err.to_string();
        println!("{msg}");
        assert!(
            matches!(&err, CalibError::GalvoFile { field: f, .. } if f == field),
            "{body}: {msg}"
        );
        assert!(
            msg.contains("lab/galvo.json") && msg.contains(needle),
            "{body}: {msg}"
        );
    }
}

/// The stated σ of the galvo parameters and of the (galvo-marginalised) pose match the
/// scatter over seeds: `NLOS_GALVO_SEEDS=N` seeds (default 6) of the y-first capture,
/// the order given and separation and offsets fitted.
#[test]
fn the_stated_sigmas_match_the_scatter_over_seeds() {
    let seeds: u64 = nlos_testkit::study::env_or("NLOS_GALVO_SEEDS", 6);
    let mut spec = GalvoSpec::fit_all(linear());
    spec.order = nlos_calib::Setting::Given(MirrorOrder::YFirst);
    let (mut zg, mut zn, mut zw) = (Vec::new(), Vec::new(), Vec::new());
    for seed in 20..20 + seeds {
        let (cap, volts) = capture(seed);
        let cal = calibrate_galvo(&cap, &volts, &spec, O, D, &opts()).unwrap();
        let rep = cal.quality.galvo.as_ref().unwrap();
        let m = rep
            .models
            .iter()
            .find(|m| m.name == "y_first+separation+offsets")
            .unwrap();
        assert!(m.selected, "seed {seed}: {:?}", rep.models);
        let s = m.offset_sigma_rad.unwrap();
        zg.extend([
            (m.separation_m - SEPARATION_M) / m.separation_sigma_m.unwrap(),
            (m.offset_rad[0] - OFFSETS_RAD[0]) / s[0],
            (m.offset_rad[1] - OFFSETS_RAD[1]) / s[1],
        ]);
        let (dn, dw) = pose_error(&cal);
        zn.push(dn / cal.wall.normal_sigma_deg);
        zw.push(dw / cal.wall.offset_sigma_m);
    }
    let rms = |v: &[f64]| (v.iter().map(|z| z * z).sum::<f64>() / v.len() as f64).sqrt();
    println!(
        "{seeds} seeds: RMS z of (separation, offsets) {:.3} over {}; normal error / σ per axis RMS {:.3} (√2 expected); offset error / σ RMS {:.3}",
        rms(&zg),
        zg.len(),
        rms(&zn),
        rms(&zw)
    );
    // A σ half the true scatter gives RMS z ≈ 2; the bounds are the 99.9 % points of
    // χ² for 18 (galvo) and 6 (offset) values at the default.
    assert!(rms(&zg) < 1.6, "{zg:?}");
    assert!(rms(&zn) < 1.6 * std::f64::consts::SQRT_2, "{zn:?}");
    assert!(rms(&zw) < 2.0, "{zw:?}");
}

/// Time zero fitted together with the wall and the galvo model (δ is a parameter of the
/// joint fit): the model is still chosen, δ and the pose land within their σ.
#[test]
fn time_zero_is_fitted_jointly_with_the_galvo_model() {
    let (cap, volts) = capture(11);
    let mut o = opts();
    o.wall.time_zero = nlos_calib::TimeZero::Estimate;
    let cal = calibrate_galvo(&cap, &volts, &GalvoSpec::fit_all(linear()), O, D, &o).unwrap();
    let rep = cal.quality.galvo.as_ref().unwrap();
    let m = rep.models.iter().find(|m| m.selected).unwrap();
    let (dn, dw) = pose_error(&cal);
    println!(
        "time zero fitted: chosen {}, δ {:.3} ± {:.3} mm (truth 0); wall {dn:.4}° (σ {:.4}°/axis), {:.3} mm (σ {:.3} mm)",
        m.name,
        1e3 * cal.time_zero_m,
        1e3 * cal.time_zero_sigma_m,
        cal.wall.normal_sigma_deg,
        1e3 * dw,
        1e3 * cal.wall.offset_sigma_m
    );
    assert_eq!(m.order, MirrorOrder::YFirst);
    assert!(m.free_parameters == 3, "{}", m.name);
    assert!(cal.time_zero_m.abs() < 3.0 * cal.time_zero_sigma_m);
    assert!(dn < 3.0 * std::f64::consts::SQRT_2 * cal.wall.normal_sigma_deg && dn < 0.1);
    assert!(dw < 3.0 * cal.wall.offset_sigma_m && dw < 2e-3);
}
