//! Delay kernels on a histogram's bins and their convolution.
//!
//! A kernel is `(lo, w)`: `w[i]` is the weight of a delay of `lo + i` bins. Two binnings
//! of a Gaussian live here and they are not the same numbers: [`midpoint_kernel`]
//! integrates a density by the midpoint rule (the sensor's S19 response, Gaussian plus
//! tail, 8 samples a bin, support μ − 6σ …), [`gaussian_kernel`] takes exact bin
//! integrals of a Gaussian from [`erfc`] differences (the diagnosis's timing-response
//! effect, support ±5σ). Rendered and diagnosed outputs depend on each as it is, so each
//! caller keeps its own.

use super::erfc;

/// `f` integrated over the bins `lo..=hi` by the midpoint rule with `sub` samples a bin
/// (bin k spans [k − ½, k + ½) in f's argument, in bins), normalised to sum 1 when the
/// sum is positive.
pub fn midpoint_kernel(lo: i64, hi: i64, sub: usize, f: impl Fn(f64) -> f64) -> Vec<f64> {
    let mut w = Vec::with_capacity(usize::try_from(hi - lo + 1).unwrap_or(0));
    for k in lo..=hi {
        let mut acc = 0.0;
        for s in 0..sub {
            acc += f(k as f64 - 0.5 + (s as f64 + 0.5) / sub as f64);
        }
        w.push(acc);
    }
    let sum: f64 = w.iter().sum();
    if sum > 0.0 {
        w.iter_mut().for_each(|v| *v /= sum);
    }
    w
}

/// A Gaussian of standard deviation `sigma` bins integrated over each bin, as delays
/// `lo..` (Eq. S20 binned); a Dirac when σ is far below a bin. The support is ±5σ,
/// at most ±`max_half` bins (a window's length: wider kernels are truncated).
pub fn gaussian_kernel(sigma: f64, max_half: usize) -> (i64, Vec<f64>) {
    if sigma.is_nan() || sigma <= 1e-3 {
        return (0, vec![1.0]);
    }
    let half = (5.0 * sigma + 1.0).ceil().min(max_half.max(1) as f64) as i64;
    let cdf = |x: f64| 0.5 * erfc(-x / (sigma * std::f64::consts::SQRT_2));
    let mut w: Vec<f64> = (-half..=half)
        .map(|i| (cdf(i as f64 + 0.5) - cdf(i as f64 - 0.5)).max(0.0))
        .collect();
    let s: f64 = w.iter().sum();
    w.iter_mut().for_each(|v| *v /= s);
    (-half, w)
}

/// `out[t] = Σ_i w[i] · x[t − (lo + i)]`: convolution with a delay kernel in f64, truncated
/// to the window (energy delayed past the last bin is lost, as in a real histogram).
pub fn convolve_delay(x: &[f64], lo: i64, w: &[f64]) -> Vec<f64> {
    convolve(x, lo, w)
}

/// [`convolve_delay`] of f32 samples: accumulated in f64, rounded to f32 once at the end.
pub fn convolve_delay_f32(x: &[f32], lo: i64, w: &[f64]) -> Vec<f32> {
    convolve(x, lo, w).into_iter().map(|v| v as f32).collect()
}

fn convolve<T: Copy + Into<f64>>(x: &[T], lo: i64, w: &[f64]) -> Vec<f64> {
    let n = x.len() as i64;
    let mut out = vec![0.0f64; x.len()];
    for (s, &xv) in x.iter().enumerate() {
        let xv: f64 = xv.into();
        if xv == 0.0 {
            continue;
        }
        for (i, &wi) in w.iter().enumerate() {
            let t = s as i64 + lo + i as i64;
            if t >= 0 && t < n {
                out[t as usize] += wi * xv;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_kernel_has_unit_mass_zero_mean_and_the_s20_variance() {
        // Eq. S20: variance σ², plus 1/12 bin² from the binning.
        let (lo, w) = gaussian_kernel(4.0, 100);
        let m: f64 = w
            .iter()
            .enumerate()
            .map(|(i, v)| (lo + i as i64) as f64 * v)
            .sum();
        let var: f64 = w
            .iter()
            .enumerate()
            .map(|(i, v)| ((lo + i as i64) as f64 - m).powi(2) * v)
            .sum();
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12 && m.abs() < 1e-12);
        assert!((var - (16.0 + 1.0 / 12.0)).abs() < 0.02, "{var}");
    }

    #[test]
    fn midpoint_kernel_of_a_gaussian_has_unit_mass_and_the_s20_variance() {
        let w = midpoint_kernel(-30, 30, 8, |x| (-x * x / 50.0).exp());
        let var: f64 = w
            .iter()
            .enumerate()
            .map(|(i, v)| (i as f64 - 30.0).powi(2) * v)
            .sum();
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!((var - (25.0 + 1.0 / 12.0)).abs() < 0.01, "{var}");
        assert!(midpoint_kernel(3, 2, 8, |_| 1.0).is_empty());
    }

    #[test]
    fn f32_and_f64_convolutions_are_the_same_sums() {
        // The f32 path is the f64 one on exactly widened samples, rounded once.
        let (lo, w) = gaussian_kernel(3.0, 50);
        let x32: Vec<f32> = (0..200)
            .map(|i| {
                if i % 7 == 0 {
                    0.0
                } else {
                    (i as f32 * 0.37).sin().abs() * 1e3
                }
            })
            .collect();
        let x64: Vec<f64> = x32.iter().map(|&v| v as f64).collect();
        let (a, b) = (
            convolve_delay_f32(&x32, lo, &w),
            convolve_delay(&x64, lo, &w),
        );
        assert!(a
            .iter()
            .zip(&b)
            .all(|(a, b)| a.to_bits() == (*b as f32).to_bits()));
        // Delays past either end are lost, never wrapped.
        let mut spike = vec![0.0; 10];
        spike[9] = 1.0;
        let y = convolve_delay(&spike, 2, &[0.5, 0.5]);
        assert!(y.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn the_two_binnings_of_a_gaussian_agree_closely_but_are_not_the_same_numbers() {
        // σ = 3 bins by the sensor's midpoint rule (8 samples a bin, ±6σ) and by the
        // diagnosis's exact bin integrals (±5σ, +1 bin): why each caller keeps its own.
        let sigma = 3.0;
        let mid = midpoint_kernel(-18, 18, 8, |x| (-x * x / (2.0 * sigma * sigma)).exp());
        let (lo, exact) = gaussian_kernel(sigma, 100);
        assert_eq!(lo, -16);
        let pairs: Vec<(f64, f64)> = exact
            .iter()
            .enumerate()
            .map(|(i, &e)| (e, mid[(i as i64 + lo + 18) as usize]))
            .collect();
        let worst = pairs.iter().map(|(e, m)| (e - m).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-4 * exact[16], "{worst}");
        assert!(pairs.iter().any(|(e, m)| e.to_bits() != m.to_bits()));
    }
}
