//! `nlos validate SCENE [-o REPORT/]`: what each simplification of Eq. S13 costs on a
//! scene. Renders the full model, each simplified model (Algorithm 1, Eq. S22) and each
//! single-term ablation (one `Terms` toggle flipped at a time), compares every one with
//! the full model (`nlos_core::compare`), and reports how much the transient changes and
//! where: the scan points with the largest change and the path range where |Δ| peaks.

use crate::output::Staging;
use crate::progress::Progress;
use anyhow::{bail, Context, Result};
use nlos_core::compare::{compare, Comparison, CountsSide, Metrics};
use nlos_core::{Capture, CaptureMode, ScanPoints, TimeAxis};
use nlos_io::image::{write_png, xt_image, PngOptions, Scale};
use nlos_render::simplified::{self, Algorithm1Options, BinRule};
use nlos_render::{Gamma, Method, RenderJob, Terms};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Scene file (JSON; see docs/scene-format.md).
    scene: PathBuf,
    /// Report folder: validate.json, and per row <row>_residual_map.png and
    /// <row>_residual_xt.png.
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Subsample a grid scan to N × N points (evenly spaced) for speed.
    #[arg(long)]
    grid: Option<usize>,
    /// Pixels per side of Algorithm 1's hemispherical depth/intensity maps.
    #[arg(long, default_value_t = 512)]
    a1_resolution: usize,
    /// Worker threads (overrides the scene; 0 = all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// How many of the most changed scan points to name per row.
    #[arg(long, default_value_t = 3)]
    worst: usize,
    /// Only these rows (comma-separated names, e.g. visibility,algorithm1); default all.
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
}

/// The table's column titles.
const HEADER: [&str; 9] = [
    "row",
    "rel L2",
    "energy",
    "peak/bin",
    "mean/bin",
    "NCC",
    "time s",
    "|Δ| peaks at path",
    "most changed points (x, y)",
];

/// Every S13/S15 toggle by name, with a setter that flips it away from the full model.
const TOGGLES: [&str; 11] = [
    "wall_cos_laser",
    "wall_cos_sensor",
    "object_cos_laser",
    "object_cos_sensor",
    "falloff_laser",
    "falloff_sensor",
    "visibility",
    "brdf_view_dependence",
    "gamma_variation",
    "device_leg_delays",
    "interreflection",
];

fn flip(t: &mut Terms, name: &str) {
    let f = match name {
        "wall_cos_laser" => &mut t.wall_cos_laser,
        "wall_cos_sensor" => &mut t.wall_cos_sensor,
        "object_cos_laser" => &mut t.object_cos_laser,
        "object_cos_sensor" => &mut t.object_cos_sensor,
        "falloff_laser" => &mut t.falloff_laser,
        "falloff_sensor" => &mut t.falloff_sensor,
        "visibility" => &mut t.visibility,
        "brdf_view_dependence" => &mut t.brdf_view_dependence,
        "gamma_variation" => &mut t.gamma_variation,
        "device_leg_delays" => &mut t.device_leg_delays,
        _ => &mut t.interreflection,
    };
    *f = !*f;
}

/// Evenly spaced indices of `n` out of `len`.
fn pick(len: usize, n: usize) -> Vec<usize> {
    (0..n)
        .map(|i| (((i as f64 + 0.5) * len as f64 / n as f64) as usize).min(len - 1))
        .collect()
}

/// The job with its scan subsampled to `n × n` (grid) or about n² points (lists).
fn subsample(job: &mut RenderJob, n: usize) -> Result<()> {
    if n == 0 {
        bail!("--grid must be at least 1");
    }
    let sub = |sp: &ScanPoints| -> Result<(ScanPoints, Vec<usize>)> {
        let idx: Vec<usize> = match sp.grid {
            Some([nx, ny]) => {
                let (ix, iy) = (pick(nx, n.min(nx)), pick(ny, n.min(ny)));
                ix.iter()
                    .flat_map(|&i| iy.iter().map(move |&j| i * ny + j))
                    .collect()
            }
            None => pick(sp.len(), (n * n).min(sp.len())),
        };
        let grid = sp.grid.map(|[nx, ny]| [n.min(nx), n.min(ny)]);
        let pts = ScanPoints::new(
            idx.iter().map(|&i| sp.points[i]).collect(),
            idx.iter().map(|&i| sp.normals[i]).collect(),
            grid,
        )?;
        Ok((pts, idx))
    };
    let (sensors, idx) = sub(&job.setup.sensors)?;
    if let Gamma::Map(m) = &job.gamma {
        job.gamma = Gamma::Map(idx.iter().map(|&i| m[i]).collect());
    }
    if job.setup.mode == CaptureMode::Confocal {
        job.setup.lasers = sensors.clone();
    } else if job.setup.mode == CaptureMode::Exhaustive {
        job.setup.lasers = sub(&job.setup.lasers)?.0;
    }
    job.setup.sensors = sensors;
    Ok(())
}

