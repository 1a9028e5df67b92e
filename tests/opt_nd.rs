//! Checks of `opt` in two dimensions (`mpclab::controller::opt_nd`): the
//! linear-quadratic known answer (certainty equivalence and the noise
//! constant), the uncoupled sine pair against the scalar `opt`, the
//! independent Python reference (tests/reference/vector_ref.py: its u and
//! J_0 at every x0 and its closed loops on its own stored noise), the
//! refinement check, and allocation-freedom of `decide`.

mod common;

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;

use common::allocations;
use nalgebra::DMatrix;

use mpclab::controller::opt::Opt;
use mpclab::controller::opt_nd::{table_for, OptNd, OptNdAccuracy, OptNdConfig, OptNdTable};
use mpclab::controller::Controller;
use mpclab::math::riccati::matrix_gains;
use mpclab::problem::{Noise, Plant, Problem};
use mpclab::vector::State;

/// A plant from the text of a plant file.
fn plant_from(text: &str) -> Plant {
    let mut f = tempfile::Builder::new().suffix(".toml").tempfile().unwrap();
    f.write_all(text.as_bytes()).unwrap();
    Plant::from_file(f.path()).unwrap()
}

/// The LQ answer for a linear plant whose target is an equilibrium:
/// `u_0(x) = u_ref - L_0 (x - x_ref)`, `J_0(x) = 1/2 e' K_0 e + 1/2
/// sum_{k=1}^{N} tr(Sigma K_k)` (`K_N = P`), `e = x - x_ref`.
struct LqAnswer {
    l0: DMatrix<f64>,
    k0: DMatrix<f64>,
    constant: f64,
}

fn lq_answer(problem: &Problem, a: &[f64], b: &[f64]) -> LqAnswer {
    let (n, m) = (problem.states(), problem.controls());
    let c = &problem.cost;
    let (gains, ks) = matrix_gains(
        &DMatrix::from_row_slice(n, n, a),
        &DMatrix::from_row_slice(n, m, b),
        &DMatrix::from_row_slice(n, n, c.q()),
        &DMatrix::from_row_slice(m, m, c.r()),
        &DMatrix::from_row_slice(n, n, c.p()),
        problem.horizon,
    );
    let sigma = DMatrix::from_row_slice(n, n, problem.noise.cov());
    let constant = (1..=problem.horizon)
        .map(|k| 0.5 * (&sigma * &ks[k]).trace())
        .sum();
    LqAnswer {
        l0: gains[0].clone(),
        k0: ks[0].clone(),
        constant,
    }
}

/// Checks opt against the LQ answer at the plant's initial states; returns
/// the largest |du| and |dJ_0|.
fn check_lq(text: &str, a: &[f64], b: &[f64]) -> (f64, f64) {
    let plant = plant_from(text);
    let problem = Problem::of_plant(plant.clone()).unwrap();
    let (n, m) = (problem.states(), problem.controls());
    let want = lq_answer(&problem, a, b);
    let table = OptNdTable::build(&problem, &OptNdConfig::with_points(21)).unwrap();
    let mut ctl = OptNd::with_table(Arc::new(table));
    let c = problem.cost;
    let (mut du, mut dj) = (0.0f64, 0.0f64);
    for x in plant.x0_grid() {
        let d = ctl.decide(&x);
        let e = DMatrix::from_fn(n, 1, |i, _| x[i] - c.x_ref()[i]);
        let u = -&want.l0 * &e;
        for j in 0..m {
            du = du.max((d.u[j] - (c.u_ref()[j] + u[(j, 0)])).abs());
        }
        let j0 = 0.5 * (e.transpose() * &want.k0 * &e)[(0, 0)] + want.constant;
        dj = dj.max((d.value.unwrap() - j0).abs() / (1.0 + j0.abs()));
    }
    assert_eq!(ctl.fallbacks().out_of_range, 0);
    eprintln!("{}: |du| {du:.2e}, relative |dJ0| {dj:.2e}", plant.name());
    (du, dj)
}

