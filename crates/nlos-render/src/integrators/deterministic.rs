//! The deterministic integrator of Eq. S13: per (hidden triangle, scan pair), adaptive
//! subdivision into pieces, the integrand at each piece's centroid times its area, one
//! visibility test per piece, and each piece's weight spread over its time footprint.
//!
//! The pieces are made and weighted by the kit's `Subdivision` (see `kit::subdivision`
//! for the splitting rule and the footprint). Here: the fast visibility path's depth maps
//! at l and at s, built per transient from every geometry triangle, which decide most
//! pieces' visibility before any shadow ray.

use crate::bvh::DepthMap;
use crate::kit::{Prepared, Subdivision, TransientResult};
use crate::world::RenderJob;
use glam::DVec3;

/// The fast visibility path's input, built once per render: the depth maps' resolution
/// and every geometry triangle (all roles) they are rasterised from.
pub(crate) struct DepthMaps {
    resolution: usize,
    occluder_tris: Vec<[DVec3; 3]>,
}

impl DepthMaps {
    pub fn new(job: &RenderJob, resolution: usize) -> Self {
        Self {
            resolution,
            occluder_tris: job
                .geometry
                .triangles
                .iter()
                .map(|t| t.map(|v| v.as_dvec3()))
                .collect(),
        }
    }
}

/// Eq. S13 for transient `k` by adaptive subdivision; visibility from per-transient depth
/// maps where they decide when `depth_maps` is given, else by exact shadow rays.
pub(crate) fn render_transient(
    prep: &Prepared,
    depth_maps: Option<&DepthMaps>,
    k: usize,
    max_sa: f64,
    max_fp_bins: f64,
) -> TransientResult {
    let mut ctx = Subdivision::new(prep, k, max_sa, max_fp_bins);
    if let Some(&DepthMaps {
        resolution,
        ref occluder_tris,
    }) = depth_maps
    {
        let pair = ctx.pair;
        let mut ml = DepthMap::new(resolution);
        ml.build(pair.l, pair.nl, occluder_tris);
        let ms = (!pair.same_point).then(|| {
            let mut m = DepthMap::new(resolution);
            m.build(pair.s, pair.ns, occluder_tris);
            m
        });
        ctx.maps = Some((ml, ms));
    }
    for tri in &prep.hidden {
        ctx.triangle(tri);
    }
    ctx.finish()
}
