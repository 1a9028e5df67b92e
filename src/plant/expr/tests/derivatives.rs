//! Values and derivatives against closed forms, the tape and its folding.

use super::*;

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
