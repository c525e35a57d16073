//! `calib::calibrate`: cross-validated model choice, the noise model, σ and repeats, on
//! simulated sessions of robots the code was not tuned on (UR-like with parallel axes, random
//! 6R, youBot), with joint noise and centre noise.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use calib::calibrate::{calibrate, repeat_groups, CalibrateOptions, ScanCentre};
use calib::synthetic::{perturbed, random_config, random_robot, random_robot_with};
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
    session_of(truth, nominal, n, joint_sigma_deg, centre_sigma, rng)
}

fn session_of(
    truth: Robot,
    nominal: &Robot,
    n: usize,
    joint_sigma_deg: f64,
    centre_sigma: f64,
    rng: &mut ChaCha8Rng,
) -> Session {
    let jn = Normal::new(0.0, joint_sigma_deg.to_radians().max(1e-300)).unwrap();
    let cn = Normal::new(0.0, centre_sigma.max(1e-300)).unwrap();
    let mut scans = Vec::new();
    let mut exact = Vec::new();
    for _ in 0..n {
        let theta = random_config(rng, nominal);
        let reached: Vec<f64> = theta
            .iter()
            .map(|t| {
                t + if joint_sigma_deg > 0.0 {
                    jn.sample(rng)
                } else {
                    0.0
                }
            })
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
            frame: 0,
            marker: 0,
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
            marker: 0,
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
        (
            "random 6R",
            random_robot(&mut ChaCha8Rng::seed_from_u64(5), 6),
            104,
        ),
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
        eprintln!(
            "  candidates {:?}",
            cal.candidates
                .iter()
                .map(|c| (c.tau, (c.cv_rms * 1e4).round() / 1e4))
                .collect::<Vec<_>>()
        );
        assert!(
            cal.accuracy.improved,
            "{name}: a 1 mrad / 0.5 mm robot must be improved"
        );
        assert!(ours < nom / 20.0, "{name}: {ours} vs nominal {nom}");
        let ratio = cal.accuracy.predicted_rms / cal.accuracy.calibrated_rms;
        assert!(
            (1.0 / 1.5..=1.5).contains(&ratio),
            "{name}: predicted/achieved {ratio:.2}"
        );
        if name == "UR-like" {
            assert_eq!(
                cal.identification.rank, 21,
                "the rank at the estimate, not the nominal's 19"
            );
            worst_ur = worst_ur.max(ours / refr);
        } else {
            assert!(ours / refr <= 2.0, "{name}: {ours} vs reference {refr}");
        }
    }
    assert!(
        worst_ur <= 1.2,
        "worst UR-like ratio to the reference {worst_ur:.2}"
    );
}

/// Issue 11: a lift (prismatic, 0…600 mm) under the UR-like arm and a random arm with a
/// prismatic joint in the middle reach the exact-centre reference within 1.2×, at the rank the
/// finite-difference check gives (`tests/identifiability.rs`: the lift adds its direction, 2).
#[test]
fn prismatic_robots_reach_the_exact_centre_reference() {
    use calib::robot::JointKind::{Prismatic, Revolute};
    let mid = random_robot_with(
        &mut ChaCha8Rng::seed_from_u64(8),
        &[Revolute, Revolute, Prismatic, Revolute, Revolute, Revolute],
    );
    let mut worst: f64 = 0.0;
    for (nominal, seed, rank) in [
        (presets::lift_ur(), 201, 23),
        (presets::lift_ur(), 202, 23),
        (mid, 203, 4 * 5 + 2 - 3),
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let s = session(&nominal, 40, 0.0015, 0.003, &mut rng);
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
            "{} (seed {seed}): held-out RMS nominal {nom:.4} mm, ours {ours:.4} mm, reference {refr:.4} mm (ratio {:.2}); rank {}, cv {:.4} → {:.4}, predicted {:.4}",
            nominal.name,
            ours / refr,
            cal.identification.rank,
            cal.accuracy.nominal_rms,
            cal.accuracy.calibrated_rms,
            cal.accuracy.predicted_rms,
        );
        assert!(cal.accuracy.improved, "{}", nominal.name);
        assert_eq!(cal.identification.rank, rank, "{}", nominal.name);
        assert!(
            ours < nom / 20.0,
            "{}: {ours} vs nominal {nom}",
            nominal.name
        );
        assert_eq!(
            cal.robot.joints.iter().filter(|j| j.is_prismatic()).count(),
            1
        );
        worst = worst.max(ours / refr);
    }
    assert!(worst <= 1.2, "worst ratio to the reference {worst:.2}");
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
        assert!(
            (1.0 / 1.5..=1.5).contains(&ratio),
            "seed {seed}: ×{ratio:.2}"
        );
        assert_eq!(cal.noise.source, "residuals");
    }
}

