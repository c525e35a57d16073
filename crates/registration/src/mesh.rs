//! Triangle meshes of markers (CAD): STL (binary or ASCII) and PLY with a `face` element, read
//! into an indexed [`Mesh`] in millimetres, made into a parry [`TriMesh`] (its BVH answers the
//! point-to-surface queries of the final template fit, and the ray casts of the simulator), and
//! sampled evenly over its surface for the coarse stages (kd-tree ICP and point-pair features).

use std::collections::HashMap;
use std::io::Write;

use nalgebra::{Point3, Vector3};
use parry3d_f64::shape::{TriMesh, TriMeshFlags};
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{DefaultElement, Property};

use crate::ply::LengthUnit;

/// An indexed triangle mesh (mm).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// The vertices, mm (welded: each position once).
    pub vertices: Vec<Point3<f64>>,
    /// The triangles, as indices into `vertices`.
    pub triangles: Vec<[u32; 3]>,
}

/// Why a mesh file was refused; the message names the part of the file at fault.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum MeshError {
    #[error("not a mesh: neither a PLY with faces nor an STL file")]
    /// neither a PLY with faces nor an STL
    UnknownFormat,
    #[error("STL: {0}")]
    /// an STL file is malformed
    Stl(String),
    #[error("PLY mesh: {0}")]
    /// a PLY mesh is malformed
    Ply(String),
    #[error("face {face}: vertex index {index} is out of range ({vertices} vertices)")]
    /// a face names a vertex that does not exist
    BadIndex {
        /// the face, 0-based
        face: usize,
        /// the index given
        index: i64,
        /// vertices in the file
        vertices: usize,
    },
    #[error("vertex {0}: coordinate is not finite")]
    /// a vertex coordinate is NaN or infinite
    NonFinite(usize),
    #[error("the mesh has no triangle of non-zero area")]
    /// no triangle has a non-zero area
    Empty,
    #[error("a PLY without faces: a point cloud, not a mesh")]
    /// a PLY with vertices but no faces
    NoFaces,
    #[error("not a usable triangle mesh: {0}")]
    /// parry refused the triangles
    Invalid(String),
}

impl Mesh {
    /// Reads a binary or ASCII STL, or a PLY with a `face` element, scaling coordinates from
    /// `unit` to mm. Degenerate triangles (zero area) are dropped.
    pub fn from_bytes(bytes: &[u8], unit: LengthUnit) -> Result<Mesh, MeshError> {
        let mut mesh = if bytes.starts_with(b"ply") {
            read_ply_mesh(bytes)?
        } else if is_binary_stl(bytes) {
            read_stl_binary(bytes)?
        } else if bytes.trim_ascii_start().starts_with(b"solid") {
            read_stl_ascii(bytes)?
        } else {
            return Err(MeshError::UnknownFormat);
        };
        let s = unit.to_mm();
        for (i, v) in mesh.vertices.iter_mut().enumerate() {
            if !v.coords.iter().all(|c| c.is_finite()) {
                return Err(MeshError::NonFinite(i));
            }
            *v *= s;
        }
        let n = mesh.vertices.len();
        for (face, t) in mesh.triangles.iter().enumerate() {
            if let Some(&bad) = t.iter().find(|&&i| i as usize >= n) {
                return Err(MeshError::BadIndex {
                    face,
                    index: bad.into(),
                    vertices: n,
                });
            }
        }
        let verts = &mesh.vertices;
        mesh.triangles.retain(|t| area(verts, t) > 0.0);
        if mesh.triangles.is_empty() {
            return Err(MeshError::Empty);
        }
        Ok(mesh)
    }

    /// The mesh as a parry shape (BVH built once).
    pub fn trimesh(&self) -> Result<TriMesh, MeshError> {
        TriMesh::with_flags(
            self.vertices.clone(),
            self.triangles.clone(),
            TriMeshFlags::empty(),
        )
        .map_err(|e| MeshError::Invalid(e.to_string()))
    }

    /// Total surface area (mm²).
    pub fn area(&self) -> f64 {
        self.triangles.iter().map(|t| area(&self.vertices, t)).sum()
    }

