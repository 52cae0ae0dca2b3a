//! The simplified models against the full path terms (Eq. S13–S15, S22, Algorithm 1),
//! and one closed-form test per term toggle of Eq. S13/S15.
//!
//! A patch of area A parallel to the wall at depth z, lateral offset x from s
//! (r² = x² + z²), seen confocally: all four cosines of Eq. S15 are z/r, so τ integrates to
//! Γ ρ/π A z⁴/r⁸ — the on-axis value at distance r, Γ ρ/π A / r⁴, times the cos⁴ factor
//! (z/r)⁴. Tilted by α and seen straight ahead: Γ ρ/π A cos²α / z⁴. Eq. S22 drops the
//! cosines: Γ ρ/π A / r⁴ for any offset and tilt.

use glam::{DVec3, Vec3};
use nlos_core::{CaptureMode, PathTiming, TimeAxis};
use nlos_render::simplified::{self, Algorithm1Options, BinRule, S22Operator};
use nlos_render::*;
use std::f64::consts::PI;

use nlos_testkit::render::{self as common, axis_at, det, rel, RHO};

/// A square of side `a` centred at `c` with unit normal `n` (as two triangles).
fn square(c: DVec3, n: DVec3, a: f64) -> Vec<[Vec3; 3]> {
    square_rot(c, n, a, 0.0)
}

/// `square` turned by `phi` about its normal (edges off the pixel rows of Algorithm 1's
/// maps, whose aligned-edge coverage error would otherwise be systematic).
fn square_rot(c: DVec3, n: DVec3, a: f64, phi: f64) -> Vec<[Vec3; 3]> {
    let n = n.normalize();
    let u = if n.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let u0 = (u - n * u.dot(n)).normalize();
    let v0 = n.cross(u0);
    let (u, v) = (
        u0 * phi.cos() + v0 * phi.sin(),
        v0 * phi.cos() - u0 * phi.sin(),
    );
    let h = 0.5 * a;
    let p = |x: f64, y: f64| (c + u * x + v * y).as_vec3();
    let (p0, p1, p2, p3) = (p(-h, -h), p(h, -h), p(h, h), p(-h, h));
    vec![[p0, p1, p2], [p0, p2, p3]]
}

fn geometry(parts: &[(Vec<[Vec3; 3]>, Material, Role)]) -> Geometry {
    let mut g = Geometry::default();
    for (t, m, r) in parts {
        g.push_mesh(t.clone(), *m, *r);
    }
    g
}

fn lambert(tris: Vec<[Vec3; 3]>) -> Geometry {
    geometry(&[(tris, Material::Lambertian { albedo: RHO }, Role::Hidden)])
}

/// The shared fixture job with Γ = 1 at every sensor point.
fn job(
    geometry: Geometry,
    mode: CaptureMode,
    lasers: &[DVec3],
    sensors: &[DVec3],
    time: TimeAxis,
) -> RenderJob {
    let mut j = common::job(geometry, mode, lasers, sensors, time, det());
    j.gamma = Gamma::Map(vec![1.0; sensors.len()]);
    j
}

fn confocal(geometry: Geometry, s: DVec3, path: f64) -> RenderJob {
    job(geometry, CaptureMode::Confocal, &[s], &[s], axis_at(path))
}

fn total(job: &RenderJob) -> f64 {
    render(job, &|_, _| {}).expect("render").transient.total()
}

fn a1(job: &RenderJob, res: usize) -> nlos_core::Capture {
    simplified::algorithm1(
        job,
        &Algorithm1Options {
            resolution: res,
            bin_rule: BinRule::NearestCentre,
        },
    )
    .expect("algorithm 1")
}

fn mean_bin(x: &[f32]) -> f64 {
    let t: f64 = x.iter().map(|&v| v as f64).sum();
    x.iter()
        .enumerate()
        .map(|(i, &v)| (i as f64 + 0.5) * v as f64)
        .sum::<f64>()
        / t
}

// ---------------------------------------------------------------- Algorithm 1

