//! The catalogue of effects a simulation commonly leaves out, and the forward operator
//! that puts them on the nominal expected transient.
//!
//! Every effect here is a cheap operator on the rendered expectation μ₀ = τ∗j + b of
//! Eq. S18 (rendered once), applied per transient in the order light meets them:
//!
//! ```text
//! μ₀(t) ─ geometry (wall pose, occluder, Phong lobe, inter-reflection) ─ time zero + per-point delay ─ Γ gain ─ timing response ─ + bias ─ pile-up ─ afterpulsing ─ μ
//! ```
//!
//! so a catalogue fit costs convolutions, never re-renders: the geometry effects
//! recombine components of the nominal scene rendered once ([`crate::geometry`]).

use crate::Problem;
use nlos_core::numerics::{convolve_delay, gaussian_kernel, poisson_deviance, DEVIANCE_FLOOR};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// One effect of the catalogue (plus the global scale every comparison needs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Effect {
    /// Global scale s (laser power × exposure × albedo); always fitted.
    Scale,
    /// A time-zero offset t₀: every transient arrives t₀ later than simulated.
    TimeZero,
    /// Per-point delays varying linearly across the wall, d(x, y) = d_x·x + d_y·y
    /// (x, y ∈ [−1, 1] over the scan): cable/galvo delays, or to first order a relay wall
    /// tilted against the simulated one.
    PointDelay,
    /// Γ(s) gain variation across the wall (Eq. S14), a smooth quadratic
    /// Γ = 1 + g_x x + g_y y + g_xx (x² − ⅓) + g_yy (y² − ⅓) + g_xy x y.
    Gain,
    /// An extra timing response the simulation lacks: a Gaussian jitter peak (Eq. S20)
    /// with an exponential tail (the shape Eq. S21 models), j = (1−f)·G_σ + f·G_σ ∗ E_κ.
    TimingResponse,
    /// A measured timing response (e.g. a recorded SPAD impulse response) convolved
    /// with the simulation instead of the parametric one; no free parameters.
    MeasuredResponse,
    /// Background counts per bin b (dark counts and ambient light), on top of the
    /// simulated bias.
    Bias,
    /// SPAD pile-up / dead time after the first photon of a laser cycle (Coates):
    /// μ_obs(t) = (1 − e^{−η μ(t)})/η · e^{−η Σ_{t'<t} μ(t')}, η = 1/N_cycles.
    PileUp,
    /// Afterpulsing: a fraction a of detections triggers a later false count, delayed
    /// by an exponential of mean κ_a.
    Afterpulsing,
    /// The relay wall's pose differs from the simulated one: tilted about the scan
    /// centre by α_u, α_v about the wall's u and v axes and offset by δ along its normal
    /// (re-rendered on the cells of [`crate::geometry`]).
    WallPose,
    /// Missing visibility: the hidden surface inside a disk (centre on the wall's u, v
    /// axes, radius) is blocked by an occluder the simulation did not model.
    Occluder,
    /// Non-Lambertian reflectance: a fraction w of the hidden surfaces' albedo is a
    /// Phong lobe of exponent n (f = (1−w)ρ/π + wρ(n+2)/(2π)·cosⁿ).
    NonLambertian,
    /// Inter-reflection the simulation left out: the paths with two or more
    /// hidden-surface bounces, a·(rendered higher-bounce part); a = 1 as rendered.
    InterReflection,
}

/// How a parameter's natural value θ relates to the unconstrained fit variable u.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Transform {
    /// θ = u (an offset or a slope).
    Raw,
    /// θ = e^u (a positive scale or width).
    Log,
    /// θ = hi / (1 + e^−u) (a fraction in (0, hi)).
    Logit { hi: f64 },
}

