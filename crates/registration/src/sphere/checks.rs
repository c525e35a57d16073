//! Residuals along the line of sight, the noise they show, and the acceptance tests of a
//! candidate: cap roundness, cylinder, scan noise floor, whiteness.

use nalgebra::{Matrix3, Point3, Vector3};

use super::lsq::{median, offsets, CHUNK, COST_RTOL};

/// What the points of a fit are: the scan's own points (their noise along their rays) or
/// voxel centroids of them (the coarse check).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Points {
    Raw,
    Centroids,
}

/// Where the points were seen from, and what they are: how [`sight_residual`] measures them.
#[derive(Clone, Copy, Debug)]
pub(super) struct Sight<'a> {
    pub(super) origin: &'a Point3<f64>,
    pub(super) kind: Points,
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
pub(super) fn sight_residual(
    p: &Point3<f64>,
    c: &Point3<f64>,
    r: f64,
    o: &Point3<f64>,
    cos_max: f64,
    kind: Points,
) -> Option<f64> {
    sight_residual_and_cos(p, c, r, o, kind)
        .filter(|&(_, cos)| cos >= cos_max)
        .map(|(e, _)| e)
}

/// [`sight_residual`] before the incidence cut: the residual and the cosine of the incidence,
/// for callers that cut the same points at several angles.
#[inline]
pub(super) fn sight_residual_and_cos(
    p: &Point3<f64>,
    c: &Point3<f64>,
    r: f64,
    o: &Point3<f64>,
    kind: Points,
) -> Option<(f64, f64)> {
    if kind == Points::Centroids {
        let d = p - c;
        let n = d.norm();
        let sight = o - p;
        let s = sight.norm();
        if n == 0.0 || s == 0.0 {
            return None;
        }
        let cos = d.dot(&sight) / (n * s);
        if cos <= 0.0 {
            return None;
        }
        return Some(((n - r) / cos, cos));
    }
    let oc = c - o;
    let (e, cos, hit) = along_ray(p - o, &oc, oc.norm_squared(), r);
    hit.then_some((e, cos))
}

/// The line-of-sight residual and incidence of the point at `ray` from the scanner on the
/// sphere (o + `oc`, `r`), `oc2 = |oc|²`, and whether the ray meets it (false: a point at the
/// origin, r ≤ 0, or a ray that misses). Without a branch: the one-point and the many-point
/// functions both compute it.
#[inline]
fn along_ray(ray: Vector3<f64>, oc: &Vector3<f64>, oc2: f64, r: f64) -> (f64, f64, bool) {
    let s = ray.norm();
    let u = ray / s;
    let t_mid = u.dot(oc);
    let b2 = (oc2 - t_mid * t_mid).max(0.0);
    let cos2 = 1.0 - b2 / (r * r);
    let cos = cos2.sqrt();
    // the near intersection of the ray with the sphere
    // (a NaN radius or incidence does not count as a miss, as in the tests this replaced:
    // `s == 0`, `r <= 0`, `cos2 <= 0`)
    let hit = s != 0.0 && (r > 0.0 || r.is_nan()) && (cos2 > 0.0 || cos2.is_nan());
    (t_mid - r * cos - s, cos, hit)
}

/// [`sight_residual_and_cos`] of every point, `(NaN, NaN)` where it is None: the same
/// numbers, the scan's own points computed a chunk at a time without a branch.
pub(super) fn sight_residuals_and_cos(
    pts: &[Point3<f64>],
    c: &Point3<f64>,
    r: f64,
    o: &Point3<f64>,
    kind: Points,
) -> Vec<(f64, f64)> {
    let none = (f64::NAN, f64::NAN);
    if kind == Points::Centroids {
        return pts
            .iter()
            .map(|p| sight_residual_and_cos(p, c, r, o, kind).unwrap_or(none))
            .collect();
    }
    let oc = c - o;
    let oc2 = oc.norm_squared();
    let mut out = Vec::with_capacity(pts.len());
    let mut at = [none; CHUNK];
    for pts in pts.chunks(CHUNK) {
        let xyz = offsets(pts, o);
        for (k, out) in at.iter_mut().enumerate().take(pts.len()) {
            let ray = Vector3::new(xyz[0][k], xyz[1][k], xyz[2][k]);
            let (e, cos, hit) = along_ray(ray, &oc, oc2, r);
            *out = if hit { (e, cos) } else { none };
        }
        out.extend_from_slice(&at[..pts.len()]);
    }
    out
}

