//! The differentiable forward model of the surface fit.
//!
//! The hidden scene is a [`HeightField`] over the wall frame: node depths z on a regular
//! (x, y) grid, two triangles per cell, one albedo per cell. For every transient (l, s)
//! and every triangle the expectation is what the renderer's deterministic integrator
//! computes for an unsubdivided triangle (Eq. S13/S15 at the centroid times the area,
//! spread over the bins with the exact triangular density of the vertices' path lengths),
//! without visibility between hidden elements; then the sensor of Eq. S18: the binned
//! timing response j (Eq. S19–S21, `JitterModel::kernel`) and the background b:
//!
//! μ_k = K · (τ_k ∗ j) + b,   τ_k = Σ_T Γ_k f_T g_T(c_T) A_T · Tri(u_T0, u_T1, u_T2)
//!
//! with u the vertices' bin coordinates (path + t₀ − t_start)/Δ. The gradient of the
//! Poisson negative log-likelihood Σ (μ − y ln μ) is exact: reverse accumulation through
//! the convolution and the deposits, forward-mode duals ([`Dual3`]) through the integrand.
#![allow(clippy::needless_range_loop)] // index loops over bins, nodes and parameters read as the equations

use super::dual::{Dual3, Scalar, V3};
use crate::frame::{PairGeom, WallFrame};
use glam::DVec3;
use rayon::prelude::*;
use std::f64::consts::PI;

/// The reflectance of the fitted surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SurfaceMaterial {
    /// f = ρ/π (Eq. S13's BRDF for a diffuse surface).
    Lambertian,
    /// A corner-cube sheet: every photon reaching the element returns along its own ray
    /// to a disk of area `beam_area_m2` around the laser spot l (the beam of a
    /// retroreflector, not a lobe of fixed angle), so the irradiance there is
    /// ρ·cos_l·cos_p,l/(rl²·A_beam): one 1/r² instead of two. Sensor points outside the
    /// disk receive nothing.
    Retroreflector { beam_radius_m: f64 },
}

/// A height field in the wall frame: node (i, j) at (x0 + i·dx, y0 + j·dy, depth[i·(ny+1)+j]).
#[derive(Debug, Clone, PartialEq)]
pub struct HeightField {
    pub frame: WallFrame,
    /// Cells along x and y.
    pub nx: usize,
    pub ny: usize,
    pub x0: f64,
    pub y0: f64,
    pub dx: f64,
    pub dy: f64,
    /// (nx+1)·(ny+1) node depths, metres along the wall normal.
    pub depth: Vec<f64>,
    /// nx·ny cell albedos (effective: times the unknown gain when Γ is not absolute).
    pub albedo: Vec<f64>,
}

impl HeightField {
    /// A flat field at `depth` with albedo `albedo` over [x0, x0 + nx·dx] × [y0, y0 + ny·dy].
    #[allow(clippy::too_many_arguments)]
    pub fn flat(
        frame: WallFrame,
        nx: usize,
        ny: usize,
        x0: f64,
        y0: f64,
        dx: f64,
        dy: f64,
        depth: f64,
        albedo: f64,
    ) -> Self {
        Self {
            frame,
            nx,
            ny,
            x0,
            y0,
            dx,
            dy,
            depth: vec![depth; (nx + 1) * (ny + 1)],
            albedo: vec![albedo; nx * ny],
        }
    }

    #[inline]
    pub fn node(&self, i: usize, j: usize) -> usize {
        i * (self.ny + 1) + j
    }

    /// Wall-frame position of node `n`.
    #[inline]
    pub fn node_pos(&self, n: usize) -> DVec3 {
        let (i, j) = (n / (self.ny + 1), n % (self.ny + 1));
        DVec3::new(
            self.x0 + i as f64 * self.dx,
            self.y0 + j as f64 * self.dy,
            self.depth[n],
        )
    }

    pub fn n_nodes(&self) -> usize {
        (self.nx + 1) * (self.ny + 1)
    }

    pub fn n_cells(&self) -> usize {
        self.nx * self.ny
    }

    /// The two triangles of cell (i, j) as node indices: (a, b, c) and (a, c, d) with
    /// a = (i, j), b = (i+1, j), c = (i+1, j+1), d = (i, j+1).
    #[inline]
    pub fn cell_triangles(&self, cell: usize) -> [[usize; 3]; 2] {
        let (i, j) = (cell / self.ny, cell % self.ny);
        let a = self.node(i, j);
        let b = self.node(i + 1, j);
        let c = self.node(i + 1, j + 1);
        let d = self.node(i, j + 1);
        [[a, b, c], [a, c, d]]
    }

    /// Every triangle as (cell, nodes).
    pub fn triangles(&self) -> Vec<(usize, [usize; 3])> {
        (0..self.n_cells())
            .flat_map(|c| self.cell_triangles(c).map(|t| (c, t)))
            .collect()
    }

    /// The mesh in world coordinates: vertices, faces, per-face albedo.
    pub fn world_mesh(&self) -> (Vec<DVec3>, Vec<[usize; 3]>, Vec<f64>) {
        let v = (0..self.n_nodes())
            .map(|n| self.frame.to_world(self.node_pos(n)))
            .collect();
        let tris = self.triangles();
        let f = tris.iter().map(|(_, t)| *t).collect();
        let a = tris.iter().map(|(c, _)| self.albedo[*c]).collect();
        (v, f, a)
    }

