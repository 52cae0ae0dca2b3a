//! The real captures of ../shared/data through LCT and f-k (skipped, with the reason, when
//! the folder is absent; required under CI). Known geometry: in data_s_u.mat the "S" is
//! the nearest object (~0.58 m from the wall, the "U" behind it at ~1.0 m); the
//! resolution chart stands 40 cm from the wall; the checkerboard at ~0.46–0.50 m.

#![allow(clippy::unwrap_used)]

use nlos_fit::{correlation, reconstruct, Method, Projection, ReconParams, Volume, VolumeBox};
use nlos_testkit::data::shared_data_file;

fn params(half: f64, z: [f64; 2], bins: [usize; 2]) -> ReconParams {
    ReconParams {
        volume: Some(VolumeBox {
            min: [-half, -half, z[0]],
            max: [half, half, z[1]],
        }),
        resolution: [64, 64, 64],
        bin_range: Some(bins),
        ..ReconParams::default()
    }
}

/// Depth (m) of the brightest voxel.
fn peak_depth(v: &Volume) -> f64 {
    let ([_, _, iz], _) = v.argmax();
    v.centre(2, iz)
}

fn lct_and_fk(rel: &str, p: &ReconParams, onsite: bool) -> Option<(Volume, Volume)> {
    let path = shared_data_file(rel)?;
    let cap = if onsite {
        nlos_io::import::load_onsite(&path)
    } else {
        nlos_io::import::load_lct(&path)
    }
    .unwrap();
    let lct = reconstruct(&cap, Method::Lct, p, &|_, _| {}).unwrap();
    let fk = reconstruct(&cap, Method::Fk, p, &|_, _| {}).unwrap();
    Some((lct, fk))
}

#[test]
fn s_u_lct_and_fk_agree_and_find_the_s_at_its_depth() {
    let Some((lct, fk)) = lct_and_fk(
        "lct/data_s_u.mat",
        &params(0.35, [0.36, 1.2], [600, 2048]),
        false,
    ) else {
        return;
    };
    let zf = peak_depth(&fk);
    eprintln!(
        "s_u: f-k peak depth {zf:.3} m, LCT peak depth {:.3} m",
        peak_depth(&lct)
    );
    assert!((0.5..0.7).contains(&zf), "f-k peak at {zf} m");
    let (a, b) = (lct.mip(Projection::Front), fk.mip(Projection::Front));
    let c = correlation(&a.data, &b.data);
    eprintln!("s_u: LCT vs f-k front-MIP correlation {c:.3}");
    assert!(c > 0.6, "front MIPs disagree: r = {c}");
}

#[test]
fn resolution_chart_is_found_40_cm_from_the_wall() {
    let Some((lct, fk)) = lct_and_fk(
        "lct/data_resolution_chart_40cm.mat",
        &params(0.2, [0.36, 0.6], [600, 1200]),
        false,
    ) else {
        return;
    };
    for (name, v) in [("lct", &lct), ("fk", &fk)] {
        let z = peak_depth(v);
        eprintln!("chart: {name} peak depth {z:.3} m");
        assert!((0.37..0.44).contains(&z), "{name} peak at {z} m");
    }
}

#[test]
fn checkerboard_lct_and_fk_agree() {
    let Some((lct, fk)) = lct_and_fk(
        "onsite/checkerboard_grid.mat",
        &params(0.508, [0.3, 1.5], [400, 2560]),
        true,
    ) else {
        return;
    };
    let (zl, zf) = (peak_depth(&lct), peak_depth(&fk));
    eprintln!("checkerboard: peak depth lct {zl:.3} m, f-k {zf:.3} m");
    assert!((0.4..0.6).contains(&zl) && (0.4..0.6).contains(&zf));
    let c = correlation(
        &lct.mip(Projection::Front).data,
        &fk.mip(Projection::Front).data,
    );
    eprintln!("checkerboard: LCT vs f-k front-MIP correlation {c:.3}");
    assert!(c > 0.6, "r = {c}");
}
