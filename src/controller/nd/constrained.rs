//! State constraints in the Newton surrogates of init, tree, saa and moments
//! (docs/ALGORITHMS.md#state-constraints-in-the-controllers).
//!
//! Each constraint `h(x) <= 0` is imposed at a set of *slots*: the states a
//! surrogate predicts (tree: every node after the root, every scenario of the
//! robust horizon; saa: every sample at every stage after the first; moments
//! and init: every stage of the chain after the first). A chance constraint
//! without a penalty weight is hard at every slot (the scenario form of
//! `P[h <= 0] >= 1 - epsilon`); `moments` tightens it by the propagated
//! spread, `h(mu) + kappa sqrt(grad h' Sigma grad h) <= 0`. A constraint with
//! a penalty weight `w` is soft: `w max(0, h)` joins the cost at every slot
//! (in `moments`, `w max(0, h(mu) + kappa sqrt(var h))`: the soft form of its
//! own tightened constraint).
//!
//! Both are solved by one augmented-Lagrangian loop around the projected
//! Newton iteration (the box by projection, the constraints by multipliers).
//! With a multiplier `lambda >= 0` per slot and constraint and a parameter
//! `mu > 0`, each slot adds, with `s = h + b + mu lambda` (`b` the back-off),
//! the Moreau envelope of `w max(0, .)` at `s` less `mu lambda^2 / 2`:
//! `0` for `s <= 0`, `s^2 / (2 mu)` up to `s = mu w`, `w s - mu w^2 / 2`
//! beyond (`w` infinite for a hard constraint: the classical augmented
//! Lagrangian `max(0, s)^2 / (2 mu)`). The term is once continuously
//! differentiable, with slope `clip(s / mu, 0, w)` in `h`. After each inner
//! solve the multiplier becomes that slope (the method of multipliers,
//! which for the capped envelope converges to the exact L1 penalty's
//! minimum, not a smoothed one); `mu` shrinks tenfold whenever the residual
//! `mu |lambda_new - lambda|` (the violation, or the complementarity gap)
//! did not fall to a quarter. The loop ends when the residual is below
//! [`TOL_H`] in `h`'s own units. Where [`MAX_OUTER`] rounds do not get there
//! the hard form counts as infeasible: the call is solved again with every
//! hard constraint soft at [`FALLBACK_PENALTY`] (or its own weight), and
//! where that fails too, init's plan is applied (counted as before).

// Index loops over slots, constraints and states read like the formulas;
// negated comparisons are deliberate: a NaN must fail them.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use crate::controller::newton::{minimise, LineSearch, NewtonStats, Surrogate};
use crate::math::gauss::normal_quantile;
use crate::problem::{Constraints, Problem};
use crate::vector::MAX_STATES;

/// Rounds of the multiplier update per solve.
pub const MAX_OUTER: usize = 12;
/// The inner Newton iterations a round of the loop may take, as a multiple
/// of the unconstrained solve's limit (a plant with thousands of slots
/// crosses their kinks one by one: do-mpc's CSTR in its semantics takes 97).
pub const INNER_FACTOR: usize = 4;
/// The largest violation (or complementarity gap) a solve may leave, in `h`.
pub const TOL_H: f64 = 1e-7;
/// The weight of the soft form a hard constraint falls back to where it has
/// no penalty weight of its own.
pub const FALLBACK_PENALTY: f64 = 1e4;

/// How `moments` tightens a chance constraint by the spread of `h`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Tightening {
    /// `kappa = Phi^-1(1 - epsilon)`, exact for a Gaussian `h` (GRAMPC-S).
    #[default]
    Gaussian,
    /// `kappa = sqrt((1 - epsilon) / epsilon)`, Cantelli's bound: valid for
    /// any distribution with that mean and variance.
    Chebyshev,
}

impl Tightening {
    /// `kappa` at risk `epsilon`.
    pub fn kappa(self, epsilon: f64) -> f64 {
        match self {
            Tightening::Gaussian => normal_quantile(1.0 - epsilon),
            Tightening::Chebyshev => ((1.0 - epsilon) / epsilon).sqrt(),
        }
    }

    pub fn is_default(&self) -> bool {
        *self == Tightening::Gaussian
    }
}

impl std::str::FromStr for Tightening {
    type Err = crate::error::Error;
    fn from_str(s: &str) -> crate::error::Result<Self> {
        match s {
            "gaussian" => Ok(Tightening::Gaussian),
            "chebyshev" => Ok(Tightening::Chebyshev),
            _ => Err(crate::error::Error::invalid(
                "moments-tightening",
                format!("'{s}' (expected gaussian or chebyshev)"),
            )),
        }
    }
}

