//! A controller's decide() over a plant's x0 grid, `passes` times: a probe
//! for instruction counts, which a shared machine's load does not move
//! (docs/MEASUREMENTS.md, the vector core against the scalar code):
//!
//! ```sh
//! cargo build --release --example decide_probe
//! valgrind --tool=cachegrind --cache-sim=no --cachegrind-out-file=/dev/null \
//!     target/release/examples/decide_probe init sine 0.2 12
//! ```
//!
//! PLANT is a built-in name or a plant file (`tests/plants/sine-as-a-file.toml`);
//! on a plant of several states SIGMA is every axis' noise standard deviation in the
//! plant's own problem. An optional fifth argument `fixed` runs init's fixed continuation scheme.
//! The instructions of one call are the difference between two pass counts
//! divided by the calls between them, so the build and the first calls drop
//! out.

use std::path::Path;
use std::process::exit;

use mpclab::controller::{Continuation, ControllerOptions};
use mpclab::problem::Noise;
use mpclab::{ControllerKind, Plant, Problem};

fn fail(message: impl std::fmt::Display) -> ! {
    eprintln!("{message}");
    exit(2)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if !(5..=6).contains(&args.len()) {
        fail("usage: decide_probe CONTROLLER PLANT SIGMA PASSES [fixed] (e.g. init sine 0.2 12)");
    }
    let kind = ControllerKind::from_name(&args[1]).unwrap_or_else(|e| fail(e));
    let plant = if args[2].ends_with(".toml") {
        Plant::from_file(Path::new(&args[2])).unwrap_or_else(|e| fail(e))
    } else {
        Plant::from_name(&args[2]).unwrap_or_else(|e| fail(e))
    };
    let (Ok(sigma), Ok(passes)) = (args[3].parse::<f64>(), args[4].parse::<usize>()) else {
        fail("SIGMA is a number > 0, PASSES a count")
    };
    let options = ControllerOptions {
        init_continuation: match args.get(5).map(String::as_str) {
            None | Some("adaptive") => Continuation::Adaptive,
            Some("fixed") => Continuation::Fixed,
            Some(other) => fail(format!(
                "'{other}': the fifth argument is `fixed` or `adaptive`"
            )),
        },
        ..ControllerOptions::default()
    };
    // One state: the thesis' problem at SIGMA; more: the plant's own
    // problem with SIGMA on every axis.
    let problem = if plant.states() == 1 {
        Problem::thesis(plant.clone(), sigma)
    } else {
        let std = vec![sigma; plant.states()];
        Noise::from_std(&std).and_then(|noise| Problem::of_plant_at(plant.clone(), noise))
    }
    .unwrap_or_else(|e| fail(e));
    let mut controller = kind.build_with(&problem, &options);
    let grid = plant.x0_grid();
    let mut sum = 0.0;
    for _ in 0..passes {
        for x in &grid {
            sum += controller
                .decide(std::hint::black_box(x))
                .u
                .iter()
                .sum::<f64>();
        }
    }
    println!("{sum}");
}
