//! The error type of the ablation studies.

use std::path::PathBuf;
use thiserror::Error;

/// Everything a sweep can refuse or fail on; each variant names the file or cell.
#[derive(Debug, Error)]
pub enum AblationError {
    #[error("cannot read sweep file {}", path.display())]
    ReadSpec {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A sweep file that does not parse, or a field out of range.
    #[error("sweep file {}: {detail}", path.display())]
    Spec { path: PathBuf, detail: String },
    /// A field of the sweep file whose file could not be used.
    #[error("sweep file {}: field `{field}`", path.display())]
    Field {
        path: PathBuf,
        field: &'static str,
        #[source]
        source: Box<AblationError>,
    },
    #[error("cannot read calibration {}", path.display())]
    ReadCalibration {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("calibration {}", path.display())]
    Calibration {
        path: PathBuf,
        #[source]
        source: nlos_calib::CalibError,
    },
    #[error("applying calibration {} to {}", calibration.display(), capture.display())]
    ApplyCalibration {
        calibration: PathBuf,
        capture: PathBuf,
        #[source]
        source: nlos_calib::CalibError,
    },
    #[error("cannot read scene {}", path.display())]
    ReadScene {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("rendering {}", path.display())]
    Render {
        path: PathBuf,
        #[source]
        source: nlos_render::RenderError,
    },
    /// A resume file (rendered source, cell) that cannot be read back.
    #[error("{} is damaged; delete it to render again", path.display())]
    DamagedSource {
        path: PathBuf,
        #[source]
        source: nlos_io::IoError,
    },
    #[error("cannot read cell {}", path.display())]
    ReadCell {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cell {} is damaged; delete it to recompute the cell", path.display())]
    DamagedCell {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{} holds the cells of a different sweep (see {}); use another output folder or delete it", out.display(), spec_file.display())]
    DifferentSweep { out: PathBuf, spec_file: PathBuf },
    /// The capture's wall cannot be rotated (not planar, scanner on it, ...).
    #[error("{0}")]
    Wall(String),
    #[error("reconstructing cell {cell}")]
    Reconstruct {
        cell: String,
        #[source]
        source: nlos_fit::FitError,
    },
    #[error("cannot create {}", path.display())]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write {}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("cannot start the worker threads")]
    ThreadPool(#[source] rayon::ThreadPoolBuildError),
    /// An I/O error on the sweep's resume state.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    #[error(transparent)]
    File(#[from] nlos_io::IoError),
    #[error(transparent)]
    Scene(#[from] nlos_render::scene::SceneError),
    #[error(transparent)]
    Core(#[from] nlos_core::CoreError),
    #[error(transparent)]
    Calib(#[from] nlos_calib::CalibError),
    #[error(transparent)]
    Fit(#[from] nlos_fit::FitError),
}
