//! The dashboard's state machine: keys, worker commands and reports, without
//! a terminal.
#![cfg(feature = "tui")]

use crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use mpclab::problem::Noise;
use mpclab::vector::State;

use mpclab::controller::ControllerKind;
use mpclab::problem::{Plant, Problem, MAX_HORIZON};
use mpclab::tui::app::{App, Status, Verdict, View, DEFAULT_SPEED, SPEEDS};
use mpclab::tui::{Command, Report, Simulation, TuiOptions};

fn options(controllers: &[ControllerKind]) -> TuiOptions {
    TuiOptions {
        problem: Problem::thesis(Plant::sine(), 0.2).unwrap(),
        x0: State::scalar(-1.0),
        seed: 1,
        controllers: controllers.to_vec(),
        steps: 10,
        controller_options: Default::default(),
    }
}

fn key(code: KeyCode) -> KeyEvent {
    KeyEvent::new(code, KeyModifiers::NONE)
}

fn press(app: &mut App, c: char) {
    app.on_key(key(KeyCode::Char(c)));
}

/// Runs the worker's loop synchronously: the app's commands go to a
/// simulation, its reports back to the app.
fn pump(app: &mut App, sim: &mut Simulation, steps: usize) {
    let mut out = Vec::new();
    for cmd in app.take_commands() {
        match cmd {
            Command::Reset(cfg) => {
                *sim = Simulation::new(*cfg);
                sim.build_enabled(&mut out);
            }
            Command::Enable(k, on) => sim.set_enabled(k, on, &mut out),
            Command::Step => sim.step(&mut out),
            Command::Speed(_) | Command::Pause(_) => {}
        }
    }
    for _ in 0..steps {
        sim.step(&mut out);
    }
    for r in out {
        app.on_report(r);
    }
}

fn started(controllers: &[ControllerKind]) -> (App, Simulation) {
    let app = App::new(&options(controllers));
    let mut sim = Simulation::new(app.sim_config());
    let mut out = Vec::new();
    sim.build_enabled(&mut out);
    let mut app = app;
    for r in out {
        app.on_report(r);
    }
    (app, sim)
}

#[test]
fn quit_keys() {
    for k in [key(KeyCode::Char('q')), key(KeyCode::Esc)] {
        let mut app = App::new(&options(&ControllerKind::ALL));
        app.on_key(k);
        assert!(app.should_quit, "{k:?}");
    }
    let mut app = App::new(&options(&ControllerKind::ALL));
    app.on_key(KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL));
    assert!(app.should_quit, "Ctrl-C quits");
    // A key release (kitty protocol, Windows) is not a press.
    let mut app = App::new(&options(&ControllerKind::ALL));
    let mut release = key(KeyCode::Char('q'));
    release.kind = KeyEventKind::Release;
    app.on_key(release);
    assert!(!app.should_quit);
}

#[test]
fn help_opens_and_esc_closes_it_before_quitting() {
    let mut app = App::new(&options(&ControllerKind::ALL));
    press(&mut app, '?');
    assert!(app.help);
    app.on_key(key(KeyCode::Esc));
    assert!(!app.help && !app.should_quit);
    app.on_key(key(KeyCode::F(1)));
    assert!(app.help);
    press(&mut app, '?');
    assert!(!app.help);
}

#[test]
fn pause_single_step_and_speed() {
    let mut app = App::new(&options(&ControllerKind::ALL));
    assert_eq!(app.speed, DEFAULT_SPEED);
    press(&mut app, ' ');
    assert!(app.paused);
    assert_eq!(app.take_commands(), vec![Command::Pause(true)]);
    press(&mut app, ' ');
    assert!(!app.paused);
    assert_eq!(app.take_commands(), vec![Command::Pause(false)]);
    // '.' pauses first, then steps.
    press(&mut app, '.');
    assert!(app.paused);
    assert_eq!(
        app.take_commands(),
        vec![Command::Pause(true), Command::Step]
    );
    press(&mut app, '.');
    assert_eq!(app.take_commands(), vec![Command::Step]);
    for _ in 0..20 {
        press(&mut app, '+');
    }
    assert_eq!(app.speed, SPEEDS.len() - 1);
    assert_eq!(app.speed_steps_per_second(), None, "fastest is max");
    for _ in 0..20 {
        press(&mut app, '-');
    }
    assert_eq!(app.speed, 0);
    let cmds = app.take_commands();
    let changes = (SPEEDS.len() - 1 - DEFAULT_SPEED) + (SPEEDS.len() - 1);
    assert_eq!(cmds.len(), changes, "one command per change");
}

