//! `pipeline run SESSION`: markers → distances → identification → report, cached and idempotent.
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use calib::{Identification, IdentifyOptions, Measurement, Method, Robot};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::cache::{write_if_changed, Cache, KeyBuilder, RunLock};
use crate::distances::{self, DistanceRow, ErrorStats, Pairing, Set, UsableScan};
use crate::identification::{
    self as file, Observability, PairingInfo, PredictionInfo, ScanCounts, SetStats, UrdfInfo,
};
use crate::markers::{self, MarkerRow, MarkerSettings, ScanJob};
use crate::session::{MarkerKind, Session};
use crate::tables;

/// Bump when identification (or what identification.json holds) changes.
pub const IDENTIFICATION_STAGE_VERSION: u32 = 2;
/// Bump when the report changes.
pub const REPORT_STAGE_VERSION: u32 = 1;
/// The identification stage's code (calib, this file, which writes identification.json's
/// body, and its schema) is part of its key, so that a fixed solver never answers from an old
/// cache entry.
pub(crate) const IDENTIFICATION_SOURCES: &[&str] = &[
    include_str!("run.rs"),
    include_str!("identification.rs"),
    include_str!("../../calib/src/calibrate.rs"),
    include_str!("../../calib/src/compensate.rs"),
    include_str!("../../calib/src/dh.rs"),
    include_str!("../../calib/src/gauss_newton.rs"),
    include_str!("../../calib/src/identifiability.rs"),
    include_str!("../../calib/src/identify.rs"),
    include_str!("../../calib/src/lib.rs"),
    include_str!("../../calib/src/linalg.rs"),
    include_str!("../../calib/src/model.rs"),
    include_str!("../../calib/src/offsets.rs"),
    include_str!("../../calib/src/pairs.rs"),
    include_str!("../../calib/src/planning/mod.rs"),
    include_str!("../../calib/src/planning/candidates.rs"),
    include_str!("../../calib/src/planning/indices.rs"),
    include_str!("../../calib/src/planning/prediction.rs"),
    include_str!("../../calib/src/planning/selection.rs"),
    include_str!("../../calib/src/presets.rs"),
    include_str!("../../calib/src/robot.rs"),
    include_str!("../../calib/src/se3.rs"),
    include_str!("../../calib/src/synthetic.rs"),
    include_str!("../../calib/src/urdf.rs"),
];
/// The report's own code is part of its key, so a changed report is never left stale.
const REPORT_SOURCES: &[&str] = &[
    include_str!("identification.rs"),
    include_str!("report/html.rs"),
    include_str!("report/input.rs"),
    include_str!("report/mod.rs"),
    include_str!("report/plots.rs"),
    include_str!("report/summary.rs"),
];

pub struct RunOptions {
    pub session: PathBuf,
    pub out: Option<PathBuf>,
    pub jobs: usize,
    pub force: bool,
    pub quiet: bool,
    pub verbose: bool,
}

/// What a run did, for the summary and for tests.
#[derive(Debug, Clone)]
pub struct RunSummary {
    pub out_dir: PathBuf,
    pub scans_total: usize,
    pub scans_used: usize,
    /// distinct scans (poses) among the used rows (fewer with several markers a scan)
    pub poses_used: usize,
    pub flagged: Vec<(String, String)>,
    /// scans whose marker was fitted in this run (not from the cache)
    pub fitted: Vec<String>,
    pub train_pairs: usize,
    pub validation_pairs: usize,
    pub rank: usize,
    pub parameters: usize,
    pub identification_ran: bool,
    pub written: Vec<String>,
    pub train: (ErrorStats, ErrorStats),
    pub validation: Option<(ErrorStats, ErrorStats)>,
    /// cross-validated accuracy of the calibration
    pub accuracy: Option<calib::Accuracy>,
    /// the anchor scan of `pairs = "from-first"`
    pub anchor: Option<String>,
}

/// How the status of a joints row whose scan has not come (yet) begins.
pub const NO_SCAN_FILE: &str = "no scan file";

/// The default output folder: `data/raw/NAME` → `data/derived/NAME` beside it, else
/// `data/derived/NAME` under the current folder.
pub fn default_out_dir(session: &Path) -> PathBuf {
    let abs = session
        .canonicalize()
        .unwrap_or_else(|_| session.to_path_buf());
    let name = abs
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_else(|| "session".into());
    match abs.parent() {
        Some(parent) if parent.file_name().is_some_and(|n| n == "raw") => {
            parent.with_file_name("derived").join(name)
        }
        _ => PathBuf::from("data/derived").join(name),
    }
}

