//! The stochastic MPC methods in use today, beside the thesis' controllers
//! (docs/ALGORITHMS.md#todays-methods): multi-stage MPC on a scenario tree
//! ([`Tree`], as in do-mpc), sample-average MPC ([`Saa`]) and open-loop
//! moment propagation by the unscented transform ([`Moments`], as in
//! GRAMPC-S).
//!
//! Each solves its own deterministic surrogate of the stochastic N-step
//! problem by the one Newton solver ([`super::newton`]) with exact first and
//! second derivatives, started from `init`'s noise-free solution, with a
//! Levenberg-Marquardt shift when the Hessian is not positive definite (a
//! non-positive pivot raises the shift on the control Hessian's diagonal; it
//! is relaxed after each iteration, so near a minimum the step is Newton's)
//! and an Armijo backtracking line search on the surrogate's objective. A
//! call converges when the largest absolute entry of the objective's
//! gradient is below [`TOL`] at a point where the Hessian is positive
//! definite (a strict local minimum; a stationary point with a non-positive
//! pivot is a saddle and counts as not converged); a call that does not
//! converge applies `init`'s first control instead and is counted
//! (`dp_to_init` in [`Fallbacks`](super::Fallbacks), the counter of every
//! fallback to init). This module holds the scalar kernels of the thesis'
//! form; the same methods in n dimensions are in [`super::nd`].

mod moments;
mod saa;
mod tree;

use serde::Serialize;

use super::nd::constrained::{SaaChance, Tightening};
use super::starts::Starts;
use super::{Continuation, Fallbacks, Init};
use crate::error::{Error, Result};

pub use super::newton::{NewtonStats, MAX_NEWTON, TOL};
pub use moments::Moments;
pub use saa::{standard_samples, Saa};
pub use tree::Tree;

/// The largest robust horizon of `tree` (3^R scenarios per stage).
pub const MAX_ROBUST_HORIZON: usize = 3;
/// The largest sample count of `saa`.
pub const MAX_SAMPLES: usize = 4096;

/// How `tree` weighs its scenarios.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TreeWeights {
    /// The three-point rule's probabilities 1/6, 2/3, 1/6 per branching.
    Probability,
    /// do-mpc's: every scenario 1/n (1/3 per branching).
    Equal,
}

/// The points a method takes for the noise (`tree`: a node's children) or
/// the state (`moments`: its sigma points) in n dimensions (one state: both
/// are the three-point rule).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PointRule {
    /// The product of the three-point rule per axis: 3^n points.
    #[default]
    Product,
    /// The 2n+1 sigma points of the unscented transform (Appendix D).
    Sigma,
}

impl PointRule {
    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            PointRule::Product => "product",
            PointRule::Sigma => "sigma",
        }
    }

    fn is_default(&self) -> bool {
        *self == PointRule::default()
    }

    fn is_sigma(&self) -> bool {
        *self == PointRule::Sigma
    }
}

impl std::str::FromStr for PointRule {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "product" => Ok(PointRule::Product),
            "sigma" => Ok(PointRule::Sigma),
            _ => Err(Error::invalid(
                "rule",
                format!("'{s}' (expected product or sigma)"),
            )),
        }
    }
}

/// The most nodes a `tree` may have (its workspace grows with them).
pub const MAX_TREE_NODES: usize = 200_000;

/// What the noise is on a `tree` branch from the robust horizon on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TreeBeyond {
    /// w = 0 (the noise's mean).
    Zero,
    /// do-mpc's: the branch keeps the noise value of its last branching.
    Hold,
}

impl TreeWeights {
    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            TreeWeights::Probability => "probability",
            TreeWeights::Equal => "equal",
        }
    }
}

impl TreeBeyond {
    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            TreeBeyond::Zero => "zero",
            TreeBeyond::Hold => "hold",
        }
    }
}

impl std::str::FromStr for TreeWeights {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "probability" => Ok(TreeWeights::Probability),
            "equal" => Ok(TreeWeights::Equal),
            _ => Err(Error::invalid(
                "tree-weights",
                format!("'{s}' (expected probability or equal)"),
            )),
        }
    }
}

