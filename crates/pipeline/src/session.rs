//! A session folder: session.toml, robot.toml, joints.csv and scans/*.ply (../shared/SESSION_FORMAT.md).
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use calib::Robot;
use serde::{Deserialize, Serialize};

/// `session.toml`, as written by the technician. Unknown keys are rejected so that a typo
/// (`raduis = 12.7`) is an error naming the key instead of a silently ignored setting.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SessionConfig {
    pub robot: String,
    pub joints: String,
    /// PLY scans folder; `scans/<frame>/` subfolders are scanner stations (default `scans`; it
    /// may be missing when `centres` is given)
    #[serde(default = "default_scans")]
    pub scans: String,
    pub joint_unit: AngleUnit,
    /// how scans find the marker (may be left out when every centre comes from `centres`)
    #[serde(default)]
    pub marker: MarkerConfig,
    #[serde(default)]
    pub scanner: ScannerConfig,
    /// measured centres (SESSION_FORMAT.md, "Measured centres"): a CSV relative to the session
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub centres: Option<String>,
    /// length unit of centres.csv (default `mm`)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub centres_unit: Option<String>,
    #[serde(default)]
    pub measurement: MeasurementConfig,
    #[serde(default)]
    pub identification: IdentificationConfig,
    /// `[urdf]`: which chain of a URDF `robot` is the arm and where its marker is
    pub urdf: Option<UrdfConfig>,
}

/// `[urdf]` (SESSION_FORMAT.md, "A URDF robot").
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct UrdfConfig {
    pub base_link: String,
    pub tip_link: String,
    /// marker centre in tip_link's frame, mm (default the origin)
    #[serde(default)]
    pub marker: [f64; 3],
}

