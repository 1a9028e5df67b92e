//! The controllers in n dimensions: `init`, `tree`, `saa` and `moments` for
//! any plant `x+ = f(x, u) + w` with n states and m controls
//! (docs/ALGORITHMS.md#in-n-dimensions). The thesis' scalar form keeps its
//! own kernels ([`super::init`], [`super::modern`]), which these generalise:
//! the factory ([`super::ControllerKind::build_with`]) picks them for every
//! other plant, and [`super::ControllerKind::build_nd`] for any plant (the
//! tests hold the two against each other on the thesis' plants).
//!
//! All four are Newton's method on a surrogate with exact derivatives, by
//! the one solver [`super::newton`]: `init`, `tree` and `moments` on a tree
//! of stages solved by a block Riccati recursion ([`tree`]), `saa` on its
//! dense reduced Hessian ([`saa`]).

pub mod constrained;
pub mod init;
pub mod moments;
pub mod saa;
pub mod scenario;
pub mod stages;
pub mod tree;

pub use init::InitNd;
pub use moments::MomentsNd;
pub use saa::SaaNd;
pub use scenario::TreeNd;
