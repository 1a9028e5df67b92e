//! An MPC step allocates nothing after the first (every controller holds its
//! workspace), on the thesis' plants and on plants given as expressions
//! (their compiled f0 allocates nothing either). Checked with a counting
//! global allocator, per thread.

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
