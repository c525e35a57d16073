//! `pipeline watch`: a session folder judged as it fills. Scans, joints rows and centres rows are
//! taken once every file of the folder has kept its size and modification time for the settle
//! time (a file still being copied is never read); then the same incremental, cached run as
//! `pipeline run` fits what is new, and one line per new or changed scan says ok or why not, with
//! the centre's σ. After each update: the cross-validated and predicted RMS so far, and the next
//! configuration to scan (`calib::planning::next_configuration`: the candidate that adds the most
//! information to the scans taken) or "enough" once the predicted RMS meets the target. The lines
//! go to stdout and, with timestamps, to `OUT/watch.log`.
//!
//! The folder is polled (every `poll`): that works the same on local disks and network folders,
//! and the settle rule needs each file's size and time anyway. A run that saw a file change while
//! it ran reports nothing and runs again once the folder has settled; its outputs are replaced by
//! the next run's. Ctrl-C or a kill between or during runs leaves complete outputs (the run's
//! atomic commit), and the last update's outputs are those of `pipeline run` on the same folder.
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context, Result};

use crate::run::{self, RunOptions};
use crate::session::Session;

pub struct WatchArgs {
    pub session: PathBuf,
    pub out: Option<PathBuf>,
    /// mm: "enough" once the predicted RMS is at most this
    pub target_rms: Option<f64>,
    /// how long every file must keep its size and time before the folder is read
    pub settle: Duration,
    /// how often the folder is looked at
    pub poll: Duration,
    pub jobs: usize,
    /// candidate configurations the next one is chosen from
    pub candidates: usize,
}

/// Size and modification time of every file under the session folder (hidden entries and the
/// output folder left out).
type Snapshot = BTreeMap<PathBuf, (u64, SystemTime)>;

fn snapshot(dir: &Path, skip: &Path, out: &mut Snapshot) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let path = e.path();
        if e.file_name().to_string_lossy().starts_with('.') || path == skip {
            continue;
        }
        let Ok(meta) = e.metadata() else { continue };
        if meta.is_dir() {
            snapshot(&path, skip, out);
        } else {
            let mtime = meta.modified().unwrap_or(SystemTime::UNIX_EPOCH);
            out.insert(path, (meta.len(), mtime));
        }
    }
}

struct Log<'a> {
    file: std::fs::File,
    start: Instant,
    /// where the lines are shown (the CLI: stdout)
    shown: &'a mut dyn Write,
}

impl Log<'_> {
    /// One line shown and, with the date and time, in watch.log. Fails only when showing it
    /// does (`pipeline watch | head`: the watch is over).
    fn line(&mut self, text: &str) -> std::io::Result<()> {
        let now = chrono_like_now();
        let _ = writeln!(
            self.file,
            "{now} (+{:.1} s) {text}",
            self.start.elapsed().as_secs_f64()
        );
        let _ = self.file.flush();
        writeln!(self.shown, "{text}")
    }
}

/// `YYYY-MM-DDTHH:MM:SSZ` of the system clock (UTC), without a date crate.
fn chrono_like_now() -> String {
    let secs = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = (secs / 86_400, secs % 86_400);
    let (y, m, d) = crate::civil::civil_from_days(days as i64);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// What was said of each markers row (scan, marker, source): its status and σ, to say it again
/// only when it changes.
type Said = BTreeMap<(String, String, String), String>;

/// `pipeline watch`, until interrupted (or until `shown` fails: a closed pipe); each line it
/// says goes to `shown` and to watch.log.
pub fn watch(args: &WatchArgs, shown: &mut dyn Write) -> Result<()> {
    let out_dir = args
        .out
        .clone()
        .unwrap_or_else(|| run::default_out_dir(&args.session));
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("{}: cannot create the output folder", out_dir.display()))?;
    let skip = out_dir.canonicalize().unwrap_or_else(|_| out_dir.clone());
    let session_dir = args
        .session
        .canonicalize()
        .with_context(|| format!("{}: not a session folder", args.session.display()))?;
    let log_path = out_dir.join("watch.log");
    let mut log = Log {
        file: std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .with_context(|| format!("{}: cannot write", log_path.display()))?,
        start: Instant::now(),
        shown,
    };
    log.line(&format!(
        "watching {} (a file is taken when it has not changed for {:.1} s; Ctrl-C to stop)",
        args.session.display(),
        args.settle.as_secs_f64()
    ))?;
    let mut said: Said = BTreeMap::new();
    let mut last = Snapshot::new();
    let mut last_change = Instant::now();
    let mut dirty = true;
    let mut last_problem = String::new();
    loop {
        let mut now = Snapshot::new();
        snapshot(&session_dir, &skip, &mut now);
        if now != last {
            last = now;
            last_change = Instant::now();
            dirty = true;
        } else if dirty && last_change.elapsed() >= args.settle {
            let outcome = update(args, &out_dir, &mut said, &mut log);
            // a file that changed while the run read the folder: run again once it settles
            let mut after = Snapshot::new();
            snapshot(&session_dir, &skip, &mut after);
            if after == last {
                dirty = false;
                if let Err(e) = outcome {
                    let problem = format!("{e:#}");
                    if problem != last_problem {
                        log.line(&format!("waiting: {problem}"))?;
                        last_problem = problem;
                    }
                } else {
                    last_problem.clear();
                }
            }
        }
        std::thread::sleep(args.poll);
    }
}

