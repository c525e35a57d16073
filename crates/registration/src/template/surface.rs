//! The final fit of a CAD template: scan points against the marker's true surface (parry's
//! [`TriMesh`] closest-point queries through its BVH), not against samples of it.
//!
//! Gauss–Newton on the Euclidean distance `r = |q − s|` of each scan point `q` (in the template
//! frame) to its closest surface point `s` (direction `u = (q − s)/r`: the face normal inside a
//! face, towards the edge or vertex past one), re-projected every iteration, with Tukey weights on a robust scale (1.4826 · MAD of the residuals, as the
//! sphere fit). The pose covariance is `σ̂² (JᵀWJ)⁻¹`, carried to the tool point.

use nalgebra::{
    Isometry3, Matrix3, Matrix3x6, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6,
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
    /// σ (mm) of a surface point's move (rotations at the lever) along the direction the
    /// points fix worst, from the points alone: infinite when they do not fix it at all.
    pub weakest: f64,
    /// That direction: a unit vector of (ω · lever, τ) about `centre`, template frame.
    weakest_direction: Vector6<f64>,
    lever: f64,
    /// The centre of the moves, template frame.
    centre: Point3<f64>,
    /// The robust scale of the residuals at the last iteration, mm.
    pub sigma: f64,
    /// Covariance of the move (ω, τ) and the tool point's Jacobian on it.
    pose_covariance: Matrix6<f64>,
    tool_jacobian: Matrix3x6<f64>,
}

impl SurfaceFit {
    /// The pose moved by `mm` along the weakest direction (a surface point at the lever
    /// moves that far).
    pub fn slid(&self, mm: f64) -> Isometry3<f64> {
        let delta = self.weakest_move() * mm;
        (step(&self.centre, &delta) * self.scan_from_template.inverse()).inverse()
    }

    fn weakest_move(&self) -> Vector6<f64> {
        self.weakest_direction
            .component_mul(&at_lever(1.0 / self.lever))
    }

    /// Sets the σ (mm of a surface point's move) along the weakest direction, where the
    /// points' extent rather than their residuals says how well the pose is fixed (`at_least`:
    /// raises it to `sigma` only), and the tool point's covariance with it.
    pub fn set_weakest_sigma(&mut self, sigma: f64, at_least: bool) {
        let dual = self.weakest_direction.component_mul(&at_lever(self.lever));
        let now = (dual.transpose() * self.pose_covariance * dual)[(0, 0)];
        let var = if at_least {
            now.max(sigma * sigma)
        } else {
            sigma * sigma
        };
        let u = self.weakest_move();
        self.pose_covariance += u * u.transpose() * (var - now);
        self.weakest = var.sqrt();
        self.tool_covariance =
            self.tool_jacobian * self.pose_covariance * self.tool_jacobian.transpose();
    }
}

/// The move `delta` (ω, τ about `centre`) of the scan points in the template frame:
/// q' = centre + R (q − centre) + τ.
fn step(centre: &Point3<f64>, delta: &Vector6<f64>) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_scaled_axis(Vector3::new(delta[0], delta[1], delta[2]));
    let tau = Vector3::new(delta[3], delta[4], delta[5]);
    Isometry3::from_parts(
        Translation3::from(centre.coords + tau - rot * centre.coords),
        rot,
    )
}

/// Crop points within `band` of the surface at `scan_from_template`.
pub(super) fn explained_at(
    crop: &[Point3<f64>],
    mesh: &TriMesh,
    scan_from_template: &Isometry3<f64>,
    band: f64,
) -> usize {
    let template_from_scan = scan_from_template.inverse();
    crop.par_iter()
        .filter(|p| {
            let q = template_from_scan * *p;
            let proj = mesh.project_local_point(&q, false);
            (q - proj.point).norm_squared() <= band * band
        })
        .count()
}

/// How far the surface fit looks and how long, and the prior on its move (`fit_to_surface`).
#[derive(Clone, Copy, Debug)]
pub(super) struct Reach {
    /// correspondences out to this distance from the surface, mm
    pub max_distance: f64,
    pub max_iterations: usize,
    /// how well the points' extent places a face's edge (the point spacing), mm
    pub slack: f64,
    /// the template's radius about the crop centre, mm
    pub lever: f64,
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

/// The Tukey-weighted normal equations of one iteration.
struct NormalEquations {
    h: Matrix6<f64>,
    g: Vector6<f64>,
    wsum: f64,
    wr2: f64,
    /// points with a weight, and the sum of their squared residuals
    n_in: usize,
    r2: f64,
}

impl NormalEquations {
    /// `None` below 6 weighted points.
    fn tukey(rs: &[(f64, Vector6<f64>, f64)], cut: f64) -> Option<NormalEquations> {
        let mut ne = NormalEquations {
            h: Matrix6::zeros(),
            g: Vector6::zeros(),
            wsum: 0.0,
            wr2: 0.0,
            n_in: 0,
            r2: 0.0,
        };
        for (r, j, _) in rs {
            let u = r / cut;
            if u.abs() >= 1.0 {
                continue;
            }
            let w = (1.0 - u * u).powi(2);
            ne.h += j * j.transpose() * w;
            ne.g += j * (w * r);
            ne.wsum += w;
            ne.wr2 += w * r * r;
            ne.n_in += 1;
            ne.r2 += r * r;
        }
        (ne.n_in >= 6).then_some(ne)
    }

