//! `dp202`: dynamic programming on an adaptive grid with many points
//! (Section 4.5.3, read as SPEC §2 fixes it).
//!
//! Stage-k states: 202 points spaced uniformly on `[min G_k^ext, max G_k^ext]`
//! (at k = 0 only the measured state). Candidate successors of a state: the
//! stage-(k+1) points inside `[min G_{k+1}^init, max G_{k+1}^init]`, each
//! reached by `u = s - f0(x)`. `E[J_{k+1}]` at a successor s is the sum of
//! `J_{k+1}` over the stage-(k+1) points weighted with the Gaussian mass of
//! each point's cell (midpoint cells, outer cells to +-inf) centred at s.
//! Minimum over the candidates; ties go to the smallest |u|, then the
//! smallest u.
//!
//! Because the successors are themselves points of the uniform stage-(k+1)
//! grid, the mass of cell l seen from successor j depends only on l - j: the
//! 202 x 202 mass matrix is Toeplitz plus two tail columns, built from 404
//! normal-tail evaluations per stage instead of 40 000.

use super::grid::{AdaptiveGrid, EXT_POINTS, INIT_POINTS};
use super::init::Init;
use super::{better, Controller, Decision, Fallbacks};
use crate::math::gauss;
use crate::problem::Problem;

/// States per stage.
pub const POINTS: usize = 202;

/// The `dp202` controller and its workspace.
#[derive(Clone, Debug)]
pub struct Dp202 {
    init: Init,
    grid: AdaptiveGrid,
    plan: Vec<f64>,
    /// Stage-(k+1) points and `J_{k+1}` there; stage-k values being built.
    next_pts: Vec<f64>,
    cur_pts: Vec<f64>,
    next_val: Vec<f64>,
    cur_val: Vec<f64>,
    /// Interior cell mass by |l - j| and tail mass by distance to the border.
    interior: Vec<f64>,
    tail: Vec<f64>,
    /// `E[J_{k+1}]` per candidate successor.
    expect: Vec<f64>,
    fallbacks: u64,
}

impl Dp202 {
    /// The controller for `problem`.
    pub fn new(problem: &Problem) -> Dp202 {
        let n = problem.horizon;
        Dp202 {
            init: Init::new(problem),
            grid: AdaptiveGrid::new(n),
            plan: vec![0.0; n],
            next_pts: vec![0.0; POINTS],
            cur_pts: vec![0.0; POINTS],
            next_val: vec![0.0; POINTS],
            cur_val: vec![0.0; POINTS],
            interior: vec![0.0; POINTS],
            tail: vec![0.0; POINTS],
            expect: vec![0.0; POINTS],
            fallbacks: 0,
        }
    }

    fn dynamic_programming(&mut self, x0: f64) -> Option<(f64, f64)> {
        let problem = *self.init.problem();
        let (n, cost, plant, sigma) = (problem.horizon, problem.cost, problem.plant, problem.sigma);
        let mut h = stage_points(&self.grid, n, &mut self.next_pts);
        for (v, &x) in self.next_val.iter_mut().zip(&self.next_pts) {
            *v = cost.terminal(x);
        }
        let last = POINTS - 1;
        for k in (0..n).rev() {
            // Masses for the uniform stage-(k+1) grid of spacing h.
            for d in 0..POINTS {
                let df = d as f64;
                self.interior[d] = gauss::interval_mass(0.0, sigma, (df - 0.5) * h, (df + 0.5) * h);
                self.tail[d] = gauss::normal_sf((df - 0.5) * h / sigma);
            }
            let init = self.grid.init(k + 1);
            let (slo, shi) = (init[0], init[INIT_POINTS - 1]);
            let jlo = self.next_pts.iter().position(|&s| s >= slo)?;
            let jhi = self.next_pts.iter().rposition(|&s| s <= shi)?;
            if jlo > jhi {
                return None;
            }
            for j in jlo..=jhi {
                let mut e =
                    self.tail[j] * self.next_val[0] + self.tail[last - j] * self.next_val[last];
                for l in 1..last {
                    e += self.interior[l.abs_diff(j)] * self.next_val[l];
                }
                self.expect[j] = e;
            }
            let states: &[f64] = if k == 0 {
                std::slice::from_ref(&x0)
            } else {
                h = stage_points(&self.grid, k, &mut self.cur_pts);
                &self.cur_pts
            };
            for (i, &xi) in states.iter().enumerate() {
                let drift = plant.f0(xi);
                let (mut best_v, mut best_u) = (f64::INFINITY, f64::NAN);
                for j in jlo..=jhi {
                    let u = self.next_pts[j] - drift;
                    let v = cost.stage(xi, u) + self.expect[j];
                    if better(v, u, best_v, best_u) {
                        (best_v, best_u) = (v, u);
                    }
                }
                if !best_v.is_finite() {
                    return None;
                }
                if k == 0 {
                    return Some((best_u, best_v));
                }
                self.cur_val[i] = best_v;
            }
            std::mem::swap(&mut self.next_pts, &mut self.cur_pts);
            std::mem::swap(&mut self.next_val, &mut self.cur_val);
        }
        None
    }
}

/// Fills `out` with the 202 uniform stage-k points on `[min G_k^ext, max
/// G_k^ext]`; returns their spacing.
fn stage_points(grid: &AdaptiveGrid, k: usize, out: &mut [f64]) -> f64 {
    let ext = grid.ext(k);
    let (lo, hi) = (ext[0], ext[EXT_POINTS - 1]);
    let h = (hi - lo) / (POINTS - 1) as f64;
    for (i, p) in out.iter_mut().enumerate() {
        *p = lo + h * i as f64;
    }
    h
}

impl Controller for Dp202 {
    fn name(&self) -> &'static str {
        "dp202"
    }

    fn problem(&self) -> &Problem {
        self.init.problem()
    }

    fn decide(&mut self, x: f64) -> Decision {
        let problem = *self.init.problem();
        self.plan.copy_from_slice(self.init.solve(x));
        self.grid.build(&problem, x, &self.plan);
        match self.dynamic_programming(x) {
            Some((u, v)) => Decision { u, value: Some(v) },
            None => {
                self.fallbacks += 1;
                Decision {
                    u: self.plan[0],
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
        f.dp_to_init = self.fallbacks;
        f
    }
}
