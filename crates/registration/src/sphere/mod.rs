//! Sphere marker of known radius: detection among clutter with no prior position, then a
//! geometric least-squares refinement of the centre. Nothing is tuned to one scanner's noise:
//! every band and cut is a multiple of the noise measured around the candidate.
//!
//! 1. Detection by normal voting ([`crate::sphere_vote`]): the cloud thinned to one point per
//!    voxel (side `voxel`, default r/4), PCA normals oriented to the scanner, each point votes
//!    for the centre `p − r·n` behind the visible surface in a sparse accumulator (cell
//!    `vote_cell`, default r/3); the `max_candidates` strongest peaks at least r apart are
//!    verified on the full cloud, and 3× as many further peaks when none of them is a sphere. Its cost after one hashing pass depends on the area in view,
//!    not on the number of points, and its success not on the support fraction. If no peak
//!    survives the verification, the RANSAC detector of the first versions (minimal samples on
//!    a random subsample) is tried as a fallback (`ransac_fallback`).
//! 2. Verification and refinement of each candidate, on every point near its sphere (within
//!    `r/4`, and within twice the inlier band where the noise is larger). Scanner noise moves
//!    a point along its ray from the scanner, so each point is measured along its ray: its
//!    residual is how far it lies from where the ray meets the sphere, and its incidence
//!    angle θ is the ray's, which the noise does not change. The robust spread σ̂
//!    (1.4826·MAD) of these residuals sets the inlier band (`outlier_sigma` σ̂), then
//!    Levenberg–Marquardt on the same residuals with r known (their least squares are the
//!    maximum likelihood of line-of-sight noise), repeated until the band is stable. Rays that
//!    meet the sphere beyond `max_incidence_deg`, or whose normal component towards the
//!    scanner, r·cos θ, is below 3σ̂ (the grazing cut scales with the noise), are not used.
//!    The noise `σ̂` is re-measured at the final centre on a band of twice the inlier band and
//!    reported (`SphereFit::noise`). (The cheap first check on voxel centroids, whose noise
//!    is averaged and has no direction, uses the geometric residual `|p − c| − r` instead.)
//! 3. Acceptance: at least `min_inliers` (or the `min_support` hint) points; a cap half-angle
//!    of at least `min_cap_half_angle_deg`; points that cover a cap, not a strip (the two
//!    spreads of their directions across the line of sight within 1 : 0.15); a line-of-sight
//!    noise around the free-radius sphere at most 3× the scan's surface noise (median over the
//!    voxels of their plane-fit spread / cos incidence, measured while thinning; not used when
//!    it reads near the voxel's own spread, which it cannot exceed), or 3× the data sheet's
//!    (`scanner_noise`) where that is larger (a background cleaner than the marker, as a smoothed
//!    or quantised export has, reads a floor near 0: when no candidate is accepted and some were
//!    rejected by this test alone, those are checked again against the noise of the marker's own
//!    raw points where that is larger, see `Floor::of_marker`); a sphere that explains the points better than a plane (plane RMS ≥
//!    1.1 × sphere RMS: the curvature shows above the noise) and better than the best cylinder
//!    (the same 1.1, on at most 1000 of the inliers: a link or a cable of about the marker's
//!    radius is curved one way only); residuals that look like noise
//!    (neighbouring points' residuals not mostly shared, see `whiteness`: a stem or an edge
//!    fitted by a sphere leaves a smooth misfit); a free-radius fit within
//!    `max_free_radius_deviation` of the stated radius.
//! 4. Ranking: accepted spheres (distinct centres) ranked by `inliers / rms²` (the
//!    information on the centre); the runner-up makes the scan ambiguous only when it scores
//!    at least `second_sphere_ratio` of the best (a true tie): the status then gives both
//!    positions; otherwise the runner-ups are listed in `SphereFit::other_spheres`.
//! 5. Uncertainty: centre covariance `σ̂² (JᵀJ)⁻¹` of the line-of-sight residuals with
//!    `σ̂² = Σ res² / (n − 3)`; the free
//!    radius gets its own σ from the 4-parameter fit (on a regular stride of at most 50 000
//!    of the inliers, as the noise test of step 3: both are tests, and at that many points
//!    their own errors are far inside their bounds), and a free radius beyond
//!    max(`free_radius_sigmas` σ, `free_radius_floor` · r, 5σ̂²/r) from the stated one is flagged
//!    (`SphereFit::radius_mismatch`).
//!
//! Optional hints (`crop`, `range`, `min_support`) restrict the search for hard scenes.
//! Deterministic given the input and `seed` (ChaCha8; only the fallback samples).

