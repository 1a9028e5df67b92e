//! The problem: a plant, the quadratic cost (4.5) and the stochastic N-step
//! problem they form with the noise level sigma.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

pub use crate::plant::Plant;

/// Quadratic cost (4.5), (4.9): stage `g = 1/2 ((x - c)^2 + a u^2)`,
/// terminal `gN = 1/2 (x - c)^2` (1/2 everywhere, see docs/ALGORITHMS.md#problem).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cost {
    /// Control weight `a > 0`.
    pub a: f64,
    /// Target state `c`.
    pub c: f64,
}

impl Default for Cost {
    fn default() -> Self {
        Cost { a: 2.0, c: 0.0 }
    }
}

impl Cost {
    /// Stage cost `g(x, u)`.
    #[inline]
    pub fn stage(&self, x: f64, u: f64) -> f64 {
        let e = x - self.c;
        0.5 * (e * e + self.a * u * u)
    }

    /// Terminal cost `gN(x)`.
    #[inline]
    pub fn terminal(&self, x: f64) -> f64 {
        let e = x - self.c;
        0.5 * e * e
    }
}

/// The largest horizon accepted. The thesis uses 5; `init`'s Newton kernel is
/// specialised at compile time for every horizon up to this one (so its small
/// loops unroll), and the algorithms are O(N) to O(N^3) in it.
pub const MAX_HORIZON: usize = 12;

/// One stochastic N-step problem: plant, cost, noise level and horizon.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Problem {
    pub plant: Plant,
    pub cost: Cost,
    /// Standard deviation of the additive Gaussian noise `w_k`.
    pub sigma: f64,
    /// Horizon `N` of the model predictive controller.
    pub horizon: usize,
}

impl Problem {
    /// A validated problem: `sigma > 0`, `a > 0`, all finite, `1 <= horizon <= MAX_HORIZON`.
    pub fn new(plant: Plant, sigma: f64, horizon: usize, cost: Cost) -> Result<Problem> {
        if !(sigma.is_finite() && sigma > 0.0) {
            return Err(Error::invalid(
                "sigma",
                format!("{sigma} (must be a finite number > 0)"),
            ));
        }
        if !(cost.a.is_finite() && cost.a > 0.0) {
            return Err(Error::invalid(
                "a",
                format!("{} (must be a finite number > 0)", cost.a),
            ));
        }
        if !cost.c.is_finite() {
            return Err(Error::invalid("c", format!("{} (must be finite)", cost.c)));
        }
        if horizon == 0 || horizon > MAX_HORIZON {
            return Err(Error::invalid(
                "horizon",
                format!("{horizon} (must be between 1 and {MAX_HORIZON})"),
            ));
        }
        Ok(Problem {
            plant,
            cost,
            sigma,
            horizon,
        })
    }

    /// The thesis' setting for `plant` at noise level `sigma`: a = 2, c = 0, N = 5.
    pub fn thesis(plant: Plant, sigma: f64) -> Result<Problem> {
        Problem::new(plant, sigma, 5, Cost::default())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invalid_problems_are_rejected() {
        let c = Cost::default();
        let sine = Plant::sine;
        assert!(Problem::new(sine(), 0.0, 5, c).is_err());
        assert!(Problem::new(sine(), f64::NAN, 5, c).is_err());
        assert!(Problem::new(sine(), -1.0, 5, c).is_err());
        assert!(Problem::new(sine(), 0.2, 0, c).is_err());
        assert!(Problem::new(sine(), 0.2, MAX_HORIZON + 1, c).is_err());
        assert!(Problem::new(sine(), 0.2, 5, Cost { a: 0.0, c: 0.0 }).is_err());
        assert!(Problem::new(
            sine(),
            0.2,
            5,
            Cost {
                a: 1.0,
                c: f64::INFINITY
            }
        )
        .is_err());
        assert!(Problem::thesis(sine(), 0.2).is_ok());
    }
}
