//! `nlos sweep SWEEP.json -o DIR`: the relay-wall mis-calibration ablation of the
//! supplement's Fig. S3 (the study is `nlos_ablation`; docs/ablation.md). Cells are
//! resumable state in `DIR/cells/`; metrics.csv, metrics.json and sweep.png are staged
//! and moved into place together.

use crate::output::{write_text_atomic, Staging};
use crate::progress::Progress;
use anyhow::Result;
use nlos_ablation::{Phase, SweepSpec};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::{Mutex, OnceLock};

#[derive(clap::Args)]
pub struct Args {
    /// Sweep file (JSON; see docs/ablation.md).
    spec: PathBuf,
    /// Output folder: sweep.png, metrics.csv, metrics.json and cells/ (the resume state).
    #[arg(short, long)]
    output: PathBuf,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    let mut inputs = crate::output::Inputs::new();
    inputs.add("sweep file", &args.spec);
    inputs.check_all(["metrics.csv", "metrics.json", "sweep.png"].map(|f| args.output.join(f)))?;
    let spec = SweepSpec::load(&args.spec)?;
    // One bar for the scene's render (if it is not cached), one for the cells.
    let render_bar: Mutex<Option<Progress>> = Mutex::new(None);
    let cells_bar: OnceLock<Progress> = OnceLock::new();
    let progress = |phase: Phase, done: u64, total: u64| match phase {
        Phase::Render => {
            let mut bar = render_bar.lock().unwrap_or_else(|e| e.into_inner());
            bar.get_or_insert_with(|| Progress::new("render", quiet))
                .callback()(done, total);
        }
        Phase::Cells => {
            if let Some(bar) = render_bar.lock().unwrap_or_else(|e| e.into_inner()).take() {
                bar.finish();
            }
            cells_bar
                .get_or_init(|| Progress::new("sweep", quiet))
                .callback()(done, total);
        }
    };
    let done = nlos_ablation::run(&spec, &args.spec, &args.output, args.threads, &progress)?;
    if let Some(bar) = cells_bar.get() {
        bar.finish();
    }
    let mut st = Staging::guarded(&args.output, &inputs)?;
    write_text_atomic(&st.path("metrics.csv"), &done.metrics_csv)?;
    write_text_atomic(&st.path("metrics.json"), &done.metrics_json)?;
    done.figure.write_png(st.path("sweep.png"))?;
    let written = st.commit()?;
    if !quiet {
        eprintln!(
            "sweep: {} cells ({} already done, skipped) in {:.1} s",
            done.total,
            done.skipped,
            done.started.elapsed().as_secs_f64()
        );
        for f in written {
            eprintln!("  wrote {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