impl Transform {
    pub fn to_natural(self, u: f64) -> f64 {
        match self {
            Transform::Raw => u,
            Transform::Log => u.exp(),
            Transform::Logit { hi } => hi / (1.0 + (-u).exp()),
        }
    }
    pub fn to_internal(self, t: f64) -> f64 {
        match self {
            Transform::Raw => t,
            Transform::Log => t.max(1e-300).ln(),
            Transform::Logit { hi } => {
                let f = (t / hi).clamp(1e-12, 1.0 - 1e-12);
                (f / (1.0 - f)).ln()
            }
        }
    }
    /// dθ/du at u.
    pub fn derivative(self, u: f64) -> f64 {
        match self {
            Transform::Raw => 1.0,
            Transform::Log => u.exp(),
            Transform::Logit { hi } => {
                let s = 1.0 / (1.0 + (-u).exp());
                hi * s * (1.0 - s)
            }
        }
    }
}

/// A parameter of an effect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamSpec {
    pub name: &'static str,
    pub unit: &'static str,
    pub transform: Transform,
}

const fn spec(name: &'static str, unit: &'static str, transform: Transform) -> ParamSpec {
    ParamSpec {
        name,
        unit,
        transform,
    }
}

/// Every effect a diagnosis may add, in the order they are tried.
pub const CATALOGUE: [Effect; 12] = [
    Effect::TimeZero,
    Effect::PointDelay,
    Effect::Gain,
    Effect::TimingResponse,
    Effect::MeasuredResponse,
    Effect::Bias,
    Effect::PileUp,
    Effect::Afterpulsing,
    Effect::WallPose,
    Effect::Occluder,
    Effect::NonLambertian,
    Effect::InterReflection,
];

/// The effects that need the components of [`crate::geometry::GeometryBasis`].
pub const GEOMETRY_EFFECTS: [Effect; 4] = [
    Effect::WallPose,
    Effect::Occluder,
    Effect::NonLambertian,
    Effect::InterReflection,
];

