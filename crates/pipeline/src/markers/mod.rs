//! Stage 1: one marker centre per scan (cached per scan by the content of its PLY and the marker
//! settings), in parallel with at most one cloud in memory per worker.
use std::path::{Path, PathBuf};

use anyhow::Result;
use nalgebra::Point3;
use rayon::prelude::*;
use registration::{LengthUnit, SphereOptions};
use serde::{Deserialize, Serialize};

use crate::cache::{Cache, Fingerprint, KeyBuilder};
use crate::session::{MarkerKind, Session};

mod choice;
mod status;
pub use choice::{choose_by_motion, Candidate};
pub use status::{ScanStatus, NO_SCAN_FILE};

/// The code of the marker stage (this folder, and the registration and units crates it calls,
/// through their build scripts' `SOURCE_HASHES`): part of every marker key, so that a change of
/// the fitting code is never answered from an old cache entry.
const MARKER_SOURCES: &[&str] = &[
    include_str!("mod.rs"),
    include_str!("choice.rs"),
    include_str!("status.rs"),
];

/// The registration files the marker stage does not run: the simulators' scenes and the tests'
/// clutter.
const MARKER_SKIPS: &[&str] = &["synthetic.rs", "raycast.rs", "cell_clutter.rs"];

/// One row of markers.parquet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarkerRow {
    pub scan: String,
    /// PLY path relative to the session folder
    pub file: Option<String>,
    pub status: ScanStatus,
    pub center: Option<[f64; 3]>,
    /// centre covariance, row-major 3×3, mm²
    pub covariance: Option<[f64; 9]>,
    pub rms: Option<f64>,
    pub inliers: Option<i64>,
    pub points: Option<i64>,
    pub dropped_non_finite: Option<i64>,
    pub free_radius: Option<f64>,
    pub cap_half_angle_deg: Option<f64>,
    /// scanner noise along the line of sight measured around the marker, mm
    #[serde(default)]
    pub noise: Option<f64>,
    /// σ of the free radius, mm
    #[serde(default)]
    pub free_radius_sigma: Option<f64>,
    /// the free radius disagrees with the stated one beyond its σ (and the floor)
    #[serde(default)]
    pub radius_flag: Option<bool>,
    /// where the centre comes from: `scan` (a PLY fitted here) or `centres` (centres.csv)
    #[serde(default = "scan_source")]
    pub source: String,
    /// the instrument station or fixture placement the centre is in (set by the run: a scan's
    /// frame is its folder, not its bytes)
    #[serde(default)]
    pub frame: String,
    /// the robot.toml marker measured (`tool`: the `[tool]` point)
    #[serde(default = "tool_marker")]
    pub marker: String,
    /// other spheres of the stated radius in the scan (all of them for a tie), for the choice
    /// across the session ([`choose_by_motion`])
    #[serde(default)]
    pub alternatives: Vec<Candidate>,
    /// why this sphere was chosen among several (set by the run)
    #[serde(default)]
    pub choice: Option<String>,
}

fn scan_source() -> String {
    SOURCE_SCAN.into()
}
fn tool_marker() -> String {
    crate::centres::TOOL_MARKER.into()
}

/// `source` of a centre fitted to a PLY scan.
pub const SOURCE_SCAN: &str = "scan";
/// `source` of a centre read from centres.csv.
pub const SOURCE_CENTRES: &str = "centres";

impl MarkerRow {
    pub fn flagged(scan: &str, file: Option<String>, status: ScanStatus) -> MarkerRow {
        MarkerRow {
            scan: scan.to_string(),
            file,
            status,
            center: None,
            covariance: None,
            rms: None,
            inliers: None,
            points: None,
            dropped_non_finite: None,
            free_radius: None,
            cap_half_angle_deg: None,
            noise: None,
            free_radius_sigma: None,
            radius_flag: None,
            source: scan_source(),
            frame: String::new(),
            marker: tool_marker(),
            alternatives: Vec::new(),
            choice: None,
        }
    }
    pub fn ok(&self) -> bool {
        self.status.is_ok()
    }
}

/// What a scan's marker row depends on besides its bytes.
#[derive(Debug, Clone, Serialize)]
pub struct MarkerSettings {
    pub kind: MarkerKind,
    pub radius_mm: Option<f64>,
    /// every sphere marker of the scans, the tool first: (marker, radius mm)
    pub spheres: Vec<(String, f64)>,
    pub length_unit: String,
    pub origin_mm: [f64; 3],
    /// `[scanner] noise_mm` (left out of the key when not given, so older keys stay)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_mm: Option<f64>,
    /// content hash of the template PLY and the tool point, for template markers
    pub template: Option<(String, [f64; 3])>,
}

