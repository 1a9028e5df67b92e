//! `tree` in n dimensions: multi-stage MPC on a scenario tree, as in do-mpc
//! (docs/ALGORITHMS.md#tree), for any plant.
//!
//! Within the robust horizon R every node branches into the noise values of
//! a rule ([`branch_rule`]): the product of the three-point rule per noise
//! axis (`w = L xi`, `xi_i in {-sqrt(3), 0, sqrt(3)}`, 3^n children, the
//! probabilities the products of 1/6, 2/3, 1/6, or do-mpc's equal 1/3^n), or
//! the 2n+1 sigma points of the unscented transform (`w = 0, +-sqrt(3) L e_i`
//! with weights (3 - n)/3 and 1/6, kappa = 3 - n so that each axis' marginal
//! is the three-point rule; for n > 3, where that weight would be negative,
//! kappa = 0: the 2n points `+-sqrt(n) L e_i`, 1/(2n) each). From stage R on
//! every branch has one child, with `w = 0` or (do-mpc) its last value held.
//! One control per node; Newton on the tree's objective
//! ([`super::tree::TreeNewton`]) from init's plan.

use super::constrained::{minimise_constrained, SoftFallback, StateTerms, Use};
use super::init::InitNd;
use super::stages::PlantStages;
use super::tree::{Shape, TreeNewton};
use crate::controller::modern::{ControllerOptions, PointRule, TreeBeyond, TreeWeights};
use crate::controller::newton::{LineSearch, NewtonStats, MAX_NEWTON};
use crate::controller::starts::{ScenarioPlans, Start};
use crate::controller::{Controller, Decision, Fallbacks};
use crate::problem::{Noise, Problem};

/// The children of one branching: noise vector and conditional probability,
/// in a fixed order (the product rule: the first axis slowest, each axis
/// `-sqrt(3), 0, +sqrt(3)`; sigma points: the centre, then `+`, `-` per axis).
pub fn branch_rule(noise: &Noise, rule: PointRule, weights: TreeWeights) -> Vec<(Vec<f64>, f64)> {
    let n = noise.dims();
    let h = 3f64.sqrt();
    let mut out = Vec::new();
    let mut w = vec![0.0; n];
    match rule {
        PointRule::Product => {
            let count = 3usize.pow(n as u32);
            let probs = match weights {
                TreeWeights::Probability => [1.0 / 6.0, 2.0 / 3.0, 1.0 / 6.0],
                TreeWeights::Equal => [1.0 / 3.0; 3],
            };
            for b in 0..count {
                let mut xi = vec![0.0; n];
                let mut p = 1.0;
                let mut rest = b;
                for i in (0..n).rev() {
                    let digit = rest % 3;
                    rest /= 3;
                    xi[i] = [-h, 0.0, h][digit];
                    p *= probs[digit];
                }
                noise.scale(&xi, &mut w);
                out.push((w.clone(), p));
            }
        }
        PointRule::Sigma => {
            let (spread, centre, side) = if n <= 3 {
                (h, (3.0 - n as f64) / 3.0, 1.0 / 6.0)
            } else {
                ((n as f64).sqrt(), 0.0, 0.5 / n as f64)
            };
            let equal = |count: usize| 1.0 / count as f64;
            let count = if centre > 0.0 { 2 * n + 1 } else { 2 * n };
            if centre > 0.0 {
                let p = match weights {
                    TreeWeights::Probability => centre,
                    TreeWeights::Equal => equal(count),
                };
                out.push((vec![0.0; n], p));
            }
            for i in 0..n {
                for sign in [1.0, -1.0] {
                    let mut xi = vec![0.0; n];
                    xi[i] = sign * spread;
                    noise.scale(&xi, &mut w);
                    let p = match weights {
                        TreeWeights::Probability => side,
                        TreeWeights::Equal => equal(count),
                    };
                    out.push((w.clone(), p));
                }
            }
        }
    }
    out
}

/// The nodes of the tree `options` build for `problem`.
pub fn node_count(problem: &Problem, options: &ControllerOptions) -> usize {
    let b = branch_count(problem.states(), options.tree_rule);
    let r = options.tree_robust_horizon.min(problem.horizon);
    let mut count = 1usize;
    let mut total = 0usize;
    for k in 0..=problem.horizon {
        total = total.saturating_add(count);
        if k < r {
            count = count.saturating_mul(b);
        }
    }
    total
}

/// Children per branching of `rule` in n dimensions.
pub fn branch_count(n: usize, rule: PointRule) -> usize {
    match rule {
        PointRule::Product => 3usize.saturating_pow(n as u32),
        PointRule::Sigma if n <= 2 => 2 * n + 1,
        PointRule::Sigma => 2 * n,
    }
}

