//! Issue 44: the self-report and the model choice on sessions of every shape. Each test
//! simulates a session and then a fresh session of the same shape: new poses, with the same
//! noise and the same setup. It scores every family's model on the fresh session's comparable
//! pairs. Three things must hold:
//!
//! - the cross-validated RMS the calibration reports is within 1.5× of the chosen model's RMS on
//!   the fresh session;
//! - the chosen family is the one that does best there, within 10% (near-ties);
//! - the chosen model is never worse than the nominal there.
//!
//! Nothing is compared with a pinned number. Every expectation comes from the fresh session.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use calib::calibrate::GroupKind;
use calib::calibrate::{calibrate, CalibrateOptions, Calibration, Family, ScanCentre, Status};
use calib::synthetic::{perturbed, random_config};
use calib::{presets, Comparable, Robot};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// How one scan is measured: the true robot at the reached joint values, carried into the
/// scan's frame (`frame_from_base`), with centre noise.
struct Sim {
    truth: Robot,
    joint_sigma: f64,
    centre_sigma: f64,
    /// joint-zero errors: the robot is where the truth puts `θ + zero` (empty: none)
    zero: Vec<f64>,
}

impl Sim {
    /// A real robot: axes off by up to 1 mrad and 0.5 mm, 0.003° of joint noise, 20 µm of centre
    /// noise.
    fn with_real_errors(rng: &mut ChaCha8Rng, nominal: &Robot) -> Sim {
        Sim {
            truth: perturbed(rng, nominal, 1e-3, 0.5),
            joint_sigma: 0.003f64.to_radians(),
            centre_sigma: 0.02,
            zero: Vec::new(),
        }
    }

    fn scan(
        &self,
        rng: &mut ChaCha8Rng,
        theta: Vec<f64>,
        frame_from_base: &(Rotation3<f64>, Vector3<f64>),
        frame: usize,
        marker: usize,
    ) -> ScanCentre {
        let jn = Normal::new(0.0, self.joint_sigma.max(1e-300)).unwrap();
        let cn = Normal::new(0.0, self.centre_sigma.max(1e-300)).unwrap();
        let reached: Vec<f64> = theta
            .iter()
            .enumerate()
            .map(|(j, t)| t + jn.sample(rng) + self.zero.get(j).copied().unwrap_or(0.0))
            .collect();
        let p = self.truth.marker_at(&reached, marker);
        let (r, t) = frame_from_base;
        ScanCentre {
            theta,
            centre: r * p + t + Vector3::from_fn(|_, _| cn.sample(rng)),
            covariance: Matrix3::identity() * self.centre_sigma.powi(2),
            frame,
            marker,
        }
    }
}

/// A rigid motion a placement or a station away: up to 0.6 rad, 400 mm.
fn random_placement(rng: &mut ChaCha8Rng) -> (Rotation3<f64>, Vector3<f64>) {
    let mut u = || rng.random_range(-1.0..1.0);
    (
        Rotation3::from_euler_angles(0.6 * u(), 0.6 * u(), 0.6 * u()),
        Vector3::new(400.0 * u(), 400.0 * u(), 400.0 * u()),
    )
}

/// The distance RMS (mm) of `robot` on the comparable pairs of `scans`.
fn rms_on(robot: &Robot, scans: &[ScanCentre], rule: &Comparable) -> f64 {
    let (mut ss, mut n) = (0.0, 0usize);
    for a in 0..scans.len() {
        for b in a + 1..scans.len() {
            if !rule.allows(scans, a, b) {
                continue;
            }
            let measured = (scans[b].centre - scans[a].centre).norm();
            let m = scans[a].marker;
            let model =
                (robot.marker_at(&scans[b].theta, m) - robot.marker_at(&scans[a].theta, m)).norm();
            ss += (measured - model).powi(2);
            n += 1;
        }
    }
    assert!(n > 0, "the fresh session has comparable pairs");
    (ss / n as f64).sqrt()
}

