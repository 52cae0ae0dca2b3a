//! # nlos-calib
//!
//! Calibration of a SPAD/TCSPC NLOS set-up from its **direct returns**: the light that
//! goes laser origin o → wall spot l → detector origin d with no hidden bounce.
//!
//! * **Jitter** ([`fit_jitter`]): Poisson maximum-likelihood fit of the timing response
//!   of Eq. S19–S21 (with bias b, time shift and amplitude, Eq. S18) to measured
//!   instrument-response histograms; Fisher standard errors; deviance, χ²/dof and BIC
//!   against alternative tails (a second exponential, an exponentially modified
//!   Gaussian, a two-component tail).
//! * **Peak timing** ([`fit_peak`]): sub-bin ML shift of the jitter template.
//! * **Wall pose** ([`fit_wall`]): closed-form range on each galvo ray from its direct
//!   path |l−o| + |d−l|, RANSAC plane, refinement of normal, offset (and optionally
//!   time zero) against the path lengths, covariance from the Jacobian.
//! * **Galvo model** ([`galvo`]): mirror order, separation and per-axis offsets, given
//!   in a galvo-parameter file or fitted jointly with the wall and chosen by BIC.
//! * **Γ map and z_max** ([`gamma_from_direct`], [`z_max`]): Eq. S14 from the
//!   direct-return counts, Eq. S17 with the area Jacobian S16 leaves out.
//! * **Wall mis-calibration** ([`miscal`]): the wall rotated about the scanner (the
//!   supplement's Fig. S3 ablation), and the scan-point displacement it causes.
//! * **Applying** a calibration to a measured capture ([`apply`]): scan points onto the
//!   calibrated wall, time zero, the Γ map, and the calibration's delay uncertainty.
//! * **[`calibrate`]** ties these together into a serialisable [`Calibration`]
//!   (`calibration.json`).
//!
//! The derivations are in `docs/calibration.md`.
//!
//! ```
//! use nlos_calib::{calibrate, CalibrateOptions, Plane, synth};
//! use nlos_core::{DVec3, JitterModel, PathTiming, TimeAxis};
//!
//! // A wall 1 m in front of the scanner, tilted 5° about y.
//! let t = 5f64.to_radians();
//! let wall = Plane { normal: DVec3::new(t.sin(), 0.0, -t.cos()), offset: 1.0 * t.cos() };
//! let (o, d) = (DVec3::ZERO, DVec3::new(0.05, 0.0, 0.0));
//! let opts = synth::SynthOptions {
//!     photons_per_point: 2000.0,
//!     bias_per_bin: 0.01,
//!     jitter: JitterModel::from_bins(300.0, 17.0, 30.0, 0.05, 2.0, 4.0),
//!     outlier_fraction: 0.0,
//!     missed_fraction: 0.0,
//!     time_zero_m: 0.0,
//!     time: TimeAxis::from_ps(1024, 4.0, 5000.0, PathTiming::IncludeDeviceLegs),
//!     seed: 1,
//! };
//! let rays = synth::scan_rays([4, 4], [0.2, 0.2]);
//! let (capture, _truth) = synth::direct_return_capture(&wall, o, d, &rays, &opts).unwrap();
//! let cal = calibrate(&capture, o, d, &CalibrateOptions {
//!     jitter: Some(opts.jitter),
//!     ..Default::default()
//! }).unwrap();
//! let angle = cal.wall.normal.dot(wall.normal).clamp(-1.0, 1.0).acos().to_degrees();
//! assert!(angle < 0.5, "normal off by {angle}°");
//! assert!((cal.wall.offset - wall.offset).abs() < 2e-3);
//! let json = cal.to_json().unwrap();
//! assert!(json.contains("\"normal\""));
//! ```

pub mod apply;
mod calibration;
mod correlated;
mod error;
pub mod galvo;
pub mod gamma;
pub mod jitter;
pub mod miscal;
pub mod optim;
pub mod peak;
pub mod synth;
pub mod timezero;
pub mod wall;

pub use calibration::{
    calibrate, calibrate_beams, calibrate_galvo, calibrate_rays, calibrate_voltages,
    CalibrateOptions, Calibration, CalibrationQuality, Plausibility, PointCalibration, PointStatus,
    TimeZeroSource, WallPose,
};
pub use error::CalibError;
pub use galvo::{
    fit_galvo_wall, BeamRay, GalvoGeometry, GalvoReport, GalvoSpec, MirrorOrder, Setting,
};
pub use gamma::{gamma_from_direct, hemisphere_signal_per_gamma, z_max, ZMaxForm};
pub use jitter::{
    fit_jitter, AuthorsJitterFit, Estimate, JitterFit, JitterFitOptions, JitterStdErr, ModelFit,
    TailModel, TailSummary,
};
pub use peak::{fit_peak, PeakFit, PeakOptions};
pub use timezero::{time_zero_from_table, TimeZeroTable};
pub use wall::{
    fit_wall, fit_wall_on, galvo_direction, range_on_ray, BeamStart, GalvoModel, Nuisance, Plane,
    RayObservation, ResidualModel, TimeZero, TimeZeroCorrelation, WallFit, WallFitOptions,
};
