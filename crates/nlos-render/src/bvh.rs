//! Shadow-ray visibility v(p; l, s) of Eq. S13/S15 over all geometry, wall included.
//!
//! Obvhs compressed-wide BVHs (CWBVH, `very_slow_build`). The triangles are stored in each
//! BVH's `primitive_indices` order, so the ids the traversal hands out index them directly
//! (with spatial pre-splits an input triangle can appear more than once, which is harmless
//! for occlusion queries).
//!
//! With a relay-wall plane ([`Occluders::build_with_plane`]) the triangles lying wholly on
//! or behind the plane (the wall's own two triangles, 1e-5 m behind it) go into a second
//! BVH that a segment is tested against only when it can reach behind the plane. Every
//! visibility query of the integrators joins a hidden point in front of the wall to a wall
//! point, so it never can: the wall's huge triangles, whose bounding box every such
//! segment enters, are out of the shadow rays' way (BENCHMARKS.md has the speed-up).

use glam::{DVec3, Vec3, Vec3A};
use obvhs::{
    cwbvh::builder::build_cwbvh_from_tris, cwbvh::CwBvh, ray::Ray, triangle::Triangle,
    BvhBuildParams,
};
use std::time::Duration;

/// Absolute part of the shadow-ray offset, metres: rays start and stop this far from
/// their end points so that the surfaces they leave or reach do not occlude them.
pub const SHADOW_EPS_M: f64 = 1e-4;
/// Relative part of the shadow-ray offset (f32 vertices carry ~1e-7 relative error).
pub const SHADOW_EPS_REL: f64 = 1e-5;

/// One BVH over a subset of the input triangles.
struct Part {
    bvh: CwBvh,
    /// Triangles in `bvh.primitive_indices` order.
    tris: Vec<Triangle>,
    /// Input index of every BVH primitive, in `bvh.primitive_indices` order.
    ids: Vec<u32>,
}

impl Part {
    fn build(input: &[Triangle], ids: Vec<u32>) -> Option<Self> {
        if ids.is_empty() {
            return None;
        }
        let sub: Vec<Triangle> = ids.iter().map(|&i| input[i as usize]).collect();
        let bvh = build_cwbvh_from_tris(
            &sub,
            BvhBuildParams::very_slow_build(),
            &mut Duration::default(),
        );
        let tris = bvh
            .primitive_indices
            .iter()
            .map(|&i| sub[i as usize])
            .collect();
        let ids = bvh
            .primitive_indices
            .iter()
            .map(|&i| ids[i as usize])
            .collect();
        Some(Self { bvh, tris, ids })
    }

    #[inline]
    fn miss(&self, ray: Ray) -> bool {
        let tris = &self.tris;
        self.bvh
            .ray_traverse_miss(ray, |r, id| tris[id].intersect(r))
    }

    fn closest(&self, ray: Ray) -> Option<(usize, f32)> {
        let mut hit = obvhs::ray::RayHit::none();
        let tris = &self.tris;
        self.bvh
            .ray_traverse(ray, &mut hit, |r, id| tris[id].intersect(r))
            .then(|| (self.ids[hit.primitive_id as usize] as usize, hit.t))
    }
}

/// The occlusion structure.
pub struct Occluders {
    /// Triangles with a vertex in front of the plane (all of them without a plane).
    front: Option<Part>,
    /// Triangles wholly on or behind the plane.
    back: Option<Part>,
    /// A point of the plane and its unit normal (toward the scene).
    plane: Option<(DVec3, DVec3)>,
    /// The input triangles in input order, for brute-force reference queries.
    input: Vec<Triangle>,
}

fn to_tri(t: &[Vec3; 3]) -> Triangle {
    Triangle {
        v0: Vec3A::from(t[0]),
        v1: Vec3A::from(t[1]),
        v2: Vec3A::from(t[2]),
    }
}

impl Occluders {
    /// One BVH over `triangles` (any winding, any role).
    pub fn build(triangles: &[[Vec3; 3]]) -> Self {
        let input: Vec<Triangle> = triangles.iter().map(to_tri).collect();
        let front = Part::build(&input, (0..input.len() as u32).collect());
        Self {
            front,
            back: None,
            plane: None,
            input,
        }
    }

