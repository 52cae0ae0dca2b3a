//! What every integrator reads, computed once per render: the hidden triangles in Morton
//! order, the BVH of all occluders, the (l, s) pairs with Γ(s) of Eq. S14, and the
//! single-bounce integrand of Eq. S13/S15 with the term toggles.

use crate::bvh::Occluders;
use crate::error::RenderError;
use crate::world::{Gamma, Material, RenderJob, Role, Terms};
use glam::{DVec3, Vec3};
use nlos_core::{Capture, TimeAxis};
use std::f64::consts::PI;

/// A hidden triangle ready for integration.
#[derive(Debug, Clone, Copy)]
pub(crate) struct HiddenTri {
    pub v: [DVec3; 3],
    /// Unit geometric normal (arbitrary orientation; flipped toward l per pair).
    pub n: DVec3,
    pub area: f64,
    pub material: Material,
}

impl HiddenTri {
    #[inline]
    pub fn centroid(&self) -> DVec3 {
        (self.v[0] + self.v[1] + self.v[2]) / 3.0
    }
}

/// One (l, s) pair of a transient.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Pair {
    pub l: DVec3,
    pub nl: DVec3,
    pub s: DVec3,
    pub ns: DVec3,
    /// Γ(s) of Eq. S14.
    pub gamma: f64,
    /// |l−o| + |d−s| when the time axis includes the device legs, else 0.
    pub offset_m: f64,
    /// l = s (one shadow ray serves both legs).
    pub same_point: bool,
}

/// Everything the integrators share, computed once per render.
pub(crate) struct Prepared<'a> {
    pub hidden: Vec<HiddenTri>,
    /// For every BVH input triangle, its index in `hidden` (`u32::MAX` for the wall).
    pub hidden_of_input: Vec<u32>,
    pub occ: Occluders,
    pub terms: Terms,
    pub time: TimeAxis,
    pub seed: u64,
    pairs: Vec<(usize, usize)>,
    gamma: Vec<f64>,
    pub(crate) job: &'a RenderJob,
}

impl<'a> Prepared<'a> {
    pub fn new(job: &'a RenderJob, empty: &Capture) -> Result<Self, RenderError> {
        let terms = job.settings.terms;
        let g = &job.geometry;
        let mut hidden = Vec::new();
        let mut hidden_of_input = Vec::with_capacity(g.triangles.len() + 2);
        let mut bvh_tris: Vec<[Vec3; 3]> = Vec::with_capacity(g.triangles.len() + 2);
        for (i, t) in g.triangles.iter().enumerate() {
            bvh_tris.push(*t);
            if g.role[i] != Role::Hidden {
                hidden_of_input.push(u32::MAX);
                continue;
            }
            let v = [t[0].as_dvec3(), t[1].as_dvec3(), t[2].as_dvec3()];
            let c = (v[1] - v[0]).cross(v[2] - v[0]);
            let len = c.length();
            if len.is_nan() || len <= 0.0 {
                // Degenerate: zero area, still an (empty) occluder.
                hidden_of_input.push(u32::MAX);
                continue;
            }
            let mut material = g.materials[g.material[i] as usize];
            if !terms.brdf_view_dependence {
                material = material.diffuse_only();
            }
            hidden_of_input.push(hidden.len() as u32);
            hidden.push(HiddenTri {
                v,
                n: c / len,
                area: 0.5 * len,
                material,
            });
        }
        // The relay wall always occludes (it sits 1e-5 m behind its plane, in the BVH part
        // that only segments reaching behind the plane traverse).
        for t in job.wall.triangles() {
            bvh_tris.push(t);
            hidden_of_input.push(u32::MAX);
        }
        sort_spatially(&mut hidden, &mut hidden_of_input);
        let occ = Occluders::build_with_plane(&bvh_tris, job.wall.centre, job.wall.normal);
        let pairs = (0..empty.n_transients()).map(|k| empty.pair(k)).collect();
        let gamma = gamma_per_sensor(job)?;
        Ok(Self {
            hidden,
            hidden_of_input,
            occ,
            terms,
            time: job.setup.time,
            seed: job.settings.seed,
            pairs,
            gamma,
            job,
        })
    }

