//! Measurement planning: which joint configurations to scan, and the accuracy to expect.
//!
//! - Candidates within the joint limits minus a margin: random, the paper's section 2.2 scheme
//!   (modes 1–3 of eq. 23, 29, 34 as configurations), or both.
//! - Observability indices of the distance Jacobian of eq. (21) over the pairs the run will use,
//!   in the identifiable subspace, scaled as in [`crate::identifiability`] (Borm & Menq 1991: O1;
//!   Nahvi, Hollerbach & Hayward 1994: O3; Nahvi & Hollerbach 1996: O4; Sun & Hollerbach 2008:
//!   the numbering and O5).
//! - Selection by greedy addition (D-optimal) then exchange passes on the chosen index (DETMAX
//!   style, Mitchell 1974; Fedorov exchange), with low-rank updates of `JᵀJ` in the reduced space.
//! - Prediction: the linearized covariance of the weighted least-squares estimate that
//!   [`crate::identify`] computes, from per-scan marker and joint noise, and the RMS of held-out
//!   distance errors it implies. See `docs/planning.md`.

use std::fmt;
use std::str::FromStr;

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::identifiability::{rank_threshold, Spectrum};
use crate::model::{self, DistanceModel};
use crate::pairs::MIN_MOTION;
use crate::robot::Robot;

/// The observability index that the selection maximizes (Sun & Hollerbach 2008's numbering).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Criterion {
    /// `(σ₁⋯σₖ)^(1/k)/√L` (Borm & Menq 1991; D-optimality)
    O1,
    /// `σₖ`, the smallest singular value (Nahvi, Hollerbach & Hayward 1994; E-optimality)
    O3,
    /// `σₖ²/σ₁`, the noise amplification index (Nahvi & Hollerbach 1996)
    O4,
    /// `1/(1/σ₁ + … + 1/σₖ)` (Zhuang, Wang & Roth 1998, as numbered by Sun & Hollerbach 2008)
    O5,
}

impl Criterion {
    pub const ALL: [Criterion; 4] = [Criterion::O1, Criterion::O3, Criterion::O4, Criterion::O5];
    pub fn name(&self) -> &'static str {
        match self {
            Criterion::O1 => "o1",
            Criterion::O3 => "o3",
            Criterion::O4 => "o4",
            Criterion::O5 => "o5",
        }
    }
}

impl fmt::Display for Criterion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown criterion {0:?}; expected o1, o3, o4 or o5")]
pub struct UnknownCriterion(pub String);

impl FromStr for Criterion {
    type Err = UnknownCriterion;
    fn from_str(s: &str) -> Result<Criterion, UnknownCriterion> {
        Criterion::ALL
            .iter()
            .copied()
            .find(|c| c.name() == s.to_ascii_lowercase())
            .ok_or_else(|| UnknownCriterion(s.to_string()))
    }
}

/// Where the candidate configurations come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CandidateMethod {
    /// uniformly random within the limits minus the margin
    Random,
    /// the paper's section 2.2 scheme as configurations, repeated with fresh angles
    Paper,
    /// one round of the paper's scheme, then random candidates
    Mixed,
}

impl CandidateMethod {
    pub const ALL: [CandidateMethod; 3] = [
        CandidateMethod::Random,
        CandidateMethod::Paper,
        CandidateMethod::Mixed,
    ];
    pub fn name(&self) -> &'static str {
        match self {
            CandidateMethod::Random => "random",
            CandidateMethod::Paper => "paper",
            CandidateMethod::Mixed => "mixed",
        }
    }
}

impl fmt::Display for CandidateMethod {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown candidate method {0:?}; expected random, paper or mixed")]
pub struct UnknownCandidateMethod(pub String);

impl FromStr for CandidateMethod {
    type Err = UnknownCandidateMethod;
    fn from_str(s: &str) -> Result<CandidateMethod, UnknownCandidateMethod> {
        CandidateMethod::ALL
            .iter()
            .copied()
            .find(|c| c.name() == s)
            .ok_or_else(|| UnknownCandidateMethod(s.to_string()))
    }
}

/// The pairs the run will form among the chosen scans, in scan order (the pipeline's
/// `[measurement] pairs`): all pairs, the first scan with every other, or consecutive scans.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pairing {
    All,
    FromFirst,
    Chain,
}

impl Pairing {
    pub const ALL: [Pairing; 3] = [Pairing::All, Pairing::FromFirst, Pairing::Chain];
    pub fn name(&self) -> &'static str {
        match self {
            Pairing::All => "all",
            Pairing::FromFirst => "from-first",
            Pairing::Chain => "chain",
        }
    }

    /// Index pairs `(i, j)`, `i < j`, of `n` scans in order.
    pub fn index_pairs(&self, n: usize) -> Vec<(usize, usize)> {
        match self {
            Pairing::All => (0..n)
                .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
                .collect(),
            Pairing::FromFirst => (1..n).map(|j| (0, j)).collect(),
            Pairing::Chain => (1..n).map(|j| (j - 1, j)).collect(),
        }
    }

    /// Positions paired with position `pos` among `n` scans.
    fn partners(&self, pos: usize, n: usize, out: &mut Vec<usize>) {
        out.clear();
        match self {
            Pairing::All => out.extend((0..n).filter(|&j| j != pos)),
            Pairing::FromFirst => {
                if pos == 0 {
                    out.extend(1..n)
                } else {
                    out.push(0)
                }
            }
            Pairing::Chain => {
                if pos > 0 {
                    out.push(pos - 1)
                }
                if pos + 1 < n {
                    out.push(pos + 1)
                }
            }
        }
    }
}

impl fmt::Display for Pairing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown pairing {0:?}; expected all, from-first or chain")]
pub struct UnknownPairing(pub String);

