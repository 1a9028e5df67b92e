//! Finite-horizon linear-quadratic regulator by the backward Riccati recursion
//! (thesis Appendix C, (C.13)-(C.14)).
//!
//! For `x_{k+1} = A x_k + B u_k` and cost `sum_{k<N} (x_k' Q x_k + u_k' R u_k) + x_N' Q_N x_N`:
//! `K_N = Q_N`,
//! `L_k = (B' K_{k+1} B + R)^{-1} B' K_{k+1} A` (C.14), `u_k = -L_k x_k`,
//! `K_k = A' K_{k+1} A - A' K_{k+1} B L_k + Q` (C.13),
//! and the optimal cost from `x_0` is `x_0' K_0 x_0`.

use nalgebra::DMatrix;

/// Scalar finite-horizon LQ: `x_{k+1} = a x_k + b u_k`, cost
/// `sum_{k<N} (q x_k^2 + r u_k^2) + qn x_N^2`. Fills `k_out[0..=N]` with `K_k` ((C.13),
/// `K_N = qn`) and `gains[0..N]` with `L_k` ((C.14), `u_k = -L_k x_k`), `N = gains.len()`.
///
/// With `D = b^2 K_{k+1} + r`: `L_k = a b K_{k+1} / D` and (C.13) is evaluated as
/// `K_k = q + a^2 K_{k+1} r / D`, algebraically equal to `q + a^2 K - a b K L` but free of
/// cancellation (and exactly `q` for `r = 0`). If `D = 0` (no control authority and no
/// control cost) `L_k = 0` and `K_k = q + a^2 K_{k+1}`. No allocation.
///
/// # Panics
/// If `k_out.len() != gains.len() + 1`.
pub fn scalar_gains(a: f64, b: f64, q: f64, r: f64, qn: f64, gains: &mut [f64], k_out: &mut [f64]) {
    let n = gains.len();
    assert_eq!(
        k_out.len(),
        n + 1,
        "scalar_gains: k_out.len() must be gains.len() + 1"
    );
    k_out[n] = qn;
    for k in (0..n).rev() {
        let kn = k_out[k + 1];
        let den = b * b * kn + r;
        if den == 0.0 {
            gains[k] = 0.0;
            k_out[k] = q + a * a * kn;
        } else {
            gains[k] = a * b * kn / den;
            k_out[k] = q + a * a * kn * r / den;
        }
    }
}

