//! The time window a reconstruction uses by default, chosen from the data: from after
//! the direct return (the wall's own first-bounce echo, which the linear models of
//! Eq. S13/S22 do not describe) to where the hidden scene's signal ends.
//!
//! The summed transient P(t) = Σ_k τ_k(t) is smoothed over a few bins; its floor is its
//! 10th percentile and its noise is estimated from the differences of neighbouring bins
//! (the scaled median absolute deviation, which a slowly varying signal hardly moves).
//! Bins above the floor by 8 noise units (by 0.1 % of the peak above the floor when there
//! is no noise at all, as in a noise-free render) hold signal. When the first signal starts at a wall-to-wall path shorter than the longest
//! |l − s| plus 5 cm, it is the direct return: it ends where P first falls back below the
//! threshold after its peak, or failing that at P's lowest point before the remaining
//! signal. The window runs from the first signal after it to the last, widened by an
//! eighth of its length (at least 4 bins) on each side, never into the direct return.
//!
//! ```
//! use nlos_core::{Capture, CaptureMode, DVec3, PathTiming, ScanPoints, TimeAxis};
//! let wall = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.5, 0.5], [2, 2]);
//! let time = TimeAxis::from_ps(1000, 4.0, 0.0, PathTiming::ExcludeDeviceLegs);
//! let mut cap = Capture::zeros(CaptureMode::Confocal, DVec3::Z, DVec3::Z, wall.clone(),
//!     wall, time).unwrap();
//! for k in 0..4 {
//!     let t = cap.transient_mut(k);
//!     t[2] = 1000.0; // the direct return at path 0
//!     for v in &mut t[500..540] { *v = 5.0; } // the hidden object
//! }
//! let w = nlos_fit::window::signal_window(&cap).unwrap();
//! assert!(w.bins[0] > 2 && w.bins[0] <= 500 && w.bins[1] >= 540, "{w:?}");
//! assert!(w.direct_end.is_some());
//! ```

use nlos_core::Capture;

/// A window chosen by [`signal_window`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SignalWindow {
    /// Half-open range of bins `[first, last)`.
    pub bins: [usize; 2],
    /// The first bin after the direct return, when one was found.
    pub direct_end: Option<usize>,
}

