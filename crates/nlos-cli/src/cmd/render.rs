//! `nlos render SCENE -o OUT.h5`: the Eq. S13 renderer with the S18–S21 sensor, driven a
//! block at a time into a checkpoint or shard row file (`nlos_render::driver` into
//! `nlos_io::rows`), then assembled into the final captures (`nlos_io::assemble`).

use crate::args::{memory_limit, parse_shard, H5Args};
use crate::output::Inputs;
use crate::progress::Progress;
use anyhow::{bail, Context, Result};
use nlos_core::rows::shard_range;
use nlos_io::h5stream::HLayout;
use nlos_io::rows::{OutputSpec, RowsFile, RowsHeader, RowsWriter};
use nlos_render::driver::{BlockOptions, DriveError, Driver, Finished, EXTRA_PER_TRANSIENT};
use nlos_render::RenderError;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Scene file (JSON; see docs/scene-format.md).
    scene: PathBuf,
    /// Output capture (.h5, y-tal layout). Previews (PNG, EXR) and a JSON record of the
    /// run are written beside it with the same stem.
    #[arg(short, long)]
    output: PathBuf,
    /// Worker threads (overrides the scene; 0 = all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Seed of path sampling and sensor noise (overrides the scene).
    #[arg(long)]
    seed: Option<u64>,
    /// Monte Carlo sample placement (overrides the scene's `render.method.sampling`):
    /// independent or stratified (docs/scene-format.md).
    #[arg(long, value_enum)]
    sampling: Option<SamplingArg>,
    /// A calibration (from `nlos calibrate`): the wall takes the calibrated pose, the
    /// sensor the fitted jitter and background, the time axis the time zero, and Γ the
    /// calibrated map when it covers every sensor point.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Render only shard K of N (1-based): a contiguous, deterministic slice of the
    /// transients, written as OUT-stem.shard-K-of-N.rows beside OUT; `nlos merge` joins
    /// the N shards into OUT, bit-identical to an unsharded render (docs/scale.md).
    #[arg(long, value_name = "K/N")]
    shard: Option<String>,
    /// Continue an interrupted render from its checkpoint (OUT.partial, or the shard's
    /// .rows.partial) instead of refusing to overwrite it. Without a checkpoint to
    /// continue, `--resume` is an error (nothing is rendered or replaced);
    /// `--resume=if-present` then renders from the start, as batch jobs that may be
    /// requeued want (tools/slurm_render.sh). A shard already complete exits at once.
    #[arg(long, value_enum, num_args = 0..=1, require_equals = true,
          default_missing_value = "required", value_name = "WHEN")]
    resume: Option<ResumeArg>,
    /// Transients per checkpoint block, at least 1 (default: about 1/64 of the run, at
    /// least one per thread, within --memory-limit).
    #[arg(long, value_name = "N")]
    checkpoint_every: Option<usize>,
    /// Budget for the working set of finished rows, e.g. 512M or 4G (default 1G): the
    /// render's blocks and the final HDF5 write, which streams (see docs/scale.md).
    #[arg(long, value_name = "BYTES")]
    memory_limit: Option<String>,
    #[command(flatten)]
    h5: H5Args,
    /// Skip the pilot: before a deterministic render of at least 256 transients, a few
    /// scan points are rendered by it and by the hierarchical integrator, and a warning
    /// says when the hierarchical one would be far faster at a small error (the pilot's
    /// figures go into the run record; docs/scale.md, "Choosing a method").
    #[arg(long)]
    no_pilot: bool,
    /// Test hook: exit with status 3 after writing this many checkpoint blocks, as if the
    /// process had been killed.
    #[arg(long, hide = true)]
    stop_after_blocks: Option<usize>,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum ResumeArg {
    /// A checkpoint must exist (the meaning of a bare `--resume`).
    Required,
    /// Continue a checkpoint if there is one, else render from the start.
    IfPresent,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum SamplingArg {
    Independent,
    Stratified,
}

/// What to do with a checkpoint left by an interrupted render.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Resume {
    /// Refuse to start while a checkpoint exists (`nlos render`).
    No,
    /// Continue the checkpoint; refuse when there is none (`nlos render --resume`).
    Required,
    /// Continue a checkpoint if there is one, else start afresh (`nlos dataset`).
    IfPresent,
}

