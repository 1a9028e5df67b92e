//! Today's methods against the independent Python reference
//! (`tests/reference/modern_ref.py`, stored outputs in
//! `tests/reference/data/modern-*.json`): `tree` at robust horizons 1 and 2
//! and `moments` at the thesis' x0 grids of sine/0.2 and shifted-sine/3.
//!
//! The reference writes each problem densely (tree: one trajectory per
//! scenario, as do-mpc does) and solves it with scipy's BFGS and a Newton
//! polish on a finite-difference Hessian of a complex-step gradient, from its
//! own init solution. `mpclab control --json` must give the same first
//! control to 1e-6 and the same objective to 1e-8 (relative).
//!
//! The tree problems on sine/0.2 have several local minima near init's
//! solution, and which one a minimiser reaches depends on its path: from the
//! same start, scipy's BFGS, trust-exact and CG reach different minima at many
//! of the grid's points (the reference stores what the other two reach). A
//! point where mpclab's Newton (stationary to 1e-8: no fallback) stops
//! elsewhere than BFGS counts as "another local minimum" only with evidence
//! of several minima there: the reference's own minimisers disagree, or
//! mpclab agrees with one of the others, or mpclab's objective is lower than
//! BFGS's. Such points are listed, and their number is capped per method
//! ([`max_other_minima`]), so the test fails if more differ.
//!
//! And the layout of `tree`'s node controls in `control --json` (`solution`),
//! which `tests/reference/dompc_check.py` maps onto do-mpc's scenario tree:
//! the objective evaluated scenario by scenario from them is the reported value.

use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

/// Points per method (of 22) allowed to reach another local minimum: as
/// measured, all on sine/0.2 and in mirror-image pairs (mpclab's tree is
/// exactly symmetric on the odd plant): R = 1 at x = 0, +-0.6, +-0.8 (the
/// four at a lower objective than BFGS's), R = 2 at 0, +-0.4, +-0.6, +-0.8;
/// moments: none.
fn max_other_minima(name: &str) -> usize {
    match name {
        "tree-r1" => 5,
        "tree-r2" => 7,
        _ => 0,
    }
}

fn stored(name: &str) -> Vec<Value> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/reference/data")
        .join(format!("modern-{name}.json"));
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let doc: Value = serde_json::from_str(&text).expect("stored reference is JSON");
    doc["cases"].as_array().expect("cases").clone()
}

