//! The SPAD + TCSPC sensor model: τ^SPAD = Pois(τ * j + b) (Eq. S18) with the timing
//! response j of Eq. S19–S21.

use crate::numerics::{convolve_delay_f32, midpoint_kernel};
use crate::rng;
use crate::{Capture, CoreError, M_PER_PS};
use rand_distr::{Distribution, Poisson};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Parameters of the timing response of Eq. S19–S21, in picoseconds.
///
/// j(t) = Gaus(t; μ, σ) + γ·Exp(t; μ, κ0, κ1)                      (Eq. S19)
/// Gaus = exp(−(t−μ)²/(2σ²))                                        (Eq. S20, as written)
/// Exp  = t^(−1/2) · exp(−(t−μ)²/(κ0·t)) · (1 + (t−μ)/(κ1·t))        (Eq. S21)
///
/// `t` is the response's own time axis (t > 0), with the Gaussian peak at μ. The factor
/// (1 + (t−μ)/(κ1 t)) turns negative a little before μ; a photon density cannot, so the
/// tail is clamped at zero there. κ0, κ1, γ are taken as magnitudes (the authors' code
/// applies abs() to them too).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JitterModel {
    pub mu_ps: f64,
    pub sigma_ps: f64,
    pub kappa0_ps: f64,
    pub kappa1: f64,
    /// Weight of the tail, in the ps^(1/2) units that make γ·Exp comparable to Gaus.
    pub gamma: f64,
}

impl JitterModel {
    /// A pure Gaussian response of the given standard deviation.
    pub fn gaussian(sigma_ps: f64) -> Self {
        Self {
            mu_ps: 6.0 * sigma_ps,
            sigma_ps,
            kappa0_ps: 1.0,
            kappa1: 1.0,
            gamma: 0.0,
        }
    }

    /// Converts parameters expressed in bins of `bin_ps` picoseconds, with S20 as written
    /// (2σ²). The tail weight carries a t^(−1/2), so γ_ps = γ_bins · √bin_ps.
    pub fn from_bins(
        mu: f64,
        sigma: f64,
        kappa0: f64,
        kappa1: f64,
        gamma: f64,
        bin_ps: f64,
    ) -> Self {
        Self {
            mu_ps: mu * bin_ps,
            sigma_ps: sigma * bin_ps,
            kappa0_ps: kappa0.abs() * bin_ps,
            kappa1: kappa1.abs(),
            gamma: gamma.abs() * bin_ps.sqrt(),
        }
    }

    /// Converts the Onsite authors' fitted numbers (bins; their Gaussian is
    /// exp(−(t−μ)²/(2σ)²) = exp(−(t−μ)²/(4σ²)), so σ_S20 = √2·σ_theirs).
    pub fn from_authors_convention(
        mu: f64,
        sigma: f64,
        kappa0: f64,
        kappa1: f64,
        gamma: f64,
        bin_ps: f64,
    ) -> Self {
        Self::from_bins(
            mu,
            sigma * std::f64::consts::SQRT_2,
            kappa0,
            kappa1,
            gamma,
            bin_ps,
        )
    }

    pub fn validate(&self) -> Result<(), CoreError> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !ok(self.mu_ps) || !ok(self.sigma_ps) || !ok(self.kappa0_ps) || !ok(self.kappa1) {
            return Err(CoreError::Sensor(format!(
                "jitter mu_ps, sigma_ps, kappa0_ps, kappa1 must be positive and finite, got {self:?}"
            )));
        }
        if !(self.gamma.is_finite() && self.gamma >= 0.0) {
            return Err(CoreError::Sensor(format!(
                "jitter gamma must be >= 0, got {}",
                self.gamma
            )));
        }
        Ok(())
    }

    /// Eq. S19 evaluated at t picoseconds (unnormalised).
    pub fn eval(&self, t_ps: f64) -> f64 {
        let d = t_ps - self.mu_ps;
        // Eq. S20 (2σ², as written).
        let gaus = (-(d * d) / (2.0 * self.sigma_ps * self.sigma_ps)).exp();
        let tail = if t_ps > 0.0 && self.gamma > 0.0 {
            // Eq. S21.
            let e = t_ps.powf(-0.5)
                * (-(d * d) / (self.kappa0_ps * t_ps)).exp()
                * (1.0 + d / (self.kappa1 * t_ps));
            e.max(0.0)
        } else {
            0.0
        };
        gaus + self.gamma * tail
    }

    /// The response integrated over bins of `bin_ps`, normalised to sum 1, as delays
    /// relative to the Gaussian peak μ: returns `(first_delay_bins, weights)` where
    /// `weights[i]` is the probability of a delay of `first_delay_bins + i` bins.
    /// The support runs from μ−6σ to where the tail falls below 1e−7 of the peak.
    pub fn kernel(&self, bin_ps: f64) -> (i64, Vec<f64>) {
        let lo = ((-6.0 * self.sigma_ps) / bin_ps).floor() as i64;
        let mut hi = ((6.0 * self.sigma_ps) / bin_ps).ceil() as i64;
        if self.gamma > 0.0 {
            // Walk out until the tail is negligible (cap at 10 ns of delay).
            let peak = self.eval(self.mu_ps);
            let cap = (10_000.0 / bin_ps).ceil() as i64;
            while hi < cap && self.eval(self.mu_ps + hi as f64 * bin_ps) > 1e-7 * peak {
                hi += 1;
            }
        }
        // Eq. S19 integrated over each bin by the midpoint rule (8 samples a bin).
        let w = midpoint_kernel(lo, hi, 8, |x| self.eval(self.mu_ps + x * bin_ps));
        (lo, w)
    }
}

