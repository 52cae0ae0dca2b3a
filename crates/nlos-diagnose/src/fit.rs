//! Poisson maximum likelihood of a set of effects: Levenberg–Marquardt on the Fisher
//! scoring matrix, in the unconstrained variables of each parameter's [`Transform`];
//! standard errors from the inverse Fisher information at the optimum.

use crate::effects::{n_params, predict, Effect, Transform};
use crate::{DiagnoseError, Problem};
use nlos_core::numerics::{invert_spd, par_sum, poisson_deviance};
use serde::Serialize;

/// A fitted model.
#[derive(Debug, Clone, Serialize)]
pub struct Fit {
    /// Scale first, then the effects in the order fitted.
    pub effects: Vec<Effect>,
    /// Natural parameter values, concatenated in the order of `effects`.
    pub theta: Vec<f64>,
    /// Fisher standard errors (NaN where the information matrix is singular).
    pub std_err: Vec<f64>,
    /// 2 Σ [y ln(y/μ) − (y − μ)].
    pub deviance: f64,
    /// Pearson Σ (y − μ)² / μ over the bins where the model expects at least one count
    /// (where χ² means something; bins of μ ≪ 1 carry it in rare huge terms).
    pub pearson: f64,
    /// Bins in `pearson`.
    pub n_chi2: usize,
    pub n_data: usize,
    /// −2 ln L + k ln N up to a constant: deviance + k ln N.
    pub bic: f64,
    pub iterations: usize,
    /// The fitted expectation.
    #[serde(skip)]
    pub mu: Vec<f64>,
}

impl Fit {
    pub fn n_params(&self) -> usize {
        self.theta.len()
    }
    /// Degrees of freedom of the Pearson χ²: its bins minus the parameters.
    pub fn dof(&self) -> f64 {
        (self.n_chi2 as f64 - self.n_params() as f64).max(1.0)
    }
    /// Pearson χ² per degree of freedom (≈ 1 for a model that explains the data).
    pub fn chi2_per_dof(&self) -> f64 {
        self.pearson / self.dof()
    }
    /// Deviance over all bins per (bins − parameters); below 1 when many bins hold
    /// μ ≪ 1 (see [`crate::Location`] for the deviance against its exact expectation).
    pub fn deviance_per_dof(&self) -> f64 {
        self.deviance / (self.n_data as f64 - self.n_params() as f64).max(1.0)
    }
    /// Parameters of `effect` (natural units) with their standard errors.
    pub fn params_of(&self, effect: Effect) -> Option<(&[f64], &[f64])> {
        let mut i = 0;
        for &e in &self.effects {
            let k = e.params().len();
            if e == effect {
                return Some((&self.theta[i..i + k], &self.std_err[i..i + k]));
            }
            i += k;
        }
        None
    }
}

/// Smallest expectation at which a bin's Fisher weight 1/μ is taken at face value.
/// A bin of μ = 0.01 holds a negligible share of the information of any smooth model
/// (μ (∂ ln μ)² → 0 in the tails).
const FISHER_MU_MIN: f64 = 1e-2;

fn transforms(effects: &[Effect]) -> Vec<(Transform, &'static str)> {
    effects
        .iter()
        .flat_map(|e| e.params().iter().map(|s| (s.transform, s.unit)))
        .collect()
}

/// Pearson χ² over the bins with μ ≥ 1, and their number.
fn pearson(y: &[f64], mu: &[f64]) -> (f64, usize) {
    // Blocks added in order: the same bits at any thread count.
    let chi2 = par_sum(y.len().min(mu.len()), |r| {
        y[r.clone()]
            .iter()
            .zip(&mu[r])
            .filter(|(_, &m)| m >= 1.0)
            .map(|(&y, &m)| (y - m) * (y - m) / m)
            .sum()
    });
    (chi2, mu.iter().take(y.len()).filter(|&&m| m >= 1.0).count())
}

