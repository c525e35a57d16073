//! Issue 16: the marker in scans of a whole cell — little support, any noise, any sphere size,
//! a second sphere, no marker at all. Scenes: a marker (visible cap and its stem) among plane
//! patches, boxes and cylinders spread at the cap's point density (`CellClutter`).

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use registration::{
    fit_center_known_radius, fit_sphere_marker, render_cell_clutter, render_marker_scene,
    CellClutter, MarkerScene, SphereError, SphereOptions, Stem,
};

struct Scan {
    points: Vec<Point3<f64>>,
    /// the marker's cap points before they were mixed with the clutter
    cap: Vec<Point3<f64>>,
    center: Point3<f64>,
}

struct Spec {
    radius: f64,
    cap_points: usize,
    support: f64,
    noise: f64,
    /// a second sphere (of the same radius unless `second_radius`) with this many cap points
    second: Option<usize>,
    /// the second sphere's radius (a reference sphere fixed in the cell), default the marker's
    second_radius: Option<f64>,
    /// no marker at all (its cap points are not rendered)
    hidden: bool,
}

fn random_center(rng: &mut ChaCha8Rng, r: f64) -> Point3<f64> {
    let z = rng.random_range(30.0 * r..48.0 * r).max(350.0);
    Point3::new(
        rng.random_range(-0.15..0.15) * z,
        rng.random_range(-0.15..0.15) * z,
        z,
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

fn cap_only(
    center: Point3<f64>,
    r: f64,
    cap: usize,
    noise: f64,
    stem: Option<Stem>,
) -> MarkerScene {
    MarkerScene {
        center,
        radius: r,
        scanner_origin: Point3::origin(),
        cap_points: cap,
        max_incidence_deg: 75.0,
        noise_sigma: noise,
        stem,
        background: None,
        stray_points: 0,
        stray_half_size: 0.0,
    }
}

fn render(spec: &Spec, rng: &mut ChaCha8Rng) -> Scan {
    let r = spec.radius;
    let center = random_center(rng, r);
    let total = (spec.cap_points as f64 / spec.support).round() as usize;
    let stem = Stem {
        direction: random_dir(rng),
        length: 4.0 * r,
        radius: 0.3 * r,
        points: spec.cap_points / 5,
    };
    let cap_scene = cap_only(
        center,
        r,
        if spec.hidden { 0 } else { spec.cap_points },
        spec.noise,
        None,
    );
    let cap = render_marker_scene(&cap_scene, rng);
    let mut points = cap.clone();
    let mut stem_scene = cap_only(center, r, 0, spec.noise, Some(stem));
    stem_scene.cap_points = 0;
    points.extend(render_marker_scene(&stem_scene, rng));
    let mut occluders = vec![(center, r)];
    if let Some(n2) = spec.second {
        // beside the marker, at about the same range
        let r2 = spec.second_radius.unwrap_or(r);
        let side = center.coords.cross(&Vector3::y()).normalize();
        let c2 = center + side * (2.0 * r + r2) + Vector3::y() * rng.random_range(-r..r);
        points.extend(render_marker_scene(
            &cap_only(c2, r2, n2, spec.noise, None),
            rng,
        ));
        occluders.push((c2, r2));
    }
    // clutter at the cap's density: visible cap area 2πr²(1 − cos 75°), clutter area ≈ 8.5 h²
    let density =
        spec.cap_points as f64 / (std::f64::consts::TAU * r * r * (1.0 - 75f64.to_radians().cos()));
    let clutter_points = total.saturating_sub(points.len());
    let h = (clutter_points as f64 / density / 8.5).sqrt().max(3.0 * r);
    let sight = center.coords.normalize();
    let clutter = CellClutter {
        scanner_origin: Point3::origin(),
        center: center + sight * h * 0.8,
        half_size: h,
        points: clutter_points,
        noise_sigma: spec.noise,
        planes: 4,
        boxes: 3,
        cylinders: 3,
        occluders,
        clearance: 0.3 * r,
    };
    points.extend(render_cell_clutter(&clutter, rng));
    // scanner order is not random: keep the clutter in blocks, but mix the marker in
    let k = points.len();
    points.swap(0, k / 2);
    Scan {
        points,
        cap,
        center,
    }
}

fn opts(r: f64) -> SphereOptions {
    SphereOptions::new(r)
}

/// Runs `trials` scans; every one must be found. Returns (RMS error, RMS reference error).
fn detection_and_accuracy(spec: &Spec, trials: usize, seed: u64) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut se, mut se_ref) = (0.0, 0.0);
    for t in 0..trials {
        let scan = render(spec, &mut rng);
        let fit = fit_sphere_marker(&scan.points, &opts(spec.radius))
            .unwrap_or_else(|e| panic!("trial {t} ({} points): {e}", scan.points.len()));
        let reference = fit_center_known_radius(&scan.cap, spec.radius, scan.center);
        se += (fit.center - scan.center).norm_squared();
        se_ref += (reference - scan.center).norm_squared();
        // the measured noise is the scanner's
        assert!(
            (fit.noise / spec.noise - 1.0).abs() < 0.25,
            "trial {t}: noise {} for {}",
            fit.noise,
            spec.noise
        );
        assert!(
            !fit.radius_mismatch,
            "trial {t}: free radius {:?} ± {:?}, inliers {}, cap {}",
            fit.free_radius, fit.free_radius_sigma, fit.inliers, fit.cap_half_angle_deg
        );
    }
    ((se / trials as f64).sqrt(), (se_ref / trials as f64).sqrt())
}