    /// As [`Occluders::build`], with the triangles wholly on or behind the plane through
    /// `point` with normal `normal` (the relay wall's) in a BVH of their own, traversed
    /// only by segments that reach behind the plane. Same answers as [`Occluders::build`].
    pub fn build_with_plane(triangles: &[[Vec3; 3]], point: DVec3, normal: DVec3) -> Self {
        let input: Vec<Triangle> = triangles.iter().map(to_tri).collect();
        let n = normal.normalize();
        let (mut front, mut back) = (Vec::new(), Vec::new());
        for (i, t) in triangles.iter().enumerate() {
            if t.iter().all(|v| n.dot(v.as_dvec3() - point) <= 0.0) {
                back.push(i as u32);
            } else {
                front.push(i as u32);
            }
        }
        Self {
            front: Part::build(&input, front),
            back: Part::build(&input, back),
            plane: Some((point, n)),
            input,
        }
    }

    pub fn triangle_count(&self) -> usize {
        self.input.len()
    }

    /// The shadow ray from `a` toward `b`, shortened at both ends by the epsilon offset;
    /// `None` when the two points are closer than twice the offset (taken as visible).
    #[inline]
    fn segment(a: DVec3, b: DVec3) -> Option<Ray> {
        let d = b - a;
        let len = d.length();
        let eps = SHADOW_EPS_M + SHADOW_EPS_REL * len;
        if len.is_nan() || len <= 2.0 * eps {
            return None;
        }
        let dir = d / len;
        Some(Ray::new(
            a.as_vec3a(),
            dir.as_vec3a(),
            eps as f32,
            (len - eps) as f32,
        ))
    }

    /// Whether the open segment a–b can meet a triangle wholly on or behind the plane:
    /// not when both ends are on the front side and one of them strictly.
    #[inline]
    fn reaches_back(&self, a: DVec3, b: DVec3) -> bool {
        match self.plane {
            None => true,
            Some((o, n)) => {
                let (da, db) = (n.dot(a - o), n.dot(b - o));
                !(da >= 0.0 && db >= 0.0 && da.max(db) > 0.0)
            }
        }
    }

    /// True when nothing blocks the open segment between `a` and `b` (early-out query).
    ///
    /// The ray runs from `a` to `b`; the integrators pass the wall point as `a` and the
    /// hidden point as `b`: a ray that starts in free space meets the occluders, which lie
    /// between the two, before the hidden point's own neighbourhood (whose triangles it
    /// cannot hit, and which the opposite direction visits first): ≈ 12 % less CPU time for
    /// the bunny's deterministic render with exact rays (BENCHMARKS.md).
    #[inline]
    pub fn visible(&self, a: DVec3, b: DVec3) -> bool {
        let Some(ray) = Self::segment(a, b) else {
            return true;
        };
        if let Some(f) = &self.front {
            if !f.miss(ray) {
                return false;
            }
        }
        match &self.back {
            Some(k) if self.reaches_back(a, b) => k.miss(ray),
            _ => true,
        }
    }

    /// Reference: the same query by testing every triangle.
    pub fn visible_brute_force(&self, a: DVec3, b: DVec3) -> bool {
        let Some(ray) = Self::segment(a, b) else {
            return true;
        };
        self.input
            .iter()
            .all(|t| t.intersect(&ray).partial_cmp(&ray.tmax) != Some(std::cmp::Ordering::Less))
    }

    /// Closest hit along a ray from `origin` in unit direction `dir`, beyond `tmin`:
    /// `(input triangle index, distance)`.
    pub fn closest_hit(&self, origin: DVec3, dir: DVec3, tmin: f64) -> Option<(usize, f64)> {
        let ray = Ray::new(
            origin.as_vec3a(),
            dir.as_vec3a(),
            tmin as f32,
            f32::INFINITY,
        );
        let f = self.front.as_ref().and_then(|p| p.closest(ray));
        // Leaving the front side away from the plane, the ray cannot reach behind it.
        let away = self
            .plane
            .is_some_and(|(o, n)| n.dot(origin - o) > 0.0 && n.dot(dir) >= 0.0);
        let b = match &self.back {
            Some(p) if !away => p.closest(ray),
            _ => None,
        };
        let best = match (f, b) {
            (Some(x), Some(y)) => Some(if y.1 < x.1 { y } else { x }),
            (x, y) => x.or(y),
        };
        best.map(|(id, t)| (id, t as f64))
    }

