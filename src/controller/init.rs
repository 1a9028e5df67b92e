//! `init`: the minimum principle solved by continuation (Algorithms 2, 3, 7;
//! Appendix F.1), with the safeguards of docs/ALGORITHMS.md#safeguards.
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
//! Safeguards (docs/ALGORITHMS.md#safeguards): a step whose Newton iteration
//! does not converge is retried as two half steps, recursively up to
//! [`MAX_HALVINGS`] times; where the fixed step converges nothing changes, so
//! the control is the thesis' control. If even the smallest step fails, the
//! path has folded: the control sequence becomes the global minimiser of the
//! noise-free N-step cost (deterministic DP on a fine grid, polished by Newton
//! at gamma = 1). Both events are counted.

use crate::vector::Control;
use serde::Serialize;

use super::{Controller, Decision, Fallbacks};
use crate::math::{linalg, riccati};
use crate::problem::Problem;
use crate::problem::MAX_HORIZON;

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
/// The adaptive continuation's first step, in fixed steps of 0.01.
const FIRST_STRIDE: usize = 25;
/// Newton iterations the adaptive corrector may use before the step is halved.
const CORRECTOR_IT: usize = 4;
/// A corrector that converges within this many iterations doubles the step.
const GROW_BELOW: usize = 2;
/// Each Newton step of the corrector at most this fraction of the previous one.
const CONTRACTION: f64 = 0.5;
/// The adaptive scheme only where every pivot of `dF/dU` is at least this times `a`...
const PIVOT_FLOOR: f64 = 0.25;
/// ... and within this factor of the smallest pivot at the previous point.
const PIVOT_DROP: f64 = 0.5;

/// The adaptive scheme's last iterate at gamma = 1 is polished to this
/// residual (at most [`POLISH_IT`] more Newton steps, each kept only if it
/// lowers the residual).
const POLISH_TOL: f64 = 1e-13;
const POLISH_IT: usize = 2;

/// How `init` follows the homotopy path from gamma = 0 to 1.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Continuation {
    /// Steps that are multiples of 0.01, grown where the path is straight
    /// and shrunk where it bends, predicted along the path's tangent and
    /// corrected by Newton through the stage structure; down to the fixed
    /// scheme's 0.01 step (and its halvings) where the path is hard. The
    /// same root as [`Continuation::Fixed`] at a fraction of the work.
    #[default]
    Adaptive,
    /// The thesis' literal scheme: 100 steps of 0.01, each solved by Newton
    /// from the previous solution with a dense QR solve (Algorithm 7).
    Fixed,
}

impl Continuation {
    /// Both schemes, by name.
    pub const ALL: [Continuation; 2] = [Continuation::Adaptive, Continuation::Fixed];

    /// The name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Continuation::Adaptive => "adaptive",
            Continuation::Fixed => "fixed",
        }
    }
}

impl std::str::FromStr for Continuation {
    type Err = crate::error::Error;
    fn from_str(s: &str) -> crate::error::Result<Continuation> {
        Continuation::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| crate::error::Error::Unknown {
                kind: "init continuation",
                name: s.to_string(),
                expected: Continuation::ALL.map(|c| c.name()).join(", "),
            })
    }
}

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
    /// Adaptive steps whose corrector was rejected and that were halved.
    pub rejected_steps: u64,
    /// Calls where the adaptive continuation gave up and the fixed scheme
    /// ran from gamma = 0.
    pub fixed_restarts: u64,
    /// Calls of a problem with bounds whose unbounded solution left the box
    /// and that were solved again with them ([`crate::controller::nd::InitNd`]).
    pub bounded_solves: u64,
}

/// The `init` controller and its workspace.
#[derive(Clone, Debug)]
pub struct Init {
    problem: Problem,
    scheme: Continuation,
    /// LQ gains of the gamma = 0 problem (depend on a and N only).
    lq_gains: [f64; MAX_HORIZON],
    /// The current control sequence (first N entries).
    u: [f64; MAX_HORIZON],
    /// Saved U per halving depth.
    saved: [[f64; MAX_HORIZON]; MAX_HALVINGS + 1],
    fallback: GlobalMinimiser,
    value: Option<f64>,
    stats: InitStats,
    /// `f0` and its derivatives at `d0_at` (the measured state: every
    /// residual evaluation of a call starts there, so it is computed once).
    d0: (f64, f64, f64),
    d0_at: f64,
    /// For a problem with bounds: the projected continuation in n
    /// dimensions, which solves the calls whose path leaves the box.
    bounded: Option<Box<super::nd::InitNd>>,
}

