#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
mod ply_common;

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use ply_common::*;
use registration::{
    read_ply, read_ply_bytes, read_ply_bytes_with, write_ply_binary, LengthUnit, PlyErrorKind,
    PlyScalar, ReadPath,
};

const BUNNY: &str = "../../../shared/data/stanford-bunny";

fn bunny_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(BUNNY)
}

/// The shared bunny fixtures, or `None` (after saying so) when `../shared` is absent: a clone of
/// the project alone has no shared data; CI has it and `.ci/run` fails without it.
fn bunny_present(test: &str) -> bool {
    let present = bunny_dir().is_dir();
    if !present {
        eprintln!(
            "skipped: {test}: {} absent (the shared data beside the clone)",
            bunny_dir().display()
        );
    }
    present
}

fn bunny_files() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(bunny_dir())
        .expect("bunny fixtures present")
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "ply"))
        .collect();
    v.sort();
    v
}

/// Vertex count and first vertex line parsed from the file text, independently of the library.
fn bunny_header_facts(bytes: &[u8]) -> (usize, [f64; 3]) {
    let text = std::str::from_utf8(bytes).unwrap();
    let mut lines = text.lines();
    let mut count = None;
    for l in lines.by_ref() {
        let l = l.trim_end();
        if let Some(n) = l.strip_prefix("element vertex ") {
            count = Some(n.trim().parse().unwrap());
        }
        if l == "end_header" {
            break;
        }
    }
    let first: Vec<f64> = lines
        .next()
        .unwrap()
        .split_whitespace()
        .map(|t| t.parse().unwrap())
        .collect();
    (count.unwrap(), [first[0], first[1], first[2]])
}

#[test]
fn bunny_fixtures_read_with_header_vertex_counts_in_mm() {
    if !bunny_present("bunny_fixtures_read_with_header_vertex_counts_in_mm") {
        return;
    }
    let files = bunny_files();
    assert_eq!(files.len(), 8, "{files:?}");
    for f in &files {
        let bytes = std::fs::read(f).unwrap();
        let (count, first) = bunny_header_facts(&bytes);
        let read = read_ply(f, LengthUnit::Metre).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(read.header_vertex_count, count, "{}", f.display());
        assert_eq!(read.cloud.points.len(), count, "{}", f.display());
        assert_eq!(read.dropped_non_finite, 0);
        assert!(read.cloud.normals.is_none());
        let p0 = read.cloud.points[0];
        for k in 0..3 {
            // float32 in the file, metres → mm
            assert!(
                (p0[k] - first[k] * 1000.0).abs() < 1e-4,
                "{} {p0} {first:?}",
                f.display()
            );
        }
        // the bunny is ~0.15 m across
        let max = read
            .cloud
            .points
            .iter()
            .map(|p| p.coords.amax())
            .fold(0.0, f64::max);
        assert!(max > 50.0 && max < 300.0, "{max}");
    }
}

#[test]
fn bunny_library_path_and_binary_fast_path_agree() {
    if !bunny_present("bunny_library_path_and_binary_fast_path_agree") {
        return;
    }
    let f = bunny_dir().join("bun045.ply");
    let ascii = read_ply(&f, LengthUnit::Millimetre).unwrap();
    for scalar in [PlyScalar::F32, PlyScalar::F64] {
        let mut bin = Vec::new();
        write_ply_binary(&mut bin, &ascii.cloud.points, None, scalar).unwrap();
        let fast = read_ply_bytes_with(&bin, LengthUnit::Millimetre, ReadPath::Auto).unwrap();
        let lib = read_ply_bytes_with(&bin, LengthUnit::Millimetre, ReadPath::Library).unwrap();
        assert_eq!(fast.cloud, lib.cloud);
        // f32 in the ascii source: both binary encodings reproduce the points exactly
        assert_eq!(fast.cloud.points, ascii.cloud.points);
    }
}

fn layouts() -> Vec<(Enc, Ty, bool)> {
    let mut v = vec![];
    for enc in [Enc::Ascii, Enc::Le, Enc::Be] {
        for ty in [Ty::Float, Ty::Double, Ty::Int, Ty::Short, Ty::UChar] {
            for normals in [false, true] {
                v.push((enc, ty, normals));
            }
        }
    }
    v
}

