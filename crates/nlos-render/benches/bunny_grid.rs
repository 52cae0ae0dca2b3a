//! Whole captures of the bunny scene (`nlos_testkit::bunny`: scenes/bunny.json geometry,
//! 69k triangles, 2048 bins of 4 ps) on an `NLOS_GRID` × `NLOS_GRID` confocal grid
//! (default 16; BENCHMARKS.md's rows are 64) with each method; throughput in transients
//! (scan points) per second. Each method's counters — shadow rays, depth-map decisions,
//! paths or pieces, the Monte Carlo standard error — are printed once, so that
//! rays/s = transients/s × rays per transient. Fixed seed. Run with
//!
//! ```sh
//! NLOS_GRID=64 cargo bench -p nlos-render --bench bunny_grid -- deterministic
//! ```
//!
//! (the filter picks `deterministic`, `hierarchical` or `monte_carlo`). Knobs, with their
//! defaults: `NLOS_APERTURE` (0.8 m), `NLOS_SA` (1e-3 sr) and `NLOS_FOOTPRINT` (8 bins)
//! of the subdivision, `NLOS_CSA` (2e-3 sr) and `NLOS_CFP` (16 bins) of the clusters,
//! `NLOS_SPP` (4096), `NLOS_VIS=rays` (exact shadow rays instead of depth maps),
//! `NLOS_MAP_RES` (512), `NLOS_SAMPLING=stratified`. Every sample is one render (flat
//! sampling, 10 samples after one warm-up render).

use criterion::{criterion_group, criterion_main, Criterion, SamplingMode, Throughput};
use nlos_render::*;
use nlos_testkit::bunny;
use nlos_testkit::study::env_or;
use std::cell::Cell;
use std::time::Duration;

fn whole_captures(c: &mut Criterion) {
    let Some(tris) = bunny::triangles() else {
        return;
    };
    let grid = env_or("NLOS_GRID", 16usize);
    let aperture = env_or("NLOS_APERTURE", 0.8f64);
    let (sa, fp) = (env_or("NLOS_SA", 1e-3f64), env_or("NLOS_FOOTPRINT", 8.0f64));
    let methods = [
        (
            "deterministic",
            Method::Deterministic {
                max_solid_angle_sr: sa,
                max_footprint_bins: fp,
            },
        ),
        (
            "hierarchical",
            Method::Hierarchical {
                cluster_solid_angle_sr: env_or("NLOS_CSA", 2e-3f64),
                cluster_footprint_bins: env_or("NLOS_CFP", 16.0f64),
                max_solid_angle_sr: sa,
                max_footprint_bins: fp,
            },
        ),
        (
            "monte_carlo",
            Method::MonteCarlo {
                samples_per_point: env_or("NLOS_SPP", 4096u64),
                max_bounces: 1,
            },
        ),
    ];
    let opts = RenderOptions {
        visibility: match std::env::var("NLOS_VIS").as_deref() {
            Ok("rays") => Visibility::ShadowRays,
            _ => Visibility::DepthMap {
                resolution: env_or("NLOS_MAP_RES", 512usize),
            },
        },
        sampling: match std::env::var("NLOS_SAMPLING").as_deref() {
            Ok("stratified") => Sampling::Stratified,
            _ => Sampling::Independent,
        },
    };
    let mut g = c.benchmark_group(format!("bunny_grid_{grid}x{grid}"));
    g.sample_size(10)
        .sampling_mode(SamplingMode::Flat)
        .warm_up_time(Duration::from_millis(1))
        .throughput(Throughput::Elements((grid * grid) as u64));
    for (name, method) in methods {
        let job = bunny::job(&tris, method, grid, aperture);
        let printed = Cell::new(false);
        g.bench_function(name, |b| {
            b.iter(|| {
                let out = render_with(&job, &opts, &|_, _| {}).expect("render");
                if !printed.replace(true) {
                    report(name, &opts, &out);
                }
                out.stats.paths
            })
        });
    }
    g.finish();
}

/// The render's own counters, per capture and per transient.
fn report(name: &str, opts: &RenderOptions, out: &RenderOutput) {
    let st = &out.stats;
    let n = out.transient.n_transients() as f64;
    eprintln!(
        "{name} ({:?}, {:?}): {} shadow rays ({:.0} per transient), {} depth-map decisions, \
         {} paths/pieces, BVH {:.2} s, total {:.6e}",
        opts.visibility,
        opts.sampling,
        st.shadow_rays,
        st.shadow_rays as f64 / n,
        st.depth_map_decisions,
        st.paths,
        st.bvh_seconds,
        out.transient.total()
    );
    if let Some(se) = &out.total_std_error {
        let tot = out.transient.steady_state();
        let rel: f64 = se.iter().zip(&tot).map(|(s, t)| s / t).sum::<f64>() / se.len() as f64;
        eprintln!(
            "  Monte Carlo mean relative standard error of the per-point totals: {:.3} %",
            100.0 * rel
        );
    }
}

criterion_group!(bunny_grid, whole_captures);
criterion_main!(bunny_grid);
