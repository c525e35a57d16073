//! Cross-validation grouped by scan: the folds, the candidates' left-out errors, the model
//! choice, and the accuracy the noise model predicts for the left-out pairs.

use nalgebra::DVector;
use rayon::prelude::*;

use super::noise::{estimate_s2, pair_variance, repeat_groups_of, sandwich};
use super::{HeldOutPair, Problem, MIN_NOISE_DOF};
use crate::identify::IdentifyError;
use crate::model::DistanceModel;
use crate::robot::Robot;

pub(super) fn ridge_of(tau: f64) -> f64 {
    if tau.is_finite() {
        1.0 / (tau * tau)
    } else {
        0.0
    }
}

/// Standard error (mean-square units) of the difference of two candidates' cross-validated mean
/// squares, from their per-fold sums of squares (`n` left-out pairs in all): folds, not pairs,
/// are the independent units (pairs of one fold share scans).
pub(super) fn paired_se(a: &[f64], b: &[f64], n: usize) -> f64 {
    let f = a.len();
    if f < 2 || n == 0 {
        return 0.0;
    }
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let m = d.iter().sum::<f64>() / f as f64;
    let var = d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (f - 1) as f64;
    (f as f64 * var).sqrt() / n as f64
}

/// How many standard errors a candidate must beat the nominal by to be used (one-sided ~98%
/// under a normal approximation): a calibration replaces a robot's model only on clear evidence.
pub const NOMINAL_MARGIN_SE: f64 = 2.0;

/// The model choice from per-fold sums of squares of the left-out pairs: `fold_ss[t][f]` of
/// candidate `t`, `nominal[f]` of the nominal, `n` pairs in all. A candidate is eligible when it
/// beats the nominal by more than [`NOMINAL_MARGIN_SE`] standard errors ([`paired_se`]); among the eligible, the one
/// with the least Tikhonov shrinkage within one standard error of the best is chosen (a flat
/// curve keeps the model the data determine; shrinkage is taken when the left-out scans show it
/// helps). Returns the chosen candidate and whether any was eligible; with none, the best
/// candidate, not to be used.
pub(super) fn choose(
    taus: &[f64],
    fold_ss: &[Vec<f64>],
    nominal: &[f64],
    n: usize,
) -> (usize, bool) {
    let total = |v: &[f64]| v.iter().sum::<f64>();
    let nom = total(nominal);
    let eligible: Vec<usize> = (0..taus.len())
        .filter(|&t| {
            (nom - total(&fold_ss[t])) / n.max(1) as f64
                > NOMINAL_MARGIN_SE * paired_se(nominal, &fold_ss[t], n)
        })
        .collect();
    let by_total = |a: &usize, b: &usize| total(&fold_ss[*a]).total_cmp(&total(&fold_ss[*b]));
    let Some(best) = eligible.iter().copied().min_by(by_total) else {
        let best = (0..taus.len())
            .min_by(by_total)
            .expect("at least one candidate");
        return (best, false);
    };
    let chosen = eligible
        .iter()
        .copied()
        .filter(|&t| {
            (total(&fold_ss[t]) - total(&fold_ss[best])) / n.max(1) as f64
                <= paired_se(&fold_ss[t], &fold_ss[best], n)
        })
        .max_by(|&a, &b| taus[a].total_cmp(&taus[b]))
        .unwrap_or(best);
    (chosen, true)
}

/// The cross-validation fold of each scan (`None`: never left out). A scan that is in every
/// fitted pair of its connected group of pairs (the anchor of from-first pairs, one per frame)
/// is never left out, since no fit of that group is possible without it; the scans of one
/// repeated pose share a fold (a pose is never both fitted and scored); the rest go round-robin
/// in their order. The fold count is `folds` limited to 2..=⌊units/2⌋, so that every fold has at
/// least two scans and a pair to score.
pub fn fold_assignment(
    thetas: &[Vec<f64>],
    folds: usize,
    fit_pairs: &[(usize, usize)],
) -> Vec<Option<usize>> {
    fold_assignment_grouped(thetas, folds, fit_pairs, &[])
}

