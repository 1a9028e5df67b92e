//! `saa` in n dimensions: sample-average (scenario) MPC (docs/ALGORITHMS.md#saa).
//!
//! K noise sequences are drawn once, when the controller is built, from the
//! scalar `saa`'s own stream ([`crate::controller::modern::standard_samples`]:
//! antithetic pairs, a zero sequence for odd K), n standard normal numbers
//! per stage, scaled by Sigma's factor (`w = L z`). One open-loop control
//! sequence U (N m numbers) minimises the sample mean of the N-step cost.
//!
//! Newton's method with the exact Hessian of the reduced objective: per
//! sample, the costates `lambda_N = gN_x`, `lambda_k = g_x + A_k' lambda_{k+1}`
//! give the gradient `g_u + B_k' lambda_{k+1}`, and with the sensitivities
//! `S_k = dx_k/dU` (`S_{k+1} = A_k S_k + B_k E_k`, E_k picking u_k) the
//! Hessian is `sum_k T_k' M_k T_k + S_N' gN'' S_N`, `T_k = [S_k; E_k]`, `M_k =
//! g'' + sum_i lambda_{k+1,i} f_i''` (the second-order adjoint). A dense
//! modified Cholesky solve as in the scalar `saa`, whose line search it
//! shares.

// Index loops over samples, stages and entries read like the recursions.
#![allow(clippy::needless_range_loop)]

use super::constrained::{
    minimise_constrained, Constrained, SaaChance, SoftFallback, StateTerms, Use,
};
use super::init::InitNd;
use super::stages::{cost_derivs, terminal_cost_derivs};
use crate::controller::modern::{standard_samples, ControllerOptions, MAX_SAMPLES};
use crate::controller::newton::{ActiveSet, LineSearch, NewtonStats, Surrogate, MAX_NEWTON};
use crate::controller::starts::Start;
use crate::controller::{Controller, Decision, Fallbacks};
use crate::math::dense::{cholesky_solve, modified_cholesky};
use crate::problem::Problem;
use crate::vector::{Control, MAX_STATES};

/// `saa` for a plant in n dimensions.
#[derive(Clone, Debug)]
pub struct SaaNd {
    problem: Problem,
    init: InitNd,
    samples: usize,
    /// The noise, `w[(s * N + k) * n + i]`.
    w: Vec<f64>,
    x0: Vec<f64>,
    /// States `x[(s * (N + 1) + k) * n + i]`, current and trial.
    x: Vec<f64>,
    xt: Vec<f64>,
    u: Vec<f64>,
    ut: Vec<f64>,
    du: Vec<f64>,
    grad: Vec<f64>,
    hess: Vec<f64>,
    chol: Vec<f64>,
    work: Work,
    stats: NewtonStats,
    starts: Vec<Start>,
    best_u: Vec<f64>,
    /// The controls' box and the entries a projected Newton iteration holds
    /// on their bound, and the Hessian with their rows and columns taken out
    /// (docs/ALGORITHMS.md#bounds-on-the-controls).
    active: ActiveSet,
    reduced: Vec<f64>,
    /// The state constraints at every sample's states after the first (the
    /// scenario approach), slot `s (N + 1) + k`.
    terms: Option<StateTerms>,
    /// Or the chance constraints as a smooth CVaR per stage.
    cvar: Option<Cvar>,
}

