//! The surface fit: Poisson likelihood (the data term of Eq. S23) plus smoothness of
//! depth and albedo, minimised by L-BFGS over the height field, alternating with a
//! Fisher-scoring fit of the instrument (scale, background, time zero, timing response);
//! coarse to fine over the height field's resolution.
#![allow(clippy::needless_range_loop)] // index loops over bins, nodes and parameters read as the equations

use super::lbfgs::{self, Stop};
use super::model::{
    evaluate, render_tau, HeightField, Instrument, Problem, SurfaceMaterial, MU_FLOOR,
};
use crate::FitError;
use nlos_core::JitterModel;
use rayon::prelude::*;

/// How the regularisation weight λ is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LambdaChoice {
    Fixed(f64),
    /// The largest λ on a decreasing path whose fit brings the deviance to its
    /// expectation (Morozov's discrepancy principle for Poisson counts); the smallest
    /// tried when none does.
    Discrepancy,
}

/// Settings of [`fit_surface`].
#[derive(Debug, Clone, PartialEq)]
pub struct FitSettings {
    pub material: SurfaceMaterial,
    /// Cells of the finest height field along x and y.
    pub resolution: [usize; 2],
    /// Coarse-to-fine levels (each coarser level halves the cells; 1 = the finest only).
    pub levels: usize,
    /// Geometry/instrument alternations per level.
    pub rounds: usize,
    /// L-BFGS iterations per round.
    pub iterations: usize,
    pub lambda: LambdaChoice,
    /// Fit the timing response's parameters (else only scale, background, time zero).
    pub fit_jitter: bool,
    /// Fit the background (else it stays at its start).
    pub fit_bias: bool,
    /// Fit time zero (else it stays at its start).
    pub fit_t0: bool,
}

impl Default for FitSettings {
    fn default() -> Self {
        Self {
            material: SurfaceMaterial::Lambertian,
            resolution: [32, 32],
            levels: 3,
            rounds: 3,
            iterations: 40,
            lambda: LambdaChoice::Discrepancy,
            fit_jitter: true,
            fit_bias: true,
            fit_t0: true,
        }
    }
}

/// One line of the fit's log.
#[derive(Debug, Clone, PartialEq)]
pub struct IterLog {
    pub level: usize,
    pub round: usize,
    pub iteration: usize,
    /// Objective: deviance/2 + regulariser.
    pub objective: f64,
    /// Deviance over its expectation (1 = explained to the Poisson noise).
    pub deviance_ratio: f64,
    pub step: f64,
    pub lambda: f64,
}

/// The fitted instrument, with 1σ uncertainties from the Fisher information (None for a
/// parameter on a bound or not fitted).
#[derive(Debug, Clone, PartialEq)]
pub struct FittedInstrument {
    pub scale: f64,
    pub t0_m: f64,
    pub bias: f64,
    pub jitter: Option<JitterModel>,
    pub sigma_scale: Option<f64>,
    pub sigma_t0_m: Option<f64>,
    pub sigma_bias: Option<f64>,
    /// σ of (sigma_ps, gamma, kappa0_ps, kappa1) when the jitter is fitted.
    pub sigma_jitter: Option<[Option<f64>; 4]>,
    /// Parameters that ended on a bound of their range (reported without σ).
    pub on_bound: Vec<String>,
}

/// What [`fit_surface`] returns.
#[derive(Debug, Clone)]
pub struct FitResult {
    pub field: HeightField,
    pub instrument: FittedInstrument,
    /// Goodness of fit on the window: Pearson χ² per degree of freedom over the bins
    /// with μ ≥ 1, and the deviance over its exact expectation under the fitted model.
    pub chi2_per_dof: f64,
    pub dof: f64,
    pub deviance: f64,
    pub expected_deviance: f64,
    pub deviance_ratio: f64,
    pub lambda: f64,
    pub iterations: usize,
    pub log: Vec<IterLog>,
}

/// Expected Poisson deviance E[2(y ln(y/μ) − (y − μ))] of one bin of mean μ: the exact
/// pmf sum for μ < 30, the large-μ expansion 1 + 1/(6μ) + 1/(6μ²) beyond.
pub fn expected_deviance(mu: f64) -> f64 {
    if mu <= 0.0 {
        return 0.0;
    }
    if mu >= 30.0 {
        return 1.0 + 1.0 / (6.0 * mu) + 1.0 / (6.0 * mu * mu);
    }
    // Σ_y p(y) d(y), p(y) = e^−μ μ^y / y!, to where the tail is negligible.
    let mut p = (-mu).exp();
    let mut e = p * 2.0 * mu; // y = 0: d = 2μ
    let top = (mu + 12.0 * mu.sqrt() + 20.0) as usize;
    for y in 1..=top {
        p *= mu / y as f64;
        let yf = y as f64;
        e += p * 2.0 * (yf * (yf / mu).ln() - (yf - mu));
    }
    e
}

