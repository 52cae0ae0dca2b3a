//! The dataset default and the pilot (#20 item 6).
//!
//! `nlos dataset` renders a base scene that names no `render.method` with the
//! hierarchical integrator at its defaults and states its error: within 2 % per scan
//! point (RMS) of the exact deterministic integral on the shipped meshes. Checked here on the
//! first scenes of `scenes/dataset/example.json` (its base with the method removed, the
//! 16 × 16 grid thinned to 4 × 4 over the same aperture): every mesh of `scenes/meshes/`
//! placed, sized, rotated and coloured as the dataset draws it, Lambertian and Phong.
//! The pilot's errors are the errors of the full renders at its points.

#![allow(clippy::unwrap_used)] // test set-up: a failure is the test's failure

use nlos_render::dataset::{self, DatasetSpec};
use nlos_render::pilot::{self, default_hierarchical};
use nlos_render::scene::parse_scene;
use nlos_render::{render, Method, RenderJob};
use std::path::{Path, PathBuf};
use std::time::Instant;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Scene `i` of the example dataset, its scan thinned to `grid` × `grid`, no method.
fn dataset_scene(i: usize, grid: usize) -> (RenderJob, Vec<String>) {
    let dir = repo().join("scenes/dataset");
    let spec: DatasetSpec =
        serde_json::from_str(&std::fs::read_to_string(dir.join("example.json")).unwrap()).unwrap();
    let mut meshes: Vec<PathBuf> = std::fs::read_dir(dir.join(&spec.meshes))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            matches!(
                p.extension().and_then(|e| e.to_str()),
                Some("obj" | "gltf" | "glb")
            )
        })
        .map(|p| std::fs::canonicalize(p).unwrap())
        .collect();
    meshes.sort();
    let mut base: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join(&spec.base)).unwrap()).unwrap();
    base["render"].as_object_mut().unwrap().remove("method");
    base["render"]["threads"] = 2.into();
    base["capture"]["scan"]["n"] = serde_json::json!([grid, grid]);
    let objects = dataset::draw(&spec, &meshes, i);
    let names = objects
        .iter()
        .map(|o| {
            format!(
                "{} ({})",
                Path::new(o["mesh"].as_str().unwrap())
                    .file_name()
                    .unwrap()
                    .to_string_lossy(),
                o["material"]["type"].as_str().unwrap_or("?")
            )
        })
        .collect();
    base["hidden"] = objects.into();
    let job = parse_scene(&base.to_string(), &dir).expect("dataset scene");
    assert!(
        matches!(job.settings.method, Method::Deterministic { .. }),
        "a scene without a method is deterministic"
    );
    (job, names)
}

fn rows(c: &nlos_core::Capture) -> Vec<Vec<f64>> {
    (0..c.n_transients())
        .map(|k| c.transient(k).iter().map(|&v| f64::from(v)).collect())
        .collect()
}

#[test]
fn the_dataset_default_is_within_its_stated_error_and_the_pilot_measures_it() {
    let mut seen = std::collections::BTreeSet::new();
    let mut failed = Vec::new();
    for i in 0..4 {
        let (job, names) = dataset_scene(i, 4);
        let t = Instant::now();
        let exact = render(&job, &|_, _| {}).expect("deterministic");
        let t_exact = t.elapsed().as_secs_f64();
        let mut hj = job.clone();
        hj.settings.method = default_hierarchical();
        let t = Instant::now();
        let fast = render(&hj, &|_, _| {}).expect("hierarchical");
        let t_fast = t.elapsed().as_secs_f64();
        if i == 0 {
            pilot_matches(&job, &exact, &fast);
        }
        let (rms, worst) = pilot::per_point_errors(&rows(&fast.transient), &rows(&exact.transient));
        let l2 = pilot::rel_l2_rebinned(&rows(&fast.transient), &rows(&exact.transient), 8);
        eprintln!(
            "scene {i} {names:?}: per-point RMS {:.3} %, worst {:.3} %, rel. L2 {l2:.4}; \
             {t_exact:.1} s deterministic, {t_fast:.2} s hierarchical",
            100.0 * rms,
            100.0 * worst
        );
        assert!(exact.stats.energy_binned > 0.0, "scene {i} is seen");
        if !(rms < 0.02 && worst < 0.03) {
            failed.push(format!("scene {i}: per-point RMS {rms}, worst {worst}"));
        }
        for n in names {
            seen.insert(n.split(' ').next().unwrap().to_string());
        }
    }
    // The four scenes cover the shipped meshes (the draw is seeded: a change of the spec
    // or the meshes that loses one shows here).
    eprintln!("meshes seen: {seen:?}");
    assert!(failed.is_empty(), "{failed:?}");
    assert!(seen.len() >= 3, "{seen:?}");
}

/// The pilot's errors are those of the full renders `exact` (the job's method) and `fast`
/// (the hierarchical default) at the pilot's points.
fn pilot_matches(
    job: &RenderJob,
    exact: &nlos_render::RenderOutput,
    fast: &nlos_render::RenderOutput,
) {
    let report = pilot::pilot(job, &Default::default(), 4).expect("pilot");
    assert_eq!(report.n_transients, 16);
    assert_eq!(report.points, vec![2, 4, 8, 14]);
    let at = |c: &nlos_core::Capture| -> Vec<Vec<f64>> {
        let r = rows(c);
        report.points.iter().map(|&k| r[k].clone()).collect()
    };
    let (rms, worst) = pilot::per_point_errors(&at(&fast.transient), &at(&exact.transient));
    let l2 = pilot::rel_l2_rebinned(&at(&fast.transient), &at(&exact.transient), 8);
    // The renders' transients are f32; the pilot's f64.
    assert!(
        (rms - report.hierarchical_rms).abs() < 1e-5,
        "{rms} vs {report:?}"
    );
    assert!((worst - report.hierarchical_worst).abs() < 1e-5);
    assert!((l2 - report.hierarchical_rel_l2).abs() < 1e-5);
    assert!(report.seconds_per_point > 0.0 && report.hierarchical_seconds_per_point > 0.0);
    // Same numbers (not seconds) whatever the job's thread count.
    let mut one = job.clone();
    one.settings.threads = 1;
    let again = pilot::pilot(&one, &Default::default(), 4).expect("pilot");
    assert_eq!(again.hierarchical_rms, report.hierarchical_rms);
    assert_eq!(again.hierarchical_rel_l2, report.hierarchical_rel_l2);
}
