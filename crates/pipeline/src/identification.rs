//! identification.json: its one schema. `pipeline run` writes it (the identification stage
//! caches the body, the run adds the set statistics, the pairing, the prediction and the URDF
//! chain), `pipeline report` reads it, and `export --offsets` reads its `joint_offsets`. The
//! file's keys are the contract of ../shared/SESSION_FORMAT.md (extended in
//! docs/session-format.md): add, never rename or drop.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

fn nan() -> f64 {
    f64::NAN
}

/// JSON has no NaN: writers emit `null` for it, which reads back as NaN (shown as "—").
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// mean |e|, RMS and max |e| of a set of errors (mm).
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq)]
pub struct ErrorStats {
    #[serde(deserialize_with = "nan_if_null")]
    pub mean: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub rms: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub max: f64,
}

impl ErrorStats {
    /// The statistics of a set of errors (mm); `None` for none. The one place they are computed:
    /// the run's set statistics and the report's fallback for an older identification.json.
    pub fn of(errors: impl IntoIterator<Item = f64>) -> Option<ErrorStats> {
        let (mut n, mut sum, mut sq, mut max) = (0usize, 0.0, 0.0, 0.0f64);
        for e in errors {
            n += 1;
            sum += e.abs();
            sq += e * e;
            max = max.max(e.abs());
        }
        (n > 0).then(|| ErrorStats {
            mean: sum / n as f64,
            rms: (sq / n as f64).sqrt(),
            max,
        })
    }
}

#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct SetStats {
    pub pairs: usize,
    pub before: ErrorStats,
    pub after: ErrorStats,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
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

#[derive(Debug, Clone, Deserialize, Serialize)]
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

#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Screw {
    /// `revolute` or `prismatic`
    #[serde(default)]
    pub kind: String,
    /// the axis direction (= w for a revolute joint) and a point on it, mm
    #[serde(default)]
    pub axis: [f64; 3],
    #[serde(default)]
    pub point: [f64; 3],
    /// the screw (v, w), eq. (2): v = −w × q; a prismatic joint's is (axis, 0)
    pub w: [f64; 3],
    pub v: [f64; 3],
}

#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct JointChange {
    pub name: String,
    pub nominal: Screw,
    pub calibrated: Screw,
    #[serde(deserialize_with = "nan_if_null")]
    pub tilt_deg: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub shift_mm: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Tool {
    pub nominal: [f64; 3],
    pub calibrated: [f64; 3],
}

#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Method {
    pub pairs: usize,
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
    pub null_directions: Vec<String>,
}

#[derive(Debug, Clone, Copy, Deserialize, Serialize)]
pub struct ScanCounts {
    pub total: usize,
    pub used: usize,
    pub flagged: usize,
    /// distinct scans (poses) among the used rows: fewer than `used` when a scan measures
    /// several markers
    #[serde(default)]
    pub poses: Option<usize>,
}

