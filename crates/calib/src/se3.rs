//! se(3) and SE(3): hat/vee, closed-form exponential and logarithm, adjoint.
//!
//! Twists are 6-vectors `ξ = (v, w)` (linear part first, as in the paper, eq. (1)); a rigid motion
//! is a rotation matrix and a translation, `x ↦ R x + p`.

use nalgebra::{Matrix3, Matrix4, Matrix6, Vector3, Vector6};

/// A rigid motion `x ↦ rot * x + trans` (an element of SE(3)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rigid {
    /// rotation part, `R`
    pub rot: Matrix3<f64>,
    /// translation part, `t` (mm)
    pub trans: Vector3<f64>,
}

impl Rigid {
    /// the identity transform
    pub fn identity() -> Rigid {
        Rigid {
            rot: Matrix3::identity(),
            trans: Vector3::zeros(),
        }
    }

    /// `self ∘ other` (apply `other` first).
    #[inline]
    pub fn compose(&self, other: &Rigid) -> Rigid {
        Rigid {
            rot: self.rot * other.rot,
            trans: self.rot * other.trans + self.trans,
        }
    }

    #[inline]
    /// the inverse transform, `(Rᵀ, −Rᵀt)`
    pub fn inverse(&self) -> Rigid {
        let rt = self.rot.transpose();
        Rigid {
            rot: rt,
            trans: -(rt * self.trans),
        }
    }

    #[inline]
    /// `R p + t`
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rot * p + self.trans
    }

    #[inline]
    /// `R v` (a direction: no translation)
    pub fn transform_vector(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.rot * v
    }

    /// The 4×4 homogeneous matrix.
    pub fn to_homogeneous(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rot);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.trans);
        m
    }

    /// Adjoint matrix `Ad_g = [[R, p̂R], [0, R]]` acting on twists `(v, w)`.
    pub fn adjoint(&self) -> Matrix6<f64> {
        let mut m = Matrix6::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rot);
        m.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(hat(&self.trans) * self.rot));
        m.fixed_view_mut::<3, 3>(3, 3).copy_from(&self.rot);
        m
    }

    /// `Ad_g ξ` without forming the 6×6 matrix: `(R v + p × R w, R w)`.
    #[inline]
    pub fn adjoint_apply(&self, xi: &Vector6<f64>) -> Vector6<f64> {
        let v = xi.fixed_rows::<3>(0).into_owned();
        let w = xi.fixed_rows::<3>(3).into_owned();
        let rw = self.rot * w;
        let rv = self.rot * v + self.trans.cross(&rw);
        twist(&rv, &rw)
    }
}

/// Build a twist `(v, w)`.
#[inline]
pub fn twist(v: &Vector3<f64>, w: &Vector3<f64>) -> Vector6<f64> {
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

/// Skew-symmetric matrix `ŵ` with `ŵ x = w × x`.
#[inline]
pub fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// Inverse of [`hat`] (uses the antisymmetric part of `m`).
#[inline]
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    ) * 0.5
}

/// The 4×4 matrix `ξ̂ = [[ŵ, v], [0, 0]]`.
pub fn hat6(xi: &Vector6<f64>) -> Matrix4<f64> {
    let mut m = Matrix4::zeros();
    let w = Vector3::new(xi[3], xi[4], xi[5]);
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&hat(&w));
    m[(0, 3)] = xi[0];
    m[(1, 3)] = xi[1];
    m[(2, 3)] = xi[2];
    m
}

/// Inverse of [`hat6`].
pub fn vee6(m: &Matrix4<f64>) -> Vector6<f64> {
    let w = vee(&m.fixed_view::<3, 3>(0, 0).into_owned());
    Vector6::new(m[(0, 3)], m[(1, 3)], m[(2, 3)], w.x, w.y, w.z)
}

/// Coefficients `a = sin θ/θ`, `b = (1 − cos θ)/θ²`, `c = (θ − sin θ)/θ³` with series near 0.
#[inline]
fn abc(theta: f64) -> (f64, f64, f64) {
    let t2 = theta * theta;
    if theta < 1e-4 {
        (
            1.0 - t2 / 6.0 + t2 * t2 / 120.0,
            0.5 - t2 / 24.0 + t2 * t2 / 720.0,
            1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0,
        )
    } else {
        let (s, c) = theta.sin_cos();
        (s / theta, (1.0 - c) / t2, (theta - s) / (t2 * theta))
    }
}

