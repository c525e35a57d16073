//! robot.toml (SESSION_FORMAT.md): reading it, with errors that name the table and the field, and
//! writing it back in mm and degrees.
use std::fmt;

use nalgebra::Vector3;

use super::{Joint, JointKind, Marker, Robot, TOOL_MARKER};

/// Where in robot.toml a problem is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Location {
    /// a top-level key
    Top,
    /// `[[joints]]` number `index` (1-based) and its name if known
    /// `[[joints]]` number `index` (1-based) and its name if known
    Joint {
        /// 1-based, as the file counts
        index: usize,
        /// the joint's `name`, when it has one
        name: Option<String>,
    },
    /// the `[tool]` table
    Tool,
    /// `[[markers]]` number `index` (1-based)
    /// `[[markers]]` number `index` (1-based)
    Marker {
        /// 1-based, as the file counts
        index: usize,
    },
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Top => write!(f, "robot"),
            Location::Joint {
                index,
                name: Some(n),
            } => write!(f, "joint {index} ({n:?})"),
            Location::Joint { index, name: None } => write!(f, "joint {index}"),
            Location::Tool => write!(f, "tool"),
            Location::Marker { index } => write!(f, "marker {index}"),
        }
    }
}

/// A robot.toml that cannot be used. `Display` names the joint (index and name) and the field.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum RobotError {
    #[error("not valid TOML: {0}")]
    /// the text is not TOML
    Syntax(String),
    #[error("{location}: {field}: {message}")]
    /// a field is missing or wrong
    Field {
        /// the table the field is in
        location: Location,
        /// the field's name
        field: String,
        /// what is wrong with it
        message: String,
    },
}

fn ferr(location: &Location, field: &str, message: impl Into<String>) -> RobotError {
    RobotError::Field {
        location: location.clone(),
        field: field.to_string(),
        message: message.into(),
    }
}

/// Factor from a length unit to mm (the workspace's one unit parser, `units`).
fn length_factor(unit: &str) -> Option<f64> {
    unit.parse::<units::LengthUnit>().ok().map(|u| u.to_mm())
}

/// Factor from an angle unit to rad (the workspace's one unit parser, `units`).
fn angle_factor(unit: &str) -> Option<f64> {
    unit.parse::<units::AngleUnit>().ok().map(|u| u.to_rad())
}

/// The keys robot.toml may have at the top, in a `[[joints]]` table and in `[tool]`.
/// `markers` is the contract's optional array of further marker points.
pub const TOP_KEYS: &[&str] = &[
    "name",
    "length_unit",
    "angle_unit",
    "joints",
    "tool",
    "markers",
    "compliance",
];
/// the keys a `[[compliance]]` table may have (calibrated_robot.toml's extension, read by
/// [`compliance_from_toml`])
pub const COMPLIANCE_KEYS: &[&str] = &["joint", "compliance"];

/// calibrated_robot.toml's `[[compliance]]` tables (docs/session-format.md, "Joint compliance
/// under gravity"): each `joint` (a name of `robot`) and its `compliance` (rad/(N·m), mm/N for
/// a prismatic joint), as (joint index, compliance); empty without them.
pub fn compliance_from_toml(text: &str, robot: &Robot) -> Result<Vec<(usize, f64)>, RobotError> {
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| RobotError::Syntax(toml_error_line(text, &e)))?;
    let top = Location::Top;
    let Some(v) = table.get("compliance") else {
        return Ok(Vec::new());
    };
    let toml::Value::Array(items) = v else {
        return Err(ferr(&top, "compliance", "expected [[compliance]] tables"));
    };
    let mut out = Vec::with_capacity(items.len());
    for (k, item) in items.iter().enumerate() {
        let at = |m: &str| ferr(&top, "compliance", format!("[[compliance]] {}: {m}", k + 1));
        let toml::Value::Table(t) = item else {
            return Err(at("expected a table"));
        };
        if let Some(key) = t.keys().find(|k| !COMPLIANCE_KEYS.contains(&k.as_str())) {
            return Err(at(&format!(
                "unknown key `{key}`; the keys are joint, compliance"
            )));
        }
        let name = t
            .get("joint")
            .and_then(|v| v.as_str())
            .ok_or_else(|| at("`joint`: missing, or not a joint name"))?;
        let j = robot
            .joints
            .iter()
            .position(|x| x.name == name)
            .ok_or_else(|| at(&format!("`joint`: \"{name}\" is not a joint of the robot")))?;
        let c = t
            .get("compliance")
            .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
            .filter(|c| c.is_finite())
            .ok_or_else(|| at("`compliance`: missing, or not a finite number"))?;
        out.push((j, c));
    }
    Ok(out)
}

