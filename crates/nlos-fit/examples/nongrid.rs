//! Scans off the grid against a grid scan of the same object: BP/FBP and Poisson-TV's Ψ,
//! the gridded fast paths ([`nlos_fit::gridding`]) against the voxel-by-voxel operator,
//! with CPU seconds of this process (all threads) per step.
//!
//! ```text
//! cargo run --release -p nlos-fit --example nongrid -- GRID.h5 OTHER.h5 [OUT_DIR]
//! ```
//!
//! GRID.h5 and OTHER.h5 are confocal captures of the same scene (e.g. `nlos render` of
//! `scenes/occluder.json` with a 64 × 64 grid and with 64 rings × 64 points, as in
//! BENCHMARKS.md). Every volume uses the same box (the grid's default box) and all bins.
#![allow(clippy::unwrap_used)]

use nlos_core::{clock::process_cpu_seconds, Capture};
use nlos_fit::{
    auto_volume, confocal_op::ConfocalOperator, correlation, gridding, reconstruct,
    reconstruct_with_report, BpAlgorithm, Falloff, GriddedOperator, Gridding, LinearModel, Method,
    Operator, Projection, PsiAlgorithm, ReconParams, Volume, WallFrame,
};
use std::path::Path;

fn cpu() -> f64 {
    process_cpu_seconds().unwrap_or(f64::NAN)
}

fn timed<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t0 = cpu();
    let v = f();
    (v, cpu() - t0)
}

fn peak_depth(v: &Volume) -> f64 {
    let ([_, _, iz], _) = v.argmax();
    v.centre(2, iz)
}

