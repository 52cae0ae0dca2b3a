//! The hierarchical (clustered) deterministic integrator of Eq. S13: the opposite of the
//! adaptive subdivision of [`super::deterministic`]. Once per scene, the Lambertian hidden
//! triangles (in their Morton order, see `kit::prepared::sort_spatially`) are grouped into
//! a binary hierarchy of surface clusters (a linear BVH: each node splits its range where
//! the highest differing bit of the Morton keys changes). Per node it keeps
//!
//! * the area A, the area-weighted centroid c and a bounding sphere (c, R);
//! * the oriented area-weighted mean normal and a normal cone of half-angle θ about it;
//! * the albedo-weighted sums a = Σ (ρ/π) A, m = Σ (ρ/π) A n and the second moment
//!   M = Σ (ρ/π) A n nᵀ;
//! * the area-weighted covariance C of the points of its triangles about c;
//! * a probe point on the surface (the centroid of the triangle nearest c).
//!
//! Per transient (l, s) the hierarchy is traversed top-down. A node of a closed surface
//! ([`surfaces`]: consistently wound, closed up to holes whose caps fit in known spheres)
//! whose normal cone, widened over its sphere, is wholly turned away (outward) from l or
//! from s is dropped without rays when l and s lie outside the surface's box and the
//! segments from that point to the node's sphere miss every hole's sphere: a segment from
//! outside to a point whose outward normal faces away crosses the surface before it (on
//! the bunny this is the far half, which otherwise cost half of the probe rays). Else a
//! node is accepted when
//!
//! 1. its bounding sphere subtends less than `cluster_solid_angle_sr` from l and from s
//!    (π R² / |x − c|²), and lies wholly in front of the wall at l and at s;
//! 2. its normal cone, widened by the directions to l and s over the sphere, is wholly
//!    front-facing (or wholly back-facing) toward both l and s: then every triangle of it
//!    faces both points, and with ω_p→l, ω_p→s taken constant over the node the object
//!    cosines of Eq. S13 sum exactly: Σ (ρ/π) A (n·ω_l)(n·ω_s) = ω_lᵀ M ω_s. When only
//!    the cone's *axis* passes this test (a scanned mesh's noisy normals make even small
//!    cones straddle) and the node's triangles lie inside a closed, consistently wound
//!    surface (every edge shared with one neighbour traversing it the other way), the
//!    triangles turned away from l or s — relative
//!    to the axis' side — are the surface's far side, occluded by its near side as the
//!    exact method's shadow rays find: their share of the M-form is subtracted by a walk
//!    of the node's subtree that descends only where cones straddle, scanning small
//!    subtrees' triangles linearly (no rays);
//! 3. its time footprint (below) is at most `cluster_footprint_bins` bins wide;
//! 4. its visibility is uniform as far as the probes tell: the shadow rays to its own
//!    probe point and to both children's probe points agree (all visible or all hidden).
//!    On a fine confocal grid a probe's visibility from l is taken from the coarse grid
//!    points around l when they agree ([`ProbeCache`], the fast visibility path).
//!
//! An accepted node contributes Γ(s) · (ω_lᵀ M ω_s) · cos_l cos_s / (|l−c|² |s−c|²),
//! everything but M evaluated at c, times the common visibility (Eq. S13, S15). Its time
//! footprint: the path length |p−l| + |s−p| is linear over the node to first order, with
//! gradient g = −(ω_p→l + ω_p→s) at c; its area-weighted variance over the node is
//! σ² = gᵀ C g. Its curvature (Hessian H of the path) moves the mean to the path at c
//! plus ½ tr(H C) and adds that shift²/3 to the variance (what matters where g vanishes,
//! on a node facing l and s: the onset bin). The weight is spread with
//! `Accumulator::deposit_triangular` as the symmetric triangle of that variance
//! (half-width h = √6 σ) centred on the mean path — a continuous kernel, so no temporal
//! aliasing. Everything else (non-Lambertian triangles,
//! grazing or wall-straddling nodes, single triangles that fail the tests) goes down the
//! exact per-triangle subdivision (the kit's `Subdivision`, as in [`super::deterministic`])
//! with exact shadow rays.
//!
//! The approximation errors are second order in R/|x − c| (the 1/r² and cosine factors
//! about the centroid, the curvature of the path over the node), so they shrink with the
//! threshold; visibility errors come from occlusion boundaries the probes miss inside an
//! accepted node. `tests/render_cluster.rs` measures both against the subdivision
//! reference; BENCHMARKS.md has the error-versus-time table on the bunny.

use crate::kit::{morton_keys, HiddenTri, Prepared, Subdivision, TransientResult};
use crate::world::Material;
use glam::DVec3;
use std::f64::consts::PI;

const NONE: u32 = u32::MAX;

/// Straddling subtrees of at most this many triangles are culled by a linear scan of their
/// triangles' packed normals instead of the tree walk: a scanned mesh's noisy normals make
/// most cones below straddle, so the walk would visit ≈ 2× as many nodes, each with its
/// tests and scattered reads (on the 32 × 32 bunny at 3e-2 sr the culling's share of the
/// samples fell from ≈ 25 % with the walk alone to ≈ 9 %; 16 gave ≈ 20 %, 64 ≈ 13 %).
const CULL_SCAN: u32 = 256;

/// Whether every direction within the cone of half-angle e (cos `ce`, sin `se`) about an
/// axis lies less than 90° from a unit vector at cos `c` to that axis: α + e < 90°.
#[inline]
fn within(c: f64, ce: f64, se: f64) -> bool {
    ce > 0.0 && c > 0.0 && c * ce > (1.0 - c * c).max(0.0).sqrt() * se
}

/// A symmetric 3 × 3 matrix: xx, yy, zz, xy, xz, yz.
type Sym = [f64; 6];

fn sym_outer(a: DVec3, w: f64) -> Sym {
    [
        w * a.x * a.x,
        w * a.y * a.y,
        w * a.z * a.z,
        w * a.x * a.y,
        w * a.x * a.z,
        w * a.y * a.z,
    ]
}

fn sym_add(a: Sym, b: Sym) -> Sym {
    std::array::from_fn(|i| a[i] + b[i])
}

/// aᵀ S b.
#[inline]
fn sym_form(s: &Sym, a: DVec3, b: DVec3) -> f64 {
    a.x * (s[0] * b.x + s[3] * b.y + s[4] * b.z)
        + a.y * (s[3] * b.x + s[1] * b.y + s[5] * b.z)
        + a.z * (s[4] * b.x + s[5] * b.y + s[2] * b.z)
}

