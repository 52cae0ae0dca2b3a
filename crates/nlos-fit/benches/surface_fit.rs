//! Criterion benches of `nlos fit`'s forward model (Eq. S13 with the sensor of
//! S18–S21, `nlos_fit::surface::expected_counts`) and of one forward-plus-gradient pass
//! (`evaluate` with gradients: the Poisson NLL and its derivatives with respect to every
//! node depth, cell albedo, time zero, scale and background), on a wavy height field
//! in front of a confocal grid, 16 ps bins. Sizes (scan points per side, bins, cells per
//! side): `ci` 12 / 160 / 8 (the CI tests), `mid` 32 / 256 / 16; `goal` 64 / 512 / 64
//! (#16's speed goal: a 64 × 64 capture, 512 bins, ~4,000 elements) only with
//! `NLOS_FIT_BENCH_GOAL=1`. Run with `cargo bench -p nlos-fit --bench surface_fit`.

use criterion::{criterion_group, criterion_main, Criterion};
use glam::DVec3;
use nlos_core::{Capture, CaptureMode, JitterModel, PathTiming, ScanPoints, TimeAxis};
use nlos_fit::surface::{
    evaluate, expected_counts, HeightField, Instrument, Problem, SurfaceMaterial,
};
use nlos_fit::WallFrame;

/// A problem of `n` × `n` confocal points over 0.6 m, `bins` bins of 16 ps from 2.4 ns,
/// and a `cells` × `cells` wavy field at ~0.5 m whose model (rounded) is the counts.
fn case(n: usize, bins: usize, cells: usize) -> (Problem, HeightField, Instrument) {
    let grid = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.6, 0.6], [n, n]);
    let time = TimeAxis::from_ps(bins, 16.0, 2400.0, PathTiming::ExcludeDeviceLegs);
    let mut cap = Capture::zeros(
        CaptureMode::Confocal,
        DVec3::new(0.8, 0.0, 0.6),
        DVec3::new(0.8, 0.0, 0.6),
        grid.clone(),
        grid,
        time,
    )
    .expect("capture");
    let frame = WallFrame::from_capture(&cap).expect("frame");
    let h = 0.5 / cells as f64;
    let mut hf = HeightField::flat(frame, cells, cells, -0.25, -0.25, h, h, 0.5, 0.7);
    for k in 0..hf.n_nodes() {
        let p = hf.node_pos(k);
        hf.depth[k] = 0.5 + 0.03 * (7.0 * p.x).sin() + 0.02 * (5.0 * p.y).cos() + 0.15 * p.x;
    }
    let jit = JitterModel::gaussian(40.0);
    let inst = Instrument::new(2e4, 0.0, 0.05, Some(&jit), cap.time.bin_width_m);
    let n_t = cap.n_transients();
    let p0 = Problem::from_capture(&cap, [0, bins], vec![1.0; n_t]).expect("problem");
    let mu = expected_counts(&p0, &hf, SurfaceMaterial::Lambertian, &inst);
    cap.data = mu.iter().map(|&m| m.round() as f32).collect();
    let p = Problem::from_capture(&cap, [0, bins], vec![1.0; n_t]).expect("problem");
    (p, hf, inst)
}

fn benches(c: &mut Criterion) {
    let mut sizes = vec![("ci", 12, 160, 8), ("mid", 32, 256, 16)];
    if std::env::var_os("NLOS_FIT_BENCH_GOAL").is_some() {
        sizes.push(("goal", 64, 512, 64));
    }
    let mut g = c.benchmark_group("surface_fit");
    g.sample_size(10);
    for (name, n, bins, cells) in sizes {
        let (p, hf, inst) = case(n, bins, cells);
        let m = SurfaceMaterial::Lambertian;
        g.bench_function(format!("{name}_forward"), |b| {
            b.iter(|| expected_counts(&p, &hf, m, &inst))
        });
        g.bench_function(format!("{name}_forward_and_gradient"), |b| {
            b.iter(|| evaluate(&p, &hf, m, &inst, true))
        });
    }
    g.finish();
}

criterion_group!(surface, benches);
criterion_main!(surface);
