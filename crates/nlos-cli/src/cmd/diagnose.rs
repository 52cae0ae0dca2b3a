//! `nlos diagnose --scene S --measured M -o report/`: where a simulation and a recording
//! differ, which left-out physics explains it, and the fit before and after (nlos-diagnose).

use crate::output::Staging;
use crate::progress::Progress;
use anyhow::{bail, Context, Result};
use nlos_core::{Capture, TimeAxis, M_PER_PS};
use nlos_diagnose::{
    diagnose, BasisOptions, DiagnoseOptions, Fit, GeometryBasis, LocateOptions, Problem,
};
use nlos_io::figure::{ColourBar, LineFigure, LinePanel, Mark, Series, Unit};
use nlos_io::image::{steady_figure, xt_figure};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// The scene to simulate (rendered once; its expectation is the nominal model).
    #[arg(long, required_unless_present = "nominal", conflicts_with = "nominal")]
    scene: Option<PathBuf>,
    /// Instead of --scene: an already simulated expectation (e.g. `nlos render`'s .h5).
    #[arg(long)]
    nominal: Option<PathBuf>,
    /// The measured capture (photon counts): y-tal HDF5, LCT .mat or Onsite .mat.
    #[arg(long)]
    measured: PathBuf,
    /// A calibration (from `nlos calibrate`) applied to the scene before rendering.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// A measured timing response (.mat with the counts and time variables of
    /// --response-vars) offered as a candidate effect.
    #[arg(long)]
    response: Option<PathBuf>,
    /// Names of the counts and time (seconds) variables in --response.
    #[arg(long, value_delimiter = ',', default_value = "counts_1,t_1")]
    response_vars: Vec<String>,
    /// Use only bins FIRST..LAST of the measured capture.
    #[arg(long, value_delimiter = ',')]
    bins: Option<Vec<usize>>,
    /// Fit time zero with the scale before locating.
    #[arg(long)]
    fit_time_zero: bool,
    /// Also render the scene's geometry components (hidden-surface cells, Phong lobes),
    /// so that a relay-wall pose error, an occluder and a Phong lobe are candidates
    /// (one render per cell; needs --scene).
    #[arg(long)]
    geometry: bool,
    /// Longest edge of a hidden-surface cell of --geometry (m).
    #[arg(long, default_value_t = 0.1)]
    cell_size: f64,
    /// With --geometry: Monte Carlo samples per point of the higher-bounce
    /// (inter-reflection) component, which makes inter-reflection a candidate.
    #[arg(long)]
    interreflection_samples: Option<u64>,
    /// Family-wise false-alarm rate of the located regions.
    #[arg(long, default_value_t = 0.01)]
    alpha: f64,
    /// Parametric bootstrap draws for the region threshold.
    #[arg(long, default_value_t = 400)]
    bootstrap: usize,
    /// Most effects the greedy search accepts.
    #[arg(long, default_value_t = 4)]
    max_effects: usize,
    /// ΔBIC an effect must gain to be accepted.
    #[arg(long, default_value_t = 10.0)]
    bic_threshold: f64,
    /// Seed of the bootstrap.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Report folder: diagnosis.json, diagnosis.txt and PNGs.
    #[arg(short, long)]
    output: PathBuf,
}

/// Samples above which the fit (a Jacobian of ~15 columns) would need too much memory.
const MAX_SAMPLES: usize = 1 << 22;

