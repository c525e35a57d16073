//! An E57 point cloud's x, y, z read straight from its compressed-vector section (ASTM E2807
//! §9: pages of `page_size` bytes ending in a CRC-32C; §10: data packets, each holding a piece of
//! every field's bit-packed byte stream). The `e57` crate reads the header and XML (the
//! prototype, the record count, the section's offset); its point iterator turns every value of
//! every field into an enum in a queue and costs ~30× a PLY read per million points, so the
//! common case — Cartesian coordinates, with or without an invalid state, among any other fields —
//! is decoded here, and anything else (spherical coordinates only, a field wider than 64 bits)
//! goes back to the crate ([`points`] gives `None`). Both are checked to give the same points,
//! to the bit, on files the crate writes (the tests below).
use e57::{PointCloud, RecordDataType, RecordName};
use nalgebra::Point3;

use super::FormatError;

/// The file's pages: every one read is checked against its CRC once.
struct Pages<'a> {
    bytes: &'a [u8],
    /// the page size and the bytes of it that are data (the rest is the checksum)
    size: usize,
    data: usize,
    checked: Vec<bool>,
}

impl<'a> Pages<'a> {
    fn new(bytes: &'a [u8], page_size: u64) -> Option<Pages<'a>> {
        let size = usize::try_from(page_size)
            .ok()
            .filter(|s| (8..=1 << 20).contains(s))?;
        Some(Pages {
            bytes,
            size,
            data: size - 4,
            checked: vec![false; bytes.len() / size],
        })
    }

    /// The logical offset (checksums left out) of a physical one.
    fn logical(&self, physical: u64) -> Option<u64> {
        let (page, within) = (physical / self.size as u64, physical % self.size as u64);
        (within < self.data as u64).then_some(page * self.data as u64 + within)
    }

    /// Calls `each` with the file's data from logical offset `at`, `len` bytes, a page at a
    /// time; an error where the file ends first or a page's checksum is wrong (pages not
    /// checked by [`Pages::check_all`] are checked here, each time).
    fn each(&self, at: u64, len: usize, mut each: impl FnMut(&[u8])) -> Result<(), FormatError> {
        let data = self.data as u64;
        let (mut page, mut within) = (at / data, (at % data) as usize);
        let mut left = len;
        while left > 0 {
            let p = usize::try_from(page).unwrap_or(usize::MAX);
            if p >= self.checked.len() {
                return Err(FormatError::new(
                    "the E57 point data",
                    format!("runs past the file's end (page {})", page + 1),
                ));
            }
            let start = p * self.size;
            if !self.checked[p] {
                self.check(p)?;
            }
            let take = left.min(self.data - within);
            each(&self.bytes[start + within..start + within + take]);
            left -= take;
            (page, within) = (page + 1, 0);
        }
        Ok(())
    }

    /// Page `p`'s checksum.
    fn check(&self, p: usize) -> Result<(), FormatError> {
        let start = p * self.size;
        let stored = &self.bytes[start + self.data..start + self.size];
        // (E57 stores its CRCs big-endian)
        let crc = crc32c::crc32c(&self.bytes[start..start + self.data]).to_be_bytes();
        if stored == crc {
            Ok(())
        } else {
            Err(FormatError::new(
                format!("the E57 page {} (byte {start})", p + 1),
                "its checksum does not match: the file is damaged",
            ))
        }
    }

    /// The checksums of the pages that hold logical bytes `from..to`, on every core (the first
    /// damaged page's error); [`Pages::each`] does not check them again.
    fn check_all(&mut self, from: u64, to: u64) -> Result<(), FormatError> {
        use rayon::prelude::*;
        let data = self.data as u64;
        let first = usize::try_from(from / data).unwrap_or(usize::MAX);
        let last = usize::try_from(to.div_ceil(data))
            .unwrap_or(usize::MAX)
            .min(self.checked.len());
        if first >= last {
            return Ok(());
        }
        let this = &*self;
        (first..last)
            .into_par_iter()
            .try_for_each(|p| this.check(p))?;
        self.checked[first..last].fill(true);
        Ok(())
    }

    fn array<const N: usize>(&self, at: u64) -> Result<[u8; N], FormatError> {
        let mut out = [0u8; N];
        let mut k = 0;
        self.each(at, N, |chunk| {
            out[k..k + chunk.len()].copy_from_slice(chunk);
            k += chunk.len();
        })?;
        Ok(out)
    }

    fn u16(&self, at: u64) -> Result<u16, FormatError> {
        self.array::<2>(at).map(u16::from_le_bytes)
    }
}

/// How a field's values are packed, and what they mean.
#[derive(Clone, Copy)]
enum Packing {
    Single,
    Double,
    /// `bits` wide, from `min`; then `· scale + offset`
    Integer {
        min: i64,
        bits: u32,
        scale: f64,
        offset: f64,
    },
}

impl Packing {
    /// None for a type this reader leaves to the crate.
    fn of(t: &RecordDataType) -> Option<Packing> {
        let integer = |min: i64, max: i64, scale: f64, offset: f64| {
            let range = i128::from(max) - i128::from(min);
            // (128 − leading zeros = ⌊log₂ range⌋ + 1, as the standard packs them)
            let bits = 128 - range.max(0).leading_zeros();
            (bits <= 64).then_some(Packing::Integer {
                min,
                bits,
                scale,
                offset,
            })
        };
        match *t {
            RecordDataType::Single { .. } => Some(Packing::Single),
            RecordDataType::Double { .. } => Some(Packing::Double),
            RecordDataType::ScaledInteger {
                min,
                max,
                scale,
                offset,
            } => integer(min, max, scale, offset),
            RecordDataType::Integer { min, max } => integer(min, max, 1.0, 0.0),
        }
    }

