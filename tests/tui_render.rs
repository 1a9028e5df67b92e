//! Every view rendered into ratatui's TestBackend at a fixed seed, compared
//! with insta snapshots (tests/snapshots/). Step times are replaced by fixed
//! values so the snapshots do not depend on the machine.
//!
//! The numbers come from the controllers themselves: a change there (or a new
//! controller in `ControllerKind::ALL`) changes these snapshots; review them
//! with `cargo insta review` (or `INSTA_UPDATE=always cargo test --test tui_render`).
#![cfg(feature = "tui")]

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use ratatui::backend::TestBackend;
use ratatui::Terminal;

use mpclab::controller::ControllerKind;
use mpclab::problem::{Plant, Problem};
use mpclab::tui::app::{App, View};
use mpclab::tui::{Report, Simulation, TuiOptions};

/// A machine-independent stand-in for the wall time of one call: init 80 µs,
/// the others by their thesis ratio where it exists.
fn fixed_seconds(kind: ControllerKind) -> f64 {
    80e-6 * kind.thesis_relative_time().unwrap_or(1.5)
}

fn deterministic(report: Report) -> Report {
    match report {
        Report::Step {
            generation,
            episode,
            k,
            mut results,
        } => {
            for r in &mut results {
                r.seconds = fixed_seconds(r.kind);
            }
            Report::Step {
                generation,
                episode,
                k,
                results,
            }
        }
        Report::Built {
            generation, kind, ..
        } => Report::Built {
            generation,
            kind,
            seconds: if kind == ControllerKind::Static {
                2e-3
            } else {
                20e-6
            },
        },
        other => other,
    }
}

/// The dashboard after `steps` closed-loop steps of `plant` at its default
/// sigma, seed 1, every controller but those in `off`.
fn app_after(plant: Plant, steps: usize, off: &[ControllerKind]) -> App {
    let problem = Problem::thesis(plant.clone(), plant.default_sigma()).unwrap();
    let on: Vec<ControllerKind> = ControllerKind::ALL
        .into_iter()
        .filter(|k| !off.contains(k))
        .collect();
    app_running(problem, steps, on, 10)
}

/// The dashboard of `problem` from its plant's first x0 after `steps`
/// steps, seed 1, the controllers `on`, episodes of `episode` steps.
fn app_running(problem: Problem, steps: usize, on: Vec<ControllerKind>, episode: usize) -> App {
    let opts = TuiOptions {
        x0: problem.plant.x0_grid()[0],
        problem,
        seed: 1,
        controllers: on,
        steps: episode,
        controller_options: Default::default(),
    };
    let mut app = App::new(&opts);
    let mut sim = Simulation::new(app.sim_config());
    let mut out = Vec::new();
    sim.build_enabled(&mut out);
    for _ in 0..steps {
        sim.step(&mut out);
    }
    for r in out {
        app.on_report(deterministic(r));
    }
    app
}

fn render(app: &App, w: u16, h: u16) -> String {
    let mut terminal = Terminal::new(TestBackend::new(w, h)).unwrap();
    terminal.draw(|f| f.render_widget(app, f.area())).unwrap();
    terminal.backend().to_string()
}

#[test]
fn live_view_80x24() {
    // The dashboard's default selection (the other three are a key away).
    use ControllerKind::{Dp202, SplineUt, SplineUtScaled};
    let app = app_after(Plant::sine(), 37, &[SplineUt, SplineUtScaled, Dp202]);
    let screen = render(&app, 80, 24);
    assert!(screen.contains("episode 4 k 7/10"), "{screen}");
    assert!(screen.contains("Monte-Carlo cost (3 episodes)"), "{screen}");
    assert!(
        !screen.contains("NaN") && !screen.contains("inf"),
        "{screen}"
    );
    insta::assert_snapshot!(screen);
}

#[test]
fn live_view_160x48_has_tabs_and_charts() {
    let app = app_after(Plant::sine(), 37, &[]);
    let screen = render(&app, 160, 48);
    assert!(screen.contains("Value function"), "{screen}");
    assert!(screen.contains("State x_k, this episode"), "{screen}");
    insta::assert_snapshot!(screen);
}

