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

use nlos_testkit::render::{load, mesh_file};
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
            surface_point(&tris, &mut rng)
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

/// A uniform random point on a random triangle of `tris`.
fn surface_point(tris: &[[glam::Vec3; 3]], rng: &mut impl Rng) -> DVec3 {
    let t = tris[(rng.next_u64() % tris.len() as u64) as usize];
    let (u, v) = (uniform(rng), uniform(rng));
    let (u, v) = if u + v > 1.0 {
        (1.0 - u, 1.0 - v)
    } else {
        (u, v)
    };
    t[0].as_dvec3() * (1.0 - u - v) + t[1].as_dvec3() * u + t[2].as_dvec3() * v
}

#[test]
fn wall_plane_visibility_matches_brute_force() {
    // The renderer's structure (the wall's triangles, 1e-5 m behind the plane z = 0, in a
    // BVH of their own that only segments reaching behind the plane traverse) against
    // brute-force tests over every triangle: hidden point ↔ wall point segments (the
    // integrators' queries, both directions), segments reaching behind the wall, and
    // closest hits (the Monte Carlo continuation) including ones that end on the wall.
    let Some(p) = mesh_file("spot.obj") else {
        return;
    };
    let mut tris = load(&p, 0.6, DVec3::new(0.0, 0.0, 0.45));
    let wall = Wall {
        centre: DVec3::ZERO,
        normal: DVec3::Z,
        u_axis: DVec3::X,
        size: [1.6, 1.6],
        albedo: 0.7,
    };
    // The wall twice, as a scene file compiles it (a Role::Wall mesh and the wall itself).
    tris.extend(wall.triangles());
    tris.extend(wall.triangles());
    let occ = Occluders::build_with_plane(&tris, wall.centre, wall.normal);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
    let wall_point = |rng: &mut rand_chacha::ChaCha8Rng| {
        DVec3::new(1.6 * uniform(rng) - 0.8, 1.6 * uniform(rng) - 0.8, 0.0)
    };
    let (mut blocked, mut blocked_by_wall, mut n) = (0, 0, 0);
    for i in 0..20_000 {
        let (a, b) = match i % 4 {
            0 => (
                surface_point(&tris[..tris.len() - 4], &mut rng),
                wall_point(&mut rng),
            ),
            1 => (
                wall_point(&mut rng),
                surface_point(&tris[..tris.len() - 4], &mut rng),
            ),
            // From behind the wall to points in front of it: the wall blocks these.
            2 => (
                DVec3::new(uniform(&mut rng) - 0.5, uniform(&mut rng) - 0.5, -0.3),
                surface_point(&tris[..tris.len() - 4], &mut rng),
            ),
            _ => (
                DVec3::new(
                    uniform(&mut rng) - 0.5,
                    uniform(&mut rng) - 0.5,
                    1.2 * uniform(&mut rng) - 0.2,
                ),
                DVec3::new(
                    uniform(&mut rng) - 0.5,
                    uniform(&mut rng) - 0.5,
                    1.2 * uniform(&mut rng) - 0.2,
                ),
            ),
        };
        let fast = occ.visible(a, b);
        assert_eq!(
            fast,
            occ.visible_brute_force(a, b),
            "segment {i}: {a} → {b}"
        );
        blocked += usize::from(!fast);
        blocked_by_wall += usize::from(!fast && i % 4 == 2);
        n += 1;
    }
    let mut wall_hits = 0;
    for i in 0..5_000 {
        let o = surface_point(&tris[..tris.len() - 4], &mut rng);
        let d = DVec3::new(
            uniform(&mut rng) - 0.5,
            uniform(&mut rng) - 0.5,
            uniform(&mut rng) - 0.6,
        )
        .normalize();
        let fast = occ.closest_hit(o, d, 1e-4);
        let slow = occ.closest_hit_brute_force(o, d, 1e-4);
        match (fast, slow) {
            (Some((fi, ft)), Some((si, st))) => {
                assert!((ft - st).abs() < 1e-6, "ray {i}: distance {ft} vs {st}");
                // Coincident triangles (the wall twice) may be reported either way.
                if fi != si {
                    assert!(
                        fi >= tris.len() - 4 && si >= tris.len() - 4,
                        "ray {i}: {fi} vs {si}"
                    );
                }
                wall_hits += usize::from(fi >= tris.len() - 4);
            }
            (x, y) => assert_eq!(x, y, "ray {i}"),
        }
    }
    eprintln!(
        "wall plane vs brute force: {n} segments agree, {blocked} blocked ({blocked_by_wall} by the wall); \
         5000 closest hits agree, {wall_hits} on the wall"
    );
    assert!(
        blocked > n / 10 && blocked < n * 9 / 10,
        "a meaningful mix ({blocked}/{n})"
    );
    assert!(
        blocked_by_wall > 3_000,
        "segments from behind are blocked ({blocked_by_wall})"
    );
    assert!(
        wall_hits > 500,
        "some continuation rays end on the wall ({wall_hits})"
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

/// The det-vs-MC scene: `mesh` fitted to 0.6 m at `centre`, a 4 × 4 confocal grid over
/// 0.8 m, 1024 bins of 8 ps, Γ = 1; `None` when the mesh is missing.
fn mesh_job(mesh: &str, centre: DVec3) -> Option<impl Fn(Method) -> RenderJob> {
    let p = mesh_file(mesh)?;
    let mut g = Geometry::default();
    g.push_mesh(
        load(&p, 0.6, centre),
        Material::Lambertian { albedo: 0.8 },
        Role::Hidden,
    );
    let pts = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.8, 0.8], [4, 4]);
    let time = TimeAxis::from_ps(1024, 8.0, 0.0, PathTiming::ExcludeDeviceLegs);
    Some(move |method| RenderJob {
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
            sampling: Sampling::Independent,
        },
    })
}

