//! Standard normal density, distribution and tail functions, Gaussian interval masses and
//! the probabilists' Gauss-Hermite rule.
//!
//! Everything is written so that probabilities far in either tail keep full *relative*
//! accuracy: a mass such as `P(8 < Z < 9) ~ 6e-16` is never formed as a difference of two
//! numbers close to one. The trick is to carry, for every point `z`, the *smaller* tail
//! `min(Phi(z), 1 - Phi(z)) = erfc(|z|/sqrt 2)/2` (see [`StdPoint`]) and to combine tails
//! according to where the interval lies relative to the mean.

/// `1/sqrt(2 pi)`.
const INV_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

/// Standard normal density `phi(z) = exp(-z^2/2)/sqrt(2 pi)`.
#[inline]
pub fn normal_pdf(z: f64) -> f64 {
    INV_SQRT_2PI * libm::exp(-0.5 * z * z)
}

/// Standard normal distribution `Phi(z) = erfc(-z/sqrt 2)/2`.
///
/// The erfc form keeps full relative accuracy in the lower tail (`Phi(-30) ~ 5e-198`),
/// where `(1 + erf(z/sqrt 2))/2` would cancel to zero.
#[inline]
pub fn normal_cdf(z: f64) -> f64 {
    0.5 * libm::erfc(-z * std::f64::consts::FRAC_1_SQRT_2)
}

/// Standard normal survival function `1 - Phi(z) = erfc(z/sqrt 2)/2`, accurate in the upper tail.
#[inline]
pub fn normal_sf(z: f64) -> f64 {
    0.5 * libm::erfc(z * std::f64::consts::FRAC_1_SQRT_2)
}

/// The standard normal quantile `Phi^-1(p)` for `0 < p < 1`: Acklam's
/// rational approximation (relative error below 1.2e-9) refined by one
/// Halley step on `Phi`, to about machine precision.
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    if !(p > 0.0 && p < 1.0) {
        return f64::NAN;
    }
    let tail = |q: f64| {
        let t = (-2.0 * q.ln()).sqrt();
        (((((C[0] * t + C[1]) * t + C[2]) * t + C[3]) * t + C[4]) * t + C[5])
            / ((((D[0] * t + D[1]) * t + D[2]) * t + D[3]) * t + 1.0)
    };
    let x = if p < 0.02425 {
        tail(p)
    } else if p > 1.0 - 0.02425 {
        -tail(1.0 - p)
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    };
    // Halley: e = Phi(x) - p, x -= e / (phi(x) + x e / 2) with phi(x) = e / u.
    let e = if x < 0.0 {
        normal_cdf(x) - p
    } else {
        (1.0 - p) - normal_sf(x)
    };
    let u = e / normal_pdf(x);
    x - u / (1.0 + 0.5 * x * u)
}

/// A standardised point `z` with its smaller tail probability and its density, computed once
/// (one `erfc` and one `exp`) and shared by the intervals that meet at `z`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StdPoint {
    /// The standardised abscissa (may be `+-inf`).
    pub z: f64,
    /// `min(Phi(z), 1 - Phi(z)) = erfc(|z|/sqrt 2)/2`, always accurate.
    pub tail: f64,
    /// `phi(z)`.
    pub pdf: f64,
}

impl StdPoint {
    /// Evaluates the tail and the density at `z`.
    #[inline]
    pub fn new(z: f64) -> Self {
        StdPoint {
            z,
            tail: 0.5 * libm::erfc(z.abs() * std::f64::consts::FRAC_1_SQRT_2),
            pdf: normal_pdf(z),
        }
    }

    /// The tail only (the density left at 0): for masses, which need no density,
    /// at the price of one `erfc` instead of an `erfc` and an `exp`.
    #[inline]
    pub fn tail_only(z: f64) -> Self {
        StdPoint {
            z,
            tail: 0.5 * libm::erfc(z.abs() * std::f64::consts::FRAC_1_SQRT_2),
            pdf: 0.0,
        }
    }

