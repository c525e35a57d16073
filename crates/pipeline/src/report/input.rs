//! Reading the output folder's tables: markers.parquet, distances.parquet, identification.json
//! (the output contract). Nothing else is read, so a report can be regenerated from these alone.
use std::collections::BTreeMap;
use std::fs::File;
use std::path::Path;

use anyhow::{Context, Result};
use polars::prelude::*;
use serde::Deserialize;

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

/// JSON has no NaN: writers emit `null` for it, which reads back as NaN (shown as "—").
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
pub struct ErrorStats {
    #[serde(deserialize_with = "nan_if_null")]
    pub mean: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub rms: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub max: f64,
}

#[derive(Debug, Clone, Deserialize)]
pub struct SetStats {
    pub pairs: usize,
    pub before: ErrorStats,
    pub after: ErrorStats,
}

#[derive(Debug, Clone, Deserialize)]
pub struct Iteration {
    pub iteration: usize,
    #[serde(deserialize_with = "nan_if_null")]
    pub max: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub mean: f64,
    #[serde(default)]
    pub rms: Option<f64>,
    #[serde(default)]
    pub step_norm: Option<f64>,
    #[serde(default)]
    pub lambda: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct Parameter {
    #[serde(default)]
    pub joint: Option<usize>,
    pub name: String,
    /// identified − nominal: mm for translations and the marker point, rad for rotations
    #[serde(deserialize_with = "nan_if_null")]
    pub value: f64,
    #[serde(default)]
    pub std: Option<f64>,
    #[serde(default)]
    pub identifiable: Option<bool>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct Screw {
    // also has `axis` (= w) and `point` (q); the report shows the screw (v, w)
    pub w: [f64; 3],
    pub v: [f64; 3],
}

#[derive(Debug, Clone, Deserialize)]
pub struct JointChange {
    pub name: String,
    pub nominal: Screw,
    pub calibrated: Screw,
    #[serde(deserialize_with = "nan_if_null")]
    pub tilt_deg: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub shift_mm: f64,
}

#[derive(Debug, Clone, Deserialize)]
pub struct Tool {
    pub nominal: [f64; 3],
    pub calibrated: [f64; 3],
}

#[derive(Debug, Clone, Deserialize)]
pub struct Method {
    pub pairs: usize,
    pub parameters: usize,
    pub rank: usize,
    #[serde(default)]
    pub singular_values: Vec<f64>,
    #[serde(default)]
    pub smallest_kept: Option<f64>,
    #[serde(default)]
    pub largest_dropped: Option<f64>,
    #[serde(default)]
    pub null_directions: Vec<String>,
}

#[derive(Debug, Clone, Copy, Deserialize)]
pub struct ScanCounts {
    pub total: usize,
    pub used: usize,
    pub flagged: usize,
    /// distinct scans (poses) among the used rows: fewer than `used` when a scan measures
    /// several markers
    #[serde(default)]
    pub poses: Option<usize>,
}

/// identification.json.
#[derive(Debug, Clone, Deserialize)]
pub struct Identification {
    pub robot: String,
    pub joints: usize,
    pub parameters: usize,
    pub rank: usize,
    #[serde(default)]
    pub threshold: Option<f64>,
    #[serde(default)]
    pub singular_values: Vec<f64>,
    #[serde(default)]
    pub smallest_kept: Option<f64>,
    #[serde(default)]
    pub largest_dropped: Option<f64>,
    #[serde(default)]
    pub converged: Option<bool>,
    #[serde(default)]
    pub iterations: Vec<Iteration>,
    #[serde(default)]
    pub parameter_list: Vec<Parameter>,
    #[serde(default)]
    pub null_directions: Vec<String>,
    #[serde(default)]
    pub joint_changes: Vec<JointChange>,
    #[serde(default)]
    pub tool: Option<Tool>,
    #[serde(default)]
    pub training: Option<SetStats>,
    #[serde(default)]
    pub validation: Option<SetStats>,
    #[serde(default)]
    pub methods: BTreeMap<String, Method>,
    #[serde(default)]
    pub scans: Option<ScanCounts>,
    /// observability indices of the training scans (planning model)
    #[serde(default)]
    pub observability: Option<Observability>,
    /// cross-validated accuracy (the contract's `accuracy`), read with calib's own type
    #[serde(default)]
    pub accuracy: Option<calib::Accuracy>,
    #[serde(default)]
    pub noise: Option<calib::NoiseModel>,
    #[serde(default)]
    pub model_choice: Option<ModelChoice>,
    #[serde(default)]
    pub repeatability: Option<Repeatability>,
    #[serde(default)]
    pub combinations: Vec<CombinationIn>,
    #[serde(default)]
    pub joint_offsets: Option<JointOffsets>,
    #[serde(default)]
    pub modified_dh: Option<ModifiedDh>,
}

/// The joint-offsets-only calibration (identification.json `joint_offsets`).
#[derive(Debug, Clone, Deserialize)]
pub struct JointOffsets {
    pub offsets_deg: BTreeMap<String, f64>,
    /// prismatic joints' offsets (mm)
    #[serde(default)]
    pub offsets_mm: BTreeMap<String, f64>,
    pub cv_rms: f64,
    pub nominal_rms: f64,
    pub full_rms: f64,
    pub captured: f64,
}

/// The calibrated robot's modified DH table (identification.json `modified_dh`).
#[derive(Debug, Clone, Deserialize)]
pub struct ModifiedDh {
    pub links: Vec<DhRow>,
    #[serde(default)]
    pub beta_pairs: Vec<(String, String)>,
    pub max_error_mm: f64,
}

#[derive(Debug, Clone, Deserialize)]
pub struct DhRow {
    pub joint: String,
    /// `revolute` or `prismatic` (q adds to d)
    #[serde(default)]
    pub kind: String,
    pub theta_offset_deg: f64,
    pub d: f64,
    pub a: f64,
    pub alpha_deg: f64,
    pub beta_deg: f64,
}

/// One identifiable combination (scaled coordinates, mm).
#[derive(Debug, Clone, Deserialize)]
pub struct CombinationIn {
    pub singular_value: f64,
    pub value: f64,
    pub std: f64,
    /// (parameter name, weight), largest first
    pub terms: Vec<(String, f64)>,
}

impl Identification {
    /// Joints named in the terms of the `k` least determined combinations, in joint order.
    pub fn weakest_joints(&self, k: usize) -> Vec<String> {
        let mut found = std::collections::BTreeSet::new();
        for c in self.combinations.iter().rev().take(k) {
            for (name, _) in &c.terms {
                if let Some(i) = self
                    .joint_changes
                    .iter()
                    .position(|j| name.starts_with(&format!("{} ", j.name)))
                {
                    found.insert(i);
                }
            }
        }
        found
            .into_iter()
            .map(|i| self.joint_changes[i].name.clone())
            .collect()
    }
}

#[derive(Debug, Clone, Deserialize)]
pub struct ModelChoice {
    pub tau_mm: Option<f64>,
    #[serde(default)]
    pub candidates: Vec<CandidateIn>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct CandidateIn {
    pub tau: Option<f64>,
    pub cv_rms: f64,
}

#[derive(Debug, Clone, Deserialize)]
pub struct Repeatability {
    #[serde(default)]
    pub groups: Vec<RepeatGroupIn>,
    pub rp_max: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct RepeatGroupIn {
    pub scans: Vec<String>,
    pub rp: f64,
}

#[derive(Debug, Clone, Deserialize)]
pub struct Observability {
    pub o1: f64,
    pub o3: f64,
    pub o4: f64,
    pub o5: f64,
    pub rank: usize,
}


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
