//! The surface fit's forward model against the renderer (Eq. S13 with the sensor of
//! Eq. S18–S21), and its gradient against finite differences.

#![allow(clippy::unwrap_used)] // test helpers: a panic is how a test fails

use glam::DVec3;
use nlos_core::{Capture, CaptureMode, JitterModel, PathTiming, ScanPoints, SensorModel, TimeAxis};
use nlos_fit::surface::model::Tolerance;
use nlos_fit::surface::{
    evaluate, expected_counts, HeightField, Instrument, Problem, SurfaceMaterial,
};
use nlos_fit::WallFrame;
use nlos_render::{
    CaptureSetup, Gamma, Geometry, Material, Method, RenderJob, RenderSettings, Role, Sampling,
    Terms, Wall,
};

fn wall() -> Wall {
    Wall {
        centre: DVec3::ZERO,
        normal: DVec3::Z,
        u_axis: DVec3::X,
        size: [2.0, 2.0],
        albedo: 0.8,
    }
}

/// A wavy 6 × 5-cell height field around 0.5 m with varying albedo, over the frame of `cap`.
fn field(frame: WallFrame) -> HeightField {
    let mut hf = HeightField::flat(frame, 6, 5, -0.15, -0.12, 0.05, 0.05, 0.5, 0.7);
    for n in 0..hf.n_nodes() {
        let p = hf.node_pos(n);
        hf.depth[n] = 0.5 + 0.04 * (7.0 * p.x).sin() + 0.03 * (5.0 * p.y + 0.3).cos() + 0.2 * p.x;
    }
    for c in 0..hf.n_cells() {
        hf.albedo[c] = 0.3 + 0.6 * ((c * 7) % 11) as f64 / 10.0;
    }
    hf
}

fn capture(mode: CaptureMode, time: TimeAxis) -> Capture {
    let grid = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.6, 0.6], [4, 4]);
    let (lasers, sensors) = match mode {
        CaptureMode::SingleLaser => (
            ScanPoints::new(vec![DVec3::new(0.05, -0.02, 0.0)], vec![DVec3::Z], None).unwrap(),
            grid,
        ),
        _ => (grid.clone(), grid),
    };
    Capture::zeros(
        mode,
        DVec3::new(1.2, 0.1, 0.6),
        DVec3::new(1.2, -0.1, 0.6),
        lasers,
        sensors,
        time,
    )
    .unwrap()
}

/// The renderer's material for the fit's: a Lambertian surface, or the corner-cube sheet
/// (`Material::CornerCube`) for the fit's retroreflector.
fn render_material(m: SurfaceMaterial, albedo: f64) -> Material {
    match m {
        SurfaceMaterial::Lambertian => Material::Lambertian { albedo },
        SurfaceMaterial::Retroreflector { beam_radius_m } => Material::CornerCube {
            albedo,
            beam_radius_m,
        },
    }
}

/// The materials both tests run on: a beam of 0.25 m reaches only some of the
/// single-laser capture's sensor points (0.05–0.45 m from the laser spot).
const MATERIALS: [SurfaceMaterial; 2] = [
    SurfaceMaterial::Lambertian,
    SurfaceMaterial::Retroreflector {
        beam_radius_m: 0.25,
    },
];

fn render(
    cap: &Capture,
    hf: &HeightField,
    material: SurfaceMaterial,
    sensor: SensorModel,
    method: Method,
) -> Capture {
    let (v, f, a) = hf.world_mesh();
    let mut geometry = Geometry::default();
    for (t, &alb) in f.iter().zip(&a) {
        geometry.push_mesh(
            vec![t.map(|i| v[i].as_vec3())],
            render_material(material, alb),
            Role::Hidden,
        );
    }
    let job = RenderJob {
        geometry,
        wall: wall(),
        setup: CaptureSetup {
            mode: cap.mode,
            laser_origin: cap.laser_origin,
            sensor_origin: cap.sensor_origin,
            lasers: cap.lasers.clone(),
            sensors: cap.sensors.clone(),
            time: cap.time,
        },
        gamma: Gamma::Map(vec![1.0; cap.sensors.len()]),
        sensor,
        settings: RenderSettings {
            method,
            seed: 0,
            threads: 2,
            terms: Terms {
                visibility: false,
                ..Terms::default()
            },
            direct: false,
            sampling: Sampling::Independent,
        },
    };
    nlos_render::render(&job, &|_, _| {}).unwrap().expected
}

/// The same triangles as the renderer sees them (f32 vertices).
fn f32_field(hf: &HeightField) -> HeightField {
    let mut h = hf.clone();
    for n in 0..h.n_nodes() {
        let w = hf.frame.to_world(hf.node_pos(n)).as_vec3().as_dvec3();
        let back = hf.frame.to_wall(w);
        h.depth[n] = back.z;
    }
    h
}

