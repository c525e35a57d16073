//! Issue 11, compensated joint targets on simulated robots (UR-like with parallel axes, youBot):
//! the robot is calibrated from noisy scans, targets planned with the nominal model are
//! corrected with the calibrated one and executed on the true robot. After one rigid fit of the
//! base (distances fix the model only up to it) they land within 1.5× of the calibrated model's
//! own held-out distance error of where they were meant to go (and within 1.5·√(3/2)× of the
//! cross-validated error when the robot's joint noise is added at execution); uncorrected they
//! miss by about the nominal model's error.

use calib::calibrate::{calibrate, CalibrateOptions, ScanCentre};
use calib::compensate::{compensate, rigid_fit_rms, CompensateOptions};
use calib::synthetic::{perturbed, random_config};
use calib::{presets, Robot};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Distance RMS of `model` against `truth` over pairs of fresh configurations.
fn held_out(model: &Robot, truth: &Robot, rng: &mut ChaCha8Rng) -> f64 {
    let c: Vec<Vec<f64>> = (0..40).map(|_| random_config(rng, truth)).collect();
    let mut ss = 0.0;
    let mut n = 0;
    for a in 0..c.len() {
        for b in a + 1..c.len() {
            let d = |r: &Robot| (r.tool_point(&c[b]) - r.tool_point(&c[a])).norm();
            ss += (d(model) - d(truth)).powi(2);
            n += 1;
        }
    }
    (ss / n as f64).sqrt()
}

#[test]
fn compensated_targets_land_where_the_nominal_meant_them() {
    for (k, nominal) in [presets::ur_like(), presets::youbot()]
        .into_iter()
        .enumerate()
    {
        let mut rng = ChaCha8Rng::seed_from_u64(40 + k as u64);
        let truth = perturbed(&mut rng, &nominal, 1e-3, 0.5);
        let jn = Normal::new(0.0, 0.0015f64.to_radians()).unwrap();
        let cn = Normal::new(0.0, 0.003).unwrap();
        let noisy = |t: &[f64], rng: &mut ChaCha8Rng| -> Vec<f64> {
            t.iter().map(|x| x + jn.sample(rng)).collect()
        };
        let scans: Vec<ScanCentre> = (0..40)
            .map(|_| {
                let theta = random_config(&mut rng, &nominal);
                let reached = noisy(&theta, &mut rng);
                let e = Vector3::new(
                    cn.sample(&mut rng),
                    cn.sample(&mut rng),
                    cn.sample(&mut rng),
                );
                ScanCentre {
                    theta,
                    centre: truth.tool_point(&reached) + e,
                    covariance: Matrix3::identity() * 9e-6,
                    frame: 0,
                    marker: 0,
                }
            })
            .collect();
        let pairs: Vec<(usize, usize)> = (0..40)
            .flat_map(|a| (a + 1..40).map(move |b| (a, b)))
            .collect();
        let cal = calibrate(&nominal, &scans, &pairs, &CalibrateOptions::default()).unwrap();
        assert!(cal.accuracy.improved);
        let calibrated = &cal.robot;
        let e_cal = held_out(calibrated, &truth, &mut rng);
        let e_nominal = held_out(&nominal, &truth, &mut rng);

        let opts = CompensateOptions::for_robot(&nominal);
        let targets: Vec<Vec<f64>> = (0..30).map(|_| random_config(&mut rng, &nominal)).collect();
        let intended: Vec<Vector3<f64>> = targets.iter().map(|t| nominal.tool_point(t)).collect();
        let (mut landed, mut landed_exact, mut plain) = (Vec::new(), Vec::new(), Vec::new());
        let mut oriented = 0;
        for t in &targets {
            let c = compensate(&nominal, calibrated, t, &opts);
            assert!(c.converged && c.position_error < 1e-6, "{c:?}");
            oriented += usize::from(c.orientation_matched);
            // executed on the real robot, with its joint noise (and, to see the model alone,
            // without)
            landed.push(truth.tool_point(&noisy(&c.theta, &mut rng)));
            landed_exact.push(truth.tool_point(&c.theta));
            plain.push(truth.tool_point(&noisy(t, &mut rng)));
        }
        let (_, _, compensated_rms) = rigid_fit_rms(&landed, &intended);
        let (_, _, model_rms) = rigid_fit_rms(&landed_exact, &intended);
        let (_, _, uncompensated_rms) = rigid_fit_rms(&plain, &intended);
        // the held-out distance error a user sees: the cross-validated one (joint noise in it)
        let e_cv = cal.accuracy.calibrated_rms;
        eprintln!(
            "{}: after one rigid base fit, compensated targets miss by {compensated_rms:.4} mm RMS ({model_rms:.4} mm without joint noise), uncompensated {uncompensated_rms:.4} mm; calibrated model's held-out distance RMS {e_cv:.4} mm cross-validated ({e_cal:.4} mm against the truth without noise), nominal's {e_nominal:.4} mm; orientation matched in {oriented} of 30",
            nominal.name
        );
        // the model itself: compensated positions within 1.5× of its held-out distance error
        assert!(model_rms <= 1.5 * e_cal, "{model_rms} vs {e_cal}");
        // with the robot's joint noise on top (which no model removes), against the
        // cross-validated error a user sees; a position error is 3-D and a distance error 1-D
        // (per coordinate σ: √3 σ against √2 σ), hence the √(3/2)
        assert!(
            compensated_rms <= 1.5 * 1.5f64.sqrt() * e_cv,
            "{compensated_rms} vs {e_cv}"
        );
        assert!(uncompensated_rms > 0.5 * e_nominal && uncompensated_rms < 2.0 * e_nominal);
        assert!(uncompensated_rms > 10.0 * compensated_rms);
    }
}
