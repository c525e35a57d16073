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

/// The masses a plan for the compliance family (`pipeline plan --compliance`, docs/model.md
/// section 8) loads the robot with: the URDF's `<inertial>`s on the links the chain moves,
/// robot.toml's `mass_kg`/`com`, or the `ur-like` preset's UR10 masses, and a payload
/// `(kg, centre of mass in mm)` as session.toml's `[payload]` (tip_link's frame for a URDF robot,
/// the base frame at home otherwise); gravity along `direction` in the base frame. An error
/// names the file when it gives no mass and no payload is given.
pub fn gravity_of(
    file: Option<&std::path::Path>,
    chain: &crate::import::ChainArgs,
    preset: Option<&str>,
    robot: &Robot,
    (direction, payload): ([f64; 3], Option<(f64, [f64; 3])>),
) -> Result<calib::gravity::GravityModel> {
    let d = nalgebra::Vector3::from(direction);
    if d.iter().any(|v| !v.is_finite()) || d.norm() < 1e-12 {
        anyhow::bail!("--gravity-direction: {direction:?} is not a direction (three finite numbers, not all 0)");
    }
    // a URDF payload's centre is in tip_link's frame
    let mut tip_from = None;
    let (mut bodies, whose) = match (file, preset) {
        (Some(path), _) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("{}: cannot read the robot model", path.display()))?;
            let is_urdf = path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("urdf"));
            let bodies = if is_urdf {
                let (Some(base), Some(tip)) = (&chain.base_link, &chain.tip_link) else {
                    anyhow::bail!(
                        "{}: a URDF needs --base-link and --tip-link",
                        path.display()
                    );
                };
                let urdf = calib::urdf::from_urdf_str(&text, base, tip, nalgebra::Vector3::zeros())
                    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
                tip_from = Some(urdf.base_from_tip);
                urdf.bodies.into_iter().filter(|b| b.moved_by > 0).collect()
            } else {
                calib::robot::bodies_from_toml(&text, robot)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?
            };
            let whose = if is_urdf {
                "no <inertial> mass on a link the chain moves"
            } else {
                "no joint gives `mass_kg`"
            };
            (bodies, format!("{}: {whose}", path.display()))
        }
        (None, Some("ur-like")) => (calib::presets::ur_like_gravity().bodies, String::new()),
        (None, name) => (
            Vec::new(),
            format!(
                "--robot {}: the preset has no masses (ur-like has)",
                name.unwrap_or("")
            ),
        ),
    };
    if let Some((mass_kg, com)) = payload {
        if !mass_kg.is_finite() || mass_kg < 0.0 {
            anyhow::bail!("--payload-kg: {mass_kg}: not a mass in kg (a finite number ≥ 0)");
        }
        if com.iter().any(|v| !v.is_finite()) {
            anyhow::bail!("--payload-com: {com:?}: not three finite numbers (mm)");
        }
        let com = nalgebra::Vector3::from(com);
        bodies.push(calib::gravity::Body {
            name: "payload".into(),
            mass_kg,
            com: tip_from.map_or(com, |t| t.transform_point(&com)),
            moved_by: robot.dof(),
        });
    }
    bodies.retain(|b| b.mass_kg > 0.0);
    if bodies.is_empty() {
        anyhow::bail!("--compliance: {whose}; give a URDF with <inertial>s, robot.toml masses (docs/session-format.md) or --payload-kg");
    }
    Ok(calib::gravity::GravityModel {
        direction: d.normalize(),
        bodies,
    })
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
    if args.options.gravity.is_some() {
        let p = &plan.prediction;
        if p.compliance_joints.is_empty() {
            writeln!(
                out,
                "compliance: no joint's gravity torque varies over the scans (nothing to estimate)"
            )?;
        }
        for (&j, &s) in p.compliance_joints.iter().zip(&p.compliance_std) {
            let unit = if args.robot.joints[j].is_prismatic() {
                "mm/N"
            } else {
                "rad/(N·m)"
            };
            let name = &args.robot.joints[j].name;
            if s.is_finite() {
                writeln!(
                    out,
                    "compliance of joint {} ({name}): expected σ {s:.2e} {unit}",
                    j + 1
                )?;
            } else {
                writeln!(out, "compliance of joint {} ({name}): not fixed by these scans (its deflection moves no marker point, or the geometry takes it)", j + 1)?;
            }
        }
    }
    Ok(())
}
