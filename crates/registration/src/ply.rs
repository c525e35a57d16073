//! PLY point-cloud reading and writing.
//!
//! Reading goes through `ply-rs-bw` (header always; payload through a custom
//! [`PropertyAccess`] vertex struct, no per-vertex map), with a fast path for binary files whose
//! vertex records have a fixed size (no list properties): those are decoded straight from the
//! byte slice. Both paths give identical points (tested).
//!
//! Robustness rules: bad input never panics, and nothing is reserved on the word of the header
//! alone: every element read is first checked against the bytes actually present after the
//! header. Non-finite coordinates are dropped and counted, not propagated.
//!
//! Units: coordinates are scaled to millimetres on read ([`LengthUnit`]); normals are not scaled.

use std::fmt;
use std::io::{self, ErrorKind, Write};
use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    ElementDef, Encoding, Header, PropertyAccess, PropertyAccessResult, PropertyType, ScalarType,
};

/// Length unit of the coordinates in a PLY file (session `[scanner] length_unit`): the one
/// length-unit parser of the workspace (`units`), the same names as robot.toml's `length_unit`.
pub use units::{LengthUnit, UnknownLengthUnit};

/// Points (mm) and optional unit normals.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    /// The points, mm.
    pub points: Vec<Point3<f64>>,
    /// Present when the file has `nx`, `ny` and `nz`; same length as `points`.
    pub normals: Option<Vec<Vector3<f64>>>,
}

/// Result of reading a PLY file.
#[derive(Clone, Debug)]
pub struct PlyRead {
    /// The finite points read (and their normals).
    pub cloud: PointCloud,
    /// Vertex count declared by the header (= points read + `dropped_non_finite`).
    pub header_vertex_count: usize,
    /// Vertices dropped because a coordinate (or normal component) was NaN or infinite.
    pub dropped_non_finite: usize,
}

/// What is wrong with a PLY file.
#[derive(Debug, thiserror::Error)]
pub enum PlyErrorKind {
    #[error("cannot read: {0}")]
    /// the file could not be read
    Io(#[from] io::Error),
    #[error("empty file")]
    /// the file has no bytes
    Empty,
    #[error("not a PLY file (does not start with a 'ply' line)")]
    /// the first line is not `ply`
    NotPly,
    #[error("malformed header: {0}")]
    /// the header is malformed
    Header(String),
    #[error("no 'vertex' element in the header")]
    /// the header declares no `vertex` element
    NoVertexElement,
    #[error("vertex element has no '{0}' property")]
    /// the vertex element lacks `x`, `y` or `z`
    MissingCoordinate(&'static str),
    #[error("vertex property '{0}' is a list; coordinates must be scalars")]
    /// a coordinate is declared as a list
    ListCoordinate(&'static str),
    #[error(
        "header declares {declared} '{element}' records (at least {needed} bytes) but only \
         {available} bytes follow the header"
    )]
    /// an element count the bytes after the header could not hold
    CountExceedsFile {
        /// the element's name
        element: String,
        /// the count the header declares
        declared: usize,
        /// bytes that count needs
        needed: u128,
        /// bytes after the header
        available: usize,
    },
    #[error("truncated payload: {0}")]
    /// the payload ends before the declared elements
    Truncated(String),
    #[error("malformed payload: {0}")]
    /// the payload cannot be parsed
    Payload(String),
}

/// A PLY reading error; its Display names the file when there is one.
#[derive(Debug)]
pub struct PlyError {
    /// The file, when the error came from one.
    pub path: Option<PathBuf>,
    /// What went wrong.
    pub kind: PlyErrorKind,
}

impl fmt::Display for PlyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.path {
            Some(p) => write!(f, "{}: {}", p.display(), self.kind),
            None => write!(f, "{}", self.kind),
        }
    }
}

impl std::error::Error for PlyError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match &self.kind {
            PlyErrorKind::Io(e) => Some(e),
            _ => None,
        }
    }
}

impl From<PlyErrorKind> for PlyError {
    fn from(kind: PlyErrorKind) -> Self {
        PlyError { path: None, kind }
    }
}

/// Which payload reader to use; [`ReadPath::Auto`] is what [`read_ply_bytes`] does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReadPath {
    /// Fast path for fixed-size binary vertex records, `ply-rs-bw` otherwise.
    Auto,
    /// Always the `ply-rs-bw` `PropertyAccess` path (for tests and benchmarks).
    Library,
}