    /// Per-cell unit normals (wall frame, the mean of the two triangles', facing −z, the wall).
    pub fn cell_normals(&self) -> Vec<DVec3> {
        (0..self.n_cells())
            .map(|c| {
                let mut n = DVec3::ZERO;
                for t in self.cell_triangles(c) {
                    let p = t.map(|i| self.node_pos(i));
                    n += (p[1] - p[0]).cross(p[2] - p[0]);
                }
                let n = n.normalize_or_zero();
                if n.z > 0.0 {
                    -n
                } else {
                    n
                }
            })
            .collect()
    }
}

/// Everything of a capture the forward model needs, in the wall frame.
#[derive(Debug, Clone)]
pub struct Problem {
    pub frame: WallFrame,
    pub pairs: Vec<PairGeom>,
    /// Relative gain Γ(s) of each transient (Eq. S14), multiplying the scale K.
    pub gamma: Vec<f64>,
    /// Bins of each transient, bin width and start (metres of path).
    pub bins: usize,
    pub bin_m: f64,
    pub t_start_m: f64,
    /// The bins whose counts enter the likelihood, half-open.
    pub window: [usize; 2],
    /// Counts, `pairs.len() × bins` (transient-major).
    pub counts: Vec<f64>,
    /// How finely triangles are integrated (the renderer's deterministic tolerances).
    pub tolerance: Tolerance,
}

impl Problem {
    /// The problem of fitting `cap`'s counts over bins `window` (half-open), with the
    /// relative gain `gamma` per transient (Eq. S14; all ones when unknown).
    pub fn from_capture(
        cap: &nlos_core::Capture,
        window: [usize; 2],
        gamma: Vec<f64>,
    ) -> Result<Self, crate::FitError> {
        crate::check_capture(cap)?;
        let frame = WallFrame::from_capture(cap)?;
        if window[0] >= window[1] || window[1] > cap.time.bins {
            return Err(crate::FitError::Param {
                name: "window",
                why: format!(
                    "bins {}..{} is not a non-empty range inside the capture's {} bins",
                    window[0], window[1], cap.time.bins
                ),
            });
        }
        if gamma.len() != cap.n_transients() || gamma.iter().any(|g| !(g.is_finite() && *g >= 0.0))
        {
            return Err(crate::FitError::Param {
                name: "gamma",
                why: format!(
                    "expected {} finite gains >= 0, got {}",
                    cap.n_transients(),
                    gamma.len()
                ),
            });
        }
        Ok(Self {
            frame,
            pairs: crate::frame::pair_geometry(cap, &frame),
            gamma,
            bins: cap.time.bins,
            bin_m: cap.time.bin_width_m,
            t_start_m: cap.time.t_start_m,
            window,
            counts: cap.data.iter().map(|&v| v as f64).collect(),
            tolerance: Tolerance::default(),
        })
    }
}

impl Problem {
    /// The same problem on bins `f` times wider (counts summed; the window and the axis
    /// start kept, bins past the last whole group dropped): the coarse levels of the fit,
    /// whose likelihood is smoother in depth.
    pub fn pooled_time(&self, f: usize) -> Problem {
        if f <= 1 {
            return self.clone();
        }
        let bins = self.bins / f;
        let mut counts = vec![0.0; self.pairs.len() * bins];
        for k in 0..self.pairs.len() {
            let src = &self.counts[k * self.bins..(k + 1) * self.bins];
            for (j, c) in counts[k * bins..(k + 1) * bins].iter_mut().enumerate() {
                *c = src[j * f..(j + 1) * f].iter().sum();
            }
        }
        Problem {
            bins,
            bin_m: self.bin_m * f as f64,
            window: [
                self.window[0] / f,
                (self.window[1] / f).max(self.window[0] / f + 1).min(bins),
            ],
            counts,
            ..self.clone()
        }
    }

    /// The transients `keep` only (a coarse level's subset of the scan).
    pub fn subset(&self, keep: &[usize]) -> Problem {
        let mut counts = Vec::with_capacity(keep.len() * self.bins);
        for &k in keep {
            counts.extend_from_slice(&self.counts[k * self.bins..(k + 1) * self.bins]);
        }
        Problem {
            pairs: keep.iter().map(|&k| self.pairs[k]).collect(),
            gamma: keep.iter().map(|&k| self.gamma[k]).collect(),
            counts,
            ..self.clone()
        }
    }
}

/// The instrument: scale, time zero, background and timing response.
#[derive(Debug, Clone, PartialEq)]
pub struct Instrument {
    /// K: photons per unit of τ (absorbs N_o, the wall albedo and the device areas of
    /// Eq. S14 when Γ is only known up to a constant).
    pub scale: f64,
    /// Time zero, metres of path: a measured path is the true path plus `t0_m`.
    pub t0_m: f64,
    /// Background counts per bin (Eq. S18's b).
    pub bias: f64,
    /// The binned timing response: (first delay in bins, weights summing to 1).
    pub kernel: (i64, Vec<f64>),
}

