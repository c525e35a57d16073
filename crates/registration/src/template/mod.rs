//! Template marker (`[marker] kind = "template"`): a non-spherical marker in its own frame and
//! the point of it that is the tool point, either as surface points (a scan of the marker) or
//! as a CAD mesh ([`TemplateMarker::from_mesh`]: STL or PLY with faces, parry `TriMesh`). A scan
//! sees one side of the marker, so the scan points near it are a subset of the template
//! surface: the *scan crop* is registered onto the template (point-to-plane ICP on its points),
//! and the best alignment gives `center = scan_from_template · tool_point`.
//!
//! Where the marker is:
//! - a user-given region ([`SearchRegion`]) is the crop; 96 orientation hypotheses (super-
//!   Fibonacci) are ranked on a coarse stage and the best 4 refined; or
//! - a prior pose ([`TemplateOptions::initial`]) is the only hypothesis; or
//! - neither: detection in the whole scan by point-pair-feature voting (Drost et al. 2010, on a
//!   voxel-thinned scan, coplanar pairs rejected early, the model table built once per
//!   template; scan normals face the scanner, a mesh's normals point out, a point template's
//!   take either sign), then the up to three strongest distinct poses are refined as priors in
//!   a ball around each.
//!
//! A CAD template ends with a point-to-surface fit on every crop point (`surface`: Euclidean
//! distance to the mesh, Tukey weights, covariance of the tool point) and three checks that
//! refuse a pose the scan contradicts (`cad`): enough of the crop on the surface, the scanner
//! not seeing through the marker, the scanned surface not going on past its edges. Two equally
//! good fits that put the tool point in different places give [`TemplateError::Ambiguous`].

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};

use rayon::prelude::*;

use crate::icp::{icp_to_target, IcpError, IcpMethod, IcpOptions, IcpTarget, RobustKernel};
use crate::kdtree::KdTree;

mod cad;
mod checks;
mod marker;
mod ppf;
mod surface;

pub use marker::TemplateMarker;

/// Where the marker is in the scan.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SearchRegion {
    /// Points within `radius` of `center` (scan frame).
    /// Points within `radius` of `center` (scan frame).
    Ball {
        /// centre, mm
        center: Point3<f64>,
        /// radius, mm
        radius: f64,
    },
    /// Points inside the axis-aligned box.
    /// Points inside the axis-aligned box.
    Box {
        /// lowest corner, mm
        min: Point3<f64>,
        /// highest corner, mm
        max: Point3<f64>,
    },
}

impl SearchRegion {
    /// Whether `p` lies in the region.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        match self {
            SearchRegion::Ball { center, radius } => (p - center).norm_squared() <= radius * radius,
            SearchRegion::Box { min, max } => (0..3).all(|i| p[i] >= min[i] && p[i] <= max[i]),
        }
    }
}

#[derive(Clone, Debug)]
/// Options of [`locate_template`].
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
    /// Every n-th subsampled scan point is a voting reference ...
    pub ppf_reference_step: usize,
    /// ... and at most this many (evenly strided): the voting cost is references × the
    /// template-sized neighbourhood of each.
    pub ppf_max_references: usize,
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
            // a CAD template's fitness is the crop share within the noise band of its true
            // surface; a face matched to a flange or a wall leaves the rest of that object out
            // (≤ 0.60 measured on such decoys, ≥ 0.71 on right fits: docs/benchmarks.md)
            min_fitness: if template.surface.is_some() {
                0.65
            } else {
                0.5
            },
            min_points: 30,
            ambiguity_distance: (0.02 * r).max(0.5),
            detect: true,
            scanner_origin: Point3::origin(),
            ppf_sampling: 0.05,
            ppf_reference_step: 5,
            ppf_max_references: 200,
        }
    }
}

