//! Which of several spheres of the stated radius is the marker: the one that moves as the robot
//! says across the session.
use serde::{Deserialize, Serialize};

use super::{row_major, MarkerRow, SOURCE_SCAN};

/// One sphere of the stated radius found in a scan: the fit a row takes when it is chosen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    pub center: [f64; 3],
    pub covariance: [f64; 9],
    pub rms: f64,
    pub inliers: i64,
    pub free_radius: Option<f64>,
    pub cap_half_angle_deg: f64,
    pub noise: f64,
    pub free_radius_sigma: Option<f64>,
    pub radius_flag: Option<bool>,
}

impl Candidate {
    pub fn of(fit: &registration::SphereFit) -> Candidate {
        Candidate {
            center: [fit.center.x, fit.center.y, fit.center.z],
            covariance: row_major(&fit.covariance),
            rms: fit.rms,
            inliers: fit.inliers as i64,
            free_radius: fit.free_radius,
            cap_half_angle_deg: fit.cap_half_angle_deg,
            noise: fit.noise,
            free_radius_sigma: fit.free_radius_sigma,
            radius_flag: fit.free_radius.map(|_| fit.radius_mismatch),
        }
    }

    /// The row's fit columns as this candidate's.
    pub(super) fn apply(&self, row: &mut MarkerRow) {
        row.center = Some(self.center);
        row.covariance = Some(self.covariance);
        row.rms = Some(self.rms);
        row.inliers = Some(self.inliers);
        row.free_radius = self.free_radius;
        row.cap_half_angle_deg = Some(self.cap_half_angle_deg);
        row.noise = Some(self.noise);
        row.free_radius_sigma = self.free_radius_sigma;
        row.radius_flag = self.radius_flag;
    }

    /// The row's own fit as a candidate (`None` unless the row has one).
    fn of_row(row: &MarkerRow) -> Option<Candidate> {
        Some(Candidate {
            center: row.center?,
            covariance: row.covariance?,
            rms: row.rms?,
            inliers: row.inliers?,
            free_radius: row.free_radius,
            cap_half_angle_deg: row.cap_half_angle_deg?,
            noise: row.noise?,
            free_radius_sigma: row.free_radius_sigma,
            radius_flag: row.radius_flag,
        })
    }
}

/// How much better the chosen sphere must agree with the nominal robot than the next one: the
/// marker's distances to the other scans' markers follow the robot up to the calibration error
/// (mm); a static sphere's do not follow it at all (the robot's motion, tens to hundreds of mm).
pub const MOTION_CHOICE_RATIO: f64 = 3.0;
/// Fewest other scans of the frame to judge a scan's spheres against.
pub const MOTION_CHOICE_MIN_SCANS: usize = 3;

/// How far a sphere `c` of a scan whose nominal marker point is `pi` is from moving as the robot
/// says: the median over the `others` scans of |distance to the nearest sphere there − nominal
/// distance|, mm.
fn motion_mismatch(
    c: &Candidate,
    pi: nalgebra::Vector3<f64>,
    others: &[usize],
    spheres: &[Vec<Candidate>],
    nominal_point: &[Option<nalgebra::Vector3<f64>>],
) -> f64 {
    let dist = |a: &[f64; 3], b: &[f64; 3]| {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    let mut e: Vec<f64> = others
        .iter()
        .map(|&j| {
            let d = (pi - nominal_point[j].expect("joints")).norm();
            spheres[j]
                .iter()
                .map(|cj| (dist(&c.center, &cj.center) - d).abs())
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    e.sort_by(f64::total_cmp);
    e[e.len() / 2]
}

/// The choice across the session among several spheres of the stated radius in one scan (a
/// second sphere in the cell, a round object): the marker moves as the nominal robot says, a
/// static sphere does not. For each sphere of a scan, the median over the other scans of its
/// frame and marker (each marker against its own nominal point) of the smallest `| |c − c_j| − d_nominal |` over their spheres; the best is taken when
/// the next is [`MOTION_CHOICE_RATIO`] times worse (a tie becomes `ok`, a wrongly ranked sphere
/// is swapped for the marker), else the row is left as the detector made it. `theta_of`: the
/// joint values of the scans that have a usable joints row.
pub fn choose_by_motion(
    rows: &mut [MarkerRow],
    theta_of: &std::collections::BTreeMap<String, Vec<f64>>,
    nominal: &calib::Robot,
) {
    // every row's spheres (its own fit first when it has one), and its nominal marker point
    let spheres: Vec<Vec<Candidate>> = rows
        .iter()
        .map(|r| {
            if r.source != SOURCE_SCAN || !theta_of.contains_key(&r.scan) {
                return Vec::new();
            }
            let own = if r.ok() { Candidate::of_row(r) } else { None };
            own.into_iter()
                .chain(r.alternatives.iter().cloned())
                .collect()
        })
        .collect();
    // (each row's own marker: a marker plate's spheres move as their own points do)
    let nominal_point: Vec<Option<nalgebra::Vector3<f64>>> = rows
        .iter()
        .map(|r| {
            let m = nominal.marker_index(&r.marker)?;
            theta_of.get(&r.scan).map(|t| nominal.marker_at(t, m))
        })
        .collect();
    for i in 0..rows.len() {
        let Some(pi) = nominal_point[i] else { continue };
        if spheres[i].len() < 2 {
            continue;
        }
        let others: Vec<usize> = (0..rows.len())
            .filter(|&j| {
                j != i
                    && !spheres[j].is_empty()
                    && rows[j].frame == rows[i].frame
                    && rows[j].marker == rows[i].marker
            })
            .collect();
        if others.len() < MOTION_CHOICE_MIN_SCANS {
            continue;
        }
        let mut scores: Vec<(f64, usize)> = spheres[i]
            .iter()
            .enumerate()
            .map(|(k, c)| (motion_mismatch(c, pi, &others, &spheres, &nominal_point), k))
            .collect();
        scores.sort_by(|a, b| a.0.total_cmp(&b.0));
        let ((best, k), (next, _)) = (scores[0], scores[1]);
        if next < MOTION_CHOICE_RATIO * best || !best.is_finite() {
            continue;
        }
        let row = &mut rows[i];
        let chosen = spheres[i][k].clone();
        let rest: Vec<Candidate> = spheres[i]
            .iter()
            .enumerate()
            .filter(|&(m, _)| m != k)
            .map(|(_, c)| c.clone())
            .collect();
        chosen.apply(row);
        row.alternatives = rest;
        row.status = super::ScanStatus::Ok;
        row.choice = Some(format!(
            "of {} spheres of the radius, the one that moves as the nominal robot says (median distance mismatch {best:.3} mm; the next {next:.3} mm)",
            spheres[i].len()
        ));
    }
}
