//! The bindings' one error type and its Python exceptions.
//!
//! Library errors keep their messages (the file, the field, the JSON path) and become
//! subclasses of `nlos.NlosError`; a bad argument becomes `ValueError`. The message is the
//! whole chain of causes, as the CLI prints it (`{:#}`).

use pyo3::exceptions::{PyException, PyValueError};
use pyo3::PyErr;
use thiserror::Error;

pyo3::create_exception!(
    nlos,
    NlosError,
    PyException,
    "Base class of the errors nlos raises."
);
pyo3::create_exception!(
    nlos,
    FileError,
    NlosError,
    "A capture, calibration or scene file could not be read or written (names the file and the field)."
);
pyo3::create_exception!(
    nlos,
    SceneError,
    NlosError,
    "A scene that does not compile (names the scene and the JSON path)."
);
pyo3::create_exception!(
    nlos,
    RenderError,
    NlosError,
    "The renderer refused or failed on a scene."
);
pyo3::create_exception!(
    nlos,
    ReconstructError,
    NlosError,
    "A reconstruction that does not suit the capture or its parameters."
);
pyo3::create_exception!(
    nlos,
    CalibrationError,
    NlosError,
    "Calibration from direct returns failed, or a calibration does not fit the capture."
);
pyo3::create_exception!(
    nlos,
    DiagnoseError,
    NlosError,
    "A diagnosis that cannot be made from the simulation and measurement given."
);
pyo3::create_exception!(
    nlos,
    CompareError,
    NlosError,
    "Two captures that cannot be compared (different geometry or time conventions)."
);

/// Everything the bindings can fail on.
#[derive(Debug, Error)]
pub enum BindError {
    #[error(transparent)]
    Io(#[from] nlos_io::IoError),
    #[error(transparent)]
    Scene(#[from] nlos_render::scene::SceneError),
    #[error("rendering {what}")]
    Render {
        what: String,
        #[source]
        source: nlos_render::RenderError,
    },
    #[error("reconstructing with {method}")]
    Fit {
        method: &'static str,
        #[source]
        source: nlos_fit::FitError,
    },
    #[error("{what}")]
    Calib {
        what: String,
        #[source]
        source: nlos_calib::CalibError,
    },
    #[error("{what}")]
    Diagnose {
        what: String,
        #[source]
        source: nlos_diagnose::DiagnoseError,
    },
    #[error("{0}")]
    Compare(String),
    /// A capture built from Python fields that nlos-core refuses.
    #[error("invalid capture: {0}")]
    Capture(#[from] nlos_core::CoreError),
    /// An argument out of range or of the wrong shape.
    #[error("{0}")]
    Invalid(String),
}

/// The message and its causes, "outer: inner: innermost", skipping a cause whose text
/// the message already holds (thiserror's transparent and `{source}` variants).
pub fn chain(e: &dyn std::error::Error) -> String {
    let mut msg = e.to_string();
    let mut cur = e.source();
    while let Some(s) = cur {
        let t = s.to_string();
        if !msg.contains(&t) {
            msg.push_str(": ");
            msg.push_str(&t);
        }
        cur = s.source();
    }
    msg
}

impl From<BindError> for PyErr {
    fn from(e: BindError) -> PyErr {
        let msg = chain(&e);
        match e {
            BindError::Io(_) => FileError::new_err(msg),
            BindError::Scene(_) => SceneError::new_err(msg),
            BindError::Render { .. } => RenderError::new_err(msg),
            BindError::Fit { .. } => ReconstructError::new_err(msg),
            BindError::Calib { .. } => CalibrationError::new_err(msg),
            BindError::Diagnose { .. } => DiagnoseError::new_err(msg),
            BindError::Compare(_) => CompareError::new_err(msg),
            BindError::Capture(_) | BindError::Invalid(_) => PyValueError::new_err(msg),
        }
    }
}

pub fn invalid(msg: impl Into<String>) -> BindError {
    BindError::Invalid(msg.into())
}
