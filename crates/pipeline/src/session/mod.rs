//! A session folder: session.toml, robot.toml, joints.csv and scans/*.ply (../shared/SESSION_FORMAT.md).
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use calib::Robot;

mod config;
mod joints;
pub use config::{AngleUnit, MarkerConfig, MarkerKind, Observations, SessionConfig, UrdfConfig};
pub(crate) use joints::parse_row;
pub use joints::{csv_reader, list_scans, parse_joints, read_joints, JointUnits, JointsRow};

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
    /// the masses gravity acts on (a URDF's `<inertial>`s, `[payload]`) and its direction:
    /// `None` when there are none or `[gravity] compliance = "off"`
    pub gravity: Option<calib::gravity::GravityModel>,
    /// the masses of `gravity` are made up (`[gravity] compliance = "links"` on a robot
    /// without masses): the torques have gravity's shape, not its size
    pub made_up_masses: bool,
    /// the rows of `centres` (empty without it)
    pub centres: Vec<crate::centres::CentreRow>,
    /// `centres` as written in session.toml, for messages
    pub centres_file: Option<String>,
}

/// The frame of PLY files directly in the scans folder (one scanner station).
pub const DEFAULT_SCAN_FRAME: &str = "scanner";

impl Session {
    /// Reads and checks a session folder; every error names the file and the field.
    pub fn load(dir: &Path) -> Result<Session> {
        let session_path = dir.join("session.toml");
        let config = read_config(dir, &session_path)?;
        let field = Field(&session_path);

        let length_unit = scanner_unit(&config, &field)?;
        let scale = length_unit.to_mm();
        let (radius_mm, template_path) = marker_geometry(&config, dir, length_unit, &field)?;
        config
            .marker
            .check_hints()
            .map_err(|(key, msg)| field.err(key, msg))?;
        let origin = config.scanner.origin.unwrap_or([0.0; 3]);
        check_point(&origin, scale).map_err(|m| field.err("scanner.origin", m))?;
        if let Some(n) = config.scanner.noise_mm {
            if !(n.is_finite() && n > 0.0 && n <= 100.0) {
                return Err(field.err(
                    "scanner.noise_mm",
                    format!("{n} is not a noise in (0, 100] mm (the data sheet's σ along the line of sight)"),
                ));
            }
        }
        let origin_mm = origin.map(|v| v * scale);
        check_settings(&config, &field)?;
        check_file_keys(&config, dir, &field)?;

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
        let (gravity, made_up_masses) = gravity_model(
            &config,
            (&robot, &robot_toml, &dir.join(&config.robot)),
            urdf.as_ref().map(|(_, c)| c),
            &field,
        )?;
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
            gravity,
            made_up_masses,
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

/// session.toml, parsed (unknown keys refused).
fn read_config(dir: &Path, session_path: &Path) -> Result<SessionConfig> {
    let text = std::fs::read_to_string(session_path).with_context(|| {
        format!(
            "{}: cannot read the session file (is {} a session folder?)",
            session_path.display(),
            dir.display()
        )
    })?;
    toml::from_str(&text).map_err(|e| {
        anyhow::anyhow!(
            "{}: {}",
            session_path.display(),
            calib::robot::toml_error_line(&text, &e)
        )
    })
}

/// `[scanner] length_unit`.
fn scanner_unit(config: &SessionConfig, field: &Field) -> Result<registration::LengthUnit> {
    config.scanner.length_unit.parse().map_err(|_| {
        field.err(
            "scanner.length_unit",
            format!(
                "\"{}\" is not {}",
                config.scanner.length_unit,
                registration::LengthUnit::expected()
            ),
        )
    })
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

/// `robot_id` (a name on one line) and `date` (a day, not a time, and not after tomorrow:
/// time zones).
fn check_identity(config: &SessionConfig, field: &Field) -> Result<()> {
    if let Some(id) = &config.robot_id {
        if id.trim().is_empty() || id.contains(['\n', '\r', '/', '\\']) {
            return Err(field.err(
                "robot_id",
                format!("{id:?} is not a robot's name (one line, no `/`: it names a folder of the fleet tables)"),
            ));
        }
    }
    if let Some(date) = &config.date {
        let (Some(day), None, None) = (date.date, date.time, date.offset) else {
            return Err(field.err(
                "date",
                format!("{date} is not a day (write it as 2026-12-20, no time)"),
            ));
        };
        let days = crate::civil::days_from_civil(
            i64::from(day.year),
            u32::from(day.month),
            u32::from(day.day),
        );
        if days > crate::civil::today() + 1 {
            return Err(field.err("date", format!("{date} is in the future")));
        }
    }
    Ok(())
}

/// The numeric settings within their ranges, and no empty path.
fn check_settings(config: &SessionConfig, field: &Field) -> Result<()> {
    check_identity(config, field)?;
    let folds = config.identification.folds;
    if !(2..=1000).contains(&folds) {
        return Err(field.err(
            "identification.folds",
            format!("{folds} is not a number of folds in 2..=1000"),
        ));
    }
    let g = config.identification.jackknife_groups;
    if g != 0 && !(3..=1000).contains(&g) {
        return Err(field.err(
            "identification.jackknife_groups",
            format!("{g} is not 0 (none) or a number of groups in 3..=1000"),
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

/// A file's key that names a folder (`joints = "/"`) is the key's mistake, and is said as such.
fn check_file_keys(config: &SessionConfig, dir: &Path, field: &Field) -> Result<()> {
    let files = [
        ("robot", Some(&config.robot)),
        ("joints", Some(&config.joints)),
    ];
    for (key, value) in files
        .into_iter()
        .chain([("centres", config.centres.as_ref())])
    {
        if let Some(v) = value.filter(|v| dir.join(v).is_dir()) {
            return Err(field.err(
                key,
                format!("\"{v}\" is a folder: give the file's path relative to the session folder"),
            ));
        }
    }
    Ok(())
}

/// The masses gravity acts on and its direction (`[gravity]`, `[payload]`, the URDF's
/// `<inertial>`s on the bodies the chain moves, or with `compliance = "links"` on a robot
/// without masses made-up ones along its links), and whether they are made up; `None` when
/// nothing the joints move has a mass or compliance is off.
fn gravity_model(
    config: &SessionConfig,
    (robot, robot_text, robot_path): (&Robot, &str, &Path),
    chain: Option<&calib::urdf::UrdfChain>,
    field: &Field,
) -> Result<(Option<calib::gravity::GravityModel>, bool)> {
    use nalgebra::Vector3;
    let g = config.gravity.clone().unwrap_or(config::GravityConfig {
        direction: [0.0, 0.0, -1.0],
        compliance: config::ComplianceMode::Auto,
    });
    let direction = Vector3::from(g.direction);
    if direction.iter().any(|v| !v.is_finite()) || direction.norm() < 1e-12 {
        return Err(field.err(
            "gravity.direction",
            format!(
                "{:?}: not a direction (three finite numbers, not all 0)",
                g.direction
            ),
        ));
    }
    let mut bodies: Vec<calib::gravity::Body> = match chain {
        Some(c) => c
            .bodies
            .iter()
            .filter(|b| b.moved_by > 0)
            .cloned()
            .collect(),
        // robot.toml's `mass_kg` and `com` of its joints
        None => calib::robot::bodies_from_toml(robot_text, robot)
            .map_err(|e| anyhow::anyhow!("{}: {e}", robot_path.display()))?,
    };
    bodies.retain(|b| b.mass_kg > 0.0);
    // a gravity-shaped term per loaded joint: only the torques' shape matters
    let made_up = g.compliance == config::ComplianceMode::Links && bodies.is_empty();
    if made_up {
        let masses = vec![config::MADE_UP_KG; robot.dof()];
        bodies = calib::gravity::along_links(robot, &masses, Vector3::zeros()).bodies;
    }
    if let Some(p) = &config.payload {
        if !p.mass_kg.is_finite() || p.mass_kg < 0.0 {
            return Err(field.err(
                "payload.mass_kg",
                format!("{}: not a mass in kg (a finite number ≥ 0)", p.mass_kg),
            ));
        }
        if p.com.iter().any(|v| !v.is_finite()) {
            return Err(field.err("payload.com", "not three finite numbers (mm)".into()));
        }
        let com = Vector3::from(p.com);
        bodies.push(calib::gravity::Body {
            name: "payload".into(),
            mass_kg: p.mass_kg,
            com: chain.map_or(com, |c| c.base_from_tip.transform_point(&com)),
            moved_by: robot.dof(),
        });
    }
    bodies.retain(|b| b.mass_kg > 0.0);
    if g.compliance == config::ComplianceMode::Off || bodies.is_empty() {
        return Ok((None, false));
    }
    Ok((
        Some(calib::gravity::GravityModel {
            direction: direction.normalize(),
            bodies,
        }),
        made_up,
    ))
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
