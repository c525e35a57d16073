//! Reading the output folder's tables: markers.parquet, distances.parquet, identification.json
//! (the output contract). Nothing else is read, so a report can be regenerated from these alone.
use std::fs::File;
use std::path::Path;

use anyhow::{Context, Result};
use polars::prelude::*;

/// One row of markers.parquet: one scan id.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    pub scan: String,
    pub file: Option<String>,
    /// "ok" or why the scan was not used
    pub status: String,
    /// "train" | "validation" | None when not usable
    pub set: Option<String>,
    /// marker centre, mm, scanner frame
    pub centre: Option<[f64; 3]>,
    /// sqrt(trace(cov)/3), mm
    pub sigma: Option<f64>,
    /// sphere-fit residual, mm
    pub rms: Option<f64>,
    pub inliers: Option<i64>,
    pub points: Option<i64>,
    pub dropped_non_finite: Option<i64>,
    pub free_radius: Option<f64>,
    pub cap_half_angle_deg: Option<f64>,
    /// `scan` or `centres` (older tables: none)
    pub source: Option<String>,
    /// instrument station or fixture placement (older tables: none)
    pub frame: Option<String>,
    /// the robot.toml marker measured (older tables: none, the tool)
    pub marker: Option<String>,
}

impl Marker {
    pub fn is_ok(&self) -> bool {
        self.status == "ok"
    }
}

/// One row of distances.parquet: one scan pair used.
#[derive(Debug, Clone, PartialEq)]
pub struct Pair {
    pub scan_a: String,
    pub scan_b: String,
    pub measured: f64,
    pub nominal: f64,
    pub sigma: Option<f64>,
    pub weight: Option<f64>,
    pub mode: Option<String>,
    /// "train" | "validation"
    pub set: String,
    pub calibrated: Option<f64>,
    /// measured − nominal, mm
    pub residual_before: f64,
    /// measured − calibrated, mm
    pub residual_after: f64,
    /// measured − predicted by the model fitted without the pair's scans (None: not left out)
    pub cv_residual: Option<f64>,
    /// instrument station or fixture placement (older tables: none)
    pub frame: Option<String>,
    /// the marker both centres are of (older tables: none)
    pub marker: Option<String>,
}

impl Pair {
    pub fn is_validation(&self) -> bool {
        self.set == "validation"
    }
}

pub use crate::identification::*;

/// Everything the report is made from.
#[derive(Debug, Clone)]
pub struct Inputs {
    pub markers: Vec<Marker>,
    pub pairs: Vec<Pair>,
    pub identification: Identification,
}

impl Inputs {
    pub fn read(out_dir: &Path) -> Result<Self> {
        let ident_path = out_dir.join("identification.json");
        let text = std::fs::read_to_string(&ident_path)
            .with_context(|| format!("reading {}", ident_path.display()))?;
        let identification: Identification = serde_json::from_str(&text)
            .with_context(|| format!("parsing {}", ident_path.display()))?;
        let markers = read_markers(&out_dir.join("markers.parquet"))?;
        let pairs = read_pairs(&out_dir.join("distances.parquet"))?;
        Ok(Inputs {
            markers,
            pairs,
            identification,
        })
    }
}

fn read_parquet(path: &Path) -> Result<DataFrame> {
    let file = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    anyhow::Context::with_context(ParquetReader::new(file).finish(), || {
        format!("reading {}", path.display())
    })
}

/// A string column; `None` if the table has no such column (optional columns).
fn opt_str(df: &DataFrame, name: &str) -> Result<Option<Vec<Option<String>>>> {
    let Ok(col) = df.column(name) else {
        return Ok(None);
    };
    let col = col.cast(&DataType::String)?;
    Ok(Some(
        col.str()?.iter().map(|s| s.map(str::to_owned)).collect(),
    ))
}

fn opt_f64(df: &DataFrame, name: &str) -> Result<Option<Vec<Option<f64>>>> {
    let Ok(col) = df.column(name) else {
        return Ok(None);
    };
    let col = col.cast(&DataType::Float64)?;
    // NaN is treated like null: the report shows "—" for both
    Ok(Some(
        col.f64()?
            .iter()
            .map(|v| v.filter(|x| x.is_finite()))
            .collect(),
    ))
}

fn opt_i64(df: &DataFrame, name: &str) -> Result<Option<Vec<Option<i64>>>> {
    let Ok(col) = df.column(name) else {
        return Ok(None);
    };
    let col = col.cast(&DataType::Int64)?;
    Ok(Some(col.i64()?.iter().collect()))
}

