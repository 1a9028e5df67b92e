//! Expressions in several named variables (a plant's states, controls and
//! parameters), compiled to postfix tapes and evaluated on any [`Num`]:
//! plain `f64`, or [`Dual`](crate::math::ad::Dual) and
//! [`Jet`](crate::math::ad::Jet) numbers for exact first and second
//! derivatives by forward-mode automatic differentiation.
//!
//! The language is the one of `f0(x)` ([`super`]) with the scope's names in
//! place of `x`. Parameters are constants: a subexpression of parameters and
//! numbers only is folded to one number when compiled. The semantics of
//! powers and functions, and their derivatives, are those of the one-variable
//! language (see the module documentation of [`super`]).

// Index loops read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

use std::f64::consts::{E, PI};

use super::parse::{self, BinOp, Func, Kind, Node, Scope};
use super::ExprError;
use crate::math::ad::Num;

/// Evaluation-stack slots of a tape. Operand ordering keeps the need at most
/// `log2(leaves) + 1`, so no expression that fits a plant file comes near.
const STACK: usize = 16;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Op {
    Const(f64),
    Var(u16),
    Add,
    Sub,
    /// `t - s`: the running value minus the saved one.
    RSub,
    Mul,
    Div,
    /// `t / s`.
    RDiv,
    /// `s ^ t`.
    Pow,
    /// `t ^ s`.
    RPow,
    Neg,
    AddC(f64),
    MulC(f64),
    /// `t / c`.
    DivC(f64),
    /// `c - t`.
    RSubC(f64),
    /// `c / t`.
    RDivC(f64),
    PowI(i32),
    PowC(f64),
    /// `b ^ t` with `ln b` precomputed.
    RPowC(f64, f64),
    Func(Func),
}

/// One compiled expression.
#[derive(Clone, Debug, PartialEq)]
pub struct Tape {
    ops: Box<[Op]>,
    source: String,
    canonical: String,
    /// Which variables the expression uses.
    uses: Vec<bool>,
    /// The evaluation-stack slots it needs (at most [`STACK`]).
    need: usize,
}

/// Folded intermediate form with its stack need (Sethi-Ullman number).
enum Ir {
    Const(f64),
    Var(u16),
    Un(Op, Box<Ir>),
    Bin(BinOp, Box<Ir>, Box<Ir>, usize),
}

impl Ir {
    fn need(&self) -> usize {
        match self {
            Ir::Const(_) | Ir::Var(_) => 1,
            Ir::Un(_, a) => a.need(),
            Ir::Bin(.., need) => *need,
        }
    }

    fn as_const(&self) -> Option<f64> {
        match self {
            Ir::Const(c) => Some(*c),
            _ => None,
        }
    }
}

fn bin(op: BinOp, a: Ir, b: Ir) -> Ir {
    let (na, nb) = (a.need(), b.need());
    let need = if na == nb { na + 1 } else { na.max(nb) };
    Ir::Bin(op, Box::new(a), Box::new(b), need)
}

impl Tape {
    /// Parses `src` in `names` (the first `vars` are variables, the rest
    /// parameters with the values `params`) and compiles it.
    pub fn parse(
        src: &str,
        names: &[&str],
        vars: usize,
        params: &[f64],
    ) -> Result<Tape, ExprError> {
        debug_assert_eq!(names.len(), vars + params.len());
        let scope = Scope { names };
        let ast = parse::parse_in(src, Some(&scope))?;
        let ir = fold(&ast, vars, params)?;
        if ir.need() > STACK {
            return Err(ExprError::new(
                format!(
                    "expression too deeply nested: it needs {} evaluation slots, at most {STACK}",
                    ir.need()
                ),
                0,
                src.len(),
            ));
        }
        let mut ops = Vec::new();
        emit(&ir, &mut ops);
        let mut uses = vec![false; vars];
        for op in &ops {
            if let Op::Var(i) = op {
                uses[*i as usize] = true;
            }
        }
        Ok(Tape {
            ops: ops.into_boxed_slice(),
            source: src.trim().to_string(),
            canonical: ast.canonical(),
            uses,
            need: ir.need(),
        })
    }

    /// The text as given, trimmed.
    pub fn source(&self) -> &str {
        &self.source
    }

    /// The canonical printing (parameters by name).
    pub fn canonical(&self) -> &str {
        &self.canonical
    }

    /// Whether variable `i` occurs in the compiled expression (after folding).
    pub fn uses(&self, i: usize) -> bool {
        self.uses.get(i).copied().unwrap_or(false)
    }

