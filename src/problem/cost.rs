//! The quadratic cost: stage `g(x, u) = 1/2 [(x - x_ref)' Q (x - x_ref) +
//! (u - u_ref)' R (u - u_ref)]`, terminal `gN(x) = 1/2 (x - x_ref)' P (x - x_ref)`.
//! The thesis' cost (4.5), (4.9) is the case of one state and one control with
//! `Q = P = 1`, `R = a`, `x_ref = c`, `u_ref = 0`.

// Index loops read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

use serde::ser::SerializeStruct;
use serde::{Serialize, Serializer};

use crate::error::{Error, Result};
use crate::math::dense;
use crate::vector::{MAX_CONTROLS, MAX_STATES};

const NN: usize = MAX_STATES * MAX_STATES;
const MM: usize = MAX_CONTROLS * MAX_CONTROLS;

/// Quadratic stage and terminal cost for n states and m controls.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cost {
    n: usize,
    m: usize,
    /// Row-major `n x n`, `m x m` and `n x n` within the arrays.
    q: [f64; NN],
    r: [f64; MM],
    p: [f64; NN],
    x_ref: [f64; MAX_STATES],
    u_ref: [f64; MAX_CONTROLS],
    /// Whether Q, R and P are diagonal (their quadratic forms skip the zeros).
    diagonal: bool,
}

impl Default for Cost {
    /// The thesis' cost: a = 2, c = 0.
    fn default() -> Self {
        Cost::scalar(2.0, 0.0)
    }
}

/// The matrices and targets of a cost, as a user gives them: `None` takes
/// the default (Q = I, R = I, P = Q, x_ref = 0, u_ref = 0).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CostSpec {
    pub q: Option<Vec<f64>>,
    pub r: Option<Vec<f64>>,
    pub p: Option<Vec<f64>>,
    pub x_ref: Option<Vec<f64>>,
    pub u_ref: Option<Vec<f64>>,
}

impl Cost {
    /// The thesis' scalar cost with control weight `a` and target `c`. The
    /// values are checked by [`crate::problem::Problem::new`].
    pub fn scalar(a: f64, c: f64) -> Cost {
        let mut cost = Cost {
            n: 1,
            m: 1,
            q: [0.0; NN],
            r: [0.0; MM],
            p: [0.0; NN],
            x_ref: [0.0; MAX_STATES],
            u_ref: [0.0; MAX_CONTROLS],
            diagonal: true,
        };
        cost.q[0] = 1.0;
        cost.p[0] = 1.0;
        cost.r[0] = a;
        cost.x_ref[0] = c;
        cost
    }

    /// A cost for n states and m controls from row-major matrices (`n x n`,
    /// `m x m`, `n x n`) or their diagonals (n, m, n entries): Q and P
    /// symmetric positive semi-definite, R symmetric positive definite, all
    /// finite. Errors name the matrix and say what is wrong.
    pub fn new(n: usize, m: usize, spec: &CostSpec) -> Result<Cost> {
        let mut cost = Cost {
            n,
            m,
            q: [0.0; NN],
            r: [0.0; MM],
            p: [0.0; NN],
            x_ref: [0.0; MAX_STATES],
            u_ref: [0.0; MAX_CONTROLS],
            diagonal: true,
        };
        let q = square("Q", spec.q.as_deref(), n)?;
        let r = square("R", spec.r.as_deref(), m)?;
        let p = match spec.p.as_deref() {
            Some(v) => square("P", Some(v), n)?,
            None => q.clone(),
        };
        for (name, mat, k, strict) in [("Q", &q, n, false), ("R", &r, m, true), ("P", &p, n, false)]
        {
            if let Some(why) = dense::definiteness_issue(mat, k, strict) {
                return Err(Error::invalid("cost", format!("{name} {why}")));
            }
        }
        cost.q[..n * n].copy_from_slice(&q);
        cost.r[..m * m].copy_from_slice(&r);
        cost.p[..n * n].copy_from_slice(&p);
        cost.diagonal =
            off_diagonal_zero(&q, n) && off_diagonal_zero(&r, m) && off_diagonal_zero(&p, n);
        for (name, given, k, out) in [
            ("x_ref", spec.x_ref.as_deref(), n, &mut cost.x_ref[..]),
            ("u_ref", spec.u_ref.as_deref(), m, &mut cost.u_ref[..]),
        ] {
            if let Some(v) = given {
                if v.len() != k {
                    return Err(Error::invalid(
                        "cost",
                        format!("{name} has {} entries, expected {k}", v.len()),
                    ));
                }
                if let Some(x) = v.iter().find(|x| !x.is_finite()) {
                    return Err(Error::invalid(
                        "cost",
                        format!("{name} has the entry {x}, not a finite number"),
                    ));
                }
                out[..k].copy_from_slice(v);
            }
        }
        Ok(cost)
    }

