//! CDR (the ROS 2 wire format: XCDR1, a 4-byte encapsulation header, then fields aligned to their
//! size from the end of it) of the two messages a calibration bag needs:
//! `sensor_msgs/msg/JointState` and `sensor_msgs/msg/PointCloud2`. Every error says which field.
use anyhow::{bail, ensure, Context, Result};

/// A CDR byte reader (little- or big-endian, as the encapsulation header says).
struct Cdr<'a> {
    buf: &'a [u8],
    at: usize,
    little: bool,
}

impl<'a> Cdr<'a> {
    fn new(bytes: &'a [u8]) -> Result<Cdr<'a>> {
        ensure!(
            bytes.len() >= 4,
            "{} bytes: no CDR encapsulation header",
            bytes.len()
        );
        let little = match (bytes[0], bytes[1]) {
            (0, 0) => false,
            (0, 1) => true,
            (a, b) => bail!("encapsulation {a:#04x}{b:02x} is not CDR (plain, either byte order)"),
        };
        Ok(Cdr {
            buf: &bytes[4..],
            at: 0,
            little,
        })
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.buf.len());
        let end = end.with_context(|| {
            format!(
                "{what}: the message ends at byte {} of {}",
                self.buf.len(),
                self.at + n
            )
        })?;
        let b = &self.buf[self.at..end];
        self.at = end;
        Ok(b)
    }

    fn align(&mut self, n: usize) {
        self.at = self.at.div_ceil(n) * n;
    }

    fn u8(&mut self, what: &str) -> Result<u8> {
        Ok(self.take(1, what)?[0])
    }