    /// The value at `vars` (every variable the tape uses must be there).
    /// Allocation-free.
    #[inline]
    pub fn eval<T: Num>(&self, vars: &[T]) -> T {
        // A stack of the size the tape needs: filling all STACK slots of a
        // number with second derivatives costs more than most expressions.
        match self.need {
            0..=4 => self.run::<T, 4>(vars),
            5..=8 => self.run::<T, 8>(vars),
            _ => self.run::<T, STACK>(vars),
        }
    }

    #[inline(always)]
    fn run<T: Num, const S: usize>(&self, vars: &[T]) -> T {
        let mut stack = [T::constant(0.0); S];
        let mut sp = 0;
        let mut t = T::constant(0.0);
        for op in self.ops.iter() {
            match *op {
                Op::Const(c) => {
                    stack[sp] = t;
                    sp += 1;
                    t = T::constant(c);
                }
                Op::Var(i) => {
                    stack[sp] = t;
                    sp += 1;
                    t = vars[i as usize];
                }
                Op::Add
                | Op::Sub
                | Op::RSub
                | Op::Mul
                | Op::Div
                | Op::RDiv
                | Op::Pow
                | Op::RPow => {
                    sp -= 1;
                    let s = stack[sp];
                    t = match *op {
                        Op::Add => s + t,
                        Op::Sub => s - t,
                        Op::RSub => t - s,
                        Op::Mul => s * t,
                        Op::Div => s / t,
                        Op::RDiv => t / s,
                        Op::Pow => s.pow(t),
                        _ => t.pow(s),
                    };
                }
                Op::Neg => t = -t,
                Op::AddC(c) => t = t.add_c(c),
                Op::MulC(c) => t = t.scale(c),
                Op::DivC(c) => t = t / T::constant(c),
                Op::RSubC(c) => t = T::constant(c) - t,
                Op::RDivC(c) => t = T::constant(c) / t,
                Op::PowI(n) => t = pow_i(t, n),
                Op::PowC(c) => t = pow_c(t, c),
                Op::RPowC(b, ln_b) => {
                    let f = b.powf(t.value());
                    let g1 = ln_b * f;
                    t = t.chain(f, g1, ln_b * g1);
                }
                Op::Func(f) => t = func(t, f),
            }
        }
        t
    }
}

fn pow_i<T: Num>(t: T, n: i32) -> T {
    let v = t.value();
    let f = v.powi(n);
    if T::ORDER == 0 || n == 0 {
        return t.chain(f, 0.0, 0.0);
    }
    if n == 1 {
        return t.chain(f, 1.0, 0.0);
    }
    let (p1, p2) = if n >= 2 {
        // u^(n-2) first keeps u = 0 exact.
        let p2 = v.powi(n - 2);
        (p2 * v, p2)
    } else {
        // Dividing by u yields the right infinities at u = 0.
        let p1 = f / v;
        (p1, p1 / v)
    };
    let nf = f64::from(n);
    t.chain(f, nf * p1, nf * (nf - 1.0) * p2)
}

fn pow_c<T: Num>(t: T, c: f64) -> T {
    let v = t.value();
    let f = v.powf(c);
    if T::ORDER == 0 {
        return t.chain(f, 0.0, 0.0);
    }
    let (p1, p2) = if v != 0.0 && f.is_finite() {
        let p1 = f / v;
        (p1, p1 / v)
    } else {
        (v.powf(c - 1.0), v.powf(c - 2.0))
    };
    t.chain(f, c * p1, c * (c - 1.0) * p2)
}

/// `f(t)` by the chain rule, with `f` and its derivatives at `t`'s value
/// (only the value for plain numbers).
fn func<T: Num>(t: T, f: Func) -> T {
    let x = t.value();
    if T::ORDER == 0 {
        return t.chain(func_value(f, x), 0.0, 0.0);
    }
    let (g, g1, g2) = match f {
        Func::Sin => {
            let (s, c) = x.sin_cos();
            (s, c, -s)
        }
        Func::Cos => {
            let (s, c) = x.sin_cos();
            (c, -s, -c)
        }
        Func::Tan => {
            let v = x.tan();
            let g1 = 1.0 + v * v;
            (v, g1, 2.0 * v * g1)
        }
        Func::Exp => {
            let e = x.exp();
            (e, e, e)
        }
        Func::Ln => {
            let r = 1.0 / x;
            (x.ln(), r, -r * r)
        }
        Func::Sqrt => {
            let s = x.sqrt();
            let g1 = 0.5 / s;
            (s, g1, -0.5 * g1 / x)
        }
        Func::Tanh => {
            let v = x.tanh();
            let g1 = 1.0 - v * v;
            (v, g1, -2.0 * v * g1)
        }
        Func::Sinh => (x.sinh(), x.cosh(), x.sinh()),
        Func::Cosh => (x.cosh(), x.sinh(), x.cosh()),
        Func::Atan => {
            let r = 1.0 / (1.0 + x * x);
            (x.atan(), r, -2.0 * x * r * r)
        }
        Func::Asin | Func::Acos => {
            // (1 - x^2) factored for accuracy near |x| = 1.
            let w = (1.0 - x) * (1.0 + x);
            let r = 1.0 / w.sqrt();
            let (g1, g2) = (r, x * r / w);
            if f == Func::Asin {
                (x.asin(), g1, g2)
            } else {
                (x.acos(), -g1, -g2)
            }
        }
        Func::Abs => {
            let s = if x > 0.0 {
                1.0
            } else if x < 0.0 {
                -1.0
            } else {
                0.0
            };
            (x.abs(), s, 0.0)
        }
    };
    t.chain(g, g1, g2)
}

