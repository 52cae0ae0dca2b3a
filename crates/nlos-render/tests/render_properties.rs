//! Properties of the Eq. S13 integrators: visibility v (Eq. S15) with an occluder,
//! reciprocity, energy bookkeeping, no temporal aliasing, determinism, inter-reflection.

use glam::{DVec3, Vec3};
use nlos_core::{CaptureMode, PathTiming, TimeAxis};
use nlos_render::*;

use nlos_testkit::render::*;

/// Sum of bins whose centres lie within ±`half` metres of path `t`.
fn window_sum(cap: &nlos_core::Capture, k: usize, t: f64, half: f64) -> f64 {
    let ax = cap.time;
    cap.transient(k)
        .iter()
        .enumerate()
        .filter(|(i, _)| (ax.bin_centre_m(*i) - t).abs() < half)
        .map(|(_, &v)| v as f64)
        .sum()
}

#[test]
fn occluder_over_half_the_patch_removes_half_the_signal() {
    // v(p; l, s) of Eq. S15: an opaque half-plane at z/2 whose edge projects from s onto
    // the patch's centre line hides exactly half of a patch symmetric about that line.
    let z = 0.5f64;
    let s = DVec3::ZERO;
    let mut g = lambert(square(DVec3::new(0.0, 0.0, z), DVec3::Z, 0.1));
    let bare_job = job(
        g.clone(),
        CaptureMode::Confocal,
        &[s],
        &[s],
        axis_at(2.0 * z),
        det(),
    );
    // The occluder: x ∈ [−0.3, 0], y ∈ [−0.3, 0.3] at z/2, black (it only blocks).
    let h = 0.5 * z;
    let o = |x: f32, y: f32| Vec3::new(x, y, h as f32);
    g.push_mesh(
        [
            [o(-0.3, -0.3), o(0.0, -0.3), o(0.0, 0.3)],
            [o(-0.3, -0.3), o(0.0, 0.3), o(-0.3, 0.3)],
        ],
        Material::Lambertian { albedo: 0.0 },
        Role::Hidden,
    );
    let mut occ_job = bare_job.clone();
    occ_job.geometry = g;
    occ_job.setup.time =
        TimeAxis::new(1000, 0.002, 0.8, PathTiming::ExcludeDeviceLegs).expect("axis");
    let mut bare = bare_job.clone();
    bare.setup.time = occ_job.setup.time;
    for method in [det(), mc(200_000)] {
        bare.settings.method = method;
        occ_job.settings.method = method;
        let a = render(&bare, &quiet).expect("render");
        let b = render(&occ_job, &quiet).expect("render");
        let (ta, tb) = (
            a.transient.total(),
            window_sum(&b.transient, 0, 2.0 * z, 0.1),
        );
        let ratio = tb / ta;
        eprintln!("half occluder {method:?}: ratio {ratio:.5}");
        if let Some(se) = b.total_std_error.as_ref() {
            // The occluder's own return is outside the window; the patch part has its own noise.
            let sa = a.total_std_error.as_ref().expect("se")[0];
            let sigma = ratio * ((se[0] / tb).powi(2) + (sa / ta).powi(2)).sqrt();
            assert!(
                (ratio - 0.5).abs() < 4.0 * sigma + 2e-3,
                "MC ratio {ratio} ± {sigma}"
            );
        } else {
            assert!((ratio - 0.5).abs() < 5e-3, "deterministic ratio {ratio}");
        }
        // With visibility off the occluder hides nothing.
        let mut nov = occ_job.clone();
        nov.settings.terms.visibility = false;
        let c = render(&nov, &quiet).expect("render");
        let tc = window_sum(&c.transient, 0, 2.0 * z, 0.1);
        let r2 = tc / ta;
        // MC: both renders carry their own noise (most samples land on the black occluder).
        let tol = match (c.total_std_error.as_ref(), a.total_std_error.as_ref()) {
            (Some(sc), Some(sa)) => {
                4.0 * r2 * ((sc[0] / tc).powi(2) + (sa[0] / ta).powi(2)).sqrt() + 1e-3
            }
            _ => 1e-3,
        };
        assert!(
            (r2 - 1.0).abs() < tol,
            "visibility off: {r2} (tolerance {tol})"
        );
    }
}

