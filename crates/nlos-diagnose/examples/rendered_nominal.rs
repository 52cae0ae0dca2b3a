//! A rendered simulation of a real capture that has no scene file: the hidden surface
//! read off our own LCT reconstruction (`nlos_diagnose::recon_scene`), written as a
//! scene with the capture's scan points, device origins and time axis, for
//! `nlos diagnose --scene`.
//!
//! ```text
//! cargo run --release -p nlos-diagnose --example rendered_nominal -- [checkerboard|s_u] OUT_DIR [POOL]
//! nlos diagnose --scene OUT_DIR/checkerboard.scene.json --measured OUT_DIR/checkerboard.measured.h5 --bins A,B -o report
//! ```
//! (`tools/diagnose_real_rendered.sh` runs both.)
//!
//! The checkerboard is a planar target: one plane fitted to the reconstruction's peak
//! depths, one facet per voxel column on it, albedo from the peak. S-U is a height field:
//! each column's facet at its own depth, facing the wall. Both the measured counts and
//! the scene's scan are pooled `POOL × POOL` points (default 2) and 4 bins, so the fit
//! stays well inside its sample limit; the scene is rendered at the pooled points' means.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "common/real.rs"]
mod real;

use nlos_diagnose::recon_scene::{pool_capture, write_scene};
use std::path::PathBuf;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let which = args.get(1).map(String::as_str).unwrap_or("checkerboard");
    let out = PathBuf::from(
        args.get(2)
            .map(String::as_str)
            .unwrap_or("/tmp/rendered_nominal"),
    );
    let pool: usize = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(2);
    let Some(real) = real::named(which) else {
        panic!("unknown capture {which}: checkerboard or s_u");
    };
    let Some(cap) = real.load() else {
        return;
    };
    let t0 = Instant::now();
    let vol = real.lct(&cap);
    let frame = real::frame(&cap);
    let surface = real::surface(&vol, &frame, real.model);
    eprintln!(
        "{which}: LCT {:?} over {:?}..{:?} m in {:.1} s; {} of {} columns kept, depths {:.3}..{:.3} m",
        vol.dims,
        vol.bbox.min,
        vol.bbox.max,
        t0.elapsed().as_secs_f64(),
        surface.kept,
        surface.columns,
        surface.depth_range[0],
        surface.depth_range[1]
    );
    if let Some(p) = surface.plane {
        eprintln!(
            "plane: z = {:.4} + {:.4} x + {:.4} y m (tilt {:.1} deg from the wall), {} columns, RMS {:.1} mm",
            p.z0,
            p.slope[0],
            p.slope[1],
            p.tilt_deg(),
            p.used,
            1e3 * p.rms_m
        );
    }
    std::fs::create_dir_all(&out).unwrap();
    let measured = pool_capture(&cap, pool, 4).unwrap();
    let dest = out.join(format!("{which}.measured.h5"));
    nlos_io::hdf5::write_capture(&dest, &measured).unwrap();
    let scene = write_scene(&out, which, &surface, &measured, &frame, 16).unwrap();
    eprintln!(
        "wrote {} ({pool} x {pool} points, 4 bins pooled: {} x {} bins) and {}",
        dest.display(),
        measured.n_transients(),
        measured.time.bins,
        scene.display()
    );
}
