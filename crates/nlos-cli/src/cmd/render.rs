//! `nlos render SCENE -o OUT.h5`: the Eq. S13 renderer with the S18–S21 sensor.

use crate::progress::Progress;
use anyhow::{bail, Context, Result};
use nlos_io::rows::{OutputSpec, RowBlock, RowsFile, RowsHeader, RowsWriter};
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
    /// .rows.partial) instead of refusing to overwrite it.
    #[arg(long)]
    resume: bool,
    /// Transients per checkpoint block (default: about 1/64 of the run, at least one per
    /// thread, within --memory-limit).
    #[arg(long, value_name = "N")]
    checkpoint_every: Option<usize>,
    /// Budget for the working set of finished rows, e.g. 512M or 4G (default 1G): the
    /// render's blocks and the final HDF5 write, which streams (see docs/scale.md).
    #[arg(long, value_name = "BYTES")]
    memory_limit: Option<String>,
    #[command(flatten)]
    h5: crate::rowsout::H5Args,
    /// Test hook: exit with status 3 after writing this many checkpoint blocks, as if the
    /// process had been killed.
    #[arg(long, hide = true)]
    stop_after_blocks: Option<usize>,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum SamplingArg {
    Independent,
    Stratified,
}

/// `nlos render SCENE -o OUTPUT --resume` from other subcommands (`nlos dataset`).
pub fn render_file(
    scene: &Path,
    output: &Path,
    threads: Option<usize>,
    quiet: bool,
) -> Result<ExitCode> {
    run(
        Args {
            scene: scene.to_path_buf(),
            output: output.to_path_buf(),
            threads,
            seed: None,
            sampling: None,
            calibration: None,
            shard: None,
            resume: true,
            checkpoint_every: None,
            memory_limit: None,
            h5: Default::default(),
            stop_after_blocks: None,
        },
        quiet,
    )
}