#[test]
fn reciprocity_swapping_laser_and_sensor_leaves_s13_unchanged() {
    // Eq. S13 with Γ fixed: f and g are symmetric in (l, s) for reciprocal BRDFs.
    let mut g = lambert(square(
        DVec3::new(0.05, 0.0, 0.6),
        DVec3::new(0.2, -0.1, 1.0),
        0.3,
    ));
    g.push_mesh(
        square(
            DVec3::new(-0.1, 0.1, 0.35),
            DVec3::new(-0.3, 0.2, 1.0),
            0.12,
        ),
        Material::Phong {
            kd: 0.4,
            ks: 0.5,
            exponent: 20.0,
        },
        Role::Hidden,
    );
    g.push_mesh(
        square(DVec3::new(0.2, -0.1, 0.45), DVec3::new(0.0, 0.5, 1.0), 0.1),
        Material::Retroreflective {
            kd: 0.2,
            ks: 0.6,
            exponent: 8.0,
        },
        Role::Hidden,
    );
    let a = DVec3::new(-0.3, 0.2, 0.0);
    let b = DVec3::new(0.35, -0.15, 0.0);
    let time = TimeAxis::new(800, 0.003, 0.4, PathTiming::ExcludeDeviceLegs).expect("axis");
    for method in [det(), mc(20_000)] {
        let mut ab = job(
            g.clone(),
            CaptureMode::SingleLaser,
            &[a],
            &[b],
            time,
            method,
        );
        ab.gamma = Gamma::Map(vec![2.5]);
        let mut ba = ab.clone();
        ba.setup.lasers = points(&[b]);
        ba.setup.sensors = points(&[a]);
        let x = render(&ab, &quiet).expect("render").transient;
        let y = render(&ba, &quiet).expect("render").transient;
        assert!(x.total() > 0.0);
        match method {
            Method::Deterministic { .. } | Method::Hierarchical { .. } => {
                let max = x.data.iter().fold(0.0f32, |m, &v| m.max(v));
                for (i, (p, q)) in x.data.iter().zip(&y.data).enumerate() {
                    assert!((p - q).abs() <= 1e-5 * max, "bin {i}: {p} vs {q}");
                }
                eprintln!(
                    "reciprocity det: totals {:.8e} {:.8e}",
                    x.total(),
                    y.total()
                );
            }
            Method::MonteCarlo { .. } => {
                let ra = render(&ab, &quiet)
                    .expect("render")
                    .total_std_error
                    .expect("se")[0];
                let rb = render(&ba, &quiet)
                    .expect("render")
                    .total_std_error
                    .expect("se")[0];
                let z = (x.total() - y.total()) / (ra * ra + rb * rb).sqrt();
                eprintln!(
                    "reciprocity MC: {:.6e} vs {:.6e} ({z:.2} σ)",
                    x.total(),
                    y.total()
                );
                assert!(z.abs() < 4.0);
            }
        }
    }
}

#[test]
fn energy_bookkeeping_binned_plus_out_of_window_is_total() {
    let g = lambert(square(
        DVec3::new(0.1, 0.0, 0.5),
        DVec3::new(0.3, 0.0, 1.0),
        0.4,
    ));
    let s = [DVec3::new(-0.2, 0.0, 0.0), DVec3::new(0.2, 0.1, 0.0)];
    let wide = TimeAxis::new(2000, 0.002, 0.0, PathTiming::ExcludeDeviceLegs).expect("axis");
    for method in [det(), mc(5_000)] {
        let j = job(g.clone(), CaptureMode::Confocal, &s, &s, wide, method);
        let full = render(&j, &quiet).expect("render");
        assert_eq!(full.stats.energy_out_of_window, 0.0);
        let total = full.stats.energy_binned;
        assert!(rel(full.transient.total(), total) < 1e-6);
        // A window that cuts through the middle of the returns.
        let mut cut = j.clone();
        let mid = full
            .transient
            .transient(0)
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| i)
            .unwrap_or(0);
        cut.setup.time = TimeAxis::new(
            40,
            0.002,
            wide.bin_centre_m(mid) - 0.03,
            PathTiming::ExcludeDeviceLegs,
        )
        .expect("axis");
        let part = render(&cut, &quiet).expect("render");
        let st = &part.stats;
        assert!(
            st.energy_before_window > 0.0 && st.energy_after_window > 0.0 && st.energy_binned > 0.0,
            "{st:?}"
        );
        assert!(
            rel(st.energy_binned + st.energy_out_of_window, total) < 1e-9,
            "{} + {} vs {total}",
            st.energy_binned,
            st.energy_out_of_window
        );
        assert!(rel(part.transient.total(), st.energy_binned) < 1e-6);
        eprintln!(
            "energy {method:?}: binned {:.6e} + out {:.6e} = total {:.6e}",
            st.energy_binned, st.energy_out_of_window, total
        );
    }
}

