//! The onset bin (#20 item 3): where the path length is stationary — a patch facing the
//! scan point — a piece's path length is not linear over it, and depositing it as if it
//! were moved energy out of the onset bin (18 % low, the next bin 1.5–2 % high). Checked
//! per bin against an independent integration: for a square of side a facing a confocal
//! scan point at depth d, Eq. S13 (four cosines d/R, 1/R⁴ with R² = d² + r²) is radially
//! symmetric, so the energy with round-trip path in [L₁, L₂] is the 1D integral
//! ∫ Γ (ρ/π) d⁴/R⁸ θ(r) r dr over r(L) = √((L/2)² − d²), θ(r) the angle of the circle of
//! radius r inside the square (2π up to a/2, 2π − 8 acos(a/2r) up to a/√2), by composite
//! Simpson. The deterministic integrator (the exact one; what the hierarchical one does
//! not cluster goes through the same subdivision) at the scene defaults and at a fine
//! solid angle. The clusters' own per-bin error is the hierarchical approximation
//! (#20 item 2), not checked here.

use glam::DVec3;
use nlos_core::{CaptureMode, PathTiming, TimeAxis};
use nlos_render::scene::{DEFAULT_MAX_FOOTPRINT_BINS, DEFAULT_MAX_SOLID_ANGLE_SR};
use nlos_render::*;
use nlos_testkit::render::*;
use std::f64::consts::PI;

/// The reference energy of every bin of `time` (Γ = 1) for the square of side `a` at
/// depth `d`, facing the confocal point at the origin.
fn reference_bins(d: f64, a: f64, time: &TimeAxis) -> Vec<f64> {
    let h = 0.5 * a;
    let f = |r: f64| {
        let theta = if r <= h {
            2.0 * PI
        } else if r <= h * 2f64.sqrt() {
            2.0 * PI - 8.0 * (h / r).acos()
        } else {
            0.0
        };
        let r2 = d * d + r * r;
        RHO / PI * d.powi(4) / r2.powi(4) * theta * r
    };
    let simpson = |lo: f64, hi: f64| {
        if hi <= lo {
            return 0.0;
        }
        let n = 2000;
        let dx = (hi - lo) / n as f64;
        let mut s = f(lo) + f(hi);
        for i in 1..n {
            s += f(lo + i as f64 * dx) * if i % 2 == 1 { 4.0 } else { 2.0 };
        }
        s * dx / 3.0
    };
    let r_of = |path: f64| ((0.25 * path * path) - d * d).max(0.0).sqrt();
    (0..time.bins)
        .map(|i| {
            let l1 = time.t_start_m + i as f64 * time.bin_width_m;
            let l2 = l1 + time.bin_width_m;
            let (r1, r2) = (r_of(l1), r_of(l2));
            // Split at the square's half-side, where θ has a kink.
            if r1 < h && h < r2 {
                simpson(r1, h) + simpson(h, r2)
            } else {
                simpson(r1, r2)
            }
        })
        .collect()
}

/// 400 bins of 4 ps with the round trip 2d at fraction `frac` of bin 100.
fn onset_axis(d: f64, frac: f64) -> TimeAxis {
    let bw = 4.0 * nlos_core::M_PER_PS;
    TimeAxis::new(
        400,
        bw,
        2.0 * d - (100.0 + frac) * bw,
        PathTiming::ExcludeDeviceLegs,
    )
    .expect("axis")
}

