//! The nominal scene of the diagnosis tests, rendered once per test binary.
#![allow(dead_code)]

use nlos_diagnose::{BasisOptions, DiagnoseOptions, GeometryBasis, LocateOptions, Problem};
use std::sync::OnceLock;

/// Two Lambertian rectangles at 0.5 m and 0.7 m behind an 8 × 8 confocal scan, 256 bins
/// of 16 ps, a 24 ps Gaussian jitter (Eq. S20) and no bias in the nominal sensor.
pub const SCENE: &str = r#"{
  "wall": {"center": [0, 0, 0], "normal": [0, 0, 1], "u_axis": [1, 0, 0], "size_m": [2, 2], "albedo": 1},
  "capture": {"mode": "confocal", "laser_origin": [1.5, 0, 0.5], "sensor_origin": [1.5, 0, 0.5],
              "scan": {"type": "grid", "n": [8, 8], "size_m": [0.8, 0.8]}},
  "time": {"bins": 256, "bin_width": {"ps": 16}, "start": {"ps": 2800}, "path_timing": "exclude_device_legs"},
  "hidden": [
    {"name": "near", "shape": {"type": "rectangle", "size_m": [0.2, 0.2]}, "translation": [-0.15, 0.1, 0.5],
     "material": {"type": "lambertian", "albedo": 1}},
    {"name": "far", "shape": {"type": "rectangle", "size_m": [0.3, 0.15]}, "translation": [0.2, -0.1, 0.7],
     "material": {"type": "lambertian", "albedo": 1}}
  ],
  "sensor": {"jitter": {"sigma_ps": 24}},
  "render": {"threads": 2}
}"#;

/// A corner for inter-reflection: a 30 cm Lambertian square 0.6 m in front of the wall
/// facing it and a second one at right angles along its +x edge, open towards the wall
/// (the paths wall → one square → the other → wall); the same scan, time axis and
/// sensor as [`SCENE`].
pub const CORNER_SCENE: &str = r#"{
  "wall": {"center": [0, 0, 0], "normal": [0, 0, 1], "u_axis": [1, 0, 0], "size_m": [2, 2], "albedo": 1},
  "capture": {"mode": "confocal", "laser_origin": [1.5, 0, 0.5], "sensor_origin": [1.5, 0, 0.5],
              "scan": {"type": "grid", "n": [8, 8], "size_m": [0.8, 0.8]}},
  "time": {"bins": 256, "bin_width": {"ps": 16}, "start": {"ps": 2800}, "path_timing": "exclude_device_legs"},
  "hidden": [
    {"name": "back", "shape": {"type": "rectangle", "size_m": [0.3, 0.3]}, "translation": [0, 0, 0.6],
     "material": {"type": "lambertian", "albedo": 1}},
    {"name": "side", "shape": {"type": "rectangle", "size_m": [0.3, 0.3]},
     "rotation": {"axis": [0, 1, 0], "angle_deg": 90}, "translation": [0.15, 0, 0.45],
     "material": {"type": "lambertian", "albedo": 1}}
  ],
  "sensor": {"jitter": {"sigma_ps": 24}},
  "render": {"threads": 2}
}"#;

/// Photon counts in the brightest transient of the concealed captures.
pub const PHOTONS_MAX_POINT: f64 = 20_000.0;

pub struct Nominal {
    /// The problem with the rendered expectation as base (y is a placeholder) and the
    /// geometry components (cells of at most 10 cm, Phong lobes n = 4 … 64).
    pub problem: Problem,
    pub job: nlos_render::RenderJob,
    /// Scale that puts PHOTONS_MAX_POINT counts into the brightest transient.
    pub scale: f64,
}

/// Renders `scene` (the nominal) and its geometry components; the scale puts
/// PHOTONS_MAX_POINT counts into the brightest transient. Prints the components' cost.
fn build(scene: &str, opts: &BasisOptions) -> Nominal {
    let job = nlos_render::scene::parse_scene(scene, std::path::Path::new("."))
        .expect("test scene parses");
    build_job(job, opts)
}

fn build_job(job: nlos_render::RenderJob, opts: &BasisOptions) -> Nominal {
    let out = nlos_render::render(&job, &|_, _| {}).expect("render");
    let t = std::time::Instant::now();
    let basis = GeometryBasis::render(&job, opts, &|_, _| {}).expect("basis");
    eprintln!(
        "geometry components: {} cells, {} lobes, higher bounces {}: {:.1} s",
        basis.cells.len(),
        basis.lobes.len(),
        basis.higher.is_some(),
        t.elapsed().as_secs_f64()
    );
    let problem = Problem::from_captures(&out.expected, &out.expected)
        .and_then(|p| p.with_geometry(basis))
        .expect("problem");
    let max_row = problem
        .base
        .chunks_exact(problem.bins)
        .map(|r| r.iter().sum::<f64>())
        .fold(0.0, f64::max);
    Nominal {
        scale: PHOTONS_MAX_POINT / max_row,
        problem,
        job,
    }
}

/// [`SCENE`] with every hidden triangle bisected until its edges are at most 2 cm
/// (a fine mesh, like the facets read off a reconstruction), and its components.
pub fn fine() -> &'static Nominal {
    static N: OnceLock<Nominal> = OnceLock::new();
    N.get_or_init(|| {
        let mut job = nlos_render::scene::parse_scene(SCENE, std::path::Path::new("."))
            .expect("test scene parses");
        let g0 = job.geometry.clone();
        job.geometry = nlos_render::Geometry {
            materials: g0.materials.clone(),
            ..Default::default()
        };
        for (i, t) in g0.triangles.iter().enumerate() {
            let mut pieces = Vec::new();
            if g0.role[i] == nlos_render::Role::Hidden {
                nlos_diagnose::geometry::split(t.map(|v| v.as_dvec3()), 0.02, &mut pieces);
            } else {
                pieces.push(t.map(|v| v.as_dvec3()));
            }
            for q in pieces {
                job.geometry.triangles.push(q.map(|v| v.as_vec3()));
                job.geometry.material.push(g0.material[i]);
                job.geometry.role.push(g0.role[i]);
            }
        }
        build_job(job, &BasisOptions::default())
    })
}

pub fn nominal() -> &'static Nominal {
    static N: OnceLock<Nominal> = OnceLock::new();
    N.get_or_init(|| build(SCENE, &BasisOptions::default()))
}

/// The corner scene's single-bounce render as the nominal, with the higher-bounce part
/// (Monte Carlo, 16384 samples per point, seed 0) and cells of at most 25 cm as the
/// geometry components (no Phong lobes).
pub fn corner() -> &'static Nominal {
    static N: OnceLock<Nominal> = OnceLock::new();
    N.get_or_init(|| {
        let opts = BasisOptions {
            cell_size_m: 0.25,
            lobe_exponents: vec![],
            interreflection_samples: Some(16384),
        };
        build(CORNER_SCENE, &opts)
    })
}

/// The nominal problem with measured counts `y`.
pub fn with_counts(y: Vec<f64>) -> Problem {
    let mut p = nominal().problem.clone();
    p.y = y;
    p
}

/// Default diagnosis options with `bootstrap` draws for the region threshold.
pub fn opts(bootstrap: usize) -> DiagnoseOptions {
    DiagnoseOptions {
        locate: LocateOptions {
            bootstrap,
            ..Default::default()
        },
        ..Default::default()
    }
}
