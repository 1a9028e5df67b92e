//! What the keys do: the key map ([`App::on_key`]), and the actions only
//! keys reach — the f0 editor's keys and Enter, and the steps of the
//! problem's parameters (each restarts the run).

use crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};

use super::app::{App, SIGMAS};
use super::editor::{F0Editor, Verdict};
use crate::controller::check_plant;
use crate::plant::Origin;
use crate::problem::{Bounds, Cost, Noise, Plant, Problem, MAX_HORIZON, MAX_HORIZON_ND};
use crate::vector::State;

impl App {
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
            KeyCode::Tab | KeyCode::Char('v') => self.next_view(true),
            KeyCode::BackTab => self.next_view(false),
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
            KeyCode::Char('i') => self.cycle_shown(true, true),
            KeyCode::Char('I') => self.cycle_shown(true, false),
            KeyCode::Char('u') => self.cycle_shown(false, true),
            KeyCode::Char('U') => self.cycle_shown(false, false),
            KeyCode::Char('b') => self.toggle_bounds(),
            KeyCode::Char('n') => self.step_horizon(false),
            KeyCode::Char('N') => self.step_horizon(true),
            KeyCode::Char('-') | KeyCode::Char('_') => self.set_speed(self.speed.saturating_sub(1)),
            KeyCode::Char('+') | KeyCode::Char('=') => self.set_speed(self.speed + 1),
            KeyCode::Left | KeyCode::Char('[') => self.cycle_selected(false),
            KeyCode::Right | KeyCode::Char(']') => self.cycle_selected(true),
            KeyCode::Up | KeyCode::Char('k') => self.cycle_stage(true),
            KeyCode::Down | KeyCode::Char('K') => self.cycle_stage(false),
            KeyCode::Char('o') => self.toggle(10),
            KeyCode::PageDown => self.scroll_rows(true),
            KeyCode::PageUp => self.scroll_rows(false),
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
    /// current sigma and the current plant's initial states (the inline
    /// defaults when the current plant has several states), if the text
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
        let scalar = p.is_thesis_form();
        let (sigma, x0) = if scalar {
            let x0 = p.plant.x0_grid().iter().map(|x| x.first()).collect();
            (Some(p.sigma()), Some(x0))
        } else {
            (None, None)
        };
        let (horizon, cost) = if scalar {
            (p.horizon, p.cost)
        } else {
            (5, Cost::default())
        };
        let problem = Plant::inline(&ed.text, sigma, x0)
            .and_then(|plant| {
                let sigma = plant.default_sigma();
                Problem::new(plant, sigma, horizon, cost)
            })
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
        if !scalar {
            self.x0 = plant.x0_grid()[0];
        }
        self.replace_problem(problem);
        self.say(format!(
            "plant {plant}: f0 = {}, sigma {}, x0 {}",
            plant.f0_source(),
            self.problem.sigma(),
            self.x0
        ));
    }

    /// Replaces the problem if it is valid, restarting (with the
    /// controllers it supports, [`App::replace_problem`]); else says why not.
    fn set_problem(&mut self, plant: Plant, noise: Noise, horizon: usize, cost: Cost) {
        let bounds = self.bounds_for(&plant);
        let problem = if plant.is_scalar_affine() {
            Problem::new(plant, noise.sigma(), horizon, cost)
        } else {
            Problem::with_noise(plant, noise, horizon, cost)
        }
        .and_then(|p| p.with_bounds(bounds));
        match problem {
            Ok(p) => self.replace_problem(p),
            Err(e) => self.say(e.to_string()),
        }
    }

    /// The bounds a problem of `plant` gets: none while they are off; else
    /// the chosen ones where they fit its controls, or the plant's own.
    fn bounds_for(&self, plant: &Plant) -> Bounds {
        if !self.bounds_on {
            return Bounds::none(plant.controls());
        }
        if self.bounds.controls() == plant.controls() && !self.bounds.is_none() {
            self.bounds
        } else {
            plant.bounds()
        }
    }

    /// `b`: the controls' bounds on or off.
    fn toggle_bounds(&mut self) {
        let plant = self.problem.plant.clone();
        let chosen = self.bounds.controls() == plant.controls() && !self.bounds.is_none();
        if !chosen && plant.bounds().is_none() {
            self.say(format!(
                "plant {plant} has no bounds: give --u-min/--u-max, or [bounds] in its file"
            ));
            return;
        }
        self.bounds_on = !self.bounds_on;
        let bounds = self.bounds_for(&plant);
        match self.problem.clone().with_bounds(bounds) {
            Ok(p) => self.replace_problem(p),
            Err(e) => return self.say(e.to_string()),
        }
        if self.bounds_on {
            self.say(format!(
                "bounds on: u in {}",
                self.problem.bounds.text(" x ")
            ));
        } else {
            self.say("bounds off".to_string());
        }
    }

    fn next_plant(&mut self) {
        let i = self
            .plants
            .iter()
            .position(|p| *p == self.problem.plant)
            .unwrap_or(0);
        let plant = self.plants[(i + 1) % self.plants.len()].clone();
        // The new plant's own scale: its default noise and first x0 (as the
        // command line defaults); between plants of the thesis' form the
        // cost, horizon and episode length stay, another plant brings its
        // own (the reactor's 40 steps of 1 ms, not the thesis' 10).
        self.x0 = plant.x0_grid()[0];
        let p = self.problem.clone();
        let noise = plant.default_noise();
        let (horizon, cost) = if plant.is_scalar_affine() && p.is_thesis_form() {
            (p.horizon, p.cost)
        } else {
            // As the command line defaults it: a plant without its own
            // length (the thesis' sine after the reactor) gets the thesis' 10,
            // not the 40 steps of the plant before.
            self.steps = plant
                .defaults()
                .steps
                .unwrap_or(crate::sim::DEFAULT_STEPS)
                .max(1);
            (plant.defaults().horizon.unwrap_or(5), plant.default_cost())
        };
        if !plant.bounds().is_none() {
            // A plant's own actuator limits come on with it.
            self.bounds = plant.bounds();
            self.bounds_on = true;
        }
        self.set_problem(plant.clone(), noise, horizon, cost);
        let mut msg = format!(
            "plant {plant}: sigma {}, x0 {}",
            self.problem.noise.label(),
            self.x0
        );
        let offered = self.offered_rows().len();
        if offered < self.rows.len() {
            msg.push_str(&format!(
                "; {offered} of {} controllers run on it",
                self.rows.len()
            ));
        }
        self.say(msg);
    }

    fn step_sigma(&mut self, up: bool) {
        let p = self.problem.clone();
        if !p.plant.is_scalar_affine() {
            // A plant in several dimensions: its own noise levels, in order.
            let levels = p.plant.noise_sweep();
            let i = levels.iter().position(|l| *l == p.noise);
            let next = match (i, up) {
                (Some(i), true) => levels.get(i + 1),
                (Some(i), false) => i.checked_sub(1).and_then(|j| levels.get(j)),
                (None, _) => levels.first(),
            };
            match next {
                Some(&level) => {
                    self.set_problem(p.plant.clone(), level, p.horizon, p.cost);
                    self.say(format!("sigma {}", level.label()));
                }
                None => self.say(format!(
                    "sigma stays {} (the plant's levels end here)",
                    p.noise.label()
                )),
            }
            return;
        }
        let s = p.sigma();
        let next = if up {
            SIGMAS.iter().copied().find(|&v| v > s * (1.0 + 1e-9))
        } else {
            SIGMAS.iter().rev().copied().find(|&v| v < s * (1.0 - 1e-9))
        };
        match next.map(Noise::scalar) {
            Some(Ok(v)) => {
                self.set_problem(p.plant.clone(), v, p.horizon, p.cost);
                self.say(format!("sigma {}", v.sigma()));
            }
            _ => self.say(format!("sigma stays {s} (end of the list)")),
        }
    }

    /// The x0 step of the plant's grid (0.2 for sine, 2 for shifted-sine).
    fn x0_step(&self) -> f64 {
        let g: Vec<f64> = self
            .problem
            .plant
            .x0_grid()
            .iter()
            .map(|x| x.first())
            .collect();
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
        let scale = g.iter().fold(0.0f64, |m, x| m.max(x.first().abs()));
        2.0 * if scale > 0.0 { scale } else { 1.0 }
    }

    fn step_x0(&mut self, dir: f64) {
        if !self.problem.plant.is_scalar_affine() {
            // A plant in several dimensions: the points of its x0 grid, in order.
            let grid = self.problem.plant.x0_grid();
            let i = grid.iter().position(|g| *g == self.x0);
            let next = match (i, dir > 0.0) {
                (Some(i), true) => grid.get(i + 1),
                (Some(i), false) => i.checked_sub(1).and_then(|j| grid.get(j)),
                (None, _) => grid.first(),
            };
            if let Some(&x0) = next {
                self.x0 = x0;
                self.restart();
            }
            self.say(format!("x0 {}", self.x0));
            return;
        }
        let step = self.x0_step();
        let lim = self.state_limit();
        let x0 = round_tidy(self.x0.first() + dir * step).clamp(-lim, lim);
        if x0 != self.x0.first() {
            self.x0 = State::scalar(x0);
            self.restart();
        }
        self.say(format!("x0 {}", self.x0));
    }

    /// Whether a and c apply (the thesis' cost form); else says why not.
    fn thesis_cost(&mut self) -> bool {
        if self.problem.is_thesis_form() {
            return true;
        }
        self.say(format!(
            "a and c are the thesis' cost; plant {} has its own (Q, R, P, x_ref, u_ref)",
            self.problem.plant
        ));
        false
    }

    fn scale_a(&mut self, factor: f64) {
        if !self.thesis_cost() {
            return;
        }
        let a = (self.problem.cost.a() * factor).clamp(1.0 / 64.0, 64.0);
        let p = self.problem.clone();
        if a != p.cost.a() {
            self.set_problem(
                p.plant.clone(),
                p.noise,
                p.horizon,
                Cost::scalar(a, p.cost.c()),
            );
        }
        self.say(format!("a {}", self.problem.cost.a()));
    }

    fn step_c(&mut self, dir: f64) {
        if !self.thesis_cost() {
            return;
        }
        let step = self.x0_step() / 2.0;
        let lim = self.state_limit();
        let p = self.problem.clone();
        let c = round_tidy(p.cost.c() + dir * step).clamp(-lim, lim);
        if c != p.cost.c() {
            self.set_problem(
                p.plant.clone(),
                p.noise,
                p.horizon,
                Cost::scalar(p.cost.a(), c),
            );
        }
        self.say(format!("c {}", self.problem.cost.c()));
    }

    fn step_horizon(&mut self, up: bool) {
        let p = self.problem.clone();
        let max = if p.plant.is_scalar_affine() {
            MAX_HORIZON
        } else {
            MAX_HORIZON_ND
        };
        let n = if up {
            (p.horizon + 1).min(max)
        } else {
            p.horizon.saturating_sub(1).max(1)
        };
        if n != p.horizon {
            self.set_problem(p.plant.clone(), p.noise, n, p.cost);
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
