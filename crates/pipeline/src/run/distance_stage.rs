//! Stage 2: the usable scans (the from-first anchor first), the validation split, the pairs,
//! and the calibration's view of them (pair indices, folds).

use std::collections::{BTreeMap, BTreeSet};

use anyhow::{bail, Result};
use nalgebra::{Matrix3, Vector3};

use crate::distances::{self, DistanceRow, Pairing, Set, UsableScan};
use crate::markers::MarkerRow;
use crate::session::Session;

/// Stage 2's result.
pub(super) struct DistanceStage {
    /// the scans with a usable marker row (the from-first anchor first)
    pub(super) usable: Vec<UsableScan>,
    /// the from-first anchor, if the pairing has one
    pub(super) anchor: Option<String>,
    /// the scans held out of the calibration
    pub(super) validation: BTreeSet<String>,
    pub(super) pairing: Pairing,
    /// every pair, training and validation
    pub(super) pairs: Vec<DistanceRow>,
    /// what the explicit pairs could not use
    pub(super) notes: distances::PairNotes,
    /// training pairs
    pub(super) n_train: usize,
}

/// Stage 2: the usable scans, the validation split (by scan id; a scan with several markers is
/// one scan, the anchor never held out) and the pairs within each frame.
pub(super) fn distance_stage(
    session: &Session,
    rows: &[MarkerRow],
    theta_of: &BTreeMap<String, Vec<f64>>,
) -> Result<DistanceStage> {
    let (usable, anchor) = usable_scans(session, rows, theta_of)?;
    let mut ids: Vec<String> = usable
        .iter()
        .map(|s| s.scan.clone())
        .filter(|s| Some(s) != anchor.as_ref())
        .collect();
    ids.sort();
    ids.dedup();
    let validation = distances::validation_set(&ids, session.config.measurement.validation);
    let m = &session.config.measurement;
    let pairing = Pairing::from_config(&m.pairs, m.partners, &session.dir)?;
    let (pairs, notes) = distances::build(&usable, &validation, &pairing, &session.robot);
    let n_train = pairs.iter().filter(|p| p.set == Set::Train).count();
    Ok(DistanceStage {
        usable,
        anchor,
        validation,
        pairing,
        pairs,
        notes,
        n_train,
    })
}

/// The training pairs as indices into the calibration's scans.
pub(super) fn fit_pairs_of(
    cal_scans: &[&UsableScan],
    pairs: &[DistanceRow],
) -> Vec<(usize, usize)> {
    let index_of: BTreeMap<(&str, usize), usize> = cal_scans
        .iter()
        .enumerate()
        .map(|(i, s)| ((s.scan.as_str(), s.marker), i))
        .collect();
    pairs
        .iter()
        .filter(|p| p.set == Set::Train)
        .map(|p| {
            (
                index_of[&(p.scan_a.as_str(), p.marker)],
                index_of[&(p.scan_b.as_str(), p.marker)],
            )
        })
        .collect()
}

/// The cross-validation fold of each scan the calibration sees (calib's own assignment), for
/// markers.parquet; scans never left out have none.
pub(super) fn folds_of<'a>(
    cal_scans: &[&'a UsableScan],
    folds: usize,
    fit_pairs: &[(usize, usize)],
    groups: &[Option<usize>],
) -> BTreeMap<&'a str, i64> {
    let thetas: Vec<Vec<f64>> = cal_scans.iter().map(|s| s.theta.clone()).collect();
    calib::calibrate::fold_assignment_grouped(&thetas, folds, fit_pairs, groups)
        .into_iter()
        .zip(cal_scans)
        .filter_map(|(f, s)| f.map(|f| (s.scan.as_str(), f as i64)))
        .collect()
}

/// Each calibration scan's joints.csv `group`, numbered in the order the groups first appear
/// (`None`: no group); empty when joints.csv has none. What the cross-validation keeps whole
/// ([`calib::CalibrateOptions::groups`]).
pub(super) fn scan_groups(session: &Session, cal_scans: &[&UsableScan]) -> Vec<Option<usize>> {
    let mut number: BTreeMap<&str, usize> = BTreeMap::new();
    let groups: Vec<Option<usize>> = cal_scans
        .iter()
        .map(|s| {
            let g = session.joints.get(&s.scan)?.first()?.group.as_deref()?;
            let next = number.len();
            Some(*number.entry(g).or_insert(next))
        })
        .collect();
    if number.is_empty() {
        Vec::new()
    } else {
        groups
    }
}

/// The anchor of `pairs = "from-first"`: `[measurement] anchor`, else the first scan id of the
/// session (natural order) whatever its status. An anchor that is not usable is an error that
/// names it: silently pairing everything with another scan would change every distance.
pub(super) fn from_first_anchor(session: &Session, rows: &[MarkerRow]) -> Result<Option<String>> {
    let m = &session.config.measurement;
    let session_toml = session.dir.join("session.toml");
    if m.pairs != "from-first" {
        if let Some(a) = &m.anchor {
            bail!(
                "{}: measurement.anchor: \"{a}\" is only for pairs = \"from-first\" (pairs is \"{}\")",
                session_toml.display(),
                m.pairs
            );
        }
        return Ok(None);
    }
    let (anchor, named) = match &m.anchor {
        Some(a) => (a.clone(), true),
        None => match rows.first() {
            Some(r) => (r.scan.clone(), false),
            None => return Ok(None),
        },
    };
    let Some(row) = rows.iter().find(|r| r.scan == anchor) else {
        bail!(
            "{}: measurement.anchor: \"{anchor}\" is not a scan of the session (no {anchor}.ply in the scans folder and no joints.csv row)",
            session_toml.display()
        );
    };
    if !row.ok() {
        bail!(
            "{}: pairs = \"from-first\": the anchor scan {anchor}{} cannot be used ({}); name another anchor with `anchor = \"<scan id>\"` in [measurement]",
            session_toml.display(),
            if named { " (measurement.anchor)" } else { ", the first scan," },
            row.status
        );
    }
    Ok(Some(anchor))
}

/// Stage 2's scans: the usable marker rows with their joint values, the `from-first` anchor
/// (named, never held out, never silently another scan) first.
pub(super) fn usable_scans(
    session: &Session,
    rows: &[MarkerRow],
    theta_of: &BTreeMap<String, Vec<f64>>,
) -> Result<(Vec<UsableScan>, Option<String>)> {
    let mut usable: Vec<UsableScan> = rows
        .iter()
        .filter(|r| r.ok())
        .map(|r| {
            let c = r.center.expect("ok row has a centre");
            let cov = r.covariance.unwrap_or([0.0; 9]);
            UsableScan {
                scan: r.scan.clone(),
                frame: r.frame.clone(),
                marker: session
                    .robot
                    .marker_index(&r.marker)
                    .expect("usable rows name a marker"),
                center: Vector3::from(c),
                covariance: Matrix3::from_row_slice(&cov),
                theta: theta_of[&r.scan].clone(),
            }
        })
        .collect();
    // from-first: the anchor is named, never held out, and never silently another scan
    let anchor = from_first_anchor(session, rows)?;
    if let Some(a) = &anchor {
        // (every marker of the anchor scan: it anchors each marker's pairs)
        let (mut front, rest): (Vec<UsableScan>, Vec<UsableScan>) =
            usable.into_iter().partition(|s| &s.scan == a);
        front.extend(rest);
        usable = front;
    }
    Ok((usable, anchor))
}
