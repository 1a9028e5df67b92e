//! `opt`: the reference optimum — the exact stochastic N-step MPC
//! policy, computed offline to numerical precision, so that every report can
//! show each controller's gap to it.
//!
//! # What it computes
//!
//! At each measured state `x` it applies the first control of the optimal
//! N-step stochastic policy (docs/ALGORITHMS.md#problem):
//! `J_N = gN`, `J_k(x) = min_u g(x, u) + E[J_{k+1}(f0(x) + u + w)]`,
//! `w ~ N(0, sigma^2)`, `u` continuous and unconstrained. `Decision::value` is
//! `J_0(x)`, the N-step expected cost. (This is not a lower bound of the
//! 10-step closed-loop cost; see docs/ALGORITHMS.md#opt.)
//!
//! The plants are input-affine, so substitute the successor mean
//! `s = f0(x) + u`:
//!
//! ```text
//! J_k(x) = 1/2 (x - c)^2 + min_s V_k(s; x),   V_k(s; x) = a/2 (s - f0(x))^2 + Q_{k+1}(s),
//! Q_{k+1}(s) = E[J_{k+1}(s + w)] = integral J_{k+1}(y) N(y; s, sigma^2) dy,
//! ```
//!
//! and `u = s* - f0(x)`. `Q_{k+1}` depends on `s` only, so one stage costs one
//! expectation per successor grid point plus one one-dimensional minimisation
//! per state.
//!
//! # Grid and range rule
//!
//! One uniform grid `x_j = lo + j h`, `j = 0..n`, for all stages ([`StateGrid`]).
//! Its inner part `S = [x_D, x_{n-1-D}]` is the *successor range*: the
//! minimisation over `s` runs over `S`, and `D h >= K sigma` (`K = 9`,
//! [`DEFAULT_TAIL_SDS`]), so the Gaussian window `s +- K sigma` of every
//! `s` in `S` lies on the grid. Nothing is ever extrapolated; the mass beyond
//! `K sigma` is `2 Phi(-9) ~ 2e-19` (times a value of the size of `J` there,
//! which grows only quadratically) and is dropped.
//!
//! `S` ([`successor_range`]) is the smallest interval (found by a monotone
//! fixed-point iteration) that contains `c +- m`, `m = 1 + 2 sigma`, and the
//! drift range `f0([lo, hi])` widened by `m`, where the grid `[lo, hi]` is
//! `S +- K sigma` joined with the plant's initial states. The drift range is
//! sampled ([`crate::plant::Plant::f0_range`]: 4097 points and a slope margin),
//! so the rule needs nothing but f0. For a drift that grows more slowly than
//! the identity far out (both thesis plants: sine is bounded, shifted-sine has
//! slope 1/2 on average) the iteration settles; otherwise it stops at
//! [`MAX_GROWTH`] times its starting width and border hits are counted.
//! The optimal successor of a state lies between its drift `f0(x)` and the
//! region near `c` where `Q` is smallest, up to the ripples of `Q`: `m` is
//! slack for those. So every grid state's minimiser lies inside `S` and
//! every value on the grid is the unconstrained DP value. This is checked, not
//! assumed: each stage counts the states whose minimiser lands on a border of
//! `S` ([`OptTable::clamped`]), and the tests require zero for the thesis'
//! problems and the shipped examples. Default grids ([`DEFAULT_POINTS`] =
//! 3001 points, `h` below `0.025 sigma` for all six thesis cases; for a sigma tiny against the range
//! the spacing exceeds sigma — sine/0.001 has `h = 1.3 sigma` — and the
//! accuracy degrades gracefully: 3001 vs 6001 points differ by 3e-7 in `J_0`):
//!
//! | plant/sigma | grid | S | h / sigma |
//! | --- | --- | --- | --- |
//! | sine/0.1 | [-3.1, 3.1] | [-2.2, 2.2] | 0.021 |
//! | sine/0.2 | [-4.2, 4.2] | [-2.4, 2.4] | 0.014 |
//! | sine/0.3 | [-5.3, 5.3] | [-2.6, 2.6] | 0.012 |
//! | shifted-sine/1 | [-25.1, 22.3] | [-16.1, 13.3] | 0.016 |
//! | shifted-sine/3 | [-69.1, 66.4] | [-42.1, 39.3] | 0.015 |
//! | shifted-sine/5 | [-113.2, 110.4] | [-68.1, 65.4] | 0.015 |
//!
//! The closed loops of `init` and `spline` from the thesis' x0 sweeps stay in
//! `[-1.6, 1.6]` (sine/0.3) and `[-25, 21]` (shifted-sine/5), and their
//! successor means within `[-0.7, 0.7]` and `[-8, 7]` (measured, 300 runs per
//! x0): far inside. A measured state outside the grid is still solved exactly
//! at run time (a full scan over `S`, see below) as long as its optimal
//! successor lies in `S` — always for `sine` (bounded drift); for
//! `shifted-sine` while `|f0(x)|` stays well inside `S`, e.g. `|x| <~ 40` at
//! sigma = 1. Beyond that the minimiser is clamped to the border of `S` (a
//! finite, sensible but suboptimal control; [`Opt::clamped_calls`] counts it).
//!
//! # Expectation
//!
//! `J_{k+1}` is represented by the not-a-knot cubic spline through its grid
//! values, and `Q_{k+1}` is the *exact* Gaussian expectation of that spline at
//! the successor grid points ([`Expectation`]). Gauss-Hermite is not used: the
//! value functions ripple on scales below sigma and have kinks, and 40 nodes
//! are off by ~1e-2 there (docs/ALGORITHMS.md#numerical-notes; `tests/opt.rs`
//! shows it). On the uniform grid the expectation is a discrete convolution:
//! with piece `p` of the spline written `sum_k c_{p,k} t^k`, `t = y - x_p` in
//! `[0, h]`,
//!
//! ```text
//! Q(x_i) = sum_{d=-D}^{D-1} sum_{k=0}^{3} c_{i+d,k} W_k(d),
//! W_k(d) = integral_0^h t^k N(d h + t; 0, sigma^2) dt,
//! ```
//!
//! and the kernel `W` depends only on the offset `d`. It is computed once per
//! grid by 8-point Gauss-Legendre on each cell: the integrand is a polynomial
//! times a Gaussian over an interval of at most a few hundredths of sigma, for
//! which that rule is exact to far below rounding (error ~ `(h/sigma)^16`). In
//! the local coordinate `t` the four terms of a piece are all of one size: no
//! cancellation (unlike a Taylor expansion about a far-away mean), and no
//! transcendental function in the O(n D) loop. This agrees with the
//! erf-based closed form
//! [`CubicSpline::gaussian_integral`](crate::math::spline::CubicSpline::gaussian_integral) and with composite
//! Gauss-Legendre to 5e-15 relative (tests).
//!
//! `Q_{k+1}` is smooth (a Gaussian convolution), and is itself represented
//! by the not-a-knot spline through its values at the successor grid points.
//!
//! # Minimisation
//!
//! `V(s) = a/2 (s - e)^2 + Q(s)`, `e = f0(x)`, is a piecewise cubic with the
//! breaks of `Q`'s spline: on each piece its derivative is a quadratic. Per
//! state, V is first scanned at the successor grid points; `Q` has no
//! features below the scale sigma and the spacing is < 0.025 sigma, so every
//! basin of V shows up as a discrete local minimum of the scan. Around each
//! discrete local minimum V is minimised exactly on the two adjacent pieces
//! (roots of the quadratic derivative, and the piece ends), and the best of
//! these is the global minimum over `S`. The [`HINTS`] best local minima of
//! each grid state at stage 0 are kept for run time.
//!
//! Stages `N-1 .. 0` run on the grid offline ([`OptTable::build`], shared
//! through a process-wide cache, [`table_for`]). At run time [`OptTable::decide`]
//! solves stage 0 at the measured state itself — `V(s; x)` with the exact
//! `f0(x)` on `Q_1`, continuous in `s` — but only near the local minima
//! tabulated at the two grid states that bracket `x`: a window of a few pieces
//! around each, minimised exactly and widened while the minimum sits on its
//! edge (so it follows a minimiser that moved further than expected). A local
//! minimum that is global at some `x` between two grid states `h` apart but
//! is not among the local minima at either of them would have to be born and
//! become global within `h`: not a concern at this spacing. Outside the grid
//! the whole of `S` is scanned (the slower path). Allocation-free.
//!
//! # Accuracy (tests/opt.rs, measured)
//!
//! - Grid refinement, 3001 against 6001 points, at the 11 thesis x0 of all six
//!   (plant, sigma) cases: `|du| <= 1.9e-8`, relative `|dJ_0| <= 2e-10`
//!   (Monte-Carlo standard errors are ~1e-3 relative). The error falls
//!   roughly like `h^3` (kinks): shifted-sine/1 gives `|du|` = 1.4e-6, 2.3e-7,
//!   1.9e-8 at 751, 1501, 3001 points. No state of any stage is clamped.
//! - Widening the successor range by `2 sigma + 1` on each side at the same
//!   spacing: `|du| <= 3.2e-13`, relative `|dJ_0| <= 1e-15`.
//! - The expectation equals the erf closed form and composite 20-point
//!   Gauss-Legendre (per spline piece) to <= 5e-15 relative, for every stage.
//!   Gauss-Hermite with 40 nodes on the same splines is off by up to 1.1e-2
//!   (shifted-sine/1), 7.5e-3 (shifted-sine/5), 1e-4 (shifted-sine/3) and
//!   9e-6 (sine/0.3) in absolute terms near the x0 sweeps.
//! - Linear plants (`f0(x) = A x`): the stages reproduce the Riccati `K_k`
//!   and the constant `sigma^2 sum_{j>k} K_j` to 2e-15 relative and the
//!   certainty-equivalent successor to 5e-13.
//! - Monte-Carlo of the N-step policy (3000 runs) agrees with `J_0` within
//!   2.1 standard errors; `init`, `spline` and `dp202` run as receding-horizon
//!   policies over the same N steps on the same noise are worse (they ignore
//!   that the horizon shrinks, so part of the gap is structural).

