//! The grammar: precedence, numbers and constants, and the canonical printer.

use super::*;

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
