//! Denavit–Hartenberg export of a POE robot: modified DH (Craig) and standard DH, with Hayati's
//! β for (nearly) parallel consecutive axes, a fixed base transform and the marker point in the
//! last frame.
//!
//! Frames are built from the joint axes at home. For consecutive axes k, k+1 that are not
//! nearly parallel, frame k's origin is the foot on axis k of their common normal and its x
//! axis is that normal (β = 0). For nearly parallel axes the common normal runs off to
//! infinity (a tilt of 1 mrad over a 300 mm link puts it 300 m away): frame k's origin is then
//! where the previous normal met axis k, its x axis points to where axis k+1 crosses the plane
//! through that origin perpendicular to axis k, and the remaining tilt is α about x and β about
//! y (Hayati and Mirmirani, 1985). Modified DH row k (k = 1..n):
//! `T = Rx(α_{k−1}) Tx(a_{k−1}) Ry(β_{k−1}) Rz(θ_k) Tz(d_k)`; standard DH row k:
//! `T = Rz(θ_k) Tz(d_k) Tx(a_k) Rx(α_k) Ry(β_k)`; `θ_k = q_k + offset_k` for a revolute joint,
//! `d_k = q_k + d` for a prismatic one (its line is the robot's stored line through `point`: a
//! prismatic axis may be placed anywhere, and that line is as good as any). Both products equal
//! the POE forward kinematics: `p(q) = base · T₁ ⋯ Tₙ · tool`.

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use serde::Serialize;

use crate::model;
use crate::robot::Robot;

/// Consecutive axes closer to parallel than this (rad) are expressed with Hayati's β instead
/// of d: 1°, where a tilt change of 1 mrad moves the common normal's foot by 6% of the link.
pub const PARALLEL_ANGLE: f64 = 1.0 * std::f64::consts::PI / 180.0;
/// … and so are axes within 60° of parallel whose common normal's foot lies farther along the
/// axis than this many characteristic lengths from the previous one (a description no one can
/// check by eye).
pub const PARALLEL_FOOT_RANGE: f64 = 10.0;

/// The parameters between frame `k` and frame `k + 1` (the `(a, α, β)` of a modified DH row
/// `k + 1`, of a standard DH row `k`), and joint `k + 1`'s `(θ offset, d)`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DhLink {
    /// joint name (the joint this row moves)
    pub joint: String,
    /// `revolute` (q adds to θ) or `prismatic` (q adds to d)
    pub kind: &'static str,
    /// θ at q = 0, rad
    pub theta_offset: f64,
    /// along the joint's axis at q = 0, mm
    pub d: f64,
    /// modified DH: the link before the joint (frame k−1 to the joint's axis); standard DH: the
    /// link after it
    pub a: f64,
    /// twist about the common normal, rad
    pub alpha: f64,
    /// Hayati's rotation about y, rad (0 unless the pair is nearly parallel)
    pub beta: f64,
}

/// A DH description of a robot.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DhTable {
    /// `modified` (Craig) or `standard`
    pub convention: &'static str,
    /// one link per joint, base first
    pub links: Vec<DhLink>,
    /// base_from_frame0, row-major 4×4, mm
    pub base: [[f64; 4]; 4],
    /// the marker point in the last frame, mm
    pub tool: [f64; 3],
    /// consecutive joints whose axes are nearly parallel (their row has β instead of d): a
    /// controller without Hayati's β cannot express them
    pub beta_pairs: Vec<(String, String)>,
}

fn rx(a: f64) -> Matrix4<f64> {
    let (s, c) = a.sin_cos();
    Matrix4::new(
        1.0, 0.0, 0.0, 0.0, 0.0, c, -s, 0.0, 0.0, s, c, 0.0, 0.0, 0.0, 0.0, 1.0,
    )
}
fn ry(b: f64) -> Matrix4<f64> {
    let (s, c) = b.sin_cos();
    Matrix4::new(
        c, 0.0, s, 0.0, 0.0, 1.0, 0.0, 0.0, -s, 0.0, c, 0.0, 0.0, 0.0, 0.0, 1.0,
    )
}
fn rz(t: f64) -> Matrix4<f64> {
    let (s, c) = t.sin_cos();
    Matrix4::new(
        c, -s, 0.0, 0.0, s, c, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    )
}
fn tx(a: f64) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m[(0, 3)] = a;
    m
}
fn tz(d: f64) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m[(2, 3)] = d;
    m
}

