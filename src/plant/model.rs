//! A plant's dynamics in n dimensions: a discrete map `x+ = f(x, u)` or an
//! ODE `dx/dt = F(x, u)` discretised by classical Runge-Kutta (RK4) over `dt`
//! in `substeps` equal steps, both written as expressions in the state and
//! control names ([`Tape`]).
//!
//! Derivatives of the discretised map are exact: the map, integrator
//! included, runs on [`Dual`] (Jacobian) or [`Jet`] (Jacobian and second
//! derivatives) numbers in the `n + m` variables `(x, u)`, so that what is
//! differentiated is the very sequence of operations that [`Model::eval`]
//! performs on plain numbers (forward-mode automatic differentiation; no
//! finite differences).

// Index loops read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

use super::expr::program::Tape;
use crate::math::ad::{Dual, Jet, Num};
use crate::vector::{MAX_CONTROLS, MAX_STATES};

/// The most variables `(x, u)` of a map.
pub const MAX_VARS: usize = MAX_STATES + MAX_CONTROLS;

/// How the expressions define the step.
#[derive(Clone, Debug, PartialEq)]
pub enum Dynamics {
    /// The expressions are `x+ = f(x, u)`.
    Map,
    /// The expressions are `dx/dt`; one step integrates over `dt` with
    /// `substeps` RK4 steps.
    Ode { dt: f64, substeps: usize },
}

/// `x+ = f(x, u)` for n states and m controls.
#[derive(Clone, Debug, PartialEq)]
pub struct Model {
    n: usize,
    m: usize,
    tapes: Vec<Tape>,
    dynamics: Dynamics,
}

/// Calls `$f::<D>($args)` with `D = $d` as a compile-time constant (2..=12).
macro_rules! with_vars {
    ($d:expr, $f:ident::<D>($($arg:expr),*)) => {
        match $d {
            2 => $f::<2>($($arg),*),
            3 => $f::<3>($($arg),*),
            4 => $f::<4>($($arg),*),
            5 => $f::<5>($($arg),*),
            6 => $f::<6>($($arg),*),
            7 => $f::<7>($($arg),*),
            8 => $f::<8>($($arg),*),
            9 => $f::<9>($($arg),*),
            10 => $f::<10>($($arg),*),
            11 => $f::<11>($($arg),*),
            12 => $f::<12>($($arg),*),
            d => unreachable!("{d} variables: a model has 2 to {MAX_VARS}"),
        }
    };
}

impl Model {
    /// A model of `tapes.len()` states and `m` controls (`1 <= n <= 8`,
    /// `1 <= m <= 4`, checked by the plant file's parser).
    pub fn new(tapes: Vec<Tape>, m: usize, dynamics: Dynamics) -> Model {
        let n = tapes.len();
        assert!((1..=MAX_STATES).contains(&n) && (1..=MAX_CONTROLS).contains(&m));
        Model {
            n,
            m,
            tapes,
            dynamics,
        }
    }

    /// States n.
    pub fn states(&self) -> usize {
        self.n
    }

    /// Controls m.
    pub fn controls(&self) -> usize {
        self.m
    }

    /// The expressions (of `f`, or of `dx/dt`).
    pub fn tapes(&self) -> &[Tape] {
        &self.tapes
    }

    pub fn dynamics(&self) -> &Dynamics {
        &self.dynamics
    }

    /// `x+ = f(x, u)` into `out` (n entries) on any number type.
    pub fn eval<T: Num>(&self, x: &[T], u: &[T], out: &mut [T]) {
        // Work arrays of n + m entries, not of the most a model may have:
        // filling those with numbers that carry second derivatives costs
        // more than the expressions of a small plant.
        macro_rules! sized {
            ($($v:literal)*) => {
                match self.n + self.m {
                    $($v => self.eval_sized::<T, $v>(x, u, out),)*
                    d => unreachable!("{d} variables: a model has 2 to {MAX_VARS}"),
                }
            };
        }
        sized!(2 3 4 5 6 7 8 9 10 11 12)
    }

