//! Tests of the expression module. They use only `std` and `proptest`.

use super::*;
use proptest::prelude::*;
use std::f64::consts::{E, PI};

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

// ---------------------------------------------------------------- syntax

#[test]
fn precedence_and_associativity() {
    let cases = [
        ("2^3^2", 512.0),
        ("(2^3)^2", 64.0),
        ("-2^2", -4.0),
        ("(-2)^2", 4.0),
        ("2*-3", -6.0),
        ("2*+3", 6.0),
        ("1-2-3", -4.0),
        ("1-(2-3)", 2.0),
        ("8/2/2", 2.0),
        ("8/(2/2)", 8.0),
        ("2+3*4", 14.0),
        ("(2+3)*4", 20.0),
        ("2^-1", 0.5),
        ("2^-1^2", 0.5),
        ("-2*3", -6.0),
        ("--2", 2.0),
        ("-+-2", 2.0),
        ("2*3^2", 18.0),
        ("-3^2*2", -18.0),
        ("2/4*3", 1.5),
        ("+1", 1.0),
    ];
    for (src, want) in cases {
        assert_eq!(val(src), want, "{src}");
    }
    assert_eq!(p("-x^2").eval(3.0), -9.0);
    assert_eq!(p("2^-x").eval(1.0), 0.5);
    assert_eq!(p("x^-2").eval(2.0), 0.25);
    assert_eq!(p("-x*2").eval(3.0), -6.0);
    assert_eq!(p("2^x^2").eval(2.0), 16.0);
}

#[test]
fn numbers_and_constants() {
    let cases = [
        ("2", 2.0),
        ("0.5", 0.5),
        (".5", 0.5),
        ("2.", 2.0),
        ("1e-3", 1e-3),
        ("2.5E+2", 250.0),
        ("1E2", 100.0),
        ("pi", PI),
        ("e", E),
        ("2*pi", 2.0 * PI),
        ("e^2", E.powi(2)),
    ];
    for (src, want) in cases {
        assert!(close(val(src), want, 1e-15), "{src}");
    }
    // Whitespace anywhere, including tabs and newlines.
    assert_eq!(p(" \t2 *\n x ").eval(3.0), 6.0);
    // A constant plant is allowed.
    assert_eq!(p("3").eval_derivs(7.0), (3.0, 0.0, 0.0));
}

#[test]
fn source_is_trimmed() {
    assert_eq!(p("  x + 1 \n").source(), "x + 1");
}

#[test]
fn log_is_ln() {
    assert_eq!(p("log(x)").eval(2.0), 2f64.ln());
    assert_eq!(p("log(x)").canonical(), "ln(x)");
}

// ------------------------------------------------------------ derivatives

