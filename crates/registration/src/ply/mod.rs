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
use std::io::{self, ErrorKind};
use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    ElementDef, Encoding, Header, PropertyAccess, PropertyAccessResult, PropertyType, ScalarType,
};

/// Length unit of the coordinates in a PLY file (session `[scanner] length_unit`): the one
/// length-unit parser of the workspace (`units`), the same names as robot.toml's `length_unit`.
pub use units::{LengthUnit, UnknownLengthUnit};

mod fixed;
mod header;
mod write;
use fixed::{decode_fixed, Accumulator};
pub(crate) use header::clean_message;
use header::{check_fits, fixed_record_size, scalar_size, starts_with_magic};
pub use write::{write_ply_binary, PlyScalar};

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

/// Where a vertex record's coordinates (and normals) are, for the fast path.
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
