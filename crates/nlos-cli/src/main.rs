//! The `nlos` command-line tool: a thin layer over the nlos library crates.
//! Each subcommand lives in its own module under `cmd/`; flags are turned into the
//! library's validated configuration, and every error prints its whole chain.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

mod args;
mod calibration;
mod cmd;
mod output;
mod progress;

#[derive(Parser)]
#[command(
    name = "nlos",
    version,
    about = "Non-line-of-sight transient rendering, reconstruction and calibration"
)]
struct Cli {
    /// Suppress progress bars and informational output.
    #[arg(long, short, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Render a scene's transient capture (Eq. S13) to HDF5 with PNG previews.
    Render(cmd::render::Args),
    /// Join the shards of `nlos render --shard K/N` into one capture.
    Merge(cmd::merge::Args),
    /// Render many random scenes with ground-truth depth, normals and albedo.
    Dataset(cmd::dataset::Args),
    /// Print what a capture file holds (y-tal HDF5, LCT .mat, Onsite .mat).
    Info(cmd::info::Args),
    /// Compare two captures of the same geometry: metrics per scan point and overall.
    Compare(cmd::compare::Args),
    /// Reconstruct the hidden scene: Poisson+TV (S23), FBP, BP, LCT or f-k.
    Reconstruct(cmd::reconstruct::Args),
    /// Full model vs Algorithm 1, the S22 linear model and every single-term ablation.
    Validate(cmd::validate::Args),
    /// Relay-wall pose, time zero, jitter and Γ(s) from direct returns.
    Calibrate(cmd::calibrate::Args),
    /// Where a simulation and a recording differ, which left-out physics explains it.
    Diagnose(cmd::diagnose::Args),
    /// Fit the hidden surface and the instrument to a capture with the full forward model;
    /// writes a scene `nlos render` renders.
    Fit(cmd::fit::Args),
    /// Relay-wall mis-calibration ablation (Fig. S3): reconstruct under rotated walls.
    Sweep(cmd::sweep::Args),
    /// Write any capture nlos reads (LCT/Onsite .mat, HDF5) as y-tal HDF5.
    Convert(cmd::convert::Args),
}

fn main() -> ExitCode {
    // Every error exits with status 1, argument errors too (clap's own default is 2);
    // --help and --version exit 0.
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    let result = match cli.command {
        Command::Render(a) => cmd::render::run(a, cli.quiet),
        Command::Info(a) => cmd::info::run(a),
        Command::Merge(a) => cmd::merge::run(a, cli.quiet),
        Command::Dataset(a) => cmd::dataset::run(a, cli.quiet),
        Command::Compare(a) => cmd::compare::run(a, cli.quiet),
        Command::Reconstruct(a) => cmd::reconstruct::run(a, cli.quiet),
        Command::Validate(a) => cmd::validate::run(a, cli.quiet),
        Command::Calibrate(a) => cmd::calibrate::run(a, cli.quiet),
        Command::Diagnose(a) => cmd::diagnose::run(a, cli.quiet),
        Command::Fit(a) => cmd::fit::run(a, cli.quiet),
        Command::Sweep(a) => cmd::sweep::run(a, cli.quiet),
        Command::Convert(a) => cmd::convert::run(a, cli.quiet),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}
