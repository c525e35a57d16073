//! Universal Robots' calibration form: the `kinematics:` entries of ur_description's
//! `default_kinematics.yaml` (shoulder, upper_arm, forearm, wrist_1, wrist_2, wrist_3: each
//! joint's origin `x y z` (m) and `roll pitch yaw` in its parent link's frame), from which the
//! description builds its chain: origin, then the rotation about the new frame's local z.
//!
//! From a UR description's chain and a calibrated robot of its joints, each joint's frame moves
//! onto its calibrated axis (the origin to the axis's point nearest the nominal origin) and turns
//! by the smallest rotation that takes its z onto the axis, so that the rotation about the local z
//! is the calibrated one; the entries are those frames relative to their parents. The fixed joints before the first movable one
//! (base_link → base_link_inertia) and after the last (flange, tool0) stay as the description
//! has them, and the marker is given in the tip link's frame of the chain so rebuilt.
use nalgebra::{Rotation3, Vector3};

use crate::robot::Robot;
use crate::urdf::{rpy_rotation, UrdfChain, UrdfError};

/// The yaml's names of the six joints, in chain order.
pub const UR_ENTRIES: [&str; 6] = [
    "shoulder",
    "upper_arm",
    "forearm",
    "wrist_1",
    "wrist_2",
    "wrist_3",
];

/// The largest angle (rad) between a joint's axis and its frame's z that a calibration of a UR
/// description can have made (the axes move by milliradians).
const MAX_TILT: f64 = 0.1;

/// One joint's entry.
#[derive(Clone, Debug, PartialEq)]
pub struct UrEntry {
    /// the yaml's name ([`UR_ENTRIES`])
    pub name: &'static str,
    /// the URDF joint it is
    pub joint: String,
    /// origin in the parent link's frame, mm
    pub xyz: Vector3<f64>,
    /// URDF roll, pitch, yaw (rad)
    pub rpy: Vector3<f64>,
}

/// The six entries and the marker in the chain they rebuild.
#[derive(Clone, Debug, PartialEq)]
pub struct UrKinematics {
    /// the six joints' entries, in chain order
    pub entries: Vec<UrEntry>,
    /// the marker in the tip link's frame of the rebuilt chain (mm)
    pub marker_in_tip: Vector3<f64>,
    /// the tip link
    pub tip_link: String,
}

fn not_ur(joint: &str, message: String) -> UrdfError {
    UrdfError::Joint {
        joint: joint.into(),
        message: format!("{message}: not a chain of UR's description (ur_description)"),
    }
}

