//! Stage 2: pairs of usable scans → measured and nominal distances, σ, mode, train/validation set.
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use anyhow::{bail, Context, Result};
use calib::Robot;
use nalgebra::{Matrix3, Vector3};

/// Which set a scan (and every pair it is in) belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Set {
    Train,
    Validation,
}

impl Set {
    pub fn name(self) -> &'static str {
        match self {
            Set::Train => "train",
            Set::Validation => "validation",
        }
    }
}

/// A usable scan: marker centre and covariance (mm) and the commanded joint angles (rad).
#[derive(Debug, Clone)]
pub struct UsableScan {
    pub scan: String,
    /// instrument station or fixture placement: distances join only scans of one frame
    pub frame: String,
    /// the robot's marker measured (0: the tool point); distances join one marker's positions
    pub marker: usize,
    pub center: Vector3<f64>,
    pub covariance: Matrix3<f64>,
    pub theta: Vec<f64>,
}

#[derive(Debug, Clone)]
pub struct DistanceRow {
    pub scan_a: String,
    pub scan_b: String,
    /// the frame both centres are in
    pub frame: String,
    /// the marker both centres are of (robot marker index; 0 the tool)
    pub marker: usize,
    pub theta_a: Vec<f64>,
    pub theta_b: Vec<f64>,
    pub measured: f64,
    pub nominal: f64,
    pub sigma: f64,
    pub mode: String,
    pub set: Set,
    /// distance predicted by the calibrated robot (filled after identification)
    pub calibrated: f64,
    /// measured − predicted by the model fitted without this pair's scans (both in one
    /// cross-validation fold), mm; `None` when the pair's scans are in different folds
    pub cv_residual: Option<f64>,
}

/// A deterministic fraction of the scans held out: the scans whose blake3 hash of their id ranks
/// lowest. It depends on the ids only, so adding a scan moves at most a few others between sets.
pub fn validation_set(scans: &[String], fraction: f64) -> BTreeSet<String> {
    let n_val = (scans.len() as f64 * fraction).round() as usize;
    let mut ranked: Vec<(blake3::Hash, &String)> = scans
        .iter()
        .map(|s| (blake3::hash(s.as_bytes()), s))
        .collect();
    ranked.sort_by(|a, b| a.0.as_bytes().cmp(b.0.as_bytes()));
    ranked
        .into_iter()
        .take(n_val)
        .map(|(_, s)| s.clone())
        .collect()
}

/// `pairs = "auto"` forms every pair of a frame and marker while they number at most this many
/// (about 245 scans), and beyond, a random pair graph of about as many pairs (each scan with
/// `2 · AUTO_PAIRS / n` partners, at least [`MIN_PARTNERS`]): the time of a calibration grows
/// with its pairs, and its accuracy with the partners of each scan (docs/model.md section 7
/// has both measured).
pub const AUTO_PAIRS: usize = 30_000;

/// The fewest partners of a scan in the random pair graph of `pairs = "auto"`.
pub const MIN_PARTNERS: usize = 20;

/// `pairs = "random"` without `partners`: each scan's partners.
pub const DEFAULT_PARTNERS: usize = 20;

/// The partners of `pairs = "auto"` among `n` scans: `None` while every pair is formed.
pub fn auto_partners(n: usize) -> Option<usize> {
    (n * n.saturating_sub(1) / 2 > AUTO_PAIRS).then(|| {
        let k = 2 * AUTO_PAIRS / n.max(1);
        (k - k % 2).max(MIN_PARTNERS)
    })
}

/// Pairing rule of `[measurement] pairs`.
#[derive(Debug, Clone)]
pub enum Pairing {
    /// every pair while a frame and marker has at most [`AUTO_PAIRS`], else the random graph
    /// ([`auto_partners`], or `partners` when given)
    Auto {
        partners: Option<usize>,
    },
    All,
    /// [`calib::pairs::random_graph`] in the order of each scan id's hash: every scan with
    /// `partners` partners, connected, deterministic from the ids
    Random {
        partners: usize,
    },
    FromFirst,
    Chain,
    /// explicit pairs (scan_a, scan_b) from a CSV file
    Explicit(Vec<(String, String)>),
}

