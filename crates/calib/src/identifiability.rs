//! Identifiability (the paper's section 2.2, done numerically): the rank of the identification
//! Jacobian of eq. (21) by SVD with a scale-aware threshold, and its null space in words.

use nalgebra::{DMatrix, DVector};

use crate::model::{self, DistanceModel};
use crate::pairs::Pair;
use crate::robot::Robot;

/// Safety factor `C` of the rank threshold `τ = σ₁ · max(m, p) · ε · C`.
///
/// `σ₁ · max(m, p) · ε` is the usual bound on the rounding error of a computed SVD (LAPACK's and
/// NumPy's `matrix_rank` default); the Jacobian itself carries rounding errors of a few ε per
/// entry, and `C = 1000` covers that with room to spare while staying ~10⁻¹⁰·σ₁ for a few hundred
/// rows, far below any singular value that data could resolve.
pub const RANK_SAFETY: f64 = 1000.0;

/// The rank threshold for an `m × p` Jacobian whose largest singular value is `sigma1`.
pub fn rank_threshold(sigma1: f64, m: usize, p: usize) -> f64 {
    sigma1 * (m.max(p) as f64) * f64::EPSILON * RANK_SAFETY
}

/// Result of the identifiability analysis of one measurement plan.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Identifiability {
    /// number of parameters, `4n + 3`
    pub parameters: usize,
    /// numerical rank of the (scaled) identification Jacobian
    pub rank: usize,
    /// all `parameters` singular values, descending (zeros where there are fewer rows than columns)
    pub singular_values: Vec<f64>,
    /// the rank threshold τ ([`rank_threshold`])
    pub threshold: f64,
    /// smallest singular value counted in the rank
    pub smallest_kept: Option<f64>,
    /// largest singular value left out of the rank
    pub largest_dropped: Option<f64>,
    /// the null space in words, one entry per null dimension
    pub null_directions: Vec<String>,
    /// the parameter vector (natural units: mm, rad; order of [`model::parameter_names`]) of each
    /// entry of `null_directions`; together they span the null space
    pub null_vectors: Vec<Vec<f64>>,
    /// distance rows used: pairs × marker points (a zero nominal distance carries no information
    /// and is skipped)
    pub pairs: usize,
    /// the length `L` (mm) by which rotation parameters are scaled ([`model::characteristic_length`])
    pub length_scale: f64,
}

/// SVD of an `m × p` Jacobian through a QR factorization (`J = Q R`, `R = U Σ Vᵀ`), sorted by
/// decreasing singular value, with the full `p × p` right factor `V`.
pub struct Spectrum {
    /// singular values, descending, length `p`
    pub sigma: DVector<f64>,
    /// right singular vectors as columns, `p × p`
    pub v: DMatrix<f64>,
    /// `U_Rᵀ` (`p × p`)
    u_r_t: DMatrix<f64>,
    qr: Option<nalgebra::QR<f64, nalgebra::Dyn, nalgebra::Dyn>>,
    /// a tall Jacobian factored by blocks of rows (its `Q` not kept): the Jacobian itself, for
    /// [`Spectrum::left_coordinates`]
    tall: Option<DMatrix<f64>>,
    rows: usize,
}

/// Rows of a block of the blocked QR factorization ([`r_factor`]): a block of a 27-column
/// Jacobian is ~200 kB, inside a core's cache.
const QR_BLOCK: usize = 1024;

/// `R` of `J = Q R` (`p × p`, `m ≥ p`) by blocks of [`QR_BLOCK`] rows, each stacked under the
/// `R` so far and factored again (a tall-skinny QR): the same `R` up to the signs of its rows
/// as one factorization of `J`, with every pass over the data inside the cache.
fn r_factor(jac: &DMatrix<f64>) -> DMatrix<f64> {
    let (m, p) = jac.shape();
    let mut r = DMatrix::<f64>::zeros(0, p);
    let mut start = 0;
    while start < m {
        let rows = QR_BLOCK.min(m - start);
        let mut stacked = DMatrix::<f64>::zeros(r.nrows() + rows, p);
        stacked.rows_mut(0, r.nrows()).copy_from(&r);
        stacked
            .rows_mut(r.nrows(), rows)
            .copy_from(&jac.rows(start, rows));
        r = if stacked.nrows() >= p {
            stacked.qr().r()
        } else {
            stacked
        };
        start += rows;
    }
    r
}

impl Spectrum {
    /// Decompose `jac` (consumed).
    pub fn new(jac: DMatrix<f64>) -> Spectrum {
        Spectrum::new_warm(jac, None)
    }