impl Instrument {
    /// The instrument with the timing response of Eq. S19–S21 binned at `bin_m` (a Dirac
    /// response without `jitter`).
    pub fn new(
        scale: f64,
        t0_m: f64,
        bias: f64,
        jitter: Option<&nlos_core::JitterModel>,
        bin_m: f64,
    ) -> Self {
        let kernel = match jitter {
            Some(j) => j.kernel(bin_m / nlos_core::M_PER_PS),
            None => (0, vec![1.0]),
        };
        Self {
            scale,
            t0_m,
            bias,
            kernel,
        }
    }

    fn kernel_span(&self) -> (i64, i64) {
        let (lo, w) = &self.kernel;
        (*lo, *lo + w.len() as i64 - 1)
    }
}

/// The bins of τ that reach the likelihood window through the kernel, clipped to the
/// capture's axis (as the renderer, which keeps no energy outside it).
fn model_span(p: &Problem, inst: &Instrument) -> (usize, usize) {
    let (lo, hi) = inst.kernel_span();
    let a = (p.window[0] as i64 - hi).max(0) as usize;
    let b = ((p.window[1] as i64 - lo).max(0) as usize).min(p.bins);
    (a, b.max(a))
}

/// A piece of a triangle being subdivided: vertices, their path lengths, area, depth.
type Piece<S> = ([V3<S>; 3], [S; 3], S, u32);

/// The renderer's subdivision tolerances (its `Method::Deterministic`): a piece is split
/// into four (edge midpoints) until A/|c−l|² and A/|c−s|² are below `max_solid_angle_sr`
/// and its vertices' path lengths span at most `max_footprint_bins` bins, or
/// [`MAX_DEPTH`] is reached. With the renderer's defaults (1e-3 sr, 8 bins) the model is
/// the renderer's deterministic integrator without visibility.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerance {
    pub max_solid_angle_sr: f64,
    pub max_footprint_bins: f64,
}

impl Default for Tolerance {
    fn default() -> Self {
        Self {
            max_solid_angle_sr: 1e-3,
            max_footprint_bins: 8.0,
        }
    }
}

/// The renderer's subdivision depth cap.
pub const MAX_DEPTH: u32 = 9;

/// The renderer's curvature split (`nlos_render`'s `CURVATURE_FRACTION` and
/// `CURVATURE_FOOTPRINT_FRACTION`, kit/subdivision.rs): a piece is also split while its
/// path-length curvature (centroid minus vertex mean) exceeds this fraction of its vertex
/// range and that fraction of the footprint tolerance, and each piece's deposit is moved
/// by ¾ of the curvature (the mean of
/// the quadratic through vertices and centroid). `tests/surface_model.rs` checks the two
/// agree.
pub const CURVATURE_FRACTION: f64 = 0.25;
/// See [`CURVATURE_FRACTION`].
pub const CURVATURE_FOOTPRINT_FRACTION: f64 = 0.04;

/// The triangle's unit normal turned toward l and its area, or `None` when it cannot
/// contribute: l and s on opposite sides of its plane, or the whole triangle behind the
/// wall at l or at s (the renderer's `facing_normal`).
#[inline]
fn facing<S: Scalar>(v: &[V3<S>; 3], pair: &PairGeom) -> Option<(V3<S>, S)> {
    let cr = v[1].sub(v[0]).cross(v[2].sub(v[0]));
    let len = cr.dot(cr).sqrt();
    if len.val().is_nan() || len.val() <= 0.0 {
        return None;
    }
    let n = cr.scale(S::cst(1.0) / len);
    let l = V3::<S>::cst(pair.l);
    let s = V3::<S>::cst(pair.s);
    let sl = n.dot(l.sub(v[0])).val();
    let ss = n.dot(s.sub(v[0])).val();
    if sl * ss <= 0.0 {
        return None;
    }
    let vv = v.map(|x| x.value());
    let behind = |x: DVec3, nx: DVec3| vv.iter().all(|&p| nx.dot(p - x) <= 0.0);
    if behind(pair.l, pair.nl) || behind(pair.s, pair.ns) {
        return None;
    }
    Some((if sl > 0.0 { n } else { n.scale(S::cst(-1.0)) }, len * 0.5))
}

