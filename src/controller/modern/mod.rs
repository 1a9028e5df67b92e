//! The stochastic MPC methods in use today, beside the thesis' controllers
//! (docs/ALGORITHMS.md#todays-methods): multi-stage MPC on a scenario tree
//! ([`Tree`], as in do-mpc), sample-average MPC ([`Saa`]) and open-loop
//! moment propagation by the unscented transform ([`Moments`], as in
//! GRAMPC-S).
//!
//! Each solves its own deterministic surrogate of the stochastic N-step
//! problem by Newton's method with exact first and second derivatives, started
//! from `init`'s noise-free solution, with a Levenberg-Marquardt shift when
//! the Hessian is not positive definite (a non-positive pivot raises the shift
//! on the control Hessian's diagonal; it is relaxed after each iteration, so
//! near a minimum the step is Newton's) and an Armijo backtracking line search
//! on the surrogate's objective. A call converges when the largest absolute entry of
//! the objective's gradient is below [`TOL`] at a point where the Hessian is
//! positive definite (a strict local minimum; a stationary point with a
//! non-positive pivot is a saddle and counts as not converged); a call that
//! does not converge applies `init`'s first control instead and is counted
//! (`dp_to_init` in [`Fallbacks`](super::Fallbacks), the counter of every
//! fallback to init).

mod moments;
mod saa;
mod tree;

use serde::Serialize;

use super::{Continuation, Fallbacks, Init};
use crate::error::{Error, Result};

pub use moments::Moments;
pub use saa::Saa;
pub use tree::Tree;

/// Stationarity tolerance: the largest absolute entry of the surrogate's gradient.
pub const TOL: f64 = 1e-8;
/// Newton iterations per call before the call falls back to init.
pub const MAX_NEWTON: usize = 60;
/// Step halvings of the Armijo line search per Newton iteration.
const MAX_BACKTRACK: usize = 40;
/// Armijo's sufficient-decrease constant.
const ARMIJO: f64 = 1e-4;
/// The largest robust horizon of `tree` (3^R scenarios per stage).
pub const MAX_ROBUST_HORIZON: usize = 3;
/// The largest sample count of `saa`.
pub const MAX_SAMPLES: usize = 4096;

/// How `tree` weighs its scenarios.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TreeWeights {
    /// The three-point rule's probabilities 1/6, 2/3, 1/6 per branching.
    Probability,
    /// do-mpc's: every scenario 1/n (1/3 per branching).
    Equal,
}

/// What the noise is on a `tree` branch from the robust horizon on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TreeBeyond {
    /// w = 0 (the noise's mean).
    Zero,
    /// do-mpc's: the branch keeps the noise value of its last branching.
    Hold,
}

impl TreeWeights {
    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            TreeWeights::Probability => "probability",
            TreeWeights::Equal => "equal",
        }
    }
}

impl TreeBeyond {
    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            TreeBeyond::Zero => "zero",
            TreeBeyond::Hold => "hold",
        }
    }
}

impl std::str::FromStr for TreeWeights {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "probability" => Ok(TreeWeights::Probability),
            "equal" => Ok(TreeWeights::Equal),
            _ => Err(Error::invalid(
                "tree-weights",
                format!("'{s}' (expected probability or equal)"),
            )),
        }
    }
}

impl std::str::FromStr for TreeBeyond {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "zero" => Ok(TreeBeyond::Zero),
            "hold" => Ok(TreeBeyond::Hold),
            _ => Err(Error::invalid(
                "tree-beyond",
                format!("'{s}' (expected zero or hold)"),
            )),
        }
    }
}

/// The settings of today's methods; the thesis' controllers have none.
/// `Default` is the documented default of every option.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
pub struct ControllerOptions {
    /// `tree`: stages that branch (0..=[`MAX_ROBUST_HORIZON`]).
    pub tree_robust_horizon: usize,
    pub tree_weights: TreeWeights,
    pub tree_beyond: TreeBeyond,
    /// `saa`: noise sequences (1..=[`MAX_SAMPLES`]).
    pub saa_samples: usize,
    /// How `init` follows its homotopy path, for init and every controller
    /// started from its solution.
    pub init_continuation: Continuation,
}

impl Default for ControllerOptions {
    fn default() -> Self {
        ControllerOptions {
            tree_robust_horizon: 1,
            tree_weights: TreeWeights::Probability,
            tree_beyond: TreeBeyond::Zero,
            saa_samples: 32,
            init_continuation: Continuation::Adaptive,
        }
    }
}

impl ControllerOptions {
    /// Checks the ranges; errors name the flag.
    pub fn validate(&self) -> Result<()> {
        if self.tree_robust_horizon > MAX_ROBUST_HORIZON {
            return Err(Error::invalid(
                "tree-robust-horizon",
                format!(
                    "{} (must be between 0 and {MAX_ROBUST_HORIZON})",
                    self.tree_robust_horizon
                ),
            ));
        }
        if self.saa_samples == 0 || self.saa_samples > MAX_SAMPLES {
            return Err(Error::invalid(
                "saa-samples",
                format!("{} (must be between 1 and {MAX_SAMPLES})", self.saa_samples),
            ));
        }
        Ok(())
    }

