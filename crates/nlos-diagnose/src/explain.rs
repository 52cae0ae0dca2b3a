//! Explain a mismatch: greedy forward selection over the catalogue by BIC.

use crate::effects::{Effect, CATALOGUE};
use crate::fit::{fit_from, Fit};
use crate::locate::{locate, LocateOptions, Location};
use crate::{DiagnoseError, Problem};
use nlos_core::numerics::poisson_deviance_term;
use serde::Serialize;

#[derive(Debug, Clone)]
pub struct DiagnoseOptions {
    /// Fit a time-zero offset with the scale before locating (then it is not a candidate).
    pub fit_time_zero: bool,
    /// Effects that may be added.
    pub candidates: Vec<Effect>,
    /// An effect is accepted when it lowers BIC by more than this (10: "very strong").
    pub bic_threshold: f64,
    pub max_effects: usize,
    pub locate: LocateOptions,
}

impl Default for DiagnoseOptions {
    fn default() -> Self {
        Self {
            fit_time_zero: false,
            candidates: CATALOGUE.to_vec(),
            bic_threshold: 10.0,
            max_effects: 4,
            locate: LocateOptions::default(),
        }
    }
}

/// A parameter with its Fisher standard error.
#[derive(Debug, Clone, Serialize)]
pub struct ParamValue {
    pub name: &'static str,
    pub unit: &'static str,
    pub value: f64,
    pub std_err: f64,
}

/// Goodness of one fitted model.
#[derive(Debug, Clone, Serialize)]
pub struct FitSummary {
    pub effects: Vec<Effect>,
    pub deviance: f64,
    pub deviance_per_dof: f64,
    pub pearson_chi2: f64,
    pub chi2_per_dof: f64,
    pub dof: f64,
    pub bic: f64,
    pub params: Vec<(Effect, Vec<ParamValue>)>,
}

fn params_of(f: &Fit, e: Effect) -> Vec<ParamValue> {
    let (v, s) = f.params_of(e).unwrap_or((&[], &[]));
    e.params()
        .iter()
        .zip(v.iter().zip(s))
        .map(|(spec, (&value, &std_err))| ParamValue {
            name: spec.name,
            unit: spec.unit,
            value,
            std_err,
        })
        .collect()
}

impl FitSummary {
    pub fn of(f: &Fit) -> Self {
        Self {
            effects: f.effects.clone(),
            deviance: f.deviance,
            deviance_per_dof: f.deviance_per_dof(),
            pearson_chi2: f.pearson,
            chi2_per_dof: f.chi2_per_dof(),
            dof: f.dof(),
            bic: f.bic,
            params: f.effects.iter().map(|&e| (e, params_of(f, e))).collect(),
        }
    }
}

