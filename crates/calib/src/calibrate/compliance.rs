//! The compliance family: the geometry of the chosen candidate and, on each loaded joint, a
//! compliance `c_j` that deflects it by `Δθ_j = c_j τ_j(θ)` under the gravity torque `τ_j` of the
//! nominal robot's bodies ([`crate::gravity`]). Fitted by variable projection: for given `c`
//! the geometry is the ordinary fit on the deflected joint values, and `c` is the Gauss–Newton
//! solution of the residuals that fit leaves (their Jacobian by forward differences, each a
//! warm-started geometric fit); cross-validated on the geometric candidates' own folds and
//! left-out pairs, and chosen only when it beats both the chosen geometry and the nominal by
//! [`NOMINAL_MARGIN_SE`] standard errors (docs/model.md section 8).
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::cv::{paired_se, ridge_of, CrossValidation, NOMINAL_MARGIN_SE};
use super::train::TrainData;
use super::{Problem, ScanCentre};
use crate::gravity::{deflect, loaded_joints, GravityModel};
use crate::identify::IdentifyError;
use crate::robot::Robot;

/// Gauss–Newton iterations of the compliances at most (the residuals are nearly linear in them).
const MAX_OUTER: usize = 6;
/// The deflection (rad, RMS over the scans) of each coefficient's difference step.
const STEP_RAD: f64 = 1e-4;

/// The gravity torques of every scan and the joints they load.
pub(super) struct Loads {
    /// per scan: the torque on each joint (N·m; N for a prismatic joint)
    pub(super) torques: Vec<Vec<f64>>,
    /// the loaded joints (the torque varies over the scans), one coefficient each
    pub(super) joints: Vec<usize>,
    /// each coefficient's difference step
    step: Vec<f64>,
    /// each loaded joint's torque RMS over the scans
    pub(super) torque_rms: Vec<f64>,
}

impl Loads {
    /// The loads of `scans` under `gravity` on `nominal`; `None` when no joint is loaded.
    pub(super) fn new(
        nominal: &Robot,
        scans: &[ScanCentre],
        gravity: Option<&GravityModel>,
    ) -> Option<Loads> {
        let gravity = gravity?;
        let torques: Vec<Vec<f64>> = scans
            .iter()
            .map(|s| gravity.torques(nominal, &s.theta))
            .collect();
        let joints = loaded_joints(&torques);
        if joints.is_empty() {
            return None;
        }
        let torque_rms: Vec<f64> = joints
            .iter()
            .map(|&j| {
                (torques.iter().map(|t| t[j] * t[j]).sum::<f64>() / torques.len() as f64).sqrt()
            })
            .collect();
        let step = torque_rms.iter().map(|t| STEP_RAD / t).collect();
        Some(Loads {
            torques,
            joints,
            step,
            torque_rms,
        })
    }

    /// The scans with their joint values deflected by the compliances `c`.
    pub(super) fn deflected(&self, scans: &[ScanCentre], c: &[f64]) -> Vec<ScanCentre> {
        scans
            .iter()
            .zip(&self.torques)
            .map(|(s, t)| ScanCentre {
                theta: deflect(&s.theta, t, &self.joints, c),
                ..s.clone()
            })
            .collect()
    }

    /// Scan `i`'s joint values deflected by `c`.
    pub(super) fn theta(&self, scans: &[ScanCentre], i: usize, c: &[f64]) -> Vec<f64> {
        deflect(&scans[i].theta, &self.torques[i], &self.joints, c)
    }
}

/// A fit of the family: the geometry, the compliances, and (for the σ) the weighted residuals'
/// Jacobian with respect to the compliances, with the data it was fitted on.
pub(super) struct FamilyFit {
    pub(super) robot: Robot,
    pub(super) c: Vec<f64>,
    jac: DMatrix<f64>,
    data: TrainData,
}

/// `pb` with its scans replaced by `scans` (the same pairs, points and options).
pub(super) fn with_scans<'a>(pb: &Problem<'a>, scans: &'a [ScanCentre]) -> Problem<'a> {
    Problem {
        nominal: pb.nominal,
        scans,
        opts: pb.opts,
        pairs: pb.pairs.clone(),
        points: pb.points.clone(),
        floor: pb.floor,
        scales: pb.scales.clone(),
        progress: pb.progress,
    }
}