#[test]
fn flat_tilted_plane_gives_a_smooth_transient_not_a_comb() {
    // A large plane tilted 40° covers hundreds of bins; each piece is spread over its
    // footprint, so neighbouring bins differ little (a nearest-bin splat would comb).
    let n = DVec3::new(40f64.to_radians().sin(), 0.0, 40f64.to_radians().cos());
    let g = lambert(square(DVec3::new(0.0, 0.0, 0.8), n, 0.8));
    let s = DVec3::ZERO;
    let time = TimeAxis::from_ps(2048, 4.0, 0.0, PathTiming::ExcludeDeviceLegs);
    // Coarse pieces (4-bin footprints) make the test sensitive to the splat.
    let coarse = Method::Deterministic {
        max_solid_angle_sr: 1e-2,
        max_footprint_bins: 4.0,
    };
    for method in [coarse, mc(400_000)] {
        let j = job(g.clone(), CaptureMode::Confocal, &[s], &[s], time, method);
        let out = render(&j, &quiet).expect("render");
        let x: Vec<f64> = out
            .transient
            .transient(0)
            .iter()
            .map(|&v| v as f64)
            .collect();
        let nz: Vec<usize> = (0..x.len()).filter(|&i| x[i] > 0.0).collect();
        let (lo, hi) = (nz[0] + 8, nz[nz.len() - 1] - 8);
        assert!(hi > lo + 200, "support {lo}..{hi}");
        let se: Option<Vec<f64>> = out
            .std_error
            .as_ref()
            .map(|c| c.transient(0).iter().map(|&v| v as f64).collect());
        // Deviation of every bin from its neighbours' mean: relative (deterministic) or in
        // standard errors (MC). The patch's corners make a few genuine kinks, so the
        // deterministic check is on the 95th percentile; a comb fails it everywhere.
        let mut dev: Vec<f64> = (lo..hi)
            .map(|i| {
                let local = (x[i - 1] + x[i + 1]) * 0.5;
                match &se {
                    Some(e) => {
                        (x[i] - local).abs()
                            / (e[i].powi(2) + 0.25 * (e[i - 1].powi(2) + e[i + 1].powi(2))).sqrt()
                    }
                    None => (x[i] - local).abs() / local,
                }
            })
            .collect();
        dev.sort_by(f64::total_cmp);
        let (p95, worst) = (dev[dev.len() * 95 / 100], dev[dev.len() - 1]);
        eprintln!(
            "smoothness {method:?}: deviation from the neighbours' mean p95 {p95:.5}, max {worst:.4} (relative / σ)"
        );
        if se.is_some() {
            assert!(worst < 6.0, "MC comb: {worst} σ");
        } else {
            assert!(p95 < 0.01 && worst < 0.05, "comb: p95 {p95}, max {worst}");
        }
    }
    // Fine pieces: smooth to a fraction of a percent.
    let fine = Method::Deterministic {
        max_solid_angle_sr: 1e-4,
        max_footprint_bins: 0.5,
    };
    let out = render(
        &job(g, CaptureMode::Confocal, &[s], &[s], time, fine),
        &quiet,
    )
    .expect("render");
    let x: Vec<f64> = out
        .transient
        .transient(0)
        .iter()
        .map(|&v| v as f64)
        .collect();
    let nz: Vec<usize> = (0..x.len()).filter(|&i| x[i] > 0.0).collect();
    let mut dev: Vec<f64> = (nz[0] + 8..nz[nz.len() - 1] - 8)
        .map(|i| (x[i] - 0.5 * (x[i - 1] + x[i + 1])).abs() / x[i])
        .collect();
    dev.sort_by(f64::total_cmp);
    let p95 = dev[dev.len() * 95 / 100];
    eprintln!("smoothness fine deterministic: p95 {p95:.6}");
    assert!(p95 < 1e-3, "fine comb {p95}");
}

#[test]
fn same_seed_same_bits_at_1_2_and_n_threads() {
    same_bits_at_any_thread_count(&RenderOptions::default());
}

#[test]
fn stratified_sampling_same_bits_at_any_thread_count() {
    same_bits_at_any_thread_count(&RenderOptions {
        sampling: Sampling::Stratified,
        ..Default::default()
    });
}

