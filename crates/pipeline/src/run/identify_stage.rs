//! Stage 3: the calibration, its cache key and identification.json's body.

use std::collections::BTreeMap;

use anyhow::Result;
use calib::{Identification, Measurement, Method, Robot};
use nalgebra::Vector3;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::cache::KeyBuilder;
use crate::distances::{DistanceRow, Pairing, Set, UsableScan};
use crate::identification::{self as file};
use crate::session::Session;

/// Bump when identification (or what identification.json holds) changes.
pub const IDENTIFICATION_STAGE_VERSION: u32 = 2;
/// The identification stage's own code (this file and the run's, which write
/// identification.json's body, and its schema); with every file of calib
/// (`calib::SOURCE_HASHES`) it is part of the stage's key, so that a fixed solver never answers
/// from an old cache entry.
const IDENTIFICATION_SOURCES: &[&str] = &[
    include_str!("mod.rs"),
    include_str!("identify_stage.rs"),
    include_str!("../identification.rs"),
];

/// Stage 3's cache key: the code, the robot, the options, the pairing, and every scan and
/// pair the calibration sees (what it computes from, and nothing else).
pub(super) fn identification_key(
    session: &Session,
    cal_opts: &calib::CalibrateOptions,
    pairing: &Pairing,
    cal_scans: &[&UsableScan],
    pairs: &[DistanceRow],
) -> String {
    let mut key = KeyBuilder::new("identification", IDENTIFICATION_STAGE_VERSION)
        .code(IDENTIFICATION_SOURCES)
        .code_hashes("calib", calib::SOURCE_HASHES, &[])
        .part("robot", session.robot_toml.as_bytes())
        .part("options", format!("{cal_opts:?}").as_bytes())
        .part("pairing", pairing.key().as_bytes());
    for s in cal_scans {
        key = key.part(
            "scan",
            format!(
                "{}|{}|{}|{:?}|{:?}|{:?}",
                s.scan,
                s.frame,
                s.marker,
                s.theta,
                s.center.as_slice(),
                s.covariance.as_slice()
            )
            .as_bytes(),
        );
    }
    for p in pairs {
        key = key.part(
            "pair",
            format!(
                "{}|{}|{:?}|{:?}|{:e}|{:e}|{}",
                p.scan_a,
                p.scan_b,
                p.theta_a,
                p.theta_b,
                p.measured,
                p.sigma,
                p.set.name()
            )
            .as_bytes(),
        );
    }
    key.finish()
}

/// What the identification stage leaves in the cache: the calibrated model and the body of
/// identification.json (set statistics are added from the distance rows on every run).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(super) struct StoredIdentification {
    pub(super) calibrated_toml: String,
    pub(super) rank: usize,
    pub(super) parameters: usize,
    pub(super) json: file::Identification,
    pub(super) accuracy: Option<calib::Accuracy>,
    /// per fitted pair ([`pair_key`]): the noise model's σ and the left-out residual
    pub(super) pair_info: BTreeMap<String, PairInfo>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub(super) struct PairInfo {
    pub(super) sigma: Option<f64>,
    pub(super) cv_residual: Option<f64>,
}

pub(super) fn pair_key(a: &str, b: &str, marker: usize) -> String {
    if marker == 0 {
        format!("{a}\u{1f}{b}")
    } else {
        format!("{a}\u{1f}{b}\u{1f}{marker}")
    }
}

/// A prior of the positioning noise per coordinate (mm) from the joint repeatability σ (deg):
/// `σθ · L · √(n/3)`, every joint moving the marker by about the characteristic length `L`.
pub(super) fn positioning_prior(robot: &Robot, joint_repeatability_deg: f64) -> Option<f64> {
    // an angle's repeatability: the revolute joints only (a prismatic joint's is a length)
    let revolute = robot.joints.iter().filter(|j| !j.is_prismatic()).count();
    (joint_repeatability_deg > 0.0 && revolute > 0).then(|| {
        joint_repeatability_deg.to_radians()
            * calib::model::characteristic_length(robot)
            * (revolute as f64 / 3.0).sqrt()
    })
}

// identification.json's records from calib's results (identification.rs is the schema)
impl From<&calib::IterationStats> for file::Iteration {
    fn from(i: &calib::IterationStats) -> Self {
        file::Iteration {
            iteration: i.iteration,
            max: i.max,
            mean: i.mean,
            rms: Some(i.rms),
            step_norm: Some(i.step_norm),
            lambda: Some(i.lambda),
        }
    }
}

