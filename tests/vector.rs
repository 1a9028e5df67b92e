//! Known answers in n dimensions: a linear plant, where every controller must
//! return the LQ feedback (certainty equivalence), and `sine-pair`, two
//! uncoupled copies of the thesis' sine plant, where the controllers that
//! keep independent axes independent must give, coordinate by coordinate,
//! what they give on the scalar plant.

use std::path::PathBuf;

use mpclab::controller::modern::PointRule;
use mpclab::controller::{ControllerKind, ControllerOptions};
use mpclab::problem::{Noise, Plant, Problem};
use mpclab::sim::{closed_loop, noise};
use nalgebra::{DMatrix, DVector};

/// x+ = A x + B u + w with full Q, R, P and a correlated noise, n = 3, m = 2.
const LINEAR: &str = r#"
name = "linear3"
states = ["x1", "x2", "x3"]
controls = ["u1", "u2"]
f = [
    "1.0*x1 + 0.1*x2 + 0.1*u1",
    "0.9*x2 + 0.2*x3 + 0.05*u2",
    "0.05*x1 + 1.1*x3 + 0.1*u1 + 0.2*u2",
]
Q = [[2.0, 0.3, 0.0], [0.3, 1.0, 0.1], [0.0, 0.1, 1.5]]
R = [[0.5, 0.1], [0.1, 0.3]]
P = [[3.0, 0.0, 0.0], [0.0, 2.0, 0.2], [0.0, 0.2, 1.0]]
horizon = 5
sigma = [{ cov = [[0.04, 0.01, 0.0], [0.01, 0.09, 0.02], [0.0, 0.02, 0.01]] }]
x0 = [[1.0, -0.5, 0.3], [-2.0, 0.7, 1.5], [0.2, 0.0, -1.0]]
"#;

fn plant_file(name: &str, text: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, text).unwrap();
    (dir, path)
}

/// The finite-horizon Riccati gain `K_0` of `x+ = A x + B u`.
fn lq_gain(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
    n: usize,
) -> DMatrix<f64> {
    let mut v = p.clone();
    let mut k = DMatrix::zeros(b.ncols(), a.nrows());
    for _ in 0..n {
        let s = r + b.transpose() * &v * b;
        k = s.lu().solve(&(b.transpose() * &v * a)).unwrap();
        v = q + a.transpose() * &v * (a - b * &k);
        v = 0.5 * (&v + v.transpose());
    }
    k
}

#[test]
fn every_controller_returns_the_lq_feedback_on_a_linear_plant() {
    let (_dir, path) = plant_file("linear3.toml", LINEAR);
    let plant = Plant::from_file(&path).unwrap();
    let problem = Problem::of_plant(plant.clone()).unwrap();
    let c = &problem.cost;
    let mat = |v: &[f64], r: usize| DMatrix::from_row_slice(r, v.len() / r, v);
    let a = DMatrix::from_row_slice(3, 3, &[1.0, 0.1, 0.0, 0.0, 0.9, 0.2, 0.05, 0.0, 1.1]);
    let b = DMatrix::from_row_slice(3, 2, &[0.1, 0.0, 0.0, 0.05, 0.1, 0.2]);
    let k = lq_gain(
        &a,
        &b,
        &mat(c.q(), 3),
        &mat(c.r(), 2),
        &mat(c.p(), 3),
        problem.horizon,
    );
    let mut variants: Vec<(String, ControllerKind, ControllerOptions)> = Vec::new();
    for kind in [ControllerKind::Init, ControllerKind::Saa] {
        variants.push((kind.name().into(), kind, ControllerOptions::default()));
    }
    for (r, rule) in [
        (1, PointRule::Product),
        (2, PointRule::Product),
        (1, PointRule::Sigma),
        (3, PointRule::Sigma),
    ] {
        let o = ControllerOptions {
            tree_robust_horizon: r,
            tree_rule: rule,
            ..Default::default()
        };
        variants.push((
            format!("tree R={r} {}", rule.name()),
            ControllerKind::Tree,
            o,
        ));
    }
    for rule in [PointRule::Sigma, PointRule::Product] {
        let o = ControllerOptions {
            moments_rule: rule,
            ..Default::default()
        };
        variants.push((
            format!("moments {}", rule.name()),
            ControllerKind::Moments,
            o,
        ));
    }
    let odd = ControllerOptions {
        saa_samples: 33,
        ..Default::default()
    };
    variants.push(("saa K=33".into(), ControllerKind::Saa, odd));
    for (label, kind, options) in variants {
        options.validate_for(&problem).unwrap();
        let mut ctrl = kind.build_with(&problem, &options);
        for x in plant.x0_grid() {
            let d = ctrl.decide(&x);
            let want = -(&k * DVector::from_column_slice(&x));
            for j in 0..2 {
                assert!(
                    (d.u[j] - want[j]).abs() < 1e-9,
                    "{label} at {x}: u = {:?}, LQ {:?}",
                    &d.u[..],
                    want.as_slice()
                );
            }
            assert_eq!(ctrl.fallbacks().total(), 0, "{label}");
        }
    }
}

fn sine_pair(sigma: f64) -> Problem {
    let noise = Noise::from_std(&[sigma, sigma]).unwrap();
    Problem::of_plant_at(Plant::from_name("sine-pair").unwrap(), noise).unwrap()
}