fn same_bits_at_any_thread_count(opts: &RenderOptions) {
    let (g, s) = two_squares_and_a_row(6);
    let time = TimeAxis::new(600, 0.003, 0.3, PathTiming::ExcludeDeviceLegs).expect("axis");
    for method in [
        det(),
        Method::MonteCarlo {
            samples_per_point: 3000,
            max_bounces: 4,
        },
    ] {
        let mut j = job(g.clone(), CaptureMode::Confocal, &s, &s, time, method);
        j.settings.terms.interreflection = matches!(method, Method::MonteCarlo { .. });
        j.sensor.poisson = true;
        j.settings.threads = 1;
        let a = render_with(&j, opts, &quiet).expect("render");
        assert!(a.transient.total() > 0.0);
        // 1, 2 and N threads: 3 (uneven split of 6 points) and 8 (more than the points).
        for threads in [2, 3, 8] {
            j.settings.threads = threads;
            let b = render_with(&j, opts, &quiet).expect("render");
            assert_eq!(a.transient.data, b.transient.data, "{threads} threads");
            assert_eq!(
                a.counts.as_ref().map(|c| &c.data),
                b.counts.as_ref().map(|c| &c.data)
            );
            assert_eq!(
                a.stats.energy_binned.to_bits(),
                b.stats.energy_binned.to_bits()
            );
            if let (Some(x), Some(y)) = (&a.std_error, &b.std_error) {
                assert_eq!(x.data, y.data);
                assert_eq!(
                    a.three_bounce.as_ref().map(|c| &c.data),
                    b.three_bounce.as_ref().map(|c| &c.data)
                );
            }
        }
        // Another seed changes Monte Carlo output.
        if matches!(method, Method::MonteCarlo { .. }) {
            j.settings.seed += 1;
            let c = render_with(&j, opts, &quiet).expect("render");
            assert_ne!(a.transient.data, c.transient.data);
        }
    }
}

#[test]
fn progress_reports_every_scan_point() {
    use std::sync::atomic::{AtomicU64, Ordering};
    let s: Vec<DVec3> = (0..5)
        .map(|i| DVec3::new(0.1 * i as f64, 0.0, 0.0))
        .collect();
    let j = job(
        lambert(square(DVec3::new(0.0, 0.0, 0.5), DVec3::Z, 0.1)),
        CaptureMode::Confocal,
        &s,
        &s,
        axis_at(1.0),
        det(),
    );
    let max = AtomicU64::new(0);
    let calls = AtomicU64::new(0);
    let cb = |d: u64, t: u64| {
        assert_eq!(t, 5);
        max.fetch_max(d, Ordering::Relaxed);
        calls.fetch_add(1, Ordering::Relaxed);
    };
    render(&j, &cb).expect("render");
    assert_eq!(max.load(Ordering::Relaxed), 5);
    assert_eq!(calls.load(Ordering::Relaxed), 6);
}

#[test]
fn interreflection_adds_light_and_keeps_the_single_bounce_part() {
    // Two facing plates: light reaches s via p1 → p2 only with interreflection (MC).
    let mut g = lambert(square(
        DVec3::new(-0.15, 0.0, 0.5),
        DVec3::new(1.0, 0.0, -1.0),
        0.25,
    ));
    g.push_mesh(
        square(
            DVec3::new(0.15, 0.0, 0.5),
            DVec3::new(-1.0, 0.0, -1.0),
            0.25,
        ),
        Material::Lambertian { albedo: 0.9 },
        Role::Hidden,
    );
    let s = [DVec3::ZERO];
    let time = TimeAxis::new(1000, 0.003, 0.5, PathTiming::ExcludeDeviceLegs).expect("axis");
    let mut j = job(
        g,
        CaptureMode::Confocal,
        &s,
        &s,
        time,
        Method::MonteCarlo {
            samples_per_point: 50_000,
            max_bounces: 4,
        },
    );
    let single = render(&j, &quiet).expect("render");
    assert!(single.three_bounce.is_none());
    j.settings.terms.interreflection = true;
    let multi = render(&j, &quiet).expect("render");
    let three = multi.three_bounce.as_ref().expect("three-bounce part");
    // The single-bounce part agrees with the single-bounce render (other samples: the
    // continuation consumes random numbers).
    let se1 = single.total_std_error.as_ref().expect("se")[0];
    let z1 = (three.total() - single.transient.total()) / (se1 * 2f64.sqrt());
    assert!(
        z1.abs() < 4.0,
        "{} vs {} ({z1:.2} σ)",
        three.total(),
        single.transient.total()
    );
    let extra = multi.transient.total() - three.total();
    let se = multi.total_std_error.as_ref().expect("se")[0];
    eprintln!(
        "interreflection: single {:.4e}, higher-order {:.4e} ± {se:.2e}",
        three.total(),
        extra
    );
    assert!(extra > 5.0 * se, "higher-order light {extra} ± {se}");
    // Higher-order paths are longer: their mean arrival is later.
    let mean = |c: &[f32]| -> f64 {
        c.iter()
            .enumerate()
            .map(|(i, &v)| i as f64 * v as f64)
            .sum::<f64>()
            / c.iter().map(|&v| v as f64).sum::<f64>()
    };
    let diff: Vec<f32> = multi
        .transient
        .data
        .iter()
        .zip(&three.data)
        .map(|(a, b)| a - b)
        .collect();
    assert!(mean(&diff) > mean(&three.data));
    // Deterministic + interreflection is refused.
    j.settings.method = det();
    assert!(matches!(render(&j, &quiet), Err(RenderError::Settings(_))));
}
