//! Poisson maximum-likelihood fits of the timing response (Eq. S18–S21) to measured
//! instrument-response histograms, with Fisher-information standard errors and
//! alternative tail models compared by deviance and BIC.
//!
//! The expected count in bin i of the fitting window is
//!
//! λ_i = A · K_i / Σ_window K + b,   K_i = ∫_bin i  j(t − t_shift) dt        (Eq. S18)
//!
//! where j is Eq. S19 in its own time frame (Gaussian peak at t = μ), `t_shift` places
//! that frame on the histogram axis, A is the signal count in the window and b the
//! background per bin. A and b enter linearly and are profiled out by Newton's method
//! for every shape the simplex proposes, so Nelder–Mead works on the 6 shape
//! parameters only.

use crate::error::{invalid, CalibError};
use crate::optim::nelder_mead_restarts;
use nlos_core::numerics::{invert_spd, ln_erfc, poisson_deviance_term};
use nlos_core::JitterModel;
use serde::{Deserialize, Serialize};

/// Sub-samples per bin for the bin integral of the response.
const SUB: usize = 4;

/// Which response shape a fit uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TailModel {
    /// Eq. S19–S21 as written (S20 with 2σ²).
    S19,
    /// Eq. S19 plus a second, exponential tail: γ₂ · (Gaussian ⊗ exp(−t/τ₂)).
    S19PlusExp,
    /// Exponentially modified Gaussian: Gaussian ⊗ exp(−t/τ).
    Emg,
    /// Gaussian ⊗ (exp(−t/τ₁) + w·exp(−t/τ₂)): a two-component tail.
    Emg2,
    /// [`TailModel::Emg2`] plus two delayed Gaussian echoes a_k·exp(−(d−Δ_k)²/(2s_k²)):
    /// late copies of the pulse (optical ghosts) rather than a jitter tail.
    Emg2Echoes,
}

impl TailModel {
    /// Names of the shape parameters, in the order of [`ModelFit::params`].
    pub fn param_names(self) -> &'static [&'static str] {
        match self {
            TailModel::S19 => &[
                "peak_ps",
                "mu_ps",
                "sigma_ps",
                "kappa0_ps",
                "kappa1",
                "gamma",
            ],
            TailModel::S19PlusExp => &[
                "peak_ps",
                "mu_ps",
                "sigma_ps",
                "kappa0_ps",
                "kappa1",
                "gamma",
                "gamma2",
                "tau2_ps",
            ],
            TailModel::Emg => &["peak_ps", "sigma_ps", "tau_ps"],
            TailModel::Emg2 => &["peak_ps", "sigma_ps", "tau1_ps", "tau2_ps", "w2"],
            TailModel::Emg2Echoes => &[
                "peak_ps",
                "sigma_ps",
                "tau1_ps",
                "tau2_ps",
                "w2",
                "echo1_delay_ps",
                "echo1_width_ps",
                "echo1_amp",
                "echo2_delay_ps",
                "echo2_width_ps",
                "echo2_amp",
            ],
        }
    }
    fn n_shape(self) -> usize {
        self.param_names().len()
    }
}

/// Options of [`fit_jitter`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JitterFitOptions {
    /// Bins `[start, end)` to fit. `None`: 1024 bins around the peak (the Onsite
    /// authors' window: peak at offset 512), clipped to the histogram.
    #[serde(default)]
    pub window: Option<(usize, usize)>,
    /// Counts at or above this level are censored (left out of the likelihood), e.g.
    /// 65535 for a 16-bit histogram that clipped.
    #[serde(default)]
    pub saturation: Option<f64>,
    /// Nelder–Mead restarts after the multi-start stage.
    pub restarts: usize,
    /// Likelihood evaluations per Nelder–Mead run.
    pub max_evals: usize,
    /// Also fit the alternative tails ([`TailModel::S19PlusExp`], [`TailModel::Emg`],
    /// [`TailModel::Emg2`]).
    pub alternatives: bool,
}

impl Default for JitterFitOptions {
    fn default() -> Self {
        Self {
            window: None,
            saturation: None,
            restarts: 4,
            max_evals: 6000,
            alternatives: true,
        }
    }
}

/// A fitted parameter with its standard error (Fisher information, Cramér–Rao).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    pub name: String,
    pub value: f64,
    pub std_err: f64,
}

/// Where the data and the model disagree in the tail of the response.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TailSummary {
    /// The tail region starts this far after the peak (2 FWHM), in bins.
    pub start_offset_bins: f64,
    /// Counts above the fitted background in the tail region: measured and modelled.
    pub observed_excess: f64,
    pub model_excess: f64,
    /// Deviance contributed by the tail region, and its number of bins.
    pub deviance: f64,
    pub bins: usize,
}

/// One fitted response model on one histogram window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelFit {
    pub kind: TailModel,
    /// Shape parameters (names from [`TailModel::param_names`]); `peak_ps` is the
    /// Gaussian centre on the histogram axis (bin i spans [i, i+1)·bin_ps).
    pub params: Vec<Estimate>,
    /// Signal counts in the window and background counts per bin.
    pub amplitude: Estimate,
    pub bias: Estimate,
    /// Full width at half maximum of the fitted response (background removed).
    pub fwhm_ps: f64,
    /// Poisson deviance 2Σ[y ln(y/λ) − (y − λ)] over the bins used.
    pub deviance: f64,
    /// Pearson χ² = Σ (y − λ)²/λ.
    pub pearson_chi2: f64,
    /// Bins used minus free parameters (shape + amplitude + bias).
    pub dof: usize,
    pub n_params: usize,
    /// deviance + n_params · ln(bins used): smaller is better.
    pub bic: f64,
    pub tail: TailSummary,
}

