use thiserror::Error;

/// Errors of the reconstruction crate. Each variant says which input was wrong and why.
#[derive(Debug, Error)]
pub enum FitError {
    /// The capture's geometry does not suit the chosen method (e.g. f-k on a circle scan).
    #[error("{method} needs {need}, but the capture {got}")]
    Unsupported {
        method: &'static str,
        need: &'static str,
        got: String,
    },
    /// A reconstruction parameter is out of range.
    #[error("invalid parameter `{name}`: {why}")]
    Param { name: &'static str, why: String },
    /// The capture is malformed (lengths, non-finite samples, degenerate wall).
    #[error("invalid capture: {0}")]
    Capture(String),
    /// The requested working set would not fit the memory budget.
    #[error("{what} needs {bytes} bytes, over the limit of {limit} bytes")]
    TooLarge {
        what: &'static str,
        bytes: u128,
        limit: u128,
    },
    /// An error from nlos-core (e.g. an invalid jitter model).
    #[error(transparent)]
    Core(#[from] nlos_core::CoreError),
}
