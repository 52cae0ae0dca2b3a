//! A pilot render over a few scan points, to tell before a long render whether the chosen
//! method takes far longer than needed (`nlos render` warns; docs/scale.md, "Choosing a
//! method").
//!
//! The pilot integrates Eq. S13 for `points` transients spread over the capture
//! with the job's own method and with the hierarchical integrator at its default
//! thresholds (the default of `nlos dataset`), each on one thread, and reports the seconds
//! per transient of both and how far the hierarchical transients are from the job's:
//! the per-point relative error of the totals (RMS and worst, points whose total is at
//! least 10⁻³ of the largest) and the relative L2 distance after summing 8 bins (the
//! metric of BENCHMARKS.md's equal-error tables). The transients are τ before the sensor.
//!
//! The errors depend only on the job (same bits at any thread count); the seconds are the
//! pilot thread's CPU time (`nlos_core::clock`), so a loaded machine does not inflate
//! them, and the estimate assumes the pilot points cost what the average point costs.

use crate::error::RenderError;
use crate::kit::{validate, Prepared};
use crate::render::{render_point, MethodState, RenderOptions};
use crate::scene::{
    DEFAULT_CLUSTER_FOOTPRINT_BINS, DEFAULT_CLUSTER_SOLID_ANGLE_SR,
    DEFAULT_HIERARCHICAL_MAX_FOOTPRINT_BINS, DEFAULT_MAX_SOLID_ANGLE_SR,
};
use crate::world::{Method, RenderJob};
use serde::Serialize;
use std::time::Instant;

/// The pilot thread's CPU clock (the wall clock where there is none).
struct Clock {
    cpu: Option<f64>,
    wall: Instant,
}

impl Clock {
    fn start() -> Self {
        Self {
            cpu: nlos_core::clock::thread_cpu_seconds(),
            wall: Instant::now(),
        }
    }

    fn seconds(&self) -> f64 {
        match (self.cpu, nlos_core::clock::thread_cpu_seconds()) {
            (Some(a), Some(b)) => b - a,
            _ => self.wall.elapsed().as_secs_f64(),
        }
    }
}

/// The hierarchical integrator at its default thresholds (what a scene gets with
/// `"method": {"type": "hierarchical"}` and nothing else).
pub fn default_hierarchical() -> Method {
    Method::Hierarchical {
        cluster_solid_angle_sr: DEFAULT_CLUSTER_SOLID_ANGLE_SR,
        cluster_footprint_bins: DEFAULT_CLUSTER_FOOTPRINT_BINS,
        max_solid_angle_sr: DEFAULT_MAX_SOLID_ANGLE_SR,
        max_footprint_bins: DEFAULT_HIERARCHICAL_MAX_FOOTPRINT_BINS,
    }
}

/// What the pilot measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PilotReport {
    /// The transients rendered (indices into the capture).
    pub points: Vec<usize>,
    /// Transients in the whole capture.
    pub n_transients: usize,
    /// The job's method, one thread: CPU seconds per transient (mean over `points`).
    pub seconds_per_point: f64,
    /// The hierarchical integrator at its defaults, one thread: CPU seconds per transient.
    pub hierarchical_seconds_per_point: f64,
    /// What a hierarchical render builds once (BVH, pairs, cluster tree), CPU seconds.
    pub hierarchical_build_seconds: f64,
    /// Per-point relative error of the hierarchical totals against the job's method: RMS.
    pub hierarchical_rms: f64,
    /// … and the worst point.
    pub hierarchical_worst: f64,
    /// Relative L2 of the hierarchical transients against the job's, after summing 8 bins.
    pub hierarchical_rel_l2: f64,
}

impl PilotReport {
    /// Estimated CPU seconds of the job's method over every transient.
    pub fn estimated_seconds(&self) -> f64 {
        self.seconds_per_point * self.n_transients as f64
    }

    /// Estimated CPU seconds of the hierarchical integrator over every transient.
    pub fn estimated_hierarchical_seconds(&self) -> f64 {
        self.hierarchical_build_seconds
            + self.hierarchical_seconds_per_point * self.n_transients as f64
    }
}

