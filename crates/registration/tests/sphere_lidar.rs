//! Issue 16 done-when on real data: the 16 whole-scene 16-beam LiDAR scans of SphereCalib
//! (../shared/data/real/spherecalib-lidar, `x y z` text in metres, sphere r ≈ 0.3 m). The sphere
//! must be found in at least 12 of 16 with the free radius within ±5% of 300 mm and a residual
//! near the scanner's noise (SOURCE.md: 8–10 mm radial RMS on the clean scans). What the rest do
//! is in docs/benchmarks.md.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use std::path::PathBuf;

use registration::{fit_sphere_marker, read_xyz, LengthUnit, SphereOptions};

fn data_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/real/spherecalib-lidar/examples")
}

fn scans() -> Vec<PathBuf> {
    let mut out = Vec::new();
    for ex in ["example2", "example3"] {
        let dir = data_dir().join(ex).join("data3D");
        for e in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "xyz") {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

#[test]
fn sphere_found_in_at_least_12_of_16_lidar_scans() {
    if !data_dir().is_dir() {
        eprintln!("skipped: {} absent", data_dir().display());
        return;
    }
    let files = scans();
    assert_eq!(files.len(), 16, "{files:?}");
    let mut good = 0;
    for f in &files {
        let read = read_xyz(f, LengthUnit::Metre).unwrap();
        assert!(read.cloud.points.len() > 4000);
        let name = format!(
            "{}/{}",
            f.parent()
                .unwrap()
                .parent()
                .unwrap()
                .file_name()
                .unwrap()
                .to_string_lossy(),
            f.file_name().unwrap().to_string_lossy()
        );
        match fit_sphere_marker(&read.cloud.points, &SphereOptions::new(300.0)) {
            Ok(fit) => {
                let fr = fit.free_radius.unwrap();
                let range = fit.center.coords.norm();
                eprintln!(
                    "{name}: centre at {:.0} mm range, {} inliers, RMS {:.1} mm, noise {:.1} mm \
                     (surfaces {:.1} mm), free radius {fr:.1} ± {:.1} mm{}",
                    range,
                    fit.inliers,
                    fit.rms,
                    fit.noise,
                    fit.surface_noise.unwrap_or(f64::NAN),
                    fit.free_radius_sigma.unwrap_or(f64::NAN),
                    if fit.radius_mismatch {
                        " (flagged)"
                    } else {
                        ""
                    }
                );
                // the sphere stands 1.5–3.5 m from the sensor (SOURCE.md)
                assert!((1500.0..3500.0).contains(&range), "{name}: range {range}");
                // radial RMS near the scanner's noise (SOURCE.md: 8–10 mm on clean scans)
                assert!(fit.rms > 4.0 && fit.rms < 15.0, "{name}: RMS {}", fit.rms);
                if (fr - 300.0).abs() <= 15.0 {
                    good += 1;
                }
            }
            Err(e) => eprintln!("{name}: {e}"),
        }
    }
    eprintln!("{good} of 16 with the free radius within ±5% of 300 mm");
    assert!(good >= 12, "{good} of 16");
}