/// "K/N" with 1 <= K <= N.
pub fn parse_shard(text: &str) -> Result<(usize, usize)> {
    let bad = || anyhow::anyhow!("--shard {text}: expected K/N with 1 <= K <= N, e.g. --shard 3/8");
    let (k, n) = text.split_once('/').ok_or_else(bad)?;
    let (k, n): (usize, usize) = (
        k.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if k == 0 || k > n {
        return Err(bad());
    }
    Ok((k, n))
}

/// Transients of shard K of N among `n`: `[n(K-1)/N, nK/N)`.
pub fn shard_range(k: usize, shards: usize, n: usize) -> std::ops::Range<usize> {
    let at = |i: usize| (i as u128 * n as u128 / shards as u128) as usize;
    at(k - 1)..at(k)
}

/// "512M", "4G", "1.5GiB", "1000000" → bytes.
pub fn parse_bytes(text: &str) -> Result<u64> {
    let t = text.trim();
    let split = t.find(|c: char| c.is_ascii_alphabetic()).unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| anyhow::anyhow!("--memory-limit {text}: expected a size like 512M or 4G"))?;
    let mul = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1u64,
        "k" | "kb" | "kib" => 1 << 10,
        "m" | "mb" | "mib" => 1 << 20,
        "g" | "gb" | "gib" => 1 << 30,
        "t" | "tb" | "tib" => 1 << 40,
        u => bail!("--memory-limit {text}: unknown unit `{u}` (use K, M, G or T)"),
    };
    if !(v.is_finite() && v > 0.0) {
        bail!("--memory-limit {text}: must be positive");
    }
    Ok((v * mul as f64) as u64)
}

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    let (dest_dir, stem, ext) = crate::output::h5_output(&args.output)?;
    let shard = args.shard.as_deref().map(parse_shard).transpose()?;
    let budget = match &args.memory_limit {
        Some(t) => parse_bytes(t)?,
        None => 1 << 30,
    };
    // Checked before anything is rendered or written.
    let layout = args.h5.layout(budget)?;

    let t0 = Instant::now();
    let mut job = crate::calibration::load_job(&args.scene, args.calibration.as_deref(), quiet)?;
    if let Some(t) = args.threads {
        job.settings.threads = t;
    }
    if let Some(s) = args.seed {
        job.settings.seed = s;
        job.sensor.seed = s;
    }
    if let Some(s) = args.sampling {
        if !matches!(job.settings.method, nlos_render::Method::MonteCarlo { .. }) {
            bail!(
                "--sampling applies to the monte_carlo method; {} renders with {:?}",
                args.scene.display(),
                job.settings.method
            );
        }
        job.settings.sampling = match s {
            SamplingArg::Independent => nlos_render::Sampling::Independent,
            SamplingArg::Stratified => nlos_render::Sampling::Stratified,
        };
    }
    let load_s = t0.elapsed().as_secs_f64();

    let renderer = nlos_render::partial::Renderer::new(&job, &Default::default())
        .with_context(|| format!("rendering {}", args.scene.display()))?;
    let n = renderer.n_transients();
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
            PathBuf::from(format!("{}.partial", args.output.display())),
        ),
    };
    let scene_text = std::fs::read_to_string(&args.scene).unwrap_or_default();
    let header = RowsHeader {
        fingerprint: fingerprint(&job),
        n_transients: n,
        range: [range.start, range.end],
        shard: shard.map(|(k, s)| [k, s]),
        outputs: renderer
            .outputs()
            .iter()
            .map(|(kind, c)| OutputSpec::of(kind.tag(), c))
            .collect(),
        extra_per_transient: crate::rowsout::EXTRA_PER_TRANSIENT,
        meta: serde_json::json!({
            "scene_text": scene_text,
            "record": {
                "nlos_version": env!("CARGO_PKG_VERSION"),
                "scene_file": args.scene.display().to_string(),
                "scene": serde_json::from_str::<serde_json::Value>(&scene_text).unwrap_or(serde_json::Value::Null),
                "calibration": args.calibration.as_ref().map(|p| p.display().to_string()),
                "seed": job.settings.seed,
                "sensor_seed": job.sensor.seed,
                "method": format!("{:?}", job.settings.method),
                "sampling": format!("{:?}", job.settings.sampling),
            },
        }),
    };
    if let Some(f) = rows_final.as_ref().filter(|f| f.exists()) {
        if args.resume && RowsFile::open(f)?.header.fingerprint == header.fingerprint {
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
    let (mut writer, todo) = if partial.exists() {
        if !args.resume {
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

    // Block size: the working set of one block (its finished rows, their serialised copy
    // and the f64 accumulators) within the memory budget.
    let f32_row: u64 = renderer
        .outputs()
        .iter()
        .map(|(_, c)| c.time.bins as u64 * 4)
        .sum();
    let per_transient = 2 * f32_row + 3 * 8 * job.setup.time.bins as u64;
    let fit = (budget / per_transient.max(1)) as usize;
    if fit == 0 {
        bail!(
            "--memory-limit {budget} bytes is below one transient's working set ({per_transient} bytes)"
        );
    }
    let threads = if job.settings.threads == 0 {
        std::thread::available_parallelism().map_or(1, |t| t.get())
    } else {
        job.settings.threads
    };
    let block = args
        .checkpoint_every
        .unwrap_or_else(|| range.len().div_ceil(64).max(threads))
        .clamp(1, fit);

    let bar = Progress::new("render", quiet);
    let t1 = Instant::now();
    let cb = bar.callback();
    let total = range.len() as u64;
    let mut done = total - todo.iter().map(|r| r.len() as u64).sum::<u64>();
    cb(done, total);
    let mut blocks = 0;
    for r in &todo {
        let mut a = r.start;
        while a < r.end {
            let b = (a + block).min(r.end);
            let base = done;
            let rows = renderer
                .render_rows(a..b, &|d, _| cb(base + d, total))
                .with_context(|| format!("rendering {}", args.scene.display()))?;
            writer.append(&RowBlock {
                start: rows.start,
                len: rows.len,
                data: rows.data,
                extra: rows
                    .stats
                    .iter()
                    .flat_map(crate::rowsout::stats_to_extra)
                    .collect(),
            })?;
            done += (b - a) as u64;
            blocks += 1;
            if args.stop_after_blocks == Some(blocks) {
                bar.finish();
                eprintln!(
                    "stopped after {blocks} blocks (test hook); {} holds transients so far",
                    partial.display()
                );
                return Ok(ExitCode::from(3));
            }
            a = b;
        }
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
                args.shard.as_deref().unwrap_or_default(),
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
    let written =
        crate::rowsout::write_final(&[file], &dest_dir, &stem, &ext, record, budget, layout)?;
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

/// Identifies a render for checkpoints and shards: everything in the compiled job (scene,
/// meshes, Γ, sensor, seeds, settings) except the thread count, which does not change the
/// bits, plus the nlos version.
pub fn fingerprint(job: &nlos_render::RenderJob) -> String {
    use std::fmt::Write;
    let mut j = job.clone();
    j.settings.threads = 0;
    let mut h = nlos_io::rows::Fnv64::default();
    let _ = write!(h, "nlos {} {:?}", env!("CARGO_PKG_VERSION"), j);
    format!("{:016x}", h.0)
}
