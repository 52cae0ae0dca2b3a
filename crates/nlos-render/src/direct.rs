//! The direct (first-bounce) return o → l → d.
//!
//! A pulse lights the spot l; the detector at d looks at s. Only when the detector looks
//! at the lit spot (l = s, e.g. confocal) does it see the spot itself:
//! Φ = N_o (ρ/π) (ω_l→d·n_l) A_d / |l−d|² (Eq. S1–S2 with the detector's solid angle of
//! Eq. S8–S10), arriving at path |l−o| + |d−l| whatever the time axis's `PathTiming`
//! (the device legs always count for this return). Assumption: for l ≠ s the spot is
//! outside the detector's field of view, so the direct return is zero.

use crate::error::RenderError;
use crate::render::Accumulator;
use crate::world::{Gamma, RenderJob};
use nlos_core::Capture;
use std::f64::consts::PI;

/// The direct return of every transient (before the sensor).
pub(crate) fn render_direct(job: &RenderJob, empty: &Capture) -> Result<Capture, RenderError> {
    let Gamma::FromGeometry {
        photons_per_pulse,
        detector_area_m2,
        ..
    } = job.gamma
    else {
        return Err(RenderError::Gamma("the direct return needs Gamma::FromGeometry".into()));
    };
    let mut cap = empty.clone();
    let o = job.setup.laser_origin;
    let d = job.setup.sensor_origin;
    let rho = job.wall.albedo;
    let time = job.setup.time;
    for k in 0..cap.n_transients() {
        let ((l, nl), (s, _)) = cap.pair_points(k);
        if l != s {
            continue;
        }
        let ld = d - l;
        let r2 = ld.length_squared();
        // Φ = N_o (ρ/π) (ω_l→d·n_l) A_d / |l−d|²
        let phi = photons_per_pulse * (rho / PI) * (ld / r2.sqrt()).dot(nl).max(0.0) * detector_area_m2 / r2;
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