impl FromStr for Pairing {
    type Err = UnknownPairing;
    fn from_str(s: &str) -> Result<Pairing, UnknownPairing> {
        Pairing::ALL
            .iter()
            .copied()
            .find(|c| c.name() == s)
            .ok_or_else(|| UnknownPairing(s.to_string()))
    }
}

/// How the pairs of a plan are formed: `pairing` within each of `frames` instrument stations
/// (scanner placements, fixture placements), which take the `scans` positions in consecutive
/// blocks (station 1 the first `scans/frames`, and so on): distances only join scans of one
/// station.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    pub pairing: Pairing,
    pub frames: usize,
    pub scans: usize,
}

impl Layout {
    /// One station: `pairing` over all scans.
    pub fn single(pairing: Pairing, scans: usize) -> Layout {
        Layout {
            pairing,
            frames: 1,
            scans,
        }
    }

    /// The station (0-based) of position `pos`.
    pub fn frame_of(&self, pos: usize) -> usize {
        pos * self.frames.max(1) / self.scans.max(1)
    }

    /// Positions of station `f`: `[start, end)`.
    fn block(&self, f: usize) -> (usize, usize) {
        let k = self.frames.max(1);
        let start = |f: usize| (f * self.scans).div_ceil(k).min(self.scans);
        (start(f), start(f + 1))
    }

    /// Index pairs `(i, j)`, `i < j`, among the first `n` positions (`n ≤ scans`).
    pub fn index_pairs(&self, n: usize) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        for f in 0..self.frames.max(1) {
            let (s, e) = self.block(f);
            let e = e.min(n);
            if e > s {
                out.extend(
                    self.pairing
                        .index_pairs(e - s)
                        .into_iter()
                        .map(|(i, j)| (i + s, j + s)),
                );
            }
        }
        out
    }

    /// Positions paired with `pos` among the first `n` positions.
    fn partners(&self, pos: usize, n: usize, out: &mut Vec<usize>) {
        let (s, e) = self.block(self.frame_of(pos));
        let e = e.min(n).max(pos + 1);
        self.pairing.partners(pos - s, e - s, out);
        out.iter_mut().for_each(|j| *j += s);
    }
}

#[derive(Clone, Debug)]
pub struct PlanOptions {
    /// number of configurations to scan
    pub scans: usize,
    /// size of the candidate pool
    pub candidates: usize,
    pub criterion: Criterion,
    pub method: CandidateMethod,
    /// rad, kept off each joint limit
    pub margin: f64,
    pub seed: u64,
    pub pairing: Pairing,
    /// instrument stations the scans are split into (consecutive blocks; pairs within each)
    pub frames: usize,
    /// mm, standard deviation of each coordinate of a measured marker centre
    pub noise_sigma: f64,
    /// rad, standard deviation of each joint angle when a configuration is reached (repeatability)
    pub joint_sigma: f64,
}

impl Default for PlanOptions {
    fn default() -> Self {
        PlanOptions {
            scans: 32,
            candidates: 100,
            criterion: Criterion::O1,
            method: CandidateMethod::Random,
            margin: 5f64.to_radians(),
            seed: 1,
            pairing: Pairing::All,
            frames: 1,
            noise_sigma: 0.02,
            joint_sigma: 0.001f64.to_radians(),
        }
    }
}

/// Observability indices of a set of scans (singular values `σ₁ ≥ … ≥ σₖ` of the scaled distance
/// Jacobian, `k` its numerical rank, `L` the number of pairs with non-zero distance).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Indices {
    /// `(σ₁⋯σₖ)^(1/k)/√L` (mm per pair)
    pub o1: f64,
    /// `σₖ` (mm)
    pub o3: f64,
    /// `σₖ²/σ₁` (mm)
    pub o4: f64,
    /// `1/(Σ 1/σᵢ)` (mm)
    pub o5: f64,
    /// numerical rank `k` ([`rank_threshold`])
    pub rank: usize,
    /// `L`, pairs with non-zero nominal distance
    pub pairs: usize,
}

impl Indices {
    pub fn get(&self, c: Criterion) -> f64 {
        match c {
            Criterion::O1 => self.o1,
            Criterion::O3 => self.o3,
            Criterion::O4 => self.o4,
            Criterion::O5 => self.o5,
        }
    }
}

/// Expected accuracy of a calibration from a set of scans (linearized at the nominal robot).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Prediction {
    /// per parameter ([`model::parameter_names`] order; mm or rad): standard deviation of the
    /// weighted least-squares estimate inside the identifiable subspace (minimum-norm gauge, as
    /// `Identification.std`), with the correlation of distances that share a scan
    pub parameter_std: Vec<f64>,
    /// mm: `sqrt(mean over held-out pairs of (gᵀ C g + var of the held-out measured distance))`,
    /// `C` the covariance above, `g` the pair's Jacobian row; i.e. the expected RMS of (measured −
    /// calibrated-model) distances over held-out pairs, noise of those measurements included.
    /// NaN without held-out pairs.
    pub validation_rms: f64,
    /// mm: the same with `C` replaced by `(JᵀWJ)⁺` (distances treated as independent; too
    /// optimistic when scans are shared by several pairs, kept for comparison)
    pub validation_rms_independent: f64,
    /// mm: `sqrt(mean var of the held-out measured distances)`, the floor of `validation_rms`
    pub measurement_rms: f64,
    /// held-out pairs the means are over
    pub validation_pairs: usize,
    /// numerical rank of the weighted training Jacobian
    pub rank: usize,
}

