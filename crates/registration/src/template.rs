//! Template marker (`[marker] kind = "template"`): a point cloud of a non-spherical marker in
//! its own frame and the point of it that is the tool point. A scan sees one side of the marker,
//! so the scan points near the marker are a subset of the template surface: the *scan crop* is
//! registered onto the template (point-to-plane ICP, template normals), from several orientation
//! hypotheses, and the best alignment gives
//! `center = scan_from_template · tool_point`.
//!
//! Where the marker is:
//! - a user-given region ([`SearchRegion`]) is the crop; 96 orientation hypotheses (super-
//!   Fibonacci) are ranked on a coarse stage and the best 4 refined; or
//! - a prior pose ([`TemplateOptions::initial`]) is the only hypothesis; or
//! - neither: robust detection in the whole scan by point-pair-feature voting (Drost et al.
//!   2010, scan normals oriented towards the scanner, template normals of either sign), then the
//!   voted pose is refined as a prior inside a ball around it.
//!
//! A fit is accepted when enough crop points lie on the template; two equally good fits that
//! put the tool point in different places give [`TemplateError::Ambiguous`].

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};

use rayon::prelude::*;

use crate::icp::{icp_to_target, IcpError, IcpMethod, IcpOptions, IcpTarget, RobustKernel};
use crate::kdtree::KdTree;
use crate::normals::estimate_normals_with_tree;

/// A marker model: surface points in the template frame (mm) and the tool point in that frame.
#[derive(Clone, Debug)]
pub struct TemplateMarker {
    pub points: Vec<Point3<f64>>,
    pub tool_point: Point3<f64>,
}

impl TemplateMarker {
    /// Centroid and the largest distance of a template point from it.
    pub fn extent(&self) -> (Point3<f64>, f64) {
        let c = centroid(&self.points);
        let r = self
            .points
            .iter()
            .map(|p| (p - c).norm())
            .fold(0.0, f64::max);
        (c, r)
    }
}

/// Where the marker is in the scan.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SearchRegion {
    /// Points within `radius` of `center` (scan frame).
    Ball { center: Point3<f64>, radius: f64 },
    /// Points inside the axis-aligned box.
    Box { min: Point3<f64>, max: Point3<f64> },
}

impl SearchRegion {
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        match self {
            SearchRegion::Ball { center, radius } => (p - center).norm_squared() <= radius * radius,
            SearchRegion::Box { min, max } => (0..3).all(|i| p[i] >= min[i] && p[i] <= max[i]),
        }
    }
}

#[derive(Clone, Debug)]
pub struct TemplateOptions {
    /// The crop of the scan that holds the marker; `None`: detection (or the whole scan if
    /// `detect` is false).
    pub region: Option<SearchRegion>,
    /// A prior `scan_from_template` pose; if given, it is the only hypothesis.
    pub initial: Option<Isometry3<f64>>,
    /// Orientation hypotheses tried without a prior (well spread over SO(3)).
    pub orientations: usize,
    /// How many of the best hypotheses (after the coarse stage) are refined to the end.
    pub refine_best: usize,
    /// Schedule and settings of the final alignment (crop → template).
    pub icp: IcpOptions,
    /// Neighbours for the template normals.
    pub normal_neighbours: usize,
    /// Acceptance: at least this fraction of crop points must lie on the template
    /// (within the finest ICP distance) ...
    pub min_fitness: f64,
    /// ... with at least this many points.
    pub min_points: usize,
    /// Two equally good alignments whose tool points differ by more than this are reported as
    /// ambiguous instead of picking one.
    pub ambiguity_distance: f64,
    /// Without a region or a prior: detect the marker in the whole scan by point-pair-feature
    /// voting (Drost et al. 2010) before aligning. If false, the whole scan is the crop.
    pub detect: bool,
    /// Scanner optical centre (scan frame), to orient the scan normals for detection.
    pub scanner_origin: Point3<f64>,
    /// Detection sampling step, as a fraction of the template diameter.
    pub ppf_sampling: f64,
    /// Every n-th subsampled scan point is a voting reference.
    pub ppf_reference_step: usize,
}

