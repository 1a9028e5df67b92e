//! Known answers with bounds on the controls: a one-step linear-quadratic
//! problem, whose bounded optimum is the unbounded one clipped to the box
//! (every controller, scalar and in two dimensions); `lo = hi`, which fixes
//! the control; every control of bounded closed loops inside the box; and
//! bounds that are never active, which change no number.

use std::path::PathBuf;

use mpclab::controller::{Controller, ControllerKind, ControllerOptions};
use mpclab::problem::{Bounds, Cost, Noise, Plant, Problem};
use mpclab::sim::{closed_loop, noise};

fn plant_file(name: &str, text: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, text).unwrap();
    (dir, path)
}

/// The controllers that run in several dimensions.
const ND: [ControllerKind; 5] = [
    ControllerKind::Init,
    ControllerKind::Tree,
    ControllerKind::Saa,
    ControllerKind::Moments,
    ControllerKind::Opt,
];

fn scalar_bounds(lo: f64, hi: f64) -> Bounds {
    Bounds::new(&[lo], &[hi], &["u"]).unwrap()
}

/// How close each controller comes to the exact minimiser: the exact
/// methods to rounding, the grid methods to their grid's resolution.
fn tolerance(kind: ControllerKind, problem: &Problem) -> f64 {
    let sigma = problem.sigma();
    match kind {
        // Seven candidate successors 0.375 to 0.75 standard deviations apart.
        ControllerKind::Dp11 => 0.75 * sigma,
        // 202 points over the grid's span; 250 states x 300 controls.
        ControllerKind::Dp202 => 0.02,
        // The successor snaps to the nearest of its 250 states, so the
        // value is flat over a state cell, and the control is on a grid.
        ControllerKind::Static => {
            let ((lo, hi), (ulo, uhi)) = mpclab::controller::static_dp::grid_ranges(problem);
            let (dx, du) = ((hi - lo) / 249.0, (uhi - ulo) / 299.0);
            2.0 * (dx + du)
        }
        ControllerKind::Opt => 1e-6,
        // Its expectation integrates over the grid's span only (not
        // renormalised), which moves the minimiser by 7e-5 here.
        ControllerKind::Spline => 1e-3,
        _ => 1e-8,
    }
}

#[test]
fn one_step_lq_with_a_bound_gives_the_clipped_control_for_every_controller() {
    // x+ = 1.5 x + u + w, cost 1/2 (x^2 + 2 u^2) + 1/2 x1^2: u* = -0.5 x.
    let sigma = 0.2;
    let plant = Plant::inline("1.5*x", Some(sigma), Some(vec![-1.0, 0.0, 1.0])).unwrap();
    let free = Problem::new(plant, sigma, 1, Cost::scalar(2.0, 0.0)).unwrap();
    let bounded = free.clone().with_bounds(scalar_bounds(-0.3, 0.2)).unwrap();
    let states: [f64; 9] = [-1.0, -0.6, -0.45, -0.2, 0.0, 0.1, 0.3, 0.55, 1.0];
    for kind in ControllerKind::ALL {
        let mut f = kind.build(&free);
        let mut b = kind.build(&bounded);
        let tol = tolerance(kind, &free);
        for &x in &states {
            let exact: f64 = -0.5 * x;
            let clipped = exact.clamp(-0.3, 0.2);
            let uf = f.decide(&[x]).u[0];
            let ub = b.decide(&[x]).u[0];
            assert!(
                (uf - exact).abs() <= tol,
                "{kind} x = {x}: free {uf} vs {exact}"
            );
            assert!(
                (-0.3..=0.2).contains(&ub),
                "{kind} x = {x}: {ub} outside the bounds"
            );
            assert!(
                (ub - clipped).abs() <= tol,
                "{kind} x = {x}: bounded {ub} vs clipped {clipped}"
            );
            if (-0.3..=0.2).contains(&uf) && kind != ControllerKind::Static {
                // The free solution is feasible: it is kept, bit for bit
                // (static's table differs where the bound cuts its other rows).
                assert_eq!(ub.to_bits(), uf.to_bits(), "{kind} x = {x}");
            }
        }
    }
}

#[test]
fn equal_bounds_fix_the_control_everywhere() {
    let problem = Problem::thesis(Plant::sine(), 0.2)
        .unwrap()
        .with_bounds(scalar_bounds(0.1, 0.1))
        .unwrap();
    for kind in ControllerKind::ALL {
        let mut c = kind.build(&problem);
        for i in 0..11 {
            let x = -1.0 + 0.2 * i as f64;
            let d = c.decide(&[x]);
            assert_eq!(d.u[0], 0.1, "{kind} x = {x}");
            if let Some(plan) = c.plan() {
                assert!(plan.iter().all(|&u| u == 0.1), "{kind} x = {x}: {plan:?}");
            }
        }
    }
}

/// Every applied control, plan and solution of `kind` over `runs` noisy
/// closed loops from every initial state of `problem` lies in its box;
/// the share of steps with a bound active.
fn check_inside(problem: &Problem, kind: ControllerKind, runs: u64, steps: usize) -> f64 {
    let b = problem.bounds;
    let n = problem.states();
    let mut c = kind.build(problem);
    let (mut active, mut total) = (0usize, 0usize);
    for (i, x0) in problem.plant.x0_grid().iter().enumerate() {
        for run in 0..runs {
            let mut w = vec![0.0; steps * n];
            noise::fill(7, &problem.plant, &problem.noise, i, run, &mut w);
            let mut probe = Probe {
                inner: c.as_mut(),
                bounds: b,
                active: 0,
            };
            let t = closed_loop(&mut probe, x0, &w).unwrap();
            active += probe.active;
            for u in &t.u {
                assert!(b.contains(u), "{kind} from {x0}: applied {u}");
            }
            total += t.u.len();
        }
    }
    active as f64 / total as f64
}

