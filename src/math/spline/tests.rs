//! Known answers for the spline: cubic reproduction, the MATLAB example,
//! minima, Gaussian integrals against quadrature.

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
    fn minimum_with_parabola_is_the_minimum_of_the_fitted_sum(
        (s, e) in spline_strategy().prop_filter("not-a-knot", |(x, _)| x.len() >= 4),
        w in 0.05..5.0f64,
        d in -6.0..6.0f64,
    ) {
        // The per-state fit it replaces: the spline of e + w/2 u^2 at u = s - d.
        let u: Vec<f64> = s.iter().map(|&sj| sj - d).collect();
        let v: Vec<f64> = u.iter().zip(&e).map(|(&uj, &ej)| ej + 0.5 * w * uj * uj).collect();
        let mut direct = CubicSpline::new();
        direct.fit(&u, &v).unwrap();
        let (u_direct, v_direct) = direct.minimum_on(u[0], u[u.len() - 1]);
        let mut sp = CubicSpline::new();
        sp.fit(&s, &e).unwrap();
        let (s_star, v_star) = sp.minimum_with_parabola(w, d, s[0], s[s.len() - 1]);
        let scale = v.iter().fold(1.0_f64, |m, x| m.max(x.abs()));
        prop_assert!(s_star >= s[0] && s_star <= s[s.len() - 1]);
        prop_assert!((v_star - v_direct).abs() <= 1e-11 * scale, "{v_star} vs {v_direct}");
        // The same minimiser, or (two minima of equal value to rounding) one where the
        // per-state spline is as low.
        prop_assert!(
            (s_star - d - u_direct).abs() <= 1e-8
                || (direct.eval(s_star - d) - v_direct).abs() <= 1e-11 * scale,
            "argmin {} vs {u_direct}", s_star - d
        );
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