/// The weighted residuals `(measured − predicted)/σ` of `data` at `robot` (positions: after each
/// frame's weighted rigid fit, three rows a scan).
fn weighted_residuals(nominal: &Robot, data: &TrainData, robot: &Robot) -> Vec<f64> {
    match data {
        TrainData::Distances { data, .. } => data
            .iter()
            .map(|m| {
                let d = (robot.marker_at(&m.theta_b, m.marker)
                    - robot.marker_at(&m.theta_a, m.marker))
                .norm();
                (m.distance - d) / m.sigma.unwrap_or(1.0)
            })
            .collect(),
        TrainData::Positions { data, .. } => {
            // the identification's own residuals (each frame's weighted rigid fit), weighted
            let mut out = vec![0.0; 3 * data.len()];
            match crate::identify::positions::Positions::new(nominal, data) {
                Ok(p) => p.residuals_at(robot, &mut out),
                Err(_) => return vec![f64::INFINITY; 3 * data.len()],
            }
            for (r, p) in out.chunks_mut(3).zip(data) {
                r.iter_mut().for_each(|x| *x /= p.sigma.unwrap_or(1.0));
            }
            out
        }
    }
}

/// The geometric fit (Tikhonov weight `ridge`, from `start`) on the kept scans of `fold`
/// deflected by `c`, and its weighted residuals.
fn inner(
    pb: &Problem,
    loads: &Loads,
    fold: Option<(&[Option<usize>], usize)>,
    s2: f64,
    ridge: f64,
    c: &[f64],
    start: &Robot,
) -> Result<(Robot, Vec<f64>, TrainData), IdentifyError> {
    let scans = loads.deflected(pb.scans, c);
    let pbd = with_scans(pb, &scans);
    let data = pbd.train(fold, s2);
    if data.is_empty() {
        return Err(IdentifyError::NoData);
    }
    let mut o = pb.opts.identify.clone();
    o.ridge = ridge;
    let robot = data.fit(pb.nominal, start, &o)?;
    let r = weighted_residuals(pb.nominal, &data, &robot);
    Ok((robot, r, data))
}

/// The pseudo-inverse solution `x` of `J x ≈ b` through the eigen-decomposition of `JᵀJ`
/// (small: one column per coefficient), directions below `1e-10` of the largest left at 0.
fn least_squares(jac: &DMatrix<f64>, b: &DVector<f64>) -> DVector<f64> {
    pseudo_inverse_normal(jac) * (jac.transpose() * b)
}

/// `(JᵀJ)⁺`, directions below `1e-10` of the largest eigenvalue dropped.
fn pseudo_inverse_normal(jac: &DMatrix<f64>) -> DMatrix<f64> {
    let eig = nalgebra::SymmetricEigen::new(jac.transpose() * jac);
    let top = eig.eigenvalues.iter().copied().fold(0.0, f64::max);
    let k = jac.ncols();
    let mut inv = DMatrix::zeros(k, k);
    for (i, &l) in eig.eigenvalues.iter().enumerate() {
        if l > 1e-10 * top && l > 0.0 {
            let v = eig.eigenvectors.column(i);
            inv += v * v.transpose() / l;
        }
    }
    inv
}

