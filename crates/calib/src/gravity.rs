//! Gravity torques on the joints of a serial robot from its bodies' masses, and joint
//! compliance: each joint deflects by `Δθ_j = c_j τ_j(θ)` under the gravity torque `τ_j` it
//! carries (docs/model.md, "Errors that are not geometry").
//!
//! The torque is the power of gravity's wrench along the joint's current screw: for a body of
//! mass `m` with its centre of mass at `c(θ)`, `τ_j = w'_j · ((c − q'_j) × m g d)` for a
//! revolute joint (N·m) and `w'_j · m g d` for a
//! prismatic one (N), with `(w'_j, q'_j)` the joint's axis at θ (the screw `Ad(T_{j−1}) ξ_j`,
//! eq. (6)) and `d` the unit direction of gravity in the base frame. It is `−∂V/∂θ_j` of the
//! potential `V = −Σ m g d·c(θ)` (tested against central differences of `V`).
use nalgebra::Vector3;

use crate::robot::{JointKind, Robot};
use crate::se3::Rigid;

/// Standard gravity, m/s².
pub const STANDARD_GRAVITY: f64 = 9.806_65;

/// One rigid body of the robot (a link and what is fixed to it): its mass and centre of mass.
#[derive(Clone, Debug, PartialEq)]
pub struct Body {
    /// the body's name (a URDF link, `payload`)
    pub name: String,
    /// mass, kg
    pub mass_kg: f64,
    /// centre of mass at the home configuration, base frame, mm
    pub com: Vector3<f64>,
    /// how many joints, base first, move it: 0 a body on the base, `dof` one on the tip
    pub moved_by: usize,
}

/// The robot's bodies and the direction of gravity: what the gravity torques are computed from.
#[derive(Clone, Debug, PartialEq)]
pub struct GravityModel {
    /// unit direction of gravity in the robot's base frame (default `−z`)
    pub direction: Vector3<f64>,
    /// the bodies, any order
    pub bodies: Vec<Body>,
}

impl GravityModel {
    /// Gravity torque on each joint of `robot` at `theta`: N·m for a revolute joint, N for a
    /// prismatic one; positive when gravity turns (pushes) the joint in its positive sense.
    pub fn torques(&self, robot: &Robot, theta: &[f64]) -> Vec<f64> {
        let n = robot.dof();
        assert_eq!(theta.len(), n, "one value per joint");
        // base_from_link_j at theta: the product of the first j joint motions (eq. 3)
        let mut prefix = Vec::with_capacity(n + 1);
        prefix.push(Rigid::identity());
        for (j, joint) in robot.joints.iter().enumerate() {
            let next = prefix[j].compose(&joint.motion(theta[j]));
            prefix.push(next);
        }
        let d = self.direction.normalize();
        let mut tau = vec![0.0; n];
        for b in &self.bodies {
            let m = b.moved_by.min(n);
            let c = prefix[m].transform_point(&b.com);
            let force = d * (b.mass_kg * STANDARD_GRAVITY); // N
            for (j, joint) in robot.joints.iter().enumerate().take(m) {
                let w = prefix[j].transform_vector(&joint.axis);
                tau[j] += match joint.kind {
                    JointKind::Revolute => {
                        let q = prefix[j].transform_point(&joint.point);
                        w.dot(&((c - q) * 1e-3).cross(&force))
                    }
                    JointKind::Prismatic => w.dot(&force),
                };
            }
        }
        tau
    }

    /// Joint values `theta` of `robot` deflected by compliance under these torques:
    /// `θ_j + c_j τ_j(θ)` for `coefficients[k]` of joint `joints[k]` ([`deflect`]).
    pub fn deflected(
        &self,
        robot: &Robot,
        theta: &[f64],
        joints: &[usize],
        coefficients: &[f64],
    ) -> Vec<f64> {
        deflect(theta, &self.torques(robot, theta), joints, coefficients)
    }

    /// The total mass, kg.
    pub fn mass_kg(&self) -> f64 {
        self.bodies.iter().map(|b| b.mass_kg).sum()
    }

    /// The potential energy of the bodies at `theta`, J (zero at the base origin).
    pub fn potential(&self, robot: &Robot, theta: &[f64]) -> f64 {
        let n = robot.dof();
        let mut prefix = vec![Rigid::identity()];
        for (j, joint) in robot.joints.iter().enumerate() {
            let next = prefix[j].compose(&joint.motion(theta[j]));
            prefix.push(next);
        }
        let d = self.direction.normalize();
        self.bodies
            .iter()
            .map(|b| {
                let c = prefix[b.moved_by.min(n)].transform_point(&b.com) * 1e-3;
                -b.mass_kg * STANDARD_GRAVITY * d.dot(&c)
            })
            .sum()
    }
}

/// Made-up masses for a robot whose masses are unknown (simulations, tests): link k (moved by
/// the first k joints) of `masses_kg[k − 1]`, its centre of mass at home midway between joint
/// k's point and the next joint's (the tool's for the last), shifted by `com_offset` (mm);
/// gravity along `−z`.
pub fn along_links(robot: &Robot, masses_kg: &[f64], com_offset: Vector3<f64>) -> GravityModel {
    let n = robot.dof();
    let bodies = (1..=n)
        .zip(masses_kg)
        .map(|(k, &mass_kg)| {
            let a = robot.joints[k - 1].point;
            let b = if k < n {
                robot.joints[k].point
            } else {
                robot.tool
            };
            Body {
                name: format!("link{k}"),
                mass_kg,
                com: (a + b) / 2.0 + com_offset,
                moved_by: k,
            }
        })
        .collect();
    GravityModel {
        direction: -Vector3::z(),
        bodies,
    }
}

