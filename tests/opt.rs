//! Accuracy checks of the reference controller `opt`: grid
//! refinement and widening, the expectation against independent quadrature,
//! the linear-quadratic known answer, Monte-Carlo of the N-step policy, and
//! robustness / allocation-freedom of `decide`.

mod common;

use mpclab::problem::Noise;
use std::sync::Arc;

use common::allocations;

use mpclab::controller::opt::{
    dp_stage, successor_range, table_for, Expectation, Opt, OptConfig, OptTable, StateGrid,
};
use mpclab::controller::{Controller, ControllerKind};
use mpclab::math::gauss::gauss_hermite;
use mpclab::math::riccati::scalar_gains;
use mpclab::math::spline::CubicSpline;
use mpclab::problem::{Bounds, Cost, Plant, Problem};
use mpclab::sim::noise;

fn thesis_cases() -> Vec<Problem> {
    Plant::thesis()
        .into_iter()
        .flat_map(|p| {
            p.sigma_sweep()
                .into_iter()
                .map(move |s| Problem::thesis(p.clone(), s).unwrap())
        })
        .collect()
}

/// Largest |du| and relative |dJ_0| between two tables over the thesis x0 grid.
fn max_differences(a: &OptTable, b: &OptTable) -> (f64, f64) {
    let plant = a.problem().plant.clone();
    let (mut du, mut dj) = (0.0f64, 0.0f64);
    for x in plant.x0_values() {
        let (ua, ja) = a.decide(x);
        let (ub, jb) = b.decide(x);
        du = du.max((ua - ub).abs());
        dj = dj.max(((ja - jb) / jb).abs());
    }
    (du, dj)
}

/// Grid refinement: the default 3001 points against 6001. Measured maxima
/// over the 11 x0 of each case: |du| <= 1.9e-8 and relative |dJ_0| <= 2e-10
/// (shifted-sine/1 and sine/0.1 the largest); the Monte-Carlo standard errors
/// are ~1e-3 relative. No state of any stage is clamped to the border of the
/// successor range, in either table.
#[test]
fn grid_refinement_changes_nothing_that_matters() {
    for problem in thesis_cases() {
        let coarse = table_for(&problem);
        let fine = OptTable::build(
            &problem,
            &OptConfig {
                points: 2 * mpclab::controller::opt::DEFAULT_POINTS - 1,
                ..OptConfig::default()
            },
        )
        .unwrap();
        assert!(
            coarse.clamped().iter().all(|&c| c == 0),
            "{problem:?}: {:?}",
            coarse.clamped()
        );
        assert!(
            fine.clamped().iter().all(|&c| c == 0),
            "{problem:?}: {:?}",
            fine.clamped()
        );
        let (du, dj) = max_differences(&coarse, &fine);
        assert!(du < 1e-6 && dj < 1e-8, "{problem:?}: du {du:e}, dJ {dj:e}");
        // A coarse grid (101 points) is measurably different: the check has teeth.
        let rough = OptTable::build(
            &problem,
            &OptConfig {
                points: 101,
                ..OptConfig::default()
            },
        )
        .unwrap();
        let (du, dj) = max_differences(&rough, &fine);
        assert!(
            du > 1e-6 || dj > 1e-8,
            "{problem:?}: 101 points too good? {du:e} {dj:e}"
        );
    }
}

/// Widening the successor range (and with it the grid) by 2 sigma + 1 on each
/// side at the same spacing: measured |du| <= 3.2e-13, relative |dJ_0| <= 1e-15.
#[test]
fn widening_the_range_changes_nothing_measurable() {
    for problem in thesis_cases() {
        let base = table_for(&problem);
        let wide = OptTable::build(
            &problem,
            &OptConfig {
                widen: 2.0 * problem.sigma() + 1.0,
                ..OptConfig::default()
            },
        )
        .unwrap();
        assert_eq!(wide.grid().spacing(), base.grid().spacing());
        assert!(wide.grid().len() > base.grid().len() + 100);
        let (du, dj) = max_differences(&base, &wide);
        assert!(
            du < 1e-10 && dj < 1e-13,
            "{problem:?}: du {du:e}, dJ {dj:e}"
        );
    }
}

/// 20-point Gauss-Legendre on [-1, 1] by Golub-Welsch (independent of the code under test).
fn legendre(n: usize) -> Vec<(f64, f64)> {
    let j = nalgebra::DMatrix::from_fn(n, n, |i, k| {
        if i + 1 == k || k + 1 == i {
            let m = i.max(k) as f64;
            m / (4.0 * m * m - 1.0).sqrt()
        } else {
            0.0
        }
    });
    let e = nalgebra::SymmetricEigen::new(j);
    (0..n)
        .map(|i| (e.eigenvalues[i], 2.0 * e.eigenvectors[(0, i)].powi(2)))
        .collect()
}