impl From<&calib::ParameterEstimate> for file::Parameter {
    fn from(e: &calib::ParameterEstimate) -> Self {
        file::Parameter {
            joint: e.joint,
            name: e.name.clone(),
            value: e.value,
            std: Some(e.std),
            identifiable: Some(e.identifiable),
        }
    }
}

impl From<&calib::calibrate::Candidate> for file::Candidate {
    fn from(c: &calib::calibrate::Candidate) -> Self {
        file::Candidate {
            tau: c.tau,
            cv_rms: c.cv_rms,
        }
    }
}

impl From<&calib::calibrate::Combination> for file::Combination {
    fn from(c: &calib::calibrate::Combination) -> Self {
        file::Combination {
            singular_value: c.singular_value,
            value: c.value,
            std: c.std,
            terms: c.terms.clone(),
        }
    }
}

impl file::RepeatGroup {
    /// A repeated pose, its scans named by `id_of` (scan index → id).
    fn of(g: &calib::calibrate::RepeatGroup, id_of: impl Fn(usize) -> String) -> Self {
        file::RepeatGroup {
            scans: g.scans.iter().map(|&i| id_of(i)).collect(),
            mean_l: g.mean_l,
            s_l: g.s_l,
            rp: g.rp,
        }
    }
}

/// Every marker point, nominal and calibrated.
fn marker_points(nominal: &Robot, calibrated: &Robot) -> Vec<file::MarkerPoint> {
    (0..nominal.n_markers())
        .map(|m| file::MarkerPoint {
            name: nominal.marker_names()[m].clone(),
            nominal: v3(&nominal.marker_point(m)),
            calibrated: v3(&calibrated.marker_point(m)),
        })
        .collect()
}