/// The masses of robot.toml's `[[joints]]` tables (docs/session-format.md, "Joint compliance
/// under gravity"): a joint's `mass_kg` is the link it moves (and what is fixed to it), `com`
/// its centre of mass at home in the base frame (robot.toml's length unit; default the joint's
/// point). Empty when no joint gives a mass.
pub fn bodies_from_toml(
    text: &str,
    robot: &Robot,
) -> Result<Vec<crate::gravity::Body>, RobotError> {
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| RobotError::Syntax(toml_error_line(text, &e)))?;
    let (lunit, lf, _) = units_of(&table)?;
    let Some(toml::Value::Array(joints)) = table.get("joints") else {
        return Ok(Vec::new());
    };
    let mut out = Vec::new();
    for (k, (jv, joint)) in joints.iter().zip(&robot.joints).enumerate() {
        let Some(jt) = jv.as_table() else {
            continue;
        };
        let loc = Location::Joint {
            index: k + 1,
            name: Some(joint.name.clone()),
        };
        let mass = match jt.get("mass_kg") {
            None => {
                if jt.contains_key("com") {
                    return Err(ferr(&loc, "com", "given without mass_kg"));
                }
                continue;
            }
            Some(v) => number(v)
                .filter(|m| m.is_finite() && *m >= 0.0)
                .ok_or_else(|| ferr(&loc, "mass_kg", "not a mass in kg (a finite number ≥ 0)"))?,
        };
        let com = match numbers::<3>(jt, "com", &loc, "the centre of mass at home")? {
            Some(c) => Vector3::from(c) * lf,
            None => joint.point,
        };
        check_extent(&com, &loc, "com", lf, lunit)?;
        if mass > 0.0 {
            out.push(crate::gravity::Body {
                name: joint.name.clone(),
                mass_kg: mass,
                com,
                moved_by: k + 1,
            });
        }
    }
    Ok(out)
}

/// robot.toml of `robot` ([`Robot::to_toml_string`]) with each joint's `mass_kg` and `com` (mm)
/// from `bodies` (the bodies a joint moves first merged: their total mass at their centre of
/// mass, which gives the same gravity torques); read back by [`bodies_from_toml`].
pub fn toml_with_masses(robot: &Robot, bodies: &[crate::gravity::Body]) -> String {
    let text = robot.to_toml_string();
    let mut out = String::with_capacity(text.len() + 64 * robot.dof());
    let mut joint = 0usize;
    let mut in_joint = false;
    let flush = |out: &mut String, k: usize| {
        let of_k: Vec<&crate::gravity::Body> =
            bodies.iter().filter(|b| b.moved_by == k + 1).collect();
        let m: f64 = of_k.iter().map(|b| b.mass_kg).sum();
        if m > 0.0 {
            let c = of_k.iter().map(|b| b.com * b.mass_kg).sum::<Vector3<f64>>() / m;
            out.push_str(&format!("mass_kg = {}\n", fmt_f64(m)));
            out.push_str(&format!("com = {}\n", fmt_vec(c.as_slice())));
        }
    };
    for line in text.lines() {
        if line.is_empty() && in_joint {
            flush(&mut out, joint);
            joint += 1;
            in_joint = false;
        }
        if line == "[[joints]]" {
            in_joint = true;
        }
        out.push_str(line);
        out.push('\n');
    }
    out
}