use std::borrow::Cow;

use nalgebra::{Matrix3, Point3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::sphere_vote::{vote_candidates, VoteSettings};

mod checks;
mod detect;
mod lsq;
mod refine;

use checks::{knn_noise_floor, surface_noise, FLOOR_SATURATION, RESERVE_FACTOR};
use detect::detect;
use lsq::lm_known_radius;
use refine::refine;

/// Options of [`fit_sphere_marker`]; lengths in mm.
#[derive(Clone, Debug)]
pub struct SphereOptions {
    /// Known radius of the marker.
    pub radius: f64,
    /// Scanner optical centre in the scan frame (default: the origin).
    pub scanner_origin: Point3<f64>,
    /// Seed of the RANSAC fallback's sampling.
    pub seed: u64,
    /// Voxel side of the thinned cloud the votes come from (default r/4).
    pub voxel: f64,
    /// Accumulator cell of the centre votes (default r/3).
    pub vote_cell: f64,
    /// Peaks of the accumulator verified on the full cloud (default 10).
    pub max_candidates: usize,
    /// At most this many points take part in the voting, a regular stride beyond
    /// (default 200 000); the verification always uses every point.
    pub vote_max_points: usize,
    /// Run the RANSAC detector when no voted candidate is accepted (default true).
    pub ransac_fallback: bool,
    /// RANSAC fallback: inlier band around the sphere (default 2% of the radius).
    pub ransac_threshold: f64,
    /// RANSAC fallback: number of hypotheses (default 250).
    pub ransac_iterations: usize,
    /// RANSAC fallback: size of the random subsample (default 3000).
    pub detect_sample: usize,
    /// RANSAC fallback: minimum support of the best hypothesis, as a fraction of the
    /// subsample (default 0.02).
    pub min_support_fraction: f64,
    /// A runner-up whose score (`inliers / rms²`) reaches this fraction of the best one's makes
    /// the scan ambiguous (default 0.7).
    pub second_sphere_ratio: f64,
    /// Grazing cut: points whose line of sight makes more than this angle with the sphere
    /// normal are not used in the fit (default 80°); the noise may make it stricter.
    pub max_incidence_deg: f64,
    /// Residual outlier cut in robust standard deviations (default 3).
    pub outlier_sigma: f64,
    /// Fewest inliers for a fit (default 20).
    pub min_inliers: usize,
    /// Smallest cap half-angle accepted (default 10°).
    pub min_cap_half_angle_deg: f64,
    /// Largest accepted |free radius − radius| / radius (default 0.2); `None`: not checked.
    pub max_free_radius_deviation: Option<f64>,
    /// Also fit the radius freely and report it (default true).
    pub free_radius: bool,
    /// A free radius further than this many of its σ from the stated radius is flagged
    /// (default 3) …
    pub free_radius_sigmas: f64,
    /// … and further than this fraction of the radius (default 0.005), or than 5σ̂²/r (the
    /// bias of a free-radius fit on a cap under noise σ̂), whichever is larger.
    pub free_radius_floor: f64,
    /// Hint: only points inside this box `[min, max]` (scan frame, mm) are searched.
    pub crop: Option<[Point3<f64>; 2]>,
    /// Hint: only points whose distance from the scanner origin is in `[near, far]` (mm).
    pub range: Option<[f64; 2]>,
    /// Hint: fewest points on the marker (replaces `min_inliers` when larger).
    pub min_support: Option<usize>,
    /// The scanner's line-of-sight noise from its data sheet, mm: a floor under the noise
    /// measured in the scan (never below it), for the test of the marker's noise.
    pub scanner_noise: Option<f64>,
}

impl SphereOptions {
    /// The defaults for a sphere marker of `radius` mm.
    pub fn new(radius: f64) -> Self {
        SphereOptions {
            radius,
            scanner_origin: Point3::origin(),
            seed: 0,
            voxel: radius / 4.0,
            vote_cell: radius / 3.0,
            max_candidates: 10,
            vote_max_points: 200_000,
            ransac_fallback: true,
            ransac_threshold: 0.02 * radius,
            ransac_iterations: 250,
            detect_sample: 3000,
            min_support_fraction: 0.02,
            second_sphere_ratio: 0.7,
            max_incidence_deg: 80.0,
            outlier_sigma: 3.0,
            min_inliers: 20,
            min_cap_half_angle_deg: 10.0,
            max_free_radius_deviation: Some(0.2),
            free_radius: true,
            free_radius_sigmas: 3.0,
            free_radius_floor: 0.005,
            crop: None,
            range: None,
            min_support: None,
            scanner_noise: None,
        }
    }
}

/// Fitted sphere marker.
#[derive(Clone, Debug)]
pub struct SphereFit {
    /// The fitted centre, mm, in the scan frame.
    pub center: Point3<f64>,
    /// The radius the centre was fitted with (the known radius).
    pub radius: f64,
    /// Radius of a free-radius fit on the same inliers (a regular stride of at most 50 000 of
    /// them).
    pub free_radius: Option<f64>,
    /// σ of the free radius (from the 4-parameter fit's covariance, on the points it used).
    pub free_radius_sigma: Option<f64>,
    /// The free radius disagrees with the stated one beyond
    /// max(`free_radius_sigmas` σ, `free_radius_floor` · r).
    pub radius_mismatch: bool,
    /// RMS of `|p − c| − r` over the inliers.
    pub rms: f64,
    /// Noise measured in the scan, along the line of sight: robust spread (1.4826·MAD) of the
    /// residuals `(|p − c| − r) / cos θ` (θ: incidence angle) around the sphere, on a band of
    /// twice the inlier band (mm).
    pub noise: f64,
    /// The scan's surface noise along the line of sight, measured away from the marker
    /// (median over the surfaces' voxels, or k-nearest-neighbour planes for sparse scans);
    /// None when the scan has too few surface patches to tell.
    pub surface_noise: Option<f64>,
    /// Points within the inlier band of the fitted sphere.
    pub inliers: usize,
    /// Points given to the fit.
    pub points_total: usize,
    /// 99th percentile of the angle at the centre between the inliers and the direction to
    /// the scanner.
    pub cap_half_angle_deg: f64,
    /// Centre covariance (mm²).
    pub covariance: Matrix3<f64>,
    /// Other accepted spheres of the stated radius in the scan (ranked below this one).
    pub other_spheres: Vec<Point3<f64>>,
    /// Their fits, in the same order: a choice across the session (which sphere moves as the
    /// robot says) may prefer one of them.
    pub alternatives: Vec<SphereFit>,
}

/// Why no centre is given; Display is a short status for a technician.
#[derive(Clone, Debug, thiserror::Error)]
pub enum SphereError {
    #[error("invalid sphere radius {0}")]
    /// the radius is not a positive finite length
    InvalidRadius(f64),
    #[error("too few points ({0})")]
    /// the scan has too few points to fit
    TooFewPoints(usize),
    #[error(
        "no sphere of radius {radius:.2} mm found (best support {:.0}% of {points} points)",
        support * 100.0
    )]
    /// no sphere of the radius is supported well enough
    NotFound {
        /// the marker radius, mm
        radius: f64,
        /// the best support found, as a share of `points`
        support: f64,
        /// points searched
        points: usize,
    },
    #[error(
        "{count} spheres of radius {radius:.2} mm found, equally good: at {}",
        fmt_centers(centers)
    )]
    /// several spheres of the radius are equally well supported
    Multiple {
        /// how many
        count: usize,
        /// the marker radius, mm
        radius: f64,
        /// their centres, mm
        centers: Vec<Point3<f64>>,
        /// the fits of the tied spheres, in the order of `centers`
        fits: Vec<SphereFit>,
    },
    #[error("sphere of radius {radius:.2} mm found but rejected: {reason}")]
    /// a sphere was found but a check refused it
    Rejected {
        /// the marker radius, mm
        radius: f64,
        /// the check that refused it, in words
        reason: String,
    },
}

