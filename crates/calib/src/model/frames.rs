//! Each joint's axis frame (`w`, foot point, `ε`, `σ`; eq. 9), moving the axes by a parameter
//! vector (eq. 6) and the offset between a nominal and an actual axis.
use nalgebra::Vector3;

use super::{n_params, rotate, PER_JOINT, TOOL_PARAMS};
use crate::robot::Robot;
use crate::se3;

/// Deterministic unit vectors `(ε, σ)` perpendicular to the unit `w` and to each other, right-handed
/// (`ε × σ = w`): `ε` is the coordinate axis least aligned with `w`, made perpendicular to it;
/// `σ = w × ε`.
pub fn perpendicular_basis(w: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let a = w.abs();
    let k = if a.x <= a.y && a.x <= a.z {
        0
    } else if a.y <= a.z {
        1
    } else {
        2
    };
    let mut e = Vector3::zeros();
    e[k] = 1.0;
    let eps = (e - w * w.dot(&e)).normalize();
    let sigma = w.cross(&eps);
    (eps, sigma)
}

/// The local frame of one joint used by the parametrization.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisFrame {
    /// unit axis direction
    pub w: Vector3<f64>,
    /// foot point: the point of the axis closest to the origin
    pub foot: Vector3<f64>,
    /// first unit direction perpendicular to `w`
    pub eps: Vector3<f64>,
    /// second unit direction perpendicular to `w`: `w × eps`
    pub sigma: Vector3<f64>,
    /// a prismatic joint (translation along `w`; `foot` carries no information)
    pub prismatic: bool,
}

impl AxisFrame {
    /// The frame of `joint`'s axis (its foot point and perpendicular directions).
    pub fn of(joint: &crate::robot::Joint) -> AxisFrame {
        let w = joint.axis;
        let (eps, sigma) = perpendicular_basis(&w);
        AxisFrame {
            w,
            foot: joint.foot_point(),
            eps,
            sigma,
            prismatic: joint.is_prismatic(),
        }
    }

    /// The point `x` moved by this joint's value, from its cached [`joint_cache`](super::joint_cache) pair: a rotation
    /// about the axis line (eq. 3), or a translation along the direction.
    #[inline]
    pub fn move_point(&self, (s, c): (f64, f64), x: &Vector3<f64>) -> Vector3<f64> {
        if self.prismatic {
            x + self.w * s
        } else {
            self.foot + rotate(&self.w, s, c, &(x - self.foot))
        }
    }

    /// The frame of `joint` whose `ε` follows `reference`'s: `ε` is `reference.ε` made
    /// perpendicular to the joint's axis, `σ = w × ε`. The parametrization at an identified
    /// robot then reads in the nominal's basis (a tilted axis never turns `ε` by 90°, as
    /// [`perpendicular_basis`]'s choice of coordinate axis can).
    pub fn aligned(joint: &crate::robot::Joint, reference: &AxisFrame) -> AxisFrame {
        let w = joint.axis;
        let e = reference.eps - w * w.dot(&reference.eps);
        if e.norm() < 1e-6 {
            // the axis turned onto the reference ε (never in practice): the deterministic basis
            return AxisFrame::of(joint);
        }
        let eps = e.normalize();
        AxisFrame {
            w,
            foot: joint.foot_point(),
            eps,
            sigma: w.cross(&eps),
            prismatic: joint.is_prismatic(),
        }
    }

    /// The frames of every joint of `robot`: [`AxisFrame::aligned`] to `reference` when given
    /// (one per joint), else [`AxisFrame::of`].
    pub fn all(robot: &Robot, reference: Option<&[AxisFrame]>) -> Vec<AxisFrame> {
        match reference {
            Some(r) => {
                assert_eq!(r.len(), robot.dof(), "one reference frame per joint");
                robot
                    .joints
                    .iter()
                    .zip(r)
                    .map(|(j, f)| AxisFrame::aligned(j, f))
                    .collect()
            }
            None => robot.joints.iter().map(AxisFrame::of).collect(),
        }
    }