/// Eq. S13/S15 single-bounce weight of a piece with centroid `c`, normal `n` (facing l)
/// and area `area`, Γ included: w = Γ·f·g(c)·A with
/// g = cos_p,l cos_l cos_s cos_p,s/(rl² rs²); zero where a cosine is not positive
/// (the renderer's integrand).
#[inline]
pub fn piece_weight<S: Scalar>(
    c: V3<S>,
    n: V3<S>,
    area: S,
    pair: &PairGeom,
    gamma: f64,
    albedo: f64,
    material: SurfaceMaterial,
) -> S {
    let zero = S::cst(0.0);
    let l = V3::<S>::cst(pair.l);
    let s = V3::<S>::cst(pair.s);
    let dl = l.sub(c);
    let rl2 = dl.dot(dl);
    let wl = dl.scale(S::cst(1.0) / rl2.sqrt());
    let ds = s.sub(c);
    let rs2 = ds.dot(ds);
    let ws = ds.scale(S::cst(1.0) / rs2.sqrt());
    let cos_pl = n.dot(wl);
    let cos_ps = n.dot(ws);
    let cos_l = -wl.dot(V3::cst(pair.nl));
    let cos_s = -ws.dot(V3::cst(pair.ns));
    if cos_pl.val() <= 0.0 || cos_ps.val() <= 0.0 || cos_l.val() <= 0.0 || cos_s.val() <= 0.0 {
        return zero;
    }
    match material {
        SurfaceMaterial::Lambertian => {
            // f g A = (ρ/π) cos_p,l cos_l cos_s cos_p,s / (rl² rs²) A
            cos_pl * cos_l * cos_s * cos_ps / (rl2 * rs2) * area * (gamma * albedo / PI)
        }
        SurfaceMaterial::Retroreflector { beam_radius_m } => {
            if (pair.s - pair.l).length() > beam_radius_m {
                return zero;
            }
            // ρ cos_l cos_p,l / (rl² A_beam) A
            let beam = PI * beam_radius_m * beam_radius_m;
            cos_pl * cos_l / rl2 * area * (gamma * albedo / beam)
        }
    }
}

/// Every piece of triangle `v` for `pair` by the renderer's subdivision, calling
/// `f(weight, bin coordinates of its vertices)` for each piece of positive weight.
/// `to_bin(path)` maps a path length to a bin coordinate.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn for_each_piece<S: Scalar>(
    v: [V3<S>; 3],
    pair: &PairGeom,
    gamma: f64,
    albedo: f64,
    material: SurfaceMaterial,
    tol: Tolerance,
    bin_m: f64,
    to_bin: impl Fn(S) -> S,
    mut f: impl FnMut(S, [S; 3]),
) {
    let Some((n, area)) = facing(&v, pair) else {
        return;
    };
    let pl = v.map(|x| path(x, pair));
    let max_fp_m = tol.max_footprint_bins * bin_m;
    // Depth-first, in the renderer's order of the four children.
    let mut stack: Vec<Piece<S>> = vec![(v, pl, area, 0)];
    while let Some((v, pl, area, depth)) = stack.pop() {
        let c = v[0].add(v[1]).add(v[2]).scale(S::cst(1.0 / 3.0));
        let cv = c.value();
        let (lo, hi) = (
            pl[0].val().min(pl[1].val()).min(pl[2].val()),
            pl[0].val().max(pl[1].val()).max(pl[2].val()),
        );
        let curv = path(c, pair) - (pl[0] + pl[1] + pl[2]) * (1.0 / 3.0);
        let too_big = (area.val() / (cv - pair.l).length_squared() > tol.max_solid_angle_sr)
            || (area.val() / (cv - pair.s).length_squared() > tol.max_solid_angle_sr)
            || (hi - lo > max_fp_m)
            || (curv.val().abs() > CURVATURE_FRACTION * (hi - lo)
                && curv.val().abs() > CURVATURE_FOOTPRINT_FRACTION * max_fp_m);
        if too_big && depth < MAX_DEPTH {
            let half = S::cst(0.5);
            let m = [
                v[0].add(v[1]).scale(half),
                v[1].add(v[2]).scale(half),
                v[2].add(v[0]).scale(half),
            ];
            let pm = m.map(|x| path(x, pair));
            let a4 = area * 0.25;
            // Pushed in reverse so that they are visited in the renderer's order.
            stack.push(([m[0], m[1], m[2]], [pm[0], pm[1], pm[2]], a4, depth + 1));
            stack.push(([m[2], m[1], v[2]], [pm[2], pm[1], pl[2]], a4, depth + 1));
            stack.push(([m[0], v[1], m[1]], [pm[0], pl[1], pm[1]], a4, depth + 1));
            stack.push(([v[0], m[0], m[2]], [pl[0], pm[0], pm[2]], a4, depth + 1));
            continue;
        }
        let w = piece_weight(c, n, area, pair, gamma, albedo, material);
        if w.val().is_nan() || w.val() <= 0.0 {
            continue;
        }
        let shift = curv * 0.75;
        f(w, pl.map(|x| to_bin(x + shift)));
    }
}

/// Optical path of vertex `p` for `pair` (wall-to-wall, plus the device legs the axis counts).
#[inline]
fn path<S: Scalar>(p: V3<S>, pair: &PairGeom) -> S {
    let a = p.sub(V3::cst(pair.l));
    let b = p.sub(V3::cst(pair.s));
    a.dot(a).sqrt() + b.dot(b).sqrt() + pair.offset_m
}

