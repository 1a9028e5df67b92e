//! Grid axes (uniform, [`Axis`], or on given knots, [`Knots`]) and the
//! not-a-knot tensor-product cubic spline on them (thesis Appendix E.1: the
//! spline along axis 0 of the splines along axis 1), extended beyond the
//! grid axis by axis by its quadratic Taylor polynomial at the end where
//! that bends up, by its tangent where it would bend down (module docs of
//! [`super`], "Beyond the grid").

use crate::error::{Error, Result};
use crate::math::spline::CubicSpline;

/// A uniform grid axis: `len` points `lo + j h`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Axis {
    pub lo: f64,
    pub h: f64,
    pub len: usize,
}

impl Axis {
    /// `len >= 4` points from `lo` to `hi > lo`.
    pub fn new(lo: f64, hi: f64, len: usize) -> Result<Axis> {
        if !(lo.is_finite() && hi.is_finite() && hi > lo && len >= 4) {
            return Err(Error::invalid(
                "opt grid",
                format!("axis [{lo}, {hi}] with {len} points (need a finite range, >= 4 points)"),
            ));
        }
        Ok(Axis {
            lo,
            h: (hi - lo) / (len - 1) as f64,
            len,
        })
    }

    /// Point `j`.
    #[inline]
    pub fn x(&self, j: usize) -> f64 {
        self.lo + j as f64 * self.h
    }

    /// The last point.
    #[inline]
    pub fn hi(&self) -> f64 {
        self.x(self.len - 1)
    }

    /// All points.
    pub fn points(&self) -> Vec<f64> {
        (0..self.len).map(|j| self.x(j)).collect()
    }

    /// Whether `s` lies in `[lo, hi]`.
    #[inline]
    pub fn contains(&self, s: f64) -> bool {
        s >= self.lo && s <= self.hi()
    }

    /// The piece used at `s` and the monomial vectors of the extended
    /// spline there: a piece's value is `c . v`, its derivatives `c . d1`,
    /// `c . d2` (beyond the ends the quadratic Taylor polynomial at the end,
    /// which is linear in the piece's coefficients too; where its curvature
    /// is negative, [`TensorSpline`] takes the tangent instead).
    #[inline]
    pub fn basis(&self, s: f64) -> Basis {
        let last = self.len - 2;
        let pos = (s - self.lo) / self.h;
        if pos < 0.0 {
            Basis::below(s - self.lo)
        } else if pos > (self.len - 1) as f64 {
            Basis::above(last, self.h, s - self.hi())
        } else {
            let cell = (pos.floor() as usize).min(last);
            Basis::inside(cell, s - self.x(cell))
        }
    }

    /// Where `s` lies beyond an end, the quadratic continuation's
    /// curvature there ([`TensorSpline`] takes the tangent where it is
    /// negative).
    #[inline]
    pub fn bend(&self, s: f64) -> Option<Bend> {
        let pos = (s - self.lo) / self.h;
        if pos < 0.0 {
            Some(Bend {
                curv: [0.0, 0.0, 1.0, 0.0],
                d: s - self.lo,
                end: [1.0, 0.0, 0.0, 0.0],
            })
        } else if pos > (self.len - 1) as f64 {
            let h = self.h;
            Some(Bend {
                curv: [0.0, 0.0, 1.0, 3.0 * h],
                d: s - self.hi(),
                end: [1.0, h, h * h, h * h * h],
            })
        } else {
            None
        }
    }
}

/// An axis on given knots (strictly increasing, at most [`Knots::MAX`]):
/// the adaptive grids of the spline family in several dimensions. Beyond
/// its ends a spline on it continues along its tangent (C1), not its
/// quadratic Taylor polynomial: the successors of a grid's outer states
/// leave it along the directions no control reaches, where a spline's
/// end may bend down and a quadratic continuation would make minima that
/// are not there.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Knots {
    #[serde(serialize_with = "serialize_knots")]
    x: [f64; Knots::MAX],
    len: usize,
}

fn serialize_knots<S: serde::Serializer>(
    x: &[f64; Knots::MAX],
    s: S,
) -> std::result::Result<S::Ok, S::Error> {
    serde::Serialize::serialize(&x[..], s)
}

