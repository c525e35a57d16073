//! What the iteration minimises: residuals of eq. (21), their statistics, the robust objective,
//! the weighted Jacobian, and the Tikhonov term on the deviation from the nominal.
use nalgebra::{DMatrix, DVector, Vector3};

use super::data::Configurations;
use super::{IterationStats, Measurement};
use crate::model::{self, AxisFrame, DistanceModel};
use crate::robot::Robot;

pub(super) fn residuals(
    robot: &Robot,
    data: &[Measurement],
    cfg: &Configurations,
    out: &mut [f64],
) {
    let pts = cfg.points(robot);
    for ((o, d), &(a, b)) in out.iter_mut().zip(data).zip(&cfg.pairs) {
        *o = d.distance - (pts[b] - pts[a]).norm();
    }
}

/// Statistics over the measurements that are fitted (`used`): of each row's residual, or of the
/// length of each `group` of rows (a position's three coordinates).
pub(super) fn stats(
    iteration: usize,
    r: &[f64],
    used: &[bool],
    group: usize,
    step_norm: f64,
    lambda: f64,
) -> IterationStats {
    let r: Vec<f64> = r
        .chunks(group)
        .zip(used.chunks(group))
        .filter(|(_, u)| u[0])
        .map(|(x, _)| match x {
            [one] => one.abs(),
            _ => x.iter().map(|v| v * v).sum::<f64>().sqrt(),
        })
        .collect();
    let n = r.len() as f64;
    let max = r.iter().fold(0.0f64, |s, x| s.max(x.abs()));
    let mean = r.iter().map(|x| x.abs()).sum::<f64>() / n;
    let rms = (r.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
    IterationStats {
        iteration,
        max,
        mean,
        rms,
        step_norm,
        lambda,
    }
}

/// Huber objective and IRLS row scales for residuals `r` with base weights `bw` (1/σ), the
/// loss taken on the length of each `group` of rows (one distance; a position's three
/// coordinates, which share their weight).
pub(super) fn objective(
    r: &[f64],
    bw: &[f64],
    huber: Option<f64>,
    group: usize,
    row_scale: Option<&mut [f64]>,
) -> f64 {
    let mut f = 0.0;
    let mut rs = row_scale;
    for (g, (rg, wg)) in r.chunks(group).zip(bw.chunks(group)).enumerate() {
        let e2: f64 = rg.iter().zip(wg).map(|(ri, wi)| (ri * wi).powi(2)).sum();
        let e = e2.sqrt();
        let (rho, omega) = match huber {
            Some(k) if e > k => (2.0 * k * e - k * k, k / e),
            _ => (e2, 1.0),
        };
        f += rho;
        if let Some(s) = rs.as_deref_mut() {
            for (i, wi) in wg.iter().enumerate() {
                s[g * group + i] = wi * omega.sqrt();
            }
        }
    }
    f
}

/// Jacobian rows scaled by `row_scale`, columns by `col_scale`, in the frames that follow
/// `reference`: each configuration's point Jacobian once, then each pair's row
/// `uᵀ (J_b − J_a)` (eq. 18–21).
pub(super) fn weighted_jacobian(
    robot: &Robot,
    reference: &[AxisFrame],
    cfg: &Configurations,
    col_scale: &[f64],
    row_scale: &[f64],
) -> DMatrix<f64> {
    let mut dm = DistanceModel::new_in(robot, Some(reference));
    let p = dm.n_params();
    let mut jacs = vec![0.0; 3 * p * cfg.sin_cos.len()];
    let pts: Vec<Vector3<f64>> = cfg
        .sin_cos
        .iter()
        .zip(&cfg.marker)
        .zip(jacs.chunks_mut(3 * p))
        .map(|((sc, &k), j)| dm.point_jacobian_marker_sc(sc, k, j))
        .collect();
    let m = row_scale.len();
    let mut jac = DMatrix::zeros(m, p);
    for (r, (&w, &(a, b))) in row_scale.iter().zip(&cfg.pairs).enumerate() {
        let d = pts[b] - pts[a];
        let dist = d.norm();
        if w == 0.0 || dist == 0.0 {
            continue;
        }
        let u = d / dist; // eq. (19)
        let (ja, jb) = (
            &jacs[3 * p * a..3 * p * (a + 1)],
            &jacs[3 * p * b..3 * p * (b + 1)],
        );
        for c in 0..p {
            let g = u.x * (jb[c] - ja[c])
                + u.y * (jb[p + c] - ja[p + c])
                + u.z * (jb[2 * p + c] - ja[2 * p + c]);
            jac[(r, c)] = g * col_scale[c] * w;
        }
    }
    jac
}

/// Deviation of `robot` from `nominal` (natural units: mm, rad), in the nominal's frames: per
/// joint the [`model::axis_offset`] of its axis, then each marker point's displacement.
pub fn deviation(nominal: &Robot, robot: &Robot) -> Vec<f64> {
    let mut out = Vec::with_capacity(model::n_params(nominal));
    for (n, j) in nominal.joints.iter().zip(&robot.joints) {
        out.extend(model::axis_offset(&AxisFrame::of(n), j));
    }
    for m in 0..nominal.n_markers() {
        out.extend((robot.marker_point(m) - nominal.marker_point(m)).iter());
    }
    out
}

/// `μ ‖x‖²` of the Tikhonov term, `x` the scaled deviation from the nominal.
pub(super) fn penalty(
    nominal: &Robot,
    robot: &Robot,
    scales: &[f64],
    ridge: f64,
) -> (f64, DVector<f64>) {
    let x = DVector::from_iterator(
        scales.len(),
        deviation(nominal, robot)
            .iter()
            .zip(scales)
            .map(|(d, s)| d / s),
    );
    (ridge * x.norm_squared(), x)
}
