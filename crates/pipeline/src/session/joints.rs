//! joints.csv (and every CSV table of a session): the reader, the units of joint values, the rows,
//! and the scan files of the scans folder.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use calib::Robot;
use units::AngleUnit;

/// One row of joints.csv.
#[derive(Debug, Clone)]
pub struct JointsRow {
    /// 1-based line number in joints.csv
    pub line: usize,
    /// joint angles in rad, or why the row cannot be used
    pub theta: std::result::Result<Vec<f64>, String>,
    /// the optional last column `group`: the poses of one group predict each other (a sweep, a
    /// fixture placement, a day), so the cross-validation leaves them out together
    pub group: Option<String>,
}

/// The units of joint values in a joints table: revolute joints in `angle` (session.toml
/// `joint_unit`), prismatic joints in the robot's length unit (robot.toml `length_unit`; mm for
/// a URDF), as the contract says.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointUnits {
    pub angle: AngleUnit,
    /// mm per unit of a prismatic joint's value
    pub length_mm: f64,
    /// the name of that length unit
    pub length_name: &'static str,
}

impl JointUnits {
    /// Angles in `angle`, prismatic values in mm.
    pub fn mm(angle: AngleUnit) -> JointUnits {
        JointUnits {
            angle,
            length_mm: 1.0,
            length_name: "mm",
        }
    }

    /// The units of a robot read from `robot_toml` (prismatic values in its `length_unit`).
    pub fn of_robot_toml(angle: AngleUnit, robot_toml: &str) -> JointUnits {
        match calib::robot::length_unit(robot_toml) {
            Some(u) => JointUnits {
                angle,
                length_mm: u.to_mm(),
                length_name: u.name(),
            },
            None => JointUnits::mm(angle),
        }
    }

    /// Factor from a table value of `joint` to the code's value (rad or mm).
    pub fn to_internal(self, joint: &calib::robot::Joint) -> f64 {
        if joint.is_prismatic() {
            self.length_mm
        } else {
            self.angle.to_rad()
        }
    }

    /// Per joint of `robot`, the factor from a value given elsewhere to joints.csv's: angles
    /// stay as they are, a prismatic joint's value goes from a unit of `from_mm` mm (1000 for m)
    /// to these units' length.
    pub fn csv_scale(&self, robot: &calib::Robot, from_mm: f64) -> Vec<f64> {
        robot
            .joints
            .iter()
            .map(|j| {
                if j.is_prismatic() {
                    from_mm / self.length_mm
                } else {
                    1.0
                }
            })
            .collect()
    }

    /// joints.csv's units for a robot from `robot_text`: its robot.toml `length_unit`, or mm
    /// for a URDF.
    pub fn of_robot(angle: AngleUnit, robot_text: &str, urdf: bool) -> JointUnits {
        if urdf {
            JointUnits::mm(angle)
        } else {
            JointUnits::of_robot_toml(angle, robot_text)
        }
    }

    /// The unit name of a table value of `joint`.
    pub fn name(&self, joint: &calib::robot::Joint) -> &'static str {
        if joint.is_prismatic() {
            self.length_name
        } else {
            self.angle.name()
        }
    }
}

/// Reads joints.csv. A header that does not match the robot is fatal (every row would be wrong);
/// a bad row only makes its scan unusable.
pub fn read_joints(
    path: &Path,
    robot: &Robot,
    units: &JointUnits,
) -> Result<BTreeMap<String, Vec<JointsRow>>> {
    let bytes = std::fs::read(path)
        .with_context(|| format!("{}: cannot read the joints table", path.display()))?;
    let label = path
        .file_name()
        .map_or_else(|| "joints.csv".into(), |n| n.to_string_lossy());
    parse_joints(&bytes, robot, units, &label)
        .map_err(|e| anyhow::anyhow!("{}: {e:#}", path.display()))
}

/// The reader of every CSV table a session has (joints.csv, centres.csv, imported tables): a
/// header, fields trimmed, rows of any length (a short row is the row's problem, not the file's),
/// and the UTF-8 byte-order mark spreadsheets often write skipped.
pub fn csv_reader(bytes: &[u8]) -> csv::Reader<&[u8]> {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(bytes)
}

