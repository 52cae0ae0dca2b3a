//! What each simplification of Eq. S13 costs on a scene (`nlos validate`): the full
//! model, each simplified model (Algorithm 1, Eq. S22) and each single-term ablation (one
//! [`Terms`] toggle flipped at a time), each compared with the full model
//! (`nlos_core::compare`), with how much the transient changes and where: the scan points
//! with the largest change and the path range where |Δ| peaks ([`locate`]).

use crate::simplified::{self, Algorithm1Options, BinRule};
use crate::{Gamma, Method, RenderError, RenderJob, Terms};
use nlos_core::compare::{compare, Comparison, CountsSide, Metrics};
use nlos_core::{Capture, CaptureMode, ScanPoints};
use std::fmt::Write as _;
use std::time::Instant;

/// Why a validation could not be run.
#[derive(Debug, thiserror::Error)]
pub enum ValidationError {
    /// A grid of zero points was asked for.
    #[error("--grid must be at least 1")]
    Grid,
    #[error(transparent)]
    Core(#[from] nlos_core::CoreError),
    /// Rendering one row (or the reference, `full`) failed.
    #[error("rendering {label}")]
    Render {
        label: String,
        #[source]
        source: RenderError,
    },
    /// The job of a simplified model could not be built.
    #[error(transparent)]
    Job(RenderError),
    #[error("the full model renders no signal on this scene: nothing to compare against")]
    NoSignal,
    /// A row could not be compared with the full model.
    #[error("{name}: {detail}")]
    Compare { name: String, detail: String },
}

/// What to validate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ValidateOptions {
    /// Pixels per side of Algorithm 1's hemispherical depth/intensity maps.
    pub a1_resolution: usize,
    /// How many of the most changed scan points to name per row.
    pub worst: usize,
    /// Only these rows (by name); empty for all.
    pub only: Vec<String>,
}

impl ValidateOptions {
    /// Whether the row `name` is wanted.
    pub fn wants(&self, name: &str) -> bool {
        self.only.is_empty() || self.only.iter().any(|o| o == name)
    }
}

