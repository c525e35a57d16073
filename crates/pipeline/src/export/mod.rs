//! `pipeline export OUT_DIR --dh | --mdh`: the calibrated robot as a Denavit–Hartenberg table
//! (`calib::dh`: standard or modified, Hayati's β for nearly parallel axes, a base transform and
//! the marker in the last frame), printed and written as TOML; `--offsets` the joint-zero
//! corrections; `--ur-calibration` Universal Robots' kinematics yaml ([`ur`]); `--joint-changes`
//! a URDF's changed joints alone ([`changes`]).
mod changes;
mod ur;

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use calib::dh::{self, DhTable};
use calib::Robot;

#[derive(clap::Args, Debug)]
pub struct ExportArgs {
    /// output folder of `pipeline run` (its calibrated_robot.toml), or a robot.toml
    pub from: PathBuf,
    /// standard DH (`Rz(θ) Tz(d) Tx(a) Rx(α) Ry(β)` per joint)
    #[arg(long, conflicts_with = "mdh")]
    pub dh: bool,
    /// modified DH, Craig (`Rx(α) Tx(a) Ry(β) Rz(θ) Tz(d)` per joint)
    #[arg(long, conflicts_with = "offsets")]
    pub mdh: bool,
    /// joint-zero corrections alone (from identification.json in the output folder)
    #[arg(long, conflicts_with = "dh")]
    pub offsets: bool,
    /// Universal Robots' `kinematics:` yaml (ur_description's default_kinematics.yaml form) of
    /// the calibrated robot, for a session whose robot is a UR description's URDF
    #[arg(long, conflicts_with_all = ["dh", "mdh", "offsets"])]
    pub ur_calibration: bool,
    /// a URDF session's joints whose origin or axis the calibration changed, as a small XML list
    /// and as xacro properties (for a description package to take them)
    #[arg(long, conflicts_with_all = ["dh", "mdh", "offsets", "ur_calibration"])]
    pub joint_changes: bool,
    /// with --ur-calibration or --joint-changes: the description's URDF [default: the
    /// session's, as identification.json names it]
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// the file to write [default: <folder>/calibrated_robot.dh.toml, .mdh.toml, .offsets.toml,
    /// .ur_kinematics.yaml or .joint_changes.xml (and .xacro beside it)]
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `pipeline export`: the table (or the offsets) written to its file, and what the CLI shows
/// of it written to `out` (give `std::io::sink()` for nothing).
pub fn run(args: &ExportArgs, out: &mut dyn std::io::Write) -> Result<()> {
    if args.urdf.is_some() && !(args.ur_calibration || args.joint_changes) {
        bail!("--urdf goes with --ur-calibration or --joint-changes");
    }
    if args.offsets {
        return offsets(args, out);
    }
    if args.ur_calibration {
        return ur::export(args, out);
    }
    if args.joint_changes {
        return changes::export(args, out);
    }
    if !(args.dh || args.mdh) {
        bail!("give --dh (standard), --mdh (modified, Craig), --offsets, --ur-calibration or --joint-changes");
    }
    let path = if args.from.is_dir() {
        args.from.join("calibrated_robot.toml")
    } else {
        args.from.clone()
    };
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("{}: cannot read the robot", path.display()))?;
    let robot =
        Robot::from_toml_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let table = if args.mdh {
        dh::modified_dh(&robot)
    } else {
        dh::standard_dh(&robot)
    };
    // the check every export gets: the table's own product against the POE model
    let worst = check(&robot, &table);
    if worst > 1e-6 {
        bail!("{}: the {} DH table reproduces the model only to {worst:.3e} mm (a bug: please report it)", path.display(), table.convention);
    }
    let out_path = args.out.clone().unwrap_or_else(|| {
        let stem = if args.mdh {
            "calibrated_robot.mdh.toml"
        } else {
            "calibrated_robot.dh.toml"
        };
        path.with_file_name(stem)
    });
    let compliance = calib::robot::compliance_from_toml(&text, &robot)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let mut toml = to_toml(&table, &robot);
    let not_in_table = (!compliance.is_empty()).then(|| {
        let names: Vec<&str> = compliance
            .iter()
            .map(|(j, _)| robot.joints[*j].name.as_str())
            .collect();
        format!(
            "the robot's joint compliance under gravity ({}) is not in a DH table: the table is the calibrated geometry at zero load; apply the deflection (calibrated_robot.toml [[compliance]]) or use `pipeline compensate`",
            names.join(", ")
        )
    });
    if let Some(note) = &not_in_table {
        let _ = writeln!(toml, "\n# {note}");
    }
    crate::cache::write_atomic(&out_path, toml.as_bytes())?;
    write!(out, "{}", to_text(&table))?;
    if let Some(note) = &not_in_table {
        writeln!(out, "note: {note}")?;
    }
    writeln!(
        out,
        "forward kinematics of the table = the model's within {worst:.1e} mm; wrote {}",
        out_path.display()
    )?;
    Ok(())
}

