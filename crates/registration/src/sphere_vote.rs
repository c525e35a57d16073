//! Candidate centres of spheres of a known radius by normal voting (a Hough transform along the
//! normals), used by [`crate::sphere`].
//!
//! 1. The cloud is thinned to one point per voxel (the centroid of its points, voxel side
//!    `voxel`): the cost after this pass depends on the surface area in view, not on the number
//!    of points, and every surface gets the same weight whatever its sampling density.
//! 2. Each voxel point gets a PCA normal from the voxel points in its 3×3×3 voxel neighbourhood
//!    (5×5×5 when those lie on a line, as on the rings of a LiDAR), oriented towards the
//!    scanner.
//! 3. Each one votes for the centre `p − r·n` (behind the visible surface) in a sparse hash
//!    accumulator of cell `cell`. Points seen at grazing incidence (the sign of the normal is
//!    uncertain) do not vote.
//! 4. Peaks: cells ranked by the votes in their 3×3×3 block, kept greedily at least `r` apart;
//!    each peak's centre is the mean of the votes in its block.
//!
//! A sphere of radius r concentrates the votes of its whole visible cap in one block, a plane
//! spreads them over an offset plane, a cylinder over a line or a tube: the sphere's peak holds
//! its cap area / voxel², the others a block's cross-section / voxel², whatever the support
//! fraction. Deterministic (no sampling).

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

use crate::normals::smallest_eigenvector;

/// Multiplicative hash of the packed voxel key (keys are already well spread integers).
#[derive(Default)]
pub(crate) struct KeyHasher(u64);

impl Hasher for KeyHasher {
    #[inline]
    fn finish(&self) -> u64 {
        self.0
    }
    #[inline]
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0.rotate_left(5) ^ b as u64).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
        }
    }
    #[inline]
    fn write_u64(&mut self, k: u64) {
        let x = (k ^ (k >> 29)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        self.0 = x ^ (x >> 32);
    }
}

pub(crate) type KeyMap<V> = HashMap<u64, V, BuildHasherDefault<KeyHasher>>;

const BIAS: i64 = 1 << 20;
const MASK: i64 = (1 << 21) - 1;

/// Packs a cell index (each component within ±2²⁰) into a u64; None outside.
#[inline]
pub(crate) fn pack(i: i64, j: i64, k: i64) -> Option<u64> {
    // a range test, not `abs()`: a huge coordinate saturates to i64::MIN, whose abs overflows
    let inside = |v: i64| -BIAS < v && v < BIAS;
    if !(inside(i) && inside(j) && inside(k)) {
        return None;
    }
    Some(
        (((i + BIAS) & MASK) as u64) << 42
            | (((j + BIAS) & MASK) as u64) << 21
            | ((k + BIAS) & MASK) as u64,
    )
}

#[inline]
fn cell_of(p: &Point3<f64>, inv: f64) -> (i64, i64, i64) {
    (
        floor_i64(p.x * inv),
        floor_i64(p.y * inv),
        floor_i64(p.z * inv),
    )
}

/// `x.floor() as i64`, exactly (NaN 0, saturating), without the call to libm's `floor` the
/// baseline x86-64 target makes for it: the truncation, one less where it rounded up.
#[inline]
fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    t.saturating_sub(i64::from((t as f64) > x))
}

/// A peak of the accumulator.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Candidate {
    pub center: Point3<f64>,
    /// Votes in the peak's 3×3×3 block.
    pub votes: usize,
}

/// Settings of [`vote_candidates`]; lengths in mm.
pub(crate) struct VoteSettings {
    pub radius: f64,
    pub origin: Point3<f64>,
    pub voxel: f64,
    pub cell: f64,
    pub max_candidates: usize,
    /// At most this many points take part (a regular stride beyond).
    pub max_points: usize,
}

