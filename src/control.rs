//! `mpclab control`: what one controller does at one measured state — its
//! first control, its value estimate, init's plan and the method's own
//! solution — as a report for people and for programs (docs/ALGORITHMS.md,
//! "control --json").

use serde::{Serialize, Serializer};

use crate::controller::{
    check_controllers_with, Controller, ControllerKind, ControllerOptions, Decision, Fallbacks,
};
use crate::error::{Error, Result};
use crate::problem::{Cost, Noise, Plant, Problem};
use crate::vector::{Point, State, MAX_CONTROLS, MAX_STATES};

/// A sequence of controls, `width` numbers each: a flat list for a problem
/// of one state and one control (the thesis' schema), a list of lists
/// otherwise.
#[derive(Clone, Debug, PartialEq)]
pub struct Rows {
    pub data: Vec<f64>,
    pub width: usize,
    pub flat: bool,
}

impl Rows {
    /// Row `i`.
    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.width..(i + 1) * self.width]
    }

    /// The number of rows.
    pub fn len(&self) -> usize {
        self.data.len() / self.width.max(1)
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
}

impl Serialize for Rows {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        if self.flat {
            self.data.serialize(s)
        } else {
            let rows: Vec<&[f64]> = self.data.chunks(self.width.max(1)).collect();
            rows.serialize(s)
        }
    }
}

/// The answer of `mpclab control`.
#[derive(Clone, Debug, Serialize)]
pub struct ControlReport {
    pub plant: Plant,
    /// `f0` (scalar form), else the expressions joined with `; `.
    pub plant_f0: String,
    /// The states' and controls' names (plants in several dimensions).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub states: Option<Vec<String>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub controls: Option<Vec<String>>,
    /// A number for one state, the standard deviations per state, or
    /// `{"cov": [[..], ..]}`.
    pub sigma: Noise,
    /// The thesis' cost form's a and c.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub a: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub c: Option<f64>,
    /// Q, R, P, x_ref, u_ref for another cost.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cost: Option<Cost>,
    pub horizon: usize,
    /// The controls' bounds, `[[lo, hi], ...]` (an open side null), when
    /// the problem has any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bounds: Option<crate::problem::Bounds>,
    pub controller: &'static str,
    /// The measured state (a number for the thesis' scalar problem, else a list).
    pub x: Point<MAX_STATES>,
    /// The first control (a number for the thesis' scalar problem, else a list).
    pub u: Point<MAX_CONTROLS>,
    /// init's plan U: N controls.
    pub u_sequence: Option<Rows>,
    /// tree: one control per node in stage order; saa, moments: their
    /// open-loop sequence.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub solution: Option<Rows>,
    pub value: Option<f64>,
    pub fallbacks: u64,
    pub halved_steps: u64,
}

/// What `control` prints a controller's own solution as.
fn solution_label(kind: ControllerKind) -> &'static str {
    match kind {
        ControllerKind::Tree => "controls per tree node (stage order)",
        _ => "own U",
    }
}

/// Runs controller `kind` (with `options`) once at the measured state `x`:
/// the problem checked for it first, a non-finite control an error naming
/// plant, controller and state.
pub fn control(
    problem: &Problem,
    kind: ControllerKind,
    options: &ControllerOptions,
    x: &[f64],
) -> Result<ControlReport> {
    ControlSession::new(problem, kind, options)?.report(x)
}

/// What `control` does, kept for many measured states: the problem checked
/// once, the controller built once, and every call checked as `control`
/// checks its one (a front end that asks at many states gets, at each, the
/// answer `control` gives there).
pub struct ControlSession {
    problem: Problem,
    kind: ControllerKind,
    ctrl: Box<dyn Controller>,
    /// The counters at the end of the last call: a report counts the events
    /// of its own call (of construction and the call for the first one, as a
    /// fresh controller does).
    counted: Fallbacks,
}

impl ControlSession {
    /// Checks `options` and the problem for `kind` and builds the controller.
    pub fn new(
        problem: &Problem,
        kind: ControllerKind,
        options: &ControllerOptions,
    ) -> Result<ControlSession> {
        options.validate_for(problem)?;
        check_controllers_with(problem, &[kind], options)?;
        Ok(ControlSession {
            problem: problem.clone(),
            kind,
            ctrl: kind.build_with(problem, options),
            counted: Fallbacks::default(),
        })
    }

    pub fn problem(&self) -> &Problem {
        &self.problem
    }

    pub fn kind(&self) -> ControllerKind {
        self.kind
    }

    /// The controller itself (for a closed loop).
    pub fn controller_mut(&mut self) -> &mut dyn Controller {
        self.ctrl.as_mut()
    }