/// The `kinematics:` entries of `calibrated` (a robot of `chain`'s joints, e.g. the
/// identification's result) on `chain`, a UR description's nominal chain: each joint's origin
/// moves to the point of its calibrated axis nearest the nominal origin (as in
/// [`crate::urdf::calibrated_urdf`]) and its frame turns by the smallest rotation that takes its
/// z onto the calibrated axis; the fixed joints are the description's. An error names the first
/// joint that does not fit (not six revolute joints about their frames' z, a fixed joint between
/// two of them) or a robot of other joints.
pub fn ur_kinematics(chain: &UrdfChain, calibrated: &Robot) -> Result<UrKinematics, UrdfError> {
    let movable: Vec<usize> = (0..chain.chain.len())
        .filter(|&k| chain.chain[k].movable.is_some())
        .collect();
    if movable.len() != 6 || calibrated.dof() != 6 {
        let last = chain
            .chain
            .last()
            .map_or(chain.tip_link.as_str(), |j| &j.name);
        return Err(not_ur(
            last,
            format!(
                "the chain has {} movable joints (the robot {}), UR's six",
                movable.len(),
                calibrated.dof()
            ),
        ));
    }
    let (first, last) = (movable[0], movable[5]);
    if let Some(j) = chain.chain[first..=last]
        .iter()
        .find(|j| j.movable.is_none())
    {
        return Err(not_ur(
            &j.name,
            "a fixed joint between two movable ones".into(),
        ));
    }
    // the nominal frames (where each joint was) and the rebuilt chain's (the description's
    // rule: the entries for the movable joints, its own values for the fixed ones)
    let (mut file_rot, mut file_pos) = (Rotation3::identity(), Vector3::zeros());
    let (mut rot, mut pos) = (Rotation3::identity(), Vector3::zeros());
    let mut entries = Vec::with_capacity(6);
    for j in &chain.chain {
        let nominal_origin = file_pos + file_rot * j.xyz;
        let joint_rot = file_rot * rpy_rotation(&j.rpy);
        (file_rot, file_pos) = (joint_rot, nominal_origin);
        let Some(i) = j.movable else {
            (rot, pos) = (rot * rpy_rotation(&j.rpy), pos + rot * j.xyz);
            continue;
        };
        let cj = &calibrated.joints[i];
        if !matches!(j.kind.as_str(), "revolute" | "continuous") || cj.is_prismatic() {
            return Err(not_ur(&j.name, format!("a {} joint", j.kind)));
        }
        let tilt = j
            .axis
            .normalize()
            .dot(&Vector3::z())
            .clamp(-1.0, 1.0)
            .acos();
        if tilt > MAX_TILT {
            return Err(not_ur(
                &j.name,
                format!(
                    "its axis ({} {} {}) is {:.1}° from its frame's z",
                    j.axis.x,
                    j.axis.y,
                    j.axis.z,
                    tilt.to_degrees()
                ),
            ));
        }
        // the point of the calibrated axis nearest the nominal origin, and the smallest turn
        // of the nominal frame that takes its z onto the calibrated axis
        let w = cj.axis.normalize();
        let origin = cj.point + w * w.dot(&(nominal_origin - cj.point));
        let turn = Rotation3::rotation_between(&(joint_rot * Vector3::z()), &w)
            .unwrap_or_else(Rotation3::identity);
        let frame = turn * joint_rot;
        let (roll, pitch, yaw) = (rot.inverse() * frame).euler_angles();
        entries.push(UrEntry {
            name: UR_ENTRIES[entries.len()],
            joint: j.name.clone(),
            xyz: rot.inverse() * (origin - pos),
            rpy: Vector3::new(roll, pitch, yaw),
        });
        (rot, pos) = (frame, origin);
    }
    let tool = calibrated.tool;
    Ok(UrKinematics {
        entries,
        marker_in_tip: rot.inverse() * (tool - pos),
        tip_link: chain.tip_link.clone(),
    })
}

/// A UR5-like description, for tests and examples: the layout of ur_description (base_link →
/// base_link_inertia turned by π, six joints about their local z, flange and tool0 fixed) with
/// the UR5's public DH figures, links without inertials.
pub fn ur5_like_description() -> String {
    // name, parent, child, xyz (m), rpy (in halves of π), revolute
    let table = "base_fix base_link base_link_inertia 0,0,0 0,0,2 fixed
        shoulder_pan_joint base_link_inertia shoulder_link 0,0,0.089159 0,0,0 revolute
        shoulder_lift_joint shoulder_link upper_arm_link 0,0,0 1,0,0 revolute
        elbow_joint upper_arm_link forearm_link -0.425,0,0 0,0,0 revolute
        wrist_1_joint forearm_link wrist_1_link -0.39225,0,0.10915 0,0,0 revolute
        wrist_2_joint wrist_1_link wrist_2_link 0,-0.09465,0 1,0,0 revolute
        wrist_3_joint wrist_2_link wrist_3_link 0,0.0823,0 1,2,2 revolute
        flange_fix wrist_3_link flange 0,0,0 0,-1,-1 fixed
        tool0_fix flange tool0 0,0,0 1,0,1 fixed";
    let mut s = String::from(r#"<robot name="ur5_like"><link name="base_link"/>"#);
    for line in table.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        let xyz = f[3].replace(',', " ");
        let rpy: Vec<String> = f[4]
            .split(',')
            .map(|h| (h.parse::<f64>().unwrap_or(0.0) * std::f64::consts::FRAC_PI_2).to_string())
            .collect();
        let more = if f[5] == "revolute" {
            r#"<axis xyz="0 0 1"/><limit lower="-6.28" upper="6.28" effort="1" velocity="1"/>"#
        } else {
            ""
        };
        s += &format!(
            r#"<link name="{}"/><joint name="{}" type="{}"><parent link="{}"/><child link="{}"/><origin xyz="{xyz}" rpy="{}"/>{more}</joint>"#,
            f[2],
            f[0],
            f[5],
            f[1],
            f[2],
            rpy.join(" ")
        );
    }
    s + "</robot>"
}