/// Reported σ of each identifiable combination (sandwich covariance with the estimated noise)
/// against its Monte-Carlo scatter over repeated sessions at the same configurations: joint noise
/// makes distances that share a scan correlated, which the covariance must carry.
#[test]
fn combination_sigma_matches_monte_carlo_scatter() {
    let nominal = presets::ur_like();
    let mut rng = ChaCha8Rng::seed_from_u64(301);
    let base = session(&nominal, 24, 0.004, 0.002, &mut rng);
    let pairs = all_pairs(base.scans.len());
    let opts = CalibrateOptions {
        folds: 2,
        tau_grid: vec![f64::INFINITY],
        ..CalibrateOptions::default()
    };
    let jn = Normal::new(0.0, 0.004f64.to_radians()).unwrap();
    let cn = Normal::new(0.0, 0.002).unwrap();
    let runs = 60;
    let mut fixed: Option<Vec<Vec<f64>>> = None; // the combinations of the first run
    let mut values: Vec<Vec<f64>> = Vec::new();
    let mut stds: Vec<Vec<f64>> = Vec::new();
    for _ in 0..runs {
        let scans: Vec<ScanCentre> = base
            .scans
            .iter()
            .map(|sc| {
                let reached: Vec<f64> = sc.theta.iter().map(|t| t + jn.sample(&mut rng)).collect();
                let noise = Vector3::new(
                    cn.sample(&mut rng),
                    cn.sample(&mut rng),
                    cn.sample(&mut rng),
                );
                ScanCentre {
                    centre: base.truth.tool_point(&reached) + noise,
                    ..sc.clone()
                }
            })
            .collect();
        let cal = calibrate(&nominal, &scans, &pairs, &opts).unwrap();
        let vs = fixed
            .get_or_insert_with(|| cal.combinations.iter().map(|c| c.vector.clone()).collect());
        let x = calib::identify::deviation(&nominal, &cal.identification.robot);
        let scales = calib::model::column_scales(&nominal);
        let xs: Vec<f64> = x.iter().zip(&scales).map(|(d, s)| d / s).collect();
        let mut cs = cal.identification.covariance.clone();
        for a in 0..cs.nrows() {
            for b in 0..cs.ncols() {
                cs[(a, b)] /= scales[a] * scales[b];
            }
        }
        values.push(
            vs.iter()
                .map(|v| v.iter().zip(&xs).map(|(a, b)| a * b).sum())
                .collect(),
        );
        stds.push(
            vs.iter()
                .map(|v| {
                    let v = nalgebra::DVector::from_column_slice(v);
                    (v.transpose() * &cs * &v)[(0, 0)].sqrt()
                })
                .collect(),
        );
    }
    for j in 0..values[0].len() {
        let col: Vec<f64> = values.iter().map(|v| v[j]).collect();
        let mean = col.iter().sum::<f64>() / runs as f64;
        let scatter =
            (col.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (runs - 1) as f64).sqrt();
        let reported = stds.iter().map(|s| s[j]).sum::<f64>() / runs as f64;
        let ratio = reported / scatter;
        eprintln!(
            "combination {j}: reported σ {reported:.5} mm, scatter {scatter:.5} mm (×{ratio:.2})"
        );
        // 60 runs: the scatter itself is known to ±9% (1σ)
        assert!((0.7..=1.4).contains(&ratio), "combination {j}: ×{ratio:.2}");
    }
}

