//! Identification: the done-when checks of the issue, and its options.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

mod common;

use calib::identify::IdentifyError;
use calib::synthetic::{perturbed, random_config, random_robot};
use calib::{
    identify, pairs, predicted_distance, presets, IdentifyOptions, Measurement, Method, Robot,
};
use nalgebra::{DMatrix, DVector, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// A "real" robot: nominal screws perturbed by ~0.5° and ~1 mm (exact adjoint), the marker by
/// ~1 mm, plus joint home offsets of ~0.3°.
fn truth_of(nominal: &Robot, rng: &mut ChaCha8Rng) -> Robot {
    let r = perturbed(rng, nominal, 0.5 * DEG, 1.0);
    let offsets: Vec<f64> = (0..nominal.dof())
        .map(|_| rng.random_range(-0.3..0.3) * DEG)
        .collect();
    r.with_home_offsets(&offsets)
}

/// Marker centres at `configs` (optionally with isotropic Gaussian noise, mm), and measurements
/// for the index pairs.
fn measure(
    truth: &Robot,
    configs: &[Vec<f64>],
    idx: &[(usize, usize)],
    noise: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<Measurement> {
    let normal = Normal::new(0.0, noise.max(1e-300)).unwrap();
    let centres: Vec<Vector3<f64>> = configs
        .iter()
        .map(|c| {
            let p = truth.tool_point(c);
            if noise > 0.0 {
                p + Vector3::new(normal.sample(rng), normal.sample(rng), normal.sample(rng))
            } else {
                p
            }
        })
        .collect();
    idx.iter()
        .map(|&(a, b)| Measurement {
            theta_a: configs[a].clone(),
            theta_b: configs[b].clone(),
            distance: (centres[b] - centres[a]).norm(),
            sigma: None,
            marker: 0,
        })
        .collect()
}

/// `n_configs` random configurations and `n_pairs` random distinct index pairs among them.
fn design(
    robot: &Robot,
    n_configs: usize,
    n_pairs: usize,
    rng: &mut ChaCha8Rng,
) -> (Vec<Vec<f64>>, Vec<(usize, usize)>) {
    let configs: Vec<Vec<f64>> = (0..n_configs).map(|_| random_config(rng, robot)).collect();
    let mut idx = Vec::with_capacity(n_pairs);
    while idx.len() < n_pairs {
        let a = rng.random_range(0..n_configs);
        let b = rng.random_range(0..n_configs);
        if a != b {
            idx.push((a, b));
        }
    }
    (configs, idx)
}

fn held_out_errors(robot: &Robot, data: &[Measurement]) -> Vec<f64> {
    data.iter()
        .map(|d| d.distance - predicted_distance(robot, &d.theta_a, &d.theta_b))
        .collect()
}

fn rms(x: &[f64]) -> f64 {
    (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt()
}

fn max_abs(x: &[f64]) -> f64 {
    x.iter().fold(0.0f64, |s, v| s.max(v.abs()))
}

#[test]
fn noiseless_random_6r_is_fit_exactly() {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let nominal = random_robot(&mut rng, 6);
    let truth = truth_of(&nominal, &mut rng);
    let (configs, idx) = design(&nominal, 60, 200, &mut rng);
    let train = measure(&truth, &configs, &idx, 0.0, &mut rng);
    let (hconfigs, hidx) = design(&nominal, 40, 100, &mut rng);
    let held = measure(&truth, &hconfigs, &hidx, 0.0, &mut rng);

    let before = max_abs(&held_out_errors(&nominal, &held));
    assert!(before > 0.1, "the perturbation must be visible: {before}");
    let id = identify(&nominal, &train, &IdentifyOptions::default()).unwrap();
    assert!(id.converged);
    assert_eq!(id.parameters, 27);
    assert_eq!(id.rank, 21);
    let after = max_abs(&held_out_errors(&id.robot, &held));
    eprintln!(
        "noiseless 6R: held-out max {before:.3} -> {after:.2e} mm in {} iterations: {:?}",
        id.iterations.len() - 1,
        id.iterations.iter().map(|s| s.max).collect::<Vec<_>>()
    );
    assert!(
        after < 1e-6,
        "held-out max error {after} mm (before {before})"
    );
    // per-iteration statistics: nominal first, decreasing RMS
    assert_eq!(id.iterations[0].iteration, 0);
    assert!((id.iterations[0].max - max_abs(&held_out_errors(&nominal, &train))).abs() < 1e-12);
    assert!(id.iterations.last().unwrap().rms < 1e-7);
    assert!(id
        .iterations
        .windows(2)
        .all(|w| w[1].rms <= w[0].rms * (1.0 + 1e-9)));
    // residuals are measured − predicted by the identified robot
    for (r, d) in id.residuals.iter().zip(&train) {
        assert!(
            (r - (d.distance - predicted_distance(&id.robot, &d.theta_a, &d.theta_b))).abs()
                < 1e-12
        );
    }
    // the exported robot.toml gives the same predictions
    let back = Robot::from_toml_str(&id.robot.to_toml_string()).unwrap();
    assert!(max_abs(&held_out_errors(&back, &held)) < 1e-6);
    for (a, b) in back.joints.iter().zip(&id.robot.joints) {
        assert!((a.axis.norm() - 1.0).abs() < 1e-12);
        assert!((a.axis - b.axis).norm() < 1e-12 && (a.point - b.point).norm() < 1e-9);
    }
}

#[test]
fn home_offsets_alone_are_absorbed() {
    // a home offset of joint i is a rigid motion of every later axis and of the marker, which the
    // 4-per-joint parametrization represents exactly
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let nominal = random_robot(&mut rng, 6);
    let offsets: Vec<f64> = (0..6).map(|_| rng.random_range(-2.0..2.0) * DEG).collect();
    let truth = nominal.with_home_offsets(&offsets);
    let (configs, idx) = design(&nominal, 50, 150, &mut rng);
    let (hc, hi) = design(&nominal, 30, 80, &mut rng);
    // noiseless: fit exactly
    let train = measure(&truth, &configs, &idx, 0.0, &mut rng);
    let held = measure(&truth, &hc, &hi, 0.0, &mut rng);
    let id = identify(&nominal, &train, &IdentifyOptions::default()).unwrap();
    let before = rms(&held_out_errors(&nominal, &held));
    let after = max_abs(&held_out_errors(&id.robot, &held));
    assert!(
        before > 1.0 && after < 1e-6,
        "before {before}, after {after}"
    );
    // with 0.02 mm marker noise: the fit reaches the noise level (the RMS of the noise on a
    // distance is 0.02·√2 mm)
    let train = measure(&truth, &configs, &idx, 0.02, &mut rng);
    let id = identify(&nominal, &train, &IdentifyOptions::default()).unwrap();
    let noise_rms = 0.02 * 2f64.sqrt();
    assert!(
        rms(&id.residuals) < 1.1 * noise_rms,
        "train RMS {}",
        rms(&id.residuals)
    );
    let true_err = rms(&held_out_errors(&id.robot, &held)); // against noiseless held-out distances
    assert!(true_err < noise_rms, "held-out error vs truth {true_err}");
}

/// Plain reference: Gauss–Newton with a finite-difference Jacobian in a different, redundant
/// parametrization (raw axis direction and point of every joint, marker point: 6n + 3 numbers),
/// minimum-norm steps by a pseudo-inverse, axis re-normalized after each step.
fn reference_fd_gauss_newton(nominal: &Robot, data: &[Measurement], iterations: usize) -> Robot {
    let n = nominal.dof();
    let p = 6 * n + 3;
    let pack = |r: &Robot| {
        let mut x = Vec::with_capacity(p);
        for j in &r.joints {
            x.extend(j.axis.iter());
            x.extend(j.point.iter());
        }
        x.extend(r.tool.iter());
        x
    };
    let unpack = |x: &[f64]| {
        let mut r = nominal.clone();
        for (i, j) in r.joints.iter_mut().enumerate() {
            j.axis = Vector3::new(x[6 * i], x[6 * i + 1], x[6 * i + 2]).normalize();
            j.point = Vector3::new(x[6 * i + 3], x[6 * i + 4], x[6 * i + 5]);
        }
        r.tool = Vector3::new(x[6 * n], x[6 * n + 1], x[6 * n + 2]);
        r
    };
    let resid = |r: &Robot| {
        DVector::from_iterator(
            data.len(),
            data.iter()
                .map(|d| d.distance - predicted_distance(r, &d.theta_a, &d.theta_b)),
        )
    };
    let mut x = pack(nominal);
    for _ in 0..iterations {
        let r0 = unpack(&x);
        let res = resid(&r0);
        let mut jac = DMatrix::zeros(data.len(), p);
        for c in 0..p {
            let h = if c < 6 * n && c % 6 < 3 { 1e-5 } else { 1e-3 };
            let mut xp = x.clone();
            xp[c] += h;
            let mut xm = x.clone();
            xm[c] -= h;
            let d = (resid(&unpack(&xm)) - resid(&unpack(&xp))) / (2.0 * h); // ∂predicted/∂x
            jac.set_column(c, &d);
        }
        // min-norm least squares through the symmetric eigen-decomposition of the normal equations
        // (a different algorithm from the crate's QR + Jacobi SVD), relative cut 1e-12 on σ²
        let jtj = jac.transpose() * &jac;
        let eig = jtj.symmetric_eigen();
        let top = eig.eigenvalues.amax();
        let g = jac.transpose() * &res;
        let mut step = DVector::zeros(p);
        for (k, &lam) in eig.eigenvalues.iter().enumerate() {
            if lam > 1e-12 * top {
                let v = eig.eigenvectors.column(k);
                step += v * (v.dot(&g) / lam);
            }
        }
        for (xi, s) in x.iter_mut().zip(step.iter()) {
            *xi += s;
        }
        x = pack(&unpack(&x));
    }
    unpack(&x)
}

#[test]
fn noisy_random_6r_matches_finite_difference_reference() {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let nominal = random_robot(&mut rng, 6);
    let truth = truth_of(&nominal, &mut rng);
    let (configs, idx) = design(&nominal, 60, 240, &mut rng);
    let train = measure(&truth, &configs, &idx, 0.02, &mut rng);
    let (hc, hi) = design(&nominal, 40, 120, &mut rng);
    let held_noisy = measure(&truth, &hc, &hi, 0.02, &mut rng);
    let held_true: Vec<Measurement> = held_noisy
        .iter()
        .map(|m| Measurement {
            distance: predicted_distance(&truth, &m.theta_a, &m.theta_b),
            ..m.clone()
        })
        .collect();

    let ours = identify(&nominal, &train, &IdentifyOptions::default()).unwrap();
    assert!(ours.converged);
    let reference = reference_fd_gauss_newton(&nominal, &train, 8);
    let ours_noisy = rms(&held_out_errors(&ours.robot, &held_noisy));
    let ref_noisy = rms(&held_out_errors(&reference, &held_noisy));
    let ours_true = rms(&held_out_errors(&ours.robot, &held_true));
    let ref_true = rms(&held_out_errors(&reference, &held_true));
    let nominal_rms = rms(&held_out_errors(&nominal, &held_noisy));
    eprintln!("held-out RMS: nominal {nominal_rms:.4}, ours {ours_noisy:.5} (vs truth {ours_true:.5}), FD reference {ref_noisy:.5} (vs truth {ref_true:.5}); {} iterations", ours.iterations.len() - 1);
    // the reference itself must be a sane fit for the comparison to mean anything
    assert!(
        ref_noisy < 2.0 * 0.02 * 2f64.sqrt() && ref_true < 0.05,
        "reference failed: {ref_noisy} / {ref_true}"
    );
    assert!(
        nominal_rms > 10.0 * ours_noisy,
        "calibration must help: {nominal_rms} vs {ours_noisy}"
    );
    assert!(
        ours_noisy <= 1.3 * ref_noisy,
        "held-out RMS {ours_noisy} vs reference {ref_noisy}"
    );
    assert!(
        ours_true <= 1.3 * ref_true,
        "held-out RMS vs truth {ours_true} vs reference {ref_true}"
    );
    // standard deviations: finite and positive for every parameter with an identifiable component
    assert_eq!(ours.estimates.len(), 27);
    assert!(ours
        .estimates
        .iter()
        .all(|e| e.std.is_finite() && e.std >= 0.0));
    assert!(ours.estimates.iter().any(|e| e.std > 0.0));
}

#[test]
fn identification_is_deterministic() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let nominal = random_robot(&mut rng, 5);
    let truth = truth_of(&nominal, &mut rng);
    let (configs, idx) = design(&nominal, 40, 120, &mut rng);
    let train = measure(&truth, &configs, &idx, 0.02, &mut rng);
    let a = identify(&nominal, &train, &IdentifyOptions::default()).unwrap();
    let b = identify(&nominal, &train, &IdentifyOptions::default()).unwrap();
    assert_eq!(a.robot.to_toml_string(), b.robot.to_toml_string());
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.residuals), bits(&b.residuals));
    assert_eq!(bits(&a.singular_values), bits(&b.singular_values));
    assert_eq!(a.iterations, b.iterations);
    assert_eq!(a.estimates, b.estimates);
    assert_eq!(a.null_directions, b.null_directions);
}

