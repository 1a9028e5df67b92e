//! `moments`: open-loop stochastic MPC by moment propagation with the
//! unscented transform, as in GRAMPC-S (docs/ALGORITHMS.md#moments).
//!
//! The mean `m_k` and variance `v_k` of `x_k` under an open-loop control
//! sequence: `m_0 = x` (measured), `v_0 = 0`; each step takes the sigma points
//! `m_k, m_k +- sqrt(3 v_k)` with weights 2/3, 1/6, 1/6 (the thesis' scalar
//! unscented transform, kappa = 2) through f0, and
//! `m_{k+1} = mean + u_k`, `v_{k+1} = variance + sigma^2`. The cost is the
//! expected quadratic cost of a state with these moments,
//! `sum_k 1/2((m_k - c)^2 + v_k + a u_k^2) + 1/2((m_N - c)^2 + v_N)`.
//!
//! Newton's method with the exact Hessian, on the two-dimensional state
//! z = (m, v): the costates `lambda_k = (m_k - c, 1/2) + A_k' lambda_{k+1}`
//! (A_k the Jacobian of the moment map) give the gradient `a u_k +
//! lambda_{k+1,m}`; the Newton step solves the linear-quadratic subproblem
//! with the Lagrangian's Hessian `diag(1, 0) + lambda_{k+1,m} d2(mean) +
//! lambda_{k+1,v} d2(variance)` by a backward Riccati recursion on 2 x 2
//! matrices. For k >= 1, `v_k >= sigma^2 > 0`, so the sigma points are smooth
//! in v; `v_0 = 0` is fixed and the first step needs no state derivatives
//! (`m_1 = f0(x) + u_0`, `v_1 = sigma^2`). The second derivatives need f0''
//! only. A non-positive pivot restarts the recursion with a
//! Levenberg-Marquardt shift, relaxed after each iteration.

// Index loops over nodes and stages read like the recursions they implement;
// negated comparisons are deliberate: a NaN pivot or slope must fail them.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use super::{init_fallbacks, ControllerOptions};
use crate::controller::newton::{
    levenberg, max_abs, minimise, LineSearch, NewtonStats, Surrogate, MAX_NEWTON,
};
use crate::controller::starts::Start;
use crate::controller::{Controller, Decision, Fallbacks, Init};
use crate::problem::{Problem, MAX_HORIZON};
use crate::vector::Control;

/// The unscented weights of the centre and the two outer points.
const W: [f64; 3] = [2.0 / 3.0, 1.0 / 6.0, 1.0 / 6.0];

/// The moments along one control sequence and the moment map's derivatives
/// at every stage: Jacobian rows of the mean and variance in (m, v), and
/// their Hessians (mm, mv, vv).
#[derive(Clone, Copy, Debug)]
struct Path {
    m: [f64; MAX_HORIZON + 1],
    v: [f64; MAX_HORIZON + 1],
    dmean: [[f64; 2]; MAX_HORIZON],
    dvar: [[f64; 2]; MAX_HORIZON],
    hmean: [[f64; 3]; MAX_HORIZON],
    hvar: [[f64; 3]; MAX_HORIZON],
}

impl Path {
    const ZERO: Path = Path {
        m: [0.0; MAX_HORIZON + 1],
        v: [0.0; MAX_HORIZON + 1],
        dmean: [[0.0; 2]; MAX_HORIZON],
        dvar: [[0.0; 2]; MAX_HORIZON],
        hmean: [[0.0; 3]; MAX_HORIZON],
        hvar: [[0.0; 3]; MAX_HORIZON],
    };
}

/// The `moments` controller and its workspace.
#[derive(Clone, Debug)]
pub struct Moments {
    problem: Problem,
    init: Init,
    u: [f64; MAX_HORIZON],
    u_trial: [f64; MAX_HORIZON],
    du: [f64; MAX_HORIZON],
    grad: [f64; MAX_HORIZON],
    path: Path,
    trial: Path,
    lam: [[f64; 2]; MAX_HORIZON + 1],
    kff: [f64; MAX_HORIZON],
    kfb: [[f64; 2]; MAX_HORIZON],
    stats: NewtonStats,
    residual: f64,
    /// The measured state of the solve in hand.
    x0: f64,
    starts: Vec<Start>,
    best_u: [f64; MAX_HORIZON],
}