/// The points within `band` of the sphere (c, r) along the line of sight whose incidence angle
/// is within the cone, with their residuals.
fn within_band<'a>(
    pts: &'a [Point3<f64>],
    c: &'a Point3<f64>,
    r: f64,
    band: f64,
    sight: Sight<'a>,
    cos_max: f64,
) -> impl Iterator<Item = (&'a Point3<f64>, f64)> + 'a {
    pts.iter().filter_map(move |p| {
        sight_residual(p, c, r, sight.origin, cos_max, sight.kind)
            .filter(|e| e.abs() <= band)
            .map(|e| (p, e))
    })
}

/// Points whose line-of-sight residual is within `band` of the sphere (c, r) and whose
/// incidence angle is within the cone.
pub(super) fn select(
    near: &[Point3<f64>],
    c: &Point3<f64>,
    r: f64,
    band: f64,
    sight: Sight,
    cos_max: f64,
    out: &mut Vec<Point3<f64>>,
) {
    out.clear();
    out.extend(within_band(near, c, r, band, sight, cos_max).map(|(p, _)| *p));
}

/// Line-of-sight residuals of the points passing the incidence cut and within `band`.
pub(super) fn visible_residuals(
    pts: &[Point3<f64>],
    c: &Point3<f64>,
    r: f64,
    band: f64,
    sight: Sight,
    cos_max: f64,
    out: &mut Vec<f64>,
) {
    out.clear();
    out.extend(within_band(pts, c, r, band, sight, cos_max).map(|(_, e)| e));
}

/// Robust location and scale of residuals: (median, 1.4826 · median |res − median|).
pub(super) fn robust_spread(res: &mut [f64]) -> (f64, f64) {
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
pub(super) const FLOOR_SATURATION: f64 = 0.2;

/// Largest ratio of a sphere's residual RMS to the scan's surface noise floor.
pub(super) const MAX_NOISE_RATIO: f64 = 3.0;

/// Two unit vectors completing the unit `a` to an orthonormal basis.
pub(super) fn across(a: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if a.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = a.cross(&helper).normalize();
    (u, a.cross(&u))
}

/// Smallest ratio of the two spreads of the inliers' directions across the line of sight.
pub(super) const MIN_CAP_ROUNDNESS: f64 = 0.15;

/// Vote peaks kept per verified one (see `max_candidates`): the reserve checked when none of the
/// strongest is a sphere.
pub(super) const RESERVE_FACTOR: usize = 4;

/// Inliers the sphere-versus-cylinder comparison uses at most: the RMS of n residuals has a
/// relative standard error of about 1/√(2n), 2% here, well inside the test's 10% margin, and
/// the fit's cost stays independent of the support.
pub(super) const CYLINDER_POINTS: usize = 1000;

/// Sum of squared distances of `pts` from the cylinder (axis through `q` along unit `a`, radius
/// `rho`).
pub(super) fn cylinder_ss(pts: &[Point3<f64>], q: &Point3<f64>, a: &Vector3<f64>, rho: f64) -> f64 {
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
pub(super) fn best_cylinder_ss(
    pts: &[Point3<f64>],
    c: &Point3<f64>,
    a0: &Vector3<f64>,
    r0: f64,
) -> f64 {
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
pub(super) fn knn_noise_floor(points: &[Point3<f64>], o: &Point3<f64>) -> Option<f64> {
    let mut spreads: Vec<f64> = knn_planes(points, o, 2000)?
        .into_iter()
        .map(|(s, _)| s)
        .collect();
    if spreads.len() < 30 {
        return None;
    }
    Some(median(&mut spreads))
}

/// The noise of a marker's own points, measured as [`knn_noise_floor`] measures a scan's, where
/// they lie on a surface: most neighbourhoods at least 3× as wide as they are thick (their
/// smallest spread at most a third of the middle one). `None` for points that are not a surface
/// at that scale (a blob of strays, noise as large as the point spacing) or too few. At most
/// ~1500 of the points, taken evenly, are used (the neighbourhoods stay small beside the
/// marker), 400 of them as neighbourhoods: the median of 400 spreads is within ~5 % (it is
/// measured for every candidate the noise test rejects, so it must be cheap).
pub(super) fn surface_noise(points: &[Point3<f64>], o: &Point3<f64>) -> Option<f64> {
    let step = points.len().div_ceil(1500).max(1);
    let thinned: Vec<Point3<f64>> = points.iter().step_by(step).copied().collect();
    let planes = knn_planes(&thinned, o, 400)?;
    let mut thin: Vec<f64> = planes
        .iter()
        .filter(|(_, thickness)| *thickness <= 1.0 / 3.0)
        .map(|(s, _)| *s)
        .collect();
    if thin.len() < 30 || 2 * thin.len() < planes.len() {
        return None;
    }
    Some(median(&mut thin))
}

/// For ~`samples` sampled points on a surface seen at ≤ ~72° incidence: the plane-fit spread of
/// their 12 nearest neighbours / cos incidence, and the neighbourhood's thickness (its smallest
/// spread over the middle one).
fn knn_planes(points: &[Point3<f64>], o: &Point3<f64>, samples: usize) -> Option<Vec<(f64, f64)>> {
    if points.len() < 100 || points.len() > 200_000 {
        return None;
    }
    let finite: Vec<Point3<f64>> = points
        .iter()
        .filter(|p| p.coords.iter().all(|v| v.is_finite()))
        .copied()
        .collect();
    let tree = crate::kdtree::KdTree::new(&finite);
    let step = finite.len().div_ceil(samples).max(1);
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
            let thickness = (e[0].max(0.0) / e[1].max(1e-300)).sqrt();
            spreads.push((e[0].max(0.0).sqrt() / cos, thickness));
        }
    }
    Some(spreads)
}

/// Below this [`whiteness`] the residuals are mostly a smooth misfit, not noise.
pub(super) const MIN_WHITENESS: f64 = 0.12;

/// `mean((res_i − res_nn(i))²) / (2 var(res))` over (at most ~3000 of) the points, with
/// `nn(i)` the nearest other point on the sphere (radial projections): ≈ 1 for independent noise, ≪ 1 when the residuals are a
/// smooth function of the position (the model does not describe the surface).
pub(super) fn whiteness(pts: &[Point3<f64>], c: &Point3<f64>, r: f64) -> f64 {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The residual along the ray as it was computed before [`along_ray`], with its tests as
    /// branches: the reference both functions are held to.
    fn with_branches(
        p: &Point3<f64>,
        c: &Point3<f64>,
        r: f64,
        o: &Point3<f64>,
    ) -> Option<(f64, f64)> {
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
        Some((t_mid - r * cos - s, cos))
    }

    #[test]
    fn the_residuals_of_many_points_are_those_of_each_point() {
        let (c, r, o) = (
            Point3::new(3.0, 4.0, 300.0),
            12.7,
            Point3::new(0.0, 0.0, 0.0),
        );
        // a grid over the sphere's silhouette and beyond it (rays that hit, graze, miss), on
        // and around the sphere, with the origin itself; 41 × 5 points: not a multiple of CHUNK
        let mut pts = Vec::new();
        for i in 0..41 {
            for j in 0..5 {
                let x = -20.0 + i as f64;
                let y = -6.0 + 3.0 * j as f64;
                pts.push(Point3::new(
                    c.x + x,
                    c.y + y,
                    c.z - 12.0 + 0.1 * (i % 7) as f64,
                ));
            }
        }
        pts.push(o);
        let bits = |(e, cos): (f64, f64)| (e.to_bits(), cos.to_bits());
        for kind in [Points::Raw, Points::Centroids] {
            let all = sight_residuals_and_cos(&pts, &c, r, &o, kind);
            assert_eq!(all.len(), pts.len());
            let (mut some, mut none) = (0, 0);
            for (p, got) in pts.iter().zip(&all) {
                let one = sight_residual_and_cos(p, &c, r, &o, kind);
                if kind == Points::Raw {
                    assert_eq!(
                        one.map(bits),
                        with_branches(p, &c, r, &o).map(bits),
                        "at {p}"
                    );
                }
                match one {
                    Some(want) => {
                        some += 1;
                        assert_eq!(bits(*got), bits(want), "{kind:?} at {p}");
                    }
                    None => {
                        none += 1;
                        assert!(got.0.is_nan() && got.1.is_nan(), "{kind:?} at {p}: {got:?}");
                    }
                }
            }
            // (rays that miss: many for the scan's points; for centroids only the points facing
            // away, here the origin)
            let misses = if kind == Points::Raw { 50 } else { 1 };
            assert!(
                some > 50 && none >= misses,
                "{kind:?}: {some} hit, {none} not"
            );
        }
    }
}
