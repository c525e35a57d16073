//! URDF import (`calib::urdf`) against an independent chain computation: a string-scanning
//! reader and forward kinematics by 4×4 homogeneous transforms (origin, then the joint's rotation
//! about its axis), not the product of exponentials. On the real UR10 and TALOS URDFs in
//! `../shared/data/real/` (skipped, saying so, when absent) and on small written URDFs.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use std::path::PathBuf;

use calib::urdf::{from_urdf_str, UrdfError};
use nalgebra::{Matrix4, Rotation3, Unit, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn real(path: &str) -> Option<String> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/real")
        .join(path);
    match std::fs::read_to_string(&p) {
        Ok(t) => Some(t),
        Err(_) => {
            eprintln!(
                "skipped: {} absent (a clone of the project alone; CI has it)",
                p.display()
            );
            None
        }
    }
}

fn attr(tag: &str, name: &str) -> Option<String> {
    let key = format!(" {name}=\"");
    let i = tag.find(&key)? + key.len();
    Some(tag[i..i + tag[i..].find('"')?].to_string())
}

fn triple(s: &str) -> Vector3<f64> {
    let v: Vec<f64> = s.split_whitespace().map(|x| x.parse().unwrap()).collect();
    Vector3::new(v[0], v[1], v[2])
}

struct J {
    kind: String,
    parent: String,
    child: String,
    xyz: Vector3<f64>,
    rpy: Vector3<f64>,
    axis: Vector3<f64>,
    name: String,
}

/// The joints of a URDF by plain string scanning (no XML library).
fn scan_joints(text: &str) -> Vec<J> {
    let mut joints = Vec::new();
    for block in text.split("<joint ").skip(1) {
        let head = format!(" {}", &block[..block.find('>').unwrap()]);
        let Some(kind) = attr(&head, "type") else {
            continue; // a transmission's reference
        };
        let body = &block[..block.find("</joint>").unwrap_or(block.len())];
        let tag = |t: &str| {
            body.find(&format!("<{t} ")).map(|i| {
                format!(
                    " {}",
                    &body[i + t.len() + 1..i + body[i..].find('>').unwrap()]
                )
            })
        };
        let origin = tag("origin");
        joints.push(J {
            kind,
            name: attr(&head, "name").unwrap(),
            parent: attr(&tag("parent").unwrap(), "link").unwrap(),
            child: attr(&tag("child").unwrap(), "link").unwrap(),
            xyz: origin
                .as_ref()
                .and_then(|o| attr(o, "xyz"))
                .map_or(Vector3::zeros(), |s| triple(&s)),
            rpy: origin
                .as_ref()
                .and_then(|o| attr(o, "rpy"))
                .map_or(Vector3::zeros(), |s| triple(&s)),
            axis: tag("axis")
                .and_then(|a| attr(&a, "xyz"))
                .map_or(Vector3::x(), |s| triple(&s)),
        });
    }
    joints
}

fn homogeneous(rot: Rotation3<f64>, t: Vector3<f64>) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(rot.matrix());
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
    m
}

/// Marker position (mm) at joint values `q` (movable joints in chain order) by homogeneous FK.
fn chain_fk(
    joints: &[J],
    base: &str,
    tip: &str,
    q: &[f64],
    marker: Vector3<f64>,
) -> (Vector3<f64>, Vec<String>) {
    let mut path = Vec::new();
    let mut link = tip.to_string();
    while link != base {
        let j = joints.iter().find(|j| j.child == link).expect("chain");
        path.push(j);
        link = j.parent.clone();
    }
    path.reverse();
    let mut t = Matrix4::identity();
    let mut k = 0;
    let mut names = Vec::new();
    for j in path {
        let rpy = Rotation3::from_euler_angles(j.rpy.x, j.rpy.y, j.rpy.z);
        t *= homogeneous(rpy, j.xyz * 1000.0);
        if j.kind == "prismatic" {
            // q in mm along the unit axis of the joint frame
            t *= homogeneous(Rotation3::identity(), j.axis.normalize() * q[k]);
            k += 1;
            names.push(j.name.clone());
        } else if j.kind != "fixed" {
            let r = Rotation3::from_axis_angle(&Unit::new_normalize(j.axis), q[k]);
            t *= homogeneous(r, Vector3::zeros());
            k += 1;
            names.push(j.name.clone());
        }
    }
    let p = t * marker.push(1.0);
    (p.xyz(), names)
}

