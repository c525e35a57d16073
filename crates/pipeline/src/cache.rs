//! The output folder's cache: atomic writes, the run lock, file fingerprints and a content-keyed
//! store of stage results under `OUT/.pipeline/`.
use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

use anyhow::{Context, Result};
use serde::{de::DeserializeOwned, Deserialize, Serialize};

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename, so that a
/// reader (or a run killed half-way) sees either the old or the new complete file. Leaves the file
/// untouched, and returns false, when it already holds exactly these bytes.
pub fn write_if_changed(path: &Path, bytes: &[u8]) -> Result<bool> {
    if let Ok(old) = fs::read(path) {
        if old == bytes {
            return Ok(false);
        }
    }
    write_atomic(path, bytes)?;
    Ok(true)
}

/// The marker in every temporary file name this program writes: `.NAME.pipeline-PID-N.tmp`.
const TEMP_TAG: &str = "pipeline-";

/// A temporary name beside `name` that no other writer uses: the process id and a per-process
/// counter, so that two workers (or two processes) never write one temporary file.
pub(crate) fn temp_name(name: &str) -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    format!(".{name}.{TEMP_TAG}{}-{n}.tmp", std::process::id())
}

/// True for the names [`temp_name`] makes (and no other): `.NAME.pipeline-DIGITS-DIGITS.tmp`.
pub fn is_own_temp(file_name: &str) -> bool {
    let Some(inner) = file_name
        .strip_prefix('.')
        .and_then(|n| n.strip_suffix(".tmp"))
    else {
        return false;
    };
    let Some((name, tag)) = inner.rsplit_once('.') else {
        return false;
    };
    let Some(ids) = tag.strip_prefix(TEMP_TAG) else {
        return false;
    };
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    !name.is_empty()
        && ids
            .split_once('-')
            .is_some_and(|(p, n)| digits(p) && digits(n))
}

pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(dir)
        .with_context(|| format!("{}: cannot create the folder", dir.display()))?;
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("out");
    let tmp = dir.join(temp_name(name));
    let step = next_step();
    let result = (|| -> std::io::Result<()> {
        if fault() == Some(Fault::NoSpaceAt(step)) {
            return Err(std::io::Error::new(
                std::io::ErrorKind::StorageFull,
                "no space left on device (PIPELINE_FAULT)",
            ));
        }
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result.with_context(|| format!("{}: cannot write", path.display()))?;
    abort_if_due(step);
    Ok(())
}

/// Fault injection for the kill-and-disk test (tests/kill_and_disk.rs), from the environment
/// variable `PIPELINE_FAULT`: `abort-after:N` kills the process (abort, like SIGKILL: no unwinding,
/// no cleanup) right after its N-th file replacement (every atomic write and every rename of the
/// commit counts one); `enospc-at:N` makes the N-th atomic write fail as on a full disk. Unset,
/// it costs one relaxed atomic add per write. Only with the `fault-injection` feature (the
/// tests' build): a library caller's process is never aborted by a variable in its environment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fault {
    AbortAfter(u64),
    NoSpaceAt(u64),
}

#[cfg(not(feature = "fault-injection"))]
fn fault() -> Option<Fault> {
    None
}

#[cfg(feature = "fault-injection")]
fn fault() -> Option<Fault> {
    static FAULT: std::sync::OnceLock<Option<Fault>> = std::sync::OnceLock::new();
    *FAULT.get_or_init(|| {
        let v = std::env::var("PIPELINE_FAULT").ok()?;
        let (kind, n) = v.split_once(':')?;
        let n: u64 = n.parse().ok()?;
        match kind {
            "abort-after" => Some(Fault::AbortAfter(n)),
            "enospc-at" => Some(Fault::NoSpaceAt(n)),
            _ => None,
        }
    })
}

fn next_step() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static STEPS: AtomicU64 = AtomicU64::new(0);
    STEPS.fetch_add(1, Ordering::SeqCst) + 1
}