/// identification.json, whole: the run writes it ([`crate::run`]), the report reads it.
/// Fields an older file may lack read as their default; `None` fields marked so are left out
/// when written (the file has no such key then), the others are written as `null`.
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Identification {
    pub robot: String,
    pub joints: usize,
    pub parameters: usize,
    pub rank: usize,
    /// parameters determined alone by the data
    #[serde(default)]
    pub identifiable_parameters: Option<usize>,
    /// = `accuracy.improved`
    #[serde(default)]
    pub improved: Option<bool>,
    /// the cross-validation fold of each scan id
    #[serde(default)]
    pub folds: BTreeMap<String, usize>,
    /// joints.csv `group`: how many groups of poses the folds keep whole (absent: no group
    /// column)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fold_groups: Option<usize>,
    #[serde(default)]
    pub markers: Vec<MarkerPoint>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pairing: Option<PairingInfo>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prediction: Option<PredictionInfo>,
    /// a URDF robot's chain and marker
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub urdf: Option<UrdfInfo>,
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
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training: Option<SetStats>,
    /// `null` without a validation set
    #[serde(default)]
    pub validation: Option<SetStats>,
    #[serde(default)]
    pub methods: BTreeMap<String, Method>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scans: Option<ScanCounts>,
    /// observability indices of the training scans (planning model)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observability: Option<Observability>,
    /// cross-validated accuracy (the contract's `accuracy`), read with calib's own type
    #[serde(default)]
    pub accuracy: Option<calib::Accuracy>,
    #[serde(default)]
    pub noise: Option<calib::NoiseModel>,
    #[serde(default)]
    pub model_choice: Option<ModelChoice>,
    /// the nested model families cross-validated on the same left-out pairs and the one chosen
    /// (an older file has none)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_family: Option<ModelFamily>,
    #[serde(default)]
    pub repeatability: Option<Repeatability>,
    #[serde(default)]
    pub combinations: Vec<Combination>,
    #[serde(default)]
    pub joint_offsets: Option<JointOffsets>,
    #[serde(default)]
    pub modified_dh: Option<ModifiedDh>,
    /// `[measurement] observations` the calibration fitted: `distances` or `positions`
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observations: Option<calib::calibrate::Observations>,
    /// positions: each frame's rigid transform and its σ, by frame name
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub frames: BTreeMap<String, FrameInfo>,
    /// the other observations on the same folds and pairs: which the data favour
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alternative: Option<calib::calibrate::Alternative>,
    /// the model families cross-validated and the compliance of each loaded joint (only when
    /// the session's masses load some joint)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub compliance: Option<ComplianceInfo>,
    /// the geometric fit's covariance and identifiable combinations, whole: what `pipeline
    /// compare` tests (an older file has none)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimate: Option<EstimateInfo>,
    /// session.toml `robot_id` (default: the robot's name): which physical robot this is
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot_id: Option<String>,
    /// session.toml `date` (YYYY-MM-DD), when given
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub date: Option<String>,
    /// the groups that may disagree (frames, placements, single-joint sweeps) left out whole:
    /// whether the chosen family's gain holds there (an older file, or a session without such
    /// groups, has none)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub group_check: Option<GroupCheckInfo>,
}

/// identification.json `group_check` (issue 44): the geometric family the scan folds chose,
/// cross-validated on folds that leave out whole groups, against the nominal.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct GroupCheckInfo {
    /// `frames`, `placements` (of listed pairs) or `sweeps`
    pub kind: calib::calibrate::GroupKind,
    pub groups: usize,
    pub scans: usize,
    pub folds: usize,
    pub pairs: usize,
    /// the family checked (the one the scan folds chose)
    pub family: calib::Family,
    /// its cross-validated distance RMS on the scan folds, mm
    pub family_scan_rms: f64,
    /// distance RMS on these folds' left-out pairs, mm
    pub nominal_rms: f64,
    pub family_rms: f64,
    /// the family does better than the nominal there; when not, the nominal is the result
    pub holds: bool,
    /// each group whose left-out pairs were scored
    pub per_group: Vec<GroupInfo>,
    pub rule: String,
}

impl GroupCheckInfo {
    /// `whole sweeps left out (0.3 mm against 0.2 mm on 180 pairs)`, lengths by `mm`.
    pub fn left_out_whole(&self, mm: impl Fn(f64) -> String) -> String {
        format!(
            "whole {} left out ({} mm against {} mm on {} pairs)",
            self.kind.name(),
            mm(self.family_rms),
            mm(self.nominal_rms),
            self.pairs
        )
    }

    /// The groups the family predicts worse than the nominal, as ` (worse than the nominal on
    /// the sweep from scan 10: 1.1508 mm against 0.0559 mm; …)`; empty when none.
    pub fn disagreeing(&self) -> String {
        let names: Vec<String> = self
            .per_group
            .iter()
            .filter(|p| p.disagrees)
            .map(|p| {
                let group = match self.kind {
                    calib::calibrate::GroupKind::Frames => format!("frame {}", p.frame),
                    calib::calibrate::GroupKind::Placements => {
                        format!("the placement from scan {}", p.first_scan)
                    }
                    calib::calibrate::GroupKind::Sweeps => {
                        format!("the sweep from scan {}", p.first_scan)
                    }
                };
                format!(
                    "{group}: {:.4} mm against {:.4} mm",
                    p.family_rms, p.nominal_rms
                )
            })
            .collect();
        if names.is_empty() {
            String::new()
        } else {
            format!(" (worse than the nominal on {})", names.join("; "))
        }
    }
}