/// `joint_unit`: the workspace's one angle-unit parser (the same names as robot.toml's `angle_unit`).
pub use units::AngleUnit;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum MarkerKind {
    Sphere,
    Template,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerConfig {
    #[serde(default = "default_kind")]
    pub kind: MarkerKind,
    /// sphere radius, scanner length unit
    pub radius: Option<f64>,
    /// template marker: PLY of the marker, relative to the session folder
    pub template: Option<String>,
    /// template marker: the template's point that is the tool point (template coordinates)
    pub tool_point: Option<[f64; 3]>,
    /// sphere hints for hard scenes (all optional): search box corners, scanner frame and
    /// length unit …
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crop_min: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crop_max: Option<[f64; 3]>,
    /// … distance window [near, far] from the scanner origin, scanner length unit …
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub range: Option<[f64; 2]>,
    /// … fewest points on the marker
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_support: Option<usize>,
    /// further robot.toml `[[markers]]` seen in the same scans as spheres of these radii (scanner
    /// length unit): a marker plate, reflectors of several sizes
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub radii: BTreeMap<String, f64>,
}

fn default_kind() -> MarkerKind {
    MarkerKind::Sphere
}
fn default_scans() -> String {
    "scans".into()
}

impl Default for MarkerConfig {
    fn default() -> Self {
        MarkerConfig {
            kind: MarkerKind::Sphere,
            radius: None,
            template: None,
            tool_point: None,
            crop_min: None,
            crop_max: None,
            range: None,
            min_support: None,
            radii: BTreeMap::new(),
        }
    }
}

impl MarkerConfig {
    /// Checks the hints: finite, min < max, both crop corners or none; `Err((key, message))`.
    pub fn check_hints(&self) -> std::result::Result<(), (&'static str, String)> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        match (self.crop_min, self.crop_max) {
            (None, None) => {}
            (Some(_), None) => {
                return Err(("marker.crop_max", "missing: crop_min is given".into()))
            }
            (None, Some(_)) => {
                return Err(("marker.crop_min", "missing: crop_max is given".into()))
            }
            (Some(lo), Some(hi)) => {
                if !finite(&lo) {
                    return Err(("marker.crop_min", format!("{lo:?} is not finite")));
                }
                if !finite(&hi) {
                    return Err(("marker.crop_max", format!("{hi:?} is not finite")));
                }
                if let Some(k) = (0..3).find(|&k| lo[k] >= hi[k]) {
                    return Err((
                        "marker.crop_max",
                        format!(
                            "{hi:?} is not above crop_min {lo:?} along {}",
                            ["x", "y", "z"][k]
                        ),
                    ));
                }
            }
        }
        if let Some([near, far]) = self.range {
            if !(near.is_finite() && far.is_finite() && near >= 0.0 && near < far) {
                return Err((
                    "marker.range",
                    format!("[{near}, {far}] is not a window [near, far] with 0 ≤ near < far"),
                ));
            }
        }
        if self.min_support == Some(0) {
            return Err(("marker.min_support", "0 is not a number of points".into()));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ScannerConfig {
    #[serde(default = "default_length_unit")]
    pub length_unit: String,
    pub origin: Option<[f64; 3]>,
}

fn default_length_unit() -> String {
    "mm".into()
}

impl Default for ScannerConfig {
    fn default() -> Self {
        ScannerConfig {
            length_unit: default_length_unit(),
            origin: None,
        }
    }
}

/// `[measurement]`: which pairs of scans make the distances, and how many scans are held out.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MeasurementConfig {
    /// "all", "from-first", "chain", or a CSV file (relative to the session) with `scan_a,scan_b`
    #[serde(default = "default_pairs")]
    pub pairs: String,
    /// fraction of the usable scans held out of everything, a fixed validation set (0, the
    /// default: every scan is fitted and the accuracy is cross-validated)
    #[serde(default = "default_validation")]
    pub validation: f64,
    /// joint repeatability (σ, degrees): an optional prior of the noise model, which is
    /// estimated from the residuals
    #[serde(default)]
    pub joint_repeatability_deg: f64,
    /// `pairs = "from-first"`: the scan every other is paired with (default: the first scan id)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub anchor: Option<String>,
}

fn default_pairs() -> String {
    "all".into()
}
fn default_validation() -> f64 {
    0.0
}

impl Default for MeasurementConfig {
    fn default() -> Self {
        Self {
            pairs: default_pairs(),
            validation: default_validation(),
            joint_repeatability_deg: 0.0,
            anchor: None,
        }
    }
}

/// `[identification]`: options of the least-squares identification.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct IdentificationConfig {
    #[serde(default = "default_iterations")]
    pub max_iterations: usize,
    /// Huber threshold in units of the distance σ (robust loss by IRLS); none = plain least squares
    pub huber: Option<f64>,
    /// cross-validation folds (grouped by scan), at least 2
    #[serde(default = "default_folds")]
    pub folds: usize,
}

fn default_folds() -> usize {
    5
}

fn default_iterations() -> usize {
    20
}

impl Default for IdentificationConfig {
    fn default() -> Self {
        Self {
            max_iterations: default_iterations(),
            huber: None,
            folds: default_folds(),
        }
    }
}

/// One row of joints.csv.
#[derive(Debug, Clone)]
pub struct JointsRow {
    /// 1-based line number in joints.csv
    pub line: usize,
    /// joint angles in rad, or why the row cannot be used
    pub theta: std::result::Result<Vec<f64>, String>,
}

/// A loaded session: configuration, nominal robot, joint rows and scan files.
#[derive(Debug, Clone)]
pub struct Session {
    pub dir: PathBuf,
    pub config: SessionConfig,
    pub robot: Robot,
    pub robot_toml: String,
    /// units of the joints table (and of joint values written back: compensated targets)
    pub joint_units: JointUnits,
    /// scan id → every joints.csv row naming it (more than one is a duplicate)
    pub joints: BTreeMap<String, Vec<JointsRow>>,
    pub scans_dir: PathBuf,
    /// scan id → PLY files with that stem (more than one is a duplicate)
    pub scan_files: BTreeMap<String, Vec<PathBuf>>,
    /// sphere radius in mm (sphere markers)
    pub radius_mm: Option<f64>,
    /// every sphere marker of the scans, the tool first: (robot.toml marker name, radius mm)
    pub spheres: Vec<(String, f64)>,
    pub length_unit: registration::LengthUnit,
    /// scanner optical centre in mm
    pub origin_mm: [f64; 3],
    pub template_path: Option<PathBuf>,
    /// a URDF robot: its text and the chain read from it (for calibrated_robot.urdf)
    pub urdf: Option<(String, calib::urdf::UrdfChain)>,
    /// the rows of `centres` (empty without it)
    pub centres: Vec<crate::centres::CentreRow>,
    /// `centres` as written in session.toml, for messages
    pub centres_file: Option<String>,
}

/// The frame of PLY files directly in the scans folder (one scanner station).
pub const DEFAULT_SCAN_FRAME: &str = "scanner";

impl Session {
    pub fn load(dir: &Path) -> Result<Session> {
        let session_path = dir.join("session.toml");
        let text = std::fs::read_to_string(&session_path).with_context(|| {
            format!(
                "{}: cannot read the session file (is {} a session folder?)",
                session_path.display(),
                dir.display()
            )
        })?;
        let config: SessionConfig = toml::from_str(&text).map_err(|e| {
            anyhow::anyhow!(
                "{}: {}",
                session_path.display(),
                calib::robot::toml_error_line(&text, &e)
            )
        })?;
        let field = Field(&session_path);

        let length_unit: registration::LengthUnit =
            config.scanner.length_unit.parse().map_err(|_| {
                field.err(
                    "scanner.length_unit",
                    format!(
                        "\"{}\" is not {}",
                        config.scanner.length_unit,
                        registration::LengthUnit::expected()
                    ),
                )
            })?;
        let scale = length_unit.to_mm();
        let (radius_mm, template_path) = marker_geometry(&config, dir, length_unit, &field)?;
        config
            .marker
            .check_hints()
            .map_err(|(key, msg)| field.err(key, msg))?;
        let origin = config.scanner.origin.unwrap_or([0.0; 3]);
        check_point(&origin, scale).map_err(|m| field.err("scanner.origin", m))?;
        let origin_mm = origin.map(|v| v * scale);
        check_settings(&config, &field)?;

        let LoadedRobot {
            robot,
            urdf,
            joint_units,
            robot_toml,
        } = load_robot(dir, &config, &field)?;

        let spheres = sphere_markers(&config.marker, radius_mm, scale, &robot)
            .map_err(|(f, msg)| field.err(&f, msg))?;

        let joints_path = dir.join(&config.joints);
        let joints = read_joints(&joints_path, &robot, &joint_units)?;

        let scans_dir = dir.join(&config.scans);
        // a centres session may have no scans folder at all
        let scan_files = if config.centres.is_some() && !scans_dir.exists() {
            BTreeMap::new()
        } else {
            list_scans(&scans_dir)?
        };
        if config.marker.kind == MarkerKind::Sphere && radius_mm.is_none() && !scan_files.is_empty()
        {
            return Err(field.err(
                "marker.radius",
                format!(
                    "missing: {} has PLY scans; give the sphere radius in the scanner's length unit",
                    scans_dir.display()
                ),
            ));
        }
        let (centres, centres_file) = load_centres(dir, &config, &field)?;
        if config.centres.is_none() && config.centres_unit.is_some() {
            return Err(field.err("centres_unit", "given without `centres`".into()));
        }
        Ok(Session {
            dir: dir.to_path_buf(),
            config,
            robot,
            robot_toml,
            joint_units,
            joints,
            scans_dir,
            scan_files,
            radius_mm,
            spheres,
            length_unit,
            origin_mm,
            template_path,
            urdf,
            centres,
            centres_file,
        })
    }

    /// The frame of a scan file: the name of its `scans/<frame>/` subfolder, or
    /// [`DEFAULT_SCAN_FRAME`] for a file directly in the scans folder.
    pub fn frame_of_file(&self, path: &Path) -> String {
        match path.parent() {
            Some(parent) if parent != self.scans_dir => parent
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| DEFAULT_SCAN_FRAME.into()),
            _ => DEFAULT_SCAN_FRAME.into(),
        }
    }

    /// Every scan id the session names, from the PLY files, joints.csv or centres.csv, sorted.
    pub fn scan_ids(&self) -> Vec<String> {
        let mut ids: Vec<String> = self
            .joints
            .keys()
            .chain(self.scan_files.keys())
            .chain(self.centres.iter().map(|c| &c.scan))
            .cloned()
            .collect();
        crate::scan_id::sort(&mut ids);
        ids.dedup();
        ids
    }
}