#[derive(Clone, Debug)]
pub struct Plan {
    /// rad, in selection order (scan 0001 first)
    pub configurations: Vec<Vec<f64>>,
    pub indices: Indices,
    /// with all planned configurations as training scans and [`Plan::validation`] as held-out
    pub prediction: Prediction,
    /// the random held-out configurations used for the prediction (rad)
    pub validation: Vec<Vec<f64>>,
    /// size of the candidate pool
    pub candidates: usize,
    /// exchange passes run after the greedy start
    pub exchange_passes: usize,
    /// swaps accepted in the exchange passes
    pub swaps: usize,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("at least 2 scans are needed (asked for {0})")]
    TooFewScans(usize),
    #[error("{scans} scans cannot be chosen from {candidates} candidates; raise the number of candidates")]
    TooFewCandidates { scans: usize, candidates: usize },
    #[error("joint {joint} ({name:?}): its range ({lo_deg:.1}° … {hi_deg:.1}°) is not wider than twice the margin of {margin_deg:.1}°; lower the margin")]
    MarginTooLarge {
        joint: usize,
        name: String,
        lo_deg: f64,
        hi_deg: f64,
        margin_deg: f64,
    },
    #[error("the margin must be a finite non-negative angle (got {0} rad)")]
    BadMargin(f64),
    #[error("at most {max} candidates are supported (asked for {0}); the pool stores one row per pair", max = MAX_CANDIDATES)]
    TooManyCandidates(usize),
    #[error("noise_sigma and joint_sigma must be finite and non-negative")]
    BadNoise,
    #[error("the candidates carry no information: every pair has the same marker position")]
    NoInformation,
    #[error("{frames} stations for {scans} scans: each station needs at least 2 scans (1 ≤ frames ≤ scans/2)")]
    BadFrames { frames: usize, scans: usize },
}

/// Largest candidate pool [`plan`] accepts: the pool keeps one reduced Jacobian row per pair
/// (1000 candidates: 499 500 rows, ~85 MB for a 6R robot).
pub const MAX_CANDIDATES: usize = 1000;

/// Held-out configurations drawn for [`plan`]'s prediction.
pub const VALIDATION_CONFIGURATIONS: usize = 40;

// ---------------------------------------------------------------------------------------------
// candidates

/// Limits minus the margin, per joint.
fn planning_limits(robot: &Robot, margin: f64) -> Result<Vec<(f64, f64)>, PlanError> {
    if !(margin.is_finite() && margin >= 0.0) {
        return Err(PlanError::BadMargin(margin));
    }
    (0..robot.dof())
        .map(|i| {
            let (lo, hi) = robot.limits_or_default(i);
            let margin = robot.joints[i].step_like(margin);
            if hi - lo <= 2.0 * margin {
                Err(PlanError::MarginTooLarge {
                    joint: i + 1,
                    name: robot.joints[i].name.clone(),
                    lo_deg: lo.to_degrees(),
                    hi_deg: hi.to_degrees(),
                    margin_deg: margin.to_degrees(),
                })
            } else {
                Ok((lo + margin, hi - margin))
            }
        })
        .collect()
}

fn random_in(limits: &[(f64, f64)], rng: &mut impl Rng) -> Vec<f64> {
    limits
        .iter()
        .map(|&(lo, hi)| rng.random_range(lo..=hi))
        .collect()
}

/// A joint value in `(lo, hi)` at least `min` (the joint's [`MIN_MOTION`]) from each of `avoid`
/// (best effort: 100 tries).
fn angle_away(lim: (f64, f64, f64), avoid: &[f64], rng: &mut impl Rng) -> f64 {
    let (lo, hi, min) = lim;
    let mut x = rng.random_range(lo..=hi);
    for _ in 0..100 {
        if avoid.iter().all(|a| (x - a).abs() >= min) {
            break;
        }
        x = rng.random_range(lo..=hi);
    }
    x
}

/// One round of the paper's section 2.2 scheme as configurations (without home): for every joint
/// i the two ends of a rotate-joint measurement (eq. 23, others at home); for every joint i ≥ 2
/// the far end of a from-initial measurement (joints i−1 and i turned, eq. 29) and the two ends of
/// an adjacent-locked measurement (joint i locked away from home, joint i−1 at two angles,
/// eq. 34). `5n − 3` configurations.
fn paper_round(home: &[f64], limits: &[(f64, f64, f64)], rng: &mut impl Rng) -> Vec<Vec<f64>> {
    let n = home.len();
    let mut out = Vec::with_capacity(5 * n);
    for i in 0..n {
        let t1 = angle_away(limits[i], &[home[i]], rng);
        let t2 = angle_away(limits[i], &[home[i], t1], rng);
        for t in [t1, t2] {
            let mut c = home.to_vec();
            c[i] = t;
            out.push(c);
        }
    }
    for i in 1..n {
        let mut c = home.to_vec();
        c[i - 1] = angle_away(limits[i - 1], &[home[i - 1]], rng);
        c[i] = angle_away(limits[i], &[home[i]], rng);
        out.push(c);
    }
    for i in 1..n {
        let locked = angle_away(limits[i], &[home[i]], rng);
        let t1 = angle_away(limits[i - 1], &[home[i - 1]], rng);
        let t2 = angle_away(limits[i - 1], &[home[i - 1], t1], rng);
        for t in [t1, t2] {
            let mut c = home.to_vec();
            c[i] = locked;
            c[i - 1] = t;
            out.push(c);
        }
    }
    out
}

