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
//! erf-based closed form [`CubicSpline::gaussian_integral`] and with composite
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

use std::sync::Arc;
use std::time::Instant;

use super::cache::TableCache;
use super::{Controller, Decision, Fallbacks};
use crate::error::{Error, Result};
use crate::math::spline::CubicSpline;
use crate::problem::{Cost, Plant, Problem};

/// Grid points of the default table (before rounding to whole cells).
pub const DEFAULT_POINTS: usize = 3001;
/// The Gaussian window is cut at this many standard deviations.
pub const DEFAULT_TAIL_SDS: f64 = 9.0;
/// Local minima kept per grid state for the run-time search.
pub const HINTS: usize = 4;
/// Half-width, in pieces, of the run-time search window around a hint.
const WINDOW: usize = 2;

/// 8-point Gauss-Legendre on [-1, 1]: nodes (positive half) and weights.
const GL8_NODES: [f64; 4] = [
    0.183_434_642_495_649_8,
    0.525_532_409_916_329,
    0.796_666_477_413_626_7,
    0.960_289_856_497_536_3,
];
const GL8_WEIGHTS: [f64; 4] = [
    0.362_683_783_378_362,
    0.313_706_645_877_887_3,
    0.222_381_034_453_374_5,
    0.101_228_536_290_376_3,
];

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

/// The successor range `S` of the range rule (module docs): the smallest
/// interval containing `c +- m` and the drift range of `S +- tail_sds sigma`
/// (joined with the plant's initial states) widened by `m = 1 + 2 sigma`.
///
/// For a drift that grows more slowly than the identity far out (every
/// plant shipped) the iteration settles; it stops when a step moves neither
/// end by more than 1e-12 of the width. For one that does not (an unstable
/// linear part), no finite `S` contains every successor of every state in
/// it: the iteration stops once `S` is [`MAX_GROWTH`] times as wide as where
/// it started, and the minimisers that reach its border are counted
/// ([`OptTable::clamped`], reported).
pub fn successor_range(plant: &Plant, sigma: f64, c: f64, tail_sds: f64) -> (f64, f64) {
    let m = 1.0 + 2.0 * sigma;
    let reach = tail_sds * sigma;
    let sweep = plant.x0_grid();
    let xlo = sweep.iter().copied().fold(f64::INFINITY, f64::min);
    let xhi = sweep.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut s = (c - m, c + m);
    let start = (s.1 - s.0).max(xhi - xlo);
    for _ in 0..500 {
        let (glo, ghi) = ((s.0 - reach).min(xlo), (s.1 + reach).max(xhi));
        let (elo, ehi) = plant.f0_range(glo, ghi);
        let next = (s.0.min(elo - m), s.1.max(ehi + m));
        let width = next.1 - next.0;
        let settled =
            (next.0 - s.0).abs() <= 1e-12 * width && (next.1 - s.1).abs() <= 1e-12 * width;
        s = next;
        if settled || width > MAX_GROWTH * start {
            break;
        }
    }
    s
}

/// How much wider than its start the successor range may grow.
pub const MAX_GROWTH: f64 = 20.0;

/// A uniform grid `x_j = lo + j h`, `j = 0..n`, whose inner points
/// `x_D ..= x_{n-1-D}` (`D h >= tail_sds sigma`) form the successor range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateGrid {
    lo: f64,
    h: f64,
    n: usize,
    radius: usize,
}

impl StateGrid {
    /// The grid whose successor range starts at `s_lo` and covers `[s_lo, s_hi]`
    /// with spacing exactly `h` (the end is rounded up to a whole cell), with
    /// `D = ceil(tail_sds sigma / h)` cells on each side.
    pub fn with_spacing(s_lo: f64, s_hi: f64, h: f64, sigma: f64, tail_sds: f64) -> Result<Self> {
        if !(s_lo.is_finite() && s_hi.is_finite() && s_hi > s_lo) {
            return Err(Error::invalid(
                "opt grid",
                format!("range [{s_lo}, {s_hi}]"),
            ));
        }
        if !(h.is_finite() && h > 0.0 && sigma > 0.0 && tail_sds > 0.0) {
            return Err(Error::invalid(
                "opt grid",
                format!("spacing {h}, sigma {sigma}, tail {tail_sds}"),
            ));
        }
        let cells = ((s_hi - s_lo) / h - 1e-9).ceil().max(3.0);
        let radius = (tail_sds * sigma / h - 1e-9).ceil().max(1.0);
        let n = cells + 1.0 + 2.0 * radius;
        if n > 5e7 {
            return Err(Error::invalid("opt grid", format!("{n} points")));
        }
        let radius = radius as usize;
        Ok(StateGrid {
            lo: s_lo - radius as f64 * h,
            h,
            n: n as usize,
            radius,
        })
    }

