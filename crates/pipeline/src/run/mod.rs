//! `pipeline run SESSION`: markers → distances → identification → report, cached and idempotent.
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use calib::{IdentifyOptions, Method, Robot};
use rand::SeedableRng;

use crate::cache::{write_if_changed, Cache, KeyBuilder, RunLock};
use crate::distances::{DistanceRow, ErrorStats, Formed, Pairing, Set, UsableScan};
use crate::identification::{
    Identification, Observability, PairGroupInfo, PairingInfo, PredictionInfo, ScanCounts,
    SetStats, UrdfInfo,
};
use crate::session::{Observations, Session};
use crate::tables;

mod distance_stage;
mod identify_stage;
mod marker_stage;

use distance_stage::{distance_stage, fit_pairs_of, folds_of, scan_groups, DistanceStage};
pub use identify_stage::analysis_json;
use identify_stage::{
    identification_bytes, identification_key, identify_stage, pair_key, positioning_prior, v3,
    StoredIdentification,
};
use marker_stage::{marker_stage, MarkerStage};

/// Bump when the report changes.
pub const REPORT_STAGE_VERSION: u32 = 1;
/// The report's own code is part of its key, so a changed report is never left stale.
const REPORT_SOURCES: &[&str] = &[
    include_str!("../identification.rs"),
    include_str!("../report/html/mod.rs"),
    include_str!("../report/html/model.rs"),
    include_str!("../report/html/scans.rs"),
    include_str!("../report/html/summary.rs"),
    include_str!("../report/input.rs"),
    include_str!("../report/mod.rs"),
    include_str!("../report/plots/mod.rs"),
    include_str!("../report/plots/choice.rs"),
    include_str!("../report/plots/errors.rs"),
    // fleet.html's figures: not drawn in a report, but beside its helpers
    include_str!("../report/plots/fleet.rs"),
    include_str!("../report/plots/rank.rs"),
    include_str!("../report/summary.rs"),
];

/// What `pipeline run` is given.
pub struct RunOptions {
    /// the session folder (session.toml, robot.toml, joints.csv, scans/)
    pub session: PathBuf,
    /// the output folder; `None`: [`default_out_dir`]
    pub out: Option<PathBuf>,
    /// marker-fitting workers (each holds one point cloud)
    pub jobs: usize,
    /// ignore the cache and redo every stage
    pub force: bool,
}

/// What a run did, for the summary and for tests.
#[derive(Debug, Clone)]
pub struct RunSummary {
    pub out_dir: PathBuf,
    pub scans_total: usize,
    pub scans_used: usize,
    /// distinct scans (poses) among the used rows (fewer with several markers a scan)
    pub poses_used: usize,
    pub flagged: Vec<(String, crate::markers::ScanStatus)>,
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
    /// what the calibration fitted
    pub observations: Observations,
    /// the other observations on the same folds and pairs
    pub alternative: Option<calib::calibrate::Alternative>,
    /// the compliance family (identification.json `compliance`), when the robot's masses load a
    /// joint
    pub compliance: Option<crate::identification::ComplianceInfo>,
    /// the nested model families and the one chosen (identification.json `model_family`)
    pub model_family: Option<crate::identification::ModelFamily>,
    /// positions: each frame's transform
    pub frames: std::collections::BTreeMap<String, crate::identification::FrameInfo>,
    /// the groups left out whole, when the session has some that may disagree
    pub group_check: Option<crate::identification::GroupCheckInfo>,
    /// each stage's wall time, seconds, in order
    pub timings: Vec<(&'static str, f64)>,
}

/// The wall time of each stage of a run.
struct Timer {
    last: std::time::Instant,
    laps: Vec<(&'static str, f64)>,
}

impl Timer {
    fn start() -> Timer {
        Timer {
            last: std::time::Instant::now(),
            laps: Vec::new(),
        }
    }

