//! Greedy D-optimal start and exchange passes over the candidate pool (low-rank updates of
//! `JᵀJ` in the reduced space), and the sequential choice of the next configuration.

use nalgebra::{DMatrix, DVectorView, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::candidates::{candidates, planning_limits, random_in};
use super::indices::indices_in;
use super::loads::{extend_row, Loads};
use super::prediction::predict_loaded;
use super::{
    Criterion, Layout, Plan, PlanError, PlanOptions, MAX_CANDIDATES, VALIDATION_CONFIGURATIONS,
};
use crate::gravity::GravityModel;
use crate::identifiability::{rank_threshold, Spectrum};
use crate::model::{self, DistanceModel};
use crate::robot::Robot;

/// The scaled distance rows of pairs of configurations (eq. 21, columns as
/// [`model::column_scales`]), each followed by the compliance columns of the loaded joints when
/// the robot's masses are given ([`super::loads`]).
struct RowMaker<'a> {
    dm: DistanceModel,
    scales: Vec<f64>,
    /// geometric parameters (the rows' first columns)
    p0: usize,
    loads: Option<(&'a GravityModel, Loads)>,
}

/// What [`RowMaker::row`] needs of one configuration.
struct Prepared {
    sc: Vec<(f64, f64)>,
    /// `[marker][loaded joint]`: the compliance columns of each marker point
    columns: Vec<Vec<Vector3<f64>>>,
}

impl<'a> RowMaker<'a> {
    /// The loaded joints are those of the candidate pool `cands`.
    fn new(robot: &Robot, cands: &[Vec<f64>], gravity: Option<&'a GravityModel>) -> RowMaker<'a> {
        let mut scales = model::column_scales(robot);
        let p0 = scales.len();
        let loads = gravity.and_then(|g| Loads::new(robot, g, cands).map(|l| (g, l)));
        if let Some((_, l)) = &loads {
            scales.extend(&l.scale);
        }
        RowMaker {
            dm: DistanceModel::new(robot),
            scales,
            p0,
            loads,
        }
    }

    fn width(&self) -> usize {
        self.scales.len()
    }

    fn prepare(&self, robot: &Robot, configurations: &[Vec<f64>]) -> Vec<Prepared> {
        let columns = match &self.loads {
            Some((g, l)) => l.all_columns(robot, g, configurations),
            None => vec![vec![Vec::new(); robot.n_markers()]; configurations.len()],
        };
        configurations
            .iter()
            .zip(columns)
            .map(|(t, columns)| Prepared {
                sc: self.dm.cache(t),
                columns,
            })
            .collect()
    }

    /// The row of marker `mk` between `a` and `b` into `row` (`width()` values).
    fn row(&mut self, a: &Prepared, b: &Prepared, mk: usize, row: &mut [f64]) {
        let p0 = self.p0;
        let d = self
            .dm
            .distance_and_row_marker_sc(&a.sc, &b.sc, mk, &mut row[..p0]);
        for (x, s) in row.iter_mut().zip(&self.scales) {
            *x *= s;
        }
        if self.loads.is_some() {
            if d > 1e-9 {
                let u =
                    (self.dm.marker_point_sc(&b.sc, mk) - self.dm.marker_point_sc(&a.sc, mk)) / d; // eq. (19)
                extend_row(&mut row[p0..], &u, &a.columns[mk], &b.columns[mk]);
            } else {
                row[p0..].fill(0.0);
            }
        }
    }
}

/// Reduced (identifiable-subspace) Jacobian rows of every candidate pair, one per marker point.
struct Pool {
    m: usize,
    k: usize,
    /// marker points measured in each pair
    markers: usize,
    /// k × markers·m(m−1)/2: the reduced rows of each pair (i < j), packed upper triangle
    /// ([`Pool::index`]), the pair's markers in consecutive columns
    rows: DMatrix<f64>,
    /// regularization of the information matrix (see [`Selector::score`])
    delta: f64,
}

impl Pool {
    /// First column of pair `(i, j)`, `i ≠ j`, in the packed upper triangle (its `markers`
    /// columns follow).
    #[inline]
    fn index(&self, a: usize, b: usize) -> usize {
        let (i, j) = if a < b { (a, b) } else { (b, a) };
        (i * self.m - i * (i + 1) / 2 + (j - i - 1)) * self.markers
    }

    /// The pool of `cands`, with the compliance columns of `gravity`'s loaded joints.
    fn new(
        robot: &Robot,
        cands: &[Vec<f64>],
        gravity: Option<&GravityModel>,
    ) -> Result<Pool, PlanError> {
        let m = cands.len();
        let nm = robot.n_markers();
        let n_pairs = m * (m - 1) / 2;
        if n_pairs * nm > MAX_CANDIDATES * (MAX_CANDIDATES - 1) / 2 {
            // the pool's memory: one row per pair and marker
            return Err(PlanError::TooManyCandidates(m));
        }
        let n_rows = n_pairs * nm;
        let mut maker = RowMaker::new(robot, cands, gravity);
        let p = maker.width();
        let prepared = maker.prepare(robot, cands);
        let mut row = vec![0.0; p];
        let mut each_pair = |set: &[Prepared], f: &mut dyn FnMut(usize, &[f64])| {
            let mut r = 0;
            for i in 0..set.len() {
                for j in i + 1..set.len() {
                    for mk in 0..nm {
                        maker.row(&set[i], &set[j], mk, &mut row);
                        f(r, &row);
                        r += 1;
                    }
                }
            }
        };
        // The identifiable subspace of the whole pool: every selection's null space contains the
        // pool's, so a selection's non-zero singular values are those of its rows times V_K.
        // V_K from the R factor of the pool's Jacobian, accumulated block by block (JᵀJ = RᵀR, so
        // R has the same singular values and right vectors), then the project's Jacobi SVD.
        const BLOCK: usize = 4096;
        let mut stack = DMatrix::<f64>::zeros(p + BLOCK, p);
        let mut filled = p; // the first p rows hold the current R
        let fold = |stack: &mut DMatrix<f64>, filled: usize| {
            let r = stack.rows(0, filled).into_owned().qr().r();
            stack.fill(0.0);
            stack.view_mut((0, 0), (r.nrows(), p)).copy_from(&r);
        };
        each_pair(&prepared, &mut |_, x| {
            if filled == p + BLOCK {
                fold(&mut stack, filled);
                filled = p;
            }
            stack.row_mut(filled).copy_from_slice(x);
            filled += 1;
        });
        fold(&mut stack, filled);
        let spec = Spectrum::new(stack.rows(0, p).into_owned());
        let s1 = spec.sigma[0];
        let tau = rank_threshold(s1, n_rows, p); // the rows of the whole pool, as in `analyze`
        let k = spec.sigma.iter().filter(|&&x| x > tau && x > 0.0).count();
        if k == 0 {
            return Err(PlanError::NoInformation);
        }
        let vk_t = spec.v.columns(0, k).transpose();
        let mut rows = DMatrix::<f64>::zeros(k, n_rows);
        let mut mean_sq = 0.0;
        each_pair(&prepared, &mut |r, x| {
            let mut col = rows.column_mut(r);
            col.gemv(1.0, &vk_t, &DVectorView::from_slice(x, x.len()), 0.0);
            mean_sq += col.norm_squared();
        });
        mean_sq /= n_rows.max(1) as f64;
        Ok(Pool {
            m,
            k,
            markers: nm,
            rows,
            delta: 1e-9 * mean_sq.max(f64::MIN_POSITIVE),
        })
    }
}

/// Comparable score of an information matrix: `(criterion, regularized log det)`, compared
/// lexicographically (the log det breaks ties, e.g. between rank-deficient sets whose index is 0).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Score {
    crit: f64,
    logdet: f64,
}

impl Score {
    fn better_than(&self, o: &Score) -> bool {
        let tol = 1e-12;
        if self.crit > o.crit * (1.0 + tol) + f64::MIN_POSITIVE {
            return true;
        }
        if self.crit < o.crit * (1.0 - tol) {
            return false;
        }
        self.logdet > o.logdet + tol * o.logdet.abs().max(1.0)
    }
}

struct Selector<'a> {
    pool: &'a Pool,
    layout: Layout,
    partners: Vec<usize>,
}