    /// About `points` points over `[s_lo - tail_sds sigma, s_hi + tail_sds sigma]`.
    pub fn with_points(
        s_lo: f64,
        s_hi: f64,
        points: usize,
        sigma: f64,
        tail_sds: f64,
    ) -> Result<Self> {
        if points < 8 {
            return Err(Error::invalid("opt grid", format!("{points} points")));
        }
        let h = (s_hi - s_lo + 2.0 * tail_sds * sigma) / (points - 1) as f64;
        StateGrid::with_spacing(s_lo, s_hi, h, sigma, tail_sds)
    }

    /// Number of points `n`.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Always false (a grid has at least 8 points).
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Spacing `h`.
    pub fn spacing(&self) -> f64 {
        self.h
    }

    /// Point `j`.
    #[inline]
    pub fn x(&self, j: usize) -> f64 {
        self.lo + j as f64 * self.h
    }

    /// All points.
    pub fn points(&self) -> Vec<f64> {
        (0..self.n).map(|j| self.x(j)).collect()
    }

    /// `(x_0, x_{n-1})`.
    pub fn range(&self) -> (f64, f64) {
        (self.x(0), self.x(self.n - 1))
    }

    /// `D`: cells between the grid's ends and the successor range.
    pub fn tail_radius(&self) -> usize {
        self.radius
    }

    /// Indices `D ..= n-1-D` of the successor points.
    pub fn successor_indices(&self) -> std::ops::RangeInclusive<usize> {
        self.radius..=self.n - 1 - self.radius
    }

    /// The successor range `S = [x_D, x_{n-1-D}]`.
    pub fn successor_range(&self) -> (f64, f64) {
        (self.x(self.radius), self.x(self.n - 1 - self.radius))
    }
}

/// The exact Gaussian expectation of a spline on a [`StateGrid`] at its
/// successor points: the convolution kernel of the module docs.
#[derive(Clone, Debug)]
pub struct Expectation {
    /// `kernel[d + D] = [W_0(d), .., W_3(d)]`, `d = -D .. D-1`.
    kernel: Vec<[f64; 4]>,
    radius: usize,
    n: usize,
}

impl Expectation {
    /// The kernel for `grid` and noise level `sigma` (> 0).
    pub fn new(grid: &StateGrid, sigma: f64) -> Expectation {
        let (h, r) = (grid.h, grid.radius);
        let norm = 1.0 / (sigma * (2.0 * std::f64::consts::PI).sqrt());
        let inv2s2 = 0.5 / (sigma * sigma);
        let kernel = (0..2 * r)
            .map(|idx| {
                let d = idx as f64 - r as f64;
                let mut w = [0.0; 4];
                for (&z, &wt) in GL8_NODES.iter().zip(&GL8_WEIGHTS) {
                    for t in [0.5 * h * (1.0 - z), 0.5 * h * (1.0 + z)] {
                        let y = d * h + t;
                        let g = 0.5 * h * wt * norm * (-(y * y) * inv2s2).exp();
                        w[0] += g;
                        w[1] += g * t;
                        w[2] += g * t * t;
                        w[3] += g * t * t * t;
                    }
                }
                w
            })
            .collect();
        Expectation {
            kernel,
            radius: r,
            n: grid.n,
        }
    }