/// What a controller does with the problem's constraints.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Use {
    /// Only the soft ones (those with a penalty weight): init.
    Soft,
    /// Chance constraints hard at every slot, soft ones soft: tree, saa.
    Chance,
    /// As `Chance`, each hard one tightened by the spread: moments.
    Tightened(Tightening),
}

/// The constraints' terms at every slot of one surrogate, with their
/// multipliers.
#[derive(Clone, Debug)]
pub struct StateTerms {
    cons: Constraints,
    /// States `h` reads: the first `n` entries of a slot's stage state.
    n: usize,
    /// Per constraint: the multiplier cap in the hard form (its weight, or
    /// infinite), the soft form's, and the back-off factor (0: none).
    hard_cap: Vec<f64>,
    soft_cap: Vec<f64>,
    kappa: Vec<f64>,
    /// The caps in use.
    cap: Vec<f64>,
    /// Per slot and constraint.
    lam: Vec<f64>,
    backoff: Vec<f64>,
    mu: f64,
    mu0: f64,
}

impl StateTerms {
    /// The terms of `problem`'s constraints as `usage` takes them at `slots`
    /// slots; `None` where none applies (no constraint, or only hard ones
    /// for a controller that takes soft ones only).
    pub fn new(problem: &Problem, usage: Use, slots: usize) -> Option<StateTerms> {
        let cons = problem.constraints.clone();
        let mut hard_cap = Vec::new();
        let mut soft_cap = Vec::new();
        let mut kappa = Vec::new();
        for c in cons.iter() {
            let (hard, soft, k) = match (c.penalty, usage) {
                (Some(w), Use::Tightened(t)) => (w, w, t.kappa(c.epsilon)),
                (Some(w), _) => (w, w, 0.0),
                (None, Use::Soft) => (0.0, 0.0, 0.0),
                (None, Use::Chance) => (f64::INFINITY, FALLBACK_PENALTY, 0.0),
                (None, Use::Tightened(t)) => (f64::INFINITY, FALLBACK_PENALTY, t.kappa(c.epsilon)),
            };
            hard_cap.push(hard);
            soft_cap.push(soft);
            kappa.push(k);
        }
        if hard_cap.iter().all(|&w| w == 0.0) {
            return None;
        }
        // The envelope's curvature 1/mu starts at the cost's largest
        // state weight times a hundred: stiff enough to matter, soft enough
        // for the first Newton solve.
        let cost = &problem.cost;
        let n = problem.states();
        let scale = (0..n)
            .map(|i| cost.q()[i * n + i].max(cost.p()[i * n + i]))
            .fold(0.0_f64, f64::max)
            .max(1e-12);
        let mu0 = 0.01 / scale;
        let nc = cons.len();
        Some(StateTerms {
            cons,
            n,
            cap: hard_cap.clone(),
            hard_cap,
            soft_cap,
            kappa,
            lam: vec![0.0; slots * nc],
            backoff: vec![0.0; slots * nc],
            mu: mu0,
            mu0,
        })
    }

    /// Whether some constraint is hard in the form in use.
    pub fn has_hard(&self) -> bool {
        self.cap.iter().any(|w| w.is_infinite())
    }

    /// The hard form (`false`) or the soft one every hard constraint falls
    /// back to (`true`).
    pub fn set_soft(&mut self, soft: bool) {
        let from = if soft { &self.soft_cap } else { &self.hard_cap };
        self.cap.copy_from_slice(from);
    }

    /// Multipliers zero, `mu` its start: the start of a solve.
    fn reset(&mut self) {
        self.lam.iter_mut().for_each(|v| *v = 0.0);
        self.mu = self.mu0;
    }

    /// Whether constraint `c` takes part in the form in use.
    pub fn is_used(&self, c: usize) -> bool {
        self.cap[c] != 0.0
    }

    /// The multiplier update of constraint `c` at `slot` from its value `g`
    /// (a constraint the surrogate evaluates itself, such as saa's CVaR);
    /// `mu |change|`.
    pub fn update_with(&mut self, slot: usize, c: usize, g: f64) -> f64 {
        let (_, slope, _) = self.envelope(slot, c, g);
        let k = slot * self.cons.len() + c;
        let r = self.mu * (slope - self.lam[k]).abs();
        self.lam[k] = slope;
        if r.is_nan() {
            f64::INFINITY
        } else {
            r
        }
    }

