//! A centres session from values in memory (the Python module's `calibrate`): joint values and
//! marker centres given as arrays, written as the session folder `pipeline run` reads
//! (SESSION_FORMAT.md, "Measured centres"). Every number is written in its shortest exact form,
//! so the run sees the very values it was given and gives what `pipeline run` gives on a session
//! with those tables.
use std::path::Path;

use anyhow::{Context, Result};

use crate::import::ChainArgs;
use crate::session::{AngleUnit, JointUnits, SessionConfig};

/// An argument that cannot be a session: which one, and what is wrong with it. The Python
/// module raises it as a `ValueError`; everything else a run can say is its own error.
#[derive(Debug, Clone, PartialEq)]
pub struct ArgumentError {
    /// the argument's name, as the caller spelled it (`joints`, `centres`, `scans`, …)
    pub argument: &'static str,
    pub message: String,
}

impl std::fmt::Display for ArgumentError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.argument, self.message)
    }
}

impl std::error::Error for ArgumentError {}

fn bad(argument: &'static str, message: String) -> anyhow::Error {
    ArgumentError { argument, message }.into()
}

/// The postures of a centres session, in memory.
pub struct CentresArrays<'a> {
    /// a robot.toml, or a URDF with `chain`
    pub robot: &'a Path,
    pub chain: &'a ChainArgs,
    /// the unit of revolute joints' values (prismatic joints' are mm)
    pub joint_unit: AngleUnit,
    /// one row per posture, one value per joint in the robot's order
    pub joints: &'a [Vec<f64>],
    /// each posture's marker centre, mm, in its frame
    pub centres: &'a [[f64; 3]],
    /// each posture's id (default `0001`, `0002`, …)
    pub scans: Option<&'a [String]>,
    /// the frame of every centre (one name), or of each (one per posture); default `centres`
    pub frames: Option<&'a [String]>,
    /// each centre's σ per coordinate, mm
    pub sigma: Option<&'a [f64]>,
    /// each posture's group (joints.csv's `group` column: postures the cross-validation leaves
    /// out together; an empty name: none)
    pub groups: Option<&'a [String]>,
    /// other session.toml settings (`[identification]`, `[measurement]`, `[gravity]`, …)
    pub settings: toml::Table,
}

/// What the arrays made: the number of postures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Written {
    pub postures: usize,
}

/// Writes `arrays` as a centres session in `dir` (session.toml, joints.csv, centres.csv, the
/// robot file); an existing session there is kept unless `force`. An argument that cannot be a
/// session is an [`ArgumentError`] (downcast the error to it), before anything is written.
pub fn write_centres_session(arrays: &CentresArrays, dir: &Path, force: bool) -> Result<Written> {
    let (robot, robot_text, urdf) = crate::import::load_robot(arrays.robot, arrays.chain)
        .map_err(|e| bad("robot", format!("{e:#}")))?;
    let n = arrays.joints.len();
    let scans = scan_ids(arrays.scans, n)?;
    check_arrays(arrays, &robot)?;
    let frames = frames(arrays.frames, n)?;
    check_groups(arrays.groups, n)?;

    let robot_name = crate::import::robot_file_name(arrays.robot)?;
    let mut config = SessionConfig::new(&robot_name, "joints.csv", arrays.joint_unit);
    config.centres = Some("centres.csv".into());
    config.centres_unit = Some("mm".into());
    config.urdf = urdf.clone();
    let session_toml = with_settings(&config, &arrays.settings)?;

    // prismatic joints: joints.csv has them in robot.toml's length unit (mm for a URDF)
    let scale =
        JointUnits::of_robot(arrays.joint_unit, &robot_text, urdf.is_some()).csv_scale(&robot, 1.0);
    let mut joints_csv = csv_line(
        std::iter::once("scan".to_string())
            .chain(robot.joint_names().iter().map(|s| s.to_string()))
            .chain(arrays.groups.map(|_| "group".to_string())),
    );
    let mut centres_csv = String::from(if arrays.sigma.is_some() {
        "scan,frame,x,y,z,sigma\n"
    } else {
        "scan,frame,x,y,z\n"
    });
    for (i, id) in scans.iter().enumerate() {
        let values = arrays.joints[i]
            .iter()
            .zip(&scale)
            .map(|(v, s)| exact(v * s));
        let group = arrays.groups.map(|g| g[i].clone());
        joints_csv.push_str(&csv_line(
            std::iter::once(id.clone()).chain(values).chain(group),
        ));
        let frame = &frames[if frames.len() == 1 { 0 } else { i }];
        let mut fields = vec![id.clone(), frame.clone()];
        fields.extend(arrays.centres[i].iter().map(|v| exact(*v)));
        if let Some(sigma) = arrays.sigma {
            fields.push(exact(sigma[i]));
        }
        centres_csv.push_str(&csv_line(fields.into_iter()));
    }
    crate::import::write_session(
        dir,
        force,
        &[
            ("session.toml", session_toml.as_bytes()),
            ("joints.csv", joints_csv.as_bytes()),
            ("centres.csv", centres_csv.as_bytes()),
            (robot_name.as_str(), robot_text.as_bytes()),
        ],
    )?;
    Ok(Written { postures: n })
}

