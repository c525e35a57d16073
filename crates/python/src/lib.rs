//! `robot_calib._native`: the pipeline library (`crates/pipeline`) for the `robot_calib` Python
//! package (`python/robot_calib/__init__.py`, which checks arguments, turns arrays into bytes and
//! reads the output tables back with polars). Every function releases the GIL while it works; a
//! run's error is a `CalibrationError` with the CLI's one-line message, an argument that cannot
//! be used a `ValueError` naming it.
use std::path::PathBuf;

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

pyo3::create_exception!(
    robot_calib,
    CalibrationError,
    PyRuntimeError,
    "A run that could not be done: the message is the one line the CLI prints after `error: `."
);

/// A pipeline error as Python sees it: an argument's as `ValueError`, the rest as
/// `CalibrationError`, both with the chain on one line (`a: b: c`, as the CLI prints it).
fn to_py_err(e: &anyhow::Error) -> PyErr {
    if let Some(a) = e.downcast_ref::<pipeline::arrays::ArgumentError>() {
        return PyValueError::new_err(a.to_string());
    }
    CalibrationError::new_err(format!("{e:#}"))
}

fn value_error(argument: &str, message: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{argument}: {message}"))
}

/// `pipeline run SESSION [--out OUT] [--jobs N] [--force]`; returns the run's summary as JSON
/// (the tables and files are in the output folder).
#[pyfunction]
#[pyo3(signature = (session, out=None, jobs=None, force=false))]
fn run(
    py: Python<'_>,
    session: PathBuf,
    out: Option<PathBuf>,
    jobs: Option<usize>,
    force: bool,
) -> PyResult<String> {
    if jobs == Some(0) {
        return Err(value_error("jobs", "0: at least one worker"));
    }
    let opts = pipeline::run::RunOptions {
        session,
        out,
        jobs: jobs.unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        }),
        force,
    };
    let summary = py
        .detach(|| pipeline::run::run(&opts, &pipeline::Silent))
        .map_err(|e| to_py_err(&e))?;
    Ok(summary_json(&summary).to_string())
}

/// What Python's `Calibration.summary` holds: the run's counts, flagged scans and timings.
fn summary_json(s: &pipeline::run::RunSummary) -> serde_json::Value {
    let flagged: serde_json::Map<String, serde_json::Value> = s
        .flagged
        .iter()
        .map(|(scan, status)| (scan.clone(), status.to_string().into()))
        .collect();
    let timings: serde_json::Map<String, serde_json::Value> = s
        .timings
        .iter()
        .map(|(stage, secs)| ((*stage).to_string(), (*secs).into()))
        .collect();
    serde_json::json!({
        "out_dir": s.out_dir.display().to_string(),
        "scans_total": s.scans_total,
        "scans_used": s.scans_used,
        "poses_used": s.poses_used,
        "flagged": flagged,
        "fitted": s.fitted,
        "train_pairs": s.train_pairs,
        "validation_pairs": s.validation_pairs,
        "rank": s.rank,
        "parameters": s.parameters,
        "identification_ran": s.identification_ran,
        "written": s.written,
        "timings": timings,
    })
}

/// Little-endian f64s (numpy's `<f8` bytes) as `rows` rows of `cols` values.
fn matrix(argument: &str, bytes: &[u8], rows: usize, cols: usize) -> PyResult<Vec<Vec<f64>>> {
    if bytes.len() != rows * cols * 8 {
        return Err(value_error(
            argument,
            format!(
                "{} bytes are not {rows} × {cols} float64 values",
                bytes.len()
            ),
        ));
    }
    let values: Vec<f64> = bytes
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().expect("chunks of 8 bytes")))
        .collect();
    Ok(values.chunks(cols.max(1)).map(<[f64]>::to_vec).collect())
}

/// JSON (Python's `json.dumps` of the settings dict) as a TOML table.
fn toml_table(json: &str) -> PyResult<toml::Table> {
    fn convert(v: serde_json::Value, at: &str) -> PyResult<toml::Value> {
        use serde_json::Value as J;
        Ok(match v {
            J::Null => return Err(value_error(at, "None has no session.toml form")),
            J::Bool(b) => toml::Value::Boolean(b),
            J::Number(n) => match n.as_i64() {
                Some(i) => toml::Value::Integer(i),
                None => toml::Value::Float(n.as_f64().unwrap_or(f64::NAN)),
            },
            J::String(s) => toml::Value::String(s),
            J::Array(a) => toml::Value::Array(
                a.into_iter()
                    .enumerate()
                    .map(|(i, x)| convert(x, &format!("{at}[{i}]")))
                    .collect::<PyResult<_>>()?,
            ),
            J::Object(o) => toml::Value::Table(
                o.into_iter()
                    .map(|(k, x)| {
                        let value = convert(x, &format!("{at}.{k}"))?;
                        Ok((k, value))
                    })
                    .collect::<PyResult<_>>()?,
            ),
        })
    }
    let value: serde_json::Value =
        serde_json::from_str(json).map_err(|e| value_error("settings", e))?;
    match convert(value, "settings")? {
        toml::Value::Table(t) => Ok(t),
        _ => Err(value_error("settings", "not a dict of session.toml tables")),
    }
}

