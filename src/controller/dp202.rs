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
use super::grid::{soft_state_cost, within_bounds, AdaptiveGrid, GridDp, EXT_POINTS, INIT_POINTS};
use crate::math::gauss;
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
    /// The lower envelope of the candidates, for the states of stages k >= 1.
    hull: Envelope,
    /// Scan every candidate at every state instead (the tests compare).
    exhaustive: bool,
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
                hull: Envelope::with_capacity(POINTS),
                exhaustive: false,
            },
        }
    }
}

/// The minimum over the candidate successors `s_t` of a state with drift
/// `d`: `min_t 1/2 ((x - c)^2 + a (s_t - d)^2) + E_t`. Up to terms that do
/// not depend on t this is `min_t B_t - a s_t d` with `B_t = a s_t^2 / 2 +
/// E_t`: the lower envelope of straight lines in d, built once per stage in
/// O(candidates) (the slopes are sorted), then searched per state in
/// O(log candidates) instead of scanning all candidates. Rounding can make a
/// line next to the envelope's the computed minimum, so the envelope's line,
/// its neighbours on the envelope and its neighbours by index are evaluated
/// exactly as the scan would and the scan's rule picks among them.
#[derive(Clone, Debug)]
struct Envelope {
    /// Candidate indices on the envelope, left to right.
    lines: Vec<usize>,
    /// `breaks[i]`: the d where `lines[i + 1]` takes over from `lines[i]`.
    breaks: Vec<f64>,
    /// Number of candidates.
    len: usize,
}

impl Envelope {
    fn with_capacity(n: usize) -> Envelope {
        Envelope {
            lines: Vec::with_capacity(n),
            breaks: Vec::with_capacity(n),
            len: 0,
        }
    }

    /// The envelope of `B_t - a s_t d` for ascending `s`.
    fn build(&mut self, s: &[f64], e: &[f64], a: f64) {
        let b = |t: usize| 0.5 * a * s[t] * s[t] + e[t];
        // Where the lines of t1 < t2 cross.
        let cross = |t1: usize, t2: usize| (b(t2) - b(t1)) / (a * (s[t2] - s[t1]));
        self.lines.clear();
        self.breaks.clear();
        self.len = s.len();
        for t in 0..s.len() {
            while let Some(&last) = self.lines.last() {
                let Some(&before) = self.breaks.last() else {
                    break;
                };
                // `last` is useful only if t takes over after `last` took over.
                if cross(last, t) <= before {
                    self.lines.pop();
                    self.breaks.pop();
                } else {
                    break;
                }
            }
            if let Some(&last) = self.lines.last() {
                self.breaks.push(cross(last, t));
            }
            self.lines.push(t);
        }
    }

