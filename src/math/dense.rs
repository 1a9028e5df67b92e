//! Small dense matrices as row-major slices: the Cholesky factorisations
//! (plain, for checks and covariances, and modified, for Newton steps), and
//! the checks a user's matrix must pass.

// Index loops read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

/// Cholesky factor `L` (lower triangle, row-major `n x n`) of the symmetric
/// matrix `a` (its lower triangle is read): `None` unless every pivot is
/// positive and finite, i.e. unless `a` is positive definite.
pub fn cholesky(a: &[f64], n: usize, l: &mut [f64]) -> Option<()> {
    for v in l[..n * n].iter_mut() {
        *v = 0.0;
    }
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if !(s > 0.0 && s.is_finite()) {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    Some(())
}

/// Modified Cholesky factorisation of the symmetric `n x n` matrix `h`
/// (lower triangle read) into `l`: a pivot that is not positive (relative to
/// the diagonal's scale) is replaced by `max(-pivot, floor)`, so the factors
/// are those of a positive definite matrix near `h` (and `h`'s own when it
/// is positive definite). Returns the number of modified pivots; `None` if
/// anything is not finite.
pub fn modified_cholesky(h: &[f64], floor: f64, n: usize, l: &mut [f64]) -> Option<usize> {
    let mut modified = 0;
    for i in 0..n {
        for j in 0..=i {
            let mut s = h[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if !s.is_finite() {
                return None;
            }
            if i == j {
                if s <= 1e-10 * h[i * n + i].abs().max(floor) {
                    s = (-s).max(floor);
                    modified += 1;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    Some(modified)
}

/// Solves `L L^T x = b` in place with a factor of [`cholesky`] or
/// [`modified_cholesky`].
pub fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

/// What is wrong with a matrix that must be symmetric and positive
/// (semi-)definite, if anything: a non-finite entry, an asymmetry beyond
/// rounding (`1e-12` relative to the largest entry), or a negative (or, with
/// `strict`, a non-positive) eigenvalue, found by a Cholesky factorisation
/// of `a + shift I` (`shift` 0 with `strict`, else a rounding-sized one).
pub fn definiteness_issue(a: &[f64], n: usize, strict: bool) -> Option<String> {
    if let Some(v) = a[..n * n].iter().find(|v| !v.is_finite()) {
        return Some(format!("has the entry {v}, not a finite number"));
    }
    let scale = a[..n * n].iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    for i in 0..n {
        for j in 0..i {
            if (a[i * n + j] - a[j * n + i]).abs() > 1e-12 * scale {
                return Some(format!(
                    "is not symmetric (entry ({}, {}) = {} but ({}, {}) = {})",
                    i + 1,
                    j + 1,
                    a[i * n + j],
                    j + 1,
                    i + 1,
                    a[j * n + i]
                ));
            }
        }
    }
    let mut shifted = a[..n * n].to_vec();
    if !strict {
        // Semi-definite: a zero eigenvalue is allowed, so test `a + eps I`.
        let eps = 1e-12 * scale.max(f64::MIN_POSITIVE);
        for i in 0..n {
            shifted[i * n + i] += eps;
        }
    }
    let mut l = vec![0.0; n * n];
    if cholesky(&shifted, n, &mut l).is_none() {
        let what = if strict {
            "positive definite"
        } else {
            "positive semi-definite"
        };
        return Some(format!("is not {what}"));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_rebuilds_its_input_and_refuses_indefinite() {
        let a = [4.0, 2.0, 0.4, 2.0, 5.0, 1.0, 0.4, 1.0, 3.0];
        let mut l = [0.0; 9];
        cholesky(&a, 3, &mut l).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let s: f64 = (0..3).map(|k| l[i * 3 + k] * l[j * 3 + k]).sum();
                assert!((s - a[i * 3 + j]).abs() < 1e-14);
            }
        }
        let mut b = [1.0, 2.0, 3.0];
        cholesky_solve(&l, 3, &mut b);
        for i in 0..3 {
            let s: f64 = (0..3).map(|k| a[i * 3 + k] * b[k]).sum();
            assert!((s - [1.0, 2.0, 3.0][i]).abs() < 1e-13);
        }
        assert!(cholesky(&[1.0, 2.0, 2.0, 1.0], 2, &mut l).is_none());
    }

    #[test]
    fn modified_cholesky_turns_a_negative_pivot_positive() {
        let h = [4.0, 1.0, 1.0, 3.0];
        let mut l = [0.0; 4];
        assert_eq!(modified_cholesky(&h, 1.0, 2, &mut l), Some(0));
        let bad = [1.0, 2.0, 2.0, 1.0];
        // Pivots 1 and 1 - 4 = -3: the second becomes 3, a descent metric.
        assert_eq!(modified_cholesky(&bad, 1.0, 2, &mut l), Some(1));
        assert!((l[3] - 3f64.sqrt()).abs() < 1e-14);
    }

    #[test]
    fn definiteness_is_named() {
        assert!(definiteness_issue(&[1.0, 0.0, 0.0, 0.0], 2, false).is_none());
        assert!(definiteness_issue(&[1.0, 0.0, 0.0, 0.0], 2, true)
            .unwrap()
            .contains("positive definite"));
        assert!(definiteness_issue(&[1.0, 0.5, 0.4, 1.0], 2, false)
            .unwrap()
            .contains("not symmetric"));
        assert!(definiteness_issue(&[1.0, 2.0, 2.0, 1.0], 2, false)
            .unwrap()
            .contains("semi-definite"));
        assert!(definiteness_issue(&[f64::NAN, 0.0, 0.0, 1.0], 2, false).is_some());
    }
}