impl Knots {
    /// The most knots an axis holds.
    pub const MAX: usize = 11;

    /// The axis on `x`: 4 to [`Knots::MAX`] strictly increasing finite knots.
    pub fn new(x: &[f64]) -> Result<Knots> {
        let ok = (4..=Knots::MAX).contains(&x.len())
            && x.iter().all(|v| v.is_finite())
            && x.windows(2).all(|w| w[1] - w[0] > 0.0);
        if !ok {
            return Err(Error::Spline(
                "knots: 4 to 11 strictly increasing finite points",
            ));
        }
        let mut k = Knots {
            x: [0.0; Knots::MAX],
            len: x.len(),
        };
        k.x[..x.len()].copy_from_slice(x);
        Ok(k)
    }

    /// The knots.
    pub fn points(&self) -> &[f64] {
        &self.x[..self.len]
    }
}

/// What the tensor spline needs of an axis.
pub trait SplineAxis: Copy + std::fmt::Debug + Send + Sync {
    /// Number of points.
    fn len(&self) -> usize;
    /// Whether it has none (never, once built).
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Its points, ascending.
    fn points_into(&self, out: &mut Vec<f64>);
    /// Whether `points_into` would give `xs` (a cached copy).
    fn same_points(&self, xs: &[f64]) -> bool;
    /// See [`Axis::basis`].
    fn basis(&self, s: f64) -> Basis;
    /// See [`Axis::bend`]; `None` where the continuation is a tangent.
    #[inline]
    fn bend(&self, _s: f64) -> Option<Bend> {
        None
    }
    /// Whether `s` lies in the axis' range.
    fn contains(&self, s: f64) -> bool;
}

impl SplineAxis for Axis {
    fn len(&self) -> usize {
        self.len
    }
    fn points_into(&self, out: &mut Vec<f64>) {
        *out = self.points();
    }
    fn same_points(&self, xs: &[f64]) -> bool {
        xs.len() == self.len && xs.first() == Some(&self.lo)
    }
    #[inline]
    fn basis(&self, s: f64) -> Basis {
        Axis::basis(self, s)
    }
    #[inline]
    fn bend(&self, s: f64) -> Option<Bend> {
        Axis::bend(self, s)
    }
    #[inline]
    fn contains(&self, s: f64) -> bool {
        Axis::contains(self, s)
    }
}

impl SplineAxis for Knots {
    fn len(&self) -> usize {
        self.len
    }
    fn points_into(&self, out: &mut Vec<f64>) {
        out.clear();
        out.extend_from_slice(self.points());
    }
    fn same_points(&self, xs: &[f64]) -> bool {
        xs == self.points()
    }
    #[inline]
    fn basis(&self, s: f64) -> Basis {
        let x = self.points();
        let last = self.len - 2;
        if s < x[0] {
            Basis::below_linear(s - x[0])
        } else if s > x[last + 1] {
            Basis::above_linear(last, x[last + 1] - x[last], s - x[last + 1])
        } else {
            let cell = x[1..=last].partition_point(|&k| k <= s);
            Basis::inside(cell, s - x[cell])
        }
    }
    #[inline]
    fn contains(&self, s: f64) -> bool {
        s >= self.x[0] && s <= self.x[self.len - 1]
    }
}

/// See [`Axis::basis`].
#[derive(Clone, Copy, Debug)]
pub struct Basis {
    pub cell: usize,
    pub v: [f64; 4],
    pub d1: [f64; 4],
    pub d2: [f64; 4],
    pub outside: bool,
}

/// Where a point lies beyond an end of an [`Axis`] by `d`: half the end
/// piece's second derivative there is `c . curv`, and `end` is the monomial
/// vector at the end.
#[derive(Clone, Copy, Debug)]
pub struct Bend {
    curv: [f64; 4],
    d: f64,
    end: [f64; 4],
}

impl Bend {
    /// `b` (the quadratic continuation) by the tangent at the end instead
    /// (C1 still).
    #[inline]
    fn flatten(&self, b: &mut Basis) {
        let d = self.d;
        for i in 0..4 {
            b.v[i] -= d * d * self.curv[i];
            b.d1[i] -= 2.0 * d * self.curv[i];
        }
        b.d2 = [0.0; 4];
    }
}