/// calibrated_robot.toml's `[[compliance]]` tables for `(joint index, compliance)` of `robot`.
pub fn compliance_to_toml(robot: &Robot, compliance: &[(usize, f64)]) -> String {
    let mut s = String::new();
    for &(j, c) in compliance {
        let joint = &robot.joints[j];
        s.push_str(&format!(
            "\n# deflection under the gravity torque of the robot's masses: {} per {}\n",
            if joint.is_prismatic() { "mm" } else { "rad" },
            if joint.is_prismatic() { "N" } else { "N·m" }
        ));
        s.push_str("[[compliance]]\n");
        s.push_str(&format!("joint = {}\n", toml_string(&joint.name)));
        s.push_str(&format!("compliance = {c:e}\n"));
    }
    s
}
/// the keys a `[[joints]]` table may have
pub const JOINT_KEYS: &[&str] = &["name", "type", "axis", "point", "limits", "mass_kg", "com"];
/// the keys the `[tool]` table may have
pub const TOOL_KEYS: &[&str] = &["point"];
/// the keys a `[[markers]]` table may have
pub const MARKER_KEYS: &[&str] = &["name", "point"];

/// Unknown keys are an error naming the key (a typo such as `limit` for `limits` would otherwise
/// drop the limits without a word), like session.toml's.
fn reject_unknown(
    table: &toml::Table,
    known: &[&str],
    loc: &Location,
    what: &str,
) -> Result<(), RobotError> {
    match table.keys().find(|k| !known.contains(&k.as_str())) {
        None => Ok(()),
        Some(key) => Err(ferr(
            loc,
            key,
            format!(
                "unknown key (a typo?); the keys of {what} are {}",
                known.join(", ")
            ),
        )),
    }
}

fn number(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(x) => Some(*x),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

fn numbers<const N: usize>(
    table: &toml::Table,
    key: &str,
    loc: &Location,
    what: &str,
) -> Result<Option<[f64; N]>, RobotError> {
    let Some(v) = table.get(key) else {
        return Ok(None);
    };
    let toml::Value::Array(items) = v else {
        return Err(ferr(
            loc,
            key,
            format!("expected an array of {N} numbers ({what})"),
        ));
    };
    if items.len() != N {
        return Err(ferr(
            loc,
            key,
            format!("expected {N} numbers ({what}), found {}", items.len()),
        ));
    }
    let mut out = [0.0; N];
    for (o, it) in out.iter_mut().zip(items) {
        let Some(x) = number(it) else {
            return Err(ferr(
                loc,
                key,
                format!("expected numbers ({what}), found {}", it.type_str()),
            ));
        };
        if !x.is_finite() {
            return Err(ferr(loc, key, format!("{x} is not a finite number")));
        }
        *o = x;
    }
    Ok(Some(out))
}

fn string<'a>(
    table: &'a toml::Table,
    key: &str,
    loc: &Location,
) -> Result<Option<&'a str>, RobotError> {
    match table.get(key) {
        None => Ok(None),
        Some(toml::Value::String(s)) => Ok(Some(s.as_str())),
        Some(other) => Err(ferr(
            loc,
            key,
            format!("expected a string, found {}", other.type_str()),
        )),
    }
}

/// A TOML syntax error on one line: `line L, column C: message` (the library's own text spans
/// several lines, with the source quoted).
pub fn toml_error_line(text: &str, e: &toml::de::Error) -> String {
    let message = e.message().split_whitespace().collect::<Vec<_>>().join(" ");
    match e.span() {
        Some(span) => {
            let before = &text.as_bytes()[..span.start.min(text.len())];
            let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
            let column = before.iter().rev().take_while(|&&b| b != b'\n').count() + 1;
            format!("line {line}, column {column}: {message}")
        }
        None => message,
    }
}

/// Largest coordinate (mm) a robot point may have: 1000 km, far beyond any robot. Far beyond it
/// (1e150) squared distances overflow and the identification fails on NaN.
pub const MAX_COORDINATE_MM: f64 = 1e9;

fn check_extent(
    p: &Vector3<f64>,
    loc: &Location,
    key: &str,
    lf: f64,
    unit: &str,
) -> Result<(), RobotError> {
    if p.iter().all(|v| v.abs() <= MAX_COORDINATE_MM) {
        Ok(())
    } else {
        Err(ferr(
            loc,
            key,
            format!(
                "{:?} is farther than {} {unit} from the origin in some coordinate: a unit mistake?",
                [p.x / lf, p.y / lf, p.z / lf],
                MAX_COORDINATE_MM / lf
            ),
        ))
    }
}

