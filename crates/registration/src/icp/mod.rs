//! Iterative closest point: point-to-point (Besl & McKay 1992, closed-form Kabsch step) and
//! point-to-plane (Chen & Medioni 1992, linearised Gauss–Newton step), with
//!
//! - correspondences from a *bounded* kd-tree query on the target (the nearest target point
//!   within the stage's maximum distance; the search never leaves that ball), kept without a
//!   query while the point has not moved far enough since its last one for another target
//!   point to come nearer (exact: the triangle inequality on its two nearest, `pass::Match`),
//! - a robust kernel applied as iteratively reweighted least squares,
//! - a coarse-to-fine schedule of maximum distances (each stage starts where the last ended),
//! - rayon over correspondences, reduced in a fixed order so results are bit-reproducible.
//!
//! Per stage, each iteration is one correspondence pass (which also gives RMSE and fitness at
//! the current transform) and one solve. A stage ends when
//! 1. the last increment is small: rotation < `rotation_tolerance` (rad) **and** translation
//!    < `translation_tolerance` (length unit of the clouds), or
//! 2. the correspondence set stalled: |Δfitness| < `fitness_tolerance` **and**
//!    |ΔRMSE| < `rmse_tolerance` between successive passes (Open3D's `relative_fitness` /
//!    `relative_rmse` test, absolute differences), or
//! 3. `max_iterations` increments were applied.
//!
//! RMSE is the root mean square point-to-point distance over the correspondences and fitness is
//! the fraction of source points that have one, both at the final transform (as Open3D reports).

use std::borrow::Cow;

use nalgebra::{Isometry3, Point3, Vector3};

use crate::kdtree::KdTree;
use crate::normals::estimate_normals_with_tree;

mod pass;
use pass::{check_count, Ctx, Match};

/// Error metric minimised at each iteration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IcpMethod {
    /// Σ w |T·p − q|², closed-form (Kabsch) step.
    PointToPoint,
    /// Σ w ((T·p − q)·n_q)², target normals needed (estimated if not given).
    PointToPlane,
}

/// Robust kernel for the residuals (IRLS weights). `k` is **relative to the stage's maximum
/// correspondence distance** (`k = 1.0` puts the kernel scale at that distance), so one setting
/// works across a coarse-to-fine schedule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RobustKernel {
    /// Plain least squares (weight 1).
    L2,
    /// w = 1 for |r| ≤ k, k/|r| beyond.
    Huber {
        /// the threshold, in the residual's unit (mm)
        k: f64,
    },
    /// w = (1 − (r/k)²)² for |r| ≤ k, 0 beyond.
    Tukey {
        /// the threshold, in the residual's unit (mm)
        k: f64,
    },
    /// w = 1 / (1 + (r/k)²).
    Cauchy {
        /// the scale, in the residual's unit (mm)
        k: f64,
    },
}

impl RobustKernel {
    #[inline]
    fn weight(&self, r: f64, max_distance: f64) -> f64 {
        match *self {
            RobustKernel::L2 => 1.0,
            RobustKernel::Huber { k } => {
                let k = k * max_distance;
                let a = r.abs();
                if a <= k {
                    1.0
                } else {
                    k / a
                }
            }
            RobustKernel::Tukey { k } => {
                let k = k * max_distance;
                let u = r / k;
                if u.abs() <= 1.0 {
                    let v = 1.0 - u * u;
                    v * v
                } else {
                    0.0
                }
            }
            RobustKernel::Cauchy { k } => {
                let u = r / (k * max_distance);
                1.0 / (1.0 + u * u)
            }
        }
    }
}

/// ICP settings. Lengths are in the clouds' unit (mm in this crate).
#[derive(Clone, Debug)]
pub struct IcpOptions {
    /// Point-to-point or point-to-plane.
    pub method: IcpMethod,
    /// Maximum correspondence distance per stage, coarse → fine (non-empty, positive).
    pub max_distances: Vec<f64>,
    /// Iteration cap per stage.
    pub max_iterations: usize,
    /// Weights of the residuals.
    pub kernel: RobustKernel,
    /// Convergence: increment rotation below this (rad) ...
    pub rotation_tolerance: f64,
    /// ... and increment translation below this (length unit).
    pub translation_tolerance: f64,
    /// Convergence: |Δfitness| below this ...
    pub fitness_tolerance: f64,
    /// ... and |ΔRMSE| below this (length unit).
    pub rmse_tolerance: f64,
    /// Neighbours used for target normals when point-to-plane needs them and none are given.
    pub normal_neighbours: usize,
    /// Fewer correspondences than this in any pass is an error.
    pub min_correspondences: usize,
}

