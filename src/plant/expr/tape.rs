//! The postfix tape, its scalar types (plain `f64` and a second-order jet)
//! and the allocation-free stack machine that runs it.

/// One tape instruction. Binary instructions combine the value saved on the
/// stack (`s`) with the running value (`t`); `R`-prefixed ones take them in
/// the reverse order, which lets the compiler evaluate the deeper operand
/// first and keep the stack shallow.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Op {
    /// Push `c`.
    Const(f64),
    /// Push `m*x + c` (plain `x` is `Leaf(1, -0.0)`: adding -0.0 is exact).
    Leaf(f64, f64),
    Add,
    Sub,
    /// `t - s`.
    RSub,
    Mul,
    Div,
    /// `t / s`.
    RDiv,
    /// `s ^ t` (general power).
    Pow,
    /// `t ^ s`.
    RPow,
    /// `t + (m*x + c)`: a binary step whose other operand is a leaf, fused
    /// so that it needs no push and pop (`a*x + b` terms are common).
    AddX(f64, f64),
    /// `t - (m*x + c)`.
    SubX(f64, f64),
    /// `(m*x + c) - t`.
    RSubX(f64, f64),
    /// `t * (m*x + c)`.
    MulX(f64, f64),
    /// `t / (m*x + c)`.
    DivX(f64, f64),
    /// `(m*x + c) / t`.
    RDivX(f64, f64),
    Neg,
    AddC(f64),
    MulC(f64),
    /// `m*t + c`.
    MulAddC(f64, f64),
    /// `c - t`.
    RSubC(f64),
    DivC(f64),
    /// `c / t`.
    RDivC(f64),
    Square,
    Cube,
    PowI(i32),
    /// `t ^ c` for a constant non-integer `c`.
    PowC(f64),
    /// `b ^ t` for a constant base `b`, with `ln b` precomputed.
    RPowC(f64, f64),
    Sin,
    Cos,
    Tan,
    Exp,
    Ln,
    Sqrt,
    Tanh,
    Sinh,
    Cosh,
    Atan,
    Asin,
    Acos,
    Abs,
}

/// Arithmetic the tape needs, implemented for `f64` (values only) and for
/// [`Jet`] (value and two derivatives). The value parts of both
/// implementations use identical `f64` operations, so `eval` and
/// `eval_derivs` agree bit for bit.
pub(super) trait Scalar: Copy {
    /// The evaluation stack for this scalar, `N` slots (a power of two).
    type Stack<const N: usize>: Stack<Self>;
    const ZERO: Self;
    fn constant(c: f64) -> Self;
    fn leaf(m: f64, c: f64, x: f64) -> Self;
    fn plus(self, o: Self) -> Self;
    fn minus(self, o: Self) -> Self;
    fn times(self, o: Self) -> Self;
    fn divide(self, o: Self) -> Self;
    fn power(self, o: Self) -> Self;
    fn negate(self) -> Self;
    fn add_c(self, c: f64) -> Self;
    fn mul_c(self, m: f64) -> Self;
    fn mul_add_c(self, m: f64, c: f64) -> Self;
    fn rsub_c(self, c: f64) -> Self;
    fn div_c(self, c: f64) -> Self;
    fn rdiv_c(self, c: f64) -> Self;
    fn square(self) -> Self;
    fn cube(self) -> Self;
    fn pow_i(self, n: i32) -> Self;
    fn pow_c(self, c: f64) -> Self;
    fn rpow_c(self, base: f64, ln_base: f64) -> Self;
    fn sin_(self) -> Self;
    fn cos_(self) -> Self;
    fn tan_(self) -> Self;
    fn exp_(self) -> Self;
    fn ln_(self) -> Self;
    fn sqrt_(self) -> Self;
    fn tanh_(self) -> Self;
    fn sinh_(self) -> Self;
    fn cosh_(self) -> Self;
    fn atan_(self) -> Self;
    fn asin_(self) -> Self;
    fn acos_(self) -> Self;
    fn abs_(self) -> Self;
}