/// One point per voxel: centroids of the (finite) points, and the voxel index of each.
pub(crate) struct Thinned {
    pub points: Vec<Point3<f64>>,
    pub keys: KeyMap<u32>,
    pub inv: f64,
    /// The scan's noise along the line of sight: median over voxels holding at least 8
    /// points on a surface (not a line) seen at no more than ~72° incidence of the RMS
    /// distance of their points to their plane divided by the cosine of the incidence (mm; an
    /// upper bound where surfaces curve within a voxel). None with fewer than 30 such voxels.
    pub noise_floor: Option<f64>,
}

/// Per voxel: first point, sums of (p − first) and of its outer product, count.
struct VoxelSums {
    first: Vector3<f64>,
    s: Vector3<f64>,
    ss: [f64; 6],
    n: u32,
}

/// The scan's surface noise along the line of sight: the median over voxels of at least 8
/// points on a plane seen not too obliquely of their spread across the plane / cos(incidence);
/// `None` with fewer than 30 such voxels.
fn noise_floor(sums: &[VoxelSums], origin: &Point3<f64>) -> Option<f64> {
    let mut spreads: Vec<f64> = Vec::new();
    for v in sums {
        if v.n < 8 {
            continue;
        }
        let n = v.n as f64;
        let m = v.s / n;
        let ss = v.ss;
        let c = Matrix3::new(
            ss[0] / n - m.x * m.x,
            ss[1] / n - m.x * m.y,
            ss[2] / n - m.x * m.z,
            ss[1] / n - m.x * m.y,
            ss[3] / n - m.y * m.y,
            ss[4] / n - m.y * m.z,
            ss[2] / n - m.x * m.z,
            ss[4] / n - m.y * m.z,
            ss[5] / n - m.z * m.z,
        );
        if let Some((nrm, planarity)) = pca_of(&c) {
            let sight = origin - Point3::from(v.first + m);
            let cos = nrm.dot(&sight).abs() / sight.norm().max(1e-300);
            if planarity >= 0.1 && cos >= 0.3 {
                spreads.push((nrm.transpose() * c * nrm)[(0, 0)].max(0.0).sqrt() / cos);
            }
        }
    }
    if spreads.len() >= 30 {
        let mid = spreads.len() / 2;
        let (_, m, _) = spreads.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
        Some(*m)
    } else {
        None
    }
}

/// The cloud thinned to one point per voxel (the centroid of at most `max_points` points taken
/// evenly), with the voxels' keys and the surface noise measured on the way.
pub(crate) fn thin(
    points: &[Point3<f64>],
    voxel: f64,
    max_points: usize,
    origin: &Point3<f64>,
) -> Thinned {
    let inv = 1.0 / voxel;
    let step = points.len().div_ceil(max_points.max(1)).max(1);
    let mut keys: KeyMap<u32> = KeyMap::default();
    keys.reserve((points.len() / step / 8).max(16));
    let mut sums: Vec<VoxelSums> = Vec::new();
    for p in points.iter().step_by(step) {
        if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
            continue;
        }
        let (i, j, k) = cell_of(p, inv);
        let Some(key) = pack(i, j, k) else { continue };
        let next = sums.len() as u32;
        let idx = *keys.entry(key).or_insert(next);
        if idx == next {
            sums.push(VoxelSums {
                first: p.coords,
                s: Vector3::zeros(),
                ss: [0.0; 6],
                n: 1,
            });
        } else {
            let v = &mut sums[idx as usize];
            let d = p.coords - v.first;
            v.s += d;
            v.ss[0] += d.x * d.x;
            v.ss[1] += d.x * d.y;
            v.ss[2] += d.x * d.z;
            v.ss[3] += d.y * d.y;
            v.ss[4] += d.y * d.z;
            v.ss[5] += d.z * d.z;
            v.n += 1;
        }
    }
    let noise_floor = noise_floor(&sums, origin);
    let points = sums
        .into_iter()
        .map(|v| Point3::from(v.first + v.s / v.n as f64))
        .collect();
    Thinned {
        points,
        keys,
        inv,
        noise_floor,
    }
}