fn fmt_centers(centers: &[Point3<f64>]) -> String {
    centers
        .iter()
        .map(|c| format!("({:.2}, {:.2}, {:.2})", c.x, c.y, c.z))
        .collect::<Vec<_>>()
        .join(" and ")
}

/// Points kept by the hints (all of them, borrowed, when there are none).
fn apply_hints<'a>(points: &'a [Point3<f64>], opts: &SphereOptions) -> Cow<'a, [Point3<f64>]> {
    if opts.crop.is_none() && opts.range.is_none() {
        return Cow::Borrowed(points);
    }
    let o = opts.scanner_origin;
    Cow::Owned(
        points
            .iter()
            .filter(|p| {
                opts.crop
                    .is_none_or(|[lo, hi]| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]))
                    && opts.range.is_none_or(|[near, far]| {
                        let d = (*p - o).norm();
                        d >= near && d <= far
                    })
            })
            .copied()
            .collect(),
    )
}

/// A candidate the noise test alone rejected: where it started, how it was rejected, its
/// support.
type Noisy = (Point3<f64>, NoiseRejection, usize);

/// Why a candidate was not accepted.
struct CandidateError {
    error: SphereError,
    /// points the candidate's sphere had (0 when it failed before counting)
    support: usize,
    /// true when it failed a geometric check (cap, plane, radius), not for lack of points
    geometric: bool,
    /// when the noise test rejected it: where and by how much (boxed: errors stay small)
    noisy: Option<Box<NoiseRejection>>,
}

