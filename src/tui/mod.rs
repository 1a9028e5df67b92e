//! The live dashboard: every selected controller driven by the same
//! noise, sparklines, the execution-time table and the value-function view.
//!
//! - [`app`]: the state (plain data; keys, clicks, ticks and worker reports
//!   change it), with [`keys`] (what each key does) and [`editor`] (the f0
//!   editor's state);
//! - [`ui`]: rendering, `impl Widget for &App`, one widget per view, and the
//!   regions a click can hit;
//! - [`sim`]: the dashboard's worker: every controller on common noise, one
//!   [`crate::sim::step`] at a time, on its own thread;
//! - [`theme`]: the one `THEME`.
//!
//! [`run`] owns the terminal: it checks that stdout is one, restores it on
//! quit, on error and on panic (raw mode turns Ctrl-C into a key, which
//! quits), polls input with a frame-length timeout so drawing never waits on
//! a controller, resolves clicks against the layout (so that `app` needs no
//! `ui`), and forwards the app's commands to the worker.

pub mod app;
pub mod editor;
pub mod keys;
pub mod sim;
pub mod theme;
pub mod ui;

use crate::vector::State;
use std::collections::VecDeque;
use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
use signal_hook::iterator::Signals;

use crossterm::event::{
    self, DisableMouseCapture, EnableMouseCapture, Event, MouseButton, MouseEvent, MouseEventKind,
};
use crossterm::execute;
use ratatui::layout::{Position, Rect};

pub use app::{App, View};
pub use sim::{Command, Report, SimConfig, Simulation, Worker};

use crate::controller::ControllerKind;
use crate::error::{Error, Result};
use crate::problem::Problem;
use crate::sink::{NullSink, Sink};

/// What the dashboard starts with (validated by the command line).
#[derive(Clone, Debug, PartialEq)]
pub struct TuiOptions {
    /// The problem of the first episode.
    pub problem: Problem,
    /// Initial state of every episode.
    pub x0: State,
    /// Seed of the common random numbers.
    pub seed: u64,
    /// Controllers shown at start.
    pub controllers: Vec<ControllerKind>,
    /// Closed-loop steps per episode.
    pub steps: usize,
    /// The options of today's methods (tree, saa).
    pub controller_options: crate::controller::ControllerOptions,
}

/// Time between frames when nothing happens (60 per second).
pub const FRAME: Duration = Duration::from_micros(16_667);

/// Runs the dashboard until the user quits.
pub fn run(opts: TuiOptions) -> Result<()> {
    run_with_sink(opts, Box::new(NullSink), crossbeam::channel::never())
}

/// Runs the dashboard, streaming everything the simulation does to `sink`
/// (e.g. the Rerun viewer; it is finished when the dashboard closes).
/// Messages arriving on `notices` (the sink's warnings) are shown in the
/// hint bar instead of being printed over the screen.
pub fn run_with_sink(
    opts: TuiOptions,
    sink: Box<dyn Sink>,
    notices: crossbeam::channel::Receiver<String>,
) -> Result<()> {
    if !std::io::stdout().is_terminal() {
        return Err(Error::invalid(
            "output",
            "stdout is not a terminal, and the live dashboard needs one; for scripted or \
             piped runs use `mpclab bench` (see `mpclab --help`)",
        ));
    }
    let mut app = App::new(&opts);
    let worker = Worker::spawn(
        app.sim_config(),
        app.speed_steps_per_second(),
        app.paused,
        sink,
    )
    .map_err(|e| io_error("cannot start the simulation thread", e))?;
    // SIGINT, SIGTERM and SIGHUP from outside (kill, a closed terminal) end the
    // loop like `q`, so the guard restores the terminal. In raw mode Ctrl-C
    // arrives as a key instead.
    let stop = Arc::new(AtomicBool::new(false));
    let signals = Signals::new([SIGINT, SIGTERM, SIGHUP])
        .map_err(|e| io_error("cannot install the signal handlers", e))?;
    watch_signals(signals, Arc::clone(&stop))
        .map_err(|e| io_error("cannot start the signal thread", e))?;
    let mut terminal = ratatui::try_init().map_err(|e| io_error("cannot open the terminal", e))?;
    install_panic_hook();
    let _guard = RestoreGuard;
    // Mouse is optional: without it the keys still do everything.
    let _ = execute!(std::io::stdout(), EnableMouseCapture);
    let result = event_loop(&mut terminal, &mut app, &worker, &stop, &notices);
    worker.stop();
    result
}

/// How long a signal's stop may take before the process ends without the
/// event loop.
const STOP_GRACE: Duration = Duration::from_secs(2);

/// On a signal: sets `stop`, which the event loop checks once a frame; if the
/// process is still running [`STOP_GRACE`] later, restores the terminal and
/// exits with status 128 + the signal. The loop may never get there: once
/// the terminal is gone (its window closed), crossterm's event source reads
/// the hung-up tty in a loop that neither returns nor times out
/// (crossterm-rs/crossterm#793), and the dashboard would stay behind,
/// spinning on a core.
fn watch_signals(mut signals: Signals, stop: Arc<AtomicBool>) -> std::io::Result<()> {
    std::thread::Builder::new()
        .name("mpclab-signals".into())
        .spawn(move || {
            if let Some(sig) = signals.forever().next() {
                stop.store(true, Ordering::Relaxed);
                std::thread::sleep(STOP_GRACE);
                restore_terminal();
                std::process::exit(128 + sig);
            }
        })
        .map(|_| ())
}

fn io_error(what: &str, e: std::io::Error) -> Error {
    Error::Io {
        path: what.into(),
        source: e,
    }
}

