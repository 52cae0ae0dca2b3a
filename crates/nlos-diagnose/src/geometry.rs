//! Geometry effects: what the simulation got wrong about the scene rather than the
//! sensor. The renderer (Eq. S13) is too slow to call inside a fit, so the nominal scene
//! is decomposed **once** into components the fit recombines:
//!
//! * **cells**: every hidden triangle is bisected (longest edge first) until no edge is
//!   longer than [`BasisOptions::cell_size_m`]; pieces smaller than a quarter of that
//!   (a fine mesh, e.g. the facets read off a reconstruction) are grouped by the cube of
//!   side `cell_size_m` their centroid falls in, so a cell is about a cell size whatever
//!   the mesh. Each cell is rendered alone through the nominal sensor (τ∗j of Eq. S18,
//!   no bias). Eq. S13 is a sum over hidden surface elements, so the cells add up to the
//!   nominal signal wherever the hidden surfaces do not shadow each other (checked
//!   against the full render in the tests).
//! * **Phong lobes**: the nominal scene with every hidden material replaced by a pure
//!   Phong lobe (kd = 0, ks = the albedo) at a few exponents. f = kd/π + ks·(n+2)/(2π)·cosⁿ
//!   is linear in (kd, ks), so a hidden surface of lobe fraction w renders exactly as
//!   (1 − w)·diffuse + w·lobe(n); between the rendered exponents the lobe is interpolated
//!   linearly in ln n.
//! * **higher bounces** (optional): the Monte Carlo renderer with inter-reflection on
//!   reports the single-hidden-bounce (three-bounce) part separately; the rest, paths
//!   with two or more hidden-surface bounces, is a component of its own, rendered once
//!   with a fixed seed and put through the nominal sensor.
//!
//! On the cells:
//!
//! * [`WallPose`]: the true relay wall is tilted about the scan centre c (by α_u about
//!   the wall's u axis, α_v about its v axis) and offset by δ along its normal. The
//!   galvo rays from the laser and sensor origins through the nominal scan points land
//!   on the true wall at l′, s′; for each cell h every transient's contribution moves by
//!   the path change |l′−h| + |h−s′| − |l−h| − |h−s| plus the device-leg error
//!   |o−l′| − |o−l| + |d−s′| − |d−s| (the system subtracts or adds the legs of the wall
//!   it believes), and is scaled by the ratio of Eq. S13's geometric factors
//!   (ω·n)(ω·n_h)/r² on both legs, and of Γ(s) (Eq. S14) when it comes from the geometry.
//!   That is a re-render at the resolution of the cells, with each cell's own BRDF held.
//! * [`Occluder`]: missing visibility, an occluder the simulation did not model, as the
//!   removal of the hidden surface inside a disk (centre and radius on the wall's u, v
//!   axes, cell centroids projected on the wall) with a soft edge a quarter of a cell
//!   wide so the likelihood is smooth in the disk's position and size.
//!
//! [`WallPose`]: crate::Effect::WallPose
//! [`Occluder`]: crate::Effect::Occluder

use crate::effects::shift;
use crate::DiagnoseError;
use nlos_core::{DVec3, TimeAxis, M_PER_PS};
use nlos_render::{Gamma, Geometry, Material, RenderJob, Role};

/// One hidden-surface cell and its rendered contribution.
#[derive(Debug, Clone)]
pub struct Cell {
    pub centroid: DVec3,
    /// Unit normal (hidden surfaces are two-sided; the sign is irrelevant).
    pub normal: DVec3,
    pub area_m2: f64,
    /// Coordinates of the centroid projected on the wall (m along u, v from the scan centre).
    pub wall_uv: [f64; 2],
    /// Expected counts of this cell alone, `n · bins` (transient-major).
    pub mu: Vec<f64>,
    /// Per transient, the bins `[lo, hi)` outside which `mu` is zero.
    pub support: Vec<[usize; 2]>,
}

/// The bins `[lo, hi)` of each row of `mu` outside which it is zero (`[0, 0)`: all zero).
fn supports(mu: &[f64], bins: usize) -> Vec<[usize; 2]> {
    mu.chunks_exact(bins)
        .map(|r| match r.iter().position(|&v| v != 0.0) {
            Some(lo) => [
                lo,
                bins - r.iter().rev().position(|&v| v != 0.0).unwrap_or(0),
            ],
            None => [0, 0],
        })
        .collect()
}

