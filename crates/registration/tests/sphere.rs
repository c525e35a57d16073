#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
use nalgebra::{Matrix3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use registration::{
    fit_sphere_marker, render_marker_scene, render_marker_scene_labelled, Background, MarkerScene,
    PointSource, SphereError, SphereOptions, Stem,
};

const R: f64 = 12.7;

/// A scene with `cap` cap points and `clutter_fraction` of all points elsewhere: stem (20% of
/// the clutter), background plane behind the marker (60%), strays (20%).
fn scene(
    center: Point3<f64>,
    cap: usize,
    cap_deg: f64,
    sigma: f64,
    clutter_fraction: f64,
    stem_dir: Vector3<f64>,
) -> MarkerScene {
    let clutter = (cap as f64 * clutter_fraction / (1.0 - clutter_fraction)).round() as usize;
    let sight = center.coords.normalize();
    MarkerScene {
        center,
        radius: R,
        scanner_origin: Point3::origin(),
        cap_points: cap,
        max_incidence_deg: cap_deg,
        noise_sigma: sigma,
        stem: Some(Stem {
            direction: stem_dir.normalize(),
            length: 50.0,
            radius: 4.0,
            points: clutter / 5,
        }),
        background: Some(Background {
            point: center + sight * 80.0,
            normal: -sight,
            half_size: 70.0,
            points: clutter * 3 / 5,
        }),
        stray_points: clutter - clutter / 5 - clutter * 3 / 5,
        stray_half_size: 40.0,
    }
}

fn random_center(rng: &mut ChaCha8Rng) -> Point3<f64> {
    Point3::new(
        rng.random_range(-80.0..80.0),
        rng.random_range(-80.0..80.0),
        rng.random_range(350.0..600.0),
    )
}

fn random_dir(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        if v.norm() > 0.2 && v.norm() < 1.0 {
            return v.normalize();
        }
    }
}

/// Reference estimator, written here independently: Gauss–Newton on |p − c| − r with the
/// radius known, on the clean cap points only, from the true centre.
fn reference_fit(pts: &[Point3<f64>], r: f64, start: Point3<f64>) -> Point3<f64> {
    let mut c = start;
    for _ in 0..30 {
        let mut a = Matrix3::zeros();
        let mut b = Vector3::zeros();
        for p in pts {
            let d = p - c;
            let n = d.norm();
            let u = d / n;
            a += u * u.transpose();
            b += u * (n - r);
        }
        let step = a.lu().solve(&b).unwrap();
        c += step;
        if step.norm() < 1e-13 {
            break;
        }
    }
    c
}

fn opts(seed: u64) -> SphereOptions {
    let mut o = SphereOptions::new(R);
    o.seed = seed;
    o
}

#[test]
fn finds_the_sphere_at_30_percent_with_stem_plane_and_strays() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for trial in 0..12 {
        let c = random_center(&mut rng);
        let dir = random_dir(&mut rng);
        let sc = scene(c, 3000, 70.0, 0.02, 0.7, dir);
        let pts = render_marker_scene(&sc, &mut rng);
        let fit = fit_sphere_marker(&pts, &opts(trial)).unwrap_or_else(|e| panic!("{trial}: {e}"));
        let err = (fit.center - c).norm();
        assert!(err < 0.01, "trial {trial}: centre error {err} mm");
        assert!(
            fit.inliers > 2500 && fit.inliers <= 3000 + 200,
            "{}",
            fit.inliers
        );
        assert_eq!(fit.points_total, pts.len());
        assert!((fit.rms - 0.02).abs() < 0.01, "rms {}", fit.rms);
        assert!((fit.free_radius.unwrap() - R).abs() < 0.01);
        assert!(fit.cap_half_angle_deg > 60.0 && fit.cap_half_angle_deg <= 71.0);
    }
}

#[test]
fn stem_along_the_line_of_sight_and_dense_background() {
    // the stem pointing at the scanner (seen end-on next to the cap) and away from it
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let c = Point3::new(10.0, 20.0, 450.0);
    for dir in [-c.coords, c.coords, Vector3::new(0.0, 1.0, 0.0)] {
        let mut sc = scene(c, 2000, 60.0, 0.03, 0.7, dir);
        sc.stem.as_mut().unwrap().radius = 6.0;
        let pts = render_marker_scene(&sc, &mut rng);
        let fit = fit_sphere_marker(&pts, &opts(3)).unwrap();
        assert!(
            (fit.center - c).norm() < 0.02,
            "{}",
            (fit.center - c).norm()
        );
    }
}

