//! One backward DP stage of `opt`: `Q_{k+1}` as a spline on the successor
//! range, and the exact minimisation of `V(s) = a/2 (s - e)^2 + Q(s)` over it
//! (module docs of [`super`], "Minimisation").

use super::{Expectation, StateGrid, HINTS};
use crate::error::{Error, Result};
use crate::math::spline::CubicSpline;
use crate::problem::{Bounds, Cost};

/// Half-width, in pieces, of the run-time search window around a hint.
const WINDOW: usize = 2;

/// The best local minima of `V` found for one state, best first (`s`, `V`).
#[derive(Clone, Copy, Debug)]
struct Minima {
    s: [f64; HINTS],
    v: [f64; HINTS],
    len: usize,
}

impl Minima {
    fn new() -> Self {
        Minima {
            s: [f64::NAN; HINTS],
            v: [f64::INFINITY; HINTS],
            len: 0,
        }
    }

    /// Inserts a local minimum; one within `tol` of a kept one replaces it if better.
    fn insert(&mut self, s: f64, v: f64, tol: f64) {
        if let Some(k) = (0..self.len).find(|&k| (self.s[k] - s).abs() <= tol) {
            if v < self.v[k] || (v == self.v[k] && s < self.s[k]) {
                self.remove(k);
            } else {
                return;
            }
        }
        let pos = (0..self.len)
            .find(|&k| v < self.v[k] || (v == self.v[k] && s < self.s[k]))
            .unwrap_or(self.len);
        if pos >= HINTS {
            return;
        }
        let end = self.len.min(HINTS - 1);
        for k in (pos..end).rev() {
            self.s[k + 1] = self.s[k];
            self.v[k + 1] = self.v[k];
        }
        self.s[pos] = s;
        self.v[pos] = v;
        self.len = (self.len + 1).min(HINTS);
    }

    fn remove(&mut self, k: usize) {
        for j in k..self.len - 1 {
            self.s[j] = self.s[j + 1];
            self.v[j] = self.v[j + 1];
        }
        self.len -= 1;
        self.s[self.len] = f64::NAN;
        self.v[self.len] = f64::INFINITY;
    }
}

/// `Q_{k+1}` on the successor range, and the minimisation of
/// `V(s) = a/2 (s - e)^2 + Q(s)` over it.
#[derive(Clone, Debug)]
pub struct SuccessorCost {
    a: f64,
    s0: f64,
    h: f64,
    values: Vec<f64>,
    spline: CubicSpline,
}

impl SuccessorCost {
    /// From `Q` at the successor points `s0 + j h` (at least 4 of them).
    pub fn new(a: f64, s0: f64, h: f64, values: Vec<f64>) -> Result<SuccessorCost> {
        let xs: Vec<f64> = (0..values.len()).map(|j| s0 + j as f64 * h).collect();
        let mut spline = CubicSpline::with_capacity(xs.len());
        if values.len() < 4 {
            return Err(Error::Spline("need at least 4 successor points"));
        }
        spline.fit(&xs, &values)?;
        Ok(SuccessorCost {
            a,
            s0,
            h,
            values,
            spline,
        })
    }

    /// `Q` at the successor points.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// The spline of `Q`.
    pub fn spline(&self) -> &CubicSpline {
        &self.spline
    }

    /// `Q(s)` (spline; inside the successor range).
    pub fn q(&self, s: f64) -> f64 {
        self.spline.eval(s)
    }

    /// The successor range.
    pub fn range(&self) -> (f64, f64) {
        self.spline.domain()
    }

    /// Exact minimum of `V` on piece `p`: `(s, V(s))`; the left end wins ties.
    #[inline]
    fn piece_min(&self, p: usize, e: f64) -> (f64, f64) {
        let breaks = self.spline.breaks();
        let c = &self.spline.coefs()[p];
        let (b, b1) = (breaks[p], breaks[p + 1]);
        let w = b1 - b;
        let d = b - e;
        let ha = 0.5 * self.a;
        let v = [c[0] + ha * d * d, c[1] + self.a * d, c[2] + ha, c[3]];
        let poly = |t: f64| ((v[3] * t + v[2]) * t + v[1]) * t + v[0];
        let mut best = (b, v[0]);
        let end = poly(w);
        if end < best.1 {
            best = (b1, end);
        }
        // Roots of 3 v3 t^2 + 2 v2 t + v1, cancellation-free.
        let (qa, qb, qc) = (3.0 * v[3], 2.0 * v[2], v[1]);
        let disc = qb * qb - 4.0 * qa * qc;
        if disc >= 0.0 {
            let q = -0.5 * (qb + disc.sqrt().copysign(qb));
            for t in [q / qa, qc / q] {
                if t > 0.0 && t < w {
                    let val = poly(t);
                    if val < best.1 {
                        best = (b + t, val);
                    }
                }
            }
        }
        best
    }

