//! The entry point [`render`]: validates a [`RenderJob`], prepares the hidden triangles,
//! Γ(s) (Eq. S14) and the BVH, runs the chosen integrator of Eq. S13 over every
//! transient on a local thread pool, and applies the sensor of Eq. S18.
//!
//! Shared here: the single-bounce integrand (Eq. S13/S15, with the term toggles), the
//! per-transient histogram accumulator with exact-overlap binning, and the output types.

use crate::bvh::Occluders;
use crate::cluster::{ClusterTree, ProbeCache, Thresholds};
use crate::deterministic::DepthMaps;
use crate::error::RenderError;
use crate::world::{Gamma, Material, Method, RenderJob, Role, Sampling, Terms};
use glam::{DVec3, Vec3};
use nlos_core::{Capture, TimeAxis};
use rayon::prelude::*;
use std::f64::consts::PI;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// Counters and energy bookkeeping of one render.
///
/// Energies are in the transient's units (expected photons) and cover the Eq. S13 part
/// only (not the direct return): `energy_binned + energy_out_of_window` is everything the
/// integrator produced, `energy_binned` equals the sum of `transient`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RenderStats {
    /// Shadow (occlusion) rays traced. With the `hierarchical` probe cache this count (not
    /// the data) can vary by a few rays between runs: a coarse value first needed by two
    /// threads at once may be traced by both.
    pub shadow_rays: u64,
    /// Closest-hit rays traced (Monte Carlo continuation of inter-reflected paths).
    pub continuation_rays: u64,
    /// Visibility decisions made by depth maps (or the `hierarchical` probe cache's coarse
    /// grid) instead of shadow rays.
    pub depth_map_decisions: u64,
    /// Integrand evaluations: triangle pieces (deterministic) or sampled paths (Monte Carlo).
    pub paths: u64,
    /// Wall-clock seconds of the whole call.
    pub seconds: f64,
    /// Seconds spent building the BVH.
    pub bvh_seconds: f64,
    pub energy_binned: f64,
    /// `energy_before_window + energy_after_window`.
    pub energy_out_of_window: f64,
    pub energy_before_window: f64,
    pub energy_after_window: f64,
    /// Hidden triangles integrated and the triangles in the BVH.
    pub hidden_triangles: usize,
    pub bvh_triangles: usize,
}

/// What [`render`] returns.
#[derive(Debug, Clone)]
pub struct RenderOutput {
    /// Noise-free τ of Eq. S13 (Γ applied), before the sensor.
    pub transient: Capture,
    /// The sensor's expectation τ * j + b (Eq. S18 without Pois).
    pub expected: Capture,
    /// Poisson counts drawn from `expected`, when `sensor.poisson`.
    pub counts: Option<Capture>,
    /// The direct o → l → d return (when `settings.direct`), through the same sensor
    /// expectation (jitter and bias), as a capture of its own.
    pub direct: Option<Capture>,
    /// Poisson counts of the direct return (when `settings.direct` and `sensor.poisson`),
    /// drawn from streams independent of `counts`.
    pub direct_counts: Option<Capture>,
    /// With inter-reflection on: the single-hidden-bounce (three-bounce) part of `transient`.
    pub three_bounce: Option<Capture>,
    /// Monte Carlo: the standard error of every bin of `transient`.
    pub std_error: Option<Capture>,
    /// Monte Carlo: the standard error of each transient's time-integrated total
    /// (the per-point z-test statistic; bins of one transient are correlated).
    pub total_std_error: Option<Vec<f64>>,
    pub stats: RenderStats,
}

/// Renders a job (Eq. S13 integrated by the job's method, then the Eq. S18 sensor).
///
/// `progress(done, total)` is called from worker threads in scan-point (transient) units.
/// The same seed gives the same bits at any thread count: every transient is computed
/// sequentially from its own random stream and reductions run in transient order.
pub fn render(
    job: &RenderJob,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<RenderOutput, RenderError> {
    render_with(job, &RenderOptions::default(), progress)
}

/// How the deterministic integrators evaluate v(p; l, s).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Visibility {
    /// One exact BVH shadow ray per piece and leg (the reference); for `hierarchical`,
    /// every cluster probe traced from its own scan point.
    ShadowRays,
    /// The fast path. `deterministic`: a per-scan-point depth map decides most pieces;
    /// pieces near depth discontinuities, at grazing angles or off the map fall back to
    /// exact shadow rays (see [`crate::bvh::DepthMap`]). `hierarchical` (confocal grids
    /// finer than half of 5 cm): cluster probes decided from a coarse grid of the scan
    /// points where its corners agree (`cluster::ProbeCache`; `resolution` unused).
    DepthMap { resolution: usize },
}

