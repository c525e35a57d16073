//! ICP on synthetic surfaces with a known transform.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use registration::{icp, IcpError, IcpMethod, IcpOptions, RobustKernel};

/// A wavy 100 × 100 mm patch with features in every direction (so the pose is determined).
fn surface(x: f64, y: f64) -> Point3<f64> {
    Point3::new(
        x,
        y,
        8.0 * (x / 14.0).sin() * (y / 19.0).cos() + 0.002 * x * y,
    )
}

fn target_grid() -> Vec<Point3<f64>> {
    let mut v = Vec::new();
    for i in 0..240 {
        for j in 0..240 {
            v.push(surface(
                -50.0 + i as f64 * 100.0 / 239.0,
                -50.0 + j as f64 * 100.0 / 239.0,
            ));
        }
    }
    v
}

/// Random points on the inner part of the surface, with noise, expressed in a source frame:
/// returns (source points, target_from_source truth).
fn source_cloud(n: usize, sigma: f64, seed: u64) -> (Vec<Point3<f64>>, Isometry3<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, sigma).unwrap();
    let truth = Isometry3::from_parts(
        Translation3::new(12.0, -30.0, 7.0),
        UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
    );
    let inv = truth.inverse();
    let pts = (0..n)
        .map(|_| {
            let p = surface(rng.random_range(-35.0..35.0), rng.random_range(-35.0..35.0));
            let p = p + Vector3::new(
                noise.sample(&mut rng),
                noise.sample(&mut rng),
                noise.sample(&mut rng),
            );
            inv * p
        })
        .collect();
    (pts, truth)
}

/// A start `deg` degrees and `mm` millimetres away from the truth.
fn offset(truth: &Isometry3<f64>, deg: f64, mm: f64) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_scaled_axis(
        Vector3::new(1.0, -2.0, 0.5).normalize() * deg.to_radians(),
    );
    Isometry3::from_parts(Translation3::from(Vector3::new(0.6, 0.0, -0.8) * mm), rot) * truth
}

fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>, pts: &[Point3<f64>]) -> f64 {
    pts.iter()
        .map(|p| (a * p - b * p).norm())
        .fold(0.0, f64::max)
}

#[test]
fn point_to_point_recovers_the_transform_of_a_subset() {
    // the classic setting of point-to-point: the source is a noisy subset of the target points
    // (randomly placed: a subset of a regular grid has lattice-shifted fixed points)
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let target: Vec<Point3<f64>> = (0..40000)
        .map(|_| surface(rng.random_range(-50.0..50.0), rng.random_range(-50.0..50.0)))
        .collect();
    let (_, truth) = source_cloud(1, 0.0, 1);
    let noise = Normal::new(0.0, 0.01).unwrap();
    let mut source = Vec::new();
    for p in &target {
        if p.x.abs() < 35.0 && p.y.abs() < 35.0 && rng.random_bool(0.1) {
            let e = Vector3::new(
                noise.sample(&mut rng),
                noise.sample(&mut rng),
                noise.sample(&mut rng),
            );
            source.push(truth.inverse() * (p + e));
        }
    }
    let init = offset(&truth, 4.0, 3.0);
    let opts = IcpOptions {
        method: IcpMethod::PointToPoint,
        max_distances: vec![8.0, 3.0, 1.0],
        max_iterations: 300,
        rotation_tolerance: 0.0,
        translation_tolerance: 0.0,
        ..IcpOptions::default()
    };
    let r = icp(&source, &target, &init, &opts).unwrap();
    let err = pose_error(&r.target_from_source, &truth, &source);
    assert!(err < 0.02, "max error {err} mm, {r:?}");
    assert!(r.fitness > 0.99 && r.rmse < 0.03, "{r:?}");
}

#[test]
fn point_to_plane_and_point_to_point_on_a_resampled_surface() {
    let target = target_grid();
    let (source, truth) = source_cloud(3000, 0.01, 1);
    let init = offset(&truth, 4.0, 3.0);
    assert!(pose_error(&init, &truth, &source) > 3.0);
    for method in [IcpMethod::PointToPoint, IcpMethod::PointToPlane] {
        let opts = IcpOptions {
            method,
            max_distances: vec![8.0, 3.0, 1.0],
            max_iterations: 100,
            ..IcpOptions::default()
        };
        let r = icp(&source, &target, &init, &opts).unwrap();
        let err = pose_error(&r.target_from_source, &truth, &source);
        // grid spacing 0.42 mm: point-to-point is limited by the sampling (and crawls along
        // the surface), point-to-plane is not
        let tol = if method == IcpMethod::PointToPlane {
            0.02
        } else {
            0.6
        };
        assert!(err < tol, "{method:?}: max error {err} mm, {r:?}");
        assert!(r.fitness > 0.99, "{r:?}");
        assert!(
            r.converged && r.iterations > 1 && r.iterations <= 300,
            "{r:?}"
        );
        assert!(r.rmse > 0.0 && r.rmse < 0.6, "{r:?}");
    }
}

