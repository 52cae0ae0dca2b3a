//! `nlos calibrate DIRECT -o calibration.json`: relay-wall pose, time zero, jitter and Γ
//! from direct-return histograms (nlos-calib).

use anyhow::{bail, Context, Result};
use nlos_calib::{calibrate, CalibrateOptions};
use std::path::PathBuf;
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
}

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    if args.output.extension().and_then(|e| e.to_str()) != Some("json") {
        bail!(
            "output {}: expected a .json file name",
            args.output.display()
        );
    }
    let cap = nlos_io::load_any(&args.direct)?;
    let opts = CalibrateOptions {
        gamma_scale: args.gamma_scale,
        ..CalibrateOptions::default()
    };
    let cal = calibrate(&cap, cap.laser_origin, cap.sensor_origin, &opts)
        .with_context(|| format!("calibrating from {}", args.direct.display()))?;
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
