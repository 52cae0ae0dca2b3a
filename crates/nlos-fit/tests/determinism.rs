//! Issue 15 item 12: every reconstruction gives the same bits at any thread count, run
//! after run — Poisson-TV at a fixed λ (both Ψ: the exact operator and the confocal
//! light-cone one) and with the cross-validated λ (the chosen λ, every trial's held-out
//! deviance and the volume), and backprojection, FBP, LCT and f-k — on rayon pools of 1,
//! 2 and 3 threads, each pool size run twice or more; and the gridded BP, FBP and
//! Poisson-TV of a concentric scan (issue 20 item 4).

#![allow(clippy::unwrap_used)]

use nlos_core::{
    sensor::SensorModel, Capture, CaptureMode, DVec3, PathTiming, ScanPoints, TimeAxis,
};
use nlos_fit::{
    reconstruct_with_report, BpAlgorithm, Falloff, LambdaRule, Method, Operator, PsiAlgorithm,
    ReconParams, VolumeBox,
};

const BOX: VolumeBox = VolumeBox {
    min: [-0.25, -0.25, 0.1],
    max: [0.25, 0.25, 0.5],
};
const DIMS: [usize; 3] = [8, 8, 12];
const BINS: usize = 256;

/// Poisson counts of a patch and a bar behind an 8 × 8 confocal scan, drawn from Ψ
/// (with the 1/r² falloff) plus a background of 0.01 counts per bin.
fn counts() -> Capture {
    counts_on(ScanPoints::grid_on_plane(
        DVec3::ZERO,
        DVec3::Z,
        DVec3::X,
        [0.5, 0.5],
        [8, 8],
    ))
}

/// The same object behind 8 rings × 8 points out to 0.25 m (a scan off the grid).
fn circle_counts() -> Capture {
    let mut p = Vec::new();
    for k in 1..=8 {
        let r = 0.25 * k as f64 / 8.0;
        for j in 0..8 {
            let a = std::f64::consts::TAU * j as f64 / 8.0;
            p.push(DVec3::new(r * a.cos(), r * a.sin(), 0.0));
        }
    }
    let n = p.len();
    counts_on(ScanPoints::new(p, vec![DVec3::Z; n], None).unwrap())
}

fn counts_on(wall: ScanPoints) -> Capture {
    let time = TimeAxis::from_ps(BINS, 16.0, 0.0, PathTiming::ExcludeDeviceLegs);
    let mut cap = Capture::zeros(
        CaptureMode::Confocal,
        DVec3::ZERO,
        DVec3::ZERO,
        wall.clone(),
        wall,
        time,
    )
    .unwrap();
    let op = Operator::new(&cap, DIMS, BOX, Falloff::InverseSquare, None, [0, BINS]).unwrap();
    let idx = |ix: usize, iy: usize, iz: usize| (ix * DIMS[1] + iy) * DIMS[2] + iz;
    let mut truth = vec![0.0f32; op.n_voxels()];
    for ix in 2..4 {
        for iy in 4..7 {
            truth[idx(ix, iy, 4)] = 1.0;
        }
    }
    for ix in 4..7 {
        truth[idx(ix, 2, 8)] = 1.5;
    }
    let clean = op.forward(&truth);
    let per_point = clean.iter().map(|&v| v as f64).sum::<f64>() / cap.n_transients() as f64;
    let s = 50.0 / per_point;
    for (e, &c) in cap.data.iter_mut().zip(&clean) {
        *e = (s * c as f64 + 0.01) as f32;
    }
    let sensor = SensorModel {
        jitter: None,
        bias: 0.0,
        poisson: true,
        seed: 7,
    };
    sensor.sample_counts(&cap)
}

fn base() -> ReconParams {
    ReconParams {
        volume: Some(BOX),
        resolution: DIMS,
        iterations: 30,
        bias: 0.01,
        ..ReconParams::default()
    }
}

