//! Compensated joint targets: the configuration for which the calibrated model puts the marker
//! (and, for arms of six or more joints, the tool's orientation) where the nominal model said
//! the target would put it.
//!
//! Distances fix a model only up to a rigid motion of its base; the calibrated model's base is
//! the one the identification keeps closest to the nominal (its steps have no component along
//! the six rigid motions, docs/model.md section 5), so "where the nominal said" is read in the
//! calibrated model's base frame. A cell whose base frame was measured on the robot itself
//! needs one rigid fit of the calibrated base to it.

use nalgebra::{DVector, Matrix3, Vector3};
use serde::Serialize;

use crate::gauss_newton;
use crate::model;
use crate::robot::Robot;
use crate::se3;

/// Directions of the joint space whose gain is below this fraction of the largest are not
/// stepped along (a near-singular arm: see [`compensate`]).
pub const MIN_GAIN: f64 = 1e-3;

/// Options of [`compensate`].
#[derive(Clone, Debug)]
pub struct CompensateOptions {
    /// also match the tool orientation (rotation of `exp(ξ̂₁θ₁)⋯exp(ξ̂ₙθₙ)`); only possible
    /// with at least six joints
    pub orientation: bool,
    /// at most this many damped Newton steps
    pub max_iterations: usize,
    /// converged when the position error is below this (mm) and the orientation error below
    /// this divided by the robot's characteristic length (rad)
    pub tolerance_mm: f64,
}

impl CompensateOptions {
    /// Position, and orientation when the robot has six joints or more.
    pub fn for_robot(robot: &Robot) -> CompensateOptions {
        CompensateOptions {
            orientation: robot.dof() >= 6,
            max_iterations: 100,
            tolerance_mm: 1e-7,
        }
    }
}

/// One compensated target.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Compensated {
    /// the corrected joint values, rad
    pub theta: Vec<f64>,
    /// |calibrated marker at `theta` − where it should be| (the nominal marker at the target, or
    /// the point of [`compensate_to_point`]), mm
    pub position_error: f64,
    /// angle between the calibrated and the nominal tool orientation, rad
    pub orientation_error: f64,
    /// the orientation was matched too (six joints or more, away from a singularity); when
    /// false only the marker position was
    pub orientation_matched: bool,
    /// the iteration met its tolerance
    pub converged: bool,
    /// every corrected value is inside its joint limits
    pub within_limits: bool,
    /// Newton steps taken
    pub iterations: usize,
}

/// The corrected configuration for `target` (rad): Gauss–Newton from the target itself on the
/// marker position (eq. 3 of the calibrated model) and, with `orientation`, the rotation error
/// `log(R_nominal R_calibratedᵀ)` scaled by the characteristic length (so both are mm), with
/// minimum-norm steps in the directions of gain above [`MIN_GAIN`]: the correction stays on the
/// target's own solution of the arm; near a singularity it may not reach the tolerance, and
/// `converged` is false with the remaining error given.
/// When the full pose cannot be matched (near a singularity), the marker position alone is, and
/// `orientation_matched` is false.
pub fn compensate(
    nominal: &Robot,
    calibrated: &Robot,
    target: &[f64],
    opts: &CompensateOptions,
) -> Compensated {
    compensate_deflected(nominal, calibrated, &|t: &[f64]| t.to_vec(), target, opts)
}

/// The joint values a commanded configuration reaches (rad, mm): a calibration with joint
/// compliance deflects them under gravity ([`crate::Calibration::marker_at`]); the identity
/// otherwise.
pub type Reached<'a> = &'a dyn Fn(&[f64]) -> Vec<f64>;

/// [`compensate`] for a calibrated robot whose joints reach `reached(θ)` when commanded to θ
/// (joint compliance under gravity): the commanded values for which the deflected arm puts the
/// marker where the nominal said.
pub fn compensate_deflected(
    nominal: &Robot,
    calibrated: &Robot,
    reached: Reached,
    target: &[f64],
    opts: &CompensateOptions,
) -> Compensated {
    let with_orientation = opts.orientation && calibrated.dof() >= 6;
    let full = solve(nominal, calibrated, reached, target, opts, with_orientation);
    if full.converged || !with_orientation {
        return full;
    }
    let mut position = solve(nominal, calibrated, reached, target, opts, false);
    // the orientation error it leaves, for the report
    let r = nominal.pose(target).rot * calibrated.pose(&reached(&position.theta)).rot.transpose();
    position.orientation_error = se3::log_so3(&r).norm();
    position
}