/// What [`validate`] is doing, for a progress display.
#[derive(Debug, Clone, Copy)]
pub enum Stage<'a> {
    /// A render of `label` starts.
    Rendering(&'a str),
    /// `(done, total)` transients of the current render.
    Progress(u64, u64),
    /// The render of `label` is done.
    Rendered(&'a str),
    /// The reference (the full model) is done.
    Reference {
        transients: usize,
        bins: usize,
        seconds: f64,
    },
}

/// The full model and every row compared with it.
#[derive(Debug, Clone)]
pub struct Validation {
    pub full: Capture,
    pub full_seconds: f64,
    pub rows: Vec<Row>,
    /// Rows skipped, and why.
    pub notes: Vec<String>,
}

/// The table's column titles.
pub const HEADER: [&str; 9] = [
    "row",
    "rel L2",
    "energy",
    "peak/bin",
    "mean/bin",
    "NCC",
    "time s",
    "|Δ| peaks at path",
    "most changed points (x, y)",
];

/// Every S13/S15 toggle by name ([`flip`] turns it away from the full model).
pub const TOGGLES: [&str; 11] = [
    "wall_cos_laser",
    "wall_cos_sensor",
    "object_cos_laser",
    "object_cos_sensor",
    "falloff_laser",
    "falloff_sensor",
    "visibility",
    "brdf_view_dependence",
    "gamma_variation",
    "device_leg_delays",
    "interreflection",
];

pub fn flip(t: &mut Terms, name: &str) {
    let f = match name {
        "wall_cos_laser" => &mut t.wall_cos_laser,
        "wall_cos_sensor" => &mut t.wall_cos_sensor,
        "object_cos_laser" => &mut t.object_cos_laser,
        "object_cos_sensor" => &mut t.object_cos_sensor,
        "falloff_laser" => &mut t.falloff_laser,
        "falloff_sensor" => &mut t.falloff_sensor,
        "visibility" => &mut t.visibility,
        "brdf_view_dependence" => &mut t.brdf_view_dependence,
        "gamma_variation" => &mut t.gamma_variation,
        "device_leg_delays" => &mut t.device_leg_delays,
        _ => &mut t.interreflection,
    };
    *f = !*f;
}

/// Evenly spaced indices of `n` out of `len`.
pub fn pick(len: usize, n: usize) -> Vec<usize> {
    (0..n)
        .map(|i| (((i as f64 + 0.5) * len as f64 / n as f64) as usize).min(len - 1))
        .collect()
}

/// The job with its scan subsampled to `n × n` (grid) or about n² points (lists).
pub fn subsample(job: &mut RenderJob, n: usize) -> Result<(), ValidationError> {
    if n == 0 {
        return Err(ValidationError::Grid);
    }
    let sub = |sp: &ScanPoints| -> Result<(ScanPoints, Vec<usize>), ValidationError> {
        let idx: Vec<usize> = match sp.grid {
            Some([nx, ny]) => {
                let (ix, iy) = (pick(nx, n.min(nx)), pick(ny, n.min(ny)));
                ix.iter()
                    .flat_map(|&i| iy.iter().map(move |&j| i * ny + j))
                    .collect()
            }
            None => pick(sp.len(), (n * n).min(sp.len())),
        };
        let grid = sp.grid.map(|[nx, ny]| [n.min(nx), n.min(ny)]);
        let pts = ScanPoints::new(
            idx.iter().map(|&i| sp.points[i]).collect(),
            idx.iter().map(|&i| sp.normals[i]).collect(),
            grid,
        )?;
        Ok((pts, idx))
    };
    let (sensors, idx) = sub(&job.setup.sensors)?;
    if let Gamma::Map(m) = &job.gamma {
        job.gamma = Gamma::Map(idx.iter().map(|&i| m[i]).collect());
    }
    if job.setup.mode == CaptureMode::Confocal {
        job.setup.lasers = sensors.clone();
    } else if job.setup.mode == CaptureMode::Exhaustive {
        job.setup.lasers = sub(&job.setup.lasers)?.0;
    }
    job.setup.sensors = sensors;
    Ok(())
}

/// Where a row differs from the full model.
#[derive(Debug, Clone)]
pub struct Where {
    /// Transient index, scan point s, ‖Δ‖₂ of that transient, its rel L2.
    pub points: Vec<(usize, [f64; 3], f64, f64)>,
    /// Bin where Σ_s |Δ| peaks, and the bins where it is at least half that.
    pub peak_bin: usize,
    pub half_max_bins: [usize; 2],
    /// The same in metres of optical path.
    pub peak_path_m: f64,
    pub half_max_path_m: [f64; 2],
    /// Whether any bin differs at all.
    pub changed: bool,
    /// Mean-arrival (centroid) shift in bins, weighted by each transient's reference
    /// energy: robust where the argmax-based peak shift jumps between near-equal peaks.
    pub mean_shift_bins: f64,
}

#[derive(Debug, Clone)]
pub struct Row {
    pub name: String,
    pub kind: &'static str,
    pub seconds: f64,
    pub overall: Metrics,
    pub at: Where,
    pub comparison: Comparison,
    pub capture: Capture,
}

impl Row {
    pub fn to_json(&self) -> serde_json::Value {
        let w = &self.at;
        serde_json::json!({
            "name": self.name,
            "kind": self.kind,
            "seconds": self.seconds,
            "overall": self.overall,
            "most_changed_points": w.points.iter().map(|(k, s, l2, rel)| serde_json::json!({
                "transient": k, "s": s, "delta_l2": l2, "rel_l2": rel,
            })).collect::<Vec<_>>(),
            "delta_peak_bin": w.peak_bin,
            "delta_half_max_bins": w.half_max_bins,
            "delta_peak_path_m": w.peak_path_m,
            "delta_half_max_path_m": w.half_max_path_m,
            "changed": w.changed,
            "mean_shift_bins": w.mean_shift_bins,
            "per_transient": self.comparison.per_transient,
        })
    }
}

pub fn locate(a: &Capture, full: &Capture, cmp: &Comparison, worst: usize) -> Where {
    let n = full.n_transients();
    let bins = full.time.bins;
    let mut per_bin = vec![0.0f64; bins];
    let per_point: Vec<f64> = (0..n)
        .map(|k| {
            let mut s2 = 0.0;
            for (t, (x, y)) in a.transient(k).iter().zip(full.transient(k)).enumerate() {
                let d = (*x as f64 - *y as f64).abs();
                per_bin[t] += d;
                s2 += d * d;
            }
            s2.sqrt()
        })
        .collect();
    let centroid = |x: &[f32]| {
        let (mut m0, mut m1) = (0.0f64, 0.0f64);
        for (i, &v) in x.iter().enumerate() {
            m0 += v as f64;
            m1 += (i as f64 + 0.5) * v as f64;
        }
        (m0 > 0.0).then(|| (m1 / m0, m0))
    };
    let (mut wsum, mut shift) = (0.0, 0.0);
    for k in 0..n {
        if let (Some((ca, _)), Some((cb, w))) =
            (centroid(a.transient(k)), centroid(full.transient(k)))
        {
            shift += w * (ca - cb);
            wsum += w;
        }
    }
    let mean_shift_bins = if wsum > 0.0 { shift / wsum } else { 0.0 };
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&i, &j| per_point[j].total_cmp(&per_point[i]));
    let points = order
        .iter()
        .take(worst)
        .map(|&k| {
            let s = full.pair_points(k).1 .0;
            (
                k,
                [s.x, s.y, s.z],
                per_point[k],
                cmp.per_transient[k].rel_l2,
            )
        })
        .collect();
    let (peak_bin, peak) = per_bin
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, &v)| (i, v))
        .unwrap_or((0, 0.0));
    let first = per_bin
        .iter()
        .position(|&v| v >= 0.5 * peak && peak > 0.0)
        .unwrap_or(peak_bin);
    let last = per_bin
        .iter()
        .rposition(|&v| v >= 0.5 * peak && peak > 0.0)
        .unwrap_or(peak_bin);
    let t = &full.time;
    Where {
        points,
        peak_bin,
        half_max_bins: [first, last],
        peak_path_m: t.bin_centre_m(peak_bin),
        half_max_path_m: [t.bin_centre_m(first), t.bin_centre_m(last)],
        changed: peak > 0.0,
        mean_shift_bins,
    }
}