#[test]
fn youbot_from_combined_and_random_pairs() {
    let nominal = presets::youbot();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let truth = truth_of(&nominal, &mut rng);
    let mut ps = pairs::generate(&nominal, Method::Random, 100, &mut rng);
    ps.extend(pairs::generate(&nominal, Method::Combined, 52, &mut rng));
    let data: Vec<Measurement> = ps
        .iter()
        .map(|p| Measurement {
            theta_a: p.a.clone(),
            theta_b: p.b.clone(),
            distance: predicted_distance(&truth, &p.a, &p.b),
            sigma: None,
            marker: 0,
        })
        .collect();
    let id = identify(&nominal, &data, &IdentifyOptions::default()).unwrap();
    assert_eq!(id.parameters, 23);
    assert_eq!(id.rank, 17);
    assert!(max_abs(&id.residuals) < 1e-6);
    let held: Vec<Measurement> = pairs::generate(&nominal, Method::Random, 50, &mut rng)
        .iter()
        .map(|p| Measurement {
            theta_a: p.a.clone(),
            theta_b: p.b.clone(),
            distance: predicted_distance(&truth, &p.a, &p.b),
            sigma: None,
            marker: 0,
        })
        .collect();
    assert!(max_abs(&held_out_errors(&id.robot, &held)) < 1e-6);
    assert_eq!(id.null_directions.len(), 6);
    // names and limits survive the export
    assert_eq!(id.robot.joint_names(), nominal.joint_names());
    assert_eq!(id.robot.joints[3].limits, nominal.joints[3].limits);
}

