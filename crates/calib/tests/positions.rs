//! Positions with each frame's rigid transform identified with the robot
//! (`identify::identify_positions`).
use calib::identify::{identify_positions, Position};
use calib::model::{self, rigid_motion_directions};
use calib::se3::{exp_so3, Rigid};
use calib::synthetic::{perturbed, random_config};
use calib::{IdentifyError, IdentifyOptions, Robot};
use nalgebra::{DVector, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn frame(rng: &mut impl Rng) -> Rigid {
    Rigid {
        rot: exp_so3(&Vector3::new(
            rng.random_range(-2.0..2.0),
            rng.random_range(-2.0..2.0),
            rng.random_range(-2.0..2.0),
        )),
        trans: Vector3::new(
            rng.random_range(-3000.0..3000.0),
            rng.random_range(-3000.0..3000.0),
            rng.random_range(-3000.0..3000.0),
        ),
    }
}

fn positions(
    truth: &Robot,
    frames: &[Rigid],
    n: usize,
    noise: f64,
    rng: &mut impl Rng,
) -> Vec<Position> {
    (0..n)
        .map(|i| {
            let theta = random_config(rng, truth);
            let f = i % frames.len();
            let e = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0) * noise * 3f64.sqrt());
            Position {
                centre: frames[f].transform_point(&truth.tool_point(&theta)) + e,
                theta,
                sigma: (noise > 0.0).then_some(noise),
                marker: 0,
                frame: f,
            }
        })
        .collect()
}

/// The robot with `x` (scaled coordinates) removed along the rigid motions of the whole robot,
/// so that its base is where the nominal's is: the gauge the identification keeps.
fn without_rigid_motion(nominal: &Robot, x: &[f64]) -> Vec<f64> {
    let scales = model::column_scales(nominal);
    let dirs: Vec<DVector<f64>> = rigid_motion_directions(nominal)
        .iter()
        .map(|d| DVector::from_iterator(d.len(), d.iter().zip(&scales).map(|(a, s)| a / s)))
        .collect();
    // Gram–Schmidt in scaled coordinates, then project
    let mut basis: Vec<DVector<f64>> = Vec::new();
    for d in dirs {
        let mut v = d.clone();
        for b in &basis {
            v -= b * b.dot(&d);
        }
        basis.push(v.normalize());
    }
    let mut y = DVector::from_iterator(x.len(), x.iter().zip(&scales).map(|(a, s)| a / s));
    for b in &basis {
        let c = b.dot(&y);
        y -= b * c;
    }
    y.iter().zip(&scales).map(|(a, s)| a * s).collect()
}

/// Exact positions in two frames: the identified robot and its frames put every fresh pose where
/// the true robot in the true frames does, and when the true robot's base is the nominal's (no
/// rigid motion of the whole robot in its errors) the frames are the true ones.
#[test]
fn exact_positions_give_the_frames_and_the_robot() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for nominal in [calib::presets::ur_like(), calib::presets::youbot()] {
        let raw = perturbed(&mut rng, &nominal, 0.004, 0.8);
        let x = calib::identify::deviation(&nominal, &raw);
        let truth = calib::model::perturb(&nominal, &without_rigid_motion(&nominal, &x));
        let frames = [frame(&mut rng), frame(&mut rng)];
        let data = positions(&truth, &frames, 80, 0.0, &mut rng);
        let fit =
            identify_positions(&nominal, &nominal, &data, &IdentifyOptions::default()).unwrap();
        assert!(fit.converged, "{}", nominal.name);
        assert_eq!(fit.frames.len(), 2);
        for _ in 0..50 {
            let t = random_config(&mut rng, &nominal);
            for (f, tf) in frames.iter().enumerate() {
                let want = tf.transform_point(&truth.tool_point(&t));
                let got = fit.frames[f].transform_point(&fit.robot.tool_point(&t));
                assert!(
                    (got - want).norm() < 1e-5,
                    "{}: {}",
                    nominal.name,
                    (got - want).norm()
                );
            }
        }
        // the gauge: the base stays the nominal's, so the frames are the true ones (to second
        // order in the errors, which the projection above removes only to first order)
        for (got, want) in fit.frames.iter().zip(&frames) {
            let d = got.compose(&want.inverse());
            let angle = calib::se3::log_so3(&d.rot).norm();
            assert!(
                angle < 1e-5,
                "{}: rotation off by {angle} rad",
                nominal.name
            );
            assert!(
                d.trans.norm() < 0.05,
                "{}: {} mm",
                nominal.name,
                d.trans.norm()
            );
        }
        // the rank is the distances' on the same data, at their solution (the 6 rigid motions
        // of the whole robot are the frames')
        let pairs: Vec<calib::Measurement> = (0..data.len())
            .flat_map(|i| (i + 1..data.len()).map(move |j| (i, j)))
            .filter(|&(i, j)| data[i].frame == data[j].frame)
            .map(|(i, j)| calib::Measurement {
                theta_a: data[i].theta.clone(),
                theta_b: data[j].theta.clone(),
                distance: (data[j].centre - data[i].centre).norm(),
                sigma: None,
                marker: 0,
            })
            .collect();
        let distance_rank = calib::identify(&nominal, &pairs, &IdentifyOptions::default())
            .unwrap()
            .rank;
        assert_eq!(fit.rank, distance_rank, "{}", nominal.name);
    }
}

