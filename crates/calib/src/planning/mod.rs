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
//!   [`identify`](crate::identify()) computes, from per-scan marker and joint noise, and the RMS of held-out
//!   distance errors it implies. See `docs/planning.md`.

use std::fmt;

use crate::gravity::GravityModel;

mod candidates;
mod indices;
mod loads;
mod prediction;
mod selection;

pub use candidates::candidates;
pub use indices::{indices, indices_in, indices_of};
pub use prediction::{distance_std, predict, predict_in, predict_loaded};
pub use selection::{next_configuration, plan};

#[cfg(doc)]
use crate::identifiability::rank_threshold;
#[cfg(doc)]
use crate::model;

/// The observability index that the selection maximizes (Sun & Hollerbach 2008's numbering).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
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
    /// every criterion, in the order they are printed
    pub const ALL: [Criterion; 4] = [Criterion::O1, Criterion::O3, Criterion::O4, Criterion::O5];
    /// the name printed and taken (`O1`, …)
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

/// Where the candidate configurations come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum CandidateMethod {
    /// uniformly random within the limits minus the margin
    Random,
    /// the paper's section 2.2 scheme as configurations, repeated with fresh angles
    Paper,
    /// one round of the paper's scheme, then random candidates
    Mixed,
}

impl CandidateMethod {
    /// every candidate method, in the order they are printed
    pub const ALL: [CandidateMethod; 3] = [
        CandidateMethod::Random,
        CandidateMethod::Paper,
        CandidateMethod::Mixed,
    ];
    /// the name printed and taken (`random`, …)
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

/// The pairs the run will form among the chosen scans, in scan order (the pipeline's
/// `[measurement] pairs`): all pairs, the first scan with every other, or consecutive scans.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Pairing {
    /// every pair of scans
    All,
    /// the first scan with every other
    FromFirst,
    /// consecutive scans
    Chain,
}

impl Pairing {
    /// every pairing, in the order they are printed
    pub const ALL: [Pairing; 3] = [Pairing::All, Pairing::FromFirst, Pairing::Chain];
    /// the name printed and taken (`all`, …)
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

/// How the pairs of a plan are formed: `pairing` within each of `frames` instrument stations
/// (scanner placements, fixture placements), which take the `scans` positions in consecutive
/// blocks (station 1 the first `scans/frames`, and so on): distances only join scans of one
/// station.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    /// which pairs of scans are measured
    pub pairing: Pairing,
    /// stations the scans are split into (consecutive blocks)
    pub frames: usize,
    /// number of scans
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
/// Options of [`plan`].
pub struct PlanOptions {
    /// number of configurations to scan
    pub scans: usize,
    /// size of the candidate pool
    pub candidates: usize,
    /// the observability index maximised
    pub criterion: Criterion,
    /// where the candidate configurations come from
    pub method: CandidateMethod,
    /// rad, kept off each joint limit
    pub margin: f64,
    /// seed of the candidate pool and the noise draws
    pub seed: u64,
    /// which pairs of scans the run will use
    pub pairing: Pairing,
    /// instrument stations the scans are split into (consecutive blocks; pairs within each)
    pub frames: usize,
    /// mm, standard deviation of each coordinate of a measured marker centre
    pub noise_sigma: f64,
    /// rad, standard deviation of each joint angle when a configuration is reached (repeatability)
    pub joint_sigma: f64,
    /// the robot's masses: the compliance of each joint whose gravity torque varies over the
    /// candidates is a parameter of the selection and the prediction (docs/model.md section 8;
    /// docs/planning.md); `None`: geometry only
    pub gravity: Option<GravityModel>,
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
            gravity: None,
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
    /// the value of criterion `c`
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
    /// with masses ([`PlanOptions::gravity`]): the joints (0-based) whose compliance is estimated
    /// with the geometry, those whose gravity torque varies over the scans; empty without
    pub compliance_joints: Vec<usize>,
    /// the standard deviation of each of those joints' compliance (rad/(N·m), mm/N for a
    /// prismatic joint), as [`Prediction::parameter_std`]; infinite (`null` in JSON) for one the
    /// scans do not fix (its deflection moves no marker point, e.g. one on the joint's axis, or
    /// it is a combination of the geometry's parameters)
    pub compliance_std: Vec<f64>,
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
/// The configurations chosen, their observability and their predicted accuracy.
pub struct Plan {
    /// rad, in selection order (scan 0001 first)
    pub configurations: Vec<Vec<f64>>,
    /// the observability indices of the chosen set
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
/// Why [`plan`] refused its options.
pub enum PlanError {
    #[error("at least 2 scans are needed (asked for {0})")]
    /// fewer than 2 scans asked for
    TooFewScans(usize),
    #[error("{scans} scans cannot be chosen from {candidates} candidates; raise the number of candidates")]
    /// more scans asked for than candidates
    TooFewCandidates {
        /// scans asked for
        scans: usize,
        /// candidates asked for
        candidates: usize,
    },
    #[error("joint {joint} ({name:?}): its range ({lo_deg:.1}° … {hi_deg:.1}°) is not wider than twice the margin of {margin_deg:.1}°; lower the margin")]
    /// a joint's range is not wider than twice the margin
    MarginTooLarge {
        /// the joint, 0-based
        joint: usize,
        /// its name
        name: String,
        /// its lower limit, degrees
        lo_deg: f64,
        /// its upper limit, degrees
        hi_deg: f64,
        /// the margin, degrees
        margin_deg: f64,
    },
    #[error("the margin must be a finite non-negative angle (got {0} rad)")]
    /// the margin is negative or not finite (rad)
    BadMargin(f64),
    #[error("at most {max} candidates are supported (asked for {0}); the pool stores one row per pair", max = MAX_CANDIDATES)]
    /// more candidates than [`MAX_CANDIDATES`]
    TooManyCandidates(usize),
    #[error("noise_sigma and joint_sigma must be finite and non-negative")]
    /// a noise σ is negative or not finite
    BadNoise,
    #[error("the candidates carry no information: every pair has the same marker position")]
    /// every candidate pair has the marker at one place
    NoInformation,
    #[error("{frames} stations for {scans} scans: each station needs at least 2 scans (1 ≤ frames ≤ scans/2)")]
    /// a station would have fewer than 2 scans
    BadFrames {
        /// stations asked for
        frames: usize,
        /// scans asked for
        scans: usize,
    },
}

/// Largest candidate pool [`plan`] accepts: the pool keeps one reduced Jacobian row per pair
/// (1000 candidates: 499 500 rows, ~85 MB for a 6R robot).
pub const MAX_CANDIDATES: usize = 1000;

/// Held-out configurations drawn for [`plan`]'s prediction.
pub const VALIDATION_CONFIGURATIONS: usize = 40;
