//! Iterative identification: Gauss–Newton with Levenberg–Marquardt damping on the distance-error
//! model of eq. (21), steps restricted to the identifiable subspace, exact adjoint update (eq. 6).

use nalgebra::DMatrix;
use serde::Serialize;

use crate::model::{self, AxisFrame};
use crate::robot::Robot;

mod cost;
mod data;
mod observed;
pub(crate) mod positions;
mod solve;
pub use cost::deviation;
pub use data::ZERO_DISTANCE;
pub use positions::Position;
use solve::Problem;

/// One measured distance between the marker centres at two configurations.
#[derive(Clone, Debug, PartialEq)]
pub struct Measurement {
    /// joint angles, rad
    pub theta_a: Vec<f64>,
    /// joint angles of the second configuration, rad
    pub theta_b: Vec<f64>,
    /// measured distance, mm
    pub distance: f64,
    /// standard deviation of the distance, mm (weight 1/σ²); `None` = unit weight
    pub sigma: Option<f64>,
    /// the marker point both positions are of: 0 the `[tool]` point, then robot.toml's
    /// `[[markers]]` in order
    pub marker: usize,
}

#[derive(Clone, Debug)]
/// Options of [`identify`].
pub struct IdentifyOptions {
    /// at most this many Gauss–Newton steps
    pub max_iterations: usize,
    /// stop when the step (scaled coordinates, mm; rotations × L) is shorter than this
    pub tolerance: f64,
    /// Huber threshold `k` on the normalized residual (mm without σ, multiples of σ with σ);
    /// `None` = least squares
    pub huber: Option<f64>,
    /// initial Levenberg–Marquardt damping, relative to σ₁²
    pub initial_lambda: f64,
    /// use this rank (truncated-SVD order) instead of the threshold rule at each iteration
    pub fixed_rank: Option<usize>,
    /// Tikhonov strength `μ` toward the nominal: the objective is `Σ ρ(rᵢ/σᵢ) + μ ‖x‖²` with `x`
    /// the deviation from the nominal in scaled coordinates (mm; rotations × L). `μ = 1/τ²`
    /// says each scaled parameter is a priori within about `τ` mm of its nominal value; 0 = none.
    pub ridge: f64,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        IdentifyOptions {
            max_iterations: 30,
            tolerance: 1e-8,
            huber: None,
            initial_lambda: 1e-9,
            fixed_rank: None,
            ridge: 0.0,
        }
    }
}

/// Distance errors after one iteration (0 = nominal).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IterationStats {
    /// 0 at the start values, then one per step
    pub iteration: usize,
    /// max, mean and RMS of |measured − predicted| over the data, mm
    pub max: f64,
    /// mean |measured − predicted|, mm
    pub mean: f64,
    /// RMS of measured − predicted, mm
    pub rms: f64,
    /// length of the step taken (scaled coordinates, mm)
    pub step_norm: f64,
    /// damping used for the step, relative to σ₁²
    pub lambda: f64,
}

/// One identified parameter.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ParameterEstimate {
    /// joint index (0-based), `None` for the marker point
    pub joint: Option<usize>,
    /// e.g. "a3 translation along ε", "marker x"
    pub name: String,
    /// identified minus nominal, in the nominal axis frame: mm for translations and the marker,
    /// rad for rotations ([`model::axis_offset`])
    pub value: f64,
    /// standard deviation inside the identifiable subspace (same unit)
    pub std: f64,
    /// the parameter alone is determined by the data (no component along the null space)
    pub identifiable: bool,
}

