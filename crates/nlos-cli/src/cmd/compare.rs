//! `nlos compare A B`: where and how much two captures of the same geometry differ.

use crate::output::Staging;
use anyhow::{bail, Context, Result};
use nlos_core::compare::{compare, Comparison, CountsSide};
use nlos_core::{Capture, TimeAxis};
use nlos_io::figure::ColourBar;
use nlos_io::image::{steady_figure, xt_figure, xt_image};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Counts {
    /// Decide from the data: a side whose samples are all non-negative whole numbers
    /// holds counts (when both or neither do: none).
    Auto,
    /// A holds photon counts, B their expectation.
    A,
    /// B holds photon counts, A their expectation.
    B,
    /// Neither: no Poisson deviance.
    None,
}

#[derive(clap::Args)]
pub struct Args {
    /// The capture under test.
    a: PathBuf,
    /// The reference capture; A is rebinned onto B's time axis when they differ.
    b: PathBuf,
    /// Which side holds photon counts (enables the Poisson deviance of the counts
    /// against the other side as their expectation).
    #[arg(long, value_enum, default_value = "auto")]
    counts: Counts,
    /// Report folder: compare.json, residual_map.png, residual_xt.png.
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// How many of the worst transients to list.
    #[arg(long, default_value_t = 5)]
    worst: usize,
}

fn is_counts(c: &Capture) -> bool {
    c.data.iter().all(|v| v.fract() == 0.0 && *v >= 0.0)
}

/// A capture with one value per transient, for drawing per-point maps with the same
/// wall layout as the previews.
fn per_point_capture(like: &Capture, values: &[f64]) -> Result<Capture> {
    let mut c = like.clone();
    c.time = TimeAxis {
        bins: 1,
        ..like.time
    };
    c.data = values.iter().map(|&v| v as f32).collect();
    Ok(c)
}

pub fn run(args: Args, quiet: bool) -> Result<ExitCode> {
    let mut inputs = crate::output::Inputs::new();
    inputs.add("capture A", &args.a).add("capture B", &args.b);
    if let Some(dir) = &args.output {
        inputs.check_all(
            ["compare.json", "residual_map.png", "residual_xt.png"].map(|f| dir.join(f)),
        )?;
    }
    let a = nlos_io::load_any(&args.a)?;
    let b = nlos_io::load_any(&args.b)?;
    let counts = match args.counts {
        Counts::A => CountsSide::A,
        Counts::B => CountsSide::B,
        Counts::None => CountsSide::None,
        Counts::Auto => match (is_counts(&a), is_counts(&b)) {
            (true, false) => CountsSide::A,
            (false, true) => CountsSide::B,
            _ => CountsSide::None,
        },
    };
    let cmp: Comparison = compare(&a, &b, counts)
        .map_err(|e| anyhow::anyhow!("{} vs {}: {e}", args.a.display(), args.b.display()))?;
    let o = &cmp.overall;
    println!(
        "A: {}\nB: {} (reference)",
        args.a.display(),
        args.b.display()
    );
    println!(
        "overall: rel L2 {:.4}  energy ratio {:.4}  peak shift {:+.2} bins  NCC {:.4}{}",
        o.rel_l2,
        o.energy_ratio,
        o.peak_shift_bins,
        o.ncc,
        o.poisson_deviance
            .map(|d| format!(
                "  Poisson deviance {d:.1} ({:.3} per bin)",
                d / (b.data.len() as f64)
            ))
            .unwrap_or_default()
    );
    let mut order: Vec<usize> = (0..cmp.per_transient.len()).collect();
    order.sort_by(|&i, &j| {
        cmp.per_transient[j]
            .rel_l2
            .total_cmp(&cmp.per_transient[i].rel_l2)
    });
    println!("worst transients by rel L2:");
    for &k in order.iter().take(args.worst) {
        let m = &cmp.per_transient[k];
        let s = b.pair_points(k).1 .0;
        println!(
            "  #{k:<5} s=({:+.3}, {:+.3}, {:+.3})  rel L2 {:.4}  energy {:.4}  shift {:+.2}  NCC {:.4}",
            s.x, s.y, s.z, m.rel_l2, m.energy_ratio, m.peak_shift_bins, m.ncc
        );
    }

    if let Some(dir) = &args.output {
        if dir.exists() && !dir.is_dir() {
            bail!("report folder {} is a file", dir.display());
        }
        let mut st = Staging::guarded(dir, &inputs)?;
        let rel: Vec<f64> = cmp.per_transient.iter().map(|m| m.rel_l2).collect();
        let map = per_point_capture(&b, &rel)?;
        steady_figure(
            &map,
            "Relative L2 difference per scan point (A against B)",
            ColourBar::linear("relative L2 error", None)?,
        )?
        .write_png(st.path("residual_map.png"))?;
        // x–t residual A − B on B's axis through the middle row.
        let mut diff = b.clone();
        for k in 0..b.n_transients() {
            let ak = if a.time == b.time {
                a.transient(k).iter().map(|&v| v as f64).collect::<Vec<_>>()
            } else {
                nlos_core::compare::rebin(a.transient(k), &a.time, &b.time)
            };
            for (d, (x, y)) in diff
                .transient_mut(k)
                .iter_mut()
                .zip(ak.iter().zip(b.transient(k)))
            {
                *d = (*x - *y as f64) as f32;
            }
        }
        let (_, _, xt, _, _) = xt_image(&diff);
        let m = xt.iter().fold(0.0f64, |acc, v| acc.max(v.abs())).max(1e-30);
        xt_figure(
            &diff,
            "A − B on B's time axis, middle row",
            ColourBar::symmetric("A − B per bin", m)?,
        )?
        .write_png(st.path("residual_xt.png"))?;
        let json = serde_json::json!({
            "a": args.a.display().to_string(),
            "b": args.b.display().to_string(),
            "comparison": cmp,
        });
        crate::output::write_text_atomic(
            &st.path("compare.json"),
            &serde_json::to_string_pretty(&json)?,
        )
        .context("writing compare.json")?;
        let written = st.commit()?;
        if !quiet {
            for p in written {
                eprintln!("  wrote {}", p.display());
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
