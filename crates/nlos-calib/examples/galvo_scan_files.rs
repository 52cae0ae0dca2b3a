//! Writes an N × N galvo scan of direct returns as a lab's generic files, for timing
//! `nlos calibrate` at a lab's scan size (BENCHMARKS.md, "Calibration at scale";
//! `tools/calib_scale.sh` runs it): the set-up of `tests/galvo_model.rs` — the Onsite
//! β, ε, a y-first galvo with 15 mm separation and offsets (+6, −8) mrad traced mirror
//! by mirror (`nlos_testkit::galvo`), voltages over ±5 V, a wall 1.2 m away tilted
//! 20°, o = 0, d = (0.5, −0.2, 0) m, 5,000 photons per spot, 50 ps Gaussian jitter,
//! 1024 bins of 4 ps from 7300 ps, seeded Poisson counts.
//!
//! ```sh
//! cargo run --release -p nlos-calib --example galvo_scan_files -- 64 out/scan64
//! nlos calibrate out/scan64/hist.npy --bin-width-ps 4 --t-start-ps 7300 \
//!     --detector-origin 0.5,-0.2,0 --voltages out/scan64/volts.csv \
//!     --galvo out/scan64/galvo.json --galvo-model auto -o out/scan64/cal.json
//! ```
//! Writes `hist.npy` (N² × 1024), `volts.csv`, `galvo.json` (β and ε only) and
//! `truth.json` (the wall's normal and offset).

use nlos_calib::synth::{direct_return_capture_from_paths, Binning, SynthOptions};
use nlos_core::{DVec3, JitterModel, PathTiming, TimeAxis};
use nlos_io::generic::{write_npy, Matrix};
use nlos_testkit::galvo::{voltage_grid, First, MirrorGalvo};
use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("galvo_scan_files: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [n, dir] = args.as_slice() else {
        return Err("usage: galvo_scan_files N OUT_DIR (an N × N voltage grid)".into());
    };
    let n: usize = n.parse()?;
    if n < 2 {
        return Err(format!("N = {n}: expected at least 2").into());
    }
    let dir = PathBuf::from(dir);
    std::fs::create_dir_all(&dir)?;

    let (t, a) = (20f64.to_radians(), 30f64.to_radians());
    let normal = DVec3::new(t.sin() * a.cos(), t.sin() * a.sin(), -t.cos());
    let offset = -normal.dot(DVec3::new(0.0, 0.0, 1.2));
    let g = MirrorGalvo::onsite(First::Y, 0.015, [6.0e-3, -8.0e-3]);
    let d = DVec3::new(0.5, -0.2, 0.0);
    let volts = voltage_grid(n, 5.0);
    let paths: Vec<f64> = volts
        .iter()
        .map(|&v| {
            g.direct_path(v, DVec3::ZERO, d, normal, offset)
                .ok_or("a beam misses the wall")
        })
        .collect::<Result<_, _>>()?;
    let dirs: Vec<DVec3> = volts.iter().map(|&v| g.trace(v, DVec3::ZERO).dir).collect();
    let so = SynthOptions {
        photons_per_point: 5000.0,
        bias_per_bin: 0.01,
        jitter: JitterModel::gaussian(50.0),
        outlier_fraction: 0.0,
        missed_fraction: 0.0,
        time_zero_m: 0.0,
        time: TimeAxis::from_ps(1024, 4.0, 7300.0, PathTiming::IncludeDeviceLegs),
        seed: 5,
    };
    let cap =
        direct_return_capture_from_paths(&paths, DVec3::ZERO, d, &dirs, &so, Binning::Linear)?;
    let (rows, cols) = (cap.n_transients(), cap.time.bins);
    let data: Vec<f64> = (0..rows)
        .flat_map(|k| {
            cap.transient(k)
                .iter()
                .map(|&x| f64::from(x))
                .collect::<Vec<_>>()
        })
        .collect();
    write_npy(
        dir.join("hist.npy"),
        &Matrix {
            source: String::new(),
            rows,
            cols,
            data,
        },
    )?;
    let mut csv = String::from("vx,vy\n");
    for v in &volts {
        csv.push_str(&format!("{:.17e},{:.17e}\n", v[0], v[1]));
    }
    std::fs::write(dir.join("volts.csv"), csv)?;
    std::fs::write(
        dir.join("galvo.json"),
        format!(
            "{{\"beta\": [[{:e}, {:e}], [{:e}, {:e}]], \"epsilon\": [{:e}, {:e}]}}\n",
            g.beta[0][0], g.beta[0][1], g.beta[1][0], g.beta[1][1], g.epsilon[0], g.epsilon[1]
        ),
    )?;
    std::fs::write(
        dir.join("truth.json"),
        format!(
            "{{\"normal\": [{:e}, {:e}, {:e}], \"offset\": {:e}}}\n",
            normal.x, normal.y, normal.z, offset
        ),
    )?;
    println!("{} spots × {cols} bins in {}", rows, dir.display());
    Ok(())
}
