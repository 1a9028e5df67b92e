//! Sampling check for points where `f0` is undefined or not twice
//! differentiable.

use std::fmt;

use super::compile::MAX_STACK;
use super::print::format_number;
use super::tape::{run, Jet, Op};
use super::Expr;

/// A point where `f0` is undefined or not twice differentiable, found by
/// [`Expr::check_on`].
#[derive(Clone, Debug, PartialEq)]
pub struct DomainIssue {
    /// Where (approximately, for points located by refinement).
    pub x: f64,
    /// What goes wrong there, naming the subexpression responsible.
    pub what: String,
}

impl fmt::Display for DomainIssue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "at x ≈ {}: {}", short(self.x), self.what)
    }
}

impl std::error::Error for DomainIssue {}

/// Evenly spaced samples over the interval.
const SAMPLES: usize = 2001;

/// `x` rounded to 7 significant digits, printed briefly.
fn short(x: f64) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    let r: f64 = format!("{x:.6e}").parse().unwrap_or(x);
    format_number(r)
}

/// What a step's critical quantity means; the step is fine while it stays
/// away from zero (and, except for `Abs`, on one side of it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Site {
    /// A denominator, or the base of a negative integer power.
    Denominator,
    Ln,
    Sqrt,
    Abs,
    /// The cosine of tan's argument.
    Tan,
    /// `1 - u^2` for asin and acos.
    Arc,
    /// The base of a non-integer power; `touch_ok` when the power is still
    /// twice differentiable where the base merely touches 0 (exponent >= 2).
    Base {
        touch_ok: bool,
    },
}

impl Site {
    fn of(op: Op) -> Option<Site> {
        Some(match op {
            Op::Div | Op::RDiv | Op::RDivC(_) | Op::DivX(..) | Op::RDivX(..) => Site::Denominator,
            Op::PowI(n) if n < 0 => Site::Denominator,
            Op::Pow | Op::RPow => Site::Base { touch_ok: false },
            Op::PowC(c) => Site::Base { touch_ok: c >= 2.0 },
            Op::Ln => Site::Ln,
            Op::Sqrt => Site::Sqrt,
            Op::Abs => Site::Abs,
            Op::Tan => Site::Tan,
            Op::Asin | Op::Acos => Site::Arc,
            _ => return None,
        })
    }

    /// The critical quantity from the step's inputs (`t`: running value,
    /// `s`: popped operand of a binary step).
    fn value(op: Op, t: f64, s: f64, x: f64) -> f64 {
        match op {
            Op::DivX(m, c) => m * x + c,
            // Div: s / t; RDiv: t / s; Pow: s ^ t; RPow: t ^ s.
            Op::Div | Op::RPow => t,
            Op::RDiv | Op::Pow => s,
            Op::Tan => t.cos(),
            Op::Asin | Op::Acos => (1.0 - t) * (1.0 + t),
            _ => t,
        }
    }

    fn touch_matters(self) -> bool {
        !matches!(self, Site::Abs | Site::Base { touch_ok: true })
    }

    fn crossing(self, label: &str) -> String {
        match self {
            Site::Denominator => {
                format!("division by zero in '{label}': the denominator changes sign here")
            }
            Site::Ln => format!(
                "'{label}': the argument of ln changes sign here (ln needs a positive argument)"
            ),
            Site::Sqrt => format!(
                "'{label}': the argument of sqrt changes sign here (sqrt is undefined below 0 and not differentiable at 0)"
            ),
            Site::Abs => {
                format!("'{label}': abs is not differentiable where its argument changes sign")
            }
            Site::Tan => format!("'{label}': tan has a pole here"),
            Site::Arc => format!("'{label}': the argument leaves [-1, 1] here"),
            Site::Base { .. } => format!(
                "'{label}': the base of a non-integer power changes sign here (it must stay positive)"
            ),
        }
    }

    fn touch(self, label: &str) -> String {
        match self {
            Site::Denominator => {
                format!("division by zero in '{label}': the denominator reaches 0 here")
            }
            Site::Ln => format!("'{label}': the argument of ln reaches 0 here"),
            Site::Sqrt => format!(
                "'{label}': the argument of sqrt reaches 0 here, where sqrt is not differentiable"
            ),
            Site::Tan => format!("'{label}': tan has a pole here"),
            Site::Arc => format!(
                "'{label}': the argument reaches -1 or 1 here, where it is not differentiable"
            ),
            Site::Abs => format!("'{label}': the argument of abs reaches 0 here"),
            Site::Base { .. } => format!(
                "'{label}': the base reaches 0 here, where the power is not twice differentiable"
            ),
        }
    }
}

