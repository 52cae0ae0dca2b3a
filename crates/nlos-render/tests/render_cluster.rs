//! The hierarchical (clustered) integrator (`Method::Hierarchical`, src/cluster.rs) against
//! the closed form of Eq. S13–S15 and against the adaptive subdivision (fast vs slow).
//!
//! Its approximations are second order in the cluster's angular radius ρ_c = R/r
//! (π ρ_c² ≤ `cluster_solid_angle_sr` = Ω): the 1/r² and cosine factors about the centroid
//! and the curvature of the path over a cluster, i.e. relative errors of order Ω/π for a
//! fully visible surface; inside accepted clusters, occlusion boundaries that the probes
//! miss add visibility errors of the order of the clusters' share of the signal.

use glam::{DVec3, Vec3};
use nlos_core::{CaptureMode, ScanPoints};
use nlos_render::*;
use std::f64::consts::PI;

use nlos_testkit::render::*;

fn hier(cluster_sa: f64, cluster_fp: f64) -> Method {
    Method::Hierarchical {
        cluster_solid_angle_sr: cluster_sa,
        cluster_footprint_bins: cluster_fp,
        max_solid_angle_sr: 1e-5,
        max_footprint_bins: 0.5,
    }
}

#[test]
fn flat_patch_matches_the_closed_form_with_few_rays() {
    // Eq. S13/S15 confocal, Γ = 1: ρ/π A z⁴ / r⁸ at path 2r (r² = x² + z²), for a 2 cm
    // patch of 512 triangles at z = 0.5 m (its finite size departs from the point form
    // by ≈ 4⟨ρ²⟩/z² = 0.1 %), on axis and at 0.2 m lateral offset.
    let (z, a, k) = (0.5f64, 0.02f64, 16usize);
    for x in [0.0, 0.2] {
        let s = DVec3::new(x, 0.0, 0.0);
        let r = (x * x + z * z).sqrt();
        let expect = RHO / PI * a * a * z.powi(4) / r.powi(8);
        let mut j = job(
            lambert(tessellated_square(DVec3::new(0.0, 0.0, z), DVec3::Z, a, k)),
            CaptureMode::Confocal,
            &[s],
            &[s],
            axis_at(2.0 * r),
            hier(1e-3, 16.0),
        );
        j.gamma = Gamma::Map(vec![1.0]);
        let out = render(&j, &quiet).expect("render");
        let total = out.transient.total();
        assert!(
            (total / expect - 1.0).abs() < 5e-3,
            "x = {x}: {total:e} vs closed form {expect:e}"
        );
        // Clusters did the work: the subdivision would trace one ray per piece, at least
        // one per triangle (2k² = 512).
        assert!(
            out.stats.shadow_rays < 64,
            "x = {x}: {} shadow rays",
            out.stats.shadow_rays
        );
        // The transient sits at t = 2r/c (bin coordinate 500.3 of axis_at) with no comb:
        // its mean within a bin of it.
        let t = out.transient.transient(0);
        let mean = t
            .iter()
            .enumerate()
            .map(|(i, &v)| (i as f64 + 0.5) * v as f64)
            .sum::<f64>()
            / total;
        assert!((mean - 500.3).abs() < 1.0, "x = {x}: mean bin {mean}");
        eprintln!(
            "x = {x}: {total:.6e} vs closed form {expect:.6e} ({:+.4} %), {} rays, {} elements",
            100.0 * (total / expect - 1.0),
            out.stats.shadow_rays,
            out.stats.paths
        );
    }
}