    /// States n.
    pub fn states(&self) -> usize {
        self.n
    }

    /// Controls m.
    pub fn controls(&self) -> usize {
        self.m
    }

    /// The thesis' control weight `a` (R of a one-control cost).
    #[inline]
    pub fn a(&self) -> f64 {
        self.r[0]
    }

    /// The thesis' target `c` (x_ref of a one-state cost).
    #[inline]
    pub fn c(&self) -> f64 {
        self.x_ref[0]
    }

    /// Whether this is the thesis' cost form: one state and control,
    /// `Q = P = 1`, `u_ref = 0` (R = a and x_ref = c free).
    pub fn is_scalar_thesis(&self) -> bool {
        self.n == 1 && self.m == 1 && self.q[0] == 1.0 && self.p[0] == 1.0 && self.u_ref[0] == 0.0
    }

    /// Q, row-major.
    pub fn q(&self) -> &[f64] {
        &self.q[..self.n * self.n]
    }
    /// R, row-major.
    pub fn r(&self) -> &[f64] {
        &self.r[..self.m * self.m]
    }
    /// P, row-major.
    pub fn p(&self) -> &[f64] {
        &self.p[..self.n * self.n]
    }
    pub fn x_ref(&self) -> &[f64] {
        &self.x_ref[..self.n]
    }
    pub fn u_ref(&self) -> &[f64] {
        &self.u_ref[..self.m]
    }
    /// Whether Q, R and P are all diagonal.
    pub fn is_diagonal(&self) -> bool {
        self.diagonal
    }

    /// Stage cost `g(x, u)`. For the thesis' cost this is bit for bit
    /// `1/2 ((x - c)^2 + a u^2)`.
    #[inline]
    pub fn stage(&self, x: &[f64], u: &[f64]) -> f64 {
        0.5 * (self.form(&self.q, x, &self.x_ref, self.n)
            + self.form(&self.r, u, &self.u_ref, self.m))
    }

    /// Terminal cost `gN(x)`.
    #[inline]
    pub fn terminal(&self, x: &[f64]) -> f64 {
        0.5 * self.form(&self.p, x, &self.x_ref, self.n)
    }

    /// The thesis' stage cost of one state and control, `1/2 ((x - c)^2 + a u^2)`.
    #[inline]
    pub fn stage1(&self, x: f64, u: f64) -> f64 {
        let e = x - self.x_ref[0];
        0.5 * (e * e + self.r[0] * u * u)
    }

    /// The thesis' terminal cost of one state, `1/2 (x - c)^2`.
    #[inline]
    pub fn terminal1(&self, x: f64) -> f64 {
        let e = x - self.x_ref[0];
        0.5 * e * e
    }

    /// `(v - v_ref)' W (v - v_ref)`, each term `((e_i W_ij) e_j)`: with one
    /// entry and `W = 1` exactly `e e`, with `W = a` exactly `a e e`.
    #[inline]
    fn form(&self, w: &[f64], v: &[f64], v_ref: &[f64], k: usize) -> f64 {
        let mut s = 0.0;
        for i in 0..k {
            let ei = v[i] - v_ref[i];
            if self.diagonal {
                s += ei * w[i * k + i] * ei;
            } else {
                for j in 0..k {
                    s += ei * w[i * k + j] * (v[j] - v_ref[j]);
                }
            }
        }
        s
    }
}

fn off_diagonal_zero(a: &[f64], k: usize) -> bool {
    (0..k).all(|i| (0..k).all(|j| i == j || a[i * k + j] == 0.0))
}

