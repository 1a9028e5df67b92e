//! The dashboard's state: plain data, changed by keys ([`App::on_key`], in
//! [`super::keys`]), clicks already resolved to a [`Target`], ticks and the
//! worker's [`Report`]s. No terminal code and no layout here; what the
//! worker must do is queued as [`Command`]s for the event loop.

use crate::vector::{Control, State};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

use ratatui::layout::Rect;

pub use super::editor::{F0Editor, Verdict};
use super::sim::{Command, Report, SimConfig, StepResult};
use super::TuiOptions;
use crate::controller::grid_nd::StageNd;
use crate::controller::opt_nd::Frame;
use crate::controller::{ControllerKind, ControllerOptions, StageView};
use crate::problem::{Plant, Problem};
use crate::sim::stats::{self, Welford};

/// Closed-loop steps per second, slow to fast; `None` is "as fast as possible".
pub const SPEEDS: [Option<f64>; 10] = [
    Some(1.0),
    Some(2.0),
    Some(5.0),
    Some(10.0),
    Some(20.0),
    Some(50.0),
    Some(100.0),
    Some(200.0),
    Some(500.0),
    None,
];
/// Index into [`SPEEDS`] at start: 10 steps/s, one thesis episode a second.
pub const DEFAULT_SPEED: usize = 3;
/// The noise levels `s`/`S` step through (both plants' sweeps and a few more).
pub const SIGMAS: [f64; 12] = [
    0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 12.0,
];
/// Controller calls kept per controller for the median step time.
pub const TIMING_WINDOW: usize = 512;
/// How long a status message stays.
const MESSAGE_TTL: Duration = Duration::from_secs(6);

/// The screens the dashboard can show.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum View {
    /// Trajectories, Monte-Carlo costs and execution times.
    Live,
    /// The phase plane of the first two states, large, with the state and
    /// control shown over the steps (plants of two states or more:
    /// [`App::views`]).
    Phase,
    /// Adaptive grid and spline value functions of a spline-family controller.
    Value,
}

impl View {
    /// Every view; a plant offers [`App::views`] of them.
    pub const ALL: [View; 3] = [View::Live, View::Phase, View::Value];

    pub fn title(self) -> &'static str {
        match self {
            View::Live => "Live",
            View::Phase => "Phase plane",
            View::Value => "Value function",
        }
    }
}

/// What a click can land on (the layout that places these is
/// [`super::ui::click_regions`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    /// A controller's row (its index in `ControllerKind::ALL`).
    Row(usize),
    /// A view tab in the header.
    Tab(View),
}

/// The library's running mean ([`Welford`]) as the table reads it: `None`
/// instead of NaN where there are too few samples, so that the screen shows
/// "—".
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RunningMean {
    /// Samples so far (the `n` column).
    pub n: u64,
    welford: Welford,
}

impl RunningMean {
    pub fn push(&mut self, x: f64) {
        self.n += 1;
        self.welford.push(x);
    }

    /// The mean, once there is a sample.
    pub fn mean(&self) -> Option<f64> {
        (self.n > 0).then(|| self.welford.mean())
    }

    /// Standard error `sd / sqrt(n)`, from two samples on.
    pub fn standard_error(&self) -> Option<f64> {
        (self.n > 1).then(|| self.welford.stderr())
    }
}

/// A controller's state as the dashboard shows it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Status {
    Off,
    Building,
    Ready,
    Failed(String),
}

/// Everything shown about one controller.
#[derive(Clone, Debug)]
pub struct ControllerRow {
    pub kind: ControllerKind,
    /// Running: switched on, on a problem the controller supports.
    pub enabled: bool,
    /// Switched on but set aside because the current problem is not one the
    /// controller supports; it runs again on the next problem it supports.
    pub parked: bool,
    /// Build time of the controller (static: its table), once built.
    pub built: Option<f64>,
    pub failed: Option<String>,
    /// Episode the trajectory belongs to.
    pub episode: u64,
    /// `x_0..x_{k+1}` of the current episode.
    pub x: Vec<State>,
    /// `u_0..u_k`.
    pub u: Vec<Control>,
    /// `g(x_0, u_0)..g(x_k, u_k)`.
    pub g: Vec<f64>,
    /// Cost of the current episode so far (with `gN(x_T)` once finished).
    pub cost: f64,
    /// The controller's value estimate at the last measured state.
    pub value: Option<f64>,
    /// Grids and value functions of the last call (spline family).
    pub stages: Option<Vec<StageView>>,
    /// The same for the grid methods off the thesis' form (one or two
    /// states): the grid's coordinates and each stage's tensor grid and `J_k`.
    pub stages_nd: Option<(Frame, Vec<StageNd>)>,
    /// Costs of the finished episodes.
    pub mc: RunningMean,
    /// Recent `decide` wall times, seconds.
    pub times: VecDeque<f64>,
    pub fallbacks: u64,
    /// Steps since the last reset, those whose control was on a bound, and
    /// per state constraint those whose successor violated it.
    pub steps_seen: u64,
    pub at_bound: u64,
    pub violated: [u64; crate::problem::MAX_CONSTRAINTS],
}