#[test]
fn algorithm1_tilted_patch_scales_by_the_cosine_factor() {
    // Eq. S13/S15: tilt α: (ω_p→l·n_p)(ω_p→s·n_p) = cos²α, so τ = Γ ρ/π A cos²α / z⁴.
    let (z, a, phi) = (0.5f64, 0.04, 0.37);
    let c = DVec3::new(0.0, 0.0, z);
    let alpha = 50f64.to_radians();
    let flat = confocal(
        lambert(square_rot(c, DVec3::Z, a, phi)),
        DVec3::ZERO,
        2.0 * z,
    );
    let tilted = confocal(
        lambert(square_rot(
            c,
            DVec3::new(alpha.sin(), 0.0, alpha.cos()),
            a,
            phi,
        )),
        DVec3::ZERO,
        2.0 * z,
    );
    let (af, at) = (a1(&flat, 4096).total(), a1(&tilted, 4096).total());
    let (rf, rt) = (total(&flat), total(&tilted));
    let closed = RHO / PI * a * a / z.powi(4);
    let cos2 = alpha.cos().powi(2);
    eprintln!(
        "tilt 50°: A1 ratio {:.5}, full ratio {:.5}, cos² {cos2:.5}; flat: A1 {af:.5e}, full {rf:.5e}, closed {closed:.5e}",
        at / af,
        rt / rf,
    );
    // Algorithm 1 with the S13 weights converges to the exact integral (the full
    // renderer); the 4 cm patch is small enough for the cos² law to 1 %.
    assert!(rel(af, rf) < 1e-2, "A1 {af} vs full {rf}");
    assert!(rel(at, rt) < 1e-2, "A1 {at} vs full {rt}");
    assert!(rel(at / af, cos2) < 1.5e-2, "A1 ratio {}", at / af);
    assert!(rel(rt / rf, cos2) < 1e-2, "full ratio {}", rt / rf);
    assert!(rel(rf, closed) < 1e-2);
}

#[test]
fn algorithm1_lateral_offset_scales_by_cos4() {
    // Eq. S15 with all four cosines z/r: Γ ρ/π A z⁴ / r⁸ = (Γ ρ/π A / r⁴) · cos⁴θ.
    let (z, a, x, phi) = (0.5f64, 0.04, 0.3, 0.37);
    let r = (x * x + z * z).sqrt();
    let off = confocal(
        lambert(square_rot(DVec3::new(x, 0.0, z), DVec3::Z, a, phi)),
        DVec3::ZERO,
        2.0 * r,
    );
    // The same patch on axis at distance r, facing s.
    let on = confocal(
        lambert(square_rot(DVec3::new(0.0, 0.0, r), DVec3::Z, a, phi)),
        DVec3::ZERO,
        2.0 * r,
    );
    let (ao, an) = (a1(&off, 4096).total(), a1(&on, 4096).total());
    let (fo, fnn) = (total(&off), total(&on));
    let cos4 = (z / r).powi(4);
    eprintln!(
        "offset 0.3 m: A1 ratio {:.5}, full ratio {:.5}, cos⁴ {cos4:.5}",
        ao / an,
        fo / fnn
    );
    let closed = RHO / PI * a * a * z.powi(4) / r.powi(8);
    eprintln!("offset: A1 {ao:.5e}, full {fo:.5e}, closed {closed:.5e}");
    assert!(rel(ao / an, cos4) < 1.5e-2, "A1 {} vs {cos4}", ao / an);
    assert!(rel(fo / fnn, cos4) < 5e-3, "full {} vs {cos4}", fo / fnn);
    assert!(rel(ao, fo) < 1e-2 && rel(fo, closed) < 5e-3);
}