#[test]
fn forward_model_is_the_renderers_deterministic_integrator_without_visibility() {
    let jit = JitterModel::from_bins(30.0, 3.0, 12.0, 0.05, 1.5, 4.0);
    let sensor = SensorModel {
        jitter: Some(jit),
        bias: 0.02,
        poisson: false,
        seed: 0,
    };
    // Unsubdivided triangles, the renderer's default tolerances, and fine ones.
    let tols = [(1e9, 1e9), (1e-3, 8.0), (2e-4, 0.5)];
    for (material, (mode, (sa, fp))) in MATERIALS.into_iter().flat_map(|mat| {
        [CaptureMode::Confocal, CaptureMode::SingleLaser]
            .into_iter()
            .flat_map(move |m| tols.map(move |t| (mat, (m, t))))
    }) {
        let time = TimeAxis::from_ps(600, 16.0, 2500.0, PathTiming::ExcludeDeviceLegs);
        let cap = capture(mode, time);
        let frame = WallFrame::from_capture(&cap).unwrap();
        let hf = field(frame);
        let hf32 = f32_field(&hf);
        let method = Method::Deterministic {
            max_solid_angle_sr: sa,
            max_footprint_bins: fp,
        };
        let want = render(&cap, &hf, material, sensor.clone(), method);
        let mut prob =
            Problem::from_capture(&cap, [0, 600], vec![1.0; cap.n_transients()]).unwrap();
        prob.tolerance = Tolerance {
            max_solid_angle_sr: sa,
            max_footprint_bins: fp,
        };
        let inst = Instrument {
            scale: 1.0,
            t0_m: 0.0,
            bias: 0.02,
            kernel: jit.kernel(16.0),
        };
        let got = expected_counts(&prob, &hf32, material, &inst);
        let (mut num, mut den, mut worst) = (0.0, 0.0, 0.0f64);
        for (g, w) in got.iter().zip(&want.data) {
            let w = *w as f64;
            num += (g - w).powi(2);
            den += w * w;
            worst = worst.max((g - w).abs() / (w.abs() + 1e-3));
        }
        let rel = (num / den).sqrt();
        assert!(want.total() > 1.0, "{mode:?}: nothing rendered");
        eprintln!(
            "{material:?} {mode:?} {sa} sr {fp} bins: rel L2 {rel:e}, worst {worst:e}, total {}",
            want.total()
        );
        assert!(
            rel < 1e-6 && worst < 1e-5,
            "{material:?} {mode:?} {sa} {fp}: rel L2 {rel:e}, worst {worst:e}"
        );
        if mode == CaptureMode::SingleLaser && material != SurfaceMaterial::Lambertian {
            // The beam's edge: sensor points beyond 0.25 m of the laser spot get nothing.
            let l = cap.lasers.points[0];
            let (mut lit, mut dark) = (0, 0);
            for (k, s) in cap.sensors.points.iter().enumerate() {
                let t: f64 = want.transient(k).iter().map(|&v| f64::from(v) - 0.02).sum();
                if (*s - l).length() > 0.25 {
                    assert!(t.abs() < 1e-3, "sensor {k} outside the beam: {t}");
                    dark += 1;
                } else {
                    lit += 1;
                }
            }
            assert!(lit > 0 && dark > 0, "{lit} lit, {dark} dark");
        }
    }
}

#[test]
fn gradient_matches_finite_differences() {
    for m in MATERIALS {
        gradient_case(m);
    }
}

