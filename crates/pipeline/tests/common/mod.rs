//! Helpers for the end-to-end tests: run the real `pipeline` binary as a user would.
#![allow(
    dead_code,
    reason = "a helper module shared by test binaries that each use a part of it"
)]
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The binary under test; `PIPELINE_BIN` runs the tests against another build (e.g. main's, to
/// see that a regression test fails there).
pub fn bin() -> Command {
    match std::env::var_os("PIPELINE_BIN") {
        Some(path) => Command::new(path),
        None => Command::new(env!("CARGO_BIN_EXE_pipeline")),
    }
}

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .unwrap()
}

/// The shared data folder beside the clone (`../shared`), or `ROBOT_CALIB_SHARED` when set (the
/// test of a fresh clone points it at a folder that does not exist).
pub fn shared_dir() -> PathBuf {
    match std::env::var_os("ROBOT_CALIB_SHARED") {
        Some(dir) => PathBuf::from(dir),
        None => repo_root().join("../shared"),
    }
}

/// `pipeline run SESSION --out OUT`.
pub fn run_args<'a>(session: &'a Path, out: &'a Path) -> Vec<&'a str> {
    vec![
        "run",
        session.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]
}

/// distances.parquet as (scan_a, scan_b, set) rows, in file order.
pub fn pairs_of(out: &Path) -> Vec<(String, String, String)> {
    use polars::prelude::*;
    let df = ParquetReader::new(std::fs::File::open(out.join("distances.parquet")).unwrap())
        .finish()
        .unwrap();
    let col = |n: &str| df.column(n).unwrap().str().unwrap().clone();
    let (a, b, s) = (col("scan_a"), col("scan_b"), col("set"));
    (0..df.height())
        .map(|i| {
            (
                a.get(i).unwrap().into(),
                b.get(i).unwrap().into(),
                s.get(i).unwrap().into(),
            )
        })
        .collect()
}

/// A string column of a parquet file in the output folder.
pub fn str_column(path: &Path, name: &str) -> Vec<Option<String>> {
    use polars::prelude::*;
    let df = ParquetReader::new(std::fs::File::open(path).unwrap())
        .finish()
        .unwrap();
    let c = df.column(name).unwrap().str().unwrap().clone();
    (0..df.height())
        .map(|i| c.get(i).map(String::from))
        .collect()
}

/// The files a run writes into its output folder.
pub const OUTPUTS: &[&str] = &[
    "markers.parquet",
    "distances.parquet",
    "calibrated_robot.toml",
    "identification.json",
    "report.html",
    "summary.json",
];

/// An f64 column of a parquet table (nulls as `None`).
pub fn f64_column(path: &Path, name: &str) -> Vec<Option<f64>> {
    use polars::prelude::*;
    let df = ParquetReader::new(std::fs::File::open(path).unwrap())
        .finish()
        .unwrap();
    let c = df.column(name).unwrap().f64().unwrap().clone();
    (0..df.height()).map(|i| c.get(i)).collect()
}

/// Output of a failing command: asserts exit code 1 and one line of stderr; returns that line.
pub fn run_fails(args: &[&str]) -> String {
    let out = bin().args(args).output().expect("spawn pipeline");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(
        out.status.code(),
        Some(1),
        "pipeline {args:?}: expected exit code 1:\n{err}"
    );
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    err.trim_end().to_string()
}

pub fn run_ok(args: &[&str]) -> String {
    let out = bin().args(args).output().expect("spawn pipeline");
    assert_ok(&out, args);
    String::from_utf8(out.stdout).unwrap()
}

