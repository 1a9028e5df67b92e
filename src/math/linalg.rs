//! Small dense linear solver for the Newton steps of the optimisers: Householder QR on a
//! row-major square matrix, in place, allocation-free once the workspace has grown to `n`.

/// In-place Householder QR solve of a square system, workspace reused.
///
/// QR is used rather than LU because the Newton systems can be badly scaled; Householder
/// reflections are backward stable without pivoting, and the diagonal of `R` gives a cheap
/// singularity test.
#[derive(Clone, Debug, Default)]
pub struct QrSolver {
    /// Diagonal of `R` (the reflectors overwrite the sub-diagonal and diagonal of `A`).
    rdiag: Vec<f64>,
    /// The matrix, transposed (column-major), factored in place.
    cols: Vec<f64>,
}

impl QrSolver {
    /// A solver with workspace for `n x n` systems (larger systems grow it once).
    pub fn new(n: usize) -> Self {
        QrSolver {
            rdiag: vec![0.0; n],
            cols: vec![0.0; n * n],
        }
    }

    /// Solves `A x = b` for square `A` (row-major, `n*n = a.len()`, `b.len() == n`): `A` is
    /// overwritten by its factors, `b` by `x`. Returns `false` (and leaves `b` unspecified) if
    /// `A` is numerically singular (`|R_ii| <= 1e-14 max_j |R_jj|`) or anything non-finite
    /// appears. `n = 0` is trivially solvable.
    ///
    /// Column `k`: with `x = A[k.., k]`, `alpha = -sign(x_0) |x|` and `v = x - alpha e_0`
    /// (the sign choice avoids cancellation in `v_0`), the reflector `H = I - v v' / (|x|^2 + |x_0| |x|)`
    /// maps `x` to `alpha e_0`; it is applied to the trailing columns and to `b` at once, so
    /// `Q` is never stored. Then `R x = Q' b` by back substitution. The column norm is scaled
    /// by its largest entry so that neither tiny nor huge entries under/overflow.
    ///
    /// # Panics
    /// If `a.len() != b.len()^2`.
    // One function: scaling, the Householder sweep and the back substitution
    // work in place on the same buffers, one after the other.
    pub fn solve(&mut self, a: &mut [f64], b: &mut [f64]) -> bool {
        let n = b.len();
        assert_eq!(
            a.len(),
            n * n,
            "QrSolver::solve: a must be n*n for b of length n"
        );
        if n == 0 {
            return true;
        }
        if self.rdiag.len() < n {
            self.rdiag.resize(n, 0.0);
        }
        // Work on the transpose (column-major), so that every reflector touches contiguous
        // slices: for the small systems of the Newton steps this is several times faster.
        // The caller's `a` is scratch by contract; it receives the column-major factors.
        if self.cols.len() < n * n {
            self.cols.resize(n * n, 0.0);
        }
        for (i, row) in a.chunks_exact(n).enumerate() {
            for (j, &aij) in row.iter().enumerate() {
                self.cols[j * n + i] = aij;
            }
        }
        let rdiag = &mut self.rdiag[..n];
        let cols = &mut self.cols[..n * n];

        for k in 0..n {
            let (done, rest) = cols.split_at_mut((k + 1) * n);
            let v = &mut done[k * n + k..(k + 1) * n];
            let scale = v.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
            if !scale.is_finite() {
                return false;
            }
            if scale == 0.0 {
                rdiag[k] = 0.0; // exactly singular; nothing to reflect
                continue;
            }
            let mut ss: f64 = v.iter().map(|x| x * x).sum();
            if !(ss.is_normal() && ss.is_finite()) {
                // Entries so large or small that their squares leave the exponent range:
                // redo the norm scaled by the largest entry.
                let inv = 1.0 / scale;
                ss = v.iter().map(|x| (x * inv) * (x * inv)).sum::<f64>() * scale * scale;
            }
            let norm = ss.sqrt();
            let x0 = v[0];
            let alpha = -norm.copysign(x0);
            v[0] = x0 - alpha; // v_0 = x0 + sign(x0) |x|: no cancellation
            let inv_beta = 1.0 / (norm * (norm + x0.abs()));
            rdiag[k] = alpha;
            // Apply H = I - v v' inv_beta to the trailing columns and to b.
            for col in rest.chunks_exact_mut(n) {
                let c = &mut col[k..];
                let w = v.iter().zip(c.iter()).map(|(vi, ci)| vi * ci).sum::<f64>() * inv_beta;
                for (ci, vi) in c.iter_mut().zip(v.iter()) {
                    *ci -= vi * w;
                }
            }
            let bk = &mut b[k..];
            let wb = v.iter().zip(bk.iter()).map(|(vi, bi)| vi * bi).sum::<f64>() * inv_beta;
            for (bi, vi) in bk.iter_mut().zip(v.iter()) {
                *bi -= vi * wb;
            }
        }

        let rmax = rdiag.iter().fold(0.0_f64, |m, r| m.max(r.abs()));
        if !rmax.is_finite()
            || rmax == 0.0
            || rdiag.iter().any(|r| r.is_nan() || r.abs() <= 1e-14 * rmax)
        {
            return false;
        }
        // Back substitution R x = Q'b, column-oriented: R[i][k] = cols[k * n + i].
        for k in (0..n).rev() {
            let xk = b[k] / rdiag[k];
            b[k] = xk;
            let col = &cols[k * n..k * n + k];
            for (bi, rik) in b[..k].iter_mut().zip(col) {
                *bi -= rik * xk;
            }
        }
        a.copy_from_slice(cols);
        b.iter().all(|x| x.is_finite())
    }
}

