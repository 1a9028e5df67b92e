//! Properties on random expressions and random text.

use super::*;
use proptest::prelude::*;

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