/// Composite Gauss-Legendre of `spline(y) N(y; mean, sd^2)` over `mean +- 12 sd`,
/// one 20-point panel per spline piece (cut at the breaks, where the spline's
/// third derivative jumps), evaluating the spline through `eval`.
fn gl_expectation(spline: &CubicSpline, mean: f64, sd: f64, rule: &[(f64, f64)]) -> f64 {
    let (lo, hi) = (mean - 12.0 * sd, mean + 12.0 * sd);
    let mut cuts = vec![lo];
    cuts.extend(
        spline
            .breaks()
            .iter()
            .copied()
            .filter(|&b| b > lo && b < hi),
    );
    cuts.push(hi);
    let norm = 1.0 / (sd * (2.0 * std::f64::consts::PI).sqrt());
    let mut total = 0.0;
    for seg in cuts.windows(2) {
        let (c, r) = (0.5 * (seg[0] + seg[1]), 0.5 * (seg[1] - seg[0]));
        for &(z, w) in rule {
            let y = c + r * z;
            total += r * w * spline.eval(y) * norm * (-0.5 * ((y - mean) / sd).powi(2)).exp();
        }
    }
    total
}

/// The expectations `Q_k = E[J_k(s + w)]`, k = 1..N-1, of the tables against
/// the erf closed form (`CubicSpline::gaussian_integral`) and composite
/// Gauss-Legendre on the same spline of `J_k`. Measured: both agree with the
/// tables to a few 1e-15 relative. Gauss-Hermite with 40 nodes on the same
/// spline, at successor means within the x0 sweep +- 2 sigma, is off by up to
/// (absolute) 1.1e-2 (shifted-sine/1, Q_1), 7.5e-3 (shifted-sine/5), 1e-4
/// (shifted-sine/3), 9e-6 (sine/0.3): the kinks and sub-sigma ripples of
/// `J_k` (docs/ALGORITHMS.md#numerical-notes).
#[test]
fn expectation_is_exact_and_gauss_hermite_is_not() {
    let rule = legendre(20);
    let (gh_z, gh_w) = gauss_hermite(40);
    for (plant, sigma, gh_min) in [
        (Plant::sine(), 0.3, 3e-6),
        (Plant::shifted_sine(), 1.0, 5e-3),
        (Plant::shifted_sine(), 5.0, 3e-3),
    ] {
        let problem = Problem::thesis(plant.clone(), sigma).unwrap();
        let table = table_for(&problem);
        let grid = table.grid();
        let first = *grid.successor_indices().start();
        let sweep = plant.x0_values();
        let (mut err_cf, mut err_gl, mut err_gh) = (0.0f64, 0.0f64, 0.0f64);
        for k in 1..problem.horizon {
            let mut jk = CubicSpline::new();
            jk.fit(&grid.points(), table.values(k)).unwrap();
            let q = table.successor_cost(k - 1).values();
            for i in grid.successor_indices() {
                let s = grid.x(i);
                let mine = q[i - first];
                if i % 53 == 0 {
                    let cf = jk.gaussian_integral(s, sigma, f64::NEG_INFINITY, f64::INFINITY);
                    let gl = gl_expectation(&jk, s, sigma, &rule);
                    err_cf = err_cf.max(((mine - cf) / cf).abs());
                    err_gl = err_gl.max(((mine - gl) / gl).abs());
                }
                if s >= sweep[0] - 2.0 * sigma && s <= sweep[10] + 2.0 * sigma {
                    let gh: f64 = gh_z
                        .iter()
                        .zip(&gh_w)
                        .map(|(&z, &w)| w * jk.eval(s + sigma * z))
                        .sum();
                    err_gh = err_gh.max((gh - mine).abs());
                }
            }
        }
        assert!(err_cf < 1e-12, "{plant}/{sigma}: closed form {err_cf:e}");
        assert!(err_gl < 1e-12, "{plant}/{sigma}: Gauss-Legendre {err_gl:e}");
        assert!(
            err_gh > gh_min,
            "{plant}/{sigma}: Gauss-Hermite-40 only {err_gh:e}"
        );
    }
}

