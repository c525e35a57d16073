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
    AlongRays(&'a Point3<f64>, &'a [Ray]),
}

/// A point's ray from the scanner: its unit direction `u` and the point's distance along it
/// `s = (p − o)·u`, which do not change while a fit moves the sphere.
#[derive(Clone, Copy)]
pub(super) struct Ray {
    u: Vector3<f64>,
    s: f64,
}

/// The ray of each point from `o` (a zero direction for a point at `o`).
pub(super) fn rays(pts: &[Point3<f64>], o: &Point3<f64>) -> Vec<Ray> {
    pts.iter()
        .map(|p| {
            let u = (p - o).try_normalize(0.0).unwrap_or_else(Vector3::zeros);
            Ray {
                u,
                s: (p - o).dot(&u),
            }
        })
        .collect()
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
        let (a, b, c) = (g.x, g.y, g.z);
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
            let d = g.w;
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
            for (p, ray) in pts.iter().zip(rays) {
                // t_hit = u·(c − o) − √(r² − b²); ∂/∂c = u + w / (r cos θ), ∂/∂r = −1 / cos θ
                // with w = (c − o) − (u·(c − o)) u, the ray's closest approach to c
                let u = ray.u;
                let t_mid = u.dot(&oc);
                let w = oc - u * t_mid;
                let cos2 = 1.0 - w.norm_squared() / (r * r);
                if cos2 < RAY_COS_FLOOR * RAY_COS_FLOOR {
                    // the ray grazes or misses this trial sphere: the point's distance to it
                    // (so that a sphere cannot escape its points by letting their rays miss)
                    if let Some((res, g)) = geometric_residual(p, c, r) {
                        sums.add(res, &g, free);
                    }
                } else {
                    let cos = cos2.sqrt();
                    let gc = u + w / (r * cos);
                    let g = Vector4::new(gc.x, gc.y, gc.z, -1.0 / cos);
                    sums.add(t_mid - r * cos - ray.s, &g, free);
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
