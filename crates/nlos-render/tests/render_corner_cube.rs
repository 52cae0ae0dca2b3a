//! The corner-cube sheet (`Material::CornerCube`, a physical retroreflector) against its
//! closed form, for every integrator.
//!
//! A retroreflecting sheet returns the light of laser spot l as a beam onto a disk of
//! radius R about l on the wall; a fraction ρ of the power E_p·dA reaching element dA is
//! spread evenly over the disk, so a sensor point s within it collects
//! Γ(s)·ρ/(π R²)·E_p·dA with E_p = cos_p,l·cos_l/|l−p|² (Eq. S13's f·g with the BRDF of
//! the beam; the sensor-side cosines and falloff cancel).
//!
//! For a square of side 2h parallel to the wall at depth z, seen from its foot point l,
//! cos_p,l = cos_l = z/r and the integral of z²/r⁴ over the square is π times the view
//! factor from a differential area to a parallel rectangle (four quadrants of
//! [0, h]², A = h/z): 4·½·[2·A/√(1+A²)·atan(A/√(1+A²))]. So the confocal return falls as
//! 1/z² for a small square (1/z⁴ for a diffuse one), at path 2z.

use glam::DVec3;
use nlos_core::{CaptureMode, TimeAxis};
use nlos_render::*;
use std::f64::consts::PI;

use nlos_testkit::render::*;

const R_BEAM: f64 = 0.02;

fn corner_cube(tris: Vec<[glam::Vec3; 3]>) -> Geometry {
    let mut g = Geometry::default();
    g.push_mesh(
        tris,
        Material::CornerCube {
            albedo: RHO,
            beam_radius_m: R_BEAM,
        },
        Role::Hidden,
    );
    g
}

/// ∫ over the square [−h, h]² at depth z of z²/r⁴ dA, by the view factor of a
/// differential area to a parallel rectangle (independent of the renderer).
fn square_integral(h: f64, z: f64) -> f64 {
    let a = h / z;
    let q = (1.0 + a * a).sqrt();
    // π·F for one quadrant [0,h]²: ½[A/√(1+A²)·atan(A/√(1+A²)) + (the same, A ↔ B)].
    let quadrant = 0.5 * (2.0 * a / q * (a / q).atan());
    4.0 * quadrant
}

fn methods() -> [Method; 3] {
    [
        det(),
        Method::Hierarchical {
            cluster_solid_angle_sr: 1e-2,
            cluster_footprint_bins: 128.0,
            max_solid_angle_sr: 1e-5,
            max_footprint_bins: 0.5,
        },
        mc(40_000),
    ]
}

fn check(method: Method, total: f64, se: Option<f64>, expect: f64, what: &str) {
    match se {
        Some(se) => assert!(
            (total - expect).abs() < 4.0 * se + 1e-6 * expect,
            "{what} {method:?}: MC {total:.6e} ± {se:.2e} vs closed form {expect:.6e}"
        ),
        None => assert!(
            rel(total, expect) < 2e-4,
            "{what} {method:?}: {total:.8e} vs closed form {expect:.8e}"
        ),
    }
}

