//! `spline`, `spline-ut`, `spline-ut-scaled`: dynamic programming with a
//! cubic-spline value function on the adaptive grid (Algorithms 4, 8; F.2).
//!
//! From `init`'s control sequence the adaptive grid is built
//! ([`AdaptiveGrid`]); `J_N` is the not-a-knot spline of `gN` on `G_N^ext`.
//! For k = N-1 .. 0, each successor `x_{k+1}^(j)` of `G_{k+1}^init` gets its
//! expected cost-to-go `E_j`; each state of `G_k^ext` gets the seven controls
//! `u^(i,j) = x_{k+1}^(j) - f0(x_k^(i))` that reach those successors, the
//! values `V = g + E_j`, a spline of V in u and its global minimum over the
//! span of the seven controls; `J_k` is the spline of those minima. At k = 0
//! only the measured state is needed, and its minimiser is the control.
//!
//! The spline of V in u is not fitted state by state: in exact arithmetic it
//! is `g(x, u)` (a parabola in u, which the not-a-knot spline reproduces) plus
//! the spline of `E_j` over the successors, shifted by `f0(x)`, so one spline
//! of E per stage serves every state, and each state only adds its parabola
//! (the same minimiser up to rounding; docs/ALGORITHMS.md#spline).
//!
//! The variants differ in `E_j` only (Section 4.4): `spline` integrates the
//! piecewise cubic against the Gaussian exactly over `[min G_{k+1}^ext, max
//! G_{k+1}^ext]`, not renormalised (Remark F.1; the thesis used adaptive
//! quadrature, the closed form is exact); `spline-ut` uses the unscaled
//! unscented transformation (kappa = 2); `spline-ut-scaled` the scaled one
//! with alpha = 0.01 and the weights of (D.15). The UT variants evaluate the
//! spline at their sigma points, extrapolating with the end pieces there.

use super::grid::{soft_state_cost, AdaptiveGrid, GridDp, EXT_POINTS, INIT_POINTS};

use crate::math::spline::CubicSpline;
use crate::math::unscented;
use crate::problem::Problem;

/// How `E[J_{k+1}(x_{k+1}^(j) + w)]` is computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExpectationRule {
    /// Closed-form integral of the spline against the Gaussian (`spline`).
    Exact,
    /// Unscaled unscented transformation, kappa = 2 (`spline-ut`).
    Unscented,
    /// Scaled unscented transformation, alpha = 0.01 (`spline-ut-scaled`).
    ScaledUnscented,
}

/// Scaling parameter alpha of `spline-ut-scaled` (Section 4.4).
pub const SCALED_ALPHA: f64 = 0.01;

/// One stage of the last call: its grid and value function, for display.
#[derive(Clone, Debug, Default)]
pub struct StageView {
    /// Stage index k (0 = the measured state).
    pub k: usize,
    /// `G_k^init`.
    pub init: Vec<f64>,
    /// The states where `J_k` was computed: `G_k^ext`, or only the measured
    /// state at k = 0.
    pub points: Vec<f64>,
    /// `J_k` at `points`.
    pub values: Vec<f64>,
    /// The spline of `J_k` over `points` (fitted for k >= 1).
    pub spline: CubicSpline,
}

impl StageView {
    /// Whether `spline` holds this stage's value function (k >= 1).
    pub fn has_spline(&self) -> bool {
        self.k > 0 && self.values.len() == EXT_POINTS
    }
}

/// The spline-family controller and its workspace.
#[derive(Clone, Debug)]
pub struct SplineDp {
    work: Workspace,
}

/// The DP's working memory, allocated once per controller, and its rule.
#[derive(Clone, Debug)]
struct Workspace {
    rule: ExpectationRule,
    stages: Vec<StageView>,
    /// The spline of `E_j` over the successors of the stage being built.
    efit: CubicSpline,
    /// Sigma-point offsets (in units of sigma) and weights of the UT rules.
    ut_offsets: [f64; 3],
    ut_weights: [f64; 3],
}

impl SplineDp {
    /// The controller for `problem` with expectation rule `rule`.
    pub fn new(problem: &Problem, rule: ExpectationRule) -> SplineDp {
        let n = problem.horizon;
        let sigma = problem.sigma();
        let sp = match rule {
            ExpectationRule::ScaledUnscented => {
                unscented::scaled_sigma_points(0.0, sigma * sigma, 2.0, SCALED_ALPHA, 0.0)
            }
            _ => unscented::sigma_points(0.0, sigma * sigma, 2.0),
        };
        let stages = (0..=n)
            .map(|k| StageView {
                k,
                init: Vec::with_capacity(INIT_POINTS),
                points: Vec::with_capacity(EXT_POINTS),
                values: Vec::with_capacity(EXT_POINTS),
                spline: CubicSpline::with_capacity(EXT_POINTS),
            })
            .collect();
        SplineDp {
            work: Workspace {
                rule,
                stages,
                efit: CubicSpline::with_capacity(INIT_POINTS),
                ut_offsets: sp.points,
                ut_weights: sp.weights_mean,
            },
        }
    }
}

