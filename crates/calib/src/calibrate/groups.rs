//! Groups left out whole (issue 44). Some sessions have parts that may disagree with each
//! other: instrument frames, fixture placements, single-joint sweeps recorded one after another
//! (with a drift or a setup change between them). For such a session, a model replaces the
//! nominal only when its gain also holds on folds that leave out whole groups. Otherwise, scans
//! of one sweep predict each other, and a model can win on folds of scans while it loses on the
//! next sweep.
//!
//! The groups of joints.csv's `group` column are already what the scan folds keep whole
//! ([`super::CalibrateOptions::groups`]), so no second cross-validation is needed for them.

use serde::{Deserialize, Serialize};

use super::cv::{cross_validate_folds, fold_assignment_grouped, sweep_groups, CrossValidation};
use super::families::{self, Family};
use super::Problem;

/// Where the groups come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GroupKind {
    /// instrument frames (stations)
    Frames,
    /// fixture placements that the listed pairs join ([`crate::observation::Comparable`])
    Placements,
    /// single-joint sweeps ([`sweep_groups`])
    Sweeps,
}

impl GroupKind {
    /// The name identification.json and the report use.
    pub fn name(self) -> &'static str {
        match self {
            GroupKind::Frames => "frames",
            GroupKind::Placements => "placements",
            GroupKind::Sweeps => "sweeps",
        }
    }
}

/// One group's left-out pairs (both scans in the group) under the nominal and the family.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupScore {
    /// the group's first scan (index into the scans)
    pub first_scan: usize,
    /// its scans
    pub scans: usize,
    /// its left-out pairs scored
    pub pairs: usize,
    /// the nominal's distance RMS on them, mm
    pub nominal_rms: f64,
    /// the family's, fitted without the group, mm
    pub family_rms: f64,
}

/// The geometric family chosen on the scan folds, scored on folds that leave out whole groups.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupCheck {
    /// where the groups come from
    pub kind: GroupKind,
    /// the groups, and the scans in them
    pub groups: usize,
    /// see `groups`
    pub scans: usize,
    /// folds and left-out pairs scored
    pub folds: usize,
    /// see `folds`
    pub pairs: usize,
    /// the family checked: the one the scan folds chose (the nominal: nothing to check)
    pub family: Family,
    /// its cross-validated distance RMS on the scan folds (what chose it), mm
    pub family_scan_rms: f64,
    /// the nominal's cross-validated distance RMS on these folds, mm
    pub nominal_rms: f64,
    /// the family's at the chosen Tikhonov strength, mm
    pub family_rms: f64,
    /// the family does better than the nominal on these folds (or they scored nothing)
    pub holds: bool,
    /// each group whose pairs were scored: the groups on which the family does worse than the
    /// nominal are the ones that disagree with the rest
    pub per_group: Vec<GroupScore>,
}

/// The groups folds may leave out whole, if the session has any beyond joints.csv's: the frames
/// or the listed placements, else the single-joint sweeps. Each scan's group (`None`: none).
pub(super) fn session_groups(pb: &Problem) -> Option<(GroupKind, Vec<Option<usize>>)> {
    if pb.opts.groups.iter().any(Option::is_some) {
        return None;
    }
    if let Some(g) = pb.opts.comparable.groups(pb.scans) {
        let frames: std::collections::BTreeSet<usize> = pb.scans.iter().map(|s| s.frame).collect();
        let kind = if pb.opts.comparable.is_listed() && frames.len() == 1 {
            GroupKind::Placements
        } else {
            GroupKind::Frames
        };
        return Some((kind, g));
    }
    let thetas: Vec<Vec<f64>> = pb.scans.iter().map(|s| s.theta.clone()).collect();
    let sweeps = sweep_groups(&thetas);
    sweeps
        .iter()
        .any(Option::is_some)
        .then_some((GroupKind::Sweeps, sweeps))
}

/// The candidates `taus` cross-validated on folds that leave out the groups `of` whole.
pub(super) fn grouped_cv(
    pb: &Problem,
    s2: f64,
    of: &[Option<usize>],
    taus: Vec<f64>,
) -> CrossValidation {
    let thetas: Vec<Vec<f64>> = pb.scans.iter().map(|s| s.theta.clone()).collect();
    let fold_of = fold_assignment_grouped(&thetas, pb.opts.folds, pb.fold_pairs(), of);
    cross_validate_folds(pb, s2, fold_of, taus)
}

/// The geometric choice `family` (and its RMS on the scan folds) on the grouped
/// cross-validation `gcv` (its first candidate is the chosen Tikhonov strength), against the
/// nominal.
pub(super) fn check(
    pb: &Problem,
    (kind, of): (GroupKind, &[Option<usize>]),
    gcv: &CrossValidation,
    (family, family_scan_rms): (Family, f64),
) -> GroupCheck {
    let scans = pb.scans;
    let offsets = (family == Family::Offsets).then(|| families::offsets_cv(pb, gcv));
    // each scored pair's distance under the family's fold fit (the nominal's where none)
    let predicted = |f: usize, a: usize, b: usize| -> f64 {
        let nominal = || (pb.points[b] - pb.points[a]).norm();
        match (family, &offsets) {
            (Family::Offsets, Some(o)) => {
                o.predicted.get(&(f, a, b)).copied().unwrap_or_else(nominal)
            }
            (Family::Geometry | Family::GeometryCompliance, _) => match &gcv.fold_fits[f][0] {
                Some(r) => (r.marker_at(&scans[b].theta, scans[b].marker)
                    - r.marker_at(&scans[a].theta, scans[a].marker))
                .norm(),
                None => nominal(),
            },
            _ => nominal(),
        }
    };
    let n_groups = of.iter().flatten().max().map_or(0, |g| g + 1);
    let mut per: Vec<(usize, usize, f64, f64)> = vec![(0, 0, 0.0, 0.0); n_groups];
    let (mut nominal_ss, mut family_ss, mut pairs) = (0.0, 0.0, 0usize);
    for (f, test) in gcv.fold_tests.iter().enumerate() {
        if !gcv.fold_fits[f].iter().any(Option::is_some) {
            continue;
        }
        for &(a, b) in test {
            let measured = (scans[b].centre - scans[a].centre).norm();
            let en = (measured - (pb.points[b] - pb.points[a]).norm()).powi(2);
            let ef = (measured - predicted(f, a, b)).powi(2);
            nominal_ss += en;
            family_ss += ef;
            pairs += 1;
            if let (Some(ga), Some(gb)) = (of[a], of[b]) {
                if ga == gb {
                    per[ga].0 += 1;
                    per[ga].2 += en;
                    per[ga].3 += ef;
                }
            }
        }
    }
    let rms = |ss: f64, n: usize| (ss / n.max(1) as f64).sqrt();
    let per_group = (0..n_groups)
        .filter(|&g| per[g].0 > 0)
        .map(|g| GroupScore {
            first_scan: of.iter().position(|&x| x == Some(g)).unwrap_or(0),
            scans: of.iter().filter(|&&x| x == Some(g)).count(),
            pairs: per[g].0,
            nominal_rms: rms(per[g].2, per[g].0),
            family_rms: rms(per[g].3, per[g].0),
        })
        .collect();
    GroupCheck {
        kind,
        groups: n_groups,
        scans: of.iter().flatten().count(),
        folds: gcv.folds_scored,
        pairs,
        family,
        family_scan_rms,
        nominal_rms: rms(nominal_ss, pairs),
        family_rms: rms(family_ss, pairs),
        holds: family == Family::Nominal || pairs == 0 || family_ss < nominal_ss,
        per_group,
    }
}
