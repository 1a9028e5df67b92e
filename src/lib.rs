//! # mpclab
//!
//! The controllers of *An Online-Computation Approach to Optimal
//! Finite-Horizon State-Feedback Control of Nonlinear Stochastic Systems*
//! (Diplomarbeit, Karlsruhe/Osaka 2006), runnable and measurable.
//!
//! The problem: a scalar plant `x_{k+1} = f0(x_k) + u_k + w_k`,
//! `w_k ~ N(0, sigma^2)`, the stage cost `g = 1/2 ((x - c)^2 + a u^2)` and the
//! terminal cost `gN = 1/2 (x - c)^2`. A model predictive controller solves
//! the N-step stochastic problem from the measured state at every step and
//! applies the first control. The controllers differ in how they solve it:
//!
//! - `init`: the minimum principle along the noise-free path, solved by
//!   continuation from the linear-quadratic problem (Algorithms 2, 3, 7);
//! - `spline` (and `spline-ut`, `spline-ut-scaled`): dynamic programming with
//!   a cubic-spline value function on an adaptive grid (Algorithms 4, 8);
//! - `dp11`, `dp202`: dynamic programming on the adaptive grid without
//!   splines, with 11 and 202 points (Sections 4.5.1, 4.5.3);
//! - `static`: offline dynamic programming on a static 250 x 300 grid (F.3);
//! - beside them, today's methods: `tree` (multi-stage MPC on a scenario
//!   tree, as in do-mpc), `saa` (sample-average MPC) and `moments` (moment
//!   propagation by the unscented transform, as in GRAMPC-S), and `opt`, the
//!   exact N-step optimum.
//!
//! Numbers flow one way: [`problem`] → [`controller`] → [`sim`].
//!
//! ```
//! use mpclab::{Controller, ControllerKind, Plant, Problem};
//!
//! // The thesis' setting: sine plant, sigma = 0.2, a = 2, c = 0, N = 5.
//! let problem = Problem::thesis(Plant::sine(), 0.2).unwrap();
//! let mut spline = ControllerKind::Spline.build(&problem);
//! let decision = spline.decide(&[-1.0]);
//! assert!((decision.u[0] - 0.5168).abs() < 1e-3);
//! // init's control sequence, from which the spline DP started:
//! assert_eq!(spline.plan().unwrap().len(), 5);
//! ```

pub mod bench;
pub mod control;
pub mod controller;
pub mod error;
pub mod math;
pub mod palette;
pub mod plant;
pub mod plots;
pub mod problem;
pub mod report;
pub mod reproduce;
#[cfg(feature = "rerun")]
pub mod rerun_sink;
pub mod sim;
pub mod sink;
pub mod sweep;
pub mod tui;
pub mod vector;

pub use controller::{Controller, ControllerKind, Decision, Fallbacks};
pub use error::{Error, Result};
pub use problem::{Cost, Plant, Problem};
