//! Not-a-knot cubic spline interpolation (as MATLAB's `spline`), with the operations the
//! stochastic MPC needs on a fitted cost-to-go: evaluation, derivatives, the global minimum
//! over an interval (thesis Section 3.2.5) and the closed-form expectation of the spline
//! under a Gaussian density.
//!
//! All operations after the first [`CubicSpline::fit`] of a given size are allocation-free.

use crate::error::{Error, Result};
use crate::math::gauss::StdPoint;

/// Not-a-knot cubic spline, as MATLAB's `spline`: piece `i` on `[breaks[i], breaks[i+1]]` is
/// `s(x) = c[0] + c[1] t + c[2] t^2 + c[3] t^3`, `t = x - breaks[i]`.
#[derive(Clone, Debug, Default)]
pub struct CubicSpline {
    /// Piece boundaries, strictly increasing; `coefs.len() + 1` of them once fitted.
    breaks: Vec<f64>,
    /// Local power-form coefficients of each piece.
    coefs: Vec<[f64; 4]>,
    /// Scratch for the tridiagonal slope solve: eliminated pivots.
    pivot: Vec<f64>,
    /// Scratch: eliminated right-hand side, then the knot slopes.
    rhs: Vec<f64>,
}

/// `c0 + c1 t + c2 t^2 + c3 t^3` by Horner.
#[inline(always)]
fn poly(c: &[f64; 4], t: f64) -> f64 {
    ((c[3] * t + c[2]) * t + c[1]) * t + c[0]
}

/// Derivative of [`poly`].
#[inline(always)]
fn dpoly(c: &[f64; 4], t: f64) -> f64 {
    (3.0 * c[3] * t + 2.0 * c[2]) * t + c[1]
}

impl CubicSpline {
    /// An empty spline (fit before use; an unfitted spline evaluates to NaN).
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty spline whose storage already holds `n_points` data points, so that fits
    /// with up to `n_points` points never allocate.
    pub fn with_capacity(n_points: usize) -> Self {
        CubicSpline {
            breaks: Vec::with_capacity(n_points),
            coefs: Vec::with_capacity(n_points.saturating_sub(1)),
            pivot: Vec::with_capacity(n_points),
            rhs: Vec::with_capacity(n_points),
        }
    }

    /// Fit in place, reusing storage (no allocation when `n <=` capacity). `x` strictly
    /// increasing and finite, `y` finite, `x.len() == y.len() >= 2`.
    ///
    /// * `n = 2`: the line through both points (one piece).
    /// * `n = 3`: the parabola through the three points, stored as MATLAB does as a single
    ///   piece on `[x[0], x[2]]` (so `breaks() == [x[0], x[2]]`).
    /// * `n >= 4`: not-a-knot end conditions (third derivative continuous at `x[1]` and
    ///   `x[n-2]`); breaks are `x`.
    ///
    /// For `n >= 4` the knot slopes `s_i` solve the tridiagonal system (MATLAB `spline.m`,
    /// written with `h_i = x[i+1]-x[i]`, `d_i = (y[i+1]-y[i])/h_i`):
    /// interior rows `h_i s_{i-1} + 2(h_{i-1}+h_i) s_i + h_{i-1} s_{i+1} = 3(h_i d_{i-1} + h_{i-1} d_i)`
    /// (C2 continuity), and the two not-a-knot rows
    /// `h_1 s_0 + (h_0+h_1) s_1 = ((h_0 + 2(h_0+h_1)) h_1 d_0 + h_0^2 d_1)/(h_0+h_1)` and its mirror.
    /// Each piece is then the cubic Hermite interpolant of its end values and slopes.
    ///
    /// # Errors
    /// [`Error::Spline`] for `n < 2`, a length mismatch, non-finite data or non-increasing `x`;
    /// the spline is left unchanged then.
    pub fn fit(&mut self, x: &[f64], y: &[f64]) -> Result<()> {
        let n = x.len();
        if n != y.len() {
            return Err(Error::Spline("x and y have different lengths"));
        }
        if n < 2 {
            return Err(Error::Spline("need at least 2 points"));
        }
        if !x.iter().chain(y).all(|v| v.is_finite()) {
            return Err(Error::Spline("data must be finite"));
        }
        // The difference, not `x[i+1] <= x[i]`: the slopes divide by it (x is finite here).
        if x.windows(2).any(|w| w[1] - w[0] <= 0.0) {
            return Err(Error::Spline("x must be strictly increasing"));
        }

        self.breaks.clear();
        self.coefs.clear();
        match n {
            2 => {
                let slope = (y[1] - y[0]) / (x[1] - x[0]);
                self.breaks.extend_from_slice(x);
                self.coefs.push([y[0], slope, 0.0, 0.0]);
            }
            3 => {
                // Newton form about x0: y0 + d0 t + c2 t (t - h0), c2 the second divided difference.
                let (h0, h1) = (x[1] - x[0], x[2] - x[1]);
                let (d0, d1) = ((y[1] - y[0]) / h0, (y[2] - y[1]) / h1);
                let c2 = (d1 - d0) / (x[2] - x[0]);
                self.breaks.push(x[0]);
                self.breaks.push(x[2]);
                self.coefs.push([y[0], d0 - c2 * h0, c2, 0.0]);
            }
            _ => {
                self.solve_slopes(x, y);
                self.breaks.extend_from_slice(x);
                let s = &self.rhs;
                for i in 0..n - 1 {
                    let h = x[i + 1] - x[i];
                    let d = (y[i + 1] - y[i]) / h;
                    // Cubic Hermite on [x_i, x_{i+1}] with end slopes s_i, s_{i+1}.
                    let c2 = (3.0 * d - 2.0 * s[i] - s[i + 1]) / h;
                    let c3 = (s[i] + s[i + 1] - 2.0 * d) / (h * h);
                    self.coefs.push([y[i], s[i], c2, c3]);
                }
            }
        }
        Ok(())
    }