/// A function name and its (f, f', f'') in closed form.
type ClosedForm = (&'static str, fn(f64) -> (f64, f64, f64));

/// Closed forms written independently of the implementation.
fn closed_forms() -> Vec<ClosedForm> {
    vec![
        ("sin", |u| (u.sin(), u.cos(), -u.sin())),
        ("cos", |u| (u.cos(), -u.sin(), -u.cos())),
        ("tan", |u| {
            let c = u.cos();
            (u.tan(), 1.0 / (c * c), 2.0 * u.sin() / (c * c * c))
        }),
        ("exp", |u| (u.exp(), u.exp(), u.exp())),
        ("ln", |u| (u.ln(), 1.0 / u, -1.0 / (u * u))),
        ("log", |u| (u.ln(), 1.0 / u, -1.0 / (u * u))),
        ("sqrt", |u| {
            (u.sqrt(), 0.5 / u.sqrt(), -0.25 / (u * u.sqrt()))
        }),
        ("tanh", |u| {
            let c = u.cosh();
            (u.tanh(), 1.0 / (c * c), -2.0 * u.sinh() / (c * c * c))
        }),
        ("sinh", |u| (u.sinh(), u.cosh(), u.sinh())),
        ("cosh", |u| (u.cosh(), u.sinh(), u.cosh())),
        ("atan", |u| {
            let w = 1.0 + u * u;
            (u.atan(), 1.0 / w, -2.0 * u / (w * w))
        }),
        ("asin", |u| {
            let w = 1.0 - u * u;
            (u.asin(), 1.0 / w.sqrt(), u / w.powf(1.5))
        }),
        ("acos", |u| {
            let w = 1.0 - u * u;
            (u.acos(), -1.0 / w.sqrt(), -u / w.powf(1.5))
        }),
        ("abs", |u| (u.abs(), u.signum(), 0.0)),
    ]
}

#[test]
fn every_function_against_closed_forms() {
    for (name, f) in closed_forms() {
        for x in [0.3, 0.7, -0.45] {
            if matches!(name, "ln" | "log" | "sqrt") && x < 0.0 {
                continue;
            }
            // Directly at x.
            assert_jet(&format!("{name}(x)"), x, f(x));
            // Through an inner function g = x^2/2 + x/4 + 0.1 (g' = x + 1/4,
            // g'' = 1), which exercises both chain-rule terms.
            let (g, g1, g2) = (x * x / 2.0 + x / 4.0 + 0.1, x + 0.25, 1.0);
            let (v, d1, d2) = f(g);
            assert_jet(
                &format!("{name}(x^2/2 + x/4 + 0.1)"),
                x,
                (v, d1 * g1, d2 * g1 * g1 + d1 * g2),
            );
        }
    }
}

#[test]
fn arithmetic_derivatives() {
    let x: f64 = 1.3;
    assert_jet("x", x, (x, 1.0, 0.0));
    assert_jet("3*x + 2", x, (3.0 * x + 2.0, 3.0, 0.0));
    assert_jet("2 - x", x, (2.0 - x, -1.0, 0.0));
    assert_jet("x*x", x, (x * x, 2.0 * x, 2.0));
    assert_jet(
        "x*sin(x)",
        x,
        (
            x * x.sin(),
            x.sin() + x * x.cos(),
            2.0 * x.cos() - x * x.sin(),
        ),
    );
    assert_jet("1/x", x, (1.0 / x, -1.0 / (x * x), 2.0 / (x * x * x)));
    assert_jet("3/x", x, (3.0 / x, -3.0 / (x * x), 6.0 / (x * x * x)));
    assert_jet("x/3", x, (x / 3.0, 1.0 / 3.0, 0.0));
    assert_jet(
        "sin(x)/x",
        x,
        (
            x.sin() / x,
            (x * x.cos() - x.sin()) / (x * x),
            -((x * x - 2.0) * x.sin() + 2.0 * x * x.cos()) / (x * x * x),
        ),
    );
}

#[test]
fn powers() {
    let x: f64 = 1.3;
    assert_jet("x^0", x, (1.0, 0.0, 0.0));
    assert_jet("x^1", x, (x, 1.0, 0.0));
    assert_jet("x^2", x, (x * x, 2.0 * x, 2.0));
    assert_jet("x^3", x, (x.powi(3), 3.0 * x * x, 6.0 * x));
    assert_jet("x^5", x, (x.powi(5), 5.0 * x.powi(4), 20.0 * x.powi(3)));
    assert_jet("x^-1", x, (1.0 / x, -1.0 / (x * x), 2.0 / x.powi(3)));
    assert_jet(
        "x^-3",
        x,
        (x.powi(-3), -3.0 * x.powi(-4), 12.0 * x.powi(-5)),
    );
    assert_jet("x^0.5", x, (x.sqrt(), 0.5 / x.sqrt(), -0.25 * x.powf(-1.5)));
    assert_jet("x^1.5", x, (x.powf(1.5), 1.5 * x.sqrt(), 0.75 / x.sqrt()));
    assert_jet(
        "x^-0.7",
        x,
        (x.powf(-0.7), -0.7 * x.powf(-1.7), 1.19 * x.powf(-2.7)),
    );
    assert_jet(
        "2^x",
        x,
        (
            2f64.powf(x),
            2f64.ln() * 2f64.powf(x),
            2f64.ln().powi(2) * 2f64.powf(x),
        ),
    );
    assert_jet("e^x", x, (x.exp(), x.exp(), x.exp()));
    let xx = x.powf(x);
    let l = x.ln() + 1.0;
    assert_jet("x^x", x, (xx, xx * l, xx * (l * l + 1.0 / x)));
    // Exact at zero where the true derivatives are finite.
    assert_eq!(p("x^2").eval_derivs(0.0), (0.0, 0.0, 2.0));
    assert_eq!(p("x^3").eval_derivs(0.0), (0.0, 0.0, 0.0));
    assert_eq!(p("x^4").eval_derivs(0.0), (0.0, 0.0, 0.0));
    assert_eq!(p("x^2.5").eval_derivs(0.0), (0.0, 0.0, 0.0));
    let (v, d1, d2) = p("x^1.5").eval_derivs(0.0);
    assert_eq!((v, d1), (0.0, 0.0));
    assert!(d2.is_infinite());
    // Integer powers of negative bases are fine.
    assert_jet("x^3", -2.0, (-8.0, 12.0, -12.0));
    assert_jet("x^-2", -2.0, (0.25, 0.25, 0.375));
    // Integer powers are exact (repeated multiplication).
    assert_eq!(p("x^2").eval(0.1), 0.1 * 0.1);
    assert_eq!(p("x^3").eval(0.1), 0.1 * 0.1 * 0.1);
}

#[test]
fn abs_derivatives() {
    assert_jet("abs(x)", 2.0, (2.0, 1.0, 0.0));
    assert_jet("abs(x)", -2.0, (2.0, -1.0, 0.0));
    assert_eq!(p("abs(x)").eval_derivs(0.0), (0.0, 0.0, 0.0));
    assert_jet("abs(x^3)", -2.0, (8.0, -12.0, 12.0));
}

#[test]
fn value_paths_agree_bit_for_bit() {
    let srcs = [
        "sin(3*pi/4*x)",
        "sqrt(2)*sin(x + pi/4) + x/2 - 1",
        "x^7 - 3*x^-2 + (1+x^2)^0.3 + 2^x + x^x",
        "atan(x)*tanh(x)/cosh(x) - sinh(x) + asin(x/9) + acos(x/9)",
        "abs(x - 1) + ln(1 + x^2) + exp(-x^2) + tan(x/3)",
        "(x - 1)/(x + 3) - 2/(x + 5) + 3 - x - 4*(x/3)",
    ];
    for src in srcs {
        let e = p(src);
        for i in 0..50 {
            let x = -2.5 + 0.1 * f64::from(i);
            assert_eq!(
                e.eval(x).to_bits(),
                e.eval_derivs(x).0.to_bits(),
                "{src} at {x}"
            );
        }
    }
}

#[test]
fn folding_is_visible_in_the_tape() {
    // sin(3*pi/4*x): one leaf q*x, one sin.
    let e = p("sin(3*pi/4*x)");
    assert_eq!(e.tape.len(), 2, "{:?}", e.tape);
    let q = 3.0 * PI / 4.0;
    let x = 0.37;
    let (s, c) = (q * x).sin_cos();
    assert_eq!(e.eval_derivs(x), (s, q * c, -s * (q * q)));
    // Leaf, sin, scale, fused "+ x/2", "- 1".
    assert_eq!(p("sqrt(2)*sin(x + pi/4) + x/2 - 1").tape.len(), 5);
}

#[test]
fn deep_balanced_trees_use_the_larger_stacks() {
    // A balanced sum of 2^k copies of sin(x) needs a stack of k + 1.
    fn balanced(k: u32) -> String {
        if k == 0 {
            "sin(x)".into()
        } else {
            let s = balanced(k - 1);
            format!("({s}) + ({s})")
        }
    }
    let x: f64 = 0.75;
    for k in [2, 5, 12, 16] {
        let e = p(&balanced(k));
        assert_eq!(e.need, k as usize + 1);
        let n = f64::from(1u32 << k);
        let want = (n * x.sin(), n * x.cos(), -n * x.sin());
        assert_eq!(e.eval_derivs(x), want, "k={k}");
        assert_eq!(e.eval(x), want.0);
    }
    // A long left-deep chain stays shallow, and leaf operands are fused.
    let chain = vec!["x"; 400].join(" + ");
    let e = p(&chain);
    assert_eq!(e.need, 1);
    assert_eq!(e.eval_derivs(0.5), (200.0, 400.0, 0.0));
    let chain = vec!["sin(x)"; 300].join(" + ");
    assert_eq!(p(&chain).need, 2);
}

#[test]
fn affine_recognition() {
    assert_eq!(p("x").is_linear_affine(), Some((1.0, 0.0)));
    assert_eq!(p("2*x + 1").is_linear_affine(), Some((2.0, 1.0)));
    assert_eq!(p("(x + 1)*2").is_linear_affine(), Some((2.0, 2.0)));
    assert_eq!(p("x/4 - 1").is_linear_affine(), Some((0.25, -1.0)));
    assert_eq!(p("3 - x").is_linear_affine(), Some((-1.0, 3.0)));
    assert_eq!(p("-x").is_linear_affine(), Some((-1.0, 0.0)));
    assert_eq!(
        p("0.9*x + 0.1*x").is_linear_affine(),
        Some((0.9 + 0.1, 0.0))
    );
    assert_eq!(p("3").is_linear_affine(), Some((0.0, 3.0)));
    assert_eq!(p("x - x").is_linear_affine(), Some((0.0, 0.0)));
    assert_eq!(p("x*x").is_linear_affine(), None);
    assert_eq!(p("sin(x)").is_linear_affine(), None);
    assert_eq!(p("x/x").is_linear_affine(), None);
    assert_eq!(p("x^2").is_linear_affine(), None);
}

// -------------------------------------------------------------- canonical

#[test]
fn canonical_forms() {
    let cases = [
        ("sin( 3*pi/4 * x )", "sin(3*pi/4*x)"),
        (
            "sqrt(2)*sin(x+pi/4)+x/2-1",
            "sqrt(2)*sin(x + pi/4) + x/2 - 1",
        ),
        ("2^3^2", "2^3^2"),
        ("(2^3)^2", "(2^3)^2"),
        ("-x^2", "-x^2"),
        ("(-x)^2", "(-x)^2"),
        ("2*-3", "2*(-3)"),
        ("2^-x", "2^(-x)"),
        ("x - -1", "x - (-1)"),
        ("--x", "-(-x)"),
        ("-(x*2)", "-(x*2)"),
        ("(-x)*2", "-x*2"),
        ("1-(2-3)", "1 - (2 - 3)"),
        ("(1-2)-3", "1 - 2 - 3"),
        ("x/(2*x)", "x/(2*x)"),
        ("+x", "x"),
        ("((x))", "x"),
        ("2.50*x", "2.5*x"),
        (".5 + 1e3 + 1e-7 + 2.5E+20", "0.5 + 1000 + 1e-7 + 2.5e20"),
        ("log(x)", "ln(x)"),
        ("e^x*pi", "e^x*pi"),
    ];
    for (src, want) in cases {
        assert_eq!(p(src).canonical(), want, "{src}");
        // Idempotent, and the re-parsed expression is the same function.
        let again = p(want);
        assert_eq!(again.canonical(), want);
        assert_eq!(again.tape, p(src).tape, "{src}");
    }
}

#[test]
fn canonical_is_stable_and_discriminating() {
    let a = p("0.9*x+0.2*sin(x)");
    let b = p("  0.9 * x\t+ 0.2*sin( x )  ");
    let c = p("(0.9*x)+(0.2*(sin(x)))");
    assert_eq!(a.canonical(), b.canonical());
    assert_eq!(a.canonical(), c.canonical());
    assert_eq!(a.to_string(), a.canonical());
    let different = [
        "0.9*x + 0.2*sin(x)",
        "0.9*x + 0.2*cos(x)",
        "0.9*x - 0.2*sin(x)",
        "0.8*x + 0.2*sin(x)",
        "0.9*x + 0.2*sin(2*x)",
        "x - 1 - 2",
        "x - (1 - 2)",
        "2^x^2",
        "(2^x)^2",
    ];
    for (i, s) in different.iter().enumerate() {
        for t in &different[i + 1..] {
            assert_ne!(p(s).canonical(), p(t).canonical(), "{s} vs {t}");
        }
    }
}

// ----------------------------------------------------------------- errors

#[test]
fn error_messages_and_positions() {
    // (input, expected substrings, position, len)
    let cases: &[(&str, &[&str], usize, usize)] = &[
        ("", &["empty expression"], 0, 0),
        ("   ", &["empty expression"], 0, 0),
        ("2x", &["implicit multiplication", "write 2*x"], 1, 1),
        ("2 x", &["write 2*x"], 2, 1),
        ("2pi", &["write 2*pi"], 1, 2),
        ("3sin(x)", &["write 3*sin(...)"], 1, 3),
        ("(x+1)(x-1)", &["write (...)*(...)"], 5, 1),
        (
            "x +",
            &["expected a number, x, a function or '(' after '+'"],
            3,
            0,
        ),
        (
            "x*",
            &["expected a number, x, a function or '(' after '*'"],
            2,
            0,
        ),
        ("x + * 2", &["after '+', found '*'"], 4, 1),
        ("*x", &["at the start, found '*'"], 0, 1),
        ("(x+1", &["unmatched '('"], 0, 1),
        ("((x)", &["unmatched '('"], 0, 1),
        ("x+1)", &["unmatched ')'"], 3, 1),
        ("  2 * (x + 1))", &["unmatched ')'"], 13, 1),
        (
            "sinn(x)",
            &[
                "unknown name 'sinn'",
                "did you mean 'sin'?",
                "known: x, pi, e, sin, cos",
            ],
            0,
            4,
        ),
        ("Sin(x)", &["did you mean 'sin'?", "case-sensitive"], 0, 3),
        ("arctan(x)", &["did you mean 'atan'?"], 0, 6),
        ("x + foo(x)", &["unknown name 'foo'", "known:"], 4, 3),
        ("y", &["unknown name 'y'; known:"], 0, 1),
        ("x2", &["write x*2", "x^2"], 0, 2),
        (
            "sin x",
            &["function 'sin' needs parentheses", "write sin(x)"],
            0,
            3,
        ),
        (
            "1 + sqrt",
            &["function 'sqrt' needs parentheses", "write sqrt(...)"],
            4,
            4,
        ),
        (
            "x(2)",
            &["'x' is the variable, not a function", "x*(...)"],
            0,
            2,
        ),
        ("pi (2)", &["'pi' is a constant, not a function"], 0, 4),
        ("sin()", &["empty parentheses"], 3, 2),
        ("sin(x, 2)", &["exactly one argument"], 5, 1),
        ("1e999", &["number '1e999'", "not a finite"], 0, 5),
        ("x + 1.2.3", &["malformed number '1.2.3'"], 4, 5),
        ("x + .", &["malformed number '.'"], 4, 1),
        ("x $ 2", &["unexpected character '$'"], 2, 1),
        ("x ** 2", &["write '^' for powers"], 2, 2),
        ("2×x", &["write '*'"], 1, 2),
        ("x²", &["write ^2"], 1, 2),
        ("x = 2", &["right-hand side"], 2, 1),
        (")", &["at the start, found ')'"], 0, 1),
        ("x^", &["after '^'"], 2, 0),
        ("2e", &["write 2*e"], 1, 1),
        ("sin(x", &["unmatched '('"], 3, 1),
        ("[x]", &["round parentheses"], 0, 1),
        (
            "x + ln(-1)",
            &["the constant 'ln(-1)'", "not a finite"],
            4,
            6,
        ),
        ("1/0", &["the constant '1/0'", "inf"], 0, 3),
    ];
    for &(src, needles, pos, len) in cases {
        let e = err(src);
        for n in needles {
            assert!(
                e.message.contains(n),
                "{src:?}: {:?} lacks {n:?}",
                e.message
            );
        }
        assert_eq!((e.position, e.len), (pos, len), "{src:?}: {}", e.message);
        // Rendering never panics and puts a caret line last.
        assert!(e
            .render(src)
            .lines()
            .last()
            .unwrap()
            .trim_start()
            .starts_with('^'));
    }
}

#[test]
fn suggestions_only_when_close() {
    assert!(!err("foo(x)").message.contains("did you mean"));
    assert!(!err("y").message.contains("did you mean"));
    assert!(err("sni(x)").message.contains("did you mean 'sin'?"));
    assert!(err("sqr(x)").message.contains("did you mean 'sqrt'?"));
}

#[test]
fn nesting_limits() {
    let deep = format!("{}x{}", "(".repeat(300), ")".repeat(300));
    assert!(err(&deep).message.contains("nested too deeply"));
    let minus = format!("{}x", "-".repeat(300));
    assert!(err(&minus).message.contains("nested too deeply"));
    let long = vec!["x"; 600].join("+");
    assert!(err(&long).message.contains("too large"));
    let ok = format!("{}x{}", "(".repeat(150), ")".repeat(150));
    assert_eq!(p(&ok).eval(2.0), 2.0);
}

#[test]
fn render_layout() {
    let src = "0.5*x + sinn(x)";
    let e = err(src);
    let want = format!("{}\n    0.5*x + sinn(x)\n            ^^^^", e.message);
    assert_eq!(e.render(src), want);
    // A missing end puts the caret just past the text.
    let src = "x +";
    assert_eq!(err(src).render(src).lines().last(), Some("       ^"));
    // Columns count characters, not bytes.
    let src = "π*x";
    assert_eq!(err(src).render(src).lines().last(), Some("    ^"));
    let src = "x*π";
    assert_eq!(err(src).render(src).lines().last(), Some("      ^"));
    assert!(err("x*π").to_string().contains("(at byte 2)"));
}

// ------------------------------------------------------------- smoothness

fn issue(src: &str, lo: f64, hi: f64) -> DomainIssue {
    match p(src).check_on(lo, hi) {
        Ok(()) => panic!("{src} on [{lo}, {hi}]: no issue found"),
        Err(i) => i,
    }
}

#[test]
fn check_on_finds_problems() {
    let cases: &[(&str, f64, f64, f64, &[&str])] = &[
        ("1/x", -1.0, 1.0, 0.0, &["division by zero", "'1/x'"]),
        (
            "1/(x - 0.3)",
            -1.0,
            1.0,
            0.3,
            &["division by zero", "changes sign"],
        ),
        ("2/(x - 0.3)", -1.0, 1.0, 0.3, &["division by zero"]),
        (
            "x^-1 + 1",
            -1.0,
            2.0,
            0.0,
            &["division by zero", "'x^(-1)'"],
        ),
        ("x^-2", -1.0, 2.0, 0.0, &["division by zero"]),
        (
            "1/(x - 0.3)^2",
            -1.0,
            1.0,
            0.3,
            &["division by zero", "reaches 0"],
        ),
        ("ln(x)", -1.0, 1.0, -1.0, &["ln of a negative number"]),
        ("ln(x)", 0.0, 1.0, 0.0, &["ln"]),
        ("ln((x - 0.3)^2)", -1.0, 1.0, 0.3, &["ln", "reaches 0"]),
        ("sqrt(x)", -1.0, 1.0, -1.0, &["sqrt of a negative number"]),
        ("sqrt(x)", 0.0, 1.0, 0.0, &["sqrt", "not differentiable"]),
        ("sqrt(x^2)", -1.0, 1.1, 0.0, &["sqrt"]),
        ("sqrt(x - 0.31)", 0.31, 1.0, 0.31, &["sqrt"]),
        ("abs(x)", -1.0, 1.0, 0.0, &["abs", "changes sign"]),
        (
            "0.5*x + abs(x - 0.25)",
            -1.0,
            1.0,
            0.25,
            &["abs(x - 0.25)", "not differentiable"],
        ),
        ("tan(x)", 0.0, 3.0, PI / 2.0, &["tan", "pole"]),
        ("asin(x/2)", -3.0, 3.0, -3.0, &["outside [-1, 1]"]),
        ("x^1.5", 0.0, 1.0, 0.0, &["'x^1.5'", "reaches 0"]),
        ("exp(x)", 0.0, 1000.0, 709.9, &["'exp(x)' is not finite"]),
        ("x^x", -1.0, 1.0, -1.0, &["negative base"]),
        (
            "(x - 0.5)/(x^2 - 0.25)",
            0.0,
            1.0,
            0.5,
            &["division by zero"],
        ),
    ];
    for &(src, lo, hi, at, needles) in cases {
        let i = issue(src, lo, hi);
        // Within one sample spacing (or closer, for refined points).
        assert!(
            (i.x - at).abs() <= (hi - lo) / 2000.0 + 1e-9,
            "{src}: found {i} instead of at {at}"
        );
        for n in needles {
            assert!(i.what.contains(n), "{src}: {:?} lacks {n:?}", i.what);
        }
    }
}

#[test]
fn check_on_accepts_smooth_plants() {
    let ok: &[(&str, f64, f64)] = &[
        ("0.9*x", -10.0, 10.0),
        ("sqrt(2)*sin(x + pi/4) + x/2 - 1", -5.0, 5.0),
        ("x/(1 + x^2)", -3.0, 3.0),
        ("ln(1 + x^2)", -3.0, 3.0),
        ("sqrt(1 + x^2)", -3.0, 3.0),
        ("abs(x^2 + 1)", -3.0, 3.0),
        ("abs(x)", 0.5, 3.0),
        ("x^2.5", 0.0, 1.0),
        ("x^-1", 0.5, 2.0),
        ("tan(x)", -1.0, 1.0),
        ("asin(x/4)", -3.0, 3.0),
        ("1/(2 + sin(50*x))", -3.0, 3.0),
        ("3", -1.0, 1.0),
        ("x", 2.0, 2.0),
    ];
    for &(src, lo, hi) in ok {
        if let Err(i) = p(src).check_on(lo, hi) {
            panic!("{src} on [{lo}, {hi}]: unexpected {i}");
        }
    }
}

#[test]
fn check_on_rejects_bad_intervals() {
    assert!(p("x").check_on(1.0, 0.0).is_err());
    assert!(p("x").check_on(f64::NAN, 0.0).is_err());
    assert!(p("x").check_on(0.0, f64::INFINITY).is_err());
}

#[test]
fn domain_issue_display() {
    let i = issue("1/(x - 0.3)", -1.0, 1.0);
    assert_eq!(
        i.to_string(),
        "at x ≈ 0.3: division by zero in '1/(x - 0.3)': the denominator changes sign here"
    );
}

// ------------------------------------------------------------ properties

#[test]
fn expr_is_send_sync_clone() {
    fn assert_traits<T: Send + Sync + Clone + 'static>() {}
    assert_traits::<Expr>();
    assert_traits::<ExprError>();
    assert_traits::<DomainIssue>();
    let e = p("sin(x)");
    let handles: Vec<_> = (0..4)
        .map(|i| {
            let e = e.clone();
            std::thread::spawn(move || e.eval(f64::from(i)))
        })
        .collect();
    for (i, h) in handles.into_iter().enumerate() {
        assert_eq!(h.join().unwrap(), (i as f64).sin());
    }
}

/// Safe-domain random trees, printed fully parenthesised, with an
/// independent reference evaluation.
#[derive(Clone, Debug)]
enum T {
    X,
    C(usize),
    Neg(Box<T>),
    Add(Box<T>, Box<T>),
    Sub(Box<T>, Box<T>),
    Mul(Box<T>, Box<T>),
    /// a / (2 + sin(b))
    DivSin(Box<T>, Box<T>),
    /// a / (1 + b^2)
    DivSq(Box<T>, Box<T>),
    /// a^n for n in 2..=5
    PowI(Box<T>, i32),
    /// (1 + a^2)^c
    PowPos(Box<T>, usize),
    /// (1 + a^2)^(sin(b))
    PowGen(Box<T>, Box<T>),
    /// 2^a
    Exp2(Box<T>),
    /// e^a
    EPow(Box<T>),
    F(usize, Box<T>),
}

const CONSTS: &[(&str, f64)] = &[
    ("0.5", 0.5),
    ("2", 2.0),
    ("pi", PI),
    ("e", E),
    ("1.25", 1.25),
    ("3", 3.0),
    ("1e-1", 0.1),
];

const EXPONENTS: &[f64] = &[0.5, 1.5, -0.5, 2.5, -1.5, 0.3];

type Unary = (&'static str, fn(f64) -> f64);

/// `a^n` as the language defines it: repeated multiplication, except that a
/// base equal to the constant e means exp (which constant folding can meet).
fn powi_ref(a: f64, n: i32) -> f64 {
    if a == E {
        f64::from(n).exp()
    } else {
        a.powi(n)
    }
}

fn sq(a: f64) -> f64 {
    powi_ref(a, 2)
}

/// `{}` is the argument.
const FUNCS: &[Unary] = &[
    ("sin({})", f64::sin),
    ("cos({})", f64::cos),
    ("atan({})", f64::atan),
    ("tanh({})", f64::tanh),
    ("exp({})", f64::exp),
    ("sinh({})", f64::sinh),
    ("cosh({})", f64::cosh),
    ("ln(1+({})^2)", |a| (1.0 + sq(a)).ln()),
    ("log(1 + ({})^2)", |a| (1.0 + sq(a)).ln()),
    ("sqrt(1+({})^2)", |a| (1.0 + sq(a)).sqrt()),
    ("tan(atan({})/2)", |a| (a.atan() / 2.0).tan()),
    ("asin(tanh({})/2)", |a| (a.tanh() / 2.0).asin()),
    ("acos(tanh({})/2)", |a| (a.tanh() / 2.0).acos()),
    ("abs(2+sin({}))", |a| (2.0 + a.sin()).abs()),
    ("abs(-2-cos({}))", |a| (-2.0 - a.cos()).abs()),
];

impl T {
    fn children(&self) -> Vec<&T> {
        match self {
            T::X | T::C(_) => vec![],
            T::Neg(a) | T::PowI(a, _) | T::PowPos(a, _) | T::Exp2(a) | T::EPow(a) | T::F(_, a) => {
                vec![a]
            }
            T::Add(a, b)
            | T::Sub(a, b)
            | T::Mul(a, b)
            | T::DivSin(a, b)
            | T::DivSq(a, b)
            | T::PowGen(a, b) => vec![a, b],
        }
    }

    /// Largest |value| of any subtree at x: huge intermediates (x + e^e^pi)
    /// leave f64 too coarse for difference quotients.
    fn largest_intermediate(&self, x: f64) -> f64 {
        self.children()
            .iter()
            .map(|c| c.largest_intermediate(x))
            .fold(self.eval(x).abs(), f64::max)
    }

    fn text(&self) -> String {
        match self {
            T::X => "x".into(),
            T::C(i) => CONSTS[*i].0.into(),
            T::Neg(a) => format!("-({})", a.text()),
            T::Add(a, b) => format!("({})+({})", a.text(), b.text()),
            T::Sub(a, b) => format!("({}) - ({})", a.text(), b.text()),
            T::Mul(a, b) => format!("({})*({})", a.text(), b.text()),
            T::DivSin(a, b) => format!("({})/(2+sin({}))", a.text(), b.text()),
            T::DivSq(a, b) => format!("({})/(1+({})^2)", a.text(), b.text()),
            T::PowI(a, n) => format!("({})^{n}", a.text()),
            T::PowPos(a, k) => format!("(1+({})^2)^{}", a.text(), EXPONENTS[*k]),
            T::PowGen(a, b) => format!("(1+({})^2)^(sin({}))", a.text(), b.text()),
            T::Exp2(a) => format!("2^({})", a.text()),
            T::EPow(a) => format!("e^({})", a.text()),
            T::F(i, a) => FUNCS[*i].0.replace("{}", &a.text()),
        }
    }

    fn eval(&self, x: f64) -> f64 {
        match self {
            T::X => x,
            T::C(i) => CONSTS[*i].1,
            T::Neg(a) => -a.eval(x),
            T::Add(a, b) => a.eval(x) + b.eval(x),
            T::Sub(a, b) => a.eval(x) - b.eval(x),
            T::Mul(a, b) => a.eval(x) * b.eval(x),
            T::DivSin(a, b) => a.eval(x) / (2.0 + b.eval(x).sin()),
            T::DivSq(a, b) => a.eval(x) / (1.0 + sq(b.eval(x))),
            T::PowI(a, n) => powi_ref(a.eval(x), *n),
            T::PowPos(a, k) => {
                let c = EXPONENTS[*k];
                let base = 1.0 + sq(a.eval(x));
                if c == 0.5 {
                    base.sqrt()
                } else {
                    base.powf(c)
                }
            }
            T::PowGen(a, b) => (1.0 + sq(a.eval(x))).powf(b.eval(x).sin()),
            T::Exp2(a) => 2f64.powf(a.eval(x)),
            T::EPow(a) => a.eval(x).exp(),
            T::F(i, a) => FUNCS[*i].1(a.eval(x)),
        }
    }
}

fn tree() -> impl Strategy<Value = T> {
    let leaf = prop_oneof![
        3 => Just(T::X),
        1 => (0..CONSTS.len()).prop_map(T::C),
    ];
    leaf.prop_recursive(4, 32, 2, |inner| {
        let b = || inner.clone().prop_map(Box::new);
        prop_oneof![
            1 => b().prop_map(T::Neg),
            1 => (b(), b()).prop_map(|(a, c)| T::Add(a, c)),
            1 => (b(), b()).prop_map(|(a, c)| T::Sub(a, c)),
            1 => (b(), b()).prop_map(|(a, c)| T::Mul(a, c)),
            1 => (b(), b()).prop_map(|(a, c)| T::DivSin(a, c)),
            1 => (b(), b()).prop_map(|(a, c)| T::DivSq(a, c)),
            1 => (b(), 2..=5i32).prop_map(|(a, n)| T::PowI(a, n)),
            1 => (b(), 0..EXPONENTS.len()).prop_map(|(a, k)| T::PowPos(a, k)),
            1 => (b(), b()).prop_map(|(a, c)| T::PowGen(a, c)),
            1 => b().prop_map(T::Exp2),
            1 => b().prop_map(T::EPow),
            3 => (0..FUNCS.len(), b()).prop_map(|(i, a)| T::F(i, a)),
        ]
    })
}

fn tame(v: f64) -> bool {
    v.is_finite() && v.abs() <= 1e6
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, ..ProptestConfig::default() })]

    /// Parsing honours the tree, derivatives match central differences, and
    /// the canonical text is a faithful identity.
    #[test]
    fn random_expressions(t in tree(), x in -3.0f64..3.0) {
        let src = t.text();
        let e = match Expr::parse(&src) {
            Ok(e) => e,
            // A constant subtree may overflow (e^exp(2^3)); that is a parse error by design.
            Err(err) if err.message.starts_with("the constant") => return Ok(()),
            Err(err) => return Err(TestCaseError::fail(err.render(&src))),
        };
        let f = |x: f64| e.eval(x);
        let (v, d1, d2) = e.eval_derivs(x);
        prop_assert_eq!(v.to_bits(), f(x).to_bits());

        let reference = t.eval(x);
        if tame(reference) {
            prop_assert!(close(v, reference, 1e-12), "{} at {}: {} vs reference {}", src, x, v, reference);
        }

        // Round trip through the canonical text: same text, same bits.
        let canon = e.canonical();
        let again = Expr::parse(&canon).map_err(|err| TestCaseError::fail(err.render(&canon)))?;
        prop_assert_eq!(again.canonical(), canon.clone());
        let (w, w1, w2) = again.eval_derivs(x);
        prop_assert!(v.to_bits() == w.to_bits() && d1.to_bits() == w1.to_bits() && d2.to_bits() == w2.to_bits(),
            "{} -> {}: {:?} vs {:?}", src, canon, (v, d1, d2), (w, w1, w2));

        // Central differences with h = 1e-6 (f') and 1e-4 (f''). Their
        // truncation error grows like h^2, so |D(h) - D(2h)| (about three times
        // the error of D(h)) is added to the tolerance. Where the function
        // oscillates so fast that h is outside that regime, smaller steps are
        // tried too: a wrong derivative fails at every step size, as the
        // difference quotients converge to the true derivative.
        let d1_fd = |h: f64| (f(x + h) - f(x - h)) / (2.0 * h);
        let d2_fd = |h: f64| (f(x + h) - 2.0 * v + f(x - h)) / (h * h);
        let agrees = |d: f64, fd: &dyn Fn(f64) -> f64, h: f64, rel: f64, scale: f64| {
            [h, h / 10.0, h / 100.0].iter().any(|&h| {
                let (a, b) = (fd(h), fd(2.0 * h));
                (d - a).abs() <= rel * scale + (a - b).abs()
            })
        };
        let around = [f(x - 2e-4), f(x - 1e-6), f(x + 1e-6), f(x + 2e-4)];
        if tame(v) && tame(d1) && tame(d2) && around.iter().all(|&a| tame(a))
            && tame(t.largest_intermediate(x))
        {
            let scale = 1.0 + v.abs() + d1.abs() + d2.abs();
            prop_assert!(agrees(d1, &d1_fd, 1e-6, 1e-6, scale),
                "{} at {}: f' = {} but FD gives {}", src, x, d1, d1_fd(1e-6));
            prop_assert!(agrees(d2, &d2_fd, 1e-4, 1e-4, scale),
                "{} at {}: f'' = {} but FD gives {}", src, x, d2, d2_fd(1e-4));
        }
    }

    /// Arbitrary text never panics, and errors point inside the text.
    #[test]
    fn arbitrary_text_never_panics(src in "\\PC{0,40}") {
        if let Err(e) = Expr::parse(&src) {
            prop_assert!(e.position + e.len <= src.len());
            prop_assert!(src.is_char_boundary(e.position));
            let _ = e.render(&src);
        }
    }

    /// Token soup from the grammar never panics either.
    #[test]
    fn token_soup_never_panics(toks in proptest::collection::vec(
        prop_oneof![Just("x"), Just("2"), Just(".5"), Just("1e3"), Just("("), Just(")"),
            Just("+"), Just("-"), Just("*"), Just("/"), Just("^"), Just("sin"), Just("pi"),
            Just("e"), Just(" "), Just("ln"), Just("abs")], 0..30)) {
        let src: String = toks.concat();
        match Expr::parse(&src) {
            Ok(e) => {
                let _ = e.eval_derivs(0.5);
                let again = Expr::parse(&e.canonical()).unwrap();
                prop_assert_eq!(again.canonical(), e.canonical());
            }
            Err(e) => {
                prop_assert!(e.position + e.len <= src.len());
                let _ = e.render(&src);
            }
        }
    }
}