/// Front MIPs of `vols` side by side (one row, `labels` as column headers), each scaled to
/// its own maximum, with the wall axes in metres (x mirrored: seen from the wall) and one
/// colour bar: the figure of docs/reconstruction.md, "Scans off the grid".
fn write_mips(vols: &[&Volume], labels: &[&str], dir: Option<&Path>, name: &str) {
    use nlos_io::figure::{Axis, ColourBar, PanelGrid, Tile, Unit};
    let Some(dir) = dir else { return };
    let (lo, hi) = (vols[0].bbox.min, vols[0].bbox.max);
    let tiles = vols
        .iter()
        .map(|v| {
            let img = v.mip(Projection::Front);
            let max = img.data.iter().fold(0.0f32, |m, &x| m.max(x)).max(1e-30);
            let vals = img
                .data
                .iter()
                .map(|&x| f64::from(x.max(0.0) / max))
                .collect();
            Some(Tile::new(img.cols, img.rows, vals, [255, 255, 255]).unwrap())
        })
        .collect();
    PanelGrid::new(
        &format!("{name}: front MIPs, grid vs concentric circles"),
        "each tile scaled to its own maximum",
        Axis::new("x", Unit::Metre, hi[0], lo[0]).unwrap(),
        Axis::new("y", Unit::Metre, lo[1], hi[1]).unwrap(),
        ColourBar::linear("maximum over depth / tile maximum", Some((0.0, 1.0))).unwrap(),
        labels.iter().map(|l| l.to_string()).collect(),
        vec![name.to_string()],
        tiles,
    )
    .unwrap()
    .write_png(dir.join(format!("{name}_front_mips.png")))
    .unwrap();
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        eprintln!("usage: nongrid GRID.h5 OTHER.h5 [OUT_DIR]");
        std::process::exit(2);
    }
    let out = args.get(3).map(Path::new);
    if let Some(d) = out {
        std::fs::create_dir_all(d).unwrap();
    }
    let grid = nlos_io::hdf5::read_capture(&args[1]).unwrap();
    let other = nlos_io::hdf5::read_capture(&args[2]).unwrap();
    println!(
        "threads {}, grid {} points, other {} points, {} bins",
        rayon::current_num_threads(),
        grid.n_transients(),
        other.n_transients(),
        grid.time.bins
    );
    let bins = grid.time.bins;
    let gframe = WallFrame::from_capture(&grid).unwrap();
    // One time window for both: what the data choose for the grid (BENCHMARKS.md).
    let range = [360, 1725.min(bins)];
    let bbox = auto_volume(&grid, &gframe, range).unwrap();
    let base = ReconParams {
        volume: Some(bbox),
        bin_range: Some(range),
        ..ReconParams::default()
    };
    let with = |bp: BpAlgorithm| ReconParams {
        backprojection: bp,
        ..base.clone()
    };
    // The exact operator on density-weighted transients: the sum the gridded path
    // approximates (module docs of `gridding`).
    let frame = WallFrame::from_capture(&other).unwrap();
    let xy = gridding::confocal_points(&other, &frame).unwrap();
    let lattice = Gridding::new(&xy, &bbox, (bbox.max[0] - bbox.min[0]) / 64.0).unwrap();
    let mut weighted: Capture = other.clone();
    for (k, row) in weighted.data.chunks_mut(bins).enumerate() {
        let c = lattice.cell_weight[k] as f32;
        row.iter_mut().for_each(|v| *v *= c);
    }
    println!(
        "lattice {} × {} at pitch {:.4} m; Voronoi weights sum {:.1} (min {:.3}, max {:.3})",
        lattice.n,
        lattice.n,
        lattice.pitch,
        lattice.cell_weight.iter().sum::<f64>(),
        lattice
            .cell_weight
            .iter()
            .cloned()
            .fold(f64::INFINITY, f64::min),
        lattice.cell_weight.iter().cloned().fold(0.0, f64::max)
    );
    println!("| method | capture, algorithm | CPU s | NCC vs grid | front-MIP NCC vs grid | NCC vs exact weighted | peak depth m |");
    println!("|---|---|---|---|---|---|---|");
    for method in [Method::Bp, Method::Fbp] {
        let name = method.name();
        let (g, tg) =
            timed(|| reconstruct(&grid, method, &with(BpAlgorithm::Auto), &|_, _| {}).unwrap());
        let (fast, tf) =
            timed(|| reconstruct(&other, method, &with(BpAlgorithm::Auto), &|_, _| {}).unwrap());
        let (exact, te) =
            timed(|| reconstruct(&other, method, &with(BpAlgorithm::Exact), &|_, _| {}).unwrap());
        let (exact_w, tw) = timed(|| {
            reconstruct(&weighted, method, &with(BpAlgorithm::Exact), &|_, _| {}).unwrap()
        });
        let mip = |v: &Volume| v.mip(Projection::Front).data;
        let gm = mip(&g);
        for (label, v, t) in [
            ("grid, auto (light cone)", &g, tg),
            ("other, auto (gridded)", &fast, tf),
            ("other, exact (unweighted)", &exact, te),
            ("other, exact (Voronoi-weighted)", &exact_w, tw),
        ] {
            println!(
                "| {name} | {label} | {t:.2} | {:.4} | {:.4} | {:.4} | {:.3} |",
                correlation(&v.data, &g.data),
                correlation(&mip(v), &gm),
                correlation(&v.data, &exact_w.data),
                peak_depth(v)
            );
        }
        write_mips(
            &[&g, &fast, &exact],
            &[
                "grid (light cone)",
                "circles, gridded",
                "circles, exact unweighted",
            ],
            out,
            name,
        );
    }

    // Poisson-TV's Ψ: one forward and one adjoint application.
    let res = [32, 32, 32];
    let dz = (bbox.max[2] - bbox.min[2]) / res[2] as f64;
    let factor = ((dz / other.time.bin_width_m).floor() as usize).max(1);
    println!("\nPoisson-TV Ψ at {res:?} voxels, time downsample {factor}: one Ψ and one Ψᵀ");
    let coarse = coarsened(&other, factor);
    let exact = Operator::with_frame(
        &coarse,
        frame,
        res,
        bbox,
        Falloff::InverseSquare,
        None,
        [range[0] / factor, range[1].div_ceil(factor)],
    )
    .unwrap();
    let x = vec![1.0f32; exact.n_voxels()];
    let ((), te) = timed(|| {
        let y = exact.forward(&x);
        std::hint::black_box(exact.adjoint(&y));
    });
    let bin_m = other.time.bin_width_m * factor as f64;
    let m = (((bins as f64 * other.time.bin_width_m) / bin_m).ceil() as usize).next_multiple_of(16);
    let conf =
        ConfocalOperator::new(lattice.n, m, [lattice.x0, lattice.pitch, bin_m], [0, m]).unwrap();
    let op = GriddedOperator::new(conf, lattice.clone()).unwrap();
    let xg = vec![1.0f32; op.n_voxels()];
    let ((), tg) = timed(|| {
        let y = op.forward(&xg);
        std::hint::black_box(op.adjoint(&y));
    });
    println!(
        "exact Operator: {te:.2} CPU-s; GriddedOperator: {tg:.2} CPU-s ({:.0}×)",
        te / tg
    );

    // Poisson-TV, 40 iterations whatever the objective does (rel_tol 0), light-cone Ψ on
    // the grid and gridded Ψ on the other scan.
    let ptv = |psi| ReconParams {
        volume: Some(bbox),
        bin_range: Some(range),
        resolution: res,
        tv_lambda: 0.0,
        iterations: 40,
        rel_tol: 0.0,
        psi,
        ..ReconParams::default()
    };
    let run = |cap: &Capture, psi| {
        timed(|| reconstruct_with_report(cap, Method::PoissonTv, &ptv(psi), &|_, _| {}).unwrap())
    };
    let ((pg, rg), tpg) = run(&grid, PsiAlgorithm::LightCone);
    let ((po, ro), tpo) = run(&other, PsiAlgorithm::Gridded);
    let (ig, io) = (rg.unwrap().iterations, ro.unwrap().iterations);
    println!(
        "poisson-tv at 32³: grid (light-cone Ψ) {tpg:.2} CPU-s for {ig} iterations, other (gridded Ψ) {tpo:.2} CPU-s for {io}; NCC {:.4}, front-MIP NCC {:.4}, peak depths {:.3} / {:.3} m",
        correlation(&po.data, &pg.data),
        correlation(&po.mip(Projection::Front).data, &pg.mip(Projection::Front).data),
        peak_depth(&pg),
        peak_depth(&po)
    );
    write_mips(
        &[&pg, &po],
        &["grid (light cone)", "circles, gridded"],
        out,
        "poisson-tv",
    );
}

/// `factor` bins summed into one (as `reconstruct` does before the exact Ψ).
fn coarsened(cap: &Capture, factor: usize) -> Capture {
    let bins = cap.time.bins.div_ceil(factor);
    let mut out = cap.clone();
    out.time.bins = bins;
    out.time.bin_width_m *= factor as f64;
    out.data = vec![0.0; cap.n_transients() * bins];
    for (o, t) in out
        .data
        .chunks_mut(bins)
        .zip(cap.data.chunks(cap.time.bins))
    {
        for (j, &v) in t.iter().enumerate() {
            o[j / factor] += v;
        }
    }
    out
}