/// Linear plants are linear-quadratic: by certainty equivalence the stages keep
/// `J_k` quadratic, `J_k(x) = K_k (x - c)^2 + sigma^2 sum_{j>k} K_j` with the
/// Riccati `K_k` (here `x+ = A x + u + w`, `q = qN = 1/2`, `r = a/2`), and the
/// successor `s* = c + (A - L_k)(x - c)`. Measured: relative error in `J_k`
/// <= 2e-15, in `s*` <= 5e-13.
#[test]
fn linear_plant_reproduces_the_riccati_solution() {
    let n_steps = 5;
    for (slope, sigma, a, c) in [
        (1.0, 0.1, 2.0, 0.0),
        (0.6, 0.5, 1.0, 0.0),
        (1.0, 0.3, 0.5, 0.7),
    ] {
        let grid = StateGrid::with_points(c - 4.0, c + 4.0, 1201, sigma, 9.0).unwrap();
        let kernel = Expectation::new(&grid, sigma);
        let cost = Cost::scalar(a, c);
        let mut gains = vec![0.0; n_steps];
        let mut ks = vec![0.0; n_steps + 1];
        scalar_gains(slope, 1.0, 0.5, 0.5 * a, 0.5, &mut gains, &mut ks);
        let xs = grid.points();
        let mut j: Vec<f64> = xs.iter().map(|&x| cost.terminal1(x)).collect();
        let mut constant = 0.0;
        for k in (0..n_steps).rev() {
            let stage =
                dp_stage(&grid, &kernel, &j, |x| slope * x, &cost, &Bounds::none(1)).unwrap();
            assert_eq!(stage.clamped, 0, "A={slope} stage {k}");
            constant += sigma * sigma * ks[k + 1];
            for (i, &x) in xs.iter().enumerate() {
                let want = ks[k] * (x - c).powi(2) + constant;
                let got = stage.values[i];
                assert!(
                    (got - want).abs() < 1e-12 * want.max(1.0),
                    "A={slope} k={k} x={x}: {got} vs {want}"
                );
                let s_want = c + (slope - gains[k]) * (x - c);
                assert!((stage.argmin[i] - s_want).abs() < 1e-10, "k={k} x={x}");
            }
            j = stage.values;
        }
    }
}

/// Monte-Carlo of the N-step problem (not the closed loop): the optimal policy
/// (stage k uses `Q_{k+1}`) from x0 has mean cost `J_0(x0)` within 3 standard
/// errors, and the receding-horizon policies of `init` and `spline`, run for
/// the same N steps on the same noise, are not better beyond 3 standard errors
/// of the paired difference. Measured (seed 77): |MC - J_0| <= 2.1 standard
/// errors (sine/0.2 x0=-1: 1.3848 +- 0.0073 vs 1.3999; shifted-sine/3 x0=-10:
/// 95.996 +- 0.473 vs 96.251); the receding-horizon policies are worse by
/// 0.07..0.16 (sine/0.2) and 0.09..5.6 (shifted-sine/3), many standard
/// errors: they plan 5 steps ahead at every step although the horizon
/// shrinks, so this gap is partly structural.
#[test]
fn monte_carlo_of_the_n_step_problem_agrees_with_j0() {
    let runs = 3000u64;
    for (plant, sigma, x0s) in [
        (Plant::sine(), 0.2, vec![-1.0, 0.0, 0.6, 1.0]),
        (Plant::shifted_sine(), 3.0, vec![-10.0, 0.0, 10.0]),
    ] {
        let problem = Problem::thesis(plant.clone(), sigma).unwrap();
        let table = table_for(&problem);
        let n = problem.horizon;
        let mut others: Vec<Box<dyn Controller>> = [ControllerKind::Init, ControllerKind::Spline]
            .iter()
            .map(|k| k.build(&problem))
            .collect();
        for (ix, &x0) in x0s.iter().enumerate() {
            let (_, j0) = table.decide(x0);
            let mut w = vec![0.0; n];
            let mut opt_costs = Vec::with_capacity(runs as usize);
            let mut diffs = vec![Vec::with_capacity(runs as usize); others.len()];
            for m in 0..runs {
                noise::fill(77, &plant, &Noise::scalar(sigma).unwrap(), ix, m, &mut w);
                let mut x = x0;
                let mut total = 0.0;
                for (k, &wk) in w.iter().enumerate() {
                    let (u, _) = table.decide_stage(k, x);
                    total += problem.cost.stage1(x, u);
                    x = plant.f(x, u) + wk;
                }
                total += problem.cost.terminal1(x);
                opt_costs.push(total);
                for (o, d) in others.iter_mut().zip(diffs.iter_mut()) {
                    let mut x = x0;
                    let mut c = 0.0;
                    for &wk in &w {
                        let u = o.decide(&[x]).u[0];
                        c += problem.cost.stage1(x, u);
                        x = plant.f(x, u) + wk;
                    }
                    c += problem.cost.terminal1(x);
                    d.push(c - total);
                }
            }
            let (mean, se) = mean_se(&opt_costs);
            assert!(
                (mean - j0).abs() < 3.0 * se,
                "{plant}/{sigma} x0={x0}: MC {mean} +- {se} vs J0 {j0}"
            );
            for (o, d) in others.iter().zip(&diffs) {
                let (dm, dse) = mean_se(d);
                assert!(
                    dm > -3.0 * dse,
                    "{plant}/{sigma} x0={x0}: {} beats opt on the N-step cost by {dm} +- {dse}",
                    o.name()
                );
            }
        }
    }
}

