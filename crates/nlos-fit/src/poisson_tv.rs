//! Eq. S23: Poisson negative log-likelihood + λ‖f‖_TV over f ≥ 0, solved by monotone
//! FISTA (Beck & Teboulle, IEEE TIP 2009, "MFISTA") with backtracking, the TV prox
//! computed by their fast gradient projection (FGP) on the dual with the non-negativity
//! constraint inside the prox.

use crate::operator::Operator;
use crate::FitError;
use rayon::prelude::*;

/// Settings of the Poisson-TV solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoissonTvSettings {
    /// λ of Eq. S23, in the units of the objective (counts) per unit of albedo variation.
    pub lambda: f64,
    /// Background b added to Ψf in the Poisson mean (Eq. S18); floored at `1e-6` so the
    /// logarithm is finite.
    pub bias: f64,
    pub max_iters: usize,
    /// Stop when an accepted step lowers the objective by less than this fraction.
    pub rel_tol: f64,
    /// Dual (FGP) iterations of the TV prox per outer step.
    pub tv_iters: usize,
}

impl Default for PoissonTvSettings {
    fn default() -> Self {
        Self {
            lambda: 0.0,
            bias: 1e-3,
            max_iters: 50,
            rel_tol: 1e-4,
            tv_iters: 10,
        }
    }
}

/// What the solver did.
#[derive(Debug, Clone, PartialEq)]
pub struct SolveReport {
    /// The objective F(x_k) after each iteration (index 0: the initial guess). Monotone
    /// non-increasing by construction (MFISTA keeps x_{k−1} when z_k is worse).
    pub objective: Vec<f64>,
    pub iterations: usize,
    pub converged: bool,
    /// Final Lipschitz estimate L of the backtracking.
    pub lipschitz: f64,
}

/// Isotropic TV with forward differences and Neumann boundaries: Σ_v |∇f(v)|.
pub fn total_variation(f: &[f32], dims: [usize; 3]) -> f64 {
    let [nx, ny, nz] = dims;
    (0..nx)
        .into_par_iter()
        .map(|ix| {
            let mut s = 0.0f64;
            for iy in 0..ny {
                for iz in 0..nz {
                    let i = (ix * ny + iy) * nz + iz;
                    let v = f[i] as f64;
                    let gx = if ix + 1 < nx {
                        f[i + ny * nz] as f64 - v
                    } else {
                        0.0
                    };
                    let gy = if iy + 1 < ny {
                        f[i + nz] as f64 - v
                    } else {
                        0.0
                    };
                    let gz = if iz + 1 < nz {
                        f[i + 1] as f64 - v
                    } else {
                        0.0
                    };
                    s += (gx * gx + gy * gy + gz * gz).sqrt();
                }
            }
            s
        })
        .sum()
}

/// Forward differences L f (3 components per voxel).
fn grad(f: &[f32], dims: [usize; 3], out: &mut [[f32; 3]]) {
    let [nx, ny, nz] = dims;
    out.par_chunks_mut(ny * nz).enumerate().for_each(|(ix, o)| {
        for iy in 0..ny {
            for iz in 0..nz {
                let j = iy * nz + iz;
                let i = ix * ny * nz + j;
                let v = f[i];
                o[j] = [
                    if ix + 1 < nx { f[i + ny * nz] - v } else { 0.0 },
                    if iy + 1 < ny { f[i + nz] - v } else { 0.0 },
                    if iz + 1 < nz { f[i + 1] - v } else { 0.0 },
                ];
            }
        }
    });
}

/// Lᵀ p (the negative divergence).
fn grad_t(p: &[[f32; 3]], dims: [usize; 3], out: &mut [f32]) {
    let [nx, ny, nz] = dims;
    out.par_chunks_mut(ny * nz).enumerate().for_each(|(ix, o)| {
        for iy in 0..ny {
            for iz in 0..nz {
                let i = ix * ny * nz + iy * nz + iz;
                let mut s = 0.0;
                if ix + 1 < nx {
                    s -= p[i][0];
                }
                if ix >= 1 {
                    s += p[i - ny * nz][0];
                }
                if iy + 1 < ny {
                    s -= p[i][1];
                }
                if iy >= 1 {
                    s += p[i - nz][1];
                }
                if iz + 1 < nz {
                    s -= p[i][2];
                }
                if iz >= 1 {
                    s += p[i - 1][2];
                }
                o[iy * nz + iz] = s;
            }
        }
    });
}

