//! Adaptive subdivision of one hidden triangle for one (l, s) pair: the integrand at each
//! piece's centroid times its area, one visibility test per piece, and each piece's
//! weight spread over its time footprint. The deterministic integrator runs it over every
//! triangle; the hierarchical one over the triangles no cluster covers.
//!
//! A piece is split into four (edge midpoints) until its solid angle seen from l and
//! from s, approximated by A/|x−p|², is below `max_solid_angle_sr` and its path-length
//! footprint (max − min over its vertices) is below `max_footprint_bins` bins, or the
//! depth reaches [`MAX_DEPTH`]. Path length is close to linear over a small planar piece,
//! so its weight is spread with the exact triangular density of a linear function over a
//! triangle (the kit's `Accumulator::deposit_triangular`): no temporal aliasing, a flat
//! surface gives a smooth transient.

use crate::bvh::DepthMap;
use crate::kit::{Accumulator, HiddenTri, Pair, Prepared, TransientResult};
use glam::DVec3;

/// Subdivision depth cap: at most 4^MAX_DEPTH pieces per triangle and pair.
pub const MAX_DEPTH: u32 = 9;

/// A piece is also split while its path-length curvature (centroid minus vertex mean)
/// exceeds this fraction of its vertex range and [`CURVATURE_FOOTPRINT_FRACTION`] of the
/// footprint tolerance (0.02 bins at the deterministic default of 0.5): near a
/// stationary point of the path the range is small while the path dips inside the
/// piece, so its time density is not the linear interpolant's (#20 item 3; the onset bin
/// of a facing patch was 1.9 % low against an independent integration,
/// `tests/render_onset.rs`). Elsewhere the range dominates and nothing changes.
pub const CURVATURE_FRACTION: f64 = 0.25;
/// See [`CURVATURE_FRACTION`]; relative to the footprint tolerance so that the time
/// accuracy asked for sets it (and an unlimited footprint leaves triangles whole).
pub const CURVATURE_FOOTPRINT_FRACTION: f64 = 0.04;

/// The subdivision state of one transient: its pair, thresholds, histogram and counters.
pub(crate) struct Subdivision<'p, 'a> {
    prep: &'p Prepared<'a>,
    pub pair: Pair,
    max_sa: f64,
    max_fp_m: f64,
    inv_bin: f64,
    pub acc: Accumulator,
    pub rays: u64,
    pub pieces: u64,
    map_hits: u64,
    /// Depth maps at l and at s (one when l = s), with the fast visibility path (set by
    /// the deterministic integrator; `None`: exact shadow rays only).
    pub maps: Option<(DepthMap, Option<DepthMap>)>,
}

impl<'p, 'a> Subdivision<'p, 'a> {
    /// The subdivision state of transient `k`, visibility by exact shadow rays.
    pub fn new(prep: &'p Prepared<'a>, k: usize, max_sa: f64, max_fp_bins: f64) -> Self {
        let time = prep.time;
        Subdivision {
            prep,
            pair: prep.pair(k),
            max_sa,
            max_fp_m: max_fp_bins * time.bin_width_m,
            inv_bin: 1.0 / time.bin_width_m,
            acc: Accumulator::new(time.bins),
            rays: 0,
            pieces: 0,
            map_hits: 0,
            maps: None,
        }
    }

    /// One whole hidden triangle by adaptive subdivision.
    #[inline]
    pub fn triangle(&mut self, tri: &HiddenTri) {
        let Some(n) = facing_normal(tri, &self.pair) else {
            return;
        };
        let pl = [0, 1, 2].map(|i| self.prep.path(&self.pair, tri.v[i]));
        self.piece(tri, n, tri.v, pl, tri.area, 0);
    }

    pub fn finish(self) -> TransientResult {
        TransientResult {
            acc: self.acc,
            three_bounce: None,
            std_error: None,
            total_std_error: 0.0,
            shadow_rays: self.rays,
            continuation_rays: 0,
            paths: self.pieces,
            depth_map_decisions: self.map_hits,
        }
    }
}

/// The triangle's normal turned toward l, or `None` when the triangle cannot contribute:
/// l and s on opposite sides of its plane (n·(x−p) is constant over a plane), or the
/// whole triangle behind the wall at l or at s.
#[inline]
pub(crate) fn facing_normal(tri: &HiddenTri, pair: &Pair) -> Option<DVec3> {
    let sl = tri.n.dot(pair.l - tri.v[0]);
    let ss = tri.n.dot(pair.s - tri.v[0]);
    if sl * ss <= 0.0 {
        return None;
    }
    let behind = |x: DVec3, nx: DVec3| tri.v.iter().all(|&v| nx.dot(v - x) <= 0.0);
    if behind(pair.l, pair.nl) || behind(pair.s, pair.ns) {
        return None;
    }
    Some(if sl > 0.0 { tri.n } else { -tri.n })
}