/// Stage 3 on a cache miss: `calib::calibrate`, the identifiability of each measurement method, and
/// identification.json's body.
#[expect(
    clippy::too_many_lines,
    reason = "after the helpers above and below, what remains is the struct literal of identification.json, one field per line in the order of the schema, identification.rs, which is easier to check against it in one piece."
)]
pub(super) fn identify_stage(
    session: &Session,
    scans: &[&UsableScan],
    fit_pairs: &[(usize, usize)],
    rows: &[DistanceRow],
    opts: &calib::CalibrateOptions,
    progress: &dyn crate::Progress,
) -> Result<StoredIdentification> {
    let nominal = &session.robot;
    let (centres, frame_names) = scan_centres(scans);
    let report =
        |done: usize, total: usize| progress.step(crate::Stage::Identification, done, total);
    let cal = calib::calibrate_with_progress(nominal, &centres, fit_pairs, opts, &report);
    progress.finished(crate::Stage::Identification);
    let cal = cal.map_err(|e| {
        let why = match e {
            // name the frame, and say what would do
            calib::IdentifyError::FrameDegenerate { frame, positions } => format!(
                "frame `{}`: {positions} usable scans, {}: positions need at least 3 poses not on one line in each frame (remove the frame's rows, add poses, or use observations = \"distances\")",
                frame_names[frame],
                if positions >= 3 { "all at one place or on one line" } else { "too few" }
            ),
            e => e.to_string(),
        };
        anyhow::anyhow!("{}: identification: {why}", session.dir.display())
    })?;
    let result: &Identification = &cal.identification;
    let mut calibrated_toml = cal.robot.to_toml_string();
    if let Some(c) = cal.compliance.as_ref().filter(|c| c.chosen) {
        let pairs: Vec<(usize, f64)> = c
            .joints
            .iter()
            .copied()
            .zip(c.coefficients.iter().copied())
            .collect();
        calibrated_toml.push_str(&calib::robot::compliance_to_toml(&cal.robot, &pairs));
    }
    let methods = methods_of(nominal, rows);

    let joint_changes = joint_changes(nominal, &cal.robot);
    let id_of = |i: usize| scans[i].scan.clone();
    let pair_info = pair_info_of(scans, &cal);
    let folds: BTreeMap<String, usize> = cal
        .fold_of
        .iter()
        .enumerate()
        .filter_map(|(i, f)| f.map(|f| (id_of(i), f)))
        .collect();
    let repeats: Vec<file::RepeatGroup> = cal
        .repeats
        .iter()
        .map(|g| file::RepeatGroup::of(g, id_of))
        .collect();
    let estimated = result.estimates.iter().filter(|e| e.identifiable).count();
    // for controllers: joint offsets alone (cross-validated on the same folds), and the
    // calibrated robot as a modified DH table (checked against the model like `pipeline export`)
    let joint_offsets = joint_offsets_of(nominal, &centres, &cal);
    let modified_dh = modified_dh_of(&cal.robot);
    let json = file::Identification {
        robot: nominal.name.clone(),
        joints: nominal.dof(),
        parameters: result.parameters,
        rank: result.rank,
        identifiable_parameters: Some(estimated),
        improved: Some(cal.accuracy.improved),
        folds,
        fold_groups: opts
            .groups
            .iter()
            .flatten()
            .max()
            .map(|g| g + 1),
        markers: marker_points(nominal, &cal.robot),
        threshold: Some(result.threshold),
        singular_values: result.singular_values.clone(),
        smallest_kept: result.singular_values.get(result.rank.wrapping_sub(1)).copied(),
        largest_dropped: result.singular_values.get(result.rank).copied(),
        converged: Some(result.converged),
        iterations: result.iterations.iter().map(file::Iteration::from).collect(),
        parameter_list: result.estimates.iter().map(file::Parameter::from).collect(),
        null_directions: result.null_directions.clone(),
        joint_changes,
        tool: Some(file::Tool {
            nominal: v3(&nominal.tool),
            calibrated: v3(&cal.robot.tool),
        }),
        methods,
        accuracy: Some(cal.accuracy.clone()),
        noise: Some(cal.noise.clone()),
        model_choice: Some(file::ModelChoice {
            tau_mm: cal.tau,
            candidates: cal.candidates.iter().map(file::Candidate::from).collect(),
            rule: "least Tikhonov shrinkage within one standard error of the best cross-validated candidate; the nominal wins unless a candidate beats it".into(),
        }),
        model_family: Some(file::ModelFamily {
            chosen: cal.family,
            families: cal.families.clone(),
            rule: format!(
                "the families are nested (nominal, offsets, geometry, geometry+compliance) and scored on the same left-out pairs; the offsets and the geometry replace the nominal only when their cross-validated mean square beats it by more than {0} standard errors (folds as the units), and of the two that do, the smaller mean square is taken (the offsets on a tie); geometry+compliance is taken when it beats that choice and the nominal by {0} standard errors and, when the session has groups that may disagree (frames, placements that pairs.csv joins, single-joint sweeps), does no worse on folds that leave out whole groups; the offsets and the geometry replace the nominal only when they also beat it there (group_check)",
                calib::calibrate::NOMINAL_MARGIN_SE
            ),
        }),
        repeatability: Some(file::Repeatability {
            rp_max: repeats.iter().map(|g| g.rp).reduce(f64::max),
            groups: repeats,
        }),
        combinations: cal.combinations.iter().map(file::Combination::from).collect(),
        joint_offsets: Some(joint_offsets),
        modified_dh: Some(modified_dh),
        observations: Some(opts.observations),
        frames: frames_info(&cal.frames, &frame_names),
        alternative: cal.alternative.clone(),
        compliance: compliance_info(nominal, &cal, session.made_up_masses),
        estimate: Some(estimate_info(nominal, &cal)),
        // added on every run from the distance rows
        training: None,
        validation: None,
        scans: None,
        pairing: None,
        observability: None,
        prediction: None,
        urdf: None,
        robot_id: None,
        date: None,
        group_check: cal
            .group_check
            .as_ref()
            .map(|g| group_check_info(g, scans)),
    };
    Ok(StoredIdentification {
        calibrated_toml,
        rank: result.rank,
        parameters: result.parameters,
        json,
        accuracy: Some(cal.accuracy.clone()),
        pair_info,
    })
}

/// identification.json `estimate`: the final geometric fit's covariance and combinations.
/// With a Tikhonov prior chosen, it is the fit without it (`unshrunk`), whose deviation is
/// `estimate.deviation` then (parameter_list keeps the chosen fit's); its covariance is the
/// jackknife's when the session has enough poses.
fn estimate_info(nominal: &Robot, cal: &calib::Calibration) -> file::EstimateInfo {
    let (fit, combinations) = match &cal.unshrunk {
        Some((fit, combinations)) => (fit, combinations),
        None => (&cal.identification, &cal.combinations),
    };
    file::EstimateInfo {
        scales: calib::model::column_scales(nominal),
        deviation: cal
            .unshrunk
            .as_ref()
            .map(|(f, _)| f.estimates.iter().map(|e| e.value).collect()),
        covariance: cal
            .jackknife
            .as_ref()
            .map_or(&fit.covariance, |j| &j.covariance)
            .row_iter()
            .map(|r| r.iter().copied().collect())
            .collect(),
        identifiable: combinations.iter().map(|c| c.vector.clone()).collect(),
        covariance_source: if cal.jackknife.is_some() {
            "jackknife"
        } else {
            "sandwich"
        }
        .into(),
        dof: cal
            .jackknife
            .as_ref()
            .map_or(cal.noise.dof, |j| j.dof as f64),
    }
}

