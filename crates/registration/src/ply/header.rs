//! The PLY header: the magic line, record sizes, and the check that each element's count fits in
//! the bytes after the header (nothing is reserved on the header's word alone).
use ply_rs_bw::ply::{ElementDef, Encoding, PropertyType, ScalarType};

use super::PlyErrorKind;

/// A message on one line and at most 200 bytes (cut with `…`), for errors that quote a library.
pub(crate) fn clean_message(msg: &str) -> String {
    let mut s: String = msg.split_whitespace().collect::<Vec<_>>().join(" ");
    if s.len() > 200 {
        let mut cut = 200;
        while !s.is_char_boundary(cut) {
            cut -= 1;
        }
        s.truncate(cut);
        s.push('…');
    }
    s
}

pub(super) fn starts_with_magic(bytes: &[u8]) -> bool {
    let Some(rest) = bytes.strip_prefix(b"ply") else {
        return false;
    };
    let rest = {
        let n = rest
            .iter()
            .take_while(|&&b| b == b' ' || b == b'\t')
            .count();
        &rest[n..]
    };
    matches!(rest.first(), Some(b'\n' | b'\r'))
}

pub(super) fn scalar_size(t: &ScalarType) -> usize {
    match t {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// Size of one binary record if it has no list property.
pub(super) fn fixed_record_size(e: &ElementDef) -> Option<usize> {
    e.properties
        .values()
        .map(|p| match &p.data_type {
            PropertyType::Scalar(t) => Some(scalar_size(t)),
            PropertyType::List(..) => None,
        })
        .sum()
}

/// Fewest bytes one record can take in the payload (lists empty, ascii tokens one digit).
pub(super) fn min_record_size(e: &ElementDef, encoding: Encoding) -> usize {
    match encoding {
        Encoding::Ascii => (2 * e.properties.len()).max(1),
        _ => e
            .properties
            .values()
            .map(|p| match &p.data_type {
                PropertyType::Scalar(t) => scalar_size(t),
                PropertyType::List(count, _) => scalar_size(count),
            })
            .sum(),
    }
}

pub(super) fn check_fits(
    e: &ElementDef,
    encoding: Encoding,
    available: usize,
) -> Result<(), PlyErrorKind> {
    let needed = e.count as u128 * min_record_size(e, encoding) as u128;
    // an ascii payload may lack the final line break
    let slack = u128::from(encoding == Encoding::Ascii && e.count > 0);
    if needed > available as u128 + slack {
        return Err(PlyErrorKind::CountExceedsFile {
            element: e.name.clone(),
            declared: e.count,
            needed,
            available,
        });
    }
    Ok(())
}
