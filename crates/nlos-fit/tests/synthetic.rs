//! Synthetic checks of every method: closed-form point targets, the exact adjoint of
//! Eq. S22, an explicit dense Ψ, the monotone Eq. S23 objective, LCT/f-k vs
//! backprojection, and a non-grid (concentric circles) scan.

#![allow(clippy::unwrap_used)]

use nlos_core::{
    rng, sensor::SensorModel, Capture, CaptureMode, DVec3, JitterModel, PathTiming, ScanPoints,
    TimeAxis,
};
use nlos_fit::{
    correlation, reconstruct, reconstruct_with_report, BpAlgorithm, Falloff, Method, Operator,
    ReconParams, Volume, VolumeBox,
};
use rand::RngExt;

const BOX: VolumeBox = VolumeBox {
    min: [-0.25, -0.25, 0.1],
    max: [0.25, 0.25, 0.5],
};

fn time() -> TimeAxis {
    TimeAxis::from_ps(320, 16.0, 0.0, PathTiming::ExcludeDeviceLegs)
}

fn grid(n: usize) -> ScanPoints {
    ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.5, 0.5], [n, n])
}

/// Confocal transients of point reflectors (position, albedo) in closed form: each adds
/// albedo/|p−s|⁴ (Eq. S22's confocal g) at path 2|p−s|, split linearly between the two
/// bins whose centres bracket it.
fn confocal_points(wall: ScanPoints, targets: &[(DVec3, f64)], scale: f64) -> Capture {
    let t = time();
    let mut cap = Capture::zeros(
        CaptureMode::Confocal,
        DVec3::ZERO,
        DVec3::ZERO,
        wall.clone(),
        wall,
        t,
    )
    .unwrap();
    for k in 0..cap.n_transients() {
        let s = cap.sensors.points[k];
        let row = cap.transient_mut(k);
        for &(p, a) in targets {
            let r = (p - s).length();
            let b = t.bin_coord(2.0 * r) - 0.5;
            let i = b.floor() as usize;
            let fr = b - i as f64;
            let v = scale * a / r.powi(4);
            row[i] += (v * (1.0 - fr)) as f32;
            row[i + 1] += (v * fr) as f32;
        }
    }
    cap
}

/// Centre of voxel (ix, iy, iz) of BOX at 16 × 16 × 40.
fn voxel(ix: usize, iy: usize, iz: usize) -> DVec3 {
    DVec3::new(
        -0.25 + (ix as f64 + 0.5) / 32.0,
        -0.25 + (iy as f64 + 0.5) / 32.0,
        0.1 + (iz as f64 + 0.5) * 0.01,
    )
}

fn params() -> ReconParams {
    ReconParams {
        volume: Some(BOX),
        resolution: [16, 16, 40],
        ..ReconParams::default()
    }
}

fn assert_peak(vol: &Volume, want: [usize; 3], tol: [usize; 3], what: &str) {
    let (at, v) = vol.argmax();
    assert!(v > 0.0, "{what}: empty volume");
    for a in 0..3 {
        assert!(
            at[a].abs_diff(want[a]) <= tol[a],
            "{what}: peak at {at:?}, want {want:?} ± {tol:?}"
        );
    }
}

#[test]
fn point_target_reconstructs_at_its_voxel_with_every_method() {
    let cap = confocal_points(grid(16), &[(voxel(10, 5, 20), 1.0)], 1.0);
    for m in [Method::Bp, Method::Fbp, Method::Lct, Method::Fk] {
        let vol = reconstruct(&cap, m, &params(), &|_, _| {}).unwrap();
        assert_peak(&vol, [10, 5, 20], [0, 0, 1], m.name());
    }
    for bp in [BpAlgorithm::Exact, BpAlgorithm::LightCone] {
        let p = ReconParams {
            backprojection: bp,
            ..params()
        };
        for m in [Method::Bp, Method::Fbp] {
            let vol = reconstruct(&cap, m, &p, &|_, _| {}).unwrap();
            assert_peak(
                &vol,
                [10, 5, 20],
                [0, 0, 1],
                &format!("{} {bp:?}", m.name()),
            );
        }
    }
    // Poisson-TV on a coarser grid (fast): voxel (10, 5, 20) of 16×16×40 is voxel
    // (5, 2, 10) of 8×8×20.
    let p = ReconParams {
        resolution: [8, 8, 20],
        iterations: 40,
        tv_lambda: 0.0,
        ..params()
    };
    let (vol, rep) = reconstruct_with_report(&cap, Method::PoissonTv, &p, &|_, _| {}).unwrap();
    assert_peak(&vol, [5, 2, 10], [0, 0, 1], "poisson-tv");
    let rep = rep.unwrap();
    assert!(
        rep.objective.last().unwrap() < &(0.5 * rep.objective[0]),
        "objective {:?}",
        rep.objective
    );
}

