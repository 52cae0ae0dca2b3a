//! The scene's render settings that select an integrator's variant (`render.method`):
//! parsed into the job, rejected by name when invalid, and rendering what they say.
#![allow(clippy::unwrap_used)]

use nlos_render::{render, render_with, RenderOptions, Sampling};
use nlos_testkit::scene::*;
use serde_json::json;

fn mc(sampling: Option<&str>) -> serde_json::Value {
    let mut v = base();
    let mut m = json!({"type": "monte_carlo", "samples_per_point": 64});
    if let Some(s) = sampling {
        m["sampling"] = json!(s);
    }
    set(&mut v, "/render", json!({"method": m, "threads": 2}));
    // A window around the patch's 1.0–1.2 m paths.
    set(
        &mut v,
        "/time",
        json!({"bins": 256, "bin_width": {"ps": 8}, "start": {"m": 0.95}}),
    );
    v
}

#[test]
fn monte_carlo_sampling_is_a_scene_setting() {
    assert_eq!(
        parse(&mc(None)).unwrap().settings.sampling,
        Sampling::Independent
    );
    assert_eq!(
        parse(&mc(Some("independent"))).unwrap().settings.sampling,
        Sampling::Independent
    );
    let job = parse(&mc(Some("stratified"))).unwrap();
    assert_eq!(job.settings.sampling, Sampling::Stratified);
    // The scene's setting renders exactly what the library option does, and differs
    // from independent sampling (the same seed).
    let from_scene = render(&job, &|_, _| {}).unwrap();
    let mut independent = job.clone();
    independent.settings.sampling = Sampling::Independent;
    let by_option = render_with(
        &independent,
        &RenderOptions {
            sampling: Sampling::Stratified,
            ..Default::default()
        },
        &|_, _| {},
    )
    .unwrap();
    assert!(from_scene.transient.total() > 0.0);
    assert!(from_scene.transient.data == by_option.transient.data);
    let plain = render(&independent, &|_, _| {}).unwrap();
    assert!(from_scene.transient.data != plain.transient.data);
}

#[test]
fn bad_sampling_values_name_the_field() {
    assert_has(
        &err(&mc(Some("sobol"))),
        &["render.method.sampling", "independent", "stratified"],
    );
    let mut v = base();
    set(
        &mut v,
        "/render",
        json!({"method": {"type": "deterministic", "sampling": "stratified"}}),
    );
    assert_has(
        &err(&v),
        &["render.method.sampling: does not apply to the deterministic method"],
    );
}

#[test]
fn hierarchical_method_parses_with_defaults_and_names_bad_fields() {
    let mut v = base();
    set(
        &mut v,
        "/render",
        json!({"method": {"type": "hierarchical", "cluster_solid_angle_sr": 8e-3}}),
    );
    let job = parse(&v).unwrap();
    assert_eq!(
        job.settings.method,
        nlos_render::Method::Hierarchical {
            cluster_solid_angle_sr: 8e-3,
            cluster_footprint_bins: nlos_render::scene::DEFAULT_CLUSTER_FOOTPRINT_BINS,
            max_solid_angle_sr: nlos_render::scene::DEFAULT_MAX_SOLID_ANGLE_SR,
            max_footprint_bins: nlos_render::scene::DEFAULT_HIERARCHICAL_MAX_FOOTPRINT_BINS,
        }
    );
    for (field, x, want) in [
        (
            "cluster_solid_angle_sr",
            json!(0),
            "render.method.cluster_solid_angle_sr: expected a positive number",
        ),
        (
            "cluster_footprint_bins",
            json!(-1),
            "render.method.cluster_footprint_bins: expected a positive number",
        ),
        (
            "samples_per_point",
            json!(4),
            "render.method.samples_per_point: does not apply to the hierarchical method",
        ),
    ] {
        let mut v = base();
        let mut m = json!({"type": "hierarchical"});
        m[field] = x;
        set(&mut v, "/render", json!({ "method": m }));
        assert_has(&err(&v), &[want]);
    }
    let mut v = base();
    set(
        &mut v,
        "/render",
        json!({"method": {"type": "deterministic", "cluster_solid_angle_sr": 1e-3}}),
    );
    assert_has(
        &err(&v),
        &["render.method.cluster_solid_angle_sr: does not apply to the deterministic method"],
    );
}
