//! The matrix-free linear model of Eq. S22, τ = Ψ f, and its exact adjoint.

use crate::frame::{pair_geometry, PairGeom, WallFrame};
use crate::volume::{Volume, VolumeBox};
use crate::FitError;
use nlos_core::{numerics::convolve_delay_f32, Capture, JitterModel, TimeAxis};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The geometric attenuation g(p; l, s) a voxel's albedo is multiplied by (Eq. S15 with
/// v = 1 and a view-independent BRDF, as Eq. S22 assumes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Falloff {
    /// g = 1: plain backprojection weights.
    None,
    /// g = 1 / (|p−l|² |p−s|²); in the confocal case 1/|p−s|⁴ (the S22 form).
    #[default]
    InverseSquare,
    /// The full S15 attenuation with the wall cosines at l and s and a voxel normal facing
    /// the wall: g = cos_l cos_p,l cos_s cos_p,s / (|p−l|² |p−s|²).
    InverseSquareCosine,
}

/// A linear model τ = Ψf of Eq. S22 with its adjoint, as the Poisson-TV solver
/// ([`crate::poisson_tv`]) sees it: a volume of `dims` voxels, measurements in rows of
/// `row_len()` samples of which `bin_range()` are modelled. [`Operator`] (any scan) and
/// [`crate::ConfocalOperator`] (the confocal-grid fast path) implement it.
pub trait LinearModel: Sync {
    fn dims(&self) -> [usize; 3];
    fn n_voxels(&self) -> usize {
        self.dims().iter().product()
    }
    /// Samples per measured row (bins of one transient).
    fn row_len(&self) -> usize;
    fn n_measurements(&self) -> usize;
    /// Half-open range of each row's samples that are modelled (the rest are zero).
    fn bin_range(&self) -> [usize; 2];
    fn forward(&self, f: &[f32]) -> Vec<f32>;
    fn adjoint(&self, tau: &[f32]) -> Vec<f32>;
}

impl LinearModel for Operator {
    fn dims(&self) -> [usize; 3] {
        self.dims
    }
    fn row_len(&self) -> usize {
        self.time.bins
    }
    fn n_measurements(&self) -> usize {
        Operator::n_measurements(self)
    }
    fn bin_range(&self) -> [usize; 2] {
        self.bin_range
    }
    fn forward(&self, f: &[f32]) -> Vec<f32> {
        Operator::forward(self, f)
    }
    fn adjoint(&self, tau: &[f32]) -> Vec<f32> {
        Operator::adjoint(self, tau)
    }
}

/// Ψ of Eq. S22 for a capture's geometry and a voxel grid.
///
/// Voxel p adds `f_p · g(p; l, s)` at path `|l−p| + |p−s|` (+ the device legs if the time
/// axis counts them), split between the two bins whose centres bracket that path by
/// linear interpolation, then (optionally) convolved with the sensor's timing response
/// j of Eq. S19 (the `τ * j` of Eq. S18). Bins outside `bin_range` are zero. The adjoint
/// applies the transposes of the same weights in reverse order, so ⟨Ψx, y⟩ = ⟨x, Ψᵀy⟩
/// holds to rounding.
#[derive(Debug, Clone)]
pub struct Operator {
    pub frame: WallFrame,
    pub geom: Vec<PairGeom>,
    pub time: TimeAxis,
    pub bin_range: [usize; 2],
    pub dims: [usize; 3],
    pub bbox: VolumeBox,
    pub falloff: Falloff,
    jitter: Option<(i64, Vec<f64>)>,
    xs: Vec<f64>,
    ys: Vec<f64>,
    zs: Vec<f64>,
}

impl Operator {
    /// Builds Ψ for `cap` onto `dims` voxels over `bbox` (wall frame). `jitter` folds the
    /// timing response into Ψ; `bin_range` is the half-open range of bins that are modelled.
    pub fn new(
        cap: &Capture,
        dims: [usize; 3],
        bbox: VolumeBox,
        falloff: Falloff,
        jitter: Option<&JitterModel>,
        bin_range: [usize; 2],
    ) -> Result<Self, FitError> {
        let frame = WallFrame::from_capture(cap)?;
        Self::with_frame(cap, frame, dims, bbox, falloff, jitter, bin_range)
    }

