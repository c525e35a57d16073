//! Verification and refinement of one candidate centre: the inlier band, the line-of-sight fit,
//! the acceptance tests, and the uncertainty of the result.

use std::borrow::Cow;

use nalgebra::{Matrix3, Point3, Vector3};

use super::checks::{
    across, best_cylinder_ss, robust_spread, select, sight_residual, sight_residuals_and_cos,
    visible_residuals, whiteness, Points, Sight, CYLINDER_POINTS, MAX_NOISE_RATIO,
    MIN_CAP_ROUNDNESS, MIN_WHITENESS,
};
use super::lsq::{lm, lm_known_radius, offsets, Solution, CHUNK};
use super::{CandidateError, Floor, NoiseRejection, SphereError, SphereFit, SphereOptions};

/// The free-radius fit and the noise test use at most this many of the inliers (a regular
/// stride). Both are tests: at 50 000 points the free radius's σ (≈ 3σ̂/√n) and the noise's
/// relative error (≈ 0.5%) are far inside the bounds they are held to, and a scan with a
/// million points on the marker no longer pays six passes over all of them for it. The
/// centre's own fit uses every inlier; fewer inliers than this are all used, as before.
const CHECK_POINTS: usize = 50_000;

/// What the steps of [`refine`] share: the cloud, the stated sphere, and how its points are
/// measured.
struct Fitting<'a> {
    points: &'a [Point3<f64>],
    r: f64,
    o: Point3<f64>,
    /// the scan's own points (residuals along their rays) or voxel centroids (geometric)
    kind: Points,
    /// the inlier band in units of the residuals' spread
    k: f64,
    /// cos of the largest incidence angle
    cos_max: f64,
    min_inl: usize,
}