fn req<T>(v: Option<T>, table: &Path, name: &str) -> Result<T> {
    v.with_context(|| format!("{} has no column `{name}`", table.display()))
}

fn nulls<T: Clone>(v: Option<Vec<Option<T>>>, n: usize) -> Vec<Option<T>> {
    v.unwrap_or_else(|| vec![None; n])
}

pub fn read_markers(path: &Path) -> Result<Vec<Marker>> {
    let df = read_parquet(path)?;
    let n = df.height();
    let scan = req(opt_str(&df, "scan")?, path, "scan")?;
    let status = req(opt_str(&df, "status")?, path, "status")?;
    let file = nulls(opt_str(&df, "file")?, n);
    let set = nulls(opt_str(&df, "set")?, n);
    let x = nulls(opt_f64(&df, "x")?, n);
    let y = nulls(opt_f64(&df, "y")?, n);
    let z = nulls(opt_f64(&df, "z")?, n);
    let sigma = nulls(opt_f64(&df, "sigma")?, n);
    let rms = nulls(opt_f64(&df, "rms")?, n);
    let inliers = nulls(opt_i64(&df, "inliers")?, n);
    let points = nulls(opt_i64(&df, "points")?, n);
    let dropped = nulls(opt_i64(&df, "dropped_non_finite")?, n);
    let free_radius = nulls(opt_f64(&df, "free_radius")?, n);
    let cap = nulls(opt_f64(&df, "cap_half_angle_deg")?, n);
    let source = nulls(opt_str(&df, "source")?, n);
    let frame = nulls(opt_str(&df, "frame")?, n);
    let marker = nulls(opt_str(&df, "marker")?, n);
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let centre = match (x[i], y[i], z[i]) {
            (Some(x), Some(y), Some(z)) => Some([x, y, z]),
            _ => None,
        };
        out.push(Marker {
            scan: scan[i].clone().unwrap_or_default(),
            file: file[i].clone(),
            status: status[i].clone().unwrap_or_else(|| "unknown".to_owned()),
            set: set[i].clone(),
            centre,
            sigma: sigma[i],
            rms: rms[i],
            inliers: inliers[i],
            points: points[i],
            dropped_non_finite: dropped[i],
            free_radius: free_radius[i],
            cap_half_angle_deg: cap[i],
            source: source[i].clone(),
            frame: frame[i].clone(),
            marker: marker[i].clone(),
        });
    }
    Ok(out)
}

pub fn read_pairs(path: &Path) -> Result<Vec<Pair>> {
    let df = read_parquet(path)?;
    let n = df.height();
    let scan_a = req(opt_str(&df, "scan_a")?, path, "scan_a")?;
    let scan_b = req(opt_str(&df, "scan_b")?, path, "scan_b")?;
    let measured = req(opt_f64(&df, "measured")?, path, "measured")?;
    let nominal = req(opt_f64(&df, "nominal")?, path, "nominal")?;
    let set = req(opt_str(&df, "set")?, path, "set")?;
    let sigma = nulls(opt_f64(&df, "sigma")?, n);
    let weight = nulls(opt_f64(&df, "weight")?, n);
    let mode = nulls(opt_str(&df, "mode")?, n);
    let calibrated = nulls(opt_f64(&df, "calibrated")?, n);
    let before = nulls(opt_f64(&df, "residual_before")?, n);
    let after = nulls(opt_f64(&df, "residual_after")?, n);
    let cv = nulls(opt_f64(&df, "cv_residual")?, n);
    let frame = nulls(opt_str(&df, "frame")?, n);
    let marker = nulls(opt_str(&df, "marker")?, n);
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let (Some(m), Some(nom)) = (measured[i], nominal[i]) else {
            anyhow::bail!(
                "{}: row {i} has no measured or nominal distance",
                path.display()
            );
        };
        let residual_after = after[i].or(calibrated[i].map(|c| m - c)).with_context(|| {
            format!(
                "{}: row {i} has neither residual_after nor calibrated",
                path.display()
            )
        })?;
        out.push(Pair {
            scan_a: scan_a[i].clone().unwrap_or_default(),
            scan_b: scan_b[i].clone().unwrap_or_default(),
            measured: m,
            nominal: nom,
            sigma: sigma[i],
            weight: weight[i],
            mode: mode[i].clone(),
            set: set[i].clone().unwrap_or_else(|| "train".to_owned()),
            calibrated: calibrated[i],
            residual_before: before[i].unwrap_or(m - nom),
            residual_after,
            cv_residual: cv[i],
            frame: frame[i].clone(),
            marker: marker[i].clone(),
        });
    }
    Ok(out)
}