pub fn assert_ok(out: &Output, args: &[&str]) {
    assert!(
        out.status.success(),
        "pipeline {:?} failed ({}):\nstdout:\n{}\nstderr:\n{}",
        args,
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A small simulated session (fast to process in the dev profile).
pub fn simulate(dir: &Path, scans: usize, seed: u64, extra: &[&str]) -> PathBuf {
    let session = dir.join("session");
    let truth = dir.join("truth.json");
    let scans_s = scans.to_string();
    let seed_s = seed.to_string();
    let mut args = vec!["simulate", "--scans", &scans_s, "--seed", &seed_s];
    if !extra.contains(&"--cap-points") {
        args.extend(["--cap-points", "1500"]);
    }
    args.extend([
        "--out",
        session.to_str().unwrap(),
        "--truth",
        truth.to_str().unwrap(),
        "-q",
    ]);
    args.extend_from_slice(extra);
    run_ok(&args);
    session
}

/// The files directly in `dir` (not the cache folder), name → f(path).
fn files_in<T>(dir: &Path, f: impl Fn(&Path) -> T) -> BTreeMap<String, T> {
    let mut out = BTreeMap::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let p = entry.unwrap().path();
        if p.is_file() {
            out.insert(p.file_name().unwrap().to_string_lossy().to_string(), f(&p));
        }
    }
    out
}

/// Every output file (name → bytes).
pub fn snapshot(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    files_in(dir, |p| std::fs::read(p).unwrap())
}

pub fn mtimes(dir: &Path) -> BTreeMap<String, std::time::SystemTime> {
    files_in(dir, |p| std::fs::metadata(p).unwrap().modified().unwrap())
}

pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let p = entry.unwrap().path();
        let dest = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &dest);
        } else {
            std::fs::copy(&p, &dest).unwrap();
        }
    }
}

pub fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(
        &std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
    )
    .unwrap()
}

/// markers.parquet as (scan → (status, centre)).
pub fn markers(out: &Path) -> BTreeMap<String, (String, Option<[f64; 3]>)> {
    use polars::prelude::*;
    let file = std::fs::File::open(out.join("markers.parquet")).unwrap();
    let df = ParquetReader::new(file).finish().unwrap();
    let scan = df.column("scan").unwrap().str().unwrap().clone();
    let status = df.column("status").unwrap().str().unwrap().clone();
    let xs: Vec<_> = ["x", "y", "z"]
        .iter()
        .map(|c| df.column(c).unwrap().f64().unwrap().clone())
        .collect();
    (0..df.height())
        .map(|i| {
            let c = match (xs[0].get(i), xs[1].get(i), xs[2].get(i)) {
                (Some(x), Some(y), Some(z)) => Some([x, y, z]),
                _ => None,
            };
            (
                scan.get(i).unwrap().to_string(),
                (status.get(i).unwrap().to_string(), c),
            )
        })
        .collect()
}

/// Numerical rank of the distance Jacobian, by central finite differences of exact forward
/// kinematics in a parametrization of our own (independent of calib's analytic Jacobian): per
/// joint, two shifts of the axis point and two tilts of the axis about perpendicular directions;
/// three shifts of the marker point.
pub fn finite_difference_rank(robot: &calib::Robot, pairs: &[(Vec<f64>, Vec<f64>)]) -> usize {
    use nalgebra::{DMatrix, Rotation3, Unit, Vector3};
    let n = robot.joints.len();
    let p = 4 * n + 3;
    let length = robot.tool.norm().max(100.0);
    let perturbed = |k: usize, h: f64| -> calib::Robot {
        let mut r = robot.clone();
        if k < 4 * n {
            let j = &mut r.joints[k / 4];
            let w = j.axis;
            let helper = if w.x.abs() < 0.9 {
                Vector3::x()
            } else {
                Vector3::y()
            };
            let e1 = w.cross(&helper).normalize();
            let e2 = w.cross(&e1);
            match k % 4 {
                0 => j.point += e1 * h,
                1 => j.point += e2 * h,
                2 => j.axis = Rotation3::from_axis_angle(&Unit::new_normalize(e1), h / length) * w,
                _ => j.axis = Rotation3::from_axis_angle(&Unit::new_normalize(e2), h / length) * w,
            }
        } else {
            r.tool[k - 4 * n] += h;
        }
        r
    };
    let h = 1e-4;
    let mut jac = DMatrix::<f64>::zeros(pairs.len(), p);
    for k in 0..p {
        let (plus, minus) = (perturbed(k, h), perturbed(k, -h));
        for (i, (a, b)) in pairs.iter().enumerate() {
            let d = |r: &calib::Robot| (r.tool_point(a) - r.tool_point(b)).norm();
            jac[(i, k)] = (d(&plus) - d(&minus)) / (2.0 * h);
        }
    }
    let sv = jac.singular_values();
    let max = sv.max();
    sv.iter().filter(|&&s| s > max * 1e-6).count()
}

/// Distance (mm) of a fitted centre from a truth file's `center_scanner` of that scan.
pub fn centre_error(truth_scan: &serde_json::Value, c: [f64; 3]) -> f64 {
    (true_centre(truth_scan) - nalgebra::Point3::from(c)).norm()
}

