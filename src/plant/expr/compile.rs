//! Syntax tree -> tape: constant folding, exact rewrites, stack-depth-aware
//! operand ordering.
//!
//! Every rewrite here is exact in `f64` (it yields the same bits as the
//! unrewritten form, up to the sign of a zero), except `u^0.5 -> sqrt(u)` and
//! `e^u -> exp(u)`, which are more accurate than the `powf` they replace.

use std::f64::consts::{E, PI};

use super::parse::{BinOp, Kind, Node};
use super::tape::{run, Op};
use super::ExprError;

/// Largest evaluation stack a tape may need. Operand ordering keeps the need
/// at most `log2(leaves) + 1`, so this is reached by no expression that fits
/// in memory; the check is a guard, not a practical limit.
pub(super) const MAX_STACK: usize = 64;

pub(super) struct Compiled {
    pub(super) tape: Vec<Op>,
    pub(super) labels: Vec<Option<Box<str>>>,
    pub(super) need: usize,
    pub(super) affine: Option<(f64, f64)>,
}

/// Folded intermediate form. `need` is the Sethi–Ullman number: the stack
/// slots needed when the deeper operand of each binary node goes first.
struct Ir {
    kind: IrKind,
    need: usize,
    label: Option<Box<str>>,
}

enum IrKind {
    Const(f64),
    Leaf(f64, f64),
    Un(Op, Box<Ir>),
    Bin(Op, Box<Ir>, Box<Ir>),
}

/// -0.0 is the exact additive identity (`v + -0.0 == v` even for `v = -0.0`).
fn is_neg_zero(c: f64) -> bool {
    c == 0.0 && c.is_sign_negative()
}

impl Ir {
    fn cst(c: f64) -> Ir {
        Ir {
            kind: IrKind::Const(c),
            need: 1,
            label: None,
        }
    }

    fn leaf(m: f64, c: f64) -> Ir {
        Ir {
            kind: IrKind::Leaf(m, c),
            need: 1,
            label: None,
        }
    }

    fn un(op: Op, a: Ir) -> Ir {
        Ir {
            need: a.need,
            kind: IrKind::Un(op, Box::new(a)),
            label: None,
        }
    }

    fn bin(op: Op, a: Ir, b: Ir) -> Ir {
        // A leaf operand is fused into the instruction (see `emit`).
        let need = if fusable(op) && b.is_leaf() {
            a.need
        } else if fusable(op) && a.is_leaf() {
            b.need
        } else if a.need == b.need {
            a.need + 1
        } else {
            a.need.max(b.need)
        };
        Ir {
            kind: IrKind::Bin(op, Box::new(a), Box::new(b)),
            need,
            label: None,
        }
    }

    fn is_leaf(&self) -> bool {
        matches!(self.kind, IrKind::Leaf(..))
    }

    fn as_const(&self) -> Option<f64> {
        match self.kind {
            IrKind::Const(c) => Some(c),
            _ => None,
        }
    }

    /// Names the step for `check_on` messages, unless the rewrite returned an
    /// operand that already has its own name (e.g. `sin(x)^1`).
    fn labelled(mut self, node: &Node) -> Ir {
        if self.label.is_none() && matches!(self.kind, IrKind::Un(..) | IrKind::Bin(..)) {
            self.label = Some(node.canonical().into_boxed_str());
        }
        self
    }
}

/// Evaluates a single step on constants with the very code the tape runs,
/// so that folding cannot disagree with evaluation.
fn apply_const(ops: &[Op]) -> f64 {
    run::<f64, 4>(ops, 0.0, |_, _, _, _| {})
}

