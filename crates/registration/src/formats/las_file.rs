//! LAS and LAZ (ASPRS): the header through the `las` crate, uncompressed records read in place
//! (X, Y, Z lead every point format), LAZ through `las` with its `laz` feature. Coordinates are the
//! integers times the header's scale plus its offset, in the unit of the file's coordinate
//! system (GeoTIFF ProjLinearUnits, or the WKT's last UNIT): metres when the file names none, as
//! the format's users assume. A scale that is not a positive step of at most one unit is an error.
use std::io::Cursor;

use las::Reader;
use nalgebra::Point3;

use super::{scan_of, FormatError};
use crate::scan::Scan;

/// Reads a LAS or LAZ file.
pub(crate) fn read_las(bytes: &[u8]) -> Result<Scan, FormatError> {
    let header = las::Header::new(Cursor::new(bytes))
        .map_err(|e| FormatError::new("the LAS header", e.to_string()))?;
    let t = header.transforms();
    for (axis, tr) in [("x", t.x), ("y", t.y), ("z", t.z)] {
        if !(tr.scale.is_finite() && tr.scale > 0.0 && tr.scale <= 1.0 && tr.offset.is_finite()) {
            return Err(FormatError::new(
                format!("the LAS header's {axis} scale factor"),
                format!(
                    "{} (offset {}) is not a quantisation step: it must be positive and at most 1",
                    tr.scale, tr.offset
                ),
            ));
        }
    }
    let to_mm = unit_to_mm(&header)?;
    let expected = header.number_of_points();
    let raw = las::raw::Header::read_from(Cursor::new(bytes))
        .map_err(|e| FormatError::new("the LAS header", e.to_string()))?;
    let record = u64::from(raw.point_data_record_length);
    let compressed = header.point_format().is_compressed;
    // before any allocation: a count the file cannot hold (LAZ packs a record into a few bytes
    // at best; 64× is far beyond what it reaches)
    let room = if compressed { 64 } else { 1 } * bytes.len() as u64;
    if expected.saturating_mul(record) > room {
        return Err(FormatError::new(
            "the LAS header's point count",
            format!(
                "announces {expected} points of {record} bytes, more than the file's {} bytes hold",
                bytes.len()
            ),
        ));
    }
    let (sx, sy, sz) = (t.x.scale * to_mm, t.y.scale * to_mm, t.z.scale * to_mm);
    let (ox, oy, oz) = (t.x.offset * to_mm, t.y.offset * to_mm, t.z.offset * to_mm);
    let (points, total) = if compressed {
        let xyz = read_laz(bytes, &header, &raw, expected)?;
        let n = xyz.len();
        (
            xyz.into_iter()
                .map(|[x, y, z]| Point3::new(x, y, z) * to_mm)
                .filter(finite)
                .collect(),
            n,
        )
    } else {
        // every point format begins with X, Y, Z as little-endian i32: read in place
        let start = raw.offset_to_point_data as usize;
        let (n, len) = (expected as usize, record as usize);
        let data = bytes
            .get(start..)
            .and_then(|d| d.get(..n * len))
            .filter(|_| len >= 12)
            .ok_or_else(|| {
                FormatError::new(
                    "the LAS header's point count",
                    format!(
                        "announces {n} points of {len} bytes from byte {start}, the file holds {} bytes",
                        bytes.len()
                    ),
                )
            })?;
        let i = |r: &[u8; 12], at: usize| {
            f64::from(i32::from_le_bytes([r[at], r[at + 1], r[at + 2], r[at + 3]]))
        };
        // sized up front: a filtered collect would grow (and copy) the Vec as it goes
        let mut points = Vec::with_capacity(n);
        for r in data.chunks_exact(len) {
            let r: &[u8; 12] = r[..12].try_into().unwrap_or(&[0; 12]);
            let p = Point3::new(i(r, 0) * sx + ox, i(r, 4) * sy + oy, i(r, 8) * sz + oz);
            if finite(&p) {
                points.push(p);
            }
        }
        (points, n)
    };
    // an offset so large that scale × integer + offset overflows: those points are invalid
    let dropped = total - points.len();
    Ok(scan_of(points, dropped, None))
}

fn finite(p: &Point3<f64>) -> bool {
    p.coords.iter().all(|v| v.is_finite())
}

/// LAZ through the `las` crate (scaled coordinates, in the file's unit).
fn read_laz(
    bytes: &[u8],
    header: &las::Header,
    raw: &las::raw::Header,
    expected: u64,
) -> Result<Vec<[f64; 3]>, FormatError> {
    check_laz(header, raw, bytes)?;
    let data = super::guarded("the LAZ point records", || {
        let mut reader = Reader::new(Cursor::new(bytes.to_vec()))
            .map_err(|e| FormatError::new("the LAZ header", e.to_string()))?;
        reader
            .read_all()
            .map_err(|e| FormatError::new("the LAZ point records", e.to_string()))
    })?;
    if data.len() as u64 != expected {
        return Err(FormatError::new(
            "the LAS header's point count",
            format!("announces {expected} points, the file holds {}", data.len()),
        ));
    }
    Ok(data
        .x()
        .zip(data.y())
        .zip(data.z())
        .map(|((x, y), z)| [x, y, z])
        .collect())
}

