//! The smoothness check `check_on` and its reports.

use super::*;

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