impl ControllerRow {
    fn new(kind: ControllerKind, enabled: bool) -> ControllerRow {
        ControllerRow {
            kind,
            enabled,
            parked: false,
            built: None,
            failed: None,
            episode: 0,
            x: Vec::new(),
            u: Vec::new(),
            g: Vec::new(),
            cost: 0.0,
            value: None,
            stages: None,
            stages_nd: None,
            mc: RunningMean::default(),
            times: VecDeque::with_capacity(TIMING_WINDOW),
            fallbacks: 0,
            steps_seen: 0,
            at_bound: 0,
            violated: [0; crate::problem::MAX_CONSTRAINTS],
        }
    }

    /// Whether the value view has something to show for this row: the
    /// scalar spline family's stages, or a grid method's off the thesis' form.
    pub fn has_value_function(&self) -> bool {
        self.stages.is_some() || self.stages_nd.as_ref().is_some_and(|(_, s)| !s.is_empty())
    }

    /// The share of steps that violated constraint `j`, once there are steps.
    pub fn violation_share(&self, j: usize) -> Option<f64> {
        (self.steps_seen > 0).then(|| self.violated[j] as f64 / self.steps_seen as f64)
    }

    /// The share of steps with a control on a bound, once there are steps.
    pub fn bound_share(&self) -> Option<f64> {
        (self.steps_seen > 0).then(|| self.at_bound as f64 / self.steps_seen as f64)
    }

    pub fn status(&self) -> Status {
        match (&self.failed, self.enabled, self.built) {
            (Some(m), true, _) => Status::Failed(m.clone()),
            (_, false, _) => Status::Off,
            (None, true, None) => Status::Building,
            (None, true, Some(_)) => Status::Ready,
        }
    }

    /// The last measured state and the control applied there.
    pub fn last_decision(&self) -> Option<(State, Control)> {
        let k = self.u.len().checked_sub(1)?;
        Some((self.x[k], self.u[k]))
    }

    /// State `i` along the episode: `x_0[i], x_1[i], ...`.
    pub fn state_series(&self, i: usize) -> Vec<f64> {
        self.x.iter().map(|x| x[i]).collect()
    }

    /// Control `j` along the episode.
    pub fn control_series(&self, j: usize) -> Vec<f64> {
        self.u.iter().map(|u| u[j]).collect()
    }

    /// Median of the recent `decide` wall times, seconds.
    pub fn median_seconds(&self) -> Option<f64> {
        if self.times.is_empty() {
            return None;
        }
        let times: Vec<f64> = self.times.iter().copied().collect();
        Some(stats::median(&times))
    }

    fn apply(&mut self, episode: u64, r: StepResult, steps: usize, problem: &Problem) {
        self.steps_seen += 1;
        if problem.is_bounded() && problem.bounds.is_active(&r.u) {
            self.at_bound += 1;
        }
        for (j, c) in problem.constraints.iter().enumerate() {
            if c.violated(&r.x_next) {
                self.violated[j] += 1;
            }
        }
        if self.episode != episode || r.k == 0 || r.k > self.u.len() {
            self.episode = episode;
            self.x.clear();
            self.u.clear();
            self.g.clear();
        }
        self.x.truncate(r.k);
        self.u.truncate(r.k);
        self.g.truncate(r.k);
        self.x.push(r.x);
        self.x.push(r.x_next);
        self.u.push(r.u);
        self.g.push(r.stage_cost);
        self.cost = self.g.iter().sum::<f64>();
        if r.k + 1 == steps {
            self.cost += problem.cost.terminal(&r.x_next);
        }
        self.value = r.value;
        self.stages = r.stages;
        self.stages_nd = r.stages_nd;
        self.fallbacks = r.fallbacks;
        if self.times.len() == TIMING_WINDOW {
            self.times.pop_front();
        }
        self.times.push_back(r.seconds);
    }
}