/// A render as `nlos render` runs it, from its flags or from another subcommand
/// (`nlos dataset`).
pub struct Request {
    pub scene: PathBuf,
    pub output: PathBuf,
    pub threads: Option<usize>,
    pub seed: Option<u64>,
    pub sampling: Option<nlos_render::Sampling>,
    pub calibration: Option<PathBuf>,
    /// (K, N), and the flag's text for the report.
    pub shard: Option<((usize, usize), String)>,
    pub resume: Resume,
    pub blocks: BlockOptions,
    pub layout: HLayout,
    /// Run the cost pilot before a long deterministic render ([`pilot_advice`]).
    pub pilot: bool,
}

/// Transients a deterministic render must have before the pilot runs (below, the pilot's
/// own cost is not worth it).
pub const PILOT_MIN_TRANSIENTS: usize = 256;
/// Scan points the pilot renders.
pub const PILOT_POINTS: usize = 4;
/// The advice is given when the estimate exceeds this many CPU seconds, is at least
/// [`PILOT_MIN_RATIO`] times the hierarchical estimate, and the hierarchical pilot is
/// within [`PILOT_MAX_RMS`] per point.
pub const PILOT_MIN_SECONDS: f64 = 60.0;
pub const PILOT_MIN_RATIO: f64 = 10.0;
pub const PILOT_MAX_RMS: f64 = 0.01;

impl Request {
    /// `nlos render SCENE -o OUTPUT`, continuing a checkpoint if one exists, with every
    /// other flag at its default.
    pub fn resume_default(scene: &Path, output: &Path, threads: Option<usize>) -> Result<Self> {
        Ok(Self {
            scene: scene.to_path_buf(),
            output: output.to_path_buf(),
            threads,
            seed: None,
            sampling: None,
            calibration: None,
            shard: None,
            resume: Resume::IfPresent,
            blocks: BlockOptions::default(),
            layout: H5Args::default().layout(memory_limit(None)?)?,
            pilot: true,
        })
    }
}

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    crate::output::h5_output(&args.output)?;
    let shard = match args.shard {
        Some(s) => Some((parse_shard(&s)?, s)),
        None => None,
    };
    let budget = memory_limit(args.memory_limit.as_deref())?;
    // Checked before anything is rendered or written.
    let layout = args.h5.layout(budget)?;
    if args.checkpoint_every == Some(0) {
        bail!("--checkpoint-every 0: expected at least 1 transient per block");
    }
    render(
        Request {
            scene: args.scene,
            output: args.output,
            threads: args.threads,
            seed: args.seed,
            sampling: args.sampling.map(|s| match s {
                SamplingArg::Independent => nlos_render::Sampling::Independent,
                SamplingArg::Stratified => nlos_render::Sampling::Stratified,
            }),
            calibration: args.calibration,
            shard,
            resume: match args.resume {
                None => Resume::No,
                Some(ResumeArg::Required) => Resume::Required,
                Some(ResumeArg::IfPresent) => Resume::IfPresent,
            },
            blocks: BlockOptions {
                checkpoint_every: args.checkpoint_every,
                memory_limit: budget,
                stop_after_blocks: args.stop_after_blocks,
            },
            layout,
            pilot: !args.no_pilot,
        },
        quiet,
    )
}

/// The pilot of a deterministic render of `n` transients (`nlos_render::pilot`), run when
/// `n` ≥ [`PILOT_MIN_TRANSIENTS`]: its report and, when the hierarchical integrator would
/// be far faster at a small error, the warning to print.
fn pilot_advice(
    job: &nlos_render::RenderJob,
    n: usize,
    quiet: bool,
) -> Result<Option<(nlos_render::pilot::PilotReport, Option<String>)>> {
    if n < PILOT_MIN_TRANSIENTS
        || !matches!(
            job.settings.method,
            nlos_render::Method::Deterministic { .. }
        )
    {
        return Ok(None);
    }
    if !quiet {
        eprintln!(
            "pilot: {PILOT_POINTS} scan points by this method and by the hierarchical \
             integrator, to estimate the cost (--no-pilot skips it)"
        );
    }
    let report = nlos_render::pilot::pilot(job, &Default::default(), PILOT_POINTS)?;
    let advice =
        nlos_render::pilot::advice(&report, PILOT_MAX_RMS, PILOT_MIN_SECONDS, PILOT_MIN_RATIO);
    Ok(Some((report, advice)))
}