/// A 20 cm patch at 0.6 m behind a 10 × 20 cm occluder at 0.3 m shifted 10 cm in x
/// (scenes/occluder.json), both made of small triangles so that clusters, not the
/// fallback, meet the shadow edges.
fn occluder_scene() -> Geometry {
    let mut g = Geometry::default();
    g.push_mesh(
        tessellated_square(DVec3::new(0.0, 0.0, 0.6), DVec3::Z, 0.2, 24),
        Material::Lambertian { albedo: RHO },
        Role::Hidden,
    );
    let half = |y: f64| tessellated_square(DVec3::new(0.1, y, 0.3), DVec3::Z, 0.1, 12);
    let occ: Vec<[Vec3; 3]> = half(-0.05).into_iter().chain(half(0.05)).collect();
    g.push_mesh(occ, Material::Lambertian { albedo: 0.5 }, Role::Hidden);
    g
}

#[test]
fn occluded_patch_matches_the_subdivision() {
    // A 20 cm patch at 0.6 m behind a 10 × 20 cm occluder at 0.3 m shifted 10 cm in x
    // (scenes/occluder.json), 5 × 5 confocal grid: visibility boundaries inside clusters.
    let g = occluder_scene();
    let pts = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.6, 0.6], [5, 5]);
    let time = nlos_core::TimeAxis::new(
        512,
        2.0 * 4.0 * nlos_core::M_PER_PS,
        0.5,
        nlos_core::PathTiming::ExcludeDeviceLegs,
    )
    .expect("axis");
    let o = [DVec3::ZERO];
    let mut reference_job = job(g, CaptureMode::Confocal, &o, &o, time, det());
    reference_job.setup.lasers = pts.clone();
    reference_job.setup.sensors = pts;
    reference_job.settings.method = Method::Deterministic {
        max_solid_angle_sr: 1e-4,
        max_footprint_bins: 1.0,
    };
    let reference = render(&reference_job, &quiet).expect("reference");
    let mut j = reference_job.clone();
    j.settings.method = Method::Hierarchical {
        cluster_solid_angle_sr: 2e-3,
        cluster_footprint_bins: 16.0,
        max_solid_angle_sr: 1e-4,
        max_footprint_bins: 1.0,
    };
    let out = render(&j, &quiet).expect("hierarchical");
    let (rms, worst) = per_point_errors(&out.transient, &reference.transient);
    let l2 = rel_l2_rebinned(&out.transient, &reference.transient);
    eprintln!(
        "occluder: per-point RMS {:.3} %, worst {:.3} %, rel. L2 (8-bin) {l2:.4}; rays {}, \
         elements {} vs {}",
        100.0 * rms,
        100.0 * worst,
        out.stats.shadow_rays,
        out.stats.paths,
        reference.stats.paths
    );
    // Measured: RMS 0.18 %, worst 0.48 %, rel. L2 0.004 (the occluder's shadow edges cross
    // accepted clusters; the flat parts are exact to O(Ω)); 84× fewer elements.
    assert!(rms < 0.005, "RMS per-point error {rms}");
    assert!(worst < 0.015, "worst per-point error {worst}");
    assert!(l2 < 0.02, "rel. L2 {l2}");
    assert!(out.stats.paths * 20 < reference.stats.paths);
}

/// The bunny of scenes/bunny.json (69 451 triangles), `grid` × `grid` of the 64 × 64
/// layout's 0.8 m aperture.
fn bunny_job(method: Method, grid: usize, threads: usize) -> Option<RenderJob> {
    let tris = load(
        &mesh_file("stanford-bunny.obj")?,
        0.6,
        DVec3::new(0.0, 0.0, 0.5),
    );
    let mut g = Geometry::default();
    g.push_mesh(tris, Material::Lambertian { albedo: 1.0 }, Role::Hidden);
    let pts = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.8, 0.8], [grid, grid]);
    let o = [DVec3::ZERO];
    let mut j = job(
        g,
        CaptureMode::Confocal,
        &o,
        &o,
        nlos_core::TimeAxis::from_ps(2048, 4.0, 0.0, nlos_core::PathTiming::ExcludeDeviceLegs),
        method,
    );
    j.setup.lasers = pts.clone();
    j.setup.sensors = pts;
    j.gamma = Gamma::Map(vec![1.0; grid * grid]);
    j.settings.threads = threads;
    Some(j)
}

