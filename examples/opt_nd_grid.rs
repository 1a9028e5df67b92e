//! opt in two dimensions by grid size: build time, and the agreement with the
//! independent Python reference (tests/reference/data/vector-opt-*.json) at its
//! x0 grid and in closed loop on its stored noise. The figures of
//! docs/ALGORITHMS.md#opt-in-two-dimensions:
//!
//! ```sh
//! cargo run --release --example opt_nd_grid
//! ```

use std::sync::Arc;

use mpclab::controller::opt_nd::{OptNd, OptNdConfig, OptNdTable};
use mpclab::problem::{Plant, Problem};
use mpclab::vector::State;
use mpclab::Controller;

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn main() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/reference/data");
    println!("| plant | points | build s | max |du0| | max |dJ0| | max |d run cost| | max |d mean cost| |");
    println!("|---|---|---|---|---|---|---|");
    for name in ["reactor", "pendulum", "sine-chain"] {
        let text = std::fs::read_to_string(dir.join(format!("vector-opt-{name}.json"))).unwrap();
        let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
        let problem = Problem::of_plant(Plant::from_name(name).unwrap()).unwrap();
        let (n, m) = (problem.states(), problem.controls());
        for points in [41, 61, 81, 121] {
            let table = OptNdTable::build(&problem, &OptNdConfig::with_points(points)).unwrap();
            let secs = table.build_seconds();
            let mut ctl = OptNd::with_table(Arc::new(table));
            let (u0, j0) = (floats(&doc["u0"]), floats(&doc["J0"]));
            let steps = doc["T"].as_u64().unwrap() as usize;
            let (mut du, mut dj, mut run, mut mean) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
            for (i, x0) in doc["x0"].as_array().unwrap().iter().enumerate() {
                let x0 = floats(x0);
                let d = ctl.decide(&x0);
                du = du.max((d.u[0] - u0[i]).abs());
                dj = dj.max((d.value.unwrap() - j0[i]).abs());
                let costs = floats(&doc["cost"][i]);
                let runs = doc["noise"][i].as_array().unwrap();
                let (mut ours, mut theirs) = (0.0, 0.0);
                for (r, noise) in runs.iter().enumerate() {
                    let mut x = State::from_slice(&x0);
                    let mut c = 0.0;
                    for k in 0..steps {
                        let u = ctl.decide(&x).u;
                        c += problem.cost.stage(&x, &u);
                        let mut next = [0.0; 2];
                        problem.plant.step(&x, &u[..m], &mut next[..n]);
                        let w = floats(&noise.as_array().unwrap()[k]);
                        for j in 0..n {
                            x[j] = next[j] + w[j];
                        }
                    }
                    c += problem.cost.terminal(&x);
                    run = run.max((c - costs[r]).abs());
                    ours += c;
                    theirs += costs[r];
                }
                mean = mean.max(((ours - theirs) / runs.len() as f64).abs());
            }
            println!(
                "| {name} | {points} | {secs:.2} | {du:.1e} | {dj:.1e} | {run:.1e} | {mean:.1e} |"
            );
        }
    }
}
