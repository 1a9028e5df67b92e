//! The grid's coordinates (the eigenvectors of Sigma), the LQ controller of
//! the range rule, and the range rule itself (module docs of [`super`],
//! "Grid and range rule").

// Index loops read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

use nalgebra::{DMatrix, Matrix2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::OptNdConfig;
use crate::error::{Error, Result};
use crate::math::riccati::matrix_gains;
use crate::problem::{Noise, Problem};

/// Grid coordinates `y = V' x`: `V` the eigenvectors of Sigma (columns), so
/// that the noise is independent along the grid's axes, with standard
/// deviations `sqrt(lambda_a)`. For a diagonal Sigma `V = I` and `y = x`
/// bit for bit.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Frame {
    n: usize,
    /// `V`, row-major `n x n` (`x_i = sum_a V[i][a] y_a`); `None`: identity.
    rotation: Option<[f64; 4]>,
    /// The noise standard deviation along each grid axis.
    std: [f64; 2],
}

impl Frame {
    /// The frame of a noise in one or two dimensions.
    pub fn of(noise: &Noise) -> Frame {
        let n = noise.dims();
        let mut std = [0.0; 2];
        if noise.is_diagonal() || n == 1 {
            std[..n].copy_from_slice(noise.std());
            return Frame {
                n,
                rotation: None,
                std,
            };
        }
        let c = noise.cov();
        let eig = Matrix2::new(c[0], c[1], c[2], c[3]).symmetric_eigen();
        let mut v = [0.0; 4];
        for a in 0..2 {
            std[a] = eig.eigenvalues[a].max(0.0).sqrt();
            for i in 0..2 {
                v[i * 2 + a] = eig.eigenvectors[(i, a)];
            }
        }
        Frame {
            n,
            rotation: Some(v),
            std,
        }
    }

    /// States n.
    pub fn dims(&self) -> usize {
        self.n
    }

    /// `V` (row-major), `None` for the identity.
    pub fn rotation(&self) -> Option<[f64; 4]> {
        self.rotation
    }

    /// The noise standard deviations along the grid's axes.
    pub fn std(&self) -> &[f64] {
        &self.std[..self.n]
    }

    /// `y = V' x`.
    #[inline]
    pub fn to_grid(&self, x: &[f64], y: &mut [f64; 2]) {
        match self.rotation {
            None => y[..self.n].copy_from_slice(&x[..self.n]),
            Some(v) => {
                y[0] = v[0] * x[0] + v[2] * x[1];
                y[1] = v[1] * x[0] + v[3] * x[1];
            }
        }
    }

    /// `x = V y`.
    #[inline]
    pub fn to_state(&self, y: &[f64], x: &mut [f64; 2]) {
        match self.rotation {
            None => x[..self.n].copy_from_slice(&y[..self.n]),
            Some(v) => {
                x[0] = v[0] * y[0] + v[1] * y[1];
                x[1] = v[2] * y[0] + v[3] * y[1];
            }
        }
    }

    /// `V' a` for a vector in state coordinates (a gradient or a column of
    /// the Jacobian), as [`Frame::to_grid`].
    #[inline]
    pub fn vec_to_grid(&self, a: &[f64], out: &mut [f64; 2]) {
        self.to_grid(a, out)
    }
}

/// The certainty-equivalent LQ controller of the plant linearised at
/// `(x_ref, u_ref)`: `u = u_ref - K_0 (x - x_ref)`, `K_0` the first gain of
/// the N-step Riccati recursion with Q, R, P.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Lq {
    n: usize,
    m: usize,
    /// `K_0`, row-major `m x n`.
    gain: [f64; 4],
}

impl Lq {
    /// The controller for `problem` (n, m <= 2).
    pub fn new(problem: &Problem) -> Result<Lq> {
        let (n, m) = (problem.states(), problem.controls());
        let d = n + m;
        let (mut f, mut jac) = ([0.0; 2], [0.0; 8]);
        let cost = &problem.cost;
        problem
            .plant
            .jacobian(cost.x_ref(), cost.u_ref(), &mut f[..n], &mut jac[..n * d]);
        let a = DMatrix::from_fn(n, n, |i, j| jac[i * d + j]);
        let b = DMatrix::from_fn(n, m, |i, j| jac[i * d + n + j]);
        let q = DMatrix::from_row_slice(n, n, cost.q());
        let r = DMatrix::from_row_slice(m, m, cost.r());
        let p = DMatrix::from_row_slice(n, n, cost.p());
        if !(a.iter().chain(b.iter()).all(|v| v.is_finite())) {
            return Err(Error::Plant(format!(
                "plant '{}': the Jacobian at the target is not finite",
                problem.plant.name()
            )));
        }
        let (gains, _) = matrix_gains(&a, &b, &q, &r, &p, problem.horizon);
        let mut gain = [0.0; 4];
        for j in 0..m {
            for i in 0..n {
                gain[j * n + i] = gains[0][(j, i)];
            }
        }
        Ok(Lq { n, m, gain })
    }

