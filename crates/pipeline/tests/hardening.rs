//! Issue 12, one regression test per case of the issue, each named after it: inputs that crashed
//! a run, destroyed a file or were silently misread. Every test here failed on the main branch
//! before the fix (see docs/reliability.md).
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
mod common;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::Stdio;

use common::*;

/// session.toml with `key = value` appended to the `[measurement]` table that ends the simulated
/// file, or put into a new `[identification]` table.
fn with_key(session: &Path, table: &str, line: &str) {
    let path = session.join("session.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let key = line.split('=').next().unwrap().trim();
    let text = match table {
        // a key the simulated file already has is replaced
        "measurement" if text.lines().any(|l| l.starts_with(&format!("{key} ="))) => text
            .lines()
            .map(|l| {
                if l.starts_with(&format!("{key} =")) {
                    format!("{line}\n")
                } else {
                    format!("{l}\n")
                }
            })
            .collect(),
        "measurement" => format!("{text}{line}\n"),
        other => format!("{text}\n[{other}]\n{line}\n"),
    };
    std::fs::write(path, text).unwrap();
}

#[test]
fn huber_minus_one_and_other_out_of_range_options_name_file_key_and_range() {
    let tmp = tempfile::tempdir().unwrap();
    let base = simulate(tmp.path(), 12, 31, &[]);
    let cases = [
        (
            "identification",
            "huber = -1",
            "identification.huber",
            "> 0",
        ),
        (
            "identification",
            "huber = nan",
            "identification.huber",
            "> 0",
        ),
        ("identification", "huber = 0", "identification.huber", "> 0"),
        (
            "identification",
            "max_iterations = 0",
            "identification.max_iterations",
            "[1, 10000]",
        ),
        (
            "identification",
            "max_iterations = 99999999999",
            "identification.max_iterations",
            "[1, 10000]",
        ),
        (
            "measurement",
            "joint_repeatability_deg = -1",
            "measurement.joint_repeatability_deg",
            "[0, 10]",
        ),
        (
            "measurement",
            "joint_repeatability_deg = inf",
            "measurement.joint_repeatability_deg",
            "[0, 10]",
        ),
        (
            "measurement",
            "validation = 1.0",
            "measurement.validation",
            "[0, 0.9)",
        ),
        (
            "measurement",
            "validation = nan",
            "measurement.validation",
            "[0, 0.9)",
        ),
        (
            "scanner",
            "noise_mm = -0.01",
            "scanner.noise_mm",
            "(0, 100]",
        ),
        ("scanner", "noise_mm = nan", "scanner.noise_mm", "(0, 100]"),
    ];
    for (k, (table, line, key, range)) in cases.iter().enumerate() {
        let session = tmp.path().join(format!("case{k}"));
        copy_dir(&base, &session);
        with_key(&session, table, line);
        let out = tmp.path().join(format!("out{k}"));
        let err = run_fails(&run_args(&session, &out));
        assert!(
            err.contains("session.toml") && err.contains(key) && err.contains(range),
            "{line}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
    // the sphere radius too, in the scanner's unit
    let session = tmp.path().join("radius");
    copy_dir(&base, &session);
    let t = std::fs::read_to_string(session.join("session.toml")).unwrap();
    std::fs::write(
        session.join("session.toml"),
        t.replace("radius = 12.7", "radius = 1e300"),
    )
    .unwrap();
    let err = run_fails(&run_args(&session, &tmp.path().join("out_r")));
    assert!(
        err.contains("session.toml") && err.contains("marker.radius") && err.contains("(0, "),
        "{err}"
    );
}

#[test]
fn simulate_into_a_folder_with_scans_keep_ply_keeps_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("session");
    std::fs::create_dir_all(dir.join("scans")).unwrap();
    std::fs::write(dir.join("scans/keep.ply"), b"the user's scan").unwrap();
    let args = [
        "simulate",
        "--scans",
        "4",
        "--cap-points",
        "200",
        "--out",
        dir.to_str().unwrap(),
        "-q",
    ];
    let err = run_fails(&args);
    assert!(
        err.contains(dir.to_str().unwrap()) && err.contains("not empty") && err.contains("--force"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(dir.join("scans/keep.ply")).unwrap(),
        b"the user's scan"
    );
    assert!(!dir.join("session.toml").exists());

    // --force writes the session beside the user's file, which stays
    let mut forced = args.to_vec();
    forced.push("--force");
    run_ok(&forced);
    assert_eq!(
        std::fs::read(dir.join("scans/keep.ply")).unwrap(),
        b"the user's scan"
    );
    assert!(dir.join("scans/0004.ply").is_file());

    // a second --force replaces simulate's own files only: fewer scans remove the old ones
    let mut fewer = forced.clone();
    fewer[2] = "3";
    run_ok(&fewer);
    assert!(!dir.join("scans/0004.ply").exists());
    assert!(dir.join("scans/0003.ply").is_file());
    assert!(dir.join("scans/keep.ply").is_file());

    // a file simulate wrote but the user changed is the user's now
    std::fs::write(dir.join("joints.csv"), "edited by hand\n").unwrap();
    let err = run_fails(&forced);
    assert!(
        err.contains("joints.csv") && err.contains("not replacing"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("joints.csv")).unwrap(),
        "edited by hand\n"
    );
}

#[test]
fn robot_toml_with_a_typo_limit_for_limits_is_an_error_naming_file_and_key() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 12, 32, &[]);
    let path = session.join("robot.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("limits = "));
    std::fs::write(&path, text.replacen("limits = ", "limit = ", 1)).unwrap();
    let err = run_fails(&run_args(&session, &tmp.path().join("out")));
    assert!(
        err.contains(path.to_str().unwrap()) && err.contains("limit: unknown key"),
        "{err}"
    );
    // and where the robot file is read by the other commands
    let err = run_fails(&["analyze", path.to_str().unwrap()]);
    assert!(err.contains("robot.toml") && err.contains("limit"), "{err}");
}

#[test]
fn run_removes_only_temp_files_of_its_own_naming_pattern() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 12, 33, &[]);
    let out = tmp.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let users = [".notes.tmp", ".draft.123.tmp", ".markers.parquet.4242.tmp"];
    for name in users {
        std::fs::write(out.join(name), b"mine").unwrap();
    }
    // what a killed run leaves behind
    let stale = out.join(".identification.json.pipeline-999999-0.tmp");
    std::fs::write(&stale, b"half").unwrap();
    run_ok(&run_args(&session, &out));
    for name in users {
        assert_eq!(std::fs::read(out.join(name)).unwrap(), b"mine", "{name}");
    }
    assert!(!stale.exists());
}

