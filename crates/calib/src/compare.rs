//! Has the robot changed? Two calibrations of one robot (two sessions, any scans, pairing or
//! instrument) tested against each other on what the data determine (docs/model.md, "Comparing
//! two calibrations").
//!
//! Each calibration gives its deviation from the nominal `x` and that estimate's covariance `C`
//! (the sandwich of its noise model), in the parameters of [`crate::model`]. Distances (or
//! positions in a frame of their own) cannot see a rigid motion of the whole robot, nor other
//! null directions of the Jacobian: the test leaves out every direction either calibration
//! could not determine, and the marker's point too (a marker mounted again, or another
//! instrument's target, is not a change of the robot) unless it is asked for. On the `m`
//! directions left (the columns of `W`), with `d = x_A − x_B`,
//!
//! ```text
//! T = (Wᵀd)ᵀ (Wᵀ(C_A + C_B)W)⁻¹ (Wᵀd)  ~  m·F(m, ν)  (χ²_m when ν is unknown)
//! ```
//!
//! under "no change", ν the degrees of freedom of the two noise estimates. Which joint moved: the
//! part of `T` that goes away when that joint's four parameters may differ too (its χ² drop, on
//! the directions it frees), each tested at `alpha / joints` (Bonferroni).
use nalgebra::{DMatrix, DVector, SymmetricEigen};

use crate::stats;

/// One calibration as the comparison reads it (identification.json `estimate`).
#[derive(Clone, Debug)]
pub struct Estimate {
    /// the parameters' names ([`crate::model::parameter_names`])
    pub names: Vec<String>,
    /// each parameter's joint (`None`: a marker's point)
    pub joint: Vec<Option<usize>>,
    /// each parameter's scale (scaled = natural / scale): mm for translations, mm per rad
    pub scales: Vec<f64>,
    /// the identified deviation from the nominal (mm, rad)
    pub deviation: Vec<f64>,
    /// its covariance (natural units)
    pub covariance: DMatrix<f64>,
    /// the identifiable combinations: unit vectors in scaled coordinates
    pub identifiable: Vec<Vec<f64>>,
    /// where the covariance comes from, and its degrees of freedom
    pub dof: Dof,
}

/// Where an estimate's covariance comes from, which sets the distribution of the statistic.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "kebab-case", tag = "source", content = "dof")]
pub enum Dof {
    /// known exactly: `T ~ χ²_m`
    Known,
    /// the model's covariance scaled by a noise variance estimated on ν dof: `T/m ~ F(m, ν)`
    Noise(f64),
    /// estimated itself on ν dof (a jackknife): Hotelling's `T (ν−m+1)/(ν m) ~ F(m, ν−m+1)`
    Jackknife(f64),
}

impl Dof {
    /// The two calibrations' together: a jackknife on either side makes the covariance an
    /// estimate (the dof add up), else the noise estimates' dof add up.
    fn of_two(a: Dof, b: Dof) -> Dof {
        let nu = |d: Dof| match d {
            Dof::Known => 0.0,
            Dof::Noise(n) | Dof::Jackknife(n) => n,
        };
        match (a, b) {
            (Dof::Jackknife(_), _) | (_, Dof::Jackknife(_)) => Dof::Jackknife(nu(a) + nu(b)),
            (Dof::Noise(x), Dof::Noise(y)) => Dof::Noise(x + y),
            _ => Dof::Known,
        }
    }
}

/// How to compare.
#[derive(Clone, Copy, Debug)]
pub struct CompareOptions {
    /// the false-alarm rate of "changed"
    pub alpha: f64,
    /// test the marker's point too (the same marker on the same mount in both sessions)
    pub marker: bool,
}

impl Default for CompareOptions {
    fn default() -> Self {
        CompareOptions {
            alpha: 0.05,
            marker: false,
        }
    }
}

