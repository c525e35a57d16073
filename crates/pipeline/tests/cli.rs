//! `pipeline analyze` and `pipeline align` as a user calls them.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
mod common;

use common::*;
use rand::SeedableRng;

#[test]
fn analyze_json_ranks_agree_with_finite_differences() {
    let out = run_ok(&["analyze", "--robot", "youbot", "--pairs", "40", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let robot = calib::presets::youbot();
    assert_eq!(v["joints"].as_u64().unwrap() as usize, robot.dof());
    assert_eq!(
        v["parameters"].as_u64().unwrap() as usize,
        4 * robot.dof() + 3
    );
    for method in calib::Method::ALL {
        let m = &v["methods"][method.name()];
        assert!(
            m["rank"].as_u64().is_some() && m["singular_values"].as_array().is_some(),
            "{}: {m}",
            method.name()
        );
    }
    // random pairs are generic: any other draw of them has the same rank
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99);
    let pairs: Vec<(Vec<f64>, Vec<f64>)> =
        calib::pairs::generate(&robot, calib::Method::Random, 40, &mut rng)
            .into_iter()
            .map(|p| (p.a, p.b))
            .collect();
    assert_eq!(
        v["methods"]["random"]["rank"].as_u64().unwrap() as usize,
        finite_difference_rank(&robot, &pairs)
    );
    // the table form names the unidentifiable directions
    let table = run_ok(&["analyze", "--robot", "youbot"]);
    assert!(
        table.contains("rigid motions of the whole robot"),
        "{table}"
    );
}

#[test]
fn analyze_reads_a_robot_file_and_reports_its_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("robot.toml");
    // the first joint's axis, 2 long: not a unit vector beyond the 1e-6 the loader normalises
    let text = calib::presets::youbot().to_toml_string();
    let first_axis = text
        .lines()
        .find(|l| l.starts_with("axis = "))
        .unwrap()
        .to_string();
    std::fs::write(
        &path,
        text.replacen(&first_axis, "axis = [0.0, 0.0, 2.0]", 1),
    )
    .unwrap();
    let out = bin()
        .args(["analyze", path.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("robot.toml") && err.contains("axis") && err.contains("unit"),
        "{err}"
    );
}

#[test]
fn align_recovers_a_known_offset_of_a_real_scan_in_its_unit() {
    let bunny = shared_dir().join("data/stanford-bunny/bun000.ply");
    if !bunny.is_file() {
        // a clone of the project alone has no shared data; CI has it (.ci/run checks)
        eprintln!(
            "skipped: align_recovers_a_known_offset_of_a_real_scan_in_its_unit: {} absent",
            bunny.display()
        );
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let init = tmp.path().join("init.txt");
    // 2° about z and (2, −1, 1.5) mm, written in metres like the file
    let (c, s) = (2f64.to_radians().cos(), 2f64.to_radians().sin());
    std::fs::write(
        &init,
        format!(
            "{c} {} 0 0.002\n{s} {c} 0 -0.001\n0 0 1 0.0015\n0 0 0 1\n",
            -s
        ),
    )
    .unwrap();
    let out = run_ok(&[
        "align",
        bunny.to_str().unwrap(),
        bunny.to_str().unwrap(),
        "--init",
        init.to_str().unwrap(),
        "--unit",
        "m",
        "--max-distance",
        "0.004",
        "0.001",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let t = v["transform"].as_array().unwrap();
    for (r, row) in t.iter().enumerate() {
        for (col, x) in row.as_array().unwrap().iter().enumerate() {
            let expected = if r == col { 1.0 } else { 0.0 };
            // translations in metres: 1e-6 m = 1 µm
            assert!(
                (x.as_f64().unwrap() - expected).abs() < 1e-6,
                "transform[{r}][{col}] = {x}"
            );
        }
    }
    assert!(v["fitness"].as_f64().unwrap() > 0.99);
    assert!(v["iterations"].as_u64().unwrap() >= 1);

    std::fs::write(&init, "1 0 0\n0 1 0\n").unwrap();
    let bad = bin()
        .args([
            "align",
            bunny.to_str().unwrap(),
            bunny.to_str().unwrap(),
            "--init",
            init.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let err = String::from_utf8(bad.stderr).unwrap();
    assert!(err.contains("init.txt") && err.contains("16"), "{err}");
}

/// issue 12: `cargo test` on a clone without `../shared` failed here (`bun000.ply: No such file`).
/// Runs the test above in this same test binary with the shared folder pointed elsewhere: it must
/// pass and say that it skipped, and why.
#[test]
fn readme_test_command_on_a_fresh_clone_skips_tests_needing_shared_data() {
    let out = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "align_recovers_a_known_offset_of_a_real_scan_in_its_unit",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("ROBOT_CALIB_SHARED", "/nonexistent/shared")
        .output()
        .unwrap();
    let all = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{all}");
    assert!(all.contains("1 passed"), "the test did not run: {all}");
    assert!(
        all.contains("skipped: align_recovers_a_known_offset_of_a_real_scan_in_its_unit")
            && all.contains("/nonexistent/shared/data/stanford-bunny/bun000.ply absent"),
        "{all}"
    );
}

/// plan → simulate at exactly the planned configurations → run: the achieved validation RMS lies
/// in the band the planning model predicts for the scans used.
#[test]
fn plan_simulate_run_closes_the_loop() {
    let tmp = tempfile::tempdir().unwrap();
    let joints = tmp.path().join("joints.csv");
    let out = run_ok(&[
        "plan",
        "--robot",
        "youbot",
        "--scans",
        "24",
        "--seed",
        "3",
        "--out",
        joints.to_str().unwrap(),
    ]);
    assert!(out.contains("expected validation distance RMS"), "{out}");
    let robot = calib::presets::youbot();
    let text = std::fs::read_to_string(&joints).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        format!("scan,{}", robot.joint_names().join(","))
    );
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 24);
    for row in &rows {
        for (j, v) in row.split(',').skip(1).enumerate() {
            let (lo, hi) = robot.joints[j].limits.unwrap();
            let rad = v.parse::<f64>().unwrap().to_radians();
            assert!(
                rad >= lo + 5f64.to_radians() - 1e-9 && rad <= hi - 5f64.to_radians() + 1e-9,
                "{row}: joint {j} outside the limits minus the margin"
            );
        }
    }

    let session = tmp.path().join("session");
    run_ok(&[
        "simulate",
        "--joints",
        joints.to_str().unwrap(),
        "--cap-points",
        "3000",
        "--out",
        session.to_str().unwrap(),
        "-q",
    ]);
    let out_dir = tmp.path().join("out");
    run_ok(&[
        "run",
        session.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
        "-q",
    ]);
    let ident = read_json(&out_dir.join("identification.json"));
    // the noise model's prediction against the cross-validated RMS it predicts (issue 9: 1.5×)
    let predicted = ident["accuracy"]["predicted_rms"].as_f64().unwrap();
    let achieved = ident["accuracy"]["calibrated_rms"].as_f64().unwrap();
    assert_eq!(ident["accuracy"]["improved"], true);
    assert!(
        achieved > predicted / 1.5 && achieved < 1.5 * predicted,
        "achieved {achieved:.5} mm, predicted {predicted:.5} mm"
    );
    assert!(ident["observability"]["o1"].as_f64().unwrap() > 0.0);
}

/// `pipeline <command> | head -c 0`: a reader that has gone is not an error. Every command that
/// prints ends quietly, status 0, with its files written; and so with stderr closed too
/// (`2>&1 | head -c 0`, under `-v`, which writes each scan's line there). The pipe's read end
/// is closed before the command starts, so every write fails, whatever the timing.
#[test]
fn a_closed_pipe_ends_every_command_quietly() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let session = repo_root().join("data/raw/session1");
    let plan_csv = tmp.path().join("plan.csv");
    let closed = || {
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        writer
    };
    let mut run = run_args(&session, &out);
    run.push("-v");
    let commands: Vec<Vec<&str>> = vec![
        run,
        vec!["export", out.to_str().unwrap(), "--dh"],
        vec!["export", out.to_str().unwrap(), "--offsets"],
        vec!["analyze", "--robot", "youbot", "--pairs", "30"],
        vec!["analyze", "--robot", "youbot", "--pairs", "30", "--json"],
        vec![
            "plan",
            "--robot",
            "youbot",
            "--scans",
            "8",
            "--candidates",
            "30",
            "--out",
            plan_csv.to_str().unwrap(),
        ],
    ];
    for args in &commands {
        let result = bin()
            .args(args)
            .stdout(closed())
            .stderr(std::process::Stdio::piped())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&result.stderr);
        assert_eq!(result.status.code(), Some(0), "pipeline {args:?}: {err}");
        assert!(!err.contains("error"), "pipeline {args:?}: {err}");
    }
    assert!(out.join("report.html").is_file() && plan_csv.is_file());
    assert!(out.join("calibrated_robot.dh.toml").is_file());
    // stdout and stderr both closed: a forced run (every marker fitted, every line written)
    let both = closed();
    let mut args = run_args(&session, &out);
    args.extend(["-v", "--force"]);
    let result = bin()
        .args(&args)
        .stdout(both.try_clone().unwrap())
        .stderr(both)
        .status()
        .unwrap();
    assert_eq!(result.code(), Some(0), "pipeline {args:?}");
}