    /// Knot slopes of the not-a-knot spline into `self.rhs` (n >= 4), by Gaussian elimination
    /// without pivoting on the tridiagonal system documented at [`CubicSpline::fit`].
    ///
    /// The system is not diagonally dominant in its first and last rows, so instead of forming
    /// pivots as differences (`D_i = diag_i - sub_i * sup_{i-1} / D_{i-1}`, which cancels when
    /// neighbouring intervals differ wildly in length) the excess `e_i = D_i - h_{i-1}` is
    /// propagated: after eliminating row 0 from row 1 (multiplier exactly 1) `D_1 = h_0 + h_1`,
    /// `e_1 = h_1`, and for `i >= 2`
    /// `e_i = h_{i-1} + h_i + h_i e_{i-1} / D_{i-1}`, `D_i = e_i + h_{i-1}`;
    /// the last pivot is `h_{n-3} (e_{n-2} - h_{n-2}) / D_{n-2}` with
    /// `e_{n-2} - h_{n-2} = h_{n-3} + h_{n-2} e_{n-3} / D_{n-3}`. Every pivot is thus a sum of
    /// positive terms: the elimination is stable for any strictly increasing `x`.
    fn solve_slopes(&mut self, x: &[f64], y: &[f64]) {
        let n = x.len();
        let h = |i: usize| x[i + 1] - x[i];
        let d = |i: usize| (y[i + 1] - y[i]) / (x[i + 1] - x[i]);
        self.pivot.clear();
        self.pivot.resize(n, 0.0);
        self.rhs.clear();
        self.rhs.resize(n, 0.0);
        let (piv, r) = (&mut self.pivot[..], &mut self.rhs[..]);

        // Row 0 (not-a-knot at x_1): h1 s0 + (h0+h1) s1 = b0.
        let (h0, h1) = (h(0), h(1));
        let x20 = h0 + h1;
        piv[0] = h1;
        r[0] = ((h0 + 2.0 * x20) * h1 * d(0) + h0 * h0 * d(1)) / x20;
        // Row 1 minus row 0 (multiplier h1 / h1 = 1).
        piv[1] = x20;
        r[1] = 3.0 * (h1 * d(0) + h0 * d(1)) - r[0];
        let mut excess = h1; // e_1 = D_1 - h_0
                             // e_{i-1} before the update; after the loop (which runs at least once) it is e_{n-3}.
        let mut excess_prev = excess;
        for i in 2..n - 1 {
            let (hm, hi) = (h(i - 1), h(i));
            let m = hi / piv[i - 1];
            r[i] = 3.0 * (hi * d(i - 1) + hm * d(i)) - m * r[i - 1];
            excess_prev = excess;
            excess = hm + hi + hi * excess / piv[i - 1];
            piv[i] = excess + hm;
        }
        // Last row (not-a-knot at x_{n-2}): (h_{n-3}+h_{n-2}) s_{n-2} + h_{n-3} s_{n-1} = b_{n-1}.
        let (ha, hb) = (h(n - 3), h(n - 2));
        let xn = ha + hb;
        let bn = (hb * hb * d(n - 3) + (2.0 * xn + hb) * ha * d(n - 2)) / xn;
        let m = xn / piv[n - 2];
        r[n - 1] = bn - m * r[n - 2];
        // e_{n-2} - h_{n-2} = h_{n-3} + h_{n-2} e_{n-3} / D_{n-3}  (n = 4: e_1 / D_1).
        let f = ha + hb * excess_prev / piv[n - 3];
        piv[n - 1] = ha * f / piv[n - 2];

        // Back substitution; the superdiagonal is h0+h1 in row 0 and h_{i-1} in rows 1..n-2.
        r[n - 1] /= piv[n - 1];
        for i in (1..n - 1).rev() {
            r[i] = (r[i] - h(i - 1) * r[i + 1]) / piv[i];
        }
        r[0] = (r[0] - x20 * r[1]) / piv[0];
    }

    /// Piece boundaries (`n` of them for `n != 3` data points, see [`CubicSpline::fit`]).
    pub fn breaks(&self) -> &[f64] {
        &self.breaks
    }

    /// Local coefficients `[c0, c1, c2, c3]` of each piece (`breaks().len() - 1` of them).
    pub fn coefs(&self) -> &[[f64; 4]] {
        &self.coefs
    }

    /// `(first break, last break)`; `(NaN, NaN)` before the first fit.
    pub fn domain(&self) -> (f64, f64) {
        match (self.breaks.first(), self.breaks.last()) {
            (Some(&a), Some(&b)) => (a, b),
            _ => (f64::NAN, f64::NAN),
        }
    }