/// Variable scaling: depth in units of half a bin of path (one bin of confocal path),
/// albedo as its logarithm, t0 in bins, the background as its logarithm.
struct Layout {
    nz: usize,
    na: usize,
    z_unit: f64,
    t_unit: f64,
    fit_t0: bool,
    fit_bias: bool,
}

impl Layout {
    fn len(&self) -> usize {
        self.nz + self.na + usize::from(self.fit_t0) + usize::from(self.fit_bias)
    }
    fn pack(&self, hf: &HeightField, inst: &Instrument) -> Vec<f64> {
        let mut x = Vec::with_capacity(self.len());
        x.extend(hf.depth.iter().map(|z| z / self.z_unit));
        x.extend(hf.albedo.iter().map(|a| a.max(1e-300).ln()));
        if self.fit_t0 {
            x.push(inst.t0_m / self.t_unit);
        }
        if self.fit_bias {
            x.push(inst.bias.max(1e-12).ln());
        }
        x
    }
    fn unpack(&self, x: &[f64], hf: &mut HeightField, inst: &mut Instrument) {
        for (z, v) in hf.depth.iter_mut().zip(&x[..self.nz]) {
            *z = v * self.z_unit;
        }
        for (a, v) in hf.albedo.iter_mut().zip(&x[self.nz..self.nz + self.na]) {
            *a = v.clamp(-700.0, 700.0).exp();
        }
        let mut i = self.nz + self.na;
        if self.fit_t0 {
            inst.t0_m = x[i] * self.t_unit;
            i += 1;
        }
        if self.fit_bias {
            inst.bias = x[i].clamp(-700.0, 700.0).exp();
        }
    }
}

/// The regulariser: λ [Σ over node triples along x and y ((z_a − 2z_b + z_c)/u)² +
/// Σ over neighbouring cells h((a_i − a_j)/ā)] with u one bin of depth, ā the mean albedo
/// and h the Huber function of width 0.05 (edge preserving). Second differences cost
/// nothing for a plane of any tilt. Returns the value and adds the gradient
/// (with respect to z and a) into `gz`, `ga`.
fn regulariser(
    hf: &HeightField,
    lambda: f64,
    z_unit: f64,
    abar: f64,
    gz: &mut [f64],
    ga: &mut [f64],
) -> f64 {
    if lambda == 0.0 {
        return 0.0;
    }
    let mut r = 0.0;
    let (nx, ny) = (hf.nx, hf.ny);
    // Depth: quadratic on second differences along x and y (zero for any plane).
    let mut second = |a: usize, b: usize, c: usize, r: &mut f64| {
        let d = (hf.depth[a] - 2.0 * hf.depth[b] + hf.depth[c]) / z_unit;
        *r += lambda * d * d;
        let g = 2.0 * lambda * d / z_unit;
        gz[a] += g;
        gz[b] -= 2.0 * g;
        gz[c] += g;
    };
    for i in 0..=nx {
        for j in 0..=ny {
            if i >= 1 && i < nx {
                second(hf.node(i - 1, j), hf.node(i, j), hf.node(i + 1, j), &mut r);
            }
            if j >= 1 && j < ny {
                second(hf.node(i, j - 1), hf.node(i, j), hf.node(i, j + 1), &mut r);
            }
        }
    }
    // Albedo: Huber on neighbouring cells, relative to a fixed reference albedo.
    let abar = abar.max(1e-300);
    let delta = 0.05;
    let mut cedge = |i: usize, j: usize, r: &mut f64| {
        let d = (hf.albedo[i] - hf.albedo[j]) / abar;
        let (h, dh) = if d.abs() <= delta {
            (0.5 * d * d / delta, d / delta)
        } else {
            (d.abs() - 0.5 * delta, d.signum())
        };
        *r += lambda * h;
        let g = lambda * dh / abar;
        ga[i] += g;
        ga[j] -= g;
    };
    for i in 0..nx {
        for j in 0..ny {
            let c = i * ny + j;
            if i + 1 < nx {
                cedge(c, c + ny, &mut r);
            }
            if j + 1 < ny {
                cedge(c, c + 1, &mut r);
            }
        }
    }
    r
}