/// Linear plants: the tensor spline reproduces the quadratic value
/// functions, the expectation of a quadratic (its extension beyond the
/// grid included) is exact, so opt equals the Riccati answer to rounding,
/// on a coarse grid (21 points per axis), with a full (rotated) Sigma, for
/// one and two controls, and in one state. Measured: |du| <= 3e-11,
/// relative |dJ_0| <= 1e-13.
#[test]
fn linear_plants_give_the_riccati_answer_and_its_noise_constant() {
    // Two states, one control; x_ref = (0.4, -0.2) and u_ref = -0.02 an
    // equilibrium of x+ = A x + B u; Sigma not diagonal.
    let (du, dj) = check_lq(
        r#"
name = "lin21"
states = ["x1", "x2"]
controls = ["u"]
f = ["1.1*x1 + 0.2*x2", "0.9*x2 + u"]
Q = [1, 2]
R = 0.5
P = [[2, 0.3], [0.3, 1]]
x_ref = [0.4, -0.2]
u_ref = -0.02
horizon = 6
steps = 10
sigma = [{ cov = [[0.01, 0.004], [0.004, 0.02]] }]
x0 = { x1 = [-1, 0, 1], x2 = [-0.5, 0.5] }
"#,
        &[1.1, 0.2, 0.0, 0.9],
        &[0.0, 1.0],
    );
    assert!(du < 1e-7 && dj < 1e-9, "du {du:e} dJ {dj:e}");
    // Two states, two controls, full R.
    let (du, dj) = check_lq(
        r#"
name = "lin22"
states = ["x1", "x2"]
controls = ["u1", "u2"]
f = ["0.8*x1 + 0.3*x2 + u1", "-0.2*x1 + 1.05*x2 + 0.5*u1 + u2"]
Q = [1, 3]
R = [[1, 0.2], [0.2, 2]]
horizon = 4
steps = 10
sigma = [[0.05, 0.1]]
x0 = { x1 = [-1, 1], x2 = [-1, 0, 1] }
"#,
        &[0.8, 0.3, -0.2, 1.05],
        &[1.0, 0.0, 0.5, 1.0],
    );
    assert!(du < 1e-7 && dj < 1e-9, "du {du:e} dJ {dj:e}");
    // One state, one control, written as a general map.
    let (du, dj) = check_lq(
        r#"
name = "lin11"
states = ["x"]
controls = ["u"]
f = ["1.2*x + 0.5*u"]
Q = 1
R = 0.3
horizon = 5
steps = 10
sigma = [0.1]
x0 = { x = [-2, -1, 0, 1, 2] }
"#,
        &[1.2],
        &[0.5],
    );
    assert!(du < 1e-7 && dj < 1e-9, "du {du:e} dJ {dj:e}");
}

/// sine-pair is two uncoupled copies of the thesis' sine plant: opt's
/// control is, coordinate by coordinate, the scalar opt's (3001 points,
/// accurate to ~1e-8) and J_0 the sum. Measured (81 x 81): |du| 3.2e-5,
/// |dJ0| 3.4e-5 at the 25 initial states.
#[test]
fn sine_pair_is_two_scalar_opts() {
    let problem = Problem::of_plant(Plant::from_name("sine-pair").unwrap()).unwrap();
    let sigma = problem.noise.std()[0];
    let scalar = Problem::thesis(Plant::sine(), sigma).unwrap();
    let mut one = Opt::new(&scalar);
    let table = table_for(&problem);
    let mut two = OptNd::with_table(table.clone());
    let (mut du, mut dj) = (0.0f64, 0.0f64);
    for x in problem.plant.x0_grid() {
        let d = two.decide(&x);
        let a = one.decide(&[x[0]]);
        let b = one.decide(&[x[1]]);
        du = du.max((d.u[0] - a.u[0]).abs()).max((d.u[1] - b.u[0]).abs());
        let j = a.value.unwrap() + b.value.unwrap();
        dj = dj.max((d.value.unwrap() - j).abs());
    }
    eprintln!(
        "sine-pair: {} points per axis, build {:.2} s: |du| {du:.2e}, |dJ0| {dj:.2e}",
        table.axes()[0].len,
        table.build_seconds()
    );
    assert_eq!(two.fallbacks().out_of_range, 0);
    assert!(du < 1e-4 && dj < 1e-4, "du {du:e} dJ {dj:e}");
}