impl Scalar for f64 {
    type Stack<const N: usize> = ValueStack<N>;
    const ZERO: f64 = 0.0;
    #[inline(always)]
    fn constant(c: f64) -> f64 {
        c
    }
    #[inline(always)]
    fn leaf(m: f64, c: f64, x: f64) -> f64 {
        m * x + c
    }
    #[inline(always)]
    fn plus(self, o: f64) -> f64 {
        self + o
    }
    #[inline(always)]
    fn minus(self, o: f64) -> f64 {
        self - o
    }
    #[inline(always)]
    fn times(self, o: f64) -> f64 {
        self * o
    }
    #[inline(always)]
    fn divide(self, o: f64) -> f64 {
        self / o
    }
    #[inline(always)]
    fn power(self, o: f64) -> f64 {
        self.powf(o)
    }
    #[inline(always)]
    fn negate(self) -> f64 {
        -self
    }
    #[inline(always)]
    fn add_c(self, c: f64) -> f64 {
        self + c
    }
    #[inline(always)]
    fn mul_c(self, m: f64) -> f64 {
        m * self
    }
    #[inline(always)]
    fn mul_add_c(self, m: f64, c: f64) -> f64 {
        m * self + c
    }
    #[inline(always)]
    fn rsub_c(self, c: f64) -> f64 {
        c - self
    }
    #[inline(always)]
    fn div_c(self, c: f64) -> f64 {
        self / c
    }
    #[inline(always)]
    fn rdiv_c(self, c: f64) -> f64 {
        c / self
    }
    #[inline(always)]
    fn square(self) -> f64 {
        self * self
    }
    #[inline(always)]
    fn cube(self) -> f64 {
        self * self * self
    }
    #[inline(always)]
    fn pow_i(self, n: i32) -> f64 {
        self.powi(n)
    }
    #[inline(always)]
    fn pow_c(self, c: f64) -> f64 {
        self.powf(c)
    }
    #[inline(always)]
    fn rpow_c(self, base: f64, _ln_base: f64) -> f64 {
        base.powf(self)
    }
    #[inline(always)]
    fn sin_(self) -> f64 {
        self.sin()
    }
    #[inline(always)]
    fn cos_(self) -> f64 {
        self.cos()
    }
    #[inline(always)]
    fn tan_(self) -> f64 {
        self.tan()
    }
    #[inline(always)]
    fn exp_(self) -> f64 {
        self.exp()
    }
    #[inline(always)]
    fn ln_(self) -> f64 {
        self.ln()
    }
    #[inline(always)]
    fn sqrt_(self) -> f64 {
        self.sqrt()
    }
    #[inline(always)]
    fn tanh_(self) -> f64 {
        self.tanh()
    }
    #[inline(always)]
    fn sinh_(self) -> f64 {
        self.sinh()
    }
    #[inline(always)]
    fn cosh_(self) -> f64 {
        self.cosh()
    }
    #[inline(always)]
    fn atan_(self) -> f64 {
        self.atan()
    }
    #[inline(always)]
    fn asin_(self) -> f64 {
        self.asin()
    }
    #[inline(always)]
    fn acos_(self) -> f64 {
        self.acos()
    }
    #[inline(always)]
    fn abs_(self) -> f64 {
        self.abs()
    }
}

/// Fixed-size evaluation stack. Indices are masked with `N - 1`, which proves
/// them in bounds, so no panic path is compiled into the loop.
pub(super) trait Stack<T>: Sized {
    fn new() -> Self;
    fn put(&mut self, i: usize, t: T);
    fn get(&self, i: usize) -> T;
}

pub(super) struct ValueStack<const N: usize>([f64; N]);

impl<const N: usize> Stack<f64> for ValueStack<N> {
    #[inline(always)]
    fn new() -> Self {
        ValueStack([0.0; N])
    }
    #[inline(always)]
    fn put(&mut self, i: usize, t: f64) {
        self.0[i & (N - 1)] = t;
    }
    #[inline(always)]
    fn get(&self, i: usize) -> f64 {
        self.0[i & (N - 1)]
    }
}

/// Jets stored field by field: copying whole 24-byte jets made the compiler
/// emit 16-byte loads straddling two earlier stores, which defeats
/// store-to-load forwarding and slowed every push down measurably.
pub(super) struct JetStack<const N: usize> {
    v: [f64; N],
    d1: [f64; N],
    d2: [f64; N],
}

