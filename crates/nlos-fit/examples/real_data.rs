//! Reconstructs the real captures in the shared data folder and writes front MIPs.
//!
//! ```text
//! cargo run --release -p nlos-fit --example real_data -- [s_u|chart|checkerboard|all] [OUT_DIR] [METHODS]
//! ```
//!
//! The captures are read with `nlos_io::import` (LCT: `rect_data` (64, 64, 2048), 4 ps
//! bins, direct return at bin 0; Onsite: `data` (4096, 6411) with wall `positions`).
#![allow(clippy::unwrap_used)]

use nlos_core::Capture;
use nlos_fit::{
    reconstruct_with_report, Image, Method, Projection, ReconParams, Volume, VolumeBox,
};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Front/top MIPs through nlos-io's PNG writer (viridis), upscaled `scale`× (nearest).
fn write_png(img: &Image, path: &Path, scale: usize) {
    let (w, h) = (img.cols * scale, img.rows * scale);
    let mut px = vec![0.0f64; w * h];
    for r in 0..h {
        for c in 0..w {
            px[r * w + c] = img.data[(r / scale) * img.cols + c / scale].max(0.0) as f64;
        }
    }
    nlos_io::image::write_png(path, w, h, &px, &nlos_io::image::PngOptions::default()).unwrap();
}

fn summary(cap: &Capture) {
    let bins = cap.time.bins;
    let mut hist = vec![0.0f64; bins];
    for row in cap.data.chunks(bins) {
        for (h, &v) in hist.iter_mut().zip(row) {
            *h += v as f64;
        }
    }
    let peak = (0..bins)
        .max_by(|&a, &b| hist[a].partial_cmp(&hist[b]).unwrap())
        .unwrap();
    let after = (600.min(bins - 1)..bins)
        .max_by(|&a, &b| hist[a].partial_cmp(&hist[b]).unwrap())
        .unwrap();
    eprintln!("  {} transients × {bins} bins, total {:.3e} counts, summed-histogram peak at bin {peak}, after bin 600 at {after}", cap.n_transients(), cap.total());
}

/// CPU seconds (user + system, all threads) of this process so far.
fn cpu_seconds() -> f64 {
    nlos_core::clock::process_cpu_seconds().unwrap_or(0.0)
}

fn run(
    name: &str,
    cap: &Capture,
    params: &ReconParams,
    methods: &[Method],
    out: &Path,
) -> Vec<(Method, f64)> {
    let mut times = Vec::new();
    for &m in methods {
        let t0 = Instant::now();
        let c0 = cpu_seconds();
        let (vol, rep) = reconstruct_with_report(cap, m, params, &|_, _| {}).unwrap();
        let dt = t0.elapsed().as_secs_f64();
        let cpu = cpu_seconds() - c0;
        let ([ix, iy, iz], v) = vol.argmax();
        eprintln!(
            "  {name} {:>10}: {dt:7.3} s wall, {cpu:7.2} s CPU, peak {v:.3e} at voxel ({ix},{iy},{iz}) = ({:.3}, {:.3}, {:.3}) m",
            m.name(),
            vol.centre(0, ix),
            vol.centre(1, iy),
            vol.centre(2, iz)
        );
        if let Some(r) = rep {
            eprintln!(
                "    poisson-tv: {} iterations, objective {:.4e} -> {:.4e}",
                r.iterations,
                r.objective[0],
                r.objective.last().unwrap()
            );
        }
        save(&vol, &out.join(format!("{name}_{}", m.name())));
        times.push((m, dt));
    }
    times
}

