//! `pipeline fleet ROOT --out DIR`: every session under ROOT run through its cache, then the
//! fleet's tables (SESSION_FORMAT.md, "Robot identity and several sessions") and fleet.html.
//!
//! Three steps, each a function, so that another engine (robot_calib's Dask job) can run the
//! middle one on its workers and still write the same bytes: [`list`] finds the sessions (an
//! [`Entry`] each: its robot, its day, where its parameters go); [`run_entry`] runs one session
//! into `DIR/runs/<session>` and writes its partition of the parameters table; [`finish`]
//! writes sessions.parquet, changes.parquet (`compare` between each robot's consecutive
//! sessions) and fleet.html from the rows, and removes partitions no session owns any more. A
//! session that cannot be read or fails is a row with its status, never a failed fleet.
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::identification::Identification;

mod changes;
mod find;
mod html;
mod series;
mod tables;

pub use changes::ChangeRow;
pub use series::{combination_series, CombinationSeries};

#[derive(clap::Args, Debug, Clone)]
pub struct FleetArgs {
    /// the folder that holds the sessions (each a folder with session.toml, at any depth)
    pub root: PathBuf,
    /// where the runs, the tables and fleet.html go
    #[arg(long)]
    pub out: PathBuf,
    /// sessions run at once (each fits its markers on one thread)
    #[arg(long, short = 'j', default_value_t = default_jobs())]
    pub jobs: usize,
    /// ignore every session's cache and redo its stages
    #[arg(long)]
    pub force: bool,
}

fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, std::num::NonZero::get)
}

/// What became of a session (sessions.parquet `status`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// calibrated
    Ok,
    /// calibrated, but another session (named in `message`) has the same robot_id and date; its
    /// parameters are the next `part-<k>.parquet` of that partition
    Duplicate,
    /// the session folder does not load (session.toml, robot.toml, joints.csv: `message` says)
    Invalid,
    /// the run failed (`message` says why)
    Failed,
    /// the entry under ROOT cannot be read (a broken link, a folder that cannot be listed)
    Unreadable,
}

impl Status {
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Duplicate => "duplicate",
            Status::Invalid => "invalid",
            Status::Failed => "failed",
            Status::Unreadable => "unreadable",
        }
    }

    /// Calibrated (its outputs and parameters exist).
    pub fn calibrated(self) -> bool {
        matches!(self, Status::Ok | Status::Duplicate)
    }
}

/// One session (or unreadable entry) found under ROOT.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    /// the folder relative to ROOT, `/`-separated (sessions.parquet `session`)
    pub session: String,
    /// session.toml `robot_id` (default: the robot's name), when it can be read
    pub robot_id: Option<String>,
    /// session.toml `date` (YYYY-MM-DD), when given
    pub date: Option<String>,
    /// the run's output folder relative to DIR (`runs/<session>`); `None`: nothing to run
    pub out: Option<String>,
    /// its partition of the parameters table relative to DIR
    pub part: Option<String>,
    /// what is known before the run
    pub status: Status,
    pub message: Option<String>,
}

/// The sessions under ROOT and where their outputs go: what [`run_entry`] and [`finish`] take
/// (as JSON on the way to another engine's workers).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Listing {
    pub root: PathBuf,
    pub out: PathBuf,
    pub entries: Vec<Entry>,
}

/// One row of sessions.parquet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionRow {
    pub session: String,
    pub robot_id: Option<String>,
    pub date: Option<String>,
    pub status: Status,
    pub message: Option<String>,
    pub nominal_rms: Option<f64>,
    pub calibrated_rms: Option<f64>,
    pub predicted_rms: Option<f64>,
    pub folds: Option<u32>,
    pub improved: Option<bool>,
    /// identification.json `accuracy.status`: `ok`, or `defect` (the self-report contradicts
    /// itself and the nominal was kept; issue 44)
    #[serde(default)]
    pub accuracy_status: Option<String>,
    /// the model family chosen (`nominal`, `offsets`, `geometry`, `geometry+compliance`)
    pub family: Option<String>,
    pub scans: Option<u32>,
    pub scans_used: Option<u32>,
    pub rank: Option<u32>,
    pub parameters: Option<u32>,
    /// the run's output folder relative to DIR
    pub out: Option<String>,
    /// the parameters file relative to DIR
    pub parameters_file: Option<String>,
    /// whether this run did any work (not a column: a second fleet run does none)
    #[serde(default)]
    pub ran: bool,
}

