//! Sphere marker of known radius: detection among clutter with no prior position, then a
//! geometric least-squares refinement of the centre.
//!
//! 1. Detection: RANSAC on minimal samples with the radius known. A random subsample of the scan
//!    is put in a hash grid of cell 2r; each hypothesis takes a random point and two random
//!    neighbours within 2r, the circle through them and the known radius give the centre on the
//!    far side from the scanner (the scanner sees the near cap), and the hypothesis is scored
//!    by the subsample points within `ransac_threshold` of the sphere on its visible
//!    hemisphere. The best hypothesis far (> r) from the best one is kept too: if it has a
//!    comparable support, the scan holds two spheres and the status says so.
//! 2. Refinement on the full scan near the detected sphere: points outside the cone of
//!    half-angle `max_incidence_deg` around the line of sight (grazing points, ASTM E3125
//!    practice) are dropped, then Levenberg–Marquardt on the geometric residual
//!    `|p − c| − r` with r known, and residual outliers beyond `outlier_sigma` robust σ (MAD)
//!    are dropped; repeated until the inlier set is stable. A free-radius fit on the same
//!    inliers is reported as a check on the stated radius.
//! 3. Uncertainty: centre covariance `σ̂² (JᵀJ)⁻¹` with `σ̂² = Σ res² / (n − 3)`.
//!
//! Deterministic given the input and `seed` (ChaCha8).

use std::collections::HashMap;

use nalgebra::{Matrix3, Matrix4, Point3, Vector3, Vector4};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Options of [`fit_sphere_marker`]; lengths in mm.
#[derive(Clone, Debug)]
pub struct SphereOptions {
    /// Known radius of the marker.
    pub radius: f64,
    /// Scanner optical centre in the scan frame (default: the origin).
    pub scanner_origin: Point3<f64>,
    /// Seed of the RANSAC sampling.
    pub seed: u64,
    /// RANSAC inlier band around the sphere (default 2% of the radius).
    pub ransac_threshold: f64,
    /// Number of RANSAC hypotheses (default 250).
    pub ransac_iterations: usize,
    /// Size of the random subsample the detection runs on (default 3000).
    pub detect_sample: usize,
    /// Minimum support of the best hypothesis, as a fraction of the subsample (default 0.02).
    pub min_support_fraction: f64,
    /// A second sphere whose support reaches this fraction of the best support makes the scan
    /// ambiguous (default 0.5).
    pub second_sphere_ratio: f64,
    /// Grazing cut: points whose line of sight makes more than this angle with the sphere
    /// normal are not used in the fit (default 80°).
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
}