fn vertex_with(ty: Ty, normals: bool, rows: Vec<Vec<f64>>) -> Element {
    let mut e = xyz_element(ty, rows);
    // an unrelated property between the coordinates and the normals
    e.props.push(Prop::Scalar("confidence", Ty::UChar));
    if normals {
        e.props.push(Prop::Scalar("nx", Ty::Float));
        e.props.push(Prop::Scalar("ny", Ty::Float));
        e.props.push(Prop::Scalar("nz", Ty::Float));
    }
    e
}

fn expected_value(ty: Ty, v: f64) -> f64 {
    match ty {
        Ty::Float => v as f32 as f64,
        Ty::Double => v,
        Ty::UChar => (v as u8) as f64,
        Ty::Short => (v as i16) as f64,
        _ => (v as i64) as f64,
    }
}

#[test]
fn all_encodings_and_scalar_types_read_the_same_values() {
    for (enc, ty, normals) in layouts() {
        let int = !matches!(ty, Ty::Float | Ty::Double);
        let mut rows = rows(57, 7, 11, int);
        if ty == Ty::UChar {
            for r in &mut rows {
                for v in r.iter_mut().take(3) {
                    *v = v.abs();
                }
            }
        }
        for r in &mut rows {
            r[3] = 7.0; // confidence
            for v in r.iter_mut().skip(4) {
                *v /= 100.0;
            }
        }
        let width = if normals { 7 } else { 4 };
        let rows: Vec<Vec<f64>> = rows.into_iter().map(|r| r[..width].to_vec()).collect();
        let mut b = PlyBuilder::new(enc).element(vertex_with(ty, normals, rows.clone()));
        b.comments.push("made by a test".into());
        let bytes = b.build();
        for path in [ReadPath::Auto, ReadPath::Library] {
            for unit in [LengthUnit::Millimetre, LengthUnit::Metre] {
                let read = read_ply_bytes_with(&bytes, unit, path)
                    .unwrap_or_else(|e| panic!("{enc:?} {ty:?} {normals}: {e}"));
                assert_eq!(read.header_vertex_count, rows.len());
                assert_eq!(read.cloud.points.len(), rows.len());
                for (p, r) in read.cloud.points.iter().zip(&rows) {
                    for k in 0..3 {
                        let want = expected_value(ty, r[k]) * unit.to_mm();
                        assert!(
                            (p[k] - want).abs() <= 1e-6 * want.abs().max(1.0),
                            "{enc:?} {ty:?} {p} {r:?}"
                        );
                    }
                }
                match (normals, &read.cloud.normals) {
                    (false, None) => {}
                    (true, Some(ns)) => {
                        assert_eq!(ns.len(), rows.len());
                        for (n, r) in ns.iter().zip(&rows) {
                            for k in 0..3 {
                                // normals are not scaled by the unit
                                assert!((n[k] - r[4 + k] as f32 as f64).abs() < 1e-6);
                            }
                        }
                    }
                    other => panic!("normals mismatch {other:?}"),
                }
            }
        }
    }
}

#[test]
fn fast_path_equals_library_path_on_binary_layouts() {
    for (enc, ty, normals) in layouts().into_iter().filter(|l| l.0 != Enc::Ascii) {
        let int = !matches!(ty, Ty::Float | Ty::Double);
        let rows: Vec<Vec<f64>> = rows(300, 7, 5, int)
            .into_iter()
            .map(|mut r| {
                r[3] = 1.0;
                r.truncate(if normals { 7 } else { 4 });
                r
            })
            .collect();
        let bytes = PlyBuilder::new(enc)
            .element(vertex_with(ty, normals, rows))
            .build();
        let a = read_ply_bytes_with(&bytes, LengthUnit::Metre, ReadPath::Auto).unwrap();
        let b = read_ply_bytes_with(&bytes, LengthUnit::Metre, ReadPath::Library).unwrap();
        assert_eq!(a.cloud, b.cloud, "{enc:?} {ty:?} {normals}");
        assert_eq!(a.dropped_non_finite, b.dropped_non_finite);
    }
}