/// Calls `$f::<N>(args)` with the problem's horizon as a compile-time constant.
macro_rules! with_horizon {
    ($n:expr, $f:ident($($arg:expr),*)) => {
        match $n {
            1 => $f::<1>($($arg),*),
            2 => $f::<2>($($arg),*),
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
            n => unreachable!("horizon {n} exceeds MAX_HORIZON = {MAX_HORIZON}"),
        }
    };
}

impl Init {
    /// `init` with the adaptive continuation. Allocates every buffer a call
    /// needs (the fallback's O(N * 401) grid; the Newton kernels work on the
    /// stack), so that [`Init::solve`] allocates nothing.
    pub fn new(problem: &Problem) -> Init {
        Init::with_continuation(problem, Continuation::Adaptive)
    }

    /// `init` following the homotopy path with `scheme`.
    pub fn with_continuation(problem: &Problem, scheme: Continuation) -> Init {
        let n = problem.horizon;
        assert!((1..=MAX_HORIZON).contains(&n), "horizon {n} out of range");
        let mut lq_gains = [0.0; MAX_HORIZON];
        let mut k = [0.0; MAX_HORIZON + 1];
        // gamma = 0: z_{k+1} = z_k + u_k with z = x - c, cost 1/2 sum (z^2 + a u^2) + 1/2 z_N^2.
        riccati::scalar_gains(
            1.0,
            1.0,
            0.5,
            0.5 * problem.cost.a(),
            0.5,
            &mut lq_gains[..n],
            &mut k[..=n],
        );
        Init {
            problem: problem.clone(),
            scheme,
            lq_gains,
            u: [0.0; MAX_HORIZON],
            saved: [[0.0; MAX_HORIZON]; MAX_HALVINGS + 1],
            fallback: GlobalMinimiser::new(n),
            value: None,
            stats: InitStats::default(),
            d0: (f64::NAN, f64::NAN, f64::NAN),
            d0_at: f64::NAN,
            bounded: problem
                .is_bounded()
                .then(|| Box::new(super::nd::InitNd::new(problem))),
        }
    }

    /// The continuation scheme.
    pub fn continuation_scheme(&self) -> Continuation {
        self.scheme
    }

    /// Work counters since construction.
    pub fn stats(&self) -> InitStats {
        self.stats
    }

    /// The control sequence `U` from the measured state `x0` (at gamma = 1).
    /// With bounds: the unbounded path's end where it lies in the box (a
    /// stationary point of the bounded problem too), else the solution of
    /// the projected continuation (docs/ALGORITHMS.md#bounds-on-the-controls).
    pub fn solve(&mut self, x0: f64) -> &[f64] {
        self.stats.calls += 1;
        if !self.continuation(x0) {
            self.stats.global_fallbacks += 1;
            self.global_fallback(x0);
        }
        let (value, _) = self.at_solution(x0);
        self.value = value;
        if let Some(nd) = self.bounded.as_deref_mut() {
            let n = self.problem.horizon;
            if !self.problem.bounds.contains(&self.u[..n]) {
                self.stats.bounded_solves += 1;
                let plan = nd.solve(&[x0]);
                self.u[..n].copy_from_slice(plan);
                self.value = nd.value();
            }
        }
        self.controls()
    }

    /// The approximate value (4.6) at the last solution, if finite.
    pub fn value(&self) -> Option<f64> {
        self.value
    }

    /// The last solution `U`.
    pub fn controls(&self) -> &[f64] {
        &self.u[..self.problem.horizon]
    }

    /// `max_k |a u_k + p_{k+1}|` of the last solution at gamma = 1: the
    /// stationarity residual (4.7).
    pub fn stationarity_residual(&mut self, x0: f64) -> f64 {
        self.at_solution(x0).1
    }

    /// Newton steps at gamma = 1 on the last solution, with the structured
    /// solve, until the residual is below 1e-13 (at most two steps, each kept
    /// only if it lowers the residual): the root the last solution
    /// approximates, to rounding. The adaptive scheme ends with it; the
    /// fixed scheme's result is within its tolerance 1e-8 on `||F||` of it.
    pub fn polish(&mut self, x0: f64) {
        self.refresh_d0(x0);
        let model = Init::model(&self.problem, self.d0, 1.0, x0);
        let n = self.problem.horizon;
        with_horizon!(n, polish_kernel(&model, &mut self.u, &mut self.stats));
    }

    /// The smallest pivot of the Hessian of the noise-free N-step cost at
    /// the last solution (gamma = 1): positive where it is a strict local
    /// minimum, not positive at a saddle.
    pub fn min_pivot(&mut self, x0: f64) -> f64 {
        self.refresh_d0(x0);
        let model = Init::model(&self.problem, self.d0, 1.0, x0);
        let n = self.problem.horizon;
        with_horizon!(n, pivot_kernel(&model, &self.u))
    }

