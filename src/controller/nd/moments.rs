//! `moments` in n dimensions: open-loop stochastic MPC by moment propagation
//! with the unscented transform of Appendix D, as in GRAMPC-S
//! (docs/ALGORITHMS.md#moments).
//!
//! The mean `mu_k` and covariance `Sigma_k` of `x_k` under an open-loop
//! control sequence: `mu_0 = x` (measured), `Sigma_0 = 0`; each step takes the
//! 2n+1 sigma points `mu`, `mu +- sqrt(n + kappa) L e_i` (`L L' = Sigma`,
//! weights `kappa / (n + kappa)` and `1 / (2(n + kappa))`, `kappa = 3 - n` so
//! that one state gives the scalar `moments`' three points; for n >= 3, where
//! that would make the centre's weight negative, `kappa = 0`) through f, and
//! `mu_{k+1}` their weighted mean, `Sigma_{k+1}` their weighted covariance
//! plus the noise's. The first step has no spread: `mu_1 = f(x, u_0)`,
//! `Sigma_1 = Sigma_w`. The cost is the expected quadratic cost of a state
//! with these moments, `g(mu, u) + 1/2 tr(Q Sigma)` and `gN(mu) + 1/2 tr(P
//! Sigma)`.
//!
//! With `--moments-rule product` the points are instead the 3^n of the
//! three-point rule per axis, which, unlike the 2n+1 points, keep the
//! covariance of independent axes zero: for `f` acting on each axis alone the
//! 2n+1 points give the cross-covariance `-a b` (a, b each axis' deviation of
//! its centre point's image from its mean), so the axes of `sine-pair` do not
//! stay independent under them.
//!
//! The moment map is a stage model ([`super::stages::Stages`]) on the state
//! `z = (mu, Sigma's lower triangle)`, so Newton's method runs on the chain
//! of [`super::tree`] with its block Riccati recursion. Its exact first and
//! second derivatives come from running the map (the Cholesky factorisation,
//! the sigma points, the plant, the covariance) on [`Jet`]s in the `nz + m`
//! variables, which bounds the plants it takes: up to [`MAX_STATES`] states
//! (`nz + m <= 18`).

// Index loops over states and sigma points read like the transform.
#![allow(clippy::needless_range_loop)]

use super::constrained::{minimise_constrained, SoftFallback, StateTerms, Use};
use super::init::InitNd;
use super::stages::{cost_derivs, terminal_cost_derivs, Stages};
use super::tree::{Shape, TreeNewton};
use crate::controller::modern::{ControllerOptions, PointRule};
use crate::controller::newton::{LineSearch, NewtonStats, MAX_NEWTON};
use crate::controller::starts::Start;
use crate::controller::{Controller, Decision, Fallbacks};
use crate::math::ad::{Jet, Num};
use crate::problem::Problem;

/// The most states `moments` takes in n dimensions (its moment map's Hessian
/// is computed in `n + n(n+1)/2 + m` variables).
pub const MAX_STATES: usize = 4;

/// Entries of a covariance's lower triangle.
pub fn tri(n: usize) -> usize {
    n * (n + 1) / 2
}

/// The index of `(i, j)`, `j <= i`, in a lower triangle stored row by row.
fn at(i: usize, j: usize) -> usize {
    i * (i + 1) / 2 + j
}

/// The most sigma points: the product rule's 3^3 (it takes up to 3 states;
/// the points' jets live on the stack).
pub const MAX_POINTS: usize = 27;
/// The most states of the product rule.
pub const MAX_PRODUCT_STATES: usize = 3;

/// The moment map of the unscented transform and the cost of the moments.
#[derive(Clone, Debug)]
pub struct MomentStages {
    problem: Problem,
    /// The sigma points as offsets `xi` in the columns of L (n per point)
    /// and their weights.
    offsets: Vec<f64>,
    weights: Vec<f64>,
}