#[test]
fn algorithm1_timing_error_is_bounded_by_half_a_bin() {
    // Algorithm 1: t = round(2D/c). Against the exact path 2·z₀/cos θ of a pixel looking
    // at the plane z = z₀ (computed here from the pixel direction alone), the nearest-
    // centre bin is within Δ/2; the literal rule within [0, Δ] (a +Δ/2 mean delay).
    let z0 = 0.5f64;
    let s = DVec3::new(0.05, -0.03, 0.0);
    let j = confocal(
        lambert(square(DVec3::new(0.0, 0.0, z0), DVec3::Z, 0.3)),
        s,
        2.0 * z0,
    );
    let t = j.setup.time;
    let bw = t.bin_width_m;
    for rule in [BinRule::NearestCentre, BinRule::Literal] {
        let opts = Algorithm1Options {
            resolution: 512,
            bin_rule: rule,
        };
        let m = simplified::pixel_maps(&j, 0, &opts).expect("maps");
        let (mut worst_lo, mut worst_hi, mut n, mut mean) = (f64::MAX, f64::MIN, 0usize, 0.0);
        for px in 0..m.depth_m.len() {
            let Some(bin) = m.bin[px] else { continue };
            let dir = m.direction[px];
            let exact_d = z0 / dir.z;
            assert!(
                (m.depth_m[px] - exact_d).abs() < 1e-5,
                "depth {} vs {exact_d}",
                m.depth_m[px]
            );
            let centre = t.bin_centre_m(bin as usize);
            let err = (centre - 2.0 * exact_d) / bw; // in bins
            worst_lo = worst_lo.min(err);
            worst_hi = worst_hi.max(err);
            mean += err;
            n += 1;
        }
        mean /= n as f64;
        eprintln!("{rule:?}: {n} pixels, timing error in [{worst_lo:+.4}, {worst_hi:+.4}] bins, mean {mean:+.4}");
        assert!(n > 1000);
        match rule {
            BinRule::NearestCentre => {
                assert!(worst_lo >= -0.5 - 1e-4 && worst_hi <= 0.5 + 1e-4);
                assert!(worst_hi > 0.45 && worst_lo < -0.45, "the bound is attained");
                assert!(mean.abs() < 0.05);
            }
            BinRule::Literal => {
                assert!(worst_lo >= -1e-4 && worst_hi <= 1.0 + 1e-4);
                assert!((mean - 0.5).abs() < 0.05);
            }
        }
    }
    // The whole transient: its mean arrival agrees with the full renderer's within Δ/2.
    let full = render(&j, &|_, _| {}).expect("render").transient;
    let alg = a1(&j, 1024);
    let (mf, ma) = (mean_bin(full.transient(0)), mean_bin(alg.transient(0)));
    eprintln!("mean arrival: full {mf:.4} bins, Algorithm 1 {ma:.4} bins");
    assert!((mf - ma).abs() < 0.5);
}

#[test]
fn algorithm1_refuses_non_confocal_captures() {
    let j = job(
        lambert(square(DVec3::new(0.0, 0.0, 0.5), DVec3::Z, 0.1)),
        CaptureMode::SingleLaser,
        &[DVec3::ZERO],
        &[DVec3::new(0.1, 0.0, 0.0)],
        axis_at(1.0),
    );
    let Err(e) = simplified::algorithm1(&j, &Algorithm1Options::default()) else {
        panic!("Algorithm 1 accepted a single-laser capture");
    };
    assert!(e.to_string().contains("confocal"), "{e}");
    assert!(simplified::linear_confocal(&j).is_err());
}

// ---------------------------------------------------------------- visibility

