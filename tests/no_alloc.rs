//! An MPC step allocates nothing after the first (every controller holds its
//! workspace). Checked with a counting global allocator, per thread.

mod common;

use common::allocations;
use mpclab::controller::ControllerKind;
use mpclab::problem::{Plant, Problem};

#[test]
fn an_mpc_step_allocates_nothing_after_the_first() {
    for (plant, sigma) in [(Plant::Sine, 0.2), (Plant::ShiftedSine, 3.0)] {
        let problem = Problem::thesis(plant, sigma).unwrap();
        let grid = plant.x0_grid();
        for kind in ControllerKind::ALL {
            let mut c = kind.build(&problem);
            c.decide(grid[0]);
            let before = allocations();
            for &x in &grid {
                std::hint::black_box(c.decide(x));
            }
            // Far states too, where init halves steps or falls back.
            for x in [-30.0, 2.5, 17.0] {
                std::hint::black_box(c.decide(x));
            }
            let n = allocations() - before;
            assert_eq!(
                n, 0,
                "{kind} on {plant}/{sigma}: {n} allocations in 14 calls"
            );
        }
    }
}