/// identification.json `compliance` from the calibration's compliance family (none without
/// loaded joints).
fn compliance_info(
    nominal: &Robot,
    cal: &calib::Calibration,
    made_up: bool,
) -> Option<file::ComplianceInfo> {
    let c = cal.compliance.as_ref()?;
    let d = c.gravity.direction;
    Some(file::ComplianceInfo {
        family: cal.family.name().into(),
        families: cal
            .families
            .iter()
            .map(|f| file::FamilyInfo {
                family: f.family.name().into(),
                cv_rms: f.cv_rms,
            })
            .collect(),
        se_mm2: c.se,
        rule: format!(
            "geometry+compliance when its cross-validated mean square beats both the geometric choice and the nominal by more than {} standard errors (folds as the units), and, when the session has groups that may disagree (frames, placements that pairs.csv joins, single-joint sweeps), it does no worse on folds that leave out whole groups",
            calib::calibrate::NOMINAL_MARGIN_SE
        ),
        tau_mm: c.tau,
        sweep_folds: c.sweep_folds.clone(),
        gravity_direction: [d.x, d.y, d.z],
        mass_kg: c.gravity.mass_kg(),
        made_up_masses: made_up,
        joints: c
            .joints
            .iter()
            .zip(&c.coefficients)
            .zip(&c.std)
            .zip(&c.torque_rms)
            .map(|(((&j, &v), &s), &t)| file::JointCompliance {
                joint: nominal.joints[j].name.clone(),
                unit: if nominal.joints[j].is_prismatic() { "mm/N" } else { "rad/(N·m)" }.into(),
                compliance: v,
                std: s,
                // made-up masses: the torque's shape, not its size
                stiffness: (v > 0.0 && !made_up).then(|| 1.0 / v),
                torque_rms: t,
            })
            .collect(),
        note: "calibrated_robot.toml carries the compliances as [[compliance]] tables; a URDF, DH tables and a controller's kinematics cannot: their geometry is the calibrated one at zero load".into(),
    })
}

/// identification.json `group_check`: the groups named by their first scan and frame.
fn group_check_info(
    g: &calib::calibrate::GroupCheck,
    scans: &[&UsableScan],
) -> file::GroupCheckInfo {
    file::GroupCheckInfo {
        kind: g.kind,
        groups: g.groups,
        scans: g.scans,
        folds: g.folds,
        pairs: g.pairs,
        family: g.family,
        family_scan_rms: g.family_scan_rms,
        nominal_rms: g.nominal_rms,
        family_rms: g.family_rms,
        holds: g.holds,
        per_group: g
            .per_group
            .iter()
            .map(|p| file::GroupInfo {
                first_scan: scans[p.first_scan].scan.clone(),
                frame: scans[p.first_scan].frame.clone(),
                scans: p.scans,
                pairs: p.pairs,
                nominal_rms: p.nominal_rms,
                family_rms: p.family_rms,
                disagrees: p.family_rms > p.nominal_rms,
            })
            .collect(),
        rule: "when the session has groups that may disagree (frames, placements that pairs.csv joins, single-joint sweeps) and joints.csv names none, the family the scan folds chose replaces the nominal only when it also predicts folds that leave out whole groups better than the nominal".into(),
    }
}

/// The calibration's scans, and the frame names: frames numbered by order of first appearance.
fn scan_centres(scans: &[&UsableScan]) -> (Vec<calib::ScanCentre>, Vec<String>) {
    let mut frames: Vec<String> = Vec::new();
    let mut index: BTreeMap<&str, usize> = BTreeMap::new();
    let centres = scans
        .iter()
        .map(|s| {
            let frame = *index.entry(s.frame.as_str()).or_insert_with(|| {
                frames.push(s.frame.clone());
                frames.len() - 1
            });
            calib::ScanCentre {
                theta: s.theta.clone(),
                centre: s.center,
                covariance: s.covariance,
                frame,
                marker: s.marker,
            }
        })
        .collect();
    (centres, frames)
}