impl ModelFit {
    /// A parameter by name.
    pub fn param(&self, name: &str) -> Option<&Estimate> {
        self.params.iter().find(|p| p.name == name)
    }
    /// χ²/dof (Pearson).
    pub fn chi2_per_dof(&self) -> f64 {
        self.pearson_chi2 / self.dof.max(1) as f64
    }
}

/// The result of [`fit_jitter`]: Eq. S19–S21 with bias, shift and amplitude, and the
/// alternative tail models fitted to the same window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JitterFit {
    /// The fitted response in picoseconds (Eq. S19–S21, S20 with 2σ²).
    pub model: JitterModel,
    /// Background counts per bin (b of Eq. S18).
    pub bias: f64,
    /// The response's own t = 0 sits at `shift_ps` on the histogram axis, so its
    /// Gaussian peak is at `shift_ps + model.mu_ps`.
    pub shift_ps: f64,
    pub peak_ps: f64,
    pub amplitude: f64,
    pub fwhm_ps: f64,
    pub fwhm_bins: f64,
    pub deviance: f64,
    pub dof: usize,
    /// Standard errors of mu_ps, sigma_ps, kappa0_ps, kappa1, gamma, shift_ps, bias.
    pub std_err: JitterStdErr,
    /// The S19 fit in the common form.
    pub s19: ModelFit,
    /// Alternative tails, same window and bins.
    pub alternatives: Vec<ModelFit>,
    /// The window `[start, end)` fitted, in bins.
    pub window: (usize, usize),
    pub bins_used: usize,
    /// The best model by BIC among S19 and the alternatives.
    pub best_by_bic: TailModel,
}

/// Standard errors of the S19 parameters (same units as the parameters).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JitterStdErr {
    pub mu_ps: f64,
    pub sigma_ps: f64,
    pub kappa0_ps: f64,
    pub kappa1: f64,
    pub gamma: f64,
    pub shift_ps: f64,
    pub peak_ps: f64,
    pub amplitude: f64,
    pub bias: f64,
}

/// The response shape of a [`TailModel`] at `t` ps on the histogram axis, for the
/// transformed parameters `phi` (peak in ps, the rest as logarithms).
pub(crate) fn shape(kind: TailModel, phi: &[f64], t_ps: f64) -> f64 {
    match kind {
        TailModel::S19 | TailModel::S19PlusExp => {
            let j = s19_model(phi);
            // t in the response's own frame: the Gaussian peak μ sits at phi[0].
            let mut v = j.eval(t_ps - phi[0] + j.mu_ps);
            if kind == TailModel::S19PlusExp {
                v += phi[6].exp() * emg(t_ps - phi[0], j.sigma_ps, phi[7].exp());
            }
            v
        }
        TailModel::Emg => emg(t_ps - phi[0], phi[1].exp(), phi[2].exp()),
        TailModel::Emg2 => {
            let (s, d) = (phi[1].exp(), t_ps - phi[0]);
            emg(d, s, phi[2].exp()) + phi[4].exp() * emg(d, s, phi[3].exp())
        }
        TailModel::Emg2Echoes => {
            let (s, d) = (phi[1].exp(), t_ps - phi[0]);
            let mut v = emg(d, s, phi[2].exp()) + phi[4].exp() * emg(d, s, phi[3].exp());
            for e in [5usize, 8] {
                let (dl, w) = (d - phi[e], phi[e + 1].exp());
                v += phi[e + 2].exp() * (-(dl * dl) / (2.0 * w * w)).exp();
            }
            v
        }
    }
}

/// Parameters stored as they are (positions); all others are logarithms.
fn is_linear(kind: TailModel, j: usize) -> bool {
    j == 0 || (kind == TailModel::Emg2Echoes && (j == 5 || j == 8))
}

/// Plausibility box on the transformed parameters (ps), so the simplex cannot wander
/// into degenerate corners (μ → ∞ with κ → 0 reproduces a bare Gaussian, etc.).
fn in_bounds(kind: TailModel, phi: &[f64], bin_ps: f64, start_ps: f64, window_ps: f64) -> bool {
    let e = |j: usize| phi[j].exp();
    let within = |v: f64, lo: f64, hi: f64| v.is_finite() && v >= lo && v <= hi;
    let base = within(phi[0], start_ps - window_ps, start_ps + 2.0 * window_ps);
    base && match kind {
        TailModel::S19 | TailModel::S19PlusExp => {
            within(e(1), bin_ps, 4.0 * window_ps)
                && within(e(2), 0.1 * bin_ps, window_ps)
                && within(e(3), 1e-3 * bin_ps, 100.0 * window_ps)
                && within(e(4), 1e-4, 1e3)
                && within(e(5), 1e-8, 1e4)
                && (kind == TailModel::S19
                    || (within(e(6), 1e-8, 1e3) && within(e(7), 0.1 * bin_ps, window_ps)))
        }
        TailModel::Emg => {
            within(e(1), 0.1 * bin_ps, window_ps) && within(e(2), 0.01 * bin_ps, window_ps)
        }
        TailModel::Emg2 | TailModel::Emg2Echoes => {
            within(e(1), 0.1 * bin_ps, window_ps)
                && within(e(2), 0.01 * bin_ps, window_ps)
                && within(e(3), 0.01 * bin_ps, window_ps)
                && within(e(4), 1e-6, 1e3)
                && (kind == TailModel::Emg2
                    || [5usize, 8].iter().all(|&k| {
                        within(phi[k], 0.0, window_ps)
                            && within(e(k + 1), 0.3 * bin_ps, window_ps)
                            && within(e(k + 2), 1e-6, 10.0)
                    }))
        }
    }
}