/// The sensor of Eq. S18: jitter convolution, bias and Poisson counting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SensorModel {
    /// Timing response; `None` is an ideal (Dirac) response.
    #[serde(default)]
    pub jitter: Option<JitterModel>,
    /// Background counts per bin b (dark counts and ambient light).
    #[serde(default)]
    pub bias: f64,
    /// Draw Poisson counts (Eq. S18) in addition to the expectation.
    #[serde(default)]
    pub poisson: bool,
    /// Seed of the Poisson draws.
    #[serde(default)]
    pub seed: u64,
}

impl SensorModel {
    pub fn validate(&self) -> Result<(), CoreError> {
        if let Some(j) = &self.jitter {
            j.validate()?;
        }
        if !(self.bias.is_finite() && self.bias >= 0.0) {
            return Err(CoreError::Sensor(format!(
                "bias must be >= 0, got {}",
                self.bias
            )));
        }
        Ok(())
    }

    /// Expected counts τ * j + b (the argument of Pois in Eq. S18), in place.
    pub fn apply_expected(&self, cap: &mut Capture) {
        let time = cap.time;
        self.apply_expected_rows(&mut cap.data, &time);
    }

    /// [`Self::apply_expected`] on whole transients `rows` (`rows.len()` a multiple of
    /// `time.bins`): each transient is processed on its own, so any slice of a capture
    /// gets the bits it would get inside the whole capture.
    pub fn apply_expected_rows(&self, rows: &mut [f32], time: &crate::TimeAxis) {
        let bins = time.bins;
        let bin_ps = time.bin_width_m / M_PER_PS;
        let kernel = self.jitter.map(|j| j.kernel(bin_ps));
        let bias = self.bias as f32;
        rows.par_chunks_mut(bins).for_each(|row| {
            if let Some((lo, w)) = &kernel {
                let out = convolve_delay_f32(row, *lo, w);
                row.copy_from_slice(&out);
            }
            if bias != 0.0 {
                row.iter_mut().for_each(|v| *v += bias);
            }
        });
    }

    /// Poisson counts drawn from the expectation in `cap` (Eq. S18). Transient `k` uses its
    /// own stream, so the result does not depend on the thread count.
    pub fn sample_counts(&self, expected: &Capture) -> Capture {
        let mut out = expected.clone();
        self.sample_counts_rows(&mut out.data, out.time.bins, 0);
        out
    }

