//! The model families, nested: the nominal, joint offsets alone, the full geometry, the
//! geometry with joint compliance; each cross-validated on the geometric candidates' folds and
//! left-out pairs. A family replaces the nominal only when it beats it by
//! [`NOMINAL_MARGIN_SE`] standard errors; of the offsets and the geometry that do, the one that
//! predicts the left-out pairs better is taken (docs/model.md section 8).

use std::collections::HashMap;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cv::{paired_se, CrossValidation, NOMINAL_MARGIN_SE};
use super::Problem;
use crate::offsets;
use crate::robot::Robot;

/// A model family, from the simplest.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Family {
    /// the nominal robot, unchanged
    #[serde(rename = "nominal")]
    Nominal,
    /// joint-zero corrections and the marker point, every axis where the nominal puts it
    /// ([`crate::offsets`]): what any controller accepts
    #[serde(rename = "offsets")]
    Offsets,
    /// the full geometry (the identification of section 5)
    #[serde(rename = "geometry")]
    Geometry,
    /// the geometry and a compliance on each joint gravity loads ([`super::Compliance`])
    #[serde(rename = "geometry+compliance")]
    GeometryCompliance,
}

impl Family {
    /// The family's name in identification.json and the report.
    pub fn name(self) -> &'static str {
        match self {
            Family::Nominal => "nominal",
            Family::Offsets => "offsets",
            Family::Geometry => "geometry",
            Family::GeometryCompliance => "geometry+compliance",
        }
    }
}

/// One family's score in the choice.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FamilyScore {
    /// the family
    pub family: Family,
    /// its cross-validated distance RMS (mm) on the geometric candidates' left-out pairs
    /// (`None`: it could not be fitted in every fold)
    pub cv_rms: Option<f64>,
    /// the family it was compared with: the nominal for the offsets, the offsets (when they beat
    /// the nominal) or the nominal for the geometry, the geometric choice for the compliance
    /// (`None` for the nominal)
    pub compared_with: Option<Family>,
    /// standard error (mm²) of the difference of the two mean squares, folds as the units
    pub se_mm2: Option<f64>,
}

/// The joint-offsets family fitted on every scan (distances only).
#[derive(Clone, Debug, PartialEq)]
pub struct OffsetsFamily {
    /// joint-zero corrections (rad, mm for a prismatic joint): commanded `θ`, the robot is where
    /// the nominal model is at `θ + offset`
    pub offsets: Vec<f64>,
    /// the marker point's change at home, mm
    pub marker_shift: [f64; 3],
    /// the nominal with those corrections ([`offsets::apply`])
    pub robot: Robot,
    /// cross-validated distance RMS (mm), the geometric candidates' folds and left-out pairs
    pub cv_rms: f64,
}

/// The offsets family on a cross-validation's folds: per scored fold, the sum of squared
/// left-out errors (aligned with `cv.fold_nominal`), and each left-out pair's predicted
/// distance by (fold, a, b).
pub(super) struct OffsetsCv {
    pub(super) fold_ss: Vec<f64>,
    pub(super) predicted: HashMap<(usize, usize, usize), f64>,
}

/// The offsets fitted without each fold's scans (the fitted pairs that avoid them, as the
/// geometry was) and scored on the fold's left-out pairs; a fold with nothing to fit scores as
/// the nominal. In parallel over folds, gathered in fold order: deterministic.
pub(super) fn offsets_cv(pb: &Problem, cv: &CrossValidation) -> OffsetsCv {
    let scans = pb.scans;
    let per_fold: Vec<Option<Vec<f64>>> = (0..cv.folds)
        .into_par_iter()
        .map(|f| {
            // the folds the geometric candidates were scored on, no others
            let scored =
                cv.fold_fits[f].iter().any(Option::is_some) && !cv.fold_tests[f].is_empty();
            if !scored {
                return None;
            }
            let train: Vec<(usize, usize)> = pb
                .pairs
                .iter()
                .copied()
                .filter(|&(a, b)| cv.fold_of[a] != Some(f) && cv.fold_of[b] != Some(f))
                .collect();
            let robot = (!train.is_empty())
                .then(|| offsets::apply(pb.nominal, &offsets::fit(pb.nominal, scans, &train)));
            let distance = |a: usize, b: usize| match &robot {
                Some(r) => (r.marker_at(&scans[b].theta, scans[b].marker)
                    - r.marker_at(&scans[a].theta, scans[a].marker))
                .norm(),
                None => (pb.points[b] - pb.points[a]).norm(),
            };
            Some(
                cv.fold_tests[f]
                    .iter()
                    .map(|&(a, b)| distance(a, b))
                    .collect(),
            )
        })
        .collect();
    let mut out = OffsetsCv {
        fold_ss: Vec::new(),
        predicted: HashMap::new(),
    };
    for (f, d) in per_fold.iter().enumerate() {
        let Some(d) = d else { continue };
        let mut ss = 0.0;
        for (&(a, b), &d) in cv.fold_tests[f].iter().zip(d) {
            ss += ((scans[b].centre - scans[a].centre).norm() - d).powi(2);
            out.predicted.insert((f, a, b), d);
        }
        out.fold_ss.push(ss);
    }
    out
}

/// The offsets fitted on every fitted pair.
pub(super) fn offsets_family(pb: &Problem, cv_rms: f64) -> OffsetsFamily {
    let n = pb.nominal.dof();
    let x = offsets::fit(pb.nominal, pb.scans, &pb.pairs);
    OffsetsFamily {
        robot: offsets::apply(pb.nominal, &x),
        offsets: x[..n].to_vec(),
        marker_shift: [x[n], x[n + 1], x[n + 2]],
        cv_rms,
    }
}

