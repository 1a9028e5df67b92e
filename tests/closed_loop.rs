//! One closed-loop run (SPEC §1): bookkeeping and common random numbers.

use mpclab::controller::ControllerKind;
use mpclab::problem::{Plant, Problem};
use mpclab::sim::{closed_loop, noise, DEFAULT_STEPS};

#[test]
fn trajectory_is_consistent_with_the_plant_and_cost() {
    let problem = Problem::thesis(Plant::ShiftedSine, 3.0).unwrap();
    let mut w = [0.0; DEFAULT_STEPS];
    noise::fill(1, problem.plant, problem.sigma, 0, 0, &mut w);
    for kind in ControllerKind::ALL {
        let mut c = kind.build(&problem);
        let t = closed_loop(c.as_mut(), -10.0, &w).unwrap();
        assert_eq!(t.x.len(), DEFAULT_STEPS + 1);
        assert_eq!(t.u.len(), DEFAULT_STEPS);
        assert_eq!(t.step_time.len(), DEFAULT_STEPS);
        for (k, wk) in w.iter().enumerate() {
            let next = problem.plant.f(t.x[k], t.u[k]) + wk;
            assert_eq!(t.x[k + 1], next);
            assert_eq!(t.stage_cost[k], problem.cost.stage(t.x[k], t.u[k]));
        }
        let total: f64 =
            t.stage_cost.iter().sum::<f64>() + problem.cost.terminal(t.x[DEFAULT_STEPS]);
        assert!((t.cost - total).abs() < 1e-12 * total.max(1.0), "{kind}");
    }
}

#[test]
fn same_noise_same_run() {
    let problem = Problem::thesis(Plant::Sine, 0.3).unwrap();
    let mut w = [0.0; DEFAULT_STEPS];
    noise::fill(42, problem.plant, problem.sigma, 3, 17, &mut w);
    let mut a = ControllerKind::Spline.build(&problem);
    let mut b = ControllerKind::Spline.build(&problem);
    let ta = closed_loop(a.as_mut(), 0.4, &w).unwrap();
    let tb = closed_loop(b.as_mut(), 0.4, &w).unwrap();
    assert_eq!(ta.x, tb.x);
    assert_eq!(ta.cost, tb.cost);
}

#[test]
fn non_finite_start_is_an_error() {
    let problem = Problem::thesis(Plant::Sine, 0.3).unwrap();
    let mut c = ControllerKind::Init.build(&problem);
    assert!(closed_loop(c.as_mut(), f64::NAN, &[0.0; 3]).is_err());
}
