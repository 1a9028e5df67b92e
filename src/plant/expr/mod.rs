//! User-supplied scalar plant expressions `f0(x)`.
//!
//! [`Expr::parse`] turns text such as `0.9*x + 0.2*sin(x)` into a compact
//! postfix tape. [`Expr::eval`] evaluates `f0(x)`; [`Expr::eval_derivs`]
//! evaluates `(f0, f0', f0'')` exactly (forward-mode automatic
//! differentiation of second order, never finite differences). Neither
//! allocates, and an [`Expr`] is `Send + Sync + Clone`, so one parsed plant can
//! be shared by many simulation threads.
//!
//! # Language
//!
//! * Numbers: `2`, `0.5`, `.5`, `2.`, `1e-3`, `2.5E+2`. A literal must be a
//!   finite `f64`.
//! * The variable `x`; the constants `pi` and `e`. Names are case-sensitive.
//! * Binary `+ - * / ^`, unary `-` and `+`, parentheses. `^` is
//!   right-associative and binds tighter than unary minus: `2^3^2 = 2^9`,
//!   `-x^2 = -(x^2)`; its exponent may carry a sign: `2^-x`. Implicit
//!   multiplication (`2x`) is rejected with a hint (`write 2*x`).
//! * One-argument functions: `sin cos tan exp ln sqrt tanh sinh cosh atan asin
//!   acos abs`, plus `log`, which is the natural logarithm (an alias of `ln`).
//!
//! # Semantics and domains
//!
//! * Subexpressions without `x` are folded to one constant when parsed, so
//!   `sin(3*pi/4*x)` costs one multiply and one `sin_cos` per derivative call.
//!   A folded constant that is not finite (`ln(-1)`, `1/0`) is a parse error.
//! * `u^n` with a constant integer `n` is repeated multiplication (`powi`;
//!   `u^2` is `u*u`), valid for every `u` including negative ones, and so are
//!   its derivatives `n u^(n-1)`, `n (n-1) u^(n-2)` (infinite at `u = 0` when
//!   `n < 0`). `u^0.5` is `sqrt(u)`.
//! * `u^c` with any other constant `c` is `powf`; its derivatives are valid for
//!   `u > 0`. `c^u` with a constant base needs `c > 0`; `e^u` is `exp(u)`.
//! * `u^v` with both sides depending on `x` is `powf` in value and
//!   `exp(v ln u)` in its derivatives, which therefore need `u > 0`.
//! * `abs` is not differentiable at 0; its derivative there is taken as 0.
//! * Outside a function's domain the result is NaN or infinite, as `f64`
//!   gives it; [`Expr::check_on`] looks for such points over an interval.
//!
//! # Example
//!
//! ```
//! use mpclab::plant::Expr;
//!
//! let f = Expr::parse("sqrt(2)*sin(x + pi/4) + x/2 - 1").unwrap();
//! let (f0, d1, d2) = f.eval_derivs(0.3);
//! assert!((d1 - (2f64.sqrt() * (0.3 + std::f64::consts::FRAC_PI_4).cos() + 0.5)).abs() < 1e-15);
//! assert!(f.check_on(-3.0, 3.0).is_ok()); // no singular or non-smooth point found
//! let err = Expr::parse("sin(3x)").unwrap_err();
//! assert!(err.render("sin(3x)").contains('^'));
//! # let _ = (f0, d2);
//! ```

mod check;
mod compile;
mod parse;
mod print;
pub mod program;
mod tape;
#[cfg(test)]
mod tests;

use std::fmt;

pub use check::DomainIssue;
pub(crate) use parse::suggest;

/// Whether `name` is a function of the expression language (`sin`, `log`, ...).
pub(crate) fn is_function_name(name: &str) -> bool {
    parse::is_function(name)
}
use tape::{run, Jet, Op};

/// A parsed and compiled expression `f0(x)`.
#[derive(Clone, Debug)]
pub struct Expr {
    source: String,
    canonical: String,
    tape: Box<[Op]>,
    /// Canonical text of the subexpression each tape step computes, kept only
    /// for steps that can fail (divisions, powers, functions), so that
    /// [`Expr::check_on`] can name the culprit.
    labels: Box<[Option<Box<str>>]>,
    /// Evaluation-stack depth the tape needs; selects the smallest fixed stack.
    need: usize,
    affine: Option<(f64, f64)>,
}

impl Expr {
    /// Parses and compiles `src`; errors carry a byte span into `src`.
    pub fn parse(src: &str) -> Result<Expr, ExprError> {
        let ast = parse::parse(src)?;
        let compiled = compile::compile(&ast)?;
        Ok(Expr {
            source: src.trim().to_owned(),
            canonical: ast.canonical(),
            tape: compiled.tape.into_boxed_slice(),
            labels: compiled.labels.into_boxed_slice(),
            need: compiled.need,
            affine: compiled.affine,
        })
    }

    /// The text as given to [`Expr::parse`], trimmed.
    pub fn source(&self) -> &str {
        &self.source
    }