#[derive(Debug, Clone)]
struct Node {
    /// The first triangle of the node's range of `Prepared::hidden` (a leaf's triangle).
    first: u32,
    /// Children (`NONE` for a leaf: one triangle).
    left: u32,
    right: u32,
    centroid: DVec3,
    radius: f64,
    area: f64,
    /// Unit cone axis (oriented mean normal) and the cone's half-angle (π when unknown).
    axis: DVec3,
    cone: f64,
    /// cos and sin of `cone` (the walk's tests without acos).
    cos_cone: f64,
    sin_cone: f64,
    /// All triangles Lambertian (the only material clustered).
    lambertian: bool,
    /// Every triangle lies inside a closed, consistently wound surface
    /// ([`winding_consistent`]).
    oriented: bool,
    /// +1 (−1) when every triangle lies on one [`Surface`] (entry `surface` of
    /// [`ClusterTree::surfaces`]) and its normal points out of (into) it; else 0.
    outward: f64,
    surface: u32,
    a: f64,
    m: DVec3,
    mm: Sym,
    /// Second moment of the points about the origin, Σ A E[x xᵀ] (turned into the
    /// covariance about `centroid` at the end of the build).
    cov: Sym,
    probe: DVec3,
    /// The normal of the probe's triangle.
    probe_n: DVec3,
    /// The probe's triangle (index into `Prepared::hidden`), naming it in [`ProbeCache`].
    probe_tri: u32,
}

/// Per triangle: each of its edges is shared with exactly one other triangle, which
/// traverses it the other way — the triangle lies inside a closed, consistently wound
/// surface (its normal's side is the outer, or throughout the inner, side). Vertices are
/// matched by their exact coordinates, as a mesh's shared vertices are.
fn winding_consistent(hidden: &[HiddenTri]) -> Vec<bool> {
    use std::collections::HashMap;
    let key = |v: DVec3| [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()];
    let edge = |t: &HiddenTri, e: usize| (key(t.v[e]), key(t.v[(e + 1) % 3]));
    let mut count: HashMap<([u64; 3], [u64; 3]), u32> = HashMap::with_capacity(3 * hidden.len());
    for t in hidden {
        for e in 0..3 {
            *count.entry(edge(t, e)).or_default() += 1;
        }
    }
    hidden
        .iter()
        .map(|t| {
            (0..3).all(|e| {
                let (a, b) = edge(t, e);
                count.get(&(a, b)) == Some(&1) && count.get(&(b, a)) == Some(&1)
            })
        })
        .collect()
}

/// A closed surface of the hidden triangles, up to holes: a connected component (triangles
/// joined by edges traversed both ways) in which every edge is traversed once each way or,
/// on a hole's rim, once. Capping each hole makes it closed and consistently wound.
#[derive(Debug, Clone)]
struct Surface {
    /// Bounding box of its triangles.
    bbox: [DVec3; 2],
    /// Bounding sphere (centre, radius) of each hole's rim (a loop of rim edges): a cap of
    /// the hole within that sphere closes the surface.
    holes: Vec<(DVec3, f64)>,
}

/// Per triangle, its [`Surface`] index and +1 (−1) when its normal points out of (into) the
/// surface (`(NONE, 0)` off every surface); and the surfaces. Outward is the side of a
/// positive signed volume Σ (v₀−o)·((v₁−o)×(v₂−o))/6 about the component's centroid o
/// (the volume of the surface closed by caps through o).
fn surfaces(hidden: &[HiddenTri]) -> (Vec<(u32, f64)>, Vec<Surface>) {
    use std::collections::HashMap;
    type Key = [u64; 3];
    let key = |v: DVec3| [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()];
    let edge = |t: &HiddenTri, e: usize| (key(t.v[e]), key(t.v[(e + 1) % 3]));
    let mut owner: HashMap<(Key, Key), (u32, u32)> = HashMap::with_capacity(3 * hidden.len());
    for (i, t) in hidden.iter().enumerate() {
        for e in 0..3 {
            let o = owner.entry(edge(t, e)).or_insert((i as u32, 0));
            o.1 += 1;
        }
    }
    fn find(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            let g = parent[parent[i as usize] as usize];
            parent[i as usize] = g;
            i = g;
        }
        i
    }
    let n = hidden.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    // A triangle is sound when each of its edges is traversed once this way and once or
    // never the other way.
    let mut sound = vec![true; n];
    for (i, t) in hidden.iter().enumerate() {
        for e in 0..3 {
            let (a, b) = edge(t, e);
            let back = owner.get(&(b, a)).copied();
            if owner[&(a, b)].1 != 1 || back.is_some_and(|o| o.1 != 1) {
                sound[i] = false;
            }
            if let Some((j, _)) = back {
                let (ra, rb) = (find(&mut parent, i as u32), find(&mut parent, j));
                if ra != rb {
                    parent[ra.max(rb) as usize] = ra.min(rb);
                }
            }
        }
    }
    let root: Vec<u32> = (0..n as u32).map(|i| find(&mut parent, i)).collect();
    let mut good: HashMap<u32, bool> = HashMap::new();
    let mut centre: HashMap<u32, (DVec3, f64)> = HashMap::new();
    for (i, t) in hidden.iter().enumerate() {
        *good.entry(root[i]).or_insert(true) &= sound[i];
        let e = centre.entry(root[i]).or_insert((DVec3::ZERO, 0.0));
        e.0 += t.centroid() * t.area;
        e.1 += t.area;
    }
    let mut vol: HashMap<u32, f64> = HashMap::new();
    let mut bbox: HashMap<u32, [DVec3; 2]> = HashMap::new();
    for (i, t) in hidden.iter().enumerate() {
        if !good[&root[i]] {
            continue;
        }
        let (c, a) = centre[&root[i]];
        let o = c / a;
        let [v0, v1, v2] = t.v.map(|v| v - o);
        *vol.entry(root[i]).or_default() += v0.dot(v1.cross(v2)) / 6.0;
        let b = bbox
            .entry(root[i])
            .or_insert([DVec3::INFINITY, DVec3::NEG_INFINITY]);
        for v in t.v {
            b[0] = b[0].min(v);
            b[1] = b[1].max(v);
        }
    }
    // Surfaces numbered in order of their first triangle (deterministic).
    let mut index: HashMap<u32, u32> = HashMap::new();
    let mut out = Vec::new();
    let sides: Vec<(u32, f64)> = (0..n)
        .map(|i| match vol.get(&root[i]) {
            Some(&v) if v != 0.0 => {
                let id = *index.entry(root[i]).or_insert_with(|| {
                    out.push(Surface {
                        bbox: bbox[&root[i]],
                        holes: Vec::new(),
                    });
                    out.len() as u32 - 1
                });
                (id, v.signum())
            }
            _ => (NONE, 0.0),
        })
        .collect();
    // Hole rims: the rim edges (no reverse) of the surfaces' triangles, joined into loops
    // by their shared vertices.
    let mut rim: Vec<(u32, DVec3, DVec3)> = Vec::new();
    for (i, t) in hidden.iter().enumerate() {
        if sides[i].0 == NONE {
            continue;
        }
        for e in 0..3 {
            let (a, b) = edge(t, e);
            if !owner.contains_key(&(b, a)) {
                rim.push((sides[i].0, t.v[e], t.v[(e + 1) % 3]));
            }
        }
    }
    let mut vertex: HashMap<Key, u32> = HashMap::new();
    let mut ids = Vec::with_capacity(rim.len());
    for &(_, a, b) in &rim {
        let mut id = |v: DVec3| {
            let next = vertex.len() as u32;
            *vertex.entry(key(v)).or_insert(next)
        };
        ids.push((id(a), id(b)));
    }
    let mut vparent: Vec<u32> = (0..vertex.len() as u32).collect();
    for &(a, b) in &ids {
        let (ra, rb) = (find(&mut vparent, a), find(&mut vparent, b));
        if ra != rb {
            vparent[ra.max(rb) as usize] = ra.min(rb);
        }
    }
    // Per loop (in order of its first rim edge): its surface and its vertices.
    let mut loops: Vec<(u32, Vec<DVec3>)> = Vec::new();
    let mut loop_of: HashMap<u32, usize> = HashMap::new();
    for (&(surface, a, b), &(ia, _)) in rim.iter().zip(&ids) {
        let r = find(&mut vparent, ia);
        let k = *loop_of.entry(r).or_insert_with(|| {
            loops.push((surface, Vec::new()));
            loops.len() - 1
        });
        loops[k].1.extend([a, b]);
    }
    for (surface, pts) in loops {
        let c = pts.iter().sum::<DVec3>() / pts.len() as f64;
        let r = pts.iter().map(|p| (*p - c).length()).fold(0.0, f64::max);
        out[surface as usize].holes.push((c, r));
    }
    (sides, out)
}

