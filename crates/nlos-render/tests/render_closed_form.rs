//! Closed-form checks of Eq. S13–S15 on small Lambertian patches in front of the wall,
//! for both integrators, plus the direct return and the term toggles.
//!
//! A patch of area A at depth z, parallel to the wall, seen confocally from s with the
//! patch centre at lateral offset x (r² = x² + z²): all four cosines of Eq. S15 equal z/r,
//! so τ integrates to Γ(s) (ρ/π) A (z/r)⁴ / r⁴ = Γ(s) (ρ/π) A z⁴ / r⁸ at path 2r
//! (x = 0: Γ ρ/π A / z⁴ at t = 2z/c). Non-confocal (l ≠ s):
//! Γ(s) (ρ/π) A z⁴ / (|l−p|⁴ |p−s|⁴) at path |l−p| + |p−s|. A patch tilted by α about an
//! axis through its centre, seen from s straight ahead: Γ (ρ/π) A cos²α / z⁴.

use glam::DVec3;
use nlos_core::{CaptureMode, PathTiming, SensorModel, TimeAxis};
use nlos_render::*;
use std::f64::consts::PI;

use nlos_testkit::render::*;

/// Independent reference: Eq. S13 integrated over a (parallel or tilted) Lambertian square
/// by a fine midpoint rule, no occlusion.
fn reference(c: DVec3, n: DVec3, a: f64, l: DVec3, s: DVec3, m: usize) -> f64 {
    let tris = square(c, n, a);
    // The same (f32) corners as the render uses.
    let p0 = tris[0][0].as_dvec3();
    let eu = tris[0][1].as_dvec3() - p0;
    let ev = tris[1][2].as_dvec3() - p0;
    let nn = eu.cross(ev).normalize();
    let da = eu.cross(ev).length() / (m * m) as f64;
    let mut sum = 0.0;
    for i in 0..m {
        for j in 0..m {
            let p = p0 + eu * ((i as f64 + 0.5) / m as f64) + ev * ((j as f64 + 0.5) / m as f64);
            let (dl, ds) = (l - p, s - p);
            let nf = if nn.dot(dl) > 0.0 { nn } else { -nn };
            // g = (ω_p→l·n_p)(ω_l→p·n_l)(ω_s→p·n_s)(ω_p→s·n_p)/(|l−p|²|p−s|²)
            let g = nf.dot(dl.normalize())
                * (-dl.normalize()).dot(DVec3::Z)
                * (-ds.normalize()).dot(DVec3::Z)
                * nf.dot(ds.normalize())
                / (dl.length_squared() * ds.length_squared());
            sum += RHO / PI * g * da;
        }
    }
    gamma_geo_at(s) * sum
}

fn mean_bin(x: &[f32]) -> f64 {
    let t: f64 = x.iter().map(|&v| v as f64).sum();
    x.iter()
        .enumerate()
        .map(|(i, &v)| (i as f64 + 0.5) * v as f64)
        .sum::<f64>()
        / t
}

fn argmax(x: &[f32]) -> usize {
    x.iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, _)| i)
        .unwrap_or(0)
}

#[test]
fn confocal_patch_on_axis_matches_eq_s13_closed_form() {
    // Eq. S13/S15: Γ(s) ρ/π A / z⁴ at t = 2z/c.
    let (z, a) = (0.5f64, 0.01);
    let s = DVec3::ZERO;
    let expect = gamma_geo_at(s) * RHO / PI * a * a / z.powi(4);
    for method in [det(), mc(20_000)] {
        let j = job(
            lambert(square(DVec3::new(0.0, 0.0, z), DVec3::Z, a)),
            CaptureMode::Confocal,
            &[s],
            &[s],
            axis_at(2.0 * z),
            method,
        );
        let out = render(&j, &quiet).expect("render");
        let total = out.transient.total();
        assert_eq!(
            argmax(out.transient.transient(0)),
            500,
            "peak bin of t = 2z/c"
        );
        match method {
            Method::Deterministic { .. } | Method::Hierarchical { .. } => {
                assert!(
                    rel(total, expect) < 5e-3,
                    "deterministic {total} vs closed form {expect}"
                );
                // Tighter, against the exact finite-patch integral.
                let r = reference(DVec3::new(0.0, 0.0, z), DVec3::Z, a, s, s, 400);
                assert!(
                    rel(total, r) < 2e-4,
                    "deterministic {total} vs quadrature {r}"
                );
            }
            Method::MonteCarlo { .. } => {
                let se = out.total_std_error.as_ref().expect("se")[0];
                let r = reference(DVec3::new(0.0, 0.0, z), DVec3::Z, a, s, s, 400);
                assert!(
                    (total - r).abs() < 3.0 * se + 1e-6 * r,
                    "MC {total} ± {se} vs {r}"
                );
                assert!(rel(total, expect) < 5e-3);
            }
        }
        eprintln!(
            "on-axis {:?}: {total:.6e} vs closed form {expect:.6e} ({:+.4} %)",
            method,
            100.0 * (total / expect - 1.0)
        );
    }
}