#[test]
fn no_sphere_in_a_scan_without_marker() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for trial in 0..5 {
        let c = random_center(&mut rng);
        let mut sc = scene(c, 3000, 75.0, 0.02, 0.6, random_dir(&mut rng));
        sc.cap_points = 0; // marker hidden: stem, background and strays only
        let pts = render_marker_scene(&sc, &mut rng);
        assert!(pts.len() > 1000);
        match fit_sphere_marker(&pts, &opts(trial)) {
            Err(e @ (SphereError::NotFound { .. } | SphereError::Rejected { .. })) => {
                let msg = e.to_string();
                assert!(msg.contains("12.70 mm"), "{msg}");
            }
            other => panic!("trial {trial}: {other:?}"),
        }
    }
    // the Display of NotFound is a short status
    let e = SphereError::NotFound {
        radius: 12.7,
        support: 0.03,
        points: 41234,
    };
    assert_eq!(
        e.to_string(),
        "no sphere of radius 12.70 mm found (best support 3% of 41234 points)"
    );
}

#[test]
fn a_sphere_of_another_radius_is_not_taken_for_the_marker() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let c = Point3::new(0.0, 0.0, 400.0);
    let mut sc = scene(c, 3000, 75.0, 0.02, 0.5, Vector3::y());
    sc.radius = 25.0;
    let pts = render_marker_scene(&sc, &mut rng);
    let r = fit_sphere_marker(&pts, &opts(1));
    assert!(
        matches!(
            r,
            Err(SphereError::NotFound { .. } | SphereError::Rejected { .. })
        ),
        "{r:?}"
    );
}

#[test]
fn two_spheres_are_reported_as_such() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let c1 = Point3::new(-40.0, 0.0, 450.0);
    let c2 = Point3::new(45.0, 10.0, 470.0);
    let mut pts = render_marker_scene(&scene(c1, 2000, 70.0, 0.02, 0.5, Vector3::y()), &mut rng);
    pts.extend(render_marker_scene(
        &scene(c2, 1800, 70.0, 0.02, 0.3, -Vector3::y()),
        &mut rng,
    ));
    match fit_sphere_marker(&pts, &opts(7)) {
        Err(e @ SphereError::Multiple { count: 2, .. }) => {
            // both positions are in the status
            let msg = e.to_string();
            assert!(
                msg.starts_with("2 spheres of radius 12.70 mm found, equally good: at ("),
                "{msg}"
            );
            if let SphereError::Multiple { centers, .. } = e {
                for c in [c1, c2] {
                    assert!(centers.iter().any(|x| (x - c).norm() < 1.0), "{centers:?}");
                }
            }
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn too_few_points_and_bad_radius() {
    let pts: Vec<Point3<f64>> = (0..12).map(|i| Point3::new(i as f64, 0.0, 100.0)).collect();
    let e = fit_sphere_marker(&pts, &opts(0)).unwrap_err();
    assert_eq!(e.to_string(), "too few points (12)");
    let mut o = opts(0);
    o.radius = -1.0;
    assert!(matches!(
        fit_sphere_marker(&pts, &o),
        Err(SphereError::InvalidRadius(_))
    ));
}

#[test]
fn deterministic_given_the_seed() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let c = Point3::new(5.0, -15.0, 420.0);
    let pts = render_marker_scene(&scene(c, 2000, 50.0, 0.05, 0.6, Vector3::x()), &mut rng);
    let a = fit_sphere_marker(&pts, &opts(42)).unwrap();
    let b = fit_sphere_marker(&pts, &opts(42)).unwrap();
    assert_eq!(a.center, b.center);
    assert_eq!(a.covariance, b.covariance);
    assert_eq!(a.inliers, b.inliers);
    // another seed: same answer within noise
    let d = fit_sphere_marker(&pts, &opts(43)).unwrap();
    assert!((a.center - d.center).norm() < 1e-3);
}

#[test]
fn wrong_stated_radius_shows_in_the_free_radius() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let c = Point3::new(0.0, 10.0, 400.0);
    let mut sc = scene(c, 4000, 80.0, 0.02, 0.5, Vector3::x());
    sc.radius = 13.2; // true radius; the options state 12.7
    let pts = render_marker_scene(&sc, &mut rng);
    let fit = fit_sphere_marker(&pts, &opts(2)).unwrap();
    assert!(
        (fit.free_radius.unwrap() - 13.2).abs() < 0.01,
        "{:?}",
        fit.free_radius
    );
    assert!(
        fit.rms > 0.05,
        "a wrong radius leaves a visible residual: {}",
        fit.rms
    );
}

