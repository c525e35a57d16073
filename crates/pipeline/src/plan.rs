//! `pipeline plan`: the joint configurations to scan, chosen for observability, and the accuracy
//! to expect from them.
use std::path::PathBuf;

use anyhow::{Context, Result};
use calib::planning::{self, PlanOptions};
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

/// Writes joints.csv (scan ids 0001…, angles in `units.angle`, prismatic values in the robot's
/// length unit) and returns the plan.
pub fn plan(args: &PlanArgs) -> Result<planning::Plan> {
    let plan =
        planning::plan(&args.robot, &args.options).map_err(|e| anyhow::anyhow!("plan: {e}"))?;
    let per: Vec<f64> = args
        .robot
        .joints
        .iter()
        .map(|j| 1.0 / args.units.to_internal(j))
        .collect();
    let mut csv = format!("scan,{}\n", args.robot.joint_names().join(","));
    let ids = scan_ids(&args.options);
    for (id, theta) in ids.iter().zip(&plan.configurations) {
        let values: Vec<String> = theta
            .iter()
            .zip(&per)
            .map(|(t, f)| format!("{:.6}", t * f))
            .collect();
        csv.push_str(&format!("{id},{}\n", values.join(",")));
    }
    write_atomic(&args.out, csv.as_bytes())
        .with_context(|| format!("{}: cannot write the plan", args.out.display()))?;
    Ok(plan)
}

/// The planned scans' ids: `0001`, … for one station; `s1-0001`, … `s2-0011`, … (the station,
/// then the scan's number) for several.
pub fn scan_ids(o: &PlanOptions) -> Vec<String> {
    let layout = planning::Layout {
        pairing: o.pairing,
        frames: o.frames,
        scans: o.scans,
    };
    (0..o.scans)
        .map(|i| {
            if o.frames > 1 {
                format!("s{}-{:04}", layout.frame_of(i) + 1, i + 1)
            } else {
                format!("{:04}", i + 1)
            }
        })
        .collect()
}

/// What `pipeline plan` prints of a plan.
pub fn print(
    out: &mut dyn std::io::Write,
    plan: &planning::Plan,
    args: &PlanArgs,
) -> std::io::Result<()> {
    let i = &plan.indices;
    writeln!(
        out,
        "wrote {} configurations to {}",
        plan.configurations.len(),
        args.out.display()
    )?;
    if args.options.frames > 1 {
        let ids = scan_ids(&args.options);
        let mut stations: Vec<(String, Vec<&str>)> = Vec::new();
        for id in &ids {
            let s = id.split('-').next().unwrap_or("");
            match stations.last_mut() {
                Some((name, v)) if name == s => v.push(id),
                _ => stations.push((s.to_string(), vec![id])),
            }
        }
        for (s, v) in stations {
            writeln!(out,
                "station {s}: scans {} … {} ({} scans: scans/{s}/, or centres.csv frame {s}); pairs only within the station",
                v[0],
                v[v.len() - 1],
                v.len()
            )?;
        }
    }
    if args.robot.n_markers() > 1 {
        writeln!(
            out,
            "each configuration measures {} marker points: {}",
            args.robot.n_markers(),
            args.robot.marker_names().join(", ")
        )?;
    }
    writeln!(
        out,
        "observability: O1 {:.4e}  O3 {:.4e}  O4 {:.4e}  O5 {:.4e}  (rank {})",
        i.o1, i.o3, i.o4, i.o5, i.rank
    )?;
    writeln!(out,
        "expected validation distance RMS after calibration: {:.4} mm (marker noise {} mm, joint repeatability {:.4}°)",
        plan.prediction.validation_rms,
        args.options.noise_sigma,
        args.options.joint_sigma.to_degrees()
    )?;
    Ok(())
}