#[test]
fn live_view_shifted_sine_paused_with_controllers_off() {
    let mut app = app_after(
        Plant::shifted_sine(),
        24,
        &[ControllerKind::Dp202, ControllerKind::Init],
    );
    app.paused = true;
    let screen = render(&app, 100, 30);
    assert!(screen.contains("paused"), "{screen}");
    assert!(screen.contains("switch init on"), "{screen}");
    insta::assert_snapshot!(screen);
}

#[test]
fn value_view_80x24() {
    let mut app = app_after(Plant::sine(), 13, &[]);
    app.view = View::Value;
    let screen = render(&app, 80, 24);
    assert!(screen.contains("Adaptive grid G_k (Fig 4.6)"), "{screen}");
    assert!(screen.contains("(Fig 4.7)"), "{screen}");
    insta::assert_snapshot!(screen);
}

#[test]
fn value_view_160x48_shifted_sine() {
    let mut app = app_after(Plant::shifted_sine(), 13, &[]);
    app.view = View::Value;
    let screen = render(&app, 160, 48);
    insta::assert_snapshot!(screen);
}

#[test]
fn value_view_without_a_spline_controller_says_what_to_do() {
    let off: Vec<ControllerKind> = ControllerKind::ALL
        .into_iter()
        .filter(|&k| k != ControllerKind::Init)
        .collect();
    let mut app = app_after(Plant::sine(), 3, &off);
    app.view = View::Value;
    let screen = render(&app, 80, 24);
    assert!(screen.contains("No value function to show yet"), "{screen}");
    insta::assert_snapshot!(screen);
}

#[test]
fn help_overlay_lists_every_key() {
    let mut app = app_after(Plant::sine(), 5, &[]);
    app.help = true;
    let screen = render(&app, 80, 24);
    for (k, _) in mpclab::tui::ui::KEYS {
        assert!(screen.contains(k), "{k} missing:\n{screen}");
    }
    insta::assert_snapshot!(screen);
}

#[test]
fn too_small_terminal_says_so() {
    let app = app_after(Plant::sine(), 5, &[]);
    for (w, h) in [(79, 24), (80, 23), (40, 10)] {
        let screen = render(&app, w, h);
        assert!(screen.contains("Terminal too small"), "{w}x{h}:\n{screen}");
        assert!(screen.contains(&format!("{w}x{h}")), "{screen}");
    }
    insta::assert_snapshot!(render(&app, 60, 20));
}

#[test]
fn no_nan_on_screen_at_any_size() {
    let app = app_after(Plant::shifted_sine(), 0, &[]);
    for view in View::ALL {
        let mut app = app.clone();
        app.view = view;
        for (w, h) in [(80, 24), (120, 40), (200, 60)] {
            let screen = render(&app, w, h);
            assert!(!screen.contains("NaN"), "{view:?} {w}x{h}:\n{screen}");
        }
    }
}

fn keys(app: &mut App, codes: &[KeyCode]) {
    for &code in codes {
        app.on_key(KeyEvent::new(code, KeyModifiers::NONE));
    }
}

fn type_text(app: &mut App, text: &str) {
    keys(app, &text.chars().map(KeyCode::Char).collect::<Vec<_>>());
}

#[test]
fn f0_editor_with_a_syntax_error_80x24() {
    let mut app = app_after(Plant::sine(), 37, &[]);
    // sin(3*pi/4*x) -> sin(3*pi/4*y)
    keys(
        &mut app,
        &[
            KeyCode::Char('f'),
            KeyCode::Left,
            KeyCode::Backspace,
            KeyCode::Char('y'),
        ],
    );
    let screen = render(&app, 80, 24);
    let lines: Vec<&str> = screen.lines().collect();
    let input = lines
        .iter()
        .position(|l| l.contains("f0(x) = sin(3*pi/4*y)"))
        .expect(&screen);
    // The caret sits under the y.
    let col = lines[input].find('y').unwrap();
    assert_eq!(lines[input + 1].find('^'), Some(col), "{screen}");
    assert!(screen.contains("Esc: cancel"), "{screen}");
    insta::assert_snapshot!(screen);
}