    pub fn with_frame(
        cap: &Capture,
        frame: WallFrame,
        dims: [usize; 3],
        bbox: VolumeBox,
        falloff: Falloff,
        jitter: Option<&JitterModel>,
        bin_range: [usize; 2],
    ) -> Result<Self, FitError> {
        crate::check_capture(cap)?;
        let grid = Volume::zeros(dims, bbox)?;
        if bin_range[0] >= bin_range[1] || bin_range[1] > cap.time.bins {
            return Err(FitError::Param {
                name: "bin_range",
                why: format!(
                    "{bin_range:?} is empty or past the {} bins of the capture",
                    cap.time.bins
                ),
            });
        }
        let jitter = match jitter {
            Some(j) => {
                j.validate()?;
                Some(j.kernel(cap.time.bin_width_ps()))
            }
            None => None,
        };
        Ok(Self {
            frame,
            geom: pair_geometry(cap, &frame),
            time: cap.time,
            bin_range,
            dims,
            bbox,
            falloff,
            jitter,
            xs: grid.centres(0),
            ys: grid.centres(1),
            zs: grid.centres(2),
        })
    }

    pub fn n_voxels(&self) -> usize {
        self.dims.iter().product()
    }
    pub fn n_measurements(&self) -> usize {
        self.geom.len() * self.time.bins
    }

    /// Visits the taps of voxel column (ix, iy) for transient `g`: for each depth index
    /// whose path falls inside the histogram, `visit(iz, i0, frac, w)` with the lower bin
    /// `i0`, the interpolation fraction toward `i0 + 1` and the attenuation g. Forward and
    /// adjoint both go through here, so they use bit-identical weights.
    #[inline(always)]
    fn column_taps(
        &self,
        g: &PairGeom,
        ix: usize,
        iy: usize,
        mut visit: impl FnMut(usize, usize, f64, f64),
    ) {
        let (x, y) = (self.xs[ix], self.ys[iy]);
        let (lx, ly, sx, sy) = (x - g.l.x, y - g.l.y, x - g.s.x, y - g.s.y);
        let lat_l = lx * lx + ly * ly;
        let lat_s = sx * sx + sy * sy;
        let confocal = g.l == g.s;
        let inv_w = 1.0 / self.time.bin_width_m;
        // Bin centres sit at integer coordinates.
        let b0 = (g.offset_m - self.time.t_start_m) * inv_w - 0.5;
        let last = self.time.bins - 1;
        for (iz, &z) in self.zs.iter().enumerate() {
            let (dlz, dsz) = (z - g.l.z, z - g.s.z);
            let rl2 = lat_l + dlz * dlz;
            let rl = rl2.sqrt();
            let (rs2, rs) = if confocal {
                (rl2, rl)
            } else {
                let r2 = lat_s + dsz * dsz;
                (r2, r2.sqrt())
            };
            let b = (rl + rs) * inv_w + b0;
            if b < 0.0 {
                continue;
            }
            let i0 = b as usize;
            if i0 >= last {
                continue;
            }
            let frac = b - i0 as f64;
            let w = match self.falloff {
                Falloff::None => 1.0,
                Falloff::InverseSquare => 1.0 / (rl2 * rs2).max(1e-12),
                Falloff::InverseSquareCosine => {
                    // Eq. S15: cosines at the wall points and at the voxel, whose normal is
                    // taken as −z (facing the wall).
                    let cl = ((lx * g.nl.x + ly * g.nl.y + dlz * g.nl.z) / rl).max(0.0);
                    let cs = ((sx * g.ns.x + sy * g.ns.y + dsz * g.ns.z) / rs).max(0.0);
                    let cpl = (dlz / rl).max(0.0);
                    let cps = (dsz / rs).max(0.0);
                    cl * cs * cpl * cps / (rl2 * rs2).max(1e-12)
                }
            };
            visit(iz, i0, frac, w);
        }
    }