/// The saturated NLL Σ (y − y ln y) over the window: deviance/2 = NLL − this.
fn saturated_nll(p: &Problem) -> f64 {
    let mut s = 0.0;
    for k in 0..p.pairs.len() {
        for &y in &p.counts[k * p.bins + p.window[0]..k * p.bins + p.window[1]] {
            if y > 0.0 {
                s += y - y * y.ln();
            }
        }
    }
    s
}

/// Geometry step: L-BFGS on depths, albedos (and t0, b) with the timing response fixed.
#[allow(clippy::too_many_arguments)]
fn geometry_step(
    p: &Problem,
    hf: &mut HeightField,
    inst: &mut Instrument,
    s: &FitSettings,
    lambda: f64,
    sat: f64,
    iterations: usize,
    log: &mut dyn FnMut(usize, f64, f64),
) -> (usize, Stop) {
    let lay = Layout {
        nz: hf.n_nodes(),
        na: hf.n_cells(),
        z_unit: 0.5 * p.bin_m,
        t_unit: p.bin_m,
        fit_t0: s.fit_t0,
        fit_bias: s.fit_bias,
    };
    let x0 = lay.pack(hf, inst);
    let mut h = hf.clone();
    let mut ins = inst.clone();
    // The Gauss–Newton diagonal at the start, in the scaled variables (plus the
    // regulariser's own curvature), as L-BFGS's initial inverse Hessian.
    let c = super::model::evaluate_with(p, &h, s.material, &ins, super::model::Need::Curvature);
    let mut diag = Vec::with_capacity(lay.len());
    let cz = c.curv_depth.unwrap_or_default();
    let ca = c.curv_albedo.unwrap_or_default();
    let (nx, ny) = (h.nx, h.ny);
    for i in 0..=nx {
        for j in 0..=ny {
            // Each second difference a node takes part in adds 2λ·(its weight)².
            let mut reg = 0.0;
            for (k, n) in [(i, nx), (j, ny)] {
                if k >= 1 && k < n {
                    reg += 8.0;
                }
                if k >= 2 {
                    reg += 2.0;
                }
                if k + 2 <= n {
                    reg += 2.0;
                }
            }
            diag.push(cz[h.node(i, j)] * lay.z_unit * lay.z_unit + lambda * reg);
        }
    }
    let abar = (h.albedo.iter().sum::<f64>() / h.albedo.len().max(1) as f64).max(1e-300);
    for (cv, a) in ca.iter().zip(&h.albedo) {
        diag.push(cv * a * a + 4.0 * lambda / 0.05 * (a / abar).powi(2));
    }
    if lay.fit_t0 {
        diag.push(c.curv_t0 * lay.t_unit * lay.t_unit);
    }
    if lay.fit_bias {
        diag.push(c.curv_bias * ins.bias * ins.bias);
    }
    let fg = |x: &[f64], grad: bool| -> (f64, Vec<f64>) {
        let mut h = h.clone();
        let mut ins = ins.clone();
        lay.unpack(x, &mut h, &mut ins);
        let e = evaluate(p, &h, s.material, &ins, grad);
        let mut gz = e.grad_depth.unwrap_or_default();
        let mut ga = e.grad_albedo.unwrap_or_default();
        if !grad {
            gz = vec![0.0; lay.nz];
            ga = vec![0.0; lay.na];
        }
        let r = regulariser(&h, lambda, lay.z_unit, abar, &mut gz, &mut ga);
        let f = e.nll - sat + r;
        if !grad {
            return (f, Vec::new());
        }
        let mut g = Vec::with_capacity(lay.len());
        g.extend(gz.iter().map(|v| v * lay.z_unit));
        g.extend(ga.iter().zip(&h.albedo).map(|(v, a)| v * a));
        if lay.fit_t0 {
            g.push(e.grad_t0 * lay.t_unit);
        }
        if lay.fit_bias {
            g.push(e.grad_bias * ins.bias);
        }
        (f, g)
    };
    let out =
        lbfgs::minimise_preconditioned(x0, fg, Some(&diag), iterations, 1e-7, 10, |i, f, st| {
            log(i, f, st)
        });
    lay.unpack(&out.x, &mut h, &mut ins);
    *hf = h;
    *inst = ins;
    (out.iterations, out.stop)
}

/// Instrument parameters of the Fisher-scoring step, in unconstrained form.
#[derive(Clone, Copy)]
struct InstParams {
    ln_scale: f64,
    ln_bias: f64,
    // ln σ, ln γ, ln κ0, ln κ1 (μ stays: it shapes the tail's onset with κ0).
    jit: [f64; 4],
}