impl Thinned {
    /// Indices of the voxel points within `reach` voxels (a (2·reach+1)³ block) of `p`'s voxel.
    fn around(&self, p: &Point3<f64>, reach: i64, out: &mut Vec<usize>) {
        out.clear();
        let (i, j, k) = cell_of(p, self.inv);
        for di in -reach..=reach {
            for dj in -reach..=reach {
                for dk in -reach..=reach {
                    if let Some(key) = pack(i + di, j + dj, k + dk) {
                        if let Some(&idx) = self.keys.get(&key) {
                            out.push(idx as usize);
                        }
                    }
                }
            }
        }
    }
}

/// PCA of the points `pts[idx]`: (unit normal, λ₁/λ₂: planarity against a line); None when
/// undefined.
fn pca(pts: &[Point3<f64>], idx: &[usize]) -> Option<(Vector3<f64>, f64)> {
    if idx.len() < 4 {
        return None;
    }
    let inv_n = 1.0 / idx.len() as f64;
    let mean = idx.iter().fold(Vector3::zeros(), |s, &i| s + pts[i].coords) * inv_n;
    let mut c = Matrix3::zeros();
    for &i in idx {
        let d = pts[i].coords - mean;
        c += d * d.transpose();
    }
    c *= inv_n;
    pca_of(&c)
}

/// Smallest-eigenvalue direction of a covariance and the ratio of its two other eigenvalues.
fn pca_of(c: &Matrix3<f64>) -> Option<(Vector3<f64>, f64)> {
    let n = smallest_eigenvector(c);
    if n == Vector3::zeros() {
        return None;
    }
    // the two largest eigenvalues: the in-plane spread; a line has λ₁ ≪ λ₂
    let l0 = (n.transpose() * c * n)[(0, 0)];
    let tr = c.trace() - l0;
    // product of the other two = sum of the principal 2×2 minors − l0·(their sum)
    let minors = c[(0, 0)] * c[(1, 1)] - c[(0, 1)] * c[(0, 1)] + c[(0, 0)] * c[(2, 2)]
        - c[(0, 2)] * c[(0, 2)]
        + c[(1, 1)] * c[(2, 2)]
        - c[(1, 2)] * c[(1, 2)];
    let det2 = minors - l0 * tr;
    let disc = (tr * tr - 4.0 * det2).max(0.0).sqrt();
    let (l1, l2) = (0.5 * (tr - disc), 0.5 * (tr + disc));
    if l2 <= 0.0 {
        return None;
    }
    Some((n, l1 / l2))
}

/// What the voting found.
pub(crate) struct Votes {
    /// Candidate centres, best first.
    pub candidates: Vec<Candidate>,
    /// [`Thinned::noise_floor`].
    pub noise_floor: Option<f64>,
    /// The voxel-thinned cloud (for a cheap first check of the candidates).
    pub thinned: Vec<Point3<f64>>,
}

/// Each thinned point's vote: the point one radius inside the surface along its normal (turned
/// towards the scanner at `origin`); none for a stray, a line, or a surface seen edge-on.
fn cast_votes(th: &Thinned, origin: &Point3<f64>, r: f64) -> Vec<Point3<f64>> {
    let pts = &th.points;
    // normals and votes, in parallel
    pts.par_iter()
        .map_init(
            || Vec::with_capacity(125),
            |idx, p| {
                th.around(p, 1, idx);
                if idx.len() < 3 {
                    return None; // isolated (a stray): no surface to vote from
                }
                let mut est = pca(pts, idx);
                // points along a line (the rings of a LiDAR): look one voxel further
                if est.is_none_or(|(_, planarity)| planarity < 0.05) {
                    th.around(p, 2, idx);
                    est = pca(pts, idx);
                }
                let (mut n, planarity) = est?;
                if planarity < 0.05 {
                    return None;
                }
                let sight = origin - p;
                let dist = sight.norm();
                if dist == 0.0 {
                    return None;
                }
                let cos = n.dot(&sight) / dist;
                if cos.abs() < 0.1 {
                    return None; // grazing: the side of the surface is uncertain
                }
                if cos < 0.0 {
                    n = -n;
                }
                Some(p - n * r)
            },
        )
        .flatten()
        .collect()
}

