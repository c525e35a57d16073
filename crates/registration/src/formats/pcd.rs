//! PCL's PCD, ascii, binary and `binary_compressed` (LZF, fields stored column by column: what
//! PCL's compressed save and Open3D's `compressed=True` write), by a reader of our own: it is a
//! page of code, and it checks every count against the bytes present before allocating (fuzzed)
//! and names the header field in each error (`pcd-rs` 0.13 reads the three encodings too, into
//! its own record types). x, y, z of any numeric type; NaN points
//! of organised clouds dropped; a `VIEWPOINT` other than the default is the scan's origin.
//! Lengths in the session's unit; binary data little-endian (as PCL writes it on every platform
//! it runs on).
use nalgebra::Point3;

use super::{scan_of, FormatError};
use crate::scan::Scan;

/// Reads a PCD file (any of its three encodings).
pub(crate) fn read_pcd(bytes: &[u8], to_mm: f64) -> Result<Scan, FormatError> {
    let (header, data) = read_header(bytes)?;
    let layout = Layout::of(&header)?;
    let (points, dropped) = match header.data.as_str() {
        "ascii" => read_ascii(data, &header, &layout, to_mm)?,
        "binary" => {
            let need = header.points * layout.step;
            if data.len() != need {
                return Err(size_lie(&header, layout.step, data.len()));
            }
            collect(header.points, to_mm, |i, k| {
                layout.value(data, i * layout.step + layout.offset[k], k)
            })
        }
        "binary_compressed" => {
            let raw = decompress(data, header.points * layout.step)?;
            // column by column: field k's values start at points × (its offset in a record)
            collect(header.points, to_mm, |i, k| {
                layout.value(
                    &raw,
                    header.points * layout.offset[k] + i * layout.size[k],
                    k,
                )
            })
        }
        other => {
            return Err(FormatError::new(
                "header field DATA",
                format!("{other:?} is not ascii, binary or binary_compressed"),
            ))
        }
    };
    let origin = header
        .viewpoint
        .filter(|v| *v != [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
        .map(|v| Point3::new(v[0] * to_mm, v[1] * to_mm, v[2] * to_mm));
    Ok(scan_of(points, dropped, origin))
}

fn size_lie(header: &Header, step: usize, got: usize) -> FormatError {
    FormatError::new(
        "header field POINTS",
        format!(
            "announces {} points of {step} bytes ({} bytes), the data holds {got} bytes",
            header.points,
            header.points * step
        ),
    )
}

/// The points from `value(i, k)` (point i, coordinate k), dropping non-finite ones.
fn collect(n: usize, to_mm: f64, value: impl Fn(usize, usize) -> f64) -> (Vec<Point3<f64>>, usize) {
    let mut points = Vec::with_capacity(n);
    for i in 0..n {
        let p = Point3::new(value(i, 0), value(i, 1), value(i, 2)) * to_mm;
        if p.coords.iter().all(|v| v.is_finite()) {
            points.push(p);
        }
    }
    let dropped = n - points.len();
    (points, dropped)
}

struct Header {
    fields: Vec<String>,
    size: Vec<usize>,
    kind: Vec<char>,
    count: Vec<usize>,
    points: usize,
    viewpoint: Option<[f64; 7]>,
    data: String,
}

/// The header's lines up to `DATA`, and the bytes after it.
fn read_header(bytes: &[u8]) -> Result<(Header, &[u8]), FormatError> {
    let mut h = Header {
        fields: Vec::new(),
        size: Vec::new(),
        kind: Vec::new(),
        count: Vec::new(),
        points: 0,
        viewpoint: None,
        data: String::new(),
    };
    let mut dims = Dims {
        width: None,
        height: 1,
        points: None,
    };
    let mut at = 0usize;
    for n in 1.. {
        let end = bytes[at..]
            .iter()
            .position(|&b| b == b'\n')
            .map(|p| at + p)
            .ok_or_else(|| FormatError::new("the header", "ends before its DATA line"))?;
        let line = std::str::from_utf8(&bytes[at..end])
            .map_err(|_| FormatError::line(n, "the header is not text"))?
            .trim();
        at = end + 1;
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut it = line.split_whitespace();
        let key = it.next().unwrap_or_default().to_ascii_uppercase();
        let values: Vec<&str> = it.collect();
        if h.set(&mut dims, &key, &values, n)? {
            break;
        }
    }
    let grid = dims
        .width
        .ok_or_else(|| FormatError::new("the header", "has no WIDTH"))?
        .checked_mul(dims.height)
        .ok_or_else(|| FormatError::new("header field WIDTH", "WIDTH × HEIGHT is too large"))?;
    h.points = dims.points.unwrap_or(grid);
    if h.points != grid {
        return Err(FormatError::new(
            "header field POINTS",
            format!("{} is not WIDTH × HEIGHT = {grid}", h.points),
        ));
    }
    Ok((h, &bytes[at..]))
}

/// WIDTH, HEIGHT and POINTS as the header gives them.
struct Dims {
    width: Option<usize>,
    height: usize,
    points: Option<usize>,
}

impl Header {
    /// One header line `key values…` (line `n`); true at `DATA`, the last.
    fn set(
        &mut self,
        dims: &mut Dims,
        key: &str,
        values: &[&str],
        n: usize,
    ) -> Result<bool, FormatError> {
        let err = |what: &str| {
            FormatError::new(format!("header field {key} (line {n})"), what.to_string())
        };
        let numbers = |what: &str| -> Result<Vec<usize>, FormatError> {
            values
                .iter()
                .map(|v| v.parse::<usize>())
                .collect::<Result<_, _>>()
                .map_err(|_| err(what))
        };
        match key {
            "VERSION" => {}
            "FIELDS" => self.fields = values.iter().map(|v| v.to_string()).collect(),
            "SIZE" => self.size = numbers("sizes are whole numbers of bytes")?,
            "TYPE" => {
                self.kind = values
                    .iter()
                    .map(|v| match *v {
                        "F" | "I" | "U" => Ok(v.chars().next().unwrap_or('F')),
                        _ => Err(err(&format!("{v:?} is not F, I or U"))),
                    })
                    .collect::<Result<_, _>>()?;
            }
            "COUNT" => self.count = numbers("counts are whole numbers")?,
            "WIDTH" => dims.width = Some(single(&numbers("not a whole number")?, &err)?),
            "HEIGHT" => dims.height = single(&numbers("not a whole number")?, &err)?,
            "POINTS" => dims.points = Some(single(&numbers("not a whole number")?, &err)?),
            "VIEWPOINT" => {
                let v: Vec<f64> = values
                    .iter()
                    .map(|v| v.parse())
                    .collect::<Result<_, _>>()
                    .map_err(|_| err("not 7 numbers"))?;
                self.viewpoint = Some(
                    v.try_into()
                        .map_err(|_| err("not 7 numbers (tx ty tz qw qx qy qz)"))?,
                );
            }
            "DATA" => {
                self.data = values
                    .first()
                    .copied()
                    .unwrap_or_default()
                    .to_ascii_lowercase();
                return Ok(true);
            }
            _ => return Err(err("not a PCD header field")),
        }
        Ok(false)
    }
}

fn single(v: &[usize], err: &dyn Fn(&str) -> FormatError) -> Result<usize, FormatError> {
    match v {
        [x] => Ok(*x),
        _ => Err(err("not one whole number")),
    }
}

/// Where x, y and z are in a record.
struct Layout {
    /// bytes of a record
    step: usize,
    /// of x, y, z: byte offset in a record, the size of one field (with its count), type and
    /// size of one value, element index in an ascii line
    offset: [usize; 3],
    size: [usize; 3],
    kind: [(char, usize); 3],
    column: [usize; 3],
    /// values on an ascii line
    columns: usize,
}

impl Layout {
    fn of(h: &Header) -> Result<Layout, FormatError> {
        let n = h.fields.len();
        let count = if h.count.is_empty() {
            vec![1; n]
        } else {
            h.count.clone()
        };
        for (name, len) in [
            ("SIZE", h.size.len()),
            ("TYPE", h.kind.len()),
            ("COUNT", count.len()),
        ] {
            if len != n {
                return Err(FormatError::new(
                    format!("header field {name}"),
                    format!("has {len} values for {n} FIELDS"),
                ));
            }
        }
        let mut l = Layout {
            step: 0,
            offset: [0; 3],
            size: [0; 3],
            kind: [('F', 4); 3],
            column: [0; 3],
            columns: 0,
        };
        let mut found = [false; 3];
        for (f, &c) in count.iter().enumerate() {
            let (kind, size) = (h.kind[f], h.size[f]);
            let ok = match kind {
                'F' => size == 4 || size == 8,
                _ => matches!(size, 1 | 2 | 4 | 8),
            };
            if !ok {
                return Err(FormatError::new(
                    "header field SIZE",
                    format!(
                        "field {} is {kind} of {size} bytes: not a PCD type",
                        h.fields[f]
                    ),
                ));
            }
            let too_large = || FormatError::new("header field COUNT", "records too large");
            let field_bytes = size.checked_mul(c).ok_or_else(too_large)?;
            if let Some(k) = ["x", "y", "z"].iter().position(|x| *x == h.fields[f]) {
                if c == 0 {
                    return Err(FormatError::new(
                        "header field COUNT",
                        format!("field {} has count 0", h.fields[f]),
                    ));
                }
                found[k] = true;
                l.offset[k] = l.step;
                l.size[k] = field_bytes;
                l.kind[k] = (kind, size);
                l.column[k] = l.columns;
            }
            l.step = l.step.checked_add(field_bytes).ok_or_else(too_large)?;
            l.columns = l.columns.checked_add(c).ok_or_else(too_large)?;
        }
        if let Some(k) = found.iter().position(|f| !f) {
            return Err(FormatError::new(
                "header field FIELDS",
                format!("has no {}", ["x", "y", "z"][k]),
            ));
        }
        if h.points.checked_mul(l.step).is_none() {
            return Err(FormatError::new(
                "header field POINTS",
                "too many points to hold",
            ));
        }
        Ok(l)
    }

    /// Coordinate k's value at byte `at` of `data` (in bounds: checked by the callers).
    fn value(&self, data: &[u8], at: usize, k: usize) -> f64 {
        let b = &data[at..at + self.kind[k].1];
        let a = |n: usize| -> [u8; 8] {
            let mut x = [0u8; 8];
            x[..n].copy_from_slice(&b[..n]);
            x
        };
        match self.kind[k] {
            ('F', 4) => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            ('F', _) => f64::from_le_bytes(a(8)),
            ('U', 1) => b[0] as f64,
            ('U', 2) => u16::from_le_bytes([b[0], b[1]]) as f64,
            ('U', 4) => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            ('U', _) => u64::from_le_bytes(a(8)) as f64,
            (_, 1) => b[0] as i8 as f64,
            (_, 2) => i16::from_le_bytes([b[0], b[1]]) as f64,
            (_, 4) => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            _ => i64::from_le_bytes(a(8)) as f64,
        }
    }
}

fn read_ascii(
    data: &[u8],
    h: &Header,
    l: &Layout,
    to_mm: f64,
) -> Result<(Vec<Point3<f64>>, usize), FormatError> {
    let text = super::text(data)?;
    let mut points = Vec::with_capacity(h.points.min(data.len() / 6));
    let mut rows = 0usize;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        rows += 1;
        let v: Vec<&str> = line.split_whitespace().collect();
        // lines are counted after the header; the error names the point
        let err =
            |what: String| FormatError::new(format!("point {} (data line {})", rows, i + 1), what);
        if v.len() != l.columns {
            return Err(err(format!(
                "{} values, the header's fields make {}",
                v.len(),
                l.columns
            )));
        }
        let mut p = [0.0f64; 3];
        for k in 0..3 {
            let s = v[l.column[k]];
            p[k] = s
                .parse()
                .map_err(|_| err(format!("{s:?} is not a number")))?;
        }
        let p = Point3::new(p[0], p[1], p[2]) * to_mm;
        if rows <= h.points && p.coords.iter().all(|x| x.is_finite()) {
            points.push(p);
        }
    }
    if rows != h.points {
        return Err(FormatError::new(
            "header field POINTS",
            format!("announces {} points, the data holds {rows}", h.points),
        ));
    }
    let dropped = rows - points.len();
    Ok((points, dropped))
}

/// The LZF block of a binary_compressed PCD (two little-endian u32 sizes, then the data),
/// `expected` bytes once decompressed.
fn decompress(data: &[u8], expected: usize) -> Result<Vec<u8>, FormatError> {
    let word = |i: usize| -> Result<usize, FormatError> {
        data.get(i..i + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
            .ok_or_else(|| FormatError::new("the compressed data", "ends before its sizes"))
    };
    let (packed, unpacked) = (word(0)?, word(4)?);
    if unpacked != expected {
        return Err(FormatError::new(
            "header field POINTS",
            format!(
                "the points' fields make {expected} bytes, the compressed data says {unpacked}"
            ),
        ));
    }
    // LZF expands at most 264 bytes from 3: a header that promises more lies
    if expected / 88 > packed + 1 {
        return Err(FormatError::new(
            "header field POINTS",
            format!("the points' fields make {expected} bytes, more than {packed} compressed bytes can hold"),
        ));
    }
    let input = data.get(8..8 + packed).ok_or_else(|| {
        FormatError::new(
            "the compressed data",
            format!(
                "announces {packed} bytes, {} follow (a truncated file)",
                data.len() - 8
            ),
        )
    })?;
    lzf_decompress(input, expected)
}

/// LZF (liblzf's format): a control byte below 32 starts a run of that many + 1 literal bytes,
/// above it a back-reference of length (its top three bits, 7 meaning a second length byte) + 2.
fn lzf_decompress(input: &[u8], expected: usize) -> Result<Vec<u8>, FormatError> {
    let corrupt =
        |at: usize| FormatError::new("the compressed data", format!("is corrupt at byte {at}"));
    let mut out = Vec::with_capacity(expected);
    let mut i = 0usize;
    while i < input.len() {
        let ctrl = input[i] as usize;
        i += 1;
        if ctrl < 32 {
            let run = input.get(i..i + ctrl + 1).ok_or_else(|| corrupt(i))?;
            out.extend_from_slice(run);
            i += ctrl + 1;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += *input.get(i).ok_or_else(|| corrupt(i))? as usize;
                i += 1;
            }
            let low = *input.get(i).ok_or_else(|| corrupt(i))? as usize;
            i += 1;
            let back = ((ctrl & 0x1f) << 8) + low + 1;
            let from = out.len().checked_sub(back).ok_or_else(|| corrupt(i))?;
            for j in 0..len + 2 {
                let b = out[from + j];
                out.push(b);
            }
        }
        if out.len() > expected {
            return Err(corrupt(i));
        }
    }
    if out.len() != expected {
        return Err(FormatError::new(
            "the compressed data",
            format!("decompresses to {} bytes, not {expected}", out.len()),
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(data: &str, points: usize, extra: &str) -> String {
        format!(
            "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z{extra}\nSIZE 4 4 8{}\nTYPE F F F{}\nCOUNT 1 1 1{}\n\
             WIDTH {points}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA {data}\n",
            if extra.is_empty() { "" } else { " 2" },
            if extra.is_empty() { "" } else { " U" },
            if extra.is_empty() { "" } else { " 1" },
        )
    }

    #[test]
    fn ascii_binary_and_compressed_read_alike() {
        let pts = [[1.0f32, 2.0, 3.0], [f32::NAN, 0.0, 0.0], [-0.5, 0.25, 8.0]];
        let mut ascii = header("ascii", 3, " rgb");
        let mut binary = header("binary", 3, " rgb").into_bytes();
        for (i, p) in pts.iter().enumerate() {
            ascii += &format!("{} {} {} {i}\n", p[0], p[1], p[2] as f64);
            binary.extend(p[0].to_le_bytes());
            binary.extend(p[1].to_le_bytes());
            binary.extend((p[2] as f64).to_le_bytes());
            binary.extend((i as u16).to_le_bytes());
        }
        // column by column, "compressed" as literal runs only
        let mut cols = Vec::new();
        for k in 0..4 {
            for (i, p) in pts.iter().enumerate() {
                match k {
                    0 | 1 => cols.extend(p[k].to_le_bytes()),
                    2 => cols.extend((p[2] as f64).to_le_bytes()),
                    _ => cols.extend((i as u16).to_le_bytes()),
                }
            }
        }
        let mut packed = Vec::new();
        for chunk in cols.chunks(32) {
            packed.push(chunk.len() as u8 - 1);
            packed.extend(chunk);
        }
        let mut compressed = header("binary_compressed", 3, " rgb").into_bytes();
        compressed.extend((packed.len() as u32).to_le_bytes());
        compressed.extend((cols.len() as u32).to_le_bytes());
        compressed.extend(&packed);
        let expected = vec![
            Point3::new(1000.0, 2000.0, 3000.0),
            Point3::new(-500.0, 250.0, 8000.0),
        ];
        for bytes in [ascii.as_bytes(), &binary, &compressed] {
            let s = read_pcd(bytes, 1000.0).unwrap();
            assert_eq!(s.cloud.points, expected);
            assert_eq!((s.dropped_invalid, s.origin), (1, None));
        }
        // a header that lies about its size
        let short = &binary[..binary.len() - 3];
        assert_eq!(
            read_pcd(short, 1.0).unwrap_err().to_string(),
            "header field POINTS: announces 3 points of 18 bytes (54 bytes), the data holds 51 bytes"
        );
        let lie = ascii
            .replace("WIDTH 3", "WIDTH 4")
            .replace("POINTS 3", "POINTS 4");
        assert_eq!(
            read_pcd(lie.as_bytes(), 1.0).unwrap_err().to_string(),
            "header field POINTS: announces 4 points, the data holds 3"
        );
    }

    #[test]
    fn lzf_back_references_and_bad_headers() {
        // "abcabcabc": literal "abc", then a back-reference of 6 bytes 3 back
        let packed = [2, b'a', b'b', b'c', (4 << 5) as u8, 2];
        assert_eq!(lzf_decompress(&packed, 9).unwrap(), b"abcabcabc");
        assert_eq!(
            lzf_decompress(&[(4 << 5) as u8, 200], 9)
                .unwrap_err()
                .to_string(),
            "the compressed data: is corrupt at byte 2"
        );
        let h = header("ascii", 1, "").replace("TYPE F F F", "TYPE F F Q");
        assert_eq!(
            read_pcd(h.as_bytes(), 1.0).unwrap_err().to_string(),
            "header field TYPE (line 5): \"Q\" is not F, I or U"
        );
        let h = header("ascii", 1, "").replace("FIELDS x y z", "FIELDS x y w");
        assert_eq!(
            read_pcd(format!("{h}1 2 3\n").as_bytes(), 1.0)
                .unwrap_err()
                .to_string(),
            "header field FIELDS: has no z"
        );
        let h = header("ascii", 1, "").replace("VIEWPOINT 0 0 0 1", "VIEWPOINT 0 0 2 1");
        let s = read_pcd(format!("{h}1 2 3\n").as_bytes(), 1.0).unwrap();
        assert_eq!(s.origin, Some(Point3::new(0.0, 0.0, 2.0)));
    }
}
