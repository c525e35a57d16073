//! markers.parquet and distances.parquet as Polars DataFrames (columns in SESSION_FORMAT.md,
//! extended in docs/outputs.md), serialised to bytes so that unchanged tables are not rewritten.
use anyhow::{Context as _, Result};
use polars::prelude::{Column, DataFrame, ParquetCompression, ParquetWriter};

use crate::distances::DistanceRow;
use crate::markers::MarkerRow;

/// markers.parquet: a row per marker row, the columns of SESSION_FORMAT.md and docs/outputs.md;
/// `set_of` and `fold_of` give a usable row's set and fold.
pub fn markers_frame(
    rows: &[MarkerRow],
    set_of: impl Fn(&str) -> Option<&'static str>,
    fold_of: impl Fn(&str) -> Option<i64>,
) -> Result<DataFrame> {
    let n = rows.len();
    let coord = |i: usize| {
        rows.iter()
            .map(|r| r.center.map(|c| c[i]))
            .collect::<Vec<_>>()
    };
    let sd = |i: usize| {
        rows.iter()
            .map(|r| r.covariance.map(|c| c[4 * i].max(0.0).sqrt()))
            .collect::<Vec<_>>()
    };
    let sigma: Vec<Option<f64>> = rows
        .iter()
        .map(|r| {
            r.covariance
                .map(|c| ((c[0] + c[4] + c[8]).max(0.0) / 3.0).sqrt())
        })
        .collect();
    // a column of one value per row
    macro_rules! col {
        ($name:expr, $value:expr) => {
            Column::new($name.into(), rows.iter().map($value).collect::<Vec<_>>())
        };
    }
    let columns = vec![
        col!("scan", |r| r.scan.as_str()),
        col!("file", |r| r.file.as_deref()),
        col!("status", |r| r.status.to_string()),
        col!("source", |r| r.source.as_str()),
        col!("frame", |r| r.frame.as_str()),
        col!("marker", |r| r.marker.as_str()),
        col!("set", |r| if r.ok() { set_of(&r.scan) } else { None }),
        col!("fold", |r| if r.ok() { fold_of(&r.scan) } else { None }),
        Column::new("x".into(), coord(0)),
        Column::new("y".into(), coord(1)),
        Column::new("z".into(), coord(2)),
        Column::new("sigma_x".into(), sd(0)),
        Column::new("sigma_y".into(), sd(1)),
        Column::new("sigma_z".into(), sd(2)),
        Column::new("sigma".into(), sigma),
        col!("rms", |r| r.rms),
        col!("inliers", |r| r.inliers),
        col!("points", |r| r.points),
        col!("dropped_non_finite", |r| r.dropped_non_finite),
        col!("free_radius", |r| r.free_radius),
        col!("cap_half_angle_deg", |r| r.cap_half_angle_deg),
        col!("noise", |r| r.noise),
        col!("free_radius_sigma", |r| r.free_radius_sigma),
        col!("radius_flag", |r| r.radius_flag),
        col!("spheres", |r| {
            (r.source == crate::markers::SOURCE_SCAN && r.file.is_some())
                .then(|| (r.alternatives.len() + usize::from(r.center.is_some())) as i64)
        }),
        col!("choice", |r| r.choice.as_deref()),
    ];
    DataFrame::new(n, columns).context("markers table")
}

/// `marker_names`: the robot's marker names by index (`tool` first).
pub fn distances_frame(rows: &[DistanceRow], marker_names: &[String]) -> Result<DataFrame> {
    let n = rows.len();
    let f = |g: fn(&DistanceRow) -> f64| rows.iter().map(g).collect::<Vec<f64>>();
    let columns = vec![
        Column::new(
            "scan_a".into(),
            rows.iter().map(|r| r.scan_a.as_str()).collect::<Vec<_>>(),
        ),
        Column::new(
            "scan_b".into(),
            rows.iter().map(|r| r.scan_b.as_str()).collect::<Vec<_>>(),
        ),
        Column::new(
            "frame".into(),
            rows.iter().map(|r| r.frame.as_str()).collect::<Vec<_>>(),
        ),
        Column::new(
            "marker".into(),
            rows.iter()
                .map(|r| marker_names[r.marker].as_str())
                .collect::<Vec<_>>(),
        ),
        Column::new("measured".into(), f(|r| r.measured)),
        Column::new("nominal".into(), f(|r| r.nominal)),
        Column::new("sigma".into(), f(|r| r.sigma)),
        Column::new("weight".into(), f(|r| 1.0 / (r.sigma * r.sigma))),
        Column::new(
            "mode".into(),
            rows.iter().map(|r| r.mode.as_str()).collect::<Vec<_>>(),
        ),
        Column::new(
            "set".into(),
            rows.iter().map(|r| r.set.name()).collect::<Vec<_>>(),
        ),
        Column::new("calibrated".into(), f(|r| r.calibrated)),
        Column::new("residual_before".into(), f(|r| r.measured - r.nominal)),
        Column::new("residual_after".into(), f(|r| r.measured - r.calibrated)),
        Column::new(
            "cv_residual".into(),
            rows.iter().map(|r| r.cv_residual).collect::<Vec<_>>(),
        ),
    ];
    DataFrame::new(n, columns).context("distances table")
}

/// Parquet bytes of a frame; the same frame always gives the same bytes (no timestamps in the
/// file, single-threaded encoding).
pub fn parquet_bytes(df: &mut DataFrame) -> Result<Vec<u8>> {
    let mut buf = Vec::new();
    ParquetWriter::new(&mut buf)
        .with_compression(ParquetCompression::Zstd(None))
        .set_parallel(false)
        .finish(df)
        .context("parquet encoding")?;
    Ok(buf)
}
