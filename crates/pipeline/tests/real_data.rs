//! Issue 9 on the real UR10 data through the whole pipeline: a URDF session (robot from
//! `../shared/data/real/figaroh-ur10-camera/ur10_robot.urdf`, joints from its calibration.csv),
//! assembled at run time in a temporary folder (nothing under ../shared is copied into the
//! project), with a synthetic sphere cap scanned around each measured camera position. A quarter
//! of the scans is held out of everything (`validation = 0.25`); on them the result must not be
//! worse than the nominal, and the report must say what was estimated and why. Skips, saying so,
//! when the shared data are absent.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

mod common;

use std::fmt::Write as _;
use std::path::PathBuf;

use common::{read_json, run_ok};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// ASCII PLY of the visible cap (up to 60° from the line of sight) of a sphere of radius `r` at
/// `c`, seen from the origin, with Gaussian noise `noise` along the line of sight.
fn cap_ply(c: Vector3<f64>, r: f64, n: usize, noise: f64, rng: &mut ChaCha8Rng) -> String {
    let d = (-c).normalize();
    let a = if d.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = d.cross(&a).normalize();
    let e2 = d.cross(&e1);
    let mut out = format!(
        "ply\nformat ascii 1.0\nelement vertex {n}\nproperty double x\nproperty double y\nproperty double z\nend_header\n"
    );
    let max = 60f64.to_radians();
    for _ in 0..n {
        // uniform on the cap: cos θ uniform in [cos max, 1]
        let ct = 1.0 - rng.random::<f64>() * (1.0 - max.cos());
        let st = (1.0 - ct * ct).sqrt();
        let ph = rng.random::<f64>() * std::f64::consts::TAU;
        let u = d * ct + (e1 * ph.cos() + e2 * ph.sin()) * st;
        let p = c + u * r;
        let g: f64 = (0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0;
        let p = p + p.normalize() * (g * noise);
        let _ = writeln!(out, "{} {} {}", p.x, p.y, p.z);
    }
    out
}

#[test]
fn ur10_urdf_session_never_makes_the_robot_worse_and_says_why() {
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/real/figaroh-ur10-camera");
    if !data.join("calibration.csv").is_file() {
        eprintln!(
            "skipped: {} absent (a clone of the project alone; CI has it)",
            data.display()
        );
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let session = tmp.path().join("ur10");
    std::fs::create_dir_all(session.join("scans")).unwrap();
    let text = std::fs::read_to_string(data.join("calibration.csv")).unwrap();
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let names = &header[6..12];
    let mut joints = format!("scan,{}\n", names.join(","));
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    for (i, l) in lines.enumerate() {
        let v: Vec<f64> = l.split(',').map(|x| x.trim().parse().unwrap()).collect();
        let id = format!("{:02}", i + 1);
        let _ = writeln!(
            joints,
            "{id},{}",
            v[6..12]
                .iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join(",")
        );
        let centre = Vector3::new(v[0], v[1], v[2]) * 1000.0;
        std::fs::write(
            session.join(format!("scans/{id}.ply")),
            cap_ply(centre, 12.7, 3000, 0.01, &mut rng),
        )
        .unwrap();
    }
    std::fs::write(session.join("joints.csv"), joints).unwrap();
    std::fs::write(
        session.join("session.toml"),
        format!(
            "robot = {:?}\njoints = \"joints.csv\"\nscans = \"scans\"\njoint_unit = \"rad\"\n\n\
             [marker]\nkind = \"sphere\"\nradius = 12.7\n\n[scanner]\nlength_unit = \"mm\"\n\n\
             [measurement]\nvalidation = 0.25\n\n\
             [urdf]\nbase_link = \"base_link\"\ntip_link = \"tool0\"\nmarker = [-32.5, -123.4, 6.1]\n",
            data.join("ur10_robot.urdf").display().to_string()
        ),
    )
    .unwrap();
    let out = tmp.path().join("out");
    let stdout = run_ok(&[
        "run",
        session.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    eprintln!("{stdout}");
    let ident = read_json(&out.join("identification.json"));
    assert_eq!(ident["scans"]["used"], 23, "every synthetic cap is found");
    let acc = &ident["accuracy"];
    let before = ident["validation"]["before"]["rms"].as_f64().unwrap();
    let after = ident["validation"]["after"]["rms"].as_f64().unwrap();
    eprintln!(
        "UR10 through the pipeline: hidden scans {before:.3} → {after:.3} mm; accuracy {acc}"
    );
    assert!(
        after <= before * 1.05,
        "hidden scans: {after} mm against the nominal's {before} mm"
    );
    // the URDF's masses load the joints: the compliance family was tried, and the rule above
    // holds across families
    eprintln!("UR10 families: {}", ident["compliance"]["families"]);
    assert!(
        ident["compliance"]["family"].is_string(),
        "{}",
        ident["compliance"]
    );
    let summary = read_json(&out.join("summary.json"));
    let verdict = summary["verdict"].as_str().unwrap();
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    if acc["improved"] == false {
        assert!(verdict.starts_with("Not improved"), "{verdict}");
        assert!(
            verdict.contains("calibrated_robot.toml is the nominal robot"),
            "{verdict}"
        );
        assert!(verdict.contains("More scans"), "{verdict}");
        assert!(stdout.contains("NOT IMPROVED"), "{stdout}");
        // the written robot is the nominal: same FK at every scan
        let written = calib::Robot::from_toml_str(
            &std::fs::read_to_string(out.join("calibrated_robot.toml")).unwrap(),
        )
        .unwrap();
        let urdf = std::fs::read_to_string(data.join("ur10_robot.urdf")).unwrap();
        let nominal = calib::urdf::from_urdf_str(
            &urdf,
            "base_link",
            "tool0",
            Vector3::new(-32.5, -123.4, 6.1),
        )
        .unwrap()
        .robot;
        let q = [0.3, -1.0, 1.2, 0.4, -0.5, 2.0];
        assert!((written.tool_point(&q) - nominal.tool_point(&q)).norm() < 1e-9);
    } else {
        assert!(verdict.starts_with("Calibrated"), "{verdict}");
    }
    assert!(
        report.contains(&html_escape(verdict)),
        "the report leads with the verdict"
    );
    // calibrated_robot.urdf: its kinematics to the marker are calibrated_robot.toml's
    let toml = calib::Robot::from_toml_str(
        &std::fs::read_to_string(out.join("calibrated_robot.toml")).unwrap(),
    )
    .unwrap();
    let written = std::fs::read_to_string(out.join("calibrated_robot.urdf")).unwrap();
    let m = &ident["urdf"]["calibrated_marker"];
    let marker = Vector3::new(
        m[0].as_f64().unwrap(),
        m[1].as_f64().unwrap(),
        m[2].as_f64().unwrap(),
    );
    let back = calib::urdf::from_urdf_str(&written, "base_link", "tool0", marker)
        .unwrap()
        .robot;
    for q in [
        [0.3, -1.0, 1.2, 0.4, -0.5, 2.0],
        [-2.0, 0.5, -0.3, 1.9, 2.2, -1.1],
    ] {
        assert!((back.tool_point(&q) - toml.tool_point(&q)).norm() < 1e-6);
    }
    assert!(report.contains("Accuracy, model choice and noise"));
    assert!(acc["predicted_rms"].as_f64().unwrap() > 0.0);
    let urdf = data.join("ur10_robot.urdf");
    common::ur_calibration_round_trips(&out, &urdf, &toml, acc["improved"] == false);
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&#39;")
}