#[test]
fn rotate_joint_data_only_fits_what_it_sees() {
    // mode 1 sees one number per joint; identification from it must not move the null directions
    let nominal = presets::youbot();
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let truth = truth_of(&nominal, &mut rng);
    let ps = pairs::generate(&nominal, Method::RotateJoint, 40, &mut rng);
    let data: Vec<Measurement> = ps
        .iter()
        .map(|p| Measurement {
            theta_a: p.a.clone(),
            theta_b: p.b.clone(),
            distance: predicted_distance(&truth, &p.a, &p.b),
            sigma: None,
            marker: 0,
        })
        .collect();
    let id = identify(&nominal, &data, &IdentifyOptions::default()).unwrap();
    assert_eq!(id.rank, 5);
    eprintln!(
        "mode 1: {:?}",
        id.iterations
            .iter()
            .map(|s| (s.max, s.step_norm, s.lambda))
            .collect::<Vec<_>>()
    );
    assert!(max_abs(&id.residuals) < 1e-6, "{}", max_abs(&id.residuals));
    assert_eq!(id.null_directions.len(), 23 - 5);
    assert!(id.estimates.iter().all(|e| !e.identifiable));
}

#[test]
fn sigma_weights_and_huber_limit_outliers() {
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let nominal = random_robot(&mut rng, 4);
    let truth = truth_of(&nominal, &mut rng);
    let (configs, idx) = design(&nominal, 40, 150, &mut rng);
    let mut train = measure(&truth, &configs, &idx, 0.01, &mut rng);
    for k in [3, 50, 97, 120] {
        train[k].distance += 5.0; // gross outliers
    }
    let (hc, hi) = design(&nominal, 30, 80, &mut rng);
    let held = measure(&truth, &hc, &hi, 0.0, &mut rng);
    let ls = identify(&nominal, &train, &IdentifyOptions::default()).unwrap();
    let hub = identify(
        &nominal,
        &train,
        &IdentifyOptions {
            huber: Some(0.05),
            ..Default::default()
        },
    )
    .unwrap();
    let e_ls = rms(&held_out_errors(&ls.robot, &held));
    let e_hub = rms(&held_out_errors(&hub.robot, &held));
    assert!(e_hub < 0.3 * e_ls, "huber {e_hub} vs least squares {e_ls}");
    // the same outliers declared with a large σ are down-weighted as well
    let mut weighted = train.clone();
    for (k, m) in weighted.iter_mut().enumerate() {
        m.sigma = Some(if [3, 50, 97, 120].contains(&k) {
            100.0
        } else {
            0.01
        });
    }
    let w = identify(&nominal, &weighted, &IdentifyOptions::default()).unwrap();
    let e_w = rms(&held_out_errors(&w.robot, &held));
    assert!(e_w < 0.3 * e_ls, "weighted {e_w} vs least squares {e_ls}");
}