impl SessionRow {
    fn of_entry(e: &Entry) -> SessionRow {
        SessionRow {
            session: e.session.clone(),
            robot_id: e.robot_id.clone(),
            date: e.date.clone(),
            status: e.status,
            message: e.message.clone(),
            nominal_rms: None,
            calibrated_rms: None,
            predicted_rms: None,
            folds: None,
            improved: None,
            accuracy_status: None,
            family: None,
            scans: None,
            scans_used: None,
            rank: None,
            parameters: None,
            out: None,
            parameters_file: None,
            ran: false,
        }
    }
}

/// Hive's name for a null partition value (DuckDB, Polars and Spark read it as null).
pub const HIVE_NULL: &str = "__HIVE_DEFAULT_PARTITION__";

/// A partition value as Hive writes it in a folder name: the characters Hive escapes
/// (`"#%'*/:=?[\]^{`, DEL and control characters) as `%XX`; none is [`HIVE_NULL`].
pub fn hive_value(v: Option<&str>) -> String {
    let Some(v) = v.filter(|v| !v.is_empty()) else {
        return HIVE_NULL.to_owned();
    };
    let mut s = String::with_capacity(v.len());
    for c in v.chars() {
        if c.is_ascii_control() || "\"#%'*/:=?[\\]^{".contains(c) {
            s.push_str(&format!("%{:02X}", c as u32));
        } else {
            s.push(c);
        }
    }
    s
}

/// One line of an error chain (a message in a table cell), the paths in it relative to ROOT
/// and DIR as every other cell is: the same bytes however ROOT and DIR were spelled, and from
/// any machine that runs the session.
fn one_line(e: &anyhow::Error, listing_dirs: [&Path; 2]) -> String {
    let mut line = format!("{e:#}")
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ");
    // `dir/` as Path::join spells it (a trailing `/` in `dir` or not); the longer first (DIR
    // may be inside ROOT)
    let mut prefixes: Vec<String> = listing_dirs
        .iter()
        .map(|dir| {
            let inside = dir.join("x").display().to_string();
            inside[..inside.len() - 1].to_owned()
        })
        .filter(|p| !p.is_empty())
        .collect();
    prefixes.sort_by_key(|p| std::cmp::Reverse(p.len()));
    for prefix in prefixes {
        line = strip_path_prefix(&line, &prefix);
    }
    line
}

/// `line` with `prefix` taken off each path that starts with it (not off the middle of another
/// path: `../x` keeps its `./` when the prefix is `./`).
fn strip_path_prefix(line: &str, prefix: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut last = 0;
    for (i, _) in line.match_indices(prefix) {
        let starts_a_path = line[..i]
            .chars()
            .next_back()
            .is_none_or(|c| !(c.is_alphanumeric() || "./_-~".contains(c)));
        if i >= last && starts_a_path {
            out.push_str(&line[last..i]);
            last = i + prefix.len();
        }
    }
    out.push_str(&line[last..]);
    out
}

/// Finds the sessions under `root` (see [`find`]) and, reading each, its robot and day; assigns
/// each calibrated session its output folder and parameters file.
pub fn list(root: &Path, out: &Path) -> Result<Listing> {
    let found = find::sessions(root, out)?;
    let mut entries: Vec<Entry> = found
        .into_iter()
        .map(|f| match f {
            find::Found::Unreadable { session, why } => Entry {
                session,
                robot_id: None,
                date: None,
                out: None,
                part: None,
                status: Status::Unreadable,
                message: Some(why),
            },
            find::Found::Session(session) => read_entry(root, out, session),
        })
        .collect();
    assign_parts(&mut entries);
    Ok(Listing {
        root: root.to_path_buf(),
        out: out.to_path_buf(),
        entries,
    })
}

fn read_entry(root: &Path, out: &Path, session: String) -> Entry {
    let dir = root.join(&session);
    match crate::session::Session::load(&dir) {
        Ok(s) => Entry {
            robot_id: Some(
                s.config
                    .robot_id
                    .clone()
                    .unwrap_or_else(|| s.robot.name.clone()),
            ),
            date: s.config.date.map(|d| d.to_string()),
            out: Some(format!("runs/{session}")),
            part: None,
            status: Status::Ok,
            message: None,
            session,
        },
        Err(e) => {
            // what the row can still say of an invalid session: its robot_id and date as written
            let (robot_id, date) = find::identity_as_written(&dir.join("session.toml"));
            Entry {
                session,
                robot_id,
                date,
                out: None,
                part: None,
                status: Status::Invalid,
                message: Some(one_line(&e, [root, out])),
            }
        }
    }
}

