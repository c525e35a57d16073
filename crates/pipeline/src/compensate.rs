//! `pipeline compensate SESSION --targets T.csv --out C.csv`: joint targets planned with the
//! nominal model into the targets for which the calibrated model puts the marker (and, for arms
//! of six joints or more, the tool orientation) where the nominal said they would
//! (`calib::compensate`; the base convention is documented there and in docs/session-format.md).
use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use calib::compensate::{compensate, CompensateOptions, Compensated};
use calib::Robot;

use crate::session::Session;

#[derive(clap::Args, Debug)]
pub struct CompensateArgs {
    /// the session folder (its nominal robot and joint unit)
    pub session: PathBuf,
    /// the targets: a CSV like joints.csv (`scan,<joint names>`, the session's joint unit)
    #[arg(long)]
    pub targets: PathBuf,
    /// the corrected targets to write (same columns, then the errors and a status)
    #[arg(long)]
    pub out: PathBuf,
    /// the calibrated robot [default: calibrated_robot.toml in the session's output folder]
    #[arg(long)]
    pub calibrated: Option<PathBuf>,
    /// match the marker position only, even for arms of six joints or more
    #[arg(long)]
    pub position_only: bool,
}

/// What was written, for the summary line and tests.
pub struct Done {
    pub targets: usize,
    pub not_converged: usize,
    pub outside_limits: usize,
    pub bad_rows: usize,
    /// largest change of a joint value, in the session's joint unit
    pub largest_change: f64,
    /// the session's joint unit (`deg`, `rad`)
    pub unit: &'static str,
    pub orientation: bool,
}

impl Done {
    /// A compensated target's status, counted.
    fn status(&mut self, c: &Compensated, outside: &[&str]) -> String {
        if !c.converged {
            self.not_converged += 1;
            format!(
                "not converged: {:.6} mm from the nominal's position",
                c.position_error
            )
        } else if !outside.is_empty() {
            self.outside_limits += 1;
            format!("outside the joint limits: {}", outside.join(" "))
        } else {
            "ok".to_string()
        }
    }
}

/// A compensated target's line: its values in the table's units (`per`: table units per code
/// unit), its errors and its status.
fn write_compensated(out: &mut String, id: &str, c: &Compensated, per: &[f64], status: &str) {
    let _ = writeln!(
        out,
        "{id},{},{:.9},{:.9},{},{},{},{status}",
        c.theta
            .iter()
            .zip(per)
            .map(|(t, f)| format!("{:.12}", t * f))
            .collect::<Vec<_>>()
            .join(","),
        c.position_error,
        c.orientation_error.to_degrees(),
        c.orientation_matched,
        c.converged,
        c.within_limits,
    );
}

/// The calibrated robot of `--calibrated`, or of the session's output folder; its joints must be
/// the session robot's.
fn load_calibrated(args: &CompensateArgs, nominal: &Robot) -> Result<Robot> {
    let calibrated_path = args.calibrated.clone().unwrap_or_else(|| {
        crate::run::default_out_dir(&args.session).join("calibrated_robot.toml")
    });
    let text = std::fs::read_to_string(&calibrated_path).with_context(|| {
        format!(
            "{}: cannot read the calibrated robot (run `pipeline run` first, or give --calibrated)",
            calibrated_path.display()
        )
    })?;
    let calibrated = Robot::from_toml_str(&text)
        .map_err(|e| anyhow::anyhow!("{}: {e}", calibrated_path.display()))?;
    if calibrated.joint_names() != nominal.joint_names() {
        bail!(
            "{}: its joints ({}) are not the session robot's ({})",
            calibrated_path.display(),
            calibrated.joint_names().join(", "),
            nominal.joint_names().join(", ")
        );
    }
    Ok(calibrated)
}

/// The joints the compensated values put outside their limits, by name.
fn outside_limits<'a>(calibrated: &'a Robot, theta: &[f64]) -> Vec<&'a str> {
    calibrated
        .joints
        .iter()
        .zip(theta)
        .filter(|(j, t)| {
            j.limits
                .is_some_and(|(lo, hi)| **t < lo - 1e-9 || **t > hi + 1e-9)
        })
        .map(|(j, _)| j.name.as_str())
        .collect()
}

/// `pipeline compensate`: each target row compensated, written with its errors and a status; a
/// bad row is written as such, not dropped.
pub fn run(args: &CompensateArgs) -> Result<Done> {
    let session = Session::load(&args.session)?;
    let nominal = &session.robot;
    let calibrated = load_calibrated(args, nominal)?;
    let units = session.joint_units;
    let bytes = std::fs::read(&args.targets)
        .with_context(|| format!("{}: cannot read the targets", args.targets.display()))?;
    let label = args
        .targets
        .file_name()
        .map_or_else(|| "targets".into(), |n| n.to_string_lossy());
    let rows = crate::session::parse_joints(&bytes, nominal, &units, &label)
        .map_err(|e| anyhow::anyhow!("{}: {e:#}", args.targets.display()))?;
    let mut ids: Vec<String> = rows.keys().cloned().collect();
    crate::scan_id::sort(&mut ids);

    let mut opts = CompensateOptions::for_robot(nominal);
    opts.orientation &= !args.position_only;
    let names = nominal.joint_names();
    let mut out = format!(
        "scan,{},position_error_mm,orientation_error_deg,orientation_matched,converged,within_limits,status\n",
        names.join(",")
    );
    let mut done = Done {
        targets: 0,
        not_converged: 0,
        outside_limits: 0,
        bad_rows: 0,
        largest_change: 0.0,
        unit: units.angle.name(),
        orientation: opts.orientation,
    };
    // table units per code unit, joint by joint (prismatic values in the robot's length unit)
    let per: Vec<f64> = nominal
        .joints
        .iter()
        .map(|j| 1.0 / units.to_internal(j))
        .collect();
    for id in &ids {
        for row in &rows[id] {
            done.targets += 1;
            let theta = match &row.theta {
                Ok(t) => t,
                Err(why) => {
                    done.bad_rows += 1;
                    let blanks = ",".repeat(names.len() + 5);
                    let _ = writeln!(
                        out,
                        "{id}{blanks},\"bad row (line {}): {}\"",
                        row.line,
                        why.replace('"', "'")
                    );
                    continue;
                }
            };
            let c = compensate(nominal, &calibrated, theta, &opts);
            let outside = outside_limits(&calibrated, &c.theta);
            let status = done.status(&c, &outside);
            for ((a, b), j) in c.theta.iter().zip(theta).zip(&nominal.joints) {
                // the largest change reads in the angle unit; a prismatic joint's is not an angle
                if !j.is_prismatic() {
                    done.largest_change = done
                        .largest_change
                        .max((a - b).abs() / units.angle.to_rad());
                }
            }
            write_compensated(&mut out, id, &c, &per, &status);
        }
    }
    crate::cache::write_atomic(&args.out, out.as_bytes())?;
    Ok(done)
}