/// Repeated poses (a rescan, a +360° wrap) are not an error: they are set aside from the fit,
/// give the ISO 9283 RP, and the model is the one without them, within noise.
#[test]
fn repeated_poses_give_repeatability_and_the_same_model() {
    let nominal = presets::ur_like();
    let mut rng = ChaCha8Rng::seed_from_u64(401);
    let s = session(&nominal, 30, 0.002, 0.002, &mut rng);
    let without = calibrate(
        &nominal,
        &s.scans,
        &all_pairs(30),
        &CalibrateOptions::default(),
    )
    .unwrap();
    // five rescans of scan 0's pose (one with joint 1 wrapped by +360°), two of scan 1's
    let jn = Normal::new(0.0, 0.002f64.to_radians()).unwrap();
    let cn = Normal::new(0.0, 0.002).unwrap();
    let mut scans = s.scans.clone();
    for (src, copies) in [(0usize, 5usize), (1, 2)] {
        for c in 0..copies {
            let mut theta = s.scans[src].theta.clone();
            let reached: Vec<f64> = theta.iter().map(|t| t + jn.sample(&mut rng)).collect();
            if c == 0 {
                theta[0] += std::f64::consts::TAU;
            }
            let noise = Vector3::new(
                cn.sample(&mut rng),
                cn.sample(&mut rng),
                cn.sample(&mut rng),
            );
            scans.push(ScanCentre {
                theta,
                centre: s.truth.tool_point(&reached) + noise,
                covariance: s.scans[src].covariance,
                frame: 0,
                marker: 0,
            });
        }
    }
    let groups = repeat_groups(&scans, &calib::Comparable::same_frame());
    assert_eq!(groups.len(), 2, "{groups:?}");
    let n = scans.len();
    let with = calibrate(
        &nominal,
        &scans,
        &all_pairs(n),
        &CalibrateOptions::default(),
    )
    .unwrap();
    assert_eq!(with.repeats.len(), 2);
    // RP by hand for the first group
    let g = &with.repeats[0];
    assert_eq!(g.scans.len(), 6);
    let bary = g
        .scans
        .iter()
        .map(|&i| scans[i].centre)
        .sum::<Vector3<f64>>()
        / 6.0;
    let l: Vec<f64> = g
        .scans
        .iter()
        .map(|&i| (scans[i].centre - bary).norm())
        .collect();
    let lm = l.iter().sum::<f64>() / 6.0;
    let sl = (l.iter().map(|x| (x - lm).powi(2)).sum::<f64>() / 5.0).sqrt();
    assert!((g.rp - (lm + 3.0 * sl)).abs() < 1e-12);
    assert!(
        g.rp > 0.0 && g.rp < 0.2,
        "RP {} mm for ~0.04 mm of positioning noise",
        g.rp
    );
    // same model within noise: the two differ on held-out pairs by less than either's error
    let a = held_out_rms(&without.robot, &s);
    let b = held_out_rms(&with.robot, &s);
    let diff = {
        let h = &s.held_out;
        let mut ss = 0.0;
        let mut k = 0;
        for x in 0..h.len() {
            for y in x + 1..h.len() {
                let d = |r: &Robot| (r.tool_point(&h[y]) - r.tool_point(&h[x])).norm();
                ss += (d(&without.robot) - d(&with.robot)).powi(2);
                k += 1;
            }
        }
        (ss / k as f64).sqrt()
    };
    eprintln!("held-out RMS without repeats {a:.4}, with {b:.4}, between the two {diff:.4} mm; RP {:.4} mm", g.rp);
    assert!(diff < a.max(b), "{diff} vs {a}, {b}");
    assert!(
        with.pairs.len() < n * (n - 1) / 2,
        "repeat pairs are not fitted"
    );
    // the repeats' own repeatability: joint noise only (the simulated robot has no unmodelled
    // error), so close to the residuals' positioning noise, from 3·(5 + 2) degrees of freedom
    let r = with
        .noise
        .repeat_sigma
        .expect("repeats give a repeatability");
    assert_eq!(with.noise.repeat_dof, 21.0);
    eprintln!(
        "repeatability from the repeats {r:.4} mm, positioning noise from the residuals {:.4} mm",
        with.noise.positioning_sigma
    );
    assert!(r > 0.3 * with.noise.positioning_sigma && r < 3.0 * with.noise.positioning_sigma);
    assert!(without.noise.repeat_sigma.is_none());
}