impl<'a> Selector<'a> {
    /// The rows of pair `(a, b)`, one column per marker point.
    fn rows(&self, a: usize, b: usize) -> nalgebra::DMatrixView<'a, f64> {
        self.pool
            .rows
            .columns(self.pool.index(a, b), self.pool.markers)
    }

    /// Adds `sign × Σ r rᵀ` over the pair's rows to `info`.
    fn add(&self, info: &mut DMatrix<f64>, a: usize, b: usize, sign: f64) {
        let r = self.rows(a, b);
        for c in r.column_iter() {
            info.ger(sign, &c, &c, 1.0);
        }
    }

    /// Adds `sign ×` the rows of the pairs position `pos` (holding candidate `cand`) forms with the
    /// other positions of `sel` (`sel.len()` positions, `sel[pos]` ignored).
    fn apply(
        &mut self,
        info: &mut DMatrix<f64>,
        sel: &[usize],
        pos: usize,
        cand: usize,
        sign: f64,
    ) {
        let mut partners = std::mem::take(&mut self.partners);
        self.layout.partners(pos, sel.len(), &mut partners);
        for &j in &partners {
            self.add(info, cand, sel[j], sign);
        }
        self.partners = partners;
    }

    fn info(&mut self, sel: &[usize]) -> DMatrix<f64> {
        let k = self.pool.k;
        let mut info = DMatrix::zeros(k, k);
        for (i, j) in self.layout.index_pairs(sel.len()) {
            self.add(&mut info, sel[i], sel[j], 1.0);
        }
        info
    }

    /// Score of `info = J_Sᵀ J_S` in the reduced space. The criterion is O1 as the regularized
    /// `log det(info + δI)` (monotone in O1 at a fixed number of pairs), or O3/O4/O5 from the
    /// eigenvalues `λ = σ²` (0 while `info` is rank-deficient in the reduced space).
    fn score(&self, info: &DMatrix<f64>, criterion: Criterion) -> Score {
        let k = self.pool.k;
        let mut reg = info.clone();
        for i in 0..k {
            reg[(i, i)] += self.pool.delta;
        }
        let logdet = match reg.cholesky() {
            Some(ch) => 2.0 * ch.l_dirty().diagonal().iter().map(|x| x.ln()).sum::<f64>(),
            None => f64::NEG_INFINITY,
        };
        let crit = match criterion {
            Criterion::O1 => logdet,
            _ => {
                let ev = info.clone().symmetric_eigenvalues();
                let max = ev.max().max(0.0);
                let min = ev.min();
                let s1 = max.sqrt();
                // same scale-aware rule as the rank (σ > τ), on σ = √λ
                let tau = rank_threshold(s1, self.pool.markers * self.pool.m * self.pool.m / 2, k);
                if !(min > 0.0 && min.sqrt() > tau) {
                    0.0
                } else {
                    match criterion {
                        Criterion::O3 => min.sqrt(),
                        Criterion::O4 => min / s1,
                        _ => 1.0 / ev.iter().map(|l| 1.0 / l.sqrt()).sum::<f64>(),
                    }
                }
            }
        };
        Score { crit, logdet }
    }
}