impl Default for IcpOptions {
    /// Point-to-plane, stages 4 → 2 → 1 → 0.5 mm, 30 iterations per stage, Tukey kernel at the
    /// stage distance, tolerances 1e-7 rad / 1e-5 mm / 1e-6 fitness / 1e-6 mm RMSE, 20-neighbour
    /// normals.
    fn default() -> Self {
        Self {
            method: IcpMethod::PointToPlane,
            max_distances: vec![4.0, 2.0, 1.0, 0.5],
            max_iterations: 30,
            kernel: RobustKernel::Tukey { k: 1.0 },
            rotation_tolerance: 1e-7,
            translation_tolerance: 1e-5,
            fitness_tolerance: 1e-6,
            rmse_tolerance: 1e-6,
            normal_neighbours: 20,
            min_correspondences: 6,
        }
    }
}

/// Outcome of [`icp`].
#[derive(Clone, Debug)]
pub struct IcpResult {
    /// Maps source points onto the target.
    pub target_from_source: Isometry3<f64>,
    /// RMS point-to-point distance of the final correspondences.
    pub rmse: f64,
    /// Fraction of source points with a correspondence within the finest distance.
    pub fitness: f64,
    /// Increments applied, summed over stages.
    pub iterations: usize,
    /// Correspondences at the final transform.
    pub correspondences: usize,
    /// Whether the last stage met a convergence test before its iteration cap.
    pub converged: bool,
}

#[derive(Debug, thiserror::Error, Clone, PartialEq)]
/// Why ICP could not run or converge.
pub enum IcpError {
    #[error("ICP: the source cloud is empty")]
    /// the source has no points
    EmptySource,
    #[error("ICP: the target cloud is empty")]
    /// the target has no points
    EmptyTarget,
    #[error("ICP: invalid options: {0}")]
    /// an option is out of its range
    InvalidOptions(String),
    #[error("ICP: target normals: {given} given for {points} points")]
    /// the target's normals do not match its points
    NormalsMismatch {
        /// normals given
        given: usize,
        /// target points
        points: usize,
    },
    #[error("ICP: only {found} correspondences within {max_distance} (at least {needed} needed)")]
    /// too few source points have a target point within reach
    TooFewCorrespondences {
        /// pairs found
        found: usize,
        /// pairs needed
        needed: usize,
        /// the correspondence distance of the stage
        max_distance: f64,
    },
    #[error("ICP: degenerate geometry, the update is not determined")]
    /// the normal equations are singular (a plane, a line)
    Degenerate,
}

/// A target prepared once for many ICP runs: its kd-tree and (for point-to-plane) its normals.
pub struct IcpTarget<'a> {
    points: &'a [Point3<f64>],
    tree: KdTree,
    normals: Option<Cow<'a, [Vector3<f64>]>>,
}

impl<'a> IcpTarget<'a> {
    /// Builds the kd-tree; normals are estimated later if point-to-plane needs them.
    pub fn new(points: &'a [Point3<f64>]) -> Self {
        Self {
            points,
            tree: KdTree::new(points),
            normals: None,
        }
    }

    /// Uses given normals (one per point; zero vectors are ignored by point-to-plane).
    pub fn with_normals(
        points: &'a [Point3<f64>],
        normals: &'a [Vector3<f64>],
    ) -> Result<Self, IcpError> {
        if normals.len() != points.len() {
            return Err(IcpError::NormalsMismatch {
                given: normals.len(),
                points: points.len(),
            });
        }
        let mut t = Self::new(points);
        t.normals = Some(Cow::Borrowed(normals));
        Ok(t)
    }

    /// Estimates normals by PCA of the `k` nearest neighbours.
    pub fn estimate_normals(&mut self, k: usize) {
        self.normals = Some(Cow::Owned(estimate_normals_with_tree(
            self.points,
            &self.tree,
            k,
        )));
    }

    /// The target's points.
    pub fn points(&self) -> &[Point3<f64>] {
        self.points
    }

    /// The target's kd-tree.
    pub fn tree(&self) -> &KdTree {
        &self.tree
    }

    /// The target's normals, when point-to-plane needs them.
    pub fn normals(&self) -> Option<&[Vector3<f64>]> {
        self.normals.as_deref()
    }
}

/// Aligns `source` to `target` starting from `init` (`target_from_source`); see the module
/// documentation for the algorithm and stopping rules.
pub fn icp(
    source: &[Point3<f64>],
    target: &[Point3<f64>],
    init: &Isometry3<f64>,
    opts: &IcpOptions,
) -> Result<IcpResult, IcpError> {
    if target.is_empty() {
        return Err(IcpError::EmptyTarget);
    }
    validate(source, opts)?;
    let mut t = IcpTarget::new(target);
    if opts.method == IcpMethod::PointToPlane {
        t.estimate_normals(opts.normal_neighbours);
    }
    icp_to_target(source, &t, init, opts)
}