#[test]
fn confocal_corner_cube_square_matches_its_closed_form_and_falls_as_one_over_r_squared() {
    let s = DVec3::ZERO;
    let h = 0.05;
    for method in methods() {
        let mut totals = Vec::new();
        for z in [0.4f64, 0.8, 1.6] {
            let j = job(
                corner_cube(square(DVec3::new(0.0, 0.0, z), DVec3::Z, 2.0 * h)),
                CaptureMode::Confocal,
                &[s],
                &[s],
                axis_at(2.0 * z),
                method,
            );
            let out = render(&j, &quiet).expect("render");
            let total = out.transient.total();
            let expect = gamma_geo_at(s) * RHO / (PI * R_BEAM * R_BEAM) * square_integral(h, z);
            let se = out.total_std_error.as_ref().map(|e| e[0]);
            check(method, total, se, expect, &format!("z = {z}"));
            // The return starts at path 2z (bin coordinate 500.3 of axis_at).
            let first = out
                .transient
                .transient(0)
                .iter()
                .position(|&v| v > 0.0)
                .expect("a return");
            assert!((499..=500).contains(&first), "onset bin {first}");
            totals.push(total);
            eprintln!(
                "corner cube z = {z} {method:?}: {total:.6e} vs {expect:.6e} ({:+.4} %)",
                100.0 * (total / expect - 1.0)
            );
        }
        // 1/z² up to the square's finite size, which the closed form's ratio carries.
        let want = square_integral(h, 0.4) / square_integral(h, 0.8);
        let got = totals[0] / totals[1];
        assert!(
            (got / want - 1.0).abs() < if method == det() { 2e-4 } else { 0.02 },
            "{method:?}: ratio z=0.4/0.8 {got} vs {want}"
        );
        assert!((want - 4.0).abs() < 0.1, "closed-form ratio {want}");
        // A Lambertian square of the same size falls as 1/z⁴: the ratio is ≈ 16.
        if method == det() {
            let lam = |z: f64| {
                let j = job(
                    lambert(square(DVec3::new(0.0, 0.0, z), DVec3::Z, 2.0 * h)),
                    CaptureMode::Confocal,
                    &[s],
                    &[s],
                    axis_at(2.0 * z),
                    method,
                );
                render(&j, &quiet).expect("render").transient.total()
            };
            let r = lam(0.4) / lam(0.8);
            assert!((r - 16.0).abs() < 0.5, "Lambertian ratio {r}");
        }
    }
}

#[test]
fn a_sensor_point_inside_the_beam_gets_the_confocal_power_and_outside_it_nothing() {
    // Single laser at l; sensor points at 0.5 R (inside) and 2 R (outside) from l.
    let (z, h) = (0.6f64, 0.05);
    let l = DVec3::new(0.05, -0.02, 0.0);
    let inside = l + DVec3::new(0.5 * R_BEAM, 0.0, 0.0);
    let outside = l + DVec3::new(0.0, 2.0 * R_BEAM, 0.0);
    let c = DVec3::new(l.x, l.y, z);
    for method in [det(), mc(40_000)] {
        let j = job(
            corner_cube(square(c, DVec3::Z, 2.0 * h)),
            CaptureMode::SingleLaser,
            &[l],
            &[inside, outside],
            TimeAxis::new(
                1000,
                4.0 * nlos_core::M_PER_PS,
                2.0 * z - 0.2,
                nlos_core::PathTiming::ExcludeDeviceLegs,
            )
            .expect("axis"),
            method,
        );
        let out = render(&j, &quiet).expect("render");
        let t_in: f64 = out
            .transient
            .transient(0)
            .iter()
            .map(|&v| f64::from(v))
            .sum();
        let t_out: f64 = out
            .transient
            .transient(1)
            .iter()
            .map(|&v| f64::from(v))
            .sum();
        // The laser side only: E_p from l, so the square's integral about its foot point l.
        let expect = gamma_geo_at(inside) * RHO / (PI * R_BEAM * R_BEAM) * square_integral(h, z);
        let se = out.total_std_error.as_ref().map(|e| e[0]);
        check(method, t_in, se, expect, "inside the beam");
        assert_eq!(t_out, 0.0, "{method:?}: outside the beam");
    }
}

#[test]
fn brdf_view_dependence_off_makes_the_sheet_lambertian_with_the_same_albedo() {
    let (z, h) = (0.5f64, 0.05);
    let s = DVec3::ZERO;
    let mut j = job(
        corner_cube(square(DVec3::new(0.0, 0.0, z), DVec3::Z, 2.0 * h)),
        CaptureMode::Confocal,
        &[s],
        &[s],
        axis_at(2.0 * z),
        det(),
    );
    j.settings.terms.brdf_view_dependence = false;
    let off = render(&j, &quiet).expect("render").transient.total();
    let lam = job(
        lambert(square(DVec3::new(0.0, 0.0, z), DVec3::Z, 2.0 * h)),
        CaptureMode::Confocal,
        &[s],
        &[s],
        axis_at(2.0 * z),
        det(),
    );
    let want = render(&lam, &quiet).expect("render").transient.total();
    assert!(rel(off, want) < 1e-9, "{off} vs {want}");
}
