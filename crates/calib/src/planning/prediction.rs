//! The linearized covariance of the identified parameters and the held-out distance RMS it
//! implies, from per-scan marker and joint noise.

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use super::loads::{extend_row, joint_columns, Loads};
use super::{Layout, Pairing, Prediction};
use crate::gravity::GravityModel;
use crate::identifiability::Spectrum;
use crate::model::{self, DistanceModel};
use crate::robot::Robot;

/// `∂p/∂θᵢ` of marker point `marker` at `theta` for the joint noise: a prismatic joint's value
/// is a length, so its repeatability is not the angle `joint_sigma`, and it adds no column (the
/// noise model estimates what remains from the residuals).
fn noise_columns(robot: &Robot, theta: &[f64], marker: usize) -> Vec<Vector3<f64>> {
    let mut cols = joint_columns(robot, theta, marker);
    for (c, j) in cols.iter_mut().zip(&robot.joints) {
        if j.is_prismatic() {
            *c = Vector3::zeros();
        }
    }
    cols
}

/// Covariance (mm²) of the measured marker centre of one scan: `σ² I + σ_θ² J_θ J_θᵀ`.
fn scan_covariance(robot: &Robot, theta: &[f64], noise: f64, joint: f64) -> Matrix3<f64> {
    marker_covariance(robot, theta, 0, noise, joint)
}

/// [`scan_covariance`] of marker point `marker`.
fn marker_covariance(
    robot: &Robot,
    theta: &[f64],
    marker: usize,
    noise: f64,
    joint: f64,
) -> Matrix3<f64> {
    let cols = noise_columns(robot, theta, marker);
    let mut c = Matrix3::identity() * (noise * noise);
    for col in cols {
        c += col * col.transpose() * (joint * joint);
    }
    c
}

/// Standard deviation (mm) of the measured distance between the marker centres at `a` and `b`
/// under the noise model of [`predict`]: `sqrt(uᵀ (Σ_a + Σ_b) u)`, `Σ = σ² I + σ_θ² J_θ J_θᵀ`
/// (the weight `1/σ²` the pipeline gives the pair). 0 when the two marker positions coincide.
pub fn distance_std(
    robot: &Robot,
    a: &[f64],
    b: &[f64],
    noise_sigma: f64,
    joint_sigma: f64,
) -> f64 {
    let d = robot.tool_point(b) - robot.tool_point(a);
    let l = d.norm();
    if l == 0.0 {
        return 0.0;
    }
    let u = d / l;
    let c = scan_covariance(robot, a, noise_sigma, joint_sigma)
        + scan_covariance(robot, b, noise_sigma, joint_sigma);
    (u.transpose() * c * u)[(0, 0)].max(0.0).sqrt()
}

struct PairRows {
    /// (point a, point b) index: scan × markers + marker
    idx: Vec<(usize, usize)>,
    /// scaled Jacobian rows
    rows: Vec<Vec<f64>>,
    /// unit vectors from a to b
    u: Vec<Vector3<f64>>,
    /// variance of the measured distance
    var: Vec<f64>,
}

/// A robot's masses and the loaded joints whose compliance the prediction includes.
#[derive(Clone, Copy)]
struct Compliant<'a> {
    gravity: &'a GravityModel,
    loads: &'a Loads,
}

/// The rows of the pairs `layout` forms, one per marker point (`cov[s × markers + m]`: the
/// covariance of scan s's marker m), each followed by the compliance columns of `compliant`.
fn pair_rows(
    robot: &Robot,
    dm: &mut DistanceModel,
    configurations: &[Vec<f64>],
    cov: &[Matrix3<f64>],
    layout: Layout,
    compliant: Option<Compliant<'_>>,
) -> PairRows {
    let nm = robot.n_markers();
    let scales = model::column_scales(robot);
    let p = scales.len();
    let nc = compliant.map_or(0, |c| c.loads.joints.len());
    let columns = compliant.map(|c| c.loads.all_columns(robot, c.gravity, configurations));
    let mut out = PairRows {
        idx: vec![],
        rows: vec![],
        u: vec![],
        var: vec![],
    };
    let mut row = vec![0.0; p];
    for (i, j) in layout.index_pairs(configurations.len()) {
        let (a, b) = (&configurations[i], &configurations[j]);
        let (sa, sb) = (dm.cache(a), dm.cache(b));
        for mk in 0..nm {
            let d = dm.distance_and_row_marker(a, b, mk, &mut row);
            if d <= 1e-9 {
                continue;
            }
            let u = (dm.marker_point_sc(&sb, mk) - dm.marker_point_sc(&sa, mk)) / d; // eq. (19)
            let (pa, pb) = (i * nm + mk, j * nm + mk);
            out.var
                .push((u.transpose() * (cov[pa] + cov[pb]) * u)[(0, 0)]);
            let mut full: Vec<f64> = row.iter().zip(&scales).map(|(x, s)| x * s).collect();
            if let Some(cols) = &columns {
                full.resize(p + nc, 0.0);
                extend_row(&mut full[p..], &u, &cols[i][mk], &cols[j][mk]);
            }
            out.rows.push(full);
            out.u.push(u);
            out.idx.push((pa, pb));
        }
    }
    out
}