/// Whether a segment from `x` to a point of the sphere (c, R) at distance `r` =
/// |c − x| (unit direction `u` from x) can meet a sphere (h, ρ): the two cones from x
/// overlap and the hole is not wholly beyond the sphere.
#[inline]
fn cone_meets(x: DVec3, u: DVec3, r: f64, radius: f64, (h, rho): (DVec3, f64)) -> bool {
    let d = h - x;
    let dh = d.length();
    if dh <= rho || r <= radius {
        return true;
    }
    if dh - rho > r + radius {
        return false;
    }
    let (s1, s2) = (radius / r, rho / dh);
    let (c1, c2) = ((1.0 - s1 * s1).sqrt(), (1.0 - s2 * s2).sqrt());
    u.dot(d) / dh > c1 * c2 - s1 * s2
}

/// The coarse-grid spacing of [`ProbeCache`], metres: a probe's visibility is decided
/// from the scan points about this far apart around l (4 points of the 64 × 64 bunny
/// grid's 12.7 mm), and traced from l itself only where they disagree.
pub(crate) const PROBE_CACHE_SPACING_M: f64 = 0.05;

/// Memory cap of [`ProbeCache`] (one byte per coarse point and hidden triangle).
const PROBE_CACHE_BYTES: usize = 1 << 28;

/// Visibility of the probes from a coarse grid of the scan points, shared by all
/// transients (confocal grids only): the coherence of visibility across the wall. For
/// scan point l in the grid cell with corners q₁…q₄ (every `step`-th grid point), a probe
/// p takes the common value of v(q_i, p) when the corners agree, and its own shadow ray
/// l → p when they do not (a shadow edge crosses the cell). v(q, p) is traced once, when
/// first asked, and kept: a pure function of q and p, so the result is the same bits in
/// any order, at any thread count and in any slice of the transients. The approximation:
/// an occluder feature smaller than the cell that all four corners see past (or all miss).
pub(crate) struct ProbeCache {
    /// Grid shape (ix-major, as [`nlos_core::ScanPoints::grid_on_plane`] lays it out).
    n: [usize; 2],
    step: usize,
    /// Coarse points per axis (0, step, 2 step, …, and the last grid index).
    m: [usize; 2],
    /// The coarse points' positions, `cx * m[1] + cy`.
    points: Vec<DVec3>,
    /// Per coarse point, per hidden triangle: 0 not yet traced, 1 visible, 2 hidden.
    vis: Vec<std::sync::OnceLock<Box<[std::sync::atomic::AtomicU8]>>>,
    tris: usize,
}

impl ProbeCache {
    /// The cache for a confocal capture over a regular grid whose spacing is at most half
    /// [`PROBE_CACHE_SPACING_M`] (else `None`: coarse points would be no nearer than the
    /// grid's own).
    pub fn new(setup: &crate::world::CaptureSetup, tris: usize) -> Option<Self> {
        if setup.mode != nlos_core::CaptureMode::Confocal {
            return None;
        }
        let pts = &setup.lasers;
        let [nx, ny] = pts.grid?;
        if nx < 2 || ny < 2 || pts.len() != nx * ny {
            return None;
        }
        // Regular: p(ix, iy) = p(0, 0) + ix du + iy dv to 1e-6 of the spacing.
        let at = |ix: usize, iy: usize| pts.points[ix * ny + iy];
        let (o, du, dv) = (at(0, 0), at(1, 0) - at(0, 0), at(0, 1) - at(0, 0));
        let h = du.length().max(dv.length());
        let regular = (0..nx).all(|ix| {
            (0..ny)
                .all(|iy| (at(ix, iy) - o - du * ix as f64 - dv * iy as f64).length() <= 1e-6 * h)
        });
        let step = (PROBE_CACHE_SPACING_M / h).round() as usize;
        if !regular || step < 2 {
            return None;
        }
        let count = |n: usize| (n - 1).div_ceil(step) + 1;
        let m = [count(nx), count(ny)];
        if m[0] * m[1] * tris > PROBE_CACHE_BYTES {
            return None;
        }
        let coord = |c: usize, n: usize| (c * step).min(n - 1);
        let points = (0..m[0])
            .flat_map(|cx| (0..m[1]).map(move |cy| (cx, cy)))
            .map(|(cx, cy)| at(coord(cx, nx), coord(cy, ny)))
            .collect();
        Some(Self {
            n: [nx, ny],
            step,
            m,
            points,
            vis: (0..m[0] * m[1])
                .map(|_| std::sync::OnceLock::new())
                .collect(),
            tris,
        })
    }

