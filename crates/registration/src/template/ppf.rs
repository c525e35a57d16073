//! Detection without a region: point pair features (Drost et al., CVPR 2010).

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;

use super::{TemplateMarker, TemplateOptions};
use crate::kdtree::KdTree;

// ---- detection without a region: point pair features (Drost et al., CVPR 2010) ----

/// Feature quantisation: 12° bins for the three angles and the rotation about the normal.
const N_ANGLE: usize = 15;
const N_ALPHA: usize = 30;
/// Distinct poses refined in turn, strongest vote first, until one passes the checks.
pub(super) const POSES_TRIED: usize = 3;
/// A pair is coplanar when its normals are within ~10° of each other and each within ~10° of
/// perpendicular to the line joining the points.
const COPLANAR_COS: f64 = 0.985;
const COPLANAR_SIN: f64 = 0.17;
/// cos(k · 180° / N_ANGLE) for k = 1 … N_ANGLE − 1 (descending).
static BIN_EDGES: std::sync::LazyLock<[f64; N_ANGLE - 1]> = std::sync::LazyLock::new(|| {
    std::array::from_fn(|k| ((k + 1) as f64 * std::f64::consts::PI / N_ANGLE as f64).cos())
});

/// The model side of point-pair-feature voting, built once per template: its subsampled
/// points and normals and the table from a quantised feature to the model pairs that have it,
/// as (reference id, bin of the angle φ of the pair about the reference normal). The table is
/// dense (one slot a key, `starts[k]..starts[k + 1]` into `entries`): a lookup is two loads.
pub(super) struct PpfModel {
    diam: f64,
    d_step: f64,
    n_dist: usize,
    pts: Vec<Point3<f64>>,
    nrm: Vec<Vector3<f64>>,
    starts: Vec<u32>,
    entries: Vec<(u32, u8)>,
}

impl std::fmt::Debug for PpfModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PpfModel")
            .field("points", &self.pts.len())
            .field("pairs", &self.entries.len())
            .finish()
    }
}

impl PpfModel {
    /// `oriented`: the normals point out of the marker (a mesh, by its winding); otherwise
    /// each model point votes with either sign (a point template has no known outside).
    pub(super) fn new(
        points: &[Point3<f64>],
        normals: &[Vector3<f64>],
        oriented: bool,
        diam: f64,
        sampling: f64,
    ) -> Self {
        let d_step = sampling * diam;
        let idx = voxel_subsample(points, d_step);
        let pts: Vec<Point3<f64>> = idx.iter().map(|&i| points[i]).collect();
        let nrm: Vec<Vector3<f64>> = idx.iter().map(|&i| normals[i]).collect();
        let mut model = Self {
            diam,
            d_step,
            n_dist: (1.0 / sampling).ceil() as usize + 2,
            pts,
            nrm,
            starts: Vec::new(),
            entries: Vec::new(),
        };
        let signs: &[f64] = if oriented { &[1.0] } else { &[1.0, -1.0] };
        let mut pairs: Vec<(u32, u32, u8)> = Vec::new();
        let m = &model;
        for r in 0..m.pts.len() {
            for &sr in signs {
                let nr = m.nrm[r] * sr;
                let to_x = align_to_x(&nr);
                let ref_id = (2 * r + usize::from(sr < 0.0)) as u32;
                for i in 0..m.pts.len() {
                    if i == r {
                        continue;
                    }
                    for &si in signs {
                        let ni = m.nrm[i] * si;
                        if let Some(k) = m.key(&m.pts[r], &nr, &m.pts[i], &ni) {
                            let v = to_x * (m.pts[i] - m.pts[r]);
                            pairs.push((k, ref_id, phi_bin(v.z.atan2(v.y))));
                        }
                    }
                }
            }
        }
        pairs.sort_unstable();
        let n_keys = model.n_dist * N_ANGLE.pow(3);
        let mut starts = vec![0u32; n_keys + 1];
        for &(k, _, _) in &pairs {
            starts[k as usize + 1] += 1;
        }
        for k in 0..n_keys {
            starts[k + 1] += starts[k];
        }
        model.entries = pairs.into_iter().map(|(_, r, b)| (r, b)).collect();
        model.starts = starts;
        model
    }

    /// The model pairs with feature `key`.
    fn pairs(&self, key: u32) -> &[(u32, u8)] {
        let k = key as usize;
        &self.entries[self.starts[k] as usize..self.starts[k + 1] as usize]
    }

