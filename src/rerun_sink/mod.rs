//! The Rerun viewer as a [`Sink`]: streams what the simulation does to a
//! viewer it spawns or connects to, or records it to an `.rrd` file. The core
//! knows nothing about it; `mpclab` (the dashboard) and `mpclab bench` build
//! one from `--rerun spawn | connect[=URL] | save=PATH`.
//!
//! Built with the `rerun` crate [`RERUN_SDK_VERSION`]; the viewer and the
//! `rerun` command-line tool must be the same version
//! (`pip install rerun-sdk==0.36.3` or `cargo install rerun-cli --version 0.36.3 --locked`).
//!
//! # Entity layout
//!
//! Quantity first, then controller, then initial state, so that one view
//! shows one quantity for every controller (a view's contents are entity
//! subtrees) and every recorded trajectory is its own series. `<name>` is
//! [`ControllerKind::name`]; `<i>` indexes the benchmark's x0 list (always 0
//! in the dashboard).
//!
//! | entity | archetype |
//! | --- | --- |
//! | `/problem` | `TextDocument`: plant, its f0, sigma, N, a, c (static, the latest problem); for a plant not of the thesis' form its states, controls, dynamics, parameters, noise, N, Q, R, P, x_ref, u_ref |
//! | `/state/<name>/x0_<i>` | `Scalars` x_k; static `SeriesLines` in the controller's colour |
//! | `/control/<name>/x0_<i>` | `Scalars` u_k |
//! | `/state/<name>/x0_<i>/<state>` | on a plant of several states or controls: `Scalars` of each state, named as the plant names it (and no series on `/state/<name>/x0_<i>` itself) |
//! | `/control/<name>/x0_<i>/<control>` | the same for each control |
//! | `/control/bounds/<control>/lo`, `.../hi` | with bounds on the controls: `Scalars`, each finite bound at every step (a grey line in the control view) |
//! | `/phase_plane/<name>/x0_<i>` | with two states or more: `LineStrips2D`, the episode's (x1_k, x2_k) so far, re-logged every step |
//! | `/phase_plane/x_ref` | `Points2D`: the cost's target (x1, x2), static |
//! | `/stage_cost/<name>/x0_<i>` | `Scalars` g(x_k, u_k) |
//! | `/step_time_us/<name>/x0_<i>` | `Scalars` wall time of the controller call, µs |
//! | `/episode_cost/<name>` | `Scalars` cost of a finished episode (dashboard) or recorded run (bench) |
//! | `/value_function/<name>/x0_<i>/stage_<k>/grid` | `Points2D` (x, J_k(x)) on the adaptive grid `G_k^ext` |
//! | `/value_function/<name>/x0_<i>/stage_<k>/init` | `Points2D` (x, J_k(x)) on `G_k^init` |
//! | `/value_function/<name>/x0_<i>/stage_<k>/spline` | `LineStrips2D`: the spline J_k, sampled |
//! | `/montecarlo/<name>/mean_cost` | `LineStrips2D` (x0, mean cost), static; `/montecarlo/<name>/points` the same as `Points2D`; on a plant of several states the x-axis is the index of x0 in the list |
//! | `/montecarlo/<name>/stderr_band` | `LineStrips2D`: mean ± one standard error (two strips), static |
//! | `/montecarlo/<name>/error_bars` | `LineStrips2D`: one vertical segment mean ± se per x0, static |
//!
//! Timelines (sequences), set on every step and stage entity:
//! - `step`: the closed-loop step k;
//! - `episode`: the dashboard's episode, or the benchmark's run index m;
//! - `tick`: runs on across episodes (episode e starts one past the last
//!   tick of e - 1), so a live time series does not fold every episode onto
//!   the same k; in the benchmark, which records run 0 only, `tick` = `step`;
//! - `x0_index`: the benchmark's initial state i.
//!
//! `/episode_cost` has `episode`, `tick` (the episode's last) and
//! `x0_index`. The Monte-Carlo curves and `/problem` are static: they show on
//! every timeline.
//!
//! The 2-D entities `/value_function/<name>` and `/montecarlo/<name>` carry a
//! static `Transform3D` that flips y, because a 2-D view draws y downwards
//! (image convention) and a cost plot wants it upwards; so does
//! `/phase_plane` (x2 upwards), on a plant of two states or more.
//!
//! # Blueprint
//!
//! Sent with the first problem (or the first event, also into a saved
//! file): a grid of time-series views (state, control, stage cost,
//! controller time), below it a 2-D view of the value functions, a 2-D view
//! of the Monte-Carlo curves, and the episode costs with the problem text;
//! the time panel on `tick`. On a plant of two states or more a 2-D
//! phase-plane view (`/phase_plane`) comes first in that lower row. A later
//! problem that needs the phase plane when the blueprint sent has none (the
//! dashboard switched plant), or names other states, sends it again.
//!
//! # Failure handling
//!
//! Streaming never stops a run. [`open`] warns once and returns a disabled
//! sink when no viewer can be spawned or reached; a viewer that goes away
//! mid-stream gives one warning and later events are dropped. A save path is
//! checked by [`RerunTarget::check`] before any work; the recording goes to
//! a temporary file next to it that [`Sink::finish`] flushes, syncs and
//! renames, so the path holds a complete file or nothing.