/// Bounds of the timing response's parameters (ln): σ from a tenth of a bin to 2 ns,
/// the tail weight from 1e-6 (none) to 1e3, κ0 from a tenth of a bin to 10 ns, κ1 from
/// 1e-4 to 1e2.
fn jitter_bounds(bin_m: f64) -> [(f64, f64); 4] {
    let bin_ps = bin_m / nlos_core::M_PER_PS;
    [
        ((0.1 * bin_ps).ln(), 2000f64.ln()),
        (1e-6f64.ln(), 1e3f64.ln()),
        ((0.1 * bin_ps).ln(), 1e4f64.ln()),
        (1e-4f64.ln(), 1e2f64.ln()),
    ]
}

fn clamp_params(x: &mut InstParams, bin_m: f64) {
    for (v, (lo, hi)) in x.jit.iter_mut().zip(jitter_bounds(bin_m)) {
        *v = v.clamp(lo, hi);
    }
    x.ln_bias = x.ln_bias.max(1e-12f64.ln());
}

fn jitter_from(base: &JitterModel, v: &[f64; 4]) -> JitterModel {
    JitterModel {
        mu_ps: base.mu_ps,
        sigma_ps: v[0].exp(),
        gamma: v[1].exp(),
        kappa0_ps: v[2].exp(),
        kappa1: v[3].exp(),
    }
}

/// μ over the window for every transient from τ over `span` (the model's sensor).
fn window_mu(
    p: &Problem,
    tau: &[Vec<f64>],
    span: (usize, usize),
    inst: &Instrument,
) -> Vec<Vec<f64>> {
    let (lo, w) = &inst.kernel;
    let wb = p.window;
    tau.par_iter()
        .map(|t| {
            let mut mu = vec![0.0; wb[1] - wb[0]];
            for (j, &x) in t.iter().enumerate() {
                if x == 0.0 {
                    continue;
                }
                let s = (span.0 + j) as i64;
                for (i, &wi) in w.iter().enumerate() {
                    let tt = s + lo + i as i64;
                    if tt >= wb[0] as i64 && tt < wb[1] as i64 {
                        mu[tt as usize - wb[0]] += wi * x;
                    }
                }
            }
            mu.iter_mut().for_each(|m| *m = inst.scale * *m + inst.bias);
            mu
        })
        .collect()
}

fn span_for(p: &Problem, kernel: &(i64, Vec<f64>)) -> (usize, usize) {
    let lo = kernel.0;
    let hi = kernel.0 + kernel.1.len() as i64 - 1;
    let a = (p.window[0] as i64 - hi).max(0) as usize;
    let b = ((p.window[1] as i64 - lo).max(0) as usize).min(p.bins);
    (a, b.max(a))
}