impl Workspace {
    fn expectation(&self, j_next: &CubicSpline, mean: f64, sigma: f64, lo: f64, hi: f64) -> f64 {
        match self.rule {
            ExpectationRule::Exact => j_next.gaussian_integral(mean, sigma, lo, hi),
            _ => self
                .ut_offsets
                .iter()
                .zip(&self.ut_weights)
                .map(|(o, w)| w * j_next.eval(mean + o))
                .sum(),
        }
    }

    /// Algorithm 8 from the measured state `x0`: the control and `J_0(x0)`;
    /// `None` on numerical failure.
    fn dynamic_programming(
        &mut self,
        problem: &Problem,
        grid: &AdaptiveGrid,
        x0: f64,
    ) -> Option<(f64, f64)> {
        let n = problem.horizon;
        let cost = &problem.cost;
        let plant = &problem.plant;
        for (k, st) in self.stages.iter_mut().enumerate() {
            st.init.clear();
            st.init.extend_from_slice(grid.init(k));
            st.points.clear();
            st.values.clear();
        }
        {
            let last = &mut self.stages[n];
            last.points.extend_from_slice(grid.ext(n));
            last.values.extend(
                last.points
                    .iter()
                    .map(|&x| soft_state_cost(problem, cost.terminal1(x), x)),
            );
            last.spline.fit(&last.points, &last.values).ok()?;
        }
        let mut e = [0.0; INIT_POINTS];
        for k in (0..n).rev() {
            let next_init = *grid.init(k + 1);
            let next_ext = grid.ext(k + 1);
            let (lo, hi) = (next_ext[0], next_ext[EXT_POINTS - 1]);
            for (ej, &xj) in e.iter_mut().zip(&next_init) {
                *ej = self.expectation(&self.stages[k + 1].spline, xj, problem.sigma(), lo, hi);
                if !ej.is_finite() {
                    return None;
                }
            }
            let states: &[f64] = if k == 0 {
                std::slice::from_ref(&x0)
            } else {
                grid.ext(k)
            };
            // V(u) = g(x, u) + E at the successors x_{k+1}^(j) = f0(x) + u: its spline is
            // the parabola of g plus the spline of E over the successors, the same for
            // every state of the stage (CubicSpline::minimum_with_parabola).
            self.efit.fit(&next_init, &e).ok()?;
            let (s_lo, s_hi) = (next_init[0], next_init[INIT_POINTS - 1]);
            let mut u0 = (f64::NAN, f64::NAN);
            let st = &mut self.stages[k];
            for &xi in states {
                let drift = plant.f0(xi);
                let (mut s_star, mut w_star) =
                    self.efit.minimum_with_parabola(cost.a(), drift, s_lo, s_hi);
                let bounds = &problem.bounds;
                if problem.is_bounded() && !bounds.contains(&[s_star - drift]) {
                    // The minimum over the successors the bounds reach; where
                    // none of the span is, the bound nearest to it.
                    let (f_lo, f_hi) = (drift + bounds.lo()[0], drift + bounds.hi()[0]);
                    let (a, b) = (s_lo.max(f_lo), s_hi.min(f_hi));
                    let (a, b) = if a <= b {
                        (a, b)
                    } else if f_hi < s_lo {
                        (f_hi, f_hi)
                    } else {
                        (f_lo, f_lo)
                    };
                    (s_star, w_star) = self.efit.minimum_with_parabola(cost.a(), drift, a, b);
                }
                let mut ustar = s_star - drift;
                if problem.is_bounded() {
                    // drift + bound - drift may round past the bound.
                    ustar = bounds.clamp_one(0, ustar);
                }
                let vstar = soft_state_cost(problem, cost.stage1(xi, 0.0) + w_star, xi);
                if !(ustar.is_finite() && vstar.is_finite()) {
                    return None;
                }
                st.points.push(xi);
                st.values.push(vstar);
                u0 = (ustar, vstar);
            }
            if k == 0 {
                return Some(u0);
            }
            st.spline.fit(&st.points, &st.values).ok()?;
        }
        None
    }
}

impl GridDp for SplineDp {
    fn name(&self) -> &'static str {
        match self.work.rule {
            ExpectationRule::Exact => "spline",
            ExpectationRule::Unscented => "spline-ut",
            ExpectationRule::ScaledUnscented => "spline-ut-scaled",
        }
    }

    fn dynamic_programming(
        &mut self,
        problem: &Problem,
        grid: &AdaptiveGrid,
        x: f64,
    ) -> Option<(f64, f64)> {
        self.work.dynamic_programming(problem, grid, x)
    }

    fn stages(&self) -> Option<&[StageView]> {
        Some(&self.work.stages)
    }
}