fn s19_model(phi: &[f64]) -> JitterModel {
    JitterModel {
        mu_ps: phi[1].exp(),
        sigma_ps: phi[2].exp(),
        kappa0_ps: phi[3].exp(),
        kappa1: phi[4].exp(),
        gamma: phi[5].exp(),
    }
}

/// The Gaussian of Eq. S20 (peak 1, area √(2π)σ) convolved with a unit-area
/// exponential of mean τ, at delay d from the Gaussian centre; as τ → 0 it tends to
/// exp(−d²/(2σ²)) itself:
/// h(d) = √(π/2)·σ/τ · exp(σ²/(2τ²) − d/τ) · erfc((σ/τ − d/σ)/√2).
pub(crate) fn emg(d: f64, sigma: f64, tau: f64) -> f64 {
    let a = sigma / tau;
    let z = (a - d / sigma) / std::f64::consts::SQRT_2;
    let ln = 0.5 * a * a - d / tau + ln_erfc(z);
    (std::f64::consts::PI / 2.0).sqrt() * a * ln.exp()
}

/// The data a fit works on.
struct Window<'a> {
    y: &'a [f64],
    use_bin: Vec<bool>,
    start: usize,
    bin_ps: f64,
    n_used: usize,
}

impl Window<'_> {
    /// Bin-integrated shape over the window, normalised to sum 1.
    fn kernel(&self, kind: TailModel, phi: &[f64]) -> Option<Vec<f64>> {
        let mut k = Vec::with_capacity(self.y.len());
        for i in 0..self.y.len() {
            let left = (self.start + i) as f64 * self.bin_ps;
            let mut acc = 0.0;
            for s in 0..SUB {
                acc += shape(
                    kind,
                    phi,
                    left + (s as f64 + 0.5) / SUB as f64 * self.bin_ps,
                );
            }
            k.push(acc);
        }
        let sum: f64 = k.iter().sum();
        if !(sum.is_finite() && sum > 0.0) {
            return None;
        }
        k.iter_mut().for_each(|v| *v /= sum);
        Some(k)
    }

    /// Poisson ML of (A, b) for a fixed normalised shape k: Newton on the concave
    /// log-likelihood with step halving to stay in A, b > 0.
    fn profile(&self, k: &[f64], start: (f64, f64)) -> (f64, f64) {
        let (mut a, mut b) = start;
        let ll = |a: f64, b: f64| -> f64 {
            let mut s = 0.0;
            for (i, (&y, &ki)) in self.y.iter().zip(k).enumerate() {
                if self.use_bin[i] {
                    let l = a * ki + b;
                    s += if y > 0.0 { y * l.ln() } else { 0.0 } - l;
                }
            }
            s
        };
        let mut cur = ll(a, b);
        for _ in 0..60 {
            let (mut ga, mut gb, mut haa, mut hab, mut hbb) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for (i, (&y, &ki)) in self.y.iter().zip(k).enumerate() {
                if !self.use_bin[i] {
                    continue;
                }
                let l = a * ki + b;
                let r = y / l - 1.0;
                let w = y / (l * l);
                ga += r * ki;
                gb += r;
                haa += w * ki * ki;
                hab += w * ki;
                hbb += w;
            }
            // Regularise a flat direction (e.g. no background bins) slightly.
            let (haa, hbb) = (haa + 1e-12 * (1.0 + haa), hbb + 1e-12 * (1.0 + hbb));
            let det = haa * hbb - hab * hab;
            if !(det.is_finite() && det > 0.0) {
                break;
            }
            let da = (hbb * ga - hab * gb) / det;
            let db = (haa * gb - hab * ga) / det;
            let mut t = 1.0;
            let mut moved = false;
            for _ in 0..40 {
                let na = (a + t * da).max(1e-9);
                let nb = (b + t * db).max(1e-9);
                let v = ll(na, nb);
                if v.is_finite() && v >= cur {
                    moved = (na - a).abs() > 1e-10 * a || (nb - b).abs() > 1e-10 * b;
                    a = na;
                    b = nb;
                    cur = v;
                    break;
                }
                t *= 0.5;
            }
            if !moved {
                break;
            }
        }
        (a, b)
    }

    /// Deviance, Pearson χ², per-bin expectations. λ = A·k + b ≥ b ≥ 1e-9 (the
    /// profile's clamp), above the deviance's floor, which therefore never acts here.
    fn stats(&self, k: &[f64], a: f64, b: f64) -> (f64, f64) {
        let (mut dev, mut chi) = (0.0, 0.0);
        for (i, (&y, &ki)) in self.y.iter().zip(k).enumerate() {
            if !self.use_bin[i] {
                continue;
            }
            let l = a * ki + b;
            dev += poisson_deviance_term(y, l);
            chi += (y - l) * (y - l) / l;
        }
        (dev, chi)
    }
}