#[test]
fn bad_measurements_are_rejected() {
    let r = presets::youbot();
    let ok = Measurement {
        theta_a: vec![0.0; 5],
        theta_b: vec![0.1, 0.2, 0.3, 0.4, 0.5],
        distance: 100.0,
        sigma: None,
        marker: 0,
    };
    let opts = IdentifyOptions::default();
    assert_eq!(identify(&r, &[], &opts).unwrap_err(), IdentifyError::NoData);
    let e = identify(
        &r,
        &[
            ok.clone(),
            Measurement {
                theta_b: vec![0.0; 4],
                ..ok.clone()
            },
        ],
        &opts,
    )
    .unwrap_err();
    assert_eq!(
        e,
        IdentifyError::JointCount {
            index: 1,
            which: "theta_b",
            expected: 5,
            found: 4
        }
    );
    let e = identify(
        &r,
        &[Measurement {
            distance: f64::NAN,
            ..ok.clone()
        }],
        &opts,
    )
    .unwrap_err();
    assert_eq!(
        e,
        IdentifyError::NotFinite {
            index: 0,
            field: "distance"
        }
    );
    let e = identify(
        &r,
        &[Measurement {
            sigma: Some(0.0),
            marker: 0,
            ..ok.clone()
        }],
        &opts,
    )
    .unwrap_err();
    assert!(matches!(e, IdentifyError::BadSigma { index: 0, .. }));
    let e = identify(
        &r,
        &[Measurement {
            theta_b: vec![0.0; 5],
            ..ok.clone()
        }],
        &opts,
    )
    .unwrap_err();
    assert_eq!(e, IdentifyError::ZeroDistance { index: 0 });
    assert!(e.to_string().starts_with("every measurement"), "{e}");
    // beside informative data a repeated pose is not an error: it is not fitted
    let repeat = Measurement {
        theta_b: vec![0.0; 5],
        distance: 0.02,
        ..ok.clone()
    };
    let id = identify(&r, &[ok.clone(), repeat], &opts).unwrap();
    assert_eq!(id.residuals.len(), 2);
}