impl TemplateOptions {
    /// Defaults scaled to the template: ICP stages at 30%, 10% and 3% of the template radius
    /// and a finest stage at twice the template's point spacing (at least 1% of the radius and
    /// 0.1 mm), 96 orientations, the 4 best refined, ambiguity at 2% of the radius (≥ 0.5 mm).
    pub fn for_template(template: &TemplateMarker) -> Self {
        let (_, r) = template.extent();
        let fine = (2.0 * point_spacing(&template.points))
            .max(0.01 * r)
            .max(0.1);
        let mut stages: Vec<f64> = [0.3, 0.1, 0.03]
            .iter()
            .map(|f| f * r)
            .filter(|d| *d > fine)
            .collect();
        stages.push(fine);
        Self {
            region: None,
            initial: None,
            orientations: 96,
            refine_best: 4,
            icp: IcpOptions {
                method: IcpMethod::PointToPlane,
                max_distances: stages,
                max_iterations: 40,
                kernel: RobustKernel::Tukey { k: 1.0 },
                ..IcpOptions::default()
            },
            normal_neighbours: 15,
            min_fitness: 0.5,
            min_points: 30,
            ambiguity_distance: (0.02 * r).max(0.5),
            detect: true,
            scanner_origin: Point3::origin(),
            ppf_sampling: 0.05,
            ppf_reference_step: 5,
        }
    }
}

/// A located template marker.
#[derive(Clone, Debug)]
pub struct TemplateFit {
    /// `scan_from_template`.
    pub transform: Isometry3<f64>,
    /// The tool point in the scan frame: `transform · tool_point`.
    pub center: Point3<f64>,
    /// RMS distance of the matched crop points to the template (finest stage).
    pub rmse: f64,
    /// Fraction of crop points matched at the finest stage.
    pub fitness: f64,
    /// Crop points matched.
    pub inliers: usize,
    /// Points in the crop.
    pub crop_points: usize,
    /// ICP iterations of the winning hypothesis.
    pub iterations: usize,
    /// Hypotheses tried.
    pub hypotheses: usize,
}

#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum TemplateError {
    #[error("the template has too few points ({0})")]
    EmptyTemplate(usize),
    #[error("too few scan points in the search region ({found}, at least {needed} needed)")]
    TooFewPoints { found: usize, needed: usize },
    #[error("template not found (best: {best_fitness_pct:.0}% of {crop} points matched, {needed_pct:.0}% needed)")]
    NotFound {
        best_fitness_pct: f64,
        needed_pct: f64,
        crop: usize,
    },
    #[error(
        "template pose ambiguous: equally good fits put the tool point {distance:.2} mm apart"
    )]
    Ambiguous { distance: f64 },
    #[error("template alignment failed: {0}")]
    Icp(#[from] IcpError),
}

const COARSE_POINTS: usize = 600;