/// A 3×3-voxel square patch facing the wall, centred on voxel (ix, iy, iz).
fn patch(ix: usize, iy: usize, iz: usize, a: f64) -> Vec<(DVec3, f64)> {
    let mut v = Vec::new();
    for dx in 0..3 {
        for dy in 0..3 {
            v.push((voxel(ix + dx - 1, iy + dy - 1, iz), a));
        }
    }
    v
}

#[test]
fn lct_and_fk_correlate_with_backprojection() {
    // Three patches; LCT/f-k against (filtered) backprojection of the same capture, and
    // against that of a different scene as the control.
    let scene_a = [
        patch(4, 4, 10, 1.0),
        patch(11, 9, 22, 1.0),
        patch(7, 12, 30, 1.5),
    ]
    .concat();
    let scene_b = [
        patch(12, 3, 14, 1.0),
        patch(3, 10, 26, 1.0),
        patch(9, 6, 34, 1.5),
    ]
    .concat();
    let a = confocal_points(grid(16), &scene_a, 1.0);
    let b = confocal_points(grid(16), &scene_b, 1.0);
    // The slow reference: backprojection voxel by voxel.
    let p = ReconParams {
        backprojection: BpAlgorithm::Exact,
        ..params()
    };
    let run = |c: &Capture, m| reconstruct(c, m, &p, &|_, _| {}).unwrap();
    let (fbp_a, fbp_b) = (run(&a, Method::Fbp), run(&b, Method::Fbp));
    let (bp_a, bp_b) = (run(&a, Method::Bp), run(&b, Method::Bp));
    let mut report = Vec::new();
    for m in [Method::Lct, Method::Fk] {
        let v = run(&a, m);
        let c = [
            correlation(&v.data, &fbp_a.data),
            correlation(&v.data, &fbp_b.data),
            correlation(&v.data, &bp_a.data),
            correlation(&v.data, &bp_b.data),
        ];
        eprintln!(
            "{}: corr with FBP same {:.3} other {:.3}; with BP same {:.3} other {:.3}",
            m.name(),
            c[0],
            c[1],
            c[2],
            c[3]
        );
        report.push((m, c));
    }
    for (m, c) in report {
        // Measured (16×16 scan, 16×16×40 voxels): LCT 0.53 / 0.45, f-k 0.50 / 0.58 with
        // BP / FBP of the same scene; |r| ≤ 0.07 with the other scene.
        assert!(
            c[2] > 0.4 && c[2] > c[3] + 0.3,
            "{}: with BP same {} vs other {}",
            m.name(),
            c[2],
            c[3]
        );
        assert!(
            c[0] > 0.25 && c[0] > c[1] + 0.2,
            "{}: with FBP same {} vs other {}",
            m.name(),
            c[0],
            c[1]
        );
    }
}

fn random_exhaustive_capture(seed: u64) -> Capture {
    let mut r = rng::stream(seed, 99, 0);
    let pts = |r: &mut rand_chacha::ChaCha8Rng, n: usize| {
        let p: Vec<DVec3> = (0..n)
            .map(|_| DVec3::new(r.random_range(-0.3..0.3), r.random_range(-0.3..0.3), 0.0))
            .collect();
        let nm = (0..n)
            .map(|_| {
                DVec3::new(r.random_range(-0.2..0.2), r.random_range(-0.2..0.2), 1.0).normalize()
            })
            .collect();
        ScanPoints::new(p, nm, None).unwrap()
    };
    let lasers = pts(&mut r, 3);
    let sensors = pts(&mut r, 7);
    // The device legs add about 2.1 m of path.
    let t = TimeAxis::new(
        320,
        16.0 * nlos_core::M_PER_PS,
        2.0,
        PathTiming::IncludeDeviceLegs,
    )
    .unwrap();
    Capture::zeros(
        CaptureMode::Exhaustive,
        DVec3::new(0.1, 0.0, 1.0),
        DVec3::new(-0.1, 0.2, 1.1),
        lasers,
        sensors,
        t,
    )
    .unwrap()
}