#[test]
fn report_takes_the_run_lock() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 12, 34, &[]);
    let out = tmp.path().join("out");
    run_ok(&run_args(&session, &out));
    let before = std::fs::read(out.join("report.html")).unwrap();
    std::fs::remove_file(out.join("report.html")).unwrap();

    // hold the lock as a run does
    let lock = std::fs::File::options()
        .write(true)
        .open(out.join(".pipeline/lock"))
        .unwrap();
    lock.lock().unwrap();
    let mut child = bin()
        .args(["report", out.to_str().unwrap()])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // it says it waits (no timing: the line comes before it could go on)
    let mut line = String::new();
    BufReader::new(child.stderr.as_mut().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(line.contains("waiting"), "report did not wait: {line:?}");
    assert!(child.try_wait().unwrap().is_none());
    assert!(!out.join("report.html").exists());
    lock.unlock().unwrap();
    assert!(child.wait().unwrap().success());
    assert_eq!(std::fs::read(out.join("report.html")).unwrap(), before);
}

#[test]
fn byte_identical_plys_under_two_ids_have_their_own_cache_entries() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 12, 35, &[]);
    std::fs::copy(
        session.join("scans/0001.ply"),
        session.join("scans/0002.ply"),
    )
    .unwrap();
    let out = tmp.path().join("out");
    let first = run_ok(&run_args(&session, &out));
    assert!(first.contains("markers fitted this run: 12"), "{first}");
    // a key without the id made the two scans evict each other: one refit in every run
    let second = run_ok(&run_args(&session, &out));
    assert!(second.contains("markers fitted this run: 0"), "{second}");
    assert!(second.contains("nothing changed"), "{second}");
}