/// Instrument step: Levenberg–Marquardt on the Fisher scoring matrix over (ln K, ln b,
/// jitter) with the geometry fixed, forward-difference Jacobians of μ. Returns the
/// inverse Fisher matrix at the end (for the uncertainties).
fn instrument_step(
    p: &Problem,
    hf: &HeightField,
    inst: &mut Instrument,
    jitter: &mut Option<JitterModel>,
    s: &FitSettings,
    iterations: usize,
) -> Option<Vec<Vec<f64>>> {
    // τ over the widest span any kernel of the step can need: up to 10 ns of tail.
    let wide = (
        -((4000.0 * nlos_core::M_PER_PS / p.bin_m).ceil() as i64),
        vec![0.0; ((14000.0 * nlos_core::M_PER_PS / p.bin_m).ceil() as usize).max(1)],
    );
    let span = span_for(p, &wide);
    let tau = render_tau(p, hf, s.material, inst.t0_m, span);
    let base = *jitter;
    let fit_j = s.fit_jitter && base.is_some();
    let mut x = InstParams {
        ln_scale: inst.scale.max(1e-300).ln(),
        ln_bias: inst.bias.max(1e-12).ln(),
        jit: base.map_or([0.0; 4], |j| {
            [
                j.sigma_ps.ln(),
                j.gamma.max(1e-6).ln(),
                j.kappa0_ps.ln(),
                j.kappa1.ln(),
            ]
        }),
    };
    let nparam = 1 + usize::from(s.fit_bias) + if fit_j { 4 } else { 0 };
    let build = |x: &InstParams| -> Instrument {
        let j = base.map(|b| jitter_from(&b, &x.jit));
        Instrument::new(
            x.ln_scale.exp(),
            inst.t0_m,
            x.ln_bias.exp(),
            if fit_j { j.as_ref() } else { base.as_ref() },
            p.bin_m,
        )
    };
    let get = |x: &InstParams, i: usize| -> f64 {
        match i {
            0 => x.ln_scale,
            1 if s.fit_bias => x.ln_bias,
            _ => x.jit[i - 1 - usize::from(s.fit_bias)],
        }
    };
    let set = |x: &mut InstParams, i: usize, v: f64| match i {
        0 => x.ln_scale = v,
        1 if s.fit_bias => x.ln_bias = v,
        _ => x.jit[i - 1 - usize::from(s.fit_bias)] = v,
    };
    let nll_of = |mu: &[Vec<f64>]| -> f64 {
        mu.par_iter()
            .enumerate()
            .map(|(k, m)| {
                let y = &p.counts[k * p.bins + p.window[0]..k * p.bins + p.window[1]];
                m.iter()
                    .zip(y)
                    .map(|(&m, &y)| {
                        let m = m.max(MU_FLOOR);
                        m - y * m.ln()
                    })
                    .sum::<f64>()
            })
            .collect::<Vec<f64>>()
            .iter()
            .sum()
    };
    let mut damping = 1e-3;
    let mut cur_inst = build(&x);
    let mut mu = window_mu(p, &tau, span, &cur_inst);
    let mut f = nll_of(&mu);
    let mut cov = None;
    for _ in 0..iterations.max(1) {
        // Jacobian columns by forward differences.
        let mut cols: Vec<Vec<Vec<f64>>> = Vec::with_capacity(nparam);
        let mut hs = Vec::with_capacity(nparam);
        for i in 0..nparam {
            let h = 1e-4;
            let mut xp = x;
            set(&mut xp, i, get(&x, i) + h);
            cols.push(window_mu(p, &tau, span, &build(&xp)));
            hs.push(h);
        }
        // Fisher J^T W J and score J^T W (y − μ), W = 1/μ.
        let mut fim = vec![vec![0.0; nparam]; nparam];
        let mut score = vec![0.0; nparam];
        for k in 0..mu.len() {
            let y = &p.counts[k * p.bins + p.window[0]..k * p.bins + p.window[1]];
            for t in 0..mu[k].len() {
                let m = mu[k][t].max(MU_FLOOR);
                let wgt = 1.0 / m.max(0.01);
                let jrow: Vec<f64> = (0..nparam)
                    .map(|i| (cols[i][k][t] - mu[k][t]) / hs[i])
                    .collect();
                for a in 0..nparam {
                    score[a] += jrow[a] * (y[t] - m) / m;
                    for b in 0..=a {
                        fim[a][b] += jrow[a] * jrow[b] * wgt;
                    }
                }
            }
        }
        for a in 0..nparam {
            for b in 0..a {
                fim[b][a] = fim[a][b];
            }
        }
        cov = invert(&fim);
        let mut improved = false;
        for _ in 0..8 {
            let mut a = fim.clone();
            let mean_diag = (0..nparam).map(|i| fim[i][i]).sum::<f64>() / nparam as f64;
            for (i, row) in a.iter_mut().enumerate() {
                row[i] = row[i] * (1.0 + damping) + 1e-6 * mean_diag;
            }
            let Some(ainv) = invert(&a) else {
                damping *= 10.0;
                continue;
            };
            let mut xn = x;
            for i in 0..nparam {
                let step: f64 = (0..nparam).map(|j| ainv[i][j] * score[j]).sum();
                set(&mut xn, i, get(&x, i) + step.clamp(-2.0, 2.0));
            }
            clamp_params(&mut xn, p.bin_m);
            let ni = build(&xn);
            let mun = window_mu(p, &tau, span, &ni);
            let fnew = nll_of(&mun);
            if fnew.is_finite() && fnew < f {
                x = xn;
                cur_inst = ni;
                mu = mun;
                let done = f - fnew < 1e-6 * f.abs().max(1.0);
                f = fnew;
                damping = (damping * 0.3).max(1e-9);
                improved = true;
                if done {
                    break;
                }
                break;
            }
            damping *= 10.0;
        }
        if !improved {
            break;
        }
    }
    *inst = Instrument {
        t0_m: inst.t0_m,
        ..cur_inst
    };
    if fit_j {
        *jitter = base.map(|b| jitter_from(&b, &x.jit));
    }
    cov
}