#[test]
fn number_keys_toggle_controllers_in_all_order() {
    let mut app = App::new(&options(&ControllerKind::ALL));
    press(&mut app, '1');
    assert!(!app.rows[0].enabled);
    assert_eq!(app.rows[0].kind, ControllerKind::ALL[0]);
    assert_eq!(
        app.take_commands(),
        vec![Command::Enable(ControllerKind::ALL[0], false)]
    );
    press(&mut app, '1');
    assert!(app.rows[0].enabled);
    let n = ControllerKind::ALL.len();
    // 1..9, then 0, then o: the eleventh.
    press(&mut app, '0');
    assert!(!app.rows[9].enabled);
    press(&mut app, 'o');
    assert!(!app.rows[n - 1].enabled);
    assert_eq!(n, 11);
    // A digit beyond the list does nothing.
    if n < 9 {
        press(&mut app, '9');
        assert!(app.rows.iter().filter(|r| !r.enabled).count() == 1);
    }
}

#[test]
fn problem_keys_change_the_problem_and_reset() {
    let mut app = App::new(&options(&ControllerKind::ALL));
    let g0 = app.generation;
    press(&mut app, 'S');
    assert_eq!(app.problem.sigma(), 0.3);
    assert!(app.generation > g0);
    match app.take_commands().as_slice() {
        [Command::Reset(cfg)] => {
            assert_eq!(cfg.problem.sigma(), 0.3);
            assert_eq!(cfg.generation, app.generation);
            assert_eq!(cfg.enabled, ControllerKind::ALL.to_vec());
        }
        other => panic!("{other:?}"),
    }
    press(&mut app, 's');
    press(&mut app, 's');
    assert_eq!(app.problem.sigma(), 0.1);
    press(&mut app, 'X');
    assert_eq!(app.x0.first(), -0.8);
    press(&mut app, 'x');
    press(&mut app, 'x');
    assert_eq!(app.x0.first(), -1.2);
    press(&mut app, 'A');
    assert_eq!(app.problem.cost.a(), 4.0);
    press(&mut app, 'a');
    press(&mut app, 'a');
    assert_eq!(app.problem.cost.a(), 1.0);
    press(&mut app, 'C');
    assert_eq!(app.problem.cost.c(), 0.1);
    press(&mut app, 'N');
    assert_eq!(app.problem.horizon, 6);
    for _ in 0..20 {
        press(&mut app, 'N');
    }
    assert_eq!(app.problem.horizon, MAX_HORIZON);
    for _ in 0..20 {
        press(&mut app, 'n');
    }
    assert_eq!(app.problem.horizon, 1);
    // Plant switch: the new plant's default sigma and first x0.
    press(&mut app, 'p');
    assert_eq!(app.problem.plant, Plant::shifted_sine());
    assert_eq!(app.problem.sigma(), Plant::shifted_sine().default_sigma());
    assert_eq!(app.x0.first(), -10.0);
    // Then the shipped examples, and round to the first again.
    press(&mut app, 'p');
    assert_eq!(app.problem.plant.name(), "bistable");
    assert_eq!(app.x0.first(), -3.0);
    for _ in 0..Plant::builtins().len() - 2 {
        press(&mut app, 'p');
    }
    assert_eq!(app.problem.plant, Plant::sine());
    // New seed.
    let seed = app.seed;
    press(&mut app, 'e');
    assert_eq!(app.seed, seed + 1);
}

#[test]
fn views_switch_with_tab() {
    let mut app = App::new(&options(&ControllerKind::ALL));
    assert_eq!(app.view, View::Live);
    app.on_key(key(KeyCode::Tab));
    assert_eq!(app.view, View::Value);
    press(&mut app, 'v');
    assert_eq!(app.view, View::Live);
    app.on_key(key(KeyCode::BackTab));
    assert_eq!(app.view, View::Value);
}