/// Why two calibrations cannot be compared.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CompareError {
    /// not the same parameters (another robot, another number of markers)
    #[error("the calibrations have other parameters ({a} and {b}): not the same nominal robot and markers")]
    Parameters {
        /// A's count and first differing name
        a: String,
        /// B's
        b: String,
    },
    /// not the same nominal robot (the scales differ)
    #[error("the calibrations start from other nominal robots (the scale of `{0}` differs)")]
    Nominal(String),
    /// nothing both determine
    #[error("no direction is determined by both calibrations (and is not the marker's)")]
    Nothing,
    /// the covariances were estimated from too few poses for this many directions
    #[error("{dof} directions to test, but the covariances come from refits with {nu} degrees of freedom in all: more poses are needed")]
    TooFewPoses {
        /// directions tested
        dof: usize,
        /// the covariances' degrees of freedom
        nu: f64,
    },
}

/// A joint's share of the change.
#[derive(Clone, Debug, serde::Serialize)]
pub struct JointShare {
    /// the joint's index
    #[serde(rename = "index")]
    pub joint: usize,
    /// the part of `T` this joint's parameters explain
    pub chi2: f64,
    /// the directions they free
    pub dof: usize,
    /// its p-value (χ² or F on `dof`)
    pub p_value: f64,
    /// its two-sided normal equivalent
    pub sigma: f64,
    /// whether it is significant at `alpha / joints`
    pub significant: bool,
    /// the p-value of what is left of `T` with this joint free too (on the other directions)
    pub rest_p_value: f64,
    /// whether this joint alone explains the change: it is significant and what is left is not
    /// (at `alpha`)
    pub explains: bool,
    /// each of its parameters: (name, B − A, σ of the difference), natural units
    pub parameters: Vec<(String, f64, f64)>,
}

/// The combination that moved most: the direction of the largest standardized change.
#[derive(Clone, Debug, serde::Serialize)]
pub struct MovedCombination {
    /// (parameter name, weight in scaled coordinates), largest first, at most 4
    pub terms: Vec<(String, f64)>,
    /// B − A along it (scaled units: mm)
    pub change: f64,
    /// its σ
    pub std: f64,
}

/// The result of [`compare`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct Comparison {
    /// `p_value < alpha`
    pub changed: bool,
    /// the probability of a `T` this large or larger when nothing changed
    pub p_value: f64,
    /// the two-sided normal equivalent of `p_value`
    pub sigma: f64,
    /// the statistic `T`
    pub chi2: f64,
    /// the directions tested
    pub dof: usize,
    /// the covariance's source and degrees of freedom (the test's distribution)
    pub covariance: Dof,
    /// the false-alarm rate asked for
    pub alpha: f64,
    /// whether the marker's point was tested
    pub marker_tested: bool,
    /// the joints by their share, largest first
    pub joints: Vec<JointShare>,
    /// the combination that moved most
    pub moved: Option<MovedCombination>,
}

/// An orthonormal basis of the span of `vectors` (length `p` each): eigenvectors of `Σ v vᵀ`
/// above a relative threshold.
fn span(vectors: &[DVector<f64>], p: usize) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(p, p);
    for v in vectors {
        m += v * v.transpose();
    }
    let eig = SymmetricEigen::new(m);
    let top = eig.eigenvalues.iter().copied().fold(0.0, f64::max);
    let keep: Vec<usize> = (0..p)
        .filter(|&i| top > 0.0 && eig.eigenvalues[i] > 1e-8 * top)
        .collect();
    DMatrix::from_fn(p, keep.len(), |r, c| eig.eigenvectors[(r, keep[c])])
}

/// The orthonormal complement of `basis` (p × k, orthonormal columns) in R^p.
fn complement(basis: &DMatrix<f64>, p: usize) -> DMatrix<f64> {
    let projector = DMatrix::identity(p, p) - basis * basis.transpose();
    let eig = SymmetricEigen::new(projector);
    let keep: Vec<usize> = (0..p).filter(|&i| eig.eigenvalues[i] > 0.5).collect();
    DMatrix::from_fn(p, keep.len(), |r, c| eig.eigenvectors[(r, keep[c])])
}

