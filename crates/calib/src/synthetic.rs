//! Synthetic robots and configurations for tests, benchmarks and simulations (seeded RNG).

use nalgebra::Vector3;
use rand::Rng;

use crate::model::{n_params, perturb, ParamKind};
use crate::robot::{Joint, JointKind, Robot};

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
pub fn random_robot(rng: &mut impl Rng, n: usize) -> Robot {
    let mut p = Vector3::zeros();
    let mut joints = Vec::with_capacity(n);
    for i in 0..n {
        let axis = random_unit(rng);
        let point = p;
        joints.push(Joint {
            name: format!("j{}", i + 1),
            kind: JointKind::Revolute,
            axis,
            point,
            limits: Some((-170f64.to_radians(), 170f64.to_radians())),
        });
        p += random_unit(rng) * rng.random_range(80.0..250.0);
    }
    let tool = p + random_unit(rng) * rng.random_range(100.0..200.0);
    Robot {
        name: format!("random {n}R"),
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