mod draw;
mod link;
mod target;

use draw::{problem_markdown, stage_draw, LastStep, PendingStages};
use link::{connect, connection_usable, Link};
pub use target::RerunTarget;

use std::collections::{HashMap, HashSet};
use std::fmt;
use std::os::unix::fs::PermissionsExt as _;
use std::time::Duration;

use rerun::blueprint::{
    Blueprint, BlueprintActivation, ContainerLike, Grid, Horizontal, Spatial2DView,
    TextDocumentView, TimePanel, TimeSeriesView, Vertical,
};
use rerun::{
    Color, LineStrips2D, Points2D, Radius, RecordingStream, Scalars, SeriesLines, TextDocument,
    Transform3D,
};

use crate::controller::{ControllerKind, StageView};
use crate::palette::rgb;
use crate::problem::Problem;
use crate::sink::{McSummary, Sink, StepEvent};

/// The `rerun` crate this module is built with; the viewer and the CLI that
/// read its streams and files must be the same version.
pub const RERUN_SDK_VERSION: &str = "0.36.3";

/// Rerun's default gRPC address (what `rerun` listens on, and `connect` uses).
pub const DEFAULT_URL: &str = "rerun+http://127.0.0.1:9876/proxy";

/// The port of [`DEFAULT_URL`].
const DEFAULT_PORT: u16 = 9876;

/// How long a probe of the viewer's port may take.
const PROBE_TIMEOUT: Duration = Duration::from_secs(1);

/// How long a spawned viewer may take to start listening.
const SPAWN_TIMEOUT: Duration = Duration::from_secs(10);

/// How long the gRPC client may stay in "connecting" before its data is dropped.
const CONNECT_GRACE: Duration = Duration::from_secs(5);

/// How long [`Sink::finish`] waits for a viewer to take the rest of the stream.
const FLUSH_TIMEOUT: Duration = Duration::from_secs(10);

/// Samples per spline strip.
const SPLINE_SAMPLES: usize = 96;

/// The most points of an episode a phase-plane strip holds (the latest):
/// the strip is logged whole at every step, and the cap keeps a long episode
/// (up to 10000 steps) from making that quadratic in its length.
const PHASE_POINTS: usize = 1000;

/// Opens the stream; never fails. When no viewer can be spawned or reached
/// (or the save file cannot be created) it prints one warning to stderr and
/// returns a disabled sink that drops everything.
pub fn open(target: &RerunTarget, app_id: &str) -> RerunSink {
    open_with_warnings(target, app_id, Box::new(|msg| eprintln!("warning: {msg}")))
}

/// [`open`] with the warnings (at most one per sink) sent to `warn` instead
/// of stderr, e.g. to the dashboard's status line.
pub fn open_with_warnings(
    target: &RerunTarget,
    app_id: &str,
    mut warn: Box<dyn FnMut(&str) + Send>,
) -> RerunSink {
    match connect(target, app_id) {
        Ok((rec, link)) => {
            // The blueprint follows with the first problem, which tells
            // whether it has a phase plane.
            let mut sink = RerunSink::disabled();
            sink.warn = warn;
            sink.rec = Some(rec);
            sink.link = link;
            sink
        }
        Err(msg) => {
            warn(&format!("rerun: {msg}; the run goes on without streaming"));
            let mut sink = RerunSink::disabled();
            sink.warn = warn;
            sink.warned = true;
            sink
        }
    }
}

