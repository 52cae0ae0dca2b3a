//! `nlos calibrate DIRECT -o calibration.json`: relay-wall pose, time zero, jitter and Γ
//! from direct-return histograms (nlos-calib).

use anyhow::{bail, Context, Result};
use nlos_calib::galvo::{BeamRay, GalvoReport, GalvoSpec};
use nlos_calib::{
    calibrate, calibrate_beams, calibrate_galvo, time_zero_from_table, CalibrateOptions,
    GalvoModel, TimeZero,
};
use nlos_core::{DVec3, PathTiming, M_PER_PS};
use nlos_io::generic::{self, GenericTime, Layout};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Clone, Copy, clap::ValueEnum)]
enum LayoutArg {
    /// Decided by which axis has the geometry's spot count.
    Auto,
    /// N × T: one row per spot.
    SpotsByBins,
    /// T × N: one column per spot.
    BinsBySpots,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum GalvoModelArg {
    /// The model as the galvo file states it (absent fields: y mirror first, no
    /// separation, no offsets).
    Given,
    /// Fit what the file leaves out (mirror order, separation, offsets): every
    /// candidate model is fitted with the wall and the lowest BIC chosen.
    Auto,
}

#[derive(clap::Args)]
pub struct Args {
    /// A capture of direct returns o → l → d (e.g. `nlos render`'s `<stem>.direct.h5`);
    /// its time axis must count the device legs. With `--bin-width-ps`: a generic
    /// histogram array instead (docs/io.md, "Generic captures").
    direct: PathBuf,
    /// Read DIRECT as a generic N × T (or T × N) array of direct-return histograms in a
    /// .npy, .csv/.txt, .mat or HDF5 file, with this bin width (ps). Its geometry comes
    /// from `--spots` or `--voltages` + `--galvo`.
    #[arg(long)]
    bin_width_ps: Option<f64>,
    /// Time of the left edge of bin 0 of a generic array (ps of optical path, device
    /// legs included) [default: 0].
    #[arg(long, requires = "bin_width_ps")]
    t_start_ps: Option<f64>,
    /// The variable (.mat) or dataset (HDF5) of DIRECT holding the histograms, when
    /// there are several 2-D ones.
    #[arg(long, requires = "bin_width_ps")]
    var: Option<String>,
    /// Which axis of the generic array is the spot axis.
    #[arg(long, value_enum, default_value = "auto", requires = "bin_width_ps")]
    layout: LayoutArg,
    /// Spot positions on the wall (m), N × 3 or 3 × N, in capture order (.npy, .csv,
    /// .mat, HDF5): the rays are laser origin → spot.
    #[arg(long, requires = "bin_width_ps", conflicts_with_all = ["voltages", "beam_directions"])]
    spots: Option<PathBuf>,
    /// The variable of `--spots` to read when the file holds several.
    #[arg(long, requires = "spots")]
    spots_var: Option<String>,
    /// Laser origin x,y,z (m) [default: the capture's; 0,0,0 for a generic array].
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    laser_origin: Option<DVec3>,
    /// Detector origin x,y,z (m) [default: the capture's; the laser origin for a generic
    /// array].
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    detector_origin: Option<DVec3>,
    /// Time zero (measured path = true path + δ): `fit` (fitted with the wall; its
    /// correlation with the pose is reported), a value with its unit (`120ps`, `0.5ns`,
    /// `0.036m`), or `table FILE`: a CSV of measured time ↔ distance pairs with a header
    /// naming `time_ps` (or `time_ns`) and `path_m` (or `distance_m`, one-way: path =
    /// 2·distance) [default: 0, the capture's axis is absolute].
    #[arg(long, num_args = 1..=2, value_names = ["fit|VALUE|table", "FILE"])]
    time_zero: Vec<String>,
    /// Refuse a wall whose normal is further than this from the line of sight (degrees).
    #[arg(long, default_value_t = 60.0)]
    max_tilt_deg: f64,
    /// Write an implausible calibration (tilt beyond `--max-tilt-deg`, most points
    /// outliers) with warnings instead of refusing it.
    #[arg(long)]
    allow_implausible: bool,
    /// Where to write the calibration (JSON read by render, reconstruct and diagnose).
    #[arg(short, long)]
    output: PathBuf,
    /// ρ·A_s/π, turning direct counts into Γ(s) (Eq. S14); 1 gives a relative Γ map.
    #[arg(long, default_value_t = 1.0)]
    gamma_scale: f64,
    /// Galvo voltages (Vx, Vy) of each transient, in capture order: a CSV of `vx,vy`
    /// rows (V; an optional header line, `#` comments) or a .mat with one 2×N variable
    /// (as onsite/jitter_galvo_voltages.mat). The rays then come from `--galvo`, not
    /// from the capture's scan points. Needs `--galvo`. Also .npy, HDF5, and N × 2 or
    /// 2 × N arrays with `--voltages-var`.
    #[arg(long, requires = "galvo", conflicts_with = "beam_directions")]
    voltages: Option<PathBuf>,
    /// The variable of `--voltages` to read when the file holds several.
    #[arg(long, requires = "voltages")]
    voltages_var: Option<String>,
    /// The galvo model: a galvo-parameter JSON (docs/calibration.md §3: `beta` 2×2
    /// rad/V and `epsilon` rad of θ = ε + β·V; optional `order` x_first|y_first|fit,
    /// `separation_m` and `offset_rad` [θx, θy], each a value or "fit"), or a .mat with
    /// `beta` and `epsilon` as onsite/galvo_parameters.mat. The capture's laser and
    /// detector origins are then taken in the galvo frame (z along the undeflected beam).
    #[arg(long, requires = "voltages")]
    galvo: Option<PathBuf>,
    /// `given`: the galvo file's model; `auto`: fit the mirror order, separation and
    /// offsets the file does not state, choosing among the candidates by BIC (each one's
    /// path residual, χ²/dof and BIC are printed and written to `quality.galvo`).
    #[arg(long, value_enum, default_value = "given", requires = "galvo")]
    galvo_model: GalvoModelArg,
    /// Per-spot beams instead of a galvo model: N rows of `ox,oy,oz,wx,wy,wz[,s_m]`
    /// (where the beam leaves the scanner, m, its unit direction, and optionally the path
    /// it travelled inside the scanner beyond the undeflected beam's, m) or of `wx,wy,wz`
    /// (from the laser origin), in capture order (.csv with an optional header, .npy,
    /// .mat, HDF5).
    #[arg(long)]
    beam_directions: Option<PathBuf>,
    /// The variable of `--beam-directions` to read when the file holds several.
    #[arg(long, requires = "beam_directions")]
    beam_directions_var: Option<String>,
}

/// The galvo model from a .mat (`beta`, `epsilon`: MATLAB column-major; the built-in
/// geometry, or all of it fitted with `auto`) or a galvo-parameter JSON.
fn load_galvo(path: &Path, mode: GalvoModelArg, quiet: bool) -> Result<GalvoSpec> {
    if path.extension().and_then(|e| e.to_str()) == Some("mat") {
        let m = nlos_io::mat::read_mat(path)?;
        let b = m.get_dims("beta", &[2, 2])?;
        let e = m.get("epsilon")?;
        if e.data.len() != 2 {
            bail!(
                "galvo model {}: variable `epsilon`: expected 2 values (rad), got size {:?}",
                path.display(),
                e.dims
            );
        }
        let g = GalvoModel {
            beta: [[b.data[0], b.data[2]], [b.data[1], b.data[3]]],
            epsilon: [e.data[0], e.data[1]],
        };
        g.validate()
            .with_context(|| format!("galvo model {}", path.display()))?;
        return Ok(match mode {
            GalvoModelArg::Given => GalvoSpec::given(g, Default::default()),
            GalvoModelArg::Auto => GalvoSpec::fit_all(g),
        });
    }
    let text = crate::output::read_text_input(path, "galvo model")?;
    let name = path.display().to_string();
    let spec = match mode {
        GalvoModelArg::Given => GalvoSpec::from_json(&text, &name)?,
        GalvoModelArg::Auto => GalvoSpec::from_json_fitting_absent(&text, &name)?,
    };
    if mode == GalvoModelArg::Given && spec.has_free() && !quiet {
        eprintln!(
            "note: galvo file {name} asks for parameters to be fitted (\"fit\"): choosing by BIC"
        );
    }
    Ok(spec)
}

/// Per-spot beams: N × 7 (origin, direction, internal path), N × 6 (origin,
/// direction) or N × 3 (direction from `o`).
fn load_beams(path: &Path, var: Option<&str>, o: DVec3) -> Result<Vec<BeamRay>> {
    let file = path.display();
    let m = generic::read_matrix(path, var)?;
    let m = if matches!(m.cols, 3 | 6 | 7) {
        m
    } else if matches!(m.rows, 3 | 6 | 7) {
        m.transposed()
    } else {
        bail!(
            "beam directions {file}: expected N × 7 (ox,oy,oz,wx,wy,wz,s_m), N × 6 (ox,oy,oz,wx,wy,wz) or N × 3 (wx,wy,wz) values, got {} × {}",
            m.rows,
            m.cols
        );
    };
    let mut out = Vec::with_capacity(m.rows);
    for k in 0..m.rows {
        let at = |c: usize| m.at(k, c);
        let (origin, dir) = if m.cols >= 6 {
            (
                DVec3::new(at(0), at(1), at(2)),
                DVec3::new(at(3), at(4), at(5)),
            )
        } else {
            (o, DVec3::new(at(0), at(1), at(2)))
        };
        let internal = if m.cols == 7 { at(6) } else { 0.0 };
        if !(origin.is_finite()
            && dir.is_finite()
            && internal.is_finite()
            && (dir.length() - 1.0).abs() < 1e-3)
        {
            bail!(
                "beam directions {file}: spot {k}: expected a finite origin, path and a unit direction (|w| within 1e-3 of 1), got origin {origin:?}, direction {dir:?} (|w| = {:.6}), path {internal}",
                dir.length()
            );
        }
        out.push(BeamRay {
            origin,
            dir: dir.normalize(),
            internal_path_m: internal,
        });
    }
    Ok(out)
}

/// The galvo models, one line each, the chosen one marked.
fn print_galvo(rep: &GalvoReport) {
    eprintln!(
        "galvo model ({}; BIC over the {} spots every model keeps; * chosen):",
        if rep.selection == "bic" {
            "chosen by BIC"
        } else {
            "given"
        },
        rep.bic_points
    );
    eprintln!(
        "  {:<28} {:>9} {:>9} {:>11}  separation        offsets x, y",
        "model", "RMS (mm)", "χ²/dof", "BIC"
    );
    for m in &rep.models {
        let sep = match m.separation_sigma_m {
            Some(s) => format!("{:.2} ± {:.2} mm", 1e3 * m.separation_m, 1e3 * s),
            None => format!("{:.2} mm", 1e3 * m.separation_m),
        };
        let off = match m.offset_sigma_rad {
            Some(s) => format!(
                "{:+.3} ± {:.3}, {:+.3} ± {:.3} mrad",
                1e3 * m.offset_rad[0],
                1e3 * s[0],
                1e3 * m.offset_rad[1],
                1e3 * s[1]
            ),
            None => format!(
                "{:+.3}, {:+.3} mrad",
                1e3 * m.offset_rad[0],
                1e3 * m.offset_rad[1]
            ),
        };
        match &m.note {
            Some(n) => eprintln!("  {:<28} not fitted: {n}", m.name),
            None => eprintln!(
                "{} {:<28} {:>9.3} {:>9.2} {:>11.1}  {sep:<17} {off}",
                if m.selected { "*" } else { " " },
                m.name,
                m.path_rms_mm,
                m.chi2_per_dof,
                m.bic.unwrap_or(f64::NAN)
            ),
        }
    }
}

fn parse_vec3(s: &str) -> std::result::Result<DVec3, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| format!("expected x,y,z in metres, got `{s}`: {e}"))?;
    match v[..] {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(DVec3::new(x, y, z)),
        _ => Err(format!(
            "expected three finite numbers x,y,z in metres, got `{s}`"
        )),
    }
}