/// The three checks of the module's documentation, on a fresh session; returns the chosen
/// model's and the nominal's fresh RMS.
fn check(
    what: &str,
    nominal: &Robot,
    cal: &Calibration,
    fresh: &[ScanCentre],
    rule: &Comparable,
) -> (f64, f64) {
    let chosen = rms_on(&cal.robot, fresh, rule);
    let nominal_fresh = rms_on(nominal, fresh, rule);
    let mut families = vec![(Family::Nominal, nominal_fresh)];
    if let Some(o) = &cal.offsets {
        families.push((Family::Offsets, rms_on(&o.robot, fresh, rule)));
    }
    families.push((
        Family::Geometry,
        rms_on(&cal.identification.robot, fresh, rule),
    ));
    let a = &cal.accuracy;
    eprintln!(
        "{what}: cv nominal {:.4} calibrated {:.4} ({:?}, improved {}, status {:?}); fresh: {families:?}; groups: {:?}",
        a.nominal_rms, a.calibrated_rms, cal.family, a.improved, a.status,
        cal.group_check.as_ref().map(|g| (g.kind, g.family, g.nominal_rms, g.family_rms, g.holds))
    );
    let best = families.iter().map(|f| f.1).fold(f64::INFINITY, f64::min);
    assert!(
        chosen <= 1.1 * best + 1e-6,
        "{what}: the chosen {:?} ({chosen:.4} mm on fresh poses) is not the family that wins there ({families:?})",
        cal.family
    );
    assert!(
        chosen <= nominal_fresh * 1.02 + 1e-6,
        "{what}: worse than the nominal on fresh poses: {chosen:.4} against {nominal_fresh:.4} mm"
    );
    // the self-report of the result: the calibrated model's when it is taken, else the nominal's
    let reported = if a.improved {
        a.calibrated_rms
    } else {
        a.nominal_rms
    };
    // single-joint sweeps: the scan folds interpolate within each sweep, and a sweep left out
    // whole takes its joint's only motion with it; the report gives both, and fresh sweeps
    // fall between them
    let (low, high) = match cal
        .group_check
        .as_ref()
        .filter(|g| g.kind == GroupKind::Sweeps)
    {
        Some(g) if a.improved => (reported.min(g.family_rms), reported.max(g.family_rms)),
        _ => (reported, reported),
    };
    assert!(
        low / 1.5 <= chosen && chosen <= 1.5 * high,
        "{what}: the self-report {low:.4}–{high:.4} mm is not within 1.5× of what fresh poses show ({chosen:.4} mm)"
    );
    (chosen, nominal_fresh)
}

/// A breadboard of sockets moved to several placements, all in the instrument's one frame:
/// the pairs are listed within each placement only (pairs.csv). Before issue 44 the folds scored
/// pairs across placements (distances that mean nothing) and reported hundreds of mm.
#[test]
fn placements_of_a_fixture_in_one_frame_are_compared_within_each() {
    for (name, nominal, seed) in [
        ("ur-like", presets::ur_like(), 44u64),
        ("youbot", presets::youbot(), 45),
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sim = Sim::with_real_errors(&mut rng, &nominal);
        let placements: Vec<_> = (0..4).map(|_| random_placement(&mut rng)).collect();
        let session = |rng: &mut ChaCha8Rng, per: usize| {
            let mut scans = Vec::new();
            let mut pairs = Vec::new();
            for p in &placements {
                let first = scans.len();
                for _ in 0..per {
                    let theta = random_config(rng, &nominal);
                    scans.push(sim.scan(rng, theta, p, 0, 0));
                }
                for a in first..scans.len() {
                    for b in a + 1..scans.len() {
                        pairs.push((a, b));
                    }
                }
            }
            (scans, pairs)
        };
        let (scans, pairs) = session(&mut rng, 9);
        let (fresh, fresh_pairs) = session(&mut rng, 6);
        let opts = CalibrateOptions {
            comparable: Comparable::joined_by(scans.len(), &pairs),
            ..CalibrateOptions::default()
        };
        let cal = calibrate(&nominal, &scans, &pairs, &opts).unwrap();
        // every left-out pair scored is one the listed pairs allow
        assert!(cal
            .held_out
            .iter()
            .all(|h| opts.comparable.allows(&scans, h.a, h.b)));
        let rule = Comparable::joined_by(fresh.len(), &fresh_pairs);
        let (chosen, nominal_fresh) = check(name, &nominal, &cal, &fresh, &rule);
        // real errors of 1 mrad and 0.5 mm: the calibration must be taken at 36 scans
        assert!(
            cal.accuracy.improved,
            "{name}: the calibration was not taken"
        );
        assert!(
            chosen < 0.5 * nominal_fresh,
            "{name}: {chosen} against {nominal_fresh}"
        );

        // the same session without the rule (every pair of the frame comparable, as before
        // issue 44): the folds score pairs across placements, and the guard marks the run
        let blind = calibrate(&nominal, &scans, &pairs, &CalibrateOptions::default()).unwrap();
        let a = &blind.accuracy;
        assert!(
            a.nominal_rms > 20.0 * cal.accuracy.nominal_rms,
            "{name}: the folds must have scored pairs across placements: {a:?}"
        );
        assert_eq!(a.status, Status::Defect, "{name}: {a:?}");
        assert!(
            a.defect
                .as_deref()
                .is_some_and(|d| d.contains("not comparable")),
            "{a:?}"
        );
        assert!(!a.improved && blind.family == Family::Nominal);
        assert_eq!(blind.robot.to_toml_string(), nominal.to_toml_string());
    }
}

/// The calibration on every pair of one frame and marker, with the default options.
fn calibrate_all_pairs(nominal: &Robot, scans: &[ScanCentre]) -> Calibration {
    let rule = Comparable::same_frame();
    let pairs: Vec<(usize, usize)> = (0..scans.len())
        .flat_map(|a| (a + 1..scans.len()).map(move |b| (a, b)))
        .filter(|&(a, b)| rule.allows(scans, a, b))
        .collect();
    calibrate(nominal, scans, &pairs, &CalibrateOptions::default()).unwrap()
}