/// A frame that cannot fix its transform is refused, naming it.
#[test]
fn a_frame_of_too_few_or_collinear_poses_is_refused() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let nominal = calib::presets::ur_like();
    let frames = [frame(&mut rng), frame(&mut rng)];
    let mut data = positions(&nominal, &frames[..1], 30, 0.01, &mut rng);
    // frame 1: two poses
    for mut d in positions(&nominal, &frames[1..], 2, 0.01, &mut rng) {
        d.frame = 1;
        data.push(d);
    }
    let err =
        identify_positions(&nominal, &nominal, &data, &IdentifyOptions::default()).unwrap_err();
    assert_eq!(
        err,
        IdentifyError::FrameDegenerate {
            frame: 1,
            positions: 2
        }
    );
    assert!(
        err.to_string().starts_with("frame 1: its 2 positions"),
        "{err}"
    );
    // frame 1: five repeats of one pose
    data.truncate(30);
    let same = random_config(&mut rng, &nominal);
    for _ in 0..5 {
        data.push(Position {
            theta: same.clone(),
            centre: frames[1].transform_point(&nominal.tool_point(&same)),
            sigma: None,
            marker: 0,
            frame: 1,
        });
    }
    assert!(matches!(
        identify_positions(&nominal, &nominal, &data, &IdentifyOptions::default()),
        Err(IdentifyError::FrameDegenerate { frame: 1, .. })
    ));
}

/// `calibrate` in positions mode: the frame's transform is recovered within its σ (the
/// Mahalanobis distance of its error, over seeds, is a χ² of 6 degrees of freedom), and the
/// robot predicts fresh poses of the true robot as well as distances do.
#[test]
fn calibrated_positions_recover_the_frame_within_its_sigma() {
    use calib::calibrate::{calibrate, CalibrateOptions, Observations, ScanCentre};
    let mut d2 = Vec::new();
    for seed in 0..12u64 {
        // the youBot, and the UR-like arm with its marker off the last axis (on the axis, the
        // axis' tilt is all but unidentifiable and the linearized σ of everything tied to it
        // is not to be trusted)
        let nominal = if seed % 2 == 0 {
            calib::presets::youbot()
        } else {
            let mut r = calib::presets::ur_like();
            r.tool += Vector3::new(40.0, 0.0, 30.0);
            r
        };
        let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
        let raw = perturbed(&mut rng, &nominal, 0.004, 0.8);
        let x = calib::identify::deviation(&nominal, &raw);
        let truth = calib::model::perturb(&nominal, &without_rigid_motion(&nominal, &x));
        let tf = frame(&mut rng);
        let joint = 0.003f64.to_radians();
        let scans: Vec<ScanCentre> = (0..200)
            .map(|_| {
                let theta = random_config(&mut rng, &nominal);
                let real: Vec<f64> = theta
                    .iter()
                    .map(|t| t + rng.random_range(-1.0..1.0) * joint * 3f64.sqrt())
                    .collect();
                let e = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0) * 0.02 * 3f64.sqrt());
                ScanCentre {
                    centre: tf.transform_point(&truth.tool_point(&real)) + e,
                    theta,
                    covariance: nalgebra::Matrix3::zeros(),
                    frame: 0,
                    marker: 0,
                }
            })
            .collect();
        let keys: Vec<u64> = (0..200u64).map(calib::pairs::mix64).collect();
        let pairs = calib::pairs::random_graph(&keys, 10);
        let opts = CalibrateOptions {
            observations: Observations::Positions,
            ..CalibrateOptions::default()
        };
        let cal = calibrate(&nominal, &scans, &pairs, &opts).unwrap();
        assert!(cal.accuracy.improved, "seed {seed}: {:?}", cal.accuracy);
        assert_eq!(cal.frames.len(), 1);
        let est = &cal.frames[0];
        assert_eq!(est.scans, 200);
        // the error as the small motion (ω, v) that carries the estimate onto the truth
        let d = tf.compose(&est.frame_from_base.inverse());
        let w = calib::se3::log_so3(&d.rot);
        let xi = nalgebra::Vector6::new(w.x, w.y, w.z, d.trans.x, d.trans.y, d.trans.z);
        let inv = est.covariance.try_inverse().unwrap();
        d2.push((xi.transpose() * inv * xi)[(0, 0)]);
        // σ of µrad and µm: not zero, not absurd
        let sd = est.covariance.diagonal().map(f64::sqrt);
        assert!(sd.iter().all(|&s| s > 1e-8 && s < 0.1), "{sd:?}");
    }
    let mean = d2.iter().sum::<f64>() / d2.len() as f64;
    eprintln!("Mahalanobis² of the frame errors: {d2:?}");
    // χ²₆: mean 6, P(> 22.5) = 0.001 each
    assert!(d2.iter().all(|&v| v < 22.5), "{d2:?}");
    assert!(
        mean > 1.5 && mean < 13.0,
        "mean Mahalanobis² {mean}: {d2:?}"
    );
}