    /// Reference: [`Occluders::closest_hit`] by testing every triangle.
    pub fn closest_hit_brute_force(
        &self,
        origin: DVec3,
        dir: DVec3,
        tmin: f64,
    ) -> Option<(usize, f64)> {
        let ray = Ray::new(
            origin.as_vec3a(),
            dir.as_vec3a(),
            tmin as f32,
            f32::INFINITY,
        );
        let mut best: Option<(usize, f32)> = None;
        for (i, t) in self.input.iter().enumerate() {
            let d = t.intersect(&ray);
            if d.is_finite() && best.is_none_or(|b| d < b.1) {
                best = Some((i, d));
            }
        }
        best.map(|(id, t)| (id, t as f64))
    }
}

/// Amortised visibility from one wall point x: a perspective depth map of all geometry
/// in front of the wall, projected along the wall normal onto the plane z = 1 of x's
/// frame (straight edges stay straight, 1/z is linear in the image), rasterised at pixel
/// centres with the nearest 1/z kept.
///
/// A query point p (on a hidden surface, in front of the wall) is
/// * visible when no pixel of its 3 × 3 neighbourhood holds a surface in front of it by
///   more than a slope-scaled bias (p's own surface, or farther ones, only),
/// * occluded when every pixel of the neighbourhood holds a surface clearly in front,
/// * otherwise undecided ([`None`]): the caller traces the exact shadow ray.
///
/// The map is refused (every query undecided) when a triangle straddles the wall plane.
pub struct DepthMap {
    res: usize,
    origin: DVec3,
    frame: [DVec3; 3],
    u0: f64,
    v0: f64,
    /// Pixels per unit of u = x/z.
    scale: f64,
    inv_z: Vec<f32>,
    valid: bool,
    scratch: Vec<[f64; 3]>,
}

/// Triangles closer to the wall plane than this (m) make the map invalid.
const Z_NEAR: f64 = 1e-3;

impl DepthMap {
    pub fn new(res: usize) -> Self {
        let res = res.max(16);
        Self {
            res,
            origin: DVec3::ZERO,
            frame: [DVec3::X, DVec3::Y, DVec3::Z],
            u0: 0.0,
            v0: 0.0,
            scale: 1.0,
            inv_z: vec![0.0; res * res],
            valid: false,
            scratch: Vec::new(),
        }
    }

