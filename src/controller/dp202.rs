//! `dp202`: dynamic programming on an adaptive grid with many points
//! (Section 4.5.3, with the reading taken in docs/ALGORITHMS.md#dp202).
//!
//! Stage-k states: 202 points spaced uniformly on `[min G_k^ext, max G_k^ext]`
//! (at k = 0 only the measured state). Candidate successors of a state: the
//! stage-(k+1) points inside `[min G_{k+1}^init, max G_{k+1}^init]` (up to
//! 1e-9 of the spacing, so that bounds that are grid points in exact
//! arithmetic count as inside whichever way they round), each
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

use super::better;
use super::grid::{AdaptiveGrid, GridDp, EXT_POINTS, INIT_POINTS};
use crate::math::{gauss, linalg};
use crate::problem::Problem;

/// States per stage.
pub const POINTS: usize = 202;

/// The `dp202` controller and its workspace.
#[derive(Clone, Debug)]
pub struct Dp202 {
    work: Workspace,
}

/// The DP's working memory, allocated once per controller.
#[derive(Clone, Debug)]
struct Workspace {
    /// Stage-(k+1) points and `J_{k+1}` there; stage-k values being built.
    next_pts: Vec<f64>,
    cur_pts: Vec<f64>,
    next_val: Vec<f64>,
    cur_val: Vec<f64>,
    /// Cell mass by index offset (`kernel[POINTS - 1 + d]`), and the tail
    /// mass beyond a border cell by distance to it.
    kernel: Vec<f64>,
    tail: Vec<f64>,
    /// Candidate values of one state.
    vals: Vec<f64>,
    /// `E[J_{k+1}]` per candidate successor.
    expect: Vec<f64>,
}

impl Default for Dp202 {
    /// The workspace: fixed-size buffers (202 points), whatever the problem.
    fn default() -> Dp202 {
        Dp202 {
            work: Workspace {
                next_pts: vec![0.0; POINTS],
                cur_pts: vec![0.0; POINTS],
                next_val: vec![0.0; POINTS],
                cur_val: vec![0.0; POINTS],
                kernel: vec![0.0; 2 * POINTS - 1],
                tail: vec![0.0; POINTS],
                vals: vec![0.0; POINTS],
                expect: vec![0.0; POINTS],
            },
        }
    }
}

impl Workspace {
    /// The DP from the measured state `x0` on the adaptive grid: the control
    /// and its value; `None` on numerical failure.
    // One function: the stage loop swaps the stage buffers and keeps the
    // kernel, the successor window and the ties in step; split, they would
    // need the whole workspace passed around.
    fn dynamic_programming(
        &mut self,
        problem: &Problem,
        grid: &AdaptiveGrid,
        x0: f64,
    ) -> Option<(f64, f64)> {
        let (n, cost, plant, sigma) =
            (problem.horizon, problem.cost, &problem.plant, problem.sigma);
        let mut h = stage_points(grid, n, &mut self.next_pts);
        for (v, &x) in self.next_val.iter_mut().zip(&self.next_pts) {
            *v = cost.terminal(x);
        }
        let last = POINTS - 1;
        for k in (0..n).rev() {
            // Masses for the uniform stage-(k+1) grid of spacing h: kernel[last + d]
            // is the mass of the cell at index offset d, tail[d] the mass beyond
            // the border cell seen from distance d.
            gauss::uniform_cell_kernel(h / sigma, &mut self.kernel[last..], &mut self.tail);
            for d in 1..POINTS {
                self.kernel[last - d] = self.kernel[last + d];
            }
            let init = grid.init(k + 1);
            let (slo, shi) = (init[0], init[INIT_POINTS - 1]);
            // Inside up to rounding: at stage 1 the variance is exactly sigma^2 and the
            // G^init bounds fall exactly on points 67 and 134 in exact arithmetic.
            let eps = 1e-9 * h;
            let jlo = self.next_pts.iter().position(|&s| s >= slo - eps)?;
            let jhi = self.next_pts.iter().rposition(|&s| s <= shi + eps)?;
            if jlo > jhi {
                return None;
            }
            let interior = &self.next_val[1..last];
            for j in jlo..=jhi {
                // Cells 1..last-1 seen from j: offsets 1-j ..= last-1-j.
                let window = &self.kernel[last + 1 - j..2 * last - j];
                self.expect[j] = self.tail[j] * self.next_val[0]
                    + self.tail[last - j] * self.next_val[last]
                    + linalg::dot(window, interior);
            }
            let states: &[f64] = if k == 0 {
                std::slice::from_ref(&x0)
            } else {
                h = stage_points(grid, k, &mut self.cur_pts);
                &self.cur_pts
            };
            let succ = &self.next_pts[jlo..=jhi];
            let expect = &self.expect[jlo..=jhi];
            let vals = &mut self.vals[..succ.len()];
            for (i, &xi) in states.iter().enumerate() {
                let drift = plant.f0(xi);
                // Values first (a branch-free loop), then the minimum with its ties.
                for t in 0..vals.len() {
                    vals[t] = cost.stage(xi, succ[t] - drift) + expect[t];
                }
                let best_v = min_of(vals);
                if !best_v.is_finite() {
                    return None;
                }
                // The candidates attaining the minimum (one, unless there are
                // exact ties), found a chunk of 8 at a time.
                let mut best_u = f64::NAN;
                for (vc, sc) in vals.chunks(8).zip(succ.chunks(8)) {
                    if !vc.iter().fold(false, |hit, &v| hit | (v == best_v)) {
                        continue;
                    }
                    for (&v, &s) in vc.iter().zip(sc) {
                        if v == best_v {
                            let u = s - drift;
                            if better(v, u, best_v, best_u) || best_u.is_nan() {
                                best_u = u;
                            }
                        }
                    }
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

/// The smallest value (NaNs ignored; `inf` if none), with four independent
/// running minima so that the comparisons overlap: the minimum is the same
/// whatever the order.
fn min_of(vals: &[f64]) -> f64 {
    let mut m = [f64::INFINITY; 4];
    let chunks = vals.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for (mi, &v) in m.iter_mut().zip(c) {
            if v < *mi {
                *mi = v;
            }
        }
    }
    for &v in rest {
        if v < m[0] {
            m[0] = v;
        }
    }
    m.into_iter()
        .fold(f64::INFINITY, |a, b| if b < a { b } else { a })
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

impl GridDp for Dp202 {
    fn name(&self) -> &'static str {
        "dp202"
    }

    fn dynamic_programming(
        &mut self,
        problem: &Problem,
        grid: &AdaptiveGrid,
        x: f64,
    ) -> Option<(f64, f64)> {
        self.work.dynamic_programming(problem, grid, x)
    }
}