#[test]
fn reports_fill_trajectories_and_monte_carlo_statistics() {
    let (mut app, mut sim) = started(&ControllerKind::ALL);
    assert!(app.rows.iter().all(|r| r.status() == Status::Ready));
    pump(&mut app, &mut sim, 3);
    assert_eq!((app.episode, app.k), (0, 3));
    for r in &app.rows {
        assert_eq!(r.u.len(), 3);
        assert_eq!(r.x.len(), 4);
        assert_eq!(r.x[0].first(), -1.0);
        assert_eq!(r.mc.n, 0);
    }
    // Common noise: the first step of every controller starts at x0, and the
    // next state differs only by the control.
    let w: Vec<f64> = app
        .rows
        .iter()
        .map(|r| r.x[1].first() - Plant::sine().f(r.x[0].first(), r.u[0].first()))
        .collect();
    assert!(w.iter().all(|&wi| (wi - w[0]).abs() < 1e-12), "{w:?}");
    pump(&mut app, &mut sim, 7 + 10 * 4);
    assert_eq!(app.episodes_done, 5);
    for r in &app.rows {
        assert_eq!(r.mc.n, 5);
        assert!(r.mc.mean().unwrap().is_finite());
        assert!(r.mc.standard_error().unwrap() > 0.0);
        assert!(r.median_seconds().unwrap() > 0.0);
    }
    let best = app.best_mean().unwrap();
    let gaps: Vec<f64> = app.rows.iter().filter_map(|r| app.gap_percent(r)).collect();
    assert!(gaps.iter().all(|&g| g >= 0.0));
    assert!(gaps.contains(&0.0), "the best has gap 0");
    assert!(best > 0.0);
    // Episode costs are the closed-loop costs of mpclab::sim on the same noise.
    let mut noise = vec![0.0; 10];
    mpclab::sim::noise::fill(
        1,
        &Plant::sine(),
        &Noise::scalar(0.2).unwrap(),
        0,
        0,
        &mut noise,
    );
    let mut init = ControllerKind::Init.build(&app.problem);
    let traj = mpclab::sim::closed_loop(init.as_mut(), &[-1.0], &noise).unwrap();
    let (mut a, mut s2) = started(&[ControllerKind::Init]);
    pump(&mut a, &mut s2, 10);
    assert!((a.rows[0].mc.mean().unwrap() - traj.cost).abs() < 1e-12);
    assert_eq!(a.rows[0].u, traj.u);
}

#[test]
fn switched_on_mid_episode_a_controller_catches_up() {
    let (mut app, mut sim) = started(&[ControllerKind::Init]);
    pump(&mut app, &mut sim, 4);
    let i = ControllerKind::ALL
        .iter()
        .position(|&k| k == ControllerKind::Dp11)
        .unwrap();
    app.toggle(i);
    pump(&mut app, &mut sim, 0);
    assert_eq!(app.rows[i].u.len(), 4, "replayed steps 0..3");
    assert_eq!(app.k, 4, "the episode does not move");
    pump(&mut app, &mut sim, 6);
    assert_eq!(app.rows[i].mc.n, 1);
    assert_eq!(app.rows[0].mc.n, 1);
    // Switched off: no more episodes counted.
    app.toggle(i);
    pump(&mut app, &mut sim, 10);
    assert_eq!(app.rows[i].mc.n, 1);
    assert_eq!(app.rows[0].mc.n, 2);
    assert_eq!(app.rows[i].status(), Status::Off);
}

#[test]
fn reports_of_an_old_configuration_are_dropped() {
    let (mut app, mut sim) = started(&[ControllerKind::Init]);
    let mut out = Vec::new();
    sim.step(&mut out);
    press(&mut app, 'S'); // new generation
    for r in out {
        app.on_report(r);
    }
    assert!(app.rows[0].u.is_empty());
    assert_eq!(app.k, 0);
    assert_eq!(app.rows[0].status(), Status::Building);
    pump(&mut app, &mut sim, 1);
    assert_eq!(app.rows[0].status(), Status::Ready);
    assert_eq!(app.rows[0].u.len(), 1);
}

