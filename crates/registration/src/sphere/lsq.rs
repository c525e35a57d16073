//! Levenberg–Marquardt for a sphere: geometric residuals or residuals along each point's ray
//! from the scanner, with r known or free.

use nalgebra::{Matrix3, Matrix4, Point3, Vector3, Vector4};

/// LM stops when a step is below this (mm) …
pub(super) const STEP_TOL: f64 = 1e-9;
/// … or the cost decreased by less than this fraction.
pub(super) const COST_RTOL: f64 = 1e-12;

/// Smallest cos θ (θ ≈ 87°) a ray residual is taken at; a point whose ray grazes or misses a
/// trial sphere counts its geometric distance to it.
pub(super) const RAY_COS_FLOOR: f64 = 0.05;

/// The residuals a fit minimises.
#[derive(Clone, Copy)]
pub(super) enum Residuals<'a> {
    /// `|p − c| − r`
    Geometric,
    /// Along each point's ray from the scanner origin ([`sight_residual`]), with the rays
    /// (one per point, [`rays`]).
    AlongRays(&'a Point3<f64>, &'a Rays),
}

/// Each point's ray from the scanner, as columns: its unit direction `u` and the point's
/// distance along it `s = (p − o)·u`, which do not change while a fit moves the sphere.
/// (Columns, so that a pass computes the residuals of several points at a time.)
pub(super) struct Rays {
    ux: Vec<f64>,
    uy: Vec<f64>,
    uz: Vec<f64>,
    s: Vec<f64>,
}

/// The ray of each point from `o` (a zero direction for a point at `o`).
pub(super) fn rays(pts: &[Point3<f64>], o: &Point3<f64>) -> Rays {
    let n = pts.len();
    let mut rays = Rays {
        ux: vec![0.0; n],
        uy: vec![0.0; n],
        uz: vec![0.0; n],
        s: vec![0.0; n],
    };
    let columns = rays
        .ux
        .chunks_mut(CHUNK)
        .zip(rays.uy.chunks_mut(CHUNK))
        .zip(rays.uz.chunks_mut(CHUNK))
        .zip(rays.s.chunks_mut(CHUNK));
    for (pts, (((ux, uy), uz), s)) in pts.chunks(CHUNK).zip(columns) {
        // (as columns, for the steps of `try_normalize` and the dot product to run several
        // points at a time)
        let d = offsets(pts, o);
        for k in 0..ux.len().min(CHUNK) {
            let v = Vector3::new(d[0][k], d[1][k], d[2][k]);
            let norm = v.norm();
            // (try_normalize(0.0): None where the norm is not above 0)
            let u = if norm <= 0.0 {
                Vector3::zeros()
            } else {
                v / norm
            };
            (ux[k], uy[k], uz[k], s[k]) = (u.x, u.y, u.z, v.dot(&u));
        }
    }
    rays
}

/// The sums of the normal equations, accumulated entry by entry (the upper triangle of the
/// symmetric JᵀJ; with the radius known, only the centre's 3×3 block and three entries of Jᵀr:
/// the others stay zero).
#[derive(Default)]
struct Sums {
    jtj: [f64; 10],
    jtr: [f64; 4],
    f: f64,
}

impl Sums {
    #[inline]
    fn add(&mut self, res: f64, g: &Vector4<f64>, free: bool) {
        self.add_parts(res, [g.x, g.y, g.z, g.w], free);
    }

    #[inline]
    fn add_parts(&mut self, res: f64, [a, b, c, d]: [f64; 4], free: bool) {
        let m = &mut self.jtj;
        m[0] += a * a;
        m[1] += a * b;
        m[2] += a * c;
        m[3] += b * b;
        m[4] += b * c;
        m[5] += c * c;
        self.jtr[0] += a * res;
        self.jtr[1] += b * res;
        self.jtr[2] += c * res;
        if free {
            m[6] += a * d;
            m[7] += b * d;
            m[8] += c * d;
            m[9] += d * d;
            self.jtr[3] += d * res;
        }
        self.f += res * res;
    }

    fn finish(&self) -> (f64, Matrix4<f64>, Vector4<f64>) {
        let m = &self.jtj;
        let jtj = Matrix4::new(
            m[0], m[1], m[2], m[6], //
            m[1], m[3], m[4], m[7], //
            m[2], m[4], m[5], m[8], //
            m[6], m[7], m[8], m[9],
        );
        (self.f, jtj, Vector4::from(self.jtr))
    }
}

/// How many points a pass computes at a time (as columns, without a branch) before it adds
/// them up or keeps some of them, in their order.
pub(super) const CHUNK: usize = 64;