    /// Index of the piece used at `x`: the last `i` with `breaks[i] <= x`, clamped to the
    /// pieces (so the end pieces extrapolate). Requires a fitted spline.
    #[inline]
    fn piece(&self, x: f64) -> usize {
        let last = self.coefs.len() - 1;
        // Break 0 is never tested: everything left of break 1 uses piece 0.
        self.breaks[1..=last].partition_point(|&b| b <= x).min(last)
    }

    /// Index of the piece that contains `x` as a right end: the last `i` with `breaks[i] < x`,
    /// clamped; used for upper integration / search limits so that no empty piece is visited.
    #[inline]
    fn piece_left(&self, x: f64) -> usize {
        let last = self.coefs.len() - 1;
        self.breaks[1..=last].partition_point(|&b| b < x).min(last)
    }

    /// Value; outside the domain the end pieces are extrapolated (as MATLAB `ppval`).
    /// NaN before the first fit.
    #[inline]
    pub fn eval(&self, x: f64) -> f64 {
        if self.coefs.is_empty() {
            return f64::NAN;
        }
        let i = self.piece(x);
        poly(&self.coefs[i], x - self.breaks[i])
    }

    /// First derivative (end pieces extrapolated).
    #[inline]
    pub fn derivative(&self, x: f64) -> f64 {
        if self.coefs.is_empty() {
            return f64::NAN;
        }
        let i = self.piece(x);
        dpoly(&self.coefs[i], x - self.breaks[i])
    }

    /// Second derivative (end pieces extrapolated).
    #[inline]
    pub fn second_derivative(&self, x: f64) -> f64 {
        if self.coefs.is_empty() {
            return f64::NAN;
        }
        let i = self.piece(x);
        let c = &self.coefs[i];
        2.0 * c[2] + 6.0 * c[3] * (x - self.breaks[i])
    }

    /// Global minimum of `s` over the closed interval `[lo, hi]` (`lo <= hi`; may extend beyond
    /// the domain, then end pieces are used): candidates are `lo`, `hi` and the real roots of the
    /// quadratic `s'` on each piece that fall inside the piece and inside `[lo, hi]` (thesis
    /// Section 3.2.5: "stationary points of each piece and the ends").
    /// Returns `(argmin, min value)`; on exact ties the smallest argmin.
    ///
    /// The roots of `3 c3 t^2 + 2 c2 t + c1` use the cancellation-free form
    /// `q = -(B + sign(B) sqrt(B^2 - 4AC))/2`, `t = q/A` and `t = C/q`: when `c3 ~ 0` the
    /// second root tends to the linear root `-c1/(2 c2)` and the first one to infinity (or NaN),
    /// which the range test discards. `(NaN, NaN)` before the first fit.
    pub fn minimum_on(&self, lo: f64, hi: f64) -> (f64, f64) {
        if self.coefs.is_empty() {
            return (f64::NAN, f64::NAN);
        }
        let (lo, hi) = if hi < lo { (hi, lo) } else { (lo, hi) };
        let mut best = (lo, self.eval(lo));
        let mut consider = |x: f64, v: f64| {
            if v < best.1 || (v == best.1 && x < best.0) {
                best = (x, v);
            }
        };
        let (first, last) = (self.piece(lo), self.piece_left(hi));
        for i in first..=last {
            let c = &self.coefs[i];
            let base = self.breaks[i];
            // The piece's range in local t, intersected with [lo, hi]; end pieces are unbounded.
            let t_lo = if i == 0 { lo } else { lo.max(base) } - base;
            let t_hi = if i + 1 == self.coefs.len() {
                hi
            } else {
                hi.min(self.breaks[i + 1])
            } - base;
            // The piece's left knot is a candidate too: a stationary point that sits on a
            // knot (symmetric data put one there) can round to just outside both pieces.
            if t_lo <= 0.0 && 0.0 <= t_hi {
                consider(base, c[0]);
            }
            let (a, b, cc) = (3.0 * c[3], 2.0 * c[2], c[1]);
            let disc = b * b - 4.0 * a * cc;
            if disc < 0.0 {
                continue; // s' keeps one sign on the piece: its minimum is at an end.
            }
            let q = -0.5 * (b + disc.sqrt().copysign(b));
            for t in [q / a, cc / q] {
                // NaN (0/0) fails both comparisons and is skipped.
                if t >= t_lo && t <= t_hi {
                    consider(base + t, poly(c, t));
                }
            }
        }
        consider(hi, self.eval(hi));
        best
    }