/// A length with its unit: `ps`, `ns` (of light travel) or `m`/`mm` (of path).
fn parse_length_m(s: &str) -> Result<f64> {
    let t = s.trim();
    let (num, scale) = if let Some(n) = t.strip_suffix("ps") {
        (n, M_PER_PS)
    } else if let Some(n) = t.strip_suffix("ns") {
        (n, 1e3 * M_PER_PS)
    } else if let Some(n) = t.strip_suffix("mm") {
        (n, 1e-3)
    } else if let Some(n) = t.strip_suffix('m') {
        (n, 1.0)
    } else {
        bail!("--time-zero `{s}`: expected `fit`, `table FILE`, or a value with its unit (`120ps`, `0.5ns`, `0.036m`)");
    };
    let v: f64 = num
        .trim()
        .parse()
        .with_context(|| format!("--time-zero `{s}`: `{num}` is not a number"))?;
    if !v.is_finite() {
        bail!("--time-zero `{s}`: not finite");
    }
    Ok(v * scale)
}

/// Pairs (measured path, true path) in metres from a time ↔ distance CSV.
fn load_time_table(path: &Path) -> Result<Vec<(f64, f64)>> {
    let file = path.display();
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read time-zero table {file}"))?;
    let mut cols: Option<(usize, f64, usize, f64)> = None;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let Some((ti, ts, pi, ps)) = cols else {
            let find = |names: &[(&str, f64)]| {
                fields.iter().enumerate().find_map(|(k, f)| {
                    names
                        .iter()
                        .find(|(n, _)| f.eq_ignore_ascii_case(n))
                        .map(|(_, s)| (k, *s))
                })
            };
            let t = find(&[("time_ps", M_PER_PS), ("time_ns", 1e3 * M_PER_PS)]);
            let p = find(&[("path_m", 1.0), ("distance_m", 2.0)]);
            match (t, p) {
                (Some((ti, ts)), Some((pi, ps))) => cols = Some((ti, ts, pi, ps)),
                _ => bail!(
                    "time-zero table {file} line {}: expected a header naming `time_ps` (or `time_ns`) and `path_m` (or one-way `distance_m`), got `{line}`",
                    i + 1
                ),
            }
            continue;
        };
        let get = |k: usize| {
            fields
                .get(k)
                .and_then(|f| f.parse::<f64>().ok())
                .filter(|v| v.is_finite())
        };
        match (get(ti), get(pi)) {
            (Some(t), Some(p)) => out.push((t * ts, p * ps)),
            _ => bail!(
                "time-zero table {file} line {}: expected finite numbers in columns {} and {}, got `{line}`",
                i + 1,
                ti + 1,
                pi + 1
            ),
        }
    }
    if out.is_empty() {
        bail!("time-zero table {file}: no rows after the header");
    }
    Ok(out)
}

