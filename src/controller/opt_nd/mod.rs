//! `opt` in one or two states and one or two controls: the exact N-step
//! stochastic optimum for any plant `x+ = f(x, u) + w` (not only the
//! thesis' scalar form, for which [`crate::controller::opt`] is the
//! reference).
//!
//! # What it computes
//!
//! The exact N-step stochastic DP (docs/ALGORITHMS.md#problem) for a plant
//! with n = 1 or 2 states and m = 1 or 2 controls, any `f(x, u)` (a map or
//! an RK4-discretised ODE; not necessarily input-affine):
//!
//! ```text
//! J_N = gN,   J_k(x) = min_u g(x, u) + Q_{k+1}(f(x, u)),   Q_{k+1}(s) = E[J_{k+1}(s + w)],
//! w ~ N(0, Sigma), u continuous and unconstrained.
//! ```
//!
//! At run time [`OptNd::decide`](Controller::decide) solves the stage-0
//! minimisation at the measured state itself (not a table look-up) on
//! `Q_1`, and `Decision::value` is `J_0(x)`. Reading taken (as the scalar
//! `opt` and the Python reference do): the closed-loop policy is this
//! receding-horizon one, the same N-step problem at every step.
//!
//! # Grid and range rule
//!
//! *Coordinates.* For a diagonal Sigma the grid's axes are the state's
//! coordinates (bit for bit `y = x`); otherwise `y = V' x` with `V` the
//! eigenvectors of Sigma ([`Frame`]), so that the noise is independent
//! along the grid's axes (standard deviations `sqrt(lambda_a)`) and the
//! expectation factorises. The plant, the cost and the controls stay in
//! state coordinates; only the value functions live on the grid.
//!
//! *Grid.* A uniform tensor grid, [`OptNdConfig::points`] per axis
//! ([`DEFAULT_POINTS`] = 81), over a box from the *range rule*, which uses
//! the problem alone:
//!
//! 1. a provisional box: the bounding box of the initial states and
//!    `x_ref`, widened per axis by half its width or `2 margin_sds` noise
//!    standard deviations, whichever is more;
//! 2. a coarse `opt` ([`RULE_POINTS`] = 21 per axis) on it, and its closed
//!    loops on the plant from every initial state and from `x_ref`: one
//!    noise-free run and [`RULE_RUNS`] = 10 noisy ones each (fixed seed
//!    [`RULE_SEED`]), over the plant's episode length (else 2 N steps);
//!    the hull of every state and successor mean they visit;
//! 3. the grid's box: that hull widened per axis by `margin_sds` = 6 noise
//!    standard deviations plus `margin_frac` = 10 % of its width. If that
//!    box does not lie inside the provisional one, or a closed-loop decision
//!    left the coarse grid, the provisional box grows and steps 2-3 repeat
//!    (at most [`RULE_ROUNDS`] rounds; [`RangeReport`] says what happened).
//!
//! (A closed loop of the LQ controller of the linearisation was tried first
//! as the "simple controller": on sine-chain it swings to |x2| = 15, a box
//! 10 times too large.) The boxes this gives the shipped plants, against
//! the hull of the Python reference's own closed loops, are in
//! docs/ALGORITHMS.md#opt-in-two-dimensions.
//!
//! *Beyond the grid* every function on it (`J_k`, `Q_k`) is extended axis
//! by axis by the quadratic Taylor polynomial of its spline at the end (C2
//! across the border, exact for quadratics; [`Axis::basis`]). That is a
//! reading, not the DP: it is used by the Gaussian windows of border points
//! and by successors that leave the grid. Where a successor reads it and
//! that polynomial bends down, the tangent at the end is taken instead (C1;
//! [`TensorSpline`]): a quadratic that bends down can outrun the control
//! cost `1/2 u'Ru`, and then `V(u)` has no minimum (sine-chain at noise
//! (0.05, 0.1) is such a case: docs/MEASUREMENTS.md). Every such successor
//! or minimiser is counted, never silent: per stage of the build
//! ([`StageStats::successor_outside`], [`StageStats::u_border`]) and at run
//! time ([`Fallbacks::out_of_range`]: the measured state outside the grid,
//! its optimal successor outside, or its control on the u range's edge).
//! In the build, grid states at the border whose dynamics point outward do
//! have successors outside (counted and reported; the docs give the counts
//! of the shipped plants); in every closed loop of the tests the count is 0.
//!
//! # Expectation
//!
//! `J_{k+1}` is the not-a-knot tensor-product cubic spline through its grid
//! values (thesis Appendix E.1: the spline along axis 0 of the splines along
//! axis 1; [`TensorSpline`]). On a grid line it is the 1-D not-a-knot
//! spline of that line's values, and its Gaussian expectation factorises
//! per axis, so `Q_{k+1}` at the grid points is exact by two passes: along
//! axis 0 for every grid line, then along axis 1 of the first pass's values
//! (whose 1-D splines are exactly the first pass applied to the tensor
//! spline's, extension included: the extension is a linear operator per
//! axis, so it commutes with the other axis' expectation). Each pass is a
//! discrete convolution with a kernel computed once per axis ([`AxisKernel`],
//! the integrals of each cubic piece and of the quadratic extensions against
//! the Gaussian): in closed form (erf/exp recurrence of the truncated
//! moments about the cell's end nearest the mean) when cells are at least
//! 2 sigma wide (the reactor's), by composite
//! 8-point Gauss-Legendre on sub-cells of at most sigma / 2 otherwise (error
//! term below 1e-21 relative). The two agree to 2e-15 h^k where both apply,
//! the convolution agrees with the erf closed form
//! [`CubicSpline::gaussian_integral`](crate::math::spline::CubicSpline::gaussian_integral)
//! to 2e-15 relative, and integrates quadratics exactly (unit tests). The
//! window is cut at [`DEFAULT_TAIL_SDS`] = 10 standard deviations (mass
//! 1.5e-23 dropped). Cost O(points x window) per axis. `Q_{k+1}` is then
//! itself the tensor spline through those values, evaluated with its exact
//! gradient and Hessian.
//!
//! # Minimisation
//!
//! At a state x, `V(u) = g(x, u) + Q_{k+1}(V' f(x, u))` ([`Objective`]):
//!
//! * *u range.* From candidates (u_ref, the LQ control
//!   `u_ref - K_0 (x - x_ref)` of the linearisation at the target, and the
//!   next stage's optimal control at the same grid state; at run time the
//!   stage-1 control of the nearest grid state): `B = min V(u_c) - g(x,
//!   u_ref) - min(0, min Q)`. Since Q >= 0, every u with `V(u) <= V(u_c)`
//!   satisfies `1/2 (u - u_ref)' R (u - u_ref) <= B`: the global minimiser
//!   lies in that ellipse, and the scan covers its bounding box (times
//!   1.05). A minimiser on the box's edge (only possible where the
//!   extension makes Q negative, or by rounding) doubles the box, up to
//!   [`WIDENINGS`] = 3 times; if it still sits there it is counted
//!   (`u_border`). None in any build or closed loop of the tests.
//! * *Scan.* Uniform, with a spacing that moves the successor by about one
//!   grid cell per step along each axis (from the plant's Jacobian at the
//!   best candidate), [`SCAN_1D`] = 16..400 points for one control,
//!   [`SCAN_2D`] = 12..32 per control for two.
//! * *Polish.* The [`POLISHED`] = 3 best discrete local minima of the scan:
//!   one control by Newton's method on `V'` within the scan bracket,
//!   safeguarded by bisection on the sign of `V'` (golden section if `V'`
//!   does not bracket); two controls by Newton with the Hessian shifted to
//!   positive definiteness where it is not and an Armijo line search. Exact
//!   derivatives: `V_u = R (u - u_ref) + f_u' grad Q`, `V_uu = R + f_u' H_Q
//!   f_u + sum_i (grad Q)_i f_i,uu`, with the plant's Jacobian and Hessian
//!   ([`crate::plant::Plant::derivs`]). The best is the global minimum over
//!   the range *as far as the scan resolves its basins*: a basin narrower
//!   than a scan step could be missed (not proven impossible; the scan step
//!   is one grid cell of successor motion, below what Q's spline resolves).
//!
//! `decide` is a pure function of x (no warm start from earlier calls) and
//! allocation-free after construction ([`Scan`] holds the scan's storage).
//!
//! # Accuracy
//!
//! Checked by tests/opt_nd.rs: linear plants with quadratic costs (two
//! states and one control with a full Sigma, so the rotated grid; two states
//! and two controls with a full R; one state), where the tensor spline
//! reproduces quadratics and the expectation of a quadratic is exact, so the
//! first control must be the Riccati feedback `u_ref - L_0 (x - x_ref)` and
//! `J_0` must be `1/2 e' K_0 e + 1/2 sum_{k=1}^{N} tr(Sigma K_k)` (`K_N = P`)
//! to rounding; sine-pair against the scalar `opt` at each coordinate; and
//! the independent Python reference (tests/reference/vector_ref.py) at its
//! x0 and on its stored noise in closed loop. The measured figures, by grid
//! size, with the build times: docs/ALGORITHMS.md#opt-in-two-dimensions
//! (`cargo run --release --example opt_nd_grid` prints them).
//! [`OptNdAccuracy::check`]: the refinement check against the grid with
//! `(points + 1) / 2` points per axis (largest |du| and |dJ_0| at given
//! states) and the build's border counts, in every bench report with `opt`.
//!
//! Not checked: plants whose optimal closed loops leave the rule's hull by
//! more than its margins (they would be counted, not hidden), and the
//! global optimality of the scan beyond the resolution argument above.