    /// Closed form of `integral_lo^hi s(y) N(y; mean, sd^2) dy` (Gaussian density, *not*
    /// normalised by the mass in `[lo, hi]`), `sd > 0`, for `lo <= hi` anywhere, infinite
    /// limits included (beyond the domain the end pieces are used). Returns 0 when `hi <= lo`.
    ///
    /// On the part `[u, v]` of piece `i` inside `[lo, hi]`, substitute `y = mean + sd z`:
    /// `s(y) = e0 + e1 z + e2 z^2 + e3 z^3` with `e_k = sd^k s_i^{(k)}(mean) / k!` (the piece's
    /// Taylor coefficients at the mean), so the part contributes `sum_k e_k M_k`, with the
    /// truncated standard normal moments on `[a, b] = [(u-mean)/sd, (v-mean)/sd]`:
    /// `M0 = Phi(b) - Phi(a)`, `M1 = phi(a) - phi(b)`,
    /// `Mk = (k-1) M_{k-2} + a^{k-1} phi(a) - b^{k-1} phi(b)`.
    /// `M0` is formed from the smaller tails ([`StdPoint::mass_to`]), so it keeps relative
    /// accuracy far in either tail (each `M_k` does); `z^k phi(z)` is taken as 0 where `phi(z)` underflows
    /// (including `z = +-inf`). The tail and density at each break are computed once and shared
    /// by the two pieces meeting there (one `erfc` and one `exp` per break). NaN before the
    /// first fit.
    ///
    /// Conditioning: the rounding error is a few ulps of `sum_k |e_k M_k|`, which exceeds the
    /// result when a piece is far from the mean compared with its own width or with `sd`: the
    /// Taylor coefficients about the mean of a narrow, strongly curved piece many widths away
    /// are large and cancel (loss ~ `(|mean - x_i| / h_i)^3` ulps), as do pieces deep in a tail
    /// that nearly vanish at their end nearest the mean (up to ~`|z|^6` ulps). For a
    /// cost-to-go on a grid of ~20 points around the mean this stays below ~1e-12 relative.
    pub fn gaussian_integral(&self, mean: f64, sd: f64, lo: f64, hi: f64) -> f64 {
        self.gaussian_terms::<false>(mean, sd, lo, hi)
    }

    /// The sum behind [`CubicSpline::gaussian_integral`]; with `ABS = true` it returns instead
    /// `sum |e_k| |M_k|` with each `M_k` replaced by the sum of the magnitudes of its terms, a
    /// bound on the magnitudes cancelling in the sum (the rounding error is a few ulps of it).
    /// The const parameter makes the bound free for the real computation.
    #[inline]
    fn gaussian_terms<const ABS: bool>(&self, mean: f64, sd: f64, lo: f64, hi: f64) -> f64 {
        debug_assert!(sd > 0.0, "gaussian_integral: sd must be positive");
        if self.coefs.is_empty() {
            return f64::NAN;
        }
        if hi <= lo {
            return 0.0; // (NaN limits fall through and give NaN)
        }
        let inv_sd = 1.0 / sd;
        let (first, last) = (self.piece(lo), self.piece_left(hi));
        let mut left = Moments::new((lo - mean) * inv_sd);
        let mut total = 0.0;
        for i in first..=last {
            let v = if i == last { hi } else { self.breaks[i + 1] };
            let right = Moments::new((v - mean) * inv_sd);
            let c = &self.coefs[i];
            let dm = mean - self.breaks[i];
            // Taylor coefficients of piece i at the mean, scaled by sd^k.
            let e0 = poly(c, dm);
            let e1 = sd * dpoly(c, dm);
            let e2 = sd * sd * (3.0 * c[3] * dm + c[2]);
            let e3 = sd * sd * sd * c[3];
            let m0 = left.p.mass_to(&right.p);
            if ABS {
                let m1 = left.p.pdf + right.p.pdf;
                let m2 = m0 + left.z_pdf.abs() + right.z_pdf.abs();
                let m3 = 2.0 * m1 + left.z2_pdf + right.z2_pdf;
                total += e0.abs() * m0 + e1.abs() * m1 + e2.abs() * m2 + e3.abs() * m3;
            } else {
                let m1 = left.p.pdf - right.p.pdf;
                let m2 = m0 + left.z_pdf - right.z_pdf;
                let m3 = 2.0 * m1 + left.z2_pdf - right.z2_pdf;
                total += e0 * m0 + e1 * m1 + e2 * m2 + e3 * m3;
            }
            left = right;
        }
        total
    }
}

/// Per-break quantities for [`CubicSpline::gaussian_integral`]: tail and density, plus
/// `z phi(z)` and `z^2 phi(z)` (0 where `phi` underflows, so `+-inf` limits give 0, not NaN).
#[derive(Clone, Copy)]
struct Moments {
    p: StdPoint,
    z_pdf: f64,
    z2_pdf: f64,
}

impl Moments {
    #[inline(always)]
    fn new(z: f64) -> Self {
        let p = StdPoint::new(z);
        let (z_pdf, z2_pdf) = if p.pdf == 0.0 {
            (0.0, 0.0)
        } else {
            (z * p.pdf, z * z * p.pdf)
        };
        Moments { p, z_pdf, z2_pdf }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};
    use proptest::prelude::*;

    /// 10-point Gauss-Legendre nodes and weights on [-1, 1] (Golub-Welsch; independent of the
    /// code under test).
    fn legendre10() -> ([f64; 10], [f64; 10]) {
        let n = 10;
        let j = DMatrix::from_fn(n, n, |i, k| {
            if i + 1 == k || k + 1 == i {
                let m = i.max(k) as f64;
                m / (4.0 * m * m - 1.0).sqrt()
            } else {
                0.0
            }
        });
        let e = nalgebra::SymmetricEigen::new(j);
        let mut pairs: Vec<(f64, f64)> = (0..n)
            .map(|i| (e.eigenvalues[i], 2.0 * e.eigenvectors[(0, i)].powi(2)))
            .collect();
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut z = [0.0; 10];
        let mut w = [0.0; 10];
        for (i, (zi, wi)) in pairs.into_iter().enumerate() {
            z[i] = zi;
            w[i] = wi;
        }
        (z, w)
    }