    /// The time since the last lap, as stage `name`'s.
    fn lap(&mut self, name: &'static str) {
        let now = std::time::Instant::now();
        self.laps
            .push((name, now.duration_since(self.last).as_secs_f64()));
        self.last = now;
    }
}

pub use crate::markers::NO_SCAN_FILE;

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

/// `pipeline run`: the stages in the order of ARCHITECTURE.md's diagram. Progress and events go
/// to `progress`; what the run did comes back as its [`RunSummary`] (the CLI prints it with
/// [`print_summary`]).
///
/// ```
/// use pipeline::run::{run, RunOptions};
///
/// let out = tempfile::tempdir()?;
/// let summary = run(
///     &RunOptions {
///         session: concat!(env!("CARGO_MANIFEST_DIR"), "/../../data/raw/session1").into(),
///         out: Some(out.path().to_path_buf()),
///         jobs: 2,
///         force: false,
///     },
///     &pipeline::Silent,
/// )?;
/// let accuracy = summary.accuracy.expect("a calibration");
/// assert!(accuracy.improved && accuracy.calibrated_rms < accuracy.nominal_rms);
/// assert!(out.path().join("calibrated_robot.toml").is_file());
/// # Ok::<(), anyhow::Error>(())
/// ```
#[expect(
    clippy::too_many_lines,
    reason = "each stage is a function of its own, and what stays is the wiring between them, what each stage's output feeds, the staged outputs, the early stop on too few pairs, which reads best in one place."
)]
pub fn run(opts: &RunOptions, progress: &dyn crate::Progress) -> Result<RunSummary> {
    let mut timer = Timer::start();
    let session = Session::load(&opts.session)?;
    let (out_dir, _lock, mut cache) = open_output(opts, progress)?;
    timer.lap("session");

    // ---- stage 1: markers ----
    let MarkerStage {
        rows,
        fitted,
        theta_of,
    } = marker_stage(&session, opts, &mut cache, progress)?;
    timer.lap("markers");

    // ---- stage 2: distances ----
    let mut ds = distance_stage(&session, &rows, &theta_of)?;
    // the scans the calibration sees (the fixed validation set, if any, is kept out of it)
    let cal_scans: Vec<&UsableScan> = ds
        .usable
        .iter()
        .filter(|s| !ds.validation.contains(&s.scan))
        .collect();
    let fit_pairs = fit_pairs_of(&cal_scans, &ds.pairs);
    let positions = session.config.measurement.observations == Observations::Positions;
    // (positions fit every scan on its own: no scan is in every fitted pair)
    let fold_of = folds_of(
        &cal_scans,
        session.config.identification.folds,
        if positions { &[] } else { &fit_pairs },
        &scan_groups(&session, &cal_scans),
    );
    // every output goes to staging first and replaces the old ones all at once (commit.rs)
    let mut commit = crate::commit::Commit::begin(&out_dir)?;
    let failed_markers = cache.dir.join("failed-run-markers.parquet");
    let markers_bytes = markers_table(&rows, &ds.validation, &fold_of)?;
    commit.stage("markers.parquet", &markers_bytes)?;
    timer.lap("distances");

    let flagged: Vec<(String, crate::markers::ScanStatus)> = rows
        .iter()
        .filter(|r| !r.ok())
        .map(|r| (r.scan.clone(), r.status.clone()))
        .collect();

    let reference_rank = identifiable_rank(&session.robot);
    // what the data give: a distance a pair, or three coordinates a scan less six a frame
    let data_count = if positions {
        positions_count(&cal_scans)
    } else {
        ds.n_train
    };
    if data_count < reference_rank {
        cache.save()?;
        // the outputs stay those of the last complete run; this run's markers table is kept
        // aside so that the flagged scans can be looked at
        write_if_changed(&failed_markers, &markers_bytes)?;
        let (what, needed) = if positions {
            (
                format!("{data_count} usable coordinates (3 a scan, less 6 a frame)"),
                reference_rank.div_ceil(3) + 2,
            )
        } else {
            (
                format!("{} usable training pairs", ds.n_train),
                min_scans(reference_rank, &ds.pairing),
            )
        };
        bail!(
            "{}: only {what} from {} usable scans ({} of {} scans flagged, see {}){}; the robot has {reference_rank} identifiable parameters: add scans (at least {needed} usable in training) or lower measurement.validation",
            session.dir.display(),
            ds.usable.len() - ds.validation.len(),
            flagged.len(),
            rows.len(),
            failed_markers.display(),
            thin_frames(&cal_scans, if positions { 3 } else { 2 }),
        );
    }

    // ---- stage 3: identification ----
    let (stored, identification_ran) = cached_identification(
        &session,
        progress,
        &mut cache,
        &ds.pairing,
        &cal_scans,
        &fit_pairs,
        &ds.pairs,
    )?;
    timer.lap("identification");
    let mut stored = stored;
    let mut calibrated = apply_calibration(&session, &mut ds.pairs, &stored)?;
    let mut train_stats = set_errors(&ds.pairs, Set::Train).expect("training pairs");
    let mut validation_stats = set_errors(&ds.pairs, Set::Validation);
    if guard_validation(
        &session,
        &mut stored,
        &train_stats,
        validation_stats.as_ref(),
    ) {
        // the nominal stays: every calibrated column is the nominal's
        calibrated = apply_calibration(&session, &mut ds.pairs, &stored)?;
        train_stats = set_errors(&ds.pairs, Set::Train).expect("training pairs");
        validation_stats = set_errors(&ds.pairs, Set::Validation);
    }

    let mut ident = stored.json.clone();
    let poses = describe_run(
        &mut ident,
        &session,
        &ds,
        &cal_scans,
        (rows.len(), flagged.len()),
        (train_stats, validation_stats),
        &stored,
    );

    let calibrated_urdf = calibrated_urdf(&session, &calibrated, &mut ident)?;
    let outputs = stage_outputs(
        &mut commit,
        &session,
        &ds.pairs,
        &stored,
        &ident,
        calibrated_urdf,
    )?;

    timer.lap("outputs");

    // ---- stage 4: report ----
    let written = report_stage(&out_dir, &mut cache, commit, &markers_bytes, &outputs)?;
    let _ = std::fs::remove_file(&failed_markers);
    cache.save()?;
    timer.lap("report");

    Ok(RunSummary {
        out_dir,
        scans_total: rows.len(),
        scans_used: ds.usable.len(),
        poses_used: poses,
        flagged,
        fitted,
        train_pairs: ds.n_train,
        validation_pairs: ds.pairs.len() - ds.n_train,
        rank: stored.rank,
        parameters: stored.parameters,
        identification_ran,
        written,
        train: train_stats,
        validation: validation_stats,
        accuracy: stored.accuracy.clone(),
        anchor: ds.anchor,
        observations: session.config.measurement.observations,
        alternative: stored.json.alternative.clone(),
        compliance: stored.json.compliance.clone(),
        model_family: stored.json.model_family.clone(),
        frames: stored.json.frames.clone(),
        group_check: stored.json.group_check.clone(),
        timings: timer.laps,
    })
}