/// out[t] += a · x(t − δ) − x(t), with x(t − δ) by the Catmull–Rom interpolation of
/// [`shift`] (edge values held), over the bins where either term can be non-zero
/// (x is zero outside `[lo, hi)`).
fn add_moved(x: &[f64], [lo, hi]: [usize; 2], delta: f64, a: f64, out: &mut [f64]) {
    let n = x.len();
    if lo == 0 || hi == n {
        let moved = shift(x, delta);
        for ((o, &m), &v) in out.iter_mut().zip(&moved).zip(x) {
            *o += a * m - v;
        }
        return;
    }
    let delta = delta.clamp(-2.0 * n as f64, 2.0 * n as f64);
    let t0 = ((lo as f64 + delta).floor() as i64 - 2).clamp(0, n as i64) as usize;
    let t1 = ((hi as f64 + delta).ceil() as i64 + 2).clamp(0, n as i64) as usize;
    for (t, o) in out.iter_mut().enumerate().take(t1).skip(t0) {
        *o += a * crate::effects::shift_at(x, delta, t);
    }
    for (o, &v) in out[lo..hi].iter_mut().zip(&x[lo..hi]) {
        *o -= v;
    }
}

/// What [`GeometryBasis::render`] renders.
#[derive(Debug, Clone)]
pub struct BasisOptions {
    /// Longest cell edge (m).
    pub cell_size_m: f64,
    /// Phong exponents at which the lobe component is rendered (ascending; empty: none).
    pub lobe_exponents: Vec<f64>,
    /// Monte Carlo samples per scan point for the higher-bounce component (`None`: not
    /// rendered); up to three hidden-surface bounces.
    pub interreflection_samples: Option<u64>,
}

impl Default for BasisOptions {
    fn default() -> Self {
        Self {
            cell_size_m: 0.1,
            lobe_exponents: vec![4.0, 8.0, 16.0, 32.0, 64.0],
            interreflection_samples: None,
        }
    }
}

/// The components of the nominal scene the geometry effects recombine (see the module
/// docs). Rendered once; on the time axis of the nominal render.
#[derive(Debug, Clone)]
pub struct GeometryBasis {
    pub n: usize,
    pub bins: usize,
    pub bin_ps: f64,
    pub laser_origin: DVec3,
    pub sensor_origin: DVec3,
    /// Laser and sensor point of every transient.
    pub laser: Vec<DVec3>,
    pub sensor: Vec<DVec3>,
    /// Scan centre (mean of the sensor points) and the wall frame.
    pub centre: DVec3,
    pub normal: DVec3,
    pub u_axis: DVec3,
    pub v_axis: DVec3,
    /// Γ(s) comes from the geometry (Eq. S14) and varies with s.
    pub gamma_from_geometry: bool,
    pub cell_size_m: f64,
    pub cells: Vec<Cell>,
    /// The nominal hidden-surface signal without bias, `n · bins`.
    pub diffuse: Vec<f64>,
    /// (Phong exponent, lobe-only expectation) in ascending exponent.
    pub lobes: Vec<(f64, Vec<f64>)>,
    /// Expected counts of the paths with two or more hidden-surface bounces.
    pub higher: Option<Vec<f64>>,
}

fn render_rows(job: &RenderJob) -> Result<Vec<f64>, DiagnoseError> {
    let out = nlos_render::render(job, &|_, _| {}).map_err(|e| DiagnoseError::InvalidInput {
        what: "geometry basis render",
        detail: e.to_string(),
    })?;
    Ok(out.expected.data.iter().map(|&v| v as f64).collect())
}

/// Bisects the longest edge until every edge is at most `max_edge` (how the basis cuts
/// triangles into cells; at most ~100 000 pieces).
pub fn split(t: [DVec3; 3], max_edge: f64, out: &mut Vec<[DVec3; 3]>) {
    let e = [
        (t[1] - t[0]).length(),
        (t[2] - t[1]).length(),
        (t[0] - t[2]).length(),
    ];
    let (i, &longest) = e
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .unwrap_or((0, &0.0));
    if longest <= max_edge || out.len() > 100_000 {
        out.push(t);
        return;
    }
    let (a, b, c) = (t[i], t[(i + 1) % 3], t[(i + 2) % 3]);
    let m = 0.5 * (a + b);
    split([a, m, c], max_edge, out);
    split([m, b, c], max_edge, out);
}