/// The candidate pool of [`plan`] (rad), all within the limits minus `opts.margin`.
/// `Random`: `candidates` uniform draws. `Paper`: home (0, clamped into the reduced range), then
/// rounds of the section 2.2 scheme with fresh angles, truncated to `candidates`. `Mixed`: home and
/// one round, then uniform draws up to `candidates`.
pub fn candidates(robot: &Robot, opts: &PlanOptions) -> Result<Vec<Vec<f64>>, PlanError> {
    let limits = planning_limits(robot, opts.margin)?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let m = opts.candidates;
    let home: Vec<f64> = limits
        .iter()
        .map(|&(lo, hi)| 0.0f64.clamp(lo, hi))
        .collect();
    // (lo, hi, smallest motion) per joint: a prismatic joint's MIN_MOTION is a share of its travel
    let moves: Vec<(f64, f64, f64)> = limits
        .iter()
        .zip(&robot.joints)
        .map(|(&(lo, hi), j)| (lo, hi, j.step_like(MIN_MOTION)))
        .collect();
    let mut out: Vec<Vec<f64>> = Vec::with_capacity(m + 5 * robot.dof());
    match opts.method {
        CandidateMethod::Random => {}
        CandidateMethod::Paper => {
            out.push(home.clone());
            while out.len() < m {
                out.extend(paper_round(&home, &moves, &mut rng));
            }
        }
        CandidateMethod::Mixed => {
            out.push(home.clone());
            out.extend(paper_round(&home, &moves, &mut rng));
        }
    }
    out.truncate(m);
    while out.len() < m {
        out.push(random_in(&limits, &mut rng));
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// indices

fn pairs_of(configurations: &[Vec<f64>], layout: Layout) -> Vec<crate::pairs::Pair> {
    layout
        .index_pairs(configurations.len())
        .into_iter()
        .map(|(i, j)| crate::pairs::Pair {
            a: configurations[i].clone(),
            b: configurations[j].clone(),
        })
        .collect()
}

/// Indices from singular values (descending), keeping the `rank` leading ones.
fn indices_from(sigma: &[f64], rank: usize, pairs: usize) -> Indices {
    if rank == 0 || pairs == 0 {
        return Indices {
            o1: 0.0,
            o3: 0.0,
            o4: 0.0,
            o5: 0.0,
            rank: 0,
            pairs,
        };
    }
    let s = &sigma[..rank];
    let log_mean = s.iter().map(|x| x.ln()).sum::<f64>() / rank as f64;
    Indices {
        o1: log_mean.exp() / (pairs as f64).sqrt(),
        o3: s[rank - 1],
        o4: s[rank - 1] * s[rank - 1] / s[0],
        o5: 1.0 / s.iter().map(|x| 1.0 / x).sum::<f64>(),
        rank,
        pairs,
    }
}

/// Observability indices of the scaled distance Jacobian (eq. 21, columns scaled as in
/// [`crate::identifiability`]) over the pairs `pairing` forms among `configurations`, computed
/// from its `k` singular values above [`rank_threshold`] (the rank-deficient directions, e.g. the
/// 6 rigid motions, are dropped). Pairs with zero nominal distance are skipped.
pub fn indices(robot: &Robot, configurations: &[Vec<f64>], pairing: Pairing) -> Indices {
    indices_in(
        robot,
        configurations,
        Layout::single(pairing, configurations.len()),
    )
}

/// [`indices`] with the pairs of `layout` (stations); every marker point of the robot is measured
/// in each pair (one row per marker).
pub fn indices_in(robot: &Robot, configurations: &[Vec<f64>], layout: Layout) -> Indices {
    let jac = crate::identifiability::scaled_jacobian(robot, &pairs_of(configurations, layout));
    let rows = jac.nrows();
    if rows == 0 {
        return indices_from(&[], 0, 0);
    }
    let spec = Spectrum::new(jac);
    let (rank, _) = spec.rank();
    let s: Vec<f64> = spec.sigma.iter().copied().collect();
    indices_from(&s, rank, rows)
}

// ---------------------------------------------------------------------------------------------
// prediction

/// Marker point and `∂p/∂θᵢ = wᵢ' × (p − qᵢ')` (axis i moved by the joints before it).
fn point_and_joint_columns(
    robot: &Robot,
    theta: &[f64],
    marker: usize,
) -> (Vector3<f64>, Vec<Vector3<f64>>) {
    let mut g = crate::se3::Rigid::identity();
    let mut axes = Vec::with_capacity(robot.dof());
    for (j, &t) in robot.joints.iter().zip(theta) {
        axes.push((g.transform_vector(&j.axis), g.transform_point(&j.point)));
        g = g.compose(&j.motion(t));
    }
    let p = g.transform_point(&robot.marker_point(marker));
    // a prismatic joint's value is a length: its repeatability is not the angle `joint_sigma`,
    // so it adds no column (the noise model estimates what remains from the residuals)
    let cols = axes
        .iter()
        .zip(&robot.joints)
        .map(|((w, q), j)| {
            if j.is_prismatic() {
                Vector3::zeros()
            } else {
                w.cross(&(p - q))
            }
        })
        .collect();
    (p, cols)
}

/// Covariance (mm²) of the measured marker centre of one scan: `σ² I + σ_θ² J_θ J_θᵀ`.
fn scan_covariance(robot: &Robot, theta: &[f64], noise: f64, joint: f64) -> Matrix3<f64> {
    marker_covariance(robot, theta, 0, noise, joint)
}

/// [`scan_covariance`] of marker point `marker`.
fn marker_covariance(
    robot: &Robot,
    theta: &[f64],
    marker: usize,
    noise: f64,
    joint: f64,
) -> Matrix3<f64> {
    let (_, cols) = point_and_joint_columns(robot, theta, marker);
    let mut c = Matrix3::identity() * (noise * noise);
    for col in cols {
        c += col * col.transpose() * (joint * joint);
    }
    c
}

/// Standard deviation (mm) of the measured distance between the marker centres at `a` and `b`
/// under the noise model of [`predict`]: `sqrt(uᵀ (Σ_a + Σ_b) u)`, `Σ = σ² I + σ_θ² J_θ J_θᵀ`
/// (the weight `1/σ²` the pipeline gives the pair). 0 when the two marker positions coincide.
pub fn distance_std(
    robot: &Robot,
    a: &[f64],
    b: &[f64],
    noise_sigma: f64,
    joint_sigma: f64,
) -> f64 {
    let d = robot.tool_point(b) - robot.tool_point(a);
    let l = d.norm();
    if l == 0.0 {
        return 0.0;
    }
    let u = d / l;
    let c = scan_covariance(robot, a, noise_sigma, joint_sigma)
        + scan_covariance(robot, b, noise_sigma, joint_sigma);
    (u.transpose() * c * u)[(0, 0)].max(0.0).sqrt()
}

struct PairRows {
    /// (point a, point b) index: scan × markers + marker
    idx: Vec<(usize, usize)>,
    /// scaled Jacobian rows
    rows: Vec<Vec<f64>>,
    /// unit vectors from a to b
    u: Vec<Vector3<f64>>,
    /// variance of the measured distance
    var: Vec<f64>,
}

/// The rows of the pairs `layout` forms, one per marker point (`cov[s × markers + m]`: the
/// covariance of scan s's marker m).
fn pair_rows(
    robot: &Robot,
    dm: &mut DistanceModel,
    configurations: &[Vec<f64>],
    cov: &[Matrix3<f64>],
    layout: Layout,
) -> PairRows {
    let nm = robot.n_markers();
    let scales = model::column_scales(robot);
    let p = scales.len();
    let mut out = PairRows {
        idx: vec![],
        rows: vec![],
        u: vec![],
        var: vec![],
    };
    let mut row = vec![0.0; p];
    for (i, j) in layout.index_pairs(configurations.len()) {
        let (a, b) = (&configurations[i], &configurations[j]);
        let (sa, sb) = (dm.cache(a), dm.cache(b));
        for mk in 0..nm {
            let d = dm.distance_and_row_marker(a, b, mk, &mut row);
            if d <= 1e-9 {
                continue;
            }
            let u = (dm.marker_point_sc(&sb, mk) - dm.marker_point_sc(&sa, mk)) / d; // eq. (19)
            let (pa, pb) = (i * nm + mk, j * nm + mk);
            out.var
                .push((u.transpose() * (cov[pa] + cov[pb]) * u)[(0, 0)]);
            out.rows
                .push(row.iter().zip(&scales).map(|(x, s)| x * s).collect());
            out.u.push(u);
            out.idx.push((pa, pb));
        }
    }
    out
}

/// Expected accuracy of calibrating `robot` from scans at `configurations` (rad) paired by
/// `pairing`, each marker centre measured with isotropic noise `noise_sigma` (mm per coordinate)
/// and each configuration reached with joint repeatability `joint_sigma` (rad per joint), the
/// distances weighted by `1/var` as the pipeline does; validated on the pairs `pairing` forms
/// among the held-out `validation` configurations. Linearized at the nominal robot; see
/// [`Prediction`] and `docs/planning.md`.
pub fn predict(
    robot: &Robot,
    configurations: &[Vec<f64>],
    pairing: Pairing,
    noise_sigma: f64,
    joint_sigma: f64,
    validation: &[Vec<f64>],
) -> Prediction {
    let layout = Layout::single(pairing, configurations.len());
    predict_in(
        robot,
        configurations,
        layout,
        noise_sigma,
        joint_sigma,
        validation,
    )
}

/// [`predict`] with the training pairs of `layout` (stations) and every marker point of the robot
/// measured in each pair (the markers of one scan treated as independent measurements); the
/// held-out pairs are `layout.pairing` among `validation` in one station.
pub fn predict_in(
    robot: &Robot,
    configurations: &[Vec<f64>],
    layout: Layout,
    noise_sigma: f64,
    joint_sigma: f64,
    validation: &[Vec<f64>],
) -> Prediction {
    let p = model::n_params(robot);
    let scales = model::column_scales(robot);
    let mut dm = DistanceModel::new(robot);
    let nm = robot.n_markers();
    let covs = |configs: &[Vec<f64>]| -> Vec<Matrix3<f64>> {
        configs
            .iter()
            .flat_map(|t| {
                (0..nm).map(move |mk| marker_covariance(robot, t, mk, noise_sigma, joint_sigma))
            })
            .collect()
    };
    let cov = covs(configurations);
    let train = pair_rows(robot, &mut dm, configurations, &cov, layout);
    let m = train.rows.len();
    // weights 1/var (unit weights when there is no noise at all)
    let w: Vec<f64> = train
        .var
        .iter()
        .map(|&v| if v > 0.0 { 1.0 / v } else { 1.0 })
        .collect();
    let mut c_full = DMatrix::<f64>::zeros(p, p); // sandwich covariance, scaled coordinates
    let mut c_ind = DMatrix::<f64>::zeros(p, p); // (JᵀWJ)⁺
    let mut rank = 0;
    if m > 0 {
        let jw = DMatrix::from_fn(m, p, |r, c| train.rows[r][c] * w[r].sqrt());
        let spec = Spectrum::new(jw);
        rank = spec.rank().0;
        // P = V_k Σ_k⁻² V_kᵀ = (JᵀWJ)⁺
        let vk = spec.v.columns(0, rank).into_owned();
        let inv: DVector<f64> =
            DVector::from_fn(rank, |i, _| 1.0 / (spec.sigma[i] * spec.sigma[i]));
        let pinv = &vk * DMatrix::from_diagonal(&inv) * vk.transpose();
        // B = Jᵀ W D (p × 3N, N measured points): d l_r = u_rᵀ (e_b − e_a)
        let n = cov.len();
        let mut b = DMatrix::<f64>::zeros(p, 3 * n);
        for (r, &wr) in w.iter().enumerate() {
            let (ia, ib) = train.idx[r];
            let u = train.u[r];
            for c in 0..p {
                let g = train.rows[r][c] * wr;
                for k in 0..3 {
                    b[(c, 3 * ib + k)] += g * u[k];
                    b[(c, 3 * ia + k)] -= g * u[k];
                }
            }
        }
        // B Σ_e Bᵀ with Σ_e block-diagonal, one 3M × 3M block per scan: the M marker points of
        // a scan share its joint errors (σ_θ² J_m J_m'ᵀ between markers m, m'), their
        // instrument noise is independent
        let mut mid = DMatrix::<f64>::zeros(p, p);
        for (s, t) in configurations.iter().enumerate() {
            let cols: Vec<Vec<Vector3<f64>>> = (0..nm)
                .map(|mk| point_and_joint_columns(robot, t, mk).1)
                .collect();
            let sc = DMatrix::from_fn(3 * nm, 3 * nm, |i, j| {
                let (mi, mj) = (i / 3, j / 3);
                let joint: f64 = cols[mi]
                    .iter()
                    .zip(&cols[mj])
                    .map(|(a, b)| a[i % 3] * b[j % 3])
                    .sum();
                let own = if i == j {
                    noise_sigma * noise_sigma
                } else {
                    0.0
                };
                own + joint_sigma * joint_sigma * joint
            });
            let bs = b.columns(3 * nm * s, 3 * nm);
            mid += bs * sc * bs.transpose();
        }
        c_full = &pinv * mid * &pinv;
        c_ind = pinv;
    }
    let parameter_std: Vec<f64> = (0..p)
        .map(|c| c_full[(c, c)].max(0.0).sqrt() * scales[c])
        .collect();
    let vcov = covs(validation);
    let val = pair_rows(
        robot,
        &mut dm,
        validation,
        &vcov,
        Layout::single(layout.pairing, validation.len()),
    );
    let nv = val.rows.len();
    let (mut s_full, mut s_ind, mut s_meas) = (0.0, 0.0, 0.0);
    for (g, var) in val.rows.iter().zip(&val.var) {
        let g = DVector::from_column_slice(g);
        s_full += (g.transpose() * &c_full * &g)[(0, 0)] + var;
        s_ind += (g.transpose() * &c_ind * &g)[(0, 0)] + var;
        s_meas += var;
    }
    let rms = |s: f64| {
        if nv > 0 {
            (s / nv as f64).sqrt()
        } else {
            f64::NAN
        }
    };
    Prediction {
        parameter_std,
        validation_rms: rms(s_full),
        validation_rms_independent: rms(s_ind),
        measurement_rms: rms(s_meas),
        validation_pairs: nv,
        rank,
    }
}

// ---------------------------------------------------------------------------------------------
// selection

/// Reduced (identifiable-subspace) Jacobian rows of every candidate pair, one per marker point.
struct Pool {
    m: usize,
    k: usize,
    /// marker points measured in each pair
    markers: usize,
    /// k × markers·m(m−1)/2: the reduced rows of each pair (i < j), packed upper triangle
    /// ([`Pool::index`]), the pair's markers in consecutive columns
    rows: DMatrix<f64>,
    /// regularization of the information matrix (see [`Selector::score`])
    delta: f64,
}

impl Pool {
    /// First column of pair `(i, j)`, `i ≠ j`, in the packed upper triangle (its `markers`
    /// columns follow).
    #[inline]
    fn index(&self, a: usize, b: usize) -> usize {
        let (i, j) = if a < b { (a, b) } else { (b, a) };
        (i * self.m - i * (i + 1) / 2 + (j - i - 1)) * self.markers
    }

    fn new(robot: &Robot, cands: &[Vec<f64>]) -> Result<Pool, PlanError> {
        let m = cands.len();
        let p = model::n_params(robot);
        let nm = robot.n_markers();
        let n_pairs = m * (m - 1) / 2;
        if n_pairs * nm > MAX_CANDIDATES * (MAX_CANDIDATES - 1) / 2 {
            // the pool's memory: one row per pair and marker
            return Err(PlanError::TooManyCandidates(m));
        }
        let n_rows = n_pairs * nm;
        let scales = model::column_scales(robot);
        let mut dm = DistanceModel::new(robot);
        let sc: Vec<Vec<(f64, f64)>> = cands.iter().map(|t| dm.cache(t)).collect();
        let mut row = vec![0.0; p];
        let mut each_pair = |f: &mut dyn FnMut(usize, &[f64])| {
            let mut r = 0;
            for i in 0..m {
                for j in i + 1..m {
                    for mk in 0..nm {
                        dm.distance_and_row_marker_sc(&sc[i], &sc[j], mk, &mut row);
                        for (x, s) in row.iter_mut().zip(&scales) {
                            *x *= s;
                        }
                        f(r, &row);
                        r += 1;
                    }
                }
            }
        };
        // The identifiable subspace of the whole pool: every selection's null space contains the
        // pool's, so a selection's non-zero singular values are those of its rows times V_K.
        // V_K from the R factor of the pool's Jacobian, accumulated block by block (JᵀJ = RᵀR, so
        // R has the same singular values and right vectors), then the project's Jacobi SVD.
        const BLOCK: usize = 4096;
        let mut stack = DMatrix::<f64>::zeros(p + BLOCK, p);
        let mut filled = p; // the first p rows hold the current R
        let fold = |stack: &mut DMatrix<f64>, filled: usize| {
            let r = stack.rows(0, filled).into_owned().qr().r();
            stack.fill(0.0);
            stack.view_mut((0, 0), (r.nrows(), p)).copy_from(&r);
        };
        each_pair(&mut |_, x| {
            if filled == p + BLOCK {
                fold(&mut stack, filled);
                filled = p;
            }
            stack.row_mut(filled).copy_from_slice(x);
            filled += 1;
        });
        fold(&mut stack, filled);
        let spec = Spectrum::new(stack.rows(0, p).into_owned());
        let s1 = spec.sigma[0];
        let tau = rank_threshold(s1, n_rows, p); // the rows of the whole pool, as in `analyze`
        let k = spec.sigma.iter().filter(|&&x| x > tau && x > 0.0).count();
        if k == 0 {
            return Err(PlanError::NoInformation);
        }
        let vk_t = spec.v.columns(0, k).transpose();
        let mut rows = DMatrix::<f64>::zeros(k, n_rows);
        let mut mean_sq = 0.0;
        each_pair(&mut |r, x| {
            let mut col = rows.column_mut(r);
            col.gemv(
                1.0,
                &vk_t,
                &nalgebra::DVectorView::from_slice(x, x.len()),
                0.0,
            );
            mean_sq += col.norm_squared();
        });
        mean_sq /= n_rows.max(1) as f64;
        Ok(Pool {
            m,
            k,
            markers: nm,
            rows,
            delta: 1e-9 * mean_sq.max(f64::MIN_POSITIVE),
        })
    }
}

/// Comparable score of an information matrix: `(criterion, regularized log det)`, compared
/// lexicographically (the log det breaks ties, e.g. between rank-deficient sets whose index is 0).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Score {
    crit: f64,
    logdet: f64,
}

impl Score {
    fn better_than(&self, o: &Score) -> bool {
        let tol = 1e-12;
        if self.crit > o.crit * (1.0 + tol) + f64::MIN_POSITIVE {
            return true;
        }
        if self.crit < o.crit * (1.0 - tol) {
            return false;
        }
        self.logdet > o.logdet + tol * o.logdet.abs().max(1.0)
    }
}

struct Selector<'a> {
    pool: &'a Pool,
    layout: Layout,
    partners: Vec<usize>,
}