/// Fits Eq. S19–S21 (+ bias b, a time shift and an amplitude, Eq. S18) to a measured
/// timing-response histogram by Poisson maximum likelihood.
///
/// `hist[i]` counts photons in bin i, spanning `[i, i+1)·bin_ps` on the histogram axis.
/// Returns the [`JitterModel`] in ps (S20 with 2σ² as written), the bias, the shift
/// placing the model's t = 0 on the histogram axis, FWHM, deviance, dof, Fisher
/// standard errors and, when `opts.alternatives`, the alternative tails.
pub fn fit_jitter(
    hist: &[f64],
    bin_ps: f64,
    opts: &JitterFitOptions,
) -> Result<JitterFit, CalibError> {
    if !(bin_ps.is_finite() && bin_ps > 0.0) {
        return Err(invalid(
            "fit_jitter",
            format!("bin width must be positive, got {bin_ps} ps"),
        ));
    }
    if hist.len() < 16 {
        return Err(invalid(
            "fit_jitter",
            format!("a histogram of {} bins is too short", hist.len()),
        ));
    }
    if let Some(i) = hist.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
        return Err(invalid(
            "fit_jitter",
            format!("bin {i} holds {}, not a count", hist[i]),
        ));
    }
    let peak_bin = smoothed_argmax(hist, opts.saturation);
    let (start, end) = match opts.window {
        Some((s, e)) if s < e && e <= hist.len() && e - s >= 16 => (s, e),
        Some((s, e)) => {
            return Err(invalid(
                "fit_jitter",
                format!(
                    "window [{s}, {e}) does not fit a histogram of {} bins",
                    hist.len()
                ),
            ))
        }
        None => {
            let s = peak_bin.saturating_sub(512);
            (s, (s + 1024).min(hist.len()))
        }
    };
    let y = &hist[start..end];
    let use_bin: Vec<bool> = y
        .iter()
        .map(|&v| opts.saturation.is_none_or(|s| v < s))
        .collect();
    let n_used = use_bin.iter().filter(|&&u| u).count();
    let total: f64 = y
        .iter()
        .zip(&use_bin)
        .filter(|(_, &u)| u)
        .map(|(v, _)| v)
        .sum();
    if total <= 0.0 {
        return Err(CalibError::FitFailed {
            what: "fit_jitter",
            detail: format!("no counts in window [{start}, {end})"),
        });
    }
    let win = Window {
        y,
        use_bin,
        start,
        bin_ps,
        n_used,
    };

    let guess = Guess::from_data(y, start, bin_ps, peak_bin.clamp(start, end - 1));
    let s19 = fit_model(&win, TailModel::S19, &guess, opts, None)?;
    let mut alternatives = Vec::new();
    if opts.alternatives {
        for kind in [TailModel::S19PlusExp, TailModel::Emg, TailModel::Emg2] {
            // An alternative that fails is left out rather than failing the whole fit.
            if let Ok(f) = fit_model(&win, kind, &guess, opts, Some(&s19)) {
                alternatives.push(f);
            }
        }
        if let Some(e2) = alternatives
            .iter()
            .find(|a| a.kind == TailModel::Emg2)
            .cloned()
        {
            if let Ok(f) = fit_model(&win, TailModel::Emg2Echoes, &guess, opts, Some(&e2)) {
                alternatives.push(f);
            }
        }
    }
    let mut best = (s19.bic, TailModel::S19);
    for a in &alternatives {
        if a.bic < best.0 {
            best = (a.bic, a.kind);
        }
    }
    let p = |n: &str| {
        s19.param(n)
            .map(|e| (e.value, e.std_err))
            .unwrap_or((f64::NAN, f64::NAN))
    };
    let model = JitterModel {
        mu_ps: p("mu_ps").0,
        sigma_ps: p("sigma_ps").0,
        kappa0_ps: p("kappa0_ps").0,
        kappa1: p("kappa1").0,
        gamma: p("gamma").0,
    };
    let shift = s19
        .param("shift_ps")
        .map(|e| (e.value, e.std_err))
        .unwrap_or((p("peak_ps").0 - model.mu_ps, f64::NAN));
    Ok(JitterFit {
        model,
        bias: s19.bias.value,
        shift_ps: shift.0,
        peak_ps: p("peak_ps").0,
        amplitude: s19.amplitude.value,
        fwhm_ps: s19.fwhm_ps,
        fwhm_bins: s19.fwhm_ps / bin_ps,
        deviance: s19.deviance,
        dof: s19.dof,
        std_err: JitterStdErr {
            mu_ps: p("mu_ps").1,
            sigma_ps: p("sigma_ps").1,
            kappa0_ps: p("kappa0_ps").1,
            kappa1: p("kappa1").1,
            gamma: p("gamma").1,
            shift_ps: shift.1,
            peak_ps: p("peak_ps").1,
            amplitude: s19.amplitude.std_err,
            bias: s19.bias.std_err,
        },
        s19,
        alternatives,
        window: (start, end),
        bins_used: n_used,
        best_by_bic: best.1,
    })
}

/// Peak of a 5-bin running mean, ignoring saturated bins' neighbourhood effects.
fn smoothed_argmax(h: &[f64], sat: Option<f64>) -> usize {
    let mut best = (f64::NEG_INFINITY, 0usize);
    for i in 0..h.len() {
        let lo = i.saturating_sub(2);
        let hi = (i + 3).min(h.len());
        let m: f64 = h[lo..hi]
            .iter()
            .map(|&v| sat.map_or(v, |s| v.min(s)))
            .sum::<f64>()
            / (hi - lo) as f64;
        if m > best.0 {
            best = (m, i);
        }
    }
    best.1
}