/// The guard on the validation scans (issue 44): a calibrated model whose distance RMS on the
/// validation pairs is more than [`calib::calibrate::DEFECT_RATIO`] times its RMS on the
/// training pairs has broken. The accuracy is marked a defect and the nominal stays. Returns
/// whether it fired.
fn guard_validation(
    session: &Session,
    stored: &mut StoredIdentification,
    train: &(ErrorStats, ErrorStats),
    validation: Option<&(ErrorStats, ErrorStats)>,
) -> bool {
    let Some((_, v)) = validation else {
        return false;
    };
    if !stored.accuracy.as_ref().is_some_and(|a| a.improved) {
        return false;
    }
    // (an RMS below a millionth of the robot's size is round-off, not an error)
    let bar = train
        .1
        .rms
        .max(1e-6 * calib::model::characteristic_length(&session.robot));
    if v.rms.is_nan() || v.rms <= calib::calibrate::DEFECT_RATIO * bar {
        return false;
    }
    let why = format!(
        "the calibrated model's distance RMS on the validation scans, {:.4} mm, is {:.0}× its RMS on the training pairs ({:.4} mm)",
        v.rms,
        v.rms / bar,
        train.1.rms
    );
    for a in [stored.accuracy.as_mut(), stored.json.accuracy.as_mut()]
        .into_iter()
        .flatten()
    {
        a.status = calib::calibrate::Status::Defect;
        a.defect = Some(why.clone());
        a.improved = false;
    }
    stored.json.improved = Some(false);
    if let Some(f) = &mut stored.json.model_family {
        f.chosen = calib::Family::Nominal;
    }
    stored.calibrated_toml = session.robot.to_toml_string();
    true
}

