//! kd-tree queries against brute force on random clouds.

use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use registration::KdTree;

fn cloud(n: usize, seed: u64) -> Vec<Point3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            Point3::new(
                rng.random_range(-10.0..10.0),
                rng.random_range(-10.0..10.0),
                rng.random_range(-2.0..2.0),
            )
        })
        .collect()
}

fn brute(points: &[Point3<f64>], q: &Point3<f64>) -> Vec<(usize, f64)> {
    let mut d: Vec<(usize, f64)> = points
        .iter()
        .enumerate()
        .map(|(i, p)| (i, (p - q).norm_squared()))
        .collect();
    d.sort_by(|a, b| a.1.total_cmp(&b.1));
    d
}

#[test]
fn bounded_nearest_matches_brute_force() {
    let pts = cloud(3000, 1);
    let tree = KdTree::new(&pts);
    assert_eq!(tree.len(), 3000);
    let queries = cloud(500, 2);
    let (mut found, mut missed) = (0, 0);
    for q in &queries {
        let b = brute(&pts, q);
        for r in [0.05, 0.3, 1.0] {
            let got = tree.nearest_within(q, r);
            if b[0].1 <= r * r {
                let g = got.expect("a point lies within the radius");
                assert!((g.distance_sq - b[0].1).abs() < 1e-12);
                assert!((pts[g.index] - q).norm_squared() - b[0].1 < 1e-12);
                found += 1;
            } else {
                assert!(got.is_none(), "nothing within {r} but got {got:?}");
                missed += 1;
            }
        }
        let n = tree.nearest(q).unwrap();
        assert!((n.distance_sq - b[0].1).abs() < 1e-12);
    }
    // the radii were chosen so that both outcomes occur
    assert!(found > 100 && missed > 100, "{found} {missed}");
}

#[test]
fn bounded_nearest_is_inclusive_at_the_radius() {
    let pts = vec![Point3::new(0.0, 0.0, 0.0), Point3::new(2.0, 0.0, 0.0)];
    let tree = KdTree::new(&pts);
    let q = Point3::new(1.5, 0.0, 0.0);
    assert_eq!(tree.nearest_within(&q, 0.5).map(|n| n.index), Some(1));
    assert_eq!(tree.nearest_within(&q, 0.49), None);
}

#[test]
fn knn_and_radius_match_brute_force() {
    let pts = cloud(2000, 3);
    let tree = KdTree::new(&pts);
    let mut idx = Vec::new();
    for q in cloud(100, 4).iter().chain(pts.iter().take(20)) {
        let b = brute(&pts, q);
        let k = tree.knn(q, 12);
        assert_eq!(k.len(), 12);
        for (got, want) in k.iter().zip(&b) {
            assert!((got.distance_sq - want.1).abs() < 1e-12);
        }
        tree.knn_indices_into(q, 12, &mut idx);
        let mut got: Vec<f64> = idx.iter().map(|&i| (pts[i] - q).norm_squared()).collect();
        got.sort_by(f64::total_cmp);
        for (g, w) in got.iter().zip(&b) {
            assert!((g - w.1).abs() < 1e-12);
        }
        let r = 1.2;
        let within = tree.within(q, r);
        let want = b.iter().filter(|x| x.1 <= r * r).count();
        assert_eq!(within.len(), want);
        assert_eq!(tree.count_within(q, r), want);
        assert!(within
            .windows(2)
            .all(|w| w[0].distance_sq <= w[1].distance_sq));
        tree.knn_within_indices_into(q, 5, r, &mut idx);
        assert_eq!(idx.len(), want.min(5));
    }
}

#[test]
fn empty_and_tiny_trees() {
    let tree = KdTree::new(&[]);
    assert!(tree.is_empty());
    let q = Point3::origin();
    assert!(tree.nearest(&q).is_none());
    assert!(tree.nearest_within(&q, 1.0).is_none());
    assert!(tree.knn(&q, 3).is_empty());
    assert!(tree.within(&q, 1.0).is_empty());
    let one = KdTree::new(&[Point3::new(1.0, 2.0, 3.0)]);
    assert_eq!(one.knn(&q, 5).len(), 1);
    assert_eq!(one.nearest(&q).unwrap().distance_sq, 14.0);
}