/// Implementation choices that do not change the physics (beyond the accuracy of the
/// fast visibility path and the noise of the Monte Carlo estimate).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderOptions {
    pub visibility: Visibility,
    /// `Stratified` here overrides the job's `settings.sampling` (the scene's setting,
    /// which is used otherwise).
    pub sampling: Sampling,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            visibility: Visibility::DepthMap { resolution: 512 },
            sampling: Sampling::Independent,
        }
    }
}

/// [`render`] with explicit [`RenderOptions`].
pub fn render_with(
    job: &RenderJob,
    options: &RenderOptions,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<RenderOutput, RenderError> {
    let start = Instant::now();
    validate(job)?;
    let pool = thread_pool(job)?;
    pool.install(|| render_in_pool(job, options, progress, start))
}

/// The local pool of `job.settings.threads` workers (0 = all cores).
pub(crate) fn thread_pool(job: &RenderJob) -> Result<rayon::ThreadPool, RenderError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(job.settings.threads)
        .build()
        .map_err(|source| RenderError::ThreadPool {
            threads: job.settings.threads,
            source,
        })
}

fn render_in_pool(
    job: &RenderJob,
    options: &RenderOptions,
    progress: &(dyn Fn(u64, u64) + Sync),
    start: Instant,
) -> Result<RenderOutput, RenderError> {
    let empty = job.setup.empty_capture()?;
    let t_bvh = Instant::now();
    let prep = Prepared::new(job, &empty)?;
    let state = MethodState::new(&prep, options);
    let bvh_seconds = t_bvh.elapsed().as_secs_f64();

    let n = empty.n_transients();
    let done = AtomicU64::new(0);
    let total = n as u64;
    progress(0, total);
    let results: Vec<TransientResult> = (0..n)
        .into_par_iter()
        .map(|k| {
            let r = render_point(&prep, &state, k);
            let d = done.fetch_add(1, Ordering::Relaxed) + 1;
            progress(d, total);
            r
        })
        .collect();

    let mc = matches!(job.settings.method, Method::MonteCarlo { .. });
    let bins = job.setup.time.bins;
    let mut transient = empty.clone();
    let mut three = results
        .first()
        .and_then(|r| r.three_bounce.as_ref())
        .map(|_| empty.clone());
    let mut se = mc.then(|| empty.clone());
    let mut total_se = mc.then(|| vec![0.0; n]);
    let mut stats = RenderStats {
        bvh_seconds,
        hidden_triangles: prep.hidden.len(),
        bvh_triangles: prep.occ.triangle_count(),
        ..Default::default()
    };
    for (k, r) in results.iter().enumerate() {
        let row = &mut transient.data[k * bins..(k + 1) * bins];
        row.iter_mut()
            .zip(&r.acc.bins)
            .for_each(|(o, &v)| *o = v as f32);
        if let (Some(c), Some(t)) = (three.as_mut(), r.three_bounce.as_ref()) {
            c.transient_mut(k)
                .iter_mut()
                .zip(t)
                .for_each(|(o, &v)| *o = v as f32);
        }
        if let (Some(c), Some(e)) = (se.as_mut(), r.std_error.as_ref()) {
            c.transient_mut(k)
                .iter_mut()
                .zip(e)
                .for_each(|(o, &v)| *o = v as f32);
        }
        if let Some(t) = total_se.as_mut() {
            t[k] = r.total_std_error;
        }
        stats.shadow_rays += r.shadow_rays;
        stats.continuation_rays += r.continuation_rays;
        stats.paths += r.paths;
        stats.depth_map_decisions += r.depth_map_decisions;
        stats.energy_binned += r.acc.bins.iter().sum::<f64>();
        stats.energy_before_window += r.acc.before;
        stats.energy_after_window += r.acc.after;
    }
    stats.energy_out_of_window = stats.energy_before_window + stats.energy_after_window;

    let mut expected = transient.clone();
    job.sensor.apply_expected(&mut expected);
    let counts = job
        .sensor
        .poisson
        .then(|| job.sensor.sample_counts(&expected));
    let direct = if job.settings.direct {
        let mut d = crate::direct::render_direct(job, &empty)?;
        job.sensor.apply_expected(&mut d);
        Some(d)
    } else {
        None
    };
    // The direct return's noise is independent of the hidden-scene counts' noise.
    let direct_counts = direct.as_ref().filter(|_| job.sensor.poisson).map(|d| {
        let mut s = job.sensor.clone();
        s.seed = nlos_core::rng::mix64(s.seed ^ 0xD1EC_7000);
        s.sample_counts(d)
    });
    stats.seconds = start.elapsed().as_secs_f64();
    Ok(RenderOutput {
        transient,
        expected,
        counts,
        direct,
        direct_counts,
        three_bounce: three,
        std_error: se,
        total_std_error: total_se,
        stats,
    })
}