    fn gauss_density(y: f64, mean: f64, sd: f64) -> f64 {
        (-0.5 * ((y - mean) / sd).powi(2)).exp() / (sd * (2.0 * std::f64::consts::PI).sqrt())
    }

    /// Composite 10-point Gauss-Legendre of `g` over [lo, hi], split at the spline breaks so
    /// that each panel sees a smooth integrand.
    fn quad(sp: &CubicSpline, lo: f64, hi: f64, panels: usize, g: impl Fn(f64) -> f64) -> f64 {
        let (z, w) = legendre10();
        let mut cuts = vec![lo];
        cuts.extend(sp.breaks().iter().copied().filter(|&b| b > lo && b < hi));
        cuts.push(hi);
        let mut total = 0.0;
        for seg in cuts.windows(2) {
            let h = (seg[1] - seg[0]) / panels as f64;
            for p in 0..panels {
                let c = seg[0] + (p as f64 + 0.5) * h;
                for k in 0..10 {
                    total += 0.5 * h * w[k] * g(c + 0.5 * h * z[k]);
                }
            }
        }
        total
    }

    /// Independent dense formulation of the not-a-knot spline: 4(n-1) unknown local
    /// coefficients, interpolation at both ends of each piece, C1 and C2 at interior knots,
    /// and equal third derivatives across x[1] and x[n-2].
    fn dense_not_a_knot(x: &[f64], y: &[f64]) -> Vec<[f64; 4]> {
        let n = x.len();
        let m = 4 * (n - 1);
        let mut a = DMatrix::zeros(m, m);
        let mut rhs = DVector::zeros(m);
        let mut row = 0;
        for i in 0..n - 1 {
            let h = x[i + 1] - x[i];
            a[(row, 4 * i)] = 1.0;
            rhs[row] = y[i];
            row += 1;
            for k in 0..4 {
                a[(row, 4 * i + k)] = h.powi(k as i32);
            }
            rhs[row] = y[i + 1];
            row += 1;
        }
        for i in 0..n - 2 {
            let h = x[i + 1] - x[i];
            // s'_i(h) - s'_{i+1}(0) = 0
            a[(row, 4 * i + 1)] = 1.0;
            a[(row, 4 * i + 2)] = 2.0 * h;
            a[(row, 4 * i + 3)] = 3.0 * h * h;
            a[(row, 4 * (i + 1) + 1)] = -1.0;
            row += 1;
            // s''_i(h) - s''_{i+1}(0) = 0
            a[(row, 4 * i + 2)] = 2.0;
            a[(row, 4 * i + 3)] = 6.0 * h;
            a[(row, 4 * (i + 1) + 2)] = -2.0;
            row += 1;
        }
        for i in [0, n - 3] {
            a[(row, 4 * i + 3)] = 1.0;
            a[(row, 4 * (i + 1) + 3)] = -1.0;
            row += 1;
        }
        assert_eq!(row, m);
        let c = a.lu().solve(&rhs).unwrap();
        (0..n - 1)
            .map(|i| [c[4 * i], c[4 * i + 1], c[4 * i + 2], c[4 * i + 3]])
            .collect()
    }

    fn close(a: f64, b: f64, tol: f64, scale: f64) -> bool {
        (a - b).abs() <= tol * scale.max(b.abs())
    }

    /// Strictly increasing abscissae from positive gaps.
    fn abscissae(x0: f64, gaps: &[f64]) -> Vec<f64> {
        let mut x = vec![x0];
        for g in gaps {
            x.push(x.last().unwrap() + g);
        }
        x
    }

    #[test]
    fn matlab_example_matches_dense_solve() {
        let x = [0.0, 1.0, 2.0, 3.0, 4.0];
        let y = [0.0, 1.0, 0.0, 1.0, 0.0];
        let mut sp = CubicSpline::new();
        sp.fit(&x, &y).unwrap();
        assert_eq!(sp.breaks(), &x);
        let want = dense_not_a_knot(&x, &y);
        for (got, want) in sp.coefs().iter().zip(&want) {
            for k in 0..4 {
                assert!((got[k] - want[k]).abs() < 1e-13, "{got:?} vs {want:?}");
            }
        }
        // MATLAB: pp = spline(0:4, [0 1 0 1 0]) has pp.coefs(1,:) = [1 -4 4 0] (c3 c2 c1 c0):
        // s = 4t - 4t^2 + t^3 on [0, 1]; the spline is symmetric about x = 2.
        let c = sp.coefs()[0];
        for (k, v) in [0.0, 4.0, -4.0, 1.0].into_iter().enumerate() {
            assert!((c[k] - v).abs() < 1e-13, "{c:?}");
        }
        assert!((sp.eval(2.5) - sp.eval(1.5)).abs() < 1e-14);
    }

