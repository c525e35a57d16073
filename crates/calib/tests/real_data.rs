//! Issue 9 on real data in `../shared/data/real/` (skipped, saying so, when absent): the FIGAROH
//! UR10 (23 postures, camera position from a chessboard) and TALOS (torso + left arm, 9 joints,
//! 56 postures under motion capture). Nominal robots from their URDFs (`calib::urdf`), markers
//! where SOURCE.md fitted them. A quarter of the scans is hidden from everything in each split;
//! the result must never be worse than the nominal on them, and the noise model's prediction
//! must be within 1.5× of the cross-validated RMS it predicts.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use std::path::PathBuf;

use calib::calibrate::{calibrate, CalibrateOptions, ScanCentre};
use calib::urdf::from_urdf_str;
use calib::Robot;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

fn data_dir(name: &str) -> Option<PathBuf> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/real")
        .join(name);
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!(
            "skipped: {} absent (a clone of the project alone; CI has it)",
            d.display()
        );
        None
    }
}

fn csv(path: &std::path::Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header = lines
        .next()
        .unwrap()
        .split(',')
        .map(|s| s.trim().to_string())
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(|x| x.trim().parse().unwrap()).collect())
        .collect();
    (header, rows)
}

fn all_pairs(n: usize) -> Vec<(usize, usize)> {
    (0..n)
        .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
        .collect()
}

fn rms_on(robot: &Robot, scans: &[ScanCentre]) -> f64 {
    let p = all_pairs(scans.len());
    let ss: f64 = p
        .iter()
        .map(|&(a, b)| {
            let (a, b) = (&scans[a], &scans[b]);
            let m = (b.centre - a.centre).norm();
            let d = (robot.tool_point(&b.theta) - robot.tool_point(&a.theta)).norm();
            (m - d).powi(2)
        })
        .sum();
    (ss / p.len() as f64).sqrt()
}

/// Four splits, each hiding every 4th scan (offset 0..4) from the calibration. Over the four,
/// the self-report (the calibrated model's cross-validated RMS when it is taken, else the
/// nominal's) is within 1.5× of what the hidden scans show (issue 44): pooled, since a split
/// hides as few as 6 scans (15 pairs), whose RMS alone scatters by more than that.
fn hidden_scan_check(name: &str, nominal: &Robot, scans: &[ScanCentre]) {
    let (mut reported_ss, mut hidden_ss) = (0.0, 0.0);
    for offset in 0..4 {
        let hidden: Vec<ScanCentre> = scans.iter().skip(offset).step_by(4).cloned().collect();
        let seen: Vec<ScanCentre> = scans
            .iter()
            .enumerate()
            .filter(|(i, _)| i % 4 != offset)
            .map(|(_, s)| s.clone())
            .collect();
        let cal = calibrate(
            nominal,
            &seen,
            &all_pairs(seen.len()),
            &CalibrateOptions::default(),
        )
        .unwrap();
        let before = rms_on(nominal, &hidden);
        let after = rms_on(&cal.robot, &hidden);
        let a = &cal.accuracy;
        eprintln!(
            "{name} split {offset}: hidden-scan RMS nominal {before:.3} → result {after:.3} mm; cv {:.3} → {:.3} (predicted {:.3}), improved {}, τ {:?}, rank {}, s {:.3} mm (dof {:.0})",
            a.nominal_rms, a.calibrated_rms, a.predicted_rms, a.improved, cal.tau,
            cal.identification.rank, cal.noise.positioning_sigma, cal.noise.dof
        );
        // never worse than the nominal on scans it did not see (5% for the few hidden pairs)
        assert!(
            after <= before * 1.05,
            "{name} split {offset}: {after} vs nominal {before}"
        );
        let ratio = a.predicted_rms / a.calibrated_rms;
        assert!(
            (1.0 / 1.5..=1.5).contains(&ratio),
            "{name} split {offset}: predicted ×{ratio:.2}"
        );
        if !a.improved {
            assert_eq!(cal.robot.to_toml_string(), nominal.to_toml_string());
        }
        assert_eq!(
            a.status,
            calib::calibrate::Status::Ok,
            "{name} split {offset}: {a:?}"
        );
        let reported = if a.improved {
            a.calibrated_rms
        } else {
            a.nominal_rms
        };
        reported_ss += reported * reported;
        hidden_ss += after * after;
    }
    let q = (reported_ss / hidden_ss).sqrt();
    eprintln!(
        "{name}: the self-report is {q:.2}× what the hidden scans show, over the four splits"
    );
    assert!(
        (1.0 / 1.5..=1.5).contains(&q),
        "{name}: the self-report is {q:.2}× the hidden scans'"
    );
}

