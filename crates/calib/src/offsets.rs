//! Joint-offsets-only calibration, for controllers that accept nothing else: the best joint-zero
//! corrections `δ` (and the marker point, which a controller sets as its tool) with every axis
//! kept at its nominal place, `p(θ) = nominal(θ + δ)`, fitted to the same distances, and how
//! much of the full calibration they capture on left-out scans (the same folds).

use nalgebra::{DVector, Vector3};
use serde::Serialize;

use crate::calibrate::{Calibration, ScanCentre};
use crate::gauss_newton;
use crate::robot::Robot;

/// The offsets' fit and its cross-validated accuracy.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OffsetsReport {
    /// joint-zero corrections, rad: commanded `θ`, the robot is where the nominal model is at
    /// `θ + offset` (so command `θ − offset` to reach the nominal's `θ`)
    pub offsets: Vec<f64>,
    /// the marker point's change at home, mm (the controller's tool)
    pub marker_shift: [f64; 3],
    /// cross-validated distance RMS (mm) with offsets and marker only, on the calibration's
    /// left-out pairs
    pub cv_rms: f64,
    /// of the nominal's and the full model's on the same pairs
    pub nominal_rms: f64,
    /// distance RMS of the fully calibrated model on the same pairs, mm
    pub full_rms: f64,
    /// share of the full calibration's reduction of the mean square error that the offsets
    /// give: `(nominal² − offsets²) / (nominal² − full²)`
    pub captured: f64,
}

/// The robot with joint-zero corrections `x[..n]` and marker shift `x[n..n+3]`.
pub fn apply(nominal: &Robot, x: &[f64]) -> Robot {
    let n = nominal.dof();
    let mut r = nominal.with_home_offsets(&x[..n]);
    r.tool += Vector3::new(x[n], x[n + 1], x[n + 2]);
    r
}

/// Least-squares offsets and marker shift on `pairs` of `scans` (Gauss–Newton, minimum-norm
/// steps in the directions the distances see: a rotation of the whole arm about the first
/// axis, which is the first joint's offset, is invisible and stays 0; so is the part of the
/// last joint's offset that a marker shift gives as well).
pub fn fit(nominal: &Robot, scans: &[ScanCentre], pairs: &[(usize, usize)]) -> Vec<f64> {
    let n = nominal.dof();
    let p = n + 3;
    let measured: Vec<f64> = pairs
        .iter()
        .map(|&(a, b)| (scans[b].centre - scans[a].centre).norm())
        .collect();
    let residual = |x: &[f64]| -> DVector<f64> {
        let r = apply(nominal, x);
        // each scan's point once, then every pair
        let points: Vec<Vector3<f64>> = scans
            .iter()
            .map(|s| r.marker_at(&s.theta, s.marker))
            .collect();
        DVector::from_iterator(
            pairs.len(),
            pairs
                .iter()
                .zip(&measured)
                .map(|(&(a, b), m)| m - (points[b] - points[a]).norm()),
        )
    };
    let l = crate::model::characteristic_length(nominal);
    // columns in mm: offsets × L
    let scale: Vec<f64> = (0..p).map(|k| if k < n { 1.0 / l } else { 1.0 }).collect();
    let mut x = vec![0.0; p];
    let mut r = residual(&x);
    let h: Vec<f64> = (0..p).map(|k| 1e-6 * if k < n { 1.0 } else { l }).collect();
    for _ in 0..30 {
        // in scaled unknowns y = x / scale (all mm): J_y = J_x · diag(scale)
        let mut jac = gauss_newton::central_jacobian(&residual, &x, &h, pairs.len());
        for (k, s) in scale.iter().enumerate() {
            jac.column_mut(k).scale_mut(*s);
        }
        // a finite-difference Jacobian is good to ~1e-8: smaller gains are null directions
        let step_y = gauss_newton::truncated_step(jac, &r, 1e-6);
        let step: Vec<f64> = step_y.iter().zip(&scale).map(|(s, k)| s * k).collect();
        let before = r.norm();
        match gauss_newton::backtrack(&residual, &x, &step, before, 20) {
            Some((t, rt)) => {
                x = t;
                r = rt;
            }
            None => break,
        }
        // converged: a step that no longer changes the residuals (to 1e-12 of their norm, far
        // below what any noise could resolve) or the unknowns
        if step_y.norm() < 1e-9 || before - r.norm() <= 1e-12 * before {
            break;
        }
    }
    x
}