#[test]
fn bunny_matches_the_subdivision_and_is_thread_count_independent() {
    let det = Method::Deterministic {
        max_solid_angle_sr: 1e-3,
        max_footprint_bins: 8.0,
    };
    let Some(reference_job) = bunny_job(det, 4, 2) else {
        eprintln!("stanford-bunny.obj not found: skipped");
        return;
    };
    let reference = render(&reference_job, &quiet).expect("reference");
    // (threshold, footprint, RMS, worst, rel. L2 tolerances, element reduction): the
    // tight threshold's errors are geometric, O(Ω/π); the coarse one's are dominated by
    // clusters straddling self-shadow edges, whose probes decide them whole
    // (BENCHMARKS.md: 1.1 % RMS, 5.4 % worst, rel. L2 0.085 on 16 × 16).
    let cases = [
        (2e-3, 16.0, 0.005, 0.01, 0.03, 8),
        (3e-2, 256.0, 0.03, 0.08, 0.15, 100),
    ];
    let mut j = reference_job.clone();
    let mut out = None;
    for (sa, fp, tol_rms, tol_worst, tol_l2, fewer) in cases {
        j.settings.method = Method::Hierarchical {
            cluster_solid_angle_sr: sa,
            cluster_footprint_bins: fp,
            max_solid_angle_sr: 1e-3,
            max_footprint_bins: 8.0,
        };
        let o = render(&j, &quiet).expect("hierarchical");
        let (rms, worst) = per_point_errors(&o.transient, &reference.transient);
        let l2 = rel_l2_rebinned(&o.transient, &reference.transient);
        eprintln!(
            "bunny 4x4, {sa:e} sr: per-point RMS {:.3} %, worst {:.3} %, rel. L2 (8-bin) {l2:.4}; \
             rays {} vs {}, elements {} vs {}",
            100.0 * rms,
            100.0 * worst,
            o.stats.shadow_rays,
            reference.stats.shadow_rays,
            o.stats.paths,
            reference.stats.paths
        );
        assert!(rms < tol_rms, "{sa:e} sr: RMS per-point error {rms}");
        assert!(
            worst < tol_worst,
            "{sa:e} sr: worst per-point error {worst}"
        );
        assert!(l2 < tol_l2, "{sa:e} sr: rel. L2 {l2}");
        assert!(
            o.stats.paths * fewer < reference.stats.paths,
            "{sa:e} sr: {} elements",
            o.stats.paths
        );
        out = Some(o);
    }
    let out = out.expect("rendered");
    // Same bits at 1 thread.
    j.settings.threads = 1;
    let one = render(&j, &quiet).expect("1 thread");
    assert!(one.transient.data == out.transient.data);
}

/// A UV sphere of radius `r` at `c` (`2 k²` triangles, consistently wound, normals out),
/// without the triangles whose centroid lies below `cut` in z (a hole facing the wall).
fn sphere(c: DVec3, r: f64, k: usize, cut: f64) -> Vec<[Vec3; 3]> {
    let p = |i: usize, j: usize| {
        let (th, ph) = (
            PI * i as f64 / k as f64,
            2.0 * PI * (j % k) as f64 / k as f64,
        );
        let v = if i == 0 || i == k {
            DVec3::new(0.0, 0.0, th.cos())
        } else {
            DVec3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos())
        };
        (c + r * v).as_vec3()
    };
    let mut t = Vec::new();
    for i in 0..k {
        for j in 0..k {
            let (a, b, cc, d) = (p(i, j), p(i, j + 1), p(i + 1, j), p(i + 1, j + 1));
            for tri in [[a, cc, d], [a, d, b]] {
                let n = (tri[1] - tri[0]).cross(tri[2] - tri[0]);
                let centroid = (tri[0] + tri[1] + tri[2]) / 3.0;
                if n.length() > 1e-9 && centroid.z as f64 >= cut {
                    t.push(tri);
                }
            }
        }
    }
    t
}