/// The Rerun sink: see the module docs for what it logs where.
pub struct RerunSink {
    rec: Option<RecordingStream>,
    link: Option<Link>,
    warn: Box<dyn FnMut(&str) + Send>,
    warned: bool,
    /// Series whose style (colour, name) is logged.
    styled: HashSet<String>,
    /// The `tick` where each episode starts, and the highest tick so far.
    episode_start: HashMap<u64, i64>,
    last_tick: i64,
    last_step: HashMap<ControllerKind, LastStep>,
    pending: HashMap<ControllerKind, PendingStages>,
    /// Stage count last logged per value-function entity, to clear stale stages.
    stage_count: HashMap<String, usize>,
    /// The blueprint sent, if any: with the phase plane of these two
    /// states, or without one.
    blueprint: Option<Option<[String; 2]>>,
    /// The state and control names of the latest problem.
    names: (Vec<String>, Vec<String>),
    /// The phase-plane strip of each controller and x0.
    phase: HashMap<(ControllerKind, usize), PhaseStrip>,
    /// The finite bounds of the latest problem's controls: `(entity, value)`.
    bound_lines: Vec<(String, f64)>,
}

/// A phase-plane strip: the episode it belongs to and its (x1, x2) so far.
type PhaseStrip = (u64, Vec<[f32; 2]>);

/// The entity path of entry `name` of a series at `base`: `base` itself for
/// the one entry of a thesis' problem, a child per entry otherwise.
fn entry_path(base: &str, vector: bool, name: &str) -> String {
    if vector {
        format!("{base}/{name}")
    } else {
        base.to_string()
    }
}

/// Entry `i`'s name in `names`, else `x1`, `x2`, ... (`prefix` + index).
fn entry_name(names: &[String], len: usize, prefix: &str, i: usize) -> String {
    match names.get(i) {
        Some(n) if names.len() == len => n.clone(),
        _ => format!("{prefix}{}", i + 1),
    }
}

impl RerunSink {
    /// A sink that drops everything (what [`open`] returns on failure).
    pub fn disabled() -> RerunSink {
        RerunSink {
            rec: None,
            link: None,
            warn: Box::new(|msg| eprintln!("warning: {msg}")),
            warned: false,
            styled: HashSet::new(),
            episode_start: HashMap::new(),
            last_tick: -1,
            last_step: HashMap::new(),
            pending: HashMap::new(),
            stage_count: HashMap::new(),
            blueprint: None,
            names: (Vec::new(), Vec::new()),
            bound_lines: Vec::new(),
            phase: HashMap::new(),
        }
    }

    /// Whether events still reach the viewer or file.
    pub fn is_active(&mut self) -> bool {
        self.live().is_some()
    }

    /// The recording, unless the viewer is gone: then one warning, and the
    /// stream is dropped so that later events cost nothing.
    fn live(&mut self) -> Option<&RecordingStream> {
        if let Some(Link::Grpc(grpc)) = &self.link {
            if self.rec.is_some() && !connection_usable(grpc.status()) {
                self.lose("the Rerun viewer went away; streaming stopped, the run goes on");
            }
        }
        self.rec.as_ref()
    }

    fn lose(&mut self, msg: &str) {
        if !self.warned {
            (self.warn)(&format!("rerun: {msg}"));
            self.warned = true;
        }
        // Dropping the stream flushes into a sink that now discards.
        self.rec = None;
        if let Some(Link::Grpc(_)) = self.link {
            self.link = None;
        }
    }

    /// Sends the blueprint unless the one sent already fits: `phase` names
    /// the two states of a phase plane the problem wants (`None`: it wants
    /// none, and one sent before stays). One warning if it cannot be sent.
    fn ensure_blueprint(&mut self, phase: Option<[String; 2]>) {
        let sent = self.blueprint.clone();
        let want = phase.or_else(|| sent.clone().flatten());
        if sent.as_ref() == Some(&want) || self.live().is_none() {
            return;
        }
        let first = sent.is_none();
        match self.send_blueprint(want.as_ref(), first) {
            Ok(()) => self.blueprint = Some(want),
            Err(e) => {
                // Not tried again for this layout: what fails is building
                // it, which would fail the same way.
                self.blueprint = Some(want);
                if !self.warned {
                    (self.warn)(&format!("rerun: could not send the blueprint: {e}"));
                    self.warned = true;
                }
            }
        }
    }

