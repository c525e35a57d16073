//! `pipeline run` end to end, as a technician uses it: the committed sample against its truth,
//! idempotence, adding a scan, a killed run, broken scans, cache invalidation, fatal errors.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
mod common;

use std::path::Path;
use std::time::Duration;

use common::*;

/// Joint angles of joints.csv (degrees in the simulated sessions), by scan.
fn joints_deg(session: &Path) -> std::collections::BTreeMap<String, Vec<f64>> {
    let text = std::fs::read_to_string(session.join("joints.csv")).unwrap();
    text.lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let mut f = l.split(',');
            let id = f.next().unwrap().to_string();
            (id, f.map(|v| v.trim().parse::<f64>().unwrap()).collect())
        })
        .collect()
}

#[test]
fn sample_session_matches_its_truth() {
    let root = repo_root();
    let session = root.join("data/raw/session1");
    let truth = read_json(&root.join("data/session1_truth.json"));
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let stdout = run_ok(&run_args(&session, &out));
    assert!(stdout.contains("cross-validated distance RMS"), "{stdout}");

    // every clean scan found, near its true centre; every defective one flagged
    let markers = markers(&out);
    for s in truth["scans"].as_array().unwrap() {
        let id = s["scan"].as_str().unwrap();
        let (status, centre) = &markers[id];
        if s["defect"].is_null() {
            assert_eq!(status, "ok", "clean scan {id} not found");
            let err = centre_error(s, centre.unwrap());
            assert!(err < 0.01, "scan {id}: centre {err:.4} mm from the truth");
        } else {
            assert_ne!(
                status, "ok",
                "defective scan {id} ({}) not flagged",
                s["defect"]
            );
        }
    }

    // the rank is what an independent finite-difference Jacobian of the training pairs gives
    let ident = read_json(&out.join("identification.json"));
    let robot =
        calib::Robot::from_toml_str(&std::fs::read_to_string(session.join("robot.toml")).unwrap())
            .unwrap();
    let joints = joints_deg(&session);
    let df = {
        use polars::prelude::*;
        ParquetReader::new(std::fs::File::open(out.join("distances.parquet")).unwrap())
            .finish()
            .unwrap()
    };
    let (a, b, set) = (
        df.column("scan_a").unwrap().str().unwrap(),
        df.column("scan_b").unwrap().str().unwrap(),
        df.column("set").unwrap().str().unwrap(),
    );
    let rad = |id: &str| {
        joints[id]
            .iter()
            .map(|d| d.to_radians())
            .collect::<Vec<f64>>()
    };
    let train: Vec<(Vec<f64>, Vec<f64>)> = (0..df.height())
        .filter(|&i| set.get(i) == Some("train"))
        .map(|i| (rad(a.get(i).unwrap()), rad(b.get(i).unwrap())))
        .collect();
    assert_eq!(
        ident["rank"].as_u64().unwrap() as usize,
        finite_difference_rank(&robot, &train)
    );
    assert_eq!(
        ident["parameters"].as_u64().unwrap() as usize,
        4 * robot.joints.len() + 3
    );

    // cross-validated error (scans left out of the fit) reduced at least 50× from nominal, and
    // the noise model's prediction within 1.5× of it (issue 9)
    let acc = &ident["accuracy"];
    let before = acc["nominal_rms"].as_f64().unwrap();
    let after = acc["calibrated_rms"].as_f64().unwrap();
    let predicted = acc["predicted_rms"].as_f64().unwrap();
    assert_eq!(acc["improved"], true);
    assert!(
        after * 50.0 <= before,
        "cross-validated RMS {before:.4} → {after:.4} mm: less than 50×"
    );
    assert!(
        predicted / 1.5 <= after && after <= predicted * 1.5,
        "achieved {after:.4} mm, predicted {predicted:.4} mm"
    );
    assert!(out.join("calibrated_robot.toml").is_file() && out.join("report.html").is_file());
    // the calibrated model reads back as a robot.toml
    calib::Robot::from_toml_str(
        &std::fs::read_to_string(out.join("calibrated_robot.toml")).unwrap(),
    )
    .unwrap();
}