impl<const N: usize> Stack<Jet> for JetStack<N> {
    #[inline(always)]
    fn new() -> Self {
        JetStack {
            v: [0.0; N],
            d1: [0.0; N],
            d2: [0.0; N],
        }
    }
    #[inline(always)]
    fn put(&mut self, i: usize, t: Jet) {
        let i = i & (N - 1);
        self.v[i] = t.v;
        self.d1[i] = t.d1;
        self.d2[i] = t.d2;
    }
    #[inline(always)]
    fn get(&self, i: usize) -> Jet {
        let i = i & (N - 1);
        Jet {
            v: self.v[i],
            d1: self.d1[i],
            d2: self.d2[i],
        }
    }
}

/// A truncated Taylor jet: a value and its first two derivatives in `x`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(super) struct Jet {
    pub(super) v: f64,
    pub(super) d1: f64,
    pub(super) d2: f64,
}

impl Jet {
    /// `g(self)` given `g`, `g'` and `g''` at `self.v` (chain rule to second order).
    #[inline(always)]
    fn chain(self, g: f64, g1: f64, g2: f64) -> Jet {
        Jet {
            v: g,
            d1: g1 * self.d1,
            d2: g2 * (self.d1 * self.d1) + g1 * self.d2,
        }
    }

    #[inline(always)]
    fn scale(self, v: f64, k: f64) -> Jet {
        Jet {
            v,
            d1: k * self.d1,
            d2: k * self.d2,
        }
    }

    /// `(1 - v^2)^(-1/2)` and `1 - v^2`, the latter factored for accuracy
    /// near `|v| = 1`.
    #[inline(always)]
    fn arc_factor(self) -> (f64, f64) {
        let w = (1.0 - self.v) * (1.0 + self.v);
        (1.0 / w.sqrt(), w)
    }
}

