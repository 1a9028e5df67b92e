//! Simulation: one closed-loop run (docs/ALGORITHMS.md#problem) and the common
//! random numbers that make runs of different controllers comparable.

pub mod montecarlo;
pub mod noise;
pub mod stats;

use std::time::Instant;

use serde::Serialize;

use crate::controller::{Controller, Decision};
use crate::error::{Error, Result};
use crate::problem::Problem;
use crate::vector::{Control, State};

/// Closed-loop steps of the thesis (Section 4.1).
pub const DEFAULT_STEPS: usize = 10;

/// One closed-loop run: `x_{k+1} = f(x_k, u_k) + w_k`, k = 0..T-1.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Trajectory {
    /// States `x_0..x_T`.
    pub x: Vec<State>,
    /// Controls `u_0..u_{T-1}`.
    pub u: Vec<Control>,
    /// Stage costs `g(x_k, u_k)`; the terminal cost is `cost - sum(stage_cost)`.
    pub stage_cost: Vec<f64>,
    /// Wall time of each controller call, seconds.
    pub step_time: Vec<f64>,
    /// `C = sum_k g(x_k, u_k) + gN(x_T)`.
    pub cost: f64,
}

/// Runs `controller` in closed loop from `x0` with the given noise
/// realisation `w_0, w_1, ...` (already scaled, n numbers per step, step by
/// step: `noise.len() / n` steps).
///
/// Fails only if a control, state or cost becomes non-finite (a plant whose
/// f overflows or leaves its domain), with an error naming plant,
/// controller, step and state.
pub fn closed_loop(
    controller: &mut dyn Controller,
    x0: &[f64],
    noise: &[f64],
) -> Result<Trajectory> {
    let steps = noise.len() / x0.len().max(1);
    let mut traj = Trajectory {
        x: Vec::with_capacity(steps + 1),
        u: Vec::with_capacity(steps),
        stage_cost: Vec::with_capacity(steps),
        step_time: Vec::with_capacity(steps),
        cost: 0.0,
    };
    // x_T; NaN for a run of no steps.
    let mut last = State::from_slice(&vec![f64::NAN; x0.len()]);
    traj.cost = run(controller, x0, noise, |step| {
        traj.x.push(step.x);
        traj.u.push(step.u);
        traj.stage_cost.push(step.stage_cost);
        traj.step_time.push(step.seconds);
        last = step.x_next;
    })?;
    traj.x.push(last);
    Ok(traj)
}

/// One step of a closed-loop run, as seen by an observer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    /// Step index k.
    pub k: usize,
    /// Measured state `x_k`.
    pub x: State,
    /// Applied control `u_k`.
    pub u: Control,
    /// `g(x_k, u_k)`.
    pub stage_cost: f64,
    /// Wall time of the controller call, seconds.
    pub seconds: f64,
    /// The controller's value estimate at `x_k`, if it has one.
    pub value: Option<f64>,
    /// `x_{k+1} = f(x_k, u_k) + w_k`.
    pub x_next: State,
}

/// Step `k` of a closed loop: the controller decides at `x` (only this call
/// is timed, so `seconds` is the controller's own time), and the plant moves
/// to `f(x, u) + w`.
///
/// Fails if the control, the stage cost or the next state is non-finite,
/// with an error naming plant, controller, step and state.
pub fn step(
    controller: &mut dyn Controller,
    problem: &Problem,
    k: usize,
    x: &[f64],
    w: &[f64],
) -> Result<Step> {
    let t0 = Instant::now();
    let decision = controller.decide(x);
    let seconds = t0.elapsed().as_secs_f64();
    apply(controller, problem, k, x, w, decision, seconds)
}

/// The rest of [`step`] once the decision is made (also for a decision
/// reused from an earlier run, see [`FirstStep`]).
fn apply(
    controller: &dyn Controller,
    problem: &Problem,
    k: usize,
    x: &[f64],
    w: &[f64],
    d: Decision,
    seconds: f64,
) -> Result<Step> {
    if !d.u.is_finite() {
        return Err(non_finite(
            controller,
            problem,
            &format!("the control became non-finite at step {k}"),
            x,
        ));
    }
    if problem.is_bounded() && !problem.bounds.contains(&d.u) {
        // Every controller solves within the bounds; a control outside them
        // is a bug, and stops the run rather than reach the plant.
        return Err(Error::Numerical(format!(
            "controller {} returned u = {} outside its bounds {} at step {k}, x = {}",
            controller.name(),
            d.u,
            problem.bounds.text(" x "),
            State::from_slice(x)
        )));
    }
    let (stage_cost, x_next) = transition(problem, x, &d.u, w);
    if !(x_next.is_finite() && stage_cost.is_finite()) {
        return Err(successor_non_finite(controller, problem, k, x, &d.u));
    }
    Ok(Step {
        k,
        x: State::from_slice(x),
        u: d.u,
        stage_cost,
        seconds,
        value: d.value,
        x_next,
    })
}