/// The configuration near `start` (rad) at which `calibrated` puts its marker at `point` (mm,
/// the calibrated robot's base frame), the position alone: a target given as a place, e.g. one
/// measured in an instrument's frame and carried into the base frame by the frame's transform
/// ([`crate::calibrate::FrameEstimate`]). The same Gauss–Newton as [`compensate`].
pub fn compensate_to_point(
    calibrated: &Robot,
    start: &[f64],
    point: &Vector3<f64>,
    opts: &CompensateOptions,
) -> Compensated {
    compensate_to_point_deflected(calibrated, &|t: &[f64]| t.to_vec(), start, point, opts)
}

/// [`compensate_to_point`] for joints that reach `reached(θ)` when commanded to θ.
pub fn compensate_to_point_deflected(
    calibrated: &Robot,
    reached: Reached,
    start: &[f64],
    point: &Vector3<f64>,
    opts: &CompensateOptions,
) -> Compensated {
    let l = model::characteristic_length(calibrated);
    solve_to(calibrated, reached, start, (*point, None), l, opts)
}

fn solve(
    nominal: &Robot,
    calibrated: &Robot,
    reached: Reached,
    target: &[f64],
    opts: &CompensateOptions,
    orientation: bool,
) -> Compensated {
    assert_eq!(target.len(), calibrated.dof(), "one value per joint");
    let l = model::characteristic_length(nominal);
    let want_p = nominal.tool_point(target);
    let want_r = orientation.then(|| nominal.pose(target).rot);
    solve_to(calibrated, reached, target, (want_p, want_r), l, opts)
}

/// Gauss–Newton from `start` to the marker at `want.0` and, when given, the tool orientation
/// `want.1` (its error scaled by the characteristic length `l`, so both are mm), the arm at
/// `reached(θ)` when commanded to θ.
fn solve_to(
    calibrated: &Robot,
    reached: Reached,
    start: &[f64],
    (want_p, want_r): (Vector3<f64>, Option<Matrix3<f64>>),
    l: f64,
    opts: &CompensateOptions,
) -> Compensated {
    let n = calibrated.dof();
    assert_eq!(start.len(), n, "one value per joint");
    let residual = |theta: &[f64]| -> DVector<f64> {
        let g = calibrated.pose(&reached(theta));
        let dp = want_p - g.transform_point(&calibrated.tool);
        match want_r {
            Some(want_r) => {
                let dr = se3::log_so3(&(want_r * g.rot.transpose())) * l;
                DVector::from_iterator(6, dp.iter().chain(dr.iter()).copied())
            }
            None => DVector::from_iterator(3, dp.iter().copied()),
        }
    };
    let errors = |theta: &[f64]| -> (f64, f64) {
        let g = calibrated.pose(&reached(theta));
        let p = (want_p - g.transform_point(&calibrated.tool)).norm();
        let r = want_r.map_or(0.0, |want_r| {
            se3::log_so3(&(want_r * g.rot.transpose())).norm()
        });
        (p, r)
    };
    let orientation = want_r.is_some();
    let mut theta = start.to_vec();
    let mut r = residual(&theta);
    let mut iterations = 0;
    let done = |e: (f64, f64)| e.0 <= opts.tolerance_mm && e.1 * l <= opts.tolerance_mm;
    while iterations < opts.max_iterations && !done(errors(&theta)) {
        iterations += 1;
        // Gauss–Newton, minimum-norm step in the well-determined directions only: near a
        // singularity a direction whose gain is below 1e-3 of the largest would swing the arm
        // to another of its solutions; leaving it out leaves the error, which is reported
        let jac = gauss_newton::central_jacobian(&residual, &theta, &vec![1e-7; n], r.len());
        let step = gauss_newton::truncated_step(jac, &r, MIN_GAIN);
        match gauss_newton::backtrack(&residual, &theta, step.as_slice(), r.norm(), 30) {
            Some((t, rt)) => {
                theta = t;
                r = rt;
            }
            None => break,
        }
    }
    let (position_error, orientation_error) = errors(&theta);
    let within_limits = calibrated.joints.iter().zip(&theta).all(|(j, t)| {
        j.limits
            .is_none_or(|(lo, hi)| *t >= lo - 1e-9 && *t <= hi + 1e-9)
    });
    Compensated {
        converged: done((position_error, orientation_error)),
        orientation_matched: orientation,
        theta,
        position_error,
        orientation_error,
        within_limits,
        iterations,
    }
}