/// As [`icp`] with a prepared target (normals are taken from it; if point-to-plane is asked and
/// the target has none, they are estimated for this call).
pub fn icp_to_target(
    source: &[Point3<f64>],
    target: &IcpTarget<'_>,
    init: &Isometry3<f64>,
    opts: &IcpOptions,
) -> Result<IcpResult, IcpError> {
    if target.points.is_empty() {
        return Err(IcpError::EmptyTarget);
    }
    validate(source, opts)?;
    let estimated;
    let normals: Option<&[Vector3<f64>]> = match (opts.method, target.normals()) {
        (IcpMethod::PointToPoint, _) => None,
        (IcpMethod::PointToPlane, Some(n)) => Some(n),
        (IcpMethod::PointToPlane, None) => {
            estimated =
                estimate_normals_with_tree(target.points, &target.tree, opts.normal_neighbours);
            Some(&estimated)
        }
    };
    let ctx = Ctx {
        source,
        target: target.points,
        tree: &target.tree,
        normals,
        kernel: opts.kernel,
    };

    let mut transform = *init;
    let mut iterations = 0;
    let mut converged = false;
    let mut last = None;
    let mut prev = vec![Match::unknown(); source.len()];
    for &max_distance in &opts.max_distances {
        let mut pass = ctx.pass(&transform, max_distance, &mut prev);
        check_count(&pass, opts, max_distance)?;
        converged = false;
        for _ in 0..opts.max_iterations {
            let delta = ctx.solve(&pass).ok_or(IcpError::Degenerate)?;
            transform = delta * transform;
            iterations += 1;
            let next = ctx.pass(&transform, max_distance, &mut prev);
            check_count(&next, opts, max_distance)?;
            let small_step = delta.rotation.angle() < opts.rotation_tolerance
                && step_translation(&delta, &pass.centre) < opts.translation_tolerance;
            let stalled = (next.fitness(source.len()) - pass.fitness(source.len())).abs()
                < opts.fitness_tolerance
                && (next.rmse() - pass.rmse()).abs() < opts.rmse_tolerance;
            pass = next;
            if small_step || stalled {
                converged = true;
                break;
            }
        }
        last = Some(pass);
    }
    let pass = last.expect("validated: at least one stage");
    Ok(IcpResult {
        target_from_source: transform,
        rmse: pass.rmse(),
        fitness: pass.fitness(source.len()),
        iterations,
        correspondences: pass.count,
        converged,
    })
}

/// Translation of the increment measured at the centre of the moved points (what the points
/// actually move by, independent of where the origin is).
fn step_translation(delta: &Isometry3<f64>, centre: &Point3<f64>) -> f64 {
    (delta * centre - centre).norm()
}

fn validate(source: &[Point3<f64>], opts: &IcpOptions) -> Result<(), IcpError> {
    if source.is_empty() {
        return Err(IcpError::EmptySource);
    }
    if opts.max_distances.is_empty() {
        return Err(IcpError::InvalidOptions(
            "no maximum correspondence distance given".into(),
        ));
    }
    if let Some(d) = opts
        .max_distances
        .iter()
        .find(|d| !(d.is_finite() && **d > 0.0))
    {
        return Err(IcpError::InvalidOptions(format!(
            "maximum correspondence distance {d} is not a positive number"
        )));
    }
    let k = match opts.kernel {
        RobustKernel::L2 => 1.0,
        RobustKernel::Huber { k } | RobustKernel::Tukey { k } | RobustKernel::Cauchy { k } => k,
    };
    if !(k.is_finite() && k > 0.0) {
        return Err(IcpError::InvalidOptions(format!(
            "kernel scale {k} is not a positive number"
        )));
    }
    Ok(())
}

/// RMSE and fitness of `source` against `target` under `transform` for one maximum distance,
/// without moving anything (for evaluating a given alignment).
pub fn evaluate(
    source: &[Point3<f64>],
    target: &IcpTarget<'_>,
    transform: &Isometry3<f64>,
    max_distance: f64,
) -> (f64, f64, usize) {
    if source.is_empty() || target.points.is_empty() {
        return (0.0, 0.0, 0);
    }
    let ctx = Ctx {
        source,
        target: target.points,
        tree: &target.tree,
        normals: None,
        kernel: RobustKernel::L2,
    };
    let pass = ctx.pass(
        transform,
        max_distance,
        &mut vec![Match::unknown(); source.len()],
    );
    (pass.rmse(), pass.fitness(source.len()), pass.count)
}