/// A truth.json scan's true marker centre (scanner frame, mm).
pub fn true_centre(truth_scan: &serde_json::Value) -> nalgebra::Point3<f64> {
    let c: Vec<f64> = truth_scan["center_scanner"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    nalgebra::Point3::new(c[0], c[1], c[2])
}

/// `pipeline run SESSION --out OUT -q`, asserting success.
pub fn run_quiet(session: &Path, out: &Path) -> String {
    run_ok(&[
        "run",
        session.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "-q",
    ])
}

/// Reads the PLY at `from` (mm), maps its points and writes them to `to` as binary PLY.
pub fn rewrite_ply(
    from: &Path,
    to: &Path,
    f: impl FnOnce(Vec<nalgebra::Point3<f64>>) -> Vec<nalgebra::Point3<f64>>,
) {
    let read = registration::read_ply(from, registration::LengthUnit::Millimetre).unwrap();
    let points = f(read.cloud.points);
    let mut bytes = Vec::new();
    registration::write_ply_binary(&mut bytes, &points, None, registration::PlyScalar::F64)
        .unwrap();
    std::fs::write(to, bytes).unwrap();
}

/// The Python with the interoperability tests' reference writers (`INTEROP_PYTHON`: pye57,
/// laspy, lazrs, open3d, rosbags; `.ci/run` makes one), or None after saying the test skipped.
pub fn interop_python() -> Option<PathBuf> {
    let p = std::env::var_os("INTEROP_PYTHON").map(PathBuf::from);
    if p.is_none() {
        eprintln!(
            "skipped: INTEROP_PYTHON is not set (a Python with pye57, laspy, lazrs, open3d and rosbags; .ci/run makes one)"
        );
    }
    p
}

/// Runs one of tests/interop/'s scripts with the interop Python; its failure fails the test.
pub fn interop_script(python: &Path, script: &str, args: &[std::ffi::OsString]) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/interop")
        .join(script);
    let out = Command::new(python)
        .arg(path)
        .args(args)
        .output()
        .expect("run the interop script");
    assert!(
        out.status.success(),
        "{script} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `export --ur-calibration` (issue 27): the yaml's six entries, rebuilt by ur_description's rule
/// (each origin `xyz rpy` in its parent link, then the rotation about the local z; the fixed
/// joints before and after as the description has them) with the marker the yaml gives in tool0,
/// put the marker where calibrated_robot.toml does to 1e-6 mm; for the nominal (kept), the
/// entries are the description's own joint origins.
pub fn ur_calibration_round_trips(out: &Path, urdf: &Path, robot: &calib::Robot, nominal: bool) {
    use nalgebra::{Matrix4, Rotation3, Vector3};
    let said = run_ok(&["export", out.to_str().unwrap(), "--ur-calibration"]);
    eprintln!("{said}");
    assert!(said.contains("marker in tool0"), "{said}");
    let yaml = std::fs::read_to_string(out.join("calibrated_robot.ur_kinematics.yaml")).unwrap();
    // the yaml read as ur_description reads it: kinematics.<entry>.<key>, marker.<key>
    let mut values: std::collections::BTreeMap<String, f64> = Default::default();
    let mut section = String::new();
    for line in yaml.lines().filter(|l| !l.trim_start().starts_with('#')) {
        let (key, value) = line.split_once(':').unwrap();
        let depth = key.len() - key.trim_start().len();
        let key = key.trim();
        match (depth, value.trim()) {
            (2, "") => section = key.to_string(),
            (2 | 4, v) => {
                if let Ok(x) = v.parse::<f64>() {
                    let at = if depth == 4 {
                        section.as_str()
                    } else {
                        "marker"
                    };
                    values.insert(format!("{at}.{key}"), x);
                }
            }
            _ => {}
        }
    }
    let transform = |xyz: [f64; 3], rpy: [f64; 3]| -> Matrix4<f64> {
        let mut m = Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]).to_homogeneous();
        m[(0, 3)] = xyz[0];
        m[(1, 3)] = xyz[1];
        m[(2, 3)] = xyz[2];
        m
    };
    let text = std::fs::read_to_string(urdf).unwrap();
    let chain = calib::urdf::from_urdf_str(&text, "base_link", "tool0", Vector3::zeros()).unwrap();
    let first = chain
        .chain
        .iter()
        .position(|j| j.movable.is_some())
        .unwrap();
    let last = chain
        .chain
        .iter()
        .rposition(|j| j.movable.is_some())
        .unwrap();
    let fixed = |js: &[calib::urdf::ChainJoint]| -> Matrix4<f64> {
        js.iter().fold(Matrix4::identity(), |t, j| {
            t * transform((j.xyz / 1000.0).into(), j.rpy.into())
        })
    };
    let names = [
        "shoulder",
        "upper_arm",
        "forearm",
        "wrist_1",
        "wrist_2",
        "wrist_3",
    ];
    let entry = |name: &str| -> ([f64; 3], [f64; 3]) {
        let v = |k: &str| values[&format!("{name}.{k}")];
        ([v("x"), v("y"), v("z")], [v("roll"), v("pitch"), v("yaw")])
    };
    let marker = Vector3::new(values["marker.x"], values["marker.y"], values["marker.z"]);
    let rebuilt = |q: &[f64]| -> Vector3<f64> {
        let mut t = fixed(&chain.chain[..first]);
        for (name, &qi) in names.iter().zip(q) {
            let (xyz, rpy) = entry(name);
            t = t * transform(xyz, rpy) * transform([0.0; 3], [0.0, 0.0, qi]);
        }
        t *= fixed(&chain.chain[last + 1..]);
        (t * marker.push(1.0)).xyz() * 1000.0
    };
    for q in [
        [0.3, -1.0, 1.2, 0.4, -0.5, 2.0],
        [-2.0, 0.5, -0.3, 1.9, 2.2, -1.1],
        [1.1, -2.2, 0.7, -0.9, 0.1, -2.8],
    ] {
        let (a, b) = (rebuilt(&q), robot.tool_point(&q));
        assert!((a - b).norm() < 1e-6, "{q:?}: {a} vs {b}");
    }
    if nominal {
        for (name, j) in names.iter().zip(&chain.chain[first..=last]) {
            let (xyz, rpy) = entry(name);
            let r = Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]);
            let d = Vector3::from(xyz) * 1000.0 - j.xyz;
            let angle = (r.inverse() * calib::urdf::rpy_rotation(&j.rpy)).angle();
            assert!(
                d.norm() < 1e-9 && angle < 1e-12,
                "{name}: {d} mm, {angle} rad"
            );
        }
    }
}