impl Subdivision<'_, '_> {
    fn piece(
        &mut self,
        tri: &HiddenTri,
        n: DVec3,
        v: [DVec3; 3],
        pl: [f64; 3],
        area: f64,
        depth: u32,
    ) {
        let c = (v[0] + v[1] + v[2]) / 3.0;
        let pair = &self.pair;
        let (lo, hi) = (pl[0].min(pl[1]).min(pl[2]), pl[0].max(pl[1]).max(pl[2]));
        // The path length's curvature over the piece: its value at the centroid against
        // the mean of the vertices (0 for a linear function). Where the path is
        // stationary (a piece facing l and s) the vertex range misses it, so the piece is
        // also split while the curvature is large against that range (see `CURVATURE_*`).
        let curv = self.prep.path(pair, c) - (pl[0] + pl[1] + pl[2]) / 3.0;
        let too_big = (area / (c - pair.l).length_squared() > self.max_sa)
            || (area / (c - pair.s).length_squared() > self.max_sa)
            || (hi - lo > self.max_fp_m)
            || (curv.abs() > CURVATURE_FRACTION * (hi - lo)
                && curv.abs() > CURVATURE_FOOTPRINT_FRACTION * self.max_fp_m);
        if too_big && depth < MAX_DEPTH {
            let m = [
                (v[0] + v[1]) * 0.5,
                (v[1] + v[2]) * 0.5,
                (v[2] + v[0]) * 0.5,
            ];
            let pm = m.map(|x| self.prep.path(pair, x));
            let a4 = area * 0.25;
            self.piece(
                tri,
                n,
                [v[0], m[0], m[2]],
                [pl[0], pm[0], pm[2]],
                a4,
                depth + 1,
            );
            self.piece(
                tri,
                n,
                [m[0], v[1], m[1]],
                [pm[0], pl[1], pm[1]],
                a4,
                depth + 1,
            );
            self.piece(
                tri,
                n,
                [m[2], m[1], v[2]],
                [pm[2], pm[1], pl[2]],
                a4,
                depth + 1,
            );
            self.piece(
                tri,
                n,
                [m[0], m[1], m[2]],
                [pm[0], pm[1], pm[2]],
                a4,
                depth + 1,
            );
            return;
        }
        self.pieces += 1;
        // τ += Γ(s) f g v dA at the centroid (Eq. S13, S15).
        let w = self.pair.gamma * self.prep.integrand(pair, c, n, &tri.material) * area;
        if w.is_nan() || w <= 0.0 {
            return;
        }
        if self.prep.terms.visibility && !self.visible(c, n) {
            return;
        }
        // The triangular density of the linear interpolant, moved to the mean path of
        // the quadratic through the vertices and the centroid: the degree-2 rule
        // mean = (Σ vertices)/12 + ¾ centroid, i.e. the vertex mean + ¾ · curv.
        let t0 = self.prep.time.t_start_m - 0.75 * curv;
        let u = pl.map(|x| (x - t0) * self.inv_bin);
        self.acc.deposit_triangular(u, w);
    }

    /// v(p; l, s) for a piece centroid: the depth maps where they decide, else exact
    /// shadow rays (one when l = s), traced from the wall point (see
    /// [`crate::bvh::Occluders::visible`]).
    #[inline]
    fn visible(&mut self, c: DVec3, n: DVec3) -> bool {
        let pair = self.pair;
        let occ = &self.prep.occ;
        let (from_l, from_s) = match &self.maps {
            Some((ml, ms)) => (ml.query(c, n), ms.as_ref().and_then(|m| m.query(c, n))),
            None => (None, None),
        };
        let vl = match from_l {
            Some(v) => {
                self.map_hits += 1;
                v
            }
            None => {
                self.rays += 1;
                occ.visible(pair.l, c)
            }
        };
        if !vl || pair.same_point {
            return vl;
        }
        match from_s {
            Some(v) => {
                self.map_hits += 1;
                v
            }
            None => {
                self.rays += 1;
                occ.visible(pair.s, c)
            }
        }
    }
}
