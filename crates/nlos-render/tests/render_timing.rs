//! Timing of the supplement's bunny scene (scenes/bunny.json geometry): 69k triangles,
//! a 64 × 64 confocal grid over 0.8 m, 2048 bins of 4 ps. Ignored by default; run with
//! `cargo test --release -p nlos-render --test render_timing -- --ignored --nocapture`
//! (`NLOS_GRID`, `NLOS_SPP`, `NLOS_FOOTPRINT`, `NLOS_SA`, `NLOS_SAMPLING=stratified`
//! override the defaults).

use glam::{DVec3, Vec3};
use nlos_core::{CaptureMode, PathTiming, ScanPoints, SensorModel, TimeAxis};
use nlos_render::*;

use nlos_testkit::render as common;

/// CPU seconds used by this process so far (user + system), from /proc/self/stat.
fn cpu_seconds() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let f: Vec<&str> = s
        .rsplit(')')
        .next()
        .unwrap_or("")
        .split_whitespace()
        .collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

fn env_or<T: std::str::FromStr>(k: &str, d: T) -> T {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

/// The bunny as in scenes/bunny.json: largest extent 0.6 m, bbox centre at (0, 0, 0.5).
fn bunny() -> Option<Vec<[Vec3; 3]>> {
    common::mesh_file("stanford-bunny.obj")
        .map(|p| common::load(&p, 0.6, DVec3::new(0.0, 0.0, 0.5)))
}

pub fn bunny_job(method: Method, grid: usize) -> Option<RenderJob> {
    let mut g = Geometry::default();
    g.push_mesh(bunny()?, Material::Lambertian { albedo: 1.0 }, Role::Hidden);
    // `NLOS_APERTURE` (default 0.8 m): a smaller aperture keeps the 64 × 64 grid's spacing
    // on fewer points (the hierarchical method's probe cache depends on the spacing).
    let a = env_or("NLOS_APERTURE", 0.8f64);
    let pts = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [a, a], [grid, grid]);
    Some(RenderJob {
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
    })
}

#[test]
#[ignore = "a timing run of minutes, not a test: run it as BENCHMARKS.md says (cargo test --release ... -- --ignored)"]
fn time_bunny_64x64() {
    let grid = env_or("NLOS_GRID", 64usize);
    let spp = env_or("NLOS_SPP", 4096u64);
    let fp = env_or("NLOS_FOOTPRINT", 8.0f64);
    let sa = env_or("NLOS_SA", 1e-3f64);
    let methods = [
        Method::Deterministic {
            max_solid_angle_sr: sa,
            max_footprint_bins: fp,
        },
        Method::Hierarchical {
            cluster_solid_angle_sr: env_or("NLOS_CSA", 2e-3f64),
            cluster_footprint_bins: env_or("NLOS_CFP", 16.0f64),
            max_solid_angle_sr: sa,
            max_footprint_bins: fp,
        },
        Method::MonteCarlo {
            samples_per_point: spp,
            max_bounces: 1,
        },
    ];
    let only = std::env::var("NLOS_METHOD").unwrap_or_default();
    for m in methods {
        let name = match m {
            Method::Deterministic { .. } => "deterministic",
            Method::Hierarchical { .. } => "hierarchical",
            Method::MonteCarlo { .. } => "monte_carlo",
        };
        if !only.is_empty() && only != name {
            continue;
        }
        let Some(job) = bunny_job(m, grid) else {
            return;
        };
        let vis = match std::env::var("NLOS_VIS").as_deref() {
            Ok("rays") => Visibility::ShadowRays,
            _ => Visibility::DepthMap {
                resolution: env_or("NLOS_MAP_RES", 512usize),
            },
        };
        let sampling = sampling_from_env();
        let cpu0 = cpu_seconds();
        let out = render_with(
            &job,
            &RenderOptions {
                visibility: vis,
                sampling,
            },
            &|_, _| {},
        )
        .expect("render");
        let cpu = cpu_seconds() - cpu0;
        let st = &out.stats;
        eprintln!(
            "{name} {grid}x{grid} ({vis:?}, {sampling:?}): {:.2} s wall, {cpu:.2} s CPU (BVH {:.2} s), {} shadow rays ({:.2} M rays/s wall), \
             {} map decisions, {} paths/pieces, total {:.6e}",
            st.seconds,
            st.bvh_seconds,
            st.shadow_rays,
            st.shadow_rays as f64 / (st.seconds - st.bvh_seconds) / 1e6,
            st.depth_map_decisions,
            st.paths,
            out.transient.total()
        );
        if let Some(se) = &out.total_std_error {
            let tot = out.transient.steady_state();
            let rel: f64 = se.iter().zip(&tot).map(|(s, t)| s / t).sum::<f64>() / se.len() as f64;
            eprintln!(
                "  MC mean relative standard error of per-point totals: {:.3} %",
                100.0 * rel
            );
        }
    }
}