/// `p − o` of each of (at most [`CHUNK`]) points, as three columns: what a pass computing
/// several points at a time reads.
#[inline]
pub(super) fn offsets(pts: &[Point3<f64>], o: &Point3<f64>) -> [[f64; CHUNK]; 3] {
    let mut d = [[0.0; CHUNK]; 3];
    for (k, p) in pts.iter().enumerate().take(CHUNK) {
        (d[0][k], d[1][k], d[2][k]) = (p.x - o.x, p.y - o.y, p.z - o.z);
    }
    d
}

/// One chunk's residuals along the rays and their gradients, and each ray's cos² of incidence.
struct Chunk {
    res: [f64; CHUNK],
    g: [[f64; CHUNK]; 4],
    cos2: [f64; CHUNK],
}

impl Chunk {
    /// The residuals of the rays `at` (at most [`CHUNK`] of them) on the sphere (o + `oc`, `r`).
    /// Every operation is the one the formulas below name, in their order: the same numbers
    /// as one point at a time, computed several at a time (the loop has no branch).
    #[inline]
    fn compute(&mut self, rays: &Rays, at: std::ops::Range<usize>, oc: &Vector3<f64>, r: f64) {
        let (ux, uy, uz, s) = (
            &rays.ux[at.clone()],
            &rays.uy[at.clone()],
            &rays.uz[at.clone()],
            &rays.s[at],
        );
        let n = ux.len().min(CHUNK);
        let (ux, uy, uz, s) = (&ux[..n], &uy[..n], &uz[..n], &s[..n]);
        let r2 = r * r;
        let [gx, gy, gz, gw] = &mut self.g;
        for k in 0..n {
            // t_hit = u·(c − o) − √(r² − b²); ∂/∂c = u + w / (r cos θ), ∂/∂r = −1 / cos θ
            // with w = (c − o) − (u·(c − o)) u, the ray's closest approach to c
            let t_mid = ux[k] * oc.x + uy[k] * oc.y + uz[k] * oc.z;
            let (wx, wy, wz) = (
                oc.x - ux[k] * t_mid,
                oc.y - uy[k] * t_mid,
                oc.z - uz[k] * t_mid,
            );
            let cos2 = 1.0 - (wx * wx + wy * wy + wz * wz) / r2;
            let cos = cos2.sqrt();
            let rc = r * cos;
            gx[k] = ux[k] + wx / rc;
            gy[k] = uy[k] + wy / rc;
            gz[k] = uz[k] + wz / rc;
            gw[k] = -1.0 / cos;
            self.res[k] = t_mid - rc - s[k];
            self.cos2[k] = cos2;
        }
    }
}

/// A least-squares solution: centre, radius, and the cost and JᵀJ there.
pub(super) struct Solution {
    pub(super) center: Point3<f64>,
    pub(super) radius: f64,
    pub(super) cost: f64,
    pub(super) jtj: Matrix4<f64>,
}