/// One candidate's score at one step.
#[derive(Debug, Clone, Serialize)]
pub struct CandidateScore {
    pub effect: Effect,
    /// BIC of the current model minus BIC with this effect added (> 0: better).
    pub delta_bic: f64,
    pub deviance: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct StepReport {
    pub candidates: Vec<CandidateScore>,
    /// The effect accepted at this step, if any beat the threshold.
    pub accepted: Option<Effect>,
}

/// An effect found, with where it shows.
#[derive(Debug, Clone, Serialize)]
pub struct EffectReport {
    pub effect: Effect,
    pub description: &'static str,
    /// Parameters in the final model.
    pub params: Vec<ParamValue>,
    pub delta_bic: f64,
    /// The scan points whose deviance this effect lowered most (transient indices).
    pub top_points: Vec<usize>,
    /// The time window (ps) of the largest deviance reduction.
    pub time_range_ps: [f64; 2],
}

/// The whole diagnosis (serialisable: the report's JSON).
#[derive(Debug, Clone, Serialize)]
pub struct Diagnosis {
    pub n_transients: usize,
    pub bins: usize,
    pub bin_ps: f64,
    pub bic_threshold: f64,
    pub nuisance: FitSummary,
    pub final_fit: FitSummary,
    pub found: Vec<EffectReport>,
    pub steps: Vec<StepReport>,
    pub before: Location,
    pub after: Location,
}

/// Where adding an effect helped: top points and the best time window.
fn where_it_shows(p: &Problem, before: &Fit, after: &Fit) -> (Vec<usize>, [f64; 2]) {
    let mut per_point = vec![0.0; p.n];
    let mut per_bin = vec![0.0; p.bins];
    for (i, &y) in p.y.iter().enumerate() {
        let g = poisson_deviance_term(y, before.mu[i]) - poisson_deviance_term(y, after.mu[i]);
        per_point[i / p.bins] += g;
        per_bin[i % p.bins] += g;
    }
    let mut order: Vec<usize> = (0..p.n).collect();
    order.sort_by(|&a, &b| per_point[b].total_cmp(&per_point[a]));
    order.truncate(5);
    // Smallest window holding half of the (positive) reduction, centred on its mass.
    let pos: Vec<f64> = per_bin.iter().map(|v| v.max(0.0)).collect();
    let total: f64 = pos.iter().sum();
    let (mut lo, mut hi) = (0, p.bins);
    if total > 0.0 {
        let mut c = 0.0;
        lo = pos
            .iter()
            .position(|v| {
                c += v;
                c >= 0.25 * total
            })
            .unwrap_or(0);
        let mut c = 0.0;
        hi = pos
            .iter()
            .position(|v| {
                c += v;
                c >= 0.75 * total
            })
            .map(|i| i + 1)
            .unwrap_or(p.bins);
    }
    let ps = |b: usize| p.t_start_ps + b as f64 * p.bin_ps;
    (order, [ps(lo), ps(hi)])
}

/// Diagnoses `p`: nuisance fit, locate, greedy BIC selection over the catalogue, refit
/// and locate again. Returns the report and the nuisance and final fits (with their
/// expectations, for pictures). `progress(done, total)` counts model fits and bootstrap
/// stages.
pub fn diagnose(
    p: &Problem,
    opts: &DiagnoseOptions,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Diagnosis, Fit, Fit), DiagnoseError> {
    let mut candidates: Vec<Effect> = opts
        .candidates
        .iter()
        .copied()
        .filter(|&e| e != Effect::Scale && e.applicable(p))
        .filter(|&e| !(opts.fit_time_zero && e == Effect::TimeZero))
        .collect();
    candidates.dedup();
    let total = (2 + candidates.len() * (opts.max_effects + 1) + 2) as u64;
    let mut done = 0u64;
    let mut tick = |n: u64| {
        done += n;
        progress(done.min(total), total);
    };
    let extra: &[Effect] = if opts.fit_time_zero {
        &[Effect::TimeZero]
    } else {
        &[]
    };
    let nuisance = fit_from(p, None, extra)?;
    tick(1);
    let quiet = |_: u64, _: u64| {};
    let before = locate(p, &nuisance.mu, &opts.locate, &quiet);
    tick(1);

    let mut current = nuisance.clone();
    let mut steps = Vec::new();
    let mut found: Vec<(Effect, f64, Fit)> = Vec::new();
    while found.len() < opts.max_effects {
        let mut scores = Vec::new();
        let mut best: Option<(f64, Fit)> = None;
        for &e in candidates.iter().filter(|e| !current.effects.contains(e)) {
            let f = fit_from(p, Some(&current), &[e])?;
            tick(1);
            let d = current.bic - f.bic;
            scores.push(CandidateScore {
                effect: e,
                delta_bic: d,
                deviance: f.deviance,
            });
            if best.as_ref().is_none_or(|(bd, _)| d > *bd) {
                best = Some((d, f));
            }
        }
        scores.sort_by(|a, b| b.delta_bic.total_cmp(&a.delta_bic));
        match best {
            Some((d, f)) if d > opts.bic_threshold => {
                let e = *f.effects.last().unwrap_or(&Effect::Scale);
                steps.push(StepReport {
                    candidates: scores,
                    accepted: Some(e),
                });
                found.push((e, d, current.clone()));
                current = f;
            }
            _ => {
                steps.push(StepReport {
                    candidates: scores,
                    accepted: None,
                });
                break;
            }
        }
    }
    let after = locate(p, &current.mu, &opts.locate, &quiet);
    tick(total);
    let mut reports = Vec::new();
    for (i, (e, d, prev)) in found.iter().enumerate() {
        let next = found.get(i + 1).map(|x| &x.2).unwrap_or(&current);
        let (top_points, time_range_ps) = where_it_shows(p, prev, next);
        reports.push(EffectReport {
            effect: *e,
            description: e.description(),
            params: params_of(&current, *e),
            delta_bic: *d,
            top_points,
            time_range_ps,
        });
    }
    let diagnosis = Diagnosis {
        n_transients: p.n,
        bins: p.bins,
        bin_ps: p.bin_ps,
        bic_threshold: opts.bic_threshold,
        nuisance: FitSummary::of(&nuisance),
        final_fit: FitSummary::of(&current),
        found: reports,
        steps,
        before,
        after,
    };
    Ok((diagnosis, nuisance, current))
}
