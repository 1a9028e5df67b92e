//! Closed-loop run costs on a fixed noise sequence agree with the independent
//! Python reference (`tests/reference/mpc_ref.py`) for init, static and opt:
//! the same noise sequence, the same x0, the same 10-step cost. This is a
//! per-run check, stronger than means agreeing within standard errors.
//!
//! The inputs (noise sequences) are in `tests/reference/cases.json`, the
//! reference's costs in `tests/reference/data/closed_loop.json`; see
//! `tests/reference_agreement.rs` for how they are regenerated and checked.

use mpclab::controller::ControllerKind;
use mpclab::problem::{Plant, Problem};
use mpclab::sim::{closed_loop, DEFAULT_STEPS};
use serde_json::Value;

/// One stored run: (plant, sigma, controller, x0, run index, noise, reference cost).
struct StoredRun {
    plant: Plant,
    sigma: f64,
    controller: ControllerKind,
    x0: f64,
    run: u64,
    noise: Vec<f64>,
    cost: f64,
}

fn stored_runs() -> Vec<StoredRun> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/reference/data/closed_loop.json"
    );
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read the stored reference runs {path}: {e}"));
    let doc: Value = serde_json::from_str(&text).expect("closed_loop.json is JSON");
    doc["runs"]
        .as_array()
        .expect("a `runs` list")
        .iter()
        .map(|r| StoredRun {
            plant: r["plant"].as_str().unwrap().parse().unwrap(),
            sigma: r["sigma"].as_str().unwrap().parse().unwrap(),
            controller: r["controller"].as_str().unwrap().parse().unwrap(),
            x0: r["x0"].as_f64().unwrap(),
            run: r["run"].as_u64().unwrap(),
            noise: r["noise"]
                .as_array()
                .unwrap()
                .iter()
                .map(|w| w.as_f64().unwrap())
                .collect(),
            cost: r["cost"].as_f64().unwrap(),
        })
        .collect()
}

#[test]
fn init_static_and_opt_run_costs_match_the_reference() {
    let runs = stored_runs();
    // What the stored file must cover: 2 cases x 3 controllers x 2 x0 x 2 runs.
    assert_eq!(runs.len(), 24, "the stored reference lost runs");
    for kind in [
        ControllerKind::Init,
        ControllerKind::Static,
        ControllerKind::Opt,
    ] {
        for plant in Plant::thesis() {
            let n = runs
                .iter()
                .filter(|r| r.controller == kind && r.plant == plant)
                .count();
            assert_eq!(n, 4, "{kind} on {plant}: {n} stored runs, expected 4");
        }
    }
    let mut rows = Vec::new();
    for r in &runs {
        assert_eq!(
            r.noise.len(),
            DEFAULT_STEPS,
            "a run is {DEFAULT_STEPS} steps"
        );
        let problem = Problem::thesis(r.plant.clone(), r.sigma).unwrap();
        let mut c = r.controller.build(&problem);
        let ours = closed_loop(c.as_mut(), &[r.x0], &r.noise).unwrap().cost;
        rows.push((r, ours));
    }
    // init and static compute the same thing as the reference (1e-6); opt's
    // reference discretises differently, its controls agree to ~1e-5 (see
    // tests/reference_agreement.rs), so its run costs get 1e-5.
    let tol = |k: ControllerKind| if k == ControllerKind::Opt { 1e-5 } else { 1e-6 };
    let rel = |r: &StoredRun, ours: f64| (ours - r.cost).abs() / r.cost.abs().max(1.0);
    for (r, ours) in &rows {
        println!(
            "{}/{} {} x0={} run {}: relative difference {:.2e}",
            r.plant,
            r.sigma,
            r.controller,
            r.x0,
            r.run,
            rel(r, *ours)
        );
    }
    let bad: Vec<String> = rows
        .iter()
        .filter(|(r, ours)| rel(r, *ours) > tol(r.controller))
        .map(|(r, ours)| {
            format!(
                "{}/{} {} x0={} run {}: rust {} reference {}",
                r.plant, r.sigma, r.controller, r.x0, r.run, ours, r.cost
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