    /// The options that differ from the defaults, as `(flag, value)` pairs
    /// (what a report records so that it says what was run).
    pub fn non_default(&self) -> Vec<(&'static str, String)> {
        let d = ControllerOptions::default();
        let mut out = Vec::new();
        if self.tree_robust_horizon != d.tree_robust_horizon {
            out.push(("tree-robust-horizon", self.tree_robust_horizon.to_string()));
        }
        if self.tree_weights != d.tree_weights {
            out.push(("tree-weights", self.tree_weights.name().to_string()));
        }
        if self.tree_beyond != d.tree_beyond {
            out.push(("tree-beyond", self.tree_beyond.name().to_string()));
        }
        if self.saa_samples != d.saa_samples {
            out.push(("saa-samples", self.saa_samples.to_string()));
        }
        if self.init_continuation != d.init_continuation {
            out.push((
                "init-continuation",
                self.init_continuation.name().to_string(),
            ));
        }
        out
    }
}

/// Work and outcome counters of a Newton-based controller, cumulative.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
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
}

/// The counters of a controller that starts from `init`: init's own, and its
/// Newton's fallbacks to init's control.
fn init_fallbacks(init: &Init, newton_fallbacks: u64) -> Fallbacks {
    let s = init.stats();
    Fallbacks {
        halved_steps: s.halved_steps,
        global: s.global_fallbacks,
        dp_to_init: newton_fallbacks,
        out_of_range: 0,
    }
}

/// `max_i |g_i|`; NaN propagates (a NaN gradient is never converged).
fn max_abs(g: &[f64]) -> f64 {
    let mut m = 0.0_f64;
    for &x in g {
        if x.is_nan() {
            return f64::NAN;
        }
        m = m.max(x.abs());
    }
    m
}

/// Levenberg shifts tried per Newton iteration.
const MAX_SHIFTS: usize = 40;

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
fn backtrack(j0: f64, slope: f64, trial: impl FnMut(f64) -> f64) -> Option<f64> {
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
fn backtrack_interpolating(j0: f64, slope: f64, trial: impl FnMut(f64) -> f64) -> Option<f64> {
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

/// Modified Cholesky factorisation of the symmetric `n x n` matrix `h`
/// (row-major, lower triangle read) into `l`: a pivot that is not positive
/// (relative to the diagonal's scale) is replaced by `max(-pivot, floor)`, so
/// the factors are those of a positive definite matrix near `h` (and `h`'s
/// own when it is positive definite). Returns the number of modified pivots;
/// `None` if anything is not finite.
fn cholesky(h: &[f64], floor: f64, n: usize, l: &mut [f64]) -> Option<usize> {
    let mut modified = 0;
    for i in 0..n {
        for j in 0..=i {
            let mut s = h[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if !s.is_finite() {
                return None;
            }
            if i == j {
                if s <= 1e-10 * h[i * n + i].abs().max(floor) {
                    s = (-s).max(floor);
                    modified += 1;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    Some(modified)
}

/// Solves `L L^T x = b` in place with the factor of [`cholesky`].
fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_and_refuses_indefinite() {
        let h = [4.0, 1.0, 1.0, 3.0];
        let mut l = [0.0; 4];
        assert_eq!(cholesky(&h, 1.0, 2, &mut l), Some(0));
        let mut b = [1.0, 2.0];
        cholesky_solve(&l, 2, &mut b);
        assert!((4.0 * b[0] + b[1] - 1.0).abs() < 1e-14);
        assert!((b[0] + 3.0 * b[1] - 2.0).abs() < 1e-14);
        let bad = [1.0, 2.0, 2.0, 1.0];
        // Pivots 1 and 1 - 4 = -3: the second becomes 3, a descent metric.
        assert_eq!(cholesky(&bad, 1.0, 2, &mut l), Some(1));
        assert!((l[3] - 3f64.sqrt()).abs() < 1e-14);
    }

    #[test]
    fn options_validate_and_name_the_flag() {
        assert!(ControllerOptions::default().validate().is_ok());
        let o = ControllerOptions {
            tree_robust_horizon: 4,
            ..Default::default()
        };
        assert!(o
            .validate()
            .unwrap_err()
            .to_string()
            .contains("tree-robust-horizon"));
        let o = ControllerOptions {
            saa_samples: 0,
            ..Default::default()
        };
        assert!(o
            .validate()
            .unwrap_err()
            .to_string()
            .contains("saa-samples"));
        assert!("sometimes".parse::<TreeWeights>().is_err());
        assert_eq!("hold".parse::<TreeBeyond>().unwrap(), TreeBeyond::Hold);
        assert!(ControllerOptions::default().non_default().is_empty());
    }
}
