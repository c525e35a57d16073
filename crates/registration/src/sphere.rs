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
//!    it reads near the voxel's own spread, which it cannot exceed); a sphere that explains the points better than a plane (plane RMS ≥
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
//!    radius gets its own σ from the 4-parameter fit, and a free radius beyond
//!    max(`free_radius_sigmas` σ, `free_radius_floor` · r, 5σ̂²/r) from the stated one is flagged
//!    (`SphereFit::radius_mismatch`).
//!
//! Optional hints (`crop`, `range`, `min_support`) restrict the search for hard scenes.
//! Deterministic given the input and `seed` (ChaCha8; only the fallback samples).

use std::borrow::Cow;
use std::collections::HashMap;

use nalgebra::{Matrix3, Matrix4, Point3, Vector3, Vector4};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::sphere_vote::{vote_candidates, VoteSettings};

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
}

impl SphereOptions {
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
        }
    }
}

/// Fitted sphere marker.
#[derive(Clone, Debug)]
pub struct SphereFit {
    pub center: Point3<f64>,
    /// The radius the centre was fitted with (the known radius).
    pub radius: f64,
    /// Radius of a free-radius fit on the same inliers.
    pub free_radius: Option<f64>,
    /// σ of the free radius (from the 4-parameter fit's covariance).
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
    pub inliers: usize,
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
    InvalidRadius(f64),
    #[error("too few points ({0})")]
    TooFewPoints(usize),
    #[error(
        "no sphere of radius {radius:.2} mm found (best support {:.0}% of {points} points)",
        support * 100.0
    )]
    NotFound {
        radius: f64,
        support: f64,
        points: usize,
    },
    #[error(
        "{count} spheres of radius {radius:.2} mm found, equally good: at {}",
        fmt_centers(centers)
    )]
    Multiple {
        count: usize,
        radius: f64,
        centers: Vec<Point3<f64>>,
        /// the fits of the tied spheres, in the order of `centers`
        fits: Vec<SphereFit>,
    },
    #[error("sphere of radius {radius:.2} mm found but rejected: {reason}")]
    Rejected { radius: f64, reason: String },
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

/// Why a candidate was not accepted.
struct CandidateError {
    error: SphereError,
    /// points the candidate's sphere had (0 when it failed before counting)
    support: usize,
    /// true when it failed a geometric check (cap, plane, radius), not for lack of points
    geometric: bool,
}

/// Finds the sphere marker of radius `opts.radius` in a scan and fits its centre.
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
    let settings = VoteSettings {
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
    };
    let votes = vote_candidates(pts, &settings);
    let (candidates, noise_floor) = (&votes.candidates, votes.noise_floor);
    // a first check of a candidate on the thinned cloud (cheap: one point per voxel); only
    // those that pass are verified on every point, from the centre found there
    let mut coarse = opts.clone();
    coarse.min_inliers = 8;
    coarse.min_support = None;
    coarse.free_radius = true;
    // (voxel centroids of a noisy cap lie on a smaller sphere: averaging across the noise
    // pulls them inwards, by up to ~25% of the radius when the noise is as large as the
    // voxel; the full check holds the stated bound)
    coarse.max_free_radius_deviation = opts.max_free_radius_deviation.map(|d| 2.0 * d);
    // a voxel's points span at most the voxel, so its spread reads at most ~0.29 voxel whatever
    // the noise: a floor near that is only a lower bound (noise as large as the voxel), and
    // there is no floor to hold a sphere's noise against
    let noise_floor = match noise_floor {
        Some(f) if f >= FLOOR_SATURATION * settings.voxel => None,
        Some(f) => Some(f),
        None => knn_noise_floor(pts, &opts.scanner_origin),
    };
    let verify = |c: Point3<f64>| -> Result<SphereFit, CandidateError> {
        let first = refine(&votes.thinned, c, &coarse, noise_floor, None, true)?;
        let band = opts.outlier_sigma.max(1.0) * first.noise;
        refine(pts, first.center, opts, noise_floor, Some(band), false)
    };
    let mut accepted: Vec<SphereFit> = Vec::new();
    let mut best_err: Option<CandidateError> = None;
    let keep_err = |e: CandidateError, best: &mut Option<CandidateError>| {
        let better = match best {
            None => true,
            Some(b) => (e.geometric, e.support) > (b.geometric, b.support),
        };
        if better {
            *best = Some(e);
        }
    };
    let push = |fit: SphereFit, accepted: &mut Vec<SphereFit>| {
        if let Some(a) = accepted
            .iter_mut()
            .find(|a| (a.center - fit.center).norm() < 0.5 * r)
        {
            if fit.inliers > a.inliers {
                *a = fit;
            }
        } else {
            accepted.push(fit);
        }
    };
    // the strongest peak first; the others (in parallel) only if they could rival it: a
    // sphere as well seen as an accepted one has comparable votes
    let first_peaks = candidates.len().min(opts.max_candidates.max(1));
    let (candidates, reserve) = candidates.split_at(first_peaks);
    if let Some((first, rest)) = candidates.split_first() {
        let r0 = verify(first.center);
        let cutoff = if r0.is_ok() { first.votes / 4 } else { 0 };
        let others: Vec<_> = rest
            .par_iter()
            .filter(|c| c.votes >= cutoff)
            .map(|c| verify(c.center))
            .collect();
        for rr in std::iter::once(r0).chain(others) {
            match rr {
                Ok(fit) => push(fit, &mut accepted),
                Err(e) => keep_err(e, &mut best_err),
            }
        }
    }
    if accepted.is_empty() && !reserve.is_empty() {
        let more: Vec<_> = reserve.par_iter().map(|c| verify(c.center)).collect();
        for rr in more {
            match rr {
                Ok(fit) => push(fit, &mut accepted),
                Err(e) => keep_err(e, &mut best_err),
            }
        }
    }
    if accepted.is_empty() && opts.ransac_fallback {
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
        let det = detect(pts, opts, &mut rng);
        if let Some(best) = det.best {
            let support = best.support as f64 / det.sample_len as f64;
            if best.support >= 10 && support >= opts.min_support_fraction {
                for h in std::iter::once(best).chain(det.second) {
                    match refine(pts, h.center, opts, noise_floor, None, false) {
                        Ok(fit) => push(fit, &mut accepted),
                        Err(e) => keep_err(e, &mut best_err),
                    }
                }
            }
        }
    }
    if accepted.is_empty() {
        return Err(match best_err {
            Some(CandidateError {
                error,
                geometric: true,
                ..
            }) => error,
            other => SphereError::NotFound {
                radius: r,
                support: other.map_or(0.0, |e| e.support as f64 / pts.len().max(1) as f64),
                points: points.len(),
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
                f.points_total = points.len();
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
        f.points_total = points.len();
    }
    fit.other_spheres = accepted.iter().map(|f| f.center).collect();
    fit.alternatives = accepted;
    fit.points_total = points.len();
    Ok(fit)
}

// ---------------------------------------------------------------------------------------------
// detection

#[derive(Clone, Copy, Debug)]
struct Hypothesis {
    center: Point3<f64>,
    support: usize,
}

struct Detection {
    best: Option<Hypothesis>,
    second: Option<Hypothesis>,
    sample_len: usize,
}

/// Hash grid over a point set, cells of side `h`, indices sorted by cell.
struct Grid {
    h: f64,
    order: Vec<u32>,
    cells: HashMap<[i32; 3], (u32, u32)>,
}

impl Grid {
    fn key(h: f64, p: &Point3<f64>) -> [i32; 3] {
        [
            (p.x / h).floor() as i32,
            (p.y / h).floor() as i32,
            (p.z / h).floor() as i32,
        ]
    }

    fn new(pts: &[Point3<f64>], h: f64) -> Grid {
        let mut keyed: Vec<([i32; 3], u32)> = pts
            .iter()
            .enumerate()
            .map(|(i, p)| (Self::key(h, p), i as u32))
            .collect();
        keyed.sort_unstable();
        let mut cells = HashMap::with_capacity(keyed.len() / 4 + 1);
        let mut start = 0usize;
        while start < keyed.len() {
            let k = keyed[start].0;
            let mut end = start + 1;
            while end < keyed.len() && keyed[end].0 == k {
                end += 1;
            }
            cells.insert(k, (start as u32, end as u32));
            start = end;
        }
        Grid {
            h,
            order: keyed.into_iter().map(|(_, i)| i).collect(),
            cells,
        }
    }

    /// Calls `f` with the index of every point in the 27 cells around `p`.
    #[inline]
    fn around(&self, p: &Point3<f64>, mut f: impl FnMut(usize)) {
        let k = Self::key(self.h, p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let kk = [
                        k[0].saturating_add(dx),
                        k[1].saturating_add(dy),
                        k[2].saturating_add(dz),
                    ];
                    if let Some(&(s, e)) = self.cells.get(&kk) {
                        for &i in &self.order[s as usize..e as usize] {
                            f(i as usize);
                        }
                    }
                }
            }
        }
    }
}