/// A scan with a PLY file and a joints row: its marker is fitted or taken from the cache.
pub struct ScanJob {
    pub scan: String,
    pub path: PathBuf,
    /// path relative to the session folder, as written in markers.parquet
    pub rel: String,
}

/// What became of one job.
pub struct JobResult {
    pub scan: String,
    /// the PLY's path relative to the session folder
    pub rel: String,
    /// one row per sphere marker of the session (the tool first), or the one template row
    pub rows: Vec<MarkerRow>,
    /// the PLY's fingerprint, for the manifest (None when the file could not be read)
    pub fingerprint: Option<Fingerprint>,
    /// true when the marker was fitted in this run (not taken from the cache)
    pub fitted: bool,
}

pub fn settings_key_part(settings: &MarkerSettings) -> Vec<u8> {
    serde_json::to_vec(settings).expect("settings serialize")
}

/// Everything a marker row depends on: the scan id (it seeds the RANSAC and is in the row), the
/// PLY bytes, the fit settings, the `[marker]` search hints and the stage's code.
fn job_key(scan: &str, fp: &Fingerprint, settings_part: &[u8], hints_part: &[u8]) -> String {
    KeyBuilder::for_stage("marker")
        .code(MARKER_SOURCES)
        .code_hashes("registration", registration::SOURCE_HASHES, MARKER_SKIPS)
        .code_hashes("units", units::SOURCE_HASHES, &[])
        .part("id", scan.as_bytes())
        .part("scan", fp.hash.as_bytes())
        .part("settings", settings_part)
        .part("hints", hints_part)
        .finish()
}

/// The `[marker]` search hints, as they enter the cache key.
fn hints_key_part(m: &crate::session::MarkerConfig) -> Vec<u8> {
    serde_json::to_vec(&(m.crop_min, m.crop_max, m.range, m.min_support)).expect("hints serialize")
}

/// The `[marker]` hints of session.toml (scanner length unit) into the sphere options (mm).
pub fn apply_hints(opts: &mut SphereOptions, m: &crate::session::MarkerConfig, to_mm: f64) {
    if let (Some(lo), Some(hi)) = (m.crop_min, m.crop_max) {
        let p = |v: [f64; 3]| Point3::new(v[0] * to_mm, v[1] * to_mm, v[2] * to_mm);
        opts.crop = Some([p(lo), p(hi)]);
    }
    opts.range = m.range.map(|[a, b]| [a * to_mm, b * to_mm]);
    opts.min_support = m.min_support;
}

/// Runs every job on `threads` workers. A worker recognises an unchanged file by size and
/// modification time (no read), otherwise hashes it; a key found in the cache costs nothing more,
/// else the bytes already read are parsed and fitted. Each worker holds one cloud at a time.
/// Results come back in the order of `jobs`, whatever the timing.
pub fn run_jobs(
    jobs: Vec<ScanJob>,
    session: &Session,
    settings_part: &[u8],
    template: Option<&registration::TemplateMarker>,
    cache: &Cache,
    threads: usize,
    progress: &dyn crate::Progress,
) -> Result<Vec<JobResult>> {
    let total = jobs.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()?;
    let results: Vec<Result<JobResult>> = pool.install(|| {
        jobs.into_par_iter()
            .with_max_len(1)
            .map(|job| {
                let result = run_job(&job, session, settings_part, template, cache);
                let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress.step(crate::Stage::Markers, n, total);
                result
            })
            .collect()
    });
    results.into_iter().collect()
}