#[test]
fn second_run_does_no_work_and_changes_no_byte() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 12, 11, &[]);
    let out = tmp.path().join("out");
    run_ok(&run_args(&session, &out));
    let (bytes, times) = (snapshot(&out), mtimes(&out));
    for f in [
        "markers.parquet",
        "distances.parquet",
        "calibrated_robot.toml",
        "identification.json",
        "report.html",
    ] {
        assert!(bytes.contains_key(f), "{f} missing");
    }
    std::thread::sleep(Duration::from_millis(20));
    let stdout = run_ok(&run_args(&session, &out));
    assert!(stdout.contains("nothing changed"), "{stdout}");
    assert!(stdout.contains("markers fitted this run: 0"), "{stdout}");
    assert_eq!(snapshot(&out), bytes);
    assert_eq!(mtimes(&out), times, "an unchanged output was rewritten");

    // an unchanged file is recognised by size and mtime: garbage of the same size and mtime is
    // not even read…
    let ply = session.join("scans/0003.ply");
    let meta = std::fs::metadata(&ply).unwrap();
    std::fs::write(&ply, vec![b'x'; meta.len() as usize]).unwrap();
    std::fs::File::options()
        .write(true)
        .open(&ply)
        .unwrap()
        .set_modified(meta.modified().unwrap())
        .unwrap();
    let stdout = run_ok(&run_args(&session, &out));
    assert!(stdout.contains("nothing changed"), "{stdout}");
    // …until --force reads everything again
    let mut args = run_args(&session, &out);
    args.push("--force");
    let stdout = run_ok(&args);
    assert!(stdout.contains("flagged 0003"), "{stdout}");
}

#[test]
fn adding_one_scan_processes_only_that_scan() {
    let tmp = tempfile::tempdir().unwrap();
    let full = simulate(tmp.path(), 13, 12, &[]);
    let partial = tmp.path().join("partial");
    copy_dir(&full, &partial);
    std::fs::remove_file(partial.join("scans/0013.ply")).unwrap();
    let csv = std::fs::read_to_string(full.join("joints.csv")).unwrap();
    let without: String = csv
        .lines()
        .filter(|l| !l.starts_with("0013,"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(partial.join("joints.csv"), without).unwrap();
    let out = tmp.path().join("out");
    let stdout = run_ok(&run_args(&partial, &out));
    assert!(stdout.contains("markers fitted this run: 12"), "{stdout}");

    std::fs::copy(full.join("scans/0013.ply"), partial.join("scans/0013.ply")).unwrap();
    std::fs::write(partial.join("joints.csv"), &csv).unwrap();
    let stdout = run_ok(&run_args(&partial, &out));
    assert!(
        stdout.contains("markers fitted this run: 1 (0013)"),
        "{stdout}"
    );
    assert!(stdout.contains("13 used of 13"), "{stdout}");
}

#[test]
fn killed_run_finishes_with_the_bytes_of_a_clean_run() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 24, 13, &["--cap-points", "20000"]);
    let clean = tmp.path().join("clean");
    let started = std::time::Instant::now();
    run_ok(&run_args(&session, &clean));
    let duration = started.elapsed();
    let expected = snapshot(&clean);
    // kills spread over the length of a clean run, from the start to the last writes
    for (k, fraction) in [0.05, 0.2, 0.4, 0.6, 0.8, 0.95].into_iter().enumerate() {
        let out = tmp.path().join(format!("killed{k}"));
        let mut child = bin()
            .args(run_args(&session, &out))
            .arg("-q")
            .spawn()
            .unwrap();
        let delay = duration.mul_f64(fraction);
        std::thread::sleep(delay);
        let _ = child.kill(); // SIGKILL
        let _ = child.wait();
        run_ok(&run_args(&session, &out));
        assert_eq!(
            snapshot(&out),
            expected,
            "after a kill at {delay:?} of {duration:?}"
        );
    }
}

