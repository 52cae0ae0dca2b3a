//! The simplified forward models users render with because they are fast, expressed
//! against the full Eq. S13 renderer so that what each simplification costs can be
//! measured (see `docs/validation.md` and `nlos validate`).
//!
//! * [`algorithm1`]: the supplement's Algorithm 1 (transient simulation). Per confocal
//!   scan point s, a depth map D(u,v) and an intensity map L(u,v) seen from s, and every
//!   pixel added to the single bin round(2D/c).
//! * [`linear_confocal`]: the linear confocal model of Eq. S22 as a renderer mode, i.e.
//!   the full renderer with the terms S22 drops switched off ([`s22_terms`]).
//! * [`S22Operator`]: the same model as a matrix-free linear operator τ = Ψ f over the
//!   per-triangle albedos of a mesh, with its exact adjoint.
//!
//! ## Algorithm 1: what the supplement says and what it leaves unsaid
//!
//! The supplement gives the loop (`t = round(2·D(u,v)/c); τ(t; s) += L(u,v)`) but not the
//! camera, the meaning of L, or the time convention. The choices made here:
//!
//! * **Camera.** A virtual camera at s looking along the wall normal n_s over the whole
//!   hemisphere, with the Lambert azimuthal *equal-area* projection: pixel centre (x, y)
//!   of a `resolution × resolution` grid over [−1, 1]², r² = x² + y² < 1, looks along
//!   ω = (x√(2−r²), y√(2−r²), 1−r²) in the frame (t, b, n_s) (cos θ = 1 − r²). Every pixel
//!   subtends the same solid angle ΔΩ = 2·(2/res)² sr (the unit disk, area π, maps onto
//!   2π sr). Pixels outside the disk are unused. One ray per pixel centre, no
//!   anti-aliasing (as a depth camera would give).
//! * **Depth.** D(u,v) = distance to the closest hit along ω through the scene's BVH
//!   ([`crate::bvh::Occluders::closest_hit`]), every triangle included. Visibility is
//!   therefore intrinsic and only from s (which is all of v(p; s, s) for l = s); a pixel
//!   that hits the wall or nothing contributes nothing.
//! * **Intensity.** L(u,v) is the Eq. S13 integrand integrated over the surface seen
//!   through the pixel, evaluated at its centre ray:
//!   L = Γ(s) · f(p; ω_s→p, ω_p→s) · g(p; s, s) · ΔA, with g of Eq. S15 (v = 1: the hit is
//!   visible by construction) and ΔA = D² ΔΩ / (ω_p→s·n_p) the surface area the pixel
//!   covers. For the default terms that is L = Γ f (ω_p→s·n_p)(ω_s→p·n_s)² ΔΩ / D², so
//!   Σ_pixels L → τ's total of Eq. S13 as the resolution grows. The job's term toggles
//!   apply (the same integrand as the renderer), except `visibility`, which Algorithm 1
//!   cannot switch off (the depth map sees the first surface only).
//! * **Time.** The supplement's τ(t) is a sequence of samples at instants t·Δ; on this
//!   workspace's histogram axis (bin i covers [t₀ + iΔ, t₀ + (i+1)Δ)) a sample instant is a
//!   bin centre, so "the nearest bin" is i = round((path − t₀)/Δ − ½)
//!   ([`BinRule::NearestCentre`], the default): every pixel lands within half a bin of
//!   its exact path 2D (+ the device legs when the axis counts them). Read literally on
//!   a bin-start axis, i = round((path − t₀)/Δ) ([`BinRule::Literal`]) delays the signal
//!   by half a bin on average. Either way a pixel's whole weight goes into one bin: a
//!   surface whose path changes by more than a bin across a pixel leaves gaps (temporal
//!   aliasing), which the full renderer's exact footprint spreading does not.
//! * The output is τ with Γ applied and without the sensor (compare it with
//!   [`crate::RenderOutput::transient`]).

use crate::error::RenderError;
use crate::kit::{Accumulator, Prepared};
use crate::render::{render_with, RenderOptions, Visibility};
use crate::world::{Gamma, RenderJob, Terms};
use glam::DVec3;
use nlos_core::{Capture, CaptureMode};
use rayon::prelude::*;
use std::f64::consts::PI;

/// Rays start this far from s (the wall's own triangles sit 1e-5 m behind its plane).
const RAY_TMIN_M: f64 = 1e-4;