/// The smooth CVaR form of saa's chance constraints: per stage `k >= 1` and
/// constraint `c`, `g = min_t t + mean_s softplus_beta(h(x_s,k) - t) /
/// epsilon <= 0`, an upper bound on the samples' `CVaR_epsilon(h(x_k))`
/// (the softplus lies above max(0, .), by at most ln 2 / beta), so `g <= 0`
/// implies the CVaR's, and with it `P[h > 0] <= epsilon`, over the samples.
/// `t` is eliminated exactly at every point (the root of `mean_s
/// logistic(beta (h_s - t)) = epsilon`), so `g` is a smooth function of the
/// controls; its Hessian carries the elimination's Schur complement.
/// `beta` is 50 over the samples' spread of `h` at the start of a solve.
#[derive(Clone, Debug)]
struct Cvar {
    terms: StateTerms,
    /// Per (stage, constraint): `t`, `beta`, and at the current point the
    /// envelope's slope and curvature in `g`.
    t: Vec<f64>,
    beta: Vec<f64>,
    d1: Vec<f64>,
    d2: Vec<f64>,
    /// Per (stage, constraint): `dg/dU` and `d2G/dU dt` (N m entries
    /// each), and `d2G/dt2`.
    v: Vec<f64>,
    w: Vec<f64>,
    gtt: Vec<f64>,
    rounds: usize,
    samples: usize,
    /// One sample's `dg/dx` and `d2G/dx dt` per (stage, constraint), n
    /// each, and the samples' h at one stage.
    gw: Vec<f64>,
    gw2: Vec<f64>,
    hs: Vec<f64>,
}

/// `softplus_beta(x) = ln(1 + exp(beta x)) / beta` and its slope, the logistic.
#[inline]
fn softplus(beta: f64, x: f64) -> (f64, f64) {
    let z = beta * x;
    let value = if z > 30.0 {
        x + (-z).exp() / beta
    } else {
        z.exp().ln_1p() / beta
    };
    (value, 1.0 / (1.0 + (-z).exp()))
}

/// Adds one sample's `dg/dU = S_k' dg/dx` at stage `k` to `cv.v` for every
/// constraint (`s` the sample's sensitivities `S_k`, n x p).
fn cvar_gradient(cv: &mut Cvar, s: &[f64], k: usize, nc: usize, n: usize, p: usize) {
    for c in 0..nc {
        let at = k * nc + c;
        if cv.d1[at] == 0.0 && cv.d2[at] == 0.0 {
            continue;
        }
        for col in 0..p {
            let (mut sv, mut sw) = (0.0, 0.0);
            for i in 0..n {
                sv += s[i * p + col] * cv.gw[at * n + i];
                sw += s[i * p + col] * cv.gw2[at * n + i];
            }
            cv.v[at * p + col] += sv;
            cv.w[at * p + col] += sw;
        }
    }
}

impl Cvar {
    /// One sample's part of the CVaR terms at stage `k`, state `x`: the
    /// envelope's slope times `dg/dx` into `grad[..n]` and its Hessian
    /// (without the samples' cross terms, added by the caller) into `hess`
    /// (row stride `stride`), both times the sample count (the caller scales
    /// the sample mean); `dg/dx / K` and `d2G/dx dt / K` kept for the cross
    /// terms.
    fn sample_derivs(
        &mut self,
        problem: &Problem,
        k: usize,
        x: &[f64],
        grad: &mut [f64],
        hess: &mut [f64],
        stride: usize,
    ) {
        let n = problem.states();
        let nc = problem.constraints.len();
        let (mut g, mut hh) = ([0.0; MAX_STATES], [0.0; MAX_STATES * MAX_STATES]);
        for (c, con) in problem.constraints.iter().enumerate() {
            let at = k * nc + c;
            if !self.terms.is_used(c) || (self.d1[at] == 0.0 && self.d2[at] == 0.0) {
                self.gw[at * n..(at + 1) * n]
                    .iter_mut()
                    .for_each(|v| *v = 0.0);
                self.gw2[at * n..(at + 1) * n]
                    .iter_mut()
                    .for_each(|v| *v = 0.0);
                continue;
            }
            let h = con.derivs(x, &mut g[..n], &mut hh[..n * n]);
            let beta = self.beta[at];
            let (_, sig) = softplus(beta, h - self.t[at]);
            // dg/dx_s = sig grad h / (eps K); the objective's sample mean scales by 1/K.
            let a = sig / con.epsilon;
            let curv = beta * sig * (1.0 - sig) / con.epsilon;
            let d1 = self.d1[at];
            let ks = self.samples as f64;
            self.gtt[at] += curv / ks;
            for i in 0..n {
                grad[i] += d1 * a * g[i];
                self.gw[at * n + i] = a * g[i] / ks;
                self.gw2[at * n + i] = curv * g[i] / ks;
                for j in 0..n {
                    hess[i * stride + j] += d1 * (a * hh[i * n + j] + curv * g[i] * g[j]);
                }
            }
        }
    }
}