impl MomentStages {
    /// The moment map with `rule`'s points: the 2n+1 of the unscented
    /// transform (`mu`, `mu +- sqrt(n + kappa) L e_i`, the module docs'
    /// kappa), or the 3^n of the three-point rule per axis (`mu + L xi`,
    /// `xi_i in {-sqrt(3), 0, sqrt(3)}`, weights the products of 1/6, 2/3,
    /// 1/6), which keeps independent axes independent.
    pub fn new(problem: &Problem, rule: PointRule) -> MomentStages {
        let n = problem.states();
        let (mut offsets, mut weights) = (Vec::new(), Vec::new());
        match rule {
            PointRule::Sigma => {
                let nf = n as f64;
                let kappa = (3.0 - nf).max(0.0);
                let spread = (nf + kappa).sqrt();
                offsets.extend(std::iter::repeat_n(0.0, n));
                weights.push(kappa / (nf + kappa));
                for i in 0..n {
                    for sign in [1.0, -1.0] {
                        let mut xi = vec![0.0; n];
                        xi[i] = sign * spread;
                        offsets.extend(xi);
                        weights.push(0.5 / (nf + kappa));
                    }
                }
            }
            PointRule::Product => {
                let h = 3f64.sqrt();
                for b in 0..3usize.pow(n as u32) {
                    let (mut rest, mut w) = (b, 1.0);
                    let mut xi = vec![0.0; n];
                    for i in (0..n).rev() {
                        let digit = rest % 3;
                        rest /= 3;
                        xi[i] = [-h, 0.0, h][digit];
                        w *= [1.0 / 6.0, 2.0 / 3.0, 1.0 / 6.0][digit];
                    }
                    offsets.extend(xi);
                    weights.push(w);
                }
            }
        }
        MomentStages {
            problem: problem.clone(),
            offsets,
            weights,
        }
    }

    /// `z = (mu, Sigma) -> (mu+, Sigma+)` on any number type.
    fn map<T: Num>(&self, z: &[T], u: &[T], out: &mut [T]) {
        let n = self.problem.states();
        let zero = T::constant(0.0);
        let cov_w = self.problem.noise.cov();
        let spread = &z[n..n + tri(n)];
        if spread.iter().all(|v| v.value() == 0.0) {
            // The measured state: no spread, the points coincide.
            self.problem.plant.eval(&z[..n], u, &mut out[..n]);
            for i in 0..n {
                for j in 0..=i {
                    out[n + at(i, j)] = T::constant(cov_w[i * n + j]);
                }
            }
            return;
        }
        // L L' = Sigma.
        let mut l = [zero; MAX_STATES * MAX_STATES];
        for i in 0..n {
            for j in 0..=i {
                let mut s = spread[at(i, j)];
                for k in 0..j {
                    s = s - l[i * n + k] * l[j * n + k];
                }
                if i == j {
                    let v = s.value().sqrt();
                    l[i * n + i] = s.chain(v, 0.5 / v, -0.25 / (v * s.value()));
                } else {
                    l[i * n + j] = s / l[j * n + j];
                }
            }
        }
        let points = self.weights.len();
        let mut y = [zero; MAX_POINTS * MAX_STATES];
        let mut chi = [zero; MAX_STATES];
        for p in 0..points {
            chi[..n].copy_from_slice(&z[..n]);
            let xi = &self.offsets[p * n..(p + 1) * n];
            for col in 0..n {
                if xi[col] != 0.0 {
                    for i in col..n {
                        chi[i] = chi[i] + l[i * n + col].scale(xi[col]);
                    }
                }
            }
            self.problem
                .plant
                .eval(&chi[..n], u, &mut y[p * n..(p + 1) * n]);
        }
        let weight = |p: usize| self.weights[p];
        for i in 0..n {
            let mut s = zero;
            for p in 0..points {
                s = s + y[p * n + i].scale(weight(p));
            }
            out[i] = s;
        }
        for i in 0..n {
            for j in 0..=i {
                let mut s = T::constant(cov_w[i * n + j]);
                for p in 0..points {
                    let (ei, ej) = (y[p * n + i] - out[i], y[p * n + j] - out[j]);
                    s = s + (ei * ej).scale(weight(p));
                }
                out[n + at(i, j)] = s;
            }
        }
    }

    /// `1/2 tr(W Sigma)` of a symmetric weight `W`, with its gradient in the
    /// lower triangle (the off-diagonal entries count twice).
    fn trace_half(w: &[f64], n: usize, spread: &[f64], grad: Option<&mut [f64]>) -> f64 {
        let mut s = 0.0;
        for i in 0..n {
            for j in 0..=i {
                let c = if i == j { 0.5 } else { 1.0 } * w[i * n + j];
                s += c * spread[at(i, j)];
            }
        }
        if let Some(g) = grad {
            for i in 0..n {
                for j in 0..=i {
                    g[at(i, j)] = if i == j { 0.5 } else { 1.0 } * w[i * n + j];
                }
            }
        }
        s
    }
}

