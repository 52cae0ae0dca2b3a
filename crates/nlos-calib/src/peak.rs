//! Sub-bin timing of a direct-return peak by Poisson maximum likelihood of a shift of
//! the jitter template (Eq. S18: λ_i = A·K_i(x) + b), not by argmax.

use crate::error::{invalid, CalibError};
use nlos_core::numerics::invert_spd;
use nlos_core::JitterModel;
use serde::{Deserialize, Serialize};

const SUB: usize = 8;

/// Detection thresholds and search range of [`fit_peak`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PeakOptions {
    /// A spot counts as hit only if its fitted signal has at least this many photons…
    pub min_signal: f64,
    /// …and the likelihood-ratio statistic against background only exceeds this
    /// (25 ≈ a 5σ detection).
    pub min_likelihood_ratio: f64,
}

impl Default for PeakOptions {
    fn default() -> Self {
        Self {
            min_signal: 10.0,
            min_likelihood_ratio: 25.0,
        }
    }
}

/// A timed direct-return peak.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PeakFit {
    /// Continuous bin coordinate of the response's Gaussian peak (bin i spans [i, i+1)).
    pub bin_coord: f64,
    /// Its standard error from the profile-likelihood curvature, in bins.
    pub std_err_bins: f64,
    /// Fitted signal photons and background per bin.
    pub signal: f64,
    pub background: f64,
    /// 2 ln(L_signal / L_background-only).
    pub likelihood_ratio: f64,
}

/// Template values K_i(x) for bins `first..first+len`: the response with its Gaussian
/// peak at bin coordinate x, integrated over each bin, unnormalised.
fn template(j: &JitterModel, bin_ps: f64, x: f64, first: i64, len: usize) -> Vec<f64> {
    (0..len)
        .map(|k| {
            let i = first + k as i64;
            (0..SUB)
                .map(|s| {
                    let u = i as f64 + (s as f64 + 0.5) / SUB as f64;
                    j.eval((u - x) * bin_ps + j.mu_ps)
                })
                .sum::<f64>()
                / SUB as f64
        })
        .collect()
}

struct Profile<'a> {
    y: &'a [f64],
    j: &'a JitterModel,
    bin_ps: f64,
    lo: i64,
    hi: i64,
    total_y: f64,
    norm: f64,
}