/// Restores the terminal when dropped (quit, error, unwinding panic).
struct RestoreGuard;

impl Drop for RestoreGuard {
    fn drop(&mut self) {
        restore_terminal();
    }
}

/// Best effort, and silent: the terminal may be gone (its window closed),
/// and then stderr with it, where `ratatui::restore`'s report of the failure
/// would panic.
fn restore_terminal() {
    let _ = execute!(std::io::stdout(), DisableMouseCapture);
    let _ = ratatui::try_restore();
}

/// On top of ratatui's hook (restore, then report): mouse capture off too, and
/// panics of the simulation thread stay off the screen — the worker catches
/// them and the dashboard shows the controller as failed.
fn install_panic_hook() {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if std::thread::current().name() == Some(sim::WORKER_THREAD) {
            return;
        }
        let _ = execute!(std::io::stdout(), DisableMouseCapture);
        previous(info);
    }));
}

impl App {
    /// A mouse event on a screen of size [`App::screen`]: a click is resolved
    /// here against the layout of that size ([`ui::click_regions`]) and
    /// handed to [`App::on_click`]; the wheel changes the speed.
    ///
    /// It lives with the event loop, not in [`app`], so that the state does
    /// not depend on the rendering.
    pub fn on_mouse(&mut self, ev: MouseEvent) {
        match ev.kind {
            MouseEventKind::Down(MouseButton::Left) => {
                let at = Position::new(ev.column, ev.row);
                let target = ui::click_regions(self.screen, self)
                    .into_iter()
                    .find(|(r, _)| r.contains(at))
                    .map(|(_, t)| t);
                if let Some(t) = target {
                    self.on_click(t);
                }
            }
            MouseEventKind::ScrollUp => self.on_wheel(true),
            MouseEventKind::ScrollDown => self.on_wheel(false),
            _ => {}
        }
    }
}

/// Frame timing over the last second.
struct FrameClock {
    frames: VecDeque<Instant>,
    last: Option<Instant>,
    gaps: VecDeque<(Instant, f64)>,
}

impl FrameClock {
    fn new() -> FrameClock {
        FrameClock {
            frames: VecDeque::new(),
            last: None,
            gaps: VecDeque::new(),
        }
    }

    fn frame(&mut self, now: Instant, stats: &mut app::UiStats) {
        let second = Duration::from_secs(1);
        if let Some(last) = self.last {
            self.gaps
                .push_back((now, now.duration_since(last).as_secs_f64() * 1e3));
        }
        self.last = Some(now);
        self.frames.push_back(now);
        while self
            .frames
            .front()
            .is_some_and(|&t| now.duration_since(t) > second)
        {
            self.frames.pop_front();
        }
        while self
            .gaps
            .front()
            .is_some_and(|&(t, _)| now.duration_since(t) > second)
        {
            self.gaps.pop_front();
        }
        if let (Some(first), true) = (self.frames.front(), self.frames.len() > 1) {
            let span = now.duration_since(*first).as_secs_f64();
            if span > 0.25 {
                stats.fps = Some((self.frames.len() - 1) as f64 / span);
            }
        }
        stats.worst_frame_ms = self.gaps.iter().map(|g| g.1).reduce(f64::max);
    }
}

fn event_loop(
    terminal: &mut ratatui::DefaultTerminal,
    app: &mut App,
    worker: &Worker,
    stop: &AtomicBool,
    notices: &crossbeam::channel::Receiver<String>,
) -> Result<()> {
    let draw_error = |e| io_error("cannot draw on the terminal", e);
    let read_error = |e| io_error("cannot read the terminal", e);
    let mut clock = FrameClock::new();
    let mut worker_lost = false;
    let mut pending_input: Option<Instant> = None;
    loop {
        // Everything the worker has sent; the UI never waits for it.
        loop {
            match worker.reports.try_recv() {
                Ok(r) => app.on_report(r),
                Err(crossbeam::channel::TryRecvError::Empty) => break,
                Err(crossbeam::channel::TryRecvError::Disconnected) => {
                    if !worker_lost {
                        worker_lost = true;
                        app.on_worker_lost();
                    }
                    break;
                }
            }
        }
        for notice in notices.try_iter() {
            app.say(notice);
        }
        let now = Instant::now();
        app.on_tick(now);
        let size = terminal.size().map_err(draw_error)?;
        app.screen = Rect::new(0, 0, size.width, size.height);
        terminal
            .draw(|f| f.render_widget(&*app, f.area()))
            .map_err(draw_error)?;
        let drawn = Instant::now();
        clock.frame(drawn, &mut app.ui);
        if let Some(t) = pending_input.take() {
            // Key read to its frame written to the terminal.
            app.ui.key_latency_ms = Some(drawn.duration_since(t).as_secs_f64() * 1e3);
        }
        let next_frame = now + FRAME;

        // Input until the next frame is due; input is drawn at once.
        while pending_input.is_none() {
            let timeout = next_frame.saturating_duration_since(Instant::now());
            if !event::poll(timeout).map_err(read_error)? {
                break;
            }
            while event::poll(Duration::ZERO).map_err(read_error)? {
                match event::read().map_err(read_error)? {
                    Event::Key(k) => app.on_key(k),
                    Event::Mouse(m) => app.on_mouse(m),
                    Event::Resize(..) => {}
                    _ => continue,
                }
                pending_input.get_or_insert_with(Instant::now);
            }
        }
        for cmd in app.take_commands() {
            // A send fails only if the worker is gone, which the report
            // channel already tells.
            let _ = worker.commands.send(cmd);
        }
        if app.should_quit || stop.load(Ordering::Relaxed) {
            return Ok(());
        }
    }
}