/// Three instrument stations (frames), two markers on the tip: the groups the gain must hold on
/// are the frames, and the calibration is still taken at 36 scans (the power of the rule).
#[test]
fn stations_and_markers_keep_the_power_to_calibrate() {
    for (name, mut nominal, seed) in [
        ("ur-like", presets::ur_like(), 46u64),
        ("youbot", presets::youbot(), 47),
    ] {
        nominal.markers.push(calib::robot::Marker {
            name: "smr2".into(),
            point: nominal.tool + Vector3::new(30.0, -20.0, 10.0),
        });
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sim = Sim::with_real_errors(&mut rng, &nominal);
        let stations: Vec<_> = (0..3).map(|_| random_placement(&mut rng)).collect();
        let session = |rng: &mut ChaCha8Rng, per: usize| {
            let mut scans = Vec::new();
            for (f, st) in stations.iter().enumerate() {
                for _ in 0..per {
                    let theta = random_config(rng, &nominal);
                    // the second marker seen on every other pose
                    let markers = if scans.len() % 2 == 0 { 2 } else { 1 };
                    for m in 0..markers {
                        scans.push(sim.scan(rng, theta.clone(), st, f, m));
                    }
                }
            }
            scans
        };
        let scans = session(&mut rng, 12);
        let fresh = session(&mut rng, 8);
        let cal = calibrate_all_pairs(&nominal, &scans);
        let g = cal.group_check.as_ref().expect("three frames are groups");
        assert_eq!((g.kind, g.groups), (GroupKind::Frames, 3), "{name}");
        let (chosen, nominal_fresh) =
            check(name, &nominal, &cal, &fresh, &Comparable::same_frame());
        assert!(
            cal.accuracy.improved && g.holds,
            "{name}: the calibration was not taken: {g:?}"
        );
        assert!(
            chosen < 0.5 * nominal_fresh,
            "{name}: {chosen} against {nominal_fresh}"
        );
    }
}

/// Four single-joint sweeps in one frame with a drift between them: the robot's joint zeros
/// creep by 0.02° from one sweep to the next, and the true robot is otherwise the nominal. The
/// scans of a sweep predict each other, so folds of scans reward a model that follows the drift.
/// Left out whole, the sweeps show that it does not carry over, and the nominal stays. The same
/// sweeps without a drift but with real errors are calibrated.
#[test]
fn sweeps_that_disagree_keep_the_nominal_and_sweeps_that_agree_do_not() {
    let nominal = presets::ur_like();
    for (case, seed) in [
        ("drift", 48u64),
        ("drift", 49),
        ("real errors", 50),
        ("real errors", 51),
    ] {
        let drifting = case == "drift";
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let truth = if drifting {
            perturbed(&mut rng, &nominal, 1e-6, 1e-3)
        } else {
            perturbed(&mut rng, &nominal, 1e-3, 0.5)
        };
        let creep: Vec<f64> = (0..nominal.dof())
            .map(|_| rng.random_range(-1.0..1.0) * 0.02f64.to_radians())
            .collect();
        let here = (Rotation3::identity(), Vector3::zeros());
        // sweeps of joints 0, 1, 2, 4 from a random pose, 9 scans each, over most of the range
        let session = |rng: &mut ChaCha8Rng| {
            let mut scans = Vec::new();
            for (k, &j) in [0usize, 1, 2, 4].iter().enumerate() {
                let sim = Sim {
                    truth: truth.clone(),
                    joint_sigma: 0.002f64.to_radians(),
                    centre_sigma: 0.01,
                    // the drift: joint zeros k × creep off in sweep k
                    zero: if drifting {
                        creep.iter().map(|c| k as f64 * c).collect()
                    } else {
                        Vec::new()
                    },
                };
                let start = random_config(rng, &nominal);
                let (lo, hi) = nominal.limits_or_default(j);
                for s in 0..9 {
                    let mut theta = start.clone();
                    theta[j] = lo + (hi - lo) * (0.1 + 0.8 * s as f64 / 8.0);
                    scans.push(sim.scan(rng, theta, &here, 0, 0));
                }
            }
            scans
        };
        let scans = session(&mut rng);
        let fresh = session(&mut rng);
        let cal = calibrate_all_pairs(&nominal, &scans);
        let what = format!("{case}, seed {seed}");
        let g = cal.group_check.as_ref().expect("the sweeps are groups");
        assert_eq!((g.kind, g.groups), (GroupKind::Sweeps, 4), "{what}");
        let (chosen, nominal_fresh) =
            check(&what, &nominal, &cal, &fresh, &Comparable::same_frame());
        if !drifting {
            assert!(
                cal.accuracy.improved,
                "{what}: real errors must be calibrated: {g:?}"
            );
            assert!(
                chosen < 0.5 * nominal_fresh,
                "{what}: {chosen} against {nominal_fresh}"
            );
        }
    }
}