/// What only one method uses, built once per render next to [`Prepared`] (which holds
/// what every integrator shares), with the method's parameters.
pub(crate) enum MethodState {
    Deterministic {
        max_solid_angle_sr: f64,
        max_footprint_bins: f64,
        /// The fast visibility path's occluders (with [`Visibility::DepthMap`] and the
        /// visibility term on).
        depth_maps: Option<DepthMaps>,
    },
    Hierarchical {
        thresholds: Thresholds,
        /// The cluster hierarchy over `Prepared::hidden`.
        tree: ClusterTree,
        /// Probe visibility shared across the scan grid (with the fast visibility path,
        /// [`Visibility::DepthMap`], on a confocal grid).
        probe_cache: Option<ProbeCache>,
    },
    MonteCarlo {
        samples_per_point: u64,
        max_bounces: u32,
        /// The job's sampling, or `Stratified` when the options ask for it.
        sampling: Sampling,
    },
}

impl MethodState {
    /// The state of `prep.job`'s method under `options`.
    pub fn new(prep: &Prepared, options: &RenderOptions) -> Self {
        let job = prep.job;
        let fast = matches!(options.visibility, Visibility::DepthMap { .. });
        match job.settings.method {
            Method::Deterministic {
                max_solid_angle_sr,
                max_footprint_bins,
            } => MethodState::Deterministic {
                max_solid_angle_sr,
                max_footprint_bins,
                depth_maps: match options.visibility {
                    Visibility::DepthMap { resolution } if prep.terms.visibility => {
                        Some(DepthMaps::new(job, resolution))
                    }
                    _ => None,
                },
            },
            Method::Hierarchical {
                cluster_solid_angle_sr,
                cluster_footprint_bins,
                max_solid_angle_sr,
                max_footprint_bins,
            } => MethodState::Hierarchical {
                thresholds: Thresholds {
                    cluster_solid_angle_sr,
                    cluster_footprint_bins,
                    max_solid_angle_sr,
                    max_footprint_bins,
                },
                tree: ClusterTree::build(&prep.hidden),
                probe_cache: if fast && prep.terms.visibility {
                    ProbeCache::new(&job.setup, prep.hidden.len())
                } else {
                    None
                },
            },
            Method::MonteCarlo {
                samples_per_point,
                max_bounces,
            } => MethodState::MonteCarlo {
                samples_per_point,
                max_bounces,
                sampling: match options.sampling {
                    Sampling::Stratified => Sampling::Stratified,
                    Sampling::Independent => job.settings.sampling,
                },
            },
        }
    }
}

/// Eq. S13 for transient `k` by the job's method (also the entry of [`crate::partial`]).
pub(crate) fn render_point(prep: &Prepared, state: &MethodState, k: usize) -> TransientResult {
    match state {
        &MethodState::Deterministic {
            max_solid_angle_sr,
            max_footprint_bins,
            ref depth_maps,
        } => crate::deterministic::render_transient(
            prep,
            depth_maps.as_ref(),
            k,
            max_solid_angle_sr,
            max_footprint_bins,
        ),
        MethodState::Hierarchical {
            thresholds,
            tree,
            probe_cache,
        } => crate::cluster::render_transient(prep, tree, probe_cache.as_ref(), k, thresholds),
        &MethodState::MonteCarlo {
            samples_per_point,
            max_bounces,
            sampling,
        } => crate::montecarlo::render_transient(prep, k, samples_per_point, max_bounces, sampling),
    }
}

