//! The headline numbers, shared by report.html and summary.json.
use serde::Serialize;

use super::input::{ErrorStats, Inputs, Pair};

#[derive(Debug, Clone, Serialize)]
pub struct SetSummary {
    pub pairs: usize,
    pub before: ErrorStatsOut,
    pub after: ErrorStatsOut,
    /// before.rms / after.rms
    pub improvement_rms: Option<f64>,
    /// before.max / after.max
    pub improvement_max: Option<f64>,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct ErrorStatsOut {
    pub mean_mm: f64,
    pub rms_mm: f64,
    pub max_mm: f64,
}

impl From<ErrorStats> for ErrorStatsOut {
    fn from(s: ErrorStats) -> Self {
        ErrorStatsOut {
            mean_mm: s.mean,
            rms_mm: s.rms,
            max_mm: s.max,
        }
    }
}

fn ratio(a: f64, b: f64) -> Option<f64> {
    (b > 0.0 && a.is_finite() && b.is_finite()).then(|| a / b)
}

impl SetSummary {
    fn new(pairs: usize, before: ErrorStats, after: ErrorStats) -> Self {
        SetSummary {
            pairs,
            before: before.into(),
            after: after.into(),
            improvement_rms: ratio(before.rms, after.rms),
            improvement_max: ratio(before.max, after.max),
        }
    }

    /// From identification.json when it has the set, else from the pairs of distances.parquet.
    fn from_inputs(ident: Option<&super::input::SetStats>, pairs: &[&Pair]) -> Option<Self> {
        if let Some(s) = ident {
            return Some(SetSummary::new(s.pairs, s.before, s.after));
        }
        let before = ErrorStats::of(pairs.iter().map(|p| p.residual_before))?;
        let after = ErrorStats::of(pairs.iter().map(|p| p.residual_after))?;
        Some(SetSummary::new(pairs.len(), before, after))
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct ScanSummary {
    /// rows of markers.parquet: one per scan file and per centres row (several per scan with
    /// several markers)
    pub total: usize,
    pub used: usize,
    pub flagged: usize,
    /// distinct scans (poses) among the used rows
    #[serde(skip_serializing_if = "Option::is_none")]
    pub poses: Option<usize>,
}

#[derive(Debug, Clone, Serialize)]
pub struct FlaggedScan {
    pub scan: String,
    pub status: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Level {
    /// at the scanner's noise level
    Good,
    /// near it: a small model error remains
    Fair,
    /// well above it
    Poor,
    /// no noise level to compare with, or no validation pairs
    Unknown,
}

/// summary.json: the report's headline numbers for machines (field order is the file's order).
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// cross-validated accuracy: what the calibration achieved on scans it did not see
    pub accuracy: Option<calib::Accuracy>,
    pub robot: String,
    pub joints: usize,
    pub parameters: usize,
    /// numerical rank of the identification Jacobian = identifiable parameter combinations
    pub rank: usize,
    pub converged: Option<bool>,
    /// least-squares steps taken (iteration 0 is the nominal model)
    pub iterations: usize,
    pub scans: ScanSummary,
    pub flagged_scans: Vec<FlaggedScan>,
    pub training: Option<SetSummary>,
    pub validation: Option<SetSummary>,
    /// the scanner's noise: median over the used scans of the sphere-fit residual RMS, mm
    pub scanner_noise_mm: Option<f64>,
    /// RMS over validation (else training) pairs of the distance σ propagated from the marker fits, mm
    pub distance_sigma_mm: Option<f64>,
    /// what the verdict compares the validation RMS with: scanner_noise_mm, else distance_sigma_mm
    pub noise_level_mm: Option<f64>,
    pub level: Level,
    pub verdict: String,
    pub max_tilt_deg: Option<f64>,
    pub max_shift_mm: Option<f64>,
    pub null_directions: Vec<String>,
}

impl Summary {
    /// The headline numbers and the verdict of an output folder's tables.
    pub fn new(inp: &Inputs) -> Self {
        let id = &inp.identification;
        let train: Vec<&Pair> = inp.pairs.iter().filter(|p| !p.is_validation()).collect();
        let valid: Vec<&Pair> = inp.pairs.iter().filter(|p| p.is_validation()).collect();
        let training = SetSummary::from_inputs(id.training.as_ref(), &train);
        let validation = SetSummary::from_inputs(id.validation.as_ref(), &valid);

        let flagged_scans: Vec<FlaggedScan> = inp
            .markers
            .iter()
            .filter(|m| !m.is_ok())
            .map(|m| FlaggedScan {
                scan: m.scan.clone(),
                status: m.status.clone(),
            })
            .collect();
        let scans = match id.scans {
            Some(s) => ScanSummary {
                total: s.total,
                used: s.used,
                flagged: s.flagged,
                poses: s.poses,
            },
            None => ScanSummary {
                total: inp.markers.len(),
                used: inp.markers.len() - flagged_scans.len(),
                flagged: flagged_scans.len(),
                poses: None,
            },
        };

        let (scanner_noise_mm, distance_sigma_mm, noise) = noise_levels(inp, &train, &valid);

        let (level, verdict) = match &id.accuracy {
            Some(a) => accuracy_verdict(
                a,
                id.noise.as_ref(),
                &id.weakest_joints(3),
                id.converged,
                id.group_check.as_ref(),
            ),
            None => verdict(training.as_ref(), validation.as_ref(), noise, id.converged),
        };
        let max_of = |f: fn(&super::input::JointChange) -> f64| {
            id.joint_changes
                .iter()
                .map(f)
                .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.max(x))))
        };
        Summary {
            accuracy: id.accuracy.clone(),
            robot: id.robot.clone(),
            joints: id.joints,
            parameters: id.parameters,
            rank: id.rank,
            converged: id.converged,
            iterations: id.iterations.iter().map(|i| i.iteration).max().unwrap_or(0),
            scans,
            flagged_scans,
            training,
            validation,
            scanner_noise_mm,
            distance_sigma_mm,
            noise_level_mm: noise.map(Noise::mm),
            level,
            verdict,
            max_tilt_deg: max_of(|j| j.tilt_deg.abs()),
            max_shift_mm: max_of(|j| j.shift_mm.abs()),
            null_directions: id.null_directions.clone(),
        }
    }
}

