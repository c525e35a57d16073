//! The adjoint error model and the distance-error Jacobian, eq. (6)–(21).
//!
//! Parameters (the paper's `K`, eq. 10 and 16–17): 4 per joint and 3 for the marker point,
//! ordered `[K₁ … Kₙ, K_st]`, `Kᵢ = (tε, tσ, rε, rσ)`:
//! - `tε`, `tσ` (mm): translation of joint i's axis along `εᵢ`, `σᵢ`;
//! - `rε`, `rσ` (rad): rotation of joint i's axis about `εᵢ`, `σᵢ` through its foot point `cᵢ`;
//! - `K_st = (δx, δy, δz)` (mm): displacement of the marker point at home, base frame; one such
//!   triple per marker point (the `[tool]` point first, then robot.toml's `[[markers]]`).
//!
//! `εᵢ`, `σᵢ` are unit vectors perpendicular to `wᵢ` and to each other ([`perpendicular_basis`]),
//! `cᵢ = wᵢ × vᵢ` is the point of the axis closest to the origin (the paper's `qⁿ`, eq. 9). The
//! screw moved by `Kᵢ` is `ξᵢ' = Ad(exp η̂ᵢ) ξᵢ` with `ηᵢ = BᵢKᵢ` (eq. 6, 9, 10): the axis line
//! is carried by the rigid motion `exp η̂ᵢ`, so `|w'| = 1` and `w'·v' = 0` hold exactly.
//!
//! **Prismatic joints** keep the same four parameters, so that indices do not depend on the joint
//! types. Their screw is `ξ = (w, 0)` and `Ad(g)(w, 0) = (R w, 0)`: only the rotation part of
//! `exp η̂ᵢ` acts, so `tε`, `tσ` of a prismatic joint have exactly zero columns (a direction has
//! no position) and the rank analysis finds them unidentifiable with no special case; `rε`, `rσ`
//! tilt the direction. The marker moved by joint i's value θᵢ (mm) is `G_{i−1} (y + wᵢθᵢ)`, whose
//! first-order change under a rotation `ω` of the direction is `θᵢ R_{i−1} (ω × wᵢ)`.

use nalgebra::{DMatrix, DVector, Vector3};

use crate::robot::Robot;

mod frames;
mod params;
pub use frames::{axis_offset, perpendicular_basis, perturb, perturb_in, AxisFrame};
pub use params::{n_params, parameter_names, parameter_words, ParamKind, PER_JOINT, TOOL_PARAMS};

/// Characteristic length `L` of a robot (mm): the RMS distance of the marker at home from the
/// foot points of the axes, at least 1 mm. Rotation parameters are multiplied by `L` to compare
/// them with translations ("scaled" coordinates, all in mm).
pub fn characteristic_length(robot: &Robot) -> f64 {
    // a prismatic axis has no position: only the revolute axes' feet count
    let feet: Vec<Vector3<f64>> = robot
        .joints
        .iter()
        .filter(|j| !j.is_prismatic())
        .map(|j| j.foot_point())
        .collect();
    if feet.is_empty() {
        return robot.tool.norm().max(1.0);
    }
    let s: f64 = feet.iter().map(|f| (robot.tool - f).norm_squared()).sum();
    (s / feet.len() as f64).sqrt().max(1.0)
}

/// Column scale from natural to scaled coordinates: `k_scaled = k / scale` ⇒ `J_scaled = J · scale`,
/// i.e. `1/L` for rotations and 1 for translations.
pub fn column_scales(robot: &Robot) -> Vec<f64> {
    let l = characteristic_length(robot);
    (0..n_params(robot))
        .map(|k| {
            if ParamKind::of_index(k, robot.dof()).1.is_rotation() {
                1.0 / l
            } else {
                1.0
            }
        })
        .collect()
}

/// Parameter vectors (natural units) of the 6 rigid motions of the whole robot: translations
/// along x, y, z, and rotations about the x, y, z axes through the marker at home. Distances
/// cannot see any of them.
pub fn rigid_motion_directions(robot: &Robot) -> [DVector<f64>; 6] {
    rigid_motion_directions_in(robot, None)
}

