//! Calibration from measured marker centres, with honest accuracy:
//!
//! - the final model is fitted on every scan given;
//! - its accuracy comes from k-fold cross-validation grouped by scan: a fold's scans are left
//!   out of the fit entirely (pairs joining a left-out scan to a kept one are neither fitted nor
//!   scored) and the fitted model is scored on every pair of left-out scans;
//! - how much of the model to estimate (the Tikhonov strength toward the nominal, eq. (21) with a
//!   prior) is chosen by that cross-validation, and the nominal is one of the candidates: when no
//!   candidate beats it on left-out scans, `improved` is false and the nominal is the result;
//! - the families are nested (the nominal, joint offsets alone, the geometry, the geometry with
//!   compliance), all scored on the same left-out pairs: the nominal is left only for a family
//!   that beats it by the margin, of the offsets and the geometry the one that predicts better
//!   is taken, and the compliance only when it beats that and the nominal by the margin
//!   ([`Family`]);
//! - the noise model is estimated from the residuals: each scan's centre is off by its own
//!   measurement covariance plus an isotropic positioning error of variance `s²` (joint
//!   repeatability, unmodelled errors), `s²` found by the moment (MINQUE-type) estimator with the
//!   exact degrees-of-freedom correction of the fit; it sets the weights, the parameter
//!   covariance (sandwich form, with the correlation of distances that share a scan), and the
//!   predicted accuracy;
//! - repeated poses (pairs with zero nominal distance) are not fitted; they give the ISO 9283
//!   positional repeatability `RP = l̄ + 3 S_l`.
//!
//! See `docs/model.md` ("Accuracy, model choice and noise").

mod compliance;
mod cv;
mod families;
mod groups;
mod guard;
mod jackknife;
mod noise;
mod train;

use nalgebra::{Matrix6, Vector3};
use serde::{Deserialize, Serialize};

pub use cv::{
    fold_assignment, fold_assignment_grouped, sweep_groups, MIN_SWEEP, NOMINAL_MARGIN_SE,
    TEST_PARTNERS,
};
pub use families::{Family, FamilyScore, OffsetsFamily};
pub use groups::{GroupCheck, GroupKind, GroupScore};
pub use guard::{Status, DEFECT_RATIO, PLAUSIBLE_NOMINAL_ERROR};
pub use noise::repeat_groups;

use crate::gravity::GravityModel;
use crate::identify::{
    deviation, Identification, IdentifyError, IdentifyOptions, Measurement, ZERO_DISTANCE,
};
use crate::model::{self, DistanceModel};
pub use crate::observation::{Comparable, ScanCentre};
use crate::robot::Robot;
use crate::se3::Rigid;
use compliance::Loads;
use cv::{choose, cross_validate, paired_se, predict_held_out, ridge_of, score_other};
pub use jackknife::{Jackknife, DEFAULT_GROUPS as JACKKNIFE_GROUPS};
use noise::{measurements, noise_model, repeat_variance, repeatability, sandwich};
use std::collections::HashMap;
use train::{pair_sigmas, TrainData};

/// What the centres are compared as (SESSION_FORMAT.md, "Positions instead of distances").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Observations {
    /// the distance between two centres of one frame and marker (the paper's model): the fit
    /// is the given pairs'
    #[default]
    Distances,
    /// each centre against the model's marker point carried by its frame's rigid transform,
    /// identified with the robot (6 parameters a frame): the fit is every scan's; the given
    /// pairs are scored (accuracy keeps its meaning, the distance RMS of left-out pairs)
    Positions,
}

impl Observations {
    /// The name session.toml and identification.json use.
    pub fn name(self) -> &'static str {
        match self {
            Observations::Distances => "distances",
            Observations::Positions => "positions",
        }
    }

    /// The other one.
    pub fn other(self) -> Observations {
        match self {
            Observations::Distances => Observations::Positions,
            Observations::Positions => Observations::Distances,
        }
    }
}

#[derive(Clone, Debug)]
/// Options of [`calibrate`].
pub struct CalibrateOptions {
    /// iteration options of each fit (`ridge` is set by the model choice)
    pub identify: IdentifyOptions,
    /// number of cross-validation folds (at most the number of scans; at least 2)
    pub folds: usize,
    /// a priori positioning noise per coordinate (mm), e.g. from the joint repeatability: the
    /// start of the noise estimate, and its value when the data have too few degrees of freedom
    pub positioning_prior: Option<f64>,
    /// Tikhonov candidates `τ` (mm, scaled coordinates; `f64::INFINITY` = no Tikhonov term):
    /// the prior spread of each parameter around its nominal value
    pub tau_grid: Vec<f64>,
    /// distances (default) or positions
    pub observations: Observations,
    /// the robot's masses and the direction of gravity: when given (and some joint's gravity
    /// torque varies over the scans), the compliance family is cross-validated against the
    /// geometry and taken when it predicts left-out scans better ([`Compliance`])
    pub gravity: Option<GravityModel>,
    /// groups of poses left out in turn for the jackknife covariance that comparisons of
    /// calibrations use ([`Jackknife`]; at most one a pose); fewer than 3: none
    pub jackknife_groups: usize,
    /// each scan's group (by its index in the scans; empty, `None` or beyond the end: none):
    /// the scans of a group predict each other (a sweep, a fixture placement), so the
    /// cross-validation leaves them out together ([`fold_assignment_grouped`])
    pub groups: Vec<Option<usize>>,
    /// which centres may be compared ([`Comparable`]): the frames (the default), or the
    /// placements that listed pairs (pairs.csv) join. The fitted pairs, the folds' left-out
    /// pairs, the groups left out whole and the repeated poses all follow it
    pub comparable: Comparable,
}

impl Default for CalibrateOptions {
    fn default() -> Self {
        CalibrateOptions {
            identify: IdentifyOptions::default(),
            folds: 5,
            positioning_prior: None,
            tau_grid: DEFAULT_TAU_GRID.to_vec(),
            observations: Observations::Distances,
            gravity: None,
            jackknife_groups: JACKKNIFE_GROUPS,
            groups: Vec::new(),
            comparable: Comparable::same_frame(),
        }
    }
}

