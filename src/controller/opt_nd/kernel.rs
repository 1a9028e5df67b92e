//! The exact Gaussian expectation of a one-dimensional cubic spline on a
//! uniform grid, at the grid's own points, extended beyond the grid by its
//! quadratic Taylor polynomial at each end (module docs of [`super`],
//! "Expectation").
//!
//! On the uniform grid the expectation is a discrete convolution: with
//! piece `c` of the spline written `sum_k a_{c,k} t^k`, `t` in `[0, h]`,
//!
//! ```text
//! Q(x_i) = sum_{d=-D}^{D-1} sum_{k=0}^{3} a_{i+d,k} W_k(d)  (cells on the grid)
//!        + sum_{k=0}^{2} (-1)^k l_k E_k(i)                 (left of the grid, i < D)
//!        + sum_{k=0}^{2} r_k E_k(P-1-i)                    (right of it, P-1-i < D)
//! W_k(d) = integral_0^h t^k N(d h + t; 0, sigma^2) dt,
//! E_k(j) = integral_0^{(D-j) h} e^k N(e + j h; 0, sigma^2) de,
//! ```
//!
//! `D h >= tail_sds sigma` (the window `x_i +- D h`), `l`, `r` the
//! coefficients of the end polynomials (`l_0 + l_1 e + l_2 e^2` in `e = y -
//! lo`, and so on). The kernels depend only on the offsets, so they are
//! computed once per axis:
//!
//! * for cells at least `2 sigma` wide, in closed form: the moments
//!   `M_k = integral_0^u tau^k phi(z0 + tau) dtau` of the standard normal
//!   about the cell's end nearest the mean (`z0 >= 0`) by the recurrence
//!   `M_{k+1} = k M_{k-1} - z0 M_k - u^k phi(z0 + u) + [k = 0] phi(z0)`,
//!   `M_0 = Phi(-z0) - Phi(-z0 - u)` from the upper tails (one `erfc` and
//!   one `exp` per end). Its cancellation is bounded by `(z0 / u)` and
//!   `z0^2` (a few ulps at most where the density is not negligible);
//! * for narrower cells (where that recurrence would cancel), by composite
//!   8-point Gauss-Legendre on sub-cells at most `sigma / 2` wide: the
//!   integrand is a polynomial times a Gaussian, and the rule's error term
//!   is below `1e-21` of the integral's size there (`(width/sigma)^17`
//!   times `~3e-17`), far below rounding.
//!
//! The two agree to rounding where both apply (tests), and the whole
//! convolution agrees with the erf closed form of
//! [`CubicSpline::gaussian_integral`](crate::math::spline::CubicSpline::gaussian_integral).

use crate::math::gauss::StdPoint;

/// 8-point Gauss-Legendre on [-1, 1]: nodes (positive half) and weights.
const GL8_NODES: [f64; 4] = [
    0.183_434_642_495_649_8,
    0.525_532_409_916_329,
    0.796_666_477_413_626_7,
    0.960_289_856_497_536_3,
];
const GL8_WEIGHTS: [f64; 4] = [
    0.362_683_783_378_362,
    0.313_706_645_877_887_3,
    0.222_381_034_453_374_5,
    0.101_228_536_290_376_3,
];

/// How a kernel was computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum KernelRule {
    /// The erf/exp recurrence (cells at least sigma wide).
    ClosedForm,
    /// Composite 8-point Gauss-Legendre, sub-cells at most sigma / 2.
    GaussLegendre,
}

/// `M_k = integral_0^u tau^k phi(z0 + tau) dtau`, `k = 0..3`, for `z0 >= 0`
/// and `u > 0` (possibly infinite): the standard normal moments about the
/// end `z0` of an interval that extends away from the mean.
pub fn near_moments(z0: f64, u: f64) -> [f64; 4] {
    let a = StdPoint::new(z0);
    let b = StdPoint::new(z0 + u);
    let m0 = a.mass_to(&b);
    let (pa, pb) = (a.pdf, b.pdf);
    // u^k phi(z0 + u) is 0 where the density underflows (u = inf included).
    let (t1, t2) = if pb == 0.0 {
        (0.0, 0.0)
    } else {
        (u * pb, u * u * pb)
    };
    let m1 = pa - pb - z0 * m0;
    let m2 = m0 - z0 * m1 - t1;
    let m3 = 2.0 * m1 - z0 * m2 - t2;
    [m0, m1, m2, m3]
}

/// The convolution kernel of one grid axis.
#[derive(Clone, Debug)]
pub struct AxisKernel {
    /// Cells `D` on each side of a point.
    radius: usize,
    /// `w[d + D] = [W_0(d), .., W_3(d)]`, `d = -D .. D-1`.
    w: Vec<[f64; 4]>,
    /// `e[j] = [E_0(j), E_1(j), E_2(j)]`, `j = 0 .. D-1`.
    e: Vec<[f64; 3]>,
    rule: KernelRule,
}

