//! The API that crates/pipeline calls, used exactly as in the contract (compile-time check plus
//! a few behavioural ones).
#![expect(
    clippy::type_complexity,
    reason = "the contract tables as plain tuples"
)]
use std::str::FromStr;

use calib::{
    analyze, identify, pairs, predicted_distance, presets, Identifiability, Identification,
    IdentifyError, IdentifyOptions, IterationStats, Joint, JointKind, Measurement, Method, Pair,
    ParameterEstimate, Robot, RobotError,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn contract_api() {
    let robot: Robot = presets::youbot();
    let _: &Vec<Joint> = &robot.joints;
    assert_eq!(robot.joints[0].kind, JointKind::Revolute);
    let _: Option<(f64, f64)> = robot.joints[0].limits;
    let text: String = robot.to_toml_string();
    let back: Result<Robot, RobotError> = Robot::from_toml_str(&text);
    let back = back.unwrap();
    assert_eq!(back.dof(), 5);
    assert_eq!(back.joint_names(), vec!["a1", "a2", "a3", "a4", "a5"]);
    let _ = back.tool_point(&[0.0; 5]);
    let shifted: Robot = robot.with_home_offsets(&[0.01; 5]);
    assert!((shifted.tool_point(&[0.0; 5]) - robot.tool_point(&[0.01; 5])).norm() < 1e-9);

    assert_eq!(Method::ALL.len(), 5);
    let names: Vec<&'static str> = Method::ALL.iter().map(|m| m.name()).collect();
    assert_eq!(
        names,
        [
            "rotate-joint",
            "from-initial",
            "adjacent-locked",
            "combined",
            "random"
        ]
    );
    assert_eq!(Method::from_str("combined").unwrap(), Method::Combined);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let ps: Vec<Pair> = pairs::generate(&robot, Method::Random, 80, &mut rng);
    let _: Option<Method> = pairs::classify(&ps[0].a, &ps[0].b, 1e-9);

    let a: Identifiability = analyze(&robot, &ps);
    let _: (
        usize,
        usize,
        &Vec<f64>,
        f64,
        Option<f64>,
        Option<f64>,
        &Vec<String>,
    ) = (
        a.parameters,
        a.rank,
        &a.singular_values,
        a.threshold,
        a.smallest_kept,
        a.largest_dropped,
        &a.null_directions,
    );

    let data: Vec<Measurement> = ps
        .iter()
        .map(|p| Measurement {
            theta_a: p.a.clone(),
            theta_b: p.b.clone(),
            distance: predicted_distance(&robot, &p.a, &p.b) + 0.5,
            sigma: None,
            marker: 0,
        })
        .collect();
    let opts = IdentifyOptions {
        max_iterations: 10,
        tolerance: 1e-9,
        huber: None,
        ..Default::default()
    };
    let id: Result<Identification, IdentifyError> = identify(&robot, &data, &opts);
    let id = id.unwrap();
    let _: (&Robot, usize, usize, &Vec<f64>, f64) = (
        &id.robot,
        id.parameters,
        id.rank,
        &id.singular_values,
        id.threshold,
    );
    let it: &IterationStats = &id.iterations[0];
    let _: (usize, f64, f64, f64, f64, f64) = (
        it.iteration,
        it.max,
        it.mean,
        it.rms,
        it.step_norm,
        it.lambda,
    );
    let e: &ParameterEstimate = &id.estimates[0];
    let _: (Option<usize>, &String, f64, f64, bool) =
        (e.joint, &e.name, e.value, e.std, e.identifiable);
    let _: (&Vec<String>, bool, &Vec<f64>) = (&id.null_directions, id.converged, &id.residuals);
    // serde for identification.json
    let _ = toml::to_string(&id.estimates[0]).unwrap();
    assert_eq!(id.estimates.last().unwrap().joint, None);
    assert_eq!(id.estimates[8].name, "a3 translation along ε");
}