fn assert_ratio(what: &str, (err, reference): (f64, f64)) {
    eprintln!(
        "{what}: RMS centre error {:.2} µm, reference {:.2} µm",
        err * 1e3,
        reference * 1e3
    );
    assert!(
        err <= 1.2 * reference,
        "{what}: RMS centre error {:.3} µm vs reference {:.3} µm",
        err * 1e3,
        reference * 1e3
    );
}

#[test]
fn two_percent_support_among_100k_points() {
    let spec = Spec {
        radius: 12.7,
        cap_points: 2000,
        support: 0.02,
        noise: 0.02,
        second: None,
        second_radius: None,
        hidden: false,
    };
    assert_ratio("2% of 100k", detection_and_accuracy(&spec, 8, 1));
}

#[test]
fn half_a_percent_support_among_1m_points() {
    let spec = Spec {
        radius: 12.7,
        cap_points: 5000,
        support: 0.005,
        noise: 0.02,
        second: None,
        second_radius: None,
        hidden: false,
    };
    assert_ratio("0.5% of 1M", detection_and_accuracy(&spec, 2, 2));
}

#[test]
fn two_mm_noise_on_a_50_mm_sphere() {
    let spec = Spec {
        radius: 50.0,
        cap_points: 5000,
        support: 0.1,
        noise: 2.0,
        second: None,
        second_radius: None,
        hidden: false,
    };
    assert_ratio("2 mm noise, r 50 mm", detection_and_accuracy(&spec, 10, 3));
}

/// The Cramér–Rao bound (RMS of the 3-D error) of a known-radius centre from `cap` (noise-free
/// points on the sphere about `c`) under line-of-sight noise `sigma`: each point's residual
/// along its ray moves by `g·δc` with `g = u + w/(r cos θ)` (docs: `sight_residual`), so the
/// information is `Σ g gᵀ / σ²`. Computed here from the geometry, independently of the fit.
fn cramer_rao(cap: &[Point3<f64>], c: &Point3<f64>, r: f64, sigma: f64) -> f64 {
    let mut info = nalgebra::Matrix3::zeros();
    for p in cap {
        let u = p.coords.normalize();
        let t_mid = u.dot(&c.coords);
        let w = c.coords - u * t_mid;
        let cos = (1.0 - w.norm_squared() / (r * r)).max(1e-6).sqrt();
        let g = u + w / (r * cos);
        info += g * g.transpose();
    }
    info.try_inverse()
        .expect("a cap has information")
        .trace()
        .sqrt()
        * sigma
}

