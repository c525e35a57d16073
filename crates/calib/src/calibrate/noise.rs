//! The noise model: repeated poses, pair variances, the sensitivity of a fit to scan errors,
//! the moment estimate of the positioning variance, and the sandwich covariance.

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use super::{Problem, RepeatGroup, ScanCentre, MIN_NOISE_DOF};
use crate::identify::{identify_from, Identification, IdentifyError, Measurement};
use crate::model::{self, DistanceModel};
use crate::robot::Robot;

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

pub(super) fn repeat_groups_of(thetas: &[Vec<f64>]) -> Vec<Vec<usize>> {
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

pub(super) fn repeatability(scans: &[ScanCentre], group: &[usize]) -> RepeatGroup {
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
pub(super) fn pair_variance(scans: &[ScanCentre], a: usize, b: usize, s2: f64) -> f64 {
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
pub(super) fn pair_direction(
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

pub(super) fn measurements(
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
pub(super) struct Sensitivity {
    pub(super) h: DMatrix<f64>,
    /// `GᵀG` (3n × 3n)
    pub(super) gtg: DMatrix<f64>,
    /// Σ weighted squared residuals
    pub(super) chi2: f64,
    /// the scaled, weighted Jacobian's right singular vectors and values (rank kept)
    pub(super) v: DMatrix<f64>,
    pub(super) sigma: Vec<f64>,
}

pub(super) fn sensitivity(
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
pub(super) fn pose_groups(scans: &[ScanCentre]) -> Vec<Vec<usize>> {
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
pub(super) fn estimate_s2(sens: &Sensitivity, scans: &[ScanCentre]) -> (f64, f64) {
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
pub(super) fn sandwich(sens: &Sensitivity, scans: &[ScanCentre], s2: f64) -> DMatrix<f64> {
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

/// Repeatability from the repeated poses alone (a moment estimate, centre noise removed): the
/// variance per coordinate, if any pose is repeated, and its degrees of freedom.
pub(super) fn repeat_variance(scans: &[ScanCentre]) -> (Option<f64>, f64) {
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
    (repeat_s2, repeat_dof)
}

/// The positioning variance `s²` at the most flexible model (no Tikhonov term) on all pairs,
/// iterated with the weights it sets: `(s², its degrees of freedom, "residuals" or "prior")`.
pub(super) fn noise_model(pb: &Problem) -> Result<(f64, f64, String), IdentifyError> {
    let prior_s2 = pb.opts.positioning_prior.map(|x| x * x);
    let mut s2 = prior_s2.unwrap_or(0.0);
    let mut fit_opts = pb.opts.identify.clone();
    fit_opts.ridge = 0.0;
    let mut start = pb.nominal.clone();
    let mut dof = 0.0;
    let mut source = "prior".to_string();
    for _ in 0..4 {
        let data = pb.data(&pb.pairs, s2);
        let fit = identify_from(pb.nominal, &start, &data, &fit_opts)?;
        let sens = sensitivity(pb.nominal, &fit, pb.scans, &pb.pairs, &data, 0.0);
        let (estimate, d) = estimate_s2(&sens, pb.scans);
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
        let done = (new_s2 - s2).abs() <= 1e-2 * new_s2.max(pb.floor);
        s2 = new_s2;
        if done {
            break;
        }
    }
    Ok((s2, dof, source))
}
