//! The compliance family (`CalibrateOptions::gravity`): joint compliance under gravity recovered
//! within its σ and predicting fresh poses like an identification that knows the true model, and
//! not chosen when the robot has none (docs/model.md section 8).
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use calib::calibrate::{calibrate, CalibrateOptions, Calibration, ScanCentre};
use calib::compensate::{compensate, compensate_deflected, rigid_fit_rms, CompensateOptions};
use calib::gravity::GravityModel;
use calib::synthetic::{perturbed, random_config};
use calib::{presets, Robot};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A robot as it is: its geometry, its bodies, and each joint's compliance (rad/(N·m)).
struct Truth {
    robot: Robot,
    gravity: GravityModel,
    compliance: Vec<f64>,
}

impl Truth {
    /// The joint values the arm really has when commanded to `theta` (gravity deflects them).
    fn reached(&self, theta: &[f64]) -> Vec<f64> {
        let all: Vec<usize> = (0..theta.len()).collect();
        self.gravity
            .deflected(&self.robot, theta, &all, &self.compliance)
    }

    fn marker(&self, theta: &[f64]) -> Vector3<f64> {
        self.robot.tool_point(&self.reached(theta))
    }

    /// The scans with the joint values the arm really had: what an identification that knows
    /// the true deflections fits.
    fn deflected_scans(&self, scans: &[ScanCentre]) -> Vec<ScanCentre> {
        scans
            .iter()
            .map(|s| ScanCentre {
                theta: self.reached(&s.theta),
                ..s.clone()
            })
            .collect()
    }
}