/// [`rigid_motion_directions`] in the frames of [`AxisFrame::all`]`(robot, reference)`.
pub fn rigid_motion_directions_in(
    robot: &Robot,
    reference: Option<&[AxisFrame]>,
) -> [DVector<f64>; 6] {
    let p = robot.tool;
    let frames = AxisFrame::all(robot, reference);
    let one = |v: Vector3<f64>, w: Vector3<f64>| {
        let mut k = DVector::zeros(n_params(robot));
        for (i, f) in frames.iter().enumerate() {
            let c = f.coordinates_of_twist(&v, &w);
            k.as_mut_slice()[PER_JOINT * i..PER_JOINT * i + PER_JOINT].copy_from_slice(&c);
        }
        let t = PER_JOINT * robot.dof();
        for m in 0..robot.n_markers() {
            let dp = v + w.cross(&robot.marker_point(m));
            let o = t + TOOL_PARAMS * m;
            k[o] = dp.x;
            k[o + 1] = dp.y;
            k[o + 2] = dp.z;
        }
        k
    };
    let e = [Vector3::x(), Vector3::y(), Vector3::z()];
    [
        one(e[0], Vector3::zeros()),
        one(e[1], Vector3::zeros()),
        one(e[2], Vector3::zeros()),
        one(p.cross(&e[0]), e[0]),
        one(p.cross(&e[1]), e[1]),
        one(p.cross(&e[2]), e[2]),
    ]
}

/// Words for [`rigid_motion_directions`].
pub const RIGID_MOTION_WORDS: [&str; 6] = [
    "all axes and the marker translated together along x (rigid motion of the whole robot)",
    "all axes and the marker translated together along y (rigid motion of the whole robot)",
    "all axes and the marker translated together along z (rigid motion of the whole robot)",
    "all axes rotated together about the marker, about x (rigid motion of the whole robot)",
    "all axes rotated together about the marker, about y (rigid motion of the whole robot)",
    "all axes rotated together about the marker, about z (rigid motion of the whole robot)",
];

#[inline]
fn rotate(w: &Vector3<f64>, s: f64, c: f64, x: &Vector3<f64>) -> Vector3<f64> {
    // Rodrigues: rotation by θ (sin s, cos c) about the unit w
    x * c + w.cross(x) * s + w * (w.dot(x) * (1.0 - c))
}

/// The cached pair of one joint value: `(sin θ, cos θ)` for a revolute joint, `(θ, 1)` for a
/// prismatic one (what [`AxisFrame::move_point`] reads).
#[inline]
pub fn joint_cache(frame: &AxisFrame, theta: f64) -> (f64, f64) {
    if frame.prismatic {
        (theta, 1.0)
    } else {
        theta.sin_cos()
    }
}

/// `y_k = G_k⁻¹ x` for k = 0..n by the backward recursion `y_{k−1} = exp(ξ̂ₖθₖ) y_k`, `yₙ = p₀`
/// (the marker point at home); `y₀` is the marker point at θ (eq. 3).
#[inline]
fn fill(frames: &[AxisFrame], tool: &Vector3<f64>, sc: &[(f64, f64)], ys: &mut [Vector3<f64>]) {
    let n = frames.len();
    assert!(sc.len() == n && ys.len() == n + 1, "one angle per joint");
    ys[n] = *tool;
    for k in (0..n).rev() {
        ys[k] = frames[k].move_point(sc[k], &ys[k + 1]);
    }
}