/// The compliance family: the geometry and, on each joint its bodies' gravity torque `τ_j`
/// loads, a compliance `c_j` that deflects the joint by `c_j τ_j(θ)` (docs/model.md section 8).
#[derive(Clone, Debug)]
pub struct Compliance {
    /// the loaded joints (indices), one coefficient each
    pub joints: Vec<usize>,
    /// each loaded joint's compliance fitted on every scan: rad/(N·m), mm/N for a prismatic joint
    pub coefficients: Vec<f64>,
    /// σ of each coefficient (sandwich of the noise model)
    pub std: Vec<f64>,
    /// each loaded joint's gravity torque, RMS over the scans (N·m, or N)
    pub torque_rms: Vec<f64>,
    /// the family's cross-validated distance RMS (mm) on the geometric candidates' left-out
    /// pairs; `None` when it could not be fitted in some fold
    pub cv_rms: Option<f64>,
    /// what it is compared with: the chosen geometry's cross-validated RMS, or the nominal's
    /// when the nominal is kept (mm)
    pub geometric_rms: f64,
    /// the chosen geometric candidate's cross-validated RMS, kept or not (mm)
    pub geometry_rms: f64,
    /// standard error of the difference of the two mean squares (mm²)
    pub se: f64,
    /// the family's Tikhonov τ (its own cross-validated choice among the geometric choice's and
    /// weaker ones; `None`: none)
    pub tau: Option<f64>,
    /// the cross-validation that leaves out whole groups (sweeps, frames, placements), when the
    /// session has any: the family is chosen only if it does no worse there than what it is
    /// compared with
    pub sweep_folds: Option<SweepFolds>,
    /// the family is the result: [`Calibration::robot`] is its geometry, and predictions
    /// deflect the joints by the coefficients ([`Compliance::theta`])
    pub chosen: bool,
    /// the bodies and gravity the torques come from, on the nominal robot
    pub gravity: GravityModel,
    /// the robot the torques are computed on (the nominal)
    pub torque_robot: Robot,
}

/// Folds that leave out whole groups that may disagree (single-joint sweeps, frames, placements
/// that pairs.csv joins: the groups of [`GroupCheck`]): the same candidates on them
/// (docs/model.md sections 6 and 8). The name is from when the groups were sweeps only.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepFolds {
    /// the groups (sweeps found by [`sweep_groups`], frames or placements) and the scans in them
    pub sweeps: usize,
    /// the scans in them
    pub scans: usize,
    /// folds and left-out pairs scored
    pub folds: usize,
    /// see `folds`
    pub pairs: usize,
    /// cross-validated distance RMS on these folds (mm): the nominal
    pub nominal_rms: f64,
    /// the geometric candidate chosen on the scan folds
    pub geometry_rms: f64,
    /// what the family is compared with: the geometry when it was chosen, else the nominal
    pub compared_rms: f64,
    /// the compliance family at its Tikhonov strength (`None`: not fitted in every fold)
    pub family_rms: Option<f64>,
}

impl Compliance {
    /// Joint values `theta` deflected by the fitted compliances: what the calibrated geometry
    /// is evaluated at.
    pub fn theta(&self, theta: &[f64]) -> Vec<f64> {
        self.gravity
            .deflected(&self.torque_robot, theta, &self.joints, &self.coefficients)
    }
}

/// Positions: one frame's rigid transform, for the robot of the result, and its covariance.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameEstimate {
    /// the frame's coordinates of a point given in the robot's base frame, mm
    pub frame_from_base: Rigid,
    /// covariance (6 × 6) of the small motion `(ω, v)` (rad, mm) that corrects it,
    /// `T ← exp(ξ̂) T`, in the frame's own coordinates
    pub covariance: Matrix6<f64>,
    /// the scans in the frame
    pub scans: usize,
}

/// Tikhonov candidates (mm): half-decades from 10 µm to 10 mm, and none.
pub const DEFAULT_TAU_GRID: [f64; 8] = [0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, f64::INFINITY];

/// Fewest degrees of freedom for the noise estimate to stand on its own (else the prior is used
/// when there is one).
pub const MIN_NOISE_DOF: f64 = 5.0;

/// Cross-validated accuracy (the `accuracy` object of identification.json).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Accuracy {
    /// distance RMS (mm) of the nominal on pairs of left-out scans
    pub nominal_rms: f64,
    /// distance RMS (mm) of the model chosen, fitted without them, on the same pairs
    pub calibrated_rms: f64,
    /// what the noise model predicts for `calibrated_rms`
    pub predicted_rms: f64,
    /// folds the scans were split into
    pub folds: usize,
    /// left-out pairs scored over all folds
    pub pairs: usize,
    /// the chosen model beats the nominal on left-out scans
    pub improved: bool,
    /// whether these numbers can stand ([`Status`]): a defect keeps the nominal
    #[serde(default)]
    pub status: Status,
    /// why they cannot, when `status` is `defect`
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub defect: Option<String>,
    /// folds that scored nothing: their left-out scans had no comparable pair, or no candidate
    /// could be fitted without them
    #[serde(default)]
    pub unscored_folds: usize,
}

/// The noise model estimated from the data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseModel {
    /// positioning error per coordinate of each scan's marker (mm): joint repeatability and
    /// everything the model does not describe
    pub positioning_sigma: f64,
    /// RMS over scans of the centre measurement σ per coordinate (mm), from the centre fits
    pub measurement_sigma: f64,
    /// effective degrees of freedom of the estimate (0: not estimated)
    pub dof: f64,
    /// `residuals` or `prior` (too few degrees of freedom)
    pub source: String,
    /// the prior given, mm per coordinate
    pub prior: Option<f64>,
    /// repeatability per coordinate (mm) measured by the repeated poses alone, with their own
    /// centre σ removed: `√(max(0, Σ|cⱼ − c̄|² − Σ(1 − 1/n)tr Σⱼ) / (3 Σ(n − 1)))`; `None`
    /// without repeats. Much less than `positioning_sigma` means the residuals hold errors the
    /// model does not describe, not joint noise
    #[serde(default)]
    pub repeat_sigma: Option<f64>,
    /// degrees of freedom of `repeat_sigma`: `3 Σ(n − 1)`
    #[serde(default)]
    pub repeat_dof: f64,
}