#[test]
fn adjoint_identity_holds_for_a_non_confocal_capture_with_jitter() {
    // ⟨Ψx, y⟩ = ⟨x, Ψᵀy⟩ (Eq. S22), cosine falloff, timing response folded in.
    let cap = random_exhaustive_capture(3);
    let jitter = JitterModel::from_bins(30.0, 2.0, 8.0, 0.05, 1.5, 16.0);
    let bbox = VolumeBox {
        min: [-0.3, -0.3, 0.05],
        max: [0.3, 0.3, 0.6],
    };
    let op = Operator::new(
        &cap,
        [7, 6, 9],
        bbox,
        Falloff::InverseSquareCosine,
        Some(&jitter),
        [10, 310],
    )
    .unwrap();
    let mut r = rng::stream(5, 98, 0);
    let x: Vec<f32> = (0..op.n_voxels())
        .map(|_| r.random_range(0.0..1.0))
        .collect();
    let y: Vec<f32> = (0..op.n_measurements())
        .map(|_| r.random_range(0.0..1.0))
        .collect();
    let px = op.forward(&x);
    let pty = op.adjoint(&y);
    let lhs: f64 = px.iter().zip(&y).map(|(&a, &b)| a as f64 * b as f64).sum();
    let rhs: f64 = x.iter().zip(&pty).map(|(&a, &b)| a as f64 * b as f64).sum();
    let rel = (lhs - rhs).abs() / lhs.abs();
    eprintln!("adjoint: <Ψx,y> = {lhs:.9e}, <x,Ψᵀy> = {rhs:.9e}, rel {rel:.2e}");
    assert!(lhs > 0.0);
    assert!(rel < 1e-6, "relative mismatch {rel}");
}

#[test]
fn operator_matches_an_explicit_dense_matrix() {
    // Entries built here from Eq. S22 directly: A[(k, t), p] = g(p; l_k, s_k) · hat(t),
    // g = 1/(|p−l|²|p−s|²), the hat splitting the path between bracketing bin centres.
    let cap = random_exhaustive_capture(7);
    let bbox = VolumeBox {
        min: [-0.2, -0.2, 0.1],
        max: [0.2, 0.2, 0.5],
    };
    let dims = [2, 3, 2];
    let op = Operator::new(&cap, dims, bbox, Falloff::InverseSquare, None, [0, 320]).unwrap();
    let dense = op.dense();
    let t = cap.time;
    let (nv, bins) = (12, t.bins);
    let mut want = vec![vec![0.0f64; nv]; cap.n_transients() * bins];
    for k in 0..cap.n_transients() {
        let ((l, _), (s, _)) = cap.pair_points(k);
        let legs = (l - cap.laser_origin).length() + (cap.sensor_origin - s).length();
        for ix in 0..2 {
            for iy in 0..3 {
                for iz in 0..2 {
                    // Voxel centres are in the wall frame (origin at the sensors' centroid).
                    let p = op.frame.to_world(DVec3::new(
                        -0.2 + (ix as f64 + 0.5) * 0.2,
                        -0.2 + (iy as f64 + 0.5) * 0.4 / 3.0,
                        0.1 + (iz as f64 + 0.5) * 0.2,
                    ));
                    let j = (ix * 3 + iy) * 2 + iz;
                    let path = (p - l).length() + (s - p).length() + legs;
                    let g = 1.0 / ((p - l).length_squared() * (p - s).length_squared());
                    let b = t.bin_coord(path) - 0.5;
                    let i = b.floor() as usize;
                    if i + 1 < bins {
                        want[k * bins + i][j] += g * (1.0 - (b - i as f64));
                        want[k * bins + i + 1][j] += g * (b - i as f64);
                    }
                }
            }
        }
    }
    let mut nonzero = 0;
    for (r, (a, w)) in dense.iter().zip(&want).enumerate() {
        for j in 0..nv {
            let (a, w) = (a[j] as f64, w[j]);
            assert!(
                (a - w).abs() <= 1e-5 * w.abs().max(1e-3),
                "row {r} col {j}: {a} vs {w}"
            );
            nonzero += (w != 0.0) as usize;
        }
    }
    // Every (transient, voxel) pair lands in the window: two taps each (some may be 0).
    assert!(
        nonzero > cap.n_transients() * nv,
        "only {nonzero} non-zero entries"
    );
    // The adjoint is the transpose of the same matrix.
    let y: Vec<f32> = (0..cap.n_transients() * bins)
        .map(|i| ((i * 37) % 11) as f32)
        .collect();
    let aty = op.adjoint(&y);
    for j in 0..nv {
        let w: f64 = want
            .iter()
            .zip(&y)
            .map(|(row, &yv)| row[j] * yv as f64)
            .sum();
        assert!(
            (aty[j] as f64 - w).abs() <= 1e-5 * w.abs(),
            "Ψᵀy[{j}] {} vs {w}",
            aty[j]
        );
    }
}