fn abort_if_due(step: u64) {
    if fault() == Some(Fault::AbortAfter(step)) {
        std::process::abort();
    }
}

/// One more file replacement that is not an atomic write (a rename of the commit).
pub fn fault_step(_path: &Path) -> Result<()> {
    abort_if_due(next_step());
    Ok(())
}

/// Removes the temporary files that a killed run left in `dir`: only names of this program's own
/// pattern ([`is_own_temp`]), never another `.tmp` file. Call it while holding the run lock.
pub fn remove_stale_temps(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let is_file = entry.file_type().is_ok_and(|t| t.is_file());
        if is_file && entry.file_name().to_str().is_some_and(is_own_temp) {
            let _ = fs::remove_file(entry.path());
        }
    }
}

/// An exclusive lock on the output folder for the whole run. A second run on the same folder
/// says so and waits; the lock goes with the process, so a killed run leaves no stale lock.
pub struct RunLock {
    _file: File,
}

impl RunLock {
    /// Like [`RunLock::acquire`], for `pipeline report`: nothing to lock (and no cache folder
    /// made) in a folder that no run has written to.
    pub fn acquire_existing(
        cache_dir: &Path,
        progress: &dyn crate::Progress,
    ) -> Result<Option<RunLock>> {
        if cache_dir.is_dir() {
            Self::acquire(cache_dir, progress).map(Some)
        } else {
            Ok(None)
        }
    }

    pub fn acquire(cache_dir: &Path, progress: &dyn crate::Progress) -> Result<RunLock> {
        fs::create_dir_all(cache_dir)
            .with_context(|| format!("{}: cannot create the cache folder", cache_dir.display()))?;
        let path = cache_dir.join("lock");
        let file = File::options()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .with_context(|| format!("{}: cannot open the lock file", path.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                progress.event(&crate::Event::WaitingForLock {
                    folder: cache_dir.parent().unwrap_or(cache_dir),
                    lock: &path,
                });
                file.lock()
                    .with_context(|| format!("{}: cannot lock", path.display()))?;
            }
            Err(fs::TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("{}: cannot lock", path.display()))
            }
        }
        Ok(RunLock { _file: file })
    }
}

/// What a file looked like when its content hash was computed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fingerprint {
    pub size: u64,
    pub mtime_ns: u128,
    pub hash: String,
}

pub fn stat(path: &Path) -> Result<(u64, u128)> {
    let meta = fs::metadata(path).with_context(|| format!("{}: cannot stat", path.display()))?;
    let mtime = meta
        .modified()
        .ok()
        .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    Ok((meta.len(), mtime))
}

pub fn hash_bytes(bytes: &[u8]) -> String {
    blake3::hash(bytes).to_hex().to_string()
}

/// A key over several labelled parts (a stage version first), so that any change of any part
/// gives another key.
pub struct KeyBuilder(blake3::Hasher);

impl KeyBuilder {
    /// A stage whose code version is its source ([`KeyBuilder::code`]), not a number.
    pub fn for_stage(stage: &str) -> Self {
        Self::new(stage, 0)
    }
    pub fn new(stage: &str, version: u32) -> Self {
        let mut h = blake3::Hasher::new();
        h.update(stage.as_bytes());
        h.update(&version.to_le_bytes());
        KeyBuilder(h)
    }
    /// The stage's own source text (`include_str!` of its files): any change of the code that
    /// makes a result gives another key, with no version number to forget to bump.
    /// Another crate's code: each of its files' hash (its build script's `SOURCE_HASHES`) but
    /// those named in `skip`.
    pub fn code_hashes(mut self, krate: &str, hashes: &[(&str, u64)], skip: &[&str]) -> Self {
        for (name, hash) in hashes {
            let file_name = name.rsplit('/').next().unwrap_or(name);
            if !skip.contains(&file_name) {
                self = self.part("code", format!("{krate}/{name}:{hash:016x}").as_bytes());
            }
        }
        self
    }
    pub fn code(mut self, sources: &[&str]) -> Self {
        for source in sources {
            self = self.part("code", source.as_bytes());
        }
        self
    }
    pub fn part(mut self, label: &str, bytes: &[u8]) -> Self {
        self.0.update(&(label.len() as u64).to_le_bytes());
        self.0.update(label.as_bytes());
        self.0.update(&(bytes.len() as u64).to_le_bytes());
        self.0.update(bytes);
        self
    }
    pub fn finish(self) -> String {
        self.0.finalize().to_hex().to_string()
    }
}

