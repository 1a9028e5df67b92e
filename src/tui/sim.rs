//! The dashboard's simulation: every selected controller in closed loop on the
//! same noise, episode after episode, and the worker thread that runs it off
//! the UI thread.
//!
//! [`Simulation`] is plain and synchronous (the tests step it directly);
//! [`Worker`] owns one on its own thread, takes [`Command`]s and sends
//! [`Report`]s over crossbeam channels. The UI only reads reports, so a slow
//! controller call or a static-table build never blocks drawing.

use crate::vector::{Control, State};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::channel::{self, Receiver, RecvTimeoutError, Sender, TryRecvError};

use crate::controller::grid_nd::StageNd;
use crate::controller::opt_nd::Frame;
use crate::controller::{Controller, ControllerKind, ControllerOptions, StageView};
use crate::problem::Problem;
use crate::sim::{self, noise};
use crate::sink::{Sink, StepEvent};

/// Name of the worker thread (the panic hook keeps its panics off the screen;
/// they are reported as a failed controller instead).
pub const WORKER_THREAD: &str = "mpclab-sim";

/// What one episode sequence is run on. A new configuration starts over at
/// episode 0 and is tagged with a new `generation`, so reports still in
/// flight from the old one can be recognised and dropped.
#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    pub problem: Problem,
    pub x0: State,
    pub seed: u64,
    /// Closed-loop steps per episode (T).
    pub steps: usize,
    /// The controllers that run.
    pub enabled: Vec<ControllerKind>,
    pub generation: u64,
    /// The options of today's methods (tree, saa).
    pub controller_options: ControllerOptions,
}

/// Instructions from the UI to the worker.
#[derive(Clone, Debug, PartialEq)]
pub enum Command {
    /// Start over with this configuration (rebuilds every controller).
    Reset(Box<SimConfig>),
    /// Run (true) or stop running (false) one controller. Switched on
    /// mid-episode it catches up on the current episode's noise.
    Enable(ControllerKind, bool),
    /// Closed-loop steps per second; `None` runs as fast as possible.
    Speed(Option<f64>),
    /// Pause (true) or resume (false).
    Pause(bool),
    /// One closed-loop step (used while paused).
    Step,
}

/// One controller's part of one closed-loop step.
#[derive(Clone, Debug)]
pub struct StepResult {
    pub kind: ControllerKind,
    /// Step index k within the episode.
    pub k: usize,
    /// Measured state `x_k`.
    pub x: State,
    /// Applied control `u_k`.
    pub u: Control,
    /// `g(x_k, u_k)`.
    pub stage_cost: f64,
    /// `x_{k+1} = f(x_k, u_k) + w_k`.
    pub x_next: State,
    /// Wall time of the `decide` call, seconds.
    pub seconds: f64,
    /// The controller's own value estimate at `x_k`.
    pub value: Option<f64>,
    /// Grids and value functions of this call (spline family).
    pub stages: Option<Vec<StageView>>,
    /// The same for the grid methods on a plant of one or two states not of
    /// the thesis' form: the grid's coordinates and each stage's tensor grid
    /// and `J_k` on it.
    pub stages_nd: Option<(Frame, Vec<StageNd>)>,
    /// Fallback events so far (docs/ALGORITHMS.md#counters).
    pub fallbacks: u64,
}

/// What the worker tells the UI.
#[derive(Clone, Debug)]
pub enum Report {
    /// A controller was built (static: its table) in `seconds`.
    Built {
        generation: u64,
        kind: ControllerKind,
        seconds: f64,
    },
    /// A controller panicked or diverged; it stays off for this configuration.
    Failed {
        generation: u64,
        kind: ControllerKind,
        message: String,
    },
    /// Results of step `k` of `episode` (0-based; the noise run index).
    Step {
        generation: u64,
        episode: u64,
        k: usize,
        results: Vec<StepResult>,
    },
    /// Episode costs `C = sum g + gN(x_T)` of the controllers that ran all of it.
    EpisodeDone {
        generation: u64,
        episode: u64,
        costs: Vec<(ControllerKind, f64)>,
    },
}

struct Slot {
    kind: ControllerKind,
    enabled: bool,
    failed: bool,
    ctrl: Option<Box<dyn Controller>>,
    /// Current state and cost so far in the episode.
    x: State,
    cost: f64,
}

