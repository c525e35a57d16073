//! Writing a binary little-endian PLY.
use std::io::{self, ErrorKind, Write};

use nalgebra::{Point3, Vector3};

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
