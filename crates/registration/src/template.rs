//! Template marker (`[marker] kind = "template"`): a point cloud of a non-spherical marker in
//! its own frame and the point of it that is the tool point. A scan sees one side of the marker,
//! so the scan points near the marker are a subset of the template surface: the *scan crop* is
//! registered onto the template (point-to-plane ICP, template normals), from several orientation
//! hypotheses, and the best alignment gives
//! `center = scan_from_template · tool_point`.
//!
//! The crop is a user-given region ([`SearchRegion`]). Without one, the whole scan is the crop,
//! which only works when the scan holds little besides the marker.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};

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
    /// The crop of the scan that holds the marker; `None`: the whole scan.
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
}

impl TemplateOptions {
    /// Defaults scaled to the template: ICP stages at 30%, 10% and 3% of the template radius
    /// and a finest stage at twice the template's point spacing (at least 1% of the radius and
    /// 0.1 mm), 96 orientations, the 4 best refined.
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
    for (i, h) in hypotheses.iter().enumerate() {
        match icp_to_target(&coarse_crop, &target, h, &coarse) {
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
    let mut best: Option<crate::icp::IcpResult> = None;
    for (_, _, _, start) in scored.iter().take(opts.refine_best.max(1)) {
        match icp_to_target(&crop, &target, start, &opts.icp) {
            Ok(r) => {
                let better = best.as_ref().is_none_or(|b| {
                    r.fitness > b.fitness + 1e-12
                        || ((r.fitness - b.fitness).abs() <= 1e-12 && r.rmse < b.rmse)
                });
                if better {
                    best = Some(r);
                }
            }
            Err(e) => last_err = Some(e),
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