/// Tolerance on `|axis| − 1` within which an axis is silently normalized.
pub const AXIS_UNIT_TOLERANCE: f64 = 1e-6;

/// Shortest text that reads back to the same f64, always with a decimal point or exponent (TOML float).
fn fmt_f64(x: f64) -> String {
    let x = if x == 0.0 { 0.0 } else { x }; // no "-0.0"
    format!("{x:?}")
}

fn fmt_vec(v: &[f64]) -> String {
    let items: Vec<String> = v.iter().map(|&x| fmt_f64(x)).collect();
    format!("[{}]", items.join(", "))
}

fn toml_string(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}

/// robot.toml's `length_unit` (`None` when it is missing or unknown, which
/// [`Robot::from_toml_str`] reports): prismatic joint values in joints.csv are in that unit.
pub fn length_unit(text: &str) -> Option<units::LengthUnit> {
    let table: toml::Table = text.parse().ok()?;
    table.get("length_unit")?.as_str()?.parse().ok()
}

/// robot.toml's `length_unit` and `angle_unit`: the unit's name and its factors to mm and rad.
fn units_of(table: &toml::Table) -> Result<(&str, f64, f64), RobotError> {
    let top = Location::Top;
    let lunit = string(table, "length_unit", &top)?.ok_or_else(|| {
        ferr(
            &top,
            "length_unit",
            format!("missing; give {}", units::LengthUnit::expected()),
        )
    })?;
    let lf = length_factor(lunit).ok_or_else(|| {
        ferr(
            &top,
            "length_unit",
            format!(
                "unknown unit {lunit:?}; give {}",
                units::LengthUnit::expected()
            ),
        )
    })?;
    let aunit = string(table, "angle_unit", &top)?.ok_or_else(|| {
        ferr(
            &top,
            "angle_unit",
            format!("missing; give {}", units::AngleUnit::expected()),
        )
    })?;
    let af = angle_factor(aunit).ok_or_else(|| {
        ferr(
            &top,
            "angle_unit",
            format!(
                "unknown unit {aunit:?}; give {}",
                units::AngleUnit::expected()
            ),
        )
    })?;
    Ok((lunit, lf, af))
}

/// The length unit's name, its factor to mm and the angle unit's factor to rad.
type Units<'a> = (&'a str, f64, f64);

/// The `k`-th (0-based) `[[joints]]` table; `earlier` are the joints before it (names unique).
fn parse_joint(
    jv: &toml::Value,
    k: usize,
    earlier: &[Joint],
    (lunit, lf, af): Units,
) -> Result<Joint, RobotError> {
    let mut loc = Location::Joint {
        index: k + 1,
        name: None,
    };
    let toml::Value::Table(jt) = jv else {
        return Err(ferr(&loc, "joints", "expected a table"));
    };
    // named in the error once the name is known
    if let Some(toml::Value::String(n)) = jt.get("name") {
        loc = Location::Joint {
            index: k + 1,
            name: Some(n.clone()),
        };
    }
    reject_unknown(jt, JOINT_KEYS, &loc, "a [[joints]] table")?;
    let jname = string(jt, "name", &loc)?
        .ok_or_else(|| ferr(&loc, "name", "missing"))?
        .to_string();
    loc = Location::Joint {
        index: k + 1,
        name: Some(jname.clone()),
    };
    if earlier.iter().any(|j| j.name == jname) {
        return Err(ferr(
            &loc,
            "name",
            "used by an earlier joint; joint names must be unique",
        ));
    }
    let kind = match string(jt, "type", &loc)? {
        None => {
            return Err(ferr(
                &loc,
                "type",
                "missing; give \"revolute\" or \"prismatic\"",
            ))
        }
        Some("revolute") => JointKind::Revolute,
        Some("prismatic") => JointKind::Prismatic,
        Some(other) => {
            return Err(ferr(
                &loc,
                "type",
                format!("unknown joint type {other:?}; give \"revolute\" or \"prismatic\""),
            ))
        }
    };
    let axis = joint_axis(jt, &loc)?;
    // a prismatic joint's line may be anywhere: its point may be left out
    let point = match numbers::<3>(jt, "point", &loc, "a point on the axis")? {
        Some(p) => p,
        None if kind == JointKind::Prismatic => [0.0; 3],
        None => {
            return Err(ferr(
                &loc,
                "point",
                "missing; give a point [x, y, z] on the axis",
            ))
        }
    };
    let point = Vector3::from(point) * lf;
    check_extent(&point, &loc, "point", lf, lunit)?;
    let limits = joint_limits(jt, &loc, kind, (lunit, lf, af))?;
    Ok(Joint {
        name: jname,
        kind,
        axis,
        point,
        limits,
    })
}