impl Effect {
    pub fn name(self) -> &'static str {
        match self {
            Effect::Scale => "scale",
            Effect::TimeZero => "time_zero",
            Effect::PointDelay => "point_delay",
            Effect::Gain => "gain",
            Effect::TimingResponse => "timing_response",
            Effect::MeasuredResponse => "measured_response",
            Effect::Bias => "bias",
            Effect::PileUp => "pile_up",
            Effect::Afterpulsing => "afterpulsing",
            Effect::WallPose => "wall_pose",
            Effect::Occluder => "occluder",
            Effect::NonLambertian => "non_lambertian",
            Effect::InterReflection => "inter_reflection",
        }
    }

    /// What a person reads in the report.
    pub fn description(self) -> &'static str {
        match self {
            Effect::Scale => "global scale (laser power, exposure, albedo)",
            Effect::TimeZero => "time-zero offset",
            Effect::PointDelay => {
                "per-point delays across the wall (or a tilted wall, to first order)"
            }
            Effect::Gain => "Γ(s) gain variation across the wall (Eq. S14)",
            Effect::TimingResponse => {
                "timing response: jitter peak and exponential tail (Eq. S19–S21)"
            }
            Effect::MeasuredResponse => "the measured timing response",
            Effect::Bias => "background bias (dark counts and ambient light)",
            Effect::PileUp => "SPAD pile-up / dead time (Coates)",
            Effect::Afterpulsing => "SPAD afterpulsing",
            Effect::WallPose => "relay-wall pose error (tilt about the scan centre, offset)",
            Effect::Occluder => "missing visibility (an occluder the simulation left out)",
            Effect::NonLambertian => "non-Lambertian hidden surfaces (a Phong lobe)",
            Effect::InterReflection => "inter-reflection (two or more hidden-surface bounces)",
        }
    }

    pub fn params(self) -> &'static [ParamSpec] {
        use Transform::*;
        const SCALE: [ParamSpec; 1] = [spec("scale", "", Log)];
        const T0: [ParamSpec; 1] = [spec("t0", "ps", Raw)];
        const DELAY: [ParamSpec; 2] = [spec("d_x", "ps", Raw), spec("d_y", "ps", Raw)];
        const GAIN: [ParamSpec; 5] = [
            spec("g_x", "", Raw),
            spec("g_y", "", Raw),
            spec("g_xx", "", Raw),
            spec("g_yy", "", Raw),
            spec("g_xy", "", Raw),
        ];
        const TIMING: [ParamSpec; 3] = [
            spec("sigma", "ps", Log),
            spec("tail_fraction", "", Logit { hi: 1.0 }),
            spec("tail_decay", "ps", Log),
        ];
        const BIAS: [ParamSpec; 1] = [spec("bias", "counts/bin", Raw)];
        const PILE: [ParamSpec; 1] = [spec("eta", "1/count", Log)];
        const AFTER: [ParamSpec; 2] = [
            spec("probability", "", Logit { hi: 0.5 }),
            spec("delay", "ps", Log),
        ];
        const POSE: [ParamSpec; 3] = [
            spec("tilt_u", "mrad", Raw),
            spec("tilt_v", "mrad", Raw),
            spec("offset", "mm", Raw),
        ];
        const OCCLUDER: [ParamSpec; 3] = [
            spec("centre_u", "m", Raw),
            spec("centre_v", "m", Raw),
            spec("radius", "m", Log),
        ];
        const LOBE: [ParamSpec; 2] = [
            spec("lobe_fraction", "", Logit { hi: 1.0 }),
            spec("exponent", "", Log),
        ];
        const HIGHER: [ParamSpec; 1] = [spec("amplitude", "", Raw)];
        match self {
            Effect::Scale => &SCALE,
            Effect::TimeZero => &T0,
            Effect::PointDelay => &DELAY,
            Effect::Gain => &GAIN,
            Effect::TimingResponse => &TIMING,
            Effect::MeasuredResponse => &[],
            Effect::Bias => &BIAS,
            Effect::PileUp => &PILE,
            Effect::Afterpulsing => &AFTER,
            Effect::WallPose => &POSE,
            Effect::Occluder => &OCCLUDER,
            Effect::NonLambertian => &LOBE,
            Effect::InterReflection => &HIGHER,
        }
    }

    /// Starting points (natural units) for this effect's parameters on `p`: several for
    /// the non-linear effects, whose likelihood can have more than one basin.
    pub fn starts(self, p: &Problem) -> Vec<Vec<f64>> {
        let b = p.bin_ps;
        match self {
            Effect::Scale => vec![vec![p.scale_guess()]],
            Effect::TimeZero => vec![vec![p.lag_guess_bins() * b]],
            Effect::PointDelay => vec![vec![0.0, 0.0]],
            Effect::Gain => vec![vec![0.0; 5]],
            Effect::TimingResponse => vec![
                vec![1.0 * b, 0.05, 5.0 * b],
                vec![3.0 * b, 0.05, 5.0 * b],
                vec![1.0 * b, 0.2, 30.0 * b],
            ],
            Effect::MeasuredResponse => vec![vec![]],
            Effect::Bias => vec![vec![0.0]],
            Effect::PileUp => {
                let m = p.max_row_sum().max(1.0);
                vec![vec![0.05 / m], vec![0.5 / m]]
            }
            Effect::Afterpulsing => vec![vec![0.01, 5.0 * b], vec![0.01, 40.0 * b]],
            Effect::WallPose => pose_starts(p),
            Effect::Occluder => occluder_starts(p),
            Effect::NonLambertian => p
                .geometry
                .as_ref()
                .map(|g| g.lobes.iter().map(|(e, _)| vec![0.1, *e]).collect())
                .unwrap_or_default(),
            Effect::InterReflection => vec![vec![0.0]],
        }
    }

    /// Starting values of this effect when it is added to a fitted model (`effects`,
    /// starting with [`Effect::Scale`], at natural values `theta`). The starts that are
    /// scored against the data are scored against that model rather than the nominal
    /// alone: time zero starts from the lag of the data behind the model's expectation,
    /// and the wall pose's grid is scored with the model's effects at their values. The
    /// wall offset and a time-zero shift move every path by nearly the same amount, so a
    /// start scored against the bare nominal counts the shift the model already has a
    /// second time (docs/diagnosis.md, "wall_pose + time_zero").
    pub fn starts_after(self, p: &Problem, effects: &[Effect], theta: &[f64]) -> Vec<Vec<f64>> {
        let ctx = || {
            let k = Effect::Scale.params().len();
            let e: Vec<Effect> = effects
                .iter()
                .copied()
                .filter(|&e| e != Effect::Scale)
                .collect();
            (e, theta.get(k..).unwrap_or(&[]).to_vec())
        };
        match self {
            Effect::TimeZero => {
                let mu = predict(p, effects, theta);
                let mut out = vec![vec![p.lag_guess_bins_against(&mu) * p.bin_ps]];
                let bare = self.starts(p);
                if !out.contains(&bare[0]) {
                    out.extend(bare);
                }
                out
            }
            Effect::WallPose => {
                let (e, th) = ctx();
                pose_starts_in(p, &e, &th)
            }
            _ => self.starts(p),
        }
    }

    /// Whether this effect can be fitted on `p` (a measured response needs a kernel,
    /// spatial effects need more than one scan point).
    pub fn applicable(self, p: &Problem) -> bool {
        match self {
            Effect::MeasuredResponse => p.response.is_some(),
            Effect::PointDelay | Effect::Gain => p.n >= 9,
            Effect::WallPose | Effect::Occluder => {
                p.geometry.as_ref().is_some_and(|g| !g.cells.is_empty())
            }
            Effect::NonLambertian => p.geometry.as_ref().is_some_and(|g| !g.lobes.is_empty()),
            Effect::InterReflection => p.geometry.as_ref().is_some_and(|g| g.higher.is_some()),
            _ => true,
        }
    }
}