/// A `k x k` matrix from `k*k` entries or a diagonal of `k` (one entry for
/// `k = 1`); `None`: the identity.
fn square(name: &str, given: Option<&[f64]>, k: usize) -> Result<Vec<f64>> {
    let mut out = vec![0.0; k * k];
    match given {
        None => {
            for i in 0..k {
                out[i * k + i] = 1.0;
            }
        }
        Some(v) if v.len() == k => {
            for i in 0..k {
                out[i * k + i] = v[i];
            }
        }
        Some(v) if v.len() == k * k => out.copy_from_slice(v),
        Some(v) => {
            return Err(Error::invalid(
                "cost",
                format!(
                    "{name} has {} entries: give its diagonal ({k} numbers) or the whole {k} x {k} matrix",
                    v.len()
                ),
            ))
        }
    }
    Ok(out)
}

impl Serialize for Cost {
    /// `{a, c}` for the thesis' cost form, else the matrices and targets.
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        if self.is_scalar_thesis() {
            let mut st = s.serialize_struct("Cost", 2)?;
            st.serialize_field("a", &self.a())?;
            st.serialize_field("c", &self.c())?;
            return st.end();
        }
        let rows =
            |a: &[f64], k: usize| -> Vec<Vec<f64>> { a.chunks(k).map(<[f64]>::to_vec).collect() };
        let mut st = s.serialize_struct("Cost", 5)?;
        st.serialize_field("Q", &rows(self.q(), self.n))?;
        st.serialize_field("R", &rows(self.r(), self.m))?;
        st.serialize_field("P", &rows(self.p(), self.n))?;
        st.serialize_field("x_ref", self.x_ref())?;
        st.serialize_field("u_ref", self.u_ref())?;
        st.end()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scalar_form_is_the_thesis_cost_bit_for_bit() {
        let c = Cost::scalar(2.0, 0.3);
        for &(x, u) in &[(-1.0, 0.5), (0.7, -0.123), (1e3, 7.0)] {
            assert_eq!(c.stage(&[x], &[u]).to_bits(), c.stage1(x, u).to_bits());
            assert_eq!(c.terminal(&[x]).to_bits(), c.terminal1(x).to_bits());
            let e: f64 = x - 0.3;
            assert_eq!(
                c.stage1(x, u).to_bits(),
                (0.5 * (e * e + 2.0 * u * u)).to_bits()
            );
        }
        assert!(c.is_scalar_thesis());
    }

    #[test]
    fn matrices_are_checked_and_named() {
        let spec = |q: Vec<f64>, r: Vec<f64>| CostSpec {
            q: Some(q),
            r: Some(r),
            ..Default::default()
        };
        let ok = Cost::new(2, 1, &spec(vec![100.0, 100.0], vec![0.1])).unwrap();
        assert_eq!(ok.p(), &[100.0, 0.0, 0.0, 100.0]);
        assert!((ok.stage(&[1.0, 0.0], &[2.0]) - 0.5 * (100.0 + 0.4)).abs() < 1e-12);
        let err = Cost::new(2, 1, &spec(vec![1.0, 2.0, 2.0, 1.0], vec![0.1])).unwrap_err();
        assert!(
            err.to_string().contains("Q is not positive semi-definite"),
            "{err}"
        );
        let err = Cost::new(2, 1, &spec(vec![1.0, 1.0], vec![0.0])).unwrap_err();
        assert!(
            err.to_string().contains("R is not positive definite"),
            "{err}"
        );
        let err = Cost::new(2, 1, &spec(vec![1.0, 1.0, 1.0], vec![1.0])).unwrap_err();
        assert!(err.to_string().contains("Q has 3 entries"), "{err}");
        let full = Cost::new(2, 1, &spec(vec![2.0, 0.5, 0.5, 1.0], vec![1.0])).unwrap();
        let x = [0.3, -0.4];
        let want = 0.5 * (2.0 * 0.09 + 2.0 * 0.5 * 0.3 * -0.4 + 0.16 + 1.0);
        assert!((full.stage(&x, &[1.0]) - want).abs() < 1e-14);
    }
}