    /// `Phi(b) - Phi(a)` for `a = self.z <= b = other.z`, from the two smaller tails:
    /// both below 0: `tail_b - tail_a`; both above 0: `tail_a - tail_b` (the survival form);
    /// straddling 0: `1 - tail_a - tail_b`. No difference of two numbers near one is formed,
    /// so the result has full relative accuracy in both tails (up to the inherent
    /// conditioning of a narrow interval). Clamped at 0 against rounding; NaN propagates.
    #[inline]
    pub fn mass_to(&self, other: &StdPoint) -> f64 {
        let m = if other.z <= 0.0 {
            other.tail - self.tail
        } else if self.z >= 0.0 {
            self.tail - other.tail
        } else {
            1.0 - self.tail - other.tail
        };
        // Not `max`, which would turn a NaN into 0.
        if m < 0.0 {
            0.0
        } else {
            m
        }
    }
}

/// Mass of `N(mean, sd^2)` on `[a, b]` (`a <= b`, either may be `+-inf`), `sd > 0`.
///
/// Accurate in both tails: above the mean it is computed as a difference of survival
/// functions, below the mean as a difference of distribution functions (see
/// [`StdPoint::mass_to`]). Returns 0 when `b <= a`, NaN for NaN input.
pub fn interval_mass(mean: f64, sd: f64, a: f64, b: f64) -> f64 {
    if b <= a {
        return 0.0;
    }
    let pa = StdPoint::tail_only((a - mean) / sd);
    let pb = StdPoint::tail_only((b - mean) / sd);
    pa.mass_to(&pb)
}

/// The cell masses of a uniform grid seen from one of its points, by index offset: with
/// `r = spacing / sd`, `interior[d]` is the standard normal mass of `[(d - 1/2) r, (d + 1/2) r]`
/// and `tail[d]` the mass above `(d - 1/2) r` (what a border cell at distance d collects,
/// its own half cell and everything beyond). One `erfc` per cell boundary, shared by the two
/// cells that meet there (the interior masses are differences of upper tails, accurate far
/// out, down to [`NEGLIGIBLE_TAIL`]; smaller tails are 0). `interior` and `tail` must have the
/// same length.
pub fn uniform_cell_kernel(r: f64, interior: &mut [f64], tail: &mut [f64]) {
    assert_eq!(
        interior.len(),
        tail.len(),
        "uniform_cell_kernel: length mismatch"
    );
    let n = tail.len();
    if n == 0 {
        return;
    }
    // The tails fall with d: from the first below NEGLIGIBLE_TAIL on they are
    // left 0 (what they would add to an expectation is far below rounding),
    // which saves their erfc on wide grids.
    let mut cut = n;
    for (d, t) in tail.iter_mut().enumerate() {
        *t = if d > cut {
            0.0
        } else {
            normal_sf((d as f64 - 0.5) * r)
        };
        if d < cut && *t < NEGLIGIBLE_TAIL {
            cut = d;
        }
    }
    // The centre cell is symmetric: erf avoids 1 - 2 Q(r/2) losing digits when r is small.
    interior[0] = libm::erf(0.5 * r * std::f64::consts::FRAC_1_SQRT_2);
    for d in 1..n {
        let next = if d + 1 < n {
            tail[d + 1]
        } else if d >= cut {
            0.0
        } else {
            normal_sf((d as f64 + 0.5) * r)
        };
        interior[d] = tail[d] - next;
    }
}

/// A Gaussian tail below which [`uniform_cell_kernel`] counts the mass as 0:
/// against the unit total mass, 1e-30 is fourteen orders of magnitude below
/// rounding.
pub const NEGLIGIBLE_TAIL: f64 = 1e-30;