/// The rigid motion `(R, t)` that best carries `from` onto `to` (least squares, Kabsch), and the
/// RMS of the remaining distances (mm): how far points land from where they were meant to go
/// once the cell's base frame is fitted to the robot.
pub fn rigid_fit_rms(
    from: &[Vector3<f64>],
    to: &[Vector3<f64>],
) -> (Matrix3<f64>, Vector3<f64>, f64) {
    assert_eq!(from.len(), to.len());
    let n = from.len().max(1) as f64;
    let fit = crate::se3::fit_rigid(from, to, &vec![1.0; from.len()]);
    let (r, t) = (fit.rot, fit.trans);
    let ss: f64 = from
        .iter()
        .zip(to)
        .map(|(a, b)| (r * a + t - b).norm_squared())
        .sum();
    (r, t, (ss / n).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::presets;
    use crate::synthetic::{perturbed, random_config};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_compensated_target_puts_the_calibrated_marker_where_the_nominal_said() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for nominal in [presets::youbot(), presets::ur_like()] {
            let calibrated = perturbed(&mut rng, &nominal, 2e-3, 1.0);
            let opts = CompensateOptions::for_robot(&nominal);
            let mut matched = 0;
            for _ in 0..20 {
                let t = random_config(&mut rng, &nominal);
                let c = compensate(&nominal, &calibrated, &t, &opts);
                assert!(c.converged, "{}: {c:?}", nominal.name);
                let miss = (calibrated.tool_point(&c.theta) - nominal.tool_point(&t)).norm();
                assert!(miss < 1e-6, "{miss}");
                if c.orientation_matched {
                    let r = nominal.pose(&t).rot * calibrated.pose(&c.theta).rot.transpose();
                    assert!(se3::log_so3(&r).norm() < 1e-9);
                    matched += 1;
                }
                // the target's own branch, not another solution of the arm (near a wrist
                // singularity a small error can need a few degrees)
                let moved = c
                    .theta
                    .iter()
                    .zip(&t)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
                assert!(
                    moved < 0.5,
                    "{moved} rad: target {t:?} corrected {:?} iterations {}",
                    c.theta,
                    c.iterations
                );
            }
            // the full pose where the arm is away from its singularities (most random targets)
            if opts.orientation {
                assert!(
                    matched >= 15,
                    "{}: orientation matched in {matched} of 20",
                    nominal.name
                );
            }
        }
    }

    #[test]
    fn a_point_target_is_reached_from_a_nearby_start() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let robot = presets::ur_like();
        let opts = CompensateOptions::for_robot(&robot);
        for _ in 0..20 {
            let t = random_config(&mut rng, &robot);
            let start: Vec<f64> = t.iter().map(|x| x + 0.01).collect();
            let c = compensate_to_point(&robot, &start, &robot.tool_point(&t), &opts);
            assert!(c.converged && c.position_error < 1e-6, "{c:?}");
            assert!((robot.tool_point(&c.theta) - robot.tool_point(&t)).norm() < 1e-6);
            assert!(!c.orientation_matched);
        }
    }

    #[test]
    fn a_rigid_fit_removes_a_rigid_motion_exactly() {
        let r = se3::exp_so3(&Vector3::new(0.3, -0.2, 1.0));
        let t = Vector3::new(10.0, -5.0, 2.0);
        let from: Vec<Vector3<f64>> = (0..6)
            .map(|i| Vector3::new(i as f64, (i * i) as f64, 3.0 - i as f64))
            .collect();
        let to: Vec<Vector3<f64>> = from.iter().map(|p| r * p + t).collect();
        let (rf, tf, rms) = rigid_fit_rms(&from, &to);
        assert!(rms < 1e-9 && (rf - r).norm() < 1e-9 && (tf - t).norm() < 1e-9);
    }
}
