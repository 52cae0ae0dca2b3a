//! The diagnosis for people: the text `nlos diagnose` prints and writes to
//! `diagnosis.txt`, and, with a calibration, whether each fitted delay lies within what
//! the calibration's own uncertainty allows.

use crate::{Diagnosis, Effect, FitSummary, Location};
use nlos_core::M_PER_PS;
use std::fmt::Write as _;

/// One line of fitted parameters of `e`: `name = value ± σ unit, ...`.
fn fmt_params(d: &Diagnosis, e: Effect) -> String {
    d.final_fit
        .params
        .iter()
        .find(|(x, _)| *x == e)
        .map(|(_, ps)| {
            ps.iter()
                .map(|p| {
                    format!(
                        "{} = {:.4e} ± {:.2e}{}",
                        p.name,
                        p.value,
                        p.std_err,
                        if p.unit.is_empty() {
                            String::new()
                        } else {
                            format!(" {}", p.unit)
                        }
                    )
                })
                .collect::<Vec<_>>()
                .join(", ")
        })
        .unwrap_or_default()
}

/// The report for people.
pub fn text_report(d: &Diagnosis, simulation: &str, measured: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "nlos diagnose: {simulation} against {measured}");
    let _ = writeln!(
        s,
        "{} transients x {} bins of {:.3} ps; regions flagged at family-wise alpha = {} (bootstrap {} draws, z > {:.2})",
        d.n_transients, d.bins, d.bin_ps, d.before.alpha, d.before.bootstrap, d.before.threshold_z
    );
    let loc = |s: &mut String, name: &str, f: &FitSummary, l: &Location| {
        let _ = writeln!(
            s,
            "{name}: model [{}]: deviance {:.1} ({:.3} of its expectation), chi2/dof {:.4} (dof {:.0}); flagged {} of {} scan points{}",
            f.effects.iter().map(|e| e.name()).collect::<Vec<_>>().join(", "),
            f.deviance,
            l.deviance / l.point_expected.iter().sum::<f64>().max(1e-300),
            f.chi2_per_dof,
            f.dof,
            l.flagged_points.len(),
            l.point_z.len(),
            if l.flagged_time_ranges_ps.is_empty() {
                ", no time window".to_string()
            } else {
                format!(
                    ", time {}",
                    l.flagged_time_ranges_ps
                        .iter()
                        .map(|r| format!("{:.0}–{:.0} ps", r[0], r[1]))
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            }
        );
    };
    loc(&mut s, "before", &d.nuisance, &d.before);
    for (i, st) in d.steps.iter().enumerate() {
        let _ = writeln!(
            s,
            "step {}: {}",
            i + 1,
            st.candidates
                .iter()
                .map(|c| format!("{} ΔBIC {:.1}", c.effect.name(), c.delta_bic))
                .collect::<Vec<_>>()
                .join("; ")
        );
    }
    if d.found.is_empty() {
        let _ = writeln!(
            s,
            "found: nothing the catalogue explains (ΔBIC ≤ {})",
            d.bic_threshold
        );
    }
    for (i, f) in d.found.iter().enumerate() {
        let _ = writeln!(
            s,
            "found {}: {} (ΔBIC {:.1})\n    {}\n    shows most at scan points {:?}, {:.0}–{:.0} ps",
            i + 1,
            f.description,
            f.delta_bic,
            fmt_params(d, f.effect),
            f.top_points,
            f.time_range_ps[0],
            f.time_range_ps[1]
        );
    }
    let _ = writeln!(s, "nuisance: {}", fmt_params(d, Effect::Scale));
    loc(&mut s, "after", &d.final_fit, &d.after);
    s
}

/// A calibration's uncertainty as the report needs it (the CLI fills it from
/// nlos-calib's `Calibration` and `apply::delay_uncertainty`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationUncertainty {
    pub normal_sigma_deg: f64,
    pub offset_sigma_m: f64,
    pub time_zero_sigma_m: f64,
    /// χ²/dof of the wall-pose fit.
    pub pose_chi2_per_dof: f64,
    /// The 1σ delays the pose and time-zero uncertainty allow in the diagnoser's delay
    /// parameters; `None` when the measured time axis excludes the device legs.
    pub delays: Option<DelaySigma>,
}

/// 1σ delays (ps) in the diagnoser's parameters: time zero, the per-point gradient
/// d_x, d_y, and the RMS over the scan of each transient's delay σ.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DelaySigma {
    pub time_zero_ps: f64,
    pub d_x_ps: f64,
    pub d_y_ps: f64,
    pub rms_ps: f64,
}

/// What the calibration's own uncertainty allows (wall-pose covariance, time zero), and
/// whether each fitted delay effect lies within it: text lines and JSON.
pub fn calibration_report(
    cal: &CalibrationUncertainty,
    d: &Diagnosis,
) -> (String, serde_json::Value) {
    let mut s = format!(
        "calibration: wall normal σ {:.4}° per axis, offset σ {:.3} mm, time zero σ {:.2} ps (pose χ²/dof {:.2})\n",
        cal.normal_sigma_deg,
        cal.offset_sigma_m * 1e3,
        cal.time_zero_sigma_m / M_PER_PS,
        cal.pose_chi2_per_dof
    );
    let Some(u) = cal.delays else {
        s.push_str(
            "    (the measured time axis excludes the device legs: a pose error moves scan points, not arrival times)\n",
        );
        return (
            s,
            serde_json::json!({ "delay_sigma_ps": null, "effects": [] }),
        );
    };
    let _ = writeln!(
        s,
        "    allows 1σ delays of t0 {:.3} ps, d_x {:.3} ps, d_y {:.3} ps (RMS per point {:.3} ps)",
        u.time_zero_ps, u.d_x_ps, u.d_y_ps, u.rms_ps
    );
    let mut effects = Vec::new();
    for (e, sig) in [
        (Effect::TimeZero, vec![u.time_zero_ps]),
        (Effect::PointDelay, vec![u.d_x_ps, u.d_y_ps]),
    ] {
        let Some((_, ps)) = d.final_fit.params.iter().find(|(x, _)| *x == e) else {
            continue;
        };
        for (pv, sc) in ps.iter().zip(sig) {
            // Both uncertainties: the fit's own and the calibration's.
            let z = pv.value / (sc * sc + pv.std_err * pv.std_err).sqrt().max(1e-300);
            let within = z.abs() < 3.0;
            let _ = writeln!(
                s,
                "    {} {} = {:.3} ps is {:.1} σ of the calibration + fit uncertainty: {}",
                e.name(),
                pv.name,
                pv.value,
                z.abs(),
                if within {
                    "explained by calibration uncertainty"
                } else {
                    "beyond what the calibration's uncertainty explains"
                }
            );
            effects.push(serde_json::json!({
                "effect": e.name(), "parameter": pv.name, "value_ps": pv.value,
                "fit_sigma_ps": pv.std_err, "calibration_sigma_ps": sc, "z": z,
                "explained_by_calibration_uncertainty": within,
            }));
        }
    }
    (
        s,
        serde_json::json!({ "delay_sigma_ps": u, "effects": effects }),
    )
}