/// When the nominal is already right and the data are noise, the result is never worse than the
/// nominal on left-out scans; when nothing beats it the nominal is the result (`improved` false).
#[test]
fn never_worse_than_the_nominal() {
    let nominal = presets::ur_like();
    let mut not_improved = 0;
    for seed in 500..506 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // the true robot is the nominal (to 1 µm, 1 µrad), 12 scans with 0.5 mm of noise
        let truth = perturbed(&mut rng, &nominal, 1e-6, 1e-3);
        let s = session_of(truth, &nominal, 12, 0.0, 0.5, &mut rng);
        let cal = calibrate(
            &nominal,
            &s.scans,
            &all_pairs(12),
            &CalibrateOptions::default(),
        )
        .unwrap();
        let a = &cal.accuracy;
        eprintln!(
            "seed {seed}: cv nominal {:.4} calibrated {:.4} improved {} τ {:?}",
            a.nominal_rms, a.calibrated_rms, a.improved, cal.tau
        );
        // the true robot is the nominal: any change is for the worse on fresh configurations
        let result = held_out_rms(&cal.robot, &s);
        let truth = held_out_rms(&nominal, &s);
        eprintln!(
            "  held-out against the true robot: result {result:.4} mm, nominal {truth:.4} mm"
        );
        if !a.improved {
            not_improved += 1;
            assert_eq!(cal.robot.to_toml_string(), nominal.to_toml_string());
        }
        assert!(
            result <= truth * 1.1 + 1e-3,
            "seed {seed}: made the robot worse: {result} mm against {truth} mm"
        );
    }
    assert_eq!(
        not_improved, 6,
        "noise alone must not look like a calibration"
    );
}

/// Issue 10, frames: scans in two instrument frames (a rigid motion apart) calibrate as the same
/// scans in one frame do when pairs stay within a frame; cross-validation scores no pair across
/// frames; each frame's from-first anchor is never left out; a pair across frames is refused.
#[test]
fn frames_keep_distances_and_folds_within_each_instrument_station() {
    let nominal = presets::ur_like();
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let s = session(&nominal, 40, 0.0015, 0.003, &mut rng);
    // the second half seen from another station: x' = R x + t
    let r = nalgebra::Rotation3::from_euler_angles(0.4, -1.1, 2.0);
    let t = Vector3::new(1500.0, -700.0, 300.0);
    let two: Vec<ScanCentre> = s
        .scans
        .iter()
        .enumerate()
        .map(|(i, sc)| {
            if i < 20 {
                sc.clone()
            } else {
                ScanCentre {
                    centre: r * sc.centre + t,
                    frame: 1,
                    ..sc.clone()
                }
            }
        })
        .collect();
    let within: Vec<(usize, usize)> = all_pairs(40)
        .into_iter()
        .filter(|&(a, b)| (a < 20) == (b < 20))
        .collect();
    let opts = CalibrateOptions::default();
    let one_cal = calibrate(&nominal, &s.scans, &within, &opts).unwrap();
    let two_cal = calibrate(&nominal, &two, &within, &opts).unwrap();
    // the same fitted distances: the same model
    let (e1, e2) = (
        held_out_rms(&one_cal.robot, &s),
        held_out_rms(&two_cal.robot, &s),
    );
    assert!(
        (e1 - e2).abs() <= 1e-6 * e1.max(1e-9) + 1e-9,
        "{e1} vs {e2}"
    );
    // left-out pairs are scored within a frame only; in one frame the pairs across the halves
    // are real distances and are scored too
    assert!(two_cal
        .held_out
        .iter()
        .all(|p| two[p.a].frame == two[p.b].frame));
    assert!(one_cal.held_out.iter().any(|p| (p.a < 20) != (p.b < 20)));
    assert!(two_cal.accuracy.pairs < one_cal.accuracy.pairs);
    assert!(
        two_cal.accuracy.improved
            && two_cal.accuracy.calibrated_rms < two_cal.accuracy.nominal_rms / 10.0
    );
    // from-first in each frame: both anchors (0 and 20) are never left out
    let ff: Vec<(usize, usize)> = (1..20)
        .map(|j| (0, j))
        .chain((21..40).map(|j| (20, j)))
        .collect();
    let thetas: Vec<Vec<f64>> = two.iter().map(|sc| sc.theta.clone()).collect();
    let folds = calib::calibrate::fold_assignment(&thetas, 5, &ff);
    assert_eq!((folds[0], folds[20]), (None, None));
    assert!(folds
        .iter()
        .enumerate()
        .all(|(i, f)| f.is_some() == (i != 0 && i != 20)));
    // a pair across frames means nothing and is refused
    let e = calibrate(&nominal, &two, &[(0, 1), (3, 25)], &opts).unwrap_err();
    assert!(
        e.to_string()
            .contains("pair 1 joins scans 3 and 25 of different frames"),
        "{e}"
    );
}