    fn in_range(&self, i: usize) -> bool {
        i >= self.bin_range[0] && i < self.bin_range[1]
    }

    /// τ = Ψ f (Eq. S22). `f` has `n_voxels()` entries in [`Volume`] order; the result is
    /// transient-major like [`Capture::data`].
    pub fn forward(&self, f: &[f32]) -> Vec<f32> {
        let bins = self.time.bins;
        let [nx, ny, nz] = self.dims;
        let mut out = vec![0.0f32; self.geom.len() * bins];
        out.par_chunks_mut(bins)
            .zip(&self.geom)
            .for_each(|(row, g)| {
                let mut acc = vec![0.0f64; bins];
                for ix in 0..nx {
                    for iy in 0..ny {
                        let col = &f[(ix * ny + iy) * nz..(ix * ny + iy + 1) * nz];
                        if col.iter().all(|&a| a == 0.0) {
                            continue;
                        }
                        self.column_taps(g, ix, iy, |iz, i0, fr, w| {
                            let v = col[iz] as f64 * w;
                            acc[i0] += v * (1.0 - fr);
                            acc[i0 + 1] += v * fr;
                        });
                    }
                }
                let mut r: Vec<f32> = acc.into_iter().map(|v| v as f32).collect();
                if let Some((lo, w)) = &self.jitter {
                    r = convolve_delay_f32(&r, *lo, w);
                }
                for (i, (o, v)) in row.iter_mut().zip(r).enumerate() {
                    *o = if self.in_range(i) { v } else { 0.0 };
                }
            });
        out
    }

    /// f = Ψᵀ τ, the exact adjoint of [`Operator::forward`].
    pub fn adjoint(&self, tau: &[f32]) -> Vec<f32> {
        let bins = self.time.bins;
        let [_, ny, nz] = self.dims;
        // Mask, then the transpose of the jitter convolution (a correlation).
        let y: Vec<f64> = {
            let mut y = vec![0.0f64; tau.len()];
            y.par_chunks_mut(bins)
                .zip(tau.par_chunks(bins))
                .for_each(|(o, t)| {
                    match &self.jitter {
                        None => {
                            for i in self.bin_range[0]..self.bin_range[1] {
                                o[i] = t[i] as f64;
                            }
                        }
                        Some((lo, w)) => {
                            // out[s] = Σ_i w[i] · t[s + lo + i]
                            for (s, os) in o.iter_mut().enumerate() {
                                let mut a = 0.0;
                                for (i, &wi) in w.iter().enumerate() {
                                    let tt = s as i64 + lo + i as i64;
                                    if tt >= self.bin_range[0] as i64
                                        && tt < self.bin_range[1] as i64
                                    {
                                        a += wi * t[tt as usize] as f64;
                                    }
                                }
                                *os = a;
                            }
                        }
                    }
                });
            y
        };
        let mut f = vec![0.0f32; self.n_voxels()];
        f.par_chunks_mut(nz).enumerate().for_each(|(col, out)| {
            let (ix, iy) = (col / ny, col % ny);
            let mut acc = vec![0.0f64; nz];
            for (k, g) in self.geom.iter().enumerate() {
                let yk = &y[k * bins..(k + 1) * bins];
                self.column_taps(g, ix, iy, |iz, i0, fr, w| {
                    acc[iz] += w * (yk[i0] * (1.0 - fr) + yk[i0 + 1] * fr);
                });
            }
            for (o, a) in out.iter_mut().zip(acc) {
                *o = a as f32;
            }
        });
        f
    }

    /// Dense Ψ (rows = measurements, columns = voxels), for tests on tiny problems.
    pub fn dense(&self) -> Vec<Vec<f32>> {
        let n = self.n_voxels();
        let mut cols = Vec::with_capacity(n);
        for j in 0..n {
            let mut e = vec![0.0f32; n];
            e[j] = 1.0;
            cols.push(self.forward(&e));
        }
        let m = self.n_measurements();
        (0..m)
            .map(|i| cols.iter().map(|c| c[i]).collect())
            .collect()
    }
}
