//! One closed-loop run (docs/ALGORITHMS.md#problem): bookkeeping and common random numbers.

use mpclab::controller::ControllerKind;
use mpclab::problem::{Plant, Problem};
use mpclab::sim::{closed_loop, noise, DEFAULT_STEPS};

#[test]
fn trajectory_is_consistent_with_the_plant_and_cost() {
    let problem = Problem::thesis(Plant::shifted_sine(), 3.0).unwrap();
    let mut w = [0.0; DEFAULT_STEPS];
    noise::fill(1, &problem.plant, &problem.noise, 0, 0, &mut w);
    for kind in ControllerKind::ALL {
        let mut c = kind.build(&problem);
        let t = closed_loop(c.as_mut(), &[-10.0], &w).unwrap();
        assert_eq!(t.x.len(), DEFAULT_STEPS + 1);
        assert_eq!(t.u.len(), DEFAULT_STEPS);
        assert_eq!(t.step_time.len(), DEFAULT_STEPS);
        for (k, wk) in w.iter().enumerate() {
            let next = problem.plant.f(t.x[k].first(), t.u[k].first()) + wk;
            assert_eq!(t.x[k + 1].first(), next);
            assert_eq!(t.stage_cost[k], problem.cost.stage(&t.x[k], &t.u[k]));
        }
        let total: f64 =
            t.stage_cost.iter().sum::<f64>() + problem.cost.terminal(&t.x[DEFAULT_STEPS]);
        assert!((t.cost - total).abs() < 1e-12 * total.max(1.0), "{kind}");
    }
}

#[test]
fn same_noise_same_run() {
    let problem = Problem::thesis(Plant::sine(), 0.3).unwrap();
    let mut w = [0.0; DEFAULT_STEPS];
    noise::fill(42, &problem.plant, &problem.noise, 3, 17, &mut w);
    let mut a = ControllerKind::Spline.build(&problem);
    let mut b = ControllerKind::Spline.build(&problem);
    let ta = closed_loop(a.as_mut(), &[0.4], &w).unwrap();
    let tb = closed_loop(b.as_mut(), &[0.4], &w).unwrap();
    assert_eq!(ta.x, tb.x);
    assert_eq!(ta.cost, tb.cost);
}

#[test]
fn non_finite_start_is_an_error() {
    let problem = Problem::thesis(Plant::sine(), 0.3).unwrap();
    let mut c = ControllerKind::Init.build(&problem);
    assert!(closed_loop(c.as_mut(), &[f64::NAN], &[0.0; 3]).is_err());
}

/// The Monte-Carlo runner computes the first step from each x0 once and
/// reuses it in every run: costs, standard errors and fallback counts must be
/// exactly those of independent closed loops, one call per step.
#[test]
fn monte_carlo_equals_independent_closed_loops() {
    use mpclab::sim::montecarlo::{self, McConfig};
    use mpclab::sim::stats::Welford;
    use mpclab::sink::NullSink;

    let problem = Problem::thesis(Plant::shifted_sine(), 5.0).unwrap();
    // From 20 the fixed continuation step fails (6 halved steps) and from -20
    // the path folds (the global minimiser): the shared first step carries
    // both kinds of fallback.
    let x0 = vec![-20.0, 0.0, 20.0];
    let kinds = vec![
        ControllerKind::Init,
        ControllerKind::Spline,
        ControllerKind::Dp11,
        ControllerKind::Static,
    ];
    let config = McConfig {
        problem: problem.clone(),
        x0: mpclab::vector::scalars(&x0),
        runs: 8,
        steps: DEFAULT_STEPS,
        seed: 5,
        controllers: kinds.clone(),
        threads: 2,
        limited_runs: vec![],
        record_runs: 0,
        controller_options: Default::default(),
    };
    let result = montecarlo::run(&config, &mut NullSink, &mut |_, _| {}).unwrap();
    let mut w = [0.0; DEFAULT_STEPS];
    for kind in kinds {
        let mut c = kind.build(&problem);
        let mut cost = vec![Welford::default(); x0.len()];
        for m in 0..config.runs {
            for (i, &x) in x0.iter().enumerate() {
                noise::fill(
                    config.seed,
                    &problem.plant,
                    &problem.noise,
                    i,
                    m as u64,
                    &mut w,
                );
                cost[i].push(closed_loop(c.as_mut(), &[x], &w).unwrap().cost);
            }
        }
        let r = result.controller(kind).unwrap();
        for i in 0..x0.len() {
            assert_eq!(
                r.cost[i].mean().to_bits(),
                cost[i].mean().to_bits(),
                "{kind} x0 {}",
                x0[i]
            );
            assert_eq!(
                r.cost[i].stderr().to_bits(),
                cost[i].stderr().to_bits(),
                "{kind}"
            );
        }
        assert_eq!(r.fallbacks, c.fallbacks(), "{kind}");
        if kind == ControllerKind::Init {
            let f = c.fallbacks();
            assert!(
                f.halved_steps > 0 && f.global > 0,
                "the test should exercise the safeguards"
            );
        }
        // Calls made: every step after the first, plus the first once per
        // worker and x0 (at most 2 workers).
        let later = (config.runs * x0.len() * (DEFAULT_STEPS - 1)) as u64;
        let n = r.step_times.count();
        assert!(
            n > later && n <= later + 2 * x0.len() as u64,
            "{kind}: {n} calls"
        );
    }
}
