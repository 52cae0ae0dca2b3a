//! Every scene in scenes/ loads, and compiles to what its description says.
#![allow(clippy::unwrap_used)]

use glam::DVec3;
use nlos_core::{CaptureMode, PathTiming, M_PER_PS};
use nlos_render::scene::load_scene;
use nlos_render::{Gamma, Material, Method, Role};
use nlos_testkit::scene::scenes_dir;

fn load(name: &str) -> nlos_render::RenderJob {
    let p = scenes_dir().join(name);
    load_scene(&p).unwrap_or_else(|e| panic!("{e}"))
}

fn hidden_vertices(job: &nlos_render::RenderJob) -> Vec<DVec3> {
    job.geometry
        .triangles
        .iter()
        .zip(&job.geometry.role)
        .filter(|(_, r)| **r == Role::Hidden)
        .flat_map(|(t, _)| t.iter().map(|v| v.as_dvec3()))
        .collect()
}

fn bbox(v: &[DVec3]) -> (DVec3, DVec3) {
    v.iter()
        .fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(*p), hi.max(*p))
        })
}

#[test]
fn every_shipped_scene_parses() {
    let mut n = 0;
    for entry in std::fs::read_dir(scenes_dir()).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().is_some_and(|e| e == "json") {
            let job = load_scene(&p).unwrap_or_else(|e| panic!("{e}"));
            // The wall is always in the geometry, last, as two blocking triangles.
            let walls = job
                .geometry
                .role
                .iter()
                .filter(|r| **r == Role::Wall)
                .count();
            assert_eq!(walls, 2, "{}", p.display());
            assert_eq!(*job.geometry.role.last().unwrap(), Role::Wall);
            assert!(job.geometry.role.contains(&Role::Hidden), "{}", p.display());
            n += 1;
        }
    }
    assert!(n >= 7, "only {n} scenes found");
}

#[test]
fn bunny_is_the_supplement_scene() {
    let job = load("bunny.json");
    let s = &job.setup;
    assert_eq!(s.mode, CaptureMode::Confocal);
    assert_eq!(s.sensors.grid, Some([64, 64]));
    assert_eq!(s.lasers, s.sensors);
    assert_eq!(s.time.bins, 2048);
    assert!((s.time.bin_width_ps() - 4.0).abs() < 1e-9);
    assert_eq!(s.time.t_start_m, 0.0);
    assert_eq!(s.time.timing, PathTiming::ExcludeDeviceLegs);
    assert_eq!(job.wall.size, [2.0, 2.0]);
    assert_eq!(job.geometry.triangles.len(), 69_451 + 2);
    assert_eq!(
        job.geometry.materials[0],
        Material::Lambertian { albedo: 1.0 }
    );
    assert!(matches!(job.settings.method, Method::Deterministic { .. }));
    let j = job.sensor.jitter.unwrap();
    assert_eq!(j.sigma_ps, 60.0);
    assert!(job.sensor.bias > 0.0);
    match job.gamma {
        Gamma::FromGeometry {
            photons_per_pulse, ..
        } => assert_eq!(photons_per_pulse, 1e14),
        ref g => panic!("{g:?}"),
    }

    // 0.6 m largest extent, bounding-box centre 0.5 m in front of the wall.
    let v = hidden_vertices(&job);
    let (lo, hi) = bbox(&v);
    assert!(
        ((hi - lo).max_element() - 0.6).abs() < 1e-5,
        "{:?}",
        hi - lo
    );
    assert!(((lo + hi) * 0.5 - DVec3::new(0.0, 0.0, 0.5)).length() < 1e-5);
    assert!(lo.z > 0.2, "the bunny must stay clear of the wall");

    // Every wall-to-bunny-to-wall path (the conservative bound: any vertex, no
    // visibility) fits in the window: the signal lands inside the 2048 bins.
    let corners: Vec<DVec3> = [0, 63, 64 * 63, 64 * 64 - 1, 32 * 64 + 32]
        .iter()
        .map(|&k| s.sensors.points[k])
        .collect();
    let mut max_path: f64 = 0.0;
    let mut min_path = f64::INFINITY;
    for c in &corners {
        for p in &v {
            let d = 2.0 * (*p - *c).length();
            max_path = max_path.max(d);
            min_path = min_path.min(d);
        }
    }
    let last_bin = s.time.bin_coord(max_path);
    let first_bin = s.time.bin_coord(min_path);
    assert!(
        first_bin > 100.0 && last_bin < 1900.0,
        "signal in bins {first_bin}..{last_bin}"
    );
}