/// Fits `effects` (which must start with [`Effect::Scale`]) from the natural starting
/// values `theta0`.
pub fn fit(p: &Problem, effects: &[Effect], theta0: &[f64]) -> Result<Fit, DiagnoseError> {
    let name = || {
        effects
            .iter()
            .map(|e| e.name())
            .collect::<Vec<_>>()
            .join("+")
    };
    if effects.first() != Some(&Effect::Scale) || theta0.len() != n_params(effects) {
        return Err(DiagnoseError::FitFailed {
            what: name(),
            detail: format!(
                "a model starts with the scale and has {} parameters, got {}",
                n_params(effects),
                theta0.len()
            ),
        });
    }
    let tr = transforms(effects);
    let k = tr.len();
    let to_theta = |u: &[f64]| -> Vec<f64> {
        u.iter()
            .zip(&tr)
            .map(|(&u, (t, _))| t.to_natural(u))
            .collect()
    };
    let mean_y = p.y.iter().sum::<f64>() / p.y.len() as f64;
    // Finite-difference steps in u: a hundredth of a bin for times, 1e-4 otherwise.
    let step = |(t, unit): (Transform, &str)| -> f64 {
        match (t, unit) {
            (Transform::Raw, "ps") => 0.01 * p.bin_ps,
            (Transform::Raw, "counts/bin") => 1e-4 * (mean_y + 1e-3),
            (Transform::Raw, "mrad") | (Transform::Raw, "mm") => 0.01,
            _ => 1e-4,
        }
    };
    let mut u: Vec<f64> = theta0
        .iter()
        .zip(&tr)
        .map(|(&v, (t, _))| t.to_internal(v))
        .collect();
    let mut mu = predict(p, effects, &to_theta(&u));
    let mut dev = poisson_deviance(&p.y, &mu);
    if !dev.is_finite() {
        return Err(DiagnoseError::FitFailed {
            what: name(),
            detail: "the starting model has no finite likelihood".into(),
        });
    }
    let mut lambda = 1e-3;
    let mut iterations = 0;
    let mut info = vec![0.0; k * k];
    for it in 0..200 {
        iterations = it + 1;
        // Jacobian columns ∂μ/∂u_j by forward differences.
        let cols: Vec<Vec<f64>> = (0..k)
            .map(|j| {
                let h = step(tr[j]);
                let mut uj = u.clone();
                uj[j] += h;
                let mj = predict(p, effects, &to_theta(&uj));
                mj.iter().zip(&mu).map(|(a, b)| (a - b) / h).collect()
            })
            .collect();
        // Fisher information J^T diag(1/μ) J and score J^T (y − μ)/μ.
        // Bins the model expects (almost) nothing in carry almost no information, but
        // there the interpolated shifts' ringing clamped at zero makes J²/μ arbitrary
        // (the floor μ = 1e-9 next to 1e-6 after a step); their weight is capped.
        let w: Vec<f64> = mu.iter().map(|m| 1.0 / m.max(FISHER_MU_MIN)).collect();
        let r: Vec<f64> = p.y.iter().zip(&mu).map(|(y, m)| (y - m) / m).collect();
        let mut g = vec![0.0; k];
        for a in 0..k {
            let ca = &cols[a];
            g[a] = par_sum(ca.len(), |i| {
                ca[i.clone()].iter().zip(&r[i]).map(|(j, r)| j * r).sum()
            });
            for b in 0..=a {
                let cb = &cols[b];
                let v: f64 = par_sum(ca.len(), |i| {
                    ca[i.clone()]
                        .iter()
                        .zip(&cb[i.clone()])
                        .zip(&w[i])
                        .map(|((x, y), w)| x * y * w)
                        .sum()
                });
                info[a * k + b] = v;
                info[b * k + a] = v;
            }
        }
        let mut improved = false;
        while lambda < 1e12 {
            let mut a = info.clone();
            for d in 0..k {
                a[d * k + d] += lambda * info[d * k + d].max(1e-12) + 1e-12;
            }
            let Some(inv) = invert_spd(&a, k) else {
                lambda *= 10.0;
                continue;
            };
            // Score of −½D is J^T(y−μ)/μ; the step solves (I + λ diag I) δ = score.
            let delta: Vec<f64> = (0..k)
                .map(|i| (0..k).map(|j| inv[i * k + j] * g[j]).sum())
                .collect();
            let un: Vec<f64> = u.iter().zip(&delta).map(|(a, b)| a + b).collect();
            let mn = predict(p, effects, &to_theta(&un));
            let dn = poisson_deviance(&p.y, &mn);
            if dn.is_finite() && dn <= dev {
                let gain = dev - dn;
                u = un;
                mu = mn;
                dev = dn;
                lambda = (lambda / 3.0).max(1e-9);
                improved = gain > 1e-9 * (1.0 + dev);
                break;
            }
            lambda *= 4.0;
        }
        if !improved {
            break;
        }
    }
    let theta = to_theta(&u);
    let std_err = match invert_spd(&info, k) {
        Some(cov) => (0..k)
            .map(|i| {
                let v = cov[i * k + i];
                if v >= 0.0 {
                    v.sqrt() * tr[i].0.derivative(u[i]).abs()
                } else {
                    f64::NAN
                }
            })
            .collect(),
        None => vec![f64::NAN; k],
    };
    let (pearson, n_chi2) = pearson(&p.y, &mu);
    let n_data = p.y.len();
    Ok(Fit {
        effects: effects.to_vec(),
        theta,
        std_err,
        deviance: dev,
        pearson,
        n_chi2,
        n_data,
        bic: dev + k as f64 * (n_data as f64).ln(),
        iterations,
        mu,
    })
}

/// Fits `warm`'s effects plus `extra` from `warm`'s values and each of `extra`'s
/// starting points; the best likelihood wins.
pub fn fit_from(p: &Problem, warm: Option<&Fit>, extra: &[Effect]) -> Result<Fit, DiagnoseError> {
    let (mut effects, base_theta) = match warm {
        Some(f) => (f.effects.clone(), f.theta.clone()),
        None => (vec![Effect::Scale], Effect::Scale.starts(p)[0].clone()),
    };
    let mut starts = vec![base_theta];
    for &e in extra {
        let mut next = Vec::new();
        for s in &starts {
            // Added to a fitted model, an effect starts from values scored against it.
            let es = match warm {
                Some(_) => e.starts_after(p, &effects, s),
                None => e.starts(p),
            };
            for es in es {
                let mut v = s.clone();
                v.extend(es);
                next.push(v);
            }
        }
        starts = next;
        effects.push(e);
    }
    let mut best: Option<Fit> = None;
    let mut last_err = None;
    for s in starts {
        match fit(p, &effects, &s) {
            Ok(f) => {
                if best.as_ref().is_none_or(|b| f.deviance < b.deviance) {
                    best = Some(f);
                }
            }
            Err(e) => last_err = Some(e),
        }
    }
    best.ok_or_else(|| {
        last_err.unwrap_or_else(|| DiagnoseError::FitFailed {
            what: "model".into(),
            detail: "no starting point".into(),
        })
    })
}