/// Errors of session.toml that name the file and the field.
struct Field<'a>(&'a Path);

impl Field<'_> {
    fn err(&self, f: &str, msg: String) -> anyhow::Error {
        anyhow::anyhow!("{}: {f}: {msg}", self.0.display())
    }
}

/// The sphere radius (mm) and the template path the `[marker]` table gives.
fn marker_geometry(
    config: &SessionConfig,
    dir: &Path,
    length_unit: registration::LengthUnit,
    field: &Field,
) -> Result<(Option<f64>, Option<PathBuf>)> {
    let scale = length_unit.to_mm();
    let radius_mm = match (config.marker.kind, config.marker.radius) {
        // a centres session without scans needs no sphere (checked below when it has PLYs)
        (MarkerKind::Sphere, None) if config.centres.is_some() => None,
        (MarkerKind::Sphere, r) => {
            let r = r.ok_or_else(|| {
                field.err(
                    "marker.radius",
                    "missing: the sphere radius in the scanner's length unit".into(),
                )
            })?;
            // a marker larger than the scanner's reach is a unit mistake
            if !(r.is_finite() && r > 0.0 && r * scale <= MAX_LENGTH_MM) {
                return Err(field.err(
                    "marker.radius",
                    format!(
                        "{r} is not a length in (0, {}] {length_unit}",
                        MAX_LENGTH_MM / scale
                    ),
                ));
            }
            Some(r * scale)
        }
        (MarkerKind::Template, _) => None,
    };
    let template_path = match config.marker.kind {
        MarkerKind::Template => {
            let t = config.marker.template.as_ref().ok_or_else(|| {
                field.err(
                    "marker.template",
                    "missing: the marker template (an STL or PLY mesh, or a PLY point cloud)"
                        .into(),
                )
            })?;
            let Some(tp) = config.marker.tool_point else {
                return Err(field.err(
                    "marker.tool_point",
                    "missing: the template point that is the tool point".into(),
                ));
            };
            check_point(&tp, scale).map_err(|m| field.err("marker.tool_point", m))?;
            Some(dir.join(t))
        }
        MarkerKind::Sphere => None,
    };
    Ok((radius_mm, template_path))
}

