//! Stage 1: every scan's marker rows.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use super::RunOptions;
use crate::cache::Cache;
use crate::centres::CentreRow;
use crate::markers::ScanStatus;
use crate::markers::{self, MarkerRow, MarkerSettings, ScanJob};
use crate::session::{JointsRow, MarkerKind, Session};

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
    progress: &dyn crate::Progress,
) -> Result<MarkerStage> {
    let (template, settings_part) = marker_settings(session)?;
    let Planned {
        mut rows,
        jobs,
        theta_of,
        frame_of_scan,
    } = plan_jobs(session);

    let results = markers::run_jobs(
        jobs,
        session,
        &settings_part,
        template.as_ref().map(|(t, _)| t),
        cache,
        opts.jobs,
        progress,
    )?;
    progress.finished(crate::Stage::Markers);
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
            progress.event(&crate::Event::Scan {
                scan: &row.scan,
                marker: &row.marker,
                status: &row.status,
            });
            row.frame = frame_of_scan.get(&row.scan).cloned().unwrap_or_default();
            rows.insert(row_key(&row, 0), row);
        }
    }
    cache.manifest.files = files;
    let mut rows: Vec<MarkerRow> = rows.into_values().collect();
    sort_rows(&mut rows);
    // several spheres of the radius in a scan: the one that moves as the robot says
    markers::choose_by_motion(&mut rows, &theta_of, &session.robot);

    Ok(MarkerStage {
        rows,
        fitted,
        theta_of,
    })
}

/// A marker row's place: (scan, marker, source, line); the centres line keeps duplicate rows
/// apart, so that every row of the input is reported.
type RowKey = (String, String, String, usize);

fn row_key(r: &MarkerRow, line: usize) -> RowKey {
    (r.scan.clone(), r.marker.clone(), r.source.clone(), line)
}

/// What stage 1 knows before fitting: the rows already decided, the scans to fit, each usable
/// scan's joint values and frame.
#[derive(Default)]
struct Planned {
    rows: BTreeMap<RowKey, MarkerRow>,
    jobs: Vec<ScanJob>,
    theta_of: BTreeMap<String, Vec<f64>>,
    frame_of_scan: BTreeMap<String, String>,
}

/// Every scan's rows that need no fit, and a job for each scan to fit: a scan's centre comes
/// from its PLY, else from centres.csv, and every other row of it says why it is not used.
fn plan_jobs(session: &Session) -> Planned {
    let mut planned = Planned::default();
    let centres_name = session
        .centres_file
        .clone()
        .unwrap_or_else(|| "centres.csv".into());
    let mut centres_of: BTreeMap<&str, Vec<&crate::centres::CentreRow>> = BTreeMap::new();
    for c in &session.centres {
        centres_of.entry(c.scan.as_str()).or_default().push(c);
    }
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
        let file = files.first().map(|p| rel_path(session, p));
        let joints_problem = joints_problem(joint_rows);
        // the centres.csv rows of this scan: used when it has no PLY
        for c in centre_rows {
            let r = centre_row(
                session,
                &scan,
                c,
                centre_rows,
                file.as_deref(),
                joints_problem.as_ref(),
                &centres_name,
            );
            planned.add_centre(r, c, joint_rows);
        }
        if files.is_empty() && !centre_rows.is_empty() {
            continue;
        }
        let row = scan_problem(
            session,
            &scan,
            files,
            joint_rows,
            joints_problem,
            &centres_name,
        )
        .map(|status| MarkerRow::flagged(&scan, file.clone(), status));
        if row.is_none() {
            let theta = joint_rows[0]
                .theta
                .clone()
                .expect("checked by scan_problem");
            planned.theta_of.insert(scan.clone(), theta);
            planned
                .frame_of_scan
                .insert(scan.clone(), session.frame_of_file(&files[0]));
        }
        match row {
            Some(mut r) => {
                if let Some(f) = files.first() {
                    r.frame = session.frame_of_file(f);
                }
                planned.rows.insert(row_key(&r, 0), r);
            }
            None => planned.jobs.push(ScanJob {
                scan: scan.clone(),
                path: files[0].clone(),
                rel: file.clone().expect("one file"),
            }),
        }
    }
    planned
}

impl Planned {
    /// A centres.csv row of a scan; a usable one gives the scan its joint values and frame.
    fn add_centre(&mut self, row: MarkerRow, centre: &CentreRow, joint_rows: &[JointsRow]) {
        if row.ok() {
            if let Ok(theta) = &joint_rows[0].theta {
                self.theta_of.insert(row.scan.clone(), theta.clone());
            }
            self.frame_of_scan
                .insert(row.scan.clone(), centre.frame.clone());
        }
        self.rows.insert(row_key(&row, centre.line), row);
    }
}

/// Why a scan's joints.csv rows cannot be used (none, several, or a bad one), if they cannot.
fn joints_problem(joint_rows: &[JointsRow]) -> Option<ScanStatus> {
    if joint_rows.len() > 1 {
        Some(ScanStatus::DuplicateJointsRow {
            lines: joint_rows.iter().map(|r| r.line).collect(),
        })
    } else if joint_rows.is_empty() {
        Some(ScanStatus::NoJointsRow)
    } else {
        match &joint_rows[0].theta {
            Err(why) => Some(ScanStatus::BadJointsRow {
                line: joint_rows[0].line,
                why: why.clone(),
            }),
            Ok(_) => None,
        }
    }
}

