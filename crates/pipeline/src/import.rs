//! `pipeline import-mocap`: a motion-capture table (one row per static posture: the joint values,
//! a tracked body's position, optionally a reference body's pose) into a centres session
//! (SESSION_FORMAT.md, "Measured centres"): session.toml, joints.csv, centres.csv and a copy of
//! the robot model. The tracked body is on the robot's tip; the reference body, if any, is fixed
//! to the robot's base, and the positions are written in it, so that a base that moves in the
//! lab (a humanoid's waist) does not enter the distances.
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::session::{AngleUnit, SessionConfig, UrdfConfig, MAX_LENGTH_MM};

#[derive(clap::Args, Debug)]
pub struct MocapArgs {
    /// the motion-capture table (CSV with a header)
    pub table: PathBuf,
    /// robot.toml, or a URDF (then --base-link, --tip-link and --marker say which chain)
    #[arg(long)]
    pub robot: PathBuf,
    #[command(flatten)]
    pub chain: ChainArgs,
    /// the tracked body on the tip: columns BODY_x, BODY_y, BODY_z
    #[arg(long)]
    pub body: String,
    /// a body fixed to the robot's base: columns REF_x, REF_y, REF_z and REF_qx, REF_qy, REF_qz,
    /// REF_qw (its orientation, body to lab); positions are written in this body's frame
    #[arg(long)]
    pub reference: Option<String>,
    /// length unit of the table's positions and prismatic joint values: mm, cm, m or in
    #[arg(long, default_value = "m")]
    pub length_unit: units::LengthUnit,
    /// unit of the table's joint values: deg or rad
    #[arg(long, default_value = "rad")]
    pub joint_unit: AngleUnit,
    /// the column that names each posture (default: its row number, from 1)
    #[arg(long)]
    pub id_column: Option<String>,
    /// the session folder to write
    #[arg(long)]
    pub out: PathBuf,
    /// replace the files of an existing session folder
    #[arg(long)]
    pub force: bool,
}

/// Which chain of a URDF is the arm (the contract's `[urdf]` table, as flags).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ChainArgs {
    /// URDF: the link the robot's base frame is on
    #[arg(long)]
    pub base_link: Option<String>,
    /// URDF: the link the marker is mounted on
    #[arg(long)]
    pub tip_link: Option<String>,
    /// URDF: the marker point in tip_link's frame, mm, as x,y,z (default the origin)
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub marker: Option<Vec<f64>>,
}

/// A robot model file: a robot.toml, or a URDF with the chain flags. Returns the robot, the
/// file's text, and for a URDF the `[urdf]` table of session.toml that says the same.
pub fn load_robot(
    path: &Path,
    chain: &ChainArgs,
) -> Result<(calib::Robot, String, Option<UrdfConfig>)> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read the robot model", path.display()))?;
    let is_urdf = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("urdf"));
    if !is_urdf {
        if chain.base_link.is_some() || chain.tip_link.is_some() || chain.marker.is_some() {
            bail!("--base-link, --tip-link and --marker are for a URDF robot; a robot.toml has its [tool] point");
        }
        let robot = calib::Robot::from_toml_str(&text)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        return Ok((robot, text, None));
    }
    let (Some(base), Some(tip)) = (&chain.base_link, &chain.tip_link) else {
        bail!(
            "{} is a URDF: give --base-link and --tip-link (and --marker, mm in the tip link)",
            path.display()
        );
    };
    let marker = chain.marker.clone().unwrap_or_else(|| vec![0.0; 3]);
    if marker.len() != 3 || marker.iter().any(|v| !v.is_finite()) {
        bail!("--marker: {marker:?} is not three finite numbers (mm)");
    }
    let urdf = calib::urdf::from_urdf_str(
        &text,
        base,
        tip,
        Vector3::new(marker[0], marker[1], marker[2]),
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let table = UrdfConfig {
        base_link: base.clone(),
        tip_link: tip.clone(),
        marker: [marker[0], marker[1], marker[2]],
    };
    Ok((urdf.robot, text, Some(table)))
}

/// What an import wrote.
pub struct Imported {
    pub postures: usize,
    /// postures whose values are not all finite (written; the run flags them)
    pub incomplete: usize,
    pub frame: String,
}

/// The columns of a motion-capture table that an import reads.
struct Columns {
    /// the robot's joints, in its order
    joints: Vec<usize>,
    /// the tracked body's x, y, z
    body: Vec<usize>,
    /// the reference body's x, y, z, qx, qy, qz, qw
    reference: Option<Vec<usize>>,
    /// the posture names
    id: Option<usize>,
}

