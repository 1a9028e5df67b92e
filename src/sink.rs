//! Observers of the simulation: the core pushes what happens into a [`Sink`]
//! and knows nothing about who listens (the dashboard, the Rerun viewer, a
//! file). Every method has a no-op default.

use crate::controller::{ControllerKind, StageView};
use crate::problem::Problem;
use crate::vector::{Control, State};

/// One controller call in a closed loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepEvent {
    pub controller: ControllerKind,
    /// Episode (dashboard) or run index m (benchmark).
    pub episode: u64,
    /// Index of the initial state in the benchmark's x0 list (0 in the dashboard).
    pub x0_index: usize,
    /// Step k of the closed loop.
    pub step: usize,
    /// Measured state x_k.
    pub x: State,
    /// Applied control u_k.
    pub u: Control,
    /// Stage cost g(x_k, u_k).
    pub stage_cost: f64,
    /// Wall time of the controller call, seconds.
    pub seconds: f64,
}

/// One controller's Monte-Carlo estimate over the initial states.
#[derive(Clone, Debug, PartialEq)]
pub struct McSummary<'a> {
    pub problem: &'a Problem,
    pub controller: ControllerKind,
    pub x0: &'a [State],
    pub mean_cost: &'a [f64],
    pub stderr: &'a [f64],
}

/// Receives the simulation's events. Implementations must not block for
/// long: they run on the simulating thread.
pub trait Sink: Send {
    /// The problem changed (a new benchmark case, or the dashboard's settings).
    fn on_problem(&mut self, _problem: &Problem) {}
    /// One closed-loop step of one controller.
    fn on_step(&mut self, _event: &StepEvent) {}
    /// The per-stage grids and value functions of a spline-family call at
    /// closed-loop step `step`.
    fn on_stages(
        &mut self,
        _controller: ControllerKind,
        _episode: u64,
        _step: usize,
        _stages: &[StageView],
    ) {
    }
    /// A finished episode's cost (dashboard) or run cost (benchmark).
    fn on_episode_end(&mut self, _controller: ControllerKind, _episode: u64, _cost: f64) {}
    /// Monte-Carlo estimates over x0 (benchmark).
    fn on_summary(&mut self, _summary: &McSummary<'_>) {}
    /// Everything is done: write out what is buffered. Errors are the
    /// sink's to report (a viewer closing mid-stream must not stop a run).
    fn finish(&mut self) {}
}

/// A sink that drops everything.
#[derive(Clone, Copy, Debug, Default)]
pub struct NullSink;

impl Sink for NullSink {}
