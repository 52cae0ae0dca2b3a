//! The hierarchical integrator's equal-error table (BENCHMARKS.md): per-point RMS and
//! worst error, rel. L2 (8-bin rebin) and CPU seconds for several cluster thresholds
//! against the deterministic reference of the `equal_error` example, on the bunny
//! (`nlos_testkit::bunny`) at `NLOS_GRID` × `NLOS_GRID` (default 16).
//!
//! ```sh
//! NLOS_GRID=16 NLOS_CLUSTER_LIST="2e-3:16,8e-3:64,3e-2:256" cargo run --release -p nlos-render --example hierarchical_equal_error
//! ```
//!
//! `NLOS_CLUSTER_LIST=sa:fp,...` sets the (cluster_solid_angle_sr, cluster_footprint_bins)
//! pairs (default 5e-4:8,1e-3:16,2e-3:16,4e-3:32,8e-3:32,1.6e-2:64), `NLOS_VIS=rays` exact
//! shadow rays instead of depth maps; `NLOS_APERTURE` and `NLOS_NO_VISIBILITY` as in
//! `nlos_testkit::bunny::study_job`.

use nlos_render::*;
use nlos_testkit::bunny;
use nlos_testkit::render::{per_point_errors, rel_l2_rebinned};
use nlos_testkit::study::{cpu_seconds, env_or};

fn main() {
    let grid = env_or("NLOS_GRID", 16usize);
    let list = std::env::var("NLOS_CLUSTER_LIST")
        .unwrap_or_else(|_| "5e-4:8,1e-3:16,2e-3:16,4e-3:32,8e-3:32,1.6e-2:64".into());
    let Some((job, reference)) = bunny::reference(grid) else {
        return;
    };
    for item in list.split(',') {
        let mut it = item.split(':').map(|v| v.trim().parse::<f64>());
        let (Some(Ok(csa)), Some(Ok(cfp))) = (it.next(), it.next()) else {
            continue;
        };
        let mut j = job.clone();
        j.settings.method = Method::Hierarchical {
            cluster_solid_angle_sr: csa,
            cluster_footprint_bins: cfp,
            max_solid_angle_sr: 1e-3,
            max_footprint_bins: 8.0,
        };
        let cpu0 = cpu_seconds();
        let vis = match std::env::var("NLOS_VIS").as_deref() {
            Ok("rays") => Visibility::ShadowRays,
            _ => RenderOptions::default().visibility,
        };
        let opts = RenderOptions {
            visibility: vis,
            ..RenderOptions::default()
        };
        let out = render_with(&j, &opts, &|_, _| {}).expect("hierarchical");
        let cpu = cpu_seconds() - cpu0;
        let (rms, worst) = per_point_errors(&out.transient, &reference.transient);
        eprintln!(
            "hierarchical {csa:e} sr, {cfp} bins: per-point RMS error {:.3} % (worst {:.3} %), total {:+.3} %, \
             rel. L2 (8-bin rebin) {:.4}; {:.2} s wall, {cpu:.2} s CPU (BVH + clusters {:.2} s), \
             {} shadow rays, {} elements, {} probe decisions from the coarse grid",
            100.0 * rms,
            100.0 * worst,
            100.0 * (out.transient.total() / reference.transient.total() - 1.0),
            rel_l2_rebinned(&out.transient, &reference.transient),
            out.stats.seconds,
            out.stats.bvh_seconds,
            out.stats.shadow_rays,
            out.stats.paths,
            out.stats.depth_map_decisions
        );
    }
}
