//! Fast against slow on real meshes: BVH visibility against brute-force ray–triangle
//! tests, and the deterministic integrator against Monte Carlo (per-point z-test of the
//! time-integrated Eq. S13 totals) on the `spot` mesh with self-occlusion.
//!
//! Meshes come from `$NLOS_MESHES` or `../shared/meshes` beside the workspace; a missing
//! folder skips the test with a message, except under `CI` where it fails.

use glam::DVec3;
use nlos_core::{CaptureMode, PathTiming, ScanPoints, SensorModel, TimeAxis};
use nlos_render::bvh::Occluders;
use nlos_render::*;

mod common;
use common::{load, mesh_file};
use rand::{Rng, SeedableRng};

fn uniform(r: &mut impl Rng) -> f64 {
    (r.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

#[test]
fn bvh_visibility_matches_brute_force_on_random_segments() {
    let Some(p) = mesh_file("spot.obj") else {
        return;
    };
    let tris = load(&p, 0.6, DVec3::new(0.0, 0.0, 0.8));
    let occ = Occluders::build(&tris);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let (mut blocked, mut n) = (0, 0);
    for i in 0..20_000 {
        // Half the segments start on the surface (the integrators' case), half anywhere.
        let a = if i % 2 == 0 {
            let t = tris[(rng.next_u64() % tris.len() as u64) as usize];
            let (u, v) = (uniform(&mut rng), uniform(&mut rng));
            let (u, v) = if u + v > 1.0 {
                (1.0 - u, 1.0 - v)
            } else {
                (u, v)
            };
            t[0].as_dvec3() * (1.0 - u - v) + t[1].as_dvec3() * u + t[2].as_dvec3() * v
        } else {
            DVec3::new(
                uniform(&mut rng) - 0.5,
                uniform(&mut rng) - 0.5,
                0.4 + 0.8 * uniform(&mut rng),
            )
        };
        let b = DVec3::new(
            2.0 * uniform(&mut rng) - 1.0,
            2.0 * uniform(&mut rng) - 1.0,
            1.2 * uniform(&mut rng),
        );
        let fast = occ.visible(a, b);
        let slow = occ.visible_brute_force(a, b);
        assert_eq!(fast, slow, "segment {i}: {a} → {b}");
        blocked += usize::from(!fast);
        n += 1;
    }
    eprintln!("BVH vs brute force: {n} segments agree, {blocked} blocked");
    assert!(
        blocked > n / 10 && blocked < n * 9 / 10,
        "a meaningful mix ({blocked}/{n})"
    );
}

#[test]
fn deterministic_and_monte_carlo_agree_on_the_spot_mesh() {
    // Eq. S13 with visibility (spot self-occludes): per-point totals within the MC error.
    det_vs_mc("spot.obj", DVec3::new(0.0, 0.0, 0.7));
}

#[test]
fn deterministic_and_monte_carlo_agree_on_the_bunny() {
    // The supplement's bunny (69 451 triangles, 0.6 m, 0.5 m from the wall as in
    // scenes/bunny.json), with visibility on both legs.
    det_vs_mc("stanford-bunny.obj", DVec3::new(0.0, 0.0, 0.5));
}

fn det_vs_mc(mesh: &str, centre: DVec3) {
    let Some(p) = mesh_file(mesh) else {
        return;
    };
    let mut g = Geometry::default();
    g.push_mesh(
        load(&p, 0.6, centre),
        Material::Lambertian { albedo: 0.8 },
        Role::Hidden,
    );
    let pts = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.8, 0.8], [4, 4]);
    let time = TimeAxis::from_ps(1024, 8.0, 0.0, PathTiming::ExcludeDeviceLegs);
    let job = |method| RenderJob {
        geometry: g.clone(),
        wall: Wall {
            centre: DVec3::ZERO,
            normal: DVec3::Z,
            u_axis: DVec3::X,
            size: [1.0, 1.0],
            albedo: 0.7,
        },
        setup: CaptureSetup {
            mode: CaptureMode::Confocal,
            laser_origin: DVec3::new(0.0, -0.5, 1.5),
            sensor_origin: DVec3::new(0.0, -0.5, 1.5),
            lasers: pts.clone(),
            sensors: pts.clone(),
            time,
        },
        gamma: Gamma::Map(vec![1.0; 16]),
        sensor: SensorModel::default(),
        settings: RenderSettings {
            method,
            seed: 5,
            threads: 2,
            terms: Terms::default(),
            direct: false,
        },
    };
    let d = render(
        &job(Method::Deterministic {
            max_solid_angle_sr: 2e-5,
            max_footprint_bins: 4.0,
        }),
        &|_, _| {},
    )
    .expect("det");
    let m = render(
        &job(Method::MonteCarlo {
            samples_per_point: 40_000,
            max_bounces: 1,
        }),
        &|_, _| {},
    )
    .expect("mc");
    let (td, tm) = (d.transient.steady_state(), m.transient.steady_state());
    let se = m.total_std_error.as_ref().expect("se");
    let mut chi2 = 0.0;
    let mut worst = 0.0f64;
    for k in 0..16 {
        let z = (tm[k] - td[k]) / se[k];
        chi2 += z * z;
        worst = worst.max(z.abs());
        eprintln!(
            "point {k:2}: det {:.6e}  mc {:.6e} ± {:.2e}  ({:+.3} %, {z:+.2} σ)",
            td[k],
            tm[k],
            se[k],
            100.0 * (tm[k] / td[k] - 1.0)
        );
        assert!(z.abs() < 4.0, "point {k}: {z:.2} σ");
    }
    eprintln!(
        "chi² = {chi2:.2} over 16 points, worst {worst:.2} σ; det {:.2} s, mc {:.2} s",
        d.stats.seconds, m.stats.seconds
    );
    // χ² with 16 degrees of freedom: p < 0.001 above 39.3.
    assert!(chi2 < 39.3, "chi² {chi2}");
    // And the shapes agree: the transients of both, per point, to a few per cent in L2.
    for k in [0, 5, 10, 15] {
        let (a, b) = (d.transient.transient(k), m.transient.transient(k));
        let num: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
        let den: f64 = a.iter().map(|&x| (x as f64).powi(2)).sum();
        let e = m.std_error.as_ref().expect("se").transient(k);
        let noise: f64 = e.iter().map(|&x| (x as f64).powi(2)).sum();
        assert!(
            num < 3.0 * noise + 1e-4 * den,
            "point {k}: L2² {num} vs noise {noise}"
        );
    }
}

