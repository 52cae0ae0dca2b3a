//! The block loop of a long render: transients rendered a block at a time with
//! [`Renderer::render_rows`] and handed to a [`RowSink`] (nlos-io's row files in
//! `nlos render`), so that a render can be checkpointed, resumed and sharded without
//! changing a bit (docs/scale.md). The block size keeps the working set within a memory
//! budget; the per-transient counters travel with the rows as
//! [`EXTRA_PER_TRANSIENT`] `u64`s and add up to the same [`RenderStats`] as
//! [`crate::render`].
//!
//! ```
//! use nlos_core::rows::{RowBlock, RowSink};
//! use nlos_render::driver::{BlockOptions, Driver, Finished};
//!
//! struct Keep(Vec<RowBlock>);
//! impl RowSink for Keep {
//!     type Error = std::convert::Infallible;
//!     fn append(&mut self, b: &RowBlock) -> Result<(), Self::Error> {
//!         self.0.push(b.clone());
//!         Ok(())
//!     }
//! }
//! let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes");
//! let mut job = nlos_render::scene::load_scene(&dir.join("patch.json")).unwrap();
//! job.setup.time.bins = 64;
//! let driver = Driver::new(&job, &Default::default()).unwrap();
//! let n = driver.n_transients();
//! let opts = BlockOptions { checkpoint_every: Some(n / 3 + 1), ..Default::default() };
//! let mut sink = Keep(Vec::new());
//! let done = driver.run(0..n, &[0..n], &opts, &mut sink, &|_, _| {}).unwrap();
//! assert_eq!(done, Finished::Complete { blocks: 3 });
//! assert_eq!(sink.0.iter().map(|b| b.len).sum::<usize>(), n);
//! ```

use crate::partial::{sum_stats, PointStats, Renderer};
use crate::{RenderError, RenderJob, RenderOptions, RenderStats};
use nlos_core::rows::{Fnv64, RowBlock, RowSink};
use std::ops::Range;

/// Per-transient counters as stored beside the rows ([`stats_to_extra`]).
pub const EXTRA_PER_TRANSIENT: usize = 7;

/// A transient's counters as row-file extras (the energies by their f64 bits).
pub fn stats_to_extra(p: &PointStats) -> [u64; EXTRA_PER_TRANSIENT] {
    [
        p.shadow_rays,
        p.continuation_rays,
        p.depth_map_decisions,
        p.paths,
        p.energy_binned.to_bits(),
        p.energy_before_window.to_bits(),
        p.energy_after_window.to_bits(),
    ]
}

/// The inverse of [`stats_to_extra`]; missing values count as 0.
pub fn extra_to_stats(e: &[u64]) -> PointStats {
    let at = |i: usize| e.get(i).copied().unwrap_or(0);
    PointStats {
        shadow_rays: at(0),
        continuation_rays: at(1),
        depth_map_decisions: at(2),
        paths: at(3),
        energy_binned: f64::from_bits(at(4)),
        energy_before_window: f64::from_bits(at(5)),
        energy_after_window: f64::from_bits(at(6)),
    }
}

/// The render's counters from every transient's extras `(transient, values)` in
/// transient order: the same bits as [`crate::render`]'s (see [`sum_stats`]).
pub fn sum_extras(points: &[(usize, Vec<u64>)]) -> RenderStats {
    let per: Vec<PointStats> = points.iter().map(|(_, e)| extra_to_stats(e)).collect();
    sum_stats(&per)
}

/// The `stats` of a render's JSON record from its extras ([`sum_extras`]).
pub fn stats_record(points: &[(usize, Vec<u64>)]) -> serde_json::Value {
    let s = sum_extras(points);
    serde_json::json!({
        "shadow_rays": s.shadow_rays,
        "paths": s.paths,
        "energy_binned": s.energy_binned,
        "energy_out_of_window": s.energy_out_of_window,
    })
}

/// Identifies a render for checkpoints and shards: everything in the compiled job (scene,
/// meshes, Γ, sensor, seeds, settings) except the thread count, which does not change the
/// bits, plus the nlos version.
pub fn fingerprint(job: &RenderJob) -> String {
    use std::fmt::Write;
    let mut j = job.clone();
    j.settings.threads = 0;
    let mut h = Fnv64::default();
    let _ = write!(h, "nlos {} {:?}", env!("CARGO_PKG_VERSION"), j);
    format!("{:016x}", h.0)
}

/// How [`Driver::run`] cuts the work into blocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BlockOptions {
    /// Transients per block (default: about 1/64 of the range, at least one per thread);
    /// always within `memory_limit`.
    pub checkpoint_every: Option<usize>,
    /// Budget in bytes for one block's working set: its finished rows, their serialised
    /// copy and the f64 accumulators.
    pub memory_limit: u64,
    /// Test hook: stop after this many blocks, as if the process had been killed.
    pub stop_after_blocks: Option<usize>,
}

