//! The fleet's Parquet tables: sessions.parquet, changes.parquet and each session's partition
//! of `parameters/` (docs/session-format.md, "Fleet tables"). The partition columns (`robot_id`,
//! `date`) are in the folder names only, as Hive writes them.
use anyhow::{Context as _, Result};
use polars::prelude::{Column, DataFrame, DataType};

use super::{ChangeRow, SessionRow};
use crate::identification::Identification;
use crate::tables::parquet_bytes;

/// A `date` column (Parquet DATE) from `YYYY-MM-DD` strings.
fn date_column(name: &str, dates: impl Iterator<Item = Option<String>>) -> Result<Column> {
    let days: Vec<Option<i32>> = dates
        .map(|d| {
            d.and_then(|d| crate::civil::days_of(&d))
                .and_then(|x| i32::try_from(x).ok())
        })
        .collect();
    Column::new(name.into(), days)
        .cast(&DataType::Date)
        .context("a date column")
}

fn u32s(v: impl Iterator<Item = Option<u32>>) -> Vec<Option<i64>> {
    v.map(|x| x.map(i64::from)).collect()
}

pub(super) fn sessions_bytes(rows: &[SessionRow]) -> Result<Vec<u8>> {
    macro_rules! col {
        ($name:expr, $value:expr) => {
            Column::new($name.into(), rows.iter().map($value).collect::<Vec<_>>())
        };
    }
    let columns = vec![
        col!("session", |r| r.session.as_str()),
        col!("robot_id", |r| r.robot_id.as_deref()),
        date_column("date", rows.iter().map(|r| r.date.clone()))?,
        col!("status", |r| r.status.as_str()),
        col!("message", |r| r.message.as_deref()),
        col!("nominal_rms", |r| r.nominal_rms),
        col!("calibrated_rms", |r| r.calibrated_rms),
        col!("predicted_rms", |r| r.predicted_rms),
        Column::new("folds".into(), u32s(rows.iter().map(|r| r.folds))),
        col!("improved", |r| r.improved),
        col!("accuracy_status", |r| r.accuracy_status.as_deref()),
        col!("family", |r| r.family.as_deref()),
        Column::new("scans".into(), u32s(rows.iter().map(|r| r.scans))),
        Column::new("scans_used".into(), u32s(rows.iter().map(|r| r.scans_used))),
        Column::new("rank".into(), u32s(rows.iter().map(|r| r.rank))),
        Column::new("parameters".into(), u32s(rows.iter().map(|r| r.parameters))),
        col!("out", |r| r.out.as_deref()),
        col!("parameters_file", |r| r.parameters_file.as_deref()),
    ];
    let mut df = DataFrame::new(rows.len(), columns).context("sessions table")?;
    parquet_bytes(&mut df)
}

pub(super) fn changes_bytes(rows: &[ChangeRow]) -> Result<Vec<u8>> {
    macro_rules! col {
        ($name:expr, $value:expr) => {
            Column::new($name.into(), rows.iter().map($value).collect::<Vec<_>>())
        };
    }
    let columns = vec![
        col!("robot_id", |r| r.robot_id.as_str()),
        col!("session_a", |r| r.session_a.as_str()),
        date_column("date_a", rows.iter().map(|r| Some(r.date_a.clone())))?,
        col!("session_b", |r| r.session_b.as_str()),
        date_column("date_b", rows.iter().map(|r| Some(r.date_b.clone())))?,
        col!("status", |r| r.status.as_str()),
        col!("message", |r| r.message.as_deref()),
        col!("changed", |r| r.changed),
        col!("p_value", |r| r.p_value),
        col!("sigma", |r| r.sigma),
        col!("chi2", |r| r.chi2),
        Column::new(
            "dof".into(),
            rows.iter()
                .map(|r| r.dof.and_then(|d| i64::try_from(d).ok()))
                .collect::<Vec<_>>(),
        ),
        col!("joints", |r| r.joints.as_deref()),
        col!("text", |r| r.text.as_deref()),
    ];
    let mut df = DataFrame::new(rows.len(), columns).context("changes table")?;
    parquet_bytes(&mut df)
}

/// One row of a session's parameters partition.
struct ParamRow {
    kind: &'static str,
    name: String,
    joint: Option<String>,
    value: f64,
    std: Option<f64>,
    unit: String,
    identifiable: Option<bool>,
    singular_value: Option<f64>,
    terms: Option<String>,
}

/// The rows of a session: each parameter of `parameter_list` (its deviation from the nominal
/// and σ), each identifiable combination (scaled coordinates, mm), and each loaded joint's
/// compliance when the session has any.
fn param_rows(ident: &Identification) -> Vec<ParamRow> {
    let joint_name =
        |j: Option<usize>| j.and_then(|j| ident.joint_changes.get(j).map(|c| c.name.clone()));
    let mut rows: Vec<ParamRow> = ident
        .parameter_list
        .iter()
        .map(|p| ParamRow {
            kind: "parameter",
            name: p.name.clone(),
            joint: joint_name(p.joint),
            value: p.value,
            std: p.std,
            unit: if p.name.contains("rotation") {
                "rad"
            } else {
                "mm"
            }
            .into(),
            identifiable: p.identifiable,
            singular_value: None,
            terms: None,
        })
        .collect();
    rows.extend(ident.combinations.iter().enumerate().map(|(k, c)| {
        ParamRow {
            kind: "combination",
            name: format!("c{}", k + 1),
            joint: None,
            value: c.value,
            std: Some(c.std),
            unit: "mm".into(),
            identifiable: Some(true),
            singular_value: Some(c.singular_value),
            terms: Some(
                c.terms
                    .iter()
                    .map(|(n, w)| format!("{w:+.3}·{n}"))
                    .collect::<Vec<_>>()
                    .join(" "),
            ),
        }
    }));
    if let Some(c) = &ident.compliance {
        rows.extend(c.joints.iter().map(|j| ParamRow {
            kind: "compliance",
            name: format!("{} compliance", j.joint),
            joint: Some(j.joint.clone()),
            value: j.compliance,
            std: Some(j.std),
            unit: j.unit.clone(),
            identifiable: None,
            singular_value: None,
            terms: None,
        }));
    }
    rows
}

pub(super) fn parameters_bytes(session: &str, ident: &Identification) -> Result<Vec<u8>> {
    let rows = param_rows(ident);
    macro_rules! col {
        ($name:expr, $value:expr) => {
            Column::new($name.into(), rows.iter().map($value).collect::<Vec<_>>())
        };
    }
    let columns = vec![
        col!("session", |_| session),
        col!("kind", |r| r.kind),
        col!("name", |r| r.name.as_str()),
        col!("joint", |r| r.joint.as_deref()),
        col!("value", |r| r.value),
        col!("std", |r| r.std),
        col!("unit", |r| r.unit.as_str()),
        col!("identifiable", |r| r.identifiable),
        col!("singular_value", |r| r.singular_value),
        col!("terms", |r| r.terms.as_deref()),
    ];
    let mut df = DataFrame::new(rows.len(), columns).context("parameters table")?;
    parquet_bytes(&mut df)
}