/// Every controller on the same noise, one step at a time.
pub struct Simulation {
    config: SimConfig,
    slots: Vec<Slot>,
    noise: Vec<f64>,
    episode: u64,
    /// Steps done in the current episode.
    k: usize,
}

impl Simulation {
    /// Episode 0 of `config`; controllers are built by [`Simulation::build_enabled`]
    /// (or on their first step).
    pub fn new(config: SimConfig) -> Simulation {
        let slots = ControllerKind::ALL
            .iter()
            .map(|&kind| Slot {
                kind,
                enabled: config.enabled.contains(&kind),
                failed: false,
                ctrl: None,
                x: config.x0,
                cost: 0.0,
            })
            .collect();
        let mut sim = Simulation {
            noise: vec![0.0; config.steps * config.problem.states()],
            config,
            slots,
            episode: 0,
            k: 0,
        };
        sim.fill_noise();
        sim
    }

    /// The configuration being run.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The current episode (0-based) and the steps done in it.
    pub fn position(&self) -> (u64, usize) {
        (self.episode, self.k)
    }

    fn fill_noise(&mut self) {
        let p = &self.config.problem;
        noise::fill(
            self.config.seed,
            &p.plant,
            &p.noise,
            0,
            self.episode,
            &mut self.noise,
        );
    }

    /// Builds every enabled controller not built yet.
    pub fn build_enabled(&mut self, out: &mut Vec<Report>) {
        for i in 0..self.slots.len() {
            if self.slots[i].enabled {
                self.ensure_built(i, out);
            }
        }
    }

    fn ensure_built(&mut self, i: usize, out: &mut Vec<Report>) -> bool {
        let generation = self.config.generation;
        let problem = &self.config.problem;
        let options = &self.config.controller_options;
        let slot = &mut self.slots[i];
        if slot.failed {
            return false;
        }
        if slot.ctrl.is_some() {
            return true;
        }
        let kind = slot.kind;
        let t0 = Instant::now();
        match catch_unwind(AssertUnwindSafe(|| kind.build_with(problem, options))) {
            Ok(ctrl) => {
                slot.ctrl = Some(ctrl);
                out.push(Report::Built {
                    generation,
                    kind,
                    seconds: t0.elapsed().as_secs_f64(),
                });
                true
            }
            Err(payload) => {
                slot.failed = true;
                out.push(Report::Failed {
                    generation,
                    kind,
                    message: panic_message(payload.as_ref()),
                });
                false
            }
        }
    }

    /// One controller's step `k` from `slot.x`; `None` if it failed (a
    /// panic, or the library's non-finite error): then the controller is
    /// reported failed and stays off, and the others run on.
    fn step_slot(&mut self, i: usize, k: usize, out: &mut Vec<Report>) -> Option<StepResult> {
        if !self.ensure_built(i, out) {
            return None;
        }
        let problem = &self.config.problem;
        let n = problem.states();
        let w = &self.noise[k * n..(k + 1) * n];
        let slot = &mut self.slots[i];
        let x = slot.x;
        let ctrl = slot.ctrl.as_mut()?;
        let stepped = catch_unwind(AssertUnwindSafe(|| {
            sim::step(ctrl.as_mut(), problem, k, &x, w)
        }));
        let s = match stepped {
            Ok(Ok(s)) => s,
            Ok(Err(e)) => return self.fail(i, e.to_string(), out),
            Err(payload) => return self.fail(i, panic_message(payload.as_ref()), out),
        };
        slot.x = s.x_next;
        slot.cost += s.stage_cost;
        Some(StepResult {
            kind: slot.kind,
            k,
            x,
            u: s.u,
            stage_cost: s.stage_cost,
            x_next: s.x_next,
            seconds: s.seconds,
            value: s.value,
            stages: ctrl.stages().map(<[StageView]>::to_vec),
            stages_nd: ctrl
                .stages_nd()
                .map(|(frame, stages)| (*frame, stages.to_vec())),
            fallbacks: ctrl.fallbacks().total(),
        })
    }

    /// Marks controller `i` failed with `message` (dropping it) and reports it.
    fn fail(&mut self, i: usize, message: String, out: &mut Vec<Report>) -> Option<StepResult> {
        let slot = &mut self.slots[i];
        slot.failed = true;
        slot.ctrl = None;
        out.push(Report::Failed {
            generation: self.config.generation,
            kind: slot.kind,
            message,
        });
        None
    }

