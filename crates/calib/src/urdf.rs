//! A URDF kinematic chain as a product-of-exponentials robot (SESSION_FORMAT.md, "A URDF robot").
//!
//! The chain from `base_link` to `tip_link` is composed at q = 0 in base_link's frame: each
//! joint's origin `T_parent_joint = Trans(xyz) · Rz(yaw) Ry(pitch) Rx(roll)`, then the joint's
//! motion about (or along) `axis`, given in the joint frame. A movable joint becomes a POE joint
//! with the axis and origin it has at home (eq. 1–3); fixed joints are folded in. Lengths are
//! converted from the URDF's metres to mm. Mimic, floating and planar joints in the chain are
//! errors that name the joint. Text only: reading the file is the caller's business.

use nalgebra::{Rotation3, Vector3};

use crate::robot::{Joint, JointKind, Robot};

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
/// Why a URDF could not be read as a chain.
pub enum UrdfError {
    #[error("not XML: {0}")]
    /// the text is not XML
    Xml(String),
    #[error("no <robot> element at the top")]
    /// the top element is not `<robot>`
    NotRobot,
    #[error("link \"{0}\" is not in the URDF")]
    /// a link named is not in the file
    NoLink(String),
    #[error("no chain of joints leads from \"{base}\" to \"{tip}\"")]
    /// no joints lead from the base link to the tip link
    NoChain {
        /// the base link
        base: String,
        /// the tip link
        tip: String,
    },
    #[error("link \"{link}\": {message}")]
    /// a link's `<inertial>` is malformed
    Link {
        /// the link's name
        link: String,
        /// what is wrong with it
        message: String,
    },
    #[error("joint \"{joint}\": {message}")]
    /// a joint of the chain is malformed
    Joint {
        /// the joint's name
        joint: String,
        /// what is wrong with it
        message: String,
    },
}

/// One joint of the chain from base_link to tip_link, as the URDF gives it (for writing back).
#[derive(Clone, Debug, PartialEq)]
pub struct ChainJoint {
    /// the joint's name
    pub name: String,
    /// `revolute`, `continuous`, `prismatic` or `fixed`
    pub kind: String,
    /// origin in the parent link's frame: xyz (mm) and rpy (rad)
    pub xyz: Vector3<f64>,
    /// see `xyz`
    pub rpy: Vector3<f64>,
    /// unit axis in the joint frame
    pub axis: Vector3<f64>,
    /// index of this joint among the chain's movable joints, `None` when fixed
    pub movable: Option<usize>,
}

/// A URDF chain and the POE robot it makes.
#[derive(Clone, Debug)]
pub struct UrdfChain {
    /// movable joints in chain order (their URDF names), home FK in base_link's frame, mm; the
    /// tool point is the marker
    pub robot: Robot,
    /// every joint from base_link to tip_link, fixed ones included
    pub chain: Vec<ChainJoint>,
    /// the link the chain starts at
    pub base_link: String,
    /// the link the chain ends at
    pub tip_link: String,
    /// the marker in tip_link's frame, mm
    pub marker: Vector3<f64>,
    /// the `<inertial>` masses of base_link's subtree that the chain's joints move (the links
    /// of the chain and what hangs from them, side branches at their zero): the gravity torques
    /// of [`crate::gravity`]; empty when the URDF gives none
    pub bodies: Vec<crate::gravity::Body>,
    /// tip_link's frame at home in base_link's (mm): where a payload given in the tip frame is
    pub base_from_tip: crate::se3::Rigid,
}