fn scans(
    truth: &Truth,
    nominal: &Robot,
    n: usize,
    sigma: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<ScanCentre> {
    let noise = Normal::new(0.0, sigma).unwrap();
    (0..n)
        .map(|_| {
            let theta = random_config(rng, nominal);
            let e = Vector3::new(noise.sample(rng), noise.sample(rng), noise.sample(rng));
            ScanCentre {
                centre: truth.marker(&theta) + e,
                theta,
                covariance: Matrix3::identity() * sigma * sigma,
                frame: 0,
                marker: 0,
            }
        })
        .collect()
}

fn all_pairs(n: usize) -> Vec<(usize, usize)> {
    (0..n)
        .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
        .collect()
}

/// Distance RMS over pairs of fresh configurations of `predict` against the truth.
fn fresh_rms(
    truth: &Truth,
    nominal: &Robot,
    predict: impl Fn(&[f64]) -> Vector3<f64>,
    rng: &mut ChaCha8Rng,
) -> f64 {
    let configs: Vec<Vec<f64>> = (0..40).map(|_| random_config(rng, nominal)).collect();
    let (p, t): (Vec<_>, Vec<_>) = configs
        .iter()
        .map(|c| (predict(c), truth.marker(c)))
        .unzip();
    let mut ss = 0.0;
    let pairs = all_pairs(configs.len());
    for &(a, b) in &pairs {
        ss += ((p[b] - p[a]).norm() - (t[b] - t[a]).norm()).powi(2);
    }
    (ss / pairs.len() as f64).sqrt()
}

fn calibrate_with(
    nominal: &Robot,
    scans: &[ScanCentre],
    gravity: Option<GravityModel>,
) -> Calibration {
    let opts = CalibrateOptions {
        gravity,
        ..CalibrateOptions::default()
    };
    calibrate(nominal, scans, &all_pairs(scans.len()), &opts).unwrap()
}

/// A UR10-sized arm whose shoulder and elbow give 1e-5 and 2e-5 rad/(N·m) (stiffness 1e5 and
/// 5e4 N·m/rad: ~1–2 mm at the marker): the family is chosen, each coefficient is within 4σ
/// of the truth (σ is honest, `plans_with_masses_inform_compliance_and_predict_its_sigma`
/// checks its scale over draws: at 3σ, eight coefficients would fail by chance in 2% of
/// sessions), and fresh poses are predicted within 1.2× of a geometric identification that is
/// given the true deflections.
#[test]
fn compliance_is_recovered_within_its_sigma_and_predicts_like_the_true_model() {
    let nominal = presets::ur_like();
    let gravity = presets::ur_like_gravity();
    for seed in [3u64, 17] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let truth = Truth {
            robot: perturbed(&mut rng, &nominal, 1e-3, 0.5),
            gravity: gravity.clone(),
            compliance: vec![0.0, 1e-5, 2e-5, 0.0, 0.0, 0.0],
        };
        let scans = scans(&truth, &nominal, 40, 0.02, &mut rng);
        let cal = calibrate_with(&nominal, &scans, Some(gravity.clone()));
        let c = cal.compliance.as_ref().expect("loaded joints");
        eprintln!(
            "seed {seed}: joints {:?} c {:?} σ {:?}; cv {:?} vs geometry {:.4} (se {:.2e})",
            c.joints, c.coefficients, c.std, c.cv_rms, c.geometric_rms, c.se
        );
        assert!(c.chosen, "compliance chosen");
        for ((&j, &v), &s) in c.joints.iter().zip(&c.coefficients).zip(&c.std) {
            let t = truth.compliance[j];
            assert!(
                s > 0.0 && (v - t).abs() <= 4.0 * s,
                "joint {j}: {v:e} ± {s:e} vs {t:e}"
            );
        }
        // the reference: the true deflections given, the geometry identified
        let known = truth.deflected_scans(&scans);
        let reference = calibrate_with(&nominal, &known, None);
        let mut r1 = ChaCha8Rng::seed_from_u64(seed + 1000);
        let mine = fresh_rms(&truth, &nominal, |t| cal.marker_at(t, 0), &mut r1);
        let mut r2 = ChaCha8Rng::seed_from_u64(seed + 1000);
        let refd = fresh_rms(
            &truth,
            &nominal,
            |t| reference.robot.tool_point(&truth.reached(t)),
            &mut r2,
        );
        let mut r3 = ChaCha8Rng::seed_from_u64(seed + 1000);
        let geometric = calibrate_with(&nominal, &scans, None);
        let geo = fresh_rms(&truth, &nominal, |t| geometric.robot.tool_point(t), &mut r3);
        eprintln!("seed {seed}: fresh RMS compliance {mine:.4}, true model {refd:.4}, geometry only {geo:.4} mm");
        assert!(mine <= 1.2 * refd, "{mine} vs {refd}");
        assert!(mine < geo, "{mine} vs geometry {geo}");

        // compensated targets: commanded so that the deflected arm lands where the nominal
        // meant (after one rigid fit of the base, which distances leave free)
        let c = cal.compliance.as_ref().unwrap();
        let reached = |t: &[f64]| c.theta(t);
        let opts = CompensateOptions::for_robot(&nominal);
        let mut rt = ChaCha8Rng::seed_from_u64(seed + 2000);
        let targets: Vec<Vec<f64>> = (0..20).map(|_| random_config(&mut rt, &nominal)).collect();
        let intended: Vec<Vector3<f64>> = targets.iter().map(|t| nominal.tool_point(t)).collect();
        let (mut landed, mut geometric_only) = (Vec::new(), Vec::new());
        for t in &targets {
            let k = compensate_deflected(&nominal, &cal.robot, &reached, t, &opts);
            assert!(k.converged, "{k:?}");
            landed.push(truth.marker(&k.theta));
            let g = compensate(&nominal, &geometric.robot, t, &opts);
            geometric_only.push(truth.marker(&g.theta));
        }
        let (_, _, landed_rms) = rigid_fit_rms(&landed, &intended);
        let (_, _, geometric_rms) = rigid_fit_rms(&geometric_only, &intended);
        eprintln!("seed {seed}: compensated targets miss by {landed_rms:.4} mm (geometry only {geometric_rms:.4})");
        assert!(landed_rms <= 2.0 * refd.max(mine), "{landed_rms} vs {mine}");
        assert!(
            landed_rms < geometric_rms / 3.0,
            "{landed_rms} vs {geometric_rms}"
        );
    }
}

