//! `saa`: sample-average (scenario) MPC (docs/ALGORITHMS.md#saa).
//!
//! K noise sequences `w^j_0..w^j_{N-1}` are drawn once, when the controller is
//! built, from a stream of its own ([`SEED`]; not the run's noise, so the
//! control is a function of the measured state, the same in every run and on
//! every thread). They come in antithetic pairs `(w, -w)`, and for odd K the
//! last sequence is `w = 0`: the sample mean of the noise is exactly zero at
//! every stage, so on a linear plant certainty equivalence holds exactly.
//! One open-loop control sequence U minimises the sample mean of the N-step
//! cost, `(1/K) sum_j J(U; w^j)`.
//!
//! Newton's method with the exact Hessian. Per sample, the costates
//! `lambda_N = x_N - c`, `lambda_k = x_k - c + f0'(x_k) lambda_{k+1}` give the
//! gradient `a u_k + mean_j lambda^j_{k+1}`, and the Hessian is
//! `a I + mean_j sum_{k=1..N} h^j_k s^j_k s^j_k'`, with the sensitivities
//! `s_k = dx_k/dU` and the curvatures `h_k = 1 + f0''(x_k) lambda_{k+1}`
//! (`h_N = 1`), accumulated in O(N^2) per sample by a backward recursion
//! over the products of f0' (see `derivatives`). A dense Cholesky solve of
//! the N x N system; a pivot that is
//! not positive is replaced by a positive one (a modified Cholesky
//! factorisation), which keeps the step one of descent.

// Index loops over nodes and stages read like the recursions they implement;
// negated comparisons are deliberate: a NaN pivot or slope must fail them.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use crate::vector::Control;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::{init_fallbacks, ControllerOptions};
use crate::controller::newton::{
    max_abs, minimise, LineSearch, NewtonStats, Surrogate, MAX_NEWTON,
};
use crate::controller::starts::Start;
use crate::controller::{Controller, Decision, Fallbacks, Init};
use crate::math::dense::{cholesky_solve, modified_cholesky};
use crate::problem::{Problem, MAX_HORIZON};

/// The seed of `saa`'s own noise stream: a constant of the controller.
pub const SEED: u64 = 0x5AA_5EED;

/// The `saa` controller and its workspace.
#[derive(Clone, Debug)]
pub struct Saa {
    problem: Problem,
    init: Init,
    samples: usize,
    /// The noise, sample-major: `w[j * N + k]`.
    w: Vec<f64>,
    /// States `x[j * (N + 1) + k]` and f0's derivatives `f1, f2[j * N + k]`.
    x: Vec<f64>,
    f1: Vec<f64>,
    f2: Vec<f64>,
    x_trial: Vec<f64>,
    f1_trial: Vec<f64>,
    f2_trial: Vec<f64>,
    u: [f64; MAX_HORIZON],
    u_trial: [f64; MAX_HORIZON],
    du: [f64; MAX_HORIZON],
    grad: [f64; MAX_HORIZON],
    hess: [f64; MAX_HORIZON * MAX_HORIZON],
    chol: [f64; MAX_HORIZON * MAX_HORIZON],
    stats: NewtonStats,
    residual: f64,
    /// The measured state of the solve in hand.
    x0: f64,
    starts: Vec<Start>,
    best_u: [f64; MAX_HORIZON],
}

/// Standard-normal sequences for `samples` x `n`: antithetic pairs, and for
/// odd `samples` a last sequence of zeros. The first pairs are the same for
/// every sample count.
pub fn standard_samples(samples: usize, n: usize) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let mut z = vec![0.0; samples * n];
    for pair in 0..samples / 2 {
        for k in 0..n {
            let v: f64 = StandardNormal.sample(&mut rng);
            z[2 * pair * n + k] = v;
            z[(2 * pair + 1) * n + k] = -v;
        }
    }
    z
}