mod grid;
mod kernel;
mod minimise;
mod spline;
mod table;

pub use grid::{
    closed_loops, widen, Frame, Hull, Lq, RangeReport, RULE_POINTS, RULE_ROUNDS, RULE_RUNS,
    RULE_SEED,
};
pub use kernel::{near_moments, AxisKernel, KernelRule};
pub use minimise::{Objective, Outcome, Scan, POLISHED, SCAN_1D, SCAN_2D, WIDENINGS};
pub use spline::{Axis, Bend, Eval, FitScratch, Knots, SplineAxis, TensorSpline};
pub use table::{expectation, expectation_values, NdDecision, OptNdTable, StageStats};

use std::sync::Arc;

use super::cache::TableCache;
use super::{Controller, Decision, Fallbacks};
use crate::error::Result;
use crate::problem::Problem;
use crate::vector::State;

/// Grid points per axis of the default table.
pub const DEFAULT_POINTS: usize = 81;
/// The Gaussian window is cut at this many standard deviations.
pub const DEFAULT_TAIL_SDS: f64 = 10.0;
/// The range rule's margin beyond its closed loops' hull, in noise
/// standard deviations of each grid axis ...
pub const DEFAULT_MARGIN_SDS: f64 = 6.0;
/// ... plus this fraction of the hull's width.
pub const DEFAULT_MARGIN_FRAC: f64 = 0.1;