/// `points` transient indices spread over `0..n` by the golden-ratio sequence
/// ⌊n · frac((i + ½) φ⁻¹)⌋, sorted: spread along the capture's order and, on a row-major
/// grid, over rows and columns alike (evenly spaced indices would fall in one column
/// when the count divides the row length).
pub fn pilot_points(n: usize, points: usize) -> Vec<usize> {
    const INV_PHI: f64 = 0.618_033_988_749_894_9;
    let mut v: Vec<usize> = (0..points.min(n))
        .map(|i| ((n as f64 * (((i as f64 + 0.5) * INV_PHI) % 1.0)) as usize).min(n - 1))
        .collect();
    v.sort_unstable();
    v.dedup();
    v
}

/// Runs the pilot over `points` transients (see the module doc). The job is validated
/// first; any method is accepted (a hierarchical job compares the defaults against its
/// own thresholds).
pub fn pilot(
    job: &RenderJob,
    options: &RenderOptions,
    points: usize,
) -> Result<PilotReport, RenderError> {
    validate(job)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| RenderError::Settings(format!("thread pool: {e}")))?;
    pool.install(|| {
        let empty = job.setup.empty_capture()?;
        let n = empty.n_transients();
        let idx = pilot_points(n, points);
        let t = Clock::start();
        let prep = Prepared::new(job, &empty)?;
        let shared_build = t.seconds();
        let run = |method: Method| -> (Vec<Vec<f64>>, f64, f64) {
            let t = Clock::start();
            let state = MethodState::of(&prep, method, options);
            let build = t.seconds();
            let t = Clock::start();
            let rows: Vec<Vec<f64>> = idx
                .iter()
                .map(|&k| render_point(&prep, &state, k).acc.bins)
                .collect();
            let per = t.seconds() / idx.len().max(1) as f64;
            (rows, per, build)
        };
        let (own, own_s, _) = run(job.settings.method);
        let (hier, hier_s, hier_build) = run(default_hierarchical());
        let (rms, worst) = per_point_errors(&hier, &own);
        Ok(PilotReport {
            points: idx,
            n_transients: n,
            seconds_per_point: own_s,
            hierarchical_seconds_per_point: hier_s,
            hierarchical_build_seconds: shared_build + hier_build,
            hierarchical_rms: rms,
            hierarchical_worst: worst,
            hierarchical_rel_l2: rel_l2_rebinned(&hier, &own, 8),
        })
    })
}

/// Per-point relative error of the totals of `a` against `reference`: (RMS, worst) over
/// the points whose reference total is at least 10⁻³ of the largest (0, 0 when none).
pub fn per_point_errors(a: &[Vec<f64>], reference: &[Vec<f64>]) -> (f64, f64) {
    let tot = |v: &Vec<f64>| v.iter().sum::<f64>();
    let peak = reference.iter().map(tot).fold(0.0f64, f64::max);
    let (mut e2, mut worst, mut n) = (0.0, 0.0f64, 0usize);
    for (x, r) in a.iter().zip(reference) {
        let (x, r) = (tot(x), tot(r));
        if peak > 0.0 && r >= 1e-3 * peak {
            let e = x / r - 1.0;
            e2 += e * e;
            worst = worst.max(e.abs());
            n += 1;
        }
    }
    if n == 0 {
        (0.0, 0.0)
    } else {
        ((e2 / n as f64).sqrt(), worst)
    }
}

/// ‖a − r‖ / ‖r‖ over every point after summing `group` bins (0 when `r` is zero).
pub fn rel_l2_rebinned(a: &[Vec<f64>], reference: &[Vec<f64>], group: usize) -> f64 {
    let (mut d2, mut r2) = (0.0, 0.0);
    for (x, r) in a.iter().zip(reference) {
        for (cx, cr) in x.chunks(group).zip(r.chunks(group)) {
            let (sx, sr) = (cx.iter().sum::<f64>(), cr.iter().sum::<f64>());
            d2 += (sx - sr) * (sx - sr);
            r2 += sr * sr;
        }
    }
    if r2 > 0.0 {
        (d2 / r2).sqrt()
    } else {
        0.0
    }
}

