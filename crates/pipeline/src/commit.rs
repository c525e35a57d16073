//! How a run replaces its outputs: all of them or none.
//!
//! Every output of a run (the tables, calibrated_robot.toml, identification.json, the report) is
//! first written, complete and synced, into `OUT/.pipeline/staging/`. Only when all of them are
//! there does the run write the journal `OUT/.pipeline/commit.json` (atomically: a rename) naming
//! the files whose bytes changed, rename them into `OUT/` one by one, and remove the journal.
//!
//! - A run killed, or failing (full disk, unwritable folder), before the journal exists leaves
//!   the previous outputs untouched: the staging folder is not an output and is cleared by the
//!   next run.
//! - A run killed after the journal exists, in the few renames, leaves a journal: the next
//!   `pipeline run` or `pipeline report` on the folder completes the renames (under the run lock)
//!   before it reads or writes anything, so no command ever works on a mix of old and new files.
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::cache::{fault_step, temp_name, write_atomic};

#[derive(Serialize, Deserialize)]
struct Journal {
    /// output names to move from staging into the output folder, in order
    renames: Vec<String>,
}

pub struct Commit {
    out_dir: PathBuf,
    staging: PathBuf,
    journal: PathBuf,
    /// names written into staging, in order
    staged: Vec<String>,
}

fn paths(out_dir: &Path) -> (PathBuf, PathBuf) {
    let cache = out_dir.join(".pipeline");
    (cache.join("staging"), cache.join("commit.json"))
}

/// Completes the commit of a run that was killed in its renames, and clears what a run killed
/// earlier left in staging. Call it holding the run lock, before anything reads the outputs.
/// Returns the names it moved into place.
pub fn recover(out_dir: &Path) -> Result<Vec<String>> {
    let (staging, journal_path) = paths(out_dir);
    let mut moved = Vec::new();
    if let Ok(bytes) = fs::read(&journal_path) {
        let journal: Journal = serde_json::from_slice(&bytes).with_context(|| {
            format!(
                "{}: unreadable commit journal (delete it and run again)",
                journal_path.display()
            )
        })?;
        for name in journal.renames {
            let from = staging.join(&name);
            // a file already moved before the kill is no longer in staging
            if from.is_file() {
                let to = out_dir.join(&name);
                fs::rename(&from, &to)
                    .with_context(|| format!("{}: cannot move into place", to.display()))?;
                moved.push(name);
            }
        }
        fs::remove_file(&journal_path)
            .with_context(|| format!("{}: cannot remove", journal_path.display()))?;
    }
    if staging.exists() {
        fs::remove_dir_all(&staging)
            .with_context(|| format!("{}: cannot clear", staging.display()))?;
    }
    Ok(moved)
}

impl Commit {
    /// An empty staging folder (call [`recover`] first).
    pub fn begin(out_dir: &Path) -> Result<Commit> {
        let (staging, journal) = paths(out_dir);
        fs::create_dir_all(&staging)
            .with_context(|| format!("{}: cannot create", staging.display()))?;
        Ok(Commit {
            out_dir: out_dir.to_path_buf(),
            staging,
            journal,
            staged: Vec::new(),
        })
    }

    /// The folder where the outputs are written before they replace the old ones.
    pub fn staging_dir(&self) -> &Path {
        &self.staging
    }

    /// Writes one output into staging.
    pub fn stage(&mut self, name: &str, bytes: &[u8]) -> Result<()> {
        write_atomic(&self.staging.join(name), bytes)?;
        self.adopt(name);
        Ok(())
    }

    /// Takes a file that another writer put into the staging folder (the report).
    pub fn adopt(&mut self, name: &str) {
        if !self.staged.iter().any(|n| n == name) {
            self.staged.push(name.to_string());
        }
    }

    /// Replaces the outputs whose bytes changed, all or (if it fails before the journal) none.
    /// Returns the names replaced, in staging order; an unchanged output keeps its file and mtime.
    pub fn finish(self) -> Result<Vec<String>> {
        let mut renames = Vec::new();
        for name in &self.staged {
            let new = self.staging.join(name);
            let bytes =
                fs::read(&new).with_context(|| format!("{}: cannot read", new.display()))?;
            if fs::read(self.out_dir.join(name)).is_ok_and(|old| old == bytes) {
                continue;
            }
            renames.push(name.clone());
        }
        if !renames.is_empty() {
            // what could make a rename fail is found before the journal, while the old outputs
            // are all still in place: a folder in the way, an output folder that is not writable
            for name in &renames {
                let to = self.out_dir.join(name);
                if fs::symlink_metadata(&to).is_ok_and(|m| m.is_dir()) {
                    anyhow::bail!(
                        "{}: a folder is in the way of the output file; move it away",
                        to.display()
                    );
                }
            }
            // (a temporary name of our own: a run killed here leaves nothing the next one keeps)
            let probe = self.out_dir.join(temp_name("commit-probe"));
            fs::File::create(&probe)
                .and_then(|_| fs::remove_file(&probe))
                .with_context(|| {
                    format!(
                        "{}: the output folder is not writable",
                        self.out_dir.display()
                    )
                })?;
            let journal = Journal {
                renames: renames.clone(),
            };
            write_atomic(&self.journal, &serde_json::to_vec_pretty(&journal)?)?;
            for name in &renames {
                let to = self.out_dir.join(name);
                fs::rename(self.staging.join(name), &to)
                    .with_context(|| format!("{}: cannot move into place", to.display()))?;
                fault_step(&to)?;
            }
            fs::remove_file(&self.journal)
                .with_context(|| format!("{}: cannot remove", self.journal.display()))?;
        }
        fs::remove_dir_all(&self.staging)
            .with_context(|| format!("{}: cannot clear", self.staging.display()))?;
        Ok(renames)
    }
}
