use thiserror::Error;

/// Everything that can go wrong while calibrating. Each variant says what was being
/// done and with which input, so a caller can show the whole chain.
#[derive(Debug, Error)]
pub enum CalibError {
    /// A histogram, window or option that cannot be fitted as given.
    #[error("invalid input to {what}: {detail}")]
    InvalidInput { what: &'static str, detail: String },
    /// The optimiser found no finite likelihood (e.g. a histogram of zeros).
    #[error("fit of {what} did not converge: {detail}")]
    FitFailed { what: &'static str, detail: String },
    /// Too few usable scan points for a plane (after missed spots and outliers).
    #[error("wall fit needs at least {needed} usable scan points, got {got} ({detail})")]
    TooFewPoints {
        needed: usize,
        got: usize,
        detail: String,
    },
    /// A singular normal matrix: the scan geometry does not constrain the parameters.
    #[error("degenerate geometry in {what}: {detail}")]
    Degenerate { what: &'static str, detail: String },
    /// A calibration whose time zero is not a finite path length.
    #[error("calibration time_zero_m is {value}: expected a finite path length (m)")]
    TimeZero { value: f64 },
    /// A calibration of another scan than the capture it is applied to.
    #[error("calibration has {calibration} scan points, the capture {capture}: they must come from the same scan")]
    OtherScan { calibration: usize, capture: usize },
    /// A fit that converged to something no real set-up looks like.
    #[error("implausible calibration: {detail}")]
    Implausible { detail: String },
    /// A galvo-parameter file that cannot be used: which file, which field, what was
    /// expected and what was found.
    #[error("galvo file {file}: `{field}`: expected {expected}, found {found}")]
    GalvoFile {
        file: String,
        field: String,
        expected: String,
        found: String,
    },
    /// Errors from nlos-core objects (time axis, sensor model).
    #[error(transparent)]
    Core(#[from] nlos_core::CoreError),
}

pub(crate) fn invalid(what: &'static str, detail: impl Into<String>) -> CalibError {
    CalibError::InvalidInput {
        what,
        detail: detail.into(),
    }
}