/// Parameters of a model, resolved from the concatenated vector.
#[derive(Debug, Clone, Copy, Default)]
struct Resolved {
    scale: f64,
    t0_bins: f64,
    delay_bins: [f64; 2],
    gain: [f64; 5],
    /// σ (bins), tail fraction, tail decay (bins)
    timing: Option<(f64, f64, f64)>,
    measured: bool,
    bias: f64,
    eta: Option<f64>,
    /// probability, mean delay (bins)
    after: Option<(f64, f64)>,
    /// tilt_u, tilt_v (mrad), offset (mm)
    pose: Option<[f64; 3]>,
    /// centre u, v, radius (m)
    occluder: Option<[f64; 3]>,
    /// lobe fraction, exponent
    lobe: Option<(f64, f64)>,
    /// amplitude of the higher bounces
    higher: Option<f64>,
}

fn resolve(effects: &[Effect], theta: &[f64], bin_ps: f64) -> Resolved {
    let mut r = Resolved {
        scale: 1.0,
        ..Default::default()
    };
    let mut i = 0;
    for &e in effects {
        let v = &theta[i..i + e.params().len()];
        i += v.len();
        match e {
            Effect::Scale => r.scale = v[0],
            Effect::TimeZero => r.t0_bins = v[0] / bin_ps,
            Effect::PointDelay => r.delay_bins = [v[0] / bin_ps, v[1] / bin_ps],
            Effect::Gain => r.gain.copy_from_slice(v),
            Effect::TimingResponse => r.timing = Some((v[0] / bin_ps, v[1], v[2] / bin_ps)),
            Effect::MeasuredResponse => r.measured = true,
            Effect::Bias => r.bias = v[0],
            Effect::PileUp => r.eta = Some(v[0]),
            Effect::Afterpulsing => r.after = Some((v[0], v[1] / bin_ps)),
            Effect::WallPose => r.pose = Some([v[0], v[1], v[2]]),
            Effect::Occluder => r.occluder = Some([v[0], v[1], v[2]]),
            Effect::NonLambertian => r.lobe = Some((v[0], v[1])),
            Effect::InterReflection => r.higher = Some(v[0]),
        }
    }
    r
}

/// Number of parameters of a set of effects.
pub fn n_params(effects: &[Effect]) -> usize {
    effects.iter().map(|e| e.params().len()).sum()
}

/// h(t) = Σ_{t' ≤ t − lag} x(t') (1−ρ) ρ^{t−lag−t'}: causal exponential smoothing of mean
/// delay ≈ `decay` bins (ρ = e^{−1/decay}) with the kernel starting at `lag` (0 or 1).
fn exp_filter(x: &[f64], decay: f64, lag: usize) -> Vec<f64> {
    let rho = (-1.0 / decay.max(1e-6)).exp();
    let mut out = vec![0.0; x.len()];
    let mut h = 0.0;
    for t in 0..x.len() {
        if t >= lag {
            h = rho * h + (1.0 - rho) * x[t - lag];
        }
        out[t] = h;
    }
    out
}