/// `f(x)` alone, with the same `f64` operations as [`func`]'s value.
fn func_value(f: Func, x: f64) -> f64 {
    match f {
        Func::Sin => x.sin(),
        Func::Cos => x.cos(),
        Func::Tan => x.tan(),
        Func::Exp => x.exp(),
        Func::Ln => x.ln(),
        Func::Sqrt => x.sqrt(),
        Func::Tanh => x.tanh(),
        Func::Sinh => x.sinh(),
        Func::Cosh => x.cosh(),
        Func::Atan => x.atan(),
        Func::Asin => x.asin(),
        Func::Acos => x.acos(),
        Func::Abs => x.abs(),
    }
}

/// Evaluates a folded constant subexpression.
fn constant_of(ir: Ir) -> f64 {
    let mut ops = Vec::new();
    emit(&ir, &mut ops);
    let tape = Tape {
        ops: ops.into_boxed_slice(),
        source: String::new(),
        canonical: String::new(),
        uses: Vec::new(),
        need: ir.need(),
    };
    tape.eval::<f64>(&[])
}

fn not_finite(node: &Node, c: f64) -> ExprError {
    ExprError::new(
        format!(
            "the constant '{}' evaluates to {c}, which is not a finite number",
            node.canonical()
        ),
        node.start,
        node.end - node.start,
    )
}

/// The tree with constant subexpressions folded and the power rewrites of the
/// language applied (`u^n` integer: powi; `u^0.5`: sqrt; `e^u`: exp; a
/// constant base: `b^u`).
fn fold(node: &Node, vars: usize, params: &[f64]) -> Result<Ir, ExprError> {
    let ir = match &node.kind {
        Kind::Num(v) => Ir::Const(*v),
        Kind::Pi => Ir::Const(PI),
        Kind::E => Ir::Const(E),
        // Outside a scope there are no variables; `parse_in` with a scope
        // never yields `x`.
        Kind::X => unreachable!("the one-variable `x` in a scoped expression"),
        Kind::Var(i, _) if *i < vars => Ir::Var(*i as u16),
        Kind::Var(i, _) => Ir::Const(params[*i - vars]),
        Kind::Neg(a) => match fold(a, vars, params)? {
            Ir::Const(c) => Ir::Const(-c),
            a => Ir::Un(Op::Neg, Box::new(a)),
        },
        Kind::Call(f, a) => {
            let a = fold(a, vars, params)?;
            match a.as_const() {
                Some(c) => Ir::Const(func_value(*f, c)),
                None => Ir::Un(Op::Func(*f), Box::new(a)),
            }
        }
        Kind::Bin(op, l, r) => {
            let (a, b) = (fold(l, vars, params)?, fold(r, vars, params)?);
            if *op == BinOp::Pow {
                power(a, b)
            } else {
                match (a.as_const(), b.as_const()) {
                    (Some(_), Some(_)) => Ir::Const(constant_of(bin(*op, a, b))),
                    (None, Some(c)) => match op {
                        BinOp::Add => Ir::Un(Op::AddC(c), Box::new(a)),
                        BinOp::Sub => Ir::Un(Op::AddC(-c), Box::new(a)),
                        BinOp::Mul => Ir::Un(Op::MulC(c), Box::new(a)),
                        BinOp::Div => Ir::Un(Op::DivC(c), Box::new(a)),
                        BinOp::Pow => unreachable!(),
                    },
                    (Some(c), None) => match op {
                        BinOp::Add => Ir::Un(Op::AddC(c), Box::new(b)),
                        BinOp::Sub => Ir::Un(Op::RSubC(c), Box::new(b)),
                        BinOp::Mul => Ir::Un(Op::MulC(c), Box::new(b)),
                        BinOp::Div => Ir::Un(Op::RDivC(c), Box::new(b)),
                        BinOp::Pow => unreachable!(),
                    },
                    (None, None) => bin(*op, a, b),
                }
            }
        }
    };
    if let Ir::Const(c) = ir {
        if !c.is_finite() {
            return Err(not_finite(node, c));
        }
    }
    Ok(ir)
}

