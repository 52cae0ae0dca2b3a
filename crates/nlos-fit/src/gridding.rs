//! Confocal scans off the grid (circles, spirals, point lists) onto a regular lattice, so
//! that they take the light-cone fast paths of square grids ([`crate::fourier`],
//! [`crate::ConfocalOperator`]) instead of the O(voxels × scan points) [`crate::Operator`].
//!
//! The lattice is the square grid a scan of the same number of points over the same
//! extent would have: pitch p with (s_x/p + 1)(s_y/p + 1) = N (s_x × s_y the scan's
//! bounding rectangle, N its points; finer if the volume's voxels are, down to p/2),
//! nodes at `x0 + i·p` in both wall-frame axes, covering the scan and the volume. Each
//! scan point s_k is tied to its four surrounding nodes by bilinear weights w_gk
//! (Σ_g w_gk = 1; a point on a node has the one weight 1).
//!
//! - **Backprojection** (density-weighted resampling): node transients
//!   τ_g = Σ_k w_gk · c_k · τ_k with c_k = a_k / p², a_k the area of point k's Voronoi
//!   cell (rasterised at p/4 and clipped at [`VORONOI_CLIP`] pitches from the point, so
//!   that a hole wider than that in the scan counts for nobody). The light-cone
//!   backprojection of the lattice then approximates the wall integral
//!   ∫ τ(s, 2|x − s|) ds / p² whatever the scan's density, as a grid scan's does; for a
//!   grid that lies on the lattice c_k = 1 and w is the identity, so it is the grid path
//!   exactly.
//! - **Ψ for Poisson-TV** ([`GriddedOperator`]): Eq. S22 as W·Ψ_lattice, the light-cone
//!   Ψ on the lattice followed by bilinear interpolation to the scan points; its adjoint
//!   is Ψ_latticeᵀ·Wᵀ, so ⟨Ψx, y⟩ = ⟨x, Ψᵀy⟩ holds to rounding. The interpolation is in
//!   space only: between nodes a transient is the weighted mean of its neighbours', whose
//!   onsets differ by up to 2p·sin θ of path.
//!
//! Sums run over fixed index lists in a fixed order (nodes over their points in point
//! order, points over their four nodes), so results are the same bits at any thread
//! count. docs/reconstruction.md ("Scans off the grid") has the evidence for this choice.

use crate::confocal_op::ConfocalOperator;
use crate::frame::{pair_geometry, ConfocalCube, WallFrame};
use crate::operator::LinearModel;
use crate::volume::VolumeBox;
use crate::FitError;
use nlos_core::{Capture, CaptureMode};
use rayon::prelude::*;

/// Raster cells farther than this many lattice pitches from every scan point belong to
/// no Voronoi cell (a hole in the scan, or outside it).
pub const VORONOI_CLIP: f64 = 1.5;

/// Raster cells per lattice pitch (along each axis) for the Voronoi areas.
const RASTER: usize = 4;

/// A confocal scan's points tied to a square lattice.
#[derive(Debug, Clone)]
pub struct Gridding {
    /// Nodes per axis.
    pub n: usize,
    /// Wall-frame x (= y) of node 0, and the pitch, metres.
    pub x0: f64,
    pub pitch: f64,
    /// Per scan point: its four nodes (`ix·n + iy`) and bilinear weights.
    taps: Vec<[(u32, f32); 4]>,
    /// Per node: (point, weight) in point order (the transpose of `taps`, CSR).
    node_start: Vec<usize>,
    node_taps: Vec<(u32, f32)>,
    /// Per scan point: its Voronoi area over p² (c_k of the module docs).
    pub cell_weight: Vec<f64>,
}