/// x(t − δ) by Catmull–Rom interpolation (edge values held), clamped at zero.
pub fn shift(x: &[f64], delta: f64) -> Vec<f64> {
    // Beyond the window every sample is an edge value; keeps the indices finite.
    let delta = delta.clamp(-2.0 * x.len() as f64, 2.0 * x.len() as f64);
    (0..x.len()).map(|t| shift_at(x, delta, t)).collect()
}

/// One sample of [`shift`]: x(t − δ) by Catmull–Rom interpolation (edge values held),
/// clamped at zero; `delta` already within ±2·len.
pub fn shift_at(x: &[f64], delta: f64, t: usize) -> f64 {
    let n = x.len() as i64;
    let at = |i: i64| x[i.clamp(0, n - 1) as usize];
    let p = t as f64 - delta;
    let i = p.floor() as i64;
    let f = p - i as f64;
    let (p0, p1, p2, p3) = (at(i - 1), at(i), at(i + 1), at(i + 2));
    let v = p1
        + 0.5
            * f
            * (p2 - p0
                + f * (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3 + f * (3.0 * (p1 - p2) + p3 - p0)));
    v.max(0.0)
}

/// The smooth Γ map of [`Effect::Gain`] at (x, y).
pub fn gain_at(g: &[f64; 5], [x, y]: [f64; 2]) -> f64 {
    1.0 + g[0] * x
        + g[1] * y
        + g[2] * (x * x - 1.0 / 3.0)
        + g[3] * (y * y - 1.0 / 3.0)
        + g[4] * x * y
}

/// The scale-matched deviance of `p.base` with `effects` (`theta` without the scale).
fn matched_deviance(p: &Problem, effects: &[Effect], theta: &[f64]) -> f64 {
    let mut th = vec![1.0];
    th.extend(theta);
    let mut all = vec![Effect::Scale];
    all.extend(effects);
    let mut mu = predict(p, &all, &th);
    let s = p.y.iter().sum::<f64>() / mu.iter().sum::<f64>().max(1e-300);
    mu.iter_mut().for_each(|v| *v = (*v * s).max(MU_FLOOR));
    poisson_deviance(&p.y, &mu)
}

/// Starting poses for [`Effect::WallPose`]: the nominal pose and the best two of a
/// coarse grid (tilts −4, 0, 4 mrad, offsets −3, 0, 3 mm) by the deviance of the
/// scale-matched model. The pose moves transients by a bin or more, further than a fit
/// from the nominal pose reliably goes (it can stop in another basin).
fn pose_starts(p: &Problem) -> Vec<Vec<f64>> {
    pose_starts_in(p, &[], &[])
}

/// [`pose_starts`] with the grid scored on top of the effects `ctx` (no scale) at their
/// natural values `ctx_theta`.
fn pose_starts_in(p: &Problem, ctx: &[Effect], ctx_theta: &[f64]) -> Vec<Vec<f64>> {
    if p.geometry.is_none() {
        return vec![vec![0.0; 3]];
    }
    let mut grid = Vec::new();
    for a in [-4.0, 0.0, 4.0] {
        for b in [-4.0, 0.0, 4.0] {
            for d in [-3.0, 0.0, 3.0] {
                grid.push(vec![a, b, d]);
            }
        }
    }
    let mut scored: Vec<(f64, Vec<f64>)> = grid
        .into_iter()
        .map(|th| {
            let mut e = ctx.to_vec();
            e.push(Effect::WallPose);
            let mut v = ctx_theta.to_vec();
            v.extend(&th);
            (matched_deviance(p, &e, &v), th)
        })
        .collect();
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out = vec![vec![0.0; 3]];
    for (_, th) in scored {
        if !out.contains(&th) {
            out.push(th);
        }
        if out.len() == 3 {
            break;
        }
    }
    out
}