/// [`fold_assignment`] with the scans of each group of `together` (`together[i]`: scan i's
/// group; `None`, or beyond its end: none) in one fold as well, so that a fold leaves out whole
/// groups: scans that predict each other, such as a single-joint sweep ([`sweep_groups`]).
pub fn fold_assignment_grouped(
    thetas: &[Vec<f64>],
    folds: usize,
    fit_pairs: &[(usize, usize)],
    together: &[Option<usize>],
) -> Vec<Option<usize>> {
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let n = thetas.len();
    let mut hub = vec![false; n];
    for h in hubs(n, fit_pairs) {
        hub[h] = true;
    }
    // units: the scans of a repeated pose, and of a group, together; in order of their first
    // scan that is not a hub
    let mut parent: Vec<usize> = (0..n).collect();
    let join = |parent: &mut Vec<usize>, a: usize, b: usize| {
        let (ra, rb) = (root(parent, a), root(parent, b));
        if ra != rb {
            parent[rb.max(ra)] = ra.min(rb);
        }
    };
    for g in repeat_groups_of(thetas) {
        for w in g.windows(2) {
            join(&mut parent, w[0], w[1]);
        }
    }
    let mut first: std::collections::HashMap<usize, usize> = std::collections::HashMap::new();
    for (i, g) in together.iter().enumerate().take(n) {
        if let Some(g) = g {
            match first.get(g) {
                Some(&f) => join(&mut parent, f, i),
                None => {
                    first.insert(*g, i);
                }
            }
        }
    }
    let mut unit_of: Vec<Option<usize>> = vec![None; n];
    let mut unit_of_root: std::collections::HashMap<usize, usize> =
        std::collections::HashMap::new();
    for i in 0..n {
        if hub[i] {
            continue;
        }
        let r = root(&mut parent, i);
        let next = unit_of_root.len();
        unit_of[i] = Some(*unit_of_root.entry(r).or_insert(next));
    }
    let units = unit_of_root.len();
    let k = folds.clamp(2, (units / 2).max(2));
    unit_of.iter().map(|u| u.map(|u| u % k)).collect()
}

/// Fewest scans a single-joint sweep has ([`sweep_groups`]).
pub const MIN_SWEEP: usize = 4;

/// The single-joint sweeps among `thetas`, in their order: runs of at least [`MIN_SWEEP`]
/// consecutive scans in which each differs from the one before in one joint only (by more
/// than 1e-9; the others equal within it), the same joint along the run. Each scan's sweep
/// (numbered in order), `None` outside any; a scan between two sweeps belongs to the first.
pub fn sweep_groups(thetas: &[Vec<f64>]) -> Vec<Option<usize>> {
    const TOL: f64 = 1e-9;
    let n = thetas.len();
    // the one joint that moved from scan i − 1 to scan i
    let moved = |i: usize| -> Option<usize> {
        let (a, b) = (&thetas[i - 1], &thetas[i]);
        let mut changed = (0..a.len().min(b.len())).filter(|&j| (a[j] - b[j]).abs() > TOL);
        match (changed.next(), changed.next()) {
            (Some(j), None) if a.len() == b.len() => Some(j),
            _ => None,
        }
    };
    let mut out = vec![None; n];
    let mut sweeps = 0;
    let mut i = 1;
    while i < n {
        let Some(j) = moved(i) else {
            i += 1;
            continue;
        };
        // the run of steps moving joint j, from scan i − 1
        let start = i - 1;
        let mut end = i;
        while end + 1 < n && moved(end + 1) == Some(j) {
            end += 1;
        }
        let members: Vec<usize> = (start..=end).filter(|&s| out[s].is_none()).collect();
        if members.len() >= MIN_SWEEP {
            for s in members {
                out[s] = Some(sweeps);
            }
            sweeps += 1;
        }
        i = end + 1;
    }
    out
}

/// The hub of each connected component of the pair graph: its first scan that is in every pair
/// of the component (removing it leaves the component with nothing to fit), if there is one.
pub(super) fn hubs(n: usize, pairs: &[(usize, usize)]) -> Vec<usize> {
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let mut parent: Vec<usize> = (0..n).collect();
    for &(a, b) in pairs {
        let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
        parent[ra] = rb;
    }
    let roots: Vec<usize> = (0..n).map(|i| root(&mut parent, i)).collect();
    // a scan is in every pair of its component when its degree is the component's pair count
    // (pairs are distinct scans; a repeated pair counts twice on both sides)
    let mut degree = vec![0usize; n];
    let mut in_component = vec![0usize; n];
    for &(a, b) in pairs {
        degree[a] += 1;
        degree[b] += 1;
        in_component[roots[a]] += 1;
    }
    let mut taken = vec![false; n];
    let mut out: Vec<usize> = Vec::new();
    for i in 0..n {
        let r = roots[i];
        if in_component[r] > 0 && !taken[r] && degree[i] == in_component[r] {
            taken[r] = true;
            out.push(i);
        }
    }
    out
}

