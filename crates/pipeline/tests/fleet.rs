//! `pipeline fleet ROOT --out DIR`: six simulated instrument sessions of three robots (one of
//! them with a joint axis moved between its sessions) into the Hive tables and fleet.html; a
//! second run does no work; DuckDB and Polars read the tables as one; bad entries under ROOT are
//! rows with their status.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
mod common;

use std::path::{Path, PathBuf};

use common::{bin, centres_session, moved_axis as moved, read_json, set_identity, str_column};

/// A centres session of `robot` (preset) at `dir`, `seed`'s poses and noise, its truth
/// `true_robot` if given, named `robot_id` on `date`; returns the true robot's TOML.
fn session(
    dir: &Path,
    robot: &str,
    seed: u64,
    true_robot: Option<&str>,
    robot_id: &str,
    date: &str,
) -> String {
    let truth = centres_session(dir, robot, 30, seed, true_robot);
    set_identity(dir, robot_id, date);
    truth
}

fn fleet(root: &Path, out: &Path) -> (String, String) {
    let o = bin()
        .args([
            "fleet",
            root.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&o.stdout).to_string(),
        String::from_utf8_lossy(&o.stderr).to_string(),
    );
    assert!(o.status.success(), "fleet failed:\n{stdout}\n{stderr}");
    (stdout, stderr)
}

/// The six sessions: cell1-youbot twice (same robot), cell2-ur twice (the elbow's axis moved
/// 0.3 mm in between), cell3-ur twice (same robot); in folders of a plant's own layout.
fn six_sessions(root: &Path) {
    let t = session(
        &root.join("cell1/2026-03-02"),
        "youbot",
        11,
        None,
        "cell1-youbot",
        "2026-03-02",
    );
    session(
        &root.join("cell1/2026-09-14"),
        "youbot",
        12,
        Some(&t),
        "cell1-youbot",
        "2026-09-14",
    );
    let t = session(
        &root.join("cell2/q1"),
        "ur-like",
        21,
        None,
        "cell2-ur",
        "2026-01-20",
    );
    session(
        &root.join("cell2/q2"),
        "ur-like",
        22,
        Some(&moved(&t, "elbow", 0.3)),
        "cell2-ur",
        "2026-04-20",
    );
    let t = session(
        &root.join("cell3/a"),
        "ur-like",
        31,
        None,
        "cell3-ur",
        "2026-02-01",
    );
    session(
        &root.join("cell3/b"),
        "ur-like",
        32,
        Some(&t),
        "cell3-ur",
        "2026-05-01",
    );
}

fn frame(path: &Path) -> polars::prelude::DataFrame {
    use polars::prelude::*;
    ParquetReader::new(std::fs::File::open(path).unwrap())
        .finish()
        .unwrap()
}

/// Every file under `dir` but the caches (`.pipeline/`): relative path → (bytes, mtime).
fn tree(dir: &Path) -> std::collections::BTreeMap<String, (Vec<u8>, std::time::SystemTime)> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.file_name().unwrap() == ".pipeline" {
                continue;
            }
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                let m = std::fs::metadata(&p).unwrap().modified().unwrap();
                out.insert(rel, (std::fs::read(&p).unwrap(), m));
            }
        }
    }
    out
}

fn bools(path: &Path, name: &str) -> Vec<Option<bool>> {
    let df = frame(path);
    let c = df.column(name).unwrap().bool().unwrap().clone();
    (0..df.height()).map(|i| c.get(i)).collect()
}

#[test]
fn six_sessions_of_three_robots_into_hive_tables_and_a_second_run_does_no_work() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("plant");
    six_sessions(&root);
    let out = tmp.path().join("fleet");
    let (stdout, stderr) = fleet(&root, &out);
    eprintln!("{stdout}{stderr}");
    assert!(
        stdout.starts_with("6 sessions: 6 calibrated (6 run, 0 from their cache)"),
        "{stdout}"
    );
    assert_eq!(
        stderr.lines().filter(|l| l.starts_with('[')).count(),
        6,
        "{stderr}"
    );

    // sessions.parquet: one row a session, in ROOT's order, with the contract's columns
    let sessions = out.join("sessions.parquet");
    let s = |c: &str| str_column(&sessions, c);
    assert_eq!(
        s("session"),
        [
            "cell1/2026-03-02",
            "cell1/2026-09-14",
            "cell2/q1",
            "cell2/q2",
            "cell3/a",
            "cell3/b"
        ]
        .map(|x| Some(x.to_owned()))
    );
    assert_eq!(s("status"), vec![Some("ok".to_owned()); 6]);
    assert_eq!(s("robot_id")[2].as_deref(), Some("cell2-ur"));
    let df = frame(&sessions);
    assert_eq!(
        df.column("date").unwrap().dtype(),
        &polars::prelude::DataType::Date
    );
    for c in ["nominal_rms", "calibrated_rms", "predicted_rms"] {
        let v = common::f64_column(&sessions, c);
        assert!(v.iter().all(|x| x.is_some_and(|x| x > 0.0)), "{c}: {v:?}");
    }
    assert!(bools(&sessions, "improved").iter().all(Option::is_some));

    // parameters/: one partition a robot and day, its rows each parameter, combination (and σ)
    let part = out.join("parameters/robot_id=cell2-ur/date=2026-04-20/part-0.parquet");
    let p = frame(&part);
    let ident = read_json(&out.join("runs/cell2/q2/identification.json"));
    let kinds = str_column(&part, "kind");
    let count = |k: &str| kinds.iter().filter(|x| x.as_deref() == Some(k)).count();
    assert_eq!(
        count("parameter"),
        ident["parameter_list"].as_array().unwrap().len()
    );
    assert_eq!(
        count("combination"),
        ident["rank"].as_u64().unwrap() as usize
    );
    assert!(common::f64_column(&part, "std").iter().all(Option::is_some));
    assert_eq!(p.height(), kinds.len());
    let files: Vec<String> = tree(&out.join("parameters")).into_keys().collect();
    assert_eq!(files.len(), 6, "{files:?}");
    assert!(files.contains(&"robot_id=cell1-youbot/date=2026-09-14/part-0.parquet".to_owned()));

    // changes.parquet: cell2's move found and named, the unchanged robots not
    let changes = out.join("changes.parquet");
    let robots = str_column(&changes, "robot_id");
    let changed = bools(&changes, "changed");
    let joints = str_column(&changes, "joints");
    assert_eq!(robots.len(), 3);
    for i in 0..3 {
        let moved = robots[i].as_deref() == Some("cell2-ur");
        assert_eq!(changed[i], Some(moved), "{:?}", robots[i]);
        if moved {
            assert_eq!(joints[i].as_deref(), Some("elbow"));
        }
    }
    let html = std::fs::read_to_string(out.join("fleet.html")).unwrap();
    for id in [
        "fig-accuracy-0",
        "fig-combinations-0",
        "fig-accuracy-2",
        "fig-combinations-2",
    ] {
        assert!(html.contains(&format!("<figure id=\"{id}\">")), "{id}");
    }

    // a second run: every session from its cache, no file rewritten
    let before = tree(&out);
    assert!(before.len() > 6 * 6, "{:?}", before.keys());
    let (stdout, _) = fleet(&root, &out);
    assert!(stdout.contains("(0 run, 6 from their cache)"), "{stdout}");
    assert!(stdout.contains("nothing changed"), "{stdout}");
    assert!(before == tree(&out), "the second run rewrote files");

    // DuckDB and Polars (the reference readers) read parameters/ as one table
    if let Some(python) = common::interop_python() {
        common::interop_script(&python, "read_fleet.py", &[out.clone().into_os_string()]);
    }
}