    /// The envelope at `h`: value, slope and curvature in `h`.
    #[inline]
    pub fn envelope(&self, slot: usize, c: usize, h: f64) -> (f64, f64, f64) {
        let k = slot * self.cons.len() + c;
        let (mu, lam, cap) = (self.mu, self.lam[k], self.cap[c]);
        let s = h + self.backoff[k] + mu * lam;
        let shift = 0.5 * mu * lam * lam;
        let t = s / mu;
        if !(t > 0.0) {
            (-shift, 0.0, 0.0)
        } else if t < cap {
            (0.5 * s * t - shift, t, 1.0 / mu)
        } else {
            (cap * s - 0.5 * mu * cap * cap - shift, cap, 0.0)
        }
    }

    /// The terms at `slot` for the stage state `z` (`h` reads `z[..n]`).
    pub fn value(&self, slot: usize, z: &[f64]) -> f64 {
        let mut v = 0.0;
        for (c, con) in self.cons.iter().enumerate() {
            if self.cap[c] == 0.0 {
                continue;
            }
            v += self.envelope(slot, c, con.h(&z[..self.n])).0;
        }
        v
    }

    /// Adds the terms' gradient at `slot` to `grad[..n]` and their Hessian
    /// to the leading `n x n` block of `hess` (row stride `stride`).
    pub fn add_derivs(
        &self,
        slot: usize,
        z: &[f64],
        grad: &mut [f64],
        hess: &mut [f64],
        stride: usize,
    ) {
        let n = self.n;
        let (mut g, mut hh) = ([0.0; MAX_STATES], [0.0; MAX_STATES * MAX_STATES]);
        for (c, con) in self.cons.iter().enumerate() {
            if self.cap[c] == 0.0 {
                continue;
            }
            let h = con.derivs(&z[..n], &mut g[..n], &mut hh[..n * n]);
            let (_, d1, d2) = self.envelope(slot, c, h);
            if d1 == 0.0 && d2 == 0.0 {
                continue;
            }
            for i in 0..n {
                grad[i] += d1 * g[i];
                for j in 0..n {
                    hess[i * stride + j] += d1 * hh[i * n + j] + d2 * g[i] * g[j];
                }
            }
        }
    }

    /// `moments`' back-offs at `slot` from the stage state `z = (mu, Sigma's
    /// lower triangle)`: `kappa sqrt(grad h(mu)' Sigma grad h(mu))`; the
    /// largest change.
    pub fn set_backoff(&mut self, slot: usize, z: &[f64]) -> f64 {
        let n = self.n;
        let nc = self.cons.len();
        let (mut g, mut hh) = ([0.0; MAX_STATES], [0.0; MAX_STATES * MAX_STATES]);
        let mut change = 0.0_f64;
        for (c, con) in self.cons.iter().enumerate() {
            if self.kappa[c] == 0.0 || self.cap[c] == 0.0 {
                continue;
            }
            con.derivs(&z[..n], &mut g[..n], &mut hh[..n * n]);
            let tri = &z[n..];
            let mut var = 0.0;
            for i in 0..n {
                for j in 0..n {
                    let (a, b) = if j <= i { (i, j) } else { (j, i) };
                    var += g[i] * tri[a * (a + 1) / 2 + b] * g[j];
                }
            }
            let b = self.kappa[c] * var.max(0.0).sqrt();
            let k = slot * nc + c;
            change = change.max((b - self.backoff[k]).abs());
            self.backoff[k] = b;
        }
        change
    }

    /// The multiplier update at `slot` for the state `z`: each multiplier
    /// becomes its term's slope; the largest `mu |change|`.
    pub fn update(&mut self, slot: usize, z: &[f64]) -> f64 {
        let nc = self.cons.len();
        let mut r = 0.0_f64;
        for (c, con) in self.cons.iter().enumerate() {
            if self.cap[c] == 0.0 {
                continue;
            }
            let (_, slope, _) = self.envelope(slot, c, con.h(&z[..self.n]));
            let k = slot * nc + c;
            r = r.max(self.mu * (slope - self.lam[k]).abs());
            self.lam[k] = slope;
        }
        if r.is_nan() {
            f64::INFINITY
        } else {
            r
        }
    }

