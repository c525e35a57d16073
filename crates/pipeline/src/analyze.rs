//! `pipeline analyze`: identifiability of a robot under each measurement method.
use anyhow::Result;
use calib::{Method, Robot};
use rand::SeedableRng;
use serde_json::json;

pub fn analyze(robot: &Robot, pairs: usize, seed: u64) -> serde_json::Value {
    let mut methods = serde_json::Map::new();
    for method in Method::ALL {
        // each method its own stream, so adding a method changes no other's pairs
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ (method as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let generated = calib::pairs::generate(robot, method, pairs, &mut rng);
        let a = calib::analyze(robot, &generated);
        methods.insert(method.name().to_string(), crate::run::analysis_json(&a, generated.len()));
    }
    let parameters = methods.values().next().and_then(|m| m["parameters"].as_u64()).unwrap_or(0);
    json!({"robot": robot.name, "joints": robot.dof(), "parameters": parameters, "methods": methods})
}

pub fn print_table(report: &serde_json::Value) -> Result<()> {
    println!("{}: {} joints, {} parameters", report["robot"].as_str().unwrap_or("robot"), report["joints"], report["parameters"]);
    println!("{:<16} {:>6} {:>5} {:>14} {:>16}", "method", "pairs", "rank", "smallest kept", "largest dropped");
    let fmt = |v: &serde_json::Value| v.as_f64().map(|x| format!("{x:.3e}")).unwrap_or_else(|| "-".into());
    for (name, m) in report["methods"].as_object().into_iter().flatten() {
        println!("{:<16} {:>6} {:>5} {:>14} {:>16}", name, m["pairs"], m["rank"], fmt(&m["smallest_kept"]), fmt(&m["largest_dropped"]));
        for d in m["null_directions"].as_array().into_iter().flatten() {
            println!("{:<16}   unidentifiable: {}", "", d.as_str().unwrap_or(""));
        }
    }
    Ok(())
}
