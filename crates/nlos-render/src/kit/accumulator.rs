//! The per-transient histogram with exact-overlap binning, and what one transient's
//! integration hands back to the dispatcher.

/// What one transient's integration produced.
pub(crate) struct TransientResult {
    pub acc: Accumulator,
    pub three_bounce: Option<Vec<f64>>,
    pub std_error: Option<Vec<f64>>,
    pub total_std_error: f64,
    pub shadow_rays: u64,
    pub continuation_rays: u64,
    pub paths: u64,
    pub depth_map_decisions: u64,
}

/// A histogram over the time axis plus the energy that fell before and after it.
#[derive(Debug, Clone)]
pub(crate) struct Accumulator {
    pub bins: Vec<f64>,
    pub before: f64,
    pub after: f64,
}

impl Accumulator {
    pub fn new(bins: usize) -> Self {
        Self {
            bins: vec![0.0; bins],
            before: 0.0,
            after: 0.0,
        }
    }

    /// Adds `w` to bin `i` (any integer; outside the window it is booked before/after).
    #[inline]
    fn add(&mut self, i: i64, w: f64) {
        if i < 0 {
            self.before += w;
        } else if i as usize >= self.bins.len() {
            self.after += w;
        } else {
            self.bins[i as usize] += w;
        }
    }

    /// A Dirac at bin coordinate `u`: all of `w` in the bin containing it (its exact
    /// integral over each bin).
    #[inline]
    pub fn deposit_delta(&mut self, u: f64, w: f64) {
        self.add(u.floor() as i64, w);
    }

    /// A unit-area tent of half-width one bin centred at bin coordinate `u` (the Monte
    /// Carlo splat): linear interpolation between the two nearest bin centres, so the
    /// mean arrival is preserved and a flat surface gives no comb.
    #[inline]
    pub fn deposit_tent(&mut self, u: f64, w: f64, out: &mut impl FnMut(i64, f64)) {
        let x = u - 0.5;
        let i0 = x.floor();
        let fr = x - i0;
        let i0 = i0 as i64;
        self.add(i0, w * (1.0 - fr));
        self.add(i0 + 1, w * fr);
        out(i0, w * (1.0 - fr));
        out(i0 + 1, w * fr);
    }

    /// Spreads `w` over bin coordinates with the triangular density of a linear function
    /// on a triangle whose vertex values are `u` (exact overlap per bin). For path length
    /// linear over a planar piece with vertex values a ≤ b ≤ c, the measure of the set
    /// {path ≤ t} has the CDF F(t) = (t−a)²/((c−a)(b−a)) on [a, b] and
    /// 1 − (c−t)²/((c−a)(c−b)) on [b, c].
    pub fn deposit_triangular(&mut self, mut u: [f64; 3], w: f64) {
        u.sort_by(f64::total_cmp);
        let [a, b, c] = u;
        let n = self.bins.len() as f64;
        if c - a < 1e-9 {
            self.deposit_delta(0.5 * (a + c), w);
            return;
        }
        let cdf = |t: f64| -> f64 {
            if t <= a {
                0.0
            } else if t >= c {
                1.0
            } else if t <= b {
                (t - a) * (t - a) / ((c - a) * (b - a))
            } else {
                1.0 - (c - t) * (c - t) / ((c - a) * (c - b))
            }
        };
        let f0 = cdf(0.0);
        let fn_ = cdf(n);
        self.before += w * f0;
        self.after += w * (1.0 - fn_);
        if c <= 0.0 || a >= n {
            return;
        }
        let i_lo = a.max(0.0).floor() as usize;
        let i_hi = (c.min(n).ceil() as usize).min(self.bins.len());
        let mut prev = cdf(i_lo as f64);
        for i in i_lo..i_hi {
            let next = cdf((i + 1) as f64);
            self.bins[i] += w * (next - prev);
            prev = next;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangular_deposit_conserves_and_matches_cdf() {
        let mut a = Accumulator::new(10);
        a.deposit_triangular([-1.3, 2.2, 12.5], 2.0);
        let s: f64 = a.bins.iter().sum();
        assert!((s + a.before + a.after - 2.0).abs() < 1e-12);
        assert!(a.before > 0.0 && a.after > 0.0);
        // Symmetric case: mass either side of the mode is half.
        let mut b = Accumulator::new(10);
        b.deposit_triangular([2.0, 5.0, 8.0], 1.0);
        let left: f64 = b.bins[..5].iter().sum();
        assert!((left - 0.5).abs() < 1e-12);
    }

    #[test]
    fn tent_preserves_mean() {
        let mut a = Accumulator::new(10);
        a.deposit_tent(3.8, 1.0, &mut |_, _| {});
        let mean: f64 = a
            .bins
            .iter()
            .enumerate()
            .map(|(i, v)| (i as f64 + 0.5) * v)
            .sum();
        assert!((mean - 3.8).abs() < 1e-12);
    }
}
