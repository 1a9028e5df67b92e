//! Scalar unscented transformation (thesis (3.52)-(3.53), Appendix D, scaled form D.15).
//!
//! For a scalar `x ~ (mean, var)` three sigma points carry the first two moments through a
//! nonlinearity `y = f(x)`:
//! `E[y] ~ sum_i wm_i f(x_i)`, `Var[y] ~ sum_i wc_i (f(x_i) - E[y])^2`.
//!
//! For a quadratic `f(x) = a x^2 + b x + c` and Gaussian `x ~ N(m, v)` (exact moments
//! `E[y] = a(m^2+v) + bm + c`, `Var[y] = (2am+b)^2 v + 2 a^2 v^2`) these weights give:
//! * unscaled, any `kappa`: exact mean; variance `(2am+b)^2 v + kappa a^2 v^2`, exact at
//!   `kappa = 2` (the sigma points then match the Gaussian fourth moment, `kurtosis = 1 + kappa`);
//! * scaled (`alpha`, `kappa = 2`): exact mean; variance `(2am+b)^2 v + (2 alpha^2 + beta) a^2 v^2`,
//!   so exact for `beta = 2 - 2 alpha^2`: `beta = 0` at `alpha = 1` (the unscaled rule) and
//!   `beta -> 2` as `alpha -> 0` (Julier's "beta = 2 is optimal for Gaussians").

/// Sigma points and weights of the scalar (n = 1) UT.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SigmaPoints {
    /// `[mean, mean - spread, mean + spread]`.
    pub points: [f64; 3],
    /// Weights for the mean (sum to one).
    pub weights_mean: [f64; 3],
    /// Weights for the variance.
    pub weights_cov: [f64; 3],
}

/// Unscaled UT (alpha = 1): points `mean`, `mean -+ sqrt((1+kappa) var)`, weights
/// `kappa/(1+kappa)`, `1/(2(1+kappa))` each (`points[0]` is the mean). Covariance weights equal
/// the mean weights. Requires `var >= 0` and `kappa > -1`.
#[inline]
pub fn sigma_points(mean: f64, var: f64, kappa: f64) -> SigmaPoints {
    let spread = ((1.0 + kappa) * var).sqrt();
    let w0 = kappa / (1.0 + kappa);
    let wi = 0.5 / (1.0 + kappa);
    let w = [w0, wi, wi];
    SigmaPoints {
        points: [mean, mean - spread, mean + spread],
        weights_mean: w,
        weights_cov: w,
    }
}

/// Scaled UT (Julier 2002, thesis D.15): points `mean -+ alpha sqrt((1+kappa) var)`, mean weights
/// `w0 = (omega0 + alpha^2 - 1)/alpha^2`, `wi = omegai/alpha^2` with `omega` the unscaled weights
/// of [`sigma_points`]; covariance weight `w0c = w0 + (1 - alpha^2 + beta)`, `wic = wi`
/// (`beta = 0` is the thesis' D.15 exactly). Equivalent to `lambda = alpha^2 (1+kappa) - 1`,
/// `w0 = lambda/(1+lambda)`, `wi = 1/(2(1+lambda))`. Requires `alpha > 0`.
///
/// For a quadratic `f` and Gaussian `x` (kappa = 2) the variance error is `(2 alpha^2 + beta - 2) a^2 v^2`
/// (see the module docs), so `beta = 2` is exact only in the limit `alpha -> 0`.
#[inline]
pub fn scaled_sigma_points(mean: f64, var: f64, kappa: f64, alpha: f64, beta: f64) -> SigmaPoints {
    let a2 = alpha * alpha;
    let spread = alpha * ((1.0 + kappa) * var).sqrt();
    let omega0 = kappa / (1.0 + kappa);
    let omegai = 0.5 / (1.0 + kappa);
    let w0 = (omega0 + a2 - 1.0) / a2;
    let wi = omegai / a2;
    SigmaPoints {
        points: [mean, mean - spread, mean + spread],
        weights_mean: [w0, wi, wi],
        weights_cov: [w0 + (1.0 - a2 + beta), wi, wi],
    }
}