/// Greedy D-optimal addition, then exchange passes maximizing `criterion`. Returns the selected
/// candidate indices in scan order, the passes run and the swaps accepted.
fn select(pool: &Pool, layout: Layout, criterion: Criterion) -> (Vec<usize>, usize, usize) {
    let m = pool.m;
    let scans = layout.scans;
    let mut s = Selector {
        pool,
        layout,
        partners: Vec::new(),
    };
    // start: the pair with the largest rows (what one pair adds to log det(δI + ·))
    let (mut b0, mut b1, mut best) = (0, 1, -1.0);
    for i in 0..m {
        for j in i + 1..m {
            let n = s.rows(i, j).norm_squared();
            if n > best {
                (b0, b1, best) = (i, j, n);
            }
        }
    }
    let mut sel = vec![b0, b1];
    let mut used = vec![false; m];
    used[b0] = true;
    used[b1] = true;
    let mut info = s.info(&sel);
    // greedy addition (D-optimal: regularized log det)
    while sel.len() < scans {
        let pos = sel.len();
        sel.push(usize::MAX);
        let mut best: Option<(usize, Score, DMatrix<f64>)> = None;
        for (c, _) in used.iter().enumerate().filter(|(_, u)| !**u) {
            let mut trial = info.clone();
            s.apply(&mut trial, &sel, pos, c, 1.0);
            let sc = s.score(&trial, Criterion::O1);
            if best.as_ref().is_none_or(|(_, b, _)| sc.better_than(b)) {
                best = Some((c, sc, trial));
            }
        }
        let (c, _, trial) = best.expect("scans ≤ candidates");
        sel[pos] = c;
        used[c] = true;
        info = trial;
    }
    // exchange passes on the chosen criterion
    let mut current = s.score(&info, criterion);
    let (mut passes, mut swaps) = (0, 0);
    for _ in 0..50 {
        passes += 1;
        let mut improved = false;
        for pos in 0..sel.len() {
            let mut minus = info.clone();
            s.apply(&mut minus, &sel, pos, sel[pos], -1.0);
            let mut best: Option<(usize, Score)> = None;
            for (c, _) in used.iter().enumerate().filter(|(_, u)| !**u) {
                let mut trial = minus.clone();
                s.apply(&mut trial, &sel, pos, c, 1.0);
                let sc = s.score(&trial, criterion);
                let bar = best.as_ref().map_or(&current, |(_, b)| b);
                if sc.better_than(bar) {
                    best = Some((c, sc));
                }
            }
            if let Some((c, sc)) = best {
                used[sel[pos]] = false;
                used[c] = true;
                sel[pos] = c;
                info = s.info(&sel); // from scratch: no drift from repeated updates
                current = sc;
                swaps += 1;
                improved = true;
            }
        }
        if !improved {
            break;
        }
    }
    (sel, passes, swaps)
}

