//! `nlos merge SHARDS... -o OUT.h5`: joins the row files of `nlos render --shard K/N`
//! into the captures, previews and record one unsharded render would have written
//! (the same bits: see docs/scale.md).

use crate::args::{memory_limit, H5Args};
use anyhow::Result;
use nlos_io::rows::RowsFile;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// The shard files (OUT-stem.shard-K-of-N.rows), all N of them, in any order.
    #[arg(required = true)]
    shards: Vec<PathBuf>,
    /// Output capture (.h5); sidecars, previews and the JSON record go beside it.
    #[arg(short, long)]
    output: PathBuf,
    /// Budget for the rows held while writing, e.g. 512M or 4G (default 1G): the
    /// captures stream to HDF5 a slice of transients at a time (docs/scale.md).
    #[arg(long, value_name = "BYTES")]
    memory_limit: Option<String>,
    #[command(flatten)]
    h5: H5Args,
    /// Delete the shard files once the merged output is in place.
    #[arg(long)]
    remove_shards: bool,
}

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    let (dest_dir, stem, ext) = crate::output::h5_output(&args.output)?;
    let budget = memory_limit(args.memory_limit.as_deref())?;
    let layout = args.h5.layout(budget)?;
    let t = Instant::now();
    let files = args
        .shards
        .iter()
        .map(RowsFile::open)
        .collect::<Result<Vec<_>, _>>()?;
    nlos_io::assemble::check_complete(&files, nlos_render::driver::EXTRA_PER_TRANSIENT)?;
    let mut inputs = crate::output::Inputs::new();
    for p in &args.shards {
        inputs.add("shard", p);
    }
    let tags: Vec<&str> = files[0]
        .header
        .outputs
        .iter()
        .map(|o| o.tag.as_str())
        .collect();
    inputs.check_all(crate::output::render_outputs(&dest_dir, &stem, &ext, &tags))?;
    crate::output::check_record_slot(&dest_dir.join(format!("{stem}.json")))?;
    let mut record = files[0].header.meta["record"].clone();
    record["merged_from"] = args
        .shards
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .into();
    let written = crate::output::assemble(
        &files, &dest_dir, &stem, &ext, record, budget, layout, &inputs,
    )?;
    if args.remove_shards {
        for p in &args.shards {
            std::fs::remove_file(p)?;
        }
    }
    if !quiet {
        eprintln!(
            "merged {} shards ({} transients) in {:.2} s",
            files.len(),
            files[0].header.n_transients,
            t.elapsed().as_secs_f64()
        );
        for p in written {
            eprintln!("  wrote {}", p.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