#[test]
fn a_cache_hit_refreshes_the_file_path_after_renaming_the_scans_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 12, 36, &[]);
    let out = tmp.path().join("out");
    run_ok(&run_args(&session, &out));
    std::fs::rename(session.join("scans"), session.join("scans2")).unwrap();
    let t = std::fs::read_to_string(session.join("session.toml")).unwrap();
    // the simulator leaves `scans` at its default: a top-level key before the first table
    assert!(!t.contains("scans ="), "{t}");
    std::fs::write(
        session.join("session.toml"),
        format!("scans = \"scans2\"\n{t}"),
    )
    .unwrap();
    let after = run_ok(&run_args(&session, &out));
    assert!(after.contains("markers fitted this run: 0"), "{after}");
    let files = str_column(&out.join("markers.parquet"), "file");
    assert!(
        files
            .iter()
            .all(|f| f.as_deref().is_some_and(|f| f.starts_with("scans2/"))),
        "{files:?}"
    );
    // the manifest knows the new paths: the next run does not hash the scans again
    let manifest = read_json(&out.join(".pipeline/manifest.json"));
    let keys: Vec<&String> = manifest["files"].as_object().unwrap().keys().collect();
    assert_eq!(keys.len(), 12);
    assert!(keys.iter().all(|k| k.starts_with("scans2/")), "{keys:?}");
}

/// A session whose scan ids are 1…n, unpadded.
fn unpadded(tmp: &Path, n: usize, seed: u64) -> std::path::PathBuf {
    let session = simulate(tmp, n, seed, &[]);
    for i in 1..=n {
        std::fs::rename(
            session.join(format!("scans/{i:04}.ply")),
            session.join(format!("scans/{i}.ply")),
        )
        .unwrap();
    }
    let csv = std::fs::read_to_string(session.join("joints.csv")).unwrap();
    let csv: String = csv
        .lines()
        .map(|l| match l.split_once(',') {
            Some((id, rest)) if id != "scan" => {
                format!("{},{rest}\n", id.parse::<u32>().unwrap())
            }
            _ => format!("{l}\n"),
        })
        .collect();
    std::fs::write(session.join("joints.csv"), csv).unwrap();
    session
}

#[test]
fn chain_pairing_of_unpadded_ids_joins_2_before_10() {
    let tmp = tempfile::tempdir().unwrap();
    let session = unpadded(tmp.path(), 24, 37);
    with_key(&session, "measurement", "pairs = \"chain\"\nvalidation = 0");
    let out = tmp.path().join("out");
    run_ok(&run_args(&session, &out));
    let pairs = pairs_of(&out);
    let expected: Vec<(String, String)> = (1..24)
        .map(|i| (i.to_string(), (i + 1).to_string()))
        .collect();
    let got: Vec<(String, String)> = pairs.into_iter().map(|(a, b, _)| (a, b)).collect();
    assert_eq!(got, expected);
    // the tables list the scans as people count them
    let scans = str_column(&out.join("markers.parquet"), "scan");
    let expected: Vec<Option<String>> = (1..=24).map(|i| Some(i.to_string())).collect();
    assert_eq!(scans, expected);
}

#[test]
fn from_first_anchor_is_named_and_never_moves_silently() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 24, 38, &[]);
    with_key(
        &session,
        "measurement",
        "pairs = \"from-first\"\nvalidation = 0.1",
    );
    let out = tmp.path().join("out");
    let stdout = run_ok(&run_args(&session, &out));
    assert!(stdout.contains("anchor 0001"), "{stdout}");
    let ident = read_json(&out.join("identification.json"));
    assert_eq!(ident["pairing"]["anchor"], "0001");
    // the anchor is never held out for validation
    assert!(pairs_of(&out)
        .iter()
        .filter(|(_, _, s)| s == "train")
        .all(|(a, _, _)| a == "0001"));

    // the first scan unusable: an error naming it and the key to name another
    std::fs::write(session.join("scans/0001.ply"), b"ply\nformat ascii 1.0\n").unwrap();
    let err = run_fails(&run_args(&session, &out));
    assert!(
        err.contains("session.toml") && err.contains("0001") && err.contains("anchor = "),
        "{err}"
    );
    // named by the user, it is used
    with_key(&session, "measurement", "anchor = \"0005\"");
    let stdout = run_ok(&run_args(&session, &out));
    assert!(stdout.contains("anchor 0005"), "{stdout}");
    let ident = read_json(&out.join("identification.json"));
    assert_eq!(ident["pairing"]["anchor"], "0005");
    assert!(pairs_of(&out)
        .iter()
        .filter(|(_, _, s)| s == "train")
        .all(|(a, _, _)| a == "0005"));
}