// ------------------------------------------------------------ allocation

mod counting {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    thread_local! {
        // Per thread, so that tests running in parallel do not interfere.
        static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
    }

    pub(super) struct Counting;

    fn bump() {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
    }

    pub(super) fn allocations() -> usize {
        ALLOCATIONS.with(Cell::get)
    }

    // SAFETY: forwards every call unchanged to the system allocator.
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            bump();
            unsafe { System.alloc(layout) }
        }
        unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
            bump();
            unsafe { System.alloc_zeroed(layout) }
        }
        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            bump();
            unsafe { System.realloc(ptr, layout, new_size) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            unsafe { System.dealloc(ptr, layout) }
        }
    }

    #[global_allocator]
    static GLOBAL: Counting = Counting;
}

#[test]
fn evaluation_does_not_allocate() {
    let e = p("sqrt(2)*sin(x + pi/4) + x/2 - 1 + x^x/(1 + x^2) + abs(x - 1)^3 + atan(x)*ln(2 + x)");
    // Deep enough for the out-of-line large-stack path.
    let deep = p(&format!(
        "({0})*({0}) + ({0})*({0})",
        "sin(x)*sin(x) + cos(x)*cos(x)"
    ));
    assert!(deep.need > super::SMALL_STACK, "{}", deep.need);
    let before = counting::allocations();
    let mut acc = 0.0;
    for i in 0..1000 {
        let x = 0.1 + 0.001 * f64::from(i);
        let (v, d1, d2) = e.eval_derivs(x);
        acc += v + d1 + d2 + e.eval(x);
        let (v, d1, d2) = deep.eval_derivs(x);
        acc += v + d1 + d2 + deep.eval(x);
    }
    let after = counting::allocations();
    assert!(acc.is_finite());
    assert_eq!(after - before, 0, "eval/eval_derivs allocated");
    // The counter works: parsing allocates.
    let _ = p("x + 1");
    assert!(counting::allocations() > after);
}