/// The family fitted on the kept scans of `fold` from the geometry `start` and the compliances
/// `c0`: the compliances by
/// Gauss–Newton on the residuals the geometric fit leaves (variable projection), each step
/// halved until the residuals fall.
pub(super) fn fit_family(
    pb: &Problem,
    loads: &Loads,
    fold: Option<(&[Option<usize>], usize)>,
    s2: f64,
    ridge: f64,
    start: &Robot,
    c0: &[f64],
) -> Result<FamilyFit, IdentifyError> {
    let k = loads.joints.len();
    let mut c = c0.to_vec();
    let (mut robot, mut r, mut data) = inner(pb, loads, fold, s2, ridge, &c, start)?;
    let ss = |r: &[f64]| r.iter().map(|x| x * x).sum::<f64>();
    let jacobian = |c: &[f64], robot: &Robot, r: &[f64]| -> Result<DMatrix<f64>, IdentifyError> {
        let mut jac = DMatrix::zeros(r.len(), k);
        for j in 0..k {
            let mut cj = c.to_vec();
            cj[j] += loads.step[j];
            let (_, rj, _) = inner(pb, loads, fold, s2, ridge, &cj, robot)?;
            for (row, (a, b)) in rj.iter().zip(r).enumerate() {
                jac[(row, j)] = (a - b) / loads.step[j];
            }
        }
        Ok(jac)
    };
    let mut jac = jacobian(&c, &robot, &r)?;
    for _ in 0..MAX_OUTER {
        let step = least_squares(&jac, &(-DVector::from_column_slice(&r)));
        let predicted_gain = (&jac * &step).norm_squared();
        if predicted_gain <= 1e-10 * ss(&r).max(1e-300) {
            break;
        }
        let mut accepted = false;
        let mut scale = 1.0;
        for _ in 0..5 {
            let cn: Vec<f64> = c
                .iter()
                .zip(step.iter())
                .map(|(a, d)| a + scale * d)
                .collect();
            let (rn_robot, rn, dn) = inner(pb, loads, fold, s2, ridge, &cn, &robot)?;
            if ss(&rn) < ss(&r) {
                (c, robot, r, data) = (cn, rn_robot, rn, dn);
                accepted = true;
                break;
            }
            scale *= 0.5;
        }
        if !accepted {
            break;
        }
        jac = jacobian(&c, &robot, &r)?;
        // converged when the step gained a negligible share of the residuals
        if predicted_gain <= 1e-8 * ss(&r).max(1e-300) {
            break;
        }
    }
    Ok(FamilyFit {
        robot,
        c,
        jac,
        data,
    })
}

impl FamilyFit {
    /// The compliances' covariance (sandwich): `K = (JᵀJ)⁺ Jᵀ` of the profiled residuals, each
    /// row's sensitivity to its scans' centres (a distance: `±u/σ`; a position: `I/σ`), each
    /// scan's centre of covariance `C_i + s² I`.
    pub(super) fn covariance(&self, scans: &[ScanCentre], s2: f64) -> DMatrix<f64> {
        let k = self.c.len();
        let kmat = pseudo_inverse_normal(&self.jac) * self.jac.transpose(); // k × rows
                                                                            // per scan: k × 3 sensitivity
        let mut per_scan: Vec<DMatrix<f64>> = vec![DMatrix::zeros(k, 3); scans.len()];
        match &self.data {
            TrainData::Distances { pairs, data } => {
                for (row, (&(a, b), m)) in pairs.iter().zip(data).enumerate() {
                    let d = scans[b].centre - scans[a].centre;
                    let n = d.norm();
                    if n == 0.0 {
                        continue;
                    }
                    let u = d / (n * m.sigma.unwrap_or(1.0));
                    for q in 0..k {
                        for x in 0..3 {
                            per_scan[b][(q, x)] += kmat[(q, row)] * u[x];
                            per_scan[a][(q, x)] -= kmat[(q, row)] * u[x];
                        }
                    }
                }
            }
            TrainData::Positions { scans: kept, data } => {
                for (i, (&s, p)) in kept.iter().zip(data).enumerate() {
                    let w = 1.0 / p.sigma.unwrap_or(1.0);
                    for q in 0..k {
                        for x in 0..3 {
                            per_scan[s][(q, x)] += kmat[(q, 3 * i + x)] * w;
                        }
                    }
                }
            }
        }
        let mut cov = DMatrix::zeros(k, k);
        for (hs, s) in per_scan.iter().zip(scans) {
            let sigma = nalgebra::DMatrix::from_fn(3, 3, |a, b| {
                s.covariance[(a, b)] + if a == b { s2 } else { 0.0 }
            });
            cov += hs * sigma * hs.transpose();
        }
        cov
    }
}

