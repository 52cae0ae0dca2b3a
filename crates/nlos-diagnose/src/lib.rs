//! # nlos-diagnose
//!
//! When a simulation and a real recording differ: find where, say which physics the
//! simulation left out, model it, refit, and show the fit improve.
//!
//! 1. **Locate** ([`locate`]): the nuisance fit (global scale, optionally time zero) by
//!    Poisson maximum likelihood, then the Poisson deviance per scan point and per time
//!    window, standardised by its exact mean and variance under the fitted model and
//!    flagged against the max-statistic over all regions of a parametric bootstrap, so
//!    that the family-wise false-alarm rate is α (default 1 %).
//! 2. **Explain** ([`diagnose`]): every effect of the [`CATALOGUE`] is a parametric
//!    operator on the rendered expectation ([`effects`]); each candidate is fitted by
//!    maximum likelihood ([`fit()`]), ranked by BIC, and accepted greedily while ΔBIC
//!    exceeds a threshold. Uncertainties come from the Fisher information.
//! 3. **Report**: [`Diagnosis`] (serde; [`report`] turns it into text) holds what was found, its parameters with
//!    standard errors, where it shows, deviance and χ²/dof before and after.
//!
//! [`generate`] conceals effects in a rendered expectation to test all of this.
//!
//! ```
//! use nlos_diagnose::{diagnose, generate, DiagnoseOptions, Effect, Problem};
//!
//! // A toy expectation: 16 points, a pulse whose time varies over the wall.
//! let (n, bins) = (16, 64);
//! let mut base = vec![0.0; n * bins];
//! for k in 0..n {
//!     for t in 0..bins {
//!         let c = 20.0 + k as f64;
//!         base[k * bins + t] = 50.0 * (-((t as f64 - c) / 2.0).powi(2)).exp();
//!     }
//! }
//! let xy = (0..n).map(|k| [((k / 4) as f64 - 1.5) / 1.5, ((k % 4) as f64 - 1.5) / 1.5]).collect();
//! let mut p = Problem::new(base, vec![0.0; n * bins], n, bins, 16.0, 0.0, xy).unwrap();
//! // The measurement has 2 counts per bin of background the simulation left out.
//! let inj = [generate::Injection { effect: Effect::Bias, params: vec![2.0] }];
//! p.y = generate::conceal(&p, 1.0, &inj, 7);
//! let (d, _, _) = diagnose(&p, &DiagnoseOptions::default(), &|_, _| {}).unwrap();
//! assert_eq!(d.found[0].effect, Effect::Bias);
//! assert!((d.found[0].params[0].value - 2.0).abs() < 5.0 * d.found[0].params[0].std_err);
//! ```

pub mod effects;
mod error;
mod explain;
mod fit;
pub mod generate;
pub mod geometry;
mod locate;
pub mod recon_scene;
pub mod report;

pub use effects::{predict, Effect, ParamSpec, Transform, CATALOGUE, GEOMETRY_EFFECTS};
pub use error::DiagnoseError;
pub use explain::{
    diagnose, CandidateScore, DiagnoseOptions, Diagnosis, EffectReport, FitSummary, ParamValue,
    StepReport,
};
pub use fit::{fit, fit_from, Fit};
pub use geometry::{BasisOptions, GeometryBasis};
pub use locate::{locate, LocateOptions, Location, TimeWindow};

use nlos_core::{Capture, ScanPoints, M_PER_PS};

/// A simulation (the rendered expectation μ₀) and a measurement (counts y) of the same
/// scan on the same time axis, flattened transient-major like [`Capture`].
#[derive(Debug, Clone)]
pub struct Problem {
    /// Transients.
    pub n: usize,
    pub bins: usize,
    pub bin_ps: f64,
    /// Start of bin 0 (for reporting time ranges).
    pub t_start_ps: f64,
    /// Nominal expected counts μ₀ (noise-free), `n · bins`.
    pub base: Vec<f64>,
    /// Measured counts, `n · bins`.
    pub y: Vec<f64>,
    /// Scan-point coordinates on the wall, normalised to [−1, 1].
    pub xy: Vec<[f64; 2]>,
    /// A measured timing response `(first_delay_bins, weights)` for
    /// [`Effect::MeasuredResponse`].
    pub response: Option<(i64, Vec<f64>)>,
    /// Components of the nominal scene for the geometry effects
    /// ([`Effect::WallPose`], [`Effect::Occluder`], [`Effect::NonLambertian`],
    /// [`Effect::InterReflection`]).
    pub geometry: Option<std::sync::Arc<GeometryBasis>>,
}