impl Default for BlockOptions {
    fn default() -> Self {
        Self {
            checkpoint_every: None,
            memory_limit: 1 << 30,
            stop_after_blocks: None,
        }
    }
}

/// How a [`Driver::run`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Finished {
    /// Every transient of the range is in the sink.
    Complete { blocks: usize },
    /// Stopped by [`BlockOptions::stop_after_blocks`].
    Stopped { blocks: usize },
}

/// What can stop [`Driver::run`]: the render, the budget, or the sink's own error.
#[derive(Debug, thiserror::Error)]
pub enum DriveError<E: std::error::Error + 'static> {
    #[error(transparent)]
    Render(RenderError),
    /// Not even one transient fits the memory budget.
    #[error("memory budget of {memory_limit} bytes is below one transient's working set ({per_transient} bytes)")]
    Budget {
        memory_limit: u64,
        per_transient: u64,
    },
    #[error(transparent)]
    Sink(E),
}

/// A prepared render driven a block at a time.
pub struct Driver<'a> {
    job: &'a RenderJob,
    renderer: Renderer<'a>,
}

impl<'a> Driver<'a> {
    pub fn new(job: &'a RenderJob, options: &RenderOptions) -> Result<Self, RenderError> {
        Ok(Self {
            job,
            renderer: Renderer::new(job, options)?,
        })
    }

    pub fn renderer(&self) -> &Renderer<'a> {
        &self.renderer
    }

    /// Transients in the whole capture.
    pub fn n_transients(&self) -> usize {
        self.renderer.n_transients()
    }

    /// [`fingerprint`] of the job.
    pub fn fingerprint(&self) -> String {
        fingerprint(self.job)
    }

    /// Transients per block for a range of `len` transients.
    pub fn block_size<E: std::error::Error>(
        &self,
        len: usize,
        opts: &BlockOptions,
    ) -> Result<usize, DriveError<E>> {
        let f32_row: u64 = self
            .renderer
            .outputs()
            .iter()
            .map(|(_, c)| c.time.bins as u64 * 4)
            .sum();
        let per_transient = 2 * f32_row + 3 * 8 * self.job.setup.time.bins as u64;
        let fit = (opts.memory_limit / per_transient.max(1)) as usize;
        if fit == 0 {
            return Err(DriveError::Budget {
                memory_limit: opts.memory_limit,
                per_transient,
            });
        }
        let threads = if self.job.settings.threads == 0 {
            std::thread::available_parallelism().map_or(1, |t| t.get())
        } else {
            self.job.settings.threads
        };
        Ok(opts
            .checkpoint_every
            .unwrap_or_else(|| len.div_ceil(64).max(threads))
            .clamp(1, fit))
    }

    /// Renders the transients of `todo` (the parts of `range` not yet in the sink: all of
    /// it, or what a resumed checkpoint lacks) block by block into `sink`.
    /// `progress(done, total)` counts the transients of `range`, the ones already done
    /// included.
    pub fn run<S: RowSink>(
        &self,
        range: Range<usize>,
        todo: &[Range<usize>],
        opts: &BlockOptions,
        sink: &mut S,
        progress: &(dyn Fn(u64, u64) + Sync),
    ) -> Result<Finished, DriveError<S::Error>>
    where
        S::Error: std::error::Error + 'static,
    {
        let block = self.block_size(range.len(), opts)?;
        let total = range.len() as u64;
        let mut done = total - todo.iter().map(|r| r.len() as u64).sum::<u64>();
        progress(done, total);
        let mut blocks = 0;
        for r in todo {
            let mut a = r.start;
            while a < r.end {
                let b = (a + block).min(r.end);
                let base = done;
                let rows = self
                    .renderer
                    .render_rows(a..b, &|d, _| progress(base + d, total))
                    .map_err(DriveError::Render)?;
                sink.append(&RowBlock {
                    start: rows.start,
                    len: rows.len,
                    data: rows.data,
                    extra: rows.stats.iter().flat_map(stats_to_extra).collect(),
                })
                .map_err(DriveError::Sink)?;
                done += (b - a) as u64;
                blocks += 1;
                if opts.stop_after_blocks == Some(blocks) {
                    return Ok(Finished::Stopped { blocks });
                }
                a = b;
            }
        }
        Ok(Finished::Complete { blocks })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_survive_the_trip_through_the_extras() {
        let p = PointStats {
            shadow_rays: 3,
            continuation_rays: 5,
            depth_map_decisions: 7,
            paths: 11,
            energy_binned: 0.1,
            energy_before_window: -2.5e-300,
            energy_after_window: f64::MIN_POSITIVE,
        };
        assert_eq!(extra_to_stats(&stats_to_extra(&p)), p);
        let s = sum_extras(&[
            (0, stats_to_extra(&p).to_vec()),
            (1, stats_to_extra(&p).to_vec()),
        ]);
        assert_eq!(s, sum_stats(&[p, p]));
    }
}