impl Pairing {
    /// The planner's rule for the same pairs (none for explicit pairs and the random graph: no
    /// planning rule forms them; `auto` is `all` while it forms all pairs).
    pub fn planning(&self, scans: usize) -> Option<calib::planning::Pairing> {
        match self {
            Pairing::Auto { .. } if auto_partners(scans).is_none() => {
                Some(calib::planning::Pairing::All)
            }
            Pairing::All => Some(calib::planning::Pairing::All),
            Pairing::FromFirst => Some(calib::planning::Pairing::FromFirst),
            Pairing::Chain => Some(calib::planning::Pairing::Chain),
            Pairing::Auto { .. } | Pairing::Random { .. } | Pairing::Explicit(_) => None,
        }
    }

    /// `[measurement] pairs` (and `partners`, for the rules that take it).
    pub fn from_config(
        value: &str,
        partners: Option<usize>,
        session_dir: &Path,
    ) -> Result<Pairing> {
        let session_toml = session_dir.join("session.toml");
        if let Some(k) = partners.filter(|k| !(1..=10_000).contains(k)) {
            bail!(
                "{}: measurement.partners: {k} is not a number of partners in 1..=10000",
                session_toml.display()
            );
        }
        let k = partners.unwrap_or(DEFAULT_PARTNERS);
        let pairing = match value {
            "auto" => Pairing::Auto { partners },
            "all" => Pairing::All,
            "random" => Pairing::Random { partners: k },
            "from-first" => Pairing::FromFirst,
            "chain" => Pairing::Chain,
            file => {
                let path = session_dir.join(file);
                if !path.is_file() {
                    bail!(
                        "{}: measurement.pairs: \"{file}\" is not \"auto\", \"all\", \"random\", \"from-first\", \"chain\" or a CSV file in the session folder",
                        session_toml.display()
                    );
                }
                Pairing::Explicit(read_pairs_csv(&path)?)
            }
        };
        if partners.is_some() && !matches!(pairing, Pairing::Auto { .. } | Pairing::Random { .. }) {
            bail!(
                "{}: measurement.partners: only for pairs = \"auto\" or \"random\" (pairs is \"{value}\")",
                session_toml.display()
            );
        }
        Ok(pairing)
    }

    /// A stable text for cache keys.
    pub fn key(&self) -> String {
        match self {
            Pairing::Auto { partners } => match partners {
                Some(k) => format!("auto/{k}"),
                None => "auto".into(),
            },
            Pairing::All => "all".into(),
            Pairing::Random { partners } => format!("random/{partners}"),
            Pairing::FromFirst => "from-first".into(),
            Pairing::Chain => "chain".into(),
            Pairing::Explicit(p) => p.iter().map(|(a, b)| format!("{a},{b}\n")).collect(),
        }
    }
}

/// Which rule formed the pairs of one frame and marker (identification.json `pairing.groups`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Formed {
    All,
    RandomGraph { partners: usize },
    FromFirst,
    Chain,
}

impl Formed {
    /// The name identification.json uses.
    pub fn name(self) -> &'static str {
        match self {
            Formed::All => "all",
            Formed::RandomGraph { .. } => "random",
            Formed::FromFirst => "from-first",
            Formed::Chain => "chain",
        }
    }
}

/// A random-graph key of a scan id: its blake3 hash's first 8 bytes (the order depends on the
/// ids only, as the validation set's does).
fn id_key(id: &str) -> u64 {
    let h = blake3::hash(id.as_bytes());
    u64::from_le_bytes(h.as_bytes()[..8].try_into().expect("8 bytes"))
}