    fn bits(self) -> u64 {
        match self {
            Packing::Single => 32,
            Packing::Double => 64,
            Packing::Integer { bits, .. } => u64::from(bits),
        }
    }

    /// The `i`th value of a byte stream (0 past its end, which the caller has ruled out).
    #[inline]
    fn value(self, stream: &[u8], i: usize) -> f64 {
        let bytes = |at: usize| -> [u8; 8] {
            let mut b = [0u8; 8];
            let rest = stream.get(at..).unwrap_or(&[]);
            let have = rest.len().min(8);
            b[..have].copy_from_slice(&rest[..have]);
            b
        };
        match self {
            Packing::Single => {
                let b = bytes(4 * i);
                f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            }
            Packing::Double => f64::from_le_bytes(bytes(8 * i)),
            Packing::Integer {
                min,
                bits: 0,
                scale,
                offset,
            } => min as f64 * scale + offset,
            Packing::Integer {
                min,
                bits,
                scale,
                offset,
            } => {
                // the values are packed from the lowest bit of each byte up
                let bit = i as u64 * u64::from(bits);
                let first = (bit / 8) as usize;
                let word = u128::from(u64::from_le_bytes(bytes(first)))
                    | u128::from(u64::from_le_bytes(bytes(first + 8))) << 64;
                let raw = (word >> (bit % 8)) as u64 & (u64::MAX >> (64 - bits));
                let v = (i128::from(raw) + i128::from(min)) as i64;
                v as f64 * scale + offset
            }
        }
    }
}

/// Points (mm) and how many were dropped.
pub(super) type Points = (Vec<Point3<f64>>, usize);

/// The points of `pc` (mm, the pose applied) and how many were dropped (an invalid state other
/// than 0, or not finite), or None where this reader does not handle the prototype.
pub(super) fn points(
    bytes: &[u8],
    page_size: u64,
    pc: &PointCloud,
) -> Option<Result<Points, FormatError>> {
    let find = |name: RecordName| pc.prototype.iter().position(|r| r.name == name);
    let xyz = [
        find(RecordName::CartesianX)?,
        find(RecordName::CartesianY)?,
        find(RecordName::CartesianZ)?,
    ];
    let invalid = find(RecordName::CartesianInvalidState);
    let mut wanted: Vec<(usize, Packing)> = Vec::with_capacity(4);
    for k in xyz.iter().chain(invalid.as_ref()) {
        let packing = Packing::of(&pc.prototype[*k].data_type)?;
        // (a coordinate of no bits carries no count of its own: the crate's way)
        if packing.bits() == 0 && *k != invalid.unwrap_or(usize::MAX) {
            return None;
        }
        wanted.push((*k, packing));
    }
    let mut pages = Pages::new(bytes, page_size)?;
    Some(read(&mut pages, pc, &wanted).map(|streams| assemble(pc, &streams, &wanted)))
}

/// The wanted fields' byte streams, each holding at least `pc.records` values, in `wanted`'s
/// order.
fn read(
    pages: &mut Pages<'_>,
    pc: &PointCloud,
    wanted: &[(usize, Packing)],
) -> Result<Vec<Vec<u8>>, FormatError> {
    let section = "the E57 point data section";
    let at = |what: &str, physical: u64, pages: &Pages<'_>| {
        pages.logical(physical).ok_or_else(|| {
            FormatError::new(
                section,
                format!("its {what} {physical} lies in a page's checksum"),
            )
        })
    };
    let start = at("offset", pc.file_offset, pages)?;
    let header = pages.array::<32>(start)?;
    let word = |k: usize| u64::from_le_bytes(header[k..k + 8].try_into().unwrap_or([0; 8]));
    if header[0] != 1 {
        return Err(FormatError::new(
            section,
            "its header is not a compressed vector's",
        ));
    }
    let end = start.saturating_add(word(8));
    let records = pc.records;
    // each field's bytes for `records` values; no more than the section holds
    let need: Vec<u64> = wanted
        .iter()
        .map(|(_, p)| (u128::from(records) * u128::from(p.bits())).div_ceil(8))
        .map(|b| u64::try_from(b).unwrap_or(u64::MAX))
        .collect();
    let holds = word(8).min(pages.bytes.len() as u64);
    if let Some(most) = need.iter().max().filter(|&&b| b > holds) {
        return Err(FormatError::new(
            section,
            format!("{records} points need {most} bytes of a field; the section holds {holds}"),
        ));
    }
    let from = at("data offset", word(16), pages)?;
    pages.check_all(from, end)?;
    let segments = locate(pages, pc, wanted, &need, (from, end))?;
    gather(pages, &segments)
}

