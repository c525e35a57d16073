//! The one seam every scan file format goes through: [`ScanFormat`] from a file's extension,
//! [`read_scan_bytes`] to points in mm, with what the file itself knows of the scanner (its
//! origin) and how many scans it holds. The session's scan listing and the marker stage use
//! only this; a new format is a variant here and a reader of its own module.
use std::fmt;
use std::path::Path;

use nalgebra::Point3;

use crate::formats::e57_file::read_e57;
use crate::formats::las_file::read_las;
use crate::formats::pcd::read_pcd;
use crate::formats::pts::read_pts;
use crate::formats::ptx::read_ptx;
use crate::formats::FormatError;
use crate::ply::{read_ply_bytes, LengthUnit, PlyError, PointCloud};
use crate::xyz::{read_xyz_str, XyzError};

/// A scan file's format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ScanFormat {
    /// PLY, ascii or binary (`.ply`).
    Ply,
    /// Plain text `x y z [...]` a line (`.xyz`, `.txt`).
    Xyz,
    /// PCL's PCD, ascii, binary or binary_compressed (`.pcd`).
    Pcd,
    /// Leica PTS: a point count, then `x y z [...]` lines (`.pts`).
    Pts,
    /// Leica PTX: an organised scan with its pose (`.ptx`).
    Ptx,
    /// ASTM E2807 (`.e57`): metres, its pose applied.
    E57,
    /// ASPRS LAS or LAZ (`.las`, `.laz`): its scale, offset and CRS unit.
    Las,
}

impl ScanFormat {
    /// Every format, in the order the documentation lists them.
    pub const ALL: [ScanFormat; 7] = [
        ScanFormat::Ply,
        ScanFormat::E57,
        ScanFormat::Las,
        ScanFormat::Pcd,
        ScanFormat::Pts,
        ScanFormat::Ptx,
        ScanFormat::Xyz,
    ];

    /// The file extensions of the format (lower case, without the dot).
    pub fn extensions(self) -> &'static [&'static str] {
        match self {
            ScanFormat::Ply => &["ply"],
            ScanFormat::Xyz => &["xyz", "txt"],
            ScanFormat::Pcd => &["pcd"],
            ScanFormat::Pts => &["pts"],
            ScanFormat::Ptx => &["ptx"],
            ScanFormat::E57 => &["e57"],
            ScanFormat::Las => &["las", "laz"],
        }
    }

    /// The format of a file by its extension, matched without regard to case; `None` for a
    /// file that is not a scan.
    pub fn from_path(path: &Path) -> Option<ScanFormat> {
        let ext = path.extension()?.to_str()?;
        ScanFormat::ALL
            .into_iter()
            .find(|f| f.extensions().iter().any(|e| e.eq_ignore_ascii_case(ext)))
    }

    /// The format's name in messages (`PLY`, `xyz`).
    pub fn name(self) -> &'static str {
        match self {
            ScanFormat::Ply => "PLY",
            ScanFormat::Xyz => "xyz",
            ScanFormat::Pcd => "PCD",
            ScanFormat::Pts => "PTS",
            ScanFormat::Ptx => "PTX",
            ScanFormat::E57 => "E57",
            ScanFormat::Las => "LAS",
        }
    }
}

impl fmt::Display for ScanFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What a scan reader gives, whatever the format.
#[derive(Clone, Debug)]
pub struct Scan {
    /// The valid points, mm (normals when the file has them).
    pub cloud: PointCloud,
    /// Points dropped as invalid (a non-finite coordinate; a format's invalid flag).
    pub dropped_invalid: usize,
    /// The scanner's origin in the points' frame, mm, when the file records it; `None` means
    /// the session's `[scanner] origin`.
    pub origin: Option<Point3<f64>>,
}