    /// Decompose `jac`, starting the Jacobi iteration from an orthogonal `p × p` matrix `v0`
    /// (e.g. the previous Gauss–Newton iteration's `V`): the SVD of `R v0 = U Σ Wᵀ` gives
    /// `V = v0 W`, and when `v0` nearly diagonalizes `RᵀR` the Jacobi sweeps converge at once.
    pub fn new_warm(jac: DMatrix<f64>, v0: Option<&DMatrix<f64>>) -> Spectrum {
        let (m, p) = jac.shape();
        let (r, qr, tall) = if m > 2 * QR_BLOCK {
            (r_factor(&jac), None, Some(jac))
        } else if m >= p {
            let qr = jac.qr();
            (qr.r(), Some(qr), None)
        } else {
            let mut padded = DMatrix::zeros(p, p);
            padded.view_mut((0, 0), (m, p)).copy_from(&jac);
            (padded, None, None)
        };
        let (svd, v) = match v0 {
            Some(v0) if v0.shape() == (p, p) => {
                let svd = crate::linalg::jacobi_svd(&r * v0);
                let v = v0 * &svd.v;
                (svd, v)
            }
            _ => {
                let svd = crate::linalg::jacobi_svd(r);
                let v = svd.v.clone();
                (svd, v)
            }
        };
        let sigma = DVector::from_vec(svd.s);
        let u_r_t = svd.u.transpose();
        Spectrum {
            sigma,
            v,
            u_r_t,
            qr,
            tall,
            rows: m,
        }
    }

    /// Numerical rank with [`rank_threshold`]; returns `(rank, threshold)`.
    pub fn rank(&self) -> (usize, f64) {
        let p = self.sigma.len();
        let s1 = if p > 0 { self.sigma[0] } else { 0.0 };
        let tau = rank_threshold(s1, self.rows, p);
        (
            self.sigma.iter().filter(|&&s| s > tau && s > 0.0).count(),
            tau,
        )
    }

    /// Coordinates `Uᵀ r` of a residual vector (length m) in the left singular basis (length p).
    /// For a Jacobian factored by blocks, `Σ⁻¹ Vᵀ Jᵀ r` (0 where `σ = 0`): `σⱼ cⱼ`, what a
    /// Gauss–Newton step uses, is then `(Vᵀ Jᵀ r)ⱼ` to rounding whatever `σⱼ`.
    pub fn left_coordinates(&self, r: &DVector<f64>) -> DVector<f64> {
        let p = self.sigma.len();
        match (&self.qr, &self.tall) {
            (Some(qr), _) => {
                let mut t = r.clone();
                qr.q_tr_mul(&mut t);
                &self.u_r_t * t.rows(0, p)
            }
            (None, Some(jac)) => {
                let g = self.v.transpose() * (jac.transpose() * r);
                DVector::from_iterator(
                    p,
                    g.iter()
                        .zip(self.sigma.iter())
                        .map(|(g, &s)| if s > 0.0 { g / s } else { 0.0 }),
                )
            }
            (None, None) => {
                let mut t = DVector::zeros(p);
                t.rows_mut(0, r.len()).copy_from(r);
                &self.u_r_t * t
            }
        }
    }

    /// Orthonormal basis of the null space for rank `k` (columns `k..p` of `V`).
    pub fn null_basis(&self, k: usize) -> DMatrix<f64> {
        let p = self.v.ncols();
        self.v.columns(k, p - k).into_owned()
    }
}

/// Scaled Jacobian (rows: pairs with non-zero distance, one per marker point of the robot: each
/// pair of configurations measures every marker, as three reflectors on a flange or a marker
/// plate do; columns scaled by [`model::column_scales`]).
pub fn scaled_jacobian(robot: &Robot, pairs: &[Pair]) -> DMatrix<f64> {
    let all: Vec<(&Pair, usize)> = pairs
        .iter()
        .flat_map(|p| (0..robot.n_markers()).map(move |m| (p, m)))
        .collect();
    scaled_jacobian_of(robot, &all)
}

/// [`scaled_jacobian`] of measured rows: each a pair of configurations and the marker point
/// whose distance it is (a session's own measurements).
pub fn scaled_jacobian_of(robot: &Robot, measured: &[(&Pair, usize)]) -> DMatrix<f64> {
    let scales = model::column_scales(robot);
    let p = model::n_params(robot);
    let mut m = DistanceModel::new(robot);
    let mut rows: Vec<f64> = Vec::with_capacity(measured.len() * p);
    let mut row = vec![0.0; p];
    let mut count = 0;
    for &(pair, marker) in measured {
        let d = m.distance_and_row_marker(&pair.a, &pair.b, marker, &mut row);
        if d > 1e-9 {
            rows.extend(row.iter().zip(&scales).map(|(x, s)| x * s));
            count += 1;
        }
    }
    DMatrix::from_row_slice(count, p, &rows)
}

