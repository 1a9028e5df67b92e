//! Error messages, their positions and suggestions, limits, the rendering.

use super::*;

// Long only because it is a table of cases.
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