/// A joint's `axis`: a unit vector (within [`AXIS_UNIT_TOLERANCE`], normalized).
fn joint_axis(jt: &toml::Table, loc: &Location) -> Result<Vector3<f64>, RobotError> {
    let axis = numbers::<3>(jt, "axis", loc, "unit direction")?
        .ok_or_else(|| ferr(loc, "axis", "missing; give a unit vector [x, y, z]"))?;
    let axis = Vector3::from(axis);
    let norm = axis.norm();
    if norm < 1e-12 {
        return Err(ferr(loc, "axis", "zero vector; give a unit vector"));
    }
    if (norm - 1.0).abs() > AXIS_UNIT_TOLERANCE {
        return Err(ferr(
            loc,
            "axis",
            format!("not a unit vector (norm {norm}); give a unit vector"),
        ));
    }
    let axis = axis / norm;
    Ok(axis)
}

/// A joint's `limits` in mm or rad (a prismatic joint must have them: its travel).
fn joint_limits(
    jt: &toml::Table,
    loc: &Location,
    kind: JointKind,
    (lunit, lf, af): Units,
) -> Result<Option<(f64, f64)>, RobotError> {
    let limits = match numbers::<2>(jt, "limits", loc, "[lower, upper]")? {
        None => None,
        Some([lo, hi]) => {
            if lo >= hi {
                return Err(ferr(
                    loc,
                    "limits",
                    format!("lower limit {lo} is not below upper limit {hi}"),
                ));
            }
            // a prismatic joint's travel is a length
            let f = if kind == JointKind::Prismatic { lf } else { af };
            Some((lo * f, hi * f))
        }
    };
    if kind == JointKind::Prismatic && limits.is_none() {
        return Err(ferr(
            loc,
            "limits",
            format!("missing; a prismatic joint needs its travel [lower, upper] in {lunit}"),
        ));
    }
    Ok(limits)
}

/// The `[tool]` table's point (mm): the marker centre at home.
fn parse_tool(table: &toml::Table, lf: f64, lunit: &str) -> Result<Vector3<f64>, RobotError> {
    let tool_loc = Location::Tool;
    let tool = match table.get("tool") {
        None => {
            return Err(ferr(
                &tool_loc,
                "point",
                "missing [tool] table with point = [x, y, z] (the marker centre at home)",
            ))
        }
        Some(toml::Value::Table(t)) => {
            reject_unknown(t, TOOL_KEYS, &tool_loc, "[tool]")?;
            numbers::<3>(t, "point", &tool_loc, "marker centre at home")?.ok_or_else(|| {
                ferr(
                    &tool_loc,
                    "point",
                    "missing; give the marker centre [x, y, z] at home",
                )
            })?
        }
        Some(_) => return Err(ferr(&tool_loc, "tool", "expected a [tool] table")),
    };
    let tool = Vector3::from(tool) * lf;
    check_extent(&tool, &tool_loc, "point", lf, lunit)?;
    Ok(tool)
}

