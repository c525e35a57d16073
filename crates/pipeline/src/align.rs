//! `pipeline align SOURCE TARGET`: ICP of one point cloud onto another.
use std::path::Path;

use anyhow::{bail, Context, Result};
use nalgebra::{Isometry3, Matrix4, Rotation3, Translation3, UnitQuaternion};
use registration::{IcpMethod, IcpOptions, LengthUnit};
use serde_json::json;

/// Reads a 4×4 row-major matrix (16 numbers, any white space or commas) mapping source to target.
pub fn read_matrix(path: &Path) -> Result<Isometry3<f64>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read the initial transform", path.display()))?;
    let values: Vec<f64> = text
        .split(|c: char| c.is_whitespace() || c == ',' || c == '[' || c == ']')
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<f64>()
                .with_context(|| format!("{}: \"{s}\" is not a number", path.display()))
        })
        .collect::<Result<_>>()?;
    if let Some(v) = values.iter().find(|v| !v.is_finite()) {
        bail!("{}: {v} is not a finite number", path.display());
    }
    if values.len() != 16 {
        bail!(
            "{}: {} numbers, expected 16 (a 4×4 row-major matrix)",
            path.display(),
            values.len()
        );
    }
    let m = Matrix4::from_row_slice(&values);
    let r = m.fixed_view::<3, 3>(0, 0).into_owned();
    if (r.transpose() * r - nalgebra::Matrix3::identity()).norm() > 1e-6
        || (m.row(3) - nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0)).norm() > 1e-9
    {
        bail!(
            "{}: not a rigid transform (rotation part not orthonormal, or last row not 0 0 0 1)",
            path.display()
        );
    }
    // the nearest rotation: a matrix printed with few digits is orthonormal only to ~1e-7
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
    Ok(Isometry3::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        rot,
    ))
}

pub struct AlignArgs<'a> {
    pub source: &'a Path,
    pub target: &'a Path,
    pub init: Option<&'a Path>,
    pub max_distances: Vec<f64>,
    pub point_to_point: bool,
    pub max_iterations: usize,
    pub json: bool,
    /// the files' length unit; everything printed is in it too
    pub unit: LengthUnit,
}

/// `pipeline align`: the transform and the fit's figures written to `out`.
pub fn align(args: &AlignArgs, out: &mut dyn std::io::Write) -> Result<()> {
    // mm inside, the files' unit at the edges
    let to_mm = args.unit.to_mm();
    let read = |p: &Path| registration::read_ply(p, args.unit).map_err(|e| anyhow::anyhow!("{e}"));
    let source = read(args.source)?.cloud.points;
    let target = read(args.target)?.cloud.points;
    let mut init = match args.init {
        Some(p) => read_matrix(p)?,
        None => Isometry3::identity(),
    };
    init.translation.vector *= to_mm;
    let mut opts = IcpOptions::default();
    if !args.max_distances.is_empty() {
        if args
            .max_distances
            .iter()
            .any(|d| !(d.is_finite() && *d > 0.0))
        {
            bail!("--max-distance: every distance must be positive");
        }
        opts.max_distances = args.max_distances.iter().map(|d| d * to_mm).collect();
    }
    opts.method = if args.point_to_point {
        IcpMethod::PointToPoint
    } else {
        IcpMethod::PointToPlane
    };
    opts.max_iterations = args.max_iterations;
    let mut result =
        registration::icp(&source, &target, &init, &opts).map_err(|e| anyhow::anyhow!("{e}"))?;
    result.target_from_source.translation.vector /= to_mm;
    result.rmse /= to_mm;
    let m = result.target_from_source.to_homogeneous();
    let rows: Vec<[f64; 4]> = (0..4)
        .map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)], m[(r, 3)]])
        .collect();
    if args.json {
        writeln!(
            out,
            "{}",
            json!({"transform": rows, "rmse": result.rmse, "fitness": result.fitness, "iterations": result.iterations})
        )?;
    } else {
        for r in &rows {
            writeln!(out, "{:.9} {:.9} {:.9} {:.9}", r[0], r[1], r[2], r[3])?;
        }
        writeln!(
            out,
            "rmse {:.6}\nfitness {:.6}\niterations {}",
            result.rmse, result.fitness, result.iterations
        )?;
    }
    Ok(())
}