/// The same Householder QR solve for a compile-time size `N`, on a column-major matrix
/// (`cols[j][i]` is row i of column j), everything on the stack.
///
/// This is the hot path of `init`'s Newton steps: with `N` known the many short loops of
/// a 5 x 5 solve unroll, several times faster than [`QrSolver::solve`]. Overwrites
/// `cols` with the factors and `b` with the solution; `false` under the same conditions.
///
/// A reflection is latency-bound: the norm's square root and the division by
/// `beta` sit on the critical path from one column to the next. So the products
/// `v . col_j` are formed as `x . col_j - alpha col_j[k]` (with `v = x - alpha e_k`),
/// whose big part `x . col_j` does not wait for the square root.
#[inline]
pub fn solve_fixed<const N: usize>(cols: &mut [[f64; N]; N], b: &mut [f64; N]) -> bool {
    if N == 0 {
        return true;
    }
    let mut rdiag = [0.0; N];
    // The column loop unrolled by hand (k a constant in every copy), so that
    // the masks `i >= k`, `j > k` fold away.
    macro_rules! unrolled {
        ($($k:literal)*) => {
            $(
                if $k + 1 < N && !reflect::<N>($k, cols, b, &mut rdiag) {
                    return false;
                }
            )*
        };
    }
    unrolled!(0 1 2 3 4 5 6 7 8 9 10);
    for k in 11..N - 1 {
        if !reflect::<N>(k, cols, b, &mut rdiag) {
            return false;
        }
    }
    // A 1 x 1 reflection would only flip the signs of R's last entry and of
    // b's: leave both as they are (the same solution).
    rdiag[N - 1] = cols[N - 1][N - 1];
    let rmax = rdiag.iter().fold(0.0_f64, |m, r| m.max(r.abs()));
    if !rmax.is_finite()
        || rmax == 0.0
        || rdiag.iter().any(|r| r.is_nan() || r.abs() <= 1e-14 * rmax)
    {
        return false;
    }
    // The reciprocals do not depend on each other or on b: off the
    // back substitution's critical path.
    let inv = rdiag.map(|r| 1.0 / r);
    for k in (0..N).rev() {
        let xk = b[k] * inv[k];
        b[k] = xk;
        for i in 0..k {
            b[i] -= cols[k][i] * xk;
        }
    }
    b.iter().all(|x| x.is_finite())
}