/// How a pixel's path length is turned into a bin index (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BinRule {
    /// i = round((path − t₀)/Δ − ½): the bin whose centre is nearest (|error| ≤ Δ/2).
    #[default]
    NearestCentre,
    /// i = round((path − t₀)/Δ): Algorithm 1 read on a bin-start axis (+Δ/2 bias on average).
    Literal,
}

impl BinRule {
    /// The bin of a continuous bin coordinate `u` (bin i spans [i, i+1)).
    #[inline]
    pub fn bin(self, u: f64) -> i64 {
        match self {
            BinRule::NearestCentre => (u - 0.5).round() as i64,
            BinRule::Literal => u.round() as i64,
        }
    }
}

/// Options of [`algorithm1`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Algorithm1Options {
    /// Pixels per side of the hemispherical depth/intensity maps.
    pub resolution: usize,
    pub bin_rule: BinRule,
}

impl Default for Algorithm1Options {
    fn default() -> Self {
        Self {
            resolution: 512,
            bin_rule: BinRule::NearestCentre,
        }
    }
}

/// The maps Algorithm 1 uses at one scan point (row-major, `resolution²` pixels).
#[derive(Debug, Clone)]
pub struct PixelMaps {
    pub resolution: usize,
    /// Pixel view directions (zero outside the hemisphere's disk).
    pub direction: Vec<DVec3>,
    /// D(u,v), metres; NaN where the pixel sees no hidden surface.
    pub depth_m: Vec<f64>,
    /// L(u,v): the pixel's share of τ (Γ applied); 0 where nothing is seen.
    pub intensity: Vec<f64>,
    /// The pixel's exact optical path (2D plus device legs when counted); NaN if no hit.
    pub path_m: Vec<f64>,
    /// The bin Algorithm 1 adds L to (may lie outside the window); `None` if no hit.
    pub bin: Vec<Option<i64>>,
    /// Solid angle of every pixel, sr.
    pub pixel_solid_angle_sr: f64,
}

/// Unit direction of pixel (i, j) in the camera frame (z = wall normal), equal-area
/// hemisphere; `None` outside the disk.
#[inline]
pub fn hemisphere_direction(res: usize, i: usize, j: usize) -> Option<DVec3> {
    let x = (i as f64 + 0.5) / res as f64 * 2.0 - 1.0;
    let y = (j as f64 + 0.5) / res as f64 * 2.0 - 1.0;
    let r2 = x * x + y * y;
    if r2 >= 1.0 {
        return None;
    }
    let q = (2.0 - r2).sqrt();
    Some(DVec3::new(x * q, y * q, 1.0 - r2))
}

/// ΔΩ of every pixel of the equal-area hemisphere map: 2·(2/res)² sr.
pub fn pixel_solid_angle_sr(res: usize) -> f64 {
    2.0 * (2.0 / res as f64).powi(2)
}

fn camera_frame(n: DVec3) -> (DVec3, DVec3, DVec3) {
    let n = n.normalize();
    let t = if n.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let t = (t - n * t.dot(n)).normalize();
    (t, n.cross(t), n)
}

fn check_confocal(job: &RenderJob, what: &str) -> Result<(), RenderError> {
    if job.setup.mode != CaptureMode::Confocal {
        return Err(RenderError::Settings(format!(
            "{what} is a confocal model (l = s); the capture is {:?}",
            job.setup.mode
        )));
    }
    if let Gamma::Map(m) = &job.gamma {
        if m.len() != job.setup.sensors.len() {
            return Err(RenderError::Gamma(format!(
                "the map has {} values for {} sensor points",
                m.len(),
                job.setup.sensors.len()
            )));
        }
    }
    Ok(())
}

fn pool(threads: usize) -> Result<rayon::ThreadPool, RenderError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|source| RenderError::ThreadPool { threads, source })
}