    /// The quantised feature (distance, the two normal–line angles, the normal–normal angle).
    fn key(
        &self,
        p1: &Point3<f64>,
        n1: &Vector3<f64>,
        p2: &Point3<f64>,
        n2: &Vector3<f64>,
    ) -> Option<u32> {
        let d = p2 - p1;
        let dist = d.norm();
        if dist < 1e-9 || dist > self.diam || n1.norm_squared() < 0.5 || n2.norm_squared() < 0.5 {
            return None;
        }
        let du = d / dist;
        // Early rejection: two points on one plane (parallel normals across the line between
        // them) say only "a plane", and planes are most of a scene and of a CAD part: such
        // pairs are neither stored nor looked up. Every other pair keeps its full weight.
        let (a1, a2, a12) = (n1.dot(&du), n2.dot(&du), n1.dot(n2));
        if a12 > COPLANAR_COS && a1.abs() < COPLANAR_SIN && a2.abs() < COPLANAR_SIN {
            return None;
        }
        // the angle bin of a cosine, without acos: how many bin edges (descending cosines) it
        // lies below
        let q = |c: f64| BIN_EDGES.partition_point(|&e| c < e);
        let k = (((dist / self.d_step) as usize).min(self.n_dist - 1) * N_ANGLE + q(a1)) * N_ANGLE
            + q(a2);
        Some((k * N_ANGLE + q(a12)) as u32)
    }
}

/// Point-pair-feature voting for the template pose in the whole scan (over 80 lines: the
/// voting closure is the inner loop, kept in one piece with its accumulator). Returns up to
/// [`POSES_TRIED`] distinct `scan_from_template` poses with their votes, most votes first
/// (empty if nothing voted).
///
/// The scan is thinned to one point a voxel of the model's sampling step first (the cost then
/// follows the area in view, not the point count); normals are oriented towards the scanner;
/// at most `ppf_max_references` of the thinned points vote.
pub(super) fn detect_ppf(
    scan: &[Point3<f64>],
    model: &PpfModel,
    template: &TemplateMarker,
    opts: &TemplateOptions,
) -> Vec<(Isometry3<f64>, usize)> {
    let diam = model.diam;
    let Some((s_pts, s_nrm)) = scene_points(scan, model, opts) else {
        return Vec::new();
    };

    // scene voting: every `ppf_reference_step`-th subsampled point is a reference
    let s_sub_tree = KdTree::new(&s_pts);
    let step = opts
        .ppf_reference_step
        .max(s_pts.len().div_ceil(opts.ppf_max_references.max(1)))
        .max(1);
    let refs: Vec<usize> = (0..s_pts.len()).step_by(step).collect();
    let n_ref_ids = 2 * model.pts.len();
    // in parallel over reference points (one accumulator per worker, reset where it was
    // touched), collected in order
    let candidates: Vec<(u32, Isometry3<f64>)> = refs
        .par_iter()
        .map_init(
            || {
                (
                    vec![0u32; n_ref_ids * N_ALPHA],
                    Vec::<u32>::new(),
                    Vec::new(),
                )
            },
            |(acc, touched, nbs), &r| {
                for &t in touched.iter() {
                    acc[t as usize] = 0;
                }
                touched.clear();
                let to_x = align_to_x(&s_nrm[r]);
                s_sub_tree.within_indices_into(&s_pts[r], diam, nbs);
                for &i in nbs.iter() {
                    if i == r {
                        continue;
                    }
                    let Some(key) = model.key(&s_pts[r], &s_nrm[r], &s_pts[i], &s_nrm[i]) else {
                        continue;
                    };
                    let entries = model.pairs(key);
                    if entries.is_empty() {
                        continue;
                    }
                    let v = to_x * (s_pts[i] - s_pts[r]);
                    let bin_s = phi_bin(v.z.atan2(v.y)) as usize;
                    for &(ref_id, bin_m) in entries {
                        // α = φ_s − φ_m, in bins
                        let bin = (bin_s + N_ALPHA - bin_m as usize) % N_ALPHA;
                        let slot = ref_id as usize * N_ALPHA + bin;
                        if acc[slot] == 0 {
                            touched.push(slot as u32);
                        }
                        acc[slot] += 1;
                    }
                }
                let (best, votes) = touched
                    .iter()
                    .map(|&t| (t as usize, acc[t as usize]))
                    .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))?;
                if votes < 3 {
                    return None;
                }
                let (ref_id, bin) = (best / N_ALPHA, best % N_ALPHA);
                let (mr, sign) = (ref_id / 2, if ref_id % 2 == 0 { 1.0 } else { -1.0 });
                // the difference of two binned angles: centred on the bin difference
                let alpha = bin as f64 * std::f64::consts::TAU / N_ALPHA as f64;
                // scan_from_template = T_s⁻¹ · R_x(α) · T_m, T = (normal to x) ∘ (ref to 0)
                let m_p = model.pts[mr];
                let t_m = align_to_x(&(model.nrm[mr] * sign))
                    * Isometry3::translation(-m_p.x, -m_p.y, -m_p.z);
                let t_s = to_x * Isometry3::translation(-s_pts[r].x, -s_pts[r].y, -s_pts[r].z);
                let r_x = Isometry3::rotation(Vector3::x() * alpha);
                Some((votes, t_s.inverse() * r_x * t_m))
            },
        )
        .flatten()
        .collect();
    distinct_poses(candidates, &template.tool_point, diam)
}