/// The largest difference between each coordinate of the pair's control and
/// the scalar controller's on that coordinate, over the pair's x0 grid, and
/// the points where it exceeds `tol`.
fn separation(
    kind: ControllerKind,
    options: &ControllerOptions,
    sigma: f64,
    tol: f64,
) -> (f64, Vec<String>) {
    let pair = sine_pair(sigma);
    let sine = Problem::thesis(Plant::sine(), sigma).unwrap();
    let mut c2 = kind.build_with(&pair, options);
    let mut c1 = kind.build_with(&sine, options);
    let (mut worst, mut bad) = (0.0_f64, Vec::new());
    for x in pair.plant.x0_grid() {
        let d = c2.decide(&x);
        let e = (0..2)
            .map(|i| (d.u[i] - c1.decide(&[x[i]]).u[0]).abs())
            .fold(0.0, f64::max);
        if e > tol {
            bad.push(format!("{x}: {e:.2e}"));
        }
        worst = worst.max(e);
    }
    (worst, bad)
}

#[test]
fn init_and_moments_on_sine_pair_are_the_scalar_controllers_per_coordinate() {
    let product = ControllerOptions {
        moments_rule: PointRule::Product,
        ..Default::default()
    };
    for sigma in [0.1, 0.2, 0.3] {
        for (kind, options) in [
            (ControllerKind::Init, ControllerOptions::default()),
            (ControllerKind::Moments, product),
        ] {
            let (worst, bad) = separation(kind, &options, sigma, 1e-9);
            assert!(
                bad.is_empty(),
                "{kind} sigma {sigma}: {worst:.2e} at {bad:?}"
            );
        }
    }
}

#[test]
fn moments_2n_plus_1_points_do_not_keep_the_axes_independent() {
    // The 2n+1 points give the uncoupled axes a covariance (module docs of
    // controller::nd::moments), so the pair's control differs from the
    // scalar one wherever both coordinates are away from the target.
    let (worst, bad) = separation(
        ControllerKind::Moments,
        &ControllerOptions::default(),
        0.2,
        1e-9,
    );
    assert!(worst > 1e-3 && bad.len() >= 8, "{worst:.2e} at {bad:?}");
}

#[test]
fn a_closed_loop_of_init_on_sine_pair_costs_the_two_scalar_runs() {
    let pair = sine_pair(0.2);
    let sine = Problem::thesis(Plant::sine(), 0.2).unwrap();
    let mut c2 = ControllerKind::Init.build(&pair);
    let mut c1 = ControllerKind::Init.build(&sine);
    let steps = 10;
    for (i, x) in pair.plant.x0_grid().iter().enumerate() {
        for run in 0..3 {
            let mut w = vec![0.0; 2 * steps];
            noise::fill(7, &pair.plant, &pair.noise, i, run, &mut w);
            let t2 = closed_loop(c2.as_mut(), x, &w).unwrap();
            let w1: Vec<f64> = w.iter().step_by(2).copied().collect();
            let w2: Vec<f64> = w.iter().skip(1).step_by(2).copied().collect();
            let a = closed_loop(c1.as_mut(), &[x[0]], &w1).unwrap();
            let b = closed_loop(c1.as_mut(), &[x[1]], &w2).unwrap();
            assert!(
                (t2.cost - (a.cost + b.cost)).abs() < 1e-8 * (1.0 + t2.cost),
                "{x} run {run}: {} vs {} + {}",
                t2.cost,
                a.cost,
                b.cost
            );
        }
    }
}

#[test]
fn tree_on_sine_pair_is_the_scalar_tree_per_coordinate_where_both_reach_one_minimum() {
    // The pair's objective is the sum of two copies of the scalar tree's
    // (the product branching keeps the axes independent), but Newton's
    // shift and step length are shared by both axes, so from the same start
    // the pair can end in another local minimum of one axis than the scalar
    // solve. At sigma 0.1 and 0.3 none does; at 0.2 eight points do (a
    // coordinate at +-1 beside one at +-0.5), and there the pair's minimum
    // is the lower.
    let options = ControllerOptions::default();
    for sigma in [0.1, 0.3] {
        let (worst, bad) = separation(ControllerKind::Tree, &options, sigma, 1e-8);
        assert!(bad.is_empty(), "sigma {sigma}: {worst:.2e} at {bad:?}");
    }
    let pair = sine_pair(0.2);
    let sine = Problem::thesis(Plant::sine(), 0.2).unwrap();
    let mut c2 = ControllerKind::Tree.build_with(&pair, &options);
    let mut c1 = ControllerKind::Tree.build_with(&sine, &options);
    let (mut same, mut lower) = (0, 0);
    for x in pair.plant.x0_grid() {
        let d = c2.decide(&x);
        let (a, b) = (c1.decide(&[x[0]]), c1.decide(&[x[1]]));
        let e = (d.u[0] - a.u[0]).abs().max((d.u[1] - b.u[0]).abs());
        let (j2, j1) = (d.value.unwrap(), a.value.unwrap() + b.value.unwrap());
        if e < 1e-8 {
            same += 1;
            assert!((j2 - j1).abs() < 1e-10 * j1, "{x}: {j2} vs {j1}");
        } else {
            assert!(
                j2 < j1 - 1e-6,
                "{x}: another minimum, not a lower one: {j2} vs {j1}"
            );
            lower += 1;
        }
    }
    assert_eq!((same, lower), (17, 8));
}
