//! Issue 16 end to end: a simulated session whose scans are turned into whole-cell scans (the
//! marker 2% of the points among plane patches, boxes and cylinders) still gives every centre,
//! with the measured noise in markers.parquet; the session's `[marker]` hints are read and
//! checked. Issue 26: a session whose background is cleaner than its markers loses none.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
mod common;

use std::path::Path;

use common::*;
use nalgebra::Point3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use registration::{
    read_ply, render_cell_clutter, write_ply_binary, CellClutter, LengthUnit, PlyScalar,
};

/// Adds cell clutter to every scan so that the marker's cap (`cap` points) is `support` of it.
fn bury_in_clutter(session: &Path, truth: &serde_json::Value, cap: usize, support: f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for s in truth["scans"].as_array().unwrap() {
        let id = s["scan"].as_str().unwrap();
        let path = session.join("scans").join(format!("{id}.ply"));
        if !path.exists() {
            continue;
        }
        let mut pts = read_ply(&path, LengthUnit::Millimetre)
            .unwrap()
            .cloud
            .points;
        let center = common::true_centre(s);
        let total = (cap as f64 / support) as usize;
        let n = total.saturating_sub(pts.len());
        let r = 12.7;
        let density =
            cap as f64 / (std::f64::consts::TAU * r * r * (1.0 - 75f64.to_radians().cos()));
        let h = (n as f64 / density / 8.5).sqrt();
        pts.extend(render_cell_clutter(
            &CellClutter {
                scanner_origin: Point3::origin(),
                center: center + center.coords.normalize() * h * 0.8,
                half_size: h,
                points: n,
                noise_sigma: 0.02,
                planes: 4,
                boxes: 3,
                cylinders: 3,
                occluders: vec![(center, r)],
                clearance: 0.3 * r,
            },
            &mut rng,
        ));
        let mut f = std::fs::File::create(&path).unwrap();
        write_ply_binary(&mut f, &pts, None, PlyScalar::F32).unwrap();
    }
}

#[test]
fn two_percent_support_session_finds_every_marker() {
    let dir = tempfile::tempdir().unwrap();
    let session = simulate(dir.path(), 12, 21, &["--cap-points", "2000"]);
    let truth = read_json(&dir.path().join("truth.json"));
    bury_in_clutter(&session, &truth, 2000, 0.02);
    let out = dir.path().join("out");
    common::run_quiet(&session, &out);
    let markers = markers(&out);
    let mut checked = 0;
    for s in truth["scans"].as_array().unwrap() {
        let id = s["scan"].as_str().unwrap();
        if !s["defect"].is_null() {
            continue;
        }
        let (status, centre) = &markers[id];
        assert_eq!(status, "ok", "scan {id} among clutter not found");
        let err = centre_error(s, centre.unwrap());
        assert!(err < 0.02, "scan {id}: centre {err:.4} mm from the truth");
        checked += 1;
    }
    assert!(checked >= 9, "{checked}");
    // the noise column: the simulator's 0.02 mm along the line of sight
    use polars::prelude::*;
    let df = ParquetReader::new(std::fs::File::open(out.join("markers.parquet")).unwrap())
        .finish()
        .unwrap();
    let noise = df.column("noise").unwrap().f64().unwrap().clone();
    let status = df.column("status").unwrap().str().unwrap().clone();
    for i in 0..df.height() {
        if status.get(i) == Some("ok") {
            let v = noise.get(i).unwrap();
            assert!((v - 0.02).abs() < 0.006, "row {i}: noise {v}");
        }
    }
    assert!(df.column("free_radius_sigma").is_ok() && df.column("radius_flag").is_ok());
}

#[test]
fn marker_hints_are_used_and_checked() {
    let dir = tempfile::tempdir().unwrap();
    let session = simulate(dir.path(), 12, 22, &["--cap-points", "1500"]);
    let toml_path = session.join("session.toml");
    let base = std::fs::read_to_string(&toml_path).unwrap();
    let with = |extra: &str| base.replace("[marker]\n", &format!("[marker]\n{extra}\n"));
    let out = dir.path().join("out");
    // a generous window and box: every clean marker found again (hints enter the cache key)
    std::fs::write(
        &toml_path,
        with("range = [100, 2000]\ncrop_min = [-1000, -1000, 0]\ncrop_max = [1000, 1000, 2000]\nmin_support = 50"),
    )
    .unwrap();
    common::run_quiet(&session, &out);
    let m = markers(&out);
    assert!(m.values().filter(|(s, _)| s == "ok").count() >= 9, "{m:?}");
    // bad hints: an error naming the file and the key
    for (bad, key) in [
        (
            "crop_min = [0, 0, 10]\ncrop_max = [1, 1, 5]",
            "marker.crop_max",
        ),
        ("crop_min = [0, 0, 0]", "marker.crop_max"),
        ("range = [500, 100]", "marker.range"),
        ("min_support = 0", "marker.min_support"),
    ] {
        std::fs::write(&toml_path, with(bad)).unwrap();
        let o = bin()
            .args([
                "run",
                session.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
                "-q",
            ])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{bad}: accepted");
        assert!(
            err.contains("session.toml") && err.contains(key),
            "{bad}: {err}"
        );
    }
}

/// Issue 26, as a new user met it: a session whose background (stem, flange, wall) has no noise,
/// as a smoothed export has, while the markers keep 0.05 mm along the line of sight. Markers were
/// flagged ("noise around the sphere … is 2817× the scan's surface noise 0.000 mm": 6 of these
/// 30, all 30 in the session); now each is found, near its true centre, with no
/// `noise_mm` given, and the calibration converges.
#[test]
fn a_background_cleaner_than_the_markers_loses_no_scan() {
    use rand_distr::{Distribution, Normal};
    let dir = tempfile::tempdir().unwrap();
    let session = simulate(
        dir.path(),
        30,
        26,
        &["--noise", "0", "--cap-points", "8000"],
    );
    let truth = read_json(&dir.path().join("truth.json"));
    let mut rng = ChaCha8Rng::seed_from_u64(26);
    let noise = Normal::new(0.0, 0.05).unwrap();
    let r = 12.7;
    for s in truth["scans"].as_array().unwrap() {
        let path = session.join(format!("scans/{}.ply", s["scan"].as_str().unwrap()));
        let centre = common::true_centre(s);
        common::rewrite_ply(&path, &path, |points| {
            points
                .into_iter()
                .map(|p| {
                    // (the scanner at the origin of the scans' frame)
                    if (p - centre).norm() < r + 1.0 {
                        p + p.coords.normalize() * noise.sample(&mut rng)
                    } else {
                        p
                    }
                })
                .collect()
        });
    }
    let out = dir.path().join("out");
    common::run_quiet(&session, &out);
    let markers = markers(&out);
    for s in truth["scans"].as_array().unwrap() {
        let id = s["scan"].as_str().unwrap();
        let (status, centre) = &markers[id];
        assert_eq!(status, "ok", "scan {id} on a clean background");
        let err = centre_error(s, centre.unwrap());
        assert!(err < 0.03, "scan {id}: centre {err:.4} mm from the truth");
    }
    let id = read_json(&out.join("identification.json"));
    assert_eq!(id["converged"], true, "{id}");
}