/// Concentric circles of confocal scan points (not a grid) plus the centre.
fn circles() -> ScanPoints {
    let mut p = vec![DVec3::ZERO];
    for (ring, n) in [(1, 8), (2, 16), (3, 24), (4, 32)] {
        let r = 0.06 * ring as f64;
        for i in 0..n {
            let a = std::f64::consts::TAU * (i as f64 + 0.5 * (ring % 2) as f64) / n as f64;
            p.push(DVec3::new(r * a.cos(), r * a.sin(), 0.0));
        }
    }
    let n = p.len();
    ScanPoints::new(p, vec![DVec3::Z; n], None).unwrap()
}

#[test]
fn poisson_tv_is_monotone_and_recovers_a_patch_from_concentric_circles() {
    // Eq. S23 on a non-grid scan: a 2×2×1-voxel patch of an 8×8×20 grid, Poisson counts
    // (Eq. S18, seeded) with a background.
    let p = ReconParams {
        resolution: [8, 8, 20],
        iterations: 60,
        tv_lambda: 0.5,
        bias: 0.05,
        ..params()
    };
    let cell = |ix: usize, iy: usize, iz: usize| {
        DVec3::new(
            -0.25 + (ix as f64 + 0.5) / 16.0,
            -0.25 + (iy as f64 + 0.5) / 16.0,
            0.1 + (iz as f64 + 0.5) * 0.02,
        )
    };
    let patch: Vec<(DVec3, f64)> = [(5, 2), (5, 3), (6, 2), (6, 3)]
        .iter()
        .map(|&(x, y)| (cell(x, y, 9), 1.0))
        .collect();
    let mut cap = confocal_points(circles(), &patch, 0.5);
    let sensor = SensorModel {
        jitter: None,
        bias: 0.05,
        poisson: true,
        seed: 11,
    };
    sensor.apply_expected(&mut cap);
    let cap = sensor.sample_counts(&cap);
    assert!(cap.total() > 1000.0, "too few counts: {}", cap.total());
    let (vol, rep) = reconstruct_with_report(&cap, Method::PoissonTv, &p, &|_, _| {}).unwrap();
    let rep = rep.unwrap();
    for w in rep.objective.windows(2) {
        assert!(w[1] <= w[0], "objective rose: {:?}", rep.objective);
    }
    assert!(
        rep.objective.last().unwrap() < &(0.5 * rep.objective[0]),
        "{:?}",
        rep.objective
    );
    let (at, _) = vol.argmax();
    assert!(
        (5..=6).contains(&at[0]) && (2..=3).contains(&at[1]) && at[2].abs_diff(9) <= 1,
        "peak at {at:?}"
    );
    // Nothing away from the patch (beyond one voxel) is as bright as half the peak.
    let (_, peak) = vol.argmax();
    let mut far_max = 0.0f32;
    let mut near = 0.0;
    for ix in 0..8 {
        for iy in 0..8 {
            for iz in 0..20 {
                let v = vol.get(ix, iy, iz);
                if (4..=7).contains(&ix) && (1..=4).contains(&iy) && (8..=10).contains(&iz) {
                    near += v as f64;
                } else {
                    far_max = far_max.max(v);
                }
            }
        }
    }
    let total: f64 = vol.data.iter().map(|&v| v as f64).sum();
    eprintln!(
        "poisson-tv circles: {} iterations, objective {:.1} -> {:.1}, peak {peak:.3}, far max {far_max:.3}, near fraction {:.3}",
        rep.iterations, rep.objective[0], rep.objective.last().unwrap(), near / total
    );
    assert!(far_max < 0.5 * peak, "far max {far_max} vs peak {peak}");
}