    /// The decision at `x`: `x` of n finite numbers, the control and its
    /// successor `f(x, u)` finite, else the error `control` gives.
    pub fn decide(&mut self, x: &[f64]) -> Result<Decision> {
        let problem = &self.problem;
        let n = problem.states();
        if x.len() != n {
            return Err(Error::invalid(
                "x",
                format!(
                    "{} numbers, but plant '{}' has {n} states ({})",
                    x.len(),
                    problem.plant.name(),
                    problem.plant.state_names().join(", ")
                ),
            ));
        }
        if let Some(v) = x.iter().find(|v| !v.is_finite()) {
            return Err(Error::invalid("x", format!("{v} (must be finite)")));
        }
        let d = self.ctrl.decide(x);
        let mut next = [0.0; MAX_STATES];
        let next = &mut next[..n];
        if d.u.is_finite() {
            problem.plant.step(x, &d.u, next);
        }
        if !(d.u.is_finite() && next.iter().all(|v| v.is_finite())) {
            let what = if problem.plant.is_scalar_affine() {
                format!("f0(x) = {}, control u = {}", problem.plant.f0(x[0]), d.u)
            } else {
                format!("control u = {}, f(x, u) = {}", d.u, State::from_slice(next))
            };
            return Err(Error::non_finite(problem, self.kind.name(), what, x));
        }
        Ok(d)
    }

    /// [`ControlSession::decide`] with everything `control` reports.
    pub fn report(&mut self, x: &[f64]) -> Result<ControlReport> {
        let d = self.decide(x);
        let now = self.ctrl.fallbacks();
        let fb = now.since(&self.counted);
        self.counted = now;
        let d = d?;
        let problem = &self.problem;
        let ctrl = &self.ctrl;
        let kind = self.kind;
        let scalar = problem.plant.is_scalar_affine();
        let thesis_cost = problem.cost.is_scalar_thesis();
        let m = problem.controls();
        let flat = scalar;
        let rows = |v: &[f64]| Rows {
            data: v.to_vec(),
            width: m,
            flat,
        };
        let names = |v: Vec<&str>| (!scalar).then(|| v.iter().map(|s| s.to_string()).collect());
        Ok(ControlReport {
            plant_f0: problem.plant.f0_source().to_string(),
            plant: problem.plant.clone(),
            states: names(problem.plant.state_names()),
            controls: names(problem.plant.control_names()),
            sigma: problem.noise,
            a: thesis_cost.then(|| problem.cost.a()),
            c: thesis_cost.then(|| problem.cost.c()),
            cost: (!thesis_cost).then_some(problem.cost),
            horizon: problem.horizon,
            bounds: problem.is_bounded().then_some(problem.bounds),
            controller: kind.name(),
            x: Point {
                value: State::from_slice(x),
                flat,
            },
            u: Point { value: d.u, flat },
            u_sequence: ctrl.plan().map(rows),
            solution: ctrl.solution().map(rows),
            value: d.value.filter(|v| v.is_finite()),
            fallbacks: fb.total(),
            halved_steps: fb.halved_steps,
        })
    }
}

impl ControlReport {
    /// One JSON object.
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string(self)
            .map_err(|e| Error::Numerical(format!("cannot encode the report: {e}")))
    }

    /// The report for a person.
    pub fn to_text(&self) -> String {
        let kind = ControllerKind::from_name(self.controller).ok();
        let mut s = match (self.a, self.c) {
            (Some(a), Some(c)) => format!(
                "{} on {} (sigma {}, N {}, a {a}, c {c}) at x = {}\n",
                self.controller,
                self.plant,
                self.sigma.label(),
                self.horizon,
                *self.x
            ),
            _ => format!(
                "{} on {} (sigma {}, N {}) at x = {}\n",
                self.controller,
                self.plant,
                self.sigma.label(),
                self.horizon,
                *self.x
            ),
        };
        let fmt = |v: &[f64], p: usize| -> String {
            let parts: Vec<String> = v.iter().map(|u| format!("{u:.p$}")).collect();
            if parts.len() == 1 {
                parts[0].clone()
            } else {
                format!("({})", parts.join(", "))
            }
        };
        s.push_str(&format!("  u       = {}\n", fmt(&self.u, 12)));
        if let Some(b) = &self.bounds {
            s.push_str(&format!("  bounds  = {}\n", b.text(" x ")));
        }
        if let Some(v) = self.value {
            let what = if kind == Some(ControllerKind::Init) {
                "approximate value (4.6)"
            } else {
                "value estimate"
            };
            s.push_str(&format!("  {what} = {v:.12}\n"));
        }
        let seq = |r: &Rows| -> String {
            (0..r.len())
                .map(|i| fmt(r.row(i), 9))
                .collect::<Vec<_>>()
                .join(", ")
        };
        if let Some(r) = &self.u_sequence {
            s.push_str(&format!("  init U  = [{}]\n", seq(r)));
        }
        if let (Some(r), Some(k)) = (&self.solution, kind) {
            s.push_str(&format!("  {} = [{}]\n", solution_label(k), seq(r)));
        }
        s.push_str(&format!(
            "  fallbacks = {} (halved continuation steps: {})\n",
            self.fallbacks, self.halved_steps
        ));
        s
    }
}
