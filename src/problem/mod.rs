//! The problem: a plant `x+ = f(x, u) + w` with n states and m controls, the
//! noise `w ~ N(0, Sigma)`, the quadratic cost and the horizon N of the
//! stochastic N-step problem a model predictive controller solves at every
//! step.
//!
//! The thesis' problem is the case n = m = 1, `f = f0(x) + u`, with the cost
//! `1/2((x - c)^2 + a u^2)` and terminal cost `1/2 (x - c)^2`
//! ([`Problem::new`], [`Problem::thesis`]); every number the thesis'
//! controllers compute for it is what it was before the core became vector.

mod bounds;
mod constraints;
mod cost;
mod noise;

use serde::Serialize;

use crate::error::{Error, Result};

pub use crate::plant::Plant;
pub use bounds::Bounds;
pub use constraints::{
    check_epsilon, check_penalty, Constraint, Constraints, DEFAULT_EPSILON, MAX_CONSTRAINTS,
};
pub use cost::{Cost, CostSpec};
pub use noise::Noise;

/// The largest horizon accepted. The thesis uses 5; `init`'s Newton kernel is
/// specialised at compile time for every horizon up to this one (so its small
/// loops unroll), and the algorithms are O(N) to O(N^3) in it. Plants in
/// several dimensions may ask for more ([`MAX_HORIZON_ND`]).
pub const MAX_HORIZON: usize = 12;

/// The largest horizon of a plant that is not the thesis' scalar form (the
/// reactor and the pendulum use 20).
pub const MAX_HORIZON_ND: usize = 50;

/// One stochastic N-step problem: plant, cost, noise and horizon.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Problem {
    pub plant: Plant,
    pub cost: Cost,
    /// The additive Gaussian noise `w_k`.
    #[serde(rename = "sigma")]
    pub noise: Noise,
    /// Horizon `N` of the model predictive controller.
    pub horizon: usize,
    /// Hard bounds on the controls at every stage (none: every side infinite).
    #[serde(skip_serializing_if = "Bounds::is_none")]
    pub bounds: Bounds,
    /// State constraints `h(x) <= 0` (the plant's, by default).
    #[serde(skip_serializing_if = "Constraints::is_empty")]
    pub constraints: Constraints,
}

impl Problem {
    /// A scalar problem: noise standard deviation `sigma > 0`, the thesis'
    /// cost form with `a > 0` and finite `c`, `1 <= horizon <= MAX_HORIZON`.
    /// The plant must have one state and one control.
    pub fn new(plant: Plant, sigma: f64, horizon: usize, cost: Cost) -> Result<Problem> {
        let noise = Noise::scalar(sigma)?;
        if !(cost.a().is_finite() && cost.a() > 0.0) {
            return Err(Error::invalid(
                "a",
                format!("{} (must be a finite number > 0)", cost.a()),
            ));
        }
        if !cost.c().is_finite() {
            return Err(Error::invalid(
                "c",
                format!("{} (must be finite)", cost.c()),
            ));
        }
        Problem::with_noise(plant, noise, horizon, cost)
    }

    /// The problem of any plant: the noise, the cost and the plant must agree
    /// in their dimensions; `1 <= horizon <=` [`MAX_HORIZON`] for a plant of
    /// the thesis' form, [`MAX_HORIZON_ND`] otherwise. The controls' bounds
    /// are the plant's ([`Plant::bounds`]; [`Problem::with_bounds`] sets others).
    pub fn with_noise(plant: Plant, noise: Noise, horizon: usize, cost: Cost) -> Result<Problem> {
        let (n, m) = (plant.states(), plant.controls());
        if noise.dims() != n {
            return Err(Error::invalid(
                "sigma",
                format!(
                    "noise for {} states, but plant '{}' has {n} ({})",
                    noise.dims(),
                    plant.name(),
                    plant.state_names().join(", ")
                ),
            ));
        }
        if cost.states() != n || cost.controls() != m {
            return Err(Error::invalid(
                "cost",
                format!(
                    "a cost for {} states and {} controls, but plant '{}' has {n} and {m}",
                    cost.states(),
                    cost.controls(),
                    plant.name()
                ),
            ));
        }
        let max = if plant.is_scalar_affine() {
            MAX_HORIZON
        } else {
            MAX_HORIZON_ND
        };
        if horizon == 0 || horizon > max {
            return Err(Error::invalid(
                "horizon",
                format!("{horizon} (must be between 1 and {max})"),
            ));
        }
        Ok(Problem {
            bounds: plant.bounds(),
            constraints: plant.constraints().clone(),
            plant,
            cost,
            noise,
            horizon,
        })
    }

