//! Issue 9 on real data: the FIGAROH UR10 (23 postures, camera position from a chessboard,
//! mm-level noise) in `../shared/data/real/figaroh-ur10-camera/`. The nominal robot is derived
//! from the published URDF at test time (a minimal reader here: URDF import proper is issue 11),
//! the camera origin is the marker. Skips, saying so, when the shared data are absent.

use std::path::PathBuf;

use calib::calibrate::{calibrate, CalibrateOptions, ScanCentre};
use calib::{Joint, JointKind, Robot};
use nalgebra::{Matrix3, Rotation3, Vector3};

fn data_dir() -> Option<PathBuf> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/real/figaroh-ur10-camera");
    if d.join("calibration.csv").is_file() {
        Some(d)
    } else {
        eprintln!(
            "skipped: {} absent (a clone of the project alone; CI has it)",
            d.display()
        );
        None
    }
}

fn attr(tag: &str, name: &str) -> Option<String> {
    let key = format!("{name}=\"");
    let i = tag.find(&key)? + key.len();
    Some(tag[i..i + tag[i..].find('"')?].to_string())
}

fn triple(s: &str) -> Vector3<f64> {
    let v: Vec<f64> = s.split_whitespace().map(|x| x.parse().unwrap()).collect();
    Vector3::new(v[0], v[1], v[2])
}

/// The chain base_link → tool0 of a URDF at q = 0, as POE joints (mm).
fn robot_from_urdf(text: &str, tool_in_base_mm: Vector3<f64>) -> Robot {
    struct J {
        kind: String,
        parent: String,
        child: String,
        xyz: Vector3<f64>,
        rpy: Vector3<f64>,
        axis: Vector3<f64>,
        name: String,
    }
    let mut joints = Vec::new();
    for block in text.split("<joint ").skip(1) {
        let head = &block[..block.find('>').unwrap()];
        let Some(kind) = attr(head, "type") else {
            continue; // a transmission's joint reference
        };
        let body = &block[..block.find("</joint>").unwrap()];
        let tag = |t: &str| {
            body.find(&format!("<{t} "))
                .map(|i| &body[i..i + body[i..].find('>').unwrap()])
        };
        let origin = tag("origin");
        joints.push(J {
            kind,
            name: attr(head, "name").unwrap(),
            parent: attr(tag("parent").unwrap(), "link").unwrap(),
            child: attr(tag("child").unwrap(), "link").unwrap(),
            xyz: origin.and_then(|o| attr(o, "xyz")).map_or(Vector3::zeros(), |s| triple(&s)),
            rpy: origin.and_then(|o| attr(o, "rpy")).map_or(Vector3::zeros(), |s| triple(&s)),
            axis: tag("axis").and_then(|a| attr(a, "xyz")).map_or(Vector3::x(), |s| triple(&s)),
        });
    }
    let mut link = "base_link".to_string();
    let mut rot = Rotation3::identity();
    let mut pos = Vector3::zeros();
    let mut out = Vec::new();
    while link != "tool0" {
        let j = joints.iter().find(|j| j.parent == link).expect("chain to tool0");
        // URDF: R = Rz(yaw) Ry(pitch) Rx(roll)
        let r = Rotation3::from_euler_angles(j.rpy.x, j.rpy.y, j.rpy.z);
        pos += rot * (j.xyz * 1000.0);
        rot *= r;
        if j.kind == "revolute" || j.kind == "continuous" {
            out.push(Joint {
                name: j.name.clone(),
                kind: JointKind::Revolute,
                axis: (rot * j.axis).normalize(),
                point: pos,
                limits: None,
            });
        }
        link = j.child.clone();
    }
    Robot {
        name: "UR10 (URDF)".into(),
        joints: out,
        tool: tool_in_base_mm,
    }
}

#[test]
fn ur10_calibration_is_never_worse_than_nominal_on_hidden_scans() {
    let Some(dir) = data_dir() else { return };
    let urdf = std::fs::read_to_string(dir.join("ur10_robot.urdf")).unwrap();
    // the camera origin at home, fitted in SOURCE.md (the mount is not recorded)
    let nominal = robot_from_urdf(&urdf, Vector3::new(1216.8, 296.8, -62.5));
    assert_eq!(nominal.dof(), 6);
    let text = std::fs::read_to_string(dir.join("calibration.csv")).unwrap();
    let scans: Vec<ScanCentre> = text
        .lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.trim().parse().unwrap()).collect();
            ScanCentre {
                theta: v[6..12].to_vec(),
                centre: Vector3::new(v[0], v[1], v[2]) * 1000.0,
                covariance: Matrix3::zeros(), // unknown: the noise model estimates it
            }
        })
        .collect();
    assert_eq!(scans.len(), 23);
    let pairs = |idx: &[usize]| -> Vec<(usize, usize)> {
        (0..idx.len())
            .flat_map(|a| (a + 1..idx.len()).map(move |b| (a, b)))
            .collect()
    };
    // the nominal's own distance error over all pairs (SOURCE.md: 3.10 mm RMS)
    let all: Vec<usize> = (0..23).collect();
    let rms_on = |robot: &Robot, idx: &[usize]| {
        let p = pairs(idx);
        let ss: f64 = p
            .iter()
            .map(|&(a, b)| {
                let (a, b) = (&scans[idx[a]], &scans[idx[b]]);
                let m = (b.centre - a.centre).norm();
                let d = (robot.tool_point(&b.theta) - robot.tool_point(&a.theta)).norm();
                (m - d).powi(2)
            })
            .sum();
        (ss / p.len() as f64).sqrt()
    };
    let nominal_all = rms_on(&nominal, &all);
    eprintln!("UR10 nominal distance RMS over all pairs: {nominal_all:.3} mm");
    assert!((2.5..4.0).contains(&nominal_all), "{nominal_all}: the URDF reader is wrong");

    // four splits: a quarter of the scans hidden from everything, the rest calibrated
    for offset in 0..4 {
        let hidden: Vec<usize> = all.iter().copied().filter(|i| i % 4 == offset).collect();
        let seen: Vec<usize> = all.iter().copied().filter(|i| i % 4 != offset).collect();
        let seen_scans: Vec<ScanCentre> = seen.iter().map(|&i| scans[i].clone()).collect();
        let cal = calibrate(
            &nominal,
            &seen_scans,
            &pairs(&seen),
            &CalibrateOptions::default(),
        )
        .unwrap();
        let before = rms_on(&nominal, &hidden);
        let after = rms_on(&cal.robot, &hidden);
        let a = &cal.accuracy;
        eprintln!(
            "split {offset}: hidden-scan RMS nominal {before:.3} → result {after:.3} mm; cv {:.3} → {:.3} (predicted {:.3}), improved {}, τ {:?}, rank {}, s {:.3} mm",
            a.nominal_rms, a.calibrated_rms, a.predicted_rms, a.improved, cal.tau, cal.identification.rank, cal.noise.positioning_sigma
        );
        // never worse than the nominal on scans it did not see (5% for the handful of pairs)
        assert!(after <= before * 1.05, "split {offset}: {after} vs nominal {before}");
        // the noise model's prediction for the best candidate against what it achieved
        let ratio = a.predicted_rms / a.calibrated_rms;
        assert!((1.0 / 1.5..=1.5).contains(&ratio), "split {offset}: predicted ×{ratio:.2}");
        if !a.improved {
            assert_eq!(cal.robot.to_toml_string(), nominal.to_toml_string());
        }
    }
}