#[test]
fn closed_surfaces_hide_their_far_side_but_not_through_a_hole() {
    // A sphere of radius 0.1 m at 0.5 m, closed and with a hole of ≈ 80° half-angle
    // facing the wall, 3 × 3 confocal points over 0.4 m. Seen from the wall, the closed
    // sphere's far half is hidden by its near half (the hierarchical walk drops it whole,
    // without rays: a segment from outside to a point whose outward normal faces away
    // crosses the surface first); through the hole, the inside of the far half is what is
    // seen, and the walk must not drop it (Eq. S13 with v = 1 there).
    let centre = DVec3::new(0.0, 0.0, 0.5);
    let pts = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.4, 0.4], [3, 3]);
    let o = [DVec3::ZERO];
    let time = nlos_core::TimeAxis::new(
        512,
        2.0 * 4.0 * nlos_core::M_PER_PS,
        0.5,
        nlos_core::PathTiming::ExcludeDeviceLegs,
    )
    .expect("axis");
    let render_with = |tris: Vec<[Vec3; 3]>, method: Method| {
        let mut j = job(lambert(tris), CaptureMode::Confocal, &o, &o, time, method);
        j.setup.lasers = pts.clone();
        j.setup.sensors = pts.clone();
        j.gamma = Gamma::Map(vec![1.0; 9]);
        render(&j, &quiet).expect("render")
    };
    let exact = Method::Deterministic {
        max_solid_angle_sr: 1e-4,
        max_footprint_bins: 1.0,
    };
    let cluster = Method::Hierarchical {
        cluster_solid_angle_sr: 8e-3,
        cluster_footprint_bins: 64.0,
        max_solid_angle_sr: 1e-4,
        max_footprint_bins: 1.0,
    };
    let cut = 0.5 - 0.1 * 0.2;
    for (name, c) in [("closed", f64::NEG_INFINITY), ("holed", cut)] {
        let tris = sphere(centre, 0.1, 48, c);
        let reference = render_with(tris.clone(), exact);
        let out = render_with(tris, cluster);
        let (rms, worst) = per_point_errors(&out.transient, &reference.transient);
        let l2 = rel_l2_rebinned(&out.transient, &reference.transient);
        eprintln!(
            "{name} sphere: per-point RMS {:.3} %, worst {:.3} %, rel. L2 (8-bin) {l2:.4}, \
             total {:+.3} %; rays {} vs {}",
            100.0 * rms,
            100.0 * worst,
            100.0 * (out.transient.total() / reference.transient.total() - 1.0),
            out.stats.shadow_rays,
            reference.stats.shadow_rays
        );
        assert!(rms < 0.01 && worst < 0.02, "{name}: {rms} / {worst}");
        assert!(l2 < 0.03, "{name}: rel. L2 {l2}");
    }
    // What the hole shows is mostly the inside of the far half, which a walk dropping the
    // far half regardless of the hole would lose: without it (its triangles removed) the
    // exact render loses most of its signal.
    let near_only: Vec<[Vec3; 3]> = sphere(centre, 0.1, 48, cut)
        .into_iter()
        .filter(|t| (t[0].z + t[1].z + t[2].z) / 3.0 < 0.5)
        .collect();
    let holed = render_with(sphere(centre, 0.1, 48, cut), exact)
        .transient
        .total();
    let near = render_with(near_only, exact).transient.total();
    eprintln!(
        "holed sphere: the far half's inside is {:.1} % of the signal",
        100.0 * (1.0 - near / holed)
    );
    assert!(near < 0.8 * holed, "{near} vs {holed}");
}

