//! Stage 1: every scan's marker rows.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};

use super::{progress_bar, RunOptions, NO_SCAN_FILE};
use crate::cache::Cache;
use crate::markers::{self, MarkerRow, MarkerSettings, ScanJob};
use crate::session::{MarkerKind, Session};

/// Stage 1's result.
pub(super) struct MarkerStage {
    /// a row per (scan, marker): scan order, the tool marker first
    pub(super) rows: Vec<MarkerRow>,
    /// scans whose marker was fitted in this run (not from the cache)
    pub(super) fitted: Vec<String>,
    /// the joint values of each scan (rad, mm)
    pub(super) theta_of: BTreeMap<String, Vec<f64>>,
}

/// Stage 1: every scan's marker rows, each scan's fit cached by its file and the marker
/// settings (`markers::run_jobs`); rows for joints without a scan, scans without joints, and
/// centres measured by another instrument; among several spheres of a radius, the one that
/// moves as the robot says.
pub(super) fn marker_stage(
    session: &Session,
    opts: &RunOptions,
    cache: &mut Cache,
) -> Result<MarkerStage> {
    let template = match (session.config.marker.kind, &session.template_path) {
        (MarkerKind::Template, Some(path)) => {
            let tp = session.config.marker.tool_point.expect("checked on load");
            let bytes = std::fs::read(path)
                .with_context(|| format!("{}: cannot read the template marker", path.display()))?;
            let template = markers::load_template(&bytes, session.length_unit, tp)
                .map_err(|e| anyhow::anyhow!("{}: {e:#}", path.display()))?;
            Some((template, bytes))
        }
        _ => None,
    };
    let settings = MarkerSettings {
        kind: session.config.marker.kind,
        radius_mm: session.radius_mm,
        spheres: session.spheres.clone(),
        length_unit: session.config.scanner.length_unit.clone(),
        origin_mm: session.origin_mm,
        template: template.as_ref().map(|(_, bytes)| {
            (
                crate::cache::hash_bytes(bytes),
                session.config.marker.tool_point.unwrap_or_default(),
            )
        }),
    };
    let settings_part = markers::settings_key_part(&settings);

    // rows keyed by (scan, marker, source); a scan's centre comes from its PLY, else from
    // centres.csv, and every other row of it says why it is not used
    // (the centres line keeps duplicate rows apart: every row of the input is reported)
    let mut rows: BTreeMap<(String, String, String, usize), MarkerRow> = BTreeMap::new();
    let mut jobs = Vec::new();
    let mut theta_of: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut frame_of_scan: BTreeMap<String, String> = BTreeMap::new();
    let centres_name = session
        .centres_file
        .clone()
        .unwrap_or_else(|| "centres.csv".into());
    let mut centres_of: BTreeMap<&str, Vec<&crate::centres::CentreRow>> = BTreeMap::new();
    for c in &session.centres {
        centres_of.entry(c.scan.as_str()).or_default().push(c);
    }
    let key_of =
        |r: &MarkerRow, line: usize| (r.scan.clone(), r.marker.clone(), r.source.clone(), line);
    for scan in session.scan_ids() {
        let files = session
            .scan_files
            .get(&scan)
            .map(Vec::as_slice)
            .unwrap_or(&[]);
        let joint_rows = session.joints.get(&scan).map(Vec::as_slice).unwrap_or(&[]);
        let centre_rows = centres_of
            .get(scan.as_str())
            .map(Vec::as_slice)
            .unwrap_or(&[]);
        let rel = |p: &Path| {
            p.strip_prefix(&session.dir)
                .unwrap_or(p)
                .to_string_lossy()
                .replace('\\', "/")
        };
        let file = files.first().map(|p| rel(p));
        let joints_problem = if joint_rows.len() > 1 {
            let lines: Vec<String> = joint_rows.iter().map(|r| r.line.to_string()).collect();
            Some(format!(
                "duplicate scan id in joints.csv (lines {})",
                lines.join(", ")
            ))
        } else if joint_rows.is_empty() {
            Some("no joints row: add a row for this scan to joints.csv".to_string())
        } else {
            match &joint_rows[0].theta {
                Err(why) => Some(format!(
                    "bad joints row (line {}): {why}",
                    joint_rows[0].line
                )),
                Ok(_) => None,
            }
        };
        // the centres.csv rows of this scan: used when it has no PLY
        for c in centre_rows {
            let mut r = MarkerRow::flagged(&scan, Some(centres_name.clone()), String::new());
            r.source = markers::SOURCE_CENTRES.into();
            r.frame = c.frame.clone();
            r.marker = c.marker.clone();
            let twins: Vec<String> = centre_rows
                .iter()
                .filter(|d| d.marker == c.marker)
                .map(|d| d.line.to_string())
                .collect();
            r.status = if let Some(f) = &file {
                format!("not used: {f} measures this scan (a scan with a PLY uses the PLY; {centres_name} line {})", c.line)
            } else if let Some(why) = &joints_problem {
                why.clone()
            } else if twins.len() > 1 {
                format!(
                    "duplicate row: {centres_name} lines {} give scan {scan} marker {}",
                    twins.join(", "),
                    c.marker
                )
            } else if session.robot.marker_index(&c.marker).is_none() {
                format!(
                    "{centres_name} line {}, column marker: \"{}\" is not a marker of the robot (it has {})",
                    c.line,
                    c.marker,
                    session.robot.marker_names().join(", ")
                )
            } else {
                match &c.value {
                    Err(why) => why.clone(),
                    Ok((p, sigma)) => {
                        r.center = Some(*p);
                        // no σ given: unknown, the noise model estimates it
                        r.covariance =
                            sigma.map(|s| [s * s, 0.0, 0.0, 0.0, s * s, 0.0, 0.0, 0.0, s * s]);
                        "ok".into()
                    }
                }
            };
            if r.ok() {
                if let Ok(theta) = &joint_rows[0].theta {
                    theta_of.insert(scan.clone(), theta.clone());
                }
                frame_of_scan.insert(scan.clone(), c.frame.clone());
            } else {
                r.center = None;
                r.covariance = None;
            }
            rows.insert(key_of(&r, c.line), r);
        }
        if files.is_empty() && !centre_rows.is_empty() {
            continue;
        }
        let flag = |status: String| MarkerRow::flagged(&scan, file.clone(), status);
        let row = if files.len() > 1 {
            Some(flag(format!(
                "duplicate scan id: {} files ({})",
                files.len(),
                files.iter().map(|p| rel(p)).collect::<Vec<_>>().join(", ")
            )))
        } else if joint_rows.len() != 1 {
            Some(flag(
                joints_problem.clone().expect("no or several joints rows"),
            ))
        } else if files.is_empty() {
            Some(flag(format!(
                "{NO_SCAN_FILE}: joints.csv line {} names it but {}/ has no {scan}.ply{}",
                joint_rows[0].line,
                rel(&session.scans_dir),
                if session.centres_file.is_some() {
                    format!(" and {centres_name} has no row for it")
                } else {
                    String::new()
                }
            )))
        } else if let Some(why) = &joints_problem {
            Some(flag(why.clone()))
        } else {
            let theta = joint_rows[0].theta.clone().expect("checked above");
            theta_of.insert(scan.clone(), theta);
            frame_of_scan.insert(scan.clone(), session.frame_of_file(&files[0]));
            None
        };
        match row {
            Some(mut r) => {
                if let Some(f) = files.first() {
                    r.frame = session.frame_of_file(f);
                }
                rows.insert(key_of(&r, 0), r);
            }
            None => jobs.push(ScanJob {
                scan: scan.clone(),
                path: files[0].clone(),
                rel: file.clone().expect("one file"),
            }),
        }
    }

    let progress = progress_bar(jobs.len() as u64, opts.quiet);
    let results = markers::run_jobs(
        jobs,
        session,
        &settings_part,
        template.as_ref().map(|(t, _)| t),
        cache,
        opts.jobs,
        &progress,
    )?;
    progress.finish_and_clear();
    let mut files = BTreeMap::new();
    let mut fitted = Vec::new();
    for r in results {
        if let Some(fp) = r.fingerprint {
            files.insert(r.rel.clone(), fp);
        }
        if r.fitted {
            fitted.push(r.scan.clone());
        }
        // one row per sphere marker of the scan (the tool first)
        for mut row in r.rows {
            if opts.verbose {
                eprintln!("{} {}: {}", row.scan, row.marker, row.status);
            }
            row.frame = frame_of_scan.get(&row.scan).cloned().unwrap_or_default();
            rows.insert(key_of(&row, 0), row);
        }
    }
    cache.manifest.files = files;
    // scan order (natural), the tool marker first, then the source (a PLY's row first)
    let mut rows: Vec<MarkerRow> = rows.into_values().collect();
    rows.sort_by(|a, b| {
        let tool = |r: &MarkerRow| r.marker != crate::centres::TOOL_MARKER;
        crate::scan_id::cmp(&a.scan, &b.scan)
            .then_with(|| tool(a).cmp(&tool(b)))
            .then_with(|| a.marker.cmp(&b.marker))
            .then_with(|| {
                (a.source != markers::SOURCE_SCAN).cmp(&(b.source != markers::SOURCE_SCAN))
            })
    });
    // several spheres of the radius in a scan: the one that moves as the robot says
    markers::choose_by_motion(&mut rows, &theta_of, &session.robot);

    Ok(MarkerStage {
        rows,
        fitted,
        theta_of,
    })
}