fn load_response(path: &Path, vars: &[String]) -> Result<(Vec<f64>, f64)> {
    let [counts, t] = vars else {
        bail!("--response-vars: expected two names (counts,time), got {vars:?}");
    };
    let m = nlos_io::mat::read_mat(path)?;
    let y = m
        .get(counts)
        .with_context(|| format!("response {}", path.display()))?
        .data
        .clone();
    let t = &m
        .get(t)
        .with_context(|| format!("response {}", path.display()))?
        .data;
    if t.len() != y.len() || t.len() < 3 {
        bail!(
            "response {}: {counts} has {} samples and {} has {}: expected the same number (≥ 3)",
            path.display(),
            y.len(),
            vars[1],
            t.len()
        );
    }
    let bin_ps = (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64 * 1e12;
    Ok((y, bin_ps))
}

/// A capture on the problem's (possibly cropped) axis holding `values` per bin.
fn as_capture(like: &Capture, p: &Problem, values: &[f64]) -> Capture {
    let mut c = like.clone();
    c.time = TimeAxis {
        bins: p.bins,
        t_start_m: p.t_start_ps * M_PER_PS,
        ..like.time
    };
    c.data = values.iter().map(|&v| v as f32).collect();
    c
}

fn pearson_residuals(p: &Problem, mu: &[f64]) -> Vec<f64> {
    p.y.iter()
        .zip(mu)
        .map(|(y, m)| (y - m) / m.max(1e-9).sqrt())
        .collect()
}

/// Pearson residuals as an x–t slice figure, colour range ±5 σ (diagnose and fit).
pub(crate) fn write_xt(path: &Path, cap: &Capture, title: &str) -> Result<()> {
    xt_figure(
        cap,
        title,
        ColourBar::symmetric("Pearson residual (σ)", 5.0)?,
    )?
    .write_png(path)?;
    Ok(())
}

fn write_map(path: &Path, cap: &Capture, title: &str, zmax: f64) -> Result<()> {
    steady_figure(
        cap,
        title,
        ColourBar::symmetric("deviance z-score per point", zmax)?,
    )?
    .write_png(path)?;
    Ok(())
}

/// Measured counts (yellow dots), the nuisance fit (blue) and the final fit (green) at
/// each of `points`, one panel per point, stacked, over path time.
fn write_fits(
    path: &Path,
    p: &Problem,
    points: &[usize],
    z: &[f64],
    before: &Fit,
    after: &Fit,
) -> Result<()> {
    let span_ps = p.bins as f64 * p.bin_ps;
    let (unit, f) = Unit::time_for_span(span_ps);
    let t = |i: usize| (p.t_start_ps + (i as f64 + 0.5) * p.bin_ps) * f;
    let mut panels = Vec::new();
    for &k in points {
        let row = |v: &[f64]| -> Vec<(f64, f64)> {
            v[k * p.bins..(k + 1) * p.bins]
                .iter()
                .enumerate()
                .map(|(i, &y)| (t(i), y))
                .collect()
        };
        panels.push(LinePanel::new(
            &format!(
                "scan point {k} (z = {:.1})",
                z.get(k).copied().unwrap_or(f64::NAN)
            ),
            vec![
                Series::new("measured", [225, 170, 0], Mark::Dots, row(&p.y))?,
                Series::new("nuisance fit", [40, 90, 220], Mark::Line, row(&before.mu))?,
                Series::new("final fit", [30, 150, 60], Mark::Line, row(&after.mu))?,
            ],
        )?);
    }
    if panels.is_empty() {
        panels.push(LinePanel::new(
            "no scan points",
            vec![Series::new(
                "measured",
                [225, 170, 0],
                Mark::Dots,
                Vec::new(),
            )?],
        )?);
    }
    LineFigure::new(
        "Worst points: measured counts and the fits",
        "path time",
        unit,
        "counts per bin",
        panels,
    )?
    .write_png(path)?;
    Ok(())
}

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    if args.output.exists() && !args.output.is_dir() {
        bail!("report folder {} is a file", args.output.display());
    }
    if !(args.alpha > 0.0 && args.alpha < 1.0) {
        bail!("--alpha must be in (0, 1), got {}", args.alpha);
    }
    if args.bootstrap < 20 {
        bail!(
            "--bootstrap needs at least 20 draws, got {}",
            args.bootstrap
        );
    }
    if args.geometry && args.scene.is_none() {
        bail!("--geometry needs --scene: it renders components of the scene itself");
    }
    let mut inputs = crate::output::Inputs::new();
    inputs
        .add("measured capture", &args.measured)
        .add_opt("scene", args.scene.as_deref())
        .add_opt("nominal capture", args.nominal.as_deref())
        .add_opt("calibration", args.calibration.as_deref())
        .add_opt("response", args.response.as_deref());
    inputs.check_all(
        [
            "diagnosis.json",
            "diagnosis.txt",
            "residual_xt_before.png",
            "residual_xt_after.png",
            "residual_map_before.png",
            "residual_map_after.png",
            "worst_points.png",
        ]
        .map(|f| args.output.join(f)),
    )?;
    let mut measured = nlos_io::load_any(&args.measured)?;
    let raw = measured.clone();
    let mut cal = None;
    if let Some(c) = &args.calibration {
        let loaded = crate::calibration::load(c)?;
        nlos_calib::apply::apply_to_capture(&loaded, &mut measured).with_context(|| {
            format!("calibration {} on {}", c.display(), args.measured.display())
        })?;
        cal = Some(loaded);
    }
    let mut basis = None;
    let (nominal, sim_name) = match (&args.scene, &args.nominal) {
        (Some(scene), _) => {
            let job = crate::calibration::load_job(scene, args.calibration.as_deref(), quiet)?;
            let bar = Progress::new("render", quiet);
            let cb = bar.callback();
            let out = nlos_render::render(&job, &cb)
                .with_context(|| format!("rendering {}", scene.display()))?;
            bar.finish();
            if args.geometry {
                let opts = BasisOptions {
                    cell_size_m: args.cell_size,
                    interreflection_samples: args.interreflection_samples,
                    ..Default::default()
                };
                let bar = Progress::new("geometry components", quiet);
                let cb = bar.callback();
                let b = GeometryBasis::render(&job, &opts, &cb)
                    .with_context(|| format!("--geometry on {}", scene.display()))?;
                bar.finish();
                basis = Some(b.rebinned(&job.setup.time, &measured.time));
            }
            (out.expected, scene.display().to_string())
        }
        (None, Some(n)) => {
            let mut nominal = nlos_io::load_any(n)?;
            if let Some(c) = &cal {
                // The nominal is of the same scan: its points move with the measured ones
                // (its time labels stay: a render's bins are in true path already).
                nlos_core::compare::check_same_geometry(&nominal, &raw, 1e-3).map_err(|e| {
                    anyhow::anyhow!("{} against {}: {e}", n.display(), args.measured.display())
                })?;
                let time = nominal.time;
                nlos_calib::apply::apply_to_capture(c, &mut nominal)?;
                nominal.time = time;
            }
            (nominal, n.display().to_string())
        }
        (None, None) => bail!("give --scene or --nominal"),
    };
    let mut p = Problem::from_captures(&nominal, &measured)
        .with_context(|| format!("{sim_name} against {}", args.measured.display()))?;
    if let Some(b) = basis {
        p = p.with_geometry(b).context("--geometry")?;
    }
    if let Some(b) = &args.bins {
        let [a, z] = crate::args::bin_window(b)?;
        p = p.crop(a, z).context("--bins")?;
    }
    if p.y.len() > MAX_SAMPLES {
        bail!(
            "{}: {} transients x {} bins = {} samples; the fit handles at most {MAX_SAMPLES}: choose a time window with --bins",
            args.measured.display(),
            p.n,
            p.bins,
            p.y.len()
        );
    }
    if let Some(r) = &args.response {
        let (curve, bin_ps) = load_response(r, &args.response_vars)?;
        p = p
            .with_response(&curve, bin_ps)
            .with_context(|| format!("response {}", r.display()))?;
    }
    let opts = DiagnoseOptions {
        fit_time_zero: args.fit_time_zero,
        bic_threshold: args.bic_threshold,
        max_effects: args.max_effects,
        locate: LocateOptions {
            bootstrap: args.bootstrap,
            alpha: args.alpha,
            seed: args.seed,
            ..Default::default()
        },
        ..Default::default()
    };
    let bar = Progress::new("diagnose", quiet);
    let cb = bar.callback();
    let (d, before, after) = diagnose(&p, &opts, &cb)?;
    bar.finish();
    let mut text =
        nlos_diagnose::report::text_report(&d, &sim_name, &args.measured.display().to_string());
    let cal_report = cal.as_ref().map(|c| {
        let u = nlos_diagnose::report::CalibrationUncertainty {
            normal_sigma_deg: c.wall.normal_sigma_deg,
            offset_sigma_m: c.wall.offset_sigma_m,
            time_zero_sigma_m: c.time_zero_sigma_m,
            pose_chi2_per_dof: c.wall.chi2_per_dof,
            delays: nlos_calib::apply::delay_uncertainty(c, &measured, &p.xy).map(|u| {
                nlos_diagnose::report::DelaySigma {
                    time_zero_ps: u.time_zero_ps,
                    d_x_ps: u.d_x_ps,
                    d_y_ps: u.d_y_ps,
                    rms_ps: u.rms_ps,
                }
            }),
        };
        nlos_diagnose::report::calibration_report(&u, &d)
    });
    if let Some((t, _)) = &cal_report {
        text.push_str(t);
    }

    let mut st = Staging::guarded(&args.output, &inputs)?;
    write_xt(
        &st.path("residual_xt_before.png"),
        &as_capture(&measured, &p, &pearson_residuals(&p, &before.mu)),
        "Residuals before the effects (nuisance fit), middle row",
    )?;
    write_xt(
        &st.path("residual_xt_after.png"),
        &as_capture(&measured, &p, &pearson_residuals(&p, &after.mu)),
        "Residuals after the accepted effects, middle row",
    )?;
    let zmax = d
        .before
        .point_z
        .iter()
        .fold(d.before.threshold_z, |a, &b| a.max(b));
    for (name, l, what) in [
        ("before", &d.before, "before the effects"),
        ("after", &d.after, "after the accepted effects"),
    ] {
        let map = as_capture(&measured, &p, &l.point_z);
        let map = Capture {
            time: TimeAxis {
                bins: 1,
                ..map.time
            },
            ..map
        };
        write_map(
            &st.path(&format!("residual_map_{name}.png")),
            &map,
            &format!(
                "Residual map {what} (flagged above z = {:.1})",
                l.threshold_z
            ),
            zmax,
        )?;
    }
    let mut worst: Vec<usize> = (0..p.n).collect();
    worst.sort_by(|&a, &b| d.before.point_z[b].total_cmp(&d.before.point_z[a]));
    worst.truncate(3);
    write_fits(
        &st.path("worst_points.png"),
        &p,
        &worst,
        &d.before.point_z,
        &before,
        &after,
    )?;
    let json = serde_json::json!({
        "simulation": sim_name,
        "measured": args.measured.display().to_string(),
        "calibration": args.calibration.as_ref().map(|c| c.display().to_string()),
        "calibration_uncertainty": cal_report.map(|(_, j)| j),
        "worst_points": worst,
        "diagnosis": d,
    });
    crate::output::write_text_atomic(
        &st.path("diagnosis.json"),
        &serde_json::to_string_pretty(&json)?,
    )?;
    crate::output::write_text_atomic(&st.path("diagnosis.txt"), &text)?;
    let written = st.commit()?;
    if !quiet {
        print!("{text}");
        for w in written {
            eprintln!("  wrote {}", w.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