/// What `--time-zero` asks for; the table's fit is printed unless quiet.
fn time_zero(args: &Args, quiet: bool) -> Result<TimeZero> {
    let v: Vec<&str> = args.time_zero.iter().map(String::as_str).collect();
    Ok(match v[..] {
        [] => TimeZero::Known { offset_m: 0.0 },
        ["fit"] => TimeZero::Estimate,
        ["table", file] => {
            let t = time_zero_from_table(&load_time_table(Path::new(file))?)
                .with_context(|| format!("time-zero table {file}"))?;
            if !quiet {
                eprintln!(
                    "time zero from {file}: {:.2} ± {:.2} ps ({} rows, RMS {:.2} ps, slope {:.5})",
                    t.offset_m / M_PER_PS,
                    t.sigma_m / M_PER_PS,
                    t.rows,
                    t.rms_m / M_PER_PS,
                    t.slope
                );
            }
            if (t.slope - 1.0).abs() > 0.01 && t.rows > 2 {
                eprintln!(
                    "warning: time-zero table {file}: measured path grows {:.4}× as fast as the true path; is the bin width right?",
                    t.slope
                );
            }
            TimeZero::Measured {
                offset_m: t.offset_m,
                sigma_m: t.sigma_m,
            }
        }
        ["table"] => bail!("--time-zero table: expected a FILE after `table`"),
        [value] => TimeZero::Known {
            offset_m: parse_length_m(value)?,
        },
        _ => bail!(
            "--time-zero {}: expected `fit`, `table FILE` or a value with its unit",
            v.join(" ")
        ),
    })
}

