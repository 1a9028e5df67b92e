//! The dashboard's state: plain data, changed by keys ([`App::on_key`]),
//! mouse events, ticks and the worker's [`Report`]s. No terminal code here;
//! what the worker must do is queued as [`Command`]s for the event loop.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crossterm::event::{
    KeyCode, KeyEvent, KeyEventKind, KeyModifiers, MouseButton, MouseEvent, MouseEventKind,
};
use ratatui::layout::Rect;

use super::sim::{Command, Report, SimConfig, StepResult};
use super::TuiOptions;
use crate::controller::{check_plant, ControllerKind, StageView};
use crate::plant::{Expr, ExprError, Origin};
use crate::problem::{Cost, Plant, Problem, MAX_HORIZON};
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
    /// Adaptive grid and spline value functions of a spline-family controller.
    Value,
}

impl View {
    pub const ALL: [View; 2] = [View::Live, View::Value];

    pub fn title(self) -> &'static str {
        match self {
            View::Live => "Live",
            View::Value => "Value function",
        }
    }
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
    pub enabled: bool,
    /// Build time of the controller (static: its table), once built.
    pub built: Option<f64>,
    pub failed: Option<String>,
    /// Episode the trajectory belongs to.
    pub episode: u64,
    /// `x_0..x_{k+1}` of the current episode.
    pub x: Vec<f64>,
    /// `u_0..u_k`.
    pub u: Vec<f64>,
    /// `g(x_0, u_0)..g(x_k, u_k)`.
    pub g: Vec<f64>,
    /// Cost of the current episode so far (with `gN(x_T)` once finished).
    pub cost: f64,
    /// The controller's value estimate at the last measured state.
    pub value: Option<f64>,
    /// Grids and value functions of the last call (spline family).
    pub stages: Option<Vec<StageView>>,
    /// Costs of the finished episodes.
    pub mc: RunningMean,
    /// Recent `decide` wall times, seconds.
    pub times: VecDeque<f64>,
    pub fallbacks: u64,
}

impl ControllerRow {
    fn new(kind: ControllerKind, enabled: bool) -> ControllerRow {
        ControllerRow {
            kind,
            enabled,
            built: None,
            failed: None,
            episode: 0,
            x: Vec::new(),
            u: Vec::new(),
            g: Vec::new(),
            cost: 0.0,
            value: None,
            stages: None,
            mc: RunningMean::default(),
            times: VecDeque::with_capacity(TIMING_WINDOW),
            fallbacks: 0,
        }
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
    pub fn last_decision(&self) -> Option<(f64, f64)> {
        let k = self.u.len().checked_sub(1)?;
        Some((self.x[k], self.u[k]))
    }

    /// Median of the recent `decide` wall times, seconds.
    pub fn median_seconds(&self) -> Option<f64> {
        if self.times.is_empty() {
            return None;
        }
        let times: Vec<f64> = self.times.iter().copied().collect();
        Some(stats::median(&times))
    }

    fn apply(&mut self, episode: u64, r: StepResult, steps: usize, cost: &Cost) {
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
            self.cost += cost.terminal(r.x_next);
        }
        self.value = r.value;
        self.stages = r.stages;
        self.fallbacks = r.fallbacks;
        if self.times.len() == TIMING_WINDOW {
            self.times.pop_front();
        }
        self.times.push_back(r.seconds);
    }
}

/// What the f0 editor says about its text.
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict {
    /// The text parses (Enter still checks it on the states the problem visits).
    Parses,
    /// A syntax error, as [`Expr::parse`] reports it (byte offsets into the text).
    Syntax(ExprError),
    /// Enter was refused: why (the plant check's message, possibly several
    /// lines). The next edit replaces it.
    Rejected(String),
}

/// The one-line editor of `f0` that `f` opens: the text, the cursor, and
/// what parsing (as you type) or checking (on Enter) says about it.
#[derive(Clone, Debug, PartialEq)]
pub struct F0Editor {
    /// The expression being edited.
    pub text: String,
    /// The cursor, in characters from the start (`0..=` the text's length).
    pub cursor: usize,
    pub verdict: Verdict,
}