#[test]
fn a_failed_controller_is_shown_not_fatal() {
    let mut app = App::new(&options(&[ControllerKind::Init]));
    app.on_report(Report::Failed {
        generation: app.generation,
        kind: ControllerKind::Init,
        message: "boom".into(),
    });
    assert_eq!(app.rows[0].status(), Status::Failed("boom".into()));
    assert!(app.message.as_deref().unwrap().contains("boom"));
}

#[test]
fn value_view_follows_the_spline_family() {
    let (mut app, mut sim) = started(&ControllerKind::ALL);
    pump(&mut app, &mut sim, 2);
    let with_stages: Vec<ControllerKind> = app
        .rows
        .iter()
        .filter(|r| r.stages.is_some())
        .map(|r| r.kind)
        .collect();
    assert!(with_stages.contains(&ControllerKind::Spline));
    assert!(!with_stages.contains(&ControllerKind::Init));
    assert_eq!(app.value_row().unwrap().kind, with_stages[0]);
    app.on_key(key(KeyCode::Right));
    assert_eq!(app.value_row().unwrap().kind, with_stages[1]);
    app.on_key(key(KeyCode::Left));
    app.on_key(key(KeyCode::Left));
    assert_eq!(app.value_row().unwrap().kind, *with_stages.last().unwrap());
}

#[test]
fn mouse_clicks_toggle_rows_and_open_tabs() {
    use crossterm::event::{MouseButton, MouseEvent, MouseEventKind};
    use ratatui::layout::Rect;
    let click = |column, row| MouseEvent {
        kind: MouseEventKind::Down(MouseButton::Left),
        column,
        row,
        modifiers: KeyModifiers::NONE,
    };
    let mut app = App::new(&options(&ControllerKind::ALL));
    // Tall enough for all eleven rows in both tables (80x24 condenses, below).
    app.screen = Rect::new(0, 0, 80, 30);
    // Header line 0, table border 1, column titles 2: the first row is line 3.
    app.on_mouse(click(10, 3));
    assert!(!app.rows[0].enabled);
    app.on_mouse(click(10, 4));
    assert!(!app.rows[1].enabled);
    // The same rows in the statistics table below.
    let second = 3 + ControllerKind::ALL.len() as u16 + 3;
    app.on_mouse(click(10, second));
    assert!(app.rows[0].enabled);
    // Borders and titles do nothing.
    app.on_mouse(click(10, 1));
    app.on_mouse(click(10, 2));
    assert_eq!(app.rows.iter().filter(|r| !r.enabled).count(), 1);
    // Wide enough for the tabs: "Value function" is at the right end.
    app.screen = Rect::new(0, 0, 160, 48);
    app.on_mouse(click(150, 0));
    assert_eq!(app.view, View::Value);
    app.on_mouse(MouseEvent {
        kind: MouseEventKind::ScrollUp,
        ..click(0, 0)
    });
    assert_eq!(app.speed, DEFAULT_SPEED + 1);
}

fn type_text(app: &mut App, text: &str) {
    for c in text.chars() {
        press(app, c);
    }
}