/// Centre of the circle through three points and its plane normal, or None if degenerate.
fn circumcircle(
    a: &Point3<f64>,
    b: &Point3<f64>,
    c: &Point3<f64>,
) -> Option<(Point3<f64>, f64, Vector3<f64>)> {
    let u = b - a;
    let v = c - a;
    let w = u.cross(&v);
    let w2 = w.norm_squared();
    if w2 <= 1e-12 * u.norm_squared() * v.norm_squared() || w2 == 0.0 {
        return None;
    }
    let q = a + (v.cross(&w) * u.norm_squared() + w.cross(&u) * v.norm_squared()) / (2.0 * w2);
    let rho = (q - a).norm();
    Some((q, rho, w / w2.sqrt()))
}

fn detect(points: &[Point3<f64>], opts: &SphereOptions, rng: &mut ChaCha8Rng) -> Detection {
    let r = opts.radius;
    let tau = opts.ransac_threshold.max(1e-9);
    let o = opts.scanner_origin;
    let finite = |p: &Point3<f64>| p.coords.iter().all(|v| v.is_finite());
    let sample: Vec<Point3<f64>> = if points.len() > opts.detect_sample.max(16) {
        rand::seq::index::sample(rng, points.len(), opts.detect_sample.max(16))
            .into_iter()
            .map(|i| points[i])
            .filter(finite)
            .collect()
    } else {
        points.iter().copied().filter(finite).collect()
    };
    let m = sample.len();
    let mut det = Detection {
        best: None,
        second: None,
        sample_len: m.max(1),
    };
    if m < 3 {
        return det;
    }
    let grid = Grid::new(&sample, 2.0 * r);
    let (lo2, hi2) = ((r - tau).max(0.0).powi(2), (r + tau).powi(2));
    let min_sep2 = (0.1 * r).powi(2);
    let max_sep2 = (2.0 * r).powi(2);
    let mut neigh: Vec<usize> = Vec::new();

    let score = |c: &Point3<f64>| -> usize {
        let axis = o - c;
        let mut n = 0usize;
        grid.around(c, |i| {
            let d = sample[i] - c;
            let d2 = d.norm_squared();
            if d2 >= lo2 && d2 <= hi2 && d.dot(&axis) > 0.0 {
                n += 1;
            }
        });
        n
    };

    for _ in 0..opts.ransac_iterations {
        let i = rng.random_range(0..m);
        let a = sample[i];
        neigh.clear();
        grid.around(&a, |j| {
            let d2 = (sample[j] - a).norm_squared();
            if d2 >= min_sep2 && d2 <= max_sep2 {
                neigh.push(j);
            }
        });
        if neigh.len() < 2 {
            continue;
        }
        let j = neigh[rng.random_range(0..neigh.len())];
        let k = neigh[rng.random_range(0..neigh.len())];
        if j == k {
            continue;
        }
        let Some((q, rho, normal)) = circumcircle(&a, &sample[j], &sample[k]) else {
            continue;
        };
        if rho > r + tau {
            continue;
        }
        let h = (r * r - rho * rho).max(0.0).sqrt();
        // the scanner sees the near cap: the centre is on the far side of the circle's plane
        let away = if normal.dot(&(q - o)) >= 0.0 {
            normal
        } else {
            -normal
        };
        let c = q + away * h;
        let s = score(&c);
        let hyp = Hypothesis {
            center: c,
            support: s,
        };
        match det.best {
            None => det.best = Some(hyp),
            Some(b) if s > b.support => {
                if (b.center - c).norm() > r {
                    det.second = Some(b);
                } else if det.second.is_some_and(|s2| (s2.center - c).norm() <= r) {
                    det.second = None;
                }
                det.best = Some(hyp);
            }
            Some(b) => {
                if (b.center - c).norm() > r && det.second.is_none_or(|s2| s > s2.support) {
                    det.second = Some(hyp);
                }
            }
        }
    }
    det
}