#[test]
fn confocal_patch_at_lateral_offset_follows_z4_over_r8() {
    // Eq. S15 with all four cosines z/r: Γ ρ/π A z⁴ / r⁸ at path 2r.
    let (z, a, x) = (0.5f64, 0.01, 0.3);
    let c = DVec3::new(x, 0.0, z);
    let s = DVec3::ZERO;
    let r = c.length();
    let expect = gamma_geo_at(s) * RHO / PI * a * a * z.powi(4) / r.powi(8);
    for method in [det(), mc(20_000)] {
        let j = job(
            lambert(square(c, DVec3::Z, a)),
            CaptureMode::Confocal,
            &[s],
            &[s],
            axis_at(2.0 * r),
            method,
        );
        let out = render(&j, &quiet).expect("render");
        let total = out.transient.total();
        assert!(rel(total, expect) < 5e-3, "{method:?}: {total} vs {expect}");
        // The patch spans ~8.6 bins of path here: its mean arrival is at 2r (bin 500.3).
        let m = mean_bin(out.transient.transient(0));
        assert!((m - 500.3).abs() < 0.3, "mean arrival bin {m}");
        let q = reference(c, DVec3::Z, a, s, s, 400);
        if let Some(se) = out.total_std_error.as_ref() {
            assert!(
                (total - q).abs() < 3.0 * se[0] + 1e-6 * q,
                "MC {total} ± {} vs {q}",
                se[0]
            );
        } else {
            assert!(rel(total, q) < 5e-4, "det {total} vs quadrature {q}");
        }
        eprintln!(
            "offset {method:?}: {total:.6e} vs {expect:.6e} ({:+.4} %)",
            100.0 * (total / expect - 1.0)
        );
    }
}

#[test]
fn non_confocal_patch_follows_the_product_form() {
    // Eq. S15 with l ≠ s: Γ(s) ρ/π A z⁴ / (|l−p|⁴ |p−s|⁴) at |l−p| + |p−s|.
    let (z, a) = (0.5f64, 0.01);
    let c = DVec3::new(0.05, -0.02, z);
    let l = DVec3::new(-0.25, 0.1, 0.0);
    let s = DVec3::new(0.2, 0.05, 0.0);
    let (dl, ds) = ((c - l).length(), (c - s).length());
    let expect = gamma_geo_at(s) * RHO / PI * a * a * z.powi(4) / (dl.powi(4) * ds.powi(4));
    for method in [det(), mc(20_000)] {
        let j = job(
            lambert(square(c, DVec3::Z, a)),
            CaptureMode::SingleLaser,
            &[l],
            &[s],
            axis_at(dl + ds),
            method,
        );
        let out = render(&j, &quiet).expect("render");
        let total = out.transient.total();
        assert!(rel(total, expect) < 5e-3, "{method:?}: {total} vs {expect}");
        let peak = argmax(out.transient.transient(0));
        assert!((499..=501).contains(&peak), "peak {peak}");
        let q = reference(c, DVec3::Z, a, l, s, 400);
        if let Some(se) = out.total_std_error.as_ref() {
            assert!(
                (total - q).abs() < 3.0 * se[0] + 1e-6 * q,
                "MC {total} ± {} vs {q}",
                se[0]
            );
        } else {
            assert!(rel(total, q) < 5e-4);
        }
        eprintln!(
            "non-confocal {method:?}: {total:.6e} vs {expect:.6e} ({:+.4} %)",
            100.0 * (total / expect - 1.0)
        );
    }
}

