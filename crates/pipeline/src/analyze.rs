//! `pipeline analyze`: identifiability of a robot under each measurement method.
use std::io::Write;

use anyhow::Result;
use calib::{Method, Robot};
use rand::SeedableRng;
use serde_json::json;

pub fn analyze(robot: &Robot, pairs: usize, seed: u64) -> serde_json::Value {
    let mut methods = serde_json::Map::new();
    for method in Method::ALL {
        // each method its own stream, so adding a method changes no other's pairs
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
            seed ^ (method as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let generated = calib::pairs::generate(robot, method, pairs, &mut rng);
        let a = calib::analyze(robot, &generated);
        methods.insert(
            method.name().to_string(),
            crate::run::analysis_json(&a, generated.len()),
        );
    }
    let parameters = calib::model::n_params(robot);
    json!({"robot": robot.name, "joints": robot.dof(), "markers": robot.marker_names(), "parameters": parameters, "methods": methods})
}

const RIGID: &str = "(rigid motion of the whole robot)";

pub fn print_table(out: &mut dyn Write, report: &serde_json::Value) -> Result<()> {
    let markers = report["markers"].as_array().map_or(1, |m| m.len());
    writeln!(
        out,
        "{}: {} joints, {} marker point{}, {} parameters",
        report["robot"].as_str().unwrap_or("robot"),
        report["joints"],
        markers,
        if markers == 1 {
            ""
        } else {
            "s (every pair measures each)"
        },
        report["parameters"]
    )?;
    writeln!(
        out,
        "{:<16} {:>6} {:>5} {:>14} {:>16}",
        "method", "pairs", "rank", "smallest kept", "largest dropped"
    )?;
    let fmt = |v: &serde_json::Value| {
        v.as_f64()
            .map(|x| format!("{x:.3e}"))
            .unwrap_or_else(|| "-".into())
    };
    for method in Method::ALL {
        let m = &report["methods"][method.name()];
        let count = |k: &str| m[k].as_u64().unwrap_or(0);
        writeln!(
            out,
            "{:<16} {:>6} {:>5} {:>14} {:>16}",
            method.name(),
            count("pairs"),
            count("rank"),
            fmt(&m["smallest_kept"]),
            fmt(&m["largest_dropped"])
        )?;
        let directions: Vec<&str> = m["null_directions"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|d| d.as_str())
            .collect();
        let rigid = directions.iter().filter(|d| d.ends_with(RIGID)).count();
        if rigid > 0 {
            writeln!(out, "{:<16}   unidentifiable: {rigid} rigid motions of the whole robot (no distance sees them)", "")?;
        }
        for d in directions.iter().filter(|d| !d.ends_with(RIGID)) {
            writeln!(out, "{:<16}   unidentifiable: {d}", "")?;
        }
    }
    Ok(())
}