impl Gridding {
    /// Ties the wall-frame points `xy` to a lattice that covers them and `cover` (the
    /// lateral extent of the volume), at the scan's pitch or `voxel_pitch` if finer (but
    /// at least half the scan's pitch).
    pub fn new(xy: &[[f64; 2]], cover: &VolumeBox, voxel_pitch: f64) -> Result<Self, FitError> {
        if xy.is_empty() || xy.iter().flatten().any(|v| !v.is_finite()) {
            return Err(FitError::Capture(
                "gridding needs finite scan points".into(),
            ));
        }
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for p in xy {
            for a in 0..2 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let span = [hi[0] - lo[0], hi[1] - lo[1]];
        let npts = xy.len() as f64;
        // The pitch of a grid of as many points with its corner points on the scan's
        // rectangle: (s_x/p + 1)(s_y/p + 1) = N, solved for q = 1/p; a scan along a line
        // has the pitch of as many points along it.
        let (sx, sy) = (span[0], span[1]);
        let q = if sx * sy > 1e-12 * (sx + sy).powi(2) {
            let (a, b, c) = (sx * sy, sx + sy, 1.0 - npts);
            (-b + (b * b - 4.0 * a * c).sqrt()) / (2.0 * a)
        } else {
            (npts - 1.0).max(1.0) / (sx + sy)
        };
        // Never coarser than the volume's voxels (its lateral resampling would then
        // interpolate), nor finer than half the scan's own pitch.
        let pitch = (1.0 / q).min(voxel_pitch).max(0.5 / q);
        if !pitch.is_finite() || pitch <= 1e-9 {
            return Err(FitError::Unsupported {
                method: "gridding",
                need: "scan points spread over the wall",
                got: format!("has {} points within {span:?} m", xy.len()),
            });
        }
        // A square lattice of cells over the scan and the volume (points in the outer
        // half cells go to the edge nodes), as many as a smooth FFT length (2^a·3^b·5^c:
        // the light-cone paths transform 2n), centred on them.
        let a = lo[0].min(lo[1]).min(cover.min[0].min(cover.min[1]));
        let b = hi[0].max(hi[1]).max(cover.max[0].max(cover.max[1]));
        let n = smooth((((b - a) / pitch - 1e-6).ceil() as usize).max(2));
        let a = (a + b) / 2.0 - n as f64 * pitch / 2.0;
        if n > 1 << 14 {
            return Err(FitError::TooLarge {
                what: "the gridding lattice",
                bytes: (n as u128).pow(2) * 4,
                limit: crate::MEMORY_LIMIT_BYTES,
            });
        }
        let x0 = a + pitch / 2.0;
        let last = (n - 1) as f64;
        let taps: Vec<[(u32, f32); 4]> = xy
            .iter()
            .map(|p| {
                let f = [
                    ((p[0] - x0) / pitch).clamp(0.0, last),
                    ((p[1] - x0) / pitch).clamp(0.0, last),
                ];
                // Snap within 1e-6 of a node onto it (grid scans on the lattice).
                let f = f.map(|v| {
                    if (v - v.round()).abs() < 1e-6 {
                        v.round()
                    } else {
                        v
                    }
                });
                let i = f.map(|v| (v.floor() as usize).min(n - 2));
                let t = [f[0] - i[0] as f64, f[1] - i[1] as f64];
                let node = |dx: usize, dy: usize| ((i[0] + dx) * n + i[1] + dy) as u32;
                [
                    (node(0, 0), ((1.0 - t[0]) * (1.0 - t[1])) as f32),
                    (node(0, 1), ((1.0 - t[0]) * t[1]) as f32),
                    (node(1, 0), (t[0] * (1.0 - t[1])) as f32),
                    (node(1, 1), (t[0] * t[1]) as f32),
                ]
            })
            .collect();
        let mut count = vec![0usize; n * n + 1];
        for t in taps.iter().flatten().filter(|t| t.1 != 0.0) {
            count[t.0 as usize + 1] += 1;
        }
        for g in 0..n * n {
            count[g + 1] += count[g];
        }
        let node_start = count.clone();
        let mut fill = count;
        let mut node_taps = vec![(0u32, 0.0f32); node_start[n * n]];
        for (k, t) in taps.iter().enumerate() {
            for &(g, w) in t.iter().filter(|t| t.1 != 0.0) {
                node_taps[fill[g as usize]] = (k as u32, w);
                fill[g as usize] += 1;
            }
        }
        let cell_weight = voronoi_weights(xy, x0 - pitch / 2.0, n, pitch);
        Ok(Self {
            n,
            x0,
            pitch,
            taps,
            node_start,
            node_taps,
            cell_weight,
        })
    }

    pub fn n_points(&self) -> usize {
        self.taps.len()
    }

    /// Wᵀ: node rows `Σ_k w_gk · scale_k · rows_k` (rows of `m` samples, point-major in,
    /// node-major out); `scale` = `None` for 1.
    pub fn spread(&self, rows: &[f32], m: usize, scale: Option<&[f64]>) -> Vec<f32> {
        let mut out = vec![0.0f32; self.n * self.n * m];
        out.par_chunks_mut(m).enumerate().for_each(|(g, o)| {
            let taps = &self.node_taps[self.node_start[g]..self.node_start[g + 1]];
            if taps.is_empty() {
                return;
            }
            let mut acc = vec![0.0f64; m];
            for &(k, w) in taps {
                let k = k as usize;
                let w = w as f64 * scale.map_or(1.0, |s| s[k]);
                for (a, &v) in acc.iter_mut().zip(&rows[k * m..(k + 1) * m]) {
                    *a += w * v as f64;
                }
            }
            for (o, a) in o.iter_mut().zip(acc) {
                *o = a as f32;
            }
        });
        out
    }

    /// W: point rows `Σ_g w_gk · nodes_g` (node-major in, point-major out).
    pub fn interpolate(&self, nodes: &[f32], m: usize) -> Vec<f32> {
        let mut out = vec![0.0f32; self.taps.len() * m];
        out.par_chunks_mut(m).zip(&self.taps).for_each(|(o, taps)| {
            let mut acc = vec![0.0f64; m];
            for &(g, w) in taps.iter().filter(|t| t.1 != 0.0) {
                let src = &nodes[g as usize * m..(g as usize + 1) * m];
                for (a, &v) in acc.iter_mut().zip(src) {
                    *a += w as f64 * v as f64;
                }
            }
            for (o, a) in o.iter_mut().zip(acc) {
                *o = a as f32;
            }
        });
        out
    }
}

/// The least 2^a·3^b·5^c ≥ `n`.
fn smooth(n: usize) -> usize {
    (n..)
        .find(|&k| {
            let mut k = k;
            for p in [2, 3, 5] {
                while k % p == 0 {
                    k /= p;
                }
            }
            k == 1
        })
        .unwrap_or(n)
}

/// Voronoi areas over p² of the points, rasterised at p/[`RASTER`] over the lattice's
/// square (origin `a`, `n` pitches), each raster cell going to its nearest point within
/// [`VORONOI_CLIP`] pitches (ties to the lower index).
fn voronoi_weights(xy: &[[f64; 2]], a: f64, n: usize, pitch: f64) -> Vec<f64> {
    // Points binned by lattice cell (indices in point order).
    let cell_of = |v: f64| (((v - a) / pitch).floor().max(0.0) as usize).min(n - 1);
    let mut start = vec![0usize; n * n + 1];
    for p in xy {
        start[cell_of(p[0]) * n + cell_of(p[1]) + 1] += 1;
    }
    for c in 0..n * n {
        start[c + 1] += start[c];
    }
    let mut fill = start.clone();
    let mut members = vec![0u32; xy.len()];
    for (k, p) in xy.iter().enumerate() {
        let c = cell_of(p[0]) * n + cell_of(p[1]);
        members[fill[c]] = k as u32;
        fill[c] += 1;
    }
    let clip = VORONOI_CLIP * pitch;
    let reach = VORONOI_CLIP.ceil() as isize;
    let sub = pitch / RASTER as f64;
    let rows = n * RASTER;
    // Per raster row, the owner of each raster cell; counted afterwards in order.
    let owners: Vec<Vec<u32>> = (0..rows)
        .into_par_iter()
        .map(|r| {
            let x = a + (r as f64 + 0.5) * sub;
            let cx = (r / RASTER) as isize;
            (0..rows)
                .map(|c| {
                    let y = a + (c as f64 + 0.5) * sub;
                    let cy = (c / RASTER) as isize;
                    let mut best = (clip * clip, u32::MAX);
                    for i in (cx - reach).max(0)..=(cx + reach).min(n as isize - 1) {
                        for j in (cy - reach).max(0)..=(cy + reach).min(n as isize - 1) {
                            let cell = i as usize * n + j as usize;
                            for &k in &members[start[cell]..start[cell + 1]] {
                                let p = xy[k as usize];
                                let d2 = (p[0] - x).powi(2) + (p[1] - y).powi(2);
                                if d2 < best.0 || (d2 == best.0 && k < best.1) {
                                    best = (d2, k);
                                }
                            }
                        }
                    }
                    best.1
                })
                .collect()
        })
        .collect();
    let mut cells = vec![0u64; xy.len()];
    for &k in owners.iter().flatten().filter(|&&k| k != u32::MAX) {
        cells[k as usize] += 1;
    }
    let per = 1.0 / (RASTER * RASTER) as f64;
    cells.into_iter().map(|c| c as f64 * per).collect()
}

/// The wall-frame (x, y) of a confocal capture's scan points.
pub fn confocal_points(cap: &Capture, frame: &WallFrame) -> Result<Vec<[f64; 2]>, FitError> {
    if cap.mode != CaptureMode::Confocal {
        return Err(FitError::Unsupported {
            method: "gridding",
            need: "a confocal capture",
            got: format!("is {:?}", cap.mode),
        });
    }
    Ok(pair_geometry(cap, frame)
        .iter()
        .map(|g| [g.s.x, g.s.y])
        .collect())
}

/// Ψ of Eq. S22 for a confocal scan off the grid: the light-cone Ψ on the lattice, then
/// bilinear interpolation to the scan points (module docs). Volume `[ix][iy][t]` on the
/// lattice's n × n × m cube; measurements point-major, m bins each.
#[derive(Debug, Clone)]
pub struct GriddedOperator {
    lattice: ConfocalOperator,
    gridding: Gridding,
}

impl GriddedOperator {
    pub fn new(lattice: ConfocalOperator, gridding: Gridding) -> Result<Self, FitError> {
        let g = lattice.grid();
        if g.n != gridding.n || (g.x0 - gridding.x0).abs() > 1e-9 || g.pitch != gridding.pitch {
            return Err(FitError::Param {
                name: "gridding",
                why: format!(
                    "lattice {}×{} at {} m, pitch {} m, does not match the operator's {}×{} at {} m, pitch {} m",
                    gridding.n, gridding.n, gridding.x0, gridding.pitch, g.n, g.n, g.x0, g.pitch
                ),
            });
        }
        Ok(Self { lattice, gridding })
    }

    pub fn lattice(&self) -> &ConfocalOperator {
        &self.lattice
    }
}

impl LinearModel for GriddedOperator {
    fn dims(&self) -> [usize; 3] {
        let g: &ConfocalCube = self.lattice.grid();
        [g.n, g.n, g.m]
    }
    fn row_len(&self) -> usize {
        self.lattice.grid().m
    }
    fn n_measurements(&self) -> usize {
        self.gridding.n_points() * self.row_len()
    }
    fn bin_range(&self) -> [usize; 2] {
        self.lattice.bin_range()
    }
    fn forward(&self, f: &[f32]) -> Vec<f32> {
        let nodes = self.lattice.forward(f);
        self.gridding.interpolate(&nodes, self.row_len())
    }
    fn adjoint(&self, tau: &[f32]) -> Vec<f32> {
        let nodes = self.gridding.spread(tau, self.row_len(), None);
        self.lattice.adjoint(&nodes)
    }
}
