//! The thesis' adaptive-grid controllers in several dimensions: their
//! kernel against the scalar one on the thesis' plants, on `sine-pair` (two
//! uncoupled copies of the sine plant) each coordinate against the
//! controller on that coordinate, bounds, and bad options.

use mpclab::controller::grid_nd::static_nd::{StaticNdTable, Uniform};
use mpclab::controller::opt_nd::Frame;
use mpclab::controller::{static_dp, Controller, ControllerKind, ControllerOptions};
use mpclab::problem::{Bounds, Noise, Plant, Problem};

const GRID: [ControllerKind; 5] = [
    ControllerKind::Spline,
    ControllerKind::SplineUt,
    ControllerKind::SplineUtScaled,
    ControllerKind::Dp11,
    ControllerKind::Dp202,
];

/// Over the x0 grids of the thesis' six cases: the largest relative
/// difference in u between the scalar kernel and the n-dimensional one,
/// and the states where the two chose mirror-image controls of equal value
/// (exact ties of the discrete minimum, broken by rounding).
fn kernel_difference(kind: ControllerKind) -> (f64, Vec<String>) {
    let options = ControllerOptions::default();
    let (mut worst, mut ties) = (0.0_f64, Vec::new());
    for plant in Plant::thesis() {
        for sigma in plant.sigma_sweep() {
            let problem = Problem::thesis(plant.clone(), sigma).unwrap();
            let mut scalar = kind.build_with(&problem, &options);
            let mut nd = kind.build_nd(&problem, &options);
            for x in plant.x0_values() {
                let (a, b) = (scalar.decide(&[x]), nd.decide(&[x]));
                let du = (a.u[0] - b.u[0]).abs() / (1.0 + a.u[0].abs());
                let (va, vb) = (a.value.unwrap(), b.value.unwrap());
                let mirror = (a.u[0] + b.u[0]).abs() < 1e-12 * (1.0 + a.u[0].abs());
                if du > 1e-12 && mirror && (va - vb).abs() < 1e-12 * va.abs() {
                    ties.push(format!("{} sigma {sigma} x {x}", plant.name()));
                    continue;
                }
                worst = worst.max(du);
            }
        }
    }
    (worst, ties)
}

#[test]
fn the_kernel_in_n_dimensions_is_the_scalar_kernel_on_the_thesis_plants() {
    for kind in GRID {
        let (worst, ties) = kernel_difference(kind);
        // spline-ut-scaled amplifies rounding by its weights of +-1666 and
        // -3332 (measured 2.5e-9); the others agree to rounding.
        let tol = if kind == ControllerKind::SplineUtScaled {
            1e-7
        } else {
            1e-12
        };
        assert!(worst < tol, "{kind}: {worst:.2e}");
        // dp202 at sine/0.2, x = 0: the mirror-symmetric problem's two
        // candidates +-0.00448 tie exactly.
        assert!(ties.len() <= 1, "{kind}: ties at {ties:?}");
    }
}

fn sine_pair(sigma: f64) -> Problem {
    let noise = Noise::from_std(&[sigma, sigma]).unwrap();
    Problem::of_plant_at(Plant::from_name("sine-pair").unwrap(), noise).unwrap()
}

/// Over sine-pair's 25 initial states: the largest difference between a
/// coordinate of the pair's control and the control of `one` (a controller
/// of the scalar sine plant) at that coordinate.
fn separation(
    kind: ControllerKind,
    options: &ControllerOptions,
    sigma: f64,
    mut one: Box<dyn Controller>,
) -> (f64, String) {
    let pair = sine_pair(sigma);
    let mut two = kind.build_with(&pair, options);
    let mut worst = (0.0_f64, String::new());
    for x in pair.plant.x0_grid() {
        let d = two.decide(&x);
        for i in 0..2 {
            let e = (d.u[i] - one.decide(&[x[i]]).u[0]).abs();
            if e > worst.0 {
                worst = (e, format!("x = {x}, coordinate {i}"));
            }
        }
    }
    worst
}

#[test]
fn on_sine_pair_each_coordinate_is_the_scalar_controller() {
    let options = ControllerOptions::default();
    for kind in [
        ControllerKind::SplineUt,
        ControllerKind::SplineUtScaled,
        ControllerKind::Dp11,
    ] {
        for sigma in [0.1, 0.2, 0.3] {
            let sine = Problem::thesis(Plant::sine(), sigma).unwrap();
            let (worst, at) = separation(kind, &options, sigma, kind.build_with(&sine, &options));
            assert!(worst < 1e-10, "{kind} sigma {sigma}: {worst:.2e} at {at}");
        }
    }
}

#[test]
fn dp202_on_sine_pair_is_the_one_dimensional_dp202_per_coordinate() {
    // The thesis' 202 points per axis take minutes per call in two
    // dimensions; the same lattice size on both sides instead, and the
    // one-dimensional kernel with 202 points is the scalar dp202 (above).
    let options = ControllerOptions {
        dp202_points: Some(41),
        ..Default::default()
    };
    for sigma in [0.1, 0.3] {
        let sine = Problem::thesis(Plant::sine(), sigma).unwrap();
        let one = ControllerKind::Dp202.build_nd(&sine, &options);
        let (worst, at) = separation(ControllerKind::Dp202, &options, sigma, one);
        assert!(worst < 1e-10, "sigma {sigma}: {worst:.2e} at {at}");
    }
}

