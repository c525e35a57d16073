//! PCA normals on surfaces with known normals.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use registration::estimate_normals;
use registration::{estimate_normals_towards, smallest_eigenvector};

#[test]
fn noisy_tilted_plane() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let noise = Normal::new(0.0, 0.01).unwrap();
    let n = Vector3::new(0.3, -0.5, 0.8).normalize();
    let u = n.cross(&Vector3::x()).normalize();
    let v = n.cross(&u);
    let pts: Vec<Point3<f64>> = (0..4000)
        .map(|_| {
            let (a, b) = (rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0));
            Point3::from(a * u + b * v + noise.sample(&mut rng) * n + Vector3::new(5.0, 1.0, -3.0))
        })
        .collect();
    let normals = estimate_normals(&pts, 20);
    assert_eq!(normals.len(), pts.len());
    let worst = normals.iter().map(|m| m.dot(&n).abs()).fold(1.0, f64::min);
    assert!(worst > 0.99, "worst |cos| {worst}");
    assert!(normals.iter().all(|m| (m.norm() - 1.0).abs() < 1e-9));
}

#[test]
fn sphere_normals_are_radial_and_face_the_viewpoint() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let c = Point3::new(10.0, -4.0, 200.0);
    let r = 12.7;
    let pts: Vec<Point3<f64>> = (0..5000)
        .map(|_| {
            let d = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..-0.3), // the cap facing a scanner near the origin
            );
            c + d.normalize() * r
        })
        .collect();
    let normals = estimate_normals_towards(&pts, 15, &Point3::origin());
    for (p, n) in pts.iter().zip(&normals) {
        let radial = (p - c).normalize();
        assert!(n.dot(&(Point3::origin() - p)) >= 0.0);
        assert!(n.dot(&radial) > 0.98, "normal {n} vs radial {radial}");
    }
}

#[test]
fn undefined_normals_are_zero() {
    // a line: no plane through it is preferred
    let line: Vec<Point3<f64>> = (0..50)
        .map(|i| Point3::new(i as f64, 2.0 * i as f64, 0.0))
        .collect();
    assert!(estimate_normals(&line, 10)
        .iter()
        .all(|n| *n == Vector3::zeros()));
    // fewer than three points
    let two = [Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0)];
    assert!(estimate_normals(&two, 10)
        .iter()
        .all(|n| *n == Vector3::zeros()));
    assert!(estimate_normals(&[], 10).is_empty());
}

#[test]
fn closed_form_eigenvector_matches_nalgebra() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for i in 0..2000 {
        let a = Matrix3::from_fn(|_, _| rng.random_range(-1.0..1.0));
        // PSD with a well separated smallest eigenvalue, scaled over many orders of magnitude
        let scale = 10f64.powi(i % 12 - 6);
        let m = (a * a.transpose() + Matrix3::identity() * 0.05) * scale;
        let eig = SymmetricEigen::new(m);
        let mut order = [0, 1, 2];
        order.sort_by(|&x, &y| eig.eigenvalues[x].total_cmp(&eig.eigenvalues[y]));
        if eig.eigenvalues[order[1]] - eig.eigenvalues[order[0]] < 1e-3 * scale {
            continue;
        }
        let want = eig.eigenvectors.column(order[0]).into_owned();
        let got = smallest_eigenvector(&m);
        assert!(got.dot(&want).abs() > 1.0 - 1e-9, "{m} {got} {want}");
    }
    // diagonal input
    let d = Matrix3::from_diagonal(&Vector3::new(3.0, 0.5, 2.0));
    assert!(
        (smallest_eigenvector(&d) - Vector3::y()).norm() < 1e-12
            || (smallest_eigenvector(&d) + Vector3::y()).norm() < 1e-12
    );
}