    /// The noise-free N-step cost of the last solution at gamma = 1.
    pub fn deterministic_cost(&self, x0: f64) -> f64 {
        deterministic_cost(&self.problem, x0, self.controls())
    }

    /// `f0`'s derivatives at `x0`, cached across the calls of one solve.
    fn refresh_d0(&mut self, x0: f64) {
        if x0.to_bits() != self.d0_at.to_bits() {
            self.d0 = self.problem.plant.f0_derivs(x0);
            self.d0_at = x0;
        }
    }

    /// The model at `gamma` from `x0`; call [`Init::refresh_d0`] first.
    fn model(problem: &Problem, d0: (f64, f64, f64), gamma: f64, x0: f64) -> Model<'_> {
        Model {
            plant: &problem.plant,
            gamma,
            x0,
            d0,
            a: problem.cost.a(),
            c: problem.cost.c(),
        }
    }

    /// The continuation's start from `x0`: the solution of the LQ problem at
    /// gamma = 0 (`x+ = x + u`), N controls into `out`.
    pub fn lq_plan(&self, x0: f64, out: &mut [f64]) {
        let mut z = x0 - self.problem.cost.c();
        for (u, l) in out[..self.problem.horizon].iter_mut().zip(&self.lq_gains) {
            *u = -l * z;
            z += *u;
        }
    }

    fn continuation(&mut self, x0: f64) -> bool {
        // gamma = 0: the LQ solution, exact (F = 0 up to rounding).
        let n = self.problem.horizon;
        let mut lq = [0.0; MAX_HORIZON];
        self.lq_plan(x0, &mut lq);
        self.u[..n].copy_from_slice(&lq[..n]);
        if self.scheme == Continuation::Adaptive {
            let lq = self.u;
            if with_horizon!(n, adaptive(self, x0)).is_some() {
                return true;
            }
            self.stats.fixed_restarts += 1;
            self.u = lq;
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
        self.saved[depth] = self.u;
        if self.newton(g1, x0) {
            return true;
        }
        self.u = self.saved[depth];
        if depth == MAX_HALVINGS {
            return false;
        }
        self.stats.halved_steps += 1;
        let mid = 0.5 * (g0 + g1);
        self.segment(g0, mid, x0, depth + 1) && self.segment(mid, g1, x0, depth + 1)
    }

    /// Algorithm 7 at homotopy parameter `gamma`, starting from the current U.
    fn newton(&mut self, gamma: f64, x0: f64) -> bool {
        self.refresh_d0(x0);
        let model = Init::model(&self.problem, self.d0, gamma, x0);
        let n = self.problem.horizon;
        with_horizon!(n, newton_kernel(&model, &mut self.u, &mut self.stats))
    }

    /// The approximate value (4.6) and the stationarity residual at gamma = 1.
    fn at_solution(&mut self, x0: f64) -> (Option<f64>, f64) {
        self.refresh_d0(x0);
        let model = Init::model(&self.problem, self.d0, 1.0, x0);
        let n = self.problem.horizon;
        let sigma = self.problem.sigma();
        with_horizon!(n, value_kernel(&model, &self.u, sigma))
    }

    fn global_fallback(&mut self, x0: f64) {
        let n = self.problem.horizon;
        self.fallback.solve(&self.problem, x0, &mut self.u[..n]);
        // Polish to a stationary point near the DP solution; keep it only if it
        // converges and is no worse.
        let dp_cost = self.deterministic_cost(x0);
        let dp_u = self.u;
        let polished = self.newton(1.0, x0) && self.deterministic_cost(x0) <= dp_cost + 1e-12;
        if !polished {
            self.u = dp_u;
        }
    }
}

/// The homotopy model `f_gamma = gamma f0 + (1 - gamma) x + u` from `x0`,
/// with the cost's a and c; `d0` = `f0_derivs(x0)`.
struct Model<'a> {
    plant: &'a crate::problem::Plant,
    gamma: f64,
    x0: f64,
    d0: (f64, f64, f64),
    a: f64,
    c: f64,
}

/// The noise-free path under U: `x[k] = x_{k+1}`, `p[k] = p_{k+1}`,
/// `phi[k]`, `psi[k]` = first and second derivative of `f_gamma` at `x_k`,
/// and the residual `r[k] = F_k = a u_k + p_{k+1}`.
struct Path<const N: usize> {
    x: [f64; N],
    p: [f64; N],
    phi: [f64; N],
    psi: [f64; N],
    r: [f64; N],
    /// `f0(x_k)` and `f0'(x_k)`, for the derivative along the homotopy.
    f: [f64; N],
    d1: [f64; N],
}