/// prox of μ·TV + ι_{≥0} at `b` by `iters` FGP iterations, warm-started from the dual `p`.
pub fn prox_tv_nonneg(
    b: &[f32],
    mu: f64,
    dims: [usize; 3],
    iters: usize,
    p: &mut [[f32; 3]],
) -> Vec<f32> {
    let n = b.len();
    let proj_c = |b: &[f32], ltp: &[f32], out: &mut [f32]| {
        out.par_iter_mut()
            .zip(b.par_iter().zip(ltp.par_iter()))
            .for_each(|(o, (&bv, &l))| {
                *o = (bv - mu as f32 * l).max(0.0);
            });
    };
    let mut x = vec![0.0f32; n];
    let mut ltp = vec![0.0f32; n];
    if mu <= 0.0 || iters == 0 {
        return b.iter().map(|&v| v.max(0.0)).collect();
    }
    let step = (1.0 / (12.0 * mu)) as f32;
    let mut q = p.to_vec();
    let mut g = vec![[0.0f32; 3]; n];
    let mut t = 1.0f64;
    for _ in 0..iters {
        grad_t(&q, dims, &mut ltp);
        proj_c(b, &ltp, &mut x);
        grad(&x, dims, &mut g);
        let t_new = (1.0 + (1.0 + 4.0 * t * t).sqrt()) / 2.0;
        let beta = ((t - 1.0) / t_new) as f32;
        p.par_iter_mut()
            .zip(q.par_iter_mut().zip(g.par_iter()))
            .for_each(|(pv, (qv, gv))| {
                let mut np = [
                    qv[0] + step * gv[0],
                    qv[1] + step * gv[1],
                    qv[2] + step * gv[2],
                ];
                let norm = (np[0] * np[0] + np[1] * np[1] + np[2] * np[2]).sqrt();
                if norm > 1.0 {
                    np.iter_mut().for_each(|c| *c /= norm);
                }
                for a in 0..3 {
                    qv[a] = np[a] + beta * (np[a] - pv[a]);
                }
                *pv = np;
            });
        t = t_new;
    }
    grad_t(p, dims, &mut ltp);
    proj_c(b, &ltp, &mut x);
    x
}

/// Poisson deviance Σ_i [μ_i − τ_i − τ_i ln(μ_i/τ_i)] over the modelled bins, μ = Ψf + b:
/// the negative log-likelihood of Eq. S23 up to the constant Σ ln τ_i! − τ_i ln τ_i + τ_i,
/// so that it is ≥ 0 and 0 at a perfect fit.
fn deviance(mu_minus_b: &[f32], tau: &[f32], b: f64, op: &Operator) -> f64 {
    let bins = op.time.bins;
    let [lo, hi] = op.bin_range;
    mu_minus_b
        .par_chunks(bins)
        .zip(tau.par_chunks(bins))
        .map(|(m, t)| {
            let mut s = 0.0f64;
            for i in lo..hi {
                let mu = m[i] as f64 + b;
                let ti = t[i].max(0.0) as f64;
                s += mu - ti;
                if ti > 0.0 {
                    s -= ti * (mu / ti).ln();
                }
            }
            s
        })
        .sum()
}

/// Gradient of the Poisson term: Ψᵀ(1 − τ/μ).
fn nll_grad(op: &Operator, mu_minus_b: &[f32], tau: &[f32], b: f64) -> Vec<f32> {
    let bins = op.time.bins;
    let [lo, hi] = op.bin_range;
    let mut r = vec![0.0f32; tau.len()];
    r.par_chunks_mut(bins)
        .zip(mu_minus_b.par_chunks(bins).zip(tau.par_chunks(bins)))
        .for_each(|(o, (m, t))| {
            for i in lo..hi {
                o[i] = (1.0 - t[i].max(0.0) as f64 / (m[i] as f64 + b)) as f32;
            }
        });
    op.adjoint(&r)
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.par_iter()
        .zip(b.par_iter())
        .map(|(&x, &y)| x as f64 * y as f64)
        .sum()
}