/// The planner given the robot's masses (`PlanOptions::gravity`, `pipeline plan --compliance`)
/// on the UR10-sized arm, 30 of 150 candidates, 8 simulated sessions of each plan (other
/// geometries and noise, shoulder 1e-5 and elbow 2e-5 rad/(N·m), 20 µm centres, 0.001° joints):
/// the compliance σ the planner predicts, the σ the calibration reports and the spread of the
/// estimates over the sessions agree, and the plan that knows the masses gives the loaded
/// joints a smaller σ than the geometry's own plan at no cost to the geometric prediction.
#[test]
fn plans_with_masses_inform_compliance_and_predict_its_sigma() {
    use calib::planning::{self, Layout, PlanOptions};
    let nominal = presets::ur_like();
    let gravity = presets::ur_like_gravity();
    let compliance = [0.0, 1e-5, 2e-5, 0.0, 0.0, 0.0];
    let base = PlanOptions {
        scans: 30,
        candidates: 150,
        noise_sigma: 0.02,
        ..PlanOptions::default()
    };
    let layout = Layout::single(base.pairing, base.scans);
    let noise = (base.noise_sigma, base.joint_sigma);
    let mut z = Vec::new();
    let mut predicted = Vec::new();
    let mut geometric = Vec::new();
    for with_masses in [false, true] {
        let opts = PlanOptions {
            gravity: with_masses.then(|| gravity.clone()),
            ..base.clone()
        };
        let plan = planning::plan(&nominal, &opts).unwrap();
        let configs = &plan.configurations;
        // both plans judged by the same model: geometry and compliance
        let p = planning::predict_loaded(
            &nominal,
            configs,
            layout,
            noise,
            &plan.validation,
            Some(&gravity),
        );
        assert_eq!(p.compliance_joints, vec![1, 2, 3, 4]);
        let g = planning::predict_in(
            &nominal,
            configs,
            layout,
            noise.0,
            noise.1,
            &plan.validation,
        );
        geometric.push(g.validation_rms);
        let mut reported = vec![0.0; 2];
        for draw in 0..8u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(500 + draw);
            let truth = Truth {
                robot: perturbed(&mut rng, &nominal, 1e-3, 0.5),
                gravity: gravity.clone(),
                compliance: compliance.to_vec(),
            };
            let n = Normal::new(0.0, 1.0).unwrap();
            let scans: Vec<ScanCentre> = configs
                .iter()
                .map(|t| {
                    let reached: Vec<f64> =
                        t.iter().map(|x| x + noise.1 * n.sample(&mut rng)).collect();
                    let e =
                        Vector3::new(n.sample(&mut rng), n.sample(&mut rng), n.sample(&mut rng));
                    ScanCentre {
                        centre: truth.marker(&reached) + e * noise.0,
                        theta: t.clone(),
                        covariance: Matrix3::identity() * noise.0 * noise.0,
                        frame: 0,
                        marker: 0,
                    }
                })
                .collect();
            let cal = calibrate_with(&nominal, &scans, Some(gravity.clone()));
            let c = cal.compliance.as_ref().unwrap();
            assert!(c.chosen, "draw {draw}: compliance chosen");
            assert_eq!(c.joints, p.compliance_joints);
            // the shoulder and the elbow (the wrists' compliance is 0, their σ 10²–10⁴ larger)
            for k in 0..2 {
                z.push((c.coefficients[k] - compliance[c.joints[k]]) / c.std[k]);
                reported[k] += c.std[k] / p.compliance_std[k] / 8.0;
            }
        }
        eprintln!(
            "masses {with_masses}: predicted σ {:?}, reported / predicted {reported:?}, geometric validation {:.5} mm",
            p.compliance_std, g.validation_rms
        );
        for r in reported {
            assert!((0.67..1.5).contains(&r), "reported σ {r}× the planner's");
        }
        predicted.push(p.compliance_std);
    }
    let rms_z = (z.iter().map(|x| x * x).sum::<f64>() / z.len() as f64).sqrt();
    eprintln!(
        "errors / reported σ: RMS {rms_z:.2} over {} ({z:.2?})",
        z.len()
    );
    assert!(
        (0.5..1.6).contains(&rms_z),
        "errors are {rms_z}× the reported σ"
    );
    assert!(z.iter().all(|x| x.abs() < 4.0), "{z:?}");
    for (k, (geometry_plan, masses_plan)) in predicted[0].iter().zip(&predicted[1]).enumerate() {
        assert!(
            masses_plan < geometry_plan,
            "loaded joint {k}: σ {masses_plan:e} vs the geometry's plan {geometry_plan:e}"
        );
    }
    assert!(
        geometric[1] <= 1.02 * geometric[0],
        "geometric prediction {geometric:?}"
    );
}

/// Masses for the youBot arm (made up, ~1 kg a link; not the ones the family was developed on).
fn youbot_gravity(robot: &Robot) -> GravityModel {
    let masses: Vec<f64> = (1..=robot.dof()).map(|k| 1.4 - 0.2 * k as f64).collect();
    calib::gravity::along_links(robot, &masses, Vector3::new(0.0, 8.0, 5.0))
}