/// How the UI itself performs, measured by the event loop.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UiStats {
    /// Frames drawn per second over the last second.
    pub fps: Option<f64>,
    /// Longest gap between two frames over the last second, ms.
    pub worst_frame_ms: Option<f64>,
    /// From reading the last key to its frame being drawn, ms.
    pub key_latency_ms: Option<f64>,
}

/// The whole dashboard state.
#[derive(Clone, Debug)]
pub struct App {
    pub problem: Problem,
    pub x0: State,
    pub seed: u64,
    /// Closed-loop steps per episode (T).
    pub steps: usize,
    /// Index into [`SPEEDS`].
    pub speed: usize,
    pub paused: bool,
    pub view: View,
    pub help: bool,
    /// The f0 editor, while it is open (`f`); it takes every key but Ctrl-C.
    pub editor: Option<F0Editor>,
    /// The controller of the value view (when it has a value function).
    pub selected: Option<ControllerKind>,
    /// The stage k whose `J_k` the value view maps over the phase plane
    /// (plants of two states; `k`/`K`), clamped to the horizon when shown.
    pub value_stage: usize,
    /// The options of today's methods, as given on the command line.
    pub controller_options: ControllerOptions,
    /// One row per [`ControllerKind::ALL`] entry, in that order.
    pub rows: Vec<ControllerRow>,
    /// First switched-on row shown when they do not all fit (PgUp/PgDn).
    pub row_scroll: usize,
    /// The state (its index) the one-line rows and the state chart show on a
    /// plant of several states (`i`/`I`).
    pub shown_state: usize,
    /// The control the one-line rows and the control chart show (`u`/`U`).
    pub shown_control: usize,
    /// Tag of the current configuration (see [`SimConfig::generation`]).
    pub generation: u64,
    /// Current episode (0-based noise run index) and steps done in it.
    pub episode: u64,
    pub k: usize,
    /// Episodes finished since the last reset.
    pub episodes_done: u64,
    pub message: Option<String>,
    message_until: Option<Instant>,
    pub ui: UiStats,
    /// The terminal size of the last frame: the event loop resolves clicks
    /// against the layout at this size (see [`App::on_mouse`]).
    pub screen: Rect,
    pub should_quit: bool,
    commands: Vec<Command>,
    /// What `p` cycles through: the built-in plants, then the one given on
    /// the command line if it is not one of them.
    pub plants: Vec<Plant>,
    /// The controls' bounds `b` switches on (the command line's or the
    /// plant's), and whether they are on.
    pub bounds: crate::problem::Bounds,
    pub bounds_on: bool,
}

/// The built-in plants, and `given` after them unless it is one.
pub fn plant_menu(given: &Plant) -> Vec<Plant> {
    let mut plants = Plant::builtins().to_vec();
    if !plants.contains(given) {
        plants.push(given.clone());
    }
    plants
}

impl App {
    /// The dashboard at start, as `opts` asks. Queue empty: the worker is
    /// started from [`App::sim_config`].
    pub fn new(opts: &TuiOptions) -> App {
        // A controller asked for that does not run on the problem waits,
        // parked, for a plant it runs on.
        let rows = ControllerKind::ALL
            .iter()
            .map(|&k| {
                let wanted = opts.controllers.contains(&k);
                let runs = k.supports(&opts.problem).is_ok();
                let mut row = ControllerRow::new(k, wanted && runs);
                row.parked = wanted && !runs;
                row
            })
            .collect();
        App {
            bounds: opts.problem.bounds,
            bounds_on: opts.problem.is_bounded(),
            plants: plant_menu(&opts.problem.plant),
            problem: opts.problem.clone(),
            x0: opts.x0,
            seed: opts.seed,
            steps: opts.steps.max(1),
            speed: DEFAULT_SPEED,
            paused: false,
            view: View::Live,
            help: false,
            editor: None,
            selected: None,
            // Stage 1: the first with a grid (stage 0 is the measured state).
            value_stage: 1,
            rows,
            controller_options: opts.controller_options,
            row_scroll: 0,
            shown_state: 0,
            shown_control: 0,
            generation: 0,
            episode: 0,
            k: 0,
            episodes_done: 0,
            message: None,
            message_until: None,
            ui: UiStats::default(),
            screen: Rect::new(0, 0, 80, 24),
            should_quit: false,
            commands: Vec::new(),
        }
    }