    /// [`Model::eval`] with work arrays of `V >= n + m` entries.
    #[inline(always)]
    fn eval_sized<T: Num, const V: usize>(&self, x: &[T], u: &[T], out: &mut [T]) {
        let (n, m) = (self.n, self.m);
        let zero = T::constant(0.0);
        let mut vars = [zero; V];
        vars[n..n + m].copy_from_slice(&u[..m]);
        match self.dynamics {
            Dynamics::Map => {
                vars[..n].copy_from_slice(&x[..n]);
                for (o, t) in out.iter_mut().zip(&self.tapes) {
                    *o = t.eval(&vars);
                }
            }
            Dynamics::Ode { dt, substeps } => {
                let h = dt / substeps as f64;
                let mut y = [zero; V];
                y[..n].copy_from_slice(&x[..n]);
                let (mut k1, mut k2, mut k3, mut k4) = ([zero; V], [zero; V], [zero; V], [zero; V]);
                for _ in 0..substeps {
                    self.rhs(&mut vars, &y[..n], &mut k1);
                    let mid: [T; V] = std::array::from_fn(|i| {
                        if i < n {
                            y[i] + k1[i].scale(0.5 * h)
                        } else {
                            zero
                        }
                    });
                    self.rhs(&mut vars, &mid[..n], &mut k2);
                    let mid: [T; V] = std::array::from_fn(|i| {
                        if i < n {
                            y[i] + k2[i].scale(0.5 * h)
                        } else {
                            zero
                        }
                    });
                    self.rhs(&mut vars, &mid[..n], &mut k3);
                    let end: [T; V] =
                        std::array::from_fn(|i| if i < n { y[i] + k3[i].scale(h) } else { zero });
                    self.rhs(&mut vars, &end[..n], &mut k4);
                    for i in 0..n {
                        let sum = (k1[i] + k4[i]) + (k2[i] + k3[i]).scale(2.0);
                        y[i] = y[i] + sum.scale(h / 6.0);
                    }
                }
                out[..n].copy_from_slice(&y[..n]);
            }
        }
    }

    /// `dx/dt` at state `y` with the controls already in `vars[n..]`.
    #[inline]
    fn rhs<T: Num, const V: usize>(&self, vars: &mut [T; V], y: &[T], out: &mut [T; V]) {
        vars[..self.n].copy_from_slice(y);
        for (o, t) in out.iter_mut().zip(&self.tapes) {
            *o = t.eval(&vars[..]);
        }
    }

    /// `f(x, u)` on plain numbers.
    pub fn f(&self, x: &[f64], u: &[f64], out: &mut [f64]) {
        self.eval(x, u, out);
    }

    /// `f(x, u)` and its Jacobian: `jac[i * d + j] = d f_i / d v_j` with
    /// `v = (x, u)`, `d = n + m`.
    pub fn jacobian(&self, x: &[f64], u: &[f64], f: &mut [f64], jac: &mut [f64]) {
        with_vars!(self.n + self.m, jacobian_d::<D>(self, x, u, f, jac));
    }

    /// `f(x, u)`, its Jacobian (as [`Model::jacobian`]) and its second
    /// derivatives: `hess[(i * d + j) * d + l] = d2 f_i / d v_j d v_l`.
    pub fn derivs(&self, x: &[f64], u: &[f64], f: &mut [f64], jac: &mut [f64], hess: &mut [f64]) {
        with_vars!(self.n + self.m, derivs_d::<D>(self, x, u, f, jac, hess));
    }

