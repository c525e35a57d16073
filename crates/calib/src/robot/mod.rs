//! The robot model: revolute joint screws at home, the marker point, forward kinematics (eq. 3),
//! and the `robot.toml` format of `SESSION_FORMAT.md`.

use nalgebra::{Vector3, Vector6};

use crate::se3::{self, Rigid};

mod robot_toml;
pub use robot_toml::{
    bodies_from_toml, compliance_from_toml, compliance_to_toml, length_unit, toml_error_line,
    toml_with_masses, Location, RobotError, AXIS_UNIT_TOLERANCE, COMPLIANCE_KEYS, JOINT_KEYS,
    MARKER_KEYS, MAX_COORDINATE_MM, TOOL_KEYS, TOP_KEYS,
};

/// Joint type: a rotation about a line (value in rad) or a translation along a direction (value
/// in mm; screw `(w, 0)`, its `point` carries no information).
#[non_exhaustive]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointKind {
    /// turns about its axis (value in rad)
    Revolute,
    /// slides along its axis (value in mm)
    Prismatic,
}

impl JointKind {
    /// the name robot.toml uses: `revolute` or `prismatic`
    pub fn name(&self) -> &'static str {
        match self {
            JointKind::Revolute => "revolute",
            JointKind::Prismatic => "prismatic",
        }
    }

    /// The unit of a joint value inside the code: `rad` or `mm`.
    pub fn unit(&self) -> &'static str {
        match self {
            JointKind::Revolute => "rad",
            JointKind::Prismatic => "mm",
        }
    }
}

/// One joint at the home configuration: a unit axis direction `w` and any point `q` on the axis
/// (the screw is `ξ = (v, w)` with `v = −w × q`, eq. (1)–(2)).
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    /// the joint's name (robot.toml `name`, or `joint<i>`)
    pub name: String,
    /// revolute or prismatic
    pub kind: JointKind,
    /// unit direction of the axis at home
    pub axis: Vector3<f64>,
    /// a point on the axis, mm
    pub point: Vector3<f64>,
    /// (lower, upper): rad for a revolute joint, mm for a prismatic one
    pub limits: Option<(f64, f64)>,
}

impl Joint {
    /// The unit screw `ξ = (v, w)`: `v = −w × q` (eq. 1) for a revolute joint, `(w, 0)` for a
    /// prismatic one.
    pub fn screw(&self) -> Vector6<f64> {
        match self.kind {
            JointKind::Revolute => se3::twist(&(-self.axis.cross(&self.point)), &self.axis),
            JointKind::Prismatic => se3::twist(&self.axis, &Vector3::zeros()),
        }
    }

    /// whether the joint slides rather than turns
    pub fn is_prismatic(&self) -> bool {
        self.kind == JointKind::Prismatic
    }

    /// The joint-value step that plays the role of `angle` (rad) of a revolute joint: `angle`
    /// itself, or for a prismatic joint the same share of its travel as `angle` is of a full turn
    /// (planning margins and smallest motions; 5° ↔ 1.4% of the travel).
    pub fn step_like(&self, angle: f64) -> f64 {
        match (self.kind, self.limits) {
            (JointKind::Prismatic, Some((lo, hi))) => angle / std::f64::consts::TAU * (hi - lo),
            _ => angle,
        }
    }

    /// The point on the axis closest to the origin, `q = w × v` (the paper's `qⁿ`, eq. 9).
    pub fn foot_point(&self) -> Vector3<f64> {
        self.point - self.axis * self.axis.dot(&self.point)
    }

    /// `exp(ξ̂ θ)`: a rotation by θ (rad) about the axis line, or a translation by θ (mm) along
    /// the axis direction.
    #[inline]
    pub fn motion(&self, theta: f64) -> Rigid {
        match self.kind {
            JointKind::Revolute => se3::exp_revolute(&self.axis, &self.point, theta),
            JointKind::Prismatic => Rigid {
                rot: nalgebra::Matrix3::identity(),
                trans: self.axis * theta,
            },
        }
    }

