//! `init`: the minimum principle solved by continuation (Algorithms 2, 3, 7;
//! Appendix F.1), with the safeguards of SPEC §6.
//!
//! Along the noise-free propagation (3.7) the costates are `p_N = gN'(x_N)`,
//! `p_k = g_x + p_{k+1} f_x` (3.11, 3.12), and the controls must satisfy the
//! stationarity conditions `F_k(U) = a u_k + p_{k+1} = 0`, k = 0..N-1 (3.36,
//! 4.7). `F` is the gradient of the noise-free N-step cost, so its Jacobian is
//! that cost's Hessian; we build it analytically (forward sensitivities of the
//! states, backward recursion of the costates) instead of by finite
//! differences: Newton then converges to the same root the thesis' quasi-Newton
//! finds, within the tolerance, at a fraction of the residual evaluations.
//!
//! The homotopy (3.50), (4.3), (4.4) `f_gamma = gamma f0 + (1 - gamma) x + u`
//! starts from the linear-quadratic problem at gamma = 0, solved exactly by the
//! finite-horizon Riccati recursion (Appendix C), and raises gamma in steps of
//! 0.01, each step solved by Newton from the previous solution (tolerance 1e-8
//! on the Euclidean norm of F, at most 20 iterations, QR solve).
//!
//! Safeguards (SPEC §6): a step whose Newton iteration does not converge is
//! retried as two half steps, recursively up to [`MAX_HALVINGS`] times; where
//! the fixed step converges nothing changes, so the control is the thesis'
//! control. If even the smallest step fails, the path has folded: the control
//! sequence becomes the global minimiser of the noise-free N-step cost
//! (deterministic DP on a fine grid, polished by Newton at gamma = 1). Both
//! events are counted.

use serde::Serialize;

use super::{Controller, Decision, Fallbacks};
use crate::math::linalg::QrSolver;
use crate::math::riccati;
use crate::problem::Problem;

/// Newton tolerance on `||F||` (Algorithm 7, `tolF`).
pub const TOL: f64 = 1e-8;
/// Newton iterations per continuation step (Algorithm 7, `MaxIt`).
pub const MAX_IT: usize = 20;
/// Continuation steps from gamma = 0 to 1 (step size 0.01, F.1.1).
pub const STEPS: usize = 100;
/// How often a failed continuation step may be halved.
pub const MAX_HALVINGS: usize = 8;
/// Grid points of the fallback's deterministic DP.
const FALLBACK_GRID: usize = 401;

/// Work counters of `init`, cumulative since construction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct InitStats {
    /// Calls of [`Init::solve`].
    pub calls: u64,
    /// Newton iterations (linear solves).
    pub newton_iterations: u64,
    /// Residual evaluations of F.
    pub residual_evals: u64,
    /// Failed fixed-size steps retried with halved steps.
    pub halved_steps: u64,
    /// Calls that fell back to the global minimiser.
    pub global_fallbacks: u64,
}

/// The `init` controller and its workspace.
#[derive(Clone, Debug)]
pub struct Init {
    problem: Problem,
    /// LQ gains of the gamma = 0 problem (depend on a and N only).
    lq_gains: Vec<f64>,
    u: Vec<f64>,
    x: Vec<f64>,
    p: Vec<f64>,
    /// `d f_gamma / dx` and `d^2 f_gamma / dx^2` along the propagation.
    phi: Vec<f64>,
    psi: Vec<f64>,
    residual: Vec<f64>,
    jac: Vec<f64>,
    /// `d x_k / d u_j`, row k, (N+1) x N.
    sens: Vec<f64>,
    /// `d p_k / d u_j`, row k, (N+1) x N.
    dcost: Vec<f64>,
    /// Saved U per halving depth.
    saved: Vec<f64>,
    qr: QrSolver,
    fallback: GlobalMinimiser,
    value: Option<f64>,
    stats: InitStats,
}

