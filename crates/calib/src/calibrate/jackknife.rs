//! The spread of the estimate when scans are left out (grouped delete-one jackknife): the
//! covariance two calibrations are compared with ([`crate::compare()`]). It is what the estimate
//! does, whatever the noise model says: on simulated sessions the sandwich covariance was found
//! 2–3× too small in variance along the best-determined combinations (docs/model.md,
//! "Comparing two calibrations"), which would make a comparison cry wolf.
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::cv::hubs;
use super::noise::repeat_groups_of;
use super::Problem;
use crate::identify::{deviation, Identification, IdentifyError};

/// The default number of groups (refits, [`super::CalibrateOptions::jackknife_groups`]): a
/// session of more poses leaves out several at a time.
pub const DEFAULT_GROUPS: usize = 30;

/// Iterations of each refit at most.
const REFIT_ITERATIONS: usize = 2;

/// A jackknife covariance and its degrees of freedom (groups − 1).
#[derive(Clone, Debug)]
pub struct Jackknife {
    /// the covariance of the deviation from the nominal (natural units: mm, rad)
    pub covariance: DMatrix<f64>,
    /// its degrees of freedom: the number of groups left out in turn, less one
    pub dof: usize,
}

/// Each scan's group: the scans of one pose (repeats, several markers) together, anchors of
/// `from-first` pairs never left out (`None`), poses dealt round-robin to at most
/// `jackknife_groups` groups.
fn groups(pb: &Problem) -> (Vec<Option<usize>>, usize) {
    let n = pb.scans.len();
    let thetas: Vec<Vec<f64>> = pb.scans.iter().map(|s| s.theta.clone()).collect();
    let mut unit: Vec<usize> = (0..n).collect();
    for g in repeat_groups_of(&thetas) {
        for &i in &g[1..] {
            unit[i] = unit[g[0]];
        }
    }
    let hub = hubs(n, &pb.pairs);
    let mut firsts: Vec<usize> = (0..n)
        .filter(|&i| unit[i] == i && !hub.contains(&i))
        .collect();
    firsts.sort_unstable();
    let g = firsts.len().min(pb.opts.jackknife_groups);
    let mut group_of_unit = vec![None; n];
    for (k, &u) in firsts.iter().enumerate() {
        group_of_unit[u] = Some(k % g.max(1));
    }
    let of = (0..n)
        .map(|i| {
            if hub.contains(&i) {
                None
            } else {
                group_of_unit[unit[i]]
            }
        })
        .collect();
    (of, g)
}

/// The jackknife of the fit `full` (ridge 0) with positioning variance `s2`: each group left
/// out in turn and the fit redone from `full`; `None` with fewer than three groups.
pub(super) fn jackknife(
    pb: &Problem,
    s2: f64,
    full: &Identification,
) -> Result<Option<Jackknife>, IdentifyError> {
    let (of, g) = groups(pb);
    if g < 3 {
        return Ok(None);
    }
    // each refit starts at the full fit, a few σ/√n from its own optimum: two Gauss–Newton
    // steps reach it (the one-step jackknife is already first-order exact)
    let mut o = pb.opts.identify.clone();
    o.ridge = 0.0;
    o.max_iterations = o.max_iterations.min(REFIT_ITERATIONS);
    let fits: Vec<Vec<f64>> = (0..g)
        .into_par_iter()
        .map(|k| {
            let data = pb.train(Some((&of, k)), s2);
            let robot = data.fit(pb.nominal, &full.robot, &o)?;
            pb.progress.tick();
            Ok(deviation(pb.nominal, &robot))
        })
        .collect::<Result<_, IdentifyError>>()?;
    let p = fits[0].len();
    let mean = fits.iter().fold(DVector::zeros(p), |acc, x| {
        acc + DVector::from_column_slice(x)
    }) / g as f64;
    let mut covariance = DMatrix::zeros(p, p);
    for x in &fits {
        let d = DVector::from_column_slice(x) - &mean;
        covariance += &d * d.transpose();
    }
    covariance *= (g as f64 - 1.0) / g as f64;
    Ok(Some(Jackknife {
        covariance,
        dof: g - 1,
    }))
}