impl Saa {
    /// The controller with `options.saa_samples` noise sequences; every buffer
    /// is allocated here.
    pub fn new(problem: &Problem, options: &ControllerOptions) -> Saa {
        let n = problem.horizon;
        let k = options.saa_samples.max(1);
        let w = standard_samples(k, n)
            .into_iter()
            .map(|z| problem.sigma() * z)
            .collect();
        Saa {
            problem: problem.clone(),
            init: Init::with_continuation(problem, options.init_continuation),
            samples: k,
            w,
            x: vec![0.0; k * (n + 1)],
            f1: vec![0.0; k * n],
            f2: vec![0.0; k * n],
            x_trial: vec![0.0; k * (n + 1)],
            f1_trial: vec![0.0; k * n],
            f2_trial: vec![0.0; k * n],
            u: [0.0; MAX_HORIZON],
            u_trial: [0.0; MAX_HORIZON],
            du: [0.0; MAX_HORIZON],
            grad: [0.0; MAX_HORIZON],
            hess: [0.0; MAX_HORIZON * MAX_HORIZON],
            chol: [0.0; MAX_HORIZON * MAX_HORIZON],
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

    /// The noise sequences, sample-major (`N` values each).
    pub fn noise(&self) -> &[f64] {
        &self.w
    }

    /// The sample-mean cost of the current trial controls from `x0`, with the
    /// states and derivatives into the trial buffers.
    fn forward_trial(&mut self, x0: f64) -> f64 {
        forward(
            &self.problem,
            &self.w,
            self.samples,
            x0,
            &self.u_trial,
            &mut self.x_trial,
            &mut self.f1_trial,
            &mut self.f2_trial,
        )
    }

    /// Gradient and Hessian at the current controls (states in `x`, `f1`, `f2`).
    fn derivatives(&mut self) {
        let n = self.problem.horizon;
        let a = self.problem.cost.a();
        let inv = 1.0 / self.samples as f64;
        for i in 0..n {
            self.grad[i] = a * self.u[i];
            for l in 0..n {
                self.hess[i * n + l] = if i == l { a } else { 0.0 };
            }
        }
        // The antithetic pairs (samples 2i, 2i + 1) are added as pairs: on an
        // odd plant with c = 0 the problem at -x has the pair's paths swapped
        // and negated, so its sums are the same bits (negated where odd).
        let (mut ga, mut ha) = ([0.0; MAX_HORIZON], [0.0; MAX_HORIZON * MAX_HORIZON]);
        let (mut gb, mut hb) = ([0.0; MAX_HORIZON], [0.0; MAX_HORIZON * MAX_HORIZON]);
        let mut j = 0;
        while j < self.samples {
            self.sample_terms(j, inv, &mut ga, &mut ha);
            let paired = j + 1 < self.samples;
            if paired {
                self.sample_terms(j + 1, inv, &mut gb, &mut hb);
            }
            for i in 0..n {
                self.grad[i] += if paired { ga[i] + gb[i] } else { ga[i] };
                for l in 0..=i {
                    let e = i * n + l;
                    self.hess[e] += if paired { ha[e] + hb[e] } else { ha[e] };
                }
            }
            j += 2;
        }
    }

    /// Sample `j`'s part of the gradient and of the Hessian's lower triangle
    /// (`g`, `h`), both divided by K (`inv`).
    fn sample_terms(&self, j: usize, inv: f64, g: &mut [f64], h: &mut [f64]) {
        let n = self.problem.horizon;
        let c = self.problem.cost.c();
        let x = &self.x[j * (n + 1)..(j + 1) * (n + 1)];
        let f1 = &self.f1[j * n..(j + 1) * n];
        let f2 = &self.f2[j * n..(j + 1) * n];
        let mut lam = [0.0; MAX_HORIZON + 1];
        lam[n] = x[n] - c;
        for k in (1..n).rev() {
            lam[k] = x[k] - c + f1[k] * lam[k + 1];
        }
        for i in 0..n {
            g[i] = inv * lam[i + 1];
        }
        // Entry (i, l), i >= l, of `sum_k h_k s_k s_k'`: `s_k[i] =
        // f0'(x_{i+1}) ... f0'(x_{k-1})` for k > i, so it is
        // `(f0'(x_{l+1}) ... f0'(x_i)) T_i` with `T_i = sum_{k > i} h_k
        // s_k[i]^2 = h_{i+1} + f0'(x_{i+1})^2 T_{i+1}`: O(N^2) per sample
        // instead of O(N^3).
        let mut t = inv; // T_{N-1} = h_N / K
        for i in (0..n).rev() {
            if i + 1 < n {
                let hk = 1.0 + f2[i + 1] * lam[i + 2];
                t = inv * hk + f1[i + 1] * f1[i + 1] * t;
            }
            let mut p = t;
            for l in (0..=i).rev() {
                h[i * n + l] = p;
                p *= f1[l];
            }
        }
    }

    /// Newton from init's solution; `None` if it does not converge.
    fn newton(&mut self, x0: f64) -> Option<f64> {
        self.x0 = x0;
        let mut stats = self.stats;
        let j = minimise(self, &mut stats, LineSearch::Interpolating, MAX_NEWTON);
        self.stats = stats;
        j
    }

    /// Makes the trial controls and states the current ones.
    fn swap_trial(&mut self) {
        std::mem::swap(&mut self.u, &mut self.u_trial);
        std::mem::swap(&mut self.x, &mut self.x_trial);
        std::mem::swap(&mut self.f1, &mut self.f1_trial);
        std::mem::swap(&mut self.f2, &mut self.f2_trial);
    }
}

impl Surrogate for Saa {
    fn start(&mut self) -> f64 {
        let n = self.problem.horizon;
        self.u_trial[..n].copy_from_slice(&self.u[..n]);
        let j = self.forward_trial(self.x0);
        self.swap_trial();
        j
    }

    fn gradient(&mut self) -> f64 {
        self.derivatives();
        self.residual = max_abs(&self.grad[..self.problem.horizon]);
        self.residual
    }

    fn is_minimum(&mut self) -> bool {
        // A minimum only if the Hessian factors without a modified pivot.
        let n = self.problem.horizon;
        let a = self.problem.cost.a();
        modified_cholesky(&self.hess[..n * n], a, n, &mut self.chol[..n * n]) == Some(0)
    }

    fn direction(&mut self, _mu: &mut f64, stats: &mut NewtonStats) -> Option<f64> {
        let n = self.problem.horizon;
        let a = self.problem.cost.a();
        match modified_cholesky(&self.hess[..n * n], a, n, &mut self.chol[..n * n]) {
            Some(modified) => {
                if modified > 0 {
                    stats.shifted += 1;
                }
            }
            None => return None,
        }
        for i in 0..n {
            self.du[i] = -self.grad[i];
        }
        cholesky_solve(&self.chol[..n * n], n, &mut self.du[..n]);
        Some((0..n).map(|i| self.grad[i] * self.du[i]).sum())
    }

    fn steepest(&mut self) -> f64 {
        let n = self.problem.horizon;
        let a = self.problem.cost.a();
        for i in 0..n {
            self.du[i] = -self.grad[i] / a;
        }
        (0..n).map(|i| self.grad[i] * self.du[i]).sum()
    }

    fn trial(&mut self, t: f64) -> f64 {
        for i in 0..self.problem.horizon {
            self.u_trial[i] = self.u[i] + t * self.du[i];
        }
        self.forward_trial(self.x0)
    }

    fn accept(&mut self) {
        self.swap_trial();
    }
}

/// The states of every sample for controls `u` from `x0`, with f0's
/// derivatives; returns the sample-mean cost.
#[allow(clippy::too_many_arguments)]
fn forward(
    problem: &Problem,
    w: &[f64],
    samples: usize,
    x0: f64,
    u: &[f64],
    x: &mut [f64],
    f1: &mut [f64],
    f2: &mut [f64],
) -> f64 {
    let n = problem.horizon;
    let cost = &problem.cost;
    // Stage 0 is the same for every sample.
    let d0 = problem.plant.f0_derivs(x0);
    let g0 = cost.stage1(x0, u[0]);
    let mut total = 0.0;
    let mut pair_first = 0.0;
    for j in 0..samples {
        let xs = &mut x[j * (n + 1)..(j + 1) * (n + 1)];
        let (f1s, f2s) = (&mut f1[j * n..(j + 1) * n], &mut f2[j * n..(j + 1) * n]);
        let ws = &w[j * n..(j + 1) * n];
        xs[0] = x0;
        f1s[0] = d0.1;
        f2s[0] = d0.2;
        let mut xk = d0.0 + u[0] + ws[0];
        let mut jj = g0;
        for k in 1..n {
            xs[k] = xk;
            let (f, d1, d2) = problem.plant.f0_derivs(xk);
            f1s[k] = d1;
            f2s[k] = d2;
            jj += cost.stage1(xk, u[k]);
            xk = f + u[k] + ws[k];
        }
        xs[n] = xk;
        // An antithetic pair's costs are added as a pair (see `derivatives`).
        let sample = jj + cost.terminal1(xk);
        if j % 2 == 0 && j + 1 < samples {
            pair_first = sample;
        } else if j % 2 == 1 {
            total += pair_first + sample;
        } else {
            total += sample;
        }
    }
    total / samples as f64
}

impl Controller for Saa {
    fn name(&self) -> &'static str {
        "saa"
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
                self.u_trial[..n].copy_from_slice(self.init.controls());
                let j = self.forward_trial(x);
                self.swap_trial();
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problem::Plant;

    /// The gradient and the Hessian's lower triangle at `u`.
    fn derivatives_at(s: &mut Saa, x0: f64, u: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let n = s.problem.horizon;
        s.u_trial[..n].copy_from_slice(u);
        s.forward_trial(x0);
        s.swap_trial();
        s.derivatives();
        (s.grad[..n].to_vec(), s.hess[..n * n].to_vec())
    }

    #[test]
    fn derivatives_match_finite_differences() {
        for (plant, sigma, x0) in [
            (Plant::sine(), 0.2, -0.7),
            (Plant::shifted_sine(), 3.0, 4.0),
        ] {
            let problem = Problem::thesis(plant, sigma).unwrap();
            let options = ControllerOptions {
                saa_samples: 7,
                ..Default::default()
            };
            let mut s = Saa::new(&problem, &options);
            let n = problem.horizon;
            let u: Vec<f64> = (0..n).map(|k| 0.3 - 0.17 * k as f64).collect();
            let (g, h) = derivatives_at(&mut s, x0, &u);
            let eps = 1e-5;
            for i in 0..n {
                let (mut up, mut um) = (u.clone(), u.clone());
                up[i] += eps;
                um[i] -= eps;
                let objective = |s: &mut Saa, v: &[f64]| {
                    s.u_trial[..n].copy_from_slice(v);
                    s.forward_trial(x0)
                };
                let fd = (objective(&mut s, &up) - objective(&mut s, &um)) / (2.0 * eps);
                assert!(
                    (fd - g[i]).abs() <= 1e-6 * g[i].abs().max(1.0),
                    "gradient {i}: {} vs finite differences {fd}",
                    g[i]
                );
                let (gp, _) = derivatives_at(&mut s, x0, &up);
                let (gm, _) = derivatives_at(&mut s, x0, &um);
                for l in 0..=i {
                    // Column i of the Hessian, row l <= i: entry (i, l) of the triangle.
                    let fd = (gp[l] - gm[l]) / (2.0 * eps);
                    let e = h[i * n + l];
                    assert!(
                        (fd - e).abs() <= 1e-6 * e.abs().max(1.0),
                        "Hessian ({i}, {l}): {e} vs finite differences {fd}"
                    );
                }
            }
        }
    }
}
