//! `pipeline compare OUT_A OUT_B [--json]`: has the robot changed between two calibrations?
//! Reads each output folder's identification.json (`estimate`, `parameter_list`, `robot_id`,
//! `date`) and tests them with [`calib::compare`] (docs/model.md, "Comparing two calibrations").
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Serialize;

use crate::identification::Identification;

#[derive(clap::Args, Debug, Clone)]
pub struct CompareArgs {
    /// the earlier calibration: an output folder of `pipeline run`
    pub out_a: PathBuf,
    /// the later one
    pub out_b: PathBuf,
    /// the comparison as JSON on stdout
    #[arg(long)]
    pub json: bool,
    /// the false-alarm rate of "changed"
    #[arg(long, default_value_t = 0.05)]
    pub alpha: f64,
    /// test the marker's point too (the same marker on the same mount in both sessions); by
    /// default a marker mounted again is not a change of the robot
    #[arg(long)]
    pub marker: bool,
}

/// One side of the comparison.
#[derive(Debug, Clone, Serialize)]
pub struct Side {
    pub out_dir: String,
    pub robot_id: Option<String>,
    pub date: Option<String>,
    pub calibrated_rms: Option<f64>,
}

/// A joint's share, with its name.
#[derive(Debug, Clone, Serialize)]
pub struct JointReport {
    pub joint: String,
    #[serde(flatten)]
    pub share: calib::compare::JointShare,
}

/// What `pipeline compare` says (and `--json` writes).
#[derive(Debug, Clone, Serialize)]
pub struct Compared {
    pub a: Side,
    pub b: Side,
    pub changed: bool,
    pub p_value: f64,
    pub sigma: f64,
    pub chi2: f64,
    pub dof: usize,
    pub covariance: calib::compare::Dof,
    pub alpha: f64,
    pub marker_tested: bool,
    pub joints: Vec<JointReport>,
    pub moved: Option<calib::compare::MovedCombination>,
}

/// An output folder's identification.json (the error names the file, and says what folder it
/// expects).
pub(crate) fn read(out: &Path) -> Result<Identification> {
    let path = out.join("identification.json");
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "{}: cannot read (is {} an output folder of `pipeline run`?)",
            path.display(),
            out.display()
        )
    })?;
    serde_json::from_str(&text)
        .with_context(|| format!("{}: not an identification.json", path.display()))
}

fn side(out: &Path, ident: &Identification) -> Side {
    Side {
        out_dir: out.display().to_string(),
        robot_id: ident.robot_id.clone(),
        date: ident.date.clone(),
        calibrated_rms: ident.accuracy.as_ref().map(|a| a.calibrated_rms),
    }
}

/// Compares the calibrations in two output folders.
pub fn compare(args: &CompareArgs) -> Result<Compared> {
    if !(args.alpha > 0.0 && args.alpha < 0.5) {
        bail!(
            "--alpha: {} is not a false-alarm rate in (0, 0.5)",
            args.alpha
        );
    }
    let (ia, ib) = (read(&args.out_a)?, read(&args.out_b)?);
    if let (Some(x), Some(y)) = (&ia.robot_id, &ib.robot_id) {
        if x != y {
            bail!(
                "{} is robot `{x}`, {} is robot `{y}`: compare tests two calibrations of one robot (session.toml `robot_id`)",
                args.out_a.display(),
                args.out_b.display()
            );
        }
    }
    let estimate = |i: &Identification, out: &Path| {
        i.compare_estimate().with_context(|| {
            format!(
                "{}: identification.json has no `estimate` (written by an older pipeline): run `pipeline run` on its session again",
                out.display()
            )
        })
    };
    let (ea, eb) = (estimate(&ia, &args.out_a)?, estimate(&ib, &args.out_b)?);
    let c = calib::compare::compare(
        &ea,
        &eb,
        &calib::CompareOptions {
            alpha: args.alpha,
            marker: args.marker,
        },
    )
    .with_context(|| format!("{} and {}", args.out_a.display(), args.out_b.display()))?;
    let name = |j: usize| {
        ia.joint_changes
            .get(j)
            .map_or_else(|| format!("joint {}", j + 1), |c| c.name.clone())
    };
    Ok(Compared {
        a: side(&args.out_a, &ia),
        b: side(&args.out_b, &ib),
        changed: c.changed,
        p_value: c.p_value,
        sigma: c.sigma,
        chi2: c.chi2,
        dof: c.dof,
        covariance: c.covariance,
        alpha: c.alpha,
        marker_tested: c.marker_tested,
        joints: c
            .joints
            .into_iter()
            .map(|share| JointReport {
                joint: name(share.joint),
                share,
            })
            .collect(),
        moved: c.moved,
    })
}