/// Small dense inverse (Gauss–Jordan with partial pivoting); None when singular.
fn invert(a: &[Vec<f64>]) -> Option<Vec<Vec<f64>>> {
    let n = a.len();
    let mut m: Vec<Vec<f64>> = a
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let mut row = r.clone();
            row.extend((0..n).map(|j| f64::from(u8::from(i == j))));
            row
        })
        .collect();
    for c in 0..n {
        let piv = (c..n).max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))?;
        if m[piv][c].abs() < 1e-300 {
            return None;
        }
        m.swap(c, piv);
        let d = m[c][c];
        m[c].iter_mut().for_each(|v| *v /= d);
        for r in 0..n {
            if r != c {
                let f = m[r][c];
                if f != 0.0 {
                    for j in 0..2 * n {
                        m[r][j] -= f * m[c][j];
                    }
                }
            }
        }
    }
    Some(m.into_iter().map(|r| r[n..].to_vec()).collect())
}

/// Goodness of fit of the current model on the window.
fn goodness(
    p: &Problem,
    hf: &HeightField,
    m: SurfaceMaterial,
    inst: &Instrument,
    nparam: usize,
) -> (f64, f64, f64, f64) {
    let span = span_for(p, &inst.kernel);
    let tau = render_tau(p, hf, m, inst.t0_m, span);
    let mu = window_mu(p, &tau, span, inst);
    let mut chi2 = 0.0;
    let mut nbins = 0usize;
    let mut dev = 0.0;
    let mut edev = 0.0;
    for (k, mk) in mu.iter().enumerate() {
        let y = &p.counts[k * p.bins + p.window[0]..k * p.bins + p.window[1]];
        for (&m, &yv) in mk.iter().zip(y) {
            let m = m.max(MU_FLOOR);
            dev += 2.0 * (if yv > 0.0 { yv * (yv / m).ln() } else { 0.0 } - (yv - m));
            edev += expected_deviance(m);
            if m >= 1.0 {
                chi2 += (yv - m).powi(2) / m;
                nbins += 1;
            }
        }
    }
    let dof = (nbins as f64 - nparam as f64).max(1.0);
    (chi2 / dof, dof, dev, edev)
}