    /// The coarse points of transient k's cell (k = its grid index, confocal): both
    /// corners along an axis, or one where k lies on a coarse line. `None` when k is itself
    /// a coarse point (its own rays are the cache's values).
    pub fn cell(&self, k: usize) -> Option<Vec<usize>> {
        let (ix, iy) = (k / self.n[1], k % self.n[1]);
        let axis = |i: usize, n: usize, m: usize| -> Vec<usize> {
            let c = i / self.step;
            if i == n - 1 {
                vec![m - 1]
            } else if i.is_multiple_of(self.step) {
                vec![c]
            } else {
                vec![c, c + 1]
            }
        };
        let (xs, ys) = (
            axis(ix, self.n[0], self.m[0]),
            axis(iy, self.n[1], self.m[1]),
        );
        if xs.len() == 1 && ys.len() == 1 {
            return None;
        }
        Some(
            xs.iter()
                .flat_map(|&cx| ys.iter().map(move |&cy| cx * self.m[1] + cy))
                .collect(),
        )
    }

    /// v(q, p) for coarse point `c` and the probe `p` of triangle `tri`, traced once
    /// (`rays` counts the trace; two threads may both trace a value first asked at once).
    fn at(
        &self,
        c: usize,
        tri: u32,
        p: DVec3,
        occ: &crate::bvh::Occluders,
        rays: &mut u64,
    ) -> bool {
        use std::sync::atomic::{AtomicU8, Ordering::Relaxed};
        let row = self.vis[c].get_or_init(|| (0..self.tris).map(|_| AtomicU8::new(0)).collect());
        match row[tri as usize].load(Relaxed) {
            1 => true,
            2 => false,
            _ => {
                *rays += 1;
                let v = occ.visible(self.points[c], p);
                row[tri as usize].store(if v { 1 } else { 2 }, Relaxed);
                v
            }
        }
    }

    /// The corners' common value, or `None` when they disagree.
    fn decide(
        &self,
        cell: &[usize],
        tri: u32,
        p: DVec3,
        occ: &crate::bvh::Occluders,
        rays: &mut u64,
    ) -> Option<bool> {
        let first = self.at(cell[0], tri, p, occ, rays);
        cell[1..]
            .iter()
            .all(|&c| self.at(c, tri, p, occ, rays) == first)
            .then_some(first)
    }
}

/// What the culling walk ([`ClusterTree::turned_away`]) reads of a node, packed apart
/// from the rest (a third of a [`Node`]'s bytes: the walk is memory-bound).
#[derive(Debug, Clone, Copy)]
struct CullNode {
    axis: DVec3,
    cos_cone: f64,
    sin_cone: f64,
    mm: Sym,
    left: u32,
    right: u32,
    /// The node's range of triangles: `first..first + count` of [`ClusterTree::normals`].
    first: u32,
    count: u32,
}

/// What the per-transient walk tests for every node it visits, packed apart from the
/// moments it reads only on acceptance (a third of a [`Node`]'s bytes: the walk is
/// memory-bound).
#[derive(Debug, Clone, Copy)]
struct Hot {
    centroid: DVec3,
    radius: f64,
    axis: DVec3,
    cos_cone: f64,
    sin_cone: f64,
    outward: f64,
    left: u32,
    right: u32,
    first: u32,
    surface: u32,
    probe_tri: u32,
    lambertian: bool,
    oriented: bool,
    /// The cone is known (half-angle < π).
    coned: bool,
}

/// The cluster hierarchy over a scene's hidden triangles (built once per render).
pub(crate) struct ClusterTree {
    nodes: Vec<Node>,
    hot: Vec<Hot>,
    cull: Vec<CullNode>,
    /// Per hidden triangle (in `Prepared::hidden` order): its normal and (ρ/π) A, for the
    /// culling walk's linear scan of small subtrees.
    normals: Vec<[f64; 4]>,
    /// The closed surfaces (up to holes) of the hidden triangles.
    surfaces: Vec<Surface>,
}

impl ClusterTree {
    pub fn build(hidden: &[HiddenTri]) -> Self {
        let mut tree = ClusterTree {
            nodes: Vec::new(),
            cull: Vec::new(),
            normals: Vec::new(),
            surfaces: Vec::new(),
            hot: Vec::new(),
        };
        if hidden.is_empty() {
            return tree;
        }
        let c: Vec<DVec3> = hidden.iter().map(HiddenTri::centroid).collect();
        let keys = morton_keys(&c);
        let oriented = winding_consistent(hidden);
        let (sides, surfaces) = surfaces(hidden);
        tree.surfaces = surfaces;
        tree.nodes.reserve(2 * hidden.len());
        tree.build_range(hidden, &keys, &oriented, &sides, 0, hidden.len());
        for n in &mut tree.nodes {
            // Covariance about the centroid: E[x xᵀ] − c cᵀ, area-weighted.
            let cc = sym_outer(n.centroid, n.area);
            n.cov = std::array::from_fn(|i| (n.cov[i] - cc[i]) / n.area);
        }
        // Triangle counts, children before parents (a node precedes its subtree).
        let mut count = vec![1u32; tree.nodes.len()];
        for id in (0..tree.nodes.len()).rev() {
            let n = &tree.nodes[id];
            if n.left != NONE {
                count[id] = count[n.left as usize] + count[n.right as usize];
            }
        }
        tree.hot = tree
            .nodes
            .iter()
            .map(|n| Hot {
                centroid: n.centroid,
                radius: n.radius,
                axis: n.axis,
                cos_cone: n.cos_cone,
                sin_cone: n.sin_cone,
                outward: n.outward,
                left: n.left,
                right: n.right,
                first: n.first,
                surface: n.surface,
                probe_tri: n.probe_tri,
                lambertian: n.lambertian,
                oriented: n.oriented,
                coned: n.cone < PI,
            })
            .collect();
        tree.cull = tree
            .nodes
            .iter()
            .zip(&count)
            .map(|(n, &count)| CullNode {
                axis: n.axis,
                cos_cone: n.cos_cone,
                sin_cone: n.sin_cone,
                mm: n.mm,
                left: n.left,
                right: n.right,
                first: n.first,
                count,
            })
            .collect();
        tree.normals = hidden
            .iter()
            .map(|t| {
                let w = match t.material {
                    Material::Lambertian { albedo } => albedo / PI * t.area,
                    _ => 0.0,
                };
                [t.n.x, t.n.y, t.n.z, w]
            })
            .collect();
        tree
    }