/// Adds `sign · uᵀ ∂x(θ)/∂K` to `row` for one configuration of marker `marker`, eq. (18): joint
/// i contributes `R_{i−1} (I − Rotᵢ) b` for its four basis motions `b` (the `(Ad_{i−1} − Ad_i) Bᵢ`
/// of eq. (16)–(17)), the marker's own point `Rₙ` (the other markers' columns are untouched).
#[inline]
fn accumulate(
    frames: &[AxisFrame],
    ys: &[Vector3<f64>],
    sc: &[(f64, f64)],
    u: &Vector3<f64>,
    sign: f64,
    marker: usize,
    row: &mut [f64],
) {
    // ut = R_{i−1}ᵀ u, updated joint by joint: R_iᵀ u = Rotᵢᵀ R_{i−1}ᵀ u
    let mut ut = *u * sign;
    for (i, f) in frames.iter().enumerate() {
        let (s, c) = sc[i];
        if f.prismatic {
            // θ R_{i−1} (ω × w): ε × w = −σ, σ × w = ε; no translation columns, no rotation
            let r = &mut row[PER_JOINT * i..PER_JOINT * i + PER_JOINT];
            r[2] -= s * ut.dot(&f.sigma);
            r[3] += s * ut.dot(&f.eps);
            continue;
        }
        // ε − Rot ε = (1 − c) ε − s σ ;  σ − Rot σ = (1 − c) σ + s ε
        let de = f.eps * (1.0 - c) - f.sigma * s;
        let ds = f.sigma * (1.0 - c) + f.eps * s;
        let z = ys[i] - f.foot; // y_{i−1} − cᵢ in the paper's 1-based numbering
        let zu = z.cross(&ut); // ut·(d × z) = d·(z × ut)
        let r = &mut row[PER_JOINT * i..PER_JOINT * i + PER_JOINT];
        r[0] += ut.dot(&de);
        r[1] += ut.dot(&ds);
        r[2] += de.dot(&zu);
        r[3] += ds.dot(&zu);
        ut = rotate(&f.w, -s, c, &ut);
    }
    let t = PER_JOINT * frames.len() + TOOL_PARAMS * marker;
    row[t] += ut.x;
    row[t + 1] += ut.y;
    row[t + 2] += ut.z;
}

/// Precomputed per-robot data for fast evaluation of distances and of the Jacobian of eq. (21).
#[derive(Clone, Debug)]
pub struct DistanceModel {
    frames: Vec<AxisFrame>,
    /// marker points at home: the tool, then `[[markers]]`
    points: Vec<Vector3<f64>>,
    // scratch for the two configurations of a pair
    ys_a: Vec<Vector3<f64>>,
    ys_b: Vec<Vector3<f64>>,
    sc_a: Vec<(f64, f64)>,
    sc_b: Vec<(f64, f64)>,
}

impl DistanceModel {
    /// The model of `robot` measured at its tool point.
    pub fn new(robot: &Robot) -> DistanceModel {
        DistanceModel::new_in(robot, None)
    }

    /// The model with the frames of [`AxisFrame::all`]`(robot, reference)` (the Jacobian of
    /// [`perturb_in`] with the same `reference`).
    pub fn new_in(robot: &Robot, reference: Option<&[AxisFrame]>) -> DistanceModel {
        let n = robot.dof();
        DistanceModel {
            frames: AxisFrame::all(robot, reference),
            points: (0..robot.n_markers())
                .map(|m| robot.marker_point(m))
                .collect(),
            ys_a: vec![Vector3::zeros(); n + 1],
            ys_b: vec![Vector3::zeros(); n + 1],
            sc_a: vec![(0.0, 1.0); n],
            sc_b: vec![(0.0, 1.0); n],
        }
    }

    /// number of joints
    pub fn dof(&self) -> usize {
        self.frames.len()
    }

    /// number of error parameters: 4 per joint, 3 per marker point
    pub fn n_params(&self) -> usize {
        PER_JOINT * self.frames.len() + TOOL_PARAMS * self.points.len()
    }

    /// How many marker points (1 + `[[markers]]`).
    pub fn n_markers(&self) -> usize {
        self.points.len()
    }

    /// each joint's axis frame, base first
    pub fn frames(&self) -> &[AxisFrame] {
        &self.frames
    }

    /// The cached pairs of a configuration ([`joint_cache`] per joint), for callers that
    /// evaluate the same configurations many times.
    pub fn cache(&self, theta: &[f64]) -> Vec<(f64, f64)> {
        self.frames
            .iter()
            .zip(theta)
            .map(|(f, &t)| joint_cache(f, t))
            .collect()
    }

    /// Tool point at `theta` (eq. 3).
    pub fn tool_point(&self, theta: &[f64]) -> Vector3<f64> {
        self.tool_point_sc(&self.cache(theta))
    }

    /// Tool point from cached pairs ([`Self::cache`]).
    pub fn tool_point_sc(&self, sc: &[(f64, f64)]) -> Vector3<f64> {
        self.marker_point_sc(sc, 0)
    }

