//! Marker positions measured by an instrument that stays put (a laser tracker, a CMM, motion
//! capture): each centre against the model's marker point carried by its frame's rigid
//! transform, `c = T_f p(θ) + e` (SESSION_FORMAT.md, "Positions instead of distances").
//!
//! The frames' 6 parameters each are profiled out (variable projection with Kaufman's
//! Jacobian): for a robot the best transform of each frame is the weighted Kabsch fit of its
//! model points to its centres, and the solver sees the residuals of the robot's parameters
//! alone, `(I − P_f) R_f J_p`, `P_f` the weighted projector on the frame's own motions. A rigid
//! motion of the whole robot is then a null direction exactly as for distances, so the robot
//! keeps its base closest to the nominal and each frame's transform says where that base stands
//! in the instrument's coordinates.
use nalgebra::{DMatrix, Matrix3, Matrix3xX, Matrix6, SMatrix, Vector3};

use super::data::check_sigma_and_marker;
use super::observed::{Observed, RowWeights};
use super::IdentifyError;
use crate::model::{self, AxisFrame, DistanceModel};
use crate::robot::Robot;
use crate::se3::{fit_rigid, hat, Rigid};

/// One measured marker position.
#[derive(Clone, Debug, PartialEq)]
pub struct Position {
    /// joint angles, rad (mm for a prismatic joint)
    pub theta: Vec<f64>,
    /// the measured centre in its frame's coordinates, mm
    pub centre: Vector3<f64>,
    /// standard deviation of each coordinate, mm (weight 1/σ²); `None` = unit weight
    pub sigma: Option<f64>,
    /// the marker point measured: 0 the `[tool]` point, then robot.toml's `[[markers]]`
    pub marker: usize,
    /// the frame (instrument station) the centre is in, 0-based
    pub frame: usize,
}

/// How a frame's rows move with its transform: `∂(T p)/∂(ω, v)` for a small rotation `ω` about
/// a point `c` and a translation `v`, the frame's own coordinates (3 × 6, `[−[T p − c]× | I]`).
pub(crate) type FrameRows = SMatrix<f64, 3, 6>;

fn frame_rows(q: &Vector3<f64>) -> FrameRows {
    let mut j = FrameRows::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-hat(q)));
    j.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&Matrix3::identity());
    j
}

/// The positions an identification fits, their frames and weights.
pub(crate) struct Positions<'a> {
    data: &'a [Position],
    /// each position's joint cache
    sin_cos: Vec<Vec<(f64, f64)>>,
    /// the positions of each frame (indices into `data`)
    frames: Vec<Vec<usize>>,
    /// 1/σ per row, three rows a position
    weights: RowWeights,
}

/// The pseudo-inverse of a symmetric 6 × 6 matrix (eigenvalues below `1e-12` of the largest
/// dropped: a frame whose points do not fix its rotation about a line keeps that rotation).
fn pinv6(m: &Matrix6<f64>) -> Matrix6<f64> {
    let e = m.symmetric_eigen();
    let top = e.eigenvalues.iter().fold(0.0f64, |a, &b| a.max(b.abs()));
    let mut out = Matrix6::zeros();
    for k in 0..6 {
        let l = e.eigenvalues[k];
        if l > 1e-12 * top && l > 0.0 {
            let v = e.eigenvectors.column(k);
            out += v * v.transpose() / l;
        }
    }
    out
}