impl Init {
    /// Allocates every buffer a call needs (O(N^2) plus the fallback's
    /// O(N * 401) grid), so that [`Init::solve`] allocates nothing.
    pub fn new(problem: &Problem) -> Init {
        let n = problem.horizon;
        let mut lq_gains = vec![0.0; n];
        let mut k = vec![0.0; n + 1];
        // gamma = 0: z_{k+1} = z_k + u_k with z = x - c, cost 1/2 sum (z^2 + a u^2) + 1/2 z_N^2.
        riccati::scalar_gains(
            1.0,
            1.0,
            0.5,
            0.5 * problem.cost.a,
            0.5,
            &mut lq_gains,
            &mut k,
        );
        Init {
            problem: *problem,
            lq_gains,
            u: vec![0.0; n],
            x: vec![0.0; n + 1],
            p: vec![0.0; n + 1],
            phi: vec![0.0; n],
            psi: vec![0.0; n],
            residual: vec![0.0; n],
            jac: vec![0.0; n * n],
            sens: vec![0.0; (n + 1) * n],
            dcost: vec![0.0; (n + 1) * n],
            saved: vec![0.0; (MAX_HALVINGS + 1) * n],
            qr: QrSolver::new(n),
            fallback: GlobalMinimiser::new(n),
            value: None,
            stats: InitStats::default(),
        }
    }

    /// Work counters since construction.
    pub fn stats(&self) -> InitStats {
        self.stats
    }

    /// The control sequence `U` from the measured state `x0` (at gamma = 1).
    pub fn solve(&mut self, x0: f64) -> &[f64] {
        self.stats.calls += 1;
        if !self.continuation(x0) {
            self.stats.global_fallbacks += 1;
            self.global_fallback(x0);
        }
        self.value = self.approximate_value(x0);
        &self.u
    }

    /// The approximate value (4.6) at the last solution, if finite.
    pub fn value(&self) -> Option<f64> {
        self.value
    }

    /// The last solution `U`.
    pub fn controls(&self) -> &[f64] {
        &self.u
    }

    /// `max_k |a u_k + p_{k+1}|` of the last solution at gamma = 1: the
    /// stationarity residual (4.7).
    pub fn stationarity_residual(&mut self, x0: f64) -> f64 {
        self.eval(1.0, x0);
        self.residual.iter().fold(0.0, |m, r| m.max(r.abs()))
    }

    /// The noise-free N-step cost of the last solution at gamma = 1.
    pub fn deterministic_cost(&self, x0: f64) -> f64 {
        deterministic_cost(&self.problem, x0, &self.u)
    }

    fn continuation(&mut self, x0: f64) -> bool {
        // gamma = 0: the LQ solution, exact (F = 0 up to rounding).
        let c = self.problem.cost.c;
        let mut z = x0 - c;
        for (u, l) in self.u.iter_mut().zip(&self.lq_gains) {
            *u = -l * z;
            z += *u;
        }
        for i in 1..=STEPS {
            // i / STEPS rather than an accumulated sum: gamma = 1 exactly at the end.
            let g0 = (i - 1) as f64 / STEPS as f64;
            let g1 = i as f64 / STEPS as f64;
            if !self.segment(g0, g1, x0, 0) {
                return false;
            }
        }
        true
    }

    /// Moves the solution from gamma = g0 to g1, halving the step on failure.
    fn segment(&mut self, g0: f64, g1: f64, x0: f64, depth: usize) -> bool {
        let n = self.problem.horizon;
        let slot = depth * n;
        self.saved[slot..slot + n].copy_from_slice(&self.u);
        if self.newton(g1, x0) {
            return true;
        }
        self.u.copy_from_slice(&self.saved[slot..slot + n]);
        if depth == MAX_HALVINGS {
            return false;
        }
        self.stats.halved_steps += 1;
        let mid = 0.5 * (g0 + g1);
        self.segment(g0, mid, x0, depth + 1) && self.segment(mid, g1, x0, depth + 1)
    }

    /// Algorithm 7 at homotopy parameter `gamma`, starting from `self.u`.
    fn newton(&mut self, gamma: f64, x0: f64) -> bool {
        let mut norm = self.eval(gamma, x0);
        if !norm.is_finite() {
            return false;
        }
        if norm < TOL {
            return true;
        }
        for _ in 0..MAX_IT {
            self.jacobian();
            for r in self.residual.iter_mut() {
                *r = -*r;
            }
            if !self.qr.solve(&mut self.jac, &mut self.residual) {
                return false;
            }
            self.stats.newton_iterations += 1;
            for (u, d) in self.u.iter_mut().zip(&self.residual) {
                *u += d;
            }
            norm = self.eval(gamma, x0);
            if !norm.is_finite() {
                return false;
            }
            if norm < TOL {
                return true;
            }
        }
        false
    }