/// Locates `template` in `scan` (see the module documentation). Deterministic.
pub fn locate_template(
    scan: &[Point3<f64>],
    template: &TemplateMarker,
    opts: &TemplateOptions,
) -> Result<TemplateFit, TemplateError> {
    if template.points.len() < 6 {
        return Err(TemplateError::EmptyTemplate(template.points.len()));
    }
    if opts.detect && opts.region.is_none() && opts.initial.is_none() {
        let Some((pose, _votes)) = detect_ppf(scan, template, opts) else {
            return Err(TemplateError::NotFound {
                best_fitness_pct: 0.0,
                needed_pct: 100.0 * opts.min_fitness,
                crop: scan.len(),
            });
        };
        let (tc, r) = template.extent();
        let refine = TemplateOptions {
            initial: Some(pose),
            region: Some(SearchRegion::Ball {
                center: pose * tc,
                radius: 1.2 * r,
            }),
            detect: false,
            ..opts.clone()
        };
        return locate_template(scan, template, &refine);
    }
    let crop: Vec<Point3<f64>> = match &opts.region {
        Some(r) => scan.iter().copied().filter(|p| r.contains(p)).collect(),
        None => scan.to_vec(),
    };
    let needed = opts.min_points.max(6);
    if crop.len() < needed {
        return Err(TemplateError::TooFewPoints {
            found: crop.len(),
            needed,
        });
    }

    let tree = KdTree::new(&template.points);
    let normals = estimate_normals_with_tree(&template.points, &tree, opts.normal_neighbours);
    let target = IcpTarget::with_normals(&template.points, &normals)?;

    // Hypotheses are template_from_scan poses for the crop.
    let hypotheses: Vec<Isometry3<f64>> = match opts.initial {
        Some(scan_from_template) => vec![scan_from_template.inverse()],
        None => {
            let (tc, _) = template.extent();
            let cc = centroid(&crop);
            orientations(opts.orientations.max(1))
                .into_iter()
                .map(|rot| {
                    // rotate about the crop centroid, then move it onto the template centroid
                    Isometry3::from_parts(Translation3::from(tc.coords - rot * cc.coords), rot)
                })
                .collect()
        }
    };
    let n_hyp = hypotheses.len();

    // Stage 1: every hypothesis through the coarse part of the schedule.
    let stages = &opts.icp.max_distances;
    let split = if stages.len() > 1 {
        stages.len() / 2
    } else {
        1
    };
    let coarse = IcpOptions {
        max_distances: stages[..split].to_vec(),
        max_iterations: opts.icp.max_iterations.min(15),
        ..opts.icp.clone()
    };
    // hypotheses are ranked on an evenly strided subsample of the crop (at most COARSE_POINTS)
    let coarse_crop: Vec<Point3<f64>> = if n_hyp > 1 {
        crop.iter()
            .step_by(crop.len().div_ceil(COARSE_POINTS))
            .copied()
            .collect()
    } else {
        crop.clone()
    };
    let mut last_err = None;
    let mut scored: Vec<(f64, f64, usize, Isometry3<f64>)> = Vec::with_capacity(n_hyp);
    // in parallel over hypotheses, collected in order (deterministic)
    let results: Vec<_> = hypotheses
        .par_iter()
        .map(|h| icp_to_target(&coarse_crop, &target, h, &coarse))
        .collect();
    for (i, res) in results.into_iter().enumerate() {
        match res {
            Ok(r) => scored.push((r.fitness, r.rmse, i, r.transform)),
            Err(e) => last_err = Some(e),
        }
    }
    // best fitness first, then lower RMSE, then hypothesis order (deterministic)
    scored.sort_by(|a, b| {
        b.0.total_cmp(&a.0)
            .then(a.1.total_cmp(&b.1))
            .then(a.2.cmp(&b.2))
    });

    // Stage 2: the best few through the whole schedule, from where the coarse stage left them.
    let mut refined: Vec<crate::icp::IcpResult> = Vec::new();
    for (_, _, _, start) in scored.iter().take(opts.refine_best.max(1)) {
        match icp_to_target(&crop, &target, start, &opts.icp) {
            Ok(r) => refined.push(r),
            Err(e) => last_err = Some(e),
        }
    }
    let best = refined
        .iter()
        .enumerate()
        .max_by(|(i, a), (j, b)| {
            // higher fitness, then lower RMSE, then the earlier hypothesis
            a.fitness
                .total_cmp(&b.fitness)
                .then(b.rmse.total_cmp(&a.rmse))
                .then(j.cmp(i))
        })
        .map(|(_, r)| r.clone());
    if let Some(b) = &best {
        // Another alignment that fits as well but puts the tool point elsewhere: the template
        // is (nearly) symmetric for this view and the centre is not determined.
        let tool = b.transform.inverse() * template.tool_point;
        let rival = refined
            .iter()
            .filter(|r| r.fitness >= b.fitness - 0.02 && r.rmse <= b.rmse * 1.05)
            .map(|r| (r.transform.inverse() * template.tool_point - tool).norm())
            .fold(0.0, f64::max);
        if b.fitness >= opts.min_fitness && rival > opts.ambiguity_distance {
            return Err(TemplateError::Ambiguous { distance: rival });
        }
    }
    let Some(best) = best else {
        return Err(match last_err {
            Some(e) => e.into(),
            None => TemplateError::NotFound {
                best_fitness_pct: 0.0,
                needed_pct: 100.0 * opts.min_fitness,
                crop: crop.len(),
            },
        });
    };
    if best.fitness < opts.min_fitness || best.correspondences < needed {
        return Err(TemplateError::NotFound {
            best_fitness_pct: 100.0 * best.fitness,
            needed_pct: 100.0 * opts.min_fitness,
            crop: crop.len(),
        });
    }
    let scan_from_template = best.transform.inverse();
    Ok(TemplateFit {
        transform: scan_from_template,
        center: scan_from_template * template.tool_point,
        rmse: best.rmse,
        fitness: best.fitness,
        inliers: best.correspondences,
        crop_points: crop.len(),
        iterations: best.iterations,
        hypotheses: n_hyp,
    })
}

/// `n` rotations spread evenly over SO(3): super-Fibonacci spirals (Alexa, CVPR 2022).
pub fn orientations(n: usize) -> Vec<UnitQuaternion<f64>> {
    let phi = std::f64::consts::SQRT_2;
    let psi = 1.533_751_168_755_204_3;
    (0..n)
        .map(|i| {
            let s = i as f64 + 0.5;
            let r = (s / n as f64).sqrt();
            let big_r = (1.0 - s / n as f64).sqrt();
            let a = std::f64::consts::TAU * s / phi;
            let b = std::f64::consts::TAU * s / psi;
            UnitQuaternion::from_quaternion(Quaternion::new(
                big_r * b.cos(),
                r * a.sin(),
                r * a.cos(),
                big_r * b.sin(),
            ))
        })
        .collect()
}