/// Issue 29: a coarse depth camera's noise, σ = 2 mm on a 50 mm sphere (σ/r = 4%), 5 000 cap
/// points among 100 000 (the scenes of docs/benchmarks.md's side-by-side, seed 77, and another
/// set): the centre is at the statistical limit of the points, within 1.3× of σ·√(4/N) and of
/// the Cramér–Rao bound of each scene's cap, and the same scenes without the marker give
/// nothing.
#[test]
fn a_noisy_cap_at_the_statistical_limit() {
    let (r, sigma, cap_points) = (50.0, 2.0, 5000);
    let spec = Spec {
        radius: r,
        cap_points,
        support: 0.05,
        noise: sigma,
        second: None,
        second_radius: None,
        hidden: false,
    };
    for seed in [77, 81] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let trials = 10;
        let (mut se, mut crb2, mut inliers) = (0.0, 0.0, 0usize);
        for t in 0..trials {
            let scan = render(&spec, &mut rng);
            let fit = fit_sphere_marker(&scan.points, &opts(r))
                .unwrap_or_else(|e| panic!("seed {seed}, scene {t}: {e}"));
            se += (fit.center - scan.center).norm_squared();
            inliers += fit.inliers;
            let clean =
                render_marker_scene(&cap_only(scan.center, r, cap_points, 0.0, None), &mut rng);
            crb2 += cramer_rao(&clean, &scan.center, r, sigma).powi(2);
        }
        let n = trials as f64;
        let (rms, crb) = ((se / n).sqrt(), (crb2 / n).sqrt());
        let limit = sigma * (4.0 / (inliers as f64 / n)).sqrt();
        eprintln!(
            "seed {seed}: RMS centre error {:.1} µm, Cramér–Rao {:.1} µm, σ√(4/N) {:.1} µm",
            rms * 1e3,
            crb * 1e3,
            limit * 1e3
        );
        assert!(
            rms <= 1.3 * limit,
            "seed {seed}: {rms:.4} mm against σ√(4/N) {limit:.4} mm"
        );
        assert!(
            rms <= 1.3 * crb,
            "seed {seed}: {rms:.4} mm against the bound {crb:.4} mm"
        );
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let hidden = Spec {
            hidden: true,
            ..spec
        };
        for t in 0..trials {
            let scan = render(&hidden, &mut rng);
            let res = fit_sphere_marker(&scan.points, &opts(r));
            assert!(
                res.is_err(),
                "seed {seed}, scene {t} without a marker: {res:?}"
            );
        }
    }
}

/// A cap of 200 000 points (the free radius and the noise test see a stride of 50 000 of its
/// inliers, the centre every one): the centre at its bound, and the free radius's σ honest
/// (the truth within 4σ), unflagged, in every scene.
#[test]
fn a_dense_cap_is_checked_on_a_stride_and_fitted_on_every_point() {
    let (r, sigma, cap_points) = (12.7, 0.02, 200_000);
    let mut rng = ChaCha8Rng::seed_from_u64(82);
    for t in 0..3 {
        let center = random_center(&mut rng, r);
        let stem = Stem {
            direction: random_dir(&mut rng),
            length: 4.0 * r,
            radius: 0.3 * r,
            points: cap_points / 5,
        };
        let cap = render_marker_scene(
            &cap_only(center, r, cap_points, sigma, Some(stem)),
            &mut rng,
        );
        let fit = fit_sphere_marker(&cap, &opts(r)).unwrap_or_else(|e| panic!("scene {t}: {e}"));
        assert!(fit.inliers > 150_000, "scene {t}: {} inliers", fit.inliers);
        let clean = render_marker_scene(&cap_only(center, r, cap_points, 0.0, None), &mut rng);
        let bound = cramer_rao(&clean, &center, r, sigma);
        let e = (fit.center - center).norm();
        assert!(
            e < 4.0 * bound,
            "scene {t}: centre {e:.6} mm off, bound {bound:.6}"
        );
        let (fr, s) = (fit.free_radius.unwrap(), fit.free_radius_sigma.unwrap());
        assert!(
            (fr - r).abs() < 4.0 * s,
            "scene {t}: free radius {fr:.5} ± {s:.5} mm"
        );
        assert!(!fit.radius_mismatch, "scene {t}: flagged");
    }
}

