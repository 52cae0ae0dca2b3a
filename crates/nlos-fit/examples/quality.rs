//! Reconstruction quality against ground truth, per method and photon level.
//!
//! ```text
//! cargo run --release -p nlos-fit --example quality -- [SCENE] [OUT_DIR]
//! ```
//!
//! Renders `SCENE` (default `scenes/quality.json`) once with nlos-render (noise-free Eq.
//! S13), then for each photon level scales the transients to that many expected signal
//! photons per scan point, applies a SPAD response (σ = 60 ps Gaussian with an exponential
//! tail, Eq. S19–S21) and a background of 2e-3 counts per bin (≈ 1 count per transient),
//! draws Poisson counts (Eq. S18, seeded) and reconstructs with BP, FBP, LCT, f-k and
//! Poisson-TV (Eq. S23, with the jitter and background folded into Ψ).
//!
//! Ground truth comes from the scene's own triangles: a ray from each voxel column's
//! wall point along the wall normal finds the first hidden surface (nlos-render's BVH).
//! Metrics (docs/reconstruction.md, "Quality against ground truth"):
//! * depth MAE: over the columns that hold a surface, |depth of the column's brightest
//!   voxel − true depth| (columns whose maximum is below 20 % of the volume's maximum count
//!   as missed and are reported as the detection rate, not in the MAE);
//! * IoU: the volume thresholded at 30 % of its maximum against the true surface voxels,
//!   a thresholded voxel counting as a hit within ±1 voxel of depth of the true surface
//!   in its column: IoU = TP / (TP + FP + FN).
//!
//! Writes OUT/quality.json, OUT/quality.md (the table) and OUT/quality_depth.png (depth
//! maps: rows = methods, columns = photon levels, top-left the truth).
#![allow(clippy::unwrap_used)]

use nlos_core::sensor::SensorModel;
use nlos_core::{Capture, DVec3, JitterModel};
use nlos_fit::{reconstruct_with_report, LambdaRule, Method, ReconParams, Volume, VolumeBox};
use nlos_render::bvh::Occluders;
use nlos_render::{render, Role};
use std::path::{Path, PathBuf};
use std::time::Instant;

const LEVELS: [f64; 5] = [3.0, 10.0, 30.0, 100.0, 1000.0];
const BIAS: f64 = 2e-3;
const DIMS: [usize; 3] = [32, 32, 48];
const BOX: VolumeBox = VolumeBox {
    min: [-0.4, -0.4, 0.2],
    max: [0.4, 0.4, 0.8],
};

struct Truth {
    /// Per column (ix·ny + iy): the true surface's depth voxel, if any.
    depth_voxel: Vec<Option<usize>>,
    depth_m: Vec<Option<f64>>,
}

fn ground_truth(job: &nlos_render::RenderJob) -> Truth {
    let hidden: Vec<_> = job
        .geometry
        .triangles
        .iter()
        .zip(&job.geometry.role)
        .filter(|(_, r)| **r == Role::Hidden)
        .map(|(t, _)| *t)
        .collect();
    let occ = Occluders::build(&hidden);
    let (nx, ny, nz) = (DIMS[0], DIMS[1], DIMS[2]);
    let dz = (BOX.max[2] - BOX.min[2]) / nz as f64;
    let mut depth_voxel = Vec::new();
    let mut depth_m = Vec::new();
    // The quality scene's wall is z = 0 with normal +z and u = +x, so the wall frame is
    // the world frame (origin at the scan centroid, the wall centre).
    for ix in 0..nx {
        for iy in 0..ny {
            let x = BOX.min[0] + (ix as f64 + 0.5) * (BOX.max[0] - BOX.min[0]) / nx as f64;
            let y = BOX.min[1] + (iy as f64 + 0.5) * (BOX.max[1] - BOX.min[1]) / ny as f64;
            let hit = occ.closest_hit(DVec3::new(x, y, 0.0), DVec3::Z, 1e-6);
            let d = hit
                .map(|(_, t)| t)
                .filter(|&t| (BOX.min[2]..BOX.max[2]).contains(&t));
            depth_m.push(d);
            depth_voxel.push(d.map(|t| ((t - BOX.min[2]) / dz) as usize));
        }
    }
    Truth {
        depth_voxel,
        depth_m,
    }
}

#[derive(Debug, Clone, Copy)]
struct Metrics {
    depth_mae_m: f64,
    detection: f64,
    iou: f64,
}