/// What the plant does under control `u` at `x` with the noise `w`: the
/// stage cost `g(x, u)` and the successor `f(x, u) + w` (not checked for
/// finiteness: [`step`] does that).
pub fn transition(problem: &Problem, x: &[f64], u: &[f64], w: &[f64]) -> (f64, State) {
    // The soft constraints' penalty is part of the cost every controller is
    // measured by (and opt minimises).
    let stage_cost = problem.with_penalty(problem.cost.stage(x, u), x);
    let mut x_next = State::zeros(x.len());
    problem.plant.step(x, u, &mut x_next);
    for (xi, wi) in x_next.iter_mut().zip(w) {
        *xi += wi;
    }
    (stage_cost, x_next)
}

/// The cost at the end of a run from its last state `x_T` (the soft
/// constraints' penalty included), as [`run`] adds it.
pub fn terminal_cost(problem: &Problem, x: &[f64]) -> f64 {
    problem.with_penalty(problem.cost.terminal(x), x)
}

/// Runs the closed loop, handing every step to `on_step`, and returns the run
/// cost. Allocates nothing itself (the controllers' workspaces exist).
/// A step that fails ([`step`]) is not handed on: the run ends with its error.
pub fn run(
    controller: &mut dyn Controller,
    x0: &[f64],
    noise: &[f64],
    on_step: impl FnMut(Step),
) -> Result<f64> {
    run_from(controller, x0, noise, None, on_step)
}

/// The decision at the initial state, computed once and reused by every run
/// from that state (every controller is a function of the measured state, and
/// x0 is the same in all runs), with the time it took.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FirstStep {
    pub decision: Decision,
    pub seconds: f64,
}

/// [`run`], except that with `first` the controller is not called at step 0:
/// the given decision is applied (and reported with its original time).
pub fn run_from(
    controller: &mut dyn Controller,
    x0: &[f64],
    noise: &[f64],
    first: Option<FirstStep>,
    mut on_step: impl FnMut(Step),
) -> Result<f64> {
    let problem = controller.problem().clone();
    let n = problem.states();
    if x0.len() != n {
        return Err(Error::invalid(
            "x0",
            format!(
                "{} entries, but plant '{}' has {n} states ({})",
                x0.len(),
                problem.plant.name(),
                problem.plant.state_names().join(", ")
            ),
        ));
    }
    if let Some(v) = x0.iter().find(|v| !v.is_finite()) {
        return Err(Error::invalid("x0", format!("{v} (must be finite)")));
    }
    let mut x = State::from_slice(x0);
    let mut total = 0.0;
    for (k, w) in noise.chunks_exact(n).enumerate() {
        let s = match first {
            Some(f) if k == 0 => apply(controller, &problem, k, &x, w, f.decision, f.seconds)?,
            _ => step(controller, &problem, k, &x, w)?,
        };
        on_step(s);
        total += s.stage_cost;
        // Finite stage costs can still sum to infinity.
        if !total.is_finite() {
            return Err(successor_non_finite(controller, &problem, k, &x, &s.u));
        }
        x = s.x_next;
    }
    Ok(total + terminal_cost(&problem, &x))
}

/// The error of a run that left the finite numbers: names plant, controller
/// and state, so that no NaN reaches a report or the screen silently.
fn non_finite(controller: &dyn Controller, problem: &Problem, what: &str, x: &[f64]) -> Error {
    Error::non_finite(problem, controller.name(), what, x)
}

/// [`non_finite`] for a step whose successor (or cost) left the finite numbers.
fn successor_non_finite(
    controller: &dyn Controller,
    problem: &Problem,
    k: usize,
    x: &[f64],
    u: &[f64],
) -> Error {
    let what = if problem.plant.is_scalar_affine() {
        format!("f0(x) + u + w became non-finite at step {k} (u = {})", u[0])
    } else {
        format!(
            "f(x, u) + w became non-finite at step {k} (u = {})",
            Control::from_slice(u)
        )
    };
    non_finite(controller, problem, &what, x)
}