    /// The joint moved by the rigid motion `g` (its screw becomes `Ad_g ξ`, eq. (6)).
    pub fn moved_by(&self, g: &Rigid) -> Joint {
        let axis = g.transform_vector(&self.axis);
        let axis = axis / axis.norm();
        let point = g.transform_point(&self.point);
        Joint {
            axis,
            point,
            ..self.clone()
        }
    }
}

/// A serial robot: joints base to tip, and the marker centre (tool point) at home, mm.
#[derive(Clone, Debug, PartialEq)]
pub struct Robot {
    /// the robot's name (robot.toml `name`)
    pub name: String,
    /// the joints, base first
    pub joints: Vec<Joint>,
    /// marker centre at the home configuration, mm (the marker called `tool`, index 0)
    pub tool: Vector3<f64>,
    /// further marker points on the tip (robot.toml `[[markers]]`), indices 1.., at home, mm
    pub markers: Vec<Marker>,
}

/// A further marker point on the tip (robot.toml `[[markers]]`).
#[derive(Clone, Debug, PartialEq)]
pub struct Marker {
    /// the marker's name (`tool` for index 0)
    pub name: String,
    /// centre at the home configuration, mm
    pub point: Vector3<f64>,
}

/// The name of the `[tool]` marker (index 0).
pub const TOOL_MARKER: &str = "tool";

impl Robot {
    /// Marker `m`'s centre at home (0: the `[tool]` point, then `[[markers]]` in order).
    pub fn marker_point(&self, m: usize) -> Vector3<f64> {
        if m == 0 {
            self.tool
        } else {
            self.markers[m - 1].point
        }
    }

    /// Marker `m`'s centre at home, for writing.
    pub fn marker_point_mut(&mut self, m: usize) -> &mut Vector3<f64> {
        if m == 0 {
            &mut self.tool
        } else {
            &mut self.markers[m - 1].point
        }
    }

    /// How many marker points: 1 (the tool) + `[[markers]]`.
    pub fn n_markers(&self) -> usize {
        1 + self.markers.len()
    }

    /// The marker names by index: `tool`, then `[[markers]]`.
    pub fn marker_names(&self) -> Vec<String> {
        std::iter::once(TOOL_MARKER.to_string())
            .chain(self.markers.iter().map(|m| m.name.clone()))
            .collect()
    }

    /// The index of the marker called `name`.
    pub fn marker_index(&self, name: &str) -> Option<usize> {
        self.marker_names().iter().position(|n| n == name)
    }

    /// Marker `m`'s centre at configuration `theta` (eq. 3 with that marker's point).
    pub fn marker_at(&self, theta: &[f64], m: usize) -> Vector3<f64> {
        self.pose(theta).transform_point(&self.marker_point(m))
    }

    /// number of joints
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// the joints' names, base first
    pub fn joint_names(&self) -> Vec<String> {
        self.joints.iter().map(|j| j.name.clone()).collect()
    }

    /// `exp(ξ̂₁θ₁)⋯exp(ξ̂ₙθₙ)` (eq. 3 without the tool).
    pub fn pose(&self, theta: &[f64]) -> Rigid {
        assert_eq!(theta.len(), self.joints.len(), "one angle per joint");
        let mut g = Rigid::identity();
        for (j, &t) in self.joints.iter().zip(theta) {
            g = g.compose(&j.motion(t));
        }
        g
    }

    /// Marker centre at configuration `theta` (rad), eq. (3): `exp(ξ̂₁θ₁)⋯exp(ξ̂ₙθₙ)·p₀`.
    pub fn tool_point(&self, theta: &[f64]) -> Vector3<f64> {
        self.pose(theta).transform_point(&self.tool)
    }

