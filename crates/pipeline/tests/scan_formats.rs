//! Scans in the formats scanner software, PCL and Open3D write, made by the reference writers
//! (pye57 on libE57Format, laspy with lazrs, Open3D; PTS/PTX by hand to Leica's layout, see
//! tests/interop/write_formats.py): each reads as the points of its PLY twin, and a session of
//! mixed formats calibrates like its PLY twin. `INTEROP_PYTHON` names a Python with pye57,
//! laspy, lazrs and open3d (`.ci/run` makes one); without it these tests say they skipped.
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
mod common;

use std::path::{Path, PathBuf};

use common::*;
use registration::{read_scan_bytes, LengthUnit, ScanFormat};

/// Writes each (format, PLY, destination) with the reference writers; E57 and PTX poses put
/// the scanner at `scanner_at` (m).
fn write(python: &Path, scanner_at: &str, jobs: &[(&str, PathBuf, PathBuf)]) {
    let mut args: Vec<std::ffi::OsString> = vec!["--scanner-at".into(), scanner_at.into()];
    for (fmt, src, dst) in jobs {
        args.extend([fmt.into(), src.into(), dst.into()]);
    }
    interop_script(python, "write_formats.py", &args);
}

fn read(path: &Path, unit: LengthUnit) -> Result<registration::Scan, registration::ScanError> {
    let format = ScanFormat::from_path(path).unwrap();
    read_scan_bytes(format, &std::fs::read(path).unwrap(), unit)
}

/// The largest difference of a coordinate between the points of `a` and `b`, in order.
fn max_gap(a: &registration::Scan, b: &registration::Scan) -> f64 {
    assert_eq!(a.cloud.points.len(), b.cloud.points.len());
    a.cloud
        .points
        .iter()
        .zip(&b.cloud.points)
        .map(|(p, q)| (p - q).amax())
        .fold(0.0, f64::max)
}

/// (format given to the writer, file name, largest point error in mm it may have): PCD, PTS and
/// PTX carry the values exactly (PTX's pose costs rounding); pye57 stores E57 coordinates in
/// single precision, metres: half a float32 step at 1–2 m is 6e-5 mm; LAS quantises to its
/// scale, 1e-7 m here, so half of 1e-4 mm; Open3D writes ascii PCD with 10 significant digits.
const FORMATS: [(&str, &str, f64); 10] = [
    ("e57", "e57", 6e-5),
    ("e57-pose", "E57", 6e-5),
    ("las", "las", 0.5e-4 + 1e-9),
    ("laz", "laz", 0.5e-4 + 1e-9),
    ("pcd-ascii", "pcd", 5e-7),
    ("pcd-binary", "pcd", 1e-9),
    ("pcd-compressed", "PCD", 1e-9),
    ("pcd-organised", "pcd", 1e-9),
    ("pts", "pts", 1e-9),
    ("ptx", "ptx", 1e-6),
];

/// One scan in every format reads as its PLY: the same points to the format's precision, the
/// invalid ones (organised PCD's NaN, PTX's empty returns) dropped and counted, the origin
/// the file records (E57 pose, PTX position, PCD viewpoint).
#[test]
fn every_format_reads_the_points_of_its_ply_twin() {
    let Some(py) = interop_python() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 2, 5, &[]);
    let ply = session.join("scans/0001.ply");
    let jobs: Vec<_> = FORMATS
        .iter()
        .map(|(fmt, ext, _)| (*fmt, ply.clone(), tmp.path().join(format!("{fmt}.{ext}"))))
        .collect();
    write(&py, "0.4,-0.2,1.1", &jobs);
    let twin = read(&ply, LengthUnit::Millimetre).unwrap();
    for ((fmt, _, tol), (_, _, path)) in FORMATS.iter().zip(&jobs) {
        let scan = read(path, LengthUnit::Millimetre).unwrap_or_else(|e| panic!("{fmt}: {e}"));
        let gap = max_gap(&twin, &scan);
        assert!(gap <= *tol, "{fmt}: points differ by up to {gap:e} mm");
        let (dropped, origin) = match *fmt {
            "pcd-organised" => (
                100 + (100 - twin.cloud.points.len() % 100) % 100,
                Some([400.0, -200.0, 1100.0]),
            ),
            "ptx" => (scan.dropped_invalid, Some([400.0, -200.0, 1100.0])),
            "e57-pose" => (0, Some([400.0, -200.0, 1100.0])),
            "e57" => (5, None),
            _ => (0, None),
        };
        assert_eq!(scan.dropped_invalid, dropped, "{fmt}");
        match (scan.origin, origin) {
            (Some(o), Some(e)) => assert!(
                (o - nalgebra::Point3::from(e)).norm() < 1e-9,
                "{fmt}: {o:?}"
            ),
            (o, e) => assert_eq!(o.is_some(), e.is_some(), "{fmt}: origin {o:?}"),
        }
    }
    // PTX: every seventh cell of the grid is an empty return, and they are all dropped
    let ptx = &jobs.iter().find(|j| j.0 == "ptx").unwrap().2;
    let cells: usize = std::fs::read_to_string(ptx)
        .unwrap()
        .lines()
        .skip(10)
        .count();
    assert_eq!(
        read(ptx, LengthUnit::Millimetre).unwrap().dropped_invalid,
        cells - twin.cloud.points.len()
    );
}