/// A located template marker.
#[derive(Clone, Debug)]
pub struct TemplateFit {
    /// Maps template points into the scan.
    pub scan_from_template: Isometry3<f64>,
    /// The tool point in the scan frame: `scan_from_template · tool_point`.
    pub center: Point3<f64>,
    /// RMS distance of the matched crop points to the template (finest stage; for a CAD
    /// template, of the surface fit's inliers to the surface).
    pub rmse: f64,
    /// Fraction of crop points matched at the finest stage (for a CAD template: within 3σ of
    /// its surface).
    pub fitness: f64,
    /// Crop points matched.
    pub inliers: usize,
    /// Points in the crop.
    pub crop_points: usize,
    /// ICP iterations of the winning hypothesis.
    pub iterations: usize,
    /// Hypotheses tried.
    pub hypotheses: usize,
    /// Covariance of `center` (scan frame, mm²) from the point-to-surface fit of a CAD
    /// template (`None` for a point template: ICP gives none).
    pub covariance: Option<nalgebra::Matrix3<f64>>,
    /// CAD templates: the fraction of the marker's scanner-facing surface behind which the
    /// scanner saw something (the free-space check; at most 5%).
    pub seen_through: Option<f64>,
}

#[derive(Debug, thiserror::Error, Clone, PartialEq)]
/// Why a template marker was not found or was refused.
pub enum TemplateError {
    #[error("the template has too few points ({0})")]
    /// the template has too few points
    EmptyTemplate(usize),
    #[error("too few scan points in the search region ({found}, at least {needed} needed)")]
    /// the search region holds too few scan points
    TooFewPoints {
        /// points in the region
        found: usize,
        /// points needed
        needed: usize,
    },
    #[error("template not found (best: {best_fitness_pct:.0}% of {crop} points matched, {needed_pct:.0}% needed)")]
    /// no pose put enough of the crop on the template
    NotFound {
        /// the best share of crop points on the template, %
        best_fitness_pct: f64,
        /// the share needed, %
        needed_pct: f64,
        /// points in the crop
        crop: usize,
    },
    #[error(
        "template pose ambiguous: equally good fits put the tool point {distance:.2} mm apart"
    )]
    /// equally good poses disagree about the tool point
    Ambiguous {
        /// how far apart they put it, mm
        distance: f64,
    },
    #[error("template pose refused: the scanner saw through {pct:.0}% of the marker surface facing it ({tested} samples tested)")]
    /// the scanner saw points behind the marker's front
    SeenThrough {
        /// share of the front seen through, %
        pct: f64,
        /// front samples tested
        tested: usize,
    },
    #[error("template pose refused: the scanned surface continues past the marker's edge ({pct:.0}% as many points as on the marker): a larger object, not the marker")]
    /// the scanned surface goes on past the marker's edges
    SurfaceContinues {
        /// points past the edges, % of those on the marker
        pct: f64,
    },
    #[error("template pose not fixed by the view: the faces seen are all (nearly) parallel to one direction, along which only their edges place the marker ({}; {spacing:.2} mm between points); a view of three faces that are not parallel fixes it", along(*.sigma))]
    /// the faces seen leave the pose free along one direction
    NotFixed {
        /// σ of a surface point's move along that direction from the points alone, mm
        sigma: f64,
        /// the scan's point spacing on the marker, mm
        spacing: f64,
    },
    #[error("template alignment failed: {0}")]
    /// the alignment itself failed
    Icp(#[from] IcpError),
}

/// `NotFixed`'s words for how well the points alone fix the pose along the free direction.
fn along(sigma: f64) -> String {
    if sigma.is_finite() {
        format!("σ {sigma:.2} mm along it from the points")
    } else {
        "no point fixes it along it".to_string()
    }
}