/// The noise the errors are judged against: the median sphere-fit residual of the usable markers
/// (the scanner's noise), the RMS σ of the distances (validation pairs if any), and which of them
/// is the level.
fn noise_levels(
    inp: &Inputs,
    train: &[&Pair],
    valid: &[&Pair],
) -> (Option<f64>, Option<f64>, Option<Noise>) {
    let mut fit_rms: Vec<f64> = inp
        .markers
        .iter()
        .filter(|m| m.is_ok())
        .filter_map(|m| m.rms)
        .collect();
    fit_rms.sort_by(f64::total_cmp);
    let scanner_noise_mm = match fit_rms.len() {
        0 => None,
        n if n % 2 == 1 => Some(fit_rms[n / 2]),
        n => Some(0.5 * (fit_rms[n / 2 - 1] + fit_rms[n / 2])),
    };
    let noise_pairs = if valid.is_empty() { train } else { valid };
    let sig: Vec<f64> = noise_pairs.iter().filter_map(|p| p.sigma).collect();
    let distance_sigma_mm = (!sig.is_empty())
        .then(|| (sig.iter().map(|s| s * s).sum::<f64>() / sig.len() as f64).sqrt());
    let noise = match (scanner_noise_mm, distance_sigma_mm) {
        (Some(n), _) if n > 0.0 => Some(Noise::Scanner(n)),
        (_, Some(s)) if s > 0.0 => Some(Noise::Fits(s)),
        _ => None,
    };
    (scanner_noise_mm, distance_sigma_mm, noise)
}