#[test]
fn per_scan_problems_are_flagged_and_the_run_goes_on() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 14, 14, &["--defects", "3"]);
    // more problems a technician makes: a garbage file, a scan with no joints row, a duplicate row
    std::fs::write(
        session.join("scans/0002.ply"),
        b"ply\nformat ascii 1.0\nelement vertex 1000\nproperty float x\nend_header\n1 2\n",
    )
    .unwrap();
    std::fs::copy(
        session.join("scans/0004.ply"),
        session.join("scans/0099.ply"),
    )
    .unwrap();
    let mut csv = std::fs::read_to_string(session.join("joints.csv")).unwrap();
    let row7 = csv
        .lines()
        .find(|l| l.starts_with("0007,"))
        .unwrap()
        .to_string();
    csv.push_str(&row7);
    csv.push('\n');
    std::fs::write(session.join("joints.csv"), csv).unwrap();

    let out = tmp.path().join("out");
    let stdout = run_ok(&run_args(&session, &out));
    let m = markers(&out);
    let status = |id: &str| m[id].0.clone();
    assert!(
        status("0002").starts_with("unreadable PLY"),
        "{}",
        status("0002")
    );
    assert!(
        status("0099").starts_with("no joints row"),
        "{}",
        status("0099")
    );
    assert!(
        status("0007").starts_with("duplicate scan id in joints.csv"),
        "{}",
        status("0007")
    );
    let truth = read_json(&tmp.path().join("truth.json"));
    let mut defects = 0;
    for s in truth["scans"].as_array().unwrap() {
        let id = s["scan"].as_str().unwrap();
        match s["defect"].as_str() {
            Some("marker-hidden") => {
                assert!(status(id).starts_with("no marker"), "{id}: {}", status(id))
            }
            Some("truncated") => assert!(
                status(id).starts_with("unreadable PLY"),
                "{id}: {}",
                status(id)
            ),
            Some("missing-scan") => assert!(
                status(id).starts_with("no scan file"),
                "{id}: {}",
                status(id)
            ),
            _ => continue,
        }
        defects += 1;
    }
    assert_eq!(defects, 3);
    assert!(stdout.contains("flagged 0002"), "{stdout}");
    assert!(out.join("calibrated_robot.toml").is_file());
}

#[test]
fn changes_redo_exactly_the_stages_that_depend_on_them() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 12, 15, &[]);
    let out = tmp.path().join("out");
    run_ok(&run_args(&session, &out));
    let toml_path = session.join("session.toml");
    let original = std::fs::read_to_string(&toml_path).unwrap();

    // identification options: no marker is refitted, identification runs again
    std::fs::write(
        &toml_path,
        format!("{original}\n[identification]\nmax_iterations = 7\n"),
    )
    .unwrap();
    let stdout = run_ok(&run_args(&session, &out));
    assert!(stdout.contains("markers fitted this run: 0"), "{stdout}");
    assert!(!stdout.contains("(cached)"), "{stdout}");

    // the marker radius: every marker is refitted
    std::fs::write(
        &toml_path,
        original.replace("radius = 12.7", "radius = 12.71"),
    )
    .unwrap();
    let stdout = run_ok(&run_args(&session, &out));
    assert!(stdout.contains("markers fitted this run: 12"), "{stdout}");
}

#[test]
fn outputs_do_not_depend_on_the_number_of_workers() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 12, 16, &[]);
    let (one, two) = (tmp.path().join("one"), tmp.path().join("two"));
    let mut a = run_args(&session, &one);
    a.extend(["--jobs", "1"]);
    run_ok(&a);
    let mut b = run_args(&session, &two);
    b.extend(["--jobs", "2"]);
    run_ok(&b);
    assert_eq!(snapshot(&one), snapshot(&two));
}