/// Points and their unit normals.
type ScenePoints = (Vec<Point3<f64>>, Vec<Vector3<f64>>);

/// The voting points of the scan and their normals (towards the scanner): normals come from a
/// finer thinning (a third of the step), not from every scan point (a kd-tree over all of a
/// 50k-point scan would cost more than the voting); the voting points are a thinning of that.
/// `None` with fewer than three on either side.
fn scene_points(
    scan: &[Point3<f64>],
    model: &PpfModel,
    opts: &TemplateOptions,
) -> Option<ScenePoints> {
    let fine_idx = voxel_subsample(scan, model.d_step / 3.0);
    let fine: Vec<Point3<f64>> = fine_idx.iter().map(|&i| scan[i]).collect();
    let s_pts: Vec<Point3<f64>> = voxel_subsample(&fine, model.d_step)
        .into_iter()
        .map(|i| fine[i])
        .collect();
    if model.pts.len() < 3 || s_pts.len() < 3 {
        return None;
    }
    let fine_tree = KdTree::new(&fine);
    let k = opts.normal_neighbours;
    let mut s_nrm: Vec<Vector3<f64>> = s_pts
        .par_iter()
        .map_init(Vec::new, |nb, p| {
            fine_tree.knn_indices_into(p, k, nb);
            crate::normals::pca_normal(&fine, nb)
        })
        .collect();
    crate::normals::orient_towards(&s_pts, &mut s_nrm, &opts.scanner_origin);
    Some((s_pts, s_nrm))
}

/// The candidate poses clustered (tool points within 10% of the diameter, rotations within
/// 0.5 rad): the clusters with the most votes, each a distinct pose, strongest first.
fn distinct_poses(
    mut candidates: Vec<(u32, Isometry3<f64>)>,
    tool_point: &Point3<f64>,
    diam: f64,
) -> Vec<(Isometry3<f64>, usize)> {
    candidates.sort_by_key(|c| std::cmp::Reverse(c.0));
    let centre_of = |t: &Isometry3<f64>| t * *tool_point;
    let near = |a: &Isometry3<f64>, b: &Isometry3<f64>| {
        (centre_of(a) - centre_of(b)).norm() < 0.1 * diam
            && (a.rotation.inverse() * b.rotation).angle() < 0.5
    };
    let mut clusters: Vec<(usize, Isometry3<f64>)> = candidates
        .iter()
        .take(50)
        .map(|(_, pose)| {
            let votes = candidates
                .iter()
                .filter(|(_, q)| near(q, pose))
                .map(|(v, _)| *v as usize)
                .sum();
            (votes, *pose)
        })
        .collect();
    // stable: among equal votes the earlier (stronger single) candidate stays first
    clusters.sort_by_key(|c| std::cmp::Reverse(c.0));
    let mut distinct: Vec<(Isometry3<f64>, usize)> = Vec::new();
    for (votes, pose) in clusters {
        if distinct.len() == POSES_TRIED {
            break;
        }
        if distinct.iter().all(|(q, _)| !near(q, &pose)) {
            distinct.push((pose, votes));
        }
    }
    distinct
}

/// The bin of an angle in [−π, π] among N_ALPHA over the full turn.
fn phi_bin(phi: f64) -> u8 {
    (((phi + std::f64::consts::PI) / std::f64::consts::TAU * N_ALPHA as f64) as usize)
        .min(N_ALPHA - 1) as u8
}

/// Rotation taking `n` (unit) onto +x.
fn align_to_x(n: &Vector3<f64>) -> Isometry3<f64> {
    let rot = UnitQuaternion::rotation_between(n, &Vector3::x()).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI)
    });
    Isometry3::from_parts(Translation3::identity(), rot)
}

/// Indices of the first point in each cubic voxel of side `size`, in input order (a point
/// beyond ±2²⁰ voxels of the origin is left out).
fn voxel_subsample(points: &[Point3<f64>], size: f64) -> Vec<usize> {
    let inv = 1.0 / size;
    let mut seen: std::collections::HashSet<u64, _> =
        std::collections::HashSet::with_capacity_and_hasher(
            points.len() / 8 + 16,
            std::hash::BuildHasherDefault::<crate::sphere_vote::KeyHasher>::default(),
        );
    points
        .iter()
        .enumerate()
        .filter(|(_, p)| {
            let c = |x: f64| (x * inv).floor() as i64;
            crate::sphere_vote::pack(c(p.x), c(p.y), c(p.z)).is_some_and(|k| seen.insert(k))
        })
        .map(|(i, _)| i)
        .collect()
}
