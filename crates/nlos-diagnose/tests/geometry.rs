//! The geometry components against the renderer itself: the cells add up to the
//! nominal render, the wall-pose model matches a re-render of the tilted wall, and the
//! Phong lobe mix matches a render of the mixed material (Eq. S13 is linear in kd, ks).

mod common;

use common::{fine, nominal};
use nlos_core::numerics::poisson_deviance_term;
use nlos_core::{ScanPoints, M_PER_PS};
use nlos_diagnose::effects::shift;
use nlos_diagnose::{predict, Effect, GeometryBasis};
use nlos_render::Material;

fn expected(job: &nlos_render::RenderJob) -> Vec<f64> {
    let mut j = job.clone();
    j.sensor.bias = 0.0;
    let out = nlos_render::render(&j, &|_, _| {}).expect("render");
    out.expected.data.iter().map(|&v| v as f64).collect()
}

/// Poisson deviance between two expectations at the tests' photon level: how far the
/// model is from the truth in units a measurement sees (≈ 1 per bin is noise level).
fn deviance_at_scale(truth: &[f64], model: &[f64], scale: f64) -> f64 {
    truth
        .iter()
        .zip(model)
        .map(|(&t, &m)| poisson_deviance_term(t * scale, (m * scale).max(1e-9)))
        .sum()
}

#[test]
fn cells_add_up_to_the_nominal_render() {
    cells_add_up(nominal());
}

/// A fine mesh (the test scene's rectangles bisected to 2 cm edges) is grouped into
/// cells of about the cell size — not one render per triangle — and the grouped cells
/// still add up to the render and follow a tilted, offset wall like the coarse ones.
#[test]
fn fine_mesh_is_grouped_into_cells_that_add_up_and_follow_the_wall() {
    let fine = fine();
    let g = fine.problem.geometry.as_ref().expect("basis");
    let hidden = fine
        .job
        .geometry
        .role
        .iter()
        .filter(|&&r| r == nlos_render::Role::Hidden)
        .count();
    let coarse = nominal()
        .problem
        .geometry
        .as_ref()
        .expect("basis")
        .cells
        .len();
    eprintln!(
        "fine mesh: {hidden} hidden triangles in {} cells (coarse mesh: {coarse})",
        g.cells.len()
    );
    assert!(hidden > 200, "{hidden} hidden triangles");
    // 0.2 × 0.2 m and 0.3 × 0.15 m at 10 cm: at most 3 × 3 + 4 × 3 cubes.
    assert!(g.cells.len() <= 21, "{} cells", g.cells.len());
    let area: f64 = g.cells.iter().map(|c| c.area_m2).sum();
    assert!(
        (area - (0.2 * 0.2 + 0.3 * 0.15)).abs() < 1e-6,
        "area {area}"
    );
    cells_add_up(fine);
    pose_case(fine, [4.0, -3.0, 2.0]);
}

fn cells_add_up(nom: &common::Nominal) {
    let g = nom.problem.geometry.as_ref().expect("basis");
    let mut sum = vec![0.0; g.diffuse.len()];
    for c in &g.cells {
        sum.iter_mut().zip(&c.mu).for_each(|(s, v)| *s += v);
    }
    let l1: f64 = sum.iter().zip(&g.diffuse).map(|(a, b)| (a - b).abs()).sum();
    let tot: f64 = g.diffuse.iter().sum();
    let dev = deviance_at_scale(&g.diffuse, &sum, nom.scale);
    eprintln!(
        "{} cells: relative L1 {:.2e}, deviance at test scale {dev:.1} over {} bins",
        g.cells.len(),
        l1 / tot,
        sum.len()
    );
    assert!(l1 / tot < 0.01, "cells sum differs by {}", l1 / tot);
    assert!(dev < 0.02 * sum.len() as f64, "deviance {dev}");
}

#[test]
fn wall_pose_model_matches_a_rerender_of_the_tilted_wall() {
    for pose in [
        [0.0, 0.0, 2.0],
        [4.0, 0.0, 0.0],
        [0.0, -3.0, 0.0],
        [4.0, -3.0, 2.0],
    ] {
        pose_case(nominal(), pose);
    }
}