// Index loops over fixed-size arrays: they read like the recurrences (3.7),
// (3.12) and unroll at compile time.
#[allow(clippy::needless_range_loop)]
impl<const N: usize> Path<N> {
    /// Propagates (3.7) under `f_gamma`, runs the costate recursion (3.11),
    /// (3.12) and forms the residual; returns the path and `||F||`.
    #[inline(always)]
    fn eval(m: &Model, u: &[f64; N]) -> (Path<N>, f64) {
        let lin = 1.0 - m.gamma;
        let mut path = Path {
            x: [0.0; N],
            p: [0.0; N],
            phi: [0.0; N],
            psi: [0.0; N],
            r: [0.0; N],
            f: [0.0; N],
            d1: [0.0; N],
        };
        let mut xk = m.x0;
        for k in 0..N {
            let (s, d1, d2) = if k == 0 { m.d0 } else { m.plant.f0_derivs(xk) };
            path.f[k] = s;
            path.d1[k] = d1;
            path.phi[k] = m.gamma * d1 + lin;
            path.psi[k] = m.gamma * d2;
            xk = m.gamma * s + lin * xk + u[k];
            path.x[k] = xk;
        }
        path.p[N - 1] = path.x[N - 1] - m.c;
        for k in (0..N - 1).rev() {
            path.p[k] = (path.x[k] - m.c) + path.p[k + 1] * path.phi[k + 1];
        }
        let mut sq = 0.0;
        for k in 0..N {
            let r = m.a * u[k] + path.p[k];
            path.r[k] = r;
            sq += r * r;
        }
        (path, sq.sqrt())
    }

    /// The analytic Jacobian `dF/dU`, column-major (`cols[j][k] = dF_k/du_j`).
    #[inline(always)]
    fn jacobian(&self, a: f64) -> [[f64; N]; N] {
        // S[k][j] = d x_{k+1} / d u_j: S[k] = phi_k S[k-1] + e_k (x_0 is fixed).
        // D[k][j] = d p_{k+1} / d u_j: D[N-1] = S[N-1],
        // D[k] = S[k] + phi_{k+1} D[k+1] + p_{k+2} psi_{k+1} S[k].
        let mut s = [[0.0; N]; N];
        for k in 0..N {
            for j in 0..k {
                s[k][j] = self.phi[k] * s[k - 1][j];
            }
            s[k][k] = 1.0;
        }
        let mut cols = [[0.0; N]; N];
        let mut d = s[N - 1];
        for j in 0..N {
            cols[j][N - 1] = d[j];
        }
        for k in (0..N - 1).rev() {
            let (phi, w) = (self.phi[k + 1], self.p[k + 1] * self.psi[k + 1]);
            for j in 0..N {
                d[j] = s[k][j] * (1.0 + w) + phi * d[j];
                cols[j][k] = d[j];
            }
        }
        for (k, col) in cols.iter_mut().enumerate() {
            col[k] += a;
        }
        cols
    }
}

/// The Newton matrix `dF/dU` factored through the problem's stage structure.
///
/// `dF/dU` is the Hessian of the N-step cost along the path, so the Newton
/// step `dF/dU d = -F` is the minimiser of the linear-quadratic problem
/// `sum_k 1/2 (q_k dx_k^2 + a du_k^2) + F_k du_k + 1/2 dx_N^2` under the
/// linearised dynamics `dx_{k+1} = phi_k dx_k + du_k`, `dx_0 = 0`, with
/// `q_k = 1 + p_{k+1} psi_k` (the Lagrangian's second derivative). Its
/// backward Riccati recursion is O(N); `den_k = a + P_{k+1}` are the pivots of
/// an LDL' factorisation of `dF/dU`, so all of them positive means the
/// Hessian is positive definite (a strict local minimum of the N-step cost).
struct Factor<const N: usize> {
    /// `P_{k+1}` of the recursion, `P_N = 1`.
    p_next: [f64; N],
    /// `a + P_{k+1}`.
    den: [f64; N],
    /// `phi_k`, copied from the path.
    phi: [f64; N],
}

#[allow(clippy::needless_range_loop)]
impl<const N: usize> Factor<N> {
    #[inline(always)]
    fn new(path: &Path<N>, a: f64) -> Factor<N> {
        let mut f = Factor {
            p_next: [0.0; N],
            den: [0.0; N],
            phi: path.phi,
        };
        let mut p = 1.0;
        for k in (0..N).rev() {
            f.p_next[k] = p;
            let den = a + p;
            f.den[k] = den;
            if k > 0 {
                let q = 1.0 + path.p[k] * path.psi[k];
                let phi = path.phi[k];
                p = q + phi * phi * p * (a / den);
            }
        }
        f
    }