/// Renders the full model of `job`, then every wanted simplified model and single-term
/// ablation, and compares each with the full model.
pub fn validate(
    job: &RenderJob,
    opts: &ValidateOptions,
    observe: &(dyn Fn(Stage) + Sync),
) -> Result<Validation, ValidationError> {
    let want = |name: &str| opts.wants(name);
    let mc = matches!(job.settings.method, Method::MonteCarlo { .. });
    let confocal = job.setup.mode == CaptureMode::Confocal;
    let mut notes: Vec<String> = Vec::new();
    let render = |j: &RenderJob, label: &str| -> Result<(Capture, f64), ValidationError> {
        let t0 = Instant::now();
        observe(Stage::Rendering(label));
        let out = crate::render(j, &|d, t| observe(Stage::Progress(d, t))).map_err(|e| {
            ValidationError::Render {
                label: label.to_string(),
                source: e,
            }
        })?;
        observe(Stage::Rendered(label));
        Ok((out.transient, t0.elapsed().as_secs_f64()))
    };

    let (full, full_s) = render(job, "full")?;
    observe(Stage::Reference {
        transients: full.n_transients(),
        bins: full.time.bins,
        seconds: full_s,
    });
    if full.total() <= 0.0 {
        return Err(ValidationError::NoSignal);
    }
    let mut rows: Vec<Row> = Vec::new();
    let mut push = |name: String,
                    kind: &'static str,
                    cap: Capture,
                    seconds: f64|
     -> Result<(), ValidationError> {
        let cmp = compare(&cap, &full, CountsSide::None).map_err(|e| ValidationError::Compare {
            name: name.clone(),
            detail: e.to_string(),
        })?;
        let at = locate(&cap, &full, &cmp, opts.worst);
        rows.push(Row {
            name,
            kind,
            seconds,
            overall: cmp.overall,
            at,
            comparison: cmp,
            capture: cap,
        });
        Ok(())
    };

    // Simplified models.
    if confocal {
        for (name, rule) in [
            ("algorithm1", BinRule::NearestCentre),
            ("algorithm1_literal_round", BinRule::Literal),
        ] {
            if !want(name) {
                continue;
            }
            let t0 = Instant::now();
            let cap = simplified::algorithm1(
                job,
                &Algorithm1Options {
                    resolution: opts.a1_resolution,
                    bin_rule: rule,
                },
            )
            .map_err(|e| ValidationError::Render {
                label: name.to_string(),
                source: e,
            })?;
            push(name.into(), "simplified", cap, t0.elapsed().as_secs_f64())?;
        }
        if want("s22") {
            let j = simplified::linear_confocal_job(job).map_err(ValidationError::Job)?;
            let (cap, s) = render(&j, "S22")?;
            push("s22".into(), "simplified", cap, s)?;
        }
    } else {
        notes.push("Algorithm 1 and S22 are confocal models: skipped for this capture mode".into());
    }
    // Single-term ablations.
    for name in TOGGLES {
        if !want(name) {
            continue;
        }
        if name == "interreflection" && !mc {
            notes.push("interreflection: needs the monte_carlo method (the deterministic one is single-bounce)".into());
            continue;
        }
        if name == "device_leg_delays" && !job.setup.time.timing.includes_device_legs() {
            notes.push(
                "device_leg_delays: the time axis excludes the device legs, so the toggle has no effect".into(),
            );
            continue;
        }
        let mut j = job.clone();
        flip(&mut j.settings.terms, name);
        let (cap, s) = render(&j, name)?;
        push(name.into(), "ablation", cap, s)?;
    }
    Ok(Validation {
        full,
        full_seconds: full_s,
        rows,
        notes,
    })
}

