//! Dense linear algebra that must be exact to rounding: a one-sided Jacobi SVD.
//!
//! nalgebra 0.34's bidiagonal SVD can return wrong singular vectors (and values) for matrices with
//! exactly zero or tiny singular values, which is precisely the identification Jacobian's case
//! (the rigid-motion null space; see dimforge/nalgebra issues #983, #1072, #1211). One-sided
//! Jacobi (Hestenes) is slower in general but accurate to rounding, simple, deterministic, and
//! cheap for the ≤ ~40 columns we have after a QR factorization.

use nalgebra::DMatrix;

/// Thin SVD `a = U diag(s) Vᵀ` of an `m × n` matrix with `m ≥ n`, singular values descending
/// (ties keep column order). Columns of `U` for zero singular values are zero.
pub struct JacobiSvd {
    /// left singular vectors, one column per singular value
    pub u: DMatrix<f64>,
    /// singular values, descending
    pub s: Vec<f64>,
    /// right singular vectors, one column per singular value
    pub v: DMatrix<f64>,
}

/// Rotate columns `i < j` of a column-major `rows`-row buffer by `(c, s)`.
#[inline]
fn rotate_columns(data: &mut [f64], rows: usize, i: usize, j: usize, c: f64, s: f64) {
    let (head, tail) = data.split_at_mut(j * rows);
    let ci = &mut head[i * rows..(i + 1) * rows];
    let cj = &mut tail[..rows];
    for (x, y) in ci.iter_mut().zip(cj.iter_mut()) {
        let (a, b) = (*x, *y);
        *x = c * a - s * b;
        *y = s * a + c * b;
    }
}

#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// One-sided Jacobi SVD of `a` (accurate for the small singular values the rank depends on).
pub fn jacobi_svd(mut a: DMatrix<f64>) -> JacobiSvd {
    let (m, n) = a.shape();
    assert!(m >= n, "jacobi_svd needs at least as many rows as columns");
    let mut v = DMatrix::<f64>::identity(n, n);
    let eps = f64::EPSILON;
    let mut sq = vec![0.0; n]; // squared column norms, updated by each rotation
    for _sweep in 0..80 {
        let data = a.as_mut_slice();
        for (j, q) in sq.iter_mut().enumerate() {
            let col = &data[j * m..(j + 1) * m];
            *q = dot(col, col);
        }
        // absolute floor: rotations between two columns that are both at rounding level (the null
        // space) cannot change anything that matters relative to ‖A‖; skipping them saves sweeps
        let floor = eps * eps * sq.iter().sum::<f64>();
        let mut rotated = false;
        for i in 0..n {
            for j in (i + 1)..n {
                let (alpha, beta) = (sq[i], sq[j]);
                if alpha == 0.0 || beta == 0.0 {
                    continue;
                }
                let gamma = dot(&data[i * m..(i + 1) * m], &data[j * m..(j + 1) * m]);
                if gamma.abs() <= eps * (alpha * beta).sqrt() || gamma.abs() <= floor {
                    continue;
                }
                rotated = true;
                let zeta = (beta - alpha) / (2.0 * gamma);
                let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
                let c = 1.0 / (1.0 + t * t).sqrt();
                let s = c * t;
                rotate_columns(data, m, i, j, c, s);
                rotate_columns(v.as_mut_slice(), n, i, j, c, s);
                sq[i] = alpha - t * gamma;
                sq[j] = beta + t * gamma;
            }
        }
        if !rotated {
            break;
        }
    }
    let norms: Vec<f64> = (0..n).map(|j| a.column(j).norm()).collect();
    let mut order: Vec<usize> = (0..n).collect();
    // total order: a NaN norm (non-finite input) must not panic here; the caller sees it
    order.sort_by(|&x, &y| norms[y].total_cmp(&norms[x]).then(x.cmp(&y)));
    let mut u = DMatrix::zeros(m, n);
    let mut vs = DMatrix::zeros(n, n);
    let mut s = Vec::with_capacity(n);
    for (c, &j) in order.iter().enumerate() {
        let sj = norms[j];
        s.push(sj);
        if sj > 0.0 {
            u.set_column(c, &(a.column(j) / sj));
        }
        vs.set_column(c, &v.column(j));
    }
    JacobiSvd { u, s, v: vs }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn check(a: &DMatrix<f64>) -> JacobiSvd {
        let svd = jacobi_svd(a.clone());
        let n = a.ncols();
        let rec = &svd.u
            * DMatrix::from_diagonal(&nalgebra::DVector::from_vec(svd.s.clone()))
            * svd.v.transpose();
        assert!(
            (&rec - a).amax() < 1e-13 * (1.0 + a.amax()),
            "recompose {}",
            (&rec - a).amax()
        );
        assert!((svd.v.transpose() * &svd.v - DMatrix::<f64>::identity(n, n)).amax() < 1e-13);
        assert!(svd.s.windows(2).all(|w| w[0] >= w[1]));
        svd
    }

    #[test]
    fn random_and_rank_deficient_matrices() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for &(m, n, r) in &[
            (5, 5, 5),
            (40, 12, 12),
            (40, 12, 7),
            (30, 27, 21),
            (8, 8, 0),
        ] {
            // a = B C with B m×r, C r×n: rank r exactly
            let b = DMatrix::from_fn(m, r, |_, _| rng.random_range(-1.0..1.0));
            let c = DMatrix::from_fn(r, n, |_, _| rng.random_range(-1.0..1.0) * 100.0);
            let mut a = &b * &c;
            if r == 0 {
                a = DMatrix::zeros(m, n);
            }
            let svd = check(&a);
            let s1 = svd.s[0].max(1e-300);
            let rank = svd.s.iter().filter(|&&x| x > 1e-12 * s1).count();
            assert_eq!(rank, r, "{m}x{n} rank {r}: {:?}", svd.s);
            // null vectors are null
            for j in rank..n {
                assert!((&a * svd.v.column(j)).amax() < 1e-11 * (1.0 + s1));
            }
        }
        // exactly zero columns (as in a planar robot's Jacobian)
        let mut a = DMatrix::from_fn(20, 6, |_, _| rng.random_range(-1.0..1.0));
        a.column_mut(2).fill(0.0);
        a.column_mut(4).fill(0.0);
        let svd = check(&a);
        assert_eq!(svd.s.iter().filter(|&&x| x > 0.0).count(), 4);
    }
}