const COARSE_POINTS: usize = 600;
/// A detected pose whose fit matches at least this fraction of its crop is taken without
/// refining the runners-up of the vote.
pub(super) const CONFIDENT_FITNESS: f64 = 0.8;
/// Crop points aligned to a CAD template's samples before its surface fit.
const FINE_POINTS: usize = 1200;
/// How close (mm) the sample-based ICP brings a CAD template's pose before its surface fit.
const CLOSE_ENOUGH: f64 = 1e-3;
/// Iterations of each sample-based ICP stage of a CAD template.
const SAMPLE_ITERATIONS: usize = 15;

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
        locate_detected(scan, template, opts)
    } else {
        locate_in_region(scan, template, opts)
    }
}

/// Without a region or a prior: the poses the point-pair features vote for, each refined as a
/// prior in a ball around it. The strongest vote is kept at once if it explains its crop
/// clearly; otherwise the runners-up are refined too and the best explanation wins (a marker
/// face matched to a flange or a wall explains about half the crop, the marker nearly all).
fn locate_detected(
    scan: &[Point3<f64>],
    template: &TemplateMarker,
    opts: &TemplateOptions,
) -> Result<TemplateFit, TemplateError> {
    let mut fresh = None;
    let model = template.ppf_model(opts, &mut fresh);
    let candidates = ppf::detect_ppf(scan, model, template, opts);
    let (tc, r) = template.extent();
    let mut first_err = None;
    let mut fits: Vec<TemplateFit> = Vec::new();
    for (k, (pose, _votes)) in candidates.into_iter().enumerate() {
        let refine = TemplateOptions {
            initial: Some(pose),
            region: Some(SearchRegion::Ball {
                center: pose * tc,
                radius: 1.2 * r,
            }),
            detect: false,
            ..opts.clone()
        };
        match locate_in_region(scan, template, &refine) {
            Ok(fit) if k == 0 && fit.fitness >= CONFIDENT_FITNESS => return Ok(fit),
            Ok(fit) => fits.push(fit),
            // an alignment that does not converge on a voted pose: no marker there
            Err(TemplateError::Icp(_)) => {}
            Err(e) => {
                first_err.get_or_insert(e);
            }
        }
    }
    fits.sort_by(|a, b| b.fitness.total_cmp(&a.fitness));
    let Some(best) = fits.first() else {
        return Err(first_err.unwrap_or(TemplateError::NotFound {
            best_fitness_pct: 0.0,
            needed_pct: 100.0 * opts.min_fitness,
            crop: scan.len(),
        }));
    };
    // two poses that explain the scan about as well: say so rather than pick one
    if let Some(rival) = fits[1..].iter().find(|f| {
        f.fitness >= best.fitness - 0.05
            && (f.center - best.center).norm() > opts.ambiguity_distance
    }) {
        return Err(TemplateError::Ambiguous {
            distance: (rival.center - best.center).norm(),
        });
    }
    Ok(fits.swap_remove(0))
}

/// Hypotheses (`template_from_scan` poses) ranked on the coarse part of the schedule, best
/// first, and the last ICP error met.
type Ranked = (Vec<(f64, f64, usize, Isometry3<f64>)>, Option<IcpError>);

/// Stage 1: every hypothesis through the coarse part of the schedule on an evenly strided
/// subsample of the crop (at most COARSE_POINTS), in parallel, collected in order.
fn rank_hypotheses(
    crop: &[Point3<f64>],
    target: &IcpTarget<'_>,
    hypotheses: &[Isometry3<f64>],
    opts: &TemplateOptions,
) -> Ranked {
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
    let mut last_err = None;
    let mut scored: Vec<(f64, f64, usize, Isometry3<f64>)> = Vec::with_capacity(hypotheses.len());
    if hypotheses.len() == 1 {
        // one hypothesis (a prior): nothing to rank, the whole schedule runs from it
        scored.push((0.0, 0.0, 0, hypotheses[0]));
    } else {
        let coarse_crop = strided(crop, COARSE_POINTS);
        let results: Vec<_> = hypotheses
            .par_iter()
            .map(|h| icp_to_target(&coarse_crop, target, h, &coarse))
            .collect();
        for (i, res) in results.into_iter().enumerate() {
            match res {
                Ok(r) => scored.push((r.fitness, r.rmse, i, r.target_from_source)),
                Err(e) => last_err = Some(e),
            }
        }
    }
    // best fitness first, then lower RMSE, then hypothesis order (deterministic)
    scored.sort_by(|a, b| {
        b.0.total_cmp(&a.0)
            .then(a.1.total_cmp(&b.1))
            .then(a.2.cmp(&b.2))
    });
    (scored, last_err)
}