/// One fold: its left-out pairs, the nominal's and each candidate's squared errors on them (same
/// pair order for all), each candidate's robot.
struct Fold {
    test: Vec<(usize, usize)>,
    sq_nominal: Vec<f64>,
    sq: Vec<Vec<f64>>,
    robots: Vec<Option<Robot>>,
}

/// The cross-validation, grouped by scan, of every candidate Tikhonov strength.
#[derive(Clone)]
pub(super) struct CrossValidation {
    /// the fold of each scan (`None`: never left out)
    pub(super) fold_of: Vec<Option<usize>>,
    pub(super) folds: usize,
    /// the candidates' Tikhonov strengths (∞: none)
    pub(super) taus: Vec<f64>,
    /// per fold, per candidate: the fitted robot (None where it could not be fitted)
    pub(super) fold_fits: Vec<Vec<Option<Robot>>>,
    /// per fold: its left-out pairs
    pub(super) fold_tests: Vec<Vec<(usize, usize)>>,
    /// per candidate, per scored fold: the sum of squared left-out errors
    pub(super) fold_ss: Vec<Vec<f64>>,
    /// per scored fold: the nominal's
    pub(super) fold_nominal: Vec<f64>,
    /// left-out pairs scored, and folds scored
    pub(super) scored: usize,
    pub(super) folds_scored: usize,
}

/// Partners of each left-out scan among a fold's left-out scans when there are too many of them
/// to score every pair (a random pair graph, [`crate::pairs::random_graph`]); the fitted pairs
/// among them are scored too. Every pair is scored while a frame and marker has at most
/// `TEST_PARTNERS + 1` left-out scans.
pub const TEST_PARTNERS: usize = 20;

/// The pairs fold `f` scores: among its left-out scans `left`, the comparable ones
/// ([`crate::observation::Comparable`]: one frame, marker and placement) with a nominal
/// distance; every pair while few, else a random graph of [`TEST_PARTNERS`] partners (keys from
/// the scan indices and the fold: deterministic) and the fitted pairs among them.
fn fold_test_pairs(pb: &Problem, left: &[usize], f: usize) -> Vec<(usize, usize)> {
    let (scans, rule) = (pb.scans, &pb.opts.comparable);
    let mut test = Vec::new();
    for g in &rule.classes(scans, left) {
        if g.len() <= TEST_PARTNERS + 1 {
            for (x, &a) in g.iter().enumerate() {
                for &b in &g[x + 1..] {
                    test.push((a, b));
                }
            }
            continue;
        }
        let keys: Vec<u64> = g
            .iter()
            .map(|&i| crate::pairs::mix64((i as u64) ^ ((f as u64) << 48)))
            .collect();
        let mut chosen: std::collections::BTreeSet<(usize, usize)> =
            crate::pairs::random_graph(&keys, TEST_PARTNERS)
                .into_iter()
                .map(|(x, y)| (g[x].min(g[y]), g[x].max(g[y])))
                .collect();
        let in_group: std::collections::HashSet<usize> = g.iter().copied().collect();
        chosen.extend(
            pb.pairs
                .iter()
                .filter(|(a, b)| in_group.contains(a) && in_group.contains(b))
                .map(|&(a, b)| (a.min(b), a.max(b))),
        );
        test.extend(chosen);
    }
    test.retain(|&(a, b)| rule.allows(scans, a, b) && pb.informative(a, b));
    test
}

/// Every candidate fitted without fold `f`'s scans and scored on the pairs among them.
fn run_fold(pb: &Problem, fold_of: &[Option<usize>], taus: &[f64], s2: f64, f: usize) -> Fold {
    let scans = pb.scans;
    let kept = |i: usize| fold_of[i] != Some(f);
    let left: Vec<usize> = (0..scans.len()).filter(|&i| !kept(i)).collect();
    // (a fold whose fit is impossible scores nothing, for the nominal as for the candidates)
    let test = fold_test_pairs(pb, &left, f);
    let measured: Vec<f64> = test
        .iter()
        .map(|&(a, b)| (scans[b].centre - scans[a].centre).norm())
        .collect();
    let nominal_sq: Vec<f64> = test
        .iter()
        .zip(&measured)
        .map(|(&(a, b), d)| (d - (pb.points[b] - pb.points[a]).norm()).powi(2))
        .collect();
    let data = pb.train(Some((fold_of, f)), s2);
    let mut robots = vec![None; taus.len()];
    // a candidate that cannot be fitted in a fold scores as the nominal there
    let mut sq = vec![nominal_sq.clone(); taus.len()];
    let mut start = pb.nominal.clone();
    // each left-out scan's marker point under a fitted robot, once per candidate
    let mut point = vec![nalgebra::Vector3::zeros(); scans.len()];
    for (t, &tau) in taus.iter().enumerate() {
        if data.is_empty() {
            break;
        }
        let mut o = pb.opts.identify.clone();
        o.ridge = ridge_of(tau);
        let fitted = data.fit(pb.nominal, &start, &o);
        pb.progress.tick();
        let Ok(fitted) = fitted else {
            continue;
        };
        for &i in &left {
            point[i] = fitted.marker_at(&scans[i].theta, scans[i].marker);
        }
        sq[t] = test
            .iter()
            .zip(&measured)
            .map(|(&(a, b), d)| (d - (point[b] - point[a]).norm()).powi(2))
            .collect();
        start = fitted.clone();
        robots[t] = Some(fitted);
    }
    Fold {
        test,
        sq_nominal: nominal_sq,
        sq,
        robots,
    }
}

