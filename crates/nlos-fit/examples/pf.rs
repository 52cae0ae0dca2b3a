//! Phasor-field reconstruction of one capture file into a volume file — the stand-in
//! for `nlos reconstruct --method pf` until the CLI has it (tools/ytal_compare.py runs it).
//!
//! ```text
//! cargo run --release -p nlos-fit --example pf -- CAPTURE OUT.h5 [--bins A,B]
//!     [--resolution X,Y,Z] [--volume X0,Y0,Z0,X1,Y1,Z1] [--wavelength M] [--cycles C]
//!     [--algorithm auto|rsd|direct]
//! ```
//!
//! CAPTURE is anything `nlos_io::load_any` reads (LCT/Onsite .mat, y-tal HDF5); OUT.h5 is
//! the volume file `nlos reconstruct` writes (`volume`, `bbox_min`, `bbox_max`, `info`).
#![allow(clippy::unwrap_used)]

use nlos_fit::{reconstruct, Method, PfAlgorithm, ReconParams, VolumeBox};
use std::time::Instant;

fn list<T: std::str::FromStr>(s: &str, n: usize, flag: &str) -> Vec<T> {
    let v: Vec<T> = s
        .split(',')
        .map(|x| {
            x.parse()
                .unwrap_or_else(|_| panic!("{flag}: bad number `{x}`"))
        })
        .collect();
    assert_eq!(v.len(), n, "{flag} takes {n} comma-separated values");
    v
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    assert!(args.len() >= 2, "usage: pf CAPTURE OUT.h5 [flags]");
    let mut p = ReconParams::default();
    let mut it = args[2..].iter();
    while let Some(flag) = it.next() {
        let v = it.next().unwrap_or_else(|| panic!("{flag} needs a value"));
        match flag.as_str() {
            "--bins" => {
                let b: Vec<usize> = list(v, 2, flag);
                p.bin_range = Some([b[0], b[1]]);
            }
            "--resolution" => {
                let r: Vec<usize> = list(v, 3, flag);
                p.resolution = [r[0], r[1], r[2]];
            }
            "--volume" => {
                let b: Vec<f64> = list(v, 6, flag);
                p.volume = Some(VolumeBox {
                    min: [b[0], b[1], b[2]],
                    max: [b[3], b[4], b[5]],
                });
            }
            "--wavelength" => p.phasor.wavelength_m = Some(list(v, 1, flag)[0]),
            "--cycles" => p.phasor.cycles = list(v, 1, flag)[0],
            "--algorithm" => {
                p.phasor.algorithm = match v.as_str() {
                    "auto" => PfAlgorithm::Auto,
                    "rsd" => PfAlgorithm::Rsd,
                    "direct" => PfAlgorithm::Direct,
                    _ => panic!("--algorithm: auto, rsd or direct, got {v}"),
                }
            }
            _ => panic!("unknown flag {flag}"),
        }
    }
    let t0 = Instant::now();
    let cap = nlos_io::load_any(&args[0]).unwrap();
    let load_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let vol = reconstruct(&cap, Method::Pf, &p, &|_, _| {}).unwrap_or_else(|e| {
        eprintln!("error: {e}");
        std::process::exit(1)
    });
    let secs = t1.elapsed().as_secs_f64();
    drop(cap);
    let info = serde_json::json!({
        "method": "pf",
        "phasor": p.phasor,
        "resolution": p.resolution,
        "bin_range": p.bin_range,
        "load_s": load_s,
        "seconds": secs,
    })
    .to_string();
    nlos_io::hdf5::write_volume(
        &args[1],
        &nlos_io::hdf5::VolumeFile {
            dims: vol.dims,
            bbox_min: vol.bbox.min,
            bbox_max: vol.bbox.max,
            data: vol.data,
            method: "pf".into(),
            info,
        },
    )
    .unwrap();
}
