//! Plain-text point files, one point per line `x y z` (whitespace or comma separated, extra
//! columns ignored, `#` comment lines and blank lines skipped), as written by many LiDAR tools.
//! Coordinates are converted to mm; non-finite points are dropped and counted.

use std::path::{Path, PathBuf};

use nalgebra::Point3;

use crate::ply::{LengthUnit, PointCloud};

/// Error of [`read_xyz`] / [`read_xyz_str`].
#[derive(Debug, thiserror::Error)]
pub enum XyzError {
    #[error("{path}: {source}")]
    /// the file could not be read
    Io {
        /// the file
        path: PathBuf,
        #[source]
        /// what the system said
        source: std::io::Error,
    },
    #[error("line {line}: {reason}")]
    /// a line is not three numbers
    Parse {
        /// 1-based
        line: usize,
        /// what is wrong with it
        reason: String,
    },
}

/// What [`read_xyz`] read.
#[derive(Clone, Debug)]
pub struct XyzRead {
    /// The finite points read.
    pub cloud: PointCloud,
    /// Lines with a non-finite coordinate (not in `cloud`).
    pub dropped_non_finite: usize,
}

/// Reads an `x y z` text file in `unit`, returning points in mm.
pub fn read_xyz(path: &Path, unit: LengthUnit) -> Result<XyzRead, XyzError> {
    let text = std::fs::read_to_string(path).map_err(|source| XyzError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    read_xyz_str(&text, unit)
}

/// As [`read_xyz`], from the text itself.
pub fn read_xyz_str(text: &str, unit: LengthUnit) -> Result<XyzRead, XyzError> {
    let s = unit.to_mm();
    let mut points = Vec::with_capacity(text.len() / 30);
    let mut dropped = 0usize;
    for (i, line) in text.lines().enumerate() {
        let t = line.trim();
        if t.is_empty() || t.starts_with('#') {
            continue;
        }
        let mut it = t
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|f| !f.is_empty());
        let mut v = [0.0f64; 3];
        for (k, slot) in v.iter_mut().enumerate() {
            let f = it.next().ok_or_else(|| XyzError::Parse {
                line: i + 1,
                reason: format!("{} fields, expected x y z", k),
            })?;
            *slot = f.parse::<f64>().map_err(|_| XyzError::Parse {
                line: i + 1,
                reason: format!("{f:?} is not a number"),
            })?;
        }
        if v.iter().all(|x| x.is_finite()) {
            points.push(Point3::new(v[0] * s, v[1] * s, v[2] * s));
        } else {
            dropped += 1;
        }
    }
    Ok(XyzRead {
        cloud: PointCloud {
            points,
            normals: None,
        },
        dropped_non_finite: dropped,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metres_to_mm_comments_commas_and_bad_lines() {
        let r = read_xyz_str(
            "# header\n0.001 2 -3\n\n1,2,3,99\nnan 0 0\n",
            LengthUnit::Metre,
        )
        .unwrap();
        assert_eq!(
            r.cloud.points,
            vec![
                Point3::new(1.0, 2000.0, -3000.0),
                Point3::new(1000.0, 2000.0, 3000.0)
            ]
        );
        assert_eq!(r.dropped_non_finite, 1);
        let e = read_xyz_str("1 2 3\n1 2\n", LengthUnit::Millimetre).unwrap_err();
        assert_eq!(e.to_string(), "line 2: 2 fields, expected x y z");
        let e = read_xyz_str("1 x 3\n", LengthUnit::Millimetre).unwrap_err();
        assert_eq!(e.to_string(), "line 1: \"x\" is not a number");
    }
}
