//! Phasor fields ([`Method::Pf`]): closed-form point targets (confocal, single laser,
//! exhaustive), the fast RSD against the direct phasor-field backprojection, thread-count
//! invariance and the parameter checks. The plane-by-plane RSD against the direct RSD sum
//! is the unit test `phasor::tests::fft_rsd_matches_the_direct_rsd_sum`.

#![allow(clippy::unwrap_used)]

use nlos_core::{Capture, CaptureMode, DVec3, PathTiming, ScanPoints, TimeAxis};
use nlos_fit::{
    correlation, reconstruct, FitError, Method, PfAlgorithm, PhasorParams, ReconParams, Volume,
    VolumeBox,
};

const BOX: VolumeBox = VolumeBox {
    min: [-0.25, -0.25, 0.1],
    max: [0.25, 0.25, 0.5],
};

fn time() -> TimeAxis {
    TimeAxis::from_ps(320, 16.0, 0.0, PathTiming::ExcludeDeviceLegs)
}

/// n × n cell centres over the 0.5 m wall: pitch 0.5/n, on the voxel centres of BOX at
/// n × n laterally.
fn grid(n: usize) -> ScanPoints {
    ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.5, 0.5], [n, n])
}

/// Transients of point reflectors (position, albedo) in closed form: transient k adds
/// albedo/(|l−p|²|p−s|²) at path |l−p| + |p−s|, split linearly between the two bins
/// whose centres bracket it.
fn points(
    mode: CaptureMode,
    lasers: ScanPoints,
    sensors: ScanPoints,
    targets: &[(DVec3, f64)],
) -> Capture {
    timed_points(mode, lasers, sensors, targets, time(), DVec3::ZERO)
}

/// [`points`] on time axis `t` with the device at `origin` (its legs |l−o| + |o−s| are
/// on the path when `t` counts them).
fn timed_points(
    mode: CaptureMode,
    lasers: ScanPoints,
    sensors: ScanPoints,
    targets: &[(DVec3, f64)],
    t: TimeAxis,
    origin: DVec3,
) -> Capture {
    let mut cap = Capture::zeros(mode, origin, origin, lasers, sensors, t).unwrap();
    for k in 0..cap.n_transients() {
        let ((l, _), (s, _)) = cap.pair_points(k);
        let legs = if t.timing.includes_device_legs() {
            (l - origin).length() + (origin - s).length()
        } else {
            0.0
        };
        let row = cap.transient_mut(k);
        for &(p, a) in targets {
            let (rl, rs) = ((p - l).length(), (p - s).length());
            let b = t.bin_coord(legs + rl + rs) - 0.5;
            let i = b.floor() as usize;
            let fr = b - i as f64;
            let v = a / (rl * rl * rs * rs);
            row[i] += (v * (1.0 - fr)) as f32;
            row[i + 1] += (v * fr) as f32;
        }
    }
    cap
}

fn confocal(n: usize, targets: &[(DVec3, f64)]) -> Capture {
    points(CaptureMode::Confocal, grid(n), grid(n), targets)
}

fn one_laser(l: DVec3) -> ScanPoints {
    ScanPoints::new(vec![l], vec![DVec3::Z], None).unwrap()
}

/// Centre of voxel (ix, iy, iz) of BOX at 16 × 16 × 40.
fn voxel(ix: usize, iy: usize, iz: usize) -> DVec3 {
    DVec3::new(
        -0.25 + (ix as f64 + 0.5) / 32.0,
        -0.25 + (iy as f64 + 0.5) / 32.0,
        0.1 + (iz as f64 + 0.5) * 0.01,
    )
}

fn params(algorithm: PfAlgorithm) -> ReconParams {
    ReconParams {
        volume: Some(BOX),
        resolution: [16, 16, 40],
        phasor: PhasorParams {
            algorithm,
            ..PhasorParams::default()
        },
        ..ReconParams::default()
    }
}

fn assert_peak(vol: &Volume, want: [usize; 3], what: &str) {
    let (at, v) = vol.argmax();
    eprintln!("{what}: peak at {at:?} (want {want:?})");
    assert!(v > 0.0, "{what}: empty volume");
    for a in 0..3 {
        assert!(
            at[a].abs_diff(want[a]) <= 1,
            "{what}: peak at {at:?}, want {want:?} ± 1"
        );
    }
}

