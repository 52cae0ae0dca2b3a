//! The direct (first-bounce) return o → l → d.
//!
//! A pulse lights the spot l; the detector at d looks at s. Only when the detector looks
//! at the lit spot (l = s, e.g. confocal) does it see the spot itself:
//! Φ = N_o (ρ/π) (ω_l→d·n_l) A_d / |l−d|² (Eq. S1–S2 with the detector's solid angle of
//! Eq. S8–S10), arriving at path |l−o| + |d−l| whatever the time axis's `PathTiming`
//! (the device legs always count for this return). Assumption: for l ≠ s the spot is
//! outside the detector's field of view, so the direct return is zero.
//!
//! The direct return arrives long before the hidden-scene signal (its path includes both
//! device legs), so it gets its own time axis: the scene's bin width, counting the
//! device legs, from 256 bins before the earliest direct path to 1024 bins after the
//! latest (room for the jitter's tail).

use crate::error::RenderError;
use crate::kit::Accumulator;
use crate::world::{Gamma, RenderJob};
use nlos_core::{Capture, PathTiming, TimeAxis};
use std::f64::consts::PI;

/// Bins kept before the earliest and after the latest direct path.
const BINS_BEFORE: f64 = 256.0;
const BINS_AFTER: f64 = 1024.0;

/// The time axis of the direct-return capture (device legs counted).
pub(crate) fn direct_time_axis(job: &RenderJob, empty: &Capture) -> Result<TimeAxis, RenderError> {
    let o = job.setup.laser_origin;
    let d = job.setup.sensor_origin;
    let bw = job.setup.time.bin_width_m;
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for k in 0..empty.n_transients() {
        let ((l, _), _) = empty.pair_points(k);
        let path = (l - o).length() + (d - l).length();
        lo = lo.min(path);
        hi = hi.max(path);
    }
    let first = ((lo / bw) - BINS_BEFORE).floor().max(0.0);
    let last = ((hi / bw) + BINS_AFTER).ceil();
    let bins = (last - first) as usize;
    Capture::check_size(
        empty.n_transients(),
        bins,
        nlos_core::DEFAULT_CAPTURE_LIMIT_BYTES,
    )?;
    Ok(TimeAxis::new(
        bins,
        bw,
        first * bw,
        PathTiming::IncludeDeviceLegs,
    )?)
}

/// The direct return of every transient (before the sensor).
pub(crate) fn render_direct(job: &RenderJob, empty: &Capture) -> Result<Capture, RenderError> {
    let Gamma::FromGeometry {
        photons_per_pulse,
        detector_area_m2,
        ..
    } = job.gamma
    else {
        return Err(RenderError::Gamma(
            "the direct return needs Gamma::FromGeometry".into(),
        ));
    };
    let time = direct_time_axis(job, empty)?;
    let mut cap = Capture::zeros(
        empty.mode,
        empty.laser_origin,
        empty.sensor_origin,
        empty.lasers.clone(),
        empty.sensors.clone(),
        time,
    )?;
    let o = job.setup.laser_origin;
    let d = job.setup.sensor_origin;
    let rho = job.wall.albedo;
    for k in 0..cap.n_transients() {
        let ((l, nl), (s, _)) = cap.pair_points(k);
        if l != s {
            continue;
        }
        let ld = d - l;
        let r2 = ld.length_squared();
        // Φ = N_o (ρ/π) (ω_l→d·n_l) A_d / |l−d|²
        let phi =
            photons_per_pulse * (rho / PI) * (ld / r2.sqrt()).dot(nl).max(0.0) * detector_area_m2
                / r2;
        let path = (l - o).length() + r2.sqrt();
        let mut acc = Accumulator::new(time.bins);
        acc.deposit_delta(time.bin_coord(path), phi);
        cap.transient_mut(k)
            .iter_mut()
            .zip(&acc.bins)
            .for_each(|(o, &v)| *o = v as f32);
    }
    Ok(cap)
}
