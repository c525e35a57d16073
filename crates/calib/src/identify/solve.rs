//! The iteration of [`identify`](super::identify) and its final analysis: the problem built once
//! (weights, scales, frames, the distinct configurations), Levenberg–Marquardt steps in the
//! identifiable subspace, then the spectrum, covariance, estimates and null space at the solution.
use nalgebra::{DMatrix, DVector};

use super::cost::{deviation, objective, penalty, stats};
use super::observed::{Distances, Observed};
use super::{
    exported, Identification, IdentifyError, IdentifyOptions, IterationStats, Measurement,
    ParameterEstimate, GAIN_TOLERANCE,
};
use crate::identifiability::{describe_null_space_in, Spectrum};
use crate::model::{self, AxisFrame, ParamKind};
use crate::robot::Robot;

/// What every iteration of one identification shares, built once.
pub(super) struct Problem<'a> {
    nominal: &'a Robot,
    /// the rows fitted (distances or positions) and their weights
    obs: Box<dyn Observed + 'a>,
    opts: &'a IdentifyOptions,
    /// number of parameters
    p: usize,
    /// column scales: scaled coordinates are natural ones divided by these
    scales: Vec<f64>,
    /// the nominal's axis frames, in which every parameter is expressed
    reference: Vec<AxisFrame>,
    /// Tikhonov weight μ
    ridge: f64,
}

/// Where the iteration stopped.
pub(super) struct Iterated {
    current: Robot,
    r: Vec<f64>,
    row_scale: Vec<f64>,
    iterations: Vec<IterationStats>,
    converged: bool,
    prev_v: Option<DMatrix<f64>>,
}