impl std::str::FromStr for TreeBeyond {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "zero" => Ok(TreeBeyond::Zero),
            "hold" => Ok(TreeBeyond::Hold),
            _ => Err(Error::invalid(
                "tree-beyond",
                format!("'{s}' (expected zero or hold)"),
            )),
        }
    }
}

/// The settings of today's methods; the thesis' controllers have none.
/// `Default` is the documented default of every option.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
pub struct ControllerOptions {
    /// `tree`: stages that branch (0..=[`MAX_ROBUST_HORIZON`]).
    pub tree_robust_horizon: usize,
    pub tree_weights: TreeWeights,
    pub tree_beyond: TreeBeyond,
    /// `tree` in n dimensions: how a node branches.
    #[serde(skip_serializing_if = "PointRule::is_default")]
    pub tree_rule: PointRule,
    /// `moments` in n dimensions: its sigma points.
    #[serde(skip_serializing_if = "PointRule::is_sigma")]
    pub moments_rule: PointRule,
    /// `moments`: how a chance constraint is tightened by the spread.
    #[serde(skip_serializing_if = "Tightening::is_default")]
    pub moments_tightening: Tightening,
    /// `saa`: noise sequences (1..=[`MAX_SAMPLES`]).
    pub saa_samples: usize,
    /// `saa`: how it takes a chance constraint.
    #[serde(skip_serializing_if = "SaaChance::is_default")]
    pub saa_chance: SaaChance,
    /// How `init` follows its homotopy path, for init and every controller
    /// started from its solution.
    pub init_continuation: Continuation,
    /// Where tree, saa and moments start their Newton iteration.
    #[serde(skip_serializing_if = "is_default_starts")]
    pub starts: Starts,
    /// `dp202` in several dimensions: lattice points per axis (`None`: the
    /// default of the plant's dimension).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dp202_points: Option<usize>,
    /// `static` in several dimensions: its table's states per axis (`None`:
    /// the default).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub static_points: Option<usize>,
}

fn is_default_starts(s: &Starts) -> bool {
    *s == Starts::default()
}

impl Default for ControllerOptions {
    fn default() -> Self {
        ControllerOptions {
            tree_robust_horizon: 1,
            tree_weights: TreeWeights::Probability,
            tree_beyond: TreeBeyond::Zero,
            tree_rule: PointRule::Product,
            moments_rule: PointRule::Sigma,
            moments_tightening: Tightening::Gaussian,
            saa_samples: 32,
            saa_chance: SaaChance::Scenario,
            init_continuation: Continuation::Adaptive,
            starts: Starts::default(),
            dp202_points: None,
            static_points: None,
        }
    }
}

impl ControllerOptions {
    /// Checks the ranges; errors name the flag.
    pub fn validate(&self) -> Result<()> {
        if self.tree_robust_horizon > MAX_ROBUST_HORIZON {
            return Err(Error::invalid(
                "tree-robust-horizon",
                format!(
                    "{} (must be between 0 and {MAX_ROBUST_HORIZON})",
                    self.tree_robust_horizon
                ),
            ));
        }
        if let Some(p) = self.dp202_points {
            let (lo, hi) = crate::controller::grid_nd::DP202_POINTS_RANGE;
            if !(lo..=hi).contains(&p) {
                return Err(Error::invalid(
                    "dp202-points",
                    format!("{p} (must be between {lo} and {hi})"),
                ));
            }
        }
        if let Some(p) = self.static_points {
            let (lo, hi) = crate::controller::grid_nd::static_nd::STATIC_POINTS_RANGE;
            if !(lo..=hi).contains(&p) {
                return Err(Error::invalid(
                    "static-points",
                    format!("{p} (must be between {lo} and {hi})"),
                ));
            }
        }
        if self.saa_samples == 0 || self.saa_samples > MAX_SAMPLES {
            return Err(Error::invalid(
                "saa-samples",
                format!("{} (must be between 1 and {MAX_SAMPLES})", self.saa_samples),
            ));
        }
        Ok(())
    }

