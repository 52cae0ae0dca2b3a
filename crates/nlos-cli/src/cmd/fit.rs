//! `nlos fit CAPTURE -o DIR`: the hidden surface and the instrument fitted to a capture
//! with the full forward model (nlos_fit::surface), written as a scene `nlos render`
//! renders, a report, the mesh and pictures.

use crate::args::{check_lengths, parse_lambda, Lambda};
use crate::output::Staging;
use crate::progress::Progress;
use anyhow::{Context, Result};
use nlos_core::{Capture, TimeAxis};
use nlos_fit::surface::{
    default_beam_radius, expected_counts, fit_capture_choosing, scene_files, CaptureFit,
    CaptureFitOptions, FitSettings, HeightField, Instrument, LambdaChoice, SurfaceMaterial,
};
use nlos_io::figure::{Axis, ColourBar, ColourKey, HeatMap, RgbFigure, Unit};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// A capture: y-tal HDF5, LCT .mat or Onsite .mat (any scan pattern, confocal or not).
    capture: PathBuf,
    /// Output folder: scene.json, surface.obj, the scan point files, fit.json, fit.log and
    /// PNGs.
    #[arg(short, long)]
    output: PathBuf,
    /// A calibration (from `nlos calibrate` on the same scan): scan points move onto the
    /// calibrated wall; its jitter, background and Γ map are the fit's start and gain.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Fit only bins FIRST..END (half-open: END is not included), e.g. 600,2048 for the
    /// LCT captures, whose first 600 bins hold the direct return. Default: every bin.
    #[arg(long, value_delimiter = ',')]
    bins: Option<Vec<usize>>,
    /// Cells of the fitted height field along x,y (default 32,32).
    #[arg(long, value_delimiter = ',')]
    resolution: Option<Vec<usize>>,
    /// Coarse-to-fine levels, each halving the cells (default 3).
    #[arg(long)]
    levels: Option<usize>,
    /// Quasi-Newton iterations per round (default 40; 3 rounds per level).
    #[arg(long)]
    iterations: Option<usize>,
    /// Weight of the depth and albedo regulariser: a number, or `auto` (the default):
    /// the largest λ on a decreasing path whose fit brings the deviance to its
    /// expectation (the discrepancy principle).
    #[arg(long, value_parser = parse_lambda)]
    lambda: Option<Lambda>,
    /// Keep the timing response at its start (the calibration's, else a Gaussian).
    #[arg(long)]
    fixed_jitter: bool,
    /// Γ(s) = 1 at every scan point instead of Eq. S14's cos θ/|d − s|² toward the
    /// capture's sensor origin d (used when d sees every scan point; a calibration's Γ
    /// map replaces both). For captures already normalised per scan point.
    #[arg(long)]
    uniform_gain: bool,
    /// Keep time zero at the capture's time axis (a calibrated t0 already applied) instead
    /// of fitting it with the surface.
    #[arg(long)]
    fixed_time_zero: bool,
    /// The surface's reflectance: `lambertian` (the default), `retroreflective` (a
    /// corner-cube sheet returning a beam onto a disk about the laser spot: 1/r² in a
    /// confocal scan; the scene's `corner_cube` material), or `auto` (fit both, keep the
    /// higher likelihood; fit.json lists both).
    #[arg(long, value_enum, default_value = "lambertian")]
    material: MaterialArg,
    /// The retroreflector's beam radius on the wall in metres (default: 1 cm, or 5 % more
    /// than the capture's largest laser-to-sensor-point distance).
    #[arg(long)]
    beam_radius: Option<f64>,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum MaterialArg {
    Lambertian,
    Retroreflective,
    Auto,
}

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    check_lengths(&[
        ("--resolution", args.resolution.as_ref().map(Vec::len), 2),
        ("--bins", args.bins.as_ref().map(Vec::len), 2),
    ])?;
    let mut settings = FitSettings::default();
    if let Some(r) = &args.resolution {
        if r[0] == 0 || r[1] == 0 || r[0] > 1024 || r[1] > 1024 {
            anyhow::bail!("--resolution: expected two cell counts in 1..=1024, got {r:?}");
        }
        settings.resolution = [r[0], r[1]];
    }
    if let Some(l) = args.levels {
        if l == 0 || l > 8 {
            anyhow::bail!("--levels: expected 1..=8, got {l}");
        }
        settings.levels = l;
    }
    if let Some(i) = args.iterations {
        if i == 0 {
            anyhow::bail!("--iterations: expected at least 1");
        }
        settings.iterations = i;
    }
    if let Some(r) = args.beam_radius {
        if !(r.is_finite() && r > 0.0) {
            anyhow::bail!("--beam-radius: expected a radius in metres > 0, got {r}");
        }
        if args.material == MaterialArg::Lambertian {
            anyhow::bail!(
                "--beam-radius applies to a retroreflective fit: add --material retroreflective or auto"
            );
        }
    }
    settings.lambda = match args.lambda.unwrap_or(Lambda::Auto) {
        Lambda::Auto => LambdaChoice::Discrepancy,
        Lambda::Fixed(l) => LambdaChoice::Fixed(l),
    };
    settings.fit_jitter = !args.fixed_jitter;
    settings.fit_t0 = !args.fixed_time_zero;
    let mut inputs = crate::output::Inputs::new();
    inputs
        .add("capture", &args.capture)
        .add_opt("calibration", args.calibration.as_deref());
    inputs.check_all(
        [
            "scene.json",
            "surface.obj",
            "scan_points.csv",
            "laser_points.csv",
            "sensor_points.csv",
            "fit.json",
            "fit.log",
            "depth.png",
            "albedo.png",
            "normals.png",
            "residual_xt_before.png",
            "residual_xt_after.png",
        ]
        .map(|f| args.output.join(f)),
    )?;
    let mut cap = nlos_io::load_any(&args.capture)?;
    let window = match &args.bins {
        Some(b) => {
            if b[0] >= b[1] || b[1] > cap.time.bins {
                anyhow::bail!(
                    "--bins {},{}: expected FIRST < END <= {} (the capture's bins; END is excluded)",
                    b[0],
                    b[1],
                    cap.time.bins
                );
            }
            [b[0], b[1]]
        }
        None => [0, cap.time.bins],
    };
    let mut opts = CaptureFitOptions {
        window: Some(window),
        uniform_gain: args.uniform_gain,
        settings,
        ..CaptureFitOptions::default()
    };
    if let Some(cp) = &args.calibration {
        let cal = crate::calibration::load(cp)?;
        nlos_calib::apply::apply_to_capture(&cal, &mut cap)
            .with_context(|| format!("applying {} to {}", cp.display(), args.capture.display()))?;
        opts.jitter = Some(cal.jitter);
        opts.bias = Some(cal.bias_per_bin);
        let ns = cap.sensors.len();
        if cal.gamma_map.len() == ns && cal.gamma_map.iter().all(|g| g.is_some_and(|v| v > 0.0)) {
            let g: Vec<f64> = cal.gamma_map.iter().map(|g| g.unwrap_or(1.0)).collect();
            let mean = g.iter().sum::<f64>() / ns as f64;
            opts.gamma = Some(
                (0..cap.n_transients())
                    .map(|k| g[cap.pair(k).1] / mean)
                    .collect(),
            );
        } else if !quiet {
            eprintln!("note: the calibration's Γ map does not cover the scan; Γ = 1 everywhere");
        }
    }

    // Open the output folder only once everything above is valid.
    let mut st = Staging::guarded(&args.output, &inputs)?;
    let bar = Progress::new("fit", quiet);
    let cb = bar.callback();
    let mut log_text = String::from("level,round,iteration,objective,step,lambda\n");
    let mut last_print = Instant::now();
    let t0 = Instant::now();
    let cpu0 = nlos_core::clock::process_cpu_seconds();
    let retro = SurfaceMaterial::Retroreflector {
        beam_radius_m: args
            .beam_radius
            .unwrap_or_else(|| default_beam_radius(&cap)),
    };
    let materials = match args.material {
        MaterialArg::Lambertian => vec![SurfaceMaterial::Lambertian],
        MaterialArg::Retroreflective => vec![retro],
        MaterialArg::Auto => vec![SurfaceMaterial::Lambertian, retro],
    };
    let fit = fit_capture_choosing(&cap, &opts, &materials, &cb, &mut |l| {
        log_text.push_str(&format!(
            "{},{},{},{:.9e},{:.6e},{:.6e}\n",
            l.level, l.round, l.iteration, l.objective, l.step, l.lambda
        ));
        if !quiet && (last_print.elapsed().as_secs_f64() >= 5.0 || l.iteration == 1) {
            bar.println(format!(
                "level {} round {} iteration {}: objective {:.6e}, step {:.3e}, λ {:.1e}",
                l.level, l.round, l.iteration, l.objective, l.step, l.lambda
            ));
            last_print = Instant::now();
        }
    })
    .with_context(|| format!("fitting {}", args.capture.display()))?;
    bar.finish();
    let wall_s = t0.elapsed().as_secs_f64();
    let cpu_s = nlos_core::clock::process_cpu_seconds()
        .zip(cpu0)
        .map(|(a, b)| a - b);

    let material = fit.material;
    let files = scene_files(&cap, &fit)?;
    crate::output::write_text_atomic(&st.path("scene.json"), &files.scene)?;
    for (name, text) in &files.files {
        crate::output::write_text_atomic(&st.path(name), text)?;
    }
    crate::output::write_text_atomic(&st.path("fit.log"), &log_text)?;
    let report = report_json(&args, &fit, wall_s, cpu_s);
    crate::output::write_text_atomic(
        &st.path("fit.json"),
        &serde_json::to_string_pretty(&report)?,
    )?;
    write_pictures(&mut st, &cap, &fit, material)?;
    let written = st.commit()?;
    if !quiet {
        let r = &fit.result;
        for t in &fit.material_trials {
            eprintln!(
                "material {}: deviance {:.1} (ratio {:.4}), chi2/dof {:.4}{}{}",
                nlos_fit::surface::material_name(t.material),
                t.deviance,
                t.deviance_ratio,
                t.chi2_per_dof,
                t.vuong_z
                    .map(|z| format!(", Vuong z {z:+.2} against the first"))
                    .unwrap_or_default(),
                if t.material == fit.material {
                    "  <- chosen"
                } else {
                    ""
                }
            );
        }
        eprintln!(
            "fit: {} x {} cells, bins {}..{}: chi2/dof {:.4} (dof {:.0}), deviance ratio {:.4}, λ {:.1e}, {} iterations, {:.1} s",
            r.field.nx, r.field.ny, window[0], window[1], r.chi2_per_dof, r.dof, r.deviance_ratio, r.lambda,
            r.iterations, wall_s
        );
        for f in written {
            eprintln!("  wrote {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn report_json(
    args: &Args,
    fit: &CaptureFit,
    wall_s: f64,
    cpu_s: Option<f64>,
) -> serde_json::Value {
    let mut v = nlos_fit::surface::capture::report_json(fit);
    if let Some(o) = v.as_object_mut() {
        o.insert("capture".into(), args.capture.display().to_string().into());
        o.insert(
            "calibration".into(),
            args.calibration
                .as_ref()
                .map(|p| p.display().to_string())
                .into(),
        );
        o.insert("seconds".into(), wall_s.into());
        o.insert("cpu_seconds".into(), cpu_s.into());
    }
    v
}

/// Cell values as an image, u to the right and v up (row 0 at the top).
fn cell_image(hf: &HeightField, v: impl Fn(usize) -> f64) -> (usize, usize, Vec<f64>) {
    let (w, h) = (hf.nx, hf.ny);
    let mut img = vec![0.0; w * h];
    for i in 0..w {
        for j in 0..h {
            img[(h - 1 - j) * w + i] = v(i * hf.ny + j);
        }
    }
    (w, h, img)
}

/// The wall-frame axes of the height field's cells (m).
fn cell_axes(hf: &HeightField) -> Result<(Axis, Axis)> {
    Ok((
        Axis::new("wall u", Unit::Metre, hf.x0, hf.x0 + hf.nx as f64 * hf.dx)?,
        Axis::new("wall v", Unit::Metre, hf.y0, hf.y0 + hf.ny as f64 * hf.dy)?,
    ))
}

fn write_pictures(
    st: &mut Staging,
    cap: &Capture,
    fit: &CaptureFit,
    material: SurfaceMaterial,
) -> Result<()> {
    let hf = &fit.result.field;
    let depth = |c: usize| {
        let t = hf.cell_triangles(c)[0];
        t.iter().map(|&n| hf.depth[n]).sum::<f64>() / 3.0
    };
    let (x, y) = cell_axes(hf)?;
    let (w, h, img) = cell_image(hf, depth);
    HeatMap::new(
        "Fitted surface: depth",
        x.clone(),
        y.clone(),
        ColourBar::linear("depth along the wall normal (m)", None)?,
        w,
        h,
        img,
    )?
    .write_png(st.path("depth.png"))?;
    let (w, h, img) = cell_image(hf, |c| hf.albedo[c]);
    HeatMap::new(
        "Fitted surface: albedo",
        x.clone(),
        y.clone(),
        ColourBar::linear("albedo (effective)", None)?,
        w,
        h,
        img,
    )?
    .write_png(st.path("albedo.png"))?;
    let normals = hf.cell_normals();
    let mut rgb = Vec::new();
    for row in 0..hf.ny {
        let j = hf.ny - 1 - row;
        for col in 0..hf.nx {
            let n = -normals[col * hf.ny + j];
            for c in [n.x, n.y, n.z] {
                rgb.push((((c + 1.0) * 0.5).clamp(0.0, 1.0) * 255.0).round() as u8);
            }
        }
    }
    RgbFigure::new(
        "Fitted surface: normals",
        x,
        y,
        ColourKey::new(
            "colour: (R, G, B) = (1 + n)/2, n = -normal in (u, v, depth); face-on = (0.5, 0.5, 1)",
        )?,
        hf.nx,
        hf.ny,
        rgb,
    )?
    .write_png(st.path("normals.png"))?;

    let p = &fit.problem;
    let r = &fit.result;
    let after = Instrument::new(
        r.instrument.scale,
        r.instrument.t0_m,
        r.instrument.bias,
        r.instrument.jitter.as_ref(),
        p.bin_m,
    );
    for (name, field, inst, title) in [
        (
            "residual_xt_before.png",
            &fit.start,
            &fit.start_instrument,
            "Residuals of the starting surface, middle row",
        ),
        (
            "residual_xt_after.png",
            hf,
            &after,
            "Residuals of the fitted surface, middle row",
        ),
    ] {
        let mu = expected_counts(p, field, material, inst);
        let [a, b] = fit.window;
        let n = b - a;
        let mut c = cap.clone();
        c.time = TimeAxis {
            bins: n,
            t_start_m: cap.time.t_start_m + a as f64 * cap.time.bin_width_m,
            ..cap.time
        };
        c.data = (0..cap.n_transients())
            .flat_map(|k| {
                let mu = &mu[k * p.bins + a..k * p.bins + b];
                let y = &p.counts[k * p.bins + a..k * p.bins + b];
                y.iter()
                    .zip(mu)
                    .map(|(y, m)| ((y - m) / m.max(1e-9).sqrt()) as f32)
                    .collect::<Vec<_>>()
            })
            .collect();
        super::diagnose::write_xt(&st.path(name), &c, title)?;
    }
    Ok(())
}
