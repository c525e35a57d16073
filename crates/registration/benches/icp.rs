//! ICP, normals and kd-tree benchmarks on the Stanford bunny (bun045 → bun000), the same start,
//! thresholds and iteration caps as bench/icp_open3d.py. Run:
//! `cargo bench -p registration --bench icp`.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use std::path::PathBuf;
use std::sync::LazyLock;

use divan::Bencher;
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, Unit, UnitQuaternion, Vector3};
use registration::{
    estimate_normals, icp, icp_to_target, read_ply, IcpMethod, IcpOptions, IcpTarget, KdTree,
    LengthUnit, RobustKernel,
};

fn main() {
    // accuracy of each timed configuration, once, for the side-by-side table
    let b = &*BUNNY;
    let target = IcpTarget::with_normals(&b.target, &b.target_normals).unwrap();
    for (name, m, k) in [
        (
            "point_to_plane_l2",
            IcpMethod::PointToPlane,
            RobustKernel::L2,
        ),
        (
            "point_to_plane_tukey",
            IcpMethod::PointToPlane,
            RobustKernel::Tukey { k: 1.0 },
        ),
        (
            "point_to_point_l2",
            IcpMethod::PointToPoint,
            RobustKernel::L2,
        ),
        ("default_options", IcpMethod::PointToPlane, RobustKernel::L2),
    ] {
        let o = if name == "default_options" {
            IcpOptions::default()
        } else {
            opts(m, k)
        };
        let r = icp_to_target(&b.source, &target, &b.init, &o).unwrap();
        let err = b
            .source
            .iter()
            .map(|p| (r.target_from_source * p - b.truth * p).norm())
            .sum::<f64>()
            / b.source.len() as f64;
        println!(
            "accuracy {name}: error {err:.4} mm rmse {:.4} mm fitness {:.4} iterations {}",
            r.rmse, r.fitness, r.iterations
        );
    }
    divan::main();
}

fn bunny_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/stanford-bunny")
}

fn conf_pose(name: &str) -> Isometry3<f64> {
    let conf = std::fs::read_to_string(bunny_dir().join("bun.conf")).unwrap();
    let line = conf
        .lines()
        .find(|l| l.split_whitespace().nth(1) == Some(name))
        .unwrap();
    let v: Vec<f64> = line
        .split_whitespace()
        .skip(2)
        .map(|s| s.parse().unwrap())
        .collect();
    let q = UnitQuaternion::from_quaternion(Quaternion::new(v[6], v[3], v[4], v[5]));
    Isometry3::from_parts(
        Translation3::new(v[0] * 1e3, v[1] * 1e3, v[2] * 1e3),
        q.inverse(),
    )
}

struct Bunny {
    source: Vec<Point3<f64>>,
    target: Vec<Point3<f64>>,
    target_normals: Vec<Vector3<f64>>,
    init: Isometry3<f64>,
    truth: Isometry3<f64>,
}

/// Same start as tests/icp_bunny.rs: 5° about (1,2,3)/√14 through the source centroid, 5 mm
/// along (2,−1,1)/√6, on top of the bun.conf pose of bun045 in bun000.
static BUNNY: LazyLock<Bunny> = LazyLock::new(|| {
    let load = |n: &str| {
        read_ply(&bunny_dir().join(n), LengthUnit::Metre)
            .unwrap()
            .cloud
            .points
    };
    let target = load("bun000.ply");
    let source = load("bun045.ply");
    let truth = conf_pose("bun000.ply").inverse() * conf_pose("bun045.ply");
    let c = source.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / source.len() as f64;
    let c = truth * Point3::from(c);
    let rot = UnitQuaternion::from_axis_angle(
        &Unit::new_normalize(Vector3::new(1.0, 2.0, 3.0)),
        5f64.to_radians(),
    );
    let shift = Vector3::new(2.0, -1.0, 1.0).normalize() * 5.0;
    let init =
        Isometry3::from_parts(Translation3::from(c.coords + shift - rot * c.coords), rot) * truth;
    let target_normals = estimate_normals(&target, 20);
    Bunny {
        source,
        target,
        target_normals,
        init,
        truth,
    }
});

