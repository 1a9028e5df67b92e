//! Stage models: what a surrogate's tree of stages evolves. One step maps a
//! node's state `z` and control `u` to its children's `F(z, u) + w`, and
//! each node adds its stage cost (its leaf its terminal cost), weighted by
//! the node's probability. [`PlantStages`] is the plant itself (`z = x`),
//! [`Homotopy`] init's blend of the plant with a linear model; `moments`
//! has the moment map of the unscented transform ([`super::moments`]).

// Index loops read like the formulas.
#![allow(clippy::needless_range_loop)]

use crate::problem::{Cost, Problem};

/// A stage model: state dimension `nz`, `m` controls, `d = nz + m`.
pub trait Stages {
    /// State dimension.
    fn nz(&self) -> usize;
    /// Controls.
    fn m(&self) -> usize;
    /// `F(z, u)` into `out`.
    fn step(&self, z: &[f64], u: &[f64], out: &mut [f64]);
    /// `F(z, u)`, its Jacobian `jac[i * d + j]` and second derivatives
    /// `hess[(i * d + j) * d + l]` in `v = (z, u)`.
    fn derivs(&self, z: &[f64], u: &[f64], f: &mut [f64], jac: &mut [f64], hess: &mut [f64]);
    /// The stage cost at `(z, u)`.
    fn stage_value(&self, z: &[f64], u: &[f64]) -> f64;
    /// The stage cost, its gradient (d) and Hessian (d x d) in `(z, u)`.
    fn stage_derivs(&self, z: &[f64], u: &[f64], grad: &mut [f64], hess: &mut [f64]);
    /// The terminal cost at `z`.
    fn terminal_value(&self, z: &[f64]) -> f64;
    /// The terminal cost's gradient (nz) and Hessian (nz x nz).
    fn terminal_derivs(&self, z: &[f64], grad: &mut [f64], hess: &mut [f64]);
    /// The controls' own curvature (the diagonal of the control block of the
    /// stage cost's Hessian, m entries): the metric of the Levenberg shift
    /// and of steepest descent.
    fn control_curvature(&self, out: &mut [f64]);
}

/// The quadratic cost's gradient and Hessian at `(x, u)` (d = n + m).
pub fn cost_derivs(cost: &Cost, x: &[f64], u: &[f64], grad: &mut [f64], hess: &mut [f64]) {
    let (n, m) = (cost.states(), cost.controls());
    let d = n + m;
    let (q, r, xr, ur) = (cost.q(), cost.r(), cost.x_ref(), cost.u_ref());
    for v in hess[..d * d].iter_mut() {
        *v = 0.0;
    }
    for i in 0..n {
        let mut s = 0.0;
        for j in 0..n {
            s += q[i * n + j] * (x[j] - xr[j]);
            hess[i * d + j] = q[i * n + j];
        }
        grad[i] = s;
    }
    for i in 0..m {
        let mut s = 0.0;
        for j in 0..m {
            s += r[i * m + j] * (u[j] - ur[j]);
            hess[(n + i) * d + n + j] = r[i * m + j];
        }
        grad[n + i] = s;
    }
}

/// The terminal cost's gradient and Hessian at `x`.
pub fn terminal_cost_derivs(cost: &Cost, x: &[f64], grad: &mut [f64], hess: &mut [f64]) {
    let n = cost.states();
    let (p, xr) = (cost.p(), cost.x_ref());
    for i in 0..n {
        let mut s = 0.0;
        for j in 0..n {
            s += p[i * n + j] * (x[j] - xr[j]);
            hess[i * n + j] = p[i * n + j];
        }
        grad[i] = s;
    }
}

/// The plant as a stage model: `z = x`, `F = f`, the problem's cost.
#[derive(Clone, Debug)]
pub struct PlantStages {
    pub problem: Problem,
}

impl Stages for PlantStages {
    fn nz(&self) -> usize {
        self.problem.states()
    }
    fn m(&self) -> usize {
        self.problem.controls()
    }
    fn step(&self, z: &[f64], u: &[f64], out: &mut [f64]) {
        self.problem.plant.step(z, u, out);
    }
    fn derivs(&self, z: &[f64], u: &[f64], f: &mut [f64], jac: &mut [f64], hess: &mut [f64]) {
        self.problem.plant.derivs(z, u, f, jac, hess);
    }
    fn stage_value(&self, z: &[f64], u: &[f64]) -> f64 {
        self.problem.cost.stage(z, u)
    }
    fn stage_derivs(&self, z: &[f64], u: &[f64], grad: &mut [f64], hess: &mut [f64]) {
        cost_derivs(&self.problem.cost, z, u, grad, hess);
    }
    fn terminal_value(&self, z: &[f64]) -> f64 {
        self.problem.cost.terminal(z)
    }
    fn terminal_derivs(&self, z: &[f64], grad: &mut [f64], hess: &mut [f64]) {
        terminal_cost_derivs(&self.problem.cost, z, grad, hess);
    }
    fn control_curvature(&self, out: &mut [f64]) {
        let (m, r) = (self.m(), self.problem.cost.r());
        for i in 0..m {
            out[i] = r[i * m + i];
        }
    }
}

