//! The readers of E57, LAS/LAZ, PCD, PTS and PTX: small files from the reference writers
//! (tests/fixtures/formats: pye57 on libE57Format, laspy with lazrs, made from tiny.ply by
//! crates/pipeline/tests/interop/write_formats.py) read as their PLY's points; and bounded-time
//! fuzzing with proptest (in CI with the normal tests): random bytes, and those files and
//! valid PCD/PTS/PTX truncated or bit-flipped. No reader may panic, and what one accepts holds
//! only finite points.
use proptest::prelude::*;
use registration::{read_ply_bytes, read_scan_bytes, LengthUnit, ScanFormat};

const TINY_PLY: &[u8] = include_bytes!("fixtures/formats/tiny.ply");
const TINY_E57: &[u8] = include_bytes!("fixtures/formats/tiny.e57");
const TWO_SCANS_E57: &[u8] = include_bytes!("fixtures/formats/two_scans.e57");
const TINY_LAS: &[u8] = include_bytes!("fixtures/formats/tiny.las");
const TINY_LAZ: &[u8] = include_bytes!("fixtures/formats/tiny.laz");

fn pcd(data: &str) -> Vec<u8> {
    let pts = [
        [1.0f32, 2.0, 3.0],
        [f32::NAN, 0.0, 0.0],
        [-0.5, 0.25, 8.0],
        [4.0, 5.0, 6.0],
    ];
    let mut b = format!(
        "VERSION 0.7\nFIELDS x y z i\nSIZE 4 4 4 2\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 2\n\
         VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA {data}\n"
    )
    .into_bytes();
    match data {
        "ascii" => {
            for p in pts {
                b.extend(format!("{} {} {} 7\n", p[0], p[1], p[2]).bytes());
            }
        }
        "binary" => {
            for p in pts {
                p.iter().for_each(|v| b.extend(v.to_le_bytes()));
                b.extend(7u16.to_le_bytes());
            }
        }
        _ => {
            let mut cols = Vec::new();
            for k in 0..3 {
                pts.iter().for_each(|p| cols.extend(p[k].to_le_bytes()));
            }
            pts.iter().for_each(|_| cols.extend(7u16.to_le_bytes()));
            // literal runs, then one back-reference (the last 4 bytes again would be wrong:
            // the data is exactly the columns)
            let mut packed = Vec::new();
            for chunk in cols.chunks(32) {
                packed.push(chunk.len() as u8 - 1);
                packed.extend(chunk);
            }
            b.extend((packed.len() as u32).to_le_bytes());
            b.extend((cols.len() as u32).to_le_bytes());
            b.extend(packed);
        }
    }
    b
}

const PTS: &[u8] = b"3\n1 2 3 -12 1 2 3\n4 5 6 0\nnan 1 1 0\n";
const PTX: &[u8] =
    b"2\n1\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n1 2 3 0.5\n0 0 0 0.5\n";

/// Every seed: its format and bytes.
fn seeds() -> Vec<(ScanFormat, Vec<u8>)> {
    vec![
        (ScanFormat::E57, TINY_E57.to_vec()),
        (ScanFormat::E57, TWO_SCANS_E57.to_vec()),
        (ScanFormat::Las, TINY_LAS.to_vec()),
        (ScanFormat::Las, TINY_LAZ.to_vec()),
        (ScanFormat::Pcd, pcd("ascii")),
        (ScanFormat::Pcd, pcd("binary")),
        (ScanFormat::Pcd, pcd("binary_compressed")),
        (ScanFormat::Pts, PTS.to_vec()),
        (ScanFormat::Ptx, PTX.to_vec()),
    ]
}

/// The pipeline's panic hook stays quiet while a guarded third-party decoder runs; so does
/// this one (the default hook would print each of their panics the reader turns into errors).
fn quiet_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !registration::in_foreign_decoder() {
                default(info);
            }
        }));
    });
}

/// Reads `bytes`: what is accepted holds only finite points; an error renders. The error's text.
fn check(format: ScanFormat, bytes: &[u8]) -> Option<String> {
    quiet_hook();
    match read_scan_bytes(format, bytes, LengthUnit::Millimetre) {
        Ok(scan) => {
            assert!(scan
                .cloud
                .points
                .iter()
                .chain(scan.origin.iter())
                .all(|p| p.coords.iter().all(|v| v.is_finite())));
            None
        }
        Err(e) => {
            let text = e.to_string();
            assert!(!text.is_empty());
            Some(text)
        }
    }
}