/// Rodrigues: `exp(ŵ)` for any `w` (angle `|w|`).
#[inline]
pub fn exp_so3(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta = w.norm();
    let (a, b, _) = abc(theta);
    let k = hat(w);
    Matrix3::identity() + k * a + k * k * b
}

/// Closed-form `exp(ξ̂)` of a general twist `(v, w)` (`|w|` need not be 1).
pub fn exp(xi: &Vector6<f64>) -> Rigid {
    let v = Vector3::new(xi[0], xi[1], xi[2]);
    let w = Vector3::new(xi[3], xi[4], xi[5]);
    let theta = w.norm();
    let (a, b, c) = abc(theta);
    let k = hat(&w);
    let k2 = k * k;
    let rot = Matrix3::identity() + k * a + k2 * b;
    let jac = Matrix3::identity() + k * b + k2 * c;
    Rigid {
        rot,
        trans: jac * v,
    }
}

/// `exp(ξ̂ θ)` of a unit revolute screw with axis `w` (unit) through `q`, eq. (3):
/// a rotation by `θ` about the line, `x ↦ q + R (x − q)`.
#[inline]
pub fn exp_revolute(w: &Vector3<f64>, q: &Vector3<f64>, theta: f64) -> Rigid {
    let (s, c) = theta.sin_cos();
    let k = hat(w);
    let rot = Matrix3::identity() + k * s + k * k * (1.0 - c);
    Rigid {
        rot,
        trans: q - rot * q,
    }
}