/// Where and by how much the noise test rejected a candidate: its sphere's centre, its inliers'
/// band (mm), the noise it measured (mm) and the most it allows, in floors.
#[derive(Clone, Copy, Debug)]
struct NoiseRejection {
    centre: Point3<f64>,
    band: f64,
    noise: f64,
    ratio: f64,
}

/// The noise a marker's line-of-sight residuals are held against (mm), whose it is (for the
/// message), and the scan's own (reported in the fit).
#[derive(Clone, Copy, Debug)]
struct Floor {
    mm: f64,
    whose: &'static str,
    scan: f64,
}

impl Floor {
    /// The scan's surface noise, or the data sheet's where that is larger.
    fn of_scan(scan: f64, sheet: Option<f64>) -> Floor {
        let (mm, whose) = match sheet {
            Some(s) if s > scan => (s, "the data sheet's noise"),
            _ => (scan, "the scan's surface noise"),
        };
        Floor { mm, whose, scan }
    }

    /// The noise of the marker's own raw points near the sphere about `centre` (within `band`
    /// of it), where they form a surface and it is larger than this floor: k-nearest-neighbour
    /// planes, over which a sphere's curvature is negligible, measure the scanner's noise
    /// without the sphere model. A background cleaner than the marker (noiseless, quantised,
    /// smoothed by an export) then cannot make a real sphere's noise look like a wide band;
    /// points of other things gathered in one are each locally smooth, so their band still
    /// stands out, and a blob of strays is no surface and has none.
    /// `None` too where the noise the test measured exceeds the ratio it allows of that floor
    /// as well (the same test would reject the candidate again).
    fn of_marker(
        self,
        points: &[Point3<f64>],
        at: NoiseRejection,
        opts: &SphereOptions,
    ) -> Option<Floor> {
        let (centre, band) = (at.centre, at.band);
        let r = opts.radius;
        // (a band of half the radius is no thin shell: nothing to measure the noise on)
        if 2.0 * band >= r {
            return None;
        }
        let (lo2, hi2) = ((r - band).powi(2), (r + band).powi(2));
        let near: Vec<Point3<f64>> = points
            .iter()
            .filter(|p| (lo2..=hi2).contains(&(*p - centre).norm_squared()))
            .copied()
            .collect();
        let own = surface_noise(&near, &opts.scanner_origin)?;
        (own > self.mm && at.noise <= at.ratio * own).then_some(Floor {
            mm: own,
            whose: "the marker's own surface noise",
            scan: self.scan,
        })
    }
}

/// The vote's settings from the options: voxel r/4 and cell r/3 unless given.
fn vote_settings(opts: &SphereOptions) -> VoteSettings {
    let r = opts.radius;
    VoteSettings {
        radius: r,
        origin: opts.scanner_origin,
        voxel: if opts.voxel > 0.0 {
            opts.voxel
        } else {
            r / 4.0
        },
        cell: if opts.vote_cell > 0.0 {
            opts.vote_cell
        } else {
            r / 3.0
        },
        // (the peaks beyond `max_candidates` are a reserve, verified only when none of the
        // first is a sphere: a cap of a few points per voxel may rank below clutter peaks)
        max_candidates: RESERVE_FACTOR * opts.max_candidates.max(1),
        max_points: opts.vote_max_points.max(1000),
    }
}

/// The options of a candidate's first check, on the thinned cloud.
fn coarse_options(opts: &SphereOptions) -> SphereOptions {
    let mut coarse = opts.clone();
    coarse.min_inliers = 8;
    coarse.min_support = None;
    coarse.free_radius = true;
    // (voxel centroids of a noisy cap lie on a smaller sphere: averaging across the noise
    // pulls them inwards, by up to ~25% of the radius when the noise is as large as the
    // voxel; the full check holds the stated bound)
    coarse.max_free_radius_deviation = opts.max_free_radius_deviation.map(|d| 2.0 * d);
    coarse
}

