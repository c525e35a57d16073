//! Issue 10, several spheres by radius in scans: a marker plate on the tip carries the tool
//! sphere (r 12.7 mm) and a second sphere (r 25 mm) that robot.toml names as a `[[markers]]`
//! point; session.toml lists it under `[marker] radii`. Every scan shows both; each is found as
//! its own marker, and the identification estimates both points with the joints.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

mod common;

use common::{read_json, run_fails};
use nalgebra::{Matrix4, Point3, Vector3, Vector4};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use registration::{render_marker_scene, MarkerScene};

/// The plate's second sphere, 70 mm from the tool sphere at home (base frame).
const PLATE_OFFSET: [f64; 3] = [0.0, 70.0, -10.0];

fn plate_robot() -> calib::Robot {
    let mut r = calib::presets::youbot();
    r.markers.push(calib::robot::Marker {
        name: "plate".into(),
        point: r.tool + Vector3::from(PLATE_OFFSET),
    });
    r
}

/// A simulated session of the plate robot whose scans also show the plate sphere where the true
/// robot puts it; returns (session, truth.json, true plate centres in the scanner frame by scan).
fn plate_session(
    dir: &std::path::Path,
) -> (
    std::path::PathBuf,
    serde_json::Value,
    Vec<(String, Point3<f64>)>,
) {
    let robot = dir.join("plate.toml");
    std::fs::write(&robot, plate_robot().to_toml_string()).unwrap();
    let session = common::simulate(dir, 24, 31, &["--robot", robot.to_str().unwrap()]);
    let truth = read_json(&dir.join("truth.json"));
    let true_robot =
        calib::Robot::from_toml_str(truth["true_robot_toml"].as_str().unwrap()).unwrap();
    let m = truth["scanner_from_base"].as_array().unwrap();
    let scanner_from_base = Matrix4::from_fn(|r, c| m[r].as_array().unwrap()[c].as_f64().unwrap());
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut plate = Vec::new();
    for s in truth["scans"].as_array().unwrap() {
        let id = s["scan"].as_str().unwrap().to_string();
        let theta: Vec<f64> = s["theta_true"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let p = true_robot.marker_at(&theta, 1);
        let c = scanner_from_base * Vector4::new(p.x, p.y, p.z, 1.0);
        let centre = Point3::new(c.x, c.y, c.z);
        let scene = MarkerScene {
            center: centre,
            radius: 25.0,
            scanner_origin: Point3::origin(),
            cap_points: 3000,
            max_incidence_deg: 75.0,
            noise_sigma: 0.02,
            stem: None,
            background: None,
            stray_points: 0,
            stray_half_size: 0.0,
        };
        let path = session.join(format!("scans/{id}.ply"));
        common::rewrite_ply(&path, &path, |mut points| {
            points.extend(render_marker_scene(&scene, &mut rng));
            points
        });
        plate.push((id, centre));
    }
    (session, truth, plate)
}

#[test]
fn a_marker_plate_s_spheres_are_each_their_own_marker() {
    let tmp = tempfile::tempdir().unwrap();
    let (session, truth, plate) = plate_session(tmp.path());
    let toml_path = session.join("session.toml");
    let text = std::fs::read_to_string(&toml_path).unwrap();
    let with_radii = text.replace(
        "radius = 12.7\n",
        "radius = 12.7\nradii = { plate = 25.0 }\n",
    );
    assert_ne!(
        text, with_radii,
        "the simulator's session.toml has `radius = 12.7`"
    );

    // errors name the field: an unknown marker, and radii too alike for the detector to tell
    let fails_with = |radii: &str| {
        std::fs::write(&toml_path, with_radii.replace("plate = 25.0", radii)).unwrap();
        run_fails(&[
            "run",
            session.to_str().unwrap(),
            "--out",
            tmp.path().join("x").to_str().unwrap(),
        ])
    };
    let e = fails_with("plat = 25.0");
    assert!(
        e.contains("marker.radii.plat: not a robot.toml [[markers]] name (they are: plate)"),
        "{e}"
    );
    let e = fails_with("plate = 15.0");
    assert!(
        e.contains(
            "marker.radii.plate: the spheres of tool (12.7 mm) and plate (15 mm) are too alike"
        ),
        "{e}"
    );

    std::fs::write(&toml_path, &with_radii).unwrap();
    let out = tmp.path().join("out");
    common::run_quiet(&session, &out);
    let scan = common::str_column(&out.join("markers.parquet"), "scan");
    let marker = common::str_column(&out.join("markers.parquet"), "marker");
    let status = common::str_column(&out.join("markers.parquet"), "status");
    let df_path = out.join("markers.parquet");
    let xyz: Vec<Vec<Option<f64>>> = ["x", "y", "z"]
        .iter()
        .map(|c| common::f64_column(&df_path, c))
        .collect();
    let mut found = std::collections::BTreeMap::new();
    for i in 0..scan.len() {
        assert_eq!(
            status[i].as_deref(),
            Some("ok"),
            "{:?} {:?}",
            scan[i],
            marker[i]
        );
        let c = Point3::new(xyz[0][i].unwrap(), xyz[1][i].unwrap(), xyz[2][i].unwrap());
        found.insert((scan[i].clone().unwrap(), marker[i].clone().unwrap()), c);
    }
    // both markers of every scan, each within 0.05 mm of its true centre
    for (s, (id, p)) in truth["scans"].as_array().unwrap().iter().zip(&plate) {
        let tool = found[&(id.clone(), "tool".to_string())];
        assert!((tool - common::true_centre(s)).norm() < 0.05, "{id} tool");
        let e = (found[&(id.clone(), "plate".to_string())] - p).norm();
        assert!(e < 0.05, "{id} plate: {e} mm");
    }
    assert_eq!(found.len(), 2 * plate.len());
    // the identification has both points; its plate point reproduces the true plate distances
    let ident = read_json(&out.join("identification.json"));
    assert_eq!(ident["accuracy"]["improved"], true, "{}", ident["accuracy"]);
    let calibrated = calib::Robot::from_toml_str(
        &std::fs::read_to_string(out.join("calibrated_robot.toml")).unwrap(),
    )
    .unwrap();
    assert_eq!(calibrated.marker_names(), vec!["tool", "plate"]);
    let true_robot =
        calib::Robot::from_toml_str(truth["true_robot_toml"].as_str().unwrap()).unwrap();
    let nominal = plate_robot();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let configs: Vec<Vec<f64>> = (0..20)
        .map(|_| calib::synthetic::random_config(&mut rng, &nominal))
        .collect();
    let rms = |r: &calib::Robot| {
        let mut ss = 0.0;
        let mut n = 0;
        for a in 0..configs.len() {
            for b in a + 1..configs.len() {
                let d = |x: &calib::Robot| {
                    (x.marker_at(&configs[b], 1) - x.marker_at(&configs[a], 1)).norm()
                };
                ss += (d(r) - d(&true_robot)).powi(2);
                n += 1;
            }
        }
        (ss / n as f64).sqrt()
    };
    let (nom, cal) = (rms(&nominal), rms(&calibrated));
    eprintln!("plate marker, held-out distance RMS: nominal {nom:.4} mm, calibrated {cal:.4} mm");
    assert!(cal < nom / 10.0, "{cal} vs {nom}");
}