    /// One closed-loop step of every enabled controller; after the T-th step
    /// the episode's costs, and the next call starts a new episode on fresh
    /// common noise.
    pub fn step(&mut self, out: &mut Vec<Report>) {
        if self.k >= self.config.steps {
            self.episode += 1;
            self.k = 0;
            self.fill_noise();
            for slot in &mut self.slots {
                slot.x = self.config.x0;
                slot.cost = 0.0;
            }
        }
        let k = self.k;
        let mut results = Vec::with_capacity(self.slots.len());
        for i in 0..self.slots.len() {
            if self.slots[i].enabled {
                if let Some(r) = self.step_slot(i, k, out) {
                    results.push(r);
                }
            }
        }
        out.push(Report::Step {
            generation: self.config.generation,
            episode: self.episode,
            k,
            results,
        });
        self.k += 1;
        if self.k == self.config.steps {
            let terminal = self.config.problem.cost;
            let costs = self
                .slots
                .iter()
                .filter(|s| s.enabled && s.ctrl.is_some())
                .map(|s| (s.kind, s.cost + terminal.terminal(&s.x)))
                .collect();
            out.push(Report::EpisodeDone {
                generation: self.config.generation,
                episode: self.episode,
                costs,
            });
        }
    }

    /// Switches a controller on or off. Switched on mid-episode, it replays
    /// the steps done so far on the same noise, so its episode is complete.
    pub fn set_enabled(&mut self, kind: ControllerKind, on: bool, out: &mut Vec<Report>) {
        let Some(i) = self.slots.iter().position(|s| s.kind == kind) else {
            return;
        };
        if self.slots[i].enabled == on {
            return;
        }
        self.slots[i].enabled = on;
        if on {
            self.config.enabled.push(kind);
        } else {
            self.config.enabled.retain(|&k| k != kind);
        }
        if !on {
            return;
        }
        self.slots[i].x = self.config.x0;
        self.slots[i].cost = 0.0;
        if !self.ensure_built(i, out) {
            return;
        }
        // A finished episode (k == T) is not replayed: the next step starts
        // a new one.
        let done = if self.k >= self.config.steps {
            0
        } else {
            self.k
        };
        for k in 0..done {
            match self.step_slot(i, k, out) {
                Some(r) => out.push(Report::Step {
                    generation: self.config.generation,
                    episode: self.episode,
                    k,
                    results: vec![r],
                }),
                None => return,
            }
        }
    }
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "panicked".to_string()
    }
}

/// The simulation on its own thread.
pub struct Worker {
    /// Commands to the worker; dropping it stops the thread.
    pub commands: Sender<Command>,
    /// Reports from the worker.
    pub reports: Receiver<Report>,
    handle: Option<JoinHandle<()>>,
}

/// Reports buffered before the worker waits for the UI to catch up.
const REPORT_CAPACITY: usize = 4096;

impl Worker {
    /// Starts the worker on `config` at `speed` steps per second (`None`: as
    /// fast as possible), paused or not.
    /// Everything the worker does also goes to `sink` (on the worker thread),
    /// which is finished when the worker stops.
    pub fn spawn(
        config: SimConfig,
        speed: Option<f64>,
        paused: bool,
        mut sink: Box<dyn Sink>,
    ) -> std::io::Result<Worker> {
        let (cmd_tx, cmd_rx) = channel::unbounded();
        let (rep_tx, rep_rx) = channel::bounded(REPORT_CAPACITY);
        let handle = std::thread::Builder::new()
            .name(WORKER_THREAD.to_string())
            .spawn(move || {
                worker_loop(config, speed, paused, &cmd_rx, &rep_tx, sink.as_mut());
                sink.finish();
            })?;
        Ok(Worker {
            commands: cmd_tx,
            reports: rep_rx,
            handle: Some(handle),
        })
    }

    /// Stops the worker and waits for it (it finishes at most the step in hand).
    pub fn stop(self) {
        let Worker {
            commands,
            reports,
            handle,
        } = self;
        // Both ends closed: a wait for a command or a send on a full channel
        // returns at once, and the loop ends.
        drop(commands);
        drop(reports);
        if let Some(h) = handle {
            let _ = h.join();
        }
    }
}

/// The worker's state between commands.
struct Pace {
    speed: Option<f64>,
    paused: bool,
    next: Instant,
}

