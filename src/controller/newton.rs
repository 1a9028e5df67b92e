//! The one Newton solver of `init` (in several dimensions), `tree`, `saa`
//! and `moments`: a minimisation of a smooth surrogate objective over the
//! controls with exact first and second derivatives (docs/ALGORITHMS.md#todays-methods).
//!
//! Each iteration takes the gradient; converges when its largest absolute
//! entry is below [`TOL`] at a point where the Hessian is positive definite
//! (a strict local minimum; a stationary point with a non-positive pivot is
//! a saddle and counts as not converged); else computes the Newton direction
//! — shifted until the factorisation's pivots are positive, by a
//! Levenberg-Marquardt shift ([`levenberg`]) or a modified Cholesky
//! factorisation (`saa`) — falls back to the steepest descent scaled by the
//! control Hessian's diagonal where that is no descent, and takes an Armijo
//! step along it ([`LineSearch`]). The surrogate ([`Surrogate`]) owns the
//! arithmetic — its own states, sums and their order — and the solver only
//! the control flow, so each method's numbers are what they were when it
//! had its own copy of the loop.

use crate::problem::Bounds;

/// Stationarity tolerance: the largest absolute entry of the surrogate's gradient.
pub const TOL: f64 = 1e-8;
/// Newton iterations per call before the call falls back to init.
pub const MAX_NEWTON: usize = 60;
/// Step halvings of the Armijo line search per Newton iteration.
const MAX_BACKTRACK: usize = 40;
/// Armijo's sufficient-decrease constant.
const ARMIJO: f64 = 1e-4;
/// Levenberg shifts tried per Newton iteration.
pub const MAX_SHIFTS: usize = 40;

/// Work and outcome counters of a Newton-based controller, cumulative.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct NewtonStats {
    /// Calls of `decide`.
    pub calls: u64,
    /// Newton iterations over all calls.
    pub iterations: u64,
    /// Iterations whose step needed a Levenberg shift.
    pub shifted: u64,
    /// Calls that did not converge and applied init's control.
    pub fallbacks: u64,
    /// Of those, calls whose Newton stopped at a stationary point that is no
    /// strict local minimum (the Hessian there not positive definite: a
    /// saddle, or a maximum in some direction).
    pub saddles: u64,
    /// Calls whose chance constraints could not be met (the multiplier loop
    /// did not converge) and that were solved in the soft form instead.
    #[serde(skip_serializing_if = "is_zero")]
    pub infeasible: u64,
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

impl NewtonStats {
    /// The outcome of a call whose gradient is below [`TOL`] with objective
    /// `j`: converged at a strict local minimum, or (`minimum` false) a
    /// saddle, counted, and `None` like any other call that does not converge.
    fn stationary(&mut self, minimum: bool, j: f64) -> Option<f64> {
        if !minimum {
            self.saddles += 1;
        }
        minimum.then_some(j)
    }

    /// Adds another counter set to this one.
    pub fn add(&mut self, o: &NewtonStats) {
        self.calls += o.calls;
        self.iterations += o.iterations;
        self.shifted += o.shifted;
        self.fallbacks += o.fallbacks;
        self.saddles += o.saddles;
        self.infeasible += o.infeasible;
    }
}

/// A smooth objective over the controls, at a current point with a trial
/// point beside it, as [`minimise`] drives it.
pub trait Surrogate {
    /// The objective at the current point (the start), once per solve.
    fn start(&mut self) -> f64;
    /// The gradient at the current point, and what the direction needs
    /// there; returns its largest absolute entry (NaN propagates).
    fn gradient(&mut self) -> f64;
    /// Whether the unshifted Hessian at the current point is positive
    /// definite (after [`Surrogate::gradient`]).
    fn is_minimum(&mut self) -> bool;
    /// The Newton direction at the current point with the surrogate's own
    /// shift (`mu` carries a Levenberg shift from one iteration to the next);
    /// its directional derivative `g . d`, or `None` where no direction could
    /// be factored.
    fn direction(&mut self, mu: &mut f64, stats: &mut NewtonStats) -> Option<f64>;
    /// The steepest descent scaled by the control Hessian's diagonal, as the
    /// direction; its directional derivative.
    fn steepest(&mut self) -> f64;
    /// The objective at the trial point `current + t direction` (kept as the
    /// trial point).
    fn trial(&mut self, t: f64) -> f64;
    /// Makes the trial point the current one.
    fn accept(&mut self);
}

