//! Today's methods (tree, saa, moments) against known answers: the LQ
//! control on a linear plant (certainty equivalence holds there for all
//! three), init's control as the noise vanishes and for the robust horizon 0,
//! stationarity at every returned control (or a counted fallback), and no
//! allocation per call at non-default options.

mod common;

use common::allocations;
use mpclab::controller::modern::TOL;
use mpclab::controller::{
    Controller, ControllerKind, ControllerOptions, Init, Moments, Saa, Tree, TreeBeyond,
    TreeWeights,
};
use mpclab::problem::{Cost, Plant, Problem};

/// The first control of the finite-horizon LQ problem z+ = z + u (z = x - c),
/// cost 1/2 sum (z^2 + a u^2) + 1/2 z_N^2, by the scalar Riccati recursion.
fn lq_first_control(a: f64, n: usize, z: f64) -> f64 {
    let mut k = 1.0;
    let mut gain = 0.0;
    for _ in 0..n {
        gain = k / (a + k);
        k = 1.0 + a * k / (a + k);
    }
    -gain * z
}

fn tree_options(r: usize, weights: TreeWeights, beyond: TreeBeyond) -> ControllerOptions {
    ControllerOptions {
        tree_robust_horizon: r,
        tree_weights: weights,
        tree_beyond: beyond,
        ..Default::default()
    }
}

/// Every variant of the three methods worth checking.
fn variants(problem: &Problem) -> Vec<(String, Box<dyn Controller>)> {
    let mut v: Vec<(String, Box<dyn Controller>)> = Vec::new();
    for r in 1..=3 {
        for w in [TreeWeights::Probability, TreeWeights::Equal] {
            for b in [TreeBeyond::Zero, TreeBeyond::Hold] {
                v.push((
                    format!("tree R={r} {w:?} {b:?}"),
                    Box::new(Tree::new(problem, &tree_options(r, w, b))),
                ));
            }
        }
    }
    for k in [32, 7, 1] {
        let o = ControllerOptions {
            saa_samples: k,
            ..Default::default()
        };
        v.push((format!("saa K={k}"), Box::new(Saa::new(problem, &o))));
    }
    v.push((
        "moments".into(),
        Box::new(Moments::new(problem, &Default::default())),
    ));
    v
}

#[test]
fn on_a_linear_plant_all_three_return_the_lq_control() {
    let plant = Plant::inline("x", Some(0.5), None).unwrap();
    for (sigma, a, c, n) in [(0.5, 2.0, 0.0, 5), (2.0, 0.7, 1.5, 8)] {
        let problem = Problem::new(plant.clone(), sigma, n, Cost::scalar(a, c)).unwrap();
        for (name, mut ctrl) in variants(&problem) {
            for x in [-3.0, -1.0, 0.0, 0.4, 2.5] {
                let u = ctrl.decide(&[x]).u[0];
                let lq = lq_first_control(a, n, x - c);
                assert!(
                    (u - lq).abs() < 1e-9,
                    "{name} sigma={sigma} a={a} c={c} N={n} x={x}: u {u} vs LQ {lq}"
                );
            }
            assert_eq!(ctrl.fallbacks().total(), 0, "{name}");
        }
    }
}

#[test]
fn as_sigma_vanishes_they_tend_to_inits_control() {
    for plant in Plant::thesis() {
        let grid = plant.x0_values();
        let mut gaps = [0.0_f64; 2];
        for (j, sigma) in [1e-2, 1e-4].into_iter().enumerate() {
            let problem = Problem::thesis(plant.clone(), sigma).unwrap();
            let mut init = Init::new(&problem);
            for (name, mut ctrl) in variants(&problem) {
                for &x in &grid {
                    let u = ctrl.decide(&[x]).u[0];
                    let u_init = init.solve(x)[0];
                    let gap = (u - u_init).abs();
                    gaps[j] = gaps[j].max(gap);
                    // The surrogates differ from init's problem by O(sigma^2).
                    assert!(
                        gap < 200.0 * sigma * sigma + 1e-9,
                        "{name} {plant}/{sigma} x={x}: u {u} vs init {u_init}"
                    );
                }
            }
        }
        // And the gap does shrink.
        assert!(gaps[1] < 1e-2 * gaps[0] + 1e-10, "{plant}: {gaps:?}");
    }
}

#[test]
fn robust_horizon_zero_is_inits_control_exactly() {
    for (plant, sigma) in [(Plant::sine(), 0.2), (Plant::shifted_sine(), 3.0)] {
        let problem = Problem::thesis(plant.clone(), sigma).unwrap();
        let mut init = Init::new(&problem);
        for b in [TreeBeyond::Zero, TreeBeyond::Hold] {
            let mut tree = Tree::new(&problem, &tree_options(0, TreeWeights::Probability, b));
            for x in plant.x0_values() {
                let u = tree.decide(&[x]).u[0];
                assert_eq!(u.to_bits(), init.solve(x)[0].to_bits(), "{plant} x={x}");
            }
        }
    }
}