    /// The smallest pivot (positive: the Hessian is positive definite).
    #[inline(always)]
    fn min_pivot(&self) -> f64 {
        self.den.iter().fold(f64::INFINITY, |m, &d| m.min(d))
    }

    /// `d` with `dF/dU d = -rhs`.
    #[inline(always)]
    fn solve(&self, rhs: &[f64; N]) -> [f64; N] {
        // Backward: the affine terms s_k of the value function and the
        // feed-forward parts of the controls.
        let mut kff = [0.0; N];
        let mut gain = [0.0; N];
        let mut s = 0.0;
        for k in (0..N).rev() {
            let (p, den, phi) = (self.p_next[k], self.den[k], self.phi[k]);
            kff[k] = (rhs[k] + s) / den;
            gain[k] = p * phi / den;
            s = phi * s - gain[k] * (rhs[k] + s);
        }
        // Forward along the linearised dynamics from dx_0 = 0.
        let mut d = [0.0; N];
        let mut dx = 0.0;
        for k in 0..N {
            d[k] = -kff[k] - gain[k] * dx;
            dx = self.phi[k] * dx + d[k];
        }
        d
    }
}

#[allow(clippy::needless_range_loop)]
impl<const N: usize> Path<N> {
    /// `dF/dgamma` at fixed U: the states' and costates' derivatives along
    /// the homotopy, forward and backward like (3.7) and (3.12).
    #[inline(always)]
    fn d_gamma(&self, m: &Model) -> [f64; N] {
        // xi[k] = d x_{k+1} / d gamma; x_0 is fixed.
        let mut xi = [0.0; N];
        let mut prev = 0.0;
        for k in 0..N {
            let xk = if k == 0 { m.x0 } else { self.x[k - 1] };
            prev = self.phi[k] * prev + (self.f[k] - xk);
            xi[k] = prev;
        }
        // dp[k] = d p_{k+1} / d gamma = dF_k / d gamma.
        let mut dp = [0.0; N];
        dp[N - 1] = xi[N - 1];
        for k in (0..N - 1).rev() {
            let dphi = (self.d1[k + 1] - 1.0) + self.psi[k + 1] * xi[k];
            dp[k] = xi[k] + dp[k + 1] * self.phi[k + 1] + self.p[k + 1] * dphi;
        }
        dp
    }
}

/// A solved point of the homotopy path, for the adaptive continuation.
struct Point<const N: usize> {
    u: [f64; N],
    /// `dU/dgamma` there (the tangent of the path).
    tangent: [f64; N],
    /// The smallest pivot of `dF/dU` there.
    pivot: f64,
}

impl<const N: usize> Point<N> {
    /// The tangent and pivot at a solution `u` whose path is `path`.
    #[inline(always)]
    fn at(m: &Model, u: [f64; N], path: &Path<N>) -> Point<N> {
        let factor = Factor::new(path, m.a);
        Point {
            u,
            tangent: factor.solve(&path.d_gamma(m)),
            pivot: factor.min_pivot(),
        }
    }
}

/// How the adaptive continuation's corrector at the new gamma went.
enum Corrected<const N: usize> {
    /// Converged within the iteration budget; Newton iterations used.
    Accepted(Point<N>, usize),
    /// Rejected: retry with a shorter step.
    Rejected,
}

/// The corrector of the adaptive continuation: Newton with the structured
/// solve at `m.gamma` from the predicted `u`. Accepted only where the
/// fixed-step path could not behave differently: fast contraction, a
/// positive definite Hessian well away from singular at every iterate, and a
/// smallest pivot within a factor of two of its value at the previous point
/// (near a fold the pivots go to zero, so the steps shrink there; a jump to
/// another branch shows as a sudden change).
fn corrector<const N: usize>(
    m: &Model,
    mut u: [f64; N],
    prev_pivot: f64,
    stats: &mut InitStats,
) -> Corrected<N> {
    let floor = (PIVOT_FLOOR * m.a).max(PIVOT_DROP * prev_pivot);
    let ceiling = prev_pivot / PIVOT_DROP;
    let (mut path, mut norm) = Path::<N>::eval(m, &u);
    stats.residual_evals += 1;
    let mut it = 0;
    let mut last = f64::INFINITY;
    while norm.is_nan() || norm >= TOL {
        if !norm.is_finite() || it == CORRECTOR_IT {
            return Corrected::Rejected;
        }
        let factor = Factor::new(&path, m.a);
        let pivot = factor.min_pivot();
        if pivot.is_nan() || pivot < floor {
            return Corrected::Rejected;
        }
        let d = factor.solve(&path.r);
        let size = d.iter().fold(0.0_f64, |s, v| s.max(v.abs()));
        if size.is_nan() || size > CONTRACTION * last {
            return Corrected::Rejected;
        }
        last = size;
        for (uk, dk) in u.iter_mut().zip(&d) {
            *uk += dk;
        }
        it += 1;
        (path, norm) = Path::<N>::eval(m, &u);
        stats.residual_evals += 1;
    }
    stats.newton_iterations += it as u64;
    let point = Point::at(m, u, &path);
    if point.pivot >= floor && point.pivot <= ceiling && point.tangent.iter().all(|t| t.is_finite())
    {
        Corrected::Accepted(point, it)
    } else {
        Corrected::Rejected
    }
}

