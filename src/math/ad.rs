//! Forward-mode automatic differentiation in several variables: [`Dual`]
//! (value and gradient) and [`Jet`] (value, gradient and Hessian), both of a
//! compile-time number of variables `D`, and the [`Num`] trait that lets one
//! piece of code (a plant's expressions, an integrator step) run on plain
//! `f64` values and on either kind of derivative carrier.
//!
//! Every operation computes its value part with exactly the `f64`
//! operations the plain `f64` implementation uses, so a value computed on a
//! jet equals the plain value bit for bit, and a line search on plain values
//! agrees with the Newton step computed on jets.

// Index loops read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

use std::ops::{Add, Div, Mul, Neg, Sub};

/// Arithmetic a differentiable computation needs.
pub trait Num:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// Derivative order carried: 0 (`f64`), 1 ([`Dual`]) or 2 ([`Jet`]).
    const ORDER: u8;
    /// A constant (zero derivatives).
    fn constant(c: f64) -> Self;
    /// The value part.
    fn value(&self) -> f64;
    /// `g(self)` given `g`, `g'` and `g''` at the value (the chain rule).
    fn chain(self, g: f64, g1: f64, g2: f64) -> Self;
    /// `k * self`.
    fn scale(self, k: f64) -> Self;
    /// `self + c`.
    fn add_c(self, c: f64) -> Self;
    /// `self ^ o` for a non-constant exponent: `powf` in value, `exp(o ln
    /// self)` in its derivatives (which need `self > 0`).
    fn pow(self, o: Self) -> Self;
}

impl Num for f64 {
    const ORDER: u8 = 0;
    #[inline(always)]
    fn constant(c: f64) -> f64 {
        c
    }
    #[inline(always)]
    fn value(&self) -> f64 {
        *self
    }
    #[inline(always)]
    fn chain(self, g: f64, _: f64, _: f64) -> f64 {
        g
    }
    #[inline(always)]
    fn scale(self, k: f64) -> f64 {
        k * self
    }
    #[inline(always)]
    fn add_c(self, c: f64) -> f64 {
        self + c
    }
    #[inline(always)]
    fn pow(self, o: f64) -> f64 {
        self.powf(o)
    }
}

/// A value and its gradient in `D` variables.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dual<const D: usize> {
    pub v: f64,
    pub g: [f64; D],
}

impl<const D: usize> Dual<D> {
    /// Variable `i` at value `v` (gradient the i-th unit vector).
    pub fn var(v: f64, i: usize) -> Self {
        let mut g = [0.0; D];
        g[i] = 1.0;
        Dual { v, g }
    }
}

impl<const D: usize> Add for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        let mut g = self.g;
        for (a, b) in g.iter_mut().zip(&o.g) {
            *a += b;
        }
        Dual { v: self.v + o.v, g }
    }
}

impl<const D: usize> Sub for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        let mut g = self.g;
        for (a, b) in g.iter_mut().zip(&o.g) {
            *a -= b;
        }
        Dual { v: self.v - o.v, g }
    }
}

impl<const D: usize> Mul for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        let mut g = [0.0; D];
        for i in 0..D {
            g[i] = self.g[i] * o.v + self.v * o.g[i];
        }
        Dual { v: self.v * o.v, g }
    }
}

impl<const D: usize> Div for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        let q = self.v / o.v;
        let r = 1.0 / o.v;
        let mut g = [0.0; D];
        for i in 0..D {
            g[i] = (self.g[i] - q * o.g[i]) * r;
        }
        Dual { v: q, g }
    }
}

impl<const D: usize> Neg for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        Dual {
            v: -self.v,
            g: self.g.map(|x| -x),
        }
    }
}

impl<const D: usize> Num for Dual<D> {
    const ORDER: u8 = 1;
    #[inline(always)]
    fn constant(c: f64) -> Self {
        Dual { v: c, g: [0.0; D] }
    }
    #[inline(always)]
    fn value(&self) -> f64 {
        self.v
    }
    #[inline(always)]
    fn chain(self, g: f64, g1: f64, _: f64) -> Self {
        Dual {
            v: g,
            g: self.g.map(|x| g1 * x),
        }
    }
    #[inline(always)]
    fn scale(self, k: f64) -> Self {
        Dual {
            v: k * self.v,
            g: self.g.map(|x| k * x),
        }
    }
    #[inline(always)]
    fn add_c(self, c: f64) -> Self {
        Dual {
            v: self.v + c,
            g: self.g,
        }
    }
    #[inline(always)]
    fn pow(self, o: Self) -> Self {
        let f = self.v.powf(o.v);
        let r = 1.0 / self.v;
        let ln = self.v.ln();
        let mut g = [0.0; D];
        for i in 0..D {
            // d(o ln s) = o' ln s + o s'/s, grouped as the jet groups it.
            g[i] = f * (o.g[i] * ln + o.v * (r * self.g[i]));
        }
        Dual { v: f, g }
    }
}

/// A value, its gradient and its Hessian (full, symmetric) in `D` variables.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Jet<const D: usize> {
    pub v: f64,
    pub g: [f64; D],
    pub h: [[f64; D]; D],
}

impl<const D: usize> Jet<D> {
    /// Variable `i` at value `v`.
    pub fn var(v: f64, i: usize) -> Self {
        let mut j = Jet::constant(v);
        j.g[i] = 1.0;
        j
    }
}

impl<const D: usize> Add for Jet<D> {
    type Output = Self;
    #[inline(always)]
    fn add(mut self, o: Self) -> Self {
        self.v += o.v;
        for i in 0..D {
            self.g[i] += o.g[i];
            for j in 0..D {
                self.h[i][j] += o.h[i][j];
            }
        }
        self
    }
}

