//! Shared by tests/template_mesh.rs and benches/template.rs: ray-cast scans (parry shapes) of the
//! demo CAD marker on a stem and a flange in front of a wall, about 50k points a scan.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use registration::{PointSource, RaycastScene, SceneShape};

/// A pose of the marker some 400 mm in front of the scanner, turned at random but facing it
/// more or less (the stem and flange behind, as a robot would present it), and its scene: a
/// 224 × 224 pixel grid spanning `2 · half_width` mm at 400 mm.
pub fn scene(seed: u64, noise: f64, half_width: f64) -> (Isometry3<f64>, RaycastScene) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mesh = Arc::new(registration::demo_marker_mesh().trimesh().unwrap());
    let centre = Point3::new(
        rng.random_range(-20.0..20.0),
        rng.random_range(-20.0..20.0),
        rng.random_range(380.0..420.0),
    );
    // the template's +z (the face away from the stem) towards the scanner, within 60°
    let tilt = UnitQuaternion::from_scaled_axis(
        Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            0.0,
        ) * 1.0,
    );
    let spin = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random_range(-3.1..3.1));
    let face_scanner = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let rot = face_scanner * tilt * spin;
    let scanner_from_template = Isometry3::from_parts(Translation3::from(centre.coords), rot);
    let at = |x: f64, y: f64, z: f64| scanner_from_template * Point3::new(x, y, z);
    let shapes = vec![
        SceneShape::mesh(scanner_from_template, mesh),
        // the stem leaves the back face and holds the marker off the flange
        SceneShape::cylinder(
            at(2.0, 0.0, -7.0),
            at(2.0, 0.0, -45.0),
            5.0,
            PointSource::Stem,
        ),
        SceneShape::cylinder(
            at(2.0, 0.0, -45.0),
            at(2.0, 0.0, -57.0),
            40.0,
            PointSource::Stem,
        ),
        SceneShape::plate(centre + Vector3::z() * 200.0, -Vector3::z(), 400.0),
    ];
    let scene = RaycastScene {
        shapes,
        look_at: Point3::new(0.0, 0.0, 400.0),
        half_width,
        pixels: 224,
        max_incidence_deg: 80.0,
        noise_sigma: noise,
    };
    (scanner_from_template, scene)
}
