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
    /// A plant that cannot be used: a malformed plant file or expression, an
    /// unreadable file, an f0 that is not smooth or finite where it is used.
    /// The message is complete (it may span lines, e.g. a caret under an
    /// expression).
    #[error("{0}")]
    Plant(String),
    /// A state, control or cost became non-finite during a run.
    #[error("plant '{plant}' ({formula}), controller {controller}: {what} at x = {x}")]
    NonFinite {
        plant: String,
        formula: String,
        controller: String,
        what: String,
        /// The state, as [`crate::vector::State`] prints it.
        x: String,
    },
    /// Reading or writing a file.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl Error {
    /// [`Error::NonFinite`] for `problem`'s plant and controller `controller`.
    pub fn non_finite(
        problem: &crate::problem::Problem,
        controller: &str,
        what: impl Into<String>,
        x: &[f64],
    ) -> Self {
        Error::NonFinite {
            plant: problem.plant.name().to_string(),
            formula: problem.plant.formula(),
            controller: controller.to_string(),
            what: what.into(),
            x: crate::vector::State::from_slice(x).to_string(),
        }
    }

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