/// The family's cross-validation: its Tikhonov candidates (the geometric choice's and every
/// weaker one of the grid: compliance explains what shrinkage held back), and per candidate
/// and scored fold the sum of squared left-out errors and each left-out pair's predicted
/// distance (in the fold's test order); the scored folds.
pub(super) struct FamilyCv {
    pub(super) taus: Vec<f64>,
    pub(super) folds: Vec<usize>,
    /// per candidate, per scored fold
    pub(super) fold_ss: Vec<Vec<f64>>,
    /// per candidate, per scored fold
    pub(super) predicted: Vec<Vec<Vec<f64>>>,
    /// per candidate, per scored fold: the fitted geometry
    pub(super) robots: Vec<Vec<Robot>>,
}

/// The family cross-validated on the geometric candidates' folds and left-out pairs: on each
/// scored fold, every candidate from the weakest shrinkage found useful for the geometry
/// (`best`) down to none, each fitted from the previous one (the first from that fold's chosen
/// geometric fit); `None` when some fold cannot be fitted.
pub(super) fn cross_validate(
    pb: &Problem,
    loads: &Loads,
    cv: &CrossValidation,
    best: usize,
    s2: f64,
) -> Option<FamilyCv> {
    let taus: Vec<f64> = cv
        .taus
        .iter()
        .copied()
        .filter(|&t| t >= cv.taus[best])
        .collect();
    let scored: Vec<usize> = (0..cv.folds)
        .filter(|&f| cv.fold_fits[f].iter().any(|r| r.is_some()) && !cv.fold_tests[f].is_empty())
        .collect();
    type PerTau = Vec<(f64, Vec<f64>, Robot)>;
    let per_fold: Vec<Option<PerTau>> = scored
        .par_iter()
        .map(|&f| {
            let mut start = cv.fold_fits[f][best].as_ref().unwrap_or(pb.nominal).clone();
            let mut c = vec![0.0; loads.joints.len()];
            let mut out = Vec::with_capacity(taus.len());
            for &tau in &taus {
                let fit = fit_family(
                    pb,
                    loads,
                    Some((&cv.fold_of, f)),
                    s2,
                    ridge_of(tau),
                    &start,
                    &c,
                );
                let fit = fit.ok()?;
                let mut ss = 0.0;
                let mut predicted = Vec::with_capacity(cv.fold_tests[f].len());
                for &(a, b) in &cv.fold_tests[f] {
                    let m = pb.scans[a].marker;
                    let measured = (pb.scans[b].centre - pb.scans[a].centre).norm();
                    let pa = fit.robot.marker_at(&loads.theta(pb.scans, a, &fit.c), m);
                    let pbp = fit.robot.marker_at(&loads.theta(pb.scans, b, &fit.c), m);
                    let d = (pbp - pa).norm();
                    ss += (measured - d).powi(2);
                    predicted.push(d);
                }
                out.push((ss, predicted, fit.robot.clone()));
                start = fit.robot;
                c = fit.c;
            }
            pb.progress.tick();
            Some(out)
        })
        .collect();
    let per_fold: Vec<PerTau> = per_fold.into_iter().collect::<Option<_>>()?;
    let mut fold_ss = vec![Vec::new(); taus.len()];
    let mut predicted = vec![Vec::new(); taus.len()];
    let mut robots = vec![Vec::new(); taus.len()];
    for fold in per_fold {
        for (t, (ss, d, r)) in fold.into_iter().enumerate() {
            fold_ss[t].push(ss);
            predicted[t].push(d);
            robots[t].push(r);
        }
    }
    Some(FamilyCv {
        taus,
        folds: scored,
        fold_ss,
        predicted,
        robots,
    })
}

/// Whether the family is chosen: its per-fold sums `family` beat both `chosen` (the geometric
/// choice's, or the nominal's when no geometry was chosen) and `nominal` by
/// [`NOMINAL_MARGIN_SE`] standard errors (`n` left-out pairs). Returns the decision and the
/// standard error against `chosen` (mean-square units).
pub(super) fn choose(family: &[f64], chosen: &[f64], nominal: &[f64], n: usize) -> (bool, f64) {
    let total = |v: &[f64]| v.iter().sum::<f64>();
    let n = n.max(1);
    let beats = |other: &[f64]| {
        (total(other) - total(family)) / n as f64 > NOMINAL_MARGIN_SE * paired_se(other, family, n)
    };
    (
        beats(chosen) && beats(nominal),
        paired_se(chosen, family, n),
    )
}