fn power(a: Ir, b: Ir) -> Ir {
    match (a.as_const(), b.as_const()) {
        (Some(_), Some(_)) => Ir::Const(constant_of(power_ir(a, b))),
        _ => power_ir(a, b),
    }
}

fn power_ir(a: Ir, b: Ir) -> Ir {
    match (a.as_const(), b.as_const()) {
        (_, Some(c)) if c == c.trunc() && c.abs() <= 64.0 => {
            Ir::Un(Op::PowI(c as i32), Box::new(a))
        }
        (_, Some(0.5)) => Ir::Un(Op::Func(Func::Sqrt), Box::new(a)),
        (_, Some(c)) => Ir::Un(Op::PowC(c), Box::new(a)),
        (Some(base), None) if base == E => Ir::Un(Op::Func(Func::Exp), Box::new(b)),
        (Some(base), None) => Ir::Un(Op::RPowC(base, base.ln()), Box::new(b)),
        (None, None) => bin(BinOp::Pow, a, b),
    }
}

/// Postfix code, the deeper operand of a binary node first.
fn emit(ir: &Ir, out: &mut Vec<Op>) {
    match ir {
        Ir::Const(c) => out.push(Op::Const(*c)),
        Ir::Var(i) => out.push(Op::Var(*i)),
        Ir::Un(op, a) => {
            emit(a, out);
            out.push(*op);
        }
        Ir::Bin(op, a, b, _) => {
            let swap = b.need() > a.need();
            if swap {
                emit(b, out);
                emit(a, out);
            } else {
                emit(a, out);
                emit(b, out);
            }
            out.push(match (op, swap) {
                (BinOp::Add, _) => Op::Add,
                (BinOp::Mul, _) => Op::Mul,
                (BinOp::Sub, false) => Op::Sub,
                (BinOp::Sub, true) => Op::RSub,
                (BinOp::Div, false) => Op::Div,
                (BinOp::Div, true) => Op::RDiv,
                (BinOp::Pow, false) => Op::Pow,
                (BinOp::Pow, true) => Op::RPow,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::ad::Jet;

    fn tape(src: &str) -> Tape {
        Tape::parse(src, &["cA", "cB", "u", "k1"], 3, &[50.0]).unwrap()
    }

    #[test]
    fn values_and_derivatives_of_the_reactor_are_exact() {
        let t = tape("-k1*cA - 100*cA^2 + (1 - cA)*u");
        let (ca, cb, u) = (0.3, 0.1, 19.6);
        let want = -50.0 * ca - 100.0 * ca * ca + (1.0 - ca) * u;
        let v = t.eval::<f64>(&[ca, cb, u]);
        assert!((v - want).abs() < 1e-13);
        let j = t.eval(&[Jet::<3>::var(ca, 0), Jet::var(cb, 1), Jet::var(u, 2)]);
        assert_eq!(j.v.to_bits(), v.to_bits());
        assert!((j.g[0] - (-50.0 - 200.0 * ca - u)).abs() < 1e-12);
        assert_eq!(j.g[1], 0.0);
        assert!((j.g[2] - (1.0 - ca)).abs() < 1e-15);
        assert!((j.h[0][0] + 200.0).abs() < 1e-12);
        assert!((j.h[0][2] + 1.0).abs() < 1e-15 && j.h[2][0] == j.h[0][2]);
        assert!(t.uses(0) && !t.uses(1) && t.uses(2));
        assert_eq!(t.canonical(), "-k1*cA - 100*cA^2 + (1 - cA)*u");
    }

    #[test]
    fn unknown_names_are_suggested_from_the_scope() {
        let e = Tape::parse("cA + cC", &["cA", "cB", "u"], 3, &[]).unwrap_err();
        assert!(e.message.contains("unknown name 'cC'"), "{}", e.message);
        assert!(e.message.contains("did you mean 'cA'") || e.message.contains("'cB'"));
        let e = Tape::parse("x + u", &["theta", "omega", "u"], 3, &[]).unwrap_err();
        assert!(e.message.contains("'x'"), "{}", e.message);
        assert!(e.message.contains("theta"), "{}", e.message);
    }

    #[test]
    fn constants_fold_and_bad_constants_are_errors() {
        let t = tape("k1/2*u");
        assert_eq!(t.ops.len(), 2);
        assert!(Tape::parse("ln(-k1)*u", &["u", "k1"], 1, &[1.0]).is_err());
    }
}
