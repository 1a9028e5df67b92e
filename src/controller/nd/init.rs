//! `init` in n dimensions: the minimum principle along the noise-free path,
//! solved by continuation from a linear-quadratic problem
//! (docs/ALGORITHMS.md#init-in-n-dimensions).
//!
//! The stationarity conditions of the noise-free N-step cost with vector
//! costates `lambda_N = gN_x`, `lambda_k = g_x + A_k' lambda_{k+1}` are
//! `g_u + B_k' lambda_{k+1} = 0` (the thesis' (3.11), (3.12), (3.36) with
//! matrices). The homotopy (3.50) blends the plant with its linearisation at
//! the target, `f_gamma = gamma f + (1 - gamma) l`, `l(x, u) = f(x_r, u_r) +
//! A (x - x_r) + B (u - u_r)`: at gamma = 0 the problem is linear-quadratic
//! and one Newton step solves it exactly; for the thesis' scalar plants the
//! companion is `x + u` instead ([`crate::controller::init`]), which is why
//! those keep their own kernel. gamma then rises to 1 in adaptive steps: each
//! step's solution is predicted along the secant through the last two points
//! of the path and corrected by Newton through the stage structure (the
//! chain of [`super::tree`], a block Riccati recursion; to [`PATH_TOL`] short
//! of gamma = 1, to the solver's tolerance there), a step whose
//! corrector does not reach a strict local minimum within [`CORRECTOR_IT`]
//! iterations is halved, one that converges in two iterations or fewer is
//! doubled. Where the step falls below [`MIN_STEP`] the path has folded: a
//! full Newton solve at the next gamma from the last point jumps to the
//! minimum it finds there and the continuation goes on (counted). Where even
//! that fails, the solve falls back to Newton at gamma = 1 from the last
//! point and from the LQ solution, the lower minimum kept (counted as a
//! global fallback), and where neither converges to the lowest cost among
//! the iterates and starts (counted).
//!
//! The value estimate is (4.6) with matrices: the noise-free cost plus
//! `1/2 sum_k tr(Sigma V_k)`, `V_k` the value function's Hessian of the
//! Riccati recursion at the solution (Theorem 3.3).

// Negated comparisons are deliberate: a NaN residual must fail them.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::constrained::{minimise_constrained, StateTerms, Use};
use super::stages::Homotopy;
use super::tree::{Shape, TreeNewton};
use crate::controller::newton::{minimise_to, LineSearch, NewtonStats, MAX_NEWTON, TOL};
use crate::controller::starts::Start;
use crate::controller::{Controller, Decision, Fallbacks};
use crate::problem::Problem;
use crate::vector::Control;

/// Newton iterations the corrector of one continuation step may use.
pub const CORRECTOR_IT: usize = 8;
/// The stationarity tolerance of the corrector short of gamma = 1: the path
/// is followed, not solved exactly, on the way (gamma = 1 takes the solver's
/// own tolerance and the polish).
pub const PATH_TOL: f64 = 1e-5;
/// The first continuation step.
pub const FIRST_STEP: f64 = 0.25;
/// The smallest continuation step before the path counts as folded.
pub const MIN_STEP: f64 = 1.0 / 1024.0;
/// The solution at gamma = 1 is polished by at most this many Newton steps,
/// each kept only if it lowers the residual, towards this residual.
const POLISH_IT: usize = 2;
const POLISH_TOL: f64 = 1e-13;

/// Work counters of `init` in n dimensions, cumulative.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct InitNdStats {
    pub calls: u64,
    /// Newton's work over all continuation steps.
    pub newton: NewtonStats,
    /// Continuation steps whose corrector failed and that were halved.
    pub rejected_steps: u64,
    /// Folds of the path where a full solve at the next gamma jumped to
    /// another minimum and the continuation went on.
    pub jumps: u64,
    /// Calls whose continuation folded and that solved at gamma = 1 from
    /// the LQ solution instead.
    pub global_fallbacks: u64,
    /// Of those, calls where that failed too and the LQ solution was used.
    pub lq_fallbacks: u64,
}

/// `init` for a plant in n dimensions.
#[derive(Clone, Debug)]
pub struct InitNd {
    problem: Problem,
    chain: TreeNewton<Homotopy>,
    /// `u_ref` at every stage: the LQ problem's start.
    u_ref: Vec<f64>,
    /// The LQ solution and the solution of the last call.
    lq: Vec<f64>,
    plan: Vec<f64>,
    saved: Vec<f64>,
    /// The solution at the path's point before the last (the secant's other end).
    before: Vec<f64>,
    value: Option<f64>,
    stats: InitNdStats,
    /// The soft state constraints (those with a penalty weight) at every
    /// stage after the first; lent to the chain for a constrained solve.
    soft: Option<StateTerms>,
}