/// Median nearest-neighbour distance (over at most 1000 evenly picked points).
pub fn point_spacing(points: &[Point3<f64>]) -> f64 {
    if points.len() < 2 {
        return 0.0;
    }
    let tree = KdTree::new(points);
    let step = points.len().div_ceil(1000);
    let mut d: Vec<f64> = points
        .iter()
        .step_by(step)
        .filter_map(|p| tree.knn(p, 2).get(1).map(|n| n.distance_sq.sqrt()))
        .collect();
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

fn centroid(points: &[Point3<f64>]) -> Point3<f64> {
    let s = points.iter().fold(Vector3::zeros(), |s, p| s + p.coords);
    Point3::from(s / points.len().max(1) as f64)
}

// ---- detection without a region: point pair features (Drost et al., CVPR 2010) ----

/// Point-pair-feature voting for the template pose in the whole scan. Returns the best
/// `scan_from_template` pose and its votes, or `None` if nothing voted.
fn detect_ppf(
    scan: &[Point3<f64>],
    template: &TemplateMarker,
    opts: &TemplateOptions,
) -> Option<(Isometry3<f64>, usize)> {
    let (_, radius) = template.extent();
    let diam = 2.0 * radius;
    let d_step = opts.ppf_sampling * diam;
    let n_angle = 15usize; // 12° bins for the feature angles
    let a_step = std::f64::consts::PI / n_angle as f64;
    let n_alpha = 30usize; // 12° bins for the rotation about the normal
    let n_dist = (1.0 / opts.ppf_sampling).ceil() as usize + 2;

    // model: subsample, unoriented normals (each sign tried)
    let m_tree = KdTree::new(&template.points);
    let m_normals_all =
        estimate_normals_with_tree(&template.points, &m_tree, opts.normal_neighbours);
    let m_idx = voxel_subsample(&template.points, d_step);
    let m_pts: Vec<Point3<f64>> = m_idx.iter().map(|&i| template.points[i]).collect();
    let m_nrm: Vec<Vector3<f64>> = m_idx.iter().map(|&i| m_normals_all[i]).collect();

    // scene: normals towards the scanner, subsample
    let s_tree = KdTree::new(scan);
    let mut s_normals_all = estimate_normals_with_tree(scan, &s_tree, opts.normal_neighbours);
    crate::normals::orient_towards(scan, &mut s_normals_all, &opts.scanner_origin);
    let s_idx = voxel_subsample(scan, d_step);
    let s_pts: Vec<Point3<f64>> = s_idx.iter().map(|&i| scan[i]).collect();
    let s_nrm: Vec<Vector3<f64>> = s_idx.iter().map(|&i| s_normals_all[i]).collect();
    if m_pts.len() < 3 || s_pts.len() < 3 {
        return None;
    }

    let key = |p1: &Point3<f64>, n1: &Vector3<f64>, p2: &Point3<f64>, n2: &Vector3<f64>| {
        let d = p2 - p1;
        let dist = d.norm();
        if dist < 1e-9 || dist > diam || n1.norm_squared() < 0.5 || n2.norm_squared() < 0.5 {
            return None;
        }
        let du = d / dist;
        let q = |c: f64| ((c.clamp(-1.0, 1.0).acos() / a_step) as usize).min(n_angle - 1);
        let k = (((dist / d_step) as usize).min(n_dist - 1) * n_angle + q(n1.dot(&du))) * n_angle
            + q(n2.dot(&du));
        Some(k * n_angle + q(n1.dot(n2)))
    };

    // model table: key -> (reference index with sign, φ of the pair in the reference frame)
    let mut table: std::collections::HashMap<usize, Vec<(u32, f32)>> =
        std::collections::HashMap::new();
    for r in 0..m_pts.len() {
        for sr in [1.0, -1.0] {
            let nr = m_nrm[r] * sr;
            let to_x = align_to_x(&nr);
            let ref_id = (2 * r + usize::from(sr < 0.0)) as u32;
            for i in 0..m_pts.len() {
                if i == r {
                    continue;
                }
                for si in [1.0, -1.0] {
                    let ni = m_nrm[i] * si;
                    if let Some(k) = key(&m_pts[r], &nr, &m_pts[i], &ni) {
                        let v = to_x * (m_pts[i] - m_pts[r]);
                        table
                            .entry(k)
                            .or_default()
                            .push((ref_id, v.z.atan2(v.y) as f32));
                    }
                }
            }
        }
    }

    // scene voting: every `ppf_reference_step`-th subsampled point is a reference
    let s_sub_tree = KdTree::new(&s_pts);
    let refs: Vec<usize> = (0..s_pts.len())
        .step_by(opts.ppf_reference_step.max(1))
        .collect();
    // in parallel over reference points (one accumulator per worker), collected in order
    let mut candidates: Vec<(u32, Isometry3<f64>)> = refs
        .par_iter()
        .map_init(
            || vec![0u32; 2 * m_pts.len() * n_alpha],
            |acc, &r| {
                acc.iter_mut().for_each(|a| *a = 0);
                let to_x = align_to_x(&s_nrm[r]);
                for nb in s_sub_tree.within(&s_pts[r], diam) {
                    let i = nb.index;
                    if i == r {
                        continue;
                    }
                    let Some(k) = key(&s_pts[r], &s_nrm[r], &s_pts[i], &s_nrm[i]) else {
                        continue;
                    };
                    let Some(entries) = table.get(&k) else {
                        continue;
                    };
                    let v = to_x * (s_pts[i] - s_pts[r]);
                    let phi_s = v.z.atan2(v.y);
                    for &(ref_id, phi_m) in entries {
                        let alpha = wrap(phi_s - phi_m as f64);
                        let bin = (((alpha + std::f64::consts::PI) / std::f64::consts::TAU
                            * n_alpha as f64) as usize)
                            .min(n_alpha - 1);
                        acc[ref_id as usize * n_alpha + bin] += 1;
                    }
                }
                let (best, &votes) = acc
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))
                    .expect("non-empty accumulator");
                if votes < 3 {
                    return None;
                }
                let (ref_id, bin) = (best / n_alpha, best % n_alpha);
                let (mr, sign) = (ref_id / 2, if ref_id % 2 == 0 { 1.0 } else { -1.0 });
                let alpha = -std::f64::consts::PI
                    + (bin as f64 + 0.5) * std::f64::consts::TAU / n_alpha as f64;
                // scan_from_template = T_s⁻¹ · R_x(α) · T_m, T = (normal to x) ∘ (ref to 0)
                let t_m = align_to_x(&(m_nrm[mr] * sign))
                    * Isometry3::translation(-m_pts[mr].x, -m_pts[mr].y, -m_pts[mr].z);
                let t_s = to_x * Isometry3::translation(-s_pts[r].x, -s_pts[r].y, -s_pts[r].z);
                let r_x = Isometry3::rotation(Vector3::x() * alpha);
                Some((votes, t_s.inverse() * r_x * t_m))
            },
        )
        .flatten()
        .collect();
    // cluster the candidate poses; the cluster with the most votes wins
    candidates.sort_by_key(|c| std::cmp::Reverse(c.0));
    let centre_of = |t: &Isometry3<f64>| t * template.tool_point;
    let mut best: Option<(usize, Isometry3<f64>)> = None;
    for (i, (_, pose)) in candidates.iter().enumerate().take(50) {
        let votes: usize = candidates
            .iter()
            .filter(|(_, q)| {
                (centre_of(q) - centre_of(pose)).norm() < 0.1 * diam
                    && (q.rotation.inverse() * pose.rotation).angle() < 0.5
            })
            .map(|(v, _)| *v as usize)
            .sum();
        if best.as_ref().is_none_or(|b| votes > b.0) {
            best = Some((votes, candidates[i].1));
        }
    }
    best.map(|(v, t)| (t, v))
}

/// Rotation taking `n` (unit) onto +x.
fn align_to_x(n: &Vector3<f64>) -> Isometry3<f64> {
    let rot = UnitQuaternion::rotation_between(n, &Vector3::x()).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI)
    });
    Isometry3::from_parts(Translation3::identity(), rot)
}

/// Wraps a difference of two angles in [−π, π] into [−π, π).
fn wrap(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    if a >= PI {
        a - TAU
    } else if a < -PI {
        a + TAU
    } else {
        a
    }
}

/// Indices of the first point in each cubic voxel of side `size`, in input order.
fn voxel_subsample(points: &[Point3<f64>], size: f64) -> Vec<usize> {
    let mut seen = std::collections::HashSet::new();
    points
        .iter()
        .enumerate()
        .filter(|(_, p)| {
            let k = (
                (p.x / size).floor() as i64,
                (p.y / size).floor() as i64,
                (p.z / size).floor() as i64,
            );
            seen.insert(k)
        })
        .map(|(i, _)| i)
        .collect()
}
