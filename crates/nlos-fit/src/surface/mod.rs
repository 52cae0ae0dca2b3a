//! Analysis by synthesis: the hidden surface and the instrument fitted to a capture with
//! the full forward model (Eq. S13 with the sensor of Eq. S18–S21), for any scan pattern.

pub mod capture;
pub mod dual;
pub mod init;
pub mod lbfgs;
pub mod model;
pub mod solve;

pub use capture::{
    default_beam_radius, fit_capture, fit_capture_choosing, fitted_counts, geometric_gain,
    material_name, report_json, scene_files, vuong_z, CaptureFit, CaptureFitOptions, MaterialTrial,
    SceneFiles,
};
pub use model::{evaluate, expected_counts, HeightField, Instrument, Problem, SurfaceMaterial};
pub use solve::{
    fit_surface, resample, FitResult, FitSettings, FittedInstrument, IterLog, LambdaChoice,
};
