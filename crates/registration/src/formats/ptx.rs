//! Leica PTX: an organised scan. Ten header lines (columns; rows; the scanner's position; its
//! three axes; a 4×4 matrix, row-vector convention, translation in the last row), then
//! columns × rows lines `x y z [intensity [r g b]]` in the scanner's frame, `0 0 0` where the
//! beam returned nothing. The matrix is applied and the position is the scan's origin; lengths in
//! the session's unit. A file may hold several scans one after another: that is an error here.
use nalgebra::{Matrix4, Point3, Vector4};

use super::{fields, scan_of, text, xyz_of, FormatError};
use crate::scan::Scan;

/// Reads a PTX file of one scan.
pub(crate) fn read_ptx(bytes: &[u8], to_mm: f64) -> Result<Scan, FormatError> {
    let text = text(bytes)?;
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty());
    let header = read_header(&mut lines)?;
    let total = header.columns.checked_mul(header.rows).ok_or_else(|| {
        FormatError::line(
            2,
            format!(
                "{} × {} points is more than a file holds",
                header.columns, header.rows
            ),
        )
    })?;
    let mut points = Vec::with_capacity(total.min(bytes.len() / 20));
    let mut dropped = 0usize;
    let mut got = 0usize;
    for (n, line) in lines.by_ref().take(total) {
        let v = xyz_of(line, n)?;
        got += 1;
        // [x y z 1] · M (row vectors)
        let w = header.file_from_scanner.transpose() * Vector4::new(v[0], v[1], v[2], 1.0);
        let p = Point3::new(w.x, w.y, w.z) * to_mm;
        if v == [0.0; 3] || !p.coords.iter().all(|x| x.is_finite()) {
            dropped += 1;
            continue;
        }
        points.push(p);
    }
    if got < total {
        return Err(FormatError::line(
            1,
            format!(
                "the header announces {} × {} = {total} points, {got} follow (a truncated file)",
                header.columns, header.rows
            ),
        ));
    }
    if let Some((n, _)) = lines.next() {
        return Err(FormatError::line(
            n,
            "a second scan begins here: the file holds several scans; a session takes one scan a file",
        ));
    }
    let origin = Some(header.origin * to_mm).filter(|o| o.coords.iter().all(|v| v.is_finite()));
    Ok(scan_of(points, dropped, origin))
}

struct Header {
    columns: usize,
    rows: usize,
    origin: Point3<f64>,
    file_from_scanner: Matrix4<f64>,
}

fn read_header<'a>(
    lines: &mut impl Iterator<Item = (usize, &'a str)>,
) -> Result<Header, FormatError> {
    let mut next = |what: &str| {
        lines
            .next()
            .ok_or_else(|| FormatError::new("the header", format!("ends before {what}")))
    };
    let count = |(n, l): (usize, &str), what: &str| {
        l.parse::<usize>()
            .map_err(|_| FormatError::line(n, format!("{l:?} is not the number of {what}")))
    };
    let columns = count(next("the number of columns")?, "columns")?;
    let rows = count(next("the number of rows")?, "rows")?;
    let (n, l) = next("the scanner's position")?;
    let p = xyz_of(l, n)?;
    for axis in ["X", "Y", "Z"] {
        let (n, l) = next(&format!("the scanner's {axis} axis"))?;
        xyz_of(l, n)?;
    }
    let mut m = Matrix4::zeros();
    for r in 0..4 {
        let (n, l) = next(&format!("row {} of the matrix", r + 1))?;
        let v: Vec<f64> = fields(l)
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|_| {
                FormatError::line(n, format!("row {} of the matrix is not 4 numbers", r + 1))
            })?;
        if v.len() != 4 || !v.iter().all(|x| x.is_finite()) {
            return Err(FormatError::line(
                n,
                format!("row {} of the matrix is not 4 finite numbers", r + 1),
            ));
        }
        for (c, x) in v.into_iter().enumerate() {
            m[(r, c)] = x;
        }
    }
    Ok(Header {
        columns,
        rows,
        origin: Point3::new(p[0], p[1], p[2]),
        file_from_scanner: m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2 × 2 scan, scanner at (1, 2, 3) m turned 90° about z: the matrix moves the points.
    const PTX: &str = "2\n2\n1 2 3\n0 1 0\n-1 0 0\n0 0 1\n\
        0 1 0 0\n-1 0 0 0\n0 0 1 0\n1 2 3 1\n\
        1 0 0 0.5\n0 0 0 0.5\n0 2 0 0.1 10 20 30\nnan 0 0 0\n";

    #[test]
    fn applies_the_matrix_and_drops_empty_returns() {
        let s = read_ptx(PTX.as_bytes(), 1000.0).unwrap();
        // (1,0,0) turned to (0,1,0), then + (1,2,3); (0,2,0) to (-2,0,0) + (1,2,3)
        assert_eq!(
            s.cloud.points,
            vec![
                Point3::new(1000.0, 3000.0, 3000.0),
                Point3::new(-1000.0, 2000.0, 3000.0)
            ]
        );
        assert_eq!(s.dropped_invalid, 2);
        assert_eq!(s.origin, Some(Point3::new(1000.0, 2000.0, 3000.0)));
    }

    #[test]
    fn truncated_and_several_scans_are_errors_that_say_where() {
        let cut = &PTX[..PTX.rfind("0 2 0").unwrap()];
        assert_eq!(
            read_ptx(cut.as_bytes(), 1.0).unwrap_err().to_string(),
            "line 1: the header announces 2 × 2 = 4 points, 2 follow (a truncated file)"
        );
        let two = format!("{PTX}{PTX}");
        assert_eq!(
            read_ptx(two.as_bytes(), 1.0).unwrap_err().to_string(),
            "line 15: a second scan begins here: the file holds several scans; a session takes one scan a file"
        );
        assert_eq!(
            read_ptx(b"2\n2\n1 2 3\n", 1.0).unwrap_err().to_string(),
            "the header: ends before the scanner's X axis"
        );
        assert_eq!(
            read_ptx(b"two\n", 1.0).unwrap_err().to_string(),
            "line 1: \"two\" is not the number of columns"
        );
    }
}