/// The offsets on every fitted pair of `cal`, and their accuracy on its left-out pairs, fold by
/// fold (each fold's offsets fitted without its scans, as the full model was).
pub fn cross_validated(nominal: &Robot, scans: &[ScanCentre], cal: &Calibration) -> OffsetsReport {
    let n = nominal.dof();
    let x = fit(nominal, scans, &cal.pairs);
    let folds = cal.fold_of.iter().flatten().max().map_or(0, |f| f + 1);
    let (mut ss, mut ss_nominal, mut ss_full, mut count) = (0.0, 0.0, 0.0, 0usize);
    for f in 0..folds {
        let test: Vec<_> = cal.held_out.iter().filter(|h| h.fold == f).collect();
        if test.is_empty() {
            continue;
        }
        let train: Vec<(usize, usize)> = cal
            .pairs
            .iter()
            .copied()
            .filter(|&(a, b)| cal.fold_of[a] != Some(f) && cal.fold_of[b] != Some(f))
            .collect();
        if train.is_empty() {
            continue;
        }
        let robot = apply(nominal, &fit(nominal, scans, &train));
        for h in test {
            let m = scans[h.a].marker;
            let measured = (scans[h.b].centre - scans[h.a].centre).norm();
            let d = (robot.marker_at(&scans[h.b].theta, m) - robot.marker_at(&scans[h.a].theta, m))
                .norm();
            ss += (measured - d).powi(2);
            ss_nominal += h.nominal_residual.powi(2);
            ss_full += h.calibrated_residual.powi(2);
            count += 1;
        }
    }
    let rms = |s: f64| (s / count.max(1) as f64).sqrt();
    OffsetsReport::of(
        x[..n].to_vec(),
        [x[n], x[n + 1], x[n + 2]],
        rms(ss),
        rms(ss_nominal),
        rms(ss_full),
    )
}

impl OffsetsReport {
    /// The report of offsets and marker shift whose cross-validated RMS is `cv_rms`, against
    /// the nominal's `nominal_rms` and the full model's `full_rms` on the same pairs (mm).
    pub fn of(
        offsets: Vec<f64>,
        marker_shift: [f64; 3],
        cv_rms: f64,
        nominal_rms: f64,
        full_rms: f64,
    ) -> OffsetsReport {
        let gain = nominal_rms.powi(2) - full_rms.powi(2);
        OffsetsReport {
            offsets,
            marker_shift,
            cv_rms,
            nominal_rms,
            full_rms,
            captured: if gain > 0.0 {
                (nominal_rms.powi(2) - cv_rms.powi(2)) / gain
            } else {
                0.0
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::{calibrate, CalibrateOptions};
    use crate::presets;
    use crate::synthetic::random_config;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn session(truth: &Robot, nominal: &Robot, seed: u64) -> Vec<ScanCentre> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..30)
            .map(|_| {
                let theta = random_config(&mut rng, nominal);
                ScanCentre {
                    centre: truth.tool_point(&theta),
                    theta,
                    covariance: nalgebra::Matrix3::identity() * 1e-6,
                    frame: 0,
                    marker: 0,
                }
            })
            .collect()
    }

    fn all(n: usize) -> Vec<(usize, usize)> {
        (0..n)
            .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
            .collect()
    }

    #[test]
    fn a_robot_whose_only_error_is_its_zeros_is_captured_whole() {
        let nominal = presets::youbot();
        let delta = [0.004, -0.003, 0.002, 0.005, -0.002];
        let truth = nominal.with_home_offsets(&delta);
        let scans = session(&truth, &nominal, 1);
        let cal = calibrate(&nominal, &scans, &all(30), &CalibrateOptions::default()).unwrap();
        let rep = cross_validated(&nominal, &scans, &cal);
        // joint 1's offset is a rotation of the whole arm, invisible to distances; the last
        // joint's turns the marker about its axis, the same as a marker shift
        for (k, (got, want)) in rep.offsets.iter().zip(&delta).enumerate().take(4).skip(1) {
            assert!((got - want).abs() < 1e-6, "{k}: {:?}", rep.offsets);
        }
        assert!(rep.cv_rms < 1e-3 && rep.captured > 0.99, "{rep:?}");
    }

    #[test]
    fn axis_errors_are_not_all_captured_by_offsets() {
        let nominal = presets::ur_like();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let truth = crate::synthetic::perturbed(&mut rng, &nominal, 2e-3, 1.0);
        let scans = session(&truth, &nominal, 2);
        let cal = calibrate(&nominal, &scans, &all(30), &CalibrateOptions::default()).unwrap();
        let rep = cross_validated(&nominal, &scans, &cal);
        assert!(
            rep.cv_rms < rep.nominal_rms && rep.cv_rms > rep.full_rms,
            "{rep:?}"
        );
        assert!(rep.captured > 0.0 && rep.captured < 1.0, "{rep:?}");
    }
}