pub(super) fn compile(root: &Node) -> Result<Compiled, ExprError> {
    let ir = fold(root)?;
    if let Some(c) = ir.as_const() {
        check_finite(c, root)?;
    }
    if ir.need > MAX_STACK {
        return Err(ExprError::new(
            format!("expression needs an evaluation stack deeper than {MAX_STACK}; simplify it"),
            root.start,
            root.end - root.start,
        ));
    }
    let need = ir.need;
    let affine = affine(&ir).map(|(a, b)| (a + 0.0, b + 0.0));
    let mut tape = Vec::new();
    let mut labels = Vec::new();
    emit(ir, &mut tape, &mut labels);
    Ok(Compiled {
        tape,
        labels,
        need,
        affine,
    })
}

fn check_finite(c: f64, node: &Node) -> Result<(), ExprError> {
    if c.is_finite() {
        return Ok(());
    }
    Err(ExprError::new(
        format!(
            "the constant '{}' evaluates to {c}, which is not a finite number",
            node.canonical()
        ),
        node.start,
        node.end - node.start,
    ))
}

fn fold(node: &Node) -> Result<Ir, ExprError> {
    Ok(match &node.kind {
        Kind::Num(v) => Ir::cst(*v),
        Kind::Pi => Ir::cst(PI),
        Kind::E => Ir::cst(E),
        Kind::X => Ir::leaf(1.0, -0.0),
        // The one-variable language has no other names (the parser gives
        // `Var` only within a scope, compiled by `program`).
        Kind::Var(_, name) => {
            return Err(ExprError::new(
                format!("unknown name '{name}'"),
                node.start,
                node.end - node.start,
            ))
        }
        Kind::Neg(a) => neg(fold(a)?),
        Kind::Call(f, a) => {
            let op = func_op(*f);
            let a = fold(a)?;
            match a.as_const() {
                Some(c) => Ir::cst(apply_const(&[Op::Const(c), op])),
                None => Ir::un(op, a).labelled(node),
            }
        }
        Kind::Bin(op, l, r) => {
            let (a, b) = (fold(l)?, fold(r)?);
            match (a.as_const(), b.as_const()) {
                // Fold through the same rewrites as x-dependent operands get,
                // so that `2^2` and `x^2` at 2 agree (both multiply) and so
                // do `e^pi` and `e^x` at pi (both exp).
                (Some(_), Some(_)) => Ir::cst(eval_const(binary(*op, a, b, node))),
                (ca, cb) => {
                    // A constant meeting an x-dependent operand is final: a
                    // non-finite one would poison every evaluation.
                    if let Some(c) = ca {
                        check_finite(c, l)?;
                    }
                    if let Some(c) = cb {
                        check_finite(c, r)?;
                    }
                    binary(*op, a, b, node)
                }
            }
        }
    })
}

/// Value of an x-free folded form.
fn eval_const(ir: Ir) -> f64 {
    let mut tape = Vec::new();
    emit(ir, &mut tape, &mut Vec::new());
    run::<f64, MAX_STACK>(&tape, 0.0, |_, _, _, _| {})
}

fn func_op(f: super::parse::Func) -> Op {
    use super::parse::Func;
    match f {
        Func::Sin => Op::Sin,
        Func::Cos => Op::Cos,
        Func::Tan => Op::Tan,
        Func::Exp => Op::Exp,
        Func::Ln => Op::Ln,
        Func::Sqrt => Op::Sqrt,
        Func::Tanh => Op::Tanh,
        Func::Sinh => Op::Sinh,
        Func::Cosh => Op::Cosh,
        Func::Atan => Op::Atan,
        Func::Asin => Op::Asin,
        Func::Acos => Op::Acos,
        Func::Abs => Op::Abs,
    }
}