/// Matrix version of (C.13)/(C.14), time-invariant `A` (n x n), `B` (n x m), `Q`, `R`, `QN`,
/// horizon `N`: returns `(L_0..L_{N-1}, K_0..K_N)`.
///
/// `L_k` solves `(B' K B + R) L = B' K A` by Cholesky (LU, then the pseudo-inverse, if the
/// system matrix is only semi-definite). `K_k` is evaluated in the Joseph form
/// `Q + L' R L + (A - B L)' K (A - B L)`, which equals (C.13) at the optimal `L` but stays
/// symmetric positive semi-definite under rounding; it is symmetrised explicitly. Allocates
/// (offline use).
pub fn matrix_gains(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    qn: &DMatrix<f64>,
    horizon: usize,
) -> (Vec<DMatrix<f64>>, Vec<DMatrix<f64>>) {
    let mut ks = vec![qn.clone(); horizon + 1];
    let mut gains = vec![DMatrix::zeros(b.ncols(), a.ncols()); horizon];
    for k in (0..horizon).rev() {
        let kn = &ks[k + 1];
        let btk = b.transpose() * kn;
        let s = &btk * b + r;
        let rhs = &btk * a;
        let l =
            match s.clone().cholesky() {
                Some(ch) => ch.solve(&rhs),
                None => s.clone().lu().solve(&rhs).unwrap_or_else(|| {
                    s.pseudo_inverse(1e-12).expect("SVD of a finite matrix") * &rhs
                }),
            };
        let acl = a - b * &l;
        let mut kk = q + l.transpose() * r * &l + acl.transpose() * kn * &acl;
        kk = 0.5 * (&kk + kk.transpose());
        ks[k] = kk;
        gains[k] = l;
    }
    (gains, ks)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DVector;
    use std::ops::AddAssign;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * b.abs().max(1.0)
    }

    #[test]
    fn horizon_one_closed_form() {
        let (a, b, q, r, qn) = (1.3, 0.7, 2.0, 0.5, 3.0);
        let mut l = [0.0];
        let mut k = [0.0; 2];
        scalar_gains(a, b, q, r, qn, &mut l, &mut k);
        assert!(close(l[0], b * qn * a / (b * b * qn + r), 1e-15));
        assert_eq!(k[1], qn);
        let want_k0 = q + a * a * qn - a * b * qn * l[0];
        assert!(close(k[0], want_k0, 1e-14));
    }

    #[test]
    fn horizon_zero_and_degenerate() {
        let mut k = [0.0];
        scalar_gains(1.0, 1.0, 1.0, 1.0, 4.0, &mut [], &mut k);
        assert_eq!(k[0], 4.0);
        // b = 0, r = 0: no control.
        let mut l = [9.0; 3];
        let mut k = [0.0; 4];
        scalar_gains(2.0, 0.0, 1.0, 0.0, 1.0, &mut l, &mut k);
        assert_eq!(l, [0.0; 3]);
        assert_eq!(
            k,
            [1.0 + 4.0 * (1.0 + 4.0 * 5.0), 1.0 + 4.0 * 5.0, 5.0, 1.0]
        );
    }

    #[test]
    fn scalar_matches_matrix() {
        let (a, b, q, r, qn) = (0.95, -0.4, 1.0, 0.1, 5.0);
        let n = 12;
        let mut l = vec![0.0; n];
        let mut k = vec![0.0; n + 1];
        scalar_gains(a, b, q, r, qn, &mut l, &mut k);
        let m = |v: f64| DMatrix::from_element(1, 1, v);
        let (lm, km) = matrix_gains(&m(a), &m(b), &m(q), &m(r), &m(qn), n);
        assert_eq!(lm.len(), n);
        assert_eq!(km.len(), n + 1);
        for i in 0..n {
            assert!(close(lm[i][(0, 0)], l[i], 1e-13));
        }
        for i in 0..=n {
            assert!(close(km[i][(0, 0)], k[i], 1e-13));
        }
    }

    /// Deterministic LQ cost as a dense quadratic in the stacked input U = (u_0..u_{N-1}):
    /// x_k = A^k x0 + sum_{j<k} A^{k-1-j} B u_j, J(U) = U' H U + 2 f' U + const.
    /// Returns (H, f, const) so that the minimiser solves H U = -f.
    fn dense_cost(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        qn: &DMatrix<f64>,
        x0: &DVector<f64>,
        horizon: usize,
    ) -> (DMatrix<f64>, DVector<f64>, f64) {
        let (nx, nu) = (a.nrows(), b.ncols());
        let nn = nu * horizon;
        let mut h = DMatrix::zeros(nn, nn);
        let mut f = DVector::zeros(nn);
        let mut c = 0.0;
        for j in 0..horizon {
            h.view_mut((j * nu, j * nu), (nu, nu)).add_assign(r);
        }
        // x_k = Phi_k x0 + G_k U
        let mut phi = DMatrix::<f64>::identity(nx, nx);
        let mut g = DMatrix::<f64>::zeros(nx, nn);
        for k in 0..=horizon {
            let w = if k == horizon { qn } else { q };
            h += g.transpose() * w * &g;
            f += g.transpose() * w * (&phi * x0);
            c += (x0.transpose() * phi.transpose() * w * &phi * x0)[(0, 0)];
            if k < horizon {
                let mut g_next = a * &g;
                g_next.view_mut((0, k * nu), (nx, nu)).add_assign(b);
                g = g_next;
                phi = a * phi;
            }
        }
        (h, f, c)
    }

    fn rollout(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        gains: &[DMatrix<f64>],
        x0: &DVector<f64>,
    ) -> DVector<f64> {
        let nu = b.ncols();
        let mut u = DVector::zeros(nu * gains.len());
        let mut x = x0.clone();
        for (k, l) in gains.iter().enumerate() {
            let uk = -(l * &x);
            u.rows_mut(k * nu, nu).copy_from(&uk);
            x = a * &x + b * &uk;
        }
        u
    }

    #[test]
    fn scalar_sequence_minimises_dense_cost() {
        let (a, b, q, r, qn) = (1.1, 0.5, 0.8, 0.3, 2.0);
        let n = 8;
        let mut l = vec![0.0; n];
        let mut k = vec![0.0; n + 1];
        scalar_gains(a, b, q, r, qn, &mut l, &mut k);
        let x0 = 1.7;
        let m = |v: f64| DMatrix::from_element(1, 1, v);
        let (h, f, c) = dense_cost(
            &m(a),
            &m(b),
            &m(q),
            &m(r),
            &m(qn),
            &DVector::from_element(1, x0),
            n,
        );
        let u_star = h.clone().lu().solve(&(-&f)).unwrap();
        let gm: Vec<_> = l.iter().map(|&v| m(v)).collect();
        let u = rollout(&m(a), &m(b), &gm, &DVector::from_element(1, x0));
        for i in 0..n {
            assert!(close(u[i], u_star[i], 1e-12), "{} vs {}", u[i], u_star[i]);
        }
        // Gradient of the cost vanishes at the LQ sequence.
        let grad = 2.0 * (&h * &u + &f);
        assert!(grad.amax() < 1e-12);
        // Optimal cost equals K_0 x0^2.
        let j = (u.transpose() * &h * &u)[(0, 0)] + 2.0 * f.dot(&u) + c;
        assert!(close(j, k[0] * x0 * x0, 1e-12));
    }

    #[test]
    fn two_state_cost_to_go_equals_brute_force() {
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.1, -0.2, 0.95]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 0.1]);
        let q = DMatrix::from_row_slice(2, 2, &[1.0, 0.2, 0.2, 0.5]);
        let r = DMatrix::from_element(1, 1, 0.05);
        let qn = DMatrix::from_row_slice(2, 2, &[4.0, 0.0, 0.0, 2.0]);
        let x0 = DVector::from_row_slice(&[1.0, -0.5]);
        let n = 15;
        let (gains, ks) = matrix_gains(&a, &b, &q, &r, &qn, n);
        let (h, f, c) = dense_cost(&a, &b, &q, &r, &qn, &x0, n);
        let u_star = h.clone().cholesky().unwrap().solve(&(-&f));
        let j_star = (u_star.transpose() * &h * &u_star)[(0, 0)] + 2.0 * f.dot(&u_star) + c;
        let v0 = (x0.transpose() * &ks[0] * &x0)[(0, 0)];
        assert!(close(v0, j_star, 1e-11), "{v0} vs {j_star}");
        let u = rollout(&a, &b, &gains, &x0);
        assert!((&u - &u_star).amax() < 1e-10);
        assert_eq!(ks[n], qn);
        for kk in &ks {
            assert_eq!(kk, &kk.transpose());
        }
    }

    #[test]
    fn two_input_matrix_case() {
        let a = DMatrix::from_row_slice(3, 3, &[1.0, 0.2, 0.0, 0.0, 1.0, 0.3, 0.1, 0.0, 0.9]);
        let b = DMatrix::from_row_slice(3, 2, &[0.0, 0.1, 0.5, 0.0, 0.0, 0.2]);
        let q = DMatrix::<f64>::identity(3, 3);
        let r = DMatrix::from_row_slice(2, 2, &[0.2, 0.05, 0.05, 0.1]);
        let qn = 3.0 * DMatrix::<f64>::identity(3, 3);
        let x0 = DVector::from_row_slice(&[0.5, -1.0, 2.0]);
        let n = 6;
        let (gains, ks) = matrix_gains(&a, &b, &q, &r, &qn, n);
        let (h, f, c) = dense_cost(&a, &b, &q, &r, &qn, &x0, n);
        let u_star = h.clone().cholesky().unwrap().solve(&(-&f));
        let u = rollout(&a, &b, &gains, &x0);
        assert!((&u - &u_star).amax() < 1e-10);
        let j_star = (u_star.transpose() * &h * &u_star)[(0, 0)] + 2.0 * f.dot(&u_star) + c;
        assert!(close(
            (x0.transpose() * &ks[0] * &x0)[(0, 0)],
            j_star,
            1e-11
        ));
    }
}