/// The other observations (distances for a positions calibration, positions for a distances
/// one) cross-validated at the chosen Tikhonov strength on the same folds and left-out pairs:
/// which of the two the data favour.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Alternative {
    /// the other observations
    pub observations: Observations,
    /// their cross-validated distance RMS (mm) on the same pairs
    pub cv_rms: f64,
    /// the calibration's own on the same pairs (its chosen candidate)
    pub chosen_rms: f64,
    /// standard error (mm²) of the difference of the two mean squares, folds as the units
    pub se: f64,
    /// the observations that predict the left-out pairs better by more than
    /// [`NOMINAL_MARGIN_SE`] standard errors; `None`: no clear difference
    pub favoured: Option<Observations>,
}

/// One candidate of the model choice.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Candidate {
    /// Tikhonov τ (mm); `None` = no Tikhonov term
    pub tau: Option<f64>,
    /// cross-validated distance RMS (mm)
    pub cv_rms: f64,
}

/// A repeated pose (ISO 9283 positional repeatability).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RepeatGroup {
    /// indices of the scans at this pose
    pub scans: Vec<usize>,
    /// mean distance of the centres from their barycentre, mm
    pub mean_l: f64,
    /// standard deviation of those distances, mm
    pub s_l: f64,
    /// `RP = l̄ + 3 S_l`, mm
    pub rp: f64,
}

/// An identifiable combination of parameters: a right singular vector of the final weighted
/// Jacobian (scaled coordinates, mm), its value and σ.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Combination {
    /// its singular value (scaled, weighted Jacobian)
    pub singular_value: f64,
    /// `vᵀ x`, x the scaled deviation from the nominal, mm
    pub value: f64,
    /// σ of `value` under the noise model, mm
    pub std: f64,
    /// the largest components: (parameter name, weight)
    pub terms: Vec<(String, f64)>,
    /// the unit vector itself (scaled coordinates, order of [`model::parameter_names`])
    #[serde(skip)]
    pub vector: Vec<f64>,
}

/// One left-out pair of the cross-validation.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HeldOutPair {
    /// index of the first scan
    pub a: usize,
    /// index of the second scan
    pub b: usize,
    /// the fold both scans were left out in
    pub fold: usize,
    /// measured − nominal, mm
    pub nominal_residual: f64,
    /// measured − predicted by the chosen model fitted without the fold, mm
    pub calibrated_residual: f64,
}

#[derive(Clone, Debug)]
/// What [`calibrate`] found: the model chosen, its accuracy on left-out scans and its noise model.
pub struct Calibration {
    /// the fit of the chosen model on every scan (covariance: the sandwich of the noise model)
    pub identification: Identification,
    /// the result: by [`Calibration::family`], `identification.robot` (the geometry), the
    /// offsets' robot, or the nominal
    pub robot: Robot,
    /// cross-validated accuracy of the chosen model against the nominal
    pub accuracy: Accuracy,
    /// the noise model estimated from the residuals (and the repeats)
    pub noise: NoiseModel,
    /// the chosen Tikhonov τ (mm; `None`: none)
    pub tau: Option<f64>,
    /// every model candidate with its cross-validated RMS
    pub candidates: Vec<Candidate>,
    /// fold of each scan (`None`: never left out, see [`fold_assignment`])
    pub fold_of: Vec<Option<usize>>,
    /// each left-out pair of the cross-validation
    pub held_out: Vec<HeldOutPair>,
    /// the repeated poses
    pub repeats: Vec<RepeatGroup>,
    /// the identifiable combinations of parameters, largest singular value first
    pub combinations: Vec<Combination>,
    /// when the chosen model has a Tikhonov prior: the same fit without it on every scan and its
    /// combinations (an unbiased estimate, which [`crate::compare()`] tests)
    pub unshrunk: Option<(Identification, Vec<Combination>)>,
    /// the covariance of that unshrunk estimate from refits with scans left out (what the
    /// estimate does, whatever the noise model says), if the session has enough poses
    pub jackknife: Option<Jackknife>,
    /// σ (mm) of each fitted pair's distance under the noise model, in the order of `pairs`
    pub pair_sigma: Vec<f64>,
    /// the fitted pairs (repeats removed; positions: the pairs given, scored, not fitted)
    pub pairs: Vec<(usize, usize)>,
    /// positions: each frame's transform for [`Calibration::robot`] and its σ (none for
    /// distances)
    pub frames: Vec<FrameEstimate>,
    /// the other observations on the same folds, if they can be fitted
    pub alternative: Option<Alternative>,
    /// the compliance family, when [`CalibrateOptions::gravity`] loads some joint
    pub compliance: Option<Compliance>,
    /// the family of the result ([`Calibration::robot`]): the nominal, the joint offsets, the
    /// geometry or the geometry with compliance
    pub family: Family,
    /// every family cross-validated on the same left-out pairs, simplest first, each with the
    /// one it was compared with
    pub families: Vec<FamilyScore>,
    /// the joint-offsets family fitted on every scan (distances; positions fit frames the
    /// offsets do not have)
    pub offsets: Option<OffsetsFamily>,
    /// when the session has groups that may disagree (frames, placements, sweeps), joints.csv
    /// names none, and the scan folds chose a model (or the compliance family is a candidate):
    /// the geometric family the scan folds chose, on folds that leave out whole groups. When its
    /// gain does not hold there, the nominal stays
    pub group_check: Option<GroupCheck>,
}

impl Calibration {
    /// Marker `m`'s point at `theta` under the result ([`Calibration::robot`], the joints
    /// deflected when the compliance family is chosen).
    pub fn marker_at(&self, theta: &[f64], m: usize) -> Vector3<f64> {
        match self.compliance.as_ref().filter(|c| c.chosen) {
            Some(c) => self.robot.marker_at(&c.theta(theta), m),
            None => self.robot.marker_at(theta, m),
        }
    }
}

/// What every step of [`calibrate`] reads: the nominal robot, the scans, the options, the
/// fitted pairs with a non-zero nominal distance, each scan's nominal marker point, and the
/// variance floor of the weights.
pub(super) struct Problem<'a> {
    pub(super) nominal: &'a Robot,
    pub(super) scans: &'a [ScanCentre],
    pub(super) opts: &'a CalibrateOptions,
    pub(super) pairs: Vec<(usize, usize)>,
    pub(super) points: Vec<Vector3<f64>>,
    /// a variance floor far below any real noise, so that exact data still have finite weights
    pub(super) floor: f64,
    /// the parameters' column scales (`model::column_scales`): scaled to natural units
    pub(super) scales: Vec<f64>,
    /// counts the fits done
    pub(super) progress: &'a Progress<'a>,
}

