//! The "best simulation we can set up" for a real capture that has no scene: the linear
//! model of our own reconstruction. f̂ = max(LCT(y), 0) (nlos-fit), then the nominal
//! expected counts Ψf̂ (Eq. S22, nlos-fit's operator with the 1/r⁴ falloff, no jitter, no
//! background) written as a capture that `nlos diagnose --nominal` reads.
//!
//! ```text
//! cargo run --release -p nlos-diagnose --example linear_nominal -- [s_u|checkerboard] OUT_DIR
//! nlos diagnose --nominal OUT_DIR/s_u.nominal.h5 --measured OUT_DIR/s_u.measured.h5 --bins A,B -o report
//! ```
//!
//! To stay well inside the fit's sample limit both are pooled the same way: 2 × 2 scan
//! points and 4 bins (16 ps) summed — sums of Poisson counts are Poisson, so the measured
//! file is still a photon-count capture (64 × 64 × 2048 → 32 × 32 × 512).
//!
//! This is **not** an independent simulation: f̂ was fitted to the very counts it is
//! compared with, so whatever a linear model with a free volume can absorb (object shape,
//! albedo, part of a gain pattern) is absorbed, and the diagnosis can only see what the
//! reconstruction cannot represent or what LCT's filter distorts: timing response,
//! background, time zero, pile-up, the falloff/visibility model itself.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "common/real.rs"]
mod real;

use nlos_core::Capture;
use nlos_diagnose::recon_scene::pool_capture;
use nlos_fit::{Falloff, Operator};
use std::path::PathBuf;
use std::time::Instant;

fn summed(cap: &Capture) -> Vec<f64> {
    let bins = cap.time.bins;
    let mut h = vec![0.0f64; bins];
    for row in cap.data.chunks(bins) {
        for (a, &v) in h.iter_mut().zip(row) {
            *a += v as f64;
        }
    }
    h
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let which = args.get(1).map(String::as_str).unwrap_or("s_u");
    let out = PathBuf::from(
        args.get(2)
            .map(String::as_str)
            .unwrap_or("/tmp/linear_nominal"),
    );
    std::fs::create_dir_all(&out).unwrap();
    let Some(real) = real::named(which) else {
        panic!("unknown capture {which}: s_u or checkerboard");
    };
    let [first, last] = real.bins;
    let Some(cap) = real.load() else {
        return;
    };
    let t0 = Instant::now();
    let vol = real.lct(&cap);
    let f: Vec<f32> = vol.data.iter().map(|&v| v.max(0.0)).collect();
    let positive = f.iter().filter(|&&v| v > 0.0).count();
    eprintln!(
        "{which}: LCT {:?} voxels over {:?}..{:?} m in {:.1} s; {positive} of {} voxels > 0 kept",
        vol.dims,
        vol.bbox.min,
        vol.bbox.max,
        t0.elapsed().as_secs_f64(),
        f.len()
    );
    let t1 = Instant::now();
    let psi = Operator::new(
        &cap,
        vol.dims,
        vol.bbox,
        Falloff::InverseSquare,
        None,
        [first, last.min(cap.time.bins)],
    )
    .unwrap();
    let tau = psi.forward(&f);
    eprintln!("Ψf̂ in {:.1} s", t1.elapsed().as_secs_f64());
    let mut nominal = cap.clone();
    nominal.data = tau;
    // Scale Ψf̂ to the measured total over the modelled bins (diagnose fits the scale
    // anyway; this only makes the file readable on its own).
    let (hy, hm) = (summed(&cap), summed(&nominal));
    let (sy, sm): (f64, f64) = (hy[first..].iter().sum(), hm[first..].iter().sum());
    let k = (sy / sm.max(1e-300)) as f32;
    for v in &mut nominal.data {
        *v *= k;
    }
    for (name, c) in [("nominal", &nominal), ("measured", &cap)] {
        let dest = out.join(format!("{which}.{name}.h5"));
        nlos_io::hdf5::write_capture(&dest, &pool_capture(c, 2, 4).unwrap()).unwrap();
        eprintln!("wrote {} (2 × 2 points, 4 bins pooled)", dest.display());
    }
    eprintln!(
        "nominal scaled ×{k:.3e}; modelled bins {first}..{last} = pooled {}..{}",
        first / 4,
        last / 4
    );
    // Where the counts are: measured and nominal summed over the scan, per 128 bins.
    eprintln!("bins       measured      nominal");
    for b in (0..cap.time.bins).step_by(128) {
        let e = (b + 128).min(cap.time.bins);
        let y: f64 = hy[b..e].iter().sum();
        let m: f64 = hm[b..e].iter().sum::<f64>() * k as f64;
        eprintln!("{b:5}-{e:<5} {y:12.0} {m:12.0}");
    }
}