/// Build options of an [`OptNdTable`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct OptNdConfig {
    /// Grid points per axis over the rule's box.
    pub points: usize,
    /// Cut of the Gaussian window, in standard deviations.
    pub tail_sds: f64,
    /// The range rule's margins (module docs).
    pub margin_sds: f64,
    pub margin_frac: f64,
    /// The box scaled by this factor about its centre at the same spacing
    /// (`>= 1`; more points), for accuracy checks.
    pub enlarge: f64,
}

impl Default for OptNdConfig {
    fn default() -> Self {
        OptNdConfig {
            points: DEFAULT_POINTS,
            tail_sds: DEFAULT_TAIL_SDS,
            margin_sds: DEFAULT_MARGIN_SDS,
            margin_frac: DEFAULT_MARGIN_FRAC,
            enlarge: 1.0,
        }
    }
}

impl OptNdConfig {
    /// The default configuration with `points` per axis.
    pub fn with_points(points: usize) -> OptNdConfig {
        OptNdConfig {
            points,
            ..OptNdConfig::default()
        }
    }
}

/// The default-configuration table for `problem`, built on first use and
/// cached for the process (keyed by the whole problem).
///
/// # Errors
/// As [`OptNdTable::build`] (not cached then).
pub fn try_table_for(problem: &Problem) -> Result<Arc<OptNdTable>> {
    static CACHE: TableCache<Result<Arc<OptNdTable>>> = TableCache::new();
    let entry = CACHE.get_or_build(problem, || {
        OptNdTable::build(problem, &OptNdConfig::default()).map(Arc::new)
    });
    match &*entry {
        Ok(t) => Ok(Arc::clone(t)),
        Err(e) => Err(crate::error::Error::Numerical(format!(
            "opt: building the table for plant '{}' failed: {e}",
            problem.plant.name()
        ))),
    }
}

/// [`try_table_for`], panicking on failure.
///
/// # Panics
/// If the build fails (dimensions beyond 2, a plant not finite on the grid).
pub fn table_for(problem: &Problem) -> Arc<OptNdTable> {
    try_table_for(problem).unwrap_or_else(|e| panic!("{e}"))
}