/// The adaptive continuation for horizon `N` from the LQ solution in
/// `init.u`: steps along gamma that are multiples of the fixed step 0.01,
/// each predicted along the path's tangent and corrected by [`corrector`];
/// a rejected step is halved, one that converges fast is doubled. `None`
/// where it gives up — a point whose Hessian is not comfortably positive
/// definite (a fold of the path may be near: there the fixed scheme's
/// Newton from its previous solution may jump to another branch, and only
/// that scheme itself reproduces where it lands), or a rejected 0.01 step —
/// and the caller runs the fixed scheme from gamma = 0 instead.
fn adaptive<const N: usize>(init: &mut Init, x0: f64) -> Option<()> {
    init.refresh_d0(x0);
    // The plant (a reference count) and the two numbers the model needs, not
    // the whole problem: its cost and noise hold n x n arrays.
    let (d0, plant) = (init.d0, init.problem.plant.clone());
    let (a, c) = (init.problem.cost.a(), init.problem.cost.c());
    let floor = PIVOT_FLOOR * a;
    let model = |gamma: f64| Model {
        plant: &plant,
        gamma,
        x0,
        d0,
        a,
        c,
    };
    let mut u = [0.0; N];
    u.copy_from_slice(&init.u[..N]);
    let start = model(0.0);
    let (path, _) = Path::<N>::eval(&start, &u);
    init.stats.residual_evals += 1;
    let mut here = Point::at(&start, u, &path);
    let mut i = 0;
    let mut stride = FIRST_STRIDE;
    while i < STEPS {
        if here.pivot.is_nan() || here.pivot < floor {
            return None;
        }
        stride = stride.min(STEPS - i);
        let g0 = i as f64 / STEPS as f64;
        let g1 = (i + stride) as f64 / STEPS as f64;
        let mut pred = here.u;
        for (p, t) in pred.iter_mut().zip(&here.tangent) {
            *p += (g1 - g0) * t;
        }
        match corrector(&model(g1), pred, here.pivot, &mut init.stats) {
            Corrected::Accepted(point, it) => {
                here = point;
                i += stride;
                if it <= GROW_BELOW {
                    stride *= 2;
                }
            }
            Corrected::Rejected => {
                init.stats.rejected_steps += 1;
                if stride == 1 {
                    return None;
                }
                stride /= 2;
            }
        }
    }
    init.u[..N].copy_from_slice(&here.u);
    init.polish(x0);
    Some(())
}

/// [`Init::polish`] for horizon `N`.
fn polish_kernel<const N: usize>(m: &Model, u_all: &mut [f64; MAX_HORIZON], stats: &mut InitStats) {
    let mut u = [0.0; N];
    u.copy_from_slice(&u_all[..N]);
    let (mut path, mut norm) = Path::<N>::eval(m, &u);
    stats.residual_evals += 1;
    for _ in 0..POLISH_IT {
        if norm.is_nan() || norm <= POLISH_TOL {
            break;
        }
        let d = Factor::new(&path, m.a).solve(&path.r);
        stats.newton_iterations += 1;
        let mut v = u;
        for (vk, dk) in v.iter_mut().zip(&d) {
            *vk += dk;
        }
        let (next, after) = Path::<N>::eval(m, &v);
        stats.residual_evals += 1;
        if after.is_nan() || after >= norm {
            break;
        }
        (u, path, norm) = (v, next, after);
    }
    u_all[..N].copy_from_slice(&u);
}

/// [`Init::min_pivot`] for horizon `N`.
fn pivot_kernel<const N: usize>(m: &Model, u_all: &[f64; MAX_HORIZON]) -> f64 {
    let mut u = [0.0; N];
    u.copy_from_slice(&u_all[..N]);
    let (path, _) = Path::<N>::eval(m, &u);
    Factor::new(&path, m.a).min_pivot()
}