/// The noise level the validation error is judged against.
#[derive(Debug, Clone, Copy)]
enum Noise {
    /// the scanner's own noise: sphere-fit residual per point
    Scanner(f64),
    /// the distance σ propagated from the marker fits (when the fits have no residual column)
    Fits(f64),
}

impl Noise {
    fn mm(self) -> f64 {
        match self {
            Noise::Scanner(x) | Noise::Fits(x) => x,
        }
    }
}

/// The verdict when the numbers contradict themselves (issue 44): the accuracy is a defect, or
/// the chosen family's gain did not hold with whole groups left out. `None` otherwise.
fn contradiction(
    a: &calib::Accuracy,
    groups: Option<&crate::identification::GroupCheckInfo>,
) -> Option<(Level, String)> {
    use super::html::mm;
    if let Some(why) = &a.defect {
        return Some((
            Level::Poor,
            format!(
                "Defect: the cross-validation contradicts itself ({why}). No model was chosen on \
                 these numbers, so calibrated_robot.toml is the nominal robot. Check that the \
                 pairs compared are of one frame and one placement (frames, pairs.csv) and that \
                 the robot and its units are right."
            ),
        ));
    }
    if let Some(g) = groups.filter(|g| !g.holds) {
        return Some((
            Level::Poor,
            format!(
                "Not improved: the {} model beat the nominal on left-out scans ({} mm against \
                 {} mm), but not with {}. The session's parts disagree{}, so \
                 calibrated_robot.toml is the nominal robot. A drift or a setup change between \
                 them is the usual cause: repeat the session with the parts interleaved.",
                g.family.name(),
                mm(g.family_scan_rms),
                mm(a.nominal_rms),
                g.left_out_whole(mm),
                g.disagreeing()
            ),
        ));
    }
    None
}

/// What the groups left out whole add to a verdict of improvement, and the folds that scored
/// nothing; empty when neither.
fn group_words(
    a: &calib::Accuracy,
    groups: Option<&crate::identification::GroupCheckInfo>,
) -> String {
    use super::html::mm;
    let mut text = String::new();
    if let Some(g) = groups.filter(|g| g.holds && g.pairs > 0) {
        text.push_str(&format!(
            " With {}{}.",
            g.left_out_whole(mm),
            if g.kind == calib::calibrate::GroupKind::Sweeps {
                ": poses unlike these single-joint sweeps may see errors up to that"
            } else {
                ""
            }
        ));
    }
    if a.unscored_folds > 0 {
        text.push_str(&format!(
            " {} of {} folds scored nothing: their left-out scans had no comparable pair.",
            a.unscored_folds,
            a.folds + a.unscored_folds
        ));
    }
    text
}

