//! The depth-map visibility against exact shadow rays on the bunny
//! (`nlos_testkit::bunny`) at `NLOS_GRID` × `NLOS_GRID` (default 8) over `NLOS_APERTURE`
//! (default 0.8 m): worst per-point total difference, rel. L2 of the capture, rays and
//! CPU seconds (BENCHMARKS.md).
//!
//! ```sh
//! cargo run --release -p nlos-render --example depth_map_accuracy
//! ```

use nlos_render::*;
use nlos_testkit::bunny;
use nlos_testkit::study::{cpu_seconds, env_or};

fn main() {
    let grid = env_or("NLOS_GRID", 8usize);
    let Some(tris) = bunny::triangles() else {
        return;
    };
    let job = bunny::job(
        &tris,
        bunny::reference_method(),
        grid,
        env_or("NLOS_APERTURE", 0.8f64),
    );
    let mut outs = Vec::new();
    for visibility in [
        Visibility::ShadowRays,
        Visibility::DepthMap { resolution: 512 },
    ] {
        let cpu0 = cpu_seconds();
        let out = render_with(
            &job,
            &RenderOptions {
                visibility,
                ..Default::default()
            },
            &|_, _| {},
        )
        .expect("render");
        eprintln!(
            "{visibility:?}: {:.2} s CPU, {} shadow rays, {} map decisions",
            cpu_seconds() - cpu0,
            out.stats.shadow_rays,
            out.stats.depth_map_decisions
        );
        outs.push(out);
    }
    let (a, b) = (&outs[0].transient, &outs[1].transient);
    let (ta, tb) = (a.steady_state(), b.steady_state());
    let worst = ta
        .iter()
        .zip(&tb)
        .map(|(x, y)| (y / x - 1.0).abs())
        .fold(0.0, f64::max);
    let num: f64 = a
        .data
        .iter()
        .zip(&b.data)
        .map(|(x, y)| ((x - y) as f64).powi(2))
        .sum();
    let den: f64 = a.data.iter().map(|&x| (x as f64).powi(2)).sum();
    eprintln!(
        "depth map vs exact rays: worst per-point total {:.4} %, total {:+.4} %, rel. L2 {:.2e}",
        100.0 * worst,
        100.0 * (b.total() / a.total() - 1.0),
        (num / den).sqrt()
    );
}