impl AxisKernel {
    /// The kernel for spacing `h`, noise standard deviation `sigma` and the
    /// window cut at `tail_sds` standard deviations (all > 0). `force`
    /// picks the rule (tests); `None`: closed form for `h >= 2 sigma`.
    pub fn new(h: f64, sigma: f64, tail_sds: f64, force: Option<KernelRule>) -> AxisKernel {
        let radius = ((tail_sds * sigma / h) - 1e-9).ceil().max(1.0) as usize;
        let rule = force.unwrap_or(if h >= 2.0 * sigma {
            KernelRule::ClosedForm
        } else {
            KernelRule::GaussLegendre
        });
        let d_max = radius as i64;
        let w = (-d_max..d_max)
            .map(|d| match rule {
                KernelRule::ClosedForm => cell_closed(d, h, sigma),
                KernelRule::GaussLegendre => cell_gl(d, h, sigma),
            })
            .collect();
        let e = (0..radius)
            .map(|j| {
                let (z0, len) = (j as f64 * h, (radius - j) as f64 * h);
                match rule {
                    KernelRule::ClosedForm => {
                        let m = near_moments(z0 / sigma, len / sigma);
                        [m[0], sigma * m[1], sigma * sigma * m[2]]
                    }
                    KernelRule::GaussLegendre => {
                        let cells = radius - j;
                        let mut acc = [0.0; 3];
                        for c in 0..cells {
                            // e in [c h, (c+1) h]: the cell at offset j + c, in its own t.
                            let wc = cell_gl((j + c) as i64, h, sigma);
                            let s = c as f64 * h;
                            // e = s + t: e^k = sum binom s^(k-l) t^l (all terms >= 0).
                            acc[0] += wc[0];
                            acc[1] += s * wc[0] + wc[1];
                            acc[2] += s * s * wc[0] + 2.0 * s * wc[1] + wc[2];
                        }
                        acc
                    }
                }
            })
            .collect();
        AxisKernel { radius, w, e, rule }
    }

    /// `D`.
    pub fn radius(&self) -> usize {
        self.radius
    }

    /// The rule used.
    pub fn rule(&self) -> KernelRule {
        self.rule
    }

    /// `[W_0(d), .., W_3(d)]`, `-D <= d < D`.
    pub fn cell(&self, d: i64) -> [f64; 4] {
        self.w[(d + self.radius as i64) as usize]
    }

    /// `[E_0(j), E_1(j), E_2(j)]`, `0 <= j < D`.
    pub fn extension(&self, j: usize) -> [f64; 3] {
        self.e[j]
    }

    /// `out[i] = E[F(x_i + w)]` at every grid point, `F` the spline of
    /// `coefs` (`P - 1` pieces in local `t`, spacing `h`) extended by its
    /// quadratic Taylor polynomials at both ends; `out.len() = P`.
    pub fn convolve(&self, coefs: &[[f64; 4]], h: f64, out: &mut [f64]) {
        let p = out.len();
        debug_assert_eq!(coefs.len() + 1, p);
        let r = self.radius as i64;
        let cells = coefs.len() as i64;
        let first = coefs[0];
        let last = coefs[coefs.len() - 1];
        // l(e) = l0 + l1 e + l2 e^2 about lo; r(e) about hi (the last piece at t = h).
        let l = [first[0], first[1], first[2]];
        let rr = [
            ((last[3] * h + last[2]) * h + last[1]) * h + last[0],
            (3.0 * last[3] * h + 2.0 * last[2]) * h + last[1],
            3.0 * last[3] * h + last[2],
        ];
        for (i, o) in out.iter_mut().enumerate() {
            let ii = i as i64;
            let d_lo = (-r).max(-ii);
            let d_hi = (r - 1).min(cells - 1 - ii);
            let mut acc = 0.0;
            for d in d_lo..=d_hi {
                let c = &coefs[(ii + d) as usize];
                let w = &self.w[(d + r) as usize];
                acc += c[0] * w[0] + c[1] * w[1] + c[2] * w[2] + c[3] * w[3];
            }
            if i < self.radius {
                let e = &self.e[i];
                acc += l[0] * e[0] - l[1] * e[1] + l[2] * e[2];
            }
            let j = p - 1 - i;
            if j < self.radius {
                let e = &self.e[j];
                acc += rr[0] * e[0] + rr[1] * e[1] + rr[2] * e[2];
            }
            *o = acc;
        }
    }
}

/// `[W_0(d), .., W_3(d)]` in closed form (moments about the cell's end
/// nearest the mean).
fn cell_closed(d: i64, h: f64, sigma: f64) -> [f64; 4] {
    let u = h / sigma;
    if d >= 0 {
        // Cell [d h, (d+1) h], right of the mean: t = sigma tau.
        let m = near_moments(d as f64 * h / sigma, u);
        [
            m[0],
            sigma * m[1],
            sigma * sigma * m[2],
            sigma * sigma * sigma * m[3],
        ]
    } else {
        // Cell [d h, (d+1) h], left of the mean: its right end (d+1) h <= 0
        // is nearest; t = h - sigma tau, t^k expanded in tau.
        let m = near_moments(-(d + 1) as f64 * h / sigma, u);
        let (s1, s2, s3) = (
            sigma * m[1],
            sigma * sigma * m[2],
            sigma * sigma * sigma * m[3],
        );
        [
            m[0],
            h * m[0] - s1,
            h * h * m[0] - 2.0 * h * s1 + s2,
            h * h * h * m[0] - 3.0 * h * h * s1 + 3.0 * h * s2 - s3,
        ]
    }
}