    /// The blueprint (with a phase plane of the states `phase`), and with
    /// the `first` one the static y flips of the 2-D entities.
    fn send_blueprint(
        &mut self,
        phase: Option<&[String; 2]>,
        first: bool,
    ) -> std::result::Result<(), String> {
        let Some(rec) = self.live() else {
            return Ok(());
        };
        let series = |title: &str, origin: &str| -> ContainerLike {
            TimeSeriesView::new(title).with_origin(origin).into()
        };
        let time_series = Grid::new([
            series("state x", "/state"),
            series("control u", "/control"),
            series("stage cost g(x, u)", "/stage_cost"),
            series("controller time (µs)", "/step_time_us"),
        ]);
        let mut second_row: Vec<ContainerLike> = Vec::new();
        if let Some([a, b]) = phase {
            second_row.push(
                Spatial2DView::new(format!("phase plane ({a}, {b})"))
                    .with_origin("/phase_plane")
                    .into(),
            );
        }
        second_row.extend([
            Spatial2DView::new("value functions J_k(x)")
                .with_origin("/value_function")
                .into(),
            Spatial2DView::new("Monte-Carlo mean cost over x0 (± 1 se)")
                .with_origin("/montecarlo")
                .into(),
            Vertical::new([
                series("episode cost", "/episode_cost"),
                TextDocumentView::new("problem")
                    .with_origin("/problem")
                    .into(),
            ])
            .into(),
        ]);
        let root = Vertical::new([time_series.into(), Horizontal::new(second_row).into()]);
        Blueprint::new(root)
            .with_auto_views(false)
            .with_time_panel(TimePanel::new().with_timeline("tick"))
            .send(rec, BlueprintActivation::default())
            .map_err(|e| e.to_string())?;
        let flip = Transform3D::from_scale((1.0, -1.0, 1.0));
        if first {
            for kind in ControllerKind::ALL {
                for root in ["/value_function", "/montecarlo"] {
                    rec.log_static(format!("{root}/{}", kind.name()), &flip)
                        .map_err(|e| e.to_string())?;
                }
            }
        }
        if phase.is_some() {
            rec.log_static("/phase_plane", &flip)
                .map_err(|e| e.to_string())?;
        }
        Ok(())
    }

    /// Adds the step's (x1, x2) to the phase-plane strip of its controller
    /// and x0 (a new strip at a new episode or at step 0) and logs the strip.
    fn log_phase(&mut self, ev: &StepEvent) {
        let kind = ev.controller;
        let point = [ev.x[0] as f32, ev.x[1] as f32];
        let entry = self
            .phase
            .entry((kind, ev.x0_index))
            .or_insert_with(|| (ev.episode, Vec::new()));
        if entry.0 != ev.episode || ev.step == 0 {
            *entry = (ev.episode, Vec::new());
        }
        if point.iter().all(|v| v.is_finite()) {
            if entry.1.len() == PHASE_POINTS {
                entry.1.remove(0);
            }
            entry.1.push(point);
        }
        let strip = entry.1.clone();
        let (r, g, b) = rgb(kind);
        let path = format!("/phase_plane/{}/x0_{}", kind.name(), ev.x0_index);
        let label = format!("{} x0[{}]", kind.name(), ev.x0_index);
        if let Some(rec) = self.live() {
            let _ = rec.log(
                path,
                &LineStrips2D::new([strip])
                    .with_colors([Color::from_rgb(r, g, b)])
                    .with_radii([Radius::new_ui_points(1.0)])
                    .with_labels([label]),
            );
        }
    }

    /// The `tick` of step `step` of `episode`: episode e starts one past the
    /// highest tick before it.
    fn tick(&mut self, episode: u64, step: usize) -> i64 {
        let next = self.last_tick + 1;
        let start = *self.episode_start.entry(episode).or_insert(next);
        let tick = start + step as i64;
        self.last_tick = self.last_tick.max(tick);
        tick
    }

