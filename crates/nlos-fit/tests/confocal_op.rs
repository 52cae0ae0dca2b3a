//! The confocal-grid fast path for Ψ/Ψᵀ ([`ConfocalOperator`], the LCT forward model of
//! Eq. S22): exact adjoint pair, agreement with the exact matrix-free [`Operator`] on a
//! small grid, and Eq. S23 solved with it on counts drawn from the exact model.

#![allow(clippy::unwrap_used)]

use nlos_core::{
    rng, sensor::SensorModel, Capture, CaptureMode, DVec3, PathTiming, ScanPoints, TimeAxis,
};
use nlos_fit::poisson_tv::{solve, PoissonTvSettings};
use nlos_fit::{frame::confocal_cube, ConfocalOperator, Falloff, Operator, VolumeBox, WallFrame};
use rand::RngExt;

/// An n × n confocal grid of side `side` on z = 0 with m bins of `ps` picoseconds from
/// path 0, the exact Ψ on the voxel grid that the fast path uses (columns under the scan
/// points, depth centres (t + ½)·bin/2), and the fast Ψ.
fn pair(
    n: usize,
    m: usize,
    side: f64,
    ps: f64,
    bins: [usize; 2],
) -> (Capture, WallFrame, Operator, ConfocalOperator) {
    let wall = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [side, side], [n, n]);
    let time = TimeAxis::from_ps(m, ps, 0.0, PathTiming::ExcludeDeviceLegs);
    let cap = Capture::zeros(
        CaptureMode::Confocal,
        DVec3::ZERO,
        DVec3::ZERO,
        wall.clone(),
        wall,
        time,
    )
    .unwrap();
    let frame = WallFrame::from_capture(&cap).unwrap();
    let bin = time.bin_width_m;
    // Learn x0 and the pitch from the cube builder itself, so both grids agree.
    let cube = confocal_cube(&cap, &frame, [0, m], bin, m, "test").unwrap();
    let (x0, p) = (cube.x0, cube.pitch);
    let bbox = VolumeBox {
        min: [x0 - p / 2.0, x0 - p / 2.0, 0.0],
        max: [
            x0 + (n as f64 - 0.5) * p,
            x0 + (n as f64 - 0.5) * p,
            m as f64 * bin / 2.0,
        ],
    };
    let exact = Operator::with_frame(
        &cap,
        frame,
        [n, n, m],
        bbox,
        Falloff::InverseSquare,
        None,
        bins,
    )
    .unwrap();
    let fast = ConfocalOperator::new(n, m, [x0, p, bin], bins).unwrap();
    (cap, frame, exact, fast)
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| x as f64 * y as f64).sum()
}

#[test]
fn fast_confocal_pair_is_an_exact_adjoint() {
    // ⟨Ψx, y⟩ = ⟨x, Ψᵀy⟩ for random x, y on odd and even grids.
    for (n, m, seed) in [(8, 64, 1u64), (7, 48, 2)] {
        let (_, _, _, fast) = pair(n, m, 0.5, 16.0, [m / 4, m]);
        let mut r = rng::stream(seed, 0xC0F0, 0);
        let x: Vec<f32> = (0..fast.len()).map(|_| r.random::<f32>()).collect();
        let y: Vec<f32> = (0..fast.len()).map(|_| r.random::<f32>() - 0.5).collect();
        let (px, pty) = (fast.forward(&x), fast.adjoint(&y));
        let (lhs, rhs) = (dot(&px, &y), dot(&x, &pty));
        let scale = dot(&px, &px).sqrt() * dot(&y, &y).sqrt();
        assert!(scale > 0.0);
        assert!(
            (lhs - rhs).abs() <= 1e-5 * scale,
            "n {n} m {m}: <Px,y> {lhs:e} vs <x,Pty> {rhs:e} (scale {scale:e})"
        );
    }
}