/// Per-sample temporaries of the derivatives.
#[derive(Clone, Debug)]
struct Work {
    jac: Vec<f64>,
    fh: Vec<f64>,
    cg: Vec<f64>,
    ch: Vec<f64>,
    lam: Vec<f64>,
    f: Vec<f64>,
    tg: Vec<f64>,
    th: Vec<f64>,
    /// `T_k` (d x p) and `M_k T_k` (d x p), `S` (n x p).
    t: Vec<f64>,
    mt: Vec<f64>,
    s: Vec<f64>,
    m: Vec<f64>,
}

impl SaaNd {
    /// The controller with `options.saa_samples` noise sequences; every buffer
    /// allocated here.
    pub fn new(problem: &Problem, options: &ControllerOptions) -> SaaNd {
        let (n, m, horizon) = (problem.states(), problem.controls(), problem.horizon);
        let d = n + m;
        let p = horizon * m;
        let k = options.saa_samples.max(1);
        let z = standard_samples(k, horizon * n);
        let mut w = vec![0.0; k * horizon * n];
        for (zs, ws) in z.chunks_exact(n).zip(w.chunks_exact_mut(n)) {
            problem.noise.scale(zs, ws);
        }
        SaaNd {
            problem: problem.clone(),
            init: InitNd::new(problem),
            samples: k,
            w,
            x0: vec![0.0; n],
            x: vec![0.0; k * (horizon + 1) * n],
            xt: vec![0.0; k * (horizon + 1) * n],
            u: vec![0.0; p],
            ut: vec![0.0; p],
            du: vec![0.0; p],
            grad: vec![0.0; p],
            hess: vec![0.0; p * p],
            chol: vec![0.0; p * p],
            work: Work {
                jac: vec![0.0; horizon * n * d],
                fh: vec![0.0; horizon * n * d * d],
                cg: vec![0.0; horizon * d],
                ch: vec![0.0; horizon * d * d],
                lam: vec![0.0; (horizon + 1) * n],
                f: vec![0.0; n],
                tg: vec![0.0; n],
                th: vec![0.0; n * n],
                t: vec![0.0; d * p],
                mt: vec![0.0; d * p],
                s: vec![0.0; n * p],
                m: vec![0.0; d * d],
            },
            stats: NewtonStats::default(),
            starts: options.starts.list(),
            best_u: vec![0.0; p],
            active: ActiveSet::new(&problem.bounds, p),
            reduced: if problem.is_bounded() {
                vec![0.0; p * p]
            } else {
                Vec::new()
            },
            terms: match options.saa_chance {
                SaaChance::Scenario => StateTerms::new(problem, Use::Chance, k * (horizon + 1)),
                SaaChance::Cvar => None,
            },
            cvar: match options.saa_chance {
                SaaChance::Scenario => None,
                SaaChance::Cvar => {
                    StateTerms::new(problem, Use::Chance, horizon + 1).map(|terms| {
                        let slots = (horizon + 1) * problem.constraints.len();
                        Cvar {
                            terms,
                            t: vec![0.0; slots],
                            beta: vec![1.0; slots],
                            d1: vec![0.0; slots],
                            d2: vec![0.0; slots],
                            v: vec![0.0; slots * p],
                            w: vec![0.0; slots * p],
                            gtt: vec![0.0; slots],
                            rounds: 0,
                            samples: k,
                            gw: vec![0.0; slots * n],
                            gw2: vec![0.0; slots * n],
                            hs: vec![0.0; k],
                        }
                    })
                }
            },
        }
    }

    /// Work and fallback counters since construction.
    pub fn stats(&self) -> NewtonStats {
        self.stats
    }

