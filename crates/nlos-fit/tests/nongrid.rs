//! Issue 20 item 4: confocal scans off the grid at grid speed ([`nlos_fit::gridding`]).
//! A concentric-circle scan and a grid scan of the same closed-form object (Eq. S22 with
//! the confocal 1/r⁴ falloff) reconstruct to the same volume; the gridded backprojection
//! is the exact Voronoi-weighted sum up to the light-cone path's own approximation; a
//! grid on the lattice is gridded to the grid path's bits; the gridded Ψ of Poisson-TV is
//! an exact adjoint pair and agrees with the exact Operator.

#![allow(clippy::unwrap_used)]

use nlos_core::{rng, Capture, CaptureMode, DVec3, PathTiming, ScanPoints, TimeAxis};
use nlos_fit::{
    correlation, frame, gridding, reconstruct, BpAlgorithm, ConfocalOperator, Falloff,
    GriddedOperator, Gridding, LinearModel, Method, Operator, Projection, PsiAlgorithm,
    ReconParams, Volume, VolumeBox, WallFrame,
};
use rand::RngExt;
use std::f64::consts::TAU;

const BOX: VolumeBox = VolumeBox {
    min: [-0.3, -0.3, 0.25],
    max: [0.3, 0.3, 0.75],
};
const DIMS: [usize; 3] = [32, 32, 32];
/// The lateral voxel pitch of BOX at DIMS.
const BOX_VOXEL: f64 = 0.6 / 32.0;

fn time() -> TimeAxis {
    TimeAxis::from_ps(384, 16.0, 0.0, PathTiming::ExcludeDeviceLegs)
}

/// A 32 × 32 grid over 0.6 m, and 32 rings × 32 points out to 0.3 m (ring k at
/// 0.3·k/32, as `nlos render`'s `circles` pattern): the same number of points, the
/// density of the rings ∝ 1/r.
fn grid() -> ScanPoints {
    ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.6, 0.6], [32, 32])
}

fn circles(rings: usize, per: usize, radius: f64) -> ScanPoints {
    let mut p = Vec::new();
    for k in 1..=rings {
        let r = radius * k as f64 / rings as f64;
        for j in 0..per {
            let a = TAU * j as f64 / per as f64;
            p.push(DVec3::new(r * a.cos(), r * a.sin(), 0.0));
        }
    }
    let n = p.len();
    ScanPoints::new(p, vec![DVec3::Z; n], None).unwrap()
}

/// Two 10 cm patches of 5 × 5 point scatterers: one at 0.35 m, one at 0.55 m.
fn object() -> Vec<DVec3> {
    let mut pts = Vec::new();
    for (c, z) in [([-0.08, 0.05], 0.35), ([0.1, -0.08], 0.55)] {
        for i in 0..5 {
            for j in 0..5 {
                let (x, y) = (
                    c[0] + 0.025 * (i as f64 - 2.0),
                    c[1] + 0.025 * (j as f64 - 2.0),
                );
                pts.push(DVec3::new(x, y, z));
            }
        }
    }
    pts
}

/// The closed-form confocal transients of the scatterers: 1/r⁴ at path 2r, split
/// linearly between the bracketing bin centres (Eq. S22).
fn capture(wall: ScanPoints, targets: &[DVec3]) -> Capture {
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
        for &p in targets {
            let r = (p - s).length();
            let b = t.bin_coord(2.0 * r) - 0.5;
            let i = b.floor() as usize;
            let fr = b - i as f64;
            assert!(i + 1 < row.len(), "the window must hold every path");
            let v = 1e-2 / r.powi(4);
            row[i] += (v * (1.0 - fr)) as f32;
            row[i + 1] += (v * fr) as f32;
        }
    }
    cap
}

fn assert_same_bits(a: &[f32], b: &[f32], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let diff: Vec<usize> = (0..a.len())
        .filter(|&i| a[i].to_bits() != b[i].to_bits())
        .collect();
    assert!(
        diff.is_empty(),
        "{what}: {} of {} voxels differ, first {} ({} vs {})",
        diff.len(),
        a.len(),
        diff[0],
        a[diff[0]],
        b[diff[0]]
    );
}

fn params(bp: BpAlgorithm) -> ReconParams {
    ReconParams {
        volume: Some(BOX),
        resolution: DIMS,
        backprojection: bp,
        ..ReconParams::default()
    }
}

fn front(v: &Volume) -> Vec<f32> {
    v.mip(Projection::Front).data
}