/// The window of `cap`'s bins that holds the hidden scene's signal (see the module
/// documentation), or `None` when no bin stands out from the floor.
pub fn signal_window(cap: &Capture) -> Option<SignalWindow> {
    let bins = cap.time.bins;
    if bins < 8 || cap.n_transients() == 0 {
        return None;
    }
    let mut profile = vec![0.0f64; bins];
    for k in 0..cap.n_transients() {
        for (p, &v) in profile.iter_mut().zip(cap.transient(k)) {
            if v.is_finite() {
                *p += v as f64;
            }
        }
    }
    // Box smoothing over 2h + 1 bins.
    let h = (bins / 512).max(1);
    let mut prefix = vec![0.0f64; bins + 1];
    for (i, v) in profile.iter().enumerate() {
        prefix[i + 1] = prefix[i] + v;
    }
    let smooth: Vec<f64> = (0..bins)
        .map(|i| {
            let (a, b) = (i.saturating_sub(h), (i + h + 1).min(bins));
            (prefix[b] - prefix[a]) / (b - a) as f64
        })
        .collect();
    let quantile = |v: &mut Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q) as usize]
    };
    // The floor: the 10th percentile (the signal may fill most of the window). The
    // noise: from the differences of neighbouring raw bins, which a slowly varying
    // signal hardly moves (σ = 1.4826·MAD/√2), averaged down by the smoothing.
    let floor = quantile(&mut smooth.clone(), 0.1);
    let mut diffs: Vec<f64> = profile.windows(2).map(|w| w[1] - w[0]).collect();
    let dmed = quantile(&mut diffs.clone(), 0.5);
    let mad = quantile(
        &mut diffs.iter_mut().map(|d| (*d - dmed).abs()).collect(),
        0.5,
    );
    let sigma = 1.4826 * mad / std::f64::consts::SQRT_2 / ((2 * h + 1) as f64).sqrt();
    let peak = smooth.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if peak.is_nan() || peak <= floor {
        return None;
    }
    // Noisy data: 8 noise units; noise-free data (no spread at all): 0.1 % of the peak.
    let threshold = floor
        + if sigma > 0.0 {
            8.0 * sigma
        } else {
            1e-3 * (peak - floor)
        };
    let above = |i: usize| smooth[i] > threshold;
    let first = (0..bins).find(|&i| above(i))?;
    let last = (0..bins).rev().find(|&i| above(i))?;

    // The direct return: signal starting at a path no longer than the longest |l − s|
    // plus 5 cm (beyond the device legs, when the axis counts them).
    let legs = cap.time.timing.includes_device_legs();
    let mut direct_path: f64 = 0.0;
    for k in 0..cap.n_transients() {
        let ((l, _), (s, _)) = cap.pair_points(k);
        let mut p = (l - s).length();
        if legs {
            p += (l - cap.laser_origin).length() + (cap.sensor_origin - s).length();
        }
        direct_path = direct_path.max(p);
    }
    let path_of = |i: usize| cap.time.t_start_m + (i as f64 + 0.5) * cap.time.bin_width_m;
    let mut direct_end = None;
    let mut start = first;
    if path_of(first) <= direct_path + 0.05 {
        // Its peak, then the first fall below the threshold.
        let mut top = first;
        let mut i = first;
        while i <= last && above(i) {
            if smooth[i] > smooth[top] {
                top = i;
            }
            i += 1;
        }
        let end = if i <= last {
            i
        } else {
            // No fall: the lowest point between its peak and the end of the signal.
            (top + 1..=last).min_by(|&a, &b| smooth[a].total_cmp(&smooth[b]))?
        };
        direct_end = Some(end);
        start = (end..=last).find(|&i| above(i))?;
    }
    let margin = ((last + 1 - start) / 8).max(4);
    let lo = start.saturating_sub(margin).max(direct_end.unwrap_or(0));
    let hi = (last + 1 + margin).min(bins);
    Some(SignalWindow {
        bins: [lo, hi],
        direct_end,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nlos_core::{CaptureMode, DVec3, PathTiming, ScanPoints, TimeAxis};

    fn capture(bins: usize, fill: impl Fn(usize, usize) -> f32) -> Capture {
        let wall = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [0.5, 0.5], [4, 4]);
        let time = TimeAxis::from_ps(bins, 4.0, 0.0, PathTiming::ExcludeDeviceLegs);
        let mut cap = Capture::zeros(
            CaptureMode::Confocal,
            DVec3::Z,
            DVec3::Z,
            wall.clone(),
            wall,
            time,
        )
        .unwrap();
        for k in 0..cap.n_transients() {
            for (t, v) in cap.transient_mut(k).iter_mut().enumerate() {
                *v = fill(k, t);
            }
        }
        cap
    }

    /// The case of issue 15: 4096 bins, the object at bins ~1900–2300, which the old
    /// `--bins 600,2048` default of the README cut; a direct return with a long tail
    /// and a background of 1.5 counts per bin with white noise of ±1.
    #[test]
    fn the_window_skips_the_direct_return_and_keeps_the_whole_object() {
        let cap = capture(4096, |k, t| {
            let direct = 5000.0 * (-(t as f32) / 40.0).exp();
            let object = if (1900..2300).contains(&t) { 6.0 } else { 0.0 };
            // White noise, uniform in [-1, 1), from a counter-based hash.
            let h = nlos_core::rng::mix64(((k as u64) << 32) | t as u64);
            let noise = (h >> 11) as f32 / (1u64 << 53) as f32 * 2.0 - 1.0;
            1.5 + direct + object + noise
        });
        let w = signal_window(&cap).unwrap();
        let [a, b] = w.bins;
        assert!(w.direct_end.is_some_and(|e| e < 1900), "{w:?}");
        assert!(a <= 1900 && a >= w.direct_end.unwrap(), "{w:?}");
        assert!((2300..=4096).contains(&b) && b < 2600, "{w:?}");
    }

    #[test]
    fn a_render_without_direct_return_is_cut_around_its_signal_and_flat_data_is_none() {
        let cap = capture(
            2048,
            |_, t| if (800..900).contains(&t) { 1e-6 } else { 0.0 },
        );
        let w = signal_window(&cap).unwrap();
        assert_eq!(w.direct_end, None);
        assert!(w.bins[0] < 800 && w.bins[0] > 700 && w.bins[1] > 900 && w.bins[1] < 1000);
        assert_eq!(signal_window(&capture(2048, |_, _| 3.0)), None);
    }
}