/// Whether the per-fold sums `richer` beat `simpler` by [`NOMINAL_MARGIN_SE`] standard errors
/// (`n` left-out pairs), and that standard error (mean-square units).
pub(super) fn beats(richer: &[f64], simpler: &[f64], n: usize) -> (bool, f64) {
    let n = n.max(1);
    let se = paired_se(simpler, richer, n);
    let gain = (simpler.iter().sum::<f64>() - richer.iter().sum::<f64>()) / n as f64;
    (gain > NOMINAL_MARGIN_SE * se, se)
}

/// The choice among the nominal, the offsets (`offsets`: their per-fold sums, `None` when not a
/// candidate) and the geometry (`geometry`, and whether it beats the nominal by the rule of
/// the Tikhonov choice, `geometry_beats_nominal`): each is eligible when it beats the nominal by
/// the margin, and of the two the one with the smaller cross-validated mean square is taken (the
/// offsets on a tie). Not a margin between the two: folds differ so much in what the offsets
/// miss that the standard error of the difference can exceed a 14-fold gain (measured on a
/// UR-like arm, 20 scans). Returns the family and each one's score.
pub(super) fn choose_geometric(
    cv: &CrossValidation,
    offsets: Option<&[f64]>,
    geometry: &[f64],
    geometry_beats_nominal: bool,
) -> (Family, Vec<FamilyScore>) {
    let n = cv.scored.max(1);
    let rms = |v: &[f64]| (v.iter().sum::<f64>() / n as f64).sqrt();
    let mut scores = vec![FamilyScore {
        family: Family::Nominal,
        cv_rms: Some(rms(&cv.fold_nominal)),
        compared_with: None,
        se_mm2: None,
    }];
    let total = |v: &[f64]| v.iter().sum::<f64>();
    let mut eligible_offsets = None;
    if let Some(o) = offsets {
        let (taken, se) = beats(o, &cv.fold_nominal, n);
        scores.push(FamilyScore {
            family: Family::Offsets,
            cv_rms: Some(rms(o)),
            compared_with: Some(Family::Nominal),
            se_mm2: Some(se),
        });
        eligible_offsets = taken.then_some(o);
    }
    // against the nominal, the Tikhonov choice's own rule decides (the same margin)
    let against = eligible_offsets.map_or((Family::Nominal, cv.fold_nominal.as_slice()), |o| {
        (Family::Offsets, o)
    });
    scores.push(FamilyScore {
        family: Family::Geometry,
        cv_rms: Some(rms(geometry)),
        compared_with: Some(against.0),
        se_mm2: Some(paired_se(against.1, geometry, n)),
    });
    let family = match (eligible_offsets, geometry_beats_nominal) {
        (Some(o), true) if total(o) <= total(geometry) => Family::Offsets,
        (_, true) => Family::Geometry,
        (Some(_), false) => Family::Offsets,
        (None, false) => Family::Nominal,
    };
    (family, scores)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cv_with(nominal: Vec<f64>, scored: usize) -> CrossValidation {
        CrossValidation {
            fold_of: Vec::new(),
            folds: nominal.len(),
            taus: vec![f64::INFINITY],
            fold_fits: Vec::new(),
            fold_tests: Vec::new(),
            fold_ss: Vec::new(),
            folds_scored: nominal.len(),
            fold_nominal: nominal,
            scored,
        }
    }

    #[test]
    fn the_nominal_needs_the_margin_the_better_of_offsets_and_geometry_is_taken() {
        let cv = cv_with(vec![10.0, 11.0, 9.0, 10.5, 9.5], 50);
        // offsets clearly better than the nominal, the geometry no better than the offsets
        let offsets = [2.0, 2.2, 1.9, 2.1, 2.0];
        let geometry = [2.0, 2.3, 1.8, 2.1, 2.1];
        let (f, scores) = choose_geometric(&cv, Some(&offsets), &geometry, true);
        assert_eq!(f, Family::Offsets);
        assert_eq!(scores[2].compared_with, Some(Family::Offsets));
        // a geometry better than the offsets is taken, however uneven the folds
        let geometry = [0.5, 0.6, 0.4, 0.5, 0.55];
        assert_eq!(
            choose_geometric(&cv, Some(&offsets), &geometry, true).0,
            Family::Geometry
        );
        let uneven = [9.0, 0.2, 0.2, 0.2, 0.2];
        let geometry = [0.1, 0.1, 0.1, 0.1, 0.1];
        assert_eq!(
            choose_geometric(&cv, Some(&uneven), &geometry, true).0,
            Family::Geometry
        );
        // offsets the margin does not let replace the nominal are not taken for themselves
        assert_eq!(
            choose_geometric(&cv, Some(&offsets), &geometry, false).0,
            Family::Offsets
        );
        // offsets no better than the nominal: the geometry is compared with the nominal
        let flat = [10.0, 10.9, 9.1, 10.4, 9.6];
        let (f, scores) = choose_geometric(&cv, Some(&flat), &geometry, true);
        assert_eq!(f, Family::Geometry);
        assert_eq!(scores[2].compared_with, Some(Family::Nominal));
        // nothing beats the nominal
        assert_eq!(
            choose_geometric(&cv, Some(&flat), &geometry, false).0,
            Family::Nominal
        );
        // without the offsets as a candidate, today's rule
        assert_eq!(
            choose_geometric(&cv, None, &geometry, true).0,
            Family::Geometry
        );
    }
}
