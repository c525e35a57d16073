//! Calibration from measured marker centres, with honest accuracy:
//!
//! - the final model is fitted on every scan given;
//! - its accuracy comes from k-fold cross-validation grouped by scan: a fold's scans are left
//!   out of the fit entirely (pairs joining a left-out scan to a kept one are neither fitted nor
//!   scored) and the fitted model is scored on every pair of left-out scans;
//! - how much of the model to estimate (the Tikhonov strength toward the nominal, eq. (21) with a
//!   prior) is chosen by that cross-validation, and the nominal is one of the candidates: when no
//!   candidate beats it on left-out scans, `improved` is false and the nominal is the result;
//! - the noise model is estimated from the residuals: each scan's centre is off by its own
//!   measurement covariance plus an isotropic positioning error of variance `s²` (joint
//!   repeatability, unmodelled errors), `s²` found by the moment (MINQUE-type) estimator with the
//!   exact degrees-of-freedom correction of the fit; it sets the weights, the parameter
//!   covariance (sandwich form, with the correlation of distances that share a scan), and the
//!   predicted accuracy;
//! - repeated poses (pairs with zero nominal distance) are not fitted; they give the ISO 9283
//!   positional repeatability `RP = l̄ + 3 S_l`.
//!
//! See `docs/model.md` ("Accuracy, model choice and noise").

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::identify::{
    deviation, fit_robot, identify_from, Identification, IdentifyError, IdentifyOptions,
    Measurement, ZERO_DISTANCE,
};
use crate::model::{self, DistanceModel};
use crate::robot::Robot;

/// One scan: the commanded joint angles and the measured marker centre.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanCentre {
    /// joint angles, rad
    pub theta: Vec<f64>,
    /// marker centre in the instrument frame, mm
    pub centre: Vector3<f64>,
    /// covariance of the centre measurement, mm² (zeros: unknown, the noise model estimates it)
    pub covariance: Matrix3<f64>,
    /// the frame the centre is in (an instrument station, a fixture placement; 0 when there is
    /// one): distances are formed, fitted and scored only between scans of one frame
    pub frame: usize,
    /// the marker point measured: 0 the `[tool]` point, then robot.toml's `[[markers]]`; a
    /// distance joins two positions of one marker
    pub marker: usize,
}

#[derive(Clone, Debug)]
pub struct CalibrateOptions {
    /// iteration options of each fit (`ridge` is set by the model choice)
    pub identify: IdentifyOptions,
    /// number of cross-validation folds (at most the number of scans; at least 2)
    pub folds: usize,
    /// a priori positioning noise per coordinate (mm), e.g. from the joint repeatability: the
    /// start of the noise estimate, and its value when the data have too few degrees of freedom
    pub positioning_prior: Option<f64>,
    /// Tikhonov candidates `τ` (mm, scaled coordinates; `f64::INFINITY` = no Tikhonov term):
    /// the prior spread of each parameter around its nominal value
    pub tau_grid: Vec<f64>,
}

impl Default for CalibrateOptions {
    fn default() -> Self {
        CalibrateOptions {
            identify: IdentifyOptions::default(),
            folds: 5,
            positioning_prior: None,
            tau_grid: DEFAULT_TAU_GRID.to_vec(),
        }
    }
}

/// Tikhonov candidates (mm): half-decades from 10 µm to 10 mm, and none.
pub const DEFAULT_TAU_GRID: [f64; 8] = [0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, f64::INFINITY];

/// Fewest degrees of freedom for the noise estimate to stand on its own (else the prior is used
/// when there is one).
pub const MIN_NOISE_DOF: f64 = 5.0;

/// Cross-validated accuracy (the `accuracy` object of identification.json).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Accuracy {
    /// distance RMS (mm) of the nominal on pairs of left-out scans
    pub nominal_rms: f64,
    /// distance RMS (mm) of the model chosen, fitted without them, on the same pairs
    pub calibrated_rms: f64,
    /// what the noise model predicts for `calibrated_rms`
    pub predicted_rms: f64,
    pub folds: usize,
    /// left-out pairs scored over all folds
    pub pairs: usize,
    /// the chosen model beats the nominal on left-out scans
    pub improved: bool,
}

/// The noise model estimated from the data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseModel {
    /// positioning error per coordinate of each scan's marker (mm): joint repeatability and
    /// everything the model does not describe
    pub positioning_sigma: f64,
    /// RMS over scans of the centre measurement σ per coordinate (mm), from the centre fits
    pub measurement_sigma: f64,
    /// effective degrees of freedom of the estimate (0: not estimated)
    pub dof: f64,
    /// `residuals` or `prior` (too few degrees of freedom)
    pub source: String,
    /// the prior given, mm per coordinate
    pub prior: Option<f64>,
    /// repeatability per coordinate (mm) measured by the repeated poses alone, with their own
    /// centre σ removed: `√(max(0, Σ|cⱼ − c̄|² − Σ(1 − 1/n)tr Σⱼ) / (3 Σ(n − 1)))`; `None`
    /// without repeats. Much less than `positioning_sigma` means the residuals hold errors the
    /// model does not describe, not joint noise
    #[serde(default)]
    pub repeat_sigma: Option<f64>,
    /// degrees of freedom of `repeat_sigma`: `3 Σ(n − 1)`
    #[serde(default)]
    pub repeat_dof: f64,
}