    /// Propagates (3.7) under `f_gamma`, runs the costate recursion (3.11),
    /// (3.12) and fills the residual `F`; returns `||F||`.
    fn eval(&mut self, gamma: f64, x0: f64) -> f64 {
        self.stats.residual_evals += 1;
        let n = self.problem.horizon;
        let plant = self.problem.plant;
        let (a, c) = (self.problem.cost.a, self.problem.cost.c);
        let lin = 1.0 - gamma;
        self.x[0] = x0;
        for k in 0..n {
            let xk = self.x[k];
            let (s, d1, d2) = plant.f0_derivs(xk);
            self.phi[k] = gamma * d1 + lin;
            self.psi[k] = gamma * d2;
            self.x[k + 1] = gamma * s + lin * xk + self.u[k];
        }
        self.p[n] = self.x[n] - c;
        for k in (0..n).rev() {
            self.p[k] = (self.x[k] - c) + self.p[k + 1] * self.phi[k];
        }
        let mut sq = 0.0;
        for k in 0..n {
            let r = a * self.u[k] + self.p[k + 1];
            self.residual[k] = r;
            sq += r * r;
        }
        sq.sqrt()
    }

    /// The analytic Jacobian `dF/dU` at the last [`Init::eval`] point.
    fn jacobian(&mut self) {
        let n = self.problem.horizon;
        let a = self.problem.cost.a;
        // Forward: x_{k+1} = f_gamma(x_k) + u_k  =>  S_{k+1,j} = phi_k S_{k,j} + [j = k].
        self.sens[..n].fill(0.0);
        for k in 0..n {
            for j in 0..n {
                let prev = self.sens[k * n + j];
                self.sens[(k + 1) * n + j] = self.phi[k] * prev + if j == k { 1.0 } else { 0.0 };
            }
        }
        // Backward: p_N = x_N - c, p_k = (x_k - c) + p_{k+1} phi_k(x_k).
        for j in 0..n {
            self.dcost[n * n + j] = self.sens[n * n + j];
        }
        for k in (1..n).rev() {
            let (phi, psi, pn) = (self.phi[k], self.psi[k], self.p[k + 1]);
            for j in 0..n {
                let s = self.sens[k * n + j];
                self.dcost[k * n + j] = s + self.dcost[(k + 1) * n + j] * phi + pn * psi * s;
            }
        }
        for k in 0..n {
            for j in 0..n {
                let diag = if j == k { a } else { 0.0 };
                self.jac[k * n + j] = diag + self.dcost[(k + 1) * n + j];
            }
        }
    }

    /// (4.6) with the 1/2 convention: `J_0 = sum_k [g(x_k, u_k) + 1/2 sigma^2
    /// h_{k+1}(x_{k+1})] + gN(x_N)`, where h is the Hessian recursion of
    /// Theorem 3.3 in scalar form, derived from (3.22)-(3.25) (the printed
    /// (3.21) drops `H_uu` from the inverse; (3.24) has it):
    /// `h_N = 1`, `h_k = (1 + p_{k+1} f_xx) + f_x^2 h_{k+1} - (f_x h_{k+1} f_u)^2 / (f_u^2 h_{k+1} + a)`,
    /// with `f_u = 1` and `H_xu = 0` for these input-affine plants.
    fn approximate_value(&mut self, x0: f64) -> Option<f64> {
        self.eval(1.0, x0);
        let n = self.problem.horizon;
        let cost = self.problem.cost;
        let s2 = self.problem.sigma * self.problem.sigma;
        let mut h = 1.0;
        let mut total = cost.terminal(self.x[n]);
        for k in (0..n).rev() {
            // h here is h_{k+1}, the Hessian at x_{k+1}.
            total += cost.stage(self.x[k], self.u[k]) + 0.5 * s2 * h;
            let fx = self.phi[k];
            let denom = h + cost.a;
            h = 1.0 + self.p[k + 1] * self.psi[k] + fx * fx * h - (fx * h) * (fx * h) / denom;
        }
        total.is_finite().then_some(total)
    }

