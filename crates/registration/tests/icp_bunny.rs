//! Done-when test of issue 3: bun045 started 5° and 5 mm away from its bun.conf pose relative to
//! bun000; point-to-plane coarse-to-fine ICP must land within 0.1 mm mean point displacement of
//! the bun.conf alignment.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use std::path::PathBuf;

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, Unit, UnitQuaternion, Vector3};
use registration::{icp, read_ply, IcpMethod, IcpOptions, LengthUnit};

fn bunny_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/stanford-bunny")
}

/// `T = [R(q)ᵀ | t]` of one scan from bun.conf (common_from_scan), translation in mm.
fn conf_pose(name: &str) -> Isometry3<f64> {
    let conf = std::fs::read_to_string(bunny_dir().join("bun.conf")).unwrap();
    let line = conf
        .lines()
        .find(|l| l.split_whitespace().nth(1) == Some(name))
        .unwrap_or_else(|| panic!("{name} not in bun.conf"));
    let v: Vec<f64> = line
        .split_whitespace()
        .skip(2)
        .map(|s| s.parse().unwrap())
        .collect();
    // scalar-last quaternion (qx qy qz qw)
    let q = UnitQuaternion::from_quaternion(Quaternion::new(v[6], v[3], v[4], v[5]));
    Isometry3::from_parts(
        Translation3::new(v[0] * 1e3, v[1] * 1e3, v[2] * 1e3),
        q.inverse(),
    )
}

fn load(name: &str) -> Vec<Point3<f64>> {
    read_ply(&bunny_dir().join(name), LengthUnit::Metre)
        .unwrap()
        .cloud
        .points
}

fn mean_displacement(points: &[Point3<f64>], a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    points.iter().map(|p| (a * p - b * p).norm()).sum::<f64>() / points.len() as f64
}

/// The start used here and in bench/icp_open3d.py: 5° about the unit axis (1, 2, 3)/√14 through
/// the source centroid, then 5 mm along (2, −1, 1)/√6, applied on top of the truth.
fn perturbed_start(truth: &Isometry3<f64>, source: &[Point3<f64>]) -> Isometry3<f64> {
    let c = source.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / source.len() as f64;
    let c = truth * Point3::from(c);
    let axis = Unit::new_normalize(Vector3::new(1.0, 2.0, 3.0));
    let rot = UnitQuaternion::from_axis_angle(&axis, 5f64.to_radians());
    let shift = Vector3::new(2.0, -1.0, 1.0).normalize() * 5.0;
    let about_c = Isometry3::from_parts(Translation3::from(c.coords + shift - rot * c.coords), rot);
    about_c * truth
}

#[test]
fn bun045_to_bun000_point_to_plane_coarse_to_fine() {
    if !bunny_dir().is_dir() {
        // a clone of the project alone has no shared data; CI has it (.ci/run checks)
        eprintln!(
            "skipped: bun045_to_bun000_point_to_plane_coarse_to_fine: {} absent",
            bunny_dir().display()
        );
        return;
    }
    let target = load("bun000.ply");
    let source = load("bun045.ply");
    // relative pose of bun045 in bun000: inverse(T_000) · T_045
    let truth = conf_pose("bun000.ply").inverse() * conf_pose("bun045.ply");
    let init = perturbed_start(&truth, &source);
    let start_err = mean_displacement(&source, &init, &truth);
    assert!(start_err > 4.0, "the start is really off: {start_err}");

    let opts = IcpOptions {
        method: IcpMethod::PointToPlane,
        ..IcpOptions::default()
    };
    let res = icp(&source, &target, &init, &opts).unwrap();
    let err = mean_displacement(&source, &res.target_from_source, &truth);
    eprintln!(
        "start {start_err:.3} mm -> {err:.4} mm, rmse {:.4} fitness {:.4} iterations {} converged {}",
        res.rmse, res.fitness, res.iterations, res.converged
    );
    assert!(err < 0.1, "mean displacement from bun.conf {err} mm");
    assert!(res.fitness > 0.5 && res.rmse < 0.5, "{res:?}");
}