/// Depth index of the brightest voxel in the columns under a patch centre (±1 column).
fn patch_depth(v: &Volume, c: [f64; 2]) -> usize {
    let [nx, ny, nz] = v.dims;
    let col = |a: usize, x: f64| {
        let (lo, hi) = (v.bbox.min[a], v.bbox.max[a]);
        (((x - lo) / (hi - lo) * v.dims[a] as f64) as usize).min(v.dims[a] - 1)
    };
    let (cx, cy) = (col(0, c[0]), col(1, c[1]));
    let mut best = (f32::MIN, 0);
    for ix in cx.saturating_sub(1)..=(cx + 1).min(nx - 1) {
        for iy in cy.saturating_sub(1)..=(cy + 1).min(ny - 1) {
            for iz in 0..nz {
                let a = v.data[(ix * ny + iy) * nz + iz];
                if a > best.0 {
                    best = (a, iz);
                }
            }
        }
    }
    best.1
}

#[test]
fn concentric_backprojection_agrees_with_the_grid_backprojection_of_the_same_object() {
    let obj = object();
    let g = capture(grid(), &obj);
    let c = capture(circles(32, 32, 0.3), &obj);
    for method in [Method::Bp, Method::Fbp] {
        let on_grid = reconstruct(&g, method, &params(BpAlgorithm::Auto), &|_, _| {}).unwrap();
        let fast = reconstruct(&c, method, &params(BpAlgorithm::Auto), &|_, _| {}).unwrap();
        let gridded = reconstruct(&c, method, &params(BpAlgorithm::Gridded), &|_, _| {}).unwrap();
        assert_same_bits(&fast.data, &gridded.data, "auto takes the gridded path");
        let unweighted = reconstruct(&c, method, &params(BpAlgorithm::Exact), &|_, _| {}).unwrap();
        let ncc = correlation(&fast.data, &on_grid.data);
        let mip = correlation(&front(&fast), &front(&on_grid));
        let ncc_unweighted = correlation(&unweighted.data, &on_grid.data);
        println!(
            "{}: NCC concentric (gridded) vs grid {ncc:.4}, front MIPs {mip:.4}; exact unweighted vs grid {ncc_unweighted:.4}",
            method.name()
        );
        // Measured (volumes / front MIPs): bp 0.9983 / 0.9992, fbp 0.9969 / 0.9993; the
        // unweighted exact sum 0.90 / 0.84 (the rings' density ∝ 1/r weights the centre).
        let bound = if method == Method::Bp { 0.995 } else { 0.98 };
        assert!(ncc > bound, "{}: NCC {ncc} ≤ {bound}", method.name());
        assert!(
            mip > bound,
            "{}: front-MIP NCC {mip} ≤ {bound}",
            method.name()
        );
        assert!(
            ncc > ncc_unweighted,
            "{}: density weights must help",
            method.name()
        );
        for (centre, z) in [([-0.08, 0.05], 0.35), ([0.1, -0.08], 0.55)] {
            let (a, b) = (patch_depth(&fast, centre), patch_depth(&on_grid, centre));
            let want = ((z - BOX.min[2]) / (BOX.max[2] - BOX.min[2]) * DIMS[2] as f64) as usize;
            assert!(
                a.abs_diff(b) <= 1 && a.abs_diff(want) <= 1,
                "{}: patch at {z} m: depth index {a} (concentric) vs {b} (grid), true {want}",
                method.name()
            );
        }
    }
}

#[test]
fn gridded_backprojection_matches_the_exact_voronoi_weighted_sum() {
    let c = capture(circles(32, 32, 0.3), &object());
    let frame = WallFrame::from_capture(&c).unwrap();
    let xy = gridding::confocal_points(&c, &frame).unwrap();
    let lattice = Gridding::new(&xy, &BOX, BOX_VOXEL).unwrap();
    // Each ring's Voronoi weights against its annulus 2π·r·Δr (Δr the ring spacing):
    // the raster (p/4) resolves the rings from the third on; the outer ring also takes
    // the clip band beyond the scan ([`gridding::VORONOI_CLIP`]).
    let dr = 0.3 / 32.0;
    let mut worst: f64 = 0.0;
    for ring in 3..32 {
        let sum: f64 = lattice.cell_weight[(ring - 1) * 32..ring * 32].iter().sum();
        let want = TAU * (dr * ring as f64) * dr / lattice.pitch.powi(2);
        worst = worst.max((sum / want - 1.0).abs());
    }
    let outer: f64 = lattice.cell_weight[31 * 32..].iter().sum();
    let outer_want = TAU * 0.3 * dr / lattice.pitch.powi(2);
    println!(
        "lattice {} × {}, pitch {:.4} m; rings 3..31 worst {worst:.4} off their annuli, outer ring {:.2}×",
        lattice.n, lattice.n, lattice.pitch, outer / outer_want
    );
    assert!(
        worst < 0.08,
        "a ring's Voronoi weights are {worst} off its annulus"
    );
    let mut weighted = c.clone();
    for (k, row) in weighted.data.chunks_mut(c.time.bins).enumerate() {
        row.iter_mut()
            .for_each(|v| *v *= lattice.cell_weight[k] as f32);
    }
    let fast = reconstruct(&c, Method::Bp, &params(BpAlgorithm::Gridded), &|_, _| {}).unwrap();
    let slow = reconstruct(
        &weighted,
        Method::Bp,
        &params(BpAlgorithm::Exact),
        &|_, _| {},
    )
    .unwrap();
    let ncc = correlation(&fast.data, &slow.data);
    // The grid's own light-cone vs exact backprojection is corr 0.985 (synthetic.rs);
    // measured here 0.9989.
    println!("gridded vs exact Voronoi-weighted backprojection: NCC {ncc:.4}");
    assert!(ncc > 0.985, "NCC {ncc}");
}

