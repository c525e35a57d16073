//! Issue 10, several markers per configuration (robot.toml `[[markers]]`: three reflectors on a
//! flange, a plate of spheres): each marker point adds 3 parameters, a distance joins two
//! positions of one marker. What extra markers add to the identifiable count is computed from
//! the analytic Jacobian and checked against finite differences of exact forward kinematics in a
//! parametrization of this file's own; then a three-marker calibration is compared with the
//! same scans' tool marker alone.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
mod common;

use calib::calibrate::{calibrate, CalibrateOptions, ScanCentre};
use calib::identifiability::Spectrum;
use calib::model::{self, DistanceModel};
use calib::robot::Marker;
use calib::synthetic::{perturbed, random_config, random_robot};
use calib::{presets, Robot};
use nalgebra::{DMatrix, Matrix3, Rotation3, Unit, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Three reflectors on the tip: the tool point and two more, 60 mm away in different directions.
fn with_markers(robot: &Robot) -> Robot {
    let mut r = robot.clone();
    r.markers = vec![
        Marker {
            name: "smr2".into(),
            point: robot.tool + Vector3::new(60.0, 0.0, 10.0),
        },
        Marker {
            name: "smr3".into(),
            point: robot.tool + Vector3::new(0.0, -50.0, 40.0),
        },
    ];
    r
}

/// Pairs (a, b, marker) of random configurations: every marker at every pair.
fn pairs(robot: &Robot, n_configs: usize, seed: u64) -> Vec<(Vec<f64>, Vec<f64>, usize)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let c: Vec<Vec<f64>> = (0..n_configs)
        .map(|_| random_config(&mut rng, robot))
        .collect();
    let mut out = Vec::new();
    for a in 0..n_configs {
        for b in a + 1..n_configs {
            for m in 0..robot.n_markers() {
                out.push((c[a].clone(), c[b].clone(), m));
            }
        }
    }
    out
}

/// Rank of the analytic Jacobian (eq. 21 per marker), the crate's threshold.
fn analytic_rank(robot: &Robot, ps: &[(Vec<f64>, Vec<f64>, usize)]) -> usize {
    let mut dm = DistanceModel::new(robot);
    let scales = model::column_scales(robot);
    let p = model::n_params(robot);
    let mut j = DMatrix::zeros(ps.len(), p);
    let mut row = vec![0.0; p];
    for (r, (a, b, m)) in ps.iter().enumerate() {
        dm.distance_and_row_marker(a, b, *m, &mut row);
        for c in 0..p {
            j[(r, c)] = row[c] * scales[c];
        }
    }
    Spectrum::new(j).rank().0
}

/// Rank of a finite-difference Jacobian in this test's own parametrization: per joint, two
/// shifts of the axis point and two tilts of the axis through it (about perpendicular
/// directions of `Rotation3::rotation_between` of z and the axis); per marker point, x, y, z.
fn fd_rank(robot: &Robot, ps: &[(Vec<f64>, Vec<f64>, usize)]) -> usize {
    let h = 1e-4;
    let l = model::characteristic_length(robot);
    type Variant = Box<dyn Fn(&Robot, f64) -> Robot>;
    let mut variants: Vec<Variant> = Vec::new();
    for i in 0..robot.dof() {
        for k in 0..4 {
            variants.push(Box::new(move |r: &Robot, t: f64| {
                let mut out = r.clone();
                let j = &mut out.joints[i];
                let frame =
                    Rotation3::rotation_between(&Vector3::z(), &j.axis).unwrap_or_else(|| {
                        Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
                    });
                let (e1, e2) = (frame * Vector3::x(), frame * Vector3::y());
                match k {
                    0 => j.point += e1 * t,
                    1 => j.point += e2 * t,
                    _ => {
                        let about = if k == 2 { e1 } else { e2 };
                        j.axis =
                            Rotation3::from_axis_angle(&Unit::new_normalize(about), t / l) * j.axis;
                    }
                }
                out
            }));
        }
    }
    for m in 0..robot.n_markers() {
        for c in 0..3 {
            variants.push(Box::new(move |r: &Robot, t: f64| {
                let mut out = r.clone();
                out.marker_point_mut(m)[c] += t;
                out
            }));
        }
    }
    let mut j = DMatrix::zeros(ps.len(), variants.len());
    for (c, v) in variants.iter().enumerate() {
        let (rp, rm) = (v(robot, h), v(robot, -h));
        for (r, (a, b, m)) in ps.iter().enumerate() {
            let d = |x: &Robot| (x.marker_at(b, *m) - x.marker_at(a, *m)).norm();
            j[(r, c)] = (d(&rp) - d(&rm)) / (2.0 * h);
        }
    }
    common::rank_pivoted(&j, 1e-7)
}

