//! Limited-memory BFGS (Nocedal & Wright, Alg. 7.4/7.5) with a backtracking Armijo line
//! search: the quasi-Newton solver of the surface fit.

/// The largest change of any variable in one step: the fit's variables are scaled so
/// that one unit is one bin of path (depths, t0) or a factor e (albedo, background).
pub const MAX_MOVE: f64 = 8.0;

/// Why the iteration stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// The relative decrease of the objective over the last step fell below the tolerance.
    Converged,
    /// The iteration limit.
    Iterations,
    /// No step along the search direction decreased the objective.
    LineSearch,
}

/// The result of [`minimise`].
#[derive(Debug, Clone)]
pub struct Outcome {
    pub x: Vec<f64>,
    pub f: f64,
    pub iterations: usize,
    pub evaluations: usize,
    pub stop: Stop,
}

/// Minimises `f` (returning the value and, when asked, the gradient) from `x0`.
/// `log(iteration, f, step)` is called after each accepted step.
pub fn minimise(
    x0: Vec<f64>,
    fg: impl FnMut(&[f64], bool) -> (f64, Vec<f64>),
    max_iter: usize,
    rel_tol: f64,
    memory: usize,
    log: impl FnMut(usize, f64, f64),
) -> Outcome {
    minimise_preconditioned(x0, fg, None, max_iter, rel_tol, memory, log)
}