/// Robots without compliance (a UR10-sized arm and a youBot, 20 seeds each, 30 scans, centre
/// noise 20 µm and joint noise 0.002°): the family is chosen in at most 5% of the 40 sessions
/// (1 measured), and where it is, fresh poses are worse than the geometry's by less than the
/// centres' noise (measured: 33 against 24 µm).
#[test]
fn compliance_is_rarely_chosen_when_the_robot_has_none() {
    let mut chosen = 0;
    let mut runs = 0;
    let mut worse: Vec<f64> = Vec::new();
    for (nominal, gravity) in [
        (presets::ur_like(), presets::ur_like_gravity()),
        (presets::youbot(), youbot_gravity(&presets::youbot())),
    ] {
        for seed in 0..20u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
            let truth = Truth {
                robot: perturbed(&mut rng, &nominal, 1e-3, 0.5),
                gravity: gravity.clone(),
                compliance: vec![0.0; nominal.dof()],
            };
            let jn = Normal::new(0.0, 0.002f64.to_radians()).unwrap();
            let mut scans = scans(&truth, &nominal, 30, 0.02, &mut rng);
            for s in &mut scans {
                // the commanded angles the table gives, off the reached ones by the joint noise
                s.theta.iter_mut().for_each(|t| *t += jn.sample(&mut rng));
            }
            let cal = calibrate_with(&nominal, &scans, Some(gravity.clone()));
            let c = cal.compliance.as_ref().expect("loaded joints");
            runs += 1;
            if c.chosen {
                chosen += 1;
                let geometric = calibrate_with(&nominal, &scans, None);
                let mut r1 = ChaCha8Rng::seed_from_u64(seed + 5000);
                let mine = fresh_rms(&truth, &nominal, |t| cal.marker_at(t, 0), &mut r1);
                let mut r2 = ChaCha8Rng::seed_from_u64(seed + 5000);
                let geo = fresh_rms(&truth, &nominal, |t| geometric.robot.tool_point(t), &mut r2);
                eprintln!(
                    "{} seed {seed}: chosen; fresh {mine:.4} vs geometry {geo:.4} mm",
                    nominal.name
                );
                worse.push(mine / geo);
                // a false alarm fits noise: it may cost at most the centres' noise (20 µm)
                assert!(mine <= geo + 0.02, "{mine} vs {geo}");
            }
        }
    }
    eprintln!("compliance chosen in {chosen} of {runs} sessions without compliance; fresh ratios {worse:?}");
    assert!(chosen * 20 <= runs, "{chosen} of {runs}");
}

/// Single-joint sweeps are found from the joint values and left out whole by the sweep folds;
/// on a compliant arm scanned mostly in sweeps (as many real data sets are) the family is still
/// chosen, and on the sweep folds it predicts the left-out sweeps better than the geometry.
#[test]
fn sweeps_are_left_out_whole_and_compliance_still_predicts_them() {
    use calib::calibrate::{fold_assignment, fold_assignment_grouped, sweep_groups};
    let nominal = presets::ur_like();
    let gravity = presets::ur_like_gravity();
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let truth = Truth {
        robot: perturbed(&mut rng, &nominal, 1e-3, 0.5),
        gravity: gravity.clone(),
        compliance: vec![0.0, 1e-5, 2e-5, 0.0, 0.0, 0.0],
    };
    // five sweeps of 8 scans (joints 2, 3, 4, 2, 5 from random starts), then 10 random scans
    let mut thetas: Vec<Vec<f64>> = Vec::new();
    for &j in &[1usize, 2, 3, 1, 4] {
        let start = random_config(&mut rng, &nominal);
        for k in 0..8 {
            let mut t = start.clone();
            t[j] += -1.2 + 0.3 * k as f64;
            thetas.push(t);
        }
    }
    for _ in 0..10 {
        thetas.push(random_config(&mut rng, &nominal));
    }
    let sweeps = sweep_groups(&thetas);
    for s in 0..5 {
        assert_eq!(
            sweeps.iter().filter(|g| **g == Some(s)).count(),
            8,
            "{sweeps:?}"
        );
    }
    assert!(sweeps[40..].iter().all(Option::is_none), "{sweeps:?}");
    let pairs = all_pairs(thetas.len());
    let grouped = fold_assignment_grouped(&thetas, 5, &pairs, &sweeps);
    let plain = fold_assignment(&thetas, 5, &pairs);
    for s in 0..5 {
        let folds: std::collections::BTreeSet<Option<usize>> = (0..40)
            .filter(|&i| sweeps[i] == Some(s))
            .map(|i| grouped[i])
            .collect();
        assert_eq!(folds.len(), 1, "sweep {s} in one fold: {grouped:?}");
    }
    assert!(
        (0..8)
            .map(|i| plain[i])
            .collect::<std::collections::BTreeSet<_>>()
            .len()
            > 1
    );
    // the same fold assignment as before for scans without groups
    assert_eq!(fold_assignment_grouped(&thetas, 5, &pairs, &[]), plain);

    let noise = Normal::new(0.0, 0.02).unwrap();
    let scans: Vec<ScanCentre> = thetas
        .iter()
        .map(|t| ScanCentre {
            centre: truth.marker(t) + Vector3::from_fn(|_, _| noise.sample(&mut rng)),
            theta: t.clone(),
            covariance: Matrix3::identity() * 4e-4,
            frame: 0,
            marker: 0,
        })
        .collect();
    let cal = calibrate_with(&nominal, &scans, Some(gravity));
    let c = cal.compliance.as_ref().unwrap();
    let sf = c.sweep_folds.as_ref().expect("sweeps found");
    eprintln!(
        "sweep folds: {sf:?}; scan folds: family {:?}, geometry {:.4}",
        c.cv_rms, c.geometry_rms
    );
    assert_eq!((sf.sweeps, sf.scans), (5, 40));
    assert!(c.chosen, "{c:?}");
    assert!(sf.family_rms.unwrap() < 0.5 * sf.geometry_rms, "{sf:?}");
}