    /// [`ControllerOptions::validate`], and what the options make of
    /// `problem`: a `tree` of at most [`MAX_TREE_NODES`] nodes.
    pub fn validate_for(&self, problem: &crate::problem::Problem) -> Result<()> {
        self.validate()?;
        if !problem.is_thesis_form()
            && self.moments_rule == PointRule::Product
            && problem.states() > super::nd::moments::MAX_PRODUCT_STATES
        {
            return Err(Error::invalid(
                "moments-rule",
                format!(
                    "product on {} states: its 3^n points are taken for up to {} states; use sigma",
                    problem.states(),
                    super::nd::moments::MAX_PRODUCT_STATES
                ),
            ));
        }
        let nodes = super::nd::scenario::node_count(problem, self);
        if !problem.is_thesis_form() && nodes > MAX_TREE_NODES {
            return Err(Error::invalid(
                "tree-robust-horizon",
                format!(
                    "{} on {} states makes a tree of {nodes} nodes ({} children per branching, \
                     horizon {}); at most {MAX_TREE_NODES}: a smaller robust horizon or \
                     --tree-rule sigma ({} children)",
                    self.tree_robust_horizon,
                    problem.states(),
                    super::nd::scenario::branch_count(problem.states(), self.tree_rule),
                    problem.horizon,
                    super::nd::scenario::branch_count(problem.states(), PointRule::Sigma)
                ),
            ));
        }
        Ok(())
    }

    /// The options that differ from the defaults, as `(flag, value)` pairs
    /// (what a report records so that it says what was run).
    pub fn non_default(&self) -> Vec<(&'static str, String)> {
        let d = ControllerOptions::default();
        let mut out = Vec::new();
        if self.tree_robust_horizon != d.tree_robust_horizon {
            out.push(("tree-robust-horizon", self.tree_robust_horizon.to_string()));
        }
        if self.tree_weights != d.tree_weights {
            out.push(("tree-weights", self.tree_weights.name().to_string()));
        }
        if self.tree_beyond != d.tree_beyond {
            out.push(("tree-beyond", self.tree_beyond.name().to_string()));
        }
        if self.tree_rule != d.tree_rule {
            out.push(("tree-rule", self.tree_rule.name().to_string()));
        }
        if self.moments_rule != d.moments_rule {
            out.push(("moments-rule", self.moments_rule.name().to_string()));
        }
        if self.saa_samples != d.saa_samples {
            out.push(("saa-samples", self.saa_samples.to_string()));
        }
        if self.starts != d.starts {
            out.push(("starts", self.starts.label()));
        }
        if self.init_continuation != d.init_continuation {
            out.push((
                "init-continuation",
                self.init_continuation.name().to_string(),
            ));
        }
        out
    }
}

/// The counters of a controller that starts from `init`: init's own, and its
/// Newton's fallbacks to init's control.
fn init_fallbacks(init: &Init, newton_fallbacks: u64) -> Fallbacks {
    let s = init.stats();
    Fallbacks {
        halved_steps: s.halved_steps,
        global: s.global_fallbacks,
        dp_to_init: newton_fallbacks,
        out_of_range: 0,
        infeasible: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_validate_and_name_the_flag() {
        assert!(ControllerOptions::default().validate().is_ok());
        let o = ControllerOptions {
            tree_robust_horizon: 4,
            ..Default::default()
        };
        assert!(o
            .validate()
            .unwrap_err()
            .to_string()
            .contains("tree-robust-horizon"));
        let o = ControllerOptions {
            saa_samples: 0,
            ..Default::default()
        };
        assert!(o
            .validate()
            .unwrap_err()
            .to_string()
            .contains("saa-samples"));
        assert!("sometimes".parse::<TreeWeights>().is_err());
        assert_eq!("hold".parse::<TreeBeyond>().unwrap(), TreeBeyond::Hold);
        assert!(ControllerOptions::default().non_default().is_empty());
    }
}