/// The cells of the basis: every hidden triangle (input index, vertices) bisected to
/// edges of at most `cell` m; each piece of a coarse triangle is a cell of its own, the
/// pieces with every edge below `cell` / 4 are grouped by the cube of side `cell` that
/// their centroid falls in, the cubes centred on the first such piece's centroid (cells
/// in the order of their first piece). Zero-area pieces are dropped.
fn cell_groups(hidden: &[(usize, [glam::Vec3; 3])], cell: f64) -> Vec<Vec<(usize, [DVec3; 3])>> {
    let mut groups: Vec<Vec<(usize, [DVec3; 3])>> = Vec::new();
    let mut by_cube: std::collections::HashMap<[i64; 3], usize> = Default::default();
    let mut origin: Option<DVec3> = None;
    for &(i, t) in hidden {
        let d = |v: glam::Vec3| v.as_dvec3();
        let mut own = Vec::new();
        split([d(t[0]), d(t[1]), d(t[2])], cell, &mut own);
        for q in own {
            if (q[1] - q[0]).cross(q[2] - q[0]).length() <= 0.0 {
                continue;
            }
            let longest = (q[1] - q[0])
                .length()
                .max((q[2] - q[1]).length())
                .max((q[0] - q[2]).length());
            if longest >= 0.25 * cell {
                groups.push(vec![(i, q)]);
                continue;
            }
            // Cubes centred on the first small piece's centroid: a surface through it
            // (e.g. a plane parallel to the wall) lies mid-cube, not on a cube face where
            // rounding would split it.
            let c = (q[0] + q[1] + q[2]) / 3.0;
            let o = *origin.get_or_insert(c);
            let r = ((c - o) / cell).round();
            let key = [r.x as i64, r.y as i64, r.z as i64];
            match by_cube.get(&key) {
                Some(&g) => groups[g].push((i, q)),
                None => {
                    by_cube.insert(key, groups.len());
                    groups.push(vec![(i, q)]);
                }
            }
        }
    }
    groups
}