/// The scenario tree of `problem` and `options`.
pub fn tree_shape(problem: &Problem, options: &ControllerOptions) -> Shape {
    let rule = branch_rule(&problem.noise, options.tree_rule, options.tree_weights);
    Shape::scenarios(
        problem.horizon,
        problem.states(),
        options.tree_robust_horizon,
        &rule,
        options.tree_beyond == TreeBeyond::Hold,
    )
}

/// `tree` for a plant in n dimensions.
#[derive(Clone, Debug)]
pub struct TreeNd {
    problem: Problem,
    init: InitNd,
    newton: TreeNewton<PlantStages>,
    robust: usize,
    stats: NewtonStats,
    residual: f64,
    starts: Vec<Start>,
    start: Vec<f64>,
    best_u: Vec<f64>,
    scenario: Option<ScenarioPlans>,
}

impl TreeNd {
    /// The controller with the tree of `options`; every buffer allocated here.
    pub fn new(problem: &Problem, options: &ControllerOptions) -> TreeNd {
        let shape = tree_shape(problem, options);
        let scenario = options
            .starts
            .contains(Start::Scenarios)
            .then(|| ScenarioPlans::new(problem, &shape));
        let controls = shape.controls * problem.controls();
        TreeNd {
            problem: problem.clone(),
            init: InitNd::new(problem),
            newton: TreeNewton::new(
                PlantStages {
                    problem: problem.clone(),
                },
                shape,
            )
            .with_bounds(&problem.bounds)
            .with_constraints(problem, Use::Chance),
            robust: options.tree_robust_horizon,
            stats: NewtonStats::default(),
            residual: f64::NAN,
            starts: options.starts.list(),
            start: vec![0.0; problem.horizon * problem.controls()],
            best_u: vec![0.0; controls],
            scenario,
        }
    }

    /// Sets the node controls to `start` from the measured state `x`.
    fn load_start(&mut self, start: Start, x: &[f64]) {
        if start == Start::Scenarios {
            if let Some(plans) = self.scenario.as_mut() {
                let mut u = std::mem::take(&mut self.newton.u);
                plans.node_start(&self.newton.shape, x, self.init.controls(), &mut u);
                self.newton.u = u;
                return;
            }
        }
        self.init
            .open_loop_start(start, self.problem.cost.u_ref(), &mut self.start);
        let start = std::mem::take(&mut self.start);
        self.newton.set_open_loop(&start);
        self.start = start;
    }

    /// Work and fallback counters since construction.
    pub fn stats(&self) -> NewtonStats {
        self.stats
    }

    /// The tree's shape.
    pub fn shape(&self) -> &Shape {
        &self.newton.shape
    }

    /// The controls of the last call, m per node, in stage order.
    pub fn node_controls(&self) -> &[f64] {
        &self.newton.u
    }
}

impl SoftFallback for TreeNd {
    fn state_terms(&mut self) -> Option<&mut StateTerms> {
        self.newton.terms.as_mut()
    }

    fn count_infeasible(&mut self) {
        self.stats.infeasible += 1;
    }

    /// Newton (in the multiplier loop where there are constraints) from
    /// every start; its controls in `best_u`.
    fn solve_starts(&mut self, x: &[f64]) -> Option<f64> {
        let mut best: Option<f64> = None;
        for i in 0..self.starts.len() {
            self.load_start(self.starts[i], x);
            let j = minimise_constrained(
                &mut self.newton,
                &mut self.stats,
                LineSearch::Halving,
                MAX_NEWTON,
            );
            if self.newton.keep_if_best(j, &mut best, &mut self.best_u) {
                self.residual = crate::controller::newton::max_abs(&self.newton.grad);
            }
        }
        best
    }
}

impl Controller for TreeNd {
    fn name(&self) -> &'static str {
        "tree"
    }

    fn problem(&self) -> &Problem {
        &self.problem
    }

    fn decide(&mut self, x: &[f64]) -> Decision {
        self.stats.calls += 1;
        self.init.solve(x);
        self.newton.z0.copy_from_slice(x);
        let result = if self.robust == 0 && self.newton.terms.is_none() {
            // The tree is the noise-free path: init's problem, init's solution.
            self.residual = 0.0;
            self.newton.set_open_loop(self.init.controls());
            Some(self.newton.objective())
        } else {
            let best = self.solve_or_soften(x);
            if best.is_some() {
                self.newton.u.copy_from_slice(&self.best_u);
            }
            best
        };
        self.newton
            .decision(result, self.init.controls(), &mut self.stats)
    }

    fn plan(&self) -> Option<&[f64]> {
        Some(self.init.controls())
    }

    fn solution(&self) -> Option<&[f64]> {
        Some(self.node_controls())
    }

    fn fallbacks(&self) -> Fallbacks {
        let mut f = self.init.fallbacks();
        f.dp_to_init = self.stats.fallbacks;
        f.infeasible = self.stats.infeasible;
        f
    }
}