/// The CDF of the triangular density over sorted bin coordinates a ≤ b ≤ c at t, and its
/// derivatives with respect to (a, b, c). F = (t−a)²/((c−a)(b−a)) on [a, b],
/// 1 − (c−t)²/((c−a)(c−b)) on [b, c] (the renderer's `deposit_triangular`).
#[inline]
fn tri_cdf(t: f64, a: f64, b: f64, c: f64) -> (f64, [f64; 3]) {
    if t <= a {
        return (0.0, [0.0; 3]);
    }
    if t >= c {
        return (1.0, [0.0; 3]);
    }
    let p = c - a;
    if t <= b {
        let q = b - a;
        let x = t - a;
        let f = x * x / (p * q);
        let da = -2.0 * x / (p * q) + x * x * (p + q) / (p * p * q * q);
        let db = -x * x / (p * q * q);
        let dc = -x * x / (p * p * q);
        (f, [da, db, dc])
    } else {
        let r = c - b;
        let x = c - t;
        let f = 1.0 - x * x / (p * r);
        let dc = -2.0 * x / (p * r) + x * x * (p + r) / (p * p * r * r);
        let da = -x * x / (p * p * r);
        let db = -x * x / (p * r * r);
        (f, [da, db, dc])
    }
}

/// Adds w·Tri(u) to `acc` (bins `first..first+acc.len()` of the axis), as the renderer's
/// `Accumulator::deposit_triangular` does for the bins of the span.
#[inline]
fn deposit(acc: &mut [f64], first: usize, u: [f64; 3], w: f64) {
    let mut s = u;
    s.sort_by(f64::total_cmp);
    let [a, b, c] = s;
    let lo_bin = first as f64;
    let hi_bin = (first + acc.len()) as f64;
    if c - a < 1e-9 {
        let m = 0.5 * (a + c);
        let i = m.floor();
        if i >= lo_bin && i < hi_bin {
            acc[(i - lo_bin) as usize] += w;
        }
        return;
    }
    if c <= lo_bin || a >= hi_bin {
        return;
    }
    let i_lo = a.max(lo_bin).floor() as usize;
    let i_hi = (c.min(hi_bin).ceil() as usize).min(first + acc.len());
    let mut prev = tri_cdf(i_lo as f64, a, b, c).0;
    for i in i_lo..i_hi {
        let next = tri_cdf((i + 1) as f64, a, b, c).0;
        acc[i - first] += w * (next - prev);
        prev = next;
    }
}

/// For the adjoint: g_w = Σ_i ρ_i ΔF_i and ∂/∂u_k of w Σ_i ρ_i ΔF_i for the vertices in
/// their original order.
#[inline]
fn deposit_adjoint(rho: &[f64], first: usize, u: [f64; 3], w: f64) -> (f64, [f64; 3]) {
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&i, &j| u[i].total_cmp(&u[j]));
    let (a, b, c) = (u[idx[0]], u[idx[1]], u[idx[2]]);
    let lo_bin = first as f64;
    let hi_bin = (first + rho.len()) as f64;
    let at = |i: i64| -> f64 {
        if i < first as i64 || i >= (first + rho.len()) as i64 {
            0.0
        } else {
            rho[i as usize - first]
        }
    };
    if c - a < 1e-9 {
        let m = (0.5 * (a + c)).floor();
        return (at(m as i64), [0.0; 3]);
    }
    if c <= lo_bin || a >= hi_bin {
        return (0.0, [0.0; 3]);
    }
    // Σ_i ρ_i (F(i+1) − F(i)) = Σ_e F(e)(ρ_{e−1} − ρ_e) over the edges e inside (a, c).
    let e_lo = a.ceil() as i64;
    let e_hi = c.floor() as i64;
    let mut gw = 0.0;
    let mut gs = [0.0; 3];
    // Bins wholly above the last edge get F = 1 at their upper edge: the sum telescopes
    // to ρ at the bin holding c.
    for e in e_lo..=e_hi {
        let (f, d) = tri_cdf(e as f64, a, b, c);
        let delta = at(e - 1) - at(e);
        gw += f * delta;
        gs[0] += d[0] * delta;
        gs[1] += d[1] * delta;
        gs[2] += d[2] * delta;
    }
    // F(c⁺) = 1 in the bin containing c: + ρ at floor(c) (and F = 0 below a).
    gw += at(c.floor() as i64);
    let mut g = [0.0; 3];
    for k in 0..3 {
        g[idx[k]] = w * gs[k];
    }
    (gw, g)
}

/// The bins of the deposit of w·Tri(u) with their fractions ΔF_i and ∂ΔF_i/∂u_q (vertices
/// in their original order), calling `f(bin, fraction, d_fraction)` for every bin of the
/// span it touches.
#[inline]
fn deposit_jacobian(
    first: usize,
    len: usize,
    u: [f64; 3],
    mut f: impl FnMut(usize, f64, [f64; 3]),
) {
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&i, &j| u[i].total_cmp(&u[j]));
    let (a, b, c) = (u[idx[0]], u[idx[1]], u[idx[2]]);
    let lo_bin = first as f64;
    let hi_bin = (first + len) as f64;
    if c - a < 1e-9 || c <= lo_bin || a >= hi_bin {
        return;
    }
    let i_lo = a.max(lo_bin).floor() as usize;
    let i_hi = (c.min(hi_bin).ceil() as usize).min(first + len);
    let unsort = |d: [f64; 3]| {
        let mut g = [0.0; 3];
        for k in 0..3 {
            g[idx[k]] = d[k];
        }
        g
    };
    let (mut pf, pd) = tri_cdf(i_lo as f64, a, b, c);
    let mut pd = unsort(pd);
    for i in i_lo..i_hi {
        let (nf, nd) = tri_cdf((i + 1) as f64, a, b, c);
        let nd = unsort(nd);
        f(i, nf - pf, [nd[0] - pd[0], nd[1] - pd[1], nd[2] - pd[2]]);
        pf = nf;
        pd = nd;
    }
}

