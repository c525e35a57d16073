//! `pipeline compensate SESSION --targets T.csv --out C.csv`: joint targets planned with the
//! nominal model into the targets for which the calibrated model puts the marker (and, for arms
//! of six joints or more, the tool orientation) where the nominal said they would
//! (`calib::compensate`; the base convention is documented there and in docs/session-format.md).
use std::fmt::Write as _;
use std::path::PathBuf;

use std::collections::BTreeMap;

use anyhow::{bail, Context, Result};
use calib::compensate::{
    compensate_deflected, compensate_to_point_deflected, CompensateOptions, Compensated,
};
use calib::Robot;
use nalgebra::Vector3;

use crate::session::Session;

#[derive(clap::Args, Debug)]
pub struct CompensateArgs {
    /// the session folder (its nominal robot and joint unit)
    pub session: PathBuf,
    /// the targets: a CSV like joints.csv (`scan,<joint names>`, the session's joint unit); or,
    /// after a positions calibration, places in an instrument's frame: `scan,<joint names>,x,y,z`
    /// and optionally `frame` (centres_unit; the joints are where the search starts)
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

/// A place in frame `frame` (empty: the calibration's only frame) in the robot's base frame.
fn to_base(
    frames: &BTreeMap<String, calib::se3::Rigid>,
    frame: &str,
    p: &Vector3<f64>,
) -> std::result::Result<Vector3<f64>, String> {
    let t = if frame.is_empty() {
        match frames.values().collect::<Vec<_>>().as_slice() {
            [only] => *only,
            _ => {
                return Err(format!(
                    "column frame: empty, and the calibration has {} frames ({}): name one",
                    frames.len(),
                    frames.keys().cloned().collect::<Vec<_>>().join(", ")
                ))
            }
        }
    } else {
        frames.get(frame).ok_or_else(|| {
            format!(
                "column frame: \"{frame}\" is not a frame of the calibration ({})",
                frames.keys().cloned().collect::<Vec<_>>().join(", ")
            )
        })?
    };
    Ok(t.inverse().transform_point(p))
}

/// `--calibrated`, or calibrated_robot.toml in the session's output folder.
fn calibrated_path(args: &CompensateArgs) -> PathBuf {
    args.calibrated
        .clone()
        .unwrap_or_else(|| crate::run::default_out_dir(&args.session).join("calibrated_robot.toml"))
}

/// The calibrated robot of `--calibrated`, or of the session's output folder (its joints must be
/// the session robot's), and its `[[compliance]]` (joint index, compliance): the joints deflect
/// under the session's gravity torques, so the session must have its masses.
fn load_calibrated(args: &CompensateArgs, session: &Session) -> Result<(Robot, Vec<(usize, f64)>)> {
    let nominal = &session.robot;
    let calibrated_path = calibrated_path(args);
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
    let compliance = calib::robot::compliance_from_toml(&text, &calibrated)
        .map_err(|e| anyhow::anyhow!("{}: {e}", calibrated_path.display()))?;
    if !compliance.is_empty() && session.gravity.is_none() {
        bail!(
            "{}: [[compliance]]: the joints deflect under gravity, but the session has no masses for the torques (a URDF's <inertial>s or [payload]) or [gravity] compliance = \"off\"",
            calibrated_path.display()
        );
    }
    Ok((calibrated, compliance))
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

/// A target given as a place: a frame's name and the marker's point in it, mm.
type Place = (String, Vector3<f64>);

/// The position columns a targets table may have after the joints (`frame` optional).
const PLACE_COLUMNS: [&str; 3] = ["x", "y", "z"];

/// One row of a targets table with places: its scan id, its joints (where the search starts)
/// and its place, or why it has none.
type PlaceRow = (
    String,
    crate::session::JointsRow,
    std::result::Result<Place, String>,
);

/// A targets table whose header ends in `x,y,z` (and maybe `frame`): each row's joints (the
/// start) as a joints row and its place (or why it has none); `None` for a plain joints table.
fn place_targets(bytes: &[u8], session: &Session, label: &str) -> Result<Option<Vec<PlaceRow>>> {
    let nominal = &session.robot;
    let mut reader = crate::session::csv_reader(bytes);
    let header: Vec<String> = reader
        .headers()
        .context("header")?
        .iter()
        .map(String::from)
        .collect();
    let n = nominal.dof();
    let extra: Vec<&str> = header.iter().skip(n + 1).map(String::as_str).collect();
    let with_frame = match extra.as_slice() {
        [] => return Ok(None),
        ["x", "y", "z"] => false,
        ["x", "y", "z", "frame"] => true,
        _ => bail!(
            "header is `{}`: after scan and the joints ({}), only {} (and optionally frame) may follow",
            header.join(","),
            nominal.joint_names().join(","),
            PLACE_COLUMNS.join(",")
        ),
    };
    let unit_name = session.config.centres_unit.as_deref().unwrap_or("mm");
    let to_mm = unit_name
        .parse::<units::LengthUnit>()
        .map_err(|_| anyhow::anyhow!("centres_unit \"{unit_name}\" is not a length unit"))?
        .to_mm();
    let names = nominal.joint_names();
    let mut out = Vec::new();
    for (i, record) in reader.records().enumerate() {
        let line = i + 2;
        let record = record.with_context(|| format!("line {line}"))?;
        if record.iter().all(|f| f.is_empty()) {
            continue;
        }
        let id = record.get(0).unwrap_or("").to_string();
        let joints: csv::StringRecord = record.iter().take(n + 1).collect();
        let theta =
            crate::session::parse_row(&joints, &names, nominal, &session.joint_units, label);
        let place = (|| {
            let mut p = Vector3::zeros();
            for (k, c) in PLACE_COLUMNS.iter().enumerate() {
                let text = record.get(n + 1 + k).unwrap_or("");
                let v: f64 = text
                    .parse()
                    .ok()
                    .filter(|v: &f64| v.is_finite())
                    .ok_or_else(|| format!("{label} column {c}: \"{text}\" is not a number"))?;
                p[k] = v * to_mm;
            }
            let frame = if with_frame {
                record.get(n + 4).unwrap_or("").to_string()
            } else {
                String::new()
            };
            Ok::<Place, String>((frame, p))
        })();
        out.push((
            id,
            crate::session::JointsRow {
                line,
                theta,
                group: None,
            },
            place,
        ));
    }
    Ok(Some(out))
}

/// The frames of the calibration beside the calibrated robot (identification.json `frames`).
fn frames_of(args: &CompensateArgs) -> Result<BTreeMap<String, calib::se3::Rigid>> {
    let path = calibrated_path(args).with_file_name("identification.json");
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "{}: cannot read the calibration's frames (targets given as places need a positions calibration beside the calibrated robot)",
            path.display()
        )
    })?;
    let ident: crate::identification::Identification = serde_json::from_str(&text)
        .with_context(|| format!("{}: not an identification.json", path.display()))?;
    if ident.frames.is_empty() {
        bail!(
            "{}: no frames: targets given as places (x, y, z) need a calibration with [measurement] observations = \"positions\"",
            path.display()
        );
    }
    Ok(ident
        .frames
        .iter()
        .map(|(name, f)| {
            let m = f.matrix;
            let rigid = calib::se3::Rigid {
                rot: nalgebra::Matrix3::from_fn(|r, c| m[r][c]),
                trans: Vector3::new(m[0][3], m[1][3], m[2][3]),
            };
            (name.clone(), rigid)
        })
        .collect())
}