    fn u32(&mut self, what: &str) -> Result<u32> {
        self.align(4);
        let b: [u8; 4] = self.take(4, what)?.try_into()?;
        Ok(if self.little {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    }

    fn f64(&mut self, what: &str) -> Result<f64> {
        self.align(8);
        let b: [u8; 8] = self.take(8, what)?.try_into()?;
        Ok(if self.little {
            f64::from_le_bytes(b)
        } else {
            f64::from_be_bytes(b)
        })
    }

    /// A sequence's length, no longer than the bytes left could hold at `min_size` each.
    fn len(&mut self, what: &str, min_size: usize) -> Result<usize> {
        let n = self.u32(what)? as usize;
        let left = self.buf.len() - self.at.min(self.buf.len());
        ensure!(
            n.saturating_mul(min_size) <= left,
            "{what}: {n} elements, more than the {left} bytes left hold"
        );
        Ok(n)
    }

    fn string(&mut self, what: &str) -> Result<String> {
        let n = self.len(what, 1)?;
        let b = self.take(n, what)?;
        let b = b.strip_suffix(&[0]).unwrap_or(b);
        Ok(String::from_utf8_lossy(b).into_owned())
    }

    fn f64s(&mut self, what: &str) -> Result<Vec<f64>> {
        let n = self.len(what, 8)?;
        (0..n).map(|_| self.f64(what)).collect()
    }

    /// `std_msgs/Header`: the stamp in seconds (0 when the publisher set none).
    fn header(&mut self) -> Result<f64> {
        let sec = self.u32("header.stamp.sec")? as i32;
        let nanosec = self.u32("header.stamp.nanosec")?;
        self.string("header.frame_id")?;
        Ok(f64::from(sec) + f64::from(nanosec) * 1e-9)
    }
}

/// A `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, PartialEq)]
pub struct JointState {
    /// the header's stamp, s (0: none)
    pub stamp: f64,
    pub names: Vec<String>,
    /// rad, or m for prismatic joints
    pub positions: Vec<f64>,
}

/// Decodes a `sensor_msgs/msg/JointState`.
pub fn joint_state(bytes: &[u8]) -> Result<JointState> {
    let mut c = Cdr::new(bytes)?;
    let stamp = c.header()?;
    let n = c.len("name", 4)?;
    let names = (0..n)
        .map(|_| c.string("name"))
        .collect::<Result<Vec<_>>>()?;
    let positions = c.f64s("position")?;
    ensure!(
        positions.len() == names.len(),
        "position: {} values for {} names",
        positions.len(),
        names.len()
    );
    Ok(JointState {
        stamp,
        names,
        positions,
    })
}

/// A `sensor_msgs/msg/PointCloud2`'s points: x, y, z (m) of each valid point.
#[derive(Debug, Clone, PartialEq)]
pub struct Cloud {
    /// the header's stamp, s (0: none)
    pub stamp: f64,
    pub points: Vec<[f64; 3]>,
    /// points with a non-finite coordinate (the holes of an organised cloud)
    pub invalid: usize,
}

/// The header stamp of a `sensor_msgs/msg/PointCloud2` (or any message that begins with one).
pub fn cloud_stamp(bytes: &[u8]) -> Result<f64> {
    Cdr::new(bytes)?.header()
}

/// Decodes a `sensor_msgs/msg/PointCloud2`: fields x, y, z of any numeric type, organised or
/// not, either byte order, any `point_step`/`row_step`.
pub fn point_cloud(bytes: &[u8]) -> Result<Cloud> {
    let mut c = Cdr::new(bytes)?;
    let stamp = c.header()?;
    let height = c.u32("height")? as usize;
    let width = c.u32("width")? as usize;
    let nfields = c.len("fields", 13)?;
    let mut xyz: [Option<(usize, u8)>; 3] = [None; 3];
    for _ in 0..nfields {
        let name = c.string("fields.name")?;
        let offset = c.u32("fields.offset")? as usize;
        let datatype = c.u8("fields.datatype")?;
        let _count = c.u32("fields.count")?;
        if let Some(k) = ["x", "y", "z"].iter().position(|a| *a == name) {
            xyz[k] = Some((offset, datatype));
        }
    }
    let big = c.u8("is_bigendian")? != 0;
    let point_step = c.u32("point_step")? as usize;
    let row_step = c.u32("row_step")? as usize;
    let n = c.len("data", 1)?;
    let data = c.take(n, "data")?;
    let mut fields = [(0usize, 0u8, 0usize); 3];
    for (k, f) in xyz.iter().enumerate() {
        let (offset, datatype) = f.with_context(|| format!("fields: no {}", ["x", "y", "z"][k]))?;
        let size = match datatype {
            1 | 2 => 1,
            3 | 4 => 2,
            5..=7 => 4,
            8 => 8,
            d => bail!(
                "fields.datatype of {}: {d} is not a PointField type (1-8)",
                ["x", "y", "z"][k]
            ),
        };
        ensure!(
            offset + size <= point_step,
            "fields.offset of {}: {offset} + {size} bytes is past point_step {point_step}",
            ["x", "y", "z"][k]
        );
        fields[k] = (offset, datatype, size);
    }
    ensure!(
        width.saturating_mul(point_step) <= row_step,
        "row_step: {row_step} is less than width {width} × point_step {point_step}"
    );
    ensure!(
        height.saturating_mul(row_step) <= data.len(),
        "data: {} bytes, less than height {height} × row_step {row_step}",
        data.len()
    );
    let mut points = Vec::with_capacity(width * height);
    let mut invalid = 0;
    for row in 0..height {
        for col in 0..width {
            let base = row * row_step + col * point_step;
            let p = fields.map(|(offset, datatype, size)| {
                value(&data[base + offset..base + offset + size], datatype, big)
            });
            if p.iter().all(|v| v.is_finite()) {
                points.push(p);
            } else {
                invalid += 1;
            }
        }
    }
    Ok(Cloud {
        stamp,
        points,
        invalid,
    })
}

/// One PointField value.
fn value(b: &[u8], datatype: u8, big: bool) -> f64 {
    let mut a = [0u8; 8];
    a[..b.len()].copy_from_slice(b);
    if big {
        a[..b.len()].reverse();
    }
    match datatype {
        1 => f64::from(a[0] as i8),
        2 => f64::from(a[0]),
        3 => f64::from(i16::from_le_bytes([a[0], a[1]])),
        4 => f64::from(u16::from_le_bytes([a[0], a[1]])),
        5 => f64::from(i32::from_le_bytes([a[0], a[1], a[2], a[3]])),
        6 => f64::from(u32::from_le_bytes([a[0], a[1], a[2], a[3]])),
        7 => f64::from(f32::from_le_bytes([a[0], a[1], a[2], a[3]])),
        _ => f64::from_le_bytes(a),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A little-endian CDR writer for the tests.
    struct W(Vec<u8>);
    impl W {
        fn new() -> W {
            W(vec![0, 1, 0, 0])
        }
        fn align(&mut self, n: usize) {
            while !(self.0.len() - 4).is_multiple_of(n) {
                self.0.push(0);
            }
        }
        fn u32(&mut self, v: u32) {
            self.align(4);
            self.0.extend(v.to_le_bytes());
        }
        fn string(&mut self, s: &str) {
            self.u32(s.len() as u32 + 1);
            self.0.extend(s.bytes());
            self.0.push(0);
        }
        fn header(&mut self) {
            self.u32(12);
            self.u32(500_000_000);
            self.string("base");
        }
    }

    #[test]
    fn joint_states_and_clouds_decode_and_bad_ones_name_the_field() {
        let mut w = W::new();
        w.header();
        w.u32(2);
        w.string("a");
        w.string("b");
        w.u32(2);
        w.align(8);
        w.0.extend(1.5f64.to_le_bytes());
        w.0.extend((-0.25f64).to_le_bytes());
        w.u32(0);
        w.u32(0);
        let j = joint_state(&w.0).unwrap();
        assert_eq!(j.stamp, 12.5);
        assert_eq!(j.names, ["a", "b"]);
        assert_eq!(j.positions, [1.5, -0.25]);
        let e = joint_state(&w.0[..w.0.len() - 20]).unwrap_err();
        assert!(e.to_string().starts_with("position: "), "{e}");

        // an organised 2 × 1 cloud, float32 x y z and an intensity, one hole
        let mut w = W::new();
        w.header();
        w.u32(1);
        w.u32(2);
        w.u32(4);
        for (name, offset) in [("x", 0), ("y", 4), ("z", 8), ("intensity", 12)] {
            w.string(name);
            w.u32(offset);
            w.0.push(7);
            w.u32(1);
        }
        w.0.push(0);
        w.u32(16);
        w.u32(32);
        w.u32(32);
        for p in [[0.5f32, -1.0, 2.0, 9.0], [f32::NAN, 0.0, 0.0, 9.0]] {
            p.iter().for_each(|v| w.0.extend(v.to_le_bytes()));
        }
        w.0.push(1);
        let c = point_cloud(&w.0).unwrap();
        assert_eq!((c.points.clone(), c.invalid), (vec![[0.5, -1.0, 2.0]], 1));
        let mut short = w.0.clone();
        short.truncate(short.len() - 17);
        let e = point_cloud(&short).unwrap_err();
        assert!(e.to_string().starts_with("data: "), "{e}");
    }
}