fn sampling_from_env() -> Sampling {
    match std::env::var("NLOS_SAMPLING").as_deref() {
        Ok("stratified") => Sampling::Stratified,
        _ => Sampling::Independent,
    }
}

/// Equal-error study (BENCHMARKS.md): Monte Carlo at several sample counts, both sampling
/// plans, against the deterministic render as the noise-free reference, on the bunny at
/// `NLOS_GRID` × `NLOS_GRID` (default 16). Errors as docs/mitransient.md measures
/// mitransient's: the RMS over scan points of the per-point total's relative error, and
/// the rel. L2 of the whole capture after summing 8 bins. Run with
/// `cargo test --release -p nlos-render --test render_timing equal_error -- --ignored --nocapture`
/// (`NLOS_SPP_LIST=256,1024,4096` sets the sample counts).
#[test]
#[ignore = "a study of minutes, not a test: run it as BENCHMARKS.md says (cargo test --release ... -- --ignored)"]
fn equal_error_study() {
    let grid = env_or("NLOS_GRID", 16usize);
    let list = std::env::var("NLOS_SPP_LIST").unwrap_or_else(|_| "256,1024,4096".into());
    let Some((job, reference)) = bunny_reference(grid) else {
        return;
    };
    let ref_tot = reference.transient.steady_state();
    let peak = ref_tot.iter().cloned().fold(0.0f64, f64::max);
    for spp in list.split(',').filter_map(|v| v.trim().parse::<u64>().ok()) {
        for sampling in [Sampling::Independent, Sampling::Stratified] {
            let mut j = job.clone();
            j.settings.method = Method::MonteCarlo {
                samples_per_point: spp,
                max_bounces: 1,
            };
            let cpu0 = cpu_seconds();
            let out = render_with(
                &j,
                &RenderOptions {
                    sampling,
                    ..Default::default()
                },
                &|_, _| {},
            )
            .expect("mc");
            let cpu = cpu_seconds() - cpu0;
            let tot = out.transient.steady_state();
            let se = out.total_std_error.as_ref().expect("se");
            let (mut e2, mut s2, mut n) = (0.0, 0.0, 0.0);
            for k in 0..tot.len() {
                if ref_tot[k] > 1e-3 * peak {
                    e2 += (tot[k] / ref_tot[k] - 1.0).powi(2);
                    s2 += (se[k] / ref_tot[k]).powi(2);
                    n += 1.0;
                }
            }
            let rel_l2 = common::rel_l2_rebinned(&out.transient, &reference.transient);
            eprintln!(
                "{sampling:?} {spp} spp: per-point RMS error {:.3} % (predicted by the se {:.3} %), \
                 rel. L2 (8-bin rebin) {:.4}; {:.2} s wall, {cpu:.2} s CPU, {:.2} M paths/CPU-s",
                100.0 * (e2 / n).sqrt(),
                100.0 * (s2 / n).sqrt(),
                rel_l2,
                out.stats.seconds,
                (spp * tot.len() as u64) as f64 / cpu / 1e6
            );
        }
    }
}

/// The bunny job at `grid` × `grid` and its deterministic reference render (1e-3 sr,
/// 8 bins, depth maps) of the equal-error studies.
fn bunny_reference(grid: usize) -> Option<(RenderJob, RenderOutput)> {
    let det = Method::Deterministic {
        max_solid_angle_sr: 1e-3,
        max_footprint_bins: 8.0,
    };
    let mut job = bunny_job(det, grid)?;
    // `NLOS_NO_VISIBILITY=1`: v = 1 everywhere (separates the geometric from the
    // visibility errors of the hierarchical method).
    if std::env::var("NLOS_NO_VISIBILITY").is_ok_and(|v| v == "1") {
        job.settings.terms.visibility = false;
    }
    let cpu0 = cpu_seconds();
    let reference = render(&job, &|_, _| {}).expect("reference");
    eprintln!(
        "reference: deterministic {grid}x{grid}, {:.2} s wall, {:.2} s CPU",
        reference.stats.seconds,
        cpu_seconds() - cpu0
    );
    Some((job, reference))
}