impl<'a> Fitting<'a> {
    fn new(points: &'a [Point3<f64>], opts: &'a SphereOptions, coarse: bool) -> Fitting<'a> {
        // the fits minimise the residuals along the line of sight, where the scanner's noise is;
        // voxel centroids (the coarse check) average their points, so their error has no
        // direction: geometric residuals there
        let kind = if coarse {
            Points::Centroids
        } else {
            Points::Raw
        };
        Fitting {
            points,
            r: opts.radius,
            o: opts.scanner_origin,
            kind,
            k: opts.outlier_sigma.max(1.0),
            cos_max: opts.max_incidence_deg.clamp(0.0, 90.0).to_radians().cos(),
            min_inl: opts.min_inliers.max(opts.min_support.unwrap_or(0)).max(4),
        }
    }

    fn sight(&self) -> Sight<'_> {
        Sight {
            origin: &self.o,
            kind: self.kind,
        }
    }

    /// The origin the fits measure along (none for centroids: geometric residuals).
    fn fit_origin(&self) -> Option<&Point3<f64>> {
        (self.kind == Points::Raw).then_some(&self.o)
    }

    /// Grazing cut: r·cos θ ≥ 3σ̂, and θ ≤ max_incidence.
    fn cos_cut(&self, sigma: f64) -> f64 {
        self.cos_max.max((3.0 * sigma / self.r).min(0.95))
    }

    fn few(&self, n: usize) -> CandidateError {
        CandidateError {
            error: SphereError::Rejected {
                radius: self.r,
                reason: format!("only {n} points on the sphere"),
            },
            support: n,
            geometric: false,
            noisy: None,
        }
    }

    fn reject(&self, reason: String, n: usize) -> CandidateError {
        CandidateError {
            error: SphereError::Rejected {
                radius: self.r,
                reason,
            },
            support: n,
            geometric: true,
            noisy: None,
        }
    }

    /// Every point within `reach` of the sphere about `c` (one pass over the cloud).
    fn gather(&self, c: &Point3<f64>, reach: f64) -> Vec<Point3<f64>> {
        let r = self.r;
        let (lo2, hi2) = ((r - reach).max(0.0).powi(2), (r + reach).powi(2));
        within_shell(self.points, c, lo2, hi2)
    }

    /// The final inliers at `outlier_sigma` of the noise, the noise measured at the settled
    /// centre `c` on twice the settled `band` (≈ 6σ̂: the tails of the noise are in, most
    /// clutter is not). A point within E of the sphere along its ray is within E of it
    /// radially, so the shell `near` must reach that far (a shell narrower than the band would
    /// keep more of the points pushed inwards than outwards at the sides of the cap, and bias
    /// the fit; voxel centroids carry no such noise).
    fn final_inliers(
        &self,
        near: &[Point3<f64>],
        c: &Point3<f64>,
        band: f64,
        sigma: f64,
    ) -> Result<(Vec<Point3<f64>>, f64), CandidateError> {
        let r = self.r;
        // (each point's residual and incidence once: the noise and the inliers are two cuts
        // of the same values; NaN where the ray misses the sphere, which no cut keeps)
        let at = sight_residuals_and_cos(near, c, r, &self.o, self.kind);
        let (wide, cut) = (2.0 * band, self.cos_cut(sigma));
        let mut res: Vec<f64> = at
            .iter()
            .filter(|&&(e, cos)| cos >= cut && e.abs() <= wide)
            .map(|&(e, _)| e)
            .collect();
        let (m, noise) = robust_spread(&mut res);
        let band = (m.abs() + self.k * noise).max(1e-6);
        let cut = self.cos_cut(noise);
        let inl: Vec<Point3<f64>> = near
            .iter()
            .zip(&at)
            .filter(|(_, &(e, cos))| cos >= cut && e.abs() <= band)
            .map(|(p, _)| *p)
            .collect();
        if inl.len() < self.min_inl {
            return Err(self.few(inl.len()));
        }
        Ok((inl, noise))
    }

    /// The free-radius fit from `c`: its centre, radius and the radius's σ.
    fn free_fit(
        &self,
        inl: &[Point3<f64>],
        c: Point3<f64>,
    ) -> (Point3<f64>, Option<f64>, Option<f64>) {
        let free = lm(inl, c, self.r, true, self.fit_origin());
        let s2 = free.cost / (inl.len() as f64 - 4.0).max(1.0);
        let sr = free
            .jtj
            .try_inverse()
            .map(|m| (m[(3, 3)] * s2).max(0.0).sqrt());
        (free.center, Some(free.radius), sr)
    }

    /// The residuals of the sphere (`free_center`, `free_radius`: a wrong stated radius is
    /// flagged, not rejected) are the scanner's noise along the line of sight: far more than the
    /// noise `floor` of the other surfaces in the scan (or the data sheet's: see [`Floor`]) means
    /// points of other things gathered in a wide band. The rejection says where (the centre and
    /// the `band` of the inliers), for the caller to measure the marker's own noise there.
    fn check_noise(
        &self,
        inl: &[Point3<f64>],
        (free_center, free_radius): (&Point3<f64>, f64),
        (floor, band): (Floor, f64),
        coarse: bool,
    ) -> Result<(), CandidateError> {
        // the free fit's noise along the line of sight, like the floor
        let mut e: Vec<f64> = inl
            .iter()
            .filter_map(|p| sight_residual(p, free_center, free_radius, &self.o, 0.0, self.kind))
            .collect();
        let noise_free = robust_spread(&mut e).1;
        // (the voxel centroids of the coarse check carry curvature and centre errors: a
        // looser bound there, it only spares the full check of obvious non-spheres)
        let ratio = if coarse {
            4.0 * MAX_NOISE_RATIO
        } else {
            MAX_NOISE_RATIO
        };
        if noise_free > ratio * floor.mm {
            let mut err = self.reject(
                format!(
                    "noise around the sphere {noise_free:.3} mm is {:.0}× {} {:.3} mm",
                    noise_free / floor.mm,
                    floor.whose,
                    floor.mm
                ),
                inl.len(),
            );
            err.noisy = Some(Box::new(NoiseRejection {
                centre: *free_center,
                band,
                noise: noise_free,
                ratio,
            }));
            return Err(err);
        }
        Ok(())
    }

    /// The rounds that settle the centre and the band, on at most ~6000 of the `near` points
    /// (the final fit uses all of them): `(centre, band, σ̂)`.
    fn settle(
        &self,
        near: &[Point3<f64>],
        c0: Point3<f64>,
        reach: f64,
        start_band: Option<f64>,
    ) -> Result<(Point3<f64>, f64, f64), CandidateError> {
        let (r, k) = (self.r, self.k);
        let step = near.len().div_ceil(6000).max(1);
        let near_sub: Vec<Point3<f64>> = near.iter().step_by(step).copied().collect();

        // initial band from the spread of the residuals at the candidate
        let mut res: Vec<f64> = Vec::with_capacity(near_sub.len());
        visible_residuals(
            &near_sub,
            &c0,
            r,
            reach,
            self.sight(),
            self.cos_max,
            &mut res,
        );
        if res.len() * step < self.min_inl {
            return Err(self.few(res.len() * step));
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
            select(
                &near_sub,
                &c,
                r,
                band,
                self.sight(),
                self.cos_cut(sigma),
                &mut inl,
            );
            if inl.len() * step < self.min_inl {
                return Err(self.few(inl.len() * step));
            }
            c = lm_known_radius(&inl, r, c, self.fit_origin());
            res.clear();
            res.extend(
                inl.iter()
                    .filter_map(|p| sight_residual(p, &c, r, &self.o, 0.0, self.kind)),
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
        Ok((c, band, sigma))
    }
}

/// The points `p` with `lo2 ≤ |p − c|² ≤ hi2`, in their order. (A chunk at a time: the
/// distances without a branch, then the points kept copied without one: about a third of a
/// scan's points are near its marker, in no order a branch could predict.)
fn within_shell(points: &[Point3<f64>], c: &Point3<f64>, lo2: f64, hi2: f64) -> Vec<Point3<f64>> {
    let mut out = Vec::new();
    let mut keep = [false; CHUNK];
    let mut kept = [Point3::origin(); CHUNK];
    for chunk in points.chunks(CHUNK) {
        for (k, p) in keep.iter_mut().zip(chunk) {
            let d2 = (p - c).norm_squared();
            *k = d2 >= lo2 && d2 <= hi2;
        }
        let mut m = 0;
        for (p, &k) in chunk.iter().zip(&keep) {
            kept[m] = *p;
            m += usize::from(k);
        }
        out.extend_from_slice(&kept[..m]);
    }
    out
}

/// The spread of the inliers' directions from the centre across the line of sight: the 2×2
/// covariance `[[a11, a12], [a12, a22]]` in the basis `e1`, `e2` across `axis` (centre to
/// scanner), and its eigenvalues `half_tr ± disc`.
struct Spread {
    axis: Vector3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    a11: f64,
    a12: f64,
    a22: f64,
    half_tr: f64,
    disc: f64,
}

impl Spread {
    /// From the sums of the directions' coordinates `x`, `y` in `e1`, `e2` over `n` points:
    /// `[Σx, Σy, Σx², Σxy, Σy²]`.
    fn of_sums(
        axis: Vector3<f64>,
        (e1, e2): (Vector3<f64>, Vector3<f64>),
        [sx, sy, sxx, sxy, syy]: [f64; 5],
        n: usize,
    ) -> Spread {
        let nf = n as f64;
        let (mx, my) = (sx / nf, sy / nf);
        let (a11, a12, a22) = (sxx / nf - mx * mx, sxy / nf - mx * my, syy / nf - my * my);
        let half_tr = 0.5 * (a11 + a22);
        let disc = (0.25 * (a11 - a22).powi(2) + a12 * a12).sqrt();
        Spread {
            axis,
            e1,
            e2,
            a11,
            a12,
            a22,
            half_tr,
            disc,
        }
    }

    /// Smaller over larger spread: 0 for a strip, 1 for a round cap.
    fn roundness(&self) -> f64 {
        if self.half_tr + self.disc > 0.0 {
            (self.half_tr - self.disc) / (self.half_tr + self.disc)
        } else {
            0.0
        }
    }

    /// The directions of the smaller and of the larger spread.
    fn directions(&self) -> (Vector3<f64>, Vector3<f64>) {
        // eigenvectors of [[a11, a12], [a12, a22]]: the smaller spread, then the larger
        let l2 = self.half_tr - self.disc;
        let (x, y) = if self.a12.abs() > 1e-15 {
            (self.a12, l2 - self.a11)
        } else if self.a11 <= self.a22 {
            (1.0, 0.0)
        } else {
            (0.0, 1.0)
        };
        let smallest = (self.e1 * x + self.e2 * y).normalize();
        (smallest, self.axis.cross(&smallest))
    }
}

/// Verifies and refines a candidate centre `c0` on `points`. `start_band`: the first inlier
/// band (line-of-sight mm) when known, else from the spread at `c0`. `coarse`: a first check on
/// the thinned cloud (voxel centroids are smoothed: no whiteness test, a 4× looser noise-floor
/// test).
#[expect(
    clippy::too_many_lines,
    reason = "the acceptance tests run in a fixed order on the same inliers and each is a few lines; they read as one list"
)]
pub(super) fn refine(
    points: &[Point3<f64>],
    c0: Point3<f64>,
    opts: &SphereOptions,
    noise_floor: Option<Floor>,
    start_band: Option<f64>,
    coarse: bool,
) -> Result<SphereFit, CandidateError> {
    let f = Fitting::new(points, opts, coarse);
    let (r, o) = (f.r, f.o);
    let reach = 0.25 * r;
    // (where the noise is a large part of the radius, σ > r/24, the points are gathered again
    // at twice the settled band: see `final_inliers`)
    let mut near = f.gather(&c0, reach);
    let (c, band, sigma) = f.settle(&near, c0, reach, start_band)?;
    if f.kind == Points::Raw && 2.0 * band > reach {
        near = f.gather(&c, (2.0 * band).min(r));
    }
    let (inl, noise) = f.final_inliers(&near, &c, band, sigma)?;
    // (the inliers are all that is used from here: the shell's memory back before the fits)
    drop(near);
    let fit = lm(&inl, c, r, false, f.fit_origin());
    let c = fit.center;

    // statistics on the final inliers
    let n = inl.len();
    let axis = (o - c).try_normalize(0.0).unwrap_or_else(Vector3::z);
    let (rms, mut cosines, spread) = cap_statistics(&inl, &c, r, axis);
    let covariance =
        centre_covariance(&fit, n).ok_or_else(|| f.reject("degenerate point set".into(), n))?;
    let cap = cap_half_angle(&mut cosines);
    if cap < opts.min_cap_half_angle_deg {
        return Err(f.reject(format!("cap half-angle {cap:.1}° too small"), n));
    }
    // the points must cover a cap, not a strip (a stem or an edge seen from a wrong centre):
    // the spread of their directions across the line of sight is not too elongated
    let elongation = spread.roundness();
    if elongation < MIN_CAP_ROUNDNESS {
        return Err(f.reject(
            format!("the points cover a strip, not a cap (roundness {elongation:.2})"),
            n,
        ));
    }
    // a sphere must explain the points better than a plane: the curvature above the noise
    // (on voxel centroids, whose noise is smoothed but uneven, only a plane that fits better
    // than the sphere rules a candidate out before the full check)
    let plane_rms = plane_rms(&inl);
    if plane_rms < if coarse { 1.0 } else { 1.1 } * rms {
        return Err(f.reject(
            format!("a plane fits the points as well (RMS {plane_rms:.3} mm vs {rms:.3} mm)"),
            n,
        ));
    }
    // (the free radius and the noise test on at most CHECK_POINTS of the inliers: see there)
    let stride = n.div_ceil(CHECK_POINTS).max(1);
    let checked: Cow<[Point3<f64>]> = if stride == 1 {
        Cow::Borrowed(&inl)
    } else {
        Cow::Owned(inl.iter().step_by(stride).copied().collect())
    };
    let (free_center, free_radius, free_radius_sigma) = if opts.free_radius {
        f.free_fit(&checked, c)
    } else {
        (c, None, None)
    };
    // the residuals of a sphere (of the free radius: a wrong stated radius is flagged, not
    // rejected) are the scanner's noise along the line of sight: far more than the noise of the other
    // surfaces in the scan means points of other things gathered in a wide band
    if let Some(floor) = noise_floor {
        f.check_noise(
            &checked,
            (&free_center, free_radius.unwrap_or(r)),
            (floor, band),
            coarse,
        )?;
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
        return Err(f.reject(
            format!(
                "residuals are not noise (neighbour correlation {:.2})",
                1.0 - white
            ),
            n,
        ));
    }
    if let (Some(fr), Some(max_dev)) = (free_radius, opts.max_free_radius_deviation) {
        if !fr.is_finite() || (fr - r).abs() > max_dev * r {
            return Err(f.reject(format!("free-fit radius {fr:.2} mm"), n));
        }
    }
    if !coarse {
        if let Some(reason) = cylinder_explains(&inl, &c, r, &spread) {
            return Err(f.reject(reason, n));
        }
    }
    let radius_mismatch = radius_mismatch(opts, free_radius, free_radius_sigma, noise);
    Ok(SphereFit {
        center: c,
        radius: r,
        free_radius,
        free_radius_sigma,
        radius_mismatch,
        rms,
        noise,
        surface_noise: noise_floor.map(|f| f.scan),
        inliers: n,
        points_total: points.len(),
        cap_half_angle_deg: cap,
        covariance,
        other_spheres: Vec::new(),
        alternatives: Vec::new(),
    })
}