    /// Exact minimum of `V` over the successors `[s_a, s_b]` (the successors
    /// a control within its bounds reaches) inside the successor range:
    /// `(s, V(s))`, the left end winning ties. Where the interval misses the
    /// range, its end nearest to it, with Q's end piece extended.
    pub fn minimise_between(&self, e: f64, s_a: f64, s_b: f64) -> (f64, f64) {
        let ha = 0.5 * self.a;
        let at = |s: f64| {
            let d = s - e;
            ha * d * d + self.spline.eval(s)
        };
        let (r_lo, r_hi) = self.range();
        let (a, b) = (s_a.max(r_lo), s_b.min(r_hi));
        if a > b || a.is_nan() || b.is_nan() {
            let s = if s_b < r_lo { s_b } else { s_a };
            return (s, at(s));
        }
        let breaks = self.spline.breaks();
        let pieces = self.values.len() - 1;
        let piece = |s: f64| (((s - self.s0) / self.h).floor().max(0.0) as usize).min(pieces - 1);
        let mut best = (a, at(a));
        let end = at(b);
        if end < best.1 {
            best = (b, end);
        }
        for p in piece(a)..=piece(b) {
            let c = &self.spline.coefs()[p];
            let base = breaks[p];
            let d = base - e;
            let v = [c[0] + ha * d * d, c[1] + self.a * d, c[2] + ha, c[3]];
            let poly = |t: f64| ((v[3] * t + v[2]) * t + v[1]) * t + v[0];
            let (t_lo, t_hi) = (a.max(base) - base, b.min(breaks[p + 1]) - base);
            for t in [t_lo, t_hi] {
                let val = poly(t);
                if val < best.1 {
                    best = (base + t, val);
                }
            }
            let (qa, qb, qc) = (3.0 * v[3], 2.0 * v[2], v[1]);
            let disc = qb * qb - 4.0 * qa * qc;
            if disc >= 0.0 {
                let q = -0.5 * (qb + disc.sqrt().copysign(qb));
                for t in [q / qa, qc / q] {
                    if t > t_lo && t < t_hi {
                        let val = poly(t);
                        if val < best.1 {
                            best = (base + t, val);
                        }
                    }
                }
            }
        }
        best
    }

    /// Exact minimum of `V` over pieces `lo ..= hi`.
    #[inline]
    fn window_min(&self, lo: usize, hi: usize, e: f64) -> (f64, f64) {
        let mut best = (f64::NAN, f64::INFINITY);
        for p in lo..=hi {
            let (s, v) = self.piece_min(p, e);
            if v < best.1 {
                best = (s, v);
            }
        }
        best
    }

    /// Global minimum of `V` over the successor range (scan plus exact
    /// refinement around every discrete local minimum), recording the best
    /// local minima in `minima`.
    fn minimise_into(&self, e: f64, minima: &mut Minima) -> (f64, f64) {
        let q = &self.values;
        let n = q.len();
        let ha = 0.5 * self.a;
        let vat = |j: usize| {
            let d = self.s0 + j as f64 * self.h - e;
            ha * d * d + q[j]
        };
        let pieces = n - 1;
        let (mut prev, mut cur) = (f64::INFINITY, vat(0));
        for j in 0..n {
            let next = if j + 1 < n { vat(j + 1) } else { f64::INFINITY };
            if cur <= prev && cur <= next {
                let lo = j.saturating_sub(1);
                let hi = j.min(pieces - 1);
                let (s, v) = self.window_min(lo, hi, e);
                minima.insert(s, v, 1.5 * self.h);
            }
            prev = cur;
            cur = next;
        }
        (minima.s[0], minima.v[0])
    }

    /// Global minimum `(s*, V(s*))` of `V` over the successor range for the
    /// drift `e = f0(x)`, by a full scan (no allocation).
    pub fn minimise(&self, e: f64) -> (f64, f64) {
        let mut m = Minima::new();
        self.minimise_into(e, &mut m)
    }

