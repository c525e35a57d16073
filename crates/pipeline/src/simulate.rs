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
    /// points on the visible cap of the marker
    #[arg(long, default_value_t = 8000)]
    pub cap_points: usize,
    /// joint repeatability, degrees (σ)
    #[arg(long, default_value_t = 0.001)]
    pub joint_noise_deg: f64,
    /// scans with a defect (hidden marker, truncated PLY, missing PLY, in turn)
    #[arg(long, default_value_t = 0)]
    pub defects: usize,
}

#[derive(Clone)]
pub enum RobotSource {
    Youbot,
    File(PathBuf),
}

impl RobotSource {
    pub fn parse(s: &str) -> RobotSource {
        if s == "youbot" {
            RobotSource::Youbot
        } else {
            RobotSource::File(PathBuf::from(s))
        }
    }

    pub fn load(&self) -> Result<(Robot, String)> {
        match self {
            RobotSource::Youbot => {
                let r = calib::presets::youbot();
                let text = r.to_toml_string();
                Ok((r, text))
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
    pub scans: Vec<TruthScan>,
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
    let normal = Normal::new(0.0, 0.2f64.to_radians()).expect("σ > 0");
    let offsets: Vec<f64> = (0..r.dof()).map(|_| normal.sample(rng)).collect();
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

/// Configurations within the limits (10% margin), rounded to 0.001° as a technician would type them.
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
                    let deg = rng.random_range(lo + m..hi - m).to_degrees();
                    ((deg * 1000.0).round() / 1000.0).to_radians()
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

fn read_planned(path: &Path, robot: &Robot) -> Result<(Vec<String>, Vec<Vec<f64>>)> {
    let rows = crate::session::read_joints(path, robot, crate::session::AngleUnit::Deg)?;
    let mut ids = Vec::new();
    let mut configs = Vec::new();
    for (id, rows) in rows {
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

pub fn simulate(opts: &SimulateOptions) -> Result<Truth> {
    let (nominal, nominal_text) = opts.robot.load()?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let (truth_robot, offsets) = perturb(&nominal, &mut rng);
    let (ids, configs) = match &opts.joints {
        Some(path) => read_planned(path, &nominal)?,
        None => {
            if opts.scans < 2 {
                bail!(
                    "--scans: {} is too few: a distance needs two scans",
                    opts.scans
                );
            }
            let configs = random_configurations(&nominal, opts.scans, &mut rng);
            (
                (1..=opts.scans).map(|i| format!("{i:04}")).collect(),
                configs,
            )
        }
    };
    let scanner_from_base = place_scanner(&truth_robot, &configs, &mut rng);

    let scans_dir = opts.out.join("scans");
    std::fs::create_dir_all(&scans_dir)
        .with_context(|| format!("{}: cannot create", scans_dir.display()))?;
    // a simulated session replaces the old one completely
    for entry in std::fs::read_dir(&scans_dir)? {
        let p = entry?.path();
        if p.extension().is_some_and(|e| e.eq_ignore_ascii_case("ply")) {
            std::fs::remove_file(&p)?;
        }
    }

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
    // the stem leaves the sphere towards the last joint axis (or along it, for a marker on the axis)
    let last = nominal.joints.last().expect("a robot has joints");
    let to_axis = {
        let d = last.point - truth_robot.tool;
        let perp = d - last.axis * last.axis.dot(&d);
        if perp.norm() > 1.0 {
            perp.normalize()
        } else {
            -last.axis
        }
    };
    let stem_robot = Robot {
        tool: truth_robot.tool + to_axis * 40.0,
        ..truth_robot.clone()
    };

    let mut truth_scans = Vec::new();
    let mut joints_csv = format!("scan,{}\n", nominal.joint_names().join(","));
    for (i, (id, theta)) in ids.iter().zip(&configs).enumerate() {
        let defect = defect_slots
            .iter()
            .position(|&s| s == i)
            .map(|k| [Defect::MarkerHidden, Defect::Truncated, Defect::MissingScan][k % 3]);
        let theta_true: Vec<f64> = theta
            .iter()
            .map(|t| t + joint_noise.sample(&mut rng))
            .collect();
        let centre_base = truth_robot.tool_point(&theta_true);
        let centre = scanner_from_base * Point3::from(centre_base);
        let stem_tip = scanner_from_base * Point3::from(stem_robot.tool_point(&theta_true));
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
        let points = registration::render_marker_scene(&scene, &mut rng);
        let mut bytes = Vec::new();
        registration::write_ply_binary(&mut bytes, &points, None, PlyScalar::F32)?;
        match defect {
            Some(Defect::Truncated) => bytes.truncate(bytes.len() * 3 / 5),
            Some(Defect::MissingScan) => bytes.clear(),
            _ => {}
        }
        if defect != Some(Defect::MissingScan) {
            write_atomic(&scans_dir.join(format!("{id}.ply")), &bytes)?;
        }
        let degs: Vec<String> = theta
            .iter()
            .map(|t| format!("{:.3}", t.to_degrees()))
            .collect();
        joints_csv.push_str(&format!("{id},{}\n", degs.join(",")));
        truth_scans.push(TruthScan {
            scan: id.clone(),
            theta_commanded: theta.clone(),
            theta_true,
            center_scanner: [centre.x, centre.y, centre.z],
            defect,
        });
    }
    let session_toml = format!(
        "# made by `pipeline simulate --seed {seed}`\nrobot = \"robot.toml\"\njoints = \"joints.csv\"\nscans = \"scans\"\njoint_unit = \"deg\"\n\n[marker]\nkind = \"sphere\"\nradius = {radius}\n\n[scanner]\nlength_unit = \"mm\"\n\n[measurement]\n# the robot's joint repeatability (σ), for the predicted accuracy only\njoint_repeatability_deg = {joint}\n",
        seed = opts.seed,
        radius = opts.radius,
        joint = opts.joint_noise_deg
    );
    write_atomic(&opts.out.join("session.toml"), session_toml.as_bytes())?;
    write_atomic(&opts.out.join("robot.toml"), nominal_text.as_bytes())?;
    write_atomic(&opts.out.join("joints.csv"), joints_csv.as_bytes())?;

    let m = scanner_from_base.to_homogeneous();
    let truth = Truth {
        seed: opts.seed,
        true_robot_toml: truth_robot.to_toml_string(),
        home_offsets_rad: offsets,
        scanner_from_base: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)])),
        noise_sigma_mm: opts.noise,
        joint_noise_deg: opts.joint_noise_deg,
        radius_mm: opts.radius,
        scans: truth_scans,
    };
    if let Some(path) = &opts.truth {
        write_atomic(
            path,
            (serde_json::to_string_pretty(&truth)? + "\n").as_bytes(),
        )?;
    }
    Ok(truth)
}
