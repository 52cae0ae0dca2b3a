//! The Γ map of Eq. S14 from direct-return intensities, and the maximal depth z_max of
//! Eq. S16–S17 with the area Jacobian the printed S16 leaves out.
//!
//! **Direct return vs Γ.** With the laser on wall point s (l = s) and the detector
//! looking at it, the same steps as Eq. S1–S11 without the hidden bounce give the
//! photons per pulse reaching the detector,
//!
//! direct(s) = N_o (ρ/π) (ω_s→d·n_s) A_d / |s−d|²,
//!
//! while Eq. S14 is Γ(s) = N_o (ρ/π)² (ω_s→d·n_s) A_d A_s / |s−d|². Hence
//!
//! Γ(s) = direct(s) · (ρ/π) · A_s,
//!
//! one constant (wall albedo ρ and detection-spot area A_s) times the measured direct
//! counts. With ρ and A_s unknown the map is known up to that scale, which is all a
//! reconstruction needs for relative weights; `gamma_scale` = ρA_s/π makes it absolute.

use crate::error::{invalid, CalibError};
use serde::{Deserialize, Serialize};

/// Γ(s) = direct(s) · scale, with scale = ρ·A_s/π (Eq. S14 from the direct return).
pub fn gamma_from_direct(direct_counts: &[f64], gamma_scale: f64) -> Result<Vec<f64>, CalibError> {
    if !(gamma_scale.is_finite() && gamma_scale > 0.0) {
        return Err(invalid(
            "gamma_from_direct",
            format!("scale ρA_s/π must be positive, got {gamma_scale}"),
        ));
    }
    Ok(direct_counts
        .iter()
        .map(|&c| {
            if c.is_finite() && c >= 0.0 {
                c * gamma_scale
            } else {
                f64::NAN
            }
        })
        .collect())
}

/// Which form of Eq. S17 to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ZMaxForm {
    /// With the z² area Jacobian of the hemisphere: Γ·2/(3z²) ≥ b ⇒ z = (2Γ/(3b))^(1/2).
    WithJacobian,
    /// Eq. S17 as printed: z = (2Γ/(3b))^(1/4) (S16 without the Jacobian).
    AsPrinted,
}

/// Eq. S16 integrand integrated over a white Lambertian hemisphere of radius z centred
/// on s (f = 1/π, all facing s): ∫ cos²θ / (π z⁴) z² sinθ dθ dφ = 2/(3 z²).
pub fn hemisphere_signal_per_gamma(z_m: f64) -> f64 {
    2.0 / (3.0 * z_m * z_m)
}

/// Eq. S17: the largest depth whose hemisphere signal Γ_min·2/(3z²) still reaches the
/// bias b (same units as Γ: counts per bin).
pub fn z_max(gamma_min: f64, bias: f64, form: ZMaxForm) -> Result<f64, CalibError> {
    if !(gamma_min.is_finite() && gamma_min > 0.0 && bias.is_finite() && bias > 0.0) {
        return Err(invalid(
            "z_max",
            format!("need Γ_min > 0 and b > 0, got Γ_min={gamma_min}, b={bias}"),
        ));
    }
    let x = 2.0 * gamma_min / (3.0 * bias);
    Ok(match form {
        ZMaxForm::WithJacobian => x.sqrt(),
        ZMaxForm::AsPrinted => x.powf(0.25),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Eq. S16 integrated over a triangulated hemisphere of radius z: the area of each
    /// flat triangle comes from its vertices, so the check does not presuppose the z²
    /// sinθ Jacobian it is testing.
    #[test]
    fn hemisphere_integral_matches_quadrature_and_z_max_solves_s16() {
        use glam::DVec3;
        let z = 0.8;
        let (nt, np) = (200usize, 400usize);
        let vert = |i: usize, j: usize| -> DVec3 {
            let th = i as f64 / nt as f64 * std::f64::consts::FRAC_PI_2;
            let ph = j as f64 / np as f64 * 2.0 * std::f64::consts::PI;
            DVec3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()) * z
        };
        let mut acc = 0.0;
        for i in 0..nt {
            for j in 0..np {
                let (a, b, c, d) = (
                    vert(i, j),
                    vert(i + 1, j),
                    vert(i + 1, j + 1),
                    vert(i, j + 1),
                );
                for (p, q, r) in [(a, b, c), (a, c, d)] {
                    let area = 0.5 * (q - p).cross(r - p).length();
                    // s at the origin, n_s = +z: ω_s→p·n_s = cosθ, |p − s| = z.
                    let m = ((p + q + r) / 3.0).normalize();
                    acc += m.z * m.z / (std::f64::consts::PI * z.powi(4)) * area;
                }
            }
        }
        assert!(
            (acc - hemisphere_signal_per_gamma(z)).abs() < 1e-3 * acc,
            "{acc}"
        );
        // z_max from the closed form makes Γ·I(z) = b, found numerically by bisection.
        let (g, b) = (5.0e3, 0.7);
        let zc = z_max(g, b, ZMaxForm::WithJacobian).expect("ok");
        let (mut lo, mut hi) = (1e-3, 1e3);
        for _ in 0..200 {
            let m = 0.5 * (lo + hi);
            if g * hemisphere_signal_per_gamma(m) > b {
                lo = m;
            } else {
                hi = m;
            }
        }
        assert!((zc - lo).abs() < 1e-9 * zc, "{zc} vs {lo}");
        let printed = z_max(g, b, ZMaxForm::AsPrinted).expect("ok");
        assert!((printed - zc.sqrt()).abs() < 1e-12);
        assert!(z_max(0.0, b, ZMaxForm::WithJacobian).is_err());
    }

    #[test]
    fn gamma_is_direct_times_the_scale() {
        let g = gamma_from_direct(&[10.0, 0.0, f64::NAN], 0.5).expect("ok");
        assert_eq!(g[0], 5.0);
        assert_eq!(g[1], 0.0);
        assert!(g[2].is_nan());
        assert!(gamma_from_direct(&[1.0], 0.0).is_err());
    }
}
