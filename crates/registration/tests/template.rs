//! Template marker on synthetic scans: an asymmetric cluster of three spheres seen from one side.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use registration::template::orientations;
use registration::{locate_template, SearchRegion, TemplateError, TemplateMarker, TemplateOptions};

/// (centre, radius) in the template frame.
const SPHERES: [([f64; 3], f64); 3] = [
    ([0.0, 0.0, 0.0], 10.0),
    ([14.0, 3.0, 0.0], 7.0),
    ([2.0, 12.0, 6.0], 5.5),
];
const TOOL: [f64; 3] = [4.0, 3.0, 1.0];

fn inside_other(p: &Point3<f64>, skip: usize) -> bool {
    SPHERES
        .iter()
        .enumerate()
        .any(|(j, (c, r))| j != skip && (p - Point3::from(*c)).norm() < *r - 1e-9)
}

/// Points on the union surface with their outward normals (template frame).
fn sample_surface(n_per_sphere: usize, rng: &mut ChaCha8Rng) -> Vec<(Point3<f64>, Vector3<f64>)> {
    let mut out = Vec::new();
    let g = Normal::new(0.0, 1.0).unwrap();
    for (i, (c, r)) in SPHERES.iter().enumerate() {
        for _ in 0..n_per_sphere {
            let d = Vector3::new(g.sample(rng), g.sample(rng), g.sample(rng)).normalize();
            let p = Point3::from(*c) + d * *r;
            if !inside_other(&p, i) {
                out.push((p, d));
            }
        }
    }
    out
}

fn template() -> TemplateMarker {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    TemplateMarker {
        points: sample_surface(4000, &mut rng)
            .into_iter()
            .map(|(p, _)| p)
            .collect(),
        tool_point: Point3::from(TOOL),
    }
}

fn ray_hits_sphere_before(o: &Point3<f64>, p: &Point3<f64>, c: &Point3<f64>, r: f64) -> bool {
    let d = p - o;
    let len = d.norm();
    let u = d / len;
    let oc = o - c;
    let b = oc.dot(&u);
    let disc = b * b - (oc.norm_squared() - r * r);
    if disc <= 0.0 {
        return false;
    }
    let t = -b - disc.sqrt();
    t > 1e-6 && t < len - 1e-3
}

/// A scan of the marker at `scan_from_template` seen from the origin, noise along the line of
/// sight, a background plane behind it and stray points around.
fn scan(scan_from_template: &Isometry3<f64>, seed: u64) -> Vec<Point3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 0.02).unwrap();
    let o = Point3::origin();
    let spheres: Vec<(Point3<f64>, f64)> = SPHERES
        .iter()
        .map(|(c, r)| (scan_from_template * Point3::from(*c), *r))
        .collect();
    let mut pts = Vec::new();
    for (p, n) in sample_surface(2500, &mut rng) {
        let (p, n) = (scan_from_template * p, scan_from_template * n);
        let view = (o - p).normalize();
        if n.dot(&view) < 0.2 {
            continue; // back side and grazing
        }
        if spheres
            .iter()
            .any(|(c, r)| ray_hits_sphere_before(&o, &p, c, *r))
        {
            continue; // occluded by another sphere
        }
        pts.push(p - view * noise.sample(&mut rng));
    }
    // background plane 60 mm behind the marker, facing the scanner
    let c = scan_from_template * Point3::from(TOOL);
    let axis = (c - o).normalize();
    let u = axis.cross(&Vector3::x()).normalize();
    let v = axis.cross(&u);
    for _ in 0..3000 {
        let q =
            c + axis * 60.0 + u * rng.random_range(-80.0..80.0) + v * rng.random_range(-80.0..80.0);
        pts.push(q);
    }
    for _ in 0..200 {
        pts.push(
            c + Vector3::new(
                rng.random_range(-50.0..50.0),
                rng.random_range(-50.0..50.0),
                rng.random_range(-50.0..50.0),
            ),
        );
    }
    pts
}

fn pose() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(30.0, -20.0, 400.0),
        UnitQuaternion::from_euler_angles(2.1, -0.7, 0.4),
    )
}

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
    let rot_err = (fit.transform.rotation.inverse() * truth.rotation).angle();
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
    let tiny = TemplateMarker {
        points: vec![Point3::origin(); 3],
        tool_point: Point3::origin(),
    };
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
    let opts = TemplateOptions::for_template(&t);
    assert!(opts.region.is_none() && opts.initial.is_none());
    let fit = locate_template(&near, &t, &opts).unwrap();
    assert!((fit.center - c).norm() < 0.05, "{fit:?}");
    assert_eq!(fit.crop_points, near.len());
}