/// The manifest: fingerprints of the inputs seen last time and the keys of the outputs written.
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
pub struct Manifest {
    pub version: u32,
    /// input file (relative to the session folder) → fingerprint
    pub files: BTreeMap<String, Fingerprint>,
    /// output file name → key of everything it was made from, and the fingerprint it was left with
    pub outputs: BTreeMap<String, OutputRecord>,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct OutputRecord {
    pub key: String,
    pub size: u64,
    pub mtime_ns: u128,
}

pub const MANIFEST_VERSION: u32 = 1;

/// `OUT/.pipeline/`: manifest, lock and the store of stage results.
pub struct Cache {
    pub dir: PathBuf,
    pub manifest: Manifest,
    pub force: bool,
}

impl Cache {
    pub fn open(out_dir: &Path, force: bool) -> Cache {
        let dir = out_dir.join(".pipeline");
        let manifest = fs::read(dir.join("manifest.json"))
            .ok()
            .and_then(|b| serde_json::from_slice::<Manifest>(&b).ok())
            .filter(|m| m.version == MANIFEST_VERSION && !force)
            .unwrap_or(Manifest {
                version: MANIFEST_VERSION,
                ..Default::default()
            });
        Cache {
            dir,
            manifest,
            force,
        }
    }

    /// Content hash of an input file; reads the file only when its size or modification time
    /// differ from the manifest's. Returns the bytes when it had to read them.
    /// `key` names the file in the manifest (its path relative to the session folder).
    pub fn fingerprint(&self, path: &Path, key: &str) -> Result<(Fingerprint, Option<Vec<u8>>)> {
        let (size, mtime_ns) = stat(path)?;
        if let Some(fp) = self.manifest.files.get(key) {
            if fp.size == size && fp.mtime_ns == mtime_ns && !self.force {
                return Ok((fp.clone(), None));
            }
        }
        let bytes = fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
        let fp = Fingerprint {
            size: bytes.len() as u64,
            mtime_ns,
            hash: hash_bytes(&bytes),
        };
        Ok((fp, Some(bytes)))
    }

    fn entry_path(&self, stage: &str, key: &str) -> PathBuf {
        self.dir.join(stage).join(format!("{key}.json"))
    }

    pub fn get<T: DeserializeOwned>(&self, stage: &str, key: &str) -> Option<T> {
        if self.force {
            return None;
        }
        let bytes = fs::read(self.entry_path(stage, key)).ok()?;
        serde_json::from_slice(&bytes).ok()
    }

    pub fn put<T: Serialize>(&self, stage: &str, key: &str, value: &T) -> Result<()> {
        let bytes = serde_json::to_vec(value)?;
        write_atomic(&self.entry_path(stage, key), &bytes)
    }

    /// True when `out_dir/name` is still the file this cache wrote for `key`.
    pub fn output_current(&self, out_dir: &Path, name: &str, key: &str) -> bool {
        if self.force {
            return false;
        }
        let Some(rec) = self.manifest.outputs.get(name) else {
            return false;
        };
        match stat(&out_dir.join(name)) {
            Ok((size, mtime_ns)) => rec.key == key && rec.size == size && rec.mtime_ns == mtime_ns,
            Err(_) => false,
        }
    }