/// [`minimise`] with a diagonal estimate of the Hessian (positive entries) as the
/// initial inverse-Hessian H₀ = diag(1/d), scaled by sᵀy / yᵀH₀y after the first step.
pub fn minimise_preconditioned(
    x0: Vec<f64>,
    mut fg: impl FnMut(&[f64], bool) -> (f64, Vec<f64>),
    diag: Option<&[f64]>,
    max_iter: usize,
    rel_tol: f64,
    memory: usize,
    mut log: impl FnMut(usize, f64, f64),
) -> Outcome {
    let h0: Option<Vec<f64>> = diag.map(|d| {
        d.iter()
            .map(|v| {
                if *v > 0.0 && v.is_finite() {
                    1.0 / v
                } else {
                    0.0
                }
            })
            .collect()
    });
    let h0_max = h0
        .as_ref()
        .map_or(0.0, |h| h.iter().cloned().fold(0.0, f64::max));
    let h0: Option<Vec<f64>> = h0.map(|h| {
        h.into_iter()
            .map(|v| if v > 0.0 { v } else { h0_max.max(1e-300) })
            .collect()
    });
    let n = x0.len();
    let mut x = x0;
    let (mut f, mut g) = fg(&x, true);
    let mut evals = 1;
    let mut s_hist: Vec<Vec<f64>> = Vec::new();
    let mut y_hist: Vec<Vec<f64>> = Vec::new();
    let mut stop = Stop::Iterations;
    let mut it = 0;
    let mut small = 0;
    while it < max_iter {
        // Two-loop recursion: d = −H g.
        let mut q = g.clone();
        let m = s_hist.len();
        let mut alpha = vec![0.0; m];
        let mut rho = vec![0.0; m];
        for i in (0..m).rev() {
            rho[i] = 1.0 / dot(&y_hist[i], &s_hist[i]);
            alpha[i] = rho[i] * dot(&s_hist[i], &q);
            axpy(-alpha[i], &y_hist[i], &mut q);
        }
        match &h0 {
            Some(h) => {
                let gamma = if m > 0 {
                    let y = &y_hist[m - 1];
                    let yhy: f64 = y.iter().zip(h).map(|(a, b)| a * a * b).sum();
                    dot(&s_hist[m - 1], y) / yhy
                } else {
                    1.0
                };
                q.iter_mut().zip(h).for_each(|(v, hi)| *v *= gamma * hi);
            }
            None => {
                let gamma = if m > 0 {
                    dot(&s_hist[m - 1], &y_hist[m - 1]) / dot(&y_hist[m - 1], &y_hist[m - 1])
                } else {
                    // First step: a unit-length move in the scaled variables.
                    1.0 / norm(&g).max(1e-300)
                };
                q.iter_mut().for_each(|v| *v *= gamma);
            }
        }
        for i in 0..m {
            let b = rho[i] * dot(&y_hist[i], &q);
            axpy(alpha[i] - b, &s_hist[i], &mut q);
        }
        let mut d: Vec<f64> = q.iter().map(|v| -v).collect();
        let mut slope = dot(&g, &d);
        if slope.is_nan() || slope >= 0.0 {
            // Not a descent direction: restart from steepest descent.
            s_hist.clear();
            y_hist.clear();
            let gn = norm(&g).max(1e-300);
            d = g.iter().map(|v| -v / gn).collect();
            slope = dot(&g, &d);
        }
        // No variable moves more than `MAX_MOVE` in one step: the direction is clipped
        // component by component (a variable heading for a bound, such as the log-albedo
        // of an empty cell, must not scale every other step down with it).
        let clipped: Vec<f64> = d.iter().map(|v| v.clamp(-MAX_MOVE, MAX_MOVE)).collect();
        let cs = dot(&g, &clipped);
        if cs < 0.0 {
            d = clipped;
            slope = cs;
        } else {
            let big = d.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if big > MAX_MOVE {
                d.iter_mut().for_each(|v| *v *= MAX_MOVE / big);
                slope = dot(&g, &d);
            }
        }
        // Backtracking Armijo search.
        let mut t = 1.0;
        let mut accepted = None;
        for _ in 0..30 {
            let xt: Vec<f64> = x.iter().zip(&d).map(|(a, b)| a + t * b).collect();
            let (ft, _) = fg(&xt, false);
            evals += 1;
            if ft.is_finite() && ft <= f + 1e-4 * t * slope {
                accepted = Some((xt, ft));
                break;
            }
            t *= 0.3;
        }
        let Some((xn, fnew)) = accepted else {
            if s_hist.is_empty() {
                stop = Stop::LineSearch;
                break;
            }
            // The quasi-Newton model failed: forget it and retry from the preconditioned
            // steepest descent.
            s_hist.clear();
            y_hist.clear();
            continue;
        };
        let (_, gn) = fg(&xn, true);
        evals += 1;
        let s: Vec<f64> = xn.iter().zip(&x).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = gn.iter().zip(&g).map(|(a, b)| a - b).collect();
        if dot(&s, &y) > 1e-12 * norm(&s) * norm(&y) {
            s_hist.push(s);
            y_hist.push(y);
            if s_hist.len() > memory {
                s_hist.remove(0);
                y_hist.remove(0);
            }
        }
        let decrease = f - fnew;
        x = xn;
        g = gn;
        let f_old = f;
        f = fnew;
        it += 1;
        log(it, f, t * norm(&d));
        // Converged after three steps in a row that each gained less than the tolerance.
        if decrease <= rel_tol * f_old.abs().max(1.0) {
            small += 1;
            if small >= 3 {
                stop = Stop::Converged;
                break;
            }
        } else {
            small = 0;
        }
    }
    let _ = n;
    Outcome {
        x,
        f,
        iterations: it,
        evaluations: evals,
        stop,
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

fn axpy(a: f64, x: &[f64], y: &mut [f64]) {
    y.iter_mut().zip(x).for_each(|(yi, xi)| *yi += a * xi);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimises_the_rosenbrock_function() {
        let fg = |x: &[f64], _g: bool| {
            let (a, b) = (x[0], x[1]);
            let f = (1.0 - a).powi(2) + 100.0 * (b - a * a).powi(2);
            let g = vec![
                -2.0 * (1.0 - a) - 400.0 * a * (b - a * a),
                200.0 * (b - a * a),
            ];
            (f, g)
        };
        let o = minimise(vec![-1.2, 1.0], fg, 500, 0.0, 8, |_, _, _| {});
        assert!(
            (o.x[0] - 1.0).abs() < 1e-5 && (o.x[1] - 1.0).abs() < 1e-5,
            "{o:?}"
        );
    }
}