/// Starting values read off the data: peak position, a Gaussian width from the FWHM,
/// a tail length from where the counts fall to a few per cent of the peak.
struct Guess {
    peak_ps: f64,
    sigma_ps: f64,
    tail_ps: f64,
    bias: f64,
}

impl Guess {
    fn from_data(y: &[f64], start: usize, bin_ps: f64, peak_bin: usize) -> Self {
        let mut sorted: Vec<f64> = y.to_vec();
        sorted.sort_by(|a, b| a.total_cmp(b));
        let bias = sorted[sorted.len() / 10].max(0.1);
        let p = peak_bin - start;
        let lo = p.saturating_sub(2);
        let hi = (p + 3).min(y.len());
        let pk = y[lo..hi].iter().sum::<f64>() / (hi - lo) as f64 - bias;
        let above = |frac: f64, dir: i64| -> f64 {
            let mut i = p as i64;
            while i > 0 && (i as usize) < y.len() - 1 && y[i as usize] - bias > frac * pk {
                i += dir;
            }
            (i - p as i64).abs() as f64
        };
        let half = (above(0.5, -1) + above(0.5, 1)).max(1.0);
        let sigma_ps = (half / 2.355 * bin_ps).max(0.3 * bin_ps);
        let tail_ps = (above(0.03, 1) * bin_ps).max(4.0 * sigma_ps);
        Self {
            peak_ps: (peak_bin as f64 + 0.5) * bin_ps,
            sigma_ps,
            tail_ps,
            bias,
        }
    }

    /// Starting points (transformed parameters) for a model.
    fn starts(&self, kind: TailModel) -> Vec<Vec<f64>> {
        let (pk, s, tl) = (self.peak_ps, self.sigma_ps, self.tail_ps);
        let ln = f64::ln;
        match kind {
            TailModel::S19 => {
                let mut v = Vec::new();
                // The Onsite authors' optimum, relative to σ: μ ≈ 16σ, κ0 ≈ 1.6σ, κ1 ≈ 0.05.
                let mu = 16.0 * s;
                v.push(vec![
                    pk,
                    ln(mu),
                    ln(s),
                    ln(1.6 * s),
                    ln(0.05),
                    ln(0.27 * mu.sqrt()),
                ]);
                for m in [5.0, 15.0, 40.0] {
                    let mu = m * s;
                    // Tail ≈ (1 + d/(κ1 μ)) exp(−d²/(κ0 μ)) near d = t − μ ≪ μ.
                    let k0 = 2.0 * tl * tl / mu / 4.0;
                    let k1 = 0.3 * tl / mu;
                    v.push(vec![
                        pk,
                        ln(mu),
                        ln(0.8 * s),
                        ln(k0),
                        ln(k1),
                        ln(0.05 * mu.sqrt()),
                    ]);
                }
                v
            }
            TailModel::S19PlusExp | TailModel::Emg2Echoes => Vec::new(), // seeded from a base fit
            TailModel::Emg => vec![
                vec![pk - 0.5 * s, ln(0.8 * s), ln(0.3 * tl)],
                vec![pk - 0.2 * s, ln(s), ln(0.1 * tl)],
            ],
            TailModel::Emg2 => vec![
                vec![
                    pk - 0.5 * s,
                    ln(0.8 * s),
                    ln(0.05 * tl),
                    ln(0.5 * tl),
                    ln(0.2),
                ],
                vec![pk - 0.3 * s, ln(0.8 * s), ln(0.15 * tl), ln(tl), ln(0.05)],
            ],
        }
    }
}

