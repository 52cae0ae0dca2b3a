//! Eq. S23: Poisson negative log-likelihood + λ‖f‖_TV over f ≥ 0, solved by monotone
//! FISTA (Beck & Teboulle, IEEE TIP 2009, "MFISTA") with backtracking, the TV prox
//! computed by their fast gradient projection (FGP) on the dual with the non-negativity
//! constraint inside the prox.
//!
//! **Same bits at any thread count.** Every float reduction (the deviance, TV, the dot
//! products of the backtracking test) adds fixed pieces in index order
//! (`nlos_core::numerics::{ordered_sum, par_dot_f32}`); the rest is element-wise or
//! per-row work, so a solve and the automatic λ give identical bits at 1, 2 or 3 rayon
//! threads, run after run (`tests/determinism.rs`).
//!
//! **The automatic λ** ([`solve_cv_lambda`], Poisson thinning cross-validation) compares
//! held-out deviances of fits at neighbouring λ, which near the optimum differ by about
//! 0.1 % (a few counts in thousands). Its half solves therefore (i) stop on the
//! objective's decrease over the last 10 iterations, to `rel_tol`/100 — one small
//! accelerated step no longer counts as convergence, and a run of rejected steps (the
//! over-smoothed plateau at large λ, where the start is already the solution) ends the
//! solve after 10 iterations instead of `max_iters`; and (ii) start from the same
//! constant guess as [`solve`] by default. [`LambdaSearch::warm`] starts each from that
//! fold's fit at the previous, larger λ instead; it passes `tests/lambda.rs` but on S-U
//! at 32³, where `max_iters` ends every trial, iterations pile up down the walk, so the
//! held-out deviance falls with the trial's index rather than with λ (down to the
//! bottom of the range) and the search costs no less (docs/reconstruction.md). The
//! search is sequential: the same bits at any thread count with either start. The
//! final solve at the chosen λ is exactly [`solve`]. Measured on `tests/lambda.rs` and the S-U capture:
//! docs/reconstruction.md.

use crate::operator::LinearModel;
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
    /// The λ of this solution.
    pub lambda: f64,
    /// With [`solve_cv_lambda`]: every λ tried, in order (empty otherwise).
    pub lambda_search: Vec<LambdaTrial>,
}

