//! The problem: scalar plants (4.1), (4.2), the quadratic cost (4.5) and the
//! stochastic N-step problem they form with the noise level sigma.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// `q = 3 pi / 4` of the sine plant (4.1).
const Q_SINE: f64 = 3.0 * std::f64::consts::FRAC_PI_4;

/// The two plants of the thesis' Chapter 4. Both are input-affine:
/// `f(x, u) = f0(x) + u`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Plant {
    /// `f0(x) = sin(q x)`, `q = 3 pi / 4` (4.1).
    Sine,
    /// `f0(x) = sqrt(2) sin(x + pi/4) + x/2 - 1` (4.2).
    ShiftedSine,
}

impl Plant {
    /// Every plant, in the order used by menus and reports.
    pub const ALL: [Plant; 2] = [Plant::Sine, Plant::ShiftedSine];

    /// The name used on the command line, in the TUI and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Plant::Sine => "sine",
            Plant::ShiftedSine => "shifted-sine",
        }
    }

    /// Parses a plant name (`sine`, `shifted-sine`).
    pub fn from_name(name: &str) -> Result<Plant> {
        Plant::ALL
            .into_iter()
            .find(|p| p.name() == name)
            .ok_or_else(|| Error::Unknown {
                kind: "plant",
                name: name.to_string(),
                expected: Plant::ALL.map(|p| p.name()).join(", "),
            })
    }

    /// The drift `f0(x)`.
    #[inline]
    pub fn f0(self, x: f64) -> f64 {
        match self {
            Plant::Sine => (Q_SINE * x).sin(),
            Plant::ShiftedSine => {
                std::f64::consts::SQRT_2 * (x + std::f64::consts::FRAC_PI_4).sin() + 0.5 * x - 1.0
            }
        }
    }

    /// `(f0(x), f0'(x), f0''(x))`, exact (hand-derived, property-tested
    /// against finite differences). One `sin_cos` call.
    #[inline]
    pub fn f0_derivs(self, x: f64) -> (f64, f64, f64) {
        match self {
            Plant::Sine => {
                let (s, c) = (Q_SINE * x).sin_cos();
                (s, Q_SINE * c, -Q_SINE * Q_SINE * s)
            }
            Plant::ShiftedSine => {
                let (s, c) = (x + std::f64::consts::FRAC_PI_4).sin_cos();
                let r = std::f64::consts::SQRT_2;
                (r * s + 0.5 * x - 1.0, r * c + 0.5, -r * s)
            }
        }
    }

    /// The plant `f(x, u) = f0(x) + u` (noise-free part of (2.1)).
    #[inline]
    pub fn f(self, x: f64, u: f64) -> f64 {
        self.f0(x) + u
    }

    /// The thesis' initial states for this plant (`X_1`, `X_2` of Section 4.1).
    pub fn x0_grid(self) -> Vec<f64> {
        // Integers divided or multiplied, so every point is the double nearest
        // to its decimal (-0.6 is -3 / 5; -1 + 0.2 * 2 would be -0.6000000000000001).
        match self {
            Plant::Sine => (-5..=5).map(|i| i as f64 / 5.0).collect(),
            Plant::ShiftedSine => (-5..=5).map(|i| i as f64 * 2.0).collect(),
        }
    }

    /// The thesis' noise levels for this plant (`S_1`, `S_2`).
    pub fn sigma_sweep(self) -> [f64; 3] {
        match self {
            Plant::Sine => [0.1, 0.2, 0.3],
            Plant::ShiftedSine => [1.0, 3.0, 5.0],
        }
    }

    /// The built-in default noise level (the middle of the sweep).
    pub fn default_sigma(self) -> f64 {
        self.sigma_sweep()[1]
    }
}

impl std::fmt::Display for Plant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Plant {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Plant::from_name(s)
    }
}

/// Quadratic cost (4.5), (4.9): stage `g = 1/2 ((x - c)^2 + a u^2)`,
/// terminal `gN = 1/2 (x - c)^2` (1/2 everywhere, see SPEC §1).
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
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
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
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn derivatives_match_finite_differences(x in -25.0f64..25.0) {
            for plant in Plant::ALL {
                let (f, d1, d2) = plant.f0_derivs(x);
                prop_assert!((f - plant.f0(x)).abs() < 1e-14 * (1.0 + f.abs()));
                let h = 1e-5;
                let fd1 = (plant.f0(x + h) - plant.f0(x - h)) / (2.0 * h);
                let fd2 = (plant.f0(x + h) - 2.0 * plant.f0(x) + plant.f0(x - h)) / (h * h);
                prop_assert!((d1 - fd1).abs() < 1e-8, "{plant} f' at {x}: {d1} vs {fd1}");
                prop_assert!((d2 - fd2).abs() < 1e-4, "{plant} f'' at {x}: {d2} vs {fd2}");
            }
        }
    }

    #[test]
    fn names_round_trip_and_unknown_is_an_error() {
        for p in Plant::ALL {
            assert_eq!(Plant::from_name(p.name()).unwrap(), p);
        }
        let err = Plant::from_name("cosine").unwrap_err().to_string();
        assert!(
            err.contains("cosine") && err.contains("shifted-sine"),
            "{err}"
        );
    }

    #[test]
    fn grids_are_the_thesis_grids() {
        let g = Plant::Sine.x0_grid();
        assert_eq!(g.len(), 11);
        assert_eq!(g[0], -1.0);
        assert_eq!(g[10], 1.0);
        assert_eq!(g[3], -0.4);
        assert_eq!(g[2], -0.6);
        assert_eq!(g[8], 0.6);
        assert_eq!(g[5], 0.0);
        let g = Plant::ShiftedSine.x0_grid();
        assert_eq!((g[0], g[5], g[10]), (-10.0, 0.0, 10.0));
    }

    #[test]
    fn shifted_sine_has_its_equilibrium_at_zero() {
        // c = 0 is an (unstable) equilibrium of both plants for u = 0 (Section 4.2).
        assert!(Plant::ShiftedSine.f0(0.0).abs() < 1e-15);
        assert_eq!(Plant::Sine.f0(0.0), 0.0);
    }

    #[test]
    fn invalid_problems_are_rejected() {
        let c = Cost::default();
        assert!(Problem::new(Plant::Sine, 0.0, 5, c).is_err());
        assert!(Problem::new(Plant::Sine, f64::NAN, 5, c).is_err());
        assert!(Problem::new(Plant::Sine, -1.0, 5, c).is_err());
        assert!(Problem::new(Plant::Sine, 0.2, 0, c).is_err());
        assert!(Problem::new(Plant::Sine, 0.2, MAX_HORIZON + 1, c).is_err());
        assert!(Problem::new(Plant::Sine, 0.2, 5, Cost { a: 0.0, c: 0.0 }).is_err());
        assert!(Problem::new(
            Plant::Sine,
            0.2,
            5,
            Cost {
                a: 1.0,
                c: f64::INFINITY
            }
        )
        .is_err());
        assert!(Problem::thesis(Plant::Sine, 0.2).is_ok());
    }
}
