//! Issue 44 through the whole pipeline: a session of four single-joint sweeps, recorded with a
//! drift of the joint zeros between them, on a robot that is otherwise its nominal. The scan
//! folds reward a model that follows the drift. With whole sweeps left out, that model does
//! worse than the nominal, so the run keeps the nominal and says which sweeps disagree: in
//! identification.json `group_check`, on stdout, and in the report's table. The same sweeps
//! without the drift, on a robot with real errors, are calibrated (calib's
//! tests/session_shapes.rs has the fresh-session checks of both).
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

mod common;

use std::fmt::Write as _;

use common::{read_json, run_ok};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Four sweeps of 9 scans (joints a1–a4 of the youBot, each from its own random pose), as a
/// joints.csv in degrees.
fn sweeps(rng: &mut ChaCha8Rng) -> String {
    let limits = [
        (-169.0, 169.0),
        (-65.0, 90.0),
        (-151.0, 146.0),
        (-102.0, 102.0),
        (-167.0, 167.0),
    ];
    let mut csv = String::from("scan,a1,a2,a3,a4,a5\n");
    for j in 0..4 {
        let start: Vec<f64> = limits
            .iter()
            .map(|&(a, b)| rng.random_range(a + 0.2 * (b - a)..b - 0.2 * (b - a)))
            .collect();
        let (a, b) = limits[j];
        for s in 0..9 {
            let mut t = start.clone();
            t[j] = a + (b - a) * (0.1 + 0.8 * f64::from(s) / 8.0);
            let id = 9 * j + s as usize + 1;
            let _ = writeln!(
                csv,
                "{id:04},{}",
                t.iter()
                    .map(|v| format!("{v:.6}"))
                    .collect::<Vec<_>>()
                    .join(",")
            );
        }
    }
    csv
}

#[test]
fn sweeps_recorded_with_a_drift_keep_the_nominal_and_name_the_sweeps_that_disagree() {
    let tmp = tempfile::tempdir().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(44);
    let plan = tmp.path().join("plan.csv");
    std::fs::write(&plan, sweeps(&mut rng)).unwrap();
    let session = tmp.path().join("drift");
    let truth = tmp.path().join("truth.json");
    run_ok(&[
        "simulate",
        "--joints",
        plan.to_str().unwrap(),
        "--centres",
        "--joint-noise-deg",
        "0.002",
        "--seed",
        "5",
        "--out",
        session.to_str().unwrap(),
        "--truth",
        truth.to_str().unwrap(),
        "-q",
    ]);
    // the robot is its nominal (the simulated truth, home offsets aside) ...
    let t = read_json(&truth);
    std::fs::write(
        session.join("robot.toml"),
        t["true_robot_toml"].as_str().unwrap(),
    )
    .unwrap();
    // ... but its joint zeros creep by up to 0.05° from one sweep to the next: joints.csv says
    // θ where the robot is at θ + k·creep in sweep k
    let creep: Vec<f64> = (0..5).map(|_| rng.random_range(-0.05..0.05)).collect();
    let joints = std::fs::read_to_string(session.join("joints.csv")).unwrap();
    let mut drifted = String::new();
    for (i, line) in joints.lines().enumerate() {
        if i == 0 {
            drifted.push_str(line);
        } else {
            let k = ((i - 1) / 9) as f64;
            let mut cells = line.split(',');
            drifted.push_str(cells.next().unwrap());
            for (v, c) in cells.zip(&creep) {
                let _ = write!(drifted, ",{:.6}", v.parse::<f64>().unwrap() - k * c);
            }
        }
        drifted.push('\n');
    }
    std::fs::write(session.join("joints.csv"), drifted).unwrap();

    let out = tmp.path().join("out");
    let said = run_ok(&[
        "run",
        session.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    eprintln!("{said}");
    let id = read_json(&out.join("identification.json"));
    let g = &id["group_check"];
    assert_eq!(g["kind"], "sweeps", "{g}");
    assert_eq!(g["groups"], 4, "{g}");
    assert_eq!(g["holds"], false, "{g}");
    assert!(
        g["family_rms"].as_f64().unwrap() > g["nominal_rms"].as_f64().unwrap(),
        "{g}"
    );
    // the scan folds alone would have taken the model
    let a = &id["accuracy"];
    assert!(a["calibrated_rms"].as_f64().unwrap() < a["nominal_rms"].as_f64().unwrap());
    assert_eq!(a["improved"], false, "{a}");
    assert_eq!(id["model_family"]["chosen"], "nominal");
    assert_eq!(
        std::fs::read_to_string(out.join("calibrated_robot.toml")).unwrap(),
        std::fs::read_to_string(session.join("robot.toml")).unwrap()
    );
    // the sweeps that disagree are named, by their first scan
    let worse: Vec<&str> = g["per_group"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["disagrees"] == true)
        .map(|p| p["first_scan"].as_str().unwrap())
        .collect();
    assert!(!worse.is_empty(), "{g}");
    assert!(said.contains("NOT IMPROVED: the geometry model beat the nominal on left-out scans"));
    for first in &worse {
        assert!(
            said.contains(&format!("the sweep from scan {first}:")),
            "{said}"
        );
    }
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(report.contains("but not with whole sweeps left out"));
    assert!(
        report.contains("Each group&#39;s left-out pairs")
            || report.contains("Each group's left-out pairs")
    );
}
