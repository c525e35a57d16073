//! Template marker on synthetic scans: an asymmetric cluster of three spheres seen from one side.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use registration::orientations;
use registration::{locate_template, SearchRegion, TemplateError, TemplateMarker, TemplateOptions};

#[path = "template_scene.rs"]
mod scene;
use scene::{pose, scan, template};

#[test]
fn located_in_a_region_without_a_prior() {
    let t = template();
    let truth = pose();
    let s = scan(&truth, 2);
    let true_center = truth * t.tool_point;
    let mut opts = TemplateOptions::for_template(&t);
    // a rough region: 10 mm off the marker, large enough to hold it and some clutter
    opts.region = Some(SearchRegion::Ball {
        center: true_center + Vector3::new(6.0, -5.0, 5.0),
        radius: 40.0,
    });
    let fit = locate_template(&s, &t, &opts).unwrap();
    let err = (fit.center - true_center).norm();
    eprintln!("centre error {err} mm, {fit:?}");
    assert!(err < 0.05, "centre error {err} mm");
    assert!(fit.crop_points > fit.inliers, "the crop holds clutter too");
    // rmse is point-to-point to the template samples (spacing ~0.5 mm), not the surface
    assert!(fit.fitness > 0.8 && fit.rmse < 0.3, "{fit:?}");
    assert_eq!(fit.hypotheses, opts.orientations);
    // the orientation is right too, not only the tool point
    let rot_err = (fit.scan_from_template.rotation.inverse() * truth.rotation).angle();
    assert!(
        rot_err < 0.2f64.to_radians(),
        "rotation error {rot_err} rad"
    );
}

#[test]
fn located_from_a_prior_pose() {
    let t = template();
    let truth = pose();
    let s = scan(&truth, 3);
    let mut opts = TemplateOptions::for_template(&t);
    // 2-3 mm and ~8° off, in the marker's frame
    let rough = truth
        * Isometry3::from_parts(
            Translation3::new(2.0, 1.0, -2.0),
            UnitQuaternion::from_euler_angles(0.1, 0.05, -0.1),
        );
    assert!((rough * t.tool_point - truth * t.tool_point).norm() > 2.0);
    opts.initial = Some(rough);
    opts.region = Some(SearchRegion::Box {
        min: Point3::new(-10.0, -60.0, 360.0),
        max: Point3::new(70.0, 20.0, 440.0),
    });
    let fit = locate_template(&s, &t, &opts).unwrap();
    assert_eq!(fit.hypotheses, 1);
    let err = (fit.center - truth * t.tool_point).norm();
    assert!(err < 0.05, "centre error {err} mm");
}

#[test]
fn empty_region_and_wrong_object_are_reported() {
    let t = template();
    let truth = pose();
    let s = scan(&truth, 4);
    let mut opts = TemplateOptions::for_template(&t);
    opts.region = Some(SearchRegion::Ball {
        center: Point3::new(0.0, 0.0, -500.0),
        radius: 10.0,
    });
    assert!(matches!(
        locate_template(&s, &t, &opts),
        Err(TemplateError::TooFewPoints { .. })
    ));
    // a region holding only the background plane: no marker there
    let c = truth * t.tool_point;
    let behind = c + (c - Point3::origin()).normalize() * 60.0;
    opts.region = Some(SearchRegion::Ball {
        center: behind,
        radius: 25.0,
    });
    let r = locate_template(&s, &t, &opts);
    assert!(matches!(r, Err(TemplateError::NotFound { .. })), "{r:?}");
    let tiny = TemplateMarker::from_points(vec![Point3::origin(); 3], Point3::origin());
    assert!(matches!(
        locate_template(&s, &tiny, &opts),
        Err(TemplateError::EmptyTemplate(3))
    ));
}