impl GeometryBasis {
    /// Renders the components of `job` (its own sensor without bias and Poisson draws).
    /// Costs one render per cell and per lobe exponent (plus the diffuse one and the
    /// Monte Carlo one); `progress(done, total)` counts them.
    pub fn render(
        job: &RenderJob,
        opts: &BasisOptions,
        progress: &(dyn Fn(u64, u64) + Sync),
    ) -> Result<Self, DiagnoseError> {
        let bad = |detail: String| DiagnoseError::InvalidInput {
            what: "geometry basis",
            detail,
        };
        if !(opts.cell_size_m.is_finite() && opts.cell_size_m > 0.0) {
            return Err(bad(format!(
                "cell size {} m (expected > 0)",
                opts.cell_size_m
            )));
        }
        let mut quiet = job.clone();
        quiet.sensor.bias = 0.0;
        quiet.sensor.poisson = false;
        quiet.settings.direct = false;
        let cap = quiet
            .setup
            .empty_capture()
            .map_err(|e| bad(e.to_string()))?;
        let n = cap.n_transients();
        let (laser, sensor): (Vec<DVec3>, Vec<DVec3>) = (0..n)
            .map(|k| cap.pair_points(k))
            .map(|(l, s)| (l.0, s.0))
            .unzip();
        let centre = sensor.iter().copied().sum::<DVec3>() / n as f64;
        let (normal, u_axis) = (job.wall.normal, job.wall.u_axis);
        let time: TimeAxis = job.setup.time;
        let g = &job.geometry;
        let mut wall_only = Geometry {
            materials: g.materials.clone(),
            ..Default::default()
        };
        let mut hidden = Vec::new();
        for (i, t) in g.triangles.iter().enumerate() {
            if g.role[i] == Role::Wall {
                wall_only.triangles.push(*t);
                wall_only.material.push(g.material[i]);
                wall_only.role.push(Role::Wall);
            } else {
                hidden.push((i, *t));
            }
        }
        if hidden.is_empty() {
            return Err(bad("the scene has no hidden surfaces".into()));
        }
        let v_axis = normal.cross(u_axis);
        let mut cells = Vec::new();
        let groups = cell_groups(&hidden, opts.cell_size_m);
        let total = (groups.len()
            + 1
            + opts.lobe_exponents.len()
            + opts.interreflection_samples.is_some() as usize) as u64;
        let mut done = 0u64;
        let mut tick = || {
            done += 1;
            progress(done, total);
        };
        for group in groups {
            let mut cj = quiet.clone();
            let mut geo = wall_only.clone();
            let (mut area, mut weighted, mut sum_n) = (0.0, DVec3::ZERO, DVec3::ZERO);
            let mut reference: Option<DVec3> = None;
            for (i, q) in group {
                let cr = (q[1] - q[0]).cross(q[2] - q[0]);
                let a = 0.5 * cr.length();
                // Two-sided surfaces: orient every normal of a cell like its first one.
                let n = cr.normalize();
                let n = match reference {
                    Some(r) if r.dot(n) < 0.0 => -n,
                    Some(_) => n,
                    None => {
                        reference = Some(n);
                        n
                    }
                };
                area += a;
                weighted += a * (q[0] + q[1] + q[2]) / 3.0;
                sum_n += a * n;
                geo.triangles.push(q.map(|v| v.as_vec3()));
                geo.material.push(g.material[i]);
                geo.role.push(Role::Hidden);
            }
            cj.geometry = geo;
            let centroid = weighted / area;
            let rel = centroid - centre;
            let mu = render_rows(&cj)?;
            tick();
            cells.push(Cell {
                support: supports(&mu, time.bins),
                centroid,
                normal: sum_n.normalize_or(reference.unwrap_or(normal)),
                area_m2: area,
                wall_uv: [rel.dot(u_axis), rel.dot(v_axis)],
                mu,
            });
        }
        let diffuse = render_rows(&quiet)?;
        tick();
        let mut lobes = Vec::new();
        let mut exps = opts.lobe_exponents.clone();
        exps.sort_by(f64::total_cmp);
        for &e in &exps {
            if !(e.is_finite() && e >= 0.0) {
                return Err(bad(format!("Phong exponent {e} (expected >= 0)")));
            }
            let mut lj = quiet.clone();
            for m in lj.geometry.materials.iter_mut() {
                let a = m.diffuse_albedo();
                *m = Material::Phong {
                    kd: 0.0,
                    ks: a,
                    exponent: e,
                };
            }
            lobes.push((e, render_rows(&lj)?));
            tick();
        }
        let higher = match opts.interreflection_samples {
            Some(spp) => {
                let mut mj = quiet.clone();
                mj.settings.method = nlos_render::Method::MonteCarlo {
                    samples_per_point: spp.max(1),
                    max_bounces: 3,
                };
                mj.settings.terms.interreflection = true;
                let out = nlos_render::render(&mj, &|_, _| {})
                    .map_err(|e| bad(format!("the inter-reflection render failed: {e}")))?;
                let three = out
                    .three_bounce
                    .ok_or_else(|| bad("the renderer reported no three-bounce part".into()))?;
                let mut rows: Vec<f32> = out
                    .transient
                    .data
                    .iter()
                    .zip(&three.data)
                    .map(|(a, b)| a - b)
                    .collect();
                quiet.sensor.apply_expected_rows(&mut rows, &time);
                tick();
                Some(rows.iter().map(|&v| v as f64).collect())
            }
            None => None,
        };
        let gamma_from_geometry =
            matches!(job.gamma, Gamma::FromGeometry { .. }) && job.settings.terms.gamma_variation;
        Ok(Self {
            n,
            bins: time.bins,
            bin_ps: time.bin_width_m / M_PER_PS,
            laser_origin: job.setup.laser_origin,
            sensor_origin: job.setup.sensor_origin,
            laser,
            sensor,
            centre,
            normal,
            u_axis,
            v_axis,
            gamma_from_geometry,
            cell_size_m: opts.cell_size_m,
            cells,
            diffuse,
            lobes,
            higher,
        })
    }