#[test]
fn correspondences_are_bounded_by_the_maximum_distance() {
    let target = target_grid();
    let (mut source, truth) = source_cloud(2000, 0.0, 2);
    // 500 points 30 mm above the surface: never within the 2 mm bound
    let far: Vec<_> = source_cloud(500, 0.0, 3)
        .0
        .iter()
        .map(|p| truth.inverse() * (truth * p + Vector3::new(0.0, 0.0, 30.0)))
        .collect();
    source.extend(far);
    let opts = IcpOptions {
        max_distances: vec![2.0, 1.0],
        ..IcpOptions::default()
    };
    let r = icp(&source, &target, &offset(&truth, 1.0, 0.5), &opts).unwrap();
    assert_eq!(r.correspondences, 2000);
    assert!((r.fitness - 0.8).abs() < 1e-12, "{r:?}");
    assert!(pose_error(&r.target_from_source, &truth, &source) < 0.02);
}

#[test]
fn robust_kernel_resists_outliers_inside_the_bound() {
    let target = target_grid();
    let (mut source, truth) = source_cloud(2000, 0.005, 4);
    // 30% of points displaced 0.8 mm along +z of the target (inside the 1 mm bound): a bias
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for p in source.iter_mut() {
        if rng.random_bool(0.3) {
            *p = truth.inverse() * (truth * *p + Vector3::new(0.0, 0.0, 0.8));
        }
    }
    let init = offset(&truth, 0.5, 0.3);
    let run = |kernel| {
        let opts = IcpOptions {
            max_distances: vec![1.0],
            max_iterations: 100,
            kernel,
            ..IcpOptions::default()
        };
        let r = icp(&source, &target, &init, &opts).unwrap();
        pose_error(&r.target_from_source, &truth, &source)
    };
    let l2 = run(RobustKernel::L2);
    let tukey = run(RobustKernel::Tukey { k: 0.4 });
    let cauchy = run(RobustKernel::Cauchy { k: 0.1 });
    let huber = run(RobustKernel::Huber { k: 0.1 });
    assert!(huber < l2 / 1.5, "huber {huber} l2 {l2}");
    eprintln!("l2 {l2} tukey {tukey} cauchy {cauchy}");
    assert!(l2 > 0.15, "the outliers bias plain least squares: {l2}");
    assert!(tukey < 0.03 && tukey < l2 / 5.0, "tukey {tukey} l2 {l2}");
    assert!(cauchy < l2 / 2.0, "cauchy {cauchy} l2 {l2}");
}

#[test]
fn coarse_to_fine_reaches_what_a_fine_threshold_alone_cannot() {
    let target = target_grid();
    let (source, truth) = source_cloud(2000, 0.01, 6);
    let init = offset(&truth, 3.0, 6.0);
    let fine_only = IcpOptions {
        max_distances: vec![0.5],
        ..IcpOptions::default()
    };
    let ok_fine = icp(&source, &target, &init, &fine_only)
        .map(|r| pose_error(&r.target_from_source, &truth, &source) < 0.05)
        .unwrap_or(false);
    assert!(
        !ok_fine,
        "a 0.5 mm bound alone should not converge from 6 mm away"
    );
    let schedule = IcpOptions {
        max_distances: vec![10.0, 3.0, 1.0, 0.5],
        ..IcpOptions::default()
    };
    let r = icp(&source, &target, &init, &schedule).unwrap();
    assert!(
        pose_error(&r.target_from_source, &truth, &source) < 0.02,
        "{r:?}"
    );
}

#[test]
fn results_are_reproducible_bit_for_bit() {
    let target = target_grid();
    let (source, truth) = source_cloud(5000, 0.02, 7);
    let init = offset(&truth, 2.0, 2.0);
    let opts = IcpOptions::default();
    let a = icp(&source, &target, &init, &opts).unwrap();
    let b = icp(&source, &target, &init, &opts).unwrap();
    assert_eq!(
        a.target_from_source.to_homogeneous(),
        b.target_from_source.to_homogeneous()
    );
    assert_eq!(
        (a.rmse, a.fitness, a.iterations),
        (b.rmse, b.fitness, b.iterations)
    );
}