/// `|p − c| − r` and its gradient in (c, r); None at the centre itself.
pub(super) fn geometric_residual(
    p: &Point3<f64>,
    c: &Point3<f64>,
    r: f64,
) -> Option<(f64, Vector4<f64>)> {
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
pub(super) fn normal_equations(
    pts: &[Point3<f64>],
    c: &Point3<f64>,
    r: f64,
    free: bool,
    residuals: Residuals,
) -> (f64, Matrix4<f64>, Vector4<f64>) {
    let mut sums = Sums::default();
    match residuals {
        Residuals::Geometric => {
            for p in pts {
                if let Some((res, g)) = geometric_residual(p, c, r) {
                    sums.add(res, &g, free);
                }
            }
        }
        Residuals::AlongRays(o, rays) => {
            let oc = c - o;
            let floor2 = RAY_COS_FLOOR * RAY_COS_FLOOR;
            let mut chunk = Chunk {
                res: [0.0; CHUNK],
                g: [[0.0; CHUNK]; 4],
                cos2: [0.0; CHUNK],
            };
            for (i, pts) in pts.chunks(CHUNK).enumerate() {
                let start = i * CHUNK;
                chunk.compute(rays, start..start + pts.len(), &oc, r);
                for (k, p) in pts.iter().enumerate() {
                    if chunk.cos2[k] < floor2 {
                        // the ray grazes or misses this trial sphere: the point's distance to
                        // it (so that a sphere cannot escape its points by letting their rays
                        // miss)
                        if let Some((res, g)) = geometric_residual(p, c, r) {
                            sums.add(res, &g, free);
                        }
                    } else {
                        let g = &chunk.g;
                        sums.add_parts(chunk.res[k], [g[0][k], g[1][k], g[2][k], g[3][k]], free);
                    }
                }
            }
        }
    }
    sums.finish()
}

/// Levenberg–Marquardt on the residuals of [`normal_equations`]; `free`: the radius is
/// estimated too.
pub(super) fn lm(
    pts: &[Point3<f64>],
    c0: Point3<f64>,
    r0: f64,
    free: bool,
    origin: Option<&Point3<f64>>,
) -> Solution {
    let rays = origin.map(|o| rays(pts, o));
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
pub(super) fn lm_known_radius(
    pts: &[Point3<f64>],
    r: f64,
    c0: Point3<f64>,
    origin: Option<&Point3<f64>>,
) -> Point3<f64> {
    lm(pts, c0, r, false, origin).center
}

pub(super) fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    *m
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A noisy cap seen from the origin, some points whose rays miss the trial spheres, and a
    /// point at the origin itself (a zero ray): `n` points, not a multiple of [`CHUNK`].
    fn scene(n: usize) -> (Vec<Point3<f64>>, Point3<f64>) {
        let (c, r) = (Point3::new(10.0, -5.0, 400.0), 12.7);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut pts: Vec<Point3<f64>> = (0..n)
            .map(|k| {
                if k % 97 == 3 {
                    // off the sphere, beside it
                    return c + Vector3::new(
                        rng.random_range(15.0..40.0),
                        rng.random_range(-30.0..30.0),
                        0.0,
                    );
                }
                let d = loop {
                    let v = Vector3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..0.0),
                    );
                    if v.norm() > 0.1 && v.norm() <= 1.0 {
                        break v.normalize();
                    }
                };
                c + d * (r + rng.random_range(-0.05..0.05))
            })
            .collect();
        pts[17] = Point3::origin();
        (pts, c)
    }

    /// The residuals along the rays one point at a time, as the chunked pass replaced them.
    fn one_at_a_time(
        pts: &[Point3<f64>],
        o: &Point3<f64>,
        c: &Point3<f64>,
        r: f64,
        free: bool,
    ) -> (f64, Matrix4<f64>, Vector4<f64>) {
        let mut sums = Sums::default();
        let oc = c - o;
        for p in pts {
            let u = (p - o).try_normalize(0.0).unwrap_or_else(Vector3::zeros);
            let s = (p - o).dot(&u);
            let t_mid = u.dot(&oc);
            let w = oc - u * t_mid;
            let cos2 = 1.0 - w.norm_squared() / (r * r);
            if cos2 < RAY_COS_FLOOR * RAY_COS_FLOOR {
                if let Some((res, g)) = geometric_residual(p, c, r) {
                    sums.add(res, &g, free);
                }
            } else {
                let cos = cos2.sqrt();
                let gc = u + w / (r * cos);
                let g = Vector4::new(gc.x, gc.y, gc.z, -1.0 / cos);
                sums.add(t_mid - r * cos - s, &g, free);
            }
        }
        sums.finish()
    }

    #[test]
    fn the_chunked_pass_along_the_rays_is_the_one_point_at_a_time_pass_bit_for_bit() {
        let (pts, c) = scene(1000 + 37);
        let o = Point3::origin();
        let rays = rays(&pts, &o);
        let mut grazing = 0;
        for (dc, r) in [
            (Vector3::zeros(), 12.7),
            (Vector3::new(0.3, -0.2, 0.5), 12.7),
            (Vector3::new(-2.0, 1.0, -3.0), 13.1),
        ] {
            let trial = c + dc;
            grazing += pts
                .iter()
                .filter(|p| {
                    let u = (*p - o).try_normalize(0.0).unwrap_or_else(Vector3::zeros);
                    let w = (trial - o) - u * u.dot(&(trial - o));
                    1.0 - w.norm_squared() / (r * r) < RAY_COS_FLOOR * RAY_COS_FLOOR
                })
                .count();
            for free in [false, true] {
                let got = normal_equations(&pts, &trial, r, free, Residuals::AlongRays(&o, &rays));
                let want = one_at_a_time(&pts, &o, &trial, r, free);
                assert_eq!(got.0.to_bits(), want.0.to_bits(), "cost, free {free}");
                for (a, b) in got.1.iter().zip(want.1.iter()) {
                    assert_eq!(a.to_bits(), b.to_bits(), "JᵀJ, free {free}");
                }
                for (a, b) in got.2.iter().zip(want.2.iter()) {
                    assert_eq!(a.to_bits(), b.to_bits(), "Jᵀr, free {free}");
                }
            }
        }
        // (both kinds of point were there: rays that hit and rays that graze or miss)
        assert!(grazing > 3 * 10, "{grazing}");
        // the ray of each point: its direction and the distance along it, a zero ray at o
        for (k, p) in pts.iter().enumerate() {
            let u = (p - o).try_normalize(0.0).unwrap_or_else(Vector3::zeros);
            let got = (rays.ux[k], rays.uy[k], rays.uz[k], rays.s[k]);
            assert_eq!(got, (u.x, u.y, u.z, (p - o).dot(&u)), "ray {k}");
        }
        assert_eq!((rays.ux[17], rays.s[17]), (0.0, 0.0));
    }
}