/// identification.json's sections that come from this run's data rather than the cached
/// identification: the set statistics, the scan counts, the pairing, the observability of the
/// scans used and the accuracy the noise model predicts. Returns the distinct poses used.
fn describe_run(
    ident: &mut Identification,
    session: &Session,
    ds: &DistanceStage,
    cal_scans: &[&UsableScan],
    (rows, flagged): (usize, usize),
    (train_stats, validation_stats): ((ErrorStats, ErrorStats), Option<(ErrorStats, ErrorStats)>),
    stored: &StoredIdentification,
) -> usize {
    let set_stats = |(before, after): (ErrorStats, ErrorStats), pairs: usize| SetStats {
        pairs,
        before,
        after,
    };
    ident.robot_id = Some(
        session
            .config
            .robot_id
            .clone()
            .unwrap_or_else(|| session.robot.name.clone()),
    );
    ident.date = session.config.date.map(|d| d.to_string());
    ident.training = Some(set_stats(train_stats, ds.n_train));
    ident.validation = validation_stats.map(|v| set_stats(v, ds.pairs.len() - ds.n_train));
    let poses = ds
        .usable
        .iter()
        .map(|s| s.scan.as_str())
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    ident.scans = Some(ScanCounts {
        total: rows,
        used: ds.usable.len(),
        flagged,
        poses: Some(poses),
    });
    ident.pairing = Some(pairing_info(
        session,
        ds.pairs.len(),
        &ds.notes,
        &ds.anchor,
        &ds.usable,
        &ds.validation,
    ));
    // observability of the scans used (docs/planning.md), and the accuracy the noise model
    // estimated from the residuals predicts (the planning model's own prediction needs the
    // noise the user types, which real sessions do not know: issue 9)
    ident.observability = observability(&session.robot, &ds.pairing, cal_scans, &ds.pairs);
    ident.prediction = Some(prediction_info(session, stored, ident));
    poses
}

/// markers.parquet's bytes: each row with its set (`train` or `validation`) and its fold.
fn markers_table(
    rows: &[crate::markers::MarkerRow],
    validation: &std::collections::BTreeSet<String>,
    fold_of: &std::collections::BTreeMap<&str, i64>,
) -> Result<Vec<u8>> {
    let set_of = |s: &str| -> Option<&'static str> {
        Some(if validation.contains(s) {
            "validation"
        } else {
            "train"
        })
    };
    let mut markers_df = tables::markers_frame(rows, set_of, |s| fold_of.get(s).copied())?;
    tables::parquet_bytes(&mut markers_df)
}

/// The output folder (created), the run lock on it, and its cache, after completing a run killed
/// in its last renames and removing the temporary files of killed runs.
fn open_output(
    opts: &RunOptions,
    progress: &dyn crate::Progress,
) -> Result<(PathBuf, RunLock, Cache)> {
    let out_dir = opts
        .out
        .clone()
        .unwrap_or_else(|| default_out_dir(&opts.session));
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("{}: cannot create the output folder", out_dir.display()))?;
    let lock = RunLock::acquire(&out_dir.join(".pipeline"), progress)?;
    // opened under the lock: a run that held it may have just written the manifest
    // a run killed in its last renames is completed before anything is read
    crate::commit::recover(&out_dir)?;
    let cache = Cache::open(&out_dir, opts.force);
    for dir in [
        out_dir.clone(),
        cache.dir.clone(),
        cache.dir.join("markers"),
        cache.dir.join("identification"),
    ] {
        crate::cache::remove_stale_temps(&dir);
    }
    Ok((out_dir, lock, cache))
}

/// Stage 3 through its cache: the stored identification of these scans, pairs and options, or a
/// new one (and whether it ran).
fn cached_identification(
    session: &Session,
    progress: &dyn crate::Progress,
    cache: &mut Cache,
    pairing: &Pairing,
    cal_scans: &[&UsableScan],
    fit_pairs: &[(usize, usize)],
    pairs: &[DistanceRow],
) -> Result<(StoredIdentification, bool)> {
    let ident_opts = IdentifyOptions {
        max_iterations: session.config.identification.max_iterations,
        huber: session.config.identification.huber,
        ..IdentifyOptions::default()
    };
    let cal_opts = calib::CalibrateOptions {
        identify: ident_opts,
        observations: session.config.measurement.observations,
        folds: session.config.identification.folds,
        positioning_prior: positioning_prior(
            &session.robot,
            session.config.measurement.joint_repeatability_deg,
        ),
        gravity: session.gravity.clone(),
        jackknife_groups: session.config.identification.jackknife_groups,
        groups: scan_groups(session, cal_scans),
        // pairs.csv: the placements its pairs join are what may be compared
        comparable: match pairing {
            Pairing::Explicit(_) => calib::Comparable::joined_by(cal_scans.len(), fit_pairs),
            _ => calib::Comparable::same_frame(),
        },
        ..calib::CalibrateOptions::default()
    };
    let ident_key = identification_key(session, &cal_opts, pairing, cal_scans, pairs);
    Ok(
        match cache.get::<StoredIdentification>("identification", &ident_key) {
            Some(s) => (s, false),
            None => {
                let s = identify_stage(session, cal_scans, fit_pairs, pairs, &cal_opts, progress)?;
                cache.put("identification", &ident_key, &s)?;
                (s, true)
            }
        },
    )
}