/// Plan the scans: candidates ([`candidates`]), selection maximizing `opts.criterion` over the
/// pairs `opts.pairing` forms (greedy addition, then exchange passes), the indices of the chosen
/// set ([`indices`](super::indices)) and the expected accuracy ([`predict`](super::predict)) against
/// [`VALIDATION_CONFIGURATIONS`] random held-out configurations within the same reduced limits.
/// Deterministic for a seed.
pub fn plan(robot: &Robot, opts: &PlanOptions) -> Result<Plan, PlanError> {
    if opts.scans < 2 {
        return Err(PlanError::TooFewScans(opts.scans));
    }
    if opts.candidates < opts.scans {
        return Err(PlanError::TooFewCandidates {
            scans: opts.scans,
            candidates: opts.candidates,
        });
    }
    if opts.candidates > MAX_CANDIDATES {
        return Err(PlanError::TooManyCandidates(opts.candidates));
    }
    let ok = |x: f64| x.is_finite() && x >= 0.0;
    if !ok(opts.noise_sigma) || !ok(opts.joint_sigma) {
        return Err(PlanError::BadNoise);
    }
    if opts.frames == 0 || opts.frames * 2 > opts.scans {
        return Err(PlanError::BadFrames {
            frames: opts.frames,
            scans: opts.scans,
        });
    }
    let layout = Layout {
        pairing: opts.pairing,
        frames: opts.frames,
        scans: opts.scans,
    };
    let cands = candidates(robot, opts)?;
    let pool = Pool::new(robot, &cands, opts.gravity.as_ref())?;
    let (sel, exchange_passes, swaps) = select(&pool, layout, opts.criterion);
    let configurations: Vec<Vec<f64>> = sel.iter().map(|&i| cands[i].clone()).collect();
    let limits = planning_limits(robot, opts.margin)?;
    // held-out configurations from their own stream of the seed
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x5eed_0f4e_1d00_0000_u64);
    let validation: Vec<Vec<f64>> = (0..VALIDATION_CONFIGURATIONS)
        .map(|_| random_in(&limits, &mut rng))
        .collect();
    let prediction = predict_loaded(
        robot,
        &configurations,
        layout,
        (opts.noise_sigma, opts.joint_sigma),
        &validation,
        opts.gravity.as_ref(),
    );
    Ok(Plan {
        indices: indices_in(robot, &configurations, layout),
        configurations,
        prediction,
        validation,
        candidates: cands.len(),
        exchange_passes,
        swaps,
    })
}

/// The next configuration to scan given the configurations `taken` (rad, scan order): the
/// candidate of `candidates(robot, opts)` that adds the most information (D-optimal: the
/// regularized `log det` of the reduced information matrix) to the pairs `opts.pairing` forms
/// with the taken scans, every marker point measured. Sequential selection for a session being
/// scanned (`pipeline watch`); deterministic for a seed.
pub fn next_configuration(
    robot: &Robot,
    taken: &[Vec<f64>],
    opts: &PlanOptions,
) -> Result<Vec<f64>, PlanError> {
    let cands = candidates(robot, opts)?;
    if taken.len() + cands.len() > MAX_CANDIDATES {
        return Err(PlanError::TooManyCandidates(taken.len() + cands.len()));
    }
    let mut all: Vec<Vec<f64>> = taken.to_vec();
    all.extend(cands.iter().cloned());
    if all.len() < 2 {
        return Err(PlanError::TooFewCandidates {
            scans: 2,
            candidates: all.len(),
        });
    }
    let pool = Pool::new(robot, &all, opts.gravity.as_ref())?;
    let t = taken.len();
    let layout = Layout::single(opts.pairing, t + 1);
    let mut s = Selector {
        pool: &pool,
        layout,
        partners: Vec::new(),
    };
    let mut sel: Vec<usize> = (0..t).collect();
    let info = s.info(&sel);
    sel.push(usize::MAX);
    let mut best: Option<(usize, Score)> = None;
    for c in t..all.len() {
        let mut trial = info.clone();
        s.apply(&mut trial, &sel, t, c, 1.0);
        let sc = s.score(&trial, Criterion::O1);
        if best.as_ref().is_none_or(|(_, b)| sc.better_than(b)) {
            best = Some((c, sc));
        }
    }
    let (c, _) = best.expect("at least one candidate");
    Ok(all[c].clone())
}
