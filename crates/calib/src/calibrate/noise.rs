//! The noise model: repeated poses, pair variances, the sensitivity of a fit to scan errors,
//! the moment estimate of the positioning variance, and the sandwich covariance.

use nalgebra::{DMatrix, DVector, Matrix3, Matrix6, Vector3};

use super::{Comparable, Problem, RepeatGroup, ScanCentre, MIN_NOISE_DOF};
use crate::identify::positions::Positions;
use crate::identify::{Identification, IdentifyError, Measurement, Position};
use crate::model::{self, DistanceModel};
use crate::robot::Robot;

/// Scans of one class ([`Comparable`]: frame, marker, placement) whose joint values are the same
/// pose: equal within 1e-9 rad after wrapping to (−π, π]. The spread of their centres is the
/// robot's repeatability; centres that are not comparable say nothing of it.
pub fn repeat_groups(scans: &[ScanCentre], comparable: &Comparable) -> Vec<Vec<usize>> {
    let thetas: Vec<Vec<f64>> = scans.iter().map(|s| s.theta.clone()).collect();
    repeat_groups_of(&thetas)
        .iter()
        .flat_map(|g| comparable.classes(scans, g))
        .filter(|sub| sub.len() > 1)
        .collect()
}

/// The groups of two or more configurations equal within 1e-9 rad after wrapping to (−π, π],
/// each joining the scans whose configuration equals its first scan's, groups in order of their
/// first scan. Candidates are found by sorting on the first joint, so that thousands of scans
/// cost `n log n`, not `n²`.
pub(super) fn repeat_groups_of(thetas: &[Vec<f64>]) -> Vec<Vec<usize>> {
    use std::f64::consts::{PI, TAU};
    const TOL: f64 = 1e-9;
    let wrap = |t: f64| {
        let w = t.rem_euclid(TAU);
        if w > PI {
            w - TAU
        } else {
            w
        }
    };
    let same = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (wrap(x - y)).abs() < TOL);
    let n = thetas.len();
    let first: Vec<f64> = thetas
        .iter()
        .map(|t| t.first().map_or(0.0, |&x| wrap(x)))
        .collect();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| first[a].total_cmp(&first[b]).then(a.cmp(&b)));
    let mut pos = vec![0; n];
    for (k, &i) in order.iter().enumerate() {
        pos[i] = k;
    }
    // the scans whose first joint is within TOL of scan i's (across ±π too)
    let near = |i: usize| -> Vec<usize> {
        let f = first[i];
        let close = |j: usize| {
            let d = (first[j] - f).abs();
            d < TOL || TAU - d < TOL
        };
        let mut out = Vec::new();
        let mut k = pos[i];
        while k > 0 && close(order[k - 1]) {
            k -= 1;
            out.push(order[k]);
        }
        let mut k = pos[i] + 1;
        while k < n && close(order[k]) {
            out.push(order[k]);
            k += 1;
        }
        // the other end of the sorted order, when the value is near ±π
        if !(-PI + TOL..=PI - TOL).contains(&f) {
            out.extend(order.iter().copied().filter(|&j| j != i && close(j)));
        }
        out
    };
    let mut group_of_first: Vec<Option<usize>> = vec![None; n];
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for (i, t) in thetas.iter().enumerate() {
        // the earliest group whose first scan is the same pose
        let found = near(i)
            .into_iter()
            .filter(|&j| j < i && same(&thetas[j], t))
            .filter_map(|j| group_of_first[j])
            .min();
        match found {
            Some(g) => groups[g].push(i),
            None => {
                group_of_first[i] = Some(groups.len());
                groups.push(vec![i]);
            }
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
/// the parameter error is `H e` for scan errors `e`, and of `GᵀG`, `G = (I − J_w P J_wᵀ) W^½ A`
/// (the weighted residual of scan errors), what [`estimate_s2`] reads: its diagonal 3×3 blocks,
/// the traces of its blocks between the markers of one scan, its trace and its squared
/// Frobenius norm. `GᵀG` (3n × 3n) is never formed: it is `BᵀB + Kᵀ D K` with `B = W^½ A`
/// sparse (a row per pair) and `K` (rank × 3n) low-rank, and each quantity is computed from
/// the two in O(pairs · rank + scans · rank²) time and O(pairs + scans · parameters) memory.
pub(super) struct Sensitivity {
    pub(super) h: DMatrix<f64>,
    /// positions: the frames' parameter error `H_f e` (6 per frame × 3n: rotation, then
    /// translation, in each frame's coordinates)
    pub(super) h_frames: Option<DMatrix<f64>>,
    /// the diagonal 3×3 blocks of `GᵀG`, one per scan
    pub(super) diag: Vec<Matrix3<f64>>,
    /// `Σ tr((GᵀG)ᵢⱼ)` over the ordered pairs `i ≠ j` of each [`pose_groups`] group
    pub(super) group_trace: f64,
    /// `tr(GᵀG)`
    pub(super) trace: f64,
    /// `‖GᵀG‖²_F`
    pub(super) frob2: f64,
    /// Σ weighted squared residuals
    pub(super) chi2: f64,
    /// the scaled, weighted Jacobian's right singular vectors and values (rank kept)
    pub(super) v: DMatrix<f64>,
    pub(super) sigma: Vec<f64>,
}

/// One weighted residual row's dependence on the scan errors: `Σ lᵀ e_scan` over its terms (a
/// distance: `w u` at its second scan, `−w u` at its first; a position's coordinate `c`:
/// `w e_c` at its scan).
#[derive(Clone, Copy)]
pub(super) struct Load {
    terms: [(usize, Vector3<f64>); 2],
    len: usize,
}

impl Load {
    pub(super) fn pair(a: usize, b: usize, wu: Vector3<f64>) -> Load {
        Load {
            terms: [(b, wu), (a, -wu)],
            len: 2,
        }
    }

    /// A position's coordinate row: `w e_c` at its scan.
    pub(super) fn point(i: usize, we: Vector3<f64>) -> Load {
        Load {
            terms: [(i, we), (i, Vector3::zeros())],
            len: 1,
        }
    }

    fn terms(&self) -> &[(usize, Vector3<f64>)] {
        &self.terms[..self.len]
    }
}

/// The 3-vector of scan `i` in row `t` of a `rows × 3n` matrix.
fn part(k: &DMatrix<f64>, t: usize, i: usize) -> Vector3<f64> {
    Vector3::new(k[(t, 3 * i)], k[(t, 3 * i + 1)], k[(t, 3 * i + 2)])
}

/// The sparse part `BᵀB = Σ_rows b bᵀ`: its diagonal blocks and, for the scans two rows join,
/// its off-diagonal blocks (`(i, j)` with `i < j`).
struct SparseGram {
    diag: Vec<Matrix3<f64>>,
    off: std::collections::BTreeMap<(usize, usize), Matrix3<f64>>,
}

impl SparseGram {
    fn of(n: usize, loads: &[Load]) -> SparseGram {
        let mut g = SparseGram {
            diag: vec![Matrix3::zeros(); n],
            off: Default::default(),
        };
        for l in loads {
            for (x, &(i, li)) in l.terms().iter().enumerate() {
                g.diag[i] += li * li.transpose();
                for &(j, lj) in &l.terms()[x + 1..] {
                    let (key, m) = if i < j {
                        ((i, j), li * lj.transpose())
                    } else {
                        ((j, i), lj * li.transpose())
                    };
                    *g.off.entry(key).or_insert_with(Matrix3::zeros) += m;
                }
            }
        }
        g
    }

    fn block(&self, i: usize, j: usize) -> Matrix3<f64> {
        match i.cmp(&j) {
            std::cmp::Ordering::Equal => self.diag[i],
            std::cmp::Ordering::Less => self.off.get(&(i, j)).copied().unwrap_or_default(),
            std::cmp::Ordering::Greater => self
                .off
                .get(&(j, i))
                .map(|m| m.transpose())
                .unwrap_or_default(),
        }
    }

    fn frob2(&self) -> f64 {
        self.diag.iter().map(|m| m.norm_squared()).sum::<f64>()
            + 2.0 * self.off.values().map(|m| m.norm_squared()).sum::<f64>()
    }
}

/// The moments of `GᵀG = BᵀB + Kᵀ diag(d) K` that [`Sensitivity`] holds.
fn gram_moments(
    scans: &[ScanCentre],
    loads: &[Load],
    k: &DMatrix<f64>,
    d: &[f64],
) -> (Vec<Matrix3<f64>>, f64, f64, f64) {
    let n = scans.len();
    let sparse = SparseGram::of(n, loads);
    let low = |i: usize, j: usize| {
        let mut m = Matrix3::zeros();
        for (t, &dt) in d.iter().enumerate() {
            m += part(k, t, i) * part(k, t, j).transpose() * dt;
        }
        m
    };
    let diag: Vec<Matrix3<f64>> = (0..n).map(|i| sparse.diag[i] + low(i, i)).collect();
    let mut group_trace = 0.0;
    for g in pose_groups(scans) {
        for &i in &g {
            for &j in g.iter().filter(|&&j| j != i) {
                group_trace += (sparse.block(i, j) + low(i, j)).trace();
            }
        }
    }
    let trace = diag.iter().map(|m| m.trace()).sum();
    // ‖BᵀB + L‖² = ‖BᵀB‖² + 2 Σ_rows bᵀ L b + ‖L‖², L = Kᵀ D K: bᵀ L b = Σ_t d_t (k_tᵀ b)² and
    // ‖L‖² = Σ_st d_s d_t (k_s · k_t)²
    let mut cross = 0.0;
    for l in loads {
        for (t, &dt) in d.iter().enumerate() {
            let kb: f64 = l
                .terms()
                .iter()
                .map(|&(i, li)| part(k, t, i).dot(&li))
                .sum();
            cross += dt * kb * kb;
        }
    }
    let gram = k * k.transpose();
    let mut low2 = 0.0;
    for (s, &ds) in d.iter().enumerate() {
        for (t, &dt) in d.iter().enumerate() {
            low2 += ds * dt * gram[(s, t)] * gram[(s, t)];
        }
    }
    let frob2 = sparse.frob2() + 2.0 * cross + low2;
    (diag, group_trace, trace, frob2)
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
    let mut loads = Vec::with_capacity(m);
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
        loads.push(Load::pair(a, b, u * w));
        for c in 0..p {
            let g = row[c] * scales[c] * w;
            jw[(r, c)] = g;
            for q in 0..3 {
                k[(c, 3 * b + q)] += g * w * u[q];
                k[(c, 3 * a + q)] -= g * w * u[q];
            }
        }
    }
    finish(fit.rank, jw, &k, &loads, None, chi2, scans, ridge)
}

/// [`Sensitivity`] from the weighted Jacobian `jw` (rows × p), `K = J_wᵀ W^½ A` (p × 3n), the
/// rows' loads on the scan errors and, for positions, the frames' part of `GᵀG`: `−K_qᵀ K_q`
/// with `K_q = Qᵀ W^½ A` (`Q` an orthonormal basis of the weighted frame motions, which the
/// profiled Jacobian is orthogonal to).
#[expect(
    clippy::too_many_arguments,
    reason = "the parts of one computation, each named"
)]
fn finish(
    fit_rank: usize,
    jw: DMatrix<f64>,
    k: &DMatrix<f64>,
    loads: &[Load],
    frames: Option<&DMatrix<f64>>,
    chi2: f64,
    scans: &[ScanCentre],
    ridge: f64,
) -> Sensitivity {
    let p = jw.ncols();
    let spec = crate::identifiability::Spectrum::new(jw);
    let rank = fit_rank.min(p);
    let vk = spec.v.columns(0, rank).into_owned();
    let s: Vec<f64> = (0..rank).map(|j| spec.sigma[j]).collect();
    // P = V_k (S² + μ)⁻¹ V_kᵀ, S_J = J_wᵀ J_w = V S² Vᵀ
    let pinv = DMatrix::from_diagonal(&DVector::from_iterator(
        rank,
        s.iter().map(|x| 1.0 / (x * x + ridge)),
    ));
    let vtk = vk.transpose() * k; // rank × 3n
    let h = &vk * (&pinv * &vtk);
    // GᵀG = BᵀB − KᵀH − HᵀK + Hᵀ S_J H; in the V_k basis KᵀH = (V_kᵀK)ᵀ P (V_kᵀK) and
    // Hᵀ S_J H = (V_kᵀK)ᵀ P S² P (V_kᵀK): GᵀG = BᵀB + (V_kᵀK)ᵀ D (V_kᵀK), D = −2P + P S² P
    let mut d: Vec<f64> = s
        .iter()
        .map(|x| {
            let q = 1.0 / (x * x + ridge);
            -2.0 * q + x * x * q * q
        })
        .collect();
    let low = match frames {
        None => vtk,
        Some(kq) => {
            d.extend(std::iter::repeat_n(-1.0, kq.nrows()));
            let mut both = DMatrix::zeros(vtk.nrows() + kq.nrows(), vtk.ncols());
            both.rows_mut(0, vtk.nrows()).copy_from(&vtk);
            both.rows_mut(vtk.nrows(), kq.nrows()).copy_from(kq);
            both
        }
    };
    let (diag, group_trace, trace, frob2) = gram_moments(scans, loads, &low, &d);
    Sensitivity {
        h,
        h_frames: None,
        diag,
        group_trace,
        trace,
        frob2,
        chi2,
        v: vk,
        sigma: s,
    }
}