impl Pace {
    /// The next command, or `Timeout` when a step is due first (at once when
    /// running as fast as possible; never while paused).
    fn wait(&self, commands: &Receiver<Command>) -> Result<Command, RecvTimeoutError> {
        if self.paused {
            return commands.recv().map_err(|_| RecvTimeoutError::Disconnected);
        }
        match self.speed {
            None => commands.try_recv().map_err(|e| match e {
                TryRecvError::Empty => RecvTimeoutError::Timeout,
                TryRecvError::Disconnected => RecvTimeoutError::Disconnected,
            }),
            Some(_) => commands.recv_deadline(self.next),
        }
    }

    /// Schedules the step after the one just done.
    fn stepped(&mut self) {
        if let Some(s) = self.speed {
            let now = Instant::now();
            self.next += Duration::from_secs_f64(1.0 / s);
            // After a stall (a slow build), do not burst to catch up.
            if self.next + Duration::from_millis(100) < now {
                self.next = now;
            }
        }
    }
}

fn worker_loop(
    config: SimConfig,
    speed: Option<f64>,
    paused: bool,
    commands: &Receiver<Command>,
    reports: &Sender<Report>,
    sink: &mut dyn Sink,
) {
    sink.on_problem(&config.problem);
    let mut sim = Simulation::new(config);
    let mut out = Vec::new();
    let mut pace = Pace {
        speed,
        paused,
        next: Instant::now(),
    };
    sim.build_enabled(&mut out);
    if !flush(&mut out, reports, sink) {
        return;
    }
    loop {
        match pace.wait(commands) {
            Ok(cmd) => {
                let mut queue = vec![cmd];
                queue.extend(commands.try_iter());
                apply_commands(queue, &mut sim, &mut pace, &mut out, sink);
            }
            Err(RecvTimeoutError::Timeout) => {
                sim.step(&mut out);
                pace.stepped();
            }
            Err(RecvTimeoutError::Disconnected) => return,
        }
        if !flush(&mut out, reports, sink) {
            return;
        }
    }
}

/// Applies every queued command in order; of several resets only the last
/// counts (and the commands before it that it supersedes), so a burst of
/// key presses rebuilds once. Single steps run after the rest.
fn apply_commands(
    queue: Vec<Command>,
    sim: &mut Simulation,
    pace: &mut Pace,
    out: &mut Vec<Report>,
    sink: &mut dyn Sink,
) {
    let last_reset = queue.iter().rposition(|c| matches!(c, Command::Reset(_)));
    let mut steps = 0;
    for (i, cmd) in queue.into_iter().enumerate() {
        match cmd {
            Command::Reset(cfg) if Some(i) == last_reset => {
                sink.on_problem(&cfg.problem);
                *sim = Simulation::new(*cfg);
                steps = 0;
                pace.next = Instant::now();
            }
            Command::Reset(_) => {}
            Command::Enable(kind, on) => {
                if last_reset.is_some_and(|r| r > i) {
                    continue; // superseded by the reset's list
                }
                sim.set_enabled(kind, on, out);
            }
            Command::Speed(s) => {
                pace.speed = s;
                pace.next = Instant::now();
            }
            Command::Pause(p) => {
                pace.paused = p;
                pace.next = Instant::now();
            }
            Command::Step => steps += 1,
        }
    }
    if last_reset.is_some() {
        sim.build_enabled(out);
    }
    for _ in 0..steps {
        sim.step(out);
    }
}

/// Sends the reports to the UI, and what they say to the sink.
fn flush(out: &mut Vec<Report>, reports: &Sender<Report>, sink: &mut dyn Sink) -> bool {
    for r in out.drain(..) {
        match &r {
            Report::Step {
                episode,
                k,
                results,
                ..
            } => {
                for s in results {
                    sink.on_step(&StepEvent {
                        controller: s.kind,
                        episode: *episode,
                        x0_index: 0,
                        step: *k,
                        x: s.x,
                        u: s.u,
                        stage_cost: s.stage_cost,
                        seconds: s.seconds,
                    });
                    if let Some(stages) = &s.stages {
                        sink.on_stages(s.kind, *episode, *k, stages);
                    }
                }
            }
            Report::EpisodeDone { episode, costs, .. } => {
                for &(kind, cost) in costs {
                    sink.on_episode_end(kind, *episode, cost);
                }
            }
            _ => {}
        }
        if reports.send(r).is_err() {
            return false;
        }
    }
    true
}