    /// The sample-mean cost of controls `u`, every sample's states into `x`.
    fn forward(&self, u: &[f64], x: &mut [f64]) -> f64 {
        let (n, m, horizon) = (
            self.problem.states(),
            self.problem.controls(),
            self.problem.horizon,
        );
        let cost = &self.problem.cost;
        let mut total = 0.0;
        let mut f = [0.0; crate::vector::MAX_STATES];
        for s in 0..self.samples {
            let base = s * (horizon + 1) * n;
            x[base..base + n].copy_from_slice(&self.x0);
            let mut j = 0.0;
            for k in 0..horizon {
                let xk = &x[base + k * n..base + (k + 1) * n];
                let uk = &u[k * m..(k + 1) * m];
                j += cost.stage(xk, uk);
                if let (Some(t), true) = (&self.terms, k > 0) {
                    j += t.value(s * (horizon + 1) + k, xk);
                }
                self.problem.plant.step(xk, uk, &mut f[..n]);
                let wk = &self.w[(s * horizon + k) * n..(s * horizon + k + 1) * n];
                for i in 0..n {
                    x[base + (k + 1) * n + i] = f[i] + wk[i];
                }
            }
            let xn = &x[base + horizon * n..base + (horizon + 1) * n];
            j += cost.terminal(xn);
            if let Some(t) = &self.terms {
                j += t.value(s * (horizon + 1) + horizon, xn);
            }
            total += j;
        }
        let mut total = total / self.samples as f64;
        if let Some(cv) = &self.cvar {
            for k in 1..=horizon {
                for c in 0..self.problem.constraints.len() {
                    if cv.terms.is_used(c) {
                        let g = self.cvar_value(cv, x, k, c);
                        total += cv.terms.envelope(k, c, g).0;
                    }
                }
            }
        }
        total
    }

    /// saa's CVaR constraint `g` of stage `k` and constraint `c` at the
    /// samples' states `x`.
    fn cvar_value(&self, cv: &Cvar, x: &[f64], k: usize, c: usize) -> f64 {
        self.cvar_at(cv, x, k, c).0
    }

    /// saa's smooth CVaR `g = min_t G(t)`, `G(t) = t + mean_s
    /// softplus_beta(h_s - t) / epsilon`, of stage `k` and constraint `c` at
    /// the samples' states `x`, with its minimiser `t`: the root of `mean_s
    /// logistic(beta (h_s - t)) = epsilon`, by bisection (the mean falls
    /// from 1 to 0 in t).
    fn cvar_at(&self, cv: &Cvar, x: &[f64], k: usize, c: usize) -> (f64, f64) {
        let (n, horizon, ks) = (self.problem.states(), self.problem.horizon, self.samples);
        let con = self.problem.constraints.iter().nth(c).expect("constraint");
        let beta = cv.beta[k * self.problem.constraints.len() + c];
        let mut hs = [0.0; MAX_SAMPLES];
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for s in 0..ks {
            let i = (s * (horizon + 1) + k) * n;
            let h = con.h(&x[i..i + n]);
            hs[s] = h;
            lo = lo.min(h);
            hi = hi.max(h);
        }
        if !(lo.is_finite() && hi.is_finite()) {
            return (f64::NAN, f64::NAN);
        }
        let eps = con.epsilon;
        let (mut a, mut b) = (lo - 40.0 / beta, hi + 40.0 / beta);
        for _ in 0..100 {
            let t = 0.5 * (a + b);
            let mean: f64 = hs[..ks]
                .iter()
                .map(|h| softplus(beta, h - t).1)
                .sum::<f64>()
                / ks as f64;
            if mean > eps {
                a = t;
            } else {
                b = t;
            }
            if b - a <= 1e-15 * (1.0 + t.abs()) {
                break;
            }
        }
        let t = 0.5 * (a + b);
        let sum: f64 = hs[..ks].iter().map(|h| softplus(beta, h - t).0).sum();
        (t + sum / (ks as f64 * eps), t)
    }