fn triple(
    node: roxmltree::Node,
    attr: &str,
    default: [f64; 3],
    joint: &str,
) -> Result<Vector3<f64>, UrdfError> {
    let Some(text) = node.attribute(attr) else {
        return Ok(Vector3::from(default));
    };
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|x| x.parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| UrdfError::Joint {
            joint: joint.into(),
            message: format!(
                "<{} {attr}=\"{text}\">: not three numbers",
                node.tag_name().name()
            ),
        })?;
    if v.len() != 3 || v.iter().any(|x| !x.is_finite()) {
        return Err(UrdfError::Joint {
            joint: joint.into(),
            message: format!(
                "<{} {attr}=\"{text}\">: not three finite numbers",
                node.tag_name().name()
            ),
        });
    }
    Ok(Vector3::new(v[0], v[1], v[2]))
}

/// URDF `rpy`: fixed-axis roll about x, then pitch about y, then yaw about z.
pub fn rpy_rotation(rpy: &Vector3<f64>) -> Rotation3<f64> {
    Rotation3::from_euler_angles(rpy.x, rpy.y, rpy.z)
}

/// The chain of `text` from `base_link` to `tip_link`, with the marker at `marker_in_tip` (mm, in
/// tip_link's frame).
///
/// ```
/// use nalgebra::Vector3;
///
/// // two revolute joints 0.3 m apart (URDF lengths are metres; the robot's are mm)
/// let text = r#"<robot name="two">
///   <link name="base"/><link name="upper"/><link name="tip"/>
///   <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
///     <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
///   <joint name="elbow" type="revolute"><parent link="upper"/><child link="tip"/>
///     <origin xyz="0.3 0 0"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
/// </robot>"#;
/// let chain = calib::urdf::from_urdf_str(text, "base", "tip", Vector3::new(200.0, 0.0, 0.0))?;
/// assert_eq!(chain.robot.joint_names(), ["shoulder", "elbow"]);
/// // stretched out the marker is 300 + 200 mm along x; the shoulder at 90° turns it onto y
/// let p = chain.robot.tool_point(&[std::f64::consts::FRAC_PI_2, 0.0]);
/// assert!((p - Vector3::new(0.0, 500.0, 0.0)).norm() < 1e-9, "{p}");
/// # Ok::<(), calib::urdf::UrdfError>(())
/// ```
pub fn from_urdf_str(
    text: &str,
    base_link: &str,
    tip_link: &str,
    marker_in_tip: Vector3<f64>,
) -> Result<UrdfChain, UrdfError> {
    let doc = roxmltree::Document::parse(text).map_err(|e| UrdfError::Xml(e.to_string()))?;
    let root = doc.root_element();
    if root.tag_name().name() != "robot" {
        return Err(UrdfError::NotRobot);
    }
    let name = root.attribute("name").unwrap_or("URDF robot").to_string();
    let links: Vec<&str> = root
        .children()
        .filter(|n| n.has_tag_name("link"))
        .filter_map(|n| n.attribute("name"))
        .collect();
    for l in [base_link, tip_link] {
        if !links.contains(&l) {
            return Err(UrdfError::NoLink(l.into()));
        }
    }
    let joints: Vec<roxmltree::Node> = root
        .children()
        .filter(|n| n.has_tag_name("joint"))
        .collect();
    let path = chain_path(&joints, base_link, tip_link)?;

    let mut chain = Vec::with_capacity(path.len());
    let mut out = Vec::new();
    let mut rot = Rotation3::identity();
    let mut pos = Vector3::zeros();
    for j in path {
        chain.push(chain_joint(j, &mut rot, &mut pos, &mut out)?);
    }
    if out.is_empty() {
        return Err(UrdfError::NoChain {
            base: base_link.into(),
            tip: tip_link.into(),
        });
    }
    let bodies = bodies(&root, &joints, base_link, &chain)?;
    Ok(UrdfChain {
        bodies,
        base_from_tip: crate::se3::Rigid {
            rot: rot.into_inner(),
            trans: pos,
        },
        robot: Robot {
            name,
            joints: out,
            tool: pos + rot * marker_in_tip,
            markers: Vec::new(),
        },
        chain,
        base_link: base_link.into(),
        tip_link: tip_link.into(),
        marker: marker_in_tip,
    })
}