/// The fine deterministic render (2e-5 sr, 4-bin footprint) that Monte Carlo is tested against.
fn fine_deterministic(job: &impl Fn(Method) -> RenderJob) -> RenderOutput {
    render(
        &job(Method::Deterministic {
            max_solid_angle_sr: 2e-5,
            max_footprint_bins: 4.0,
        }),
        &|_, _| {},
    )
    .expect("det")
}

#[test]
fn stratified_monte_carlo_is_unbiased_less_noisy_and_knows_its_error() {
    // Sampling::Stratified against the deterministic Eq. S13 totals on spot (with
    // self-occlusion): per-point z-tests with the replicate standard errors, the actual
    // error far below that of independent samples at the same count, and the replicate
    // standard error predicting the actual error.
    let Some(job) = mesh_job("spot.obj", DVec3::new(0.0, 0.0, 0.7)) else {
        return;
    };
    let d = fine_deterministic(&job);
    let td = d.transient.steady_state();
    let mc = Method::MonteCarlo {
        samples_per_point: 4096,
        max_bounces: 1,
    };
    let mut rms = Vec::new();
    for sampling in [Sampling::Independent, Sampling::Stratified] {
        let opts = RenderOptions {
            sampling,
            ..Default::default()
        };
        let m = render_with(&job(mc), &opts, &|_, _| {}).expect("mc");
        let tm = m.transient.steady_state();
        let se = m.total_std_error.as_ref().expect("se");
        let (mut chi2, mut e2, mut s2) = (0.0, 0.0, 0.0);
        for k in 0..16 {
            let z = (tm[k] - td[k]) / se[k];
            chi2 += z * z;
            e2 += (tm[k] / td[k] - 1.0).powi(2);
            s2 += (se[k] / td[k]).powi(2);
            assert!(z.abs() < 5.0, "{sampling:?} point {k}: {z:.2} σ");
        }
        let (e, p) = ((e2 / 16.0f64).sqrt(), (s2 / 16.0f64).sqrt());
        eprintln!(
            "{sampling:?}: RMS per-point error {:.3} %, predicted {:.3} %, chi² {chi2:.1} over 16 points ({:.2} s)",
            100.0 * e,
            100.0 * p,
            m.stats.seconds
        );
        // χ² with 16 degrees of freedom: p < 0.001 above 39.3.
        assert!(chi2 < 39.3, "{sampling:?}: chi² {chi2}");
        assert!(
            e < 2.5 * p && e > 0.4 * p,
            "{sampling:?}: error {e} vs se {p}"
        );
        rms.push(e);
    }
    assert!(
        rms[1] < 0.5 * rms[0],
        "stratified {} vs independent {}",
        rms[1],
        rms[0]
    );
}

fn det_vs_mc(mesh: &str, centre: DVec3) {
    let Some(job) = mesh_job(mesh, centre) else {
        return;
    };
    let d = fine_deterministic(&job);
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
                sampling: Sampling::Independent,
            },
        };
        let exact = render_with(
            &job,
            &RenderOptions {
                visibility: Visibility::ShadowRays,
                ..Default::default()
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