    /// The CVaR's smoothing `beta` from the current states: 50 over each
    /// stage's samples' spread of `h`.
    fn cvar_smoothing(&mut self) {
        let (n, horizon, k_s) = (self.problem.states(), self.problem.horizon, self.samples);
        let nc = self.problem.constraints.len();
        let Some(cv) = self.cvar.as_mut() else {
            return;
        };
        for (c, con) in self.problem.constraints.iter().enumerate() {
            for k in 1..=horizon {
                for s in 0..k_s {
                    let i = (s * (horizon + 1) + k) * n;
                    cv.hs[s] = con.h(&self.x[i..i + n]);
                }
                let (lo, hi) = cv
                    .hs
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &h| {
                        (a.min(h), b.max(h))
                    });
                let spread = hi - lo;
                cv.beta[k * nc + c] = if spread.is_finite() {
                    50.0 / spread.max(1e-9 * (1.0 + hi.abs()))
                } else {
                    1.0
                };
            }
        }
    }

    /// The gradient and Hessian of the sample mean at the current point.
    fn derivatives(&mut self) {
        let (n, m, horizon) = (
            self.problem.states(),
            self.problem.controls(),
            self.problem.horizon,
        );
        let d = n + m;
        let p = horizon * m;
        let scale = 1.0 / self.samples as f64;
        for v in self.grad.iter_mut().chain(self.hess.iter_mut()) {
            *v = 0.0;
        }
        let nc = self.problem.constraints.len();
        if let Some(mut cv) = self.cvar.take() {
            for k in 1..=horizon {
                for c in 0..nc {
                    let at = k * nc + c;
                    (cv.d1[at], cv.d2[at]) = if cv.terms.is_used(c) {
                        let (g, t) = self.cvar_at(&cv, &self.x, k, c);
                        cv.t[at] = t;
                        let (_, d1, d2) = cv.terms.envelope(k, c, g);
                        (d1, d2)
                    } else {
                        (0.0, 0.0)
                    };
                    cv.gtt[at] = 0.0;
                }
            }
            cv.v.iter_mut().for_each(|v| *v = 0.0);
            cv.w.iter_mut().for_each(|v| *v = 0.0);
            self.cvar = Some(cv);
        }
        let wk = &mut self.work;
        for s in 0..self.samples {
            let base = s * (horizon + 1) * n;
            for k in 0..horizon {
                let xk = &self.x[base + k * n..base + (k + 1) * n];
                let uk = &self.u[k * m..(k + 1) * m];
                self.problem.plant.derivs(
                    xk,
                    uk,
                    &mut wk.f,
                    &mut wk.jac[k * n * d..(k + 1) * n * d],
                    &mut wk.fh[k * n * d * d..(k + 1) * n * d * d],
                );
                cost_derivs(
                    &self.problem.cost,
                    xk,
                    uk,
                    &mut wk.cg[k * d..(k + 1) * d],
                    &mut wk.ch[k * d * d..(k + 1) * d * d],
                );
                if let (Some(t), true) = (&self.terms, k > 0) {
                    t.add_derivs(
                        s * (horizon + 1) + k,
                        xk,
                        &mut wk.cg[k * d..(k + 1) * d],
                        &mut wk.ch[k * d * d..(k + 1) * d * d],
                        d,
                    );
                }
                if let (Some(cv), true) = (self.cvar.as_mut(), k > 0) {
                    cv.sample_derivs(
                        &self.problem,
                        k,
                        xk,
                        &mut wk.cg[k * d..(k + 1) * d],
                        &mut wk.ch[k * d * d..(k + 1) * d * d],
                        d,
                    );
                }
            }
            let xn = &self.x[base + horizon * n..base + (horizon + 1) * n];
            terminal_cost_derivs(&self.problem.cost, xn, &mut wk.tg, &mut wk.th);
            if let Some(t) = &self.terms {
                t.add_derivs(s * (horizon + 1) + horizon, xn, &mut wk.tg, &mut wk.th, n);
            }
            if let Some(cv) = self.cvar.as_mut() {
                cv.sample_derivs(&self.problem, horizon, xn, &mut wk.tg, &mut wk.th, n);
            }
            wk.lam[horizon * n..(horizon + 1) * n].copy_from_slice(&wk.tg);
            for k in (0..horizon).rev() {
                let jac = &wk.jac[k * n * d..(k + 1) * n * d];
                for a in 0..d {
                    let mut v = wk.cg[k * d + a];
                    for i in 0..n {
                        v += jac[i * d + a] * wk.lam[(k + 1) * n + i];
                    }
                    if a < n {
                        wk.lam[k * n + a] = v;
                    } else {
                        self.grad[k * m + a - n] += scale * v;
                    }
                }
            }
            // Sensitivities forward, the Hessian's terms stage by stage.
            for v in wk.s.iter_mut() {
                *v = 0.0;
            }
            for k in 0..horizon {
                if let (Some(cv), true) = (self.cvar.as_mut(), k > 0) {
                    cvar_gradient(cv, &wk.s, k, nc, n, p);
                }
                // T = [S; E_k]
                for v in wk.t.iter_mut() {
                    *v = 0.0;
                }
                wk.t[..n * p].copy_from_slice(&wk.s);
                for j in 0..m {
                    wk.t[(n + j) * p + k * m + j] = 1.0;
                }
                let hess = &wk.fh[k * n * d * d..(k + 1) * n * d * d];
                for a in 0..d * d {
                    let mut v = wk.ch[k * d * d + a];
                    for i in 0..n {
                        v += wk.lam[(k + 1) * n + i] * hess[i * d * d + a];
                    }
                    wk.m[a] = v;
                }
                let cols = (k + 1) * m;
                for a in 0..d {
                    for c in 0..cols {
                        let mut v = 0.0;
                        for b in 0..d {
                            v += wk.m[a * d + b] * wk.t[b * p + c];
                        }
                        wk.mt[a * p + c] = v;
                    }
                }
                for r in 0..cols {
                    for c in 0..cols {
                        let mut v = 0.0;
                        for a in 0..d {
                            v += wk.t[a * p + r] * wk.mt[a * p + c];
                        }
                        self.hess[r * p + c] += scale * v;
                    }
                }
                let jac = &wk.jac[k * n * d..(k + 1) * n * d];
                for i in 0..n {
                    for c in 0..cols {
                        let mut v = 0.0;
                        for b in 0..d {
                            v += jac[i * d + b] * wk.t[b * p + c];
                        }
                        wk.s[i * p + c] = v;
                    }
                }
            }
            for r in 0..p {
                for c in 0..p {
                    let mut v = 0.0;
                    for i in 0..n {
                        for j in 0..n {
                            v += wk.s[i * p + r] * wk.th[i * n + j] * wk.s[j * p + c];
                        }
                    }
                    self.hess[r * p + c] += scale * v;
                }
            }
            if let Some(cv) = self.cvar.as_mut() {
                cvar_gradient(cv, &wk.s, horizon, nc, n, p);
            }
        }
        if let Some(cv) = &self.cvar {
            // The samples' cross terms: the envelope's curvature d2 (dg/dU)
            // (dg/dU)', and t's elimination, -d1 (d2G/dU dt)(d2G/dU dt)' / G_tt.
            for at in 0..cv.d2.len() {
                let (d1, d2) = (cv.d1[at], cv.d2[at]);
                if d1 == 0.0 && d2 == 0.0 {
                    continue;
                }
                let v = &cv.v[at * p..(at + 1) * p];
                let w = &cv.w[at * p..(at + 1) * p];
                let schur = if cv.gtt[at] > 0.0 {
                    d1 / cv.gtt[at]
                } else {
                    0.0
                };
                for r in 0..p {
                    for c in 0..p {
                        self.hess[r * p + c] += d2 * v[r] * v[c] - schur * w[r] * w[c];
                    }
                }
            }
        }
        for r in 0..p {
            for c in 0..r {
                let v = 0.5 * (self.hess[r * p + c] + self.hess[c * p + r]);
                self.hess[r * p + c] = v;
                self.hess[c * p + r] = v;
            }
        }
    }

    /// The smallest of R's diagonal: the floor of a modified pivot.
    fn floor(&self) -> f64 {
        let (m, r) = (self.problem.controls(), self.problem.cost.r());
        (0..m).map(|i| r[i * m + i]).fold(f64::INFINITY, f64::min)
    }
}