/// Whether the free radius disagrees with the stated one beyond
/// max(`free_radius_sigmas` σ, the floor); a free radius on a cap under line-of-sight noise comes
/// out low by ~2–3 σ̂²/r (measured on synthetic caps): the floor covers that bias too.
fn radius_mismatch(
    opts: &SphereOptions,
    free_radius: Option<f64>,
    free_radius_sigma: Option<f64>,
    noise: f64,
) -> bool {
    let r = opts.radius;
    match (free_radius, free_radius_sigma) {
        (Some(fr), Some(s)) => {
            let floor = (opts.free_radius_floor * r).max(5.0 * noise * noise / r);
            (fr - r).abs() > (opts.free_radius_sigmas * s).max(floor)
        }
        _ => false,
    }
}

/// The centre's covariance from the residuals the fit minimised (along the rays for the scan's
/// points); None for a degenerate point set.
fn centre_covariance(fit: &Solution, n: usize) -> Option<Matrix3<f64>> {
    fit.jtj
        .fixed_view::<3, 3>(0, 0)
        .into_owned()
        .try_inverse()
        .map(|m| m * (fit.cost / (n as f64 - 3.0).max(1.0)))
}

/// What the acceptance tests measure on every inlier, in one pass: the RMS of the distances
/// `|p − c| − r`, each inlier's cosine from `axis` at the centre (for [`cap_half_angle`]) and
/// the spread of the inliers' directions across `axis`. (Each offset and its norm computed
/// once, a chunk at a time; every sum in the points' order.)
fn cap_statistics(
    inl: &[Point3<f64>],
    c: &Point3<f64>,
    r: f64,
    axis: Vector3<f64>,
) -> (f64, Vec<f64>, Spread) {
    let (e1, e2) = across(&axis);
    let mut cosines = Vec::with_capacity(inl.len());
    let (mut ss, mut sums) = (0.0, [0.0; 5]);
    let (mut e, mut cos, mut x, mut y) = ([0.0; CHUNK], [0.0; CHUNK], [0.0; CHUNK], [0.0; CHUNK]);
    for pts in inl.chunks(CHUNK) {
        let d = offsets(pts, c);
        for k in 0..pts.len() {
            let d = Vector3::new(d[0][k], d[1][k], d[2][k]);
            let norm = d.norm();
            let u = d / norm;
            (e[k], cos[k]) = (norm - r, d.dot(&axis) / norm);
            (x[k], y[k]) = (u.dot(&e1), u.dot(&e2));
        }
        for k in 0..pts.len() {
            ss += e[k] * e[k];
            let [sx, sy, sxx, sxy, syy] = &mut sums;
            *sx += x[k];
            *sy += y[k];
            *sxx += x[k] * x[k];
            *sxy += x[k] * y[k];
            *syy += y[k] * y[k];
        }
        cosines.extend_from_slice(&cos[..pts.len()]);
    }
    let rms = (ss / inl.len() as f64).sqrt();
    (
        rms,
        cosines,
        Spread::of_sums(axis, (e1, e2), sums, inl.len()),
    )
}