/// One step of the moment map from (m, v), v > 0 or the first step (v = 0):
/// the next mean and variance without control and noise, and, when `derivs`,
/// their derivatives into `path` at `k`.
fn moment_step(problem: &Problem, m: f64, v: f64, k: usize, path: &mut Path) -> (f64, f64) {
    if v == 0.0 {
        // All three points coincide: the mean is f0(m), the variance zero,
        // and (m, v) are fixed at the first stage, so no derivative is needed.
        let f = problem.plant.f0(m);
        path.dmean[k] = [0.0; 2];
        path.dvar[k] = [0.0; 2];
        path.hmean[k] = [0.0; 3];
        path.hvar[k] = [0.0; 3];
        return (f, 0.0);
    }
    let s = (3.0 * v).sqrt();
    let ys = [m, m + s, m - s];
    // d y / d v and d2 y / d v2 of the three points.
    let yv1 = 1.5 / s;
    let yvv1 = -2.25 / (s * s * s);
    let yv = [0.0, yv1, -yv1];
    let yvv = [0.0, yvv1, -yvv1];
    let mut f = [0.0; 3];
    let mut d1 = [0.0; 3];
    let mut d2 = [0.0; 3];
    for i in 0..3 {
        let (a, b, c) = problem.plant.f0_derivs(ys[i]);
        f[i] = a;
        d1[i] = b;
        d2[i] = c;
    }
    // The two outer points are added first: on an odd plant with c = 0 the
    // problem at -m has them swapped and negated, so the sums are the same
    // bits (negated where odd) and Newton reaches the same minimum.
    let sum3 = |t: [f64; 3]| t[0] + (t[1] + t[2]);
    let mean = sum3([W[0] * f[0], W[1] * f[1], W[2] * f[2]]);
    let mut var = [0.0; 3];
    let mut gm = [[0.0; 2]; 3];
    let mut hm = [[0.0; 3]; 3];
    let mut gv = [[0.0; 2]; 3];
    let mut hv = [[0.0; 3]; 3];
    for i in 0..3 {
        // Gradient and Hessian of f0(y_i(m, v)).
        let g = [d1[i], d1[i] * yv[i]];
        let h = [d2[i], d2[i] * yv[i], d2[i] * yv[i] * yv[i] + d1[i] * yvv[i]];
        let e = f[i] - mean;
        var[i] = W[i] * e * e;
        for t in 0..2 {
            gm[i][t] = W[i] * g[t];
            gv[i][t] = 2.0 * W[i] * e * g[t];
        }
        let gg = [g[0] * g[0], g[0] * g[1], g[1] * g[1]];
        for t in 0..3 {
            hm[i][t] = W[i] * h[t];
            hv[i][t] = 2.0 * W[i] * (gg[t] + e * h[t]);
        }
    }
    let var = sum3(var);
    let gm: [f64; 2] = std::array::from_fn(|t| sum3([gm[0][t], gm[1][t], gm[2][t]]));
    let gv: [f64; 2] = std::array::from_fn(|t| sum3([gv[0][t], gv[1][t], gv[2][t]]));
    let hm: [f64; 3] = std::array::from_fn(|t| sum3([hm[0][t], hm[1][t], hm[2][t]]));
    let mut hv: [f64; 3] = std::array::from_fn(|t| sum3([hv[0][t], hv[1][t], hv[2][t]]));
    // The variance's Hessian: sum 2 w (g g' + e h) - 2 dmean dmean'.
    hv[0] -= 2.0 * gm[0] * gm[0];
    hv[1] -= 2.0 * gm[0] * gm[1];
    hv[2] -= 2.0 * gm[1] * gm[1];
    path.dmean[k] = gm;
    path.dvar[k] = gv;
    path.hmean[k] = hm;
    path.hvar[k] = hv;
    (mean, var)
}

/// The moments for controls `u` from `x0` with the derivatives; returns the cost.
fn forward(problem: &Problem, x0: f64, u: &[f64], path: &mut Path) -> f64 {
    let n = problem.horizon;
    let cost = &problem.cost;
    let s2 = problem.sigma() * problem.sigma();
    path.m[0] = x0;
    path.v[0] = 0.0;
    let mut j = 0.0;
    for k in 0..n {
        let (m, v) = (path.m[k], path.v[k]);
        j += cost.stage1(m, u[k]) + 0.5 * v;
        let (mean, var) = moment_step(problem, m, v, k, path);
        path.m[k + 1] = mean + u[k];
        path.v[k + 1] = var + s2;
    }
    j + cost.terminal1(path.m[n]) + 0.5 * path.v[n]
}