/// The reference writers' files read as the PLY they were made from (mm): pye57 stores single
/// precision metres (the points here are near 1 m: half a float32 step is 6e-5 mm), LAS 1e-7 m
/// steps (5e-5 mm); the five points pye57 was given as invalid are dropped; two scans in one
/// E57 are an error naming both.
#[test]
fn reference_writers_files_read_as_their_ply() {
    let ply = read_ply_bytes(TINY_PLY, LengthUnit::Millimetre)
        .unwrap()
        .cloud
        .points;
    for (format, bytes, tol, dropped) in [
        (ScanFormat::E57, TINY_E57, 6e-5, 5),
        (ScanFormat::Las, TINY_LAS, 5e-5 + 1e-9, 0),
        (ScanFormat::Las, TINY_LAZ, 5e-5 + 1e-9, 0),
    ] {
        let scan = read_scan_bytes(format, bytes, LengthUnit::Millimetre).unwrap();
        assert_eq!(scan.cloud.points.len(), ply.len(), "{format}");
        let gap = ply
            .iter()
            .zip(&scan.cloud.points)
            .map(|(p, q)| (p - q).amax())
            .fold(0.0, f64::max);
        assert!(gap <= tol, "{format}: {gap:e} mm");
        assert_eq!(
            (scan.dropped_invalid, scan.origin),
            (dropped, None),
            "{format}"
        );
    }
    // the unit is the file's: the session's is ignored
    let m = read_scan_bytes(ScanFormat::E57, TINY_E57, LengthUnit::Inch).unwrap();
    assert!((m.cloud.points[0] - ply[0]).amax() < 1e-4);
    let e = read_scan_bytes(ScanFormat::E57, TWO_SCANS_E57, LengthUnit::Millimetre).unwrap_err();
    assert_eq!(
        e.to_string(),
        "the E57 data3D list: holds 2 scans (scan 1, scan 2); a session takes one scan a file"
    );
    for (format, bytes) in seeds() {
        assert_eq!(check(format, &bytes).is_some(), bytes == TWO_SCANS_E57);
    }
}

/// A LAS header whose point count or scale cannot be: one line naming the field, before any
/// allocation of what it announces.
#[test]
fn las_headers_that_lie_are_named() {
    let mut b = TINY_LAS.to_vec();
    b[107..111].copy_from_slice(&4_000_000_000u32.to_le_bytes()); // legacy point count
    let e = read_scan_bytes(ScanFormat::Las, &b, LengthUnit::Millimetre).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("the LAS header's point count: announces"),
        "{e}"
    );
    for scale in [0.0, -1e-3, f64::NAN, 1e12] {
        let mut b = TINY_LAS.to_vec();
        b[139..147].copy_from_slice(&scale.to_le_bytes()); // y scale factor
        let e = read_scan_bytes(ScanFormat::Las, &b, LengthUnit::Millimetre).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("the LAS header's y scale factor: "),
            "{e}"
        );
    }
}

/// Every single bit flipped, one at a time, in the reference writers' E57, LAS and LAZ: each
/// file reads or is an error, never a panic or an abort; the `laz` decoder's own panics on
/// corrupt data (there are some) come back as the file's error.
#[test]
fn every_single_bit_flip_of_the_reference_files_is_read_or_named() {
    let mut decoder_failures = 0;
    for (format, bytes) in [
        (ScanFormat::E57, TINY_E57),
        (ScanFormat::Las, TINY_LAS),
        (ScanFormat::Las, TINY_LAZ),
    ] {
        let mut b = bytes.to_vec();
        for at in 0..b.len() {
            for bit in 0..8 {
                b[at] ^= 1 << bit;
                if let Some(e) = check(format, &b) {
                    decoder_failures += usize::from(e.contains("the decoder failed"));
                }
                b[at] ^= 1 << bit;
            }
        }
    }
    assert!(decoder_failures > 0);
    // a laszip record listing no items (laz would panic on it): named before decoding
    let mut b = TINY_LAZ.to_vec();
    b[313..315].copy_from_slice(&0u16.to_le_bytes());
    let e = read_scan_bytes(ScanFormat::Las, &b, LengthUnit::Millimetre).unwrap_err();
    assert_eq!(
        e.to_string(),
        "the LAZ laszip VLR: lists no compressed items"
    );
}

fn seed() -> impl Strategy<Value = (ScanFormat, Vec<u8>)> {
    proptest::sample::select(seeds())
}

fn format() -> impl Strategy<Value = ScanFormat> {
    proptest::sample::select(vec![
        ScanFormat::E57,
        ScanFormat::Las,
        ScanFormat::Pcd,
        ScanFormat::Pts,
        ScanFormat::Ptx,
    ])
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(format in format(), bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let _ = check(format, &bytes);
    }

    #[test]
    fn truncated_files_never_panic((format, bytes) in seed(), cut in 0.0f64..1.0) {
        let k = (bytes.len() as f64 * cut) as usize;
        let _ = check(format, &bytes[..k]);
    }

    #[test]
    fn bit_flipped_files_never_panic(
        (format, mut bytes) in seed(),
        flips in proptest::collection::vec((any::<prop::sample::Index>(), 0u8..8), 1..6)
    ) {
        for (i, bit) in flips {
            let at = i.index(bytes.len());
            bytes[at] ^= 1 << bit;
        }
        let _ = check(format, &bytes);
    }
}