/// `[W_0(d), .., W_3(d)]` by composite 8-point Gauss-Legendre on sub-cells
/// at most `sigma / 2` wide.
fn cell_gl(d: i64, h: f64, sigma: f64) -> [f64; 4] {
    let sub = ((2.0 * h / sigma) - 1e-9).ceil().max(1.0) as usize;
    let delta = h / sub as f64;
    let norm = 1.0 / (sigma * (2.0 * std::f64::consts::PI).sqrt());
    let inv2s2 = 0.5 / (sigma * sigma);
    let mut w = [0.0; 4];
    for s in 0..sub {
        let t0 = s as f64 * delta;
        for (&z, &wt) in GL8_NODES.iter().zip(&GL8_WEIGHTS) {
            for t in [t0 + 0.5 * delta * (1.0 - z), t0 + 0.5 * delta * (1.0 + z)] {
                let y = d as f64 * h + t;
                let g = 0.5 * delta * wt * norm * (-(y * y) * inv2s2).exp();
                w[0] += g;
                w[1] += g * t;
                w[2] += g * t * t;
                w[3] += g * t * t * t;
            }
        }
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::spline::CubicSpline;

    /// The two rules agree for cells at least sigma wide (the closed form is
    /// used from 2 sigma on), to rounding of the kernel's scale `h^k`.
    #[test]
    fn closed_form_and_gauss_legendre_agree() {
        for &(h, sigma) in &[
            (0.01, 0.002),
            (0.004, 0.002),
            (0.002, 0.002),
            (0.3, 0.2),
            (0.7, 0.1),
        ] {
            let a = AxisKernel::new(h, sigma, 10.0, Some(KernelRule::ClosedForm));
            let b = AxisKernel::new(h, sigma, 10.0, Some(KernelRule::GaussLegendre));
            let r = a.radius() as i64;
            for d in -r..r {
                let (x, y) = (a.cell(d), b.cell(d));
                for k in 0..4 {
                    let scale = h.powi(k as i32);
                    assert!(
                        (x[k] - y[k]).abs() <= 2e-15 * scale,
                        "h {h} sigma {sigma} d {d} k {k}: {} vs {}",
                        x[k],
                        y[k]
                    );
                }
            }
            for j in 0..a.radius() {
                let (x, y) = (a.extension(j), b.extension(j));
                for k in 0..3 {
                    let scale = (h * a.radius() as f64).powi(k as i32);
                    assert!(
                        (x[k] - y[k]).abs() <= 1e-15 * scale,
                        "ext h {h} sigma {sigma} j {j} k {k}: {} vs {}",
                        x[k],
                        y[k]
                    );
                }
            }
        }
    }

    /// The convolution equals the erf closed form of the spline's Gaussian
    /// integral where the window stays on the grid, and integrates
    /// quadratics exactly everywhere (the extension is exact for them).
    #[test]
    fn convolution_is_the_closed_form() {
        for &(h, sigma) in &[(0.01, 0.002), (0.05, 0.2), (0.02, 0.02)] {
            let p = 201;
            let xs: Vec<f64> = (0..p).map(|j| -1.0 + j as f64 * h).collect();
            let ys: Vec<f64> = xs.iter().map(|&x| (3.0 * x).sin() + x * x * x).collect();
            let mut s = CubicSpline::new();
            s.fit(&xs, &ys).unwrap();
            let k = AxisKernel::new(h, sigma, 10.0, None);
            let mut out = vec![0.0; p];
            k.convolve(s.coefs(), h, &mut out);
            let r = k.radius();
            for i in r..p - r {
                let want = s.gaussian_integral(xs[i], sigma, f64::NEG_INFINITY, f64::INFINITY);
                assert!(
                    (out[i] - want).abs() <= 2e-15 * (1.0 + want.abs()),
                    "h {h} sigma {sigma} i {i}: {} vs {want}",
                    out[i]
                );
            }
            let qs: Vec<f64> = xs.iter().map(|&x| 2.0 - x + 3.0 * x * x).collect();
            s.fit(&xs, &qs).unwrap();
            k.convolve(s.coefs(), h, &mut out);
            for i in 0..p {
                let want = 2.0 - xs[i] + 3.0 * (xs[i] * xs[i] + sigma * sigma);
                assert!(
                    (out[i] - want).abs() <= 1e-14 * (1.0 + want.abs()),
                    "quadratic h {h} sigma {sigma} i {i}: {} vs {want}",
                    out[i]
                );
            }
        }
    }
}