#[test]
fn two_runs_on_one_output_folder_do_not_interleave() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 12, 17, &[]);
    let clean = tmp.path().join("clean");
    run_ok(&run_args(&session, &clean));
    let out = tmp.path().join("out");
    let a = bin()
        .args(run_args(&session, &out))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let b = bin()
        .args(run_args(&session, &out))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let (oa, ob) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    assert_ok(&oa, &["run (a)"]);
    assert_ok(&ob, &["run (b)"]);
    assert_eq!(snapshot(&out), snapshot(&clean));
}

#[test]
fn fatal_problems_exit_non_zero_naming_file_and_fix() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 12, 18, &[]);
    let out = tmp.path().join("out");
    let fails = |s: &Path| {
        let o = bin().args(run_args(s, &out)).output().unwrap();
        assert!(!o.status.success());
        let err = String::from_utf8(o.stderr).unwrap();
        assert_eq!(err.trim().lines().count(), 1, "not one line: {err}");
        err
    };

    let bad_header = tmp.path().join("bad_header");
    copy_dir(&session, &bad_header);
    let csv = std::fs::read_to_string(bad_header.join("joints.csv")).unwrap();
    let (header, rest) = csv.split_once('\n').unwrap();
    let renamed = header.replacen(',', ",joint_", 1); // first joint renamed
    std::fs::write(bad_header.join("joints.csv"), format!("{renamed}\n{rest}")).unwrap();
    let err = fails(&bad_header);
    assert!(
        err.contains("joints.csv") && err.contains("header") && err.contains("make the first line"),
        "{err}"
    );

    let no_robot = tmp.path().join("no_robot");
    copy_dir(&session, &no_robot);
    std::fs::remove_file(no_robot.join("robot.toml")).unwrap();
    let err = fails(&no_robot);
    assert!(err.contains("robot.toml"), "{err}");

    let few = tmp.path().join("few");
    copy_dir(&session, &few);
    for i in 5..=12 {
        std::fs::remove_file(few.join(format!("scans/{i:04}.ply"))).unwrap();
    }
    let err = fails(&few);
    assert!(err.contains("add scans"), "{err}");

    let typo = tmp.path().join("typo");
    copy_dir(&session, &typo);
    let t = std::fs::read_to_string(typo.join("session.toml")).unwrap();
    std::fs::write(typo.join("session.toml"), t.replace("radius =", "raduis =")).unwrap();
    let err = fails(&typo);
    assert!(
        err.contains("session.toml") && err.contains("raduis"),
        "{err}"
    );
}