/// The spheres accepted so far (one per place: of two within half a radius, the one with
/// more inliers) and the most telling refusal.
struct Found {
    radius: f64,
    fits: Vec<SphereFit>,
    best_err: Option<CandidateError>,
    noisy: Vec<Noisy>,
}

impl Found {
    fn new(radius: f64) -> Found {
        Found {
            radius,
            fits: Vec::new(),
            best_err: None,
            noisy: Vec::new(),
        }
    }

    /// [`Found::take`], noting a candidate (started at `c`) that the noise test rejected.
    fn take_noting(&mut self, (c, result): (Point3<f64>, Result<SphereFit, CandidateError>)) {
        if let Err(CandidateError {
            noisy: Some(at),
            support,
            ..
        }) = &result
        {
            self.noisy.push((c, **at, *support));
        }
        self.take(result);
    }

    /// Keeps a candidate's fit, or its refusal if it says more than the one kept (a geometric
    /// refusal before one for lack of points, then the larger support).
    fn take(&mut self, result: Result<SphereFit, CandidateError>) {
        match result {
            Ok(fit) => {
                if let Some(a) = self
                    .fits
                    .iter_mut()
                    .find(|a| (a.center - fit.center).norm() < 0.5 * self.radius)
                {
                    if fit.inliers > a.inliers {
                        *a = fit;
                    }
                } else {
                    self.fits.push(fit);
                }
            }
            Err(e) => {
                let better = match &self.best_err {
                    None => true,
                    Some(b) => (e.geometric, e.support) > (b.geometric, b.support),
                };
                if better {
                    self.best_err = Some(e);
                }
            }
        }
    }

    /// The marker: the accepted sphere with the most information on its centre, the others as
    /// alternatives; an error if none was accepted or two are equally good. `searched` points
    /// were searched of the `given` ones.
    fn verdict(
        self,
        opts: &SphereOptions,
        searched: usize,
        given: usize,
    ) -> Result<SphereFit, SphereError> {
        let r = self.radius;
        let mut accepted = self.fits;
        if accepted.is_empty() {
            return Err(match self.best_err {
                Some(CandidateError {
                    error,
                    geometric: true,
                    ..
                }) => error,
                other => SphereError::NotFound {
                    radius: r,
                    support: other.map_or(0.0, |e| e.support as f64 / searched.max(1) as f64),
                    points: given,
                },
            });
        }
        // rank by the information on the centre
        let score = |f: &SphereFit| f.inliers as f64 / f.rms.max(1e-12).powi(2);
        accepted.sort_by(|a, b| score(b).total_cmp(&score(a)));
        if accepted.len() >= 2 {
            let (a, b) = (&accepted[0], &accepted[1]);
            if score(b) >= opts.second_sphere_ratio * score(a) {
                let mut fits: Vec<SphereFit> = accepted.drain(..2).collect();
                for f in &mut fits {
                    f.points_total = given;
                }
                return Err(SphereError::Multiple {
                    count: 2,
                    radius: r,
                    centers: fits.iter().map(|f| f.center).collect(),
                    fits,
                });
            }
        }
        let mut fit = accepted.remove(0);
        for f in &mut accepted {
            f.points_total = given;
        }
        fit.other_spheres = accepted.iter().map(|f| f.center).collect();
        fit.alternatives = accepted;
        fit.points_total = given;
        Ok(fit)
    }
}