    /// `f(x, u)` and its first and second derivatives in the controls only:
    /// `fu[i * m + j] = d f_i / d u_j`, `fuu[(i * m + j) * m + l] = d2 f_i /
    /// d u_j d u_l`. Forward-mode derivatives are computed entry by entry,
    /// so these are the numbers [`Model::derivs`] gives for them, at a
    /// fraction of its cost where m is smaller than n + m.
    pub fn control_derivs(
        &self,
        x: &[f64],
        u: &[f64],
        f: &mut [f64],
        fu: &mut [f64],
        fuu: &mut [f64],
    ) {
        match self.m {
            1 => control_derivs_m::<1>(self, x, u, f, fu, fuu),
            2 => control_derivs_m::<2>(self, x, u, f, fu, fuu),
            3 => control_derivs_m::<3>(self, x, u, f, fu, fuu),
            4 => control_derivs_m::<4>(self, x, u, f, fu, fuu),
            m => unreachable!("{m} controls: a model has 1 to {MAX_CONTROLS}"),
        }
    }
}

/// `f(x, u)` and its derivatives in the controls only (as [`Model::control_derivs`]).
fn control_derivs_m<const M: usize>(
    model: &Model,
    x: &[f64],
    u: &[f64],
    f: &mut [f64],
    fu: &mut [f64],
    fuu: &mut [f64],
) {
    let n = model.n;
    let mut xs = [Jet::<M>::constant(0.0); MAX_STATES];
    for i in 0..n {
        xs[i] = Jet::constant(x[i]);
    }
    let us: [Jet<M>; M] = std::array::from_fn(|j| Jet::var(u[j], j));
    let mut out = [Jet::<M>::constant(0.0); MAX_STATES];
    model.eval(&xs[..n], &us, &mut out[..n]);
    for i in 0..n {
        f[i] = out[i].v;
        fu[i * M..(i + 1) * M].copy_from_slice(&out[i].g);
        for j in 0..M {
            fuu[(i * M + j) * M..(i * M + j + 1) * M].copy_from_slice(&out[i].h[j]);
        }
    }
}

fn seeds<T: Num, const D: usize>(
    model: &Model,
    x: &[f64],
    u: &[f64],
    var: impl Fn(f64, usize) -> T,
) -> ([T; MAX_STATES], [T; MAX_CONTROLS]) {
    let zero = T::constant(0.0);
    let mut xs = [zero; MAX_STATES];
    let mut us = [zero; MAX_CONTROLS];
    for i in 0..model.n {
        xs[i] = var(x[i], i);
    }
    for j in 0..model.m {
        us[j] = var(u[j], model.n + j);
    }
    (xs, us)
}

fn jacobian_d<const D: usize>(model: &Model, x: &[f64], u: &[f64], f: &mut [f64], jac: &mut [f64]) {
    let (xs, us) = seeds::<Dual<D>, D>(model, x, u, Dual::var);
    let mut out = [Dual::<D>::constant(0.0); MAX_STATES];
    model.eval(&xs[..model.n], &us[..model.m], &mut out[..model.n]);
    for i in 0..model.n {
        f[i] = out[i].v;
        jac[i * D..(i + 1) * D].copy_from_slice(&out[i].g);
    }
}