#[test]
fn depth_map_visibility_matches_exact_shadow_rays() {
    // The fast v(p; l, s) path against the reference, confocal and non-confocal.
    let Some(p) = mesh_file("spot.obj") else {
        return;
    };
    let mut g = Geometry::default();
    g.push_mesh(
        load(&p, 0.6, DVec3::new(0.0, 0.0, 0.6)),
        Material::Lambertian { albedo: 0.8 },
        Role::Hidden,
    );
    let pts = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.8, 0.8], [3, 3]);
    let wall = Wall {
        centre: DVec3::ZERO,
        normal: DVec3::Z,
        u_axis: DVec3::X,
        size: [1.0, 1.0],
        albedo: 0.7,
    };
    // The loader also puts the wall into the geometry: it must not disturb the maps.
    g.push_mesh(
        wall.triangles(),
        Material::Lambertian { albedo: 0.7 },
        Role::Wall,
    );
    for mode in [CaptureMode::Confocal, CaptureMode::Exhaustive] {
        let lasers = match mode {
            CaptureMode::Confocal => pts.clone(),
            _ => ScanPoints::new(vec![DVec3::new(0.3, -0.2, 0.0)], vec![DVec3::Z], None)
                .expect("laser"),
        };
        let job = RenderJob {
            geometry: g.clone(),
            wall,
            setup: CaptureSetup {
                mode,
                laser_origin: DVec3::new(0.0, -0.5, 1.5),
                sensor_origin: DVec3::new(0.0, -0.5, 1.5),
                lasers,
                sensors: pts.clone(),
                time: TimeAxis::from_ps(1024, 8.0, 0.0, PathTiming::ExcludeDeviceLegs),
            },
            gamma: Gamma::Map(vec![1.0; 9]),
            sensor: SensorModel::default(),
            settings: RenderSettings {
                method: Method::Deterministic {
                    max_solid_angle_sr: 1e-4,
                    max_footprint_bins: 4.0,
                },
                seed: 5,
                threads: 2,
                terms: Terms::default(),
                direct: false,
            },
        };
        let exact = render_with(
            &job,
            &RenderOptions {
                visibility: Visibility::ShadowRays,
            },
            &|_, _| {},
        )
        .expect("exact");
        let fast = render(&job, &|_, _| {}).expect("fast");
        let (a, b) = (
            exact.transient.steady_state(),
            fast.transient.steady_state(),
        );
        let mut worst = 0.0f64;
        for k in 0..a.len() {
            worst = worst.max((b[k] / a[k] - 1.0).abs());
        }
        let frac = fast.stats.depth_map_decisions as f64
            / (fast.stats.depth_map_decisions + fast.stats.shadow_rays) as f64;
        eprintln!(
            "{mode:?}: depth map vs shadow rays worst per-point total {:.4} %, {:.1} % of tests decided by the map \
             ({} rays instead of {}); {:.2} s vs {:.2} s",
            100.0 * worst,
            100.0 * frac,
            fast.stats.shadow_rays,
            exact.stats.shadow_rays,
            fast.stats.seconds,
            exact.stats.seconds
        );
        assert!(worst < 3e-3, "per-point totals differ by {worst}");
        assert!(frac > 0.5, "the map decides only {frac}");
        let num: f64 = exact
            .transient
            .data
            .iter()
            .zip(&fast.transient.data)
            .map(|(x, y)| ((x - y) as f64).powi(2))
            .sum();
        let den: f64 = exact
            .transient
            .data
            .iter()
            .map(|&x| (x as f64).powi(2))
            .sum();
        assert!(
            (num / den).sqrt() < 1e-2,
            "relative L2 {}",
            (num / den).sqrt()
        );
    }
}