/// Calls `$f::<D>(args)` for `D = $d` in 3..=18.
macro_rules! with_d {
    ($d:expr, $f:ident::<D>($($arg:expr),*)) => {
        match $d {
            3 => $f::<3>($($arg),*),
            4 => $f::<4>($($arg),*),
            5 => $f::<5>($($arg),*),
            6 => $f::<6>($($arg),*),
            7 => $f::<7>($($arg),*),
            8 => $f::<8>($($arg),*),
            9 => $f::<9>($($arg),*),
            10 => $f::<10>($($arg),*),
            11 => $f::<11>($($arg),*),
            12 => $f::<12>($($arg),*),
            13 => $f::<13>($($arg),*),
            14 => $f::<14>($($arg),*),
            15 => $f::<15>($($arg),*),
            16 => $f::<16>($($arg),*),
            17 => $f::<17>($($arg),*),
            18 => $f::<18>($($arg),*),
            d => unreachable!("{d} variables of the moment map: 3 to 18"),
        }
    };
}

fn derivs_d<const D: usize>(
    st: &MomentStages,
    z: &[f64],
    u: &[f64],
    f: &mut [f64],
    jac: &mut [f64],
    hess: &mut [f64],
) {
    let (nz, m) = (st.nz(), st.m());
    let zero = Jet::<D>::constant(0.0);
    let mut zj = [zero; 14];
    let mut uj = [zero; 4];
    for i in 0..nz {
        zj[i] = Jet::var(z[i], i);
    }
    for j in 0..m {
        uj[j] = Jet::var(u[j], nz + j);
    }
    let mut out = [zero; 14];
    st.map(&zj[..nz], &uj[..m], &mut out[..nz]);
    for i in 0..nz {
        f[i] = out[i].v;
        jac[i * D..(i + 1) * D].copy_from_slice(&out[i].g);
        for j in 0..D {
            hess[(i * D + j) * D..(i * D + j + 1) * D].copy_from_slice(&out[i].h[j]);
        }
    }
}

impl Stages for MomentStages {
    fn nz(&self) -> usize {
        let n = self.problem.states();
        n + tri(n)
    }
    fn m(&self) -> usize {
        self.problem.controls()
    }
    fn step(&self, z: &[f64], u: &[f64], out: &mut [f64]) {
        self.map(z, u, out);
    }
    fn derivs(&self, z: &[f64], u: &[f64], f: &mut [f64], jac: &mut [f64], hess: &mut [f64]) {
        with_d!(
            self.nz() + self.m(),
            derivs_d::<D>(self, z, u, f, jac, hess)
        );
    }
    fn stage_value(&self, z: &[f64], u: &[f64]) -> f64 {
        let n = self.problem.states();
        let cost = &self.problem.cost;
        cost.stage(&z[..n], u) + Self::trace_half(cost.q(), n, &z[n..], None)
    }
    fn stage_derivs(&self, z: &[f64], u: &[f64], grad: &mut [f64], hess: &mut [f64]) {
        let (n, m) = (self.problem.states(), self.m());
        let (nz, d) = (self.nz(), self.nz() + m);
        let cost = &self.problem.cost;
        let (mut g, mut h) = ([0.0; 8], [0.0; 64]);
        cost_derivs(cost, &z[..n], u, &mut g, &mut h);
        for v in grad[..d].iter_mut().chain(hess[..d * d].iter_mut()) {
            *v = 0.0;
        }
        let dx = n + m;
        let map = |a: usize| if a < n { a } else { nz + a - n };
        for a in 0..dx {
            grad[map(a)] = g[a];
            for b in 0..dx {
                hess[map(a) * d + map(b)] = h[a * dx + b];
            }
        }
        Self::trace_half(cost.q(), n, &z[n..], Some(&mut grad[n..nz]));
    }
    fn terminal_value(&self, z: &[f64]) -> f64 {
        let n = self.problem.states();
        let cost = &self.problem.cost;
        cost.terminal(&z[..n]) + Self::trace_half(cost.p(), n, &z[n..], None)
    }
    fn terminal_derivs(&self, z: &[f64], grad: &mut [f64], hess: &mut [f64]) {
        let n = self.problem.states();
        let nz = self.nz();
        let cost = &self.problem.cost;
        let (mut g, mut h) = ([0.0; 8], [0.0; 64]);
        terminal_cost_derivs(cost, &z[..n], &mut g, &mut h);
        for v in grad[..nz].iter_mut().chain(hess[..nz * nz].iter_mut()) {
            *v = 0.0;
        }
        for a in 0..n {
            grad[a] = g[a];
            for b in 0..n {
                hess[a * nz + b] = h[a * n + b];
            }
        }
        Self::trace_half(cost.p(), n, &z[n..], Some(&mut grad[n..nz]));
    }
    fn control_curvature(&self, out: &mut [f64]) {
        let (m, r) = (self.m(), self.problem.cost.r());
        for i in 0..m {
            out[i] = r[i * m + i];
        }
    }
}

