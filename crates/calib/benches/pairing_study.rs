//! How the accuracy of a calibration depends on the pairing: every pair against the random pair
//! graph of k partners a scan ([`calib::pairs::random_graph`]), on simulated sessions of several
//! robots (parallel axes, a prismatic joint, random 6R), judged against the true robot on fresh
//! poses. Not a timing benchmark: `cargo bench -p calib --bench pairing_study` prints the table
//! docs/model.md section 7 records.
#![expect(
    clippy::unwrap_used,
    reason = "a study: a failed unwrap is its message"
)]
use calib::calibrate::Observations;
use calib::synthetic::{perturbed, random_config, random_robot};
use calib::{calibrate, CalibrateOptions, Robot, ScanCentre};
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A simulated instrument session: `n` poses of `truth`, joint noise σθ (rad), isotropic
/// instrument noise σ (mm), one frame.
fn session(nominal: &Robot, truth: &Robot, n: usize, seed: u64) -> Vec<ScanCentre> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let joint = Normal::new(0.0, 0.003f64.to_radians()).unwrap();
    let instrument = Normal::new(0.0, 0.02).unwrap();
    (0..n)
        .map(|_| {
            let theta = random_config(&mut rng, nominal);
            let real: Vec<f64> = theta.iter().map(|t| t + joint.sample(&mut rng)).collect();
            let noise = Vector3::from_fn(|_, _| instrument.sample(&mut rng));
            ScanCentre {
                centre: truth.tool_point(&real) + noise,
                theta,
                covariance: Matrix3::zeros(),
                frame: 0,
                marker: 0,
            }
        })
        .collect()
}

/// Distance RMS (mm) of `model` against `truth` on 3000 pairs of fresh random poses.
fn fresh_error(nominal: &Robot, model: &Robot, truth: &Robot) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(999);
    let mut ss = 0.0;
    let n = 3000;
    for _ in 0..n {
        let a = random_config(&mut rng, nominal);
        let b = random_config(&mut rng, nominal);
        let d = |r: &Robot| (r.tool_point(&b) - r.tool_point(&a)).norm();
        ss += (d(model) - d(truth)).powi(2);
    }
    (ss / n as f64).sqrt()
}

fn all_pairs(n: usize) -> Vec<(usize, usize)> {
    (0..n)
        .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
        .collect()
}

fn main() {
    let robots: Vec<(&str, Robot)> = vec![
        ("UR-like (axes 2-4 parallel)", calib::presets::ur_like()),
        ("youBot", calib::presets::youbot()),
        ("UR-like on a lift (prismatic)", calib::presets::lift_ur()),
        (
            "random 6R",
            random_robot(&mut ChaCha8Rng::seed_from_u64(21), 6),
        ),
    ];
    let ks = [4usize, 10, 20, 40, 80];
    let seeds = [1u64, 2, 3, 4, 5];
    println!(
        "| robot | poses | fit | pairs | fresh distance RMS (mm, mean of {} seeds) | vs best |",
        seeds.len()
    );
    println!("| --- | --- | --- | --- | --- | --- |");
    for (name, nominal) in &robots {
        for &n in &[300usize, 1500] {
            // (label, partners of the pair graph (None: every pair), observations)
            let mut rules: Vec<(String, Option<usize>, Observations)> = ks
                .iter()
                .map(|&k| {
                    (
                        format!("distances, random k={k}"),
                        Some(k),
                        Observations::Distances,
                    )
                })
                .collect();
            // what pairs = "auto" forms (the pipeline's rule: about 30 000 pairs, k ≥ 20)
            let auto = (2 * 30_000 / n).max(20);
            let auto = auto - auto % 2;
            if !ks.contains(&auto) {
                rules.push((
                    format!("distances, random k={auto} (auto)"),
                    Some(auto),
                    Observations::Distances,
                ));
            } else if let Some(r) = rules.iter_mut().find(|r| r.1 == Some(auto)) {
                r.0.push_str(" (auto)");
            }
            if n <= 300 {
                rules.push(("distances, all pairs".into(), None, Observations::Distances));
            }
            rules.push(("positions".into(), Some(10), Observations::Positions));
            let mut rows: Vec<(String, usize, f64)> = Vec::new();
            for (label, k, observations) in rules {
                let (mut err, mut pairs) = (0.0, 0);
                for &seed in &seeds {
                    let mut rng = ChaCha8Rng::seed_from_u64(seed * 1000 + n as u64);
                    let offsets: Vec<f64> = nominal
                        .joints
                        .iter()
                        .map(|_| rng.random_range(-0.3f64..0.3).to_radians())
                        .collect();
                    let truth = perturbed(&mut rng, nominal, 0.4f64.to_radians(), 1.0)
                        .with_home_offsets(&offsets);
                    let scans = session(nominal, &truth, n, seed);
                    let fit_pairs = match k {
                        Some(k) => {
                            let keys: Vec<u64> = (0..n as u64)
                                .map(|i| calib::pairs::mix64(i ^ (seed << 32)))
                                .collect();
                            calib::pairs::random_graph(&keys, k)
                        }
                        None => all_pairs(n),
                    };
                    pairs = if observations == Observations::Positions {
                        0
                    } else {
                        fit_pairs.len()
                    };
                    let opts = CalibrateOptions {
                        observations,
                        ..CalibrateOptions::default()
                    };
                    let cal = calibrate(nominal, &scans, &fit_pairs, &opts).unwrap();
                    err += fresh_error(nominal, &cal.robot, &truth);
                }
                rows.push((label, pairs, err / seeds.len() as f64));
            }
            let best = rows.iter().map(|r| r.2).fold(f64::INFINITY, f64::min);
            for (label, pairs, err) in rows {
                let pairs = if pairs == 0 {
                    "–".to_string()
                } else {
                    pairs.to_string()
                };
                println!(
                    "| {name} | {n} | {label} | {pairs} | {err:.4} | {:.3}× |",
                    err / best
                );
            }
        }
    }
}