/// How a step length is chosen along the direction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LineSearch {
    /// Armijo backtracking by halving ([`backtrack`]).
    Halving,
    /// Armijo backtracking by safeguarded quadratic interpolation
    /// ([`backtrack_interpolating`]).
    Interpolating,
}

/// Newton's method on `s` from its current point, at most `max_iter`
/// iterations: the objective at a strict local minimum, or `None` (not
/// converged, a saddle, or a non-finite gradient), with the work in `stats`.
pub fn minimise(
    s: &mut impl Surrogate,
    stats: &mut NewtonStats,
    search: LineSearch,
    max_iter: usize,
) -> Option<f64> {
    minimise_to(s, stats, search, max_iter, TOL)
}

/// [`minimise`] to the stationarity tolerance `tol` instead of [`TOL`]
/// (init's continuation corrects its intermediate points more loosely).
pub fn minimise_to(
    s: &mut impl Surrogate,
    stats: &mut NewtonStats,
    search: LineSearch,
    max_iter: usize,
    tol: f64,
) -> Option<f64> {
    let mut j = s.start();
    let mut mu = 0.0;
    for _ in 0..=max_iter {
        let residual = s.gradient();
        if residual < tol {
            let minimum = s.is_minimum();
            return stats.stationary(minimum, j);
        }
        if !residual.is_finite() {
            return None;
        }
        stats.iterations += 1;
        let slope = match s.direction(&mut mu, stats) {
            Some(slope) if slope < 0.0 => slope,
            _ => s.steepest(),
        };
        j = match search {
            LineSearch::Halving => backtrack(j, slope, |t| s.trial(t)),
            LineSearch::Interpolating => backtrack_interpolating(j, slope, |t| s.trial(t)),
        }?;
        s.accept();
    }
    None
}

/// The Levenberg-Marquardt loop of one iteration: from a quarter of the last
/// shift `mu` (so that Newton's own step returns near a minimum), `factor(mu)`
/// until its pivots are positive, each failure raising the shift to what it
/// says would have lifted the failing pivot (at least four times the last);
/// whether a factorisation succeeded. A shifted iteration is counted.
pub fn levenberg(
    mu: &mut f64,
    stats: &mut NewtonStats,
    mut factor: impl FnMut(f64) -> Result<(), f64>,
) -> bool {
    *mu = relax_shift(*mu);
    let mut ok = false;
    for _ in 0..MAX_SHIFTS {
        match factor(*mu) {
            Ok(()) => {
                ok = true;
                break;
            }
            Err(needed) => *mu = next_shift(*mu, needed),
        }
    }
    if *mu > 0.0 {
        stats.shifted += 1;
    }
    ok
}

/// The box of a projected Newton iteration and its active set: which control
/// entries (m per node or stage) are held on their bound. Without a finite
/// bound every method is a no-op or the unconstrained formula, so the
/// iteration is the unconstrained one, number for number.
#[derive(Clone, Debug)]
pub struct ActiveSet {
    bounds: Option<Bounds>,
    held: Vec<bool>,
}

impl ActiveSet {
    /// The box `bounds` over `entries` control entries, none held.
    pub fn new(bounds: &Bounds, entries: usize) -> ActiveSet {
        ActiveSet {
            bounds: (!bounds.is_none()).then_some(*bounds),
            held: vec![false; entries],
        }
    }

    /// Whether the box has a finite side.
    #[inline]
    pub fn is_bounded(&self) -> bool {
        self.bounds.is_some()
    }

    /// Whether entry `k` is held (never without bounds).
    #[inline]
    pub fn is_held(&self, k: usize) -> bool {
        self.held[k]
    }

    /// The control entries.
    pub fn len(&self) -> usize {
        self.held.len()
    }

    /// Whether there are no control entries.
    pub fn is_empty(&self) -> bool {
        self.held.is_empty()
    }

    /// Projects `u` onto the box.
    #[inline]
    pub fn project(&self, u: &mut [f64]) {
        if let Some(b) = &self.bounds {
            b.clamp(u);
        }
    }

    /// The active set at `u` with gradient `g` — a control on its bound with
    /// the gradient pushing outward is held there — and the largest entry of
    /// the projected gradient (the free entries'); NaN propagates. Without
    /// bounds, `max_abs(g)`.
    pub fn residual(&mut self, u: &[f64], g: &[f64]) -> f64 {
        let Some(b) = &self.bounds else {
            return max_abs(g);
        };
        let (lo, hi, m) = (b.lo(), b.hi(), b.controls());
        let mut r = 0.0_f64;
        for k in 0..g.len() {
            let (v, gk, i) = (u[k], g[k], k % m);
            if gk.is_nan() {
                return f64::NAN;
            }
            self.held[k] = (v <= lo[i] && gk > 0.0) || (v >= hi[i] && gk < 0.0);
            if !self.held[k] {
                r = r.max(gk.abs());
            }
        }
        r
    }