/// The folds of the scans ([`fold_assignment_grouped`], the groups of `opts.groups` kept
/// whole), every candidate of `opts.tau_grid` fitted and scored in each (in parallel, gathered
/// in fold order: deterministic).
pub(super) fn cross_validate(pb: &Problem, s2: f64) -> CrossValidation {
    let thetas: Vec<Vec<f64>> = pb.scans.iter().map(|s| s.theta.clone()).collect();
    let fold_of = fold_assignment_grouped(&thetas, pb.opts.folds, pb.fold_pairs(), &pb.opts.groups);
    let mut taus = pb.opts.tau_grid.clone();
    if taus.is_empty() {
        taus.push(f64::INFINITY);
    }
    cross_validate_folds(pb, s2, fold_of, taus)
}

/// [`cross_validate`] of the candidates `taus` (not empty) on the folds `fold_of` (each scan's,
/// `None`: never left out).
pub(super) fn cross_validate_folds(
    pb: &Problem,
    s2: f64,
    fold_of: Vec<Option<usize>>,
    taus: Vec<f64>,
) -> CrossValidation {
    let folds = fold_of.iter().flatten().max().map_or(0, |f| f + 1);
    let fold_results: Vec<Fold> = (0..folds)
        .into_par_iter()
        .map(|f| run_fold(pb, &fold_of, &taus, s2, f))
        .collect();
    let mut cv = CrossValidation {
        fold_fits: Vec::with_capacity(folds),
        fold_tests: Vec::with_capacity(folds),
        fold_ss: vec![Vec::new(); taus.len()],
        fold_nominal: Vec::new(),
        scored: 0,
        folds_scored: 0,
        fold_of,
        folds,
        taus,
    };
    for fr in fold_results {
        // a fold in which no candidate could be fitted is not scored at all
        if fr.robots.iter().any(|r| r.is_some()) && !fr.test.is_empty() {
            cv.fold_nominal.push(fr.sq_nominal.iter().sum());
            for (t, v) in fr.sq.iter().enumerate() {
                cv.fold_ss[t].push(v.iter().sum());
            }
            cv.scored += fr.test.len();
            cv.folds_scored += 1;
            cv.fold_fits.push(fr.robots);
        } else {
            cv.fold_fits.push(vec![None; cv.taus.len()]);
        }
        cv.fold_tests.push(fr.test);
    }
    cv
}

