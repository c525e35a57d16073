//! Leica PTS: a line with the number of points, then that many lines `x y z [intensity [r g b]]`;
//! a file may hold several such blocks (one a scan). Lengths in the session's unit.
use nalgebra::Point3;

use super::{fields, scan_of, text, xyz_of, FormatError};
use crate::scan::Scan;

/// Reads a PTS file: one block of points (a file of several scans is an error, naming them).
pub(crate) fn read_pts(bytes: &[u8], to_mm: f64) -> Result<Scan, FormatError> {
    let text = text(bytes)?;
    let mut points = Vec::with_capacity(bytes.len() / 40);
    let mut dropped = 0usize;
    // (line of the count, points it announces) of each block
    let mut blocks: Vec<(usize, usize)> = Vec::new();
    let mut in_block = 0usize;
    for (i, line) in text.lines().enumerate() {
        let n = i + 1;
        let t = line.trim();
        if t.is_empty() || t.starts_with('#') || t.starts_with("//") {
            continue;
        }
        if fields(t).nth(1).is_none() {
            // a count line: the previous block must be complete
            let count: usize = t.parse().map_err(|_| {
                FormatError::line(n, format!("{t:?} is neither a point count nor x y z"))
            })?;
            close_block(blocks.last(), in_block)?;
            blocks.push((n, count));
            in_block = 0;
            continue;
        }
        let v = xyz_of(t, n)?;
        in_block += 1;
        let p = Point3::new(v[0], v[1], v[2]) * to_mm;
        if p.coords.iter().all(|x| x.is_finite()) {
            points.push(p);
        } else {
            dropped += 1;
        }
    }
    close_block(blocks.last(), in_block)?;
    if blocks.len() > 1 {
        let lines: Vec<String> = blocks.iter().map(|b| b.0.to_string()).collect();
        return Err(FormatError::new(
            format!("lines {}", lines.join(", ")),
            format!(
                "the file holds {} scans (a point count at each); a session takes one scan a file",
                blocks.len()
            ),
        ));
    }
    Ok(scan_of(points, dropped, None))
}

/// A block announced at `block` = (line, count) with `got` points after it.
fn close_block(block: Option<&(usize, usize)>, got: usize) -> Result<(), FormatError> {
    match block {
        Some(&(line, count)) if count != got => Err(FormatError::line(
            line,
            format!("announces {count} points, {got} follow (a truncated or edited file)"),
        )),
        // points before any count line: an export without counts, read as they are
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_blocks_and_invalid_points() {
        let s = read_pts(b"3\n1 2 3 -120 10 20 30\n0.5,0.5,0.5\nnan 0 0 0\n", 1000.0).unwrap();
        assert_eq!(
            s.cloud.points,
            vec![
                Point3::new(1000.0, 2000.0, 3000.0),
                Point3::new(500.0, 500.0, 500.0)
            ]
        );
        assert_eq!(s.dropped_invalid, 1);
        // no count line at all: the points as they are
        assert_eq!(read_pts(b"1 2 3\n", 1.0).unwrap().cloud.points.len(), 1);
        let e = read_pts(b"3\n1 2 3\n4 5 6\n", 1.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 1: announces 3 points, 2 follow (a truncated or edited file)"
        );
        let e = read_pts(b"1\n1 2 3\n1\n4 5 6\n", 1.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "lines 1, 3: the file holds 2 scans (a point count at each); a session takes one scan a file"
        );
        let e = read_pts(b"1\n1 2 x\n", 1.0).unwrap_err();
        assert_eq!(e.to_string(), "line 2: \"x\" is not a number");
        let e = read_pts(b"1.5\n1 2 3\n", 1.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 1: \"1.5\" is neither a point count nor x y z"
        );
    }
}
