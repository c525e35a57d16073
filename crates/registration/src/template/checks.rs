//! The free-space check of a CAD-template fit: where the fitted marker faces the scanner, the
//! scanner must not have seen *through* it. A pose that puts the marker in front of a wall, a
//! flange or a table (a face of it matched to that plane, the rest floating in space the
//! scanner looked across) is refused, whatever its residuals.
//!
//! Scan points are binned by their direction from the scanner (a gnomonic grid about the
//! fitted marker, bins twice the scan's point spacing there), keeping the nearest range of
//! each bin. Each template sample that faces the scanner (incidence below 70°) is then, along
//! its ray, *supported* (the bin's nearest point within a tolerance of it), *occluded* (nearer:
//! the stem, a gripper, another part of the marker), *seen through* (farther) or untested
//! (no return in its bin).

use nalgebra::{Isometry3, Point3, Vector3};

use crate::sphere_vote::{pack, KeyMap};

/// Counts of the template samples that face the scanner.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(super) struct FreeSpace {
    pub supported: usize,
    pub seen_through: usize,
    pub occluded: usize,
}

impl FreeSpace {
    /// Seen-through samples as a fraction of those with a return at or behind them.
    pub fn seen_through_fraction(&self) -> f64 {
        let tested = self.supported + self.seen_through;
        if tested == 0 {
            0.0
        } else {
            self.seen_through as f64 / tested as f64
        }
    }
}

/// Largest incidence of a tested sample (degrees): beyond it the depth within one bin varies
/// too much to tell a surface from the one behind it.
const MAX_INCIDENCE_DEG: f64 = 70.0;

/// What the scanner saw: the whole scan, from where, how densely at the marker (`spacing`)
/// and how noisily there (`sigma`, the fit's residual scale).
pub(super) struct Sight<'a> {
    pub scan: &'a [Point3<f64>],
    pub scanner_origin: Point3<f64>,
    pub spacing: f64,
    pub sigma: f64,
}

/// `samples`/`normals`: the template's surface samples and outward normals (template frame);
/// `radius`: the template's extent about `centre` (scan frame).
pub(super) fn free_space(
    sight: &Sight<'_>,
    samples: &[Point3<f64>],
    normals: &[Vector3<f64>],
    scan_from_template: &Isometry3<f64>,
    centre: &Point3<f64>,
    radius: f64,
) -> FreeSpace {
    let Sight {
        scan,
        scanner_origin,
        spacing,
        sigma,
    } = *sight;
    let scanner_origin = &scanner_origin;
    let mut out = FreeSpace::default();
    let axis = centre - scanner_origin;
    let range_c = axis.norm();
    if range_c <= 0.0 || spacing <= 0.0 {
        return out;
    }
    let e0 = axis / range_c;
    let (e1, e2) = crate::synthetic::orthonormal_pair(&e0);
    let bin = 2.0 * spacing / range_c; // in gnomonic units (tangent of the angle)
    let inv = 1.0 / bin;
    let half = 1.5 * radius / (range_c - radius).max(radius);
    let cell = |p: &Point3<f64>| -> Option<(u64, f64)> {
        let d = p - scanner_origin;
        let z = d.dot(&e0);
        if z <= 0.0 {
            return None;
        }
        let (u, v) = (d.dot(&e1) / z, d.dot(&e2) / z);
        if u.abs() > half || v.abs() > half {
            return None;
        }
        let key = pack((u * inv).floor() as i64, (v * inv).floor() as i64, 0)?;
        Some((key, d.norm()))
    };
    // the nearest return of each bin, over the scan points whose direction is near the marker
    let mut nearest: KeyMap<f64> = KeyMap::default();
    for p in scan {
        if let Some((k, range)) = cell(p) {
            nearest
                .entry(k)
                .and_modify(|r| *r = r.min(range))
                .or_insert(range);
        }
    }
    let cos_max = MAX_INCIDENCE_DEG.to_radians().cos();
    for (s, n) in samples.iter().zip(normals) {
        let p = scan_from_template * s;
        let n = scan_from_template * n;
        let to_scanner = scanner_origin - p;
        let range = to_scanner.norm();
        let cos = n.dot(&to_scanner) / range.max(1e-12);
        if range <= 0.0 || cos < cos_max {
            continue;
        }
        // the noise, and the depth a surface at this incidence spans across one bin
        let tan = (1.0 - cos * cos).max(0.0).sqrt() / cos;
        let tol = 4.0 * sigma + 2.0 * spacing * tan + spacing;
        let Some((k, _)) = cell(&p) else { continue };
        let Some(&seen) = nearest.get(&k) else {
            continue;
        };
        if seen > range + tol {
            out.seen_through += 1;
        } else if seen < range - tol {
            out.occluded += 1;
        } else {
            out.supported += 1;
        }
    }
    out
}

/// Crop points on the fitted surface, and those off it that continue one of its faces (on the
/// plane of the nearest face, within `reach` past its edge).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(super) struct Continuation {
    pub on_surface: usize,
    pub continuing: usize,
    /// Off the surface but within `reach` of it, not continuing a face: near misses.
    pub near: usize,
}

/// The edge check of a CAD-template fit: a marker ends where its faces end (beyond them the
/// scanner sees the background, far behind, or the stem leaving at an angle), while a face
/// matched to a larger flat object (a flange, a plate, a wall) has that object's surface go on
/// past the marker's edge. `band`: the noise band of the fit; `reach`: how far past the edge
/// to look.
pub(super) fn continuation(
    crop: &[Point3<f64>],
    mesh: &parry3d_f64::shape::TriMesh,
    scan_from_template: &Isometry3<f64>,
    band: f64,
    reach: f64,
) -> Continuation {
    use parry3d_f64::query::PointQuery;
    use parry3d_f64::shape::FeatureId;
    use rayon::prelude::*;
    let template_from_scan = scan_from_template.inverse();
    let (on, cont, near) = crop
        .par_iter()
        .map(|p| {
            let q = template_from_scan * p;
            let (proj, feature) = mesh.project_local_point_and_get_feature(&q);
            let d = q - proj.point;
            let dist = d.norm();
            if dist <= band {
                return (1usize, 0usize, 0usize);
            }
            if dist > reach {
                return (0, 0, 0);
            }
            let FeatureId::Face(i) = feature else {
                return (0, 0, 0);
            };
            let Some(n) = mesh.triangle(i % mesh.num_triangles() as u32).normal() else {
                return (0, 0, 0);
            };
            if n.dot(&d).abs() <= band {
                (0, 1, 0)
            } else {
                (0, 0, 1)
            }
        })
        .reduce(|| (0, 0, 0), |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2));
    Continuation {
        on_surface: on,
        continuing: cont,
        near,
    }
}
