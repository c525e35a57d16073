//! Length and angle units: the one parser every reader uses (robot.toml in `calib`, PLY files in
//! `registration`, session.toml, joints.csv and the CLI in `pipeline`), so that a unit accepted in
//! one file is accepted, with the same meaning, in every other.
#![warn(missing_docs)]
// product code: a function over 80 lines (clippy.toml) is split by its steps, or says why
// it is one piece with #[expect(clippy::too_many_lines, reason = "…")] (tests may be long)
#![warn(clippy::too_many_lines)]
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A length unit. Internally every length is millimetres.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum LengthUnit {
    /// `mm`
    Millimetre,
    /// `cm`
    Centimetre,
    /// `m`
    Metre,
    /// `in` (25.4 mm)
    Inch,
}

impl LengthUnit {
    /// every length unit, in the order they are listed in messages
    pub const ALL: [LengthUnit; 4] = [
        LengthUnit::Millimetre,
        LengthUnit::Centimetre,
        LengthUnit::Metre,
        LengthUnit::Inch,
    ];

    /// Factor that converts a length in this unit to millimetres.
    pub fn to_mm(&self) -> f64 {
        match self {
            LengthUnit::Millimetre => 1.0,
            LengthUnit::Centimetre => 10.0,
            LengthUnit::Metre => 1000.0,
            LengthUnit::Inch => 25.4,
        }
    }

    /// The name as written in the files: `mm`, `cm`, `m`, `in`.
    pub fn name(&self) -> &'static str {
        match self {
            LengthUnit::Millimetre => "mm",
            LengthUnit::Centimetre => "cm",
            LengthUnit::Metre => "m",
            LengthUnit::Inch => "in",
        }
    }

    /// `"mm", "cm", "m" or "in"`, for error messages.
    pub fn expected() -> String {
        expected(Self::ALL.iter().map(|u| u.name()))
    }
}

/// An angle unit. Internally every angle is radians.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum AngleUnit {
    /// `deg`
    Deg,
    /// `rad`
    Rad,
}

impl AngleUnit {
    /// every angle unit, in the order they are listed in messages
    pub const ALL: [AngleUnit; 2] = [AngleUnit::Deg, AngleUnit::Rad];

    /// Factor that converts an angle in this unit to radians.
    pub fn to_rad(self) -> f64 {
        match self {
            AngleUnit::Deg => std::f64::consts::PI / 180.0,
            AngleUnit::Rad => 1.0,
        }
    }

    /// The name as written in the files: `deg`, `rad`.
    pub fn name(self) -> &'static str {
        match self {
            AngleUnit::Deg => "deg",
            AngleUnit::Rad => "rad",
        }
    }

    /// `"deg" or "rad"`, for error messages.
    pub fn expected() -> String {
        expected(Self::ALL.iter().map(|u| u.name()))
    }
}

fn expected<'a>(names: impl Iterator<Item = &'a str>) -> String {
    let names: Vec<String> = names.map(|n| format!("\"{n}\"")).collect();
    match names.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
        None => String::new(),
    }
}

/// A unit name that is not one of the known ones.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown length unit {0:?} (expected {expected})", expected = LengthUnit::expected())]
pub struct UnknownLengthUnit(pub String);

/// An angle unit name that is not one of the known ones.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown angle unit {0:?} (expected {expected})", expected = AngleUnit::expected())]
pub struct UnknownAngleUnit(pub String);

impl FromStr for LengthUnit {
    type Err = UnknownLengthUnit;
    /// Exactly the names of [`LengthUnit::name`] (case-sensitive, surrounding blanks ignored).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|u| u.name() == s.trim())
            .ok_or_else(|| UnknownLengthUnit(s.to_string()))
    }
}

impl FromStr for AngleUnit {
    type Err = UnknownAngleUnit;
    /// Exactly the names of [`AngleUnit::name`] (case-sensitive, surrounding blanks ignored).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|u| u.name() == s.trim())
            .ok_or_else(|| UnknownAngleUnit(s.to_string()))
    }
}

impl fmt::Display for LengthUnit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl fmt::Display for AngleUnit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

macro_rules! serde_by_name {
    ($t:ty) => {
        impl Serialize for $t {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.name())
            }
        }
        impl<'de> Deserialize<'de> for $t {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let s = String::deserialize(d)?;
                s.parse().map_err(serde::de::Error::custom)
            }
        }
    };
}
serde_by_name!(LengthUnit);
serde_by_name!(AngleUnit);

/// Each source file of this crate (its path under `src/`) and a hash of its text (FNV-1a, 64
/// bits), made by the build script: the pipeline's stage caches key on the code they run with it.
#[doc(hidden)]
pub const SOURCE_HASHES: &[(&str, u64)] = include!(concat!(env!("OUT_DIR"), "/source_hashes.rs"));

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_reads_back_and_scales() {
        for u in LengthUnit::ALL {
            assert_eq!(u.name().parse::<LengthUnit>(), Ok(u));
        }
        for u in AngleUnit::ALL {
            assert_eq!(u.name().parse::<AngleUnit>(), Ok(u));
        }
        assert_eq!(" m ".parse::<LengthUnit>().unwrap().to_mm(), 1000.0);
        assert_eq!("in".parse::<LengthUnit>().unwrap().to_mm(), 25.4);
        assert_eq!("cm".parse::<LengthUnit>().unwrap().to_mm(), 10.0);
        assert_eq!(
            "deg".parse::<AngleUnit>().unwrap().to_rad(),
            1f64.to_radians()
        );
    }

    #[test]
    fn unknown_names_say_what_is_allowed() {
        let e = "MM".parse::<LengthUnit>().unwrap_err().to_string();
        assert_eq!(
            e,
            "unknown length unit \"MM\" (expected \"mm\", \"cm\", \"m\" or \"in\")"
        );
        let e = "degrees".parse::<AngleUnit>().unwrap_err().to_string();
        assert_eq!(
            e,
            "unknown angle unit \"degrees\" (expected \"deg\" or \"rad\")"
        );
    }
}