pub(crate) fn validate(job: &RenderJob) -> Result<(), RenderError> {
    let g = &job.geometry;
    if g.material.len() != g.triangles.len() || g.role.len() != g.triangles.len() {
        return Err(RenderError::Geometry(format!(
            "{} triangles but {} material ids and {} roles",
            g.triangles.len(),
            g.material.len(),
            g.role.len()
        )));
    }
    for (i, (t, &m)) in g.triangles.iter().zip(&g.material).enumerate() {
        if !t.iter().all(|v| v.is_finite()) {
            return Err(RenderError::Geometry(format!(
                "triangle {i} has a non-finite vertex"
            )));
        }
        if m as usize >= g.materials.len() {
            return Err(RenderError::Geometry(format!(
                "triangle {i} uses material {m} of {}",
                g.materials.len()
            )));
        }
    }
    job.sensor.validate()?;
    let w = &job.wall;
    if !(w.albedo.is_finite() && w.albedo >= 0.0) || (w.normal.length() - 1.0).abs() > 1e-6 {
        return Err(RenderError::Geometry(format!(
            "wall needs albedo >= 0 and a unit normal, got {w:?}"
        )));
    }
    match job.settings.method {
        Method::Deterministic {
            max_solid_angle_sr,
            max_footprint_bins,
        } => {
            if !(max_solid_angle_sr > 0.0 && max_footprint_bins > 0.0) {
                return Err(RenderError::Settings(format!(
                    "deterministic max_solid_angle_sr ({max_solid_angle_sr}) and max_footprint_bins \
                     ({max_footprint_bins}) must be positive"
                )));
            }
            if job.settings.terms.interreflection {
                return Err(RenderError::Settings(
                    "terms.interreflection needs the monte_carlo method (the deterministic method is single-bounce)"
                        .into(),
                ));
            }
        }
        Method::Hierarchical {
            cluster_solid_angle_sr,
            cluster_footprint_bins,
            max_solid_angle_sr,
            max_footprint_bins,
        } => {
            let all = [
                cluster_solid_angle_sr,
                cluster_footprint_bins,
                max_solid_angle_sr,
                max_footprint_bins,
            ];
            if !all.iter().all(|v| v.is_finite() && *v > 0.0) {
                return Err(RenderError::Settings(format!(
                    "hierarchical cluster_solid_angle_sr ({cluster_solid_angle_sr}), \
                     cluster_footprint_bins ({cluster_footprint_bins}), max_solid_angle_sr \
                     ({max_solid_angle_sr}) and max_footprint_bins ({max_footprint_bins}) must be \
                     finite and positive"
                )));
            }
            if job.settings.terms.interreflection {
                return Err(RenderError::Settings(
                    "terms.interreflection needs the monte_carlo method (the hierarchical method is single-bounce)"
                        .into(),
                ));
            }
        }
        Method::MonteCarlo {
            samples_per_point,
            max_bounces,
        } => {
            if samples_per_point == 0 || max_bounces == 0 {
                return Err(RenderError::Settings(format!(
                    "monte_carlo needs samples_per_point >= 1 and max_bounces >= 1, got {samples_per_point} and {max_bounces}"
                )));
            }
        }
    }
    match &job.gamma {
        Gamma::Map(m) => {
            if m.len() != job.setup.sensors.len() {
                return Err(RenderError::Gamma(format!(
                    "the map has {} values for {} sensor points",
                    m.len(),
                    job.setup.sensors.len()
                )));
            }
            if job.settings.direct {
                return Err(RenderError::Gamma(
                    "the direct return needs Gamma::FromGeometry (N_o and A_d are not known from a map)".into(),
                ));
            }
        }
        Gamma::FromGeometry {
            photons_per_pulse,
            detector_area_m2,
            spot_area_m2,
        } => {
            if ![*photons_per_pulse, *detector_area_m2, *spot_area_m2]
                .iter()
                .all(|v| v.is_finite() && *v >= 0.0)
            {
                return Err(RenderError::Gamma(format!(
                    "FromGeometry values must be finite and >= 0: {:?}",
                    job.gamma
                )));
            }
        }
    }
    Ok(())
}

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
        let f = material.eval(n, wl, ws);
        let pick = |on: bool, v: f64| if on { v } else { 1.0 };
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

/// What one transient's integration produced.
pub(crate) struct TransientResult {
    pub acc: Accumulator,
    pub three_bounce: Option<Vec<f64>>,
    pub std_error: Option<Vec<f64>>,
    pub total_std_error: f64,
    pub shadow_rays: u64,
    pub continuation_rays: u64,
    pub paths: u64,
    pub depth_map_decisions: u64,
}