    /// Points spread evenly over the surface, about one per `spacing²` of area, with the
    /// normal of their triangle (by the winding). Deterministic: each triangle gets its share
    /// of the running total (no triangle is skipped for being small when its neighbours carry
    /// the remainder), placed on a low-discrepancy (R2) sequence folded into the triangle.
    pub fn sample_surface(&self, spacing: f64) -> (Vec<Point3<f64>>, Vec<Vector3<f64>>) {
        let per_area = 1.0 / (spacing * spacing).max(1e-12);
        let (mut pts, mut nrm) = (Vec::new(), Vec::new());
        let mut carry = 0.0;
        let (a1, a2) = (0.754_877_666_246_692_7, 0.569_840_290_998_053_2); // R2 (plastic number)
        let mut k = 0u64;
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| self.vertices[i as usize]);
            let cross = (b - a).cross(&(c - a));
            let ar = 0.5 * cross.norm();
            if ar <= 0.0 {
                continue;
            }
            let n = cross / (2.0 * ar);
            carry += ar * per_area;
            while carry >= 1.0 {
                carry -= 1.0;
                k += 1;
                let (mut u, mut v) = ((k as f64 * a1).fract(), (k as f64 * a2).fract());
                if u + v > 1.0 {
                    (u, v) = (1.0 - u, 1.0 - v);
                }
                pts.push(a + (b - a) * u + (c - a) * v);
                nrm.push(n);
            }
        }
        (pts, nrm)
    }

    /// Writes the mesh as a binary STL (f32 coordinates, mm).
    pub fn write_stl_binary<W: Write>(&self, w: &mut W) -> std::io::Result<()> {
        let mut header = [0u8; 80];
        header[..17].copy_from_slice(b"registration mesh");
        w.write_all(&header)?;
        w.write_all(&(self.triangles.len() as u32).to_le_bytes())?;
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| self.vertices[i as usize]);
            let n = (b - a)
                .cross(&(c - a))
                .try_normalize(0.0)
                .unwrap_or_default();
            for v in [n, a.coords, b.coords, c.coords] {
                for x in v.iter() {
                    w.write_all(&(*x as f32).to_le_bytes())?;
                }
            }
            w.write_all(&[0, 0])?;
        }
        Ok(())
    }
}

fn area(v: &[Point3<f64>], t: &[u32; 3]) -> f64 {
    let [a, b, c] = t.map(|i| v[i as usize]);
    0.5 * (b - a).cross(&(c - a)).norm()
}

/// Binary STL: an 80-byte header, a triangle count and exactly 50 bytes a triangle. (An ASCII
/// file whose header happens to begin "solid" is binary if and only if the size matches.)
fn is_binary_stl(bytes: &[u8]) -> bool {
    bytes.len() >= 84 && {
        let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
        n.checked_mul(50).and_then(|b| b.checked_add(84)) == Some(bytes.len())
    }
}

/// Vertices shared between triangles are merged when their coordinates are bit-identical (as
/// STL writers repeat them).
#[derive(Default)]
struct Welder {
    mesh: Mesh,
    index: HashMap<[u64; 3], u32>,
}

impl Welder {
    fn vertex(&mut self, p: [f64; 3]) -> u32 {
        let key = p.map(f64::to_bits);
        *self.index.entry(key).or_insert_with(|| {
            self.mesh.vertices.push(Point3::from(p));
            (self.mesh.vertices.len() - 1) as u32
        })
    }
    fn triangle(&mut self, t: [[f64; 3]; 3]) {
        let tri = t.map(|p| self.vertex(p));
        self.mesh.triangles.push(tri);
    }
}

fn read_stl_binary(bytes: &[u8]) -> Result<Mesh, MeshError> {
    let mut w = Welder::default();
    for rec in bytes[84..].chunks_exact(50) {
        let f = |k: usize| {
            let o = 12 + 4 * k;
            f32::from_le_bytes([rec[o], rec[o + 1], rec[o + 2], rec[o + 3]]) as f64
        };
        w.triangle(std::array::from_fn(|v| {
            std::array::from_fn(|c| f(3 * v + c))
        }));
    }
    Ok(w.mesh)
}

