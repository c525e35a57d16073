//! The sessions under ROOT: every folder holding session.toml, at any depth (not looked into
//! further); hidden folders, DIR itself and folders already seen through a link are skipped; an
//! entry that cannot be read is said, not dropped.
use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

/// What the walk found.
pub(super) enum Found {
    /// a session folder, relative to ROOT (`/`-separated)
    Session(String),
    /// an entry that cannot be read
    Unreadable { session: String, why: String },
}

fn rel_name(rel: &Path) -> String {
    rel.components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect::<Vec<_>>()
        .join("/")
}

/// Every session under `root`, in the natural order of their paths (`s2` before `s10`).
pub(super) fn sessions(root: &Path, out: &Path) -> Result<Vec<Found>> {
    let meta = fs::metadata(root).with_context(|| format!("{}: cannot read", root.display()))?;
    if !meta.is_dir() {
        bail!(
            "{}: not a folder (ROOT is the folder that holds the sessions)",
            root.display()
        );
    }
    if root.join("session.toml").exists() {
        bail!(
            "{}: is a session folder itself (it holds session.toml); `pipeline fleet` takes the folder that holds sessions, `pipeline run` one session",
            root.display()
        );
    }
    let out_canon = fs::canonicalize(out).ok();
    let mut found = Vec::new();
    let mut seen = BTreeSet::new();
    let mut stack = vec![PathBuf::new()];
    while let Some(rel) = stack.pop() {
        let dir = root.join(&rel);
        let unreadable = |why: String| Found::Unreadable {
            session: rel_name(&rel),
            why,
        };
        let canon = match fs::canonicalize(&dir) {
            Ok(c) => c,
            Err(e) => {
                found.push(unreadable(format!("cannot resolve: {e}")));
                continue;
            }
        };
        if out_canon.as_ref() == Some(&canon) || !seen.insert(canon) {
            continue;
        }
        if !rel.as_os_str().is_empty() && dir.join("session.toml").exists() {
            found.push(Found::Session(rel_name(&rel)));
            continue;
        }
        let mut subdirs = subfolders(&dir, &rel, &mut found);
        // the stack pops the last first: push in reverse natural order
        subdirs.sort_by(|a, b| crate::scan_id::cmp(b, a));
        stack.extend(subdirs.into_iter().map(|s| rel.join(s)));
    }
    let name = |f: &Found| match f {
        Found::Session(s) | Found::Unreadable { session: s, .. } => s.clone(),
    };
    found.sort_by(|a, b| crate::scan_id::cmp(&name(a), &name(b)));
    if !found.iter().any(|f| matches!(f, Found::Session(_))) {
        bail!(
            "{}: no session under it (a session is a folder holding session.toml)",
            root.display()
        );
    }
    Ok(found)
}

/// The folders in `dir` (ROOT/`rel`) by name, but hidden ones; what cannot be read goes to
/// `found`.
fn subfolders(dir: &Path, rel: &Path, found: &mut Vec<Found>) -> Vec<String> {
    let unreadable = |why: String| Found::Unreadable {
        session: rel_name(rel),
        why,
    };
    let listing = match fs::read_dir(dir) {
        Ok(l) => l,
        Err(e) => {
            found.push(unreadable(format!("cannot list the folder: {e}")));
            return Vec::new();
        }
    };
    let mut subdirs = Vec::new();
    for item in listing {
        let item = match item {
            Ok(i) => i,
            Err(e) => {
                found.push(unreadable(format!("cannot list the folder: {e}")));
                break;
            }
        };
        let name = item.file_name();
        let Some(name) = name.to_str() else {
            found.push(Found::Unreadable {
                session: rel_name(&rel.join(&name)),
                why: "its name is not UTF-8".into(),
            });
            continue;
        };
        if name.starts_with('.') {
            continue;
        }
        let path = item.path();
        match fs::metadata(&path) {
            Ok(m) if m.is_dir() => subdirs.push(name.to_owned()),
            Ok(_) => {}
            Err(e) => {
                let link = fs::symlink_metadata(&path).is_ok_and(|m| m.is_symlink());
                found.push(Found::Unreadable {
                    session: rel_name(&rel.join(name)),
                    why: if link {
                        format!("a symbolic link to nothing readable: {e}")
                    } else {
                        format!("cannot read: {e}")
                    },
                });
            }
        }
    }
    subdirs
}

/// `robot_id` and `date` as session.toml writes them, for the row of a session that does not
/// load: `None` for what cannot be read.
pub(super) fn identity_as_written(session_toml: &Path) -> (Option<String>, Option<String>) {
    let Some(table) = fs::read_to_string(session_toml)
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
    else {
        return (None, None);
    };
    let robot_id = table
        .get("robot_id")
        .and_then(|v| v.as_str())
        .map(str::to_owned);
    let date = table.get("date").and_then(|v| match v {
        toml::Value::Datetime(d) if d.time.is_none() && d.offset.is_none() => Some(d.to_string()),
        _ => None,
    });
    (robot_id, date)
}

/// Removes `DIR/parameters/robot_id=*/date=*/part-*.parquet` files not in `owned` (relative
/// paths), and the partition folders left empty; returns what it removed. Nothing else under
/// DIR is touched.
pub(super) fn remove_stale_parts(dir: &Path, owned: &BTreeSet<String>) -> Result<Vec<String>> {
    let mut removed = Vec::new();
    let top = dir.join("parameters");
    let Ok(robots) = fs::read_dir(&top) else {
        return Ok(removed);
    };
    let sub = |p: &Path| -> Vec<(String, PathBuf)> {
        fs::read_dir(p)
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| Some((e.file_name().to_str()?.to_owned(), e.path())))
            .collect()
    };
    for robot in robots.flatten() {
        let Some(r) = robot.file_name().to_str().map(str::to_owned) else {
            continue;
        };
        if !r.starts_with("robot_id=") || !robot.path().is_dir() {
            continue;
        }
        for (d, date_dir) in sub(&robot.path()) {
            if !d.starts_with("date=") || !date_dir.is_dir() {
                continue;
            }
            for (f, file) in sub(&date_dir) {
                let rel = format!("parameters/{r}/{d}/{f}");
                if f.starts_with("part-") && f.ends_with(".parquet") && !owned.contains(&rel) {
                    fs::remove_file(&file)
                        .with_context(|| format!("{}: cannot remove", file.display()))?;
                    removed.push(rel);
                }
            }
            // only when empty (a file of someone else's stays, and so does its folder)
            let _ = fs::remove_dir(&date_dir);
        }
        let _ = fs::remove_dir(robot.path());
    }
    removed.sort();
    Ok(removed)
}