    /// Transients of the capture.
    pub fn pairs_len(&self) -> usize {
        self.pairs.len()
    }

    pub fn pair(&self, k: usize) -> Pair {
        let (li, si) = self.pairs[k];
        let st = &self.job.setup;
        let (l, nl) = (st.lasers.points[li], st.lasers.normals[li]);
        let (s, ns) = (st.sensors.points[si], st.sensors.normals[si]);
        let offset_m = if st.time.timing.includes_device_legs() && self.terms.device_leg_delays {
            (l - st.laser_origin).length() + (st.sensor_origin - s).length()
        } else {
            0.0
        };
        Pair {
            l,
            nl,
            s,
            ns,
            gamma: self.gamma[si],
            offset_m,
            same_point: l == s && nl == ns,
        }
    }

    /// Eq. S13/S15 single-bounce integrand at p without Γ and v:
    /// f(p; ω_l→p, ω_p→s) · g / v, with
    /// g = (ω_p→l·n_p)(ω_l→p·n_l)(ω_s→p·n_s)(ω_p→s·n_p) / (|l−p|²|p−s|²).
    /// `n` must already face l. Zero when s is on the other side of the surface or p is
    /// behind the wall at l or at s; a switched-off term contributes 1 (the side tests stay).
    #[inline]
    pub fn integrand(&self, pair: &Pair, p: DVec3, n: DVec3, material: &Material) -> f64 {
        let t = &self.terms;
        let dl = pair.l - p;
        let rl2 = dl.length_squared();
        let wl = dl / rl2.sqrt(); // ω_p→l
        let ds = pair.s - p;
        let rs2 = ds.length_squared();
        let ws = ds / rs2.sqrt(); // ω_p→s
        let cos_pl = n.dot(wl); // ω_p→l·n_p
        let cos_ps = n.dot(ws); // ω_p→s·n_p
        let cos_l = -wl.dot(pair.nl); // ω_l→p·n_l
        let cos_s = -ws.dot(pair.ns); // ω_s→p·n_s
        if cos_pl <= 0.0 || cos_ps <= 0.0 || cos_l <= 0.0 || cos_s <= 0.0 {
            return 0.0;
        }
        let pick = |on: bool, v: f64| if on { v } else { 1.0 };
        if let Material::CornerCube {
            albedo,
            beam_radius_m,
        } = *material
        {
            // The beam of a corner-cube sheet (world.rs): ρ·E_p/(π R²) on the disk of
            // radius R about l, E_p = cos_p,l cos_l / |l−p|². f·g of Eq. S13 with
            // f = ρ|s−p|²/(π R² cos_p,s cos_s): the sensor-side cosines and falloff
            // cancel, so their switches do not apply.
            if (pair.s - pair.l).length_squared() > beam_radius_m * beam_radius_m {
                return 0.0;
            }
            return albedo / (PI * beam_radius_m * beam_radius_m)
                * pick(t.object_cos_laser, cos_pl)
                * pick(t.wall_cos_laser, cos_l)
                * pick(t.falloff_laser, 1.0 / rl2);
        }
        let f = material.eval(n, wl, ws);
        // g = cos_p,l cos_l cos_s cos_p,s / (|l−p|² |p−s|²)
        f * pick(t.object_cos_laser, cos_pl)
            * pick(t.wall_cos_laser, cos_l)
            * pick(t.wall_cos_sensor, cos_s)
            * pick(t.object_cos_sensor, cos_ps)
            * pick(t.falloff_laser, 1.0 / rl2)
            * pick(t.falloff_sensor, 1.0 / rs2)
    }

    /// Optical path |p−l| + |s−p| (+ device legs), metres.
    #[inline]
    pub fn path(&self, pair: &Pair, p: DVec3) -> f64 {
        (p - pair.l).length() + (pair.s - p).length() + pair.offset_m
    }
}