impl Profile<'_> {
    /// Profiled log-likelihood ℓ(x) = max_{A,b} Σ y ln λ − λ, with the (A, b) optimum.
    fn eval(&self, x: f64) -> (f64, f64, f64) {
        let n = self.y.len() as i64;
        let first = (x.floor() as i64 + self.lo - 1).max(0);
        let last = (x.floor() as i64 + self.hi + 1).min(n - 1);
        if last < first {
            return (f64::NEG_INFINITY, 0.0, 0.0);
        }
        let len = (last - first + 1) as usize;
        let k: Vec<f64> = template(self.j, self.bin_ps, x, first, len)
            .into_iter()
            .map(|v| v / self.norm)
            .collect();
        let ys = &self.y[first as usize..=last as usize];
        let y_out = self.total_y - ys.iter().sum::<f64>();
        let n_out = (n as usize - len) as f64;
        let n_all = n as f64;
        let sk: f64 = k.iter().sum();
        let ll = |a: f64, b: f64| -> f64 {
            let mut s = if y_out > 0.0 { y_out * b.ln() } else { 0.0 } - n_out * b;
            for (&y, &ki) in ys.iter().zip(&k) {
                let l = a * ki + b;
                s += if y > 0.0 { y * l.ln() } else { 0.0 } - l;
            }
            s
        };
        let mut a = (self.total_y * 0.5).max(1.0);
        let mut b = (self.total_y * 0.5 / n_all).max(1e-6);
        let mut cur = ll(a, b);
        for _ in 0..50 {
            let (mut ga, mut gb, mut haa, mut hab, mut hbb) = (-sk, -n_all, 0.0, 0.0, 0.0);
            gb += y_out / b;
            hbb += y_out / (b * b);
            for (&y, &ki) in ys.iter().zip(&k) {
                let l = a * ki + b;
                ga += y * ki / l;
                gb += y / l;
                let w = y / (l * l);
                haa += w * ki * ki;
                hab += w * ki;
                hbb += w;
            }
            let h = [haa + 1e-12, hab, hab, hbb + 1e-12];
            let Some(inv) = invert_spd(&h, 2) else { break };
            let da = inv[0] * ga + inv[1] * gb;
            let db = inv[2] * ga + inv[3] * gb;
            let mut t = 1.0;
            let mut moved = false;
            for _ in 0..40 {
                let na = (a + t * da).max(1e-9);
                let nb = (b + t * db).max(1e-12);
                let v = ll(na, nb);
                if v.is_finite() && v >= cur {
                    moved =
                        (na - a).abs() > 1e-9 * a.max(1.0) || (nb - b).abs() > 1e-9 * b.max(1e-6);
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
        (cur, a, b)
    }
}

/// Times the direct-return peak of `hist` (bins of `bin_ps`) with the response
/// `template` by maximum likelihood over a sub-bin shift x (Eq. S18 with j of
/// Eq. S19–S21). `Ok(None)` when no significant signal is present (a missed spot).
pub fn fit_peak(
    hist: &[f64],
    template_model: &JitterModel,
    bin_ps: f64,
    opts: &PeakOptions,
) -> Result<Option<PeakFit>, CalibError> {
    template_model.validate()?;
    if !(bin_ps.is_finite() && bin_ps > 0.0) {
        return Err(invalid(
            "fit_peak",
            format!("bin width must be positive, got {bin_ps}"),
        ));
    }
    if let Some(i) = hist.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
        return Err(invalid(
            "fit_peak",
            format!("bin {i} holds {}, not a count", hist[i]),
        ));
    }
    let total_y: f64 = hist.iter().sum();
    if hist.len() < 8 || total_y <= 0.0 {
        return Ok(None);
    }
    let (lo, w) = template_model.kernel(bin_ps);
    let hi = lo + w.len() as i64 - 1;
    // Matched filter for the coarse position: the delay-0 bin of the kernel.
    let n = hist.len() as i64;
    let mut best = (f64::NEG_INFINITY, 0i64);
    for s in 0..n {
        let mut c = 0.0;
        for (i, &wi) in w.iter().enumerate() {
            let t = s + lo + i as i64;
            if t >= 0 && t < n {
                c += wi * hist[t as usize];
            }
        }
        if c > best.0 {
            best = (c, s);
        }
    }
    let x0 = best.1 as f64 + 0.5;
    // Normalise the template by its full integral (in bins), independent of x.
    let norm: f64 = template(template_model, bin_ps, 0.5, lo - 2, (hi - lo + 5) as usize)
        .iter()
        .sum();
    if !(norm.is_finite() && norm > 0.0) {
        return Err(invalid(
            "fit_peak",
            "the jitter template integrates to zero",
        ));
    }
    let prof = Profile {
        y: hist,
        j: template_model,
        bin_ps,
        lo,
        hi,
        total_y,
        norm,
    };
    // Golden-section search on [x0 − 1.5, x0 + 1.5] bins.
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut a, mut b) = (x0 - 1.5, x0 + 1.5);
    let mut c = b - g * (b - a);
    let mut d = a + g * (b - a);
    let (mut fc, mut fd) = (prof.eval(c).0, prof.eval(d).0);
    for _ in 0..40 {
        if fc > fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = prof.eval(c).0;
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = prof.eval(d).0;
        }
    }
    let x = 0.5 * (a + b);
    let (ll, sig, bg) = prof.eval(x);
    // Background-only likelihood: b = ȳ.
    let bbar = total_y / n as f64;
    let ll0: f64 = total_y * bbar.ln() - total_y;
    let lr = 2.0 * (ll - ll0);
    if !(sig >= opts.min_signal && lr >= opts.min_likelihood_ratio) {
        return Ok(None);
    }
    let h = 0.05;
    let curv = -(prof.eval(x + h).0 - 2.0 * ll + prof.eval(x - h).0) / (h * h);
    let se = if curv > 0.0 {
        1.0 / curv.sqrt()
    } else {
        f64::INFINITY
    };
    Ok(Some(PeakFit {
        bin_coord: x,
        std_err_bins: se,
        signal: sig,
        background: bg,
        likelihood_ratio: lr,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_a_noiseless_peak_to_a_small_fraction_of_a_bin() {
        let j = JitterModel::from_bins(300.0, 17.0, 30.0, 0.05, 3.0, 4.0);
        for x_true in [200.0, 200.3, 200.77] {
            let norm: f64 = template(&j, 4.0, 0.5, -200, 1200).iter().sum();
            let h: Vec<f64> = template(&j, 4.0, x_true, 0, 1024)
                .iter()
                .map(|v| 1e4 * v / norm + 0.5)
                .collect();
            let p = fit_peak(&h, &j, 4.0, &PeakOptions::default())
                .expect("ok")
                .expect("hit");
            assert!(
                (p.bin_coord - x_true).abs() < 1e-3,
                "{} vs {x_true}",
                p.bin_coord
            );
            assert!((p.signal - 1e4).abs() < 1.0, "signal {}", p.signal);
        }
    }

    #[test]
    fn background_only_is_a_miss() {
        let j = JitterModel::from_bins(300.0, 17.0, 30.0, 0.05, 3.0, 4.0);
        let h = vec![1.0; 1024];
        assert!(fit_peak(&h, &j, 4.0, &PeakOptions::default())
            .expect("ok")
            .is_none());
        assert!(fit_peak(&[0.0; 512], &j, 4.0, &PeakOptions::default())
            .expect("ok")
            .is_none());
    }
}