    /// The robot whose home is this robot's configuration `offsets`:
    /// `r2.tool_point(θ) == self.tool_point(θ + offsets)`. Exact: joint `i` becomes
    /// `Ad(G_{i−1}) ξ_i` with `G_k = exp(ξ̂₁δ₁)⋯exp(ξ̂ₖδₖ)`, and the tool `G_n p₀`.
    pub fn with_home_offsets(&self, offsets: &[f64]) -> Robot {
        assert_eq!(offsets.len(), self.joints.len(), "one offset per joint");
        let mut g = Rigid::identity();
        let mut joints = Vec::with_capacity(self.joints.len());
        for (j, &d) in self.joints.iter().zip(offsets) {
            joints.push(j.moved_by(&g));
            g = g.compose(&j.motion(d));
        }
        Robot {
            name: self.name.clone(),
            joints,
            tool: g.transform_point(&self.tool),
            markers: self.markers_moved_by(&g),
        }
    }

    fn markers_moved_by(&self, g: &Rigid) -> Vec<Marker> {
        self.markers
            .iter()
            .map(|m| Marker {
                name: m.name.clone(),
                point: g.transform_point(&m.point),
            })
            .collect()
    }

    /// The whole robot (all axes and the marker) moved by the rigid motion `g`.
    pub fn moved_by(&self, g: &Rigid) -> Robot {
        Robot {
            name: self.name.clone(),
            joints: self.joints.iter().map(|j| j.moved_by(g)).collect(),
            tool: g.transform_point(&self.tool),
            markers: self.markers_moved_by(g),
        }
    }

