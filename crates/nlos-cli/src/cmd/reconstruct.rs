//! `nlos reconstruct CAPTURE --method ... -o volume.h5`: hidden-scene volumes (nlos-fit)
//! with maximum-intensity projections and a depth map as PNG.

use crate::args::{check_lengths, parse_lambda, Lambda};
use crate::output::Staging;
use crate::progress::Progress;
use anyhow::{Context, Result};
use nlos_fit::{reconstruct_with_report, LambdaRule, Method, Projection, ReconParams, VolumeBox};
use nlos_io::figure::{Axis, ColourBar, HeatMap, Unit};
use nlos_io::hdf5::{write_volume, VolumeFile};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum MethodArg {
    /// Eq. S23: Poisson likelihood + λ·TV, f ≥ 0 (any scan pattern).
    PoissonTv,
    /// Filtered backprojection (Laplacian along depth).
    Fbp,
    /// Backprojection.
    Bp,
    /// Light-cone transform (confocal square grids).
    Lct,
    /// f-k (Stolt) migration (confocal square grids).
    Fk,
    /// Phasor fields (Liu et al. 2019; the fast Rayleigh–Sommerfeld form of Liu et al.
    /// 2020 on regular grids, the exact phasor backprojection otherwise).
    Pf,
}

#[derive(clap::Args)]
pub struct Args {
    /// A capture: y-tal HDF5, LCT .mat or Onsite .mat.
    capture: PathBuf,
    #[arg(long, value_enum)]
    method: MethodArg,
    /// Output volume (.h5); PNGs `<stem>_front/side/top/depth.png` go beside it.
    #[arg(short, long)]
    output: PathBuf,
    /// Voxels along x,y,z [default: 64,64,64].
    #[arg(long, value_delimiter = ',', value_name = "NX,NY,NZ")]
    resolution: Option<Vec<usize>>,
    /// Volume box in the wall frame: xmin,ymin,zmin,xmax,ymax,zmax (m). Default: the
    /// scanned area and the depths the time window sees.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    volume: Option<Vec<f64>>,
    /// Use only bins FIRST up to LAST, LAST excluded (0-based; e.g. 600,2048 for the LCT
    /// captures, whose first 600 bins hold the direct return) [default: chosen from the
    /// data, from after the direct return to where the signal ends, and printed; all
    /// bins when no signal stands out].
    #[arg(long, value_delimiter = ',', value_name = "FIRST,LAST")]
    bins: Option<Vec<usize>>,
    /// LCT Wiener SNR [default: 0.8].
    #[arg(long)]
    snr: Option<f64>,
    /// λ of Eq. S23 (Poisson-TV): a number, or `auto` (the default) for Poisson thinning
    /// cross-validation (nlos_fit::poisson_tv::solve_cv_lambda; needs photon counts).
    #[arg(long, value_parser = parse_lambda)]
    lambda: Option<Lambda>,
    /// Poisson-TV iterations (at most; it stops earlier when the relative change is
    /// below 1e-4) [default: 50].
    #[arg(long)]
    iterations: Option<usize>,
    /// Background counts per bin b (Poisson-TV) [default: 1e-3, or the calibration's
    /// background with --calibration].
    #[arg(long)]
    bias: Option<f64>,
    /// A calibration (from `nlos calibrate` on the same scan): scan points move onto the
    /// calibrated wall, and Poisson-TV folds in the fitted jitter and background.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Phasor fields: the virtual wavelength, metres of optical path (default 4 × the
    /// scan spacing; at least 2 ×).
    #[arg(long, value_name = "M")]
    wavelength: Option<f64>,
    /// Phasor fields: cycles of the virtual wave (its Gaussian envelope σ = cycles·λ/6;
    /// default 4).
    #[arg(long)]
    cycles: Option<f64>,
}

