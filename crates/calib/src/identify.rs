//! Iterative identification: Gauss–Newton with Levenberg–Marquardt damping on the distance-error
//! model of eq. (21), steps restricted to the identifiable subspace, exact adjoint update (eq. 6).

use nalgebra::{DMatrix, DVector};
use serde::Serialize;

use crate::identifiability::{describe_null_space, Spectrum};
use crate::model::{self, AxisFrame, DistanceModel, ParamKind, PER_JOINT};
use crate::robot::Robot;

/// One measured distance between the marker centres at two configurations.
#[derive(Clone, Debug, PartialEq)]
pub struct Measurement {
    /// joint angles, rad
    pub theta_a: Vec<f64>,
    pub theta_b: Vec<f64>,
    /// measured distance, mm
    pub distance: f64,
    /// standard deviation of the distance, mm (weight 1/σ²); `None` = unit weight
    pub sigma: Option<f64>,
}

#[derive(Clone, Debug)]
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
    /// use this rank instead of the threshold rule
    pub fixed_rank: Option<usize>,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        IdentifyOptions {
            max_iterations: 30,
            tolerance: 1e-8,
            huber: None,
            initial_lambda: 1e-9,
            fixed_rank: None,
        }
    }
}

/// Distance errors after one iteration (0 = nominal).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IterationStats {
    pub iteration: usize,
    /// max, mean and RMS of |measured − predicted| over the data, mm
    pub max: f64,
    pub mean: f64,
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
pub struct Identification {
    /// the identified robot (nominal names and limits; each point is the point of the identified
    /// axis nearest the nominal point)
    pub robot: Robot,
    pub parameters: usize,
    pub rank: usize,
    /// singular values of the scaled, weighted Jacobian at the solution, descending
    pub singular_values: Vec<f64>,
    /// rank threshold used
    pub threshold: f64,
    pub iterations: Vec<IterationStats>,
    pub estimates: Vec<ParameterEstimate>,
    pub null_directions: Vec<String>,
    pub converged: bool,
    /// measured − predicted by the identified robot, per measurement, mm
    pub residuals: Vec<f64>,
    /// parameter covariance inside the identifiable subspace, natural units (mm, rad), in the
    /// parametrization at the identified robot (its axes' frames): the variance of any
    /// prediction `f` is `∇fᵀ C ∇f` with `∇f` from [`model::DistanceModel`] of `robot`
    pub covariance: DMatrix<f64>,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    #[error("no measurements")]
    NoData,
    #[error(
        "measurement {index}: {which} has {found} joint angles, the robot has {expected} joints"
    )]
    JointCount {
        index: usize,
        which: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("measurement {index}: {field} is not a finite number")]
    NotFinite { index: usize, field: &'static str },
    #[error("measurement {index}: sigma must be positive (got {sigma})")]
    BadSigma { index: usize, sigma: f64 },
    #[error("measurement {index}: both configurations put the marker at the same place in the nominal model; the pair carries no information")]
    ZeroDistance { index: usize },
    #[error("the identification diverged (non-finite residuals)")]
    Diverged,
}

/// Distance between the marker centres at `a` and `b` (mm), exact FK (eq. 3).
pub fn predicted_distance(robot: &Robot, a: &[f64], b: &[f64]) -> f64 {
    model::exact_distance(robot, a, b)
}

fn validate(nominal: &Robot, data: &[Measurement]) -> Result<(), IdentifyError> {
    if data.is_empty() {
        return Err(IdentifyError::NoData);
    }
    let n = nominal.dof();
    let m = DistanceModel::new(nominal);
    for (index, d) in data.iter().enumerate() {
        for (which, t) in [("theta_a", &d.theta_a), ("theta_b", &d.theta_b)] {
            if t.len() != n {
                return Err(IdentifyError::JointCount {
                    index,
                    which,
                    expected: n,
                    found: t.len(),
                });
            }
            if t.iter().any(|x| !x.is_finite()) {
                return Err(IdentifyError::NotFinite {
                    index,
                    field: which,
                });
            }
        }
        if !d.distance.is_finite() {
            return Err(IdentifyError::NotFinite {
                index,
                field: "distance",
            });
        }
        if let Some(s) = d.sigma {
            if !(s > 0.0 && s.is_finite()) {
                return Err(IdentifyError::BadSigma { index, sigma: s });
            }
        }
        if (m.tool_point(&d.theta_a) - m.tool_point(&d.theta_b)).norm() < 1e-9 {
            return Err(IdentifyError::ZeroDistance { index });
        }
    }
    Ok(())
}