/// Gaussian mass of each point's cell, for sorted `points`: the cell of `points[i]` is bounded by
/// the midpoints to its neighbours, the first cell extends to `-inf` and the last to `+inf`, so the
/// masses sum to one. A single point gets mass 1. Writes `out[i]`; no allocation
/// (one `erfc` per midpoint, each shared by the two cells it separates).
///
/// # Panics
/// If `out.len() != points.len()`.
pub fn cell_masses(points: &[f64], mean: f64, sd: f64, out: &mut [f64]) {
    assert_eq!(
        points.len(),
        out.len(),
        "cell_masses: out.len() must equal points.len()"
    );
    let n = points.len();
    if n == 0 {
        return;
    }
    let mut left = StdPoint {
        z: f64::NEG_INFINITY,
        tail: 0.0,
        pdf: 0.0,
    };
    for i in 0..n {
        let right = if i + 1 < n {
            let z = (0.5 * (points[i] + points[i + 1]) - mean) / sd;
            // Beyond 12 sd a tail is below 2e-33: against the unit mass it is
            // 0 (the masses still sum to one), and its erfc is saved.
            if z.abs() > 12.0 {
                StdPoint {
                    z,
                    tail: 0.0,
                    pdf: 0.0,
                }
            } else {
                StdPoint::tail_only(z)
            }
        } else {
            StdPoint {
                z: f64::INFINITY,
                tail: 0.0,
                pdf: 0.0,
            }
        };
        out[i] = left.mass_to(&right);
        left = right;
    }
}