/// What the noise model predicts for the left-out pairs of candidate `best`, fold by fold: the
/// predicted sum of their squared errors, and each one's nominal and calibrated residual.
pub(super) fn predict_held_out(
    pb: &Problem,
    cv: &CrossValidation,
    best: usize,
    s2: f64,
    ridge: f64,
) -> Result<(f64, Vec<HeldOutPair>), IdentifyError> {
    let (nominal, scans) = (pb.nominal, pb.scans);
    let (p, scales) = (pb.scales.len(), &pb.scales);
    let prior_s2 = pb.opts.positioning_prior.map(|x| x * x);
    let most_flexible = (0..cv.taus.len()).find(|&t| !cv.taus[t].is_finite());
    let predict_fold = |f: usize| -> Result<(f64, Vec<HeldOutPair>), IdentifyError> {
        let test = &cv.fold_tests[f];
        let Some(robot) = &cv.fold_fits[f][best] else {
            return Ok((0.0, Vec::new()));
        };
        let train_data = pb.train(Some((&cv.fold_of, f)), s2);
        // a fit object at the fold's solution for the sensitivity (no iteration)
        let mut o0 = pb.opts.identify.clone();
        o0.ridge = ridge;
        o0.max_iterations = 0;
        let at = train_data.identify(nominal, robot, &o0)?;
        pb.progress.tick();
        let fsens = train_data.sensitivity(pb, &at, ridge);
        // the fold's own positioning noise, from its most flexible fit's residuals (the left-out
        // scans do not enter it; the weights keep the session's s², which only affects efficiency)
        let s2f = match most_flexible.and_then(|t| cv.fold_fits[f][t].as_ref()) {
            Some(flex) => {
                let mut o1 = pb.opts.identify.clone();
                o1.ridge = 0.0;
                o1.max_iterations = 0;
                let atf = train_data.identify(nominal, flex, &o1)?;
                let sf = train_data.sensitivity(pb, &atf, 0.0);
                let (e, d) = estimate_s2(&sf, scans);
                if d >= MIN_NOISE_DOF || prior_s2.is_none() {
                    e.max(0.0)
                } else {
                    s2
                }
            }
            None => s2,
        };
        let fcov = sandwich(&fsens.h, scans, s2f);
        let mut fdm = DistanceModel::new_in(robot, Some(&at.reference));
        let mut g = vec![0.0; p];
        let mut ss = 0.0;
        let mut out = Vec::with_capacity(test.len());
        for &(a, b) in test {
            let d_pred = fdm.distance_and_row_marker(
                &scans[a].theta,
                &scans[b].theta,
                scans[a].marker,
                &mut g,
            );
            let gs = DVector::from_iterator(p, g.iter().zip(scales).map(|(x, s)| x * s));
            ss += (gs.transpose() * &fcov * &gs)[(0, 0)].max(0.0) + pair_variance(scans, a, b, s2f);
            let measured = (scans[b].centre - scans[a].centre).norm();
            let nominal_d = (pb.points[b] - pb.points[a]).norm();
            out.push(HeldOutPair {
                a,
                b,
                fold: f,
                nominal_residual: measured - nominal_d,
                calibrated_residual: measured - d_pred,
            });
        }
        Ok((ss, out))
    };
    let predicted: Vec<(f64, Vec<HeldOutPair>)> = (0..cv.folds)
        .into_par_iter()
        .map(predict_fold)
        .collect::<Result<_, _>>()?;
    let mut predicted_ss = 0.0;
    let mut held_out = Vec::new();
    for (ss, pairs_f) in predicted {
        predicted_ss += ss;
        held_out.extend(pairs_f);
    }
    Ok((predicted_ss, held_out))
}

/// The other observations ([`super::Observations::other`]) fitted at the chosen candidate's
/// Tikhonov strength in every scored fold and scored on the same left-out pairs: per scored
/// fold, the sum of squared left-out errors; `None` when it cannot be fitted in some fold
/// (positions of a frame too few to fix it, distances without pairs).
pub(super) fn score_other(
    pb: &Problem,
    cv: &CrossValidation,
    best: usize,
    s2: f64,
) -> Option<Vec<f64>> {
    let mut opts = pb.opts.clone();
    opts.observations = pb.opts.observations.other();
    opts.identify.ridge = ridge_of(cv.taus[best]);
    let other = Problem {
        nominal: pb.nominal,
        scans: pb.scans,
        opts: &opts,
        pairs: pb.pairs.clone(),
        points: pb.points.clone(),
        floor: pb.floor,
        scales: pb.scales.clone(),
        progress: pb.progress,
    };
    let scored: Vec<usize> = (0..cv.folds)
        .filter(|&f| cv.fold_fits[f].iter().any(|r| r.is_some()) && !cv.fold_tests[f].is_empty())
        .collect();
    let per_fold: Vec<Option<f64>> = scored
        .par_iter()
        .map(|&f| {
            let data = other.train(Some((&cv.fold_of, f)), s2);
            if data.is_empty() {
                return None;
            }
            let start = cv.fold_fits[f][best].as_ref().unwrap_or(pb.nominal);
            let fitted = data.fit(pb.nominal, start, &opts.identify);
            pb.progress.tick();
            let fitted = fitted.ok()?;
            Some(
                cv.fold_tests[f]
                    .iter()
                    .map(|&(a, b)| {
                        let m = pb.scans[a].marker;
                        let measured = (pb.scans[b].centre - pb.scans[a].centre).norm();
                        let pred = (fitted.marker_at(&pb.scans[b].theta, m)
                            - fitted.marker_at(&pb.scans[a].theta, m))
                        .norm();
                        (measured - pred).powi(2)
                    })
                    .sum(),
            )
        })
        .collect();
    per_fold.into_iter().collect()
}
