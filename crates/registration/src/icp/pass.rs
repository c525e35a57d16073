//! One ICP pass: correspondences found in parallel chunks (kd-tree, robust weights), and the
//! point-to-point (closed form) or point-to-plane (linearised) update from them.
use nalgebra::{
    Isometry3, Matrix3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6,
};
use rayon::prelude::*;

use super::{IcpError, IcpOptions, RobustKernel};
use crate::kdtree::{KdTree, Neighbour};

/// An error unless the pass found enough correspondences for its update (at least
/// `min_correspondences`, and 6 for point-to-plane, 3 for point-to-point).
pub(super) fn check_count(
    pass: &Pass,
    opts: &IcpOptions,
    max_distance: f64,
) -> Result<(), IcpError> {
    let needed = opts
        .min_correspondences
        .max(if pass.point_to_plane { 6 } else { 3 });
    if pass.count < needed {
        return Err(IcpError::TooFewCorrespondences {
            found: pass.count,
            needed,
            max_distance,
        });
    }
    Ok(())
}

pub(super) struct Ctx<'a> {
    pub(super) source: &'a [Point3<f64>],
    pub(super) target: &'a [Point3<f64>],
    pub(super) tree: &'a KdTree,
    pub(super) normals: Option<&'a [Vector3<f64>]>,
    pub(super) kernel: RobustKernel,
}

/// Sums over one correspondence pass. Coordinates in the sums are relative to `centre` (the
/// centroid of the moved source) for conditioning.
#[derive(Clone)]
pub(super) struct Pass {
    pub(super) point_to_plane: bool,
    pub(super) centre: Point3<f64>,
    pub(super) count: usize,
    pub(super) sum_d2: f64,
    // point-to-plane normal equations (JᵀWJ, JᵀWr), J = [(p − c) × n; n]
    pub(super) jtj: Matrix6<f64>,
    pub(super) jtr: Vector6<f64>,
    // point-to-point weighted moments
    pub(super) w: f64,
    pub(super) sp: Vector3<f64>,
    pub(super) sq: Vector3<f64>,
    pub(super) spq: Matrix3<f64>,
}

impl Pass {
    pub(super) fn zero(point_to_plane: bool, centre: Point3<f64>) -> Self {
        Self {
            point_to_plane,
            centre,
            count: 0,
            sum_d2: 0.0,
            jtj: Matrix6::zeros(),
            jtr: Vector6::zeros(),
            w: 0.0,
            sp: Vector3::zeros(),
            sq: Vector3::zeros(),
            spq: Matrix3::zeros(),
        }
    }

    pub(super) fn add(&mut self, o: &Pass) {
        self.count += o.count;
        self.sum_d2 += o.sum_d2;
        self.jtj += o.jtj;
        self.jtr += o.jtr;
        self.w += o.w;
        self.sp += o.sp;
        self.sq += o.sq;
        self.spq += o.spq;
    }

    pub(super) fn rmse(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            (self.sum_d2 / self.count as f64).sqrt()
        }
    }

    pub(super) fn fitness(&self, n: usize) -> f64 {
        self.count as f64 / n as f64
    }
}

pub(super) const CHUNK: usize = 2048;
pub(super) const NO_MATCH: u32 = u32::MAX;

/// What a source point's last query found, so that a later pass can tell without a query that
/// its nearest target point has not changed (Greenspan & Yurick 2003's cached
/// correspondences, exact by the triangle inequality): where the point was (`at`), the nearest
/// target point then (`first`, at distance `d1`) and the second (`second`), and `d2`, a lower
/// bound on how far every target point but `first` was from `at` (the second's distance, or
/// the query's bound when it found no second).
#[derive(Clone, Copy, Debug)]
pub(super) struct Match {
    at: Point3<f64>,
    first: u32,
    second: u32,
    d1: f64,
    d2: f64,
}

