//! What an identification fits, as one interface for the solver: distances between two marker
//! points of one frame (the paper's model, eq. 21), or marker positions compared through each
//! frame's unknown rigid transform ([`super::positions`]).
use nalgebra::DMatrix;

use super::cost::{residuals, weighted_jacobian};
use super::data::{validate, Configurations};
use super::{IdentifyError, Measurement};
use crate::model::AxisFrame;
use crate::robot::Robot;

/// The rows' weights, shared by every kind of rows.
pub(super) struct RowWeights {
    /// rows that the robust loss and the statistics take together: 1 (a distance) or 3 (the
    /// coordinates of a position)
    pub(super) group: usize,
    /// each row's weight 1/σ (0: not fitted)
    pub(super) base_w: Vec<f64>,
    /// which rows are fitted
    pub(super) informative: Vec<bool>,
    /// the objective's rounding level: residuals of exact data are a few ulps of the values
    pub(super) floor: f64,
    /// parameters fitted beside the robot's and profiled out (6 a frame for positions): the
    /// degrees of freedom of the residuals are the rows less these and the rank
    pub(super) profiled: usize,
}

/// The rows an identification fits: their weights, their residuals at a robot and their
/// Jacobian (of the model's prediction, scaled and weighted).
pub(super) trait Observed: Sync {
    /// the rows' weights
    fn weights(&self) -> &RowWeights;
    /// see [`RowWeights::group`]
    fn group(&self) -> usize {
        self.weights().group
    }
    /// see [`RowWeights::base_w`]
    fn base_weights(&self) -> &[f64] {
        &self.weights().base_w
    }
    /// see [`RowWeights::informative`]
    fn informative(&self) -> &[bool] {
        &self.weights().informative
    }
    /// see [`RowWeights::floor`]
    fn floor(&self) -> f64 {
        self.weights().floor
    }
    /// measured − predicted at `robot`, per row
    fn residuals(&self, robot: &Robot, out: &mut [f64]);
    /// each frame's transform at `robot` (positions; none for distances)
    fn frames(&self, _robot: &Robot) -> Vec<crate::se3::Rigid> {
        Vec::new()
    }
    /// `∂ predicted / ∂ parameters` at `robot` in the frames that follow `reference`, columns
    /// scaled by `col_scale`, rows by `row_scale`
    fn jacobian(
        &self,
        robot: &Robot,
        reference: &[AxisFrame],
        col_scale: &[f64],
        row_scale: &[f64],
    ) -> DMatrix<f64>;
}

/// Distances between the marker points of two configurations (eq. 21).
pub(super) struct Distances<'a> {
    data: &'a [Measurement],
    cfg: Configurations,
    weights: RowWeights,
}

impl<'a> Distances<'a> {
    pub(super) fn new(nominal: &Robot, data: &'a [Measurement]) -> Result<Self, IdentifyError> {
        let informative = validate(nominal, data)?;
        let base_w: Vec<f64> = data
            .iter()
            .zip(&informative)
            .map(|(d, &i)| {
                if i {
                    d.sigma.map_or(1.0, |s| 1.0 / s)
                } else {
                    0.0
                }
            })
            .collect();
        let floor: f64 = data
            .iter()
            .zip(&base_w)
            .map(|(d, w)| (8.0 * f64::EPSILON * d.distance * w).powi(2))
            .sum();
        Ok(Distances {
            data,
            cfg: Configurations::of(data, nominal),
            weights: RowWeights {
                group: 1,
                base_w,
                informative,
                floor,
                profiled: 0,
            },
        })
    }
}

impl Observed for Distances<'_> {
    fn weights(&self) -> &RowWeights {
        &self.weights
    }

    fn residuals(&self, robot: &Robot, out: &mut [f64]) {
        residuals(robot, self.data, &self.cfg, out);
    }

    fn jacobian(
        &self,
        robot: &Robot,
        reference: &[AxisFrame],
        col_scale: &[f64],
        row_scale: &[f64],
    ) -> DMatrix<f64> {
        weighted_jacobian(robot, reference, &self.cfg, col_scale, row_scale)
    }
}