/// [`sensitivity`] of a fit to positions ([`crate::identify::identify_positions`]): the rows
/// are each kept scan's three coordinates, the profiled Jacobian's, and the frames'
/// motions are taken out of the residual (`Q` in [`finish`]); also the frames' own error
/// `H_f = M⁺ J_fᵀ W (A − J_w H)` (`M = J_fᵀ W J_f`), for their σ.
pub(super) fn sensitivity_positions(
    nominal: &Robot,
    fit: &Identification,
    scans: &[ScanCentre],
    train: &[usize],
    data: &[Position],
    ridge: f64,
) -> Sensitivity {
    let scales = model::column_scales(nominal);
    let p = scales.len();
    let n = scans.len();
    let obs = Positions::new(nominal, data).expect("checked by the fit");
    let parts = obs.frame_parts(&fit.robot, &fit.reference, &scales);
    let m = 3 * data.len();
    let mut r = vec![0.0; m];
    obs.residuals_at(&fit.robot, &mut r);
    let mut jw = DMatrix::<f64>::zeros(m, p);
    let mut k = DMatrix::<f64>::zeros(p, 3 * n);
    let mut loads = Vec::with_capacity(m);
    let mut chi2 = 0.0;
    let n_frames = parts.coupling.len();
    let mut kq = DMatrix::<f64>::zeros(6 * n_frames, 3 * n);
    let mut hf = DMatrix::<f64>::zeros(6 * n_frames, 3 * n);
    for (i, (&sc, d)) in train.iter().zip(data).enumerate() {
        let w = 1.0 / d.sigma.expect("calibrate sets σ");
        let rows = parts.projected(i, d.frame);
        for c in 0..3 {
            let row = 3 * i + c;
            chi2 += (r[row] * w).powi(2);
            for col in 0..p {
                let g = rows[(c, col)] * w;
                jw[(row, col)] = g;
                k[(col, 3 * sc + c)] += g * w;
            }
            let mut e = Vector3::zeros();
            e[c] = w;
            loads.push(Load::point(sc, e));
        }
        // K_q = Qᵀ W^½ A and M⁻¹ J_fᵀ W A = R⁻¹ Qᵀ W^½ A, at this scan's columns
        let qt = parts.basis[i].transpose() * w; // 6 × 3
        kq.view_mut((6 * d.frame, 3 * sc), (6, 3)).copy_from(&qt);
        hf.view_mut((6 * d.frame, 3 * sc), (6, 3))
            .copy_from(&(parts.coupling[d.frame].r_inv * qt));
    }
    let mut sens = finish(fit.rank, jw, &k, &loads, Some(&kq), chi2, scans, ridge);
    for (f, c) in parts.coupling.iter().enumerate() {
        let moved = &c.coupling * &sens.h;
        let mut block = hf.rows_mut(6 * f, 6);
        block -= moved;
        // from motions about the frame's centre to motions about its origin: v = v_c + c × ω
        let mut about_origin = Matrix6::identity();
        about_origin
            .fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&crate::se3::hat(&c.centre));
        let moved = DMatrix::from_column_slice(6, 6, about_origin.as_slice()) * &block;
        block.copy_from(&moved);
    }
    sens.h_frames = Some(hf);
    sens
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
    let t_m: f64 = scans
        .iter()
        .zip(&sens.diag)
        .map(|(s, b)| (s.covariance * b).trace())
        .sum();
    let t_p = sens.trace + sens.group_trace;
    let dof = if sens.frob2 > 0.0 {
        t_p * t_p / sens.frob2
    } else {
        0.0
    };
    ((sens.chi2 - t_m) / t_p.max(1e-300), dof)
}