/// identification.json's `pairing`: the rule, what the explicit pairs could not use, the anchors.
fn pairing_info(
    session: &Session,
    pairs: usize,
    notes: &crate::distances::PairNotes,
    anchor: &Option<String>,
    usable: &[UsableScan],
    validation: &std::collections::BTreeSet<String>,
) -> PairingInfo {
    let marker_names = session.robot.marker_names();
    PairingInfo {
        rule: session.config.measurement.pairs.clone(),
        pairs: Some(pairs),
        groups: notes
            .groups
            .iter()
            .map(|g| PairGroupInfo {
                frame: g.frame.clone(),
                marker: marker_names[g.marker].clone(),
                set: g.set.name().to_string(),
                scans: g.scans,
                pairs: g.pairs,
                formed: g.formed.name().to_string(),
                partners: match g.formed {
                    Formed::RandomGraph { partners } => Some(partners),
                    _ => None,
                },
            })
            .collect(),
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
    }
}

/// identification.json's `prediction`: what the noise model estimated from the residuals
/// predicts for left-out pairs.
fn prediction_info(
    session: &Session,
    stored: &StoredIdentification,
    ident: &Identification,
) -> PredictionInfo {
    PredictionInfo {
        validation_rms: stored.accuracy.as_ref().map(|a| a.predicted_rms),
        source: "noise model estimated from the residuals (cross-validated pairs)".into(),
        marker_sigma: ident.noise.as_ref().map(|n| n.measurement_sigma),
        joint_repeatability_deg: session.config.measurement.joint_repeatability_deg,
    }
}

/// Stage 3's output files, staged: distances.parquet, calibrated_robot.toml,
/// identification.json and, for a URDF robot, calibrated_robot.urdf.
fn stage_outputs(
    commit: &mut crate::commit::Commit,
    session: &Session,
    pairs: &[DistanceRow],
    stored: &StoredIdentification,
    ident: &Identification,
    calibrated_urdf: Option<String>,
) -> Result<Vec<(&'static str, Vec<u8>)>> {
    let mut distances_df = tables::distances_frame(pairs, &session.robot.marker_names())?;
    let mut outputs: Vec<(&'static str, Vec<u8>)> = vec![
        (
            "distances.parquet",
            tables::parquet_bytes(&mut distances_df)?,
        ),
        (
            "calibrated_robot.toml",
            stored.calibrated_toml.clone().into_bytes(),
        ),
        ("identification.json", identification_bytes(ident)?),
    ];
    if let Some(text) = calibrated_urdf {
        outputs.push(("calibrated_robot.urdf", text.into_bytes()));
    }
    for (name, bytes) in &outputs {
        commit.stage(name, bytes)?;
    }
    Ok(outputs)
}

/// The rank a rich set of random pairs reaches: what the data must be able to pin down.
fn identifiable_rank(robot: &Robot) -> usize {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let pairs = calib::pairs::generate(robot, Method::Random, 8 * robot.dof() + 20, &mut rng);
    calib::analyze(robot, &pairs).rank
}

/// Each pair's noise-model σ and left-out residual (pairs scored in cross-validation) from
/// the stored identification, and its distance in the calibrated robot; returns that robot.
fn apply_calibration(
    session: &Session,
    pairs: &mut [DistanceRow],
    stored: &StoredIdentification,
) -> Result<Robot> {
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
    let compliance = calib::robot::compliance_from_toml(&stored.calibrated_toml, &calibrated)
        .context("calibrated robot's compliance (cache)")?;
    let theta = |t: &[f64]| calibrated_theta(session, &compliance, t);
    for p in pairs.iter_mut() {
        p.calibrated = (calibrated.marker_at(&theta(&p.theta_b), p.marker)
            - calibrated.marker_at(&theta(&p.theta_a), p.marker))
        .norm();
    }
    Ok(calibrated)
}