/// Finds the sphere marker of radius `opts.radius` in a scan and fits its centre.
///
/// ```
/// use nalgebra::Point3;
/// use rand::SeedableRng;
/// use registration::{fit_sphere_marker, render_marker_scene, MarkerScene, SphereOptions};
///
/// // a 12.7 mm sphere 600 mm in front of the scanner: its visible cap, 20 µm noise, strays
/// let center = Point3::new(10.0, -5.0, 600.0);
/// let scene = MarkerScene {
///     center,
///     radius: 12.7,
///     scanner_origin: Point3::origin(),
///     cap_points: 2000,
///     max_incidence_deg: 75.0,
///     noise_sigma: 0.02,
///     stem: None,
///     background: None,
///     stray_points: 50,
///     stray_half_size: 60.0,
/// };
/// let points = render_marker_scene(&scene, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1));
/// let fit = fit_sphere_marker(&points, &SphereOptions::new(12.7))?;
/// assert!((fit.center - center).norm() < 0.01, "{}", fit.center);
/// # Ok::<(), registration::SphereError>(())
/// ```
pub fn fit_sphere_marker(
    points: &[Point3<f64>],
    opts: &SphereOptions,
) -> Result<SphereFit, SphereError> {
    let r = opts.radius;
    if !(r.is_finite() && r > 0.0) {
        return Err(SphereError::InvalidRadius(r));
    }
    let min_points = opts.min_inliers.max(4);
    if points.len() < min_points {
        return Err(SphereError::TooFewPoints(points.len()));
    }
    let pts = apply_hints(points, opts);
    let pts: &[Point3<f64>] = &pts;
    let settings = vote_settings(opts);
    let votes = vote_candidates(pts, &settings);
    let (candidates, noise_floor) = (&votes.candidates, votes.noise_floor);
    // a first check of a candidate on the thinned cloud (cheap: one point per voxel); only
    // those that pass are verified on every point, from the centre found there
    let coarse = coarse_options(opts);
    // a voxel's points span at most the voxel, so its spread reads at most ~0.29 voxel whatever
    // the noise: a floor near that is only a lower bound (noise as large as the voxel), and
    // there is no floor to hold a sphere's noise against
    let noise_floor = match noise_floor {
        Some(f) if f >= FLOOR_SATURATION * settings.voxel => None,
        Some(f) => Some(f),
        None => knn_noise_floor(pts, &opts.scanner_origin),
    }
    .map(|f| Floor::of_scan(f, opts.scanner_noise));
    let verify = |c: Point3<f64>, floor: Option<Floor>| -> Result<SphereFit, CandidateError> {
        let first = refine(&votes.thinned, c, &coarse, floor, None, true)?;
        let band = opts.outlier_sigma.max(1.0) * first.noise;
        refine(pts, first.center, opts, floor, Some(band), false)
    };
    let mut found = Found::new(r);
    // the strongest peak first; the others (in parallel) only if they could rival it: a
    // sphere as well seen as an accepted one has comparable votes
    let first_peaks = candidates.len().min(opts.max_candidates.max(1));
    let (candidates, reserve) = candidates.split_at(first_peaks);
    if let Some((first, rest)) = candidates.split_first() {
        let r0 = (first.center, verify(first.center, noise_floor));
        let cutoff = if r0.1.is_ok() { first.votes / 4 } else { 0 };
        let others: Vec<_> = rest
            .par_iter()
            .filter(|c| c.votes >= cutoff)
            .map(|c| (c.center, verify(c.center, noise_floor)))
            .collect();
        for rr in std::iter::once(r0).chain(others) {
            found.take_noting(rr);
        }
    }
    if found.fits.is_empty() && !reserve.is_empty() {
        let more: Vec<_> = reserve
            .par_iter()
            .map(|c| (c.center, verify(c.center, noise_floor)))
            .collect();
        for rr in more {
            found.take_noting(rr);
        }
    }
    // none accepted, and some only for their noise: those again against the marker's own (see
    // `Floor::of_marker`), the best supported first; measured only here, so that scans whose
    // marker passes (cluttered ones, where many candidates fail the noise test) pay nothing
    if let (true, Some(floor)) = (found.fits.is_empty(), noise_floor) {
        let mut noisy = std::mem::take(&mut found.noisy);
        noisy.sort_by_key(|n| std::cmp::Reverse(n.2));
        let again: Vec<_> = noisy
            .par_iter()
            .take(opts.max_candidates.max(1))
            .filter_map(|&(c, at, _)| Some(verify(c, Some(floor.of_marker(pts, at, opts)?))))
            .collect();
        for rr in again {
            found.take(rr);
        }
    }
    if found.fits.is_empty() && opts.ransac_fallback {
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
        let det = detect(pts, opts, &mut rng);
        if let Some(best) = det.best {
            let support = best.support as f64 / det.sample_len as f64;
            if best.support >= 10 && support >= opts.min_support_fraction {
                for h in std::iter::once(best).chain(det.second) {
                    found.take(refine(pts, h.center, opts, noise_floor, None, false));
                }
            }
        }
    }
    found.verdict(opts, pts.len(), points.len())
}

/// Known-radius geometric fit of the centre from a starting point, on the given points only
/// (no detection, no cuts): the reference estimator used by the accuracy tests.
pub fn fit_center_known_radius(
    pts: &[Point3<f64>],
    radius: f64,
    start: Point3<f64>,
) -> Point3<f64> {
    lm_known_radius(pts, radius, start, None)
}
