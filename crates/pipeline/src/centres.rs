//! `centres.csv`: marker centres measured by another instrument or given by a fixture
//! (SESSION_FORMAT.md, "Measured centres"). A header that cannot be read is fatal; a bad row only
//! makes its own measurement unusable, with a status that names the file, the line and the column.
use std::collections::BTreeMap;

use anyhow::{bail, Context, Result};
use units::LengthUnit;

/// The frame of centres rows without a `frame` column (or with it empty).
pub const DEFAULT_CENTRES_FRAME: &str = "centres";
/// The marker of rows without a `marker` column: robot.toml's `[tool]` point.
pub const TOOL_MARKER: &str = "tool";

const REQUIRED: [&str; 4] = ["scan", "x", "y", "z"];
const OPTIONAL: [&str; 3] = ["frame", "marker", "sigma"];

/// One row of centres.csv, in mm.
#[derive(Debug, Clone, PartialEq)]
pub struct CentreRow {
    /// 1-based line number in the file
    pub line: usize,
    pub scan: String,
    pub frame: String,
    pub marker: String,
    /// the centre (mm) and its σ per coordinate (mm, `None`: not given), or why the row is unusable
    pub value: std::result::Result<([f64; 3], Option<f64>), String>,
}

/// Reads centres.csv (`file` is the name used in messages); lengths are converted from `unit` to mm.
pub fn parse(bytes: &[u8], file: &str, unit: LengthUnit) -> Result<Vec<CentreRow>> {
    let mut reader = crate::session::csv_reader(bytes);
    let header: Vec<String> = reader
        .headers()
        .with_context(|| format!("{file}: header"))?
        .iter()
        .map(|s| s.to_string())
        .collect();
    let mut column: BTreeMap<&str, usize> = BTreeMap::new();
    for (k, name) in header.iter().enumerate() {
        if !REQUIRED.contains(&name.as_str()) && !OPTIONAL.contains(&name.as_str()) {
            bail!(
                "{file}: line 1: unknown column `{name}`: the columns are {} and optionally {}",
                REQUIRED.join(", "),
                OPTIONAL.join(", ")
            );
        }
        if column.insert(name.as_str(), k).is_some() {
            bail!("{file}: line 1: column `{name}` appears twice");
        }
    }
    if let Some(missing) = REQUIRED.iter().find(|c| !column.contains_key(**c)) {
        bail!(
            "{file}: line 1: missing column `{missing}`: the header must name {} (header is `{}`)",
            REQUIRED.join(", "),
            header.join(",")
        );
    }
    let to_mm = unit.to_mm();
    let mut rows = Vec::new();
    for (i, record) in reader.byte_records().enumerate() {
        let line = i + 2;
        let record = record.with_context(|| format!("{file}: line {line}"))?;
        let record: Vec<String> = record
            .iter()
            .map(|f| String::from_utf8_lossy(f).trim().to_string())
            .collect();
        if record.iter().all(|f| f.is_empty()) {
            continue;
        }
        let get = |name: &str| field(&record, &column, name).to_string();
        let scan = get("scan").to_string();
        if scan.is_empty() {
            bail!("{file}: line {line}: column scan: empty; give the joints.csv scan id of the measurement");
        }
        let or_default = |v: String, d: &str| if v.is_empty() { d.to_string() } else { v };
        let frame = or_default(get("frame"), DEFAULT_CENTRES_FRAME);
        let marker = or_default(get("marker"), TOOL_MARKER);
        let value = if record.len() != header.len() {
            Err(format!(
                "{file} line {line}: {} fields, the header has {}",
                record.len(),
                header.len()
            ))
        } else {
            parse_value(&record, &column, file, line, to_mm)
        };
        rows.push(CentreRow {
            line,
            scan,
            frame,
            marker,
            value,
        });
    }
    Ok(rows)
}

/// The field of column `name` ("" when the column or the field is missing).
fn field<'a>(record: &'a [String], column: &BTreeMap<&str, usize>, name: &str) -> &'a str {
    column
        .get(name)
        .and_then(|&k| record.get(k))
        .map(String::as_str)
        .unwrap_or("")
}

