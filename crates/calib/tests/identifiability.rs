//! Ranks of the identification Jacobian: the analytic eq. (21) Jacobian with the crate's threshold
//! against an independent finite-difference Jacobian of exact forward kinematics and its own SVD.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
mod common;

use calib::model::{n_params, RIGID_MOTION_WORDS};
use calib::robot::{Joint, JointKind};
use calib::synthetic::{random_robot, random_robot_with};
use calib::{analyze, pairs, presets, Method, Pair, Robot};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Analyze `robot` under `method`; check the rank against finite differences and return it.
fn checked_rank(robot: &Robot, method: Method, n_pairs: usize, seed: u64) -> usize {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let ps: Vec<Pair> = pairs::generate(robot, method, n_pairs, &mut rng);
    let a = analyze(robot, &ps);
    let p = n_params(robot);
    assert_eq!(a.parameters, p);
    assert_eq!(a.singular_values.len(), p);
    // independent: central differences of exact FK distances, own SVD, plain relative threshold
    let fd = common::fd_jacobian(robot, &ps, 1e-3);
    let s = common::singular_values(&fd);
    let fd_rank = common::rank_pivoted(&fd, 1e-7);
    let what = format!("{} {}", robot.name, method.name());
    assert_eq!(
        a.rank, fd_rank,
        "{what}: analytic {:?} fd {:?}",
        a.singular_values, s
    );
    // the decision is not marginal: a wide gap around the threshold
    let s1 = a.singular_values[0];
    if let Some(k) = a.smallest_kept {
        assert!(
            k > 1e-5 * s1 && k > a.threshold,
            "{what}: smallest kept {k}"
        );
    }
    if let Some(d) = a.largest_dropped {
        assert!(
            d < 1e-12 * s1 && d <= a.threshold,
            "{what}: largest dropped {d}"
        );
    }
    // kept singular values agree with the finite-difference ones
    for (x, y) in a.singular_values.iter().zip(&s).take(a.rank) {
        assert!((x - y).abs() < 1e-6 * s1, "{what}: {x} vs {y}");
    }
    // distances never see the 6 rigid motions of the whole robot, nor a prismatic axis's
    // position (2 per prismatic joint): rank ≤ 4r + 2p + 3 − 6
    assert!(a.rank <= upper_bound(robot), "{what}");
    // one description per null dimension, the rigid motions first
    assert_eq!(
        a.null_directions.len(),
        p - a.rank,
        "{what}: {:?}",
        a.null_directions
    );
    assert_eq!(
        a.null_directions[..6],
        RIGID_MOTION_WORDS.map(String::from)[..],
        "{what}"
    );
    a.rank
}