fn run_job(
    job: &ScanJob,
    session: &Session,
    settings_part: &[u8],
    template: Option<&registration::TemplateMarker>,
    cache: &Cache,
) -> Result<JobResult> {
    let (fingerprint, bytes) = match cache.fingerprint(&job.path, &job.rel) {
        Ok(x) => x,
        Err(e) => {
            let status = ScanStatus::Unreadable {
                why: format!("{e:#}"),
            };
            return Ok(JobResult {
                scan: job.scan.clone(),
                rel: job.rel.clone(),
                rows: per_marker(
                    session,
                    MarkerRow::flagged(&job.scan, Some(job.rel.clone()), status),
                ),
                fingerprint: None,
                fitted: false,
            });
        }
    };
    let key = job_key(
        &job.scan,
        &fingerprint,
        settings_part,
        &hints_key_part(&session.config.marker),
    );
    if let Some(mut rows) = cache.get::<Vec<MarkerRow>>("markers", &key) {
        if rows.iter().all(|r| r.scan == job.scan) {
            // the same bytes under the same id, perhaps at another path (a renamed folder)
            for row in &mut rows {
                row.file = Some(job.rel.clone());
            }
            return Ok(JobResult {
                scan: job.scan.clone(),
                rel: job.rel.clone(),
                rows,
                fingerprint: Some(fingerprint),
                fitted: false,
            });
        }
    }
    let bytes = match bytes {
        Some(b) => b,
        None => std::fs::read(&job.path)
            .map_err(|e| anyhow::anyhow!("{}: cannot read: {e}", job.path.display()))?,
    };
    let rows = fit_scan(&job.scan, &job.rel, &bytes, session, template);
    drop(bytes);
    cache.put("markers", &key, &rows)?;
    Ok(JobResult {
        scan: job.scan.clone(),
        rel: job.rel.clone(),
        rows,
        fingerprint: Some(fingerprint),
        fitted: true,
    })
}

/// `row` (a scan-wide problem: unreadable file or PLY) once per sphere marker of the session.
fn per_marker(session: &Session, row: MarkerRow) -> Vec<MarkerRow> {
    if session.spheres.len() < 2 {
        return vec![row];
    }
    session
        .spheres
        .iter()
        .map(|(m, _)| MarkerRow {
            marker: m.clone(),
            ..row.clone()
        })
        .collect()
}

/// Reads one PLY from its bytes and finds its markers: one row per sphere marker of the session
/// (the tool first; `[marker] radii` for the others), or the template's. Never fails: what goes
/// wrong is the status.
pub fn fit_scan(
    scan: &str,
    rel: &str,
    bytes: &[u8],
    session: &Session,
    template: Option<&registration::TemplateMarker>,
) -> Vec<MarkerRow> {
    let flagged = |status: ScanStatus| MarkerRow::flagged(scan, Some(rel.to_string()), status);
    // the session's listing takes only files of a known format
    let format = registration::ScanFormat::from_path(Path::new(rel))
        .unwrap_or(registration::ScanFormat::Ply);
    let read = match registration::read_scan_bytes(format, bytes, session.length_unit) {
        Ok(r) => r,
        Err(e) => {
            let status = ScanStatus::UnreadableScan {
                format: format.name().into(),
                why: e.to_string(),
            };
            return per_marker(session, flagged(status));
        }
    };
    let points = &read.cloud.points;
    // where the file records its scanner, that; else the session's [scanner] origin
    let origin = read
        .origin
        .unwrap_or_else(|| Point3::from(session.origin_mm));
    let spheres: Vec<(String, f64)> = match session.config.marker.kind {
        MarkerKind::Sphere => session.spheres.clone(),
        MarkerKind::Template => vec![(crate::centres::TOOL_MARKER.to_string(), 0.0)],
    };
    let mut rows = Vec::with_capacity(spheres.len());
    for (marker, radius) in spheres {
        let mut row = fit_one(
            scan, rel, points, session, template, origin, radius, &flagged,
        );
        row.marker = marker;
        row.points = Some(points.len() as i64);
        row.dropped_non_finite = Some(read.dropped_invalid as i64);
        rows.push(row);
    }
    rows
}

