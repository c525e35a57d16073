//! The final fit of a CAD template: scan points against the marker's true surface (parry's
//! [`TriMesh`] closest-point queries through its BVH), not against samples of it.
//!
//! Gauss–Newton on the Euclidean distance `r = |q − s|` of each scan point `q` (in the template
//! frame) to its closest surface point `s` (direction `u = (q − s)/r`: the face normal inside a
//! face, towards the edge or vertex past one), re-projected every iteration, with Tukey weights on a robust scale (1.4826 · MAD of the residuals, as the
//! sphere fit). The pose covariance is `σ̂² (JᵀWJ)⁻¹`, carried to the tool point.

use nalgebra::{
    Isometry3, Matrix3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6,
};
use parry3d_f64::query::PointQuery;
use parry3d_f64::shape::{FeatureId, TriMesh};
use rayon::prelude::*;

/// A point-to-surface fit.
#[derive(Clone, Debug)]
pub(super) struct SurfaceFit {
    pub scan_from_template: Isometry3<f64>,
    /// RMS point-to-surface distance of the inliers (weight > 0).
    pub rms: f64,
    pub inliers: usize,
    /// Crop points within 3σ of the surface (σ: the robust residual scale).
    pub explained: usize,
    pub iterations: usize,
    /// Covariance of `scan_from_template · tool_point` (scan frame, mm²).
    pub tool_covariance: Matrix3<f64>,
}

/// One correspondence: the residual and its Jacobian row in (ω, τ) about the crop centre.
fn residuals(
    crop: &[Point3<f64>],
    mesh: &TriMesh,
    template_from_scan: &Isometry3<f64>,
    centre: &Point3<f64>,
    max_distance: f64,
) -> Vec<(f64, Vector6<f64>, f64)> {
    crop.par_iter()
        .filter_map(|p| {
            let q = template_from_scan * p;
            let (proj, feature) = mesh.project_local_point_and_get_feature(&q);
            let d = q - proj.point;
            if d.norm_squared() > max_distance * max_distance {
                return None;
            }
            let FeatureId::Face(i) = feature else {
                return None;
            };
            // the direction of the Euclidean distance to the surface: the face normal inside a
            // face, towards the edge or vertex beyond it (so that points past the marker's edge
            // pull it back, where a plane through the nearest point would let it slide)
            let dn = d.norm();
            let u = if dn > 1e-9 {
                d / dn
            } else {
                mesh.triangle(i % mesh.num_triangles() as u32)
                    .normal()?
                    .into_inner()
            };
            let r = u.dot(&d);
            let axis = (q - centre).cross(&u);
            let j = Vector6::new(axis.x, axis.y, axis.z, u.x, u.y, u.z);
            Some((r, j, dn))
        })
        .collect()
}

fn robust_scale(rs: &[(f64, Vector6<f64>, f64)], floor: f64) -> f64 {
    let mut a: Vec<f64> = rs.iter().map(|(r, _, _)| r.abs()).collect();
    if a.is_empty() {
        return floor;
    }
    let mid = a.len() / 2;
    let (_, m, _) = a.select_nth_unstable_by(mid, f64::total_cmp);
    (1.4826 * *m).max(floor)
}

/// Refines `start` (`scan_from_template`) by point-to-surface Gauss–Newton on the crop points
/// within `max_distance` of the surface (the Tukey weights then settle the noise band). `None` if fewer than 6 points correspond or the
/// normal equations are singular (a view that does not fix the pose).
pub(super) fn fit_to_surface(
    crop: &[Point3<f64>],
    mesh: &TriMesh,
    start: &Isometry3<f64>,
    tool_point: &Point3<f64>,
    max_distance: f64,
    max_iterations: usize,
) -> Option<SurfaceFit> {
    const TUKEY_C: f64 = 4.685;
    let mut template_from_scan = start.inverse();
    let centre = template_from_scan * super::centroid(crop);
    let floor = 1e-3;
    let mut iterations = 0;
    let mut last = None;
    let mut cut = 2.0 * max_distance;
    for it in 0..max_iterations.max(1) {
        iterations = it + 1;
        let rs = residuals(crop, mesh, &template_from_scan, &centre, max_distance);
        if rs.len() < 6 {
            return None;
        }
        let sigma = robust_scale(&rs, floor);
        // graduated: the Tukey cut starts at the reach and halves each iteration down to the
        // noise band, so that a face left a millimetre off by the coarse stages is pulled in
        // rather than cut off (a fixed cut at 4.7σ holds the pose in the nearest basin)
        cut = (cut * 0.5).max(TUKEY_C * sigma);
        let c = cut;
        let (mut h, mut g) = (Matrix6::zeros(), Vector6::zeros());
        let (mut wsum, mut wr2, mut n_in, mut r2) = (0.0, 0.0, 0usize, 0.0);
        for (r, j, _) in &rs {
            let u = r / c;
            if u.abs() >= 1.0 {
                continue;
            }
            let w = (1.0 - u * u).powi(2);
            h += j * j.transpose() * w;
            g += j * (w * r);
            wsum += w;
            wr2 += w * r * r;
            n_in += 1;
            r2 += r * r;
        }
        if n_in < 6 {
            return None;
        }
        let chol = h.cholesky()?;
        let delta = -chol.solve(&g);
        let rot = UnitQuaternion::from_scaled_axis(Vector3::new(delta[0], delta[1], delta[2]));
        let tau = Vector3::new(delta[3], delta[4], delta[5]);
        // q' = centre + R (q − centre) + τ
        let step = Isometry3::from_parts(
            Translation3::from(centre.coords + tau - rot * centre.coords),
            rot,
        );
        template_from_scan = step * template_from_scan;
        let var = wr2 / (wsum - 6.0).max(1.0);
        let explained = rs.iter().filter(|x| x.2 <= 3.0 * sigma).count();
        last = Some((
            chol.inverse() * var,
            (r2 / n_in as f64).sqrt(),
            n_in,
            explained,
        ));
        // converged when the step moves the tool point by less than 10 nm at the final cut
        let omega = Vector3::new(delta[0], delta[1], delta[2]);
        if cut <= TUKEY_C * sigma && (omega.cross(&(tool_point - centre)) + tau).norm() < 1e-5 {
            break;
        }
    }
    let (cov, rms, inliers, explained) = last?;
    let scan_from_template = template_from_scan.inverse();
    // c = G⁻¹ t with G' q = centre + (I + [ω]×)(G q − centre) + τ: dc = −Rᵀ [−[t − centre]×, I] δ
    let a = tool_point - centre;
    let skew = Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0);
    let rt = scan_from_template
        .rotation
        .to_rotation_matrix()
        .into_inner();
    let mut jac = nalgebra::Matrix3x6::zeros();
    jac.fixed_view_mut::<3, 3>(0, 0).copy_from(&(rt * skew));
    jac.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-rt));
    Some(SurfaceFit {
        scan_from_template,
        rms,
        inliers,
        explained,
        iterations,
        tool_covariance: jac * cov * jac.transpose(),
    })
}