#[test]
fn scanner_length_unit_cm_is_read_as_robot_toml_reads_it() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 12, 39, &[]);
    let out_mm = tmp.path().join("out_mm");
    run_ok(&run_args(&session, &out_mm));
    // the same scans in cm
    let cm = tmp.path().join("cm");
    copy_dir(&session, &cm);
    for entry in std::fs::read_dir(cm.join("scans")).unwrap() {
        let p = entry.unwrap().path();
        let read = registration::read_ply(&p, registration::LengthUnit::Millimetre).unwrap();
        let points: Vec<_> = read.cloud.points.iter().map(|p| p / 10.0).collect();
        let mut bytes = Vec::new();
        registration::write_ply_binary(&mut bytes, &points, None, registration::PlyScalar::F64)
            .unwrap();
        std::fs::write(&p, bytes).unwrap();
    }
    let t = std::fs::read_to_string(cm.join("session.toml")).unwrap();
    // the simulator leaves [scanner] at its default (mm)
    assert!(
        t.contains("radius = 12.7") && !t.contains("[scanner]"),
        "{t}"
    );
    std::fs::write(
        cm.join("session.toml"),
        t.replace("radius = 12.7", "radius = 1.27") + "\n[scanner]\nlength_unit = \"cm\"\n",
    )
    .unwrap();
    let out_cm = tmp.path().join("out_cm");
    run_ok(&run_args(&cm, &out_cm));
    let (a, b) = (markers(&out_mm), markers(&out_cm));
    assert_eq!(a.len(), b.len());
    for (scan, (status, c)) in &a {
        let (status_cm, c_cm) = &b[scan];
        assert_eq!(status, status_cm, "{scan}");
        if let (Some(c), Some(d)) = (c, c_cm) {
            let e = ((c[0] - d[0]).powi(2) + (c[1] - d[1]).powi(2) + (c[2] - d[2]).powi(2)).sqrt();
            assert!(
                e < 1e-3,
                "{scan}: centres {c:?} (mm) and {d:?} (cm file) differ by {e} mm"
            );
        }
    }
}

#[test]
fn simulate_joints_honours_the_joint_unit_plan_wrote() {
    let tmp = tempfile::tempdir().unwrap();
    let joints = tmp.path().join("joints.csv");
    run_ok(&[
        "plan",
        "--robot",
        "youbot",
        "--scans",
        "6",
        "--candidates",
        "30",
        "--joint-unit",
        "rad",
        "--out",
        joints.to_str().unwrap(),
        "-q",
    ]);
    let planned: Vec<Vec<f64>> = std::fs::read_to_string(&joints)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').skip(1).map(|v| v.parse().unwrap()).collect())
        .collect();
    let session = tmp.path().join("session");
    let base = [
        "simulate",
        "--joints",
        joints.to_str().unwrap(),
        "--cap-points",
        "200",
        "--out",
        session.to_str().unwrap(),
        "-q",
    ];
    // radians read as degrees would be a session near the home pose: refused, naming the option
    let err = run_fails(&base);
    assert!(
        err.contains("joints.csv") && err.contains("--joint-unit"),
        "{err}"
    );
    let truth = tmp.path().join("truth.json");
    let mut args = base.to_vec();
    args.extend(["--joint-unit", "rad", "--truth", truth.to_str().unwrap()]);
    run_ok(&args);
    let truth = read_json(&truth);
    for (scan, row) in truth["scans"].as_array().unwrap().iter().zip(&planned) {
        let got: Vec<f64> = scan["theta_commanded"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        for (g, p) in got.iter().zip(row) {
            assert!((g - p).abs() < 1e-12, "{got:?} vs planned {row:?} rad");
        }
    }
    let toml = std::fs::read_to_string(session.join("session.toml")).unwrap();
    assert!(toml.contains("joint_unit = \"rad\""), "{toml}");
}

/// Found by the long fuzz run (case 5864): `0006,0006` in pairs.csv stopped the run with an
/// identification error that named no file.
#[test]
fn pairs_csv_pairing_a_scan_with_itself_is_an_error_naming_file_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 12, 42, &[]);
    std::fs::write(
        session.join("pairs.csv"),
        "scan_a,scan_b\n0001,0002\n0006,0006\n",
    )
    .unwrap();
    with_key(&session, "measurement", "pairs = \"pairs.csv\"");
    let err = run_fails(&run_args(&session, &tmp.path().join("out")));
    assert!(
        err.contains(session.join("pairs.csv").to_str().unwrap())
            && err.contains("line 3")
            && err.contains("0006 is paired with itself"),
        "{err}"
    );
}