impl<const D: usize> Sub for Jet<D> {
    type Output = Self;
    #[inline(always)]
    fn sub(mut self, o: Self) -> Self {
        self.v -= o.v;
        for i in 0..D {
            self.g[i] -= o.g[i];
            for j in 0..D {
                self.h[i][j] -= o.h[i][j];
            }
        }
        self
    }
}

impl<const D: usize> Mul for Jet<D> {
    type Output = Self;
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        let mut out = Jet::constant(self.v * o.v);
        for i in 0..D {
            out.g[i] = self.g[i] * o.v + self.v * o.g[i];
            for j in 0..D {
                out.h[i][j] = (self.h[i][j] * o.v + self.v * o.h[i][j])
                    + (self.g[i] * o.g[j] + self.g[j] * o.g[i]);
            }
        }
        out
    }
}

impl<const D: usize> Div for Jet<D> {
    type Output = Self;
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        // From a = q b: q' = (a' - q b')/b, q'' = (a'' - q' b'^T - b' q'^T - q b'')/b.
        let q = self.v / o.v;
        let r = 1.0 / o.v;
        let mut out = Jet::constant(q);
        for i in 0..D {
            out.g[i] = (self.g[i] - q * o.g[i]) * r;
        }
        for i in 0..D {
            for j in 0..D {
                out.h[i][j] =
                    (self.h[i][j] - (out.g[i] * o.g[j] + out.g[j] * o.g[i]) - q * o.h[i][j]) * r;
            }
        }
        out
    }
}

impl<const D: usize> Neg for Jet<D> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        self.scale(-1.0)
    }
}

impl<const D: usize> Num for Jet<D> {
    const ORDER: u8 = 2;
    #[inline(always)]
    fn constant(c: f64) -> Self {
        Jet {
            v: c,
            g: [0.0; D],
            h: [[0.0; D]; D],
        }
    }
    #[inline(always)]
    fn value(&self) -> f64 {
        self.v
    }
    #[inline(always)]
    fn chain(self, g: f64, g1: f64, g2: f64) -> Self {
        let mut out = Jet::constant(g);
        for i in 0..D {
            out.g[i] = g1 * self.g[i];
            for j in 0..D {
                out.h[i][j] = g2 * (self.g[i] * self.g[j]) + g1 * self.h[i][j];
            }
        }
        out
    }
    #[inline(always)]
    fn scale(mut self, k: f64) -> Self {
        self.v *= k;
        for i in 0..D {
            self.g[i] *= k;
            for j in 0..D {
                self.h[i][j] *= k;
            }
        }
        self
    }
    #[inline(always)]
    fn add_c(mut self, c: f64) -> Self {
        self.v += c;
        self
    }
    #[inline(always)]
    fn pow(self, o: Self) -> Self {
        // s^o = exp(p), p = o ln s: f' = f p', f'' = f (p'' + p' p'^T).
        let f = self.v.powf(o.v);
        let r = 1.0 / self.v;
        let ln_s = self.chain(self.v.ln(), r, -r * r);
        let p = o * ln_s;
        let mut out = Jet::constant(f);
        for i in 0..D {
            out.g[i] = f * p.g[i];
            for j in 0..D {
                out.h[i][j] = f * (p.h[i][j] + p.g[i] * p.g[j]);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `x y / (1 + x^2) + sin(y)^x` on any carrier.
    fn f<T: Num>(x: T, y: T) -> T {
        let one = T::constant(1.0);
        let s = y.chain(y.value().sin(), y.value().cos(), -y.value().sin());
        x * y / (one + x * x) + s.pow(x)
    }

    fn plain(x: f64, y: f64) -> f64 {
        f(x, y)
    }

    #[test]
    fn jets_match_finite_differences_and_plain_values_bit_for_bit() {
        for &(x, y) in &[(0.7, 1.1), (-1.3, 0.4), (2.0, 2.5)] {
            let j = f(Jet::<2>::var(x, 0), Jet::<2>::var(y, 1));
            let d = f(Dual::<2>::var(x, 0), Dual::<2>::var(y, 1));
            assert_eq!(j.v.to_bits(), plain(x, y).to_bits());
            assert_eq!(d.v.to_bits(), plain(x, y).to_bits());
            let h = 1e-5;
            let fx = (plain(x + h, y) - plain(x - h, y)) / (2.0 * h);
            let fy = (plain(x, y + h) - plain(x, y - h)) / (2.0 * h);
            assert!((j.g[0] - fx).abs() < 1e-8 && (j.g[1] - fy).abs() < 1e-8);
            assert_eq!(j.g, d.g);
            let fxx = (plain(x + h, y) - 2.0 * plain(x, y) + plain(x - h, y)) / (h * h);
            let fyy = (plain(x, y + h) - 2.0 * plain(x, y) + plain(x, y - h)) / (h * h);
            let fxy = (plain(x + h, y + h) - plain(x + h, y - h) - plain(x - h, y + h)
                + plain(x - h, y - h))
                / (4.0 * h * h);
            assert!((j.h[0][0] - fxx).abs() < 1e-4, "{} {fxx}", j.h[0][0]);
            assert!((j.h[1][1] - fyy).abs() < 1e-4, "{} {fyy}", j.h[1][1]);
            assert!((j.h[0][1] - fxy).abs() < 1e-4, "{} {fxy}", j.h[0][1]);
            assert_eq!(j.h[0][1], j.h[1][0]);
        }
    }
}