impl Match {
    /// Nothing known: the next pass queries.
    pub(super) fn unknown() -> Match {
        Match {
            at: Point3::origin(),
            first: NO_MATCH,
            second: NO_MATCH,
            d1: f64::INFINITY,
            d2: f64::NEG_INFINITY,
        }
    }
}

/// Adds a point-to-plane row `j = (pc × n, n)` with weight `w` and residual `r` to the packed
/// upper triangle of `JᵀWJ` and to `JᵀWr`.
#[inline]
fn add_plane_row(
    jtj: &mut [f64; 21],
    jtr: &mut Vector6<f64>,
    a: &Vector3<f64>,
    n: &Vector3<f64>,
    w: f64,
    r: f64,
) {
    let j = [a.x, a.y, a.z, n.x, n.y, n.z];
    let mut k = 0;
    for row in 0..6 {
        let wj = w * j[row];
        for jc in &j[row..] {
            jtj[k] += wj * jc;
            k += 1;
        }
        jtr[row] += wj * r;
    }
}

impl Ctx<'_> {
    /// One correspondence pass at `transform` with bounded nearest-neighbour queries.
    ///
    /// `prev` holds what each source point's last query found ([`Match`]): where the point has
    /// not moved far enough for another target point to come nearer, there is no query.
    pub(super) fn pass(
        &self,
        transform: &Isometry3<f64>,
        max_distance: f64,
        prev: &mut [Match],
    ) -> Pass {
        let centre = transform * centroid(self.source);
        let point_to_plane = self.normals.is_some();
        // Fixed chunks, collected in order, then summed serially: reproducible bit for bit.
        let parts: Vec<Pass> = self
            .source
            .par_chunks(CHUNK)
            .zip(prev.par_chunks_mut(CHUNK))
            .map(|(chunk, prev)| {
                let mut acc = Pass::zero(point_to_plane, centre);
                let mut jtj = [0.0f64; 21];
                for (s, prev) in chunk.iter().zip(prev.iter_mut()) {
                    let p = transform * s;
                    let Some(nb) = self.nearest(&p, prev, max_distance) else {
                        continue;
                    };
                    acc.count += 1;
                    acc.sum_d2 += nb.distance_sq;
                    let q = self.target[nb.index];
                    let pc = p - centre;
                    match self.normals {
                        Some(normals) => {
                            let n = normals[nb.index];
                            let r = (p - q).dot(&n);
                            let w = self.kernel.weight(r, max_distance);
                            if w == 0.0 {
                                continue;
                            }
                            add_plane_row(&mut jtj, &mut acc.jtr, &pc.cross(&n), &n, w, r);
                        }
                        None => {
                            let w = self.kernel.weight(nb.distance_sq.sqrt(), max_distance);
                            if w == 0.0 {
                                continue;
                            }
                            let qc = q - centre;
                            acc.w += w;
                            acc.sp += w * pc;
                            acc.sq += w * qc;
                            acc.spq += (w * pc) * qc.transpose();
                        }
                    }
                }
                let mut k = 0;
                for row in 0..6 {
                    for col in row..6 {
                        acc.jtj[(row, col)] = jtj[k];
                        acc.jtj[(col, row)] = jtj[k];
                        k += 1;
                    }
                }
                acc
            })
            .collect();
        let mut total = Pass::zero(point_to_plane, centre);
        for p in &parts {
            total.add(p);
        }
        total
    }

    /// The nearest target point within `max_distance` of `p`, from `m` when the point has not
    /// moved far enough since its last query, else by a query of the two nearest (which `m`
    /// then records).
    #[inline]
    fn nearest(&self, p: &Point3<f64>, m: &mut Match, max_distance: f64) -> Option<Neighbour> {
        let delta = (p - m.at).norm();
        if m.first != NO_MATCH {
            // every other target point is at least d2 − δ from p, `first` at most d1 + δ
            if m.d1 + delta < m.d2 - delta {
                let d_sq = (self.target[m.first as usize] - p).norm_squared();
                return (d_sq <= max_distance * max_distance).then_some(Neighbour {
                    index: m.first as usize,
                    distance_sq: d_sq,
                });
            }
        } else if m.d2 - delta > max_distance {
            // nothing was within d2 of where the point was: nothing is within reach now
            return None;
        }
        let max_sq = max_distance * max_distance;
        // the two target points known from the last query bound the ball holding the two nearest
        let known = |i: u32| (i != NO_MATCH).then(|| (self.target[i as usize] - p).norm_squared());
        let bound = match (known(m.first), known(m.second)) {
            (Some(a), Some(b)) => (a.max(b) * (1.0 + 1e-9) + 1e-300).min(max_sq),
            _ => max_sq,
        };
        let (mut first, mut second) = self.tree.two_nearest_within_sq(p, bound);
        if second.is_none() && bound < max_sq {
            (first, second) = self.tree.two_nearest_within_sq(p, max_sq);
        }
        *m = Match {
            at: *p,
            first: first.map_or(NO_MATCH, |n| n.index as u32),
            second: second.map_or(NO_MATCH, |n| n.index as u32),
            d1: first.map_or(f64::INFINITY, |n| n.distance_sq.sqrt()),
            d2: second.map_or(max_distance, |n| n.distance_sq.sqrt()),
        };
        first
    }

    /// The increment (applied on the left of the current transform).
    pub(super) fn solve(&self, pass: &Pass) -> Option<Isometry3<f64>> {
        let c = pass.centre;
        if pass.point_to_plane {
            // Gauss–Newton on r_i(x) = ((R(ω)(p−c) + c + t − q)·n), linearised at x = 0.
            if pass.jtj.amax() == 0.0 {
                return None; // no correspondence carried information (e.g. all normals zero)
            }
            let rhs = -pass.jtr;
            let x = match pass.jtj.cholesky() {
                Some(ch) => ch.solve(&rhs),
                None => {
                    // Rank-deficient (e.g. a plane slides on itself): minimum-norm solution.
                    let svd = pass.jtj.svd(true, true);
                    let tol = svd.singular_values.max() * 1e-12;
                    svd.solve(&rhs, tol).ok()?
                }
            };
            if !x.iter().all(|v| v.is_finite()) {
                return None;
            }
            let rot = UnitQuaternion::from_scaled_axis(Vector3::new(x[0], x[1], x[2]));
            let t = Vector3::new(x[3], x[4], x[5]);
            Some(about_centre(rot, t, &c))
        } else {
            // Weighted Kabsch (Umeyama without scale) in coordinates relative to c.
            if pass.w.is_nan() || pass.w <= 0.0 {
                return None;
            }
            let mp = pass.sp / pass.w;
            let mq = pass.sq / pass.w;
            let h = pass.spq - pass.w * mp * mq.transpose();
            let svd = h.svd(true, true);
            let (u, v_t) = (svd.u?, svd.v_t?);
            let v = v_t.transpose();
            let mut d = Matrix3::identity();
            if (v * u.transpose()).determinant() < 0.0 {
                d[(2, 2)] = -1.0;
            }
            let r = v * d * u.transpose();
            if !r.iter().all(|v| v.is_finite()) {
                return None;
            }
            let rot = UnitQuaternion::from_matrix(&r);
            let t = mq - rot * mp;
            Some(about_centre(rot, t, &c))
        }
    }
}