    /// How well the points alone fix the move, in mm of a surface point (rotations at the
    /// lever): the σ along the direction they fix worst (`var` the residuals' variance;
    /// infinite when they do not fix it) and that direction, a unit vector of (ω · lever, τ).
    fn weakest(&self, lever: f64, var: f64) -> (f64, Vector6<f64>) {
        let scale = at_lever(1.0 / lever);
        let scaled = Matrix6::from_fn(|i, j| self.h[(i, j)] * scale[i] * scale[j]);
        let eig = scaled.symmetric_eigen();
        let k = eig.eigenvalues.imin();
        let least = eig.eigenvalues[k].max(0.0);
        (
            (var / least).sqrt(),
            eig.eigenvectors.column(k).into_owned(),
        )
    }
}

/// `(k, k, k, 1, 1, 1)`: a move's rotation part scaled by `k` (the lever, or its inverse), its
/// translation part as it is.
fn at_lever(k: f64) -> Vector6<f64> {
    Vector6::new(k, k, k, 1.0, 1.0, 1.0)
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
/// within `max_distance` of the surface (the Tukey weights then settle the noise band). `None` if fewer than 6 points correspond.
///
/// A view whose faces are all parallel to one direction (the top and one side of a block)
/// fixes the pose along it only by the points past an edge; once none is past, the normal
/// equations say nothing there, and a Gauss–Newton step of rounding sent such fits metres
/// away. The steps carry a prior of σ = `slack` (the point spacing) on the move of a surface
/// point (`lever`: the template's radius about the crop centre), far weaker than any face's
/// points, so the pose stays where the edges left it; `SurfaceFit::weakest` says how well the
/// points alone fix it there (the caller asks the counts of points on the surface along it,
/// `explained_at` at `SurfaceFit::slid` poses, whether the edges do).
pub(super) fn fit_to_surface(
    crop: &[Point3<f64>],
    mesh: &TriMesh,
    start: &Isometry3<f64>,
    tool_point: &Point3<f64>,
    reach: Reach,
) -> Option<SurfaceFit> {
    let Reach {
        max_distance,
        max_iterations,
        slack,
        lever,
    } = reach;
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
        let mut ne = NormalEquations::tukey(&rs, cut)?;
        let var = ne.wr2 / (ne.wsum - 6.0).max(1.0);
        let (weakest, weakest_direction) = ne.weakest(lever, var);
        // the prior on the move (see the doc): σ² / slack² per mm of a surface point's move
        let p = (sigma / slack.max(1e-6)).powi(2);
        for k in 0..3 {
            ne.h[(k, k)] += p * lever * lever;
            ne.h[(k + 3, k + 3)] += p;
        }
        let chol = ne.h.cholesky()?;
        let delta = -chol.solve(&ne.g);
        template_from_scan = step(&centre, &delta) * template_from_scan;
        let explained = rs.iter().filter(|x| x.2 <= 3.0 * sigma).count();
        last = Some((
            chol.inverse() * var,
            (ne.r2 / ne.n_in as f64).sqrt(),
            ne.n_in,
            explained,
            weakest,
            weakest_direction,
            sigma,
        ));
        // converged when the step moves the tool point by less than 10 nm at the final cut
        let omega = Vector3::new(delta[0], delta[1], delta[2]);
        let tau = Vector3::new(delta[3], delta[4], delta[5]);
        if cut <= TUKEY_C * sigma && (omega.cross(&(tool_point - centre)) + tau).norm() < 1e-5 {
            break;
        }
    }
    let (cov, rms, inliers, explained, weakest, weakest_direction, sigma) = last?;
    let scan_from_template = template_from_scan.inverse();
    // c = G⁻¹ t with G' q = centre + (I + [ω]×)(G q − centre) + τ: dc = −Rᵀ [−[t − centre]×, I] δ
    let a = tool_point - centre;
    let skew = Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0);
    let rt = scan_from_template
        .rotation
        .to_rotation_matrix()
        .into_inner();
    let mut jac = Matrix3x6::zeros();
    jac.fixed_view_mut::<3, 3>(0, 0).copy_from(&(rt * skew));
    jac.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-rt));
    Some(SurfaceFit {
        scan_from_template,
        rms,
        inliers,
        explained,
        iterations,
        tool_covariance: jac * cov * jac.transpose(),
        weakest,
        weakest_direction,
        lever,
        centre,
        sigma,
        pose_covariance: cov,
        tool_jacobian: jac,
    })
}