fn control(plant: &str, sigma: &str, controller: &str, extra: &[&str], x: &str) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_mpclab"))
        .args([
            "control",
            "--plant",
            plant,
            "--sigma",
            sigma,
            "--controller",
            controller,
        ])
        .args(extra)
        .arg(format!("--x={x}"))
        .arg("--json")
        .output()
        .expect("cannot run mpclab");
    assert!(
        out.status.success(),
        "mpclab control failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

fn compare(name: &str, controller: &str, extra: &[&str]) {
    let cases = stored(name);
    assert_eq!(cases.len(), 2, "{name}: sine/0.2 and shifted-sine/3");
    let mut points = 0;
    let mut other = Vec::new();
    for case in &cases {
        let plant = case["plant"].as_str().unwrap();
        let sigma = case["sigma"].as_str().unwrap();
        let xs = case["x"].as_array().unwrap();
        let results = case["results"].as_array().unwrap();
        assert_eq!(xs.len(), 11);
        assert_eq!(results.len(), xs.len());
        for (x, r) in xs.iter().zip(results) {
            let x = x.as_str().unwrap();
            points += 1;
            assert!(
                r["residual"].as_f64().unwrap() < 1e-9,
                "{name} {plant}/{sigma} x={x}: the reference did not converge"
            );
            let ours = control(plant, sigma, controller, extra, x);
            assert_eq!(
                ours["fallbacks"], 0,
                "{name} {plant}/{sigma} x={x}: fell back"
            );
            let (u, u_ref) = (ours["u"].as_f64().unwrap(), r["u"].as_f64().unwrap());
            let (j, j_ref) = (
                ours["value"].as_f64().unwrap(),
                r["objective"].as_f64().unwrap(),
            );
            let ctx = format!("{name} {plant}/{sigma} x={x}: u {u} vs {u_ref}, J {j} vs {j_ref}");
            let same_j = (j - j_ref).abs() <= 1e-8 * j_ref.abs().max(1.0);
            if (u - u_ref).abs() <= 1e-6 && same_j {
                continue;
            }
            // (At x = 0 of the odd sine the first control is 0 at every
            // symmetric minimum; the minima differ in the later nodes.)
            // Another local minimum? Only where the reference itself finds
            // several, and not worse than the worst it found.
            let alts = r["alternatives"].as_array().unwrap();
            let several = alts
                .iter()
                .any(|a| (a["u"].as_f64().unwrap() - u_ref).abs() > 1e-6);
            let matches_alt = alts
                .iter()
                .any(|a| (a["u"].as_f64().unwrap() - u).abs() <= 1e-6);
            let better = j < j_ref - 1e-9 * j_ref.abs().max(1.0);
            assert!(
                several || matches_alt || better,
                "{ctx}: differs where the reference's minimisers agree, at no lower objective"
            );
            eprintln!("another local minimum: {ctx}");
            other.push(ctx);
        }
    }
    assert_eq!(points, 22);
    assert!(
        other.len() <= max_other_minima(name),
        "{name}: {} of {points} points differ from the reference:\n{}",
        other.len(),
        other.join("\n")
    );
}

#[test]
fn tree_r1_agrees_with_the_dense_reference() {
    compare("tree-r1", "tree", &["--tree-robust-horizon", "1"]);
}

#[test]
fn tree_r2_agrees_with_the_dense_reference() {
    compare("tree-r2", "tree", &["--tree-robust-horizon", "2"]);
}

#[test]
fn moments_agrees_with_the_dense_reference() {
    compare("moments", "moments", &[]);
}

/// The objective of the tree with robust horizon `r` at the node controls
/// `nodes` in `control --json`'s layout (stage order; within the robust
/// horizon the children of a stage's node j are the next stage's 3j, 3j+1,
/// 3j+2 for w = -sqrt(3) sigma, 0, +sqrt(3) sigma; beyond it node j's child is
/// j), evaluated scenario by scenario on the sine plant.
fn tree_objective_by_scenarios(
    nodes: &[f64],
    x0: f64,
    (sigma, a, c, n): (f64, f64, f64, usize),
    r: usize,
    equal: bool,
    hold: bool,
) -> f64 {
    let f0 = |x: f64| (3.0 * std::f64::consts::PI / 4.0 * x).sin();
    let w = [-(3.0_f64.sqrt()) * sigma, 0.0, 3.0_f64.sqrt() * sigma];
    let p = if equal {
        [1.0 / 3.0; 3]
    } else {
        [1.0 / 6.0, 2.0 / 3.0, 1.0 / 6.0]
    };
    let mut stage_start = vec![0];
    let mut count = 1;
    for k in 0..n {
        stage_start.push(stage_start[k] + count);
        if k < r {
            count *= 3;
        }
    }
    assert_eq!(nodes.len(), stage_start[n], "one control per node");
    let mut total = 0.0;
    let scenarios = 3usize.pow(r as u32);
    for s in 0..scenarios {
        let branches: Vec<usize> = (0..r)
            .map(|k| s / 3usize.pow((r - 1 - k) as u32) % 3)
            .collect();
        let prob: f64 = branches.iter().map(|&b| p[b]).product();
        let (mut x, mut j, mut cost) = (x0, 0usize, 0.0);
        for k in 0..n {
            let u = nodes[stage_start[k] + j];
            cost += 0.5 * (x - c) * (x - c) + 0.5 * a * u * u;
            let noise = if k < r {
                j = 3 * j + branches[k];
                w[branches[k]]
            } else if hold && r > 0 {
                w[branches[r - 1]]
            } else {
                0.0
            };
            x = f0(x) + u + noise;
        }
        total += prob * (cost + 0.5 * (x - c) * (x - c));
    }
    total
}

#[test]
fn tree_solution_is_one_control_per_node_in_stage_order() {
    for (r, weights, beyond) in [
        (1, "probability", "zero"),
        (2, "probability", "zero"),
        (2, "equal", "hold"),
    ] {
        for x in ["-1", "0.4"] {
            let extra = [
                "--tree-robust-horizon",
                &r.to_string(),
                "--tree-weights",
                weights,
                "--tree-beyond",
                beyond,
            ];
            let v = control("sine", "0.2", "tree", &extra, x);
            let nodes: Vec<f64> = v["solution"]
                .as_array()
                .expect("tree gives its node controls as `solution`")
                .iter()
                .map(|u| u.as_f64().unwrap())
                .collect();
            let ctx = format!("R={r} {weights} {beyond} x={x}");
            assert_eq!(nodes.len(), if r == 1 { 13 } else { 31 }, "{ctx}");
            assert_eq!(
                nodes[0],
                v["u"].as_f64().unwrap(),
                "{ctx}: the root's control is u"
            );
            let problem = (0.2, v["a"].as_f64().unwrap(), v["c"].as_f64().unwrap(), 5);
            let j = tree_objective_by_scenarios(
                &nodes,
                x.parse().unwrap(),
                problem,
                r,
                weights == "equal",
                beyond == "hold",
            );
            let value = v["value"].as_f64().unwrap();
            assert!(
                (j - value).abs() <= 1e-12 * value.abs().max(1.0),
                "{ctx}: the scenarios give {j}, control says {value}"
            );
        }
    }
    let init = control("sine", "0.2", "init", &[], "-1");
    assert!(
        init.get("solution").is_none(),
        "init has no solution of its own"
    );
}