/// Starting disks for [`Effect::Occluder`]: every cell centroid as the centre with a
/// radius of one cell, scored by the deviance of the scale-matched model without the
/// disk's cells; the two best distinct ones.
fn occluder_starts(p: &Problem) -> Vec<Vec<f64>> {
    let Some(g) = p.geometry.as_ref() else {
        return vec![];
    };
    let r = g.cell_size_m;
    let mut scored: Vec<(f64, [f64; 3])> = g
        .cells
        .iter()
        .map(|c| {
            let th = [c.wall_uv[0], c.wall_uv[1], r];
            (matched_deviance(p, &[Effect::Occluder], &th), th)
        })
        .collect();
    scored.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out: Vec<[f64; 3]> = Vec::new();
    for (_, th) in scored {
        if out
            .iter()
            .all(|o| (o[0] - th[0]).hypot(o[1] - th[1]) > 1.5 * r)
        {
            out.push(th);
        }
        if out.len() == 2 {
            break;
        }
    }
    out.into_iter().map(|t| t.to_vec()).collect()
}

/// Floor of every predicted bin, so the Poisson likelihood stays finite.
pub const MU_FLOOR: f64 = 1e-9;

// Predictions sit above the deviance's own floor, which therefore never acts on them.
const _: () = assert!(MU_FLOOR > DEVIANCE_FLOOR);