/// The arrays of `robot_calib.calibrate`, written as a centres session in `dir`
/// ([`pipeline::arrays::write_centres_session`]); returns the number of postures.
#[pyfunction]
#[pyo3(signature = (
    dir, robot, joints, shape, centres, *, scans=None, frames=None, joint_unit="rad",
    sigma=None, groups=None, settings="{}", base_link=None, tip_link=None, marker=None,
    force=false
))]
#[expect(
    clippy::too_many_arguments,
    reason = "Python's keyword arguments, one each; the Python wrapper is where they are documented"
)]
fn write_centres_session(
    py: Python<'_>,
    dir: PathBuf,
    robot: PathBuf,
    joints: &[u8],
    shape: (usize, usize),
    centres: &[u8],
    scans: Option<Vec<String>>,
    frames: Option<Vec<String>>,
    joint_unit: &str,
    sigma: Option<Vec<f64>>,
    groups: Option<Vec<String>>,
    settings: &str,
    base_link: Option<String>,
    tip_link: Option<String>,
    marker: Option<Vec<f64>>,
    force: bool,
) -> PyResult<usize> {
    let joint_unit: pipeline::session::AngleUnit = joint_unit
        .parse()
        .map_err(|e| value_error("joint_unit", e))?;
    let joints = matrix("joints", joints, shape.0, shape.1)?;
    let centres: Vec<[f64; 3]> = matrix("centres", centres, centres.len() / 24, 3)?
        .into_iter()
        .map(|r| [r[0], r[1], r[2]])
        .collect();
    let settings = toml_table(settings)?;
    let chain = pipeline::import::ChainArgs {
        base_link,
        tip_link,
        marker,
    };
    let written = py
        .detach(|| {
            pipeline::arrays::write_centres_session(
                &pipeline::arrays::CentresArrays {
                    robot: &robot,
                    chain: &chain,
                    joint_unit,
                    joints: &joints,
                    centres: &centres,
                    scans: scans.as_deref(),
                    frames: frames.as_deref(),
                    sigma: sigma.as_deref(),
                    groups: groups.as_deref(),
                    settings,
                },
                &dir,
                force,
            )
        })
        .map_err(|e| to_py_err(&e))?;
    Ok(written.postures)
}

/// `pipeline compare OUT_A OUT_B --json [--alpha] [--marker]`: the comparison as JSON.
#[pyfunction]
#[pyo3(signature = (out_a, out_b, alpha=0.05, marker=false))]
fn compare(
    py: Python<'_>,
    out_a: PathBuf,
    out_b: PathBuf,
    alpha: f64,
    marker: bool,
) -> PyResult<String> {
    let args = pipeline::compare::CompareArgs {
        out_a,
        out_b,
        json: true,
        alpha,
        marker,
    };
    let compared = py
        .detach(|| pipeline::compare::compare(&args))
        .map_err(|e| to_py_err(&e))?;
    serde_json::to_string(&compared).map_err(|e| CalibrationError::new_err(e.to_string()))
}

/// The `robot_calib` package's native half.
/// `pipeline fleet`'s first step ([`pipeline::fleet::list`]): the sessions under `root` and
/// where their outputs go under `out`, as JSON (what `fleet_run_entry` and `fleet_finish` take).
#[pyfunction]
fn fleet_list(py: Python<'_>, root: PathBuf, out: PathBuf) -> PyResult<String> {
    let listing = py
        .detach(|| pipeline::fleet::list(&root, &out))
        .map_err(|e| to_py_err(&e))?;
    serde_json::to_string(&listing).map_err(|e| value_error("listing", e))
}

fn listing_of(json: &str) -> PyResult<pipeline::fleet::Listing> {
    serde_json::from_str(json)
        .map_err(|e| value_error("listing", format!("not a fleet_list result: {e}")))
}

/// Runs entry `index` of a listing ([`pipeline::fleet::run_entry`]: the session through its
/// cache, its parameters partition written); returns its sessions.parquet row as JSON. A
/// session that fails is a row with its status, not an error.
#[pyfunction]
#[pyo3(signature = (listing, index, force=false))]
fn fleet_run_entry(py: Python<'_>, listing: &str, index: usize, force: bool) -> PyResult<String> {
    let listing = listing_of(listing)?;
    if index >= listing.entries.len() {
        return Err(value_error(
            "index",
            format!("{index}: the listing has {} entries", listing.entries.len()),
        ));
    }
    let row = py
        .detach(|| pipeline::fleet::run_entry(&listing, index, force))
        .map_err(|e| to_py_err(&e))?;
    serde_json::to_string(&row).map_err(|e| value_error("row", e))
}

/// The last step ([`pipeline::fleet::finish`]): sessions.parquet, changes.parquet and fleet.html
/// from every entry's row (JSON strings, in the listing's order); returns what it wrote as JSON.
#[pyfunction]
fn fleet_finish(py: Python<'_>, listing: &str, rows: Vec<String>) -> PyResult<String> {
    let listing = listing_of(listing)?;
    let rows: Vec<pipeline::fleet::SessionRow> = rows
        .iter()
        .enumerate()
        .map(|(i, r)| serde_json::from_str(r).map_err(|e| value_error(&format!("rows[{i}]"), e)))
        .collect::<PyResult<_>>()?;
    let done = py
        .detach(|| pipeline::fleet::finish(&listing, &rows))
        .map_err(|e| to_py_err(&e))?;
    serde_json::to_string(&done).map_err(|e| value_error("result", e))
}

#[pymodule]
mod _native {
    #[pymodule_export]
    use super::{
        compare, fleet_finish, fleet_list, fleet_run_entry, run, write_centres_session,
        CalibrationError,
    };
}