impl Problem {
    pub fn new(
        base: Vec<f64>,
        y: Vec<f64>,
        n: usize,
        bins: usize,
        bin_ps: f64,
        t_start_ps: f64,
        xy: Vec<[f64; 2]>,
    ) -> Result<Self, DiagnoseError> {
        let bad = |detail: String| DiagnoseError::InvalidInput {
            what: "problem",
            detail,
        };
        if n == 0 || bins == 0 {
            return Err(bad(format!("{n} transients of {bins} bins")));
        }
        if base.len() != n * bins || y.len() != n * bins || xy.len() != n {
            return Err(bad(format!(
                "expected {n}×{bins} samples and {n} coordinates, got simulation {}, measurement {}, coordinates {}",
                base.len(),
                y.len(),
                xy.len()
            )));
        }
        if !(bin_ps.is_finite() && bin_ps > 0.0) {
            return Err(bad(format!("bin width {bin_ps} ps")));
        }
        if let Some(i) = base.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(bad(format!(
                "simulated sample {i} (transient {}, bin {}) is {} (expected finite, >= 0)",
                i / bins,
                i % bins,
                base[i]
            )));
        }
        if let Some(i) = y.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(bad(format!(
                "measured sample {i} (transient {}, bin {}) is {} (expected counts >= 0)",
                i / bins,
                i % bins,
                y[i]
            )));
        }
        if base.iter().all(|&v| v == 0.0) {
            return Err(bad("the simulation is all zeros".into()));
        }
        Ok(Self {
            n,
            bins,
            bin_ps,
            t_start_ps,
            base,
            y,
            xy,
            response: None,
            geometry: None,
        })
    }

    /// The problem of a rendered expectation `nominal` against a `measured` capture of
    /// the same scan (the nominal one is rebinned when the time axes differ).
    pub fn from_captures(nominal: &Capture, measured: &Capture) -> Result<Self, DiagnoseError> {
        nlos_core::compare::check_same_geometry(nominal, measured, 1e-3)
            .map_err(DiagnoseError::Mismatch)?;
        if nominal.time.timing != measured.time.timing {
            return Err(DiagnoseError::Mismatch(format!(
                "time conventions differ: simulation {:?}, measurement {:?}",
                nominal.time.timing, measured.time.timing
            )));
        }
        let (n, to) = (measured.n_transients(), measured.time);
        let base: Vec<f64> = (0..n)
            .flat_map(|k| {
                if nominal.time == to {
                    nominal.transient(k).iter().map(|&v| v as f64).collect()
                } else {
                    nlos_core::compare::rebin(nominal.transient(k), &nominal.time, &to)
                }
            })
            .collect();
        let y = measured.data.iter().map(|&v| v as f64).collect();
        Self::new(
            base,
            y,
            n,
            to.bins,
            to.bin_width_m / M_PER_PS,
            to.t_start_m / M_PER_PS,
            scan_coordinates(&measured.sensors, measured, n),
        )
    }

    /// Adds a measured timing response sampled at `curve_bin_ps` (see [`response_kernel`]).
    pub fn with_response(
        mut self,
        curve: &[f64],
        curve_bin_ps: f64,
    ) -> Result<Self, DiagnoseError> {
        self.response = Some(response_kernel(curve, curve_bin_ps, self.bin_ps)?);
        Ok(self)
    }

    /// Adds the rendered components of the nominal scene (on this problem's time axis).
    pub fn with_geometry(mut self, g: GeometryBasis) -> Result<Self, DiagnoseError> {
        let sizes_ok = g.n == self.n
            && g.bins == self.bins
            && g.diffuse.len() == self.n * self.bins
            && g.cells.iter().all(|c| c.mu.len() == self.n * self.bins)
            && g.lobes.iter().all(|(_, l)| l.len() == self.n * self.bins)
            && g.higher
                .as_ref()
                .is_none_or(|h| h.len() == self.n * self.bins);
        if !sizes_ok || (g.bin_ps - self.bin_ps).abs() > 1e-6 * self.bin_ps {
            return Err(DiagnoseError::InvalidInput {
                what: "geometry basis",
                detail: format!(
                    "components of {} transients x {} bins of {} ps for a problem of {} x {} of {} ps",
                    g.n, g.bins, g.bin_ps, self.n, self.bins, self.bin_ps
                ),
            });
        }
        self.geometry = Some(std::sync::Arc::new(g));
        Ok(self)
    }

    /// Keeps bins `[t0, t1)` of every transient.
    pub fn crop(&self, t0: usize, t1: usize) -> Result<Self, DiagnoseError> {
        let t1 = t1.min(self.bins);
        if t0 >= t1 {
            return Err(DiagnoseError::InvalidInput {
                what: "crop",
                detail: format!("empty bin range {t0}..{t1}"),
            });
        }
        let take = |v: &[f64]| -> Vec<f64> {
            v.chunks_exact(self.bins)
                .flat_map(|r| r[t0..t1].iter().copied())
                .collect()
        };
        let mut out = Self::new(
            take(&self.base),
            take(&self.y),
            self.n,
            t1 - t0,
            self.bin_ps,
            self.t_start_ps + t0 as f64 * self.bin_ps,
            self.xy.clone(),
        )?;
        out.response = self.response.clone();
        if let Some(g) = &self.geometry {
            out = out.with_geometry(g.crop(t0, t1))?;
        }
        Ok(out)
    }

    pub(crate) fn scale_guess(&self) -> f64 {
        let (sy, sb): (f64, f64) = (self.y.iter().sum(), self.base.iter().sum());
        if sy > 0.0 && sb > 0.0 {
            sy / sb
        } else {
            1.0
        }
    }

    /// Integer lag (bins) maximising the correlation of the summed measured and simulated
    /// profiles: the starting point of a time-zero fit.
    pub(crate) fn lag_guess_bins(&self) -> f64 {
        self.lag_guess_bins_against(&self.base)
    }

    /// Integer lag (bins) maximising the correlation of the summed measured profile with
    /// the summed profile of `model` (an expectation on this problem's bins).
    pub(crate) fn lag_guess_bins_against(&self, model: &[f64]) -> f64 {
        let sum = |v: &[f64]| -> Vec<f64> {
            let mut s = vec![0.0; self.bins];
            for r in v.chunks_exact(self.bins) {
                s.iter_mut().zip(r).for_each(|(a, b)| *a += b);
            }
            let m = s.iter().sum::<f64>() / self.bins as f64;
            s.iter_mut().for_each(|v| *v -= m);
            s
        };
        let (a, b) = (sum(&self.y), sum(model));
        let max_lag = (self.bins / 4) as i64;
        let mut best = (0i64, f64::NEG_INFINITY);
        for lag in -max_lag..=max_lag {
            let c: f64 = (0..self.bins as i64)
                .filter_map(|t| {
                    let s = t - lag;
                    (s >= 0 && s < self.bins as i64).then(|| a[t as usize] * b[s as usize])
                })
                .sum();
            if c > best.1 {
                best = (lag, c);
            }
        }
        best.0 as f64
    }

    pub(crate) fn max_row_sum(&self) -> f64 {
        self.y
            .chunks_exact(self.bins)
            .map(|r| r.iter().sum::<f64>())
            .fold(0.0, f64::max)
    }
}

