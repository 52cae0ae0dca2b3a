//! Comparing two captures of the same geometry: relative L2, peak-time shift, energy
//! ratio, normalised cross-correlation and, when one side holds photon counts, the
//! Poisson deviance. Captures on different time axes are rebinned onto a common axis
//! first (exact overlap of histogram bins, which conserves energy).

use crate::numerics::poisson_deviance;
use crate::{Capture, TimeAxis};
use serde::Serialize;

/// Metrics of one transient (or of the whole capture).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    /// ‖a − b‖₂ / ‖b‖₂ (b is the reference).
    pub rel_l2: f64,
    /// Peak bin of a minus peak bin of b, refined to sub-bin by a parabola.
    pub peak_shift_bins: f64,
    /// Σa / Σb.
    pub energy_ratio: f64,
    /// ⟨a − ā, b − b̄⟩ / (‖a − ā‖‖b − b̄‖).
    pub ncc: f64,
    /// 2 Σ [y ln(y/μ) − (y − μ)] with y the counts side and μ the model side
    /// ([`poisson_deviance`], μ floored at [`crate::numerics::DEVIANCE_FLOOR`]).
    pub poisson_deviance: Option<f64>,
}

/// Which side holds photon counts (for the Poisson deviance).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CountsSide {
    None,
    A,
    B,
}

#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    pub overall: Metrics,
    pub per_transient: Vec<Metrics>,
    /// The common time axis the metrics were computed on.
    pub time: TimeAxis,
}

/// Checks that two captures describe the same scan geometry (within `tol_m`).
pub fn check_same_geometry(a: &Capture, b: &Capture, tol_m: f64) -> Result<(), String> {
    if a.mode != b.mode {
        return Err(format!(
            "capture modes differ: {:?} vs {:?}",
            a.mode, b.mode
        ));
    }
    for (name, pa, pb) in [
        ("sensor", &a.sensors, &b.sensors),
        ("laser", &a.lasers, &b.lasers),
    ] {
        if pa.len() != pb.len() {
            return Err(format!(
                "{name} point counts differ: {} vs {}",
                pa.len(),
                pb.len()
            ));
        }
        if let Some((i, d)) = pa
            .points
            .iter()
            .zip(&pb.points)
            .map(|(p, q)| p.distance(*q))
            .enumerate()
            .find(|(_, d)| *d > tol_m)
        {
            return Err(format!(
                "{name} point {i} differs by {d:.4} m (tolerance {tol_m} m)"
            ));
        }
    }
    Ok(())
}

/// Rebins a histogram from axis `from` onto axis `to` by exact overlap (conserves the
/// energy that falls inside `to`'s window).
pub fn rebin(x: &[f32], from: &TimeAxis, to: &TimeAxis) -> Vec<f64> {
    let mut out = vec![0.0f64; to.bins];
    for (i, &v) in x.iter().enumerate() {
        if v == 0.0 {
            continue;
        }
        let a = to.bin_coord(from.t_start_m + i as f64 * from.bin_width_m);
        let b = to.bin_coord(from.t_start_m + (i + 1) as f64 * from.bin_width_m);
        let w = v as f64 / (b - a);
        let mut j = a.floor().max(0.0) as i64;
        while (j as f64) < b && j < to.bins as i64 {
            let lo = a.max(j as f64);
            let hi = b.min(j as f64 + 1.0);
            if hi > lo && j >= 0 {
                out[j as usize] += w * (hi - lo);
            }
            j += 1;
        }
    }
    out
}

fn peak(x: &[f64]) -> f64 {
    let Some((i, _)) = x.iter().enumerate().max_by(|p, q| p.1.total_cmp(q.1)) else {
        return 0.0;
    };
    if i == 0 || i + 1 >= x.len() {
        return i as f64;
    }
    let (l, c, r) = (x[i - 1], x[i], x[i + 1]);
    let den = l - 2.0 * c + r;
    if den.abs() < 1e-300 {
        i as f64
    } else {
        i as f64 + 0.5 * (l - r) / den
    }
}