impl Basis {
    /// At `t` into piece `cell`.
    #[inline]
    fn inside(cell: usize, t: f64) -> Basis {
        Basis {
            cell,
            v: [1.0, t, t * t, t * t * t],
            d1: [0.0, 1.0, 2.0 * t, 3.0 * t * t],
            d2: [0.0, 0.0, 2.0, 6.0 * t],
            outside: false,
        }
    }

    /// `d < 0` before the first point: the first piece's quadratic Taylor
    /// polynomial there.
    #[inline]
    fn below(d: f64) -> Basis {
        Basis {
            cell: 0,
            v: [1.0, d, d * d, 0.0],
            d1: [0.0, 1.0, 2.0 * d, 0.0],
            d2: [0.0, 0.0, 2.0, 0.0],
            outside: true,
        }
    }

    /// [`Basis::below`] continued by the tangent instead (C1).
    #[inline]
    fn below_linear(d: f64) -> Basis {
        Basis {
            cell: 0,
            v: [1.0, d, 0.0, 0.0],
            d1: [0.0, 1.0, 0.0, 0.0],
            d2: [0.0; 4],
            outside: true,
        }
    }

    /// [`Basis::above`] continued by the tangent instead (C1).
    #[inline]
    fn above_linear(last: usize, h: f64, d: f64) -> Basis {
        Basis {
            cell: last,
            v: [1.0, h + d, h * h + 2.0 * h * d, h * h * h + 3.0 * h * h * d],
            d1: [0.0, 1.0, 2.0 * h, 3.0 * h * h],
            d2: [0.0; 4],
            outside: true,
        }
    }

    /// `d > 0` beyond the last point, the last piece `last` of width `h`:
    /// its quadratic Taylor polynomial at the end.
    #[inline]
    fn above(last: usize, h: f64, d: f64) -> Basis {
        Basis {
            cell: last,
            v: [
                1.0,
                h + d,
                h * h + 2.0 * h * d + d * d,
                h * h * h + 3.0 * h * h * d + 3.0 * h * d * d,
            ],
            d1: [0.0, 1.0, 2.0 * (h + d), 3.0 * h * h + 6.0 * h * d],
            d2: [0.0, 0.0, 2.0, 6.0 * h],
            outside: true,
        }
    }
}

/// Value, gradient and Hessian (row-major, `n x n` in a 2 x 2 array) of a
/// tensor spline at a point, and whether the point lies outside the grid.
#[derive(Clone, Copy, Debug, Default)]
pub struct Eval {
    pub value: f64,
    pub grad: [f64; 2],
    pub hess: [f64; 4],
    pub outside: bool,
}

/// Reusable storage for fits (no allocation once sized).
#[derive(Clone, Debug, Default)]
pub struct FitScratch {
    spline: CubicSpline,
    xs: Vec<f64>,
    line: Vec<f64>,
    tmp: Vec<f64>,
}

impl FitScratch {
    /// Fits the 1-D not-a-knot spline of `ys` on `axis`; its pieces in
    /// [`FitScratch::coefs`].
    pub fn fit_line<A: SplineAxis>(&mut self, axis: &A, ys: &[f64]) -> Result<()> {
        if !axis.same_points(&self.xs) {
            axis.points_into(&mut self.xs);
        }
        self.spline.fit(&self.xs, ys)
    }

    /// The pieces of the last [`FitScratch::fit_line`].
    pub fn coefs(&self) -> &[[f64; 4]] {
        self.spline.coefs()
    }
}

/// The not-a-knot tensor-product cubic spline through values on a grid of
/// one or two axes (uniform by default), extended beyond the grid per axis
/// by the quadratic Taylor polynomial at its end, or its tangent where that
/// would bend down.
#[derive(Clone, Debug)]
pub struct TensorSpline<A = Axis> {
    axes: Vec<A>,
    /// Per cell (row-major over the axes' cells) 4 (one axis) or 16
    /// coefficients, `c[a * 4 + b]` of `t0^a t1^b`.
    coefs: Vec<f64>,
    /// The smallest of the fitted values.
    min_value: f64,
}

