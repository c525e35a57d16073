//! E57 (ASTM E2807) through the `e57` crate: the file's one point cloud, its pose applied,
//! spherical coordinates converted, invalid points (cartesianInvalidState, a direction without a
//! range) dropped. Cartesian clouds' points are decoded by [`super::e57_packets`] (the crate's
//! iterator is ~30× slower than a PLY read), others by the crate. E57 lengths are metres; the pose's translation is the scan's origin (an
//! identity pose, which writers put when they know none, leaves the session's origin).
use std::io::Cursor;

use ::e57::{CartesianCoordinate, E57Reader};
use nalgebra::Point3;

use super::{scan_of, FormatError};
use crate::scan::Scan;

/// Reads an E57 file of one scan.
pub(crate) fn read_e57(bytes: &[u8]) -> Result<Scan, FormatError> {
    super::guarded("the E57 file", || read(bytes))
}

fn read(bytes: &[u8]) -> Result<Scan, FormatError> {
    let mut reader = E57Reader::new(Cursor::new(bytes))
        .map_err(|e| FormatError::new("the E57 header and XML section", e.to_string()))?;
    let clouds = reader.pointclouds();
    let pc = match clouds.as_slice() {
        [pc] => pc.clone(),
        [] => {
            return Err(FormatError::new(
                "the E57 data3D list",
                "holds no point cloud",
            ))
        }
        many => {
            let names: Vec<String> = many
                .iter()
                .enumerate()
                .map(|(i, pc)| pc.name.clone().unwrap_or_else(|| format!("#{}", i + 1)))
                .collect();
            return Err(FormatError::new(
                "the E57 data3D list",
                format!(
                    "holds {} scans ({}); a session takes one scan a file",
                    many.len(),
                    names.join(", ")
                ),
            ));
        }
    };
    let page_size = reader.header().page_size;
    let (points, dropped) = match super::e57_packets::points(bytes, page_size, &pc) {
        Some(read) => read?,
        None => through_the_crate(&mut reader, &pc, bytes.len())?,
    };
    // an identity pose (what writers put when they know none) says nothing of the scanner
    let origin = pc
        .transform
        .filter(|t| {
            let (q, t) = (&t.rotation, &t.translation);
            (q.w.abs(), q.x, q.y, q.z, t.x, t.y, t.z) != (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        })
        .map(|t| {
            let t = t.translation;
            Point3::new(t.x, t.y, t.z) * 1000.0
        })
        .filter(|o| o.coords.iter().all(|v| v.is_finite()));
    Ok(scan_of(points, dropped, origin))
}

/// The points (mm, the pose applied) through the crate's iterator, for the prototypes
/// [`super::e57_packets`] leaves to it (spherical coordinates only, say); and those dropped.
pub(super) fn through_the_crate(
    reader: &mut E57Reader<Cursor<&[u8]>>,
    pc: &::e57::PointCloud,
    file_len: usize,
) -> Result<(Vec<Point3<f64>>, usize), FormatError> {
    let records = usize::try_from(pc.records).unwrap_or(usize::MAX);
    let mut iter = reader
        .pointcloud_simple(pc)
        .map_err(|e| FormatError::new("the E57 point cloud", e.to_string()))?;
    iter.apply_pose(true);
    iter.spherical_to_cartesian(true);
    iter.intensity_to_color(false);
    let mut points = Vec::with_capacity(records.min(file_len / 12));
    let mut dropped = 0usize;
    for (i, p) in iter.enumerate() {
        let p = p.map_err(|e| FormatError::new(format!("point {}", i + 1), e.to_string()))?;
        match p.cartesian {
            CartesianCoordinate::Valid { x, y, z } => {
                let p = Point3::new(x, y, z) * 1000.0;
                if p.coords.iter().all(|v| v.is_finite()) {
                    points.push(p);
                } else {
                    dropped += 1;
                }
            }
            _ => dropped += 1,
        }
    }
    Ok((points, dropped))
}