    /// The true wall of a pose error: normal n′ and a point on it.
    pub fn posed_wall(&self, [tilt_u_mrad, tilt_v_mrad, offset_mm]: [f64; 3]) -> (DVec3, DVec3) {
        let n1 = rotate(self.normal, self.u_axis, tilt_u_mrad * 1e-3);
        let n2 = rotate(n1, self.v_axis, tilt_v_mrad * 1e-3).normalize();
        (n2, self.centre + self.normal * (offset_mm * 1e-3))
    }

    /// Where the ray from `o` through `p` meets the plane through `q` of normal `n`
    /// (the nominal point when the ray is parallel to the plane).
    pub fn land(o: DVec3, p: DVec3, q: DVec3, n: DVec3) -> DVec3 {
        let w = p - o;
        let den = n.dot(w);
        if den.abs() < 1e-12 {
            return p;
        }
        o + w * (n.dot(q - o) / den)
    }

    /// Transient `k` of the nominal hidden signal with a wall pose error and an occluder
    /// applied to the cells (`None`: not applied), added to `row` as the change from
    /// the nominal cells.
    pub(crate) fn add_cell_changes(
        &self,
        k: usize,
        pose: Option<[f64; 3]>,
        occluder: Option<[f64; 3]>,
        row: &mut [f64],
    ) {
        let bins = self.bins;
        let bin_m = self.bin_ps * M_PER_PS;
        let (l, s) = (self.laser[k], self.sensor[k]);
        let posed = pose.map(|p| {
            let (n2, q) = self.posed_wall(p);
            let l2 = Self::land(self.laser_origin, l, q, n2);
            let s2 = Self::land(self.sensor_origin, s, q, n2);
            let legs = (self.laser_origin - l2).length() - (self.laser_origin - l).length()
                + (self.sensor_origin - s2).length()
                - (self.sensor_origin - s).length();
            let gamma = if self.gamma_from_geometry {
                gamma_factor(s2, n2, self.sensor_origin)
                    / gamma_factor(s, self.normal, self.sensor_origin)
            } else {
                1.0
            };
            (n2, l2, s2, legs, gamma)
        });
        let soft = 0.25 * self.cell_size_m;
        for c in &self.cells {
            let cell = &c.mu[k * bins..(k + 1) * bins];
            let sup = c.support[k];
            if sup[0] >= sup[1] {
                continue;
            }
            let keep = match occluder {
                Some([cu, cv, r]) => {
                    let d = ((c.wall_uv[0] - cu).powi(2) + (c.wall_uv[1] - cv).powi(2)).sqrt();
                    1.0 / (1.0 + (-(d - r) / soft).exp())
                }
                None => 1.0,
            };
            match posed {
                Some((n2, l2, s2, legs, gamma)) => {
                    let h = c.centroid;
                    let dpath =
                        (l2 - h).length() + (h - s2).length() - (l - h).length() - (h - s).length()
                            + legs;
                    let amp =
                        gamma * leg_factor(l2, n2, h, c.normal) * leg_factor(s2, n2, h, c.normal)
                            / (leg_factor(l, self.normal, h, c.normal)
                                * leg_factor(s, self.normal, h, c.normal))
                            .max(1e-300);
                    add_moved(cell, sup, dpath / bin_m, keep * amp, row);
                }
                None => {
                    for (o, &v) in row[sup[0]..sup[1]].iter_mut().zip(&cell[sup[0]..sup[1]]) {
                        *o += (keep - 1.0) * v;
                    }
                }
            }
        }
    }

    /// The Phong lobe of exponent `e` at transient `k`, interpolated linearly in ln e
    /// between the rendered exponents (held beyond them).
    pub(crate) fn lobe_row(&self, k: usize, e: f64) -> Vec<f64> {
        let bins = self.bins;
        let row = |i: usize| &self.lobes[i].1[k * bins..(k + 1) * bins];
        let last = self.lobes.len() - 1;
        let i = self
            .lobes
            .iter()
            .position(|(x, _)| *x >= e)
            .unwrap_or(last + 1);
        if i == 0 {
            return row(0).to_vec();
        }
        if i > last {
            return row(last).to_vec();
        }
        let (e0, e1) = (self.lobes[i - 1].0.max(1e-9), self.lobes[i].0.max(1e-9));
        let t = ((e.max(1e-9).ln() - e0.ln()) / (e1.ln() - e0.ln()).max(1e-12)).clamp(0.0, 1.0);
        row(i - 1)
            .iter()
            .zip(row(i))
            .map(|(a, b)| (1.0 - t) * a + t * b)
            .collect()
    }

