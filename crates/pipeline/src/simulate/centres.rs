//! `pipeline simulate --centres`: a session of marker centres measured by an instrument that
//! stays put (laser tracker, CMM, motion capture): centres.csv in one frame, no scans.
use anyhow::Result;
use calib::Robot;
use nalgebra::{Isometry3, Point3};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::own_files::OwnFiles;
use super::{joints_line, rows_of, write_truth, SimulateOptions, Truth, TruthScan};
use crate::session::{AngleUnit, JointUnits, SessionConfig};

/// What the simulation drew before the measurements: the robots, units and the instrument.
pub(super) struct Setup<'a> {
    pub(super) nominal: &'a Robot,
    pub(super) nominal_text: &'a str,
    pub(super) truth_robot: &'a Robot,
    pub(super) offsets: Vec<f64>,
    pub(super) unit: AngleUnit,
    pub(super) units: &'a JointUnits,
    pub(super) instrument_from_base: Isometry3<f64>,
    /// `--compliance`
    pub(super) sag: Option<&'a super::Sag>,
}

/// Writes the centres session and returns its truth (`center_scanner`: the true centre in the
/// instrument's frame, before its noise).
pub(super) fn simulate(
    opts: &SimulateOptions,
    setup: Setup,
    ids: &[String],
    configs: &[Vec<f64>],
    rng: &mut ChaCha8Rng,
) -> Result<Truth> {
    let planned: Vec<String> = ["session.toml", "robot.toml", "joints.csv", "centres.csv"]
        .map(String::from)
        .to_vec();
    let mut own = OwnFiles::open(&opts.out, &planned, opts.force)?;
    let joint_noise = Normal::new(0.0, opts.joint_noise_deg.to_radians().max(1e-15)).expect("σ");
    let noise = Normal::new(0.0, opts.noise.max(1e-15)).expect("σ");
    let nominal = setup.nominal;
    let mut joints_csv = format!("scan,{}\n", nominal.joint_names().join(","));
    let mut centres_csv = String::from("scan,x,y,z\n");
    let mut truth_scans = Vec::with_capacity(ids.len());
    for (id, theta) in ids.iter().zip(configs) {
        let theta_true = super::reached(setup.sag, setup.truth_robot, theta, &joint_noise, rng);
        let centre =
            setup.instrument_from_base * Point3::from(setup.truth_robot.tool_point(&theta_true));
        let measured: Vec<f64> = centre.iter().map(|c| c + noise.sample(rng)).collect();
        joints_csv.push_str(&joints_line(opts, id, theta, nominal, setup.units));
        // nanometres: far below any instrument's noise
        centres_csv.push_str(&format!(
            "{id},{:.6},{:.6},{:.6}\n",
            measured[0], measured[1], measured[2]
        ));
        truth_scans.push(TruthScan {
            scan: id.clone(),
            theta_commanded: theta.clone(),
            theta_true,
            center_scanner: [centre.x, centre.y, centre.z],
            defect: None,
            marker_points: None,
            scanner_from_template: None,
        });
    }
    own.write("session.toml", session_toml(opts, setup.unit).as_bytes())?;
    own.write("robot.toml", setup.nominal_text.as_bytes())?;
    own.write("joints.csv", joints_csv.as_bytes())?;
    own.write("centres.csv", centres_csv.as_bytes())?;
    own.finish()?;
    let truth = Truth {
        seed: opts.seed,
        true_robot_toml: setup.truth_robot.to_toml_string(),
        home_offsets_rad: setup.offsets,
        scanner_from_base: rows_of(&setup.instrument_from_base),
        noise_sigma_mm: opts.noise,
        joint_noise_deg: opts.joint_noise_deg,
        radius_mm: 0.0,
        compliance_rad_per_nm: opts.compliance,
        scans: truth_scans,
    };
    write_truth(opts, &truth)?;
    Ok(truth)
}

/// The session.toml of a centres session.
fn session_toml(opts: &SimulateOptions, unit: AngleUnit) -> String {
    let mut config = SessionConfig::new("robot.toml", "joints.csv", unit);
    config.centres = Some("centres.csv".into());
    config.measurement.observations = opts.observations;
    config.measurement.joint_repeatability_deg = opts.joint_noise_deg;
    config.to_toml(&format!(
        "made by `pipeline simulate --centres --seed {}`\n{}",
        opts.seed,
        super::JOINT_REPEATABILITY_NOTE
    ))
}
