//! Poisson-TV's automatic λ (Poisson thinning cross-validation,
//! `poisson_tv::solve_cv_lambda`) against the oracle λ that knows the true volume, on
//! captures drawn from Ψ itself (Eq. S22) with Poisson counts (Eq. S18, seeded).

#![allow(clippy::unwrap_used)]

use nlos_core::{
    sensor::SensorModel, Capture, CaptureMode, DVec3, PathTiming, ScanPoints, TimeAxis,
};
use nlos_fit::poisson_tv::{lambda_unit, solve, solve_cv_lambda, LambdaSearch, PoissonTvSettings};
use nlos_fit::{Falloff, FitError, Operator, VolumeBox};

const BOX: VolumeBox = VolumeBox {
    min: [-0.25, -0.25, 0.1],
    max: [0.25, 0.25, 0.5],
};
const DIMS: [usize; 3] = [12, 12, 20];
const BINS: usize = 320;

fn capture() -> Capture {
    let wall = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.5, 0.5], [12, 12]);
    let time = TimeAxis::from_ps(BINS, 16.0, 0.0, PathTiming::ExcludeDeviceLegs);
    Capture::zeros(
        CaptureMode::Confocal,
        DVec3::ZERO,
        DVec3::ZERO,
        wall.clone(),
        wall,
        time,
    )
    .unwrap()
}

#[test]
fn cross_validated_lambda_lands_near_the_oracle_lambda() {
    // Two patches (3×3 at one depth, 4×2 deeper and brighter) in a 12×12×20 grid behind
    // a 12×12 confocal scan; counts Poisson(s·Ψf + b) at a low and a high photon level.
    // The oracle scans λ over half decades and keeps the one whose solution is closest
    // to s·f (relative L2); the automatic rule never sees f. Ψ without the 1/r⁴ falloff
    // here: with it, 150 MFISTA iterations are far from converged at high counts
    // (docs/reconstruction.md), and an oracle of unconverged solves says little about λ.
    // Measured (splits 9 and 10): 8 photons λ 3.9e-2 and 2.6e-2 λ_ref vs the oracle's
    // 1e-2 (error 0.127 and 0.120 vs 0.122), 200 photons 3.4e-3 and 3.0e-3 vs 3.2e-3
    // (0.037 and 0.036 vs 0.034). Splits 11 and 12 (not run here): 3.4e-2, 2.8e-2 and
    // 6.7e-3, 6.6e-3.
    let cap = capture();
    let op = Operator::new(&cap, DIMS, BOX, Falloff::None, None, [0, BINS]).unwrap();
    let idx = |ix: usize, iy: usize, iz: usize| (ix * DIMS[1] + iy) * DIMS[2] + iz;
    let mut truth = vec![0.0f32; op.n_voxels()];
    for ix in 2..5 {
        for iy in 6..9 {
            truth[idx(ix, iy, 6)] = 1.0;
        }
    }
    for ix in 6..10 {
        for iy in 2..4 {
            truth[idx(ix, iy, 13)] = 1.5;
        }
    }
    let clean = op.forward(&truth);
    let per_point = clean.iter().map(|&v| v as f64).sum::<f64>() / 144.0;
    let bias = 0.005;
    let lam_ref = lambda_unit(&op);
    let mut chosen = Vec::new();
    for (photons, seed) in [(8.0, 3u64), (200.0, 4)] {
        let s = photons / per_point;
        let mut expected = cap.clone();
        for (e, &c) in expected.data.iter_mut().zip(&clean) {
            *e = (s * c as f64 + bias) as f32;
        }
        let sensor = SensorModel {
            jitter: None,
            bias: 0.0,
            poisson: true,
            seed,
        };
        let tau = sensor.sample_counts(&expected).data;
        let want: Vec<f32> = truth.iter().map(|&v| (s * v as f64) as f32).collect();
        let norm = want.iter().map(|&v| (v as f64).powi(2)).sum::<f64>().sqrt();
        let err = |f: &[f32]| {
            f.iter()
                .zip(&want)
                .map(|(&a, &b)| (a as f64 - b as f64).powi(2))
                .sum::<f64>()
                .sqrt()
                / norm
        };
        let settings = PoissonTvSettings {
            bias,
            max_iters: 150,
            ..PoissonTvSettings::default()
        };
        let mut oracle = (f64::NAN, f64::INFINITY);
        for k in -6..=1 {
            let lambda = lam_ref * 10f64.powf(k as f64 / 2.0);
            let st = PoissonTvSettings { lambda, ..settings };
            let (f, _) = solve(&op, &tau, &st, &|_, _| {}).unwrap();
            let e = err(&f);
            eprintln!(
                "{photons} photons: λ {:.2e} λ_ref: error {e:.3}",
                lambda / lam_ref
            );
            if e < oracle.1 {
                oracle = (lambda, e);
            }
        }
        // Two thinning splits (seeds), each asserted: a pass must not hinge on one split.
        for split in [9u64, 10] {
            let (f, rep) = solve_cv_lambda(
                &op,
                &tau,
                &settings,
                &LambdaSearch::default(),
                split,
                &|_, _| {},
            )
            .unwrap();
            for t in &rep.lambda_search {
                eprintln!(
                    "  trial λ {:.2e} λ_ref: held-out deviance {:.2}",
                    t.lambda / lam_ref,
                    t.heldout_deviance
                );
            }
            let e_cv = err(&f);
            let ratio = rep.lambda / oracle.0;
            eprintln!(
                "{photons} photons, split {split}: cross-validated λ {:.2e} λ_ref (error \
                 {e_cv:.3}), oracle {:.2e} (error {:.3}), ratio {ratio:.2}",
                rep.lambda / lam_ref,
                oracle.0 / lam_ref,
                oracle.1
            );
            assert!(
                (1.0 / 5.0..=5.0).contains(&ratio),
                "{photons} photons, split {split}: λ {} vs oracle {}",
                rep.lambda,
                oracle.0
            );
            assert!(
                e_cv <= 1.3 * oracle.1,
                "{photons} photons, split {split}: error {e_cv} vs the oracle's {}",
                oracle.1
            );
            chosen.push(rep.lambda);
        }
    }
    // More photons, less smoothing needed: the rule must see it (for either split).
    assert!(
        chosen[2].max(chosen[3]) < chosen[0].min(chosen[1]),
        "λ {chosen:?}"
    );
}

#[test]
fn cross_validation_refuses_samples_that_are_not_counts() {
    let cap = capture();
    let op = Operator::new(&cap, [4, 4, 6], BOX, Falloff::None, None, [0, BINS]).unwrap();
    let tau = vec![0.5f32; op.n_measurements()];
    let e = solve_cv_lambda(
        &op,
        &tau,
        &PoissonTvSettings::default(),
        &LambdaSearch::default(),
        0,
        &|_, _| {},
    )
    .unwrap_err();
    assert!(
        matches!(
            e,
            FitError::Param {
                name: "lambda_rule",
                ..
            }
        ),
        "{e}"
    );
}
