//! The data of one fit of the calibration: the pairs it fits (distances) or the scans it fits
//! (positions, [`Observations::Positions`]), as the identification's measurements, and what each
//! step needs of a fit (the robot, the analysis at a robot, the noise sensitivity).
use super::noise::{pair_variance, sensitivity, sensitivity_positions, Sensitivity};
use super::{Observations, Problem};
use crate::identify::{
    fit_robot, fit_robot_positions, identify_from, identify_positions, Identification,
    IdentifyError, IdentifyOptions, Measurement, Position,
};
use crate::robot::Robot;

/// The measurements of one fit, and which pairs or scans they are.
pub(super) enum TrainData {
    /// distances: the fitted pairs (indices into the scans) and their measurements
    Distances {
        pairs: Vec<(usize, usize)>,
        data: Vec<Measurement>,
    },
    /// positions: the fitted scans and their measurements
    Positions {
        scans: Vec<usize>,
        data: Vec<Position>,
    },
}

impl Problem<'_> {
    /// The data of a fit on every scan but those of fold `f` (`None`: every scan), with the
    /// weights of the positioning variance `s2`.
    pub(super) fn train(&self, fold_of: Option<(&[Option<usize>], usize)>, s2: f64) -> TrainData {
        let kept = |i: usize| fold_of.is_none_or(|(of, f)| of[i] != Some(f));
        match self.opts.observations {
            Observations::Distances => {
                let pairs: Vec<(usize, usize)> = self
                    .pairs
                    .iter()
                    .copied()
                    .filter(|&(a, b)| kept(a) && kept(b))
                    .collect();
                let data = self.data(&pairs, s2);
                TrainData::Distances { pairs, data }
            }
            Observations::Positions => {
                let scans: Vec<usize> = (0..self.scans.len()).filter(|&i| kept(i)).collect();
                let data = scans
                    .iter()
                    .map(|&i| {
                        let s = &self.scans[i];
                        // isotropic: the mean variance of the centre, plus the positioning
                        let var = s.covariance.trace() / 3.0 + s2;
                        Position {
                            theta: s.theta.clone(),
                            centre: s.centre,
                            sigma: Some(var.max(self.floor).sqrt()),
                            marker: s.marker,
                            frame: s.frame,
                        }
                    })
                    .collect();
                TrainData::Positions { scans, data }
            }
        }
    }
}

impl TrainData {
    /// Nothing to fit.
    pub(super) fn is_empty(&self) -> bool {
        match self {
            TrainData::Distances { data, .. } => data.is_empty(),
            TrainData::Positions { data, .. } => data.is_empty(),
        }
    }

    /// The fitted robot alone (cross-validation).
    pub(super) fn fit(
        &self,
        nominal: &Robot,
        start: &Robot,
        opts: &IdentifyOptions,
    ) -> Result<Robot, IdentifyError> {
        match self {
            TrainData::Distances { data, .. } => fit_robot(nominal, start, data, opts),
            TrainData::Positions { data, .. } => fit_robot_positions(nominal, start, data, opts),
        }
    }

    /// The identification with its analysis (from `start`; `max_iterations = 0`: at `start`).
    pub(super) fn identify(
        &self,
        nominal: &Robot,
        start: &Robot,
        opts: &IdentifyOptions,
    ) -> Result<Identification, IdentifyError> {
        match self {
            TrainData::Distances { data, .. } => identify_from(nominal, start, data, opts),
            TrainData::Positions { data, .. } => identify_positions(nominal, start, data, opts),
        }
    }

    /// How a fit at `fit` moves with the scans' errors ([`Sensitivity`]).
    pub(super) fn sensitivity(
        &self,
        pb: &Problem,
        fit: &Identification,
        ridge: f64,
    ) -> Sensitivity {
        match self {
            TrainData::Distances { pairs, data } => {
                sensitivity(pb.nominal, fit, pb.scans, pairs, data, ridge)
            }
            TrainData::Positions { scans, data } => {
                sensitivity_positions(pb.nominal, fit, pb.scans, scans, data, ridge)
            }
        }
    }
}

/// σ (mm) of each of `pairs`' distances under the noise model.
pub(super) fn pair_sigmas(pb: &Problem, pairs: &[(usize, usize)], s2: f64) -> Vec<f64> {
    pairs
        .iter()
        .map(|&(a, b)| pair_variance(pb.scans, a, b, s2).sqrt())
        .collect()
}
