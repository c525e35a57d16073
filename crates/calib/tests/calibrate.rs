//! `calib::calibrate`: cross-validated model choice, the noise model, σ and repeats, on
//! simulated sessions of robots the code was not tuned on (UR-like with parallel axes, random
//! 6R, youBot), with joint noise and centre noise.

use calib::calibrate::{calibrate, repeat_groups, CalibrateOptions, ScanCentre};
use calib::synthetic::{perturbed, random_config, random_robot};
use calib::{identify, presets, IdentifyOptions, Measurement, Robot};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A simulated session: true robot, scans (measured centres), the exact centres of the same
/// scans (true robot at the reached joint angles, no measurement noise), and held-out
/// configurations to score on.
struct Session {
    truth: Robot,
    scans: Vec<ScanCentre>,
    exact: Vec<Vector3<f64>>,
    held_out: Vec<Vec<f64>>,
}

fn session(
    nominal: &Robot,
    n: usize,
    joint_sigma_deg: f64,
    centre_sigma: f64,
    rng: &mut ChaCha8Rng,
) -> Session {
    // a real robot: axes off by up to 1 mrad and 0.5 mm, marker by 0.5 mm
    let truth = perturbed(rng, nominal, 1e-3, 0.5);
    let jn = Normal::new(0.0, joint_sigma_deg.to_radians().max(1e-300)).unwrap();
    let cn = Normal::new(0.0, centre_sigma.max(1e-300)).unwrap();
    let mut scans = Vec::new();
    let mut exact = Vec::new();
    for _ in 0..n {
        let theta = random_config(rng, nominal);
        let reached: Vec<f64> = theta
            .iter()
            .map(|t| t + if joint_sigma_deg > 0.0 { jn.sample(rng) } else { 0.0 })
            .collect();
        let c = truth.tool_point(&reached);
        let noise = if centre_sigma > 0.0 {
            Vector3::new(cn.sample(rng), cn.sample(rng), cn.sample(rng))
        } else {
            Vector3::zeros()
        };
        exact.push(c);
        scans.push(ScanCentre {
            theta,
            centre: c + noise,
            covariance: Matrix3::identity() * centre_sigma * centre_sigma,
        });
    }
    let held_out = (0..40).map(|_| random_config(rng, nominal)).collect();
    Session {
        truth,
        scans,
        exact,
        held_out,
    }
}

fn all_pairs(n: usize) -> Vec<(usize, usize)> {
    (0..n)
        .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
        .collect()
}

/// RMS error of `robot`'s distances against the true robot's over the held-out configurations.
fn held_out_rms(robot: &Robot, s: &Session) -> f64 {
    let h = &s.held_out;
    let mut ss = 0.0;
    let mut n = 0;
    for a in 0..h.len() {
        for b in a + 1..h.len() {
            let d = |r: &Robot| (r.tool_point(&h[b]) - r.tool_point(&h[a])).norm();
            ss += (d(robot) - d(&s.truth)).powi(2);
            n += 1;
        }
    }
    (ss / n as f64).sqrt()
}

/// The reference of issue 9: identification on the exact centres of every scan, rank
/// re-evaluated at each iteration, no Tikhonov term.
fn reference(nominal: &Robot, s: &Session) -> Robot {
    let data: Vec<Measurement> = all_pairs(s.scans.len())
        .iter()
        .map(|&(a, b)| Measurement {
            theta_a: s.scans[a].theta.clone(),
            theta_b: s.scans[b].theta.clone(),
            distance: (s.exact[b] - s.exact[a]).norm(),
            sigma: None,
        })
        .collect();
    identify(nominal, &data, &IdentifyOptions::default())
        .unwrap()
        .robot
}

