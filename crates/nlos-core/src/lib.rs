//! # nlos-core
//!
//! The vocabulary every other nlos crate speaks: the time axis (optical path length in
//! metres inside, picoseconds only at the edges), the relay-wall scan geometry, the
//! [`Capture`] container of transients, and the SPAD/TCSPC sensor model of Eq. S18–S21,
//! plus the small numerics every crate shares ([`numerics`]: erfc, small matrix
//! inverses, the Poisson deviance, binned kernels and their convolution).
//! This crate does no I/O (its [`limits`] judge metadata and `/proc/meminfo` text that the
//! caller reads).
//!
//! ```
//! use nlos_core::{TimeAxis, PathTiming, Capture, ScanPoints, CaptureMode};
//! use glam::DVec3;
//!
//! let time = TimeAxis::from_ps(2048, 4.0, 0.0, PathTiming::ExcludeDeviceLegs);
//! assert!((time.bin_width_m - 4e-12 * nlos_core::C_M_PER_S).abs() < 1e-12);
//! let wall = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [1.0, 1.0], [4, 4]);
//! let cap = Capture::zeros(CaptureMode::Confocal, DVec3::new(0.0, 0.0, 1.0),
//!     DVec3::new(0.0, 0.0, 1.0), wall.clone(), wall, time).unwrap();
//! assert_eq!(cap.n_transients(), 16);
//! ```

mod capture;
pub mod clock;
pub mod compare;
mod error;
pub mod limits;
pub mod numerics;
pub mod rng;
pub mod rows;
pub mod sensor;
mod time;

pub use capture::{Capture, CaptureMode, ScanPoints, DEFAULT_CAPTURE_LIMIT_BYTES};
pub use error::CoreError;
pub use sensor::{JitterModel, SensorModel};
pub use time::{PathTiming, TimeAxis};

pub use glam::DVec3;

/// Speed of light in vacuum, m/s (the y-tal and mitransient convention; the Onsite data
/// files store 3e8, which the importer honours for their own time axes).
pub const C_M_PER_S: f64 = 299_792_458.0;

/// Metres of optical path per picosecond.
pub const M_PER_PS: f64 = C_M_PER_S * 1e-12;