    #[test]
    fn matches_dense_solve_on_wild_spacings() {
        let cases: [&[f64]; 4] = [
            &[1.0, 1e-3, 1.0, 1e3],
            &[1e-4, 1.0, 1e-4, 1.0, 1e-4],
            &[5.0, 0.01, 0.02, 7.0, 0.5, 0.5],
            &[0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3],
        ];
        let mut sp = CubicSpline::with_capacity(16);
        for gaps in cases {
            let x = abscissae(-1.0, gaps);
            let y: Vec<f64> = x.iter().map(|&v| (1.3 * v).sin() + 0.1 * v).collect();
            sp.fit(&x, &y).unwrap();
            let want = dense_not_a_knot(&x, &y);
            for (i, (got, want)) in sp.coefs().iter().zip(&want).enumerate() {
                let h = x[i + 1] - x[i];
                // Compare each term's size on the piece, c_k h^k, against the largest term.
                let size = (0..4)
                    .map(|k| (want[k] * h.powi(k as i32)).abs())
                    .fold(1.0, f64::max);
                for k in 0..4 {
                    let (g, w) = (got[k] * h.powi(k as i32), want[k] * h.powi(k as i32));
                    assert!(
                        (g - w).abs() < 1e-12 * size,
                        "gaps {gaps:?} piece {i} k {k}: {got:?} vs {want:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn two_and_three_points() {
        let mut sp = CubicSpline::new();
        sp.fit(&[1.0, 3.0], &[2.0, -2.0]).unwrap();
        assert_eq!(sp.breaks(), &[1.0, 3.0]);
        assert_eq!(sp.coefs(), &[[2.0, -2.0, 0.0, 0.0]]);
        assert_eq!(sp.eval(5.0), -6.0); // extrapolated line
        assert_eq!(sp.derivative(0.0), -2.0);
        assert_eq!(sp.second_derivative(2.0), 0.0);

        // Parabola through (0,1), (1,0), (3,4): y = x^2 - 2x + 1 = (x-1)^2.
        sp.fit(&[0.0, 1.0, 3.0], &[1.0, 0.0, 4.0]).unwrap();
        assert_eq!(sp.breaks(), &[0.0, 3.0]);
        assert_eq!(sp.domain(), (0.0, 3.0));
        for x in [-2.0, 0.0, 0.5, 1.0, 2.0, 3.0, 7.0] {
            assert!((sp.eval(x) - (x - 1.0) * (x - 1.0)).abs() < 1e-14);
            assert!((sp.derivative(x) - 2.0 * (x - 1.0)).abs() < 1e-14);
            assert!((sp.second_derivative(x) - 2.0).abs() < 1e-14);
        }
        let (xm, vm) = sp.minimum_on(-5.0, 5.0);
        assert!((xm - 1.0).abs() < 1e-14 && vm.abs() < 1e-14);
    }

    #[test]
    fn fit_errors_leave_spline_unchanged() {
        let mut sp = CubicSpline::new();
        assert!(sp.eval(0.0).is_nan());
        assert!(sp.domain().0.is_nan());
        sp.fit(&[0.0, 1.0], &[0.0, 1.0]).unwrap();
        let bad: [(&[f64], &[f64]); 6] = [
            (&[0.0], &[0.0]),
            (&[], &[]),
            (&[0.0, 1.0], &[0.0]),
            (&[0.0, 0.0, 1.0], &[0.0, 1.0, 2.0]),
            (&[0.0, 2.0, 1.0, 3.0], &[0.0, 1.0, 2.0, 3.0]),
            (&[0.0, 1.0, 2.0], &[0.0, f64::NAN, 2.0]),
        ];
        for (x, y) in bad {
            assert!(matches!(sp.fit(x, y), Err(Error::Spline(_))), "{x:?}");
        }
        assert!(matches!(
            sp.fit(&[0.0, f64::INFINITY], &[0.0, 1.0]),
            Err(Error::Spline(_))
        ));
        assert_eq!(sp.eval(0.5), 0.5);
    }

    #[test]
    fn refit_reuses_storage() {
        let x: Vec<f64> = (0..20).map(|i| i as f64).collect();
        let y: Vec<f64> = x.iter().map(|v| v.cos()).collect();
        let mut sp = CubicSpline::with_capacity(20);
        sp.fit(&x, &y).unwrap();
        let ptrs = (
            sp.breaks.as_ptr(),
            sp.coefs.as_ptr(),
            sp.pivot.as_ptr(),
            sp.rhs.as_ptr(),
        );
        for n in [20, 4, 2, 3, 11, 20] {
            sp.fit(&x[..n], &y[..n]).unwrap();
            let now = (
                sp.breaks.as_ptr(),
                sp.coefs.as_ptr(),
                sp.pivot.as_ptr(),
                sp.rhs.as_ptr(),
            );
            assert_eq!(ptrs, now, "n={n}");
        }
    }

    #[test]
    fn continuity_and_not_a_knot() {
        let x = abscissae(0.0, &[0.5, 1.5, 0.2, 0.9, 2.0, 0.3]);
        let y = [0.3, -1.0, 2.0, 0.1, 0.4, -0.7, 1.2];
        let mut sp = CubicSpline::new();
        sp.fit(&x, &y).unwrap();
        let c = sp.coefs();
        for i in 0..x.len() - 1 {
            assert_eq!(c[i][0], y[i]);
            let h = x[i + 1] - x[i];
            assert!((poly(&c[i], h) - y[i + 1]).abs() < 1e-13);
        }
        for i in 1..x.len() - 1 {
            let (l, r) = (&c[i - 1], &c[i]);
            let h = x[i] - x[i - 1];
            assert!((dpoly(l, h) - r[1]).abs() < 1e-12);
            assert!((2.0 * l[2] + 6.0 * l[3] * h - 2.0 * r[2]).abs() < 1e-11);
        }
        let n = c.len();
        assert!((c[0][3] - c[1][3]).abs() < 1e-11 * c[0][3].abs().max(1.0));
        assert!((c[n - 2][3] - c[n - 1][3]).abs() < 1e-11 * c[n - 1][3].abs().max(1.0));
    }

    #[test]
    fn gaussian_integral_of_quadratic_is_second_moment() {
        let x = [-1.0, 0.5, 2.0, 3.0, 4.5];
        let y: Vec<f64> = x.iter().map(|v| v * v).collect();
        let mut sp = CubicSpline::new();
        sp.fit(&x, &y).unwrap();
        for (mean, sd) in [(0.3, 0.7), (10.0, 2.0), (-4.0, 0.1), (1.0, 30.0)] {
            let want = mean * mean + sd * sd;
            for (lo, hi) in [(-1e6, 1e6), (f64::NEG_INFINITY, f64::INFINITY)] {
                let got = sp.gaussian_integral(mean, sd, lo, hi);
                assert!(close(got, want, 1e-12, 0.0), "{mean} {sd}: {got} vs {want}");
            }
            // Constant 1 gives the interval mass.
            let mut one = CubicSpline::new();
            one.fit(&x, &[1.0; 5]).unwrap();
            let got = one.gaussian_integral(mean, sd, mean + 8.0 * sd, mean + 9.0 * sd);
            let want = crate::math::gauss::normal_sf(8.0) - crate::math::gauss::normal_sf(9.0);
            assert!(close(got, want, 1e-12, 0.0), "{got} vs {want}");
        }
        assert_eq!(sp.gaussian_integral(0.0, 1.0, 2.0, 2.0), 0.0);
        assert_eq!(sp.gaussian_integral(0.0, 1.0, 3.0, 2.0), 0.0);
    }

    #[test]
    fn smooth_spline_tails_to_1e10() {
        // A cost-to-go-like spline: smooth data on a grid.
        let x: Vec<f64> = (0..21).map(|i| -5.0 + 0.5 * i as f64).collect();
        let y: Vec<f64> = x.iter().map(|&v| v * v + 2.0 * (1.3 * v).sin()).collect();
        let mut sp = CubicSpline::new();
        sp.fit(&x, &y).unwrap();
        for (mean, sd) in [(0.0, 1.0), (1.7, 0.4), (-3.0, 2.0), (4.0, 0.1), (-7.0, 1.5)] {
            let g = |t: f64| sp.eval(t) * gauss_density(t, mean, sd);
            let g_abs = |t: f64| sp.eval(t).abs() * gauss_density(t, mean, sd);
            let z = |k: f64| mean + k * sd;
            for (lo, hi) in [
                (z(-1.0), z(2.0)),
                (z(6.0), z(9.0)),
                (z(-9.0), z(-6.0)),
                (z(7.5), z(7.6)),
                (z(-12.0), z(-10.0)),
                (6.0, 9.0),    // beyond the domain, right
                (-11.0, -5.5), // beyond the domain, left
                (-8.0, 8.0),   // across the whole domain and beyond
            ] {
                let got = sp.gaussian_integral(mean, sd, lo, hi);
                let want = quad(&sp, lo, hi, 400, g);
                let scale = quad(&sp, lo, hi, 400, g_abs);
                assert!(
                    (got - want).abs() <= 1e-10 * scale + 1e-300,
                    "[{lo}, {hi}] N({mean}, {sd}^2): {got} vs {want}"
                );
            }
        }
    }

    fn spline_strategy() -> impl Strategy<Value = (Vec<f64>, Vec<f64>)> {
        (2usize..12).prop_flat_map(|n| {
            (
                -5.0..5.0f64,
                prop::collection::vec(0.05..2.0f64, n - 1),
                prop::collection::vec(-3.0..3.0f64, n),
            )
                .prop_map(|(x0, gaps, y)| (abscissae(x0, &gaps), y))
        })
    }

    proptest! {
        #[test]
        fn reproduces_any_cubic(
            c in prop::array::uniform4(-3.0..3.0f64),
            x0 in -5.0..5.0f64,
            gaps in prop::collection::vec(0.05..2.0f64, 3..11),
            probes in prop::collection::vec(-0.5..1.5f64, 20),
        ) {
            let f = |x: f64| ((c[3] * x + c[2]) * x + c[1]) * x + c[0];
            let df = |x: f64| (3.0 * c[3] * x + 2.0 * c[2]) * x + c[1];
            let d2f = |x: f64| 6.0 * c[3] * x + 2.0 * c[2];
            let x = abscissae(x0, &gaps);
            let y: Vec<f64> = x.iter().map(|&v| f(v)).collect();
            let mut sp = CubicSpline::new();
            sp.fit(&x, &y).unwrap();
            // Scale of the k-th derivative: sum_j |c_j| j!/(j-k)! |x|^(j-k), so that values of f
            // near zero are compared against the size of the terms that produce them.
            let scale = |x: f64, k: usize| {
                let a = x.abs().max(1.0);
                let ff = |j: usize| (j - k + 1..=j).product::<usize>() as f64;
                (k..4).map(|j| c[j].abs() * ff(j) * a.powi((j - k) as i32)).sum::<f64>()
            };
            // Probes inside the data range and up to half its width beyond either end.
            let (x_first, x_last) = (x[0], x[x.len() - 1]);
            let probes = probes.iter().map(|u| x_first + u * (x_last - x_first));
            for p in probes.chain(x.iter().copied()) {
                prop_assert!(close(sp.eval(p), f(p), 1e-9, scale(p, 0)), "{} vs {}", sp.eval(p), f(p));
                prop_assert!(close(sp.derivative(p), df(p), 1e-9, scale(p, 1)));
                prop_assert!(close(sp.second_derivative(p), d2f(p), 1e-9, scale(p, 2)));
            }
        }

        #[test]
        fn minimum_matches_brute_force(
            (x, y) in spline_strategy(),
            a in -12.0..12.0f64,
            w in 0.0..15.0f64,
        ) {
            let mut sp = CubicSpline::new();
            sp.fit(&x, &y).unwrap();
            let (lo, hi) = (a, a + w);
            let (xm, vm) = sp.minimum_on(lo, hi);
            prop_assert!(xm >= lo && xm <= hi);
            prop_assert!((sp.eval(xm) - vm).abs() <= 1e-12 * vm.abs().max(1.0));
            let m = 100_000;
            let mut brute = f64::INFINITY;
            for k in 0..=m {
                let t = lo + (hi - lo) * k as f64 / m as f64;
                brute = brute.min(sp.eval(t));
            }
            // The true minimum is never above the scan, and the scan is within its resolution.
            prop_assert!(vm <= brute + 1e-12 * brute.abs().max(1.0), "{vm} > {brute}");
            let slope = sp.derivative(lo).abs().max(sp.derivative(hi).abs()).max(1.0);
            let tol = 1e-8 * (1.0 + w * w) * slope + 1e-12;
            prop_assert!(brute - vm <= tol, "{vm} vs brute {brute}");
        }

        #[test]
        fn gaussian_integral_matches_quadrature(
            (x, y) in spline_strategy(),
            mean in -10.0..10.0f64,
            sd in 0.05..4.0f64,
            a in -15.0..15.0f64,
            w in 0.0..20.0f64,
        ) {
            let mut sp = CubicSpline::new();
            sp.fit(&x, &y).unwrap();
            let g = |t: f64| sp.eval(t) * gauss_density(t, mean, sd);
            let g_abs = |t: f64| sp.eval(t).abs() * gauss_density(t, mean, sd);
            let mut intervals = vec![
                (a, a + w),
                (mean + 6.0 * sd, mean + 9.0 * sd),
                (mean - 9.0 * sd, mean - 7.0 * sd),
                (mean + 3.0 * sd, f64::INFINITY),
                (x[x.len() - 1] + 1.0, x[x.len() - 1] + 1.0 + 3.0 * sd),
                (x[0] - 5.0, x[0] - 0.5),
                (mean - 40.0 * sd, mean + 40.0 * sd),
            ];
            intervals.push((mean + 20.0 * sd, mean + 25.0 * sd));
            intervals.push((mean - 14.0 * sd, mean - 12.0 * sd));
            for (lo, hi) in intervals {
                let got = sp.gaussian_integral(mean, sd, lo, hi);
                let (qlo, qhi) = (lo.max(mean - 40.0 * sd), hi.min(mean + 40.0 * sd));
                let want = quad(&sp, qlo, qhi, 400, g);
                let scale = quad(&sp, qlo, qhi, 400, g_abs);
                // 1e-10 relative, plus a few hundred ulps of the documented cancellation bound
                // (these random splines have narrow, steep pieces and extrapolate them far, the
                // ill-conditioned case; `smooth_spline_tails_to_1e10` checks a realistic
                // cost-to-go at a plain 1e-10 in the tails and beyond the domain).
                let cond = sp.gaussian_terms::<true>(mean, sd, lo, hi);
                prop_assert!(
                    (got - want).abs() <= 1e-10 * scale + 1e-13 * cond + 1e-300,
                    "[{lo}, {hi}] mean {mean} sd {sd}: {got} vs {want} (scale {scale}, cond {cond})"
                );
            }
            // Infinite limits agree with +-40 sd.
            let whole = sp.gaussian_integral(mean, sd, f64::NEG_INFINITY, f64::INFINITY);
            let want = sp.gaussian_integral(mean, sd, mean - 40.0 * sd, mean + 40.0 * sd);
            prop_assert!((whole - want).abs() <= 1e-12 * want.abs().max(1.0));
        }
    }

    #[test]
    fn minimum_on_a_knot_is_found() {
        // Regression: symmetric data with the minimum exactly at the centre knot.
        // The derivative roots of both neighbouring pieces round to just outside
        // them; the knot itself must still be a candidate.
        let u = [
            -0.7851230388654495,
            -0.39256151943272477,
            -0.19628075971636239,
            0.0,
            0.19628075971636239,
            0.39256151943272477,
            0.7851230388654495,
        ];
        let v = [
            1.5122202484389935,
            0.6679307323779686,
            0.24686305030647016,
            0.0691979052114873,
            0.24686305030647016,
            0.6679307323779686,
            1.5122202484389935,
        ];
        let mut s = CubicSpline::new();
        s.fit(&u, &v).unwrap();
        let (x, m) = s.minimum_on(u[0], u[6]);
        assert!(x.abs() < 1e-9 && (m - v[3]).abs() < 1e-12, "({x}, {m})");
    }
}
