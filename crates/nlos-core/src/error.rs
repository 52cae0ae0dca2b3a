use thiserror::Error;

/// Errors raised while building or validating core objects.
#[derive(Debug, Error)]
pub enum CoreError {
    #[error("invalid time axis: {0}")]
    TimeAxis(String),
    #[error("invalid scan geometry: {0}")]
    Geometry(String),
    #[error("capture of {transients} transients x {bins} bins needs {bytes} bytes, over the limit of {limit} bytes")]
    TooLarge {
        transients: usize,
        bins: usize,
        bytes: u128,
        limit: u128,
    },
    #[error("invalid sensor model: {0}")]
    Sensor(String),
    /// An input path that is not a regular file, or a file over its size limit
    /// ([`crate::limits::check_input`]).
    #[error("{0}")]
    Input(String),
    #[error("data length {got} does not match {expected} (transients x bins)")]
    DataLength { got: usize, expected: usize },
}