    /// Builds the node of triangles `a..b` (and below it); returns its index.
    fn build_range(
        &mut self,
        hidden: &[HiddenTri],
        keys: &[u64],
        oriented: &[bool],
        sides: &[(u32, f64)],
        a: usize,
        b: usize,
    ) -> u32 {
        let id = self.nodes.len() as u32;
        if b - a == 1 {
            let t = &hidden[a];
            let c = t.centroid();
            let w = match t.material {
                Material::Lambertian { albedo } => albedo / PI,
                _ => 0.0,
            };
            // E[x xᵀ] over a triangle = (Σ v vᵀ + (Σ v)(Σ v)ᵀ) / 12.
            let sum = t.v[0] + t.v[1] + t.v[2];
            let mut second = sym_outer(sum, 1.0);
            for v in t.v {
                second = sym_add(second, sym_outer(v, 1.0));
            }
            let second = second.map(|x| x * t.area / 12.0);
            self.nodes.push(Node {
                first: a as u32,
                left: NONE,
                right: NONE,
                centroid: c,
                radius: t.v.iter().map(|&v| (v - c).length()).fold(0.0, f64::max),
                area: t.area,
                axis: t.n,
                cone: 0.0,
                cos_cone: 1.0,
                sin_cone: 0.0,
                lambertian: matches!(t.material, Material::Lambertian { .. }),
                oriented: oriented[a],
                outward: sides[a].1,
                surface: sides[a].0,
                a: w * t.area,
                m: w * t.area * t.n,
                mm: sym_outer(t.n, w * t.area),
                cov: second,
                probe: c,
                probe_n: t.n,
                probe_tri: a as u32,
            });
            return id;
        }
        let (ka, kb) = (keys[a], keys[b - 1]);
        let split = if ka == kb {
            (a + b) / 2
        } else {
            let bit = 63 - (ka ^ kb).leading_zeros();
            let mask = !0u64 << bit;
            let prefix = ka & mask;
            a + keys[a..b].partition_point(|&k| k & mask == prefix)
        };
        let split = split.clamp(a + 1, b - 1);
        self.nodes.push(Node {
            first: a as u32,
            left: NONE,
            right: NONE,
            centroid: DVec3::ZERO,
            radius: 0.0,
            area: 0.0,
            axis: DVec3::Z,
            cone: PI,
            cos_cone: -1.0,
            sin_cone: 0.0,
            lambertian: false,
            oriented: false,
            outward: 0.0,
            surface: NONE,
            a: 0.0,
            m: DVec3::ZERO,
            mm: [0.0; 6],
            cov: [0.0; 6],
            probe: DVec3::ZERO,
            probe_n: DVec3::Z,
            probe_tri: NONE,
        });
        let l = self.build_range(hidden, keys, oriented, sides, a, split);
        let r = self.build_range(hidden, keys, oriented, sides, split, b);
        let (nl, nr) = (&self.nodes[l as usize], &self.nodes[r as usize]);
        let area = nl.area + nr.area;
        let centroid = (nl.centroid * nl.area + nr.centroid * nr.area) / area;
        let radius = ((nl.centroid - centroid).length() + nl.radius)
            .max((nr.centroid - centroid).length() + nr.radius);
        let sum_n = nl.axis * nl.area + nr.axis * nr.area;
        let (axis, cone) = if sum_n.length() > 1e-9 * area {
            let axis = sum_n.normalize();
            let ang = |n: &Node| axis.dot(n.axis).clamp(-1.0, 1.0).acos() + n.cone;
            (axis, ang(nl).max(ang(nr)).min(PI))
        } else {
            (DVec3::Z, PI)
        };
        // The children's probe nearer the centroid among those whose normal is within
        // 45° of the axis (else the better aligned): a probe on a micro-facet turned away
        // would be shadowed by its own neighbours.
        let score = |n: &Node| {
            let d2 = (n.probe - centroid).length_squared();
            let aligned = n.probe_n.dot(axis) > std::f64::consts::FRAC_1_SQRT_2;
            (!aligned, if aligned { d2 } else { -n.probe_n.dot(axis) })
        };
        let (probe, probe_n, probe_tri) = if score(nl) <= score(nr) {
            (nl.probe, nl.probe_n, nl.probe_tri)
        } else {
            (nr.probe, nr.probe_n, nr.probe_tri)
        };
        let node = Node {
            first: a as u32,
            left: l,
            right: r,
            centroid,
            radius,
            area,
            axis,
            cone,
            cos_cone: cone.cos(),
            sin_cone: cone.sin(),
            lambertian: nl.lambertian && nr.lambertian,
            oriented: nl.oriented && nr.oriented,
            outward: if nl.outward == nr.outward && nl.surface == nr.surface {
                nl.outward
            } else {
                0.0
            },
            surface: if nl.surface == nr.surface {
                nl.surface
            } else {
                NONE
            },
            a: nl.a + nr.a,
            m: nl.m + nr.m,
            mm: sym_add(nl.mm, nr.mm),
            cov: sym_add(nl.cov, nr.cov),
            probe,
            probe_n,
            probe_tri,
        };
        self.nodes[id as usize] = node;
        id
    }
}