impl<'a> Selector<'a> {
    /// The rows of pair `(a, b)`, one column per marker point.
    fn rows(&self, a: usize, b: usize) -> nalgebra::DMatrixView<'a, f64> {
        self.pool
            .rows
            .columns(self.pool.index(a, b), self.pool.markers)
    }

    /// Adds `sign × Σ r rᵀ` over the pair's rows to `info`.
    fn add(&self, info: &mut DMatrix<f64>, a: usize, b: usize, sign: f64) {
        let r = self.rows(a, b);
        for c in r.column_iter() {
            info.ger(sign, &c, &c, 1.0);
        }
    }

    /// Adds `sign ×` the rows of the pairs position `pos` (holding candidate `cand`) forms with the
    /// other positions of `sel` (`sel.len()` positions, `sel[pos]` ignored).
    fn apply(
        &mut self,
        info: &mut DMatrix<f64>,
        sel: &[usize],
        pos: usize,
        cand: usize,
        sign: f64,
    ) {
        let mut partners = std::mem::take(&mut self.partners);
        self.layout.partners(pos, sel.len(), &mut partners);
        for &j in &partners {
            self.add(info, cand, sel[j], sign);
        }
        self.partners = partners;
    }

    fn info(&mut self, sel: &[usize]) -> DMatrix<f64> {
        let k = self.pool.k;
        let mut info = DMatrix::zeros(k, k);
        for (i, j) in self.layout.index_pairs(sel.len()) {
            self.add(&mut info, sel[i], sel[j], 1.0);
        }
        info
    }

    /// Score of `info = J_Sᵀ J_S` in the reduced space. The criterion is O1 as the regularized
    /// `log det(info + δI)` (monotone in O1 at a fixed number of pairs), or O3/O4/O5 from the
    /// eigenvalues `λ = σ²` (0 while `info` is rank-deficient in the reduced space).
    fn score(&self, info: &DMatrix<f64>, criterion: Criterion) -> Score {
        let k = self.pool.k;
        let mut reg = info.clone();
        for i in 0..k {
            reg[(i, i)] += self.pool.delta;
        }
        let logdet = match reg.cholesky() {
            Some(ch) => 2.0 * ch.l_dirty().diagonal().iter().map(|x| x.ln()).sum::<f64>(),
            None => f64::NEG_INFINITY,
        };
        let crit = match criterion {
            Criterion::O1 => logdet,
            _ => {
                let ev = info.clone().symmetric_eigenvalues();
                let max = ev.max().max(0.0);
                let min = ev.min();
                let s1 = max.sqrt();
                // same scale-aware rule as the rank (σ > τ), on σ = √λ
                let tau = rank_threshold(s1, self.pool.markers * self.pool.m * self.pool.m / 2, k);
                if !(min > 0.0 && min.sqrt() > tau) {
                    0.0
                } else {
                    match criterion {
                        Criterion::O3 => min.sqrt(),
                        Criterion::O4 => min / s1,
                        _ => 1.0 / ev.iter().map(|l| 1.0 / l.sqrt()).sum::<f64>(),
                    }
                }
            }
        };
        Score { crit, logdet }
    }
}