mod expectation;
mod grid;
mod stage;
mod table;

pub use expectation::Expectation;
pub use grid::{successor_range, StateGrid, MAX_GROWTH};
pub use stage::{dp_stage, Stage, SuccessorCost};
pub use table::{OptAccuracy, OptTable};

use crate::vector::Control;
use std::sync::Arc;

use super::cache::TableCache;
use super::{Controller, Decision, Fallbacks};
use crate::error::{Error, Result};
use crate::problem::Problem;

/// Grid points of the default table (before rounding to whole cells).
pub const DEFAULT_POINTS: usize = 3001;
/// The Gaussian window is cut at this many standard deviations.
pub const DEFAULT_TAIL_SDS: f64 = 9.0;
/// Local minima kept per grid state for the run-time search.
pub const HINTS: usize = 4;

/// Build options of an [`OptTable`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OptConfig {
    /// Grid points over the rule's range (the spacing follows from it).
    pub points: usize,
    /// Cut of the Gaussian window, in standard deviations.
    pub tail_sds: f64,
    /// Extra width added on both sides of the rule's successor range, at the
    /// same spacing (rounded up to whole cells). For accuracy checks.
    pub widen: f64,
}

impl Default for OptConfig {
    fn default() -> Self {
        OptConfig {
            points: DEFAULT_POINTS,
            tail_sds: DEFAULT_TAIL_SDS,
            widen: 0.0,
        }
    }
}