/// The numeric settings within their ranges, and no empty path.
fn check_settings(config: &SessionConfig, field: &Field) -> Result<()> {
    let folds = config.identification.folds;
    if !(2..=1000).contains(&folds) {
        return Err(field.err(
            "identification.folds",
            format!("{folds} is not a number of folds in 2..=1000"),
        ));
    }
    let v = config.measurement.validation;
    if !(0.0..0.9).contains(&v) {
        return Err(field.err(
            "measurement.validation",
            format!("{v} is not a fraction in [0, 0.9)"),
        ));
    }
    let jr = config.measurement.joint_repeatability_deg;
    if !(jr.is_finite() && (0.0..=MAX_JOINT_REPEATABILITY_DEG).contains(&jr)) {
        return Err(field.err(
            "measurement.joint_repeatability_deg",
            format!(
                "{jr} is not a standard deviation in [0, {MAX_JOINT_REPEATABILITY_DEG}] degrees"
            ),
        ));
    }
    let it = config.identification.max_iterations;
    if !(1..=MAX_ITERATIONS).contains(&it) {
        return Err(field.err(
            "identification.max_iterations",
            format!("{it} is not a count in [1, {MAX_ITERATIONS}]"),
        ));
    }
    if let Some(h) = config.identification.huber {
        if !(h.is_finite() && h > 0.0) {
            return Err(field.err(
                "identification.huber",
                format!("{h} is not a threshold > 0 (in units of each distance's σ; leave it out for plain least squares)"),
            ));
        }
    }
    for (key, value) in [
        ("robot", &config.robot),
        ("joints", &config.joints),
        ("scans", &config.scans),
    ] {
        if value.trim().is_empty() {
            return Err(field.err(
                key,
                "empty: give a path relative to the session folder".into(),
            ));
        }
    }
    Ok(())
}

/// The robot named by `robot`, read as robot.toml or as a URDF chain.
struct LoadedRobot {
    robot: Robot,
    /// a URDF robot: the URDF's text and the chain read from it
    urdf: Option<(String, calib::urdf::UrdfChain)>,
    joint_units: JointUnits,
    /// the cache key of the robot: its file and how it was read
    robot_toml: String,
}