/// identification.json `frames`: each frame's transform, by name, with the σ of the base
/// origin's place in it and of its rotation.
fn frames_info(
    frames: &[calib::calibrate::FrameEstimate],
    names: &[String],
) -> BTreeMap<String, file::FrameInfo> {
    frames
        .iter()
        .zip(names)
        .map(|(f, name)| {
            let t = f.frame_from_base.trans;
            // the base origin t moves by ω × t + v under the correction exp(ξ̂)
            let mut j = nalgebra::SMatrix::<f64, 3, 6>::zeros();
            j.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&(-calib::se3::hat(&t)));
            j.fixed_view_mut::<3, 3>(0, 3)
                .copy_from(&nalgebra::Matrix3::identity());
            let ct = j * f.covariance * j.transpose();
            let h = f.frame_from_base.to_homogeneous();
            let info = file::FrameInfo {
                matrix: std::array::from_fn(|r| std::array::from_fn(|c| h[(r, c)])),
                sigma_translation_mm: std::array::from_fn(|k| ct[(k, k)].max(0.0).sqrt()),
                sigma_rotation_deg: std::array::from_fn(|k| {
                    f.covariance[(k, k)].max(0.0).sqrt().to_degrees()
                }),
                scans: f.scans,
            };
            (name.clone(), info)
        })
        .collect()
}

/// identification.json `methods`: the paper's measurement methods, every marker point measured
/// in each pair (one marker without robot.toml `[[markers]]`), and the session's own (pair,
/// marker) training measurements.
fn methods_of(nominal: &Robot, rows: &[DistanceRow]) -> BTreeMap<String, file::Method> {
    let data: Vec<Measurement> = rows
        .iter()
        .filter(|p| p.set == Set::Train)
        .map(|p| Measurement {
            theta_a: p.theta_a.clone(),
            theta_b: p.theta_b.clone(),
            distance: p.measured,
            sigma: Some(p.sigma),
            marker: p.marker,
        })
        .collect();

    let mut methods = BTreeMap::new();
    for method in Method::ALL {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let generated = calib::pairs::generate(nominal, method, 8 * nominal.dof() + 20, &mut rng);
        methods.insert(
            method.name().to_string(),
            analysis_of(&calib::analyze(nominal, &generated), generated.len()),
        );
    }
    let session_pairs: Vec<(calib::Pair, usize)> = data
        .iter()
        .map(|m| {
            let pair = calib::Pair {
                a: m.theta_a.clone(),
                b: m.theta_b.clone(),
            };
            (pair, m.marker)
        })
        .collect();
    let measured: Vec<(&calib::Pair, usize)> = session_pairs.iter().map(|(p, m)| (p, *m)).collect();
    methods.insert(
        "session".into(),
        analysis_of(
            &calib::identifiability::analyze_measured(nominal, &measured),
            session_pairs.len(),
        ),
    );
    methods
}

/// Each joint's nominal and calibrated screw, the tilt of its axis and the shift of its line.
fn joint_changes(nominal: &Robot, calibrated: &Robot) -> Vec<file::JointChange> {
    nominal
        .joints
        .iter()
        .zip(&calibrated.joints)
        .map(|(n, c)| {
            let tilt = n.axis.angle(&c.axis).to_degrees();
            // distance of the calibrated axis from the nominal foot point, perpendicular to it
            // (a prismatic axis is a direction: it has no shift)
            let d = n.point - c.point;
            let shift = if n.is_prismatic() {
                0.0
            } else {
                (d - c.axis * c.axis.dot(&d)).norm()
            };
            file::JointChange {
                name: n.name.clone(),
                nominal: screw_of(n),
                calibrated: screw_of(c),
                tilt_deg: tilt,
                shift_mm: shift,
            }
        })
        .collect()
}

/// Per fitted pair ([`pair_key`]): the noise model's σ, and the left-out residual of the pairs
/// scored in cross-validation.
fn pair_info_of(scans: &[&UsableScan], cal: &calib::Calibration) -> BTreeMap<String, PairInfo> {
    let mut pair_info: BTreeMap<String, PairInfo> = BTreeMap::new();
    for (&(a, b), &sigma) in cal.pairs.iter().zip(&cal.pair_sigma) {
        pair_info.insert(
            pair_key(&scans[a].scan, &scans[b].scan, scans[a].marker),
            PairInfo {
                sigma: Some(sigma),
                cv_residual: None,
            },
        );
    }
    // (only the fitted pairs are distance rows; the other left-out pairs are scored, not kept)
    for h in &cal.held_out {
        let key = pair_key(&scans[h.a].scan, &scans[h.b].scan, scans[h.a].marker);
        if let Some(info) = pair_info.get_mut(&key) {
            info.cv_residual = Some(h.calibrated_residual);
        }
    }
    pair_info
}

