//! `pipeline export OUT_DIR --joint-changes`: of a URDF session's calibrated_robot.urdf, only
//! the chain's joints whose `<origin>` or `<axis>` the calibration changed, as a small XML list
//! and as xacro properties, for a description package (MoveIt's, a ROS driver's) to take the
//! calibrated values without replacing its URDF.
use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use calib::urdf::ChainJoint;

use super::ExportArgs;

/// What changed of one joint: its calibrated origin (m, rad) and axis.
struct Changed<'a> {
    joint: &'a ChainJoint,
    origin: bool,
    axis: bool,
}

pub(super) fn export(args: &ExportArgs, shown: &mut dyn std::io::Write) -> Result<()> {
    let dir = &args.from;
    let (info, nominal_path) = super::ur::session_urdf(args, "--joint-changes")?;
    let read = |p: &PathBuf| {
        std::fs::read_to_string(p).with_context(|| format!("{}: cannot read", p.display()))
    };
    let calibrated_path = dir.join("calibrated_robot.urdf");
    let chain_of = |path: &PathBuf| -> Result<calib::urdf::UrdfChain> {
        calib::urdf::from_urdf_str(
            &read(path)?,
            &info.base_link,
            &info.tip_link,
            nalgebra::Vector3::from(info.marker),
        )
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
    };
    let (nominal, calibrated) = (chain_of(&nominal_path)?, chain_of(&calibrated_path)?);
    let names = |c: &calib::urdf::UrdfChain| -> Vec<String> {
        c.chain.iter().map(|j| j.name.clone()).collect()
    };
    if names(&nominal) != names(&calibrated) {
        bail!(
            "{}: its chain {} → {} is not {}'s",
            calibrated_path.display(),
            info.base_link,
            info.tip_link,
            nominal_path.display()
        );
    }
    let differs = |a: &nalgebra::Vector3<f64>, b: &nalgebra::Vector3<f64>| (a - b).amax() > 1e-9;
    let changed: Vec<Changed> = nominal
        .chain
        .iter()
        .zip(&calibrated.chain)
        .map(|(n, c)| Changed {
            joint: c,
            origin: differs(&n.xyz, &c.xyz) || differs(&n.rpy, &c.rpy),
            axis: c.movable.is_some() && differs(&n.axis, &c.axis),
        })
        .filter(|c| c.origin || c.axis)
        .collect();
    // (an XML comment may not hold "--": the flag is named without it, and a path's are broken)
    let source = format!(
        "written by `pipeline export` (joint changes) from {}: the joints of {} whose origin or axis the calibration changed (chain {} → {})",
        dir.display(),
        nominal_path.display(),
        info.base_link,
        info.tip_link
    )
    .replace("--", "- -");
    let marker = nalgebra::Vector3::from(info.calibrated_marker) / 1000.0;
    let (xml, xacro, text_out) = render(&changed, &source, &marker, &info.tip_link);
    let base = args
        .out
        .clone()
        .unwrap_or_else(|| dir.join("calibrated_robot.joint_changes.xml"));
    let xacro_path = base.with_extension("xacro");
    crate::cache::write_atomic(&base, xml.as_bytes())?;
    crate::cache::write_atomic(&xacro_path, xacro.as_bytes())?;
    write!(shown, "{text_out}")?;
    writeln!(
        shown,
        "wrote {} and {}",
        base.display(),
        xacro_path.display()
    )?;
    Ok(())
}

/// The XML list, the xacro properties and the lines shown, of `changed` (`marker` in `tip`, m).
fn render(
    changed: &[Changed],
    source: &str,
    marker: &nalgebra::Vector3<f64>,
    tip: &str,
) -> (String, String, String) {
    let m3 = |v: &nalgebra::Vector3<f64>| format!("{:?} {:?} {:?}", v.x, v.y, v.z);
    let mut xml =
        format!("<?xml version=\"1.0\"?>\n<!-- {source}; not a whole URDF -->\n<joint_changes>\n");
    let mut xacro = format!(
        "<?xml version=\"1.0\"?>\n<!-- {source}: include it and use ${{<joint>_origin_xyz}}, ${{<joint>_origin_rpy}}, ${{<joint>_axis}} in the description's joints -->\n<robot xmlns:xacro=\"http://www.ros.org/wiki/xacro\">\n"
    );
    let mut text_out = format!("{} of the chain's joints changed:\n", changed.len());
    for c in changed {
        let (name, xyz, rpy) = (&c.joint.name, c.joint.xyz / 1000.0, c.joint.rpy);
        let _ = write!(xml, "  <joint name=\"{name}\">");
        if c.origin {
            let _ = write!(xml, "<origin xyz=\"{}\" rpy=\"{}\"/>", m3(&xyz), m3(&rpy));
            let _ = writeln!(
                xacro,
                "  <xacro:property name=\"{name}_origin_xyz\" value=\"{}\"/>\n  <xacro:property name=\"{name}_origin_rpy\" value=\"{}\"/>",
                m3(&xyz),
                m3(&rpy)
            );
        }
        if c.axis {
            let _ = write!(xml, "<axis xyz=\"{}\"/>", m3(&c.joint.axis));
            let _ = writeln!(
                xacro,
                "  <xacro:property name=\"{name}_axis\" value=\"{}\"/>",
                m3(&c.joint.axis)
            );
        }
        let _ = writeln!(xml, "</joint>");
        let what = match (c.origin, c.axis) {
            (true, true) => "origin and axis",
            (true, false) => "origin",
            _ => "axis",
        };
        let _ = writeln!(text_out, "  {name}: {what}");
    }
    let _ = writeln!(
        xml,
        "  <marker link=\"{}\" xyz=\"{}\"/>\n</joint_changes>",
        tip,
        m3(marker)
    );
    let _ = writeln!(
        xacro,
        "  <!-- the marker in {} (m) -->\n  <xacro:property name=\"calibration_marker_xyz\" value=\"{}\"/>\n</robot>",
        tip,
        m3(marker)
    );
    (xml, xacro, text_out)
}