/// The exact stochastic N-step MPC policy in up to two states and controls.
#[derive(Clone, Debug)]
pub struct OptNd {
    problem: Problem,
    table: Arc<OptNdTable>,
    scan: Scan,
    out_of_range: u64,
    last: Option<NdDecision>,
}

impl OptNd {
    /// The controller for `problem` (builds or reuses the cached default
    /// table).
    ///
    /// # Panics
    /// As [`table_for`].
    pub fn new(problem: &Problem) -> OptNd {
        OptNd::with_table(table_for(problem))
    }

    /// [`OptNd::new`] with the build's error instead of a panic.
    pub fn try_new(problem: &Problem) -> Result<OptNd> {
        Ok(OptNd::with_table(try_table_for(problem)?))
    }

    /// The controller on a given table (e.g. one built with another
    /// [`OptNdConfig`]).
    pub fn with_table(table: Arc<OptNdTable>) -> OptNd {
        OptNd {
            problem: table.problem().clone(),
            table,
            scan: Scan::default(),
            out_of_range: 0,
            last: None,
        }
    }

    /// Its table.
    pub fn table(&self) -> &OptNdTable {
        &self.table
    }

    /// The last decision with its border flags.
    pub fn last(&self) -> Option<&NdDecision> {
        self.last.as_ref()
    }

    /// Calls at a state outside the grid, or whose optimal successor left
    /// the grid or whose control sat on the u range's edge.
    pub fn out_of_range_calls(&self) -> u64 {
        self.out_of_range
    }
}

impl Controller for OptNd {
    fn name(&self) -> &'static str {
        "opt"
    }

    fn problem(&self) -> &Problem {
        &self.problem
    }

    fn decide(&mut self, x: &[f64]) -> Decision {
        let d = self.table.decide(x, &mut self.scan);
        if d.out_of_range() {
            self.out_of_range += 1;
        }
        self.last = Some(d);
        Decision {
            u: d.u,
            value: Some(d.value),
        }
    }

    fn fallbacks(&self) -> Fallbacks {
        Fallbacks {
            out_of_range: self.out_of_range,
            ..Fallbacks::default()
        }
    }
}

/// How well `opt`'s grid resolves one problem: its refinement check
/// against a grid of half the points per axis, and the border counts.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct OptNdAccuracy {
    /// Points per axis of the default grid.
    pub points: usize,
    /// The largest `|du|` (any control) at the checked states between the
    /// default grid and one with `(points + 1) / 2` points per axis.
    pub refinement_du: f64,
    /// The largest `|dJ_0|` there.
    pub refinement_dj: f64,
    /// Grid states of any stage of the default build whose minimiser sat on
    /// the u range's edge.
    pub u_border_in_build: usize,
    /// Grid states of any stage whose optimal successor left the grid (the
    /// grid's border region; see [`StageStats::successor_outside`]).
    pub successor_outside_in_build: usize,
    /// Checked states outside the grid, or whose successor left it, or on
    /// the u range's edge (default grid).
    pub out_of_range_at_states: usize,
}

impl OptNdAccuracy {
    /// The check for `problem` at the states `xs` (builds the coarser table;
    /// the default one comes from the cache).
    pub fn check(problem: &Problem, xs: &[State]) -> Result<OptNdAccuracy> {
        let fine = try_table_for(problem)?;
        let coarse = OptNdTable::build(
            problem,
            &OptNdConfig::with_points(DEFAULT_POINTS.div_ceil(2)),
        )?;
        let mut scan = Scan::default();
        let (mut du, mut dj, mut flagged) = (0.0f64, 0.0f64, 0);
        for x in xs {
            let a = fine.decide(x, &mut scan);
            let b = coarse.decide(x, &mut scan);
            for j in 0..problem.controls() {
                du = du.max((a.u[j] - b.u[j]).abs());
            }
            dj = dj.max((a.value - b.value).abs());
            flagged += usize::from(a.out_of_range());
        }
        Ok(OptNdAccuracy {
            points: DEFAULT_POINTS,
            refinement_du: du,
            refinement_dj: dj,
            u_border_in_build: fine.u_border_in_build(),
            successor_outside_in_build: fine.successor_outside_in_build(),
            out_of_range_at_states: flagged,
        })
    }
}