/// Found by the long fuzz run (cases 124, 307, 3469, 4506, 7710): a robot.toml point of ±1e308
/// panicked in the SVD (`partial_cmp().unwrap()` on a NaN norm).
#[test]
fn robot_toml_point_of_1e308_is_an_error_naming_file_and_field_not_a_panic() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 12, 43, &[]);
    let path = session.join("robot.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("point = [167.0, 0.0, 0.0]"));
    std::fs::write(
        &path,
        text.replacen("point = [167.0, 0.0, 0.0]", "point = [-1e308, 0.0, 0.0]", 1),
    )
    .unwrap();
    let err = run_fails(&run_args(&session, &tmp.path().join("out")));
    assert!(
        err.contains(path.to_str().unwrap()) && err.contains("point: [-1e308"),
        "{err}"
    );
}

/// Issue 25: `[gravity]` and `[payload]` are checked like every other key (one line naming the
/// key), a payload on a robot.toml robot loads its joints (the compliance family is tried and
/// reported), and `compliance = "off"` never tries it.
#[test]
fn gravity_and_payload_keys_are_checked_and_a_payload_loads_the_joints() {
    let tmp = tempfile::tempdir().unwrap();
    let base = simulate(tmp.path(), 16, 33, &[]);
    let cases = [
        (
            "gravity",
            "direction = [0, 0, 0]",
            "gravity.direction",
            "not a direction",
        ),
        (
            "gravity",
            "direction = [0, nan, -1]",
            "gravity.direction",
            "not a direction",
        ),
        (
            "gravity",
            "compliance = \"maybe\"",
            "line ",
            "expected one of `auto`, `links`, `off`",
        ),
        (
            "payload",
            "mass_kg = -2",
            "payload.mass_kg",
            "not a mass in kg",
        ),
        (
            "payload",
            "mass_kg = 1\ncom = [0, inf, 0]",
            "payload.com",
            "finite",
        ),
    ];
    for (k, (table, line, key, why)) in cases.iter().enumerate() {
        let session = tmp.path().join(format!("case{k}"));
        copy_dir(&base, &session);
        with_key(&session, table, line);
        let err = run_fails(&run_args(&session, &tmp.path().join(format!("out{k}"))));
        assert!(
            err.contains("session.toml") && err.contains(key) && err.contains(why),
            "{line}: {err}"
        );
        assert!(
            !err.contains("panicked") && err.lines().count() == 1,
            "{err}"
        );
    }
    // a 3 kg load 500 mm above the base origin at home (robot.toml: the base frame): the
    // youBot's joints that tilt carry it
    let session = tmp.path().join("payload");
    copy_dir(&base, &session);
    with_key(&session, "payload", "mass_kg = 3.0\ncom = [0, 0, 500]");
    let out = tmp.path().join("out_payload");
    run_ok(&run_args(&session, &out));
    let c = read_json(&out.join("identification.json"))["compliance"].clone();
    assert!(c["family"].is_string(), "{c}");
    assert_eq!(c["mass_kg"], 3.0, "{c}");
    let joints = c["joints"].as_array().unwrap();
    assert!(!joints.is_empty() && joints.len() < 5, "{c}");
    assert!(
        joints.iter().all(|j| j["std"].as_f64().unwrap() > 0.0),
        "{c}"
    );
    assert!(std::fs::read_to_string(out.join("report.html"))
        .unwrap()
        .contains("Model families"));
    // off: no family tried, no section
    let off = tmp.path().join("off");
    copy_dir(&session, &off);
    with_key(&off, "gravity", "compliance = \"off\"");
    let out_off = tmp.path().join("out_off");
    run_ok(&run_args(&off, &out_off));
    assert!(read_json(&out_off.join("identification.json"))
        .get("compliance")
        .is_none());
}

