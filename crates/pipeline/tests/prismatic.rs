//! Issue 11, prismatic joints end to end: a UR-like arm on a lift (prismatic, 0…0.6 m) described
//! in a robot.toml in metres, so that the lift's joints.csv column is in metres too. The session
//! is simulated, run, exported as DH, planned and compensated; every joint value that crosses a
//! file is checked in its unit, and the calibrated model against the simulator's truth.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

mod common;

use common::run_ok;
use rand::{Rng, SeedableRng};

/// `robot`'s robot.toml with `length_unit = "m"`: points, tool and prismatic travel in metres,
/// revolute limits in degrees.
fn toml_in_metres(robot: &calib::Robot) -> String {
    let v = |p: &nalgebra::Vector3<f64>, f: f64| {
        format!("[{:?}, {:?}, {:?}]", p.x * f, p.y * f, p.z * f)
    };
    let mut s = format!(
        "name = {:?}\nlength_unit = \"m\"\nangle_unit = \"deg\"\n",
        robot.name
    );
    for j in &robot.joints {
        let (lo, hi) = j.limits.unwrap();
        let (lo, hi) = if j.is_prismatic() {
            (lo / 1000.0, hi / 1000.0)
        } else {
            (lo.to_degrees(), hi.to_degrees())
        };
        s.push_str(&format!(
            "\n[[joints]]\nname = {:?}\ntype = {:?}\naxis = {}\npoint = {}\nlimits = [{lo:?}, {hi:?}]\n",
            j.name,
            j.kind.name(),
            v(&j.axis, 1.0),
            v(&j.point, 1e-3)
        ));
    }
    s.push_str(&format!("\n[tool]\npoint = {}\n", v(&robot.tool, 1e-3)));
    s
}

/// Held-out distance RMS (mm) of `model` against `truth` over random configurations.
fn held_out_rms(model: &calib::Robot, truth: &calib::Robot, seed: u64) -> f64 {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let configs: Vec<Vec<f64>> = (0..30)
        .map(|_| calib::synthetic::random_config(&mut rng, truth))
        .collect();
    let (mut ss, mut n) = (0.0, 0);
    for a in 0..configs.len() {
        for b in a + 1..configs.len() {
            let d =
                |r: &calib::Robot| (r.tool_point(&configs[b]) - r.tool_point(&configs[a])).norm();
            ss += (d(model) - d(truth)).powi(2);
            n += 1;
        }
    }
    (ss / n as f64).sqrt()
}