/// `moments` for a plant in n dimensions (n <= [`MAX_STATES`]).
#[derive(Clone, Debug)]
pub struct MomentsNd {
    problem: Problem,
    init: InitNd,
    newton: TreeNewton<MomentStages>,
    stats: NewtonStats,
    starts: Vec<Start>,
    start: Vec<f64>,
    best_u: Vec<f64>,
}

impl MomentsNd {
    /// The controller; every buffer allocated here.
    pub fn new(problem: &Problem, options: &ControllerOptions) -> MomentsNd {
        let stages = MomentStages::new(problem, options.moments_rule);
        let nz = stages.nz();
        let p = problem.horizon * problem.controls();
        MomentsNd {
            problem: problem.clone(),
            init: InitNd::new(problem),
            newton: TreeNewton::new(stages, Shape::chain(problem.horizon, nz))
                .with_bounds(&problem.bounds)
                .with_constraints(problem, Use::Tightened(options.moments_tightening)),
            stats: NewtonStats::default(),
            starts: options.starts.list(),
            start: vec![0.0; p],
            best_u: vec![0.0; p],
        }
    }

    /// Work and fallback counters since construction.
    pub fn stats(&self) -> NewtonStats {
        self.stats
    }
}

impl SoftFallback for MomentsNd {
    fn state_terms(&mut self) -> Option<&mut StateTerms> {
        self.newton.terms.as_mut()
    }

    fn count_infeasible(&mut self) {
        self.stats.infeasible += 1;
    }

    /// Newton (in the multiplier loop where there are constraints) from
    /// every start; its controls in `best_u`.
    fn solve_starts(&mut self, _x: &[f64]) -> Option<f64> {
        let mut best: Option<f64> = None;
        for i in 0..self.starts.len() {
            self.init
                .open_loop_start(self.starts[i], self.problem.cost.u_ref(), &mut self.start);
            self.newton.set_open_loop(&self.start);
            let j = minimise_constrained(
                &mut self.newton,
                &mut self.stats,
                LineSearch::Halving,
                MAX_NEWTON,
            );
            self.newton.keep_if_best(j, &mut best, &mut self.best_u);
        }
        best
    }
}

impl Controller for MomentsNd {
    fn name(&self) -> &'static str {
        "moments"
    }

    fn problem(&self) -> &Problem {
        &self.problem
    }

    fn decide(&mut self, x: &[f64]) -> Decision {
        let n = self.problem.states();
        self.stats.calls += 1;
        self.init.solve(x);
        self.newton.z0[..n].copy_from_slice(x);
        for v in self.newton.z0[n..].iter_mut() {
            *v = 0.0;
        }
        let best = self.solve_or_soften(x);
        if best.is_some() {
            self.newton.u.copy_from_slice(&self.best_u);
        }
        self.newton
            .decision(best, self.init.controls(), &mut self.stats)
    }

    fn plan(&self) -> Option<&[f64]> {
        Some(self.init.controls())
    }

    fn solution(&self) -> Option<&[f64]> {
        Some(&self.newton.u)
    }

    fn fallbacks(&self) -> Fallbacks {
        let mut f = self.init.fallbacks();
        f.dp_to_init = self.stats.fallbacks;
        f.infeasible = self.stats.infeasible;
        f
    }
}