/// A broken link, a session that does not load (a date in the future), one whose run fails,
/// two sessions of one robot on one day: rows with their status, the rest calibrated.
#[test]
fn bad_entries_are_rows_with_a_status() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("plant");
    let t = session(&root.join("good"), "youbot", 41, None, "r1", "2026-03-02");
    session(
        &root.join("same-day"),
        "youbot",
        42,
        Some(&t),
        "r1",
        "2026-03-02",
    );
    session(&root.join("future"), "youbot", 43, None, "r1", "2099-01-01");
    // a run that fails: every centre is missing
    let broken = root.join("no-centres");
    session(&broken, "youbot", 44, None, "r2", "2026-03-05");
    let centres = std::fs::read_to_string(broken.join("centres.csv")).unwrap();
    let header = centres.lines().next().unwrap();
    std::fs::write(broken.join("centres.csv"), format!("{header}\n")).unwrap();
    std::os::unix::fs::symlink(tmp.path().join("gone"), root.join("link")).unwrap();
    std::fs::write(root.join("README.txt"), "not a session").unwrap();

    let out = tmp.path().join("fleet");
    let (stdout, _) = fleet(&root, &out);
    let sessions = out.join("sessions.parquet");
    let names = str_column(&sessions, "session");
    let status = str_column(&sessions, "status");
    let message = str_column(&sessions, "message");
    let row = |n: &str| names.iter().position(|x| x.as_deref() == Some(n)).unwrap();
    assert_eq!(names.len(), 5, "{names:?}\n{stdout}");
    assert_eq!(status[row("good")].as_deref(), Some("ok"));
    assert_eq!(status[row("same-day")].as_deref(), Some("duplicate"));
    assert!(message[row("same-day")]
        .as_deref()
        .unwrap()
        .contains("good"));
    assert_eq!(status[row("future")].as_deref(), Some("invalid"));
    let m = message[row("future")].as_deref().unwrap();
    assert!(
        m.contains("session.toml") && m.contains("date") && m.contains("future"),
        "{m}"
    );
    assert_eq!(
        str_column(&sessions, "robot_id")[row("future")].as_deref(),
        Some("r1")
    );
    assert_eq!(status[row("no-centres")].as_deref(), Some("failed"));
    let m = message[row("no-centres")].as_deref().unwrap();
    assert!(m.contains("no-centres") && m.contains("usable"), "{m}");
    // its message names DIR's files relative to DIR (the same bytes from any DIR)
    assert!(
        !m.contains(out.to_str().unwrap()) && m.contains("runs/no-centres/"),
        "{m}"
    );
    assert_eq!(status[row("link")].as_deref(), Some("unreadable"));
    // both sessions of the day are kept, as part-0 and part-1 of their partition
    let day = out.join("parameters/robot_id=r1/date=2026-03-02");
    assert!(day.join("part-0.parquet").is_file() && day.join("part-1.parquet").is_file());
    assert_eq!(
        str_column(&day.join("part-1.parquet"), "session")[0].as_deref(),
        Some("same-day")
    );

    // a session that no longer calibrates loses its partition; one removed from ROOT too
    std::fs::remove_dir_all(root.join("same-day")).unwrap();
    fleet(&root, &out);
    assert!(day.join("part-0.parquet").is_file() && !day.join("part-1.parquet").exists());

    // ROOT that is not a folder of sessions: one line
    for (bad, says) in [
        (tmp.path().join("nothing-here"), "cannot read"),
        (root.join("good"), "is a session folder itself"),
        (out.join("parameters"), "no session under it"),
    ] {
        let o = bin()
            .args([
                "fleet",
                bad.to_str().unwrap(),
                "--out",
                tmp.path().join("x").to_str().unwrap(),
            ])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains(says), "{err}");
    }
    let _: PathBuf = out;
}