/// Each calibrated session's parameters file: `part-<k>` in its robot's and day's partition, k
/// counting the sessions (in ROOT's order) with the same robot_id and date; the second and
/// later of a day are duplicates (kept, and said).
fn assign_parts(entries: &mut [Entry]) {
    let mut first: BTreeMap<(String, Option<String>), (String, usize)> = BTreeMap::new();
    for e in entries.iter_mut().filter(|e| e.status == Status::Ok) {
        let id = e.robot_id.clone().unwrap_or_default();
        let key = (id.clone(), e.date.clone());
        let slot = first.entry(key).or_insert_with(|| (e.session.clone(), 0));
        let k = slot.1;
        slot.1 += 1;
        e.part = Some(format!(
            "parameters/robot_id={}/date={}/part-{k}.parquet",
            hive_value(Some(&id)),
            hive_value(e.date.as_deref())
        ));
        match &e.date {
            Some(date) if k > 0 => {
                e.status = Status::Duplicate;
                e.message = Some(format!(
                    "the same robot_id `{id}` and date {date} as {}: both are kept, this one's parameters as part-{k}.parquet",
                    slot.0
                ));
            }
            None => {
                e.message = Some(format!(
                    "session.toml has no `date`: its parameters are under date={HIVE_NULL} (null to DuckDB, Polars and Spark) and it is not on the fleet's time axis"
                ));
            }
            Some(_) => {}
        }
    }
}

/// Runs entry `index` of `listing` (through its output folder's cache) and writes its
/// partition of the parameters table; a session that fails is a row with status `failed`. An
/// error is the fleet's own (its partition cannot be written).
pub fn run_entry(listing: &Listing, index: usize, force: bool) -> Result<SessionRow> {
    let entry = listing
        .entries
        .get(index)
        .with_context(|| format!("entry {index}: the listing has {}", listing.entries.len()))?;
    let mut row = SessionRow::of_entry(entry);
    let (Some(out_rel), Some(part_rel)) = (&entry.out, &entry.part) else {
        return Ok(row);
    };
    let out = listing.out.join(out_rel);
    let part = listing.out.join(part_rel);
    let opts = crate::run::RunOptions {
        session: listing.root.join(&entry.session),
        out: Some(out.clone()),
        jobs: 1,
        force,
    };
    // a bug in one session's run (a panic: the CLI's hook has said it on stderr) is that
    // session's failure, not the fleet's
    let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        crate::run::run(&opts, &crate::Silent)
    }))
    .unwrap_or_else(|payload| {
        let what = payload
            .downcast_ref::<&str>()
            .map(|s| (*s).to_owned())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        Err(anyhow::anyhow!(
            "internal error (a bug in pipeline {}, please report it): {what}",
            env!("CARGO_PKG_VERSION")
        ))
    });
    let summary = match run {
        Ok(s) => s,
        Err(e) => {
            row.status = Status::Failed;
            row.message = Some(one_line(&e, [&listing.root, &listing.out]));
            remove_file_if_present(&part)?;
            return Ok(row);
        }
    };
    let ident = crate::compare::read(&out)?;
    let bytes = tables::parameters_bytes(&entry.session, &ident)?;
    let wrote = crate::cache::write_if_changed(&part, &bytes)
        .with_context(|| format!("{}: cannot write", part.display()))?;
    row.ran = summary.identification_ran
        || !summary.fitted.is_empty()
        || !summary.written.is_empty()
        || wrote;
    if let Some(a) = &ident.accuracy {
        row.nominal_rms = Some(a.nominal_rms);
        row.calibrated_rms = Some(a.calibrated_rms);
        row.predicted_rms = Some(a.predicted_rms);
        row.folds = u32::try_from(a.folds).ok();
        row.improved = Some(a.improved);
        row.accuracy_status = Some(
            match a.status {
                calib::calibrate::Status::Ok => "ok",
                calib::calibrate::Status::Defect => "defect",
            }
            .to_string(),
        );
    }
    row.family = match (&ident.model_family, &ident.compliance) {
        (Some(m), _) => Some(m.chosen.name().to_owned()),
        // a file written before `model_family`
        (None, c) => c.as_ref().map(|c| c.family.clone()),
    };
    row.scans = u32::try_from(summary.scans_total).ok();
    row.scans_used = u32::try_from(summary.scans_used).ok();
    row.rank = u32::try_from(ident.rank).ok();
    row.parameters = u32::try_from(ident.parameters).ok();
    row.out = Some(out_rel.clone());
    row.parameters_file = Some(part_rel.clone());
    Ok(row)
}

fn remove_file_if_present(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            Err(e).with_context(|| format!("{}: cannot remove", path.display()))
        }
        _ => Ok(()),
    }
}

/// What [`finish`] wrote.
#[derive(Debug, Clone, Serialize)]
pub struct Finished {
    pub rows: Vec<SessionRow>,
    pub changes: Vec<ChangeRow>,
    /// the files of DIR written (their bytes changed), relative to DIR
    pub written: Vec<String>,
    /// parameters files no session owns any more, removed
    pub removed: Vec<String>,
}