fn load_robot(dir: &Path, config: &SessionConfig, field: &Field) -> Result<LoadedRobot> {
    let session_path = field.0;
    let robot_path = dir.join(&config.robot);
    let robot_toml = std::fs::read_to_string(&robot_path).with_context(|| {
        format!(
            "{}: cannot read the robot model named by `robot` in {}",
            robot_path.display(),
            session_path.display()
        )
    })?;
    let is_urdf = robot_path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("urdf"));
    let mut urdf = None;
    let robot = match (&config.urdf, is_urdf) {
        (Some(u), true) => {
            if u.marker.iter().any(|v| !v.is_finite()) {
                return Err(field.err("urdf.marker", "not three finite numbers (mm)".into()));
            }
            let chain = calib::urdf::from_urdf_str(
                &robot_toml,
                &u.base_link,
                &u.tip_link,
                nalgebra::Vector3::from(u.marker),
            )
            .map_err(|e| anyhow::anyhow!("{}: {e}", robot_path.display()))?;
            let robot = chain.robot.clone();
            urdf = Some((robot_toml.clone(), chain));
            robot
        }
        (None, true) => {
            return Err(field.err(
                "urdf",
                format!(
                    "`robot` names a URDF ({}): add a [urdf] table with base_link, tip_link and marker (mm, in tip_link's frame)",
                    config.robot
                ),
            ))
        }
        (Some(_), false) => {
            return Err(field.err(
                "urdf",
                format!("a [urdf] table, but `robot` ({}) is not a .urdf file", config.robot),
            ))
        }
        (None, false) => Robot::from_toml_str(&robot_toml)
            .map_err(|e| anyhow::anyhow!("{}: {e}", robot_path.display()))?,
    };
    // prismatic values are in robot.toml's length unit, in mm for a URDF
    let joint_units = match &config.urdf {
        Some(_) => JointUnits::mm(config.joint_unit),
        None => JointUnits::of_robot_toml(config.joint_unit, &robot_toml),
    };
    // the cache key of the robot: its file and how it was read
    let robot_toml = match &config.urdf {
        Some(u) => format!(
            "{robot_toml}\n[urdf] {} {} {:?}",
            u.base_link, u.tip_link, u.marker
        ),
        None => robot_toml,
    };
    Ok(LoadedRobot {
        robot,
        urdf,
        joint_units,
        robot_toml,
    })
}

/// The centres measured by another instrument (`centres`), and the file's name as the
/// statuses give it.
fn load_centres(
    dir: &Path,
    config: &SessionConfig,
    field: &Field,
) -> Result<(Vec<crate::centres::CentreRow>, Option<String>)> {
    let session_path = field.0;
    let centres = match &config.centres {
        None => (Vec::new(), None),
        Some(name) => {
            let unit_name = config.centres_unit.as_deref().unwrap_or("mm");
            let unit: units::LengthUnit = unit_name.parse().map_err(|_| {
                field.err(
                    "centres_unit",
                    format!("\"{unit_name}\" is not {}", units::LengthUnit::expected()),
                )
            })?;
            let path = dir.join(name);
            let bytes = std::fs::read(&path).with_context(|| {
                format!(
                    "{}: cannot read the measured centres named by `centres` in {}",
                    path.display(),
                    session_path.display()
                )
            })?;
            // statuses name the file as session.toml does; a fatal error also the folder
            let rows = crate::centres::parse(&bytes, name, unit)
                .map_err(|e| anyhow::anyhow!("{}: {e:#}", dir.display()))?;
            (rows, Some(name.replace('\\', "/")))
        }
    };
    Ok(centres)
}

/// Longest length (mm) a session value may have: 100 m, far beyond any robot cell. Larger values
/// are unit mistakes, and beyond ~1e150 their squares overflow.
pub const MAX_LENGTH_MM: f64 = 1e5;
/// `[identification] max_iterations` above this is a typo (a run does 5–20).
pub const MAX_ITERATIONS: usize = 10_000;
/// `[measurement] joint_repeatability_deg` above this is not a repeatability.
pub const MAX_JOINT_REPEATABILITY_DEG: f64 = 10.0;

/// A point given in the scanner's unit: finite and within [`MAX_LENGTH_MM`].
fn check_point(p: &[f64; 3], scale: f64) -> std::result::Result<(), String> {
    if p.iter()
        .all(|v| v.is_finite() && (v * scale).abs() <= MAX_LENGTH_MM)
    {
        Ok(())
    } else {
        Err(format!(
            "{p:?} is not a point with finite coordinates within ±{} of the origin",
            MAX_LENGTH_MM / scale
        ))
    }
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

    /// The unit name of a table value of `joint`.
    pub fn name(&self, joint: &calib::robot::Joint) -> &'static str {
        if joint.is_prismatic() {
            self.length_name
        } else {
            self.angle.name()
        }
    }
}

