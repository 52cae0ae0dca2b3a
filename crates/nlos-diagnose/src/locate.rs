//! Where a fitted model and the measurement disagree: Poisson deviance per scan point
//! and per time window, each standardised by its exact mean and variance under the
//! model, flagged against the max-statistic of a parametric bootstrap so that the
//! family-wise false-alarm rate over all regions is α.

use crate::Problem;
use nlos_core::numerics::poisson_deviance_term;
use rand_distr::{Distribution, Poisson};
use rayon::prelude::*;
use serde::Serialize;

/// Random-stream domain of the bootstrap draws ("DIAB").
const DOMAIN_BOOTSTRAP: u64 = 0x4449_4142;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocateOptions {
    /// Time windows the bins are split into (each summed over every scan point).
    pub windows: usize,
    /// Parametric bootstrap draws for the max-statistic threshold.
    pub bootstrap: usize,
    /// Family-wise false-alarm rate over all regions.
    pub alpha: f64,
    pub seed: u64,
}

impl Default for LocateOptions {
    fn default() -> Self {
        Self {
            windows: 16,
            bootstrap: 400,
            alpha: 0.01,
            seed: 0,
        }
    }
}

/// One time window (summed over every scan point).
#[derive(Debug, Clone, Serialize)]
pub struct TimeWindow {
    pub first_bin: usize,
    pub end_bin: usize,
    pub start_ps: f64,
    pub end_ps: f64,
    pub deviance: f64,
    /// Mean of the deviance under the model.
    pub expected: f64,
    pub z: f64,
    pub flagged: bool,
}

/// Result of [`locate`].
#[derive(Debug, Clone, Serialize)]
pub struct Location {
    /// z above which a region is flagged (the (1−α) quantile of the bootstrap maximum).
    pub threshold_z: f64,
    pub alpha: f64,
    pub bootstrap: usize,
    pub deviance: f64,
    /// Per scan point (transient): deviance, its model mean, and z = (D − E)/√Var.
    pub point_deviance: Vec<f64>,
    pub point_expected: Vec<f64>,
    pub point_z: Vec<f64>,
    pub flagged_points: Vec<usize>,
    pub windows: Vec<TimeWindow>,
    /// Merged flagged windows, in ps of the capture's time axis.
    pub flagged_time_ranges_ps: Vec<[f64; 2]>,
}

impl Location {
    pub fn any_flagged(&self) -> bool {
        !self.flagged_points.is_empty() || self.windows.iter().any(|w| w.flagged)
    }
}

/// ln(m!) (exact below 20, Stirling's series above).
fn ln_factorial(m: u64) -> f64 {
    if m < 20 {
        (1..=m).map(|i| (i as f64).ln()).sum()
    } else {
        let x = m as f64;
        x * x.ln() - x + 0.5 * (2.0 * std::f64::consts::PI * x).ln() + 1.0 / (12.0 * x)
            - 1.0 / (360.0 * x * x * x)
    }
}

/// Exact mean and variance of d(Y; μ) for Y ~ Pois(μ), by summing the pmf over
/// μ ± 12√μ (asymptotic 1 + 1/(6μ) and 2 beyond μ = 10⁵).
pub fn deviance_moments(mu: f64) -> (f64, f64) {
    if mu > 1e5 {
        return (1.0 + 1.0 / (6.0 * mu), 2.0);
    }
    let sd = mu.sqrt();
    let lo = (mu - 12.0 * sd - 5.0).floor().max(0.0) as u64;
    let hi = (mu + 12.0 * sd + 15.0).ceil() as u64;
    let mode = mu.floor() as u64;
    let p_mode = (mode as f64 * mu.ln() - mu - ln_factorial(mode)).exp();
    let (mut s1, mut s2) = (0.0, 0.0);
    let mut add = |y: u64, p: f64| {
        let d = poisson_deviance_term(y as f64, mu);
        s1 += p * d;
        s2 += p * d * d;
    };
    let mut p = p_mode;
    for y in mode..=hi {
        add(y, p);
        p *= mu / (y + 1) as f64;
    }
    let mut p = p_mode;
    let mut y = mode;
    while y > lo {
        p *= y as f64 / mu;
        y -= 1;
        add(y, p);
    }
    (s1, (s2 - s1 * s1).max(1e-300))
}

struct Regions {
    /// Region index of every bin for the two families: point = k, window = n + w.
    window_of_bin: Vec<usize>,
    windows: Vec<(usize, usize)>,
}

fn regions(p: &Problem, windows: usize) -> Regions {
    let w = windows.clamp(1, p.bins);
    let edges: Vec<usize> = (0..=w).map(|i| i * p.bins / w).collect();
    let windows: Vec<(usize, usize)> = edges.windows(2).map(|e| (e[0], e[1])).collect();
    let mut window_of_bin = vec![0; p.bins];
    for (i, &(a, b)) in windows.iter().enumerate() {
        window_of_bin[a..b].iter_mut().for_each(|v| *v = i);
    }
    Regions {
        window_of_bin,
        windows,
    }
}

/// Deviance sums per point and per window of counts `y` against `mu`.
fn region_sums(p: &Problem, reg: &Regions, y: &[f64], mu: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let per_point: Vec<Vec<f64>> = y
        .par_chunks(p.bins)
        .zip(mu.par_chunks(p.bins))
        .map(|(yr, mr)| {
            let mut win = vec![0.0; reg.windows.len() + 1];
            for (t, (&y, &m)) in yr.iter().zip(mr).enumerate() {
                let d = poisson_deviance_term(y, m);
                win[reg.window_of_bin[t]] += d;
                win[reg.windows.len()] += d;
            }
            win
        })
        .collect();
    let nw = reg.windows.len();
    let points = per_point.iter().map(|r| r[nw]).collect();
    let mut wins = vec![0.0; nw];
    for r in &per_point {
        wins.iter_mut().zip(r).for_each(|(a, b)| *a += b);
    }
    (points, wins)
}

