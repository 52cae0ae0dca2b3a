//! Special functions.

/// ln of the Chebyshev fit of Numerical Recipes' `erfcc` for z ≥ 0:
/// erfc(z) = t·exp(−z² + P(t)), t = 1/(1 + z/2), |relative error| < 1.2e-7.
fn ln_erfc_pos(z: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.5 * z);
    let p = -1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    t.ln() - z * z + p
}

/// Complementary error function (relative error < 1.2e-7 for |x| < 10, ~1e-3 at
/// x = 30), enough for fitting histograms.
pub fn erfc(x: f64) -> f64 {
    let r = ln_erfc_pos(x.abs()).exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

/// ln erfc(x), finite far into the tail where erfc itself underflows.
pub fn ln_erfc(x: f64) -> f64 {
    if x >= 0.0 {
        ln_erfc_pos(x)
    } else {
        erfc(x).ln()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erfc_matches_known_values() {
        for (x, v) in [
            (0.0, 1.0),
            (0.5, 0.479_500_122),
            (1.0, 0.157_299_207),
            (-1.0, 1.842_700_793),
            (3.0, 2.209_049_7e-5),
        ] {
            assert!((erfc(x) - v).abs() < 2e-7 * v.max(1e-3), "erfc({x})");
        }
        // Asymptotic ln erfc(30) = −900 − ln(30√π) + ln(1 − 1/1800).
        assert!(
            (ln_erfc(30.0) + 903.975_5).abs() < 5e-3,
            "{}",
            ln_erfc(30.0)
        );
        assert!((ln_erfc(-2.0) - erfc(-2.0).ln()).abs() < 1e-12);
    }
}
