//! Issues 10 and 16: a reference sphere of the marker's own radius fixed in the cell, in view in
//! every scan. Where it is as well seen as the marker the detector alone cannot tell them apart
//! (a tie), and where it is better seen it ranks it first; across the session the run keeps the
//! sphere that moves as the nominal robot says.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

mod common;

use common::{centre_error, read_json, str_column};
use nalgebra::Point3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use registration::{render_marker_scene, MarkerScene};

#[test]
fn a_static_sphere_of_the_marker_radius_is_never_taken_for_the_marker() {
    let tmp = tempfile::tempdir().unwrap();
    let session = common::simulate(tmp.path(), 16, 4, &[]);
    let truth = read_json(&tmp.path().join("truth.json"));
    let scans = truth["scans"].as_array().unwrap();
    // the static sphere: beside the marker's working volume, as far from the scanner
    let centres: Vec<Point3<f64>> = scans.iter().map(common::true_centre).collect();
    let mean = centres
        .iter()
        .fold(nalgebra::Vector3::zeros(), |a, c| a + c.coords)
        / centres.len() as f64;
    let reach = centres
        .iter()
        .map(|c| (c.coords - mean).norm())
        .fold(0.0, f64::max);
    let fixed = Point3::from(mean + nalgebra::Vector3::new(reach + 60.0, 0.0, 0.0));
    let mut rng = ChaCha8Rng::seed_from_u64(44);
    for (k, s) in scans.iter().enumerate() {
        let id = s["scan"].as_str().unwrap();
        let path = session.join(format!("scans/{id}.ply"));
        // as many points as the marker's cap (a tie) in even scans, twice as many in odd ones
        let scene = MarkerScene {
            center: fixed,
            radius: 12.7,
            scanner_origin: Point3::origin(),
            cap_points: if k % 2 == 0 { 1500 } else { 3000 },
            max_incidence_deg: 75.0,
            noise_sigma: 0.02,
            stem: None,
            background: None,
            stray_points: 0,
            stray_half_size: 0.0,
        };
        common::rewrite_ply(&path, &path, |mut points| {
            points.extend(render_marker_scene(&scene, &mut rng));
            points
        });
    }
    let out = tmp.path().join("out");
    common::run_quiet(&session, &out);
    let status = str_column(&out.join("markers.parquet"), "status");
    let choice = str_column(&out.join("markers.parquet"), "choice");
    let markers = common::markers(&out);
    for s in scans {
        let id = s["scan"].as_str().unwrap();
        let (st, c) = &markers[id];
        assert_eq!(st, "ok", "{id}");
        let e = centre_error(s, c.unwrap());
        assert!(e < 0.05, "{id}: {e} mm from the true marker");
    }
    assert!(status.iter().all(|s| s.as_deref() == Some("ok")));
    let chosen = choice
        .iter()
        .filter(|c| {
            c.as_deref()
                .is_some_and(|c| c.contains("moves as the nominal robot says"))
        })
        .count();
    assert_eq!(
        chosen, 16,
        "every scan had two spheres and says why it took this one: {choice:?}"
    );
    let ident = read_json(&out.join("identification.json"));
    assert!(
        ident["accuracy"]["improved"] == true,
        "{}",
        ident["accuracy"]
    );
}