#[test]
fn covariance_matches_the_monte_carlo_scatter() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let c = Point3::new(20.0, -30.0, 500.0);
    let trials = 40;
    let mut scatter = Matrix3::zeros();
    let mut predicted = Matrix3::zeros();
    for t in 0..trials {
        let pts = render_marker_scene(&scene(c, 2000, 45.0, 0.05, 0.6, Vector3::y()), &mut rng);
        let fit = fit_sphere_marker(&pts, &opts(t)).unwrap();
        let e = fit.center - c;
        scatter += e * e.transpose();
        predicted += fit.covariance;
    }
    let ratio = scatter.trace() / predicted.trace();
    assert!(
        (0.5..2.0).contains(&ratio),
        "MC / predicted variance ratio {ratio}"
    );
}

/// Centre error of the full detector + fit on cluttered scans vs a direct known-radius fit on
/// the clean cap points of the same scans (radius 12.7 mm, 60% clutter).
fn accuracy_ratio(cap: usize, cap_deg: f64, sigma: f64, trials: u64, seed: u64) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut se, mut se_ref) = (0.0, 0.0);
    for t in 0..trials {
        let c = random_center(&mut rng);
        let sc = scene(c, cap, cap_deg, sigma, 0.6, random_dir(&mut rng));
        let labelled = render_marker_scene_labelled(&sc, &mut rng);
        let pts: Vec<Point3<f64>> = labelled.iter().map(|x| x.0).collect();
        let clean: Vec<Point3<f64>> = labelled
            .iter()
            .filter(|x| x.1 == PointSource::Cap)
            .map(|x| x.0)
            .collect();
        assert_eq!(clean.len(), cap);
        let fit = fit_sphere_marker(&pts, &opts(t)).unwrap_or_else(|e| panic!("{e}"));
        se += (fit.center - c).norm_squared();
        se_ref += (reference_fit(&clean, R, c) - c).norm_squared();
    }
    ((se / trials as f64).sqrt(), (se_ref / trials as f64).sqrt())
}

#[test]
fn accuracy_within_1_5x_of_the_known_radius_reference() {
    for (cap, deg, sigma) in [
        (2000, 45.0, 0.02),
        (2000, 30.0, 0.02),
        (5000, 60.0, 0.02),
        (20000, 90.0, 0.02),
        (2000, 90.0, 0.02),
    ] {
        let (err, reference) = accuracy_ratio(cap, deg, sigma, 24, cap as u64 + deg as u64);
        assert!(
            err <= 1.5 * reference,
            "{cap} points, {deg}° cap: RMS centre error {:.2} µm vs reference {:.2} µm",
            err * 1e3,
            reference * 1e3
        );
        // and the reference itself is at the expected σ·sqrt(k/N) scale (µm, not mm)
        assert!(reference < 0.02, "{reference}");
    }
}

/// The table of docs/benchmarks.md (sphere accuracy):
/// `cargo test --release -p registration --test sphere -- --ignored --nocapture accuracy_table`
#[test]
#[ignore = "prints the accuracy table (slow in the dev profile)"]
fn accuracy_table() {
    println!(
        "| cap points | cap half-angle | σ (mm) | RMS centre error (µm) | reference (µm) | ratio |"
    );
    println!("| ---: | ---: | ---: | ---: | ---: | ---: |");
    for cap in [2000usize, 20000] {
        for sigma in [0.01, 0.02, 0.05] {
            for deg in [30.0, 45.0, 60.0, 90.0] {
                let (err, reference) = accuracy_ratio(cap, deg, sigma, 100, 1000 + cap as u64);
                println!(
                    "| {cap} | {deg:.0}° | {sigma} | {:.2} | {:.2} | {:.2} |",
                    err * 1e3,
                    reference * 1e3,
                    err / reference
                );
            }
        }
    }
}