/// Algorithm 7 for horizon `N` on `u[..N]`.
fn newton_kernel<const N: usize>(
    m: &Model,
    u_all: &mut [f64; MAX_HORIZON],
    stats: &mut InitStats,
) -> bool {
    let mut u = [0.0; N];
    u.copy_from_slice(&u_all[..N]);
    let (mut path, mut norm) = Path::<N>::eval(m, &u);
    stats.residual_evals += 1;
    let mut converged = norm < TOL;
    let mut it = 0;
    while norm.is_finite() && !converged && it < MAX_IT {
        let mut cols = path.jacobian(m.a);
        let mut step = path.r.map(|r| -r);
        if !linalg::solve_fixed(&mut cols, &mut step) {
            break;
        }
        it += 1;
        for (uk, dk) in u.iter_mut().zip(&step) {
            *uk += dk;
        }
        (path, norm) = Path::<N>::eval(m, &u);
        stats.residual_evals += 1;
        converged = norm < TOL;
    }
    stats.newton_iterations += it as u64;
    u_all[..N].copy_from_slice(&u);
    converged
}

/// (4.6) with the 1/2 convention: `J_0 = sum_k [g(x_k, u_k) + 1/2 sigma^2
/// h_{k+1}(x_{k+1})] + gN(x_N)`, where h is the Hessian recursion of
/// Theorem 3.3 in scalar form, derived from (3.22)-(3.25) (the printed
/// (3.21) drops `H_uu` from the inverse; (3.24) has it):
/// `h_N = 1`, `h_k = (1 + p_{k+1} f_xx) + f_x^2 h_{k+1} - (f_x h_{k+1} f_u)^2 / (f_u^2 h_{k+1} + a)`,
/// with `f_u = 1` and `H_xu = 0` for these input-affine plants.
/// Also returns `max_k |F_k|`, the stationarity residual.
fn value_kernel<const N: usize>(
    m: &Model,
    u_all: &[f64; MAX_HORIZON],
    sigma: f64,
) -> (Option<f64>, f64) {
    let mut u = [0.0; N];
    u.copy_from_slice(&u_all[..N]);
    let (path, _) = Path::<N>::eval(m, &u);
    let residual = path.r.iter().fold(0.0_f64, |acc, r| acc.max(r.abs()));
    let s2 = sigma * sigma;
    let (a, c) = (m.a, m.c);
    let stage = |x: f64, u: f64| 0.5 * ((x - c) * (x - c) + a * u * u);
    let mut h = 1.0;
    let mut total = 0.5 * (path.x[N - 1] - c) * (path.x[N - 1] - c);
    for k in (0..N).rev() {
        // h is h_{k+1} here, the Hessian at x_{k+1}.
        let xk = if k == 0 { m.x0 } else { path.x[k - 1] };
        total += stage(xk, u[k]) + 0.5 * s2 * h;
        let fx = path.phi[k];
        h = 1.0 + path.p[k] * path.psi[k] + fx * fx * h - (fx * h) * (fx * h) / (h + a);
    }
    (total.is_finite().then_some(total), residual)
}