/// Isotropic TV with forward differences and Neumann boundaries: Σ_v |∇f(v)|.
pub fn total_variation(f: &[f32], dims: [usize; 3]) -> f64 {
    let [nx, ny, nz] = dims;
    // Slabs added in order: the same bits at any thread count.
    nlos_core::numerics::ordered_sum((0..nx).into_par_iter().map(|ix| {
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
    }))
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
fn deviance(mu_minus_b: &[f32], tau: &[f32], b: f64, op: &dyn LinearModel) -> f64 {
    let bins = op.row_len();
    let [lo, hi] = op.bin_range();
    // Rows added in order: the same bits at any thread count.
    nlos_core::numerics::ordered_sum(mu_minus_b.par_chunks(bins).zip(tau.par_chunks(bins)).map(
        |(m, t)| {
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
        },
    ))
}

/// Gradient of the Poisson term: Ψᵀ(1 − τ/μ).
fn nll_grad(op: &dyn LinearModel, mu_minus_b: &[f32], tau: &[f32], b: f64) -> Vec<f32> {
    let bins = op.row_len();
    let [lo, hi] = op.bin_range();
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
    nlos_core::numerics::par_dot_f32(a, b)
}

/// Minimises Eq. S23, F(f) = NLL(Ψf + b; τ) + λ TV(f) over f ≥ 0, from a constant start
/// whose prediction matches the total counts. `progress(i, max_iters)` is called after
/// each iteration.
pub fn solve(
    op: &dyn LinearModel,
    tau: &[f32],
    s: &PoissonTvSettings,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Vec<f32>, SolveReport), FitError> {
    solve_from(op, tau, s, 1, None, progress).map(|(x, _, r)| (x, r))
}

/// [`solve`], also returning Ψx of the result. With `window = 1` it stops as [`solve`]
/// documents (an accepted step lowering F by at most `rel_tol`); with `window = w > 1`
/// when the last `w` iterations together lowered F by at most `w · rel_tol` (relative),
/// which neither one small step of the accelerated path nor a run of rejected steps
/// (which leave x where it is) can fake. `start` (non-negative, one value per voxel)
/// replaces the constant start.
fn solve_from(
    op: &dyn LinearModel,
    tau: &[f32],
    s: &PoissonTvSettings,
    window: usize,
    start: Option<&[f32]>,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Vec<f32>, Vec<f32>, SolveReport), FitError> {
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
    let dims = op.dims();
    let n = op.n_voxels();
    let b = s.bias.max(1e-6);
    let lam = s.lambda;
    // Initial guess: a constant whose total predicted signal equals the measured one.
    let ones = vec![1.0f32; n];
    let p1 = op.forward(&ones);
    let bins = op.row_len();
    let [lo, hi] = op.bin_range();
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
    let (mut x, mut psi_x) = match start {
        Some(x0) if x0.len() == n => {
            let x: Vec<f32> = x0.iter().map(|&v| v.max(0.0)).collect();
            let psi = op.forward(&x);
            (x, psi)
        }
        _ => (vec![c; n], p1.iter().map(|&v| v * c).collect()),
    };
    let mut x_prev = x.clone();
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
        if window <= 1 {
            let f_before = objective[objective.len() - 2];
            let rel_drop = (f_before - fx) / f_before.abs().max(1e-300);
            if accepted && k > 0 && rel_drop <= s.rel_tol {
                converged = true;
                break;
            }
        } else if objective.len() > window {
            let f_before = objective[objective.len() - 1 - window];
            let rel_drop = (f_before - fx) / f_before.abs().max(1e-300);
            if rel_drop <= window as f64 * s.rel_tol {
                converged = true;
                break;
            }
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
    }
    Ok((
        x,
        psi_x,
        SolveReport {
            objective,
            iterations,
            converged,
            lipschitz: l,
            lambda: lam,
            lambda_search: Vec::new(),
        },
    ))
}

/// One trial of the λ search of [`solve_cv_lambda`]: λ and the held-out Poisson
/// deviance of the fit to one half of the counts, scored on the other half.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LambdaTrial {
    pub lambda: f64,
    pub heldout_deviance: f64,
    /// Solver iterations of the two half solves together.
    pub iterations: usize,
}

/// λ_ref = (Σ Ψ1)/voxels over the modelled bins: the counts one voxel of unit albedo
/// produces on average, the natural unit of λ (counts per unit of albedo variation).
pub fn lambda_unit(op: &dyn LinearModel) -> f64 {
    let n = op.n_voxels();
    let bins = op.row_len();
    let [lo, hi] = op.bin_range();
    let tot: f64 = op
        .forward(&vec![1.0f32; n])
        .chunks(bins)
        .map(|m| m[lo..hi].iter().map(|&v| v as f64).sum::<f64>())
        .sum();
    tot / n as f64
}

/// Range of [`solve_cv_lambda`]'s search: λ ∈ `[lo, hi]`·λ_ref, λ_ref = [`lambda_unit`],
/// in half decades.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LambdaSearch {
    pub lo: f64,
    pub hi: f64,
    /// Start each half solve from that half's fit at the previous, larger λ (the walk
    /// goes down) instead of the constant start.
    pub warm: bool,
}

impl Default for LambdaSearch {
    fn default() -> Self {
        Self {
            lo: 1e-4,
            hi: 1e2,
            warm: false,
        }
    }
}

/// The λ search's half solves stop when their last `CV_STOP_WINDOW` iterations together
/// lowered the objective by at most `CV_STOP_WINDOW · rel_tol / CV_TOL_FACTOR`
/// (relative; see `solve_from` and the notes of [`solve_cv_lambda`]).
const CV_STOP_WINDOW: usize = 10;
/// See [`CV_STOP_WINDOW`].
const CV_TOL_FACTOR: f64 = 100.0;