    /// Joint limits, or `[−π, π]` where none are given.
    pub fn limits_or_default(&self, i: usize) -> (f64, f64) {
        self.joints[i]
            .limits
            .unwrap_or((-std::f64::consts::PI, std::f64::consts::PI))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
name = "test arm"
length_unit = "mm"
angle_unit = "deg"

[[joints]]
name = "a1"
type = "revolute"
axis = [0.0, 0.0, -1.0]
point = [167.0, 0.0, 0.0]
limits = [-169.0, 169.0]

[[joints]]
name = "a2"
type = "revolute"
axis = [0, 1, 0]
point = [200.0, 0.0, 161.0]

[tool]
point = [238.0, 0.0, 640.0]
"#;

    fn err_of(text: &str) -> String {
        Robot::from_toml_str(text).unwrap_err().to_string()
    }

    #[test]
    fn parses_and_converts_units() {
        let r = Robot::from_toml_str(GOOD).unwrap();
        assert_eq!(r.dof(), 2);
        assert_eq!(r.joint_names(), vec!["a1", "a2"]);
        let (lo, hi) = r.joints[0].limits.unwrap();
        assert!(
            (lo + 169f64.to_radians()).abs() < 1e-15 && (hi - 169f64.to_radians()).abs() < 1e-15
        );
        assert_eq!(r.joints[1].limits, None);
        let m = Robot::from_toml_str(&GOOD.replace("\"mm\"", "\"m\"")).unwrap();
        assert_eq!(m.tool, Vector3::new(238000.0, 0.0, 640000.0));
        let rad = Robot::from_toml_str(&GOOD.replace("\"deg\"", "\"rad\"")).unwrap();
        assert_eq!(rad.joints[0].limits, Some((-169.0, 169.0)));
    }

    #[test]
    fn axis_normalized_within_tolerance() {
        let r = Robot::from_toml_str(&GOOD.replace("[0.0, 0.0, -1.0]", "[0.0, 0.0, -1.0000005]"))
            .unwrap();
        assert!((r.joints[0].axis.norm() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn errors_name_joint_and_field() {
        let e = err_of(&GOOD.replace("axis = [0, 1, 0]", "axis = [0, 1.2, 0]"));
        assert_eq!(
            e,
            "joint 2 (\"a2\"): axis: not a unit vector (norm 1.2); give a unit vector"
        );
        let e = err_of(&GOOD.replace("axis = [0, 1, 0]", "axis = [0, 0, 0]"));
        assert!(e.starts_with("joint 2 (\"a2\"): axis: zero vector"), "{e}");
        let e = err_of(&GOOD.replace("[-169.0, 169.0]", "[169.0, -169.0]"));
        assert!(
            e.starts_with("joint 1 (\"a1\"): limits: lower limit 169 is not below"),
            "{e}"
        );
        let e = err_of(&GOOD.replace("point = [200.0, 0.0, 161.0]", "point = [200.0, nan, 161.0]"));
        assert!(
            e.starts_with("joint 2 (\"a2\"): point: NaN is not a finite number"),
            "{e}"
        );
        let e = err_of(&GOOD.replace(
            "type = \"revolute\"\naxis = [0, 1, 0]",
            "type = \"helical\"\naxis = [0, 1, 0]",
        ));
        assert!(
            e.starts_with("joint 2 (\"a2\"): type: unknown joint type \"helical\""),
            "{e}"
        );
        // a prismatic joint must give its travel
        let e = err_of(&GOOD.replace(
            "type = \"revolute\"\naxis = [0, 1, 0]",
            "type = \"prismatic\"\naxis = [0, 1, 0]",
        ));
        assert!(
            e.starts_with("joint 2 (\"a2\"): limits: missing; a prismatic joint needs its travel"),
            "{e}"
        );
        let cut = GOOD.find("[tool]").unwrap();
        let e = err_of(&GOOD[..cut]);
        assert!(e.starts_with("tool: point: missing [tool] table"), "{e}");
        let e = err_of(&GOOD.replace("length_unit = \"mm\"", "length_unit = \"furlong\""));
        assert!(
            e.starts_with("robot: length_unit: unknown unit \"furlong\""),
            "{e}"
        );
        let e = err_of(&GOOD.replace("angle_unit = \"deg\"\n", ""));
        assert!(e.starts_with("robot: angle_unit: missing"), "{e}");
        let e = err_of(&GOOD.replace("name = \"a2\"", "name = \"a1\""));
        assert!(
            e.starts_with("joint 2 (\"a1\"): name: used by an earlier joint"),
            "{e}"
        );
        let e = err_of(&GOOD.replace("point = [167.0, 0.0, 0.0]", "point = [167.0, 0.0]"));
        assert!(
            e.starts_with("joint 1 (\"a1\"): point: expected 3 numbers"),
            "{e}"
        );
        let e = err_of("name = [");
        assert!(e.starts_with("not valid TOML: line 1, column 9: "), "{e}");
        // one line, whatever the library's message looks like
        let e = err_of(&GOOD.replace("name = \"a2\"", "name = \"a2\"\nname = \"a3\""));
        assert!(
            e.starts_with("not valid TOML: line ") && !e.contains('\n'),
            "{e}"
        );
    }

    /// issue 12: `limit = [...]` for `limits` was accepted silently (no limits, planning at ±180°).
    #[test]
    fn robot_toml_with_a_typo_limit_for_limits_is_rejected_naming_the_key() {
        let e = err_of(&GOOD.replace("limits = [-169.0, 169.0]", "limit = [-169.0, 169.0]"));
        assert_eq!(
            e,
            "joint 1 (\"a1\"): limit: unknown key (a typo?); the keys of a [[joints]] table are name, type, axis, point, limits, mass_kg, com"
        );
        let e = err_of(&GOOD.replace("length_unit", "lenght_unit = \"mm\"\nlength_unit"));
        assert!(e.starts_with("robot: lenght_unit: unknown key"), "{e}");
        let e = err_of(&GOOD.replace("[tool]\n", "[tool]\nponit = [1, 2, 3]\n"));
        assert!(e.starts_with("tool: ponit: unknown key"), "{e}");
        // the contract's optional [[markers]] tables are known
        let with_markers =
            format!("{GOOD}\n[[markers]]\nname = \"smr2\"\npoint = [250.0, 30.0, 640.0]\n");
        assert!(Robot::from_toml_str(&with_markers).is_ok());
    }

    /// issue 10: `[[markers]]` are read (unit converted), written back, named in errors, and
    /// move with the robot
    #[test]
    fn markers_round_trip_and_bad_ones_are_named() {
        let text = format!(
            "{}\n[[markers]]\nname = \"smr2\"\npoint = [0.25, 0.03, 0.64]\n",
            GOOD.replace("\"mm\"", "\"m\"")
        );
        let r = Robot::from_toml_str(&text).unwrap();
        assert_eq!(r.marker_names(), ["tool", "smr2"]);
        assert!((r.marker_point(1) - Vector3::new(250.0, 30.0, 640.0)).norm() < 1e-9);
        let back = Robot::from_toml_str(&r.to_toml_string()).unwrap();
        assert_eq!(back, r);
        let offsets = vec![0.1; r.dof()];
        let moved = r.with_home_offsets(&offsets);
        assert!((moved.marker_at(&vec![0.0; r.dof()], 1) - r.marker_at(&offsets, 1)).norm() < 1e-9);
        let bad = |extra: &str| err_of(&format!("{GOOD}\n{extra}"));
        assert_eq!(
            bad("[[markers]]\nname = \"tool\"\npoint = [1, 2, 3]\n"),
            "marker 1: name: \"tool\" is already a marker (`tool` is the [tool] point); marker names must be unique"
        );
        assert!(bad("[[markers]]\nname = \"a\"\n").starts_with("marker 1: point: missing"));
        assert!(
            bad("[[markers]]\nname = \"a\"\npoint = [1, 2, 3]\npiont = 1\n")
                .starts_with("marker 1: piont: unknown key")
        );
    }

    /// issue 12 (fuzz): a point of 1e200 mm made the identification diverge with an error that
    /// named no file
    #[test]
    fn huge_coordinates_are_a_unit_mistake_named_by_field() {
        let e = err_of(&GOOD.replace("point = [238.0, 0.0, 640.0]", "point = [1e200, 0.0, 640.0]"));
        assert!(
            e.starts_with("tool: point: [1e200, 0.0, 640.0] is farther than 1000000000 mm"),
            "{e}"
        );
        let e = err_of(&GOOD.replace("[167.0, 0.0, 0.0]", "[167.0, 0.0, 2e9]"));
        assert!(e.starts_with("joint 1 (\"a1\"): point: "), "{e}");
        // in metres the bound is 1e6 m
        let e = err_of(
            &GOOD
                .replace("\"mm\"", "\"m\"")
                .replace("[167.0, 0.0, 0.0]", "[1000001.0, 0.0, 0.0]"),
        );
        assert!(e.contains("farther than 1000000 m "), "{e}");
    }

    /// issue 12: one unit parser for lengths: robot.toml reads every unit the PLY reader reads
    #[test]
    fn robot_toml_length_units_are_the_shared_parser_s() {
        for u in units::LengthUnit::ALL {
            let r = Robot::from_toml_str(&GOOD.replace("\"mm\"", &format!("\"{}\"", u.name())))
                .unwrap();
            assert_eq!(r.tool, Vector3::new(238.0, 0.0, 640.0) * u.to_mm());
        }
    }

    /// A prismatic joint: travel in `length_unit`, value in mm, point optional, screw `(w, 0)`.
    #[test]
    fn prismatic_joint_parses_moves_and_round_trips() {
        let text = GOOD.replace("\"mm\"", "\"m\"").replace(
            "type = \"revolute\"\naxis = [0, 1, 0]\npoint = [200.0, 0.0, 161.0]",
            "type = \"prismatic\"\naxis = [0, 1, 0]\nlimits = [-0.2, 0.3]",
        );
        let r = Robot::from_toml_str(&text).unwrap();
        let j = &r.joints[1];
        assert_eq!(j.kind, JointKind::Prismatic);
        assert_eq!(j.limits, Some((-200.0, 300.0)));
        assert_eq!(j.screw(), Vector6::new(0.0, 1.0, 0.0, 0.0, 0.0, 0.0));
        // 25 mm of travel moves the marker 25 mm along y, whatever the first joint does after
        let p0 = r.tool_point(&[0.4, 0.0]);
        let p1 = r.tool_point(&[0.4, 25.0]);
        let moved = r.joints[0]
            .motion(0.4)
            .transform_vector(&Vector3::new(0.0, 25.0, 0.0));
        assert!((p1 - p0 - moved).norm() < 1e-9, "{}", p1 - p0);
        let back = Robot::from_toml_str(&r.to_toml_string()).unwrap();
        assert_eq!(back.joints[1].kind, JointKind::Prismatic);
        assert_eq!(back.joints[1].limits, Some((-200.0, 300.0)));
        assert!((back.tool_point(&[0.4, 25.0]) - p1).norm() < 1e-9);
        assert_eq!(length_unit(&text).map(|u| u.to_mm()), Some(1000.0));
    }

    #[test]
    fn toml_round_trip() {
        let r = Robot::from_toml_str(GOOD).unwrap();
        let text = r.to_toml_string();
        let r2 = Robot::from_toml_str(&text).unwrap();
        assert_eq!(r.name, r2.name);
        assert_eq!(r.joint_names(), r2.joint_names());
        assert_eq!(r.tool, r2.tool);
        for (a, b) in r.joints.iter().zip(&r2.joints) {
            assert_eq!(a.axis, b.axis);
            assert_eq!(a.point, b.point);
            match (a.limits, b.limits) {
                (None, None) => {}
                (Some(x), Some(y)) => {
                    assert!((x.0 - y.0).abs() < 1e-14 && (x.1 - y.1).abs() < 1e-14)
                }
                _ => panic!("limits lost"),
            }
        }
        // deterministic bytes
        assert_eq!(text, r2.to_toml_string());
        assert_eq!(text, r.clone().to_toml_string());
        // awkward numbers survive exactly
        let mut r3 = r.clone();
        r3.tool = Vector3::new(1.0 / 3.0, -1e-300, 12345678.901234567);
        r3.joints[1].axis = Vector3::new(1.0, 2.0, 3.0).normalize();
        let r4 = Robot::from_toml_str(&r3.to_toml_string()).unwrap();
        assert_eq!(r3.tool, r4.tool);
        assert!((r3.joints[1].axis - r4.joints[1].axis).norm() < 1e-16);
    }

    #[test]
    fn forward_kinematics_and_home_offsets() {
        let r = Robot::from_toml_str(GOOD).unwrap();
        assert_eq!(r.tool_point(&[0.0, 0.0]), r.tool);
        // a1 is about -z through (167, 0, 0): +90° takes (238,0,640) to (167, -71, 640)
        let p = r.tool_point(&[std::f64::consts::FRAC_PI_2, 0.0]);
        assert!(
            (p - Vector3::new(167.0, -71.0, 640.0)).norm() < 1e-12,
            "{p}"
        );
        let off = [0.1, -0.3];
        let r2 = r.with_home_offsets(&off);
        for t in [[0.0, 0.0], [0.5, 1.0], [-1.0, 2.0]] {
            let a = r2.tool_point(&t);
            let b = r.tool_point(&[t[0] + off[0], t[1] + off[1]]);
            assert!((a - b).norm() < 1e-10);
        }
        // the distance between two points is invariant to moving the whole robot
        let g = se3::exp(&se3::twist(
            &Vector3::new(10.0, -5.0, 3.0),
            &Vector3::new(0.3, 0.2, -0.1),
        ));
        let rm = r.moved_by(&g);
        let (a, b) = ([0.2, 0.4], [-0.7, 1.1]);
        let d0 = (r.tool_point(&a) - r.tool_point(&b)).norm();
        let d1 = (rm.tool_point(&a) - rm.tool_point(&b)).norm();
        assert!((d0 - d1).abs() < 1e-10);
    }
}