#[cfg(test)]
mod tests {
    use nalgebra::{Matrix4, Unit};
    use rand::{Rng, SeedableRng};

    use super::*;
    use crate::urdf::from_urdf_str;

    fn transform(xyz: Vector3<f64>, rot: Rotation3<f64>) -> Matrix4<f64> {
        let mut m = rot.to_homogeneous();
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&xyz);
        m
    }

    /// The marker by ur_description's rule from the entries alone: base_link_inertia (π about z),
    /// then each entry's origin and the rotation about the local z by its joint, then the fixed
    /// flange and tool0 of the description, then the marker in tool0.
    fn rebuilt(ur: &UrKinematics, q: &[f64]) -> Vector3<f64> {
        let pi = std::f64::consts::PI;
        let half = std::f64::consts::FRAC_PI_2;
        let mut t = transform(Vector3::zeros(), Rotation3::from_euler_angles(0.0, 0.0, pi));
        for (e, &qi) in ur.entries.iter().zip(q) {
            let origin = transform(
                e.xyz,
                Rotation3::from_euler_angles(e.rpy.x, e.rpy.y, e.rpy.z),
            );
            t *= origin * transform(Vector3::zeros(), Rotation3::from_euler_angles(0.0, 0.0, qi));
        }
        t *= transform(
            Vector3::zeros(),
            Rotation3::from_euler_angles(0.0, -half, -half),
        );
        t *= transform(
            Vector3::zeros(),
            Rotation3::from_euler_angles(half, 0.0, half),
        );
        (t * ur.marker_in_tip.push(1.0)).xyz()
    }

    /// A calibrated UR-like robot (every axis moved by up to 0.5 mm and tilted by up to 3 mrad,
    /// the marker by a millimetre) as UR's entries: rebuilt by the description's rule they put
    /// the marker where the calibrated model does, to 1e-6 mm, at random joint values; the
    /// nominal robot gives back the description's own origins; a joint about another axis is
    /// named.
    #[test]
    fn the_entries_rebuild_the_calibrated_marker() {
        let text = ur5_like_description();
        let marker = Vector3::new(10.0, -20.0, 80.0);
        let chain = from_urdf_str(&text, "base_link", "tool0", marker).unwrap();
        let nominal = ur_kinematics(&chain, &chain.robot).unwrap();
        assert!((nominal.entries[3].xyz - Vector3::new(-392.25, 0.0, 109.15)).norm() < 1e-9);
        assert!((nominal.marker_in_tip - marker).norm() < 1e-9);

        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(27);
        let mut robot = chain.robot.clone();
        for j in &mut robot.joints {
            let w = j.axis;
            let e1 = w.cross(&Vector3::new(0.3, -0.7, 0.2)).normalize();
            let e2 = w.cross(&e1);
            j.point += (e1 * rng.random_range(-0.5..0.5)) + (e2 * rng.random_range(-0.5..0.5));
            let tilt = Rotation3::from_axis_angle(
                &Unit::new_normalize(e1 * rng.random_range(-1.0..1.0) + e2),
                rng.random_range(0.0..0.003),
            );
            j.axis = tilt * w;
        }
        robot.tool += Vector3::new(0.7, -0.4, 1.0);
        let ur = ur_kinematics(&chain, &robot).unwrap();
        assert_eq!(
            ur.entries.iter().map(|e| e.name).collect::<Vec<_>>(),
            UR_ENTRIES
        );
        for _ in 0..20 {
            let q: Vec<f64> = (0..6).map(|_| rng.random_range(-3.0..3.0)).collect();
            let (a, b) = (rebuilt(&ur, &q), robot.tool_point(&q));
            assert!((a - b).norm() < 1e-6, "{q:?}: {a} vs {b}");
        }
        // a joint that is not about its frame's z: named
        let bent = text.replace(
            r#"xyz="-0.425 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>"#,
            r#"xyz="-0.425 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>"#,
        );
        assert_ne!(bent, text);
        let c = from_urdf_str(&bent, "base_link", "tool0", marker).unwrap();
        let e = ur_kinematics(&c, &c.robot).unwrap_err().to_string();
        assert!(
            e.contains("elbow_joint") && e.contains("from its frame's z"),
            "{e}"
        );
    }
}
