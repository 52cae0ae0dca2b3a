//! Rendering a slice of the transients at a time: the engine behind sharding
//! (`nlos render --shard K/N` + `nlos merge`), checkpoints (`--resume`) and a bounded
//! working set.
//!
//! Every transient k of Eq. S13 is integrated on its own from its own random stream
//! (`rng::stream(seed, PATH_SAMPLING, k)`), the sensor of Eq. S18 treats each transient on
//! its own (jitter convolution along time, Poisson stream keyed by k) and the direct
//! return is per transient too. So the rows of transients `a..b` computed here are the
//! same bits as rows `a..b` of [`crate::render()`]'s output, whatever the slicing and the
//! thread count; `tests/render_partial.rs` checks it against [`crate::render()`].

use crate::error::RenderError;
use crate::kit::{thread_pool, validate, Prepared};
use crate::render::{render_point, MethodState, RenderOptions, RenderStats};
use crate::world::{Method, RenderJob};
use nlos_core::Capture;
use rayon::prelude::*;
use std::ops::Range;
use std::sync::atomic::{AtomicU64, Ordering};

/// One capture a render produces (the files `nlos render` writes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputKind {
    /// The sensor's expectation τ * j + b (the main capture).
    Expected,
    /// Poisson counts of `Expected`.
    Counts,
    /// The direct return through the sensor expectation.
    Direct,
    /// Poisson counts of the direct return.
    DirectCounts,
    /// Monte Carlo with inter-reflection: the three-bounce part of τ.
    ThreeBounce,
    /// Monte Carlo: the standard error of every bin of τ.
    StdError,
}

impl OutputKind {
    /// The file-name tag (`OUT.{tag}.h5`; empty for the main capture).
    pub fn tag(self) -> &'static str {
        match self {
            OutputKind::Expected => "",
            OutputKind::Counts => "counts",
            OutputKind::Direct => "direct",
            OutputKind::DirectCounts => "direct_counts",
            OutputKind::ThreeBounce => "three_bounce",
            OutputKind::StdError => "stderr",
        }
    }

    pub fn from_tag(tag: &str) -> Option<Self> {
        [
            OutputKind::Expected,
            OutputKind::Counts,
            OutputKind::Direct,
            OutputKind::DirectCounts,
            OutputKind::ThreeBounce,
            OutputKind::StdError,
        ]
        .into_iter()
        .find(|k| k.tag() == tag)
    }
}

/// The counters of one transient; [`sum_stats`] adds them up in transient order exactly
/// as [`crate::render()`] does.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PointStats {
    pub shadow_rays: u64,
    pub continuation_rays: u64,
    pub depth_map_decisions: u64,
    pub paths: u64,
    pub energy_binned: f64,
    pub energy_before_window: f64,
    pub energy_after_window: f64,
}

/// The finished rows of transients `start..start + len`: one block of samples per entry
/// of [`Renderer::outputs`], in that order, each `len * bins` long (that output's bins).
#[derive(Debug, Clone, PartialEq)]
pub struct Rows {
    pub start: usize,
    pub len: usize,
    pub data: Vec<Vec<f32>>,
    pub stats: Vec<PointStats>,
}

/// A prepared render (validated job, BVH, Γ, direct return) whose transients are computed
/// a slice at a time with [`Renderer::render_rows`].
pub struct Renderer<'a> {
    pool: rayon::ThreadPool,
    prep: Prepared<'a>,
    state: MethodState,
    outputs: Vec<(OutputKind, Capture)>,
    /// Direct return and its counts, whole (cheap: one delta per transient).
    direct: Option<(Capture, Option<Capture>)>,
    bvh_seconds: f64,
}

impl<'a> Renderer<'a> {
    pub fn new(job: &'a RenderJob, options: &RenderOptions) -> Result<Self, RenderError> {
        validate(job)?;
        let pool = thread_pool(job)?;
        // The zeros are never touched (calloc'd pages cost no memory); the skeletons keep
        // only the geometry and time axis.
        let mut empty = job.setup.empty_capture()?;
        let t = std::time::Instant::now();
        let (prep, state) = pool.install(|| -> Result<_, RenderError> {
            let prep = Prepared::new(job, &empty)?;
            let state = MethodState::new(&prep, options);
            Ok((prep, state))
        })?;
        let bvh_seconds = t.elapsed().as_secs_f64();
        let direct = if job.settings.direct {
            let mut d = crate::integrators::direct::render_direct(job, &empty)?;
            pool.install(|| job.sensor.apply_expected(&mut d));
            let counts = job.sensor.poisson.then(|| {
                let mut s = job.sensor.clone();
                s.seed = nlos_core::rng::mix64(s.seed ^ 0xD1EC_7000);
                pool.install(|| s.sample_counts(&d))
            });
            Some((d, counts))
        } else {
            None
        };
        empty.data = Vec::new();
        let skeleton = |c: &Capture| Capture {
            data: Vec::new(),
            ..c.clone()
        };
        let (mc, three) = match job.settings.method {
            Method::MonteCarlo { max_bounces, .. } => {
                (true, job.settings.terms.interreflection && max_bounces >= 2)
            }
            Method::Deterministic { .. } | Method::Hierarchical { .. } => (false, false),
        };
        let mut outputs = vec![(OutputKind::Expected, empty.clone())];
        if job.sensor.poisson {
            outputs.push((OutputKind::Counts, empty.clone()));
        }
        if let Some((d, c)) = &direct {
            outputs.push((OutputKind::Direct, skeleton(d)));
            if c.is_some() {
                outputs.push((OutputKind::DirectCounts, skeleton(d)));
            }
        }
        if three {
            outputs.push((OutputKind::ThreeBounce, empty.clone()));
        }
        if mc {
            outputs.push((OutputKind::StdError, empty.clone()));
        }
        Ok(Self {
            pool,
            prep,
            state,
            outputs,
            direct,
            bvh_seconds,
        })
    }