    /// `(value, u)` of the best candidate for drift `d`, by `eval(t) = (v, u)`
    /// and the scan's rule ([`better`]). `hint` is the envelope position of
    /// the previous search, updated: the states of a stage come in ascending
    /// order and a smooth drift moves little between neighbours, so walking
    /// from there is cheaper than bisecting (the breaks increase strictly,
    /// so both find the same position).
    fn minimum(&self, d: f64, hint: &mut usize, eval: impl Fn(usize) -> (f64, f64)) -> (f64, f64) {
        // The first break at or above d.
        let mut i = (*hint).min(self.breaks.len());
        while i > 0 && self.breaks[i - 1] >= d {
            i -= 1;
        }
        while i < self.breaks.len() && self.breaks[i] < d {
            i += 1;
        }
        *hint = i;
        let mut best = (f64::INFINITY, f64::NAN);
        let mut consider = |t: usize| {
            let (v, u) = eval(t);
            if better(v, u, best.0, best.1) || (v == best.0 && best.1.is_nan()) {
                best = (v, u);
            }
        };
        let lo = i.saturating_sub(1);
        let hi = (i + 1).min(self.lines.len() - 1);
        for &t in &self.lines[lo..=hi] {
            consider(t);
        }
        let t = self.lines[i];
        if t > 0 {
            consider(t - 1);
        }
        if t + 1 < self.len {
            consider(t + 1);
        }
        best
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
        let (n, cost, plant, sigma) = (
            problem.horizon,
            &problem.cost,
            &problem.plant,
            problem.sigma(),
        );
        let bounded = problem.is_bounded();
        let mut h = stage_points(grid, n, &mut self.next_pts);
        for (v, &x) in self.next_val.iter_mut().zip(&self.next_pts) {
            *v = soft_state_cost(problem, cost.terminal1(x), x);
        }
        let last = POINTS - 1;
        for k in (0..n).rev() {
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
            // Masses for the uniform stage-(k+1) grid of spacing h: kernel[last + d]
            // is the mass of the cell at index offset d, tail[d] the mass beyond
            // the border cell seen from distance d. No candidate is farther than
            // `dmax` from a cell, so the kernel beyond is never needed: it is
            // set to 0, as the convolution's blocks require of cells out of reach
            // (the offsets up to dmax are the same numbers as for the whole grid).
            let dmax = jhi.max(last - jlo);
            gauss::uniform_cell_kernel(
                h / sigma,
                &mut self.kernel[last..=last + dmax],
                &mut self.tail[..=dmax],
            );
            self.kernel[last + dmax + 1..].fill(0.0);
            for d in 1..POINTS {
                self.kernel[last - d] = self.kernel[last + d];
            }
            // Cells farther than `reach` carry no mass (gauss::NEGLIGIBLE_TAIL,
            // and the kernel is 0 beyond dmax).
            let reach = (0..=dmax)
                .rev()
                .find(|&d| self.kernel[last + d] != 0.0)
                .unwrap_or(0);
            convolve(
                &self.kernel,
                &self.next_val,
                reach,
                jlo..=jhi,
                &mut self.expect,
            );
            for j in jlo..=jhi {
                self.expect[j] +=
                    self.tail[j] * self.next_val[0] + self.tail[last - j] * self.next_val[last];
            }
            let states: &[f64] = if k == 0 {
                std::slice::from_ref(&x0)
            } else {
                h = stage_points(grid, k, &mut self.cur_pts);
                &self.cur_pts
            };
            let succ = &self.next_pts[jlo..=jhi];
            let expect = &self.expect[jlo..=jhi];
            if expect.iter().any(|e| !e.is_finite()) {
                return None;
            }
            if k > 0 && !self.exhaustive {
                self.hull.build(succ, expect, cost.a());
            }
            let hull = &self.hull;
            let vals = &mut self.vals[..succ.len()];
            let mut hint = 0;
            let (next_pts, next_val) = (&self.next_pts, &self.next_val);
            let in_bounds =
                |xi, drift| within_bounds(problem, xi, drift, succ, expect, next_pts, next_val);
            for (i, &xi) in states.iter().enumerate() {
                let drift = plant.f0(xi);
                if k > 0 && !self.exhaustive {
                    let (mut best_v, u) = hull.minimum(drift, &mut hint, |t| {
                        let u = succ[t] - drift;
                        (cost.stage1(xi, u) + expect[t], u)
                    });
                    if bounded && !problem.bounds.contains(&[u]) {
                        best_v = in_bounds(xi, drift).0;
                    }
                    if !best_v.is_finite() {
                        return None;
                    }
                    self.cur_val[i] = soft_state_cost(problem, best_v, xi);
                    continue;
                }
                // Values first (a branch-free loop), then the minimum with its ties.
                for t in 0..vals.len() {
                    vals[t] = cost.stage1(xi, succ[t] - drift) + expect[t];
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
                let (best_v, best_u) = if bounded && !problem.bounds.contains(&[best_u]) {
                    in_bounds(xi, drift)
                } else {
                    (best_v, best_u)
                };
                if !best_v.is_finite() {
                    return None;
                }
                let best_v = soft_state_cost(problem, best_v, xi);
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

/// Outputs per block of [`convolve`]: eight accumulator registers of two
/// lanes, enough independent sums to keep the multipliers and adders busy.
const BLOCK: usize = 16;

/// `out[j] = sum_l kernel[last + j - l] vals[l]` over the interior cells
/// `l = 1..=last-1`, for the candidates `j` in `js`: the expected value of
/// the interior cells seen from successor j (the kernel is symmetric, so the
/// offset's sign does not matter). Computed for `BLOCK` successors at once,
/// each summing its terms in ascending l: cells beyond `reach` of a
/// successor have kernel 0 exactly and add +-0, so every output is the same
/// whichever block computes it. Where the CPU has AVX the same loop runs on
/// four lanes instead of two: separate multiplies and adds in the same
/// order (no fused multiply-add), so the bits are those of the SSE2 loop.
fn convolve(
    kernel: &[f64],
    vals: &[f64],
    reach: usize,
    js: std::ops::RangeInclusive<usize>,
    out: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: the CPU supports AVX, checked just above.
        unsafe { convolve_avx(kernel, vals, reach, js, out) };
        return;
    }
    convolve_blocks(kernel, vals, reach, js, out);
}

/// [`convolve`] compiled for AVX.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn convolve_avx(
    kernel: &[f64],
    vals: &[f64],
    reach: usize,
    js: std::ops::RangeInclusive<usize>,
    out: &mut [f64],
) {
    convolve_blocks(kernel, vals, reach, js, out);
}

/// The body of [`convolve`], inlined into each instruction-set variant.
#[inline(always)]
fn convolve_blocks(
    kernel: &[f64],
    vals: &[f64],
    reach: usize,
    js: std::ops::RangeInclusive<usize>,
    out: &mut [f64],
) {
    let last = POINTS - 1;
    let (jlo, jhi) = (*js.start(), *js.end());
    // The kernel index last + j - l stays within 0..=2 last for j <= last + 1.
    let top = last + 2 - BLOCK;
    let mut start = jlo;
    while start <= jhi {
        let j0 = start.min(top);
        let l0 = j0.saturating_sub(reach).max(1);
        let l1 = (j0 + BLOCK - 1 + reach).min(last - 1);
        let mut acc = [0.0; BLOCK];
        for (l, &v) in vals.iter().enumerate().take(l1 + 1).skip(l0) {
            let base = last + j0 - l;
            let k: &[f64; BLOCK] = kernel[base..base + BLOCK].try_into().expect("block");
            for q in 0..BLOCK {
                acc[q] += k[q] * v;
            }
        }
        for (q, &a) in acc.iter().enumerate() {
            let j = j0 + q;
            if j >= start && j <= jhi {
                out[j] = a;
            }
        }
        start = j0 + BLOCK;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::Init;
    use crate::problem::Plant;

    #[test]
    fn the_blocked_convolution_is_the_plain_sum_bit_for_bit() {
        // Against each successor's own sum in ascending cell order, over its
        // own window only: the blocks (and their zero terms) and the AVX
        // variant must not change a bit.
        let mut seed = 0x9e37_79b9_7f4a_7c15_u64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let last = POINTS - 1;
        for reach in [0, 3, 40, 150, last] {
            let mut kernel = vec![0.0; 2 * POINTS - 1];
            for d in 0..=reach {
                let m = next() * (-(d as f64) / 30.0).exp();
                kernel[last + d] = m;
                kernel[last - d] = m;
            }
            let vals: Vec<f64> = (0..POINTS).map(|_| 100.0 * next() - 20.0).collect();
            for (jlo, jhi) in [(0, last), (67, 134), (5, 9), (190, last), (last, last)] {
                let mut out = vec![f64::NAN; POINTS];
                convolve(&kernel, &vals, reach, jlo..=jhi, &mut out);
                let mut portable = vec![f64::NAN; POINTS];
                convolve_blocks(&kernel, &vals, reach, jlo..=jhi, &mut portable);
                for j in 0..POINTS {
                    if j < jlo || j > jhi {
                        assert!(out[j].is_nan(), "wrote outside the range at {j}");
                        continue;
                    }
                    let l0 = j.saturating_sub(reach).max(1);
                    let l1 = (j + reach).min(last - 1);
                    let plain = (l0..=l1).fold(0.0, |acc, l| acc + kernel[last + l - j] * vals[l]);
                    assert_eq!(out[j].to_bits(), plain.to_bits(), "reach {reach}, j {j}");
                    assert_eq!(portable[j].to_bits(), plain.to_bits());
                }
            }
        }
    }

    #[test]
    fn the_envelope_finds_the_scans_minimum() {
        // Over wide state ranges of both thesis plants and every noise level:
        // the same value to rounding, and the same control except at a tie
        // of values to rounding.
        let mut states = 0;
        let mut ties = 0;
        for plant in Plant::thesis() {
            let edge = plant
                .x0_grid()
                .iter()
                .fold(0.0_f64, |m, x| m.max(x.first().abs()));
            for sigma in plant.sigma_sweep() {
                let problem = Problem::thesis(plant.clone(), sigma).unwrap();
                let mut init = Init::new(&problem);
                let mut grid = AdaptiveGrid::new(problem.horizon);
                let mut fast = Dp202::default();
                let mut scan = Dp202::default();
                scan.work.exhaustive = true;
                for i in 0..=200 {
                    let x = edge * (-1.5 + 3.0 * i as f64 / 200.0);
                    let u = init.solve(x).to_vec();
                    grid.build(&problem, x, &u);
                    let a = fast.work.dynamic_programming(&problem, &grid, x);
                    let b = scan.work.dynamic_programming(&problem, &grid, x);
                    let ((ua, va), (ub, vb)) = (a.unwrap(), b.unwrap());
                    assert!(
                        (va - vb).abs() <= 1e-12 * vb.abs(),
                        "{plant}/{sigma} x = {x}: {va} vs {vb}"
                    );
                    if ua != ub {
                        ties += 1;
                    }
                    states += 1;
                }
            }
        }
        assert!(
            ties * 100 <= states,
            "{ties} different controls in {states} states"
        );
    }
}