#[test]
fn each_extra_marker_adds_three_identifiable_parameters_checked_by_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let robots = [
        presets::youbot(),
        random_robot(&mut rng, 6),
        presets::ur_like(),
    ];
    for robot in &robots {
        let one = pairs(robot, 14, 1);
        let three_robot = with_markers(robot);
        let three = pairs(&three_robot, 14, 1);
        let (r1, f1) = (analytic_rank(robot, &one), fd_rank(robot, &one));
        let (r3, f3) = (
            analytic_rank(&three_robot, &three),
            fd_rank(&three_robot, &three),
        );
        eprintln!(
            "{}: {} joints; one marker: rank {r1} of {} (fd {f1}); three markers: rank {r3} of {} (fd {f3})",
            robot.name,
            robot.dof(),
            model::n_params(robot),
            model::n_params(&three_robot)
        );
        assert_eq!(r1, f1, "{}: one marker", robot.name);
        assert_eq!(r3, f3, "{}: three markers", robot.name);
        // at most 4n + 3m − 6: the six rigid motions of the instrument frame stay invisible
        assert!(r3 <= model::n_params(&three_robot) - 6);
        assert!(
            r3 >= r1 + 6,
            "{}: two more markers add at least their own 6 coordinates",
            robot.name
        );
    }
}

/// A laser tracker session: three reflectors measured at every pose; the calibration with all
/// three against the tool reflector alone, scored on fresh poses (tool marker distances).
#[test]
fn three_markers_calibrate_at_least_as_well_as_the_tool_alone() {
    let nominal = with_markers(&presets::ur_like());
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let truth = perturbed(&mut rng, &nominal, 1e-3, 0.5);
    let jn = Normal::new(0.0, 0.0015f64.to_radians()).unwrap();
    let cn = Normal::new(0.0, 0.01).unwrap();
    let mut scans = Vec::new();
    for _ in 0..24 {
        let theta = random_config(&mut rng, &nominal);
        let reached: Vec<f64> = theta.iter().map(|t| t + jn.sample(&mut rng)).collect();
        for m in 0..nominal.n_markers() {
            let e = Vector3::new(
                cn.sample(&mut rng),
                cn.sample(&mut rng),
                cn.sample(&mut rng),
            );
            scans.push(ScanCentre {
                theta: theta.clone(),
                centre: truth.marker_at(&reached, m) + e,
                covariance: Matrix3::identity() * 1e-4,
                frame: 0,
                marker: m,
            });
        }
    }
    let same_marker = |s: &[ScanCentre]| -> Vec<(usize, usize)> {
        (0..s.len())
            .flat_map(|a| (a + 1..s.len()).map(move |b| (a, b)))
            .filter(|&(a, b)| s[a].marker == s[b].marker)
            .collect()
    };
    let all = calibrate(
        &nominal,
        &scans,
        &same_marker(&scans),
        &CalibrateOptions::default(),
    )
    .unwrap();
    let tool_nominal = presets::ur_like();
    let tool_scans: Vec<ScanCentre> = scans.iter().filter(|s| s.marker == 0).cloned().collect();
    let alone = calibrate(
        &tool_nominal,
        &tool_scans,
        &same_marker(&tool_scans),
        &CalibrateOptions::default(),
    )
    .unwrap();
    // a pair across markers is refused
    let e = calibrate(&nominal, &scans, &[(0, 1)], &CalibrateOptions::default()).unwrap_err();
    assert!(e.to_string().contains("different markers"), "{e}");
    let mut h = ChaCha8Rng::seed_from_u64(9);
    let fresh: Vec<Vec<f64>> = (0..40).map(|_| random_config(&mut h, &nominal)).collect();
    let err = |r: &Robot, m: usize| {
        let mut ss = 0.0;
        let mut n = 0;
        for a in 0..fresh.len() {
            for b in a + 1..fresh.len() {
                let d = |x: &Robot| (x.marker_at(&fresh[b], m) - x.marker_at(&fresh[a], m)).norm();
                ss += (d(r) - d(&truth)).powi(2);
                n += 1;
            }
        }
        (ss / n as f64).sqrt()
    };
    let (e_nom, e_all, e_alone) = (err(&nominal, 0), err(&all.robot, 0), err(&alone.robot, 0));
    eprintln!(
        "UR-like, 24 poses: tool-marker held-out RMS nominal {e_nom:.4} mm, three markers {e_all:.4} mm, tool alone {e_alone:.4} mm; rank {} vs {}; other markers {:.4}, {:.4} mm",
        all.identification.rank,
        alone.identification.rank,
        err(&all.robot, 1),
        err(&all.robot, 2)
    );
    let ratio = all.accuracy.predicted_rms / all.accuracy.calibrated_rms;
    eprintln!(
        "three markers: predicted {:.4} mm, cross-validated {:.4} mm (ratio {ratio:.2}); tool alone: predicted {:.4}, cross-validated {:.4}",
        all.accuracy.predicted_rms,
        all.accuracy.calibrated_rms,
        alone.accuracy.predicted_rms,
        alone.accuracy.calibrated_rms
    );
    assert!(all.accuracy.improved);
    // the markers of a pose share its positioning error: the prediction counts it once
    assert!(
        (1.0 / 1.5..=1.5).contains(&ratio),
        "predicted / cross-validated {ratio:.2}"
    );
    assert!(e_all <= 1.2 * e_alone, "{e_all} vs {e_alone}");
    assert!(err(&all.robot, 1) < e_nom / 5.0 && err(&all.robot, 2) < e_nom / 5.0);
    // the calibrated robot keeps its markers through robot.toml
    let back = Robot::from_toml_str(&all.robot.to_toml_string()).unwrap();
    assert_eq!(back.marker_names(), ["tool", "smr2", "smr3"]);
    assert!((back.marker_point(2) - all.robot.marker_point(2)).norm() < 1e-9);
}

