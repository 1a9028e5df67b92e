//! Numerical building blocks: splines, Gaussian integrals, the unscented
//! transformation, the finite-horizon Riccati recursion and a small QR solver.
//! Every routine here is allocation-free on its hot path once its workspace exists.

pub mod ad;
pub mod dense;
pub mod gauss;
pub mod linalg;
pub mod riccati;
pub mod spline;
pub mod unscented;