/// Reads a PLY file (ascii or binary) into millimetres. The error's Display names the file.
pub fn read_ply(path: &Path, unit: LengthUnit) -> Result<PlyRead, PlyError> {
    let with_path = |kind| PlyError {
        path: Some(path.to_path_buf()),
        kind,
    };
    let bytes = std::fs::read(path).map_err(|e| with_path(PlyErrorKind::Io(e)))?;
    read_ply_bytes(&bytes, unit).map_err(|e| with_path(e.kind))
}

/// Reads PLY bytes (ascii or binary) into millimetres.
pub fn read_ply_bytes(bytes: &[u8], unit: LengthUnit) -> Result<PlyRead, PlyError> {
    read_ply_bytes_with(bytes, unit, ReadPath::Auto)
}

/// [`read_ply_bytes`] with an explicit choice of payload reader.
pub fn read_ply_bytes_with(
    bytes: &[u8],
    unit: LengthUnit,
    path: ReadPath,
) -> Result<PlyRead, PlyError> {
    read_inner(bytes, unit, path).map_err(PlyError::from)
}

// ---------------------------------------------------------------------------------------------
// header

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

fn starts_with_magic(bytes: &[u8]) -> bool {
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

fn scalar_size(t: &ScalarType) -> usize {
    match t {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// Size of one binary record if it has no list property.
fn fixed_record_size(e: &ElementDef) -> Option<usize> {
    e.properties
        .values()
        .map(|p| match &p.data_type {
            PropertyType::Scalar(t) => Some(scalar_size(t)),
            PropertyType::List(..) => None,
        })
        .sum()
}

/// Fewest bytes one record can take in the payload (lists empty, ascii tokens one digit).
fn min_record_size(e: &ElementDef, encoding: Encoding) -> usize {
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

fn check_fits(e: &ElementDef, encoding: Encoding, available: usize) -> Result<(), PlyErrorKind> {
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

// ---------------------------------------------------------------------------------------------
// ply-rs element types

/// Vertex record filled by `ply-rs-bw` through typed setters (no map, no `Property` values).
#[derive(Clone, Copy, Debug, Default)]
struct VertexRecord {
    p: [f64; 3],
    n: [f64; 3],
}

impl VertexRecord {
    #[inline]
    fn put(&mut self, name: &str, v: f64) -> PropertyAccessResult {
        let slot = match name {
            "x" => &mut self.p[0],
            "y" => &mut self.p[1],
            "z" => &mut self.p[2],
            "nx" => &mut self.n[0],
            "ny" => &mut self.n[1],
            "nz" => &mut self.n[2],
            _ => return PropertyAccessResult::Ignored,
        };
        *slot = v;
        PropertyAccessResult::Set
    }
}

impl PropertyAccess for VertexRecord {
    fn new() -> Self {
        Self::default()
    }
    fn set_char(&mut self, name: &str, v: i8) -> PropertyAccessResult {
        self.put(name, f64::from(v))
    }
    fn set_uchar(&mut self, name: &str, v: u8) -> PropertyAccessResult {
        self.put(name, f64::from(v))
    }
    fn set_short(&mut self, name: &str, v: i16) -> PropertyAccessResult {
        self.put(name, f64::from(v))
    }
    fn set_ushort(&mut self, name: &str, v: u16) -> PropertyAccessResult {
        self.put(name, f64::from(v))
    }
    fn set_int(&mut self, name: &str, v: i32) -> PropertyAccessResult {
        self.put(name, f64::from(v))
    }
    fn set_uint(&mut self, name: &str, v: u32) -> PropertyAccessResult {
        self.put(name, f64::from(v))
    }
    fn set_float(&mut self, name: &str, v: f32) -> PropertyAccessResult {
        self.put(name, f64::from(v))
    }
    fn set_double(&mut self, name: &str, v: f64) -> PropertyAccessResult {
        self.put(name, v)
    }
}

/// Element type for elements we only step over (faces, `range_grid`, …).
struct Skip;

impl PropertyAccess for Skip {
    fn new() -> Self {
        Skip
    }
}

fn payload_error(e: ply_rs_bw::parser::ParseError) -> PlyErrorKind {
    let msg = clean_message(&e.to_string());
    if e.kind() == ErrorKind::UnexpectedEof {
        PlyErrorKind::Truncated(msg)
    } else {
        PlyErrorKind::Payload(msg)
    }
}

// ---------------------------------------------------------------------------------------------
// reading

struct Layout {
    /// (offset in record, type) of x, y, z
    xyz: [(usize, ScalarType); 3],
    normals: Option<[(usize, ScalarType); 3]>,
}

fn scalar_property(
    e: &ElementDef,
    name: &'static str,
) -> Result<Option<(usize, ScalarType)>, PlyErrorKind> {
    let mut offset = 0usize;
    for (k, p) in &e.properties {
        let size = match &p.data_type {
            PropertyType::Scalar(t) => {
                if k == name {
                    return Ok(Some((offset, t.clone())));
                }
                scalar_size(t)
            }
            PropertyType::List(..) => {
                if k == name {
                    return Err(PlyErrorKind::ListCoordinate(name));
                }
                0 // offsets are only used by the fixed-size fast path
            }
        };
        offset += size;
    }
    Ok(None)
}

fn layout(e: &ElementDef) -> Result<Layout, PlyErrorKind> {
    let mut xyz = Vec::with_capacity(3);
    for name in ["x", "y", "z"] {
        xyz.push(scalar_property(e, name)?.ok_or(PlyErrorKind::MissingCoordinate(name))?);
    }
    let mut n = Vec::with_capacity(3);
    for name in ["nx", "ny", "nz"] {
        match scalar_property(e, name) {
            Ok(Some(v)) => n.push(v),
            _ => break,
        }
    }
    let arr = |v: Vec<(usize, ScalarType)>| -> [(usize, ScalarType); 3] {
        let mut it = v.into_iter();
        let mut next = || it.next().unwrap_or((0, ScalarType::Float));
        [next(), next(), next()]
    };
    let normals = if n.len() == 3 { Some(arr(n)) } else { None };
    Ok(Layout {
        xyz: arr(xyz),
        normals,
    })
}

fn read_inner(bytes: &[u8], unit: LengthUnit, path: ReadPath) -> Result<PlyRead, PlyErrorKind> {
    if bytes.is_empty() {
        return Err(PlyErrorKind::Empty);
    }
    if !starts_with_magic(bytes) {
        return Err(PlyErrorKind::NotPly);
    }
    let mut reader = Reader::new(bytes);
    let header: Header = Parser::<Skip>::new()
        .read_header(&mut reader)
        .map_err(|e| PlyErrorKind::Header(clean_message(&e.to_string())))?;
    let mut offset = bytes.len() - reader.get_ref().len();

    let vertex_index = header
        .elements
        .get_index_of("vertex")
        .ok_or(PlyErrorKind::NoVertexElement)?;
    let vertex = &header.elements[vertex_index];
    let lay = layout(vertex)?;

    // step over the elements before the vertex element
    for (_, e) in header.elements.iter().take(vertex_index) {
        let available = bytes.len() - offset;
        check_fits(e, header.encoding, available)?;
        match (header.encoding, fixed_record_size(e)) {
            (Encoding::Ascii, _) | (_, None) => {
                let mut r = Reader::new(&bytes[offset..]);
                Parser::<Skip>::new()
                    .read_payload_for_element(&mut r, e, &header)
                    .map_err(payload_error)?;
                offset = bytes.len() - r.get_ref().len();
            }
            (_, Some(size)) => offset += e.count * size, // fits: checked above
        }
    }

    let available = bytes.len() - offset;
    check_fits(vertex, header.encoding, available)?;
    let payload = &bytes[offset..];
    let scale = unit.to_mm();

    let fixed = fixed_record_size(vertex);
    let out = match (header.encoding, fixed, path) {
        (Encoding::BinaryLittleEndian, Some(size), ReadPath::Auto) => {
            decode_fixed::<false>(payload, vertex.count, size, &lay, scale)
        }
        (Encoding::BinaryBigEndian, Some(size), ReadPath::Auto) => {
            decode_fixed::<true>(payload, vertex.count, size, &lay, scale)
        }
        _ => {
            let mut r = Reader::new(payload);
            let records = match Parser::<VertexRecord>::new()
                .read_payload_for_element(&mut r, vertex, &header)
                .map_err(payload_error)
            {
                Ok(records) => records,
                // ply-rs-bw's ascii grammar has no `nan`/`inf` tokens (which writers such as
                // printf("%g") produce): re-read such a payload with a plain tokenizer, so that
                // those vertices are dropped and counted like binary ones
                Err(PlyErrorKind::Payload(msg)) if header.encoding == Encoding::Ascii => {
                    read_ascii_lenient(payload, vertex).ok_or(PlyErrorKind::Payload(msg))?
                }
                Err(e) => return Err(e),
            };
            let has_normals = lay.normals.is_some();
            let mut acc = Accumulator::new(records.len(), has_normals, scale);
            for rec in &records {
                acc.push(rec.p, has_normals.then_some(rec.n));
            }
            acc
        }
    };
    Ok(out.finish(vertex.count))
}

/// Ascii vertex records split on whitespace and parsed with `f64::from_str` (which knows
/// `nan`, `inf`, `infinity`). None if a record is malformed.
fn read_ascii_lenient(payload: &[u8], vertex: &ElementDef) -> Option<Vec<VertexRecord>> {
    let mut out = Vec::with_capacity(vertex.count.min(payload.len() / 2 + 1));
    let mut lines = payload.split(|&b| b == b'\n');
    for _ in 0..vertex.count {
        let line = std::str::from_utf8(lines.next()?).ok()?;
        let mut tokens = line.split_ascii_whitespace();
        let mut rec = VertexRecord::default();
        for (name, p) in &vertex.properties {
            match &p.data_type {
                PropertyType::Scalar(_) => {
                    let v: f64 = tokens.next()?.parse().ok()?;
                    rec.put(name, v);
                }
                PropertyType::List(..) => {
                    let n: usize = tokens.next()?.parse().ok()?;
                    for _ in 0..n {
                        tokens.next()?;
                    }
                }
            }
        }
        out.push(rec);
    }
    Some(out)
}

struct Accumulator {
    points: Vec<Point3<f64>>,
    normals: Option<Vec<Vector3<f64>>>,
    dropped: usize,
    scale: f64,
}

impl Accumulator {
    fn new(capacity: usize, has_normals: bool, scale: f64) -> Self {
        Accumulator {
            points: Vec::with_capacity(capacity),
            normals: has_normals.then(|| Vec::with_capacity(capacity)),
            dropped: 0,
            scale,
        }
    }

    #[inline]
    fn push(&mut self, p: [f64; 3], n: Option<[f64; 3]>) {
        let finite =
            p.iter().all(|v| v.is_finite()) && n.is_none_or(|n| n.iter().all(|v| v.is_finite()));
        if !finite {
            self.dropped += 1;
            return;
        }
        self.points.push(Point3::new(
            p[0] * self.scale,
            p[1] * self.scale,
            p[2] * self.scale,
        ));
        if let (Some(ns), Some(n)) = (self.normals.as_mut(), n) {
            ns.push(Vector3::new(n[0], n[1], n[2]));
        }
    }

    fn finish(self, header_vertex_count: usize) -> PlyRead {
        PlyRead {
            cloud: PointCloud {
                points: self.points,
                normals: self.normals,
            },
            header_vertex_count,
            dropped_non_finite: self.dropped,
        }
    }
}

#[inline(always)]
fn field<const BE: bool>(rec: &[u8], off: usize, t: &ScalarType) -> f64 {
    macro_rules! num {
        ($ty:ty, $n:expr) => {{
            let mut b = [0u8; $n];
            b.copy_from_slice(&rec[off..off + $n]);
            let v = if BE {
                <$ty>::from_be_bytes(b)
            } else {
                <$ty>::from_le_bytes(b)
            };
            f64::from(v)
        }};
    }
    match t {
        ScalarType::Char => f64::from(rec[off] as i8),
        ScalarType::UChar => f64::from(rec[off]),
        ScalarType::Short => num!(i16, 2),
        ScalarType::UShort => num!(u16, 2),
        ScalarType::Int => num!(i32, 4),
        ScalarType::UInt => num!(u32, 4),
        ScalarType::Float => num!(f32, 4),
        ScalarType::Double => num!(f64, 8),
    }
}

/// Fast path: fixed-size binary records decoded from the slice. The caller checked that
/// `count * size <= payload.len()`.
fn decode_fixed<const BE: bool>(
    payload: &[u8],
    count: usize,
    size: usize,
    lay: &Layout,
    scale: f64,
) -> Accumulator {
    let [(ox, tx), (oy, ty), (oz, tz)] = &lay.xyz;
    // common layouts: the three coordinates share a float type; one monomorphic loop each
    if tx == ty && ty == tz {
        match (tx, BE) {
            (ScalarType::Float, false) => {
                return decode_same::<BE, _, _>(payload, count, size, lay, scale, |b| {
                    f32::from_le_bytes(b).into()
                })
            }
            (ScalarType::Float, true) => {
                return decode_same::<BE, _, _>(payload, count, size, lay, scale, |b| {
                    f32::from_be_bytes(b).into()
                })
            }
            (ScalarType::Double, false) => {
                return decode_same::<BE, _, _>(
                    payload,
                    count,
                    size,
                    lay,
                    scale,
                    f64::from_le_bytes,
                )
            }
            (ScalarType::Double, true) => {
                return decode_same::<BE, _, _>(
                    payload,
                    count,
                    size,
                    lay,
                    scale,
                    f64::from_be_bytes,
                )
            }
            _ => {}
        }
    }
    let mut acc = Accumulator::new(count, lay.normals.is_some(), scale);
    for rec in payload.chunks_exact(size).take(count) {
        let p = [
            field::<BE>(rec, *ox, tx),
            field::<BE>(rec, *oy, ty),
            field::<BE>(rec, *oz, tz),
        ];
        let n = lay.normals.as_ref().map(|[(a, ta), (b, tb), (c, tc)]| {
            [
                field::<BE>(rec, *a, ta),
                field::<BE>(rec, *b, tb),
                field::<BE>(rec, *c, tc),
            ]
        });
        acc.push(p, n);
    }
    acc
}

/// [`decode_fixed`] for coordinates of one scalar type of `N` bytes.
#[inline(always)]
fn decode_same<const BE: bool, const N: usize, F: Fn([u8; N]) -> f64>(
    payload: &[u8],
    count: usize,
    size: usize,
    lay: &Layout,
    scale: f64,
    conv: F,
) -> Accumulator {
    let mut acc = Accumulator::new(count, lay.normals.is_some(), scale);
    let [(ox, _), (oy, _), (oz, _)] = lay.xyz;
    let get = |rec: &[u8], off: usize| -> f64 {
        let mut b = [0u8; N];
        b.copy_from_slice(&rec[off..off + N]);
        conv(b)
    };
    match &lay.normals {
        None => {
            for rec in payload.chunks_exact(size).take(count) {
                acc.push([get(rec, ox), get(rec, oy), get(rec, oz)], None);
            }
        }
        Some([(a, ta), (b, tb), (c, tc)]) => {
            for rec in payload.chunks_exact(size).take(count) {
                let n = [
                    field::<BE>(rec, *a, ta),
                    field::<BE>(rec, *b, tb),
                    field::<BE>(rec, *c, tc),
                ];
                acc.push([get(rec, ox), get(rec, oy), get(rec, oz)], Some(n));
            }
        }
    }
    acc
}

// ---------------------------------------------------------------------------------------------
// writing

/// Scalar type of the coordinates written by [`write_ply_binary`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyScalar {
    /// 4-byte floats
    F32,
    /// 8-byte floats
    F64,
}

/// Writes points (and optional normals) as a `binary_little_endian` PLY with one `vertex`
/// element of `x y z [nx ny nz]`. Coordinates are written as given (no unit conversion).
pub fn write_ply_binary<W: Write>(
    w: &mut W,
    points: &[Point3<f64>],
    normals: Option<&[Vector3<f64>]>,
    scalar: PlyScalar,
) -> io::Result<()> {
    if let Some(n) = normals {
        if n.len() != points.len() {
            return Err(io::Error::new(
                ErrorKind::InvalidInput,
                format!("{} normals for {} points", n.len(), points.len()),
            ));
        }
    }
    let tname = match scalar {
        PlyScalar::F32 => "float",
        PlyScalar::F64 => "double",
    };
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by registration\n\
         element vertex {}\nproperty {tname} x\nproperty {tname} y\nproperty {tname} z\n",
        points.len()
    );
    if normals.is_some() {
        header.push_str(&format!(
            "property {tname} nx\nproperty {tname} ny\nproperty {tname} nz\n"
        ));
    }
    header.push_str("end_header\n");
    w.write_all(header.as_bytes())?;

    let mut buf: Vec<u8> = Vec::with_capacity(1 << 16);
    let put = |buf: &mut Vec<u8>, v: f64| match scalar {
        PlyScalar::F32 => buf.extend_from_slice(&(v as f32).to_le_bytes()),
        PlyScalar::F64 => buf.extend_from_slice(&v.to_le_bytes()),
    };
    for (i, p) in points.iter().enumerate() {
        for v in p.coords.iter() {
            put(&mut buf, *v);
        }
        if let Some(n) = normals {
            for v in n[i].iter() {
                put(&mut buf, *v);
            }
        }
        if buf.len() >= (1 << 16) - 64 {
            w.write_all(&buf)?;
            buf.clear();
        }
    }
    w.write_all(&buf)?;
    Ok(())
}