/// Binomial(n, ½) thinning of photon counts with a counter-based stream (SplitMix64 of
/// (seed, index)), so the split is the same at any thread count: `a + b = tau` with a,
/// b independent Poisson(μ/2) when tau is Poisson(μ). `None` if a modelled sample is not
/// a non-negative integer (then it is not a photon count).
fn thin(tau: &[f32], seed: u64, op: &dyn LinearModel) -> Option<(Vec<f32>, Vec<f32>)> {
    use nlos_core::rng::mix64;
    let bins = op.row_len();
    let [lo, hi] = op.bin_range();
    let key = mix64(seed ^ mix64(0x7468_696e)); // "thin"
    let ok = tau.par_chunks(bins).all(|row| {
        row[lo..hi]
            .iter()
            .all(|&v| v >= 0.0 && v.fract() == 0.0 && v < 1e9)
    });
    if !ok {
        return None;
    }
    let a: Vec<f32> = tau
        .par_iter()
        .enumerate()
        .map(|(i, &v)| {
            let mut n = v.max(0.0) as u64;
            let mut k = 0u64;
            let mut chunk = 0u64;
            while n > 0 {
                let take = n.min(64);
                let bits = mix64(key ^ mix64(mix64(i as u64) ^ chunk));
                let mask = if take == 64 {
                    u64::MAX
                } else {
                    (1u64 << take) - 1
                };
                k += (bits & mask).count_ones() as u64;
                n -= take;
                chunk += 1;
            }
            k as f32
        })
        .collect();
    let b = tau.iter().zip(&a).map(|(&t, &x)| t.max(0.0) - x).collect();
    Some((a, b))
}

