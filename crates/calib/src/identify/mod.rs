//! Iterative identification: Gauss–Newton with Levenberg–Marquardt damping on the distance-error
//! model of eq. (21), steps restricted to the identifiable subspace, exact adjoint update (eq. 6).

use nalgebra::{DMatrix, DVector};
use serde::Serialize;

use crate::identifiability::{describe_null_space_in, Spectrum};
use crate::model::{self, AxisFrame, ParamKind};
use crate::robot::Robot;

mod cost;
mod data;
pub use cost::deviation;
use cost::{objective, penalty, residuals, stats, weighted_jacobian};
pub use data::ZERO_DISTANCE;
use data::{validate, Configurations};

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

fn identify_impl(
    nominal: &Robot,
    start: &Robot,
    data: &[Measurement],
    opts: &IdentifyOptions,
    analyse: bool,
) -> Result<Identification, IdentifyError> {
    let informative = validate(nominal, data)?;
    let m = data.len();
    let p = model::n_params(nominal);
    let scales = model::column_scales(nominal);
    let reference: Vec<AxisFrame> = nominal.joints.iter().map(AxisFrame::of).collect();
    let ridge = opts.ridge.max(0.0);
    let base_w: Vec<f64> = data
        .iter()
        .zip(&informative)
        .map(|(d, &i)| {
            if i {
                d.sigma.map_or(1.0, |s| 1.0 / s)
            } else {
                0.0
            }
        })
        .collect();
    let mut row_scale = vec![1.0; m];
    let cfg = Configurations::of(data, nominal);

    let mut current = start.clone();
    let mut r = vec![0.0; m];
    residuals(&current, data, &cfg, &mut r);
    let mut iterations = vec![stats(0, &r, &informative, 0.0, 0.0)];
    // the objective's rounding level: residuals of exact data are a few ulps of the distances
    let floor: f64 = data
        .iter()
        .zip(&base_w)
        .map(|(d, w)| (8.0 * f64::EPSILON * d.distance * w).powi(2))
        .sum();
    let mut lambda = opts.initial_lambda;
    let mut converged = false;
    let mut candidate_r = vec![0.0; m];
    let mut prev_v: Option<DMatrix<f64>> = None;

    for it in 1..=opts.max_iterations {
        let (pen0, x) = penalty(nominal, &current, &scales, ridge);
        let f0 = objective(&r, &base_w, opts.huber, Some(&mut row_scale)) + pen0;
        if !f0.is_finite() {
            return Err(IdentifyError::Diverged);
        }
        let jac = weighted_jacobian(&current, &reference, &cfg, &scales, &row_scale);
        // SVD at the current estimate, warm-started from the previous iteration's V
        let spec = Spectrum::new_warm(jac, prev_v.as_ref());
        let k_rule = spec.rank().0;
        let k = opts.fixed_rank.map_or(k_rule, |f| f.min(p));
        let weighted_r = DVector::from_iterator(m, r.iter().zip(&row_scale).map(|(a, b)| a * b));
        let c = spec.left_coordinates(&weighted_r);
        // gradient of the objective along each kept direction (the Tikhonov term pulls toward 0)
        let g: Vec<f64> = (0..k)
            .map(|j| spec.sigma[j] * c[j] - ridge * spec.v.column(j).dot(&x))
            .collect();
        let s1sq = spec.sigma[0] * spec.sigma[0];
        // what a full Gauss–Newton step would gain: ~0 at a minimum (Jᵀr ⟂ the kept span)
        let gain: f64 = (0..k)
            .map(|j| g[j] * g[j] / (spec.sigma[j] * spec.sigma[j] + ridge).max(1e-300))
            .sum();
        // first-order optimality: the best step along the kept span gains nothing
        if gain <= GAIN_TOLERANCE * f0 + floor {
            converged = true;
            break;
        }
        let mut accepted = None;
        for _ in 0..16 {
            // minimum-norm LM step in the span of the k leading right singular vectors
            let mut step = DVector::zeros(p);
            for (j, gj) in g.iter().enumerate() {
                let s = spec.sigma[j];
                step.axpy(gj / (s * s + ridge + lambda * s1sq), &spec.v.column(j), 1.0);
            }
            let natural: Vec<f64> = step.iter().zip(&scales).map(|(x, s)| x * s).collect();
            let candidate = model::perturb_in(&current, &natural, Some(&reference));
            residuals(&candidate, data, &cfg, &mut candidate_r);
            let f1 = objective(&candidate_r, &base_w, opts.huber, None)
                + penalty(nominal, &candidate, &scales, ridge).0;
            if f1.is_finite() && f1 <= f0 {
                accepted = Some((candidate, step.norm(), lambda));
                lambda = (lambda / 10.0).max(1e-15);
                break;
            }
            lambda = (lambda * 10.0).max(1e-12);
        }
        let Some((candidate, step_norm, used_lambda)) = accepted else {
            // no step lowers the objective: a minimum to rounding only if the gradient says
            // so (a step that fails for another reason is not convergence)
            converged = gain <= 1e3 * GAIN_TOLERANCE * f0 + floor;
            break;
        };
        current = candidate;
        prev_v = Some(spec.v);
        std::mem::swap(&mut r, &mut candidate_r);
        iterations.push(stats(it, &r, &informative, step_norm, used_lambda));
        // a short step is convergence only when the damping did not make it short
        if step_norm < opts.tolerance && used_lambda <= 1e-6 {
            converged = true;
            break;
        }
    }

    if !analyse {
        return Ok(Identification {
            robot: exported(&current, nominal),
            parameters: p,
            rank: 0,
            singular_values: Vec::new(),
            threshold: 0.0,
            iterations,
            estimates: Vec::new(),
            null_directions: Vec::new(),
            converged,
            residuals: r,
            covariance: DMatrix::zeros(0, 0),
            reference,
        });
    }
    // final analysis at the solution
    objective(&r, &base_w, opts.huber, Some(&mut row_scale));
    let jac = weighted_jacobian(&current, &reference, &cfg, &scales, &row_scale);
    let spec = Spectrum::new_warm(jac, prev_v.as_ref());
    let (k_rule, threshold) = spec.rank();
    let k = opts.fixed_rank.map_or(k_rule, |f| f.min(p));
    let fitted = informative.iter().filter(|&&i| i).count();
    let chi2: f64 = r
        .iter()
        .zip(&row_scale)
        .map(|(a, b)| (a * b) * (a * b))
        .sum();
    let s2 = if fitted > k {
        chi2 / (fitted - k) as f64
    } else {
        f64::NAN
    };
    // covariance in scaled coordinates: s² V_k diag(s²/(s² + μ)²) V_kᵀ (the Tikhonov estimate's
    // sandwich with independent distances), then natural units D C D
    let vk = spec.v.columns(0, k);
    let gains = DVector::from_iterator(
        k,
        (0..k).map(|j| {
            let sj = spec.sigma[j] * spec.sigma[j];
            sj / ((sj + ridge) * (sj + ridge))
        }),
    );
    let mut cov = vk * DMatrix::from_diagonal(&gains) * vk.transpose();
    for a in 0..p {
        for b in 0..p {
            cov[(a, b)] *= s2 * scales[a] * scales[b];
        }
    }
    let var: Vec<f64> = (0..p).map(|q| cov[(q, q)]).collect();
    let null = spec.null_basis(k);
    let names = model::parameter_names(nominal);
    let values = deviation(nominal, &current);
    let estimates = (0..p)
        .map(|q| {
            let (joint, _) = ParamKind::of_index(q, nominal.dof());
            let value = values[q];
            let in_null = null.row(q).norm_squared();
            ParameterEstimate {
                joint,
                name: names[q].clone(),
                value,
                std: var[q].sqrt(),
                identifiable: in_null < 1e-6,
            }
        })
        .collect();
    // the null vectors are in the frames that follow the nominal's
    let null_directions = describe_null_space_in(&current, &reference, &null);

    let robot = exported(&current, nominal);
    Ok(Identification {
        robot,
        parameters: p,
        rank: k,
        singular_values: spec.sigma.iter().copied().collect(),
        threshold,
        iterations,
        estimates,
        null_directions,
        converged,
        residuals: r,
        covariance: cov,
        reference,
    })
}