/// The covariance of every marker point of every configuration, configuration by configuration.
fn marker_covariances(
    robot: &Robot,
    configs: &[Vec<f64>],
    noise_sigma: f64,
    joint_sigma: f64,
) -> Vec<Matrix3<f64>> {
    let nm = robot.n_markers();
    configs
        .iter()
        .flat_map(|t| {
            (0..nm).map(move |mk| marker_covariance(robot, t, mk, noise_sigma, joint_sigma))
        })
        .collect()
}

/// The predicted distance RMS on the held-out pairs.
struct HeldOut {
    /// with the sandwich covariance of the parameters
    rms_full: f64,
    /// with the parameters' errors taken as independent of the pairs' noise
    rms_independent: f64,
    /// the measurement noise alone
    rms_measurement: f64,
    /// held-out pairs
    pairs: usize,
}

impl HeldOut {
    /// The pairs `pairing` forms among `validation` (one station), each predicted with the
    /// parameter covariances `(c_full, c_ind)` and the noise `(noise_sigma, joint_sigma)`.
    fn predict(
        robot: &Robot,
        dm: &mut DistanceModel,
        validation: &[Vec<f64>],
        pairing: Pairing,
        (noise_sigma, joint_sigma): (f64, f64),
        (c_full, c_ind): (&DMatrix<f64>, &DMatrix<f64>),
        compliant: Option<Compliant<'_>>,
    ) -> HeldOut {
        let vcov = marker_covariances(robot, validation, noise_sigma, joint_sigma);
        let val = pair_rows(
            robot,
            dm,
            validation,
            &vcov,
            Layout::single(pairing, validation.len()),
            compliant,
        );
        let nv = val.rows.len();
        let (mut s_full, mut s_ind, mut s_meas) = (0.0, 0.0, 0.0);
        for (g, var) in val.rows.iter().zip(&val.var) {
            let g = DVector::from_column_slice(g);
            s_full += (g.transpose() * c_full * &g)[(0, 0)] + var;
            s_ind += (g.transpose() * c_ind * &g)[(0, 0)] + var;
            s_meas += var;
        }
        let rms = |s: f64| {
            if nv > 0 {
                (s / nv as f64).sqrt()
            } else {
                f64::NAN
            }
        };
        HeldOut {
            rms_full: rms(s_full),
            rms_independent: rms(s_ind),
            rms_measurement: rms(s_meas),
            pairs: nv,
        }
    }
}

/// `B = Jᵀ W D` (p × 3N, N measured points): how each measured point moves the weighted normal
/// equations; `d l_r = u_rᵀ (e_b − e_a)` (eq. 19).
fn weighted_sensitivity(train: &PairRows, w: &[f64], p: usize, n: usize) -> DMatrix<f64> {
    let mut b = DMatrix::<f64>::zeros(p, 3 * n);
    for (r, &wr) in w.iter().enumerate() {
        let (ia, ib) = train.idx[r];
        let u = train.u[r];
        for c in 0..p {
            let g = train.rows[r][c] * wr;
            for k in 0..3 {
                b[(c, 3 * ib + k)] += g * u[k];
                b[(c, 3 * ia + k)] -= g * u[k];
            }
        }
    }
    b
}

/// The 3M × 3M covariance of one scan's M marker points: they share its joint errors
/// (σ_θ² J_m J_m'ᵀ between markers m, m'), their instrument noise is independent.
fn scan_noise(robot: &Robot, theta: &[f64], noise_sigma: f64, joint_sigma: f64) -> DMatrix<f64> {
    let nm = robot.n_markers();
    let cols: Vec<Vec<Vector3<f64>>> = (0..nm).map(|mk| noise_columns(robot, theta, mk)).collect();
    DMatrix::from_fn(3 * nm, 3 * nm, |i, j| {
        let (mi, mj) = (i / 3, j / 3);
        let joint: f64 = cols[mi]
            .iter()
            .zip(&cols[mj])
            .map(|(a, b)| a[i % 3] * b[j % 3])
            .sum();
        let own = if i == j {
            noise_sigma * noise_sigma
        } else {
            0.0
        };
        own + joint_sigma * joint_sigma * joint
    })
}

/// Expected accuracy of calibrating `robot` from scans at `configurations` (rad) paired by
/// `pairing`, each marker centre measured with isotropic noise `noise_sigma` (mm per coordinate)
/// and each configuration reached with joint repeatability `joint_sigma` (rad per joint), the
/// distances weighted by `1/var` as the pipeline does; validated on the pairs `pairing` forms
/// among the held-out `validation` configurations. Linearized at the nominal robot; see
/// [`Prediction`] and `docs/planning.md`.
pub fn predict(
    robot: &Robot,
    configurations: &[Vec<f64>],
    pairing: Pairing,
    noise_sigma: f64,
    joint_sigma: f64,
    validation: &[Vec<f64>],
) -> Prediction {
    let layout = Layout::single(pairing, configurations.len());
    predict_in(
        robot,
        configurations,
        layout,
        noise_sigma,
        joint_sigma,
        validation,
    )
}