/// A value in its shortest form that reads back as the same f64.
fn exact(v: f64) -> String {
    format!("{v:?}")
}

/// One CSV line, fields quoted where they must be.
fn csv_line(fields: impl Iterator<Item = String>) -> String {
    let mut line = fields
        .map(|f| {
            if f.contains([',', '"', '\n', '\r']) {
                format!("\"{}\"", f.replace('"', "\"\""))
            } else {
                f
            }
        })
        .collect::<Vec<_>>()
        .join(",");
    line.push('\n');
    line
}

/// The postures' ids: given (unique, non-empty), or `0001`, `0002`, … (wider past 9999).
fn scan_ids(given: Option<&[String]>, n: usize) -> Result<Vec<String>> {
    let Some(given) = given else {
        let width = n.to_string().len().max(4);
        return Ok((1..=n).map(|i| format!("{i:0width$}")).collect());
    };
    if given.len() != n {
        return Err(bad(
            "scans",
            format!(
                "{} ids for {n} postures (one id per row of joints)",
                given.len()
            ),
        ));
    }
    let mut seen = std::collections::BTreeMap::new();
    for (i, id) in given.iter().enumerate() {
        if id.trim().is_empty() || id.contains(['\n', '\r']) {
            return Err(bad(
                "scans",
                format!("[{i}] is {id:?}: an id is a name on one line"),
            ));
        }
        if let Some(first) = seen.insert(id.as_str(), i) {
            return Err(bad(
                "scans",
                format!("[{first}] and [{i}] are both {id:?}: each posture needs its own id"),
            ));
        }
    }
    Ok(given.to_vec())
}

/// The groups, when given: one per posture, each on one line.
fn check_groups(given: Option<&[String]>, n: usize) -> Result<()> {
    let Some(given) = given else {
        return Ok(());
    };
    if given.len() != n {
        return Err(bad(
            "groups",
            format!("{} names for {n} postures (one per posture)", given.len()),
        ));
    }
    match given
        .iter()
        .enumerate()
        .find(|(_, g)| g.contains(['\n', '\r']))
    {
        Some((i, g)) => Err(bad(
            "groups",
            format!("[{i}] is {g:?}: a group is a name on one line"),
        )),
        None => Ok(()),
    }
}

/// The frame names: one for every centre, or one per posture.
fn frames(given: Option<&[String]>, n: usize) -> Result<Vec<String>> {
    let Some(given) = given else {
        return Ok(vec![crate::centres::DEFAULT_CENTRES_FRAME.to_string()]);
    };
    if given.len() != 1 && given.len() != n {
        return Err(bad(
            "frame",
            format!(
                "{} names for {n} postures (one name for all, or one per posture)",
                given.len()
            ),
        ));
    }
    if let Some((i, f)) = given
        .iter()
        .enumerate()
        .find(|(_, f)| f.trim().is_empty() || f.contains(['\n', '\r']))
    {
        return Err(bad(
            "frame",
            format!("[{i}] is {f:?}: a frame is a name on one line"),
        ));
    }
    Ok(given.to_vec())
}

