//! One error type for the crate, and its `Result` alias.

use std::path::PathBuf;

/// Everything that can go wrong in mpclab, from bad input to I/O.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A value given by the user (flag, config) is out of range or malformed.
    #[error("invalid {what}: {why}")]
    Invalid { what: &'static str, why: String },
    /// An unknown name (plant, controller).
    #[error("unknown {kind} '{name}' (expected one of: {expected})")]
    Unknown {
        kind: &'static str,
        name: String,
        expected: String,
    },
    /// Interpolation data that cannot be fitted (too few points, not increasing, NaN).
    #[error("spline fit: {0}")]
    Spline(&'static str),
    /// A numerical routine produced a non-finite value where none may appear.
    #[error("numerical failure: {0}")]
    Numerical(String),
    /// Reading or writing a file.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl Error {
    /// Shorthand for [`Error::Invalid`].
    pub fn invalid(what: &'static str, why: impl Into<String>) -> Self {
        Error::Invalid {
            what,
            why: why.into(),
        }
    }
}

/// The crate's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;