    /// Minimum of `V` near the given successor means (NaN entries are skipped):
    /// each window is widened while its minimum sits on its edge.
    pub(super) fn minimise_near(&self, e: f64, hints: &[f64]) -> (f64, f64) {
        let pieces = self.values.len() - 1;
        let breaks = self.spline.breaks();
        let mut best = (f64::NAN, f64::INFINITY);
        let mut done = [(usize::MAX, 0usize); 2 * HINTS];
        let mut ndone = 0;
        for &sh in hints {
            if sh.is_nan() {
                continue;
            }
            let p = ((sh - self.s0) / self.h)
                .floor()
                .clamp(0.0, (pieces - 1) as f64) as usize;
            if done[..ndone].iter().any(|&(l, h)| l <= p && p <= h) {
                continue;
            }
            let (mut lo, mut hi) = (p.saturating_sub(WINDOW), (p + WINDOW).min(pieces - 1));
            let found = loop {
                let (s, v) = self.window_min(lo, hi, e);
                if s == breaks[lo] && lo > 0 {
                    lo = lo.saturating_sub(2 * WINDOW);
                } else if s == breaks[hi + 1] && hi < pieces - 1 {
                    hi = (hi + 2 * WINDOW).min(pieces - 1);
                } else {
                    break (s, v);
                }
            };
            if ndone < done.len() {
                done[ndone] = (lo, hi);
                ndone += 1;
            }
            if found.1 < best.1 {
                best = found;
            }
        }
        best
    }
}

/// The result of one backward DP stage ([`dp_stage`]).
#[derive(Clone, Debug)]
pub struct Stage {
    /// `Q_{k+1}` on the successor range.
    pub successor: SuccessorCost,
    /// `J_k` at the grid states.
    pub values: Vec<f64>,
    /// The optimal successor mean `s*` at each grid state (control `s* - f0(x)`).
    pub argmin: Vec<f64>,
    /// States whose minimiser lies on a border of the successor range.
    pub clamped: usize,
    pub(super) hints: Vec<[f64; HINTS]>,
}

/// One backward stage on `grid` for the plant drift `f0` (any function, so
/// that the linear-quadratic case can be checked): fits the spline of
/// `J_{k+1}` (`j_next`, at the grid points), takes its exact expectation at
/// the successor points, and minimises `1/2 (x - c)^2 + a/2 (s - f0(x))^2 + Q(s)`
/// over `s` in the successor range at every grid state.
///
/// # Errors
/// If `j_next` has the wrong length or a spline fit fails (non-finite values).
pub fn dp_stage(
    grid: &StateGrid,
    expectation: &Expectation,
    j_next: &[f64],
    f0: impl Fn(f64) -> f64,
    cost: &Cost,
    bounds: &Bounds,
) -> Result<Stage> {
    if j_next.len() != grid.n || expectation.n != grid.n || expectation.radius != grid.radius {
        return Err(Error::invalid(
            "opt stage",
            "grid, kernel and values disagree",
        ));
    }
    let xs = grid.points();
    let mut spline = CubicSpline::with_capacity(grid.n);
    spline.fit(&xs, j_next)?;
    let mut q = vec![0.0; grid.n - 2 * grid.radius];
    expectation.apply(&spline, &mut q);
    let (s_lo, s_hi) = grid.successor_range();
    let successor = SuccessorCost::new(cost.a(), s_lo, grid.h, q)?;
    let (b_lo, b_hi) = successor.range();
    let mut values = Vec::with_capacity(grid.n);
    let mut argmin = Vec::with_capacity(grid.n);
    let mut hints = Vec::with_capacity(grid.n);
    let mut clamped = 0;
    for &x in &xs {
        let mut m = Minima::new();
        let e = f0(x);
        let (mut s, mut v) = successor.minimise_into(e, &mut m);
        if !bounds.contains(&[s - e]) {
            // The minimum within the bounds: over the successors they reach.
            (s, v) = successor.minimise_between(e, e + bounds.lo()[0], e + bounds.hi()[0]);
        }
        if !v.is_finite() {
            return Err(Error::Numerical(format!(
                "opt: non-finite stage value at x = {x} (range [{s_lo}, {s_hi}])"
            )));
        }
        if s == b_lo || s == b_hi {
            clamped += 1;
        }
        values.push(cost.terminal1(x) + v);
        argmin.push(s);
        hints.push(m.s);
    }
    Ok(Stage {
        successor,
        values,
        argmin,
        clamped,
        hints,
    })
}