/// One step's inputs and output, as recorded by a traced run.
#[derive(Clone, Copy, Default)]
struct Step {
    t: f64,
    s: f64,
    out: Jet,
}

fn finite(j: Jet) -> bool {
    j.v.is_finite() && j.d1.is_finite() && j.d2.is_finite()
}

fn sign(v: f64) -> i8 {
    i8::from(v > 0.0) - i8::from(v < 0.0)
}

struct Checker<'a> {
    e: &'a Expr,
    steps: Vec<Step>,
}

impl Checker<'_> {
    fn trace(&mut self, x: f64) -> Jet {
        let steps = &mut self.steps;
        // MAX_STACK bounds every tape's need, so one stack size fits all.
        run::<Jet, MAX_STACK>(&self.e.tape, x, |i, t: Jet, s: Jet, out| {
            steps[i] = Step {
                t: t.v,
                s: s.v,
                out,
            };
        })
    }

    fn critical(&mut self, op_index: usize, x: f64) -> f64 {
        self.trace(x);
        let st = self.steps[op_index];
        Site::value(self.e.tape[op_index], st.t, st.s, x)
    }

    fn label(&self, op_index: usize) -> &str {
        self.e.labels[op_index]
            .as_deref()
            .unwrap_or(&self.e.canonical)
    }

    /// A point in `[a, b]` where the critical value of step `i` changes sign.
    fn bisect(&mut self, i: usize, mut a: f64, mut b: f64) -> f64 {
        let sa = sign(self.critical(i, a));
        for _ in 0..200 {
            let m = 0.5 * (a + b);
            if m <= a || m >= b {
                break;
            }
            let sm = sign(self.critical(i, m));
            if sm == 0 {
                return m;
            }
            if sm == sa {
                a = m;
            } else {
                b = m;
            }
        }
        0.5 * (a + b)
    }

    /// Minimises |critical value of step `i`| over `[a, b]` by ternary search.
    fn minimise(&mut self, i: usize, mut a: f64, mut b: f64) -> (f64, f64) {
        for _ in 0..100 {
            let m1 = a + (b - a) / 3.0;
            let m2 = b - (b - a) / 3.0;
            if !(a < m1 && m1 < m2 && m2 < b) {
                break;
            }
            if self.critical(i, m1).abs() <= self.critical(i, m2).abs() {
                b = m2;
            } else {
                a = m1;
            }
        }
        let m = 0.5 * (a + b);
        (m, self.critical(i, m).abs())
    }

    /// Explains the first step whose output stopped being finite (its inputs
    /// still were), from the recorded trace.
    fn explain_nonfinite(&self, out: Jet, x: f64) -> String {
        let Some(i) = self.steps.iter().position(|st| !finite(st.out)) else {
            return nonfinite_numbers(&self.e.canonical, out);
        };
        let st = self.steps[i];
        let op = self.e.tape[i];
        let label = self.label(i);
        let arg = st.t;
        let n = format_number;
        match op {
            Op::Div | Op::RDiv | Op::RDivC(_) | Op::DivX(..) | Op::RDivX(..)
                if Site::value(op, st.t, st.s, x) == 0.0 =>
            {
                format!("division by zero in '{label}'")
            }
            Op::PowI(k) if k < 0 && arg == 0.0 => format!("division by zero in '{label}'"),
            Op::Ln if arg < 0.0 => format!("'{label}': ln of a negative number ({})", n(arg)),
            Op::Ln if arg == 0.0 => format!("'{label}': ln(0) is -infinity"),
            Op::Sqrt if arg < 0.0 => {
                format!("'{label}': sqrt of a negative number ({})", n(arg))
            }
            Op::Sqrt if arg == 0.0 => format!("'{label}': sqrt is not differentiable at 0"),
            Op::Asin | Op::Acos if arg.abs() > 1.0 => {
                format!("'{label}': the argument {} is outside [-1, 1]", n(arg))
            }
            Op::Asin | Op::Acos if arg.abs() == 1.0 => {
                format!("'{label}': not differentiable at an argument of {}", n(arg))
            }
            Op::Pow | Op::RPow | Op::PowC(_) => {
                let base = Site::value(op, st.t, st.s, x);
                if base < 0.0 {
                    format!(
                        "'{label}': negative base ({}) of a power whose derivative needs a positive base",
                        n(base)
                    )
                } else if base == 0.0 {
                    format!("'{label}': zero base, where the power is not twice differentiable")
                } else {
                    nonfinite_numbers(label, st.out)
                }
            }
            Op::Tan => format!("'{label}': tan at a pole"),
            // Unnamed steps are arithmetic inside a larger expression.
            _ if self.e.labels[i].is_none() => format!(
                "an intermediate result of '{}' overflows (value {}, first derivative {}, second derivative {})",
                self.e.canonical, st.out.v, st.out.d1, st.out.d2
            ),
            _ => nonfinite_numbers(label, st.out),
        }
    }
}

