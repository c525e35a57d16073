//! Sphere marker detection + fit benchmarks (target: ≤ 10 ms on a 50k-point scan).
//!
//! cargo bench -p registration --bench sphere
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use registration::{
    fit_sphere_marker, render_marker_scene, Background, MarkerScene, SphereOptions, Stem,
};

fn main() {
    divan::main();
}

/// A scan of `total` points of which `sphere_fraction` on the cap (70° incidence limit),
/// the rest stem, background plane and strays.
fn scan(total: usize, sphere_fraction: f64) -> Vec<Point3<f64>> {
    let center = Point3::new(30.0, -20.0, 450.0);
    let cap = (total as f64 * sphere_fraction) as usize;
    let clutter = total - cap;
    let sight = center.coords.normalize();
    let scene = MarkerScene {
        center,
        radius: 12.7,
        scanner_origin: Point3::origin(),
        cap_points: cap,
        max_incidence_deg: 70.0,
        noise_sigma: 0.02,
        stem: Some(Stem {
            direction: Vector3::new(0.3, 1.0, 0.2).normalize(),
            length: 60.0,
            radius: 4.0,
            points: clutter / 5,
        }),
        background: Some(Background {
            point: center + sight * 120.0,
            normal: -sight,
            half_size: 90.0,
            points: clutter * 3 / 5,
        }),
        stray_points: clutter - clutter / 5 - clutter * 3 / 5,
        stray_half_size: 60.0,
    };
    render_marker_scene(&scene, &mut ChaCha8Rng::seed_from_u64(11))
}

// (the last: a scan of bench/session_100x1m.sh's size, 360 000 of its ~1M points on the cap)
#[divan::bench(args = [(50_000, 0.3), (50_000, 0.1), (20_000, 0.4), (200_000, 0.3), (1_000_000, 0.36)], sample_count = 30)]
fn detect_and_fit(b: divan::Bencher, (total, fraction): (usize, f64)) {
    let pts = scan(total, fraction);
    let mut opts = SphereOptions::new(12.7);
    opts.seed = 1;
    b.bench(|| fit_sphere_marker(&pts, &opts).unwrap().center);
}

/// A whole-cell scan: the marker's cap (`support` of `total` points) among plane patches,
/// boxes and cylinders at the cap's density (the scenes of tests/sphere_cell.rs).
fn cell_scan(total: usize, support: f64) -> Vec<Point3<f64>> {
    use registration::{render_cell_clutter, CellClutter};
    let r = 12.7;
    let center = Point3::new(30.0, -20.0, 450.0);
    let cap = (total as f64 * support) as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let mut pts = render_marker_scene(
        &MarkerScene {
            center,
            radius: r,
            scanner_origin: Point3::origin(),
            cap_points: cap,
            max_incidence_deg: 75.0,
            noise_sigma: 0.02,
            stem: Some(Stem {
                direction: Vector3::new(0.3, 1.0, 0.2).normalize(),
                length: 50.0,
                radius: 4.0,
                points: cap / 5,
            }),
            background: None,
            stray_points: 0,
            stray_half_size: 0.0,
        },
        &mut rng,
    );
    let density = cap as f64 / (std::f64::consts::TAU * r * r * (1.0 - 75f64.to_radians().cos()));
    let n = total - pts.len();
    let h = (n as f64 / density / 8.5).sqrt();
    pts.extend(render_cell_clutter(
        &CellClutter {
            scanner_origin: Point3::origin(),
            center: center + center.coords.normalize() * h * 0.8,
            half_size: h,
            points: n,
            noise_sigma: 0.02,
            planes: 4,
            boxes: 3,
            cylinders: 3,
            occluders: vec![(center, r)],
            clearance: 0.3 * r,
        },
        &mut rng,
    ));
    pts
}

/// Issue 16 targets: ≤ 10 ms for 50k points, ≤ 60 ms for 1M points (release).
#[divan::bench(args = [(50_000, 0.02), (50_000, 0.3), (1_000_000, 0.005), (1_000_000, 0.05)], sample_count = 20)]
fn cell_detect_and_fit(b: divan::Bencher, (total, support): (usize, f64)) {
    let pts = cell_scan(total, support);
    let opts = SphereOptions::new(12.7);
    assert!(fit_sphere_marker(&pts, &opts).is_ok());
    b.bench(|| fit_sphere_marker(&pts, &opts).unwrap().center);
}

/// The same cells with the marker taken out (a scan whose marker is hidden): what finding
/// nothing costs, the noise test's second look at its rejected candidates included.
#[divan::bench(args = [50_000, 1_000_000], sample_count = 20)]
fn cell_without_marker(b: divan::Bencher, total: usize) {
    let center = Point3::new(30.0, -20.0, 450.0);
    let pts: Vec<Point3<f64>> = cell_scan(total, 0.005)
        .into_iter()
        .filter(|p| (p - center).norm() > 14.0)
        .collect();
    let opts = SphereOptions::new(12.7);
    assert!(fit_sphere_marker(&pts, &opts).is_err());
    b.bench(|| fit_sphere_marker(&pts, &opts).is_err());
}