/// `T` and its dof on the complement of `nuisance` (orthonormal columns): the squared
/// Mahalanobis length of `d` under `c` there, directions of (numerically) no variance left out.
fn statistic(
    d: &DVector<f64>,
    c: &DMatrix<f64>,
    nuisance: &DMatrix<f64>,
) -> (f64, usize, DVector<f64>) {
    let p = d.len();
    let w = complement(nuisance, p);
    if w.ncols() == 0 {
        return (0.0, 0, DVector::zeros(p));
    }
    let cw = w.transpose() * c * &w;
    let dw = w.transpose() * d;
    let eig = SymmetricEigen::new(cw);
    let top = eig.eigenvalues.iter().copied().fold(0.0, f64::max);
    let mut t = 0.0;
    let mut dof = 0;
    // C⁻¹d in W's coordinates: the direction of the largest standardized change
    let mut g = DVector::zeros(dw.len());
    for i in 0..eig.eigenvalues.len() {
        let l = eig.eigenvalues[i];
        if top > 0.0 && l > 1e-12 * top {
            let u = eig.eigenvectors.column(i);
            let z = u.dot(&dw);
            t += z * z / l;
            g += u * (z / l);
            dof += 1;
        }
    }
    (t, dof, &w * g)
}

/// The p-value of `t` on `dof` directions under `covariance`'s distribution (1 where it has
/// too few degrees of freedom to say anything).
fn p_value(t: f64, dof: usize, covariance: Dof) -> f64 {
    if dof == 0 {
        return 1.0;
    }
    let m = dof as f64;
    match covariance {
        Dof::Noise(nu) if nu.is_finite() && nu > 0.0 => stats::f_sf(t / m, m, nu),
        Dof::Jackknife(nu) => {
            let d2 = nu - m + 1.0;
            if d2 < 1.0 {
                return 1.0;
            }
            stats::f_sf(t * d2 / (nu * m), m, d2)
        }
        _ => stats::chi2_sf(t, m),
    }
}

/// Whether calibration `b` differs from calibration `a` beyond their uncertainty.
pub fn compare(
    a: &Estimate,
    b: &Estimate,
    opts: &CompareOptions,
) -> Result<Comparison, CompareError> {
    let p = a.names.len();
    if a.names != b.names {
        let k = a
            .names
            .iter()
            .zip(&b.names)
            .position(|(x, y)| x != y)
            .unwrap_or(p.min(b.names.len()));
        let name = |n: &[String]| {
            format!(
                "{} parameters, #{k} `{}`",
                n.len(),
                n.get(k).map_or("", String::as_str)
            )
        };
        return Err(CompareError::Parameters {
            a: name(&a.names),
            b: name(&b.names),
        });
    }
    if let Some(k) =
        (0..p).find(|&k| (a.scales[k] - b.scales[k]).abs() > 1e-9 * a.scales[k].abs().max(1.0))
    {
        return Err(CompareError::Nominal(a.names[k].clone()));
    }
    let s = &a.scales;
    let d = DVector::from_fn(p, |k, _| (b.deviation[k] - a.deviation[k]) / s[k]);
    let c = DMatrix::from_fn(p, p, |i, j| {
        (a.covariance[(i, j)] + b.covariance[(i, j)]) / (s[i] * s[j])
    });
    // what either calibration could not determine, and the marker's point unless tested
    let mut nuisance: Vec<DVector<f64>> = Vec::new();
    for e in [a, b] {
        let v: Vec<DVector<f64>> = e
            .identifiable
            .iter()
            .map(|v| DVector::from_column_slice(v))
            .collect();
        let null = complement(&span(&v, p), p);
        nuisance.extend(null.column_iter().map(|c| c.into_owned()));
    }
    let unit = |k: usize| DVector::from_fn(p, |i, _| if i == k { 1.0 } else { 0.0 });
    if !opts.marker {
        nuisance.extend((0..p).filter(|&k| a.joint[k].is_none()).map(unit));
    }
    let base = span(&nuisance, p);
    let (t, dof, direction) = statistic(&d, &c, &base);
    if dof == 0 {
        return Err(CompareError::Nothing);
    }
    let covariance = Dof::of_two(a.dof, b.dof);
    if let Dof::Jackknife(nu) = covariance {
        if nu - (dof as f64) + 1.0 < 1.0 {
            return Err(CompareError::TooFewPoses { dof, nu });
        }
    }
    let p_value = p_value(t, dof, covariance);
    let joints = joint_shares(a, &d, &c, &nuisance, (t, dof), covariance, opts.alpha);
    Ok(Comparison {
        changed: p_value < opts.alpha,
        p_value,
        sigma: stats::sigma_of_p(p_value),
        chi2: t,
        dof,
        covariance,
        alpha: opts.alpha,
        marker_tested: opts.marker,
        joints,
        moved: moved(&a.names, &d, &c, &direction),
    })
}