fn opts(method: IcpMethod, kernel: RobustKernel) -> IcpOptions {
    IcpOptions {
        method,
        kernel,
        // same schedule, cap and stall test as the Open3D script; no step test there
        max_distances: vec![4.0, 2.0, 1.0, 0.5],
        max_iterations: 30,
        rotation_tolerance: 0.0,
        translation_tolerance: 0.0,
        fitness_tolerance: 1e-6,
        rmse_tolerance: 1e-6,
        ..IcpOptions::default()
    }
}

/// registration_icp equivalent: target kd-tree and normals prepared outside the timing.
#[divan::bench(args = ["point_to_plane_l2", "point_to_plane_tukey", "point_to_point_l2"], sample_count = 20)]
fn icp_prepared_target(bencher: Bencher, case: &str) {
    let b = &*BUNNY;
    let o = match case {
        "point_to_plane_l2" => opts(IcpMethod::PointToPlane, RobustKernel::L2),
        "point_to_plane_tukey" => opts(IcpMethod::PointToPlane, RobustKernel::Tukey { k: 1.0 }),
        _ => opts(IcpMethod::PointToPoint, RobustKernel::L2),
    };
    let target = IcpTarget::with_normals(&b.target, &b.target_normals).unwrap();
    bencher.bench(|| icp_to_target(&b.source, &target, &b.init, &o).unwrap());
}

/// `IcpOptions::default()` (Tukey, 4 → 2 → 1 → 0.5 mm, step and stall tests) on the prepared
/// target: what `pipeline align` does.
#[divan::bench(sample_count = 20)]
fn icp_default_options(bencher: Bencher) {
    let b = &*BUNNY;
    let target = IcpTarget::with_normals(&b.target, &b.target_normals).unwrap();
    let o = IcpOptions::default();
    bencher.bench(|| icp_to_target(&b.source, &target, &b.init, &o).unwrap());
}

/// The whole `icp()` call: kd-tree build, 20-NN normals, coarse-to-fine point-to-plane.
#[divan::bench(sample_count = 20)]
fn icp_full(bencher: Bencher) {
    let b = &*BUNNY;
    let o = opts(IcpMethod::PointToPlane, RobustKernel::Tukey { k: 1.0 });
    bencher.bench(|| icp(&b.source, &b.target, &b.init, &o).unwrap());
}

#[divan::bench(sample_count = 20)]
fn normals_k20(bencher: Bencher) {
    let b = &*BUNNY;
    bencher.bench(|| estimate_normals(&b.target, 20));
}

#[divan::bench(sample_count = 20)]
fn kdtree_build(bencher: Bencher) {
    let b = &*BUNNY;
    bencher.bench(|| KdTree::new(&b.target));
}

#[path = "../tests/template_scene.rs"]
mod scene;

/// Template marker (three-sphere cluster, ~6k-point scan with background and strays, see
/// tests/template_scene.rs): with a rough region (96 orientation hypotheses), and detected in
/// the whole scan (point pair features, then refinement).
#[divan::bench(args = ["region", "detect"], sample_count = 10)]
fn template_locate(bencher: Bencher, mode: &str) {
    let t = scene::template();
    let truth = scene::pose();
    let s = scene::scan(&truth, 2);
    let mut opts = registration::TemplateOptions::for_template(&t);
    if mode == "region" {
        opts.region = Some(registration::SearchRegion::Ball {
            center: truth * t.tool_point + Vector3::new(6.0, -5.0, 5.0),
            radius: 40.0,
        });
    }
    bencher.bench(|| registration::locate_template(&s, &t, &opts).unwrap());
}
