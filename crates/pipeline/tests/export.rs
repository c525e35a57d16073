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
        err.contains(
            "identification.json: the session's robot is a robot.toml; --ur-calibration needs"
        ) && err.trim().lines().count() == 1,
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

/// Issue 27 on a simulated UR-like robot: a UR5-like description (`calib::ur`) whose true
/// robot has every axis moved by up to 0.4 mm and tilted by up to 2 mrad, measured by a tracker
/// (import-mocap, noiseless) at 40 random postures and calibrated; `export --ur-calibration`
/// rebuilt by ur_description's rule puts the marker where calibrated_robot.toml does to 1e-6
/// mm, and `export --joint-changes` lists the changed joints with calibrated_robot.urdf's values.
#[test]
fn a_calibrated_ur_description_exports_ur_kinematics_and_joint_changes() {
    use nalgebra::{Rotation3, Unit, Vector3};
    let tmp = tempfile::tempdir().unwrap();
    let text = calib::ur::ur5_like_description();
    let urdf = tmp.path().join("ur5.urdf");
    std::fs::write(&urdf, &text).unwrap();
    let marker = Vector3::new(5.0, -10.0, 60.0);
    let nominal = calib::urdf::from_urdf_str(&text, "base_link", "tool0", marker)
        .unwrap()
        .robot;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(27);
    let mut truth = nominal.clone();
    for j in &mut truth.joints {
        let e1 = j.axis.cross(&Vector3::new(0.3, -0.7, 0.2)).normalize();
        let e2 = j.axis.cross(&e1);
        j.point += e1 * rng.random_range(-0.4..0.4) + e2 * rng.random_range(-0.4..0.4);
        let tilt = Unit::new_normalize(e1 * rng.random_range(-1.0..1.0) + e2);
        j.axis = Rotation3::from_axis_angle(&tilt, rng.random_range(0.0..0.002)) * j.axis;
    }
    let names = nominal.joint_names();
    let mut table = format!("{},tip_x,tip_y,tip_z\n", names.join(","));
    for _ in 0..40 {
        let q = calib::synthetic::random_config(&mut rng, &nominal);
        let p = truth.tool_point(&q) / 1000.0;
        let q: Vec<String> = q.iter().map(|v| format!("{v:?}")).collect();
        table += &format!("{},{:?},{:?},{:?}\n", q.join(","), p.x, p.y, p.z);
    }
    let table_path = tmp.path().join("tracker.csv");
    std::fs::write(&table_path, table).unwrap();
    let session = tmp.path().join("session");
    let out = tmp.path().join("out");
    run_ok(&[
        "import-mocap",
        table_path.to_str().unwrap(),
        "--robot",
        urdf.to_str().unwrap(),
        "--base-link",
        "base_link",
        "--tip-link",
        "tool0",
        "--marker",
        "5,-10,60",
        "--body",
        "tip",
        "--length-unit",
        "m",
        "--joint-unit",
        "rad",
        "--out",
        session.to_str().unwrap(),
    ]);
    common::run_quiet(&session, &out);
    let ident = common::read_json(&out.join("identification.json"));
    assert_eq!(ident["accuracy"]["improved"], true, "{}", ident["accuracy"]);
    let calibrated = calib::Robot::from_toml_str(
        &std::fs::read_to_string(out.join("calibrated_robot.toml")).unwrap(),
    )
    .unwrap();
    common::ur_calibration_round_trips(&out, &urdf, &calibrated, false);

    let said = run_ok(&["export", out.to_str().unwrap(), "--joint-changes"]);
    assert!(said.contains("elbow_joint: origin and axis"), "{said}");
    let xml = std::fs::read_to_string(out.join("calibrated_robot.joint_changes.xml")).unwrap();
    let xacro = std::fs::read_to_string(out.join("calibrated_robot.joint_changes.xacro")).unwrap();
    let written = std::fs::read_to_string(out.join("calibrated_robot.urdf")).unwrap();
    let chain = calib::urdf::from_urdf_str(&written, "base_link", "tool0", marker).unwrap();
    let doc = roxmltree::Document::parse(&xml).unwrap();
    // the xacro form is XML too, with the marker as a property
    let props = roxmltree::Document::parse(&xacro).unwrap();
    assert!(props
        .descendants()
        .any(|n| n.attribute("name") == Some("calibration_marker_xyz")));
    let mut listed = 0;
    for j in doc
        .root_element()
        .children()
        .filter(|n| n.has_tag_name("joint"))
    {
        let name = j.attribute("name").unwrap();
        let cj = chain.chain.iter().find(|c| c.name == name).unwrap();
        let three = |s: &str| -> Vector3<f64> {
            let v: Vec<f64> = s.split_whitespace().map(|x| x.parse().unwrap()).collect();
            Vector3::new(v[0], v[1], v[2])
        };
        let origin = j.children().find(|c| c.has_tag_name("origin")).unwrap();
        assert!((three(origin.attribute("xyz").unwrap()) * 1000.0 - cj.xyz).norm() < 1e-9);
        assert!((three(origin.attribute("rpy").unwrap()) - cj.rpy).norm() < 1e-12);
        assert!(
            xacro.contains(&format!("name=\"{name}_origin_xyz\"")),
            "{xacro}"
        );
        listed += 1;
    }
    // the six joints move onto their calibrated axes; the fixed ones before keep theirs
    assert!((6..=7).contains(&listed), "{xml}");
}