/// Walks every pixel of the map at scan point `k`, calling `visit(pixel, dir, hit)` with
/// `hit = Some((D, path, L))`.
fn walk_pixels(
    prep: &Prepared,
    k: usize,
    res: usize,
    mut visit: impl FnMut(usize, DVec3, Option<(f64, f64, f64)>),
) {
    let pair = prep.pair(k);
    let (t, b, n) = camera_frame(pair.ns);
    let d_omega = pixel_solid_angle_sr(res);
    for j in 0..res {
        for i in 0..res {
            let px = j * res + i;
            let Some(w) = hemisphere_direction(res, i, j) else {
                visit(px, DVec3::ZERO, None);
                continue;
            };
            let dir = (t * w.x + b * w.y + n * w.z).normalize();
            let hit = prep
                .occ
                .closest_hit(pair.s, dir, RAY_TMIN_M)
                .and_then(|(id, d)| {
                    let h = prep.hidden_of_input[id];
                    if h == u32::MAX {
                        return None; // The wall (or a degenerate triangle).
                    }
                    let tri = &prep.hidden[h as usize];
                    let p = pair.s + dir * d;
                    let nf = if tri.n.dot(-dir) >= 0.0 {
                        tri.n
                    } else {
                        -tri.n
                    };
                    let cos_p = nf.dot(-dir);
                    if cos_p.is_nan() || cos_p <= 1e-12 {
                        return None;
                    }
                    // ΔA = D² ΔΩ / (ω_p→s·n_p); L = Γ(s) f g ΔA (Eq. S13, S15 with v = 1).
                    let area = d * d * d_omega / cos_p;
                    let l = pair.gamma * prep.integrand(&pair, p, nf, &tri.material) * area;
                    Some((d, prep.path(&pair, p), l))
                });
            visit(px, dir, hit);
        }
    }
}

/// D(u,v), L(u,v) and the Algorithm 1 bin of every pixel at confocal scan point `k`.
pub fn pixel_maps(
    job: &RenderJob,
    k: usize,
    opts: &Algorithm1Options,
) -> Result<PixelMaps, RenderError> {
    check_confocal(job, "Algorithm 1")?;
    let empty = job.setup.empty_capture()?;
    if k >= empty.n_transients() {
        return Err(RenderError::Settings(format!(
            "scan point {k} of {}",
            empty.n_transients()
        )));
    }
    let res = opts.resolution.max(2);
    let prep = Prepared::new(job, &empty)?;
    let n = res * res;
    let mut m = PixelMaps {
        resolution: res,
        direction: vec![DVec3::ZERO; n],
        depth_m: vec![f64::NAN; n],
        intensity: vec![0.0; n],
        path_m: vec![f64::NAN; n],
        bin: vec![None; n],
        pixel_solid_angle_sr: pixel_solid_angle_sr(res),
    };
    let time = job.setup.time;
    walk_pixels(&prep, k, res, |px, dir, hit| {
        m.direction[px] = dir;
        if let Some((d, path, l)) = hit {
            m.depth_m[px] = d;
            m.path_m[px] = path;
            m.intensity[px] = l;
            m.bin[px] = Some(opts.bin_rule.bin(time.bin_coord(path)));
        }
    });
    Ok(m)
}

/// The supplement's Algorithm 1 over every confocal scan point of `job`:
/// τ(round(2D(u,v)/c); s) += L(u,v) (see the module docs for D, L and the rounding).
/// Returns τ with Γ applied, before the sensor.
pub fn algorithm1(job: &RenderJob, opts: &Algorithm1Options) -> Result<Capture, RenderError> {
    check_confocal(job, "Algorithm 1")?;
    let empty = job.setup.empty_capture()?;
    let res = opts.resolution.max(2);
    let time = job.setup.time;
    let bins = time.bins;
    let rows: Vec<Vec<f64>> =
        pool(job.settings.threads)?.install(|| -> Result<_, RenderError> {
            let prep = Prepared::new(job, &empty)?;
            Ok((0..empty.n_transients())
                .into_par_iter()
                .map(|k| {
                    let mut row = vec![0.0f64; bins];
                    walk_pixels(&prep, k, res, |_, _, hit| {
                        if let Some((_, path, l)) = hit {
                            let i = opts.bin_rule.bin(time.bin_coord(path));
                            if i >= 0 && (i as usize) < bins && l > 0.0 {
                                row[i as usize] += l;
                            }
                        }
                    });
                    row
                })
                .collect())
        })?;
    let mut cap = empty;
    for (k, row) in rows.iter().enumerate() {
        cap.transient_mut(k)
            .iter_mut()
            .zip(row)
            .for_each(|(o, &v)| *o = v as f32);
    }
    Ok(cap)
}