/// Each joint's share: the drop of `T` when its parameters are free too.
fn joint_shares(
    a: &Estimate,
    d: &DVector<f64>,
    c: &DMatrix<f64>,
    nuisance: &[DVector<f64>],
    (t, dof): (f64, usize),
    covariance: Dof,
    alpha: f64,
) -> Vec<JointShare> {
    let p = d.len();
    let n_joints = a.joint.iter().flatten().max().map_or(0, |m| m + 1);
    let mut shares: Vec<JointShare> = (0..n_joints)
        .map(|j| {
            let own: Vec<usize> = (0..p).filter(|&k| a.joint[k] == Some(j)).collect();
            let mut free = nuisance.to_vec();
            free.extend(
                own.iter()
                    .map(|&k| DVector::from_fn(p, |i, _| if i == k { 1.0 } else { 0.0 })),
            );
            let (t_j, dof_j, _) = statistic(d, c, &span(&free, p));
            let (chi2, dof) = ((t - t_j).max(0.0), dof - dof_j.min(dof));
            let p_value = p_value(chi2, dof, covariance);
            let significant = dof > 0 && p_value < alpha / n_joints.max(1) as f64;
            let rest_p_value = self::p_value(t_j, dof_j, covariance);
            JointShare {
                joint: j,
                chi2,
                dof,
                p_value,
                sigma: stats::sigma_of_p(p_value),
                significant,
                rest_p_value,
                explains: significant && rest_p_value >= alpha,
                parameters: own
                    .iter()
                    .map(|&k| {
                        let s = a.scales[k];
                        (a.names[k].clone(), d[k] * s, c[(k, k)].max(0.0).sqrt() * s)
                    })
                    .collect(),
            }
        })
        .collect();
    shares.sort_by(|x, y| y.chi2.total_cmp(&x.chi2));
    shares
}