pub fn render(req: Request, quiet: bool) -> Result<ExitCode> {
    let (dest_dir, stem, ext) = crate::output::h5_output(&req.output)?;
    let scene = &req.scene;
    let t0 = Instant::now();
    let mut job = crate::calibration::load_job(scene, req.calibration.as_deref(), quiet)?;
    if let Some(t) = req.threads {
        job.settings.threads = t;
    }
    if let Some(s) = req.seed {
        job.settings.seed = s;
        job.sensor.seed = s;
    }
    if let Some(s) = req.sampling {
        if !matches!(job.settings.method, nlos_render::Method::MonteCarlo { .. }) {
            bail!(
                "--sampling applies to the monte_carlo method; {} renders with {:?}",
                scene.display(),
                job.settings.method
            );
        }
        job.settings.sampling = s;
    }
    let load_s = t0.elapsed().as_secs_f64();
    let scene_text = nlos_render::scene::read_input_text(scene, "scene file")
        .with_context(|| format!("cannot read {}", scene.display()))?;
    let warnings = job.warnings();
    for w in &warnings {
        eprintln!("warning: {}: {w}", scene.display());
    }

    // Every file the render reads: none may be replaced by an output.
    let mut inputs = Inputs::new();
    inputs.add("scene", scene);
    inputs.add_opt("calibration", req.calibration.as_deref());
    if let Ok(spec) =
        nlos_render::scene::parse_scene_file(&scene_text, &scene.display().to_string())
    {
        let base = scene.parent().map(Path::to_path_buf).unwrap_or_default();
        for f in spec.referenced_files() {
            inputs.add("file named by the scene", &base.join(f));
        }
    }

    let driver = Driver::new(&job, &Default::default())
        .with_context(|| format!("rendering {}", scene.display()))?;
    let n = driver.n_transients();
    let shard = req.shard.as_ref().map(|(ks, _)| *ks);
    let range = match shard {
        Some((k, shards)) => shard_range(k, shards, n),
        None => 0..n,
    };
    // Checkpoint and result paths: OUT.h5.partial, or the shard's .rows(.partial).
    let (rows_final, partial) = match shard {
        Some((k, shards)) => {
            let f = dest_dir.join(format!("{stem}.shard-{k}-of-{shards}.rows"));
            let p = PathBuf::from(format!("{}.partial", f.display()));
            (Some(f), p)
        }
        None => (
            None,
            PathBuf::from(format!("{}.partial", req.output.display())),
        ),
    };
    let mut record = serde_json::json!({
        "nlos_version": env!("CARGO_PKG_VERSION"),
        "scene_file": scene.display().to_string(),
        "scene": serde_json::from_str::<serde_json::Value>(&scene_text).unwrap_or(serde_json::Value::Null),
        "calibration": req.calibration.as_ref().map(|p| p.display().to_string()),
        "seed": job.settings.seed,
        "sensor_seed": job.sensor.seed,
        "method": serde_json::to_value(job.settings.method)?,
        "sampling": serde_json::to_value(job.settings.sampling)?,
    });
    if !warnings.is_empty() {
        record["warnings"] = warnings.clone().into();
    }
    let header = RowsHeader {
        fingerprint: driver.fingerprint(),
        n_transients: n,
        range: [range.start, range.end],
        shard: shard.map(|(k, s)| [k, s]),
        outputs: driver
            .renderer()
            .outputs()
            .iter()
            .map(|(kind, c)| OutputSpec::of(kind.tag(), c))
            .collect(),
        extra_per_transient: EXTRA_PER_TRANSIENT,
        meta: serde_json::json!({
            "scene_text": scene_text,
            "record": record,
        }),
    };
    let tags: Vec<&str> = header.outputs.iter().map(|o| o.tag.as_str()).collect();
    let finals = crate::output::render_outputs(&dest_dir, &stem, &ext, &tags);
    inputs.check(&partial)?;
    match &rows_final {
        Some(f) => inputs.check(f)?,
        None => {
            inputs.check_all(&finals)?;
            crate::output::check_record_slot(&dest_dir.join(format!("{stem}.json")))?;
        }
    }
    // The block size within --memory-limit, checked before any file is created.
    driver
        .block_size::<std::io::Error>(range.len(), &req.blocks)
        .map_err(budget_error)?;
    if let Some(f) = rows_final.as_ref().filter(|f| f.exists()) {
        if req.resume != Resume::No && RowsFile::open(f)?.header.fingerprint == header.fingerprint {
            if !quiet {
                eprintln!("{} is already complete", f.display());
            }
            return Ok(ExitCode::SUCCESS);
        }
        bail!(
            "{} exists; delete it to render this shard again",
            f.display()
        );
    }
    std::fs::create_dir_all(&dest_dir)
        .with_context(|| format!("cannot create output folder {}", dest_dir.display()))?;
    if req.resume == Resume::Required && !partial.exists() {
        let done = rows_final.as_ref().unwrap_or(&req.output);
        bail!(
            "--resume: there is no checkpoint {} to continue{}; run without --resume to \
             render from the start",
            partial.display(),
            if done.exists() {
                format!(" ({} is a finished render)", done.display())
            } else {
                String::new()
            }
        );
    }
    // The pilot, after every check and before any file, unless a checkpoint is continued
    // (the method was chosen then).
    let pilot = if req.pilot && !partial.exists() {
        pilot_advice(&job, n, quiet)
            .with_context(|| format!("pilot render of {}", scene.display()))?
    } else {
        None
    };
    if let Some((_, Some(a))) = &pilot {
        eprintln!("warning: {}: {a}", scene.display());
    }

    let (mut writer, todo) = if partial.exists() {
        if req.resume == Resume::No {
            bail!(
                "{} is left from an interrupted render: pass --resume to continue it, or delete it",
                partial.display()
            );
        }
        RowsWriter::resume(&partial, header)?
    } else {
        let w = RowsWriter::create(&partial, header)?;
        (w, vec![range.clone()])
    };

    let bar = Progress::new("render", quiet);
    let t1 = Instant::now();
    let finished = driver
        .run(
            range.clone(),
            &todo,
            &req.blocks,
            &mut writer,
            &bar.callback(),
        )
        .map_err(|e| match e {
            DriveError::Render(RenderError::Budget {
                memory_limit,
                per_transient,
            }) => anyhow::anyhow!(
                "--memory-limit {memory_limit} bytes is below one transient's working set ({per_transient} bytes)"
            ),
            DriveError::Render(e) => {
                anyhow::Error::new(e).context(format!("rendering {}", scene.display()))
            }
            DriveError::Sink(e) => e.into(),
        })?;
    if let Finished::Stopped { blocks } = finished {
        bar.finish();
        eprintln!(
            "stopped after {blocks} blocks (test hook); {} holds transients so far",
            partial.display()
        );
        return Ok(ExitCode::from(3));
    }
    drop(writer);
    bar.finish();
    let render_s = t1.elapsed().as_secs_f64();

    if let Some(f) = rows_final {
        std::fs::rename(&partial, &f)
            .with_context(|| format!("cannot move {} to {}", partial.display(), f.display()))?;
        if !quiet {
            eprintln!(
                "rendered shard {} (transients {}..{} of {n}) in {render_s:.2} s\n  wrote {}",
                req.shard.as_ref().map_or("", |(_, s)| s.as_str()),
                range.start,
                range.end,
                f.display()
            );
        }
        return Ok(ExitCode::SUCCESS);
    }

    let t2 = Instant::now();
    let file = RowsFile::open(&partial)?;
    let mut record = file.header.meta["record"].clone();
    record["threads"] = job.settings.threads.into();
    record["timings_s"] = serde_json::json!({ "load": load_s, "render": render_s });
    if let Some((report, advice)) = &pilot {
        record["pilot"] = serde_json::to_value(report)?;
        if let Some(a) = advice {
            let mut w = record["warnings"].as_array().cloned().unwrap_or_default();
            w.push(a.clone().into());
            record["warnings"] = w.into();
        }
    }
    let written = crate::output::assemble(
        &[file],
        &dest_dir,
        &stem,
        &ext,
        record,
        req.blocks.memory_limit,
        req.layout,
        &inputs,
    )?;
    std::fs::remove_file(&partial)
        .with_context(|| format!("cannot remove the checkpoint {}", partial.display()))?;
    if !quiet {
        eprintln!(
            "rendered {n} transients x {} bins in {render_s:.2} s, wrote in {:.2} s",
            job.setup.time.bins,
            t2.elapsed().as_secs_f64()
        );
        for p in written {
            eprintln!("  wrote {}", p.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn budget_error<E: std::error::Error + Send + Sync + 'static>(e: DriveError<E>) -> anyhow::Error {
    match e {
        DriveError::Render(RenderError::Budget {
            memory_limit,
            per_transient,
        }) => anyhow::anyhow!(
            "--memory-limit {memory_limit} bytes is below one transient's working set ({per_transient} bytes)"
        ),
        DriveError::Render(e) => e.into(),
        DriveError::Sink(e) => e.into(),
    }
}
