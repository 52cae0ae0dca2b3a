use thiserror::Error;

/// Everything that can go wrong while diagnosing a mismatch.
#[derive(Debug, Error)]
pub enum DiagnoseError {
    /// The simulation and the measurement do not describe the same scan.
    #[error("simulation and measurement do not match: {0}")]
    Mismatch(String),
    /// An input that cannot be diagnosed as given (empty, negative counts, NaN...).
    #[error("invalid input to {what}: {detail}")]
    InvalidInput { what: &'static str, detail: String },
    /// The likelihood could not be evaluated (e.g. a model of zeros).
    #[error("fit of {what} failed: {detail}")]
    FitFailed { what: String, detail: String },
}