#[test]
fn f0_editor_shows_why_the_plant_check_refused_and_ok_when_it_parses() {
    let mut app = app_after(Plant::sine(), 5, &[]);
    keys(&mut app, &[KeyCode::Char('f')]);
    let screen = render(&app, 80, 24);
    assert!(
        screen.contains(" ok · Enter runs it as plant custom"),
        "{screen}"
    );
    keys(&mut app, &[KeyCode::Home]);
    keys(&mut app, &[KeyCode::Delete; 20]);
    type_text(&mut app, "ln(x)");
    keys(&mut app, &[KeyCode::Enter]);
    let screen = render(&app, 80, 24);
    assert!(app.editor.is_some());
    assert!(screen.contains("f0(x) = ln(x)"), "{screen}");
    assert!(screen.contains("plant 'custom'"), "{screen}");
    assert!(
        !screen.contains('^'),
        "no caret without a syntax error:\n{screen}"
    );
    // The header still shows the running plant.
    assert!(
        screen
            .lines()
            .next()
            .unwrap()
            .contains("sine f0=sin(3*pi/4*x)"),
        "{screen}"
    );
}

#[test]
fn f0_editor_scrolls_a_long_expression_to_the_cursor() {
    let mut app = app_after(Plant::sine(), 5, &[]);
    keys(&mut app, &[KeyCode::Char('f')]);
    let long = (1..=30)
        .map(|i| format!("{i}*x"))
        .collect::<Vec<_>>()
        .join("+");
    keys(&mut app, &[KeyCode::Home]);
    keys(&mut app, &[KeyCode::Delete; 20]);
    type_text(&mut app, &long);
    let screen = render(&app, 80, 24);
    let input = screen
        .lines()
        .find(|l| l.contains("f0(x) = "))
        .expect(&screen);
    assert!(
        input.contains("f0(x) = …") && input.contains("+30*x"),
        "{screen}"
    );
    keys(&mut app, &[KeyCode::Home]);
    let screen = render(&app, 80, 24);
    let input = screen
        .lines()
        .find(|l| l.contains("f0(x) = "))
        .expect(&screen);
    assert!(
        input.contains("f0(x) = 1*x+2*x") && input.contains('…'),
        "{screen}"
    );
}

#[test]
fn header_cuts_a_long_f0_and_keeps_the_run_state() {
    let mut app = app_after(Plant::sine(), 5, &[]);
    let long = (1..=30)
        .map(|i| format!("x/{i}"))
        .collect::<Vec<_>>()
        .join(" + ");
    keys(&mut app, &[KeyCode::Char('f'), KeyCode::Home]);
    keys(&mut app, &[KeyCode::Delete; 20]);
    type_text(&mut app, &long);
    keys(&mut app, &[KeyCode::Enter]);
    assert_eq!(app.problem.plant.f0_source(), long);
    for w in [80, 100, 160, 400] {
        let screen = render(&app, w, 30);
        let header = screen.lines().next().unwrap();
        assert!(header.contains("custom f0"), "{w}: {header}");
        assert!(
            header.contains("seed=1 │ episode 1 k 0/10 │ ▶ 10/s"),
            "{w}: {header}"
        );
        assert_eq!(header.contains('…'), w < 400, "{w}: {header}");
    }
}

/// The dashboard after `steps` closed-loop steps of a plant in several
/// dimensions at its own problem (noise, cost, horizon, episode length), seed
/// 1, with the dashboard's default selection as the command line makes it
/// there: the controllers that run on the plant.
fn app_after_nd(plant: Plant, steps: usize) -> App {
    app_after_nd_with(plant, steps, "init,spline,dp11,static,tree,saa,moments,opt")
}

/// [`app_after_nd`] with the controllers `names` on (those that run there).
fn app_after_nd_with(plant: Plant, steps: usize, names: &str) -> App {
    let problem = Problem::of_plant(plant.clone()).unwrap();
    let controllers = names
        .split(',')
        .map(|n| ControllerKind::from_name(n).unwrap())
        .filter(|k| k.supports(&problem).is_ok())
        .collect();
    app_running(
        problem,
        steps,
        controllers,
        plant.defaults().steps.unwrap_or(10),
    )
}

/// The names of the controllers with a row in the trajectory table.
fn trajectory_names(screen: &str) -> Vec<String> {
    ControllerKind::ALL
        .iter()
        .map(|k| k.name())
        .filter(|name| {
            screen
                .lines()
                .any(|l| l.split_whitespace().nth(1) == Some(*name))
        })
        .map(str::to_string)
        .collect()
}

