//! `nlos render SCENE -o OUT.h5`: the Eq. S13 renderer with the S18–S21 sensor.

use crate::output::Staging;
use crate::progress::Progress;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Scene file (JSON; see docs/scene-format.md).
    scene: PathBuf,
    /// Output capture (.h5, y-tal layout). Previews (PNG, EXR) and a JSON record of the
    /// run are written beside it with the same stem.
    #[arg(short, long)]
    output: PathBuf,
    /// Worker threads (overrides the scene; 0 = all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Seed of path sampling and sensor noise (overrides the scene).
    #[arg(long)]
    seed: Option<u64>,
    /// A calibration (from `nlos calibrate`): the wall takes the calibrated pose, the
    /// sensor the fitted jitter and background, the time axis the time zero, and Γ the
    /// calibrated map when it covers every sensor point.
    #[arg(long)]
    calibration: Option<PathBuf>,
}

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    let (dest_dir, stem, ext) = crate::output::h5_output(&args.output)?;

    let t0 = Instant::now();
    let mut job = match &args.calibration {
        None => nlos_render::scene::load_scene(&args.scene)?,
        Some(cal_path) => {
            let cal = crate::calibration::load(cal_path)?;
            let file = args.scene.display().to_string();
            let text = std::fs::read_to_string(&args.scene)
                .with_context(|| format!("cannot read {file}"))?;
            let mut scene = nlos_render::scene::parse_scene_file(&text, &file)?;
            crate::calibration::apply_to_scene(&cal, &mut scene);
            let base = args
                .scene
                .parent()
                .map(Path::to_path_buf)
                .unwrap_or_default();
            let mut job = nlos_render::scene::compile_scene(&scene, &file, &base)?;
            for note in crate::calibration::apply_to_job(&cal, &mut job) {
                if !quiet {
                    eprintln!("note: {note}");
                }
            }
            job
        }
    };
    if let Some(t) = args.threads {
        job.settings.threads = t;
    }
    if let Some(s) = args.seed {
        job.settings.seed = s;
        job.sensor.seed = s;
    }
    let load_s = t0.elapsed().as_secs_f64();

    let bar = Progress::new("render", quiet);
    let t1 = Instant::now();
    let cb = bar.callback();
    let out = nlos_render::render(&job, &cb)
        .with_context(|| format!("rendering {}", args.scene.display()))?;
    bar.finish();
    let render_s = t1.elapsed().as_secs_f64();

    let t2 = Instant::now();
    let mut staging = Staging::new(&dest_dir)?;
    let scene_text = std::fs::read_to_string(&args.scene).unwrap_or_default();
    let mut main = out.expected.clone();
    main.scene_info = Some(scene_text.clone());
    nlos_io::hdf5::write_capture(&staging.path(&format!("{stem}.{ext}")), &main)?;
    let extra = [
        ("counts", &out.counts),
        ("direct", &out.direct),
        ("direct_counts", &out.direct_counts),
        ("three_bounce", &out.three_bounce),
        ("stderr", &out.std_error),
    ];
    for (name, cap) in extra {
        if let Some(c) = cap {
            nlos_io::hdf5::write_capture(&staging.path(&format!("{stem}.{name}.{ext}")), c)?;
        }
    }
    nlos_io::image::write_previews(&main, staging.dir(), &stem)?;
    let write_s = t2.elapsed().as_secs_f64();

    let record = serde_json::json!({
        "nlos_version": env!("CARGO_PKG_VERSION"),
        "scene_file": args.scene.display().to_string(),
        "scene": serde_json::from_str::<serde_json::Value>(&scene_text).unwrap_or(serde_json::Value::Null),
        "calibration": args.calibration.as_ref().map(|p| p.display().to_string()),
        "seed": job.settings.seed,
        "sensor_seed": job.sensor.seed,
        "threads": job.settings.threads,
        "method": format!("{:?}", job.settings.method),
        "timings_s": { "load": load_s, "render": render_s, "write": write_s },
        "stats": {
            "shadow_rays": out.stats.shadow_rays,
            "paths": out.stats.paths,
            "energy_binned": out.stats.energy_binned,
            "energy_out_of_window": out.stats.energy_out_of_window,
        },
    });
    crate::output::write_text_atomic(
        &staging.path(&format!("{stem}.json")),
        &serde_json::to_string_pretty(&record)?,
    )?;
    let written = staging.commit()?;
    if !quiet {
        eprintln!(
            "rendered {} transients x {} bins in {:.2} s ({} shadow rays)",
            out.expected.n_transients(),
            out.expected.time.bins,
            render_s,
            out.stats.shadow_rays
        );
        for p in written {
            eprintln!("  wrote {}", p.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