impl ClusterTree {
    /// Σ (ρ/π) A (n·ω_l)(n·ω_s) over the triangles of node `id` that do not face both
    /// ω_l and ω_s (n·ω ≤ 0 for either), found by descending only where a normal cone
    /// straddles; the directions are the node's (constant), as in its M-form.
    fn turned_away(&self, id: u32, wl: DVec3, ws: DVec3) -> f64 {
        let n = &self.cull[id as usize];
        let (cl, cs) = (n.axis.dot(wl), n.axis.dot(ws));
        if n.left == NONE {
            return if cl > 0.0 && cs > 0.0 {
                0.0
            } else {
                sym_form(&n.mm, wl, ws)
            };
        }
        let (cc, sc) = (n.cos_cone, n.sin_cone);
        if within(cl, cc, sc) && within(cs, cc, sc) {
            return 0.0;
        }
        if within(-cl, cc, sc) || within(-cs, cc, sc) {
            return sym_form(&n.mm, wl, ws);
        }
        if n.count <= CULL_SCAN {
            // Small straddling subtree: its triangles in one pass (the same sum as the
            // leaves below, without the per-node tests).
            let range = n.first as usize..(n.first + n.count) as usize;
            return self.normals[range]
                .iter()
                .map(|t| {
                    let nt = DVec3::new(t[0], t[1], t[2]);
                    let (a, b) = (nt.dot(wl), nt.dot(ws));
                    if a > 0.0 && b > 0.0 {
                        0.0
                    } else {
                        t[3] * a * b
                    }
                })
                .sum();
        }
        self.turned_away(n.left, wl, ws) + self.turned_away(n.right, wl, ws)
    }
}

/// One transient's traversal: the subdivision state for the exact fallback, plus the
/// accepted clusters.
struct Walk<'c, 'p, 'a> {
    ctx: Subdivision<'p, 'a>,
    prep: &'p Prepared<'a>,
    tree: &'c ClusterTree,
    max_sa: f64,
    max_fp_m: f64,
    inv_bin: f64,
    clusters: u64,
    /// Per closed surface of the tree: l and s lie outside its bounding box (so outside
    /// the surface), and visibility is on — a node of it turned away from l or s is hidden.
    outside: Vec<bool>,
    /// The probe cache and the coarse grid points around this transient's scan point.
    coarse: Option<(&'p ProbeCache, Vec<usize>)>,
    /// Probe decisions taken from the coarse grid.
    reused: u64,
}

/// What [`Walk::accept`] decides for a node.
enum Verdict {
    /// Too large, grazing or straddling: look at the children (or subdivide a leaf).
    Descend,
    /// Wholly turned away from l or s on a closed surface that l and s are outside of:
    /// the surface's near side hides it, no contribution and no rays.
    Hidden,
    /// Weight, mean path and kernel half-width of an accepted node.
    Accept(f64, f64, f64),
}

/// The method's thresholds (`Method::Hierarchical`): accepted clusters' solid angle and
/// time footprint, and those of the exact subdivision below them.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Thresholds {
    pub cluster_solid_angle_sr: f64,
    pub cluster_footprint_bins: f64,
    pub max_solid_angle_sr: f64,
    pub max_footprint_bins: f64,
}

/// Eq. S13 for transient `k` over the cluster hierarchy; probes decided from the coarse
/// grid where `probe_cache` is given and its corners agree.
pub(crate) fn render_transient(
    prep: &Prepared,
    tree: &ClusterTree,
    probe_cache: Option<&ProbeCache>,
    k: usize,
    thresholds: &Thresholds,
) -> TransientResult {
    let &Thresholds {
        cluster_solid_angle_sr: cluster_sa,
        cluster_footprint_bins: cluster_fp_bins,
        max_solid_angle_sr: max_sa,
        max_footprint_bins: max_fp_bins,
    } = thresholds;
    let ctx = Subdivision::new(prep, k, max_sa, max_fp_bins);
    let (l, s) = (ctx.pair.l, ctx.pair.s);
    let out = |p: DVec3, [lo, hi]: [DVec3; 2]| p.cmplt(lo).any() || p.cmpgt(hi).any();
    let outside = tree
        .surfaces
        .iter()
        .map(|f| prep.terms.visibility && out(l, f.bbox) && out(s, f.bbox))
        .collect();
    let coarse = probe_cache.and_then(|c| c.cell(k).map(|cell| (c, cell)));
    let mut w = Walk {
        ctx,
        outside,
        coarse,
        reused: 0,
        prep,
        tree,
        max_sa: cluster_sa,
        max_fp_m: cluster_fp_bins * prep.time.bin_width_m,
        inv_bin: 1.0 / prep.time.bin_width_m,
        clusters: 0,
    };
    if !tree.nodes.is_empty() {
        w.node(0, None);
    }
    let (clusters, reused) = (w.clusters, w.reused);
    let mut r = w.ctx.finish();
    r.paths += clusters;
    r.depth_map_decisions += reused;
    r
}