/// Issue 10, identifiability and planning know markers and stations: `analyze` and
/// `planning::plan` measure every marker point in each pair, and a plan split into stations
/// pairs scans only within a station. Each rank is checked against this file's finite
/// differences of the same measured rows.
#[test]
fn analysis_and_planning_measure_every_marker_within_each_station() {
    use calib::planning::{self, Layout, Pairing, PlanOptions};
    let robot = with_markers(&presets::ur_like());
    let tool = presets::ur_like();
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let generated = calib::pairs::generate(&robot, calib::Method::Random, 120, &mut rng);
    let rows: Vec<(Vec<f64>, Vec<f64>, usize)> = generated
        .iter()
        .flat_map(|p| (0..3).map(move |m| (p.a.clone(), p.b.clone(), m)))
        .collect();
    let a3 = calib::analyze(&robot, &generated);
    let a1 = calib::analyze(&tool, &generated);
    assert_eq!(a3.pairs, 360, "one row per pair and marker");
    assert_eq!(a3.rank, fd_rank(&robot, &rows));
    eprintln!(
        "UR-like, random pairs: tool alone rank {}, three markers {}",
        a1.rank, a3.rank
    );
    assert_eq!((a1.rank, a3.rank), (19, 27));

    for frames in [1, 2, 3] {
        let opts = PlanOptions {
            scans: 12,
            candidates: 60,
            frames,
            seed: 4,
            ..PlanOptions::default()
        };
        let plan = planning::plan(&robot, &opts).unwrap();
        let layout = Layout {
            pairing: Pairing::All,
            frames,
            scans: 12,
        };
        let pairs = layout.index_pairs(12);
        // consecutive blocks, pairs never across stations
        assert!(pairs
            .iter()
            .all(|&(i, j)| layout.frame_of(i) == layout.frame_of(j)));
        let per_station = 12 / frames;
        assert_eq!(pairs.len(), frames * per_station * (per_station - 1) / 2);
        let c = &plan.configurations;
        let rows: Vec<(Vec<f64>, Vec<f64>, usize)> = pairs
            .iter()
            .flat_map(|&(i, j)| (0..3).map(move |m| (c[i].clone(), c[j].clone(), m)))
            .collect();
        let fd = fd_rank(&robot, &rows);
        eprintln!(
            "plan of 12 scans in {frames} station(s): {} rows, rank {} (fd {fd}), predicted RMS {:.4} mm",
            plan.indices.pairs, plan.indices.rank, plan.prediction.validation_rms
        );
        assert_eq!(plan.indices.pairs, 3 * pairs.len());
        assert_eq!(plan.indices.rank, fd);
        assert_eq!(plan.prediction.rank, fd);
    }
    // a station needs two scans
    let bad = PlanOptions {
        scans: 6,
        frames: 4,
        ..PlanOptions::default()
    };
    assert!(matches!(
        planning::plan(&robot, &bad),
        Err(planning::PlanError::BadFrames { .. })
    ));
}