impl SaaNd {
    /// The Hessian to factor: the full one, or with the held entries' rows
    /// and columns replaced by R's diagonal.
    fn hessian(&mut self) -> &[f64] {
        if !self.active.is_bounded() {
            return &self.hess;
        }
        let p = self.u.len();
        let (m, r) = (self.problem.controls(), self.problem.cost.r());
        self.reduced.copy_from_slice(&self.hess);
        for k in (0..p).filter(|&k| self.active.is_held(k)) {
            for j in 0..p {
                self.reduced[k * p + j] = 0.0;
                self.reduced[j * p + k] = 0.0;
            }
            self.reduced[k * p + k] = r[(k % m) * m + k % m];
        }
        &self.reduced
    }

    /// The modified-Cholesky Newton step into `du` (held entries zero) and
    /// whether a pivot was modified; `None` where the factor is not finite.
    fn newton_step(&mut self) -> Option<usize> {
        let p = self.u.len();
        let floor = self.floor();
        let mut chol = std::mem::take(&mut self.chol);
        let modified = modified_cholesky(self.hessian(), floor, p, &mut chol);
        self.chol = chol;
        let modified = modified?;
        for i in 0..p {
            self.du[i] = if self.active.is_held(i) {
                0.0
            } else {
                -self.grad[i]
            };
        }
        cholesky_solve(&self.chol, p, &mut self.du);
        Some(modified)
    }
}