/// Where each wanted field's first `need` bytes lie (logical offset, length), from the data
/// packets between logical offsets `from` and `end`.
fn locate(
    pages: &Pages<'_>,
    pc: &PointCloud,
    wanted: &[(usize, Packing)],
    need: &[u64],
    (from, end): (u64, u64),
) -> Result<Vec<Vec<(u64, usize)>>, FormatError> {
    let records = pc.records;
    let mut segments: Vec<Vec<(u64, usize)>> = vec![Vec::new(); wanted.len()];
    let mut filled: Vec<u64> = vec![0; wanted.len()];
    let fields = pc.prototype.len();
    let mut packet = from;
    let mut number = 0usize;
    while filled.iter().zip(need).any(|(f, b)| f < b) {
        number += 1;
        let where_ = || format!("the E57 data packet {number}");
        if packet.saturating_add(4) > end {
            let whole = filled
                .iter()
                .zip(wanted)
                .filter(|(_, (_, p))| p.bits() > 0)
                .map(|(f, (_, p))| f * 8 / p.bits())
                .min()
                .unwrap_or(0);
            return Err(FormatError::new(
                where_(),
                format!("the section ends after {whole} of {records} points"),
            ));
        }
        let head = pages.array::<4>(packet)?;
        let len = u64::from(u16::from_le_bytes([head[2], head[3]])) + 1;
        if len % 4 != 0 {
            return Err(FormatError::new(
                where_(),
                format!("its length {len} is not a multiple of 4"),
            ));
        }
        match head[0] {
            // index and empty packets
            0 | 2 => {}
            1 => {
                let count = usize::from(pages.u16(packet + 4)?);
                if count != fields {
                    return Err(FormatError::new(
                        where_(),
                        format!("holds {count} byte streams for a prototype of {fields} fields"),
                    ));
                }
                let mut p = packet + 6 + 2 * count as u64;
                for field in 0..fields {
                    let size = u64::from(pages.u16(packet + 6 + 2 * field as u64)?);
                    if p + size > packet + len {
                        return Err(FormatError::new(where_(), "its streams overrun the packet"));
                    }
                    if let Some(w) = wanted.iter().position(|(k, _)| *k == field) {
                        let take = size.min(need[w] - filled[w]);
                        if take > 0 {
                            segments[w].push((p, take as usize));
                            filled[w] += take;
                        }
                    }
                    p += size;
                }
            }
            t => {
                return Err(FormatError::new(
                    where_(),
                    format!("has an unknown type {t}"),
                ));
            }
        }
        packet += len;
    }
    Ok(segments)
}