#[test]
fn crlf_obj_info_comments_and_extra_elements_are_skipped() {
    let pts = rows(20, 3, 3, false);
    for enc in [Enc::Ascii, Enc::Le, Enc::Be] {
        let face_rows: Vec<Vec<f64>> = (0..5)
            .map(|i| vec![3.0, i as f64, i as f64 + 1.0, i as f64 + 2.0])
            .collect();
        let grid_rows: Vec<Vec<f64>> = (0..30)
            .map(|i| {
                if i % 3 == 0 {
                    vec![0.0]
                } else {
                    vec![1.0, i as f64]
                }
            })
            .collect();
        let mut b = PlyBuilder::new(enc)
            // an element with a list property BEFORE the vertex element
            .element(Element {
                name: "face",
                props: vec![Prop::List("vertex_indices", Ty::UChar, Ty::Int)],
                rows: face_rows,
            })
            .element(Element {
                name: "camera",
                props: vec![Prop::Scalar("f", Ty::Double), Prop::Scalar("k", Ty::Short)],
                rows: vec![vec![1.5, 2.0], vec![2.5, 3.0]],
            })
            .element(xyz_element(Ty::Float, pts.clone()))
            .element(Element {
                name: "range_grid",
                props: vec![Prop::List("vertex_indices", Ty::UChar, Ty::Int)],
                rows: grid_rows,
            });
        b.crlf = true;
        b.comments = vec!["a comment".into(), "".into()];
        b.obj_infos = vec!["is_cyberware_data 1".into(), "num_cols 512".into()];
        let bytes = b.build();
        for path in [ReadPath::Auto, ReadPath::Library] {
            let read = read_ply_bytes_with(&bytes, LengthUnit::Millimetre, path)
                .unwrap_or_else(|e| panic!("{enc:?}: {e}"));
            assert_eq!(read.cloud.points.len(), pts.len());
            for (p, r) in read.cloud.points.iter().zip(&pts) {
                assert_eq!(p.x, r[0] as f32 as f64);
                assert_eq!(p.z, r[2] as f32 as f64);
            }
        }
    }
}

#[test]
fn list_property_inside_the_vertex_element_is_skipped() {
    for enc in [Enc::Ascii, Enc::Le, Enc::Be] {
        let rows: Vec<Vec<f64>> = (0..10)
            .map(|i| {
                let mut r = vec![i as f64, 2.0 * i as f64];
                r.push((i % 3) as f64); // list length
                r.extend((0..i % 3).map(|k| k as f64));
                r.push(-(i as f64));
                r
            })
            .collect();
        let bytes = PlyBuilder::new(enc)
            .element(Element {
                name: "vertex",
                props: vec![
                    Prop::Scalar("x", Ty::Double),
                    Prop::Scalar("y", Ty::Double),
                    Prop::List("tags", Ty::UChar, Ty::UShort),
                    Prop::Scalar("z", Ty::Double),
                ],
                rows,
            })
            .build();
        let read = read_ply_bytes(&bytes, LengthUnit::Millimetre).unwrap();
        assert_eq!(read.cloud.points.len(), 10);
        for (i, p) in read.cloud.points.iter().enumerate() {
            assert_eq!(*p, Point3::new(i as f64, 2.0 * i as f64, -(i as f64)));
        }
    }
}

/// `rows` written as x, y, z in metres, in both byte orders and both float types, read by
/// both paths: `dropped` of them dropped as non-finite, the others `want` (mm), in order.
fn assert_non_finite_dropped(rows: &[Vec<f64>], dropped: usize, want: &[Point3<f64>]) {
    for enc in [Enc::Le, Enc::Be] {
        for ty in [Ty::Float, Ty::Double] {
            let bytes = PlyBuilder::new(enc)
                .element(xyz_element(ty, rows.to_vec()))
                .build();
            for path in [ReadPath::Auto, ReadPath::Library] {
                let read = read_ply_bytes_with(&bytes, LengthUnit::Metre, path).unwrap();
                assert_eq!(read.header_vertex_count, rows.len());
                assert_eq!(read.dropped_non_finite, dropped, "{enc:?} {ty:?} {path:?}");
                assert_eq!(read.cloud.points, want, "{enc:?} {ty:?} {path:?}");
            }
        }
    }
}

#[test]
fn non_finite_vertices_are_dropped_and_counted() {
    let rows = vec![
        vec![1.0, 2.0, 3.0],
        vec![f64::NAN, 0.0, 0.0],
        vec![4.0, f64::INFINITY, 5.0],
        vec![6.0, 7.0, f64::NEG_INFINITY],
        vec![8.0, 9.0, 10.0],
    ];
    assert_non_finite_dropped(
        &rows,
        3,
        &[
            Point3::new(1000.0, 2000.0, 3000.0),
            Point3::new(8000.0, 9000.0, 10000.0),
        ],
    );
}

