//! # nlos-io
//!
//! Files in and out of nlos:
//!
//! - [`mat`]: MATLAB `.mat` files, v5 (with compressed variables) and v7.3 (HDF5).
//! - [`import`]: the real recordings as [`nlos_core::Capture`]s: Stanford's LCT
//!   confocal captures and the Onsite checkerboard capture, plus [`import::load_any`].
//! - [`hdf5`]: captures in y-tal 0.20's HDF5 layout (readable by `tal.io.read_capture`).
//! - [`image`]: PNG previews with a perceptual colour map and single-channel EXR.
//! - [`describe`]: the human-readable summary behind `nlos info FILE`.
//!
//! Every function returns `Result<_, IoError>`; errors name the file and, where it
//! applies, the variable or dataset. Writes are atomic: output goes to a temporary file
//! in the destination folder and is renamed into place, so a failure leaves no partial
//! file behind.
//!
//! ```
//! use nlos_io::mat::{MatArray, MatClass};
//! // MATLAB's A = [1 3 5; 2 4 6], stored column-major.
//! let a = MatArray { dims: vec![2, 3], data: vec![1., 2., 3., 4., 5., 6.], imag: None,
//!     class: MatClass::Double };
//! assert_eq!(a.at(&[1, 2]), Some(6.0)); // A(2,3)
//! ```

mod error;
pub mod mat;

pub use error::IoError;