    fn set_time(&mut self, episode: u64, step: usize, x0_index: usize) {
        let tick = self.tick(episode, step);
        let Some(rec) = self.live() else { return };
        rec.set_time_sequence("tick", tick);
        rec.set_time_sequence("episode", episode as i64);
        rec.set_time_sequence("step", step as i64);
        rec.set_time_sequence("x0_index", x0_index as i64);
    }

    fn style_series(&mut self, path: &str, label: &str, kind: ControllerKind) {
        if self.styled.contains(path) {
            return;
        }
        let (r, g, b) = rgb(kind);
        let style = SeriesLines::new()
            .with_colors([Color::from_rgb(r, g, b)])
            .with_names([label.to_string()])
            .with_widths([1.5]);
        if let Some(rec) = self.live() {
            let _ = rec.log_static(path.to_string(), &style);
        }
        self.styled.insert(path.to_string());
    }

    fn log_stages(&mut self, kind: ControllerKind, x0_index: usize, p: &PendingStages) {
        self.set_time(p.episode, p.step, x0_index);
        let base = format!("/value_function/{}/x0_{x0_index}", kind.name());
        let (r, g, b) = rgb(kind);
        let color = Color::from_rgb(r, g, b);
        let faint = Color::from_unmultiplied_rgba(r, g, b, 110);
        let previous = self.stage_count.insert(base.clone(), p.stages.len());
        let Some(rec) = self.live() else { return };
        for s in &p.stages {
            let path = format!("{base}/stage_{}", s.k);
            let _ = rec.log(
                format!("{path}/grid"),
                &Points2D::new(s.grid.iter().copied())
                    .with_colors([color])
                    .with_radii([0.04]),
            );
            let _ = rec.log(
                format!("{path}/init"),
                &Points2D::new(s.init.iter().copied())
                    .with_colors([faint])
                    .with_radii([0.025]),
            );
            let _ = rec.log(
                format!("{path}/spline"),
                &LineStrips2D::new([s.spline.iter().copied()])
                    .with_colors([color])
                    .with_radii([0.01]),
            );
        }
        for k in p.stages.len()..previous.unwrap_or(0) {
            let _ = rec.log(format!("{base}/stage_{k}"), &rerun::Clear::recursive());
        }
    }

    /// Logs the stages held for `kind`, with the x0 of its latest step.
    fn flush_pending(&mut self, kind: ControllerKind) {
        if let Some(p) = self.pending.remove(&kind) {
            let x0 = self.last_step.get(&kind).map_or(0, |s| s.2);
            self.log_stages(kind, x0, &p);
        }
    }

    fn flush_all_pending(&mut self) {
        let kinds: Vec<ControllerKind> = self.pending.keys().copied().collect();
        for kind in kinds {
            self.flush_pending(kind);
        }
    }

    fn close(&mut self) -> std::result::Result<(), String> {
        let rec = self.rec.take();
        let link = self.link.take();
        match (rec, link) {
            (Some(rec), Some(Link::File { temp, path })) => {
                rec.flush_blocking()
                    .map_err(|e| format!("cannot finish {}: {e}", path.display()))?;
                // The file sink writes its footer when the stream is dropped.
                drop(rec);
                // A temporary file is private (0600); the recording is not.
                std::fs::set_permissions(&temp, std::fs::Permissions::from_mode(0o644))
                    .and_then(|()| std::fs::File::open(&temp))
                    .and_then(|f| f.sync_all())
                    .map_err(|e| format!("cannot finish {}: {e}", path.display()))?;
                temp.persist(&path)
                    .map_err(|e| format!("cannot write {}: {}", path.display(), e.error))?;
                Ok(())
            }
            (Some(rec), Some(Link::Grpc(grpc))) => {
                let flushed = if connection_usable(grpc.status()) {
                    rec.flush_with_timeout(FLUSH_TIMEOUT)
                        .map_err(|e| format!("the viewer did not take the whole stream: {e}"))
                } else {
                    Err("the Rerun viewer went away; streaming stopped".to_string())
                };
                drop(rec);
                flushed
            }
            _ => Ok(()),
        }
    }
}

