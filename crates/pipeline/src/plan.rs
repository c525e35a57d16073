//! `pipeline plan`: the joint configurations to scan, chosen for observability, and the accuracy
//! to expect from them.
use std::path::PathBuf;

use anyhow::{Context, Result};
use calib::planning::{self, CandidateMethod, Criterion, PlanOptions};
use calib::Robot;

use crate::cache::write_atomic;
use crate::session::JointUnits;

pub struct PlanArgs {
    pub robot: Robot,
    pub options: PlanOptions,
    pub out: PathBuf,
    /// units of the written joints table
    pub units: JointUnits,
}

pub fn parse_criterion(s: &str) -> Result<Criterion> {
    s.parse()
        .map_err(|_| anyhow::anyhow!("--criterion: \"{s}\" is not o1, o3, o4 or o5"))
}

pub fn parse_method(s: &str) -> Result<CandidateMethod> {
    s.parse()
        .map_err(|_| anyhow::anyhow!("--method: \"{s}\" is not random, paper or mixed"))
}

/// Writes joints.csv (scan ids 0001…, angles in `units.angle`, prismatic values in the robot's
/// length unit) and returns the plan.
pub fn plan(args: &PlanArgs) -> Result<planning::Plan> {
    let plan =
        planning::plan(&args.robot, &args.options).map_err(|e| anyhow::anyhow!("plan: {e}"))?;
    let per: Vec<f64> = args.robot.joints.iter().map(|j| 1.0 / args.units.to_internal(j)).collect();
    let mut csv = format!("scan,{}\n", args.robot.joint_names().join(","));
    for (i, theta) in plan.configurations.iter().enumerate() {
        let values: Vec<String> = theta.iter().zip(&per).map(|(t, f)| format!("{:.6}", t * f)).collect();
        csv.push_str(&format!("{:04},{}\n", i + 1, values.join(",")));
    }
    write_atomic(&args.out, csv.as_bytes())
        .with_context(|| format!("{}: cannot write the plan", args.out.display()))?;
    Ok(plan)
}

pub fn print(plan: &planning::Plan, args: &PlanArgs) {
    let i = &plan.indices;
    println!(
        "wrote {} configurations to {}",
        plan.configurations.len(),
        args.out.display()
    );
    println!(
        "observability: O1 {:.4e}  O3 {:.4e}  O4 {:.4e}  O5 {:.4e}  (rank {})",
        i.o1, i.o3, i.o4, i.o5, i.rank
    );
    println!(
        "expected validation distance RMS after calibration: {:.4} mm (marker noise {} mm, joint repeatability {:.4}°)",
        plan.prediction.validation_rms,
        args.options.noise_sigma,
        args.options.joint_sigma.to_degrees()
    );
}
