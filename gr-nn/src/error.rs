//! The error type of `gr-nn`: every failure a user can cause says what was expected and what
//! was given.

use std::path::PathBuf;

use gr_core::GrError;

/// Errors of `gr-nn` operations.
#[derive(Debug, thiserror::Error)]
pub enum NnError {
    /// An error of the tape or of another `gr-core` operation.
    #[error(transparent)]
    Core(#[from] GrError),
    /// An array has the wrong shape.
    #[error("{what}: expected shape {expected}, got {got}")]
    Shape {
        /// Which array.
        what: String,
        /// The expected shape.
        expected: String,
        /// The actual shape.
        got: String,
    },
    /// A configuration value is out of its range.
    #[error("invalid {name}: {why}")]
    InvalidParameter {
        /// The parameter.
        name: String,
        /// Why it is invalid.
        why: String,
    },
    /// A convolution backend was asked for that this CPU does not support.
    #[error("the {backend:?} convolution backend cannot run here: {why}")]
    BackendUnavailable {
        /// The backend asked for.
        backend: crate::conv::ConvBackend,
        /// Why it cannot run.
        why: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A safetensors file is malformed or does not hold what was asked for.
    #[error("{path}: {why}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong (naming the tensor where there is one).
        why: String,
    },
}

impl NnError {
    /// A [`NnError::Shape`] from shapes printed with `{:?}`.
    pub(crate) fn shape(what: impl Into<String>, expected: &[usize], got: &[usize]) -> Self {
        NnError::Shape {
            what: what.into(),
            expected: format!("{expected:?}"),
            got: format!("{got:?}"),
        }
    }

    /// A [`NnError::InvalidParameter`].
    pub(crate) fn invalid(name: impl Into<String>, why: impl Into<String>) -> Self {
        NnError::InvalidParameter {
            name: name.into(),
            why: why.into(),
        }
    }
}

/// Result with [`NnError`].
pub type Result<T, E = NnError> = std::result::Result<T, E>;