impl<'a> Positions<'a> {
    /// Checks the data: joint counts, finite values, σ, markers, and that every frame's nominal
    /// points span a plane (three poses not on one line fix a rigid transform).
    pub(crate) fn new(nominal: &Robot, data: &'a [Position]) -> Result<Self, IdentifyError> {
        if data.is_empty() {
            return Err(IdentifyError::NoData);
        }
        let dm = DistanceModel::new(nominal);
        for (index, d) in data.iter().enumerate() {
            if d.theta.len() != nominal.dof() {
                return Err(IdentifyError::JointCount {
                    index,
                    which: "theta",
                    expected: nominal.dof(),
                    found: d.theta.len(),
                });
            }
            let field = if d.theta.iter().any(|x| !x.is_finite()) {
                Some("theta")
            } else if d.centre.iter().any(|x| !x.is_finite()) {
                Some("centre")
            } else {
                None
            };
            if let Some(field) = field {
                return Err(IdentifyError::NotFinite { index, field });
            }
            check_sigma_and_marker(nominal, index, d.sigma, d.marker)?;
        }
        let n_frames = data.iter().map(|d| d.frame).max().map_or(0, |f| f + 1);
        let mut frames = vec![Vec::new(); n_frames];
        for (i, d) in data.iter().enumerate() {
            frames[d.frame].push(i);
        }
        let sin_cos: Vec<Vec<(f64, f64)>> = data.iter().map(|d| dm.cache(&d.theta)).collect();
        let w: Vec<f64> = data
            .iter()
            .map(|d| d.sigma.map_or(1.0, |s| 1.0 / s))
            .collect();
        let scale = model::characteristic_length(nominal);
        for (f, members) in frames.iter().enumerate() {
            let points: Vec<Vector3<f64>> = members
                .iter()
                .map(|&i| dm.marker_point_sc(&sin_cos[i], data[i].marker))
                .collect();
            if !spans_a_plane(&points, 1e-6 * scale) {
                return Err(IdentifyError::FrameDegenerate {
                    frame: f,
                    positions: members.len(),
                });
            }
        }
        let floor: f64 = data
            .iter()
            .zip(&w)
            .map(|(d, w)| (8.0 * f64::EPSILON * d.centre.norm() * w).powi(2) * 3.0)
            .sum();
        Ok(Positions {
            data,
            sin_cos,
            frames,
            weights: RowWeights {
                group: 3,
                base_w: w.iter().flat_map(|&x| [x; 3]).collect(),
                informative: vec![true; 3 * data.len()],
                floor,
                profiled: 6 * n_frames,
            },
        })
    }

    /// Each position's model point at `robot` (its marker, its configuration).
    fn points(&self, robot: &Robot) -> Vec<Vector3<f64>> {
        let dm = DistanceModel::new(robot);
        self.sin_cos
            .iter()
            .zip(self.data)
            .map(|(sc, d)| dm.marker_point_sc(sc, d.marker))
            .collect()
    }

    /// Each frame's transform for `robot`: the weighted rigid fit of its model points to its
    /// centres (weights 1/σ²).
    pub(crate) fn frames_at(&self, robot: &Robot) -> Vec<Rigid> {
        self.frames_of(&self.points(robot))
    }

    fn frames_of(&self, points: &[Vector3<f64>]) -> Vec<Rigid> {
        self.frames
            .iter()
            .map(|members| {
                let from: Vec<Vector3<f64>> = members.iter().map(|&i| points[i]).collect();
                let to: Vec<Vector3<f64>> = members.iter().map(|&i| self.data[i].centre).collect();
                let w: Vec<f64> = members
                    .iter()
                    .map(|&i| self.weights.base_w[3 * i].powi(2))
                    .collect();
                fit_rigid(&from, &to, &w)
            })
            .collect()
    }