fn read_pairs_csv(path: &Path) -> Result<Vec<(String, String)>> {
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let header: Vec<String> = reader
        .headers()
        .with_context(|| format!("{}: header", path.display()))?
        .iter()
        .map(String::from)
        .collect();
    if header != ["scan_a", "scan_b"] {
        bail!(
            "{}: header is `{}`: make it `scan_a,scan_b`",
            path.display(),
            header.join(",")
        );
    }
    let mut pairs = Vec::new();
    for (i, rec) in reader.records().enumerate() {
        let rec = rec.with_context(|| format!("{}: line {}", path.display(), i + 2))?;
        if rec[0] == rec[1] {
            // a distance of a scan to itself is zero whatever the robot: no information
            bail!(
                "{}: line {}: scan {} is paired with itself; a pair needs two scans",
                path.display(),
                i + 2,
                &rec[0]
            );
        }
        pairs.push((rec[0].to_string(), rec[1].to_string()));
    }
    Ok(pairs)
}

/// Index pairs of the scans `ids` (in scan order) under a pairing rule, and the rule that formed
/// them.
fn index_pairs(ids: &[&str], pairing: &Pairing) -> (Vec<(usize, usize)>, Formed) {
    let n = ids.len();
    let all = || {
        (0..n)
            .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
            .collect()
    };
    let graph = |partners: usize| {
        let keys: Vec<u64> = ids.iter().map(|id| id_key(id)).collect();
        calib::pairs::random_graph(&keys, partners)
    };
    let auto = match pairing {
        Pairing::Auto { partners } => auto_partners(n).map(|k| partners.unwrap_or(k)),
        _ => None,
    };
    match (pairing, auto) {
        (Pairing::Auto { .. }, Some(partners)) => {
            (graph(partners), Formed::RandomGraph { partners })
        }
        (Pairing::Auto { .. } | Pairing::All, _) => (all(), Formed::All),
        (Pairing::Random { partners }, _) => (
            graph(*partners),
            Formed::RandomGraph {
                partners: *partners,
            },
        ),
        (Pairing::FromFirst, _) => ((1..n).map(|j| (0, j)).collect(), Formed::FromFirst),
        (Pairing::Chain, _) => ((1..n).map(|j| (j - 1, j)).collect(), Formed::Chain),
        (Pairing::Explicit(_), _) => unreachable!("explicit pairs are named"),
    }
}

/// The pairs one rule formed in one frame, marker and set.
#[derive(Debug, Clone)]
pub struct PairGroup {
    pub frame: String,
    pub marker: usize,
    pub set: Set,
    pub scans: usize,
    pub pairs: usize,
    pub formed: Formed,
}

/// What the pairing left out, for the summary.
#[derive(Debug, Default, Clone)]
pub struct PairNotes {
    /// explicit pairs naming a scan that is not usable
    pub unusable: usize,
    /// explicit pairs joining a training scan to a validation scan
    pub crossing: usize,
    /// explicit pairs joining two frames (instrument stations, fixture placements): no distance
    pub cross_frame: usize,
    /// what formed the pairs of each frame, marker and set (empty for explicit pairs)
    pub groups: Vec<PairGroup>,
}

/// The explicit pairs: a distance for every marker both scans measured, within one frame and one
/// set; what could not be used is counted.
fn named_pairs<'a>(
    scans: &'a [UsableScan],
    named: &[(String, String)],
    set_of: &dyn Fn(&str) -> Set,
) -> (Vec<(&'a UsableScan, &'a UsableScan)>, PairNotes) {
    let mut notes = PairNotes::default();
    let mut pairs = Vec::new();
    // a named pair is a distance for every marker both scans measured
    let mut by_id: BTreeMap<&str, Vec<&UsableScan>> = BTreeMap::new();
    for s in scans {
        by_id.entry(s.scan.as_str()).or_default().push(s);
    }
    for (a, b) in named {
        let (Some(la), Some(lb)) = (by_id.get(a.as_str()), by_id.get(b.as_str())) else {
            notes.unusable += 1;
            continue;
        };
        let mut any = false;
        for x in la {
            let Some(y) = lb.iter().find(|y| y.marker == x.marker) else {
                continue;
            };
            any = true;
            if x.frame != y.frame {
                notes.cross_frame += 1;
            } else if set_of(a) != set_of(b) {
                notes.crossing += 1;
            } else {
                pairs.push((*x, *y));
            }
        }
        if !any {
            notes.unusable += 1;
        }
    }
    (pairs, notes)
}