/// Probabilists' Gauss-Hermite rule with `n` nodes for `E[h(Z)]`, `Z ~ N(0, 1)`:
/// returns `(nodes, weights)`, nodes ascending, weights summing to one; exact for
/// polynomials of degree `< 2n`.
///
/// Golub-Welsch: the nodes are the eigenvalues of the Jacobi matrix of the orthonormal
/// Hermite polynomials (zero diagonal, off-diagonal `sqrt(k)`, from
/// `sqrt(k+1) p_{k+1} = z p_k - sqrt(k) p_{k-1}`). Each node is then polished by Newton on
/// `p_n` (with `p_n' = sqrt(n) p_{n-1}`), and the weights are the Christoffel numbers
/// `1 / sum_{k<n} p_k(z_i)^2`, which are more accurate for the small outer weights than the
/// squared first eigenvector components. Allocates; meant for offline set-up. `n = 0` gives
/// empty vectors.
pub fn gauss_hermite(n: usize) -> (Vec<f64>, Vec<f64>) {
    if n == 0 {
        return (Vec::new(), Vec::new());
    }
    let jacobi = nalgebra::DMatrix::from_fn(n, n, |i, j| {
        if i + 1 == j || j + 1 == i {
            ((i.max(j)) as f64).sqrt()
        } else {
            0.0
        }
    });
    let mut nodes: Vec<f64> = nalgebra::SymmetricEigen::new(jacobi)
        .eigenvalues
        .iter()
        .copied()
        .collect();
    nodes.sort_by(f64::total_cmp);

    // (p_n(z), p_{n-1}(z), sum_{k<n} p_k(z)^2) by the orthonormal three-term recurrence.
    let eval = |z: f64| {
        let (mut prev, mut cur) = (0.0_f64, 1.0_f64);
        let mut sumsq = 0.0;
        for k in 0..n {
            sumsq += cur * cur;
            let next = (z * cur - (k as f64).sqrt() * prev) / ((k + 1) as f64).sqrt();
            prev = cur;
            cur = next;
        }
        (cur, prev, sumsq)
    };
    let mut weights = Vec::with_capacity(n);
    for z in nodes.iter_mut() {
        for _ in 0..3 {
            let (pn, pn1, _) = eval(*z);
            let dp = (n as f64).sqrt() * pn1;
            if dp == 0.0 || !dp.is_finite() {
                break;
            }
            let step = pn / dp;
            *z -= step;
            if step.abs() <= 1e-16 * z.abs().max(1.0) {
                break;
            }
        }
        weights.push(1.0 / eval(*z).2);
    }
    // The rule is symmetric: enforce it exactly (odd moments vanish to rounding).
    for i in 0..n / 2 {
        let j = n - 1 - i;
        let z = 0.5 * (nodes[j] - nodes[i]);
        let w = 0.5 * (weights[i] + weights[j]);
        nodes[i] = -z;
        nodes[j] = z;
        weights[i] = w;
        weights[j] = w;
    }
    if n % 2 == 1 {
        nodes[n / 2] = 0.0;
    }
    let total: f64 = weights.iter().sum();
    weights.iter_mut().for_each(|w| *w /= total);
    (nodes, weights)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs().max(f64::MIN_POSITIVE)
    }

    #[test]
    fn the_quantile_inverts_the_distribution() {
        // Phi^-1(0.95) and Phi^-1(0.999) to 16 digits (mpmath).
        assert!((normal_quantile(0.95) - 1.644_853_626_951_472_2).abs() < 1e-14);
        assert!((normal_quantile(0.999) - 3.090_232_306_167_813_5).abs() < 1e-13);
        assert_eq!(normal_quantile(0.5), 0.0);
        for &p in &[
            1e-12,
            1e-6,
            0.01,
            0.02425,
            0.3,
            0.7,
            0.97575,
            0.99,
            1.0 - 1e-9,
        ] {
            let x = normal_quantile(p);
            let back = if p < 0.5 {
                normal_cdf(x)
            } else {
                1.0 - normal_sf(x)
            };
            assert!(rel(back, p) < 1e-13, "p {p}: Phi({x}) = {back}");
            if (0.01..=0.99).contains(&p) {
                // Symmetry, where 1 - p is exact enough to show it.
                assert!((normal_quantile(1.0 - p) + x).abs() < 1e-12);
            }
        }
        assert!(normal_quantile(0.0).is_nan() && normal_quantile(1.0).is_nan());
    }

    #[test]
    fn known_values() {
        assert_eq!(normal_cdf(0.0), 0.5);
        assert_eq!(normal_sf(0.0), 0.5);
        assert!(rel(normal_cdf(1.96), 0.975_002_104_851_779_5) < 1e-14);
        assert!(rel(normal_sf(8.0), 6.220_960_574_271_78e-16) < 1e-12);
        assert!(rel(normal_cdf(-8.0), 6.220_960_574_271_78e-16) < 1e-12);
        assert!(rel(normal_pdf(0.0), INV_SQRT_2PI) < 1e-15);
        assert!(rel(normal_pdf(1.0), 0.241_970_724_519_143_37) < 1e-14);
        assert_eq!(normal_cdf(f64::NEG_INFINITY), 0.0);
        assert_eq!(normal_cdf(f64::INFINITY), 1.0);
    }

    #[test]
    fn interval_mass_tails_and_infinite_ends() {
        let (m, s) = (1.5, 2.0);
        // Upper tail: [m + 8s, m + 9s] = sf(8) - sf(9), both tiny.
        let want = normal_sf(8.0) - normal_sf(9.0);
        assert!(rel(interval_mass(m, s, m + 8.0 * s, m + 9.0 * s), want) < 1e-12);
        // Lower tail mirrors it.
        assert!(rel(interval_mass(m, s, m - 9.0 * s, m - 8.0 * s), want) < 1e-12);
        // Deeper: [20, 21] standard.
        let want = normal_sf(20.0) - normal_sf(21.0);
        assert!(want > 0.0);
        assert!(rel(interval_mass(0.0, 1.0, 20.0, 21.0), want) < 1e-12);
        // Infinite ends.
        assert_eq!(
            interval_mass(0.0, 1.0, f64::NEG_INFINITY, f64::INFINITY),
            1.0
        );
        assert!(rel(interval_mass(0.0, 1.0, 3.0, f64::INFINITY), normal_sf(3.0)) < 1e-15);
        assert!(
            rel(
                interval_mass(0.0, 1.0, f64::NEG_INFINITY, -3.0),
                normal_sf(3.0)
            ) < 1e-15
        );
        assert!(
            rel(
                interval_mass(0.0, 1.0, -1.0, 2.0),
                normal_cdf(2.0) - normal_cdf(-1.0)
            ) < 1e-15
        );
        assert_eq!(interval_mass(0.0, 1.0, 2.0, 2.0), 0.0);
    }

    #[test]
    fn cell_masses_sum_to_one() {
        let pts = [-3.0, -1.0, -0.2, 0.5, 0.6, 2.0, 7.0];
        let mut out = [0.0; 7];
        cell_masses(&pts, 0.3, 1.3, &mut out);
        let total: f64 = out.iter().sum();
        assert!((total - 1.0).abs() < 1e-15);
        assert!(out.iter().all(|&w| w >= 0.0));
        // Interior cell equals the interval mass between midpoints.
        let want = interval_mass(0.3, 1.3, -0.6, 0.15);
        assert!(rel(out[2], want) < 1e-14);
        // Last cell far in the upper tail keeps relative accuracy.
        assert!(rel(out[6], normal_sf((4.5 - 0.3) / 1.3)) < 1e-13);

        let mut one = [0.0];
        cell_masses(&[42.0], 0.0, 1.0, &mut one);
        assert_eq!(one[0], 1.0);
        cell_masses(&[], 0.0, 1.0, &mut []);
    }

    #[test]
    fn gauss_hermite_moments() {
        // E[Z^k] = (k-1)!! for even k, 0 for odd k.
        let double_fact = |k: usize| (1..k).step_by(2).map(|j| j as f64).product::<f64>();
        for n in 1..=20 {
            let (z, w) = gauss_hermite(n);
            assert_eq!(z.len(), n);
            assert!(z.windows(2).all(|p| p[0] < p[1]));
            assert!(w.iter().all(|&wi| wi > 0.0));
            for k in 0..2 * n {
                let got: f64 = z
                    .iter()
                    .zip(&w)
                    .map(|(zi, wi)| wi * zi.powi(k as i32))
                    .sum();
                let want = if k % 2 == 1 { 0.0 } else { double_fact(k) };
                // Odd moments cancel: measure the error against E|Z|^k of the rule.
                let scale: f64 = z
                    .iter()
                    .zip(&w)
                    .map(|(zi, wi)| wi * zi.abs().powi(k as i32))
                    .sum();
                assert!(
                    (got - want).abs() <= 1e-12 * scale.max(1.0),
                    "n={n} k={k}: {got} vs {want}"
                );
            }
        }
        let (z, w) = gauss_hermite(3);
        assert!(rel(z[2], 3f64.sqrt()) < 1e-15);
        assert!(rel(w[1], 2.0 / 3.0) < 1e-15);
        assert_eq!(gauss_hermite(0), (vec![], vec![]));
    }

    #[test]
    fn uniform_kernel_matches_interval_masses() {
        for r in [1e-3, 0.05, 0.7, 3.0] {
            let mut interior = [0.0; 40];
            let mut tail = [0.0; 40];
            uniform_cell_kernel(r, &mut interior, &mut tail);
            for d in 0..40 {
                let df = d as f64;
                let m = interval_mass(0.0, 1.0, (df - 0.5) * r, (df + 0.5) * r);
                let t = interval_mass(0.0, 1.0, (df - 0.5) * r, f64::INFINITY);
                // Relative accuracy down to the negligible tail, 0 beyond it.
                let tol = |exact: f64| {
                    if exact >= NEGLIGIBLE_TAIL {
                        1e-12 * exact
                    } else {
                        NEGLIGIBLE_TAIL
                    }
                };
                assert!(
                    (interior[d] - m).abs() <= tol(m),
                    "r={r} d={d}: {} vs {m}",
                    interior[d]
                );
                assert!((tail[d] - t).abs() <= tol(t), "r={r} d={d}");
            }
            // a whole line of cells holds all the mass
            let total =
                interior[0] + 2.0 * interior[1..].iter().sum::<f64>() + 2.0 * normal_sf(39.5 * r);
            assert!((total - 1.0).abs() < 1e-12, "r={r}: {total}");
        }
    }
}