impl Moments {
    /// The controller; it has no options (`options` is accepted for a uniform
    /// factory).
    pub fn new(problem: &Problem, options: &ControllerOptions) -> Moments {
        Moments {
            problem: problem.clone(),
            init: Init::with_continuation(problem, options.init_continuation),
            u: [0.0; MAX_HORIZON],
            u_trial: [0.0; MAX_HORIZON],
            du: [0.0; MAX_HORIZON],
            grad: [0.0; MAX_HORIZON],
            path: Path::ZERO,
            trial: Path::ZERO,
            lam: [[0.0; 2]; MAX_HORIZON + 1],
            kff: [0.0; MAX_HORIZON],
            kfb: [[0.0; 2]; MAX_HORIZON],
            stats: NewtonStats::default(),
            residual: f64::NAN,
            x0: f64::NAN,
            starts: options.starts.list(),
            best_u: [0.0; MAX_HORIZON],
        }
    }

    /// Work and fallback counters since construction.
    pub fn stats(&self) -> NewtonStats {
        self.stats
    }

    /// `max_k |dJ/du_k|` at the last call's solution (NaN before the first call).
    pub fn residual(&self) -> f64 {
        self.residual
    }

    /// The open-loop control sequence of the last call.
    pub fn controls(&self) -> &[f64] {
        &self.u[..self.problem.horizon]
    }

    /// The propagated means and variances `(m_k, v_k)`, k = 0..N, of the last call.
    pub fn moments(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        let n = self.problem.horizon;
        self.path.m[..=n]
            .iter()
            .copied()
            .zip(self.path.v[..=n].iter().copied())
    }

    /// Newton from init's solution; `None` if it does not converge.
    fn newton(&mut self, x0: f64) -> Option<f64> {
        self.x0 = x0;
        let mut stats = self.stats;
        let j = minimise(self, &mut stats, LineSearch::Halving, MAX_NEWTON);
        self.stats = stats;
        j
    }

    /// The backward Riccati recursion of the Newton subproblem with the
    /// Levenberg shift `mu a` on every control; at a pivot that is not
    /// positive, the shift that would lift it to `a`.
    fn riccati(&mut self, mu: f64) -> Result<(), f64> {
        let n = self.problem.horizon;
        let a = self.problem.cost.a();
        let p = &self.path;
        // Value function 1/2 dz' P dz + s' dz of stage k + 1 (P symmetric: pmm, pmv, pvv).
        let mut pm = [1.0, 0.0, 0.0];
        let mut s = self.lam[n];
        for k in (0..n).rev() {
            let quu = a * (1.0 + mu) + pm[0];
            if !(quu > 1e-10 * (a + pm[0].abs())) {
                return Err(-pm[0] / a);
            }
            let qu = a * self.u[k] + s[0];
            self.kff[k] = -qu / quu;
            if k == 0 {
                self.kfb[0] = [0.0; 2];
                break;
            }
            let (am, av) = (p.dmean[k], p.dvar[k]);
            // A = [[am0, am1], [av0, av1]]; P A rows.
            let pa = [
                [pm[0] * am[0] + pm[1] * av[0], pm[0] * am[1] + pm[1] * av[1]],
                [pm[1] * am[0] + pm[2] * av[0], pm[1] * am[1] + pm[2] * av[1]],
            ];
            let quz = pa[0];
            // A' P A (symmetric).
            let apa = [
                am[0] * pa[0][0] + av[0] * pa[1][0],
                am[0] * pa[0][1] + av[0] * pa[1][1],
                am[1] * pa[0][1] + av[1] * pa[1][1],
            ];
            let l = self.lam[k + 1];
            let (hm, hv) = (p.hmean[k], p.hvar[k]);
            let hzz = [
                1.0 + l[0] * hm[0] + l[1] * hv[0],
                l[0] * hm[1] + l[1] * hv[1],
                l[0] * hm[2] + l[1] * hv[2],
            ];
            let qz = [
                p.m[k] - self.problem.cost.c() + am[0] * s[0] + av[0] * s[1],
                0.5 + am[1] * s[0] + av[1] * s[1],
            ];
            self.kfb[k] = [-quz[0] / quu, -quz[1] / quu];
            pm = [
                hzz[0] + apa[0] - quz[0] * quz[0] / quu,
                hzz[1] + apa[1] - quz[0] * quz[1] / quu,
                hzz[2] + apa[2] - quz[1] * quz[1] / quu,
            ];
            s = [qz[0] - quz[0] * qu / quu, qz[1] - quz[1] * qu / quu];
        }
        Ok(())
    }
}

