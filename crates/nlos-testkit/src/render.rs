//! Fixtures of the render tests (`crates/nlos-render/tests/render_*.rs`) and the
//! studies: a wall, Lambertian squares, scan points, a `RenderJob` builder, meshes from
//! `$NLOS_MESHES`, and the error metrics of BENCHMARKS.md's tables.

use glam::{DVec3, Vec3};
use nlos_core::{CaptureMode, PathTiming, ScanPoints, SensorModel, TimeAxis};
use nlos_render::*;

pub const RHO: f64 = 0.8;

pub fn gamma_geo() -> Gamma {
    Gamma::FromGeometry {
        photons_per_pulse: 1e12,
        detector_area_m2: 1e-4,
        spot_area_m2: 1e-4,
    }
}

/// Γ(s) of [`gamma_geo`] for [`job`]'s sensor origin and [`wall`]'s albedo (Eq. S14
/// evaluated independently of the renderer).
pub fn gamma_geo_at(s: DVec3) -> f64 {
    let d = DVec3::new(0.3, 0.0, 1.0);
    let sd = d - s;
    1e12 * (0.7 / std::f64::consts::PI).powi(2) * (sd.normalize().dot(DVec3::Z)) * 1e-4 * 1e-4
        / sd.length_squared()
}

pub fn det() -> Method {
    Method::Deterministic {
        max_solid_angle_sr: 1e-5,
        max_footprint_bins: 0.5,
    }
}

pub fn mc(spp: u64) -> Method {
    Method::MonteCarlo {
        samples_per_point: spp,
        max_bounces: 1,
    }
}

pub fn wall() -> Wall {
    Wall {
        centre: DVec3::ZERO,
        normal: DVec3::Z,
        u_axis: DVec3::X,
        size: [2.0, 2.0],
        albedo: 0.7,
    }
}

/// A square of side `a` centred at `c` with unit normal `n` (as two triangles).
pub fn square(c: DVec3, n: DVec3, a: f64) -> Vec<[Vec3; 3]> {
    let n = n.normalize();
    let u = if n.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let u = (u - n * u.dot(n)).normalize();
    let v = n.cross(u);
    let h = 0.5 * a;
    let p = |x: f64, y: f64| (c + u * x + v * y).as_vec3();
    let (p0, p1, p2, p3) = (p(-h, -h), p(h, -h), p(h, h), p(-h, h));
    vec![[p0, p1, p2], [p0, p2, p3]]
}

/// A square of side `a` centred at `c` with unit normal `n`, as k × k cells of two
/// triangles each.
pub fn tessellated_square(c: DVec3, n: DVec3, a: f64, k: usize) -> Vec<[Vec3; 3]> {
    let n = n.normalize();
    let u = if n.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let u = (u - n * u.dot(n)).normalize();
    let v = n.cross(u);
    let p = |i: usize, j: usize| {
        let (x, y) = (
            a * (i as f64 / k as f64 - 0.5),
            a * (j as f64 / k as f64 - 0.5),
        );
        (c + u * x + v * y).as_vec3()
    };
    let mut t = Vec::new();
    for i in 0..k {
        for j in 0..k {
            t.push([p(i, j), p(i + 1, j), p(i + 1, j + 1)]);
            t.push([p(i, j), p(i + 1, j + 1), p(i, j + 1)]);
        }
    }
    t
}

pub fn points(ps: &[DVec3]) -> ScanPoints {
    ScanPoints::new(ps.to_vec(), vec![DVec3::Z; ps.len()], None).expect("scan points")
}

/// A job with the given hidden geometry, laser and sensor points.
pub fn job(
    geometry: Geometry,
    mode: CaptureMode,
    lasers: &[DVec3],
    sensors: &[DVec3],
    time: TimeAxis,
    method: Method,
) -> RenderJob {
    RenderJob {
        geometry,
        wall: wall(),
        setup: CaptureSetup {
            mode,
            laser_origin: DVec3::new(-0.3, 0.1, 1.2),
            sensor_origin: DVec3::new(0.3, 0.0, 1.0),
            lasers: points(lasers),
            sensors: points(sensors),
            time,
        },
        gamma: gamma_geo(),
        sensor: SensorModel::default(),
        settings: RenderSettings {
            method,
            seed: 7,
            threads: 2,
            terms: Terms::default(),
            direct: false,
            sampling: Sampling::Independent,
        },
    }
}