/// What `laz` 0.13 trusts and should not (found by the fuzz test), checked first: the
/// `laszip encoded` record must list at least one item (it panics on none), and the chunk table
/// may not announce more chunks than the file has bytes (it allocates for them: a flipped bit
/// asked for 35 GB).
fn check_laz(
    header: &las::Header,
    raw: &las::raw::Header,
    bytes: &[u8],
) -> Result<(), FormatError> {
    if !header.point_format().is_compressed {
        return Ok(());
    }
    let start = u64::from(raw.offset_to_point_data);
    let i64_at = |at: u64| -> Option<i64> {
        let at = usize::try_from(at).ok()?;
        let b = bytes.get(at..at.checked_add(8)?)?;
        Some(i64::from_le_bytes(b.try_into().ok()?))
    };
    // as laz reads it: the offset after the header, else the file's last 8 bytes
    let table = [i64_at(start), i64_at(bytes.len().saturating_sub(8) as u64)]
        .into_iter()
        .flatten()
        .find(|&t| t > start as i64);
    if let Some(t) = table {
        let chunks = i64_at(t as u64).map(|v| (v as u64) >> 32);
        if let Some(chunks) = chunks.filter(|&c| c > bytes.len() as u64) {
            return Err(FormatError::new(
                "the LAZ chunk table",
                format!(
                    "announces {chunks} chunks, more than the file's {} bytes hold",
                    bytes.len()
                ),
            ));
        }
    }
    let vlr = header
        .all_vlrs()
        .find(|v| v.user_id == laz::LazVlr::USER_ID && v.record_id == laz::LazVlr::RECORD_ID)
        .ok_or_else(|| {
            FormatError::new(
                "the LAZ header",
                "has no laszip VLR (user id \"laszip encoded\")",
            )
        })?;
    let laz = laz::LazVlr::from_buffer(&vlr.data)
        .map_err(|e| FormatError::new("the LAZ laszip VLR", e.to_string()))?;
    if laz.items().is_empty() {
        return Err(FormatError::new(
            "the LAZ laszip VLR",
            "lists no compressed items",
        ));
    }
    Ok(())
}

/// mm per unit of the file's coordinates.
fn unit_to_mm(header: &las::Header) -> Result<f64, FormatError> {
    if let Ok(Some(geotiff)) = header.get_geotiff_crs() {
        // ProjLinearUnitsGeoKey (3076): EPSG unit codes
        for e in &geotiff.entries {
            if e.id == 3076 {
                return match e.data {
                    las::crs::GeoTiffData::U16(9001) => Ok(1000.0),
                    las::crs::GeoTiffData::U16(9002) => Ok(304.8),
                    las::crs::GeoTiffData::U16(9003) => Ok(1200.0 / 3.937),
                    ref other => Err(FormatError::new(
                        "the LAS GeoTIFF key ProjLinearUnits",
                        format!(
                            "{other:?} is not metre (9001), foot (9002) or US survey foot (9003)"
                        ),
                    )),
                };
            }
        }
    }
    if let Some(wkt) = header.get_wkt_crs_bytes() {
        let wkt = String::from_utf8_lossy(wkt);
        if let Some(factor) = last_wkt_unit(&wkt) {
            return Ok(factor * 1000.0);
        }
    }
    Ok(1000.0)
}

/// The metres per unit of the last `UNIT[...]`/`LENGTHUNIT[...]` of a WKT string (a projected
/// CRS's linear unit comes after its base CRS's angular one).
fn last_wkt_unit(wkt: &str) -> Option<f64> {
    let at = wkt.rfind("UNIT[")?;
    let inner = &wkt[at + 5..];
    let after_name = &inner[inner.find(',')? + 1..];
    let end = after_name.find([',', ']'])?;
    let factor: f64 = after_name[..end].trim().parse().ok()?;
    // an angular unit (a geographic CRS's degrees) is no length
    let name = inner[..inner.find(',')?].to_ascii_lowercase();
    let angular =
        wkt[..at].ends_with("ANGLE") || ["deg", "rad", "grad"].iter().any(|a| name.contains(a));
    (factor.is_finite() && factor > 0.0 && !angular).then_some(factor)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wkt_units() {
        let wkt = r#"PROJCS["NAD83 / foo",GEOGCS["NAD83",UNIT["degree",0.0174532925199433]],UNIT["US survey foot",0.304800609601219]]"#;
        assert_eq!(last_wkt_unit(wkt), Some(0.304800609601219));
        assert_eq!(last_wkt_unit(r#"LENGTHUNIT["metre",1]"#), Some(1.0));
        assert_eq!(last_wkt_unit("nothing"), None);
        assert_eq!(
            last_wkt_unit(r#"GEOGCS["WGS 84",UNIT["degree",0.0174532925199433]]"#),
            None
        );
    }
}