#[test]
fn visibility_off_brings_back_exactly_the_unoccluded_signal() {
    // v(p; l, s) of Eq. S13: an occluder between the patch and s removes the patch's
    // signal; with visibility off it is back, bin for bin, as if the occluder were absent.
    let (z, a) = (0.5f64, 0.1);
    let patch = square(DVec3::new(0.0, 0.0, z), DVec3::Z, a);
    let blocker = square(DVec3::new(0.0, 0.0, 0.25), DVec3::Z, 0.2);
    let lam = Material::Lambertian { albedo: RHO };
    let s = DVec3::ZERO;
    // The occluder as a pure blocker (Role::Wall adds no signal of its own).
    let mut occluded = confocal(
        geometry(&[
            (patch.clone(), lam, Role::Hidden),
            (blocker.clone(), lam, Role::Wall),
        ]),
        s,
        2.0 * z,
    );
    let alone = confocal(lambert(patch.clone()), s, 2.0 * z);
    let reference = render(&alone, &|_, _| {}).expect("render").transient;
    let blocked = render(&occluded, &|_, _| {}).expect("render").transient;
    assert!(
        blocked.total() < 1e-9 * reference.total(),
        "fully shadowed: {}",
        blocked.total()
    );
    occluded.settings.terms.visibility = false;
    let back = render(&occluded, &|_, _| {}).expect("render").transient;
    assert_eq!(
        back.data, reference.data,
        "visibility off: exactly the unoccluded signal"
    );
    // Algorithm 1 sees the blocker first: no way to switch its visibility off.
    assert!(a1(&occluded, 256).total() == 0.0);

    // With a hidden (reflecting) occluder: visibility off = patch alone + occluder alone.
    let mut both = confocal(
        geometry(&[
            (patch.clone(), lam, Role::Hidden),
            (blocker.clone(), lam, Role::Hidden),
        ]),
        s,
        2.0 * z,
    );
    both.settings.terms.visibility = false;
    let sum = render(&both, &|_, _| {}).expect("render").transient;
    let occ_alone = render(&confocal(lambert(blocker), s, 2.0 * z), &|_, _| {})
        .expect("render")
        .transient;
    let worst = sum
        .data
        .iter()
        .zip(reference.data.iter().zip(&occ_alone.data))
        .map(|(&x, (&p, &o))| (x as f64 - (p as f64 + o as f64)).abs())
        .fold(0.0, f64::max);
    let peak = reference.data.iter().fold(0.0f32, |m, &v| m.max(v)) as f64;
    eprintln!(
        "visibility off, reflecting occluder: worst bin deviation {:.2e} of the patch peak",
        worst / peak
    );
    assert!(worst < 1e-5 * peak);
}

// ---------------------------------------------------------------- Eq. S22

#[test]
fn s22_mode_equals_the_full_renderer_with_the_named_terms_off() {
    // Eq. S22: g = 1/|p−s|⁴, f view-independent, v = 1, no inter-reflection, no cosines.
    let (z, x) = (0.5f64, 0.3);
    let r = (x * x + z * z).sqrt();
    let phong = Material::Phong {
        kd: RHO,
        ks: 0.5,
        exponent: 20.0,
    };
    let tilt = 30f64.to_radians();
    let patch = square(
        DVec3::new(x, 0.0, z),
        DVec3::new(tilt.sin(), 0.0, tilt.cos()),
        0.02,
    );
    let blocker = square(DVec3::new(x * 0.5, 0.0, 0.25), DVec3::Z, 0.1);
    let lam = Material::Lambertian { albedo: RHO };
    let j = confocal(
        geometry(&[
            (patch.clone(), phong, Role::Hidden),
            (blocker, lam, Role::Wall),
        ]),
        DVec3::ZERO,
        2.0 * r,
    );
    let s22 = simplified::linear_confocal(&j).expect("S22");
    let mut by_hand = j.clone();
    let t = &mut by_hand.settings.terms;
    t.wall_cos_laser = false;
    t.wall_cos_sensor = false;
    t.object_cos_laser = false;
    t.object_cos_sensor = false;
    t.visibility = false;
    t.brdf_view_dependence = false;
    t.interreflection = false;
    let full_off = render(&by_hand, &|_, _| {}).expect("render").transient;
    assert_eq!(s22.data, full_off.data);
    // Closed form of S22 for the (tilted, shadowed, glossy) patch: ρ_d/π A / r⁴.
    let closed = RHO / PI * 0.02 * 0.02 / r.powi(4);
    eprintln!("S22 patch: {:.6e} vs closed form {closed:.6e}", s22.total());
    assert!(rel(s22.total(), closed) < 2e-3);

    // The matrix-free operator agrees with the renderer mode, and its adjoint is exact.
    let op = S22Operator::new(&j, 2e-3).expect("operator");
    let fwd = op.forward(op.job_albedo()).expect("forward");
    let diff: f64 = fwd
        .data
        .iter()
        .zip(&s22.data)
        .map(|(&a, &b)| ((a - b) as f64).powi(2))
        .sum();
    let norm: f64 = s22.data.iter().map(|&b| (b as f64).powi(2)).sum();
    let rl2 = (diff / norm).sqrt();
    eprintln!(
        "S22 operator vs renderer: rel L2 {rl2:.2e}, energy ratio {:.6}",
        fwd.total() / s22.total()
    );
    assert!(rel(fwd.total(), s22.total()) < 1e-3);
    assert!(rl2 < 5e-2);
    let x: Vec<f64> = (0..op.unknowns()).map(|i| 0.3 + 0.4 * i as f64).collect();
    let ax = op.forward(&x).expect("forward");
    let mut y = ax.clone();
    for (i, v) in y.data.iter_mut().enumerate() {
        *v = ((i * 7919) % 13) as f32 / 13.0;
    }
    let aty = op.adjoint(&y).expect("adjoint");
    let lhs: f64 = ax
        .data
        .iter()
        .zip(&y.data)
        .map(|(&a, &b)| a as f64 * b as f64)
        .sum();
    let rhs: f64 = x.iter().zip(&aty).map(|(a, b)| a * b).sum();
    assert!(rel(lhs, rhs) < 1e-5, "<Ψx,y> {lhs} vs <x,Ψᵀy> {rhs}");
}