#[test]
fn pairing_rules_and_explicit_pairs() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 20, 19, &[]);
    let toml_path = session.join("session.toml");
    let original = std::fs::read_to_string(&toml_path).unwrap();
    // keys appended below land in the [measurement] table that ends the simulated session.toml
    assert!(
        original.contains("[measurement]")
            && !original[original.find("[measurement]").unwrap()..].contains("\n[")
    );
    let out = tmp.path().join("out");
    let pairs_of = |out: &Path| -> Vec<(String, String, String)> {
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
    };

    std::fs::write(
        &toml_path,
        format!("{original}pairs = \"from-first\"\nvalidation = 0\n"),
    )
    .unwrap();
    run_ok(&run_args(&session, &out));
    let pairs = pairs_of(&out);
    assert_eq!(pairs.len(), 19);
    assert!(
        pairs.iter().all(|(a, _, s)| a == "0001" && s == "train"),
        "{pairs:?}"
    );
    // the anchor is in every fitted pair, so it is never left out of a fold: every fold can be
    // fitted and the cross-validated accuracy is the calibration's, not the nominal's
    let ident = read_json(&out.join("identification.json"));
    let acc = &ident["accuracy"];
    assert_eq!(acc["improved"], true, "{acc}");
    assert!(
        ident["folds"].get("0001").is_none(),
        "the anchor has no fold"
    );
    let (nominal, calibrated) = (
        acc["nominal_rms"].as_f64().unwrap(),
        acc["calibrated_rms"].as_f64().unwrap(),
    );
    // (with the anchor left out in one fold of five, that fold would score as the nominal and
    // calibrated_rms could not fall below √(1/5) = 0.45 of the nominal; 19 pairs for 17
    // combinations leave the fits of 4-scans-short folds weak, hence no tighter bound)
    assert!(
        calibrated < 0.2 * nominal,
        "from-first cross-validated {nominal} → {calibrated} mm"
    );

    // explicit pairs: all pairs of the first ten scans, plus one naming a scan that does not exist
    let mut csv = String::from("scan_a,scan_b\n");
    for i in 1..=10 {
        for j in i + 1..=10 {
            csv.push_str(&format!("{i:04},{j:04}\n"));
        }
    }
    csv.push_str("0001,0777\n");
    std::fs::write(session.join("pairs.csv"), csv).unwrap();
    std::fs::write(
        &toml_path,
        format!("{original}pairs = \"pairs.csv\"\nvalidation = 0\n"),
    )
    .unwrap();
    run_ok(&run_args(&session, &out));
    assert_eq!(pairs_of(&out).len(), 45);
    let ident = read_json(&out.join("identification.json"));
    assert_eq!(ident["pairing"]["explicit_unusable"], 1);
    assert!(ident["validation"].is_null());

    // a pairing value that is neither a rule nor a file names the key
    std::fs::write(&toml_path, format!("{original}pairs = \"every\"\n")).unwrap();
    let o = bin().args(run_args(&session, &out)).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8(o.stderr).unwrap();
    assert!(
        err.contains("measurement.pairs") && err.contains("every"),
        "{err}"
    );
}

/// A point template (the whole sphere as a point cloud in its own frame, tool point at its
/// centre): located by point-pair features and ICP instead of the sphere fit. ~13 s in the dev profile (it took 349 s before the PPF table was dense and
/// built once per session).
#[test]
fn template_marker_sessions_run_end_to_end() {
    use nalgebra::Point3;
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 10, 20, &["--cap-points", "1200"]);
    let mut template = Vec::new();
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    for i in 0..2000 {
        // Fibonacci sphere, radius 12.7
        let z = 1.0 - 2.0 * (i as f64 + 0.5) / 2000.0;
        let r = (1.0 - z * z).sqrt();
        let t = golden * i as f64;
        template.push(Point3::new(
            12.7 * r * t.cos(),
            12.7 * r * t.sin(),
            12.7 * z,
        ));
    }
    let mut bytes = Vec::new();
    registration::write_ply_binary(&mut bytes, &template, None, registration::PlyScalar::F64)
        .unwrap();
    std::fs::write(session.join("marker.ply"), bytes).unwrap();
    let toml_path = session.join("session.toml");
    let text = std::fs::read_to_string(&toml_path).unwrap();
    assert!(text.contains("[marker]\nradius = 12.7\n"), "{text}");
    let text = text.replace(
        "radius = 12.7",
        "kind = \"template\"\ntemplate = \"marker.ply\"\ntool_point = [0.0, 0.0, 0.0]",
    );
    std::fs::write(&toml_path, format!("{text}validation = 0\n")).unwrap();
    let out = tmp.path().join("out");
    run_ok(&run_args(&session, &out));
    let truth = read_json(&tmp.path().join("truth.json"));
    let m = markers(&out);
    for s in truth["scans"].as_array().unwrap() {
        let id = s["scan"].as_str().unwrap();
        let (status, c) = &m[id];
        assert_eq!(status, "ok", "{id}");
        let err = centre_error(s, c.unwrap());
        assert!(
            err < 0.05,
            "scan {id}: template centre {err:.4} mm from the truth"
        );
    }
}