fn check(text: &str, base: &str, tip: &str, marker: Vector3<f64>, dof: usize) {
    let chain = from_urdf_str(text, base, tip, marker).unwrap();
    let joints = scan_joints(text);
    let (_, names) = chain_fk(&joints, base, tip, &vec![0.0; dof], marker);
    assert_eq!(chain.robot.joint_names(), names);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut worst: f64 = 0.0;
    for _ in 0..50 {
        let q: Vec<f64> = (0..dof).map(|_| rng.random_range(-3.0..3.0)).collect();
        let (p, _) = chain_fk(&joints, base, tip, &q, marker);
        worst = worst.max((chain.robot.tool_point(&q) - p).norm());
    }
    eprintln!("{base} → {tip}: {dof} joints, POE against homogeneous FK: {worst:.2e} mm");
    assert!(worst < 1e-6, "{worst} mm");
}

#[test]
fn ur10_urdf_matches_an_independent_chain() {
    let Some(text) = real("figaroh-ur10-camera/ur10_robot.urdf") else {
        return;
    };
    check(
        &text,
        "base_link",
        "tool0",
        Vector3::new(-32.5, -123.4, 6.1),
        6,
    );
    // SOURCE.md: the camera at (−32.5, −123.4, 6.1) mm in tool0 is at (1216.8, 296.8, −62.5) at home
    let c = from_urdf_str(
        &text,
        "base_link",
        "tool0",
        Vector3::new(-32.5, -123.4, 6.1),
    )
    .unwrap();
    assert!(
        (c.robot.tool - Vector3::new(1216.8, 296.8, -62.5)).norm() < 0.2,
        "{}",
        c.robot.tool
    );
    let lim = c.robot.joints[0].limits.unwrap();
    assert!(lim.0 < -6.0 && lim.1 > 6.0, "±2π from the URDF: {lim:?}");
}

#[test]
fn talos_urdf_matches_an_independent_chain() {
    let Some(text) = real("figaroh-talos-mocap/talos_full_v2.urdf") else {
        return;
    };
    check(
        &text,
        "base_link",
        "arm_left_7_link",
        Vector3::new(-60.0, 2.0, -71.6),
        9,
    );
    let c = from_urdf_str(
        &text,
        "base_link",
        "arm_left_7_link",
        Vector3::new(-60.0, 2.0, -71.6),
    )
    .unwrap();
    assert_eq!(c.robot.joints[0].name, "torso_1_joint");
    assert_eq!(c.robot.joints[8].name, "arm_left_7_joint");
    // SOURCE.md: that marker is at (−55.1, 296.0, −258.0) mm at home
    assert!(
        (c.robot.tool - Vector3::new(-55.1, 296.0, -258.0)).norm() < 0.2,
        "{}",
        c.robot.tool
    );
}

const SMALL: &str = r#"<?xml version="1.0"?>
<robot name="two">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0.3"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="j2" type="continuous"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.2 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 1 0"/></joint>
  <joint name="f" type="fixed"><parent link="l2"/><child link="tip"/><origin xyz="0.05 0.01 0" rpy="0.1 0.2 0.3"/></joint>
</robot>"#;

/// A lift under SMALL's two joints: a prismatic joint on a tilted frame, travel 0…0.5 m.
fn small_on_a_lift() -> String {
    SMALL
        .replace(r#"<link name="base"/>"#, r#"<link name="base"/><link name="carriage"/>"#)
        .replace(
            r#"<joint name="j1" type="revolute"><parent link="base"/>"#,
            r#"<joint name="lift" type="prismatic"><parent link="base"/><child link="carriage"/>
    <origin xyz="0.3 -0.1 0.05" rpy="0.05 -0.1 0.2"/><axis xyz="0 0.6 0.8"/><limit lower="0" upper="0.5" effort="1" velocity="1"/></joint>
  <joint name="j1" type="revolute"><parent link="carriage"/>"#,
        )
}

/// Issue 11: a prismatic URDF joint is a prismatic joint (travel m → mm), its FK matches the
/// independent chain, and a prismatic joint without limits is an error naming it.
#[test]
fn prismatic_urdf_joint_is_read_with_its_travel() {
    let text = small_on_a_lift();
    check(&text, "base", "tip", Vector3::new(10.0, 0.0, 5.0), 3);
    let c = from_urdf_str(&text, "base", "tip", Vector3::zeros()).unwrap();
    assert_eq!(c.robot.joints[0].kind, calib::robot::JointKind::Prismatic);
    assert_eq!(c.robot.joints[0].limits, Some((0.0, 500.0)));
    let no_limit = text.replace(
        r#"<limit lower="0" upper="0.5" effort="1" velocity="1"/>"#,
        "",
    );
    let e = from_urdf_str(&no_limit, "base", "tip", Vector3::zeros()).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("joint \"lift\": <limit lower upper>: missing"),
        "{e}"
    );
}

#[test]
fn small_urdf_folds_fixed_joints_and_reads_limits() {
    check(SMALL, "base", "tip", Vector3::new(10.0, 0.0, 5.0), 2);
    let c = from_urdf_str(SMALL, "base", "tip", Vector3::zeros()).unwrap();
    assert_eq!(c.robot.joints[0].limits, Some((-1.0, 1.0)));
    assert_eq!(c.robot.joints[1].limits, None, "continuous: no limits");
    assert_eq!(c.chain.len(), 3);
    assert_eq!(c.chain[2].movable, None);
}

