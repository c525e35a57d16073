//! Bounded-time fuzzing of the PLY reader with proptest (runs in CI with the normal tests):
//! random bytes, and valid files of random layout that are then truncated, bit-flipped or have
//! header lines replaced. The reader must never panic, and whatever it accepts must be
//! consistent with its header and with the bytes present.

mod ply_common;

use ply_common::*;
use proptest::prelude::*;
use registration::{read_ply_bytes_with, LengthUnit, ReadPath};

fn check(bytes: &[u8]) {
    let auto = read_ply_bytes_with(bytes, LengthUnit::Metre, ReadPath::Auto);
    let lib = read_ply_bytes_with(bytes, LengthUnit::Metre, ReadPath::Library);
    for r in [&auto, &lib].into_iter().flatten() {
        assert_eq!(
            r.cloud.points.len() + r.dropped_non_finite,
            r.header_vertex_count
        );
        // never more vertices than the payload can hold (a vertex takes at least 2 bytes)
        assert!(r.header_vertex_count <= bytes.len() / 2 + 1);
        assert!(r
            .cloud
            .points
            .iter()
            .all(|p| p.coords.iter().all(|v| v.is_finite())));
        if let Some(n) = &r.cloud.normals {
            assert_eq!(n.len(), r.cloud.points.len());
        }
    }
    if let (Ok(a), Ok(b)) = (&auto, &lib) {
        assert_eq!(a.cloud, b.cloud);
        assert_eq!(a.dropped_non_finite, b.dropped_non_finite);
    }
    // errors render without panicking
    for e in [&auto, &lib].into_iter().filter_map(|r| r.as_ref().err()) {
        assert!(!e.to_string().is_empty());
    }
}

fn ty() -> impl Strategy<Value = Ty> {
    prop_oneof![
        Just(Ty::Char),
        Just(Ty::UChar),
        Just(Ty::Short),
        Just(Ty::UShort),
        Just(Ty::Int),
        Just(Ty::UInt),
        Just(Ty::Float),
        Just(Ty::Double),
    ]
}

fn enc() -> impl Strategy<Value = Enc> {
    prop_oneof![Just(Enc::Ascii), Just(Enc::Le), Just(Enc::Be)]
}

prop_compose! {
    fn valid_ply()(enc in enc(), cty in ty(), ety in ty(), n in 0usize..40, extra in any::<bool>(),
                   face_first in any::<bool>(), normals in any::<bool>(), crlf in any::<bool>(),
                   seed in any::<u64>()) -> (Vec<u8>, usize) {
        let width = 3 + usize::from(extra) + if normals { 3 } else { 0 };
        let mut rows = rows(n, width, seed, true);
        for r in &mut rows {
            for v in r.iter_mut() {
                *v = v.abs() % 100.0; // fits every integer type
            }
        }
        let mut props = vec![Prop::Scalar("x", cty), Prop::Scalar("y", cty), Prop::Scalar("z", cty)];
        if extra {
            props.push(Prop::Scalar("intensity", ety));
        }
        if normals {
            props.extend([Prop::Scalar("nx", ety), Prop::Scalar("ny", ety), Prop::Scalar("nz", ety)]);
        }
        let face = Element {
            name: "face",
            props: vec![Prop::List("vertex_indices", Ty::UChar, Ty::Int)],
            rows: (0..n / 3).map(|i| vec![3.0, i as f64, 1.0, 2.0]).collect(),
        };
        let vertex = Element { name: "vertex", props, rows };
        let mut b = PlyBuilder::new(enc);
        b.crlf = crlf;
        b.comments.push("fuzz".into());
        if face_first {
            b = b.element(face).element(vertex);
        } else {
            b = b.element(vertex).element(face);
        }
        (b.build(), n)
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        check(&bytes);
    }

    #[test]
    fn random_bytes_after_a_plausible_header_never_panic(
        enc in enc(), count in 0u64..2_000_000_000_000, tail in proptest::collection::vec(any::<u8>(), 0..300)
    ) {
        let fmt = match enc { Enc::Ascii => "ascii", Enc::Le => "binary_little_endian", Enc::Be => "binary_big_endian" };
        let mut bytes = format!(
            "ply\nformat {fmt} 1.0\nelement vertex {count}\nproperty double x\nproperty float y\n\
             property float z\nproperty list uchar int idx\nend_header\n").into_bytes();
        bytes.extend(tail);
        check(&bytes);
    }

    #[test]
    fn valid_files_read_back_their_vertex_count((bytes, n) in valid_ply()) {
        for path in [ReadPath::Auto, ReadPath::Library] {
            let r = read_ply_bytes_with(&bytes, LengthUnit::Millimetre, path);
            let r = r.map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert_eq!(r.header_vertex_count, n);
            prop_assert_eq!(r.cloud.points.len(), n);
        }
    }

    #[test]
    fn truncated_files_never_panic((bytes, _) in valid_ply(), cut in 0.0f64..1.0) {
        let k = (bytes.len() as f64 * cut) as usize;
        check(&bytes[..k]);
    }

    #[test]
    fn bit_flipped_files_never_panic(
        (mut bytes, _) in valid_ply(), flips in proptest::collection::vec((any::<prop::sample::Index>(), 0u8..8), 1..6)
    ) {
        for (i, bit) in flips {
            if !bytes.is_empty() {
                let at = i.index(bytes.len());
                bytes[at] ^= 1 << bit;
            }
        }
        check(&bytes);
    }

    #[test]
    fn header_line_mutations_never_panic(
        (bytes, _) in valid_ply(), line in 0usize..12,
        replacement in prop_oneof![
            Just(String::new()),
            Just("element vertex 99999999999999999999".to_string()),
            Just("element vertex 18446744073709551615".to_string()),
            Just("element face 4294967296".to_string()),
            Just("property list uint double x".to_string()),
            Just("property float x".to_string()),
            Just("format binary_big_endian 1.0".to_string()),
            Just("format ascii 1.0".to_string()),
            Just("end_header".to_string()),
            "[ -~]{0,30}",
        ]
    ) {
        let Some(end) = bytes.windows(10).position(|w| w == b"end_header") else { return Ok(()) };
        let header = String::from_utf8_lossy(&bytes[..end]).to_string();
        let mut lines: Vec<String> = header.lines().map(str::to_string).collect();
        let l = line % lines.len().max(1);
        if l < lines.len() {
            lines[l] = replacement;
        }
        let mut out = lines.join("\n").into_bytes();
        out.push(b'\n');
        out.extend_from_slice(&bytes[end..]);
        check(&out);
    }
}