fn peak_memory_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    let (dest, stem, _) = crate::output::h5_output(&args.output)?;
    let method = match args.method {
        MethodArg::PoissonTv => Method::PoissonTv,
        MethodArg::Fbp => Method::Fbp,
        MethodArg::Bp => Method::Bp,
        MethodArg::Lct => Method::Lct,
        MethodArg::Fk => Method::Fk,
        MethodArg::Pf => Method::Pf,
    };
    if !matches!(method, Method::Pf) && (args.wavelength.is_some() || args.cycles.is_some()) {
        anyhow::bail!("--wavelength and --cycles apply to --method pf");
    }
    check_lengths(&[
        ("--resolution", args.resolution.as_ref().map(Vec::len), 3),
        ("--volume", args.volume.as_ref().map(Vec::len), 6),
        ("--bins", args.bins.as_ref().map(Vec::len), 2),
    ])?;
    let mut p = ReconParams::default();
    if let Some(r) = &args.resolution {
        p.resolution = [r[0], r[1], r[2]];
    }
    if let Some(v) = &args.volume {
        p.volume = Some(VolumeBox {
            min: [v[0], v[1], v[2]],
            max: [v[3], v[4], v[5]],
        });
    }
    if let Some(b) = &args.bins {
        p.bin_range = Some([b[0], b[1]]);
    }
    if let Some(s) = args.snr {
        p.lct_snr = s;
    }
    match args.lambda.unwrap_or(Lambda::Auto) {
        Lambda::Auto => p.lambda_rule = LambdaRule::CrossValidation,
        Lambda::Fixed(l) => p.tv_lambda = l,
    }
    if let Some(i) = args.iterations {
        p.iterations = i;
    }
    if let Some(b) = args.bias {
        p.bias = b;
    }
    if let Some(w) = args.wavelength {
        p.phasor.wavelength_m = Some(w);
    }
    if let Some(c) = args.cycles {
        p.phasor.cycles = c;
    }

    let mut inputs = crate::output::Inputs::new();
    inputs
        .add("capture", &args.capture)
        .add_opt("calibration", args.calibration.as_deref());
    inputs.check(&args.output)?;
    for v in ["front", "side", "top", "depth"] {
        inputs.check(&dest.join(format!("{stem}_{v}.png")))?;
    }

    let t_load = Instant::now();
    let mut cap = nlos_io::load_any(&args.capture)?;
    let mut warnings = Vec::new();
    if cap.time.t_start_m < 0.0 {
        warnings.push(format!(
            "the time axis starts at a negative optical path ({:.4} m): its first bins can \
             hold no light from the hidden scene",
            cap.time.t_start_m
        ));
    }
    if matches!(method, Method::Lct | Method::Fk) && cap.time.timing.includes_device_legs() {
        warnings.push(format!(
            "{} assumes a time axis of wall-to-wall path; this capture's counts the device \
             legs |l−o| + |d−s|, which are removed per transient by moving each sample to \
             the nearest bin (up to half a bin of timing error); convert the capture to \
             exclude them for exact timing",
            method.name()
        ));
    }
    for w in &warnings {
        eprintln!("warning: {}: {w}", args.capture.display());
    }
    let mut gain_note = None;
    if let Some(cp) = &args.calibration {
        let cal = crate::calibration::load(cp)?;
        nlos_calib::apply::apply_to_capture(&cal, &mut cap)
            .with_context(|| format!("applying {} to {}", cp.display(), args.capture.display()))?;
        p.jitter = Some(cal.jitter);
        if args.bias.is_none() {
            p.bias = cal.bias_per_bin;
        }
        // Eq. S14's Γ(s): the linear methods get a gain-flattened capture; Poisson-TV keeps
        // the counts as measured (rescaled counts are no longer Poisson, Eq. S18).
        let note: std::result::Result<String, String> = if matches!(method, Method::PoissonTv) {
            Err(
                "Poisson-TV fits the counts as measured: the calibration's Γ map is not applied"
                    .into(),
            )
        } else {
            nlos_calib::apply::flatten_gain(&cal, &mut cap).map(|mean| {
                gain_note = Some(mean);
                format!("Γ map applied: each transient divided by Γ(s)/{mean:.4e}")
            })
        };
        if !quiet {
            eprintln!("note: {}", note.unwrap_or_else(|e| e));
        }
    }
    let mut window_note = serde_json::Value::Null;
    if args.bins.is_none() {
        let w = nlos_fit::window::signal_window(&cap);
        if let Some(w) = w {
            p.bin_range = Some(w.bins);
        }
        let text = match w {
            Some(w) => format!(
                "bins {}..{} of {} (chosen from the data{}, to where the signal ends; \
                 --bins overrides)",
                w.bins[0],
                w.bins[1],
                cap.time.bins,
                w.direct_end
                    .map(|e| format!(": after the direct return, which ends at bin {e}"))
                    .unwrap_or_default()
            ),
            None => format!(
                "all {} bins (no signal stands out from the floor; --bins chooses a window)",
                cap.time.bins
            ),
        };
        if !quiet {
            eprintln!("time window: {text}");
        }
        window_note = text.into();
    }
    let load_s = t_load.elapsed().as_secs_f64();
    let bar = Progress::new(method.name(), quiet);
    let t0 = Instant::now();
    let cb = bar.callback();
    let (vol, report) = reconstruct_with_report(&cap, method, &p, &cb).with_context(|| {
        format!(
            "reconstructing {} with {}",
            args.capture.display(),
            method.name()
        )
    })?;
    bar.finish();
    let secs = t0.elapsed().as_secs_f64();

    let mut st = Staging::guarded(&dest, &inputs)?;
    let info = serde_json::json!({
        "capture": args.capture.display().to_string(),
        "calibration": args.calibration.as_ref().map(|p| p.display().to_string()),
        "gamma_flattened_mean": gain_note,
        "method": method.name(),
        "resolution": p.resolution,
        "bin_range": p.bin_range,
        "lct_snr": p.lct_snr,
        "tv_lambda": report.as_ref().map(|r| r.lambda).unwrap_or(p.tv_lambda),
        "lambda_rule": p.lambda_rule,
        "lambda_search": report.as_ref().map(|r| {
            r.lambda_search
                .iter()
                .map(|t| [t.lambda, t.heldout_deviance])
                .collect::<Vec<_>>()
        }),
        "lambda_search_iterations": report.as_ref().map(|r| {
            r.lambda_search
                .iter()
                .map(|t| t.iterations)
                .collect::<Vec<_>>()
        }),
        "seconds": secs,
        "objective": report.as_ref().map(|r| r.objective.clone()),
    });
    let mut info = info;
    if !warnings.is_empty() {
        info["warnings"] = warnings.clone().into();
    }
    if !window_note.is_null() {
        info["bin_window"] = window_note;
    }
    write_volume(
        st.path(&format!("{stem}.h5")),
        &VolumeFile {
            dims: vol.dims,
            bbox_min: vol.bbox.min,
            bbox_max: vol.bbox.max,
            data: vol.data.clone(),
            method: method.name().to_string(),
            info: info.to_string(),
        },
    )?;
    let (lo, hi) = (vol.bbox.min, vol.bbox.max);
    let ax = |q: &str, a: f64, b: f64| Axis::new(q, Unit::Metre, a, b);
    // The MIPs' layouts (Volume::mip): front and top have x mirrored (seen from the
    // wall), top has depth growing downwards.
    for (name, proj, x, y, along) in [
        (
            "front",
            Projection::Front,
            ax("x", hi[0], lo[0])?,
            ax("y", lo[1], hi[1])?,
            "depth z",
        ),
        (
            "side",
            Projection::Side,
            ax("depth z", lo[2], hi[2])?,
            ax("y", lo[1], hi[1])?,
            "x",
        ),
        (
            "top",
            Projection::Top,
            ax("x", hi[0], lo[0])?,
            ax("depth z", hi[2], lo[2])?,
            "y",
        ),
    ] {
        let img = vol.mip(proj);
        let vals: Vec<f64> = img.data.iter().map(|&v| v.max(0.0) as f64).collect();
        HeatMap::new(
            &format!("{stem}: {name} MIP ({})", method.name()),
            x,
            y,
            ColourBar::linear(&format!("maximum over {along} (a.u.)"), None)?,
            img.cols,
            img.rows,
            vals,
        )?
        .write_png(st.path(&format!("{stem}_{name}.png")))?;
    }
    let depth = vol.depth_map(0.1);
    let vals: Vec<f64> = depth.data.iter().map(|&v| v as f64).collect();
    HeatMap::new(
        &format!("{stem}: depth of the brightest voxel ({})", method.name()),
        ax("x", hi[0], lo[0])?,
        ax("y", lo[1], hi[1])?,
        ColourBar::linear("depth z (m)", Some((lo[2], hi[2])))?,
        depth.cols,
        depth.rows,
        vals,
    )?
    .write_png(st.path(&format!("{stem}_depth.png")))?;
    let written = st.commit()?;
    if !quiet {
        eprintln!(
            "{}: {}x{}x{} voxels in {:.2} s (load {:.2} s), peak memory {} MB",
            method.name(),
            vol.dims[0],
            vol.dims[1],
            vol.dims[2],
            secs,
            load_s,
            peak_memory_mb()
                .map(|m| format!("{m:.0}"))
                .unwrap_or_else(|| "?".into())
        );
        if let Some(r) = report.as_ref().filter(|r| !r.lambda_search.is_empty()) {
            eprintln!(
                "  λ = {:.4e} by cross-validation over {} values",
                r.lambda,
                r.lambda_search.len()
            );
        }
        for f in written {
            eprintln!("  wrote {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