/// One group of `group_check`, named by its first scan and its frame.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct GroupInfo {
    pub first_scan: String,
    pub frame: String,
    pub scans: usize,
    pub pairs: usize,
    pub nominal_rms: f64,
    pub family_rms: f64,
    /// the family predicts this group worse than the nominal
    pub disagrees: bool,
}

/// identification.json `estimate`: with `parameter_list` (names, joints, values: the deviation
/// from the nominal), all that is needed to test two calibrations against each other
/// ([`calib::compare`]). Every vector is in `parameter_list`'s order.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct EstimateInfo {
    /// each parameter's scale: scaled = natural / scale (mm for a translation, mm/rad)
    pub scales: Vec<f64>,
    /// the deviation from the nominal of the fit without Tikhonov's prior, when the chosen model
    /// has one (its `parameter_list` values are shrunk toward the nominal); without a prior the
    /// deviation is `parameter_list`'s values
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deviation: Option<Vec<f64>>,
    /// the covariance of the deviation, natural units (mm, rad), row by row
    pub covariance: Vec<Vec<f64>>,
    /// the identifiable combinations (`rank` of them) as unit vectors in scaled coordinates
    pub identifiable: Vec<Vec<f64>>,
    /// where `covariance` comes from: `jackknife` (refits with scans left out, on `dof`
    /// degrees of freedom) or `sandwich` (the noise model's, its noise estimated on `dof`)
    pub covariance_source: String,
    /// the covariance's degrees of freedom
    pub dof: f64,
}

impl Identification {
    /// The calibration as [`calib::compare`] reads it; `None` for a file without `estimate`
    /// (written before it existed) or whose parts do not fit together.
    pub fn compare_estimate(&self) -> Option<calib::compare::Estimate> {
        let e = self.estimate.as_ref()?;
        let p = self.parameter_list.len();
        let fits = e.scales.len() == p
            && e.deviation.as_ref().is_none_or(|d| d.len() == p)
            && e.covariance.len() == p
            && e.covariance.iter().all(|r| r.len() == p)
            && e.identifiable.iter().all(|v| v.len() == p);
        if !fits {
            return None;
        }
        Some(calib::compare::Estimate {
            names: self.parameter_list.iter().map(|q| q.name.clone()).collect(),
            joint: self.parameter_list.iter().map(|q| q.joint).collect(),
            scales: e.scales.clone(),
            deviation: e
                .deviation
                .clone()
                .unwrap_or_else(|| self.parameter_list.iter().map(|q| q.value).collect()),
            covariance: nalgebra::DMatrix::from_fn(p, p, |i, j| e.covariance[i][j]),
            identifiable: e.identifiable.clone(),
            dof: match (
                e.covariance_source.as_str(),
                e.dof.is_finite() && e.dof > 0.0,
            ) {
                ("jackknife", true) => calib::compare::Dof::Jackknife(e.dof),
                (_, true) => calib::compare::Dof::Noise(e.dof),
                _ => calib::compare::Dof::Known,
            },
        })
    }
}

/// identification.json `compliance`: the families, their cross-validated distance RMS, the
/// family chosen, and each loaded joint's compliance.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct ComplianceInfo {
    /// `nominal`, `offsets`, `geometry` or `geometry+compliance` (as `model_family.chosen`)
    pub family: String,
    /// each family's cross-validated distance RMS on the same left-out pairs (mm; `null`: not
    /// fitted in every fold)
    pub families: Vec<FamilyInfo>,
    /// standard error of the difference of mean squares, compliance against the geometric
    /// choice (mm²)
    pub se_mm2: f64,
    /// the rule that chose
    pub rule: String,
    /// the compliance family's Tikhonov τ (mm; `null`: none)
    pub tau_mm: Option<f64>,
    /// folds that leave out whole single-joint sweeps, when the scans have any: each family's
    /// cross-validated RMS there (the family is chosen only if it does no worse there)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sweep_folds: Option<calib::calibrate::SweepFolds>,
    /// direction of gravity in the base frame (unit)
    pub gravity_direction: [f64; 3],
    /// the masses the torques come from, kg
    pub mass_kg: f64,
    /// the masses are made up (`[gravity] compliance = "links"`, the robot has none): the
    /// torques have gravity's shape, the compliances are per made-up N·m, and there is no
    /// stiffness
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub made_up_masses: bool,
    /// per loaded joint, fitted on every scan (used only when `family` is `geometry+compliance`)
    pub joints: Vec<JointCompliance>,
    /// what other tools' files cannot carry
    pub note: String,
}