/// Every reconstruction's bits (volume, then the Poisson-TV report's λ, objective and
/// λ trials), in a fixed order.
fn all_bits(cap: &Capture) -> Vec<(String, Vec<u64>)> {
    let base = base();
    let cases = vec![
        ("bp", Method::Bp, base.clone()),
        ("fbp", Method::Fbp, base.clone()),
        ("lct", Method::Lct, base.clone()),
        ("fk", Method::Fk, base.clone()),
        (
            "poisson-tv fixed λ, exact Ψ",
            Method::PoissonTv,
            ReconParams {
                tv_lambda: 0.5,
                psi: PsiAlgorithm::Exact,
                ..base.clone()
            },
        ),
        (
            "poisson-tv fixed λ, light-cone Ψ",
            Method::PoissonTv,
            ReconParams {
                tv_lambda: 0.5,
                psi: PsiAlgorithm::LightCone,
                ..base.clone()
            },
        ),
        (
            "poisson-tv cross-validated λ",
            Method::PoissonTv,
            ReconParams {
                lambda_rule: LambdaRule::CrossValidation,
                seed: 3,
                ..base.clone()
            },
        ),
    ];
    bits_of(cap, cases)
}

/// The scan off the grid: BP and FBP resampled onto the lattice, Poisson-TV on the
/// gridded Ψ (issue 20 item 4).
fn gridded_bits(cap: &Capture) -> Vec<(String, Vec<u64>)> {
    let base = ReconParams {
        backprojection: BpAlgorithm::Gridded,
        ..base()
    };
    let cases = vec![
        ("bp, gridded", Method::Bp, base.clone()),
        ("fbp, gridded", Method::Fbp, base.clone()),
        (
            "poisson-tv fixed λ, gridded Ψ",
            Method::PoissonTv,
            ReconParams {
                tv_lambda: 0.5,
                psi: PsiAlgorithm::Gridded,
                ..base.clone()
            },
        ),
    ];
    bits_of(cap, cases)
}

fn bits_of(cap: &Capture, cases: Vec<(&str, Method, ReconParams)>) -> Vec<(String, Vec<u64>)> {
    cases
        .into_iter()
        .map(|(name, method, params)| {
            let (vol, rep) = reconstruct_with_report(cap, method, &params, &|_, _| {}).unwrap();
            let mut bits: Vec<u64> = vol.data.iter().map(|v| v.to_bits() as u64).collect();
            if let Some(r) = rep {
                bits.push(r.lambda.to_bits());
                bits.push(r.iterations as u64);
                bits.extend(r.objective.iter().map(|v| v.to_bits()));
                for t in &r.lambda_search {
                    bits.push(t.lambda.to_bits());
                    bits.push(t.heldout_deviance.to_bits());
                }
            }
            (name.to_string(), bits)
        })
        .collect()
}

#[test]
fn reconstructions_are_the_same_bits_at_one_two_and_three_threads() {
    let cap = counts();
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| all_bits(&cap))
    };
    let one = on(1);
    // The cross-validated λ searched more than a couple of trials, and found a λ > 0.
    let cv = &one[6].1;
    assert!(
        cv.len() > DIMS.iter().product::<usize>() + 8,
        "{}",
        cv.len()
    );
    for (threads, run) in [(2, 0), (3, 0), (1, 1), (2, 1), (3, 1), (2, 2)] {
        let got = on(threads);
        for ((name, a), (_, b)) in one.iter().zip(&got) {
            assert!(
                a == b,
                "{name}: different bits at {threads} threads (run {run}) than at 1"
            );
        }
    }
}

#[test]
fn gridded_reconstructions_of_a_scan_off_the_grid_are_the_same_bits_at_any_thread_count() {
    let cap = circle_counts();
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| gridded_bits(&cap))
    };
    let one = on(1);
    for (threads, run) in [(2, 0), (3, 0), (1, 1), (2, 1)] {
        let got = on(threads);
        for ((name, a), (_, b)) in one.iter().zip(&got) {
            assert!(
                a == b,
                "{name}: different bits at {threads} threads (run {run}) than at 1"
            );
        }
    }
}
