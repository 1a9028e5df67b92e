//! # mpclab
//!
//! The controllers of *An Online-Computation Approach to Optimal
//! Finite-Horizon State-Feedback Control of Nonlinear Stochastic Systems*
//! (Diplomarbeit, Karlsruhe/Osaka 2006), runnable and measurable, beside
//! today's methods and the exact optimum.
//!
//! The problem ([`Problem`]): a plant ([`Plant`]) of n states and m controls
//! `x_{k+1} = f(x_k, u_k) + w_k`, `w_k ~ N(0, Sigma)` ([`problem::Noise`]),
//! the cost ([`Cost`]) `1/2 [(x - x_ref)' Q (x - x_ref) + (u - u_ref)' R (u - u_ref)]`
//! per stage and `1/2 (x_N - x_ref)' P (x_N - x_ref)` at the end of the
//! horizon N. The thesis' problem is the scalar case `x+ = f0(x) + u + w`
//! with `Q = P = 1`, `R = a`, `x_ref = c`. A model predictive controller
//! ([`Controller`]) solves the N-step stochastic problem from the measured
//! state at every step and applies the first control. The controllers
//! ([`ControllerKind`]) differ in how they solve it:
//!
//! - `init`: the minimum principle along the noise-free path, solved by
//!   continuation from a linear-quadratic problem (Algorithms 2, 3, 7);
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
//! The grid controllers run on the thesis' form; init, tree and saa in any
//! dimension, moments up to four states, opt up to two states and two
//! controls ([`ControllerKind::supports`]).
//!
//! Numbers flow one way: [`plant`] and [`problem`] → [`controller`] →
//! [`sim`] (closed loop, Monte-Carlo) → [`report`]; [`bench`],
//! [`reproduce`], [`sweep`] and [`control`] are the commands ([`embed`]:
//! their settings as plain values, shared by the command line and the
//! Python package), and the front ends (the dashboard `tui`, the figures
//! `plots`, the Rerun sink `rerun_sink`, each behind a cargo feature of that
//! name, `tui`, `plots`, `rerun`) only read. The library builds without any
//! of them.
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
//!
//! // Two states, one control: the reactor, at its default noise and horizon.
//! let reactor = Plant::from_name("reactor").unwrap();
//! let problem = Problem::with_noise(
//!     reactor.clone(),
//!     reactor.default_noise(),
//!     20,
//!     reactor.default_cost(),
//! )
//! .unwrap();
//! let mut tree = ControllerKind::Tree.build(&problem);
//! let u = tree.decide(&[0.3, 0.01]).u;
//! assert_eq!(u.len(), 1);
//! assert!(u[0] > 10.0 && u[0] < 30.0);
//! ```

pub mod bench;
pub mod control;
pub mod controller;
pub mod embed;
pub mod error;
pub mod math;
pub mod palette;
pub mod plant;
#[cfg(feature = "plots")]
pub mod plots;
pub mod problem;
pub mod report;
pub mod reproduce;
#[cfg(feature = "rerun")]
pub mod rerun_sink;
pub mod sim;
pub mod sink;
pub mod sweep;
#[cfg(feature = "tui")]
pub mod tui;
pub mod vector;

pub use controller::{Controller, ControllerKind, Decision, Fallbacks};
pub use error::{Error, Result};
pub use problem::{Cost, Plant, Problem};