pub fn run(opts: &RunOptions) -> Result<RunSummary> {
    let session = Session::load(&opts.session)?;
    let out_dir = opts
        .out
        .clone()
        .unwrap_or_else(|| default_out_dir(&opts.session));
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("{}: cannot create the output folder", out_dir.display()))?;
    let _lock = RunLock::acquire(&out_dir.join(".pipeline"), opts.quiet)?;
    // opened under the lock: a run that held it may have just written the manifest
    // a run killed in its last renames is completed before anything is read
    crate::commit::recover(&out_dir)?;
    let mut cache = Cache::open(&out_dir, opts.force);
    for dir in [
        out_dir.clone(),
        cache.dir.clone(),
        cache.dir.join("markers"),
        cache.dir.join("identification"),
    ] {
        crate::cache::remove_stale_temps(&dir);
    }

    // ---- stage 1: markers ----
    let MarkerStage {
        rows,
        fitted,
        theta_of,
    } = marker_stage(&session, opts, &mut cache)?;

    // ---- stage 2: distances ----
    let (usable, anchor) = usable_scans(&session, &rows, &theta_of)?;
    let mut ids: Vec<String> = usable
        .iter()
        .map(|s| s.scan.clone())
        .filter(|s| Some(s) != anchor.as_ref())
        .collect();
    // (a scan with several markers is one scan)
    ids.sort();
    ids.dedup();
    let validation = distances::validation_set(&ids, session.config.measurement.validation);
    let set_of = |s: &str| -> Option<&'static str> {
        Some(if validation.contains(s) {
            "validation"
        } else {
            "train"
        })
    };

    let pairing = Pairing::from_config(&session.config.measurement.pairs, &session.dir)?;
    let (mut pairs, notes) = distances::build(&usable, &validation, &pairing, &session.robot);
    let n_train = pairs.iter().filter(|p| p.set == Set::Train).count();
    // the scans the calibration sees (the fixed validation set, if any, is kept out of it)
    let cal_scans: Vec<&UsableScan> = usable
        .iter()
        .filter(|s| !validation.contains(&s.scan))
        .collect();
    let index_of: BTreeMap<(&str, usize), usize> = cal_scans
        .iter()
        .enumerate()
        .map(|(i, s)| ((s.scan.as_str(), s.marker), i))
        .collect();
    let fit_pairs: Vec<(usize, usize)> = pairs
        .iter()
        .filter(|p| p.set == Set::Train)
        .map(|p| {
            (
                index_of[&(p.scan_a.as_str(), p.marker)],
                index_of[&(p.scan_b.as_str(), p.marker)],
            )
        })
        .collect();
    // cross-validation folds of the scans the calibration sees (calib's own assignment)
    let fold_of: BTreeMap<&str, i64> = calib::calibrate::fold_assignment(
        &cal_scans
            .iter()
            .map(|s| s.theta.clone())
            .collect::<Vec<_>>(),
        session.config.identification.folds,
        &fit_pairs,
    )
    .into_iter()
    .zip(&cal_scans)
    .filter_map(|(f, s)| f.map(|f| (s.scan.as_str(), f as i64)))
    .collect();
    // every output goes to staging first and replaces the old ones all at once (commit.rs)
    let mut commit = crate::commit::Commit::begin(&out_dir)?;
    let failed_markers = cache.dir.join("failed-run-markers.parquet");
    let mut markers_df = tables::markers_frame(&rows, set_of, |s| fold_of.get(s).copied())?;
    let markers_bytes = tables::parquet_bytes(&mut markers_df)?;
    commit.stage("markers.parquet", &markers_bytes)?;

    let flagged: Vec<(String, String)> = rows
        .iter()
        .filter(|r| !r.ok())
        .map(|r| (r.scan.clone(), r.status.clone()))
        .collect();

    // the rank a rich set of random pairs reaches is what the data must be able to pin down
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let reference = calib::analyze(
        &session.robot,
        &calib::pairs::generate(
            &session.robot,
            Method::Random,
            8 * session.robot.dof() + 20,
            &mut rng,
        ),
    );
    if n_train < reference.rank {
        cache.save()?;
        // the outputs stay those of the last complete run; this run's markers table is kept
        // aside so that the flagged scans can be looked at
        write_if_changed(&failed_markers, &markers_bytes)?;
        bail!(
            "{}: only {} usable training pairs from {} usable scans ({} of {} scans flagged, see {}); the robot has {} identifiable parameters: add scans (at least {} usable in training) or lower measurement.validation",
            session.dir.display(),
            n_train,
            usable.len() - validation.len(),
            flagged.len(),
            rows.len(),
            failed_markers.display(),
            reference.rank,
            min_scans(reference.rank, &pairing)
        );
    }

    // ---- stage 3: identification ----
    let ident_opts = IdentifyOptions {
        max_iterations: session.config.identification.max_iterations,
        huber: session.config.identification.huber,
        ..IdentifyOptions::default()
    };
    let cal_opts = calib::CalibrateOptions {
        identify: ident_opts.clone(),
        folds: session.config.identification.folds,
        positioning_prior: positioning_prior(
            &session.robot,
            session.config.measurement.joint_repeatability_deg,
        ),
        ..calib::CalibrateOptions::default()
    };
    let ident_key = identification_key(&session, &cal_opts, &pairing, &cal_scans, &pairs);
    let (stored, identification_ran) =
        match cache.get::<StoredIdentification>("identification", &ident_key) {
            Some(s) => (s, false),
            None => {
                let s = identify_stage(&session, &cal_scans, &fit_pairs, &pairs, &cal_opts)?;
                cache.put("identification", &ident_key, &s)?;
                (s, true)
            }
        };
    // the noise model's σ of each fitted pair, and the left-out residual of pairs scored in CV
    for p in pairs.iter_mut() {
        if let Some(info) = stored
            .pair_info
            .get(&pair_key(&p.scan_a, &p.scan_b, p.marker))
        {
            if let Some(sigma) = info.sigma {
                p.sigma = sigma;
            }
            p.cv_residual = info.cv_residual;
        }
    }
    let calibrated =
        Robot::from_toml_str(&stored.calibrated_toml).context("calibrated robot (cache)")?;
    for p in pairs.iter_mut() {
        p.calibrated =
            calib::model::exact_distance_marker(&calibrated, &p.theta_a, &p.theta_b, p.marker);
    }
    let stats = |set: Set, f: fn(&DistanceRow) -> f64| {
        ErrorStats::of(pairs.iter().filter(|p| p.set == set).map(f))
    };
    let before = |p: &DistanceRow| p.measured - p.nominal;
    let after = |p: &DistanceRow| p.measured - p.calibrated;
    let train_stats = (
        stats(Set::Train, before).expect("training pairs"),
        stats(Set::Train, after).expect("training pairs"),
    );
    let validation_stats = stats(Set::Validation, before).zip(stats(Set::Validation, after));

    let mut ident = stored.json.clone();
    let set_stats = |(before, after): (ErrorStats, ErrorStats), pairs: usize| SetStats {
        pairs,
        before,
        after,
    };
    ident.training = Some(set_stats(train_stats, n_train));
    ident.validation = validation_stats.map(|v| set_stats(v, pairs.len() - n_train));
    let poses = usable
        .iter()
        .map(|s| s.scan.as_str())
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    ident.scans = Some(ScanCounts {
        total: rows.len(),
        used: usable.len(),
        flagged: flagged.len(),
        poses: Some(poses),
    });
    ident.pairing = Some(PairingInfo {
        rule: session.config.measurement.pairs.clone(),
        explicit_unusable: notes.unusable,
        explicit_crossing: notes.crossing,
        explicit_cross_frame: notes.cross_frame,
        anchor: anchor.clone(),
        validation_anchor: anchor.as_ref().map(|_| {
            usable
                .iter()
                .find(|s| validation.contains(&s.scan))
                .map(|s| s.scan.clone())
        }),
    });

    // observability of the scans used (docs/planning.md), and the accuracy the noise model
    // estimated from the residuals predicts (the planning model's own prediction needs the
    // noise the user types, which real sessions do not know: issue 9)
    if let Some(pp) = pairing.planning() {
        let train_cfg: Vec<Vec<f64>> = cal_scans.iter().map(|s| s.theta.clone()).collect();
        let i = calib::planning::indices(&session.robot, &train_cfg, pp);
        ident.observability = Some(Observability {
            o1: i.o1,
            o3: i.o3,
            o4: i.o4,
            o5: i.o5,
            rank: i.rank,
            pairs: i.pairs,
        });
    }
    ident.prediction = Some(PredictionInfo {
        validation_rms: stored.accuracy.as_ref().map(|a| a.predicted_rms),
        source: "noise model estimated from the residuals (cross-validated pairs)".into(),
        marker_sigma: ident.noise.as_ref().map(|n| n.measurement_sigma),
        joint_repeatability_deg: session.config.measurement.joint_repeatability_deg,
    });

    // a URDF robot: the input URDF with the calibrated joint origins and axes
    let calibrated_urdf = match &session.urdf {
        Some((text, chain)) => {
            let w = calib::urdf::calibrated_urdf(text, chain, &calibrated).map_err(|e| {
                anyhow::anyhow!(
                    "{}: calibrated_robot.urdf: {e}",
                    session.dir.join(&session.config.robot).display()
                )
            })?;
            ident.urdf = Some(UrdfInfo {
                base_link: chain.base_link.clone(),
                tip_link: chain.tip_link.clone(),
                marker: v3(&chain.marker),
                calibrated_marker: v3(&w.marker),
            });
            Some(w.text)
        }
        None => None,
    };
    let mut distances_df = tables::distances_frame(&pairs, &session.robot.marker_names())?;
    let mut outputs: Vec<(&str, Vec<u8>)> = vec![
        (
            "distances.parquet",
            tables::parquet_bytes(&mut distances_df)?,
        ),
        (
            "calibrated_robot.toml",
            stored.calibrated_toml.clone().into_bytes(),
        ),
        ("identification.json", identification_bytes(&ident)?),
    ];
    if let Some(text) = calibrated_urdf {
        outputs.push(("calibrated_robot.urdf", text.into_bytes()));
    }
    for (name, bytes) in &outputs {
        commit.stage(name, bytes)?;
    }

    // ---- stage 4: report ----
    let written = report_stage(&out_dir, &mut cache, commit, &markers_bytes, &outputs)?;
    let _ = std::fs::remove_file(&failed_markers);
    cache.save()?;

    Ok(RunSummary {
        out_dir,
        scans_total: rows.len(),
        scans_used: usable.len(),
        poses_used: poses,
        flagged,
        fitted,
        train_pairs: n_train,
        validation_pairs: pairs.len() - n_train,
        rank: stored.rank,
        parameters: stored.parameters,
        identification_ran,
        written,
        train: train_stats,
        validation: validation_stats,
        accuracy: stored.accuracy.clone(),
        anchor,
    })
}