/// Counts a calibration's fits for a progress report: `report(done, total)` after each (from any
/// thread).
pub(crate) struct Progress<'a> {
    done: std::sync::atomic::AtomicUsize,
    total: usize,
    report: &'a (dyn Fn(usize, usize) + Sync),
}

impl<'a> Progress<'a> {
    /// A counter of `total` fits.
    fn new(total: usize, report: &'a (dyn Fn(usize, usize) + Sync)) -> Progress<'a> {
        Progress {
            done: Default::default(),
            total,
            report,
        }
    }

    /// One fit more.
    pub(super) fn tick(&self) {
        let done = self.done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        (self.report)(done.min(self.total), self.total);
    }

    fn finish(&self) {
        (self.report)(self.total, self.total);
    }
}

impl<'a> Problem<'a> {
    fn new(
        nominal: &'a Robot,
        scans: &'a [ScanCentre],
        fit_pairs: &[(usize, usize)],
        opts: &'a CalibrateOptions,
        progress: &'a Progress<'a>,
    ) -> Result<Problem<'a>, IdentifyError> {
        let dm = DistanceModel::new(nominal);
        let points: Vec<Vector3<f64>> = scans
            .iter()
            .map(|s| dm.marker_point_sc(&dm.cache(&s.theta), s.marker))
            .collect();
        let scale = model::characteristic_length(nominal);
        let mut pb = Problem {
            nominal,
            scans,
            opts,
            pairs: Vec::new(),
            points,
            floor: (1e-9 * scale).powi(2),
            scales: model::column_scales(nominal),
            progress,
        };
        pb.pairs = fit_pairs
            .iter()
            .copied()
            .filter(|&(a, b)| pb.informative(a, b))
            .collect();
        if opts.observations == Observations::Positions {
            // the scans are fitted; the pairs are only scored
            return if scans.is_empty() {
                Err(IdentifyError::NoData)
            } else {
                Ok(pb)
            };
        }
        if pb.pairs.is_empty() {
            return Err(if fit_pairs.is_empty() {
                IdentifyError::NoData
            } else {
                IdentifyError::ZeroDistance { index: 0 }
            });
        }
        Ok(pb)
    }

    /// The pairs the folds are assigned by ([`fold_assignment`]: the scan in every fitted pair of
    /// its group is never left out): the fitted pairs; none for positions, which fit every scan
    /// on its own.
    pub(super) fn fold_pairs(&self) -> &[(usize, usize)] {
        match self.opts.observations {
            Observations::Distances => &self.pairs,
            Observations::Positions => &[],
        }
    }

    /// Whether the pair's nominal marker points are apart (a repeated pose's are not).
    pub(super) fn informative(&self, a: usize, b: usize) -> bool {
        (self.points[a] - self.points[b]).norm() >= ZERO_DISTANCE
    }

    /// The weighted distance measurements of `pairs` for the positioning variance `s2`.
    pub(super) fn data(&self, pairs: &[(usize, usize)], s2: f64) -> Vec<Measurement> {
        measurements(self.scans, pairs, s2, self.floor)
    }
}

/// Every scan's joint count, marker and values are usable, and every fitted pair joins two
/// comparable scans (one frame, one marker, one placement: [`Comparable`]).
fn check_inputs(
    nominal: &Robot,
    scans: &[ScanCentre],
    fit_pairs: &[(usize, usize)],
    comparable: &Comparable,
) -> Result<(), IdentifyError> {
    for (index, s) in scans.iter().enumerate() {
        let bad = if s.theta.len() != nominal.dof() {
            return Err(IdentifyError::JointCount {
                index,
                which: "theta",
                expected: nominal.dof(),
                found: s.theta.len(),
            });
        } else if s.theta.iter().any(|x| !x.is_finite()) {
            Some("theta")
        } else if s.centre.iter().any(|x| !x.is_finite()) {
            Some("centre")
        } else if s.covariance.iter().any(|x| !x.is_finite()) {
            Some("covariance")
        } else {
            None
        };
        if s.marker >= nominal.n_markers() {
            return Err(IdentifyError::UnknownMarker {
                index,
                marker: s.marker,
                markers: nominal.n_markers(),
            });
        }
        if let Some(field) = bad {
            return Err(IdentifyError::NotFinite { index, field });
        }
    }
    for (index, &(a, b)) in fit_pairs.iter().enumerate() {
        // (a scan with itself is a zero distance, set aside with the repeated poses)
        if a == b || comparable.allows(scans, a, b) {
            continue;
        }
        return Err(if scans[a].frame != scans[b].frame {
            IdentifyError::CrossFrame { index, a, b }
        } else if scans[a].marker != scans[b].marker {
            IdentifyError::CrossMarker { index, a, b }
        } else {
            IdentifyError::CrossPlacement { index, a, b }
        });
    }
    Ok(())
}

/// RMS over scans of the centre measurement σ per coordinate (mm), from the centre fits.
fn measurement_sigma(scans: &[ScanCentre]) -> f64 {
    (scans
        .iter()
        .map(|s| s.covariance.trace() / 3.0)
        .sum::<f64>()
        / scans.len().max(1) as f64)
        .max(0.0)
        .sqrt()
}

