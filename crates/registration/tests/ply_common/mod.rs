//! Test helper: writes PLY files of any encoding and property layout, independently of the
//! library's own writer.
#![allow(
    dead_code,
    reason = "a helper module shared by test binaries that each use a part of it"
)]

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Enc {
    Ascii,
    Le,
    Be,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Ty {
    Char,
    UChar,
    Short,
    UShort,
    Int,
    UInt,
    Float,
    Double,
}

impl Ty {
    pub fn name(self) -> &'static str {
        match self {
            Ty::Char => "char",
            Ty::UChar => "uchar",
            Ty::Short => "short",
            Ty::UShort => "ushort",
            Ty::Int => "int",
            Ty::UInt => "uint",
            Ty::Float => "float",
            Ty::Double => "double",
        }
    }
    pub fn encode(self, v: f64, enc: Enc, out: &mut Vec<u8>) {
        macro_rules! put {
            ($t:ty) => {{
                let x = v as $t;
                match enc {
                    Enc::Le => out.extend_from_slice(&x.to_le_bytes()),
                    Enc::Be => out.extend_from_slice(&x.to_be_bytes()),
                    Enc::Ascii => unreachable!(),
                }
            }};
        }
        if enc == Enc::Ascii {
            let s = match self {
                Ty::Float => format!("{}", v as f32),
                Ty::Double => format!("{v}"),
                _ => format!("{}", v as i64),
            };
            out.extend_from_slice(s.as_bytes());
            return;
        }
        match self {
            Ty::Char => put!(i8),
            Ty::UChar => put!(u8),
            Ty::Short => put!(i16),
            Ty::UShort => put!(u16),
            Ty::Int => put!(i32),
            Ty::UInt => put!(u32),
            Ty::Float => put!(f32),
            Ty::Double => put!(f64),
        }
    }
}

#[derive(Clone, Debug)]
pub enum Prop {
    Scalar(&'static str, Ty),
    /// list with count type and item type; values per record given in the row as
    /// `[len, items...]` consumed from the row
    List(&'static str, Ty, Ty),
}

#[derive(Clone, Debug)]
pub struct Element {
    pub name: &'static str,
    pub props: Vec<Prop>,
    /// one row per record; list props consume `1 + len` values
    pub rows: Vec<Vec<f64>>,
}

pub struct PlyBuilder {
    pub enc: Enc,
    pub crlf: bool,
    pub comments: Vec<String>,
    pub obj_infos: Vec<String>,
    pub elements: Vec<Element>,
}

impl PlyBuilder {
    pub fn new(enc: Enc) -> Self {
        PlyBuilder {
            enc,
            crlf: false,
            comments: vec![],
            obj_infos: vec![],
            elements: vec![],
        }
    }
    pub fn element(mut self, e: Element) -> Self {
        self.elements.push(e);
        self
    }
    pub fn header(&self) -> Vec<u8> {
        let nl = if self.crlf { "\r\n" } else { "\n" };
        let mut h = String::new();
        h += &format!("ply{nl}");
        h += match self.enc {
            Enc::Ascii => "format ascii 1.0",
            Enc::Le => "format binary_little_endian 1.0",
            Enc::Be => "format binary_big_endian 1.0",
        };
        h += nl;
        for c in &self.comments {
            h += &format!("comment {c}{nl}");
        }
        for o in &self.obj_infos {
            h += &format!("obj_info {o}{nl}");
        }
        for e in &self.elements {
            h += &format!("element {} {}{nl}", e.name, e.rows.len());
            for p in &e.props {
                match p {
                    Prop::Scalar(n, t) => h += &format!("property {} {n}{nl}", t.name()),
                    Prop::List(n, c, t) => {
                        h += &format!("property list {} {} {n}{nl}", c.name(), t.name())
                    }
                }
            }
        }
        h += &format!("end_header{nl}");
        h.into_bytes()
    }
    pub fn build(&self) -> Vec<u8> {
        let nl: &[u8] = if self.crlf { b"\r\n" } else { b"\n" };
        let mut out = self.header();
        for e in &self.elements {
            for row in &e.rows {
                let mut it = row.iter().copied();
                let mut first = true;
                let mut sep = |out: &mut Vec<u8>| {
                    if self.enc == Enc::Ascii && !first {
                        out.push(b' ');
                    }
                    first = false;
                };
                for p in &e.props {
                    match p {
                        Prop::Scalar(_, t) => {
                            sep(&mut out);
                            t.encode(it.next().expect("row too short"), self.enc, &mut out);
                        }
                        Prop::List(_, c, t) => {
                            let len = it.next().expect("row too short");
                            sep(&mut out);
                            c.encode(len, self.enc, &mut out);
                            for _ in 0..len as usize {
                                sep(&mut out);
                                t.encode(it.next().expect("row too short"), self.enc, &mut out);
                            }
                        }
                    }
                }
                if self.enc == Enc::Ascii {
                    out.extend_from_slice(nl);
                }
            }
        }
        out
    }
}

pub fn xyz_element(ty: Ty, rows: Vec<Vec<f64>>) -> Element {
    Element {
        name: "vertex",
        props: vec![
            Prop::Scalar("x", ty),
            Prop::Scalar("y", ty),
            Prop::Scalar("z", ty),
        ],
        rows,
    }
}

/// Deterministic pseudo-random rows of `n` values in [-lo, hi) (integers if `int`).
pub fn rows(count: usize, width: usize, seed: u64, int: bool) -> Vec<Vec<f64>> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut next = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64) / ((1u64 << 53) as f64)
    };
    (0..count)
        .map(|_| {
            (0..width)
                .map(|_| {
                    let v = next() * 200.0 - 100.0;
                    if int {
                        v.round()
                    } else {
                        v
                    }
                })
                .collect()
        })
        .collect()
}