/// The hierarchical integrator's equal-error table (BENCHMARKS.md): per-point RMS and
/// worst error, rel. L2 (8-bin rebin) and CPU seconds for several cluster thresholds
/// against the deterministic reference of `equal_error_study`, on the bunny at
/// `NLOS_GRID` × `NLOS_GRID` (default 16). `NLOS_CLUSTER_LIST=sa:fp,...` sets the
/// (cluster_solid_angle_sr, cluster_footprint_bins) pairs. Run with
/// `cargo test --release -p nlos-render --test render_timing hierarchical_equal_error --
/// --ignored --nocapture`.
#[test]
#[ignore = "a study of minutes, not a test: run it as BENCHMARKS.md says (cargo test --release ... -- --ignored)"]
fn hierarchical_equal_error_study() {
    let grid = env_or("NLOS_GRID", 16usize);
    let list = std::env::var("NLOS_CLUSTER_LIST")
        .unwrap_or_else(|_| "5e-4:8,1e-3:16,2e-3:16,4e-3:32,8e-3:32,1.6e-2:64".into());
    let Some((job, reference)) = bunny_reference(grid) else {
        return;
    };
    for item in list.split(',') {
        let mut it = item.split(':').map(|v| v.trim().parse::<f64>());
        let (Some(Ok(csa)), Some(Ok(cfp))) = (it.next(), it.next()) else {
            continue;
        };
        let mut j = job.clone();
        j.settings.method = Method::Hierarchical {
            cluster_solid_angle_sr: csa,
            cluster_footprint_bins: cfp,
            max_solid_angle_sr: 1e-3,
            max_footprint_bins: 8.0,
        };
        let cpu0 = cpu_seconds();
        let vis = match std::env::var("NLOS_VIS").as_deref() {
            Ok("rays") => Visibility::ShadowRays,
            _ => RenderOptions::default().visibility,
        };
        let opts = RenderOptions {
            visibility: vis,
            ..RenderOptions::default()
        };
        let out = render_with(&j, &opts, &|_, _| {}).expect("hierarchical");
        let cpu = cpu_seconds() - cpu0;
        let (rms, worst) = common::per_point_errors(&out.transient, &reference.transient);
        eprintln!(
            "hierarchical {csa:e} sr, {cfp} bins: per-point RMS error {:.3} % (worst {:.3} %), total {:+.3} %, \
             rel. L2 (8-bin rebin) {:.4}; {:.2} s wall, {cpu:.2} s CPU (BVH + clusters {:.2} s), \
             {} shadow rays, {} elements, {} probe decisions from the coarse grid",
            100.0 * rms,
            100.0 * worst,
            100.0 * (out.transient.total() / reference.transient.total() - 1.0),
            common::rel_l2_rebinned(&out.transient, &reference.transient),
            out.stats.seconds,
            out.stats.bvh_seconds,
            out.stats.shadow_rays,
            out.stats.paths,
            out.stats.depth_map_decisions
        );
    }
}

/// The depth-map visibility against exact shadow rays on the bunny (`NLOS_GRID`, default
/// 8): worst per-point total difference, rel. L2 of the capture, rays and CPU seconds. Run
/// with `cargo test --release -p nlos-render --test render_timing depth_map_accuracy --
/// --ignored --nocapture`.
#[test]
#[ignore = "a study of minutes, not a test: run it as BENCHMARKS.md says (cargo test --release ... -- --ignored)"]
fn depth_map_accuracy_on_the_bunny() {
    let grid = env_or("NLOS_GRID", 8usize);
    let det = Method::Deterministic {
        max_solid_angle_sr: 1e-3,
        max_footprint_bins: 8.0,
    };
    let Some(job) = bunny_job(det, grid) else {
        return;
    };
    let mut outs = Vec::new();
    for visibility in [
        Visibility::ShadowRays,
        Visibility::DepthMap { resolution: 512 },
    ] {
        let cpu0 = cpu_seconds();
        let out = render_with(
            &job,
            &RenderOptions {
                visibility,
                ..Default::default()
            },
            &|_, _| {},
        )
        .expect("render");
        eprintln!(
            "{visibility:?}: {:.2} s CPU, {} shadow rays, {} map decisions",
            cpu_seconds() - cpu0,
            out.stats.shadow_rays,
            out.stats.depth_map_decisions
        );
        outs.push(out);
    }
    let (a, b) = (&outs[0].transient, &outs[1].transient);
    let (ta, tb) = (a.steady_state(), b.steady_state());
    let worst = ta
        .iter()
        .zip(&tb)
        .map(|(x, y)| (y / x - 1.0).abs())
        .fold(0.0, f64::max);
    let num: f64 = a
        .data
        .iter()
        .zip(&b.data)
        .map(|(x, y)| ((x - y) as f64).powi(2))
        .sum();
    let den: f64 = a.data.iter().map(|&x| (x as f64).powi(2)).sum();
    eprintln!(
        "depth map vs exact rays: worst per-point total {:.4} %, total {:+.4} %, rel. L2 {:.2e}",
        100.0 * worst,
        100.0 * (b.total() / a.total() - 1.0),
        (num / den).sqrt()
    );
}