/// One frame: origin and axes (columns of `rot`), base coordinates.
#[derive(Clone, Copy)]
struct Frame {
    o: Vector3<f64>,
    rot: Matrix3<f64>,
}

fn frame_of(o: Vector3<f64>, x: Vector3<f64>, z: Vector3<f64>) -> Frame {
    let y = z.cross(&x);
    Frame {
        o,
        rot: Matrix3::from_columns(&[x, y, z]),
    }
}

/// A unit vector perpendicular to `z`, as close to `hint` as possible.
fn perpendicular(z: &Vector3<f64>, hint: &Vector3<f64>) -> Vector3<f64> {
    let v = hint - z * z.dot(hint);
    if v.norm() > 1e-9 {
        return v.normalize();
    }
    model::perpendicular_basis(z).0
}

/// The modified DH table of `robot` (Craig's convention, Hayati's β where consecutive axes are
/// nearly parallel); see the module documentation for the frames.
pub fn modified_dh(robot: &Robot) -> DhTable {
    let n = robot.dof();
    let l = model::characteristic_length(robot);
    let (frames, meets, beta_pair) = dh_frames(robot, l);
    // frame 0 of the table = frame of joint 1 at home (a₀ = α₀ = β₀ = 0, d₁ = 0, θ₁ offset = 0)
    let f0 = frames[0];
    let mut base = Matrix4::identity();
    base.fixed_view_mut::<3, 3>(0, 0).copy_from(&f0.rot);
    base.fixed_view_mut::<3, 1>(0, 3).copy_from(&f0.o);
    let mut links = Vec::with_capacity(n);
    let names = robot.joint_names();
    for k in 0..n {
        let (a, alpha, beta, offset, d) = if k == 0 {
            (0.0, 0.0, 0.0, 0.0, 0.0)
        } else {
            link_parameters(frames[k - 1], frames[k], meets[k - 1], beta_pair[k - 1])
        };
        links.push(DhLink {
            joint: names[k].clone(),
            kind: robot.joints[k].kind.name(),
            theta_offset: offset,
            d,
            a,
            alpha,
            beta,
        });
    }
    let mut table = DhTable {
        convention: "modified",
        links,
        base: to_rows(&base),
        tool: [0.0; 3],
        beta_pairs: (0..n.saturating_sub(1))
            .filter(|&k| beta_pair[k])
            .map(|k| (names[k].clone(), names[k + 1].clone()))
            .collect(),
    };
    // the marker in the last frame, from the table's own chain at home
    let home = forward(&table, &vec![0.0; n]);
    let inv = home.try_inverse().expect("rigid");
    let t = inv * Vector4::new(robot.tool.x, robot.tool.y, robot.tool.z, 1.0);
    table.tool = [t.x, t.y, t.z];
    table
}

/// The foot on axis k (`pk + s zk`) of the common normal with the axis through `pk + r` along
/// `zn`; `None` for parallel axes.
fn common_normal_foot(
    pk: Vector3<f64>,
    zk: Vector3<f64>,
    zn: Vector3<f64>,
    r: Vector3<f64>,
) -> Option<Vector3<f64>> {
    if zk.cross(&zn).norm() > 1e-12 {
        // closest points of two lines: pk + s zk, pn + t zn
        let b = zk.dot(&zn);
        let (dk, dn) = (zk.dot(&r), zn.dot(&r));
        let s = (dk - b * dn) / (1.0 - b * b);
        Some(pk + zk * s)
    } else {
        None
    }
}