/// Checks that `f0` is finite on every state of `opt`'s default grid (the
/// successor range and the noise tails around it, wider than where the
/// states of a run go): the tabulated DP needs `f0` there.
pub fn check_domain(problem: &Problem) -> Result<()> {
    let config = OptConfig::default();
    let plant = &problem.plant;
    let (grid, _) = StateGrid::for_problem(problem, &config).map_err(|e| {
        Error::Plant(format!(
            "plant '{}': opt cannot lay its grid: {e}",
            plant.name()
        ))
    })?;
    match (0..grid.len())
        .map(|j| grid.x(j))
        .find(|&x| !plant.f0(x).is_finite())
    {
        None => Ok(()),
        Some(x) => {
            let (lo, hi) = grid.range();
            Err(Error::Plant(format!(
                "plant '{}': opt needs f0 finite on its whole grid [{lo:.4}, {hi:.4}] \
                 (the successor range and {} sigma around it), but f0 = {} is not finite at \
                 x = {x:.4}; run the other controllers (--controllers without opt)",
                plant.name(),
                config.tail_sds,
                plant.f0_source()
            )))
        }
    }
}

/// The default-configuration table for `problem`, built on first use and
/// cached for the process.
///
/// # Panics
/// If the build fails: a plant whose f0 is not finite on the grid, which
/// [`check_domain`] reports as an error before any work.
pub fn table_for(problem: &Problem) -> Arc<OptTable> {
    static CACHE: TableCache<OptTable> = TableCache::new();
    CACHE.get_or_build(problem, || {
        OptTable::build(problem, &OptConfig::default())
            .unwrap_or_else(|e| panic!("opt: building the table for {problem:?} failed: {e}"))
    })
}

/// The exact stochastic N-step MPC policy, computed offline.
#[derive(Clone, Debug)]
pub struct Opt {
    problem: Problem,
    table: Arc<OptTable>,
    clamped_calls: u64,
}

impl Opt {
    /// The controller for `problem` (builds or reuses the cached table).
    pub fn new(problem: &Problem) -> Opt {
        Opt::with_table(table_for(problem))
    }

    /// The controller on a given table (e.g. one built with another [`OptConfig`]).
    pub fn with_table(table: Arc<OptTable>) -> Opt {
        Opt {
            problem: table.problem().clone(),
            table,
            clamped_calls: 0,
        }
    }

    /// Its table.
    pub fn table(&self) -> &OptTable {
        &self.table
    }

    /// Calls whose optimal successor was clamped to the border of the
    /// successor range (measured states far outside the grid).
    pub fn clamped_calls(&self) -> u64 {
        self.clamped_calls
    }
}

impl Controller for Opt {
    fn name(&self) -> &'static str {
        "opt"
    }

    fn problem(&self) -> &Problem {
        &self.problem
    }

    fn decide(&mut self, x: &[f64]) -> Decision {
        let x = x[0];
        let (u, value, s) = self.table.decide_with_successor(x);
        let (lo, hi) = self.table.successors[0].range();
        if s == lo || s == hi {
            self.clamped_calls += 1;
        }
        Decision {
            u: Control::scalar(u),
            value: Some(value),
        }
    }

    fn fallbacks(&self) -> Fallbacks {
        Fallbacks {
            out_of_range: self.clamped_calls,
            ..Fallbacks::default()
        }
    }
}