/// Locates where counts `p.y` depart from the expectation `mu` (the fitted model).
/// `progress(done, total)` counts bootstrap draws.
pub fn locate(
    p: &Problem,
    mu: &[f64],
    opts: &LocateOptions,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Location {
    let reg = regions(p, opts.windows);
    let nw = reg.windows.len();
    // Exact moments per bin, summed per region.
    let moments: Vec<(f64, f64)> = mu.par_iter().map(|&m| deviance_moments(m)).collect();
    let (mut pe, mut pv) = (vec![0.0; p.n], vec![0.0; p.n]);
    let (mut we, mut wv) = (vec![0.0; nw], vec![0.0; nw]);
    for (i, &(e, v)) in moments.iter().enumerate() {
        let (k, t) = (i / p.bins, i % p.bins);
        pe[k] += e;
        pv[k] += v;
        let w = reg.window_of_bin[t];
        we[w] += e;
        wv[w] += v;
    }
    let z_of = |d: &[f64], e: &[f64], v: &[f64]| -> Vec<f64> {
        d.iter()
            .zip(e.iter().zip(v))
            .map(|(d, (e, v))| (d - e) / v.sqrt())
            .collect()
    };
    let max_z = |y: &[f64]| -> f64 {
        let (dp, dw) = region_sums(p, &reg, y, mu);
        z_of(&dp, &pe, &pv)
            .into_iter()
            .chain(z_of(&dw, &we, &wv))
            .fold(f64::NEG_INFINITY, f64::max)
    };
    // Parametric bootstrap of the maximum z over all regions.
    let total = opts.bootstrap.max(1) as u64;
    let done = std::sync::atomic::AtomicU64::new(0);
    let mut maxima: Vec<f64> = (0..opts.bootstrap.max(1))
        .map(|b| {
            let ystar: Vec<f64> = mu
                .par_chunks(p.bins)
                .enumerate()
                .flat_map_iter(|(k, row)| {
                    let id = (b as u64) << 32 | k as u64;
                    let mut r = nlos_core::rng::stream(opts.seed, DOMAIN_BOOTSTRAP, id);
                    row.iter()
                        .map(|&m| Poisson::new(m).map(|d| d.sample(&mut r)).unwrap_or(0.0))
                        .collect::<Vec<f64>>()
                })
                .collect();
            let m = max_z(&ystar);
            let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress(d, total);
            m
        })
        .collect();
    maxima.sort_by(f64::total_cmp);
    let q = ((1.0 - opts.alpha) * maxima.len() as f64).ceil() as usize;
    let threshold_z = maxima[q.clamp(1, maxima.len()) - 1];

    let (dp, dw) = region_sums(p, &reg, &p.y, mu);
    let point_z = z_of(&dp, &pe, &pv);
    let window_z = z_of(&dw, &we, &wv);
    let flagged_points = (0..p.n).filter(|&k| point_z[k] > threshold_z).collect();
    let windows: Vec<TimeWindow> = reg
        .windows
        .iter()
        .enumerate()
        .map(|(i, &(a, b))| TimeWindow {
            first_bin: a,
            end_bin: b,
            start_ps: p.t_start_ps + a as f64 * p.bin_ps,
            end_ps: p.t_start_ps + b as f64 * p.bin_ps,
            deviance: dw[i],
            expected: we[i],
            z: window_z[i],
            flagged: window_z[i] > threshold_z,
        })
        .collect();
    let mut ranges: Vec<[f64; 2]> = Vec::new();
    for w in windows.iter().filter(|w| w.flagged) {
        match ranges.last_mut() {
            Some(r) if (r[1] - w.start_ps).abs() < 1e-9 => r[1] = w.end_ps,
            _ => ranges.push([w.start_ps, w.end_ps]),
        }
    }
    Location {
        threshold_z,
        alpha: opts.alpha,
        bootstrap: maxima.len(),
        deviance: dp.iter().sum(),
        point_deviance: dp,
        point_expected: pe,
        point_z,
        flagged_points,
        windows,
        flagged_time_ranges_ps: ranges,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deviance_moments_match_a_direct_sum_and_the_chi2_limit() {
        for &mu in &[0.01, 0.3, 1.0, 4.5, 30.0, 700.0] {
            let (e, v) = deviance_moments(mu);
            // Direct sum with the pmf from lgamma-free recursion from y = 0.
            let (mut p, mut s1, mut s2) = ((-mu).exp(), 0.0, 0.0);
            for y in 0..5000u64 {
                let d = poisson_deviance_term(y as f64, mu);
                s1 += p * d;
                s2 += p * d * d;
                p *= mu / (y + 1) as f64;
            }
            if mu < 600.0 {
                assert!((e - s1).abs() < 1e-9 * (1.0 + s1), "mu {mu}: {e} vs {s1}");
                assert!((v - (s2 - s1 * s1)).abs() < 1e-7 * (1.0 + s2), "mu {mu}");
            }
            if mu > 20.0 {
                // Large μ: the deviance tends to χ²₁ (mean 1 + 1/(6μ), variance 2).
                assert!((e - 1.0 - 1.0 / (6.0 * mu)).abs() < 2e-3, "mu {mu}: {e}");
                assert!((v - 2.0).abs() < 0.1, "mu {mu}: {v}");
            }
        }
    }
}
