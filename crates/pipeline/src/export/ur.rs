//! `pipeline export OUT_DIR --ur-calibration`: the calibrated robot as Universal Robots'
//! `kinematics:` yaml (`calib::ur`), which ur_description builds its URDF from (and the ROS
//! driver's description with it); the marker in the tip link of the chain it rebuilds, printed
//! and written beside the entries.
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use calib::ur::UrKinematics;
use calib::Robot;

use super::ExportArgs;

/// What of identification.json this export reads.
#[derive(serde::Deserialize)]
struct Ident {
    #[serde(default)]
    urdf: Option<crate::identification::UrdfInfo>,
}

pub(super) fn export(args: &ExportArgs, shown: &mut dyn std::io::Write) -> Result<()> {
    let dir = &args.from;
    let (chain, robot, robot_text, urdf) = load(args)?;
    let robot_path = dir.join("calibrated_robot.toml");
    let ur = calib::ur::ur_kinematics(&chain, &robot)
        .map_err(|e| anyhow::anyhow!("{}: {e}", urdf.display()))?;
    let compliance = calib::robot::compliance_from_toml(&robot_text, &robot)
        .map_err(|e| anyhow::anyhow!("{}: {e}", robot_path.display()))?;
    let yaml = to_yaml(&ur, dir, &urdf, !compliance.is_empty());
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| dir.join("calibrated_robot.ur_kinematics.yaml"));
    crate::cache::write_atomic(&out, yaml.as_bytes())?;
    let mut text_out =
        String::from("UR kinematics (origin in the parent link: x y z mm, roll pitch yaw deg)\n");
    for e in &ur.entries {
        let _ = writeln!(
            text_out,
            "{:<10} {:>11.4} {:>11.4} {:>11.4}  {:>10.5} {:>10.5} {:>10.5}",
            e.name,
            e.xyz.x,
            e.xyz.y,
            e.xyz.z,
            e.rpy.x.to_degrees(),
            e.rpy.y.to_degrees(),
            e.rpy.z.to_degrees()
        );
    }
    let m = ur.marker_in_tip;
    let _ = writeln!(
        text_out,
        "marker in {}: [{:.4}, {:.4}, {:.4}] mm (the tool point to give the controller)",
        ur.tip_link, m.x, m.y, m.z
    );
    if !compliance.is_empty() {
        let _ = writeln!(
            text_out,
            "note: the robot's joint compliance under gravity is not in the yaml (the geometry at zero load)"
        );
    }
    write!(shown, "{text_out}")?;
    writeln!(shown, "wrote {}", out.display())?;
    Ok(())
}

/// A URDF session's chain (identification.json's `urdf`) and its description's URDF (from there,
/// or `--urdf`); `flag` names the export in the errors.
pub(super) fn session_urdf(
    args: &ExportArgs,
    flag: &str,
) -> Result<(crate::identification::UrdfInfo, PathBuf)> {
    let dir = &args.from;
    if !dir.is_dir() {
        bail!(
            "{}: {flag} needs the output folder of `pipeline run` (its identification.json and calibrated robot)",
            dir.display()
        );
    }
    let ident_path = dir.join("identification.json");
    let text = std::fs::read_to_string(&ident_path)
        .with_context(|| format!("{}: cannot read", ident_path.display()))?;
    let ident: Ident = serde_json::from_str(&text)
        .with_context(|| format!("{}: not an identification.json", ident_path.display()))?;
    let Some(info) = ident.urdf else {
        bail!(
            "{}: the session's robot is a robot.toml; {flag} needs a session whose robot is a URDF",
            ident_path.display()
        );
    };
    let urdf: PathBuf = match (&args.urdf, &info.file) {
        (Some(p), _) => p.clone(),
        (None, Some(f)) => PathBuf::from(f),
        (None, None) => bail!(
            "{}: names no URDF (made by an older pipeline): give the description with --urdf",
            ident_path.display()
        ),
    };
    Ok((info, urdf))
}

/// The description's chain, the calibrated robot and its text, and the description's path.
fn load(args: &ExportArgs) -> Result<(calib::urdf::UrdfChain, Robot, String, PathBuf)> {
    let dir = &args.from;
    let (info, urdf) = session_urdf(args, "--ur-calibration")?;
    let urdf_text = std::fs::read_to_string(&urdf)
        .with_context(|| format!("{}: cannot read the description's URDF", urdf.display()))?;
    let chain = calib::urdf::from_urdf_str(
        &urdf_text,
        &info.base_link,
        &info.tip_link,
        nalgebra::Vector3::from(info.marker),
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}", urdf.display()))?;
    let robot_path = dir.join("calibrated_robot.toml");
    let robot_text = std::fs::read_to_string(&robot_path)
        .with_context(|| format!("{}: cannot read the robot", robot_path.display()))?;
    let robot = Robot::from_toml_str(&robot_text)
        .map_err(|e| anyhow::anyhow!("{}: {e}", robot_path.display()))?;
    if robot.joint_names() != chain.robot.joint_names() {
        bail!(
            "{}: its joints ({}) are not those of {}'s chain {} → {} ({})",
            robot_path.display(),
            robot.joint_names().join(", "),
            urdf.display(),
            info.base_link,
            info.tip_link,
            chain.robot.joint_names().join(", ")
        );
    }
    Ok((chain, robot, robot_text, urdf))
}

/// The yaml: `kinematics:` (m and rad, shortest round-trip decimals) with a `hash`, then the
/// marker (not read by ur_description).
fn to_yaml(ur: &UrKinematics, dir: &Path, urdf: &Path, compliance: bool) -> String {
    let mut entries = String::new();
    for e in &ur.entries {
        let _ = writeln!(entries, "  {}:", e.name);
        for (k, v) in [
            ("x", e.xyz.x / 1000.0),
            ("y", e.xyz.y / 1000.0),
            ("z", e.xyz.z / 1000.0),
            ("roll", e.rpy.x),
            ("pitch", e.rpy.y),
            ("yaw", e.rpy.z),
        ] {
            let _ = writeln!(entries, "    {k}: {v:?}");
        }
    }
    // (UR's hashes are `calib_` and a number; this one is of the entries, not the controller's)
    let digest = blake3::hash(entries.as_bytes());
    let mut first = [0u8; 8];
    first.copy_from_slice(&digest.as_bytes()[..8]);
    let hash = u64::from_le_bytes(first);
    let mut s = format!(
        "# written by `pipeline export --ur-calibration` from {}: ur_description's kinematics of the\n\
         # calibrated robot on {} (each joint's origin in its parent link, m and rad; the\n\
         # description turns each joint about its frame's z). The controller keeps its own\n\
         # calibration: this file makes the description (TF, MoveIt) the calibrated robot.\n",
        dir.display(),
        urdf.display()
    );
    if compliance {
        s += "# The robot's joint compliance under gravity is not here: this is the geometry at zero load.\n";
    }
    s += "kinematics:\n";
    s += &entries;
    let _ = writeln!(s, "  hash: calib_{hash}");
    let m = ur.marker_in_tip / 1000.0;
    let _ = write!(
        s,
        "# not read by ur_description: the calibration's marker in {} of the chain these entries\n\
         # rebuild (m), the tool point to give the controller\nmarker:\n  link: {}\n  x: {:?}\n  y: {:?}\n  z: {:?}\n",
        ur.tip_link, ur.tip_link, m.x, m.y, m.z
    );
    s
}