fn metrics(vol: &Volume, truth: &Truth) -> Metrics {
    let nz = vol.dims[2];
    let dz = (vol.bbox.max[2] - vol.bbox.min[2]) / nz as f64;
    let vmax = vol.data.iter().cloned().fold(0.0f32, f32::max).max(1e-30);
    let (mut err, mut det, mut support) = (0.0, 0usize, 0usize);
    let (mut tp, mut fp, mut fnn) = (0usize, 0usize, 0usize);
    for (c, col) in vol.data.chunks(nz).enumerate() {
        let (at, m) = col
            .iter()
            .enumerate()
            .fold((0, f32::MIN), |b, (i, &v)| if v > b.1 { (i, v) } else { b });
        let thresholded: Vec<usize> = (0..nz).filter(|&i| col[i] >= 0.3 * vmax).collect();
        match (truth.depth_voxel[c], truth.depth_m[c]) {
            (Some(iz), Some(d)) => {
                support += 1;
                if m >= 0.2 * vmax {
                    det += 1;
                    err += (vol.bbox.min[2] + (at as f64 + 0.5) * dz - d).abs();
                }
                let near = |i: usize| i.abs_diff(iz) <= 1;
                let hits = thresholded.iter().filter(|&&i| near(i)).count();
                tp += hits.min(1);
                fp += thresholded.len() - hits;
                if hits == 0 {
                    fnn += 1;
                }
            }
            _ => fp += thresholded.len(),
        }
    }
    Metrics {
        depth_mae_m: if det > 0 { err / det as f64 } else { f64::NAN },
        detection: det as f64 / support.max(1) as f64,
        iou: tp as f64 / (tp + fp + fnn).max(1) as f64,
    }
}

/// Depth map image (rows = y from the top, columns = x): depth of the brightest voxel
/// where the column's maximum reaches 20 % of the volume maximum, else NaN.
fn depth_image(vol: &Volume) -> Vec<f64> {
    let [nx, ny, nz] = vol.dims;
    let dz = (vol.bbox.max[2] - vol.bbox.min[2]) / nz as f64;
    let vmax = vol.data.iter().cloned().fold(0.0f32, f32::max).max(1e-30);
    let mut img = vec![f64::NAN; nx * ny];
    for ix in 0..nx {
        for iy in 0..ny {
            let col = &vol.data[(ix * ny + iy) * nz..(ix * ny + iy + 1) * nz];
            let (at, m) =
                col.iter()
                    .enumerate()
                    .fold((0, f32::MIN), |b, (i, &v)| if v > b.1 { (i, v) } else { b });
            if m >= 0.2 * vmax {
                img[(ny - 1 - iy) * nx + ix] = vol.bbox.min[2] + (at as f64 + 0.5) * dz;
            }
        }
    }
    img
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let scene = args
        .get(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("scenes/quality.json"));
    let out = args
        .get(2)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("out/quality"));
    std::fs::create_dir_all(&out).unwrap();
    let job = nlos_render::scene::load_scene(&scene).unwrap();
    let t0 = Instant::now();
    let rendered = render(&job, &|_, _| {}).unwrap();
    eprintln!(
        "rendered {} in {:.1} s",
        scene.display(),
        t0.elapsed().as_secs_f64()
    );
    let truth = ground_truth(&job);
    let tau = rendered.transient;
    let per_point = tau.total() / tau.n_transients() as f64;
    let jitter = JitterModel {
        sigma_ps: 60.0,
        mu_ps: 240.0,
        kappa0_ps: 120.0,
        kappa1: 0.05,
        gamma: 0.5,
    };
    // (method, λ by cross-validation); `QUALITY_METHODS=fbp,poisson-tv-auto` and
    // `QUALITY_LEVELS=3,30` run a subset (the montage is drawn for the full set only).
    let all = [
        (Method::Bp, false),
        (Method::Fbp, false),
        (Method::Lct, false),
        (Method::Fk, false),
        (Method::PoissonTv, false),
        (Method::PoissonTv, true),
    ];
    let label = |(m, auto): (Method, bool)| {
        if auto {
            "poisson-tv-auto".to_string()
        } else {
            m.name().to_string()
        }
    };
    let pick = std::env::var("QUALITY_METHODS").ok();
    let methods: Vec<(Method, bool)> = all
        .into_iter()
        .filter(|&m| {
            pick.as_ref()
                .is_none_or(|p| p.split(',').any(|n| n == label(m)))
        })
        .collect();
    let pick_levels = std::env::var("QUALITY_LEVELS").ok();
    let levels: Vec<(usize, f64)> = LEVELS
        .iter()
        .copied()
        .enumerate()
        .filter(|&(_, l)| {
            pick_levels
                .as_ref()
                .is_none_or(|p| p.split(',').any(|v| v.parse::<f64>().ok() == Some(l)))
        })
        .collect();
    let mut rows = Vec::new();
    let mut images: Vec<Vec<f64>> = vec![truth_image(&truth)];
    let mut table = String::from(
        "| photons / point | method | depth MAE (mm) | detected | IoU | time (s) |\n|---|---|---|---|---|---|\n",
    );
    for &(method, auto) in &methods {
        let name = label((method, auto));
        for &(li, level) in &levels {
            let mut cap: Capture = tau.clone();
            let s = (level / per_point) as f32;
            cap.data.iter_mut().for_each(|v| *v *= s);
            let sensor = SensorModel {
                jitter: Some(jitter),
                bias: BIAS,
                poisson: true,
                seed: 1000 + li as u64,
            };
            sensor.apply_expected(&mut cap);
            let counts = sensor.sample_counts(&cap);
            let params = ReconParams {
                volume: Some(BOX),
                resolution: DIMS,
                bias: BIAS,
                jitter: Some(jitter),
                tv_lambda: 0.05 * level / 100.0,
                lambda_rule: if auto {
                    LambdaRule::CrossValidation
                } else {
                    LambdaRule::Fixed
                },
                iterations: 60,
                ..ReconParams::default()
            };
            let t = Instant::now();
            let (vol, rep) = reconstruct_with_report(&counts, method, &params, &|_, _| {}).unwrap();
            let secs = t.elapsed().as_secs_f64();
            let lambda = rep.map(|r| r.lambda);
            let m = metrics(&vol, &truth);
            eprintln!(
                "{name:>15} {level:>6}: depth MAE {:.1} mm, detected {:.0} %, IoU {:.3} ({secs:.1} s, λ {lambda:?})",
                1e3 * m.depth_mae_m,
                100.0 * m.detection,
                m.iou
            );
            let name_col = match lambda {
                Some(l) if auto => format!("{name} (λ = {l:.2e})"),
                _ => name.clone(),
            };
            table.push_str(&format!(
                "| {level} | {name_col} | {:.1} | {:.0} % | {:.3} | {secs:.1} |\n",
                1e3 * m.depth_mae_m,
                100.0 * m.detection,
                m.iou
            ));
            rows.push(serde_json::json!({
                "method": name, "photons_per_point": level, "lambda": lambda,
                "depth_mae_m": m.depth_mae_m, "detection": m.detection, "iou": m.iou,
                "seconds": secs,
            }));
            images.push(depth_image(&vol));
        }
    }
    let doc = serde_json::json!({
        "scene": scene.display().to_string(),
        "volume": {"min": BOX.min, "max": BOX.max, "dims": DIMS},
        "bias_per_bin": BIAS, "jitter": jitter, "levels": LEVELS, "rows": rows,
    });
    std::fs::write(
        out.join("quality.json"),
        serde_json::to_string_pretty(&doc).unwrap(),
    )
    .unwrap();
    std::fs::write(out.join("quality.md"), &table).unwrap();
    if methods.len() == all.len() && levels.len() == LEVELS.len() {
        write_montage(&images, methods.len(), &out.join("quality_depth.png"));
    }
    eprintln!("wrote {}", out.display());
}