/// A controller that checks every plan and solution as it goes.
struct Probe<'a> {
    inner: &'a mut dyn Controller,
    bounds: Bounds,
    active: usize,
}

impl Controller for Probe<'_> {
    fn name(&self) -> &'static str {
        self.inner.name()
    }
    fn problem(&self) -> &Problem {
        self.inner.problem()
    }
    fn decide(&mut self, x: &[f64]) -> mpclab::controller::Decision {
        let d = self.inner.decide(x);
        let name = self.inner.name();
        for u in [self.inner.plan(), self.inner.solution()]
            .into_iter()
            .flatten()
        {
            assert!(self.bounds.contains(u), "{name} at {x:?}: {u:?}");
        }
        if self.bounds.is_active(&d.u) {
            self.active += 1;
        }
        d
    }
    fn fallbacks(&self) -> mpclab::controller::Fallbacks {
        self.inner.fallbacks()
    }
}

#[test]
fn every_control_of_bounded_closed_loops_on_sine_is_inside_the_bounds() {
    let problem = Problem::thesis(Plant::sine(), 0.2)
        .unwrap()
        .with_bounds(scalar_bounds(-0.5, 0.5))
        .unwrap();
    for kind in ControllerKind::ALL {
        let share = check_inside(&problem, kind, 20, 10);
        // From x0 = +-1 the unbounded first control is about -+0.59. dp202
        // chooses among its grid's successors, and is on a bound only where
        // none of them is inside.
        if kind != ControllerKind::Dp202 {
            assert!(
                share > 0.01,
                "{kind}: a bound active in {share} of the steps"
            );
        }
    }
}

#[test]
fn every_control_of_bounded_closed_loops_on_the_pendulum_is_inside_the_bounds() {
    let plant = Plant::resolve("pendulum").unwrap();
    let problem = Problem::of_plant(plant)
        .unwrap()
        .with_bounds(scalar_bounds(-12.0, 12.0))
        .unwrap();
    for kind in ND {
        let share = check_inside(&problem, kind, 1, 20);
        assert!(
            share > 0.05,
            "{kind}: a bound active in {share} of the steps"
        );
    }
}

#[test]
fn bounds_that_are_never_active_change_no_number() {
    let free = Problem::thesis(Plant::shifted_sine(), 3.0).unwrap();
    let wide = free
        .clone()
        .with_bounds(scalar_bounds(-40.0, 40.0))
        .unwrap();
    let options = ControllerOptions::default();
    for kind in ControllerKind::ALL {
        let mut a = kind.build_with(&free, &options);
        let mut b = kind.build_with(&wide, &options);
        for (i, x0) in free.plant.x0_grid().iter().enumerate() {
            let mut w = vec![0.0; 10];
            noise::fill(3, &free.plant, &free.noise, i, 0, &mut w);
            let ta = closed_loop(a.as_mut(), x0, &w).unwrap();
            let tb = closed_loop(b.as_mut(), x0, &w).unwrap();
            assert_eq!(ta.cost.to_bits(), tb.cost.to_bits(), "{kind} from {x0}");
            for (ua, ub) in ta.u.iter().zip(&tb.u) {
                assert_eq!(ua[0].to_bits(), ub[0].to_bits(), "{kind} from {x0}");
            }
        }
    }
}

/// Two uncoupled linear states and controls: the one-step problem separates,
/// so its bounded optimum is the clipped one in every dimension.
const SEPARABLE: &str = r#"
name = "separable"
states = ["x1", "x2"]
controls = ["u1", "u2"]
f = ["0.9*x1 + u1", "1.1*x2 + 0.5*u2"]
Q = [1, 1]
R = [0.5, 1.0]
P = [1, 2]
horizon = 1
sigma = [0.1]
x0 = [[1.0, -1.0]]

[bounds]
u1 = [-0.3, 0.3]
u2 = [-0.2, 0.4]
"#;

#[test]
fn one_step_lq_in_two_dimensions_gives_the_clipped_controls() {
    let (_dir, path) = plant_file("separable.toml", SEPARABLE);
    let plant = Plant::from_file(&path).unwrap();
    let problem = Problem::of_plant(plant).unwrap();
    assert_eq!(problem.bounds.lo(), &[-0.3, -0.2]);
    // u_i* = -p b a x / (r + p b^2).
    let exact = |x: &[f64]| {
        [
            -0.9 * x[0] / (0.5 + 1.0),
            -2.0 * 0.5 * 1.1 * x[1] / (1.0 + 2.0 * 0.25),
        ]
    };
    let states = [[1.0, -1.0], [-0.2, 0.1], [0.5, 0.8], [-1.0, -0.3]];
    for kind in ND {
        let mut c = kind.build(&problem);
        for x in &states {
            let u = c.decide(x).u;
            let e = exact(x);
            let clipped = [e[0].clamp(-0.3, 0.3), e[1].clamp(-0.2, 0.4)];
            for i in 0..2 {
                assert!(
                    (u[i] - clipped[i]).abs() < 1e-6,
                    "{kind} at {x:?}: u = {u}, clipped optimum {clipped:?}"
                );
            }
            assert!(problem.bounds.contains(&u), "{kind} at {x:?}: {u}");
        }
    }
}

#[test]
fn a_problem_rejects_bounds_of_the_wrong_dimension() {
    let problem = Problem::thesis(Plant::sine(), 0.2).unwrap();
    let two = Bounds::new(&[0.0, 0.0], &[1.0, 1.0], &["a", "b"]).unwrap();
    let e = problem.with_bounds(two).unwrap_err().to_string();
    assert!(e.contains("2 controls"), "{e}");
    let _ = Noise::scalar(0.1);
}