/// The vote peaks: cells of side `cell` scored by the votes in their 3×3×3 block, best first,
/// at least 3 votes, at most `max_candidates`, no two within `r`.
fn peaks(votes: &[Point3<f64>], cell: f64, r: f64, max_candidates: usize) -> Vec<Candidate> {
    // accumulator: count and sum per cell
    let inv = 1.0 / cell;
    let mut acc: KeyMap<(u32, Vector3<f64>)> = KeyMap::default();
    acc.reserve(votes.len());
    for v in votes {
        let (i, j, k) = cell_of(v, inv);
        if let Some(key) = pack(i, j, k) {
            let e = acc.entry(key).or_insert((0, Vector3::zeros()));
            e.0 += 1;
            e.1 += v.coords;
        }
    }
    // block scores of the cells with at least 2 votes (a peak has many)
    let mut scored: Vec<(u32, u64, Vector3<f64>)> = Vec::new();
    for (&key, &(n, _)) in &acc {
        if n < 2 {
            continue;
        }
        let (i, j, k) = (
            ((key >> 42) as i64 & MASK) - BIAS,
            ((key >> 21) as i64 & MASK) - BIAS,
            (key as i64 & MASK) - BIAS,
        );
        let mut cnt = 0u32;
        let mut sum = Vector3::zeros();
        for di in -1..=1 {
            for dj in -1..=1 {
                for dk in -1..=1 {
                    if let Some(kk) = pack(i + di, j + dj, k + dk) {
                        if let Some(&(c, sv)) = acc.get(&kk) {
                            cnt += c;
                            sum += sv;
                        }
                    }
                }
            }
        }
        scored.push((cnt, key, sum / cnt as f64));
    }
    // deterministic order: votes, then key
    scored.sort_unstable_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut out: Vec<Candidate> = Vec::new();
    for (cnt, _, c) in scored {
        if out.len() >= max_candidates || cnt < 3 {
            break;
        }
        let c = Point3::from(c);
        if out.iter().all(|x| (x.center - c).norm() > r) {
            out.push(Candidate {
                center: c,
                votes: cnt as usize,
            });
        }
    }
    out
}

/// Candidate centres by normal voting.
pub(crate) fn vote_candidates(points: &[Point3<f64>], s: &VoteSettings) -> Votes {
    let r = s.radius;
    let th = thin(points, s.voxel, s.max_points, &s.origin);
    let pts = &th.points;
    let floor = th.noise_floor;
    if pts.len() < 4 {
        return Votes {
            candidates: Vec::new(),
            noise_floor: floor,
            thinned: th.points,
        };
    }
    let votes = cast_votes(&th, &s.origin, r);
    if votes.is_empty() {
        return Votes {
            candidates: Vec::new(),
            noise_floor: floor,
            thinned: th.points,
        };
    }
    let out = peaks(&votes, s.cell, r, s.max_candidates);
    Votes {
        candidates: out,
        noise_floor: floor,
        thinned: th.points,
    }
}

#[cfg(test)]
mod floor_tests {
    use super::floor_i64;

    #[test]
    fn floor_i64_is_floor_then_cast() {
        let mut xs = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            -1.0 - f64::EPSILON,
            1.0 - f64::EPSILON / 2.0,
            -((1u64 << 52) as f64) - 0.5,
            (1u64 << 53) as f64,
            9.3e18,
            -9.3e18,
            1e300,
            -1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
        ];
        xs.extend((-2000..2000).map(|k| k as f64 * 0.37));
        for x in xs {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
        }
    }
}