/// The marker row of one centres.csv row `c` of `scan` (`centre_rows`: all of the scan's;
/// `file`: the scan's PLY, which takes precedence); an ok row carries the centre and its
/// covariance, any other says why it is not used.
fn centre_row(
    session: &Session,
    scan: &str,
    c: &CentreRow,
    centre_rows: &[&CentreRow],
    file: Option<&str>,
    joints_problem: Option<&ScanStatus>,
    centres_name: &str,
) -> MarkerRow {
    let mut r = MarkerRow::flagged(scan, Some(centres_name.to_string()), ScanStatus::Ok);
    r.source = markers::SOURCE_CENTRES.into();
    r.frame = c.frame.clone();
    r.marker = c.marker.clone();
    let twins: Vec<usize> = centre_rows
        .iter()
        .filter(|d| d.marker == c.marker)
        .map(|d| d.line)
        .collect();
    let centres = centres_name.to_string();
    r.status = if let Some(f) = file {
        ScanStatus::MeasuredByScanFile {
            file: f.to_string(),
            centres,
            line: c.line,
        }
    } else if let Some(why) = joints_problem {
        why.clone()
    } else if twins.len() > 1 {
        ScanStatus::DuplicateCentresRow {
            centres,
            lines: twins,
            scan: scan.to_string(),
            marker: c.marker.clone(),
        }
    } else if session.robot.marker_index(&c.marker).is_none() {
        ScanStatus::UnknownMarker {
            centres,
            line: c.line,
            marker: c.marker.clone(),
            known: session
                .robot
                .marker_names()
                .iter()
                .map(|n| n.to_string())
                .collect(),
        }
    } else {
        match &c.value {
            Err(why) => ScanStatus::BadCentresRow { why: why.clone() },
            Ok((p, sigma)) => {
                r.center = Some(*p);
                // no σ given: unknown, the noise model estimates it
                r.covariance = sigma.map(|s| [s * s, 0.0, 0.0, 0.0, s * s, 0.0, 0.0, 0.0, s * s]);
                ScanStatus::Ok
            }
        }
    };
    if !r.ok() {
        r.center = None;
        r.covariance = None;
    }
    r
}

/// The template marker with its file's bytes (`[marker] kind = "template"`), and the marker
/// settings' part of each scan's cache key.
type MarkerSetup = (Option<(registration::TemplateMarker, Vec<u8>)>, Vec<u8>);

/// The marker settings of the session's key (`markers::settings_key_part`), and the template
/// marker with its file's bytes when `[marker] kind = "template"`.
fn marker_settings(session: &Session) -> Result<MarkerSetup> {
    let template = match (session.config.marker.kind, &session.template_path) {
        (MarkerKind::Template, Some(path)) => {
            let tp = session.config.marker.tool_point.expect("checked on load");
            let bytes = std::fs::read(path)
                .with_context(|| format!("{}: cannot read the template marker", path.display()))?;
            let template = markers::load_template(&bytes, session.length_unit, tp)
                .map_err(|e| anyhow::anyhow!("{}: [marker] template: {e:#}", path.display()))?;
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
        noise_mm: session.config.scanner.noise_mm,
        template: template.as_ref().map(|(_, bytes)| {
            (
                crate::cache::hash_bytes(bytes),
                session.config.marker.tool_point.unwrap_or_default(),
            )
        }),
    };
    let settings_part = markers::settings_key_part(&settings);
    Ok((template, settings_part))
}

/// Scan order (natural), the tool marker first, then the source (a PLY's row first).
fn sort_rows(rows: &mut [MarkerRow]) {
    rows.sort_by(|a, b| {
        let tool = |r: &MarkerRow| r.marker != crate::centres::TOOL_MARKER;
        crate::scan_id::cmp(&a.scan, &b.scan)
            .then_with(|| tool(a).cmp(&tool(b)))
            .then_with(|| a.marker.cmp(&b.marker))
            .then_with(|| {
                (a.source != markers::SOURCE_SCAN).cmp(&(b.source != markers::SOURCE_SCAN))
            })
    });
}

/// A path as statuses give it: relative to the session folder, with forward slashes.
fn rel_path(session: &Session, p: &Path) -> String {
    p.strip_prefix(&session.dir)
        .unwrap_or(p)
        .to_string_lossy()
        .replace('\\', "/")
}

/// Why the scan's PLY cannot be fitted (several files, no or bad joints rows, no file), if
/// it cannot.
fn scan_problem(
    session: &Session,
    scan: &str,
    files: &[PathBuf],
    joint_rows: &[JointsRow],
    joints_problem: Option<ScanStatus>,
    centres_name: &str,
) -> Option<ScanStatus> {
    if files.len() > 1 {
        Some(ScanStatus::DuplicateScanId {
            files: files.iter().map(|p| rel_path(session, p)).collect(),
        })
    } else if joint_rows.len() != 1 {
        Some(joints_problem.expect("no or several joints rows"))
    } else if files.is_empty() {
        Some(ScanStatus::NoScanFile {
            line: joint_rows[0].line,
            scans_dir: rel_path(session, &session.scans_dir),
            scan: scan.to_string(),
            centres: session
                .centres_file
                .is_some()
                .then(|| centres_name.to_string()),
        })
    } else {
        joints_problem
    }
}