impl Surrogate for Moments {
    fn start(&mut self) -> f64 {
        let n = self.problem.horizon;
        forward(&self.problem, self.x0, &self.u[..n], &mut self.path)
    }

    fn gradient(&mut self) -> f64 {
        let n = self.problem.horizon;
        let a = self.problem.cost.a();
        let c = self.problem.cost.c();
        let p = &self.path;
        self.lam[n] = [p.m[n] - c, 0.5];
        for k in (1..n).rev() {
            let l = self.lam[k + 1];
            self.lam[k] = [
                p.m[k] - c + p.dmean[k][0] * l[0] + p.dvar[k][0] * l[1],
                0.5 + p.dmean[k][1] * l[0] + p.dvar[k][1] * l[1],
            ];
        }
        for k in 0..n {
            self.grad[k] = a * self.u[k] + self.lam[k + 1][0];
        }
        self.residual = max_abs(&self.grad[..n]);
        self.residual
    }

    fn is_minimum(&mut self) -> bool {
        // A minimum only if the unshifted pivots are positive.
        self.riccati(0.0).is_ok()
    }

    fn direction(&mut self, mu: &mut f64, stats: &mut NewtonStats) -> Option<f64> {
        if !levenberg(mu, stats, |mu| self.riccati(mu)) {
            return None;
        }
        let n = self.problem.horizon;
        let p = &self.path;
        let mut slope = 0.0;
        let mut dz = [0.0; 2];
        for k in 0..n {
            let du = self.kff[k] + self.kfb[k][0] * dz[0] + self.kfb[k][1] * dz[1];
            self.du[k] = du;
            slope += self.grad[k] * du;
            let (am, av) = (p.dmean[k], p.dvar[k]);
            dz = [
                am[0] * dz[0] + am[1] * dz[1] + du,
                av[0] * dz[0] + av[1] * dz[1],
            ];
        }
        Some(slope)
    }

    fn steepest(&mut self) -> f64 {
        let n = self.problem.horizon;
        let a = self.problem.cost.a();
        let mut slope = 0.0;
        for k in 0..n {
            self.du[k] = -self.grad[k] / a;
            slope += self.grad[k] * self.du[k];
        }
        slope
    }

    fn trial(&mut self, t: f64) -> f64 {
        let n = self.problem.horizon;
        for k in 0..n {
            self.u_trial[k] = self.u[k] + t * self.du[k];
        }
        forward(&self.problem, self.x0, &self.u_trial[..n], &mut self.trial)
    }

    fn accept(&mut self) {
        std::mem::swap(&mut self.u, &mut self.u_trial);
        std::mem::swap(&mut self.path, &mut self.trial);
    }
}

impl Controller for Moments {
    fn name(&self) -> &'static str {
        "moments"
    }

    fn problem(&self) -> &Problem {
        &self.problem
    }

    fn decide(&mut self, x: &[f64]) -> Decision {
        let x = x[0];
        self.stats.calls += 1;
        let n = self.problem.horizon;
        self.init.solve(x);
        // Newton from every start; the lowest objective at a strict minimum.
        let mut best: Option<(f64, f64)> = None;
        for i in 0..self.starts.len() {
            let mut plan = [0.0; MAX_HORIZON];
            match self.starts[i] {
                Start::Init | Start::Scenarios => plan[..n].copy_from_slice(self.init.controls()),
                Start::Lq => self.init.lq_plan(x, &mut plan),
                Start::Reference => {}
            }
            self.u[..n].copy_from_slice(&plan[..n]);
            if let Some(j) = self.newton(x) {
                if self.u[0].is_finite() && best.is_none_or(|(b, _)| j < b) {
                    best = Some((j, self.residual));
                    self.best_u = self.u;
                }
            }
        }
        if let Some((_, r)) = best {
            self.u = self.best_u;
            self.residual = r;
        }
        match best.map(|(j, _)| j) {
            Some(j) => Decision {
                u: Control::scalar(self.u[0]),
                value: Some(j),
            },
            None => {
                self.stats.fallbacks += 1;
                self.u[..n].copy_from_slice(self.init.controls());
                let j = forward(&self.problem, x, &self.u[..n], &mut self.path);
                Decision {
                    u: Control::scalar(self.u[0]),
                    value: j.is_finite().then_some(j),
                }
            }
        }
    }

    fn plan(&self) -> Option<&[f64]> {
        Some(self.init.controls())
    }

    fn solution(&self) -> Option<&[f64]> {
        Some(self.controls())
    }

    fn fallbacks(&self) -> Fallbacks {
        init_fallbacks(&self.init, self.stats.fallbacks)
    }
}
