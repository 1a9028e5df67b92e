//! `opt`: the reference optimum (issue 3) — placeholder until implemented.

use super::{Controller, Decision, Fallbacks};
use crate::problem::Problem;

/// The exact stochastic N-step MPC policy, computed offline.
#[derive(Clone, Debug)]
pub struct Opt {
    problem: Problem,
}

impl Opt {
    /// The controller for `problem`.
    pub fn new(problem: &Problem) -> Opt {
        Opt { problem: *problem }
    }
}

impl Controller for Opt {
    fn name(&self) -> &'static str {
        "opt"
    }
    fn problem(&self) -> &Problem {
        &self.problem
    }
    fn decide(&mut self, _x: f64) -> Decision {
        unimplemented!("opt is not implemented yet")
    }
    fn fallbacks(&self) -> Fallbacks {
        Fallbacks::default()
    }
}