impl Columns {
    /// The columns `args` and the robot's joints name, each found in `header` (an error names
    /// the column missing and what it was for).
    fn find(
        header: &[String],
        args: &MocapArgs,
        joint_names: &[String],
        file: &str,
    ) -> Result<Columns> {
        let col = |name: &str, why: &str| -> Result<usize> {
            header
                .iter()
                .position(|h| h == name)
                .with_context(|| format!("{file}: line 1: no column `{name}` ({why})"))
        };
        let axes = |body: &str, names: &[&str], why: &str| -> Result<Vec<usize>> {
            names
                .iter()
                .map(|a| col(&format!("{body}_{a}"), why))
                .collect()
        };
        Ok(Columns {
            joints: joint_names
                .iter()
                .map(|n| col(n, "a joint of the robot"))
                .collect::<Result<_>>()?,
            body: axes(&args.body, &["x", "y", "z"], "--body position")?,
            reference: match &args.reference {
                Some(r) => Some(axes(
                    r,
                    &["x", "y", "z", "qx", "qy", "qz", "qw"],
                    "--reference pose",
                )?),
                None => None,
            },
            id: match &args.id_column {
                Some(c) => Some(col(c, "--id-column")?),
                None => None,
            },
        })
    }
}

/// One posture of the table: its joint values and the tracked body's position (mm, in the
/// reference body's frame when there is one). Empty and NaN cells (tracking lost) are NaN: the
/// run flags the posture.
fn posture(
    record: &csv::StringRecord,
    header: &[String],
    cols: &Columns,
    args: &MocapArgs,
    place: &str,
) -> Result<(Vec<f64>, Vector3<f64>)> {
    let num = |c: usize| -> Result<f64> {
        let text = record.get(c).unwrap_or("");
        if text.is_empty() {
            return Ok(f64::NAN);
        }
        text.parse::<f64>()
            .with_context(|| format!("{place}, column {}: \"{text}\" is not a number", header[c]))
    };
    let theta: Vec<f64> = cols.joints.iter().map(|&c| num(c)).collect::<Result<_>>()?;
    let to_mm = args.length_unit.to_mm();
    let b = &cols.body;
    let p = Vector3::new(num(b[0])?, num(b[1])?, num(b[2])?) * to_mm;
    let p = match &cols.reference {
        None => p,
        Some(r) => {
            let t = Vector3::new(num(r[0])?, num(r[1])?, num(r[2])?) * to_mm;
            let q = Quaternion::new(num(r[6])?, num(r[3])?, num(r[4])?, num(r[5])?);
            if q.norm() > 0.0 && q.coords.iter().all(|v| v.is_finite()) {
                // lab_from_reference = (R, t): p_in_reference = Rᵀ (p_in_lab − t)
                UnitQuaternion::from_quaternion(q).inverse() * (p - t)
            } else {
                Vector3::repeat(f64::NAN)
            }
        }
    };
    if p.iter().any(|v| v.is_finite() && v.abs() > MAX_LENGTH_MM) {
        bail!(
            "{place}: a position beyond {} m: is --length-unit {} right?",
            MAX_LENGTH_MM / 1000.0,
            args.length_unit
        );
    }
    Ok((theta, p))
}

/// The posture's name: the id column's, or its number; a plain name, each once.
fn posture_id(
    record: &csv::StringRecord,
    id_col: Option<usize>,
    postures: usize,
    seen: &mut BTreeMap<String, usize>,
    file: &str,
    line: usize,
) -> Result<String> {
    let id = match id_col {
        Some(c) => record.get(c).unwrap_or("").to_string(),
        None => (postures + 1).to_string(),
    };
    if id.is_empty() || id.contains([',', '"', '\n']) {
        bail!("{file}: line {line}: the id column gives \"{id}\": a posture needs a plain, non-empty name");
    }
    if let Some(first) = seen.insert(id.clone(), line) {
        bail!("{file}: lines {first} and {line} have the same id \"{id}\"");
    }
    Ok(id)
}

/// A value as the tables write it: `digits` decimals, or `NaN`.
fn fixed_or_nan(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        "NaN".into()
    }
}

/// The imported session's session.toml: the tables, the robot copy, the URDF chain if any.
fn session_toml(args: &MocapArgs, robot_name: &str, urdf: Option<UrdfConfig>) -> String {
    let mut config = SessionConfig::new(robot_name, "joints.csv", args.joint_unit);
    config.centres = Some("centres.csv".into());
    config.centres_unit = Some("mm".into());
    config.urdf = urdf;
    // one line: a path with a line break must not end the comment
    let from = args.table.display().to_string().replace(['\n', '\r'], " ");
    config.to_toml(&format!("written by `pipeline import-mocap` from {from}"))
}