#[test]
fn f0_editor_parses_as_you_type_and_enter_switches_to_the_custom_plant() {
    let mut app = App::new(&options(&ControllerKind::ALL));
    app.take_commands();
    press(&mut app, 'f');
    let ed = app.editor.as_ref().expect("f opens the editor");
    assert_eq!(ed.text, "sin(3*pi/4*x)", "prefilled with the plant's f0");
    assert_eq!(ed.cursor, ed.text.len());
    assert_eq!(ed.verdict, Verdict::Parses);
    assert_eq!(ed.feedback(), "ok");
    // Home, then Delete everything; End and Backspace on an empty line are no-ops.
    app.on_key(key(KeyCode::Home));
    for _ in 0.."sin(3*pi/4*x)".len() {
        app.on_key(key(KeyCode::Delete));
    }
    app.on_key(key(KeyCode::End));
    app.on_key(key(KeyCode::Backspace));
    assert_eq!(app.editor.as_ref().unwrap().text, "");
    type_text(&mut app, "0.5*x +* x");
    let ed = app.editor.as_ref().unwrap();
    let Verdict::Syntax(e) = &ed.verdict else {
        panic!("{:?}", ed.verdict)
    };
    assert_eq!(e.position, 7, "{e:?}");
    assert_eq!(ed.error_span(), Some((7, 1)));
    let feedback = ed.feedback();
    let lines: Vec<&str> = feedback.lines().collect();
    assert_eq!(lines.len(), 3, "{feedback}");
    assert_eq!(lines[0], e.message);
    assert_eq!(lines[1], "    0.5*x +* x");
    assert_eq!(lines[2], format!("    {}^", " ".repeat(7)), "{feedback}");
    // Enter on a syntax error changes nothing: the editor stays open.
    app.on_key(key(KeyCode::Enter));
    assert!(app.editor.is_some());
    assert_eq!(app.problem.plant, Plant::sine());
    assert!(app.take_commands().is_empty());
    // Fix it: two left, Backspace removes the '*'; Right and Left move.
    app.on_key(key(KeyCode::Left));
    app.on_key(key(KeyCode::Left));
    app.on_key(key(KeyCode::Backspace));
    app.on_key(key(KeyCode::Right));
    app.on_key(key(KeyCode::Left));
    let ed = app.editor.as_ref().unwrap();
    assert_eq!(ed.text, "0.5*x + x");
    assert_eq!(ed.cursor, 7);
    assert_eq!(ed.verdict, Verdict::Parses);
    let (g0, x0) = (app.generation, app.x0);
    app.on_key(key(KeyCode::Enter));
    assert!(app.editor.is_none(), "Enter closes the editor");
    assert_eq!(app.problem.plant.name(), "custom");
    assert_eq!(app.problem.plant.f0_source(), "0.5*x + x");
    assert_eq!(app.problem.plant.f0(2.0), 3.0);
    assert_eq!(app.problem.sigma(), 0.2, "the current sigma");
    assert_eq!(app.problem.plant.sigmas(), &[0.2]);
    assert_eq!(app.problem.plant.x0_values(), Plant::sine().x0_values());
    assert_eq!(app.x0, x0);
    assert!(app.generation > g0, "a reset");
    match app.take_commands().as_slice() {
        [Command::Reset(cfg)] => assert_eq!(cfg.problem, app.problem),
        other => panic!("{other:?}"),
    }
    let n = Plant::builtins().len();
    assert_eq!(app.plants.len(), n + 1);
    assert_eq!(app.plants[n], app.problem.plant);
    // p comes round to it again; a second custom plant replaces the first.
    press(&mut app, 'p');
    assert_eq!(app.problem.plant, Plant::sine());
    for _ in 0..n {
        press(&mut app, 'p');
    }
    assert_eq!(app.problem.plant.f0_source(), "0.5*x + x");
    assert_eq!(app.problem.sigma(), 0.2, "its own sigma");
    press(&mut app, 'f');
    type_text(&mut app, " - 1");
    app.on_key(key(KeyCode::Enter));
    assert_eq!(app.problem.plant.f0_source(), "0.5*x + x - 1");
    assert_eq!(app.plants.len(), n + 1, "replaced, not piled up");
    assert_eq!(app.plants[n], app.problem.plant);
}

#[test]
fn f0_editor_takes_every_key_but_ctrl_c_and_esc_cancels() {
    let mut app = App::new(&options(&ControllerKind::ALL));
    app.take_commands();
    let before = app.problem.clone();
    press(&mut app, 'f');
    type_text(&mut app, "q p1 ?");
    app.on_key(KeyEvent::new(KeyCode::Char('X'), KeyModifiers::SHIFT));
    assert!(!app.should_quit, "q is text");
    assert!(!app.help && !app.paused);
    assert!(app.rows.iter().all(|r| r.enabled));
    assert_eq!(app.editor.as_ref().unwrap().text, "sin(3*pi/4*x)q p1 ?X");
    // Other Ctrl keys are not text.
    app.on_key(KeyEvent::new(KeyCode::Char('a'), KeyModifiers::CONTROL));
    assert_eq!(app.editor.as_ref().unwrap().text, "sin(3*pi/4*x)q p1 ?X");
    app.on_key(key(KeyCode::Esc));
    assert!(app.editor.is_none(), "Esc closes the editor");
    assert!(!app.should_quit, "and does not quit");
    assert_eq!(app.problem, before);
    assert!(app.take_commands().is_empty(), "no reset");
    // Opened again, it starts from the plant's f0, not the cancelled text.
    press(&mut app, 'f');
    assert_eq!(app.editor.as_ref().unwrap().text, "sin(3*pi/4*x)");
    app.on_key(KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL));
    assert!(app.should_quit, "Ctrl-C still quits");
}