    /// Whether entry `k` of a step `du` from `u` is held at zero: held by
    /// the active set, or on a bound with the step leaving the box.
    #[inline]
    pub fn blocks(&self, k: usize, u: f64, du: f64) -> bool {
        let Some(b) = &self.bounds else {
            return false;
        };
        let i = k % b.controls();
        self.held[k] || (u <= b.lo()[i] && du < 0.0) || (u >= b.hi()[i] && du > 0.0)
    }

    /// Holds every free control on a bound whose step `du` leaves the box;
    /// whether there was one (the step is then taken again without it).
    pub fn hold_leaving(&mut self, u: &[f64], du: &[f64]) -> bool {
        let mut any = false;
        for k in 0..du.len() {
            if !self.held[k] && self.blocks(k, u[k], du[k]) {
                self.held[k] = true;
                any = true;
            }
        }
        any
    }
}

/// `max_i |g_i|`; NaN propagates (a NaN gradient is never converged).
pub fn max_abs(g: &[f64]) -> f64 {
    let mut m = 0.0_f64;
    for &x in g {
        if x.is_nan() {
            return f64::NAN;
        }
        m = m.max(x.abs());
    }
    m
}

/// The next Levenberg shift (relative to the control Hessian's diagonal)
/// after `mu` failed, where a shift of `needed` would have lifted the failing
/// pivot to the control's own curvature: at least that, and four times `mu`.
fn next_shift(mu: f64, needed: f64) -> f64 {
    let needed = if needed.is_finite() {
        needed.max(0.0)
    } else {
        0.0
    };
    needed.max(4.0 * mu).max(1e-8)
}

/// The shift an iteration after a successful one starts from: a quarter of
/// the last (Levenberg-Marquardt), so that Newton's own step returns near a
/// minimum.
fn relax_shift(mu: f64) -> f64 {
    if mu < 1e-8 {
        0.0
    } else {
        0.25 * mu
    }
}

/// Armijo backtracking from objective `j0` with directional derivative
/// `slope`: `trial(t)` evaluates the objective at the step `t` (writing the
/// trial point where its caller keeps it) for `t = 1, 1/2, ...`, at most
/// [`MAX_BACKTRACK`] times; the first accepted objective, or `None`.
pub fn backtrack(j0: f64, slope: f64, trial: impl FnMut(f64) -> f64) -> Option<f64> {
    line_search(j0, slope, trial, |t, _| 0.5 * t)
}

/// [`backtrack`], but after a rejected step `t` with objective `j` the next
/// is the minimiser of the parabola through `j0`, `slope` and `j`, kept
/// within `[t/10, t/2]` (halving where `j` is not finite). `saa` uses it: its
/// modified-Cholesky steps are often far too long where a pivot was modified,
/// and on shifted-sine/3 this takes 86 objective evaluations over the 11 grid
/// points instead of 132, reaching the same minima; on tree's and moments'
/// Levenberg-shifted steps it saved nothing (tree on sine/0.2: 206 iterations
/// instead of 158).
pub fn backtrack_interpolating(j0: f64, slope: f64, trial: impl FnMut(f64) -> f64) -> Option<f64> {
    line_search(j0, slope, trial, |t, j| {
        let q = -slope * t * t / (2.0 * (j - j0 - slope * t));
        if q.is_finite() {
            q.clamp(0.1 * t, 0.5 * t)
        } else {
            0.5 * t
        }
    })
}

/// The loop of both line searches: `next(t, j)` is the step after `t` was
/// rejected with objective `j`.
fn line_search(
    j0: f64,
    slope: f64,
    mut trial: impl FnMut(f64) -> f64,
    next: impl Fn(f64, f64) -> f64,
) -> Option<f64> {
    let mut t = 1.0;
    for _ in 0..MAX_BACKTRACK {
        let j = trial(t);
        if armijo(j0, j, t, slope) {
            return Some(j);
        }
        t = next(t, j);
    }
    None
}