/// The anchor of `pairs = "from-first"`: `[measurement] anchor`, else the first scan id of the
/// session (natural order) whatever its status. An anchor that is not usable is an error that
/// names it: silently pairing everything with another scan would change every distance.
fn from_first_anchor(session: &Session, rows: &[MarkerRow]) -> Result<Option<String>> {
    let m = &session.config.measurement;
    let session_toml = session.dir.join("session.toml");
    if m.pairs != "from-first" {
        if let Some(a) = &m.anchor {
            bail!(
                "{}: measurement.anchor: \"{a}\" is only for pairs = \"from-first\" (pairs is \"{}\")",
                session_toml.display(),
                m.pairs
            );
        }
        return Ok(None);
    }
    let (anchor, named) = match &m.anchor {
        Some(a) => (a.clone(), true),
        None => match rows.first() {
            Some(r) => (r.scan.clone(), false),
            None => return Ok(None),
        },
    };
    let Some(row) = rows.iter().find(|r| r.scan == anchor) else {
        bail!(
            "{}: measurement.anchor: \"{anchor}\" is not a scan of the session (no {anchor}.ply in the scans folder and no joints.csv row)",
            session_toml.display()
        );
    };
    if !row.ok() {
        bail!(
            "{}: pairs = \"from-first\": the anchor scan {anchor}{} cannot be used ({}); name another anchor with `anchor = \"<scan id>\"` in [measurement]",
            session_toml.display(),
            if named { " (measurement.anchor)" } else { ", the first scan," },
            row.status
        );
    }
    Ok(Some(anchor))
}