fn parse_value(
    record: &[String],
    column: &BTreeMap<&str, usize>,
    file: &str,
    line: usize,
    to_mm: f64,
) -> std::result::Result<([f64; 3], Option<f64>), String> {
    let get = |name: &str| field(record, column, name);
    let number = |name: &str| -> std::result::Result<f64, String> {
        let text = get(name);
        let v: f64 = text.parse().map_err(|_| {
            format!("{file} line {line}, column {name}: \"{text}\" is not a number")
        })?;
        if !v.is_finite() {
            return Err(format!(
                "{file} line {line}, column {name}: {text} is not finite"
            ));
        }
        let mm = v * to_mm;
        if mm.abs() > crate::session::MAX_LENGTH_MM {
            return Err(format!(
                "{file} line {line}, column {name}: {text} is farther than {} m from the frame's origin (a unit mistake? see centres_unit)",
                crate::session::MAX_LENGTH_MM / 1000.0
            ));
        }
        Ok(mm)
    };
    let p = [number("x")?, number("y")?, number("z")?];
    let sigma = if get("sigma").is_empty() {
        None
    } else {
        let s = number("sigma")?;
        if s <= 0.0 {
            return Err(format!(
                "{file} line {line}, column sigma: {} is not a standard deviation > 0 (leave it empty when unknown)",
                get("sigma")
            ));
        }
        Some(s)
    };
    Ok((p, sigma))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(text: &str) -> Vec<CentreRow> {
        parse(text.as_bytes(), "centres.csv", LengthUnit::Metre).unwrap()
    }

    #[test]
    fn rows_convert_units_take_defaults_and_bad_fields_name_line_and_column() {
        let r = rows("scan,x,y,z,sigma\n1,0.1,0.2,0.3,0.0001\n2,0.1,abc,0.3,\n3,1,2,inf,\n4,1,2,3,-1\n5,1,2\n");
        assert_eq!(r.len(), 5);
        let (p, s) = r[0].value.clone().unwrap();
        assert!((p[0] - 100.0).abs() < 1e-12 && (p[2] - 300.0).abs() < 1e-12);
        assert!((s.unwrap() - 0.1).abs() < 1e-12);
        assert_eq!(r[0].frame, DEFAULT_CENTRES_FRAME);
        assert_eq!(r[0].marker, TOOL_MARKER);
        assert_eq!(
            r[1].value,
            Err("centres.csv line 3, column y: \"abc\" is not a number".into())
        );
        assert!(r[2]
            .value
            .as_ref()
            .unwrap_err()
            .contains("line 4, column z"));
        assert!(r[3]
            .value
            .as_ref()
            .unwrap_err()
            .contains("line 5, column sigma"));
        assert!(r[4]
            .value
            .as_ref()
            .unwrap_err()
            .contains("line 6: 3 fields"));
    }

    #[test]
    fn frames_and_markers_are_read_and_a_unit_slip_is_caught() {
        let r = rows("marker,frame,scan,x,y,z\nsmr2,A,7,1,2,3\n,,8,1,2,3\n");
        assert_eq!(
            (
                r[0].marker.as_str(),
                r[0].frame.as_str(),
                r[0].scan.as_str()
            ),
            ("smr2", "A", "7")
        );
        assert_eq!(
            (r[1].marker.as_str(), r[1].frame.as_str()),
            ("tool", "centres")
        );
        // 1e3 m is beyond any cell
        let far = parse(b"scan,x,y,z\n1,1e3,0,0\n", "c.csv", LengthUnit::Metre).unwrap();
        assert!(
            far[0].value.as_ref().unwrap_err().contains("column x"),
            "{:?}",
            far[0].value
        );
    }

    #[test]
    fn a_bad_header_is_fatal_and_names_the_column() {
        let e = |t: &str| {
            parse(t.as_bytes(), "c.csv", LengthUnit::Millimetre)
                .unwrap_err()
                .to_string()
        };
        assert!(e("scan,x,y\n1,2,3\n").contains("missing column `z`"));
        assert!(e("scan,x,y,z,w\n").contains("unknown column `w`"));
        assert!(e("scan,x,x,y,z\n").contains("`x` appears twice"));
        assert!(e("scan,x,y,z\n,1,2,3\n").contains("line 2: column scan: empty"));
    }
}