    fn global_fallback(&mut self, x0: f64) {
        self.fallback.solve(&self.problem, x0, &mut self.u);
        // Polish to a stationary point near the DP solution; keep it only if it
        // converges and is no worse.
        let dp_cost = deterministic_cost(&self.problem, x0, &self.u);
        let n = self.problem.horizon;
        self.saved[..n].copy_from_slice(&self.u);
        let polished = self.newton(1.0, x0)
            && deterministic_cost(&self.problem, x0, &self.u) <= dp_cost + 1e-12;
        if !polished {
            self.u.copy_from_slice(&self.saved[..n]);
        }
    }
}

/// The noise-free N-step cost `sum g(x_k, u_k) + gN(x_N)` of `u` from `x0`.
pub fn deterministic_cost(problem: &Problem, x0: f64, u: &[f64]) -> f64 {
    let mut x = x0;
    let mut total = 0.0;
    for &uk in u {
        total += problem.cost.stage(x, uk);
        x = problem.plant.f(x, uk);
    }
    total + problem.cost.terminal(x)
}

/// Global minimiser of the noise-free N-step cost by deterministic DP over a
/// fine grid of states (the successors are grid points, the controls are
/// free: `u = y - f0(x)`).
#[derive(Clone, Debug)]
struct GlobalMinimiser {
    grid: Vec<f64>,
    drift: Vec<f64>,
    j_next: Vec<f64>,
    j_cur: Vec<f64>,
    /// Best successor index per (stage, state).
    choice: Vec<usize>,
}

impl GlobalMinimiser {
    fn new(n: usize) -> Self {
        GlobalMinimiser {
            grid: vec![0.0; FALLBACK_GRID],
            drift: vec![0.0; FALLBACK_GRID],
            j_next: vec![0.0; FALLBACK_GRID],
            j_cur: vec![0.0; FALLBACK_GRID],
            choice: vec![0; n * FALLBACK_GRID],
        }
    }

    fn solve(&mut self, problem: &Problem, x0: f64, u: &mut [f64]) {
        let n = problem.horizon;
        let cost = problem.cost;
        let m = FALLBACK_GRID;
        // States between x0 and the target, with a margin: the optimum of a
        // quadratic tracking cost does not wander far beyond them.
        let spread = (x0 - cost.c).abs();
        let lo = x0.min(cost.c) - 1.0 - 0.5 * spread;
        let hi = x0.max(cost.c) + 1.0 + 0.5 * spread;
        let h = (hi - lo) / (m - 1) as f64;
        for i in 0..m {
            let y = lo + h * i as f64;
            self.grid[i] = y;
            self.drift[i] = problem.plant.f0(y);
            self.j_next[i] = cost.terminal(y);
        }
        // Stages N-1 .. 1 over the grid.
        for k in (1..n).rev() {
            for i in 0..m {
                let (xi, fi) = (self.grid[i], self.drift[i]);
                let mut best = f64::INFINITY;
                let mut arg = 0;
                for l in 0..m {
                    let v = cost.stage(xi, self.grid[l] - fi) + self.j_next[l];
                    if v < best {
                        best = v;
                        arg = l;
                    }
                }
                self.j_cur[i] = best;
                self.choice[k * m + i] = arg;
            }
            std::mem::swap(&mut self.j_cur, &mut self.j_next);
        }
        // Stage 0 at the measured state, then follow the choices.
        let f0 = problem.plant.f0(x0);
        let mut best = f64::INFINITY;
        let mut idx = 0;
        for l in 0..m {
            let v = cost.stage(x0, self.grid[l] - f0) + self.j_next[l];
            if v < best {
                best = v;
                idx = l;
            }
        }
        u[0] = self.grid[idx] - f0;
        for (k, uk) in u.iter_mut().enumerate().skip(1) {
            let next = self.choice[k * m + idx];
            *uk = self.grid[next] - self.drift[idx];
            idx = next;
        }
    }
}

impl Controller for Init {
    fn name(&self) -> &'static str {
        "init"
    }

    fn problem(&self) -> &Problem {
        &self.problem
    }

    fn decide(&mut self, x: f64) -> Decision {
        self.solve(x);
        Decision {
            u: self.u[0],
            value: self.value,
        }
    }

    fn plan(&self) -> Option<&[f64]> {
        Some(&self.u)
    }

    fn fallbacks(&self) -> Fallbacks {
        Fallbacks {
            halved_steps: self.stats.halved_steps,
            global: self.stats.global_fallbacks,
            dp_to_init: 0,
        }
    }
}