#[test]
fn f0_editor_keeps_an_f0_the_plant_check_rejects() {
    let mut app = App::new(&options(&ControllerKind::ALL));
    app.take_commands();
    press(&mut app, 'f');
    app.on_key(key(KeyCode::Home));
    for _ in 0..20 {
        app.on_key(key(KeyCode::Delete));
    }
    type_text(&mut app, "ln(x)");
    assert_eq!(app.editor.as_ref().unwrap().verdict, Verdict::Parses);
    app.on_key(key(KeyCode::Enter));
    let ed = app.editor.as_ref().expect("stays open");
    let Verdict::Rejected(msg) = &ed.verdict else {
        panic!("{:?}", ed.verdict)
    };
    assert!(msg.contains("ln(x)") && msg.contains("custom"), "{msg}");
    assert_eq!(&ed.feedback(), msg);
    assert_eq!(app.problem.plant, Plant::sine());
    assert!(app.take_commands().is_empty());
    assert_eq!(app.plants.len(), Plant::builtins().len());
    // The next edit parses again.
    type_text(&mut app, "+1");
    assert_eq!(app.editor.as_ref().unwrap().verdict, Verdict::Parses);
    app.on_key(key(KeyCode::Esc));
    assert!(app.editor.is_none());
}

#[test]
fn at_80x24_the_rows_condense_and_scroll_and_none_is_cut_silently() {
    use mpclab::tui::app::Target;
    use mpclab::tui::ui::click_regions;
    use ratatui::layout::Rect;
    let rows_of = |app: &App| -> Vec<usize> {
        let mut v: Vec<usize> = click_regions(Rect::new(0, 0, 80, 24), app)
            .into_iter()
            .filter_map(|(_, t)| match t {
                Target::Row(i) => Some(i),
                _ => None,
            })
            .collect();
        v.dedup();
        v
    };
    // The dashboard's default selection: eight rows, which fit both tables.
    let default: Vec<ControllerKind> = "init,spline,dp11,static,tree,saa,moments,opt"
        .split(',')
        .map(|n| ControllerKind::from_name(n).unwrap())
        .collect();
    let mut app = App::new(&options(&default));
    let shown = rows_of(&app);
    let on: Vec<usize> = (0..11).filter(|&i| app.rows[i].enabled).collect();
    assert_eq!(shown.len(), 2 * 8, "both tables: {shown:?}");
    assert_eq!(&shown[..8], &on[..], "the switched-on rows, condensed");
    // A row switched off stays in view (it fills the room it left).
    app.toggle(0);
    assert_eq!(rows_of(&app)[0], 0);
    // All eleven on: a window of eight, scrolled with PgDn / PgUp.
    let mut app = App::new(&options(&ControllerKind::ALL));
    assert_eq!(&rows_of(&app)[..8], &[0, 1, 2, 3, 4, 5, 6, 7]);
    for _ in 0..5 {
        app.on_key(key(KeyCode::PageDown));
    }
    assert_eq!(
        &rows_of(&app)[..8],
        &[3, 4, 5, 6, 7, 8, 9, 10],
        "clamped at the end"
    );
    for _ in 0..5 {
        app.on_key(key(KeyCode::PageUp));
    }
    assert_eq!(rows_of(&app)[0], 0);
}

/// Presses `p` until the plant is `name`.
fn switch_to_plant(app: &mut App, name: &str) {
    for _ in 0..app.plants.len() {
        if app.problem.plant.name() == name {
            return;
        }
        press(app, 'p');
    }
    assert_eq!(app.problem.plant.name(), name, "not in the plant menu");
}