/// Fits the height field `init` and the instrument to the counts of `p`.
///
/// `jitter` is the starting timing response (None: a Dirac response, not fitted).
/// `progress(done, total)` counts L-BFGS iterations over the whole schedule; `log` gets
/// one line per iteration.
pub fn fit_surface(
    p: &Problem,
    init: &HeightField,
    inst0: &Instrument,
    jitter: Option<JitterModel>,
    s: &FitSettings,
    progress: &(dyn Fn(u64, u64) + Sync),
    log: &mut dyn FnMut(&IterLog),
) -> Result<FitResult, FitError> {
    if s.resolution[0] == 0 || s.resolution[1] == 0 || s.levels == 0 {
        return Err(FitError::Param {
            name: "resolution",
            why: format!(
                "{:?} cells over {} levels: need at least one",
                s.resolution, s.levels
            ),
        });
    }
    let sat = saturated_nll(p);
    let mut inst = inst0.clone();
    let mut jit = jitter;
    let mut hf = init.clone();
    let mut history = Vec::new();
    let mut total_iter = 0usize;
    let lambdas: Vec<f64> = match s.lambda {
        LambdaChoice::Fixed(l) => vec![l],
        LambdaChoice::Discrepancy => vec![1e2, 1e1, 1e0, 1e-1, 1e-2],
    };
    let budget = (s.levels * s.rounds * s.iterations + lambdas.len() * s.iterations) as u64;
    let mut chosen = lambdas[0];
    let mut cur_bin_m = p.bin_m;
    for level in 0..s.levels {
        let shrink = 1usize << (s.levels - 1 - level);
        let nx = (s.resolution[0] / shrink).max(1);
        let ny = (s.resolution[1] / shrink).max(1);
        hf = resample(&hf, nx, ny);
        let lam = lambdas[0];
        // Coarse levels see bins `shrink` times wider (while the window keeps 64 bins):
        // a smoother likelihood in depth, and cheaper.
        let mut tf = 1;
        while tf < shrink && (p.window[1] - p.window[0]) / (2 * tf) >= 64 {
            tf *= 2;
        }
        let pl = p.pooled_time(tf);
        let p = &pl;
        let sat = saturated_nll(p);
        inst = rebin(&inst, jit.as_ref(), cur_bin_m, p.bin_m);
        cur_bin_m = p.bin_m;
        for round in 0..s.rounds {
            let mut lg = |i: usize, f: f64, st: f64| {
                total_iter += 1;
                progress(total_iter as u64, budget);
                let line = IterLog {
                    level,
                    round,
                    iteration: i,
                    objective: f,
                    deviance_ratio: f64::NAN,
                    step: st,
                    lambda: lam,
                };
                log(&line);
                history.push(line);
            };
            let (its, stop) =
                geometry_step(p, &mut hf, &mut inst, s, lam, sat, s.iterations, &mut lg);
            if std::env::var_os("NLOS_FIT_DEBUG").is_some() {
                eprintln!("level {level} round {round}: {its} iterations, {stop:?}");
            }
            instrument_step(p, &hf, &mut inst, &mut jit, s, 5);
        }
    }
    inst = rebin(&inst, jit.as_ref(), cur_bin_m, p.bin_m);
    // λ path at the finest level (warm starts): stop at the first λ whose deviance
    // reaches its expectation.
    let mut best: Option<(HeightField, Instrument, Option<JitterModel>, f64)> = None;
    for (li, &lam) in lambdas.iter().enumerate() {
        if li > 0 || lambdas.len() == 1 {
            let mut lg = |i: usize, f: f64, st: f64| {
                total_iter += 1;
                progress(total_iter as u64, budget);
                let line = IterLog {
                    level: s.levels,
                    round: li,
                    iteration: i,
                    objective: f,
                    deviance_ratio: f64::NAN,
                    step: st,
                    lambda: lam,
                };
                log(&line);
                history.push(line);
            };
            geometry_step(p, &mut hf, &mut inst, s, lam, sat, s.iterations, &mut lg);
            instrument_step(p, &hf, &mut inst, &mut jit, s, 5);
        }
        let (_, _, dev, edev) = goodness(p, &hf, s.material, &inst, 0);
        chosen = lam;
        best = Some((hf.clone(), inst.clone(), jit, lam));
        if dev <= edev + 2.0 * (2.0 * edev).sqrt() {
            break;
        }
    }
    if let Some((h, i, j, l)) = best {
        hf = h;
        inst = i;
        jit = j;
        chosen = l;
    }
    let cov = instrument_step(p, &hf, &mut inst, &mut jit, s, 1);
    let nparam =
        hf.n_nodes() + hf.n_cells() + 2 + usize::from(s.fit_t0) + if s.fit_jitter { 4 } else { 0 };
    let (chi2, dof, dev, edev) = goodness(p, &hf, s.material, &inst, nparam);
    let sd = |i: usize| cov.as_ref().and_then(|c| c.get(i).map(|r| r[i].sqrt()));
    let bound = on_bound(&inst, jit.as_ref(), s, p.bin_m);
    let fitted = FittedInstrument {
        scale: inst.scale,
        t0_m: inst.t0_m,
        bias: inst.bias,
        jitter: jit,
        sigma_scale: sd(0).map(|v| v * inst.scale),
        sigma_t0_m: None,
        sigma_bias: if s.fit_bias && !bound.iter().any(|b| b == "bias_per_bin") {
            sd(1).map(|v| v * inst.bias)
        } else {
            None
        },
        sigma_jitter: None,
        on_bound: bound,
    };
    Ok(FitResult {
        field: hf,
        instrument: fitted,
        chi2_per_dof: chi2,
        dof,
        deviance: dev,
        expected_deviance: edev,
        deviance_ratio: dev / edev.max(1e-300),
        lambda: chosen,
        iterations: total_iter,
        log: history,
    })
}

/// The fitted instrument parameters that ended on a bound of their range (within 1 % of
/// it, 0.01 in ln): the background at its floor, the timing response's σ, tail weight γ, κ0 or κ1 at
/// [`jitter_bounds`] (γ at 10⁻⁶ is "no tail").
fn on_bound(
    inst: &Instrument,
    jit: Option<&JitterModel>,
    s: &FitSettings,
    bin_m: f64,
) -> Vec<String> {
    let mut out = Vec::new();
    let near = |v: f64, b: f64| (v - b).abs() <= 1e-2;
    if s.fit_bias && near(inst.bias.max(1e-300).ln(), 1e-12f64.ln()) {
        out.push("bias_per_bin".to_string());
    }
    if let (true, Some(j)) = (s.fit_jitter, jit) {
        let v = [j.sigma_ps, j.gamma, j.kappa0_ps, j.kappa1].map(|x| x.max(1e-300).ln());
        for ((name, v), (lo, hi)) in [
            "jitter.sigma_ps",
            "jitter.gamma",
            "jitter.kappa0_ps",
            "jitter.kappa1",
        ]
        .into_iter()
        .zip(v)
        .zip(jitter_bounds(bin_m))
        {
            if near(v, lo) || near(v, hi) {
                out.push(name.to_string());
            }
        }
    }
    out
}