/// Where a row differs from the full model.
#[derive(Debug, Clone)]
struct Where {
    /// Transient index, scan point s, ‖Δ‖₂ of that transient, its rel L2.
    points: Vec<(usize, [f64; 3], f64, f64)>,
    /// Bin where Σ_s |Δ| peaks, and the bins where it is at least half that.
    peak_bin: usize,
    half_max_bins: [usize; 2],
    /// The same in metres of optical path.
    peak_path_m: f64,
    half_max_path_m: [f64; 2],
    /// Whether any bin differs at all.
    changed: bool,
    /// Mean-arrival (centroid) shift in bins, weighted by each transient's reference
    /// energy: robust where the argmax-based peak shift jumps between near-equal peaks.
    mean_shift_bins: f64,
}

struct Row {
    name: String,
    kind: &'static str,
    seconds: f64,
    overall: Metrics,
    at: Where,
    comparison: Comparison,
    capture: Capture,
}

impl Row {
    fn to_json(&self) -> serde_json::Value {
        let w = &self.at;
        serde_json::json!({
            "name": self.name,
            "kind": self.kind,
            "seconds": self.seconds,
            "overall": self.overall,
            "most_changed_points": w.points.iter().map(|(k, s, l2, rel)| serde_json::json!({
                "transient": k, "s": s, "delta_l2": l2, "rel_l2": rel,
            })).collect::<Vec<_>>(),
            "delta_peak_bin": w.peak_bin,
            "delta_half_max_bins": w.half_max_bins,
            "delta_peak_path_m": w.peak_path_m,
            "delta_half_max_path_m": w.half_max_path_m,
            "changed": w.changed,
            "mean_shift_bins": w.mean_shift_bins,
            "per_transient": self.comparison.per_transient,
        })
    }
}

fn locate(a: &Capture, full: &Capture, cmp: &Comparison, worst: usize) -> Where {
    let n = full.n_transients();
    let bins = full.time.bins;
    let mut per_bin = vec![0.0f64; bins];
    let per_point: Vec<f64> = (0..n)
        .map(|k| {
            let mut s2 = 0.0;
            for (t, (x, y)) in a.transient(k).iter().zip(full.transient(k)).enumerate() {
                let d = (*x as f64 - *y as f64).abs();
                per_bin[t] += d;
                s2 += d * d;
            }
            s2.sqrt()
        })
        .collect();
    let centroid = |x: &[f32]| {
        let (mut m0, mut m1) = (0.0f64, 0.0f64);
        for (i, &v) in x.iter().enumerate() {
            m0 += v as f64;
            m1 += (i as f64 + 0.5) * v as f64;
        }
        (m0 > 0.0).then(|| (m1 / m0, m0))
    };
    let (mut wsum, mut shift) = (0.0, 0.0);
    for k in 0..n {
        if let (Some((ca, _)), Some((cb, w))) =
            (centroid(a.transient(k)), centroid(full.transient(k)))
        {
            shift += w * (ca - cb);
            wsum += w;
        }
    }
    let mean_shift_bins = if wsum > 0.0 { shift / wsum } else { 0.0 };
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&i, &j| per_point[j].total_cmp(&per_point[i]));
    let points = order
        .iter()
        .take(worst)
        .map(|&k| {
            let s = full.pair_points(k).1 .0;
            (
                k,
                [s.x, s.y, s.z],
                per_point[k],
                cmp.per_transient[k].rel_l2,
            )
        })
        .collect();
    let (peak_bin, peak) = per_bin
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, &v)| (i, v))
        .unwrap_or((0, 0.0));
    let first = per_bin
        .iter()
        .position(|&v| v >= 0.5 * peak && peak > 0.0)
        .unwrap_or(peak_bin);
    let last = per_bin
        .iter()
        .rposition(|&v| v >= 0.5 * peak && peak > 0.0)
        .unwrap_or(peak_bin);
    let t = &full.time;
    Where {
        points,
        peak_bin,
        half_max_bins: [first, last],
        peak_path_m: t.bin_centre_m(peak_bin),
        half_max_path_m: [t.bin_centre_m(first), t.bin_centre_m(last)],
        changed: peak > 0.0,
        mean_shift_bins,
    }
}

