//! A markers row's status as a type: what the code matches on. Its `Display` is the text
//! markers.parquet, the report and `pipeline watch` show (SESSION_FORMAT.md: "ok", or why not).
use std::fmt;

use serde::{Deserialize, Serialize};

/// How the status of a joints row whose scan has not come (yet) begins.
pub const NO_SCAN_FILE: &str = "no scan file";

/// Why a markers row is used, or is not.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum ScanStatus {
    /// The centre is used.
    Ok,
    /// The scan file could not be read from the disk.
    Unreadable {
        /// the reader's error chain
        why: String,
    },
    /// The file's bytes are not a point cloud of its format.
    UnreadableScan {
        /// the format's name (`PLY`)
        format: String,
        /// the reader's error
        why: String,
    },
    /// The scan holds no (acceptable) marker.
    NoMarker {
        /// the fit's error
        why: String,
    },
    /// Several scan files have this id.
    DuplicateScanId {
        /// the files, relative to the session folder
        files: Vec<String>,
    },
    /// Several joints.csv rows have this id.
    DuplicateJointsRow {
        /// their line numbers
        lines: Vec<usize>,
    },
    /// A scan without a joints.csv row.
    NoJointsRow,
    /// The scan's joints.csv row cannot be used.
    BadJointsRow {
        /// its line number
        line: usize,
        /// what is wrong with it
        why: String,
    },
    /// A joints.csv row whose scan has not come (yet): no scan file, no centres.csv row.
    NoScanFile {
        /// the joints.csv line
        line: usize,
        /// the scans folder, relative to the session folder
        scans_dir: String,
        /// the scan id
        scan: String,
        /// the centres file's name, when the session has one
        centres: Option<String>,
    },
    /// A centres.csv row of a scan whose file is there: the file is used.
    MeasuredByScanFile {
        /// the scan file
        file: String,
        /// the centres file's name
        centres: String,
        /// the centres.csv line
        line: usize,
    },
    /// Several centres.csv rows give the same scan and marker.
    DuplicateCentresRow {
        /// the centres file's name
        centres: String,
        /// their line numbers
        lines: Vec<usize>,
        /// the scan id
        scan: String,
        /// the marker
        marker: String,
    },
    /// A centres.csv row names a marker the robot does not have.
    UnknownMarker {
        /// the centres file's name
        centres: String,
        /// the centres.csv line
        line: usize,
        /// the name given
        marker: String,
        /// the robot's markers
        known: Vec<String>,
    },
    /// A centres.csv row whose values cannot be used (the text names file, line and column).
    BadCentresRow {
        /// what is wrong, as centres.rs says it
        why: String,
    },
}

impl ScanStatus {
    /// Whether the centre is used.
    pub fn is_ok(&self) -> bool {
        *self == ScanStatus::Ok
    }

    /// Whether a status as markers.parquet holds it (its `Display`) is [`ScanStatus::NoScanFile`]:
    /// a joints row that waits for its scan (`pipeline watch` counts these, not lists them).
    pub fn text_waits_for_scan(text: &str) -> bool {
        text.starts_with(NO_SCAN_FILE)
    }
}

/// `a, b, c`
fn joined<T: fmt::Display>(items: &[T]) -> String {
    items
        .iter()
        .map(|x| x.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

impl fmt::Display for ScanStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ScanStatus::Ok => write!(f, "ok"),
            ScanStatus::Unreadable { why } => write!(f, "unreadable: {why}"),
            ScanStatus::UnreadableScan { format, why } => write!(f, "unreadable {format}: {why}"),
            ScanStatus::NoMarker { why } => write!(f, "no marker: {why}"),
            ScanStatus::DuplicateScanId { files } => write!(
                f,
                "duplicate scan id: {} files ({})",
                files.len(),
                joined(files)
            ),
            ScanStatus::DuplicateJointsRow { lines } => write!(
                f,
                "duplicate scan id in joints.csv (lines {})",
                joined(lines)
            ),
            ScanStatus::NoJointsRow => {
                write!(f, "no joints row: add a row for this scan to joints.csv")
            }
            ScanStatus::BadJointsRow { line, why } => {
                write!(f, "bad joints row (line {line}): {why}")
            }
            ScanStatus::NoScanFile {
                line,
                scans_dir,
                scan,
                centres,
            } => {
                write!(
                    f,
                    "{NO_SCAN_FILE}: joints.csv line {line} names it but {scans_dir}/ has no {scan}.ply"
                )?;
                match centres {
                    Some(c) => write!(f, " and {c} has no row for it"),
                    None => Ok(()),
                }
            }
            ScanStatus::MeasuredByScanFile {
                file,
                centres,
                line,
            } => write!(
                f,
                "not used: {file} measures this scan (a scan with a PLY uses the PLY; {centres} line {line})"
            ),
            ScanStatus::DuplicateCentresRow {
                centres,
                lines,
                scan,
                marker,
            } => write!(
                f,
                "duplicate row: {centres} lines {} give scan {scan} marker {marker}",
                joined(lines)
            ),
            ScanStatus::UnknownMarker {
                centres,
                line,
                marker,
                known,
            } => write!(
                f,
                "{centres} line {line}, column marker: \"{marker}\" is not a marker of the robot (it has {})",
                joined(known)
            ),
            ScanStatus::BadCentresRow { why } => write!(f, "{why}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The text of a waiting row is recognised, and no other status's is.
    #[test]
    fn only_a_missing_scan_file_reads_as_waiting() {
        let waiting = ScanStatus::NoScanFile {
            line: 3,
            scans_dir: "scans".into(),
            scan: "0002".into(),
            centres: Some("centres.csv".into()),
        };
        assert_eq!(
            waiting.to_string(),
            "no scan file: joints.csv line 3 names it but scans/ has no 0002.ply and centres.csv has no row for it"
        );
        assert!(ScanStatus::text_waits_for_scan(&waiting.to_string()));
        for other in [
            ScanStatus::Ok,
            ScanStatus::NoJointsRow,
            ScanStatus::NoMarker { why: "x".into() },
            ScanStatus::BadJointsRow {
                line: 2,
                why: "y".into(),
            },
        ] {
            assert!(!ScanStatus::text_waits_for_scan(&other.to_string()));
        }
    }
}
