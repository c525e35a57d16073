//! Synthetic template-marker scenes shared by tests/template.rs and benches/icp.rs (included
//! with `#[path]`): an asymmetric cluster of three spheres seen from one side, with a background
//! plane and stray points. Compiled on its own as an (empty) test target too.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use registration::TemplateMarker;

/// (centre, radius) in the template frame.
pub const SPHERES: [([f64; 3], f64); 3] = [
    ([0.0, 0.0, 0.0], 10.0),
    ([14.0, 3.0, 0.0], 7.0),
    ([2.0, 12.0, 6.0], 5.5),
];
pub const TOOL: [f64; 3] = [4.0, 3.0, 1.0];

pub fn inside_other(p: &Point3<f64>, skip: usize) -> bool {
    SPHERES
        .iter()
        .enumerate()
        .any(|(j, (c, r))| j != skip && (p - Point3::from(*c)).norm() < *r - 1e-9)
}

/// Points on the union surface with their outward normals (template frame).
pub fn sample_surface(
    n_per_sphere: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<(Point3<f64>, Vector3<f64>)> {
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

pub fn template() -> TemplateMarker {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    TemplateMarker::from_points(
        sample_surface(4000, &mut rng)
            .into_iter()
            .map(|(p, _)| p)
            .collect(),
        Point3::from(TOOL),
    )
}

pub fn ray_hits_sphere_before(o: &Point3<f64>, p: &Point3<f64>, c: &Point3<f64>, r: f64) -> bool {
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
pub fn scan(scan_from_template: &Isometry3<f64>, seed: u64) -> Vec<Point3<f64>> {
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

pub fn pose() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(30.0, -20.0, 400.0),
        UnitQuaternion::from_euler_angles(2.1, -0.7, 0.4),
    )
}