    /// Rasterises `tris` as seen from `x` with wall normal `nx`.
    pub fn build(&mut self, x: DVec3, nx: DVec3, tris: &[[DVec3; 3]]) {
        let n = nx.normalize();
        let t = if n.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
        let t = (t - n * t.dot(n)).normalize();
        let b = n.cross(t);
        self.origin = x;
        self.frame = [t, b, n];
        self.valid = false;
        self.scratch.clear();
        let (mut umin, mut umax, mut vmin, mut vmax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for tri in tris {
            let mut front = 0;
            let mut behind = 0;
            let mut pv = [[0.0; 3]; 3];
            for (k, &v) in tri.iter().enumerate() {
                let d = v - x;
                let z = d.dot(n);
                if z > Z_NEAR {
                    front += 1;
                } else {
                    behind += 1;
                }
                pv[k] = [d.dot(t) / z, d.dot(b) / z, 1.0 / z];
            }
            if front == 0 {
                continue; // At or behind the wall: cannot block a segment in front of it.
            }
            if behind > 0 {
                return; // Straddles the wall plane: leave the map invalid.
            }
            for q in &pv {
                umin = umin.min(q[0]);
                umax = umax.max(q[0]);
                vmin = vmin.min(q[1]);
                vmax = vmax.max(q[1]);
            }
            self.scratch.extend_from_slice(&pv);
        }
        self.inv_z.iter_mut().for_each(|v| *v = 0.0);
        if self.scratch.is_empty() {
            self.valid = true;
            self.scale = 1.0;
            return;
        }
        let span = (umax - umin).max(vmax - vmin).max(1e-9);
        // Half a pixel of margin on each side.
        self.scale = (self.res as f64 - 1.0) / span;
        self.u0 = umin - 0.5 / self.scale;
        self.v0 = vmin - 0.5 / self.scale;
        let res = self.res as i64;
        let (u0, v0, sc) = (self.u0, self.v0, self.scale);
        for q in self.scratch.chunks_exact(3) {
            let p = [0, 1, 2].map(|k| ((q[k][0] - u0) * sc, (q[k][1] - v0) * sc, q[k][2]));
            let area =
                (p[1].0 - p[0].0) * (p[2].1 - p[0].1) - (p[2].0 - p[0].0) * (p[1].1 - p[0].1);
            if area.abs() < 1e-12 {
                continue;
            }
            let inv_area = 1.0 / area;
            let xmin = p[0].0.min(p[1].0).min(p[2].0);
            let xmax = p[0].0.max(p[1].0).max(p[2].0);
            let ymin = p[0].1.min(p[1].1).min(p[2].1);
            let ymax = p[0].1.max(p[1].1).max(p[2].1);
            let i0 = ((xmin - 0.5).ceil() as i64).max(0);
            let i1 = ((xmax - 0.5).floor() as i64).min(res - 1);
            let j0 = ((ymin - 0.5).ceil() as i64).max(0);
            let j1 = ((ymax - 0.5).floor() as i64).min(res - 1);
            for j in j0..=j1 {
                let py = j as f64 + 0.5;
                for i in i0..=i1 {
                    let px = i as f64 + 0.5;
                    // Barycentric weights from edge functions.
                    let w0 =
                        ((p[1].0 - px) * (p[2].1 - py) - (p[2].0 - px) * (p[1].1 - py)) * inv_area;
                    let w1 =
                        ((p[2].0 - px) * (p[0].1 - py) - (p[0].0 - px) * (p[2].1 - py)) * inv_area;
                    let w2 = 1.0 - w0 - w1;
                    if w0 < -1e-9 || w1 < -1e-9 || w2 < -1e-9 {
                        continue;
                    }
                    let iz = (w0 * p[0].2 + w1 * p[1].2 + w2 * p[2].2) as f32;
                    let cell = &mut self.inv_z[j as usize * self.res + i as usize];
                    if iz > *cell {
                        *cell = iz;
                    }
                }
            }
        }
        self.valid = true;
    }

    /// Whether p, on a surface whose unit normal is `n`, is seen from the map's origin:
    /// `Some` when the map decides it, `None` when an exact ray is needed.
    #[inline]
    pub fn query(&self, p: DVec3, n: DVec3) -> Option<bool> {
        if !self.valid {
            return None;
        }
        let d = p - self.origin;
        let z = d.dot(self.frame[2]);
        if z <= Z_NEAR {
            return None;
        }
        let len = d.length();
        let cos = (n.dot(d) / len).abs();
        if cos < 0.2 {
            return None; // Grazing: the bias would be too large to trust.
        }
        let x = (d.dot(self.frame[0]) / z - self.u0) * self.scale;
        let y = (d.dot(self.frame[1]) / z - self.v0) * self.scale;
        let (i, j) = (x.floor() as i64, y.floor() as i64);
        let res = self.res as i64;
        if i < 1 || j < 1 || i >= res - 1 || j >= res - 1 {
            return None;
        }
        // Depth (along the normal) spanned by 2 pixels on a surface at this slope.
        let pixel_m = z / self.scale;
        let bias = 2.0 * pixel_m / cos + 1e-4;
        // Count neighbours holding a surface clearly in front of p.
        let mut in_front = 0;
        for jj in j - 1..=j + 1 {
            for ii in i - 1..=i + 1 {
                let iz = self.inv_z[jj as usize * self.res + ii as usize] as f64;
                if iz > 0.0 && 1.0 / iz < z - bias {
                    in_front += 1;
                }
            }
        }
        let (all_same, all_front) = (in_front == 0, in_front == 9);
        if all_same {
            Some(true)
        } else if all_front {
            Some(false)
        } else {
            None
        }
    }
}