#[test]
fn non_grid_scans_are_refused_by_lct_and_fk_with_a_clear_error() {
    let cap = confocal_points(circles(), &[(voxel(8, 8, 20), 1.0)], 1.0);
    for m in [Method::Lct, Method::Fk] {
        let e = reconstruct(&cap, m, &params(), &|_, _| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains("grid"), "{e}");
    }
    let mut bad = params();
    bad.bin_range = Some([300, 10]);
    assert!(reconstruct(&cap, Method::Bp, &bad, &|_, _| {}).is_err());
}

#[test]
fn bad_input_is_an_error_and_progress_is_reported() {
    let good = confocal_points(grid(8), &[(voxel(8, 8, 20), 1.0)], 1.0);
    let mut nan = good.clone();
    nan.data[5] = f32::NAN;
    let e = reconstruct(&nan, Method::Bp, &params(), &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("not finite"), "{e}");
    let mut short = good.clone();
    short.data.truncate(10);
    assert!(reconstruct(&short, Method::Lct, &params(), &|_, _| {}).is_err());
    let mut p = params();
    p.resolution = [4, 4, 0];
    assert!(reconstruct(&good, Method::Fk, &p, &|_, _| {}).is_err());
    let calls = std::sync::atomic::AtomicU64::new(0);
    let p = ReconParams {
        resolution: [4, 4, 8],
        iterations: 5,
        rel_tol: 0.0,
        ..params()
    };
    let (_, rep) = reconstruct_with_report(&good, Method::PoissonTv, &p, &|_, _| {
        calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    })
    .unwrap();
    let rep = rep.unwrap();
    assert_eq!(rep.iterations, 5);
    assert_eq!(rep.objective.len(), 6);
    // 5 iterations plus the start and end marks of `reconstruct`.
    assert_eq!(calls.load(std::sync::atomic::Ordering::Relaxed), 7);
}

#[test]
fn light_cone_backprojection_matches_the_voxel_by_voxel_one() {
    // Fast against slow: BP in the light-cone domain (the t → t² resampling and H*) must
    // be the plain backprojection Σ_s τ(s, 2|p−s|) up to one constant, on a scene with
    // patches at three depths (so a depth-dependent weight error would show).
    let scene = [
        patch(4, 4, 8, 1.0),
        patch(11, 9, 20, 1.0),
        patch(7, 12, 32, 1.5),
    ]
    .concat();
    let cap = confocal_points(grid(16), &scene, 1.0);
    let run = |bp, m| {
        let p = ReconParams {
            backprojection: bp,
            ..params()
        };
        reconstruct(&cap, m, &p, &|_, _| {}).unwrap()
    };
    for m in [Method::Bp, Method::Fbp] {
        let exact = run(BpAlgorithm::Exact, m);
        let fast = run(BpAlgorithm::LightCone, m);
        let c = correlation(&exact.data, &fast.data);
        // Depth profiles (sum over x, y) must agree up to one scale: the 1/t Jacobian of
        // the resampling, if left in, changes the profile's shape by ×4 over this range.
        let prof = |v: &Volume| -> Vec<f64> {
            (0..40)
                .map(|iz| {
                    (0..16 * 16)
                        .map(|c| v.data[c * 40 + iz] as f64)
                        .sum::<f64>()
                })
                .collect()
        };
        let (pe, pf) = (prof(&exact), prof(&fast));
        let scale = pe.iter().sum::<f64>() / pf.iter().sum::<f64>();
        let rel_l2 = (pe
            .iter()
            .zip(&pf)
            .map(|(a, b)| (a - scale * b).powi(2))
            .sum::<f64>()
            / pe.iter().map(|a| a * a).sum::<f64>())
        .sqrt();
        // Near-to-far energy ratio: a weight of t^±1 too many would move it by ≈ ×2.5.
        let trend = |p: &[f64]| p[..10].iter().sum::<f64>() / p[30..].iter().sum::<f64>();
        let trend_err = trend(&pf) / trend(&pe) - 1.0;
        eprintln!(
            "{}: light-cone vs exact corr {c:.4}, depth profile rel L2 {rel_l2:.3}, \
             near/far ratio off by {trend_err:+.3}",
            m.name()
        );
        // Each patch's column peaks at its depth in both.
        for (ix, iy, iz) in [(4, 4, 8), (11, 9, 20), (7, 12, 32)] {
            for v in [&exact, &fast] {
                let col = &v.data[(ix * 16 + iy) * 40..(ix * 16 + iy + 1) * 40];
                let at = (0..40).max_by(|&a, &b| col[a].total_cmp(&col[b])).unwrap();
                assert!(
                    at.abs_diff(iz) <= 1,
                    "{}: patch at {iz} peaks at {at}",
                    m.name()
                );
            }
        }
        if m == Method::Bp {
            assert!(c > 0.95, "bp: corr {c}");
            assert!(rel_l2 < 0.08, "bp: depth profile rel L2 {rel_l2}");
            assert!(trend_err.abs() < 0.1, "bp: near/far {trend_err}");
        } else {
            // FBP's second difference along depth amplifies the two paths' different
            // depth kernels (linear interpolation between bins in Ψᵀ, summed bins in the
            // light-cone cube): measured corr 0.81.
            assert!(c > 0.75, "fbp: corr {c}");
        }
        // Auto takes the light-cone path for a confocal square grid.
        assert_eq!(run(BpAlgorithm::Auto, m).data, fast.data);
    }
}

