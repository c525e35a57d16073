//! Random directions and configurations (seeded RNG), for the simulator and the pair generators;
//! with the `testing` feature (or in calib's own tests) also random and perturbed robots for tests
//! and benchmarks.

use nalgebra::Vector3;
use rand::Rng;

use crate::robot::Robot;
#[cfg(any(test, feature = "testing"))]
use crate::{
    model::{n_params, perturb, ParamKind},
    robot::{Joint, JointKind},
};

/// A random unit vector, uniform on the sphere (rejection sampling in the unit ball).
pub fn random_unit(rng: &mut impl Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let n = v.norm();
        if n > 0.2 && n <= 1.0 {
            return v / n;
        }
    }
}

/// A random serial robot with `n` revolute joints: random axis directions, axis points a random
/// walk of 80–250 mm steps from the origin, the marker 100–200 mm beyond the last axis point,
/// limits ±170°.
#[cfg(any(test, feature = "testing"))]
pub fn random_robot(rng: &mut impl Rng, n: usize) -> Robot {
    random_robot_with(rng, &vec![JointKind::Revolute; n])
}

/// [`random_robot`] with the given joint kinds, base to tip; a prismatic joint travels
/// −200…300 mm along its random direction.
#[cfg(any(test, feature = "testing"))]
pub fn random_robot_with(rng: &mut impl Rng, kinds: &[JointKind]) -> Robot {
    let mut p = Vector3::zeros();
    let mut joints = Vec::with_capacity(kinds.len());
    for (i, &kind) in kinds.iter().enumerate() {
        let axis = random_unit(rng);
        let point = p;
        let limits = match kind {
            JointKind::Prismatic => (-200.0, 300.0),
            _ => (-170f64.to_radians(), 170f64.to_radians()),
        };
        joints.push(Joint {
            name: format!("j{}", i + 1),
            kind,
            axis,
            point,
            limits: Some(limits),
        });
        p += random_unit(rng) * rng.random_range(80.0..250.0);
    }
    let tool = p + random_unit(rng) * rng.random_range(100.0..200.0);
    let code: String = kinds
        .iter()
        .map(|k| if *k == JointKind::Prismatic { 'P' } else { 'R' })
        .collect();
    Robot {
        name: format!("random {code}"),
        joints,
        tool,
        markers: Vec::new(),
    }
}

/// A configuration uniformly within the joint limits (±π where none).
pub fn random_config(rng: &mut impl Rng, robot: &Robot) -> Vec<f64> {
    (0..robot.dof())
        .map(|i| {
            let (lo, hi) = robot.limits_or_default(i);
            rng.random_range(lo..hi)
        })
        .collect()
}

/// The robot with every parameter perturbed uniformly in `±angle` (rad, rotations) and `±length`
/// (mm, translations and marker), applied exactly by the adjoint (eq. 6).
#[cfg(any(test, feature = "testing"))]
pub fn perturbed(rng: &mut impl Rng, robot: &Robot, angle: f64, length: f64) -> Robot {
    let k: Vec<f64> = (0..n_params(robot))
        .map(|c| {
            let a = if ParamKind::of_index(c, robot.dof()).1.is_rotation() {
                angle
            } else {
                length
            };
            rng.random_range(-a..a)
        })
        .collect();
    perturb(robot, &k)
}
