//! The measurements checked (joint counts, finite values, σ, markers, frames) and their distinct
//! configurations, each evaluated once.
use nalgebra::Vector3;

use super::{IdentifyError, Measurement};
use crate::model::DistanceModel;
use crate::robot::Robot;

/// Checks the data; returns which measurements carry distance information (a pair whose two
/// configurations put the nominal marker at one place, a repeated pose, has none: it is kept
/// out of the fit, and its residual still reported).
pub(super) fn validate(nominal: &Robot, data: &[Measurement]) -> Result<Vec<bool>, IdentifyError> {
    if data.is_empty() {
        return Err(IdentifyError::NoData);
    }
    let n = nominal.dof();
    let m = DistanceModel::new(nominal);
    for (index, d) in data.iter().enumerate() {
        for (which, t) in [("theta_a", &d.theta_a), ("theta_b", &d.theta_b)] {
            if t.len() != n {
                return Err(IdentifyError::JointCount {
                    index,
                    which,
                    expected: n,
                    found: t.len(),
                });
            }
            if t.iter().any(|x| !x.is_finite()) {
                return Err(IdentifyError::NotFinite {
                    index,
                    field: which,
                });
            }
        }
        if !d.distance.is_finite() {
            return Err(IdentifyError::NotFinite {
                index,
                field: "distance",
            });
        }
        check_sigma_and_marker(nominal, index, d.sigma, d.marker)?;
    }
    let point = |t: &[f64], marker: usize| m.marker_point_sc(&m.cache(t), marker);
    let informative: Vec<bool> = data
        .iter()
        .map(|d| {
            (point(&d.theta_a, d.marker) - point(&d.theta_b, d.marker)).norm() >= ZERO_DISTANCE
        })
        .collect();
    if !informative.iter().any(|&x| x) {
        return Err(IdentifyError::ZeroDistance { index: 0 });
    }
    Ok(informative)
}

/// A measurement's σ is positive and finite when given, and its marker is one of the robot's.
pub(super) fn check_sigma_and_marker(
    nominal: &Robot,
    index: usize,
    sigma: Option<f64>,
    marker: usize,
) -> Result<(), IdentifyError> {
    if let Some(s) = sigma {
        if !(s > 0.0 && s.is_finite()) {
            return Err(IdentifyError::BadSigma { index, sigma: s });
        }
    }
    if marker >= nominal.n_markers() {
        return Err(IdentifyError::UnknownMarker {
            index,
            marker,
            markers: nominal.n_markers(),
        });
    }
    Ok(())
}

/// Below this nominal distance (mm) a pair is a repeat of one pose: no distance information.
pub const ZERO_DISTANCE: f64 = 1e-6;

/// The distinct (configuration, marker) points of the data, configurations as cached pairs
/// ([`DistanceModel::cache`]: the joint kinds never change during an identification),
/// and each measurement's two points as indices into them: a scan that is in many pairs is
/// evaluated once.
pub(super) struct Configurations {
    /// each distinct configuration's joint cache
    pub(super) sin_cos: Vec<Vec<(f64, f64)>>,
    /// the marker point of each distinct point
    pub(super) marker: Vec<usize>,
    /// each measurement's two points
    pub(super) pairs: Vec<(usize, usize)>,
}

impl Configurations {
    pub(super) fn of(data: &[Measurement], robot: &Robot) -> Configurations {
        let dm = DistanceModel::new(robot);
        let mut index: std::collections::HashMap<(Vec<u64>, usize), usize> = Default::default();
        let mut sin_cos = Vec::new();
        let mut marker = Vec::new();
        let mut id = |theta: &[f64], m: usize| {
            let key: Vec<u64> = theta.iter().map(|t| t.to_bits()).collect();
            *index.entry((key, m)).or_insert_with(|| {
                sin_cos.push(dm.cache(theta));
                marker.push(m);
                sin_cos.len() - 1
            })
        };
        let pairs = data
            .iter()
            .map(|d| (id(&d.theta_a, d.marker), id(&d.theta_b, d.marker)))
            .collect();
        Configurations {
            sin_cos,
            marker,
            pairs,
        }
    }

    pub(super) fn points(&self, robot: &Robot) -> Vec<Vector3<f64>> {
        let m = DistanceModel::new(robot);
        self.sin_cos
            .iter()
            .zip(&self.marker)
            .map(|(sc, &k)| m.marker_point_sc(sc, k))
            .collect()
    }
}