#[derive(Clone, Debug)]
/// What [`identify`] found: the identified robot, the rank and the estimates with their σ.
pub struct Identification {
    /// the identified robot (nominal names and limits; each point is the point of the identified
    /// axis nearest the nominal point)
    pub robot: Robot,
    /// number of error parameters (4 per joint, 3 per marker point)
    pub parameters: usize,
    /// numerical rank of the identification Jacobian
    pub rank: usize,
    /// singular values of the scaled, weighted Jacobian at the solution, descending
    pub singular_values: Vec<f64>,
    /// rank threshold used
    pub threshold: f64,
    /// the residual statistics at the start and after each step
    pub iterations: Vec<IterationStats>,
    /// each parameter's deviation from the nominal with its σ
    pub estimates: Vec<ParameterEstimate>,
    /// the Jacobian's null space in words, one entry per direction
    pub null_directions: Vec<String>,
    /// the step fell below the tolerance before the iteration limit
    pub converged: bool,
    /// measured − predicted by the identified robot, per measurement, mm
    pub residuals: Vec<f64>,
    /// parameter covariance inside the identifiable subspace, natural units (mm, rad), with
    /// distances independent (each of variance σ²·s², s² the reduced χ²), in the
    /// parametrization at the identified robot in the frames that follow the nominal's
    /// (`reference`): the variance of any prediction `f` is `∇fᵀ C ∇f` with `∇f` from
    /// `DistanceModel::new_in(&robot, Some(&reference))`
    pub covariance: DMatrix<f64>,
    /// the nominal's axis frames, which the parameters, `covariance` and null space follow
    pub reference: Vec<AxisFrame>,
    /// positions: each frame's transform, the frame's coordinates of a point given in the
    /// identified robot's base frame (none for distances)
    pub frames: Vec<crate::se3::Rigid>,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
/// Why [`identify`] refused its input or failed.
pub enum IdentifyError {
    #[error("no measurements")]
    /// no measurement was given
    NoData,
    #[error(
        "measurement {index}: {which} has {found} joint angles, the robot has {expected} joints"
    )]
    /// a configuration has the wrong number of joint values
    JointCount {
        /// the measurement, 0-based
        index: usize,
        /// `theta_a` or `theta_b`
        which: &'static str,
        /// the robot's joint count
        expected: usize,
        /// the values given
        found: usize,
    },
    #[error("measurement {index}: {field} is not a finite number")]
    /// a value of the measurement is NaN or infinite
    NotFinite {
        /// the measurement, 0-based
        index: usize,
        /// the field that is not finite
        field: &'static str,
    },
    #[error("measurement {index}: sigma must be positive (got {sigma})")]
    /// a measurement's σ is not positive
    BadSigma {
        /// the measurement, 0-based
        index: usize,
        /// the σ given, mm
        sigma: f64,
    },
    #[error("every measurement (the first is {index}) pairs two configurations that put the marker at the same place in the nominal model: no distance information")]
    /// every pair has the marker at one place in the nominal model
    ZeroDistance {
        /// the first measurement, 0-based
        index: usize,
    },
    #[error("the identification diverged (non-finite residuals)")]
    /// the iteration produced non-finite residuals
    Diverged,
    #[error("measurement {index}: marker {marker}, but the robot has {markers} marker points (the tool and its [[markers]])")]
    /// a measurement names a marker point the robot does not have
    UnknownMarker {
        /// the measurement, 0-based
        index: usize,
        /// the marker named
        marker: usize,
        /// the robot's marker points
        markers: usize,
    },
    #[error("pair {index} joins scans {a} and {b} of different markers: a distance is between two positions of one marker")]
    /// a pair joins two different markers
    CrossMarker {
        /// the pair, 0-based
        index: usize,
        /// its first scan
        a: usize,
        /// its second scan
        b: usize,
    },
    #[error("frame {frame}: its {positions} positions do not span a plane (fewer than 3 poses, or all on one line): its rigid transform cannot be found")]
    /// positions: a frame whose points cannot fix its rigid transform
    FrameDegenerate {
        /// the frame, 0-based
        frame: usize,
        /// its positions
        positions: usize,
    },
    #[error("pair {index} joins scans {a} and {b} of different frames (instrument stations or fixture placements): their distance means nothing")]
    /// a pair joins two different frames
    CrossFrame {
        /// the pair, 0-based
        index: usize,
        /// its first scan
        a: usize,
        /// its second scan
        b: usize,
    },
    #[error("pair {index} joins scans {a} and {b} of different placements (the listed pairs join neither to the other): their distance means nothing")]
    /// a pair joins two placements of one frame that the rule of comparable pairs keeps apart
    /// ([`crate::observation::Comparable`])
    CrossPlacement {
        /// the pair, 0-based
        index: usize,
        /// its first scan
        a: usize,
        /// its second scan
        b: usize,
    },
}

/// Distance between the marker centres at `a` and `b` (mm), exact FK (eq. 3).
pub fn predicted_distance(robot: &Robot, a: &[f64], b: &[f64]) -> f64 {
    model::exact_distance(robot, a, b)
}

