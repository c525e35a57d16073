//! What an identification fits, as one interface for the solver: distances between two marker
//! points of one frame (the paper's model, eq. 21), or marker positions compared through each
//! frame's unknown rigid transform ([`super::positions`]).
use nalgebra::DMatrix;

use super::cost::{residuals, weighted_jacobian};
use super::data::{validate, Configurations};
use super::{IdentifyError, Measurement};
use crate::model::AxisFrame;
use crate::robot::Robot;

/// The rows an identification fits: their weights, their residuals at a robot and their
/// Jacobian (of the model's prediction, scaled and weighted).
pub(super) trait Observed: Sync {
    /// rows that the robust loss and the statistics take together: 1 (a distance) or 3 (the
    /// coordinates of a position)
    fn group(&self) -> usize;
    /// each row's weight 1/σ (0: not fitted)
    fn base_weights(&self) -> &[f64];
    /// which rows are fitted
    fn informative(&self) -> &[bool];
    /// the objective's rounding level: residuals of exact data are a few ulps of the values
    fn floor(&self) -> f64;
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
    base_w: Vec<f64>,
    informative: Vec<bool>,
    floor: f64,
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
            base_w,
            informative,
            floor,
        })
    }
}

impl Observed for Distances<'_> {
    fn group(&self) -> usize {
        1
    }

    fn base_weights(&self) -> &[f64] {
        &self.base_w
    }

    fn informative(&self) -> &[bool] {
        &self.informative
    }

    fn floor(&self) -> f64 {
        self.floor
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
