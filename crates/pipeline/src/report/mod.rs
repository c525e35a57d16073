//! report.html and summary.json, made from the output folder's tables alone (markers.parquet,
//! distances.parquet, identification.json), so `pipeline report OUTDIR` can regenerate them.
//!
//! Deterministic: no timestamps or paths in the output, tables in a fixed order, numbers in fixed
//! formats; the same inputs give the same bytes, and a file whose bytes would not change is not
//! rewritten at all.
use std::path::Path;

use anyhow::{Context, Result};

pub(crate) mod html;
pub(crate) mod input;
pub(crate) mod plots;
mod summary;

use summary::Summary;

/// Reads markers.parquet, distances.parquet and identification.json in `out_dir` and writes
/// report.html and summary.json there (atomically).
pub fn write_report(out_dir: &Path) -> Result<()> {
    let inputs = input::Inputs::read(out_dir)?;
    let summary = Summary::new(&inputs);
    let page = html::render(&inputs, &summary)?;
    let mut json = serde_json::to_string_pretty(&summary).context("serialising summary.json")?;
    json.push('\n');
    write_atomic(&out_dir.join("report.html"), page.as_bytes())?;
    write_atomic(&out_dir.join("summary.json"), json.as_bytes())?;
    Ok(())
}

/// Atomic, and only when the bytes change (so an unchanged report keeps its mtime).
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::cache::write_if_changed(path, bytes).map(|_| ())
}