/// The joint values the calibrated geometry is evaluated at: `theta` deflected by the
/// calibrated compliances under the session's gravity torques (`theta` itself without them).
pub(crate) fn calibrated_theta(
    session: &Session,
    compliance: &[(usize, f64)],
    theta: &[f64],
) -> Vec<f64> {
    match &session.gravity {
        Some(g) if !compliance.is_empty() => {
            let (joints, c): (Vec<usize>, Vec<f64>) = compliance.iter().copied().unzip();
            g.deflected(&session.robot, theta, &joints, &c)
        }
        _ => theta.to_vec(),
    }
}

/// The distance errors of a set's pairs before and after calibration (None without pairs).
fn set_errors(pairs: &[DistanceRow], set: Set) -> Option<(ErrorStats, ErrorStats)> {
    let stats =
        |f: fn(&DistanceRow) -> f64| ErrorStats::of(pairs.iter().filter(|p| p.set == set).map(f));
    let before = |p: &DistanceRow| p.measured - p.nominal;
    let after = |p: &DistanceRow| p.measured - p.calibrated;
    stats(before).zip(stats(after))
}

/// The observability indices of the calibration's scans under the run's pairing (None for
/// explicit pairs, which the planner does not form).
fn observability(
    robot: &Robot,
    pairing: &Pairing,
    cal_scans: &[&UsableScan],
    pairs: &[DistanceRow],
) -> Option<Observability> {
    let train_cfg: Vec<Vec<f64>> = cal_scans.iter().map(|s| s.theta.clone()).collect();
    let i = match (pairing.planning(train_cfg.len()), pairing) {
        (Some(pp), _) => calib::planning::indices(robot, &train_cfg, pp),
        // the random graph: the training pairs themselves
        (None, Pairing::Auto { .. } | Pairing::Random { .. }) => {
            let train: Vec<calib::Pair> = pairs
                .iter()
                .filter(|p| p.set == Set::Train)
                .map(|p| calib::Pair {
                    a: p.theta_a.clone(),
                    b: p.theta_b.clone(),
                })
                .collect();
            calib::planning::indices_of(robot, &train)
        }
        (None, _) => return None,
    };
    Some(Observability {
        o1: i.o1,
        o3: i.o3,
        o4: i.o4,
        o5: i.o5,
        rank: i.rank,
        pairs: i.pairs,
    })
}

/// A URDF robot: the input URDF with the calibrated joint origins and axes (and the chain's
/// marker before and after in identification.json); None for a robot.toml robot.
fn calibrated_urdf(
    session: &Session,
    calibrated: &Robot,
    ident: &mut crate::identification::Identification,
) -> Result<Option<String>> {
    let Some((text, chain)) = &session.urdf else {
        return Ok(None);
    };
    let w = calib::urdf::calibrated_urdf(text, chain, calibrated).map_err(|e| {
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
        file: Some(
            std::path::absolute(session.dir.join(&session.config.robot))
                .unwrap_or_else(|_| session.dir.join(&session.config.robot))
                .display()
                .to_string(),
        ),
    });
    Ok(Some(w.text))
}

/// The frames with fewer than `least` usable scans, for the message that stops a run with too
/// little data (` (frames with too few usable scans: A 1, B 1)`, or nothing).
fn thin_frames(cal_scans: &[&UsableScan], least: usize) -> String {
    let mut count: std::collections::BTreeMap<&str, usize> = Default::default();
    for s in cal_scans {
        *count.entry(s.frame.as_str()).or_default() += 1;
    }
    let thin: Vec<String> = count
        .iter()
        .filter(|(_, &n)| n < least)
        .map(|(f, n)| format!("{f} {n}"))
        .collect();
    if thin.is_empty() {
        String::new()
    } else {
        format!(
            " (frames with fewer than {least} usable scans: {})",
            thin.join(", ")
        )
    }
}

/// Positions: three coordinates a scan less six for each frame's transform.
fn positions_count(cal_scans: &[&UsableScan]) -> usize {
    let frames: std::collections::BTreeSet<&str> =
        cal_scans.iter().map(|s| s.frame.as_str()).collect();
    (3 * cal_scans.len()).saturating_sub(6 * frames.len())
}