/// `a op b` with at most one constant side.
fn binary(op: BinOp, a: Ir, b: Ir, node: &Node) -> Ir {
    let (ca, cb) = (a.as_const(), b.as_const());
    match op {
        BinOp::Add => match (ca, cb) {
            (Some(c), _) => add_const(b, c),
            (_, Some(c)) => add_const(a, c),
            _ => Ir::bin(Op::Add, a, b),
        },
        // u - c == u + (-c) exactly: IEEE subtraction is addition of the negation.
        BinOp::Sub => match (ca, cb) {
            (_, Some(c)) => add_const(a, -c),
            (Some(c), _) => Ir::un(Op::RSubC(c), b),
            _ => Ir::bin(Op::Sub, a, b),
        },
        BinOp::Mul => match (ca, cb) {
            (Some(c), _) => mul_const(b, c),
            (_, Some(c)) => mul_const(a, c),
            _ => Ir::bin(Op::Mul, a, b),
        },
        BinOp::Div => match (ca, cb) {
            (_, Some(c)) => div_const(a, c),
            (Some(c), _) => Ir::un(Op::RDivC(c), b).labelled(node),
            _ => Ir::bin(Op::Div, a, b).labelled(node),
        },
        BinOp::Pow => match (ca, cb) {
            (Some(c), _) if c == E => Ir::un(Op::Exp, b).labelled(node),
            (_, Some(c)) => pow_const(a, c).labelled(node),
            (Some(c), _) => Ir::un(Op::RPowC(c, c.ln()), b).labelled(node),
            _ => Ir::bin(Op::Pow, a, b).labelled(node),
        },
    }
}

fn neg(a: Ir) -> Ir {
    match a.kind {
        IrKind::Const(c) => Ir::cst(-c),
        // -(m x + c) == (-m) x + (-c): rounding to nearest is symmetric.
        IrKind::Leaf(m, c) => Ir::leaf(-m, if is_neg_zero(c) { c } else { -c }),
        IrKind::Un(Op::Neg, inner) => *inner,
        IrKind::Un(Op::MulC(m), inner) => Ir::un(Op::MulC(-m), *inner),
        kind => Ir::un(Op::Neg, Ir { kind, ..a }),
    }
}

fn add_const(a: Ir, c: f64) -> Ir {
    if is_neg_zero(c) {
        return a;
    }
    match a.kind {
        IrKind::Leaf(m, z) if is_neg_zero(z) => Ir::leaf(m, c),
        IrKind::Un(Op::MulC(m), inner) => Ir::un(Op::MulAddC(m, c), *inner),
        kind => Ir::un(Op::AddC(c), Ir { kind, ..a }),
    }
}

fn mul_const(a: Ir, k: f64) -> Ir {
    if k == 1.0 {
        return a;
    }
    if k == -1.0 {
        return neg(a);
    }
    match a.kind {
        IrKind::Leaf(m, z) if m == 1.0 && is_neg_zero(z) => Ir::leaf(k, z),
        IrKind::Un(Op::Neg, inner) => Ir::un(Op::MulC(-k), *inner),
        kind => Ir::un(Op::MulC(k), Ir { kind, ..a }),
    }
}

fn div_const(a: Ir, c: f64) -> Ir {
    if c == 1.0 {
        return a;
    }
    // Dividing by a power of two equals multiplying by its exact reciprocal.
    let r = 1.0 / c;
    let mantissa = c.to_bits() & ((1u64 << 52) - 1);
    if c.is_normal() && r.is_normal() && mantissa == 0 {
        return mul_const(a, r);
    }
    Ir::un(Op::DivC(c), a)
}

fn pow_const(a: Ir, c: f64) -> Ir {
    if c == 0.0 {
        // powf and powi give 1 for every base, NaN included.
        return Ir::cst(1.0);
    }
    if c == 1.0 {
        return a;
    }
    if c == 0.5 {
        return Ir::un(Op::Sqrt, a);
    }
    if c.fract() == 0.0 && c.abs() <= f64::from(i32::MAX) {
        #[allow(clippy::cast_possible_truncation)] // integral and in range, checked above
        let n = c as i32;
        return match n {
            2 => Ir::un(Op::Square, a),
            3 => Ir::un(Op::Cube, a),
            // powi(u, -1) is 1/u.
            -1 => Ir::un(Op::RDivC(1.0), a),
            _ => Ir::un(Op::PowI(n), a),
        };
    }
    Ir::un(Op::PowC(c), a)
}