/// The pairs a rule forms within each frame, marker (in order of the first scan) and set, and
/// what formed them in each.
fn rule_pairs<'a>(
    scans: &'a [UsableScan],
    rule: &Pairing,
    set_of: &dyn Fn(&str) -> Set,
) -> (Vec<(&'a UsableScan, &'a UsableScan)>, Vec<PairGroup>) {
    let mut pairs = Vec::new();
    let mut formed = Vec::new();
    // the rule applies within each frame and marker (in order of the first scan) and
    // each set
    let mut groups: Vec<(&str, usize)> = Vec::new();
    for s in scans {
        if !groups.contains(&(s.frame.as_str(), s.marker)) {
            groups.push((&s.frame, s.marker));
        }
    }
    for (frame, marker) in groups {
        for set in [Set::Train, Set::Validation] {
            let members: Vec<&UsableScan> = scans
                .iter()
                .filter(|s| s.frame == frame && s.marker == marker && set_of(&s.scan) == set)
                .collect();
            if members.is_empty() {
                continue;
            }
            let ids: Vec<&str> = members.iter().map(|s| s.scan.as_str()).collect();
            let (index, how) = index_pairs(&ids, rule);
            formed.push(PairGroup {
                frame: frame.to_string(),
                marker,
                set,
                scans: members.len(),
                pairs: index.len(),
                formed: how,
            });
            for (i, j) in index {
                pairs.push((members[i], members[j]));
            }
        }
    }
    (pairs, formed)
}

/// The distance row of a pair: measured, nominal, σ of the measured distance to first order,
/// and the paper's measurement mode it follows.
fn distance_row(a: &UsableScan, b: &UsableScan, set: Set, nominal: &Robot) -> DistanceRow {
    let d = b.center - a.center;
    let measured = d.norm();
    let u = if measured > 0.0 {
        d / measured
    } else {
        Vector3::x()
    };
    // σ of |c_b − c_a| to first order: uᵀ (Σ_a + Σ_b) u
    let var = (u.transpose() * (a.covariance + b.covariance) * u)[(0, 0)];
    let sigma = var.max(1e-12).sqrt();
    let mode = calib::pairs::classify(&a.theta, &b.theta, 1e-6)
        .map(|m| m.name())
        .unwrap_or("free")
        .to_string();
    DistanceRow {
        scan_a: a.scan.clone(),
        scan_b: b.scan.clone(),
        frame: a.frame.clone(),
        marker: a.marker,
        theta_a: a.theta.clone(),
        theta_b: b.theta.clone(),
        measured,
        nominal: calib::model::exact_distance_marker(nominal, &a.theta, &b.theta, a.marker),
        sigma,
        mode,
        set,
        calibrated: f64::NAN,
        cv_residual: None,
    }
}

/// Builds the distance rows of the usable scans (sorted by scan id): training pairs among the
/// training scans, validation pairs among the held-out ones; a pair never joins the two sets.
pub fn build(
    scans: &[UsableScan],
    validation: &BTreeSet<String>,
    pairing: &Pairing,
    nominal: &Robot,
) -> (Vec<DistanceRow>, PairNotes) {
    let set_of = |s: &str| {
        if validation.contains(s) {
            Set::Validation
        } else {
            Set::Train
        }
    };
    let (pairs, notes) = match pairing {
        Pairing::Explicit(named) => named_pairs(scans, named, &set_of),
        rule => {
            let (pairs, groups) = rule_pairs(scans, rule, &set_of);
            (
                pairs,
                PairNotes {
                    groups,
                    ..PairNotes::default()
                },
            )
        }
    };
    let mut rows: Vec<DistanceRow> = pairs
        .into_iter()
        .map(|(a, b)| distance_row(a, b, set_of(&a.scan), nominal))
        .collect();
    rows.sort_by(|x, y| {
        x.set
            .cmp(&y.set)
            .then_with(|| crate::scan_id::cmp(&x.scan_a, &y.scan_a))
            .then_with(|| crate::scan_id::cmp(&x.scan_b, &y.scan_b))
            .then_with(|| x.marker.cmp(&y.marker))
    });
    (rows, notes)
}

pub use crate::identification::ErrorStats;