#[test]
fn orientation_hypotheses_cover_so3() {
    let hyp = orientations(96);
    assert_eq!(hyp.len(), 96);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut worst: f64 = 0.0;
    for _ in 0..2000 {
        use std::f64::consts::{FRAC_PI_2, PI};
        let q = UnitQuaternion::from_euler_angles(
            rng.random_range(-PI..PI),
            rng.random_range(-FRAC_PI_2..FRAC_PI_2),
            rng.random_range(-PI..PI),
        );
        let nearest = hyp
            .iter()
            .map(|h| (h.inverse() * q).angle())
            .fold(f64::MAX, f64::min);
        worst = worst.max(nearest);
    }
    eprintln!("worst nearest-hypothesis angle {} deg", worst.to_degrees());
    assert!(worst < 50f64.to_radians(), "{}", worst.to_degrees());
}

#[test]
fn whole_scan_without_a_region_when_it_is_mostly_the_marker() {
    let t = template();
    let truth = pose();
    let s = scan(&truth, 6);
    // keep the marker and the strays near it (drop the background plane): no region given
    let c = truth * t.tool_point;
    let near: Vec<Point3<f64>> = s.into_iter().filter(|p| (p - c).norm() < 45.0).collect();
    let mut opts = TemplateOptions::for_template(&t);
    opts.detect = false;
    assert!(opts.region.is_none() && opts.initial.is_none());
    let fit = locate_template(&near, &t, &opts).unwrap();
    assert!((fit.center - c).norm() < 0.05, "{fit:?}");
    assert_eq!(fit.crop_points, near.len());
}

#[test]
fn a_symmetric_template_is_reported_ambiguous() {
    // a lone sphere with the tool point off its centre: every rotation about the centre fits
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let g = Normal::new(0.0, 1.0).unwrap();
    let mut on_sphere = |n: usize| -> Vec<Point3<f64>> {
        (0..n)
            .map(|_| {
                Point3::from(
                    Vector3::new(g.sample(&mut rng), g.sample(&mut rng), g.sample(&mut rng))
                        .normalize()
                        * 10.0,
                )
            })
            .collect()
    };
    let t = TemplateMarker::from_points(on_sphere(4000), Point3::new(4.0, 0.0, 0.0));
    let truth = pose();
    let scan: Vec<Point3<f64>> = on_sphere(6000)
        .into_iter()
        .map(|p| truth * p)
        .filter(|p| (p - truth * Point3::origin()).dot(&(Point3::origin() - p)) > 0.0)
        .collect();
    let mut opts = TemplateOptions::for_template(&t);
    opts.region = Some(SearchRegion::Ball {
        center: truth * Point3::origin(),
        radius: 20.0,
    });
    let r = locate_template(&scan, &t, &opts);
    assert!(
        matches!(r, Err(TemplateError::Ambiguous { distance }) if distance > 0.5),
        "{r:?}"
    );
    // with the tool point at the centre the pose is still ambiguous but the centre is not
    let mut t0 = t.clone();
    t0.tool_point = Point3::origin();
    let fit = locate_template(&scan, &t0, &opts).unwrap();
    assert!(
        (fit.center - truth * Point3::origin()).norm() < 0.05,
        "{fit:?}"
    );
}

#[test]
fn detected_in_clutter_without_a_region() {
    let t = template();
    let truth = pose();
    let s = scan(&truth, 9);
    let opts = TemplateOptions::for_template(&t);
    assert!(opts.detect && opts.region.is_none());
    let fit = locate_template(&s, &t, &opts).unwrap();
    let err = (fit.center - truth * t.tool_point).norm();
    eprintln!("detected: centre error {err} mm {fit:?}");
    assert!(err < 0.05, "centre error {err} mm");
    // the same scan without the marker: nothing to find
    let c = truth * t.tool_point;
    let no_marker: Vec<Point3<f64>> = s
        .iter()
        .copied()
        .filter(|p| (p - c).norm() > 30.0)
        .collect();
    let r = locate_template(&no_marker, &t, &opts);
    assert!(
        matches!(
            r,
            Err(TemplateError::NotFound { .. }) | Err(TemplateError::TooFewPoints { .. })
        ),
        "{r:?}"
    );
}
