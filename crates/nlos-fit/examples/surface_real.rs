//! Experiment: fit the surface to a real capture (S-U).
//! cargo run --release -p nlos-fit --example surface_real -- [cells] [pool] [tpool] [material] [lambda]
use nlos_core::{Capture, JitterModel};
use nlos_fit::surface::{fit_surface, init, FitSettings, Instrument, LambdaChoice, Problem, SurfaceMaterial};
use nlos_fit::{reconstruct, Method, ReconParams, WallFrame};

fn pool(cap: &Capture, s: usize, t: usize) -> Capture {
    let [nx, ny] = cap.sensors.grid.unwrap();
    let (mx, my, bins) = (nx / s, ny / s, cap.time.bins / t);
    let mut pts = Vec::new();
    let mut nrm = Vec::new();
    let mut data = vec![0.0f32; mx * my * bins];
    for ix in 0..mx {
        for iy in 0..my {
            let k = ix * my + iy;
            let (mut p, mut n) = (glam::DVec3::ZERO, glam::DVec3::ZERO);
            for a in 0..s {
                for b in 0..s {
                    let i = (ix * s + a) * ny + iy * s + b;
                    p += cap.sensors.points[i];
                    n += cap.sensors.normals[i];
                    let row = cap.transient(i);
                    for (j, v) in data[k * bins..(k + 1) * bins].iter_mut().enumerate() {
                        *v += row[j * t..(j + 1) * t].iter().sum::<f32>();
                    }
                }
            }
            pts.push(p / (s * s) as f64);
            nrm.push(n.normalize());
        }
    }
    let scan = nlos_core::ScanPoints::new(pts, nrm, Some([mx, my])).unwrap();
    let time = nlos_core::TimeAxis { bins, bin_width_m: cap.time.bin_width_m * t as f64, ..cap.time };
    let mut out = Capture::zeros(cap.mode, cap.laser_origin, cap.sensor_origin, scan.clone(), scan, time).unwrap();
    out.data = data;
    out
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let cells: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(32);
    let sp: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(2);
    let tp: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(4);
    let material = match args.get(4).map(String::as_str) {
        Some("retro") => SurfaceMaterial::Retroreflector { beam_radius_m: 1.0 },
        _ => SurfaceMaterial::Lambertian,
    };
    let lambda: f64 = args.get(5).and_then(|s| s.parse().ok()).unwrap_or(1.0);
    let path = std::env::var("NLOS_DATA").unwrap_or("/work/shared/data".into()) + "/lct/data_s_u.mat";
    let raw = nlos_io::import::load_lct(std::path::Path::new(&path)).unwrap();
    // LCT start on the raw capture.
    let params = ReconParams { bin_range: Some([600, 2048]), resolution: [64, 64, 128], ..ReconParams::default() };
    let vol = reconstruct(&raw, Method::Lct, &params, &|_, _| {}).unwrap();
    let cap = pool(&raw, sp, tp);
    let frame = WallFrame::from_capture(&cap).unwrap();
    let mut start = init::from_volume(&vol, frame, cells, cells, 0.2);
    let window = [1024 / tp, 2048 / tp];
    let prob = Problem::from_capture(&cap, window, vec![1.0; cap.n_transients()]).unwrap();
    // Background: the median count per bin over the window's first 5 %.
    let mut early: Vec<f64> = (0..cap.n_transients())
        .flat_map(|k| prob.counts[k * prob.bins + window[0]..k * prob.bins + window[0] + (window[1] - window[0]) / 20].to_vec())
        .collect();
    early.sort_by(f64::total_cmp);
    let b0 = early[early.len() / 2].max(0.1);
    let jit0 = JitterModel { mu_ps: 200.0, sigma_ps: 30.0, kappa0_ps: 100.0, kappa1: 0.5, gamma: 0.3 };
    let inst = Instrument::new(1.0, 0.0, b0, Some(&jit0), prob.bin_m);
    {
        let mu = nlos_fit::surface::expected_counts(&prob, &start, material, &Instrument { bias: 0.0, ..inst.clone() });
        let mut sm = 0.0;
        let mut sy = 0.0;
        for k in 0..cap.n_transients() {
            for t in window[0]..window[1] {
                sm += mu[k * prob.bins + t];
                sy += prob.counts[k * prob.bins + t] - b0;
            }
        }
        start.albedo.iter_mut().for_each(|a| *a *= sy / sm);
    }
    eprintln!("{} points x {} bins, window {window:?}, b0 {b0}", cap.n_transients(), cap.time.bins);
    let settings = FitSettings {
        material,
        resolution: [cells, cells],
        levels: 2,
        rounds: 3,
        iterations: 30,
        lambda: LambdaChoice::Fixed(lambda),
        ..FitSettings::default()
    };
    let t = std::time::Instant::now();
    let mut last = std::time::Instant::now();
    let r = fit_surface(&prob, &start, &inst, Some(jit0), &settings, &|_, _| {}, &mut |l| {
        if last.elapsed().as_secs_f64() > 15.0 || l.iteration == 1 {
            eprintln!("level {} round {} it {} obj {:.1} step {:.3e}", l.level, l.round, l.iteration, l.objective, l.step);
            last = std::time::Instant::now();
        }
    })
    .unwrap();
    eprintln!(
        "fit {:.1} s: chi2/dof {:.4} (dof {:.0}), deviance ratio {:.4}, t0 {:.2} mm, bias {:.4}, jitter {:?}",
        t.elapsed().as_secs_f64(), r.chi2_per_dof, r.dof, r.deviance_ratio, 1e3 * r.instrument.t0_m, r.instrument.bias, r.instrument.jitter
    );
    let (mut zmin, mut zmax) = (f64::MAX, f64::MIN);
    for c in 0..r.field.n_cells() {
        if r.field.albedo[c] > 0.2 * r.field.albedo.iter().cloned().fold(0.0, f64::max) {
            let tri = r.field.cell_triangles(c)[0];
            let z = r.field.depth[tri[0]];
            zmin = zmin.min(z);
            zmax = zmax.max(z);
        }
    }
    eprintln!("bright cells' depth {zmin:.3}..{zmax:.3} m");
}