impl F0Editor {
    /// The editor on `text`, the cursor at its end.
    pub fn new(text: &str) -> F0Editor {
        let mut e = F0Editor {
            text: text.to_string(),
            cursor: text.chars().count(),
            verdict: Verdict::Parses,
        };
        e.parse();
        e
    }

    fn parse(&mut self) {
        self.verdict = match Expr::parse(&self.text) {
            Ok(_) => Verdict::Parses,
            Err(e) => Verdict::Syntax(e),
        };
    }

    /// Byte offset of character `i`.
    fn byte(&self, i: usize) -> usize {
        self.text
            .char_indices()
            .nth(i)
            .map_or(self.text.len(), |(b, _)| b)
    }

    fn len(&self) -> usize {
        self.text.chars().count()
    }

    /// Inserts `c` at the cursor.
    pub fn insert(&mut self, c: char) {
        let b = self.byte(self.cursor);
        self.text.insert(b, c);
        self.cursor += 1;
        self.parse();
    }

    /// Deletes the character before the cursor (Backspace).
    pub fn backspace(&mut self) {
        if self.cursor > 0 {
            self.cursor -= 1;
            let b = self.byte(self.cursor);
            self.text.remove(b);
            self.parse();
        }
    }

    /// Deletes the character under the cursor (Delete).
    pub fn delete(&mut self) {
        if self.cursor < self.len() {
            let b = self.byte(self.cursor);
            self.text.remove(b);
            self.parse();
        }
    }

    /// Moves the cursor by one character, within the text.
    pub fn move_by(&mut self, right: bool) {
        self.cursor = if right {
            (self.cursor + 1).min(self.len())
        } else {
            self.cursor.saturating_sub(1)
        };
    }

    /// Moves the cursor to the start (Home) or the end (End).
    pub fn move_to_end(&mut self, end: bool) {
        self.cursor = if end { self.len() } else { 0 };
    }

    /// The syntax error's span in characters of the text: `(column, width)`,
    /// width at least 1 (a caret after the text for a missing end).
    pub fn error_span(&self) -> Option<(usize, usize)> {
        let Verdict::Syntax(e) = &self.verdict else {
            return None;
        };
        let end = e.position.saturating_add(e.len);
        let column = self
            .text
            .char_indices()
            .take_while(|&(i, _)| i < e.position)
            .count();
        let width = self
            .text
            .char_indices()
            .filter(|&(i, _)| i >= e.position && i < end)
            .count()
            .max(1);
        Some((column, width))
    }

