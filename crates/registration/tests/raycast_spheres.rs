//! Sphere markers among other spheres, in ray-cast scans (parry `Ball`s, a stem, a gripper
//! finger across the marker, a wall): the marker of the stated radius is found every time, the
//! other sphere never taken for it, and the part of the marker the finger hides is no part of
//! the fit (its error within 1.5× of a known-radius fit on the marker's own visible points).

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use registration::{
    fit_center_known_radius, fit_sphere_marker, render_raycast, PointSource, RaycastScene,
    SceneShape, SphereOptions,
};

struct Scene {
    marker: Point3<f64>,
    other: Point3<f64>,
    other_radius: f64,
    points: Vec<(Point3<f64>, PointSource)>,
}

const R: f64 = 12.7;

fn scene(rng: &mut ChaCha8Rng) -> Scene {
    let marker = Point3::new(
        rng.random_range(-30.0..30.0),
        rng.random_range(-30.0..30.0),
        rng.random_range(450.0..550.0),
    );
    // a reference sphere fixed in the cell, of another radius, beside the marker
    let other_radius = [6.0, 9.0, 19.0, 25.4][rng.random_range(0..4)];
    let side = Vector3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        0.0,
    )
    .normalize();
    let other = marker + side * (R + other_radius + rng.random_range(8.0..30.0));
    let up = Vector3::new(
        rng.random_range(-0.5..0.5),
        1.0,
        rng.random_range(-0.5..0.5),
    )
    .normalize();
    // a finger of the gripper passing in front of the marker, hiding a strip of it
    let finger_at = marker - marker.coords.normalize() * (R + 6.0)
        + Vector3::x() * rng.random_range(-0.6 * R..0.6 * R);
    let shapes = vec![
        SceneShape::ball(marker, R),
        SceneShape::cylinder(marker, marker + up * 60.0, 4.0, PointSource::Stem),
        SceneShape::cylinder(
            finger_at - Vector3::y() * 40.0,
            finger_at + Vector3::y() * 40.0,
            3.0,
            PointSource::Stem,
        ),
        SceneShape {
            source: PointSource::Stray,
            ..SceneShape::ball(other, other_radius)
        },
        SceneShape::plate(marker + Vector3::z() * 150.0, -Vector3::z(), 400.0),
    ];
    let points = render_raycast(
        &RaycastScene {
            shapes,
            look_at: marker,
            half_width: 70.0,
            pixels: 200,
            max_incidence_deg: 75.0,
            noise_sigma: 0.02,
        },
        rng,
    );
    Scene {
        marker,
        other,
        other_radius,
        points,
    }
}

#[test]
fn the_marker_among_spheres_of_other_radii_and_behind_a_finger() {
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    let (mut err2, mut ref2) = (0.0, 0.0);
    let n = 20;
    for k in 0..n {
        let s = scene(&mut rng);
        let scan: Vec<Point3<f64>> = s.points.iter().map(|(p, _)| *p).collect();
        let mut opts = SphereOptions::new(R);
        opts.seed = k;
        let fit = fit_sphere_marker(&scan, &opts)
            .unwrap_or_else(|e| panic!("scene {k}: marker not found: {e}"));
        let e = (fit.center - s.marker).norm();
        assert!(
            e < 0.05,
            "scene {k}: {e:.4} mm off (other sphere r {})",
            s.other_radius
        );
        // the other sphere is found by its own radius
        let mut other = SphereOptions::new(s.other_radius);
        other.seed = k;
        let o = fit_sphere_marker(&scan, &other).unwrap();
        assert!((o.center - s.other).norm() < 0.1, "scene {k}: other sphere");
        // the known-radius reference on the marker's own visible (unhidden) points
        let cap: Vec<Point3<f64>> = s
            .points
            .iter()
            .filter(|(_, src)| *src == PointSource::Cap)
            .map(|(p, _)| *p)
            .collect();
        let reference = fit_center_known_radius(&cap, R, s.marker);
        err2 += e * e;
        ref2 += (reference - s.marker).norm_squared();
    }
    let (rms, ref_rms) = ((err2 / n as f64).sqrt(), (ref2 / n as f64).sqrt());
    eprintln!("centre RMS {rms:.5} mm, known-radius reference on the visible cap {ref_rms:.5} mm");
    assert!(
        rms <= 1.5 * ref_rms,
        "{rms:.5} mm vs the reference {ref_rms:.5} mm"
    );
}
