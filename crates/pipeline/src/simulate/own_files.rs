//! The files `simulate` owns in the folder it writes (its manifest and lock): it replaces or
//! removes only those, never a file of the user's.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::OWN_DIR;
use crate::cache::{hash_bytes, write_atomic, RunLock};

/// The files `simulate` wrote into an output folder, by path relative to it, with their blake3
/// hash (`None`: being written). Only these are ever replaced or removed; a file that is not in
/// the manifest, or whose bytes changed since, belongs to the user and is never touched.
#[derive(serde::Serialize, serde::Deserialize, Default)]
struct OwnManifest {
    files: std::collections::BTreeMap<String, Option<String>>,
}

pub(super) struct OwnFiles {
    out: PathBuf,
    manifest: OwnManifest,
    _lock: RunLock,
}

impl OwnFiles {
    fn manifest_path(out: &Path) -> PathBuf {
        out.join(OWN_DIR).join("manifest.json")
    }

    /// Checks the folder and takes it over: refuses a folder with anything in it unless `force`,
    /// then refuses any file to be written that is not simulate's own, and removes simulate's
    /// own files of an earlier session that this one does not write again.
    pub(super) fn open(out: &Path, planned: &[String], force: bool) -> Result<OwnFiles> {
        let lock = RunLock::acquire(&out.join(OWN_DIR), &crate::Silent)?;
        let path = Self::manifest_path(out);
        let old: OwnManifest = match std::fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes).with_context(|| {
                format!("{}: not a manifest of `pipeline simulate`", path.display())
            })?,
            Err(_) => OwnManifest::default(),
        };
        let others: Vec<String> = std::fs::read_dir(out)
            .with_context(|| format!("{}: cannot list", out.display()))?
            .flatten()
            .map(|e| e.file_name().to_string_lossy().to_string())
            .filter(|n| n != OWN_DIR)
            .collect();
        if !others.is_empty() && !force {
            bail!(
                "{}: the folder is not empty ({}{}): give a new or empty folder, or --force to replace the files an earlier `pipeline simulate` wrote there (no other file is touched)",
                out.display(),
                others.iter().take(3).cloned().collect::<Vec<_>>().join(", "),
                if others.len() > 3 { ", …" } else { "" }
            );
        }
        // which of the old files are still simulate's own (unchanged since written)
        let mut own = std::collections::BTreeSet::new();
        for (rel, hash) in &old.files {
            match (std::fs::read(out.join(rel)), hash) {
                (Ok(bytes), Some(h)) if &hash_bytes(&bytes) == h => {
                    own.insert(rel.clone());
                }
                (Ok(_), None) => {
                    own.insert(rel.clone());
                }
                _ => {}
            }
        }
        for rel in planned {
            let p = out.join(rel);
            if std::fs::symlink_metadata(&p).is_ok() && !own.contains(rel) {
                bail!(
                    "{}: exists and is not a file an earlier `pipeline simulate` wrote (or it was changed since): not replacing it; move it away or give another --out",
                    p.display()
                );
            }
        }
        for rel in own.iter().filter(|r| !planned.contains(r)) {
            let p = out.join(rel);
            std::fs::remove_file(&p).with_context(|| {
                format!("{}: cannot remove the old simulated file", p.display())
            })?;
        }
        // the new manifest names every file before it is written: a killed simulate leaves
        // nothing that a later --force would mistake for the user's
        let mut manifest = OwnManifest::default();
        for rel in planned {
            manifest.files.insert(rel.clone(), None);
        }
        let files = OwnFiles {
            out: out.to_path_buf(),
            manifest,
            _lock: lock,
        };
        files.save()?;
        Ok(files)
    }

    pub(super) fn write(&mut self, rel: &str, bytes: &[u8]) -> Result<()> {
        write_atomic(&self.out.join(rel), bytes)?;
        self.manifest
            .files
            .insert(rel.to_string(), Some(hash_bytes(bytes)));
        Ok(())
    }

    fn save(&self) -> Result<()> {
        write_atomic(
            &Self::manifest_path(&self.out),
            &serde_json::to_vec_pretty(&self.manifest)?,
        )
    }

    pub(super) fn finish(self) -> Result<()> {
        self.save()
    }
}