    /// The compensation twist `η = B K` of eq. (9)–(10), `B = [[ε, σ, c×ε, c×σ], [0, 0, ε, σ]]`.
    pub fn eta(&self, k: &[f64]) -> nalgebra::Vector6<f64> {
        let v = self.eps * k[0]
            + self.sigma * k[1]
            + self.foot.cross(&(self.eps * k[2] + self.sigma * k[3]));
        let w = self.eps * k[2] + self.sigma * k[3];
        se3::twist(&v, &w)
    }

    /// Coordinates `K` of the first-order motion of this axis under a spatial twist `(v, w)`
    /// (components along the axis itself are dropped: they do not move the line).
    pub fn coordinates_of_twist(&self, v: &Vector3<f64>, w: &Vector3<f64>) -> [f64; 4] {
        let t = v + w.cross(&self.foot); // velocity of the foot point
        [
            t.dot(&self.eps),
            t.dot(&self.sigma),
            w.dot(&self.eps),
            w.dot(&self.sigma),
        ]
    }
}

/// The robot with parameters `k` (natural units: mm, rad) applied exactly: joint i's axis is
/// moved by `exp(η̂ᵢ)`, `ηᵢ = BᵢKᵢ` (eq. 6), the marker point by `K_st`.
pub fn perturb(robot: &Robot, k: &[f64]) -> Robot {
    perturb_in(robot, k, None)
}

/// [`perturb`] with the frames of [`AxisFrame::all`]`(robot, reference)`: the parameters `k` are
/// read in the basis that follows `reference` (the nominal's, during identification).
pub fn perturb_in(robot: &Robot, k: &[f64], reference: Option<&[AxisFrame]>) -> Robot {
    assert_eq!(k.len(), n_params(robot));
    let frames = AxisFrame::all(robot, reference);
    let mut out = robot.clone();
    for (i, (j, f)) in out.joints.iter_mut().zip(&frames).enumerate() {
        let g = se3::exp(&f.eta(&k[PER_JOINT * i..PER_JOINT * i + PER_JOINT]));
        let moved = j.moved_by(&g);
        j.axis = moved.axis;
        // keep the stored point the foot point of the moved axis
        j.point = moved.point - moved.axis * moved.axis.dot(&moved.point);
    }
    let t = PER_JOINT * robot.dof();
    for m in 0..robot.n_markers() {
        let o = t + TOOL_PARAMS * m;
        *out.marker_point_mut(m) += Vector3::new(k[o], k[o + 1], k[o + 2]);
    }
    out
}

/// The rigid motion that carries joint `nominal`'s axis onto `actual`'s (for reporting): the
/// smallest rotation taking `w` to `w'` about the nominal foot point, then the translation
/// perpendicular to `w'` to the actual line. Returns `K = (tε, tσ, rε, rσ)` in the nominal frame.
pub fn axis_offset(nominal: &AxisFrame, actual: &crate::robot::Joint) -> [f64; 4] {
    let w0 = nominal.w;
    let w1 = actual.axis;
    let cross = w0.cross(&w1);
    let ang = cross.norm().atan2(w0.dot(&w1));
    let rotvec = if cross.norm() > 0.0 {
        cross * (ang / cross.norm())
    } else {
        Vector3::zeros()
    };
    // point of the actual axis closest to the nominal foot point (a prismatic axis has none)
    let q = actual.point + w1 * w1.dot(&(nominal.foot - actual.point));
    let t = if nominal.prismatic {
        Vector3::zeros()
    } else {
        q - nominal.foot
    };
    [
        t.dot(&nominal.eps),
        t.dot(&nominal.sigma),
        rotvec.dot(&nominal.eps),
        rotvec.dot(&nominal.sigma),
    ]
}