/// Metrics of a against the reference b.
pub fn metrics(a: &[f64], b: &[f64], counts: CountsSide) -> Metrics {
    let n = a.len().max(1) as f64;
    let (sa, sb): (f64, f64) = (a.iter().sum(), b.iter().sum());
    let (ma, mb) = (sa / n, sb / n);
    let mut num = 0.0;
    let mut da2 = 0.0;
    let mut db2 = 0.0;
    let mut diff2 = 0.0;
    let mut b2 = 0.0;
    for (&x, &y) in a.iter().zip(b) {
        num += (x - ma) * (y - mb);
        da2 += (x - ma) * (x - ma);
        db2 += (y - mb) * (y - mb);
        diff2 += (x - y) * (x - y);
        b2 += y * y;
    }
    let poisson_deviance = match counts {
        CountsSide::None => None,
        CountsSide::A => Some(poisson_deviance(a, b)),
        CountsSide::B => Some(poisson_deviance(b, a)),
    };
    Metrics {
        rel_l2: if b2 > 0.0 {
            (diff2 / b2).sqrt()
        } else {
            f64::NAN
        },
        peak_shift_bins: peak(a) - peak(b),
        energy_ratio: if sb != 0.0 { sa / sb } else { f64::NAN },
        ncc: if da2 > 0.0 && db2 > 0.0 {
            num / (da2 * db2).sqrt()
        } else {
            f64::NAN
        },
        poisson_deviance,
    }
}

/// Compares a against the reference b on b's time axis (a is rebinned when the axes
/// differ). The geometry must match (see [`check_same_geometry`]).
pub fn compare(a: &Capture, b: &Capture, counts: CountsSide) -> Result<Comparison, String> {
    check_same_geometry(a, b, 1e-4)?;
    if a.time.timing != b.time.timing {
        return Err(format!(
            "time conventions differ: {:?} vs {:?} (device legs counted in one and not the other)",
            a.time.timing, b.time.timing
        ));
    }
    let to = b.time;
    let n = b.n_transients();
    let rows_a: Vec<Vec<f64>> = (0..n)
        .map(|k| {
            if a.time == b.time {
                a.transient(k).iter().map(|&v| v as f64).collect()
            } else {
                rebin(a.transient(k), &a.time, &to)
            }
        })
        .collect();
    let rows_b: Vec<Vec<f64>> = (0..n)
        .map(|k| b.transient(k).iter().map(|&v| v as f64).collect())
        .collect();
    let per_transient: Vec<Metrics> = rows_a
        .iter()
        .zip(&rows_b)
        .map(|(x, y)| metrics(x, y, counts))
        .collect();
    let all_a: Vec<f64> = rows_a.concat();
    let all_b: Vec<f64> = rows_b.concat();
    let mut overall = metrics(&all_a, &all_b, counts);
    // The overall peak shift is the energy-weighted mean of the per-transient shifts.
    let wsum: f64 = rows_b.iter().map(|r| r.iter().sum::<f64>()).sum();
    if wsum > 0.0 {
        overall.peak_shift_bins = per_transient
            .iter()
            .zip(&rows_b)
            .map(|(m, r)| m.peak_shift_bins * r.iter().sum::<f64>())
            .sum::<f64>()
            / wsum;
    }
    Ok(Comparison {
        overall,
        per_transient,
        time: to,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PathTiming;

    #[test]
    fn rebin_conserves_energy_and_places_mass() {
        let from = TimeAxis::new(100, 1.0, 0.0, PathTiming::ExcludeDeviceLegs).unwrap();
        let to = TimeAxis::new(40, 2.5, 0.0, PathTiming::ExcludeDeviceLegs).unwrap();
        let mut x = vec![0.0f32; 100];
        x[10] = 3.0; // [10, 11) -> bin 4 of width 2.5 ([10, 12.5))
        x[12] = 2.0; // [12, 13) -> half in bin 4, half in bin 5
        let y = rebin(&x, &from, &to);
        assert!((y.iter().sum::<f64>() - 5.0).abs() < 1e-12);
        assert!((y[4] - 4.0).abs() < 1e-12 && (y[5] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn metrics_of_a_shifted_scaled_copy() {
        let b: Vec<f64> = (0..200)
            .map(|i| (-((i as f64 - 80.0) / 6.0).powi(2)).exp())
            .collect();
        let a: Vec<f64> = (0..200)
            .map(|i| 2.0 * (-((i as f64 - 83.0) / 6.0).powi(2)).exp())
            .collect();
        let m = metrics(&a, &b, CountsSide::None);
        assert!((m.energy_ratio - 2.0).abs() < 1e-9);
        assert!(
            (m.peak_shift_bins - 3.0).abs() < 0.05,
            "{}",
            m.peak_shift_bins
        );
        let s = metrics(&b, &b, CountsSide::A);
        assert!(s.rel_l2.abs() < 1e-15 && (s.ncc - 1.0).abs() < 1e-12);
        // Deviance of a perfect model with y = μ is 0.
        assert!(s.poisson_deviance.unwrap().abs() < 1e-9);
    }
}