#[test]
fn a_grid_on_the_lattice_is_resampled_to_itself() {
    // Weights 1, each point on its node: the lattice cube is the grid path's cube, bit
    // for bit. (The volumes then differ only where the light-cone kernel's rounding of
    // i²+j² pitches to v-cells meets a tie: the lattice's pitch comes out 1e-17 m apart
    // from the grid's own.)
    let g = capture(grid(), &object());
    let frame = WallFrame::from_capture(&g).unwrap();
    let lattice = Gridding::new(
        &gridding::confocal_points(&g, &frame).unwrap(),
        &BOX,
        BOX_VOXEL,
    )
    .unwrap();
    assert!(lattice.cell_weight.iter().all(|&c| c == 1.0));
    let (bin_m, m) = (g.time.bin_width_m * 3.0, 128);
    let cube = frame::confocal_cube(&g, &frame, [0, g.time.bins], bin_m, m, "test").unwrap();
    assert_eq!((lattice.n, lattice.x0), (cube.n, cube.x0));
    assert!((lattice.pitch - cube.pitch).abs() < 1e-12);
    let rows = frame::confocal_rows(&g, &frame, [0, g.time.bins], bin_m, m, "test").unwrap();
    let spread = lattice.spread(&rows, m, Some(&lattice.cell_weight));
    assert_same_bits(&spread, &cube.data, "lattice cube");
    for method in [Method::Bp, Method::Fbp] {
        let lc = reconstruct(&g, method, &params(BpAlgorithm::LightCone), &|_, _| {}).unwrap();
        let gr = reconstruct(&g, method, &params(BpAlgorithm::Gridded), &|_, _| {}).unwrap();
        let ncc = correlation(&lc.data, &gr.data);
        println!(
            "{}: grid through the lattice vs the grid path: NCC {ncc:.6}",
            method.name()
        );
        assert!(ncc > 0.999, "{}: NCC {ncc}", method.name());
    }
}

/// A concentric scan on a time axis from path 0, its lattice, the gridded Ψ and the exact
/// Ψ on the lattice's voxels (columns under the nodes, depth centres (t + ½)·bin/2).
fn gridded_pair(m: usize, lo: usize) -> (Capture, GriddedOperator, Operator) {
    let wall = circles(16, 16, 0.25);
    let time = TimeAxis::from_ps(m, 16.0, 0.0, PathTiming::ExcludeDeviceLegs);
    let cap = Capture::zeros(
        CaptureMode::Confocal,
        DVec3::ZERO,
        DVec3::ZERO,
        wall.clone(),
        wall,
        time,
    )
    .unwrap();
    let frame = WallFrame::from_capture(&cap).unwrap();
    let cover = VolumeBox {
        min: [-0.25, -0.25, 0.0],
        max: [0.25, 0.25, 1.0],
    };
    let lattice = Gridding::new(
        &gridding::confocal_points(&cap, &frame).unwrap(),
        &cover,
        f64::INFINITY,
    )
    .unwrap();
    let (n, x0, p, bin) = (lattice.n, lattice.x0, lattice.pitch, time.bin_width_m);
    let conf = ConfocalOperator::new(n, m, [x0, p, bin], [lo, m]).unwrap();
    let bbox = VolumeBox {
        min: [x0 - p / 2.0, x0 - p / 2.0, 0.0],
        max: [
            x0 + (n as f64 - 0.5) * p,
            x0 + (n as f64 - 0.5) * p,
            m as f64 * bin / 2.0,
        ],
    };
    let exact = Operator::with_frame(
        &cap,
        frame,
        [n, n, m],
        bbox,
        Falloff::InverseSquare,
        None,
        [lo, m],
    )
    .unwrap();
    (cap, GriddedOperator::new(conf, lattice).unwrap(), exact)
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| x as f64 * y as f64).sum()
}