fn per_point_capture(like: &Capture, values: &[f64]) -> Capture {
    let mut c = like.clone();
    c.time = TimeAxis {
        bins: 1,
        ..like.time
    };
    c.data = values.iter().map(|&v| v as f32).collect();
    c
}

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    let mut job = nlos_render::scene::load_scene(&args.scene)
        .with_context(|| format!("loading scene {}", args.scene.display()))?;
    if let Some(t) = args.threads {
        job.settings.threads = t;
    }
    if let Some(n) = args.grid {
        subsample(&mut job, n)?;
    }
    if let Some(dir) = &args.output {
        if dir.exists() && !dir.is_dir() {
            bail!("report folder {} is a file", dir.display());
        }
    }
    let want = |name: &str| args.only.is_empty() || args.only.iter().any(|o| o == name);
    let mc = matches!(job.settings.method, Method::MonteCarlo { .. });
    let confocal = job.setup.mode == CaptureMode::Confocal;
    let mut notes: Vec<String> = Vec::new();
    let render = |j: &RenderJob, label: &str| -> Result<(Capture, f64)> {
        let t0 = Instant::now();
        let bar = Progress::new(label, quiet);
        let out = nlos_render::render(j, &bar.callback())
            .with_context(|| format!("rendering {label}"))?;
        bar.finish();
        Ok((out.transient, t0.elapsed().as_secs_f64()))
    };

    let (full, full_s) = render(&job, "full")?;
    if !quiet {
        eprintln!(
            "full model: {} transients × {} bins in {full_s:.2} s",
            full.n_transients(),
            full.time.bins
        );
    }
    if full.total() <= 0.0 {
        bail!("the full model renders no signal on this scene: nothing to compare against");
    }
    let mut rows: Vec<Row> = Vec::new();
    let mut push = |name: String, kind: &'static str, cap: Capture, seconds: f64| -> Result<()> {
        let cmp =
            compare(&cap, &full, CountsSide::None).map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
        let at = locate(&cap, &full, &cmp, args.worst);
        rows.push(Row {
            name,
            kind,
            seconds,
            overall: cmp.overall,
            at,
            comparison: cmp,
            capture: cap,
        });
        Ok(())
    };

    // Simplified models.
    if confocal {
        for (name, rule) in [
            ("algorithm1", BinRule::NearestCentre),
            ("algorithm1_literal_round", BinRule::Literal),
        ] {
            if !want(name) {
                continue;
            }
            let t0 = Instant::now();
            let cap = simplified::algorithm1(
                &job,
                &Algorithm1Options {
                    resolution: args.a1_resolution,
                    bin_rule: rule,
                },
            )
            .with_context(|| format!("rendering {name}"))?;
            push(name.into(), "simplified", cap, t0.elapsed().as_secs_f64())?;
        }
        if want("s22") {
            let j = simplified::linear_confocal_job(&job)?;
            let (cap, s) = render(&j, "S22")?;
            push("s22".into(), "simplified", cap, s)?;
        }
    } else {
        notes.push("Algorithm 1 and S22 are confocal models: skipped for this capture mode".into());
    }
    // Single-term ablations.
    for name in TOGGLES {
        if !want(name) {
            continue;
        }
        if name == "interreflection" && !mc {
            notes.push("interreflection: needs the monte_carlo method (the deterministic one is single-bounce)".into());
            continue;
        }
        if name == "device_leg_delays" && !job.setup.time.timing.includes_device_legs() {
            notes.push(
                "device_leg_delays: the time axis excludes the device legs, so the toggle has no effect".into(),
            );
            continue;
        }
        let mut j = job.clone();
        flip(&mut j.settings.terms, name);
        let (cap, s) = render(&j, name)?;
        push(name.into(), "ablation", cap, s)?;
    }

    // The table.
    println!("scene: {}", args.scene.display());
    println!(
        "reference: full Eq. S13 model, {} scan points x {} bins of {:.2} ps ({:.2} s)",
        full.n_transients(),
        full.time.bins,
        full.time.bin_width_ps(),
        full_s
    );
    println!(
        "{:<26} {:>8} {:>8} {:>9} {:>9} {:>8} {:>7}  {:<27} {}",
        HEADER[0],
        HEADER[1],
        HEADER[2],
        HEADER[3],
        HEADER[4],
        HEADER[5],
        HEADER[6],
        HEADER[7],
        HEADER[8]
    );
    for r in &rows {
        let o = &r.overall;
        let pts: Vec<String> =
            r.at.points
                .iter()
                .map(|(_, s, _, _)| format!("({:+.2},{:+.2})", s[0], s[1]))
                .collect();
        println!(
            "{:<26} {:>8.4} {:>8.4} {:>+9.2} {:>+9.2} {:>8.4} {:>7.2}  {:<27} {}",
            r.name,
            o.rel_l2,
            o.energy_ratio,
            o.peak_shift_bins,
            r.at.mean_shift_bins,
            o.ncc,
            r.seconds,
            if r.at.changed {
                format!(
                    "{:.3} [{:.3}, {:.3}] m",
                    r.at.peak_path_m, r.at.half_max_path_m[0], r.at.half_max_path_m[1]
                )
            } else {
                "no change".into()
            },
            if r.at.changed {
                pts.join(" ")
            } else {
                String::new()
            }
        );
    }
    for n in &notes {
        println!("note: {n}");
    }

    if let Some(dir) = &args.output {
        let mut st = Staging::new(dir)?;
        for r in &rows {
            let rel: Vec<f64> = r
                .comparison
                .per_transient
                .iter()
                .map(|m| m.rel_l2)
                .collect();
            let map = per_point_capture(&full, &rel);
            let (w, h, img) = nlos_io::image::steady_image(&map);
            write_png(
                st.path(&format!("{}_residual_map.png", r.name)),
                w,
                h,
                &img,
                &PngOptions::default(),
            )?;
            let mut diff = full.clone();
            for ((d, a), b) in diff.data.iter_mut().zip(&r.capture.data).zip(&full.data) {
                *d = a - b;
            }
            let (xw, xh, xt, _, _) = xt_image(&diff);
            let m = xt.iter().fold(0.0f64, |acc, v| acc.max(v.abs())).max(1e-30);
            write_png(
                st.path(&format!("{}_residual_xt.png", r.name)),
                xw,
                xh,
                &xt,
                &PngOptions {
                    scale: Scale::Linear,
                    range: Some((-m, m)),
                },
            )?;
        }
        if confocal && want("algorithm1") {
            // Algorithm 1's D(u,v) and L(u,v) at the scan point nearest the wall centre.
            let c = job.wall.centre;
            let k = (0..full.n_transients())
                .min_by(|&a, &b| {
                    let (pa, pb) = (full.pair_points(a).1 .0, full.pair_points(b).1 .0);
                    (pa - c)
                        .length_squared()
                        .total_cmp(&(pb - c).length_squared())
                })
                .unwrap_or(0);
            let res = args.a1_resolution.min(512);
            let m = simplified::pixel_maps(
                &job,
                k,
                &Algorithm1Options {
                    resolution: res,
                    bin_rule: BinRule::NearestCentre,
                },
            )?;
            // Row 0 at the top: flip v so that +v is up.
            let flip_rows = |v: &[f64]| -> Vec<f64> {
                (0..res)
                    .rev()
                    .flat_map(|j| v[j * res..(j + 1) * res].to_vec())
                    .collect()
            };
            write_png(
                st.path("algorithm1_depth_map.png"),
                res,
                res,
                &flip_rows(&m.depth_m),
                &PngOptions::default(),
            )?;
            write_png(
                st.path("algorithm1_intensity_map.png"),
                res,
                res,
                &flip_rows(
                    &m.intensity
                        .iter()
                        .map(|&v| if v > 0.0 { v } else { f64::NAN })
                        .collect::<Vec<_>>(),
                ),
                &PngOptions {
                    scale: Scale::Gamma(0.5),
                    range: None,
                },
            )?;
        }
        let json = serde_json::json!({
            "scene": args.scene.display().to_string(),
            "grid": args.grid,
            "a1_resolution": args.a1_resolution,
            "reference": {
                "transients": full.n_transients(),
                "bins": full.time.bins,
                "bin_width_m": full.time.bin_width_m,
                "seconds": full_s,
                "total": full.total(),
            },
            "rows": rows.iter().map(Row::to_json).collect::<Vec<_>>(),
            "notes": notes,
        });
        crate::output::write_text_atomic(
            &st.path("validate.json"),
            &serde_json::to_string_pretty(&json)?,
        )
        .context("writing validate.json")?;
        let written = st.commit()?;
        if !quiet {
            eprintln!("  wrote {} files to {}", written.len(), dir.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
