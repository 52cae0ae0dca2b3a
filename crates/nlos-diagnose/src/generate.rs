//! The concealed-effect generator: puts one or more effects with (optionally random)
//! parameters on a rendered expectation and draws Poisson counts (Eq. S18). The
//! diagnoser then sees only these counts and the nominal expectation.

use crate::effects::{predict, Effect};
use crate::Problem;
use rand::RngExt;
use rand_distr::{Distribution, Poisson};
use rayon::prelude::*;

/// Random-stream domains ("DIAG", "DIAR").
const DOMAIN_COUNTS: u64 = 0x4449_4147;
const DOMAIN_PARAMS: u64 = 0x4449_4152;

/// One concealed effect and its natural parameters (see [`Effect::params`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Injection {
    pub effect: Effect,
    pub params: Vec<f64>,
}

/// Poisson counts with expectation `mu` (rows of `bins`), one stream per transient.
pub fn sample_counts(mu: &[f64], bins: usize, seed: u64) -> Vec<f64> {
    mu.par_chunks(bins)
        .enumerate()
        .flat_map_iter(|(k, row)| {
            let mut r = nlos_core::rng::stream(seed, DOMAIN_COUNTS, k as u64);
            row.iter()
                .map(|&m| Poisson::new(m).map(|d| d.sample(&mut r)).unwrap_or(0.0))
                .collect::<Vec<f64>>()
        })
        .collect()
}

/// The expectation of `p.base × scale` with `injections` applied (no noise).
pub fn expectation(p: &Problem, scale: f64, injections: &[Injection]) -> Vec<f64> {
    let mut effects = vec![Effect::Scale];
    let mut theta = vec![scale];
    for inj in injections {
        effects.push(inj.effect);
        theta.extend(&inj.params);
    }
    predict(p, &effects, &theta)
}

/// Counts drawn from [`expectation`] with `seed`.
pub fn conceal(p: &Problem, scale: f64, injections: &[Injection], seed: u64) -> Vec<f64> {
    sample_counts(&expectation(p, scale, injections), p.bins, seed)
}

/// Random parameters for `effect` on `p` at `scale` (already multiplying `p.base`):
/// clearly present but realistic magnitudes, drawn from `(seed, id)`.
pub fn random_params(effect: Effect, p: &Problem, scale: f64, seed: u64, id: u64) -> Vec<f64> {
    let mut r = nlos_core::rng::stream(seed, DOMAIN_PARAMS, id);
    let b = p.bin_ps;
    let mut u = |lo: f64, hi: f64| lo + (hi - lo) * r.random::<f64>();
    match effect {
        Effect::Scale => vec![scale],
        Effect::TimeZero => {
            let s = if u(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
            vec![s * u(1.0, 5.0) * b]
        }
        Effect::PointDelay => vec![u(-3.0, 3.0) * b, u(-3.0, 3.0) * b],
        Effect::Gain => vec![
            u(-0.3, 0.3),
            u(-0.3, 0.3),
            u(-0.3, 0.3),
            u(-0.3, 0.3),
            u(-0.2, 0.2),
        ],
        Effect::TimingResponse => vec![u(1.0, 3.0) * b, u(0.1, 0.3), u(4.0, 15.0) * b],
        Effect::MeasuredResponse => vec![],
        Effect::Bias => {
            // Relative to the mean signal per bin.
            let mean = p.base.iter().sum::<f64>() * scale / p.base.len() as f64;
            vec![u(0.05, 0.3) * mean]
        }
        Effect::PileUp => {
            let m = p
                .base
                .chunks_exact(p.bins)
                .map(|r| r.iter().sum::<f64>() * scale)
                .fold(0.0, f64::max);
            vec![u(0.05, 0.3) / m.max(1e-12)]
        }
        Effect::Afterpulsing => vec![u(0.02, 0.08), u(5.0, 30.0) * b],
        Effect::WallPose => {
            let mut sign = || if u(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
            let (a, b2, c) = (sign(), sign(), sign());
            vec![a * u(1.5, 6.0), b2 * u(1.5, 6.0), c * u(1.0, 4.0)]
        }
        Effect::Occluder => {
            // A disk of about one cell on a cell that carries a tenth of the brightest
            // cell's signal or more.
            let Some(g) = p.geometry.as_ref() else {
                return vec![0.0, 0.0, 0.1];
            };
            let total: Vec<f64> = g.cells.iter().map(|c| c.mu.iter().sum()).collect();
            let top = total.iter().copied().fold(0.0, f64::max);
            let bright: Vec<usize> = (0..total.len())
                .filter(|&i| total[i] >= 0.1 * top)
                .collect();
            let i = bright[((u(0.0, 1.0) * bright.len() as f64) as usize).min(bright.len() - 1)];
            let s = g.cell_size_m;
            let c = g.cells[i].wall_uv;
            vec![
                c[0] + u(-0.3, 0.3) * s,
                c[1] + u(-0.3, 0.3) * s,
                u(0.8, 1.5) * s,
            ]
        }
        Effect::NonLambertian => vec![u(0.1, 0.4), u(5f64.ln(), 50f64.ln()).exp()],
        Effect::InterReflection => vec![u(0.5, 1.5)],
    }
}

/// Injections of `effects` with [`random_params`], the i-th drawn from `(seed, id0 + i)`.
pub fn random_injections(
    effects: &[Effect],
    p: &Problem,
    scale: f64,
    seed: u64,
    id0: u64,
) -> Vec<Injection> {
    effects
        .iter()
        .enumerate()
        .map(|(i, &effect)| Injection {
            effect,
            params: random_params(effect, p, scale, seed, id0 + i as u64),
        })
        .collect()
}