#[test]
fn live_view_sine_chain_80x24() {
    let plant = Plant::from_name("sine-chain").unwrap();
    let app = app_after_nd_with(plant, 23, "init,tree,saa,moments,opt");
    let screen = render(&app, 80, 24);
    let header = screen.lines().next().unwrap();
    // The vector noise level and x0; no a and c (the plant's cost is its own).
    assert!(
        header.contains("σ=(0.1, 0.2) N=5 x0=(-1, -0.5) seed=1"),
        "{header}"
    );
    assert!(
        !header.contains(" a=") && !header.contains(" c="),
        "{header}"
    );
    assert!(header.contains("episode 3 k 3/10"), "{header}");
    // One row per controller that runs on the plant, showing x1 and u: the
    // grid controllers (off here) run on two states too, and the rows that
    // do not fit are counted.
    assert_eq!(
        trajectory_names(&screen),
        [
            "init",
            "spline",
            "spline-ut",
            "spline-ut-scaled",
            "tree",
            "saa",
            "moments",
            "opt"
        ],
        "{screen}"
    );
    assert!(screen.contains("x1_k"), "{screen}");
    assert!(screen.contains("i: next state"), "{screen}");
    // No room for the phase plane beside the tables: its view is a key away.
    assert!(screen.contains("3 off hidden  Tab: phase"), "{screen}");
    assert!(!screen.contains("do not run on plant"), "{screen}");
    assert!(
        !screen.contains("NaN") && !screen.contains("inf"),
        "{screen}"
    );
    insta::assert_snapshot!(screen);
}

#[test]
fn phase_view_sine_chain_80x24() {
    let mut app = app_after_nd(Plant::from_name("sine-chain").unwrap(), 23);
    app.view = View::Phase;
    let screen = render(&app, 80, 24);
    for title in [
        "Phase plane (x1, x2), this episode",
        "State x1_k, this episode",
        "Control u_k, this episode",
    ] {
        assert!(screen.contains(title), "{title}:\n{screen}");
    }
    assert!(
        !screen.contains("NaN") && !screen.contains("inf"),
        "{screen}"
    );
    insta::assert_snapshot!(screen);
}

#[test]
fn live_view_reactor_160x64_stacks_every_state() {
    let app = app_after_nd(Plant::from_name("reactor").unwrap(), 52);
    let screen = render(&app, 160, 64);
    let header = screen.lines().next().unwrap();
    assert!(
        header.contains("σ=(0.002, 0.002) N=20 u∈[10, 100] x0=(0.3, 0.01) seed=1"),
        "{header}"
    );
    assert!(header.contains("episode 2 k 12/40"), "{header}");
    // Each controller's row has a line per state, each labelled.
    let init = screen
        .lines()
        .position(|l| l.contains("│1 init"))
        .expect(&screen);
    let lines: Vec<&str> = screen.lines().collect();
    assert!(lines[init].contains(" cA "), "{}\n{screen}", lines[init]);
    assert!(lines[init + 1].contains(" cB "), "{}", lines[init + 1]);
    assert!(lines[init].contains(" u "), "{}", lines[init]);
    // The phase plane, the state shown and the control.
    for title in [
        "Phase plane (cA, cB)",
        "State cA_k, this episode",
        "Control u_k, this episode",
        "x_ref",
    ] {
        assert!(screen.contains(title), "{title}:\n{screen}");
    }
    assert!(
        !screen.contains("NaN") && !screen.contains("inf"),
        "{screen}"
    );
    insta::assert_snapshot!(screen);
}

#[test]
fn i_and_u_cycle_the_state_and_control_shown() {
    let mut app = app_after_nd(Plant::from_name("sine-pair").unwrap(), 4);
    let screen = render(&app, 80, 24);
    assert!(
        screen.contains("x1_k") && screen.contains("u1_k"),
        "{screen}"
    );
    keys(&mut app, &[KeyCode::Char('i'), KeyCode::Char('u')]);
    let screen = render(&app, 80, 24);
    assert!(
        screen.contains("x2_k") && screen.contains("u2_k"),
        "{screen}"
    );
    assert!(!screen.contains("x1_k"), "{screen}");
    assert!(
        screen.contains("i: next state · u: next control"),
        "{screen}"
    );
    keys(&mut app, &[KeyCode::Char('I')]);
    let screen = render(&app, 80, 24);
    assert!(
        screen.contains("x1_k") && screen.contains("u2_k"),
        "{screen}"
    );
    // The help lists the keys in place of the thesis' a and c.
    app.help = true;
    let screen = render(&app, 80, 24);
    for (k, _) in mpclab::tui::ui::VECTOR_KEYS {
        assert!(screen.contains(k), "{k} missing:\n{screen}");
    }
    assert!(!screen.contains("control weight a"), "{screen}");
    assert!(screen.contains("mpclab keys"), "{screen}");
}