/// Issue 14: a CAD-template session (`simulate --marker-mesh demo`: the asymmetric block on a
/// stem and flange, ray-cast, so the stem and the flange hide the marker in some poses) runs end
/// to end: every centre it keeps is on the true tool point (no decoy fit on the flange passes),
/// every scan showing a good part of the marker is kept, and the calibration reaches the
/// simulator's truth on left-out scans.
#[test]
fn cad_template_sessions_run_end_to_end() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(
        tmp.path(),
        30,
        9,
        &["--marker-mesh", "demo", "--cap-points", "8000"],
    );
    let toml = std::fs::read_to_string(session.join("session.toml")).unwrap();
    assert!(
        toml.contains("kind = \"template\"") && toml.contains("marker.stl"),
        "{toml}"
    );
    let out = tmp.path().join("out");
    let stdout = run_ok(&run_args(&session, &out));
    let truth = read_json(&tmp.path().join("truth.json"));
    let m = markers(&out);
    let (mut kept, mut clear) = (0, 0);
    for s in truth["scans"].as_array().unwrap() {
        let id = s["scan"].as_str().unwrap();
        let visible = s["marker_points"].as_u64().unwrap();
        let (status, c) = &m[id];
        if status == "ok" {
            kept += 1;
            let err = centre_error(s, c.unwrap());
            assert!(
                err < 0.1,
                "scan {id}: template centre {err:.4} mm from the truth"
            );
        }
        if visible >= 2500 {
            clear += 1;
            assert_eq!(status, "ok", "scan {id}: {visible} marker points in view");
        }
    }
    assert!(
        clear >= 15 && kept >= 20,
        "{clear} clear views, {kept} kept"
    );
    let ident = read_json(&out.join("identification.json"));
    let cv = &ident["accuracy"];
    assert_eq!(cv["improved"], true, "{stdout}");
    let rms = cv["calibrated_rms"].as_f64().unwrap();
    assert!(rms < 0.05, "cross-validated distance RMS {rms} mm");

    // a broken mesh stops the run with the file and the place in it
    let stl = session.join("marker.stl");
    std::fs::write(
        &stl,
        "solid m\n facet normal 0 0 1\n  outer loop\n   vertex 0 0\n",
    )
    .unwrap();
    let err = run_fails(&run_args(&session, &tmp.path().join("out2")));
    assert!(
        err.contains("marker.stl") && err.contains("line 4") && err.contains("vertex"),
        "{err}"
    );
}