/// One marker of a scan: the sphere of `radius` (mm), or the template.
#[expect(
    clippy::too_many_arguments,
    reason = "the parts of one computation, each named"
)]
fn fit_one(
    scan: &str,
    rel: &str,
    points: &[Point3<f64>],
    session: &Session,
    template: Option<&registration::TemplateMarker>,
    origin: Point3<f64>,
    radius: f64,
    flagged: &dyn Fn(ScanStatus) -> MarkerRow,
) -> MarkerRow {
    match session.config.marker.kind {
        MarkerKind::Sphere => {
            let mut opts = SphereOptions::new(radius);
            opts.scanner_origin = origin;
            opts.scanner_noise = session.config.scanner.noise_mm;
            opts.seed = seed_for(scan);
            apply_hints(
                &mut opts,
                &session.config.marker,
                session.length_unit.to_mm(),
            );
            match registration::fit_sphere_marker(points, &opts) {
                Ok(fit) => {
                    let mut row = flagged(ScanStatus::Ok);
                    Candidate::of(&fit).apply(&mut row);
                    row.alternatives = fit.alternatives.iter().map(Candidate::of).collect();
                    row
                }
                Err(e) => {
                    let mut row = flagged(ScanStatus::NoMarker { why: e.to_string() });
                    // a tie: both fits are kept for the choice across the session
                    if let registration::SphereError::Multiple { fits, .. } = &e {
                        row.alternatives = fits.iter().map(Candidate::of).collect();
                    }
                    row
                }
            }
        }
        MarkerKind::Template => {
            let template = template.expect("template loaded");
            let mut opts = registration::TemplateOptions::for_template(template);
            opts.scanner_origin = origin;
            match registration::locate_template(points, template, &opts) {
                Ok(fit) => MarkerRow {
                    scan: scan.to_string(),
                    file: Some(rel.to_string()),
                    status: ScanStatus::Ok,
                    center: Some([fit.center.x, fit.center.y, fit.center.z]),
                    // a CAD template's surface fit has its covariance; ICP on a point
                    // template gives none: isotropic σ²/N per axis from the residual (approximate)
                    covariance: Some(row_major(&fit.covariance.unwrap_or_else(|| {
                        nalgebra::Matrix3::identity()
                            * (fit.rmse * fit.rmse / fit.inliers.max(1) as f64)
                    }))),
                    rms: Some(fit.rmse),
                    inliers: Some(fit.inliers as i64),
                    ..MarkerRow::flagged(scan, None, ScanStatus::Ok)
                },
                Err(e) => flagged(ScanStatus::NoMarker { why: e.to_string() }),
            }
        }
    }
}

fn row_major(m: &nalgebra::Matrix3<f64>) -> [f64; 9] {
    let mut out = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            out[3 * r + c] = m[(r, c)];
        }
    }
    out
}

/// A seed from the scan id, so that a scan's result depends on nothing but its own inputs.
fn seed_for(scan: &str) -> u64 {
    let h = blake3::hash(scan.as_bytes());
    u64::from_le_bytes(h.as_bytes()[..8].try_into().expect("8 bytes"))
}

/// The template marker of a template session, from its file's bytes (scanner length unit):
/// a CAD mesh (STL, or PLY with faces) whose surface the final fit uses, or a PLY point cloud
/// of the marker.
pub fn load_template(
    bytes: &[u8],
    unit: LengthUnit,
    tool_point: [f64; 3],
) -> Result<registration::TemplateMarker> {
    let s = unit.to_mm();
    let tool = Point3::new(tool_point[0] * s, tool_point[1] * s, tool_point[2] * s);
    match registration::Mesh::from_bytes(bytes, unit) {
        Ok(mesh) => Ok(registration::TemplateMarker::from_mesh(&mesh, tool)?),
        Err(registration::MeshError::NoFaces) => {
            let read =
                registration::read_ply_bytes(bytes, unit).map_err(|e| anyhow::anyhow!("{e}"))?;
            Ok(registration::TemplateMarker::from_points(
                read.cloud.points,
                tool,
            ))
        }
        Err(e) => Err(e.into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The files the marker key leaves out are files of registration (a renamed one would
    /// otherwise be keyed on silently).
    #[test]
    fn marker_key_skips_only_files_that_exist() {
        for skip in MARKER_SKIPS {
            assert!(
                registration::SOURCE_HASHES.iter().any(|(n, _)| n == skip),
                "{skip}"
            );
        }
    }

    #[test]
    fn marker_key_changes_with_the_scan_id_the_bytes_and_the_settings() {
        let fp = |h: &str| Fingerprint {
            size: 1,
            mtime_ns: 0,
            hash: h.into(),
        };
        let base = job_key("0001", &fp("a"), b"s", b"h");
        assert_ne!(base, job_key("0002", &fp("a"), b"s", b"h"));
        assert_ne!(base, job_key("0001", &fp("b"), b"s", b"h"));
        assert_ne!(base, job_key("0001", &fp("a"), b"t", b"h"));
        assert_ne!(base, job_key("0001", &fp("a"), b"s", b"i"));
        assert_eq!(base, job_key("0001", &fp("a"), b"s", b"h"));
    }
}
