//! `dp11`: dynamic programming on the adaptive grid without splines
//! (Section 4.5.1). Same `G_k^ext` (11 states per stage) and the same seven
//! candidate controls per state as `spline`, but `J_{k+1}` is known only at
//! the 11 grid points, and its expectation is the sum of those values weighted
//! with the Gaussian mass of each point's cell (cells bounded by midpoints,
//! the outer cells to +-inf), centred at the successor mean. Minimum over the
//! candidates, no interpolation.

use super::better;
use super::grid::{soft_state_cost, within_bounds, AdaptiveGrid, GridDp, EXT_POINTS, INIT_POINTS};
use crate::math::gauss;
use crate::problem::Problem;

/// The DP of `dp11` and its workspace (the controller is
/// [`OnGrid<Dp11>`](super::grid::OnGrid)).
#[derive(Clone, Debug)]
pub struct Dp11 {
    /// `J_k` at `G_k^ext`, per stage.
    values: Vec<[f64; EXT_POINTS]>,
}

impl Dp11 {
    /// The controller for `problem`.
    pub fn new(problem: &Problem) -> Dp11 {
        let n = problem.horizon;
        Dp11 {
            values: vec![[0.0; EXT_POINTS]; n + 1],
        }
    }
}

/// The DP of `dp11` from the measured state `x0` on `grid`, with `J_k` kept in
/// `values`: the control and its value; `None` on numerical failure.
fn dynamic_programming(
    values: &mut [[f64; EXT_POINTS]],
    problem: &Problem,
    grid: &AdaptiveGrid,
    x0: f64,
) -> Option<(f64, f64)> {
    let (n, cost, plant, sigma) = (
        problem.horizon,
        &problem.cost,
        &problem.plant,
        problem.sigma(),
    );
    for (v, &x) in values[n].iter_mut().zip(grid.ext(n)) {
        *v = soft_state_cost(problem, cost.terminal1(x), x);
    }
    let mut masses = [0.0; EXT_POINTS];
    let mut e = [0.0; INIT_POINTS];
    for k in (0..n).rev() {
        let next_init = *grid.init(k + 1);
        let next_ext = grid.ext(k + 1);
        for (ej, &xj) in e.iter_mut().zip(&next_init) {
            gauss::cell_masses(next_ext, xj, sigma, &mut masses);
            *ej = masses.iter().zip(&values[k + 1]).map(|(m, v)| m * v).sum();
        }
        let states: &[f64] = if k == 0 {
            std::slice::from_ref(&x0)
        } else {
            grid.ext(k)
        };
        for (i, &xi) in states.iter().enumerate() {
            let drift = plant.f0(xi);
            let (mut best_v, mut best_u) = (f64::INFINITY, f64::NAN);
            for j in 0..INIT_POINTS {
                let u = next_init[j] - drift;
                let v = cost.stage1(xi, u) + e[j];
                if better(v, u, best_v, best_u) {
                    (best_v, best_u) = (v, u);
                }
            }
            if problem.is_bounded() && !problem.bounds.contains(&[best_u]) {
                (best_v, best_u) =
                    within_bounds(problem, xi, drift, &next_init, &e, next_ext, &values[k + 1]);
            }
            if !best_v.is_finite() {
                return None;
            }
            let best_v = soft_state_cost(problem, best_v, xi);
            if k == 0 {
                return Some((best_u, best_v));
            }
            values[k][i] = best_v;
        }
    }
    None
}

impl GridDp for Dp11 {
    fn name(&self) -> &'static str {
        "dp11"
    }

    fn dynamic_programming(
        &mut self,
        problem: &Problem,
        grid: &AdaptiveGrid,
        x: f64,
    ) -> Option<(f64, f64)> {
        dynamic_programming(&mut self.values, problem, grid, x)
    }
}