// ---------------------------------------------------------------- term toggles

/// A small patch parallel to the wall at `c`, laser l and sensor s (non-confocal), so
/// every factor of Eq. S15 is distinct. Returns (on, off) totals for the toggle.
fn toggle_ratio(set: impl Fn(&mut Terms)) -> (f64, f64, DVec3, DVec3, DVec3) {
    let c = DVec3::new(0.05, -0.02, 0.5);
    let l = DVec3::new(-0.25, 0.1, 0.0);
    let s = DVec3::new(0.2, 0.05, 0.0);
    let mut j = job(
        lambert(square(c, DVec3::Z, 0.005)),
        CaptureMode::SingleLaser,
        &[l],
        &[s],
        axis_at((c - l).length() + (c - s).length()),
    );
    let on = total(&j);
    set(&mut j.settings.terms);
    let off = total(&j);
    (on, off, c, l, s)
}

#[test]
fn toggle_wall_cos_laser() {
    // (ω_l→p·n_l) = z/|l−p| → 1: off/on = |l−p|/z.
    let (on, off, c, l, _) = toggle_ratio(|t| t.wall_cos_laser = false);
    assert!(rel(off / on, (c - l).length() / c.z) < 1e-3, "{}", off / on);
}

#[test]
fn toggle_wall_cos_sensor() {
    let (on, off, c, _, s) = toggle_ratio(|t| t.wall_cos_sensor = false);
    assert!(rel(off / on, (c - s).length() / c.z) < 1e-3, "{}", off / on);
}

#[test]
fn toggle_object_cos_laser() {
    // (ω_p→l·n_p) = z/|l−p| for a patch parallel to the wall.
    let (on, off, c, l, _) = toggle_ratio(|t| t.object_cos_laser = false);
    assert!(rel(off / on, (c - l).length() / c.z) < 1e-3, "{}", off / on);
}

#[test]
fn toggle_object_cos_sensor() {
    let (on, off, c, _, s) = toggle_ratio(|t| t.object_cos_sensor = false);
    assert!(rel(off / on, (c - s).length() / c.z) < 1e-3, "{}", off / on);
}

#[test]
fn toggle_falloff_laser() {
    // |l−p|⁻² → 1.
    let (on, off, c, l, _) = toggle_ratio(|t| t.falloff_laser = false);
    assert!(
        rel(off / on, (c - l).length_squared()) < 1e-3,
        "{}",
        off / on
    );
}

#[test]
fn toggle_falloff_sensor() {
    let (on, off, c, _, s) = toggle_ratio(|t| t.falloff_sensor = false);
    assert!(
        rel(off / on, (c - s).length_squared()) < 1e-3,
        "{}",
        off / on
    );
}