/// Whether an Armijo step from objective `j0` with directional derivative
/// `slope` (< 0) and step `t` to objective `j` is accepted. A decrease below
/// the objective's rounding level counts as accepted for the full step, so that
/// the last, tiny Newton steps are not refused by rounding noise.
fn armijo(j0: f64, j: f64, t: f64, slope: f64) -> bool {
    if !j.is_finite() {
        return false;
    }
    if j <= j0 + ARMIJO * t * slope {
        return true;
    }
    t == 1.0
        && -slope <= 64.0 * f64::EPSILON * j0.abs().max(1.0)
        && j <= j0 + 64.0 * f64::EPSILON * j0.abs().max(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `f(u) = sum (u_i - i)^2 (u_i + 1)^2 / 4 + u_0 u_1`: a smooth quartic with
    /// minima and saddles, its Newton direction by a dense solve shifted as
    /// Levenberg-Marquardt does.
    struct Quartic {
        u: [f64; 2],
        trial: [f64; 2],
        d: [f64; 2],
        g: [f64; 2],
        h: [f64; 4],
    }

    impl Quartic {
        fn f(u: &[f64; 2]) -> f64 {
            let t = |x: f64, i: f64| (x - i) * (x - i) * (x + 1.0) * (x + 1.0) / 4.0;
            t(u[0], 0.0) + t(u[1], 1.0) + 0.1 * u[0] * u[1]
        }
    }

    impl Surrogate for Quartic {
        fn start(&mut self) -> f64 {
            Quartic::f(&self.u)
        }
        fn gradient(&mut self) -> f64 {
            let dt = |x: f64, i: f64| 0.5 * (x - i) * (x + 1.0) * ((x + 1.0) + (x - i));
            let ddt = |x: f64, i: f64| {
                0.5 * ((x + 1.0) * (x + 1.0) + 4.0 * (x - i) * (x + 1.0) + (x - i) * (x - i))
            };
            self.g = [
                dt(self.u[0], 0.0) + 0.1 * self.u[1],
                dt(self.u[1], 1.0) + 0.1 * self.u[0],
            ];
            self.h = [ddt(self.u[0], 0.0), 0.1, 0.1, ddt(self.u[1], 1.0)];
            max_abs(&self.g)
        }
        fn is_minimum(&mut self) -> bool {
            self.h[0] > 0.0 && self.h[0] * self.h[3] - self.h[1] * self.h[2] > 0.0
        }
        fn direction(&mut self, mu: &mut f64, stats: &mut NewtonStats) -> Option<f64> {
            let (h, g) = (self.h, self.g);
            let mut d = [0.0; 2];
            let ok = levenberg(mu, stats, |mu| {
                let (a, b, c) = (h[0] + mu, h[1], h[3] + mu);
                if !(a > 0.0 && a * c - b * b > 0.0) {
                    return Err(-h[0].min(h[3]) + 1e-3);
                }
                let det = a * c - b * b;
                d = [-(c * g[0] - b * g[1]) / det, -(a * g[1] - b * g[0]) / det];
                Ok(())
            });
            self.d = d;
            ok.then(|| g[0] * d[0] + g[1] * d[1])
        }
        fn steepest(&mut self) -> f64 {
            self.d = [-self.g[0], -self.g[1]];
            -(self.g[0] * self.g[0] + self.g[1] * self.g[1])
        }
        fn trial(&mut self, t: f64) -> f64 {
            self.trial = [self.u[0] + t * self.d[0], self.u[1] + t * self.d[1]];
            Quartic::f(&self.trial)
        }
        fn accept(&mut self) {
            self.u = self.trial;
        }
    }

    #[test]
    fn newton_reaches_a_strict_minimum_from_anywhere_it_converges() {
        let mut reached = 0;
        for i in 0..25 {
            let u = [-2.0 + (i % 5) as f64, -2.0 + (i / 5) as f64];
            let mut q = Quartic {
                u,
                trial: u,
                d: [0.0; 2],
                g: [0.0; 2],
                h: [0.0; 4],
            };
            let mut stats = NewtonStats::default();
            for search in [LineSearch::Halving, LineSearch::Interpolating] {
                q.u = u;
                if let Some(j) = minimise(&mut q, &mut stats, search, MAX_NEWTON) {
                    q.gradient();
                    assert!(max_abs(&q.g) < TOL && q.is_minimum(), "{u:?}: {:?}", q.u);
                    assert!((j - Quartic::f(&q.u)).abs() < 1e-15);
                    reached += 1;
                }
            }
        }
        assert!(reached >= 40, "{reached} of 50 starts converged");
    }
}