/// What [`evaluate_with`] computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Need {
    Value,
    Gradient,
    /// The gradient and the Gauss–Newton diagonal.
    Curvature,
}

/// The forward model's workspace for one evaluation.
pub struct Evaluation {
    /// Poisson negative log-likelihood Σ (μ − y ln μ) over the window (constant terms
    /// dropped) and the deviance 2 Σ [y ln(y/μ) − (y − μ)].
    pub nll: f64,
    pub deviance: f64,
    /// Gradients (None for a value-only evaluation).
    pub grad_depth: Option<Vec<f64>>,
    pub grad_albedo: Option<Vec<f64>>,
    pub grad_t0: f64,
    /// ∂NLL/∂K and ∂NLL/∂b.
    pub grad_scale: f64,
    pub grad_bias: f64,
    /// The Gauss–Newton diagonal Σ (∂μ/∂θ)²/μ of depths, albedos and t0, with the
    /// timing response left out of the derivative's spread (an overestimate; a
    /// preconditioner), when asked for.
    pub curv_depth: Option<Vec<f64>>,
    pub curv_albedo: Option<Vec<f64>>,
    pub curv_t0: f64,
    pub curv_bias: f64,
}

/// Lower bound on μ in the likelihood (a model with no background predicts exact zeros).
pub const MU_FLOOR: f64 = 1e-9;

/// τ_k over bins [first, first + len) for every transient (the noise-free S13 part, Γ
/// included, before the scale K).
pub fn render_tau(
    p: &Problem,
    hf: &HeightField,
    material: SurfaceMaterial,
    t0_m: f64,
    span: (usize, usize),
) -> Vec<Vec<f64>> {
    let tris = hf.triangles();
    let pos: Vec<DVec3> = (0..hf.n_nodes()).map(|n| hf.node_pos(n)).collect();
    let inv_bin = 1.0 / p.bin_m;
    let tol = p.tolerance;
    p.pairs
        .par_iter()
        .enumerate()
        .map(|(k, pair)| {
            let mut acc = vec![0.0; span.1 - span.0];
            for (cell, t) in &tris {
                let a = hf.albedo[*cell];
                if a == 0.0 {
                    continue;
                }
                let v = t.map(|i| V3::<f64>::cst(pos[i]));
                let to_bin = |x: f64| (x + t0_m - p.t_start_m) * inv_bin;
                for_each_piece(
                    v,
                    pair,
                    p.gamma[k],
                    a,
                    material,
                    tol,
                    p.bin_m,
                    to_bin,
                    |w, u| {
                        deposit(&mut acc, span.0, u, w);
                    },
                );
            }
            acc
        })
        .collect()
}

/// μ_k over the window from τ_k over `span`: K·(τ ∗ j) + b (`convolve_delay`'s sum).
fn expectation(
    tau: &[f64],
    span: (usize, usize),
    window: [usize; 2],
    inst: &Instrument,
) -> Vec<f64> {
    let (lo, w) = &inst.kernel;
    let mut mu = vec![0.0; window[1] - window[0]];
    for (j, &x) in tau.iter().enumerate() {
        if x == 0.0 {
            continue;
        }
        let s = (span.0 + j) as i64;
        for (i, &wi) in w.iter().enumerate() {
            let t = s + lo + i as i64;
            if t >= window[0] as i64 && t < window[1] as i64 {
                mu[t as usize - window[0]] += wi * x;
            }
        }
    }
    mu.iter_mut().for_each(|m| *m = inst.scale * *m + inst.bias);
    mu
}

/// Transients per block of the gradient reduction (fixed: the sum's order, and so its
/// bits, do not depend on the thread count).
const BLOCK: usize = 8;

/// The NLL (and with `gradient`, its exact gradient) of the counts under the model.
pub fn evaluate(
    p: &Problem,
    hf: &HeightField,
    material: SurfaceMaterial,
    inst: &Instrument,
    gradient: bool,
) -> Evaluation {
    evaluate_with(
        p,
        hf,
        material,
        inst,
        if gradient {
            Need::Gradient
        } else {
            Need::Value
        },
    )
}