#[test]
fn a_point_target_is_found_at_its_voxel_confocal_single_laser_and_exhaustive() {
    let target = [(voxel(10, 5, 20), 1.0)];
    let cases = [
        ("confocal", confocal(16, &target)),
        (
            "single laser",
            points(
                CaptureMode::SingleLaser,
                one_laser(DVec3::new(0.1, -0.05, 0.0)),
                grid(16),
                &target,
            ),
        ),
    ];
    for (what, cap) in &cases {
        for alg in [PfAlgorithm::Auto, PfAlgorithm::Rsd, PfAlgorithm::Direct] {
            let vol = reconstruct(cap, Method::Pf, &params(alg), &|_, _| {}).unwrap();
            assert_peak(&vol, [10, 5, 20], &format!("{what} {alg:?}"));
        }
    }
    // Exhaustive (two laser points × the sensor grid): the direct path only.
    let lasers = ScanPoints::new(
        vec![DVec3::new(-0.12, 0.1, 0.0), DVec3::new(0.15, 0.02, 0.0)],
        vec![DVec3::Z; 2],
        None,
    )
    .unwrap();
    let cap = points(CaptureMode::Exhaustive, lasers, grid(16), &target);
    let vol = reconstruct(&cap, Method::Pf, &params(PfAlgorithm::Auto), &|_, _| {}).unwrap();
    assert_peak(&vol, [10, 5, 20], "exhaustive");
    let err = reconstruct(&cap, Method::Pf, &params(PfAlgorithm::Rsd), &|_, _| {}).unwrap_err();
    assert!(matches!(err, FitError::Unsupported { .. }), "{err}");
}

#[test]
fn the_depth_of_a_point_is_pulled_towards_the_wall_by_sigma_squared_over_2z() {
    // On the axis the intensity is ∝ z'^-4 (the RSD weights 1/d², squared) times the
    // envelope e^{−(2Δ)²/σ²}, Δ = z' − z, so its maximum sits at Δ = −σ²/(2z): 4 cycles of
    // λ_v = 4 × 3.125 cm (σ = 8.3 cm) put a point at z = 0.305 m at 0.2936 m (voxel 19 of
    // 1 cm voxels from 0.1 m), 2 cycles (σ = 4.2 cm) at 0.302 m (voxel 20, the true one).
    let cap = confocal(16, &[(voxel(10, 5, 20), 1.0)]);
    for (cycles, iz) in [(4.0, 19), (2.0, 20)] {
        let p = ReconParams {
            phasor: PhasorParams {
                cycles,
                ..PhasorParams::default()
            },
            ..params(PfAlgorithm::Rsd)
        };
        let vol = reconstruct(&cap, Method::Pf, &p, &|_, _| {}).unwrap();
        let sigma = cycles * 4.0 * (0.5 / 16.0) / 6.0;
        let want = 0.305 - sigma * sigma / (2.0 * 0.305);
        let (at, _) = vol.argmax();
        eprintln!("{cycles} cycles: peak at {at:?}, predicted depth {want:.4} m");
        assert_eq!(at, [10, 5, iz], "{cycles} cycles");
        assert_eq!(((want - 0.1) / 0.01).floor() as usize, iz);
    }
}

/// Three small patches at different depths and lateral positions.
fn scene() -> Vec<(DVec3, f64)> {
    let mut t = Vec::new();
    for (c, a) in [
        (voxel(4, 11, 12), 1.0),
        (voxel(11, 4, 22), 0.7),
        (voxel(8, 8, 31), 1.3),
    ] {
        for dx in [-1.0, 0.0, 1.0] {
            for dy in [-1.0, 0.0, 1.0] {
                t.push((c + DVec3::new(dx, dy, 0.0) * 0.012, a));
            }
        }
    }
    t
}

#[test]
fn the_fast_rsd_agrees_with_the_direct_backprojection() {
    // Same capture, same voxels: the two differ only by the direct path's linear
    // interpolation of the filtered transients (step ≤ λ_v/32) and float rounding.
    let caps = [
        ("confocal", confocal(16, &scene())),
        (
            "single laser",
            points(
                CaptureMode::SingleLaser,
                one_laser(DVec3::new(0.02, 0.03, 0.0)),
                grid(16),
                &scene(),
            ),
        ),
    ];
    for (what, cap) in &caps {
        let fast = reconstruct(cap, Method::Pf, &params(PfAlgorithm::Rsd), &|_, _| {}).unwrap();
        let slow = reconstruct(cap, Method::Pf, &params(PfAlgorithm::Direct), &|_, _| {}).unwrap();
        assert_eq!(fast.dims, slow.dims);
        let r = correlation(&fast.data, &slow.data);
        let peak = slow.data.iter().cloned().fold(0.0f32, f32::max);
        let worst = fast
            .data
            .iter()
            .zip(&slow.data)
            .fold(0.0f32, |a, (x, y)| a.max((x - y).abs()));
        eprintln!(
            "{what}: NCC {r:.6}, worst |Δ| {:.2e} of the peak",
            worst / peak
        );
        assert!(r >= 0.999, "{what}: NCC {r}");
        assert!(
            worst <= 0.02 * peak,
            "{what}: worst {worst:e} vs peak {peak:e}"
        );
    }
}