#[test]
fn a_vector_plant_offers_only_the_controllers_that_run_on_it() {
    use mpclab::tui::app::Target;
    use mpclab::tui::ui::click_regions;
    use ratatui::layout::Rect;
    use ControllerKind::{Init, Moments, Saa, Tree};
    let (mut app, _) = started(&ControllerKind::ALL);
    switch_to_plant(&mut app, "cstr");
    // Four states: today's methods only; the tensor grids of the thesis'
    // grid family, static and opt take up to two.
    let nd = vec![Init, Tree, Saa, Moments];
    let supported: Vec<ControllerKind> = ControllerKind::ALL
        .into_iter()
        .filter(|k| k.supports(&app.problem).is_ok())
        .collect();
    assert_eq!(supported, nd);
    let offered: Vec<ControllerKind> = app
        .offered_rows()
        .into_iter()
        .map(|i| app.rows[i].kind)
        .collect();
    assert_eq!(offered, nd);
    assert_eq!(app.enabled(), nd, "the selection that runs there");
    assert_eq!(app.steps, 50, "the plant's own episode length");
    assert_eq!(app.problem.horizon, 20);
    assert!(
        app.message.as_deref().unwrap_or("").contains("4 of 11"),
        "{:?}",
        app.message
    );
    // The worker is told to run just those.
    match app.take_commands().last() {
        Some(Command::Reset(cfg)) => assert_eq!(cfg.enabled, nd),
        other => panic!("{other:?}"),
    }
    // Only their rows are on screen (and clickable), at 80x24 and larger.
    for (w, h) in [(80, 24), (160, 48)] {
        let rows: Vec<ControllerKind> = click_regions(Rect::new(0, 0, w, h), &app)
            .into_iter()
            .filter_map(|(_, t)| match t {
                Target::Row(i) => Some(app.rows[i].kind),
                _ => None,
            })
            .collect();
        assert!(!rows.is_empty());
        assert!(rows.iter().all(|k| nd.contains(k)), "{w}x{h}: {rows:?}");
    }
    // A key of one that does not run there is refused, saying why.
    press(&mut app, '2');
    assert!(!app.rows[1].enabled);
    assert!(app.take_commands().is_empty(), "nothing for the worker");
    let msg = app.message.clone().unwrap_or_default();
    assert!(
        msg.contains("spline does not run on plant cstr") && msg.contains("tensor grid"),
        "{msg}"
    );
    press(&mut app, '6');
    assert!(
        app.message
            .as_deref()
            .unwrap_or("")
            .contains("dp202 does not run"),
        "{:?}",
        app.message
    );
    assert!(app.take_commands().is_empty());
    // They run there without a failure.
    let mut sim = Simulation::new(app.sim_config());
    let mut out = Vec::new();
    sim.build_enabled(&mut out);
    for r in out {
        app.on_report(r);
    }
    pump(&mut app, &mut sim, 3);
    for k in &nd {
        let row = app.rows.iter().find(|r| r.kind == *k).unwrap();
        assert_eq!(row.status(), Status::Ready, "{k}");
        assert_eq!(row.x.len(), 4, "{k}: x_0..x_3");
        assert_eq!(row.x[0].len(), 4);
    }
    assert!(app
        .rows
        .iter()
        .all(|r| r.failed.is_none() && (r.enabled == nd.contains(&r.kind))));
    // The thesis' cost keys say why they do nothing here.
    press(&mut app, 'a');
    assert!(
        app.message.as_deref().unwrap_or("").contains("has its own"),
        "{:?}",
        app.message
    );
    // Switched off on one plant, a controller stays off on the next; the
    // others asked for come back on the thesis' plant.
    press(&mut app, '9'); // saa off
    switch_to_plant(&mut app, "sine");
    let on: Vec<ControllerKind> = ControllerKind::ALL
        .into_iter()
        .filter(|&k| k != Saa)
        .collect();
    assert_eq!(app.enabled(), on);
    assert_eq!(app.steps, 10);
    assert_eq!(app.offered_rows().len(), 11);
}

