//! Simulation: one closed-loop run (docs/ALGORITHMS.md#problem) and the common
//! random numbers that make runs of different controllers comparable.

pub mod montecarlo;
pub mod noise;
pub mod stats;

use std::time::Instant;

use serde::Serialize;

use crate::controller::{Controller, Decision};
use crate::error::{Error, Result};

/// Closed-loop steps of the thesis (Section 4.1).
pub const DEFAULT_STEPS: usize = 10;

/// One closed-loop run: `x_{k+1} = f(x_k, u_k) + w_k`, k = 0..T-1.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Trajectory {
    /// States `x_0..x_T`.
    pub x: Vec<f64>,
    /// Controls `u_0..u_{T-1}`.
    pub u: Vec<f64>,
    /// Stage costs `g(x_k, u_k)`; the terminal cost is `cost - sum(stage_cost)`.
    pub stage_cost: Vec<f64>,
    /// Wall time of each controller call, seconds.
    pub step_time: Vec<f64>,
    /// `C = sum_k g(x_k, u_k) + gN(x_T)`.
    pub cost: f64,
}

/// Runs `controller` in closed loop from `x0` for `noise.len()` steps with the
/// given noise realisation `w_k` (already scaled by sigma).
///
/// Fails only if a control, state or cost becomes non-finite (a plant whose
/// f0 overflows or leaves its domain), with an error naming plant,
/// controller and state.
pub fn closed_loop(controller: &mut dyn Controller, x0: f64, noise: &[f64]) -> Result<Trajectory> {
    let mut traj = Trajectory {
        x: Vec::with_capacity(noise.len() + 1),
        u: Vec::with_capacity(noise.len()),
        stage_cost: Vec::with_capacity(noise.len()),
        step_time: Vec::with_capacity(noise.len()),
        cost: 0.0,
    };
    traj.cost = run(controller, x0, noise, |step| {
        traj.x.push(step.x);
        traj.u.push(step.u);
        traj.stage_cost.push(step.stage_cost);
        traj.step_time.push(step.seconds);
    })?;
    traj.x.push(final_state(controller, &traj, noise));
    Ok(traj)
}

fn final_state(controller: &dyn Controller, traj: &Trajectory, noise: &[f64]) -> f64 {
    match (traj.x.last(), traj.u.last(), noise.last()) {
        (Some(&x), Some(&u), Some(&w)) => controller.problem().plant.f(x, u) + w,
        _ => f64::NAN,
    }
}

/// One step of a closed-loop run, as seen by an observer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    /// Step index k.
    pub k: usize,
    /// Measured state `x_k`.
    pub x: f64,
    /// Applied control `u_k`.
    pub u: f64,
    /// `g(x_k, u_k)`.
    pub stage_cost: f64,
    /// Wall time of the controller call, seconds.
    pub seconds: f64,
    /// The controller's value estimate at `x_k`, if it has one.
    pub value: Option<f64>,
}

/// Runs the closed loop, handing every step to `on_step`, and returns the run
/// cost. Allocates nothing itself (the controllers' workspaces exist).
pub fn run(
    controller: &mut dyn Controller,
    x0: f64,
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
    x0: f64,
    noise: &[f64],
    first: Option<FirstStep>,
    mut on_step: impl FnMut(Step),
) -> Result<f64> {
    if !x0.is_finite() {
        return Err(Error::invalid("x0", format!("{x0} (must be finite)")));
    }
    let problem = controller.problem().clone();
    let mut x = x0;
    let mut total = 0.0;
    for (k, &w) in noise.iter().enumerate() {
        let (d, seconds) = match first {
            Some(f) if k == 0 => (f.decision, f.seconds),
            _ => {
                let t0 = Instant::now();
                let d = controller.decide(x);
                (d, t0.elapsed().as_secs_f64())
            }
        };
        if !d.u.is_finite() {
            return Err(non_finite(
                controller,
                &problem,
                "the control became non-finite",
                x,
            ));
        }
        let g = problem.cost.stage(x, d.u);
        on_step(Step {
            k,
            x,
            u: d.u,
            stage_cost: g,
            seconds,
            value: d.value,
        });
        total += g;
        let next = problem.plant.f(x, d.u) + w;
        if !(next.is_finite() && total.is_finite()) {
            let what = format!("f0(x) + u + w became non-finite at step {k} (u = {})", d.u);
            return Err(non_finite(controller, &problem, &what, x));
        }
        x = next;
    }
    Ok(total + problem.cost.terminal(x))
}

/// The error of a run that left the finite numbers: names plant, controller
/// and state, so that no NaN reaches a report or the screen silently.
fn non_finite(
    controller: &dyn Controller,
    problem: &crate::problem::Problem,
    what: &str,
    x: f64,
) -> Error {
    Error::NonFinite {
        plant: problem.plant.name().to_string(),
        f0: problem.plant.f0_source().to_string(),
        controller: controller.name().to_string(),
        what: what.to_string(),
        x,
    }
}
