//! The live dashboard (issue 4): every selected controller driven by the same
//! noise, sparklines, the execution-time table and the value-function view.

use crate::controller::ControllerKind;
use crate::error::{Error, Result};
use crate::problem::Problem;

/// What the dashboard starts with (validated by the command line).
#[derive(Clone, Debug, PartialEq)]
pub struct TuiOptions {
    /// The problem of the first episode.
    pub problem: Problem,
    /// Initial state of every episode.
    pub x0: f64,
    /// Seed of the common random numbers.
    pub seed: u64,
    /// Controllers shown at start.
    pub controllers: Vec<ControllerKind>,
    /// Closed-loop steps per episode.
    pub steps: usize,
}

/// Runs the dashboard until the user quits.
pub fn run(_opts: TuiOptions) -> Result<()> {
    Err(Error::invalid(
        "command",
        "the live dashboard is not built yet; use `mpclab control` (see --help)",
    ))
}
