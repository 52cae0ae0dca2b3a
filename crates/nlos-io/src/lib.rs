//! # nlos-io
//!
//! Files in and out of nlos:
//!
//! - [`mat`]: MATLAB `.mat` files, v5 (with compressed variables) and v7.3 (HDF5).
//! - [`import`]: the real recordings as [`nlos_core::Capture`]s: Stanford's LCT
//!   confocal captures and the Onsite checkerboard capture, plus [`import::load_any`].
//! - [`hdf5`]: captures in y-tal 0.20's HDF5 layout (readable by `tal.io.read_capture`).
//! - [`image`]: PNG previews with a perceptual colour map and single-channel EXR.
//! - [`rows`] and [`assemble`]: row files (checkpoints, shards) and the final captures,
//!   previews and record written from them.
//! - [`generic`]: a lab's own files: histograms as an N × T or T × N array in .npy, CSV,
//!   .mat or HDF5, with spot positions or galvo voltages (docs/io.md, "Generic captures").
//! - [`describe`]: the human-readable summary behind `nlos info FILE`.
//!
//! Every function returns `Result<_, IoError>`; errors name the file and, where it
//! applies, the variable or dataset. Writes are atomic: output goes to a temporary file
//! in the destination folder and is renamed into place, so a failure leaves no partial
//! file behind.
//!
//! ```
//! use nlos_core::{Capture, CaptureMode, PathTiming, ScanPoints, TimeAxis, DVec3};
//!
//! let time = TimeAxis::from_ps(64, 4.0, 0.0, PathTiming::ExcludeDeviceLegs);
//! let wall = ScanPoints::grid_on_plane(DVec3::ZERO, DVec3::Z, DVec3::X, [1.0, 1.0], [4, 3]);
//! let mut cap = Capture::zeros(CaptureMode::Confocal, DVec3::Z, DVec3::Z,
//!     wall.clone(), wall, time).unwrap();
//! cap.transient_mut(5)[10] = 7.0;
//!
//! let dir = tempfile::tempdir().unwrap();
//! let file = dir.path().join("cap.h5");
//! nlos_io::hdf5::write_capture(&file, &cap).unwrap();
//! let back = nlos_io::load_any(&file).unwrap();
//! assert_eq!(back, cap);
//! assert!(nlos_io::describe(&back).contains("confocal"));
//! ```

pub mod assemble;
mod describe;
mod error;
pub mod figure;
pub mod generic;
pub mod h5stream;
pub mod hdf5;
pub mod image;
pub mod import;
pub mod mat;
pub mod rows;

pub use describe::describe;
pub use error::IoError;
pub use import::load_any;

use std::io::{BufWriter, Write};

/// Largest capture a reader will allocate: 8 GiB of f32 samples (nlos-core's default,
/// which it does not export).
pub const CAPTURE_LIMIT_BYTES: u128 = 8 << 30;
use std::path::Path;

/// Checks that `path` is a regular file of at most the limit for its kind
/// (`nlos_core::limits`: `binary` files are read whole, text files have the text limit)
/// and returns its length. `what` names the expected content in the error.
pub fn check_input(path: &Path, what: &str, binary: bool) -> Result<u64, IoError> {
    use nlos_core::limits;
    let meta = std::fs::metadata(path).map_err(|e| IoError::io(path, e))?;
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok();
    let budget = limits::memory_budget_bytes(meminfo.as_deref());
    let limit = if binary {
        limits::binary_limit_bytes(budget)
    } else {
        limits::text_limit_bytes(budget)
    };
    limits::check_input(&meta, limit, what).map_err(|e| IoError::Input {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })
}

/// Writes a file atomically: `fill` writes into a temporary file in the destination's
/// folder, which is then renamed over `path`. On any error the temporary file is removed
/// and `path` is untouched.
pub fn write_atomic(
    path: &Path,
    fill: impl FnOnce(&mut BufWriter<&mut std::fs::File>) -> std::io::Result<()>,
) -> Result<(), IoError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let io = |e| IoError::io(path, e);
    let mut tmp = tempfile::Builder::new()
        .prefix(".nlos-partial-")
        .tempfile_in(dir)
        .map_err(io)?;
    {
        let mut w = BufWriter::new(tmp.as_file_mut());
        fill(&mut w).map_err(io)?;
        w.flush().map_err(io)?;
    }
    tmp.as_file().sync_all().map_err(io)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        // tempfile creates 0600; give the result the usual permissions of a new file.
        std::fs::set_permissions(tmp.path(), std::fs::Permissions::from_mode(0o644)).map_err(io)?;
    }
    tmp.persist(path).map_err(|e| IoError::io(path, e.error))?;
    Ok(())
}

/// [`write_atomic`] of a text (a report, a run record, a cell of a sweep).
pub fn write_text_atomic(path: &Path, text: &str) -> Result<(), IoError> {
    write_atomic(path, |w| w.write_all(text.as_bytes()))
}