fn nonfinite_numbers(label: &str, j: Jet) -> String {
    format!(
        "'{label}' is not finite (value {}, first derivative {}, second derivative {}); the numbers overflow or are undefined",
        j.v, j.d1, j.d2
    )
}

fn sample_points(lo: f64, hi: f64) -> Vec<f64> {
    if lo == hi {
        return vec![lo];
    }
    let last = (SAMPLES - 1) as f64;
    // lo*(1-u) + hi*u cannot overflow for finite ends and hits both exactly.
    let mut xs: Vec<f64> = (0..SAMPLES)
        .map(|i| {
            let u = i as f64 / last;
            lo * (1.0 - u) + hi * u
        })
        .collect();
    if lo < 0.0 && 0.0 < hi && !xs.contains(&0.0) {
        let p = xs.partition_point(|&v| v < 0.0);
        xs.insert(p, 0.0);
    }
    xs
}

// One function: the single left-to-right scan decides which finding is
// reported first (the order is the contract), so its cases stay together.
pub(super) fn check_on(e: &Expr, lo: f64, hi: f64) -> Result<(), DomainIssue> {
    if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
        return Err(DomainIssue {
            x: lo,
            what: format!("invalid interval [{lo}, {hi}]: need finite lo <= hi"),
        });
    }
    let xs = sample_points(lo, hi);
    let n = xs.len();
    let sites: Vec<(usize, Site)> = e
        .tape
        .iter()
        .enumerate()
        .filter_map(|(i, &op)| Site::of(op).map(|s| (i, s)))
        .collect();
    let ns = sites.len();
    let mut ck = Checker {
        e,
        steps: vec![Step::default(); e.tape.len()],
    };
    let mut crit = vec![0.0; n * ns];
    let mut bad: Vec<Option<String>> = vec![None; n];
    for (j, &x) in xs.iter().enumerate() {
        let out = ck.trace(x);
        for (k, &(i, _)) in sites.iter().enumerate() {
            let st = ck.steps[i];
            crit[j * ns + k] = Site::value(e.tape[i], st.t, st.s, x);
        }
        if !finite(out) {
            bad[j] = Some(ck.explain_nonfinite(out, x));
        }
    }
    let c = |j: usize, k: usize| crit[j * ns + k];
    let issue = |x: f64, what: String| Err(DomainIssue { x, what });

    // Scan left to right so that the leftmost finding is reported; within a
    // sample, a sign change just before it comes first, then a zero or a
    // near-zero minimum there, then a non-finite result there.
    for j in 0..n {
        if j > 0 {
            for (k, &(i, site)) in sites.iter().enumerate() {
                let (a, b) = (sign(c(j - 1, k)), sign(c(j, k)));
                if a * b < 0 {
                    let x = ck.bisect(i, xs[j - 1], xs[j]);
                    return issue(x, site.crossing(ck.label(i)));
                }
            }
        }
        for (k, &(i, site)) in sites.iter().enumerate() {
            let v = c(j, k);
            if !v.is_finite() {
                continue;
            }
            let inner = j > 0 && j + 1 < n;
            if v == 0.0 {
                if inner && sign(c(j - 1, k)) * sign(c(j + 1, k)) < 0 {
                    return issue(xs[j], site.crossing(ck.label(i)));
                }
                if site.touch_matters() {
                    return issue(xs[j], site.touch(ck.label(i)));
                }
                continue;
            }
            if !(site.touch_matters() && inner) {
                continue;
            }
            // A local minimum of |c| that dips well below its neighbours may
            // hide a zero between samples (e.g. a denominator (x - 0.3)^2).
            let (a, b) = (c(j - 1, k), c(j + 1, k));
            let scale = a.abs().max(b.abs());
            let dips = sign(a) == sign(v)
                && sign(b) == sign(v)
                && v.abs() <= a.abs()
                && v.abs() <= b.abs()
                && v.abs() <= 0.5 * scale;
            if dips {
                let (x, m) = ck.minimise(i, xs[j - 1], xs[j + 1]);
                if m <= 1e-9 * scale {
                    return issue(x, site.touch(ck.label(i)));
                }
            }
        }
        if let Some(what) = bad[j].take() {
            return issue(xs[j], what);
        }
    }
    Ok(())
}