/// Largest distance (mm) between the table's marker and the model's over test configurations.
pub fn check(robot: &Robot, table: &DhTable) -> f64 {
    let n = robot.dof();
    let mut worst: f64 = 0.0;
    for k in 0..64 {
        // deterministic spread over the joint ranges
        let q: Vec<f64> = (0..n)
            .map(|i| {
                let (lo, hi) = robot.limits_or_default(i);
                let u = ((k * 7 + i * 13) % 64) as f64 / 63.0;
                lo + (hi - lo) * u
            })
            .collect();
        worst = worst.max((dh::marker_point(table, &q) - robot.tool_point(&q)).norm());
    }
    worst
}

fn to_text(t: &DhTable) -> String {
    let mut s = format!(
        "{} DH (θ = q + offset, or d = q + d for a prismatic joint (P); mm, degrees)\n{:<16} {:>12} {:>12} {:>12} {:>12} {:>12}\n",
        t.convention, "joint", "θ offset", "d", "a", "α", "β"
    );
    for l in &t.links {
        let _ = writeln!(
            s,
            "{:<16} {:>12.6} {:>12.6} {:>12.6} {:>12.6} {:>12.6}",
            if l.kind == "prismatic" {
                format!("{} (P)", l.joint)
            } else {
                l.joint.clone()
            },
            l.theta_offset.to_degrees(),
            l.d,
            l.a,
            l.alpha.to_degrees(),
            l.beta.to_degrees()
        );
    }
    let _ = writeln!(
        s,
        "tool (marker in the last frame): [{:.6}, {:.6}, {:.6}]",
        t.tool[0], t.tool[1], t.tool[2]
    );
    if !t.beta_pairs.is_empty() {
        let pairs: Vec<String> = t
            .beta_pairs
            .iter()
            .map(|(a, b)| format!("{a}–{b}"))
            .collect();
        let _ = writeln!(
            s,
            "nearly parallel axes, expressed with Hayati's β: {} (a controller without β cannot express them)",
            pairs.join(", ")
        );
    }
    s
}

fn to_toml(t: &DhTable, robot: &Robot) -> String {
    let f = |v: f64| format!("{v:?}");
    let mut s = format!(
        "# {} Denavit–Hartenberg table of {:?}, written by `pipeline export`\n# marker(q) = base · T₁(q₁) ⋯ Tₙ(qₙ) · tool, θₖ = qₖ + theta_offset (a prismatic link: dₖ = qₖ + d)\n",
        t.convention, robot.name
    );
    let _ = writeln!(s, "convention = \"{}\"", t.convention);
    let _ = writeln!(
        s,
        "row = \"{}\"",
        if t.convention == "modified" {
            "Rx(alpha) Tx(a) Ry(beta) Rz(theta) Tz(d)"
        } else {
            "Rz(theta) Tz(d) Tx(a) Rx(alpha) Ry(beta)"
        }
    );
    s.push_str("length_unit = \"mm\"\nangle_unit = \"deg\"\n");
    let pairs: Vec<String> = t
        .beta_pairs
        .iter()
        .map(|(a, b)| format!("[{a:?}, {b:?}]"))
        .collect();
    let _ = writeln!(s, "beta_pairs = [{}]", pairs.join(", "));
    s.push_str("\n[base]\n# base_from_frame0, row-major 4×4\nmatrix = [\n");
    for row in &t.base {
        let _ = writeln!(
            s,
            "  [{}],",
            row.iter().map(|v| f(*v)).collect::<Vec<_>>().join(", ")
        );
    }
    s.push_str("]\n\n[tool]\n");
    let _ = writeln!(
        s,
        "point = [{}, {}, {}]",
        f(t.tool[0]),
        f(t.tool[1]),
        f(t.tool[2])
    );
    for l in &t.links {
        let _ = writeln!(
            s,
            "\n[[links]]\njoint = {:?}\ntype = {:?}\ntheta_offset = {}\nd = {}\na = {}\nalpha = {}\nbeta = {}",
            l.joint,
            l.kind,
            f(l.theta_offset.to_degrees()),
            f(l.d),
            f(l.a),
            f(l.alpha.to_degrees()),
            f(l.beta.to_degrees())
        );
    }
    s
}