fn read_stl_ascii(bytes: &[u8]) -> Result<Mesh, MeshError> {
    let text = std::str::from_utf8(bytes).map_err(|e| MeshError::Stl(format!("not text: {e}")))?;
    let mut w = Welder::default();
    let mut corners: Vec<[f64; 3]> = Vec::with_capacity(3);
    for (ln, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        match words.next() {
            Some("vertex") => {
                let mut xyz = [0.0; 3];
                for c in &mut xyz {
                    *c = words
                        .next()
                        .and_then(|s| s.parse().ok())
                        .ok_or_else(|| MeshError::Stl(format!("line {}: bad vertex", ln + 1)))?;
                }
                corners.push(xyz);
            }
            Some("endloop") => {
                if corners.len() != 3 {
                    return Err(MeshError::Stl(format!(
                        "line {}: a facet with {} vertices (3 expected)",
                        ln + 1,
                        corners.len()
                    )));
                }
                w.triangle([corners[0], corners[1], corners[2]]);
                corners.clear();
            }
            _ => {}
        }
    }
    Ok(w.mesh)
}

fn read_ply_mesh(bytes: &[u8]) -> Result<Mesh, MeshError> {
    let err = |e: ply_rs_bw::parser::ParseError| {
        MeshError::Ply(crate::ply::clean_message(&e.to_string()))
    };
    let parser = Parser::<DefaultElement>::new();
    let mut reader = Reader::new(bytes);
    let header = parser.read_header(&mut reader).map_err(err)?;
    // nothing is reserved on the word of the header alone: an element takes at least a byte
    if let Some(e) = header.elements.values().find(|e| e.count > bytes.len()) {
        return Err(MeshError::Ply(format!(
            "element `{}`: {} declared, more than the file's {} bytes could hold",
            e.name,
            e.count,
            bytes.len()
        )));
    }
    let payload = parser.read_payload(&mut reader, &header).map_err(err)?;
    let num = |p: Option<&Property>| -> Option<f64> {
        Some(match p? {
            Property::Float(x) => *x as f64,
            Property::Double(x) => *x,
            Property::Int(x) => *x as f64,
            Property::UInt(x) => *x as f64,
            Property::Short(x) => *x as f64,
            Property::UShort(x) => *x as f64,
            Property::Char(x) => *x as f64,
            Property::UChar(x) => *x as f64,
            _ => return None,
        })
    };
    let vertices = payload
        .get("vertex")
        .ok_or_else(|| MeshError::Ply("no vertex element".into()))?;
    let mut mesh = Mesh::default();
    for (i, v) in vertices.iter().enumerate() {
        let c = ["x", "y", "z"].map(|k| num(v.get(k)));
        let [Some(x), Some(y), Some(z)] = c else {
            return Err(MeshError::Ply(format!("vertex {i}: no numeric x, y, z")));
        };
        mesh.vertices.push(Point3::new(x, y, z));
    }
    let faces = payload
        .get("face")
        .filter(|f| !f.is_empty())
        .ok_or(MeshError::NoFaces)?;
    for (f, face) in faces.iter().enumerate() {
        let list: Vec<i64> = match face
            .get("vertex_indices")
            .or_else(|| face.get("vertex_index"))
        {
            Some(Property::ListInt(l)) => l.iter().map(|&x| x.into()).collect(),
            Some(Property::ListUInt(l)) => l.iter().map(|&x| x.into()).collect(),
            Some(Property::ListShort(l)) => l.iter().map(|&x| x.into()).collect(),
            Some(Property::ListUShort(l)) => l.iter().map(|&x| x.into()).collect(),
            Some(Property::ListChar(l)) => l.iter().map(|&x| x.into()).collect(),
            Some(Property::ListUChar(l)) => l.iter().map(|&x| x.into()).collect(),
            _ => {
                return Err(MeshError::Ply(format!(
                    "face {f}: no integer list `vertex_indices`"
                )))
            }
        };
        let index = |k: i64| -> Result<u32, MeshError> {
            u32::try_from(k)
                .ok()
                .filter(|&i| (i as usize) < mesh.vertices.len())
                .ok_or(MeshError::BadIndex {
                    face: f,
                    index: k,
                    vertices: mesh.vertices.len(),
                })
        };
        // polygons as fans
        for k in 1..list.len().saturating_sub(1) {
            let t = [index(list[0])?, index(list[k])?, index(list[k + 1])?];
            mesh.triangles.push(t);
        }
    }
    Ok(mesh)
}