/// The combination along `direction` (scaled coordinates), with its change and σ.
fn moved(
    names: &[String],
    d: &DVector<f64>,
    c: &DMatrix<f64>,
    direction: &DVector<f64>,
) -> Option<MovedCombination> {
    let norm = direction.norm();
    if norm.is_nan() || norm <= 0.0 {
        return None;
    }
    let u = direction / norm;
    let mut terms: Vec<(String, f64)> = names.iter().cloned().zip(u.iter().copied()).collect();
    terms.sort_by(|x, y| y.1.abs().total_cmp(&x.1.abs()));
    terms.truncate(4);
    Some(MovedCombination {
        terms,
        change: u.dot(d),
        std: (u.transpose() * c * &u)[(0, 0)].max(0.0).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    /// A made-up calibration of `p` parameters (the last 3 a marker's, four a joint before):
    /// covariance `L Lᵀ`, the first two directions not identifiable.
    fn estimate(x: &[f64], l: &DMatrix<f64>) -> Estimate {
        let p = x.len();
        let mut identifiable: Vec<Vec<f64>> = Vec::new();
        for k in 2..p {
            identifiable.push((0..p).map(|i| if i == k { 1.0 } else { 0.0 }).collect());
        }
        Estimate {
            names: (0..p).map(|k| format!("p{k}")).collect(),
            joint: (0..p)
                .map(|k| if k + 3 >= p { None } else { Some(k / 4) })
                .collect(),
            scales: vec![1.0; p],
            deviation: x.to_vec(),
            covariance: l * l.transpose(),
            identifiable,
            dof: Dof::Known,
        }
    }

    /// `truth + L z` with `z` drawn, and its estimate.
    fn draw(truth: &[f64], l: &DMatrix<f64>, rng: &mut impl rand::Rng) -> Estimate {
        let z = DVector::from_fn(truth.len(), |_, _| StandardNormal.sample(rng));
        at(truth, l, &z)
    }

    fn at(truth: &[f64], l: &DMatrix<f64>, z: &DVector<f64>) -> Estimate {
        let x = DVector::from_column_slice(truth) + l * z;
        let mut x: Vec<f64> = x.iter().copied().collect();
        // what the data cannot see is not estimated (the nominal's value stays)
        x[0] = 0.0;
        x[1] = 0.0;
        estimate(&x, l)
    }

    #[test]
    fn no_change_is_a_false_alarm_at_the_stated_rate_and_a_moved_joint_is_named() {
        let p = 15;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let l = DMatrix::from_fn(p, p, |i, j| {
            if i == j {
                0.02 + 0.01 * i as f64
            } else if j < i {
                0.004 * ((i * 7 + j * 3) % 5) as f64 - 0.008
            } else {
                0.0
            }
        });
        let truth: Vec<f64> = (0..p).map(|k| 0.1 * (k as f64).sin()).collect();
        let trials = 2000;
        let alarms = (0..trials)
            .filter(|_| {
                let (a, b) = (draw(&truth, &l, &mut rng), draw(&truth, &l, &mut rng));
                compare(&a, &b, &CompareOptions::default()).unwrap().changed
            })
            .count();
        let rate = alarms as f64 / trials as f64;
        // 5 % ± 3 binomial σ (0.5 %)
        assert!((0.035..0.065).contains(&rate), "{rate}");
        // a marker moved is no change of the robot (the same draw gives the same statistic),
        // unless the marker is tested
        let a = draw(&truth, &l, &mut rng);
        let z = DVector::from_fn(p, |_, _| StandardNormal.sample(&mut rng));
        let mut moved_marker = truth.clone();
        moved_marker[p - 1] += 3.0;
        let (b, b_moved) = (at(&truth, &l, &z), at(&moved_marker, &l, &z));
        let plain = CompareOptions::default();
        let (r, r_moved) = (
            compare(&a, &b, &plain).unwrap(),
            compare(&a, &b_moved, &plain).unwrap(),
        );
        assert!(
            (r.chi2 - r_moved.chi2).abs() < 1e-9 * r.chi2.max(1.0),
            "{} {}",
            r.chi2,
            r_moved.chi2
        );
        let with_marker = CompareOptions {
            marker: true,
            ..Default::default()
        };
        assert!(compare(&a, &b_moved, &with_marker).unwrap().changed);
        assert!(compare(&a, &b_moved, &with_marker).unwrap().dof == r.dof + 3);
        // joint 1's parameter 5 moved by 8 σ of the difference: changed, joint 1 first, and it
        // alone explains the change
        let mut moved = truth.clone();
        moved[5] += 8.0 * (2.0 * (l.row(5) * l.row(5).transpose())[(0, 0)]).sqrt();
        let mut named = 0;
        for _ in 0..200 {
            let (a, b) = (draw(&truth, &l, &mut rng), draw(&moved, &l, &mut rng));
            let r = compare(&a, &b, &CompareOptions::default()).unwrap();
            if r.changed && r.joints[0].joint == 1 && r.joints[0].explains {
                named += 1;
            }
        }
        assert!(named >= 180, "{named} of 200");
    }

    #[test]
    fn directions_neither_determines_are_not_tested() {
        let p = 7;
        let l = DMatrix::identity(p, p) * 0.01;
        let a = estimate(&[0.0; 7], &l);
        // B differs hugely along the two undetermined directions only
        let mut x = vec![0.0; 7];
        x[0] = 5.0;
        x[1] = -3.0;
        let b = estimate(&x, &l);
        let r = compare(&a, &b, &CompareOptions::default()).unwrap();
        assert!(!r.changed && r.chi2 < 1e-12, "{r:?}");
        // 7 parameters, 2 undetermined, 3 the marker's: 2 directions tested
        assert_eq!(r.dof, 2);
        let mut other = a.clone();
        other.names[3] = "q".into();
        assert!(matches!(
            compare(&a, &other, &CompareOptions::default()),
            Err(CompareError::Parameters { .. })
        ));
    }
}