#[test]
fn tilted_patch_scales_by_its_cosines() {
    // Tilt α about y: (ω_p→l·n_p)(ω_p→s·n_p) = cos²α, wall cosines 1: Γ ρ/π A cos²α / z⁴.
    let (z, a) = (0.5f64, 0.01);
    let alpha = 50f64.to_radians();
    let n = DVec3::new(alpha.sin(), 0.0, alpha.cos());
    let c = DVec3::new(0.0, 0.0, z);
    let s = DVec3::ZERO;
    let expect = gamma_geo_at(s) * RHO / PI * a * a * alpha.cos().powi(2) / z.powi(4);
    for method in [det(), mc(20_000)] {
        let j = job(
            lambert(square(c, n, a)),
            CaptureMode::Confocal,
            &[s],
            &[s],
            axis_at(2.0 * z),
            method,
        );
        let out = render(&j, &quiet).expect("render");
        let total = out.transient.total();
        assert!(rel(total, expect) < 5e-3, "{method:?}: {total} vs {expect}");
        let q = reference(c, n, a, s, s, 400);
        if let Some(se) = out.total_std_error.as_ref() {
            assert!(
                (total - q).abs() < 3.0 * se[0] + 1e-6 * q,
                "MC {total} ± {} vs {q}",
                se[0]
            );
        } else {
            assert!(rel(total, q) < 5e-4);
        }
        eprintln!(
            "tilted {method:?}: {total:.6e} vs {expect:.6e} ({:+.4} %)",
            100.0 * (total / expect - 1.0)
        );
    }
}

#[test]
fn large_patch_monte_carlo_is_within_three_sigma_of_the_exact_integral() {
    // A 0.3 m patch: the integrand varies a lot, the MC error is sizeable (Eq. S13).
    let (z, a) = (0.5f64, 0.3);
    let c = DVec3::new(0.1, 0.0, z);
    let s = DVec3::new(-0.1, 0.05, 0.0);
    let q = reference(c, DVec3::Z, a, s, s, 1000);
    let bw = 4.0 * nlos_core::M_PER_PS;
    let time = TimeAxis::new(1500, bw, 0.8, PathTiming::ExcludeDeviceLegs).expect("axis");
    for method in [det(), mc(50_000)] {
        let j = job(
            lambert(square(c, DVec3::Z, a)),
            CaptureMode::Confocal,
            &[s],
            &[s],
            time,
            method,
        );
        let out = render(&j, &quiet).expect("render");
        let total = out.transient.total();
        if let Some(se) = out.total_std_error.as_ref() {
            let se = se[0];
            assert!(
                se > 1e-5 * q && se < 1e-2 * q,
                "implausible standard error {se} for {q}"
            );
            assert!(
                (total - q).abs() < 3.0 * se,
                "MC {total} ± {se} vs {q}: {:.2} σ",
                (total - q) / se
            );
            // The per-bin errors are consistent with the total's.
            let bins = out
                .std_error
                .as_ref()
                .expect("bins")
                .transient(0)
                .iter()
                .filter(|&&v| v > 0.0)
                .count();
            assert!(
                bins > 50,
                "per-bin standard errors over the footprint ({bins})"
            );
            eprintln!(
                "large patch MC: {total:.6e} ± {se:.3e} vs {q:.6e} ({:.2} σ)",
                (total - q) / se
            );
        } else {
            assert!(rel(total, q) < 5e-3, "det {total} vs {q}");
            eprintln!(
                "large patch det: {total:.6e} vs {q:.6e} ({:+.4} %)",
                100.0 * (total / q - 1.0)
            );
        }
    }
}

#[test]
fn device_legs_delay_the_return() {
    // Eq. S13's delta: t = (|l−o| + |p−l| + |s−p| + |d−s|)/c when the axis includes them.
    let (z, a) = (0.5f64, 0.01);
    let s = DVec3::new(0.1, 0.0, 0.0);
    let o = DVec3::new(-0.3, 0.1, 1.2);
    let d = DVec3::new(0.3, 0.0, 1.0);
    let c = DVec3::new(0.1, 0.0, z);
    let path = 2.0 * z + (s - o).length() + (d - s).length();
    let mut t = axis_at(path);
    t.timing = PathTiming::IncludeDeviceLegs;
    let mut j = job(
        lambert(square(c, DVec3::Z, a)),
        CaptureMode::Confocal,
        &[s],
        &[s],
        t,
        det(),
    );
    let out = render(&j, &quiet).expect("render");
    assert_eq!(argmax(out.transient.transient(0)), 500);
    // Toggle off: back to 2z.
    j.settings.terms.device_leg_delays = false;
    j.setup.time.t_start_m = 2.0 * z - 500.3 * t.bin_width_m;
    let out = render(&j, &quiet).expect("render");
    assert_eq!(argmax(out.transient.transient(0)), 500);
}