/// Why a scan file cannot be read; its Display is the format reader's message.
#[derive(Debug, thiserror::Error)]
pub enum ScanError {
    /// A PLY reading error.
    #[error("{0}")]
    Ply(#[from] PlyError),
    /// An xyz reading error.
    #[error("{0}")]
    Xyz(#[from] XyzError),
    /// A PCD, PTS, PTX, E57 or LAS reading error (it says where in the file). A file of
    /// several scans is one: a session takes one scan a file.
    #[error("{0}")]
    Format(#[from] FormatError),
    /// A text format whose bytes are not UTF-8.
    #[error("not a text file: byte {offset} is not UTF-8")]
    NotText {
        /// where the first bad byte is
        offset: usize,
    },
}

/// Reads a scan file's bytes in `format`, lengths in `unit` (E57 and LAS carry their own
/// units and use those), into mm.
pub fn read_scan_bytes(
    format: ScanFormat,
    bytes: &[u8],
    unit: LengthUnit,
) -> Result<Scan, ScanError> {
    match format {
        ScanFormat::Ply => {
            let read = read_ply_bytes(bytes, unit)?;
            Ok(Scan {
                cloud: read.cloud,
                dropped_invalid: read.dropped_non_finite,
                origin: None,
            })
        }
        ScanFormat::Xyz => {
            let text = std::str::from_utf8(bytes).map_err(|e| ScanError::NotText {
                offset: e.valid_up_to(),
            })?;
            let read = read_xyz_str(text, unit)?;
            Ok(Scan {
                cloud: read.cloud,
                dropped_invalid: read.dropped_non_finite,
                origin: None,
            })
        }
        ScanFormat::Pcd => Ok(read_pcd(bytes, unit.to_mm())?),
        ScanFormat::Pts => Ok(read_pts(bytes, unit.to_mm())?),
        ScanFormat::Ptx => Ok(read_ptx(bytes, unit.to_mm())?),
        ScanFormat::E57 => Ok(read_e57(bytes)?),
        ScanFormat::Las => Ok(read_las(bytes)?),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_by_extension_in_any_case() {
        assert_eq!(
            ScanFormat::from_path(Path::new("a/0001.PLY")),
            Some(ScanFormat::Ply)
        );
        assert_eq!(
            ScanFormat::from_path(Path::new("0001.Txt")),
            Some(ScanFormat::Xyz)
        );
        assert_eq!(
            ScanFormat::from_path(Path::new("0001.xyz")),
            Some(ScanFormat::Xyz)
        );
        assert_eq!(ScanFormat::from_path(Path::new("0001.stl")), None);
        assert_eq!(ScanFormat::from_path(Path::new("0001")), None);
    }

    /// The same points as PLY and as xyz read the same, in mm, through the one seam.
    #[test]
    fn ply_and_xyz_twins_read_alike() {
        let points = [[0.001, -0.002, 0.5], [1.0, 2.0, 3.0], [0.25, 0.125, -7.0]];
        let mut ply = format!(
            "ply\nformat ascii 1.0\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\nend_header\n",
            points.len() + 1
        );
        let mut xyz = String::from("# x y z\n");
        for p in &points {
            ply += &format!("{} {} {}\n", p[0], p[1], p[2]);
            xyz += &format!("{},{},{}\n", p[0], p[1], p[2]);
        }
        ply += "nan 0 0\n";
        xyz += "0 inf 0\n";
        let a = read_scan_bytes(ScanFormat::Ply, ply.as_bytes(), LengthUnit::Metre).unwrap();
        let b = read_scan_bytes(ScanFormat::Xyz, xyz.as_bytes(), LengthUnit::Metre).unwrap();
        assert_eq!(a.cloud.points, b.cloud.points);
        assert_eq!(a.cloud.points[0], Point3::new(1.0, -2.0, 500.0));
        assert_eq!((a.dropped_invalid, b.dropped_invalid), (1, 1));
        assert_eq!(a.origin, None);
        let bad = read_scan_bytes(ScanFormat::Xyz, b"1 2 3\n\xff\xfe", LengthUnit::Metre);
        assert_eq!(
            bad.unwrap_err().to_string(),
            "not a text file: byte 6 is not UTF-8"
        );
        let bad = read_scan_bytes(ScanFormat::Xyz, b"1 2 3\n4 5\n", LengthUnit::Metre);
        assert_eq!(
            bad.unwrap_err().to_string(),
            "line 2: 2 fields, expected x y z"
        );
    }
}