/// Scan-point coordinates normalised to [−1, 1]: the grid indices when the scan is a
/// grid, else the points projected on the wall's plane.
pub fn scan_coordinates(points: &ScanPoints, cap: &Capture, n: usize) -> Vec<[f64; 2]> {
    let per_point: Vec<[f64; 2]> = if let Some([nx, ny]) = points.grid {
        (0..points.len())
            .map(|i| {
                let c = |j: usize, m: usize| {
                    if m > 1 {
                        2.0 * j as f64 / (m - 1) as f64 - 1.0
                    } else {
                        0.0
                    }
                };
                [c(i / ny, nx), c(i % ny, ny)]
            })
            .collect()
    } else {
        let c = points.points.iter().copied().sum::<nlos_core::DVec3>() / points.len() as f64;
        let nrm = points
            .normals
            .iter()
            .copied()
            .sum::<nlos_core::DVec3>()
            .normalize_or_zero();
        let far = points
            .points
            .iter()
            .map(|p| *p - c)
            .max_by(|a, b| a.length().total_cmp(&b.length()))
            .unwrap_or(nlos_core::DVec3::X);
        let u = (far - nrm * far.dot(nrm)).normalize_or(nlos_core::DVec3::X);
        let v = nrm.cross(u);
        let raw: Vec<[f64; 2]> = points
            .points
            .iter()
            .map(|p| [(*p - c).dot(u), (*p - c).dot(v)])
            .collect();
        let m = raw
            .iter()
            .fold(0.0f64, |m, q| m.max(q[0].abs()).max(q[1].abs()))
            .max(1e-12);
        raw.iter().map(|q| [q[0] / m, q[1] / m]).collect()
    };
    (0..n).map(|k| per_point[cap.pair(k).1]).collect()
}