/// Every call is stationary to TOL at a strict local minimum, or counted as
/// a fallback (a stationary point that is not a minimum counts as a saddle,
/// and falls back too).
#[test]
fn every_control_is_stationary_or_a_counted_fallback() {
    let cases = [
        (Plant::sine(), 0.2),
        (Plant::sine(), 0.3),
        (Plant::shifted_sine(), 3.0),
        (Plant::shifted_sine(), 5.0),
        (Plant::from_name("bistable").unwrap(), 0.3),
        (Plant::from_name("hump").unwrap(), 0.2),
    ];
    let (mut calls, mut fallbacks, mut thesis_fallbacks) = (0u64, 0u64, 0u64);
    let mut saddles = 0u64;
    for (plant, sigma) in cases {
        let problem = Problem::thesis(plant.clone(), sigma).unwrap();
        let r2 = tree_options(2, TreeWeights::Probability, TreeBeyond::Zero);
        let mut tree = Tree::new(&problem, &Default::default());
        let mut tree2 = Tree::new(&problem, &r2);
        let mut saa = Saa::new(&problem, &Default::default());
        let mut moments = Moments::new(&problem, &Default::default());
        let mut states = plant.x0_values();
        states.extend([-30.0, 2.5, 17.0]);
        for &x in &states {
            let before = [
                tree.stats().fallbacks,
                tree2.stats().fallbacks,
                saa.stats().fallbacks,
                moments.stats().fallbacks,
            ];
            let us = [
                tree.decide(&[x]).u[0],
                tree2.decide(&[x]).u[0],
                saa.decide(&[x]).u[0],
                moments.decide(&[x]).u[0],
            ];
            let after = [
                (
                    tree.stats().fallbacks,
                    tree.residual(),
                    tree.fallbacks().dp_to_init,
                ),
                (
                    tree2.stats().fallbacks,
                    tree2.residual(),
                    tree2.fallbacks().dp_to_init,
                ),
                (
                    saa.stats().fallbacks,
                    saa.residual(),
                    saa.fallbacks().dp_to_init,
                ),
                (
                    moments.stats().fallbacks,
                    moments.residual(),
                    moments.fallbacks().dp_to_init,
                ),
            ];
            for (i, name) in ["tree", "tree R=2", "saa", "moments"].iter().enumerate() {
                let (fb, res, reported) = after[i];
                assert!(us[i].is_finite(), "{name} {plant}/{sigma} x={x}");
                assert_eq!(fb, reported, "{name}: the fallbacks reach the reports");
                calls += 1;
                if fb > before[i] {
                    fallbacks += 1;
                    if plant == Plant::sine() || plant == Plant::shifted_sine() {
                        thesis_fallbacks += 1;
                    }
                    eprintln!("{name} {plant}/{sigma} x={x}: fallback (residual {res:e})");
                } else {
                    assert!(
                        res < TOL,
                        "{name} {plant}/{sigma} x={x}: residual {res:e} and no fallback counted"
                    );
                }
            }
        }
        for st in [tree.stats(), tree2.stats(), saa.stats(), moments.stats()] {
            assert!(st.saddles <= st.fallbacks, "a saddle is a fallback");
            saddles += st.saddles;
        }
    }
    eprintln!("{fallbacks} fallbacks ({saddles} at a saddle) in {calls} calls");
    // Counting is not a licence: on the thesis' plants every call converges.
    assert_eq!(thesis_fallbacks, 0);
    assert!(
        fallbacks * 20 <= calls,
        "{fallbacks} fallbacks in {calls} calls"
    );
}

#[test]
fn calls_allocate_nothing_after_the_first_at_any_option() {
    let problem = Problem::thesis(Plant::shifted_sine(), 3.0).unwrap();
    let mut ctrls: Vec<Box<dyn Controller>> = vec![
        Box::new(Tree::new(
            &problem,
            &tree_options(3, TreeWeights::Equal, TreeBeyond::Hold),
        )),
        Box::new(Saa::new(
            &problem,
            &ControllerOptions {
                saa_samples: 33,
                ..Default::default()
            },
        )),
    ];
    for kind in ControllerKind::MODERN {
        ctrls.push(kind.build(&problem));
    }
    for c in &mut ctrls {
        c.decide(&[-10.0]);
        let before = allocations();
        for x in [-10.0, -4.0, 0.0, 3.0, 10.0, 25.0] {
            std::hint::black_box(c.decide(&[x]));
        }
        assert_eq!(allocations() - before, 0, "{}", c.name());
    }
}

#[test]
fn saa_noise_is_its_own_and_antithetic() {
    let problem = Problem::thesis(Plant::sine(), 0.2).unwrap();
    let o = |k| ControllerOptions {
        saa_samples: k,
        ..Default::default()
    };
    let a = Saa::new(&problem, &o(32));
    let b = Saa::new(&problem, &o(32));
    assert_eq!(a.noise(), b.noise(), "drawn from a fixed stream");
    let n = problem.horizon;
    for k in 0..n {
        let mean: f64 = (0..32).map(|j| a.noise()[j * n + k]).sum::<f64>();
        assert!(mean.abs() < 1e-15, "stage {k}: sum {mean}");
    }
    let odd = Saa::new(&problem, &o(7));
    assert_eq!(&odd.noise()[..6 * n], &a.noise()[..6 * n], "prefix shared");
    assert!(odd.noise()[6 * n..].iter().all(|&w| w == 0.0));
    // Not the run's noise: the spread is sigma's.
    let var = a.noise().iter().map(|w| w * w).sum::<f64>() / (32 * n) as f64;
    assert!((var.sqrt() - 0.2).abs() < 0.06, "{}", var.sqrt());
}