#[test]
fn toggle_brdf_view_dependence() {
    // Confocally ω_i = ω_o, so the retroreflective lobe is at its maximum everywhere:
    // f = kd/π + ks (n+2)/(2π); off keeps kd/π. off/on = kd / (kd + ks (n+2)/2).
    let (kd, ks, n) = (0.6, 0.3, 10.0);
    let m = Material::Retroreflective {
        kd,
        ks,
        exponent: n,
    };
    let c = DVec3::new(0.1, 0.0, 0.5);
    let mut j = confocal(
        geometry(&[(square(c, DVec3::Z, 0.02), m, Role::Hidden)]),
        DVec3::ZERO,
        2.0 * c.length(),
    );
    let on = total(&j);
    j.settings.terms.brdf_view_dependence = false;
    let off = total(&j);
    assert!(
        rel(off / on, kd / (kd + ks * (n + 2.0) / 2.0)) < 1e-9,
        "{}",
        off / on
    );
}

#[test]
fn toggle_gamma_variation() {
    // Eq. S14 with Γ(s) off: Γ at the wall centre for every s.
    let s = DVec3::new(0.4, 0.0, 0.0);
    let c = DVec3::new(0.3, 0.0, 0.5);
    let mut j = confocal(
        lambert(square(c, DVec3::Z, 0.01)),
        s,
        2.0 * (c - s).length(),
    );
    j.gamma = Gamma::FromGeometry {
        photons_per_pulse: 1e12,
        detector_area_m2: 1e-4,
        spot_area_m2: 1e-4,
    };
    let on = total(&j);
    j.settings.terms.gamma_variation = false;
    let off = total(&j);
    let d = j.setup.sensor_origin;
    let gamma = |x: DVec3| (d - x).normalize().dot(DVec3::Z) / (d - x).length_squared();
    assert!(
        rel(off / on, gamma(DVec3::ZERO) / gamma(s)) < 1e-6,
        "{}",
        off / on
    );
}

#[test]
fn toggle_device_leg_delays() {
    // Eq. S13's δ(t − (|l−o| + |p−l| + |s−p| + |d−s|)/c): off, the arrival moves earlier by
    // exactly |l−o| + |d−s|, energy unchanged.
    // Off axis, so the footprint spans several bins and its mean is resolved.
    let s = DVec3::new(0.1, 0.0, 0.0);
    let c = DVec3::new(0.3, 0.0, 0.5);
    let mut j = confocal(lambert(square(c, DVec3::Z, 0.01)), s, 2.0 * 0.5);
    let legs = (s - j.setup.laser_origin).length() + (j.setup.sensor_origin - s).length();
    j.setup.time = TimeAxis::new(
        4000,
        j.setup.time.bin_width_m,
        0.8,
        PathTiming::IncludeDeviceLegs,
    )
    .expect("axis");
    let on = render(&j, &|_, _| {}).expect("render").transient;
    j.settings.terms.device_leg_delays = false;
    let off = render(&j, &|_, _| {}).expect("render").transient;
    let shift = (mean_bin(on.transient(0)) - mean_bin(off.transient(0))) * j.setup.time.bin_width_m;
    assert!(
        (shift - legs).abs() < 5e-2 * j.setup.time.bin_width_m,
        "{shift} vs {legs}"
    );
    assert!(rel(on.total(), off.total()) < 1e-6);
}

#[test]
fn toggle_interreflection() {
    // A single flat patch cannot see itself: inter-reflection adds exactly nothing, the
    // transient equals its three-bounce part. The deterministic method refuses the toggle.
    let c = DVec3::new(0.0, 0.0, 0.5);
    let mut j = confocal(lambert(square(c, DVec3::Z, 0.1)), DVec3::ZERO, 1.0);
    j.settings.terms.interreflection = true;
    assert!(render(&j, &|_, _| {}).is_err());
    j.settings.method = Method::MonteCarlo {
        samples_per_point: 4096,
        max_bounces: 3,
    };
    let out = render(&j, &|_, _| {}).expect("render");
    let three = out.three_bounce.expect("three-bounce part");
    assert!(out.transient.total() > 0.0);
    assert_eq!(out.transient.data, three.data);
}