/// The calibration of `nominal` from `scans`, fitting the pairs `fit_pairs` (indices into
/// `scans`; pairs of a repeated pose are set aside), with cross-validated model choice and
/// accuracy. The folds are `scan index mod folds`: give the scans in a stable order.
///
/// ```
/// use calib::{calibrate, presets, CalibrateOptions, ScanCentre};
/// use nalgebra::Matrix3;
/// use rand::SeedableRng;
///
/// // the youBot of the paper, its second axis 0.4 mm off: 24 exact centres of the real arm
/// let nominal = presets::youbot();
/// let mut real = nominal.clone();
/// real.joints[1].point.x += 0.4;
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
/// let scans: Vec<ScanCentre> = (0..24)
///     .map(|_| {
///         let theta = calib::synthetic::random_config(&mut rng, &nominal);
///         let centre = real.tool_point(&theta);
///         ScanCentre { theta, centre, covariance: Matrix3::zeros(), frame: 0, marker: 0 }
///     })
///     .collect();
/// let pairs: Vec<(usize, usize)> = (0..24).flat_map(|a| (a + 1..24).map(move |b| (a, b))).collect();
/// let cal = calibrate(&nominal, &scans, &pairs, &CalibrateOptions::default())?;
/// // cross-validated on left-out scans: far better than the nominal
/// assert!(cal.accuracy.improved, "{:?}", cal.accuracy);
/// assert!(cal.accuracy.calibrated_rms < 0.01 * cal.accuracy.nominal_rms, "{:?}", cal.accuracy);
/// # Ok::<(), calib::IdentifyError>(())
/// ```
pub fn calibrate(
    nominal: &Robot,
    scans: &[ScanCentre],
    fit_pairs: &[(usize, usize)],
    opts: &CalibrateOptions,
) -> Result<Calibration, IdentifyError> {
    calibrate_with_progress(nominal, scans, fit_pairs, opts, &|_, _| {})
}

/// [`calibrate`], reporting `(fits done, fits in all)` after each fit (the noise model's, each
/// fold's candidates, the final fit, the prediction and the other observations; from any
/// thread): a long calibration's progress bar. The steps of the module's documentation in their
/// order, each a call; what is left is which result each takes.
#[expect(
    clippy::too_many_lines,
    reason = "the steps in their order, each one call; what is left is which result each takes, the Calibration's fields one a line"
)]
pub fn calibrate_with_progress(
    nominal: &Robot,
    scans: &[ScanCentre],
    fit_pairs: &[(usize, usize)],
    opts: &CalibrateOptions,
    report: &(dyn Fn(usize, usize) + Sync),
) -> Result<Calibration, IdentifyError> {
    check_inputs(nominal, scans, fit_pairs, &opts.comparable)?;
    let progress = Progress::new(total_fits(opts), report);
    let pb = Problem::new(nominal, scans, fit_pairs, opts, &progress)?;
    let repeats: Vec<RepeatGroup> = repeat_groups(scans, &opts.comparable)
        .iter()
        .map(|g| repeatability(scans, g))
        .collect();

    // the noise model at the most flexible model, then the model choice by cross-validation
    let (s2, dof, source) = noise_model(&pb)?;
    let cv = cross_validate(&pb, s2);
    let rms = |s: f64| (s / cv.scored.max(1) as f64).sqrt();
    let ss: Vec<f64> = cv.fold_ss.iter().map(|v| v.iter().sum()).collect();
    let candidates = candidates_of(&cv, &ss);
    let (best, geometry_beats_nominal) = choose(&cv.taus, &cv.fold_ss, &cv.fold_nominal, cv.scored);
    let nominal_rms = rms(cv.fold_nominal.iter().sum());
    let tau = cv.taus[best];
    let ridge = ridge_of(tau);
    let alternative = alternative(&pb, &cv, best, s2);

    // the nested families: joint offsets alone (distances) against the nominal and the geometry
    let offsets_cv =
        (opts.observations == Observations::Distances).then(|| families::offsets_cv(&pb, &cv));
    let (geometric, mut family_scores) = families::choose_geometric(
        &cv,
        offsets_cv.as_ref().map(|o| o.fold_ss.as_slice()),
        &cv.fold_ss[best],
        geometry_beats_nominal,
    );
    // the groups that may disagree (frames, placements, sweeps), left out whole: a gain must
    // hold there too (with masses, the weaker strengths too, for the compliance family's check)
    let loads = Loads::new(nominal, scans, opts.gravity.as_ref());
    // (nothing to check when the nominal stays and no compliance family is to be checked)
    let to_check = geometric != Family::Nominal || (loads.is_some() && opts.gravity.is_some());
    let grouped = groups::session_groups(&pb)
        .filter(|_| to_check)
        .map(|(kind, of)| {
            let taus: Vec<f64> = if loads.is_some() && opts.gravity.is_some() {
                cv.taus.iter().copied().filter(|&t| t >= tau).collect()
            } else {
                vec![tau]
            };
            let gcv = groups::grouped_cv(&pb, s2, &of, taus);
            (kind, of, gcv)
        });
    let scan_rms = match (geometric, &offsets_cv) {
        (Family::Offsets, Some(o)) => rms(o.fold_ss.iter().sum()),
        _ => rms(cv.fold_ss[best].iter().sum()),
    };
    let group_check = grouped
        .as_ref()
        .map(|(kind, of, gcv)| groups::check(&pb, (*kind, of), gcv, (geometric, scan_rms)));
    let geometric = if group_check.as_ref().is_some_and(|g| !g.holds) {
        Family::Nominal
    } else {
        geometric
    };
    let geometric_ss: &[f64] = match (geometric, &offsets_cv) {
        (Family::Offsets, Some(o)) => &o.fold_ss,
        (Family::Geometry, _) => &cv.fold_ss[best],
        _ => &cv.fold_nominal,
    };

    // the compliance family on the same folds, against the geometric choice
    let family = match (&opts.gravity, loads) {
        // a family that cannot be fitted on every scan is not a candidate (the run goes on)
        (Some(g), Some(loads)) => {
            let grouped = grouped.as_ref().map(|(_, of, gcv)| (of.as_slice(), gcv));
            compliance_family(
                &pb,
                &cv,
                best,
                (geometric, geometric_ss, grouped),
                s2,
                g,
                loads,
            )
            .ok()
        }
        _ => None,
    };
    if let Some((c, ..)) = &family {
        family_scores.push(FamilyScore {
            family: Family::GeometryCompliance,
            cv_rms: c.cv_rms,
            compared_with: Some(geometric),
            se_mm2: Some(c.se),
        });
    }
    let chosen_family = family.as_ref().filter(|(c, ..)| c.chosen);
    let result_family = if chosen_family.is_some() {
        Family::GeometryCompliance
    } else {
        geometric
    };
    // the chosen family's scans: compliance is fitted on the deflected joint values, and its
    // noise model is that of the deflected scans
    let deflected = chosen_family.map(|(_, loads, c, ..)| loads.deflected(scans, c));
    let pbd = deflected.as_deref().map(|d| compliance::with_scans(&pb, d));
    let (pbf, s2f, dof, source) = match (&pbd, chosen_family) {
        (Some(pbd), Some((.., (s2d, dofd, sourced)))) => (pbd, *s2d, *dofd, sourced.clone()),
        _ => (&pb, s2, dof, source),
    };

    // the chosen model on every scan, and what the noise model predicts for the left-out pairs
    let ridge_f = chosen_family.map_or(ridge, |(c, ..)| ridge_of(c.tau.unwrap_or(f64::INFINITY)));
    let (final_fit, combinations, fit_data) = final_fit(pbf, s2f, ridge_f)?;
    let (unshrunk, jackknife) = comparable(pbf, s2f, ridge_f, &final_fit)?;
    let (mut predicted_ss, mut held_out) = predict_held_out(&pb, &cv, best, s2, ridge)?;
    if let (Some(pbd), Some((.., Some(folds), _))) = (&pbd, chosen_family) {
        // the family's prediction: its fold fits on the deflected scans
        predicted_ss = predict_held_out(pbd, folds, best, s2f, ridge_f)?.0;
    }
    let mut accuracy = Accuracy {
        nominal_rms,
        calibrated_rms: rms(ss[best]),
        predicted_rms: rms(predicted_ss),
        folds: cv.folds_scored,
        pairs: cv.scored,
        improved: result_family != Family::Nominal,
        status: Status::Ok,
        defect: None,
        unscored_folds: cv.folds - cv.folds_scored,
    };
    let offsets = offsets_cv.as_ref().map(|o| {
        let f = families::offsets_family(&pb, rms(o.fold_ss.iter().sum()));
        if result_family == Family::Offsets {
            // (the predicted RMS stays the geometry's: the noise alone, without the bias the
            // offsets leave)
            family_accuracy(f.cv_rms, &o.predicted, scans, &mut accuracy, &mut held_out);
        }
        f
    });
    if let Some((c, _, _, predicted, ..)) = chosen_family {
        let cv_rms = c.cv_rms.unwrap_or(accuracy.calibrated_rms);
        family_accuracy(cv_rms, predicted, scans, &mut accuracy, &mut held_out);
    }
    let pair_sigma = pair_sigmas(pbf, &pb.pairs, s2f);
    // the guard: numbers that contradict themselves choose nothing, and the nominal stays
    let calibrated_distance = |a: usize, b: usize| -> f64 {
        let (sa, sb) = (&pbf.scans[a], &pbf.scans[b]);
        let r = match (result_family, &offsets) {
            (Family::Offsets, Some(o)) => &o.robot,
            _ => &final_fit.robot,
        };
        (r.marker_at(&sb.theta, sb.marker) - r.marker_at(&sa.theta, sa.marker)).norm()
    };
    let evidence = guard::Evidence {
        nominal_fitted: guard::median_relative(pb.pairs.iter().map(|&(a, b)| {
            let d = (scans[b].centre - scans[a].centre).norm();
            (d - (pb.points[b] - pb.points[a]).norm(), d)
        })),
        nominal_left_out: guard::median_relative(held_out.iter().map(|h| {
            (
                h.nominal_residual,
                (scans[h.b].centre - scans[h.a].centre).norm(),
            )
        })),
        calibrated_fitted_rms: guard::rms_on(&pb, &pb.pairs, calibrated_distance),
        handed_over: result_family != Family::Nominal,
    };
    let floor = 1e-6 * model::characteristic_length(nominal);
    let result_family = match guard::defect(&accuracy, &evidence, floor) {
        Some(why) => {
            accuracy.status = Status::Defect;
            accuracy.defect = Some(why);
            accuracy.improved = false;
            Family::Nominal
        }
        None => result_family,
    };
    let geometry_is_result = matches!(result_family, Family::Geometry | Family::GeometryCompliance);
    let robot = match (result_family, &offsets) {
        (Family::Offsets, Some(o)) => o.robot.clone(),
        _ if geometry_is_result => final_fit.robot.clone(),
        _ => nominal.clone(),
    };
    let frames = frame_estimates(pbf, &fit_data, &final_fit, geometry_is_result, s2f, ridge_f)?;
    let chosen_tau = match (chosen_family, result_family) {
        (Some((c, ..)), _) => c.tau,
        // the offsets have no Tikhonov prior
        (None, Family::Offsets) => None,
        (None, _) => tau.is_finite().then_some(tau),
    };
    progress.finish();
    Ok(Calibration {
        identification: final_fit,
        robot,
        accuracy,
        compliance: family.map(|(mut c, ..)| {
            c.chosen &= result_family == Family::GeometryCompliance;
            c
        }),
        noise: noise_of(scans, opts, s2f, dof, source),
        tau: chosen_tau,
        candidates,
        fold_of: cv.fold_of,
        held_out,
        repeats,
        combinations,
        unshrunk,
        jackknife,
        pair_sigma,
        pairs: pb.pairs,
        frames,
        alternative,
        family: result_family,
        families: family_scores,
        offsets,
        group_check,
    })
}