impl InitNd {
    /// `init` for `problem`; every buffer allocated here.
    pub fn new(problem: &Problem) -> InitNd {
        let (n, horizon) = (problem.states(), problem.horizon);
        let stages = Homotopy::new(problem);
        let chain = TreeNewton::new(stages, Shape::chain(horizon, n)).with_bounds(&problem.bounds);
        let u_ref: Vec<f64> = (0..horizon)
            .flat_map(|_| problem.cost.u_ref().iter().copied())
            .collect();
        InitNd {
            problem: problem.clone(),
            chain,
            lq: u_ref.clone(),
            plan: u_ref.clone(),
            saved: u_ref.clone(),
            before: u_ref.clone(),
            u_ref,
            value: None,
            stats: InitNdStats::default(),
            soft: StateTerms::new(problem, Use::Soft, horizon + 1),
        }
    }

    /// Work counters since construction.
    pub fn stats(&self) -> InitNdStats {
        self.stats
    }

    /// The LQ solution of the last call (gamma = 0), `N m` numbers.
    pub fn lq_plan(&self) -> &[f64] {
        &self.lq
    }

    /// The value estimate of the last call.
    pub fn value(&self) -> Option<f64> {
        self.value
    }

    /// The last solution `U`, `N m` numbers stage by stage.
    pub fn controls(&self) -> &[f64] {
        &self.plan
    }

    /// The open-loop plan (`N m` numbers) today's methods start Newton from
    /// at `start`: this call's solution, its LQ plan, or `u_ref` at every
    /// stage. `Scenarios` is tree's own; an open-loop plan takes init's.
    pub fn open_loop_start(&self, start: Start, u_ref: &[f64], out: &mut [f64]) {
        match start {
            Start::Init | Start::Scenarios => out.copy_from_slice(&self.plan),
            Start::Lq => out.copy_from_slice(&self.lq),
            Start::Reference => {
                for stage in out.chunks_exact_mut(u_ref.len()) {
                    stage.copy_from_slice(u_ref);
                }
            }
        }
    }

    /// Newton at homotopy parameter `gamma` from the chain's current
    /// controls, at most `max_iter` iterations; the objective at a strict
    /// local minimum, with the iterations it took.
    fn correct(&mut self, gamma: f64, max_iter: usize) -> Option<(f64, u64)> {
        self.chain.stages.gamma = gamma;
        let before = self.stats.newton.iterations;
        let tol = if gamma < 1.0 { PATH_TOL } else { TOL };
        let j = minimise_to(
            &mut self.chain,
            &mut self.stats.newton,
            LineSearch::Halving,
            max_iter,
            tol,
        )?;
        Some((j, self.stats.newton.iterations - before))
    }

    /// The control sequence from the measured state `x0` (at gamma = 1).
    pub fn solve(&mut self, x0: &[f64]) -> &[f64] {
        self.stats.calls += 1;
        self.chain.z0.copy_from_slice(x0);
        // gamma = 0: linear-quadratic, so Newton from any start converges at once.
        self.chain.set_open_loop(&self.u_ref);
        let lq_ok = self.chain.stages.is_finite() && self.correct(0.0, MAX_NEWTON).is_some();
        if lq_ok {
            self.lq.copy_from_slice(&self.chain.u);
        } else {
            self.lq.copy_from_slice(&self.u_ref);
        }
        let done = lq_ok && self.continuation();
        if !done {
            // The continuation ended without a minimum at gamma = 1: Newton
            // there from its last point and from the LQ plan; where neither
            // converges, the lowest cost among the iterates reached and the
            // starts (a descent method never ends above its start).
            self.stats.global_fallbacks += 1;
            let last = self.chain.u.clone();
            let mut best: Option<(f64, Vec<f64>)> = None;
            for start in [&last, &self.lq.clone()] {
                self.chain.u.copy_from_slice(start);
                if let Some((j, _)) = self.correct(1.0, MAX_NEWTON) {
                    if best.as_ref().is_none_or(|(b, _)| j < *b) {
                        best = Some((j, self.chain.u.clone()));
                    }
                }
            }
            match best {
                Some((_, u)) => self.chain.u.copy_from_slice(&u),
                None => {
                    self.stats.lq_fallbacks += 1;
                    let tried = self.chain.u.clone();
                    let mut lowest = (f64::INFINITY, self.lq.clone());
                    for candidate in [tried, last, self.lq.clone()] {
                        self.chain.u.copy_from_slice(&candidate);
                        let j = self.chain.objective();
                        if j < lowest.0 {
                            lowest = (j, candidate);
                        }
                    }
                    self.chain.u.copy_from_slice(&lowest.1);
                }
            }
        }
        self.chain.stages.gamma = 1.0;
        if !self.penalised() {
            self.polish();
        }
        self.plan.copy_from_slice(&self.chain.u);
        self.value = self.value_estimate();
        if self.chain.terms.is_some() {
            self.soft = self.chain.terms.take();
        }
        &self.plan
    }