/// At most `n` points of `points`, evenly strided.
fn strided(points: &[Point3<f64>], n: usize) -> Vec<Point3<f64>> {
    points
        .iter()
        .step_by(points.len().div_ceil(n.max(1)).max(1))
        .copied()
        .collect()
}

/// With a region (the crop) or a prior pose: ICP from the hypotheses, then for a CAD template the
/// surface fit and its checks.
#[expect(
    clippy::too_many_lines,
    reason = "the stages and their acceptance tests in the order they run, each needing the one before."
)]
fn locate_in_region(
    scan: &[Point3<f64>],
    template: &TemplateMarker,
    opts: &TemplateOptions,
) -> Result<TemplateFit, TemplateError> {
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

    let normals = template.normals(opts.normal_neighbours);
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
    let (scored, mut last_err) = rank_hypotheses(&crop, &target, &hypotheses, opts);

    // Stage 2: the best few through the whole schedule, from where the coarse stage left them.
    // A CAD template's final word is the surface fit on every crop point: the sample-based
    // stages only need to bring it close, on a strided subsample, and without their finest
    // stage, which the surface fit replaces.
    let stages = &opts.icp.max_distances;
    let icp_crop: std::borrow::Cow<'_, [Point3<f64>]> = if template.surface.is_some() {
        strided(&crop, FINE_POINTS).into()
    } else {
        crop.as_slice().into()
    };
    let schedule = match template.surface {
        Some(_) if stages.len() > 1 => IcpOptions {
            max_distances: stages[..stages.len() - 1].to_vec(),
            // the surface fit starts from here and converges to 10 nm of the tool point
            // itself: sample-based steps below a micrometre (or a micrometre at the
            // template's radius) only move the start within its basin
            max_iterations: opts.icp.max_iterations.min(SAMPLE_ITERATIONS),
            translation_tolerance: opts.icp.translation_tolerance.max(CLOSE_ENOUGH),
            rotation_tolerance: opts
                .icp
                .rotation_tolerance
                .max(CLOSE_ENOUGH / template.extent().1.max(1.0)),
            ..opts.icp.clone()
        },
        _ => opts.icp.clone(),
    };
    let mut refined: Vec<crate::icp::IcpResult> = Vec::new();
    for (_, _, _, start) in scored.iter().take(opts.refine_best.max(1)) {
        match icp_to_target(&icp_crop, &target, start, &schedule) {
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
        let tool = b.target_from_source.inverse() * template.tool_point;
        let rival = refined
            .iter()
            .filter(|r| r.fitness >= b.fitness - 0.02 && r.rmse <= b.rmse * 1.05)
            .map(|r| (r.target_from_source.inverse() * template.tool_point - tool).norm())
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
    let scan_from_template = best.target_from_source.inverse();
    let fit = TemplateFit {
        scan_from_template,
        center: scan_from_template * template.tool_point,
        rmse: best.rmse,
        fitness: best.fitness,
        inliers: best.correspondences,
        crop_points: crop.len(),
        iterations: best.iterations,
        hypotheses: n_hyp,
        covariance: None,
        seen_through: None,
    };
    // a CAD template: the last word is the true surface's, from where the samples left it
    match template.surface() {
        Some(mesh) => cad::finish(scan, &crop, template, opts, mesh, &schedule, fit),
        None => Ok(fit),
    }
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