fn fit_model(
    win: &Window<'_>,
    kind: TailModel,
    guess: &Guess,
    opts: &JitterFitOptions,
    base: Option<&ModelFit>,
) -> Result<ModelFit, CalibError> {
    let total: f64 = win
        .y
        .iter()
        .zip(&win.use_bin)
        .filter(|(_, &u)| u)
        .map(|(v, _)| v)
        .sum();
    let ab0 = (
        (total - guess.bias * win.n_used as f64).max(0.1 * total),
        guess.bias,
    );
    let warm = std::cell::Cell::new(ab0);
    let mut objective = |phi: &[f64]| -> f64 {
        if !in_bounds(
            kind,
            phi,
            win.bin_ps,
            win.start as f64 * win.bin_ps,
            win.y.len() as f64 * win.bin_ps,
        ) {
            return f64::INFINITY;
        }
        let Some(k) = win.kernel(kind, phi) else {
            return f64::INFINITY;
        };
        let (a, b) = win.profile(&k, warm.get());
        warm.set((a, b));
        win.stats(&k, a, b).0
    };
    let mut starts = guess.starts(kind);
    if let (TailModel::S19PlusExp, Some(base)) = (kind, base) {
        // Seed from the S19 optimum with a small second tail.
        let mut phi: Vec<f64> = base.params.iter().take(6).map(|e| e.value).collect();
        for v in phi.iter_mut().skip(1) {
            *v = v.ln();
        }
        for tau in [0.5, 2.0] {
            let mut p = phi.clone();
            p.push((0.01f64).ln());
            p.push((tau * guess.tail_ps).ln());
            starts.push(p);
        }
    }
    if let (TailModel::Emg2Echoes, Some(base)) = (kind, base) {
        let mut phi: Vec<f64> = base.params.iter().take(5).map(|e| e.value).collect();
        for v in phi.iter_mut().skip(1) {
            *v = v.ln();
        }
        // Echo seeds: the two largest smoothed positive residuals of the base fit more
        // than 2 FWHM after the peak (and from each other).
        let lam = base_expectation(win, base);
        let w = (base.fwhm_ps / win.bin_ps).max(2.0) as usize;
        let pk = ((phi[0] / win.bin_ps) as usize).saturating_sub(win.start);
        let n = win.y.len();
        let sm: Vec<f64> = (0..n)
            .map(|i| {
                let (lo, hi) = (i.saturating_sub(w / 2), (i + w / 2 + 1).min(n));
                (lo..hi).map(|k| win.y[k] - lam[k]).sum::<f64>() / (hi - lo) as f64
            })
            .collect();
        let pick = |excl: Option<usize>| -> Option<usize> {
            (pk + 2 * w..n)
                .filter(|&i| excl.is_none_or(|e| i.abs_diff(e) > 2 * w))
                .max_by(|&a, &b| sm[a].total_cmp(&sm[b]))
        };
        if let Some(e1) = pick(None) {
            let e2 = pick(Some(e1)).unwrap_or((e1 + 2 * w).min(n - 1));
            let peak_val = base.amplitude.value
                / (2.0 * std::f64::consts::PI).sqrt()
                / (base.params[1].value / win.bin_ps);
            for &e in &[e1, e2] {
                let amp = (sm[e].max(1e-3) / peak_val.max(1e-9)).clamp(1e-5, 1.0);
                phi.push((e as f64 - pk as f64) * win.bin_ps);
                phi.push((0.5 * base.fwhm_ps).ln());
                phi.push(amp.ln());
            }
            starts.push(phi);
        }
    }
    let n = kind.n_shape();
    let mut step = vec![0.3; n];
    for (j, st) in step.iter_mut().enumerate() {
        if is_linear(kind, j) {
            *st = guess.sigma_ps * 0.5;
        }
    }
    let mut best: Option<crate::optim::Minimum> = None;
    for s in &starts {
        warm.set(ab0);
        let m = nelder_mead_restarts(
            &mut objective,
            s,
            &step,
            1e-9,
            (opts.max_evals / 3).max(200),
            0,
        );
        if best.as_ref().is_none_or(|b| m.f < b.f) {
            best = Some(m);
        }
    }
    let Some(mut best) = best else {
        return Err(CalibError::FitFailed {
            what: "fit_jitter",
            detail: format!("no start for {kind:?}"),
        });
    };
    warm.set(ab0);
    let polished = nelder_mead_restarts(
        &mut objective,
        &best.x,
        &step,
        1e-12,
        opts.max_evals,
        opts.restarts,
    );
    if polished.f <= best.f {
        best = polished;
    }
    if !best.f.is_finite() {
        return Err(CalibError::FitFailed {
            what: "fit_jitter",
            detail: format!(
                "{kind:?}: no finite likelihood in window starting at bin {}",
                win.start
            ),
        });
    }
    let phi = best.x;
    let k = win
        .kernel(kind, &phi)
        .ok_or_else(|| CalibError::FitFailed {
            what: "fit_jitter",
            detail: format!("{kind:?}: degenerate optimum"),
        })?;
    let (a, b) = win.profile(&k, ab0);
    let (dev, chi) = win.stats(&k, a, b);

    // Fisher information I = Σ ∇λ ∇λᵀ / λ in the transformed parameters (φ, ln A, ln b).
    let m = n + 2;
    let mut full = phi.clone();
    full.push(a.ln());
    full.push(b.ln());
    let lambda_of = |p: &[f64]| -> Option<Vec<f64>> {
        let k = win.kernel(kind, &p[..n])?;
        let (a, b) = (p[n].exp(), p[n + 1].exp());
        Some(k.iter().map(|ki| a * ki + b).collect())
    };
    let steps: Vec<f64> = (0..m)
        .map(|j| {
            if j < n && is_linear(kind, j) {
                1e-3 * win.bin_ps
            } else {
                1e-4
            }
        })
        .collect();
    let mut grads: Vec<Vec<f64>> = Vec::with_capacity(m);
    for j in 0..m {
        let mut up = full.clone();
        let mut dn = full.clone();
        up[j] += steps[j];
        dn[j] -= steps[j];
        let (Some(lu), Some(ld)) = (lambda_of(&up), lambda_of(&dn)) else {
            return Err(CalibError::FitFailed {
                what: "fit_jitter",
                detail: "Fisher information not finite".into(),
            });
        };
        grads.push(
            lu.iter()
                .zip(&ld)
                .map(|(u, d)| (u - d) / (2.0 * steps[j]))
                .collect(),
        );
    }
    let lam = lambda_of(&full).unwrap_or_default();
    let mut fisher = vec![0.0; m * m];
    for i in 0..lam.len() {
        if !win.use_bin[i] {
            continue;
        }
        for r in 0..m {
            let gr = grads[r][i] / lam[i];
            for c in 0..m {
                fisher[r * m + c] += gr * grads[c][i];
            }
        }
    }
    let cov = invert_spd(&fisher, m).unwrap_or_else(|| vec![f64::NAN; m * m]);
    // Natural parameter j = exp(φ_j) for j ≥ 1 (peak is linear): σ_nat = nat · σ_φ.
    let se = |j: usize| cov[j * m + j].max(0.0).sqrt();
    let names = kind.param_names();
    let mut params: Vec<Estimate> = (0..n)
        .map(|j| {
            let (v, s) = if is_linear(kind, j) {
                (phi[j], se(j))
            } else {
                (phi[j].exp(), phi[j].exp() * se(j))
            };
            Estimate {
                name: names[j].to_string(),
                value: v,
                std_err: s,
            }
        })
        .collect();
    if matches!(kind, TailModel::S19 | TailModel::S19PlusExp) {
        // shift = peak − μ = φ0 − exp(φ1): var = c00 − 2μ c01 + μ² c11.
        let mu = phi[1].exp();
        let var = cov[0] - 2.0 * mu * cov[1] + mu * mu * cov[m + 1];
        params.push(Estimate {
            name: "shift_ps".into(),
            value: phi[0] - mu,
            std_err: var.max(0.0).sqrt(),
        });
    }
    let fwhm_ps = fwhm(kind, &phi, win.bin_ps, win.start, win.y.len());
    let tail = tail_summary(win, &k, a, b, phi[0], fwhm_ps);
    let n_params = n + 2;
    Ok(ModelFit {
        kind,
        params,
        amplitude: Estimate {
            name: "amplitude".into(),
            value: a,
            std_err: a * se(n),
        },
        bias: Estimate {
            name: "bias".into(),
            value: b,
            std_err: b * se(n + 1),
        },
        fwhm_ps,
        deviance: dev,
        pearson_chi2: chi,
        dof: win.n_used.saturating_sub(n_params),
        n_params,
        bic: dev + n_params as f64 * (win.n_used as f64).ln(),
        tail,
    })
}