#[test]
fn probe_cache_matches_exact_probes_across_shadow_edges() {
    // The occluder scene of `occluded_patch_matches_the_subdivision` on a 9 × 9 confocal
    // grid over 0.2 m (25 mm spacing: coarse points every 2nd), where the occluder's
    // shadow edges cross the cells; and the bunny on 8 × 8 over 0.1 m (12.5 mm, the
    // 64 × 64 grid's spacing: every 4th). The probe cache (the default, fast visibility
    // path) against every probe traced from its own point (`Visibility::ShadowRays`), and
    // the same bits at 1 and 3 threads.
    let g = occluder_scene();
    let time = nlos_core::TimeAxis::new(
        512,
        2.0 * 4.0 * nlos_core::M_PER_PS,
        0.5,
        nlos_core::PathTiming::ExcludeDeviceLegs,
    )
    .expect("axis");
    let o = [DVec3::ZERO];
    let mut occluder = job(g, CaptureMode::Confocal, &o, &o, time, hier(2e-3, 16.0));
    let pts = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.2, 0.2], [9, 9]);
    occluder.setup.lasers = pts.clone();
    occluder.setup.sensors = pts;
    occluder.gamma = Gamma::Map(vec![1.0; 81]);
    let coarse = Method::Hierarchical {
        cluster_solid_angle_sr: 3e-2,
        cluster_footprint_bins: 256.0,
        max_solid_angle_sr: 1e-3,
        max_footprint_bins: 8.0,
    };
    let mut bunny = bunny_job(coarse, 8, 2);
    if let Some(b) = &mut bunny {
        let pts = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.1, 0.1], [8, 8]);
        b.setup.lasers = pts.clone();
        b.setup.sensors = pts;
    } else {
        eprintln!("stanford-bunny.obj not found: the bunny case is skipped");
    }
    let rays = RenderOptions {
        visibility: Visibility::ShadowRays,
        ..RenderOptions::default()
    };
    for (name, j) in [("occluder", Some(occluder)), ("bunny", bunny)] {
        let Some(mut j) = j else { continue };
        let exact = render_with(&j, &rays, &quiet).expect("exact probes");
        let cached = render(&j, &quiet).expect("probe cache");
        let (rms, worst) = per_point_errors(&cached.transient, &exact.transient);
        eprintln!(
            "{name}: cache vs exact probes: per-point RMS {:.4} %, worst {:.4} %; rays {} vs {}, \
             {} decisions from the coarse grid",
            100.0 * rms,
            100.0 * worst,
            cached.stats.shadow_rays,
            exact.stats.shadow_rays,
            cached.stats.depth_map_decisions
        );
        assert!(rms < 0.002 && worst < 0.01, "{name}: {rms} / {worst}");
        // The cache decided, and saved rays (the subdivision's fallback rays are the same).
        assert!(cached.stats.depth_map_decisions > 0);
        assert!(cached.stats.shadow_rays < exact.stats.shadow_rays);
        let bits = |c: &nlos_core::Capture| c.data.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for threads in [1, 3] {
            j.settings.threads = threads;
            let again = render(&j, &quiet).expect("threads");
            assert_eq!(
                bits(&again.transient),
                bits(&cached.transient),
                "{name} at {threads} threads"
            );
        }
        // Slices of the transients (checkpoints, shards) fill the cache in another order:
        // the same bits as one render.
        let r =
            nlos_render::partial::Renderer::new(&j, &RenderOptions::default()).expect("renderer");
        let k = r
            .outputs()
            .iter()
            .position(|o| o.0 == nlos_render::partial::OutputKind::Expected);
        let k = k.expect("expected output");
        let n = j.setup.lasers.len();
        let mut joined = Vec::new();
        for range in [n / 2..n, 0..n / 3, n / 3..n / 2] {
            let rows = r.render_rows(range.clone(), &quiet).expect("rows");
            joined.push((range.start, rows.data[k].clone()));
        }
        joined.sort_by_key(|b| b.0);
        let sliced: Vec<u32> = joined
            .into_iter()
            .flat_map(|b| b.1)
            .map(f32::to_bits)
            .collect();
        assert_eq!(sliced, bits(&cached.expected), "{name} in slices");
    }
}