/// The fields' bytes from their `segments`, copied on every core.
fn gather(pages: &Pages<'_>, segments: &[Vec<(u64, usize)>]) -> Result<Vec<Vec<u8>>, FormatError> {
    let filled: Vec<usize> = segments
        .iter()
        .map(|segs| segs.iter().map(|(_, len)| len).sum())
        .collect();
    // (zeroed memory: its pages are mapped where they are written, on every core)
    let mut streams: Vec<Vec<u8>> = filled.iter().map(|&f| vec![0u8; f]).collect();
    let mut jobs: Vec<(u64, &mut [u8])> = Vec::new();
    for (stream, segs) in streams.iter_mut().zip(segments) {
        let mut rest: &mut [u8] = stream;
        for &(at, len) in segs {
            let (head, tail) = std::mem::take(&mut rest).split_at_mut(len);
            jobs.push((at, head));
            rest = tail;
        }
    }
    use rayon::prelude::*;
    jobs.into_par_iter().try_for_each(|(at, dest)| {
        let mut k = 0;
        pages.each(at, dest.len(), |chunk| {
            dest[k..k + chunk.len()].copy_from_slice(chunk);
            k += chunk.len();
        })
    })?;
    Ok(streams)
}

/// The points from the x, y, z (and invalid-state) streams: the pose applied as the crate
/// applies it, invalid and non-finite ones dropped (counted). On every core: each point is its
/// own values' alone.
fn assemble(
    pc: &PointCloud,
    streams: &[Vec<u8>],
    wanted: &[(usize, Packing)],
) -> (Vec<Point3<f64>>, usize) {
    use rayon::prelude::*;
    use std::sync::atomic::{AtomicBool, Ordering};
    let t = pc.transform.clone().unwrap_or_default();
    let (q, d) = (&t.rotation, &t.translation);
    // the rotation matrix of the quaternion, column-major, written as the crate writes it
    let r = [
        q.w * q.w + q.x * q.x - q.y * q.y - q.z * q.z,
        2.0 * (q.x * q.y + q.w * q.z),
        2.0 * (q.x * q.z - q.w * q.y),
        2.0 * (q.x * q.y - q.w * q.z),
        q.w * q.w + q.y * q.y - q.x * q.x - q.z * q.z,
        2.0 * (q.y * q.z + q.w * q.x),
        2.0 * (q.x * q.z + q.w * q.y),
        2.0 * (q.y * q.z - q.w * q.x),
        q.w * q.w + q.z * q.z - q.x * q.x - q.y * q.y,
    ];
    let n = usize::try_from(pc.records).unwrap_or(usize::MAX);
    let column = |k: usize| (wanted[k].1, streams[k].as_slice());
    let state = (wanted.len() > 3).then(|| column(3));
    let bad = AtomicBool::new(false);
    let nan = Point3::new(f64::NAN, f64::NAN, f64::NAN);
    // a point, or NaN for one to drop
    let point = |i: usize, x: f64, y: f64, z: f64| -> Point3<f64> {
        if state.is_some_and(|(p, s)| p.value(s, i) as i64 != 0) {
            bad.store(true, Ordering::Relaxed);
            return nan;
        }
        // (in metres as the crate computes it, then mm)
        let p = Point3::new(
            r[0] * x + r[3] * y + r[6] * z + d.x,
            r[1] * x + r[4] * y + r[7] * z + d.y,
            r[2] * x + r[5] * y + r[8] * z + d.z,
        ) * 1000.0;
        if !p.coords.iter().all(|v| v.is_finite()) {
            bad.store(true, Ordering::Relaxed);
        }
        p
    };
    let ((px, sx), (py, sy), (pz, sz)) = (column(0), column(1), column(2));
    let mut points = Vec::new();
    // the common cases (every coordinate a float of one size) read whole values
    match (px, py, pz) {
        (Packing::Single, Packing::Single, Packing::Single) => {
            let f = |s: &[u8], i: usize| {
                s.get(4 * i..4 * i + 4).map_or(f64::NAN, |b| {
                    f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                })
            };
            (0..n)
                .into_par_iter()
                .map(|i| point(i, f(sx, i), f(sy, i), f(sz, i)))
                .collect_into_vec(&mut points);
        }
        (Packing::Double, Packing::Double, Packing::Double) => {
            let f = |s: &[u8], i: usize| {
                s.get(8 * i..8 * i + 8).map_or(f64::NAN, |b| {
                    f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
                })
            };
            (0..n)
                .into_par_iter()
                .map(|i| point(i, f(sx, i), f(sy, i), f(sz, i)))
                .collect_into_vec(&mut points);
        }
        _ => (0..n)
            .into_par_iter()
            .map(|i| point(i, px.value(sx, i), py.value(sy, i), pz.value(sz, i)))
            .collect_into_vec(&mut points),
    }
    let mut dropped = 0;
    if bad.into_inner() {
        let before = points.len();
        points.retain(|p| p.coords.iter().all(|v| v.is_finite()));
        dropped = before - points.len();
    }
    (points, dropped)
}

