//! init in n dimensions against the independent Python reference
//! (`tests/reference/vector_ref.py`, outputs in `tests/reference/data/`): the
//! noise-free N-step optimum of `reactor`, `pendulum` and `sine-chain` at
//! their x0 grids, which the reference reaches by another method (a dense
//! least-squares LQ start and trust-region Newton with an adjoint gradient).

use std::path::PathBuf;

use mpclab::controller::ControllerKind;
use mpclab::problem::{Plant, Problem};

fn data(name: &str) -> serde_json::Value {
    let path: PathBuf = [
        env!("CARGO_MANIFEST_DIR"),
        "tests",
        "reference",
        "data",
        name,
    ]
    .iter()
    .collect();
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

fn numbers(v: &serde_json::Value) -> Vec<f64> {
    let mut out = Vec::new();
    let mut stack = vec![v];
    while let Some(v) = stack.pop() {
        match v {
            serde_json::Value::Array(items) => stack.extend(items.iter().rev()),
            other => out.push(other.as_f64().expect("a number")),
        }
    }
    out
}

#[test]
fn init_reaches_the_references_noise_free_optimum_from_the_lq_start() {
    for name in ["reactor", "pendulum", "sine-chain"] {
        let doc = data(&format!("vector-init-{name}.json"));
        let plant = Plant::from_name(name).unwrap();
        let problem = Problem::of_plant(plant).unwrap();
        assert_eq!(doc["N"].as_u64(), Some(problem.horizon as u64), "{name}");
        let mut init = ControllerKind::Init.build(&problem);
        let results = doc["results"].as_array().unwrap();
        assert_eq!(results.len(), problem.plant.x0_grid().len(), "{name}");
        let (mut worst, mut not_best, mut other) = (0.0_f64, 0, 0);
        // Where the continuation folds, init solves at gamma = 1 from the LQ
        // plan instead (counted); the plan must still be a minimum.
        for r in results {
            let x0 = numbers(&r["x0"]);
            init.decide(&x0);
            let ours = init.plan().unwrap();
            let diff = |theirs: &[f64]| {
                assert_eq!(ours.len(), theirs.len());
                let scale = theirs.iter().fold(1.0_f64, |m, v| m.max(v.abs()));
                ours.iter()
                    .zip(theirs)
                    .fold(0.0_f64, |m, (a, b)| m.max((a - b).abs()))
                    / scale
            };
            let d = diff(&numbers(&r["U"]));
            if d >= 1e-8 {
                // Another local minimum of the same problem: the reference's
                // trust-region Newton from the LQ plan and init's continuation
                // from it are different paths. It must be one the reference
                // found from some start.
                let minima = r["multistart_path_sensitive"]["minima"].as_array().unwrap();
                let found = minima
                    .iter()
                    .map(|m| diff(&numbers(&m["U"])))
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    found < 1e-8,
                    "{name} at {x0:?}: init's plan differs by {d:.2e} from the reference's, and by {found:.2e} from every minimum it found"
                );
                other += 1;
                worst = worst.max(found);
            } else {
                worst = worst.max(d);
            }
            if r["lq_start_reaches_best"] == serde_json::Value::Bool(false) {
                not_best += 1;
            }
        }
        let fallbacks = init.fallbacks().total();
        eprintln!(
            "{name}: largest relative difference {worst:.1e}; init at another of the reference's \
             minima at {other} points; the LQ start's minimum not the best found at {not_best}; \
             {fallbacks} continuations folded"
        );
        if name != "sine-chain" {
            assert_eq!((other, fallbacks), (0, 0), "{name}");
        }
    }
}