    /// [`Self::sample_counts`] in place on the whole transients `first, first + 1, ...`
    /// held in `rows` (the stream of transient `k` is keyed by its index in the capture,
    /// so a slice of rows draws exactly the counts the whole capture would).
    pub fn sample_counts_rows(&self, rows: &mut [f32], bins: usize, first: usize) {
        let seed = self.seed;
        rows.par_chunks_mut(bins).enumerate().for_each(|(i, row)| {
            let k = (first + i) as u64;
            let mut r = rng::stream(seed, rng::domain::SENSOR_POISSON, k);
            for v in row.iter_mut() {
                let lam = *v as f64;
                *v = if lam > 0.0 && lam.is_finite() {
                    Poisson::new(lam)
                        .map(|p| p.sample(&mut r) as f32)
                        .unwrap_or(0.0)
                } else {
                    0.0
                };
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_kernel_has_unit_sum_and_the_s20_width() {
        // Eq. S20 as written: variance σ².
        let j = JitterModel::gaussian(40.0);
        let (lo, w) = j.kernel(4.0);
        let sum: f64 = w.iter().sum();
        assert!((sum - 1.0).abs() < 1e-12);
        let mean: f64 = w
            .iter()
            .enumerate()
            .map(|(i, v)| (lo + i as i64) as f64 * v)
            .sum();
        let var: f64 = w
            .iter()
            .enumerate()
            .map(|(i, v)| ((lo + i as i64) as f64 - mean).powi(2) * v)
            .sum();
        // σ = 10 bins; binning adds 1/12 bin².
        assert!(mean.abs() < 1e-9, "mean {mean}");
        assert!((var - (100.0 + 1.0 / 12.0)).abs() < 0.05, "var {var}");
    }

    #[test]
    fn authors_convention_converts_sigma_by_sqrt2() {
        let j = JitterModel::from_authors_convention(300.0, 13.5, -29.8, -0.0492, 4.78, 4.0);
        assert!((j.sigma_ps - 13.5 * 4.0 * 2f64.sqrt()).abs() < 1e-9);
        // Their Gaussian at t = μ + 2σ_theirs: exp(−(2σ)²/(2σ)²) = e^−1.
        let t = j.mu_ps + 2.0 * 13.5 * 4.0;
        let g = (-(t - j.mu_ps).powi(2) / (2.0 * j.sigma_ps.powi(2))).exp();
        assert!((g - (-1.0f64).exp()).abs() < 1e-12);
    }

    #[test]
    fn tail_model_matches_bin_units() {
        // The same response expressed in bins and in ps gives the same shape.
        let (mu, sig, k0, k1, g) = (300.54, 13.5, 29.8, 0.0492, 4.78);
        let j = JitterModel::from_bins(mu, sig, k0, k1, g, 4.0);
        for tb in [250.0f64, 300.0, 320.0, 400.0, 800.0] {
            let d = tb - mu;
            let gaus = (-(d * d) / (2.0 * sig * sig)).exp();
            let e = (tb.powf(-0.5) * (-(d * d) / (k0 * tb)).exp() * (1.0 + d / (k1 * tb))).max(0.0);
            let bins_val = gaus + g * e;
            let ps_val = j.eval(tb * 4.0);
            assert!(
                (bins_val - ps_val).abs() < 1e-9 * bins_val.max(1e-30),
                "t={tb}: {bins_val} vs {ps_val}"
            );
        }
    }

    #[test]
    fn convolution_preserves_energy_inside_the_window() {
        let j = JitterModel::from_bins(300.0, 10.0, 30.0, 0.05, 2.0, 4.0);
        let (lo, w) = j.kernel(4.0);
        let mut x = vec![0.0f32; 4096];
        x[100] = 1000.0;
        let y = convolve_delay_f32(&x, lo, &w);
        let s: f64 = y.iter().map(|&v| v as f64).sum();
        assert!((s - 1000.0).abs() < 1e-2, "sum {s}");
    }

    /// The kernel and convolution as they were written inline here before they moved to
    /// `numerics` (issue #14): the rendered outputs depend on these bits.
    fn former_kernel(j: &JitterModel, bin_ps: f64) -> (i64, Vec<f64>) {
        const SUB: usize = 8;
        let lo = ((-6.0 * j.sigma_ps) / bin_ps).floor() as i64;
        let mut hi = ((6.0 * j.sigma_ps) / bin_ps).ceil() as i64;
        if j.gamma > 0.0 {
            let peak = j.eval(j.mu_ps);
            let cap = (10_000.0 / bin_ps).ceil() as i64;
            while hi < cap && j.eval(j.mu_ps + hi as f64 * bin_ps) > 1e-7 * peak {
                hi += 1;
            }
        }
        let mut w = Vec::with_capacity((hi - lo + 1) as usize);
        for k in lo..=hi {
            let mut acc = 0.0;
            for s in 0..SUB {
                let t = j.mu_ps + (k as f64 - 0.5 + (s as f64 + 0.5) / SUB as f64) * bin_ps;
                acc += j.eval(t);
            }
            w.push(acc);
        }
        let sum: f64 = w.iter().sum();
        if sum > 0.0 {
            w.iter_mut().for_each(|v| *v /= sum);
        }
        (lo, w)
    }

    fn former_convolve(x: &[f32], lo: i64, w: &[f64]) -> Vec<f32> {
        let n = x.len() as i64;
        let mut out = vec![0.0f64; x.len()];
        for (s, &xv) in x.iter().enumerate() {
            if xv == 0.0 {
                continue;
            }
            let xv = xv as f64;
            for (i, &wi) in w.iter().enumerate() {
                let t = s as i64 + lo + i as i64;
                if t >= 0 && t < n {
                    out[t as usize] += wi * xv;
                }
            }
        }
        out.into_iter().map(|v| v as f32).collect()
    }

    #[test]
    fn kernel_and_convolution_keep_their_former_bits() {
        let models = [
            JitterModel::gaussian(40.0),
            JitterModel::gaussian(0.7),
            JitterModel::from_bins(300.0, 10.0, 30.0, 0.05, 2.0, 4.0),
            JitterModel::from_authors_convention(300.54, 13.5, -29.8, -0.0492, 4.78, 4.0),
        ];
        let x: Vec<f32> = (0..1500)
            .map(|i| {
                if i % 5 == 0 {
                    0.0
                } else {
                    ((i as f32) * 0.013).cos().abs() * 7.0
                }
            })
            .collect();
        for j in &models {
            for bin_ps in [4.0, 16.0, 32.0] {
                let (lo, w) = j.kernel(bin_ps);
                let (lo0, w0) = former_kernel(j, bin_ps);
                assert_eq!(lo, lo0);
                assert!(w.iter().zip(&w0).all(|(a, b)| a.to_bits() == b.to_bits()));
                assert_eq!(w.len(), w0.len());
                let (a, b) = (convolve_delay_f32(&x, lo, &w), former_convolve(&x, lo, &w));
                assert!(a.iter().zip(&b).all(|(a, b)| a.to_bits() == b.to_bits()));
            }
        }
    }
}