    /// `u = u_ref - K_0 (x - x_ref)`.
    #[inline]
    pub fn control(&self, x: &[f64], x_ref: &[f64], u_ref: &[f64], u: &mut [f64; 2]) {
        for j in 0..self.m {
            let mut s = u_ref[j];
            for i in 0..self.n {
                s -= self.gain[j * self.n + i] * (x[i] - x_ref[i]);
            }
            u[j] = s;
        }
    }
}

/// Noisy closed-loop runs per initial state of the range rule.
pub const RULE_RUNS: usize = 10;
/// The seed of their noise.
pub const RULE_SEED: u64 = 0x6f70_745f_6e64;
/// Grid points per axis of the range rule's coarse opt.
pub const RULE_POINTS: usize = 21;
/// Rounds of the range rule at most (each doubles the provisional box's pad).
pub const RULE_ROUNDS: usize = 5;

/// What the range rule found: the hull of its closed loops and the grid's
/// box, in grid coordinates.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct RangeReport {
    /// The bounding box of every state and successor mean of the rule's
    /// closed loops (and of the initial states and the target).
    pub hull_lo: [f64; 2],
    pub hull_hi: [f64; 2],
    /// The grid's box: the hull widened by `margin_sds` noise standard
    /// deviations and `margin_frac` of its width on each side.
    pub lo: [f64; 2],
    pub hi: [f64; 2],
    /// The provisional box of the coarse opt whose closed loops gave the hull.
    pub coarse_lo: [f64; 2],
    pub coarse_hi: [f64; 2],
    /// Closed-loop steps per run.
    pub steps: usize,
    /// Runs (noise-free and noisy) per round.
    pub runs: usize,
    /// Rounds taken (the provisional box grown until the closed loops stay
    /// well inside it).
    pub rounds: usize,
    /// Decisions of the last round's closed loops that were out of range
    /// (outside the provisional grid, successor outside, u on its edge).
    pub flagged: usize,
}

/// A bounding box in grid coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hull {
    pub lo: [f64; 2],
    pub hi: [f64; 2],
}

impl Hull {
    pub fn empty() -> Hull {
        Hull {
            lo: [f64::INFINITY; 2],
            hi: [f64::NEG_INFINITY; 2],
        }
    }

    /// Adds the state `x` (state coordinates).
    pub fn include(&mut self, frame: &Frame, x: &[f64]) {
        let mut y = [0.0; 2];
        frame.to_grid(x, &mut y);
        for a in 0..frame.dims() {
            self.lo[a] = self.lo[a].min(y[a]);
            self.hi[a] = self.hi[a].max(y[a]);
        }
    }
}

/// Closed loops of `decide` from every initial state of the plant and from
/// the target: one noise-free and [`RULE_RUNS`] noisy runs each (seed
/// [`RULE_SEED`]) over the plant's episode length (else 2 N steps). Adds
/// every state and successor mean to `hull`; returns (runs, steps,
/// decisions flagged by `decide`). Runs whose state is not finite stop.
pub fn closed_loops(
    problem: &Problem,
    frame: &Frame,
    hull: &mut Hull,
    mut decide: impl FnMut(&[f64], &mut [f64; 2]) -> bool,
) -> (usize, usize, usize) {
    let (n, m) = (problem.states(), problem.controls());
    let plant = &problem.plant;
    let steps = plant.defaults().steps.unwrap_or(2 * problem.horizon).max(1);
    let mut starts: Vec<[f64; 2]> = plant
        .x0_grid()
        .iter()
        .map(|x| {
            let mut a = [0.0; 2];
            a[..n].copy_from_slice(x);
            a
        })
        .collect();
    let mut xr = [0.0; 2];
    xr[..n].copy_from_slice(problem.cost.x_ref());
    starts.push(xr);
    for s in &starts {
        hull.include(frame, &s[..n]);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(RULE_SEED);
    let (mut runs, mut flagged) = (0, 0);
    for s in &starts {
        for run in 0..=RULE_RUNS {
            runs += 1;
            let mut x = *s;
            for _ in 0..steps {
                let mut u = [0.0; 2];
                flagged += usize::from(decide(&x[..n], &mut u));
                let mut next = [0.0; 2];
                plant.step(&x[..n], &u[..m], &mut next[..n]);
                if !next[..n].iter().all(|v| v.is_finite()) {
                    break;
                }
                hull.include(frame, &next[..n]);
                if run > 0 {
                    let mut z = [0.0; 2];
                    for zi in z.iter_mut().take(n) {
                        *zi = StandardNormal.sample(&mut rng);
                    }
                    let mut w = [0.0; 2];
                    problem.noise.scale(&z[..n], &mut w[..n]);
                    for i in 0..n {
                        next[i] += w[i];
                    }
                    hull.include(frame, &next[..n]);
                }
                x = next;
            }
        }
    }
    (runs, steps, flagged)
}

/// The final box: `hull` widened by `margin_sds` standard deviations and
/// `margin_frac` of its width per axis.
pub fn widen(hull: &Hull, frame: &Frame, config: &OptNdConfig) -> Hull {
    let mut out = *hull;
    for a in 0..frame.dims() {
        let pad =
            config.margin_sds * frame.std()[a] + config.margin_frac * (hull.hi[a] - hull.lo[a]);
        out.lo[a] -= pad;
        out.hi[a] += pad;
    }
    out
}