/// [`predict`] with the training pairs of `layout` (stations) and every marker point of the robot
/// measured in each pair (the markers of one scan treated as independent measurements); the
/// held-out pairs are `layout.pairing` among `validation` in one station.
pub fn predict_in(
    robot: &Robot,
    configurations: &[Vec<f64>],
    layout: Layout,
    noise_sigma: f64,
    joint_sigma: f64,
    validation: &[Vec<f64>],
) -> Prediction {
    predict_loaded(
        robot,
        configurations,
        layout,
        (noise_sigma, joint_sigma),
        validation,
        None,
    )
}

/// [`predict_in`] of a robot whose loaded joints give way under gravity (`gravity`: its masses,
/// docs/model.md section 8): the compliance of every joint whose torque varies over the
/// `configurations` is estimated with the geometry (the family `geometry+compliance`), so the
/// parameters' covariance, the held-out distances (predicted on the deflected model) and
/// [`Prediction::compliance_std`] include it. `None`: [`predict_in`].
pub fn predict_loaded(
    robot: &Robot,
    configurations: &[Vec<f64>],
    layout: Layout,
    (noise_sigma, joint_sigma): (f64, f64),
    validation: &[Vec<f64>],
    gravity: Option<&GravityModel>,
) -> Prediction {
    let loads = gravity.and_then(|g| Loads::new(robot, g, configurations));
    let compliant = gravity
        .zip(loads.as_ref())
        .map(|(gravity, loads)| Compliant { gravity, loads });
    let p0 = model::n_params(robot);
    let mut scales = model::column_scales(robot);
    if let Some(l) = &loads {
        scales.extend(&l.scale);
    }
    let p = scales.len();
    let mut dm = DistanceModel::new(robot);
    let nm = robot.n_markers();
    let cov = marker_covariances(robot, configurations, noise_sigma, joint_sigma);
    let train = pair_rows(robot, &mut dm, configurations, &cov, layout, compliant);
    let m = train.rows.len();
    // weights 1/var (unit weights when there is no noise at all)
    let w: Vec<f64> = train
        .var
        .iter()
        .map(|&v| if v > 0.0 { 1.0 / v } else { 1.0 })
        .collect();
    let mut c_full = DMatrix::<f64>::zeros(p, p); // sandwich covariance, scaled coordinates
    let mut c_ind = DMatrix::<f64>::zeros(p, p); // (JᵀWJ)⁺
    let mut rank = 0;
    // a compliance the scans do not fix (its column in the null space: e.g. the marker on the
    // last joint's axis) has no σ in the minimum-norm gauge; it is reported as infinite
    let mut fixed = vec![false; p];
    if m > 0 {
        let jw = DMatrix::from_fn(m, p, |r, c| train.rows[r][c] * w[r].sqrt());
        let spec = Spectrum::new(jw);
        rank = spec.rank().0;
        // P = V_k Σ_k⁻² V_kᵀ = (JᵀWJ)⁺
        let vk = spec.v.columns(0, rank).into_owned();
        for (c, f) in fixed.iter_mut().enumerate() {
            *f = vk.row(c).norm_squared() > 1.0 - 1e-6;
        }
        let inv: DVector<f64> =
            DVector::from_fn(rank, |i, _| 1.0 / (spec.sigma[i] * spec.sigma[i]));
        let pinv = &vk * DMatrix::from_diagonal(&inv) * vk.transpose();
        let b = weighted_sensitivity(&train, &w, p, cov.len());
        // B Σ_e Bᵀ with Σ_e block-diagonal, one 3M × 3M block per scan: the M marker points of
        // a scan share its joint errors (σ_θ² J_m J_m'ᵀ between markers m, m'), their
        // instrument noise is independent
        let mut mid = DMatrix::<f64>::zeros(p, p);
        for (s, t) in configurations.iter().enumerate() {
            let sc = scan_noise(robot, t, noise_sigma, joint_sigma);
            let bs = b.columns(3 * nm * s, 3 * nm);
            mid += bs * sc * bs.transpose();
        }
        c_full = &pinv * mid * &pinv;
        c_ind = pinv;
    }
    let std: Vec<f64> = (0..p)
        .map(|c| c_full[(c, c)].max(0.0).sqrt() * scales[c])
        .collect();
    let held_out = HeldOut::predict(
        robot,
        &mut dm,
        validation,
        layout.pairing,
        (noise_sigma, joint_sigma),
        (&c_full, &c_ind),
        compliant,
    );
    Prediction {
        parameter_std: std[..p0].to_vec(),
        compliance_joints: loads.map(|l| l.joints).unwrap_or_default(),
        compliance_std: (p0..p)
            .map(|c| if fixed[c] { std[c] } else { f64::INFINITY })
            .collect(),
        validation_rms: held_out.rms_full,
        validation_rms_independent: held_out.rms_independent,
        measurement_rms: held_out.rms_measurement,
        validation_pairs: held_out.pairs,
        rank,
    }
}
