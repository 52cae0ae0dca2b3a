//! The dispatcher. The entry point [`render`] validates a [`RenderJob`], prepares what
//! every integrator shares (the kit's `Prepared`: hidden triangles, Γ(s) of Eq. S14, the
//! BVH) and what only the job's method uses ([`MethodState`]), runs that method's
//! integrator of Eq. S13 over every transient on a local thread pool, and applies the
//! sensor of Eq. S18. Also here: the options and the output types.

use crate::error::RenderError;
use crate::integrators::deterministic::{self, DepthMaps};
use crate::integrators::hierarchical::{self, ClusterTree, ProbeCache, Thresholds};
use crate::integrators::{direct, montecarlo};
use crate::kit::{thread_pool, validate, Prepared, TransientResult};
use crate::world::{Method, RenderJob, Sampling};
use nlos_core::Capture;
use rayon::prelude::*;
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
    /// points where its corners agree (`hierarchical::ProbeCache`; `resolution` unused).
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
        let mut d = direct::render_direct(job, &empty)?;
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
        Self::of(prep, prep.job.settings.method, options)
    }

    /// The state of `method` on `prep` (which the job's own method need not be: the
    /// pilot renders the same prepared job by two methods).
    pub fn of(prep: &Prepared, method: Method, options: &RenderOptions) -> Self {
        let job = prep.job;
        let fast = matches!(options.visibility, Visibility::DepthMap { .. });
        match method {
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
        } => deterministic::render_transient(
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
        } => hierarchical::render_transient(prep, tree, probe_cache.as_ref(), k, thresholds),
        &MethodState::MonteCarlo {
            samples_per_point,
            max_bounces,
            sampling,
        } => montecarlo::render_transient(prep, k, samples_per_point, max_bounces, sampling),
    }
}
