//! Shadow-ray visibility v(p; l, s) of Eq. S13/S15 over all geometry, wall included.
//!
//! An obvhs compressed-wide BVH (CWBVH, `very_slow_build`) over every triangle of the
//! scene. The triangles are stored in the BVH's `primitive_indices` order, so the ids the
//! traversal hands out index them directly (with spatial pre-splits an input triangle can
//! appear more than once, which is harmless for occlusion queries).

use glam::{DVec3, Vec3, Vec3A};
use obvhs::{cwbvh::builder::build_cwbvh_from_tris, cwbvh::CwBvh, ray::Ray, triangle::Triangle, BvhBuildParams};
use std::time::Duration;

/// Absolute part of the shadow-ray offset, metres: rays start and stop this far from
/// their end points so that the surfaces they leave or reach do not occlude them.
pub const SHADOW_EPS_M: f64 = 1e-4;
/// Relative part of the shadow-ray offset (f32 vertices carry ~1e-7 relative error).
pub const SHADOW_EPS_REL: f64 = 1e-5;

/// The occlusion structure.
pub struct Occluders {
    bvh: Option<CwBvh>,
    /// Triangles in `bvh.primitive_indices` order.
    tris: Vec<Triangle>,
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
    /// Builds the BVH over `triangles` (any winding, any role).
    pub fn build(triangles: &[[Vec3; 3]]) -> Self {
        let input: Vec<Triangle> = triangles.iter().map(to_tri).collect();
        if input.is_empty() {
            return Self {
                bvh: None,
                tris: Vec::new(),
                input,
            };
        }
        let bvh = build_cwbvh_from_tris(&input, BvhBuildParams::very_slow_build(), &mut Duration::default());
        let tris = bvh.primitive_indices.iter().map(|&i| input[i as usize]).collect();
        Self {
            bvh: Some(bvh),
            tris,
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
        if !(len > 2.0 * eps) {
            return None;
        }
        let dir = d / len;
        Some(Ray::new(a.as_vec3a(), dir.as_vec3a(), eps as f32, (len - eps) as f32))
    }

    /// True when nothing blocks the open segment between `a` and `b` (early-out query).
    #[inline]
    pub fn visible(&self, a: DVec3, b: DVec3) -> bool {
        let (Some(bvh), Some(ray)) = (&self.bvh, Self::segment(a, b)) else {
            return true;
        };
        let tris = &self.tris;
        bvh.ray_traverse_miss(ray, |r, id| tris[id].intersect(r))
    }

    /// Reference: the same query by testing every triangle.
    pub fn visible_brute_force(&self, a: DVec3, b: DVec3) -> bool {
        let Some(ray) = Self::segment(a, b) else {
            return true;
        };
        self.input.iter().all(|t| !(t.intersect(&ray) < ray.tmax))
    }

    /// Closest hit along a ray from `origin` in unit direction `dir`, beyond `tmin`:
    /// `(input triangle index, distance)`.
    pub fn closest_hit(&self, origin: DVec3, dir: DVec3, tmin: f64) -> Option<(usize, f64)> {
        let bvh = self.bvh.as_ref()?;
        let ray = Ray::new(origin.as_vec3a(), dir.as_vec3a(), tmin as f32, f32::INFINITY);
        let mut hit = obvhs::ray::RayHit::none();
        let tris = &self.tris;
        if bvh.ray_traverse(ray, &mut hit, |r, id| tris[id].intersect(r)) {
            let id = bvh.primitive_indices[hit.primitive_id as usize] as usize;
            Some((id, hit.t as f64))
        } else {
            None
        }
    }
}
