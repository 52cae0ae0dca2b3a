//! `nlos calibrate DIRECT -o calibration.json`: relay-wall pose, time zero, jitter and Γ
//! from direct-return histograms (nlos-calib).

use anyhow::{bail, Context, Result};
use nlos_calib::{calibrate, calibrate_voltages, CalibrateOptions, GalvoModel};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// A capture of direct returns o → l → d (e.g. `nlos render`'s `<stem>.direct.h5`);
    /// its time axis must count the device legs.
    direct: PathBuf,
    /// Where to write the calibration (JSON read by render, reconstruct and diagnose).
    #[arg(short, long)]
    output: PathBuf,
    /// ρ·A_s/π, turning direct counts into Γ(s) (Eq. S14); 1 gives a relative Γ map.
    #[arg(long, default_value_t = 1.0)]
    gamma_scale: f64,
    /// Galvo voltages (Vx, Vy) of each transient, in capture order: a CSV of `vx,vy`
    /// rows (V; an optional header line, `#` comments) or a .mat with one 2×N variable
    /// (as onsite/jitter_galvo_voltages.mat). The rays then come from `--galvo`, not
    /// from the capture's scan points. Needs `--galvo`.
    #[arg(long, requires = "galvo")]
    voltages: Option<PathBuf>,
    /// The galvo model θ = ε + β·V: a .mat with `beta` (2×2, rad/V) and `epsilon` (2×1,
    /// rad), as onsite/galvo_parameters.mat, or a JSON `{"beta": [[..],[..]],
    /// "epsilon": [..]}`. The capture's laser and detector origins are then taken in
    /// the galvo frame (z along the undeflected beam).
    #[arg(long, requires = "voltages")]
    galvo: Option<PathBuf>,
}

/// `beta` and `epsilon` from a .mat (MATLAB column-major) or a JSON file.
fn load_galvo(path: &Path) -> Result<GalvoModel> {
    let g = if path.extension().and_then(|e| e.to_str()) == Some("mat") {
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
        GalvoModel {
            beta: [[b.data[0], b.data[2]], [b.data[1], b.data[3]]],
            epsilon: [e.data[0], e.data[1]],
        }
    } else {
        let text = crate::output::read_text_input(path, "galvo model")?;
        serde_json::from_str(&text).with_context(|| {
            format!(
                "galvo model {}: expected a .mat or JSON {{\"beta\": [[b00, b01], [b10, b11]], \"epsilon\": [e0, e1]}}",
                path.display()
            )
        })?
    };
    g.validate()
        .with_context(|| format!("galvo model {}", path.display()))?;
    Ok(g)
}

/// (Vx, Vy) per transient from a CSV (`vx,vy` rows) or a .mat with one 2×N variable.
fn load_voltages(path: &Path) -> Result<Vec<[f64; 2]>> {
    let file = path.display();
    if path.extension().and_then(|e| e.to_str()) == Some("mat") {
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
    crate::output::Inputs::new()
        .add("capture", &args.direct)
        .add_opt("voltages", args.voltages.as_deref())
        .add_opt("galvo model", args.galvo.as_deref())
        .check(&args.output)?;
    let cap = nlos_io::load_any(&args.direct)?;
    let opts = CalibrateOptions {
        gamma_scale: args.gamma_scale,
        ..CalibrateOptions::default()
    };
    let (o, d) = (cap.laser_origin, cap.sensor_origin);
    let cal = match (&args.voltages, &args.galvo) {
        (Some(vp), Some(gp)) => {
            let galvo = load_galvo(gp)?;
            let volts = load_voltages(vp)?;
            calibrate_voltages(&cap, &volts, &galvo, o, d, &opts).with_context(|| {
                format!(
                    "calibrating from {} with voltages {} and galvo model {}",
                    args.direct.display(),
                    vp.display(),
                    gp.display()
                )
            })?
        }
        _ => calibrate(&cap, o, d, &opts)
            .with_context(|| format!("calibrating from {}", args.direct.display()))?,
    };
    let json = cal.to_json()?;
    crate::output::write_text_atomic(&args.output, &json)?;
    if !quiet {
        let w = &cal.wall;
        eprintln!(
            "wall normal ({:+.5}, {:+.5}, {:+.5}), offset {:.5} m; wrote {}",
            w.normal.x,
            w.normal.y,
            w.normal.z,
            w.offset,
            args.output.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
