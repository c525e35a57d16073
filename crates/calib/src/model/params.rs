//! The parameter vector's layout (eq. 10, 16–17): 4 per joint, 3 per marker point, their kinds,
//! symbols and names in words.
use crate::robot::Robot;

/// Parameters per joint.
pub const PER_JOINT: usize = 4;
/// Parameters of one marker point.
pub const TOOL_PARAMS: usize = 3;

/// Number of parameters of a robot: `4n + 3m` (`m` marker points, 1 without `[[markers]]`).
pub fn n_params(robot: &Robot) -> usize {
    PER_JOINT * robot.dof() + TOOL_PARAMS * robot.n_markers()
}

/// Kind of one parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamKind {
    /// translation of the axis along its first perpendicular (`eps[0]`), mm
    TranslationEps,
    /// translation of the axis along its second perpendicular (`eps[1]`), mm
    TranslationSigma,
    /// rotation of the axis about its first perpendicular, rad
    RotationEps,
    /// rotation of the axis about its second perpendicular, rad
    RotationSigma,
    /// coordinate 0, 1 or 2 of a marker point's home position, mm
    Tool(usize),
}

impl ParamKind {
    /// The joint (`None` for a marker parameter) and kind of parameter `k` of a robot with `dof` joints.
    pub fn of_index(k: usize, dof: usize) -> (Option<usize>, ParamKind) {
        if k < PER_JOINT * dof {
            let kind = match k % PER_JOINT {
                0 => ParamKind::TranslationEps,
                1 => ParamKind::TranslationSigma,
                2 => ParamKind::RotationEps,
                _ => ParamKind::RotationSigma,
            };
            (Some(k / PER_JOINT), kind)
        } else {
            (None, ParamKind::Tool(k - PER_JOINT * dof))
        }
    }
    /// A rotation parameter (rad); all others are in mm.
    pub fn is_rotation(&self) -> bool {
        matches!(self, ParamKind::RotationEps | ParamKind::RotationSigma)
    }
}

pub(super) fn subscript(n: usize) -> String {
    const D: [char; 10] = ['₀', '₁', '₂', '₃', '₄', '₅', '₆', '₇', '₈', '₉'];
    n.to_string()
        .chars()
        .map(|c| D[c.to_digit(10).expect("a number's digits") as usize])
        .collect()
}

/// Short parameter names, e.g. `"a3 translation along ε"`, `"marker x"`.
pub fn parameter_names(robot: &Robot) -> Vec<String> {
    (0..n_params(robot))
        .map(|k| match ParamKind::of_index(k, robot.dof()) {
            (Some(i), kind) => {
                let n = &robot.joints[i].name;
                match kind {
                    ParamKind::TranslationEps => format!("{n} translation along ε"),
                    ParamKind::TranslationSigma => format!("{n} translation along σ"),
                    ParamKind::RotationEps => format!("{n} rotation about ε"),
                    _ => format!("{n} rotation about σ"),
                }
            }
            (None, ParamKind::Tool(c)) => {
                format!("{} {}", marker_label(robot, c / 3), ["x", "y", "z"][c % 3])
            }
            _ => unreachable!(),
        })
        .collect()
}

/// `marker` for the tool point, `marker <name>` for a `[[markers]]` point.
pub(super) fn marker_label(robot: &Robot, m: usize) -> String {
    if m == 0 {
        "marker".to_string()
    } else {
        format!("marker {}", robot.markers[m - 1].name)
    }
}

/// Parameter names in words for null-space descriptions, e.g.
/// `"rotation of joint 3's axis (a3) about σ₃"`, `"displacement of the marker along x"`.
pub fn parameter_words(robot: &Robot) -> Vec<String> {
    (0..n_params(robot))
        .map(|k| match ParamKind::of_index(k, robot.dof()) {
            (Some(i), kind) => {
                let (n, s) = (&robot.joints[i].name, subscript(i + 1));
                let j = i + 1;
                // a prismatic joint's translations are null by construction: say why
                let why = if robot.joints[i].is_prismatic() {
                    " (a prismatic axis is a direction: its position does not matter)"
                } else {
                    ""
                };
                match kind {
                    ParamKind::TranslationEps => {
                        format!("translation of joint {j}'s axis ({n}) along ε{s}{why}")
                    }
                    ParamKind::TranslationSigma => {
                        format!("translation of joint {j}'s axis ({n}) along σ{s}{why}")
                    }
                    ParamKind::RotationEps => {
                        format!("rotation of joint {j}'s axis ({n}) about ε{s}")
                    }
                    _ => format!("rotation of joint {j}'s axis ({n}) about σ{s}"),
                }
            }
            (None, ParamKind::Tool(c)) => {
                format!(
                    "displacement of the {} along {}",
                    marker_label(robot, c / 3),
                    ["x", "y", "z"][c % 3]
                )
            }
            _ => unreachable!(),
        })
        .collect()
}