fn mean_se(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

/// The run-time search (windows around the tabulated local minima) gives the
/// same control and value as a full scan of the successor range, on a dense
/// set of states inside the grid and beyond it; and at the grid states the
/// control is the tabulated one.
#[test]
fn windowed_search_equals_full_scan() {
    for problem in thesis_cases() {
        let table = table_for(&problem);
        let (lo, hi) = table.grid().range();
        let width = hi - lo;
        for i in 0..20001 {
            let x = lo - 0.1 * width + 1.2 * width * i as f64 / 20000.0;
            let (u, v) = table.decide(x);
            let (uf, vf) = table.decide_stage(0, x);
            assert!(
                (v - vf).abs() <= 1e-13 * vf.abs().max(1.0),
                "{problem:?} x={x}: {v} vs {vf}"
            );
            // Equal values with different controls would be an exact tie.
            assert!((u - uf).abs() < 1e-9, "{problem:?} x={x}: u {u} vs {uf}");
        }
        let f0 = |x: f64| problem.plant.f0(x);
        for (j, &s) in table.argmin(0).iter().enumerate().step_by(97) {
            let x = table.grid().x(j);
            let (u, v) = table.decide(x);
            assert!((u - (s - f0(x))).abs() < 1e-12, "{problem:?} x={x}");
            assert!((v - table.values(0)[j]).abs() < 1e-12 * v.max(1.0));
        }
    }
}

/// Finite controls and values over wide state ranges (sine [-4, 4],
/// shifted-sine [-40, 40]), none clamped to the successor range there, and no
/// allocation in `decide` after the first call.
#[test]
fn wide_ranges_are_finite_and_decide_allocates_nothing() {
    for problem in thesis_cases() {
        let wide = 4.0 * extent(&problem);
        let mut opt = Opt::new(&problem);
        opt.decide(&[0.3]);
        let before = allocations();
        for i in 0..=800 {
            let x = -wide + 2.0 * wide * i as f64 / 800.0;
            let d = opt.decide(&[x]);
            let v = d.value.unwrap();
            assert!(
                d.u.is_finite() && v.is_finite() && v > 0.0,
                "{problem:?} x={x}: {d:?}"
            );
            // The stage cost alone bounds the value from below.
            assert!(v >= problem.cost.terminal1(x), "{problem:?} x={x}");
        }
        assert_eq!(allocations() - before, 0, "{problem:?}: decide allocated");
        assert_eq!(opt.clamped_calls(), 0, "{problem:?}");
        assert_eq!(opt.name(), "opt");
        assert_eq!(opt.fallbacks(), Default::default());
    }
    // Far out the shifted-sine drift leaves the successor range: the control is
    // clamped to its border, finite, and counted.
    let problem = Problem::thesis(Plant::shifted_sine(), 1.0).unwrap();
    let mut opt = Opt::new(&problem);
    let d = opt.decide(&[-400.0]);
    assert!(d.u.is_finite() && d.value.unwrap().is_finite());
    assert_eq!(opt.clamped_calls(), 1);
}

/// The table is built once per problem and shared; the range rule covers the
/// thesis' x0 sweep and puts c inside the successor range.
#[test]
fn table_is_cached_and_range_rule_is_sane() {
    let p = Problem::thesis(Plant::sine(), 0.2).unwrap();
    assert!(Arc::ptr_eq(&table_for(&p), &table_for(&p)));
    let q = Problem::thesis(Plant::sine(), 0.3).unwrap();
    assert!(!Arc::ptr_eq(&table_for(&p), &table_for(&q)));
    for problem in thesis_cases() {
        let t = table_for(&problem);
        let (lo, hi) = t.grid().range();
        let sweep = problem.plant.x0_values();
        assert!(lo < sweep[0] && hi > sweep[10]);
        let (s_lo, s_hi) = t.grid().successor_range();
        let (r_lo, r_hi) = successor_range(
            &problem.plant,
            problem.sigma(),
            problem.cost.c(),
            t.config().tail_sds,
        );
        let h = t.grid().spacing();
        assert!((s_lo - r_lo).abs() < 1e-9 && s_hi > r_hi - 1e-9 && s_hi < r_hi + h);
        assert!(s_lo - lo >= 9.0 * problem.sigma() && hi - s_hi >= 9.0 * problem.sigma());
    }
    // Another target moves the range with it.
    let (lo, hi) = successor_range(&Plant::sine(), 0.2, 5.0, 9.0);
    assert!(lo <= -2.4 && hi >= 6.4, "{lo} {hi}");
}

/// The largest |x0| of the plant's initial states: its state scale.
fn extent(problem: &Problem) -> f64 {
    problem
        .plant
        .x0_values()
        .iter()
        .fold(0.0f64, |m, x| m.max(x.abs()))
}