/// The Python reference's file for `plant`.
fn reference(plant: &str) -> serde_json::Value {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/reference/data")
        .join(format!("vector-opt-{plant}.json"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (written by tests/reference/vector_ref.py generate)",
            path.display()
        )
    });
    serde_json::from_str(&text).unwrap()
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Measured differences of opt against the reference for one plant.
#[derive(Debug)]
struct Against {
    du: f64,
    dj: f64,
    /// Largest |dC| of one run, largest |d mean C| over an x0.
    run: f64,
    mean: f64,
    /// Largest relative |d mean C|.
    #[allow(dead_code)]
    mean_rel: f64,
    out_of_range: u64,
}

fn against_reference(name: &str) -> Against {
    let problem = Problem::of_plant(Plant::from_name(name).unwrap()).unwrap();
    against_reference_with(name, table_for(&problem))
}

fn against_reference_with(name: &str, table: Arc<OptNdTable>) -> Against {
    let doc = reference(name);
    let problem = table.problem().clone();
    assert_eq!(doc["N"].as_u64().unwrap() as usize, problem.horizon);
    assert_eq!(floats(&doc["noise_std"]), problem.noise.std());
    let (n, m) = (problem.states(), problem.controls());
    let mut ctl = OptNd::with_table(table.clone());
    let x0s = doc["x0"].as_array().unwrap();
    let (u0, j0) = (floats(&doc["u0"]), floats(&doc["J0"]));
    let t_steps = doc["T"].as_u64().unwrap() as usize;
    let (mut du, mut dj, mut run, mut mean, mut mean_rel) =
        (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (i, x0) in x0s.iter().enumerate() {
        let x0 = floats(x0);
        let d = ctl.decide(&x0);
        du = du.max((d.u[0] - u0[i]).abs());
        dj = dj.max((d.value.unwrap() - j0[i]).abs());
        let costs = floats(&doc["cost"][i]);
        let runs = doc["noise"][i].as_array().unwrap();
        let (mut sum_ours, mut sum_ref) = (0.0, 0.0);
        for (r, noise) in runs.iter().enumerate() {
            let mut x = State::from_slice(&x0);
            let mut c = 0.0;
            for k in 0..t_steps {
                let u = ctl.decide(&x).u;
                c += problem.cost.stage(&x, &u);
                let mut next = [0.0; 2];
                problem.plant.step(&x, &u[..m], &mut next[..n]);
                let w = floats(&noise[k]);
                for j in 0..n {
                    x[j] = next[j] + w[j];
                }
            }
            c += problem.cost.terminal(&x);
            run = run.max((c - costs[r]).abs());
            sum_ours += c;
            sum_ref += costs[r];
        }
        let k = runs.len() as f64;
        let dm = (sum_ours - sum_ref) / k;
        mean = mean.max(dm.abs());
        mean_rel = mean_rel.max((dm / (sum_ref / k)).abs());
    }
    let out = Against {
        du,
        dj,
        run,
        mean,
        mean_rel,
        out_of_range: ctl.fallbacks().out_of_range,
    };
    eprintln!(
        "{name}: grid {}x{} on {:?} (hull {:?}..{:?}), build {:.2} s, build border: u {} \
         successor outside {}; against the reference: {out:?}",
        table.axes()[0].len,
        table.axes()[1].len,
        table.axes(),
        table.range().hull_lo,
        table.range().hull_hi,
        table.build_seconds(),
        table.u_border_in_build(),
        table.successor_outside_in_build(),
    );
    out
}

/// The reactor: the reference's grid halving moves u0 by 1.4e-9, J0 by
/// 6e-9, run costs by 8e-10. Measured (81 x 81): |du| 1.4e-8, |dJ0|
/// 1.6e-7, run costs 1.7e-9, means 3.6e-10 (121 x 121: 1.6e-9, 3.8e-8,
/// 5.4e-10, 3.3e-11: opt's own grid error dominates and falls with h).
#[test]
fn reactor_matches_the_python_reference() {
    let a = against_reference("reactor");
    assert_eq!(a.out_of_range, 0);
    assert!(
        a.du < 5e-8 && a.dj < 5e-7 && a.run < 5e-9 && a.mean < 1e-9,
        "{a:?}"
    );
}

/// The pendulum: the reference's grid halving moves u0 by 1.4e-7, J0 by
/// 2.3e-6, run costs by 1.2e-7. Measured (81 x 81): |du| 1.2e-6, |dJ0|
/// 6.7e-6, run costs 1.6e-6, means 2.6e-7 (121 x 121: 2.9e-7, 1.5e-6,
/// 4.8e-7, 7.2e-8).
#[test]
fn pendulum_matches_the_python_reference() {
    let a = against_reference("pendulum");
    assert_eq!(a.out_of_range, 0);
    assert!(
        a.du < 4e-6 && a.dj < 2e-5 && a.run < 5e-6 && a.mean < 1e-6,
        "{a:?}"
    );
}

/// sine-chain: the reference's grid halving moves u0 by 3.6e-5, J0 by
/// 5.5e-5, mean costs by 7.9e-4 and single runs by up to 2.5e-2 (a steep
/// policy).
#[test]
fn sine_chain_matches_the_python_reference() {
    let a = against_reference("sine-chain");
    assert_eq!(a.out_of_range, 0);
    assert!(
        a.du < 1e-3 && a.dj < 1e-3 && a.mean < 1e-2 && a.run < 1e-1,
        "{a:?}"
    );
}

/// The refinement check's figures at the plant's initial states.
#[test]
fn refinement_check_reports_its_figures() {
    let problem = Problem::of_plant(Plant::from_name("reactor").unwrap()).unwrap();
    let acc = OptNdAccuracy::check(&problem, &problem.plant.x0_grid()).unwrap();
    eprintln!("reactor: {acc:?}");
    assert_eq!(acc.u_border_in_build, 0);
    assert_eq!(acc.out_of_range_at_states, 0);
    assert!(
        acc.refinement_du < 1e-5 && acc.refinement_du > 0.0,
        "{acc:?}"
    );
}

/// sine-chain at noise (0.05, 0.1): the successors of the grid's outer
/// states leave it where Q's spline bends down. Continued by that bend, Q
/// outran the control cost and the minimisers ran to the u range's edge
/// (with u up to 32 and J_0 = -1682 at x0 = (-1, 0.5) on 41 points per
/// axis); continued by its tangent there, every minimiser stays where the
/// control cost puts it, and the two grids agree at the initial states.
#[test]
fn sine_chain_at_low_noise_keeps_its_minimisers_off_the_u_edge() {
    let plant = Plant::from_name("sine-chain").unwrap();
    let noise = Noise::from_std(&[0.05, 0.1]).unwrap();
    let problem = Problem::of_plant_at(plant, noise).unwrap();
    let acc = OptNdAccuracy::check(&problem, &problem.plant.x0_grid()).unwrap();
    eprintln!("sine-chain (0.05, 0.1): {acc:?}");
    assert_eq!(acc.u_border_in_build, 0, "{acc:?}");
    assert_eq!(acc.out_of_range_at_states, 0, "{acc:?}");
    assert!(
        acc.refinement_du < 1e-2 && acc.refinement_dj < 1e-2,
        "{acc:?}"
    );
    let coarse = OptNdTable::build(&problem, &OptNdConfig::with_points(41)).unwrap();
    assert_eq!(coarse.u_border_in_build(), 0);
    for s in coarse.stats() {
        assert!(s.u_max[0] < 1.0 && s.u_min[0] > -1.0, "{s:?}");
    }
}

/// decide allocates nothing after construction.
#[test]
fn decide_allocates_nothing() {
    let problem = Problem::of_plant(Plant::from_name("sine-chain").unwrap()).unwrap();
    let mut ctl = OptNd::with_table(Arc::new(
        OptNdTable::build(&problem, &OptNdConfig::with_points(21)).unwrap(),
    ));
    let x = [0.3, -0.2];
    ctl.decide(&x);
    let before = allocations();
    for k in 0..20 {
        ctl.decide(&[0.3 + 0.01 * k as f64, -0.2]);
    }
    assert_eq!(allocations() - before, 0);
}
