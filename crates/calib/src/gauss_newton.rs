//! The small Gauss–Newton pieces shared by the solvers on few unknowns (compensated targets,
//! joint offsets): a central-difference Jacobian, the minimum-norm step in the well-determined
//! directions, and a halving line search.

use nalgebra::{DMatrix, DVector};

use crate::identifiability::Spectrum;

/// `∂f/∂x` by central differences with step `h[k]` per unknown.
pub(crate) fn central_jacobian(
    f: &dyn Fn(&[f64]) -> DVector<f64>,
    x: &[f64],
    h: &[f64],
    rows: usize,
) -> DMatrix<f64> {
    let mut jac = DMatrix::zeros(rows, x.len());
    for k in 0..x.len() {
        let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
        xp[k] += h[k];
        xm[k] -= h[k];
        jac.set_column(k, &((f(&xp) - f(&xm)) / (2.0 * h[k])));
    }
    jac
}

/// The Gauss–Newton step `−J⁺ r` for residuals `r` with Jacobian `jac`, taken only along the
/// right singular vectors whose singular value exceeds `rel` times the largest (the others are
/// null or ill-determined directions: stepping along them moves far for nothing).
pub(crate) fn truncated_step(jac: DMatrix<f64>, r: &DVector<f64>, rel: f64) -> DVector<f64> {
    let p = jac.ncols();
    let spec = Spectrum::new(jac);
    let c = spec.left_coordinates(r);
    let s1 = spec.sigma[0].max(1e-300);
    let mut step = DVector::zeros(p);
    for k in 0..spec.sigma.len() {
        if spec.sigma[k] > rel * s1 {
            step -= spec.v.column(k) * (c[k] / spec.sigma[k]);
        }
    }
    step
}

/// `x + t·step` for the first `t` of 1, ½, ¼, … (`tries` of them) that lowers `|f|` below
/// `r_norm`, with its residual; `None` when none does.
pub(crate) fn backtrack(
    f: &dyn Fn(&[f64]) -> DVector<f64>,
    x: &[f64],
    step: &[f64],
    r_norm: f64,
    tries: usize,
) -> Option<(Vec<f64>, DVector<f64>)> {
    let mut t = 1.0;
    for _ in 0..tries {
        let trial: Vec<f64> = x.iter().zip(step).map(|(a, s)| a + t * s).collect();
        let rt = f(&trial);
        if rt.norm() < r_norm {
            return Some((trial, rt));
        }
        t *= 0.5;
    }
    None
}