impl Walk<'_, '_, '_> {
    fn node(&mut self, id: u32, probe_visible: Option<bool>) {
        let (tree, prep) = (self.tree, self.prep);
        let n = &tree.hot[id as usize];
        let weight = match self.accept(id, n) {
            Verdict::Hidden => return,
            Verdict::Accept(w, mu, h) => Some((w, mu, h)),
            Verdict::Descend => None,
        };
        if let Some(weight) = weight {
            let vis = prep.terms.visibility;
            let v = if !vis {
                Some(true)
            } else {
                let own = probe_visible
                    .unwrap_or_else(|| self.probe(tree.nodes[id as usize].probe, n.probe_tri));
                if n.left == NONE {
                    Some(own)
                } else {
                    let (cl, cr) = (n.left as usize, n.right as usize);
                    let (tl, tr) = (tree.hot[cl].probe_tri, tree.hot[cr].probe_tri);
                    // A child's probe may be the node's own (the nearer one is inherited).
                    let vl = if tl == n.probe_tri {
                        own
                    } else {
                        self.probe(tree.nodes[cl].probe, tl)
                    };
                    let vr = if tr == n.probe_tri {
                        own
                    } else {
                        self.probe(tree.nodes[cr].probe, tr)
                    };
                    if vl == own && vr == own {
                        Some(own)
                    } else {
                        // Mixed: descend, passing the children their known probes.
                        self.node(n.left, Some(vl));
                        self.node(n.right, Some(vr));
                        return;
                    }
                }
            };
            if v == Some(true) && weight.0 > 0.0 {
                self.clusters += 1;
                let t0 = prep.time.t_start_m;
                let (mu, h) = (weight.1, weight.2);
                let u = [mu - h, mu, mu + h].map(|x| (x - t0) * self.inv_bin);
                self.ctx.acc.deposit_triangular(u, weight.0);
            }
            return;
        }
        if n.left == NONE {
            self.ctx.triangle(&prep.hidden[n.first as usize]);
            return;
        }
        let (l, r) = (n.left, n.right);
        // A child whose probe is this node's inherits its known visibility.
        let pass = |c: u32| {
            (tree.hot[c as usize].probe_tri == n.probe_tri)
                .then_some(probe_visible)
                .flatten()
        };
        let (pl, pr) = (pass(l), pass(r));
        self.node(l, pl);
        self.node(r, pr);
    }

    /// v for a probe point `p`, the centroid of hidden triangle `tri`: one shadow ray
    /// when l = s, or the [`ProbeCache`]'s decision from the coarse grid around l.
    #[inline]
    fn probe(&mut self, p: DVec3, tri: u32) -> bool {
        let pair = self.ctx.pair;
        let occ = &self.prep.occ;
        if let Some((cache, cell)) = &self.coarse {
            if let Some(v) = cache.decide(cell, tri, p, occ, &mut self.ctx.rays) {
                self.reused += 1;
                return v;
            }
        }
        self.ctx.rays += 1;
        let vl = occ.visible(pair.l, p);
        if !vl || pair.same_point {
            return vl;
        }
        self.ctx.rays += 1;
        occ.visible(pair.s, p)
    }

    /// The node's (weight, mean path, kernel half-width) when it passes the geometric
    /// tests 1–3 of the module docs; [`Verdict::Hidden`] when it lies on a closed surface
    /// and is wholly turned away from l or s.
    #[inline]
    fn accept(&self, id: u32, n: &Hot) -> Verdict {
        let prep = self.prep;
        let pair = &self.ctx.pair;
        let c = n.centroid;
        let dl = pair.l - c;
        let rl2 = dl.length_squared();
        let ds = pair.s - c;
        let rs2 = ds.length_squared();
        let (rl, rs) = (rl2.sqrt(), rs2.sqrt());
        let (wl, ws) = (dl / rl, ds / rs);
        // Cone test: the angle between the axis and ω toward x, widened by the cone and
        // by the spread of directions to x over the bounding sphere.
        // Angles as (cos, sin) pairs, no inverse trigonometry: the spread σ has sin σ = R/r,
        // the widened half-angle e = θ + σ, and α ± e ≶ 90° is `within` of ±cos α.
        let spread = |r: f64| {
            let s = (n.radius / r).min(1.0);
            ((1.0 - s * s).sqrt(), s)
        };
        let widen = |(c, s): (f64, f64)| {
            (
                n.cos_cone * c - n.sin_cone * s,
                n.sin_cone * c + n.cos_cone * s,
            )
        };
        let (cl, cs) = (n.axis.dot(wl), n.axis.dot(ws));
        let (sl, ss) = (spread(rl), spread(rs));
        let (wide_l, wide_s) = (widen(sl), widen(ss));
        // A closed surface seen from outside hides whatever of it is turned away from the
        // viewpoint (a segment from outside to a point whose outward normal faces away
        // enters the solid before it). With holes, the segment may enter through one:
        // unless the segments from the viewpoint to the node's sphere miss every hole's
        // sphere (which holds its cap), nothing is decided here. If every triangle of the
        // node, over every point of its sphere, is turned away from l (or from s) and no
        // hole is in the way from l (or s), it contributes nothing (the exact
        // subdivision's shadow rays find the same, one triangle at a time).
        let closed = n.outward != 0.0 && self.outside[n.surface as usize];
        let sealed = |x: DVec3, u: DVec3, r: f64| {
            let holes = &self.tree.surfaces[n.surface as usize].holes;
            holes
                .iter()
                .all(|&hole| !cone_meets(x, -u, r, n.radius, hole))
        };
        if closed
            && ((within(-n.outward * cl, wide_l.0, wide_l.1) && sealed(pair.l, wl, rl))
                || (within(-n.outward * cs, wide_s.0, wide_s.1) && sealed(pair.s, ws, rs)))
        {
            return Verdict::Hidden;
        }
        if !n.lambertian {
            return Verdict::Descend;
        }
        let r2 = n.radius * n.radius;
        if PI * r2 > self.max_sa * rl2 || PI * r2 > self.max_sa * rs2 {
            return Verdict::Descend;
        }
        // Wholly in front of the wall at l and at s.
        if -pair.nl.dot(dl) <= n.radius || -pair.ns.dot(ds) <= n.radius {
            return Verdict::Descend;
        }
        let side = |(el_c, el_s): (f64, f64), (es_c, es_s): (f64, f64)| {
            if within(cl, el_c, el_s) && within(cs, es_c, es_s) {
                Some(1.0)
            } else if within(-cl, el_c, el_s) && within(-cs, es_c, es_s) {
                Some(-1.0)
            } else {
                None
            }
        };
        let t = &prep.terms;
        let (sign, cull) = match side(wide_l, wide_s) {
            Some(sign) => (sign, false),
            // The cone straddles but the axis does not: with a consistent winding the
            // triangles turned away from l or s (relative to the axis' side) are the
            // surface's far side, occluded by the near side; they are culled below.
            None if n.oriented
                && n.coned
                && t.object_cos_laser
                && t.object_cos_sensor
                && t.visibility =>
            {
                match side(sl, ss) {
                    Some(sign) => (sign, true),
                    None => return Verdict::Descend,
                }
            }
            None => return Verdict::Descend,
        };
        // The axis' side faces l and s, and what culling keeps faces both from that side;
        // if that is the surface's inner side, the near side hides it all.
        if closed && sign * n.outward < 0.0 && (sealed(pair.l, wl, rl) || sealed(pair.s, ws, rs)) {
            return Verdict::Hidden;
        }
        // Time footprint: path gradient g = −(ω_l + ω_s), variance gᵀ C g, plus the
        // path's curvature (#20 item 3): its Hessian H = (I − ω_l ω_lᵀ)/r_l +
        // (I − ω_s ω_sᵀ)/r_s moves the mean path over the node to path(c) + ½ tr(H C)
        // and, where the gradient vanishes (a node facing l and s), spreads it over
        // [path(c), path(c) + 2 · shift] (variance shift²/3, exact for a disc).
        // The moments, read only here.
        let n = &self.tree.nodes[id as usize];
        let g = -(wl + ws);
        let trc = n.cov[0] + n.cov[1] + n.cov[2];
        let shift =
            0.5 * ((trc - sym_form(&n.cov, wl, wl)) / rl + (trc - sym_form(&n.cov, ws, ws)) / rs);
        let var = (sym_form(&n.cov, g, g) + shift * shift / 3.0).max(0.0);
        let h = (6.0 * var).sqrt();
        if 2.0 * h > self.max_fp_m {
            return Verdict::Descend;
        }
        let obj = match (t.object_cos_laser, t.object_cos_sensor) {
            (true, true) if cull => {
                sym_form(&n.mm, wl, ws) - self.tree.turned_away(id, sign * wl, sign * ws)
            }
            (true, true) => sym_form(&n.mm, wl, ws),
            (true, false) => sign * n.m.dot(wl),
            (false, true) => sign * n.m.dot(ws),
            (false, false) => n.a,
        };
        let pick = |on: bool, v: f64| if on { v } else { 1.0 };
        let cos_l = -wl.dot(pair.nl);
        let cos_s = -ws.dot(pair.ns);
        let w = pair.gamma
            * obj
            * pick(t.wall_cos_laser, cos_l)
            * pick(t.wall_cos_sensor, cos_s)
            * pick(t.falloff_laser, 1.0 / rl2)
            * pick(t.falloff_sensor, 1.0 / rs2);
        Verdict::Accept(w, prep.path(pair, c) + shift, h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    /// A closed, consistently wound sphere of `2 k²` triangles with jittered vertices
    /// (noisy normals, as a scanned mesh's).
    fn noisy_sphere(k: usize, jitter: f64) -> Vec<HiddenTri> {
        let mut rng = nlos_core::rng::stream(7, 0, 0);
        let grid: Vec<Vec<DVec3>> = (0..=k)
            .map(|i| {
                let th = PI * i as f64 / k as f64;
                (0..k)
                    .map(|j| {
                        let ph = 2.0 * PI * j as f64 / k as f64;
                        let r = if i == 0 || i == k {
                            1.0
                        } else {
                            1.0 + jitter * rng.random_range(-1.0..1.0)
                        };
                        r * DVec3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos())
                    })
                    .collect()
            })
            .collect();
        // The poles are one vertex each.
        let v = |i: usize, j: usize| {
            if i == 0 || i == k {
                grid[i][0]
            } else {
                grid[i][j % k]
            }
        };
        let mut tris = Vec::new();
        for i in 0..k {
            for j in 0..k {
                let (a, b, c, d) = (v(i, j), v(i, j + 1), v(i + 1, j), v(i + 1, j + 1));
                for t in [[a, c, d], [a, d, b]] {
                    let cr = (t[1] - t[0]).cross(t[2] - t[0]);
                    if cr.length() > 1e-12 {
                        tris.push(HiddenTri {
                            v: t,
                            n: cr.normalize(),
                            area: 0.5 * cr.length(),
                            material: Material::Lambertian { albedo: 0.7 },
                        });
                    }
                }
            }
        }
        tris
    }

    /// The closed surfaces: a closed sphere is one surface without holes, every normal
    /// outward (n·x > 0 about its centre); with a cap cut off it keeps its orientation and
    /// gets one hole whose sphere holds the cut's rim; a flipped triangle (inconsistent
    /// winding) takes the whole component off every surface.
    #[test]
    fn surfaces_find_the_outer_side_and_the_holes() {
        let closed = noisy_sphere(24, 0.03);
        let (sides, surf) = surfaces(&closed);
        assert_eq!(surf.len(), 1);
        assert!(surf[0].holes.is_empty());
        for (t, &(id, o)) in closed.iter().zip(&sides) {
            assert_eq!(id, 0);
            assert_eq!(o, t.n.dot(t.centroid()).signum());
        }
        // Inward winding: every side flips.
        let inward: Vec<HiddenTri> = closed
            .iter()
            .map(|t| HiddenTri {
                v: [t.v[0], t.v[2], t.v[1]],
                n: -t.n,
                ..*t
            })
            .collect();
        let (sides_in, _) = surfaces(&inward);
        assert!(sides_in.iter().zip(&sides).all(|(a, b)| a.1 == -b.1));
        // A cap cut off below z = -0.7: one hole, its sphere around the rim.
        let holed: Vec<HiddenTri> = closed
            .iter()
            .copied()
            .filter(|t| t.centroid().z > -0.7)
            .collect();
        let (sides, surf) = surfaces(&holed);
        assert_eq!(surf.len(), 1);
        assert_eq!(surf[0].holes.len(), 1);
        let (c, r) = surf[0].holes[0];
        assert!((c - DVec3::new(0.0, 0.0, -0.75)).length() < 0.1, "{c}");
        assert!(r > 0.55 && r < 0.85, "{r}");
        assert!(holed
            .iter()
            .zip(&sides)
            .all(|(t, &(id, o))| id == 0 && o == t.n.dot(t.centroid()).signum()));
        let mut bad = closed.clone();
        bad[5].v.swap(1, 2);
        bad[5].n = -bad[5].n;
        let (sides, surf) = surfaces(&bad);
        assert!(surf.is_empty() && sides.iter().all(|&(id, o)| id == NONE && o == 0.0));
    }

    /// The culling walk (tree descent, whole-subtree shortcuts and linear scans of small
    /// subtrees) against the brute-force sum over every node's triangles.
    #[test]
    fn turned_away_matches_the_brute_force_sum() {
        let mut hidden = noisy_sphere(40, 0.03);
        let c: Vec<DVec3> = hidden.iter().map(HiddenTri::centroid).collect();
        let keys = morton_keys(&c);
        let mut order: Vec<usize> = (0..hidden.len()).collect();
        order.sort_by_key(|&i| keys[i]);
        hidden = order.iter().map(|&i| hidden[i]).collect();
        let tree = ClusterTree::build(&hidden);
        assert!(tree.nodes.iter().all(|n| n.oriented), "closed mesh");
        let mut rng = nlos_core::rng::stream(7, 1, 0);
        let mut dir = || {
            DVec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            )
            .normalize()
        };
        let (mut scanned, mut checked) = (0, 0);
        for _ in 0..20 {
            let (wl, ws) = (dir(), dir());
            for (id, cn) in tree.cull.iter().enumerate() {
                let range = cn.first as usize..(cn.first + cn.count) as usize;
                let brute: f64 = hidden[range]
                    .iter()
                    .map(|t| {
                        let (a, b) = (t.n.dot(wl), t.n.dot(ws));
                        if a > 0.0 && b > 0.0 {
                            0.0
                        } else {
                            0.7 / PI * t.area * a * b
                        }
                    })
                    .sum();
                let scale: f64 = tree.nodes[id].a;
                let got = tree.turned_away(id as u32, wl, ws);
                assert!(
                    (got - brute).abs() <= 1e-12 * scale,
                    "node {id} ({} triangles): {got} vs {brute}",
                    cn.count
                );
                checked += 1;
                scanned += usize::from(cn.count > 1 && cn.count <= CULL_SCAN);
            }
        }
        assert!(scanned > 0 && checked > scanned);
    }
}