/// A session whose scans are in every format, mixed in one folder, gives each scan the centre
/// of its PLY twin and the same calibration; bad files of each kind are flagged in one line
/// naming the file and where in it, and the rest still calibrate.
#[test]
fn a_session_of_mixed_formats_calibrates_like_its_ply_twin() {
    let Some(py) = interop_python() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let session = simulate(tmp.path(), 14, 21, &[]);
    let twin = tmp.path().join("twin");
    copy_dir(&session, &twin);
    let mut scans: Vec<PathBuf> = std::fs::read_dir(twin.join("scans"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    scans.sort();
    let mut jobs = Vec::new();
    let mut tolerance = std::collections::BTreeMap::new();
    for (k, ply) in scans.iter().enumerate() {
        let (fmt, ext, tol) = FORMATS[k % FORMATS.len()];
        let stem = ply.file_stem().unwrap().to_str().unwrap().to_string();
        jobs.push((fmt, ply.clone(), ply.with_extension(ext)));
        tolerance.insert(stem, (fmt, tol));
    }
    // the scanner where the simulation had it, at the session's [scanner] origin
    write(&py, "0,0,0", &jobs);
    for ply in &scans {
        std::fs::remove_file(ply).unwrap();
    }
    let (a, b) = (tmp.path().join("out_ply"), tmp.path().join("out_twin"));
    run_ok(&run_args(&session, &a));
    run_ok(&run_args(&twin, &b));
    let (ma, mb) = (markers(&a), markers(&b));
    assert_eq!(ma.len(), mb.len());
    for (scan, (status, centre)) in &ma {
        let (fmt, tol) = tolerance[scan];
        let (twin_status, twin_centre) = &mb[scan];
        assert_eq!((status, fmt), (twin_status, fmt), "{scan}");
        let (p, q) = (centre.unwrap(), twin_centre.unwrap());
        let gap = (0..3).map(|k| (p[k] - q[k]).abs()).fold(0.0, f64::max);
        // a centre moves no more than the points do
        // the fit moves a centre by a few times the points' rounding (E57 from pye57: 1.1e-4 mm
        // for 6e-5 mm)
        assert!(
            gap <= 4.0 * tol,
            "{scan} ({fmt}): centres differ by {gap:e} mm"
        );
    }
    // the calibration: its fit and its held-out accuracy move by less than the centres did
    // (2e-6 and 3e-5 mm here, for centres that moved by up to 1.1e-4 mm)
    let rms = |out: &Path| -> [f64; 2] {
        let j: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("identification.json")).unwrap(),
        )
        .unwrap();
        [
            j["training"]["after"]["rms"].as_f64().unwrap(),
            j["accuracy"]["calibrated_rms"].as_f64().unwrap(),
        ]
    };
    let (ra, rb) = (rms(&a), rms(&b));
    eprintln!("PLY session: training rms, held-out rms {ra:?} mm; mixed formats {rb:?} mm");
    assert!(
        (0..2).all(|k| (ra[k] - rb[k]).abs() < 1e-4),
        "{ra:?} vs {rb:?}"
    );

    // bad files, each in place of one scan: two scans in one E57, a truncated E57, a LAS with an
    // absurd scale, a PCD whose header lies about its size
    let by = |fmt: &str| jobs.iter().find(|j| j.0 == fmt).unwrap().2.clone();
    let e57 = by("e57");
    write(
        &py,
        "0,0,0",
        &[(
            "e57-two",
            session.join(format!("scans/{}", file_name(&e57, "ply"))),
            e57.clone(),
        )],
    );
    let pose = by("e57-pose");
    let bytes = std::fs::read(&pose).unwrap();
    std::fs::write(&pose, &bytes[..bytes.len() / 2]).unwrap();
    let las = by("las");
    let mut bytes = std::fs::read(&las).unwrap();
    bytes[131..139].copy_from_slice(&1e12f64.to_le_bytes()); // LAS 1.2: the x scale factor
    std::fs::write(&las, bytes).unwrap();
    let pcd = by("pcd-binary");
    let text = std::fs::read(&pcd).unwrap();
    let at = text.windows(7).position(|w| w == b"POINTS ").unwrap();
    let mut lie = text[..at].to_vec();
    lie.extend(b"POINTS 99999\nDATA binary\n");
    let data_at = text
        .windows(12)
        .position(|w| w == b"DATA binary\n")
        .unwrap()
        + 12;
    lie.extend(&text[data_at..]);
    std::fs::write(&pcd, lie).unwrap();
    run_ok(&run_args(&twin, &b));
    let mb = markers(&b);
    let status = |p: &Path| mb[p.file_stem().unwrap().to_str().unwrap()].0.clone();
    assert_eq!(
        status(&e57),
        "unreadable E57: the E57 data3D list: holds 2 scans (scan 1, scan 2); a session takes one scan a file"
    );
    assert!(
        status(&pose).starts_with("unreadable E57: "),
        "{}",
        status(&pose)
    );
    assert_eq!(
        status(&las),
        "unreadable LAS: the LAS header's x scale factor: 1000000000000 (offset 0) is not a quantisation step: it must be positive and at most 1"
            .replace("(offset 0)", &format!("(offset {})", las_offset(&las)))
    );
    assert!(
        status(&pcd).starts_with("unreadable PCD: header field POINTS"),
        "{}",
        status(&pcd)
    );
    let ok = mb.values().filter(|(s, _)| s == "ok").count();
    assert_eq!(ok, ma.len() - 4);
}

fn file_name(p: &Path, ext: &str) -> String {
    p.with_extension(ext)
        .file_name()
        .unwrap()
        .to_str()
        .unwrap()
        .to_string()
}

/// The x offset of a LAS 1.2 file's header.
fn las_offset(p: &Path) -> f64 {
    let b = std::fs::read(p).unwrap();
    f64::from_le_bytes(b[155..163].try_into().unwrap())
}