/// Logarithm of a rotation matrix: `w` with `exp_so3(w) = r`, `|w| ∈ [0, π]`.
pub fn log_so3(r: &Matrix3<f64>) -> Vector3<f64> {
    let cos_t = ((r.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    let theta = cos_t.acos();
    let axial = Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    );
    if theta < 1e-4 {
        // sin θ ≈ θ(1 − θ²/6): w = axial / (2 sinθ/θ)
        return axial * (0.5 / (1.0 - theta * theta / 6.0));
    }
    if std::f64::consts::PI - theta > 1e-4 {
        return axial * (theta / (2.0 * theta.sin()));
    }
    // Near π: the symmetric part is S = I + (1 − cos θ)(n nᵀ − I), so n nᵀ = (S − cos θ I)/(1 − cos θ);
    // take its column with the largest diagonal entry.
    let sym = (r + r.transpose()) * 0.5;
    let b = (sym - Matrix3::identity() * cos_t) / (1.0 - cos_t);
    let mut i = 0;
    for j in 1..3 {
        if b[(j, j)] > b[(i, i)] {
            i = j;
        }
    }
    let mut n = Vector3::new(b[(0, i)], b[(1, i)], b[(2, i)]);
    n /= n.norm();
    // the sign from the (small) antisymmetric part: axial = 2 sin θ n
    if n.dot(&axial) < 0.0 {
        n = -n;
    }
    // θ from the antisymmetric part, which is better conditioned here: sin θ = |axial|/2
    let s = (axial.norm() * 0.5).min(1.0);
    let theta = std::f64::consts::PI - s.asin();
    n * theta
}

/// Closed-form logarithm `log(g)` as a twist `(v, w)` with `|w| ∈ [0, π]`.
pub fn log(g: &Rigid) -> Vector6<f64> {
    let w = log_so3(&g.rot);
    let theta = w.norm();
    let k = hat(&w);
    // V⁻¹ = I − ŵ/2 + (1/θ²)(1 − a/(2b)) ŵ²
    let d = if theta < 1e-4 {
        1.0 / 12.0 + theta * theta / 720.0
    } else {
        let (a, b, _) = abc(theta);
        (1.0 - a / (2.0 * b)) / (theta * theta)
    };
    let vinv = Matrix3::identity() - k * 0.5 + k * k * d;
    twist(&(vinv * g.trans), &w)
}

/// The rigid motion that best carries the points `from` onto `to` in the least-squares sense
/// with a weight per point, `Σ wᵢ |to_i − (R from_i + t)|²` (Kabsch's solution from the SVD of
/// the weighted cross-covariance, by one-sided Jacobi: exact where the points are degenerate,
/// where a proper rotation is still returned). Empty or weightless input gives the identity.
pub fn fit_rigid(from: &[Vector3<f64>], to: &[Vector3<f64>], weights: &[f64]) -> Rigid {
    let total: f64 = weights.iter().sum();
    if from.is_empty() || total <= 0.0 {
        return Rigid::identity();
    }
    let mean = |v: &[Vector3<f64>]| {
        v.iter()
            .zip(weights)
            .map(|(x, w)| x * *w)
            .sum::<Vector3<f64>>()
            / total
    };
    let (ca, cb) = (mean(from), mean(to));
    let mut h = Matrix3::zeros();
    for ((a, b), w) in from.iter().zip(to).zip(weights) {
        h += (a - ca) * (b - cb).transpose() * *w;
    }
    let svd = crate::linalg::jacobi_svd(nalgebra::DMatrix::from_column_slice(3, 3, h.as_slice()));
    let u = Matrix3::from_column_slice(svd.u.as_slice());
    let v = Matrix3::from_column_slice(svd.v.as_slice());
    // columns of U for zero singular values are zero: complete U to an orthonormal basis
    let u = complete_basis(&u, &svd.s);
    let mut d = Matrix3::identity();
    if (v * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    // H = U S Vᵀ with H = Σ a bᵀ: R = V D Uᵀ maximizes tr(R H)
    let rot = v * d * u.transpose();
    Rigid {
        rot,
        trans: cb - rot * ca,
    }
}

/// `U` of an SVD `H = U S Vᵀ` whose columns for zero singular values are zero, completed to a
/// proper orthonormal basis (`u₃ = u₁ × u₂`, and so on), so that Kabsch's rotation is defined.
fn complete_basis(u: &Matrix3<f64>, s: &[f64]) -> Matrix3<f64> {
    let tiny = s[0].max(1e-300) * 1e-13;
    let mut cols: Vec<Vector3<f64>> = (0..3)
        .filter(|&k| s[k] > tiny)
        .map(|k| u.column(k).into_owned())
        .collect();
    // complete with the axes least along the columns so far
    while cols.len() < 3 {
        let next = match cols.len() {
            2 => cols[0].cross(&cols[1]),
            1 => {
                let a = cols[0];
                let e = [Vector3::x(), Vector3::y(), Vector3::z()]
                    .into_iter()
                    .min_by(|x, y| x.dot(&a).abs().total_cmp(&y.dot(&a).abs()))
                    .expect("three axes");
                (e - a * a.dot(&e)).normalize()
            }
            _ => Vector3::x(),
        };
        cols.push(next);
    }
    Matrix3::from_columns(&[cols[0], cols[1], cols[2]])
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn v3() -> impl Strategy<Value = Vector3<f64>> {
        (-3.0..3.0f64, -3.0..3.0f64, -3.0..3.0f64).prop_map(|(x, y, z)| Vector3::new(x, y, z))
    }
    fn tw(max_angle: f64) -> impl Strategy<Value = Vector6<f64>> {
        (v3(), v3()).prop_map(move |(v, w)| {
            let w = if w.norm() > max_angle {
                w * (max_angle / w.norm())
            } else {
                w
            };
            twist(&(v * 100.0), &w)
        })
    }

    #[test]
    fn hat_vee_roundtrip_and_cross() {
        let w = Vector3::new(0.3, -1.2, 2.5);
        let x = Vector3::new(-4.0, 0.5, 1.0);
        assert_eq!(vee(&hat(&w)), w);
        assert!((hat(&w) * x - w.cross(&x)).norm() < 1e-14);
        let xi = Vector6::new(1.0, 2.0, 3.0, 0.1, 0.2, 0.3);
        assert_eq!(vee6(&hat6(&xi)), xi);
    }

    #[test]
    fn exp_matches_matrix_series() {
        let xi = Vector6::new(10.0, -20.0, 5.0, 0.4, -0.7, 1.1);
        let m = hat6(&xi);
        // truncated Taylor series of the 4×4 matrix exponential
        let mut term = Matrix4::<f64>::identity();
        let mut sum = Matrix4::<f64>::identity();
        for k in 1..40 {
            term = term * m / k as f64;
            sum += term;
        }
        let g = exp(&xi).to_homogeneous();
        assert!((g - sum).norm() < 1e-10, "{}", (g - sum).norm());
    }

    #[test]
    fn exp_revolute_is_exp_of_unit_screw() {
        let w = Vector3::new(1.0, 2.0, -0.5).normalize();
        let q = Vector3::new(100.0, -50.0, 30.0);
        let theta = 1.3;
        let xi = twist(&(-w.cross(&q) * theta), &(w * theta));
        let a = exp(&xi);
        let b = exp_revolute(&w, &q, theta);
        assert!((a.rot - b.rot).norm() < 1e-14);
        assert!((a.trans - b.trans).norm() < 1e-11);
        // points on the axis are fixed
        assert!((b.transform_point(&(q + w * 7.0)) - (q + w * 7.0)).norm() < 1e-11);
    }

    #[test]
    fn log_near_pi_and_zero() {
        for &t in &[
            0.0,
            1e-9,
            1e-5,
            0.5,
            3.0,
            std::f64::consts::PI - 1e-6,
            std::f64::consts::PI,
        ] {
            let w = Vector3::new(0.2, -0.9, 0.4).normalize() * t;
            let xi = twist(&Vector3::new(3.0, 1.0, -2.0), &w);
            let back = log(&exp(&xi));
            let g1 = exp(&back);
            let g0 = exp(&xi);
            assert!((g1.rot - g0.rot).norm() < 1e-9, "t={t}");
            assert!((g1.trans - g0.trans).norm() < 1e-8, "t={t}");
        }
    }

    proptest! {
        #[test]
        fn log_inverts_exp(xi in tw(3.0)) {
            let back = log(&exp(&xi));
            prop_assert!((back - xi).norm() < 1e-8 * (1.0 + xi.norm()), "{} vs {}", back, xi);
        }

        #[test]
        fn rotation_is_orthonormal(xi in tw(10.0)) {
            let g = exp(&xi);
            prop_assert!((g.rot.transpose() * g.rot - Matrix3::identity()).norm() < 1e-12);
            prop_assert!((g.rot.determinant() - 1.0).abs() < 1e-12);
        }

        #[test]
        fn adjoint_of_product_is_product_of_adjoints(a in tw(3.0), b in tw(3.0)) {
            let ga = exp(&a);
            let gb = exp(&b);
            let lhs = ga.compose(&gb).adjoint();
            let rhs = ga.adjoint() * gb.adjoint();
            prop_assert!((lhs - rhs).norm() < 1e-9 * (1.0 + lhs.norm()));
            prop_assert!((ga.inverse().adjoint() * ga.adjoint() - Matrix6::identity()).norm() < 1e-9 * (1.0 + lhs.norm()));
        }

        #[test]
        fn adjoint_conjugates_exponential(a in tw(3.0), xi in tw(2.0)) {
            // g exp(ξ̂) g⁻¹ = exp((Ad_g ξ)^)
            let g = exp(&a);
            let lhs = g.compose(&exp(&xi)).compose(&g.inverse());
            let rhs = exp(&g.adjoint_apply(&xi));
            prop_assert!((lhs.rot - rhs.rot).norm() < 1e-10);
            prop_assert!((lhs.trans - rhs.trans).norm() < 1e-8 * (1.0 + lhs.trans.norm()));
            prop_assert!((g.adjoint() * xi - g.adjoint_apply(&xi)).norm() < 1e-9 * (1.0 + xi.norm()));
        }

        #[test]
        fn exp_of_sum_of_parallel_twists(xi in tw(1.5), s in -1.0..1.0f64, t in -1.0..1.0f64) {
            let a = exp(&(xi * s)).compose(&exp(&(xi * t)));
            let b = exp(&(xi * (s + t)));
            prop_assert!((a.rot - b.rot).norm() < 1e-12);
            prop_assert!((a.trans - b.trans).norm() < 1e-9 * (1.0 + b.trans.norm()));
        }
    }
}