/// Relative L2 difference ‖fast − exact‖ / ‖exact‖ of Ψf for a Gaussian blob at depth
/// sample `t0` (σ = 3 bins along depth, 1.4 pitches laterally) on a 16 × 16 × 128 grid,
/// over all bins but the last 8: the exact operator drops paths past the last bin centre
/// (its interpolation needs a bin on each side) while the fast path keeps the whole last
/// v-cell, an edge convention rather than the model error under test.
fn blob_error(t0: f64) -> f64 {
    let (n, m) = (16, 128);
    let (cap, frame, exact, fast) = pair(n, m, 0.5, 16.0, [32, m]);
    let mut f = vec![0.0f32; fast.len()];
    for ix in 0..n {
        for iy in 0..n {
            for t in 0..m {
                let d = ((ix as f64 - 7.3).powi(2) + (iy as f64 - 8.1).powi(2)) / 4.0
                    + (t as f64 - t0).powi(2) / 18.0;
                // Only the modelled depths (the fast Ψ's volume starts at sample 32).
                if t >= 32 {
                    f[(ix * n + iy) * m + t] = (-d).exp() as f32;
                }
            }
        }
    }
    let mut c = cap.clone();
    c.data = exact.forward(&f);
    let slow = confocal_cube(&c, &frame, [0, m], cap.time.bin_width_m, m, "test")
        .unwrap()
        .data;
    let quick = fast.forward(&f);
    let keep = |i: &usize| i % m < m - 8;
    let num: f64 = (0..quick.len())
        .filter(keep)
        .map(|i| ((quick[i] - slow[i]) as f64).powi(2))
        .sum();
    let den: f64 = (0..quick.len())
        .filter(keep)
        .map(|i| (slow[i] as f64).powi(2))
        .sum();
    assert!(den > 0.0);
    (num / den).sqrt()
}

#[test]
fn fast_confocal_forward_matches_the_exact_operator() {
    // The fast path's only approximation is the v = r² grid of the resampling: v-cells
    // are R²/m wide, i.e. Δt ≈ m/(2t) bins at depth sample t, and the kernel's taps are
    // rounded to the nearest cell (±½). A blob of σ = 3 bins therefore sees sub-bin
    // shifts of ≈ Δt/2 bins, a relative error ~ (Δt/2)/σ that falls with depth.
    // Measured (16 × 16 × 128, modelled bins and depths 32..128): depth sample
    // 36 → 12.4 %, 48 → 5.3 %, 80 → 3.6 %, 112 → 1.5 % (hence `PsiAlgorithm::Auto` takes
    // the fast path only for volumes from a quarter of the window deep); the bounds leave ~1.5× headroom over these and are far
    // below what a wrong falloff, Jacobian or shift would give (without D_b it was off
    // by 780×; one bin of shift on this blob is ≈ 30 %).
    for (t0, bound) in [(36.0, 0.18), (48.0, 0.08), (80.0, 0.055), (112.0, 0.025)] {
        let rel = blob_error(t0);
        println!("blob at depth sample {t0}: relative L2 {rel:.4}");
        assert!(rel < bound, "blob at {t0}: relative L2 {rel} ≥ {bound}");
    }
}

#[test]
fn poisson_tv_with_the_fast_operator_is_monotone_and_finds_the_patch() {
    // Counts from the *exact* Ψ (Eq. S22, Poisson of Eq. S18 with a background, seeded),
    // solved with the fast Ψ: a 2 × 2 patch at depth sample 70 of 16 × 16 × 128.
    let (n, m) = (16, 128);
    let (cap, frame, exact, fast) = pair(n, m, 0.5, 16.0, [32, m]);
    let mut f = vec![0.0f32; fast.len()];
    for (ix, iy) in [(9, 5), (9, 6), (10, 5), (10, 6)] {
        f[(ix * n + iy) * m + 70] = 1.0;
    }
    let mut c = cap.clone();
    c.data = exact.forward(&f).iter().map(|&v| v * 0.05).collect();
    let sensor = SensorModel {
        jitter: None,
        bias: 0.02,
        poisson: true,
        seed: 5,
    };
    sensor.apply_expected(&mut c);
    let c = sensor.sample_counts(&c);
    assert!(c.total() > 5000.0, "too few counts: {}", c.total());
    let tau = confocal_cube(&c, &frame, [0, m], c.time.bin_width_m, m, "test")
        .unwrap()
        .data;
    let st = PoissonTvSettings {
        lambda: 0.05,
        bias: 0.02,
        max_iters: 40,
        ..PoissonTvSettings::default()
    };
    let (x, rep) = solve(&fast, &tau, &st, &|_, _| {}).unwrap();
    for w in rep.objective.windows(2) {
        assert!(w[1] <= w[0], "objective rose: {:?}", rep.objective);
    }
    let (f0, f1) = (rep.objective[0], *rep.objective.last().unwrap());
    let at = x
        .iter()
        .enumerate()
        .fold((0, f32::MIN), |a, (i, &v)| if v > a.1 { (i, v) } else { a })
        .0;
    let (cell, t) = (at / m, at % m);
    let (ix, iy) = (cell / n, cell % n);
    println!(
        "fast Poisson-TV: {} iterations, objective {f0:.1} -> {f1:.1}, peak at ({ix}, {iy}, {t})",
        rep.iterations
    );
    assert!(f1 < 0.5 * f0, "{:?}", rep.objective);
    assert!(
        (8..=11).contains(&ix) && (4..=7).contains(&iy) && t.abs_diff(70) <= 2,
        "peak at ({ix}, {iy}, {t})"
    );
}