/// `--offsets`: identification.json's `joint_offsets` as a small TOML a controller's operator
/// can type in, with how much of the calibration they capture.
fn offsets(args: &ExportArgs, shown: &mut dyn std::io::Write) -> Result<()> {
    if !args.from.is_dir() {
        bail!(
            "{}: --offsets needs the output folder of `pipeline run` (its identification.json)",
            args.from.display()
        );
    }
    let path = args.from.join("identification.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    // the one schema of identification.json, this key of it
    #[derive(serde::Deserialize)]
    struct Offsets {
        #[serde(default)]
        joint_offsets: Option<crate::identification::JointOffsets>,
    }
    let read: Offsets = serde_json::from_str(&text)
        .with_context(|| format!("{}: not an identification.json", path.display()))?;
    let Some(o) = read.joint_offsets else {
        bail!(
            "{}: no `joint_offsets` (made by an older pipeline: run `pipeline run` again)",
            path.display()
        );
    };
    let mut s = String::from(
        "# joint-zero corrections, written by `pipeline export --offsets`: commanded θ, the robot is\n# where the nominal model is at θ + offset; command θ − offset to reach the nominal's θ\nangle_unit = \"deg\"\nlength_unit = \"mm\"\n\n[offsets]\n",
    );
    let mut text_out = String::from(
        "joint offsets (deg; commanded θ, the robot is where the nominal is at θ + offset)\n",
    );
    for (name, &v) in &o.offsets_deg {
        let _ = writeln!(s, "{} = {v:?}", toml::Value::String(name.clone()));
        let _ = writeln!(text_out, "{name:<16} {v:>12.6}");
    }
    if !o.offsets_mm.is_empty() {
        let _ = writeln!(s, "\n[offsets_mm]\n# prismatic joints: commanded d, the robot is where the nominal is at d + offset (mm)");
        for (name, &v) in &o.offsets_mm {
            let _ = writeln!(s, "{} = {v:?}", toml::Value::String(name.clone()));
            let _ = writeln!(text_out, "{name:<16} {v:>12.6} mm (prismatic)");
        }
    }
    if let Some(shift) = o.marker_shift {
        let _ = writeln!(s, "\n[tool]\n# the marker point's change at home, base frame (the controller's tool)\nshift = [{:?}, {:?}, {:?}]", shift[0], shift[1], shift[2]);
        let _ = writeln!(
            text_out,
            "marker (tool) shift at home: [{:.6}, {:.6}, {:.6}] mm",
            shift[0], shift[1], shift[2]
        );
    }
    let _ = writeln!(
        s,
        "\n[accuracy]\n# cross-validated distance RMS on the calibration's left-out pairs, mm\noffsets_rms = {:?}\nnominal_rms = {:?}\nfull_model_rms = {:?}\ncaptured = {:?}",
        o.cv_rms, o.nominal_rms, o.full_rms, o.captured
    );
    let _ = writeln!(
        text_out,
        "cross-validated distance RMS: offsets {:.4} mm, nominal {:.4} mm, full model {:.4} mm ({:.0}% of the calibration's reduction of the mean square error)",
        o.cv_rms, o.nominal_rms, o.full_rms, 100.0 * o.captured
    );
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.from.join("calibrated_robot.offsets.toml"));
    crate::cache::write_atomic(&out, s.as_bytes())?;
    write!(shown, "{text_out}")?;
    writeln!(shown, "wrote {}", out.display())?;
    Ok(())
}
