//! Shared helpers of the integration tests (independent of the crate's model code where it matters).
#![allow(
    dead_code,
    reason = "a helper module shared by test binaries that each use a part of it (an inner allow: which part is used differs by binary)"
)]
#![expect(
    clippy::needless_range_loop,
    reason = "index loops over the coordinates of several arrays at once"
)]

use calib::model::{self, n_params};
use calib::{Pair, Robot};
use nalgebra::DMatrix;

/// Central finite differences of exact FK distances with respect to the parametrization of
/// `model::perturb`, in scaled coordinates (rotations × L), step `h` mm.
pub fn fd_jacobian(robot: &Robot, pairs: &[Pair], h: f64) -> DMatrix<f64> {
    let p = n_params(robot);
    let scales = model::column_scales(robot);
    let mut j = DMatrix::zeros(pairs.len(), p);
    for c in 0..p {
        let mut k = vec![0.0; p];
        k[c] = h * scales[c];
        let rp = model::perturb(robot, &k);
        k[c] = -h * scales[c];
        let rm = model::perturb(robot, &k);
        for (r, pr) in pairs.iter().enumerate() {
            let dp = (rp.tool_point(&pr.b) - rp.tool_point(&pr.a)).norm();
            let dm = (rm.tool_point(&pr.b) - rm.tool_point(&pr.a)).norm();
            j[(r, c)] = (dp - dm) / (2.0 * h);
        }
    }
    j
}

/// Singular values, descending, as square roots of the eigenvalues of `JᵀJ` (nalgebra's symmetric
/// eigen-solver; accurate for singular values well above √ε·σ₁, which is all we compare).
pub fn singular_values(j: &DMatrix<f64>) -> Vec<f64> {
    let jtj = j.transpose() * j;
    let mut s: Vec<f64> = jtj
        .symmetric_eigenvalues()
        .iter()
        .map(|x| x.max(0.0).sqrt())
        .collect();
    s.sort_by(|a, b| b.partial_cmp(a).unwrap());
    s
}

/// Numerical rank by Gram–Schmidt with column pivoting (twice orthogonalized): the number of
/// pivots whose remaining column norm exceeds `rel` times the first pivot's.
pub fn rank_pivoted(j: &DMatrix<f64>, rel: f64) -> usize {
    let mut a = j.clone();
    let n = a.ncols();
    let mut done = vec![false; n];
    let mut first = 0.0;
    let mut rank = 0;
    for step in 0..n.min(a.nrows()) {
        let (mut best, mut bi) = (-1.0, 0);
        for c in 0..n {
            if !done[c] && a.column(c).norm() > best {
                best = a.column(c).norm();
                bi = c;
            }
        }
        if step == 0 {
            first = best;
        }
        if best <= rel * first || best == 0.0 {
            break;
        }
        rank += 1;
        done[bi] = true;
        let q = a.column(bi) / best;
        for _ in 0..2 {
            for c in 0..n {
                if !done[c] {
                    let d = q.dot(&a.column(c));
                    let qc = &q * d;
                    let mut col = a.column_mut(c);
                    col -= qc;
                }
            }
        }
    }
    rank
}