/// How many fits a calibration does at most, for its progress: the noise model's 4, each fold's
/// candidates, its prediction and its fit of the other observations, the final fit, and with
/// masses the compliance family's folds and final fit (folds may be fewer).
fn total_fits(opts: &CalibrateOptions) -> usize {
    let folds = opts.folds.max(2);
    4 + folds * (opts.tau_grid.len().max(1) + 2)
        + 2
        + opts.jackknife_groups
        + opts.gravity.as_ref().map_or(0, |_| folds + 5)
}

/// Every Tikhonov candidate with its cross-validated RMS (`ss`: each one's sum of squares).
fn candidates_of(cv: &cv::CrossValidation, ss: &[f64]) -> Vec<Candidate> {
    let rms = |s: f64| (s / cv.scored.max(1) as f64).sqrt();
    cv.taus
        .iter()
        .zip(ss)
        .map(|(&tau, &s)| Candidate {
            tau: tau.is_finite().then_some(tau),
            cv_rms: rms(s),
        })
        .collect()
}

/// The noise model of the result: the positioning variance `s2` with its degrees of freedom and
/// source, the centres' measurement σ, the prior, and what the repeated poses alone give.
fn noise_of(
    scans: &[ScanCentre],
    opts: &CalibrateOptions,
    s2: f64,
    dof: f64,
    source: String,
) -> NoiseModel {
    let (repeat_s2, repeat_dof) = repeat_variance(scans, &opts.comparable);
    NoiseModel {
        positioning_sigma: s2.sqrt(),
        measurement_sigma: measurement_sigma(scans),
        dof,
        source,
        prior: opts.positioning_prior,
        repeat_sigma: repeat_s2.map(f64::sqrt),
        repeat_dof,
    }
}