/// Householder reflection `k` of [`solve_fixed`]: zeroes column k below the
/// diagonal, applies the reflector to the columns right of it and to `b`, and
/// stores R's diagonal entry. `false` if the column is not finite.
#[inline(always)]
fn reflect<const N: usize>(
    k: usize,
    cols: &mut [[f64; N]; N],
    b: &mut [f64; N],
    rdiag: &mut [f64; N],
) -> bool {
    // Every loop runs over the whole 0..N, with the Householder vector zero
    // above the diagonal: the bounds are compile-time constants, so the loops
    // unroll, and adding the zeros changes no bit of the sums (same order).
    let mut h = [0.0; N];
    let mut scale = 0.0_f64;
    let mut ss = 0.0;
    for i in 0..N {
        if i >= k {
            let x = cols[k][i];
            h[i] = x;
            scale = scale.max(x.abs());
            ss += x * x;
        }
    }
    // x . col_j for the columns right of k and for b, independent of the norm.
    let mut dots = [0.0; N];
    for (j, col) in cols.iter().enumerate() {
        if j > k {
            let mut w = 0.0;
            for i in 0..N {
                w += h[i] * col[i];
            }
            dots[j] = w;
        }
    }
    let mut db = 0.0;
    for i in 0..N {
        db += h[i] * b[i];
    }
    if !scale.is_finite() {
        return false;
    }
    if scale == 0.0 {
        return true;
    }
    if !ss.is_normal() || !ss.is_finite() {
        let inv = 1.0 / scale;
        ss = h.iter().map(|x| (x * inv) * (x * inv)).sum::<f64>() * scale * scale;
    }
    let norm = ss.sqrt();
    let x0 = h[k];
    let alpha = -norm.copysign(x0);
    h[k] = x0 - alpha;
    let inv_beta = 1.0 / (norm * (norm + x0.abs()));
    rdiag[k] = alpha;
    for (j, col) in cols.iter_mut().enumerate() {
        if j > k {
            let w = (dots[j] - alpha * col[k]) * inv_beta;
            for i in 0..N {
                col[i] -= h[i] * w;
            }
        }
    }
    let w = (db - alpha * b[k]) * inv_beta;
    for i in 0..N {
        b[i] -= h[i] * w;
    }
    true
}

