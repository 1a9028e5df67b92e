//! The offline solution of one problem (`J_k` and `Q_{k+1}` of every stage,
//! the run-time search of stage 0) and its own accuracy check.

use std::time::Instant;

use super::{dp_stage, table_for, Expectation, StateGrid, SuccessorCost};
use super::{OptConfig, DEFAULT_POINTS, HINTS};
use crate::controller::grid::soft_state_cost;
use crate::error::Result;
use crate::problem::Problem;

/// The offline solution of one problem: `J_k` on the grid for every stage,
/// `Q_{k+1}` for every stage, and the stage-0 hints for run time.
#[derive(Clone, Debug)]
pub struct OptTable {
    problem: Problem,
    /// Whether the problem has bounds (kept apart so the unbounded decision
    /// tests one flag).
    bounded: bool,
    config: OptConfig,
    grid: StateGrid,
    expectation: Expectation,
    /// `successors[k]` = `Q_{k+1}`, k = 0..N-1.
    pub(super) successors: Vec<SuccessorCost>,
    /// `values[k]` = `J_k` at the grid states, k = 0..=N.
    values: Vec<Vec<f64>>,
    /// `argmins[k]` = optimal successor mean at stage k, k = 0..N-1.
    argmins: Vec<Vec<f64>>,
    clamped: Vec<usize>,
    hints: Vec<[f64; HINTS]>,
    build_seconds: f64,
}

impl OptTable {
    /// Runs the N stages of DP for `problem` on the grid of the range rule.
    ///
    /// # Errors
    /// Invalid configuration or a numerical failure (non-finite values).
    pub fn build(problem: &Problem, config: &OptConfig) -> Result<OptTable> {
        let t0 = Instant::now();
        let (plant, sigma, cost) = (&problem.plant, problem.sigma(), problem.cost);
        let (base, (s_lo, s_hi)) = StateGrid::for_problem(problem, config)?;
        let h = base.h;
        let grid = if config.widen > 0.0 {
            let extra = (config.widen / h - 1e-9).ceil() * h;
            StateGrid::with_spacing(s_lo - extra, s_hi + extra, h, sigma, config.tail_sds)?
        } else {
            base
        };
        let expectation = Expectation::new(&grid, sigma);
        let horizon = problem.horizon;
        let mut values = vec![Vec::new(); horizon + 1];
        values[horizon] = grid
            .points()
            .iter()
            .map(|&x| soft_state_cost(problem, cost.terminal1(x), x))
            .collect();
        let mut successors = Vec::with_capacity(horizon);
        let mut argmins = Vec::with_capacity(horizon);
        let mut clamped = vec![0; horizon];
        let mut hints = Vec::new();
        for k in (0..horizon).rev() {
            let stage = dp_stage(
                &grid,
                &expectation,
                &values[k + 1],
                |x| plant.f0(x),
                &cost,
                &problem.bounds,
            )?;
            values[k] = stage.values;
            if problem.has_soft_constraints() {
                // The penalty belongs to the state, not to the stage's minimisation.
                for (v, x) in values[k].iter_mut().zip(grid.points()) {
                    *v = soft_state_cost(problem, *v, x);
                }
            }
            clamped[k] = stage.clamped;
            successors.push(stage.successor);
            argmins.push(stage.argmin);
            if k == 0 {
                hints = stage.hints;
            }
        }
        successors.reverse();
        argmins.reverse();
        Ok(OptTable {
            problem: problem.clone(),
            bounded: problem.is_bounded(),
            config: *config,
            grid,
            expectation,
            successors,
            values,
            argmins,
            clamped,
            hints,
            build_seconds: t0.elapsed().as_secs_f64(),
        })
    }

    /// The problem it solves.
    pub fn problem(&self) -> &Problem {
        &self.problem
    }

    /// Its build options.
    pub fn config(&self) -> &OptConfig {
        &self.config
    }

    /// The state grid.
    pub fn grid(&self) -> &StateGrid {
        &self.grid
    }

    /// The expectation kernel of the grid.
    pub fn expectation(&self) -> &Expectation {
        &self.expectation
    }

    /// `J_k` at the grid states, `k = 0..=N` (`J_N = gN`).
    pub fn values(&self, k: usize) -> &[f64] {
        &self.values[k]
    }

    /// `Q_{k+1} = E[J_{k+1}(s + w)]` on the successor range, `k = 0..N-1`.
    pub fn successor_cost(&self, k: usize) -> &SuccessorCost {
        &self.successors[k]
    }

    /// The optimal successor means of stage `k` at the grid states.
    pub fn argmin(&self, k: usize) -> &[f64] {
        &self.argmins[k]
    }

    /// Per stage `k = 0..N-1`: grid states whose minimiser was clamped to a
    /// border of the successor range (0 means every tabulated value is the
    /// unconstrained optimum).
    pub fn clamped(&self) -> &[usize] {
        &self.clamped
    }