#[test]
fn spline_over_the_grid_box_couples_the_axes() {
    // The exact expectation integrates over the grid's range, unnormalised
    // (Remark F.1): in two dimensions over the box, so E[J1(s1) + J2(s2)]
    // = M2 T1 + M1 T2 with M the mass inside along each axis, not T1 + T2.
    // The pair then differs from the scalar spline (measured 1.7e-5, 1.3e-4
    // and 1.1e-2 at sigma 0.1, 0.2, 0.3); the UT rules, whose weights sum to
    // one per axis, separate exactly (above).
    let options = ControllerOptions::default();
    let mut worst = Vec::new();
    for sigma in [0.1, 0.2, 0.3] {
        let sine = Problem::thesis(Plant::sine(), sigma).unwrap();
        let kind = ControllerKind::Spline;
        worst.push(separation(kind, &options, sigma, kind.build_with(&sine, &options)).0);
    }
    assert!(worst.iter().all(|&w| w > 1e-6 && w < 3e-2), "{worst:?}");
    assert!(worst[0] < worst[2], "{worst:?}");
}

#[test]
fn static_on_sine_pair_is_the_one_dimensional_table_per_coordinate() {
    // The same axes on both sides: the scalar static's own ranges and sizes.
    let sigma = 0.2;
    let sine = Problem::thesis(Plant::sine(), sigma).unwrap();
    let ((lo, hi), (ulo, uhi)) = static_dp::grid_ranges(&sine);
    let axis = |a: f64, b: f64, len: usize| Uniform {
        lo: a,
        h: (b - a) / (len - 1) as f64,
        len,
    };
    let none = axis(0.0, 1.0, 2);
    let (xs, us) = (axis(lo, hi, 81), axis(ulo, uhi, 97));
    let one = StaticNdTable::solve(&sine, &Frame::of(&sine.noise), [xs, none], [us, none]).unwrap();
    let pair = sine_pair(sigma);
    let two = StaticNdTable::solve(&pair, &Frame::of(&pair.noise), [xs, xs], [us, us]).unwrap();
    for x in pair.plant.x0_grid() {
        let (u, _, _) = two.lookup(&x);
        for i in 0..2 {
            let (ui, _, _) = one.lookup(&[x[i]]);
            assert_eq!(u[i], ui[0], "x = {x}, coordinate {i}");
        }
    }
    // And the one-dimensional table on the scalar static's grid is its table.
    let (xs, us) = (axis(lo, hi, 250), axis(ulo, uhi, 300));
    let one = StaticNdTable::solve(&sine, &Frame::of(&sine.noise), [xs, none], [us, none]).unwrap();
    let mut scalar = ControllerKind::Static.build(&sine);
    for x in Plant::sine().x0_values() {
        assert_eq!(one.lookup(&[x]).0[0], scalar.decide(&[x]).u[0], "x = {x}");
    }
}

/// A few closed-loop steps of every grid controller from every initial
/// state; every control within the bounds.
fn within_bounds(problem: &Problem, kinds: &[ControllerKind], steps: usize) -> usize {
    let mut active = 0;
    let n = problem.states();
    for &kind in kinds {
        mpclab::controller::check_controllers(problem, &[kind]).unwrap();
        let mut c = kind.build(problem);
        for x0 in problem.plant.x0_grid() {
            let mut x: Vec<f64> = x0.iter().copied().collect();
            for k in 0..steps {
                let d = c.decide(&x);
                assert!(
                    problem.bounds.contains(&d.u),
                    "{kind} at {x:?}: {} outside",
                    d.u
                );
                active += problem.bounds.is_active(&d.u) as usize;
                let mut next = vec![0.0; n];
                problem.plant.step(&x, &d.u, &mut next);
                // A deterministic wiggle in place of noise.
                for (i, v) in next.iter_mut().enumerate() {
                    *v += 0.5 * problem.noise.std()[i] * ((k + i) as f64).sin();
                }
                x = next;
            }
        }
    }
    active
}

#[test]
fn every_grid_controller_stays_within_the_bounds() {
    let pair = sine_pair(0.2)
        .with_bounds(Bounds::new(&[-0.4, -0.4], &[0.4, 0.4], &["u1", "u2"]).unwrap())
        .unwrap();
    let mut kinds = GRID.to_vec();
    kinds.push(ControllerKind::Static);
    let active = within_bounds(&pair, &kinds, 4);
    assert!(active > 20, "the bounds were active {active} times");
    let reactor = Problem::of_plant(Plant::from_name("reactor").unwrap()).unwrap();
    let tight = reactor
        .clone()
        .with_bounds(Bounds::new(&[19.0], &[19.3], &["u"]).unwrap())
        .unwrap();
    let active = within_bounds(&tight, &[ControllerKind::Spline, ControllerKind::Dp11], 3);
    assert!(active > 5, "the bounds were active {active} times");
}

#[test]
fn out_of_range_grid_sizes_are_refused() {
    for (flag, v) in [
        ("--dp202-points", "3"),
        ("--dp202-points", "500"),
        ("--static-points", "2"),
        ("--static-points", "1000"),
    ] {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_mpclab"))
            .args([
                "control",
                "--plant",
                "sine-pair",
                "--controller",
                "dp202",
                "--x",
                "0,0",
                flag,
                v,
            ])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{flag} {v}: {err}");
        assert!(err.contains(&flag[2..]), "{flag} {v}: {err}");
        assert!(o.stdout.is_empty());
    }
}
