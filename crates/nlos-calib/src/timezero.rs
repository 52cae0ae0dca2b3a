//! Time zero from a table of measured time ↔ distance pairs, as labs record them with a
//! rangefinder: a target at a known distance, its direct return timed on the same axis
//! as the captures.

use crate::error::{invalid, CalibError};
use serde::{Deserialize, Serialize};

/// Time zero fitted to a table: measured path = true path + δ (the convention of
/// [`crate::TimeZero`]), with the table's own check of the time axis's scale.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeZeroTable {
    /// δ = mean(measured − true) path, metres, and its standard error (the scatter of
    /// the rows over √n; with one row, 0).
    pub offset_m: f64,
    pub sigma_m: f64,
    /// Slope of measured against true path (1 when the bin width is right).
    pub slope: f64,
    /// RMS of the rows about δ, metres.
    pub rms_m: f64,
    pub rows: usize,
}

/// δ from pairs (measured path, true path), both in metres of optical path.
pub fn time_zero_from_table(pairs: &[(f64, f64)]) -> Result<TimeZeroTable, CalibError> {
    if pairs.is_empty() {
        return Err(invalid("time-zero table", "no rows"));
    }
    if let Some(k) = pairs
        .iter()
        .position(|p| !(p.0.is_finite() && p.1.is_finite()))
    {
        return Err(invalid(
            "time-zero table",
            format!("row {}: {:?} is not finite", k + 1, pairs[k]),
        ));
    }
    let n = pairs.len() as f64;
    let d: Vec<f64> = pairs.iter().map(|p| p.0 - p.1).collect();
    let mean = d.iter().sum::<f64>() / n;
    let rms = (d.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
    let sigma = if pairs.len() > 1 {
        (d.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt() / n.sqrt()
    } else {
        0.0
    };
    let (mx, my) = (
        pairs.iter().map(|p| p.1).sum::<f64>() / n,
        pairs.iter().map(|p| p.0).sum::<f64>() / n,
    );
    let sxx: f64 = pairs.iter().map(|p| (p.1 - mx).powi(2)).sum();
    let sxy: f64 = pairs.iter().map(|p| (p.1 - mx) * (p.0 - my)).sum();
    let slope = if sxx > 0.0 { sxy / sxx } else { 1.0 };
    Ok(TimeZeroTable {
        offset_m: mean,
        sigma_m: sigma,
        slope,
        rms_m: rms,
        rows: pairs.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_gives_the_offset_its_scatter_and_the_axis_scale() {
        let pairs: Vec<(f64, f64)> = [1.0, 1.5, 2.0, 2.5]
            .iter()
            .enumerate()
            .map(|(i, &p)| (p + 0.3 + if i % 2 == 0 { 1e-3 } else { -1e-3 }, p))
            .collect();
        let t = time_zero_from_table(&pairs).expect("fit");
        assert!((t.offset_m - 0.3).abs() < 1e-12);
        assert!((t.rms_m - 1e-3).abs() < 1e-12);
        assert!((t.sigma_m - 1e-3 * (4.0f64 / 3.0).sqrt() / 2.0).abs() < 1e-12);
        assert!((t.slope - 1.0).abs() < 0.01);
        assert!(time_zero_from_table(&[]).is_err());
        assert!(time_zero_from_table(&[(f64::NAN, 1.0)]).is_err());
    }
}
