//! How often the compliance family ([`calib::CalibrateOptions::gravity`]) is chosen, by the size
//! of the robot's joint compliance: the rule's false-alarm rate (no compliance) and its power,
//! on simulated sessions of two robots with masses (a UR10-sized arm, a youBot with made-up
//! masses) and of two sizes, and what the choice does to the error on fresh poses against the
//! geometry alone. Not a timing benchmark: `cargo bench -p calib --bench compliance_study`
//! prints the table docs/model.md section 8 records.
#![expect(
    clippy::unwrap_used,
    reason = "a study: a failed unwrap is its message"
)]
use calib::gravity::GravityModel;
use calib::synthetic::{perturbed, random_config};
use calib::{calibrate, presets, CalibrateOptions, Calibration, Robot, ScanCentre};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// The youBot with ~1 kg a link (not the UR-like masses the family was developed on).
fn youbot_gravity(robot: &Robot) -> GravityModel {
    let masses: Vec<f64> = (1..=robot.dof()).map(|k| 1.4 - 0.2 * k as f64).collect();
    calib::gravity::along_links(robot, &masses, Vector3::new(0.0, 8.0, 5.0))
}

/// The joint values the arm reaches under gravity with compliances `c` (every joint).
fn reached(truth: &Robot, g: &GravityModel, c: &[f64], theta: &[f64]) -> Vec<f64> {
    let all: Vec<usize> = (0..theta.len()).collect();
    g.deflected(truth, theta, &all, c)
}

fn main() {
    let robots = [
        (
            "UR10-like",
            presets::ur_like(),
            presets::ur_like_gravity(),
            1e-5,
        ),
        (
            "youBot",
            presets::youbot(),
            youbot_gravity(&presets::youbot()),
            2e-3,
        ),
    ];
    // the compliance of the loaded joints as a share of a reference size (UR-like 1e-5
    // rad/(N·m), ~1 mm at the marker; youBot 2e-3, ~1 mm under its ~1 N·m torques)
    let shares = [0.0, 0.01, 0.03, 0.1, 0.3, 1.0];
    println!("robot | scans | compliance (share) | chosen | fresh RMS, result / geometry alone: median | worst where chosen");
    for (name, nominal, gravity, reference) in &robots {
        for n in [30usize, 60] {
            for &share in &shares {
                let seeds = 20u64;
                let mut chosen = 0;
                let mut ratios = Vec::new();
                let mut worst_chosen = f64::NAN;
                for seed in 0..seeds {
                    let mut rng = ChaCha8Rng::seed_from_u64(7000 + seed);
                    let truth = perturbed(&mut rng, nominal, 1e-3, 0.5);
                    // every loaded joint compliant, the second twice as much as the first, …
                    let c: Vec<f64> = (0..nominal.dof())
                        .map(|j| share * reference * (1.0 + (j % 3) as f64) / 2.0)
                        .collect();
                    let joint = Normal::new(0.0, 0.002f64.to_radians()).unwrap();
                    let centre = Normal::new(0.0, 0.02).unwrap();
                    let scans: Vec<ScanCentre> = (0..n)
                        .map(|_| {
                            let theta = random_config(&mut rng, nominal);
                            let real: Vec<f64> =
                                theta.iter().map(|t| t + joint.sample(&mut rng)).collect();
                            let e = Vector3::from_fn(|_, _| centre.sample(&mut rng));
                            ScanCentre {
                                centre: truth.tool_point(&reached(&truth, gravity, &c, &real)) + e,
                                theta,
                                covariance: Matrix3::identity() * 4e-4,
                                frame: 0,
                                marker: 0,
                            }
                        })
                        .collect();
                    let pairs: Vec<(usize, usize)> = (0..n)
                        .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
                        .collect();
                    let with = |g: Option<GravityModel>| -> Calibration {
                        let opts = CalibrateOptions {
                            gravity: g,
                            ..CalibrateOptions::default()
                        };
                        calibrate(nominal, &scans, &pairs, &opts).unwrap()
                    };
                    let cal = with(Some(gravity.clone()));
                    let geo = with(None);
                    let was_chosen = cal.compliance.as_ref().is_some_and(|c| c.chosen);
                    chosen += usize::from(was_chosen);
                    let mut fresh = ChaCha8Rng::seed_from_u64(99);
                    let configs: Vec<Vec<f64>> = (0..30)
                        .map(|_| random_config(&mut fresh, nominal))
                        .collect();
                    let err = |f: &dyn Fn(&[f64]) -> Vector3<f64>| {
                        let mut ss = 0.0;
                        let mut k = 0;
                        for a in 0..configs.len() {
                            for b in a + 1..configs.len() {
                                let t =
                                    |q: &[f64]| truth.tool_point(&reached(&truth, gravity, &c, q));
                                let d = (f(&configs[b]) - f(&configs[a])).norm()
                                    - (t(&configs[b]) - t(&configs[a])).norm();
                                ss += d * d;
                                k += 1;
                            }
                        }
                        (ss / k as f64).sqrt()
                    };
                    let mine = err(&|q| cal.marker_at(q, 0));
                    let theirs = err(&|q| geo.marker_at(q, 0));
                    ratios.push(mine / theirs);
                    if was_chosen {
                        worst_chosen = worst_chosen.max(mine / theirs);
                    }
                }
                ratios.sort_by(f64::total_cmp);
                println!(
                    "{name} | {n} | {share} | {chosen}/{seeds} | {:.3} | {}",
                    ratios[ratios.len() / 2],
                    if worst_chosen.is_nan() {
                        "—".to_string()
                    } else {
                        format!("{worst_chosen:.3}")
                    }
                );
            }
        }
    }
}