/// Greedy D-optimal addition, then exchange passes maximizing `criterion`. Returns the selected
/// candidate indices in scan order, the passes run and the swaps accepted.
fn select(pool: &Pool, layout: Layout, criterion: Criterion) -> (Vec<usize>, usize, usize) {
    let m = pool.m;
    let scans = layout.scans;
    let mut s = Selector {
        pool,
        layout,
        partners: Vec::new(),
    };
    // start: the pair with the largest rows (what one pair adds to log det(δI + ·))
    let (mut b0, mut b1, mut best) = (0, 1, -1.0);
    for i in 0..m {
        for j in i + 1..m {
            let n = s.rows(i, j).norm_squared();
            if n > best {
                (b0, b1, best) = (i, j, n);
            }
        }
    }
    let mut sel = vec![b0, b1];
    let mut used = vec![false; m];
    used[b0] = true;
    used[b1] = true;
    let mut info = s.info(&sel);
    // greedy addition (D-optimal: regularized log det)
    while sel.len() < scans {
        let pos = sel.len();
        sel.push(usize::MAX);
        let mut best: Option<(usize, Score, DMatrix<f64>)> = None;
        for (c, _) in used.iter().enumerate().filter(|(_, u)| !**u) {
            let mut trial = info.clone();
            s.apply(&mut trial, &sel, pos, c, 1.0);
            let sc = s.score(&trial, Criterion::O1);
            if best.as_ref().is_none_or(|(_, b, _)| sc.better_than(b)) {
                best = Some((c, sc, trial));
            }
        }
        let (c, _, trial) = best.expect("scans ≤ candidates");
        sel[pos] = c;
        used[c] = true;
        info = trial;
    }
    // exchange passes on the chosen criterion
    let mut current = s.score(&info, criterion);
    let (mut passes, mut swaps) = (0, 0);
    for _ in 0..50 {
        passes += 1;
        let mut improved = false;
        for pos in 0..sel.len() {
            let mut minus = info.clone();
            s.apply(&mut minus, &sel, pos, sel[pos], -1.0);
            let mut best: Option<(usize, Score)> = None;
            for (c, _) in used.iter().enumerate().filter(|(_, u)| !**u) {
                let mut trial = minus.clone();
                s.apply(&mut trial, &sel, pos, c, 1.0);
                let sc = s.score(&trial, criterion);
                let bar = best.as_ref().map_or(&current, |(_, b)| b);
                if sc.better_than(bar) {
                    best = Some((c, sc));
                }
            }
            if let Some((c, sc)) = best {
                used[sel[pos]] = false;
                used[c] = true;
                sel[pos] = c;
                info = s.info(&sel); // from scratch: no drift from repeated updates
                current = sc;
                swaps += 1;
                improved = true;
            }
        }
        if !improved {
            break;
        }
    }
    (sel, passes, swaps)
}

