//! The scan formats other than PLY and xyz that scanner software and ROS tools write: PCD (PCL),
//! PTS and PTX (Leica), E57 (ASTM E2807) and LAS/LAZ (ASPRS). Each reader gives a [`Scan`]
//! through [`crate::read_scan_bytes`]; every error says where in the file (the line, the header
//! field, the record) in a [`FormatError`].
use std::cell::Cell;
use std::panic::{catch_unwind, AssertUnwindSafe};

use nalgebra::Point3;

use crate::ply::PointCloud;
use crate::scan::Scan;

pub(crate) mod e57_file;
mod e57_packets;
pub(crate) mod las_file;
pub(crate) mod pcd;
pub(crate) mod pts;
pub(crate) mod ptx;

/// Why a PCD, PTS, PTX, E57 or LAS file cannot be read: where, and what is wrong there.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{at}: {reason}")]
pub struct FormatError {
    /// where in the file: `line 12`, `header field SIZE`, `point 1041`, `the E57 XML section`
    pub at: String,
    /// what is wrong there
    pub reason: String,
}

impl FormatError {
    pub(crate) fn new(at: impl Into<String>, reason: impl Into<String>) -> FormatError {
        FormatError {
            at: at.into(),
            reason: reason.into(),
        }
    }

    pub(crate) fn line(line: usize, reason: impl Into<String>) -> FormatError {
        FormatError::new(format!("line {line}"), reason)
    }
}

thread_local! {
    static IN_FOREIGN_DECODER: Cell<bool> = const { Cell::new(false) };
}

/// Whether this thread is inside a third-party decoder (E57, LAZ) that [`read_scan_bytes`]
/// guards: a panic there is the decoder's on corrupt data and becomes the file's error, so a
/// panic hook should stay quiet about it.
///
/// [`read_scan_bytes`]: crate::read_scan_bytes
pub fn in_foreign_decoder() -> bool {
    IN_FOREIGN_DECODER.get()
}

/// Runs a third-party decoder: its panic on corrupt data (the `laz` crate's slicing, found by
/// the fuzz test) is an error at `at`, not the end of the run.
pub(crate) fn guarded<T>(
    at: &str,
    decode: impl FnOnce() -> Result<T, FormatError>,
) -> Result<T, FormatError> {
    let outer = IN_FOREIGN_DECODER.replace(true);
    let result = catch_unwind(AssertUnwindSafe(decode));
    IN_FOREIGN_DECODER.set(outer);
    result.unwrap_or_else(|payload| {
        let msg = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "no message".into());
        Err(FormatError::new(
            at,
            format!("the decoder failed on corrupt data ({msg})"),
        ))
    })
}

/// Points (already in mm) and what was dropped, as a [`Scan`].
pub(crate) fn scan_of(
    points: Vec<Point3<f64>>,
    dropped_invalid: usize,
    origin: Option<Point3<f64>>,
) -> Scan {
    Scan {
        cloud: PointCloud {
            points,
            normals: None,
        },
        dropped_invalid,
        origin,
    }
}

/// The bytes of a text format as text; the first non-UTF-8 byte is an error.
pub(crate) fn text(bytes: &[u8]) -> Result<&str, FormatError> {
    std::str::from_utf8(bytes).map_err(|e| {
        FormatError::new(
            format!("byte {}", e.valid_up_to()),
            "not UTF-8: this is not a text file",
        )
    })
}

/// The whitespace- or comma-separated fields of a text line.
pub(crate) fn fields(line: &str) -> impl Iterator<Item = &str> {
    line.split(|c: char| c.is_whitespace() || c == ',')
        .filter(|f| !f.is_empty())
}

/// The first three fields of `line` (line number `n`) as numbers: a point's x y z.
pub(crate) fn xyz_of(line: &str, n: usize) -> Result<[f64; 3], FormatError> {
    let mut v = [0.0; 3];
    let mut it = fields(line);
    for (k, slot) in v.iter_mut().enumerate() {
        let f = it
            .next()
            .ok_or_else(|| FormatError::line(n, format!("{k} fields, expected x y z")))?;
        *slot = f
            .parse()
            .map_err(|_| FormatError::line(n, format!("{f:?} is not a number")))?;
    }
    Ok(v)
}