#[test]
fn the_factory_threads_the_options() {
    let problem = Problem::thesis(Plant::sine(), 0.2).unwrap();
    let r0 = tree_options(0, TreeWeights::Probability, TreeBeyond::Zero);
    let mut t0 = ControllerKind::Tree.build_with(&problem, &r0);
    let mut t1 = ControllerKind::Tree.build(&problem);
    let mut init = ControllerKind::Init.build(&problem);
    let x = -0.6;
    assert_eq!(t0.decide(&[x]).u[0], init.decide(&[x]).u[0]);
    assert!((t1.decide(&[x]).u[0] - init.decide(&[x]).u[0]).abs() > 1e-6);
}

/// On an odd plant with target c = 0 the problem at -x is the mirror image of
/// the problem at x (every noise value negated), and so is `tree`'s iteration:
/// its sums over a node's children and over a stage's nodes pair each node
/// with its mirror image, and a failing pivot's shift is its stage's largest.
/// So the controls at -x are those at x negated, bit for bit, and the minimum
/// reached is the same (without the pairing, rounding sent x = 0.6 of sine/0.2
/// to another minimum than x = -0.6).
#[test]
fn tree_is_exactly_mirror_symmetric_on_an_odd_plant() {
    let problem = Problem::thesis(Plant::sine(), 0.2).unwrap();
    for r in 1..=3 {
        for w in [TreeWeights::Probability, TreeWeights::Equal] {
            for b in [TreeBeyond::Zero, TreeBeyond::Hold] {
                let mut left = Tree::new(&problem, &tree_options(r, w, b));
                let mut right = left.clone();
                for x in [0.2, 0.4, 0.6, 0.8, 1.0, 1.7] {
                    let (dl, dr) = (left.decide(&[-x]), right.decide(&[x]));
                    assert_eq!(
                        dl.u[0].to_bits(),
                        (-dr.u[0]).to_bits(),
                        "R={r} {w:?} {b:?} x=+-{x}: u {} and {}",
                        dl.u,
                        dr.u
                    );
                    assert_eq!(dl.value, dr.value, "R={r} {w:?} {b:?} x=+-{x}");
                    // A stage's node i mirrors its node m - 1 - i.
                    let (nl, nr) = (left.node_controls(), right.node_controls());
                    let mut start = 0;
                    for k in 0..problem.horizon {
                        let m = 3usize.pow(k.min(r) as u32);
                        for i in 0..m {
                            assert_eq!(
                                nl[start + i].to_bits(),
                                (-nr[start + m - 1 - i]).to_bits(),
                                "R={r} {w:?} {b:?} x=+-{x}: stage {k} node {i}"
                            );
                        }
                        start += m;
                    }
                    assert_eq!(start, nl.len());
                }
                assert_eq!(left.stats(), right.stats(), "R={r} {w:?} {b:?}");
            }
        }
    }
}

/// The same for `saa` (its antithetic pairs are summed as pairs; an odd
/// sample count's last, noise-free sample is its own mirror image) and
/// `moments` (the two outer sigma points are summed first).
#[test]
fn saa_and_moments_are_exactly_mirror_symmetric_on_an_odd_plant() {
    let problem = Problem::thesis(Plant::sine(), 0.3).unwrap();
    type Mirrored = (String, Box<dyn Controller>, Box<dyn Controller>);
    let mut cases: Vec<Mirrored> = Vec::new();
    for k in [32, 7, 1] {
        let o = ControllerOptions {
            saa_samples: k,
            ..Default::default()
        };
        cases.push((
            format!("saa K={k}"),
            Box::new(Saa::new(&problem, &o)),
            Box::new(Saa::new(&problem, &o)),
        ));
    }
    cases.push((
        "moments".into(),
        Box::new(Moments::new(&problem, &Default::default())),
        Box::new(Moments::new(&problem, &Default::default())),
    ));
    for (name, mut left, mut right) in cases {
        for x in [0.2, 0.4, 0.6, 0.8, 1.0, 1.7] {
            let (dl, dr) = (left.decide(&[-x]), right.decide(&[x]));
            assert_eq!(dl.u[0].to_bits(), (-dr.u[0]).to_bits(), "{name} x=+-{x}");
            assert_eq!(dl.value, dr.value, "{name} x=+-{x}");
            let (sl, sr) = (left.solution().unwrap(), right.solution().unwrap());
            for k in 0..sl.len() {
                assert_eq!(sl[k].to_bits(), (-sr[k]).to_bits(), "{name} x=+-{x}: u_{k}");
            }
        }
        assert_eq!(left.fallbacks(), right.fallbacks(), "{name}");
    }
}
