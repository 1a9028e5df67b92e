//! Plants the thesis never saw, against the independent Python reference
//! (`tests/reference/mpc_ref.py`, sympy derivatives, its own range rules):
//! `init` and `opt` at every initial state, and closed-loop run costs on
//! fixed noise. Stored outputs: `tests/reference/data/custom-*.json`
//! (inputs in `tests/reference/cases.json`, `control_custom` and
//! `closed_loop_custom`); see `tests/reference_agreement.rs` for how they are
//! regenerated and checked.
//!
//! `init` runs its fixed-step continuation here, the reference's own scheme;
//! `tests/init_continuation.rs` compares the adaptive scheme with it.
//!
//! Tolerances and why:
//! * init: 1e-6 on u and on every entry of U wherever both sides followed the
//!   same continuation: the same number of halved steps and of global
//!   fallbacks (most often none); both stop Newton at ||F|| < 1e-8 on the same
//!   branch. Where the counts differ, the homotopy path is close to a fold and
//!   the root reached can change under a 1e-12 perturbation of x (measured on
//!   `hump` by the reference), so those points are listed, not compared. At
//!   least three quarters of all points must be compared.
//! * opt: 1e-4 on u and 1e-5 relative on the value J_0: the reference uses
//!   piecewise-linear J on 8001 points with trapezoidal convolution
//!   (O(h^2)), ours splines on 3001 points.
//! * closed loop: opt runs to 1e-4 relative (the controls' agreement through
//!   10 steps); init runs to 1e-6 relative where none of our calls in the run
//!   needed a safeguard (else listed, for the reason above).

use std::path::{Path, PathBuf};

use mpclab::controller::{Continuation, Controller, ControllerKind, ControllerOptions};
use mpclab::problem::{Plant, Problem};
use mpclab::sim::closed_loop;
use serde_json::Value;

/// init with the reference's own scheme.
const FIXED: ControllerOptions = ControllerOptions {
    init_continuation: Continuation::Fixed,
    tree_robust_horizon: 1,
    tree_weights: mpclab::controller::TreeWeights::Probability,
    tree_beyond: mpclab::controller::TreeBeyond::Zero,
    tree_rule: mpclab::controller::modern::PointRule::Product,
    moments_rule: mpclab::controller::modern::PointRule::Sigma,
    moments_tightening: mpclab::controller::nd::constrained::Tightening::Gaussian,
    starts: mpclab::controller::starts::Starts::INIT,
    saa_samples: 32,
    saa_chance: mpclab::controller::nd::constrained::SaaChance::Scenario,
    dp202_points: None,
    static_points: None,
};

fn data(name: &str) -> Value {
    let path: PathBuf = [
        env!("CARGO_MANIFEST_DIR"),
        "tests",
        "reference",
        "data",
        name,
    ]
    .iter()
    .collect();
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_f64().unwrap())
        .collect()
}