/// Issue 25, the nested families: a robot whose only errors are its joint zeros and its marker
/// (what a controller's offsets correct) is given the offsets, not the full geometry, and they
/// predict fresh configurations better than the geometry fitted to the same scans; a robot with
/// every kind of error is given the geometry; noise alone is given neither (at most 5% of
/// sessions). UR-like (parallel axes) and youBot, 20 scans, 0.0015° joint and 20 µm centre noise.
#[test]
fn joint_offsets_are_a_family_of_their_own() {
    use calib::Family;
    let describe = |cal: &calib::Calibration| -> String {
        let scores: Vec<String> = cal
            .families
            .iter()
            .map(|f| format!("{} {:.4}", f.family.name(), f.cv_rms.unwrap_or(f64::NAN)))
            .collect();
        format!("{} ({})", cal.family.name(), scores.join(", "))
    };
    let calibrated = |nominal: &Robot, s: &Session| {
        calibrate(
            nominal,
            &s.scans,
            &all_pairs(s.scans.len()),
            &CalibrateOptions::default(),
        )
        .unwrap()
    };
    let (mut offsets_chosen, mut false_alarms, mut sessions) = (0, 0, 0);
    let (mut offsets_fresh, mut geometry_fresh) = (0.0, 0.0);
    for (kind, nominal) in [
        ("ur-like", presets::ur_like()),
        ("youbot", presets::youbot()),
    ] {
        for seed in 0..8u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(700 + seed);
            // zeros off by up to 2 mrad, the marker by half a millimetre
            let zeros: Vec<f64> = (0..nominal.dof())
                .map(|_| 2e-3 * (2.0 * rand::Rng::random::<f64>(&mut rng) - 1.0))
                .collect();
            let mut truth = nominal.with_home_offsets(&zeros);
            truth.tool += Vector3::new(0.3, -0.2, 0.4);
            let s = session_of(truth, &nominal, 20, 0.0015, 0.02, &mut rng);
            let cal = calibrated(&nominal, &s);
            eprintln!("{kind} seed {seed}, zeros only: {}", describe(&cal));
            if cal.family == Family::Offsets {
                offsets_chosen += 1;
                assert_eq!(cal.robot, cal.offsets.as_ref().unwrap().robot);
                assert!(cal.accuracy.improved && cal.tau.is_none());
                let o = cal.offsets.as_ref().unwrap();
                assert!((cal.accuracy.calibrated_rms - o.cv_rms).abs() < 1e-12);
                offsets_fresh += held_out_rms(&cal.robot, &s);
                geometry_fresh += held_out_rms(&cal.identification.robot, &s);
            }
            // every kind of error: the geometry
            let s = session(&nominal, 20, 0.0015, 0.02, &mut rng);
            let cal = calibrated(&nominal, &s);
            eprintln!("{kind} seed {seed}, every error: {}", describe(&cal));
            assert_eq!(cal.family, Family::Geometry, "{kind} seed {seed}");
            assert_eq!(cal.robot, cal.identification.robot);
        }
        for seed in 0..20u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(800 + seed);
            let truth = perturbed(&mut rng, &nominal, 1e-7, 1e-4);
            let s = session_of(truth, &nominal, 20, 0.0015, 0.02, &mut rng);
            let cal = calibrated(&nominal, &s);
            sessions += 1;
            if cal.family != Family::Nominal {
                eprintln!("{kind} seed {seed}, noise only: {}", describe(&cal));
                false_alarms += 1;
            }
        }
    }
    eprintln!(
        "offsets chosen {offsets_chosen}/16; fresh-pose RMS summed over them: offsets {offsets_fresh:.4} mm, geometry {geometry_fresh:.4} mm; noise only: {false_alarms}/{sessions} not nominal"
    );
    assert!(
        offsets_chosen >= 12,
        "offsets chosen {offsets_chosen} of 16"
    );
    assert!(offsets_fresh < geometry_fresh);
    assert!(
        false_alarms * 20 <= sessions,
        "{false_alarms} of {sessions}"
    );
}
