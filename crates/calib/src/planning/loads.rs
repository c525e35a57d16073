//! The compliance columns of the planning Jacobian for a robot with masses: how the deflection
//! of each loaded joint under gravity (docs/model.md section 8, `Δθ_j = c_j τ_j(θ)`) moves a
//! marker point, so that the selection and the prediction see what loaded poses tell about it.

use nalgebra::Vector3;

use crate::gravity::{loaded_joints, GravityModel};
use crate::robot::{JointKind, Robot};

/// `∂p/∂θ_j` of marker point `marker` at `theta` for every joint: `w'_j × (p − q'_j)` for a
/// revolute joint, `w'_j` for a prismatic one (axis j moved by the joints before it, eq. 6).
pub(super) fn joint_columns(robot: &Robot, theta: &[f64], marker: usize) -> Vec<Vector3<f64>> {
    let mut g = crate::se3::Rigid::identity();
    let mut axes = Vec::with_capacity(robot.dof());
    for (j, &t) in robot.joints.iter().zip(theta) {
        axes.push((g.transform_vector(&j.axis), g.transform_point(&j.point)));
        g = g.compose(&j.motion(t));
    }
    let p = g.transform_point(&robot.marker_point(marker));
    axes.iter()
        .zip(&robot.joints)
        .map(|((w, q), j)| match j.kind {
            JointKind::Revolute => w.cross(&(p - q)),
            JointKind::Prismatic => *w,
        })
        .collect()
}

/// The loaded joints of a set of configurations and the scale of their compliance columns.
#[derive(Clone, Debug)]
pub(super) struct Loads {
    /// the joints whose torque varies over the configurations ([`loaded_joints`]), 0-based
    pub joints: Vec<usize>,
    /// per loaded joint, `1/τ_rms` over those configurations: the column of `x = c τ_rms` (rad
    /// of RMS deflection) is `∂p/∂θ_j τ_j / τ_rms`, in mm like a joint offset's, and `c = x s`
    pub scale: Vec<f64>,
}

impl Loads {
    /// `None` when no joint's torque varies over `configurations` (nothing to plan for).
    pub fn new(
        robot: &Robot,
        gravity: &GravityModel,
        configurations: &[Vec<f64>],
    ) -> Option<Loads> {
        let torques: Vec<Vec<f64>> = configurations
            .iter()
            .map(|t| gravity.torques(robot, t))
            .collect();
        let joints = loaded_joints(&torques);
        if joints.is_empty() {
            return None;
        }
        let n = torques.len() as f64;
        let scale = joints
            .iter()
            .map(|&j| 1.0 / (torques.iter().map(|t| t[j] * t[j]).sum::<f64>() / n).sqrt())
            .collect();
        Some(Loads { joints, scale })
    }

    /// Each loaded joint's scaled column `∂p/∂x_k` of marker point `marker` at `theta`.
    pub fn point_columns(
        &self,
        robot: &Robot,
        gravity: &GravityModel,
        theta: &[f64],
        marker: usize,
    ) -> Vec<Vector3<f64>> {
        let tau = gravity.torques(robot, theta);
        let cols = joint_columns(robot, theta, marker);
        self.joints
            .iter()
            .zip(&self.scale)
            .map(|(&j, &s)| cols[j] * (tau[j] * s))
            .collect()
    }

    /// [`Loads::point_columns`] of every marker point of every configuration:
    /// `[configuration][marker][loaded joint]`.
    pub fn all_columns(
        &self,
        robot: &Robot,
        gravity: &GravityModel,
        configurations: &[Vec<f64>],
    ) -> Vec<Vec<Vec<Vector3<f64>>>> {
        configurations
            .iter()
            .map(|t| {
                (0..robot.n_markers())
                    .map(|mk| self.point_columns(robot, gravity, t, mk))
                    .collect()
            })
            .collect()
    }
}

/// Appends to a distance row the compliance columns of the pair: `uᵀ (∂p_b/∂x − ∂p_a/∂x)`
/// (eq. 19 on the deflected joints), `u` the unit vector from a to b.
pub(super) fn extend_row(
    row: &mut [f64],
    u: &Vector3<f64>,
    a: &[Vector3<f64>],
    b: &[Vector3<f64>],
) {
    for ((x, ca), cb) in row.iter_mut().zip(a).zip(b) {
        *x = u.dot(&(cb - ca));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gravity::deflect;
    use crate::presets;
    use rand::SeedableRng;

    /// Each compliance column against central differences of the distance between the two
    /// deflected marker points (a revolute arm, and one on a prismatic lift).
    #[test]
    fn compliance_columns_are_the_derivatives_of_the_deflected_distances() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for robot in [presets::ur_like(), presets::lift_ur()] {
            let masses: Vec<f64> = (1..=robot.dof()).map(|k| 1.0 + k as f64).collect();
            let gravity =
                crate::gravity::along_links(&robot, &masses, Vector3::new(5.0, -3.0, 8.0));
            let configs: Vec<Vec<f64>> = (0..12)
                .map(|_| crate::synthetic::random_config(&mut rng, &robot))
                .collect();
            let loads = Loads::new(&robot, &gravity, &configs).expect("loaded joints");
            assert!(loads.joints.len() >= 3, "{:?}", loads.joints);
            let distance = |a: &[f64], b: &[f64], c: &[f64]| {
                let pa =
                    robot.tool_point(&deflect(a, &gravity.torques(&robot, a), &loads.joints, c));
                let pb =
                    robot.tool_point(&deflect(b, &gravity.torques(&robot, b), &loads.joints, c));
                (pb - pa).norm()
            };
            for w in configs.windows(2) {
                let (a, b) = (&w[0], &w[1]);
                let u = (robot.tool_point(b) - robot.tool_point(a)).normalize();
                let mut row = vec![0.0; loads.joints.len()];
                let ca = loads.point_columns(&robot, &gravity, a, 0);
                let cb = loads.point_columns(&robot, &gravity, b, 0);
                extend_row(&mut row, &u, &ca, &cb);
                for (k, &analytic) in row.iter().enumerate() {
                    // a step of 1e-5 rad of RMS deflection: c_k = x s_k
                    let h = 1e-5;
                    let mut plus = vec![0.0; loads.joints.len()];
                    let mut minus = plus.clone();
                    plus[k] = h * loads.scale[k];
                    minus[k] = -h * loads.scale[k];
                    let numeric = (distance(a, b, &plus) - distance(a, b, &minus)) / (2.0 * h);
                    assert!(
                        (analytic - numeric).abs() <= 1e-6 * numeric.abs().max(1.0),
                        "joint {}: {analytic} vs {numeric}",
                        loads.joints[k]
                    );
                }
            }
        }
    }
}