    /// Marker `m`'s point from cached pairs ([`Self::cache`]).
    pub fn marker_point_sc(&self, sc: &[(f64, f64)], m: usize) -> Vector3<f64> {
        let mut y = self.points[m];
        for (f, &p) in self.frames.iter().zip(sc).rev() {
            y = f.move_point(p, &y);
        }
        y
    }

    /// Distance between the tool points of two configurations given by cached pairs.
    pub fn distance_sc(&self, sca: &[(f64, f64)], scb: &[(f64, f64)]) -> f64 {
        (self.tool_point_sc(scb) - self.tool_point_sc(sca)).norm()
    }

    /// Distance `|x(b) − x(a)|` and its gradient with respect to the parameters (eq. 19–21), written
    /// to `row` (natural units). Returns the distance; the row is zero when the distance is 0.
    pub fn distance_and_row(&mut self, a: &[f64], b: &[f64], row: &mut [f64]) -> f64 {
        self.distance_and_row_marker(a, b, 0, row)
    }

    /// [`Self::distance_and_row`] of marker `m` (a distance between that marker's two positions).
    pub fn distance_and_row_marker(
        &mut self,
        a: &[f64],
        b: &[f64],
        m: usize,
        row: &mut [f64],
    ) -> f64 {
        assert!(
            a.len() == self.frames.len() && b.len() == self.frames.len(),
            "one angle per joint"
        );
        for ((o, t), f) in self.sc_a.iter_mut().zip(a).zip(&self.frames) {
            *o = joint_cache(f, *t);
        }
        for ((o, t), f) in self.sc_b.iter_mut().zip(b).zip(&self.frames) {
            *o = joint_cache(f, *t);
        }
        let (sca, scb) = (
            std::mem::take(&mut self.sc_a),
            std::mem::take(&mut self.sc_b),
        );
        let d = self.distance_and_row_marker_sc(&sca, &scb, m, row);
        self.sc_a = sca;
        self.sc_b = scb;
        d
    }

    /// [`Self::distance_and_row`] from cached pairs ([`Self::cache`]) of both configurations.
    pub fn distance_and_row_sc(
        &mut self,
        sca: &[(f64, f64)],
        scb: &[(f64, f64)],
        row: &mut [f64],
    ) -> f64 {
        self.distance_and_row_marker_sc(sca, scb, 0, row)
    }

    /// [`Self::distance_and_row_sc`] of marker `m`.
    pub fn distance_and_row_marker_sc(
        &mut self,
        sca: &[(f64, f64)],
        scb: &[(f64, f64)],
        m: usize,
        row: &mut [f64],
    ) -> f64 {
        row.iter_mut().for_each(|x| *x = 0.0);
        fill(&self.frames, &self.points[m], sca, &mut self.ys_a);
        fill(&self.frames, &self.points[m], scb, &mut self.ys_b);
        let d = self.ys_b[0] - self.ys_a[0];
        let dist = d.norm();
        if dist == 0.0 {
            return 0.0;
        }
        let u = d / dist; // eq. (19)
        accumulate(&self.frames, &self.ys_a, sca, &u, -1.0, m, row);
        accumulate(&self.frames, &self.ys_b, scb, &u, 1.0, m, row);
        dist
    }

    /// Tool point at cached pairs ([`Self::cache`]) and its 3 × p Jacobian with respect to the
    /// parameters (natural units), row-major in `jac` (rows x, y, z): the per-configuration half
    /// of eq. (18), from which a pair's row is `uᵀ (J_b − J_a)` (eq. 21).
    pub fn point_jacobian_sc(&mut self, sc: &[(f64, f64)], jac: &mut [f64]) -> Vector3<f64> {
        self.point_jacobian_marker_sc(sc, 0, jac)
    }