/// Without the robot's masses: made-up ones along the links (`gravity::along_links`, 1 kg a
/// link; `[gravity] compliance = "links"`) give each loaded joint a gravity-shaped term whose
/// scale the compliance absorbs. On the UR10-sized arm with its real masses and compliance (four
/// seeds), the family on made-up masses is chosen and predicts fresh poses at least 3× better
/// than the geometry alone (measured 5–7×; the real masses do 4–6× better still).
#[test]
fn made_up_masses_give_a_gravity_shaped_term() {
    let nominal = presets::ur_like();
    let gravity = presets::ur_like_gravity();
    let made_up = calib::gravity::along_links(&nominal, &[1.0; 6], Vector3::zeros());
    for seed in [3u64, 17, 29, 41] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let truth = Truth {
            robot: perturbed(&mut rng, &nominal, 1e-3, 0.5),
            gravity: gravity.clone(),
            compliance: vec![0.0, 1e-5, 2e-5, 0.0, 0.0, 0.0],
        };
        let scans = scans(&truth, &nominal, 40, 0.02, &mut rng);
        let cal = calibrate_with(&nominal, &scans, Some(made_up.clone()));
        let known = truth.deflected_scans(&scans);
        let reference = calibrate_with(&nominal, &known, None);
        let real = calibrate_with(&nominal, &scans, Some(gravity.clone()));
        let fresh = |f: &dyn Fn(&[f64]) -> Vector3<f64>| {
            let mut r = ChaCha8Rng::seed_from_u64(seed + 1000);
            fresh_rms(&truth, &nominal, f, &mut r)
        };
        let mine = fresh(&|t| cal.marker_at(t, 0));
        let with_real = fresh(&|t| real.marker_at(t, 0));
        let refd = fresh(&|t| reference.robot.tool_point(&truth.reached(t)));
        let geometric = calibrate_with(&nominal, &scans, None);
        let geo = fresh(&|t| geometric.robot.tool_point(t));
        let c = cal.compliance.as_ref().unwrap();
        eprintln!(
            "seed {seed}: {} {:?}; fresh RMS made-up masses {mine:.4}, real masses {with_real:.4}, true model {refd:.4}, geometry only {geo:.4} mm",
            cal.family.name(),
            c.joints
        );
        assert_eq!(cal.family, calib::Family::GeometryCompliance, "seed {seed}");
        assert!(mine < geo / 3.0, "seed {seed}: {mine} vs geometry {geo}");
        assert!(
            with_real <= mine,
            "seed {seed}: real masses {with_real} vs {mine}"
        );
    }
    // the same arm without compliance: the made-up term is rarely taken (at most 1 of 20)
    let mut chosen = 0;
    for seed in 0..20u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(900 + seed);
        let truth = Truth {
            robot: perturbed(&mut rng, &nominal, 1e-3, 0.5),
            gravity: gravity.clone(),
            compliance: vec![0.0; 6],
        };
        let scans = scans(&truth, &nominal, 30, 0.02, &mut rng);
        let cal = calibrate_with(&nominal, &scans, Some(made_up.clone()));
        chosen += usize::from(cal.family == calib::Family::GeometryCompliance);
    }
    eprintln!("no compliance, made-up masses: chosen in {chosen} of 20");
    assert!(chosen <= 1, "chosen in {chosen} of 20");
}