/// The scene `pipeline simulate` renders (large background 150 mm behind, 75° incidence, a
/// stem towards the flange, few strays), written to PLY and read back like `pipeline run` does.
#[test]
fn simulate_like_scene_through_ply_round_trip() {
    use registration::{read_ply_bytes, write_ply_binary, LengthUnit, PlyScalar};
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    for trial in 0..6u64 {
        let c = random_center(&mut rng);
        let sight = c.coords.normalize();
        let cap = 2000;
        let scene = MarkerScene {
            center: c,
            radius: R,
            scanner_origin: Point3::origin(),
            cap_points: if trial == 5 { 0 } else { cap },
            max_incidence_deg: 75.0,
            noise_sigma: 0.02,
            stem: Some(Stem {
                direction: random_dir(&mut rng),
                length: 60.0,
                radius: 4.0,
                points: cap / 5,
            }),
            background: Some(Background {
                point: c + sight * 150.0,
                normal: -sight,
                half_size: 90.0,
                points: cap * 3 / 2,
            }),
            stray_points: cap / 20,
            stray_half_size: 60.0,
        };
        let pts = render_marker_scene(&scene, &mut rng);
        let mut bytes = Vec::new();
        write_ply_binary(&mut bytes, &pts, None, PlyScalar::F32).unwrap();
        let read = read_ply_bytes(&bytes, LengthUnit::Millimetre).unwrap();
        let fit = fit_sphere_marker(&read.cloud.points, &opts(trial));
        if trial == 5 {
            assert!(fit.is_err(), "hidden marker: {fit:?}");
        } else {
            let fit = fit.unwrap_or_else(|e| panic!("{trial}: {e}"));
            // f32 storage of coordinates ~500 mm: ~30 nm quantisation, well below the noise
            assert!(
                (fit.center - c).norm() < 0.01,
                "{}",
                (fit.center - c).norm()
            );
        }
        // a truncated file is an error, not a short cloud
        bytes.truncate(bytes.len() * 3 / 5);
        assert!(read_ply_bytes(&bytes, LengthUnit::Millimetre).is_err());
    }
}

/// Issue 26: a background cleaner than the marker (noiseless, as a smoothed export has, or
/// quantised to 0.01 mm) reads a noise floor near 0, against which a real sphere's noise looks
/// like points of other things gathered in a wide band. The marker keeps its 0.05 mm
/// line-of-sight noise; its plane and stem are projected back onto their surfaces exactly (or
/// rounded to a 0.01 mm grid). Every marker is found, within 6σ of its centre's own predicted
/// error, with no data sheet figure (against the marker's own surface noise, which the message of
/// a first rejection must not have named) and with `scanner_noise` given below the marker's noise.
#[test]
fn a_background_cleaner_than_the_marker_does_not_reject_it() {
    let mut rng = ChaCha8Rng::seed_from_u64(26);
    for trial in 0..8 {
        let c = random_center(&mut rng);
        let dir = random_dir(&mut rng);
        // a dense wall behind (most of the scan's voxels, so most of its noise floor) and a stem
        let mut sc = scene(c, 3000, 70.0, 0.05, 0.6, dir);
        sc.background = sc.background.map(|b| Background {
            half_size: 50.0,
            points: 20_000,
            ..b
        });
        let stem = sc.stem.clone().unwrap();
        let plane = sc.background.clone().unwrap();
        let labelled = render_marker_scene_labelled(&sc, &mut rng);
        let quantise = trial % 2 == 1;
        let clean = |p: Point3<f64>, src: PointSource| -> Point3<f64> {
            let p = match src {
                PointSource::Background => p - plane.normal * (p - plane.point).dot(&plane.normal),
                PointSource::Stem => {
                    // back onto the stem's cylinder, whose axis goes through the centre
                    let along = (p - c).dot(&stem.direction);
                    let radial = (p - c) - stem.direction * along;
                    c + stem.direction * along + radial.normalize() * stem.radius
                }
                _ => p,
            };
            if quantise && src != PointSource::Cap {
                Point3::from(p.coords.map(|v| (v * 100.0).round() / 100.0))
            } else {
                p
            }
        };
        let pts: Vec<Point3<f64>> = labelled.iter().map(|&(p, s)| clean(p, s)).collect();
        for given in [None, Some(0.03)] {
            let mut o = opts(trial);
            o.scanner_noise = given;
            let fit = fit_sphere_marker(&pts, &o)
                .unwrap_or_else(|e| panic!("{trial} (quantised {quantise}, given {given:?}): {e}"));
            let sigma = fit.covariance.trace().sqrt();
            let err = (fit.center - c).norm();
            assert!(err < 6.0 * sigma + 1e-4, "{trial}: {err} vs σ {sigma}");
            assert!(
                fit.surface_noise.is_some_and(|f| f < 0.02),
                "{trial}: the scan's floor reads {:?}: the background is not the clean one",
                fit.surface_noise
            );
        }
    }
}