    /// [`Self::point_jacobian_sc`] of marker `m`.
    pub fn point_jacobian_marker_sc(
        &mut self,
        sc: &[(f64, f64)],
        m: usize,
        jac: &mut [f64],
    ) -> Vector3<f64> {
        let p = self.n_params();
        assert_eq!(jac.len(), 3 * p, "3 rows of n_params");
        jac.iter_mut().for_each(|x| *x = 0.0);
        fill(&self.frames, &self.points[m], sc, &mut self.ys_a);
        for (k, e) in [Vector3::x(), Vector3::y(), Vector3::z()]
            .iter()
            .enumerate()
        {
            accumulate(
                &self.frames,
                &self.ys_a,
                sc,
                e,
                1.0,
                m,
                &mut jac[k * p..(k + 1) * p],
            );
        }
        self.ys_a[0]
    }

    /// Jacobian rows and distances for many pairs into preallocated storage (no allocation once
    /// `row_buf` has grown). `jac` must be `pairs × n_params`; column `c` is multiplied by
    /// `col_scale[c]`.
    pub fn jacobian_into<'a>(
        &mut self,
        pairs: impl Iterator<Item = (&'a [f64], &'a [f64])>,
        col_scale: &[f64],
        jac: &mut DMatrix<f64>,
        dist: &mut [f64],
        row_buf: &mut Vec<f64>,
    ) {
        let p = self.n_params();
        row_buf.resize(p, 0.0);
        for (r, (a, b)) in pairs.enumerate() {
            dist[r] = self.distance_and_row(a, b, row_buf);
            for c in 0..p {
                jac[(r, c)] = row_buf[c] * col_scale[c];
            }
        }
    }
}

/// Rigid motion of a pair of configurations' tool points is what distances see; this helper gives
/// the exact distance for a robot (reference for tests and predictions).
pub fn exact_distance(robot: &Robot, a: &[f64], b: &[f64]) -> f64 {
    (robot.tool_point(b) - robot.tool_point(a)).norm()
}