#[test]
fn no_nan_and_no_panic_on_any_plant_at_any_size() {
    for plant in Plant::builtins() {
        let problem = Problem::of_plant(plant.clone()).unwrap();
        let vector = !problem.is_thesis_form();
        for steps in [0, 3] {
            let app = if vector {
                app_after_nd(plant.clone(), steps)
            } else {
                app_after(plant.clone(), steps, &[])
            };
            for view in View::ALL {
                let mut app = app.clone();
                app.view = view;
                for help in [false, true] {
                    app.help = help;
                    for (w, h) in [(80, 24), (100, 30), (120, 40), (160, 48), (200, 60)] {
                        let screen = render(&app, w, h);
                        assert!(
                            !screen.contains("NaN") && !screen.contains("inf"),
                            "{} {view:?} {w}x{h}:\n{screen}",
                            plant.name()
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn switched_off_rows_keep_the_time_table_columns() {
    let app = app_after(
        Plant::shifted_sine(),
        24,
        &[ControllerKind::Dp202, ControllerKind::Init],
    );
    for (w, h) in [(100, 30), (160, 48)] {
        let screen = render(&app, w, h);
        let lines: Vec<&str> = screen.lines().collect();
        let titles = lines
            .iter()
            .find(|l| l.contains("controller") && l.contains("thesis"))
            .expect(&screen);
        let col = |line: &str, word: &str| -> usize {
            let byte = line
                .find(word)
                .unwrap_or_else(|| panic!("{word} in {line}"));
            line[..byte].chars().count() + word.chars().count()
        };
        let thesis_end = col(titles, "thesis");
        let mean_end = col(titles, "mean");
        for (name, thesis) in [("dp202", "31.72"), ("init", "1.00")] {
            let row = lines
                .iter()
                .find(|l| l.contains(&format!("│{name} ")))
                .unwrap_or_else(|| panic!("{name}'s off row:\n{screen}"));
            assert_eq!(
                col(row, thesis),
                thesis_end,
                "{w}x{h}: {name}'s {thesis} under 'thesis':\n{titles}\n{row}"
            );
            let under_mean: String = row.chars().skip(mean_end - 7).take(7).collect();
            assert!(under_mean.trim().is_empty(), "{w}x{h}: {row}");
        }
    }
}

/// The dashboard of `problem` after `steps` steps, every controller on.
fn app_of(problem: Problem, steps: usize) -> App {
    app_running(problem, steps, ControllerKind::ALL.to_vec(), 10)
}

#[test]
fn live_view_with_bounds_scales_u_to_the_box_and_counts_steps_on_it() {
    let bounds = mpclab::problem::Bounds::new(&[-0.5], &[0.5], &["u"]).unwrap();
    let problem = Problem::thesis(Plant::sine(), 0.2)
        .unwrap()
        .with_bounds(bounds)
        .unwrap();
    let mut app = app_of(problem, 6);
    let screen = render(&app, 80, 24);
    assert!(screen.contains("u∈[-0.5, 0.5]"), "{screen}");
    assert!(screen.contains("bound"), "{screen}");
    // From x0 = -1 init's first control is on the upper bound.
    assert!(app.rows[0].at_bound > 0 && app.rows[0].steps_seen == 6);
    insta::assert_snapshot!(screen);
    keys(&mut app, &[KeyCode::Char('b')]);
    assert!(!app.problem.is_bounded());
    assert_eq!(app.message.as_deref(), Some("bounds off"));
    keys(&mut app, &[KeyCode::Char('b')]);
    assert_eq!(app.problem.bounds, bounds);
}

#[test]
fn the_bounds_key_says_why_when_there_are_none() {
    let mut app = app_of(Problem::thesis(Plant::sine(), 0.2).unwrap(), 1);
    keys(&mut app, &[KeyCode::Char('b')]);
    assert!(!app.problem.is_bounded());
    let msg = app.message.clone().unwrap_or_default();
    assert!(msg.contains("no bounds"), "{msg}");
}

/// The dashboard of a two-state plant at its own problem after `steps`
/// steps, seed 1, the controllers `on`.
fn app_of_plant(name: &str, steps: usize, on: &[ControllerKind]) -> App {
    let plant = Plant::from_name(name).unwrap();
    let problem = Problem::of_plant(plant.clone()).unwrap();
    app_running(
        problem,
        steps,
        on.to_vec(),
        plant.defaults().steps.unwrap_or(10),
    )
}

/// The frame drawn at `w x h`, with its colours.
fn render_buffer(app: &App, w: u16, h: u16) -> ratatui::buffer::Buffer {
    let mut terminal = Terminal::new(TestBackend::new(w, h)).unwrap();
    terminal.draw(|f| f.render_widget(app, f.area())).unwrap();
    terminal.backend().buffer().clone()
}

/// The cells of the heat map's ramp (a shade in one of its colours).
fn heat_cells(buf: &ratatui::buffer::Buffer) -> usize {
    use ratatui::style::Color;
    let ramp = [
        Color::Blue,
        Color::LightBlue,
        Color::Cyan,
        Color::Green,
        Color::LightGreen,
        Color::Yellow,
        Color::LightRed,
        Color::Red,
    ];
    buf.content()
        .iter()
        .filter(|c| ["░", "▒", "▓", "█"].contains(&c.symbol()) && ramp.contains(&c.fg))
        .count()
}

#[test]
fn value_view_of_two_states_maps_the_grids_and_j_k_per_stage() {
    use ControllerKind::{Dp11, Init, Spline};
    for (plant, kind, names) in [
        ("sine-pair", Spline, ["x1", "x2"]),
        ("reactor", Dp11, ["cA", "cB"]),
    ] {
        let mut app = app_of_plant(plant, 3, &[Init, kind]);
        app.view = View::Value;
        assert_eq!(app.value_row().map(|r| r.kind), Some(kind), "{plant}");
        let n = app.problem.horizon;
        let (w, h) = (120, 40);
        let buf = render_buffer(&app, w, h);
        let screen = render(&app, w, h);
        assert!(
            screen.contains(&format!(" {kind} at step 2: x=(")),
            "{plant}:\n{screen}"
        );
        assert!(screen.contains("Adaptive grids G_k"), "{plant}:\n{screen}");
        assert!(
            screen.contains(&format!("J_1 heat map · k = 1 of 0..{n} (k/K)")),
            "{plant}:\n{screen}"
        );
        assert!(screen.contains("░░▒▒▓▓██"), "the legend:\n{screen}");
        assert!(screen.contains("• G_1^init"), "{plant}:\n{screen}");
        for name in names {
            // Both panels label both axes.
            assert!(
                screen.matches(name).count() >= 2,
                "{name} on {plant}:\n{screen}"
            );
        }
        // The map fills most of its panel, and marks the predicted mean.
        assert!(heat_cells(&buf) > 500, "{plant}:\n{screen}");
        assert!(screen.contains('+'), "{plant}:\n{screen}");
        assert!(
            !screen.contains("NaN") && !screen.contains("inf"),
            "{plant}:\n{screen}"
        );

        // k steps the stage round 0..=N, K back.
        keys(&mut app, &[KeyCode::Char('k')]);
        let screen = render(&app, w, h);
        assert!(
            screen.contains(&format!("J_2 heat map · k = 2 of 0..{n}")),
            "{plant}:\n{screen}"
        );
        keys(&mut app, &[KeyCode::Char('K'), KeyCode::Char('K')]);
        let screen = render(&app, w, h);
        assert!(screen.contains("J_0 = "), "{plant}:\n{screen}");
        assert!(screen.contains("at the measured state"), "{screen}");
        keys(&mut app, &[KeyCode::Char('K')]);
        assert_eq!(app.value_stage, n, "{plant}");
        let buf = render_buffer(&app, w, h);
        assert!(heat_cells(&buf) > 500, "J_N on {plant}");
    }
}

#[test]
fn value_view_of_two_states_at_80x24_and_every_stage() {
    use ControllerKind::{Dp11, Dp202, Init, Spline, SplineUt, SplineUtScaled};
    let kinds = [Init, Spline, SplineUt, SplineUtScaled, Dp11, Dp202];
    let mut app = app_of_plant("sine-pair", 2, &kinds);
    app.view = View::Value;
    // Every grid method has a value function; init has none.
    for kind in [Spline, SplineUt, SplineUtScaled, Dp11, Dp202] {
        let row = app.value_row().unwrap();
        assert_eq!(row.kind, kind);
        let n = app.problem.horizon;
        for k in 0..=n + 1 {
            app.value_stage = k;
            let screen = render(&app, 80, 24);
            let shown = k.min(n);
            assert!(
                screen.contains(&format!("J_{shown} heat map")),
                "{kind} k={k}:\n{screen}"
            );
            assert!(screen.contains("←/→"), "{screen}");
            assert!(
                !screen.contains("NaN") && !screen.contains("inf"),
                "{kind} k={k}:\n{screen}"
            );
            if shown > 0 {
                assert!(heat_cells(&render_buffer(&app, 80, 24)) > 100, "{screen}");
            }
        }
        app.value_stage = 1;
        keys(&mut app, &[KeyCode::Right]);
    }
    // Round to the first again.
    assert_eq!(app.value_row().unwrap().kind, Spline);
    // The help names the stage keys on a plant of two states.
    app.help = true;
    let screen = render(&app, 80, 24);
    assert!(screen.contains("k K ↑ ↓"), "{screen}");
}

#[test]
fn value_view_of_two_states_draws_at_tiny_sizes() {
    use mpclab::tui::ui::ValueView;
    let mut app = app_of_plant("reactor", 2, &[ControllerKind::Dp202]);
    app.view = View::Value;
    for k in [0, 1, 100] {
        app.value_stage = k;
        for (w, h) in [
            (1, 1),
            (2, 2),
            (3, 1),
            (5, 3),
            (8, 4),
            (12, 5),
            (20, 6),
            (30, 8),
            (40, 10),
            (79, 23),
        ] {
            let mut terminal = Terminal::new(TestBackend::new(w, h)).unwrap();
            terminal
                .draw(|f| f.render_widget(ValueView(&app), f.area()))
                .unwrap();
            let screen = terminal.backend().to_string();
            assert!(!screen.contains("NaN"), "{w}x{h} k={k}:\n{screen}");
        }
    }
}

#[test]
fn value_view_without_a_grid_controller_names_the_two_state_ones() {
    let mut app = app_of_plant("sine-pair", 1, &[ControllerKind::Init]);
    app.view = View::Value;
    let screen = render(&app, 100, 30);
    assert!(screen.contains("No value function to show yet"), "{screen}");
    assert!(screen.contains("dp11, dp202) on a plant"), "{screen}");
    let mut app = app_of_plant("cstr", 1, &[ControllerKind::Init]);
    app.view = View::Value;
    let screen = render(&app, 100, 30);
    assert!(screen.contains("of two states (sine-pair"), "{screen}");
    // k says what it is for where there is no stage to step.
    keys(&mut app, &[KeyCode::Char('k')]);
    assert!(
        app.message.as_deref().unwrap_or("").contains("two states"),
        "{:?}",
        app.message
    );
}

#[test]
fn value_view_of_one_state_off_the_thesis_form_shows_the_scalar_charts() {
    use mpclab::problem::{Cost, CostSpec};
    let spec = CostSpec {
        q: Some(vec![2.0]),
        ..CostSpec::default()
    };
    let cost = Cost::new(1, 1, &spec).unwrap();
    let problem = Problem::new(Plant::sine(), 0.2, 5, cost).unwrap();
    assert!(!problem.is_thesis_form());
    use ControllerKind::{Dp11, Init, Spline};
    let mut app = app_running(problem, 3, vec![Init, Spline, Dp11], 10);
    app.view = View::Value;
    assert_eq!(app.value_row().map(|r| r.kind), Some(Spline));
    let screen = render(&app, 80, 24);
    assert!(screen.contains("Adaptive grid G_k (Fig 4.6)"), "{screen}");
    assert!(screen.contains("(Fig 4.7)"), "{screen}");
    assert!(screen.contains("←/→"), "{screen}");
    assert!(
        !screen.contains("NaN") && !screen.contains("inf"),
        "{screen}"
    );
}