    /// Keeps bins `[t0, t1)` of every component.
    pub fn crop(&self, t0: usize, t1: usize) -> Self {
        let take = |v: &[f64]| -> Vec<f64> {
            v.chunks_exact(self.bins)
                .flat_map(|r| r[t0..t1].iter().copied())
                .collect()
        };
        let mut out = self.clone();
        out.bins = t1 - t0;
        out.cells.iter_mut().for_each(|c| {
            c.mu = take(&c.mu);
            c.support = supports(&c.mu, t1 - t0);
        });
        out.diffuse = take(&self.diffuse);
        out.lobes.iter_mut().for_each(|(_, v)| *v = take(v));
        out.higher = self.higher.as_deref().map(take);
        out
    }

    /// Rebins every component onto `to` (from the nominal render's axis `from`).
    pub fn rebinned(&self, from: &TimeAxis, to: &TimeAxis) -> Self {
        if from == to {
            return self.clone();
        }
        let re = |v: &[f64]| -> Vec<f64> {
            v.chunks_exact(from.bins)
                .flat_map(|r| {
                    let r32: Vec<f32> = r.iter().map(|&x| x as f32).collect();
                    nlos_core::compare::rebin(&r32, from, to)
                })
                .collect()
        };
        let mut out = self.clone();
        out.bins = to.bins;
        out.bin_ps = to.bin_width_m / M_PER_PS;
        out.cells.iter_mut().for_each(|c| {
            c.mu = re(&c.mu);
            c.support = supports(&c.mu, to.bins);
        });
        out.diffuse = re(&self.diffuse);
        out.lobes.iter_mut().for_each(|(_, v)| *v = re(v));
        out.higher = self.higher.as_deref().map(re);
        out
    }
}

/// Rodrigues: `v` rotated by `angle` (rad) about the unit `axis`.
fn rotate(v: DVec3, axis: DVec3, angle: f64) -> DVec3 {
    let (s, c) = angle.sin_cos();
    v * c + axis.cross(v) * s + axis * (axis.dot(v) * (1.0 - c))
}

/// One leg of Eq. S13 between wall point `p` (normal `n`) and hidden point `h` (normal
/// `nh`): (ω·n)(ω·n_h)/|p − h|².
fn leg_factor(p: DVec3, n: DVec3, h: DVec3, nh: DVec3) -> f64 {
    let d = h - p;
    let r2 = d.length_squared().max(1e-300);
    let w = d / r2.sqrt();
    w.dot(n).abs() * w.dot(nh).abs() / r2
}

/// The s-dependent part of Γ(s) (Eq. S14): (ω_s→d·n_s)/|s − d|².
fn gamma_factor(s: DVec3, n: DVec3, d: DVec3) -> f64 {
    let v = d - s;
    let r2 = v.length_squared().max(1e-300);
    (v.dot(n).abs() / r2.sqrt()) / r2
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn add_moved_on_the_support_equals_the_full_shift() {
        let mut x = vec![0.0; 64];
        for (t, v) in x.iter_mut().enumerate().take(40).skip(20) {
            *v = ((t as f64 - 30.0) / 4.0).cos() + 1.2;
        }
        let sup = supports(&x, 64)[0];
        assert_eq!(sup, [20, 40]);
        for delta in [-3.7, -0.2, 0.0, 0.45, 2.0, 5.3] {
            let mut fast = vec![0.5; 64];
            add_moved(&x, sup, delta, 0.8, &mut fast);
            let full = shift(&x, delta);
            for t in 0..64 {
                let slow = 0.5 + 0.8 * full[t] - x[t];
                assert!((fast[t] - slow).abs() < 1e-12, "δ {delta}, t {t}");
            }
        }
    }
}