fn gradient_case(m: SurfaceMaterial) {
    let time = TimeAxis::from_ps(400, 16.0, 2800.0, PathTiming::ExcludeDeviceLegs);
    let mut cap = capture(CaptureMode::Confocal, time);
    let frame = WallFrame::from_capture(&cap).unwrap();
    let hf = field(frame);
    let jit = JitterModel::from_bins(20.0, 2.5, 8.0, 0.05, 1.0, 16.0);
    let inst = Instrument {
        scale: 2e4,
        t0_m: 0.003,
        bias: 0.5,
        kernel: jit.kernel(16.0),
    };
    // "Counts": the model of a perturbed field, so the gradient is far from zero.
    let mut other = hf.clone();
    other
        .depth
        .iter_mut()
        .enumerate()
        .for_each(|(i, z)| *z += 0.004 * ((i % 3) as f64 - 1.0));
    let prob0 = Problem::from_capture(&cap, [0, 400], vec![1.0; 16]).unwrap();
    let mu = expected_counts(&prob0, &other, m, &inst);
    cap.data = mu.iter().map(|&m| m.round() as f32).collect();
    let prob = Problem::from_capture(&cap, [30, 380], vec![1.0; 16]).unwrap();
    let e = evaluate(&prob, &hf, m, &inst, true);
    let gz = e.grad_depth.unwrap();
    let ga = e.grad_albedo.unwrap();
    let nll = |hf: &HeightField, inst: &Instrument| evaluate(&prob, hf, m, inst, false).nll;
    let tol = |a: f64, b: f64| (a - b).abs() <= 2e-4 * a.abs().max(b.abs()) + 1e-6;
    for n in [0usize, 9, 17, 23, 41] {
        let h = 1e-6;
        let (mut p, mut q) = (hf.clone(), hf.clone());
        p.depth[n] += h;
        q.depth[n] -= h;
        let fd = (nll(&p, &inst) - nll(&q, &inst)) / (2.0 * h);
        assert!(tol(gz[n], fd), "depth {n}: {} vs {fd}", gz[n]);
    }
    for c in [0usize, 7, 29] {
        let h = 1e-6;
        let (mut p, mut q) = (hf.clone(), hf.clone());
        p.albedo[c] += h;
        q.albedo[c] -= h;
        let fd = (nll(&p, &inst) - nll(&q, &inst)) / (2.0 * h);
        assert!(tol(ga[c], fd), "albedo {c}: {} vs {fd}", ga[c]);
    }
    let h = 1e-7;
    let fd_t0 = (nll(
        &hf,
        &Instrument {
            t0_m: inst.t0_m + h,
            ..inst.clone()
        },
    ) - nll(
        &hf,
        &Instrument {
            t0_m: inst.t0_m - h,
            ..inst.clone()
        },
    )) / (2.0 * h);
    assert!(tol(e.grad_t0, fd_t0), "t0: {} vs {fd_t0}", e.grad_t0);
    let fd_k = (nll(
        &hf,
        &Instrument {
            scale: inst.scale * (1.0 + 1e-6),
            ..inst.clone()
        },
    ) - nll(
        &hf,
        &Instrument {
            scale: inst.scale * (1.0 - 1e-6),
            ..inst.clone()
        },
    )) / (2e-6 * inst.scale);
    assert!(tol(e.grad_scale, fd_k), "K: {} vs {fd_k}", e.grad_scale);
    let fd_b = (nll(
        &hf,
        &Instrument {
            bias: inst.bias + 1e-6,
            ..inst.clone()
        },
    ) - nll(
        &hf,
        &Instrument {
            bias: inst.bias - 1e-6,
            ..inst.clone()
        },
    )) / 2e-6;
    assert!(tol(e.grad_bias, fd_b), "b: {} vs {fd_b}", e.grad_bias);
}

#[test]
fn pooled_time_problem_is_the_sum_of_the_fine_bins() {
    // The coarse levels' problem (bins pooled by 2 and 4): with a Dirac response its model
    // is the fine model summed over each group of bins, and its counts the fine counts
    // summed, so the coarse likelihood is the fine one's at the pooled resolution.
    let time = TimeAxis::from_ps(400, 16.0, 2800.0, PathTiming::ExcludeDeviceLegs);
    let mut cap = capture(CaptureMode::Confocal, time);
    cap.data = (0..cap.data.len()).map(|i| (i % 7) as f32).collect();
    let frame = WallFrame::from_capture(&cap).unwrap();
    let hf = field(frame);
    let mut fine = Problem::from_capture(&cap, [40, 360], vec![1.0; 16]).unwrap();
    // Unsubdivided triangles: the footprint tolerance is in bins, which pooling widens.
    fine.tolerance = Tolerance {
        max_solid_angle_sr: 1e9,
        max_footprint_bins: 1e9,
    };
    let inst = Instrument::new(3.0, 0.002, 0.0, None, fine.bin_m);
    let mu = expected_counts(&fine, &hf, SurfaceMaterial::Lambertian, &inst);
    assert!(mu.iter().sum::<f64>() > 1.0);
    for f in [2usize, 4] {
        let p = fine.pooled_time(f);
        assert_eq!((p.bins, p.window), (400 / f, [40 / f, 360 / f]));
        let coarse_inst = Instrument::new(3.0, 0.002, 0.0, None, p.bin_m);
        let got = expected_counts(&p, &hf, SurfaceMaterial::Lambertian, &coarse_inst);
        for k in 0..16 {
            for b in 0..p.bins {
                let want: f64 = mu[k * 400 + b * f..k * 400 + (b + 1) * f].iter().sum();
                let c: f64 = fine.counts[k * 400 + b * f..k * 400 + (b + 1) * f]
                    .iter()
                    .sum();
                let g = got[k * p.bins + b];
                assert!(
                    (g - want).abs() <= 1e-9 * want.abs().max(1e-6),
                    "f {f} k {k} b {b}: {g} vs {want}"
                );
                assert_eq!(p.counts[k * p.bins + b], c);
            }
        }
    }
}