impl Drop for RerunSink {
    fn drop(&mut self) {
        // Unfinished: the stream stops and the temporary file is removed, so
        // a save path never holds a partial recording.
        self.rec = None;
        self.link = None;
    }
}

impl fmt::Debug for RerunSink {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("RerunSink")
            .field("active", &self.rec.is_some())
            .finish_non_exhaustive()
    }
}

impl Sink for RerunSink {
    fn on_problem(&mut self, problem: &Problem) {
        let plant = &problem.plant;
        let owned = |v: Vec<&str>| v.into_iter().map(str::to_string).collect::<Vec<_>>();
        self.names = (owned(plant.state_names()), owned(plant.control_names()));
        // Bounds as grey lines in the control view: a series per finite side.
        let b = &problem.bounds;
        let (mut lines, mut styles) = (Vec::new(), Vec::new());
        for (i, name) in self.names.1.iter().enumerate() {
            for (side, v) in [("lo", b.lo()[i]), ("hi", b.hi()[i])] {
                if v.is_finite() {
                    let path = format!("/control/bounds/{name}/{side}");
                    let style = SeriesLines::new()
                        .with_colors([Color::from_rgb(150, 150, 150)])
                        .with_names([format!("{name} {side} bound")])
                        .with_widths([1.0]);
                    styles.push((path.clone(), style));
                    lines.push((path, v));
                }
            }
        }
        self.bound_lines = lines;
        let phase =
            (problem.states() >= 2).then(|| [self.names.0[0].clone(), self.names.0[1].clone()]);
        self.ensure_blueprint(phase.clone());
        let Some(rec) = self.live() else { return };
        let text = TextDocument::from_markdown(problem_markdown(problem));
        let _ = rec.log_static("/problem", &text);
        for (path, style) in styles {
            let _ = rec.log_static(path, &style);
        }
        if phase.is_some() {
            let x_ref = problem.cost.x_ref();
            let _ = rec.log_static(
                "/phase_plane/x_ref",
                &Points2D::new([[x_ref[0] as f32, x_ref[1] as f32]])
                    .with_radii([Radius::new_ui_points(4.0)])
                    .with_labels(["x_ref"]),
            );
        }
    }

    fn on_step(&mut self, ev: &StepEvent) {
        if self.live().is_none() {
            return;
        }
        let kind = ev.controller;
        self.last_step
            .insert(kind, (ev.episode, ev.step, ev.x0_index));
        if self.pending.contains_key(&kind) {
            // Stages reported for this very step take its x0; older ones
            // the x0 of their own step (the latest before this one).
            self.flush_pending(kind);
        }
        self.ensure_blueprint(None);
        self.set_time(ev.episode, ev.step, ev.x0_index);
        let label = format!("{} x0[{}]", kind.name(), ev.x0_index);
        // One state and one control: the thesis' series, as they always
        // were; otherwise one series per entry, named after it.
        let vector = ev.x.len() > 1 || ev.u.len() > 1;
        let mut values: Vec<(String, String, f64)> = Vec::new();
        let entries = [
            ("state", &ev.x[..], &self.names.0, "x"),
            ("control", &ev.u[..], &self.names.1, "u"),
        ];
        for (quantity, v, names, prefix) in entries {
            let base = format!("/{quantity}/{}/x0_{}", kind.name(), ev.x0_index);
            for (i, &value) in v.iter().enumerate() {
                let name = entry_name(names, v.len(), prefix, i);
                let path = entry_path(&base, vector, &name);
                let label = if vector {
                    format!("{label} {name}")
                } else {
                    label.clone()
                };
                values.push((path, label, value));
            }
        }
        for (quantity, value) in [
            ("stage_cost", ev.stage_cost),
            ("step_time_us", ev.seconds * 1e6),
        ] {
            let path = format!("/{quantity}/{}/x0_{}", kind.name(), ev.x0_index);
            values.push((path, label.clone(), value));
        }
        for (path, label, value) in values {
            self.style_series(&path, &label, kind);
            if let Some(rec) = self.live() {
                let _ = rec.log(path, &Scalars::single(value));
            }
        }
        if let Some(rec) = self.rec.as_ref() {
            for (path, v) in &self.bound_lines {
                let _ = rec.log(path.as_str(), &Scalars::single(*v));
            }
        }
        if ev.x.len() >= 2 {
            self.log_phase(ev);
        }
    }