    /// What the worker should run now.
    pub fn sim_config(&self) -> SimConfig {
        SimConfig {
            problem: self.problem.clone(),
            x0: self.x0,
            seed: self.seed,
            steps: self.steps,
            enabled: self.enabled(),
            generation: self.generation,
            controller_options: self.controller_options,
        }
    }

    /// The enabled controllers, in [`ControllerKind::ALL`] order.
    pub fn enabled(&self) -> Vec<ControllerKind> {
        self.rows
            .iter()
            .filter(|r| r.enabled)
            .map(|r| r.kind)
            .collect()
    }

    /// How many controllers are switched on.
    pub fn enabled_count(&self) -> usize {
        self.rows.iter().filter(|r| r.enabled).count()
    }

    /// Whether the dashboard offers `kind` on the current problem: `Err`
    /// says why not ([`ControllerKind::supports`]).
    pub fn offers(&self, kind: ControllerKind) -> Result<(), String> {
        kind.supports(&self.problem)
    }

    /// The rows (indices into [`App::rows`]) of the controllers the current
    /// problem offers, in [`ControllerKind::ALL`] order: every row on the
    /// thesis' problems.
    pub fn offered_rows(&self) -> Vec<usize> {
        (0..self.rows.len())
            .filter(|&i| self.offers(self.rows[i].kind).is_ok())
            .collect()
    }

    /// Whether the plant has more than one state or control (the layouts
    /// that show one of them at a time, or all stacked, and the phase plane).
    pub fn is_vector(&self) -> bool {
        self.problem.states() > 1 || self.problem.controls() > 1
    }

    /// Steps the state (`Some(true)`, forward) or the control shown on the
    /// one-line rows and in the charts, round the plant's list.
    pub(super) fn cycle_shown(&mut self, state: bool, forward: bool) {
        let (names, current) = if state {
            (self.problem.plant.state_names(), self.shown_state)
        } else {
            (self.problem.plant.control_names(), self.shown_control)
        };
        let n = names.len();
        let what = if state { "state" } else { "control" };
        if n < 2 {
            let only = names.first().copied().unwrap_or("?");
            self.say(format!(
                "plant {} has one {what}, {only}: nothing to cycle",
                self.problem.plant
            ));
            return;
        }
        let next = if forward {
            (current + 1) % n
        } else {
            (current + n - 1) % n
        };
        let name = names[next].to_string();
        if state {
            self.shown_state = next;
        } else {
            self.shown_control = next;
        }
        self.say(format!("{what} shown: {name} ({} of {n})", next + 1));
    }

    /// Replaces the problem and starts over: the controllers it does not
    /// support are parked (switched off, and on again on the next problem
    /// that supports them), the parked ones it supports run again. If none
    /// of the selection runs on it, every controller it supports does, so
    /// that a plant switch never leaves an empty dashboard.
    pub(super) fn replace_problem(&mut self, problem: Problem) {
        let dims = (problem.states(), problem.controls());
        if dims != (self.problem.states(), self.problem.controls()) {
            self.shown_state = 0;
            self.shown_control = 0;
        }
        self.problem = problem;
        if !self.views().contains(&self.view) {
            self.view = View::Live;
        }
        for i in 0..self.rows.len() {
            let runs = self.offers(self.rows[i].kind).is_ok();
            let row = &mut self.rows[i];
            if row.enabled && !runs {
                row.enabled = false;
                row.parked = true;
            } else if row.parked && runs {
                row.enabled = true;
                row.parked = false;
            }
        }
        if self.enabled_count() == 0 {
            for i in self.offered_rows() {
                self.rows[i].enabled = true;
            }
        }
        self.restart();
    }

    /// PgUp/PgDn: moves the window of shown rows (clamped when drawn).
    pub fn scroll_rows(&mut self, down: bool) {
        let max = self.enabled_count().saturating_sub(1);
        self.row_scroll = if down {
            (self.row_scroll + 1).min(max)
        } else {
            self.row_scroll.saturating_sub(1)
        };
    }

    /// Steps per second; `None` is as fast as possible.
    pub fn speed_steps_per_second(&self) -> Option<f64> {
        SPEEDS[self.speed]
    }

    /// The commands queued for the worker since the last call.
    pub fn take_commands(&mut self) -> Vec<Command> {
        std::mem::take(&mut self.commands)
    }

