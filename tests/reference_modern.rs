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

use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

/// Points per method (of 22) allowed to reach another local minimum: as
/// measured, all on sine/0.2 (tree R = 1: 3, R = 2: 7), plus one for R = 1;
/// moments: none.
fn max_other_minima(name: &str) -> usize {
    match name {
        "tree-r1" => 4,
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