// ---------------------------------------------------------------------------------------------
// refinement

/// LM stops when a step is below this (mm) …
const STEP_TOL: f64 = 1e-9;
/// … or the cost decreased by less than this fraction.
const COST_RTOL: f64 = 1e-12;

/// Smallest cos θ (θ ≈ 87°) a ray residual is taken at; a point whose ray grazes or misses a
/// trial sphere counts its geometric distance to it.
const RAY_COS_FLOOR: f64 = 0.05;

/// The residuals a fit minimises.
#[derive(Clone, Copy)]
enum Residuals<'a> {
    /// `|p − c| − r`
    Geometric,
    /// Along each point's ray from the scanner origin ([`sight_residual`]), with the rays'
    /// unit directions (one per point, [`unit_rays`]).
    AlongRays(&'a Point3<f64>, &'a [Vector3<f64>]),
}

/// Unit direction of each point's ray from `o` (zero for a point at `o`).
fn unit_rays(pts: &[Point3<f64>], o: &Point3<f64>) -> Vec<Vector3<f64>> {
    pts.iter()
        .map(|p| (p - o).try_normalize(0.0).unwrap_or_else(Vector3::zeros))
        .collect()
}

/// A least-squares solution: centre, radius, and the cost and JᵀJ there.
struct Solution {
    center: Point3<f64>,
    radius: f64,
    cost: f64,
    jtj: Matrix4<f64>,
}

/// `|p − c| − r` and its gradient in (c, r); None at the centre itself.
fn geometric_residual(p: &Point3<f64>, c: &Point3<f64>, r: f64) -> Option<(f64, Vector4<f64>)> {
    let d = p - c;
    let n = d.norm();
    (n > 0.0).then(|| {
        let u = d / n;
        (n - r, Vector4::new(-u.x, -u.y, -u.z, -1.0))
    })
}

/// Cost, JᵀJ and Jᵀr of the residuals at (c, r), in one pass. With `origin` None the geometric
/// residuals `|p − c| − r`; with the scanner origin, the residuals along each point's line of
/// sight ([`sight_residual`]: the scanner's noise itself, so their least squares are its
/// maximum likelihood, without the σ²/r bias of the geometric residuals near the rim). The
/// parameters are (c, r); with the radius known (`free` false) only the top-left 3×3 block and
/// the first three entries are used.
fn normal_equations(
    pts: &[Point3<f64>],
    c: &Point3<f64>,
    r: f64,
    free: bool,
    residuals: Residuals,
) -> (f64, Matrix4<f64>, Vector4<f64>) {
    let mut jtj = Matrix4::zeros();
    let mut jtr = Vector4::zeros();
    let mut f = 0.0;
    for (i, p) in pts.iter().enumerate() {
        // residual and its gradient in (c, r)
        let (res, g) = match residuals {
            Residuals::Geometric => match geometric_residual(p, c, r) {
                Some(rg) => rg,
                None => continue,
            },
            Residuals::AlongRays(o, rays) => {
                // t_hit = u·(c − o) − √(r² − b²); ∂/∂c = u + w / (r cos θ), ∂/∂r = −1 / cos θ
                // with w = (c − o) − (u·(c − o)) u, the ray's closest approach to c
                let u = rays[i];
                let s = (p - o).dot(&u);
                let oc = c - o;
                let t_mid = u.dot(&oc);
                let w = oc - u * t_mid;
                let cos2 = 1.0 - w.norm_squared() / (r * r);
                if cos2 < RAY_COS_FLOOR * RAY_COS_FLOOR {
                    // the ray grazes or misses this trial sphere: the point's distance to it
                    // (so that a sphere cannot escape its points by letting their rays miss)
                    match geometric_residual(p, c, r) {
                        Some(rg) => rg,
                        None => continue,
                    }
                } else {
                    let cos = cos2.sqrt();
                    let gc = u + w / (r * cos);
                    (
                        t_mid - r * cos - s,
                        Vector4::new(gc.x, gc.y, gc.z, -1.0 / cos),
                    )
                }
            }
        };
        let g = if free {
            g
        } else {
            Vector4::new(g.x, g.y, g.z, 0.0)
        };
        jtj += g * g.transpose();
        jtr += g * res;
        f += res * res;
    }
    (f, jtj, jtr)
}

