//! An MPC step allocates nothing after the first (every controller holds its
//! workspace), on the thesis' plants, on plants given as expressions (their
//! compiled f0 allocates nothing either) and on the plants in two
//! dimensions. Checked with a counting global allocator, per thread.

mod common;

use common::allocations;
use mpclab::controller::ControllerKind;
use mpclab::problem::{Plant, Problem};

#[test]
fn an_mpc_step_allocates_nothing_after_the_first() {
    let custom = Plant::inline("x - 0.25*x^3/(1 + x^2) + 0.3*cos(2*x)", None, None).unwrap();
    for (plant, sigma) in [
        (Plant::sine(), 0.2),
        (Plant::shifted_sine(), 3.0),
        (Plant::from_name("bistable").unwrap(), 0.3),
        (custom, 0.4),
    ] {
        let grid = plant.x0_values();
        let problem = Problem::thesis(plant.clone(), sigma).unwrap();
        for kind in ControllerKind::ALL {
            let mut c = kind.build(&problem);
            c.decide(&[grid[0]]);
            let before = allocations();
            for &x in &grid {
                std::hint::black_box(c.decide(&[x]));
            }
            // Far states too, where init halves steps or falls back.
            for x in [-30.0, 2.5, 17.0] {
                std::hint::black_box(c.decide(&[x]));
            }
            let n = allocations() - before;
            assert_eq!(
                n, 0,
                "{kind} on {plant}/{sigma}: {n} allocations in 14 calls"
            );
        }
    }
}

/// The same on the plants in several dimensions: every controller that runs
/// there, over the plant's x0 grid after one call.
#[test]
fn an_mpc_step_in_n_dimensions_allocates_nothing_after_the_first() {
    for name in ["reactor", "pendulum", "sine-chain", "sine-pair"] {
        let problem = Problem::of_plant(Plant::from_name(name).unwrap()).unwrap();
        let grid = problem.plant.x0_grid();
        for kind in ControllerKind::ALL
            .into_iter()
            .filter(|k| k.supports(&problem).is_ok())
        {
            let mut c = kind.build(&problem);
            c.decide(&grid[0]);
            let before = allocations();
            for x in &grid {
                std::hint::black_box(c.decide(x));
            }
            let n = allocations() - before;
            assert_eq!(
                n,
                0,
                "{kind} on {name}: {n} allocations in {} calls",
                grid.len()
            );
        }
    }
}
