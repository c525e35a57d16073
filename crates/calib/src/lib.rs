//! Kinematic calibration core: se(3), the product-of-exponentials robot model, the adjoint
//! distance-error model of Shen et al. (2018), identifiability analysis and identification.
//!
//! All lengths are millimetres and all angles radians; conversions happen in
//! [`Robot::from_toml_str`] / [`Robot::to_toml_string`]. See `docs/model.md`.
//!
//! The public modules, in the order the pipeline uses them:
//!
//! - [`robot`]: [`Robot`], its joints and marker points, forward kinematics, robot.toml;
//!   [`urdf`]: a URDF chain as a robot, and the calibrated URDF; [`presets`]: built-in robots.
//! - [`se3`]: hat/vee, exponential, logarithm, adjoint, the rigid motion `Rigid`.
//! - [`model`]: the adjoint error parameters and the distance-error Jacobian (eq. 6–21).
//! - [`pairs`]: the paper's measurement methods ([`Method`], [`Pair`]); [`observation`]: a
//!   scan's measured centre ([`ScanCentre`]) and the one rule of which centres may be compared
//!   ([`Comparable`]).
//! - [`identifiability`]: the rank and null space of the Jacobian ([`analyze`]).
//! - [`identify`](mod@identify): Gauss–Newton / Levenberg–Marquardt identification ([`identify()`]).
//! - [`calibrate`](mod@calibrate): identification with cross-validated model choice, a noise model and the
//!   accuracy on left-out scans ([`calibrate()`]); [`offsets`]: joint offsets only.
//! - [`planning`]: which configurations to scan, and the accuracy to expect.
//! - [`dh`]: Denavit–Hartenberg export; [`compensate`]: corrected joint targets.
//! - [`compare`](mod@compare): has the robot changed between two calibrations ([`compare()`]);
//!   [`stats`]: the χ², F and normal tails its p-values come from.
//! - [`synthetic`]: random directions and configurations (random and perturbed robots with the
//!   `testing` feature, for tests and benchmarks).
//!
//! The items most callers need are re-exported at the top.
#![warn(missing_docs)]
// product code: a function over 80 lines (clippy.toml) is split by its steps, or says why
// it is one piece with #[expect(clippy::too_many_lines, reason = "…")] (tests may be long)
#![warn(clippy::too_many_lines)]

pub mod calibrate;
pub mod compare;
pub mod compensate;
pub mod dh;
mod gauss_newton;
pub mod gravity;
pub mod identifiability;
pub mod identify;
mod linalg;
pub mod model;
pub mod observation;
pub mod offsets;
pub mod pairs;
pub mod planning;
pub mod presets;
pub mod robot;
pub mod se3;
pub mod stats;
pub mod synthetic;
pub mod ur;
pub mod urdf;

pub use calibrate::{
    calibrate, calibrate_with_progress, Accuracy, CalibrateOptions, Calibration, Family,
    FamilyScore, NoiseModel,
};
pub use compare::{compare, CompareOptions, Comparison};
pub use identifiability::{analyze, Identifiability};
pub use identify::{
    identify, predicted_distance, Identification, IdentifyError, IdentifyOptions, IterationStats,
    Measurement, ParameterEstimate,
};
pub use observation::{Comparable, ScanCentre};
pub use pairs::{Method, Pair};
pub use robot::{Joint, JointKind, Robot, RobotError};

/// Each source file of this crate (its path under `src/`) and a hash of its text (FNV-1a, 64
/// bits), made by the build script: the pipeline's stage caches key on the code they run with it.
#[doc(hidden)]
pub const SOURCE_HASHES: &[(&str, u64)] = include!(concat!(env!("OUT_DIR"), "/source_hashes.rs"));