/// `(sin θ, cos θ)` of both configurations of every measurement, computed once: measurement `r`
/// uses `sc[2 r n .. (2 r + 1) n]` (a) and `sc[(2 r + 1) n .. (2 r + 2) n]` (b).
fn cache_sin_cos(data: &[Measurement], n: usize) -> Vec<(f64, f64)> {
    let mut sc = Vec::with_capacity(2 * n * data.len());
    for d in data {
        sc.extend(d.theta_a.iter().map(|t| t.sin_cos()));
        sc.extend(d.theta_b.iter().map(|t| t.sin_cos()));
    }
    sc
}

fn residuals(robot: &Robot, data: &[Measurement], sc: &[(f64, f64)], out: &mut [f64]) {
    let m = DistanceModel::new(robot);
    let n = robot.dof();
    for (r, (o, d)) in out.iter_mut().zip(data).enumerate() {
        let base = 2 * r * n;
        *o = d.distance - m.distance_sc(&sc[base..base + n], &sc[base + n..base + 2 * n]);
    }
}

fn stats(iteration: usize, r: &[f64], step_norm: f64, lambda: f64) -> IterationStats {
    let n = r.len() as f64;
    let max = r.iter().fold(0.0f64, |s, x| s.max(x.abs()));
    let mean = r.iter().map(|x| x.abs()).sum::<f64>() / n;
    let rms = (r.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
    IterationStats {
        iteration,
        max,
        mean,
        rms,
        step_norm,
        lambda,
    }
}

/// Huber objective and IRLS row scales for residuals `r` with base weights `bw` (1/σ).
fn objective(r: &[f64], bw: &[f64], huber: Option<f64>, row_scale: Option<&mut [f64]>) -> f64 {
    let mut f = 0.0;
    let mut rs = row_scale;
    for (i, (&ri, &wi)) in r.iter().zip(bw).enumerate() {
        let e = ri * wi;
        let (rho, omega) = match huber {
            Some(k) if e.abs() > k => (2.0 * k * e.abs() - k * k, k / e.abs()),
            _ => (e * e, 1.0),
        };
        f += rho;
        if let Some(s) = rs.as_deref_mut() {
            s[i] = wi * omega.sqrt();
        }
    }
    f
}

/// Jacobian rows scaled by `row_scale`, columns by `col_scale`.
fn weighted_jacobian(
    robot: &Robot,
    sc: &[(f64, f64)],
    col_scale: &[f64],
    row_scale: &[f64],
    row: &mut Vec<f64>,
) -> DMatrix<f64> {
    let mut dm = DistanceModel::new(robot);
    let n = robot.dof();
    let p = dm.n_params();
    let m = row_scale.len();
    row.resize(p, 0.0);
    let mut jac = DMatrix::zeros(m, p);
    for (r, &w) in row_scale.iter().enumerate() {
        let base = 2 * r * n;
        dm.distance_and_row_sc(&sc[base..base + n], &sc[base + n..base + 2 * n], row);
        for c in 0..p {
            jac[(r, c)] = row[c] * col_scale[c] * w;
        }
    }
    jac
}

/// Identify the robot's joint screws and marker point from measured distances, starting at
/// `nominal`. The rank (number of identifiable combinations) is fixed at the first iteration from
/// the Jacobian at the nominal ([`crate::identifiability::rank_threshold`]); every step lies in
/// the span of the `rank` leading right singular vectors (minimum norm: nothing moves along the
/// null directions, so they keep their nominal values).
pub fn identify(
    nominal: &Robot,
    data: &[Measurement],
    opts: &IdentifyOptions,
) -> Result<Identification, IdentifyError> {
    validate(nominal, data)?;
    let m = data.len();
    let p = model::n_params(nominal);
    let scales = model::column_scales(nominal);
    let base_w: Vec<f64> = data
        .iter()
        .map(|d| d.sigma.map_or(1.0, |s| 1.0 / s))
        .collect();
    let mut row_scale = vec![1.0; m];
    let mut row_buf = Vec::with_capacity(p);
    let sc = cache_sin_cos(data, nominal.dof());

    let mut current = nominal.clone();
    let mut r = vec![0.0; m];
    residuals(&current, data, &sc, &mut r);
    let mut iterations = vec![stats(0, &r, 0.0, 0.0)];
    let mut rank: Option<usize> = opts.fixed_rank.map(|k| k.min(p));
    let mut threshold = 0.0;
    let mut lambda = opts.initial_lambda;
    let mut converged = false;
    let mut cand_r = vec![0.0; m];
    let mut prev_v: Option<DMatrix<f64>> = None;

    for it in 1..=opts.max_iterations {
        let f0 = objective(&r, &base_w, opts.huber, Some(&mut row_scale));
        if !f0.is_finite() {
            return Err(IdentifyError::Diverged);
        }
        let jac = weighted_jacobian(&current, &sc, &scales, &row_scale, &mut row_buf);
        // SVD at the current estimate, warm-started from the previous iteration's V
        let spec = Spectrum::new_warm(jac, prev_v.as_ref());
        if threshold == 0.0 {
            let (k, tau) = spec.rank();
            threshold = tau;
            rank.get_or_insert(k);
        }
        let k = rank.unwrap();
        let rw = DVector::from_iterator(m, r.iter().zip(&row_scale).map(|(a, b)| a * b));
        let c = spec.left_coordinates(&rw);
        let s1sq = spec.sigma[0] * spec.sigma[0];
        let mut accepted = None;
        for _ in 0..16 {
            // minimum-norm LM step in the span of the k leading right singular vectors
            let mut step = DVector::zeros(p);
            for j in 0..k {
                let s = spec.sigma[j];
                step.axpy(s / (s * s + lambda * s1sq) * c[j], &spec.v.column(j), 1.0);
            }
            let natural: Vec<f64> = step.iter().zip(&scales).map(|(x, s)| x * s).collect();
            let cand = model::perturb(&current, &natural);
            residuals(&cand, data, &sc, &mut cand_r);
            let f1 = objective(&cand_r, &base_w, opts.huber, None);
            if f1.is_finite() && f1 <= f0 {
                accepted = Some((cand, step.norm(), lambda));
                lambda = (lambda / 10.0).max(1e-15);
                break;
            }
            lambda = (lambda * 10.0).max(1e-12);
        }
        let Some((cand, step_norm, used_lambda)) = accepted else {
            // no step lowers the objective: we are at its minimum to rounding
            converged = true;
            break;
        };
        current = cand;
        prev_v = Some(spec.v);
        std::mem::swap(&mut r, &mut cand_r);
        iterations.push(stats(it, &r, step_norm, used_lambda));
        if step_norm < opts.tolerance {
            converged = true;
            break;
        }
    }

    // final analysis at the solution
    objective(&r, &base_w, opts.huber, Some(&mut row_scale));
    let jac = weighted_jacobian(&current, &sc, &scales, &row_scale, &mut row_buf);
    let spec = Spectrum::new_warm(jac, prev_v.as_ref());
    if threshold == 0.0 {
        let (k, tau) = spec.rank();
        threshold = tau;
        rank.get_or_insert(k);
    }
    let k = rank.unwrap();
    let chi2: f64 = r
        .iter()
        .zip(&row_scale)
        .map(|(a, b)| (a * b) * (a * b))
        .sum();
    let s2 = if m > k {
        chi2 / (m - k) as f64
    } else {
        f64::NAN
    };
    // covariance in scaled coordinates: s² V_k Σ_k⁻² V_kᵀ, then natural units D C D
    let vk = spec.v.columns(0, k);
    let inv_s2 = DVector::from_iterator(k, (0..k).map(|j| 1.0 / (spec.sigma[j] * spec.sigma[j])));
    let mut cov = vk * DMatrix::from_diagonal(&inv_s2) * vk.transpose();
    for a in 0..p {
        for b in 0..p {
            cov[(a, b)] *= s2 * scales[a] * scales[b];
        }
    }
    let var: Vec<f64> = (0..p).map(|q| cov[(q, q)]).collect();
    let null = spec.null_basis(k);
    let names = model::parameter_names(nominal);
    let nominal_frames: Vec<AxisFrame> = nominal.joints.iter().map(AxisFrame::of).collect();
    let offsets: Vec<[f64; 4]> = nominal_frames
        .iter()
        .zip(&current.joints)
        .map(|(f, j)| model::axis_offset(f, j))
        .collect();
    let estimates = (0..p)
        .map(|q| {
            let (joint, kind) = ParamKind::of_index(q, nominal.dof());
            let value = match (joint, kind) {
                (Some(i), _) => offsets[i][q % PER_JOINT],
                (None, ParamKind::Tool(c)) => current.tool[c] - nominal.tool[c],
                _ => unreachable!(),
            };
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
    let null_directions = describe_null_space(&current, &null);

    // export: the identified axis through the point nearest the nominal point
    let mut robot = current.clone();
    for (j, nj) in robot.joints.iter_mut().zip(&nominal.joints) {
        j.point += j.axis * j.axis.dot(&(nj.point - j.point));
        j.name = nj.name.clone();
        j.limits = nj.limits;
    }
    robot.name = nominal.name.clone();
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
    })
}