/// One candidate of the model choice.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Candidate {
    /// Tikhonov τ (mm); `None` = no Tikhonov term
    pub tau: Option<f64>,
    /// cross-validated distance RMS (mm)
    pub cv_rms: f64,
}

/// A repeated pose (ISO 9283 positional repeatability).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RepeatGroup {
    /// indices of the scans at this pose
    pub scans: Vec<usize>,
    /// mean distance of the centres from their barycentre, mm
    pub mean_l: f64,
    /// standard deviation of those distances, mm
    pub s_l: f64,
    /// `RP = l̄ + 3 S_l`, mm
    pub rp: f64,
}

/// An identifiable combination of parameters: a right singular vector of the final weighted
/// Jacobian (scaled coordinates, mm), its value and σ.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Combination {
    pub singular_value: f64,
    /// `vᵀ x`, x the scaled deviation from the nominal, mm
    pub value: f64,
    pub std: f64,
    /// the largest components: (parameter name, weight)
    pub terms: Vec<(String, f64)>,
    /// the unit vector itself (scaled coordinates, order of [`model::parameter_names`])
    #[serde(skip)]
    pub vector: Vec<f64>,
}

/// One left-out pair of the cross-validation.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HeldOutPair {
    pub a: usize,
    pub b: usize,
    pub fold: usize,
    /// measured − nominal, mm
    pub nominal_residual: f64,
    /// measured − predicted by the chosen model fitted without the fold, mm
    pub calibrated_residual: f64,
}

#[derive(Clone, Debug)]
pub struct Calibration {
    /// the fit of the chosen model on every scan (covariance: the sandwich of the noise model)
    pub identification: Identification,
    /// the result: `identification.robot` when `improved`, else the nominal
    pub robot: Robot,
    pub accuracy: Accuracy,
    pub noise: NoiseModel,
    /// the chosen Tikhonov τ (mm; `None`: none)
    pub tau: Option<f64>,
    pub candidates: Vec<Candidate>,
    /// fold of each scan (`None`: never left out, see [`fold_assignment`])
    pub fold_of: Vec<Option<usize>>,
    pub held_out: Vec<HeldOutPair>,
    pub repeats: Vec<RepeatGroup>,
    pub combinations: Vec<Combination>,
    /// σ (mm) of each fitted pair's distance under the noise model, in the order of `pairs`
    pub pair_sigma: Vec<f64>,
    /// the fitted pairs (repeats removed)
    pub pairs: Vec<(usize, usize)>,
}

/// Scans of one frame whose joint values are the same pose: equal within 1e-9 rad after
/// wrapping to (−π, π] (the spread of their centres is the robot's repeatability; centres in two
/// frames are not comparable).
pub fn repeat_groups(scans: &[ScanCentre]) -> Vec<Vec<usize>> {
    let thetas: Vec<Vec<f64>> = scans.iter().map(|s| s.theta.clone()).collect();
    let mut out = Vec::new();
    for g in repeat_groups_of(&thetas) {
        let mut frames: Vec<usize> = g.iter().map(|&i| scans[i].frame).collect();
        frames.sort_unstable();
        frames.dedup();
        for f in frames {
            for m in 0..=g.iter().map(|&i| scans[i].marker).max().unwrap_or(0) {
                let sub: Vec<usize> = g
                    .iter()
                    .copied()
                    .filter(|&i| scans[i].frame == f && scans[i].marker == m)
                    .collect();
                if sub.len() > 1 {
                    out.push(sub);
                }
            }
        }
    }
    out
}

fn repeat_groups_of(thetas: &[Vec<f64>]) -> Vec<Vec<usize>> {
    let wrap = |t: f64| {
        let w = t.rem_euclid(std::f64::consts::TAU);
        if w > std::f64::consts::PI {
            w - std::f64::consts::TAU
        } else {
            w
        }
    };
    let same = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (wrap(x - y)).abs() < 1e-9);
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for (i, t) in thetas.iter().enumerate() {
        match groups.iter_mut().find(|g| same(&thetas[g[0]], t)) {
            Some(g) => g.push(i),
            None => groups.push(vec![i]),
        }
    }
    groups.retain(|g| g.len() > 1);
    groups
}