/// [`evaluate`] with the choice of what to compute.
pub fn evaluate_with(
    p: &Problem,
    hf: &HeightField,
    material: SurfaceMaterial,
    inst: &Instrument,
    need: Need,
) -> Evaluation {
    let gradient = need != Need::Value;
    let curv = need == Need::Curvature;
    let span = model_span(p, inst);
    let tris = hf.triangles();
    let pos: Vec<DVec3> = (0..hf.n_nodes()).map(|n| hf.node_pos(n)).collect();
    let inv_bin = 1.0 / p.bin_m;
    let tol = p.tolerance;
    let nn = hf.n_nodes();
    let nc = hf.n_cells();
    let (klo, kw) = &inst.kernel;
    let wb = p.window;
    struct Part {
        nll: f64,
        dev: f64,
        gz: Vec<f64>,
        ga: Vec<f64>,
        gt0: f64,
        gk: f64,
        gb: f64,
        cz: Vec<f64>,
        ca: Vec<f64>,
        ct0: f64,
        cb: f64,
    }
    let n_blocks = p.pairs.len().div_ceil(BLOCK);
    let parts: Vec<Part> = (0..n_blocks)
        .into_par_iter()
        .map(|blk| {
            let mut part = Part {
                nll: 0.0,
                dev: 0.0,
                gz: if gradient { vec![0.0; nn] } else { Vec::new() },
                ga: if gradient { vec![0.0; nc] } else { Vec::new() },
                gt0: 0.0,
                gk: 0.0,
                gb: 0.0,
                cz: if curv { vec![0.0; nn] } else { Vec::new() },
                ca: if curv { vec![0.0; nc] } else { Vec::new() },
                ct0: 0.0,
                cb: 0.0,
            };
            let k_end = ((blk + 1) * BLOCK).min(p.pairs.len());
            for k in blk * BLOCK..k_end {
                let pair = &p.pairs[k];
                let g = p.gamma[k];
                // Forward: τ over the span.
                let mut tau = vec![0.0; span.1 - span.0];
                for (cell, t) in &tris {
                    let a = hf.albedo[*cell];
                    if a == 0.0 {
                        continue;
                    }
                    let v = t.map(|i| V3::<f64>::cst(pos[i]));
                    let to_bin = |x: f64| (x + inst.t0_m - p.t_start_m) * inv_bin;
                    for_each_piece(v, pair, g, a, material, tol, p.bin_m, to_bin, |w, u| {
                        deposit(&mut tau, span.0, u, w);
                    });
                }
                let mu = expectation(&tau, span, wb, inst);
                let y = &p.counts[k * p.bins + wb[0]..k * p.bins + wb[1]];
                let mut r = vec![0.0; mu.len()];
                for (i, (&m, &yv)) in mu.iter().zip(y).enumerate() {
                    let m = m.max(MU_FLOOR);
                    part.nll += m - yv * m.ln();
                    part.dev += 2.0 * (if yv > 0.0 { yv * (yv / m).ln() } else { 0.0 } - (yv - m));
                    r[i] = 1.0 - yv / m;
                }
                if !gradient {
                    continue;
                }
                // ∂/∂b and ∂/∂K.
                part.gb += r.iter().sum::<f64>();
                // 1/μ on the span's bins (inside the window), for the curvature.
                let inv_mu: Vec<f64> = if curv {
                    part.cb += mu.iter().map(|m| 1.0 / m.max(0.01)).sum::<f64>();
                    (span.0..span.1)
                        .map(|t| {
                            if t >= wb[0] && t < wb[1] {
                                1.0 / mu[t - wb[0]].max(0.01)
                            } else {
                                0.0
                            }
                        })
                        .collect()
                } else {
                    Vec::new()
                };
                let mut dtau_dt0 = if curv {
                    vec![0.0; span.1 - span.0]
                } else {
                    Vec::new()
                };
                // ρ = K·jᵀ r over the span (adjoint of the convolution).
                let mut rho = vec![0.0; span.1 - span.0];
                let mut conv_r = 0.0;
                for (j, rj) in rho.iter_mut().enumerate() {
                    let s = (span.0 + j) as i64;
                    let mut acc = 0.0;
                    for (i, &wi) in kw.iter().enumerate() {
                        let t = s + klo + i as i64;
                        if t >= wb[0] as i64 && t < wb[1] as i64 {
                            acc += wi * r[t as usize - wb[0]];
                        }
                    }
                    conv_r += acc * tau[j];
                    *rj = inst.scale * acc;
                }
                part.gk += conv_r;
                // Reverse through the deposits, forward duals through the weights.
                for (cell, t) in &tris {
                    let a = hf.albedo[*cell];
                    let vd = [0, 1, 2].map(|q| {
                        let pp = pos[t[q]];
                        V3::new(Dual3::cst(pp.x), Dual3::cst(pp.y), Dual3::var(pp.z, q))
                    });
                    // Pieces at albedo 1 (the weight is linear in albedo); w and u carry
                    // their derivatives with respect to the triangle's three depths.
                    let to_bin = |x: Dual3| (x + (inst.t0_m - p.t_start_m)) * inv_bin;
                    let k2 = inst.scale * inst.scale;
                    for_each_piece(
                        vd,
                        pair,
                        g,
                        1.0,
                        material,
                        tol,
                        p.bin_m,
                        to_bin,
                        |w1, ud| {
                            let u = ud.map(|x| x.v);
                            let (gw, gu) = deposit_adjoint(&rho, span.0, u, a * w1.v);
                            part.ga[*cell] += gw * w1.v;
                            for q in 0..3 {
                                let mut g_u = 0.0;
                                for m in 0..3 {
                                    g_u += gu[m] * ud[m].d[q];
                                }
                                part.gz[t[q]] += gw * a * w1.d[q] + g_u;
                            }
                            part.gt0 += (gu[0] + gu[1] + gu[2]) * inv_bin;
                            if curv {
                                let wv = a * w1.v;
                                deposit_jacobian(span.0, span.1 - span.0, u, |i, fr, dfr| {
                                    let im = inv_mu[i - span.0];
                                    part.ca[*cell] += k2 * (w1.v * fr).powi(2) * im;
                                    for q in 0..3 {
                                        let mut du = 0.0;
                                        for m in 0..3 {
                                            du += dfr[m] * ud[m].d[q];
                                        }
                                        let dz = a * w1.d[q] * fr + wv * du;
                                        part.cz[t[q]] += k2 * dz * dz * im;
                                    }
                                    dtau_dt0[i - span.0] +=
                                        wv * (dfr[0] + dfr[1] + dfr[2]) * inv_bin;
                                });
                            }
                        },
                    );
                }
                if curv {
                    part.ct0 += dtau_dt0
                        .iter()
                        .zip(&inv_mu)
                        .map(|(d, im)| (inst.scale * d).powi(2) * im)
                        .sum::<f64>();
                }
            }
            part
        })
        .collect();
    let mut out = Evaluation {
        nll: 0.0,
        deviance: 0.0,
        grad_depth: gradient.then(|| vec![0.0; nn]),
        grad_albedo: gradient.then(|| vec![0.0; nc]),
        grad_t0: 0.0,
        grad_scale: 0.0,
        grad_bias: 0.0,
        curv_depth: curv.then(|| vec![0.0; nn]),
        curv_albedo: curv.then(|| vec![0.0; nc]),
        curv_t0: 0.0,
        curv_bias: 0.0,
    };
    for part in parts {
        out.curv_t0 += part.ct0;
        out.curv_bias += part.cb;
        if let (Some(cz), Some(ca)) = (out.curv_depth.as_mut(), out.curv_albedo.as_mut()) {
            cz.iter_mut().zip(&part.cz).for_each(|(o, v)| *o += v);
            ca.iter_mut().zip(&part.ca).for_each(|(o, v)| *o += v);
        }
        out.nll += part.nll;
        out.deviance += part.dev;
        out.grad_t0 += part.gt0;
        out.grad_scale += part.gk;
        out.grad_bias += part.gb;
        if let (Some(gz), Some(ga)) = (out.grad_depth.as_mut(), out.grad_albedo.as_mut()) {
            gz.iter_mut().zip(&part.gz).for_each(|(o, v)| *o += v);
            ga.iter_mut().zip(&part.ga).for_each(|(o, v)| *o += v);
        }
    }
    out
}