/// Issue 9: on UR-like sessions (axes 2, 3, 4, 6 parallel at home; rank 19 at the nominal, 21 at
/// any real robot) the held-out RMS is within 1.2× of an identification on the exact centres
/// with the rank re-evaluated; a random 6R and the youBot are calibrated too. Joint noise
/// 0.0015° (σ; a UR10's ±0.1 mm repeatability), centre noise 3 µm (what the sphere fits give).
#[test]
fn parallel_axis_robots_reach_the_exact_centre_reference() {
    let mut worst_ur: f64 = 0.0;
    for (name, nominal, seed) in [
        ("UR-like", presets::ur_like(), 101),
        ("UR-like", presets::ur_like(), 102),
        ("UR-like", presets::ur_like(), 103),
        ("random 6R", random_robot(&mut ChaCha8Rng::seed_from_u64(5), 6), 104),
        ("youBot", presets::youbot(), 105),
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let s = session(&nominal, 36, 0.0015, 0.003, &mut rng);
        let cal = calibrate(
            &nominal,
            &s.scans,
            &all_pairs(s.scans.len()),
            &CalibrateOptions::default(),
        )
        .unwrap();
        let ours = held_out_rms(&cal.robot, &s);
        let refr = held_out_rms(&reference(&nominal, &s), &s);
        let nom = held_out_rms(&nominal, &s);
        eprintln!(
            "{name} (seed {seed}): held-out RMS nominal {nom:.4} mm, ours {ours:.4} mm, reference {refr:.4} mm (ratio {:.2}); rank {}, τ {:?}, cv {:.4} → {:.4}, predicted {:.4}, s {:.4}",
            ours / refr,
            cal.identification.rank,
            cal.tau,
            cal.accuracy.nominal_rms,
            cal.accuracy.calibrated_rms,
            cal.accuracy.predicted_rms,
            cal.noise.positioning_sigma
        );
        eprintln!("  candidates {:?}", cal.candidates.iter().map(|c| (c.tau, (c.cv_rms * 1e4).round() / 1e4)).collect::<Vec<_>>());
        assert!(cal.accuracy.improved, "{name}: a 1 mrad / 0.5 mm robot must be improved");
        assert!(ours < nom / 20.0, "{name}: {ours} vs nominal {nom}");
        let ratio = cal.accuracy.predicted_rms / cal.accuracy.calibrated_rms;
        assert!((1.0 / 1.5..=1.5).contains(&ratio), "{name}: predicted/achieved {ratio:.2}");
        if name == "UR-like" {
            assert_eq!(cal.identification.rank, 21, "the rank at the estimate, not the nominal's 19");
            worst_ur = worst_ur.max(ours / refr);
        } else {
            assert!(ours / refr <= 2.0, "{name}: {ours} vs reference {refr}");
        }
    }
    assert!(worst_ur <= 1.2, "worst UR-like ratio to the reference {worst_ur:.2}");
}

/// The prediction stays within 1.5× of the cross-validated RMS with a positioning prior that is
/// right, one that is 10× too small (the estimate from the residuals takes over), and at other
/// noise levels.
#[test]
fn predicted_accuracy_follows_the_residuals_not_the_prior() {
    for (seed, joint_deg, centre, prior) in [
        (201, 0.005, 0.002, None),
        (202, 0.005, 0.002, Some(0.002)),
        (203, 0.0005, 0.02, Some(0.02)),
        (204, 0.02, 0.001, None),
    ] {
        let nominal = presets::ur_like();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let s = session(&nominal, 30, joint_deg, centre, &mut rng);
        let opts = CalibrateOptions {
            positioning_prior: prior,
            ..CalibrateOptions::default()
        };
        let cal = calibrate(&nominal, &s.scans, &all_pairs(s.scans.len()), &opts).unwrap();
        let ratio = cal.accuracy.predicted_rms / cal.accuracy.calibrated_rms;
        eprintln!(
            "seed {seed}: joint {joint_deg}°, centre {centre} mm, prior {prior:?}: predicted {:.4} achieved {:.4} (×{ratio:.2}), s {:.4} ({}, dof {:.0})",
            cal.accuracy.predicted_rms,
            cal.accuracy.calibrated_rms,
            cal.noise.positioning_sigma,
            cal.noise.source,
            cal.noise.dof
        );
        assert!((1.0 / 1.5..=1.5).contains(&ratio), "seed {seed}: ×{ratio:.2}");
        assert_eq!(cal.noise.source, "residuals");
    }
}