/// A targets file: its rows by id, the ids in order, each row's place by line when the targets
/// are places, and the frames those are carried into the base by.
struct Targets {
    rows: BTreeMap<String, Vec<crate::session::JointsRow>>,
    ids: Vec<String>,
    place_of: BTreeMap<usize, std::result::Result<Place, String>>,
    frames: BTreeMap<String, calib::se3::Rigid>,
}

/// Reads `--targets`: joint targets, or places (`x,y,z`) in a positions calibration's frame.
fn read_targets(args: &CompensateArgs, session: &Session) -> Result<Targets> {
    let nominal = &session.robot;
    let units = session.joint_units;
    let bytes = std::fs::read(&args.targets)
        .with_context(|| format!("{}: cannot read the targets", args.targets.display()))?;
    let label = args
        .targets
        .file_name()
        .map_or_else(|| "targets".into(), |n| n.to_string_lossy());
    let in_file = |e: anyhow::Error| anyhow::anyhow!("{}: {e:#}", args.targets.display());
    let places = place_targets(&bytes, session, &label).map_err(in_file)?;
    let frames = match &places {
        Some(_) => frames_of(args)?,
        None => BTreeMap::new(),
    };
    let rows: BTreeMap<String, Vec<crate::session::JointsRow>> = match &places {
        Some(list) => {
            let mut rows: BTreeMap<String, Vec<crate::session::JointsRow>> = BTreeMap::new();
            for (id, row, _) in list {
                rows.entry(id.clone()).or_default().push(row.clone());
            }
            rows
        }
        None => crate::session::parse_joints(&bytes, nominal, &units, &label).map_err(in_file)?,
    };
    // each row's place, by line
    let place_of: BTreeMap<usize, std::result::Result<Place, String>> = places
        .iter()
        .flatten()
        .map(|(_, row, place)| (row.line, place.clone()))
        .collect();
    let mut ids: Vec<String> = rows.keys().cloned().collect();
    crate::scan_id::sort(&mut ids);
    Ok(Targets {
        rows,
        ids,
        place_of,
        frames,
    })
}

/// `pipeline compensate`: each target row compensated, written with its errors and a status; a
/// bad row is written as such, not dropped.
pub fn run(args: &CompensateArgs) -> Result<Done> {
    let session = Session::load(&args.session)?;
    let nominal = &session.robot;
    let (calibrated, compliance) = load_calibrated(args, &session)?;
    let reached = |t: &[f64]| crate::run::calibrated_theta(&session, &compliance, t);
    let units = session.joint_units;
    let Targets {
        rows,
        place_of,
        frames,
        ids,
    } = read_targets(args, &session)?;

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
            // a row without joints, or with a place that cannot be carried into the base, is
            // written as a bad row, not dropped
            let point = place_of.get(&row.line).map(|place| {
                place
                    .clone()
                    .and_then(|(frame, p)| to_base(&frames, &frame, &p))
            });
            let (theta, point) =
                match (row.theta.as_ref().map_err(String::clone), point.transpose()) {
                    (Ok(t), Ok(point)) => (t, point),
                    (Err(why), _) | (_, Err(why)) => {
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
            let c = match point {
                None => compensate_deflected(nominal, &calibrated, &reached, theta, &opts),
                Some(point) => {
                    compensate_to_point_deflected(&calibrated, &reached, theta, &point, &opts)
                }
            };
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