/// Issue 25: `pipeline plan --compliance` on a robot.toml with masses chooses poses knowing
/// them and prints each loaded joint's expected σ; a session simulated at exactly those poses
/// (`simulate --joints`, the same noise) is calibrated with compliance σ's near those (measured
/// 1.00–1.16×). A payload that loads a joint whose deflection moves no marker point is said to
/// be not fixed; a robot.toml without masses is refused, naming the file and the key.
#[test]
fn planned_compliance_sigma_is_what_the_run_reports() {
    let tmp = tempfile::tempdir().unwrap();
    let path = |name: &str| tmp.path().join(name).to_str().unwrap().to_string();
    // a robot.toml that carries the UR10 masses
    run_ok(&[
        "simulate",
        "--robot",
        "ur-like",
        "--centres",
        "--scans",
        "4",
        "--compliance",
        "2e-5",
        "--out",
        &path("masses"),
    ]);
    let robot = path("masses/robot.toml");
    let plan = |out: &str, extra: &[&str]| {
        let mut args = vec![
            "plan",
            &robot,
            "--compliance",
            "--scans",
            "30",
            "--candidates",
            "100",
            "--noise",
            "0.02",
            "--out",
            out,
        ];
        args.extend(extra);
        run_ok(&args)
    };
    let said = plan(&path("plan.csv"), &[]);
    let planned: Vec<(String, f64)> = said
        .lines()
        .filter_map(|l| {
            let rest = l.strip_prefix("compliance of joint ")?;
            let name = rest.split(['(', ')']).nth(1)?.to_string();
            let sigma = rest
                .split("expected σ ")
                .nth(1)?
                .split(' ')
                .next()?
                .parse()
                .ok()?;
            Some((name, sigma))
        })
        .collect();
    let names: Vec<&str> = planned.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        ["shoulder_lift", "elbow", "wrist_1", "wrist_2"],
        "{said}"
    );
    run_ok(&[
        "simulate",
        "--robot",
        "ur-like",
        "--joints",
        &path("plan.csv"),
        "--joint-unit",
        "deg",
        "--centres",
        "--compliance",
        "2e-5",
        "--seed",
        "7",
        "--out",
        &path("planned"),
    ]);
    let out = tmp.path().join("out");
    run_ok(&run_args(&tmp.path().join("planned"), &out));
    let c = &read_json(&out.join("identification.json"))["compliance"];
    assert_eq!(c["family"], "geometry+compliance", "{c}");
    for (j, (name, sigma)) in c["joints"].as_array().unwrap().iter().zip(&planned) {
        assert_eq!(j["joint"], name.as_str());
        let ratio = j["std"].as_f64().unwrap() / sigma;
        assert!(
            (0.6..1.6).contains(&ratio),
            "{name}: σ {} against the plan's {sigma:e}",
            j["std"]
        );
    }
    // a payload off the flange's axis loads the last joint too, but its deflection turns the
    // marker (on that axis) about itself: the plan says the scans cannot fix it
    let said = plan(
        &path("payload.csv"),
        &["--payload-kg", "10", "--payload-com", "0,0,100"],
    );
    assert!(
        said.contains("compliance of joint 6 (wrist_3): not fixed by these scans"),
        "{said}"
    );
    let bare = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/raw/session1/robot.toml");
    let err = run_fails(&[
        "plan",
        bare.to_str().unwrap(),
        "--compliance",
        "--out",
        &path("no.csv"),
    ]);
    assert!(
        err.contains("session1/robot.toml: no joint gives `mass_kg`"),
        "{err}"
    );
}