fn min_scans(pairs_needed: usize, pairing: &Pairing) -> usize {
    match pairing {
        Pairing::All => (1..).find(|n| n * (n - 1) / 2 >= pairs_needed).unwrap_or(2),
        _ => pairs_needed + 1,
    }
}

/// Stage 2's scans: the usable marker rows with their joint values, the `from-first` anchor
/// (named, never held out, never silently another scan) first.
fn usable_scans(
    session: &Session,
    rows: &[MarkerRow],
    theta_of: &BTreeMap<String, Vec<f64>>,
) -> Result<(Vec<UsableScan>, Option<String>)> {
    let mut usable: Vec<UsableScan> = rows
        .iter()
        .filter(|r| r.ok())
        .map(|r| {
            let c = r.center.expect("ok row has a centre");
            let cov = r.covariance.unwrap_or([0.0; 9]);
            UsableScan {
                scan: r.scan.clone(),
                frame: r.frame.clone(),
                marker: session
                    .robot
                    .marker_index(&r.marker)
                    .expect("usable rows name a marker"),
                center: Vector3::from(c),
                covariance: Matrix3::from_row_slice(&cov),
                theta: theta_of[&r.scan].clone(),
            }
        })
        .collect();
    // from-first: the anchor is named, never held out, and never silently another scan
    let anchor = from_first_anchor(session, rows)?;
    if let Some(a) = &anchor {
        // (every marker of the anchor scan: it anchors each marker's pairs)
        let (mut front, rest): (Vec<UsableScan>, Vec<UsableScan>) =
            usable.into_iter().partition(|s| &s.scan == a);
        front.extend(rest);
        usable = front;
    }
    Ok((usable, anchor))
}