    /// The frames at `robot` and, for each frame, an orthonormal basis of its weighted motions
    /// and its coupling to the robot's parameters: `C = (J_fᵀ W J_f)⁻¹ J_fᵀ W R J_p` (6 × p,
    /// columns scaled by `col_scale`), how far the refitted frame moves with each parameter. The
    /// frame's motions are taken about the centroid of its points (so that the basis, from a QR
    /// factorization of the weighted rows, is well conditioned: the projection must not add
    /// rounding that the rank of the robot's directions would see); with the rows of the robot,
    /// `R J_p − J_f C` is the projected Jacobian of [`Observed::jacobian`].
    pub(crate) fn frame_parts(
        &self,
        robot: &Robot,
        reference: &[AxisFrame],
        col_scale: &[f64],
    ) -> FrameParts {
        let mut dm = DistanceModel::new_in(robot, Some(reference));
        let p = dm.n_params();
        let mut buf = vec![0.0; 3 * p];
        let mut robot_rows = Vec::with_capacity(self.data.len());
        let mut points = Vec::with_capacity(self.data.len());
        for (sc, d) in self.sin_cos.iter().zip(self.data) {
            points.push(dm.point_jacobian_marker_sc(sc, d.marker, &mut buf));
            robot_rows.push(Matrix3xX::from_fn(p, |r, c| buf[r * p + c] * col_scale[c]));
        }
        let frames = self.frames_of(&points);
        let mut rows = vec![FrameRows::zeros(); self.data.len()];
        let mut basis = vec![FrameRows::zeros(); self.data.len()];
        let mut coupling = Vec::with_capacity(self.frames.len());
        for (f, members) in self.frames.iter().enumerate() {
            let t = &frames[f];
            let w = |i: usize| self.weights.base_w[3 * i];
            let total: f64 = members.iter().map(|&i| w(i) * w(i)).sum();
            let centre = members
                .iter()
                .map(|&i| t.transform_point(&points[i]) * w(i) * w(i))
                .sum::<Vector3<f64>>()
                / total;
            let k = members.len();
            let mut a = DMatrix::<f64>::zeros(3 * k, 6);
            let mut b = DMatrix::<f64>::zeros(3 * k, p);
            for (x, &i) in members.iter().enumerate() {
                robot_rows[i] = t.rot * &robot_rows[i];
                rows[i] = frame_rows(&(t.transform_point(&points[i]) - centre));
                a.view_mut((3 * x, 0), (3, 6)).copy_from(&(rows[i] * w(i)));
                b.view_mut((3 * x, 0), (3, p))
                    .copy_from(&(&robot_rows[i] * w(i)));
            }
            let qr = a.qr();
            let q = qr.q();
            let r = qr.r();
            let r6 = Matrix6::from_fn(|x, y| r[(x, y)]);
            let r_inv = r6
                .try_inverse()
                .unwrap_or_else(|| pinv6(&(r6.transpose() * r6)) * r6.transpose());
            let qt_b = q.transpose() * &b; // 6 × p
            let r_inv_d = DMatrix::from_column_slice(6, 6, r_inv.as_slice());
            for (x, &i) in members.iter().enumerate() {
                basis[i] = FrameRows::from_fn(|row, col| q[(3 * x + row, col)]);
            }
            coupling.push(FrameCoupling {
                centre,
                r_inv,
                coupling: r_inv_d * qt_b,
            });
        }
        FrameParts {
            rows,
            basis,
            robot_rows,
            coupling,
        }
    }

    /// Measured − predicted per coordinate at `robot`, each frame refitted.
    pub(crate) fn residuals_at(&self, robot: &Robot, out: &mut [f64]) {
        let points = self.points(robot);
        let frames = self.frames_of(&points);
        for (i, (d, p)) in self.data.iter().zip(&points).enumerate() {
            let r = d.centre - frames[d.frame].transform_point(p);
            out[3 * i..3 * i + 3].copy_from_slice(r.as_slice());
        }
    }

    /// The frame of each position.
    pub(crate) fn frame_of(&self, i: usize) -> usize {
        self.data[i].frame
    }
}

/// A frame's motions (about `centre`) and their coupling to the robot's parameters.
pub(crate) struct FrameCoupling {
    /// the weighted centroid of the frame's points, the frame's coordinates: its rotations are
    /// about it
    pub(crate) centre: Vector3<f64>,
    /// `R⁻¹` of the QR factorization `W^½ J_f = Q R` (6 × 6)
    pub(crate) r_inv: Matrix6<f64>,
    /// `(J_fᵀ W J_f)⁻¹ J_fᵀ W R J_p` (6 × p, scaled columns)
    pub(crate) coupling: DMatrix<f64>,
}

/// What [`Positions::frame_parts`] computes.
pub(crate) struct FrameParts {
    /// each position's frame rows (unweighted, motions about the frame's centre)
    pub(crate) rows: Vec<FrameRows>,
    /// each position's rows of `Q` (`W^½ J_f = Q R`, orthonormal columns per frame)
    pub(crate) basis: Vec<FrameRows>,
    /// each position's robot rows `R_f J_p` (3 × p, scaled columns, unweighted)
    pub(crate) robot_rows: Vec<Matrix3xX<f64>>,
    /// per frame
    pub(crate) coupling: Vec<FrameCoupling>,
}

impl FrameParts {
    /// The projected (profiled) robot rows of position `i`, `R J_p − J_f C_f` (3 × p).
    pub(crate) fn projected(&self, i: usize, frame: usize) -> Matrix3xX<f64> {
        &self.robot_rows[i] - self.rows[i] * &self.coupling[frame].coupling
    }
}