/// [`exact_distance`] of marker `m`.
pub fn exact_distance_marker(robot: &Robot, a: &[f64], b: &[f64], m: usize) -> f64 {
    (robot.marker_at(b, m) - robot.marker_at(a, m)).norm()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::JointKind::{Prismatic, Revolute};
    use crate::synthetic::{random_config, random_robot, random_robot_with};

    /// Robots with prismatic joints at the base, in the middle, at the tip and two in a row.
    fn prismatic_robots(rng: &mut ChaCha8Rng) -> Vec<Robot> {
        [
            vec![Prismatic, Revolute, Revolute, Revolute],
            vec![Revolute, Revolute, Prismatic, Revolute, Revolute],
            vec![Revolute, Revolute, Revolute, Prismatic],
            vec![Prismatic, Prismatic, Revolute, Revolute, Revolute],
            vec![Prismatic],
        ]
        .iter()
        .map(|k| random_robot_with(rng, k))
        .collect()
    }
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn basis_is_orthonormal_and_right_handed() {
        for w in [
            Vector3::x(),
            Vector3::y(),
            -Vector3::z(),
            Vector3::new(1.0, 1.0, 1.0).normalize(),
            Vector3::new(0.3, -0.2, 0.9).normalize(),
        ] {
            let (e, s) = perpendicular_basis(&w);
            assert!(e.dot(&w).abs() < 1e-15 && s.dot(&w).abs() < 1e-15 && e.dot(&s).abs() < 1e-15);
            assert!((e.norm() - 1.0).abs() < 1e-15 && (s.norm() - 1.0).abs() < 1e-15);
            assert!((e.cross(&s) - w).norm() < 1e-15);
        }
    }

    #[test]
    fn perturbed_screws_keep_constraints_and_move_the_right_way() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let r = random_robot(&mut rng, 4);
        let np = n_params(&r);
        // tε only: the line is translated along ε by exactly the amount
        let f = AxisFrame::of(&r.joints[1]);
        let mut k = vec![0.0; np];
        k[4] = 2.5;
        let r2 = perturb(&r, &k);
        assert!((r2.joints[1].axis - r.joints[1].axis).norm() < 1e-15);
        let off = axis_offset(&f, &r2.joints[1]);
        assert!(
            (off[0] - 2.5).abs() < 1e-12
                && off[1].abs() < 1e-12
                && off[2].abs() < 1e-15
                && off[3].abs() < 1e-15
        );
        // rσ only: the axis turns about σ by the angle, through the foot point
        let mut k = vec![0.0; np];
        k[7] = 0.01;
        let r3 = perturb(&r, &k);
        let j = &r3.joints[1];
        assert!((j.axis.norm() - 1.0).abs() < 1e-15);
        let xi = j.screw();
        assert!(xi.fixed_rows::<3>(0).dot(&j.axis).abs() < 1e-12); // w·v = 0
        assert!((j.axis.dot(&f.w) - 0.01f64.cos()).abs() < 1e-14);
        let off = axis_offset(&f, j);
        assert!(
            (off[3] - 0.01).abs() < 1e-12 && off[0].abs() < 1e-10 && off[1].abs() < 1e-10,
            "{off:?}"
        );
        // other joints untouched
        assert_eq!(r3.joints[0], r.joints[0]);
    }

    #[test]
    fn fast_tool_point_matches_robot_fk() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut robots: Vec<Robot> = (1..8).map(|n| random_robot(&mut rng, n)).collect();
        robots.extend(prismatic_robots(&mut rng));
        for r in robots {
            let m = DistanceModel::new(&r);
            for _ in 0..5 {
                let t = random_config(&mut rng, &r);
                assert!((m.tool_point(&t) - r.tool_point(&t)).norm() < 1e-9);
            }
        }
    }

    /// eq. (21) against central finite differences of exact FK in the same parametrization.
    #[test]
    fn analytic_jacobian_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut worst: f64 = 0.0;
        let mut robots: Vec<Robot> = (1..=7).map(|n| random_robot(&mut rng, n)).collect();
        robots.extend(prismatic_robots(&mut rng));
        for r in robots {
            let n = r.dof();
            let np = n_params(&r);
            let mut m = DistanceModel::new(&r);
            let mut row = vec![0.0; np];
            for _ in 0..4 {
                let a = random_config(&mut rng, &r);
                let b = random_config(&mut rng, &r);
                let d = m.distance_and_row(&a, &b, &mut row);
                assert!((d - exact_distance(&r, &a, &b)).abs() < 1e-9);
                let scale = row.iter().fold(1.0f64, |s, x| s.max(x.abs()));
                for c in 0..np {
                    let h = if ParamKind::of_index(c, n).1.is_rotation() {
                        1e-6
                    } else {
                        1e-4
                    };
                    let mut k = vec![0.0; np];
                    k[c] = h;
                    let dp = exact_distance(&perturb(&r, &k), &a, &b);
                    k[c] = -h;
                    let dm = exact_distance(&perturb(&r, &k), &a, &b);
                    let fd = (dp - dm) / (2.0 * h);
                    let err = (fd - row[c]).abs() / scale;
                    worst = worst.max(err);
                    assert!(
                        err < 1e-6,
                        "{} param {c}: analytic {} fd {fd}",
                        r.name,
                        row[c]
                    );
                    // a prismatic axis's position is no parameter: exactly zero, in both
                    if let (Some(i), kind) = ParamKind::of_index(c, n) {
                        if r.joints[i].is_prismatic() && !kind.is_rotation() {
                            assert_eq!(row[c], 0.0);
                            assert!(fd.abs() < 1e-9 * scale, "{} param {c}: fd {fd}", r.name);
                        }
                    }
                }
            }
        }
        assert!(worst > 0.0);
    }

    #[test]
    fn rigid_motions_are_null_directions_of_exact_distances() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut robots = vec![random_robot(&mut rng, 5)];
        robots.extend(prismatic_robots(&mut rng));
        for r in robots {
            let mut m = DistanceModel::new(&r);
            let np = n_params(&r);
            let mut row = vec![0.0; np];
            for dir in rigid_motion_directions(&r) {
                for _ in 0..5 {
                    let a = random_config(&mut rng, &r);
                    let b = random_config(&mut rng, &r);
                    m.distance_and_row(&a, &b, &mut row);
                    let dot: f64 = row.iter().zip(dir.iter()).map(|(x, y)| x * y).sum();
                    let mag = row.iter().map(|x| x * x).sum::<f64>().sqrt() * dir.norm();
                    assert!(
                        dot.abs() < 1e-10 * mag.max(1.0),
                        "{}: {dot} vs {mag}",
                        r.name
                    );
                }
            }
        }
    }
}