/// The `[[markers]]` tables (mm): further markers beside the tool point.
fn parse_markers(table: &toml::Table, lf: f64, lunit: &str) -> Result<Vec<Marker>, RobotError> {
    let top = Location::Top;
    let mut markers: Vec<Marker> = Vec::new();
    match table.get("markers") {
        None => {}
        Some(toml::Value::Array(arr)) => {
            for (k, mv) in arr.iter().enumerate() {
                let loc = Location::Marker { index: k + 1 };
                let toml::Value::Table(mt) = mv else {
                    return Err(ferr(&loc, "markers", "expected a [[markers]] table"));
                };
                reject_unknown(mt, MARKER_KEYS, &loc, "a [[markers]] table")?;
                let mname = string(mt, "name", &loc)?
                    .ok_or_else(|| ferr(&loc, "name", "missing"))?
                    .to_string();
                if mname == TOOL_MARKER || markers.iter().any(|m| m.name == mname) {
                    return Err(ferr(
                        &loc,
                        "name",
                        format!("{mname:?} is already a marker (`tool` is the [tool] point); marker names must be unique"),
                    ));
                }
                let point =
                    numbers::<3>(mt, "point", &loc, "marker centre at home")?.ok_or_else(|| {
                        ferr(
                            &loc,
                            "point",
                            "missing; give the marker centre [x, y, z] at home",
                        )
                    })?;
                let point = Vector3::from(point) * lf;
                check_extent(&point, &loc, "point", lf, lunit)?;
                markers.push(Marker { name: mname, point });
            }
        }
        Some(_) => return Err(ferr(&top, "markers", "expected [[markers]] tables")),
    }
    Ok(markers)
}

impl Robot {
    /// Parse the robot.toml schema of SESSION_FORMAT.md; lengths are converted to mm and angles
    /// to rad. Unknown keys are an error that names the key (see [`TOP_KEYS`], [`JOINT_KEYS`],
    /// [`TOOL_KEYS`]); a tool that extends the schema must extend these lists.
    pub fn from_toml_str(text: &str) -> Result<Robot, RobotError> {
        let table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| RobotError::Syntax(toml_error_line(text, &e)))?;
        let top = Location::Top;
        reject_unknown(&table, TOP_KEYS, &top, "robot.toml")?;
        let name = string(&table, "name", &top)?.unwrap_or("robot").to_string();
        let (lunit, lf, af) = units_of(&table)?;

        let joints_v = table.get("joints").ok_or_else(|| {
            ferr(
                &top,
                "joints",
                "missing; give one [[joints]] table per joint",
            )
        })?;
        let toml::Value::Array(jarr) = joints_v else {
            return Err(ferr(&top, "joints", "expected [[joints]] tables"));
        };
        if jarr.is_empty() {
            return Err(ferr(&top, "joints", "no joints"));
        }
        let mut joints: Vec<Joint> = Vec::with_capacity(jarr.len());
        for (k, jv) in jarr.iter().enumerate() {
            joints.push(parse_joint(jv, k, &joints, (lunit, lf, af))?);
        }
        let tool = parse_tool(&table, lf, lunit)?;
        let markers = parse_markers(&table, lf, lunit)?;
        Ok(Robot {
            name,
            joints,
            tool,
            markers,
        })
    }

    /// The same schema with `length_unit = "mm"`, `angle_unit = "deg"`; deterministic bytes
    /// (shortest round-trip decimal of every number).
    pub fn to_toml_string(&self) -> String {
        let mut s = String::new();
        s.push_str(&format!("name = {}\n", toml_string(&self.name)));
        s.push_str("length_unit = \"mm\"\nangle_unit = \"deg\"\n");
        for j in &self.joints {
            s.push_str("\n[[joints]]\n");
            s.push_str(&format!("name = {}\n", toml_string(&j.name)));
            s.push_str(&format!("type = \"{}\"\n", j.kind.name()));
            s.push_str(&format!("axis = {}\n", fmt_vec(j.axis.as_slice())));
            s.push_str(&format!("point = {}\n", fmt_vec(j.point.as_slice())));
            if let Some((lo, hi)) = j.limits {
                let l = match j.kind {
                    JointKind::Revolute => [lo.to_degrees(), hi.to_degrees()],
                    JointKind::Prismatic => [lo, hi],
                };
                s.push_str(&format!("limits = {}\n", fmt_vec(&l)));
            }
        }
        s.push_str("\n[tool]\n");
        s.push_str(&format!("point = {}\n", fmt_vec(self.tool.as_slice())));
        for m in &self.markers {
            s.push_str("\n[[markers]]\n");
            s.push_str(&format!("name = {}\n", toml_string(&m.name)));
            s.push_str(&format!("point = {}\n", fmt_vec(m.point.as_slice())));
        }
        s
    }
}