impl Validation {
    /// The table `nlos validate` prints: the reference, one line per row, the notes.
    pub fn table(&self, scene: &str) -> String {
        let (full, full_s) = (&self.full, self.full_seconds);
        let mut s = String::new();
        let _ = writeln!(s, "scene: {scene}");
        let _ = writeln!(
            s,
            "reference: full Eq. S13 model, {} scan points x {} bins of {:.2} ps ({:.2} s)",
            full.n_transients(),
            full.time.bins,
            full.time.bin_width_ps(),
            full_s
        );
        let _ = writeln!(
            s,
            "{:<26} {:>8} {:>8} {:>9} {:>9} {:>8} {:>7}  {:<27} {}",
            HEADER[0],
            HEADER[1],
            HEADER[2],
            HEADER[3],
            HEADER[4],
            HEADER[5],
            HEADER[6],
            HEADER[7],
            HEADER[8]
        );
        for r in &self.rows {
            let o = &r.overall;
            let pts: Vec<String> =
                r.at.points
                    .iter()
                    .map(|(_, s, _, _)| format!("({:+.2},{:+.2})", s[0], s[1]))
                    .collect();
            let _ = writeln!(
                s,
                "{:<26} {:>8.4} {:>8.4} {:>+9.2} {:>+9.2} {:>8.4} {:>7.2}  {:<27} {}",
                r.name,
                o.rel_l2,
                o.energy_ratio,
                o.peak_shift_bins,
                r.at.mean_shift_bins,
                o.ncc,
                r.seconds,
                if r.at.changed {
                    format!(
                        "{:.3} [{:.3}, {:.3}] m",
                        r.at.peak_path_m, r.at.half_max_path_m[0], r.at.half_max_path_m[1]
                    )
                } else {
                    "no change".into()
                },
                if r.at.changed {
                    pts.join(" ")
                } else {
                    String::new()
                }
            );
        }
        for n in &self.notes {
            let _ = writeln!(s, "note: {n}");
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pick_spreads_indices_evenly_and_flip_turns_each_toggle_once() {
        assert_eq!(pick(10, 3), vec![1, 5, 8]);
        assert_eq!(pick(4, 4), vec![0, 1, 2, 3]);
        let full = Terms::default();
        for name in TOGGLES {
            let mut t = full;
            flip(&mut t, name);
            assert_ne!(t, full, "{name}");
            flip(&mut t, name);
            assert_eq!(t, full, "{name}");
        }
    }
}