impl Scalar for Jet {
    type Stack<const N: usize> = JetStack<N>;
    const ZERO: Jet = Jet {
        v: 0.0,
        d1: 0.0,
        d2: 0.0,
    };
    #[inline(always)]
    fn constant(c: f64) -> Jet {
        Jet {
            v: c,
            d1: 0.0,
            d2: 0.0,
        }
    }
    #[inline(always)]
    fn leaf(m: f64, c: f64, x: f64) -> Jet {
        Jet {
            v: m * x + c,
            d1: m,
            d2: 0.0,
        }
    }
    #[inline(always)]
    fn plus(self, o: Jet) -> Jet {
        Jet {
            v: self.v + o.v,
            d1: self.d1 + o.d1,
            d2: self.d2 + o.d2,
        }
    }
    #[inline(always)]
    fn minus(self, o: Jet) -> Jet {
        Jet {
            v: self.v - o.v,
            d1: self.d1 - o.d1,
            d2: self.d2 - o.d2,
        }
    }
    #[inline(always)]
    fn times(self, o: Jet) -> Jet {
        // Grouped symmetrically so that a*b and b*a round identically.
        Jet {
            v: self.v * o.v,
            d1: self.d1 * o.v + self.v * o.d1,
            d2: (self.d2 * o.v + self.v * o.d2) + 2.0 * (self.d1 * o.d1),
        }
    }
    #[inline(always)]
    fn divide(self, o: Jet) -> Jet {
        // From a = q*b: q' = (a' - q b')/b, q'' = (a'' - 2 q' b' - q b'')/b.
        let q = self.v / o.v;
        let r = 1.0 / o.v;
        let d1 = (self.d1 - q * o.d1) * r;
        Jet {
            v: q,
            d1,
            d2: (self.d2 - 2.0 * d1 * o.d1 - q * o.d2) * r,
        }
    }
    #[inline(always)]
    fn power(self, o: Jet) -> Jet {
        // u^v = exp(v ln u): differentiate p = v ln u, then f' = f p',
        // f'' = f (p'' + p'^2). The value itself is powf, as in `eval`.
        let f = self.v.powf(o.v);
        let p = o.times(self.ln_());
        Jet {
            v: f,
            d1: f * p.d1,
            d2: f * (p.d2 + p.d1 * p.d1),
        }
    }
    #[inline(always)]
    fn negate(self) -> Jet {
        Jet {
            v: -self.v,
            d1: -self.d1,
            d2: -self.d2,
        }
    }
    #[inline(always)]
    fn add_c(self, c: f64) -> Jet {
        Jet {
            v: self.v + c,
            ..self
        }
    }
    #[inline(always)]
    fn mul_c(self, m: f64) -> Jet {
        self.scale(m * self.v, m)
    }
    #[inline(always)]
    fn mul_add_c(self, m: f64, c: f64) -> Jet {
        self.scale(m * self.v + c, m)
    }
    #[inline(always)]
    fn rsub_c(self, c: f64) -> Jet {
        self.scale(c - self.v, -1.0)
    }
    #[inline(always)]
    fn div_c(self, c: f64) -> Jet {
        Jet {
            v: self.v / c,
            d1: self.d1 / c,
            d2: self.d2 / c,
        }
    }
    #[inline(always)]
    fn rdiv_c(self, c: f64) -> Jet {
        // f = c/u: f' = -f t, f'' = f (2 t^2 - u''/u) with t = u'/u.
        let f = c / self.v;
        let t = self.d1 / self.v;
        Jet {
            v: f,
            d1: -f * t,
            d2: f * (2.0 * t * t - self.d2 / self.v),
        }
    }
    #[inline(always)]
    fn square(self) -> Jet {
        Jet {
            v: self.v * self.v,
            d1: 2.0 * self.v * self.d1,
            d2: 2.0 * (self.d1 * self.d1 + self.v * self.d2),
        }
    }
    #[inline(always)]
    fn cube(self) -> Jet {
        let v2 = self.v * self.v;
        self.chain(v2 * self.v, 3.0 * v2, 6.0 * self.v)
    }
    #[inline(always)]
    fn pow_i(self, n: i32) -> Jet {
        let f = self.v.powi(n);
        let (p1, p2) = match n {
            0 => return self.chain(f, 0.0, 0.0),
            1 => return self.chain(f, 1.0, 0.0),
            // u^(n-2) first keeps u = 0 exact (0^0 = 1 for n = 2).
            2.. => {
                let p2 = self.v.powi(n - 2);
                (p2 * self.v, p2)
            }
            // Negative n: dividing by u yields the right infinities at u = 0.
            _ => {
                let p1 = f / self.v;
                (p1, p1 / self.v)
            }
        };
        let nf = f64::from(n);
        self.chain(f, nf * p1, nf * (nf - 1.0) * p2)
    }
    #[inline(always)]
    fn pow_c(self, c: f64) -> Jet {
        let f = self.v.powf(c);
        let (p1, p2) = if self.v != 0.0 && f.is_finite() {
            let p1 = f / self.v;
            (p1, p1 / self.v)
        } else {
            // At u = 0 the quotients would be 0/0; powf gives the limits.
            (self.v.powf(c - 1.0), self.v.powf(c - 2.0))
        };
        self.chain(f, c * p1, c * (c - 1.0) * p2)
    }
    #[inline(always)]
    fn rpow_c(self, base: f64, ln_base: f64) -> Jet {
        let f = base.powf(self.v);
        let g1 = ln_base * f;
        self.chain(f, g1, ln_base * g1)
    }
    #[inline(always)]
    fn sin_(self) -> Jet {
        let (s, c) = self.v.sin_cos();
        self.chain(s, c, -s)
    }
    #[inline(always)]
    fn cos_(self) -> Jet {
        let (s, c) = self.v.sin_cos();
        self.chain(c, -s, -c)
    }
    #[inline(always)]
    fn tan_(self) -> Jet {
        let t = self.v.tan();
        let g1 = 1.0 + t * t;
        self.chain(t, g1, 2.0 * t * g1)
    }
    #[inline(always)]
    fn exp_(self) -> Jet {
        let e = self.v.exp();
        self.chain(e, e, e)
    }
    #[inline(always)]
    fn ln_(self) -> Jet {
        let r = 1.0 / self.v;
        self.chain(self.v.ln(), r, -r * r)
    }
    #[inline(always)]
    fn sqrt_(self) -> Jet {
        let s = self.v.sqrt();
        let g1 = 0.5 / s;
        self.chain(s, g1, -0.5 * g1 / self.v)
    }
    #[inline(always)]
    fn tanh_(self) -> Jet {
        let t = self.v.tanh();
        let g1 = 1.0 - t * t;
        self.chain(t, g1, -2.0 * t * g1)
    }
    #[inline(always)]
    fn sinh_(self) -> Jet {
        let (s, c) = (self.v.sinh(), self.v.cosh());
        self.chain(s, c, s)
    }
    #[inline(always)]
    fn cosh_(self) -> Jet {
        let (s, c) = (self.v.sinh(), self.v.cosh());
        self.chain(c, s, c)
    }
    #[inline(always)]
    fn atan_(self) -> Jet {
        let g1 = 1.0 / (1.0 + self.v * self.v);
        self.chain(self.v.atan(), g1, -2.0 * self.v * g1 * g1)
    }
    #[inline(always)]
    fn asin_(self) -> Jet {
        let (r, w) = self.arc_factor();
        self.chain(self.v.asin(), r, self.v * r / w)
    }
    #[inline(always)]
    fn acos_(self) -> Jet {
        let (r, w) = self.arc_factor();
        self.chain(self.v.acos(), -r, -self.v * r / w)
    }
    #[inline(always)]
    fn abs_(self) -> Jet {
        // The derivative at 0 is taken as 0 (the midpoint of the subgradient).
        let s = f64::from(i8::from(self.v > 0.0) - i8::from(self.v < 0.0));
        self.chain(self.v.abs(), s, 0.0)
    }
}