/// init's homotopy (3.50) in n dimensions: `f_gamma = gamma f + (1 - gamma)
/// l` with the linear model `l(x, u) = f(x_r, u_r) + A (x - x_r) + B (u -
/// u_r)`, the plant linearised at the target `(x_r, u_r) = (x_ref, u_ref)`.
/// At gamma = 0 the problem is linear-quadratic.
#[derive(Clone, Debug)]
pub struct Homotopy {
    pub plant: PlantStages,
    pub gamma: f64,
    /// `f(x_r, u_r)`, and `[A B]` row-major (n x d).
    f_ref: Vec<f64>,
    lin: Vec<f64>,
}

impl Homotopy {
    /// The homotopy of `problem` at gamma = 0.
    pub fn new(problem: &Problem) -> Homotopy {
        let (n, m) = (problem.states(), problem.controls());
        let d = n + m;
        let (mut f_ref, mut lin) = (vec![0.0; n], vec![0.0; n * d]);
        problem.plant.jacobian(
            problem.cost.x_ref(),
            problem.cost.u_ref(),
            &mut f_ref,
            &mut lin,
        );
        Homotopy {
            plant: PlantStages {
                problem: problem.clone(),
            },
            gamma: 0.0,
            f_ref,
            lin,
        }
    }

    /// Whether the linearisation is finite (else the homotopy cannot start).
    pub fn is_finite(&self) -> bool {
        self.f_ref.iter().chain(&self.lin).all(|v| v.is_finite())
    }

    /// `l(z, u)` into `out`.
    fn linear(&self, z: &[f64], u: &[f64], out: &mut [f64]) {
        let (n, m) = (self.plant.nz(), self.plant.m());
        let d = n + m;
        let (xr, ur) = (
            self.plant.problem.cost.x_ref(),
            self.plant.problem.cost.u_ref(),
        );
        for i in 0..n {
            let row = &self.lin[i * d..(i + 1) * d];
            let mut s = self.f_ref[i];
            for j in 0..n {
                s += row[j] * (z[j] - xr[j]);
            }
            for j in 0..m {
                s += row[n + j] * (u[j] - ur[j]);
            }
            out[i] = s;
        }
    }
}

impl Stages for Homotopy {
    fn nz(&self) -> usize {
        self.plant.nz()
    }
    fn m(&self) -> usize {
        self.plant.m()
    }
    fn step(&self, z: &[f64], u: &[f64], out: &mut [f64]) {
        let n = self.nz();
        let mut l = [0.0; crate::vector::MAX_STATES];
        self.linear(z, u, &mut l);
        if self.gamma == 0.0 {
            out[..n].copy_from_slice(&l[..n]);
            return;
        }
        self.plant.step(z, u, out);
        let g = self.gamma;
        for i in 0..n {
            out[i] = g * out[i] + (1.0 - g) * l[i];
        }
    }
    fn derivs(&self, z: &[f64], u: &[f64], f: &mut [f64], jac: &mut [f64], hess: &mut [f64]) {
        let n = self.nz();
        let d = n + self.m();
        let mut l = [0.0; crate::vector::MAX_STATES];
        self.linear(z, u, &mut l);
        if self.gamma == 0.0 {
            f[..n].copy_from_slice(&l[..n]);
            jac[..n * d].copy_from_slice(&self.lin);
            for v in hess[..n * d * d].iter_mut() {
                *v = 0.0;
            }
            return;
        }
        self.plant.derivs(z, u, f, jac, hess);
        let g = self.gamma;
        for i in 0..n {
            f[i] = g * f[i] + (1.0 - g) * l[i];
        }
        for (j, a) in jac[..n * d].iter_mut().zip(&self.lin) {
            *j = g * *j + (1.0 - g) * a;
        }
        for h in hess[..n * d * d].iter_mut() {
            *h *= g;
        }
    }
    fn stage_value(&self, z: &[f64], u: &[f64]) -> f64 {
        self.plant.stage_value(z, u)
    }
    fn stage_derivs(&self, z: &[f64], u: &[f64], grad: &mut [f64], hess: &mut [f64]) {
        self.plant.stage_derivs(z, u, grad, hess);
    }
    fn terminal_value(&self, z: &[f64]) -> f64 {
        self.plant.terminal_value(z)
    }
    fn terminal_derivs(&self, z: &[f64], grad: &mut [f64], hess: &mut [f64]) {
        self.plant.terminal_derivs(z, grad, hess);
    }
    fn control_curvature(&self, out: &mut [f64]) {
        self.plant.control_curvature(out);
    }
}
