use crate::{CoreError, M_PER_PS};
use serde::{Deserialize, Serialize};

/// Whether the device legs |l−o| and |d−s| count in a transient's path time
/// (y-tal's `t_accounts_first_and_last_bounces`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PathTiming {
    /// t = (|l−o| + |p−l| + |s−p| + |d−s|)/c, as in Eq. S13.
    IncludeDeviceLegs,
    /// t = (|p−l| + |s−p|)/c: the wall-to-wall part only (what LCT/f-k expect).
    ExcludeDeviceLegs,
}

impl PathTiming {
    pub fn includes_device_legs(self) -> bool {
        matches!(self, PathTiming::IncludeDeviceLegs)
    }
    pub fn from_bool(accounts_first_and_last: bool) -> Self {
        if accounts_first_and_last {
            PathTiming::IncludeDeviceLegs
        } else {
            PathTiming::ExcludeDeviceLegs
        }
    }
}

/// A uniform histogram axis in optical path length (metres).
///
/// Bin `i` covers path lengths `[t_start_m + i·bin_width_m, t_start_m + (i+1)·bin_width_m)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimeAxis {
    pub bins: usize,
    pub bin_width_m: f64,
    pub t_start_m: f64,
    pub timing: PathTiming,
}

impl TimeAxis {
    pub fn new(
        bins: usize,
        bin_width_m: f64,
        t_start_m: f64,
        timing: PathTiming,
    ) -> Result<Self, CoreError> {
        if bins == 0 {
            return Err(CoreError::TimeAxis("bins must be at least 1".into()));
        }
        if !(bin_width_m.is_finite() && bin_width_m > 0.0) {
            return Err(CoreError::TimeAxis(format!(
                "bin width must be a positive finite number of metres, got {bin_width_m}"
            )));
        }
        if !t_start_m.is_finite() {
            return Err(CoreError::TimeAxis(format!(
                "t_start must be finite, got {t_start_m}"
            )));
        }
        Ok(Self {
            bins,
            bin_width_m,
            t_start_m,
            timing,
        })
    }

    /// Convenience constructor from picoseconds (panics never; invalid input is clamped
    /// by `new`'s checks only when called through [`TimeAxis::new`]).
    pub fn from_ps(bins: usize, bin_width_ps: f64, t_start_ps: f64, timing: PathTiming) -> Self {
        Self {
            bins,
            bin_width_m: bin_width_ps * M_PER_PS,
            t_start_m: t_start_ps * M_PER_PS,
            timing,
        }
    }

    pub fn bin_width_ps(&self) -> f64 {
        self.bin_width_m / M_PER_PS
    }

    pub fn t_end_m(&self) -> f64 {
        self.t_start_m + self.bins as f64 * self.bin_width_m
    }

    /// Continuous bin coordinate of a path length: bin `i` spans `[i, i+1)`.
    #[inline]
    pub fn bin_coord(&self, path_m: f64) -> f64 {
        (path_m - self.t_start_m) / self.bin_width_m
    }

    /// Centre of bin `i` in metres of path.
    #[inline]
    pub fn bin_centre_m(&self, i: usize) -> f64 {
        self.t_start_m + (i as f64 + 0.5) * self.bin_width_m
    }
}