/// The joints whose gravity torque varies over the scans (`torques`, one row a scan): its
/// standard deviation above `1e-9` of the largest. A vertical first axis carries none, and a
/// constant torque (a lift carrying the arm) deflects the joint by a constant, a home offset
/// that the geometry already has.
pub fn loaded_joints(torques: &[Vec<f64>]) -> Vec<usize> {
    let Some(n) = torques.first().map(Vec::len) else {
        return Vec::new();
    };
    let count = torques.len() as f64;
    let sd: Vec<f64> = (0..n)
        .map(|j| {
            let mean = torques.iter().map(|t| t[j]).sum::<f64>() / count;
            (torques.iter().map(|t| (t[j] - mean).powi(2)).sum::<f64>() / count).sqrt()
        })
        .collect();
    let top = sd.iter().copied().fold(0.0, f64::max);
    (0..n)
        .filter(|&j| top > 0.0 && sd[j] > 1e-9 * top)
        .collect()
}

/// Joint values deflected by compliance: `θ_j + c_j τ_j` (docs/model.md section 8), with
/// `coefficients[k]` the compliance (rad/(N·m), or mm/N) of joint `joints[k]`.
pub fn deflect(theta: &[f64], torque: &[f64], joints: &[usize], coefficients: &[f64]) -> Vec<f64> {
    let mut t = theta.to_vec();
    for (&j, &c) in joints.iter().zip(coefficients) {
        t[j] += c * torque[j];
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::presets;

    fn arm_bodies(robot: &Robot) -> GravityModel {
        let masses: Vec<f64> = (1..=robot.dof()).map(|k| 2.0 + k as f64).collect();
        let mut g = along_links(robot, &masses, Vector3::new(10.0, -5.0, 3.0));
        g.direction = Vector3::new(0.1, -0.2, -1.0).normalize();
        g
    }

    #[test]
    fn torques_are_minus_the_gradient_of_the_potential() {
        for robot in [presets::ur_like(), presets::youbot(), presets::lift_ur()] {
            let g = arm_bodies(&robot);
            let mut rng = 7u64;
            for _ in 0..5 {
                let theta: Vec<f64> = robot
                    .joints
                    .iter()
                    .map(|j| {
                        rng = crate::pairs::mix64(rng);
                        let u = (rng >> 11) as f64 / (1u64 << 53) as f64;
                        if j.is_prismatic() {
                            100.0 * u
                        } else {
                            (u - 0.5) * 4.0
                        }
                    })
                    .collect();
                let tau = g.torques(&robot, &theta);
                for (j, joint) in robot.joints.iter().enumerate() {
                    let h = if joint.is_prismatic() { 1e-3 } else { 1e-6 };
                    let mut a = theta.clone();
                    let mut b = theta.clone();
                    a[j] -= h;
                    b[j] += h;
                    let dv = (g.potential(&robot, &b) - g.potential(&robot, &a)) / (2.0 * h);
                    // V in J; a prismatic value in mm: N = J/m = 1000 J/mm
                    let fd = if joint.is_prismatic() { -dv * 1e3 } else { -dv };
                    assert!(
                        (tau[j] - fd).abs() <= 1e-6 * (1.0 + fd.abs()),
                        "{} joint {j}: {} vs {fd}",
                        robot.name,
                        tau[j]
                    );
                }
            }
        }
    }

    #[test]
    fn robot_toml_carries_the_masses_and_gives_the_same_torques() {
        for (robot, g) in [
            (presets::ur_like(), presets::ur_like_gravity()),
            (presets::lift_ur(), arm_bodies(&presets::lift_ur())),
        ] {
            let text = crate::robot::toml_with_masses(&robot, &g.bodies);
            let back = Robot::from_toml_str(&text).unwrap();
            assert_eq!(back.joints.len(), robot.dof());
            let bodies = crate::robot::bodies_from_toml(&text, &back).unwrap();
            let read = GravityModel {
                direction: g.direction,
                bodies,
            };
            let theta: Vec<f64> = (0..robot.dof()).map(|j| 0.3 + 0.4 * j as f64).collect();
            let (a, b) = (g.torques(&robot, &theta), read.torques(&back, &theta));
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() <= 1e-9 * (1.0 + x.abs()), "{a:?} vs {b:?}");
            }
        }
        // a com without a mass, and a negative mass: errors naming the joint and key
        let bad =
            presets::youbot()
                .to_toml_string()
                .replacen("limits", "com = [0, 0, 1]\nlimits", 1);
        let e = crate::robot::bodies_from_toml(&bad, &presets::youbot()).unwrap_err();
        assert!(
            e.to_string().contains("com") && e.to_string().contains("without mass_kg"),
            "{e}"
        );
        let bad = presets::youbot()
            .to_toml_string()
            .replacen("limits", "mass_kg = -1\nlimits", 1);
        let e = crate::robot::bodies_from_toml(&bad, &presets::youbot()).unwrap_err();
        assert!(e.to_string().contains("mass_kg"), "{e}");
    }

    #[test]
    fn a_vertical_first_axis_carries_no_torque() {
        let robot = presets::ur_like();
        let g = GravityModel {
            direction: -Vector3::z(),
            ..arm_bodies(&robot)
        };
        assert!(robot.joints[0].axis.cross(&Vector3::z()).norm() < 1e-12);
        let torques: Vec<Vec<f64>> = (0..10)
            .map(|i| {
                let t: Vec<f64> = (0..robot.dof())
                    .map(|j| 0.3 * (i * j) as f64 - 1.0)
                    .collect();
                g.torques(&robot, &t)
            })
            .collect();
        let loaded = loaded_joints(&torques);
        assert!(!loaded.contains(&0), "{loaded:?}");
        assert!(loaded.contains(&1) && loaded.contains(&2), "{loaded:?}");
    }
}
