//! State constraints `h(x) <= 0`, each an expression in the plant's states
//! (and parameters): a chance constraint `P[h(x_k) <= 0] >= 1 - epsilon`
//! and, where it has a penalty weight, the soft form that adds
//! `penalty * max(0, h(x_k))` to the stage cost (an exact L1 penalty).
//! Every closed loop counts how often each is violated.

use std::sync::Arc;

use serde::ser::SerializeSeq;
use serde::{Serialize, Serializer};

use crate::error::{Error, Result};
use crate::math::ad::{Jet, Num};
use crate::plant::expr::program::Tape;

/// The default risk of a chance constraint: `P[h(x) <= 0] >= 0.95`.
pub const DEFAULT_EPSILON: f64 = 0.05;

/// The most state constraints a plant may have.
pub const MAX_CONSTRAINTS: usize = 8;

/// One constraint `h(x) <= 0`.
#[derive(Clone, Debug, PartialEq)]
pub struct Constraint {
    name: String,
    tape: Tape,
    /// The chance constraint's risk, in (0, 1).
    pub epsilon: f64,
    /// The weight of the soft form, >= 0, where it has one.
    pub penalty: Option<f64>,
}

impl Constraint {
    /// `h(x) <= 0` named `name` with the expression `tape` (in the states,
    /// then the parameters); `epsilon` in (0, 1), `penalty` >= 0.
    pub fn new(name: &str, tape: Tape, epsilon: f64, penalty: Option<f64>) -> Result<Constraint> {
        check_epsilon(name, epsilon)?;
        if let Some(p) = penalty {
            check_penalty(name, p)?;
        }
        Ok(Constraint {
            name: name.to_string(),
            tape,
            epsilon,
            penalty,
        })
    }

    /// Its name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The expression as written.
    pub fn source(&self) -> &str {
        self.tape.source()
    }

    /// `h(x)`.
    #[inline]
    pub fn h(&self, x: &[f64]) -> f64 {
        self.tape.eval(x)
    }

    /// `h(x)`, its gradient (n entries) and Hessian (n x n, row-major) in
    /// the n = `x.len()` states, exact (forward-mode second derivatives).
    pub fn derivs(&self, x: &[f64], grad: &mut [f64], hess: &mut [f64]) -> f64 {
        match x.len() {
            1 => jet::<1>(&self.tape, x, grad, hess),
            2 => jet::<2>(&self.tape, x, grad, hess),
            3 => jet::<3>(&self.tape, x, grad, hess),
            4 => jet::<4>(&self.tape, x, grad, hess),
            5 => jet::<5>(&self.tape, x, grad, hess),
            6 => jet::<6>(&self.tape, x, grad, hess),
            7 => jet::<7>(&self.tape, x, grad, hess),
            8 => jet::<8>(&self.tape, x, grad, hess),
            n => unreachable!("{n} states: a plant has 1 to 8"),
        }
    }

    /// Whether `x` violates it (`h(x) > 0`; a NaN counts as a violation).
    #[inline]
    pub fn violated(&self, x: &[f64]) -> bool {
        let h = self.h(x);
        h > 0.0 || h.is_nan()
    }
}

fn jet<const D: usize>(tape: &Tape, x: &[f64], grad: &mut [f64], hess: &mut [f64]) -> f64 {
    let mut v = [Jet::<D>::constant(0.0); D];
    for (i, vi) in v.iter_mut().enumerate() {
        *vi = Jet::var(x[i], i);
    }
    let r = tape.eval(&v[..]);
    grad[..D].copy_from_slice(&r.g);
    for (i, row) in r.h.iter().enumerate() {
        hess[i * D..(i + 1) * D].copy_from_slice(row);
    }
    r.v
}

/// That a chance constraint's risk lies in (0, 1).
pub fn check_epsilon(name: &str, epsilon: f64) -> Result<()> {
    if !(epsilon > 0.0 && epsilon < 1.0) {
        return Err(Error::invalid(
            "epsilon",
            format!(
                "constraint {name}: {epsilon} (the risk of a chance constraint, 0 < epsilon < 1)"
            ),
        ));
    }
    Ok(())
}

/// That a penalty weight is a finite number >= 0.
pub fn check_penalty(name: &str, penalty: f64) -> Result<()> {
    if !(penalty.is_finite() && penalty >= 0.0) {
        return Err(Error::invalid(
            "penalty",
            format!("constraint {name}: {penalty} (a penalty weight is a finite number >= 0)"),
        ));
    }
    Ok(())
}

/// A problem's state constraints (shared: problems are cloned per controller).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Constraints(Arc<[Constraint]>);

impl Constraints {
    /// These constraints (at most [`MAX_CONSTRAINTS`]: the parser checks).
    pub fn new(list: Vec<Constraint>) -> Constraints {
        assert!(
            list.len() <= MAX_CONSTRAINTS,
            "more than {MAX_CONSTRAINTS} constraints"
        );
        Constraints(list.into())
    }

    /// Their risks and penalty weights as bits (a cache key).
    pub fn key_bits(&self) -> Vec<u64> {
        self.iter()
            .flat_map(|c| {
                [
                    c.epsilon.to_bits(),
                    c.penalty.map_or(u64::MAX, f64::to_bits),
                ]
            })
            .collect()
    }

    /// No constraint.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// How many.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// The constraints.
    pub fn iter(&self) -> std::slice::Iter<'_, Constraint> {
        self.0.iter()
    }

    /// The names.
    pub fn names(&self) -> Vec<&str> {
        self.0.iter().map(|c| c.name()).collect()
    }

    /// The same constraints with every risk `epsilon` and, where given,
    /// every penalty weight replaced (the command line's `--epsilon`,
    /// `--penalty`).
    pub fn with(&self, epsilon: Option<f64>, penalty: Option<f64>) -> Result<Constraints> {
        let mut list: Vec<Constraint> = self.0.to_vec();
        for c in &mut list {
            if let Some(e) = epsilon {
                check_epsilon(&c.name, e)?;
                c.epsilon = e;
            }
            if let Some(p) = penalty {
                check_penalty(&c.name, p)?;
                c.penalty = Some(p);
            }
        }
        Ok(Constraints::new(list))
    }
}

/// `[{"name": .., "h": .., "epsilon": .., "penalty": ..}, ...]`.
impl Serialize for Constraints {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        #[derive(Serialize)]
        struct One<'a> {
            name: &'a str,
            h: &'a str,
            epsilon: f64,
            #[serde(skip_serializing_if = "Option::is_none")]
            penalty: Option<f64>,
        }
        let mut seq = s.serialize_seq(Some(self.len()))?;
        for c in self.iter() {
            seq.serialize_element(&One {
                name: &c.name,
                h: c.source(),
                epsilon: c.epsilon,
                penalty: c.penalty,
            })?;
        }
        seq.end()
    }
}