    /// Transients in the whole capture.
    pub fn n_transients(&self) -> usize {
        self.prep.pairs_len()
    }

    /// The captures this render produces, as skeletons (geometry, time axis; `data` empty).
    pub fn outputs(&self) -> &[(OutputKind, Capture)] {
        &self.outputs
    }

    /// Seconds spent building the BVH.
    pub fn bvh_seconds(&self) -> f64 {
        self.bvh_seconds
    }

    /// Hidden triangles integrated and triangles in the BVH.
    pub fn triangle_counts(&self) -> (usize, usize) {
        (self.prep.hidden.len(), self.prep.occ.triangle_count())
    }

    /// The finished rows of the transients in `range` (which must lie inside
    /// `0..n_transients()`). `progress(done, total)` counts transients of this call.
    pub fn render_rows(
        &self,
        range: Range<usize>,
        progress: &(dyn Fn(u64, u64) + Sync),
    ) -> Result<Rows, RenderError> {
        let n = self.n_transients();
        if range.start > range.end || range.end > n {
            return Err(RenderError::Settings(format!(
                "transient range {}..{} is outside the capture's 0..{n}",
                range.start, range.end
            )));
        }
        let job = self.prep.job;
        let done = AtomicU64::new(0);
        let total = range.len() as u64;
        let results: Vec<_> = self.pool.install(|| {
            range
                .clone()
                .into_par_iter()
                .map(|k| {
                    let r = render_point(&self.prep, &self.state, k);
                    progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
                    r
                })
                .collect()
        });
        let bins = job.setup.time.bins;
        let to_f32 = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        let mut tau = Vec::with_capacity(range.len() * bins);
        let mut stats = Vec::with_capacity(range.len());
        for r in &results {
            tau.extend(to_f32(&r.acc.bins));
            stats.push(PointStats {
                shadow_rays: r.shadow_rays,
                continuation_rays: r.continuation_rays,
                depth_map_decisions: r.depth_map_decisions,
                paths: r.paths,
                energy_binned: r.acc.bins.iter().sum::<f64>(),
                energy_before_window: r.acc.before,
                energy_after_window: r.acc.after,
            });
        }
        let mut expected = tau;
        self.pool.install(|| {
            job.sensor
                .apply_expected_rows(&mut expected, &job.setup.time)
        });
        let mut data = Vec::with_capacity(self.outputs.len());
        for (kind, skel) in &self.outputs {
            let rows = |c: &Capture| {
                let b = c.time.bins;
                c.data[range.start * b..range.end * b].to_vec()
            };
            let direct = self.direct.as_ref();
            let block = match kind {
                OutputKind::Expected => expected.clone(),
                OutputKind::Counts => {
                    let mut c = expected.clone();
                    self.pool
                        .install(|| job.sensor.sample_counts_rows(&mut c, bins, range.start));
                    c
                }
                OutputKind::Direct => direct.map(|(d, _)| rows(d)).unwrap_or_default(),
                OutputKind::DirectCounts => direct
                    .and_then(|(_, c)| c.as_ref())
                    .map(rows)
                    .unwrap_or_default(),
                OutputKind::ThreeBounce => results
                    .iter()
                    .flat_map(|r| to_f32(r.three_bounce.as_deref().unwrap_or(&[])))
                    .collect(),
                OutputKind::StdError => results
                    .iter()
                    .flat_map(|r| to_f32(r.std_error.as_deref().unwrap_or(&[])))
                    .collect(),
            };
            if block.len() != range.len() * skel.time.bins {
                return Err(RenderError::Settings(format!(
                    "internal: output {kind:?} has {} samples for {} transients of {} bins",
                    block.len(),
                    range.len(),
                    skel.time.bins
                )));
            }
            data.push(block);
        }
        Ok(Rows {
            start: range.start,
            len: range.len(),
            data,
            stats,
        })
    }
}

/// The render's counters from per-transient stats listed in transient order (the same
/// additions in the same order as [`crate::render()`], so the same bits).
pub fn sum_stats(points: &[PointStats]) -> RenderStats {
    let mut s = RenderStats::default();
    for p in points {
        s.shadow_rays += p.shadow_rays;
        s.continuation_rays += p.continuation_rays;
        s.paths += p.paths;
        s.depth_map_decisions += p.depth_map_decisions;
        s.energy_binned += p.energy_binned;
        s.energy_before_window += p.energy_before_window;
        s.energy_after_window += p.energy_after_window;
    }
    s.energy_out_of_window = s.energy_before_window + s.energy_after_window;
    s
}