#[test]
fn poisson_tv_beats_fbp_at_low_photon_counts() {
    // Eq. S23's claim to fame: at a few photons per scan point, the Poisson likelihood
    // with TV recovers depth where filtered backprojection drowns in shot noise. Three
    // patches at three depths, ≈ 3 signal photons per scan point and ≈ 1.6 background
    // counts per transient; depth error of each patch column's brightest voxel, over
    // three noise seeds (docs/reconstruction.md has the rendered-scene version).
    let scene = [
        patch(4, 4, 10, 1.0),
        patch(11, 9, 22, 1.0),
        patch(7, 12, 30, 1.5),
    ]
    .concat();
    let clean = confocal_points(grid(16), &scene, 1.0);
    let per_point = clean.total() / clean.n_transients() as f64;
    let truth: Vec<((usize, usize), usize)> = [(4, 4, 10), (11, 9, 22), (7, 12, 30)]
        .iter()
        .flat_map(|&(x, y, z)| {
            (0..3).flat_map(move |dx| (0..3).map(move |dy| ((x + dx - 1, y + dy - 1), z)))
        })
        .collect();
    let depth_err = |v: &Volume| -> f64 {
        let e: usize = truth
            .iter()
            .map(|&((ix, iy), iz)| {
                let col = &v.data[(ix * 16 + iy) * 40..(ix * 16 + iy + 1) * 40];
                let at = (0..40).max_by(|&a, &b| col[a].total_cmp(&col[b])).unwrap();
                at.abs_diff(iz)
            })
            .sum();
        e as f64 / truth.len() as f64
    };
    let (mut e_tv, mut e_fbp) = (0.0, 0.0);
    for seed in 0..3 {
        let mut cap = clean.clone();
        let s = (3.0 / per_point) as f32;
        cap.data.iter_mut().for_each(|v| *v *= s);
        let sensor = SensorModel {
            jitter: None,
            bias: 0.005,
            poisson: true,
            seed: 40 + seed,
        };
        sensor.apply_expected(&mut cap);
        let counts = sensor.sample_counts(&cap);
        let fbp = reconstruct(&counts, Method::Fbp, &params(), &|_, _| {}).unwrap();
        let p = ReconParams {
            bias: 0.005,
            tv_lambda: 0.02,
            iterations: 80,
            ..params()
        };
        let tv = reconstruct(&counts, Method::PoissonTv, &p, &|_, _| {}).unwrap();
        let (a, b) = (depth_err(&tv), depth_err(&fbp));
        eprintln!("seed {seed}: mean depth error Poisson-TV {a:.2} voxels, FBP {b:.2} voxels");
        e_tv += a / 3.0;
        e_fbp += b / 3.0;
    }
    eprintln!("mean over seeds: Poisson-TV {e_tv:.2}, FBP {e_fbp:.2} voxels");
    assert!(e_tv < 1.0, "Poisson-TV depth error {e_tv} voxels");
    assert!(
        e_tv < 0.5 * e_fbp,
        "Poisson-TV {e_tv} vs FBP {e_fbp} voxels"
    );
}