/// Levenberg–Marquardt on the residuals of [`normal_equations`]; `free`: the radius is
/// estimated too.
fn lm(
    pts: &[Point3<f64>],
    c0: Point3<f64>,
    r0: f64,
    free: bool,
    origin: Option<&Point3<f64>>,
) -> Solution {
    let rays = origin.map(|o| unit_rays(pts, o));
    let residuals = match (origin, &rays) {
        (Some(o), Some(u)) => Residuals::AlongRays(o, u),
        _ => Residuals::Geometric,
    };
    let (mut c, mut r) = (c0, r0);
    let (mut f, mut jtj, mut jtr) = normal_equations(pts, &c, r, free, residuals);
    let mut lambda = 1e-4;
    for _ in 0..50 {
        let mut accepted = false;
        let mut done = false;
        for _ in 0..12 {
            let step = if free {
                let mut a = jtj;
                for k in 0..4 {
                    a[(k, k)] *= 1.0 + lambda;
                }
                a.lu().solve(&(-jtr))
            } else {
                let mut a: Matrix3<f64> = jtj.fixed_view::<3, 3>(0, 0).into_owned();
                for k in 0..3 {
                    a[(k, k)] *= 1.0 + lambda;
                }
                a.lu()
                    .solve(&(-jtr.xyz()))
                    .map(|s| Vector4::new(s.x, s.y, s.z, 0.0))
            };
            let Some(step) = step else { break };
            // (a step this small is rounding: at the minimum, evaluating it only rejects it
            // again and again with a growing damping)
            if step.norm() <= STEP_TOL {
                done = true;
                break;
            }
            let cn = c + step.xyz();
            let rn = r + step.w;
            let (fnew, jn, gn) = normal_equations(pts, &cn, rn, free, residuals);
            if fnew <= f {
                done = step.norm() <= STEP_TOL || f - fnew <= COST_RTOL * f;
                (c, r, f, jtj, jtr) = (cn, rn, fnew, jn, gn);
                lambda = (lambda * 0.1).max(1e-12);
                accepted = true;
                break;
            }
            lambda *= 10.0;
        }
        if !accepted || done {
            break;
        }
    }
    Solution {
        center: c,
        radius: r,
        cost: f,
        jtj,
    }
}

/// LM with r known; returns the centre.
fn lm_known_radius(
    pts: &[Point3<f64>],
    r: f64,
    c0: Point3<f64>,
    origin: Option<&Point3<f64>>,
) -> Point3<f64> {
    lm(pts, c0, r, false, origin).center
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    *m
}

/// What the points of a fit are: the scan's own points (their noise along their rays) or
/// voxel centroids of them (the coarse check).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Points {
    Raw,
    Centroids,
}

/// Where the points were seen from, and what they are: how [`sight_residual`] measures them.
#[derive(Clone, Copy, Debug)]
struct Sight<'a> {
    origin: &'a Point3<f64>,
    kind: Points,
}

/// Residual of `p` along the line of sight: how far `p` lies in front of the sphere (c, r) along
/// its own ray from the scanner, `t_hit − |p − o|`, positive outside. Scanner noise moves a
/// point along its ray, so the ray and its incidence angle θ on the sphere
/// (`cos θ = √(1 − b²/r²)`, b the ray's distance from c) do not depend on the noise: a cut on θ
/// keeps or drops a point whatever its noise (a cut on the angle of the noisy point itself keeps
/// those pushed towards the scanner near the rim, and pulls the centre towards it). None when
/// the ray misses the sphere or θ is beyond the cut (`cos θ < cos_max`).
///
/// Voxel centroids ([`Points::Centroids`]) average their points' noise away and keep no
/// direction: for them the geometric residual over the cosine of the incidence at the point
/// itself, `(|p − c| − r) / cos θ`.
#[inline]
fn sight_residual(
    p: &Point3<f64>,
    c: &Point3<f64>,
    r: f64,
    o: &Point3<f64>,
    cos_max: f64,
    kind: Points,
) -> Option<f64> {
    if kind == Points::Centroids {
        let d = p - c;
        let n = d.norm();
        let sight = o - p;
        let s = sight.norm();
        if n == 0.0 || s == 0.0 {
            return None;
        }
        let cos = d.dot(&sight) / (n * s);
        if cos < cos_max || cos <= 0.0 {
            return None;
        }
        return Some((n - r) / cos);
    }
    let ray = p - o;
    let s = ray.norm();
    if s == 0.0 || r <= 0.0 {
        return None;
    }
    let u = ray / s;
    let oc = c - o;
    let t_mid = u.dot(&oc);
    let b2 = (oc.norm_squared() - t_mid * t_mid).max(0.0);
    let cos2 = 1.0 - b2 / (r * r);
    if cos2 <= 0.0 {
        return None;
    }
    let cos = cos2.sqrt();
    if cos < cos_max {
        return None;
    }
    // the near intersection of the ray with the sphere
    Some(t_mid - r * cos - s)
}

/// Points whose line-of-sight residual is within `band` of the sphere (c, r) and whose
/// incidence angle is within the cone.
fn select(
    near: &[Point3<f64>],
    c: &Point3<f64>,
    r: f64,
    band: f64,
    sight: Sight,
    cos_max: f64,
    out: &mut Vec<Point3<f64>>,
) {
    out.clear();
    for p in near {
        if sight_residual(p, c, r, sight.origin, cos_max, sight.kind)
            .is_some_and(|e| e.abs() <= band)
        {
            out.push(*p);
        }
    }
}

