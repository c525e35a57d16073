//! `pipeline simulate`: a realistic session folder from a nominal robot, with its truth kept apart.
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use calib::synthetic::random_unit;
use calib::Robot;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use registration::{Background, MarkerScene, PlyScalar, Stem};
use serde::Serialize;

use crate::cache::write_atomic;
use crate::session::{AngleUnit, MarkerKind, SessionConfig};

mod centres;
mod own_files;
mod template;

use own_files::OwnFiles;

/// simulate's own folder in the session it writes: its manifest and lock.
pub const OWN_DIR: &str = ".pipeline-simulate";

#[derive(clap::Args)]
pub struct SimulateOptions {
    /// `youbot` (the paper's robot) or a robot.toml
    #[arg(long, default_value = "youbot", value_parser = |s: &str| Ok::<_, String>(RobotSource::parse(s)))]
    pub robot: RobotSource,
    #[arg(long, default_value_t = 36)]
    pub scans: usize,
    #[arg(long)]
    pub out: PathBuf,
    /// where to write the truth (true robot, scanner pose, true centres) as JSON
    #[arg(long)]
    pub truth: Option<PathBuf>,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// scan exactly these configurations (a joints.csv in degrees, e.g. from `pipeline plan`)
    #[arg(long)]
    pub joints: Option<PathBuf>,
    /// sphere radius, mm
    #[arg(long, default_value_t = 12.7)]
    pub radius: f64,
    /// scanner noise along the line of sight, mm (σ)
    #[arg(long, default_value_t = 0.02)]
    pub noise: f64,
    /// points on the visible cap of the marker (with --marker-mesh: about six times as many
    /// rays over a field 2.5 marker diameters wide)
    #[arg(long, default_value_t = 8000)]
    pub cap_points: usize,
    /// a CAD-template marker instead of the sphere: `demo` (an asymmetric 40 × 30 × 24 mm
    /// block) or a mesh file in mm (STL, or PLY with faces) whose origin is the tool point.
    /// Scans are ray-cast against the marker, its stem, the flange and a wall.
    #[arg(long)]
    pub marker_mesh: Option<String>,
    /// joint repeatability, degrees (σ)
    #[arg(long, default_value_t = 0.001)]
    pub joint_noise_deg: f64,
    /// scans with a defect (hidden marker, truncated PLY, missing PLY, in turn)
    #[arg(long, default_value_t = 0)]
    pub defects: usize,
    /// unit of the angles in the --joints file (`plan --joint-unit`); the session written uses it
    /// too. Without it, a file whose every angle lies within ±π is refused as ambiguous.
    #[arg(long)]
    pub joint_unit: Option<AngleUnit>,
    /// write into a folder that is not empty: replaces only the files an earlier `simulate`
    /// wrote there (its manifest, `.pipeline-simulate/manifest.json`), never another file
    #[arg(long)]
    pub force: bool,
    /// an instrument that measures centres (laser tracker, CMM, motion capture) instead of a
    /// scanner: writes centres.csv (one frame, isotropic noise `--noise` per coordinate) and no
    /// scans
    #[arg(long, conflicts_with_all = ["marker_mesh", "defects"])]
    pub centres: bool,
    /// with --centres: `[measurement] observations` of the session written
    #[arg(long, value_enum, default_value_t = crate::session::Observations::Distances)]
    pub observations: crate::session::Observations,
    /// every joint's compliance under gravity, rad/(N·m) (mm/N for a prismatic joint): the
    /// joints reach `θ + compliance × torque(θ)`, the torques from the robot's masses (its
    /// robot.toml `mass_kg`, a UR10's for `ur-like`, else made up along the links), which the
    /// session's robot.toml then carries
    #[arg(long)]
    pub compliance: Option<f64>,
    /// the true robot, a robot.toml (e.g. an earlier simulation's truth, changed): another
    /// session of the same robot, or of one that changed. Without it the truth is the nominal
    /// perturbed by --seed (the poses and noise are the seed's either way)
    #[arg(long)]
    pub true_robot: Option<PathBuf>,
}

