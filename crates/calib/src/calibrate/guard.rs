//! The guard on the self-report (issue 44): numbers that cannot be right mark the run as a
//! defect. A marked run chooses no model on them and keeps the nominal.
//!
//! The nominal is fitted to nothing, so it must err about as much on the left-out pairs as on
//! the fitted ones. Both sets of pairs are comparable under one rule, so they are the same kind
//! of distance. When they are not, the folds scored pairs that mean nothing. A nominal that errs
//! by a tenth of the distances themselves is not a robot's model: a small correction of its axes
//! cannot repair it. A calibrated model whose left-out error is far above both what it leaves on
//! the pairs it was fitted to and what its noise model predicts has broken, and is not handed
//! over. The nominal's errors are compared as medians of relative errors (error over distance):
//! relative, so that pairings whose fitted pairs are short (`chain`) are not mistaken for a
//! defect; medians, so that a few bad scans (which the noise model and the report deal with) are
//! not either.

use serde::{Deserialize, Serialize};

use super::{Accuracy, Problem};

/// How far above the fitted pairs' error the left-out pairs' error may be before the run is a
/// defect: for the nominal, a ratio of median relative errors; for the calibrated model, of
/// RMS. Two sets of comparable pairs of one session differ by a few times at most; 20× is the
/// issue's "far above".
pub const DEFECT_RATIO: f64 = 20.0;

/// The largest relative error of the nominal on the left-out pairs (the median of error over
/// distance) that a robot's model can have: a tenth of the distance.
pub const PLAUSIBLE_NOMINAL_ERROR: f64 = 0.1;

/// Whether the accuracy the run reports can stand (identification.json `accuracy.status`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// nothing contradicts it
    #[default]
    Ok,
    /// it contradicts itself ([`Accuracy::defect`] says how): the nominal is kept
    Defect,
}

/// The median over some pairs of |error| / distance (0 for none): robust to a few bad scans
/// (a scan file that is another scan's), which the guard must not mistake for a session whose
/// pairs are not comparable.
pub(super) fn median_relative(errors: impl IntoIterator<Item = (f64, f64)>) -> f64 {
    let mut r: Vec<f64> = errors
        .into_iter()
        .map(|(e, d)| e.abs() / d.abs().max(1e-300))
        .filter(|x| x.is_finite())
        .collect();
    if r.is_empty() {
        return 0.0;
    }
    r.sort_by(f64::total_cmp);
    let m = r.len() / 2;
    if r.len() % 2 == 1 {
        r[m]
    } else {
        0.5 * (r[m - 1] + r[m])
    }
}

/// The RMS (mm) of `model_distance(a, b)`'s errors on `pairs` against the measured distances.
pub(super) fn rms_on(
    pb: &Problem,
    pairs: &[(usize, usize)],
    model_distance: impl Fn(usize, usize) -> f64,
) -> f64 {
    let ss: f64 = pairs
        .iter()
        .map(|&(a, b)| {
            ((pb.scans[b].centre - pb.scans[a].centre).norm() - model_distance(a, b)).powi(2)
        })
        .sum();
    (ss / pairs.len().max(1) as f64).sqrt()
}

/// What the guard reads.
pub(super) struct Evidence {
    /// the nominal's median relative error on the fitted pairs
    pub(super) nominal_fitted: f64,
    /// the same on the left-out pairs
    pub(super) nominal_left_out: f64,
    /// the model whose left-out RMS is `accuracy.calibrated_rms`, its RMS on the fitted pairs
    /// (mm)
    pub(super) calibrated_fitted_rms: f64,
    /// a calibrated model is the result (not the nominal)
    pub(super) handed_over: bool,
}

/// Why the accuracy cannot stand, if it cannot. `floor` (mm) is an RMS below which numbers are
/// round-off, not errors.
pub(super) fn defect(a: &Accuracy, e: &Evidence, floor: f64) -> Option<String> {
    let pct = |x: f64| format!("{:.3}%", 100.0 * x);
    let (left, fitted) = (e.nominal_left_out, e.nominal_fitted);
    if a.pairs > 0 && left > DEFECT_RATIO * fitted.max(1e-12) && a.nominal_rms > floor {
        return Some(format!(
            "the nominal errs by {} of the distance on the left-out pairs and by {} on the fitted pairs (medians): the left-out pairs are not comparable like the fitted ones (frames, placements, pairs.csv)",
            pct(left),
            pct(fitted)
        ));
    }
    if a.pairs > 0 && left > PLAUSIBLE_NOMINAL_ERROR {
        return Some(format!(
            "the nominal errs by {} of the distance on the left-out pairs (median): no robot's model is that far off; the pairs are not comparable, or the robot or its units are wrong",
            pct(left)
        ));
    }
    let bar = e.calibrated_fitted_rms.max(a.predicted_rms).max(floor);
    if e.handed_over && a.pairs > 0 && a.calibrated_rms > DEFECT_RATIO * bar {
        return Some(format!(
            "the calibrated model's cross-validated RMS {:.4} mm is {:.0}× what it leaves on the pairs it was fitted to ({:.4} mm) and what its noise model predicts ({:.4} mm)",
            a.calibrated_rms,
            a.calibrated_rms / bar,
            e.calibrated_fitted_rms,
            a.predicted_rms
        ));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_is_robust_to_a_few_bad_pairs() {
        assert_eq!(median_relative([]), 0.0);
        assert_eq!(
            median_relative([(1.0, 10.0), (-3.0, 10.0), (2.0, 10.0)]),
            0.2
        );
        assert_eq!(
            median_relative([(1.0, 10.0), (2.0, 10.0)]),
            0.15000000000000002
        );
        // one scan of 20 another scan's: 19 of 190 pairs off by the whole distance
        let pairs = (0..190).map(|k| {
            if k < 19 {
                (100.0, 100.0)
            } else {
                (0.01, 100.0)
            }
        });
        assert!(median_relative(pairs) < 1e-3);
    }
}
