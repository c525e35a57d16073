//! Identification speed: a random 6R robot (27 parameters, rank 21) from 500 distances.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
use calib::synthetic::{perturbed, random_config, random_robot};
use calib::{analyze, identify, pairs, IdentifyOptions, Measurement, Method, Pair, Robot};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn main() {
    divan::main();
}

fn problem(n_distances: usize) -> (Robot, Vec<Measurement>) {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let nominal = random_robot(&mut rng, 6);
    let truth = perturbed(&mut rng, &nominal, 0.5f64.to_radians(), 1.0);
    let offsets: Vec<f64> = (0..6)
        .map(|i| (0.3f64 * (i as f64 - 2.5) / 2.5).to_radians())
        .collect();
    let truth = truth.with_home_offsets(&offsets);
    let data = (0..n_distances)
        .map(|_| {
            let a = random_config(&mut rng, &nominal);
            let b = random_config(&mut rng, &nominal);
            let distance = calib::predicted_distance(&truth, &a, &b);
            Measurement {
                theta_a: a,
                theta_b: b,
                distance,
                sigma: None,
                marker: 0,
            }
        })
        .collect();
    (nominal, data)
}

/// Full identification (Gauss–Newton/LM to convergence, final SVD, covariance, null-space words).
#[divan::bench(args = [100, 500, 2000])]
fn identify_6r(bencher: divan::Bencher, n: usize) {
    let (nominal, data) = problem(n);
    let opts = IdentifyOptions::default();
    bencher.bench(|| identify(divan::black_box(&nominal), divan::black_box(&data), &opts).unwrap());
}

/// Identifiability analysis of 500 random pairs (Jacobian, SVD, null-space words).
#[divan::bench]
fn analyze_6r_500(bencher: divan::Bencher) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let robot = random_robot(&mut rng, 6);
    let ps: Vec<Pair> = pairs::generate(&robot, Method::Random, 500, &mut rng);
    bencher.bench(|| analyze(divan::black_box(&robot), divan::black_box(&ps)));
}

/// One Jacobian of eq. (21): 500 rows × 27 columns, sines and cosines cached (as in `identify`).
#[divan::bench]
fn jacobian_6r_500(bencher: divan::Bencher) {
    let (nominal, data) = problem(500);
    let mut m = calib::model::DistanceModel::new(&nominal);
    type SinCos = Vec<(f64, f64)>;
    let sc: Vec<(SinCos, SinCos)> = data
        .iter()
        .map(|d| (m.cache(&d.theta_a), m.cache(&d.theta_b)))
        .collect();
    let mut jac = nalgebra::DMatrix::zeros(500, 27);
    let mut row = vec![0.0; 27];
    bencher.bench_local(|| {
        for (r, (a, b)) in sc.iter().enumerate() {
            m.distance_and_row_sc(a, b, &mut row);
            for c in 0..27 {
                jac[(r, c)] = row[c];
            }
        }
        divan::black_box(&jac);
    });
}

/// QR + SVD of a 500 × 27 Jacobian (one Gauss–Newton iteration's factorization).
#[divan::bench]
fn spectrum_500x27(bencher: divan::Bencher) {
    let (nominal, data) = problem(500);
    let ps: Vec<Pair> = data
        .iter()
        .map(|d| Pair {
            a: d.theta_a.clone(),
            b: d.theta_b.clone(),
        })
        .collect();
    let jac = calib::identifiability::scaled_jacobian(&nominal, &ps);
    bencher.bench(|| calib::identifiability::Spectrum::new(divan::black_box(jac.clone())));
}

/// A UR-like 6R (parallel axes at home) 1 mrad / 0.5 mm off, `n` scans with joint and centre
/// noise, the scans dealt into `frames` frames in order; all pairs within a frame.
fn ur_session(n: usize, frames: usize) -> (Robot, Vec<calib::ScanCentre>, Vec<(usize, usize)>) {
    use rand_distr::{Distribution, Normal};
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let nominal = calib::presets::ur_like();
    let truth = perturbed(&mut rng, &nominal, 1e-3, 0.5);
    let jn = Normal::new(0.0, 0.002f64.to_radians()).unwrap();
    let cn = Normal::new(0.0, 0.003).unwrap();
    let scans: Vec<calib::ScanCentre> = (0..n)
        .map(|i| {
            let theta = random_config(&mut rng, &nominal);
            let reached: Vec<f64> = theta.iter().map(|t| t + jn.sample(&mut rng)).collect();
            let e = nalgebra::Vector3::new(
                cn.sample(&mut rng),
                cn.sample(&mut rng),
                cn.sample(&mut rng),
            );
            calib::ScanCentre {
                theta,
                centre: truth.tool_point(&reached) + e,
                covariance: nalgebra::Matrix3::identity() * 9e-6,
                frame: frames * i / n,
                marker: 0,
            }
        })
        .collect();
    let pairs: Vec<(usize, usize)> = (0..n)
        .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
        .filter(|&(a, b)| scans[a].frame == scans[b].frame)
        .collect();
    (nominal, scans, pairs)
}

/// The whole calibration of a session (issue 9): [`ur_session`] in one frame, all n(n−1)/2
/// pairs: the noise model, 5-fold cross-validation of the 8 Tikhonov candidates grouped by scan,
/// the final fit and its sandwich covariance.
#[divan::bench(args = [36, 100], sample_count = 5)]
fn calibrate_session(bencher: divan::Bencher, n: usize) {
    let (nominal, scans, pairs) = ur_session(n, 1);
    let opts = calib::CalibrateOptions::default();
    bencher.bench(|| calib::calibrate(&nominal, divan::black_box(&scans), &pairs, &opts).unwrap());
}

/// The calibration of scans from 3 instrument stations (issue 44): [`ur_session`] in 3 frames,
/// the pairs within each. The frames are groups that may disagree, so a second cross-validation
/// leaves whole frames out (one fit a fold, at the chosen Tikhonov strength): run it at a commit
/// before that and after to see what the second cross-validation costs.
#[divan::bench(args = [36, 99], sample_count = 5)]
fn calibrate_stations(bencher: divan::Bencher, n: usize) {
    let (nominal, scans, pairs) = ur_session(n, 3);
    let opts = calib::CalibrateOptions::default();
    bencher.bench(|| calib::calibrate(&nominal, divan::black_box(&scans), &pairs, &opts).unwrap());
}