fn truth_image(t: &Truth) -> Vec<f64> {
    let [nx, ny, _] = DIMS;
    let mut img = vec![f64::NAN; nx * ny];
    for ix in 0..nx {
        for iy in 0..ny {
            if let Some(d) = t.depth_m[ix * ny + iy] {
                img[(ny - 1 - iy) * nx + ix] = d;
            }
        }
    }
    img
}

/// Tiles: one column for the truth, then one row per method with a tile per photon
/// level; depth on one colour scale (BOX's depth range), NaN (no surface) black.
fn write_montage(images: &[Vec<f64>], n_methods: usize, path: &Path) {
    let [nx, ny, _] = DIMS;
    let scale = 4;
    let (tw, th) = (nx * scale + 4, ny * scale + 4);
    let cols = LEVELS.len() + 1;
    let (w, h) = (cols * tw, n_methods * th);
    let mut rgb = vec![0u8; w * h * 3];
    let mut put = |tile_r: usize, tile_c: usize, img: &[f64]| {
        for r in 0..ny * scale {
            for c in 0..nx * scale {
                let v = img[(r / scale) * nx + c / scale];
                let px = if v.is_nan() {
                    [0, 0, 0]
                } else {
                    nlos_io::image::viridis((v - BOX.min[2]) / (BOX.max[2] - BOX.min[2]))
                };
                let (y, x) = (tile_r * th + 2 + r, tile_c * tw + 2 + c);
                rgb[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&px);
            }
        }
    };
    put(0, 0, &images[0]);
    for m in 0..n_methods {
        for l in 0..LEVELS.len() {
            put(m, l + 1, &images[1 + m * LEVELS.len() + l]);
        }
    }
    let file = std::fs::File::create(path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header().unwrap().write_image_data(&rgb).unwrap();
}