/// Line-of-sight residuals of the points passing the incidence cut and within `band`.
fn visible_residuals(
    pts: &[Point3<f64>],
    c: &Point3<f64>,
    r: f64,
    band: f64,
    sight: Sight,
    cos_max: f64,
    out: &mut Vec<f64>,
) {
    out.clear();
    for p in pts {
        if let Some(e) = sight_residual(p, c, r, sight.origin, cos_max, sight.kind) {
            if e.abs() <= band {
                out.push(e);
            }
        }
    }
}

/// Robust location and scale of residuals: (median, 1.4826 · median |res − median|).
fn robust_spread(res: &mut [f64]) -> (f64, f64) {
    if res.is_empty() {
        return (0.0, 0.0);
    }
    let med = median(res);
    for v in res.iter_mut() {
        *v = (*v - med).abs();
    }
    (med, 1.4826 * median(res))
}

/// A voxel noise floor at or above this share of the voxel is saturated (a uniform spread
/// across the voxel reads 1/√12 ≈ 0.29 of it).
const FLOOR_SATURATION: f64 = 0.2;

/// Largest ratio of a sphere's residual RMS to the scan's surface noise floor.
const MAX_NOISE_RATIO: f64 = 3.0;

/// Two unit vectors completing the unit `a` to an orthonormal basis.
fn across(a: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if a.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = a.cross(&helper).normalize();
    (u, a.cross(&u))
}

/// Smallest ratio of the two spreads of the inliers' directions across the line of sight.
const MIN_CAP_ROUNDNESS: f64 = 0.15;

/// Vote peaks kept per verified one (see `max_candidates`): the reserve checked when none of the
/// strongest is a sphere.
const RESERVE_FACTOR: usize = 4;

/// Inliers the sphere-versus-cylinder comparison uses at most: the RMS of n residuals has a
/// relative standard error of about 1/√(2n), 2% here, well inside the test's 10% margin, and
/// the fit's cost stays independent of the support.
const CYLINDER_POINTS: usize = 1000;

/// Sum of squared distances of `pts` from the cylinder (axis through `q` along unit `a`, radius
/// `rho`).
fn cylinder_ss(pts: &[Point3<f64>], q: &Point3<f64>, a: &Vector3<f64>, rho: f64) -> f64 {
    pts.iter()
        .map(|p| {
            let d = p - q;
            ((d - a * a.dot(&d)).norm() - rho).powi(2)
        })
        .sum()
}

