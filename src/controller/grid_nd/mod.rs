//! The thesis' adaptive-grid controllers — `spline`, `spline-ut`,
//! `spline-ut-scaled`, `dp11`, `dp202` — for a plant with one or two
//! states and at most as many controls, any `f(x, u)`
//! (docs/ALGORITHMS.md#the-thesis-methods-in-two-dimensions).
//!
//! Per call: init's plan from the measured state ([`InitNd`]), the adaptive
//! grid of every stage around it ([`Layout`]: per axis the 7 + 4 points of
//! the one-dimensional grid, a tensor grid of 11 x 11 states), and the
//! backward recursion of the method on it:
//!
//! - the **spline family**: `J_{k+1}` the not-a-knot tensor-product spline
//!   through its values on `G_{k+1}^ext`; its expectation at the 7 x 7
//!   successors of `G_{k+1}^init` exact (two passes of the one-dimensional
//!   closed form, over the grid's range as in one dimension) or by the 2n+1
//!   points of the unscented transform, plain or scaled; `Q_{k+1}` the
//!   tensor spline of those expectations; at each state of `G_k^ext` the
//!   continuous minimum of `g(x, u) + Q_{k+1}(f(x, u))` over the span of the
//!   candidate controls (and within the bounds);
//! - **dp11**: `J_{k+1}` only at the points of `G_{k+1}^ext`, its
//!   expectation the sum over the grid's cells; each state takes the best
//!   of its candidate controls;
//! - **dp202**: the same on a uniform lattice of [`Dp202Points`] points per
//!   axis over `G_k^ext`, the candidates every lattice point inside
//!   `G_{k+1}^init`.
//!
//! A state's *candidate controls* are those that take it to the candidate
//! successors: for the thesis' form `s - f0(x)`; in general the controls
//! of the plant linearised at the state and init's control of the stage
//! (exact where `f` is affine in `u` with as many controls as states; with
//! fewer controls, the control nearest to each successor in the noise's
//! metric). A candidate's expectation is taken at its own successor.

pub mod layout;
mod stage;
pub mod static_nd;

use crate::controller::nd::InitNd;
use crate::controller::opt_nd::Frame;
use crate::controller::{Controller, Decision, ExpectationRule, Fallbacks};
use crate::problem::Problem;
use crate::vector::Control;

pub use layout::{Layout, MAX_CONTROLS, MAX_STATES};
use stage::Work;

/// Points per axis of `dp202`'s lattice in two dimensions by default (in
/// one dimension the thesis' 202).
pub const DP202_POINTS_2D: usize = 15;
/// The fewest and most points per axis of `dp202`'s lattice.
pub const DP202_POINTS_RANGE: (usize, usize) = (5, 202);

/// Points per axis of `dp202`'s lattice: `None` for the default of the
/// plant's dimension (202 for one state, [`DP202_POINTS_2D`] for two).
pub type Dp202Points = Option<usize>;

/// Which of the grid methods.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    Spline(ExpectationRule),
    Dp11,
    Dp202 { points: usize },
}

impl Method {
    fn name(self) -> &'static str {
        match self {
            Method::Spline(ExpectationRule::Exact) => "spline",
            Method::Spline(ExpectationRule::Unscented) => "spline-ut",
            Method::Spline(ExpectationRule::ScaledUnscented) => "spline-ut-scaled",
            Method::Dp11 => "dp11",
            Method::Dp202 { .. } => "dp202",
        }
    }

    /// dp202 with the default lattice for `problem`'s dimension, or `points`.
    pub fn dp202(problem: &Problem, points: Dp202Points) -> Method {
        let default = if problem.states() == 1 {
            crate::controller::dp202::POINTS
        } else {
            DP202_POINTS_2D
        };
        Method::Dp202 {
            points: points.unwrap_or(default),
        }
    }
}

/// One stage of the last call, for display: the states where `J_k` was
/// computed (per axis, grid coordinates; at k = 0 the measured state) and
/// `J_k` there, row-major (axis 0 slowest).
#[derive(Clone, Debug, Default)]
pub struct StageNd {
    pub k: usize,
    /// `G_k^init` per axis.
    pub init: Vec<Vec<f64>>,
    /// The states' coordinates per axis.
    pub axes: Vec<Vec<f64>>,
    /// `J_k` at the tensor grid of `axes`.
    pub values: Vec<f64>,
}

/// A grid method in one or two dimensions.
#[derive(Clone, Debug)]
pub struct GridNd {
    problem: Problem,
    method: Method,
    init: InitNd,
    layout: Layout,
    work: Work,
    plan: Vec<f64>,
    dp_failures: u64,
}

impl GridNd {
    /// The controller for `problem` (1 or 2 states, at most as many
    /// controls; [`crate::controller::ControllerKind::supports`]).
    pub fn new(problem: &Problem, method: Method) -> GridNd {
        let (n, m) = (problem.states(), problem.controls());
        assert!(
            n <= MAX_STATES && m <= n,
            "the grid methods take 1 or 2 states and at most as many controls"
        );
        GridNd {
            problem: problem.clone(),
            method,
            init: InitNd::new(problem),
            layout: Layout::new(problem),
            work: Work::new(problem, method),
            plan: vec![0.0; problem.horizon * m],
            dp_failures: 0,
        }
    }

    /// The adaptive grid of the last call.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The grid's coordinates.
    pub fn frame(&self) -> &Frame {
        self.layout.frame()
    }

    /// The per-stage grids and values of the last call.
    pub fn stage_views(&self) -> &[StageNd] {
        self.work.views()
    }
}

impl Controller for GridNd {
    fn name(&self) -> &'static str {
        self.method.name()
    }

    fn problem(&self) -> &Problem {
        &self.problem
    }

    fn decide(&mut self, x: &[f64]) -> Decision {
        self.plan.copy_from_slice(self.init.solve(x));
        self.layout.build(&self.problem, x, &self.plan);
        let m = self.problem.controls();
        match self
            .work
            .dynamic_programming(&self.problem, &self.layout, x, &self.plan)
        {
            Some((u, v)) => Decision {
                u: Control::from_slice(&u[..m]),
                value: Some(v),
            },
            None => {
                self.dp_failures += 1;
                Decision {
                    u: Control::from_slice(&self.plan[..m]),
                    value: self.init.value(),
                }
            }
        }
    }

    fn plan(&self) -> Option<&[f64]> {
        Some(&self.plan)
    }

    fn fallbacks(&self) -> Fallbacks {
        let mut f = self.init.fallbacks();
        f.dp_to_init = self.dp_failures;
        f
    }

    fn stages_nd(&self) -> Option<(&Frame, &[StageNd])> {
        Some((self.layout.frame(), self.work.views()))
    }
}