/// Eq. S23 with λ chosen by **Poisson thinning cross-validation**: the counts are split
/// by Binomial(τ, ½) thinning into two independent Poisson halves of mean μ/2 (a
/// property of the Poisson law, Eq. S18, not an approximation); Poisson-TV is fitted on
/// each half for λ = `hi`·λ_ref, then down by half decades, each solve from that
/// half's fit at the previous λ (`search.warm`; the first, and all when not `warm`, from
/// the usual constant start) and converged to `rel_tol`/100 over a window of 10
/// iterations (see the module notes for why), and each fit is scored by the Poisson deviance of the
/// *other* half under its means Ψf + b/2 — an unbiased estimate, up to a constant, of
/// the predictive Kullback–Leibler risk of that fit; the two folds' scores are summed.
/// The walk stops two half decades past the best score (or at `lo`·λ_ref), and λ is
/// refined to the vertex of the parabola through the best score and its neighbours
/// (within half a step). The full counts are then fitted at that λ from the usual
/// start, exactly as [`solve`] with that λ (the same λ: both terms of the objective
/// scale with the counts, and so does f). `seed` keys the split. Needs integer counts.
pub fn solve_cv_lambda(
    op: &dyn LinearModel,
    tau: &[f32],
    s: &PoissonTvSettings,
    search: &LambdaSearch,
    seed: u64,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Vec<f32>, SolveReport), FitError> {
    if !(search.lo > 0.0 && search.hi > search.lo && search.hi.is_finite()) {
        return Err(FitError::Param {
            name: "lambda_search",
            why: format!(
                "needs 0 < lo < hi < inf, got {} .. {}",
                search.lo, search.hi
            ),
        });
    }
    if tau.len() != op.n_measurements() {
        return Err(FitError::Capture(format!(
            "{} samples but the operator models {}",
            tau.len(),
            op.n_measurements()
        )));
    }
    let halves = thin(tau, seed, op).ok_or_else(|| FitError::Param {
        name: "lambda_rule",
        why: "automatic λ splits the photon counts, but the capture's samples are not all \
              non-negative integers (pass a fixed λ for expected-count data)"
            .into(),
    })?;
    let lam_ref = lambda_unit(op);
    let half_bias = s.bias.max(1e-6) / 2.0;
    let steps = (2.0 * (search.hi / search.lo).log10()).ceil().max(1.0) as usize;
    let total = (s.max_iters * (2 * steps + 3)) as u64;
    let done = std::sync::atomic::AtomicU64::new(0);
    let run = |st: &PoissonTvSettings,
               data: &[f32],
               window: usize,
               start: Option<&[f32]>|
     -> Result<(Vec<f32>, Vec<f32>, SolveReport), FitError> {
        let base = done.load(std::sync::atomic::Ordering::Relaxed);
        let cb = |k: u64, _: u64| progress((base + k).min(total), total);
        let out = solve_from(op, data, st, window, start, &cb)?;
        done.fetch_add(
            out.2.iterations as u64,
            std::sync::atomic::Ordering::Relaxed,
        );
        Ok(out)
    };
    // One trial: each half fitted at λ to `rel_tol / CV_TOL_FACTOR` over a window of
    // `CV_STOP_WINDOW` iterations, from that fold's fit at the previous (larger) λ when
    // `warm` (the first trial from the usual constant start), and scored on the other
    // half.
    let mut prev: [Option<Vec<f32>>; 2] = [None, None];
    let mut trial = |lambda: f64| -> Result<LambdaTrial, FitError> {
        let st = PoissonTvSettings {
            lambda,
            bias: half_bias,
            rel_tol: s.rel_tol / CV_TOL_FACTOR,
            ..*s
        };
        let mut score = 0.0;
        let mut iterations = 0;
        for (k, (fit, test)) in [(&halves.0, &halves.1), (&halves.1, &halves.0)]
            .into_iter()
            .enumerate()
        {
            let start = if search.warm {
                prev[k].as_deref()
            } else {
                None
            };
            let (x, psi, rep) = run(&st, fit, CV_STOP_WINDOW, start)?;
            score += deviance(&psi, test, half_bias, op);
            iterations += rep.iterations;
            prev[k] = Some(x);
        }
        Ok(LambdaTrial {
            lambda,
            heldout_deviance: score,
            iterations,
        })
    };
    let mut trials: Vec<LambdaTrial> = Vec::new();
    let mut best: Option<(f64, usize)> = None; // (score, trial)
    let mut since_best = 0;
    for j in 0..=steps {
        let lambda = (search.hi * 10f64.powf(-(j as f64) / 2.0)).max(search.lo) * lam_ref;
        let t = trial(lambda)?;
        let score = t.heldout_deviance;
        trials.push(t);
        match best {
            Some((b, _)) if score >= b => {
                // Ties (within 1e-4) are the plateau of the over-smoothed, nearly
                // constant fits at large λ, not a rise.
                if score > b * (1.0 + 1e-4) {
                    since_best += 1;
                    if since_best >= 2 {
                        break;
                    }
                }
            }
            _ => {
                best = Some((score, trials.len() - 1));
                since_best = 0;
            }
        }
    }
    let Some((_, ib)) = best else {
        return Err(FitError::Param {
            name: "lambda_search",
            why: "no λ was tried".into(),
        });
    };
    // The vertex of the parabola through the best score and its neighbours (in log λ,
    // equally spaced), kept within half a step of the best.
    let mut lambda = trials[ib].lambda;
    if ib > 0 && ib + 1 < trials.len() {
        let (a, b, c) = (
            trials[ib - 1].heldout_deviance,
            trials[ib].heldout_deviance,
            trials[ib + 1].heldout_deviance,
        );
        let curv = a - 2.0 * b + c;
        if curv > 0.0 {
            // Offset in steps towards smaller λ (trials go down in λ).
            let off = (0.5 * (a - c) / curv).clamp(-0.5, 0.5);
            lambda *= 10f64.powf(-off / 2.0);
        }
    }
    let st = PoissonTvSettings { lambda, ..*s };
    let (x, _, mut rep) = run(&st, tau, 1, None)?;
    rep.lambda_search = trials;
    Ok((x, rep))
}