    /// The soft constraints' exact penalty `w max(0, h + b)` at `slot` (hard
    /// ones add nothing): the objective's constraint part at a point the
    /// multiplier loop did not reach, such as a fallback plan.
    pub fn exact_value(&self, slot: usize, z: &[f64]) -> f64 {
        let nc = self.cons.len();
        let mut v = 0.0;
        for (c, con) in self.cons.iter().enumerate() {
            let w = self.cap[c];
            if w != 0.0 && w.is_finite() {
                v += w * (con.h(&z[..self.n]) + self.backoff[slot * nc + c]).max(0.0);
            }
        }
        v
    }

    /// Whether a constraint in use is violated at `slot` (`h(z[..n]) > 0`
    /// with its back-off).
    pub fn violated(&self, slot: usize, z: &[f64]) -> bool {
        let nc = self.cons.len();
        self.cons.iter().enumerate().any(|(c, con)| {
            self.cap[c] != 0.0 && !(con.h(&z[..self.n]) + self.backoff[slot * nc + c] <= 0.0)
        })
    }
}

/// How `saa` takes a chance constraint.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SaaChance {
    /// On every sample (the scenario approach).
    #[default]
    Scenario,
    /// `CVaR_epsilon(h) <= 0` over the samples, smoothed: per stage
    /// `t + mean_s softplus_beta(h_s - t) / epsilon <= 0`.
    Cvar,
}

impl SaaChance {
    pub fn is_default(&self) -> bool {
        *self == SaaChance::Scenario
    }
}

impl std::str::FromStr for SaaChance {
    type Err = crate::error::Error;
    fn from_str(s: &str) -> crate::error::Result<Self> {
        match s {
            "scenario" => Ok(SaaChance::Scenario),
            "cvar" => Ok(SaaChance::Cvar),
            _ => Err(crate::error::Error::invalid(
                "saa-chance",
                format!("'{s}' (expected scenario or cvar)"),
            )),
        }
    }
}

/// A controller whose call may meet its chance constraints or not.
pub trait SoftFallback {
    /// Its surrogate's constraint terms.
    fn state_terms(&mut self) -> Option<&mut StateTerms>;
    /// Newton (in the multiplier loop) from every start at the measured
    /// state `x`; the lowest objective at a strict minimum.
    fn solve_starts(&mut self, x: &[f64]) -> Option<f64>;
    /// Counts a call whose chance constraints could not be met.
    fn count_infeasible(&mut self);

    /// The call's solve; where it finds nothing while a constraint is hard,
    /// the call counted as infeasible and solved again in the soft form.
    fn solve_or_soften(&mut self, x: &[f64]) -> Option<f64> {
        let best = self.solve_starts(x);
        if best.is_some() || !self.state_terms().is_some_and(|t| t.has_hard()) {
            return best;
        }
        self.count_infeasible();
        self.state_terms().expect("terms").set_soft(true);
        let best = self.solve_starts(x);
        self.state_terms().expect("terms").set_soft(false);
        best
    }
}

/// A surrogate with state-constraint terms.
pub trait Constrained: Surrogate {
    /// At the start of a solve (before the first [`Constrained::update_terms`]).
    fn begin(&mut self) {}
    /// Its terms, where it has any.
    fn terms(&mut self) -> Option<&mut StateTerms>;
    /// After a solve: the back-offs (where the terms have any) and the
    /// multipliers updated from the current states; the largest residual.
    fn update_terms(&mut self) -> f64;
}

/// Newton's method ([`minimise`]) inside the multiplier loop: the objective
/// at a point where the constraints hold to [`TOL_H`] (or, soft, at the exact
/// penalty's stationary point), or `None`. Without terms, [`minimise`] itself.
pub fn minimise_constrained<S: Constrained>(
    s: &mut S,
    stats: &mut NewtonStats,
    search: LineSearch,
    max_iter: usize,
) -> Option<f64> {
    match s.terms() {
        None => return minimise(s, stats, search, max_iter),
        Some(t) => t.reset(),
    }
    s.begin();
    // The back-offs at the start (the states of its controls).
    s.start();
    s.update_terms();
    if let Some(t) = s.terms() {
        t.lam.iter_mut().for_each(|v| *v = 0.0);
    }
    let mut previous = f64::INFINITY;
    for _ in 0..MAX_OUTER {
        // The first round starts from a plan that ignores the constraints
        // and crosses many slots' kinks on its way: more iterations.
        let j = minimise(s, stats, search, INNER_FACTOR * max_iter)?;
        let r = s.update_terms();
        if r <= TOL_H {
            return Some(j);
        }
        if !r.is_finite() {
            return None;
        }
        let t = s.terms().expect("terms");
        if r > 0.25 * previous {
            t.mu *= 0.1;
        }
        previous = r;
    }
    None
}
