//! Criterion benches of the Eq. S13 integrators on the bunny scene (69k triangles,
//! scenes/bunny.json geometry) at a reduced 4 × 4 confocal grid, 2048 bins of 4 ps, and
//! of raw shadow-ray throughput. Throughput is reported per shadow ray (rays/s) or per
//! Monte Carlo path (paths/s). Fixed seeds. Run with
//! `cargo bench -p nlos-render --bench render` (needs ../shared/meshes/stanford-bunny.obj
//! or `NLOS_MESHES`; skips otherwise).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use glam::{DVec3, Vec3};
use nlos_core::{CaptureMode, PathTiming, ScanPoints, SensorModel, TimeAxis};
use nlos_render::bvh::Occluders;
use nlos_render::*;
use std::path::PathBuf;

fn bunny() -> Option<Vec<[Vec3; 3]>> {
    let dir = std::env::var_os("NLOS_MESHES")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/meshes")
        });
    let p = dir.join("stanford-bunny.obj");
    let (models, _) = tobj::load_obj(
        &p,
        &tobj::LoadOptions {
            triangulate: true,
            single_index: true,
            ..Default::default()
        },
    )
    .ok()?;
    let mut tris = Vec::new();
    for m in &models {
        let q = &m.mesh.positions;
        let v = |i: u32| {
            DVec3::new(
                q[3 * i as usize] as f64,
                q[3 * i as usize + 1] as f64,
                q[3 * i as usize + 2] as f64,
            )
        };
        for f in m.mesh.indices.chunks_exact(3) {
            tris.push([v(f[0]), v(f[1]), v(f[2])]);
        }
    }
    let (mut lo, mut hi) = (DVec3::splat(f64::MAX), DVec3::splat(f64::MIN));
    for t in &tris {
        for &v in t {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    let s = 0.6 / (hi - lo).max_element();
    let mid = (lo + hi) * 0.5;
    Some(
        tris.iter()
            .map(|t| t.map(|v| ((v - mid) * s + DVec3::new(0.0, 0.0, 0.5)).as_vec3()))
            .collect(),
    )
}

fn job(tris: &[[Vec3; 3]], method: Method, grid: usize) -> RenderJob {
    let mut g = Geometry::default();
    g.push_mesh(
        tris.iter().copied(),
        Material::Lambertian { albedo: 1.0 },
        Role::Hidden,
    );
    let pts = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.8, 0.8], [grid, grid]);
    RenderJob {
        geometry: g,
        wall: Wall {
            centre: DVec3::ZERO,
            normal: DVec3::Z,
            u_axis: DVec3::X,
            size: [2.0, 2.0],
            albedo: 0.8,
        },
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

fn benches(c: &mut Criterion) {
    let Some(tris) = bunny() else {
        eprintln!("SKIPPED: stanford-bunny.obj not found (set NLOS_MESHES)");
        return;
    };
    let mut g = c.benchmark_group("bunny");
    g.sample_size(10);

    // Raw shadow rays: surface points to wall points, single-threaded, through the
    // bunny-only BVH (obvhs's raw throughput on this workload), through one BVH holding
    // the wall too (the renderer before the wall plane), through the renderer's structure
    // (wall behind its plane, out of the way), and the same traced wall → surface.
    let wall = job(
        &tris,
        Method::MonteCarlo {
            samples_per_point: 1,
            max_bounces: 1,
        },
        1,
    )
    .wall;
    let mut with_wall = tris.clone();
    with_wall.extend(wall.triangles());
    let n_rays = 200_000u64;
    g.throughput(Throughput::Elements(n_rays));
    let shadow = |occ: &Occluders, reversed: bool| {
        let mut vis = 0u32;
        for i in 0..n_rays as usize {
            let t = tris[(i * 7919) % tris.len()];
            let p = (t[0].as_dvec3() + t[1].as_dvec3() + t[2].as_dvec3()) / 3.0;
            let s = DVec3::new(
                ((i % 64) as f64 / 63.0 - 0.5) * 0.8,
                ((i / 64 % 64) as f64 / 63.0 - 0.5) * 0.8,
                0.0,
            );
            vis += u32::from(if reversed {
                occ.visible(s, p)
            } else {
                occ.visible(p, s)
            });
        }
        vis
    };
    let bunny_only = Occluders::build(&tris);
    let one_bvh = Occluders::build(&with_wall);
    let planar = Occluders::build_with_plane(&with_wall, wall.centre, wall.normal);
    for (name, occ, rev) in [
        ("shadow_rays", &bunny_only, false),
        ("shadow_rays_wall_in_bvh", &one_bvh, false),
        ("shadow_rays_wall_plane", &planar, false),
        ("shadow_rays_wall_plane_reversed", &planar, true),
    ] {
        g.bench_function(name, |b| b.iter(|| shadow(occ, rev)));
    }

    // Whole renders, 4 × 4 points; throughput in shadow rays (deterministic) or paths (MC).
    let det = Method::Deterministic {
        max_solid_angle_sr: 1e-3,
        max_footprint_bins: 8.0,
    };
    for (name, vis) in [
        (
            "deterministic_depth_map",
            Visibility::DepthMap { resolution: 512 },
        ),
        ("deterministic_shadow_rays", Visibility::ShadowRays),
    ] {
        let j = job(&tris, det, 4);
        let opts = RenderOptions {
            visibility: vis,
            ..Default::default()
        };
        let probe = render_with(&j, &opts, &|_, _| {}).expect("render");
        g.throughput(Throughput::Elements(
            probe.stats.shadow_rays + probe.stats.depth_map_decisions,
        ));
        g.bench_function(name, |b| {
            b.iter(|| {
                render_with(&j, &opts, &|_, _| {})
                    .expect("render")
                    .stats
                    .paths
            })
        });
    }
    let spp = 4096;
    let j = job(
        &tris,
        Method::MonteCarlo {
            samples_per_point: spp,
            max_bounces: 1,
        },
        4,
    );
    g.throughput(Throughput::Elements(spp * 16));
    for (name, sampling) in [
        ("monte_carlo_4096spp", Sampling::Independent),
        ("monte_carlo_4096spp_stratified", Sampling::Stratified),
    ] {
        let opts = RenderOptions {
            sampling,
            ..Default::default()
        };
        g.bench_function(name, |b| {
            b.iter(|| {
                render_with(&j, &opts, &|_, _| {})
                    .expect("render")
                    .stats
                    .paths
            })
        });
    }
    g.finish();
}

criterion_group!(render_benches, benches);
criterion_main!(render_benches);
