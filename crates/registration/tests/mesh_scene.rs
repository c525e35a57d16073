//! Shared by tests/template_mesh.rs and benches/template.rs: ray-cast scans (parry shapes) of a
//! CAD marker (the demo block, or the frustum and L prism here) on a stem and a flange in front
//! of a wall, about 50k points a scan.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use registration::{Mesh, PointSource, RaycastScene, SceneShape};

/// A pose of `marker` some 400 mm in front of the scanner, turned at random but facing it
/// more or less (the stem and flange behind, as a robot would present it), and its scene: a
/// 224 × 224 pixel grid spanning `2 · half_width` mm at 400 mm.
pub fn scene_of(
    marker: &Mesh,
    seed: u64,
    noise: f64,
    half_width: f64,
) -> (Isometry3<f64>, RaycastScene) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mesh = Arc::new(marker.trimesh().unwrap());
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
    let [stem, flange] = stem_and_flange(&scanner_from_template, Point3::new(2.0, 0.0, -7.0));
    let shapes = vec![
        SceneShape::mesh(scanner_from_template, mesh),
        // the stem leaves the back face and holds the marker off the flange
        stem,
        flange,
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

/// The mount: a stem of radius 5 mm from `foot` (template frame) down the template's −z to
/// z = −45 mm, and a flange disk 40 mm in radius from there to z = −57 mm.
pub fn stem_and_flange(
    scanner_from_template: &Isometry3<f64>,
    foot: Point3<f64>,
) -> [SceneShape; 2] {
    let at = |z: f64| scanner_from_template * Point3::new(foot.x, foot.y, z);
    [
        SceneShape::cylinder(at(foot.z), at(-45.0), 5.0, PointSource::Stem),
        SceneShape::cylinder(at(-45.0), at(-57.0), 40.0, PointSource::Stem),
    ]
}

/// A frustum: a 40 × 30 mm base, a 30 × 22 mm top 22 mm above it and shifted off-centre
/// (every side sloped, no two faces parallel but the top and the base); the tool point inside.
pub fn frustum() -> Mesh {
    let (base, top) = ([0.0, 40.0, 0.0, 30.0], [2.0, 32.0, 2.0, 24.0]); // x0 x1 y0 y1
    let mut pts = Vec::new();
    for (r, z) in [(base, 0.0), (top, 22.0)] {
        for (x, y) in [(r[0], r[2]), (r[1], r[2]), (r[1], r[3]), (r[0], r[3])] {
            pts.push(Point3::new(x - 18.0, y - 14.0, z - 9.0));
        }
    }
    let (vertices, triangles) = parry3d_f64::transformation::convex_hull(&pts);
    Mesh {
        vertices,
        triangles,
    }
}

/// An L-shaped prism: arms 50 × 12 and 12 × 35 mm (15 wide where they meet), extruded 20 mm
/// along z; not convex, and every side face parallel to z.
pub fn l_prism() -> Mesh {
    // the outline (counter-clockwise, with the vertices its rectangles share)
    let outline = [
        (0.0, 0.0),
        (15.0, 0.0),
        (50.0, 0.0),
        (50.0, 12.0),
        (15.0, 12.0),
        (15.0, 35.0),
        (0.0, 35.0),
        (0.0, 12.0),
    ];
    let mut vertices = Vec::new();
    for z in [-10.0, 10.0] {
        vertices.extend(
            outline
                .iter()
                .map(|&(x, y)| Point3::new(x - 18.0, y - 12.0, z)),
        );
    }
    let n = outline.len() as u32;
    // the three rectangles of the L, as outline indices: bottom (z = −10) and top (z = 10)
    let rects = [[0u32, 1, 4, 7], [1, 2, 3, 4], [7, 4, 5, 6]];
    let mut triangles = Vec::new();
    for [a, b, c, d] in rects {
        triangles.extend([[a + n, b + n, c + n], [a + n, c + n, d + n]]);
        triangles.extend([[a, c, b], [a, d, c]]);
    }
    for i in 0..n {
        let j = (i + 1) % n;
        triangles.extend([[i, j, j + n], [i, j + n, i + n]]);
    }
    Mesh {
        vertices,
        triangles,
    }
}