/// A parameter's change in words: `translation along ε +0.412 ± 0.040 mm` (rotations in °).
fn in_words(name: &str, change: f64, std: f64) -> String {
    let what = name.split_once(' ').map_or(name, |(_, rest)| rest);
    if name.contains("rotation") {
        format!(
            "{what} {:+.4} ± {:.4}°",
            change.to_degrees(),
            std.to_degrees()
        )
    } else {
        format!("{what} {change:+.3} ± {std:.3} mm")
    }
}

/// The comparison as text (or JSON), to `w`.
pub fn print(c: &Compared, json: bool, w: &mut dyn Write) -> Result<()> {
    if json {
        writeln!(w, "{}", serde_json::to_string_pretty(c)?)?;
        return Ok(());
    }
    let when = |s: &Side| s.date.as_ref().map_or(String::new(), |d| format!(" ({d})"));
    let robot = c.a.robot_id.as_deref().unwrap_or("robot");
    writeln!(
        w,
        "{robot}: {}{} → {}{}",
        c.a.out_dir,
        when(&c.a),
        c.b.out_dir,
        when(&c.b)
    )?;
    let test = match c.covariance {
        calib::compare::Dof::Jackknife(nu) => {
            format!("Hotelling's test, covariances from refits with poses left out ({nu:.0} dof)")
        }
        calib::compare::Dof::Noise(nu) => {
            format!("F test, the noise model's covariances ({nu:.0} dof)")
        }
        calib::compare::Dof::Known => "χ² test".into(),
    };
    let marker = if c.marker_tested {
        "the marker's point tested"
    } else {
        "the marker's point not tested"
    };
    let verdict = if c.changed {
        "changed"
    } else {
        "no significant change"
    };
    writeln!(
        w,
        "{verdict}: χ² {:.1} on {} directions, p = {:.3e} ({:.1}σ; {test}; {marker}; α = {})",
        c.chi2, c.dof, c.p_value, c.sigma, c.alpha
    )?;
    print_joints(c, w)?;
    if c.changed {
        if let Some(m) = &c.moved {
            let terms: Vec<String> = m
                .terms
                .iter()
                .map(|(n, x)| format!("{x:+.2}·{n}"))
                .collect();
            writeln!(
                w,
                "  the combination that moved most: {} = {:+.3} ± {:.3} mm",
                terms.join(" "),
                m.change,
                m.std
            )?;
        }
    }
    Ok(())
}

/// The joints that alone explain the change, else the three largest significant shares: each
/// with its two parameters that moved most (in σ).
fn print_joints(c: &Compared, w: &mut dyn Write) -> Result<()> {
    // the joints that alone explain the change, else the three largest significant shares
    let alone: Vec<&JointReport> = c.joints.iter().filter(|j| j.share.explains).collect();
    let shown: Vec<&JointReport> = if alone.is_empty() {
        c.joints
            .iter()
            .filter(|j| j.share.significant)
            .take(3)
            .collect()
    } else {
        alone
    };
    for j in shown {
        let s = &j.share;
        let mut params: Vec<&(String, f64, f64)> = s.parameters.iter().collect();
        params.sort_by(|x, y| (y.1 / y.2).abs().total_cmp(&(x.1 / x.2).abs()));
        let moved: Vec<String> = params
            .iter()
            .take(2)
            .map(|(n, d, sd)| in_words(n, *d, *sd))
            .collect();
        let what = if s.explains {
            format!(
                "alone explains it (χ² {:.1} of it on {} directions, {:.1}σ; what is left: p = {:.2})",
                s.chi2, s.dof, s.sigma, s.rest_p_value
            )
        } else {
            format!(
                "χ² {:.1} of it on {} directions ({:.1}σ)",
                s.chi2, s.dof, s.sigma
            )
        };
        writeln!(w, "  {} {what}: {}", j.joint, moved.join(", "))?;
    }
    Ok(())
}