/// The covariance predicts the scatter of held-out predictions over repeated noisy experiments
/// (independent distance noise, as the covariance assumes).
#[test]
fn covariance_predicts_monte_carlo_scatter() {
    let mut rng = ChaCha8Rng::seed_from_u64(404);
    let nominal = random_robot(&mut rng, 4);
    let truth = truth_of(&nominal, &mut rng);
    let (configs, idx) = design(&nominal, 40, 150, &mut rng);
    let clean = measure(&truth, &configs, &idx, 0.0, &mut rng);
    let probe = (
        random_config(&mut rng, &nominal),
        random_config(&mut rng, &nominal),
    );
    let noise = Normal::new(0.0, 0.05).unwrap();
    let mut predictions = Vec::new();
    let mut predicted_std = Vec::new();
    for _ in 0..40 {
        let data: Vec<Measurement> = clean
            .iter()
            .map(|m| Measurement {
                distance: m.distance + noise.sample(&mut rng),
                ..m.clone()
            })
            .collect();
        let id = identify(&nominal, &data, &IdentifyOptions::default()).unwrap();
        predictions.push(predicted_distance(&id.robot, &probe.0, &probe.1));
        let mut dm = calib::model::DistanceModel::new_in(&id.robot, Some(&id.reference));
        let mut g = vec![0.0; 19];
        dm.distance_and_row(&probe.0, &probe.1, &mut g);
        let g = DVector::from_vec(g);
        predicted_std.push((g.transpose() * &id.covariance * &g)[(0, 0)].sqrt());
    }
    let mean = predictions.iter().sum::<f64>() / 40.0;
    let empirical = (predictions.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 39.0).sqrt();
    let predicted = predicted_std.iter().sum::<f64>() / 40.0;
    eprintln!("probe distance std: empirical {empirical:.5} mm, predicted {predicted:.5} mm");
    assert!(
        predicted > 0.0 && empirical / predicted > 0.6 && empirical / predicted < 1.6,
        "{empirical} vs {predicted}"
    );
}