#[test]
fn device_legs_on_the_time_axis_are_removed_per_transient() {
    // The same scene with the legs |l−o| + |o−s| counted (o off-centre, 0.8 m before the
    // wall: up to 0.4 m more path at the grid's corners than at its centre) gives the
    // volume of the wall-to-wall capture: the legs are removed as a phase per transient.
    let plain = confocal(16, &scene());
    let legs = timed_points(
        CaptureMode::Confocal,
        grid(16),
        grid(16),
        &scene(),
        TimeAxis::from_ps(720, 16.0, 0.0, PathTiming::IncludeDeviceLegs),
        DVec3::new(0.1, 0.0, -0.8),
    );
    for alg in [PfAlgorithm::Rsd, PfAlgorithm::Direct] {
        let a = reconstruct(&plain, Method::Pf, &params(alg), &|_, _| {}).unwrap();
        let b = reconstruct(&legs, Method::Pf, &params(alg), &|_, _| {}).unwrap();
        let r = correlation(&a.data, &b.data);
        eprintln!(
            "{alg:?}: NCC {r:.6}, peaks {:?} {:?}",
            a.argmax().0,
            b.argmax().0
        );
        assert!(r >= 0.999, "{alg:?}: NCC {r}");
        assert_eq!(a.argmax().0, b.argmax().0, "{alg:?}");
    }
}

#[test]
fn the_fast_rsd_resamples_onto_a_coarser_box() {
    // 8 × 8 × 20 voxels over BOX: the RSD's native lattice (the 16 × 16 grid) is pooled.
    let cap = confocal(16, &[(voxel(10, 5, 20), 1.0)]);
    let p = ReconParams {
        resolution: [8, 8, 20],
        ..params(PfAlgorithm::Rsd)
    };
    let vol = reconstruct(&cap, Method::Pf, &p, &|_, _| {}).unwrap();
    assert_eq!(vol.dims, [8, 8, 20]);
    assert_peak(&vol, [5, 2, 10], "coarse");
}

#[test]
fn the_same_bits_at_one_and_two_threads() {
    let caps = [
        (confocal(12, &scene()), PfAlgorithm::Rsd),
        (confocal(12, &scene()), PfAlgorithm::Direct),
        (
            points(
                CaptureMode::SingleLaser,
                one_laser(DVec3::new(0.05, 0.0, 0.0)),
                grid(12),
                &scene(),
            ),
            PfAlgorithm::Rsd,
        ),
    ];
    for (cap, alg) in &caps {
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let p = ReconParams {
                    resolution: [12, 12, 24],
                    ..params(*alg)
                };
                reconstruct(cap, Method::Pf, &p, &|_, _| {}).unwrap()
            })
        };
        let (a, b) = (run(1), run(2));
        assert!(a.data.iter().any(|&v| v > 0.0));
        let bits = |v: &Volume| v.data.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&b), "{alg:?}: 1 vs 2 threads differ");
    }
}