fn min_scans(pairs_needed: usize, pairing: &Pairing) -> usize {
    // the pairs n scans give under the rule
    let formed = |n: usize| match pairing {
        // (far below the size where auto forms a graph)
        Pairing::All | Pairing::Auto { .. } => n * (n - 1) / 2,
        Pairing::Random { partners } if 2 * partners.div_ceil(2) + 1 < n => {
            n * partners.div_ceil(2)
        }
        Pairing::Random { .. } => n * (n - 1) / 2,
        _ => n - 1,
    };
    (2..).find(|&n| formed(n) >= pairs_needed).unwrap_or(2)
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

/// The headline: the cross-validated accuracy, or that the nominal was kept.
fn print_accuracy(
    out: &mut dyn Write,
    a: &calib::Accuracy,
    groups: Option<&crate::identification::GroupCheckInfo>,
) -> std::io::Result<()> {
    let f = |x: f64| format!("{x:.4}");
    if let Some(why) = &a.defect {
        writeln!(out,
            "DEFECT: the cross-validation contradicts itself: {why}; no model was chosen on it and calibrated_robot.toml is the nominal robot (nominal {} mm, calibrated {} mm cross-validated RMS, {} pairs, {} folds)",
            f(a.nominal_rms),
            f(a.calibrated_rms),
            a.pairs,
            a.folds
        )?;
    } else if a.improved {
        writeln!(out,
            "calibrated: cross-validated distance RMS {} mm (nominal {} mm, {}× better; predicted {} mm) on {} pairs of left-out scans, {} folds",
            f(a.calibrated_rms),
            f(a.nominal_rms),
            format_args!("{:.1}", a.nominal_rms / a.calibrated_rms),
            f(a.predicted_rms),
            a.pairs,
            a.folds
        )?;
    } else if let Some(g) = groups.filter(|g| !g.holds) {
        writeln!(out,
            "NOT IMPROVED: the {} model beat the nominal on left-out scans ({} mm against {} mm), but not with {}: the session's parts disagree{}; calibrated_robot.toml is the nominal robot",
            g.family.name(),
            f(g.family_scan_rms),
            f(a.nominal_rms),
            g.left_out_whole(f),
            g.disagreeing()
        )?;
    } else {
        writeln!(out,
            "NOT IMPROVED: on left-out scans no calibrated model beat the nominal (nominal {} mm, best calibrated {} mm cross-validated RMS, {} pairs, {} folds); calibrated_robot.toml is the nominal robot. More scans spread over every joint's range would help (see report.html).",
            f(a.nominal_rms),
            f(a.calibrated_rms),
            a.pairs,
            a.folds
        )?;
    }
    if let Some(g) = groups.filter(|g| g.holds && a.improved && g.pairs > 0) {
        writeln!(
            out,
            "  with {}{}",
            g.left_out_whole(f),
            if g.kind == calib::calibrate::GroupKind::Sweeps {
                ": poses unlike these sweeps may see errors up to this"
            } else {
                ""
            }
        )?;
    }
    if a.unscored_folds > 0 {
        writeln!(out,
            "  {} of {} folds scored nothing: their left-out scans have no comparable pair (one frame, marker and placement) or nothing could be fitted without them",
            a.unscored_folds,
            a.folds + a.unscored_folds
        )?;
    }
    Ok(())
}

/// Which observations were fitted, the frames of positions, and which the data favour.
fn print_observations(out: &mut dyn Write, s: &RunSummary) -> std::io::Result<()> {
    let f = |x: f64| format!("{x:.4}");
    for (name, fr) in &s.frames {
        let t = [fr.matrix[0][3], fr.matrix[1][3], fr.matrix[2][3]];
        writeln!(out,
            "frame {name}: the robot's base at [{}, {}, {}] mm (σ {}, {}, {} mm; rotation σ {:.5}° ) in the frame's coordinates, {} scans",
            f(t[0]),
            f(t[1]),
            f(t[2]),
            f(fr.sigma_translation_mm[0]),
            f(fr.sigma_translation_mm[1]),
            f(fr.sigma_translation_mm[2]),
            fr.sigma_rotation_deg.iter().fold(0.0f64, |a, &b| a.max(b)),
            fr.scans
        )?;
    }
    if let Some(alt) = &s.alternative {
        let verdict = match alt.favoured {
            Some(o) if o == s.observations => format!("the data favour {} (this run's)", o.name()),
            Some(o) => format!(
                "the data favour {}: set [measurement] observations = \"{}\"",
                o.name(),
                o.name()
            ),
            None => "no clear difference".to_string(),
        };
        let alone = if s.compliance.is_some() {
            " (geometry alone)"
        } else {
            ""
        };
        writeln!(
            out,
            "observations{alone}: {} {} mm, {} {} mm cross-validated on the same pairs: {verdict}",
            s.observations.name(),
            f(alt.chosen_rms),
            alt.observations.name(),
            f(alt.cv_rms),
        )?;
    }
    if let Some(m) = &s.model_family {
        let families: Vec<String> = m
            .families
            .iter()
            .map(|m| {
                format!(
                    "{} {}",
                    m.family.name(),
                    m.cv_rms.map_or("not fitted".into(), |x| f(x) + " mm")
                )
            })
            .collect();
        let loads = s.compliance.as_ref().map_or(String::new(), |c| {
            format!(
                "; joint compliance under gravity on {} joints, {:.1} kg{}",
                c.joints.len(),
                c.mass_kg,
                if c.made_up_masses {
                    " made up along the links"
                } else {
                    ""
                }
            )
        });
        writeln!(
            out,
            "model family: {} (cross-validated: {}{loads})",
            m.chosen.name(),
            families.join(", "),
        )?;
    }
    Ok(())
}

/// The distance errors of the training and the fixed validation set, nominal → calibrated.
fn print_set_errors(out: &mut dyn Write, s: &RunSummary) -> std::io::Result<()> {
    let f = |x: f64| format!("{x:.4}");
    writeln!(
        out,
        "training distance RMS: {} mm → {} mm (max {} → {})",
        f(s.train.0.rms),
        f(s.train.1.rms),
        f(s.train.0.max),
        f(s.train.1.max)
    )?;
    match &s.validation {
        Some((b, a)) => writeln!(
            out,
            "validation distance RMS: {} mm → {} mm (max {} → {})",
            f(b.rms),
            f(a.rms),
            f(b.max),
            f(a.max)
        )?,
        None => writeln!(
            out,
            "fixed validation set: off (accuracy is cross-validated)"
        )?,
    }
    Ok(())
}

/// The run's summary, as `pipeline run` prints it; with `verbose`, each stage's time too.
pub fn print_summary(out: &mut dyn Write, s: &RunSummary, verbose: bool) -> std::io::Result<()> {
    writeln!(out, "output: {}", s.out_dir.display())?;
    if verbose {
        let laps: Vec<String> = s
            .timings
            .iter()
            .map(|(name, t)| format!("{name} {t:.2} s"))
            .collect();
        let total: f64 = s.timings.iter().map(|(_, t)| t).sum();
        writeln!(out, "time: {} (total {total:.2} s)", laps.join(", "))?;
    }
    let fitted = match s.fitted.len() {
        0 => "0".to_string(),
        n if n <= 5 => format!("{n} ({})", s.fitted.join(", ")),
        n => n.to_string(),
    };
    if let Some(a) = &s.accuracy {
        print_accuracy(out, a, s.group_check.as_ref())?;
    }
    print_observations(out, s)?;
    let poses = if s.poses_used != s.scans_used {
        format!(" [{} poses, several markers each]", s.poses_used)
    } else {
        String::new()
    };
    writeln!(
        out,
        "scans: {} used of {} ({} flagged){poses}; markers fitted this run: {fitted}",
        s.scans_used,
        s.scans_total,
        s.flagged.len()
    )?;
    for (scan, why) in &s.flagged {
        writeln!(out, "  flagged {scan}: {why}")?;
    }
    writeln!(
        out,
        "pairs: {} training, {} validation{}",
        s.train_pairs,
        s.validation_pairs,
        match &s.anchor {
            Some(a) => format!(" (from-first, anchor {a})"),
            None => String::new(),
        }
    )?;
    writeln!(
        out,
        "identifiable rank: {} of {} parameters{}",
        s.rank,
        s.parameters,
        if s.identification_ran {
            ""
        } else {
            " (cached)"
        }
    )?;
    print_set_errors(out, s)?;

    if s.written.is_empty() {
        writeln!(out, "nothing changed: no output rewritten")?;
    } else {
        writeln!(out, "wrote: {}", s.written.join(", "))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    /// A new file of the report must join the report's key.
    #[test]
    fn report_key_covers_every_report_source_file() {
        let seen = crate::cache::tests::assert_every_source_listed(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src/report"),
            super::REPORT_SOURCES,
            &[],
        );
        // the list also holds identification.rs
        assert_eq!(seen, super::REPORT_SOURCES.len() - 1);
    }
}