#[test]
fn urdf_errors_name_the_joint_or_link() {
    let mimic = SMALL.replace(
        r#"<axis xyz="0 1 0"/></joint>"#,
        r#"<axis xyz="0 1 0"/><mimic joint="j1"/></joint>"#,
    );
    let e = from_urdf_str(&mimic, "base", "tip", Vector3::zeros()).unwrap_err();
    assert!(
        matches!(&e, UrdfError::Joint { joint, .. } if joint == "j2"),
        "{e}"
    );
    let floating = SMALL.replace(r#"type="continuous""#, r#"type="floating""#);
    let e = from_urdf_str(&floating, "base", "tip", Vector3::zeros()).unwrap_err();
    assert!(
        e.to_string().starts_with("joint \"j2\": type \"floating\""),
        "{e}"
    );
    let e = from_urdf_str(SMALL, "base", "nowhere", Vector3::zeros()).unwrap_err();
    assert_eq!(e, UrdfError::NoLink("nowhere".into()));
    let e = from_urdf_str(SMALL, "tip", "base", Vector3::zeros()).unwrap_err();
    assert!(matches!(e, UrdfError::NoChain { .. }), "{e}");
    let e = from_urdf_str("<robot", "a", "b", Vector3::zeros()).unwrap_err();
    assert!(matches!(e, UrdfError::Xml(_)), "{e}");
    let bad = SMALL.replace(r#"xyz="0.2 0 0""#, r#"xyz="0.2 zero 0""#);
    let e = from_urdf_str(&bad, "base", "tip", Vector3::zeros()).unwrap_err();
    assert!(
        e.to_string().contains("j2") && e.to_string().contains("0.2 zero 0"),
        "{e}"
    );
}

/// Issue 11 "URDF out": the written URDF's forward kinematics (independent homogeneous-transform
/// FK of the text) equal the calibrated model's to 1e-6 mm, and every link (visual, collision,
/// inertial) is byte for byte the input's.
fn check_written(text: &str, base: &str, tip: &str, marker: Vector3<f64>, seed: u64) {
    let chain = from_urdf_str(text, base, tip, marker).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // a calibrated robot: every axis moved by up to 2 mrad / 1 mm, the marker by 1 mm
    let calibrated = calib::synthetic::perturbed(&mut rng, &chain.robot, 2e-3, 1.0);
    let written = calib::urdf::calibrated_urdf(text, &chain, &calibrated).unwrap();
    let joints = scan_joints(&written.text);
    let dof = chain.robot.dof();
    let mut worst: f64 = 0.0;
    for _ in 0..50 {
        let q: Vec<f64> = (0..dof).map(|_| rng.random_range(-3.0..3.0)).collect();
        let (p, _) = chain_fk(&joints, base, tip, &q, written.marker);
        worst = worst.max((calibrated.tool_point(&q) - p).norm());
    }
    eprintln!(
        "{base} → {tip}: written URDF against the calibrated model: {worst:.2e} mm (marker {:?})",
        written.marker
    );
    assert!(worst < 1e-6, "{worst} mm");
    let links = |t: &str| -> Vec<String> {
        t.split("<link ")
            .skip(1)
            .map(|b| b[..b.find("</link>").unwrap_or(b.find("/>").unwrap())].to_string())
            .collect()
    };
    assert_eq!(
        links(text),
        links(&written.text),
        "links are kept byte for byte"
    );
    // and the written file reads back with the calibrated kinematics
    let back = from_urdf_str(&written.text, base, tip, written.marker).unwrap();
    let q = vec![0.5; dof];
    assert!((back.robot.tool_point(&q) - calibrated.tool_point(&q)).norm() < 1e-6);
}

#[test]
fn calibrated_urdf_reproduces_the_calibrated_model() {
    check_written(SMALL, "base", "tip", Vector3::new(10.0, 0.0, 5.0), 1);
    check_written(
        &small_on_a_lift(),
        "base",
        "tip",
        Vector3::new(10.0, 0.0, 5.0),
        4,
    );
    if let Some(t) = real("figaroh-ur10-camera/ur10_robot.urdf") {
        check_written(
            &t,
            "base_link",
            "tool0",
            Vector3::new(-32.5, -123.4, 6.1),
            2,
        );
    }
    if let Some(t) = real("figaroh-talos-mocap/talos_full_v2.urdf") {
        // the tip is the child of the last movable joint: the marker takes the correction
        check_written(
            &t,
            "base_link",
            "arm_left_7_link",
            Vector3::new(-60.0, 2.0, -71.6),
            3,
        );
    }
}
