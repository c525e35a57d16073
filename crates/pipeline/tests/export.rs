//! Issue 11: `pipeline export --dh / --mdh` of a calibrated robot, read back from the TOML it
//! writes and evaluated here with a forward kinematics of this file's own (elementary 4×4
//! products in the row order the file states), against calibrated_robot.toml's POE kinematics.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

mod common;

use common::run_ok;
use nalgebra::{Matrix4, Vector4};
use rand::{Rng, SeedableRng};

fn elementary(kind: &str, v: f64) -> Matrix4<f64> {
    let (s, c) = v.sin_cos();
    let mut m = Matrix4::identity();
    match kind {
        "Rx" => {
            m[(1, 1)] = c;
            m[(1, 2)] = -s;
            m[(2, 1)] = s;
            m[(2, 2)] = c;
        }
        "Ry" => {
            m[(0, 0)] = c;
            m[(0, 2)] = s;
            m[(2, 0)] = -s;
            m[(2, 2)] = c;
        }
        "Rz" => {
            m[(0, 0)] = c;
            m[(0, 1)] = -s;
            m[(1, 0)] = s;
            m[(1, 1)] = c;
        }
        "Tx" => m[(0, 3)] = v,
        "Tz" => m[(2, 3)] = v,
        _ => panic!("{kind}"),
    }
    m
}

fn marker(table: &toml::Table, q: &[f64]) -> nalgebra::Vector3<f64> {
    let num = |v: &toml::Value| v.as_float().unwrap();
    let base = table["base"]["matrix"].as_array().unwrap();
    let mut t = Matrix4::from_fn(|r, c| num(&base[r].as_array().unwrap()[c]));
    // e.g. "Rx(alpha) Tx(a) Ry(beta) Rz(theta) Tz(d)"
    let row: Vec<(String, String)> = table["row"]
        .as_str()
        .unwrap()
        .split_whitespace()
        .map(|f| {
            let (k, rest) = f.split_once('(').unwrap();
            (k.to_string(), rest.trim_end_matches(')').to_string())
        })
        .collect();
    for (link, &qk) in table["links"].as_array().unwrap().iter().zip(q) {
        for (kind, var) in &row {
            let v = match var.as_str() {
                "theta" => qk + num(&link["theta_offset"]).to_radians(),
                "alpha" | "beta" => num(&link[var.as_str()]).to_radians(),
                other => num(&link[other]),
            };
            t *= elementary(kind, v);
        }
    }
    let p = table["tool"]["point"].as_array().unwrap();
    let x = t * Vector4::new(num(&p[0]), num(&p[1]), num(&p[2]), 1.0);
    nalgebra::Vector3::new(x.x, x.y, x.z)
}

#[test]
fn dh_and_mdh_exports_reproduce_the_calibrated_kinematics() {
    let tmp = tempfile::tempdir().unwrap();
    // the UR-like arm (parallel axes 2, 3, 4): calibrated, they are only nearly parallel
    let robot = tmp.path().join("ur.toml");
    std::fs::write(&robot, calib::presets::ur_like().to_toml_string()).unwrap();
    let session = common::simulate(tmp.path(), 30, 12, &["--robot", robot.to_str().unwrap()]);
    let out = tmp.path().join("out");
    common::run_quiet(&session, &out);
    let calibrated = calib::Robot::from_toml_str(
        &std::fs::read_to_string(out.join("calibrated_robot.toml")).unwrap(),
    )
    .unwrap();
    // joint offsets alone: what they capture, on the same left-out pairs as the full model
    let said = run_ok(&["export", out.to_str().unwrap(), "--offsets"]);
    assert!(
        said.contains("cross-validated distance RMS: offsets "),
        "{said}"
    );
    let ident = common::read_json(&out.join("identification.json"));
    let o = &ident["joint_offsets"];
    let (cv, nominal, full) = (
        o["cv_rms"].as_f64().unwrap(),
        o["nominal_rms"].as_f64().unwrap(),
        o["full_rms"].as_f64().unwrap(),
    );
    assert!(full < cv && cv < nominal, "{o}");
    assert!((nominal - ident["accuracy"]["nominal_rms"].as_f64().unwrap()).abs() < 1e-9);
    let written: toml::Table = std::fs::read_to_string(out.join("calibrated_robot.offsets.toml"))
        .unwrap()
        .parse()
        .unwrap();
    for name in calibrated.joint_names() {
        let v = written["offsets"][name.as_str()].as_float().unwrap();
        assert!((v - o["offsets_deg"][name.as_str()].as_f64().unwrap()).abs() < 1e-12);
    }
    // the first joint's offset is a rotation of the whole arm: distances cannot see it
    assert!(
        o["offsets_deg"][calibrated.joint_names()[0].as_str()]
            .as_f64()
            .unwrap()
            .abs()
            < 1e-3
    );
    for flag in ["--dh", "--mdh"] {
        let said = run_ok(&["export", out.to_str().unwrap(), flag]);
        assert!(
            said.contains("nearly parallel axes, expressed with Hayati's β: "),
            "{said}"
        );
        let file = out.join(if flag == "--dh" {
            "calibrated_robot.dh.toml"
        } else {
            "calibrated_robot.mdh.toml"
        });
        let table: toml::Table = std::fs::read_to_string(&file).unwrap().parse().unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..50 {
            let q: Vec<f64> = (0..calibrated.dof())
                .map(|_| rng.random_range(-3.0..3.0))
                .collect();
            let e = (marker(&table, &q) - calibrated.tool_point(&q)).norm();
            assert!(e < 1e-6, "{flag}: {e} mm");
        }
    }
    // UR's kinematics yaml needs a UR description's URDF: a robot.toml session is one line
    let err = common::run_fails(&["export", out.to_str().unwrap(), "--ur-calibration"]);
    assert!(
        err.contains("identification.json: the session's robot is a robot.toml")
            && err.trim().lines().count() == 1,
        "{err}"
    );
}

/// Issue 11: `pipeline analyze` and `pipeline plan` read a URDF chain as `pipeline run` does.
#[test]
fn analyze_and_plan_accept_a_urdf() {
    let urdf = common::shared_dir().join("data/real/figaroh-ur10-camera/ur10_robot.urdf");
    if !urdf.is_file() {
        eprintln!(
            "skipped: {} absent (a clone of the project alone; CI has it)",
            urdf.display()
        );
        return;
    }
    let u = urdf.to_str().unwrap();
    let chain = [
        "--base-link",
        "base_link",
        "--tip-link",
        "tool0",
        "--marker=-32.5,-123.4,6.1",
    ];
    let mut args = vec!["analyze", u, "--json"];
    args.extend(chain);
    let report: serde_json::Value = serde_json::from_str(&run_ok(&args)).unwrap();
    let text = report.to_string();
    assert!(
        text.contains("shoulder_pan_joint"),
        "the URDF's joint names: {text:.300}"
    );
    let tmp = tempfile::tempdir().unwrap();
    let planned = tmp.path().join("plan.csv");
    let mut args = vec![
        "plan",
        u,
        "--scans",
        "12",
        "--candidates",
        "40",
        "--out",
        planned.to_str().unwrap(),
        "-q",
    ];
    args.extend(chain);
    run_ok(&args);
    let header = std::fs::read_to_string(&planned).unwrap();
    assert!(header.starts_with("scan,shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint\n"), "{header:.200}");
    // without the chain flags: an error naming the file and the flags
    let err = common::run_fails(&["analyze", u]);
    assert!(
        err.contains("is a URDF: give --base-link and --tip-link"),
        "{err}"
    );
}
