//! `nlos validate SCENE [-o REPORT/]`: what each simplification of Eq. S13 costs on a
//! scene (the study is `nlos_render::validation`): the table on stdout, and in REPORT/
//! the residual pictures of every row and validate.json.

use crate::output::Staging;
use crate::progress::Progress;
use anyhow::{bail, Context, Result};
use nlos_core::{Capture, CaptureMode, TimeAxis};
use nlos_io::figure::{Axis, ColourBar, HeatMap, Unit};
use nlos_io::image::{steady_figure, xt_figure, xt_image, Scale};
use nlos_render::simplified::{self, Algorithm1Options, BinRule};
use nlos_render::validation::{self, validate, Stage, ValidateOptions};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::{Mutex, MutexGuard};

#[derive(clap::Args)]
pub struct Args {
    /// Scene file (JSON; see docs/scene-format.md).
    scene: PathBuf,
    /// Report folder: validate.json, and per row `ROW_residual_map.png` and
    /// `ROW_residual_xt.png`.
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

fn per_point_capture(like: &Capture, values: &[f64]) -> Capture {
    let mut c = like.clone();
    c.time = TimeAxis {
        bins: 1,
        ..like.time
    };
    c.data = values.iter().map(|&v| v as f32).collect();
    c
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    let mut job = nlos_render::scene::load_scene(&args.scene)
        .with_context(|| format!("loading scene {}", args.scene.display()))?;
    if let Some(t) = args.threads {
        job.settings.threads = t;
    }
    if let Some(n) = args.grid {
        validation::subsample(&mut job, n)?;
    }
    let mut inputs = crate::output::Inputs::new();
    inputs.add("scene", &args.scene);
    if let Some(dir) = &args.output {
        if dir.exists() && !dir.is_dir() {
            bail!("report folder {} is a file", dir.display());
        }
        inputs.check(&dir.join("validate.json"))?;
    }
    let opts = ValidateOptions {
        a1_resolution: args.a1_resolution,
        worst: args.worst,
        only: args.only.clone(),
    };
    let confocal = job.setup.mode == CaptureMode::Confocal;
    let bar: Mutex<Option<Progress>> = Mutex::new(None);
    let observe = |stage: Stage| match stage {
        Stage::Rendering(label) => *lock(&bar) = Some(Progress::new(label, quiet)),
        Stage::Progress(done, total) => {
            if let Some(b) = lock(&bar).as_ref() {
                b.callback()(done, total);
            }
        }
        Stage::Rendered(_) => {
            if let Some(b) = lock(&bar).take() {
                b.finish();
            }
        }
        Stage::Reference {
            transients,
            bins,
            seconds,
        } => {
            if !quiet {
                eprintln!("full model: {transients} transients × {bins} bins in {seconds:.2} s");
            }
        }
    };
    let v = validate(&job, &opts, &observe)?;
    let (full, full_s, rows, notes) = (&v.full, v.full_seconds, &v.rows, &v.notes);
    print!("{}", v.table(&args.scene.display().to_string()));

    if let Some(dir) = &args.output {
        let mut st = Staging::guarded(dir, &inputs)?;
        for r in rows {
            let rel: Vec<f64> = r
                .comparison
                .per_transient
                .iter()
                .map(|m| m.rel_l2)
                .collect();
            let map = per_point_capture(full, &rel);
            steady_figure(
                &map,
                &format!("{}: relative L2 difference per scan point", r.name),
                ColourBar::linear("relative L2 error against the full model", None)?,
            )?
            .write_png(st.path(&format!("{}_residual_map.png", r.name)))?;
            let mut diff = full.clone();
            for ((d, a), b) in diff.data.iter_mut().zip(&r.capture.data).zip(&full.data) {
                *d = a - b;
            }
            let (_, _, xt, _, _) = xt_image(&diff);
            let m = xt.iter().fold(0.0f64, |acc, v| acc.max(v.abs())).max(1e-30);
            xt_figure(
                &diff,
                &format!("{} − full model, middle row", r.name),
                ColourBar::symmetric("difference per bin", m)?,
            )?
            .write_png(st.path(&format!("{}_residual_xt.png", r.name)))?;
        }
        if confocal && opts.wants("algorithm1") {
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
            // Equal-area hemisphere coordinates of the view direction, camera frame.
            let axes = || -> Result<(Axis, Axis)> {
                Ok((
                    Axis::new(
                        "direction x, equal-area map",
                        Unit::Dimensionless,
                        -1.0,
                        1.0,
                    )?,
                    Axis::new(
                        "direction y, equal-area map",
                        Unit::Dimensionless,
                        -1.0,
                        1.0,
                    )?,
                ))
            };
            let (x, y) = axes()?;
            HeatMap::new(
                "Algorithm 1: depth D(u, v) seen from the central scan point",
                x,
                y,
                ColourBar::linear("depth (m)", None)?,
                res,
                res,
                flip_rows(&m.depth_m),
            )?
            .write_png(st.path("algorithm1_depth_map.png"))?;
            let (x, y) = axes()?;
            HeatMap::new(
                "Algorithm 1: intensity L(u, v) seen from the central scan point",
                x,
                y,
                ColourBar::new("share of τ per pixel", Scale::Gamma(0.5), None)?,
                res,
                res,
                flip_rows(
                    &m.intensity
                        .iter()
                        .map(|&v| if v > 0.0 { v } else { f64::NAN })
                        .collect::<Vec<_>>(),
                ),
            )?
            .write_png(st.path("algorithm1_intensity_map.png"))?;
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
            "rows": rows.iter().map(|r| r.to_json()).collect::<Vec<_>>(),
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