/// The terms of Eq. S22 (g = 1/|p−s|⁴ confocally, view-independent albedo, no visibility,
/// no inter-reflection, no cosines); Γ(s) variation and the device legs are kept from
/// `base`, since S22's Ψ is built on the same Γ map and time axis.
pub fn s22_terms(base: Terms) -> Terms {
    Terms {
        wall_cos_laser: false,
        wall_cos_sensor: false,
        object_cos_laser: false,
        object_cos_sensor: false,
        falloff_laser: true,
        falloff_sensor: true,
        visibility: false,
        brdf_view_dependence: false,
        interreflection: false,
        gamma_variation: base.gamma_variation,
        device_leg_delays: base.device_leg_delays,
    }
}

/// `job` with the S22 terms ([`s22_terms`]); confocal captures only.
pub fn linear_confocal_job(job: &RenderJob) -> Result<RenderJob, RenderError> {
    check_confocal(job, "the linear confocal model of Eq. S22")?;
    let mut j = job.clone();
    j.settings.terms = s22_terms(job.settings.terms);
    Ok(j)
}

/// Eq. S22 (τ = Ψ f) as a renderer mode: the full renderer with the S22 terms.
/// Returns τ with Γ applied, before the sensor.
pub fn linear_confocal(job: &RenderJob) -> Result<Capture, RenderError> {
    let j = linear_confocal_job(job)?;
    let opts = RenderOptions {
        visibility: Visibility::ShadowRays,
        ..Default::default()
    };
    Ok(render_with(&j, &opts, &|_, _| {})?.transient)
}

/// One surface element of [`S22Operator`].
#[derive(Debug, Clone, Copy)]
struct Piece {
    v: [DVec3; 3],
    centroid: DVec3,
    area: f64,
    unknown: usize,
}

/// Eq. S22 as a matrix-free operator over the per-triangle albedos ρ_j of the job's
/// hidden surfaces (view-independent f = ρ_j/π):
/// τ(t; s) = Γ(s) Σ_j ρ_j/π ∫_{T_j} δ(t − 2|p−s|/c) / |p−s|⁴ dA.
///
/// Each triangle is split uniformly until its pieces' edges are at most `max_edge_m`; a
/// piece's weight (at its centroid) is spread over its path footprint with the same
/// exact triangular density the deterministic renderer uses. The adjoint applies the
/// transposed weights, so ⟨Ψx, y⟩ = ⟨x, Ψᵀy⟩ to rounding.
pub struct S22Operator {
    pieces: Vec<Piece>,
    unknowns: usize,
    /// The job's diffuse albedo per unknown (its "true" f).
    albedo: Vec<f64>,
    scan: Vec<(DVec3, DVec3, f64, f64)>,
    empty: Capture,
}

impl S22Operator {
    pub fn new(job: &RenderJob, max_edge_m: f64) -> Result<Self, RenderError> {
        check_confocal(job, "the S22 operator")?;
        if max_edge_m.is_nan() || max_edge_m <= 0.0 {
            return Err(RenderError::Settings(format!(
                "max_edge_m must be > 0, got {max_edge_m}"
            )));
        }
        let j = linear_confocal_job(job)?;
        let empty = j.setup.empty_capture()?;
        let prep = Prepared::new(&j, &empty)?;
        let mut pieces = Vec::new();
        let mut albedo = Vec::with_capacity(prep.hidden.len());
        for (u, tri) in prep.hidden.iter().enumerate() {
            albedo.push(tri.material.diffuse_albedo());
            let edge = (0..3)
                .map(|i| (tri.v[i] - tri.v[(i + 1) % 3]).length())
                .fold(0.0, f64::max);
            let mut level = 0;
            while edge / (1u64 << level) as f64 > max_edge_m && level < 10 {
                level += 1;
            }
            let m = 1usize << level;
            // Uniform barycentric grid: m² sub-triangles.
            let at = |a: usize, b: usize| {
                let (fa, fb) = (a as f64 / m as f64, b as f64 / m as f64);
                tri.v[0] + (tri.v[1] - tri.v[0]) * fa + (tri.v[2] - tri.v[0]) * fb
            };
            let a_sub = tri.area / (m * m) as f64;
            for a in 0..m {
                for b in 0..m - a {
                    let mut push = |v: [DVec3; 3]| {
                        pieces.push(Piece {
                            v,
                            centroid: (v[0] + v[1] + v[2]) / 3.0,
                            area: a_sub,
                            unknown: u,
                        })
                    };
                    push([at(a, b), at(a + 1, b), at(a, b + 1)]);
                    if a + b + 1 < m {
                        push([at(a + 1, b), at(a + 1, b + 1), at(a, b + 1)]);
                    }
                }
            }
        }
        let scan = (0..empty.n_transients())
            .map(|k| {
                let p = prep.pair(k);
                (p.s, p.ns, p.gamma, p.offset_m)
            })
            .collect();
        Ok(Self {
            pieces,
            unknowns: prep.hidden.len(),
            albedo,
            scan,
            empty,
        })
    }