pub fn lambert(tris: Vec<[Vec3; 3]>) -> Geometry {
    let mut g = Geometry::default();
    g.push_mesh(tris, Material::Lambertian { albedo: RHO }, Role::Hidden);
    g
}

/// A time axis of 4 ps bins placing `path` at bin coordinate 500.3.
pub fn axis_at(path: f64) -> TimeAxis {
    let bw = 4.0 * nlos_core::M_PER_PS;
    TimeAxis::new(1000, bw, path - 500.3 * bw, PathTiming::ExcludeDeviceLegs).expect("axis")
}

pub fn quiet(_: u64, _: u64) {}

pub fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

/// A mesh from `$NLOS_MESHES` or `../shared/meshes`; `None` (with the reason) when the
/// folder is absent, which is an error under CI.
pub fn mesh_file(name: &str) -> Option<std::path::PathBuf> {
    let dir = match std::env::var_os("NLOS_MESHES") {
        Some(d) => std::path::PathBuf::from(d),
        None => std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/meshes"),
    };
    let p = dir.join(name);
    if p.is_file() {
        Some(p)
    } else {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must have the mesh {}",
            p.display()
        );
        eprintln!("SKIPPED: mesh {} not found (set NLOS_MESHES)", p.display());
        None
    }
}

/// A mesh through the scene loader's own reader, scaled so its largest extent is `size`
/// m and its bounding-box centre is `centre`.
pub fn load(path: &std::path::Path, size: f64, centre: DVec3) -> Vec<[Vec3; 3]> {
    let tris = nlos_render::scene::load_mesh(path).expect("mesh");
    let (mut lo, mut hi) = (DVec3::splat(f64::MAX), DVec3::splat(f64::MIN));
    for t in &tris {
        for &v in t {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    let s = size / (hi - lo).max_element();
    let mid = (lo + hi) * 0.5;
    tris.iter()
        .map(|t| t.map(|v| ((v - mid) * s + centre).as_vec3()))
        .collect()
}

/// A tilted Lambertian square (0.5 m away) with a small Phong square in front of it, and a
/// row of `n` wall points 0.1 m apart: a scene with occlusion and a view-dependent BRDF
/// for the determinism and slicing tests.
pub fn two_squares_and_a_row(n: usize) -> (Geometry, Vec<DVec3>) {
    let mut g = lambert(square(
        DVec3::new(0.0, 0.0, 0.5),
        DVec3::new(0.2, 0.1, 1.0),
        0.3,
    ));
    g.push_mesh(
        square(DVec3::new(0.05, 0.0, 0.3), DVec3::Z, 0.1),
        Material::Phong {
            kd: 0.3,
            ks: 0.5,
            exponent: 10.0,
        },
        Role::Hidden,
    );
    let s = (0..n)
        .map(|i| DVec3::new(-0.3 + 0.1 * i as f64, 0.05, 0.0))
        .collect();
    (g, s)
}

/// RMS and worst relative error of the per-point totals of `a` against `reference`, over
/// the points holding more than 1e-3 of the brightest point's total.
pub fn per_point_errors(a: &nlos_core::Capture, reference: &nlos_core::Capture) -> (f64, f64) {
    let (ta, tr) = (a.steady_state(), reference.steady_state());
    let peak = tr.iter().cloned().fold(0.0f64, f64::max);
    let (mut e2, mut worst, mut n) = (0.0, 0.0f64, 0.0);
    for (x, r) in ta.iter().zip(&tr) {
        if *r > 1e-3 * peak {
            let e = x / r - 1.0;
            e2 += e * e;
            worst = worst.max(e.abs());
            n += 1.0;
        }
    }
    ((e2 / n).sqrt(), worst)
}

/// rel. L2 of `a` against `reference` after summing 8 bins (docs/mitransient.md's metric,
/// the equal-error tables of BENCHMARKS.md).
pub fn rel_l2_rebinned(a: &nlos_core::Capture, reference: &nlos_core::Capture) -> f64 {
    let bins = reference.time.bins;
    let rebin = |c: &nlos_core::Capture| -> Vec<f64> {
        c.data
            .chunks_exact(bins)
            .flat_map(|t| {
                t.chunks(8)
                    .map(|b| b.iter().map(|&v| v as f64).sum::<f64>())
            })
            .collect()
    };
    let (ra, rr) = (rebin(a), rebin(reference));
    let num: f64 = ra.iter().zip(&rr).map(|(x, y)| (x - y).powi(2)).sum();
    let den: f64 = rr.iter().map(|y| y * y).sum();
    (num / den).sqrt()
}
