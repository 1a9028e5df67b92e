//! Closed-loop run costs on the common noise agree with the independent
//! Python reference (`tests/reference/mpc_ref.py run`) for init and static:
//! the same noise sequence, the same x0, the same 10-step cost. This is a
//! per-run check, stronger than means agreeing within standard errors.

use std::process::Command;

use mpclab::controller::ControllerKind;
use mpclab::problem::{Plant, Problem};
use mpclab::sim::{closed_loop, noise, DEFAULT_STEPS};

fn reference_cost(plant: Plant, sigma: f64, controller: &str, x0: f64, w: &[f64]) -> f64 {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/reference/mpc_ref.py");
    let list: Vec<String> = w.iter().map(|v| format!("{v:e}")).collect();
    let py = std::env::var("MPCLAB_PYTHON").unwrap_or_else(|_| "python3".into());
    let out = Command::new(&py)
        .arg(script)
        .arg("run")
        .args(["--plant", plant.name(), "--controller", controller])
        .arg(format!("--sigma={sigma}"))
        .arg(format!("--x0={x0}"))
        .arg(format!("--noise={}", list.join(",")))
        .output()
        .unwrap_or_else(|e| {
            panic!("cannot run {py} (needs numpy and scipy: pip install numpy scipy): {e}")
        });
    assert!(
        out.status.success(),
        "reference failed (pip install numpy scipy if they are missing): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    v["cost"].as_f64().expect("cost in the reference's output")
}

#[test]
fn init_static_and_opt_run_costs_match_the_reference() {
    let cases = [
        (Plant::sine(), 0.3, [-1.0, 0.4]),
        (Plant::shifted_sine(), 3.0, [-10.0, 6.0]),
    ];
    let mut rows = Vec::new();
    for (plant, sigma, x0s) in cases {
        let problem = Problem::thesis(plant.clone(), sigma).unwrap();
        for kind in [
            ControllerKind::Init,
            ControllerKind::Static,
            ControllerKind::Opt,
        ] {
            let mut c = kind.build(&problem);
            for (i, &x0) in x0s.iter().enumerate() {
                for run in 0..2u64 {
                    let mut w = [0.0; DEFAULT_STEPS];
                    noise::fill(7, &plant, sigma, i, run, &mut w);
                    let ours = closed_loop(c.as_mut(), x0, &w).unwrap().cost;
                    let theirs = reference_cost(plant.clone(), sigma, kind.name(), x0, &w);
                    rows.push((plant.clone(), sigma, kind, x0, run, ours, theirs));
                }
            }
        }
    }
    // init and static compute the same thing as the reference (1e-6); opt's
    // reference discretises differently, its controls agree to ~1e-5 (see
    // tests/reference_agreement.rs), so its run costs get 1e-5.
    let tol = |k: ControllerKind| if k == ControllerKind::Opt { 1e-5 } else { 1e-6 };
    for r in &rows {
        println!(
            "{}/{} {} x0={} run {}: relative difference {:.2e}",
            r.0,
            r.1,
            r.2,
            r.3,
            r.4,
            (r.5 - r.6).abs() / r.6.abs().max(1.0)
        );
    }
    let bad: Vec<String> = rows
        .iter()
        .filter(|r| (r.5 - r.6).abs() > tol(r.2) * r.6.abs().max(1.0))
        .map(|r| {
            format!(
                "{}/{} {} x0={} run {}: rust {} reference {}",
                r.0, r.1, r.2, r.3, r.4, r.5, r.6
            )
        })
        .collect();
    assert!(
        bad.is_empty(),
        "{} of {} runs differ:\n{}",
        bad.len(),
        rows.len(),
        bad.join("\n")
    );
}
