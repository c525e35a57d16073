//! The fast path: binary vertex records of a fixed size decoded straight from the byte slice, and
//! the accumulator both paths fill (finite points kept, non-finite ones counted).
use nalgebra::{Point3, Vector3};
use ply_rs_bw::ply::ScalarType;

use super::{Layout, PlyRead, PointCloud};

pub(super) struct Accumulator {
    points: Vec<Point3<f64>>,
    normals: Option<Vec<Vector3<f64>>>,
    dropped: usize,
    scale: f64,
}

impl Accumulator {
    pub(super) fn new(capacity: usize, has_normals: bool, scale: f64) -> Self {
        Accumulator {
            points: Vec::with_capacity(capacity),
            normals: has_normals.then(|| Vec::with_capacity(capacity)),
            dropped: 0,
            scale,
        }
    }

    #[inline]
    pub(super) fn push(&mut self, p: [f64; 3], n: Option<[f64; 3]>) {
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

    /// [`push`](Self::push) of points known finite, without normals.
    #[inline]
    fn extend_finite(&mut self, xyz: &[[f64; 3]]) {
        let scale = self.scale;
        self.points.extend(
            xyz.iter()
                .map(|p| Point3::new(p[0] * scale, p[1] * scale, p[2] * scale)),
        );
    }

    pub(super) fn finish(self, header_vertex_count: usize) -> PlyRead {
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
pub(super) fn field<const BE: bool>(rec: &[u8], off: usize, t: &ScalarType) -> f64 {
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
pub(super) fn decode_fixed<const BE: bool>(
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
pub(super) fn decode_same<const BE: bool, const N: usize, F: Fn([u8; N]) -> f64>(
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
            // (a chunk of records at a time: converted without a branch, then kept whole when
            // all are finite, as nearly always, else point by point; the records as
            // `chunks_exact(size).take(count)` takes them)
            const CHUNK: usize = 64;
            let mut xyz = [[0.0; 3]; CHUNK];
            let records = &payload[..count.saturating_mul(size).min(payload.len())];
            for recs in records.chunks(CHUNK * size) {
                let n = recs.len() / size;
                for (p, rec) in xyz.iter_mut().zip(recs.chunks_exact(size)) {
                    *p = [get(rec, ox), get(rec, oy), get(rec, oz)];
                }
                let xyz = &xyz[..n];
                if xyz.iter().flatten().all(|v| v.is_finite()) {
                    acc.extend_finite(xyz);
                } else {
                    for p in xyz {
                        acc.push(*p, None);
                    }
                }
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
