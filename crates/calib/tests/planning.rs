//! Measurement planning (issue 6): limits, observability against random selections, the
//! predicted validation RMS against a Monte-Carlo simulation, determinism.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use calib::planning::{self, CandidateMethod, Criterion, Pairing, PlanError, PlanOptions};
use calib::synthetic::{perturbed, random_robot};
use calib::{identify, presets, IdentifyOptions, Measurement, Robot};
use nalgebra::Vector3;
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn within_margin(robot: &Robot, configs: &[Vec<f64>], margin: f64) {
    for c in configs {
        assert_eq!(c.len(), robot.dof());
        for (i, &t) in c.iter().enumerate() {
            let (lo, hi) = robot.limits_or_default(i);
            assert!(
                lo + margin <= t && t <= hi - margin,
                "joint {i}: {t} outside [{}, {}]",
                lo + margin,
                hi - margin
            );
        }
    }
}

#[test]
fn plans_and_candidates_stay_inside_the_limits_minus_the_margin() {
    let robot = presets::youbot();
    for method in CandidateMethod::ALL {
        for margin in [0.0, 5f64.to_radians(), 20f64.to_radians()] {
            let opts = PlanOptions {
                scans: 10,
                candidates: 40,
                method,
                margin,
                seed: 3,
                ..PlanOptions::default()
            };
            let cands = planning::candidates(&robot, &opts).unwrap();
            assert_eq!(cands.len(), 40);
            within_margin(&robot, &cands, margin);
            let plan = planning::plan(&robot, &opts).unwrap();
            assert_eq!(plan.configurations.len(), 10);
            within_margin(&robot, &plan.configurations, margin);
            within_margin(&robot, &plan.validation, margin);
            // every planned configuration is one of the candidates, none twice
            for (i, c) in plan.configurations.iter().enumerate() {
                assert!(cands.contains(c));
                assert!(!plan.configurations[..i].contains(c));
            }
        }
    }
    // the youBot's a2 spans 155°: a margin of 80° leaves nothing
    let err = planning::plan(
        &robot,
        &PlanOptions {
            margin: 80f64.to_radians(),
            ..PlanOptions::default()
        },
    )
    .unwrap_err();
    assert!(
        matches!(err, PlanError::MarginTooLarge { joint: 2, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("a2"));
    let err = planning::plan(
        &robot,
        &PlanOptions {
            scans: 20,
            candidates: 10,
            ..PlanOptions::default()
        },
    )
    .unwrap_err();
    assert_eq!(
        err,
        PlanError::TooFewCandidates {
            scans: 20,
            candidates: 10
        }
    );
    let err = planning::plan(
        &robot,
        &PlanOptions {
            candidates: planning::MAX_CANDIDATES + 1,
            ..PlanOptions::default()
        },
    )
    .unwrap_err();
    assert_eq!(
        err,
        PlanError::TooManyCandidates(planning::MAX_CANDIDATES + 1)
    );
}

#[test]
fn the_paper_scheme_is_built_from_the_three_modes() {
    let robot = presets::youbot();
    let opts = PlanOptions {
        method: CandidateMethod::Paper,
        candidates: 100,
        ..PlanOptions::default()
    };
    let c = planning::candidates(&robot, &opts).unwrap();
    assert_eq!(c[0], vec![0.0; 5]); // home
    let moved = |x: &Vec<f64>| -> Vec<usize> { (0..5).filter(|&j| x[j] != 0.0).collect() };
    // one round: 2 per joint with only that joint moved, then (i−1, i) moved (from-initial),
    // then 2 per joint i ≥ 2 with (i−1, i) moved and joint i the same in both (adjacent-locked)
    for i in 0..5 {
        assert_eq!(moved(&c[1 + 2 * i]), vec![i]);
        assert_eq!(moved(&c[2 + 2 * i]), vec![i]);
    }
    for i in 1..5 {
        assert_eq!(moved(&c[10 + i]), vec![i - 1, i]);
        let (a, b) = (&c[14 + 2 * i - 1], &c[14 + 2 * i]);
        assert_eq!(moved(a), vec![i - 1, i]);
        assert_eq!(moved(b), vec![i - 1, i]);
        assert_eq!(a[i], b[i]);
        assert!((a[i - 1] - b[i - 1]).abs() >= calib::pairs::MIN_MOTION);
    }
    // rounds repeat with fresh angles
    assert_eq!(moved(&c[23]), vec![0]);
    assert_ne!(c[23], c[1]);
    // mixed: the same first round, then random configurations (all joints moved)
    let mixed = planning::candidates(
        &robot,
        &PlanOptions {
            method: CandidateMethod::Mixed,
            ..opts.clone()
        },
    )
    .unwrap();
    assert_eq!(mixed[..23], c[..23]);
    assert!(mixed[23..].iter().all(|x| moved(x).len() == 5));
}

/// O1 of the plan against the O1 of random subsets of the same size from the same candidates.
fn o1_against_random(robot: &Robot, label: &str) -> (f64, f64, f64) {
    let opts = PlanOptions::default(); // 32 of 100 random candidates, all pairs, O1
    let plan = planning::plan(robot, &opts).unwrap();
    let cands = planning::candidates(robot, &opts).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let random: Vec<f64> = (0..41)
        .map(|_| {
            let pick: Vec<Vec<f64>> = sample(&mut rng, cands.len(), opts.scans)
                .iter()
                .map(|i| cands[i].clone())
                .collect();
            planning::indices(robot, &pick, opts.pairing).o1
        })
        .collect();
    let med = median(random.clone());
    let max = random.iter().cloned().fold(0.0, f64::max);
    let o1 = plan.indices.o1;
    eprintln!(
        "{label}: plan O1 {o1:.4} (rank {}), random median {med:.4}, max {max:.4}, ratio {:.3}; passes {} swaps {}",
        plan.indices.rank,
        o1 / med,
        plan.exchange_passes,
        plan.swaps
    );
    assert_eq!(
        plan.indices,
        planning::indices(robot, &plan.configurations, opts.pairing)
    );
    (o1, med, max)
}

#[test]
fn planned_o1_beats_random_selections_on_the_youbot() {
    let robot = presets::youbot();
    let (o1, med, max) = o1_against_random(&robot, "youBot");
    // the best of 41 random subsets is a few % above their median; the plan is well beyond it
    assert!(o1 > 1.08 * med, "plan {o1} vs median {med}");
    assert!(
        o1 - med > 2.0 * (max - med),
        "plan {o1} vs median {med}, best random {max}"
    );
}

#[test]
fn planned_o1_beats_random_selections_on_a_6r_robot() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let robot = random_robot(&mut rng, 6);
    let (o1, med, max) = o1_against_random(&robot, "random 6R");
    // the best of 41 random subsets is a few % above their median; the plan is well beyond it
    assert!(o1 > 1.08 * med, "plan {o1} vs median {med}");
    assert!(
        o1 - med > 2.0 * (max - med),
        "plan {o1} vs median {med}, best random {max}"
    );
}

#[test]
fn every_criterion_improves_its_own_index() {
    let robot = presets::youbot();
    let base = PlanOptions {
        scans: 16,
        candidates: 50,
        ..PlanOptions::default()
    };
    let cands = planning::candidates(&robot, &base).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let random: Vec<planning::Indices> = (0..21)
        .map(|_| {
            let pick: Vec<Vec<f64>> = sample(&mut rng, cands.len(), base.scans)
                .iter()
                .map(|i| cands[i].clone())
                .collect();
            planning::indices(&robot, &pick, base.pairing)
        })
        .collect();
    for criterion in Criterion::ALL {
        let plan = planning::plan(
            &robot,
            &PlanOptions {
                criterion,
                ..base.clone()
            },
        )
        .unwrap();
        let med = median(random.iter().map(|i| i.get(criterion)).collect());
        let got = plan.indices.get(criterion);
        eprintln!("{criterion}: plan {got:.4e}, random median {med:.4e}");
        assert_eq!(plan.indices.rank, 17);
        assert!(got > med, "{criterion}: plan {got} vs random median {med}");
    }
}

#[test]
fn other_pairings_plan_and_stay_identifiable() {
    let robot = presets::youbot();
    for pairing in [Pairing::FromFirst, Pairing::Chain] {
        let opts = PlanOptions {
            scans: 30,
            candidates: 60,
            pairing,
            ..PlanOptions::default()
        };
        let plan = planning::plan(&robot, &opts).unwrap();
        assert_eq!(plan.indices.pairs, 29);
        assert_eq!(plan.indices.rank, 17, "{pairing}");
        let cands = planning::candidates(&robot, &opts).unwrap();
        let first: Vec<Vec<f64>> = cands[..30].to_vec();
        let naive = planning::indices(&robot, &first, pairing);
        eprintln!(
            "{pairing}: plan O1 {:.4} vs first 30 candidates {:.4}",
            plan.indices.o1, naive.o1
        );
        assert!(plan.indices.o1 > naive.o1);
    }
}

#[test]
fn plans_are_deterministic_for_a_seed() {
    let robot = presets::youbot();
    let opts = PlanOptions {
        scans: 12,
        candidates: 40,
        method: CandidateMethod::Mixed,
        criterion: Criterion::O4,
        ..PlanOptions::default()
    };
    let a = planning::plan(&robot, &opts).unwrap();
    let b = planning::plan(&robot, &opts).unwrap();
    assert_eq!(a.configurations, b.configurations);
    assert_eq!(a.indices, b.indices);
    assert_eq!(a.prediction, b.prediction);
    let c = planning::plan(&robot, &PlanOptions { seed: 2, ..opts }).unwrap();
    assert_ne!(a.configurations, c.configurations);
}

/// Scan `configs` on the `truth` robot: joints reached with N(0, σ_θ²) errors, marker centres
/// measured with N(0, σ²) per coordinate.
fn scan(
    truth: &Robot,
    configs: &[Vec<f64>],
    sigma: f64,
    joint_sigma: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<Vector3<f64>> {
    let n = Normal::new(0.0, 1.0).unwrap();
    configs
        .iter()
        .map(|c| {
            let actual: Vec<f64> = c.iter().map(|t| t + joint_sigma * n.sample(rng)).collect();
            truth.tool_point(&actual)
                + Vector3::new(n.sample(rng), n.sample(rng), n.sample(rng)) * sigma
        })
        .collect()
}

/// Simulated calibrations from `configs`: true robot perturbed (0.2°, 0.5 mm per parameter),
/// scans with joint and marker noise, identification weighted by 1/σ² as in the pipeline, then
/// the held-out pairs among `validation`. Returns the root of the mean (over runs) of the mean
/// squared error of the calibrated model against the noisy held-out measurements, and against the
/// true held-out distances.
fn simulate(
    nominal: &Robot,
    configs: &[Vec<f64>],
    validation: &[Vec<f64>],
    opts: &PlanOptions,
    reps: usize,
    seed: u64,
) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let pairs = opts.pairing.index_pairs(configs.len());
    let vpairs = opts.pairing.index_pairs(validation.len());
    let (s, j) = (opts.noise_sigma, opts.joint_sigma);
    let sigmas: Vec<f64> = pairs
        .iter()
        .map(|&(a, b)| planning::distance_std(nominal, &configs[a], &configs[b], s, j))
        .collect();
    let rank = planning::predict(nominal, configs, opts.pairing, s, j, &[]).rank;
    let (mut sum_sq, mut sum_model) = (0.0, 0.0);
    for _ in 0..reps {
        let truth = perturbed(&mut rng, nominal, 0.2f64.to_radians(), 0.5);
        let pts = scan(&truth, configs, s, j, &mut rng);
        let data: Vec<Measurement> = pairs
            .iter()
            .zip(&sigmas)
            .map(|(&(a, b), &sd)| Measurement {
                theta_a: configs[a].clone(),
                theta_b: configs[b].clone(),
                distance: (pts[b] - pts[a]).norm(),
                sigma: Some(sd),
                marker: 0,
            })
            .collect();
        let id = identify(nominal, &data, &IdentifyOptions::default()).unwrap();
        assert_eq!(id.rank, rank);
        let vpts = scan(&truth, validation, s, j, &mut rng);
        let (mut ms, mut mm) = (0.0, 0.0);
        for &(a, b) in &vpairs {
            let (ta, tb) = (&validation[a], &validation[b]);
            let model = calib::predicted_distance(&id.robot, ta, tb);
            ms += ((vpts[b] - vpts[a]).norm() - model).powi(2);
            mm += (calib::predicted_distance(&truth, ta, tb) - model).powi(2);
        }
        sum_sq += ms / vpairs.len() as f64;
        sum_model += mm / vpairs.len() as f64;
    }
    (
        (sum_sq / reps as f64).sqrt(),
        (sum_model / reps as f64).sqrt(),
    )
}

/// The predicted validation RMS against repeated simulated calibrations of the same plan.
fn monte_carlo(label: &str, nominal: &Robot, opts: &PlanOptions, reps: usize) {
    let plan = planning::plan(nominal, opts).unwrap();
    let pred = &plan.prediction;
    let (mc, mc_model) = simulate(
        nominal,
        &plan.configurations,
        &plan.validation,
        opts,
        reps,
        17,
    );
    // the calibrated model's own error (against true distances): sqrt(mean gᵀ C g)
    let model_part = |rms: f64| (rms * rms - pred.measurement_rms * pred.measurement_rms).sqrt();
    eprintln!(
        "{label}: predicted validation RMS {:.5} mm (independent-distance formula {:.5}, measurement floor {:.5}); Monte-Carlo {mc:.5} mm over {reps} runs; model error alone: predicted {:.5} (independent {:.5}), Monte-Carlo {mc_model:.5}",
        pred.validation_rms,
        pred.validation_rms_independent,
        pred.measurement_rms,
        model_part(pred.validation_rms),
        model_part(pred.validation_rms_independent)
    );
    assert!(
        (pred.validation_rms / mc - 1.0).abs() < 0.2,
        "predicted {} vs Monte-Carlo {mc}",
        pred.validation_rms
    );
    // the part that depends on the plan, checked on its own (the floor is common to both)
    assert!(
        (model_part(pred.validation_rms) / mc_model - 1.0).abs() < 0.2,
        "model error: predicted {} vs Monte-Carlo {mc_model}",
        model_part(pred.validation_rms)
    );
    assert!(pred.validation_rms > pred.measurement_rms);
}

#[test]
fn predicted_validation_rms_matches_monte_carlo_on_the_youbot() {
    let opts = PlanOptions {
        noise_sigma: 0.02,
        joint_sigma: 0.002f64.to_radians(),
        ..PlanOptions::default()
    };
    monte_carlo(
        "youBot, 32 of 100, all pairs",
        &presets::youbot(),
        &opts,
        24,
    );
}

#[test]
fn predicted_validation_rms_matches_monte_carlo_on_a_6r_robot_with_few_scans() {
    let robot = random_robot(&mut ChaCha8Rng::seed_from_u64(6), 6);
    let opts = PlanOptions {
        scans: 14,
        candidates: 40,
        criterion: Criterion::O4,
        noise_sigma: 0.05,
        joint_sigma: 0.001f64.to_radians(),
        seed: 4,
        ..PlanOptions::default()
    };
    monte_carlo("random 6R, 14 of 40, all pairs, O4", &robot, &opts, 24);
}

/// Validation RMS against the number of scans, planned against random configurations (the table
/// and plot of docs/planning.md): `cargo test --release -p calib --test planning -- --ignored
/// scan_count_sweep --nocapture`.
#[test]
#[ignore]
fn scan_count_sweep() {
    let robot = presets::youbot();
    println!("scans | planned: predicted, achieved, model error achieved | random (median of 5 draws): predicted, achieved, model error achieved | O1 planned, random");
    for scans in [8, 10, 12, 16, 20, 24, 32, 48] {
        let opts = PlanOptions {
            scans,
            ..PlanOptions::default()
        };
        let plan = planning::plan(&robot, &opts).unwrap();
        let (a, am) = simulate(
            &robot,
            &plan.configurations,
            &plan.validation,
            &opts,
            20,
            21,
        );
        let cands = planning::candidates(&robot, &opts).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(scans as u64);
        let mut rows: Vec<(f64, f64, f64, f64)> = (0..5)
            .map(|d| {
                let pick: Vec<Vec<f64>> = sample(&mut rng, cands.len(), scans)
                    .iter()
                    .map(|i| cands[i].clone())
                    .collect();
                let p = planning::predict(
                    &robot,
                    &pick,
                    opts.pairing,
                    opts.noise_sigma,
                    opts.joint_sigma,
                    &plan.validation,
                );
                let (r, rm) = simulate(&robot, &pick, &plan.validation, &opts, 20, 100 + d);
                (
                    p.validation_rms,
                    r,
                    rm,
                    planning::indices(&robot, &pick, opts.pairing).o1,
                )
            })
            .collect();
        rows.sort_by(|x, y| x.1.partial_cmp(&y.1).unwrap());
        let r = rows[2];
        println!(
            "{scans} | {:.4} {a:.4} {am:.4} | {:.4} {:.4} {:.4} | {:.3} {:.3}",
            plan.prediction.validation_rms, r.0, r.1, r.2, plan.indices.o1, r.3
        );
    }
}

/// Timing of the default plan (32 of 100 candidates, all 496 pairs); not an assertion:
/// `cargo test --release -p calib --test planning -- --ignored time_a_default_plan --nocapture`.
#[test]
#[ignore]
fn time_a_default_plan() {
    for (label, robot) in [
        ("youBot", presets::youbot()),
        (
            "random 6R",
            random_robot(&mut ChaCha8Rng::seed_from_u64(6), 6),
        ),
    ] {
        for criterion in Criterion::ALL {
            let opts = PlanOptions {
                criterion,
                ..PlanOptions::default()
            };
            let t = std::time::Instant::now();
            let plan = planning::plan(&robot, &opts).unwrap();
            eprintln!(
                "{label} {criterion}, 32 of 100: {:.3} s ({} passes, {} swaps)",
                t.elapsed().as_secs_f64(),
                plan.exchange_passes,
                plan.swaps
            );
        }
    }
    let t = std::time::Instant::now();
    let opts = PlanOptions {
        candidates: 500,
        ..PlanOptions::default()
    };
    planning::plan(&presets::youbot(), &opts).unwrap();
    eprintln!("youBot o1, 32 of 500: {:.3} s", t.elapsed().as_secs_f64());
}

/// Every candidate method reaches the full distance rank 4n − 3 on the youBot (the paper's modes
/// alone do not, docs/model.md §4, but all pairs among their configurations do), and predicts
/// above the measurement floor.
#[test]
fn every_candidate_method_reaches_full_rank_on_the_youbot() {
    let robot = presets::youbot();
    for method in CandidateMethod::ALL {
        let opts = PlanOptions {
            method,
            scans: 24,
            candidates: 60,
            ..PlanOptions::default()
        };
        let plan = planning::plan(&robot, &opts).unwrap();
        assert_eq!(plan.indices.rank, 17, "{method}");
        assert_eq!(plan.prediction.rank, 17, "{method}");
        let p = &plan.prediction;
        assert!(
            p.validation_rms > p.measurement_rms && p.validation_rms < 10.0 * p.measurement_rms
        );
        assert_eq!(p.parameter_std.len(), 23);
        assert_eq!(p.validation_pairs, 40 * 39 / 2);
    }
}

/// Issue 15: sequential selection (`planning::next_configuration`, what `pipeline watch`
/// suggests after each scan) against random configurations, over 20 simulated youBot sessions
/// (the true robot off by 0.2° and 0.5 mm per parameter; marker noise 0.003 mm, joint noise
/// 0.0015°): how many scans each needs before the identified model's held-out distance error
/// against the truth is at most 0.01 mm (about 3× the marker noise: a target the first scans
/// that make the model identifiable do not already meet). Both start from the same two random
/// scans; the count is checked from 7 scans (21 pairs for the 17 identifiable parameters).
#[test]
fn following_the_suggested_configurations_needs_fewer_scans_than_random_ones() {
    let nominal = presets::youbot();
    let target = 0.01;
    let (s, j) = (0.003, 0.0015f64.to_radians());
    let limits_opts = PlanOptions::default();
    let mut counts: Vec<(usize, usize)> = Vec::new();
    for session in 0..20u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(500 + session);
        let truth = perturbed(&mut rng, &nominal, 0.2f64.to_radians(), 0.5);
        let draw = |rng: &mut ChaCha8Rng| -> Vec<f64> {
            let o = PlanOptions {
                candidates: 1,
                seed: rand::Rng::random(rng),
                ..limits_opts.clone()
            };
            planning::candidates(&nominal, &o).unwrap().remove(0)
        };
        let validation: Vec<Vec<f64>> = (0..30).map(|_| draw(&mut rng)).collect();
        let start = vec![draw(&mut rng), draw(&mut rng)];
        let error = |configs: &[Vec<f64>], rng: &mut ChaCha8Rng| -> f64 {
            let pts = scan(&truth, configs, s, j, rng);
            let data: Vec<Measurement> = Pairing::All
                .index_pairs(configs.len())
                .iter()
                .map(|&(a, b)| Measurement {
                    theta_a: configs[a].clone(),
                    theta_b: configs[b].clone(),
                    distance: (pts[b] - pts[a]).norm(),
                    sigma: None,
                    marker: 0,
                })
                .collect();
            let Ok(id) = identify(&nominal, &data, &IdentifyOptions::default()) else {
                return f64::INFINITY;
            };
            let vp = Pairing::All.index_pairs(validation.len());
            let ss: f64 = vp
                .iter()
                .map(|&(a, b)| {
                    let (ta, tb) = (&validation[a], &validation[b]);
                    (calib::predicted_distance(&id.robot, ta, tb)
                        - calib::predicted_distance(&truth, ta, tb))
                    .powi(2)
                })
                .sum();
            (ss / vp.len() as f64).sqrt()
        };
        let mut needed = [0usize; 2];
        for (k, suggested) in [true, false].into_iter().enumerate() {
            let mut configs = start.clone();
            let mut noise_rng = ChaCha8Rng::seed_from_u64(900 + session);
            let mut pick_rng = ChaCha8Rng::seed_from_u64(700 + session);
            needed[k] = loop {
                if configs.len() >= 7 && error(&configs, &mut noise_rng) <= target {
                    break configs.len();
                }
                if configs.len() == 60 {
                    break 61;
                }
                let next = if suggested {
                    let o = PlanOptions {
                        candidates: 100,
                        seed: configs.len() as u64 + 1,
                        ..limits_opts.clone()
                    };
                    planning::next_configuration(&nominal, &configs, &o).unwrap()
                } else {
                    draw(&mut pick_rng)
                };
                configs.push(next);
            };
        }
        counts.push((needed[0], needed[1]));
    }
    let med = |k: usize| {
        median(
            counts
                .iter()
                .map(|c| if k == 0 { c.0 } else { c.1 } as f64)
                .collect(),
        )
    };
    let (ms, mr) = (med(0), med(1));
    let fewer = counts.iter().filter(|(a, b)| a < b).count();
    eprintln!("scans to a held-out error ≤ {target} mm over 20 sessions: suggested median {ms}, random median {mr}; suggested fewer in {fewer}, counts {counts:?}");
    assert!(ms < mr, "suggested {ms} vs random {mr}");
}