    pub fn record_output(&mut self, out_dir: &Path, name: &str, key: &str) -> Result<()> {
        let (size, mtime_ns) = stat(&out_dir.join(name))?;
        self.manifest.outputs.insert(
            name.to_string(),
            OutputRecord {
                key: key.to_string(),
                size,
                mtime_ns,
            },
        );
        Ok(())
    }

    pub fn save(&self) -> Result<()> {
        let bytes = serde_json::to_vec_pretty(&self.manifest)?;
        write_if_changed(&self.dir.join("manifest.json"), &bytes)?;
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    #[test]
    fn own_temp_names_are_recognised_and_no_others() {
        let a = temp_name("markers.parquet");
        let b = temp_name("markers.parquet");
        assert_ne!(a, b, "two writers, two names");
        assert!(is_own_temp(&a), "{a}");
        for user in [
            ".notes.tmp",
            ".x.123.tmp",
            ".markers.parquet.123.tmp",
            ".pipeline-1-2.tmp",
            ".a.pipeline-1.tmp",
            ".a.pipeline-x-2.tmp",
            "a.pipeline-1-2.tmp",
            ".a.pipeline-1-2.tmp.bak",
        ] {
            assert!(!is_own_temp(user), "{user}");
        }
        assert!(is_own_temp(".a.pipeline-1-2.tmp"));
    }

    /// The build scripts' tables are current and whole: every `.rs` file of each crate the
    /// stages run, with the FNV-1a hash of its text now (an independent walk of the folder), so
    /// that a change of any file changes the keys built on them.
    #[test]
    fn source_hashes_cover_every_file_of_each_crate_as_it_is() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        for (krate, table) in [
            ("calib", calib::SOURCE_HASHES),
            ("registration", registration::SOURCE_HASHES),
            ("units", units::SOURCE_HASHES),
        ] {
            let src = root.join(krate).join("src");
            let mut files = Vec::new();
            let mut dirs = vec![src.clone()];
            while let Some(dir) = dirs.pop() {
                for entry in fs::read_dir(&dir).unwrap() {
                    let path = entry.unwrap().path();
                    if path.is_dir() {
                        dirs.push(path);
                    } else if path.extension().is_some_and(|e| e == "rs") {
                        let mut h = 0xcbf2_9ce4_8422_2325u64;
                        for &b in &fs::read(&path).unwrap() {
                            h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
                        }
                        let rel = path
                            .strip_prefix(&src)
                            .unwrap()
                            .to_string_lossy()
                            .into_owned();
                        files.push((rel, h));
                    }
                }
            }
            files.sort();
            let table: Vec<(String, u64)> =
                table.iter().map(|(n, h)| (n.to_string(), *h)).collect();
            assert_eq!(
                files, table,
                "{krate}: the build script's table is not the folder"
            );
            assert!(!files.is_empty());
        }
    }

    /// Asserts that every `.rs` file under `dir` (subfolders too, but the file names in `skip`)
    /// is one of `sources` (a stage's `include_str!` list, part of its cache key); returns how
    /// many files it checked.
    pub(crate) fn assert_every_source_listed(dir: &Path, sources: &[&str], skip: &[&str]) -> usize {
        let mut dirs = vec![dir.to_path_buf()];
        let mut seen = 0;
        while let Some(dir) = dirs.pop() {
            for entry in fs::read_dir(&dir).unwrap() {
                let path = entry.unwrap().path();
                let name = path.file_name().unwrap().to_string_lossy().into_owned();
                if path.is_dir() {
                    dirs.push(path);
                } else if name.ends_with(".rs") && !skip.contains(&name.as_str()) {
                    seen += 1;
                    let text = fs::read_to_string(&path).unwrap();
                    assert!(
                        sources.contains(&text.as_str()),
                        "{} is not in the stage's source list",
                        path.display()
                    );
                }
            }
        }
        seen
    }
}