/// Per joint, the factor from the table's value to joints.csv's (SESSION_FORMAT.md): angles stay
/// in `--joint-unit`, which session.toml's `joint_unit` names; a prismatic joint's value goes
/// from the table's `--length-unit` to robot.toml's length unit (mm for a URDF).
fn joint_scale(args: &MocapArgs, robot: &calib::Robot, robot_text: &str, urdf: bool) -> Vec<f64> {
    crate::session::JointUnits::of_robot(args.joint_unit, robot_text, urdf)
        .csv_scale(robot, args.length_unit.to_mm())
}

/// `pipeline import-mocap`: the table's postures into joints.csv and centres.csv, with a
/// session.toml and a copy of the robot beside them.
pub fn import_mocap(args: &MocapArgs) -> Result<Imported> {
    let robot_name = robot_file_name(&args.robot)?;
    let (robot, robot_text, urdf_table) = load_robot(&args.robot, &args.chain)?;
    let joint_names = robot.joint_names();
    let joint_scale = joint_scale(args, &robot, &robot_text, urdf_table.is_some());

    let bytes = std::fs::read(&args.table).with_context(|| {
        format!(
            "{}: cannot read the motion-capture table",
            args.table.display()
        )
    })?;
    let mut reader = crate::session::csv_reader(&bytes);
    let file = args.table.display().to_string();
    let header: Vec<String> = reader
        .headers()
        .with_context(|| format!("{file}: header"))?
        .iter()
        .map(String::from)
        .collect();
    let cols = Columns::find(&header, args, &joint_names, &file)?;
    let frame = args.reference.clone().unwrap_or_else(|| "lab".into());

    let mut joints_csv = format!("scan,{}\n", joint_names.join(","));
    let mut centres_csv = String::from("scan,frame,x,y,z\n");
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let (mut postures, mut incomplete) = (0, 0);
    for (i, record) in reader.records().enumerate() {
        let line = i + 2;
        let record = record.with_context(|| format!("{file}: line {line}"))?;
        if record.iter().all(|f| f.is_empty()) {
            continue;
        }
        let id = posture_id(&record, cols.id, postures, &mut seen, &file, line)?;
        let (theta, p) = posture(
            &record,
            &header,
            &cols,
            args,
            &format!("{file}: line {line}"),
        )?;
        if !(p.iter().all(|v| v.is_finite()) && theta.iter().all(|v| v.is_finite())) {
            incomplete += 1;
        }
        let values: Vec<String> = theta
            .iter()
            .zip(&joint_scale)
            .map(|(&v, &s)| fixed_or_nan(v * s, 12))
            .collect();
        let _ = writeln!(joints_csv, "{id},{}", values.join(","));
        let _ = writeln!(
            centres_csv,
            "{id},{frame},{},{},{}",
            fixed_or_nan(p.x, 6),
            fixed_or_nan(p.y, 6),
            fixed_or_nan(p.z, 6)
        );
        postures += 1;
    }
    if postures == 0 {
        bail!("{file}: no postures (only a header)");
    }

    let session_toml = session_toml(args, &robot_name, urdf_table);
    write_session(
        &args.out,
        args.force,
        &[
            ("session.toml", session_toml.as_bytes()),
            ("joints.csv", joints_csv.as_bytes()),
            ("centres.csv", centres_csv.as_bytes()),
            (robot_name.as_str(), robot_text.as_bytes()),
        ],
    )?;
    Ok(Imported {
        postures,
        incomplete,
        frame,
    })
}

/// The name the robot file keeps in the session folder (`--robot`'s file name).
pub(crate) fn robot_file_name(path: &Path) -> Result<String> {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .context("--robot: not a file name")
}

/// An existing session.toml in `dir` is kept unless `force`.
pub(crate) fn check_new_session(dir: &Path, force: bool) -> Result<()> {
    if dir.join("session.toml").exists() && !force {
        bail!(
            "{}: already a session folder (session.toml exists); pass --force to replace its files",
            dir.display()
        );
    }
    Ok(())
}

/// Writes the files of a new session folder; an existing session.toml is kept unless `force`.
pub(crate) fn write_session(dir: &Path, force: bool, files: &[(&str, &[u8])]) -> Result<()> {
    check_new_session(dir, force)?;
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    for (name, bytes) in files {
        crate::cache::write_atomic(&dir.join(name), bytes)?;
    }
    Ok(())
}