/// Binary operations that have a leaf-operand form.
fn fusable(op: Op) -> bool {
    matches!(op, Op::Add | Op::Sub | Op::Mul | Op::Div)
}

/// The fused instruction for `t op leaf` (or `leaf op t` when `leaf_left`).
fn fused(op: Op, m: f64, c: f64, leaf_left: bool) -> Op {
    match (op, leaf_left) {
        // Add and Mul commute exactly.
        (Op::Add, _) => Op::AddX(m, c),
        (Op::Mul, _) => Op::MulX(m, c),
        (Op::Sub, false) => Op::SubX(m, c),
        (Op::Sub, true) => Op::RSubX(m, c),
        (Op::Div, false) => Op::DivX(m, c),
        (Op::Div, true) => Op::RDivX(m, c),
        _ => unreachable!("not fusable: {op:?}"),
    }
}

/// Operands of a binary node go deeper-first (Sethi–Ullman), with the
/// reversed instruction when that swaps them; a leaf operand is fused.
fn emit(ir: Ir, tape: &mut Vec<Op>, labels: &mut Vec<Option<Box<str>>>) {
    let op = match ir.kind {
        IrKind::Const(c) => Op::Const(c),
        IrKind::Leaf(m, c) => Op::Leaf(m, c),
        IrKind::Un(op, a) => {
            emit(*a, tape, labels);
            op
        }
        IrKind::Bin(op, a, b) if fusable(op) && (a.is_leaf() || b.is_leaf()) => {
            let (other, leaf, leaf_left) = match b.kind {
                IrKind::Leaf(m, c) => (*a, (m, c), false),
                _ => match a.kind {
                    IrKind::Leaf(m, c) => (*b, (m, c), true),
                    _ => unreachable!(),
                },
            };
            emit(other, tape, labels);
            fused(op, leaf.0, leaf.1, leaf_left)
        }
        IrKind::Bin(op, a, b) => {
            if b.need > a.need {
                emit(*b, tape, labels);
                emit(*a, tape, labels);
                match op {
                    Op::Sub => Op::RSub,
                    Op::Div => Op::RDiv,
                    Op::Pow => Op::RPow,
                    // Add and Mul commute exactly.
                    other => other,
                }
            } else {
                emit(*a, tape, labels);
                emit(*b, tape, labels);
                op
            }
        }
    };
    tape.push(op);
    labels.push(ir.label);
}

/// `(slope, offset)` if the folded form is structurally affine in x.
fn affine(ir: &Ir) -> Option<(f64, f64)> {
    Some(match &ir.kind {
        IrKind::Const(c) => (0.0, *c),
        IrKind::Leaf(m, c) => (*m, *c),
        IrKind::Un(op, a) => {
            let (s, o) = affine(a)?;
            match *op {
                Op::Neg => (-s, -o),
                Op::AddC(c) => (s, o + c),
                Op::MulC(m) => (m * s, m * o),
                Op::MulAddC(m, c) => (m * s, m * o + c),
                Op::RSubC(c) => (-s, c - o),
                Op::DivC(c) => (s / c, o / c),
                _ => return None,
            }
        }
        IrKind::Bin(op, a, b) => {
            let ((sa, oa), (sb, ob)) = (affine(a)?, affine(b)?);
            match op {
                Op::Add => (sa + sb, oa + ob),
                Op::Sub => (sa - sb, oa - ob),
                Op::Mul if sa == 0.0 => (oa * sb, oa * ob),
                Op::Mul if sb == 0.0 => (sa * ob, oa * ob),
                Op::Div if sb == 0.0 && ob != 0.0 => (sa / ob, oa / ob),
                _ => return None,
            }
        }
    })
}