/// Stage 4: report.html and summary.json, made from the staged outputs when any of them (or
/// the report's code) changed; then every staged output replaces the old ones at once. Returns
/// the outputs written ("report.html" for the report's two files).
fn report_stage(
    out_dir: &Path,
    cache: &mut Cache,
    mut commit: crate::commit::Commit,
    markers_bytes: &[u8],
    outputs: &[(&str, Vec<u8>)],
) -> Result<Vec<String>> {
    let mut report_key =
        KeyBuilder::new("report", REPORT_STAGE_VERSION).part("markers", markers_bytes);
    for (name, bytes) in outputs {
        report_key = report_key.part(name, bytes);
    }
    for source in REPORT_SOURCES {
        report_key = report_key.part("code", source.as_bytes());
    }
    let report_key = report_key.finish();
    let report_due = !(cache.output_current(out_dir, "report.html", &report_key)
        && cache.output_current(out_dir, "summary.json", &report_key));
    if report_due {
        // from the staged tables: the report always describes the outputs beside it
        crate::report::write_report(commit.staging_dir())?;
        commit.adopt("report.html");
        commit.adopt("summary.json");
    }
    let mut written = commit.finish()?;
    if report_due {
        cache.record_output(out_dir, "report.html", &report_key)?;
        cache.record_output(out_dir, "summary.json", &report_key)?;
    }
    // "report.html" stands for the report's two files in the summary
    written.retain(|n| n != "summary.json");
    if report_due && !written.iter().any(|n| n == "report.html") {
        written.push("report.html".into());
    }
    Ok(written)
}

/// Stage 3's cache key: the code, the robot, the options, the pairing, and every scan and
/// pair the calibration sees (what it computes from, and nothing else).
fn identification_key(
    session: &Session,
    cal_opts: &calib::CalibrateOptions,
    pairing: &Pairing,
    cal_scans: &[&UsableScan],
    pairs: &[DistanceRow],
) -> String {
    let mut key = KeyBuilder::new("identification", IDENTIFICATION_STAGE_VERSION)
        .code(IDENTIFICATION_SOURCES)
        .part("robot", session.robot_toml.as_bytes())
        .part("options", format!("{cal_opts:?}").as_bytes())
        .part("pairing", pairing.key().as_bytes());
    for s in cal_scans {
        key = key.part(
            "scan",
            format!(
                "{}|{}|{}|{:?}|{:?}|{:?}",
                s.scan,
                s.frame,
                s.marker,
                s.theta,
                s.center.as_slice(),
                s.covariance.as_slice()
            )
            .as_bytes(),
        );
    }
    for p in pairs {
        key = key.part(
            "pair",
            format!(
                "{}|{}|{:?}|{:?}|{:e}|{:e}|{}",
                p.scan_a,
                p.scan_b,
                p.theta_a,
                p.theta_b,
                p.measured,
                p.sigma,
                p.set.name()
            )
            .as_bytes(),
        );
    }
    key.finish()
}

/// Stage 1's result.
struct MarkerStage {
    /// a row per (scan, marker): scan order, the tool marker first
    rows: Vec<MarkerRow>,
    /// scans whose marker was fitted in this run (not from the cache)
    fitted: Vec<String>,
    /// the joint values of each scan (rad, mm)
    theta_of: BTreeMap<String, Vec<f64>>,
}

/// Stage 1: every scan's marker rows, each scan's fit cached by its file and the marker
/// settings (`markers::run_jobs`); rows for joints without a scan, scans without joints, and
/// centres measured by another instrument; among several spheres of a radius, the one that
/// moves as the robot says.
fn marker_stage(session: &Session, opts: &RunOptions, cache: &mut Cache) -> Result<MarkerStage> {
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

fn progress_bar(len: u64, quiet: bool) -> indicatif::ProgressBar {
    if quiet || !std::io::stderr().is_terminal() || len == 0 {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "markers {bar:30} {pos}/{len} scans  {elapsed_precise} (eta {eta})",
        )
        .expect("template"),
    );
    bar
}

/// What the identification stage leaves in the cache: the calibrated model and the body of
/// identification.json (set statistics are added from the distance rows on every run).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct StoredIdentification {
    calibrated_toml: String,
    rank: usize,
    parameters: usize,
    json: file::Identification,
    accuracy: Option<calib::Accuracy>,
    /// per fitted pair ([`pair_key`]): the noise model's σ and the left-out residual
    pair_info: BTreeMap<String, PairInfo>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct PairInfo {
    sigma: Option<f64>,
    cv_residual: Option<f64>,
}

fn pair_key(a: &str, b: &str, marker: usize) -> String {
    if marker == 0 {
        format!("{a}\u{1f}{b}")
    } else {
        format!("{a}\u{1f}{b}\u{1f}{marker}")
    }
}

