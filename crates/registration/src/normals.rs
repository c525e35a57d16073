//! Surface normals by principal component analysis of kd-tree neighbourhoods: the normal at a
//! point is the eigenvector of the smallest eigenvalue of the covariance of its `k` nearest
//! neighbours (the point itself included).
//!
//! The 3×3 eigenproblem is solved in closed form (trigonometric eigenvalues, eigenvector from
//! cross products of the rows of `C − λI`), with nalgebra's iterative solver as a fallback when
//! the smallest eigenvalue is (nearly) repeated. A normal that is undefined (fewer than three
//! neighbours, or all neighbours on one line or at one point) is the zero vector; point-to-plane
//! ICP gives such points no weight.
//!
//! Signs: [`estimate_normals`] leaves each sign as the solver finds it; use
//! [`estimate_normals_towards`] (or [`orient_towards`]) to make them face a viewpoint, e.g. the
//! scanner origin.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use rayon::prelude::*;

use crate::kdtree::KdTree;

/// Normals from the `k` nearest neighbours of each point (k ≥ 3 is needed for a normal; 10–30
/// is typical). Unoriented: the sign of each normal is arbitrary.
pub fn estimate_normals(points: &[Point3<f64>], k: usize) -> Vec<Vector3<f64>> {
    let tree = KdTree::new(points);
    estimate_normals_with_tree(points, &tree, k)
}

/// As [`estimate_normals`], then each normal is flipped to face `viewpoint`
/// (`n · (viewpoint − p) ≥ 0`).
pub fn estimate_normals_towards(
    points: &[Point3<f64>],
    k: usize,
    viewpoint: &Point3<f64>,
) -> Vec<Vector3<f64>> {
    let mut normals = estimate_normals(points, k);
    orient_towards(points, &mut normals, viewpoint);
    normals
}

/// As [`estimate_normals`], reusing a tree built over the same `points`.
///
/// # Panics
/// If `tree` holds a different number of points than `points`.
pub fn estimate_normals_with_tree(
    points: &[Point3<f64>],
    tree: &KdTree,
    k: usize,
) -> Vec<Vector3<f64>> {
    assert_eq!(tree.len(), points.len(), "tree built over another cloud");
    points
        .par_iter()
        .map_init(
            || Vec::with_capacity(k),
            |idx, p| {
                tree.knn_indices_into(p, k, idx);
                pca_normal(points, idx)
            },
        )
        .collect()
}

/// Flips normals so that each faces `viewpoint`: `n · (viewpoint − p) ≥ 0`.
pub fn orient_towards(
    points: &[Point3<f64>],
    normals: &mut [Vector3<f64>],
    viewpoint: &Point3<f64>,
) {
    normals
        .par_iter_mut()
        .zip(points.par_iter())
        .for_each(|(n, p)| {
            if n.dot(&(viewpoint - p)) < 0.0 {
                *n = -*n;
            }
        });
}

/// Unit normal of the points `points[i]` for `i` in `indices` (zero vector if undefined).
pub fn pca_normal(points: &[Point3<f64>], indices: &[usize]) -> Vector3<f64> {
    if indices.len() < 3 {
        return Vector3::zeros();
    }
    let inv_n = 1.0 / indices.len() as f64;
    let mean = indices
        .iter()
        .fold(Vector3::zeros(), |s, &i| s + points[i].coords)
        * inv_n;
    let mut c = [0.0f64; 6]; // xx xy xz yy yz zz
    for &i in indices {
        let d = points[i].coords - mean;
        c[0] += d.x * d.x;
        c[1] += d.x * d.y;
        c[2] += d.x * d.z;
        c[3] += d.y * d.y;
        c[4] += d.y * d.z;
        c[5] += d.z * d.z;
    }
    let cov = Matrix3::new(c[0], c[1], c[2], c[1], c[3], c[4], c[2], c[4], c[5]) * inv_n;
    smallest_eigenvector(&cov)
}

/// Unit eigenvector of the smallest eigenvalue of a symmetric positive semi-definite 3×3
/// matrix; the zero vector if the matrix is zero or has a twice-repeated smallest eigenvalue
/// that makes the direction undefined (points on a line).
pub fn smallest_eigenvector(a: &Matrix3<f64>) -> Vector3<f64> {
    let scale = a.abs().max();
    if !scale.is_finite() || scale <= 0.0 {
        return Vector3::zeros();
    }
    let m = a / scale; // entries in [-1, 1]
    let p1 = m[(0, 1)].powi(2) + m[(0, 2)].powi(2) + m[(1, 2)].powi(2);
    let lambda_min = if p1 == 0.0 {
        m[(0, 0)].min(m[(1, 1)]).min(m[(2, 2)])
    } else {
        let q = m.trace() / 3.0;
        let p2 =
            (m[(0, 0)] - q).powi(2) + (m[(1, 1)] - q).powi(2) + (m[(2, 2)] - q).powi(2) + 2.0 * p1;
        let p = (p2 / 6.0).sqrt();
        let b = (m - Matrix3::identity() * q) / p;
        let r = (b.determinant() / 2.0).clamp(-1.0, 1.0);
        let phi = r.acos() / 3.0;
        q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos()
    };
    let s = m - Matrix3::identity() * lambda_min;
    let (r0, r1, r2) = (
        s.row(0).transpose(),
        s.row(1).transpose(),
        s.row(2).transpose(),
    );
    let candidates = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
    let (best, norm2) =
        candidates
            .iter()
            .map(|v| (v, v.norm_squared()))
            .fold(
                (&candidates[0], -1.0),
                |acc, x| if x.1 > acc.1 { x } else { acc },
            );
    // The rows of C − λ_min·I span the plane orthogonal to the eigenvector when λ_min is simple;
    // a tiny cross product means λ_min is (nearly) repeated: use the iterative solver.
    if norm2 > 1e-18 {
        return best / norm2.sqrt();
    }
    let eig = SymmetricEigen::new(m);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
    let (l0, l1) = (eig.eigenvalues[order[0]], eig.eigenvalues[order[1]]);
    // On a line (two eigenvalues ~ 0) the normal is undefined.
    if l1 - l0 <= 1e-12 {
        return Vector3::zeros();
    }
    eig.eigenvectors.column(order[0]).normalize()
}
