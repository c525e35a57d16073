//! session.toml as written: its tables, their defaults and the keys each takes.
use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// `session.toml`, as written by the technician. Unknown keys are rejected so that a typo
/// (`raduis = 12.7`) is an error naming the key instead of a silently ignored setting.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SessionConfig {
    pub robot: String,
    pub joints: String,
    /// PLY scans folder; `scans/<frame>/` subfolders are scanner stations (default `scans`; it
    /// may be missing when `centres` is given)
    #[serde(default = "default_scans")]
    pub scans: String,
    pub joint_unit: AngleUnit,
    /// how scans find the marker (may be left out when every centre comes from `centres`)
    #[serde(default)]
    pub marker: MarkerConfig,
    #[serde(default)]
    pub scanner: ScannerConfig,
    /// measured centres (SESSION_FORMAT.md, "Measured centres"): a CSV relative to the session
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub centres: Option<String>,
    /// length unit of centres.csv (default `mm`)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub centres_unit: Option<String>,
    #[serde(default)]
    pub measurement: MeasurementConfig,
    #[serde(default)]
    pub identification: IdentificationConfig,
    /// `[urdf]`: which chain of a URDF `robot` is the arm and where its marker is
    pub urdf: Option<UrdfConfig>,
    /// `[gravity]`: its direction, and whether joint compliance is tried
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gravity: Option<GravityConfig>,
    /// `[payload]`: a mass on the tip (a tool, a load) that gravity acts on
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub payload: Option<PayloadConfig>,
    /// which physical robot (SESSION_FORMAT.md, "Robot identity and several sessions"; default:
    /// the robot's `name`)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot_id: Option<String>,
    /// the day of the session (a TOML date, `2026-12-20`)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub date: Option<toml::value::Datetime>,
}

/// `[gravity]` (docs/session-format.md, "Joint compliance under gravity").
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct GravityConfig {
    /// direction of gravity in the robot's base frame (any length; default `[0, 0, -1]`)
    #[serde(default = "default_down")]
    pub direction: [f64; 3],
    /// `auto` (default): the compliance family is cross-validated when the robot's masses (a
    /// URDF's `<inertial>`s, a payload) are known; `links`: also without them, on made-up masses
    /// along the links (a gravity-shaped term per loaded joint); `off`: never
    #[serde(default)]
    pub compliance: ComplianceMode,
}

fn default_down() -> [f64; 3] {
    [0.0, 0.0, -1.0]
}

/// `[gravity] compliance`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ComplianceMode {
    #[default]
    Auto,
    /// without the robot's masses, [`MADE_UP_KG`] a link along the links
    Links,
    Off,
}

/// `[gravity] compliance = "links"`: the made-up mass of each link (kg) when the robot has none;
/// only the torques' shape matters (each joint's compliance absorbs their scale).
pub const MADE_UP_KG: f64 = 1.0;

/// `[payload]`: a mass fixed to the tip.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PayloadConfig {
    /// kg
    pub mass_kg: f64,
    /// centre of mass, mm: in tip_link's frame for a URDF robot, in the base frame at home for a
    /// robot.toml robot (default the origin of that frame)
    #[serde(default)]
    pub com: [f64; 3],
}

/// `[urdf]` (SESSION_FORMAT.md, "A URDF robot").
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct UrdfConfig {
    pub base_link: String,
    pub tip_link: String,
    /// marker centre in tip_link's frame, mm (default the origin)
    #[serde(default)]
    pub marker: [f64; 3],
}