#[test]
#[ignore = "a timing run of minutes, not a test: run it as BENCHMARKS.md says (cargo test --release ... -- --ignored)"]
fn time_shadow_rays() {
    use nlos_render::bvh::Occluders;
    let Some(tris) = bunny() else { return };
    let wall = Wall {
        centre: DVec3::ZERO,
        normal: DVec3::Z,
        u_axis: DVec3::X,
        size: [2.0, 2.0],
        albedo: 0.8,
    };
    let mut with_wall = tris.clone();
    with_wall.extend(wall.triangles());
    for (name, t) in [("bunny only", &tris), ("bunny + wall", &with_wall)] {
        let t0 = std::time::Instant::now();
        let occ = Occluders::build(t);
        let build = t0.elapsed().as_secs_f64();
        let n = 1_000_000;
        let t0 = std::time::Instant::now();
        let mut vis = 0;
        for i in 0..n {
            let tri = tris[(i * 7919) % tris.len()];
            let p = (tri[0].as_dvec3() + tri[1].as_dvec3() + tri[2].as_dvec3()) / 3.0;
            let s = DVec3::new(
                ((i % 64) as f64 / 63.0 - 0.5) * 0.8,
                ((i / 64 % 64) as f64 / 63.0 - 0.5) * 0.8,
                0.0,
            );
            vis += usize::from(occ.visible(p, s));
        }
        let dt = t0.elapsed().as_secs_f64();
        eprintln!(
            "{name}: build {build:.2} s, {:.2} M rays/s single-threaded ({vis} visible)",
            n as f64 / dt / 1e6
        );
    }
}

#[test]
#[ignore = "a timing run of minutes, not a test: run it as BENCHMARKS.md says (cargo test --release ... -- --ignored)"]
fn time_obvhs_params() {
    use obvhs::{
        cwbvh::builder::build_cwbvh_from_tris, ray::Ray, triangle::Triangle, BvhBuildParams,
    };
    let Some(tris) = bunny() else { return };
    let input: Vec<Triangle> = tris
        .iter()
        .map(|t| Triangle {
            v0: t[0].into(),
            v1: t[1].into(),
            v2: t[2].into(),
        })
        .collect();
    for (name, params) in [
        ("fast", BvhBuildParams::fast_build()),
        ("medium", BvhBuildParams::medium_build()),
        ("very_slow", BvhBuildParams::very_slow_build()),
    ] {
        let t0 = std::time::Instant::now();
        let bvh = build_cwbvh_from_tris(&input, params, &mut std::time::Duration::default());
        let build = t0.elapsed().as_secs_f64();
        let ordered: Vec<Triangle> = bvh
            .primitive_indices
            .iter()
            .map(|&i| input[i as usize])
            .collect();
        let n = 1_000_000;
        let t0 = std::time::Instant::now();
        let (mut vis, mut calls) = (0, 0u64);
        for i in 0..n {
            let tri = tris[(i * 7919) % tris.len()];
            let p = (tri[0].as_dvec3() + tri[1].as_dvec3() + tri[2].as_dvec3()) / 3.0;
            let s = DVec3::new(
                ((i % 64) as f64 / 63.0 - 0.5) * 0.8,
                ((i / 64 % 64) as f64 / 63.0 - 0.5) * 0.8,
                0.0,
            );
            let d = s - p;
            let len = d.length();
            let ray = Ray::new(
                p.as_vec3a(),
                (d / len).as_vec3a(),
                1e-4,
                (len - 1e-4) as f32,
            );
            vis += usize::from(bvh.ray_traverse_miss(ray, |r, id| {
                calls += 1;
                ordered[id].intersect(r)
            }));
        }
        let dt = t0.elapsed().as_secs_f64();
        eprintln!(
            "{name}: build {build:.2} s, nodes {}, prims {}, {:.2} M rays/s, {:.1} tri tests/ray, {vis} visible",
            bvh.nodes.len(),
            bvh.primitive_indices.len(),
            n as f64 / dt / 1e6,
            calls as f64 / n as f64
        );
    }
}