/// One family's cross-validated RMS.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct FamilyInfo {
    pub family: String,
    pub cv_rms: Option<f64>,
}

/// One loaded joint's compliance.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct JointCompliance {
    pub joint: String,
    /// `rad/(N·m)`, or `mm/N` for a prismatic joint
    pub unit: String,
    pub compliance: f64,
    pub std: f64,
    /// `1 / compliance` (N·m/rad or N/mm); `null` when the compliance is not positive
    pub stiffness: Option<f64>,
    /// RMS of the gravity torque over the scans (N·m or N)
    pub torque_rms: f64,
}

/// Positions: one frame's transform (identification.json `frames.<name>`).
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct FrameInfo {
    /// 4×4 row-major, mm: the frame's coordinates of a point given in the calibrated robot's
    /// base frame (`frame_from_base`)
    pub matrix: [[f64; 4]; 4],
    /// σ of the base origin's coordinates in the frame, mm
    pub sigma_translation_mm: [f64; 3],
    /// σ of the frame's rotation about its own x, y, z axes, degrees
    pub sigma_rotation_deg: [f64; 3],
    /// scans in the frame
    pub scans: usize,
}

/// The joint-offsets-only calibration (identification.json `joint_offsets`).
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct JointOffsets {
    pub offsets_deg: BTreeMap<String, f64>,
    /// prismatic joints' offsets (mm)
    #[serde(default)]
    pub offsets_mm: BTreeMap<String, f64>,
    /// the marker point's change at home, mm
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub marker_shift: Option<[f64; 3]>,
    #[serde(deserialize_with = "nan_if_null")]
    pub cv_rms: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub nominal_rms: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub full_rms: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub captured: f64,
}