/// The best cylinder's sum of squared residuals on `pts`, from an axis through `c` along `a0`
/// with radius `r0`: Levenberg–Marquardt on the 5 parameters (two tilts of the axis, two shifts
/// across it, the radius) with central-difference derivatives. A cylinder patch (a link, a
/// cable) fitted by a sphere of about its radius is told apart by this: the sphere must explain
/// the points better than a cylinder does, as it must better than a plane.
fn best_cylinder_ss(pts: &[Point3<f64>], c: &Point3<f64>, a0: &Vector3<f64>, r0: f64) -> f64 {
    let (mut q, mut a, mut rho) = (*c, a0.normalize(), r0);
    let mut cost = cylinder_ss(pts, &q, &a, rho);
    let mut lambda = 1e-3;
    // x = (tilt along b1, b2; shift along b1, b2; radius change)
    let apply = |q: &Point3<f64>, a: &Vector3<f64>, rho: f64, x: &nalgebra::Vector5<f64>| {
        let (b1, b2) = across(a);
        let a2 = (a + b1 * x[0] + b2 * x[1]).normalize();
        (q + b1 * x[2] + b2 * x[3], a2, rho + x[4])
    };
    for _ in 0..20 {
        // r = |d⊥| − ρ, d = p − q, d⊥ = d − a(a·d), n = d⊥/|d⊥|: ∂r/∂(shift b) = −n·b,
        // ∂r/∂(tilt b) = −(a·d)(n·b), ∂r/∂ρ = −1
        let (b1, b2) = across(&a);
        let mut jtj = nalgebra::Matrix5::<f64>::zeros();
        let mut g = nalgebra::Vector5::<f64>::zeros();
        for p in pts {
            let d = p - q;
            let ad = a.dot(&d);
            let perp = d - a * ad;
            let len = perp.norm();
            if len == 0.0 {
                continue;
            }
            let nn = perp / len;
            let (n1, n2) = (nn.dot(&b1), nn.dot(&b2));
            let row = nalgebra::Vector5::new(-ad * n1, -ad * n2, -n1, -n2, -1.0);
            let res = len - rho;
            jtj += row * row.transpose();
            g += row * res;
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut m = jtj;
            for k in 0..5 {
                m[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
            }
            let Some(step) = m.lu().solve(&(-g)) else {
                lambda *= 10.0;
                continue;
            };
            let (q2, a2, r2) = apply(&q, &a, rho, &step);
            let c2 = cylinder_ss(pts, &q2, &a2, r2);
            if c2 < cost {
                let done = cost - c2 <= COST_RTOL * cost;
                (q, a, rho, cost) = (q2, a2, r2, c2);
                lambda = (lambda * 0.3).max(1e-12);
                improved = !done;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    cost
}

/// The scan's line-of-sight surface noise from k-nearest-neighbour planes, for clouds too
/// sparse for the voxel estimate (at most 200 000 points; ~2000 sampled): median over the
/// sampled points on a surface (not a line) seen at ≤ ~72° incidence of the plane-fit spread of
/// their 12 nearest neighbours / cos incidence. None with fewer than 30 such points.
fn knn_noise_floor(points: &[Point3<f64>], o: &Point3<f64>) -> Option<f64> {
    if points.len() < 100 || points.len() > 200_000 {
        return None;
    }
    let finite: Vec<Point3<f64>> = points
        .iter()
        .filter(|p| p.coords.iter().all(|v| v.is_finite()))
        .copied()
        .collect();
    let tree = crate::kdtree::KdTree::new(&finite);
    let step = finite.len().div_ceil(2000).max(1);
    let mut idx = Vec::with_capacity(12);
    let mut spreads = Vec::new();
    for p in finite.iter().step_by(step) {
        tree.knn_indices_into(p, 12, &mut idx);
        if idx.len() < 8 {
            continue;
        }
        let mean = idx
            .iter()
            .fold(Vector3::zeros(), |a, &i| a + finite[i].coords)
            / idx.len() as f64;
        let mut c = Matrix3::zeros();
        for &i in &idx {
            let d = finite[i].coords - mean;
            c += d * d.transpose();
        }
        c /= idx.len() as f64;
        let n = crate::normals::smallest_eigenvector(&c);
        if n == Vector3::zeros() {
            continue;
        }
        let eig = c.symmetric_eigenvalues();
        let mut e = [eig[0], eig[1], eig[2]];
        e.sort_by(|a, b| a.total_cmp(b));
        if e[2] <= 0.0 || e[1] / e[2] < 0.1 {
            continue;
        }
        let sight = o - Point3::from(mean);
        let cos = n.dot(&sight).abs() / sight.norm().max(1e-300);
        if cos >= 0.3 {
            spreads.push(e[0].max(0.0).sqrt() / cos);
        }
    }
    if spreads.len() < 30 {
        return None;
    }
    Some(median(&mut spreads))
}

/// Below this [`whiteness`] the residuals are mostly a smooth misfit, not noise.
const MIN_WHITENESS: f64 = 0.12;

/// `mean((res_i − res_nn(i))²) / (2 var(res))` over (at most ~3000 of) the points, with
/// `nn(i)` the nearest other point on the sphere (radial projections): ≈ 1 for independent noise, ≪ 1 when the residuals are a
/// smooth function of the position (the model does not describe the surface).
fn whiteness(pts: &[Point3<f64>], c: &Point3<f64>, r: f64) -> f64 {
    let step = pts.len().div_ceil(3000).max(1);
    let sub: Vec<Point3<f64>> = pts.iter().step_by(step).copied().collect();
    if sub.len() < 8 {
        return 1.0;
    }
    let res: Vec<f64> = sub.iter().map(|p| (p - c).norm() - r).collect();
    // neighbours on the sphere (the points projected radially onto it): with noise larger than
    // the point spacing, the nearest neighbour in space is one of similar depth
    let sub: Vec<Point3<f64>> = sub
        .iter()
        .map(|p| c + (p - c).try_normalize(0.0).unwrap_or_else(Vector3::z) * r)
        .collect();
    let mean = res.iter().sum::<f64>() / res.len() as f64;
    let var = res.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / res.len() as f64;
    if var <= 0.0 {
        return 1.0;
    }
    let tree = crate::kdtree::KdTree::new(&sub);
    let mut d2 = 0.0;
    let mut m = 0usize;
    for (i, p) in sub.iter().enumerate() {
        if let Some(nb) = tree.knn(p, 2).into_iter().find(|nb| nb.index != i) {
            d2 += (res[i] - res[nb.index]).powi(2);
            m += 1;
        }
    }
    if m == 0 {
        return 1.0;
    }
    d2 / m as f64 / (2.0 * var)
}

/// Verifies and refines a candidate centre `c0` on `points`. `start_band`: the first inlier
/// band (line-of-sight mm) when known, else from the spread at `c0`. `coarse`: a first check on
/// the thinned cloud (voxel centroids are smoothed: no whiteness test, a 4× looser noise-floor
/// test).
fn refine(
    points: &[Point3<f64>],
    c0: Point3<f64>,
    opts: &SphereOptions,
    noise_floor: Option<f64>,
    start_band: Option<f64>,
    coarse: bool,
) -> Result<SphereFit, CandidateError> {
    let r = opts.radius;
    let o = opts.scanner_origin;
    // the fits minimise the residuals along the line of sight, where the scanner's noise is;
    // voxel centroids (the coarse check) average their points, so their error has no
    // direction: geometric residuals there
    let kind = if coarse {
        Points::Centroids
    } else {
        Points::Raw
    };
    let fit_origin = (kind == Points::Raw).then_some(&o);
    let sight = Sight { origin: &o, kind };
    let k = opts.outlier_sigma.max(1.0);
    let cos_max = opts.max_incidence_deg.clamp(0.0, 90.0).to_radians().cos();
    // grazing cut: r·cos θ ≥ 3σ̂, and θ ≤ max_incidence
    let cos_cut = |sigma: f64| cos_max.max((3.0 * sigma / r).min(0.95));
    let min_inl = opts.min_inliers.max(opts.min_support.unwrap_or(0)).max(4);
    let few = |n: usize| CandidateError {
        error: SphereError::Rejected {
            radius: r,
            reason: format!("only {n} points on the sphere"),
        },
        support: n,
        geometric: false,
    };
    let reject = |reason: String, n: usize| CandidateError {
        error: SphereError::Rejected { radius: r, reason },
        support: n,
        geometric: true,
    };

    // every point within reach of the candidate's sphere (one pass over the cloud)
    let reach = 0.25 * r;
    let gather = |c: &Point3<f64>, reach: f64| -> Vec<Point3<f64>> {
        let (lo2, hi2) = ((r - reach).max(0.0).powi(2), (r + reach).powi(2));
        points
            .iter()
            .filter(|p| {
                let d2 = (*p - c).norm_squared();
                d2 >= lo2 && d2 <= hi2
            })
            .copied()
            .collect()
    };
    let mut near = gather(&c0, reach);
    // the rounds that settle the centre and the band run on at most ~6000 of these points;
    // the final fit uses all of them
    let step = near.len().div_ceil(6000).max(1);
    let near_sub: Vec<Point3<f64>> = near.iter().step_by(step).copied().collect();

    // initial band from the spread of the residuals at the candidate
    let mut res: Vec<f64> = Vec::with_capacity(near_sub.len());
    visible_residuals(&near_sub, &c0, r, reach, sight, cos_max, &mut res);
    if res.len() * step < min_inl {
        return Err(few(res.len() * step));
    }
    let (m0, s0) = robust_spread(&mut res);
    let (mut sigma, mut band) = match start_band {
        Some(b) if b.is_finite() && b > 0.0 => ((b / k).max(1e-9), b.clamp(1e-6, reach)),
        _ => (s0.max(1e-9), (m0.abs() + 3.5 * s0).clamp(1e-6, reach)),
    };

    let mut c = c0;
    let mut inl: Vec<Point3<f64>> = Vec::with_capacity(near.len());
    let mut last_len: Option<usize> = None;
    for _round in 0..12 {
        select(&near_sub, &c, r, band, sight, cos_cut(sigma), &mut inl);
        if inl.len() * step < min_inl {
            return Err(few(inl.len() * step));
        }
        c = lm_known_radius(&inl, r, c, fit_origin);
        res.clear();
        res.extend(
            inl.iter()
                .filter_map(|p| sight_residual(p, &c, r, &o, 0.0, kind)),
        );
        let (m, s) = robust_spread(&mut res);
        sigma = s.max(1e-9);
        // the band follows the noise: at most 3× narrower or 2× wider a round
        let new_band = (m.abs() + k * s).clamp((band / 3.0).max(1e-6), (2.0 * band).min(reach));
        let stable = last_len.is_some_and(|l| l.abs_diff(inl.len()) <= inl.len() / 500)
            && (new_band - band).abs() <= 0.03 * band;
        last_len = Some(inl.len());
        band = new_band;
        if stable {
            break;
        }
    }
    // the noise, measured at the settled centre on twice the band (≈ 6σ̂: the tails of the
    // noise are in, most clutter is not), then the final inliers at outlier_sigma of it. A
    // point within E of the sphere along its ray is within E of it radially, so the shell
    // must reach that far: where the noise is a large part of the radius (σ > r/24) the
    // points are gathered again (a shell narrower than the band would keep more of the
    // points pushed inwards than outwards at the sides of the cap, and bias the fit; voxel
    // centroids carry no such noise)
    if kind == Points::Raw && 2.0 * band > reach {
        near = gather(&c, (2.0 * band).min(r));
    }
    visible_residuals(&near, &c, r, 2.0 * band, sight, cos_cut(sigma), &mut res);
    let (m, noise) = robust_spread(&mut res);
    let band = (m.abs() + k * noise).max(1e-6);
    select(&near, &c, r, band, sight, cos_cut(noise), &mut inl);
    if inl.len() < min_inl {
        return Err(few(inl.len()));
    }
    let fit = lm(&inl, c, r, false, fit_origin);
    c = fit.center;

    // statistics on the final inliers
    let n = inl.len();
    let mut ss = 0.0;
    let axis = (o - c).try_normalize(0.0).unwrap_or_else(Vector3::z);
    let mut cosines: Vec<f64> = Vec::with_capacity(n);
    let mut mean = Vector3::zeros();
    for p in &inl {
        let d = p - c;
        let dn = d.norm();
        ss += (dn - r).powi(2);
        cosines.push(d.dot(&axis) / dn);
        mean += p.coords;
    }
    mean /= n as f64;
    let rms = (ss / n as f64).sqrt();
    // the centre's covariance from the residuals the fit minimised (along the rays for the
    // scan's points)
    let covariance = fit
        .jtj
        .fixed_view::<3, 3>(0, 0)
        .into_owned()
        .try_inverse()
        .map(|m| m * (fit.cost / (n as f64 - 3.0).max(1.0)))
        .ok_or_else(|| reject("degenerate point set".into(), n))?;
    // 99th percentile of the angle = 1st percentile of its cosine
    let kk = ((n - 1) as f64 * 0.01).round() as usize;
    let (_, cos_k, _) = cosines.select_nth_unstable_by(kk, |a, b| a.total_cmp(b));
    let cap = cos_k.clamp(-1.0, 1.0).acos().to_degrees();
    if cap < opts.min_cap_half_angle_deg {
        return Err(reject(format!("cap half-angle {cap:.1}° too small"), n));
    }
    // the points must cover a cap, not a strip (a stem or an edge seen from a wrong centre):
    // the spread of their directions across the line of sight is not too elongated
    let (e1, e2) = across(&axis);
    let (mut sx, mut sy, mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for p in &inl {
        let u = (p - c).normalize();
        let (x, y) = (u.dot(&e1), u.dot(&e2));
        sx += x;
        sy += y;
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
    }
    let nf = n as f64;
    let (mx, my) = (sx / nf, sy / nf);
    let (a11, a12, a22) = (sxx / nf - mx * mx, sxy / nf - mx * my, syy / nf - my * my);
    let half_tr = 0.5 * (a11 + a22);
    let disc = (0.25 * (a11 - a22).powi(2) + a12 * a12).sqrt();
    let elongation = if half_tr + disc > 0.0 {
        (half_tr - disc) / (half_tr + disc)
    } else {
        0.0
    };
    if elongation < MIN_CAP_ROUNDNESS {
        return Err(reject(
            format!("the points cover a strip, not a cap (roundness {elongation:.2})"),
            n,
        ));
    }
    // a sphere must explain the points better than a plane: the curvature above the noise
    let mut cov = Matrix3::zeros();
    for p in &inl {
        let d = p.coords - mean;
        cov += d * d.transpose();
    }
    cov /= n as f64;
    let nrm = crate::normals::smallest_eigenvector(&cov);
    let plane_rms = if nrm == Vector3::zeros() {
        0.0
    } else {
        (nrm.transpose() * cov * nrm)[(0, 0)].max(0.0).sqrt()
    };
    // (on voxel centroids, whose noise is smoothed but uneven, only a plane that fits better
    // than the sphere rules a candidate out before the full check)
    // (on voxel centroids, whose noise is smoothed but uneven, only a plane that fits better
    // than the sphere rules a candidate out before the full check)
    if plane_rms < if coarse { 1.0 } else { 1.1 } * rms {
        return Err(reject(
            format!("a plane fits the points as well (RMS {plane_rms:.3} mm vs {rms:.3} mm)"),
            n,
        ));
    }
    let mut free_center = c;
    let (free_radius, free_radius_sigma) = if opts.free_radius {
        let free = lm(&inl, c, r, true, fit_origin);
        free_center = free.center;
        let s2 = free.cost / (n as f64 - 4.0).max(1.0);
        let sr = free
            .jtj
            .try_inverse()
            .map(|m| (m[(3, 3)] * s2).max(0.0).sqrt());
        (Some(free.radius), sr)
    } else {
        (None, None)
    };
    // the residuals of a sphere (of the free radius: a wrong stated radius is flagged, not
    // rejected) are the scanner's noise along the line of sight: far more than the noise of the other
    // surfaces in the scan means points of other things gathered in a wide band
    if let Some(floor) = noise_floor {
        // the free fit's noise along the line of sight, like the floor
        let mut e: Vec<f64> = inl
            .iter()
            .filter_map(|p| {
                sight_residual(p, &free_center, free_radius.unwrap_or(r), &o, 0.0, kind)
            })
            .collect();
        let noise_free = robust_spread(&mut e).1;
        // (the voxel centroids of the coarse check carry curvature and centre errors: a
        // looser bound there, it only spares the full check of obvious non-spheres)
        let ratio = if coarse {
            4.0 * MAX_NOISE_RATIO
        } else {
            MAX_NOISE_RATIO
        };
        if noise_free > ratio * floor {
            return Err(reject(
                format!(
                    "noise around the sphere {noise_free:.3} mm is {:.0}× the scan's surface noise {floor:.3} mm",
                    noise_free / floor
                ),
                n,
            ));
        }
    }
    // the residuals must look like noise: on a sphere (of any radius: the free fit) the
    // residuals of neighbouring points are independent, on a surface the sphere does not
    // describe (a stem, an edge) they follow each other
    let (cw, rw) = match free_radius {
        Some(rf) if rf.is_finite() => (free_center, rf),
        _ => (c, r),
    };
    let white = if coarse {
        1.0
    } else {
        whiteness(&inl, &cw, rw)
    };
    if white < MIN_WHITENESS {
        return Err(reject(
            format!(
                "residuals are not noise (neighbour correlation {:.2})",
                1.0 - white
            ),
            n,
        ));
    }
    if let (Some(fr), Some(max_dev)) = (free_radius, opts.max_free_radius_deviation) {
        if !fr.is_finite() || (fr - r).abs() > max_dev * r {
            return Err(reject(format!("free-fit radius {fr:.2} mm"), n));
        }
    }
    // a sphere must explain the points better than a cylinder too (a link or a cable of about
    // the marker's radius): the best cylinder from either spread direction of the points across
    // the line of sight (a cylinder patch cut out by the sphere's band is short along the axis)
    // and from the line of sight
    if !coarse {
        // eigenvectors of [[a11, a12], [a12, a22]]: the smaller spread, then the larger
        let l2 = half_tr - disc;
        let (x, y) = if a12.abs() > 1e-15 {
            (a12, l2 - a11)
        } else if a11 <= a22 {
            (1.0, 0.0)
        } else {
            (0.0, 1.0)
        };
        let smallest = (e1 * x + e2 * y).normalize();
        let largest = axis.cross(&smallest);
        // (on at most CYLINDER_POINTS of the inliers, a regular stride: the comparison of two
        // RMS needs no more, and the fit's cost stays independent of the support)
        let stride = n.div_ceil(CYLINDER_POINTS).max(1);
        let sub: Vec<Point3<f64>> = inl.iter().step_by(stride).copied().collect();
        let sphere_rms = (sub
            .iter()
            .map(|p| ((p - c).norm() - r).powi(2))
            .sum::<f64>()
            / sub.len() as f64)
            .sqrt();
        let cyl = [smallest, largest, axis]
            .iter()
            .map(|a0| best_cylinder_ss(&sub, &c, a0, r))
            .fold(f64::INFINITY, f64::min);
        let cyl_rms = (cyl / sub.len() as f64).sqrt();
        if cyl_rms < 1.1 * sphere_rms {
            return Err(reject(
                format!(
                    "a cylinder fits the points as well (RMS {cyl_rms:.3} mm vs {sphere_rms:.3} mm)"
                ),
                n,
            ));
        }
    }
    let radius_mismatch = match (free_radius, free_radius_sigma) {
        (Some(fr), Some(s)) => {
            // a free radius on a cap under line-of-sight noise comes out low by ~2–3 σ̂²/r
            // (measured on synthetic caps): the floor covers that bias too
            let floor = (opts.free_radius_floor * r).max(5.0 * noise * noise / r);
            (fr - r).abs() > (opts.free_radius_sigmas * s).max(floor)
        }
        _ => false,
    };
    Ok(SphereFit {
        center: c,
        radius: r,
        free_radius,
        free_radius_sigma,
        radius_mismatch,
        rms,
        noise,
        surface_noise: noise_floor,
        inliers: n,
        points_total: points.len(),
        cap_half_angle_deg: cap,
        covariance,
        other_spheres: Vec::new(),
        alternatives: Vec::new(),
    })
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
