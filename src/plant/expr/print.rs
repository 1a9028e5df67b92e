//! The canonical printer: the text `Expr` reports as its canonical form,
//! with the fewest parentheses that re-parse to the same tree.

use super::parse::{BinOp, Kind, Node};

/// Shortest round-trip digits; exponent form for very large or small values
/// so that the text stays short and re-lexes to the same `f64`.
pub(super) fn format_number(v: f64) -> String {
    let a = v.abs();
    if v != 0.0 && !(1e-5..1e16).contains(&a) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

impl Node {
    /// Precedence for printing: higher binds tighter.
    fn prec(&self) -> u8 {
        match self.kind {
            Kind::Bin(BinOp::Add | BinOp::Sub, ..) => 1,
            Kind::Bin(BinOp::Mul | BinOp::Div, ..) => 2,
            Kind::Neg(_) => 3,
            Kind::Bin(BinOp::Pow, ..) => 4,
            _ => 5,
        }
    }

    /// Minimal-parenthesis printing that re-parses to the same tree: the
    /// right operand of a left-associative operator keeps its parentheses at
    /// equal precedence (`a - (b - c)`), a negation on the right of any
    /// operator is parenthesised for readability (`2*(-3)`, `2^(-x)`).
    pub(super) fn canonical(&self) -> String {
        let mut out = String::new();
        self.write(&mut out);
        out
    }

    fn write(&self, out: &mut String) {
        match &self.kind {
            Kind::Num(v) => out.push_str(&format_number(*v)),
            Kind::Pi => out.push_str("pi"),
            Kind::E => out.push('e'),
            Kind::X => out.push('x'),
            Kind::Var(_, name) => out.push_str(name),
            Kind::Neg(a) => {
                out.push('-');
                a.write_wrapped(out, a.prec() <= 3);
            }
            Kind::Call(f, a) => {
                out.push_str(f.name());
                out.push('(');
                a.write(out);
                out.push(')');
            }
            Kind::Bin(op, l, r) => {
                let p = self.prec();
                let (wrap_l, wrap_r) = match op {
                    BinOp::Pow => (l.prec() <= 4, r.prec() < 4),
                    _ => (
                        l.prec() < p,
                        r.prec() <= p || matches!(r.kind, Kind::Neg(_)),
                    ),
                };
                l.write_wrapped(out, wrap_l);
                out.push_str(match op {
                    BinOp::Add => " + ",
                    BinOp::Sub => " - ",
                    BinOp::Mul => "*",
                    BinOp::Div => "/",
                    BinOp::Pow => "^",
                });
                r.write_wrapped(out, wrap_r);
            }
        }
    }

    fn write_wrapped(&self, out: &mut String, wrap: bool) {
        if wrap {
            out.push('(');
            self.write(out);
            out.push(')');
        } else {
            self.write(out);
        }
    }
}
