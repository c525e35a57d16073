//! Issue 12 (the session fuzz test, after the voting detector came in): a PLY whose flipped bytes
//! made one coordinate huge (finite) panicked in the voxel packing (`i64::MIN.abs()` overflows).
use nalgebra::Point3;
use registration::{fit_sphere_marker, SphereOptions};

#[test]
fn huge_finite_coordinates_do_not_panic_the_sphere_detector() {
    // a cap of a 12.7 mm sphere, plus points far beyond any voxel grid
    let mut points: Vec<Point3<f64>> = (0..2000)
        .map(|k| {
            let t = k as f64 * 0.618_033_988_75;
            let (theta, phi) = (0.9 * (k as f64 / 2000.0), t * std::f64::consts::TAU);
            Point3::new(
                12.7 * theta.sin() * phi.cos(),
                12.7 * theta.sin() * phi.sin(),
                900.0 - 12.7 * theta.cos(),
            )
        })
        .collect();
    for v in [1e300, -1e300, f64::MAX, f64::MIN, 9.3e18, -9.3e18] {
        points.push(Point3::new(v, 0.0, 900.0));
        points.push(Point3::new(0.0, v, v));
    }
    // what matters is that it returns: a fit or an error, not a panic
    let _ = fit_sphere_marker(&points, &SphereOptions::new(12.7));
}