/// The calibrated robot's modified DH table (identification.json `modified_dh`).
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct ModifiedDh {
    pub links: Vec<DhRow>,
    /// the marker point in the last frame, mm
    #[serde(default)]
    pub tool: [f64; 3],
    /// base_from_frame0, row-major 4×4, mm
    #[serde(default)]
    pub base: [[f64; 4]; 4],
    #[serde(default)]
    pub beta_pairs: Vec<(String, String)>,
    #[serde(deserialize_with = "nan_if_null")]
    pub max_error_mm: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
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
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Combination {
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

/// identification.json `model_family`: the families from the simplest, each one's
/// cross-validated distance RMS, the family it was compared with and the standard error of that
/// difference, and the one chosen.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
pub struct ModelFamily {
    /// `nominal`, `offsets`, `geometry` or `geometry+compliance`
    pub chosen: calib::Family,
    pub families: Vec<calib::FamilyScore>,
    pub rule: String,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct ModelChoice {
    pub tau_mm: Option<f64>,
    #[serde(default)]
    pub candidates: Vec<Candidate>,
    #[serde(default)]
    pub rule: String,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Candidate {
    pub tau: Option<f64>,
    pub cv_rms: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Repeatability {
    #[serde(default)]
    pub groups: Vec<RepeatGroup>,
    pub rp_max: Option<f64>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct RepeatGroup {
    pub scans: Vec<String>,
    /// mean distance of the centres from their barycentre and its σ, mm
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub mean_l: f64,
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub s_l: f64,
    pub rp: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Observability {
    pub o1: f64,
    pub o3: f64,
    pub o4: f64,
    pub o5: f64,
    pub rank: usize,
    /// pairs with a non-zero nominal distance
    #[serde(default)]
    pub pairs: usize,
}

/// A marker point, nominal and calibrated (tool frame, mm).
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct MarkerPoint {
    pub name: String,
    pub nominal: [f64; 3],
    pub calibrated: [f64; 3],
}

/// How the scans were paired (session.toml `[measurement] pairs`) and the pairs left out.
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct PairingInfo {
    /// the rule as session.toml names it (`auto` by default)
    pub rule: String,
    pub explicit_unusable: usize,
    pub explicit_crossing: usize,
    pub explicit_cross_frame: usize,
    /// `from-first`: the anchor scan, and the validation set's
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub anchor: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_anchor: Option<Option<String>>,
    /// pairs formed in all (training and validation)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pairs: Option<usize>,
    /// what formed the pairs of each frame, marker and set (not for explicit pairs)
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub groups: Vec<PairGroupInfo>,
}

/// The pairs of one frame, marker and set, and the rule that formed them (`all`, `random`,
/// `from-first`, `chain`).
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct PairGroupInfo {
    pub frame: String,
    pub marker: String,
    pub set: String,
    pub scans: usize,
    pub pairs: usize,
    pub formed: String,
    /// `random`: the partners of every scan
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub partners: Option<usize>,
}

/// The accuracy the noise model predicts, and from what.
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct PredictionInfo {
    pub validation_rms: Option<f64>,
    pub source: String,
    pub marker_sigma: Option<f64>,
    pub joint_repeatability_deg: f64,
}

/// A URDF robot: the chain calibrated and its marker (tip frame, mm).
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct UrdfInfo {
    pub base_link: String,
    pub tip_link: String,
    pub marker: [f64; 3],
    pub calibrated_marker: [f64; 3],
    /// the session's URDF (an absolute path where the session's was), for
    /// `export --ur-calibration`
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file: Option<String>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;

    /// Every key of `view`, at every depth, is in `file` with the same value (`path`: where).
    fn assert_read_as_written(view: &Value, file: &Value, path: &str) {
        match (view, file) {
            (Value::Object(v), Value::Object(f)) => {
                for (k, vv) in v {
                    let fv = f
                        .get(k)
                        .unwrap_or_else(|| panic!("`{path}.{k}` is in one and not in the other"));
                    assert_read_as_written(vv, fv, &format!("{path}.{k}"));
                }
            }
            (Value::Array(v), Value::Array(f)) => {
                assert_eq!(v.len(), f.len(), "`{path}`: array length");
                for (i, (vv, fv)) in v.iter().zip(f).enumerate() {
                    assert_read_as_written(vv, fv, &format!("{path}[{i}]"));
                }
            }
            _ => assert_eq!(view, file, "`{path}`: another value"),
        }
    }

    /// The schema against what a real run writes: read back and written again, identification.json
    /// is the same, key for key and value for value (a key the schema lacks would be dropped, a
    /// renamed one would read as its default); and the contract's required keys
    /// (SESSION_FORMAT.md) are there.
    #[test]
    fn a_real_run_reads_back_as_written() {
        let session =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/raw/session1");
        let out = tempfile::tempdir().unwrap();
        crate::run::run(
            &crate::run::RunOptions {
                session,
                out: Some(out.path().to_path_buf()),
                jobs: 2,
                force: false,
            },
            &crate::Silent,
        )
        .unwrap();
        let text = std::fs::read_to_string(out.path().join("identification.json")).unwrap();
        let file: Value = serde_json::from_str(&text).unwrap();
        let read: Identification = serde_json::from_str(&text).unwrap();
        let view = serde_json::to_value(&read).unwrap();
        assert_read_as_written(&view, &file, "identification");
        assert_read_as_written(&file, &view, "identification (written again)");
        // SESSION_FORMAT.md: at least these
        for key in [
            "rank",
            "parameters",
            "singular_values",
            "iterations",
            "parameter_list",
        ] {
            assert!(file.get(key).is_some(), "{key}");
        }
        assert!(file["parameter_list"][0].get("std").is_some());
        for key in [
            "nominal_rms",
            "calibrated_rms",
            "predicted_rms",
            "folds",
            "improved",
        ] {
            assert!(file["accuracy"].get(key).is_some(), "accuracy.{key}");
        }
    }
}
