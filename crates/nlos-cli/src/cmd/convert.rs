//! `nlos convert IN -o OUT.h5`: any capture nlos reads (LCT .mat, Onsite .mat, y-tal
//! HDF5) written as y-tal HDF5, so that y-tal and other peers read the same data.

use anyhow::{Context, Result};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// A capture: y-tal HDF5, an LCT .mat (rect_data) or an Onsite .mat (data, positions).
    input: PathBuf,
    /// The y-tal HDF5 file to write (.h5 or .hdf5).
    #[arg(short, long)]
    output: PathBuf,
}

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    crate::output::h5_output(&args.output)?;
    crate::output::Inputs::new()
        .add("capture", &args.input)
        .check(&args.output)?;
    let cap = nlos_io::load_any(&args.input)?;
    nlos_io::hdf5::write_capture(&args.output, &cap)
        .with_context(|| format!("converting {}", args.input.display()))?;
    if !quiet {
        eprintln!(
            "{} → {}: {}",
            args.input.display(),
            args.output.display(),
            nlos_io::describe(&cap)
        );
    }
    Ok(ExitCode::SUCCESS)
}