/// Rank, singular values and null directions of the identification Jacobian of eq. (21) at the
/// nominal robot for these pairs (every marker point measured in each, see [`scaled_jacobian`]).
pub fn analyze(robot: &Robot, pairs: &[Pair]) -> Identifiability {
    analysis_of(robot, scaled_jacobian(robot, pairs))
}

/// [`analyze`] of measured rows (pair, marker point), see [`scaled_jacobian_of`].
pub fn analyze_measured(robot: &Robot, measured: &[(&Pair, usize)]) -> Identifiability {
    analysis_of(robot, scaled_jacobian_of(robot, measured))
}

fn analysis_of(robot: &Robot, jac: DMatrix<f64>) -> Identifiability {
    let used = jac.nrows();
    let spec = Spectrum::new(jac);
    let (rank, threshold) = spec.rank();
    let sv: Vec<f64> = spec.sigma.iter().copied().collect();
    let words = null_space_in_words(robot, &spec.null_basis(rank));
    Identifiability {
        parameters: sv.len(),
        rank,
        smallest_kept: if rank > 0 { Some(sv[rank - 1]) } else { None },
        largest_dropped: sv.get(rank).copied(),
        singular_values: sv,
        threshold,
        null_directions: words.iter().map(|(w, _)| w.clone()).collect(),
        null_vectors: words.into_iter().map(|(_, v)| v).collect(),
        pairs: used,
        length_scale: model::characteristic_length(robot),
    }
}

/// Orthonormal basis (columns) of the column space of `a`, keeping left singular vectors whose
/// singular value exceeds `tol`.
fn orthonormal_columns(a: &DMatrix<f64>, tol: f64) -> DMatrix<f64> {
    if a.ncols() == 0 {
        return DMatrix::zeros(a.nrows(), 0);
    }
    let svd = crate::linalg::jacobi_svd(a.clone());
    let keep: Vec<usize> = (0..svd.s.len()).filter(|&i| svd.s[i] > tol).collect();
    let mut out = DMatrix::zeros(a.nrows(), keep.len());
    for (c, &i) in keep.iter().enumerate() {
        out.set_column(c, &svd.u.column(i));
    }
    out
}

/// Put the rows of `m` (d × p) in reduced row-echelon form with full pivoting on the largest
/// entry (deterministic: ties go to the lowest index). Each row gets a leading 1 at its pivot
/// column and zeros at the other rows' pivots, which makes the vectors sparse and readable.
fn rref(m: &mut DMatrix<f64>) -> Vec<usize> {
    let (d, p) = m.shape();
    let mut pivots = Vec::with_capacity(d);
    let mut used_rows = vec![false; d];
    for _ in 0..d {
        let mut best = (0.0, usize::MAX, usize::MAX);
        for r in (0..d).filter(|&r| !used_rows[r]) {
            for c in 0..p {
                if m[(r, c)].abs() > best.0 {
                    best = (m[(r, c)].abs(), r, c);
                }
            }
        }
        if best.1 == usize::MAX || best.0 < 1e-12 {
            break;
        }
        let (r, c) = (best.1, best.2);
        used_rows[r] = true;
        let inv = 1.0 / m[(r, c)];
        for j in 0..p {
            m[(r, j)] *= inv;
        }
        for o in 0..d {
            if o != r {
                let f = m[(o, c)];
                if f != 0.0 {
                    for j in 0..p {
                        m[(o, j)] -= f * m[(r, j)];
                    }
                }
            }
        }
        pivots.push(r * p + c);
    }
    pivots
}

/// Null-space basis `null` (scaled coordinates, `p × d`) in words: first the rigid motions of
/// the whole robot it contains (always all six for distances), then the remaining directions,
/// each as a short combination of named parameters (coefficients in natural units, normalized so
/// that the largest term is 1 mm or 1 rad).
pub fn describe_null_space(robot: &Robot, null: &DMatrix<f64>) -> Vec<String> {
    null_space_in_words(robot, null)
        .into_iter()
        .map(|(w, _)| w)
        .collect()
}

/// [`describe_null_space`] with the parameter vector (natural units: mm, rad) of each description.
pub fn null_space_in_words(robot: &Robot, null: &DMatrix<f64>) -> Vec<(String, Vec<f64>)> {
    null_space_in_words_in(robot, None, null)
}

/// [`describe_null_space`] of a null space in the frames that follow `reference`
/// ([`model::AxisFrame::all`]), as [`identify`](crate::identify()) reports it at an identified robot.
pub fn describe_null_space_in(
    robot: &Robot,
    reference: &[model::AxisFrame],
    null: &DMatrix<f64>,
) -> Vec<String> {
    null_space_in_words_in(robot, Some(reference), null)
        .into_iter()
        .map(|(w, _)| w)
        .collect()
}