/// A prior of the positioning noise per coordinate (mm) from the joint repeatability σ (deg):
/// `σθ · L · √(n/3)`, every joint moving the marker by about the characteristic length `L`.
fn positioning_prior(robot: &Robot, joint_repeatability_deg: f64) -> Option<f64> {
    // an angle's repeatability: the revolute joints only (a prismatic joint's is a length)
    let revolute = robot.joints.iter().filter(|j| !j.is_prismatic()).count();
    (joint_repeatability_deg > 0.0 && revolute > 0).then(|| {
        joint_repeatability_deg.to_radians()
            * calib::model::characteristic_length(robot)
            * (revolute as f64 / 3.0).sqrt()
    })
}

fn identify_stage(
    session: &Session,
    scans: &[&UsableScan],
    fit_pairs: &[(usize, usize)],
    rows: &[DistanceRow],
    opts: &calib::CalibrateOptions,
) -> Result<StoredIdentification> {
    let nominal = &session.robot;
    // frames by order of first appearance
    let mut frames: Vec<&str> = Vec::new();
    for s in scans {
        if !frames.contains(&s.frame.as_str()) {
            frames.push(&s.frame);
        }
    }
    let centres: Vec<calib::ScanCentre> = scans
        .iter()
        .map(|s| calib::ScanCentre {
            theta: s.theta.clone(),
            centre: s.center,
            covariance: s.covariance,
            frame: frames.iter().position(|f| *f == s.frame).expect("listed"),
            marker: s.marker,
        })
        .collect();
    let cal = calib::calibrate(nominal, &centres, fit_pairs, opts)
        .map_err(|e| anyhow::anyhow!("{}: identification: {e}", session.dir.display()))?;
    let result: &Identification = &cal.identification;
    let calibrated_toml = cal.robot.to_toml_string();
    let data: Vec<Measurement> = rows
        .iter()
        .filter(|p| p.set == Set::Train)
        .map(|p| Measurement {
            theta_a: p.theta_a.clone(),
            theta_b: p.theta_b.clone(),
            distance: p.measured,
            sigma: Some(p.sigma),
            marker: p.marker,
        })
        .collect();

    // the paper's measurement methods, every marker point measured in each pair (one marker
    // without robot.toml `[[markers]]`), and the session's own (pair, marker) measurements
    let mut methods = BTreeMap::new();
    for method in Method::ALL {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let generated = calib::pairs::generate(nominal, method, 8 * nominal.dof() + 20, &mut rng);
        methods.insert(
            method.name().to_string(),
            analysis_of(&calib::analyze(nominal, &generated), generated.len()),
        );
    }
    let session_pairs: Vec<(calib::Pair, usize)> = data
        .iter()
        .map(|m| {
            let pair = calib::Pair {
                a: m.theta_a.clone(),
                b: m.theta_b.clone(),
            };
            (pair, m.marker)
        })
        .collect();
    let measured: Vec<(&calib::Pair, usize)> = session_pairs.iter().map(|(p, m)| (p, *m)).collect();
    methods.insert(
        "session".into(),
        analysis_of(
            &calib::identifiability::analyze_measured(nominal, &measured),
            session_pairs.len(),
        ),
    );

    let joint_changes: Vec<file::JointChange> = nominal
        .joints
        .iter()
        .zip(&cal.robot.joints)
        .map(|(n, c)| {
            let tilt = n.axis.angle(&c.axis).to_degrees();
            // distance of the calibrated axis from the nominal foot point, perpendicular to it
            // (a prismatic axis is a direction: it has no shift)
            let d = n.point - c.point;
            let shift = if n.is_prismatic() {
                0.0
            } else {
                (d - c.axis * c.axis.dot(&d)).norm()
            };
            file::JointChange {
                name: n.name.clone(),
                nominal: screw_of(n),
                calibrated: screw_of(c),
                tilt_deg: tilt,
                shift_mm: shift,
            }
        })
        .collect();
    let id_of = |i: usize| scans[i].scan.clone();
    let mut pair_info: BTreeMap<String, PairInfo> = BTreeMap::new();
    for (&(a, b), &sigma) in cal.pairs.iter().zip(&cal.pair_sigma) {
        pair_info.insert(
            pair_key(&scans[a].scan, &scans[b].scan, scans[a].marker),
            PairInfo {
                sigma: Some(sigma),
                cv_residual: None,
            },
        );
    }
    for h in &cal.held_out {
        pair_info
            .entry(pair_key(
                &scans[h.a].scan,
                &scans[h.b].scan,
                scans[h.a].marker,
            ))
            .or_insert(PairInfo {
                sigma: None,
                cv_residual: None,
            })
            .cv_residual = Some(h.calibrated_residual);
    }
    let folds: BTreeMap<String, usize> = cal
        .fold_of
        .iter()
        .enumerate()
        .filter_map(|(i, f)| f.map(|f| (id_of(i), f)))
        .collect();
    let repeats: Vec<file::RepeatGroup> = cal
        .repeats
        .iter()
        .map(|g| file::RepeatGroup {
            scans: g.scans.iter().map(|&i| id_of(i)).collect(),
            mean_l: g.mean_l,
            s_l: g.s_l,
            rp: g.rp,
        })
        .collect();
    let estimated = result.estimates.iter().filter(|e| e.identifiable).count();
    // for controllers: joint offsets alone (cross-validated on the same folds), and the
    // calibrated robot as a modified DH table (checked against the model like `pipeline export`)
    let offsets = calib::offsets::cross_validated(nominal, &centres, &cal);
    // revolute joints' offsets in degrees, prismatic joints' in mm
    let offsets_in = |prismatic: bool, scale: fn(f64) -> f64| {
        nominal
            .joints
            .iter()
            .zip(&offsets.offsets)
            .filter(|(j, _)| j.is_prismatic() == prismatic)
            .map(|(j, &o)| (j.name.clone(), scale(o)))
            .collect::<BTreeMap<_, _>>()
    };
    let joint_offsets = file::JointOffsets {
        offsets_deg: offsets_in(false, f64::to_degrees),
        offsets_mm: offsets_in(true, |o| o),
        marker_shift: Some(offsets.marker_shift),
        cv_rms: offsets.cv_rms,
        nominal_rms: offsets.nominal_rms,
        full_rms: offsets.full_rms,
        captured: offsets.captured,
    };
    let mdh = calib::dh::modified_dh(&cal.robot);
    let modified_dh = file::ModifiedDh {
        links: mdh
            .links
            .iter()
            .map(|l| file::DhRow {
                joint: l.joint.clone(),
                kind: l.kind.to_string(),
                theta_offset_deg: l.theta_offset.to_degrees(),
                d: l.d,
                a: l.a,
                alpha_deg: l.alpha.to_degrees(),
                beta_deg: l.beta.to_degrees(),
            })
            .collect(),
        tool: mdh.tool,
        base: mdh.base,
        beta_pairs: mdh.beta_pairs.clone(),
        max_error_mm: crate::export::check(&cal.robot, &mdh),
    };
    let json = file::Identification {
        robot: nominal.name.clone(),
        joints: nominal.dof(),
        parameters: result.parameters,
        rank: result.rank,
        identifiable_parameters: Some(estimated),
        improved: Some(cal.accuracy.improved),
        folds,
        markers: (0..nominal.n_markers())
            .map(|m| file::MarkerPoint {
                name: nominal.marker_names()[m].clone(),
                nominal: v3(&nominal.marker_point(m)),
                calibrated: v3(&cal.robot.marker_point(m)),
            })
            .collect(),
        threshold: Some(result.threshold),
        singular_values: result.singular_values.clone(),
        smallest_kept: result.singular_values.get(result.rank.wrapping_sub(1)).copied(),
        largest_dropped: result.singular_values.get(result.rank).copied(),
        converged: Some(result.converged),
        iterations: result
            .iterations
            .iter()
            .map(|i| file::Iteration {
                iteration: i.iteration,
                max: i.max,
                mean: i.mean,
                rms: Some(i.rms),
                step_norm: Some(i.step_norm),
                lambda: Some(i.lambda),
            })
            .collect(),
        parameter_list: result
            .estimates
            .iter()
            .map(|e| file::Parameter {
                joint: e.joint,
                name: e.name.clone(),
                value: e.value,
                std: Some(e.std),
                identifiable: Some(e.identifiable),
            })
            .collect(),
        null_directions: result.null_directions.clone(),
        joint_changes,
        tool: Some(file::Tool {
            nominal: v3(&nominal.tool),
            calibrated: v3(&cal.robot.tool),
        }),
        methods,
        accuracy: Some(cal.accuracy.clone()),
        noise: Some(cal.noise.clone()),
        model_choice: Some(file::ModelChoice {
            tau_mm: cal.tau,
            candidates: cal
                .candidates
                .iter()
                .map(|c| file::Candidate {
                    tau: c.tau,
                    cv_rms: c.cv_rms,
                })
                .collect(),
            rule: "least Tikhonov shrinkage within one standard error of the best cross-validated candidate; the nominal wins unless a candidate beats it".into(),
        }),
        repeatability: Some(file::Repeatability {
            rp_max: repeats.iter().map(|g| g.rp).reduce(f64::max),
            groups: repeats,
        }),
        combinations: cal
            .combinations
            .iter()
            .map(|c| file::Combination {
                singular_value: c.singular_value,
                value: c.value,
                std: c.std,
                terms: c.terms.clone(),
            })
            .collect(),
        joint_offsets: Some(joint_offsets),
        modified_dh: Some(modified_dh),
        // added on every run from the distance rows
        training: None,
        validation: None,
        scans: None,
        pairing: None,
        observability: None,
        prediction: None,
        urdf: None,
    };
    Ok(StoredIdentification {
        calibrated_toml,
        rank: result.rank,
        parameters: result.parameters,
        json,
        accuracy: Some(cal.accuracy.clone()),
        pair_info,
    })
}