/// (Vx, Vy) per transient from a CSV (`vx,vy` rows) or a .mat with one 2×N variable.
fn load_voltages(path: &Path, var: Option<&str>) -> Result<Vec<[f64; 2]>> {
    let file = path.display();
    let ext = path.extension().and_then(|e| e.to_str());
    if var.is_some() || matches!(ext, Some("npy" | "h5" | "hdf5")) {
        return Ok(generic::read_voltages(path, var)?);
    }
    if ext == Some("mat") {
        let m = nlos_io::mat::read_mat(path)?;
        let vars: Vec<&str> = m.names().collect();
        let two: Vec<&str> = vars
            .iter()
            .copied()
            .filter(|n| m.get(n).is_ok_and(|a| a.dims.len() == 2 && a.dims[0] == 2))
            .collect();
        let [name] = two[..] else {
            bail!(
                "voltages {file}: expected exactly one 2×N variable (Vx, Vy per column), found {} among {vars:?}",
                two.len()
            );
        };
        let a = m.get(name)?;
        return Ok(a.data.chunks_exact(2).map(|c| [c[0], c[1]]).collect());
    }
    let text = crate::output::read_text_input(path, "voltages")?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let cols: Vec<&str> = line.split(',').map(str::trim).collect();
        let parsed: Vec<Option<f64>> = cols.iter().map(|c| c.parse::<f64>().ok()).collect();
        if out.is_empty() && parsed.iter().all(Option::is_none) {
            continue; // header
        }
        match parsed[..] {
            [Some(vx), Some(vy)] if vx.is_finite() && vy.is_finite() => out.push([vx, vy]),
            _ => bail!(
                "voltages {file} line {}: expected two finite numbers `vx,vy` (volts), got `{line}`",
                i + 1
            ),
        }
    }
    if out.is_empty() {
        bail!("voltages {file}: no `vx,vy` rows");
    }
    Ok(out)
}

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    if args.output.extension().and_then(|e| e.to_str()) != Some("json") {
        bail!(
            "output {}: expected a .json file name",
            args.output.display()
        );
    }
    if !(args.max_tilt_deg.is_finite() && args.max_tilt_deg > 0.0 && args.max_tilt_deg <= 90.0) {
        bail!(
            "--max-tilt-deg {}: expected an angle in (0, 90]",
            args.max_tilt_deg
        );
    }
    crate::output::Inputs::new()
        .add("capture", &args.direct)
        .add_opt("voltages", args.voltages.as_deref())
        .add_opt("galvo model", args.galvo.as_deref())
        .add_opt("spots", args.spots.as_deref())
        .add_opt("beam directions", args.beam_directions.as_deref())
        .check(&args.output)?;
    let tz = time_zero(&args, quiet)?;
    let galvo = args
        .galvo
        .as_deref()
        .map(|p| load_galvo(p, args.galvo_model, quiet))
        .transpose()?;
    let beams = args
        .beam_directions
        .as_deref()
        .map(|p| {
            load_beams(
                p,
                args.beam_directions_var.as_deref(),
                args.laser_origin.unwrap_or(DVec3::ZERO),
            )
        })
        .transpose()?;
    let volts = args
        .voltages
        .as_deref()
        .map(|v| load_voltages(v, args.voltages_var.as_deref()))
        .transpose()?;
    let cap = match args.bin_width_ps {
        None => nlos_io::load_any(&args.direct)?,
        Some(bw) => {
            let o = args.laser_origin.unwrap_or(DVec3::ZERO);
            let d = args.detector_origin.unwrap_or(o);
            let spots: Vec<DVec3> = match (&args.spots, &volts, &galvo) {
                (Some(sp), _, _) => generic::read_spots(sp, args.spots_var.as_deref())?,
                // The beams at unit distance stand in for the spots (not used).
                _ if beams.is_some() => beams
                    .iter()
                    .flatten()
                    .map(|b| b.origin + b.dir)
                    .collect(),
                (None, Some(v), Some(g)) => g
                    .linear()
                    .directions(v)
                    .with_context(|| format!("galvo model {:?}", args.galvo))?
                    .into_iter()
                    .map(|w| o + w)
                    .collect(),
                _ => bail!(
                    "{}: a generic histogram array needs its geometry: --spots FILE, --voltages FILE --galvo FILE, or --beam-directions FILE",
                    args.direct.display()
                ),
            };
            let layout = match args.layout {
                LayoutArg::Auto => Layout::Auto,
                LayoutArg::SpotsByBins => Layout::SpotsByBins,
                LayoutArg::BinsBySpots => Layout::BinsBySpots,
            };
            let geometry = args
                .spots
                .as_ref()
                .or(args.beam_directions.as_ref())
                .or(args.voltages.as_ref())
                .map_or_else(String::new, |p| p.display().to_string());
            let hist = generic::histograms(&args.direct, args.var.as_deref(), layout, spots.len())
                .with_context(|| {
                    format!(
                        "{} has {} spots: one histogram per spot, in its order",
                        geometry,
                        spots.len()
                    )
                })?;
            generic::generic_capture(
                &hist,
                &spots,
                o,
                d,
                GenericTime {
                    bin_width_ps: bw,
                    t_start_ps: args.t_start_ps.unwrap_or(0.0),
                    timing: PathTiming::IncludeDeviceLegs,
                },
            )?
        }
    };
    let mut opts = CalibrateOptions {
        gamma_scale: args.gamma_scale,
        ..CalibrateOptions::default()
    };
    opts.wall.time_zero = tz;
    opts.plausibility.refuse_tilt_deg = args.max_tilt_deg;
    opts.plausibility.refuse = !args.allow_implausible;
    let o = args.laser_origin.unwrap_or(cap.laser_origin);
    let d = args
        .detector_origin
        .unwrap_or(if args.bin_width_ps.is_some() {
            o
        } else {
            cap.sensor_origin
        });
    if let Some(b) = &beams {
        if b.len() != cap.n_transients() {
            bail!(
                "beam directions {:?}: {} beams for {} direct-return transients: one per transient, in capture order",
                args.beam_directions,
                b.len(),
                cap.n_transients()
            );
        }
    }
    let cal = match (&volts, &galvo, &beams) {
        (_, _, Some(b)) => calibrate_beams(&cap, b, o, d, &opts).with_context(|| {
            format!(
                "calibrating from {} with beam directions {:?}",
                args.direct.display(),
                args.beam_directions
            )
        })?,
        (Some(volts), Some(galvo), None) => calibrate_galvo(&cap, volts, galvo, o, d, &opts)
            .with_context(|| {
                format!(
                    "calibrating from {} with voltages {:?} and galvo model {:?}",
                    args.direct.display(),
                    args.voltages,
                    args.galvo
                )
            })?,
        _ => calibrate(&cap, o, d, &opts)
            .with_context(|| format!("calibrating from {}", args.direct.display()))?,
    };
    let json = cal.to_json()?;
    crate::output::write_text_atomic(&args.output, &json)?;
    for w in &cal.quality.warnings {
        eprintln!("warning: {w}");
    }
    if !quiet {
        if let Some(rep) = &cal.quality.galvo {
            print_galvo(rep);
        }
        let w = &cal.wall;
        let q = &cal.quality;
        eprintln!(
            "wall normal ({:+.5}, {:+.5}, {:+.5}) ± {:.4}°, offset {:.5} ± {:.5} m, {:.2}° from the line of sight; flatness {:.3} mm RMS ({:.3} mm from timing); χ²/dof {:.2}",
            w.normal.x,
            w.normal.y,
            w.normal.z,
            w.normal_sigma_deg,
            w.offset,
            w.offset_sigma_m,
            q.tilt_deg,
            1e3 * q.flatness_rms_m,
            1e3 * q.timing_rms_m,
            w.chi2_per_dof
        );
        let tz_line = match q.time_zero_correlation {
            Some(c) => format!(
                "time zero {:.2} ± {:.2} ps (fitted; correlation {:+.3} with the offset, {:.3} with the tilt)",
                cal.time_zero_ps,
                cal.time_zero_sigma_m / M_PER_PS,
                c.offset,
                c.tilt
            ),
            None => format!(
                "time zero {:.2} ± {:.2} ps ({:?})",
                cal.time_zero_ps,
                cal.time_zero_sigma_m / M_PER_PS,
                q.time_zero_source
            ),
        };
        eprintln!("{tz_line}; wrote {}", args.output.display());
    }
    Ok(ExitCode::SUCCESS)
}