#[test]
fn term_toggles_replace_their_factor_by_one() {
    // With both falloffs and all cosines off, S15 reduces to v: τ = Γ ρ/π A.
    let (z, a, x) = (0.5f64, 0.01, 0.3);
    let c = DVec3::new(x, 0.0, z);
    let s = DVec3::ZERO;
    let mut j = job(
        lambert(square(c, DVec3::Z, a)),
        CaptureMode::Confocal,
        &[s],
        &[s],
        axis_at(2.0 * c.length()),
        det(),
    );
    let base = render(&j, &quiet).expect("render").transient.total();
    let r = c.length();
    j.settings.terms.falloff_laser = false;
    j.settings.terms.falloff_sensor = false;
    let nofall = render(&j, &quiet).expect("render").transient.total();
    assert!(
        rel(nofall, base * r.powi(4)) < 2e-3,
        "falloff off: {nofall} vs {}",
        base * r.powi(4)
    );
    j.settings.terms.wall_cos_laser = false;
    j.settings.terms.wall_cos_sensor = false;
    j.settings.terms.object_cos_laser = false;
    j.settings.terms.object_cos_sensor = false;
    let bare = render(&j, &quiet).expect("render").transient.total();
    let expect = gamma_geo_at(s) * RHO / PI * a * a;
    assert!(rel(bare, expect) < 1e-4, "all off: {bare} vs {expect}");
    // Γ variation off: Γ at the wall centre (here s = centre, so a shifted s shows it).
    let s2 = DVec3::new(0.4, 0.0, 0.0);
    let mut j2 = job(
        lambert(square(c, DVec3::Z, a)),
        CaptureMode::Confocal,
        &[s2],
        &[s2],
        axis_at(2.0 * (c - s2).length()),
        det(),
    );
    let on = render(&j2, &quiet).expect("render").transient.total();
    j2.settings.terms.gamma_variation = false;
    let off = render(&j2, &quiet).expect("render").transient.total();
    assert!(rel(off / on, gamma_geo_at(DVec3::ZERO) / gamma_geo_at(s2)) < 1e-5);
}

#[test]
fn direct_return_confocal() {
    // Φ = N_o (ρ/π) (ω_l→d·n_l) A_d / |l−d|² at |l−o| + |d−l|.
    let s = DVec3::new(0.1, -0.1, 0.0);
    let o = DVec3::new(-0.3, 0.1, 1.2);
    let d = DVec3::new(0.3, 0.0, 1.0);
    let path = (s - o).length() + (d - s).length();
    let mut j = job(
        lambert(square(DVec3::new(0.0, 0.0, 0.5), DVec3::Z, 0.01)),
        CaptureMode::Confocal,
        &[s],
        &[s],
        axis_at(path),
        det(),
    );
    j.settings.direct = true;
    let out = render(&j, &quiet).expect("render");
    let dir = out.direct.expect("direct");
    let ld = d - s;
    let expect = 1e12 * 0.7 / PI * ld.normalize().dot(DVec3::Z) * 1e-4 / ld.length_squared();
    assert!(
        rel(dir.total(), expect) < 1e-6,
        "{} vs {expect}",
        dir.total()
    );
    // Its own axis counts the device legs and holds the return whatever the scene's
    // window (here the scene's window would have put it at bin 500).
    assert_eq!(dir.time.timing, nlos_core::PathTiming::IncludeDeviceLegs);
    assert_eq!(
        argmax(dir.transient(0)),
        dir.time.bin_coord(path).floor() as usize
    );
    assert!(dir.time.bin_coord(path) > 200.0);
}

#[test]
fn sensor_is_applied_after_the_transient() {
    let s = DVec3::ZERO;
    let mut j = job(
        lambert(square(DVec3::new(0.0, 0.0, 0.5), DVec3::Z, 0.01)),
        CaptureMode::Confocal,
        &[s],
        &[s],
        axis_at(1.0),
        det(),
    );
    j.sensor = SensorModel {
        jitter: Some(nlos_core::JitterModel::gaussian(30.0)),
        bias: 0.5,
        poisson: true,
        seed: 3,
    };
    let out = render(&j, &quiet).expect("render");
    let mut e = out.transient.clone();
    j.sensor.apply_expected(&mut e);
    assert_eq!(e.data, out.expected.data);
    assert!(out.counts.is_some());
}