    /// Shows a status message (in the hint bar) for a few seconds.
    pub fn say(&mut self, message: impl Into<String>) {
        self.message = Some(message.into());
        self.message_until = Some(Instant::now() + MESSAGE_TTL);
    }

    /// Called once per frame: expires the status message.
    pub fn on_tick(&mut self, now: Instant) {
        if self.message_until.is_some_and(|t| now >= t) {
            self.message = None;
            self.message_until = None;
        }
    }

    /// Applies one report of the worker (reports of an older configuration
    /// are dropped).
    pub fn on_report(&mut self, report: Report) {
        match report {
            Report::Built {
                generation,
                kind,
                seconds,
            } if generation == self.generation => {
                if let Some(row) = self.row_mut(kind) {
                    row.built = Some(seconds);
                }
            }
            Report::Failed {
                generation,
                kind,
                message,
            } if generation == self.generation => {
                self.say(format!("{kind} failed: {message}"));
                if let Some(row) = self.row_mut(kind) {
                    row.failed = Some(message);
                }
            }
            Report::Step {
                generation,
                episode,
                k,
                results,
            } if generation == self.generation => {
                // Catch-up steps of a controller switched on mid-episode carry
                // an older k; the episode position only moves forward.
                if (episode, k + 1) > (self.episode, self.k) {
                    self.episode = episode;
                    self.k = k + 1;
                }
                for r in results {
                    // The rows apart from the problem: both borrowed at once.
                    if let Some(row) = self.rows.iter_mut().find(|row| row.kind == r.kind) {
                        row.apply(episode, r, self.steps, &self.problem);
                    }
                }
            }
            Report::EpisodeDone {
                generation, costs, ..
            } if generation == self.generation => {
                self.episodes_done += 1;
                for (kind, c) in costs {
                    if let Some(row) = self.row_mut(kind) {
                        row.mc.push(c);
                        row.cost = c;
                    }
                }
            }
            _ => {}
        }
    }

    /// The worker has gone (it should not): say so.
    pub fn on_worker_lost(&mut self) {
        self.say("the simulation thread stopped; press q to quit");
    }

    fn row_mut(&mut self, kind: ControllerKind) -> Option<&mut ControllerRow> {
        self.rows.iter_mut().find(|r| r.kind == kind)
    }

    /// The lowest Monte-Carlo mean over the running controllers.
    pub fn best_mean(&self) -> Option<f64> {
        self.rows
            .iter()
            .filter(|r| r.enabled)
            .filter_map(|r| r.mc.mean())
            .filter(|m| m.is_finite())
            .min_by(f64::total_cmp)
    }

    /// `(mean - best) / |best|` in percent.
    pub fn gap_percent(&self, row: &ControllerRow) -> Option<f64> {
        let best = self.best_mean()?;
        let m = row.mc.mean()?;
        (best != 0.0).then(|| 100.0 * (m - best) / best.abs())
    }

    /// The median step time of `init`, the reference of Table 4.3.
    pub fn init_median(&self) -> Option<f64> {
        self.rows
            .iter()
            .find(|r| r.kind == ControllerKind::Init && r.enabled)
            .and_then(ControllerRow::median_seconds)
    }

    /// The controller the value view shows: the selected one if it has a
    /// value function, else the first running one that has.
    pub fn value_row(&self) -> Option<&ControllerRow> {
        let has = |r: &&ControllerRow| r.enabled && r.has_value_function();
        self.selected
            .and_then(|k| self.rows.iter().filter(has).find(|r| r.kind == k))
            .or_else(|| self.rows.iter().find(has))
    }

    pub(super) fn cycle_selected(&mut self, forward: bool) {
        let candidates: Vec<ControllerKind> = self
            .rows
            .iter()
            .filter(|r| r.enabled && r.has_value_function())
            .map(|r| r.kind)
            .collect();
        if candidates.is_empty() {
            self.say(
                "no running controller has a value function (spline family; \
                 with two states also dp11, dp202)",
            );
            return;
        }
        let current = self.value_row().map(|r| r.kind);
        let i = current
            .and_then(|k| candidates.iter().position(|&c| c == k))
            .unwrap_or(0);
        let n = candidates.len();
        let j = if forward {
            (i + 1) % n
        } else {
            (i + n - 1) % n
        };
        self.selected = Some(candidates[j]);
    }

