//! The supplement's bunny scene (scenes/bunny.json geometry: the Stanford bunny, 69 451
//! triangles, largest extent 0.6 m, centred 0.5 m in front of a 2 m wall), a confocal
//! grid over the wall and 2048 bins of 4 ps: the set-up of the render benches and of the
//! accuracy studies (crates/nlos-render/benches, crates/nlos-render/examples).

use crate::render::{load, mesh_file};
use crate::study::{cpu_seconds, env_or};
use glam::{DVec3, Vec3};
use nlos_core::{CaptureMode, PathTiming, ScanPoints, SensorModel, TimeAxis};
use nlos_render::{
    render, CaptureSetup, Gamma, Geometry, Material, Method, RenderJob, RenderOutput,
    RenderSettings, Role, Sampling, Terms, Wall,
};

/// The bunny's triangles as in scenes/bunny.json, read from `$NLOS_MESHES` (or
/// `../shared/meshes`) by the scene loader's own reader; `None` after printing
/// `SKIPPED:` when the mesh is absent.
pub fn triangles() -> Option<Vec<[Vec3; 3]>> {
    mesh_file("stanford-bunny.obj").map(|p| load(&p, 0.6, DVec3::new(0.0, 0.0, 0.5)))
}

/// The relay wall: 2 m square at z = 0 facing +z, albedo 0.8.
pub fn wall() -> Wall {
    Wall {
        centre: DVec3::ZERO,
        normal: DVec3::Z,
        u_axis: DVec3::X,
        size: [2.0, 2.0],
        albedo: 0.8,
    }
}

/// The bunny (Lambertian, albedo 1) behind a confocal `grid` × `grid` scan over
/// `aperture_m` × `aperture_m` of the wall, 2048 bins of 4 ps, seed 0, all threads.
pub fn job(tris: &[[Vec3; 3]], method: Method, grid: usize, aperture_m: f64) -> RenderJob {
    let mut g = Geometry::default();
    g.push_mesh(
        tris.iter().copied(),
        Material::Lambertian { albedo: 1.0 },
        Role::Hidden,
    );
    let pts = ScanPoints::grid_on_plane(
        DVec3::ZERO,
        DVec3::Z,
        DVec3::X,
        [aperture_m, aperture_m],
        [grid, grid],
    );
    RenderJob {
        geometry: g,
        wall: wall(),
        setup: CaptureSetup {
            mode: CaptureMode::Confocal,
            laser_origin: DVec3::new(1.5, 0.0, 0.5),
            sensor_origin: DVec3::new(1.5, 0.0, 0.5),
            lasers: pts.clone(),
            sensors: pts,
            time: TimeAxis::from_ps(2048, 4.0, 0.0, PathTiming::ExcludeDeviceLegs),
        },
        gamma: Gamma::FromGeometry {
            photons_per_pulse: 1e14,
            detector_area_m2: 5e-4,
            spot_area_m2: 1e-5,
        },
        sensor: SensorModel::default(),
        settings: RenderSettings {
            method,
            seed: 0,
            threads: 0,
            terms: Terms::default(),
            direct: false,
            sampling: Sampling::Independent,
        },
    }
}

/// The deterministic method of the studies' reference renders: 1e-3 sr, 8 bins.
pub fn reference_method() -> Method {
    Method::Deterministic {
        max_solid_angle_sr: 1e-3,
        max_footprint_bins: 8.0,
    }
}

/// The accuracy studies' job: the bunny at `grid` × `grid` over `NLOS_APERTURE` (default
/// 0.8 m; a smaller aperture keeps the spacing of a 64 × 64 grid on fewer points) with
/// [`reference_method`]; `NLOS_NO_VISIBILITY=1` sets v = 1 everywhere (separates the
/// geometric errors of a method from its visibility errors). `None` without the mesh.
pub fn study_job(grid: usize) -> Option<RenderJob> {
    let mut job = job(
        &triangles()?,
        reference_method(),
        grid,
        env_or("NLOS_APERTURE", 0.8f64),
    );
    if std::env::var("NLOS_NO_VISIBILITY").is_ok_and(|v| v == "1") {
        job.settings.terms.visibility = false;
    }
    Some(job)
}

/// [`study_job`] and its render (depth-map visibility), the noise-free reference of the
/// equal-error studies; prints its wall and CPU seconds.
pub fn reference(grid: usize) -> Option<(RenderJob, RenderOutput)> {
    let job = study_job(grid)?;
    let cpu0 = cpu_seconds();
    let reference = render(&job, &|_, _| {}).expect("reference render");
    eprintln!(
        "reference: deterministic {grid}x{grid}, {:.2} s wall, {:.2} s CPU",
        reference.stats.seconds,
        cpu_seconds() - cpu0
    );
    Some((job, reference))
}

/// Shadow-ray segment `i` of the ray benches: from the centroid of triangle
/// `(i · 7919) mod n` to a point of a 64 × 64 grid over 0.8 m of the wall.
pub fn segment(tris: &[[Vec3; 3]], i: usize) -> (DVec3, DVec3) {
    let t = tris[(i * 7919) % tris.len()];
    let p = (t[0].as_dvec3() + t[1].as_dvec3() + t[2].as_dvec3()) / 3.0;
    let s = DVec3::new(
        ((i % 64) as f64 / 63.0 - 0.5) * 0.8,
        ((i / 64 % 64) as f64 / 63.0 - 0.5) * 0.8,
        0.0,
    );
    (p, s)
}