    /// Where the solution violates a soft constraint: the penalised problem
    /// solved from it at gamma = 1 (its terms stay on the chain for the
    /// value estimate); whether it was. A solution that violates none is a
    /// stationary point of the penalised problem too and is kept, number for
    /// number. Where the multiplier loop fails, the solution without the
    /// penalty is kept (counted as a global fallback).
    fn penalised(&mut self) -> bool {
        let Some(terms) = self.soft.take() else {
            return false;
        };
        self.chain.terms = Some(terms);
        self.chain.objective();
        if !self.chain.violates() {
            self.soft = self.chain.terms.take();
            return false;
        }
        self.saved.copy_from_slice(&self.chain.u);
        if minimise_constrained(
            &mut self.chain,
            &mut self.stats.newton,
            LineSearch::Halving,
            MAX_NEWTON,
        )
        .is_none()
        {
            self.stats.global_fallbacks += 1;
            self.chain.u.copy_from_slice(&self.saved);
            self.soft = self.chain.terms.take();
            return false;
        }
        true
    }

    /// gamma from 0 to 1 in adaptive steps; false where the path folds.
    fn continuation(&mut self) -> bool {
        let (mut gamma, mut step) = (0.0_f64, FIRST_STEP);
        // The previous point on the path, for the secant predictor.
        let mut previous: Option<f64> = None;
        while gamma < 1.0 {
            let next = (gamma + step).min(1.0);
            self.saved.copy_from_slice(&self.chain.u);
            if let Some(g0) = previous {
                // Predicted along the secant through the last two points.
                let t = (next - gamma) / (gamma - g0);
                for ((u, s), p) in self.chain.u.iter_mut().zip(&self.saved).zip(&self.before) {
                    *u = s + t * (s - p);
                }
            }
            match self.correct(next, CORRECTOR_IT) {
                Some((_, it)) => {
                    self.before.copy_from_slice(&self.saved);
                    previous = Some(gamma);
                    gamma = next;
                    if it <= 2 {
                        step = (2.0 * step).min(1.0);
                    }
                }
                None => {
                    self.stats.rejected_steps += 1;
                    self.chain.u.copy_from_slice(&self.saved);
                    step *= 0.5;
                    if step < MIN_STEP {
                        // A fold: the minimum followed so far ends here. A full
                        // solve at the next gamma from the last point jumps to
                        // the minimum Newton finds there, and the path goes on.
                        let next = (gamma + MIN_STEP).min(1.0);
                        if self.correct(next, MAX_NEWTON).is_none() {
                            return false;
                        }
                        self.stats.jumps += 1;
                        previous = None;
                        gamma = next;
                        step = 2.0 * MIN_STEP;
                    }
                }
            }
        }
        true
    }

    /// Full Newton steps at gamma = 1 from the current solution, each kept
    /// only if it lowers the largest entry of the gradient: the root the
    /// solution approximates, to rounding (the corrector stops at 1e-8).
    fn polish(&mut self) {
        use crate::controller::newton::Surrogate;
        self.chain.start();
        let mut g = self.chain.gradient();
        for _ in 0..POLISH_IT {
            if !(g > POLISH_TOL) || self.chain.riccati(0.0).is_err() {
                break;
            }
            let mut mu = 0.0;
            if self
                .chain
                .direction(&mut mu, &mut self.stats.newton)
                .is_none()
            {
                break;
            }
            self.chain.trial(1.0);
            self.chain.accept();
            let after = self.chain.gradient();
            if !(after < g) {
                // Back to the point before the step (accept swaps).
                self.chain.accept();
                self.chain.gradient();
                break;
            }
            g = after;
        }
    }

    /// (4.6) with matrices at the current solution (gamma = 1).
    fn value_estimate(&mut self) -> Option<f64> {
        use crate::controller::newton::Surrogate;
        let j = self.chain.start();
        self.chain.gradient();
        if self.chain.riccati(0.0).is_err() {
            return j.is_finite().then_some(j);
        }
        let n = self.problem.states();
        let cov = self.problem.noise.cov();
        let mut total = j;
        for k in 1..=self.problem.horizon {
            let v = self.chain.value_hessian(k);
            let tr: f64 = (0..n * n).map(|i| cov[i] * v[i]).sum();
            total += 0.5 * tr;
        }
        total.is_finite().then_some(total)
    }
}

impl Controller for InitNd {
    fn name(&self) -> &'static str {
        "init"
    }

    fn problem(&self) -> &Problem {
        &self.problem
    }

    fn decide(&mut self, x: &[f64]) -> Decision {
        let m = self.problem.controls();
        self.solve(x);
        Decision {
            u: Control::from_slice(&self.plan[..m]),
            value: self.value,
        }
    }

    fn plan(&self) -> Option<&[f64]> {
        Some(&self.plan)
    }

    fn fallbacks(&self) -> Fallbacks {
        Fallbacks {
            halved_steps: self.stats.rejected_steps,
            global: self.stats.global_fallbacks,
            dp_to_init: 0,
            out_of_range: 0,
            infeasible: 0,
        }
    }
}