/// Relative gain `Σ gⱼ²/(sⱼ² + μ)` of a full Gauss–Newton step below which the estimate is a
/// minimum (first-order optimality in the kept span).
pub const GAIN_TOLERANCE: f64 = 1e-12;

/// The identified robot as exported: each axis through the point nearest the nominal point,
/// the nominal's names and limits.
fn exported(current: &Robot, nominal: &Robot) -> Robot {
    let mut robot = current.clone();
    for (j, nj) in robot.joints.iter_mut().zip(&nominal.joints) {
        j.point += j.axis * j.axis.dot(&(nj.point - j.point));
        j.name = nj.name.clone();
        j.limits = nj.limits;
    }
    robot.name = nominal.name.clone();
    robot
}

/// Identify the robot's joint screws and marker point from measured distances, starting at
/// `nominal`. At every iteration the spectrum of the Jacobian is evaluated at the current
/// estimate and the rank (number of identifiable combinations) re-chosen by
/// [`crate::identifiability::rank_threshold`] (or `fixed_rank`): a robot whose axes are parallel
/// at the nominal is never exactly parallel, and the directions that become determined away
/// from the special geometry are estimated. Every step lies in the span of the `rank` leading
/// right singular vectors (nothing moves along the null directions), damped toward the nominal
/// by `ridge`. Parameters, σ and null directions are in the nominal's frames
/// ([`AxisFrame::aligned`]). Pairs with zero nominal distance (repeated poses) are not fitted.
pub fn identify(
    nominal: &Robot,
    data: &[Measurement],
    opts: &IdentifyOptions,
) -> Result<Identification, IdentifyError> {
    identify_from(nominal, nominal, data, opts)
}

/// [`identify`] starting the iteration at `start` (a robot of the same joints, e.g. the
/// solution of a neighbouring problem) instead of at the nominal; the parametrization, the
/// Tikhonov term and the reported values stay relative to `nominal`.
pub fn identify_from(
    nominal: &Robot,
    start: &Robot,
    data: &[Measurement],
    opts: &IdentifyOptions,
) -> Result<Identification, IdentifyError> {
    identify_impl(nominal, start, data, opts, true)
}

/// The iteration of [`identify_from`] alone: the identified robot, without the final spectrum,
/// covariance and null-space words (for the many fits of a cross-validation).
pub(crate) fn fit_robot(
    nominal: &Robot,
    start: &Robot,
    data: &[Measurement],
    opts: &IdentifyOptions,
) -> Result<Robot, IdentifyError> {
    Ok(identify_impl(nominal, start, data, opts, false)?.robot)
}

/// [`identify_from`] of marker positions, each frame's rigid transform identified with the robot
/// (docs/model.md section 7): the robot keeps its base closest to the nominal, and
/// [`Identification::frames`] says where each frame has it. Residuals are per coordinate (three
/// a position); the iteration statistics are of each position's 3-D error.
pub fn identify_positions(
    nominal: &Robot,
    start: &Robot,
    data: &[Position],
    opts: &IdentifyOptions,
) -> Result<Identification, IdentifyError> {
    let obs = positions::Positions::new(nominal, data)?;
    let problem = Problem::of(nominal, Box::new(obs), opts);
    let iterated = problem.iterate(start)?;
    Ok(problem.analyse(iterated))
}

/// [`identify_positions`] without the final analysis (cross-validation fits).
pub(crate) fn fit_robot_positions(
    nominal: &Robot,
    start: &Robot,
    data: &[Position],
    opts: &IdentifyOptions,
) -> Result<Robot, IdentifyError> {
    let obs = positions::Positions::new(nominal, data)?;
    let problem = Problem::of(nominal, Box::new(obs), opts);
    let iterated = problem.iterate(start)?;
    Ok(problem.robot_only(iterated).robot)
}

fn identify_impl(
    nominal: &Robot,
    start: &Robot,
    data: &[Measurement],
    opts: &IdentifyOptions,
    analyse: bool,
) -> Result<Identification, IdentifyError> {
    let problem = Problem::new(nominal, data, opts)?;
    let iterated = problem.iterate(start)?;
    Ok(if analyse {
        problem.analyse(iterated)
    } else {
        problem.robot_only(iterated)
    })
}