/// The plant of a stored case: the built-in of that name when there is one
/// (its f0 must be the reference's), else a plant file written for it with
/// the case's initial states.
fn plant_of(case: &Value, dir: &Path, x0: &[f64]) -> Plant {
    let name = case["plant"].as_str().unwrap();
    let f0 = case["f0"].as_str().unwrap();
    if let Ok(p) = Plant::from_name(name) {
        assert_eq!(
            p.f0_source(),
            f0,
            "built-in {name} differs from the reference's"
        );
        assert_eq!(p.x0_values(), x0, "built-in {name}'s initial states");
        return p;
    }
    let list: Vec<String> = x0.iter().map(|x| format!("{x:?}")).collect();
    let text = format!(
        "name = \"{name}\"\nf0 = \"{f0}\"\nsigma = [{}]\nx0 = [{}]\n",
        case["sigma"].as_str().unwrap(),
        list.join(", ")
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    Plant::from_file(&path).unwrap()
}

fn problem_of(case: &Value, dir: &Path, x0: &[f64]) -> Problem {
    let sigma: f64 = case["sigma"].as_str().unwrap().parse().unwrap();
    Problem::thesis(plant_of(case, dir, x0), sigma).unwrap()
}

fn xs_of(case: &Value) -> Vec<f64> {
    case["x"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap().parse().unwrap())
        .collect()
}

#[test]
fn init_agrees_with_the_reference_where_the_path_does_not_fold() {
    let dir = tempfile::tempdir().unwrap();
    let doc = data("custom-control-init.json");
    let cases = doc["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 7, "the stored cases");
    let (mut compared, mut listed, mut failures) = (0, Vec::new(), Vec::new());
    let mut total = 0;
    for case in cases {
        let xs = xs_of(case);
        let problem = problem_of(case, dir.path(), &xs);
        let mut init = ControllerKind::Init.build_with(&problem, &FIXED);
        let mut here = 0;
        for (x, r) in xs.iter().zip(case["results"].as_array().unwrap()) {
            let ctx = format!("{} s={} x={x}", problem.plant, problem.sigma());
            let before = init.fallbacks();
            let d = init.decide(&[*x]);
            let ours = init.fallbacks().since(&before);
            let (halved, global) = (
                r["halvings"].as_u64().unwrap(),
                r["global_fallbacks"].as_u64().unwrap(),
            );
            if (ours.halved_steps, ours.global) != (halved, global) {
                listed.push(format!(
                    "{ctx}: halved/fell back: reference {halved}/{global}, ours {}/{}; u ours {:.9} theirs {:.9}",
                    ours.halved_steps,
                    ours.global,
                    d.u,
                    r["u"].as_f64().unwrap()
                ));
                continue;
            }
            let theirs = floats(&r["u_sequence"]);
            let ours = init.plan().unwrap().to_vec();
            let worst = ours
                .iter()
                .zip(&theirs)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            if (d.u[0] - r["u"].as_f64().unwrap()).abs() > 1e-6 || worst > 1e-6 {
                failures.push(format!("{ctx}: U ours {ours:?} theirs {theirs:?}"));
            }
            compared += 1;
            here += 1;
        }
        println!(
            "{}/{}: {here} of {} points compared",
            problem.plant,
            problem.sigma(),
            xs.len()
        );
        total += xs.len();
    }
    for l in &listed {
        println!("not compared: {l}");
    }
    println!(
        "init: {compared} of {total} points compared, {} listed",
        listed.len()
    );
    assert!(
        4 * compared >= 3 * total,
        "only {compared} of {total} points compared"
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn opt_agrees_with_the_reference_at_every_initial_state() {
    let dir = tempfile::tempdir().unwrap();
    let doc = data("custom-control-opt.json");
    let cases = doc["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 7, "the stored cases");
    let (mut worst_u, mut worst_v, mut failures) = (0.0f64, 0.0f64, Vec::new());
    for case in cases {
        let xs = xs_of(case);
        let problem = problem_of(case, dir.path(), &xs);
        let mut opt = ControllerKind::Opt.build(&problem);
        for (x, r) in xs.iter().zip(case["results"].as_array().unwrap()) {
            assert_eq!(
                r["clamped"], false,
                "the reference's range is too narrow at {x}"
            );
            let d = opt.decide(&[*x]);
            let du = (d.u[0] - r["u"].as_f64().unwrap()).abs();
            let v = r["value"].as_f64().unwrap();
            let dv = (d.value.unwrap() - v).abs() / v.abs().max(1.0);
            worst_u = worst_u.max(du);
            worst_v = worst_v.max(dv);
            if du > 1e-4 || dv > 1e-5 {
                failures.push(format!(
                    "{}/{} x={x}: u {} vs {} (du {du:.2e}), value rel {dv:.2e}",
                    problem.plant,
                    problem.sigma(),
                    d.u,
                    r["u"]
                ));
            }
        }
        assert_eq!(
            opt.fallbacks().out_of_range,
            0,
            "{}: border reached",
            problem.plant
        );
    }
    println!("opt: largest |du| {worst_u:.2e}, largest relative value difference {worst_v:.2e}");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn closed_loop_run_costs_agree_with_the_reference() {
    let dir = tempfile::tempdir().unwrap();
    let control = data("custom-control-init.json");
    let doc = data("custom-closed_loop.json");
    let runs = doc["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 32, "the stored runs");
    let (mut failures, mut listed, mut compared) = (Vec::new(), Vec::new(), 0);
    for r in runs {
        // The plant's initial states as in its control case (opt's grid
        // covers them).
        let case = control["cases"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["plant"] == r["plant"])
            .unwrap();
        let mut run_case = case.clone();
        run_case["sigma"] = r["sigma"].clone();
        let problem = problem_of(&run_case, dir.path(), &xs_of(case));
        let kind: ControllerKind = r["controller"].as_str().unwrap().parse().unwrap();
        let mut c: Box<dyn Controller> = kind.build_with(&problem, &FIXED);
        let x0 = r["x0"].as_f64().unwrap();
        let w = floats(&r["noise"]);
        let before = c.fallbacks();
        let ours = closed_loop(c.as_mut(), &[x0], &w).unwrap().cost;
        let theirs = r["cost"].as_f64().unwrap();
        let rel = (ours - theirs).abs() / theirs.abs().max(1.0);
        let ctx = format!(
            "{}/{} {kind} x0={x0} run {}",
            problem.plant,
            problem.sigma(),
            r["run"]
        );
        let safeguarded = c.fallbacks().since(&before) != Default::default();
        if kind == ControllerKind::Init && safeguarded {
            listed.push(format!(
                "{ctx}: ours {ours:.6} theirs {theirs:.6} (rel {rel:.1e})"
            ));
            continue;
        }
        let tol = if kind == ControllerKind::Opt {
            1e-4
        } else {
            1e-6
        };
        println!("{ctx}: relative difference {rel:.2e}");
        if rel > tol {
            failures.push(format!(
                "{ctx}: ours {ours} theirs {theirs} (rel {rel:.2e})"
            ));
        }
        compared += 1;
    }
    for l in &listed {
        println!("not compared (our init needed a safeguard in the run): {l}");
    }
    assert!(compared >= 20, "only {compared} runs compared");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