/// The frames of the modified DH table, one per joint (origin on its axis, z along it); per pair
/// of consecutive joints the point where frame k's x line meets axis k+1, and whether the pair
/// takes Hayati's β (nearly parallel axes). `l`: the robot's characteristic length.
fn dh_frames(robot: &Robot, l: f64) -> (Vec<Frame>, Vec<Vector3<f64>>, Vec<bool>) {
    let n = robot.dof();
    let axes: Vec<(Vector3<f64>, Vector3<f64>)> =
        robot.joints.iter().map(|j| (j.point, j.axis)).collect();
    // frame k (0-based joint k): origin on axis k, z along it
    let mut frames: Vec<Frame> = Vec::with_capacity(n);
    // per pair (k, k+1): the point of axis k+1 where frame k's x line meets it, and β used
    let mut meets: Vec<Vector3<f64>> = Vec::with_capacity(n);
    let mut beta_pair = vec![false; n];
    // where the previous pair's line met axis k (for k = 0: the foot of the base origin)
    let (p0, z0) = axes[0];
    let mut arrive = p0 + z0 * z0.dot(&(-p0));
    let mut x_prev = model::perpendicular_basis(&z0).0;
    for k in 0..n {
        let (pk, zk) = axes[k];
        if k + 1 == n {
            // the last frame: where the previous line met the axis, x kept from the previous
            // frame (θ offset 0 at home)
            frames.push(frame_of(arrive, perpendicular(&zk, &x_prev), zk));
            break;
        }
        let (pn, zn) = axes[k + 1];
        // common normal between axis k and axis k+1
        let w = zk.cross(&zn);
        let r = pn - pk;
        let foot_k = common_normal_foot(pk, zk, zn, r);
        // nearly parallel: within PARALLEL_ANGLE, where the common normal's foot moves by
        // (offset)/sin(angle) for a change of the tilt; or a foot farther than the robot's size
        let parallel = match foot_k {
            // (the plane construction needs axes far from perpendicular: within 60°)
            Some(f) => {
                w.norm() < PARALLEL_ANGLE.sin()
                    || ((f - arrive).norm() > PARALLEL_FOOT_RANGE * l && zk.dot(&zn).abs() > 0.5)
            }
            None => true,
        };
        let (origin, x, meet) = if !parallel {
            let o = foot_k.expect("not parallel");
            // the common normal's foot on axis k+1: pn + t zn, t = (b dk − dn)/(1 − b²)
            let b = zk.dot(&zn);
            let t = (b * zk.dot(&r) - zn.dot(&r)) / (1.0 - b * b);
            let meet = pn + zn * t;
            let v = meet - o;
            // intersecting axes: the normal is their cross product
            let x = if v.norm() > 1e-9 * l {
                v.normalize()
            } else {
                w.normalize()
            };
            (o, x, meet)
        } else {
            // Hayati: origin where the previous line met axis k; next axis crosses the plane
            // through it perpendicular to axis k
            let o = arrive;
            let denom = zn.dot(&zk);
            let t = zk.dot(&(o - pn)) / denom;
            let meet = pn + zn * t;
            let v = meet - o;
            let x = if v.norm() > 1e-9 * l {
                v.normalize()
            } else {
                perpendicular(&zk, &x_prev)
            };
            beta_pair[k] = true;
            (o, x, meet)
        };
        frames.push(frame_of(origin, x, zk));
        meets.push(meet);
        arrive = meet;
        x_prev = x;
    }
    (frames, meets, beta_pair)
}

/// Link k's parameters `(a, α, β, θ offset, d)` from frame k−1 (`fp`), frame k (`fk`) and where
/// frame k−1's x line meets axis k; β only for a `hayati` pair.
fn link_parameters(
    fp: Frame,
    fk: Frame,
    meet: Vector3<f64>,
    hayati: bool,
) -> (f64, f64, f64, f64, f64) {
    let a = (meet - fp.o).norm();
    // z_k in frame k−1 coordinates: Rx(α) Ry(β) e_z = (sin β, −sin α cos β, cos α cos β)
    let zl = fp.rot.transpose() * fk.rot.column(2);
    let beta = if hayati {
        zl.x.clamp(-1.0, 1.0).asin()
    } else {
        0.0
    };
    let alpha = (-zl.y).atan2(zl.z);
    // x after Rx(α) Ry(β), in base coordinates; θ offset: from it to x_k about z_k
    let r_ab = fp.rot * (rx(alpha) * ry(beta)).fixed_view::<3, 3>(0, 0);
    let x2 = r_ab.column(0).into_owned();
    let xk = fk.rot.column(0).into_owned();
    let zk = fk.rot.column(2).into_owned();
    let offset = x2.cross(&xk).dot(&zk).atan2(x2.dot(&xk));
    let d = (fk.o - meet).dot(&zk);
    (a, alpha, beta, offset, d)
}

/// The standard DH table (rows `Rz(θ) Tz(d) Tx(a) Rx(α) Ry(β)`) of the same frames.
pub fn standard_dh(robot: &Robot) -> DhTable {
    let m = modified_dh(robot);
    let n = m.links.len();
    let links = (0..n)
        .map(|k| {
            let next = m.links.get(k + 1);
            DhLink {
                joint: m.links[k].joint.clone(),
                kind: m.links[k].kind,
                theta_offset: m.links[k].theta_offset,
                d: m.links[k].d,
                a: next.map_or(0.0, |l| l.a),
                alpha: next.map_or(0.0, |l| l.alpha),
                beta: next.map_or(0.0, |l| l.beta),
            }
        })
        .collect();
    DhTable {
        convention: "standard",
        links,
        ..m
    }
}

