//! `nlos info FILE`: what a capture holds.

use anyhow::Result;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// A capture: y-tal HDF5 (.h5), an LCT .mat (rect_data) or an Onsite .mat (data, positions).
    file: PathBuf,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let cap = nlos_io::load_any(&args.file)?;
    println!("{}", args.file.display());
    println!("{}", nlos_io::describe(&cap));
    Ok(ExitCode::SUCCESS)
}