#[test]
fn non_finite_vertices_among_many_are_dropped_where_they_are() {
    // (the fast path decodes 64 records at a time: bad ones first, last, at a chunk's ends,
    // two in one chunk, none in others; 200 records, not a multiple of 64)
    let bad = [0, 63, 64, 100, 101, 199];
    let rows: Vec<Vec<f64>> = (0..200)
        .map(|k| {
            let v = k as f64;
            let mut r = vec![v, v + 0.5, v + 0.25];
            if let Some(i) = bad.iter().position(|&b| b == k) {
                r[i % 3] = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][i % 3];
            }
            r
        })
        .collect();
    let want: Vec<Point3<f64>> = (0..200)
        .filter(|k| !bad.contains(k))
        .map(|k| {
            let v = k as f64;
            Point3::new(v, v + 0.5, v + 0.25) * 1000.0
        })
        .collect();
    assert_non_finite_dropped(&rows, bad.len(), &want);
}

fn err_kind(bytes: &[u8]) -> PlyErrorKind {
    match read_ply_bytes(bytes, LengthUnit::Millimetre) {
        Ok(r) => panic!("expected an error, read {} points", r.cloud.points.len()),
        Err(e) => e.kind,
    }
}

#[test]
fn bad_inputs_give_typed_errors() {
    assert!(matches!(err_kind(b""), PlyErrorKind::Empty));
    assert!(matches!(err_kind(b"hello world\n"), PlyErrorKind::NotPly));
    assert!(matches!(
        err_kind(b"plyx\nformat ascii 1.0\nend_header\n"),
        PlyErrorKind::NotPly
    ));
    assert!(matches!(
        err_kind(&[0xff, 0xfe, 0x00, 0x12]),
        PlyErrorKind::NotPly
    ));
    // no end_header
    assert!(matches!(
        err_kind(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"),
        PlyErrorKind::Header(_)
    ));
    // no format line
    assert!(matches!(
        err_kind(b"ply\nelement vertex 0\nproperty float x\nend_header\n"),
        PlyErrorKind::Header(_)
    ));
    // no vertex element
    assert!(matches!(
        err_kind(b"ply\nformat ascii 1.0\nelement face 0\nproperty float x\nend_header\n"),
        PlyErrorKind::NoVertexElement
    ));
    // missing y
    let bytes = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float z\nend_header\n1 2\n";
    assert!(matches!(
        err_kind(bytes),
        PlyErrorKind::MissingCoordinate("y")
    ));
    // x as a list
    let bytes = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty list uchar float x\nproperty float y\nproperty float z\nend_header\n1 1 2 3\n";
    assert!(matches!(err_kind(bytes), PlyErrorKind::ListCoordinate("x")));
    // garbage in an ascii payload
    let bytes = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n4 five 6\n";
    assert!(matches!(err_kind(bytes), PlyErrorKind::Payload(_)));
}

#[test]
fn truncated_and_overclaimed_payloads_are_rejected_without_allocating() {
    let pts = rows(100, 3, 9, false);
    for enc in [Enc::Ascii, Enc::Le, Enc::Be] {
        let full = PlyBuilder::new(enc)
            .element(xyz_element(Ty::Float, pts.clone()))
            .build();
        let header_len = PlyBuilder::new(enc)
            .element(xyz_element(Ty::Float, pts.clone()))
            .header()
            .len();
        // cut in the middle of the payload
        let cut = &full[..header_len + (full.len() - header_len) / 2];
        assert!(
            matches!(
                err_kind(cut),
                PlyErrorKind::Truncated(_) | PlyErrorKind::CountExceedsFile { .. }
            ),
            "{enc:?}"
        );
        // the library path reports the same class of error
        let lib = read_ply_bytes_with(cut, LengthUnit::Millimetre, ReadPath::Library);
        assert!(lib.is_err());
    }
    // a header that claims 10^15 vertices over 12 bytes of payload: refused up front
    for fmt in ["binary_little_endian", "binary_big_endian", "ascii"] {
        let mut bytes = format!(
            "ply\nformat {fmt} 1.0\nelement vertex 1000000000000000\nproperty float x\n\
             property float y\nproperty float z\nend_header\n"
        )
        .into_bytes();
        bytes.extend_from_slice(&[0u8; 12]);
        match err_kind(&bytes) {
            PlyErrorKind::CountExceedsFile {
                declared,
                available,
                ..
            } => {
                assert_eq!(declared, 1_000_000_000_000_000);
                assert_eq!(available, 12);
            }
            other => panic!("{fmt}: {other}"),
        }
    }
    // same for an element before the vertex element
    let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement face 999999999999\nproperty list uchar int vertex_indices\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
    bytes.extend_from_slice(&[0u8; 20]);
    assert!(matches!(
        err_kind(&bytes),
        PlyErrorKind::CountExceedsFile { .. }
    ));
}

#[test]
fn read_ply_error_names_the_file() {
    let dir = std::env::temp_dir().join(format!("registration-ply-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let missing = dir.join("no-such-scan.ply");
    let e = read_ply(&missing, LengthUnit::Millimetre).unwrap_err();
    assert!(matches!(e.kind, PlyErrorKind::Io(_)));
    assert!(e.to_string().contains("no-such-scan.ply"), "{e}");

    let bad = dir.join("0042.ply");
    std::fs::write(&bad, b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nproperty float y\nproperty float z\nend_header\n\0\0\0\0").unwrap();
    let e = read_ply(&bad, LengthUnit::Millimetre).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("0042.ply") && msg.contains("10"), "{msg}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn write_then_read_round_trips_points_and_normals() {
    let pts: Vec<Point3<f64>> = rows(1000, 3, 21, false)
        .into_iter()
        .map(|r| Point3::new(r[0], r[1], r[2]))
        .collect();
    let normals: Vec<Vector3<f64>> = pts.iter().map(|p| p.coords.normalize()).collect();
    for scalar in [PlyScalar::F32, PlyScalar::F64] {
        for with_normals in [false, true] {
            let mut bytes = Vec::new();
            write_ply_binary(
                &mut bytes,
                &pts,
                with_normals.then_some(&normals[..]),
                scalar,
            )
            .unwrap();
            let read = read_ply_bytes(&bytes, LengthUnit::Millimetre).unwrap();
            assert_eq!(read.cloud.points.len(), pts.len());
            let tol = if scalar == PlyScalar::F32 { 1e-5 } else { 0.0 };
            for (a, b) in read.cloud.points.iter().zip(&pts) {
                assert!((a - b).amax() <= tol * b.coords.amax().max(1.0), "{a} {b}");
            }
            assert_eq!(read.cloud.normals.is_some(), with_normals);
            if let Some(ns) = &read.cloud.normals {
                for (a, b) in ns.iter().zip(&normals) {
                    assert!((a - b).amax() <= tol.max(0.0) + 1e-7);
                }
            }
        }
    }
    let mut sink = Vec::new();
    assert!(write_ply_binary(&mut sink, &pts, Some(&normals[..10]), PlyScalar::F32).is_err());
}

#[test]
fn length_unit_parses_and_scales() {
    assert_eq!("mm".parse::<LengthUnit>().unwrap(), LengthUnit::Millimetre);
    assert_eq!("m".parse::<LengthUnit>().unwrap(), LengthUnit::Metre);
    // one parser for every reader (issue 12): robot.toml's units are the PLY reader's too
    assert_eq!("cm".parse::<LengthUnit>().unwrap().to_mm(), 10.0);
    assert_eq!("in".parse::<LengthUnit>().unwrap().to_mm(), 25.4);
    assert!("furlong".parse::<LengthUnit>().is_err());
    assert!("MM".parse::<LengthUnit>().is_err());
    assert_eq!(LengthUnit::Metre.to_mm(), 1000.0);
    assert_eq!(LengthUnit::Millimetre.to_mm(), 1.0);
    assert_eq!(LengthUnit::Metre.to_string(), "m");
}

#[test]
fn empty_vertex_element_reads_as_an_empty_cloud() {
    let bytes = b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    let read = read_ply_bytes(bytes, LengthUnit::Millimetre).unwrap();
    assert_eq!(read.header_vertex_count, 0);
    assert!(read.cloud.points.is_empty());
}

#[test]
fn ascii_nan_and_inf_tokens_are_dropped_and_counted() {
    let bytes = b"ply\r\nformat ascii 1.0\r\nelement vertex 5\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\nproperty list uchar int idx\r\nend_header\r\n\
1 2 3 0\r\nnan 0 0 1 7\r\n4 inf 5 0\r\n-6 7 -infinity 2 1 2\r\n8.5 9 10 0\r\n";
    let read = read_ply_bytes(bytes, LengthUnit::Millimetre).unwrap();
    assert_eq!(read.header_vertex_count, 5);
    assert_eq!(read.dropped_non_finite, 3);
    assert_eq!(
        read.cloud.points,
        vec![Point3::new(1.0, 2.0, 3.0), Point3::new(8.5, 9.0, 10.0)]
    );
    // a malformed token is still an error, with the library's message
    let bad = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 nan x\n";
    assert!(matches!(err_kind(bad), PlyErrorKind::Payload(_)));
}
