//! Observability indices O1, O3, O4, O5 of the scaled distance Jacobian (eq. 21).

use super::{Indices, Layout, Pairing};
#[cfg(doc)]
use crate::identifiability::rank_threshold;
use crate::identifiability::Spectrum;
use crate::robot::Robot;

fn pairs_of(configurations: &[Vec<f64>], layout: Layout) -> Vec<crate::pairs::Pair> {
    layout
        .index_pairs(configurations.len())
        .into_iter()
        .map(|(i, j)| crate::pairs::Pair {
            a: configurations[i].clone(),
            b: configurations[j].clone(),
        })
        .collect()
}

/// Indices from singular values (descending), keeping the `rank` leading ones.
fn indices_from(sigma: &[f64], rank: usize, pairs: usize) -> Indices {
    if rank == 0 || pairs == 0 {
        return Indices {
            o1: 0.0,
            o3: 0.0,
            o4: 0.0,
            o5: 0.0,
            rank: 0,
            pairs,
        };
    }
    let s = &sigma[..rank];
    let log_mean = s.iter().map(|x| x.ln()).sum::<f64>() / rank as f64;
    Indices {
        o1: log_mean.exp() / (pairs as f64).sqrt(),
        o3: s[rank - 1],
        o4: s[rank - 1] * s[rank - 1] / s[0],
        o5: 1.0 / s.iter().map(|x| 1.0 / x).sum::<f64>(),
        rank,
        pairs,
    }
}

/// Observability indices of the scaled distance Jacobian (eq. 21, columns scaled as in
/// [`crate::identifiability`]) over the pairs `pairing` forms among `configurations`, computed
/// from its `k` singular values above [`rank_threshold`] (the rank-deficient directions, e.g. the
/// 6 rigid motions, are dropped). Pairs with zero nominal distance are skipped.
pub fn indices(robot: &Robot, configurations: &[Vec<f64>], pairing: Pairing) -> Indices {
    indices_in(
        robot,
        configurations,
        Layout::single(pairing, configurations.len()),
    )
}

/// [`indices`] with the pairs of `layout` (stations); every marker point of the robot is measured
/// in each pair (one row per marker).
pub fn indices_in(robot: &Robot, configurations: &[Vec<f64>], layout: Layout) -> Indices {
    indices_of(robot, &pairs_of(configurations, layout))
}

/// [`indices`] of given pairs (a session's own, e.g. a random pair graph); every marker point of
/// the robot is measured in each pair.
pub fn indices_of(robot: &Robot, pairs: &[crate::pairs::Pair]) -> Indices {
    let jac = crate::identifiability::scaled_jacobian(robot, pairs);
    let rows = jac.nrows();
    if rows == 0 {
        return indices_from(&[], 0, 0);
    }
    let spec = Spectrum::new(jac);
    let (rank, _) = spec.rank();
    let s: Vec<f64> = spec.sigma.iter().copied().collect();
    indices_from(&s, rank, rows)
}