/// The model's expectation μ over the whole axis of every transient (for pictures and
/// the re-render check), transient-major.
pub fn expected_counts(
    p: &Problem,
    hf: &HeightField,
    material: SurfaceMaterial,
    inst: &Instrument,
) -> Vec<f64> {
    let full = Problem {
        window: [0, p.bins],
        ..p.clone()
    };
    let span = model_span(&full, inst);
    let tau = render_tau(&full, hf, material, inst.t0_m, span);
    tau.iter()
        .flat_map(|t| expectation(t, span, [0, p.bins], inst))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdf_derivatives_match_finite_differences() {
        let (a, b, c) = (1.3, 2.1, 4.7);
        for t in [1.5, 2.0, 2.5, 4.0] {
            let (_, d) = tri_cdf(t, a, b, c);
            let h = 1e-7;
            let fd = [
                (tri_cdf(t, a + h, b, c).0 - tri_cdf(t, a - h, b, c).0) / (2.0 * h),
                (tri_cdf(t, a, b + h, c).0 - tri_cdf(t, a, b - h, c).0) / (2.0 * h),
                (tri_cdf(t, a, b, c + h).0 - tri_cdf(t, a, b, c - h).0) / (2.0 * h),
            ];
            for q in 0..3 {
                assert!(
                    (d[q] - fd[q]).abs() < 1e-6,
                    "t {t} d{q} {} vs {}",
                    d[q],
                    fd[q]
                );
            }
        }
    }

    #[test]
    fn deposit_adjoint_is_the_derivative_of_the_deposit() {
        let rho: Vec<f64> = (0..12).map(|i| ((i * 7) % 5) as f64 - 1.7).collect();
        let first = 3;
        let u = [5.2, 9.9, 7.4];
        let w = 1.7;
        let val = |u: [f64; 3], w: f64| {
            let mut acc = vec![0.0; rho.len()];
            deposit(&mut acc, first, u, w);
            acc.iter().zip(&rho).map(|(a, r)| a * r).sum::<f64>()
        };
        let (gw, gu) = deposit_adjoint(&rho, first, u, w);
        assert!((gw - val(u, 1.0)).abs() < 1e-12, "{gw} vs {}", val(u, 1.0));
        for q in 0..3 {
            let h = 1e-6;
            let mut up = u;
            let mut um = u;
            up[q] += h;
            um[q] -= h;
            let fd = (val(up, w) - val(um, w)) / (2.0 * h);
            assert!((gu[q] - fd).abs() < 1e-6, "u{q}: {} vs {fd}", gu[q]);
        }
    }
}