fn v3(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn screw_of(j: &calib::Joint) -> file::Screw {
    // eq. (2): (v, w) = (−w × q, w); a prismatic joint's is (axis, 0)
    let xi = j.screw();
    let (v, w) = (
        xi.fixed_rows::<3>(0).into_owned(),
        xi.fixed_rows::<3>(3).into_owned(),
    );
    file::Screw {
        kind: j.kind.name().to_string(),
        axis: v3(&j.axis),
        point: v3(&j.point),
        w: v3(&w),
        v: v3(&v),
    }
}

/// identification.json `methods.<name>`: the identifiability of a set of pairs.
fn analysis_of(a: &calib::Identifiability, pairs: usize) -> file::Method {
    file::Method {
        pairs,
        parameters: a.parameters,
        rank: a.rank,
        threshold: Some(a.threshold),
        singular_values: a.singular_values.clone(),
        smallest_kept: a.smallest_kept,
        largest_dropped: a.largest_dropped,
        null_directions: a.null_directions.clone(),
    }
}

/// The same as JSON (`pipeline analyze` prints it).
pub fn analysis_json(a: &calib::Identifiability, pairs: usize) -> Value {
    serde_json::to_value(analysis_of(a, pairs)).expect("plain data")
}

/// identification.json's bytes: keys in sorted order at every depth (as `serde_json::Value`
/// writes them), pretty, a final newline.
fn identification_bytes(ident: &file::Identification) -> Result<Vec<u8>> {
    let value = serde_json::to_value(ident)?;
    Ok((serde_json::to_string_pretty(&value)? + "\n").into_bytes())
}

pub fn print_summary(s: &RunSummary) {
    let f = |x: f64| format!("{x:.4}");
    println!("output: {}", s.out_dir.display());
    let fitted = match s.fitted.len() {
        0 => "0".to_string(),
        n if n <= 5 => format!("{n} ({})", s.fitted.join(", ")),
        n => n.to_string(),
    };
    if let Some(a) = &s.accuracy {
        if a.improved {
            println!(
                "calibrated: cross-validated distance RMS {} mm (nominal {} mm, {}× better; predicted {} mm) on {} pairs of left-out scans, {} folds",
                f(a.calibrated_rms),
                f(a.nominal_rms),
                format_args!("{:.1}", a.nominal_rms / a.calibrated_rms),
                f(a.predicted_rms),
                a.pairs,
                a.folds
            );
        } else {
            println!(
                "NOT IMPROVED: on left-out scans no calibrated model beat the nominal (nominal {} mm, best calibrated {} mm cross-validated RMS, {} pairs, {} folds); calibrated_robot.toml is the nominal robot. More scans spread over every joint's range would help (see report.html).",
                f(a.nominal_rms),
                f(a.calibrated_rms),
                a.pairs,
                a.folds
            );
        }
    }
    let poses = if s.poses_used != s.scans_used {
        format!(" [{} poses, several markers each]", s.poses_used)
    } else {
        String::new()
    };
    println!(
        "scans: {} used of {} ({} flagged){poses}; markers fitted this run: {fitted}",
        s.scans_used,
        s.scans_total,
        s.flagged.len()
    );
    for (scan, why) in &s.flagged {
        println!("  flagged {scan}: {why}");
    }
    println!(
        "pairs: {} training, {} validation{}",
        s.train_pairs,
        s.validation_pairs,
        match &s.anchor {
            Some(a) => format!(" (from-first, anchor {a})"),
            None => String::new(),
        }
    );
    println!(
        "identifiable rank: {} of {} parameters{}",
        s.rank,
        s.parameters,
        if s.identification_ran {
            ""
        } else {
            " (cached)"
        }
    );
    println!(
        "training distance RMS: {} mm → {} mm (max {} → {})",
        f(s.train.0.rms),
        f(s.train.1.rms),
        f(s.train.0.max),
        f(s.train.1.max)
    );
    match &s.validation {
        Some((b, a)) => println!(
            "validation distance RMS: {} mm → {} mm (max {} → {})",
            f(b.rms),
            f(a.rms),
            f(b.max),
            f(a.max)
        ),
        None => println!("fixed validation set: off (accuracy is cross-validated)"),
    }

    if s.written.is_empty() {
        println!("nothing changed: no output rewritten");
    } else {
        println!("wrote: {}", s.written.join(", "));
    }
}