#[test]
fn bad_phasor_parameters_are_clear_errors() {
    let cap = confocal(16, &[(voxel(10, 5, 20), 1.0)]);
    let pitch = 0.5 / 16.0;
    let run = |wavelength_m: Option<f64>, cycles: f64| {
        let p = ReconParams {
            phasor: PhasorParams {
                wavelength_m,
                cycles,
                algorithm: PfAlgorithm::Auto,
            },
            ..params(PfAlgorithm::Auto)
        };
        reconstruct(&cap, Method::Pf, &p, &|_, _| {})
    };
    let param = |r: Result<Volume, FitError>, name: &str, says: &str| match r {
        Err(FitError::Param { name: n, why }) => {
            assert_eq!(n, name, "{why}");
            assert!(why.contains(says), "{n}: {why}");
        }
        other => panic!("want a `{name}` error, got {other:?}"),
    };
    param(run(Some(0.0), 4.0), "phasor.wavelength_m", "positive");
    param(run(Some(-0.1), 4.0), "phasor.wavelength_m", "positive");
    param(run(Some(f64::NAN), 4.0), "phasor.wavelength_m", "positive");
    param(run(None, 0.0), "phasor.cycles", "positive");
    param(run(None, -2.0), "phasor.cycles", "positive");
    param(run(None, f64::INFINITY), "phasor.cycles", "positive");
    // Below twice the pitch: refused (the wall would under-sample the virtual wave).
    param(
        run(Some(1.9 * pitch), 4.0),
        "phasor.wavelength_m",
        "twice the scan spacing",
    );
    assert!(run(Some(2.0 * pitch), 4.0).is_ok());
    // A band past the bins' Nyquist frequency: 100 ps bins (3 cm) cannot carry 6 cm.
    let coarse = {
        let mut c = cap.clone();
        c.time = TimeAxis::from_ps(52, 100.0, 0.0, PathTiming::ExcludeDeviceLegs);
        c.data.truncate(c.n_transients() * 52);
        c
    };
    let p = ReconParams {
        phasor: PhasorParams {
            wavelength_m: Some(2.0 * pitch),
            ..PhasorParams::default()
        },
        ..params(PfAlgorithm::Auto)
    };
    param(
        reconstruct(&coarse, Method::Pf, &p, &|_, _| {}),
        "phasor.wavelength_m",
        "twice the bin width",
    );
    // Voxels behind the wall.
    let p = ReconParams {
        volume: Some(VolumeBox {
            min: [-0.25, -0.25, -0.2],
            max: [0.25, 0.25, -0.1],
        }),
        ..params(PfAlgorithm::Auto)
    };
    param(
        reconstruct(&cap, Method::Pf, &p, &|_, _| {}),
        "volume",
        "in front of the wall",
    );
    // The fast RSD on points that are no grid.
    let mut ring = cap.clone();
    ring.sensors.grid = None;
    ring.lasers.grid = None;
    let err = reconstruct(&ring, Method::Pf, &params(PfAlgorithm::Rsd), &|_, _| {}).unwrap_err();
    assert!(
        matches!(err, FitError::Unsupported { .. }) && err.to_string().contains("grid"),
        "{err}"
    );
    // ... which the default (auto) takes the direct way, default λ = 4 × spacing.
    let vol = reconstruct(&ring, Method::Pf, &params(PfAlgorithm::Auto), &|_, _| {}).unwrap();
    assert_peak(&vol, [10, 5, 20], "no grid, auto");
}

#[test]
fn progress_counts_planes_and_columns() {
    let cap = confocal(8, &[(voxel(10, 5, 20), 1.0)]);
    for (alg, total) in [(PfAlgorithm::Rsd, 40u64), (PfAlgorithm::Direct, 256)] {
        let calls = std::sync::Mutex::new(Vec::new());
        let p = params(alg);
        reconstruct(&cap, Method::Pf, &p, &|d, t| {
            calls.lock().unwrap().push((d, t))
        })
        .unwrap();
        let calls = calls.into_inner().unwrap();
        let last = *calls.last().unwrap();
        assert_eq!(last, (1, 1), "{alg:?}");
        let inner: Vec<_> = calls.iter().filter(|c| c.1 == total).collect();
        assert_eq!(inner.len() as u64, total, "{alg:?}: {calls:?}");
        assert!(inner.iter().any(|c| c.0 == total));
    }
}

#[test]
fn recon_params_without_phasor_fields_still_load() {
    let old: ReconParams =
        serde_json::from_str(r#"{"resolution": [8, 8, 8], "lct_snr": 0.5}"#).unwrap();
    assert_eq!(old.phasor, PhasorParams::default());
    let new: ReconParams = serde_json::from_str(
        r#"{"phasor": {"wavelength_m": 0.05, "cycles": 5, "algorithm": "direct"}}"#,
    )
    .unwrap();
    assert_eq!(new.phasor.wavelength_m, Some(0.05));
    assert_eq!(new.phasor.cycles, 5.0);
    assert_eq!(new.phasor.algorithm, PfAlgorithm::Direct);
    assert!(serde_json::from_str::<ReconParams>(r#"{"phasor": {"wavelenght_m": 1}}"#).is_err());
    // Default phasor parameters are not written, so such JSON reads as before.
    let json = serde_json::to_string(&ReconParams::default()).unwrap();
    assert!(!json.contains("phasor"), "{json}");
    let json = serde_json::to_string(&new).unwrap();
    let back: ReconParams = serde_json::from_str(&json).unwrap();
    assert_eq!(back, new);
    assert_eq!(serde_json::to_string(&Method::Pf).unwrap(), r#""pf""#);
    assert_eq!(Method::Pf.name(), "pf");
}