/// `joint_unit`: the workspace's one angle-unit parser (the same names as robot.toml's `angle_unit`).
pub use units::AngleUnit;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum MarkerKind {
    Sphere,
    Template,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerConfig {
    #[serde(default = "default_kind")]
    pub kind: MarkerKind,
    /// sphere radius, scanner length unit
    pub radius: Option<f64>,
    /// template marker: PLY of the marker, relative to the session folder
    pub template: Option<String>,
    /// template marker: the template's point that is the tool point (template coordinates)
    pub tool_point: Option<[f64; 3]>,
    /// sphere hints for hard scenes (all optional): search box corners, scanner frame and
    /// length unit …
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crop_min: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crop_max: Option<[f64; 3]>,
    /// … distance window [near, far] from the scanner origin, scanner length unit …
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub range: Option<[f64; 2]>,
    /// … fewest points on the marker
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_support: Option<usize>,
    /// further robot.toml `[[markers]]` seen in the same scans as spheres of these radii (scanner
    /// length unit): a marker plate, reflectors of several sizes
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub radii: BTreeMap<String, f64>,
}

fn default_kind() -> MarkerKind {
    MarkerKind::Sphere
}
fn default_scans() -> String {
    "scans".into()
}

impl Default for MarkerConfig {
    fn default() -> Self {
        MarkerConfig {
            kind: MarkerKind::Sphere,
            radius: None,
            template: None,
            tool_point: None,
            crop_min: None,
            crop_max: None,
            range: None,
            min_support: None,
            radii: BTreeMap::new(),
        }
    }
}

impl MarkerConfig {
    /// Checks the hints: finite, min < max, both crop corners or none; `Err((key, message))`.
    pub fn check_hints(&self) -> std::result::Result<(), (&'static str, String)> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        match (self.crop_min, self.crop_max) {
            (None, None) => {}
            (Some(_), None) => {
                return Err(("marker.crop_max", "missing: crop_min is given".into()))
            }
            (None, Some(_)) => {
                return Err(("marker.crop_min", "missing: crop_max is given".into()))
            }
            (Some(lo), Some(hi)) => {
                if !finite(&lo) {
                    return Err(("marker.crop_min", format!("{lo:?} is not finite")));
                }
                if !finite(&hi) {
                    return Err(("marker.crop_max", format!("{hi:?} is not finite")));
                }
                if let Some(k) = (0..3).find(|&k| lo[k] >= hi[k]) {
                    return Err((
                        "marker.crop_max",
                        format!(
                            "{hi:?} is not above crop_min {lo:?} along {}",
                            ["x", "y", "z"][k]
                        ),
                    ));
                }
            }
        }
        if let Some([near, far]) = self.range {
            if !(near.is_finite() && far.is_finite() && near >= 0.0 && near < far) {
                return Err((
                    "marker.range",
                    format!("[{near}, {far}] is not a window [near, far] with 0 ≤ near < far"),
                ));
            }
        }
        if self.min_support == Some(0) {
            return Err(("marker.min_support", "0 is not a number of points".into()));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ScannerConfig {
    #[serde(default = "default_length_unit")]
    pub length_unit: String,
    pub origin: Option<[f64; 3]>,
    /// the scanner's line-of-sight noise from its data sheet, mm: a floor under the noise the
    /// marker test measures in each scan
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_mm: Option<f64>,
}

fn default_length_unit() -> String {
    "mm".into()
}

impl Default for ScannerConfig {
    fn default() -> Self {
        ScannerConfig {
            length_unit: default_length_unit(),
            origin: None,
            noise_mm: None,
        }
    }
}

/// `[measurement]`: which pairs of scans make the distances, and how many scans are held out.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MeasurementConfig {
    /// "auto" (all pairs while cheap, else a random pair graph), "all", "random", "from-first",
    /// "chain", or a CSV file (relative to the session) with `scan_a,scan_b`
    #[serde(default = "default_pairs")]
    pub pairs: String,
    /// fraction of the usable scans held out of everything, a fixed validation set (0, the
    /// default: every scan is fitted and the accuracy is cross-validated)
    #[serde(default = "default_validation")]
    pub validation: f64,
    /// joint repeatability (σ, degrees): an optional prior of the noise model, which is
    /// estimated from the residuals
    #[serde(default)]
    pub joint_repeatability_deg: f64,
    /// `pairs = "from-first"`: the scan every other is paired with (default: the first scan id)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub anchor: Option<String>,
    /// what the centres are compared as: distances between two of them (default), or positions
    /// through each frame's unknown rigid transform (SESSION_FORMAT.md, "Positions instead of
    /// distances")
    #[serde(default)]
    pub observations: Observations,
    /// `pairs = "random"` (and `"auto"` beyond [`crate::distances::AUTO_PAIRS`] pairs): the
    /// partners of each scan in the random pair graph (default: `random`
    /// [`crate::distances::DEFAULT_PARTNERS`], `auto` [`crate::distances::auto_partners`])
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub partners: Option<usize>,
}

/// `[measurement] observations` (SESSION_FORMAT.md, "Positions instead of distances").
pub use calib::calibrate::Observations;

fn default_pairs() -> String {
    "auto".into()
}
fn default_validation() -> f64 {
    0.0
}

impl Default for MeasurementConfig {
    fn default() -> Self {
        Self {
            pairs: default_pairs(),
            validation: default_validation(),
            joint_repeatability_deg: 0.0,
            anchor: None,
            observations: Observations::Distances,
            partners: None,
        }
    }
}

/// `[identification]`: options of the least-squares identification.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct IdentificationConfig {
    #[serde(default = "default_iterations")]
    pub max_iterations: usize,
    /// Huber threshold in units of the distance σ (robust loss by IRLS); none = plain least squares
    pub huber: Option<f64>,
    /// cross-validation folds (grouped by scan), at least 2
    #[serde(default = "default_folds")]
    pub folds: usize,
    /// groups of poses left out in turn for the covariance `pipeline compare` uses (0: none,
    /// the noise model's then); each a refit of the final model
    #[serde(default = "default_jackknife_groups")]
    pub jackknife_groups: usize,
}

fn default_jackknife_groups() -> usize {
    calib::calibrate::JACKKNIFE_GROUPS
}

fn default_folds() -> usize {
    5
}

fn default_iterations() -> usize {
    20
}

impl Default for IdentificationConfig {
    fn default() -> Self {
        Self {
            max_iterations: default_iterations(),
            huber: None,
            folds: default_folds(),
            jackknife_groups: default_jackknife_groups(),
        }
    }
}

impl SessionConfig {
    /// A session of these tables with every other setting at its default.
    pub fn new(robot: &str, joints: &str, joint_unit: AngleUnit) -> SessionConfig {
        SessionConfig {
            robot: robot.into(),
            joints: joints.into(),
            scans: default_scans(),
            joint_unit,
            marker: MarkerConfig::default(),
            scanner: ScannerConfig::default(),
            centres: None,
            centres_unit: None,
            measurement: MeasurementConfig::default(),
            identification: IdentificationConfig::default(),
            urdf: None,
            gravity: None,
            payload: None,
            robot_id: None,
            date: None,
        }
    }

    /// session.toml's text, as every command that makes a session writes it: `comment` (each
    /// line after `# `) first, then the required keys and every setting that is not its
    /// default, so that a default improved later still applies to the session. Reads back as
    /// `self` (tested).
    pub fn to_toml(&self, comment: &str) -> String {
        let value = |c: &SessionConfig| toml::Value::try_from(c).expect("a config serializes");
        let (toml::Value::Table(mut table), toml::Value::Table(defaults)) = (
            value(self),
            value(&SessionConfig::new(
                &self.robot,
                &self.joints,
                self.joint_unit,
            )),
        ) else {
            unreachable!("a struct serializes to a table")
        };
        table.retain(|key, v| {
            if matches!(key, "robot" | "joints" | "joint_unit") {
                return true;
            }
            let Some(default) = defaults.get(key) else {
                return true;
            };
            if let (toml::Value::Table(t), toml::Value::Table(d)) = (&mut *v, default) {
                t.retain(|k, x| d.get(k) != Some(&*x));
                !t.is_empty()
            } else {
                v != default
            }
        });
        let mut text: String = comment.lines().map(|l| format!("# {l}\n")).collect();
        text += &toml::to_string(&table).expect("a table serializes");
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What `to_toml` writes reads back as the same config, holds only what differs from the
    /// defaults (and the required keys), and its comment comes first.
    #[test]
    fn a_written_session_toml_reads_back_as_its_config() {
        let mut c = SessionConfig::new("robot.toml", "joints.csv", AngleUnit::Deg);
        c.marker.radius = Some(12.7);
        c.measurement.joint_repeatability_deg = 0.003;
        c.urdf = Some(UrdfConfig {
            base_link: "base".into(),
            tip_link: "tool0".into(),
            marker: [0.0, 0.0, 45.0],
        });
        let text = c.to_toml("made by a test\nsecond line");
        assert!(
            text.starts_with("# made by a test\n# second line\n"),
            "{text}"
        );
        let back: SessionConfig = toml::from_str(&text).unwrap();
        assert_eq!(
            toml::Value::try_from(&back).unwrap(),
            toml::Value::try_from(&c).unwrap(),
            "{text}"
        );
        // the defaults are left to the reader: no [identification], no scans, no kind
        for absent in ["[identification]", "scans =", "kind =", "length_unit"] {
            assert!(!text.contains(absent), "{absent}: {text}");
        }
        for present in ["radius = 12.7", "joint_repeatability_deg = 0.003", "[urdf]"] {
            assert!(text.contains(present), "{present}: {text}");
        }
        let plain = SessionConfig::new("r.urdf", "j.csv", AngleUnit::Rad).to_toml("");
        assert_eq!(
            plain,
            "joint_unit = \"rad\"\njoints = \"j.csv\"\nrobot = \"r.urdf\"\n"
        );
    }
}