    fn on_stages(
        &mut self,
        controller: ControllerKind,
        episode: u64,
        step: usize,
        stages: &[StageView],
    ) {
        if self.live().is_none() {
            return;
        }
        self.ensure_blueprint(None);
        self.flush_pending(controller);
        let p = PendingStages {
            episode,
            step,
            stages: stages.iter().map(stage_draw).collect(),
        };
        match self.last_step.get(&controller) {
            // Reported after its step: that step's x0.
            Some(&(e, k, x0)) if (e, k) == (episode, step) => self.log_stages(controller, x0, &p),
            // Reported before its step: wait for the step's x0.
            _ => {
                self.pending.insert(controller, p);
            }
        }
    }

    fn on_episode_end(&mut self, controller: ControllerKind, episode: u64, cost: f64) {
        if self.live().is_none() {
            return;
        }
        self.ensure_blueprint(None);
        self.flush_pending(controller);
        let x0 = self.last_step.get(&controller).map_or(0, |s| s.2);
        let path = format!("/episode_cost/{}", controller.name());
        self.style_series(&path, controller.name(), controller);
        let tick = self.last_tick.max(0);
        let Some(rec) = self.live() else { return };
        rec.reset_time();
        rec.set_time_sequence("tick", tick);
        rec.set_time_sequence("episode", episode as i64);
        rec.set_time_sequence("x0_index", x0 as i64);
        let _ = rec.log(path, &Scalars::single(cost));
    }

    fn on_summary(&mut self, s: &McSummary<'_>) {
        self.ensure_blueprint(None);
        self.flush_all_pending();
        let Some(rec) = self.live() else { return };
        let (r, g, b) = rgb(s.controller);
        let color = Color::from_rgb(r, g, b);
        let faint = Color::from_unmultiplied_rgba(r, g, b, 120);
        // Over x0 itself for one state; over its index in the list for
        // several (a grid of states has no order of its own).
        let scalar = s.x0.iter().all(|x| x.len() == 1);
        let rows: Vec<(f32, f32, f32)> =
            s.x0.iter()
                .enumerate()
                .zip(s.mean_cost)
                .zip(s.stderr)
                .filter(|(((_, x), m), _)| x.is_finite() && m.is_finite())
                .map(|(((i, x), &m), &se)| {
                    (
                        if scalar { x.first() as f32 } else { i as f32 },
                        m as f32,
                        if se.is_finite() { se as f32 } else { 0.0 },
                    )
                })
                .collect();
        let base = format!("/montecarlo/{}", s.controller.name());
        let mean: Vec<[f32; 2]> = rows.iter().map(|&(x, m, _)| [x, m]).collect();
        let upper: Vec<[f32; 2]> = rows.iter().map(|&(x, m, se)| [x, m + se]).collect();
        let lower: Vec<[f32; 2]> = rows.iter().map(|&(x, m, se)| [x, m - se]).collect();
        let bars: Vec<Vec<[f32; 2]>> = rows
            .iter()
            .map(|&(x, m, se)| vec![[x, m - se], [x, m + se]])
            .collect();
        let label = s.controller.name().to_string();
        let _ = rec.log_static(
            format!("{base}/mean_cost"),
            &LineStrips2D::new([mean.iter().copied()])
                .with_colors([color])
                .with_radii([0.02])
                .with_labels([label]),
        );
        let _ = rec.log_static(
            format!("{base}/points"),
            &Points2D::new(mean).with_colors([color]).with_radii([0.04]),
        );
        let _ = rec.log_static(
            format!("{base}/stderr_band"),
            &LineStrips2D::new([upper, lower])
                .with_colors([faint])
                .with_radii([0.01]),
        );
        let _ = rec.log_static(
            format!("{base}/error_bars"),
            &LineStrips2D::new(bars)
                .with_colors([faint])
                .with_radii([0.01]),
        );
    }

    fn finish(&mut self) {
        self.flush_all_pending();
        if self.rec.is_none() {
            return;
        }
        self.ensure_blueprint(None);
        if let Err(msg) = self.close() {
            if !self.warned {
                (self.warn)(&format!("rerun: {msg}"));
                self.warned = true;
            }
        }
    }
}