/// Parameter covariance (scaled coordinates): `H Σ_e Hᵀ`, Σ_e with blocks `Σᵢ + s² I` and `s² I`
/// between the markers of one scan ([`pose_groups`]).
pub(super) fn sandwich(h: &DMatrix<f64>, scans: &[ScanCentre], s2: f64) -> DMatrix<f64> {
    let p = h.nrows();
    let mut c = DMatrix::<f64>::zeros(p, p);
    for (i, s) in scans.iter().enumerate() {
        let hb = h.columns(3 * i, 3);
        let e = s.covariance + Matrix3::identity() * s2;
        let em = DMatrix::from_fn(3, 3, |x, y| e[(x, y)]);
        c += hb * em * hb.transpose();
    }
    for g in pose_groups(scans) {
        for &i in &g {
            for &j in g.iter().filter(|&&j| j != i) {
                c += h.columns(3 * i, 3) * h.columns(3 * j, 3).transpose() * s2;
            }
        }
    }
    c
}

/// Repeatability from the repeated poses alone (a moment estimate, centre noise removed): the
/// variance per coordinate, if any pose is repeated, and its degrees of freedom.
pub(super) fn repeat_variance(scans: &[ScanCentre], comparable: &Comparable) -> (Option<f64>, f64) {
    let (mut dev2, mut meas, mut repeat_dof) = (0.0, 0.0, 0.0);
    for g in &repeat_groups(scans, comparable) {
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
        let data = pb.train(None, s2);
        let fit = data.identify(pb.nominal, &start, &fit_opts)?;
        pb.progress.tick();
        let sens = data.sensitivity(pb, &fit, 0.0);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::identify::IdentifyOptions;
    use crate::robot::Marker;
    use crate::synthetic::{perturbed, random_config};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The sorted search finds the groups the pairwise comparison of every two scans finds:
    /// repeats in any order, angles that differ by whole turns, first joints at ±π.
    #[test]
    fn repeat_groups_equal_the_pairwise_search() {
        use std::f64::consts::{PI, TAU};
        let brute = |thetas: &[Vec<f64>]| {
            let wrap = |t: f64| {
                let w = t.rem_euclid(TAU);
                if w > PI {
                    w - TAU
                } else {
                    w
                }
            };
            let same =
                |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (wrap(x - y)).abs() < 1e-9);
            let mut groups: Vec<Vec<usize>> = Vec::new();
            for (i, t) in thetas.iter().enumerate() {
                match groups.iter_mut().find(|g| same(&thetas[g[0]], t)) {
                    Some(g) => g.push(i),
                    None => groups.push(vec![i]),
                }
            }
            groups.retain(|g| g.len() > 1);
            groups
        };
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for round in 0..20 {
            let poses: Vec<Vec<f64>> = (0..30)
                .map(|k| {
                    let first = match k % 5 {
                        0 => PI,
                        1 => -PI + 1e-12,
                        _ => rng.random_range(-PI..PI),
                    };
                    let mut t = vec![first];
                    t.extend((0..3).map(|_| rng.random_range(-PI..PI)));
                    t
                })
                .collect();
            let thetas: Vec<Vec<f64>> = (0..200)
                .map(|_| {
                    let mut t = poses[rng.random_range(0..poses.len())].clone();
                    if rng.random_bool(0.3) {
                        t[0] += TAU; // a whole turn: the same pose
                    }
                    if rng.random_bool(0.1) {
                        t[2] += 1e-6; // another pose
                    }
                    t
                })
                .collect();
            assert_eq!(repeat_groups_of(&thetas), brute(&thetas), "round {round}");
        }
    }

    /// The moments of `GᵀG` from the sparse and low-rank parts equal those of the dense
    /// `G = (I − J_w P J_wᵀ) W^½ A` built row by row, with and without a Tikhonov term, with two
    /// markers a pose (the blocks between them).
    #[test]
    #[expect(
        clippy::too_many_lines,
        reason = "a test: one scene, the dense matrix built row by row, and the comparisons"
    )]
    fn sensitivity_moments_match_the_dense_matrix() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut nominal = crate::presets::youbot();
        nominal.markers.push(Marker {
            name: "m2".into(),
            point: nominal.tool + Vector3::new(20.0, -10.0, 5.0),
        });
        let truth = perturbed(&mut rng, &nominal, 0.003, 0.5);
        let mut scans = Vec::new();
        for _ in 0..9 {
            let theta = random_config(&mut rng, &nominal);
            for marker in 0..2 {
                let c: f64 = rng.random_range(0.0..0.01);
                scans.push(ScanCentre {
                    theta: theta.clone(),
                    centre: truth.marker_at(&theta, marker)
                        + Vector3::from_fn(|_, _| rng.random_range(-0.05..0.05)),
                    covariance: Matrix3::identity() * c,
                    frame: 0,
                    marker,
                });
            }
        }
        let n = scans.len();
        let pairs: Vec<(usize, usize)> = (0..n)
            .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
            .filter(|&(i, j)| scans[i].marker == scans[j].marker)
            .collect();
        let s2 = 0.02f64.powi(2);
        let data = measurements(&scans, &pairs, s2, 1e-18);
        let fit =
            crate::identify::identify_from(&nominal, &nominal, &data, &IdentifyOptions::default())
                .unwrap();
        for ridge in [0.0, 0.5] {
            let sens = sensitivity(&nominal, &fit, &scans, &pairs, &data, ridge);
            // the dense reference
            let scales = model::column_scales(&nominal);
            let p = scales.len();
            let mut dm = DistanceModel::new_in(&fit.robot, Some(&fit.reference));
            let mut row = vec![0.0; p];
            let (m, n3) = (pairs.len(), 3 * n);
            let mut jw = DMatrix::<f64>::zeros(m, p);
            let mut b = DMatrix::<f64>::zeros(m, n3);
            for (r, (&(i, j), d)) in pairs.iter().zip(&data).enumerate() {
                let w = 1.0 / d.sigma.unwrap();
                dm.distance_and_row_marker(&d.theta_a, &d.theta_b, d.marker, &mut row);
                for c in 0..p {
                    jw[(r, c)] = row[c] * scales[c] * w;
                }
                let u = (scans[j].centre - scans[i].centre).normalize();
                for q in 0..3 {
                    b[(r, 3 * j + q)] = w * u[q];
                    b[(r, 3 * i + q)] = -w * u[q];
                }
            }
            let vk = &sens.v;
            let pinv = DMatrix::from_diagonal(&DVector::from_iterator(
                sens.sigma.len(),
                sens.sigma.iter().map(|x| 1.0 / (x * x + ridge)),
            ));
            let proj = &jw * vk * &pinv * vk.transpose() * jw.transpose();
            let g = (DMatrix::<f64>::identity(m, m) - proj) * &b;
            let gtg = g.transpose() * &g;
            let scale = gtg.amax();
            let close = |a: f64, e: f64, what: &str| {
                assert!(
                    (a - e).abs() <= 1e-9 * scale.max(e.abs()),
                    "{what} (ridge {ridge}): {a} vs {e}"
                );
            };
            close(sens.trace, gtg.trace(), "trace");
            close(sens.frob2, gtg.norm_squared(), "Frobenius norm");
            for i in 0..n {
                let blk = gtg.fixed_view::<3, 3>(3 * i, 3 * i).into_owned();
                assert!((sens.diag[i] - blk).amax() <= 1e-9 * scale, "block {i}");
            }
            let mut group = 0.0;
            for gr in pose_groups(&scans) {
                for &i in &gr {
                    for &j in gr.iter().filter(|&&j| j != i) {
                        group += gtg.fixed_view::<3, 3>(3 * i, 3 * j).trace();
                    }
                }
            }
            assert!(pose_groups(&scans).len() == 9);
            close(sens.group_trace, group, "pose-group trace");
        }
    }
}