/// The one-paragraph advice `nlos render` prints when `report` says the job's method takes
/// far longer than the hierarchical integrator for an error within `max_rms`: at least
/// `min_seconds` estimated and `min_ratio` times the hierarchical estimate. `None` when
/// the method is not worth changing.
pub fn advice(
    report: &PilotReport,
    max_rms: f64,
    min_seconds: f64,
    min_ratio: f64,
) -> Option<String> {
    let own = report.estimated_seconds();
    let hier = report.estimated_hierarchical_seconds();
    if own < min_seconds || own < min_ratio * hier || report.hierarchical_rms > max_rms {
        return None;
    }
    Some(format!(
        "a pilot over {} of {} scan points estimates {} of CPU for this method; the \
         hierarchical integrator at its defaults would take about {} and differs from it \
         by {:.2} % per point (RMS; worst {:.2} %, rel. L2 {:.4}) on the pilot points: set \
         \"render\": {{\"method\": {{\"type\": \"hierarchical\"}}}} unless the exact \
         integral is needed (docs/scale.md, \"Choosing a method\")",
        report.points.len(),
        report.n_transients,
        human_seconds(own),
        human_seconds(hier),
        100.0 * report.hierarchical_rms,
        100.0 * report.hierarchical_worst,
        report.hierarchical_rel_l2,
    ))
}

/// `12 s`, `4.5 min`, `2.1 h`.
pub fn human_seconds(s: f64) -> String {
    if s < 90.0 {
        format!("{s:.1} s")
    } else if s < 5400.0 {
        format!("{:.1} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pilot_points_are_spread_and_distinct() {
        // 32 × 32 row-major: rows 5, 9, 17, 29 and columns 7, 28, 14, 21.
        assert_eq!(pilot_points(1024, 4), vec![167, 316, 558, 949]);
        assert_eq!(pilot_points(3, 4), vec![0, 1, 2]);
        assert_eq!(pilot_points(0, 4), Vec::<usize>::new());
    }

    #[test]
    fn errors_against_a_reference() {
        let r = vec![vec![1.0, 1.0], vec![2.0, 2.0], vec![0.0, 0.0]];
        let a = vec![vec![1.1, 1.0], vec![2.0, 2.0], vec![5.0, 0.0]];
        let (rms, worst) = per_point_errors(&a, &r);
        // Point 0 is 5 % off, point 1 exact, point 2 has no signal in the reference.
        assert!((worst - 0.05).abs() < 1e-12);
        assert!((rms - (0.05f64.powi(2) / 2.0).sqrt()).abs() < 1e-12);
        let l2 = rel_l2_rebinned(&a, &r, 2);
        assert!((l2 - ((0.01f64 + 25.0) / (4.0 + 16.0)).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn advice_only_when_slow_and_close() {
        let mut r = PilotReport {
            points: vec![1, 2, 3, 4],
            n_transients: 1000,
            seconds_per_point: 1.0,
            hierarchical_seconds_per_point: 0.01,
            hierarchical_build_seconds: 0.5,
            hierarchical_rms: 0.002,
            hierarchical_worst: 0.004,
            hierarchical_rel_l2: 0.01,
        };
        let a = advice(&r, 0.01, 60.0, 10.0).expect("1000 s against 10.5 s");
        assert!(a.contains("16.7 min") && a.contains("10.5 s") && a.contains("0.20 %"));
        r.hierarchical_rms = 0.02;
        assert!(advice(&r, 0.01, 60.0, 10.0).is_none(), "too far off");
        r.hierarchical_rms = 0.002;
        r.seconds_per_point = 0.05;
        assert!(advice(&r, 0.01, 60.0, 10.0).is_none(), "50 s is short");
        r.seconds_per_point = 1.0;
        r.hierarchical_seconds_per_point = 0.2;
        assert!(advice(&r, 0.01, 60.0, 10.0).is_none(), "only 5x faster");
    }
}
