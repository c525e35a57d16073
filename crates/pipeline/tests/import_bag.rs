//! `pipeline import-bag` on ROS 2 bags written by the `rosbags` Python package
//! (tests/interop/write_bag.py): the arm moving between stops, a cloud 1 s into each stop and one
//! taken while it moved, joint states in another order with a joint the robot does not have,
//! organised clouds with NaN holes and row padding. The session it makes calibrates like the
//! session the bag was made from, in either storage (MCAP, sqlite3). `INTEROP_PYTHON` names a Python with rosbags and open3d
//! (`.ci/run` makes one); without it these tests say they skipped.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

mod common;

use std::path::Path;

use common::*;

fn write_bag(py: &Path, session: &Path, bag: &Path, extra: &[&str]) {
    let mut args: Vec<std::ffi::OsString> = vec![session.into(), bag.into()];
    args.extend(extra.iter().map(Into::into));
    interop_script(py, "write_bag.py", &args);
}

fn import_args<'a>(bag: &'a Path, session: &'a Path, out: &'a Path) -> Vec<String> {
    let robot = session.join("robot.toml");
    [
        "import-bag",
        bag.to_str().unwrap(),
        "--robot",
        robot.to_str().unwrap(),
        "--joints-topic",
        "/joint_states",
        "--cloud-topic",
        "/points",
        "--radius",
        "12.7",
        "--out",
        out.to_str().unwrap(),
    ]
    .map(String::from)
    .to_vec()
}

fn rms(out: &Path) -> [f64; 2] {
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("identification.json")).unwrap())
            .unwrap();
    [
        j["training"]["after"]["rms"].as_f64().unwrap(),
        j["accuracy"]["calibrated_rms"].as_f64().unwrap(),
    ]
}

/// Bag → session → run gives the calibration of the session the bag was made from: every stop
/// a scan with its joints (the one cloud taken while moving skipped), the same centres (to
/// 1e-9 mm: f64 clouds in metres), the same accuracy (to 1e-6 mm); a float32 bag to its
/// rounding.
#[test]
fn a_bag_calibrates_like_the_session_it_was_made_from() {
    let Some(py) = interop_python() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 16, 21, &[]);
    let bag = tmp.path().join("bag");
    write_bag(&py, &session, &bag, &[]);
    let imported = tmp.path().join("imported");
    let args = import_args(&bag, &session, &imported);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let said = run_ok(&args);
    assert!(
        said.contains("wrote 16 scans") && said.contains("1 clouds taken while the joints moved"),
        "{said}"
    );
    let (a, b) = (tmp.path().join("out_a"), tmp.path().join("out_b"));
    run_ok(&run_args(&session, &a));
    run_ok(&run_args(&imported, &b));
    let (ma, mb) = (markers(&a), markers(&b));
    assert_eq!(ma.len(), mb.len());
    for (scan, (status, centre)) in &ma {
        let (s2, c2) = &mb[scan];
        assert_eq!(status, s2, "{scan}");
        let (p, q) = (centre.unwrap(), c2.unwrap());
        assert!(
            (0..3).all(|k| (p[k] - q[k]).abs() < 1e-9),
            "{scan}: {p:?} vs {q:?}"
        );
    }
    let (ra, rb) = (rms(&a), rms(&b));
    assert!(
        (0..2).all(|k| (ra[k] - rb[k]).abs() < 1e-9),
        "{ra:?} vs {rb:?}"
    );

    // the same bag in rosbag2's sqlite3 storage (.db3): the same calibration
    let db3 = tmp.path().join("bag_db3");
    write_bag(&py, &session, &db3, &["--storage", "sqlite3"]);
    let imported_db3 = tmp.path().join("imported_db3");
    let args = import_args(&db3, &session, &imported_db3);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let said = run_ok(&args);
    assert!(said.contains("wrote 16 scans"), "{said}");
    let d = tmp.path().join("out_d");
    run_ok(&run_args(&imported_db3, &d));
    let rd = rms(&d);
    assert!(
        (0..2).all(|k| (ra[k] - rd[k]).abs() < 1e-9),
        "{ra:?} vs {rd:?}"
    );

    // float32 clouds (what most drivers publish): centres to the rounding of f32 metres
    let bag32 = tmp.path().join("bag32");
    write_bag(&py, &session, &bag32, &["--float32"]);
    let imported32 = tmp.path().join("imported32");
    let args = import_args(&bag32, &session, &imported32);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    run_ok(&args);
    let c = tmp.path().join("out_c");
    run_ok(&run_args(&imported32, &c));
    let rc = rms(&c);
    eprintln!("rms (training, held out): PLY session {ra:?}, f64 bag {rb:?}, f32 bag {rc:?} mm");
    assert!(
        // (7e-7 mm here)
        (0..2).all(|k| (ra[k] - rc[k]).abs() < 1e-5),
        "{ra:?} vs {rc:?}"
    );
}

/// A bag without the named topic (MCAP and sqlite3), a `.db3` that is no database, and an
/// existing session folder: one line that names the bag (or folder) and what is wrong, nothing
/// written.
#[test]
fn bags_that_cannot_be_imported_say_why() {
    let Some(py) = interop_python() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 4, 3, &[]);
    let bag = tmp.path().join("bag");
    write_bag(&py, &session, &bag, &[]);
    let out = tmp.path().join("imported");
    let mut args = import_args(&bag, &session, &out);
    args[7] = "/camera/points".into();
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let res = bin().args(&args).output().unwrap();
    let err = String::from_utf8_lossy(&res.stderr);
    assert_eq!(res.status.code(), Some(1), "{err}");
    assert!(
        err.contains(&format!(
            "{}: no topic /camera/points (the bag has: ",
            bag.display()
        )) && err.contains("/joint_states (sensor_msgs/msg/JointState)")
            && err.lines().count() == 1,
        "{err}"
    );
    assert!(!out.join("session.toml").exists());

    // a .db3 that is no SQLite file, and a sqlite3 bag without the topic
    let db3 = tmp.path().join("bag_db3");
    write_bag(&py, &session, &db3, &["--storage", "sqlite3"]);
    let file = std::fs::read_dir(&db3)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "db3"))
        .unwrap();
    let broken = tmp.path().join("broken.db3");
    std::fs::write(
        &broken,
        b"not a database, only text long enough to be read as a page",
    )
    .unwrap();
    for (bag, topic, said) in [
        (&broken, "/points", "not a rosbag2 sqlite3 file"),
        (
            &file,
            "/camera/points",
            "no topic /camera/points (the bag has: ",
        ),
    ] {
        let mut args = import_args(bag, &session, &out);
        args[7] = topic.into();
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let res = bin().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&res.stderr);
        assert_eq!(res.status.code(), Some(1), "{err}");
        assert!(
            err.contains(&format!("{}: {said}", bag.display())) && err.lines().count() == 1,
            "{err}"
        );
        assert!(!out.join("session.toml").exists());
    }

    let args = import_args(&bag, &session, &session);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let res = bin().args(&args).output().unwrap();
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("already a session folder"), "{err}");
}
