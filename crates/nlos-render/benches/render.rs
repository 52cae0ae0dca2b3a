//! Criterion benches of shadow rays and the Eq. S13 integrators on the bunny scene
//! (`nlos_testkit::bunny`: scenes/bunny.json geometry, 69k triangles) at a reduced 4 × 4
//! confocal grid, 2048 bins of 4 ps. Throughput is reported per shadow ray (rays/s),
//! per Monte Carlo path (paths/s) or per triangle built into a BVH. Fixed seeds. Run
//! with `cargo bench -p nlos-render --bench render` (needs
//! ../shared/meshes/stanford-bunny.obj or `NLOS_MESHES`; skips otherwise). The whole
//! captures of BENCHMARKS.md are `--bench bunny_grid`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use nlos_render::bvh::Occluders;
use nlos_render::*;
use nlos_testkit::bunny;
use obvhs::{cwbvh::builder::build_cwbvh_from_tris, ray::Ray, triangle::Triangle, BvhBuildParams};

/// Shadow rays per iteration of the ray benches.
const N_RAYS: u64 = 200_000;

fn benches(c: &mut Criterion) {
    let Some(tris) = bunny::triangles() else {
        return;
    };
    let mut g = c.benchmark_group("bunny");
    g.sample_size(10);

    // Raw shadow rays: surface points to wall points, single-threaded, through the
    // bunny-only BVH (obvhs's raw throughput on this workload), through one BVH holding
    // the wall too (the renderer before the wall plane), through the renderer's structure
    // (wall behind its plane, out of the way), and the same traced wall → surface.
    let wall = bunny::wall();
    let mut with_wall = tris.clone();
    with_wall.extend(wall.triangles());
    g.throughput(Throughput::Elements(N_RAYS));
    let shadow = |occ: &Occluders, reversed: bool| {
        let mut vis = 0u32;
        for i in 0..N_RAYS as usize {
            let (p, s) = bunny::segment(&tris, i);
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

    // BVH builds, throughput in triangles.
    for (name, t) in [("bvh_build", &tris), ("bvh_build_with_wall", &with_wall)] {
        g.throughput(Throughput::Elements(t.len() as u64));
        g.bench_function(name, |b| b.iter(|| Occluders::build(t)));
    }

    // Whole renders, 4 × 4 points; throughput in shadow rays (deterministic) or paths (MC).
    for (name, vis) in [
        (
            "deterministic_depth_map",
            Visibility::DepthMap { resolution: 512 },
        ),
        ("deterministic_shadow_rays", Visibility::ShadowRays),
    ] {
        let j = bunny::job(&tris, bunny::reference_method(), 4, 0.8);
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
    let j = bunny::job(
        &tris,
        Method::MonteCarlo {
            samples_per_point: spp,
            max_bounces: 1,
        },
        4,
        0.8,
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

/// obvhs's CWBVH alone (no wall plane, no renderer) under its three build presets: the
/// same shadow rays as `bunny/shadow_rays`, single-threaded. The tree's size and the
/// triangle tests per ray are printed once per preset.
fn obvhs_presets(c: &mut Criterion) {
    let Some(tris) = bunny::triangles() else {
        return;
    };
    let input: Vec<Triangle> = tris
        .iter()
        .map(|t| Triangle {
            v0: t[0].into(),
            v1: t[1].into(),
            v2: t[2].into(),
        })
        .collect();
    let mut g = c.benchmark_group("obvhs");
    g.sample_size(10);
    g.throughput(Throughput::Elements(N_RAYS));
    for (name, params) in [
        ("fast_build", BvhBuildParams::fast_build()),
        ("medium_build", BvhBuildParams::medium_build()),
        ("very_slow_build", BvhBuildParams::very_slow_build()),
    ] {
        let bvh = build_cwbvh_from_tris(&input, params, &mut std::time::Duration::default());
        let ordered: Vec<Triangle> = bvh
            .primitive_indices
            .iter()
            .map(|&i| input[i as usize])
            .collect();
        let trace = |calls: &mut u64| {
            let mut vis = 0u32;
            for i in 0..N_RAYS as usize {
                let (p, s) = bunny::segment(&tris, i);
                let d = s - p;
                let len = d.length();
                let ray = Ray::new(
                    p.as_vec3a(),
                    (d / len).as_vec3a(),
                    1e-4,
                    (len - 1e-4) as f32,
                );
                vis += u32::from(bvh.ray_traverse_miss(ray, |r, id| {
                    *calls += 1;
                    ordered[id].intersect(r)
                }));
            }
            vis
        };
        let mut calls = 0;
        let vis = trace(&mut calls);
        eprintln!(
            "obvhs {name}: {} nodes, {} primitives, {:.1} triangle tests per ray, {vis} of {N_RAYS} visible",
            bvh.nodes.len(),
            bvh.primitive_indices.len(),
            calls as f64 / N_RAYS as f64
        );
        g.bench_function(name, |b| b.iter(|| trace(&mut 0)));
    }
    g.finish();
}

criterion_group!(render_benches, benches, obvhs_presets);
criterion_main!(render_benches);