impl<A: SplineAxis> TensorSpline<A> {
    /// Fits the spline through `values` (row-major, the last axis fastest).
    ///
    /// # Errors
    /// Non-finite values (the spline fit's error).
    pub fn fit(axes: &[A], values: &[f64], scratch: &mut FitScratch) -> Result<TensorSpline<A>> {
        let mut spline = TensorSpline::empty();
        spline.refit(axes, values, scratch)?;
        Ok(spline)
    }

    /// A spline of no data, to be [`TensorSpline::refit`].
    pub fn empty() -> TensorSpline<A> {
        TensorSpline {
            axes: Vec::new(),
            coefs: Vec::new(),
            min_value: f64::NAN,
        }
    }

    /// [`TensorSpline::fit`] into this spline's storage (no allocation once
    /// sized).
    ///
    /// # Errors
    /// Non-finite values (the spline fit's error).
    pub fn refit(&mut self, axes: &[A], values: &[f64], scratch: &mut FitScratch) -> Result<()> {
        let min_value = values.iter().copied().fold(f64::INFINITY, f64::min);
        self.axes.clear();
        self.axes.extend_from_slice(axes);
        self.min_value = min_value;
        match axes.len() {
            1 => {
                scratch.fit_line(&axes[0], values)?;
                self.coefs.clear();
                self.coefs.extend(scratch.coefs().iter().flatten());
                Ok(())
            }
            2 => {
                let (p0, p1) = (axes[0].len(), axes[1].len());
                let (c0n, c1n) = (p0 - 1, p1 - 1);
                // Along axis 1 for every i0: tmp[(i0 * c1n + c1) * 4 + b].
                let mut tmp = std::mem::take(&mut scratch.tmp);
                tmp.clear();
                tmp.resize(p0 * c1n * 4, 0.0);
                for i0 in 0..p0 {
                    scratch.fit_line(&axes[1], &values[i0 * p1..(i0 + 1) * p1])?;
                    for (c1, c) in scratch.coefs().iter().enumerate() {
                        tmp[(i0 * c1n + c1) * 4..(i0 * c1n + c1) * 4 + 4].copy_from_slice(c);
                    }
                }
                // Along axis 0 for every (c1, b).
                let coefs = &mut self.coefs;
                coefs.clear();
                coefs.resize(c0n * c1n * 16, 0.0);
                let mut line = std::mem::take(&mut scratch.line);
                line.clear();
                line.resize(p0, 0.0);
                for c1 in 0..c1n {
                    for b in 0..4 {
                        for i0 in 0..p0 {
                            line[i0] = tmp[(i0 * c1n + c1) * 4 + b];
                        }
                        scratch.fit_line(&axes[0], &line)?;
                        for (c0, c) in scratch.coefs().iter().enumerate() {
                            let base = (c0 * c1n + c1) * 16;
                            for a in 0..4 {
                                coefs[base + a * 4 + b] = c[a];
                            }
                        }
                    }
                }
                scratch.tmp = tmp;
                scratch.line = line;
                Ok(())
            }
            k => Err(Error::invalid("opt grid", format!("{k} axes (1 or 2)"))),
        }
    }

    /// The axes.
    pub fn axes(&self) -> &[A] {
        &self.axes
    }

    /// The smallest fitted value.
    pub fn min_value(&self) -> f64 {
        self.min_value
    }

    /// Whether `y` lies on the grid (inside or on its border).
    pub fn contains(&self, y: &[f64]) -> bool {
        self.axes.iter().zip(y).all(|(a, &s)| a.contains(s))
    }

    /// The bases at `y` of a spline on one axis, and its piece.
    #[inline(always)]
    fn basis1(&self, y: f64) -> (Basis, &[f64]) {
        let mut b = self.axes[0].basis(y);
        let c = &self.coefs[b.cell * 4..b.cell * 4 + 4];
        if b.outside {
            if let Some(e) = self.axes[0].bend(y) {
                if dot4(c, &e.curv) < 0.0 {
                    e.flatten(&mut b);
                }
            }
        }
        (b, c)
    }