    /// What the editor says, as text: "ok", the syntax error with the
    /// expression and a caret line under the offending span, or why Enter
    /// was refused.
    pub fn feedback(&self) -> String {
        match &self.verdict {
            Verdict::Parses => "ok".to_string(),
            Verdict::Syntax(e) => e.render(&self.text),
            Verdict::Rejected(m) => m.clone(),
        }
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
    pub x0: f64,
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
    /// One row per [`ControllerKind::ALL`] entry, in that order.
    pub rows: Vec<ControllerRow>,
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
    /// The terminal size of the last frame (for mouse hit-testing).
    pub screen: Rect,
    pub should_quit: bool,
    commands: Vec<Command>,
    /// What `p` cycles through: the built-in plants, then the one given on
    /// the command line if it is not one of them.
    pub plants: Vec<Plant>,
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
        let rows = ControllerKind::ALL
            .iter()
            .map(|&k| ControllerRow::new(k, opts.controllers.contains(&k)))
            .collect();
        App {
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
            rows,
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

    /// Handles one key press.
    pub fn on_key(&mut self, key: KeyEvent) {
        if key.kind != KeyEventKind::Press {
            return;
        }
        let ctrl = key.modifiers.contains(KeyModifiers::CONTROL);
        if ctrl && key.code == KeyCode::Char('c') {
            self.should_quit = true;
            return;
        }
        if self.editor.is_some() {
            self.on_editor_key(key);
            return;
        }
        match key.code {
            KeyCode::Char('q') => self.should_quit = true,
            KeyCode::Esc if self.help => self.help = false,
            KeyCode::Esc => self.should_quit = true,
            KeyCode::Char('?') | KeyCode::F(1) => self.help = !self.help,
            KeyCode::Tab | KeyCode::Char('v') => self.next_view(1),
            KeyCode::BackTab => self.next_view(View::ALL.len() - 1),
            KeyCode::Char(' ') => self.set_paused(!self.paused),
            KeyCode::Char('.') => self.single_step(),
            KeyCode::Char('r') => {
                self.restart();
                self.say("reset: episode 1, statistics cleared");
            }
            KeyCode::Char('e') => {
                self.seed = self.seed.wrapping_add(1);
                self.restart();
                self.say(format!("new seed {}", self.seed));
            }
            KeyCode::Char('p') => self.next_plant(),
            KeyCode::Char('f') => self.open_editor(),
            KeyCode::Char('s') => self.step_sigma(false),
            KeyCode::Char('S') => self.step_sigma(true),
            KeyCode::Char('x') => self.step_x0(-1.0),
            KeyCode::Char('X') => self.step_x0(1.0),
            KeyCode::Char('a') => self.scale_a(0.5),
            KeyCode::Char('A') => self.scale_a(2.0),
            KeyCode::Char('c') => self.step_c(-1.0),
            KeyCode::Char('C') => self.step_c(1.0),
            KeyCode::Char('n') => self.step_horizon(false),
            KeyCode::Char('N') => self.step_horizon(true),
            KeyCode::Char('-') | KeyCode::Char('_') => self.set_speed(self.speed.saturating_sub(1)),
            KeyCode::Char('+') | KeyCode::Char('=') => self.set_speed(self.speed + 1),
            KeyCode::Left | KeyCode::Char('[') => self.cycle_selected(false),
            KeyCode::Right | KeyCode::Char(']') => self.cycle_selected(true),
            KeyCode::Char(d @ '0'..='9') => {
                // 1..9 are the first nine controllers, 0 the tenth.
                let i = (d as usize + 10 - '1' as usize) % 10;
                if i < self.rows.len() {
                    self.toggle(i);
                }
            }
            _ => {}
        }
    }

    /// `f`: the f0 editor on the current plant's expression.
    fn open_editor(&mut self) {
        self.help = false;
        self.editor = Some(F0Editor::new(self.problem.plant.f0_source()));
    }

    /// A key while the editor is open: editing, Enter (switch plant) or Esc.
    fn on_editor_key(&mut self, key: KeyEvent) {
        let Some(ed) = self.editor.as_mut() else {
            return;
        };
        let plain = !key
            .modifiers
            .intersects(KeyModifiers::CONTROL | KeyModifiers::ALT | KeyModifiers::SUPER);
        match key.code {
            KeyCode::Esc => {
                self.editor = None;
                self.say("f0 unchanged");
            }
            KeyCode::Enter => self.apply_editor(),
            KeyCode::Backspace => ed.backspace(),
            KeyCode::Delete => ed.delete(),
            KeyCode::Left => ed.move_by(false),
            KeyCode::Right => ed.move_by(true),
            KeyCode::Home => ed.move_to_end(false),
            KeyCode::End => ed.move_to_end(true),
            KeyCode::Char(c) if plain && !c.is_control() => ed.insert(c),
            _ => {}
        }
    }

    /// Enter in the editor: the plant `custom` with the edited f0, the
    /// current sigma and the current plant's initial states, if the text
    /// parses and the plant check accepts it (else the editor stays open and
    /// says why). Replaces an earlier `custom` in the plant menu.
    fn apply_editor(&mut self) {
        let Some(ed) = self.editor.as_mut() else {
            return;
        };
        if matches!(ed.verdict, Verdict::Syntax(_)) {
            return;
        }
        let p = &self.problem;
        let problem = Plant::inline(&ed.text, Some(p.sigma), Some(p.plant.x0_grid()))
            .and_then(|plant| Problem::new(plant, p.sigma, p.horizon, p.cost))
            .and_then(|problem| check_plant(&problem).map(|()| problem));
        let problem = match problem {
            Ok(problem) => problem,
            Err(e) => {
                ed.verdict = Verdict::Rejected(e.to_string());
                return;
            }
        };
        self.editor = None;
        let plant = problem.plant.clone();
        let custom = |q: &Plant| q.name() == plant.name() && *q.origin() == Origin::Inline;
        match self.plants.iter().position(custom) {
            Some(i) => self.plants[i] = plant.clone(),
            None => self.plants.push(plant.clone()),
        }
        self.problem = problem;
        self.restart();
        self.say(format!(
            "plant {plant}: f0 = {}, sigma {}, x0 {}",
            plant.f0_source(),
            self.problem.sigma,
            self.x0
        ));
    }

    /// Handles a mouse event on a screen of size `self.screen`: a click on a
    /// controller row toggles it, a click on a tab opens it, the wheel
    /// changes the speed.
    pub fn on_mouse(&mut self, ev: MouseEvent) {
        match ev.kind {
            MouseEventKind::Down(MouseButton::Left) => {
                match super::ui::hit_test(self, self.screen, ev.column, ev.row) {
                    Some(super::ui::Hit::Row(i)) => self.toggle(i),
                    Some(super::ui::Hit::Tab(v)) => self.view = v,
                    None => {}
                }
            }
            MouseEventKind::ScrollUp => self.set_speed(self.speed + 1),
            MouseEventKind::ScrollDown => self.set_speed(self.speed.saturating_sub(1)),
            _ => {}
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
                let (steps, cost) = (self.steps, self.problem.cost);
                for r in results {
                    if let Some(row) = self.row_mut(r.kind) {
                        row.apply(episode, r, steps, &cost);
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
        let has = |r: &&ControllerRow| r.enabled && r.stages.is_some();
        self.selected
            .and_then(|k| self.rows.iter().filter(has).find(|r| r.kind == k))
            .or_else(|| self.rows.iter().find(has))
    }

    fn cycle_selected(&mut self, forward: bool) {
        let candidates: Vec<ControllerKind> = self
            .rows
            .iter()
            .filter(|r| r.enabled && r.stages.is_some())
            .map(|r| r.kind)
            .collect();
        if candidates.is_empty() {
            self.say("no running controller has a value function (spline family)");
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

    fn next_view(&mut self, by: usize) {
        let i = View::ALL.iter().position(|&v| v == self.view).unwrap_or(0);
        self.view = View::ALL[(i + by) % View::ALL.len()];
    }

    fn set_paused(&mut self, paused: bool) {
        self.paused = paused;
        self.commands.push(Command::Pause(paused));
    }

    fn single_step(&mut self) {
        if !self.paused {
            self.set_paused(true);
        }
        self.commands.push(Command::Step);
    }

    fn set_speed(&mut self, i: usize) {
        let i = i.min(SPEEDS.len() - 1);
        if i != self.speed {
            self.speed = i;
            self.commands.push(Command::Speed(SPEEDS[i]));
        }
    }

    /// Toggles controller `i` (its position in [`ControllerKind::ALL`]).
    pub fn toggle(&mut self, i: usize) {
        let Some(row) = self.rows.get_mut(i) else {
            return;
        };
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
            *row = ControllerRow::new(row.kind, row.enabled);
        }
        self.commands.push(Command::Reset(self.sim_config()));
    }

    /// Replaces the problem if it is valid, restarting; else says why not.
    fn set_problem(&mut self, plant: Plant, sigma: f64, horizon: usize, cost: Cost) {
        match Problem::new(plant, sigma, horizon, cost) {
            Ok(p) => {
                self.problem = p;
                self.restart();
            }
            Err(e) => self.say(e.to_string()),
        }
    }

    fn next_plant(&mut self) {
        let i = self
            .plants
            .iter()
            .position(|p| *p == self.problem.plant)
            .unwrap_or(0);
        let plant = self.plants[(i + 1) % self.plants.len()].clone();
        // The new plant's own scale: its default sigma and first x0 (as the
        // command line defaults).
        self.x0 = plant.x0_grid()[0];
        let p = self.problem.clone();
        let sigma = plant.default_sigma();
        self.set_problem(plant.clone(), sigma, p.horizon, p.cost);
        self.say(format!(
            "plant {plant}: sigma {}, x0 {}",
            self.problem.sigma, self.x0
        ));
    }

    fn step_sigma(&mut self, up: bool) {
        let s = self.problem.sigma;
        let next = if up {
            SIGMAS.iter().copied().find(|&v| v > s * (1.0 + 1e-9))
        } else {
            SIGMAS.iter().rev().copied().find(|&v| v < s * (1.0 - 1e-9))
        };
        match next {
            Some(v) => {
                let p = self.problem.clone();
                self.set_problem(p.plant.clone(), v, p.horizon, p.cost);
                self.say(format!("sigma {v}"));
            }
            None => self.say(format!("sigma stays {s} (end of the list)")),
        }
    }

    /// The x0 step of the plant's grid (0.2 for sine, 2 for shifted-sine).
    fn x0_step(&self) -> f64 {
        let g = self.problem.plant.x0_grid();
        // A plant may list one initial state, or several unevenly: then a
        // tenth of its scale.
        match g.as_slice() {
            [a, b, ..] if (b - a).abs() > 0.0 => (b - a).abs(),
            _ => 0.1 * g.iter().fold(1.0f64, |m, x| m.max(x.abs())),
        }
    }

    /// `x0` and `c` stay within twice the plant's largest |x0| (at least 2).
    fn state_limit(&self) -> f64 {
        let g = self.problem.plant.x0_grid();
        let scale = g.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        2.0 * if scale > 0.0 { scale } else { 1.0 }
    }

    fn step_x0(&mut self, dir: f64) {
        let step = self.x0_step();
        let lim = self.state_limit();
        let x0 = round_tidy(self.x0 + dir * step).clamp(-lim, lim);
        if x0 != self.x0 {
            self.x0 = x0;
            self.restart();
        }
        self.say(format!("x0 {}", self.x0));
    }

    fn scale_a(&mut self, factor: f64) {
        let a = (self.problem.cost.a * factor).clamp(1.0 / 64.0, 64.0);
        let p = self.problem.clone();
        if a != p.cost.a {
            self.set_problem(p.plant.clone(), p.sigma, p.horizon, Cost { a, ..p.cost });
        }
        self.say(format!("a {}", self.problem.cost.a));
    }

    fn step_c(&mut self, dir: f64) {
        let step = self.x0_step() / 2.0;
        let lim = self.state_limit();
        let p = self.problem.clone();
        let c = round_tidy(p.cost.c + dir * step).clamp(-lim, lim);
        if c != p.cost.c {
            self.set_problem(p.plant.clone(), p.sigma, p.horizon, Cost { c, ..p.cost });
        }
        self.say(format!("c {}", self.problem.cost.c));
    }

    fn step_horizon(&mut self, up: bool) {
        let p = self.problem.clone();
        let n = if up {
            (p.horizon + 1).min(MAX_HORIZON)
        } else {
            p.horizon.saturating_sub(1).max(1)
        };
        if n != p.horizon {
            self.set_problem(p.plant.clone(), p.sigma, n, p.cost);
        }
        self.say(format!("horizon N {}", self.problem.horizon));
    }
}

/// `v` rounded to 6 decimals, so repeated steps of 0.2 print as 0.6, not
/// 0.6000000000000001.
fn round_tidy(v: f64) -> f64 {
    let r = (v * 1e6).round() / 1e6;
    if r == 0.0 {
        0.0
    } else {
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f0_editor_moves_and_edits_by_characters() {
        let mut e = F0Editor::new("2*x");
        assert_eq!((e.cursor, &e.verdict), (3, &Verdict::Parses));
        e.move_to_end(false);
        e.insert('π');
        e.insert('*');
        assert_eq!(e.text, "π*2*x");
        assert_eq!(e.cursor, 2);
        e.move_by(false);
        e.backspace();
        assert_eq!((e.text.as_str(), e.cursor), ("*2*x", 0));
        e.backspace();
        assert_eq!(e.text, "*2*x", "nothing before the cursor");
        assert_eq!(e.error_span(), Some((0, 1)));
        e.delete();
        assert_eq!((e.text.as_str(), &e.verdict), ("2*x", &Verdict::Parses));
        e.move_to_end(true);
        e.delete();
        e.move_by(true);
        assert_eq!((e.text.as_str(), e.cursor), ("2*x", 3));
        // A missing end: the caret goes after the text.
        e.insert('*');
        assert_eq!(e.error_span(), Some((4, 1)));
        assert!(e.feedback().ends_with("    ^"), "{}", e.feedback());
    }
}