/// `--robot`: a built-in preset ([`calib::presets::NAMED`]) or a robot.toml.
#[derive(Clone)]
pub enum RobotSource {
    Preset(Robot),
    File(PathBuf),
}

impl RobotSource {
    pub fn parse(s: &str) -> RobotSource {
        match calib::presets::by_name(s) {
            Some(r) => RobotSource::Preset(r),
            None => RobotSource::File(PathBuf::from(s)),
        }
    }

    pub fn load(&self) -> Result<(Robot, String)> {
        match self {
            RobotSource::Preset(r) => {
                let text = r.to_toml_string();
                Ok((r.clone(), text))
            }
            RobotSource::File(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("{}: cannot read the robot model", path.display()))?;
                let r = Robot::from_toml_str(&text)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
                Ok((r, text))
            }
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Defect {
    /// the sphere is hidden: only background and stray points
    MarkerHidden,
    /// the PLY file is cut short
    Truncated,
    /// a joints row with no PLY file
    MissingScan,
}

#[derive(Serialize)]
pub struct TruthScan {
    pub scan: String,
    /// commanded joint angles as written to joints.csv (rad)
    pub theta_commanded: Vec<f64>,
    /// joint angles the robot really took (rad)
    pub theta_true: Vec<f64>,
    /// true marker centre in the scanner frame (mm)
    pub center_scanner: [f64; 3],
    pub defect: Option<Defect>,
    /// --marker-mesh: scan points on the marker (the rest: stem, flange, wall)
    #[serde(skip_serializing_if = "Option::is_none")]
    pub marker_points: Option<usize>,
    /// --marker-mesh: the marker's true pose, 4×4 row-major (mm)
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scanner_from_template: Option<[[f64; 4]; 4]>,
}

#[derive(Serialize)]
pub struct Truth {
    pub seed: u64,
    /// the true robot, with the home offsets absorbed (robot.toml schema)
    pub true_robot_toml: String,
    pub home_offsets_rad: Vec<f64>,
    /// 4×4 row-major, mm
    pub scanner_from_base: [[f64; 4]; 4],
    pub noise_sigma_mm: f64,
    pub joint_noise_deg: f64,
    pub radius_mm: f64,
    /// `--compliance`: every joint's compliance, rad/(N·m)
    #[serde(skip_serializing_if = "Option::is_none")]
    pub compliance_rad_per_nm: Option<f64>,
    pub scans: Vec<TruthScan>,
}

/// `--compliance`: the robot's masses and the compliance every joint has.
pub(super) struct Sag {
    gravity: calib::gravity::GravityModel,
    compliance: f64,
}

impl Sag {
    /// The masses of `nominal` (its robot.toml's, a UR10's for the `ur-like` preset, else made
    /// up along the links: 4 kg on the first, 0.5 kg less on each next, at least 0.5), and the
    /// robot.toml that carries them.
    fn of(opts: &SimulateOptions, nominal: &Robot, text: &str) -> Result<Option<(Sag, String)>> {
        let Some(compliance) = opts.compliance else {
            return Ok(None);
        };
        if !compliance.is_finite() || compliance.abs() > 1.0 {
            bail!("--compliance: {compliance} is not a compliance in [-1, 1] rad/(N·m)");
        }
        let own = calib::robot::bodies_from_toml(text, nominal)
            .map_err(|e| anyhow::anyhow!("--robot: {e}"))?;
        let gravity = if !own.is_empty() {
            calib::gravity::GravityModel {
                direction: -nalgebra::Vector3::z(),
                bodies: own,
            }
        } else if nominal.name == calib::presets::ur_like().name {
            calib::presets::ur_like_gravity()
        } else {
            let masses: Vec<f64> = (0..nominal.dof())
                .map(|k| (4.0 - 0.5 * k as f64).max(0.5))
                .collect();
            calib::gravity::along_links(nominal, &masses, nalgebra::Vector3::zeros())
        };
        let text = calib::robot::toml_with_masses(nominal, &gravity.bodies);
        Ok(Some((
            Sag {
                gravity,
                compliance,
            },
            text,
        )))
    }

    /// The joint values `truth` reaches at `theta` under its own masses' torques.
    pub(super) fn reached(&self, truth: &Robot, theta: Vec<f64>) -> Vec<f64> {
        let all: Vec<usize> = (0..theta.len()).collect();
        let c = vec![self.compliance; theta.len()];
        self.gravity.deflected(truth, &theta, &all, &c)
    }
}

/// Joint values with their noise, and deflected under gravity with `--compliance`.
pub(super) fn reached(
    sag: Option<&Sag>,
    truth: &Robot,
    theta: &[f64],
    noise: &Normal<f64>,
    rng: &mut ChaCha8Rng,
) -> Vec<f64> {
    let noisy: Vec<f64> = theta.iter().map(|t| t + noise.sample(rng)).collect();
    match sag {
        Some(s) => s.reached(truth, noisy),
        None => noisy,
    }
}

/// Every option value in its range, so that no value reaches a panic further on.
fn check_options(o: &SimulateOptions) -> Result<()> {
    let positive = |name: &str, v: f64| {
        if v.is_finite() && v > 0.0 && v <= 1e4 {
            Ok(())
        } else {
            Err(anyhow::anyhow!("--{name}: {v} is not in (0, 10000] mm"))
        }
    };
    positive("radius", o.radius)?;
    if !(o.noise.is_finite() && (0.0..=10.0).contains(&o.noise)) {
        bail!("--noise: {} is not a σ in [0, 10] mm", o.noise);
    }
    if !(o.joint_noise_deg.is_finite() && (0.0..=10.0).contains(&o.joint_noise_deg)) {
        bail!(
            "--joint-noise-deg: {} is not a σ in [0, 10] degrees",
            o.joint_noise_deg
        );
    }
    if !(1..=10_000_000).contains(&o.cap_points) {
        bail!("--cap-points: {} is not in [1, 10000000]", o.cap_points);
    }
    if o.joints.is_none() && o.scans > 100_000 {
        bail!("--scans: {} is more than 100000", o.scans);
    }
    Ok(())
}

/// `--true-robot`: a robot.toml with the nominal's joints (their number and kinds).
fn true_robot(path: &Path, nominal: &Robot) -> Result<Robot> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--true-robot {}: cannot read", path.display()))?;
    let robot = Robot::from_toml_str(&text)
        .map_err(|e| anyhow::anyhow!("--true-robot {}: {e}", path.display()))?;
    let kinds = |r: &Robot| {
        r.joints
            .iter()
            .map(|j| j.is_prismatic())
            .collect::<Vec<_>>()
    };
    if kinds(&robot) != kinds(nominal) || robot.markers.len() != nominal.markers.len() {
        bail!(
            "--true-robot {}: {} joints and {} markers; the nominal robot has {} and {}",
            path.display(),
            robot.dof(),
            robot.markers.len(),
            nominal.dof(),
            nominal.markers.len()
        );
    }
    Ok(robot)
}

/// A robot with realistic errors: each axis tilted 0.2–0.5° about a direction perpendicular to
/// it and moved 0.5–1 mm perpendicular to it, the marker point moved ~1 mm, and home offsets of
/// ~0.2° (σ) absorbed into the screws.
pub fn perturb(nominal: &Robot, rng: &mut impl Rng) -> (Robot, Vec<f64>) {
    let mut r = nominal.clone();
    for j in r.joints.iter_mut() {
        let perp = random_perpendicular(&j.axis, rng);
        let tilt = rng.random_range(0.2f64..0.5).to_radians();
        j.axis = Rotation3::from_axis_angle(&Unit::new_normalize(perp), tilt) * j.axis;
        let shift = random_perpendicular(&j.axis, rng) * rng.random_range(0.5..1.0);
        j.point += shift;
    }
    let d = random_unit(rng);
    r.tool += d * rng.random_range(0.7..1.3);
    // (a prismatic joint's offset is the same share of its travel: 0.2° ↔ 0.06%)
    let normal = Normal::new(0.0, 0.2f64.to_radians()).expect("σ > 0");
    let offsets: Vec<f64> = r
        .joints
        .iter()
        .map(|j| j.step_like(normal.sample(rng)))
        .collect();
    (r.with_home_offsets(&offsets), offsets)
}

fn random_perpendicular(axis: &Vector3<f64>, rng: &mut impl Rng) -> Vector3<f64> {
    loop {
        let v = random_unit(rng);
        let p = v - axis * axis.dot(&v);
        if p.norm() > 0.1 {
            return p.normalize();
        }
    }
}

/// Configurations within the limits (10% margin), rounded to 0.001° (0.001 mm for a prismatic
/// joint) as a technician would type them.
fn random_configurations(robot: &Robot, n: usize, rng: &mut impl Rng) -> Vec<Vec<f64>> {
    (0..n)
        .map(|_| {
            robot
                .joints
                .iter()
                .map(|j| {
                    let (lo, hi) = j
                        .limits
                        .unwrap_or((-std::f64::consts::PI, std::f64::consts::PI));
                    let m = 0.1 * (hi - lo);
                    let v = rng.random_range(lo + m..hi - m);
                    if j.is_prismatic() {
                        (v * 1000.0).round() / 1000.0 // 1 µm steps
                    } else {
                        ((v.to_degrees() * 1000.0).round() / 1000.0).to_radians()
                    }
                })
                .collect()
        })
        .collect()
}

/// The scanner 900 mm in front of the middle of the marker's workspace, looking at it.
fn place_scanner(robot: &Robot, configs: &[Vec<f64>], rng: &mut impl Rng) -> Isometry3<f64> {
    let n = configs.len().max(1) as f64;
    let centre = configs
        .iter()
        .map(|t| robot.tool_point(t))
        .fold(Vector3::zeros(), |a, b| a + b)
        / n;
    let azimuth = rng.random_range(-0.6..0.6f64);
    let elevation = rng.random_range(0.2..0.5f64);
    let dir = Vector3::new(
        elevation.cos() * azimuth.cos(),
        elevation.cos() * azimuth.sin(),
        elevation.sin(),
    );
    let eye = centre + dir * 900.0;
    // scanner frame: z along the line of sight, x roughly horizontal
    let z = (centre - eye).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let base_from_scanner_rot =
        Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
    let base_from_scanner = Isometry3::from_parts(
        Translation3::from(eye),
        UnitQuaternion::from_rotation_matrix(&base_from_scanner_rot),
    );
    base_from_scanner.inverse()
}

/// The unit of a --joints file: as given, else degrees unless every angle lies within ±π (then the
/// file may be radians, e.g. `plan --joint-unit rad`, and reading it as degrees would silently
/// give a session at nearly the home pose).
fn planned_unit(path: &Path, given: Option<AngleUnit>) -> Result<AngleUnit> {
    if let Some(u) = given {
        return Ok(u);
    }
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read the joints table", path.display()))?;
    let values: Vec<f64> = text
        .lines()
        .skip(1)
        .flat_map(|l| l.split(',').skip(1).map(str::to_string).collect::<Vec<_>>())
        .filter_map(|v| v.trim().parse::<f64>().ok())
        .collect();
    let largest = values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if largest > 0.0 && largest <= std::f64::consts::PI + 1e-9 {
        bail!(
            "{}: every angle is within ±π (largest {largest}): are they radians? say --joint-unit rad or --joint-unit deg (the unit given to `pipeline plan --joint-unit`)",
            path.display()
        );
    }
    Ok(AngleUnit::Deg)
}

fn read_planned(
    path: &Path,
    robot: &Robot,
    units: &crate::session::JointUnits,
) -> Result<(Vec<String>, Vec<Vec<f64>>)> {
    let rows = crate::session::read_joints(path, robot, units)?;
    let mut ids = Vec::new();
    let mut configs = Vec::new();
    for (id, rows) in crate::scan_id::sorted(rows) {
        let row = &rows[0];
        let theta = row
            .theta
            .clone()
            .map_err(|e| anyhow::anyhow!("{}: line {}: {e}", path.display(), row.line))?;
        ids.push(id);
        configs.push(theta);
    }
    Ok((ids, configs))
}

/// The scan ids and commanded configurations: those of `--joints`, or `--scans` random ones.
fn configurations(
    opts: &SimulateOptions,
    nominal: &Robot,
    units: &crate::session::JointUnits,
    rng: &mut ChaCha8Rng,
) -> Result<(Vec<String>, Vec<Vec<f64>>)> {
    match &opts.joints {
        Some(path) => read_planned(path, nominal, units),
        None => {
            if opts.scans < 2 {
                bail!(
                    "--scans: {} is too few: a distance needs two scans",
                    opts.scans
                );
            }
            let configs = random_configurations(nominal, opts.scans, rng);
            Ok((
                (1..=opts.scans).map(|i| format!("{i:04}")).collect(),
                configs,
            ))
        }
    }
}

/// The direction the stem leaves the marker: towards the last joint axis (or along it, for a
/// marker on the axis).
fn stem_direction(nominal: &Robot, truth_robot: &Robot) -> Vector3<f64> {
    let last = nominal.joints.last().expect("a robot has joints");
    let d = last.point - truth_robot.tool;
    let perp = d - last.axis * last.axis.dot(&d);
    if perp.norm() > 1.0 {
        perp.normalize()
    } else {
        -last.axis
    }
}

/// The files the simulation writes (a scan whose defect is a missing PLY has none).
fn planned_files(
    ids: &[String],
    defect_slots: &[usize],
    mesh_marker: Option<&template::MeshMarker>,
) -> Vec<String> {
    let mut planned: Vec<String> = ids
        .iter()
        .enumerate()
        .filter(|(i, _)| {
            defect_slots
                .iter()
                .position(|s| s == i)
                .is_none_or(|k| k % 3 != 2)
        })
        .map(|(_, id)| format!("scans/{id}.ply"))
        .collect();
    planned.extend(["session.toml", "robot.toml", "joints.csv"].map(String::from));
    if let Some(m) = mesh_marker {
        planned.push(m.file_name.clone());
    }
    planned
}

/// A rigid transform as its 4×4 matrix, row by row.
fn rows_of(g: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let m = g.to_homogeneous();
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

/// A scan's joints.csv line: planned angles keep their digits (shortest round trip), random ones
/// are 0.001° steps; prismatic values in robot.toml's length unit, shortest round trip.
fn joints_line(
    opts: &SimulateOptions,
    id: &str,
    theta: &[f64],
    nominal: &Robot,
    units: &crate::session::JointUnits,
) -> String {
    let degs: Vec<String> = theta
        .iter()
        .zip(&nominal.joints)
        .map(|(t, j)| match opts.joints {
            _ if j.is_prismatic() => format!("{:?}", t / units.length_mm),
            Some(_) => format!("{:?}", t / units.angle.to_rad()),
            None => format!("{:.3}", t.to_degrees()),
        })
        .collect();
    format!("{id},{}\n", degs.join(","))
}

/// Writes the session folder and returns its truth.
#[expect(
    clippy::too_many_lines,
    reason = "one pass over the scans that draws each one's joint noise, defect and scene from the one seeded generator in a fixed order, which is what makes a session reproducible byte for byte."
)]
pub fn simulate(opts: &SimulateOptions) -> Result<Truth> {
    let (nominal, nominal_text) = opts.robot.load()?;
    let sag = Sag::of(opts, &nominal, &nominal_text)?;
    let (sag, nominal_text) = match sag {
        Some((s, text)) => (Some(s), text),
        None => (None, nominal_text),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let (perturbed, offsets) = perturb(&nominal, &mut rng);
    let (truth_robot, offsets) = match &opts.true_robot {
        Some(path) => (true_robot(path, &nominal)?, vec![0.0; nominal.dof()]),
        None => (perturbed, offsets),
    };
    check_options(opts)?;
    let unit = match &opts.joints {
        Some(path) => planned_unit(path, opts.joint_unit)?,
        None => opts.joint_unit.unwrap_or(AngleUnit::Deg),
    };
    let units = crate::session::JointUnits::of_robot_toml(unit, &nominal_text);
    let (ids, configs) = configurations(opts, &nominal, &units, &mut rng)?;
    let scanner_from_base = place_scanner(&truth_robot, &configs, &mut rng);
    if opts.centres {
        let setup = centres::Setup {
            nominal: &nominal,
            nominal_text: &nominal_text,
            truth_robot: &truth_robot,
            offsets,
            unit,
            units: &units,
            instrument_from_base: scanner_from_base,
            sag: sag.as_ref(),
        };
        return centres::simulate(opts, setup, &ids, &configs, &mut rng);
    }
    let mesh_marker = opts
        .marker_mesh
        .as_deref()
        .map(template::MeshMarker::load)
        .transpose()?;

    if opts.defects >= ids.len() {
        bail!(
            "--defects: {} defects need more than {} scans",
            opts.defects,
            ids.len()
        );
    }
    // spread evenly, never two on one scan
    let step = (ids.len() / (opts.defects + 1)).max(1);
    let defect_slots: Vec<usize> = (0..opts.defects).map(|k| (k + 1) * step - 1).collect();
    let joint_noise = Normal::new(0.0, opts.joint_noise_deg.to_radians().max(1e-15)).expect("σ");
    let to_axis = stem_direction(&nominal, &truth_robot);
    let stem_robot = Robot {
        tool: truth_robot.tool + to_axis * 40.0,
        markers: Vec::new(),
        ..truth_robot.clone()
    };

    let scans_dir = opts.out.join("scans");
    let planned = planned_files(&ids, &defect_slots, mesh_marker.as_ref());
    let mut own = OwnFiles::open(&opts.out, &planned, opts.force)?;
    std::fs::create_dir_all(&scans_dir)
        .with_context(|| format!("{}: cannot create", scans_dir.display()))?;

    let mut truth_scans = Vec::new();
    let mut joints_csv = format!("scan,{}\n", nominal.joint_names().join(","));
    for (i, (id, theta)) in ids.iter().zip(&configs).enumerate() {
        let defect = defect_slots
            .iter()
            .position(|&s| s == i)
            .map(|k| [Defect::MarkerHidden, Defect::Truncated, Defect::MissingScan][k % 3]);
        let theta_true = reached(sag.as_ref(), &truth_robot, theta, &joint_noise, &mut rng);
        let centre_base = truth_robot.tool_point(&theta_true);
        let centre = scanner_from_base * Point3::from(centre_base);
        let stem_tip = scanner_from_base * Point3::from(stem_robot.tool_point(&theta_true));
        let (points, marker_points, true_pose) = match &mesh_marker {
            Some(marker) => {
                let scanner_from_template = scanner_from_base
                    * template::isometry_of(&truth_robot.pose(&theta_true))
                    * template::home_pose(&truth_robot.tool, &to_axis);
                let (points, on) = template::render(
                    marker,
                    &scanner_from_template,
                    6 * opts.cap_points,
                    opts.noise,
                    defect == Some(Defect::MarkerHidden),
                    &mut rng,
                );
                (points, Some(on), Some(rows_of(&scanner_from_template)))
            }
            None => (
                sphere_scan(opts, centre, stem_tip, defect, &mut rng),
                None,
                None,
            ),
        };
        let mut bytes = Vec::new();
        registration::write_ply_binary(&mut bytes, &points, None, PlyScalar::F32)?;
        match defect {
            Some(Defect::Truncated) => bytes.truncate(bytes.len() * 3 / 5),
            Some(Defect::MissingScan) => bytes.clear(),
            _ => {}
        }
        if defect != Some(Defect::MissingScan) {
            own.write(&format!("scans/{id}.ply"), &bytes)?;
        }
        joints_csv.push_str(&joints_line(opts, id, theta, &nominal, &units));
        truth_scans.push(TruthScan {
            scan: id.clone(),
            theta_commanded: theta.clone(),
            theta_true,
            center_scanner: [centre.x, centre.y, centre.z],
            defect,
            marker_points,
            scanner_from_template: true_pose,
        });
    }
    let session_toml = session_toml(opts, unit, mesh_marker.as_ref());
    own.write("session.toml", session_toml.as_bytes())?;
    own.write("robot.toml", nominal_text.as_bytes())?;
    own.write("joints.csv", joints_csv.as_bytes())?;
    if let Some(m) = &mesh_marker {
        own.write(&m.file_name, &m.bytes)?;
    }
    own.finish()?;

    let truth = Truth {
        seed: opts.seed,
        true_robot_toml: truth_robot.to_toml_string(),
        home_offsets_rad: offsets,
        scanner_from_base: rows_of(&scanner_from_base),
        noise_sigma_mm: opts.noise,
        joint_noise_deg: opts.joint_noise_deg,
        radius_mm: opts.radius,
        compliance_rad_per_nm: opts.compliance,
        scans: truth_scans,
    };
    write_truth(opts, &truth)?;
    Ok(truth)
}

/// The truth as JSON at `--truth`, if given.
fn write_truth(opts: &SimulateOptions, truth: &Truth) -> Result<()> {
    if let Some(path) = &opts.truth {
        write_atomic(
            path,
            (serde_json::to_string_pretty(truth)? + "\n").as_bytes(),
        )?;
    }
    Ok(())
}

/// What session.toml's `joint_repeatability_deg` is, said in a simulated session's comment.
pub(crate) const JOINT_REPEATABILITY_NOTE: &str = "joint_repeatability_deg is the robot's joint repeatability (σ): a prior of the noise model, which is estimated from the residuals";

/// The session.toml of a simulated session.
fn session_toml(
    opts: &SimulateOptions,
    unit: AngleUnit,
    mesh_marker: Option<&template::MeshMarker>,
) -> String {
    let mut config = SessionConfig::new("robot.toml", "joints.csv", unit);
    match mesh_marker {
        Some(m) => {
            config.marker.kind = MarkerKind::Template;
            config.marker.template = Some(m.file_name.clone());
            config.marker.tool_point = Some([0.0; 3]);
        }
        None => config.marker.radius = Some(opts.radius),
    }
    config.measurement.joint_repeatability_deg = opts.joint_noise_deg;
    config.to_toml(&format!(
        "made by `pipeline simulate --seed {}`\n{JOINT_REPEATABILITY_NOTE}",
        opts.seed
    ))
}

/// One scan of the sphere marker (hand-sampled cap, stem, background and strays).
fn sphere_scan(
    opts: &SimulateOptions,
    centre: Point3<f64>,
    stem_tip: Point3<f64>,
    defect: Option<Defect>,
    rng: &mut impl Rng,
) -> Vec<Point3<f64>> {
    let sight = centre.coords.normalize();
    let scene = MarkerScene {
        center: centre,
        radius: opts.radius,
        scanner_origin: Point3::origin(),
        cap_points: if defect == Some(Defect::MarkerHidden) {
            0
        } else {
            opts.cap_points
        },
        max_incidence_deg: 75.0,
        noise_sigma: opts.noise,
        stem: Some(Stem {
            direction: (stem_tip - centre).normalize(),
            length: 60.0,
            radius: 4.0,
            points: opts.cap_points / 5,
        }),
        background: Some(Background {
            point: centre + sight * 150.0,
            normal: -sight,
            half_size: 90.0,
            points: opts.cap_points * 3 / 2,
        }),
        stray_points: opts.cap_points / 20,
        stray_half_size: 60.0,
    };
    registration::render_marker_scene(&scene, rng)
}