#[test]
fn zero_iterations_reports_the_start() {
    let target = target_grid();
    let (source, truth) = source_cloud(1000, 0.0, 8);
    let opts = IcpOptions {
        max_iterations: 0,
        max_distances: vec![1.0],
        ..IcpOptions::default()
    };
    let r = icp(&source, &target, &truth, &opts).unwrap();
    assert_eq!(r.iterations, 0);
    assert_eq!(r.target_from_source, truth);
    assert_eq!(r.fitness, 1.0);
    assert!(r.rmse < 0.6);
}

#[test]
fn errors_are_typed() {
    let target = target_grid();
    let (source, truth) = source_cloud(100, 0.0, 9);
    let o = IcpOptions::default();
    assert_eq!(
        icp(&[], &target, &truth, &o).unwrap_err(),
        IcpError::EmptySource
    );
    assert_eq!(
        icp(&source, &[], &truth, &o).unwrap_err(),
        IcpError::EmptyTarget
    );
    let far = Isometry3::translation(0.0, 0.0, 500.0) * truth;
    assert!(matches!(
        icp(&source, &target, &far, &o),
        Err(IcpError::TooFewCorrespondences { found: 0, .. })
    ));
    let bad = IcpOptions {
        max_distances: vec![],
        ..IcpOptions::default()
    };
    assert!(matches!(
        icp(&source, &target, &truth, &bad),
        Err(IcpError::InvalidOptions(_))
    ));
    let bad = IcpOptions {
        max_distances: vec![1.0, -1.0],
        ..IcpOptions::default()
    };
    assert!(matches!(
        icp(&source, &target, &truth, &bad),
        Err(IcpError::InvalidOptions(_))
    ));
    let bad = IcpOptions {
        kernel: RobustKernel::Tukey { k: 0.0 },
        ..IcpOptions::default()
    };
    assert!(matches!(
        icp(&source, &target, &truth, &bad),
        Err(IcpError::InvalidOptions(_))
    ));
}

#[test]
fn reported_rmse_and_fitness_match_a_fresh_evaluation() {
    // the passes reuse the last correspondences to tighten the query bound; the answer must be
    // what fresh bounded queries give at the final transform
    use registration::evaluate;
    use registration::IcpTarget;
    let target = target_grid();
    let (mut source, truth) = source_cloud(4000, 0.03, 12);
    source.extend(
        source_cloud(300, 0.0, 13)
            .0
            .iter()
            .map(|p| p + Vector3::new(0.0, 0.0, 0.7)),
    );
    let opts = IcpOptions {
        max_distances: vec![6.0, 1.5, 0.4],
        ..IcpOptions::default()
    };
    let r = icp(&source, &target, &offset(&truth, 3.0, 2.0), &opts).unwrap();
    let t = IcpTarget::new(&target);
    let (rmse, fitness, count) = evaluate(&source, &t, &r.target_from_source, 0.4);
    assert_eq!(count, r.correspondences);
    assert!(
        (rmse - r.rmse).abs() < 1e-12 && fitness == r.fitness,
        "{rmse} {fitness} {r:?}"
    );
    assert!(
        r.fitness < 1.0 && r.fitness > 0.9,
        "some points have no match within 0.4: {r:?}"
    );
}

#[test]
fn prepared_target_with_given_normals() {
    use registration::estimate_normals;
    use registration::{icp_to_target, IcpTarget};
    let target = target_grid();
    let (source, truth) = source_cloud(2000, 0.01, 14);
    let normals = estimate_normals(&target, 12);
    assert!(matches!(
        IcpTarget::with_normals(&target, &normals[1..]),
        Err(IcpError::NormalsMismatch { .. })
    ));
    let t = IcpTarget::with_normals(&target, &normals).unwrap();
    let init = offset(&truth, 3.0, 2.0);
    let opts = IcpOptions::default();
    let a = icp_to_target(&source, &t, &init, &opts).unwrap();
    assert!(
        pose_error(&a.target_from_source, &truth, &source) < 0.02,
        "{a:?}"
    );
    // zero normals carry no point-to-plane information: with all of them zero there is no
    // update to compute
    let zeros = vec![Vector3::zeros(); target.len()];
    let z = IcpTarget::with_normals(&target, &zeros).unwrap();
    assert_eq!(
        icp_to_target(&source, &z, &init, &opts).unwrap_err(),
        IcpError::Degenerate
    );
}
