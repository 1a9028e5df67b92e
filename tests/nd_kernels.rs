//! The n-dimensional kernels of init, tree, saa and moments against the
//! thesis' scalar kernels on the thesis' plants (n = m = 1): the same
//! problems, solved by other code, must give the same controls.

use mpclab::controller::{ControllerKind, ControllerOptions};
use mpclab::problem::{Plant, Problem};

fn compare(kind: ControllerKind, tol: f64) {
    let options = ControllerOptions::default();
    let mut worst = 0.0_f64;
    for plant in Plant::thesis() {
        for sigma in plant.sigma_sweep() {
            let problem = Problem::thesis(plant.clone(), sigma).unwrap();
            let mut scalar = kind.build_with(&problem, &options);
            let mut nd = kind.build_nd(&problem, &options);
            for x in plant.x0_values() {
                let (a, b) = (scalar.decide(&[x]), nd.decide(&[x]));
                let scale = 1.0 + a.u[0].abs();
                let du = (a.u[0] - b.u[0]).abs() / scale;
                worst = worst.max(du);
            }
        }
    }
    assert!(
        worst < tol,
        "{kind}: largest relative difference {worst:.2e}"
    );
}

#[test]
fn init_in_n_dimensions_is_the_scalar_init_on_the_thesis_plants() {
    compare(ControllerKind::Init, 1e-9);
}

#[test]
fn tree_in_n_dimensions_is_the_scalar_tree_on_the_thesis_plants() {
    compare(ControllerKind::Tree, 1e-9);
}

#[test]
fn saa_in_n_dimensions_is_the_scalar_saa_on_the_thesis_plants() {
    compare(ControllerKind::Saa, 1e-9);
}

#[test]
fn moments_in_n_dimensions_is_the_scalar_moments_on_the_thesis_plants() {
    compare(ControllerKind::Moments, 1e-9);
}