/// FWHM of the continuous fitted shape, found on a 1/20-bin grid and refined by
/// bisection on both half-maximum crossings.
fn fwhm(kind: TailModel, phi: &[f64], bin_ps: f64, start: usize, len: usize) -> f64 {
    let t0 = start as f64 * bin_ps;
    let t1 = (start + len) as f64 * bin_ps;
    let n = len * 20;
    let dt = (t1 - t0) / n as f64;
    let (mut tm, mut vm) = (t0, f64::NEG_INFINITY);
    for i in 0..=n {
        let t = t0 + i as f64 * dt;
        let v = shape(kind, phi, t);
        if v > vm {
            vm = v;
            tm = t;
        }
    }
    let half = 0.5 * vm;
    let crossing = |dir: f64| -> f64 {
        let mut a = tm;
        let mut b = tm;
        while shape(kind, phi, b) > half && (b - tm).abs() < (t1 - t0) {
            a = b;
            b += dir * dt;
        }
        for _ in 0..50 {
            let m = 0.5 * (a + b);
            if shape(kind, phi, m) > half {
                a = m;
            } else {
                b = m;
            }
        }
        0.5 * (a + b)
    };
    crossing(1.0) - crossing(-1.0)
}

fn tail_summary(
    win: &Window<'_>,
    k: &[f64],
    a: f64,
    b: f64,
    peak_ps: f64,
    fwhm_ps: f64,
) -> TailSummary {
    let start_t = peak_ps + 2.0 * fwhm_ps;
    let mut s = TailSummary {
        start_offset_bins: 2.0 * fwhm_ps / win.bin_ps,
        observed_excess: 0.0,
        model_excess: 0.0,
        deviance: 0.0,
        bins: 0,
    };
    for (i, (&y, &ki)) in win.y.iter().zip(k).enumerate() {
        let t = (win.start + i) as f64 * win.bin_ps;
        if t < start_t || !win.use_bin[i] {
            continue;
        }
        let l = a * ki + b;
        s.observed_excess += y - b;
        s.model_excess += l - b;
        s.deviance += poisson_deviance_term(y, l);
        s.bins += 1;
    }
    s
}

/// The transformed parameter vector of a fitted model.
fn transformed(fit: &ModelFit) -> Vec<f64> {
    fit.params
        .iter()
        .take(fit.kind.n_shape())
        .enumerate()
        .map(|(j, e)| {
            if is_linear(fit.kind, j) {
                e.value
            } else {
                e.value.ln()
            }
        })
        .collect()
}

/// λ of a fitted model over a window.
fn base_expectation(win: &Window<'_>, fit: &ModelFit) -> Vec<f64> {
    match win.kernel(fit.kind, &transformed(fit)) {
        Some(k) => k
            .iter()
            .map(|v| fit.amplitude.value * v + fit.bias.value)
            .collect(),
        None => vec![fit.bias.value; win.y.len()],
    }
}

/// Expected counts of a fitted model on bins `[start, end)` of the histogram axis
/// (for residual plots and comparisons).
pub fn model_expectation(
    fit: &ModelFit,
    bin_ps: f64,
    start: usize,
    end: usize,
    window: (usize, usize),
) -> Vec<f64> {
    let phi = transformed(fit);
    let dummy = vec![0.0; window.1 - window.0];
    let win = Window {
        y: &dummy,
        use_bin: vec![true; dummy.len()],
        start: window.0,
        bin_ps,
        n_used: dummy.len(),
    };
    let Some(k) = win.kernel(fit.kind, &phi) else {
        return vec![f64::NAN; end.saturating_sub(start)];
    };
    (start..end)
        .map(|i| {
            if i >= window.0 && i < window.1 {
                fit.amplitude.value * k[i - window.0] + fit.bias.value
            } else {
                f64::NAN
            }
        })
        .collect()
}

/// The Onsite authors' fitted numbers, in their code's conventions (bins; Gaussian
/// exp(−(t−μ)²/(2σ)²); abs() on κ0, κ1, b; t = bin − t_0; density normalised to sum
/// 1 over the window before b is added).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AuthorsJitterFit {
    pub mu: f64,
    pub sigma: f64,
    pub kappa0: f64,
    pub kappa1: f64,
    pub gamma: f64,
    pub t0: f64,
    pub b: f64,
}

