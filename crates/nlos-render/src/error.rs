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
    /// Not even one transient fits the memory budget of [`crate::driver::Driver`].
    #[error("memory budget of {memory_limit} bytes is below one transient's working set ({per_transient} bytes)")]
    Budget {
        memory_limit: u64,
        per_transient: u64,
    },
    /// [`crate::validation::subsample`] was asked for a grid of zero points.
    #[error("the validation grid must have at least 1 point per side")]
    ValidationGrid,
    /// Rendering one row of a validation (or its reference, `full`) failed.
    #[error("rendering {label}")]
    ValidationRow {
        label: String,
        #[source]
        source: Box<RenderError>,
    },
    /// The full model of a validation renders no signal.
    #[error("the full model renders no signal on this scene: nothing to compare against")]
    NoSignal,
    /// A validation row could not be compared with the full model.
    #[error("{name}: {detail}")]
    Compare { name: String, detail: String },
    /// A field of the dataset spec file `file` is out of range.
    #[error("{file}: {detail}")]
    DatasetSpec { file: String, detail: String },
    /// The local thread pool could not be created.
    #[error("could not build a thread pool of {threads} threads")]
    ThreadPool {
        threads: usize,
        #[source]
        source: rayon::ThreadPoolBuildError,
    },
}
