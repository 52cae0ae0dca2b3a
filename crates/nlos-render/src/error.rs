//! The error type of the render crate.

use thiserror::Error;

/// Everything [`crate::render()`] can refuse or fail on, with the context needed to fix it.
#[derive(Debug, Error)]
pub enum RenderError {
    /// A capture could not be allocated or a sensor model is invalid.
    #[error(transparent)]
    Core(#[from] nlos_core::CoreError),
    /// The scene's geometry is unusable (mismatched arrays, non-finite vertices, ...).
    #[error("invalid geometry: {0}")]
    Geometry(String),
    /// The render settings are contradictory or out of range.
    #[error("invalid render settings: {0}")]
    Settings(String),
    /// Γ(s) (Eq. S14) cannot be evaluated as requested.
    #[error("invalid Gamma map: {0}")]
    Gamma(String),
    /// The local thread pool could not be created.
    #[error("could not build a thread pool of {threads} threads")]
    ThreadPool {
        threads: usize,
        #[source]
        source: rayon::ThreadPoolBuildError,
    },
}