/// The instrument for bins of `to_bin_m` from one for bins of `from_bin_m`: the
/// background per bin scales with the bin, the timing response is binned anew.
fn rebin(
    inst: &Instrument,
    jit: Option<&JitterModel>,
    from_bin_m: f64,
    to_bin_m: f64,
) -> Instrument {
    if from_bin_m == to_bin_m {
        return inst.clone();
    }
    Instrument::new(
        inst.scale,
        inst.t0_m,
        inst.bias * to_bin_m / from_bin_m,
        jit,
        to_bin_m,
    )
}

/// The height field on `nx × ny` cells over the same domain: depths bilinear in the old
/// nodes, albedos from the old cell holding each new cell's centre.
pub fn resample(hf: &HeightField, nx: usize, ny: usize) -> HeightField {
    if nx == hf.nx && ny == hf.ny {
        return hf.clone();
    }
    let (w, h) = (hf.nx as f64 * hf.dx, hf.ny as f64 * hf.dy);
    let (dx, dy) = (w / nx as f64, h / ny as f64);
    let mut out = HeightField::flat(hf.frame, nx, ny, hf.x0, hf.y0, dx, dy, 0.0, 0.0);
    let depth_at = |x: f64, y: f64| -> f64 {
        let fx = ((x - hf.x0) / hf.dx).clamp(0.0, hf.nx as f64);
        let fy = ((y - hf.y0) / hf.dy).clamp(0.0, hf.ny as f64);
        let (i, j) = (
            (fx.floor() as usize).min(hf.nx.saturating_sub(1)),
            (fy.floor() as usize).min(hf.ny.saturating_sub(1)),
        );
        let (tx, ty) = (fx - i as f64, fy - j as f64);
        let z = |a: usize, b: usize| hf.depth[hf.node(a.min(hf.nx), b.min(hf.ny))];
        (1.0 - tx) * (1.0 - ty) * z(i, j)
            + tx * (1.0 - ty) * z(i + 1, j)
            + (1.0 - tx) * ty * z(i, j + 1)
            + tx * ty * z(i + 1, j + 1)
    };
    for i in 0..=nx {
        for j in 0..=ny {
            let n = out.node(i, j);
            out.depth[n] = depth_at(hf.x0 + i as f64 * dx, hf.y0 + j as f64 * dy);
        }
    }
    for i in 0..nx {
        for j in 0..ny {
            let (x, y) = (hf.x0 + (i as f64 + 0.5) * dx, hf.y0 + (j as f64 + 0.5) * dy);
            let oi = (((x - hf.x0) / hf.dx) as usize).min(hf.nx - 1);
            let oj = (((y - hf.y0) / hf.dy) as usize).min(hf.ny - 1);
            out.albedo[i * ny + j] = hf.albedo[oi * hf.ny + oj];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regulariser_gradient_matches_finite_differences() {
        let frame = crate::WallFrame {
            origin: glam::DVec3::ZERO,
            u: glam::DVec3::X,
            v: glam::DVec3::Y,
            n: glam::DVec3::Z,
        };
        let mut hf = HeightField::flat(frame, 5, 4, 0.0, 0.0, 0.1, 0.1, 0.5, 0.5);
        for (i, z) in hf.depth.iter_mut().enumerate() {
            *z += 0.003 * ((i * 7) % 5) as f64;
        }
        for (i, a) in hf.albedo.iter_mut().enumerate() {
            *a = 0.2 + 0.1 * ((i * 3) % 7) as f64;
        }
        let (lam, zu, abar) = (0.7, 0.002, 0.4);
        let mut gz = vec![0.0; hf.n_nodes()];
        let mut ga = vec![0.0; hf.n_cells()];
        regulariser(&hf, lam, zu, abar, &mut gz, &mut ga);
        let val = |h: &HeightField| {
            let mut a = vec![0.0; h.n_nodes()];
            let mut b = vec![0.0; h.n_cells()];
            regulariser(h, lam, zu, abar, &mut a, &mut b)
        };
        // Central differences in every depth and every albedo.
        let fd = |f: &dyn Fn(&mut HeightField, f64)| {
            let (mut p, mut m) = (hf.clone(), hf.clone());
            f(&mut p, 1e-7);
            f(&mut m, -1e-7);
            (val(&p) - val(&m)) / 2e-7
        };
        let close = |fd: f64, g: f64| (fd - g).abs() < 1e-4 * fd.abs().max(1.0);
        for n in 0..hf.n_nodes() {
            let d = fd(&|h, e| h.depth[n] += e);
            assert!(close(d, gz[n]), "z{n}: {} vs {d}", gz[n]);
        }
        for c in 0..hf.n_cells() {
            let d = fd(&|h, e| h.albedo[c] += e);
            assert!(close(d, ga[c]), "a{c}: {} vs {d}", ga[c]);
        }
    }
}