/// Minimises Eq. S23, F(f) = NLL(Ψf + b; τ) + λ TV(f) over f ≥ 0, from a constant start
/// whose prediction matches the total counts. `progress(i, max_iters)` is called after
/// each iteration.
pub fn solve(
    op: &Operator,
    tau: &[f32],
    s: &PoissonTvSettings,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Vec<f32>, SolveReport), FitError> {
    if tau.len() != op.n_measurements() {
        return Err(FitError::Capture(format!(
            "{} samples but the operator models {}",
            tau.len(),
            op.n_measurements()
        )));
    }
    if !(s.lambda.is_finite() && s.lambda >= 0.0) {
        return Err(FitError::Param {
            name: "tv_lambda",
            why: format!("must be finite and >= 0, got {}", s.lambda),
        });
    }
    if !(s.bias.is_finite() && s.bias >= 0.0) {
        return Err(FitError::Param {
            name: "bias",
            why: format!("must be finite and >= 0, got {}", s.bias),
        });
    }
    let dims = op.dims;
    let n = op.n_voxels();
    let b = s.bias.max(1e-6);
    let lam = s.lambda;
    // Initial guess: a constant whose total predicted signal equals the measured one.
    let ones = vec![1.0f32; n];
    let p1 = op.forward(&ones);
    let bins = op.time.bins;
    let [lo, hi] = op.bin_range;
    let (mut sig, mut tot) = (0.0f64, 0.0f64);
    for (m, t) in p1.chunks(bins).zip(tau.chunks(bins)) {
        for i in lo..hi {
            sig += (t[i] as f64 - b).max(0.0);
            tot += m[i] as f64;
        }
    }
    if tot <= 0.0 {
        return Err(FitError::Param {
            name: "volume",
            why: "no voxel reaches a modelled bin: the box and the time window do not overlap"
                .into(),
        });
    }
    let c = (sig / tot).max(1e-12) as f32;
    let mut x: Vec<f32> = vec![c; n];
    let mut x_prev = x.clone();
    let mut psi_x: Vec<f32> = p1.iter().map(|&v| v * c).collect();
    let f_of = |psi: &[f32], f: &[f32]| deviance(psi, tau, b, op) + lam * total_variation(f, dims);
    let mut fx = f_of(&psi_x, &x);
    let mut objective = vec![fx];
    let mut dual = vec![[0.0f32; 3]; n];

    // L₀: curvature of the NLL along its gradient at x₀, dᵀ Ψᵀ diag(τ/μ²) Ψ d / dᵀd.
    let g0 = nll_grad(op, &psi_x, tau, b);
    let pd = op.forward(&g0);
    let mut curv = 0.0f64;
    for ((m, t), q) in psi_x
        .chunks(bins)
        .zip(tau.chunks(bins))
        .zip(pd.chunks(bins))
    {
        for i in lo..hi {
            let mu = m[i] as f64 + b;
            curv += t[i].max(0.0) as f64 / (mu * mu) * (q[i] as f64).powi(2);
        }
    }
    let gg = dot(&g0, &g0);
    let mut l = if gg > 0.0 && curv > 0.0 {
        curv / gg
    } else {
        1.0
    };

    let mut y = x.clone();
    let mut psi_y = psi_x.clone();
    let mut t = 1.0f64;
    let mut converged = false;
    let mut iterations = 0;
    for k in 0..s.max_iters {
        iterations = k + 1;
        // Let the step grow again (backtracking only ever shrinks it); MFISTA's acceptance
        // test below keeps the objective monotone whatever L does.
        l *= 0.7;
        let hy = deviance(&psi_y, tau, b, op);
        let gy = nll_grad(op, &psi_y, tau, b);
        let (z, psi_z, hz) = loop {
            let v: Vec<f32> = y
                .par_iter()
                .zip(gy.par_iter())
                .map(|(&a, &g)| a - (g as f64 / l) as f32)
                .collect();
            let mut d = dual.clone();
            let z = prox_tv_nonneg(&v, lam / l, dims, s.tv_iters, &mut d);
            let psi_z = op.forward(&z);
            let hz = deviance(&psi_z, tau, b, op);
            let dz: Vec<f32> = z
                .par_iter()
                .zip(y.par_iter())
                .map(|(&a, &c)| a - c)
                .collect();
            let quad = hy + dot(&gy, &dz) + 0.5 * l * dot(&dz, &dz);
            if hz <= quad + 1e-12 * hy.abs() || l > 1e30 {
                dual = d;
                break (z, psi_z, hz);
            }
            l *= 2.0;
        };
        let fz = hz + lam * total_variation(&z, dims);
        let t_new = (1.0 + (1.0 + 4.0 * t * t).sqrt()) / 2.0;
        let accepted = fz <= fx;
        x_prev.copy_from_slice(&x);
        if accepted {
            x.copy_from_slice(&z);
            psi_x = psi_z;
            fx = fz;
        }
        objective.push(fx);
        progress(k as u64 + 1, s.max_iters as u64);
        let f_before = objective[objective.len() - 2];
        let rel_drop = (f_before - fx) / f_before.abs().max(1e-300);
        if accepted && k > 0 && rel_drop <= s.rel_tol {
            converged = true;
            break;
        }
        // y = x_k + (t_k/t_{k+1})(z_k − x_k) + ((t_k − 1)/t_{k+1})(x_k − x_{k−1}), kept ≥ 0
        // so that Ψy + b > 0.
        let (a1, a2) = ((t / t_new) as f32, ((t - 1.0) / t_new) as f32);
        y = (0..n)
            .into_par_iter()
            .map(|i| (x[i] + a1 * (z[i] - x[i]) + a2 * (x[i] - x_prev[i])).max(0.0))
            .collect();
        psi_y = op.forward(&y);
        t = t_new;
        let _ = &psi_x;
    }
    Ok((
        x,
        SolveReport {
            objective,
            iterations,
            converged,
            lipschitz: l,
        },
    ))
}