    /// The bases at `y` of a spline on two axes, and its cell's
    /// coefficients. Beyond the grid the spline is `T_0 T_1 F`: `T_a`
    /// continues a function along axis `a` by its quadratic Taylor
    /// polynomial at the end if that polynomial's curvature is not
    /// negative, else by its tangent; a spline's end may bend down, and a
    /// quadratic that bends down can outrun the control cost, leaving
    /// `V(u)` without a minimum. The value is continuous where the choice
    /// changes (the curvature is 0 there) and bit for bit the quadratic
    /// continuation wherever that bends up.
    #[inline(always)]
    fn bases2(&self, y: &[f64]) -> (Basis, Basis, &[f64]) {
        let mut b0 = self.axes[0].basis(y[0]);
        let mut b1 = self.axes[1].basis(y[1]);
        let c1n = self.axes[1].len() - 1;
        let c = &self.coefs[(b0.cell * c1n + b1.cell) * 16..][..16];
        // T_1 at the nearest grid point of axis 0, then T_0 of the result,
        // with its curvature at `y` itself: where both axes are outside, a
        // curvature read at the border and carried along the other axis'
        // continuation would grow without bound in either sign.
        if b0.outside || b1.outside {
            let (e0, e1) = (self.axes[0].bend(y[0]), self.axes[1].bend(y[1]));
            if let Some(e1) = e1 {
                let end0 = e0.map_or(b0.v, |e| e.end);
                if contract(c, &end0, &e1.curv) < 0.0 {
                    e1.flatten(&mut b1);
                }
            }
            if let Some(e0) = e0 {
                if contract(c, &e0.curv, &b1.v) < 0.0 {
                    e0.flatten(&mut b0);
                }
            }
        }
        (b0, b1, c)
    }

    /// The value at `y` (grid coordinates), and whether `y` is outside.
    #[inline]
    pub fn value(&self, y: &[f64]) -> (f64, bool) {
        match self.axes.len() {
            1 => {
                let (b, c) = self.basis1(y[0]);
                (dot4(c, &b.v), b.outside)
            }
            _ => {
                let (b0, b1, c) = self.bases2(y);
                (contract(c, &b0.v, &b1.v), b0.outside || b1.outside)
            }
        }
    }

    /// Value, gradient and Hessian at `y`.
    #[inline]
    pub fn eval(&self, y: &[f64]) -> Eval {
        match self.axes.len() {
            1 => {
                let (b, c) = self.basis1(y[0]);
                Eval {
                    value: dot4(c, &b.v),
                    grad: [dot4(c, &b.d1), 0.0],
                    hess: [dot4(c, &b.d2), 0.0, 0.0, 0.0],
                    outside: b.outside,
                }
            }
            _ => {
                let (b0, b1, c) = self.bases2(y);
                // w_b = sum_a c[a][b] v0_a, and with d1, d2 of axis 0.
                let (mut w, mut w1, mut w2) = ([0.0; 4], [0.0; 4], [0.0; 4]);
                for a in 0..4 {
                    for b in 0..4 {
                        let cab = c[a * 4 + b];
                        w[b] += cab * b0.v[a];
                        w1[b] += cab * b0.d1[a];
                        w2[b] += cab * b0.d2[a];
                    }
                }
                let h01 = dot4(&w1, &b1.d1);
                Eval {
                    value: dot4(&w, &b1.v),
                    grad: [dot4(&w1, &b1.v), dot4(&w, &b1.d1)],
                    hess: [dot4(&w2, &b1.v), h01, h01, dot4(&w, &b1.d2)],
                    outside: b0.outside || b1.outside,
                }
            }
        }
    }
}

#[inline(always)]
fn dot4(a: &[f64], b: &[f64; 4]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}