/// A joints table (joints.csv, or compensate's targets): `label`, the file's name, starts each
/// row's problem (`joints.csv column a3: …`).
pub fn parse_joints(
    bytes: &[u8],
    robot: &Robot,
    units: &JointUnits,
    label: &str,
) -> Result<BTreeMap<String, Vec<JointsRow>>> {
    let mut reader = csv_reader(bytes);
    let header: Vec<String> = reader
        .headers()
        .context("header")?
        .iter()
        .map(|s| s.to_string())
        .collect();
    let names = robot.joint_names();
    let mut expected = vec!["scan".to_string()];
    expected.extend(names.iter().cloned());
    // an optional last column `group` (poses left out of the cross-validation together)
    let with_group = header.len() == expected.len() + 1
        && header[..expected.len()] == expected[..]
        && header[expected.len()] == "group";
    if header != expected && !with_group {
        bail!(
            "header is `{}` but the robot's joints are `{}`: make the first line `{}` (with `,group` after the joints when poses come in groups)",
            header.join(","),
            names.join(","),
            expected.join(",")
        );
    }
    let mut rows: BTreeMap<String, Vec<JointsRow>> = BTreeMap::new();
    for (i, record) in reader.byte_records().enumerate() {
        let line = i + 2;
        let record = record.with_context(|| format!("line {line}"))?;
        // a field that is not UTF-8 (a stray byte from another encoding) makes only its row
        // unusable: it reads as text that is not a number
        let record: csv::StringRecord = record
            .iter()
            .map(|f| String::from_utf8_lossy(f).into_owned())
            .collect();
        if record.iter().all(|f| f.is_empty()) {
            continue;
        }
        let scan = record.get(0).unwrap_or("").to_string();
        if scan.is_empty() {
            bail!("line {line}: empty `scan` field: give the PLY file stem of the scan");
        }
        // with a group column, a row that leaves it off (no trailing comma) has no group
        let (theta, group) = if with_group && record.len() == names.len() + 2 {
            let joints: csv::StringRecord = record.iter().take(names.len() + 1).collect();
            let group = record
                .get(names.len() + 1)
                .filter(|g| !g.is_empty())
                .map(str::to_owned);
            (parse_row(&joints, &names, robot, units, label), group)
        } else {
            (parse_row(&record, &names, robot, units, label), None)
        };
        rows.entry(scan)
            .or_default()
            .push(JointsRow { line, theta, group });
    }
    Ok(rows)
}

pub(crate) fn parse_row(
    record: &csv::StringRecord,
    names: &[String],
    robot: &Robot,
    units: &JointUnits,
    label: &str,
) -> std::result::Result<Vec<f64>, String> {
    if record.len() != names.len() + 1 {
        return Err(format!(
            "{label} row has {} fields, expected {}",
            record.len(),
            names.len() + 1
        ));
    }
    let mut theta = Vec::with_capacity(names.len());
    for (j, name) in names.iter().enumerate() {
        let text = &record[j + 1];
        let v: f64 = text
            .parse()
            .map_err(|_| format!("{label} column {name}: \"{text}\" is not a number"))?;
        if !v.is_finite() {
            return Err(format!("{label} column {name}: {text} is not finite"));
        }
        let joint = &robot.joints[j];
        let value = v * units.to_internal(joint);
        if let Some((lo, hi)) = joint.limits {
            // a little slack for rounding in the table
            let slack = 1e-6;
            if value < lo - slack || value > hi + slack {
                let f = 1.0 / units.to_internal(joint);
                return Err(format!(
                    "{label} column {name}: {v} {} is outside the limits [{:.3}, {:.3}]",
                    units.name(joint),
                    lo * f,
                    hi * f
                ));
            }
        }
        theta.push(value);
    }
    Ok(theta)
}

/// PLY files in the scans folder and in its subfolders (one level: `scans/<frame>/`, scanner
/// stations) by stem (sorted; `.ply` in any letter case). Ids are unique across the session: the
/// same stem in two places is a duplicate.
pub fn list_scans(dir: &Path) -> Result<BTreeMap<String, Vec<PathBuf>>> {
    let mut scans: BTreeMap<String, Vec<PathBuf>> = BTreeMap::new();
    let mut paths = Vec::new();
    for entry in std::fs::read_dir(dir)
        .with_context(|| format!("{}: cannot read the scans folder", dir.display()))?
    {
        let path = entry
            .with_context(|| format!("{}: cannot list", dir.display()))?
            .path();
        if path.is_dir() {
            // a hidden folder (.git, an editor's) is not a station
            if path
                .file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with('.'))
            {
                continue;
            }
            for sub in std::fs::read_dir(&path).with_context(|| {
                format!("{}: cannot read the scanner station folder", path.display())
            })? {
                paths.push(
                    sub.with_context(|| format!("{}: cannot list", path.display()))?
                        .path(),
                );
            }
        } else {
            paths.push(path);
        }
    }
    for path in paths {
        // every format of the one reader seam (PLY, xyz), by extension
        if registration::ScanFormat::from_path(&path).is_none() || !path.is_file() {
            continue;
        }
        let Some(stem) = path.file_stem().and_then(|s| s.to_str()) else {
            continue;
        };
        scans
            .entry(stem.to_string())
            .or_default()
            .push(path.clone());
    }
    for files in scans.values_mut() {
        files.sort();
    }
    Ok(scans)
}