/// The other observations on the same folds at the chosen candidate's strength, and which the
/// data favour (none when they cannot be fitted).
fn alternative(
    pb: &Problem,
    cv: &cv::CrossValidation,
    best: usize,
    s2: f64,
) -> Option<Alternative> {
    let rms = |s: f64| (s / cv.scored.max(1) as f64).sqrt();
    let opts = pb.opts;
    score_other(pb, cv, best, s2).map(|other| {
        let (mine, n) = (&cv.fold_ss[best], cv.scored.max(1));
        let diff = (other.iter().sum::<f64>() - mine.iter().sum::<f64>()) / n as f64;
        let se = paired_se(&other, mine, n);
        let observations = opts.observations.other();
        Alternative {
            observations,
            cv_rms: rms(other.iter().sum()),
            chosen_rms: rms(mine.iter().sum()),
            se,
            favoured: if diff > NOMINAL_MARGIN_SE * se {
                Some(opts.observations)
            } else if -diff > NOMINAL_MARGIN_SE * se {
                Some(observations)
            } else {
                None
            },
        }
    })
}

/// A chosen family's accuracy (the offsets', the compliance's): its cross-validated RMS
/// `cv_rms`, and each left-out pair's calibrated residual from its fold fits (`predicted` by
/// (fold, a, b)).
fn family_accuracy(
    cv_rms: f64,
    predicted: &HashMap<(usize, usize, usize), f64>,
    scans: &[ScanCentre],
    accuracy: &mut Accuracy,
    held_out: &mut [HeldOutPair],
) {
    accuracy.calibrated_rms = cv_rms;
    accuracy.improved = true;
    for h in held_out {
        if let Some(d) = predicted.get(&(h.fold, h.a, h.b)) {
            h.calibrated_residual = (scans[h.b].centre - scans[h.a].centre).norm() - d;
        }
    }
}

/// The compliance family's check on folds that leave out whole groups (`gcv`, its first
/// candidate the geometric choice's Tikhonov strength, then the weaker ones): the nominal, that
/// candidate, the geometric choice `current` and the family at its Tikhonov `tau` on the same
/// left-out pairs.
fn group_folds(
    pb: &Problem,
    loads: &Loads,
    (of, gcv): (&[Option<usize>], &cv::CrossValidation),
    current: Family,
    s2: f64,
    tau: f64,
) -> SweepFolds {
    let n = gcv.scored.max(1);
    let rms = |v: &[f64]| (v.iter().sum::<f64>() / n as f64).sqrt();
    let family = compliance::cross_validate(pb, loads, gcv, 0, s2).and_then(|f| {
        let t = f.taus.iter().position(|&t| t == tau)?;
        Some(rms(&f.fold_ss[t]))
    });
    SweepFolds {
        sweeps: of.iter().flatten().max().map_or(0, |g| g + 1),
        scans: of.iter().flatten().count(),
        folds: gcv.folds_scored,
        pairs: gcv.scored,
        nominal_rms: rms(&gcv.fold_nominal),
        geometry_rms: rms(&gcv.fold_ss[0]),
        compared_rms: match current {
            Family::Geometry => rms(&gcv.fold_ss[0]),
            Family::Offsets => rms(&families::offsets_cv(pb, gcv).fold_ss),
            _ => rms(&gcv.fold_nominal),
        },
        family_rms: family,
    }
}

/// Folds that leave out whole groups: each scan's group and the cross-validation on them.
type Grouped<'a> = Option<(&'a [Option<usize>], &'a cv::CrossValidation)>;

/// What [`compliance_family`] gives: the result, the loads, the coefficients on every scan, each
/// left-out pair's predicted distance by (fold, a, b), and the cross-validation with the
/// family's fold fits in place of the geometric choice's (for the prediction).
type FamilyResult = (
    Compliance,
    Loads,
    Vec<f64>,
    HashMap<(usize, usize, usize), f64>,
    Option<cv::CrossValidation>,
    (f64, f64, String),
);