/// The null space in words, each with its natural-unit vector: the rigid motions it holds, then
/// the single parameters in it, then the rest as combinations.
fn null_space_in_words_in(
    robot: &Robot,
    reference: Option<&[model::AxisFrame]>,
    null: &DMatrix<f64>,
) -> Vec<(String, Vec<f64>)> {
    let (p, d) = null.shape();
    if d == 0 {
        return Vec::new();
    }
    let scales = model::column_scales(robot);
    let mut out = Vec::new();
    // rigid motions, in scaled coordinates (k_scaled = k / scale)
    let rigid = model::rigid_motion_directions_in(robot, reference);
    let mut rigid_scaled = DMatrix::zeros(p, 6);
    for (c, r) in rigid.iter().enumerate() {
        let v = DVector::from_iterator(p, r.iter().zip(&scales).map(|(x, s)| x / s));
        let n = v.norm();
        if n > 0.0 {
            rigid_scaled.set_column(c, &(&v / n));
        }
        let inside = (null.transpose() * &v).norm() / n.max(1e-300);
        if n > 0.0 && inside > 1.0 - 1e-6 {
            out.push((
                model::RIGID_MOTION_WORDS[c].to_string(),
                r.iter().copied().collect(),
            ));
        }
    }
    // single parameters that lie in the null space on their own get their plain name
    let words = model::parameter_words(robot);
    let mut named = orthonormal_columns(&rigid_scaled, 1e-9); // span of what has been named
    for k in 0..p {
        if null.row(k).norm() > 1.0 - 1e-9 {
            let mut e = DVector::zeros(p);
            e[k] = 1.0;
            let rest = &e - &named * (named.transpose() * &e);
            if rest.norm() > 0.5 {
                let mut unit = vec![0.0; p];
                unit[k] = 1.0;
                out.push((words[k].clone(), unit));
                let mut both = DMatrix::zeros(p, named.ncols() + 1);
                both.view_mut((0, 0), (p, named.ncols())).copy_from(&named);
                both.set_column(named.ncols(), &e);
                named = orthonormal_columns(&both, 1e-9);
            }
        }
    }
    // the part of the null space outside what has been named
    let proj = null - &named * (named.transpose() * null);
    let extra = orthonormal_columns(&proj, 0.5);
    if extra.ncols() == 0 {
        return out;
    }
    // row-reduce the orthogonal projector onto the remaining space (p × p, rank e): it does not
    // depend on which orthonormal basis the SVD returned, so neither do the words
    let mut rows = &extra * extra.transpose();
    let pivots = rref(&mut rows);
    let units: Vec<&str> = (0..p)
        .map(|k| {
            if model::ParamKind::of_index(k, robot.dof()).1.is_rotation() {
                "rad"
            } else {
                "mm"
            }
        })
        .collect();
    for pv in pivots {
        out.push(combination_in_words(&rows, pv / p, &scales, &words, &units));
    }
    out
}

/// Row `r` of the row-reduced projector as a combination in words: natural units, the largest
/// term normalised to 1, at most six terms shown; and its natural-unit vector.
fn combination_in_words(
    rows: &DMatrix<f64>,
    r: usize,
    scales: &[f64],
    words: &[String],
    units: &[&str],
) -> (String, Vec<f64>) {
    let p = scales.len();
    // natural units: k = k_scaled · scale; normalize the largest natural term to 1
    let nat: Vec<f64> = (0..p).map(|k| rows[(r, k)] * scales[k]).collect();
    let big = nat.iter().fold(0.0f64, |s, x| s.max(x.abs()));
    let mut terms: Vec<(usize, f64)> = (0..p)
        .filter(|&k| rows[(r, k)].abs() > 1e-3)
        .map(|k| (k, nat[k] / big))
        .collect();
    terms.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()).then(a.0.cmp(&b.0)));
    let shown = terms.len().min(6);
    let mut s = String::new();
    for (t, &(k, c)) in terms[..shown].iter().enumerate() {
        if t == 0 {
            if terms.len() == 1 {
                s.push_str(&words[k]);
                continue;
            }
            s.push_str(&format!("{} {} {}", fmt_coef(c), units[k], words[k]));
        } else {
            let sign = if c < 0.0 { "−" } else { "+" };
            s.push_str(&format!(
                " {sign} {} {} {}",
                fmt_coef(c.abs()),
                units[k],
                words[k]
            ));
        }
    }
    if terms.len() > shown {
        s.push_str(&format!(" + {} smaller terms", terms.len() - shown));
    }
    (s, nat.iter().map(|x| x / big).collect())
}

fn fmt_coef(c: f64) -> String {
    let a = c.abs();
    let t = if a >= 100.0 {
        format!("{a:.0}")
    } else if a >= 0.01 {
        let s = format!("{a:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{a:.2e}")
    };
    if c < 0.0 {
        format!("−{t}")
    } else {
        t
    }
}
