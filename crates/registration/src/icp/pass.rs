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
    /// `prev` holds each source point's correspondence from the last pass (or `NO_MATCH`).
    /// If that target point is still within `max_distance` of the moved source point, at
    /// distance d, the nearest target point is within d too, so the bounded query is run with
    /// the bound d: the same exact answer from a much smaller ball.
    pub(super) fn pass(
        &self,
        transform: &Isometry3<f64>,
        max_distance: f64,
        prev: &mut [u32],
    ) -> Pass {
        let centre = transform * centroid(self.source);
        let point_to_plane = self.normals.is_some();
        let max_sq = max_distance * max_distance;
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
                    let Some(nb) = self.nearest(&p, *prev, max_sq) else {
                        *prev = NO_MATCH;
                        continue;
                    };
                    *prev = nb.index as u32;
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

    /// The nearest target point within `max_sq` of `p` (squared mm); `prev`, the last pass's
    /// correspondence, bounds the query when it is still within reach.
    #[inline]
    fn nearest(&self, p: &Point3<f64>, prev: u32, max_sq: f64) -> Option<Neighbour> {
        let mut found = None;
        if prev != NO_MATCH {
            let d_sq = (self.target[prev as usize] - p).norm_squared();
            if d_sq <= max_sq {
                // slack for rounding differences with the tree's distance
                let bound = (d_sq * (1.0 + 1e-9) + 1e-300).min(max_sq);
                found = self.tree.nearest_within_sq(p, bound);
            }
        }
        if found.is_none() {
            found = self.tree.nearest_within_sq(p, max_sq);
        }
        found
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