    /// The same problem with the controls' bounds `bounds` (one interval per control).
    pub fn with_bounds(mut self, bounds: Bounds) -> Result<Problem> {
        let m = self.controls();
        if bounds.controls() != m {
            return Err(Error::invalid(
                "bounds",
                format!(
                    "bounds for {} controls, but plant '{}' has {m} ({})",
                    bounds.controls(),
                    self.plant.name(),
                    self.plant.control_names().join(", ")
                ),
            ));
        }
        self.bounds = bounds;
        Ok(self)
    }

    /// Whether the controls have a finite bound.
    #[inline]
    pub fn is_bounded(&self) -> bool {
        !self.bounds.is_none()
    }

    /// The thesis' setting for `plant` at noise level `sigma`: a = 2, c = 0, N = 5.
    pub fn thesis(plant: Plant, sigma: f64) -> Result<Problem> {
        Problem::new(plant, sigma, 5, Cost::default())
    }

    /// The plant's own problem: its default noise level, cost and horizon.
    pub fn of_plant(plant: Plant) -> Result<Problem> {
        let noise = plant.noise_levels()[0];
        Problem::of_plant_at(plant, noise)
    }

    /// The plant's own problem (its cost, horizon, bounds and constraints)
    /// at the noise `noise`.
    pub fn of_plant_at(plant: Plant, noise: Noise) -> Result<Problem> {
        let cost = plant.default_cost();
        let horizon = plant.defaults().horizon.unwrap_or(5);
        Problem::with_noise(plant, noise, horizon, cost)
    }

    /// The noise standard deviation of a one-state problem (the thesis' sigma).
    #[inline]
    pub fn sigma(&self) -> f64 {
        self.noise.sigma()
    }

    /// States n.
    pub fn states(&self) -> usize {
        self.plant.states()
    }

    /// Controls m.
    pub fn controls(&self) -> usize {
        self.plant.controls()
    }

    /// The soft constraints' exact L1 penalty at the state `x`: `sum_i w_i
    /// max(0, h_i(x))` over the constraints with a weight `w_i`, a part of
    /// every stage's (and the terminal) cost; 0 without any.
    #[inline]
    pub fn penalty(&self, x: &[f64]) -> f64 {
        let mut p = 0.0;
        for c in self.constraints.iter() {
            if let Some(w) = c.penalty {
                let h = c.h(x);
                if h > 0.0 {
                    p += w * h;
                } else if h.is_nan() {
                    return f64::NAN;
                }
            }
        }
        p
    }

    /// `v`, a cost at the state `x`, with the soft constraints' penalty
    /// there added where the problem has any (else `v` itself, bit for bit).
    #[inline]
    pub fn with_penalty(&self, v: f64, x: &[f64]) -> f64 {
        if self.has_soft_constraints() {
            v + self.penalty(x)
        } else {
            v
        }
    }

    /// Whether a state constraint has a penalty weight (its soft form).
    pub fn has_soft_constraints(&self) -> bool {
        self.constraints.iter().any(|c| c.penalty.is_some())
    }

    /// Whether this is the thesis' problem form: one state, one control,
    /// `f = f0(x) + u`, `Q = P = 1`, `u_ref = 0` (the form the thesis' grid
    /// controllers and their scalar kernels are written for).
    pub fn is_thesis_form(&self) -> bool {
        self.plant.is_scalar_affine() && self.cost.is_scalar_thesis()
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
        assert!(Problem::new(sine(), 0.2, 5, Cost::scalar(0.0, 0.0)).is_err());
        assert!(Problem::new(sine(), 0.2, 5, Cost::scalar(1.0, f64::INFINITY)).is_err());
        assert!(Problem::thesis(sine(), 0.2).is_ok());
        assert!(Problem::thesis(sine(), 0.2).unwrap().is_thesis_form());
    }
}