/// Noise a sixth of the radius (2 mm on a 12.7 mm sphere, the noise as large as the detector's
/// voxel): nearly every marker found, none where there is none, and the centre no worse than
/// the reference fit on the clean cap.
#[test]
fn two_mm_noise_on_a_12_7_mm_sphere() {
    let spec = Spec {
        radius: 12.7,
        cap_points: 2000,
        support: 0.02,
        noise: 2.0,
        second: None,
        second_radius: None,
        hidden: false,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let (mut found, mut se, mut se_ref) = (0, 0.0, 0.0);
    let trials = 10;
    for t in 0..trials {
        let scan = render(&spec, &mut rng);
        match fit_sphere_marker(&scan.points, &opts(spec.radius)) {
            Ok(fit) => {
                let e = (fit.center - scan.center).norm();
                assert!(
                    e < 0.1 * spec.radius,
                    "scene {t}: another centre, {e:.1} mm off"
                );
                found += 1;
                se += e * e;
                let reference = fit_center_known_radius(&scan.cap, spec.radius, scan.center);
                se_ref += (reference - scan.center).norm_squared();
            }
            Err(e) => eprintln!("scene {t}: {e}"),
        }
    }
    assert!(found >= trials - 1, "{found} of {trials} found");
    assert_ratio("2 mm noise, r 12.7 mm", (se.sqrt(), se_ref.sqrt()));
    let hidden = Spec {
        hidden: true,
        ..spec
    };
    for t in 0..trials {
        let scan = render(&hidden, &mut rng);
        let res = fit_sphere_marker(&scan.points, &opts(spec.radius));
        assert!(res.is_err(), "scene {t} without a marker: {res:?}");
    }
}

/// The scanner's noise moves points along their rays: near the rim of the cap, a cut on the
/// angle of the noisy point itself keeps more of the points pushed towards the scanner, which
/// pulls the centre towards it (by ~0.6 mm = 5% of r at σ = r/6). With the cut on the ray, the
/// centre along the line of sight, the measured noise and the free radius are unbiased.
#[test]
fn no_pull_towards_the_scanner_at_high_noise() {
    let (r, noise) = (12.7, 2.0);
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let trials = 30;
    let (mut along, mut along2, mut noise_sum, mut radius_sum) = (0.0, 0.0, 0.0, 0.0);
    for t in 0..trials {
        let center = random_center(&mut rng, r);
        let cap = render_marker_scene(&cap_only(center, r, 2000, noise, None), &mut rng);
        let fit = fit_sphere_marker(&cap, &opts(r)).unwrap_or_else(|e| panic!("cap {t}: {e}"));
        let a = (fit.center - center).dot(&center.coords.normalize());
        along += a;
        along2 += a * a;
        noise_sum += fit.noise;
        radius_sum += fit.free_radius.unwrap();
    }
    let n = trials as f64;
    let mean = along / n;
    let se = ((along2 / n - mean * mean) / (n - 1.0)).sqrt();
    assert!(
        mean.abs() < 3.0 * se + 0.02,
        "centre along the line of sight off by {mean:.3} ± {se:.3} mm"
    );
    let mean_noise = noise_sum / n;
    assert!(
        (mean_noise / noise - 1.0).abs() < 0.05,
        "noise {mean_noise:.3} mm for {noise}"
    );
    let mean_radius = radius_sum / n;
    assert!(
        (mean_radius / r - 1.0).abs() < 0.03,
        "free radius {mean_radius:.2} mm for {r}"
    );
}

#[test]
fn small_and_large_spheres() {
    for (r, noise, seed) in [(5.0, 0.01, 4), (150.0, 0.2, 5)] {
        let spec = Spec {
            radius: r,
            cap_points: 3000,
            support: 0.05,
            noise,
            second: None,
            second_radius: None,
            hidden: false,
        };
        assert_ratio(&format!("r {r} mm"), detection_and_accuracy(&spec, 4, seed));
    }
}

#[test]
fn a_weaker_second_sphere_of_the_same_radius_is_ranked_below() {
    let spec = Spec {
        radius: 12.7,
        cap_points: 3000,
        support: 0.05,
        noise: 0.02,
        second: Some(900),
        second_radius: None,
        hidden: false,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    for t in 0..4 {
        let scan = render(&spec, &mut rng);
        let fit =
            fit_sphere_marker(&scan.points, &opts(12.7)).unwrap_or_else(|e| panic!("{t}: {e}"));
        assert!(
            (fit.center - scan.center).norm() < 0.01,
            "{t}: {:?}",
            fit.center
        );
        assert_eq!(
            fit.other_spheres.len(),
            1,
            "{t}: the second sphere is reported"
        );
    }
}

/// Issue 10: a reference sphere of another radius fixed in the cell, in view in every scan and
/// seen better than the marker (twice its points), is never taken for the marker.
#[test]
fn a_sphere_of_another_radius_is_never_taken_for_the_marker() {
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    for (k, factor) in [0.5, 0.75, 1.3, 2.0, 3.0].iter().enumerate() {
        for t in 0..4 {
            let spec = Spec {
                radius: 12.7,
                cap_points: 2000,
                support: 0.05,
                noise: 0.02,
                second: Some(4000),
                second_radius: Some(12.7 * factor),
                hidden: t == 3,
            };
            let scan = render(&spec, &mut rng);
            match fit_sphere_marker(&scan.points, &opts(12.7)) {
                Ok(fit) => {
                    assert!(
                        !spec.hidden,
                        "×{factor}: a {:.1} mm sphere taken for the 12.7 mm marker at {:?}",
                        12.7 * factor,
                        fit.center
                    );
                    assert!(
                        (fit.center - scan.center).norm() < 0.01,
                        "×{factor} scan {t}: {:?} vs {:?}",
                        fit.center,
                        scan.center
                    );
                }
                Err(e) => assert!(
                    spec.hidden,
                    "×{factor} scan {t} ({k}): marker not found: {e}"
                ),
            }
        }
    }
}

#[test]
fn an_equal_second_sphere_is_a_tie_with_both_positions() {
    let spec = Spec {
        radius: 12.7,
        cap_points: 3000,
        support: 0.05,
        noise: 0.02,
        second: Some(3000),
        second_radius: None,
        hidden: false,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for t in 0..3 {
        let scan = render(&spec, &mut rng);
        match fit_sphere_marker(&scan.points, &opts(12.7)) {
            Err(e @ SphereError::Multiple { .. }) => {
                let msg = e.to_string();
                let c = scan.center;
                assert!(
                    msg.contains(&format!("({:.2}, {:.2}, {:.2})", c.x, c.y, c.z))
                        || msg.contains("equally good"),
                    "{msg}"
                );
                if let SphereError::Multiple { centers, .. } = e {
                    assert!(
                        centers.iter().any(|x| (x - c).norm() < 0.05),
                        "{t}: {centers:?}"
                    );
                }
            }
            other => panic!("{t}: {other:?}"),
        }
    }
}

#[test]
fn no_false_detection_without_a_marker() {
    for (r, noise, seed) in [
        (12.7, 0.02, 8),
        (12.7, 0.2, 9),
        (50.0, 2.0, 10),
        (5.0, 0.01, 11),
        (12.7, 2.0, 12),
    ] {
        let spec = Spec {
            radius: r,
            cap_points: 2000,
            support: 0.02,
            noise,
            second: None,
            second_radius: None,
            hidden: true,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for t in 0..5 {
            let scan = render(&spec, &mut rng);
            let res = fit_sphere_marker(&scan.points, &opts(r));
            assert!(
                matches!(
                    res,
                    Err(SphereError::NotFound { .. } | SphereError::Rejected { .. })
                ),
                "r {r}, noise {noise}, scene {t}: {res:?}"
            );
        }
    }
}

#[test]
fn hints_crop_and_range_and_min_support() {
    let spec = Spec {
        radius: 12.7,
        cap_points: 2000,
        support: 0.02,
        noise: 0.02,
        second: None,
        second_radius: None,
        hidden: false,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let scan = render(&spec, &mut rng);
    let c = scan.center;
    let d = c.coords.norm();
    let mut o = opts(12.7);
    o.range = Some([d - 30.0, d + 30.0]);
    o.crop = Some([c - Vector3::repeat(40.0), c + Vector3::repeat(40.0)]);
    let fit = fit_sphere_marker(&scan.points, &o).unwrap();
    assert!((fit.center - c).norm() < 0.01);
    assert_eq!(fit.points_total, scan.points.len());
    // a window that excludes the marker: nothing found there
    o.range = Some([d + 100.0, d + 400.0]);
    o.crop = None;
    assert!(fit_sphere_marker(&scan.points, &o).is_err());
    // a minimum support above the cap's size rejects it
    let mut o = opts(12.7);
    o.min_support = Some(5000);
    assert!(fit_sphere_marker(&scan.points, &o).is_err());
}

/// The sweep of docs/benchmarks.md ("Marker detection in whole-cell scans"):
/// `cargo test --release -p registration --test sphere_cell -- --ignored --nocapture sweep`
#[test]
#[ignore = "the sweep of docs/benchmarks.md (minutes in release)"]
fn sweep() {
    let trials: usize = std::env::var("SWEEP_TRIALS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20);
    // SWEEP_SEED=K: other scenes of every kind (held out: the default ones built the tests)
    let seed0: u64 = std::env::var("SWEEP_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1000);
    // (label, radius, noise, support, total points, second sphere as a fraction of the cap)
    let mut rows: Vec<(String, f64, f64, f64, usize, Option<f64>)> = Vec::new();
    for s in [0.002, 0.005, 0.02, 0.1, 0.5] {
        rows.push(("support".into(), 12.7, 0.02, s, 100_000, None));
    }
    for n in [0.005, 0.02, 0.1, 0.5, 2.0] {
        rows.push(("noise".into(), 12.7, n, 0.02, 100_000, None));
    }
    for r in [5.0, 50.0, 150.0] {
        let noise: f64 = (0.02 * r / 12.7 * 1e4_f64).round() / 1e4;
        rows.push(("radius".into(), r, noise, 0.02, 100_000, None));
    }
    rows.push(("radius, 2 mm noise".into(), 50.0, 2.0, 0.05, 100_000, None));
    for n in [1_000usize, 10_000, 1_000_000, 5_000_000] {
        rows.push(("points".into(), 12.7, 0.02, 0.05, n, None));
    }
    rows.push(("points, 0.5%".into(), 12.7, 0.02, 0.005, 1_000_000, None));
    for f in [0.3, 0.6, 1.0] {
        rows.push(("second sphere".into(), 12.7, 0.02, 0.02, 100_000, Some(f)));
    }
    println!("| sweep | r (mm) | σ (mm) | support | points | 2nd sphere | found | tie flagged | wrong | false det. (no marker) | error / reference | mean time (ms) |");
    println!(
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    );
    for (i, (label, r, noise, support, total, second)) in rows.into_iter().enumerate() {
        let cap = ((support * total as f64).round() as usize).max(10);
        let spec = Spec {
            radius: r,
            cap_points: cap,
            support,
            noise,
            second: second.map(|f| (f * cap as f64).round() as usize),
            second_radius: None,
            hidden: false,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed0 + i as u64);
        let (mut found, mut tie, mut wrong) = (0, 0, 0);
        let (mut se, mut se_ref, mut nref) = (0.0, 0.0, 0usize);
        let mut time = 0.0;
        let n_trials = if total >= 1_000_000 {
            trials.min(5)
        } else {
            trials
        };
        for _ in 0..n_trials {
            let scan = render(&spec, &mut rng);
            let t0 = std::time::Instant::now();
            let res = fit_sphere_marker(&scan.points, &opts(r));
            time += t0.elapsed().as_secs_f64() * 1e3;
            match res {
                Ok(fit) => {
                    if (fit.center - scan.center).norm() < 0.1 * r {
                        found += 1;
                        let reference = fit_center_known_radius(&scan.cap, r, scan.center);
                        se += (fit.center - scan.center).norm_squared();
                        se_ref += (reference - scan.center).norm_squared();
                        nref += 1;
                    } else {
                        wrong += 1;
                    }
                }
                Err(SphereError::Multiple { centers, .. }) => {
                    if centers.iter().any(|c| (c - scan.center).norm() < 0.1 * r) {
                        tie += 1;
                    } else {
                        wrong += 1;
                    }
                }
                Err(_) => {}
            }
        }
        // the same scenes without the marker
        let mut hidden = Spec {
            hidden: true,
            second: None,
            second_radius: None,
            ..spec
        };
        hidden.cap_points = cap;
        let mut false_det = 0;
        for _ in 0..n_trials {
            let scan = render(&hidden, &mut rng);
            if fit_sphere_marker(&scan.points, &opts(r)).is_ok() {
                false_det += 1;
            }
        }
        let ratio = if nref > 0 && se_ref > 0.0 {
            (se / se_ref).sqrt()
        } else {
            f64::NAN
        };
        println!(
            "| {label} | {r} | {noise} | {:.1}% | {total} | {} | {found}/{n_trials} | {tie} | {wrong} | {false_det}/{n_trials} | {ratio:.2} | {:.1} |",
            support * 100.0,
            second.map_or("—".to_string(), |f| format!("{:.0}% of the cap", f * 100.0)),
            time / n_trials as f64
        );
    }
}

/// Writes sweep scenes for bench/sphere_open3d.py (binary PLY, mm) with our own result per scene:
/// `SPHERE_SCENES_OUT=DIR cargo test --release -p registration --test sphere_cell -- --ignored export_scenes`
#[test]
#[ignore = "writes the scenes of bench/sphere_open3d.py"]
fn export_scenes() {
    use registration::{write_ply_binary, PlyScalar};
    let Some(out) = std::env::var_os("SPHERE_SCENES_OUT") else {
        eprintln!("skipped: SPHERE_SCENES_OUT not set");
        return;
    };
    let out = std::path::PathBuf::from(out);
    std::fs::create_dir_all(&out).unwrap();
    let mut lines = vec![
        "scene,radius,noise,support,points,cx,cy,cz,ref_err,our_status,our_err,our_ms".to_string(),
    ];
    let cases = [
        ("s2", 12.7, 0.02, 0.02, 100_000usize, 10usize),
        ("s05", 12.7, 0.02, 0.005, 1_000_000, 5),
        ("n2", 50.0, 2.0, 0.05, 100_000, 10),
        ("n2s", 12.7, 2.0, 0.02, 100_000, 10),
    ];
    for (name, r, noise, support, total, n) in cases {
        let cap = (support * total as f64).round() as usize;
        let spec = Spec {
            radius: r,
            cap_points: cap,
            support,
            noise,
            second: None,
            second_radius: None,
            hidden: false,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        for t in 0..n {
            let scan = render(&spec, &mut rng);
            let id = format!("{name}_{t:02}");
            let mut f = std::fs::File::create(out.join(format!("{id}.ply"))).unwrap();
            write_ply_binary(&mut f, &scan.points, None, PlyScalar::F64).unwrap();
            let reference = fit_center_known_radius(&scan.cap, r, scan.center);
            let t0 = std::time::Instant::now();
            let res = fit_sphere_marker(&scan.points, &opts(r));
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            let (status, err) = match res {
                Ok(fit) => ("ok", (fit.center - scan.center).norm()),
                Err(_) => ("none", f64::NAN),
            };
            let c = scan.center;
            lines.push(format!(
                "{id},{r},{noise},{support},{},{},{},{},{},{status},{err},{ms}",
                scan.points.len(),
                c.x,
                c.y,
                c.z,
                (reference - c).norm()
            ));
        }
    }
    std::fs::write(out.join("scenes.csv"), lines.join("\n") + "\n").unwrap();
}