#[test]
fn the_onset_bin_of_a_facing_patch_matches_an_independent_integration() {
    let a = 0.1;
    let default_det = Method::Deterministic {
        max_solid_angle_sr: DEFAULT_MAX_SOLID_ANGLE_SR,
        max_footprint_bins: DEFAULT_MAX_FOOTPRINT_BINS,
    };
    let mut worst_all = 0.0f64;
    // Depths placing the onset at several fractions of a 4 ps bin.
    for (d, frac) in [(0.5, 0.3), (0.43, 0.05), (0.61, 0.8)] {
        let time = onset_axis(d, frac);
        let reference = reference_bins(d, a, &time);
        let peak = reference.iter().cloned().fold(0.0, f64::max);
        for (name, method) in [
            ("deterministic (defaults)", default_det),
            ("deterministic (1e-5 sr)", det()),
        ] {
            let mut j = job(
                lambert(square(DVec3::new(0.0, 0.0, d), DVec3::Z, a)),
                CaptureMode::Confocal,
                &[DVec3::ZERO],
                &[DVec3::ZERO],
                time,
                method,
            );
            j.gamma = Gamma::Map(vec![1.0]);
            let out = render(&j, &quiet).expect("render");
            let got = out.transient.transient(0);
            let mut worst = (0.0f64, 0usize);
            for (i, (&g, &r)) in got.iter().zip(&reference).enumerate() {
                if r > 1e-2 * peak {
                    let e = (f64::from(g) / r - 1.0).abs();
                    if e > worst.0 {
                        worst = (e, i);
                    }
                }
            }
            eprintln!(
                "d = {d} (onset at {frac} of bin 100), {name}: onset bin {:+.3} %, next {:+.3} %, \
                 worst {:.3} % at bin {}",
                100.0 * (f64::from(got[100]) / reference[100] - 1.0),
                100.0 * (f64::from(got[101]) / reference[101] - 1.0),
                100.0 * worst.0,
                worst.1
            );
            assert!(
                reference[100] > 0.0 && reference[99] == 0.0,
                "the onset is bin 100"
            );
            worst_all = worst_all.max(worst.0);
            assert!(
                worst.0 < 0.01,
                "d = {d}, {name}: bin {} off by {:.3} %",
                worst.1,
                100.0 * worst.0
            );
        }
    }
    eprintln!("worst bin over all cases: {:.3} %", 100.0 * worst_all);
}

#[test]
fn clusters_facing_the_scan_point_deposit_at_their_mean_path() {
    // The same facing square as 40 × 40 cells: the hierarchical integrator accepts
    // clusters around the stationary point, whose time kernel must carry the path's
    // curvature (mean path(c) + ½ tr(H C)). What is not clustered is subdivided at the
    // deterministic defaults (0.5-bin footprint), so the error left is the clusters'.
    let (a, d, frac) = (0.1, 0.5, 0.3);
    let time = onset_axis(d, frac);
    let reference = reference_bins(d, a, &time);
    let method = Method::Hierarchical {
        cluster_solid_angle_sr: nlos_render::scene::DEFAULT_CLUSTER_SOLID_ANGLE_SR,
        cluster_footprint_bins: nlos_render::scene::DEFAULT_CLUSTER_FOOTPRINT_BINS,
        max_solid_angle_sr: DEFAULT_MAX_SOLID_ANGLE_SR,
        max_footprint_bins: DEFAULT_MAX_FOOTPRINT_BINS,
    };
    let mut j = job(
        lambert(tessellated_square(DVec3::new(0.0, 0.0, d), DVec3::Z, a, 40)),
        CaptureMode::Confocal,
        &[DVec3::ZERO],
        &[DVec3::ZERO],
        time,
        method,
    );
    j.gamma = Gamma::Map(vec![1.0]);
    let out = render(&j, &quiet).expect("render");
    assert!(
        out.stats.paths < 3200,
        "clusters were accepted: {} elements",
        out.stats.paths
    );
    let got = out.transient.transient(0);
    let e = |i: usize| f64::from(got[i]) / reference[i] - 1.0;
    let total: f64 = got.iter().map(|&v| f64::from(v)).sum();
    let rtotal: f64 = reference.iter().sum();
    eprintln!(
        "tessellated, hierarchical: {} elements; bins 100..104: {:+.3} %, {:+.3} %, {:+.3} %, \
         {:+.3} %; total {:+.4} %",
        out.stats.paths,
        100.0 * e(100),
        100.0 * e(101),
        100.0 * e(102),
        100.0 * e(103),
        100.0 * (total / rtotal - 1.0)
    );
    // Before the curvature term the onset bin was +3.54 % (bins 101..104: −1.17, +0.63,
    // +1.90 %); the clusters' symmetric kernel still misshapes the next bins by up to
    // 1.6 % (the hierarchical approximation, #20 item 2).
    assert!(e(100).abs() < 0.01, "onset bin: {:+.3} %", 100.0 * e(100));
    for i in 101..104 {
        assert!(e(i).abs() < 0.02, "bin {i}: {:+.3} %", 100.0 * e(i));
    }
    assert!((total / rtotal - 1.0).abs() < 1e-3);
}