fn repeatability(scans: &[ScanCentre], group: &[usize]) -> RepeatGroup {
    let n = group.len() as f64;
    let bary = group.iter().map(|&i| scans[i].centre).sum::<Vector3<f64>>() / n;
    let l: Vec<f64> = group
        .iter()
        .map(|&i| (scans[i].centre - bary).norm())
        .collect();
    let mean_l = l.iter().sum::<f64>() / n;
    let s_l = (l.iter().map(|x| (x - mean_l).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    RepeatGroup {
        scans: group.to_vec(),
        mean_l,
        s_l,
        rp: mean_l + 3.0 * s_l,
    }
}

/// Variance (mm²) of the measured distance of pair (a, b) under the noise model.
fn pair_variance(scans: &[ScanCentre], a: usize, b: usize, s2: f64) -> f64 {
    let u = pair_direction(scans, a, b, Vector3::zeros);
    let c = scans[a].covariance + scans[b].covariance;
    let measured = if u.norm() > 0.0 {
        (u.transpose() * c * u)[(0, 0)]
    } else {
        // a measured distance of zero has no direction of its own (it was `u = 0`, which
        // dropped the centres' σ): the mean over directions, tr(C)/3
        c.trace() / 3.0
    };
    measured.max(0.0) + 2.0 * s2
}

/// The unit direction of pair (a, b)'s measured displacement; for a measured distance of zero
/// (one socket of a fixture reached from two poses) `fallback()`, e.g. the model's predicted
/// displacement, normalized (zero when that is zero too).
fn pair_direction(
    scans: &[ScanCentre],
    a: usize,
    b: usize,
    fallback: impl FnOnce() -> Vector3<f64>,
) -> Vector3<f64> {
    let measured = scans[b].centre - scans[a].centre;
    let d = if measured.norm() > 1e-12 {
        measured
    } else {
        fallback()
    };
    let n = d.norm();
    if n > 0.0 {
        d / n
    } else {
        Vector3::zeros()
    }
}

fn measurements(
    scans: &[ScanCentre],
    pairs: &[(usize, usize)],
    s2: f64,
    floor: f64,
) -> Vec<Measurement> {
    pairs
        .iter()
        .map(|&(a, b)| Measurement {
            theta_a: scans[a].theta.clone(),
            theta_b: scans[b].theta.clone(),
            distance: (scans[b].centre - scans[a].centre).norm(),
            sigma: Some(pair_variance(scans, a, b, s2).max(floor).sqrt()),
            marker: scans[a].marker,
        })
        .collect()
}

/// What the noise model needs of a fit: `H = P Jᵀ W^½ A` (p × 3n, scaled coordinates), so that
/// the parameter error is `H e` for scan errors `e`, and the diagonal 3×3 blocks of `GᵀG`,
/// `G = (I − J_w P J_wᵀ) W^½ A` (the weighted residual of scan errors).
struct Sensitivity {
    h: DMatrix<f64>,
    /// `GᵀG` (3n × 3n)
    gtg: DMatrix<f64>,
    /// Σ weighted squared residuals
    chi2: f64,
    /// the scaled, weighted Jacobian's right singular vectors and values (rank kept)
    v: DMatrix<f64>,
    sigma: Vec<f64>,
}

fn sensitivity(
    nominal: &Robot,
    fit: &Identification,
    scans: &[ScanCentre],
    pairs: &[(usize, usize)],
    data: &[Measurement],
    ridge: f64,
) -> Sensitivity {
    let scales = model::column_scales(nominal);
    let p = scales.len();
    let n = scans.len();
    let mut dm = DistanceModel::new_in(&fit.robot, Some(&fit.reference));
    let mut row = vec![0.0; p];
    let m = pairs.len();
    let mut jw = DMatrix::<f64>::zeros(m, p);
    // K = J_wᵀ W^½ A, accumulated row by row (A has ±uᵀ at the pair's two scans)
    let mut k = DMatrix::<f64>::zeros(p, 3 * n);
    let mut gtg = DMatrix::<f64>::zeros(3 * n, 3 * n); // starts as BᵀB
    let mut chi2 = 0.0;
    for (r, (&(a, b), d)) in pairs.iter().zip(data).enumerate() {
        let w = 1.0 / d.sigma.expect("calibrate sets σ");
        let dist = dm.distance_and_row_marker(&d.theta_a, &d.theta_b, d.marker, &mut row);
        chi2 += ((d.distance - dist) * w).powi(2);
        // for a measured distance of zero the fitted model's direction, which is what the
        // linearized distance error follows
        let u = pair_direction(scans, a, b, || {
            fit.robot.marker_at(&d.theta_b, d.marker) - fit.robot.marker_at(&d.theta_a, d.marker)
        });
        let uu = u * u.transpose() * (w * w);
        for x in 0..3 {
            for y in 0..3 {
                gtg[(3 * a + x, 3 * a + y)] += uu[(x, y)];
                gtg[(3 * b + x, 3 * b + y)] += uu[(x, y)];
                gtg[(3 * a + x, 3 * b + y)] -= uu[(x, y)];
                gtg[(3 * b + x, 3 * a + y)] -= uu[(x, y)];
            }
        }
        for c in 0..p {
            let g = row[c] * scales[c] * w;
            jw[(r, c)] = g;
            for q in 0..3 {
                k[(c, 3 * b + q)] += g * w * u[q];
                k[(c, 3 * a + q)] -= g * w * u[q];
            }
        }
    }
    let spec = crate::identifiability::Spectrum::new(jw);
    let rank = fit.rank.min(p);
    let vk = spec.v.columns(0, rank).into_owned();
    let s: Vec<f64> = (0..rank).map(|j| spec.sigma[j]).collect();
    // P = V_k (S² + μ)⁻¹ V_kᵀ, S_J = J_wᵀ J_w = V S² Vᵀ
    let pinv = DMatrix::from_diagonal(&DVector::from_iterator(
        rank,
        s.iter().map(|x| 1.0 / (x * x + ridge)),
    ));
    let vtk = vk.transpose() * &k; // rank × 3n
    let h = &vk * (&pinv * &vtk);
    // GᵀG = BᵀB − KᵀH − HᵀK + Hᵀ S_J H; in the V_k basis KᵀH = (V_kᵀK)ᵀ P (V_kᵀK) and
    // Hᵀ S_J H = (V_kᵀK)ᵀ P S² P (V_kᵀK)
    let s2d = DVector::from_iterator(rank, s.iter().map(|x| x * x));
    let hv = &pinv * &vtk; // coordinates of H in V_k
    let cross = vtk.transpose() * &hv;
    let quad = hv.transpose() * DMatrix::from_diagonal(&s2d) * &hv;
    gtg -= &cross + cross.transpose();
    gtg += quad;
    Sensitivity {
        h,
        gtg,
        chi2,
        v: vk,
        sigma: s,
    }
}

/// The rows that are markers of one physical scan: equal frame and joint values, the k-th row
/// of each marker with them taken as scan k (rows come scan by scan, as the pipeline orders
/// them; several rows of one marker with the same joint values are repeats of the pose, each its
/// own scan). Only groups of two or more rows.
fn pose_groups(scans: &[ScanCentre]) -> Vec<Vec<usize>> {
    let mut groups: std::collections::BTreeMap<(usize, Vec<u64>, usize), Vec<usize>> =
        Default::default();
    let mut seen: std::collections::HashMap<(usize, Vec<u64>, usize), usize> = Default::default();
    for (i, s) in scans.iter().enumerate() {
        let bits: Vec<u64> = s.theta.iter().map(|t| t.to_bits()).collect();
        let k = seen.entry((s.frame, bits.clone(), s.marker)).or_insert(0);
        groups.entry((s.frame, bits, *k)).or_default().push(i);
        *k += 1;
    }
    groups.into_values().filter(|g| g.len() > 1).collect()
}

/// Moment estimate of the positioning variance `s²` (mm²): the weighted residuals are
/// `G e` for scan errors `e`, so `E[χ²] = Σᵢ tr(Σᵢ (GᵀG)ᵢᵢ) + s² Σᵢⱼ tr((GᵀG)ᵢⱼ Cᵢⱼ)` whatever the
/// weights, `Cᵢⱼ = I` for the rows of one scan (the markers of a pose share its positioning error:
/// joint errors move the flange's points almost together) and 0 between scans; also returns the
/// effective degrees of freedom `tr(GᵀG)² / ‖GᵀG‖²_F` (the count of residual directions when the
/// weights are right).
fn estimate_s2(sens: &Sensitivity, scans: &[ScanCentre]) -> (f64, f64) {
    let mut t_m = 0.0;
    for (i, s) in scans.iter().enumerate() {
        let b = sens.gtg.fixed_view::<3, 3>(3 * i, 3 * i);
        t_m += (s.covariance * b).trace();
    }
    let mut t_p = sens.gtg.trace();
    for g in pose_groups(scans) {
        for &i in &g {
            for &j in g.iter().filter(|&&j| j != i) {
                t_p += sens.gtg.fixed_view::<3, 3>(3 * i, 3 * j).trace();
            }
        }
    }
    let f2 = sens.gtg.norm_squared();
    let dof = if f2 > 0.0 { t_p * t_p / f2 } else { 0.0 };
    ((sens.chi2 - t_m) / t_p.max(1e-300), dof)
}

/// Parameter covariance (scaled coordinates): `H Σ_e Hᵀ`, Σ_e with blocks `Σᵢ + s² I` and `s² I`
/// between the markers of one scan ([`pose_groups`]).
fn sandwich(sens: &Sensitivity, scans: &[ScanCentre], s2: f64) -> DMatrix<f64> {
    let p = sens.h.nrows();
    let mut c = DMatrix::<f64>::zeros(p, p);
    for (i, s) in scans.iter().enumerate() {
        let hb = sens.h.columns(3 * i, 3);
        let e = s.covariance + Matrix3::identity() * s2;
        let em = DMatrix::from_fn(3, 3, |x, y| e[(x, y)]);
        c += hb * em * hb.transpose();
    }
    for g in pose_groups(scans) {
        for &i in &g {
            for &j in g.iter().filter(|&&j| j != i) {
                c += sens.h.columns(3 * i, 3) * sens.h.columns(3 * j, 3).transpose() * s2;
            }
        }
    }
    c
}

fn ridge_of(tau: f64) -> f64 {
    if tau.is_finite() {
        1.0 / (tau * tau)
    } else {
        0.0
    }
}

/// Standard error (mean-square units) of the difference of two candidates' cross-validated mean
/// squares, from their per-fold sums of squares (`n` left-out pairs in all): folds, not pairs,
/// are the independent units (pairs of one fold share scans).
fn paired_se(a: &[f64], b: &[f64], n: usize) -> f64 {
    let f = a.len();
    if f < 2 || n == 0 {
        return 0.0;
    }
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let m = d.iter().sum::<f64>() / f as f64;
    let var = d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (f - 1) as f64;
    (f as f64 * var).sqrt() / n as f64
}

/// How many standard errors a candidate must beat the nominal by to be used (one-sided ~98%
/// under a normal approximation): a calibration replaces a robot's model only on clear evidence.
pub const NOMINAL_MARGIN_SE: f64 = 2.0;

/// The model choice from per-fold sums of squares of the left-out pairs: `fold_ss[t][f]` of
/// candidate `t`, `nominal[f]` of the nominal, `n` pairs in all. A candidate is eligible when it
/// beats the nominal by more than [`NOMINAL_MARGIN_SE`] standard errors ([`paired_se`]); among the eligible, the one
/// with the least Tikhonov shrinkage within one standard error of the best is chosen (a flat
/// curve keeps the model the data determine; shrinkage is taken when the left-out scans show it
/// helps). Returns the chosen candidate and whether any was eligible; with none, the best
/// candidate, not to be used.
fn choose(taus: &[f64], fold_ss: &[Vec<f64>], nominal: &[f64], n: usize) -> (usize, bool) {
    let total = |v: &[f64]| v.iter().sum::<f64>();
    let nom = total(nominal);
    let eligible: Vec<usize> = (0..taus.len())
        .filter(|&t| {
            (nom - total(&fold_ss[t])) / n.max(1) as f64
                > NOMINAL_MARGIN_SE * paired_se(nominal, &fold_ss[t], n)
        })
        .collect();
    let by_total = |a: &usize, b: &usize| total(&fold_ss[*a]).total_cmp(&total(&fold_ss[*b]));
    let Some(best) = eligible.iter().copied().min_by(by_total) else {
        let best = (0..taus.len())
            .min_by(by_total)
            .expect("at least one candidate");
        return (best, false);
    };
    let chosen = eligible
        .iter()
        .copied()
        .filter(|&t| {
            (total(&fold_ss[t]) - total(&fold_ss[best])) / n.max(1) as f64
                <= paired_se(&fold_ss[t], &fold_ss[best], n)
        })
        .max_by(|&a, &b| taus[a].total_cmp(&taus[b]))
        .unwrap_or(best);
    (chosen, true)
}

/// The cross-validation fold of each scan (`None`: never left out). A scan that is in every
/// fitted pair of its connected group of pairs (the anchor of from-first pairs, one per frame)
/// is never left out, since no fit of that group is possible without it; the scans of one
/// repeated pose share a fold (a pose is never both fitted and scored); the rest go round-robin
/// in their order. The fold count is `folds` limited to 2..=⌊units/2⌋, so that every fold has at
/// least two scans and a pair to score.
pub fn fold_assignment(
    thetas: &[Vec<f64>],
    folds: usize,
    fit_pairs: &[(usize, usize)],
) -> Vec<Option<usize>> {
    let n = thetas.len();
    let hubs = hubs(n, fit_pairs);
    let is_hub = |i: usize| hubs.contains(&i);
    // units: repeat groups, then single scans, in order of their first scan
    let mut unit_of: Vec<Option<usize>> = vec![None; n];
    let mut units = 0;
    let groups = repeat_groups_of(thetas);
    for i in 0..n {
        if is_hub(i) || unit_of[i].is_some() {
            continue;
        }
        match groups.iter().find(|g| g.contains(&i)) {
            Some(g) => {
                for &j in g {
                    if !is_hub(j) {
                        unit_of[j] = Some(units);
                    }
                }
            }
            None => unit_of[i] = Some(units),
        }
        units += 1;
    }
    let k = folds.clamp(2, (units / 2).max(2));
    unit_of.iter().map(|u| u.map(|u| u % k)).collect()
}

/// The hub of each connected component of the pair graph: its first scan that is in every pair
/// of the component (removing it leaves the component with nothing to fit), if there is one.
fn hubs(n: usize, pairs: &[(usize, usize)]) -> Vec<usize> {
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let mut parent: Vec<usize> = (0..n).collect();
    for &(a, b) in pairs {
        let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
        parent[ra] = rb;
    }
    let roots: Vec<usize> = (0..n).map(|i| root(&mut parent, i)).collect();
    // a scan is in every pair of its component when its degree is the component's pair count
    // (pairs are distinct scans; a repeated pair counts twice on both sides)
    let mut degree = vec![0usize; n];
    let mut in_component = vec![0usize; n];
    for &(a, b) in pairs {
        degree[a] += 1;
        degree[b] += 1;
        in_component[roots[a]] += 1;
    }
    let mut taken = vec![false; n];
    let mut out: Vec<usize> = Vec::new();
    for i in 0..n {
        let r = roots[i];
        if in_component[r] > 0 && !taken[r] && degree[i] == in_component[r] {
            taken[r] = true;
            out.push(i);
        }
    }
    out
}

/// The calibration of `nominal` from `scans`, fitting the pairs `fit_pairs` (indices into
/// `scans`; pairs of a repeated pose are set aside), with cross-validated model choice and
/// accuracy. The folds are `scan index mod folds`: give the scans in a stable order.
pub fn calibrate(
    nominal: &Robot,
    scans: &[ScanCentre],
    fit_pairs: &[(usize, usize)],
    opts: &CalibrateOptions,
) -> Result<Calibration, IdentifyError> {
    let n = scans.len();
    for (index, s) in scans.iter().enumerate() {
        let bad = if s.theta.len() != nominal.dof() {
            return Err(IdentifyError::JointCount {
                index,
                which: "theta",
                expected: nominal.dof(),
                found: s.theta.len(),
            });
        } else if s.theta.iter().any(|x| !x.is_finite()) {
            Some("theta")
        } else if s.centre.iter().any(|x| !x.is_finite()) {
            Some("centre")
        } else if s.covariance.iter().any(|x| !x.is_finite()) {
            Some("covariance")
        } else {
            None
        };
        if s.marker >= nominal.n_markers() {
            return Err(IdentifyError::UnknownMarker {
                index,
                marker: s.marker,
                markers: nominal.n_markers(),
            });
        }
        if let Some(field) = bad {
            return Err(IdentifyError::NotFinite { index, field });
        }
    }
    if let Some((index, &(a, b))) = fit_pairs
        .iter()
        .enumerate()
        .find(|(_, &(a, b))| scans[a].frame != scans[b].frame)
    {
        return Err(IdentifyError::CrossFrame { index, a, b });
    }
    if let Some((index, &(a, b))) = fit_pairs
        .iter()
        .enumerate()
        .find(|(_, &(a, b))| scans[a].marker != scans[b].marker)
    {
        return Err(IdentifyError::CrossMarker { index, a, b });
    }
    let dm = DistanceModel::new(nominal);
    let points: Vec<Vector3<f64>> = scans
        .iter()
        .map(|s| dm.marker_point_sc(&dm.cache(&s.theta), s.marker))
        .collect();
    let informative = |a: usize, b: usize| (points[a] - points[b]).norm() >= ZERO_DISTANCE;
    let pairs: Vec<(usize, usize)> = fit_pairs
        .iter()
        .copied()
        .filter(|&(a, b)| informative(a, b))
        .collect();
    if pairs.is_empty() {
        return Err(if fit_pairs.is_empty() {
            IdentifyError::NoData
        } else {
            IdentifyError::ZeroDistance { index: 0 }
        });
    }
    let repeats: Vec<RepeatGroup> = repeat_groups(scans)
        .iter()
        .map(|g| repeatability(scans, g))
        .collect();
    // repeatability from the repeated poses alone (a moment estimate, centre noise removed)
    let (mut dev2, mut meas, mut repeat_dof) = (0.0, 0.0, 0.0);
    for g in &repeat_groups(scans) {
        let k = g.len() as f64;
        let bary = g.iter().map(|&i| scans[i].centre).sum::<Vector3<f64>>() / k;
        for &i in g {
            dev2 += (scans[i].centre - bary).norm_squared();
            meas += (1.0 - 1.0 / k) * scans[i].covariance.trace();
        }
        repeat_dof += 3.0 * (k - 1.0);
    }
    let repeat_s2 = (repeat_dof > 0.0).then(|| ((dev2 - meas) / repeat_dof).max(0.0));
    let measurement_sigma = (scans
        .iter()
        .map(|s| s.covariance.trace() / 3.0)
        .sum::<f64>()
        / n.max(1) as f64)
        .max(0.0)
        .sqrt();
    let scale = model::characteristic_length(nominal);
    // a variance floor far below any real noise, so that exact data still have finite weights
    let floor = (1e-9 * scale).powi(2);
    let p = model::n_params(nominal);
    let names = model::parameter_names(nominal);
    let scales = model::column_scales(nominal);

    // ---- the noise model, at the most flexible model (no Tikhonov term) on all pairs ----
    let prior_s2 = opts.positioning_prior.map(|x| x * x);
    let mut s2 = prior_s2.unwrap_or(0.0);
    let mut fit_opts = opts.identify.clone();
    fit_opts.ridge = 0.0;
    let mut start = nominal.clone();
    let mut dof = 0.0;
    let mut source = "prior".to_string();
    for _ in 0..4 {
        let data = measurements(scans, &pairs, s2, floor);
        let fit = identify_from(nominal, &start, &data, &fit_opts)?;
        let sens = sensitivity(nominal, &fit, scans, &pairs, &data, 0.0);
        let (estimate, d) = estimate_s2(&sens, scans);
        dof = d;
        start = fit.robot;
        if let (true, Some(prior)) = (dof < MIN_NOISE_DOF, prior_s2) {
            s2 = prior;
            source = "prior".into();
            break;
        }
        source = "residuals".into();
        let new_s2 = estimate.max(0.0);
        // to 1% in s² (0.5% in s): far inside the estimate's own uncertainty
        let done = (new_s2 - s2).abs() <= 1e-2 * new_s2.max(floor);
        s2 = new_s2;
        if done {
            break;
        }
    }

    // ---- cross-validation, grouped by scan ----
    let thetas: Vec<Vec<f64>> = scans.iter().map(|s| s.theta.clone()).collect();
    let fold_of = fold_assignment(&thetas, opts.folds, &pairs);
    let folds = fold_of.iter().flatten().max().map_or(0, |f| f + 1);
    let taus: Vec<f64> = {
        let mut t = opts.tau_grid.clone();
        if t.is_empty() {
            t.push(f64::INFINITY);
        }
        t
    };
    // one fold: its left-out pairs, the nominal's and each candidate's squared errors on them
    // (same pair order for all), each candidate's robot
    struct Fold {
        test: Vec<(usize, usize)>,
        sq_nominal: Vec<f64>,
        sq: Vec<Vec<f64>>,
        robots: Vec<Option<Robot>>,
    }
    // the fitted pairs of fold f's fit: both scans kept
    let fold_train = |f: usize| -> Vec<(usize, usize)> {
        pairs
            .iter()
            .copied()
            .filter(|&(a, b)| fold_of[a] != Some(f) && fold_of[b] != Some(f))
            .collect()
    };
    let run_fold = |f: usize| -> Fold {
        let kept = |i: usize| fold_of[i] != Some(f);
        let train = fold_train(f);
        let left: Vec<usize> = (0..n).filter(|&i| !kept(i)).collect();
        // (a fold whose fit is impossible scores nothing, for the nominal as for the candidates)
        let mut test = Vec::new();
        for (x, &a) in left.iter().enumerate() {
            for &b in &left[x + 1..] {
                if scans[a].frame == scans[b].frame
                    && scans[a].marker == scans[b].marker
                    && informative(a, b)
                {
                    test.push((a, b));
                }
            }
        }
        let measured: Vec<f64> = test
            .iter()
            .map(|&(a, b)| (scans[b].centre - scans[a].centre).norm())
            .collect();
        let nominal_sq: Vec<f64> = test
            .iter()
            .zip(&measured)
            .map(|(&(a, b), d)| (d - (points[b] - points[a]).norm()).powi(2))
            .collect();
        let data = measurements(scans, &train, s2, floor);
        let mut robots = vec![None; taus.len()];
        // a candidate that cannot be fitted in a fold scores as the nominal there
        let mut sq = vec![nominal_sq.clone(); taus.len()];
        let mut start = nominal.clone();
        for (t, &tau) in taus.iter().enumerate() {
            if train.is_empty() {
                break;
            }
            let mut o = opts.identify.clone();
            o.ridge = ridge_of(tau);
            let Ok(fitted) = fit_robot(nominal, &start, &data, &o) else {
                continue;
            };
            sq[t] = test
                .iter()
                .zip(&measured)
                .map(|(&(a, b), d)| {
                    let m = scans[a].marker;
                    let pred = (fitted.marker_at(&scans[b].theta, m)
                        - fitted.marker_at(&scans[a].theta, m))
                    .norm();
                    (d - pred).powi(2)
                })
                .collect();
            start = fitted.clone();
            robots[t] = Some(fitted);
        }
        Fold {
            test,
            sq_nominal: nominal_sq,
            sq,
            robots,
        }
    };
    // the folds are independent: in parallel, gathered in fold order (deterministic)
    let fold_results: Vec<Fold> = (0..folds).into_par_iter().map(run_fold).collect();
    let mut fold_fits: Vec<Vec<Option<Robot>>> = Vec::with_capacity(folds);
    let mut fold_tests: Vec<Vec<(usize, usize)>> = Vec::with_capacity(folds);
    // per candidate, per scored fold: the sum of squared left-out errors
    let mut fold_ss: Vec<Vec<f64>> = vec![Vec::new(); taus.len()];
    let mut fold_nominal: Vec<f64> = Vec::new();
    let mut scored = 0usize;
    let mut folds_scored = 0usize;
    for fr in fold_results {
        // a fold in which no candidate could be fitted is not scored at all
        if fr.robots.iter().any(|r| r.is_some()) && !fr.test.is_empty() {
            fold_nominal.push(fr.sq_nominal.iter().sum());
            for (t, v) in fr.sq.iter().enumerate() {
                fold_ss[t].push(v.iter().sum());
            }
            scored += fr.test.len();
            folds_scored += 1;
            fold_fits.push(fr.robots);
        } else {
            fold_fits.push(vec![None; taus.len()]);
        }
        fold_tests.push(fr.test);
    }
    let rms = |s: f64| (s / scored.max(1) as f64).sqrt();
    let ss: Vec<f64> = fold_ss.iter().map(|v| v.iter().sum()).collect();
    let candidates: Vec<Candidate> = taus
        .iter()
        .zip(&ss)
        .map(|(&tau, &s)| Candidate {
            tau: tau.is_finite().then_some(tau),
            cv_rms: rms(s),
        })
        .collect();
    let (best, improved) = choose(&taus, &fold_ss, &fold_nominal, scored);
    let nominal_rms = rms(fold_nominal.iter().sum());
    let tau = taus[best];
    let ridge = ridge_of(tau);

    // ---- the chosen model on every scan ----
    let data = measurements(scans, &pairs, s2, floor);
    let mut o = opts.identify.clone();
    o.ridge = ridge;
    let mut final_fit = identify_from(nominal, nominal, &data, &o)?;
    let sens = sensitivity(nominal, &final_fit, scans, &pairs, &data, ridge);
    let cov_scaled = sandwich(&sens, scans, s2);
    let mut cov = cov_scaled.clone();
    for a in 0..p {
        for b in 0..p {
            cov[(a, b)] *= scales[a] * scales[b];
        }
    }
    for (q, e) in final_fit.estimates.iter_mut().enumerate() {
        e.std = cov[(q, q)].max(0.0).sqrt();
    }
    final_fit.covariance = cov;
    let x: Vec<f64> = deviation(nominal, &final_fit.robot)
        .iter()
        .zip(&scales)
        .map(|(d, s)| d / s)
        .collect();
    let combinations = (0..sens.v.ncols())
        .map(|j| {
            let v = sens.v.column(j);
            let value = v.iter().zip(&x).map(|(a, b)| a * b).sum();
            let std = (v.transpose() * &cov_scaled * v)[(0, 0)].max(0.0).sqrt();
            let mut terms: Vec<(String, f64)> =
                names.iter().cloned().zip(v.iter().copied()).collect();
            terms.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
            terms.truncate(3);
            Combination {
                singular_value: sens.sigma[j],
                value,
                std,
                terms,
                vector: v.iter().copied().collect(),
            }
        })
        .collect();

    // ---- what the noise model predicts for the left-out pairs, fold by fold ----
    let most_flexible = (0..taus.len()).find(|&t| !taus[t].is_finite());
    let predict_fold = |f: usize| -> Result<(f64, Vec<HeldOutPair>), IdentifyError> {
        let test = &fold_tests[f];
        let Some(robot) = &fold_fits[f][best] else {
            return Ok((0.0, Vec::new()));
        };
        let train = fold_train(f);
        let train_data = measurements(scans, &train, s2, floor);
        // a fit object at the fold's solution for the sensitivity (no iteration)
        let mut o0 = opts.identify.clone();
        o0.ridge = ridge;
        o0.max_iterations = 0;
        let at = identify_from(nominal, robot, &train_data, &o0)?;
        let fsens = sensitivity(nominal, &at, scans, &train, &train_data, ridge);
        // the fold's own positioning noise, from its most flexible fit's residuals (the left-out
        // scans do not enter it; the weights keep the session's s², which only affects efficiency)
        let s2f = match most_flexible.and_then(|t| fold_fits[f][t].as_ref()) {
            Some(flex) => {
                let mut o1 = opts.identify.clone();
                o1.ridge = 0.0;
                o1.max_iterations = 0;
                let atf = identify_from(nominal, flex, &train_data, &o1)?;
                let sf = sensitivity(nominal, &atf, scans, &train, &train_data, 0.0);
                let (e, d) = estimate_s2(&sf, scans);
                if d >= MIN_NOISE_DOF || prior_s2.is_none() {
                    e.max(0.0)
                } else {
                    s2
                }
            }
            None => s2,
        };
        let fcov = sandwich(&fsens, scans, s2f);
        let mut fdm = DistanceModel::new_in(robot, Some(&at.reference));
        let mut g = vec![0.0; p];
        let mut ss = 0.0;
        let mut out = Vec::with_capacity(test.len());
        for &(a, b) in test {
            let d_pred = fdm.distance_and_row_marker(
                &scans[a].theta,
                &scans[b].theta,
                scans[a].marker,
                &mut g,
            );
            let gs = DVector::from_iterator(p, g.iter().zip(&scales).map(|(x, s)| x * s));
            ss += (gs.transpose() * &fcov * &gs)[(0, 0)].max(0.0) + pair_variance(scans, a, b, s2f);
            let measured = (scans[b].centre - scans[a].centre).norm();
            let nominal_d = (points[b] - points[a]).norm();
            out.push(HeldOutPair {
                a,
                b,
                fold: f,
                nominal_residual: measured - nominal_d,
                calibrated_residual: measured - d_pred,
            });
        }
        Ok((ss, out))
    };
    let predicted: Vec<(f64, Vec<HeldOutPair>)> = (0..folds)
        .into_par_iter()
        .map(predict_fold)
        .collect::<Result<_, _>>()?;
    let mut predicted_ss = 0.0;
    let mut held_out = Vec::new();
    for (ss, pairs_f) in predicted {
        predicted_ss += ss;
        held_out.extend(pairs_f);
    }
    let accuracy = Accuracy {
        nominal_rms,
        calibrated_rms: rms(ss[best]),
        predicted_rms: rms(predicted_ss),
        folds: folds_scored,
        pairs: scored,
        improved,
    };
    let pair_sigma = pairs
        .iter()
        .map(|&(a, b)| pair_variance(scans, a, b, s2).sqrt())
        .collect();
    let robot = if improved {
        final_fit.robot.clone()
    } else {
        nominal.clone()
    };
    Ok(Calibration {
        identification: final_fit,
        robot,
        accuracy,
        noise: NoiseModel {
            positioning_sigma: s2.sqrt(),
            measurement_sigma,
            dof,
            source,
            prior: opts.positioning_prior,
            repeat_sigma: repeat_s2.map(f64::sqrt),
            repeat_dof,
        },
        tau: tau.is_finite().then_some(tau),
        candidates,
        fold_of,
        held_out,
        repeats,
        combinations,
        pair_sigma,
        pairs,
    })
}