#[test]
fn a_plant_switch_brings_the_plants_own_episode_length() {
    let mut app = App::new(&options(&ControllerKind::ALL));
    // sine straight after the reactor: the thesis' 10 steps, not the 40 of
    // the plant before.
    let reactor = Plant::from_name("reactor").unwrap();
    app.plants = vec![Plant::sine(), reactor];
    press(&mut app, 'p');
    assert_eq!((app.problem.plant.name(), app.steps), ("reactor", 40));
    press(&mut app, 'p');
    assert_eq!((app.problem.plant.name(), app.steps), ("sine", 10));
    // Between plants of the thesis' form the length stays.
    app.steps = 25;
    app.plants = vec![Plant::sine(), Plant::shifted_sine()];
    press(&mut app, 'p');
    assert_eq!((app.problem.plant.name(), app.steps), ("shifted-sine", 25));
}

#[test]
fn a_vector_plant_at_start_runs_what_runs_there() {
    use ControllerKind::{Init, Moments, Saa, Spline, Tree};
    let plant = Plant::from_name("cstr").unwrap();
    let mut opts = options(&[Init, Spline, Tree, Saa, Moments]);
    opts.problem = Problem::of_plant(plant.clone()).unwrap();
    opts.x0 = plant.x0_grid()[0];
    let mut app = App::new(&opts);
    assert_eq!(app.enabled(), [Init, Tree, Saa, Moments]);
    // spline waits for a plant it runs on.
    switch_to_plant(&mut app, "sine");
    assert_eq!(app.enabled(), [Init, Spline, Tree, Saa, Moments]);
}

#[test]
fn tab_offers_the_phase_plane_on_a_plant_of_two_states() {
    let mut app = App::new(&options(&ControllerKind::ALL));
    assert_eq!(app.views(), [View::Live, View::Value]);
    switch_to_plant(&mut app, "sine-chain");
    assert_eq!(app.views(), View::ALL);
    for want in [View::Phase, View::Value, View::Live] {
        app.on_key(key(KeyCode::Tab));
        assert_eq!(app.view, want);
    }
    app.on_key(key(KeyCode::BackTab));
    assert_eq!(app.view, View::Value);
    app.on_key(key(KeyCode::BackTab));
    assert_eq!(app.view, View::Phase);
    // On a plant of one state the phase plane goes, and its view with it.
    switch_to_plant(&mut app, "sine");
    assert_eq!(app.view, View::Live);
    app.on_click(mpclab::tui::app::Target::Tab(View::Phase));
    assert_eq!(app.view, View::Live);
}

#[test]
fn state_and_control_keys_cycle_on_a_vector_plant_only() {
    let (mut app, _) = started(&ControllerKind::ALL);
    press(&mut app, 'i');
    assert_eq!(app.shown_state, 0);
    assert!(
        app.message
            .as_deref()
            .unwrap_or("")
            .contains("nothing to cycle"),
        "{:?}",
        app.message
    );
    switch_to_plant(&mut app, "sine-pair");
    for (key, state, control) in [
        ('i', 1, 0),
        ('i', 0, 0),
        ('U', 0, 1),
        ('u', 0, 0),
        ('I', 1, 0),
    ] {
        press(&mut app, key);
        assert_eq!(
            (app.shown_state, app.shown_control),
            (state, control),
            "{key}"
        );
    }
    assert!(
        app.message
            .as_deref()
            .unwrap_or("")
            .contains("state shown: x2 (2 of 2)"),
        "{:?}",
        app.message
    );
    // The sigma and x0 keys step through the plant's own levels and grid.
    let sigma = app.problem.noise;
    press(&mut app, 'S');
    assert_ne!(app.problem.noise, sigma);
    assert_eq!(app.shown_state, 1, "the same plant keeps the state shown");
    let x0 = app.x0;
    press(&mut app, 'X');
    assert_ne!(app.x0, x0);
    assert_eq!(app.x0.len(), 2);
    // Another plant of other dimensions starts from the first again.
    switch_to_plant(&mut app, "sine");
    assert_eq!((app.shown_state, app.shown_control), (0, 0));
}
