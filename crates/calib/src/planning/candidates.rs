//! Candidate configurations: random within the limits minus the margin, the paper's section 2.2
//! scheme, or both.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{CandidateMethod, PlanError, PlanOptions};
use crate::pairs::MIN_MOTION;
use crate::robot::Robot;

/// Limits minus the margin, per joint.
pub(super) fn planning_limits(robot: &Robot, margin: f64) -> Result<Vec<(f64, f64)>, PlanError> {
    if !(margin.is_finite() && margin >= 0.0) {
        return Err(PlanError::BadMargin(margin));
    }
    (0..robot.dof())
        .map(|i| {
            let (lo, hi) = robot.limits_or_default(i);
            let margin = robot.joints[i].step_like(margin);
            if hi - lo <= 2.0 * margin {
                Err(PlanError::MarginTooLarge {
                    joint: i + 1,
                    name: robot.joints[i].name.clone(),
                    lo_deg: lo.to_degrees(),
                    hi_deg: hi.to_degrees(),
                    margin_deg: margin.to_degrees(),
                })
            } else {
                Ok((lo + margin, hi - margin))
            }
        })
        .collect()
}

pub(super) fn random_in(limits: &[(f64, f64)], rng: &mut impl Rng) -> Vec<f64> {
    limits
        .iter()
        .map(|&(lo, hi)| rng.random_range(lo..=hi))
        .collect()
}

/// A joint value in `(lo, hi)` at least `min` (the joint's [`MIN_MOTION`]) from each of `avoid`
/// (best effort: 100 tries).
fn angle_away(lim: (f64, f64, f64), avoid: &[f64], rng: &mut impl Rng) -> f64 {
    let (lo, hi, min) = lim;
    let mut x = rng.random_range(lo..=hi);
    for _ in 0..100 {
        if avoid.iter().all(|a| (x - a).abs() >= min) {
            break;
        }
        x = rng.random_range(lo..=hi);
    }
    x
}

/// One round of the paper's section 2.2 scheme as configurations (without home): for every joint
/// i the two ends of a rotate-joint measurement (eq. 23, others at home); for every joint i ≥ 2
/// the far end of a from-initial measurement (joints i−1 and i turned, eq. 29) and the two ends of
/// an adjacent-locked measurement (joint i locked away from home, joint i−1 at two angles,
/// eq. 34). `5n − 3` configurations.
fn paper_round(home: &[f64], limits: &[(f64, f64, f64)], rng: &mut impl Rng) -> Vec<Vec<f64>> {
    let n = home.len();
    let mut out = Vec::with_capacity(5 * n);
    for i in 0..n {
        let t1 = angle_away(limits[i], &[home[i]], rng);
        let t2 = angle_away(limits[i], &[home[i], t1], rng);
        for t in [t1, t2] {
            let mut c = home.to_vec();
            c[i] = t;
            out.push(c);
        }
    }
    for i in 1..n {
        let mut c = home.to_vec();
        c[i - 1] = angle_away(limits[i - 1], &[home[i - 1]], rng);
        c[i] = angle_away(limits[i], &[home[i]], rng);
        out.push(c);
    }
    for i in 1..n {
        let locked = angle_away(limits[i], &[home[i]], rng);
        let t1 = angle_away(limits[i - 1], &[home[i - 1]], rng);
        let t2 = angle_away(limits[i - 1], &[home[i - 1], t1], rng);
        for t in [t1, t2] {
            let mut c = home.to_vec();
            c[i] = locked;
            c[i - 1] = t;
            out.push(c);
        }
    }
    out
}

/// The candidate pool of [`plan`](super::plan) (rad), all within the limits minus `opts.margin`.
/// `Random`: `candidates` uniform draws. `Paper`: home (0, clamped into the reduced range), then
/// rounds of the section 2.2 scheme with fresh angles, truncated to `candidates`. `Mixed`: home and
/// one round, then uniform draws up to `candidates`.
pub fn candidates(robot: &Robot, opts: &PlanOptions) -> Result<Vec<Vec<f64>>, PlanError> {
    let limits = planning_limits(robot, opts.margin)?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let m = opts.candidates;
    let home: Vec<f64> = limits
        .iter()
        .map(|&(lo, hi)| 0.0f64.clamp(lo, hi))
        .collect();
    // (lo, hi, smallest motion) per joint: a prismatic joint's MIN_MOTION is a share of its travel
    let moves: Vec<(f64, f64, f64)> = limits
        .iter()
        .zip(&robot.joints)
        .map(|(&(lo, hi), j)| (lo, hi, j.step_like(MIN_MOTION)))
        .collect();
    let mut out: Vec<Vec<f64>> = Vec::with_capacity(m + 5 * robot.dof());
    match opts.method {
        CandidateMethod::Random => {}
        CandidateMethod::Paper => {
            out.push(home.clone());
            while out.len() < m {
                out.extend(paper_round(&home, &moves, &mut rng));
            }
        }
        CandidateMethod::Mixed => {
            out.push(home.clone());
            out.extend(paper_round(&home, &moves, &mut rng));
        }
    }
    out.truncate(m);
    while out.len() < m {
        out.push(random_in(&limits, &mut rng));
    }
    Ok(out)
}