    /// Wall time of [`OptTable::build`], seconds.
    pub fn build_seconds(&self) -> f64 {
        self.build_seconds
    }

    /// Stage `k` at state `x` by a full scan over the successor range:
    /// `(u, J_k(x))` of the optimal N-step policy at time `k`.
    pub fn decide_stage(&self, k: usize, x: f64) -> (f64, f64) {
        let e = self.problem.plant.f0(x);
        let (s, v) = self.within_bounds(k, e, self.successors[k].minimise(e));
        (self.control(s, e), self.state_value(x, v))
    }

    /// `J_k(x)` from the minimum `v` over the successors: the state's
    /// quadratic cost and its soft constraints' penalty added.
    #[inline]
    fn state_value(&self, x: f64, v: f64) -> f64 {
        soft_state_cost(&self.problem, self.problem.cost.terminal1(x) + v, x)
    }

    /// `(s, V(s))` of a minimisation at stage `k` with drift `e`, or where
    /// its control leaves the bounds, the minimum over the successors they
    /// reach.
    #[inline]
    fn within_bounds(&self, k: usize, e: f64, found: (f64, f64)) -> (f64, f64) {
        let b = &self.problem.bounds;
        if !self.bounded || b.contains(&[found.0 - e]) {
            return found;
        }
        self.successors[k].minimise_between(e, e + b.lo()[0], e + b.hi()[0])
    }

    /// The control that reaches successor mean `s` from drift `e`, within
    /// the bounds (`e + bound - e` may round past the bound).
    #[inline]
    fn control(&self, s: f64, e: f64) -> f64 {
        if self.bounded {
            self.problem.bounds.clamp_one(0, s - e)
        } else {
            s - e
        }
    }

    /// Stage 0 at the measured state `x`: `(u, J_0(x), s*)`, searched near the
    /// local minima tabulated at the bracketing grid states (full scan outside
    /// the grid). No allocation.
    #[inline]
    pub fn decide_with_successor(&self, x: f64) -> (f64, f64, f64) {
        let e = self.problem.plant.f0(x);
        let q1 = &self.successors[0];
        let pos = (x - self.grid.lo) / self.grid.h;
        let (s, v) = if pos >= 0.0 && pos <= (self.grid.n - 1) as f64 {
            let i = (pos.floor() as usize).min(self.grid.n - 2);
            let mut hints = [f64::NAN; 2 * HINTS];
            hints[..HINTS].copy_from_slice(&self.hints[i]);
            hints[HINTS..].copy_from_slice(&self.hints[i + 1]);
            q1.minimise_near(e, &hints)
        } else {
            q1.minimise(e)
        };
        let (s, v) = self.within_bounds(0, e, (s, v));
        (self.control(s, e), self.state_value(x, v), s)
    }

    /// Stage 0 at the measured state `x`: `(u, J_0(x))`.
    #[inline]
    pub fn decide(&self, x: f64) -> (f64, f64) {
        let (u, v, _) = self.decide_with_successor(x);
        (u, v)
    }

    /// Whether the optimal successor of `x` lies on a border of the successor
    /// range (the control is then the best one inside it, not the optimum).
    pub fn is_clamped(&self, x: f64) -> bool {
        let (_, _, s) = self.decide_with_successor(x);
        let (lo, hi) = self.successors[0].range();
        s == lo || s == hi
    }
}

/// How well `opt`'s grid resolves one problem: its own refinement check.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct OptAccuracy {
    /// Points of the default grid.
    pub points: usize,
    /// The largest `|u|` difference at the checked states between the
    /// default grid and one with half its points. The error falls like
    /// `h^3` (module docs), so this bounds the default grid's own error
    /// with a wide margin.
    pub refinement_du: f64,
    /// Grid states of any stage whose minimiser sat on the border of the
    /// successor range (0: every tabulated value is the unconstrained one).
    pub border_in_build: usize,
}

impl OptAccuracy {
    /// The check for `problem` at the states `xs` (builds a second, coarser
    /// table; the default one comes from the cache).
    pub fn check(problem: &Problem, xs: &[f64]) -> Result<OptAccuracy> {
        let fine = table_for(problem);
        let coarse_config = OptConfig {
            points: DEFAULT_POINTS.div_ceil(2),
            ..OptConfig::default()
        };
        let coarse = OptTable::build(problem, &coarse_config)?;
        let refinement_du = xs
            .iter()
            .map(|&x| (fine.decide(x).0 - coarse.decide(x).0).abs())
            .fold(0.0, f64::max);
        Ok(OptAccuracy {
            points: fine.grid().len(),
            refinement_du,
            border_in_build: fine.clamped().iter().sum(),
        })
    }
}