/// Says each scan's new verdict (once: `said` keeps what was said) from this run's markers table
/// (the outputs' when the run completed, else the one it kept aside); returns the joints rows
/// still waiting for their scans, and the scans used, in order.
fn report_scans(
    result: &Result<run::RunSummary>,
    out_dir: &Path,
    started: SystemTime,
    said: &mut Said,
    log: &mut Log<'_>,
) -> Result<(usize, Vec<String>)> {
    // this run's markers table: the outputs' when it completed, else the one it kept aside
    let table = match result {
        Ok(_) => Some(out_dir.join("markers.parquet")),
        Err(_) => {
            let aside = out_dir.join(".pipeline/failed-run-markers.parquet");
            let fresh = std::fs::metadata(&aside)
                .and_then(|m| m.modified())
                .is_ok_and(|t| t >= started);
            fresh.then_some(aside)
        }
    };
    // (a joints row whose scan has not come yet is not news: it is counted, not listed)
    let mut waiting = 0;
    let mut taken_scans: Vec<String> = Vec::new();
    if let Some(path) = table.filter(|p| p.is_file()) {
        for m in crate::report::input::read_markers(&path)? {
            if m.is_ok() && !taken_scans.contains(&m.scan) {
                taken_scans.push(m.scan.clone());
            }
            if crate::markers::ScanStatus::text_waits_for_scan(&m.status) {
                waiting += 1;
                continue;
            }
            let marker = m
                .marker
                .clone()
                .unwrap_or_else(|| calib::robot::TOOL_MARKER.into());
            let key = (
                m.scan.clone(),
                marker.clone(),
                m.source.clone().unwrap_or_default(),
            );
            let what = if m.is_ok() {
                format!(
                    "ok{}",
                    m.sigma
                        .map_or(String::new(), |s| format!(" (centre σ {s:.4} mm)"))
                )
            } else {
                format!("flagged: {}", m.status)
            };
            if said.get(&key) != Some(&what) {
                let marker = if marker == calib::robot::TOOL_MARKER {
                    String::new()
                } else {
                    format!(" [{marker}]")
                };
                log.line(&format!("{}{marker}: {what}", m.scan))?;
                said.insert(key, what);
            }
        }
    }
    Ok((waiting, taken_scans))
}

/// One run on the settled folder and what it says.
fn update(args: &WatchArgs, out_dir: &Path, said: &mut Said, log: &mut Log<'_>) -> Result<()> {
    let started = SystemTime::now();
    let result = run::run(
        &RunOptions {
            session: args.session.clone(),
            out: Some(out_dir.to_path_buf()),
            jobs: args.jobs,
            force: false,
        },
        &crate::Silent,
    );
    let (waiting, taken_scans) = report_scans(&result, out_dir, started, said, log)?;
    let session = Session::load(&args.session)?;
    // the configurations of the scans used, in scan order
    let taken: Vec<Vec<f64>> = taken_scans
        .iter()
        .filter_map(|s| session.joints.get(s)?.first()?.theta.clone().ok())
        .collect();
    let rows_waiting = if waiting > 0 {
        format!(" ({waiting} joints rows wait for their scans)")
    } else {
        String::new()
    };
    let summary = match result {
        Ok(s) => s,
        Err(e) => {
            log.line(&format!(
                "{} scans usable{rows_waiting}: not enough yet ({e:#}); next: {}",
                taken.len(),
                next_configuration(&session, &taken, args)?
            ))?;
            return Ok(());
        }
    };
    let accuracy = summary.accuracy.as_ref();
    let predicted = accuracy.map(|a| a.predicted_rms);
    let mut line = format!("{} scans used{rows_waiting}", summary.poses_used);
    if let Some(a) = accuracy {
        line.push_str(&format!(
            "; cross-validated RMS {:.4} mm (nominal {:.4} mm), predicted {:.4} mm{}",
            a.calibrated_rms,
            a.nominal_rms,
            a.predicted_rms,
            if a.improved {
                ""
            } else {
                ", not improved: the nominal is kept"
            }
        ));
    }
    let enough = matches!((predicted, args.target_rms), (Some(p), Some(t)) if p <= t);
    if enough {
        line.push_str(&format!(
            "; enough: predicted RMS ≤ target {:.4} mm",
            args.target_rms.unwrap_or(f64::NAN)
        ));
    } else {
        line.push_str(&format!(
            "; next: {}",
            next_configuration(&session, &taken, args)?
        ));
    }
    log.line(&line)?;
    Ok(())
}

/// The next configuration in the session's joint units, as `name=value` pairs.
fn next_configuration(session: &Session, taken: &[Vec<f64>], args: &WatchArgs) -> Result<String> {
    // the run's rule (explicit pairs: plan for all pairs)
    let m = &session.config.measurement;
    let pairing = crate::distances::Pairing::from_config(&m.pairs, m.partners, &session.dir)?
        .planning(taken.len() + 1)
        .unwrap_or(calib::planning::Pairing::All);
    let opts = calib::planning::PlanOptions {
        candidates: args.candidates,
        pairing,
        seed: taken.len() as u64 + 1,
        // a session with masses: loaded poses inform its compliance family too
        gravity: session.gravity.clone(),
        ..Default::default()
    };
    let next = calib::planning::next_configuration(&session.robot, taken, &opts)
        .map_err(|e| anyhow::anyhow!("next configuration: {e}"))?;
    let units = &session.joint_units;
    Ok(session
        .robot
        .joints
        .iter()
        .zip(&next)
        .map(|(j, v)| format!("{}={:.3}", j.name, v / units.to_internal(j)))
        .collect::<Vec<_>>()
        .join(" ")
        + &format!(" ({})", units.angle.name()))
}