/// The compliance family cross-validated against the geometric choice (the family `current`
/// and its per-fold sums; `best` the geometric candidate) on its folds, and fitted on every
/// scan: the result, the loads, the coefficients on every scan, each left-out pair's
/// predicted distance by (fold, a, b), the family's fold fits, and the noise model of the
/// scans deflected by those coefficients.
fn compliance_family(
    pb: &Problem,
    cv: &cv::CrossValidation,
    best: usize,
    (current, geometric, grouped): (Family, &[f64], Grouped<'_>),
    s2: f64,
    gravity: &GravityModel,
    loads: Loads,
) -> Result<FamilyResult, IdentifyError> {
    let n = cv.scored.max(1);
    let rms = |s: f64| (s / n as f64).sqrt();
    let family_cv = compliance::cross_validate(pb, &loads, cv, best, s2);
    let (chosen, se, cv_rms, (predicted, family_folds), tau) = match &family_cv {
        Some(fcv) => {
            // the family's own Tikhonov choice, then the family against the geometric choice
            let (t, _) = choose(&fcv.taus, &fcv.fold_ss, &cv.fold_nominal, n);
            let ss = &fcv.fold_ss[t];
            let (chosen, se) = compliance::choose(ss, geometric, &cv.fold_nominal, n);
            let mut predicted = HashMap::new();
            // the family's fold fits where the prediction looks for the chosen and the most
            // flexible candidate's
            let mut folds = cv.clone();
            for fits in &mut folds.fold_fits {
                fits.iter_mut().for_each(|r| *r = None);
            }
            for (k, &f) in fcv.folds.iter().enumerate() {
                for (&(a, b), &d) in cv.fold_tests[f].iter().zip(&fcv.predicted[t][k]) {
                    predicted.insert((f, a, b), d);
                }
                for (u, r) in folds.fold_fits[f].iter_mut().enumerate() {
                    if u == best || !cv.taus[u].is_finite() {
                        *r = Some(fcv.robots[t][k].clone());
                    }
                }
            }
            (
                chosen,
                se,
                Some(rms(ss.iter().sum())),
                (predicted, Some(folds)),
                fcv.taus[t],
            )
        }
        None => (false, 0.0, None, (HashMap::new(), None), cv.taus[best]),
    };
    // folds that leave out whole groups (sweeps, frames, placements): the family must not do
    // worse there
    let sweep_folds = grouped.map(|g| group_folds(pb, &loads, g, current, s2, tau));
    let chosen = chosen
        && sweep_folds
            .as_ref()
            .is_none_or(|s| s.family_rms.is_some_and(|f| f <= s.compared_rms));
    let ridge = ridge_of(tau);
    let fit = compliance::fit_family(
        pb,
        &loads,
        None,
        s2,
        ridge,
        pb.nominal,
        &vec![0.0; loads.joints.len()],
    )?;
    pb.progress.tick();
    // the coefficients' σ from the noise the family leaves: the geometry's s2 also holds the
    // deflections the geometry could not follow (on a UR10-sized arm it made σ ~15× too large)
    let deflected = loads.deflected(pb.scans, &fit.c);
    let noise = noise_model(&compliance::with_scans(pb, &deflected))?;
    let cov = fit.covariance(pb.scans, noise.0);
    let result = Compliance {
        joints: loads.joints.clone(),
        std: (0..fit.c.len())
            .map(|q| cov[(q, q)].max(0.0).sqrt())
            .collect(),
        coefficients: fit.c.clone(),
        torque_rms: loads.torque_rms.clone(),
        cv_rms,
        geometric_rms: rms(geometric.iter().sum()),
        geometry_rms: rms(cv.fold_ss[best].iter().sum()),
        se,
        chosen,
        tau: tau.is_finite().then_some(tau),
        sweep_folds,
        gravity: gravity.clone(),
        torque_robot: pb.nominal.clone(),
    };
    Ok((result, loads, fit.c, predicted, family_folds, noise))
}

/// Positions: each frame's transform and covariance for the robot of the result (the fit's, or
/// the nominal's when it is kept: its frames refitted to it); none for distances.
fn frame_estimates(
    pb: &Problem,
    data: &TrainData,
    fit: &Identification,
    improved: bool,
    s2: f64,
    ridge: f64,
) -> Result<Vec<FrameEstimate>, IdentifyError> {
    if !matches!(data, TrainData::Positions { .. }) {
        return Ok(Vec::new());
    }
    let at_nominal;
    let fit = if improved {
        fit
    } else {
        let mut o = pb.opts.identify.clone();
        o.ridge = ridge;
        o.max_iterations = 0;
        at_nominal = data.identify(pb.nominal, pb.nominal, &o)?;
        &at_nominal
    };
    let sens = data.sensitivity(pb, fit, ridge);
    let hf = sens.h_frames.as_ref().expect("positions");
    let cov = sandwich(hf, pb.scans, s2);
    Ok(fit
        .frames
        .iter()
        .enumerate()
        .map(|(f, t)| FrameEstimate {
            frame_from_base: *t,
            covariance: Matrix6::from_fn(|a, b| cov[(6 * f + a, 6 * f + b)]),
            scans: pb.scans.iter().filter(|s| s.frame == f).count(),
        })
        .collect())
}

/// The chosen unshrunk fit and combinations, and its jackknife.
type UnshrunkAndJackknife = (
    Option<(Identification, Vec<Combination>)>,
    Option<Jackknife>,
);

/// What a comparison of calibrations tests ([`crate::compare()`]): it must not be shrunk toward
/// the nominal (two sessions shrink differently), so with a Tikhonov weight `ridge` the same fit
/// without it; and that fit's spread when scans are left out (a refit that fails leaves the
/// comparison to the sandwich covariance; the calibration goes on).
fn comparable(
    pb: &Problem,
    s2: f64,
    ridge: f64,
    chosen: &Identification,
) -> Result<UnshrunkAndJackknife, IdentifyError> {
    let unshrunk = if ridge > 0.0 {
        let (fit, combinations, _) = final_fit(pb, s2, 0.0)?;
        Some((fit, combinations))
    } else {
        None
    };
    let fit = unshrunk.as_ref().map_or(chosen, |(f, _)| f);
    let jackknife = jackknife::jackknife(pb, s2, fit).ok().flatten();
    Ok((unshrunk, jackknife))
}

/// The chosen model (Tikhonov weight `ridge`) on every scan: the fit with its sandwich
/// covariance (natural units) in the estimates, and the combinations of parameters the data
/// determine (right singular vectors of the scaled, weighted Jacobian).
fn final_fit(
    pb: &Problem,
    s2: f64,
    ridge: f64,
) -> Result<(Identification, Vec<Combination>, TrainData), IdentifyError> {
    let (nominal, scales) = (pb.nominal, &pb.scales);
    let p = scales.len();
    let names = model::parameter_names(nominal);
    let data = pb.train(None, s2);
    let mut o = pb.opts.identify.clone();
    o.ridge = ridge;
    let mut fit = data.identify(nominal, nominal, &o)?;
    pb.progress.tick();
    let sens = data.sensitivity(pb, &fit, ridge);
    let cov_scaled = sandwich(&sens.h, pb.scans, s2);
    let mut cov = cov_scaled.clone();
    for a in 0..p {
        for b in 0..p {
            cov[(a, b)] *= scales[a] * scales[b];
        }
    }
    for (q, e) in fit.estimates.iter_mut().enumerate() {
        e.std = cov[(q, q)].max(0.0).sqrt();
    }
    fit.covariance = cov;
    let x: Vec<f64> = deviation(nominal, &fit.robot)
        .iter()
        .zip(scales)
        .map(|(d, s)| d / s)
        .collect();
    let combinations = (0..sens.v.ncols())
        .map(|j| {
            let v = sens.v.column(j);
            let value = v.iter().zip(&x).map(|(a, b)| a * b).sum();
            let std = (v.transpose() * &cov_scaled * v)[(0, 0)].max(0.0).sqrt();
            let mut terms: Vec<(String, f64)> =
                names.iter().cloned().zip(v.iter().copied()).collect();
            terms.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
            terms.truncate(3);
            Combination {
                singular_value: sens.sigma[j],
                value,
                std,
                terms,
                vector: v.iter().copied().collect(),
            }
        })
        .collect();
    Ok((fit, combinations, data))
}