/// Writes DIR's sessions.parquet, changes.parquet and fleet.html from the rows of every entry
/// (in the listing's order), and removes the parameters files no calibrated session owns.
pub fn finish(listing: &Listing, rows: &[SessionRow]) -> Result<Finished> {
    let same = rows.len() == listing.entries.len()
        && rows
            .iter()
            .zip(&listing.entries)
            .all(|(r, e)| r.session == e.session);
    if !same {
        bail!(
            "{} rows for {} sessions: the rows are not those of this listing, in its order",
            rows.len(),
            listing.entries.len()
        );
    }
    let dir = &listing.out;
    let idents = identifications(listing, rows)?;
    let changes = changes::between_consecutive(listing, rows)?;
    let mut written = Vec::new();
    let mut put = |name: &str, bytes: &[u8]| -> Result<()> {
        let path = dir.join(name);
        if crate::cache::write_if_changed(&path, bytes)
            .with_context(|| format!("{}: cannot write", path.display()))?
        {
            written.push(name.to_owned());
        }
        Ok(())
    };
    put("sessions.parquet", &tables::sessions_bytes(rows)?)?;
    put("changes.parquet", &tables::changes_bytes(&changes)?)?;
    let page = html::render(rows, &changes, &idents)?;
    put("fleet.html", page.as_bytes())?;
    let owned: BTreeSet<String> = rows
        .iter()
        .filter(|r| r.status.calibrated())
        .filter_map(|r| r.parameters_file.clone())
        .collect();
    let removed = find::remove_stale_parts(dir, &owned)?;
    Ok(Finished {
        rows: rows.to_vec(),
        changes,
        written,
        removed,
    })
}

/// The identification.json of every calibrated row, by session.
fn identifications(
    listing: &Listing,
    rows: &[SessionRow],
) -> Result<BTreeMap<String, Identification>> {
    rows.iter()
        .filter(|r| r.status.calibrated())
        .filter_map(|r| r.out.as_ref().map(|o| (r, o)))
        .map(|(r, o)| {
            Ok((
                r.session.clone(),
                crate::compare::read(&listing.out.join(o))?,
            ))
        })
        .collect()
}

/// `pipeline fleet`: [`list`], every entry through [`run_entry`] on `args.jobs` threads (each
/// row to `done` as it ends, with how many are done and of how many), then [`finish`].
pub fn fleet(
    args: &FleetArgs,
    done: &(dyn Fn(&SessionRow, usize, usize) + Sync),
) -> Result<Finished> {
    let listing = list(&args.root, &args.out)?;
    let n = listing.entries.len();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let count = std::sync::atomic::AtomicUsize::new(0);
    let slots: Vec<std::sync::Mutex<Option<Result<SessionRow>>>> =
        (0..n).map(|_| std::sync::Mutex::new(None)).collect();
    std::thread::scope(|s| {
        for _ in 0..args.jobs.clamp(1, n.max(1)) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if i >= n {
                    break;
                }
                let row = run_entry(&listing, i, args.force);
                let k = count.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                if let Ok(r) = &row {
                    done(r, k, n);
                }
                if let Ok(mut slot) = slots[i].lock() {
                    *slot = Some(row);
                }
            });
        }
    });
    let rows = slots
        .into_iter()
        .enumerate()
        .map(|(i, m)| {
            m.into_inner()
                .ok()
                .flatten()
                .with_context(|| format!("{}: its worker stopped", listing.entries[i].session))?
        })
        .collect::<Result<Vec<_>>>()?;
    finish(&listing, &rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_paths_relative_to_root_and_dir() {
        let e = anyhow::anyhow!(
            "/p/fleet/runs/a: see /p/fleet/runs/a/.pipeline/x.parquet (from `/p/a/session.toml`, robot ../r.toml)"
        );
        assert_eq!(
            one_line(&e, [Path::new("/p"), Path::new("/p/fleet/")]),
            "runs/a: see runs/a/.pipeline/x.parquet (from `a/session.toml`, robot ../r.toml)"
        );
        let e = anyhow::anyhow!("./a/session.toml: robot: ./a/../r.toml: cannot read");
        assert_eq!(
            one_line(&e, [Path::new("."), Path::new("out")]),
            "a/session.toml: robot: a/../r.toml: cannot read"
        );
    }

    #[test]
    fn hive_values_escape_what_hive_escapes() {
        assert_eq!(hive_value(Some("cell3-ur10")), "cell3-ur10");
        assert_eq!(hive_value(Some("a=b:c%")), "a%3Db%3Ac%25");
        assert_eq!(hive_value(Some("with space")), "with space");
        assert_eq!(hive_value(None), HIVE_NULL);
        assert_eq!(hive_value(Some("")), HIVE_NULL);
    }
}