/// A histogram over the time axis plus the energy that fell before and after it.
#[derive(Debug, Clone)]
pub(crate) struct Accumulator {
    pub bins: Vec<f64>,
    pub before: f64,
    pub after: f64,
}

impl Accumulator {
    pub fn new(bins: usize) -> Self {
        Self {
            bins: vec![0.0; bins],
            before: 0.0,
            after: 0.0,
        }
    }

    /// Adds `w` to bin `i` (any integer; outside the window it is booked before/after).
    #[inline]
    fn add(&mut self, i: i64, w: f64) {
        if i < 0 {
            self.before += w;
        } else if i as usize >= self.bins.len() {
            self.after += w;
        } else {
            self.bins[i as usize] += w;
        }
    }

    /// A Dirac at bin coordinate `u`: all of `w` in the bin containing it (its exact
    /// integral over each bin).
    #[inline]
    pub fn deposit_delta(&mut self, u: f64, w: f64) {
        self.add(u.floor() as i64, w);
    }

    /// A unit-area tent of half-width one bin centred at bin coordinate `u` (the Monte
    /// Carlo splat): linear interpolation between the two nearest bin centres, so the
    /// mean arrival is preserved and a flat surface gives no comb.
    #[inline]
    pub fn deposit_tent(&mut self, u: f64, w: f64, out: &mut impl FnMut(i64, f64)) {
        let x = u - 0.5;
        let i0 = x.floor();
        let fr = x - i0;
        let i0 = i0 as i64;
        self.add(i0, w * (1.0 - fr));
        self.add(i0 + 1, w * fr);
        out(i0, w * (1.0 - fr));
        out(i0 + 1, w * fr);
    }

    /// Spreads `w` over bin coordinates with the triangular density of a linear function
    /// on a triangle whose vertex values are `u` (exact overlap per bin). For path length
    /// linear over a planar piece with vertex values a ≤ b ≤ c, the measure of the set
    /// {path ≤ t} has the CDF F(t) = (t−a)²/((c−a)(b−a)) on [a, b] and
    /// 1 − (c−t)²/((c−a)(c−b)) on [b, c].
    pub fn deposit_triangular(&mut self, mut u: [f64; 3], w: f64) {
        u.sort_by(f64::total_cmp);
        let [a, b, c] = u;
        let n = self.bins.len() as f64;
        if c - a < 1e-9 {
            self.deposit_delta(0.5 * (a + c), w);
            return;
        }
        let cdf = |t: f64| -> f64 {
            if t <= a {
                0.0
            } else if t >= c {
                1.0
            } else if t <= b {
                (t - a) * (t - a) / ((c - a) * (b - a))
            } else {
                1.0 - (c - t) * (c - t) / ((c - a) * (c - b))
            }
        };
        let f0 = cdf(0.0);
        let fn_ = cdf(n);
        self.before += w * f0;
        self.after += w * (1.0 - fn_);
        if c <= 0.0 || a >= n {
            return;
        }
        let i_lo = a.max(0.0).floor() as usize;
        let i_hi = (c.min(n).ceil() as usize).min(self.bins.len());
        let mut prev = cdf(i_lo as f64);
        for i in i_lo..i_hi {
            let next = cdf((i + 1) as f64);
            self.bins[i] += w * (next - prev);
            prev = next;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangular_deposit_conserves_and_matches_cdf() {
        let mut a = Accumulator::new(10);
        a.deposit_triangular([-1.3, 2.2, 12.5], 2.0);
        let s: f64 = a.bins.iter().sum();
        assert!((s + a.before + a.after - 2.0).abs() < 1e-12);
        assert!(a.before > 0.0 && a.after > 0.0);
        // Symmetric case: mass either side of the mode is half.
        let mut b = Accumulator::new(10);
        b.deposit_triangular([2.0, 5.0, 8.0], 1.0);
        let left: f64 = b.bins[..5].iter().sum();
        assert!((left - 0.5).abs() < 1e-12);
    }

    #[test]
    fn tent_preserves_mean() {
        let mut a = Accumulator::new(10);
        a.deposit_tent(3.8, 1.0, &mut |_, _| {});
        let mean: f64 = a
            .bins
            .iter()
            .enumerate()
            .map(|(i, v)| (i as f64 + 0.5) * v)
            .sum();
        assert!((mean - 3.8).abs() < 1e-12);
    }
}