#[test]
fn ur10_calibration_is_never_worse_than_nominal_on_hidden_scans() {
    let Some(dir) = data_dir("figaroh-ur10-camera") else {
        return;
    };
    let urdf = std::fs::read_to_string(dir.join("ur10_robot.urdf")).unwrap();
    // the camera origin in tool0 as SOURCE.md fitted it (the mount is not recorded)
    let nominal = from_urdf_str(
        &urdf,
        "base_link",
        "tool0",
        Vector3::new(-32.5, -123.4, 6.1),
    )
    .unwrap()
    .robot;
    let (header, rows) = csv(&dir.join("calibration.csv"));
    let col = |n: &str| header.iter().position(|h| h == n).unwrap();
    let joints: Vec<usize> = nominal.joint_names().iter().map(|n| col(n)).collect();
    let scans: Vec<ScanCentre> = rows
        .iter()
        .map(|v| ScanCentre {
            theta: joints.iter().map(|&c| v[c]).collect(),
            centre: Vector3::new(v[col("x1")], v[col("y1")], v[col("z1")]) * 1000.0,
            covariance: Matrix3::zeros(), // unknown: the noise model estimates it
            frame: 0,
            marker: 0,
        })
        .collect();
    assert_eq!(scans.len(), 23);
    let nominal_all = rms_on(&nominal, &scans);
    eprintln!("UR10 nominal distance RMS over all pairs: {nominal_all:.3} mm (SOURCE.md: 3.10)");
    assert!((nominal_all - 3.10).abs() < 0.1, "{nominal_all}");
    hidden_scan_check("UR10", &nominal, &scans);
}

#[test]
fn talos_calibration_is_never_worse_than_nominal_on_hidden_scans() {
    let Some(dir) = data_dir("figaroh-talos-mocap") else {
        return;
    };
    let urdf = std::fs::read_to_string(dir.join("talos_full_v2.urdf")).unwrap();
    let nominal = from_urdf_str(
        &urdf,
        "base_link",
        "arm_left_7_link",
        Vector3::new(-60.0, 2.0, -71.6),
    )
    .unwrap()
    .robot;
    let (header, rows) = csv(&dir.join("qualisys_2022-03-15-1354_left_static_postures.csv"));
    let col = |n: &str| {
        header
            .iter()
            .position(|h| h == n)
            .unwrap_or_else(|| panic!("{n}"))
    };
    let joints: Vec<usize> = nominal.joint_names().iter().map(|n| col(n)).collect();
    // the end effector in the waist body (fixed to base_link): R_waistᵀ (p_ee − p_waist)
    let scans: Vec<ScanCentre> = rows
        .iter()
        .map(|v| {
            let p = |b: &str| {
                Vector3::new(
                    v[col(&format!("{b}_x"))],
                    v[col(&format!("{b}_y"))],
                    v[col(&format!("{b}_z"))],
                )
            };
            let q = UnitQuaternion::from_quaternion(Quaternion::new(
                v[col("waist_qw")],
                v[col("waist_qx")],
                v[col("waist_qy")],
                v[col("waist_qz")],
            ));
            ScanCentre {
                theta: joints.iter().map(|&c| v[c]).collect(),
                centre: q.inverse() * (p("endeffector") - p("waist")) * 1000.0,
                covariance: Matrix3::zeros(),
                frame: 0,
                marker: 0,
            }
        })
        .collect();
    assert_eq!(scans.len(), 56);
    let nominal_all = rms_on(&nominal, &scans);
    eprintln!("TALOS nominal distance RMS over all pairs: {nominal_all:.3} mm (SOURCE.md: 8.20)");
    assert!((nominal_all - 8.20).abs() < 0.3, "{nominal_all}");
    hidden_scan_check("TALOS", &nominal, &scans);
}