/// The arrays' shapes and values: as many centres (and σ) as postures, a value per joint, every
/// value finite.
fn check_arrays(a: &CentresArrays, robot: &calib::Robot) -> Result<()> {
    let n = a.joints.len();
    if n == 0 {
        return Err(bad("joints", "no postures (0 rows)".into()));
    }
    if a.centres.len() != n {
        return Err(bad(
            "centres",
            format!(
                "{} rows for {n} postures (one centre per row of joints)",
                a.centres.len()
            ),
        ));
    }
    let names = robot.joint_names();
    for (i, row) in a.joints.iter().enumerate() {
        if row.len() != names.len() {
            return Err(bad(
                "joints",
                format!(
                    "row {i} has {} values; the robot has {} joints ({})",
                    row.len(),
                    names.len(),
                    names.join(", ")
                ),
            ));
        }
        if let Some(j) = row.iter().position(|v| !v.is_finite()) {
            return Err(bad(
                "joints",
                format!(
                    "[{i}, {j}] is {} (joint {}): every value must be finite",
                    row[j], names[j]
                ),
            ));
        }
    }
    for (i, c) in a.centres.iter().enumerate() {
        if let Some(k) = c.iter().position(|v| !v.is_finite()) {
            return Err(bad(
                "centres",
                format!(
                    "[{i}, {k}] is {}: every coordinate must be finite (leave the posture out)",
                    c[k]
                ),
            ));
        }
    }
    if let Some(sigma) = a.sigma {
        if sigma.len() != n {
            return Err(bad(
                "sigma",
                format!("{} values for {n} postures", sigma.len()),
            ));
        }
        if let Some((i, s)) = sigma
            .iter()
            .enumerate()
            .find(|(_, s)| !(s.is_finite() && **s > 0.0))
        {
            return Err(bad(
                "sigma",
                format!("[{i}] is {s}: a standard deviation is finite and > 0 (mm)"),
            ));
        }
    }
    Ok(())
}

/// The keys `calibrate` sets from its own arguments.
const OWN_KEYS: [(&str, &str); 7] = [
    ("robot", "robot"),
    ("joints", "joints"),
    ("joint_unit", "joint_unit"),
    ("centres", "centres"),
    ("centres_unit", "centres"),
    ("scans", "(a centres session has no scans)"),
    ("urdf", "base_link, tip_link and marker"),
];

/// session.toml's text: `config` with `settings` merged in, table by table; checked as
/// session.toml is (an unknown key is an error naming it).
fn with_settings(config: &SessionConfig, settings: &toml::Table) -> Result<String> {
    let mut table = match toml::Value::try_from(config).context("the session's settings")? {
        toml::Value::Table(t) => t,
        _ => unreachable!("a struct serializes to a table"),
    };
    for (key, value) in settings {
        if let Some((_, from)) = OWN_KEYS.iter().find(|(k, _)| k == key) {
            return Err(bad(
                "settings",
                format!("`{key}` is set by calibrate's own arguments ({from})"),
            ));
        }
        match (table.get_mut(key), value) {
            (Some(toml::Value::Table(mine)), toml::Value::Table(theirs)) => {
                for (k, v) in theirs {
                    mine.insert(k.clone(), v.clone());
                }
            }
            _ => {
                table.insert(key.clone(), value.clone());
            }
        }
    }
    let merged: SessionConfig = toml::Value::Table(table)
        .try_into()
        .map_err(|e: toml::de::Error| bad("settings", e.message().to_string()))?;
    Ok(merged.to_toml("written by robot_calib.calibrate from arrays"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_values_read_back_as_the_same_number() {
        for v in [
            0.1,
            1.0 / 3.0,
            -2.5e-17,
            1e300,
            123_456.789_012_345_67,
            -0.0,
        ] {
            assert_eq!(
                exact(v).parse::<f64>().unwrap().to_bits(),
                v.to_bits(),
                "{v}"
            );
        }
    }

    #[test]
    fn csv_fields_with_commas_and_quotes_are_quoted() {
        let line = csv_line(["a,b".to_string(), "say \"hi\"".into(), "c".into()].into_iter());
        let mut r = csv::ReaderBuilder::new()
            .has_headers(false)
            .from_reader(line.as_bytes());
        let rec = r.records().next().unwrap().unwrap();
        assert_eq!(rec.iter().collect::<Vec<_>>(), ["a,b", "say \"hi\"", "c"]);
    }

    #[test]
    fn default_ids_sort_as_written() {
        let ids = scan_ids(None, 12_000).unwrap();
        assert_eq!(ids[0], "00001");
        assert_eq!(ids[11_999], "12000");
        assert_eq!(scan_ids(None, 3).unwrap(), ["0001", "0002", "0003"]);
        let e = scan_ids(Some(&["a".into(), "a".into()]), 2).unwrap_err();
        assert_eq!(e.downcast_ref::<ArgumentError>().unwrap().argument, "scans");
    }
}