/// Issue 12 (`converged` reported true whenever no step lowers the objective, even at iteration
/// 1): with the damping so large that every step is ~1e-30 mm, the first step is "short" and
/// lowers nothing; that is not convergence.
#[test]
fn converged_is_not_claimed_when_no_step_lowers_the_objective() {
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let nominal = random_robot(&mut rng, 4);
    let truth = truth_of(&nominal, &mut rng);
    let (configs, idx) = design(&nominal, 30, 120, &mut rng);
    let data = measure(&truth, &configs, &idx, 0.0, &mut rng);
    let stuck = identify(
        &nominal,
        &data,
        &IdentifyOptions {
            initial_lambda: 1e30,
            max_iterations: 2,
            ..IdentifyOptions::default()
        },
    )
    .unwrap();
    assert!(!stuck.converged, "{:?}", stuck.iterations);
    assert!(stuck.iterations.last().unwrap().rms > 0.1);
    // the same data with the default damping converge, and say so
    let ok = identify(&nominal, &data, &IdentifyOptions::default()).unwrap();
    assert!(ok.converged && ok.iterations.last().unwrap().rms < 1e-9);
}

/// Issue 9 (rank frozen at the nominal): a UR-like arm has axes 2, 3, 4, 6 parallel at home, so
/// the Jacobian at the nominal has a lower rank than at the identified (real) robot; the rank
/// reported is the one at the estimate, equal to an independent finite-difference rank there.
#[test]
fn rank_is_re_evaluated_at_the_estimate() {
    let nominal = presets::ur_like();
    let mut rng = ChaCha8Rng::seed_from_u64(78);
    let truth = perturbed(&mut rng, &nominal, 1e-3, 0.5);
    let (configs, idx) = design(&nominal, 30, 300, &mut rng);
    let data = measure(&truth, &configs, &idx, 0.0, &mut rng);
    let pairs: Vec<calib::Pair> = idx
        .iter()
        .map(|&(a, b)| calib::Pair {
            a: configs[a].clone(),
            b: configs[b].clone(),
        })
        .collect();
    let at_nominal = common::rank_pivoted(&common::fd_jacobian(&nominal, &pairs, 1e-4), 1e-7);
    let id = identify(&nominal, &data, &IdentifyOptions::default()).unwrap();
    let at_estimate = common::rank_pivoted(&common::fd_jacobian(&id.robot, &pairs, 1e-4), 1e-7);
    eprintln!("UR-like rank: {at_nominal} at the nominal (FD), {at_estimate} at the estimate (FD), reported {}", id.rank);
    assert_eq!(at_nominal, 19);
    assert_eq!(at_estimate, 21);
    assert_eq!(id.rank, at_estimate);
    assert!(id.converged);
    let held = measure(&truth, &configs, &idx, 0.0, &mut rng);
    assert!(max_abs(&held_out_errors(&id.robot, &held)) < 1e-6);
}