/// p ↦ rot·(p − c) + c + t as an isometry.
pub(super) fn about_centre(
    rot: UnitQuaternion<f64>,
    t: Vector3<f64>,
    c: &Point3<f64>,
) -> Isometry3<f64> {
    let tr = c.coords + t - rot * c.coords;
    Isometry3::from_parts(Translation3::from(tr), rot)
}

pub(super) fn centroid(points: &[Point3<f64>]) -> Point3<f64> {
    let s = points.iter().fold(Vector3::zeros(), |s, p| s + p.coords);
    Point3::from(s / points.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Passes that reuse what earlier queries found ([`Match`]) find the same nearest target
    /// points as fresh queries, over moves from large (a stage's start) to tiny (its end), a
    /// bound that shrinks and one that grows, and source points that leave and re-enter reach.
    #[test]
    fn cached_correspondences_are_the_fresh_queries_answers() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        // a wavy sheet sampled at ~0.5 mm, and a source of points near it and some far away
        let target: Vec<Point3<f64>> = (0..6000)
            .map(|_| {
                let (x, y): (f64, f64) =
                    (rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0));
                Point3::new(x, y, 2.0 * (0.3 * x).sin() * (0.2 * y).cos())
            })
            .collect();
        let source: Vec<Point3<f64>> = (0..3000)
            .map(|k| {
                let (x, y): (f64, f64) =
                    (rng.random_range(-25.0..25.0), rng.random_range(-25.0..25.0));
                let off = if k % 10 == 0 {
                    6.0
                } else {
                    rng.random_range(-0.3..0.3)
                };
                Point3::new(x, y, 2.0 * (0.3 * x).sin() * (0.2 * y).cos() + off)
            })
            .collect();
        let tree = KdTree::new(&target);
        let normals: Vec<Vector3<f64>> = target.iter().map(|_| Vector3::z()).collect();
        let ctx = Ctx {
            source: &source,
            target: &target,
            tree: &tree,
            normals: Some(&normals),
            kernel: RobustKernel::L2,
        };
        let mut cached = vec![Match::unknown(); source.len()];
        let mut pose = Isometry3::translation(1.5, -0.8, 0.4);
        // (turn, shift along z, bound): the last but two brings the far points (6 mm off the
        // sheet, unmatched at 2 mm) within 1 mm of it
        let steps = [
            (0.3, 0.0, 4.0),
            (0.1, 0.0, 4.0),
            (1e-2, 0.0, 2.0),
            (1e-3, 0.0, 2.0),
            (1e-5, 0.0, 1.0),
            (1e-7, 0.0, 1.0),
            (0.05, 0.0, 2.0),
            (1e-4, 0.0, 0.5),
            (0.0, 0.0, 2.0),
            (0.0, -5.8, 1.0),
            (1e-6, 0.0, 1.0),
            (0.0, 0.0, 1.0),
        ];
        let mut reused = 0;
        for &(step, dz, max_distance) in &steps {
            let axis = Vector3::new(rng.random(), rng.random(), rng.random::<f64>()).normalize();
            pose = Isometry3::new(axis * (0.02 * step) + Vector3::z() * dz, axis * step) * pose;
            let before: Vec<Point3<f64>> = cached.iter().map(|m| m.at).collect();
            let a = ctx.pass(&pose, max_distance, &mut cached);
            let mut fresh = vec![Match::unknown(); source.len()];
            let b = ctx.pass(&pose, max_distance, &mut fresh);
            reused += cached
                .iter()
                .zip(&before)
                .filter(|(m, at)| m.at == **at)
                .count();
            assert_eq!(a.count, b.count, "step {step}");
            for (i, (m, f)) in cached.iter().zip(&fresh).enumerate() {
                let p = pose * source[i];
                let within =
                    |k: u32| k != NO_MATCH && (target[k as usize] - p).norm() <= max_distance;
                assert_eq!(within(m.first), within(f.first), "point {i}, step {step}");
                if within(f.first) {
                    assert_eq!(m.first, f.first, "point {i}, step {step}");
                }
            }
            assert!((a.sum_d2 - b.sum_d2).abs() <= 1e-12 * b.sum_d2.max(1.0));
            assert!((a.jtj - b.jtj).amax() <= 1e-12 * b.jtj.amax().max(1.0));
        }
        // the small steps reused most correspondences (what makes the passes fast)
        assert!(reused > 3 * source.len(), "{reused}");
    }
}
