//! Built-in robots.

use nalgebra::Vector3;

use crate::gravity::{Body, GravityModel};
use crate::robot::{Joint, JointKind, Robot};

/// The presets a command line may name (`--robot NAME`), in the order they are listed.
pub const NAMED: [&str; 3] = ["youbot", "ur-like", "lift-ur"];

/// The preset `name` names (one of [`NAMED`]), if any: the one place a name becomes a robot.
pub fn by_name(name: &str) -> Option<Robot> {
    match name {
        "youbot" => Some(youbot()),
        "ur-like" => Some(ur_like()),
        "lift-ur" => Some(lift_ur()),
        _ => None,
    }
}

/// The KUKA youBot arm (5R) with the nominal joint screws `ξⁿ` of Table 1 of Shen et al. (2018),
/// in mm as printed there (columns `(v, w)`; the point on each axis is `q = w × v`, the point of
/// the axis closest to the base origin):
///
/// | joint | v (mm)            | w          | q = w × v (mm)  |
/// |-------|-------------------|------------|-----------------|
/// | a1    | (0, 167, 0)       | (0, 0, −1) | (167, 0, 0)     |
/// | a2    | (−161, 0, 200)    | (0, 1, 0)  | (200, 0, 161)   |
/// | a3    | (−316, 0, 200)    | (0, 1, 0)  | (200, 0, 316)   |
/// | a4    | (−451, 0, 200)    | (0, 1, 0)  | (200, 0, 451)   |
/// | a5    | (0, 198, 0)       | (0, 0, −1) | (198, 0, 0)     |
///
/// Joints 2–4 are parallel at home, and joints 1 and 5 are parallel (both vertical) at home.
///
/// **Marker point (our choice, not the paper's):** the paper does not give the tool point. We put
/// the marker centre at `(238, 0, 640)` mm, i.e. 189 mm above joint 4's axis and 40 mm off joint
/// 5's axis (the vertical line x = 198, y = 0), so that rotating joint 5 moves the marker (a marker
/// on the last axis would make joint 5 invisible to any measurement). This is also the tool point
/// of the example in SESSION_FORMAT.md.
///
/// **Limits (approximate):** the paper gives none; we use the joint ranges of the KUKA youBot arm
/// data sheet as commonly quoted (a1 ±169°, a2 −65°…+90°, a3 −151°…+146°, a4 ±102.5°,
/// a5 ±167.5°). The data sheet measures the angles from its own mechanical zero and with its own
/// signs, not from Table 1's home (arm stretched upwards), so treat them as approximate ranges
/// around this model's home; all of them contain 0.
pub fn youbot() -> Robot {
    let deg = std::f64::consts::PI / 180.0;
    // (name, v, w, limits in degrees) from Table 1
    type Row = (&'static str, [f64; 3], [f64; 3], (f64, f64));
    let table: [Row; 5] = [
        ("a1", [0.0, 167.0, 0.0], [0.0, 0.0, -1.0], (-169.0, 169.0)),
        ("a2", [-161.0, 0.0, 200.0], [0.0, 1.0, 0.0], (-65.0, 90.0)),
        ("a3", [-316.0, 0.0, 200.0], [0.0, 1.0, 0.0], (-151.0, 146.0)),
        ("a4", [-451.0, 0.0, 200.0], [0.0, 1.0, 0.0], (-102.5, 102.5)),
        ("a5", [0.0, 198.0, 0.0], [0.0, 0.0, -1.0], (-167.5, 167.5)),
    ];
    let joints = table
        .iter()
        .map(|(name, v, w, (lo, hi))| {
            let v = Vector3::from(*v);
            let w = Vector3::from(*w);
            Joint {
                name: name.to_string(),
                kind: JointKind::Revolute,
                axis: w,
                point: w.cross(&v),
                limits: Some((lo * deg, hi * deg)),
            }
        })
        .collect();
    Robot {
        name: "KUKA youBot arm".to_string(),
        joints,
        tool: Vector3::new(238.0, 0.0, 640.0),
        markers: Vec::new(),
    }
}

/// A UR10-like 6R arm in the product-of-exponentials form of Lynch & Park, *Modern Robotics*
/// (example 4.5, with UR10 lengths): shoulder height H1 = 127.3, upper arm L1 = 612, forearm
/// L2 = 572.3, wrist offsets W1 = 163.9, W2 = 92.2, H2 = 115.7 (mm). Axes 2, 3, 4 and 6 are
/// parallel at home, as on every UR arm (and axes 2–3 on most industrial arms): the special
/// geometry where the rank at the nominal is lower than at any real robot. The marker sits 50 mm
/// beyond the flange along its axis. Limits ±180°.
pub fn ur_like() -> Robot {
    let (h1, l1, l2, w1, w2, h2) = (127.3, 612.0, 572.3, 163.9, 92.2, 115.7);
    let deg = std::f64::consts::PI / 180.0;
    let rows: [(&str, [f64; 3], [f64; 3]); 6] = [
        ("shoulder_pan", [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]),
        ("shoulder_lift", [0.0, 1.0, 0.0], [0.0, 0.0, h1]),
        ("elbow", [0.0, 1.0, 0.0], [l1, 0.0, h1]),
        ("wrist_1", [0.0, 1.0, 0.0], [l1 + l2, 0.0, h1]),
        ("wrist_2", [0.0, 0.0, -1.0], [l1 + l2, w1, 0.0]),
        ("wrist_3", [0.0, 1.0, 0.0], [l1 + l2, 0.0, h1 - h2]),
    ];
    Robot {
        name: "UR10-like arm".to_string(),
        joints: rows
            .iter()
            .map(|(name, w, q)| Joint {
                name: name.to_string(),
                kind: JointKind::Revolute,
                axis: Vector3::from(*w),
                point: Vector3::from(*q),
                limits: Some((-180.0 * deg, 180.0 * deg)),
            })
            .collect(),
        tool: Vector3::new(l1 + l2, w1 + w2 + 50.0, h1 - h2),
        markers: Vec::new(),
    }
}

/// [`ur_like`] on a vertical lift: a prismatic joint `lift` (travel 0…600 mm along z) under the
/// arm, as on a mobile manipulator's torso or a linear axis. Axes 2–4 stay parallel.
pub fn lift_ur() -> Robot {
    let mut r = ur_like();
    r.name = "UR10-like arm on a lift".to_string();
    r.joints.insert(
        0,
        Joint {
            name: "lift".to_string(),
            kind: JointKind::Prismatic,
            axis: Vector3::z(),
            point: Vector3::zeros(),
            limits: Some((0.0, 600.0)),
        },
    );
    r
}

/// Masses for [`ur_like`] of a UR10's size (UR's published link masses 7.1, 12.7, 4.27, 2.0,
/// 2.0, 0.365 kg; centres of mass placed along each link) under gravity along `−z`: what
/// simulated sessions with joint compliance and the compliance tests load the arm with.
pub fn ur_like_gravity() -> GravityModel {
    let (h1, l1, l2, w1, w2, h2) = (127.3, 612.0, 572.3, 163.9, 92.2, 115.7);
    let body = |name: &str, mass_kg: f64, com: [f64; 3], moved_by: usize| Body {
        name: name.to_string(),
        mass_kg,
        com: Vector3::from(com),
        moved_by,
    };
    GravityModel {
        direction: -Vector3::z(),
        bodies: vec![
            body("shoulder", 7.1, [0.0, 20.0, h1 - 20.0], 1),
            body("upper_arm", 12.7, [l1 / 2.0, 80.0, h1], 2),
            body("forearm", 4.27, [l1 + l2 / 2.0, 20.0, h1], 3),
            body("wrist_1", 2.0, [l1 + l2, w1 - 30.0, h1], 4),
            body("wrist_2", 2.0, [l1 + l2, w1, h1 - h2 + 20.0], 5),
            body("wrist_3", 0.365, [l1 + l2, w1 + w2 - 20.0, h1 - h2], 6),
        ],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn youbot_screws_reproduce_table_1() {
        let r = youbot();
        let v_printed = [
            [0.0, 167.0, 0.0],
            [-161.0, 0.0, 200.0],
            [-316.0, 0.0, 200.0],
            [-451.0, 0.0, 200.0],
            [0.0, 198.0, 0.0],
        ];
        for (j, v) in r.joints.iter().zip(v_printed) {
            let xi = j.screw();
            assert!(
                (xi.fixed_rows::<3>(0) - Vector3::from(v)).norm() < 1e-12,
                "{}",
                j.name
            );
            assert!((j.axis.norm() - 1.0).abs() < 1e-15);
            assert!(j.axis.dot(&xi.fixed_rows::<3>(0)).abs() < 1e-12); // w·v = 0, eq. (2)
        }
        // marker off the last axis: joint 5 moves it
        let mut t = [0.0; 5];
        t[4] = 0.5;
        assert!((r.tool_point(&t) - r.tool).norm() > 10.0);
        // round trip through robot.toml
        let back = Robot::from_toml_str(&r.to_toml_string()).unwrap();
        assert_eq!(back.tool, r.tool);
        assert_eq!(back.joints.len(), 5);
    }

    /// Every name the command line lists is a preset, and no other word is.
    #[test]
    fn every_named_preset_resolves_and_nothing_else_does() {
        for name in NAMED {
            let robot = by_name(name).expect("a listed preset");
            assert!(robot.dof() > 0, "{name}");
        }
        assert_eq!(by_name("youbot"), Some(youbot()));
        assert!(by_name("YouBot").is_none() && by_name("").is_none() && by_name("ur").is_none());
    }
}