/// Plan the scans: candidates ([`candidates`]), selection maximizing `opts.criterion` over the
/// pairs `opts.pairing` forms (greedy addition, then exchange passes), the indices of the chosen
/// set ([`indices`]) and the expected accuracy ([`predict`]) against
/// [`VALIDATION_CONFIGURATIONS`] random held-out configurations within the same reduced limits.
/// Deterministic for a seed.
pub fn plan(robot: &Robot, opts: &PlanOptions) -> Result<Plan, PlanError> {
    if opts.scans < 2 {
        return Err(PlanError::TooFewScans(opts.scans));
    }
    if opts.candidates < opts.scans {
        return Err(PlanError::TooFewCandidates {
            scans: opts.scans,
            candidates: opts.candidates,
        });
    }
    if opts.candidates > MAX_CANDIDATES {
        return Err(PlanError::TooManyCandidates(opts.candidates));
    }
    let ok = |x: f64| x.is_finite() && x >= 0.0;
    if !ok(opts.noise_sigma) || !ok(opts.joint_sigma) {
        return Err(PlanError::BadNoise);
    }
    if opts.frames == 0 || opts.frames * 2 > opts.scans {
        return Err(PlanError::BadFrames {
            frames: opts.frames,
            scans: opts.scans,
        });
    }
    let layout = Layout {
        pairing: opts.pairing,
        frames: opts.frames,
        scans: opts.scans,
    };
    let cands = candidates(robot, opts)?;
    let pool = Pool::new(robot, &cands)?;
    let (sel, exchange_passes, swaps) = select(&pool, layout, opts.criterion);
    let configurations: Vec<Vec<f64>> = sel.iter().map(|&i| cands[i].clone()).collect();
    let limits = planning_limits(robot, opts.margin)?;
    // held-out configurations from their own stream of the seed
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x5eed_0f4e_1d00_0000_u64);
    let validation: Vec<Vec<f64>> = (0..VALIDATION_CONFIGURATIONS)
        .map(|_| random_in(&limits, &mut rng))
        .collect();
    let prediction = predict_in(
        robot,
        &configurations,
        layout,
        opts.noise_sigma,
        opts.joint_sigma,
        &validation,
    );
    Ok(Plan {
        indices: indices_in(robot, &configurations, layout),
        configurations,
        prediction,
        validation,
        candidates: cands.len(),
        exchange_passes,
        swaps,
    })
}