fn derivs_d<const D: usize>(
    model: &Model,
    x: &[f64],
    u: &[f64],
    f: &mut [f64],
    jac: &mut [f64],
    hess: &mut [f64],
) {
    let (xs, us) = seeds::<Jet<D>, D>(model, x, u, Jet::var);
    let mut out = [Jet::<D>::constant(0.0); MAX_STATES];
    model.eval(&xs[..model.n], &us[..model.m], &mut out[..model.n]);
    for i in 0..model.n {
        f[i] = out[i].v;
        jac[i * D..(i + 1) * D].copy_from_slice(&out[i].g);
        for j in 0..D {
            hess[(i * D + j) * D..(i * D + j + 1) * D].copy_from_slice(&out[i].h[j]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reactor() -> Model {
        let names = ["cA", "cB", "u"];
        let t = |s: &str| Tape::parse(s, &names, 3, &[]).unwrap();
        Model::new(
            vec![
                t("-50*cA - 100*cA^2 + (1 - cA)*u"),
                t("50*cA - 100*cB - cB*u"),
            ],
            1,
            Dynamics::Ode {
                dt: 0.001,
                substeps: 1,
            },
        )
    }

    #[test]
    fn control_derivatives_are_the_full_derivatives_control_entries() {
        let names = ["p", "v", "a", "b"];
        let t = |s: &str| Tape::parse(s, &names, 4, &[]).unwrap();
        let map = Model::new(
            vec![
                t("p + 0.1*sin(v*a) - b^2"),
                t("v*exp(-a*b) + p*a/(1 + b^2)"),
            ],
            2,
            Dynamics::Map,
        );
        let cases: [(&Model, &[f64], &[f64]); 2] = [
            (&reactor(), &[0.5, 0.05], &[20.0]),
            (&map, &[0.3, -1.2], &[0.7, -0.4]),
        ];
        for (model, x, u) in cases {
            let (n, m) = (x.len(), u.len());
            let d = n + m;
            let (mut f, mut jac, mut hess) = ([0.0; 2], [0.0; 8], [0.0; 32]);
            model.derivs(x, u, &mut f[..n], &mut jac[..n * d], &mut hess[..n * d * d]);
            let (mut fc, mut fu, mut fuu) = ([0.0; 2], [0.0; 4], [0.0; 8]);
            model.control_derivs(x, u, &mut fc[..n], &mut fu[..n * m], &mut fuu[..n * m * m]);
            assert_eq!(f, fc);
            for i in 0..n {
                for j in 0..m {
                    assert_eq!(fu[i * m + j], jac[i * d + n + j]);
                    for l in 0..m {
                        assert_eq!(fuu[(i * m + j) * m + l], hess[(i * d + n + j) * d + n + l]);
                    }
                }
            }
        }
    }

    #[test]
    fn rk4_derivatives_match_finite_differences_and_values_bit_for_bit() {
        let m = reactor();
        let (x, u) = ([0.5, 0.05], [20.0]);
        let mut f = [0.0; 2];
        m.f(&x, &u, &mut f);
        let (mut f2, mut jac, mut hess) = ([0.0; 2], [0.0; 6], [0.0; 18]);
        m.derivs(&x, &u, &mut f2, &mut jac, &mut hess);
        assert_eq!(f, f2);
        let mut jac1 = [0.0; 6];
        m.jacobian(&x, &u, &mut f2, &mut jac1);
        assert_eq!(jac, jac1);
        let eval = |v: [f64; 3]| {
            let mut o = [0.0; 2];
            m.f(&v[..2], &v[2..], &mut o);
            o
        };
        let v0 = [x[0], x[1], u[0]];
        for j in 0..3 {
            let h = 1e-6 * (1.0 + v0[j].abs());
            let (mut p, mut q) = (v0, v0);
            p[j] += h;
            q[j] -= h;
            let (fp, fq) = (eval(p), eval(q));
            for i in 0..2 {
                let fd = (fp[i] - fq[i]) / (2.0 * h);
                assert!(
                    (jac[i * 3 + j] - fd).abs() < 1e-7,
                    "d f{i}/d v{j}: {} vs {fd}",
                    jac[i * 3 + j]
                );
            }
            for l in 0..3 {
                let hl = 1e-4 * (1.0 + v0[l].abs());
                let (mut a, mut b) = (v0, v0);
                a[l] += hl;
                b[l] -= hl;
                let (mut ja, mut jb, mut fa) = ([0.0; 6], [0.0; 6], [0.0; 2]);
                m.jacobian(&a[..2], &a[2..], &mut fa, &mut ja);
                m.jacobian(&b[..2], &b[2..], &mut fa, &mut jb);
                for i in 0..2 {
                    let fd = (ja[i * 3 + j] - jb[i * 3 + j]) / (2.0 * hl);
                    let exact = hess[(i * 3 + j) * 3 + l];
                    assert!(
                        (exact - fd).abs() < 1e-6 * (1.0 + fd.abs()),
                        "d2 f{i}/d v{j} d v{l}: {exact} vs {fd}"
                    );
                }
            }
        }
    }
}