/// A measured timing response as a delay kernel on bins of `bin_ps`: the curve is
/// rebinned by exact overlap, its floor (the median of its lowest 10 % of samples) is
/// removed, it is normalised to unit sum, and delays are counted from its peak.
pub fn response_kernel(
    curve: &[f64],
    curve_bin_ps: f64,
    bin_ps: f64,
) -> Result<(i64, Vec<f64>), DiagnoseError> {
    let bad = |detail: String| DiagnoseError::InvalidInput {
        what: "measured response",
        detail,
    };
    if curve.len() < 3 || curve.iter().any(|v| !v.is_finite()) {
        return Err(bad(format!(
            "need at least 3 finite samples, got {}",
            curve.len()
        )));
    }
    if !(curve_bin_ps > 0.0 && bin_ps > 0.0) {
        return Err(bad(format!("bin widths {curve_bin_ps} ps and {bin_ps} ps")));
    }
    let mut sorted = curve.to_vec();
    sorted.sort_by(f64::total_cmp);
    let floor = sorted[sorted.len() / 20];
    let peak = curve
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, _)| i)
        .unwrap_or(0);
    // Rebin: curve sample i covers delay [(i − peak − ½), (i − peak + ½)) curve bins.
    let to_bins = |i: f64| (i - peak as f64) * curve_bin_ps / bin_ps;
    let lo = to_bins(-0.5).floor() as i64;
    let hi = to_bins(curve.len() as f64 - 0.5).ceil() as i64;
    let mut w = vec![0.0; (hi - lo + 1) as usize];
    for (i, &v) in curve.iter().enumerate() {
        let v = (v - floor).max(0.0);
        let (a, b) = (to_bins(i as f64 - 0.5) + 0.5, to_bins(i as f64 + 0.5) + 0.5);
        let mut j = a.floor();
        while j < b {
            let ov = b.min(j + 1.0) - a.max(j);
            let idx = j as i64 - lo;
            if ov > 0.0 && idx >= 0 && (idx as usize) < w.len() {
                w[idx as usize] += v * ov / (b - a);
            }
            j += 1.0;
        }
    }
    let s: f64 = w.iter().sum();
    if s.is_nan() || s <= 0.0 {
        return Err(bad("the curve has no signal above its floor".into()));
    }
    w.iter_mut().for_each(|v| *v /= s);
    Ok((lo, w))
}