fn pose_case(nom: &common::Nominal, pose: [f64; 3]) {
    let g = nom.problem.geometry.as_ref().expect("basis");
    let (n2, q) = g.posed_wall(pose);
    // The true wall: the nominal one turned and moved; the galvo rays through the
    // nominal points land on it.
    let mut job = nom.job.clone();
    let u2 = (job.wall.u_axis - n2 * n2.dot(job.wall.u_axis)).normalize();
    job.wall.centre = q + (job.wall.centre - g.centre) - n2 * n2.dot(job.wall.centre - g.centre);
    job.wall.normal = n2;
    job.wall.u_axis = u2;
    // The nominal wall's triangles would shadow the points that moved behind them; the
    // renderer adds the true wall's own.
    let g0 = job.geometry.clone();
    job.geometry = nlos_render::Geometry {
        materials: g0.materials.clone(),
        ..Default::default()
    };
    for i in (0..g0.triangles.len()).filter(|&i| g0.role[i] == nlos_render::Role::Hidden) {
        job.geometry.triangles.push(g0.triangles[i]);
        job.geometry.material.push(g0.material[i]);
        job.geometry.role.push(nlos_render::Role::Hidden);
    }
    let landed: Vec<_> = job
        .setup
        .sensors
        .points
        .iter()
        .map(|&p| GeometryBasis::land(job.setup.sensor_origin, p, q, n2))
        .collect();
    let sp = ScanPoints::new(
        landed.clone(),
        vec![n2; landed.len()],
        job.setup.sensors.grid,
    )
    .expect("points");
    job.setup.sensors = sp.clone();
    job.setup.lasers = sp;
    let mut truth = expected(&job);
    // The time axis excludes the device legs the system believes in; the true legs
    // differ by 2 (|o − p'| − |o − p|) (confocal).
    let bins = g.bins;
    let o = job.setup.sensor_origin;
    for (k, row) in truth.chunks_exact_mut(bins).enumerate() {
        let p = nom.job.setup.sensors.points[k];
        let legs = 2.0 * ((o - landed[k]).length() - (o - p).length());
        let moved = shift(row, legs / (g.bin_ps * M_PER_PS));
        row.copy_from_slice(&moved);
    }
    let p = &nom.problem;
    let model = predict(
        p,
        &[Effect::Scale, Effect::WallPose],
        &[1.0, pose[0], pose[1], pose[2]],
    );
    let nominal_dev = deviance_at_scale(&truth, &p.base, nom.scale);
    let model_dev = deviance_at_scale(&truth, &model, nom.scale);
    eprintln!(
        "pose {pose:?}: deviance of the nominal {nominal_dev:.1}, of the model {model_dev:.1} ({} bins)",
        truth.len()
    );
    // Invisible at the tests' photon level: far below one unit of deviance per bin.
    assert!(
        model_dev < 0.01 * nominal_dev && model_dev < 0.02 * truth.len() as f64,
        "{model_dev} vs {nominal_dev}"
    );
}

#[test]
fn phong_mix_is_the_linear_combination_of_the_rendered_lobes() {
    let nom = nominal();
    let p = &nom.problem;
    for (w, e) in [(0.3, 16.0), (0.25, 11.3)] {
        let mut job = nom.job.clone();
        for m in job.geometry.materials.iter_mut() {
            if let Material::Lambertian { albedo } = *m {
                *m = Material::Phong {
                    kd: (1.0 - w) * albedo,
                    ks: w * albedo,
                    exponent: e,
                };
            }
        }
        let truth = expected(&job);
        let model = predict(p, &[Effect::Scale, Effect::NonLambertian], &[1.0, w, e]);
        let nominal_dev = deviance_at_scale(&truth, &p.base, nom.scale);
        let model_dev = deviance_at_scale(&truth, &model, nom.scale);
        eprintln!(
            "lobe w {w}, n {e}: deviance of the nominal {nominal_dev:.1}, of the model {model_dev:.1}"
        );
        assert!(
            model_dev < 0.01 * nominal_dev && model_dev < 0.02 * truth.len() as f64,
            "{model_dev} vs {nominal_dev}"
        );
    }
}