/// Dot product with four independent accumulators, so the compiler can keep
/// several multiply-adds in flight (a single running sum serialises them).
#[inline]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "dot: length mismatch");
    let mut acc = [0.0; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..4 {
            acc[i] += x[i] * y[i];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};
    use proptest::prelude::*;

    /// Deterministic xorshift generator, enough for test matrices.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }
    }

    fn check_against_lu(n: usize, seed: u64) {
        let mut rng = Rng(seed | 1);
        // Random matrix with a diagonal shift of order sqrt(n) (the spectral radius of the
        // random part): well conditioned but not diagonally dominant, so the reflections matter.
        let shift = 2.0 + (n as f64).sqrt();
        let a: Vec<f64> = (0..n * n)
            .map(|i| rng.next() + if i % (n + 1) == 0 { shift } else { 0.0 })
            .collect();
        let b: Vec<f64> = (0..n).map(|_| rng.next()).collect();
        let want = DMatrix::from_row_slice(n, n, &a)
            .lu()
            .solve(&DVector::from_column_slice(&b))
            .unwrap();
        let (mut a2, mut x) = (a.clone(), b.clone());
        let mut qr = QrSolver::new(n);
        assert!(qr.solve(&mut a2, &mut x));
        for i in 0..n {
            assert!(
                (x[i] - want[i]).abs() <= 1e-12 * want.amax().max(1.0),
                "n={n}"
            );
        }
        // Backward-error check against the original matrix.
        for i in 0..n {
            let r: f64 = (0..n).map(|j| a[i * n + j] * x[j]).sum::<f64>() - b[i];
            let size: f64 = (0..n).map(|j| (a[i * n + j] * x[j]).abs()).sum::<f64>() + b[i].abs();
            assert!(r.abs() <= 1e-13 * size, "n={n}: residual {r}");
        }
    }

    #[test]
    fn sizes_1_5_20() {
        for (n, seed) in [(1, 3), (2, 5), (5, 7), (20, 11), (20, 12345)] {
            check_against_lu(n, seed);
        }
        let mut qr = QrSolver::new(1);
        let (mut a, mut b) = ([4.0], [2.0]);
        assert!(qr.solve(&mut a, &mut b));
        assert_eq!(b[0], 0.5);
        // Negative 1x1 and a 0x0 system.
        let (mut a, mut b) = ([-0.25], [1.0]);
        assert!(qr.solve(&mut a, &mut b));
        assert_eq!(b[0], -4.0);
        assert!(qr.solve(&mut [], &mut []));
    }

    #[test]
    fn workspace_grows_and_is_reused() {
        let mut qr = QrSolver::default();
        let mut a = [2.0, 1.0, 1.0, 3.0];
        let mut b = [3.0, 5.0];
        assert!(qr.solve(&mut a, &mut b));
        assert!((b[0] - 0.8).abs() < 1e-15 && (b[1] - 1.4).abs() < 1e-15);
        let mut a = [0.0, 1.0, 1.0, 0.0]; // needs the reflection (zero leading pivot)
        let mut b = [7.0, -2.0];
        assert!(qr.solve(&mut a, &mut b));
        assert!((b[0] + 2.0).abs() < 1e-15 && (b[1] - 7.0).abs() < 1e-15);
    }

    #[test]
    fn singular_and_non_finite() {
        let mut qr = QrSolver::new(3);
        // Rank 2: third row = first + second.
        let mut a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 5.0, 7.0, 9.0];
        let mut b = [1.0, 2.0, 3.0];
        assert!(!qr.solve(&mut a, &mut b));
        // Zero column.
        let mut a = [1.0, 0.0, 2.0, 0.0];
        assert!(!qr.solve(&mut a, &mut [1.0, 1.0]));
        let mut a = [0.0; 4];
        assert!(!qr.solve(&mut a, &mut [1.0, 1.0]));
        let mut a = [1.0, f64::NAN, 0.0, 1.0];
        assert!(!qr.solve(&mut a, &mut [1.0, 1.0]));
        let mut a = [1.0, 0.0, 0.0, 1.0];
        assert!(!qr.solve(&mut a, &mut [f64::INFINITY, 1.0]));
        // Rank-deficient 5x5 built as an outer-product sum of rank 3.
        let mut rng = Rng(99);
        let u: Vec<f64> = (0..15).map(|_| rng.next()).collect();
        let v: Vec<f64> = (0..15).map(|_| rng.next()).collect();
        let mut a: Vec<f64> = (0..25)
            .map(|ij| (0..3).map(|r| u[r * 5 + ij / 5] * v[r * 5 + ij % 5]).sum())
            .collect();
        assert!(!qr.solve(&mut a, &mut [1.0; 5]));
    }

    proptest! {
        #[test]
        fn random_systems(n in 1usize..12, seed in 1u64..u64::MAX) {
            check_against_lu(n, seed);
        }
    }

    fn check_fixed<const N: usize>(seed: u64) {
        let mut rng = Rng(seed | 1);
        let shift = 2.0 + (N as f64).sqrt();
        let a: Vec<f64> = (0..N * N)
            .map(|i| rng.next() + if i % (N + 1) == 0 { shift } else { 0.0 })
            .collect();
        let b: Vec<f64> = (0..N).map(|_| rng.next()).collect();
        let mut cols = [[0.0; N]; N];
        for i in 0..N {
            for j in 0..N {
                cols[j][i] = a[i * N + j];
            }
        }
        let mut x = [0.0; N];
        x.copy_from_slice(&b);
        assert!(solve_fixed(&mut cols, &mut x));
        let (mut ad, mut bd) = (a.clone(), b.clone());
        assert!(QrSolver::new(N).solve(&mut ad, &mut bd));
        for i in 0..N {
            assert!(
                (x[i] - bd[i]).abs() < 1e-12 * (1.0 + bd[i].abs()),
                "N={N} i={i}: {} vs {}",
                x[i],
                bd[i]
            );
            // and the residual of the original system
            let r: f64 = (0..N).map(|j| a[i * N + j] * x[j]).sum::<f64>() - b[i];
            assert!(r.abs() < 1e-12, "N={N}: residual {r}");
        }
    }

    #[test]
    fn fixed_size_matches_the_general_solver() {
        for seed in 1..50 {
            check_fixed::<1>(seed);
            check_fixed::<2>(seed);
            check_fixed::<5>(seed);
            check_fixed::<8>(seed);
            check_fixed::<12>(seed);
        }
        let mut sing = [[1.0, 2.0], [2.0, 4.0]];
        assert!(!solve_fixed(&mut sing, &mut [1.0, 1.0]));
        let mut nan = [[f64::NAN, 0.0], [0.0, 1.0]];
        assert!(!solve_fixed(&mut nan, &mut [1.0, 1.0]));
    }

    #[test]
    fn dot_matches_the_naive_sum() {
        for n in 0..23 {
            let a: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).sin()).collect();
            let b: Vec<f64> = (0..n).map(|i| 1.0 + i as f64).collect();
            let naive: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            assert!(
                (dot(&a, &b) - naive).abs() < 1e-12 * (1.0 + naive.abs()),
                "n={n}"
            );
        }
    }
}