/// A centres session of `robot` (a preset name) written at `dir` by `simulate --centres`
/// (`scans` poses, `seed`'s poses and noise), its true robot `true_robot` if given; returns the
/// true robot's TOML.
pub fn centres_session(
    dir: &Path,
    robot: &str,
    scans: usize,
    seed: u64,
    true_robot: Option<&str>,
) -> String {
    let scratch = tempfile::tempdir().unwrap();
    let truth = scratch.path().join("truth.json");
    let (seed, scans) = (seed.to_string(), scans.to_string());
    let mut args = vec![
        "simulate",
        "--centres",
        "--robot",
        robot,
        "--scans",
        &scans,
        "--seed",
        &seed,
        "--out",
        dir.to_str().unwrap(),
        "--truth",
        truth.to_str().unwrap(),
        "-q",
    ];
    let given = scratch.path().join("true_robot.toml");
    if let Some(t) = true_robot {
        std::fs::write(&given, t).unwrap();
        args.extend(["--true-robot", given.to_str().unwrap()]);
    }
    run_ok(&args);
    read_json(&truth)["true_robot_toml"]
        .as_str()
        .unwrap()
        .to_string()
}

/// Names the session's robot and day: session.toml's top-level `robot_id` and `date` (written
/// before its first table).
pub fn set_identity(session: &Path, robot_id: &str, date: &str) {
    let path = session.join("session.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(
        &path,
        format!("robot_id = \"{robot_id}\"\ndate = {date}\n{text}"),
    )
    .unwrap();
}

/// `robot_toml` with joint `joint`'s axis moved by `mm` perpendicular to itself.
pub fn moved_axis(robot_toml: &str, joint: &str, mm: f64) -> String {
    let mut r = calib::Robot::from_toml_str(robot_toml).unwrap();
    let j = r.joints.iter_mut().find(|j| j.name == joint).unwrap();
    let mut perp = j.axis.cross(&nalgebra::Vector3::z());
    if perp.norm() < 0.3 {
        perp = j.axis.cross(&nalgebra::Vector3::x());
    }
    j.point += perp.normalize() * mm;
    r.to_toml_string()
}