#[test]
fn random_robots_all_methods_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for n in 2..=7 {
        let r = random_robot(&mut rng, n);
        let np = 8 * n_params(&r);
        let mut ranks = Vec::new();
        for m in Method::ALL {
            ranks.push((m, checked_rank(&r, m, np, 10 + n as u64)));
        }
        // generic robot, random pairs: everything but the rigid motions is identifiable
        let random = ranks.iter().find(|(m, _)| *m == Method::Random).unwrap().1;
        assert_eq!(random, 4 * n - 3, "{n}R random pairs");
        eprintln!(
            "{n}R: {}",
            ranks
                .iter()
                .map(|(m, k)| format!("{} {k}", m.name()))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
}

/// `4r + 2p + 3 − 6` for r revolute and p prismatic joints (one marker): the parameters that can
/// move a marker, less the rigid motions.
fn upper_bound(robot: &Robot) -> usize {
    let p = robot.joints.iter().filter(|j| j.is_prismatic()).count();
    4 * (robot.dof() - p) + 2 * p + 3 - 6
}

/// Issue 11: prismatic joints anywhere in a chain. Derivation: a prismatic screw is `(w, 0)` and
/// `Ad(g)(w, 0) = (R w, 0)`, so its 2 translation parameters have zero columns and its 2 rotations
/// tilt the direction; with the 6 rigid motions that leaves `4r + 2p − 3`. Checked here against
/// the finite-difference Jacobian, for random pairs and every measurement method.
#[test]
fn prismatic_robots_match_finite_differences() {
    use JointKind::{Prismatic as P, Revolute as R};
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut lines = Vec::new();
    for kinds in [
        vec![P, R, R, R, R, R, R],
        vec![R, R, P, R, R],
        vec![R, R, R, R, P],
        vec![P, P, R, R, R],
        vec![P, R, P, R, R, R],
    ] {
        let r = random_robot_with(&mut rng, &kinds);
        let np = 8 * n_params(&r);
        let mut ranks = Vec::new();
        for m in Method::ALL {
            ranks.push((m, checked_rank(&r, m, np, 30 + kinds.len() as u64)));
        }
        let random = ranks.iter().find(|(m, _)| *m == Method::Random).unwrap().1;
        assert_eq!(random, upper_bound(&r), "{} random pairs", r.name);
        lines.push(format!(
            "{} ({} params): {}",
            r.name,
            n_params(&r),
            ranks
                .iter()
                .map(|(m, k)| format!("{} {k}", m.name()))
                .collect::<Vec<_>>()
                .join(", ")
        ));
        // the two translations of each prismatic axis are named as unidentifiable
        let a = analyze(&r, &pairs::generate(&r, Method::Random, np, &mut rng));
        let named = a
            .null_directions
            .iter()
            .filter(|d| d.contains("a prismatic axis is a direction"))
            .count();
        assert_eq!(
            named,
            2 * kinds.iter().filter(|k| **k == P).count(),
            "{:?}",
            a.null_directions
        );
    }
    // the lift under a UR-like arm: the arm's parallel axes cost what they cost without the lift
    let lift = presets::lift_ur();
    let arm = presets::ur_like();
    let with = checked_rank(&lift, Method::Random, 8 * n_params(&lift), 5);
    let without = checked_rank(&arm, Method::Random, 8 * n_params(&arm), 5);
    lines.push(format!(
        "{}: random {with}; the arm alone {without}",
        lift.name
    ));
    for l in &lines {
        eprintln!("{l}");
    }
    assert!(
        with <= without + 2,
        "a lift adds at most its direction: {with} vs {without}"
    );
}

#[test]
fn youbot_all_methods_match_finite_differences() {
    let r = presets::youbot();
    let mut out = Vec::new();
    for m in Method::ALL {
        out.push(format!("{} {}", m.name(), checked_rank(&r, m, 200, 3)));
    }
    eprintln!("youBot: {}", out.join(", "));
}

fn revolute(name: &str, axis: [f64; 3], point: [f64; 3]) -> Joint {
    Joint {
        name: name.into(),
        kind: JointKind::Revolute,
        axis: Vector3::from(axis),
        point: Vector3::from(point),
        limits: None,
    }
}

#[test]
fn parallel_axis_robots_match_finite_differences() {
    // planar 3R: all axes along z, the marker moves in a plane
    let planar = Robot {
        name: "planar 3R".into(),
        joints: vec![
            revolute("p1", [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]),
            revolute("p2", [0.0, 0.0, 1.0], [300.0, 0.0, 0.0]),
            revolute("p3", [0.0, 0.0, 1.0], [550.0, 0.0, 0.0]),
        ],
        tool: Vector3::new(700.0, 0.0, 50.0),
        markers: Vec::new(),
    };
    // SCARA-like: z, z, then a vertical axis offset, then a horizontal wrist
    let scara = Robot {
        name: "SCARA-like 4R".into(),
        joints: vec![
            revolute("s1", [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]),
            revolute("s2", [0.0, 0.0, 1.0], [350.0, 0.0, 0.0]),
            revolute("s3", [0.0, 0.0, 1.0], [600.0, 0.0, 0.0]),
            revolute("s4", [1.0, 0.0, 0.0], [600.0, 0.0, -100.0]),
        ],
        tool: Vector3::new(650.0, 40.0, -180.0),
        markers: Vec::new(),
    };
    for r in [&planar, &scara] {
        let np = 8 * n_params(r);
        let mut out = Vec::new();
        for m in Method::ALL {
            out.push(format!("{} {}", m.name(), checked_rank(r, m, np, 4)));
        }
        eprintln!("{}: {}", r.name, out.join(", "));
    }
    // the planar robot loses more than the rigid motions even with random pairs
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let a = analyze(
        &planar,
        &pairs::generate(&planar, Method::Random, 100, &mut rng),
    );
    assert!(a.rank < 4 * 3 - 3, "planar rank {}", a.rank);
}

#[test]
fn analysis_is_deterministic_and_skips_zero_distance_pairs() {
    let r = presets::youbot();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut ps = pairs::generate(&r, Method::Combined, 60, &mut rng);
    let a = analyze(&r, &ps);
    ps.push(Pair {
        a: vec![0.0; 5],
        b: vec![0.0; 5],
    });
    let b = analyze(&r, &ps);
    assert_eq!(a.pairs, 60);
    assert_eq!(b.pairs, 60);
    assert_eq!(a, b);
}

/// Every named null direction really is invisible to exact distances: moving the robot along it
/// by h changes the distances only to second order (or not at all), while the best-determined
/// direction changes them to first order. Independent of the Jacobian: exact FK only.
#[test]
fn named_null_directions_are_invisible_to_exact_distances() {
    use calib::model::{column_scales, perturb};
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let cases: Vec<(Robot, Method)> = vec![
        (presets::youbot(), Method::RotateJoint),
        (presets::youbot(), Method::FromInitial),
        (presets::youbot(), Method::AdjacentLocked),
        (random_robot(&mut rng, 4), Method::RotateJoint),
        (random_robot(&mut rng, 5), Method::Random),
    ];
    for (robot, method) in cases {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let ps = pairs::generate(&robot, method, 120, &mut rng);
        let a = analyze(&robot, &ps);
        assert_eq!(a.null_vectors.len(), a.null_directions.len());
        let scales = column_scales(&robot);
        let change = |v: &[f64], h: f64| {
            // step of scaled length h along v
            let n = v
                .iter()
                .zip(&scales)
                .map(|(x, s)| (x / s).powi(2))
                .sum::<f64>()
                .sqrt();
            let k: Vec<f64> = v.iter().map(|x| x * h / n).collect();
            let moved = perturb(&robot, &k);
            ps.iter()
                .map(|p| {
                    let d0 = calib::predicted_distance(&robot, &p.a, &p.b);
                    (calib::predicted_distance(&moved, &p.a, &p.b) - d0).abs()
                })
                .fold(0.0f64, f64::max)
        };
        let h = 1e-2;
        for (w, v) in a.null_directions.iter().zip(&a.null_vectors) {
            let (c1, c2) = (change(v, h), change(v, h / 2.0));
            assert!(
                c1 < 1e-9 || c1 > 3.0 * c2,
                "{} {}: {w}: {c1} vs {c2} (not second order)",
                robot.name,
                method.name()
            );
            assert!(c1 < 1e-3, "{} {}: {w}: {c1}", robot.name, method.name());
        }
        // contrast: the best-determined direction is seen to first order
        let spec = calib::identifiability::Spectrum::new(calib::identifiability::scaled_jacobian(
            &robot, &ps,
        ));
        let top: Vec<f64> = spec
            .v
            .column(0)
            .iter()
            .zip(&scales)
            .map(|(x, s)| x * s)
            .collect();
        let (c1, c2) = (change(&top, h), change(&top, h / 2.0));
        assert!(c1 > 1e-3 && (c1 / c2 - 2.0).abs() < 0.1, "{c1} {c2}");
    }
}

#[test]
fn no_pairs_means_nothing_is_identifiable() {
    let r = presets::youbot();
    let a = analyze(&r, &[]);
    assert_eq!(a.rank, 0);
    assert_eq!(a.pairs, 0);
    assert_eq!(a.null_directions.len(), 23);
    assert_eq!(a.smallest_kept, None);
}