/// The next configuration to scan given the configurations `taken` (rad, scan order): the
/// candidate of `candidates(robot, opts)` that adds the most information (D-optimal: the
/// regularized `log det` of the reduced information matrix) to the pairs `opts.pairing` forms
/// with the taken scans, every marker point measured. Sequential selection for a session being
/// scanned (`pipeline watch`); deterministic for a seed.
pub fn next_configuration(
    robot: &Robot,
    taken: &[Vec<f64>],
    opts: &PlanOptions,
) -> Result<Vec<f64>, PlanError> {
    let cands = candidates(robot, opts)?;
    if taken.len() + cands.len() > MAX_CANDIDATES {
        return Err(PlanError::TooManyCandidates(taken.len() + cands.len()));
    }
    let mut all: Vec<Vec<f64>> = taken.to_vec();
    all.extend(cands.iter().cloned());
    if all.len() < 2 {
        return Err(PlanError::TooFewCandidates {
            scans: 2,
            candidates: all.len(),
        });
    }
    let pool = Pool::new(robot, &all)?;
    let t = taken.len();
    let layout = Layout::single(opts.pairing, t + 1);
    let mut s = Selector {
        pool: &pool,
        layout,
        partners: Vec::new(),
    };
    let mut sel: Vec<usize> = (0..t).collect();
    let info = s.info(&sel);
    sel.push(usize::MAX);
    let mut best: Option<(usize, Score)> = None;
    for c in t..all.len() {
        let mut trial = info.clone();
        s.apply(&mut trial, &sel, t, c, 1.0);
        let sc = s.score(&trial, Criterion::O1);
        if best.as_ref().is_none_or(|(_, b)| sc.better_than(b)) {
            best = Some((c, sc));
        }
    }
    let (c, _) = best.expect("at least one candidate");
    Ok(all[c].clone())
}