/// Whether the points spread by more than `tol` (RMS) in at least two directions.
fn spans_a_plane(points: &[Vector3<f64>], tol: f64) -> bool {
    if points.len() < 3 {
        return false;
    }
    let n = points.len() as f64;
    let c = points.iter().sum::<Vector3<f64>>() / n;
    let mut s = Matrix3::zeros();
    for p in points {
        s += (p - c) * (p - c).transpose() / n;
    }
    let mut e: Vec<f64> = s.symmetric_eigenvalues().iter().copied().collect();
    e.sort_by(|a, b| b.total_cmp(a));
    e[1] > tol * tol
}

impl Observed for Positions<'_> {
    fn weights(&self) -> &RowWeights {
        &self.weights
    }

    fn frames(&self, robot: &Robot) -> Vec<Rigid> {
        self.frames_at(robot)
    }

    fn residuals(&self, robot: &Robot, out: &mut [f64]) {
        self.residuals_at(robot, out);
    }

    fn jacobian(
        &self,
        robot: &Robot,
        reference: &[AxisFrame],
        col_scale: &[f64],
        row_scale: &[f64],
    ) -> DMatrix<f64> {
        let parts = self.frame_parts(robot, reference, col_scale);
        let p = col_scale.len();
        let mut jac = DMatrix::zeros(3 * self.data.len(), p);
        for i in 0..self.data.len() {
            let rows = parts.projected(i, self.frame_of(i));
            for r in 0..3 {
                let w = row_scale[3 * i + r];
                for c in 0..p {
                    jac[(3 * i + r, c)] = rows[(r, c)] * w;
                }
            }
        }
        jac
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{perturbed, random_config};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The profiled Jacobian is the derivative of the profiled residuals (central differences
    /// with the frames refitted at every step), at exact data where Kaufman's form is exact.
    #[test]
    fn the_profiled_jacobian_is_the_derivative_of_the_residuals() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let nominal = crate::presets::youbot();
        let truth = perturbed(&mut rng, &nominal, 0.003, 0.5);
        let frames = [
            Rigid {
                rot: crate::se3::exp_so3(&Vector3::new(0.4, -1.1, 0.7)),
                trans: Vector3::new(900.0, -400.0, 1500.0),
            },
            Rigid {
                rot: crate::se3::exp_so3(&Vector3::new(-2.0, 0.3, 0.1)),
                trans: Vector3::new(-100.0, 2400.0, 300.0),
            },
        ];
        let data: Vec<Position> = (0..25)
            .map(|i| {
                let theta = random_config(&mut rng, &nominal);
                Position {
                    centre: frames[i % 2].transform_point(&truth.tool_point(&theta)),
                    theta,
                    sigma: Some(rng.random_range(0.01..0.03)),
                    marker: 0,
                    frame: i % 2,
                }
            })
            .collect();
        let obs = Positions::new(&nominal, &data).unwrap();
        let reference: Vec<AxisFrame> = nominal.joints.iter().map(AxisFrame::of).collect();
        let scales = model::column_scales(&nominal);
        let w = obs.base_weights().to_vec();
        let jac = obs.jacobian(&truth, &reference, &scales, &w);
        let p = scales.len();
        let m = 3 * data.len();
        let h = 1e-5;
        for c in 0..p {
            let mut k = vec![0.0; p];
            k[c] = h * scales[c];
            let plus = crate::model::perturb_in(&truth, &k, Some(&reference));
            k[c] = -h * scales[c];
            let minus = crate::model::perturb_in(&truth, &k, Some(&reference));
            let (mut rp, mut rm) = (vec![0.0; m], vec![0.0; m]);
            obs.residuals(&plus, &mut rp);
            obs.residuals(&minus, &mut rm);
            for r in 0..m {
                // the Jacobian is of the prediction: −∂r
                let fd = -(rp[r] - rm[r]) / (2.0 * h) * w[r];
                assert!(
                    (fd - jac[(r, c)]).abs() < 1e-5 * (1.0 + jac.column(c).amax()),
                    "row {r} column {c}: {fd} vs {}",
                    jac[(r, c)]
                );
            }
        }
    }
}