impl SphereOptions {
    pub fn new(radius: f64) -> Self {
        SphereOptions {
            radius,
            scanner_origin: Point3::origin(),
            seed: 0,
            ransac_threshold: 0.02 * radius,
            ransac_iterations: 250,
            detect_sample: 3000,
            min_support_fraction: 0.02,
            second_sphere_ratio: 0.5,
            max_incidence_deg: 80.0,
            outlier_sigma: 3.0,
            min_inliers: 20,
            min_cap_half_angle_deg: 10.0,
            max_free_radius_deviation: Some(0.2),
            free_radius: true,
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
    /// RMS of `|p − c| − r` over the inliers.
    pub rms: f64,
    pub inliers: usize,
    pub points_total: usize,
    /// 99th percentile of the angle at the centre between the inliers and the direction to
    /// the scanner.
    pub cap_half_angle_deg: f64,
    /// Centre covariance (mm²).
    pub covariance: Matrix3<f64>,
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
    #[error("{count} spheres of radius {radius:.2} mm found")]
    Multiple {
        count: usize,
        radius: f64,
        centers: Vec<Point3<f64>>,
    },
    #[error("sphere of radius {radius:.2} mm found but rejected: {reason}")]
    Rejected { radius: f64, reason: String },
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
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let det = detect(points, opts, &mut rng);
    let Some(best) = det.best else {
        return Err(SphereError::NotFound {
            radius: r,
            support: 0.0,
            points: points.len(),
        });
    };
    let support = best.support as f64 / det.sample_len as f64;
    if best.support < 10 || support < opts.min_support_fraction {
        return Err(SphereError::NotFound {
            radius: r,
            support,
            points: points.len(),
        });
    }
    if let Some(second) = &det.second {
        if second.support as f64 >= opts.second_sphere_ratio * best.support as f64 {
            return Err(SphereError::Multiple {
                count: 2,
                radius: r,
                centers: vec![best.center, second.center],
            });
        }
    }
    refine(points, best.center, opts)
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

/// Cost, JᵀJ and Jᵀr of the geometric residuals `|p − c| − r` at (c, r), in one pass. The
/// parameters are (c, r); with the radius known (`free` false) only the top-left 3×3 block and
/// the first three entries are filled.
fn normal_equations(
    pts: &[Point3<f64>],
    c: &Point3<f64>,
    r: f64,
    free: bool,
) -> (f64, Matrix4<f64>, Vector4<f64>) {
    // unique entries of the symmetric JᵀJ, with J = (−u, −1): uuᵀ, u, n
    let (mut xx, mut xy, mut xz, mut yy, mut yz, mut zz) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut sx, mut sy, mut sz, mut cnt) = (0.0, 0.0, 0.0, 0.0);
    let (mut gx, mut gy, mut gz, mut gr) = (0.0, 0.0, 0.0, 0.0);
    let mut f = 0.0;
    for p in pts {
        let d = p - c;
        let n = d.norm();
        if n == 0.0 {
            continue;
        }
        let (ux, uy, uz) = (d.x / n, d.y / n, d.z / n);
        let res = n - r;
        xx += ux * ux;
        xy += ux * uy;
        xz += ux * uz;
        yy += uy * uy;
        yz += uy * uz;
        zz += uz * uz;
        gx -= ux * res;
        gy -= uy * res;
        gz -= uz * res;
        f += res * res;
        if free {
            sx += ux;
            sy += uy;
            sz += uz;
            cnt += 1.0;
            gr -= res;
        }
    }
    let jtj = Matrix4::new(
        xx, xy, xz, sx, //
        xy, yy, yz, sy, //
        xz, yz, zz, sz, //
        sx, sy, sz, cnt,
    );
    (f, jtj, Vector4::new(gx, gy, gz, gr))
}

/// Levenberg–Marquardt on the geometric residuals; `free`: the radius is estimated too.
fn lm(pts: &[Point3<f64>], c0: Point3<f64>, r0: f64, free: bool) -> (Point3<f64>, f64) {
    let (mut c, mut r) = (c0, r0);
    let (mut f, mut jtj, mut jtr) = normal_equations(pts, &c, r, free);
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
            let cn = c + step.xyz();
            let rn = r + step.w;
            let (fnew, jn, gn) = normal_equations(pts, &cn, rn, free);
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
    (c, r)
}

/// Levenberg–Marquardt on `|p − c| − r` with r known; returns the centre.
fn lm_known_radius(pts: &[Point3<f64>], r: f64, c0: Point3<f64>) -> Point3<f64> {
    lm(pts, c0, r, false).0
}

/// LM with a free radius; returns (centre, radius).
fn lm_free_radius(pts: &[Point3<f64>], c0: Point3<f64>, r0: f64) -> (Point3<f64>, f64) {
    lm(pts, c0, r0, true)
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    *m
}

/// Points within `band` of the sphere (c, r) whose incidence angle is within the cone.
fn select(
    near: &[Point3<f64>],
    c: &Point3<f64>,
    r: f64,
    band: f64,
    o: &Point3<f64>,
    cos_max: f64,
    out: &mut Vec<Point3<f64>>,
) {
    out.clear();
    for p in near {
        let d = p - c;
        let n = d.norm();
        if (n - r).abs() > band || n == 0.0 {
            continue;
        }
        let sight = o - p;
        let s = sight.norm();
        // incidence angle between the sphere normal d/n and the line of sight
        if s == 0.0 || d.dot(&sight) < cos_max * n * s {
            continue;
        }
        out.push(*p);
    }
}

fn refine(
    points: &[Point3<f64>],
    c0: Point3<f64>,
    opts: &SphereOptions,
) -> Result<SphereFit, SphereError> {
    let r = opts.radius;
    let o = opts.scanner_origin;
    let tau = opts.ransac_threshold.max(1e-9);
    let cos_max = opts.max_incidence_deg.clamp(0.0, 90.0).to_radians().cos();
    let reject = |reason: String| SphereError::Rejected { radius: r, reason };

    // the centre moves by less than tau from here on: keep the points near the sphere once
    let reach = 4.0 * tau;
    let near: Vec<Point3<f64>> = points
        .iter()
        .filter(|p| {
            let n = (*p - c0).norm();
            n.is_finite() && (n - r).abs() <= reach
        })
        .copied()
        .collect();

    // the rounds that settle the centre and the outlier band run on at most ~4000 of these
    // points; the final fit uses all of them
    let step = near.len().div_ceil(4000).max(1);
    let near_sub: Vec<Point3<f64>> = near.iter().step_by(step).copied().collect();

    let mut c = c0;
    let mut band = 2.0 * tau;
    let mut inl: Vec<Point3<f64>> = Vec::with_capacity(near.len());
    let mut res: Vec<f64> = Vec::with_capacity(near_sub.len());
    let mut last_len: Option<usize> = None;
    for _round in 0..6 {
        select(&near_sub, &c, r, band, &o, cos_max, &mut inl);
        if inl.len() < opts.min_inliers.max(4) {
            return Err(reject(format!("only {} points on the sphere", inl.len())));
        }
        c = lm_known_radius(&inl, r, c);
        res.clear();
        res.extend(inl.iter().map(|p| ((p - c).norm() - r).abs()));
        // robust σ: 1.4826 · median |res| (residuals are centred at the solution)
        let sigma = 1.4826 * median(&mut res);
        let new_band = (opts.outlier_sigma * sigma).max(1e-6).min(2.0 * tau);
        let stable = last_len.is_some_and(|l| l.abs_diff(inl.len()) <= inl.len() / 1000)
            && (new_band - band).abs() <= 0.05 * band;
        last_len = Some(inl.len());
        band = new_band;
        if stable {
            break;
        }
    }
    select(&near, &c, r, band, &o, cos_max, &mut inl);
    if inl.len() < opts.min_inliers.max(4) {
        return Err(reject(format!("only {} points on the sphere", inl.len())));
    }
    c = lm_known_radius(&inl, r, c);

    // statistics on the final inliers
    let n = inl.len();
    let mut jtj = Matrix3::zeros();
    let mut ss = 0.0;
    let axis = (o - c).try_normalize(0.0).unwrap_or_else(Vector3::z);
    let mut cosines: Vec<f64> = Vec::with_capacity(n);
    for p in &inl {
        let d = p - c;
        let dn = d.norm();
        let u = d / dn;
        jtj += u * u.transpose();
        ss += (dn - r).powi(2);
        cosines.push(u.dot(&axis));
    }
    let rms = (ss / n as f64).sqrt();
    let sigma2 = ss / (n as f64 - 3.0).max(1.0);
    let covariance = jtj
        .try_inverse()
        .map(|m| m * sigma2)
        .ok_or_else(|| reject("degenerate point set".into()))?;
    // 99th percentile of the angle = 1st percentile of its cosine
    let k = ((n - 1) as f64 * 0.01).round() as usize;
    let (_, cos_k, _) = cosines.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    let cap = cos_k.clamp(-1.0, 1.0).acos().to_degrees();
    if cap < opts.min_cap_half_angle_deg {
        return Err(reject(format!("cap half-angle {cap:.1}° too small")));
    }
    let free_radius = if opts.free_radius {
        Some(lm_free_radius(&inl, c, r).1)
    } else {
        None
    };
    if let (Some(fr), Some(max_dev)) = (free_radius, opts.max_free_radius_deviation) {
        if !fr.is_finite() || (fr - r).abs() > max_dev * r {
            return Err(reject(format!("free-fit radius {fr:.2} mm")));
        }
    }
    Ok(SphereFit {
        center: c,
        radius: r,
        free_radius,
        rms,
        inliers: n,
        points_total: points.len(),
        cap_half_angle_deg: cap,
        covariance,
    })
}

/// Known-radius geometric fit of the centre from a starting point, on the given points only
/// (no detection, no cuts): the reference estimator used by the accuracy tests.
pub fn fit_center_known_radius(
    pts: &[Point3<f64>],
    radius: f64,
    start: Point3<f64>,
) -> Point3<f64> {
    lm_known_radius(pts, radius, start)
}
