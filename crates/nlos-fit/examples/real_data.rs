//! Reconstructs the real captures in the shared data folder and writes front MIPs.
//!
//! ```text
//! cargo run --release -p nlos-fit --example real_data -- [s_u|chart|checkerboard|all] [OUT_DIR] [METHODS]
//! ```
//!
//! Until `nlos_io::import` lands, the two .mat layouts are read here with the `matfile`
//! crate directly: the LCT files' `rect_data` (64, 64, 2048) with `width` (half side),
//! 4 ps bins, direct return at bin 0; the Onsite `checkerboard_grid.mat` `data`
//! (4096, 6411) rows per scan point with `positions` (2, 4096) in wall metres.
#![allow(clippy::unwrap_used)]

use nlos_core::{Capture, CaptureMode, DVec3, PathTiming, ScanPoints, TimeAxis};
use nlos_fit::{
    reconstruct_with_report, Image, Method, Projection, ReconParams, Volume, VolumeBox,
};
use std::path::{Path, PathBuf};
use std::time::Instant;

fn numeric(a: &matfile::Array) -> Vec<f64> {
    use matfile::NumericData as N;
    match a.data() {
        N::Double { real, .. } => real.clone(),
        N::Single { real, .. } => real.iter().map(|&v| v as f64).collect(),
        N::UInt8 { real, .. } => real.iter().map(|&v| v as f64).collect(),
        N::UInt16 { real, .. } => real.iter().map(|&v| v as f64).collect(),
        N::Int16 { real, .. } => real.iter().map(|&v| v as f64).collect(),
        N::UInt32 { real, .. } => real.iter().map(|&v| v as f64).collect(),
        N::Int32 { real, .. } => real.iter().map(|&v| v as f64).collect(),
        N::Int8 { real, .. } => real.iter().map(|&v| v as f64).collect(),
        N::UInt64 { real, .. } => real.iter().map(|&v| v as f64).collect(),
        N::Int64 { real, .. } => real.iter().map(|&v| v as f64).collect(),
    }
}

fn open(path: &Path) -> matfile::MatFile {
    matfile::MatFile::parse(std::fs::File::open(path).unwrap()).unwrap()
}

/// LCT capture: rect_data(i, j, t) column-major; scan point (i, j) at wall
/// x = ((i + ½)/64 − ½)·2w, y = ((j + ½)/64 − ½)·2w.
fn load_lct(path: &Path) -> Capture {
    let mat = open(path);
    let rd = mat.find_by_name("rect_data").unwrap();
    let dims = rd.size().clone();
    let (ni, nj, nt) = (dims[0], dims[1], dims[2]);
    let vals = numeric(rd);
    let width = numeric(mat.find_by_name("width").unwrap())[0];
    let wall = ScanPoints::grid_on_plane(
        DVec3::ZERO,
        DVec3::Z,
        DVec3::X,
        [2.0 * width, 2.0 * width],
        [ni, nj],
    );
    let time = TimeAxis::from_ps(nt, 4.0, 0.0, PathTiming::ExcludeDeviceLegs);
    let mut data = vec![0.0f32; ni * nj * nt];
    for t in 0..nt {
        for j in 0..nj {
            for i in 0..ni {
                data[(i * nj + j) * nt + t] = vals[i + ni * (j + nj * t)] as f32;
            }
        }
    }
    Capture::from_data(
        CaptureMode::Confocal,
        DVec3::ZERO,
        DVec3::ZERO,
        wall.clone(),
        wall,
        time,
        data,
    )
    .unwrap()
}

/// Onsite capture: data(k, t) column-major, positions(:, k) the wall coordinates of
/// scan point k; reordered into an (x, y) grid.
fn load_onsite(path: &Path) -> Capture {
    let mat = open(path);
    let d = mat.find_by_name("data").unwrap();
    let (nk, nt) = (d.size()[0], d.size()[1]);
    let vals = numeric(d);
    let pos = numeric(mat.find_by_name("positions").unwrap());
    let bin_ps = mat
        .find_by_name("time_bin")
        .map(|a| numeric(a)[0] * 1e12)
        .unwrap_or(4.0);
    let n = (nk as f64).sqrt().round() as usize;
    let mut idx: Vec<usize> = (0..nk).collect();
    idx.sort_by(|&a, &b| {
        let (xa, ya, xb, yb) = (pos[2 * a], pos[2 * a + 1], pos[2 * b], pos[2 * b + 1]);
        xa.partial_cmp(&xb)
            .unwrap()
            .then(ya.partial_cmp(&yb).unwrap())
    });
    // Sorting by x then y only gives grid order if x values of a column are equal.
    let mut points = Vec::with_capacity(nk);
    let mut data = vec![0.0f32; nk * nt];
    for (g, &k) in idx.iter().enumerate() {
        points.push(DVec3::new(pos[2 * k], pos[2 * k + 1], 0.0));
        for t in 0..nt {
            data[g * nt + t] = vals[k + nk * t] as f32;
        }
    }
    // Snap to the ideal grid (the importer checks this properly).
    let x0 = points[0].x;
    let pitch = (points[n].x - x0).abs();
    eprintln!(
        "onsite grid {n}x{n}, pitch {pitch:.4} m, first point {:?}, second {:?}",
        points[0], points[1]
    );
    let wall = ScanPoints::new(points, vec![DVec3::Z; nk], Some([n, n])).unwrap();
    let time = TimeAxis::from_ps(nt, bin_ps, 0.0, PathTiming::ExcludeDeviceLegs);
    Capture::from_data(
        CaptureMode::Confocal,
        DVec3::ZERO,
        DVec3::ZERO,
        wall.clone(),
        wall,
        time,
        data,
    )
    .unwrap()
}

fn write_png(img: &Image, path: &Path, scale: usize) {
    let g = img.to_gray8();
    let (w, h) = (img.cols * scale, img.rows * scale);
    let mut px = vec![0u8; w * h];
    for r in 0..h {
        for c in 0..w {
            px[r * w + c] = g[(r / scale) * img.cols + c / scale];
        }
    }
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut enc = png::Encoder::new(f, w as u32, h as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    let mut wr = enc.write_header().unwrap();
    wr.write_image_data(&px).unwrap();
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

/// CPU seconds (user + system, all threads) of this process so far, from /proc.
fn cpu_seconds() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let rest = s.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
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
    let Ok(dir) = nlos_core::data::shared_data_dir() else {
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
            load_onsite(&dir.join(rel))
        } else {
            load_lct(&dir.join(rel))
        };
        eprintln!("{key}: loaded in {:.2} s", t0.elapsed().as_secs_f64());
        summary(&cap);
        let span = cap
            .sensors
            .points
            .iter()
            .map(|p| p.x.abs())
            .fold(0.0, f64::max);
        let h = span
            + (cap.sensors.points[cap.sensors.grid.unwrap()[1]].x - cap.sensors.points[0].x).abs()
                / 2.0;
        let (zmin, zmax, range) = match key {
            "checkerboard" => (0.3, 1.5, [0usize, 2560usize]),
            "chart" => (0.25, 0.65, [600, 1200]),
            _ => (0.36, 1.2, [600, 2048]),
        };
        let params = ReconParams {
            volume: Some(VolumeBox {
                min: [-h, -h, zmin],
                max: [h, h, zmax],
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
    }
}