/// Reorders the hidden triangles along a Morton (Z-order) curve of their centroids, so
/// that consecutive triangles are near each other: coherent shadow rays and memory
/// access in both integrators. Deterministic (ties keep input order).
fn sort_spatially(hidden: &mut Vec<HiddenTri>, hidden_of_input: &mut [u32]) {
    if hidden.len() < 2 {
        return;
    }
    let c: Vec<DVec3> = hidden.iter().map(HiddenTri::centroid).collect();
    let keys = morton_keys(&c);
    let mut order: Vec<usize> = (0..hidden.len()).collect();
    order.sort_by_key(|&i| (keys[i], i));
    let mut new_index = vec![0u32; hidden.len()];
    for (new, &old) in order.iter().enumerate() {
        new_index[old] = new as u32;
    }
    *hidden = order.iter().map(|&i| hidden[i]).collect();
    for h in hidden_of_input.iter_mut() {
        if *h != u32::MAX {
            *h = new_index[*h as usize];
        }
    }
}

/// 63-bit Morton (Z-order) keys of points, quantised to 21 bits per axis over their
/// bounding box (the order of [`sort_spatially`] and of the cluster hierarchy).
pub(crate) fn morton_keys(c: &[DVec3]) -> Vec<u64> {
    let (lo, hi) = c.iter().fold(
        (DVec3::splat(f64::MAX), DVec3::splat(f64::MIN)),
        |(a, b), &p| (a.min(p), b.max(p)),
    );
    let ext = (hi - lo).max(DVec3::splat(1e-12));
    let spread = |mut x: u64| {
        // 21 bits → every third bit.
        x &= 0x1f_ffff;
        x = (x | x << 32) & 0x1f00000000ffff;
        x = (x | x << 16) & 0x1f0000ff0000ff;
        x = (x | x << 8) & 0x100f00f00f00f00f;
        x = (x | x << 4) & 0x10c30c30c30c30c3;
        (x | x << 2) & 0x1249249249249249
    };
    let key = |p: DVec3| {
        let q = ((p - lo) / ext * 2_097_151.0).clamp(DVec3::ZERO, DVec3::splat(2_097_151.0));
        spread(q.x as u64) | spread(q.y as u64) << 1 | spread(q.z as u64) << 2
    };
    c.iter().map(|&p| key(p)).collect()
}

/// Γ(s) of Eq. S14 for every sensor point.
/// Γ(s) = N_o (ρ/π)² (ω_s→d·n_s) A_d A_s / |s−d|²; with `gamma_variation` off, the value
/// at the wall centre (FromGeometry) or at the sensor point nearest the wall centre (Map).
fn gamma_per_sensor(job: &RenderJob) -> Result<Vec<f64>, RenderError> {
    let sensors = &job.setup.sensors;
    let d = job.setup.sensor_origin;
    let rho = job.wall.albedo;
    let vary = job.settings.terms.gamma_variation;
    match &job.gamma {
        Gamma::FromGeometry {
            photons_per_pulse,
            detector_area_m2,
            spot_area_m2,
        } => {
            let eval = |s: DVec3, ns: DVec3| {
                let sd = d - s;
                let r2 = sd.length_squared();
                let cos = (sd / r2.sqrt()).dot(ns).max(0.0);
                photons_per_pulse * (rho / PI).powi(2) * cos * detector_area_m2 * spot_area_m2 / r2
            };
            if vary {
                Ok(sensors
                    .points
                    .iter()
                    .zip(&sensors.normals)
                    .map(|(&s, &n)| eval(s, n))
                    .collect())
            } else {
                Ok(vec![eval(job.wall.centre, job.wall.normal); sensors.len()])
            }
        }
        Gamma::Map(m) => {
            if vary {
                Ok(m.clone())
            } else {
                let c = job.wall.centre;
                let i = (0..sensors.len())
                    .min_by(|&a, &b| {
                        (sensors.points[a] - c)
                            .length_squared()
                            .total_cmp(&(sensors.points[b] - c).length_squared())
                    })
                    .ok_or_else(|| RenderError::Gamma("no sensor points".into()))?;
                Ok(vec![m[i]; sensors.len()])
            }
        }
    }
}