#[test]
fn bunny_gamma_gives_realistic_counts() {
    // Γ(s) of Eq. S14 at the wall centre: N_o (ρ/π)² cos(ω_s→d, n_s) A_d A_s / |s−d|².
    let job = load("bunny.json");
    let Gamma::FromGeometry {
        photons_per_pulse,
        detector_area_m2,
        spot_area_m2,
    } = job.gamma
    else {
        panic!()
    };
    let s = job.wall.centre;
    let sd = job.setup.sensor_origin - s;
    let rho = job.wall.albedo;
    let g = photons_per_pulse
        * (rho / std::f64::consts::PI).powi(2)
        * (sd.normalize().dot(job.wall.normal))
        * detector_area_m2
        * spot_area_m2
        / sd.length_squared();
    // With ∫ f g dA ≈ 0.05–0.8 sr/m² for the bunny this is 1e2–1e4 photons per transient.
    assert!((1e3..1e4).contains(&g), "Γ(centre) = {g}");
}

#[test]
fn small_scenes_compile_as_described() {
    let patch = load("patch.json");
    assert_eq!(patch.geometry.triangles.len(), 2 + 2);
    assert_eq!(patch.gamma, Gamma::Map(vec![1.0; 256]));
    for t in &patch.geometry.triangles[..2] {
        for v in t {
            assert!(
                (v.z - 0.5).abs() < 1e-6 && v.x.abs() <= 0.05 + 1e-6 && v.y.abs() <= 0.05 + 1e-6
            );
        }
    }
    assert_eq!(patch.sensor, nlos_core::SensorModel::default());

    let occ = load("occluder.json");
    assert_eq!(occ.geometry.materials.len(), 3);
    assert_eq!(occ.geometry.triangles.len(), 2 * 16 + 2 + 2);

    let nc = load("nonconfocal.json");
    assert_eq!(nc.setup.mode, CaptureMode::SingleLaser);
    assert_eq!(nc.setup.lasers.len(), 1);
    assert_eq!(nc.setup.sensors.len(), 41);
    assert_eq!(nc.setup.time.timing, PathTiming::IncludeDeviceLegs);
    assert!((nc.setup.time.t_start_m - 3.0).abs() < 1e-12);
    assert!(matches!(nc.geometry.materials[1], Material::Phong { .. }));
    // Device legs + hidden legs of the nearest and farthest points land inside the window.
    let o = nc.setup.laser_origin;
    let d = nc.setup.sensor_origin;
    let l = nc.setup.lasers.points[0];
    let v = hidden_vertices(&nc);
    for s in &nc.setup.sensors.points {
        for p in &v {
            let path =
                (l - o).length() + (*p - l).length() + (*s - *p).length() + (d - *s).length();
            let b = nc.setup.time.bin_coord(path);
            assert!(b > 0.0 && b < 2048.0, "bin {b}");
        }
    }

    let circ = load("circles.json");
    assert_eq!(circ.setup.sensors.len(), 8 * 32);
    assert!(circ.sensor.poisson);
    assert!(matches!(
        circ.geometry.materials[0],
        Material::Retroreflective { .. }
    ));

    let ex = load("exhaustive_small.json");
    assert_eq!(ex.setup.mode, CaptureMode::Exhaustive);
    assert_eq!((ex.setup.lasers.len(), ex.setup.sensors.len()), (16, 16));
    assert_eq!(
        nlos_core::Capture::transient_count(ex.setup.mode, &ex.setup.lasers, &ex.setup.sensors),
        256
    );
    assert!((ex.setup.time.bin_width_m - 0.0024).abs() < 1e-15);
    assert!((ex.setup.time.bin_width_ps() - 0.0024 / M_PER_PS).abs() < 1e-9);

    let spot = load("spot_gltf.json");
    assert_eq!(spot.geometry.triangles.len(), 5856 + 2);
    assert!(spot.settings.terms.interreflection);
    assert_eq!(
        spot.settings.method,
        Method::MonteCarlo {
            samples_per_point: 1024,
            max_bounces: 2
        }
    );
    assert_eq!(spot.settings.seed, 3);
}