    /// Number of unknowns (the job's non-degenerate hidden triangles, in input order).
    pub fn unknowns(&self) -> usize {
        self.unknowns
    }

    /// The job's own (diffuse) albedo per unknown.
    pub fn job_albedo(&self) -> &[f64] {
        &self.albedo
    }

    /// Visits every (bin, weight per unit albedo) of piece `p` at scan point `k`.
    fn piece_bins(
        &self,
        k: usize,
        p: &Piece,
        acc: &mut Accumulator,
        out: &mut impl FnMut(usize, f64),
    ) {
        let (s, ns, gamma, offset) = self.scan[k];
        let d = p.centroid - s;
        if d.dot(ns) <= 0.0 {
            return; // Behind the wall at s (the renderer's side test).
        }
        // w = Γ(s) (1/π) A / |p−s|⁴
        let w = gamma / PI * p.area / d.length_squared().powi(2);
        let time = self.empty.time;
        let u = p.v.map(|v| time.bin_coord(2.0 * (v - s).length() + offset));
        // The accumulator is all zeros on entry; only the footprint's bins are touched.
        acc.deposit_triangular(u, w);
        let n = acc.bins.len();
        let lo = (u[0].min(u[1]).min(u[2]).floor().max(0.0) as usize).min(n);
        let hi = (u[0].max(u[1]).max(u[2]).ceil().max(0.0) as usize + 1).min(n);
        for i in lo..hi {
            let v = std::mem::take(&mut acc.bins[i]);
            if v != 0.0 {
                out(i, v);
            }
        }
    }

    /// Ψ f: the capture of albedos `f` (one per unknown).
    pub fn forward(&self, f: &[f64]) -> Result<Capture, RenderError> {
        if f.len() != self.unknowns {
            return Err(RenderError::Settings(format!(
                "{} albedos for {} unknowns",
                f.len(),
                self.unknowns
            )));
        }
        let bins = self.empty.time.bins;
        let rows: Vec<Vec<f64>> = (0..self.scan.len())
            .into_par_iter()
            .map(|k| {
                let mut row = vec![0.0; bins];
                let mut acc = Accumulator::new(bins);
                for p in &self.pieces {
                    let x = f[p.unknown];
                    if x != 0.0 {
                        self.piece_bins(k, p, &mut acc, &mut |i, w| row[i] += x * w);
                    }
                }
                row
            })
            .collect();
        let mut cap = self.empty.clone();
        for (k, row) in rows.iter().enumerate() {
            cap.transient_mut(k)
                .iter_mut()
                .zip(row)
                .for_each(|(o, &v)| *o = v as f32);
        }
        Ok(cap)
    }

    /// Ψᵀ y, in f64 (y given as a capture of this operator's geometry and time axis).
    pub fn adjoint(&self, y: &Capture) -> Result<Vec<f64>, RenderError> {
        if y.time != self.empty.time || y.n_transients() != self.scan.len() {
            return Err(RenderError::Settings(
                "adjoint input does not match the operator's capture".into(),
            ));
        }
        let bins = self.empty.time.bins;
        let parts: Vec<Vec<f64>> = (0..self.scan.len())
            .into_par_iter()
            .map(|k| {
                let mut g = vec![0.0; self.unknowns];
                let mut acc = Accumulator::new(bins);
                let yk = y.transient(k);
                for p in &self.pieces {
                    self.piece_bins(k, p, &mut acc, &mut |i, w| g[p.unknown] += w * yk[i] as f64);
                }
                g
            })
            .collect();
        let mut g = vec![0.0; self.unknowns];
        for part in parts {
            g.iter_mut().zip(part).for_each(|(a, b)| *a += b);
        }
        Ok(g)
    }
}