fn to_rows(m: &Matrix4<f64>) -> [[f64; 4]; 4] {
    let mut out = [[0.0; 4]; 4];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m[(r, c)];
        }
    }
    out
}

/// `base · T₁(q₁) ⋯ Tₙ(qₙ)` of a table (the last frame's pose, mm).
pub fn forward(table: &DhTable, q: &[f64]) -> Matrix4<f64> {
    assert_eq!(q.len(), table.links.len(), "one value per joint");
    let b = &table.base;
    let mut t = Matrix4::from_fn(|r, c| b[r][c]);
    for (l, &qk) in table.links.iter().zip(q) {
        let (th, d) = if l.kind == "prismatic" {
            (l.theta_offset, qk + l.d)
        } else {
            (qk + l.theta_offset, l.d)
        };
        t *= match table.convention {
            "modified" => rx(l.alpha) * tx(l.a) * ry(l.beta) * rz(th) * tz(d),
            _ => rz(th) * tz(d) * tx(l.a) * rx(l.alpha) * ry(l.beta),
        };
    }
    t
}

/// The marker at `q` by the table.
pub fn marker_point(table: &DhTable, q: &[f64]) -> Vector3<f64> {
    let p = forward(table, q) * Vector4::new(table.tool[0], table.tool[1], table.tool[2], 1.0);
    Vector3::new(p.x, p.y, p.z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::presets;
    use crate::robot::JointKind::{Prismatic, Revolute};
    use crate::synthetic::{perturbed, random_config, random_robot, random_robot_with};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn both_tables_reproduce_the_poe_kinematics() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut robots = vec![
            presets::youbot(),
            presets::ur_like(),
            random_robot(&mut rng, 6),
        ];
        // calibrated-like: parallel axes a few mrad off parallel
        robots.push(perturbed(&mut rng, &presets::ur_like(), 2e-3, 1.0));
        robots.push(perturbed(&mut rng, &presets::youbot(), 2e-3, 1.0));
        for n in 2..=7 {
            robots.push(random_robot(&mut rng, n));
        }
        // prismatic joints: a lift under an arm (calibrated-like too), one in the middle, two
        robots.push(presets::lift_ur());
        robots.push(perturbed(&mut rng, &presets::lift_ur(), 2e-3, 1.0));
        robots.push(random_robot_with(
            &mut rng,
            &[Revolute, Prismatic, Revolute, Revolute],
        ));
        robots.push(random_robot_with(
            &mut rng,
            &[Prismatic, Prismatic, Revolute, Revolute],
        ));
        for robot in &robots {
            for table in [modified_dh(robot), standard_dh(robot)] {
                for _ in 0..20 {
                    let q = random_config(&mut rng, robot);
                    let e = (marker_point(&table, &q) - robot.tool_point(&q)).norm();
                    assert!(e < 1e-6, "{} {}: {e} mm", robot.name, table.convention);
                }
                for l in &table.links {
                    assert!(
                        l.d.abs()
                            <= PARALLEL_FOOT_RANGE * model::characteristic_length(robot) + 1e-9,
                        "{}: {l:?}",
                        robot.name
                    );
                }
            }
        }
    }

    #[test]
    fn nearly_parallel_axes_get_beta_and_are_named() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let ur = perturbed(&mut rng, &presets::ur_like(), 2e-3, 1.0);
        let t = modified_dh(&ur);
        let names: Vec<String> = t
            .beta_pairs
            .iter()
            .map(|(a, b)| format!("{a}-{b}"))
            .collect();
        // the UR-like arm's axes 2, 3, 4 are parallel at home
        let j = ur.joint_names();
        assert!(names.contains(&format!("{}-{}", j[1], j[2])), "{names:?}");
        assert!(names.contains(&format!("{}-{}", j[2], j[3])), "{names:?}");
        assert!(t.links.iter().any(|l| l.beta.abs() > 1e-5));
        // a generic robot needs none
        assert!(modified_dh(&random_robot(&mut rng, 6))
            .beta_pairs
            .is_empty());
    }
}