#[test]
fn a_lift_under_an_arm_is_calibrated_exported_planned_and_compensated() {
    let tmp = tempfile::tempdir().unwrap();
    let lift = calib::presets::lift_ur();
    let robot_path = tmp.path().join("lift.toml");
    std::fs::write(&robot_path, toml_in_metres(&lift)).unwrap();
    let read = calib::Robot::from_toml_str(&std::fs::read_to_string(&robot_path).unwrap()).unwrap();
    assert_eq!(
        read.joints[0].limits,
        Some((0.0, 600.0)),
        "travel read in mm"
    );

    let session = common::simulate(
        tmp.path(),
        36,
        21,
        &["--robot", robot_path.to_str().unwrap()],
    );
    // joints.csv: the lift in metres (within its travel), the arm in degrees
    let joints = std::fs::read_to_string(session.join("joints.csv")).unwrap();
    assert!(
        joints.starts_with("scan,lift,shoulder_pan,"),
        "{joints:.80}"
    );
    let lifts: Vec<f64> = joints
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    assert!(lifts.iter().all(|v| (0.0..=0.6).contains(v)), "{lifts:?}");
    assert!(lifts.iter().any(|v| *v > 0.1), "the lift moves: {lifts:?}");

    let out = tmp.path().join("out");
    common::run_quiet(&session, &out);
    let ident = common::read_json(&out.join("identification.json"));
    assert_eq!(ident["accuracy"]["improved"], true, "{}", ident["accuracy"]);
    let calibrated = calib::Robot::from_toml_str(
        &std::fs::read_to_string(out.join("calibrated_robot.toml")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        calibrated.joints[0].kind,
        calib::robot::JointKind::Prismatic
    );
    assert_eq!(calibrated.joints[0].limits, Some((0.0, 600.0)));
    // the lift's two translations are named as what distances cannot see
    let null = ident["null_directions"].to_string();
    assert!(
        null.contains("a prismatic axis is a direction"),
        "{null:.400}"
    );
    // against the truth the simulator kept (its robot.toml is in mm)
    let truth_json = common::read_json(&tmp.path().join("truth.json"));
    let truth =
        calib::Robot::from_toml_str(truth_json["true_robot_toml"].as_str().unwrap()).unwrap();
    let nominal_rms = held_out_rms(&read, &truth, 1);
    let calibrated_rms = held_out_rms(&calibrated, &truth, 1);
    eprintln!("lift + UR-like: held-out distance RMS nominal {nominal_rms:.4} mm, calibrated {calibrated_rms:.4} mm");
    assert!(
        calibrated_rms < nominal_rms / 10.0,
        "{calibrated_rms} vs {nominal_rms}"
    );
    // joint offsets: the lift's in mm, the arm's in degrees
    let o = &ident["joint_offsets"];
    assert!(
        o["offsets_mm"]["lift"].is_f64() && o["offsets_deg"]["lift"].is_null(),
        "{o}"
    );

    // DH: the lift's row is prismatic, and the table reproduces the model (checked by export)
    let said = run_ok(&["export", out.to_str().unwrap(), "--mdh"]);
    assert!(said.contains("lift (P)"), "{said}");
    let mdh: toml::Table = std::fs::read_to_string(out.join("calibrated_robot.mdh.toml"))
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(mdh["links"][0]["type"].as_str(), Some("prismatic"));
    assert_eq!(mdh["links"][1]["type"].as_str(), Some("revolute"));

    // plan: the lift's column in metres, within its travel less the margin
    let planned = tmp.path().join("plan.csv");
    run_ok(&[
        "plan",
        robot_path.to_str().unwrap(),
        "--scans",
        "10",
        "--candidates",
        "60",
        "--out",
        planned.to_str().unwrap(),
        "-q",
    ]);
    let plan = std::fs::read_to_string(&planned).unwrap();
    let plan_lifts: Vec<f64> = plan
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    assert!(
        plan_lifts.iter().all(|v| *v > 0.0 && *v < 0.6),
        "{plan_lifts:?}"
    );

    // compensate: targets in the session's units; the calibrated model at the corrected
    // targets puts the marker where the nominal said (up to the base convention: distances)
    let corrected = tmp.path().join("corrected.csv");
    run_ok(&[
        "compensate",
        session.to_str().unwrap(),
        "--targets",
        session.join("joints.csv").to_str().unwrap(),
        "--calibrated",
        out.join("calibrated_robot.toml").to_str().unwrap(),
        "--out",
        corrected.to_str().unwrap(),
        "--position-only",
    ]);
    let text = std::fs::read_to_string(&corrected).unwrap();
    let mut intended = Vec::new();
    let mut reached = Vec::new();
    for (target, row) in joints.lines().skip(1).zip(text.lines().skip(1)) {
        let t: Vec<f64> = target
            .split(',')
            .skip(1)
            .map(|v| v.parse().unwrap())
            .collect();
        let c: Vec<f64> = row
            .split(',')
            .skip(1)
            .take(7)
            .map(|v| v.parse().unwrap())
            .collect();
        assert!(row.ends_with(",ok"), "{row}");
        assert!(
            (c[0] - t[0]).abs() < 0.01,
            "the lift's correction is small, in metres: {} → {}",
            t[0],
            c[0]
        );
        let internal = |v: &[f64]| -> Vec<f64> {
            v.iter()
                .enumerate()
                .map(|(k, x)| if k == 0 { x * 1000.0 } else { x.to_radians() })
                .collect()
        };
        intended.push(read.tool_point(&internal(&t)));
        reached.push(calibrated.tool_point(&internal(&c)));
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    for _ in 0..20 {
        let (a, b) = (
            rng.random_range(0..intended.len()),
            rng.random_range(0..intended.len()),
        );
        let d = ((reached[b] - reached[a]).norm() - (intended[b] - intended[a]).norm()).abs();
        assert!(d < 1e-4, "compensated distance off by {d} mm");
    }
}

/// A lift in a small URDF (base → prismatic lift, 0…0.5 m → two revolute joints → tip).
const URDF_ON_A_LIFT: &str = r#"<robot name="small_lift">
  <link name="base"/><link name="carriage"/><link name="l1"/><link name="l2"/><link name="tip"/>
  <joint name="lift" type="prismatic"><parent link="base"/><child link="carriage"/>
    <origin xyz="0.3 -0.1 0.05" rpy="0.05 -0.1 0.2"/><axis xyz="0 0.6 0.8"/><limit lower="0" upper="0.5" effort="1" velocity="1"/></joint>
  <joint name="j1" type="revolute"><parent link="carriage"/><child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.2 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="f" type="fixed"><parent link="l2"/><child link="tip"/><origin xyz="0.25 0.01 0" rpy="0.1 0.2 0.3"/></joint>
</robot>"#;

/// Issue 30: `import-mocap` writes every joints.csv column in the contract's unit. A table
/// logged the ROS way (positions and the lift in metres, angles in radians) of exact nominal
/// postures, imported for a robot.toml in mm, one in m, and a URDF (prismatic values in mm):
/// each prismatic column is the table's value in robot.toml's length unit (mm for the URDF), each
/// revolute column the table's, and the run on the import finds the nominal exact (a lift read
/// in the wrong unit is hundreds of mm off).
#[test]
fn import_mocap_writes_each_joint_column_in_the_contracts_unit() {
    let tmp = tempfile::tempdir().unwrap();
    let lift = calib::presets::by_name("lift-ur").unwrap();
    let urdf =
        calib::urdf::from_urdf_str(URDF_ON_A_LIFT, "base", "tip", nalgebra::Vector3::zeros())
            .unwrap()
            .robot;
    let models: [(&str, String, &calib::Robot, f64); 3] = [
        ("robot_mm.toml", lift.to_toml_string(), &lift, 1.0),
        ("robot_m.toml", toml_in_metres(&lift), &lift, 1000.0),
        ("lift.urdf", URDF_ON_A_LIFT.to_string(), &urdf, 1.0),
    ];
    for (file, text, robot, csv_unit_mm) in models {
        let robot_path = tmp.path().join(file);
        std::fs::write(&robot_path, text).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let names = robot.joint_names();
        let mut table = format!("{},tip_x,tip_y,tip_z\n", names.join(","));
        let mut thetas = Vec::new();
        for _ in 0..16 {
            let theta = calib::synthetic::random_config(&mut rng, robot);
            let p = robot.tool_point(&theta) / 1000.0;
            let logged: Vec<String> = robot
                .joints
                .iter()
                .zip(&theta)
                .map(|(j, &v)| format!("{:?}", if j.is_prismatic() { v / 1000.0 } else { v }))
                .collect();
            table += &format!("{},{:?},{:?},{:?}\n", logged.join(","), p.x, p.y, p.z);
            thetas.push(theta);
        }
        let table_path = tmp.path().join(format!("{file}.csv"));
        std::fs::write(&table_path, table).unwrap();
        let session = tmp.path().join(format!("{file}.session"));
        let mut args = vec![
            "import-mocap",
            table_path.to_str().unwrap(),
            "--robot",
            robot_path.to_str().unwrap(),
            "--body",
            "tip",
            "--length-unit",
            "m",
            "--joint-unit",
            "rad",
            "--out",
            session.to_str().unwrap(),
        ];
        if file.ends_with(".urdf") {
            args.extend(["--base-link", "base", "--tip-link", "tip"]);
        }
        run_ok(&args);
        let csv = std::fs::read_to_string(session.join("joints.csv")).unwrap();
        for (line, theta) in csv.lines().skip(1).zip(&thetas) {
            let values: Vec<f64> = line
                .split(',')
                .skip(1)
                .map(|v| v.parse().unwrap())
                .collect();
            for ((j, &v), &t) in robot.joints.iter().zip(&values).zip(theta) {
                let want = if j.is_prismatic() { t / csv_unit_mm } else { t };
                assert!((v - want).abs() < 1e-9, "{file} {}: {v} vs {want}", j.name);
            }
        }
        let out = tmp.path().join(format!("{file}.out"));
        common::run_quiet(&session, &out);
        let ident = common::read_json(&out.join("identification.json"));
        let nominal = ident["accuracy"]["nominal_rms"].as_f64().unwrap();
        assert!(nominal < 1e-3, "{file}: nominal {nominal} mm");
    }
}