/// The masses below `base_link` that the chain moves: every link of base_link's subtree with an
/// `<inertial>` mass, its centre of mass at home in base_link's frame (mm), moved by the chain's
/// movable joints on its path from base_link (joints off the chain at their zero).
fn bodies(
    root: &roxmltree::Node,
    joints: &[roxmltree::Node],
    base_link: &str,
    chain: &[ChainJoint],
) -> Result<Vec<crate::gravity::Body>, UrdfError> {
    let link_of = |j: &roxmltree::Node, tag: &str| {
        j.children()
            .find(|c| c.has_tag_name(tag))
            .and_then(|c| c.attribute("link"))
            .map(String::from)
    };
    // (link, base_from_link rotation and position at home, movable chain joints above it)
    let mut stack = vec![(
        base_link.to_string(),
        Rotation3::identity(),
        Vector3::zeros(),
        0,
    )];
    let mut out = Vec::new();
    let mut seen = 0usize;
    while let Some((link, rot, pos, moved_by)) = stack.pop() {
        seen += 1;
        if seen > joints.len() + 1 {
            break; // not a tree: the chain walk has said so already
        }
        if let Some(node) = root
            .children()
            .find(|n| n.has_tag_name("link") && n.attribute("name") == Some(link.as_str()))
        {
            if let Some(body) = inertial(node, &link, &rot, &pos, moved_by)? {
                out.push(body);
            }
        }
        for j in joints
            .iter()
            .filter(|j| link_of(j, "parent").as_deref() == Some(link.as_str()))
        {
            let Some(child) = link_of(j, "child") else {
                continue;
            };
            let name = j.attribute("name").unwrap_or("?");
            let (xyz, rpy) = match j.children().find(|c| c.has_tag_name("origin")) {
                Some(o) => (
                    triple(o, "xyz", [0.0; 3], name)? * 1000.0,
                    triple(o, "rpy", [0.0; 3], name)?,
                ),
                None => (Vector3::zeros(), Vector3::zeros()),
            };
            let on_chain = chain.iter().find(|c| c.name == name);
            let moved = moved_by + usize::from(on_chain.is_some_and(|c| c.movable.is_some()));
            stack.push((child, rot * rpy_rotation(&rpy), pos + rot * xyz, moved));
        }
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// A link's `<inertial>` as a body (`None`: no mass, or zero).
fn inertial(
    node: roxmltree::Node,
    link: &str,
    rot: &Rotation3<f64>,
    pos: &Vector3<f64>,
    moved_by: usize,
) -> Result<Option<crate::gravity::Body>, UrdfError> {
    let Some(inertial) = node.children().find(|c| c.has_tag_name("inertial")) else {
        return Ok(None);
    };
    let err = |message: String| UrdfError::Link {
        link: link.into(),
        message,
    };
    let mass = match inertial.children().find(|c| c.has_tag_name("mass")) {
        None => return Ok(None),
        Some(m) => {
            let text = m.attribute("value").unwrap_or("");
            match text.parse::<f64>() {
                Ok(v) if v.is_finite() && v >= 0.0 => v,
                _ => {
                    return Err(err(format!(
                        "<inertial><mass value=\"{text}\">: not a mass in kg (a finite number ≥ 0)"
                    )))
                }
            }
        }
    };
    if mass == 0.0 {
        return Ok(None);
    }
    let com = match inertial.children().find(|c| c.has_tag_name("origin")) {
        Some(o) => {
            triple(o, "xyz", [0.0; 3], link).map_err(|e| match e {
                UrdfError::Joint { message, .. } => err(format!("<inertial>{message}")),
                e => e,
            })? * 1000.0
        }
        None => Vector3::zeros(),
    };
    Ok(Some(crate::gravity::Body {
        name: link.into(),
        mass_kg: mass,
        com: pos + rot * com,
        moved_by,
    }))
}

/// The joints from `base_link` to `tip_link`, base first: the walk up from the tip through each
/// link's parent joint (a URDF is a tree).
fn chain_path<'a, 'input>(
    joints: &[roxmltree::Node<'a, 'input>],
    base_link: &str,
    tip_link: &str,
) -> Result<Vec<roxmltree::Node<'a, 'input>>, UrdfError> {
    let child_link = |j: &roxmltree::Node, tag: &str| {
        j.children()
            .find(|c| c.has_tag_name(tag))
            .and_then(|c| c.attribute("link"))
            .map(String::from)
    };
    // walk up from the tip to the base (a tree: each link has at most one parent joint)
    let mut path = Vec::new();
    let mut link = tip_link.to_string();
    while link != base_link {
        let Some(j) = joints
            .iter()
            .find(|j| child_link(j, "child").as_deref() == Some(link.as_str()))
        else {
            return Err(UrdfError::NoChain {
                base: base_link.into(),
                tip: tip_link.into(),
            });
        };
        path.push(*j);
        link = child_link(j, "parent").ok_or_else(|| UrdfError::Joint {
            joint: j.attribute("name").unwrap_or("?").into(),
            message: "no <parent link=…>".into(),
        })?;
        if path.len() > joints.len() {
            return Err(UrdfError::NoChain {
                base: base_link.into(),
                tip: tip_link.into(),
            });
        }
    }
    path.reverse();
    Ok(path)
}

/// One joint of the chain, its origin composed onto `rot`, `pos` (base_link_from_joint); a
/// movable joint is added to `out`.
fn chain_joint(
    j: roxmltree::Node,
    rot: &mut Rotation3<f64>,
    pos: &mut Vector3<f64>,
    out: &mut Vec<Joint>,
) -> Result<ChainJoint, UrdfError> {
    let jname = j.attribute("name").unwrap_or("?").to_string();
    let kind = j.attribute("type").unwrap_or("").to_string();
    let err = |message: String| UrdfError::Joint {
        joint: jname.clone(),
        message,
    };
    if j.children().any(|c| c.has_tag_name("mimic")) {
        return Err(err("a mimic joint: its angle follows another joint's, which a calibration of independent joints cannot model".into()));
    }
    let origin = j.children().find(|c| c.has_tag_name("origin"));
    let (xyz, rpy) = match origin {
        Some(o) => (
            triple(o, "xyz", [0.0; 3], &jname)? * 1000.0,
            triple(o, "rpy", [0.0; 3], &jname)?,
        ),
        None => (Vector3::zeros(), Vector3::zeros()),
    };
    let axis = match j.children().find(|c| c.has_tag_name("axis")) {
        Some(a) => triple(a, "xyz", [1.0, 0.0, 0.0], &jname)?,
        None => Vector3::x(),
    };
    *pos += *rot * xyz;
    *rot *= rpy_rotation(&rpy);
    let movable = match kind.as_str() {
        "fixed" => None,
        "revolute" | "continuous" | "prismatic" => {
            if axis.norm() < 1e-9 {
                return Err(err("<axis xyz> is zero".into()));
            }
            let prismatic = kind == "prismatic";
            let limits = if kind != "continuous" {
                joint_limits(j, prismatic).map_err(err)?
            } else {
                None
            };
            out.push(Joint {
                name: jname.clone(),
                kind: if prismatic { JointKind::Prismatic } else { JointKind::Revolute },
                axis: (*rot * axis).normalize(),
                point: *pos,
                limits,
            });
            Some(out.len() - 1)
        }
        other => {
            return Err(err(format!(
                "type \"{other}\": only revolute, continuous, prismatic and fixed joints can be calibrated (floating and planar joints have no single axis)"
            )))
        }
    };
    Ok(ChainJoint {
        name: jname.clone(),
        kind,
        xyz,
        rpy,
        axis: axis.normalize(),
        movable,
    })
}

/// A revolute or prismatic joint's `<limit lower upper>` (rad, or mm for a prismatic joint);
/// `None` for a revolute joint without one. Errors: the message.
fn joint_limits(j: roxmltree::Node, prismatic: bool) -> Result<Option<(f64, f64)>, String> {
    let lim = j.children().find(|c| c.has_tag_name("limit"));
    let get = |a: &str| lim.and_then(|l| l.attribute(a)).map(|v| v.parse::<f64>());
    // URDF limits are rad, or m for a prismatic joint (mm inside)
    let f = if prismatic { 1000.0 } else { 1.0 };
    match (get("lower"), get("upper")) {
        (Some(Ok(lo)), Some(Ok(hi))) if lo < hi => Ok(Some((lo * f, hi * f))),
        (None, None) if !prismatic => Ok(None),
        (None, None) => {
            Err("<limit lower upper>: missing; a prismatic joint needs its travel (m)".into())
        }
        _ => Err("<limit lower upper>: not two numbers with lower < upper".into()),
    }
}

/// What [`calibrated_urdf`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibratedUrdf {
    /// the URDF text: the input with the chain's joint origins (`xyz`) and axes changed
    pub text: String,
    /// the marker in tip_link's frame (mm) for which the URDF's FK equals the calibrated model's:
    /// the input marker when a fixed joint after the last movable one absorbed the marker's
    /// correction, else the calibrated marker point
    pub marker: Vector3<f64>,
}

fn fmt3(v: &Vector3<f64>) -> String {
    // shortest round-trip decimals: the FK of the written file is the calibrated one to rounding
    format!("{} {} {}", v.x, v.y, v.z)
}

/// The input URDF `text` (read as `chain`) changed so that its forward kinematics from base_link
/// to the marker are those of `calibrated` (a robot of the same joints, e.g. the identification's
/// result): every movable joint keeps its orientation (`rpy`), its frame origin moves to the
/// point of the calibrated axis nearest the old origin, and its `axis` turns to the calibrated
/// direction; the marker's correction goes into the first fixed joint after the last movable
/// one when there is one (else [`CalibratedUrdf::marker`] is the calibrated marker point). Every
/// other byte (links, visual, collision and inertial elements, comments) is kept.
pub fn calibrated_urdf(
    text: &str,
    chain: &UrdfChain,
    calibrated: &Robot,
) -> Result<CalibratedUrdf, UrdfError> {
    if calibrated.dof() != chain.robot.dof() {
        return Err(UrdfError::Joint {
            joint: chain.tip_link.clone(),
            message: format!(
                "the calibrated robot has {} joints, the chain {}",
                calibrated.dof(),
                chain.robot.dof()
            ),
        });
    }
    let (new_xyz, new_axis, marker) = new_joint_frames(chain, calibrated);
    let out = with_new_frames(text, chain, &new_xyz, &new_axis)?;
    Ok(CalibratedUrdf { text: out, marker })
}

/// Each joint's new origin, its new axis if it moves, and the marker point in the tip link.
type NewFrames = (Vec<Vector3<f64>>, Vec<Option<Vector3<f64>>>, Vector3<f64>);

/// The chain's joints moved onto the calibrated axes: each joint's new origin (xyz, mm, parent
/// frame) and, for a movable joint, its new axis (joint frame); and the marker point in the tip
/// link after the marker's change is absorbed.
fn new_joint_frames(chain: &UrdfChain, calibrated: &Robot) -> NewFrames {
    // new origins (xyz, mm, parent frame) and axes (joint frame) of the chain's joints
    let mut rot = Rotation3::identity();
    let mut pos = Vector3::zeros();
    let mut new_xyz = Vec::with_capacity(chain.chain.len());
    let mut new_axis = Vec::with_capacity(chain.chain.len());
    let last_movable = chain.chain.iter().rposition(|j| j.movable.is_some());
    let mut absorb: Option<usize> = None;
    for (k, j) in chain.chain.iter().enumerate() {
        let parent_rot = rot;
        let old_origin = pos + parent_rot * j.xyz;
        let joint_rot = parent_rot * rpy_rotation(&j.rpy);
        let origin = match j.movable {
            Some(i) => {
                let cj = &calibrated.joints[i];
                let w = cj.axis.normalize();
                new_axis.push(Some(joint_rot.inverse() * w));
                if cj.is_prismatic() {
                    // a direction has no line: the old origin is as good as any point
                    old_origin
                } else {
                    // the point of the calibrated axis nearest the old origin
                    cj.point + w * w.dot(&(old_origin - cj.point))
                }
            }
            None => {
                new_axis.push(None);
                if absorb.is_none() && last_movable.is_some_and(|l| k > l) {
                    absorb = Some(k);
                }
                pos + parent_rot * j.xyz
            }
        };
        new_xyz.push(parent_rot.inverse() * (origin - pos));
        pos = origin;
        rot = joint_rot;
    }
    // the marker at home: move the first fixed joint after the last movable one by the
    // difference (it shifts every frame after it rigidly), or report the calibrated marker
    let at_home = pos + rot * chain.marker;
    let delta = calibrated.tool - at_home;
    let marker = match absorb {
        Some(k) => {
            let mut r = Rotation3::identity();
            for j in &chain.chain[..k] {
                r *= rpy_rotation(&j.rpy);
            }
            new_xyz[k] += r.inverse() * delta;
            chain.marker
        }
        None => chain.marker + rot.inverse() * delta,
    };

    (new_xyz, new_axis, marker)
}

/// `text` with the chain's joint origins (`xyz`) and axes replaced, and nothing else changed.
fn with_new_frames(
    text: &str,
    chain: &UrdfChain,
    new_xyz: &[Vector3<f64>],
    new_axis: &[Option<Vector3<f64>>],
) -> Result<String, UrdfError> {
    // write the changes into the text, last first so that earlier byte ranges stay valid
    let doc = roxmltree::Document::parse(text).map_err(|e| UrdfError::Xml(e.to_string()))?;
    let root = doc.root_element();
    let mut edits: Vec<(std::ops::Range<usize>, String)> = Vec::new();
    for (k, cj) in chain.chain.iter().enumerate() {
        let node = root
            .children()
            .find(|n| n.has_tag_name("joint") && n.attribute("name") == Some(cj.name.as_str()))
            .ok_or_else(|| UrdfError::Joint {
                joint: cj.name.clone(),
                message: "not in this URDF".into(),
            })?;
        let close = node.range().end - "</joint>".len();
        let xyz_m = new_xyz[k] / 1000.0;
        match node.children().find(|c| c.has_tag_name("origin")) {
            Some(o) => match o.attribute_node("xyz") {
                Some(a) => edits.push((a.range_value(), fmt3(&xyz_m))),
                None => {
                    let at = o.range().start + "<origin".len();
                    edits.push((at..at, format!(" xyz=\"{}\"", fmt3(&xyz_m))));
                }
            },
            None => edits.push((
                close..close,
                format!("<origin xyz=\"{}\" rpy=\"0 0 0\"/>", fmt3(&xyz_m)),
            )),
        }
        if let Some(axis) = new_axis[k] {
            match node
                .children()
                .find(|c| c.has_tag_name("axis"))
                .and_then(|a| a.attribute_node("xyz"))
            {
                Some(a) => edits.push((a.range_value(), fmt3(&axis))),
                None => edits.push((close..close, format!("<axis xyz=\"{}\"/>", fmt3(&axis)))),
            }
        }
    }
    edits.sort_by_key(|e| std::cmp::Reverse(e.0.start));
    let mut out = text.to_string();
    for (range, new) in edits {
        out.replace_range(range, &new);
    }
    Ok(out)
}
