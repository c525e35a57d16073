//! Issue 11: `pipeline compensate` on a simulated session: every target of joints.csv
//! corrected so that the calibrated model puts the marker where the nominal said, checked with
//! calib's own forward kinematics; a bad row is kept with its reason; a missing calibrated robot
//! is an error that says what to do.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

mod common;

use common::{run_fails, run_ok};

#[test]
fn compensated_targets_put_the_calibrated_marker_where_the_nominal_said() {
    let tmp = tempfile::tempdir().unwrap();
    let session = common::simulate(tmp.path(), 16, 9, &[]);
    let out = tmp.path().join("out");
    // before a run there is no calibrated robot
    let err = run_fails(&[
        "compensate",
        session.to_str().unwrap(),
        "--targets",
        session.join("joints.csv").to_str().unwrap(),
        "--calibrated",
        out.join("calibrated_robot.toml").to_str().unwrap(),
        "--out",
        tmp.path().join("c.csv").to_str().unwrap(),
    ]);
    assert!(
        err.contains("cannot read the calibrated robot (run `pipeline run` first"),
        "{err}"
    );
    common::run_quiet(&session, &out);
    // the targets: the session's own joints.csv and a row that is not a number
    let mut targets = std::fs::read_to_string(session.join("joints.csv")).unwrap();
    targets.push_str("bad,1,2,x,4,5\n");
    let targets_path = tmp.path().join("targets.csv");
    std::fs::write(&targets_path, &targets).unwrap();
    let corrected = tmp.path().join("corrected.csv");
    let said = run_ok(&[
        "compensate",
        session.to_str().unwrap(),
        "--targets",
        targets_path.to_str().unwrap(),
        "--calibrated",
        out.join("calibrated_robot.toml").to_str().unwrap(),
        "--out",
        corrected.to_str().unwrap(),
    ]);
    assert!(
        said.starts_with("compensated 17 targets (marker position): largest change "),
        "{said}"
    );
    assert!(
        said.contains("0 not converged, 0 outside the joint limits, 1 bad rows"),
        "{said}"
    );

    let nominal =
        calib::Robot::from_toml_str(&std::fs::read_to_string(session.join("robot.toml")).unwrap())
            .unwrap();
    let calibrated = calib::Robot::from_toml_str(
        &std::fs::read_to_string(out.join("calibrated_robot.toml")).unwrap(),
    )
    .unwrap();
    let read = |text: &str| -> Vec<(String, Vec<String>)> {
        text.lines()
            .skip(1)
            .map(|l| {
                let f: Vec<String> = l.split(',').map(String::from).collect();
                (f[0].clone(), f[1..].to_vec())
            })
            .collect()
    };
    let header = std::fs::read_to_string(&corrected).unwrap();
    assert!(header.starts_with("scan,a1,a2,a3,a4,a5,position_error_mm,orientation_error_deg,orientation_matched,converged,within_limits,status\n"));
    let given: std::collections::BTreeMap<String, Vec<String>> =
        read(&targets).into_iter().collect();
    let mut checked = 0;
    for (scan, f) in read(&header) {
        if scan == "bad" {
            assert!(f.last().unwrap().contains("bad row (line 18)"), "{f:?}");
            // the status names the targets file, not joints.csv
            assert!(
                f.last()
                    .unwrap()
                    .contains("targets.csv column a3: 'x' is not a number"),
                "{f:?}"
            );
            continue;
        }
        assert_eq!(f.last().unwrap(), "ok", "{scan}: {f:?}");
        let deg = |v: &[String]| -> Vec<f64> {
            v[..5]
                .iter()
                .map(|x| x.parse::<f64>().unwrap().to_radians())
                .collect()
        };
        let (t, c) = (deg(&given[&scan]), deg(&f));
        let miss = (calibrated.tool_point(&c) - nominal.tool_point(&t)).norm();
        assert!(miss < 1e-6, "{scan}: {miss} mm");
        checked += 1;
    }
    assert_eq!(checked, 16);
}