#[test]
fn gridded_psi_is_an_exact_adjoint_pair() {
    let (_, op, _) = gridded_pair(64, 16);
    let mut r = rng::stream(3, 0x6D1D, 0);
    let x: Vec<f32> = (0..op.n_voxels()).map(|_| r.random::<f32>()).collect();
    let y: Vec<f32> = (0..op.n_measurements())
        .map(|_| r.random::<f32>() - 0.5)
        .collect();
    let (px, pty) = (op.forward(&x), op.adjoint(&y));
    let (lhs, rhs) = (dot(&px, &y), dot(&x, &pty));
    let scale = dot(&px, &px).sqrt() * dot(&y, &y).sqrt();
    println!("<Ψx,y> {lhs:e}, <x,Ψᵀy> {rhs:e}, scale {scale:e}");
    assert!(scale > 0.0);
    assert!(
        (lhs - rhs).abs() <= 1e-5 * scale,
        "{lhs:e} vs {rhs:e} (scale {scale:e})"
    );
}

#[test]
fn gridded_psi_agrees_with_the_exact_operator_at_the_scan_points() {
    // A blob (σ = 3 bins in depth, 1.4 lattice pitches laterally) at depth sample 80 of
    // 128: the light-cone Ψ alone is 3.6 % off there on a grid (tests/confocal_op.rs);
    // the bilinear interpolation between nodes adds the rest. Measured 7.6 %.
    let (m, lo) = (128, 32);
    let (_, op, exact) = gridded_pair(m, lo);
    let [n, _, _] = op.dims();
    let c = (n as f64 - 1.0) / 2.0;
    let mut f = vec![0.0f32; op.n_voxels()];
    for ix in 0..n {
        for iy in 0..n {
            for t in lo..m {
                let d = ((ix as f64 - c + 0.7).powi(2) + (iy as f64 - c - 0.4).powi(2)) / 4.0
                    + (t as f64 - 80.0).powi(2) / 18.0;
                f[(ix * n + iy) * m + t] = (-d).exp() as f32;
            }
        }
    }
    let quick = op.forward(&f);
    let slow = exact.forward(&f);
    // Bins past the last 8 are an edge convention of the exact operator (confocal_op.rs).
    let keep = |i: &usize| i % m < m - 8;
    let num: f64 = (0..quick.len())
        .filter(keep)
        .map(|i| ((quick[i] - slow[i]) as f64).powi(2))
        .sum();
    let den: f64 = (0..quick.len())
        .filter(keep)
        .map(|i| (slow[i] as f64).powi(2))
        .sum();
    let rel = (num / den).sqrt();
    println!("gridded Ψ vs exact Ψ at the scan points: relative L2 {rel:.4}");
    assert!(den > 0.0 && rel < 0.1, "relative L2 {rel}");
}

#[test]
fn concentric_poisson_tv_agrees_with_the_grid_poisson_tv_of_the_same_object() {
    let obj = object();
    let g = capture(grid(), &obj);
    let c = capture(circles(32, 32, 0.3), &obj);
    let p = |psi| ReconParams {
        volume: Some(BOX),
        resolution: [16, 16, 16],
        iterations: 30,
        psi,
        ..ReconParams::default()
    };
    let on_grid = reconstruct(&g, Method::PoissonTv, &p(PsiAlgorithm::Auto), &|_, _| {}).unwrap();
    let auto = reconstruct(&c, Method::PoissonTv, &p(PsiAlgorithm::Auto), &|_, _| {}).unwrap();
    let gridded =
        reconstruct(&c, Method::PoissonTv, &p(PsiAlgorithm::Gridded), &|_, _| {}).unwrap();
    assert_same_bits(&auto.data, &gridded.data, "auto takes the gridded Ψ");
    let ncc = correlation(&gridded.data, &on_grid.data);
    let mip = correlation(&front(&gridded), &front(&on_grid));
    // Measured 0.936 / 0.932 (both unconverged after 30 iterations).
    println!("poisson-tv: NCC concentric vs grid {ncc:.4}, front MIPs {mip:.4}");
    assert!(ncc > 0.9 && mip > 0.9, "NCC {ncc}, front MIP {mip}");
    for (centre, _) in [([-0.08, 0.05], 0.35), ([0.1, -0.08], 0.55)] {
        let (a, b) = (patch_depth(&gridded, centre), patch_depth(&on_grid, centre));
        assert!(a.abs_diff(b) <= 1, "patch at {centre:?}: depth {a} vs {b}");
    }
}