impl AuthorsJitterFit {
    /// Their normalised curve on `n` window bins, with bin i (0-based) at
    /// t = i + `index_base` − t_0 (`index_base` = 1 for MATLAB's 1-based indices).
    /// The tail factor is clamped at zero where it turns negative, as in
    /// [`JitterModel::eval`].
    pub fn curve(&self, n: usize, index_base: f64) -> Vec<f64> {
        let (k0, k1, b) = (self.kappa0.abs(), self.kappa1.abs(), self.b.abs());
        let mut v: Vec<f64> = (0..n)
            .map(|i| {
                let t = i as f64 + index_base - self.t0;
                let d = t - self.mu;
                let g = (-(d * d) / (4.0 * self.sigma * self.sigma)).exp();
                let e = if t > 0.0 {
                    (t.powf(-0.5) * (-(d * d) / (k0 * t)).exp() * (1.0 + d / (k1 * t))).max(0.0)
                } else {
                    0.0
                };
                g + self.gamma.abs() * e
            })
            .collect();
        let s: f64 = v.iter().sum();
        if s > 0.0 {
            v.iter_mut().for_each(|x| *x = *x / s + b);
        }
        v
    }

    /// The same response in this crate's conventions: S20 with 2σ² (σ·√2), ps, and
    /// the shift placing the model's t = 0 on the window's axis (bin i spans
    /// [i, i+1)·bin_ps, so its centre i + ½ corresponds to t = i + index_base − t_0).
    pub fn to_jitter_model(&self, bin_ps: f64, index_base: f64) -> (JitterModel, f64) {
        let j = JitterModel::from_authors_convention(
            self.mu,
            self.sigma,
            self.kappa0,
            self.kappa1,
            self.gamma,
            bin_ps,
        );
        let shift_ps = (self.t0 - index_base + 0.5) * bin_ps;
        (j, shift_ps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Poisson};

    fn synth(
        j: &JitterModel,
        shift_ps: f64,
        a: f64,
        b: f64,
        n: usize,
        bin_ps: f64,
        seed: u64,
    ) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut k: Vec<f64> = (0..n)
            .map(|i| {
                (0..16)
                    .map(|s| j.eval((i as f64 + (s as f64 + 0.5) / 16.0) * bin_ps - shift_ps))
                    .sum::<f64>()
            })
            .collect();
        let sum: f64 = k.iter().sum();
        k.iter_mut().for_each(|v| *v = *v / sum * a + b);
        k.iter()
            .map(|&l| Poisson::new(l).map(|p| p.sample(&mut rng)).unwrap_or(0.0))
            .collect()
    }

    /// Eq. S18–S21: a histogram drawn from a known response gives it back within a few
    /// standard errors, and the errors are of the right size.
    #[test]
    fn recovers_a_known_s19_response() {
        let truth = JitterModel::from_bins(300.0, 19.0, 30.0, 0.05, 4.8, 4.0);
        let y = synth(&truth, 800.0, 1e5, 2.0, 1024, 4.0, 7);
        let opts = JitterFitOptions {
            alternatives: false,
            ..Default::default()
        };
        let f = fit_jitter(&y, 4.0, &opts).expect("fit");
        let peak_true = 800.0 + truth.mu_ps;
        assert!(
            (f.peak_ps - peak_true).abs() < 4.0 * f.std_err.peak_ps + 0.5,
            "peak {} vs {peak_true} ± {}",
            f.peak_ps,
            f.std_err.peak_ps
        );
        assert!(
            (f.model.sigma_ps - truth.sigma_ps).abs() < 4.0 * f.std_err.sigma_ps + 0.5,
            "sigma {:?} ± {:?}",
            f.model,
            f.std_err
        );
        assert!(
            (f.bias - 2.0).abs() < 4.0 * f.std_err.bias,
            "bias {} ± {}",
            f.bias,
            f.std_err.bias
        );
        let chi = f.deviance / f.dof as f64;
        assert!(chi < 1.3, "deviance/dof {chi}");
    }

    #[test]
    fn emg_has_unit_peak_scale_and_the_right_mean() {
        // ∫ h dd = √(2π)σ (same as the Gaussian of Eq. S20) and mean delay τ.
        let (s, tau) = (10.0, 25.0);
        let (mut m0, mut m1) = (0.0, 0.0);
        for i in -2000..20000 {
            let d = i as f64 * 0.05;
            let h = emg(d, s, tau);
            m0 += h * 0.05;
            m1 += h * d * 0.05;
        }
        assert!(
            (m0 - (2.0 * std::f64::consts::PI).sqrt() * s).abs() < 1e-3 * m0,
            "{m0}"
        );
        assert!((m1 / m0 - tau).abs() < 1e-3 * tau, "{}", m1 / m0);
    }

    #[test]
    fn rejects_bad_input_without_panicking() {
        let o = JitterFitOptions::default();
        assert!(fit_jitter(&[1.0; 8], 4.0, &o).is_err());
        assert!(fit_jitter(&[0.0; 100], 4.0, &o).is_err());
        assert!(fit_jitter(&[1.0; 100], -1.0, &o).is_err());
        let mut h = vec![1.0; 100];
        h[3] = f64::NAN;
        assert!(fit_jitter(&h, 4.0, &o).is_err());
        assert!(fit_jitter(
            &[1.0; 100],
            4.0,
            &JitterFitOptions {
                window: Some((50, 40)),
                ..o
            }
        )
        .is_err());
    }
}