    /// A normalised printing (minimal parentheses, `log` written `ln`, numbers
    /// in shortest round-trip form), stable across whitespace and redundant
    /// parentheses; parsing it gives back the same function bit for bit.
    pub fn canonical(&self) -> String {
        self.canonical.clone()
    }

    /// `f0(x)`. Allocation-free.
    // Always inlined: out of line, the three-f64 result of `eval_derivs`
    // travels through memory, and callers' 16-byte reloads of it stalled on
    // store forwarding (measured: 2.4 ns -> 11 ns for `2*x`).
    #[inline(always)]
    pub fn eval(&self, x: f64) -> f64 {
        if self.need <= SMALL_STACK {
            run_small::<f64>(&self.tape, x)
        } else {
            run_large::<f64>(&self.tape, x)
        }
    }

    /// `(f0(x), f0'(x), f0''(x))`, exact up to rounding. Allocation-free; the
    /// value equals [`Expr::eval`] bit for bit.
    #[inline(always)]
    pub fn eval_derivs(&self, x: f64) -> (f64, f64, f64) {
        let j: Jet = if self.need <= SMALL_STACK {
            run_small::<Jet>(&self.tape, x)
        } else {
            run_large::<Jet>(&self.tape, x)
        };
        (j.v, j.d1, j.d2)
    }

    /// `Some((slope, offset))` when `f0(x) = slope*x + offset` for all `x`,
    /// as recognised from the structure (e.g. `(x+1)*2` gives `(2, 2)`);
    /// `None` otherwise (`x*x`, `sin(x)`, `x/x`).
    pub fn is_linear_affine(&self) -> Option<(f64, f64)> {
        self.affine
    }

    /// Looks for points in `[lo, hi]` where `f0` is not twice differentiable:
    /// a non-finite value or derivative (division by zero, `ln` or `sqrt` of a
    /// negative number, overflow), a denominator or `ln`/`sqrt` argument that
    /// crosses or touches zero, a `tan` pole, an `asin`/`acos` argument leaving
    /// `[-1, 1]`, or an `abs` whose argument changes sign.
    ///
    /// This is a sampling check: it evaluates 2001 evenly spaced points (and
    /// `x = 0` when inside), refines sign changes by bisection and near-zero
    /// minima by a local search, and reports the leftmost finding. It can miss
    /// a singularity that lies between samples without making any sampled
    /// quantity change sign, and it is conservative at touch points
    /// (`sqrt(x^4)` is flagged at 0 although it equals `x^2`).
    pub fn check_on(&self, lo: f64, hi: f64) -> Result<(), DomainIssue> {
        check::check_on(self, lo, hi)
    }
}

/// Stack slots of the inlined fast path; a tape needing more than this has at
/// least 2^SMALL_STACK leaves, as operands are ordered deeper-first. (8 was
/// measured slightly slower: the stack is zeroed on every call.)
const SMALL_STACK: usize = 4;

#[inline(always)]
fn run_small<T: tape::Scalar>(tape: &[Op], x: f64) -> T {
    run::<T, SMALL_STACK>(tape, x, |_, _, _, _| {})
}

/// The rare path for very large expressions, kept out of line so that the
/// fast path stays small enough to inline and to keep its values in registers.
#[cold]
#[inline(never)]
fn run_large<T: tape::Scalar>(tape: &[Op], x: f64) -> T {
    run::<T, { compile::MAX_STACK }>(tape, x, |_, _, _, _| {})
}

impl fmt::Display for Expr {
    /// Writes [`Expr::canonical`].
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.canonical)
    }
}

impl std::str::FromStr for Expr {
    type Err = ExprError;

    /// Same as [`Expr::parse`].
    fn from_str(s: &str) -> Result<Expr, ExprError> {
        Expr::parse(s)
    }
}

/// A parse error, with the offending span as byte offsets into the string
/// that was given to [`Expr::parse`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ExprError {
    /// What is wrong, phrased for the user, often with a fix.
    pub message: String,
    /// Byte offset of the offending span (the input length when the problem
    /// is a missing end).
    pub position: usize,
    /// Byte length of the offending span (0 for a missing end).
    pub len: usize,
}

impl ExprError {
    pub(crate) fn new(message: impl Into<String>, position: usize, len: usize) -> ExprError {
        ExprError {
            message: message.into(),
            position,
            len,
        }
    }

    /// Three lines for the user: the message, the expression indented by four
    /// spaces, and a caret line `    ^^^` under the offending span.
    pub fn render(&self, src: &str) -> String {
        // Control characters (tabs, newlines) would break the column alignment.
        let line: String = src
            .chars()
            .map(|c| if c.is_control() { ' ' } else { c })
            .collect();
        let end = self.position.saturating_add(self.len);
        let col = src
            .char_indices()
            .take_while(|&(i, _)| i < self.position)
            .count();
        let width = src
            .char_indices()
            .filter(|&(i, _)| i >= self.position && i < end)
            .count()
            .max(1);
        format!(
            "{}\n    {}\n    {}{}",
            self.message,
            line,
            " ".repeat(col),
            "^".repeat(width)
        )
    }
}

impl fmt::Display for ExprError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} (at byte {})", self.message, self.position)
    }
}

impl std::error::Error for ExprError {}