/// The verdict from the cross-validated accuracy: the calibrated model against the nominal on
/// the same left-out pairs, and against what the noise model predicts (like with like: all
/// three are distance RMS on pairs of scans the fit did not see).
fn accuracy_verdict(
    a: &calib::Accuracy,
    noise: Option<&calib::NoiseModel>,
    weakest: &[String],
    converged: Option<bool>,
    groups: Option<&crate::identification::GroupCheckInfo>,
) -> (Level, String) {
    use super::html::{factor, mm, sig};
    if let Some(verdict) = contradiction(a, groups) {
        return verdict;
    }
    if !a.improved {
        let joints = if weakest.is_empty() {
            String::new()
        } else {
            format!(
                " The least determined combinations involve {}: move {} over {} whole range.",
                weakest.join(", "),
                if weakest.len() == 1 { "it" } else { "them" },
                if weakest.len() == 1 { "its" } else { "their" }
            )
        };
        let noise_words = noise.map_or(String::new(), |n| {
            format!(
                " The residuals show {} mm of positioning noise per coordinate, against which \
                 these scans cannot pin the model down.",
                mm(n.positioning_sigma)
            )
        });
        return (
            Level::Poor,
            format!(
                "Not improved: on scans left out of the fit, no calibrated model beat the \
                 nominal ({} mm against {} mm distance RMS, {} pairs in {} folds), so \
                 calibrated_robot.toml is the nominal robot.{noise_words} More scans would help, \
                 spread over the range of every joint.{joints}",
                mm(a.calibrated_rms),
                mm(a.nominal_rms),
                a.pairs,
                a.folds
            ),
        );
    }
    let q = a.calibrated_rms / a.predicted_rms.max(1e-300);
    let (level, words) = if q <= 1.5 {
        (Level::Good, "as the noise model predicts")
    } else if q <= 3.0 {
        (
            Level::Fair,
            "above what the noise model predicts: some error is not explained",
        )
    } else {
        (
            Level::Poor,
            "far above what the noise model predicts: the model or some scans are wrong",
        )
    };
    let mut text = format!(
        "Calibrated: {} mm distance RMS on scans left out of the fit (nominal {} mm, {}× \
         better; {} pairs in {} folds), {words} ({} mm).",
        mm(a.calibrated_rms),
        mm(a.nominal_rms),
        factor(a.nominal_rms / a.calibrated_rms.max(1e-300)),
        a.pairs,
        a.folds,
        mm(a.predicted_rms)
    );
    if let Some(n) = noise {
        text.push_str(&format!(
            " Noise estimated from the residuals: {} mm per coordinate of positioning (joint \
             repeatability and what the model does not describe), {} mm of centre measurement.",
            sig(n.positioning_sigma),
            sig(n.measurement_sigma)
        ));
    }
    text.push_str(&group_words(a, groups));
    if converged == Some(false) {
        text.push_str(" The identification did not converge.");
    }
    (level, text)
}

/// A plain-language judgement of the validation error against the scanner's noise.
fn verdict(
    training: Option<&SetSummary>,
    validation: Option<&SetSummary>,
    noise: Option<Noise>,
    converged: Option<bool>,
) -> (Level, String) {
    use super::html::{factor, mm};
    let mut text;
    let level;
    match (validation, training) {
        (Some(v), _) => {
            let rms = v.after.rms_mm;
            text = format!("Validation error {} mm RMS", mm(rms));
            match noise {
                Some(n) => {
                    let q = rms / n.mm();
                    let (l, words) = if q <= 1.5 {
                        (Level::Good, "at the scanner's noise level")
                    } else if q <= 3.0 {
                        (
                            Level::Fair,
                            "a few times the scanner's noise level; a small model error remains",
                        )
                    } else {
                        (Level::Poor, "well above the scanner's noise level: the model or some scans leave error unexplained")
                    };
                    level = l;
                    let against = match n {
                        Noise::Scanner(x) => format!(
                            "the scanner's noise of {} mm (median sphere-fit residual)",
                            mm(x)
                        ),
                        Noise::Fits(x) => format!("{} mm expected from the marker fits", mm(x)),
                    };
                    text.push_str(&format!(" against {against}: {words}."));
                }
                None => {
                    level = Level::Unknown;
                    text.push_str(" (no noise level to compare it with).");
                }
            }
            if let Some(f) = v.improvement_rms {
                text.push_str(&format!(" Calibration reduced it {}×.", factor(f)));
            }
            if let Some(t) = training.filter(|t| t.after.rms_mm > 0.0 && rms > 2.0 * t.after.rms_mm)
            {
                text.push_str(&format!(
                    " It is {}× the training error: the fit does not fully carry over to new poses.",
                    factor(rms / t.after.rms_mm)
                ));
            }
        }
        (None, Some(t)) => {
            level = Level::Unknown;
            text = format!(
                "No validation pairs: the training error {} mm RMS was seen by the fit and may flatter the model.",
                mm(t.after.rms_mm)
            );
        }
        (None, None) => {
            level = Level::Unknown;
            text = "No distance pairs: nothing to judge.".to_owned();
        }
    }
    if converged == Some(false) {
        text.push_str(" The identification did not converge.");
    }
    (level, text)
}