#[cfg(test)]
mod tests {
    use std::io::Cursor;

    use e57::{E57Reader, E57Writer, Quaternion, Record, RecordValue, Transform, Translation};
    use rand::{Rng, SeedableRng};

    use super::*;

    /// An E57 file of one cloud written by the `e57` crate: `n` points of `prototype`, each
    /// from `values(i)`, with `pose`.
    fn e57(
        prototype: Vec<Record>,
        n: usize,
        pose: Option<Transform>,
        values: impl Fn(usize) -> Vec<RecordValue>,
    ) -> Vec<u8> {
        let mut file = Cursor::new(Vec::new());
        {
            let mut w = E57Writer::new(&mut file, "file").unwrap();
            let mut pc = w.add_pointcloud("cloud", prototype).unwrap();
            pc.set_transform(pose);
            for i in 0..n {
                pc.add_point(values(i)).unwrap();
            }
            pc.finalize().unwrap();
            w.finalize().unwrap();
        }
        file.into_inner()
    }

    /// Both readers' points (mm) and drops: this one's and the crate's iterator's.
    fn both(bytes: &[u8]) -> [(Vec<Point3<f64>>, usize); 2] {
        let mut reader = E57Reader::new(Cursor::new(bytes)).unwrap();
        let pc = reader.pointclouds().remove(0);
        let fast = points(bytes, reader.header().page_size, &pc)
            .expect("a Cartesian cloud is read here")
            .unwrap();
        let slow =
            super::super::e57_file::through_the_crate(&mut reader, &pc, bytes.len()).unwrap();
        [fast, slow]
    }

    fn same(bytes: &[u8], n: usize, dropped: usize) {
        let [(a, da), (b, db)] = both(bytes);
        assert_eq!((da, db), (dropped, dropped));
        assert_eq!((a.len(), b.len()), (n - dropped, n - dropped));
        for (i, (p, q)) in a.iter().zip(&b).enumerate() {
            let bits = |p: &Point3<f64>| p.coords.map(f64::to_bits);
            assert_eq!(bits(p), bits(q), "point {i}: {p} vs {q}");
        }
    }

    fn pose() -> Transform {
        let (w, x, y, z) = (0.9f64, 0.1, -0.3, 0.2);
        let norm = (w * w + x * x + y * y + z * z).sqrt();
        Transform {
            rotation: Quaternion {
                w: w / norm,
                x: x / norm,
                y: y / norm,
                z: z / norm,
            },
            translation: Translation {
                x: 1.5,
                y: -0.25,
                z: 0.75,
            },
        }
    }