/// The sphere markers of a scan session, the tool first, then `[marker] radii` in robot.toml's
/// marker order: (name, radius mm). Each name must be a robot.toml `[[markers]]` marker, each
/// radius a length, and no two radii so close that the detector's free-radius band
/// ([`registration::SphereOptions`]'s `max_free_radius_deviation`, ±20%) could accept a sphere of
/// one as the other. Errors: (field, message).
fn sphere_markers(
    m: &MarkerConfig,
    radius_mm: Option<f64>,
    scale: f64,
    robot: &Robot,
) -> std::result::Result<Vec<(String, f64)>, (String, String)> {
    if m.radii.is_empty() {
        return Ok(radius_mm
            .map(|r| vec![(calib::robot::TOOL_MARKER.to_string(), r)])
            .unwrap_or_default());
    }
    if m.kind != MarkerKind::Sphere {
        return Err((
            "marker.radii".into(),
            "only sphere markers have radii".into(),
        ));
    }
    let Some(tool_r) = radius_mm else {
        return Err((
            "marker.radius".into(),
            "missing: `radii` adds markers to the tool sphere's radius".into(),
        ));
    };
    let mut out = vec![(calib::robot::TOOL_MARKER.to_string(), tool_r)];
    for (name, &r) in &m.radii {
        let f = format!("marker.radii.{name}");
        if robot.marker_index(name).is_none_or(|i| i == 0) {
            return Err((
                f,
                format!(
                    "not a robot.toml [[markers]] name (they are: {})",
                    robot.marker_names()[1..].join(", ")
                ),
            ));
        }
        if !(r.is_finite() && r > 0.0 && r * scale <= MAX_LENGTH_MM) {
            return Err((
                f,
                format!("{r} is not a length in (0, {}]", MAX_LENGTH_MM / scale),
            ));
        }
        out.push((name.clone(), r * scale));
    }
    out[1..].sort_by_key(|(n, _)| robot.marker_index(n));
    let band = registration::SphereOptions::new(1.0)
        .max_free_radius_deviation
        .unwrap_or(0.0);
    for (i, (a, ra)) in out.iter().enumerate() {
        for (b, rb) in &out[i + 1..] {
            let (lo, hi) = (ra.min(*rb), ra.max(*rb));
            if lo * (1.0 + band) >= hi * (1.0 - band) {
                let name = if a == calib::robot::TOOL_MARKER { b } else { a };
                return Err((
                    format!("marker.radii.{name}"),
                    format!(
                        "the spheres of {a} ({ra} mm) and {b} ({rb} mm) are too alike: the detector accepts a sphere within ±{:.0}% of its radius, so one could be taken for the other (radii must differ by more than {:.2}×)",
                        band * 100.0,
                        (1.0 + band) / (1.0 - band)
                    ),
                ));
            }
        }
    }
    Ok(out)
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
    if header != expected {
        bail!(
            "header is `{}` but the robot's joints are `{}`: make the first line `{}`",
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
        let theta = parse_row(&record, &names, robot, units, label);
        rows.entry(scan)
            .or_default()
            .push(JointsRow { line, theta });
    }
    Ok(rows)
}

fn parse_row(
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
        let is_ply = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case("ply"));
        if !is_ply || !path.is_file() {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joints_csv_from_a_spreadsheet_reads_and_bad_fields_name_their_column() {
        let robot = calib::presets::youbot();
        let names = robot.joint_names().join(",");
        let text = format!(
            "\u{feff}scan,{names}\r\n0001,1,2,3,4,5\r\n0002,1,x,3,4,5\r\n0003,1,2,3,4,500\r\n"
        );
        let rows = parse_joints(
            text.as_bytes(),
            &robot,
            &JointUnits::mm(AngleUnit::Deg),
            "joints.csv",
        )
        .unwrap();
        assert_eq!(
            rows["0001"][0].theta.as_ref().unwrap()[1],
            2f64.to_radians()
        );
        let bad = rows["0002"][0].theta.as_ref().unwrap_err();
        assert!(
            bad.contains(&robot.joints[1].name) && bad.contains("\"x\""),
            "{bad}"
        );
        let outside = rows["0003"][0].theta.as_ref().unwrap_err();
        assert!(outside.contains("outside the limits"), "{outside}");
        // issue 12 (fuzz): a byte that is not UTF-8 in one row made the whole table unreadable
        let mut bytes = format!("scan,{names}\n0001,1,2,3,4,5\n0002,1,").into_bytes();
        bytes.extend_from_slice(b"2\xff,3,4,5\n");
        let rows = parse_joints(
            &bytes,
            &robot,
            &JointUnits::mm(AngleUnit::Deg),
            "joints.csv",
        )
        .unwrap();
        assert!(rows["0001"][0].theta.is_ok());
        let bad = rows["0002"][0].theta.as_ref().unwrap_err();
        assert!(bad.contains("is not a number"), "{bad}");
        let wrong = parse_joints(
            b"scan,j1\n",
            &robot,
            &JointUnits::mm(AngleUnit::Deg),
            "joints.csv",
        )
        .unwrap_err()
        .to_string();
        assert!(wrong.contains("make the first line"), "{wrong}");
    }
}