    /// The grid's coordinates and the stages of the value view's controller
    /// when it is a grid method off the thesis' form (one or two states).
    pub fn value_stages_nd(&self) -> Option<(&Frame, &[StageNd])> {
        let row = self.value_row()?;
        if row.stages.is_some() {
            return None;
        }
        row.stages_nd
            .as_ref()
            .map(|(frame, stages)| (frame, stages.as_slice()))
    }

    /// The stage the value view maps, within the stages there are (0..=N).
    pub fn shown_stage(&self, stages: usize) -> usize {
        self.value_stage.min(stages.saturating_sub(1))
    }

    /// `k`/`K`: the next (`forward`) or previous stage of the value view's
    /// map of `J_k`, round 0..=N; only a two-state grid method has one.
    pub(super) fn cycle_stage(&mut self, forward: bool) {
        let n = self
            .value_stages_nd()
            .filter(|(frame, _)| frame.dims() == 2)
            .map_or(0, |(_, stages)| stages.len());
        if n == 0 {
            self.say(
                "k/K step the stage of the value view's J_k map: a grid controller \
                 (spline, dp11, ...) on a plant of two states",
            );
            return;
        }
        let current = self.shown_stage(n);
        let next = if forward {
            (current + 1) % n
        } else {
            (current + n - 1) % n
        };
        self.value_stage = next;
        self.say(format!("value view: stage k = {next} (of 0..{})", n - 1));
    }

    /// The views of the current plant, in Tab order: the phase plane only
    /// with two states or more.
    pub fn views(&self) -> Vec<View> {
        View::ALL
            .into_iter()
            .filter(|&v| v != View::Phase || self.problem.states() >= 2)
            .collect()
    }

    /// The next view (`forward`) or the previous one, round the plant's.
    pub(super) fn next_view(&mut self, forward: bool) {
        let views = self.views();
        let n = views.len();
        let i = views.iter().position(|&v| v == self.view).unwrap_or(0);
        self.view = views[if forward {
            (i + 1) % n
        } else {
            (i + n - 1) % n
        }];
    }

    pub(super) fn set_paused(&mut self, paused: bool) {
        self.paused = paused;
        self.commands.push(Command::Pause(paused));
    }

    pub(super) fn single_step(&mut self) {
        if !self.paused {
            self.set_paused(true);
        }
        self.commands.push(Command::Step);
    }

    pub(super) fn set_speed(&mut self, i: usize) {
        let i = i.min(SPEEDS.len() - 1);
        if i != self.speed {
            self.speed = i;
            self.commands.push(Command::Speed(SPEEDS[i]));
        }
    }

    /// A click, resolved by the event loop to what it landed on: a
    /// controller's row toggles it, a tab opens its view.
    pub fn on_click(&mut self, target: Target) {
        match target {
            Target::Row(i) => self.toggle(i),
            Target::Tab(v) if self.views().contains(&v) => self.view = v,
            Target::Tab(_) => {}
        }
    }

    /// The mouse wheel: faster (up) or slower (down).
    pub fn on_wheel(&mut self, up: bool) {
        if up {
            self.set_speed(self.speed + 1);
        } else {
            self.set_speed(self.speed.saturating_sub(1));
        }
    }

    /// Toggles controller `i` (its position in [`ControllerKind::ALL`]);
    /// one the problem does not support is refused, saying why.
    pub fn toggle(&mut self, i: usize) {
        let Some(kind) = self.rows.get(i).map(|r| r.kind) else {
            return;
        };
        if let Err(why) = self.offers(kind) {
            self.say(format!(
                "{kind} does not run on plant {}: {why}",
                self.problem.plant
            ));
            return;
        }
        let row = &mut self.rows[i];
        row.parked = false;
        row.enabled = !row.enabled;
        let (kind, on) = (row.kind, row.enabled);
        self.commands.push(Command::Enable(kind, on));
        self.say(format!("{kind} {}", if on { "on" } else { "off" }));
    }

    /// Starts over (episode 0, statistics cleared) with the current settings.
    pub fn restart(&mut self) {
        self.generation += 1;
        self.episode = 0;
        self.k = 0;
        self.episodes_done = 0;
        for row in &mut self.rows {
            let parked = row.parked;
            *row = ControllerRow::new(row.kind, row.enabled);
            row.parked = parked;
        }
        self.commands
            .push(Command::Reset(Box::new(self.sim_config())));
    }
}