/// Issue 9 (a repeated pose aborted the run): joints rows with the same angles (rescans, an
/// ISO 9283 repeatability series) are data: the run exits 0, reports RP for the group, and the
/// repeats' pairs are not fitted.
#[test]
fn repeated_poses_are_data_not_errors() {
    let tmp = tempfile::tempdir().unwrap();
    // a planned set of configurations with the first one repeated three more times
    let first = simulate(tmp.path(), 16, 21, &[]);
    let text = std::fs::read_to_string(first.join("joints.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let row1 = lines[1].clone();
    let angles = row1.split_once(',').unwrap().1.to_string();
    for k in 0..3 {
        lines.push(format!("r{k},{angles}"));
    }
    let joints = tmp.path().join("repeats.csv");
    std::fs::write(&joints, lines.join("\n") + "\n").unwrap();
    let session = tmp.path().join("with_repeats");
    run_ok(&[
        "simulate",
        "--joints",
        joints.to_str().unwrap(),
        "--seed",
        "22",
        "--cap-points",
        "1500",
        "--out",
        session.to_str().unwrap(),
        "-q",
    ]);
    let out = tmp.path().join("out");
    let stdout = run_ok(&run_args(&session, &out));
    assert!(stdout.contains("calibrated:"), "{stdout}");
    let ident = read_json(&out.join("identification.json"));
    let groups = ident["repeatability"]["groups"].as_array().unwrap();
    assert_eq!(groups.len(), 1, "{groups:?}");
    let scans = groups[0]["scans"].as_array().unwrap();
    assert_eq!(scans.len(), 4);
    let rp = groups[0]["rp"].as_f64().unwrap();
    assert!(rp > 0.0 && rp < 0.5, "RP {rp} mm");
    assert_eq!(ident["accuracy"]["improved"], true);
    // every pair of usable scans is in the table; the 6 repeat pairs carry no weight in the fit
    let n_used = ident["scans"]["used"].as_u64().unwrap() as usize;
    assert_eq!(
        ident["training"]["pairs"].as_u64().unwrap() as usize,
        n_used * (n_used - 1) / 2
    );
}

/// Scans in other formats go through the one reader seam: the same session with every other
/// scan written as `x y z` text (comma separated, with a comment line: `.xyz` and `.TXT`) gives
/// each of those scans the centre of its PLY twin, to 1e-9 mm (each f64's shortest round-trip
/// text reads back as the same point); a scan id given by a PLY and an xyz
/// file is flagged naming both, and a binary file named `.xyz` is unreadable, named as xyz.
#[test]
fn xyz_scans_give_the_centres_of_their_ply_twins() {
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 10, 31, &[]);
    let twin = tmp.path().join("twin");
    copy_dir(&session, &twin);
    let mut converted = Vec::new();
    let files: std::collections::BTreeSet<_> = std::fs::read_dir(twin.join("scans"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    for (k, path) in files.into_iter().enumerate().filter(|(k, _)| k % 2 == 0) {
        let read = registration::read_ply(&path, registration::LengthUnit::Millimetre).unwrap();
        let mut text = String::from("# x y z (mm)\n");
        for p in &read.cloud.points {
            text += &format!("{:?},{:?},{:?}\n", p.x, p.y, p.z);
        }
        std::fs::remove_file(&path).unwrap();
        let ext = if k % 4 == 0 { "xyz" } else { "TXT" };
        std::fs::write(path.with_extension(ext), text).unwrap();
        converted.push(path.file_stem().unwrap().to_str().unwrap().to_string());
    }
    let (a, b) = (tmp.path().join("out_ply"), tmp.path().join("out_twin"));
    run_ok(&run_args(&session, &a));
    run_ok(&run_args(&twin, &b));
    let (ma, mb) = (markers(&a), markers(&b));
    assert_eq!(ma.len(), mb.len());
    assert!(converted.len() >= 5, "{converted:?}");
    for (scan, (status, centre)) in &ma {
        let (twin_status, twin_centre) = &mb[scan];
        assert_eq!(status, twin_status, "{scan}");
        if let (Some(p), Some(q)) = (centre, twin_centre) {
            for k in 0..3 {
                assert!((p[k] - q[k]).abs() < 1e-9, "{scan}: {p:?} vs {q:?}");
            }
        }
    }
    assert!(converted.iter().all(|s| ma[s].1.is_some()));

    // one id, two files; a binary file named .xyz
    std::fs::copy(
        twin.join(format!("scans/{}.xyz", converted[0])),
        twin.join(format!("scans/{}.ply", converted[0])),
    )
    .unwrap();
    let garbage = twin.join(format!("scans/{}.xyz", converted[2]));
    std::fs::write(&garbage, [0xffu8, 0xfe, 0x00, 0x01]).unwrap();
    run_ok(&run_args(&twin, &b));
    let mb = markers(&b);
    let dup = &mb[&converted[0]].0;
    assert!(
        dup.starts_with("duplicate scan id: 2 files")
            && dup.contains(&format!("{}.ply", converted[0]))
            && dup.contains(&format!("{}.xyz", converted[0])),
        "{dup}"
    );
    let bad = &mb[&converted[2]].0;
    assert!(bad.starts_with("unreadable xyz: not a text file"), "{bad}");
}