/// Mean and variance of `y = f(x)` from sigma points (thesis (3.52)-(3.53)):
/// `ybar = sum wm_i f(x_i)`, `var = sum wc_i (f(x_i) - ybar)^2`. Calls `f` three times.
/// The variance is not clamped: with a negative centre weight it can come out negative.
#[inline]
pub fn transform(sp: &SigmaPoints, f: impl Fn(f64) -> f64) -> (f64, f64) {
    let y = sp.points.map(f);
    let mean = sp.weights_mean[0] * y[0] + sp.weights_mean[1] * y[1] + sp.weights_mean[2] * y[2];
    let dev = y.map(|yi| yi - mean);
    let var = sp.weights_cov[0] * dev[0] * dev[0]
        + sp.weights_cov[1] * dev[1] * dev[1]
        + sp.weights_cov[2] * dev[2] * dev[2];
    (mean, var)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * b.abs().max(1.0)
    }

    const CASES: [(f64, f64, f64, f64, f64); 4] = [
        // (a, b, c, m, v)
        (1.0, 0.0, 0.0, 0.0, 1.0),
        (0.7, -1.3, 2.0, 0.4, 2.5),
        (-2.0, 0.5, -1.0, -3.0, 0.2),
        (3.0, 1.0, 0.0, 10.0, 1e-3),
    ];

    fn quad(a: f64, b: f64, c: f64) -> impl Fn(f64) -> f64 {
        move |x| a * x * x + b * x + c
    }

    #[test]
    fn unscaled_quadratic_exact_at_kappa_2() {
        for (a, b, c, m, v) in CASES {
            let (ym, yv) = transform(&sigma_points(m, v, 2.0), quad(a, b, c));
            assert!(close(ym, a * (m * m + v) + b * m + c, 1e-13));
            let g = 2.0 * a * m + b;
            assert!(close(yv, g * g * v + 2.0 * a * a * v * v, 1e-12), "{yv}");
        }
    }

    #[test]
    fn unscaled_weights_and_points() {
        let sp = sigma_points(1.0, 4.0, 2.0);
        assert_eq!(sp.points[0], 1.0);
        assert!(close(sp.points[2] - 1.0, 12f64.sqrt(), 1e-15));
        assert!(close(sp.points[1] - 1.0, -(12f64.sqrt()), 1e-15));
        assert!(close(sp.weights_mean.iter().sum::<f64>(), 1.0, 1e-15));
        assert_eq!(sp.weights_mean, sp.weights_cov);
        // Unscaled UT is the scaled one with alpha = 1, beta = 0.
        let sc = scaled_sigma_points(1.0, 4.0, 2.0, 1.0, 0.0);
        for i in 0..3 {
            assert!(close(sc.points[i], sp.points[i], 1e-15));
            assert!(close(sc.weights_mean[i], sp.weights_mean[i], 1e-15));
            assert!(close(sc.weights_cov[i], sp.weights_cov[i], 1e-15));
        }
    }

    #[test]
    fn scaled_quadratic_known_answers() {
        for alpha in [1e-3, 0.1, 0.5, 1.0, 1.7] {
            for (a, b, c, m, v) in CASES {
                let g = 2.0 * a * m + b;
                let exact_mean = a * (m * m + v) + b * m + c;
                for beta in [0.0, 2.0, 2.0 - 2.0 * alpha * alpha] {
                    // Tolerance: tiny alpha has weights ~1/alpha^2 with cancellation.
                    let tol = 1e-12 / (alpha * alpha);
                    let sp = scaled_sigma_points(m, v, 2.0, alpha, beta);
                    assert!(close(sp.weights_mean.iter().sum::<f64>(), 1.0, tol));
                    let (ym, yv) = transform(&sp, quad(a, b, c));
                    assert!(
                        close(ym, exact_mean, tol),
                        "alpha={alpha}: {ym} vs {exact_mean}"
                    );
                    // Documented D.15 behaviour: the fourth-moment term is (2 alpha^2 + beta) a^2 v^2.
                    let want = g * g * v + (2.0 * alpha * alpha + beta) * a * a * v * v;
                    assert!(
                        close(yv, want, tol),
                        "alpha={alpha} beta={beta}: {yv} vs {want}"
                    );
                }
                // beta = 2 - 2 alpha^2 is exact; beta = 2 is exact as alpha -> 0.
                let exact_var = g * g * v + 2.0 * a * a * v * v;
                let sp = scaled_sigma_points(m, v, 2.0, alpha, 2.0 - 2.0 * alpha * alpha);
                assert!(close(
                    transform(&sp, quad(a, b, c)).1,
                    exact_var,
                    1e-12 / (alpha * alpha)
                ));
            }
        }
        let (a, m, v): (f64, f64, f64) = (1.5, 0.3, 0.8);
        let exact_var = (2.0 * a * m).powi(2) * v + 2.0 * a * a * v * v;
        let sp = scaled_sigma_points(m, v, 2.0, 1e-4, 2.0);
        let yv = transform(&sp, |x| a * x * x).1;
        assert!(close(yv, exact_var, 1e-6), "{yv} vs {exact_var}");
    }

    #[test]
    fn linear_exact_for_any_kappa() {
        let f = |x: f64| -2.5 * x + 4.0;
        for kappa in [-0.5, 0.0, 0.5, 2.0, 10.0] {
            let (m, v) = (1.2, 0.6);
            let (ym, yv) = transform(&sigma_points(m, v, kappa), f);
            assert!(close(ym, f(m), 1e-14));
            assert!(close(yv, 6.25 * v, 1e-13));
            for alpha in [0.01, 0.5, 1.0] {
                let (ym, yv) = transform(&scaled_sigma_points(m, v, kappa, alpha, 0.0), f);
                assert!(close(ym, f(m), 1e-9));
                // The extra centre covariance weight multiplies a zero deviation.
                assert!(close(yv, 6.25 * v, 1e-9));
            }
        }
    }
}
