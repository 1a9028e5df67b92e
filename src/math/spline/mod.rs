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
        self.minimum_with_parabola(0.0, 0.0, lo, hi)
    }

    /// Global minimum over `[lo, hi]` of `s(y) + w/2 (y - d)^2`, as [`CubicSpline::minimum_on`]
    /// finds it for `s` (with `w = 0` it is that, bit for bit): the parabola is added to each
    /// piece's coefficients, so the sum is a piecewise cubic on the same breaks.
    ///
    /// This is how a DP stage minimises `g(x, u) + E(x + ... )` over many states at once: the
    /// not-a-knot spline through `g + E` at knots that differ from state to state only by a
    /// shift is, in exact arithmetic, the parabola of `g` plus one spline of `E` (the
    /// interpolation is linear in the data, invariant under a shift of the knots, and
    /// reproduces polynomials up to degree 3), so the spline of `E` is fitted once.
    pub fn minimum_with_parabola(&self, w: f64, d: f64, lo: f64, hi: f64) -> (f64, f64) {
        if self.coefs.is_empty() {
            return (f64::NAN, f64::NAN);
        }
        let (lo, hi) = if hi < lo { (hi, lo) } else { (lo, hi) };
        let half_w = 0.5 * w;
        let at = |x: f64| {
            let e = x - d;
            self.eval(x) + half_w * e * e
        };
        let mut best = (lo, at(lo));
        let mut consider = |x: f64, v: f64| {
            if v < best.1 || (v == best.1 && x < best.0) {
                best = (x, v);
            }
        };
        let (first, last) = (self.piece(lo), self.piece_left(hi));
        for i in first..=last {
            let base = self.breaks[i];
            let c = {
                let [c0, c1, c2, c3] = self.coefs[i];
                let delta = base - d;
                [c0 + half_w * delta * delta, c1 + w * delta, c2 + half_w, c3]
            };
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
                continue; // the derivative keeps one sign on the piece: its minimum is at an end.
            }
            let q = -0.5 * (b + disc.sqrt().copysign(b));
            for t in [q / a, cc / q] {
                // NaN (0/0) fails both comparisons and is skipped.
                if t >= t_lo && t <= t_hi {
                    consider(base + t, poly(&c, t));
                }
            }
        }
        consider(hi, at(hi));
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
        // Where the interval holds the mean, the mass beyond 12 sd (below
        // 2e-33 of the unit mass, times a cubic's growth) is far below the
        // rounding of the rest, and its pieces are skipped.
        let (lo, hi) = if lo < mean && mean < hi {
            (lo.max(mean - FAR * sd), hi.min(mean + FAR * sd))
        } else {
            (lo, hi)
        };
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

/// Standard deviations beyond which [`CubicSpline::gaussian_integral`] drops
/// the mass of an interval that holds the mean.
const FAR: f64 = 12.0;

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
mod tests;