/// Joint offsets alone (cross-validated on the calibration's folds): revolute joints' in
/// degrees, prismatic joints' in mm.
fn joint_offsets_of(
    nominal: &Robot,
    centres: &[calib::ScanCentre],
    cal: &calib::Calibration,
) -> file::JointOffsets {
    // the family the calibration cross-validated (distances), else scored on its left-out pairs
    let offsets = match &cal.offsets {
        Some(o) => {
            let full = cal
                .families
                .iter()
                .find(|f| f.family == calib::Family::Geometry)
                .and_then(|f| f.cv_rms)
                .unwrap_or(f64::NAN);
            calib::offsets::OffsetsReport::of(
                o.offsets.clone(),
                o.marker_shift,
                o.cv_rms,
                cal.accuracy.nominal_rms,
                full,
            )
        }
        None => calib::offsets::cross_validated(nominal, centres, cal),
    };
    // revolute joints' offsets in degrees, prismatic joints' in mm
    let offsets_in = |prismatic: bool, scale: fn(f64) -> f64| {
        nominal
            .joints
            .iter()
            .zip(&offsets.offsets)
            .filter(|(j, _)| j.is_prismatic() == prismatic)
            .map(|(j, &o)| (j.name.clone(), scale(o)))
            .collect::<BTreeMap<_, _>>()
    };
    file::JointOffsets {
        offsets_deg: offsets_in(false, f64::to_degrees),
        offsets_mm: offsets_in(true, |o| o),
        marker_shift: Some(offsets.marker_shift),
        cv_rms: offsets.cv_rms,
        nominal_rms: offsets.nominal_rms,
        full_rms: offsets.full_rms,
        captured: offsets.captured,
    }
}

/// The calibrated robot as a modified DH table, with its largest error against the model.
fn modified_dh_of(calibrated: &Robot) -> file::ModifiedDh {
    let mdh = calib::dh::modified_dh(calibrated);
    file::ModifiedDh {
        links: mdh
            .links
            .iter()
            .map(|l| file::DhRow {
                joint: l.joint.clone(),
                kind: l.kind.to_string(),
                theta_offset_deg: l.theta_offset.to_degrees(),
                d: l.d,
                a: l.a,
                alpha_deg: l.alpha.to_degrees(),
                beta_deg: l.beta.to_degrees(),
            })
            .collect(),
        tool: mdh.tool,
        base: mdh.base,
        beta_pairs: mdh.beta_pairs.clone(),
        max_error_mm: crate::export::check(calibrated, &mdh),
    }
}

pub(super) fn v3(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

pub(super) fn screw_of(j: &calib::Joint) -> file::Screw {
    // eq. (2): (v, w) = (−w × q, w); a prismatic joint's is (axis, 0)
    let xi = j.screw();
    let (v, w) = (
        xi.fixed_rows::<3>(0).into_owned(),
        xi.fixed_rows::<3>(3).into_owned(),
    );
    file::Screw {
        kind: j.kind.name().to_string(),
        axis: v3(&j.axis),
        point: v3(&j.point),
        w: v3(&w),
        v: v3(&v),
    }
}

/// identification.json `methods.<name>`: the identifiability of a set of pairs.
pub(super) fn analysis_of(a: &calib::Identifiability, pairs: usize) -> file::Method {
    file::Method {
        pairs,
        parameters: a.parameters,
        rank: a.rank,
        threshold: Some(a.threshold),
        singular_values: a.singular_values.clone(),
        smallest_kept: a.smallest_kept,
        largest_dropped: a.largest_dropped,
        null_directions: a.null_directions.clone(),
    }
}

/// The same as JSON (`pipeline analyze` prints it).
pub fn analysis_json(a: &calib::Identifiability, pairs: usize) -> Value {
    serde_json::to_value(analysis_of(a, pairs)).expect("plain data")
}

/// identification.json's bytes: keys in sorted order at every depth (as `serde_json::Value`
/// writes them), pretty, a final newline.
pub(super) fn identification_bytes(ident: &file::Identification) -> Result<Vec<u8>> {
    let value = serde_json::to_value(ident)?;
    Ok((serde_json::to_string_pretty(&value)? + "\n").into_bytes())
}
