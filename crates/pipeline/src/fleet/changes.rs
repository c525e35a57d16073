//! changes.parquet: `pipeline compare` between each robot's consecutive calibrated sessions
//! (by date, then path; undated sessions are not on the time axis).
use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};

use super::{Listing, SessionRow};
use crate::compare::{compare, print, CompareArgs};

/// One comparison of two consecutive sessions of a robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChangeRow {
    pub robot_id: String,
    pub session_a: String,
    pub date_a: String,
    pub session_b: String,
    pub date_b: String,
    /// `compared`, or `not compared` (`message` says why)
    pub status: String,
    pub message: Option<String>,
    pub changed: Option<bool>,
    pub p_value: Option<f64>,
    pub sigma: Option<f64>,
    pub chi2: Option<f64>,
    pub dof: Option<usize>,
    /// the joints that alone explain the change, else the significant ones (comma-separated)
    pub joints: Option<String>,
    /// `pipeline compare`'s text after its first line (the verdict and the joints)
    pub text: Option<String>,
}

/// Each robot's calibrated, dated sessions in time order: (robot_id, [(date, row)]).
pub(super) fn by_robot(rows: &[SessionRow]) -> BTreeMap<String, Vec<(String, &SessionRow)>> {
    let mut robots: BTreeMap<String, Vec<(String, &SessionRow)>> = BTreeMap::new();
    for r in rows
        .iter()
        .filter(|r| r.status.calibrated() && r.out.is_some())
    {
        if let (Some(id), Some(date)) = (&r.robot_id, &r.date) {
            robots
                .entry(id.clone())
                .or_default()
                .push((date.clone(), r));
        }
    }
    for sessions in robots.values_mut() {
        sessions.sort_by(|(da, a), (db, b)| {
            da.cmp(db)
                .then_with(|| crate::scan_id::cmp(&a.session, &b.session))
        });
    }
    robots
}

pub(super) fn between_consecutive(
    listing: &Listing,
    rows: &[SessionRow],
) -> Result<Vec<ChangeRow>> {
    let mut out = Vec::new();
    for (robot_id, sessions) in by_robot(rows) {
        for w in sessions.windows(2) {
            let ((date_a, a), (date_b, b)) = (&w[0], &w[1]);
            let (Some(oa), Some(ob)) = (&a.out, &b.out) else {
                continue;
            };
            let args = CompareArgs {
                out_a: listing.out.join(oa),
                out_b: listing.out.join(ob),
                json: false,
                alpha: 0.05,
                marker: false,
            };
            let mut row = ChangeRow {
                robot_id: robot_id.clone(),
                session_a: a.session.clone(),
                date_a: date_a.clone(),
                session_b: b.session.clone(),
                date_b: date_b.clone(),
                status: "compared".into(),
                message: None,
                changed: None,
                p_value: None,
                sigma: None,
                chi2: None,
                dof: None,
                joints: None,
                text: None,
            };
            match compare(&args) {
                Ok(c) => {
                    let mut text = Vec::new();
                    print(&c, false, &mut text)?;
                    let text = String::from_utf8_lossy(&text);
                    row.text = Some(text.lines().skip(1).collect::<Vec<_>>().join("\n"));
                    let alone: Vec<&str> = c
                        .joints
                        .iter()
                        .filter(|j| j.share.explains)
                        .map(|j| j.joint.as_str())
                        .collect();
                    let named = if alone.is_empty() {
                        c.joints
                            .iter()
                            .filter(|j| j.share.significant)
                            .map(|j| j.joint.as_str())
                            .collect()
                    } else {
                        alone
                    };
                    row.joints = (c.changed && !named.is_empty()).then(|| named.join(", "));
                    row.changed = Some(c.changed);
                    row.p_value = Some(c.p_value);
                    row.sigma = Some(c.sigma);
                    row.chi2 = Some(c.chi2);
                    row.dof = Some(c.dof);
                }
                Err(e) => {
                    row.status = "not compared".into();
                    row.message = Some(super::one_line(&e, [&listing.root, &listing.out]));
                }
            }
            out.push(row);
        }
    }
    Ok(out)
}