    /// Single-precision x, y, z over many packets and pages, no pose: the same points as the
    /// crate's, to the bit.
    #[test]
    fn singles_read_as_the_crate_reads_them() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(57);
        let xyz: Vec<[f32; 3]> = (0..70_000)
            .map(|_| {
                [
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-2.0..2.0),
                    rng.random_range(0.5..3.0),
                ]
            })
            .collect();
        let proto = vec![
            Record::CARTESIAN_X_F32,
            Record::CARTESIAN_Y_F32,
            Record::CARTESIAN_Z_F32,
        ];
        let bytes = e57(proto, xyz.len(), None, |i| {
            xyz[i].iter().map(|&v| RecordValue::Single(v)).collect()
        });
        same(&bytes, xyz.len(), 0);
    }

    /// Doubles with an invalid state (direction-only and invalid points among them), an
    /// intensity and colours between the coordinates, and a pose; then scaled integers of
    /// 0.1 mm with an offset, the state last: the same points and drops as the crate's.
    #[test]
    fn doubles_states_poses_and_scaled_integers_read_as_the_crate_reads_them() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(58);
        let n = 30_000;
        let xyz: Vec<[f64; 3]> = (0..n)
            .map(|_| {
                [
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-2.0..2.0),
                    rng.random_range(0.5..3.0),
                ]
            })
            .collect();
        let state = |i: usize| match i % 7 {
            3 => 1,
            5 => 2,
            _ => 0,
        };
        let dropped = (0..n).filter(|&i| state(i) != 0).count();
        let proto = vec![
            Record::CARTESIAN_X_F64,
            Record::INTENSITY_U16,
            Record::CARTESIAN_Y_F64,
            Record::COLOR_RED_U8,
            Record::COLOR_GREEN_U8,
            Record::COLOR_BLUE_U8,
            Record::CARTESIAN_Z_F64,
            Record::CARTESIAN_INVALID_STATE,
        ];
        let bytes = e57(proto, n, Some(pose()), |i| {
            let [x, y, z] = xyz[i];
            vec![
                RecordValue::Double(x),
                RecordValue::Integer((i % 65_536) as i64),
                RecordValue::Double(y),
                RecordValue::Integer((i % 256) as i64),
                RecordValue::Integer(7),
                RecordValue::Integer(255),
                RecordValue::Double(z),
                RecordValue::Integer(state(i)),
            ]
        });
        same(&bytes, n, dropped);

        let scaled = |name| Record {
            name,
            data_type: RecordDataType::ScaledInteger {
                min: -40_000,
                max: 40_000,
                scale: 1e-4,
                offset: 0.125,
            },
        };
        let proto = vec![
            scaled(RecordName::CartesianX),
            scaled(RecordName::CartesianY),
            scaled(RecordName::CartesianZ),
            Record::CARTESIAN_INVALID_STATE,
        ];
        let bytes = e57(proto, n, Some(pose()), |i| {
            let mut v: Vec<RecordValue> = xyz[i]
                .iter()
                .map(|c| RecordValue::ScaledInteger((c * 1e4).round() as i64))
                .collect();
            v.push(RecordValue::Integer(state(i)));
            v
        });
        same(&bytes, n, dropped);
    }

    /// A cloud of spherical coordinates only is left to the crate; a damaged data page is an
    /// error naming the page.
    #[test]
    fn spherical_clouds_are_the_crates_and_damage_is_named() {
        let proto = vec![
            Record::SPHERICAL_AZIMUTH_F64,
            Record::SPHERICAL_ELEVATION_F64,
            Record::SPHERICAL_RANGE_F64,
        ];
        let bytes = e57(proto, 100, None, |i| {
            vec![
                RecordValue::Double(i as f64 * 0.01),
                RecordValue::Double(0.1),
                RecordValue::Double(2.0),
            ]
        });
        let reader = E57Reader::new(Cursor::new(&bytes[..])).unwrap();
        let pc = reader.pointclouds().remove(0);
        assert!(points(&bytes, reader.header().page_size, &pc).is_none());

        let proto = vec![
            Record::CARTESIAN_X_F32,
            Record::CARTESIAN_Y_F32,
            Record::CARTESIAN_Z_F32,
        ];
        let mut bytes = e57(proto, 5000, None, |i| {
            vec![RecordValue::Single(i as f32); 3]
        });
        let reader = E57Reader::new(Cursor::new(&bytes[..])).unwrap();
        let pc = reader.pointclouds().remove(0);
        // a byte inside the third page of the point data
        let at = usize::try_from(pc.file_offset).unwrap() + 2 * 1024 + 100;
        bytes[at] ^= 0x10;
        let e = points(&bytes, 1024, &pc).unwrap().unwrap_err().to_string();
        assert!(e.contains("checksum does not match"), "{e}");
    }
}
