//! The Poisson deviance of counts against an expectation (the likelihood of Eq. S18).

/// Floor of the expectation μ in [`poisson_deviance_term`], counts per bin.
///
/// Only a bin the model calls empty meets it: a rendered expectation is exactly 0 outside
/// the hidden scene's light cone, and there the floor keeps the deviance finite — an
/// empty bin costs 2·10⁻¹², a bin holding y counts y·ln(y/10⁻¹²) − y, large enough to
/// flag it (`nlos compare`). Every other caller's μ is far above it by construction: the
/// diagnosis floors its predictions at `nlos_diagnose::effects::MU_FLOOR` = 10⁻⁹ and the
/// jitter fit's λ = A·k + b has b ≥ 10⁻⁹ (it starts at ≥ 0.1 and its Newton steps are
/// clamped there), so for them the floor never acts.
pub const DEVIANCE_FLOOR: f64 = 1e-12;

/// One bin's Poisson deviance, d(y; μ) = 2 [y ln(y/μ) − (y − μ)] (2μ when y = 0), with
/// μ floored at [`DEVIANCE_FLOOR`]; a NaN μ counts as the floor.
#[inline]
pub fn poisson_deviance_term(y: f64, mu: f64) -> f64 {
    let m = mu.max(DEVIANCE_FLOOR);
    if y > 0.0 {
        2.0 * (y * (y / m).ln() - (y - m))
    } else {
        2.0 * m
    }
}

/// Poisson deviance D = Σ d(y_i; μ_i) of counts `y` against the expectation `mu` (pairs
/// beyond the shorter slice are ignored); 0 for a perfect model, ≈ χ² with one degree of
/// freedom per bin for large counts.
pub fn poisson_deviance(y: &[f64], mu: &[f64]) -> f64 {
    y.iter()
        .zip(mu)
        .map(|(&y, &m)| poisson_deviance_term(y, m))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deviance_is_zero_for_a_perfect_model_and_finite_for_an_empty_one() {
        let y = [1.0, 4.0, 17.0];
        assert_eq!(poisson_deviance(&y, &y), 0.0);
        // μ = 0 under counts: finite, and 2·floor for the empty bin.
        let d = poisson_deviance(&[0.0, 3.0], &[0.0, 0.0]);
        let want = 2.0 * DEVIANCE_FLOOR
            + 2.0 * (3.0 * (3.0 / DEVIANCE_FLOOR).ln() - (3.0 - DEVIANCE_FLOOR));
        assert_eq!(d, want);
        // Above the floor it is the textbook 2[y ln(y/μ) − (y − μ)], bit for bit.
        for (y, mu) in [(5.0f64, 2.5f64), (0.0, 1e-9), (1.0, 1e-11), (1e6, 1.1e6)] {
            let t = if y > 0.0 {
                2.0 * (y * (y / mu).ln() - (y - mu))
            } else {
                2.0 * mu
            };
            assert_eq!(poisson_deviance_term(y, mu).to_bits(), t.to_bits());
        }
    }
}