/// The 99th percentile of the inliers' angle from the axis (degrees), from their `cosines`.
fn cap_half_angle(cosines: &mut [f64]) -> f64 {
    // 99th percentile of the angle = 1st percentile of its cosine
    let kk = ((cosines.len() - 1) as f64 * 0.01).round() as usize;
    let (_, cos_k, _) = cosines.select_nth_unstable_by(kk, |a, b| a.total_cmp(b));
    cos_k.clamp(-1.0, 1.0).acos().to_degrees()
}

/// The RMS distance of the points from their best plane.
fn plane_rms(inl: &[Point3<f64>]) -> f64 {
    let n = inl.len() as f64;
    let mean = inl.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    for p in inl {
        let d = p.coords - mean;
        cov += d * d.transpose();
    }
    cov /= n;
    let nrm = crate::normals::smallest_eigenvector(&cov);
    if nrm == Vector3::zeros() {
        0.0
    } else {
        (nrm.transpose() * cov * nrm)[(0, 0)].max(0.0).sqrt()
    }
}

/// A sphere must explain the points better than a cylinder too (a link or a cable of about the
/// marker's radius): the best cylinder from either spread direction of the points across the
/// line of sight (a cylinder patch cut out by the sphere's band is short along the axis) and
/// from the line of sight. The reason to reject, if one fits as well.
fn cylinder_explains(
    inl: &[Point3<f64>],
    c: &Point3<f64>,
    r: f64,
    spread: &Spread,
) -> Option<String> {
    let (smallest, largest) = spread.directions();
    // (on at most CYLINDER_POINTS of the inliers, a regular stride: the comparison of two
    // RMS needs no more, and the fit's cost stays independent of the support)
    let stride = inl.len().div_ceil(CYLINDER_POINTS).max(1);
    let sub: Vec<Point3<f64>> = inl.iter().step_by(stride).copied().collect();
    let sphere_rms = (sub
        .iter()
        .map(|p| ((p - c).norm() - r).powi(2))
        .sum::<f64>()
        / sub.len() as f64)
        .sqrt();
    let cyl = [smallest, largest, spread.axis]
        .iter()
        .map(|a0| best_cylinder_ss(&sub, c, a0, r))
        .fold(f64::INFINITY, f64::min);
    let cyl_rms = (cyl / sub.len() as f64).sqrt();
    (cyl_rms < 1.1 * sphere_rms).then(|| {
        format!("a cylinder fits the points as well (RMS {cyl_rms:.3} mm vs {sphere_rms:.3} mm)")
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn cloud(n: usize) -> Vec<Point3<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        (0..n)
            .map(|_| {
                Point3::new(
                    rng.random_range(-20.0..20.0),
                    rng.random_range(-20.0..20.0),
                    rng.random_range(380.0..420.0),
                )
            })
            .collect()
    }

    #[test]
    fn the_shell_keeps_the_points_a_filter_keeps_in_their_order() {
        let pts = cloud(10_000 + 13);
        let c = Point3::new(1.0, -2.0, 400.0);
        for (lo, hi) in [(8.0, 14.0), (0.0, 5.0), (30.0, 31.0), (100.0, 200.0)] {
            let (lo2, hi2) = (lo * lo, hi * hi);
            let want: Vec<Point3<f64>> = pts
                .iter()
                .filter(|p| {
                    let d2 = (*p - c).norm_squared();
                    d2 >= lo2 && d2 <= hi2
                })
                .copied()
                .collect();
            assert_eq!(within_shell(&pts, &c, lo2, hi2), want, "{lo}..{hi}");
        }
        assert!(within_shell(&[], &c, 0.0, 1.0).is_empty());
    }

    #[test]
    fn the_statistics_of_one_pass_are_those_of_their_own_passes() {
        let c = Point3::new(1.0, -2.0, 400.0);
        let r = 12.7;
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let inl: Vec<Point3<f64>> = (0..5000 + 7)
            .map(|_| {
                let d = Vector3::new(
                    rng.random_range(-0.6..0.6),
                    rng.random_range(-0.4..0.4),
                    -1.0,
                )
                .normalize();
                c + d * (r + rng.random_range(-0.1..0.1))
            })
            .collect();
        let axis = (Point3::origin() - c).normalize();
        let (rms, mut cosines, spread) = cap_statistics(&inl, &c, r, axis);
        // the passes it replaced
        let n = inl.len() as f64;
        let want_rms = (inl
            .iter()
            .map(|p| ((p - c).norm() - r).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        assert_eq!(rms.to_bits(), want_rms.to_bits());
        let mut want_cos: Vec<f64> = inl
            .iter()
            .map(|p| {
                let d = p - c;
                d.dot(&axis) / d.norm()
            })
            .collect();
        assert_eq!(cosines, want_cos);
        assert_eq!(
            cap_half_angle(&mut cosines).to_bits(),
            cap_half_angle(&mut want_cos).to_bits()
        );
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
        let want = Spread::of_sums(axis, (e1, e2), [sx, sy, sxx, sxy, syy], inl.len());
        for (a, b) in [
            (spread.a11, want.a11),
            (spread.a12, want.a12),
            (spread.a22, want.a22),
            (spread.half_tr, want.half_tr),
            (spread.disc, want.disc),
        ] {
            assert_eq!(a.to_bits(), b.to_bits());
        }
        // an elongated cap (0.6 against 0.4 across the axis): round, but not a disc
        assert!(
            (0.2..0.8).contains(&spread.roundness()),
            "{}",
            spread.roundness()
        );
    }
}