fn save(vol: &Volume, stem: &Path) {
    let scale = (256 / vol.dims[0].max(vol.dims[1])).max(1);
    write_png(
        &vol.mip(Projection::Front),
        &stem.with_extension("front.png"),
        scale,
    );
    write_png(
        &vol.mip(Projection::Top),
        &stem.with_extension("top.png"),
        scale,
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let which = args.get(1).map(String::as_str).unwrap_or("all");
    let out = PathBuf::from(args.get(2).map(String::as_str).unwrap_or("target/recon"));
    std::fs::create_dir_all(&out).unwrap();
    let methods: Vec<Method> = match args.get(3) {
        Some(s) => s
            .split(',')
            .map(|m| match m {
                "bp" => Method::Bp,
                "fbp" => Method::Fbp,
                "lct" => Method::Lct,
                "fk" => Method::Fk,
                "poisson-tv" => Method::PoissonTv,
                _ => panic!("unknown method {m}"),
            })
            .collect(),
        None => vec![Method::Lct, Method::Fk, Method::Fbp],
    };
    let Ok(dir) = nlos_testkit::data::shared_data_dir() else {
        eprintln!("no shared data folder; nothing to do");
        return;
    };
    for (key, rel) in [
        ("s_u", "lct/data_s_u.mat"),
        ("chart", "lct/data_resolution_chart_40cm.mat"),
        ("checkerboard", "onsite/checkerboard_grid.mat"),
    ] {
        if which != "all" && which != key {
            continue;
        }
        let t0 = Instant::now();
        let cap = if key == "checkerboard" {
            nlos_io::import::load_onsite(dir.join(rel)).unwrap()
        } else {
            nlos_io::import::load_lct(dir.join(rel)).unwrap()
        };
        eprintln!("{key}: loaded in {:.2} s", t0.elapsed().as_secs_f64());
        summary(&cap);
        let (zmin, zmax, range) = match key {
            "checkerboard" => (0.3, 1.5, [400usize, 2560usize]),
            "chart" => (0.36, 0.6, [600, 1200]),
            _ => (0.36, 1.2, [600, 2048]),
        };
        // x, y: the scanned area (grid cells included); z: chosen per scene.
        let frame = nlos_fit::WallFrame::from_capture(&cap).unwrap();
        let lateral = nlos_fit::auto_volume(&cap, &frame, range).unwrap();
        let params = ReconParams {
            volume: Some(VolumeBox {
                min: [lateral.min[0], lateral.min[1], zmin],
                max: [lateral.max[0], lateral.max[1], zmax],
            }),
            resolution: [
                64,
                64,
                std::env::var("FIT_NZ")
                    .map(|v| v.parse().unwrap())
                    .unwrap_or(64),
            ],
            bin_range: Some(range),
            iterations: 30,
            tv_lambda: 1.0,
            time_downsample: std::env::var("FIT_DS").ok().map(|v| v.parse().unwrap()),
            ..ReconParams::default()
        };
        eprintln!("  volume {:?}, bins {:?}", params.volume.unwrap(), range);
        run(key, &cap, &params, &methods, &out);
        if key == "s_u" && std::env::var("FIT_CIRCLES").is_ok() {
            circles(&cap, &params, &out);
        }
    }
}

/// Eq. S23 on a non-grid pattern cut from the s_u grid: the scan points within half a
/// pitch of concentric circles (as in the supplement's Fig. S2 b), at 32³ voxels.
fn circles(cap: &Capture, params: &ReconParams, out: &Path) {
    use nlos_core::{CaptureMode, ScanPoints};
    let pitch = (cap.sensors.points[1] - cap.sensors.points[0]).length();
    let mut keep = Vec::new();
    for (k, p) in cap.sensors.points.iter().enumerate() {
        let r = (p.x * p.x + p.y * p.y).sqrt();
        let ring = (r / 0.07).round();
        if ring <= 4.0 && (r - ring * 0.07).abs() < pitch / 2.0 {
            keep.push(k);
        }
    }
    let pts: Vec<_> = keep.iter().map(|&k| cap.sensors.points[k]).collect();
    let nrm: Vec<_> = keep.iter().map(|&k| cap.sensors.normals[k]).collect();
    let wall = ScanPoints::new(pts, nrm, None).unwrap();
    let mut data = Vec::with_capacity(keep.len() * cap.time.bins);
    for &k in &keep {
        data.extend_from_slice(cap.transient(k));
    }
    let sub = Capture::from_data(
        CaptureMode::Confocal,
        cap.laser_origin,
        cap.sensor_origin,
        wall.clone(),
        wall,
        cap.time,
        data,
    )
    .unwrap();
    eprintln!(
        "s_u circles: {} of {} scan points on 4 rings + centre",
        keep.len(),
        cap.n_transients()
    );
    let lam: f64 = std::env::var("FIT_LAMBDA")
        .ok()
        .map(|v| v.parse().unwrap())
        .unwrap_or(1.0);
    let p = ReconParams {
        resolution: [32, 32, 32],
        iterations: 40,
        tv_lambda: lam,
        bias: 1e-3,
        ..params.clone()
    };
    run(
        "s_u_circles",
        &sub,
        &p,
        &[Method::PoissonTv, Method::Fbp],
        out,
    );
}