/// The expected counts of the model `effects` with natural parameters `theta` on
/// problem `p`: μ₀ with every effect applied (see the module docs for the order).
pub fn predict(p: &Problem, effects: &[Effect], theta: &[f64]) -> Vec<f64> {
    let r = resolve(effects, theta, p.bin_ps);
    let timing_kernel = r.timing.map(|(s, _, _)| gaussian_kernel(s, p.bins));
    let bins = p.bins;
    let mut out = vec![0.0; p.base.len()];
    out.par_chunks_mut(bins)
        .enumerate()
        .for_each(|(k, row_out)| {
            let base = &p.base[k * bins..(k + 1) * bins];
            let xy = p.xy[k];
            let mut row = base.to_vec();
            if let Some(g) = &p.geometry {
                if r.pose.is_some() || r.occluder.is_some() {
                    g.add_cell_changes(k, r.pose, r.occluder, &mut row);
                }
                if let (Some((w, e)), false) = (r.lobe, g.lobes.is_empty()) {
                    let lobe = g.lobe_row(k, e);
                    let diffuse = &g.diffuse[k * bins..(k + 1) * bins];
                    for ((v, l), d) in row.iter_mut().zip(&lobe).zip(diffuse) {
                        *v += w * (l - d);
                    }
                }
                if let (Some(a), Some(h)) = (r.higher, &g.higher) {
                    let h = &h[k * bins..(k + 1) * bins];
                    row.iter_mut().zip(h).for_each(|(v, h)| *v += a * h);
                }
                row.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            let delta = r.t0_bins + r.delay_bins[0] * xy[0] + r.delay_bins[1] * xy[1];
            if delta != 0.0 {
                row = shift(&row, delta);
            }
            let g = r.scale * gain_at(&r.gain, xy).max(0.01);
            row.iter_mut().for_each(|v| *v *= g);
            if let (Some((_, f, decay)), Some((lo, w))) = (r.timing, &timing_kernel) {
                let blurred = convolve_delay(&row, *lo, w);
                let tail = exp_filter(&blurred, decay, 0);
                row = blurred
                    .iter()
                    .zip(&tail)
                    .map(|(b, t)| (1.0 - f) * b + f * t)
                    .collect();
            }
            if r.measured {
                if let Some((lo, w)) = &p.response {
                    row = convolve_delay(&row, *lo, w);
                }
            }
            if r.bias != 0.0 {
                row.iter_mut().for_each(|v| *v += r.bias);
            }
            if let Some(eta) = r.eta {
                // Coates: detection in bin t needs no detection before it in the cycle.
                let mut before = 0.0;
                for v in row.iter_mut() {
                    let m = v.max(0.0);
                    let detected = -(-eta * m).exp_m1() / eta * (-eta * before).exp();
                    before += m;
                    *v = detected;
                }
            }
            if let Some((a, decay)) = r.after {
                let later = exp_filter(&row, decay, 1);
                row.iter_mut().zip(&later).for_each(|(v, l)| *v += a * l);
            }
            for (o, v) in row_out.iter_mut().zip(&row) {
                *o = if v.is_finite() {
                    v.max(MU_FLOOR)
                } else {
                    MU_FLOOR
                };
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn catmull_rom_shift_is_exact_for_integer_delays_and_cubics() {
        let x: Vec<f64> = (0..40).map(|i| (i as f64 * 0.3).sin() + 2.0).collect();
        let y = shift(&x, 3.0);
        for t in 3..40 {
            assert!((y[t] - x[t - 3]).abs() < 1e-12);
        }
        // Catmull–Rom reproduces quadratics exactly inside the window.
        let q: Vec<f64> = (0..40)
            .map(|i| 1.0 + 0.1 * i as f64 + 0.01 * (i * i) as f64)
            .collect();
        let s = shift(&q, 0.4);
        for (t, v) in s.iter().enumerate().take(37).skip(3) {
            let p = t as f64 - 0.4;
            assert!((v - (1.0 + 0.1 * p + 0.01 * p * p)).abs() < 1e-9);
        }
    }

    #[test]
    fn extreme_parameters_give_finite_predictions() {
        let p = Problem::new(vec![1.0; 8], vec![0.0; 8], 1, 8, 16.0, 0.0, vec![[0.0; 2]])
            .expect("problem");
        let effects = [Effect::Scale, Effect::TimeZero, Effect::TimingResponse];
        for theta in [
            [1.0, f64::INFINITY, f64::INFINITY, 0.5, f64::INFINITY],
            [1.0, -1e300, 1e300, 1.0, 1e-300],
        ] {
            assert!(predict(&p, &effects, &theta).iter().all(|v| v.is_finite()));
        }
    }

    #[test]
    fn exp_filter_has_unit_mass_and_the_requested_mean_delay() {
        let mut x = vec![0.0; 4000];
        x[10] = 1.0;
        let h = exp_filter(&x, 20.0, 1);
        let s: f64 = h.iter().sum();
        let mean: f64 = h
            .iter()
            .enumerate()
            .map(|(t, v)| (t as f64 - 10.0) * v)
            .sum::<f64>()
            / s;
        assert!((s - 1.0).abs() < 1e-9);
        // ρ = e^{−1/20}: mean delay 1 + ρ/(1−ρ) ≈ 20.5 bins.
        assert!((mean - 20.5).abs() < 0.1, "{mean}");
    }

    #[test]
    fn coates_pile_up_and_afterpulsing_through_predict() {
        // Two bins of m = (50, 30) counts over N = 1/η cycles: the first bin detects
        // N (1 − e^{−m₀/N}); the second only in cycles with nothing in the first.
        let p = Problem::new(
            vec![50.0, 30.0],
            vec![0.0; 2],
            1,
            2,
            16.0,
            0.0,
            vec![[0.0; 2]],
        )
        .expect("problem");
        let eta = 0.01;
        let mu = predict(&p, &[Effect::Scale, Effect::PileUp], &[1.0, eta]);
        let first = (1.0 - (-eta * 50.0f64).exp()) / eta;
        let second = (1.0 - (-eta * 30.0f64).exp()) / eta * (-eta * 50.0f64).exp();
        assert!((mu[0] - first).abs() < 1e-9 && (mu[1] - second).abs() < 1e-9);
        // Afterpulsing adds a·(1−ρ)·μ₀ to the next bin (ρ = e^{−1/decay}).
        let (a, decay_ps) = (0.05, 32.0);
        let mu = predict(
            &p,
            &[Effect::Scale, Effect::Afterpulsing],
            &[1.0, a, decay_ps],
        );
        let rho = (-1.0 / 2.0f64).exp();
        assert!((mu[0] - 50.0).abs() < 1e-9);
        assert!(
            (mu[1] - (30.0 + a * (1.0 - rho) * 50.0)).abs() < 1e-9,
            "{}",
            mu[1]
        );
    }
}