/// The noise-free N-step cost `sum g(x_k, u_k) + gN(x_N)` of `u` from `x0`.
pub fn deterministic_cost(problem: &Problem, x0: f64, u: &[f64]) -> f64 {
    let mut x = x0;
    let mut total = 0.0;
    for &uk in u {
        total += problem.cost.stage1(x, uk);
        x = problem.plant.f(x, uk);
    }
    total + problem.cost.terminal1(x)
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
        let cost = &problem.cost;
        let m = FALLBACK_GRID;
        // States between x0 and the target, with a margin: the optimum of a
        // quadratic tracking cost does not wander far beyond them.
        let spread = (x0 - cost.c()).abs();
        let lo = x0.min(cost.c()) - 1.0 - 0.5 * spread;
        let hi = x0.max(cost.c()) + 1.0 + 0.5 * spread;
        let h = (hi - lo) / (m - 1) as f64;
        for i in 0..m {
            let y = lo + h * i as f64;
            self.grid[i] = y;
            self.drift[i] = problem.plant.f0(y);
            self.j_next[i] = cost.terminal1(y);
        }
        // Stages N-1 .. 1 over the grid.
        for k in (1..n).rev() {
            for i in 0..m {
                let (xi, fi) = (self.grid[i], self.drift[i]);
                let mut best = f64::INFINITY;
                let mut arg = 0;
                for l in 0..m {
                    let v = cost.stage1(xi, self.grid[l] - fi) + self.j_next[l];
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
            let v = cost.stage1(x0, self.grid[l] - f0) + self.j_next[l];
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

    fn decide(&mut self, x: &[f64]) -> Decision {
        let x = x[0];
        self.solve(x);
        Decision {
            u: Control::scalar(self.u[0]),
            value: self.value,
        }
    }

    fn plan(&self) -> Option<&[f64]> {
        Some(self.controls())
    }

    fn fallbacks(&self) -> Fallbacks {
        let mut f = Fallbacks {
            halved_steps: self.stats.halved_steps,
            global: self.stats.global_fallbacks,
            dp_to_init: 0,
            out_of_range: 0,
            infeasible: 0,
        };
        if let Some(nd) = &self.bounded {
            f.global += nd.fallbacks().global;
        }
        f
    }
}

#[cfg(test)]
// Index loops read like the recurrences and the dense factorisation.
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::problem::{Cost, Plant};

    /// A path at an arbitrary (not stationary) U, with curvature and a
    /// non-trivial gamma, so every term of the recursions is exercised.
    fn sample(plant: Plant, gamma: f64) -> (Problem, [f64; 5], f64) {
        let problem = Problem::new(plant, 0.3, 5, Cost::scalar(1.5, 0.4)).unwrap();
        (problem, [0.3, -0.7, 0.2, 0.9, -0.1], gamma)
    }

    #[test]
    fn the_stage_structured_solve_equals_the_dense_newton_step() {
        for plant in [Plant::sine(), Plant::shifted_sine()] {
            for gamma in [0.0, 0.37, 1.0] {
                let (problem, u, gamma) = sample(plant.clone(), gamma);
                let x0 = -1.3;
                let d0 = problem.plant.f0_derivs(x0);
                let m = Init::model(&problem, d0, gamma, x0);
                let (path, _) = Path::<5>::eval(&m, &u);
                let mut cols = path.jacobian(m.a);
                let mut dense = path.r.map(|r| -r);
                assert!(linalg::solve_fixed(&mut cols, &mut dense));
                let structured = Factor::new(&path, m.a).solve(&path.r);
                for (d, s) in dense.iter().zip(&structured) {
                    assert!(
                        (d - s).abs() < 1e-12 * (1.0 + d.abs()),
                        "{dense:?} vs {structured:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_tangent_is_the_derivative_of_f_along_gamma() {
        for plant in [Plant::sine(), Plant::shifted_sine()] {
            let (problem, u, gamma) = sample(plant, 0.6);
            let x0 = 0.8;
            let d0 = problem.plant.f0_derivs(x0);
            let at = |g: f64| {
                let m = Init::model(&problem, d0, g, x0);
                Path::<5>::eval(&m, &u).0
            };
            let m = Init::model(&problem, d0, gamma, x0);
            let analytic = at(gamma).d_gamma(&m);
            let h = 1e-6;
            let (hi, lo) = (at(gamma + h), at(gamma - h));
            for k in 0..5 {
                let fd = (hi.r[k] - lo.r[k]) / (2.0 * h);
                assert!(
                    (fd - analytic[k]).abs() < 1e-7 * (1.0 + fd.abs()),
                    "k = {k}: {fd} vs {}",
                    analytic[k]
                );
            }
        }
    }

    #[test]
    fn positive_pivots_mean_a_positive_definite_hessian() {
        // Random U and gamma on the sine plant, far enough from the target
        // that the Hessian is indefinite at some of them; the pivots' verdict
        // must be Cholesky's on the dense Jacobian.
        let (problem, _, _) = sample(Plant::sine(), 0.0);
        let mut seed = 0x2545_f491_4f6c_dd1d_u64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let (mut definite, mut indefinite) = (0, 0);
        for _ in 0..400 {
            let x0 = 6.0 * next() - 3.0;
            let gamma = next();
            let u = [0.0; 5].map(|_: f64| 6.0 * next() - 3.0);
            let d0 = problem.plant.f0_derivs(x0);
            let m = Init::model(&problem, d0, gamma, x0);
            let (path, _) = Path::<5>::eval(&m, &u);
            let pivots_positive = Factor::new(&path, m.a).min_pivot() > 0.0;
            let cols = path.jacobian(m.a);
            let mut chol_ok = true;
            let mut l = [[0.0; 5]; 5];
            for i in 0..5 {
                for j in 0..=i {
                    let mut s = cols[j][i];
                    for k in 0..j {
                        s -= l[i][k] * l[j][k];
                    }
                    if i == j {
                        chol_ok &= s > 0.0;
                        l[i][i] = s.max(1e-300).sqrt();
                    } else {
                        l[i][j] = s / l[j][j];
                    }
                }
            }
            assert_eq!(
                pivots_positive, chol_ok,
                "x0 = {x0}, gamma = {gamma}, u = {u:?}"
            );
            if chol_ok {
                definite += 1;
            } else {
                indefinite += 1;
            }
        }
        assert!(
            definite > 20 && indefinite > 20,
            "{definite} / {indefinite}"
        );
    }
}
