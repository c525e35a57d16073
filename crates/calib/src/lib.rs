//! Kinematic calibration core: se(3), the product-of-exponentials robot model, the adjoint
//! distance-error model of Shen et al. (2018), identifiability analysis and identification.
//!
//! All lengths are millimetres and all angles radians; conversions happen in
//! [`Robot::from_toml_str`] / [`Robot::to_toml_string`]. See `docs/model.md`.

pub mod calibrate;
pub mod compensate;
pub mod dh;
mod gauss_newton;
pub mod identifiability;
pub mod identify;
pub mod linalg;
pub mod model;
pub mod offsets;
pub mod pairs;
pub mod planning;
pub mod presets;
pub mod robot;
pub mod se3;
pub mod synthetic;
pub mod urdf;

pub use calibrate::{calibrate, Accuracy, CalibrateOptions, Calibration, NoiseModel, ScanCentre};
pub use identifiability::{analyze, Identifiability};
pub use identify::{
    identify, predicted_distance, Identification, IdentifyError, IdentifyOptions, IterationStats,
    Measurement, ParameterEstimate,
};
pub use pairs::{Method, Pair};
pub use robot::{Joint, JointKind, Robot, RobotError};
