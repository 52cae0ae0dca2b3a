//! Equal-error study (BENCHMARKS.md): Monte Carlo at several sample counts, both sampling
//! plans, against the deterministic render as the noise-free reference, on the bunny
//! (`nlos_testkit::bunny`) at `NLOS_GRID` × `NLOS_GRID` (default 16). Errors as
//! docs/mitransient.md measures mitransient's: the RMS over scan points of the per-point
//! total's relative error, and the rel. L2 of the whole capture after summing 8 bins.
//!
//! ```sh
//! NLOS_GRID=16 NLOS_SPP_LIST=1024,4096,16384 cargo run --release -p nlos-render --example equal_error
//! ```
//!
//! `NLOS_SPP_LIST` (default 256,1024,4096) sets the sample counts; `NLOS_APERTURE` and
//! `NLOS_NO_VISIBILITY` as in `nlos_testkit::bunny::study_job`.

use nlos_render::*;
use nlos_testkit::bunny;
use nlos_testkit::render::rel_l2_rebinned;
use nlos_testkit::study::{cpu_seconds, env_or};

fn main() {
    let grid = env_or("NLOS_GRID", 16usize);
    let list = std::env::var("NLOS_SPP_LIST").unwrap_or_else(|_| "256,1024,4096".into());
    let Some((job, reference)) = bunny::reference(grid) else {
        return;
    };
    let ref_tot = reference.transient.steady_state();
    let peak = ref_tot.iter().cloned().fold(0.0f64, f64::max);
    for spp in list.split(',').filter_map(|v| v.trim().parse::<u64>().ok()) {
        for sampling in [Sampling::Independent, Sampling::Stratified] {
            let mut j = job.clone();
            j.settings.method = Method::MonteCarlo {
                samples_per_point: spp,
                max_bounces: 1,
            };
            let cpu0 = cpu_seconds();
            let out = render_with(
                &j,
                &RenderOptions {
                    sampling,
                    ..Default::default()
                },
                &|_, _| {},
            )
            .expect("mc");
            let cpu = cpu_seconds() - cpu0;
            let tot = out.transient.steady_state();
            let se = out.total_std_error.as_ref().expect("se");
            let (mut e2, mut s2, mut n) = (0.0, 0.0, 0.0);
            for k in 0..tot.len() {
                if ref_tot[k] > 1e-3 * peak {
                    e2 += (tot[k] / ref_tot[k] - 1.0).powi(2);
                    s2 += (se[k] / ref_tot[k]).powi(2);
                    n += 1.0;
                }
            }
            let rel_l2 = rel_l2_rebinned(&out.transient, &reference.transient);
            eprintln!(
                "{sampling:?} {spp} spp: per-point RMS error {:.3} % (predicted by the se {:.3} %), \
                 rel. L2 (8-bin rebin) {:.4}; {:.2} s wall, {cpu:.2} s CPU, {:.2} M paths/CPU-s",
                100.0 * (e2 / n).sqrt(),
                100.0 * (s2 / n).sqrt(),
                rel_l2,
                out.stats.seconds,
                (spp * tot.len() as u64) as f64 / cpu / 1e6
            );
        }
    }
}