impl<'a> Problem<'a> {
    /// The problem of distance measurements.
    pub(super) fn new(
        nominal: &'a Robot,
        data: &'a [Measurement],
        opts: &'a IdentifyOptions,
    ) -> Result<Problem<'a>, IdentifyError> {
        Ok(Problem::of(
            nominal,
            Box::new(Distances::new(nominal, data)?),
            opts,
        ))
    }

    /// The problem of any rows.
    pub(super) fn of(
        nominal: &'a Robot,
        obs: Box<dyn Observed + 'a>,
        opts: &'a IdentifyOptions,
    ) -> Problem<'a> {
        Problem {
            nominal,
            obs,
            opts,
            p: model::n_params(nominal),
            scales: model::column_scales(nominal),
            reference: nominal.joints.iter().map(AxisFrame::of).collect(),
            ridge: opts.ridge.max(0.0),
        }
    }

    fn objective(&self, r: &[f64], row_scale: Option<&mut [f64]>) -> f64 {
        objective(
            r,
            self.obs.base_weights(),
            self.opts.huber,
            self.obs.group(),
            row_scale,
        )
    }

    /// The weighted, scaled Jacobian of eq. (21) at `current`.
    fn jacobian(&self, current: &Robot, row_scale: &[f64]) -> DMatrix<f64> {
        self.obs
            .jacobian(current, &self.reference, &self.scales, row_scale)
    }

    /// The rank used: the rule's, or `fixed_rank` (at most the parameter count).
    fn kept(&self, k_rule: usize) -> usize {
        self.opts.fixed_rank.map_or(k_rule, |f| f.min(self.p))
    }

    /// Gauss–Newton / Levenberg–Marquardt from `start` until first-order optimality, a short
    /// undamped step, no step that lowers the objective, or `max_iterations`.
    pub(super) fn iterate(&self, start: &Robot) -> Result<Iterated, IdentifyError> {
        let m = self.obs.base_weights().len();
        let mut row_scale = vec![1.0; m];
        let mut current = start.clone();
        let mut r = vec![0.0; m];
        self.obs.residuals(&current, &mut r);
        let group = self.obs.group();
        let used = self.obs.informative();
        let mut iterations = vec![stats(0, &r, used, group, 0.0, 0.0)];
        let mut lambda = self.opts.initial_lambda;
        let mut converged = false;
        let mut candidate_r = vec![0.0; m];
        let mut prev_v: Option<DMatrix<f64>> = None;

        for it in 1..=self.opts.max_iterations {
            let (pen0, x) = penalty(self.nominal, &current, &self.scales, self.ridge);
            let f0 = self.objective(&r, Some(&mut row_scale)) + pen0;
            if !f0.is_finite() {
                return Err(IdentifyError::Diverged);
            }
            let jac = self.jacobian(&current, &row_scale);
            // SVD at the current estimate, warm-started from the previous iteration's V
            let spec = Spectrum::new_warm(jac, prev_v.as_ref());
            let (g, gain) = self.gradient(&spec, &r, &row_scale, &x);
            // first-order optimality: the best step along the kept span gains nothing
            if gain <= GAIN_TOLERANCE * f0 + self.obs.floor() {
                converged = true;
                break;
            }
            let Some((candidate, step_norm, used_lambda)) =
                self.damped_step(&current, &spec, &g, f0, &mut lambda, &mut candidate_r)
            else {
                // no step lowers the objective: a minimum to rounding only if the gradient says
                // so (a step that fails for another reason is not convergence)
                converged = gain <= 1e3 * GAIN_TOLERANCE * f0 + self.obs.floor();
                break;
            };
            current = candidate;
            prev_v = Some(spec.v);
            std::mem::swap(&mut r, &mut candidate_r);
            iterations.push(stats(it, &r, used, group, step_norm, used_lambda));
            // a short step is convergence only when the damping did not make it short
            if step_norm < self.opts.tolerance && used_lambda <= 1e-6 {
                converged = true;
                break;
            }
        }
        Ok(Iterated {
            current,
            r,
            row_scale,
            iterations,
            converged,
            prev_v,
        })
    }

    /// The gradient of the objective along each kept direction (the Tikhonov term pulls toward
    /// 0), and what a full Gauss–Newton step would gain: ~0 at a minimum (Jᵀr ⟂ the kept span).
    fn gradient(
        &self,
        spec: &Spectrum,
        r: &[f64],
        row_scale: &[f64],
        x: &DVector<f64>,
    ) -> (Vec<f64>, f64) {
        let k = self.kept(spec.rank().0);
        let weighted_r =
            DVector::from_iterator(r.len(), r.iter().zip(row_scale).map(|(a, b)| a * b));
        let c = spec.left_coordinates(&weighted_r);
        let g: Vec<f64> = (0..k)
            .map(|j| spec.sigma[j] * c[j] - self.ridge * spec.v.column(j).dot(x))
            .collect();
        let gain: f64 = (0..k)
            .map(|j| g[j] * g[j] / (spec.sigma[j] * spec.sigma[j] + self.ridge).max(1e-300))
            .sum();
        (g, gain)
    }

    /// A Levenberg–Marquardt step from `current`: the minimum-norm step in the span of the kept
    /// right singular vectors, its damping raised tenfold until the objective does not rise (at
    /// most 16 tries) and lowered tenfold after a success. The robot it reaches, the step's
    /// length and the damping used; `None` when no try lowered the objective.
    fn damped_step(
        &self,
        current: &Robot,
        spec: &Spectrum,
        g: &[f64],
        f0: f64,
        lambda: &mut f64,
        candidate_r: &mut [f64],
    ) -> Option<(Robot, f64, f64)> {
        let s1sq = spec.sigma[0] * spec.sigma[0];
        for _ in 0..16 {
            let mut step = DVector::zeros(self.p);
            for (j, gj) in g.iter().enumerate() {
                let s = spec.sigma[j];
                step.axpy(
                    gj / (s * s + self.ridge + *lambda * s1sq),
                    &spec.v.column(j),
                    1.0,
                );
            }
            let natural: Vec<f64> = step.iter().zip(&self.scales).map(|(x, s)| x * s).collect();
            let candidate = model::perturb_in(current, &natural, Some(&self.reference));
            self.obs.residuals(&candidate, candidate_r);
            let f1 = self.objective(candidate_r, None)
                + penalty(self.nominal, &candidate, &self.scales, self.ridge).0;
            if f1.is_finite() && f1 <= f0 {
                let used = *lambda;
                *lambda = (*lambda / 10.0).max(1e-15);
                return Some((candidate, step.norm(), used));
            }
            *lambda = (*lambda * 10.0).max(1e-12);
        }
        None
    }

    /// The identified robot alone (no spectrum, covariance or null space).
    pub(super) fn robot_only(self, it: Iterated) -> Identification {
        Identification {
            robot: exported(&it.current, self.nominal),
            parameters: self.p,
            rank: 0,
            singular_values: Vec::new(),
            threshold: 0.0,
            iterations: it.iterations,
            estimates: Vec::new(),
            null_directions: Vec::new(),
            converged: it.converged,
            frames: self.obs.frames(&it.current),
            residuals: it.r,
            covariance: DMatrix::zeros(0, 0),
            reference: self.reference,
        }
    }

    /// The final analysis at the solution: the spectrum and rank, the covariance, each
    /// parameter's estimate and the null space in words.
    pub(super) fn analyse(self, it: Iterated) -> Identification {
        let Iterated {
            current,
            r,
            mut row_scale,
            iterations,
            converged,
            prev_v,
        } = it;
        self.objective(&r, Some(&mut row_scale));
        let jac = self.jacobian(&current, &row_scale);
        let spec = Spectrum::new_warm(jac, prev_v.as_ref());
        let (k_rule, threshold) = spec.rank();
        let k = self.kept(k_rule);
        let covariance = self.covariance(&spec, k, &r, &row_scale);
        let null = spec.null_basis(k);
        let estimates = self.estimates(&current, &covariance, &null);
        // the null vectors are in the frames that follow the nominal's
        let null_directions = describe_null_space_in(&current, &self.reference, &null);
        Identification {
            frames: self.obs.frames(&current),
            robot: exported(&current, self.nominal),
            parameters: self.p,
            rank: k,
            singular_values: spec.sigma.iter().copied().collect(),
            threshold,
            iterations,
            estimates,
            null_directions,
            converged,
            residuals: r,
            covariance,
            reference: self.reference,
        }
    }

    /// The covariance in natural units: `s² V_k diag(s²/(s² + μ)²) V_kᵀ` in scaled coordinates
    /// (the Tikhonov estimate's sandwich with independent distances), then `D C D`.
    fn covariance(&self, spec: &Spectrum, k: usize, r: &[f64], row_scale: &[f64]) -> DMatrix<f64> {
        // (less the parameters profiled out: a position frame's 6)
        let fitted = (self.obs.informative().iter().filter(|&&i| i).count())
            .saturating_sub(self.obs.weights().profiled);
        let chi2: f64 = r
            .iter()
            .zip(row_scale)
            .map(|(a, b)| (a * b) * (a * b))
            .sum();
        let s2 = if fitted > k {
            chi2 / (fitted - k) as f64
        } else {
            f64::NAN
        };
        let vk = spec.v.columns(0, k);
        let gains = DVector::from_iterator(
            k,
            (0..k).map(|j| {
                let sj = spec.sigma[j] * spec.sigma[j];
                sj / ((sj + self.ridge) * (sj + self.ridge))
            }),
        );
        let mut cov = vk * DMatrix::from_diagonal(&gains) * vk.transpose();
        for a in 0..self.p {
            for b in 0..self.p {
                cov[(a, b)] *= s2 * self.scales[a] * self.scales[b];
            }
        }
        cov
    }

    /// Each parameter's deviation from the nominal, its σ, and whether it is identifiable (no
    /// component in the null space).
    fn estimates(
        &self,
        current: &Robot,
        cov: &DMatrix<f64>,
        null: &DMatrix<f64>,
    ) -> Vec<ParameterEstimate> {
        let names = model::parameter_names(self.nominal);
        let values = deviation(self.nominal, current);
        (0..self.p)
            .map(|q| {
                let (joint, _) = ParamKind::of_index(q, self.nominal.dof());
                ParameterEstimate {
                    joint,
                    name: names[q].clone(),
                    value: values[q],
                    std: cov[(q, q)].sqrt(),
                    identifiable: null.row(q).norm_squared() < 1e-6,
                }
            })
            .collect()
    }
}