/// Runs `tape` at `x` on a fixed stack of `N` slots (a power of two, at least
/// the tape's need). The running value lives in a local so that chains of
/// unary steps never touch memory. `hook(i, t_in, s_in, out)` sees every step
/// (for binary steps `s_in` is the popped operand, otherwise `t_in` again);
/// the hot paths pass a no-op that compiles away.
#[inline(always)]
pub(super) fn run<T: Scalar, const N: usize>(
    tape: &[Op],
    x: f64,
    mut hook: impl FnMut(usize, T, T, T),
) -> T {
    const { assert!(N.is_power_of_two()) };
    let mut stack = T::Stack::<N>::new();
    let mut sp = 0usize;
    let mut t = T::ZERO;
    for (i, op) in tape.iter().enumerate() {
        let t_in = t;
        let mut s_in = t;
        macro_rules! push {
            ($e:expr) => {{
                stack.put(sp, t);
                sp += 1;
                $e
            }};
        }
        macro_rules! pop {
            () => {{
                sp -= 1;
                s_in = stack.get(sp);
                s_in
            }};
        }
        t = match *op {
            Op::Const(c) => push!(T::constant(c)),
            Op::Leaf(m, c) => push!(T::leaf(m, c, x)),
            Op::Add => pop!().plus(t),
            Op::Sub => pop!().minus(t),
            Op::RSub => t.minus(pop!()),
            Op::Mul => pop!().times(t),
            Op::Div => pop!().divide(t),
            Op::RDiv => t.divide(pop!()),
            Op::Pow => pop!().power(t),
            Op::RPow => t.power(pop!()),
            Op::AddX(m, c) => t.plus(T::leaf(m, c, x)),
            Op::SubX(m, c) => t.minus(T::leaf(m, c, x)),
            Op::RSubX(m, c) => T::leaf(m, c, x).minus(t),
            Op::MulX(m, c) => t.times(T::leaf(m, c, x)),
            Op::DivX(m, c) => t.divide(T::leaf(m, c, x)),
            Op::RDivX(m, c) => T::leaf(m, c, x).divide(t),
            Op::Neg => t.negate(),
            Op::AddC(c) => t.add_c(c),
            Op::MulC(m) => t.mul_c(m),
            Op::MulAddC(m, c) => t.mul_add_c(m, c),
            Op::RSubC(c) => t.rsub_c(c),
            Op::DivC(c) => t.div_c(c),
            Op::RDivC(c) => t.rdiv_c(c),
            Op::Square => t.square(),
            Op::Cube => t.cube(),
            Op::PowI(n) => t.pow_i(n),
            Op::PowC(c) => t.pow_c(c),
            Op::RPowC(b, lb) => t.rpow_c(b, lb),
            Op::Sin => t.sin_(),
            Op::Cos => t.cos_(),
            Op::Tan => t.tan_(),
            Op::Exp => t.exp_(),
            Op::Ln => t.ln_(),
            Op::Sqrt => t.sqrt_(),
            Op::Tanh => t.tanh_(),
            Op::Sinh => t.sinh_(),
            Op::Cosh => t.cosh_(),
            Op::Atan => t.atan_(),
            Op::Asin => t.asin_(),
            Op::Acos => t.acos_(),
            Op::Abs => t.abs_(),
        };
        hook(i, t_in, s_in, t);
    }
    t
}