    /// `out[i - D] = E[spline(x_i + w)]` for the successor points `i = D ..= n-1-D`.
    /// `spline` must be fitted on the grid's `n` points (its pieces are the cells).
    ///
    /// # Panics
    /// If the spline does not have `n - 1` pieces or `out.len() != n - 2 D`.
    pub fn apply(&self, spline: &CubicSpline, out: &mut [f64]) {
        let coefs = spline.coefs();
        assert_eq!(coefs.len(), self.n - 1, "spline must live on the grid");
        assert_eq!(out.len(), self.n - 2 * self.radius, "output length");
        for (m, o) in out.iter_mut().enumerate() {
            // Successor point i = m + D; pieces i - D .. i + D - 1 = m .. m + 2D - 1.
            let pieces = &coefs[m..m + 2 * self.radius];
            let mut acc = 0.0;
            for (c, w) in pieces.iter().zip(&self.kernel) {
                acc += c[0] * w[0] + c[1] * w[1] + c[2] * w[2] + c[3] * w[3];
            }
            *o = acc;
        }
    }
}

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
    fn minimise_near(&self, e: f64, hints: &[f64]) -> (f64, f64) {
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
    hints: Vec<[f64; HINTS]>,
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
    let successor = SuccessorCost::new(cost.a, s_lo, grid.h, q)?;
    let (b_lo, b_hi) = successor.range();
    let mut values = Vec::with_capacity(grid.n);
    let mut argmin = Vec::with_capacity(grid.n);
    let mut hints = Vec::with_capacity(grid.n);
    let mut clamped = 0;
    for &x in &xs {
        let mut m = Minima::new();
        let (s, v) = successor.minimise_into(f0(x), &mut m);
        if !v.is_finite() {
            return Err(Error::Numerical(format!(
                "opt: non-finite stage value at x = {x} (range [{s_lo}, {s_hi}])"
            )));
        }
        if s == b_lo || s == b_hi {
            clamped += 1;
        }
        values.push(cost.terminal(x) + v);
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

/// The offline solution of one problem: `J_k` on the grid for every stage,
/// `Q_{k+1}` for every stage, and the stage-0 hints for run time.
#[derive(Clone, Debug)]
pub struct OptTable {
    problem: Problem,
    config: OptConfig,
    grid: StateGrid,
    expectation: Expectation,
    /// `successors[k]` = `Q_{k+1}`, k = 0..N-1.
    successors: Vec<SuccessorCost>,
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
        let (plant, sigma, cost) = (&problem.plant, problem.sigma, problem.cost);
        let (s_lo, s_hi) = successor_range(plant, sigma, cost.c, config.tail_sds);
        let base = StateGrid::with_points(s_lo, s_hi, config.points, sigma, config.tail_sds)?;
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
        values[horizon] = grid.points().iter().map(|&x| cost.terminal(x)).collect();
        let mut successors = Vec::with_capacity(horizon);
        let mut argmins = Vec::with_capacity(horizon);
        let mut clamped = vec![0; horizon];
        let mut hints = Vec::new();
        for k in (0..horizon).rev() {
            let stage = dp_stage(&grid, &expectation, &values[k + 1], |x| plant.f0(x), &cost)?;
            values[k] = stage.values;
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
        let (s, v) = self.successors[k].minimise(e);
        (s - e, self.problem.cost.terminal(x) + v)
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
        (s - e, self.problem.cost.terminal(x) + v, s)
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

/// Checks that `f0` is finite on every state of `opt`'s default grid (the
/// successor range and the noise tails around it, wider than where the
/// states of a run go): the tabulated DP needs `f0` there.
pub fn check_domain(problem: &Problem) -> Result<()> {
    let config = OptConfig::default();
    let plant = &problem.plant;
    let (s_lo, s_hi) = successor_range(plant, problem.sigma, problem.cost.c, config.tail_sds);
    let grid = StateGrid::with_points(s_lo, s_hi, config.points, problem.sigma, config.tail_sds)
        .map_err(|e| {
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

    fn decide(&mut self, x: f64) -> Decision {
        let (u, value, s) = self.table.decide_with_successor(x);
        let (lo, hi) = self.table.successors[0].range();
        if s == lo || s == hi {
            self.clamped_calls += 1;
        }
        Decision {
            u,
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