impl Surrogate for SaaNd {
    fn start(&mut self) -> f64 {
        self.active.project(&mut self.u);
        let mut x = std::mem::take(&mut self.x);
        let j = self.forward(&self.u, &mut x);
        self.x = x;
        j
    }

    fn gradient(&mut self) -> f64 {
        self.derivatives();
        self.active.residual(&self.u, &self.grad)
    }

    fn is_minimum(&mut self) -> bool {
        let p = self.u.len();
        let floor = self.floor();
        let mut chol = std::mem::take(&mut self.chol);
        let pd = modified_cholesky(self.hessian(), floor, p, &mut chol) == Some(0);
        self.chol = chol;
        pd
    }

    fn direction(&mut self, _mu: &mut f64, stats: &mut NewtonStats) -> Option<f64> {
        let p = self.u.len();
        let mut modified = self.newton_step()?;
        if self.active.is_bounded() {
            for _ in 0..p {
                if !self.active.hold_leaving(&self.u, &self.du) {
                    break;
                }
                modified = self.newton_step()?;
            }
        }
        if modified > 0 {
            stats.shifted += 1;
        }
        Some((0..p).map(|i| self.grad[i] * self.du[i]).sum())
    }

    fn steepest(&mut self) -> f64 {
        let (m, r) = (self.problem.controls(), self.problem.cost.r());
        for i in 0..self.u.len() {
            let j = i % m;
            self.du[i] = -self.grad[i] / r[j * m + j];
            if self.active.blocks(i, self.u[i], self.du[i]) {
                self.du[i] = 0.0;
            }
        }
        (0..self.u.len()).map(|i| self.grad[i] * self.du[i]).sum()
    }

    fn trial(&mut self, t: f64) -> f64 {
        for i in 0..self.u.len() {
            self.ut[i] = self.u[i] + t * self.du[i];
        }
        self.active.project(&mut self.ut);
        let mut xt = std::mem::take(&mut self.xt);
        let j = self.forward(&self.ut, &mut xt);
        self.xt = xt;
        j
    }

    fn accept(&mut self) {
        std::mem::swap(&mut self.u, &mut self.ut);
        std::mem::swap(&mut self.x, &mut self.xt);
    }
}

impl Constrained for SaaNd {
    fn terms(&mut self) -> Option<&mut StateTerms> {
        match self.cvar.as_mut() {
            Some(cv) => Some(&mut cv.terms),
            None => self.terms.as_mut(),
        }
    }

    fn begin(&mut self) {
        if let Some(cv) = self.cvar.as_mut() {
            cv.rounds = 0;
        }
    }

