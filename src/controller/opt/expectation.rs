//! The exact Gaussian expectation of a spline on the uniform grid, as a
//! discrete convolution with a kernel computed once per grid (module docs of
//! [`super`], "Expectation").

use super::StateGrid;
use crate::math::spline::CubicSpline;

/// 8-point Gauss-Legendre on [-1, 1]: nodes (positive half) and weights.
const GL8_NODES: [f64; 4] = [
    0.183_434_642_495_649_8,
    0.525_532_409_916_329,
    0.796_666_477_413_626_7,
    0.960_289_856_497_536_3,
];
const GL8_WEIGHTS: [f64; 4] = [
    0.362_683_783_378_362,
    0.313_706_645_877_887_3,
    0.222_381_034_453_374_5,
    0.101_228_536_290_376_3,
];

/// The exact Gaussian expectation of a spline on a [`StateGrid`] at its
/// successor points: the convolution kernel of the module docs.
#[derive(Clone, Debug)]
pub struct Expectation {
    /// `kernel[d + D] = [W_0(d), .., W_3(d)]`, `d = -D .. D-1`.
    kernel: Vec<[f64; 4]>,
    pub(super) radius: usize,
    pub(super) n: usize,
}

impl Expectation {
    /// The kernel for `grid` and noise level `sigma` (> 0).
    pub fn new(grid: &StateGrid, sigma: f64) -> Expectation {
        let (h, r) = (grid.h, grid.radius);
        let norm = 1.0 / (sigma * (2.0 * std::f64::consts::PI).sqrt());
        let inv2s2 = 0.5 / (sigma * sigma);
        let kernel = (0..2 * r)
            .map(|idx| {
                let d = idx as f64 - r as f64;
                let mut w = [0.0; 4];
                for (&z, &wt) in GL8_NODES.iter().zip(&GL8_WEIGHTS) {
                    for t in [0.5 * h * (1.0 - z), 0.5 * h * (1.0 + z)] {
                        let y = d * h + t;
                        let g = 0.5 * h * wt * norm * (-(y * y) * inv2s2).exp();
                        w[0] += g;
                        w[1] += g * t;
                        w[2] += g * t * t;
                        w[3] += g * t * t * t;
                    }
                }
                w
            })
            .collect();
        Expectation {
            kernel,
            radius: r,
            n: grid.n,
        }
    }

    /// `out[i - D] = E[spline(x_i + w)]` for the successor points `i = D ..= n-1-D`.
    /// `spline` must be fitted on the grid's `n` points (its pieces are the cells).
    ///
    /// # Panics
    /// If the spline does not have `n - 1` pieces or `out.len() != n - 2 D`.
    pub fn apply(&self, spline: &CubicSpline, out: &mut [f64]) {
        let coefs = spline.coefs();
        assert_eq!(coefs.len(), self.n - 1, "spline must live on the grid");
        assert_eq!(out.len(), self.n - 2 * self.radius, "output length");
        for (m, o) in out.iter_mut().enumerate() {
            // Successor point i = m + D; pieces i - D .. i + D - 1 = m .. m + 2D - 1.
            let pieces = &coefs[m..m + 2 * self.radius];
            let mut acc = 0.0;
            for (c, w) in pieces.iter().zip(&self.kernel) {
                acc += c[0] * w[0] + c[1] * w[1] + c[2] * w[2] + c[3] * w[3];
            }
            *o = acc;
        }
    }
}