/// Issue 25: `pipeline simulate --compliance` makes a session of a compliant arm whose
/// robot.toml carries its masses; `pipeline run` chooses the compliance family and finds the
/// compliance within 3σ on every loaded joint, and far better than the geometry alone. The same
/// session without the masses: `auto` does not try the family, `links` (made-up masses along
/// the links) chooses it and still predicts left-out scans several times better than the
/// geometry alone.
#[test]
fn simulated_compliance_is_found_by_the_run() {
    let tmp = tempfile::tempdir().unwrap();
    let session = tmp.path().join("sag");
    let truth = tmp.path().join("truth.json");
    run_ok(&[
        "simulate",
        "--robot",
        "ur-like",
        "--centres",
        "--scans",
        "60",
        "--seed",
        "5",
        "--compliance",
        "2e-5",
        "--out",
        session.to_str().unwrap(),
        "--truth",
        truth.to_str().unwrap(),
    ]);
    assert_eq!(read_json(&truth)["compliance_rad_per_nm"], 2e-5);
    assert!(std::fs::read_to_string(session.join("robot.toml"))
        .unwrap()
        .contains("mass_kg = 12.7"));
    let out = tmp.path().join("out");
    let said = run_ok(&run_args(&session, &out));
    assert!(said.contains("model family: geometry+compliance"), "{said}");
    let ident = read_json(&out.join("identification.json"));
    let c = &ident["compliance"];
    assert_eq!(c["family"], "geometry+compliance", "{c}");
    for j in c["joints"].as_array().unwrap() {
        let (v, s) = (
            j["compliance"].as_f64().unwrap(),
            j["std"].as_f64().unwrap(),
        );
        assert!((v - 2e-5).abs() <= 3.0 * s, "{j}");
    }
    let geometry_rms = |ident: &serde_json::Value| {
        ident["model_family"]["families"]
            .as_array()
            .unwrap()
            .iter()
            .find(|f| f["family"] == "geometry")
            .unwrap()["cv_rms"]
            .as_f64()
            .unwrap()
    };
    let geometry = geometry_rms(&ident);
    let calibrated = ident["accuracy"]["calibrated_rms"].as_f64().unwrap();
    assert!(calibrated < geometry / 5.0, "{calibrated} vs {geometry}");
    assert_eq!(ident["model_family"]["chosen"], "geometry+compliance");

    // without the masses
    let bare = tmp.path().join("bare");
    copy_dir(&session, &bare);
    let robot = std::fs::read_to_string(bare.join("robot.toml")).unwrap();
    let stripped: String = robot
        .lines()
        .filter(|l| !l.starts_with("mass_kg") && !l.starts_with("com "))
        .map(|l| format!("{l}\n"))
        .collect();
    assert!(stripped.len() < robot.len() && !stripped.contains("mass_kg"));
    std::fs::write(bare.join("robot.toml"), stripped).unwrap();
    let out_auto = tmp.path().join("out_auto");
    run_ok(&run_args(&bare, &out_auto));
    let auto = read_json(&out_auto.join("identification.json"));
    assert!(auto.get("compliance").is_none(), "{}", auto["compliance"]);
    with_key(&bare, "gravity", "compliance = \"links\"");
    let out_links = tmp.path().join("out_links");
    let said = run_ok(&run_args(&bare, &out_links));
    assert!(said.contains("made up along the links"), "{said}");
    let ident = read_json(&out_links.join("identification.json"));
    let c = &ident["compliance"];
    assert_eq!(c["family"], "geometry+compliance", "{c}");
    assert_eq!(c["made_up_masses"], true, "{c}");
    assert!(
        c["joints"]
            .as_array()
            .unwrap()
            .iter()
            .all(|j| j["stiffness"].is_null()),
        "{c}"
    );
    let calibrated = ident["accuracy"]["calibrated_rms"].as_f64().unwrap();
    let geometry = geometry_rms(&ident);
    eprintln!("made-up masses: {calibrated} mm against the geometry's {geometry} mm");
    assert!(calibrated < geometry / 3.0, "{calibrated} vs {geometry}");
}
