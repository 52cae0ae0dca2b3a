//! Experiment: render a tilted checkerboard plane, Poisson-sample it, fit the surface.
//! cargo run --release -p nlos-fit --example surface_fit -- [photons] [grid] [cells]
#![allow(clippy::unwrap_used)] // a study: a panic is how it stops
use glam::DVec3;
use nlos_core::{CaptureMode, JitterModel, PathTiming, ScanPoints, SensorModel, TimeAxis};
use nlos_fit::surface::{fit_surface, init, FitSettings, Instrument, LambdaChoice, Problem};
use nlos_fit::{reconstruct, Method, ReconParams, WallFrame};
use nlos_render::{
    CaptureSetup, Gamma, Geometry, Material, RenderJob, RenderSettings, Role, Sampling, Terms, Wall,
};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let photons: f64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1e4);
    let grid: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(32);
    let cells: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(24);
    // Checkerboard plane: 0.4 m, tilted 20 deg about y, centre at depth 0.5.
    let tilt = 20f64.to_radians();
    let (cu, cn) = (
        DVec3::new(tilt.cos(), 0.0, tilt.sin()),
        DVec3::new(-tilt.sin(), 0.0, tilt.cos()),
    );
    let centre = DVec3::new(0.0, 0.0, 0.5);
    let side = 0.4;
    let n = 16;
    let mut g = Geometry::default();
    for i in 0..n {
        for j in 0..n {
            let a = -side / 2.0 + side * i as f64 / n as f64;
            let b = -side / 2.0 + side * j as f64 / n as f64;
            let h = side / n as f64;
            let p = |x: f64, y: f64| (centre + cu * x + DVec3::Y * y).as_vec3();
            let alb = if ((i / 4) + (j / 4_usize)).is_multiple_of(2) {
                0.9
            } else {
                0.2
            };
            g.push_mesh(
                vec![
                    [p(a, b), p(a + h, b), p(a + h, b + h)],
                    [p(a, b), p(a + h, b + h), p(a, b + h)],
                ],
                Material::Lambertian { albedo: alb },
                Role::Hidden,
            );
        }
    }
    let _ = cn;
    let scan = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.6, 0.6], [grid, grid]);
    let time = TimeAxis::from_ps(400, 8.0, 2600.0, PathTiming::ExcludeDeviceLegs);
    let jit = JitterModel::gaussian(40.0);
    let job = RenderJob {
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
            laser_origin: DVec3::new(1.0, 0.0, 0.8),
            sensor_origin: DVec3::new(1.0, 0.0, 0.8),
            lasers: scan.clone(),
            sensors: scan,
            time,
        },
        gamma: Gamma::Map(vec![1.0; grid * grid]),
        sensor: SensorModel {
            jitter: Some(jit),
            bias: 0.0,
            poisson: false,
            seed: 3,
        },
        settings: RenderSettings {
            method: nlos_render::Method::Deterministic {
                max_solid_angle_sr: 1e-3,
                max_footprint_bins: 8.0,
            },
            seed: 0,
            threads: 0,
            terms: Terms::default(),
            direct: false,
            sampling: Sampling::Independent,
        },
    };
    let t = std::time::Instant::now();
    let out = nlos_render::render(&job, &|_, _| {}).unwrap();
    eprintln!("render {:.1} s", t.elapsed().as_secs_f64());
    // Scale to `photons` per transient on average, bias 0.5 % of the peak bin, Poisson.
    let mut cap = out.transient.clone();
    let mean_total = cap.total() / cap.n_transients() as f64;
    let k = photons / mean_total;
    let sensor = SensorModel {
        jitter: Some(jit),
        bias: 0.0,
        poisson: true,
        seed: 5,
    };
    cap.data.iter_mut().for_each(|v| *v *= k as f32);
    sensor.apply_expected(&mut cap);
    let peak = cap.data.iter().cloned().fold(0.0f32, f32::max) as f64;
    let bias = 0.002 * peak;
    cap.data.iter_mut().for_each(|v| *v += bias as f32);
    let counts = sensor.sample_counts(&cap);
    eprintln!("photons/transient {photons}, bias {bias:.3}/bin, peak {peak:.1}");
    // Start: LCT.
    let frame = WallFrame::from_capture(&counts).unwrap();
    let params = ReconParams {
        resolution: [grid, grid, 64],
        ..ReconParams::default()
    };
    let vol = reconstruct(&counts, Method::Lct, &params, &|_, _| {}).unwrap();
    let start = init::from_volume(&vol, frame, cells, cells, 0.2);
    let truth_depth = |x: f64| 0.5 + x * tilt.tan();
    let depth_err = |hf: &nlos_fit::surface::HeightField| {
        let mut s = 0.0;
        let mut m = 0.0;
        for i in 0..hf.nx {
            for j in 0..hf.ny {
                let x = hf.x0 + (i as f64 + 0.5) * hf.dx;
                let y = hf.y0 + (j as f64 + 0.5) * hf.dy;
                // inside the plane's footprint
                if (x / tilt.cos()).abs() < 0.18 && y.abs() < 0.18 {
                    let c = hf.cell_triangles(i * hf.ny + j)[0];
                    let z = (hf.depth[c[0]] + hf.depth[c[1]] + hf.depth[c[2]]) / 3.0;
                    s += (z - truth_depth(x)).powi(2);
                    m += 1.0;
                }
            }
        }
        (s / m).sqrt()
    };
    eprintln!("LCT start depth RMSE {:.2} mm", 1e3 * depth_err(&start));
    let prob = Problem::from_capture(&counts, [0, 400], vec![1.0; grid * grid]).unwrap();
    let inst = Instrument::new(
        1.0,
        0.0,
        bias * 0.5,
        Some(&JitterModel::gaussian(55.0)),
        prob.bin_m,
    );
    // Initial scale: totals.
    let mut start = start;
    {
        let mu = nlos_fit::surface::expected_counts(
            &prob,
            &start,
            nlos_fit::surface::SurfaceMaterial::Lambertian,
            &Instrument {
                bias: 0.0,
                ..inst.clone()
            },
        );
        let sm: f64 = mu.iter().sum();
        let sy: f64 = counts.data.iter().map(|&v| v as f64).sum::<f64>()
            - inst.bias * counts.data.len() as f64;
        let f = sy / sm;
        start.albedo.iter_mut().for_each(|a| *a *= f);
    }
    // The truth as a height field on the fit's grid: the plane over its footprint, the
    // checker albedo by coverage (16 x 16 sub-samples per cell), k-scaled.
    let mut truth = start.clone();
    for n in 0..truth.n_nodes() {
        let p = truth.node_pos(n);
        truth.depth[n] = truth_depth(p.x);
    }
    for i in 0..truth.nx {
        for j in 0..truth.ny {
            let mut acc = 0.0;
            for a in 0..16 {
                for b in 0..16 {
                    let x = truth.x0 + (i as f64 + (a as f64 + 0.5) / 16.0) * truth.dx;
                    let y = truth.y0 + (j as f64 + (b as f64 + 0.5) / 16.0) * truth.dy;
                    let u = x / tilt.cos();
                    if u.abs() < side / 2.0 && y.abs() < side / 2.0 {
                        let ii = ((u + side / 2.0) / side * n as f64) as usize;
                        let jj = ((y + side / 2.0) / side * n as f64) as usize;
                        acc += if ((ii / 4) + (jj / 4)).is_multiple_of(2) {
                            0.9
                        } else {
                            0.2
                        };
                    }
                }
            }
            // Area of the tilted surface over the cell: 1/cos.
            truth.albedo[i * truth.ny + j] = (acc / 256.0 * k).max(1e-9 * k);
        }
    }
    {
        let tinst = Instrument::new(1.0, 0.0, bias, Some(&jit), prob.bin_m);
        let e = nlos_fit::surface::evaluate(
            &prob,
            &truth,
            nlos_fit::surface::SurfaceMaterial::Lambertian,
            &tinst,
            false,
        );
        // The renderer's own expectation.
        let mut dev = 0.0;
        let mut edev = 0.0;
        for (m, y) in cap.data.iter().zip(&counts.data) {
            let (m, y) = (*m as f64, *y as f64);
            dev += 2.0 * (if y > 0.0 { y * (y / m).ln() } else { 0.0 } - (y - m));
            edev += nlos_fit::surface::solve::expected_deviance(m);
        }
        eprintln!("truth: renderer's mu deviance ratio {:.4}; fit model at the truth field: deviance {:.0}, ratio {:.4}", dev / edev, e.deviance, e.deviance / edev);
        if std::env::var_os("FIT_FROM_TRUTH").is_some() {
            start = truth.clone();
        }
    }
    let settings = FitSettings {
        resolution: [cells, cells],
        levels: 2,
        rounds: 2,
        iterations: 30,
        lambda: LambdaChoice::Fixed(args.get(4).and_then(|s| s.parse().ok()).unwrap_or(1.0)),
        ..FitSettings::default()
    };
    let t = std::time::Instant::now();
    let mut last = std::time::Instant::now();
    let r = fit_surface(
        &prob,
        &start,
        &inst,
        Some(JitterModel::gaussian(55.0)),
        &settings,
        &|_, _| {},
        &mut |l| {
            if last.elapsed().as_secs_f64() > 10.0 || l.iteration == 1 {
                eprintln!(
                    "level {} round {} it {} obj {:.1} step {:.3e}",
                    l.level, l.round, l.iteration, l.objective, l.step
                );
                last = std::time::Instant::now();
            }
        },
    )
    .unwrap();
    eprintln!(
        "fit {:.1} s: chi2/dof {:.4} (dof {:.0}), deviance ratio {:.4}, depth RMSE {:.2} mm, t0 {:.2} mm, bias {:.4}, jitter {:?}",
        t.elapsed().as_secs_f64(),
        r.chi2_per_dof,
        r.dof,
        r.deviance_ratio,
        1e3 * depth_err(&r.field),
        1e3 * r.instrument.t0_m,
        r.instrument.bias,
        r.instrument.jitter
    );
}