    fn update_terms(&mut self) -> f64 {
        if self.cvar.is_some() {
            if self.cvar.as_ref().is_some_and(|cv| cv.rounds == 0) {
                self.cvar_smoothing();
            }
            let horizon = self.problem.horizon;
            let nc = self.problem.constraints.len();
            let mut cv = self.cvar.take().expect("cvar");
            let mut r = 0.0_f64;
            for k in 1..=horizon {
                for c in 0..nc {
                    if cv.terms.is_used(c) {
                        let g = self.cvar_value(&cv, &self.x, k, c);
                        r = r.max(cv.terms.update_with(k, c, g));
                    }
                }
            }
            self.cvar = Some(cv);
            self.cvar.as_mut().expect("cvar").rounds += 1;
            return r;
        }
        let (n, horizon) = (self.problem.states(), self.problem.horizon);
        let Some(t) = self.terms.as_mut() else {
            return 0.0;
        };
        let mut r = 0.0_f64;
        for s in 0..self.samples {
            for k in 1..=horizon {
                let slot = s * (horizon + 1) + k;
                r = r.max(t.update(slot, &self.x[slot * n..(slot + 1) * n]));
            }
        }
        r
    }
}

impl SoftFallback for SaaNd {
    fn state_terms(&mut self) -> Option<&mut StateTerms> {
        self.terms()
    }

    fn count_infeasible(&mut self) {
        self.stats.infeasible += 1;
    }

    /// Newton (in the multiplier loop where there are constraints) from
    /// every start; its controls in `best_u`.
    fn solve_starts(&mut self, _x: &[f64]) -> Option<f64> {
        let m = self.problem.controls();
        let mut best: Option<f64> = None;
        for i in 0..self.starts.len() {
            self.init
                .open_loop_start(self.starts[i], self.problem.cost.u_ref(), &mut self.u);
            let mut stats = self.stats;
            let j = minimise_constrained(self, &mut stats, LineSearch::Interpolating, MAX_NEWTON);
            self.stats = stats;
            if let Some(j) = j {
                if self.u[..m].iter().all(|u| u.is_finite()) && best.is_none_or(|b| j < b) {
                    best = Some(j);
                    self.best_u.copy_from_slice(&self.u);
                }
            }
        }
        best
    }
}

impl Controller for SaaNd {
    fn name(&self) -> &'static str {
        "saa"
    }

    fn problem(&self) -> &Problem {
        &self.problem
    }

    fn decide(&mut self, x: &[f64]) -> Decision {
        let m = self.problem.controls();
        self.stats.calls += 1;
        self.init.solve(x);
        self.x0.copy_from_slice(x);
        let best = self.solve_or_soften(x);
        if best.is_some() {
            self.u.copy_from_slice(&self.best_u);
        }
        match best {
            Some(j) => Decision {
                u: Control::from_slice(&self.u[..m]),
                value: Some(j),
            },
            None => {
                self.stats.fallbacks += 1;
                self.u.copy_from_slice(self.init.controls());
                // The objective of init's plan itself: without the failed
                // loop's multipliers, with the soft constraints' exact penalty.
                let (terms, cvar) = (self.terms.take(), self.cvar.take());
                let mut j = self.start();
                if let Some(t) = &terms {
                    let (n, horizon) = (self.problem.states(), self.problem.horizon);
                    let mut pen = 0.0;
                    for s in 0..self.samples {
                        for k in 1..=horizon {
                            let slot = s * (horizon + 1) + k;
                            pen += t.exact_value(slot, &self.x[slot * n..(slot + 1) * n]);
                        }
                    }
                    j += pen / self.samples as f64;
                }
                (self.terms, self.cvar) = (terms, cvar);
                Decision {
                    u: Control::from_slice(&self.u[..m]),
                    value: j.is_finite().then_some(j),
                }
            }
        }
    }

    fn plan(&self) -> Option<&[f64]> {
        Some(self.init.controls())
    }

    fn solution(&self) -> Option<&[f64]> {
        Some(&self.u)
    }

    fn fallbacks(&self) -> Fallbacks {
        let mut f = self.init.fallbacks();
        f.dp_to_init = self.stats.fallbacks;
        f.infeasible = self.stats.infeasible;
        f
    }
}