/// `sum_ab c[a * 4 + b] p_a q_b`: a cell's 16 coefficients against the
/// monomial vectors of its two axes.
#[inline(always)]
fn contract(c: &[f64], p: &[f64; 4], q: &[f64; 4]) -> f64 {
    let mut v = 0.0;
    for a in 0..4 {
        v += p[a] * dot4(&c[a * 4..a * 4 + 4], q);
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reproduces_bicubic_polynomials_and_their_extension() {
        let axes = [
            Axis::new(-1.0, 2.0, 9).unwrap(),
            Axis::new(0.5, 1.5, 7).unwrap(),
        ];
        let f = |x: f64, y: f64| 1.0 + x - 2.0 * y + x * y * y + 0.5 * x * x * x * y * y;
        let mut vals = Vec::new();
        for x in axes[0].points() {
            for y in axes[1].points() {
                vals.push(f(x, y));
            }
        }
        let s = TensorSpline::fit(&axes, &vals, &mut FitScratch::default()).unwrap();
        for &(x, y) in &[(0.1, 0.7), (1.99, 1.49), (-1.0, 0.5), (0.33, 1.01)] {
            let e = s.eval(&[x, y]);
            assert!((e.value - f(x, y)).abs() < 1e-12, "{x} {y}");
            let gx = 1.0 + y * y + 1.5 * x * x * y * y;
            let gy = -2.0 + 2.0 * x * y + x * x * x * y;
            assert!((e.grad[0] - gx).abs() < 1e-11 && (e.grad[1] - gy).abs() < 1e-11);
            assert!((e.hess[1] - (2.0 * y + 3.0 * x * x * y)).abs() < 1e-10);
            assert!(!e.outside);
        }
        // Outside: quadratic in an outward coordinate along which the
        // spline bends up (x here: exact for a quadratic), the tangent along
        // one it bends down (y), so with py the nearest grid coordinate and
        // dy = y - py: q(x, py) + q_y(x, py) dy.
        let q = |x: f64, y: f64| 1.0 + x - 2.0 * y + 0.3 * x * x + x * y - y * y;
        let qx = |x: f64, y: f64| 1.0 + 0.6 * x + y;
        let qy = |x: f64, y: f64| -2.0 + x - 2.0 * y;
        let mut vals = Vec::new();
        for x in axes[0].points() {
            for y in axes[1].points() {
                vals.push(q(x, y));
            }
        }
        let s = TensorSpline::fit(&axes, &vals, &mut FitScratch::default()).unwrap();
        for &(x, y) in &[(-3.0, 0.7), (4.0, 3.0), (0.0, -2.0), (5.0, -1.0)] {
            let e = s.eval(&[x, y]);
            assert!(e.outside);
            let py = y.clamp(0.5, 1.5);
            let dy = y - py;
            let want = q(x, py) + qy(x, py) * dy;
            // (Rounding of the cubic coefficients, ~1e-12, grows with the distance.)
            assert!(
                (e.value - want).abs() < 1e-9,
                "{x} {y}: {} vs {want}",
                e.value
            );
            assert!((s.value(&[x, y]).0 - e.value).abs() < 1e-12);
            assert!((e.grad[0] - (qx(x, py) + dy)).abs() < 1e-9);
            assert!((e.grad[1] - qy(x, py)).abs() < 1e-9);
            let hyy = if dy == 0.0 { -2.0 } else { 0.0 };
            assert!((e.hess[0] - 0.6).abs() < 1e-9 && (e.hess[3] - hyy).abs() < 1e-9);
            assert!((e.hess[1] - 1.0).abs() < 1e-9);
        }
        // On one axis: a bowl continues by its quadratic, a cap by its tangent.
        let axis = [Axis::new(-1.0, 1.0, 9).unwrap()];
        for sign in [1.0, -1.0] {
            let vals: Vec<f64> = axis[0].points().iter().map(|x| sign * x * x).collect();
            let s = TensorSpline::fit(&axis, &vals, &mut FitScratch::default()).unwrap();
            for x in [-3.0f64, 2.5] {
                let e = s.eval(&[x]);
                let p = x.clamp(-1.0, 1.0);
                let want = if sign > 0.0 {
                    x * x
                } else {
                    -p * p - 2.0 * p * (x - p)
                };
                assert!((e.value - want).abs() < 1e-12, "{sign} {x}: {}", e.value);
                assert!((e.grad[0] - if sign > 0.0 { 2.0 * x } else { -2.0 * p }).abs() < 1e-12);
            }
        }
    }
}
