//! Tests of the expression module, by topic. They use only `std` and `proptest`;
//! the helpers below are shared by every topic.

use super::*;
use std::f64::consts::{E, PI};

mod alloc;
mod derivatives;
mod domain;
mod errors;
mod grammar;
mod props;

fn p(src: &str) -> Expr {
    Expr::parse(src).unwrap_or_else(|e| panic!("{}", e.render(src)))
}

fn val(src: &str) -> f64 {
    p(src).eval(0.0)
}

fn err(src: &str) -> ExprError {
    match Expr::parse(src) {
        Ok(e) => panic!("{src:?} parsed as {}", e.canonical()),
        Err(e) => e,
    }
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * (1.0 + a.abs().max(b.abs()))
}

fn assert_jet(src: &str, x: f64, want: (f64, f64, f64)) {
    let got = p(src).eval_derivs(x);
    let ok = |a: f64, b: f64| close(a, b, 1e-13) || (a.is_infinite() && a == b);
    assert!(
        ok(got.0, want.0) && ok(got.1, want.1) && ok(got.2, want.2),
        "{src} at {x}: got {got:?}, want {want:?}"
    );
}
