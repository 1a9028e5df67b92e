//! The adaptive grid in one or two dimensions: the unscented prediction of
//! init's noise-free path by 2n+1 sigma points along the grid's axes, and
//! per axis the seven points, the target substitution and the four buffer
//! points of the one-dimensional grid (docs/ALGORITHMS.md#the-adaptive-grid-in-two-dimensions).

// Index loops read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

use crate::controller::grid::{self, place_axis, EXT_POINTS, INIT_POINTS};
use crate::controller::opt_nd::Frame;
use crate::problem::Problem;

/// States the grid controllers take.
pub const MAX_STATES: usize = 2;
/// Controls the grid controllers take.
pub const MAX_CONTROLS: usize = 2;

/// `kappa` of prediction step k in n dimensions: the one-dimensional
/// schedule ([`grid::kappa`]) less `n - 1`, so that `n + kappa` and with it
/// each axis' spread and marginal weights are the one-dimensional rule's.
pub fn kappa(k: usize, horizon: usize, n: usize) -> f64 {
    grid::kappa(k, horizon) - (n as f64 - 1.0)
}

/// The grids of all stages 0..=N around one measured state and plan, in
/// the grid's coordinates `y = V' x` ([`Frame`]).
#[derive(Clone, Debug)]
pub struct Layout {
    frame: Frame,
    n: usize,
    /// Predicted mean per stage (grid coordinates).
    means: Vec<[f64; 2]>,
    /// Predicted variance per stage and axis.
    vars: Vec<[f64; 2]>,
    init: Vec<[[f64; INIT_POINTS]; 2]>,
    ext: Vec<[[f64; EXT_POINTS]; 2]>,
}

impl Layout {
    /// Storage for `problem` (one or two states).
    pub fn new(problem: &Problem) -> Layout {
        let h = problem.horizon;
        Layout {
            frame: Frame::of(&problem.noise),
            n: problem.states(),
            means: vec![[0.0; 2]; h + 1],
            vars: vec![[0.0; 2]; h + 1],
            init: vec![[[0.0; INIT_POINTS]; 2]; h + 1],
            ext: vec![[[0.0; EXT_POINTS]; 2]; h + 1],
        }
    }

    /// Builds the grids from the measured state `x0` under init's plan `u`
    /// (N m numbers). Allocation-free.
    ///
    /// Reading taken: the prediction carries each axis' variance and not
    /// the cross-covariance. The tensor grid needs only each axis' spread,
    /// and the sigma points of a full covariance would not keep each axis'
    /// marginal the one-dimensional rule's.
    pub fn build(&mut self, problem: &Problem, x0: &[f64], u: &[f64]) {
        let (n, m, horizon) = (self.n, problem.controls(), problem.horizon);
        let frame = self.frame;
        let std = frame.std();
        let plant = &problem.plant;
        let mut y0 = [0.0; 2];
        frame.to_grid(x0, &mut y0);
        self.means[0] = y0;
        self.vars[0] = [0.0; 2];
        let mut images = [[0.0; 2]; 2 * MAX_STATES + 1];
        for k in 1..=horizon {
            let kap = kappa(k, horizon, n);
            let nk = n as f64 + kap;
            let (w0, wi) = (kap / nk, 0.5 / nk);
            let (mean, var) = (self.means[k - 1], self.vars[k - 1]);
            let uk = &u[(k - 1) * m..k * m];
            // Points: the mean, then per axis minus and plus the spread.
            let count = 2 * n + 1;
            for p in 0..count {
                let mut y = mean;
                if p > 0 {
                    let a = (p - 1) / 2;
                    let spread = (nk * var[a]).sqrt();
                    y[a] = if p % 2 == 1 {
                        y[a] - spread
                    } else {
                        y[a] + spread
                    };
                }
                let (mut x, mut fx) = ([0.0; 2], [0.0; 2]);
                frame.to_state(&y, &mut x);
                plant.step(&x[..n], uk, &mut fx[..n]);
                frame.to_grid(&fx, &mut images[p]);
            }
            let w = |p: usize| if p == 0 { w0 } else { wi };
            let mut mk = [0.0; 2];
            let mut vk = [0.0; 2];
            for a in 0..n {
                mk[a] = (0..count).map(|p| w(p) * images[p][a]).sum();
                let v: f64 = (0..count)
                    .map(|p| w(p) * (images[p][a] - mk[a]) * (images[p][a] - mk[a]))
                    .sum();
                vk[a] = v.max(0.0) + std[a] * std[a];
            }
            self.means[k] = mk;
            self.vars[k] = vk;
        }
        let mut c = [0.0; 2];
        frame.to_grid(problem.cost.x_ref(), &mut c);
        for k in 0..=horizon {
            let substitute = k >= grid::target_from_stage(horizon);
            for a in 0..n {
                let sd = self.vars[k][a].sqrt();
                (self.init[k][a], self.ext[k][a]) =
                    place_axis(self.means[k][a], sd, c[a], substitute, std[a]);
            }
        }
    }

    /// The grid's coordinates.
    pub fn frame(&self) -> &Frame {
        &self.frame
    }

    /// States n.
    pub fn dims(&self) -> usize {
        self.n
    }

    /// Predicted mean of `x_k` (grid coordinates).
    pub fn mean(&self, k: usize) -> &[f64] {
        &self.means[k][..self.n]
    }

    /// Predicted variance of `x_k` along each axis (0 at k = 0).
    pub fn variance(&self, k: usize) -> &[f64] {
        &self.vars[k][..self.n]
    }

    /// `G_k^init` along axis `a`, ascending.
    pub fn init(&self, k: usize, a: usize) -> &[f64; INIT_POINTS] {
        &self.init[k][a]
    }

    /// `G_k^ext` along axis `a`, ascending.
    pub fn ext(&self, k: usize, a: usize) -> &[f64; EXT_POINTS] {
        &self.ext[k][a]
    }
}
